//! `navbox mc`: Monte Carlo over seeds, in process (no shared memory), on all cores.
//!
//! Each run is an in-process lockstep run ([`crate::inproc`]) with seed `seed0 + i`; its
//! figures are the `summary.json` error figures. `mc.json` holds `campaign` (what was run:
//! navbox version, scenario digest, `seed0`, `runs`), `runs` (`{seed, digest, figures}`: the
//! per-run records) and, for every numeric figure, its distribution over runs at the same
//! path as `{p50, p95, max, mean, n}` (e.g. `errors.free_inertial.pos_m.final.p95`). The p95
//! over runs stands for the paper's +-2 sigma. The wall time is printed, not stored: the
//! same campaign gives the same file.
//!
//! **Shards** (`--shard i/N`, issue 18): shard `i` (0-based) runs the seeds `seed0 + k` with
//! `k mod N = i`, the same seeds whatever machine runs them, and writes the same `mc.json`
//! for its seeds plus `shard`. [`merge`] takes the shards' files, refuses ones of another
//! navbox version, scenario or campaign (naming the file), names the seeds and shards that
//! are missing, and recomputes every distribution from the per-run records (never from the
//! shards' percentiles): the merged file is byte-identical to the unsharded run's.

use crate::evaluate::nav_figures;
use crate::inproc::run_in_process_until;
use crate::scenario::Scenario;
use navbox_runtime::record::stream_digest;
use serde_json::{Map, Value, json};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// One Monte Carlo run's result.
pub struct McRun {
    pub seed: u64,
    pub digest: String,
    pub figures: Value,
}

/// Run `runs` seeds starting at `seed0` on `threads` worker threads.
pub fn monte_carlo(
    sc: &Scenario,
    runs: usize,
    seed0: u64,
    threads: usize,
    progress: bool,
    term: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<Vec<McRun>> {
    let seeds: Vec<u64> = (0..runs as u64).map(|i| seed0 + i).collect();
    monte_carlo_seeds(sc, &seeds, threads, progress, term)
}

/// One shard of a campaign: `index` of `count` (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    /// `i/N`, `0 <= i < N`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| format!("--shard {s}: expected i/N (e.g. 0/3)"))?;
        let (index, count) = (
            i.trim()
                .parse::<usize>()
                .map_err(|e| format!("--shard {s}: i: {e}"))?,
            n.trim()
                .parse::<usize>()
                .map_err(|e| format!("--shard {s}: N: {e}"))?,
        );
        if count == 0 || index >= count {
            return Err(format!("--shard {s}: needs 0 <= i < N"));
        }
        Ok(Shard { index, count })
    }
}

impl Shard {
    /// The seeds of this shard of `runs` seeds from `seed0`: `seed0 + k`, `k mod N = i`.
    pub fn seeds(&self, seed0: u64, runs: usize) -> Vec<u64> {
        (0..runs)
            .filter(|k| k % self.count == self.index)
            .map(|k| seed0 + k as u64)
            .collect()
    }
}

/// What a campaign is, for telling shards of one from another: the navbox version and
/// commit, the scenario (its resolved TOML with the seed cleared, SHA-256), the first seed
/// and the number of runs.
pub fn campaign(sc: &Scenario, seed0: u64, runs: usize) -> Value {
    let mut s = sc.clone();
    s.seed = 0;
    let text = toml::to_string(&s).unwrap_or_default();
    let digest = Sha256::digest(text.as_bytes());
    json!({
        "kind": "mc",
        "navbox_version": concat!(env!("CARGO_PKG_VERSION"), "+", env!("NAVBOX_GIT_COMMIT")),
        "scenario": sc.name,
        "scenario_sha256": digest.iter().map(|b| format!("{b:02x}")).collect::<String>(),
        "seed0": seed0,
        "runs": runs,
    })
}

/// Run the seeds `seeds` on `threads` worker threads (results in seed order).
pub fn monte_carlo_seeds(
    sc: &Scenario,
    seeds: &[u64],
    threads: usize,
    progress: bool,
    term: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<Vec<McRun>> {
    let runs = seeds.len();
    let next = AtomicUsize::new(0);
    let out: Mutex<Vec<anyhow::Result<McRun>>> = Mutex::new(Vec::with_capacity(runs));
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= runs {
                        break;
                    }
                    let mut sc = sc.clone();
                    sc.seed = seeds[i];
                    let r = (|| {
                        let run = run_in_process_until(&sc, term)?;
                        let traj = navbox_trajectory::build(&sc.trajectory)?;
                        let truth = run.imu_figures().and_then(|f| f.true_errors);
                        let fig = nav_figures(traj.as_ref(), &run.solutions, &sc, truth.as_ref());
                        let mut figures = serde_json::to_value(fig)?;
                        if let Some(nis) = run.nav_figures().and_then(|n| n.ekf_vel_nis_mean) {
                            figures["ekf_vel_nis_mean"] = json!(nis);
                        }
                        Ok(McRun {
                            seed: sc.seed,
                            digest: stream_digest(&run.solutions),
                            figures,
                        })
                    })();
                    if progress {
                        eprint!(".");
                    }
                    out.lock().unwrap_or_else(|p| p.into_inner()).push(r);
                }
            });
        }
    });
    if progress {
        eprintln!();
    }
    let mut results = Vec::with_capacity(runs);
    for r in out.into_inner().unwrap_or_else(|p| p.into_inner()) {
        results.push(r?);
    }
    results.sort_by_key(|r| r.seed);
    Ok(results)
}

