//! `navbox mc`: Monte Carlo over seeds, in process (no shared memory), on all cores.
//!
//! Each run is an in-process lockstep run ([`crate::inproc`]) with seed `seed0 + i`; its
//! figures are the `summary.json` error figures. `mc.json` holds `runs` (`{seed, digest}`)
//! and, for every numeric figure, its distribution over runs at the same path as
//! `{p50, p95, max, mean, n}` (e.g. `errors.free_inertial.pos_m.final.p95`). The p95 over
//! runs stands for the paper's +-2 sigma.

use crate::evaluate::nav_figures;
use crate::inproc::run_in_process_until;
use crate::scenario::Scenario;
use navbox_runtime::record::stream_digest;
use serde_json::{Map, Value, json};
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
                    sc.seed = seed0 + i as u64;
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

/// `mc.json` content.
pub fn mc_json(sc: &Scenario, runs: &[McRun], wall_s: f64) -> Value {
    let mut by_path: std::collections::BTreeMap<Vec<String>, Vec<f64>> = Default::default();
    for r in runs {
        let mut out = Vec::new();
        leaves(&r.figures, &mut Vec::new(), &mut out);
        for (p, v) in out {
            by_path.entry(p).or_default().push(v);
        }
    }
    let mut root = Map::new();
    root.insert("scenario".into(), json!(sc.name));
    root.insert("duration_s".into(), json!(sc.duration_s));
    root.insert("wall_s".into(), json!(wall_s));
    root.insert(
        "runs".into(),
        Value::Array(
            runs.iter()
                .map(|r| json!({"seed": r.seed, "digest": r.digest}))
                .collect(),
        ),
    );
    for (path, mut vals) in by_path {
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
        let j = mc_json(&sc, &runs, 1.0);
        assert_eq!(j.pointer("/errors/x/pos_m/final/p95").unwrap(), 19.0);
        assert_eq!(j.pointer("/errors/x/pos_m/final/p50").unwrap(), 10.0);
        assert_eq!(j.pointer("/errors/x/pos_m/final/max").unwrap(), 20.0);
        assert_eq!(j.pointer("/runs").unwrap().as_array().unwrap().len(), 20);
    }
}