fn leaves(v: &Value, path: &mut Vec<String>, out: &mut Vec<(Vec<String>, f64)>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                path.push(k.clone());
                leaves(x, path, out);
                path.pop();
            }
        }
        Value::Number(n) => {
            if let Some(f) = n.as_f64() {
                out.push((path.clone(), f));
            }
        }
        _ => {}
    }
}

fn insert(root: &mut Map<String, Value>, path: &[String], v: Value) {
    if path.len() == 1 {
        root.insert(path[0].clone(), v);
        return;
    }
    let e = root
        .entry(path[0].clone())
        .or_insert_with(|| Value::Object(Map::new()));
    if let Value::Object(m) = e {
        insert(m, &path[1..], v);
    }
}

/// Nearest-rank percentile of sorted values.
fn pct(sorted: &[f64], p: f64) -> f64 {
    let idx = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[idx]
}

/// `mc.json` content: `campaign` (see [`campaign`]), `shard` where it is one, the per-run
/// records and every figure's distribution over them.
pub fn mc_json(sc: &Scenario, campaign: &Value, shard: Option<Shard>, runs: &[McRun]) -> Value {
    mc_json_of(&sc.name, sc.duration_s, campaign, shard, runs)
}

fn mc_json_of(
    name: &str,
    duration_s: f64,
    campaign: &Value,
    shard: Option<Shard>,
    runs: &[McRun],
) -> Value {
    let mut by_path: std::collections::BTreeMap<Vec<String>, Vec<f64>> = Default::default();
    for r in runs {
        let mut out = Vec::new();
        leaves(&r.figures, &mut Vec::new(), &mut out);
        for (p, v) in out {
            by_path.entry(p).or_default().push(v);
        }
    }
    let mut root = Map::new();
    root.insert("scenario".into(), json!(name));
    root.insert("duration_s".into(), json!(duration_s));
    root.insert("campaign".into(), campaign.clone());
    if let Some(s) = shard {
        root.insert("shard".into(), json!({"index": s.index, "count": s.count}));
    }
    root.insert(
        "runs".into(),
        Value::Array(
            runs.iter()
                .map(|r| json!({"seed": r.seed, "digest": r.digest, "figures": r.figures}))
                .collect(),
        ),
    );
    for (path, mut vals) in by_path {
        // Not a figure: the per-run records and the campaign are not distributions.
        if matches!(
            path[0].as_str(),
            "runs" | "campaign" | "shard" | "duration_s"
        ) {
            continue;
        }
        vals.sort_by(|a, b| a.total_cmp(b));
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        insert(
            &mut root,
            &path,
            json!({ "p50": pct(&vals, 0.5), "p95": pct(&vals, 0.95), "max": vals[vals.len() - 1], "mean": mean, "n": vals.len() }),
        );
    }
    Value::Object(root)
}

/// What [`merge`] found wrong.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("{file}: {problem}")]
    File { file: String, problem: String },
    #[error(
        "{file}: another campaign than {first}: {key} is {theirs}, not {ours} (shards of one \
         campaign only: the same navbox, scenario, seed0 and runs)"
    )]
    Mismatch {
        file: String,
        first: String,
        key: String,
        ours: String,
        theirs: String,
    },
    #[error("seed {seed} is in {a} and {b} with different results (digest {da} vs {db})")]
    Conflict {
        seed: u64,
        a: String,
        b: String,
        da: String,
        db: String,
    },
    #[error(
        "{n} of {runs} seeds missing: {seeds:?}; shards not given or incomplete: {shards:?} \
         (rerun them with --shard i/N and merge again)"
    )]
    Missing {
        n: usize,
        runs: usize,
        seeds: Vec<u64>,
        shards: Vec<String>,
    },
}

/// Merges the `mc.json` of the shards (files or directories holding one) into one
/// campaign's `mc.json` (see the module documentation).
pub fn merge(inputs: &[PathBuf]) -> Result<Value, MergeError> {
    let file_err = |p: &Path, problem: String| MergeError::File {
        file: p.display().to_string(),
        problem,
    };
    // The first file: its name, its campaign, all of it.
    let mut first: Option<(String, Value, Value)> = None;
    let mut records: std::collections::BTreeMap<u64, (String, Value)> = Default::default();
    let mut count: Option<usize> = None;
    for p in inputs {
        let file = if p.is_dir() {
            p.join("mc.json")
        } else {
            p.clone()
        };
        let text = std::fs::read_to_string(&file).map_err(|e| file_err(&file, e.to_string()))?;
        let j: Value = serde_json::from_str(&text).map_err(|e| file_err(&file, e.to_string()))?;
        let name = file.display().to_string();
        let c = j.get("campaign").cloned().ok_or_else(|| {
            file_err(&file, "no `campaign`: not an mc.json of this navbox".into())
        })?;
        match &first {
            None => first = Some((name.clone(), c.clone(), j.clone())),
            Some((f0, c0, _)) => {
                for key in [
                    "kind",
                    "navbox_version",
                    "scenario",
                    "scenario_sha256",
                    "seed0",
                    "runs",
                ] {
                    if c0.get(key) != c.get(key) {
                        return Err(MergeError::Mismatch {
                            file: name,
                            first: f0.clone(),
                            key: key.into(),
                            ours: c0.get(key).map(|v| v.to_string()).unwrap_or_default(),
                            theirs: c.get(key).map(|v| v.to_string()).unwrap_or_default(),
                        });
                    }
                }
            }
        }
        if let Some(sh) = j.get("shard") {
            let n = sh.get("count").and_then(Value::as_u64).unwrap_or(1) as usize;
            if count.is_some_and(|c| c != n) {
                return Err(file_err(
                    &file,
                    format!("a shard of {n}, the others of {count:?}"),
                ));
            }
            count = Some(n);
        }
        for r in j
            .get("runs")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            let seed = r
                .get("seed")
                .and_then(Value::as_u64)
                .ok_or_else(|| file_err(&file, "a run without a seed".into()))?;
            if r.get("figures").is_none() {
                return Err(file_err(
                    &file,
                    format!("run of seed {seed} has no figures"),
                ));
            }
            if let Some((f, old)) = records.get(&seed) {
                if old.get("digest") != r.get("digest") {
                    return Err(MergeError::Conflict {
                        seed,
                        a: f.clone(),
                        b: name,
                        da: old.get("digest").map(|v| v.to_string()).unwrap_or_default(),
                        db: r.get("digest").map(|v| v.to_string()).unwrap_or_default(),
                    });
                }
                continue;
            }
            records.insert(seed, (name.clone(), r.clone()));
        }
    }
    let Some((_, c0, j0)) = first else {
        return Err(MergeError::File {
            file: "(none)".into(),
            problem: "no shard given".into(),
        });
    };
    let seed0 = c0.get("seed0").and_then(Value::as_u64).unwrap_or(0);
    let runs = c0.get("runs").and_then(Value::as_u64).unwrap_or(0) as usize;
    let missing: Vec<u64> = (0..runs as u64)
        .map(|k| seed0 + k)
        .filter(|s| !records.contains_key(s))
        .collect();
    if !missing.is_empty() {
        let n = count.unwrap_or(1);
        let shards: std::collections::BTreeSet<usize> = missing
            .iter()
            .map(|s| ((s - seed0) % n as u64) as usize)
            .collect();
        let shards = shards.into_iter().map(|i| format!("{i}/{n}")).collect();
        return Err(MergeError::Missing {
            n: missing.len(),
            runs,
            seeds: missing,
            shards,
        });
    }
    let runs: Vec<McRun> = records
        .into_values()
        .map(|(_, r)| McRun {
            seed: r["seed"].as_u64().unwrap_or(0),
            digest: r["digest"].as_str().unwrap_or("").to_string(),
            figures: r["figures"].clone(),
        })
        .collect();
    let name = j0.get("scenario").and_then(Value::as_str).unwrap_or("");
    let duration_s = j0
        .get("duration_s")
        .and_then(Value::as_f64)
        .unwrap_or(f64::NAN);
    Ok(mc_json_of(name, duration_s, &c0, None, &runs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distributions_are_placed_at_the_figure_paths() {
        let runs: Vec<McRun> = (1..=20)
            .map(|s| McRun {
                seed: s,
                digest: format!("d{s}"),
                figures: json!({"errors": {"x": {"pos_m": {"final": s as f64}}}}),
            })
            .collect();
        let sc = crate::scenario::load("static", &[]).unwrap();
        let j = mc_json(&sc, &campaign(&sc, 1, 20), None, &runs);
        assert_eq!(j.pointer("/errors/x/pos_m/final/p95").unwrap(), 19.0);
        assert_eq!(j.pointer("/errors/x/pos_m/final/p50").unwrap(), 10.0);
        assert_eq!(j.pointer("/errors/x/pos_m/final/max").unwrap(), 20.0);
        assert_eq!(j.pointer("/runs").unwrap().as_array().unwrap().len(), 20);
    }
}
