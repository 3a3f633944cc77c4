//! `navbox paper`: Shatilov & Nagin (2012) reproduced on the full system, in one command.
//!
//! Table 2, every column, on the tracking receiver with the aiding closed
//! ([`SCENARIO`], `paper-table2-tracking`: paper-hd motion, tactical IMU, 27-state EKF,
//! correlator-level loops on GLONASS L3OC, isotropic antenna):
//! - `integrated`: 300 s integrated; the errors from convergence to the outage (p95 over
//!   time per run);
//! - `autonomous`: the same runs' 600 s outage that follows (the error at its end);
//! - `gnss_only`: the receiver alone at 50 g / 50 g/s (its own PVT errors, the loops never
//!   aided: `aiding_settle_s` beyond the run), p95 over time from 10 s;
//! - `ins_only`: free-inertial from the true initial state, the error at 600 s;
//! - `js_db`: the J/S thresholds of the closed loop (`navbox js-sweep`'s machinery), aided
//!   for `integrated`, unaided for `gnss_only`.
//!
//! Each Table 2 column runs `--runs` seeds, as three processes in lockstep (the deployed
//! system: `navbox run`'s launcher path) unless `--processes first` asks for the first seed
//! only. The first seed's three-process run is checked against an in-process run of the same
//! seed (the same digest) before anything else runs; the beyond-the-paper runs and the sweeps
//! run in process (the same runner and services). Every run leaves a record in
//! `paper.json` (`records`): the Table's percentiles are computed from them at the end, so
//! sharded campaigns can be merged by concatenating records.
//!
//! Outputs in `--out`: `paper.json` ([`PaperReport`]), `series.json` (the per-run time
//! series the figures are drawn from), the SVG figures, `report.md` and a self-contained
//! `report.html` (rendered from `paper.json` and `series.json` alone: `navbox paper
//! --render DIR` does it again), `js-sweep/` (the sweep's own outputs), `latency/` (a short
//! real-time `navbox latency` run), `runs/` (each three-process run's directory, its
//! recordings removed after they are read unless `--keep-runs`).

use crate::evaluate::{EpochError, ErrStats, ErrorBlock, evaluate, nav_figures_of};
use crate::jssweep::{
    self, ClockAxis, Combo, Discriminator, GridReport, JsPlan, Oscillator, SweepAiding,
    SweepSettings,
};
use crate::run::run;
use anyhow::Context;
use gnss_receiver::sim::signals::Signal;
use imu_frontend::service::TrueSensorErrors;
use nalgebra::Vector3;
use navbox_protocol::{
    ChannelStatus, GnssPvt, NavSolution, TrackingEvent, channel_flags, pvt_flags,
    tracking_event_kind,
};
use navbox_runtime::record::{read_recording, recording_path, stream_digest};
use navbox_system::inproc::run_in_process_until;
use navbox_system::keys;
use navbox_system::launch::RunRequest;
use navbox_system::say;
use navbox_system::scenario::{Scenario, load};
use navbox_system::supervise::Restart;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

pub use crate::mc::Shard;
use std::time::Instant;

pub use crate::paper_model::*;

/// The full-system Table 2 scenario.
pub const SCENARIO: &str = "paper-table2-tracking";
/// The `gnss_only` column's errors are taken from this time on (acquisition and pull-in
/// are over), s.
pub const GNSS_SETTLE_S: f64 = 10.0;
/// The `ins_only` column's run: 10 min free-inertial, s.
pub const INS_ONLY_S: f64 = 600.0;

/// What a `navbox paper` campaign measures: every request setting that decides a figure.
/// Shards of one campaign have the same plan (it is their `campaign`), and `navbox merge`
/// rebuilds the request from it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperPlan {
    pub quick: bool,
    /// Seeds per Table 2 column.
    pub runs: usize,
    pub seed0: u64,
    pub processes: ProcessPlan,
    /// The oscillators of the J/S curves (`None`: the scenario's own, and tcxo, ocxo and
    /// ideal where the scenarios know the oscillator key).
    pub oscillators: Option<Vec<Oscillator>>,
    /// Seeds of each beyond-the-paper and deviation case.
    pub beyond_runs: usize,
    pub js_seeds: u64,
    pub js_jam_s: f64,
    /// The sweeps' J/S steps, dB (coarse, then fine around the crossings).
    pub js_step_db: f64,
    pub js_fine_db: f64,
    /// Real time of the latency run, s (0: none).
    pub latency_s: f64,
    /// The `gnss_only` column's run length, s.
    pub gnss_only_s: f64,
    /// Run the digest check's two runs one after the other with nothing else running (their
    /// wall times then compare the three-process and the in-process system).
    pub digest_alone: bool,
    /// Overrides of every Table 2 and beyond run (after the paper's own keys).
    pub set: Vec<String>,
    /// Overrides of every sweep run.
    pub js_set: Vec<String>,
}

/// A `navbox paper` to do: its [`PaperPlan`], and where and how it runs.
#[derive(Debug, Clone)]
pub struct PaperRequest {
    pub plan: PaperPlan,
    pub out_dir: PathBuf,
    /// Runs at a time (the sweeps' threads too).
    pub jobs: usize,
    /// Run only this shard of the campaign (`--shard i/N`): see [`paper_shard`].
    pub shard: Option<Shard>,
    pub keep_runs: bool,
    pub bin_dir: PathBuf,
    pub command: String,
    pub progress: bool,
}

impl PaperRequest {
    /// The defaults of a full run (`quick = false`) or of `--quick`.
    pub fn defaults(quick: bool, out_dir: PathBuf, bin_dir: PathBuf) -> PaperRequest {
        let cores = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        PaperRequest {
            plan: PaperPlan {
                quick,
                runs: if quick { 2 } else { 30 },
                seed0: 1,
                processes: ProcessPlan::All,
                oscillators: None,
                beyond_runs: if quick { 1 } else { 4 },
                js_seeds: if quick { 3 } else { 4 },
                js_jam_s: if quick { 10.0 } else { 30.0 },
                js_step_db: if quick { 4.0 } else { 2.0 },
                js_fine_db: if quick { 2.0 } else { 1.0 },
                latency_s: if quick { 3.0 } else { 10.0 },
                gnss_only_s: if quick { 120.0 } else { 300.0 },
                digest_alone: !quick,
                set: Vec::new(),
                js_set: Vec::new(),
            },
            out_dir,
            jobs: cores,
            shard: None,
            keep_runs: false,
            bin_dir,
            command: String::new(),
            progress: false,
        }
    }

    /// Check the request's numbers (each error names its option).
    pub fn validate(&self) -> anyhow::Result<()> {
        if !(1..=1000).contains(&self.plan.runs) {
            anyhow::bail!("--runs {}: must be in 1..=1000", self.plan.runs);
        }
        if !(1..=self.plan.runs).contains(&self.plan.beyond_runs) {
            anyhow::bail!(
                "--beyond-runs {}: must be in 1..=--runs ({}) (the cases compare with the \
                 Table 2 runs of the same seeds)",
                self.plan.beyond_runs,
                self.plan.runs
            );
        }
        if self.jobs == 0 || self.jobs > 64 {
            anyhow::bail!("--jobs {}: must be in 1..=64", self.jobs);
        }
        if self.plan.js_seeds == 0 || self.plan.js_seeds > 1000 {
            anyhow::bail!("--js-seeds {}: must be in 1..=1000", self.plan.js_seeds);
        }
        if !(self.plan.js_jam_s.is_finite() && (5.0..=3600.0).contains(&self.plan.js_jam_s)) {
            anyhow::bail!("--js-jam-s {}: must be in [5, 3600] s", self.plan.js_jam_s);
        }
        if !(self.plan.latency_s == 0.0 || (1.0..=3600.0).contains(&self.plan.latency_s)) {
            anyhow::bail!(
                "--latency-s {}: must be 0 (none) or in [1, 3600] s",
                self.plan.latency_s
            );
        }
        if !(self.plan.gnss_only_s.is_finite() && (30.0..=3600.0).contains(&self.plan.gnss_only_s))
        {
            anyhow::bail!(
                "--gnss-only-s {}: must be in [30, 3600] s",
                self.plan.gnss_only_s
            );
        }
        for (flag, v) in [
            ("js step", self.plan.js_step_db),
            ("js fine step", self.plan.js_fine_db),
        ] {
            if !(v.is_finite() && (0.1..=10.0).contains(&v)) {
                anyhow::bail!("{flag} {v}: must be in [0.1, 10] dB");
            }
        }
        Ok(())
    }

    fn seeds(&self) -> Vec<u64> {
        (0..self.plan.runs as u64)
            .map(|k| self.plan.seed0 + k)
            .collect()
    }
}

/// The command line of this process, as typed (`navbox ...`), quoted for a shell.
pub fn command_line() -> String {
    command_line_without(&[])
}

/// [`command_line`] without the options `drop` and their values (`--out DIR`, `--out=DIR`).
pub fn command_line_without(drop: &[&str]) -> String {
    let mut v: Vec<String> = Vec::new();
    let mut skip = false;
    for (i, a) in std::env::args().enumerate() {
        if i == 0 {
            v.push("navbox".into());
        } else if std::mem::take(&mut skip) {
            // The value of a dropped option.
        } else if drop.contains(&a.as_str()) {
            skip = true;
        } else if !drop.iter().any(|d| a.starts_with(&format!("{d}="))) {
            v.push(a);
        }
    }
    v.iter()
        .map(|a| {
            if a.is_empty()
                || a.chars()
                    .any(|c| !(c.is_ascii_alphanumeric() || "-_./=:,+@".contains(c)))
            {
                format!("'{}'", a.replace('\'', "'\\''"))
            } else {
                a.clone()
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// The cases of a request.
pub fn cases(req: &PaperRequest) -> Vec<CaseDef> {
    use keys::{set, set_str};
    let seeds = req.seeds();
    let beyond: Vec<u64> = seeds[..req.plan.beyond_runs].to_vec();
    let three = |s: &[u64]| match req.plan.processes {
        ProcessPlan::All => s.to_vec(),
        ProcessPlan::First => s[..1].to_vec(),
    };
    let lever = "[1.0, 0.5, -1.0]";
    let mut v = vec![
        (
            "table2",
            "integrated 300 s, then a 600 s GNSS outage (Table 2: integrated, autonomous)",
            CaseKind::Table2,
            vec![],
        ),
        (
            "gnss_only",
            "the receiver alone: loops never aided, its own PVT (Table 2: GNSS only)",
            CaseKind::GnssOnly,
            vec![
                set(keys::AIDING_SETTLE_S, 3600.0),
                set(keys::OUTAGES_S, "[]"),
                set(keys::DURATION_S, req.plan.gnss_only_s),
            ],
        ),
        (
            "ins_only",
            "free-inertial from the true initial state for 10 min (Table 2: INS only)",
            CaseKind::InsOnly,
            vec![
                set_str(keys::NAV_FILTER, "free-inertial"),
                set(keys::OUTAGES_S, "[]"),
                set(keys::DURATION_S, INS_ONLY_S),
                set(keys::INITIAL_ATT_ERROR_ARCMIN, "[0.0, 0.0, 0.0]"),
            ],
        ),
        (
            "delay-100ms",
            "receiver delay 100 ms, fused at its time of validity",
            CaseKind::Variant,
            vec![set(keys::GNSS_OUTPUT_DELAY_S, 0.1)],
        ),
        (
            "delay-100ms-at-arrival",
            "receiver delay 100 ms, fused at arrival (no compensation)",
            CaseKind::Variant,
            vec![
                set(keys::GNSS_OUTPUT_DELAY_S, 0.1),
                set(keys::DELAY_COMPENSATION, false),
            ],
        ),
        (
            "lever-1.5m",
            "1.5 m antenna lever arm, compensated",
            CaseKind::Variant,
            vec![
                set(keys::ANTENNA_LEVER_ARM_TRUE_M, lever),
                set(keys::ANTENNA_LEVER_ARM_NAV_M, lever),
            ],
        ),
        (
            "lever-1.5m-uncompensated",
            "1.5 m antenna lever arm, not compensated",
            CaseKind::Variant,
            vec![set(keys::ANTENNA_LEVER_ARM_TRUE_M, lever)],
        ),
    ];
    if !req.plan.quick {
        v.push((
            "aiding-not-extrapolated",
            "aiding used as if current (no timestamp latency compensation)",
            CaseKind::Variant,
            vec![set(keys::AIDING_EXTRAPOLATION, false)],
        ));
        v.push((
            "no-attitude-motion",
            "the trajectory without its roll/pitch/yaw oscillations",
            CaseKind::Variant,
            vec![
                set(keys::ROLL_AMPLITUDE_DEG, 0.0),
                set(keys::PITCH_AMPLITUDE_DEG, 0.0),
                set(keys::YAW_AMPLITUDE_DEG, 0.0),
            ],
        ));
    }
    v.into_iter()
        .map(|(id, title, kind, overrides)| {
            let (seeds, three_processes) = match kind {
                CaseKind::Variant => (beyond.clone(), Vec::new()),
                _ => (seeds.clone(), three(&seeds)),
            };
            let mut cmd = format!("navbox run --scenario {SCENARIO} --seed {}", seeds[0]);
            for o in overrides.iter().chain(&req.plan.set) {
                cmd.push_str(&format!(" --set '{o}'"));
            }
            CaseDef {
                id: id.into(),
                title: title.into(),
                kind,
                overrides,
                seeds,
                three_processes,
                command: cmd,
            }
        })
        .collect()
}

impl CaseDef {
    /// The scenario of one seed.
    pub fn scenario(&self, req: &PaperRequest, seed: u64) -> anyhow::Result<Scenario> {
        let mut set = self.overrides.clone();
        set.extend(req.plan.set.iter().cloned());
        set.push(keys::set(keys::SEED, seed));
        load(SCENARIO, &set).map_err(|e| anyhow::anyhow!("case {}: invalid scenario: {e}", self.id))
    }
}

/// What a run produced, however it ran.
struct RunOutput {
    solutions: Vec<NavSolution>,
    pvts: Vec<GnssPvt>,
    status: Vec<ChannelStatus>,
    events: Vec<TrackingEvent>,
    nav: NavCounts,
    digest: String,
    wall_s: f64,
}

fn nav_counts(f: Option<&nav_computer::service::NavFigures>) -> NavCounts {
    let Some(f) = f else {
        return NavCounts::default();
    };
    NavCounts {
        vel_updates: f.integration.map_or(0, |i| i.vel_updates),
        vel_rejected_chi2: f.integration.map_or(0, |i| i.vel_rejected_chi2),
        recoveries: f.recoveries.len() as u64,
        vel_nis_mean: f.ekf_vel_nis_mean,
    }
}

/// One run in this process.
fn run_here(sc: &Scenario, term: &AtomicBool) -> anyhow::Result<RunOutput> {
    let t0 = Instant::now();
    let run = run_in_process_until(sc, term)?;
    Ok(RunOutput {
        digest: stream_digest(&run.solutions),
        nav: nav_counts(run.nav_figures().as_ref()),
        wall_s: t0.elapsed().as_secs_f64(),
        solutions: run.solutions,
        pvts: run.pvts,
        status: run.tracking_status,
        events: run.tracking_events,
    })
}

/// One run on the three processes (`navbox run`'s path), read back from its recordings.
fn run_three(
    sc: &Scenario,
    dir: &Path,
    req: &PaperRequest,
    term: &AtomicBool,
) -> anyhow::Result<RunOutput> {
    let t0 = Instant::now();
    let summary = run(
        &RunRequest {
            scenario: sc.clone(),
            out_dir: dir.to_path_buf(),
            bin_dir: req.bin_dir.clone(),
            print: false,
            in_process: false,
            restart: Restart::No,
        },
        term,
    )
    .with_context(|| format!("three-process run in {}", dir.display()))?;
    let wall_s = t0.elapsed().as_secs_f64();
    let rec = dir.join("rec");
    let read = |topic: &str| recording_path(&rec, topic);
    let solutions: Vec<NavSolution> = read_recording(&read("nav_solution"))?;
    let digest = stream_digest(&solutions);
    if digest != summary.digest {
        anyhow::bail!(
            "{}: the recorded nav solutions' digest {digest} is not the summary's {}",
            dir.display(),
            summary.digest
        );
    }
    // A topic nothing was published on has no recording (a run without tracking events).
    let events = if read("gnss_events").exists() {
        read_recording(&read("gnss_events"))?
    } else {
        Vec::new()
    };
    let out = RunOutput {
        pvts: read_recording(&read("gnss_pvt"))?,
        status: read_recording(&read("gnss_tracking"))?,
        events,
        nav: nav_counts(Some(&summary.nav)),
        solutions,
        digest,
        wall_s,
    };
    if !req.keep_runs {
        // The recordings are read; what stays is the run's account (summary, reports, logs).
        for f in ["rec", "state"] {
            let _ = std::fs::remove_dir_all(dir.join(f));
        }
        for f in [
            "nav.csv",
            "receiver.obs",
            "receiver.nav",
            "receiver.gnav",
            "nmea.log",
        ] {
            let _ = std::fs::remove_file(dir.join(f));
        }
    }
    Ok(out)
}

/// The true gyro bias at each whole second up to `until_s` (and at 0), by running the run's
/// IMU model again (the same configuration and seed give the same errors).
fn true_gyro_bias(sc: &Scenario, until_s: f64) -> anyhow::Result<Vec<Vector3<f64>>> {
    let cfg = imu_frontend::source::SourceConfig {
        trajectory: sc.trajectory.clone(),
        imu: sc.imu.clone(),
        replay_imu_csv: sc.replay.imu_csv.clone(),
        replay_imu_format: sc.replay.imu,
    };
    let mut src = imu_frontend::source::ImuSource::new(&cfg, until_s, sc.seed)
        .map_err(|e| anyhow::anyhow!("the IMU model: {e}"))?;
    let Some(first) = src.error_state() else {
        anyhow::bail!("the IMU is replayed: no true sensor errors");
    };
    let mut out = vec![first.gyro_bias_radps];
    while let Some(s) = src.next_sample() {
        if s.header.t_valid_ns % 1_000_000_000 == 0
            && let Some(e) = src.error_state()
        {
            out.push(e.gyro_bias_radps);
        }
    }
    Ok(out)
}

/// A run's record (and its series for the Table 2 runs).
fn analyse(
    case: &CaseDef,
    sc: &Scenario,
    out: &RunOutput,
    processes: &str,
) -> anyhow::Result<(RunRecord, Option<RunSeries>)> {
    let traj = navbox_trajectory::build(&sc.trajectory)?;
    let epochs = evaluate(traj.as_ref(), &out.solutions);
    let ev = nav_figures_of(&epochs, sc, None::<&TrueSensorErrors>);
    let outage_start = sc.gnss.outages_s.first().map(|o| o[0]);
    let t_int_end = outage_start.unwrap_or(sc.duration_s).min(sc.duration_s);
    let ekf = sc.nav.filter == nav_computer::engine::FilterKind::Ekf;
    // The receiver's own PVT errors, against the antenna truth.
    let (mut pos, mut vel, mut epochs_in) = (Vec::new(), Vec::new(), 0u64);
    for p in &out.pvts {
        let t = p.header.t_valid_ns as f64 * 1e-9;
        if t < GNSS_SETTLE_S || t > t_int_end {
            continue;
        }
        epochs_in += 1;
        if p.flags & pvt_flags::VALID == 0 || p.fix_type != navbox_protocol::fix_type::FIX_3D {
            continue;
        }
        let a = sc.gnss.antenna_truth(&traj.truth(t));
        pos.push((Vector3::from(p.pos_ecef_m) - a.pos_ecef_m).norm());
        vel.push((Vector3::from(p.vel_ecef_mps) - a.vel_ecef_mps).norm());
    }
    let gnss_pvt = (!pos.is_empty()).then(|| PvtErrors {
        from_s: GNSS_SETTLE_S,
        to_s: t_int_end,
        fixes: pos.len() as u64,
        fix_rate: pos.len() as f64 / epochs_in.max(1) as f64,
        pos_m: ErrStats::of(&pos),
        vel_mps: ErrStats::of(&vel),
    });
    // Tracking before the outage.
    let before = |t_ns: u64| (t_ns as f64 * 1e-9) < t_int_end;
    let st: Vec<&ChannelStatus> = out
        .status
        .iter()
        .filter(|s| before(s.header.t_valid_ns))
        .collect();
    let tracking = TrackingCounts {
        losses_of_lock: out
            .events
            .iter()
            .filter(|e| e.kind == tracking_event_kind::LOSS_OF_LOCK && before(e.header.t_valid_ns))
            .count() as u64,
        locked_fraction: st
            .iter()
            .filter(|s| s.flags & channel_flags::OBSERVABLES_VALID != 0)
            .count() as f64
            / st.len().max(1) as f64,
        aided_fraction: st
            .iter()
            .filter(|s| s.flags & channel_flags::AIDED != 0)
            .count() as f64
            / st.len().max(1) as f64,
    };
    // Gyro bias against the truth at the same instant (EKF runs).
    let want_bias = ekf && case.kind != CaseKind::GnssOnly;
    let bias_truth = if want_bias {
        Some(true_gyro_bias(sc, t_int_end)?)
    } else {
        None
    };
    let at_second = |t: usize| -> Option<&EpochError> {
        let ns = t as u64 * 1_000_000_000;
        let k = epochs.partition_point(|e| e.nav.header.t_valid_ns < ns);
        epochs.get(k).filter(|e| e.nav.header.t_valid_ns == ns)
    };
    let bias_err = |t: usize, truth: &[Vector3<f64>]| -> Option<f64> {
        let e = at_second(t)?;
        Some((Vector3::from(e.nav.gyro_bias_body_radps) - truth.get(t)?).norm())
    };
    let gyro_bias_error = bias_truth.as_ref().and_then(|b| {
        let last = (t_int_end.floor() as usize).min(b.len().saturating_sub(1));
        Some(GyroBiasError {
            initial_radps: b.first()?.norm(),
            final_radps: bias_err(last, b)?,
            final_t_s: last as f64,
        })
    });
    // Consistency of the velocity with the filter's own sigma.
    let inside: Vec<bool> = epochs
        .iter()
        .filter(|e| {
            e.nav.header.t_valid_ns % 1_000_000_000 == 0 && e.t_s >= 30.0 && e.t_s < t_int_end
        })
        .filter_map(|e| {
            let tv = e.true_vel_ecef_mps?;
            let d = Vector3::from(e.nav.vel_ecef_mps) - tv;
            Some((0..3).all(|i| d[i].abs() <= 2.0 * e.nav.vel_var_ecef_m2ps2[i].max(0.0).sqrt()))
        })
        .collect();
    let record = RunRecord {
        case: case.id.clone(),
        seed: sc.seed,
        processes: processes.into(),
        digest: out.digest.clone(),
        wall_s: out.wall_s,
        duration_s: sc.duration_s,
        integrated: ev.errors.integrated,
        outage: ev.errors.outage,
        free_inertial: ev.errors.free_inertial,
        gnss_pvt,
        convergence_s: ev.convergence_s,
        gyro_bias_error,
        vel_inside_2sigma_fraction: (ekf && !inside.is_empty())
            .then(|| inside.iter().filter(|x| **x).count() as f64 / inside.len() as f64),
        tracking,
        nav: out.nav,
    };
    let series = (case.kind == CaseKind::Table2).then(|| {
        let mut s = RunSeries {
            case: case.id.clone(),
            seed: sc.seed,
            ..Default::default()
        };
        for e in epochs
            .iter()
            .filter(|e| e.nav.header.t_valid_ns % 1_000_000_000 == 0)
        {
            let (Some(tv), Some(a)) = (e.true_vel_ecef_mps, e.att_err_ned_rad) else {
                continue;
            };
            let d = Vector3::from(e.nav.vel_ecef_mps) - tv;
            s.t_s.push(e.t_s);
            s.vel_err_ecef_mps.push([d.x, d.y, d.z]);
            let v = e.nav.vel_var_ecef_m2ps2;
            s.vel_sigma_ecef_mps.push([
                v[0].max(0.0).sqrt(),
                v[1].max(0.0).sqrt(),
                v[2].max(0.0).sqrt(),
            ]);
            s.vel_err_mps.push(d.norm());
            s.pos_err_m.push(e.pos_err_ned_m.norm());
            s.att_err_arcmin
                .push(a.norm() * navbox_common::units::RAD_TO_ARCMIN);
        }
        if let Some(b) = &bias_truth {
            for &t in &s.t_s {
                let k = t.round() as usize;
                match bias_err(k, b) {
                    Some(x) if (t - k as f64).abs() < 1e-9 => s.gyro_bias_err_radps.push(x),
                    _ => break,
                }
            }
        }
        s
    });
    Ok((record, series))
}

/// Run jobs `threads` at a time; results in job order; the first error stops the others
/// at their next job.
fn pool<T: Send>(
    n: usize,
    threads: usize,
    f: &(dyn Fn(usize) -> anyhow::Result<T> + Sync),
    tick: &(dyn Fn(usize) + Sync),
    term: &AtomicBool,
) -> anyhow::Result<Vec<T>> {
    let next = AtomicUsize::new(0);
    let out: Mutex<Vec<(usize, anyhow::Result<T>)>> = Mutex::new(Vec::with_capacity(n));
    std::thread::scope(|s| {
        for _ in 0..threads.max(1).min(n.max(1)) {
            s.spawn(|| {
                loop {
                    if term.load(Ordering::Relaxed) {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let r = f(i);
                    let failed = r.is_err();
                    out.lock().unwrap_or_else(|p| p.into_inner()).push((i, r));
                    tick(i);
                    if failed {
                        next.store(n, Ordering::Relaxed);
                    }
                }
            });
        }
    });
    let mut v = out.into_inner().unwrap_or_else(|p| p.into_inner());
    if term.load(Ordering::Relaxed) && v.len() < n {
        anyhow::bail!("interrupted");
    }
    v.sort_by_key(|(i, _)| *i);
    v.into_iter().map(|(_, r)| r).collect()
}

fn bar(show: bool, len: u64, what: &str) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let b = crate::progress::bar(len);
    b.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "paper: {what} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {{msg}} eta {{eta}}"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b
}

/// The sweep combinations of the paper, by role.
fn js_combos(
    req: &PaperRequest,
    oscillators: &[Option<Oscillator>],
) -> anyhow::Result<Vec<(String, Combo)>> {
    let base = load(jssweep::BASE_SCENARIO, &req.plan.js_set)
        .map_err(|e| anyhow::anyhow!("js-sweep base: {e}"))?;
    let f = |k: &str| keys::resolved(&base, k).as_f64();
    let unaided_bw = f(keys::PLL_UNAIDED_BW_HZ).unwrap_or(42.0);
    let aided_bw = f(keys::PLL_AIDED_BW_HZ).unwrap_or(1.0);
    let no_clock_bw = f(keys::PLL_AIDED_WITHOUT_CLOCK_BW_HZ).unwrap_or(3.0);
    let disc = keys::resolved(&base, keys::PLL_DISCRIMINATOR_PILOT);
    let alt_disc = if disc.as_str() == Some(Discriminator::NormalisedAtan2.name()) {
        Discriminator::NormalisedCoherent
    } else {
        Discriminator::NormalisedAtan2
    };
    let c = |aiding, bw, osc, clock| Combo {
        aiding,
        pll_bw_hz: bw,
        oscillator: osc,
        discriminator: None,
        clock,
        jammer_q: 2.0,
        extrapolation: true,
    };
    let mut v: Vec<(String, Combo)> = Vec::new();
    for &o in oscillators {
        let tag = o.map_or(String::new(), |o| format!(":{}", o.name()));
        v.push((
            format!("unaided{tag}"),
            c(SweepAiding::None, unaided_bw, o, None),
        ));
        v.push((
            format!("aided{tag}"),
            c(SweepAiding::Ins, aided_bw, o, None),
        ));
        if !req.plan.quick {
            v.push((
                format!("aided-clock-none{tag}"),
                c(SweepAiding::Ins, no_clock_bw, o, Some(ClockAxis::None)),
            ));
            // The paper's lower bandwidth (0.7..1 Hz): its 67..70 dB at the narrow end.
            v.push((
                format!("aided-0.7hz{tag}"),
                c(SweepAiding::Ins, 0.7, o, None),
            ));
        }
    }
    if !req.plan.quick {
        for (role, aiding, bw) in [
            ("unaided-q1", SweepAiding::None, unaided_bw),
            ("aided-q1", SweepAiding::Ins, aided_bw),
        ] {
            let mut x = c(aiding, bw, None, None);
            x.jammer_q = 1.0;
            v.push((role.into(), x));
        }
        for (role, aiding, bw) in [
            ("unaided-alt-discriminator", SweepAiding::None, unaided_bw),
            ("aided-alt-discriminator", SweepAiding::Ins, aided_bw),
        ] {
            let mut x = c(aiding, bw, None, None);
            x.discriminator = Some(alt_disc);
            v.push((role.into(), x));
        }
        let mut x = c(SweepAiding::Ins, aided_bw, None, None);
        x.extrapolation = false;
        v.push(("aided-no-extrapolation".into(), x));
        v.push(("truth".into(), c(SweepAiding::Truth, aided_bw, None, None)));
    }
    Ok(v.into_iter()
        .map(|(r, x)| (r, x.normalised(&base)))
        .collect())
}

/// The oscillators of the J/S curves: asked for, or the scenario's own and tcxo, ocxo,
/// ideal where the scenario loader knows the key (a note says when it does not).
fn oscillators(req: &PaperRequest, notes: &mut Vec<String>) -> Vec<Option<Oscillator>> {
    if let Some(v) = &req.plan.oscillators {
        return v.iter().copied().map(Some).collect();
    }
    let mut set = req.plan.js_set.clone();
    set.push(keys::set_str(keys::OSCILLATOR, Oscillator::Tcxo.name()));
    match load(jssweep::BASE_SCENARIO, &set) {
        Ok(_) => {
            let own = load(jssweep::BASE_SCENARIO, &req.plan.js_set)
                .map(|s| keys::oscillator_name(&s))
                .unwrap_or_default();
            let mut v = vec![None];
            for o in [Oscillator::Tcxo, Oscillator::Ocxo, Oscillator::Ideal] {
                if o.name() != own {
                    v.push(Some(o));
                }
            }
            v
        }
        Err(e) => {
            notes.push(format!(
                "the oscillator grades were not swept: this build's scenarios have no \
                 `{}` key (the loader says: {e}); the J/S curves use the scenario's own \
                 oscillator only",
                keys::OSCILLATOR
            ));
            vec![None]
        }
    }
}

/// Histogram bins `[lo, hi, fraction]` from an HDR percentile curve `[quantile, us]`:
/// log-spaced, four per decade, over the curve's range; the distribution function between
/// the curve's points is interpolated linearly in log(us).
pub fn histogram_of(curve: &[[f64; 2]]) -> Vec<[f64; 3]> {
    let pts: Vec<(f64, f64)> = curve
        .iter()
        .filter(|p| p[1] > 0.0 && p[0].is_finite() && p[1].is_finite())
        .map(|p| (p[1].ln(), p[0]))
        .collect();
    let (Some(first), Some(last)) = (pts.first(), pts.last()) else {
        return Vec::new();
    };
    let cdf = |x: f64| -> f64 {
        let lx = x.ln();
        if lx < first.0 {
            return 0.0;
        }
        match pts.iter().position(|p| p.0 >= lx) {
            None => last.1,
            Some(0) => first.1,
            Some(i) => {
                let (a, b) = (pts[i - 1], pts[i]);
                let f = if b.0 > a.0 {
                    (lx - a.0) / (b.0 - a.0)
                } else {
                    1.0
                };
                a.1 + f * (b.1 - a.1)
            }
        }
    };
    let lo_k = (first.0.exp().log10() * 4.0).floor() as i64;
    let hi_k = (last.0.exp().log10() * 4.0).ceil().max(lo_k as f64 + 1.0) as i64;
    (lo_k..hi_k)
        .map(|k| {
            let (a, b) = (10f64.powf(k as f64 / 4.0), 10f64.powf((k + 1) as f64 / 4.0));
            let lower = if k == lo_k { 0.0 } else { cdf(a) };
            [a, b, (cdf(b) - lower).max(0.0)]
        })
        .collect()
}

/// The 1, 5 and 15 minute load averages (`/proc/loadavg`), if readable.
pub fn load_average() -> Option<[f64; 3]> {
    let t = std::fs::read_to_string("/proc/loadavg").ok()?;
    let v: Vec<f64> = t
        .split_whitespace()
        .take(3)
        .filter_map(|x| x.parse().ok())
        .collect();
    (v.len() == 3).then(|| [v[0], v[1], v[2]])
}

/// The latency run (real time, event-driven receive, three processes).
fn latency(req: &PaperRequest, term: &AtomicBool) -> anyhow::Result<LatencyFigure> {
    use navbox_runtime::runner::ReceiveMode;
    let sc = load(
        SCENARIO,
        &[
            keys::set(keys::DURATION_S, req.plan.latency_s),
            "mode=\"realtime\"".to_string(),
        ],
    )
    .map_err(|e| anyhow::anyhow!("latency scenario: {e}"))?;
    let dir = req.out_dir.join("latency");
    let r = crate::latency::measure(
        &crate::latency::LatencyRequest {
            scenario: sc,
            modes: vec![ReceiveMode::Event],
            out_dir: dir.clone(),
            bin_dir: req.bin_dir.clone(),
            progress: req.progress,
        },
        term,
    )
    .context("the latency run")?;
    crate::latency::check(&r).context("the latency run")?;
    let proc = dir.join("event").join("proc").join("gnss-receiver.json");
    let text = navbox_common::fsutil::read_input_text(&proc)?;
    let rep: navbox_common::report::ProcessReport =
        serde_json::from_str(&text).with_context(|| proc.display().to_string())?;
    let stage = |key: &str, name: &str, what: &str| LatencyStage {
        stage: name.into(),
        what: what.into(),
        summary_us: rep.latency(key),
        histogram: histogram_of(rep.latency_curves_us.get(key).map_or(&[][..], |v| v)),
    };
    Ok(LatencyFigure {
        scenario: SCENARIO.into(),
        duration_s: req.plan.latency_s,
        receive: "event".into(),
        dir: "latency".into(),
        stages: vec![
            stage(
                "valid_to_rx.aiding",
                "aiding.receiver_received",
                "IMU sample's time of validity -> its aiding taken in by the receiver",
            ),
            stage(
                "valid_to_use.aiding",
                "aiding.applied",
                "IMU sample's time of validity -> its aiding applied to the NCOs",
            ),
            stage(
                "hop.aiding",
                "hop.aiding",
                "aiding published -> received (the iceoryx2 hop as the system sees it)",
            ),
        ],
        command: format!(
            "navbox latency --scenario {SCENARIO} --duration-s {} --receive event",
            req.plan.latency_s
        ),
    })
}

/// What the trajectory of a scenario does, measured from its truth over its first minute:
/// peak acceleration (g) and jerk (g/s), peak angular rate (deg/s), and the largest attitude
/// excursion from the start (deg).
pub fn trajectory_measured(sc: &Scenario) -> anyhow::Result<serde_json::Value> {
    use navbox_common::units::G0_MPS2;
    let traj = navbox_trajectory::build(&sc.trajectory)?;
    let q0 = traj.truth(0.0).q_body_to_ecef;
    let (mut acc, mut jerk, mut rate, mut att) = (0f64, 0f64, 0f64, 0f64);
    for k in 0..=6000 {
        let t = traj.truth(k as f64 * 0.01);
        acc = acc.max(t.acc_ecef_mps2.norm());
        jerk = jerk.max(t.jerk_ecef_mps3.norm());
        rate = rate.max(t.omega_ib_body_radps.norm());
        att = att.max(q0.angle_to(&t.q_body_to_ecef));
    }
    Ok(serde_json::json!({
        "kind": traj.name(),
        "peak_accel_g": acc / G0_MPS2,
        "peak_jerk_gps": jerk / G0_MPS2,
        "peak_rate_dps": rate.to_degrees(),
        "max_attitude_excursion_deg": att.to_degrees(),
    }))
}

/// What a campaign's runs (or one shard's) produced, and how they ran: [`assemble`] makes
/// the report of it. A shard (`--shard i/N`) writes it as `paper-shard.json`, and
/// `navbox merge` joins the shards' and assembles the campaign's report from them.
///
/// **Shards.** The campaign's runs are numbered in the order the cases and their seeds are
/// listed (work item 0 is the first Table 2 seed); shard `i` of `N` runs the items with
/// `k mod N = i`, and its share of the sweeps' combinations the same way (an adaptive
/// sweep's combination is one work item: see `navbox js-sweep --shard`). Shard 0 also runs
/// the digest check (with item 0) and the latency run (a real-time figure of the machine
/// it runs on). What the runs measured does not depend on `N`; how long they took does.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperRuns {
    /// What was run (the kind, navbox, the Table 2 scenario and the [`PaperPlan`]):
    /// shards of one campaign have the same.
    pub campaign: serde_json::Value,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// The command (without `--out`, `--jobs` and `--shard`: where and how it ran is not what
    /// it measured).
    pub command: String,
    /// The runs, in work-item order.
    pub records: Vec<ItemRun>,
    /// The sweeps (a shard's: its combinations' records).
    pub js_sweep: GridReport,
    /// With work item 0.
    pub digest_check: Option<DigestCheck>,
    /// Shard 0's (or the unsharded run's), where `--latency-s` asks for one.
    pub latency: Option<LatencyFigure>,
    pub notes: Vec<String>,
    pub wall: WallTimes,
    pub cpus: usize,
    pub jobs: usize,
    pub load_average_start: Option<[f64; 3]>,
}

/// One run of a campaign: its work item, its record and its time series.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ItemRun {
    pub item: usize,
    pub record: RunRecord,
    pub series: Option<RunSeries>,
}

/// The file a paper shard writes in its `--out` (what `navbox merge` reads).
pub use crate::mc::PAPER_SHARD_FILE as SHARD_FILE;

/// What runs a campaign's runs: the system ([`System`]), or a stand-in in the tests of
/// the orchestration and the merge.
trait Runner: Sync {
    fn latency(&self) -> anyhow::Result<LatencyFigure>;
    /// The digest check on the first seed of `case`; its three-process run's record.
    fn digest_check(&self, case: &CaseDef, item: usize) -> anyhow::Result<(DigestCheck, ItemRun)>;
    /// Seed `seed` of `case`, as three processes or in process.
    fn run(&self, case: &CaseDef, seed: u64, three: bool, item: usize) -> anyhow::Result<ItemRun>;
    /// The sweeps of `combos` (or `shard`'s share).
    fn sweep(
        &self,
        combos: &[Combo],
        settings: &SweepSettings,
        command: &str,
        shard: Option<Shard>,
    ) -> anyhow::Result<GridReport>;
}

/// The real system: three processes (`navbox run`'s launcher path) or in process.
struct System<'a> {
    req: &'a PaperRequest,
    term: &'a AtomicBool,
}

impl System<'_> {
    fn item_run(
        case: &CaseDef,
        sc: &Scenario,
        out: &RunOutput,
        how: &str,
        item: usize,
    ) -> anyhow::Result<ItemRun> {
        let (record, series) = analyse(case, sc, out, how)?;
        Ok(ItemRun {
            item,
            record,
            series,
        })
    }
}

impl Runner for System<'_> {
    fn latency(&self) -> anyhow::Result<LatencyFigure> {
        latency(self.req, self.term)
    }

    fn digest_check(&self, case: &CaseDef, item: usize) -> anyhow::Result<(DigestCheck, ItemRun)> {
        let (req, term) = (self.req, self.term);
        let seed0 = case.seeds[0];
        let sc0 = case.scenario(req, seed0)?;
        if req.progress {
            eprintln!(
                "paper: seed {seed0} of {} on three processes and in process (the digest check{})",
                case.id,
                if req.plan.digest_alone {
                    ", one after the other"
                } else {
                    ", side by side"
                }
            );
        }
        let dir0 = req
            .out_dir
            .join("runs")
            .join(format!("{}-s{seed0}", case.id));
        let (three0, one0) = if req.plan.digest_alone {
            let a = run_three(&sc0, &dir0, req, term)?;
            (a, run_here(&sc0, term)?)
        } else {
            std::thread::scope(|s| {
                let a = s.spawn(|| run_three(&sc0, &dir0, req, term));
                let b = run_here(&sc0, term);
                let a = a
                    .join()
                    .map_err(|_| anyhow::anyhow!("the three-process run's thread panicked"))?;
                anyhow::Ok((a?, b?))
            })?
        };
        let check = DigestCheck {
            alone: req.plan.digest_alone,
            case: case.id.clone(),
            seed: seed0,
            duration_s: sc0.duration_s,
            equal: three0.digest == one0.digest,
            three_process_digest: three0.digest.clone(),
            in_process_digest: one0.digest.clone(),
            three_process_wall_s: three0.wall_s,
            in_process_wall_s: one0.wall_s,
        };
        drop(one0);
        Ok((
            check,
            Self::item_run(case, &sc0, &three0, "three-processes", item)?,
        ))
    }

    fn run(&self, case: &CaseDef, seed: u64, three: bool, item: usize) -> anyhow::Result<ItemRun> {
        let sc = case.scenario(self.req, seed)?;
        if three {
            let dir = self
                .req
                .out_dir
                .join("runs")
                .join(format!("{}-s{seed}", case.id));
            let out = run_three(&sc, &dir, self.req, self.term)?;
            Self::item_run(case, &sc, &out, "three-processes", item)
        } else {
            Self::item_run(case, &sc, &run_here(&sc, self.term)?, "in-process", item)
        }
    }

    fn sweep(
        &self,
        combos: &[Combo],
        settings: &SweepSettings,
        command: &str,
        shard: Option<Shard>,
    ) -> anyhow::Result<GridReport> {
        let b = bar(self.req.progress, 0, "J/S sweeps");
        let grid = jssweep::run_grid_shard(
            combos,
            settings,
            command,
            shard,
            &|d, p| {
                b.set_length(p as u64);
                b.set_position(d as u64);
            },
            self.term,
        )?;
        b.finish_and_clear();
        Ok(grid)
    }
}

/// The sweeps of a request: their combinations (each once), the role of each, and the
/// settings.
struct Sweeps {
    combos: Vec<Combo>,
    role_idx: BTreeMap<String, usize>,
    settings: SweepSettings,
    notes: Vec<String>,
}

fn sweeps_of(req: &PaperRequest) -> anyhow::Result<Sweeps> {
    let mut notes = Vec::new();
    let oscs = oscillators(req, &mut notes);
    let roles = js_combos(req, &oscs)?;
    let settings = SweepSettings {
        signal: Signal::GloL3Oc,
        seeds: req.plan.js_seeds,
        seed0: 1,
        plan: JsPlan::Adaptive {
            step_db: req.plan.js_step_db,
            fine_db: req.plan.js_fine_db,
        },
        jam_s: req.plan.js_jam_s,
        aiding_delay_ms: 1.0,
        threads: req.jobs,
        extra: req.plan.js_set.clone(),
    };
    let mut combos: Vec<Combo> = Vec::new();
    let mut role_idx: BTreeMap<String, usize> = BTreeMap::new();
    for (role, c) in &roles {
        let i = combos.iter().position(|x| x == c).unwrap_or_else(|| {
            combos.push(c.clone());
            combos.len() - 1
        });
        role_idx.insert(role.clone(), i);
    }
    for c in &combos {
        let p = c.default_range_db().0;
        c.scenario(&settings, p, 1)
            .map_err(|e| anyhow::anyhow!("js-sweep: {e}"))?;
    }
    Ok(Sweeps {
        combos,
        role_idx,
        settings,
        notes,
    })
}

/// The campaign of a request ([`PaperRuns::campaign`]): [`crate::mc::campaign_of`] for the
/// first Table 2 scenario (its seed cleared) and the plan.
pub fn campaign(req: &PaperRequest) -> anyhow::Result<serde_json::Value> {
    let case_defs = cases(req);
    let sc0 = case_defs[0].scenario(req, case_defs[0].seeds[0])?;
    let mut c = crate::mc::campaign_of("paper", &sc0);
    c.insert("plan".into(), serde_json::to_value(&req.plan)?);
    Ok(serde_json::Value::Object(c))
}

/// The campaign's runs, numbered (work item, case index, seed, three processes).
fn work_items(case_defs: &[CaseDef]) -> Vec<(usize, usize, u64, bool)> {
    let mut v = Vec::new();
    for (i, c) in case_defs.iter().enumerate() {
        for &seed in &c.seeds {
            v.push((v.len(), i, seed, c.three_processes.contains(&seed)));
        }
    }
    v
}

/// Runs the campaign of `req` (or its `req.shard`) on `runner`: the latency run, the digest
/// check, every other run `jobs` at a time, then the sweeps.
fn run_campaign(
    req: &PaperRequest,
    runner: &dyn Runner,
    term: &AtomicBool,
) -> anyhow::Result<PaperRuns> {
    req.validate()?;
    let t_total = Instant::now();
    let load_average_start = load_average();
    let case_defs = cases(req);
    // Fail fast: every case's scenario, and the sweep's combinations, before any run.
    for c in &case_defs {
        c.scenario(req, c.seeds[0])?;
    }
    let sw = sweeps_of(req)?;
    let campaign = campaign(req)?;
    let mut notes = sw.notes.clone();
    let owns = |k: usize| req.shard.is_none_or(|s| s.owns(k));
    let lead = req.shard.is_none_or(|s| s.index == 0);

    // 1. Latency, alone (nothing else loading the cores).
    let t = Instant::now();
    let latency = if !lead {
        None
    } else if req.plan.latency_s > 0.0 {
        Some(runner.latency()?)
    } else {
        notes.push("no latency run (--latency-s 0)".into());
        None
    };
    let latency_s = t.elapsed().as_secs_f64();

    // 2. The digest check: the first Table 2 seed on three processes and in process (alone,
    // one after the other, unless --quick).
    let t = Instant::now();
    let items = work_items(&case_defs);
    let mut records = Vec::new();
    let digest_check = if owns(0) {
        let (check, r0) = runner.digest_check(&case_defs[0], 0)?;
        records.push(r0);
        Some(check)
    } else {
        None
    };
    let digest_check_s = t.elapsed().as_secs_f64();

    // 3. Every other run, `jobs` at a time.
    let t = Instant::now();
    let jobs: Vec<_> = items
        .iter()
        .filter(|j| j.0 != 0 && owns(j.0))
        .copied()
        .collect();
    let b = bar(req.progress, jobs.len() as u64, "runs");
    let done = AtomicUsize::new(0);
    let results = pool(
        jobs.len(),
        req.jobs,
        &|k| {
            let (item, case, seed, three) = jobs[k];
            runner.run(&case_defs[case], seed, three, item)
        },
        &|k| {
            let (_, case, seed, _) = jobs[k];
            b.set_position(done.fetch_add(1, Ordering::Relaxed) as u64 + 1);
            b.set_message(format!("{} seed {}", case_defs[case].id, seed));
        },
        term,
    )?;
    b.finish_and_clear();
    records.extend(results);
    let runs_s = t.elapsed().as_secs_f64();

    // 4. The sweeps.
    let t = Instant::now();
    let js_sweep = runner.sweep(&sw.combos, &sw.settings, &req.command, req.shard)?;
    let js_sweep_s = t.elapsed().as_secs_f64();
    Ok(PaperRuns {
        campaign,
        shard: req.shard,
        command: req.command.clone(),
        records,
        js_sweep,
        digest_check,
        latency,
        notes,
        wall: WallTimes {
            total_s: t_total.elapsed().as_secs_f64(),
            latency_s,
            digest_check_s,
            runs_s,
            js_sweep_s,
        },
        cpus: std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        jobs: req.jobs,
        load_average_start,
    })
}

/// The report of a whole campaign's runs (`runs` has every work item and the whole sweep),
/// and its time series.
fn assemble(req: &PaperRequest, runs: PaperRuns) -> anyhow::Result<(PaperReport, SeriesFile)> {
    let case_defs = cases(req);
    let sw = sweeps_of(req)?;
    let digest_check = runs
        .digest_check
        .ok_or_else(|| anyhow::anyhow!("no digest check (work item 0's run)"))?;
    let sc0 = case_defs[0].scenario(req, case_defs[0].seeds[0])?;
    let mut series = SeriesFile {
        scenario: SCENARIO.into(),
        runs: Vec::new(),
    };
    let mut records = Vec::with_capacity(runs.records.len());
    for r in runs.records {
        records.push(r.record);
        series.runs.extend(r.series);
    }
    let grid = runs.js_sweep;
    let js_roles: BTreeMap<String, String> = sw
        .role_idx
        .iter()
        .map(|(r, &i)| (r.clone(), grid.combinations[i].id.clone()))
        .collect();
    let three_n = records
        .iter()
        .filter(|r| r.processes == "three-processes")
        .count();
    let processes = ProcessesDone {
        plan: req.plan.processes,
        summary: match req.plan.processes {
            ProcessPlan::All => format!(
                "every seed of every Table 2 column ({}) ran as three processes in lockstep, \
                 {} at a time; the first seed also in process for the digest check; the \
                 beyond-the-paper and deviation cases and the J/S sweeps in process (the \
                 same runner and services)",
                case_defs
                    .iter()
                    .filter(|c| c.kind != CaseKind::Variant)
                    .map(|c| c.id.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                runs.jobs
            ),
            ProcessPlan::First => "the first seed of each Table 2 column ran as three \
                 processes in lockstep, every other run in process (the same runner and \
                 services); the first seed also in process for the digest check"
                .into(),
        },
        three_process_runs: three_n,
        in_process_runs: records.len() - three_n,
        digest_check,
    };
    let mut scenario_resolved = BTreeMap::new();
    if let Ok(v) = serde_json::to_value(&sc0) {
        for k in ["trajectory", "imu", "gnss", "nav"] {
            if let Some(x) = v.get(k) {
                scenario_resolved.insert(k.to_string(), x.clone());
            }
        }
    }
    scenario_resolved.insert("trajectory_measured".into(), trajectory_measured(&sc0)?);
    let mut report = PaperReport {
        navbox_version: env!("CARGO_PKG_VERSION").into(),
        git_commit: env!("NAVBOX_GIT_COMMIT").into(),
        command: runs.command,
        quick: req.plan.quick,
        scenario: SCENARIO.into(),
        scenario_overrides: req.plan.set.clone(),
        scenario_resolved,
        seeds: req.seeds(),
        runs: req.plan.runs,
        table2: table2(&records, &grid, &js_roles),
        attitude_split: BTreeMap::new(),
        convergence_s: Cell::none(""),
        gyro_bias_initial_radps: Cell::none(""),
        gyro_bias_final_radps: Cell::none(""),
        gain_db: Cell::none(""),
        consistency_vel_inside_2sigma: Cell::none(""),
        cases: case_defs,
        processes,
        js_roles,
        js_sweep: grid,
        deviations: Vec::new(),
        beyond: Vec::new(),
        latency: runs.latency,
        figures: Vec::new(),
        bounds: Vec::new(),
        records,
        wall: runs.wall,
        cpus: runs.cpus,
        jobs: runs.jobs,
        load_average_start: runs.load_average_start,
        notes: runs.notes,
    };
    complete(&mut report);
    Ok((report, series))
}

/// Run the paper (or, with `req.shard`, see [`paper_shard`]). Writes every output (also
/// when a bound fails: [`PaperReport::bounds_pass`] says so).
pub fn paper(req: &PaperRequest, term: &AtomicBool) -> anyhow::Result<PaperReport> {
    if req.shard.is_some() {
        anyhow::bail!("a shard of a paper campaign has no report of its own: see paper_shard");
    }
    let _lock = navbox_system::outdir::prepare(&req.out_dir)?;
    let runs = run_campaign(req, &System { req, term }, term)?;
    let total = Instant::now();
    let (mut report, series) = assemble(req, runs)?;
    report.wall.total_s += total.elapsed().as_secs_f64();
    write_report(&report, &series, &req.out_dir)?;
    Ok(report)
}

/// Every output of a campaign's report in `out`: the sweeps' (`js-sweep/`), `paper.json`,
/// `series.json`, the figures and the reports.
pub fn write_report(r: &PaperReport, series: &SeriesFile, out: &Path) -> anyhow::Result<()> {
    jssweep::write_outputs(&r.js_sweep, &out.join("js-sweep"))?;
    crate::paper_report::write_all(r, series, out)
}

/// Run one shard of the paper (`req.shard`) and write its runs in `req.out_dir`
/// ([`SHARD_FILE`], and the three-process runs' directories): `navbox merge` of every shard's
/// makes the campaign's report.
pub fn paper_shard(req: &PaperRequest, term: &AtomicBool) -> anyhow::Result<PaperRuns> {
    if req.shard.is_none() {
        anyhow::bail!("paper_shard needs a shard");
    }
    let _lock = navbox_system::outdir::prepare(&req.out_dir)?;
    let runs = run_campaign(req, &System { req, term }, term)?;
    navbox_common::fsutil::write_atomic(
        &req.out_dir.join(SHARD_FILE),
        serde_json::to_string(&runs)?.as_bytes(),
    )?;
    Ok(runs)
}

/// The request a campaign's runs were made by, from their `campaign` (its plan), to assemble
/// them in `out_dir`.
fn request_of(runs: &PaperRuns, out_dir: &Path) -> anyhow::Result<PaperRequest> {
    let plan: PaperPlan = serde_json::from_value(runs.campaign["plan"].clone())
        .map_err(|e| anyhow::anyhow!("campaign.plan: {e}"))?;
    let mut req = PaperRequest::defaults(plan.quick, out_dir.to_path_buf(), PathBuf::new());
    req.plan = plan;
    req.jobs = runs.jobs;
    req.command = runs.command.clone();
    Ok(req)
}

/// Merges the shards' [`SHARD_FILE`]s (read and checked by
/// [`crate::mc::read_shard_files`]: one campaign, one shard count, each shard once) into
/// the campaign's report: every run of the plan must be there, each in its own shard (else
/// they and their shards are named), the sweeps are merged as `navbox merge` merges a
/// sweep's shards, and the report is assembled from them as the unsharded run assembles
/// its own. What the runs measured is the unsharded campaign's; the wall times are summed
/// over the shards, the latency run and the digest check are shard 0's.
pub fn merge(
    files: &[crate::mc::ShardFile],
    out_dir: &Path,
) -> anyhow::Result<(PaperReport, SeriesFile)> {
    use crate::mc::{Keyed, ShardFile, collect_records, missing_error, shard_count};
    let mut all: Vec<PaperRuns> = Vec::with_capacity(files.len());
    for f in files {
        all.push(
            serde_json::from_value(f.json.clone())
                .map_err(|e| anyhow::anyhow!("{}: not a paper shard: {e}", f.name))?,
        );
    }
    let req = request_of(&all[0], out_dir)?;
    let items = work_items(&cases(&req));
    let case_defs = cases(&req);
    let given = collect_records(files, "records", &|v| {
        let r: ItemRun = serde_json::from_value(v.clone()).map_err(|e| e.to_string())?;
        let what = format!("{} seed {}", r.record.case, r.record.seed);
        match items.get(r.item) {
            Some(&(_, c, seed, _)) if case_defs[c].id == r.record.case && seed == r.record.seed => {
                Ok(Keyed {
                    key: vec![r.item as i64],
                    item: r.item,
                    what,
                })
            }
            _ => Err(format!("{what}: not work item {} of the campaign", r.item)),
        }
    })?;
    let missing: Vec<(String, usize)> = items
        .iter()
        .filter(|(k, ..)| !given.contains_key(&vec![*k as i64]))
        .map(|&(k, c, seed, _)| (format!("{} seed {seed}", case_defs[c].id), k))
        .collect();
    if !missing.is_empty() {
        return Err(missing_error(
            &missing,
            format!("of {} runs", items.len()),
            shard_count(files),
        )
        .into());
    }
    let grids: Vec<ShardFile> = files
        .iter()
        .zip(&all)
        .map(|(f, r)| {
            Ok(ShardFile {
                name: format!("{} (js_sweep)", f.name),
                json: serde_json::to_value(&r.js_sweep)?,
                shard: r.js_sweep.shard,
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let js_sweep = crate::jssweep::merge(&grids)?;
    let lead = all
        .iter()
        .find(|r| r.shard.is_none_or(|s| s.index == 0))
        .ok_or_else(|| {
            anyhow::anyhow!("shard 0 is missing (it holds the digest check and the latency run)")
        })?;
    let mut wall = WallTimes {
        total_s: 0.0,
        latency_s: 0.0,
        digest_check_s: 0.0,
        runs_s: 0.0,
        js_sweep_s: 0.0,
    };
    // Summed in shard order, so the sums (f64) do not depend on the order the shards are
    // given in.
    let mut by_shard: Vec<&PaperRuns> = all.iter().collect();
    by_shard.sort_by_key(|r| r.shard.map_or(0, |s| s.index));
    for r in by_shard {
        wall.total_s += r.wall.total_s;
        wall.latency_s += r.wall.latency_s;
        wall.digest_check_s += r.wall.digest_check_s;
        wall.runs_s += r.wall.runs_s;
        wall.js_sweep_s += r.wall.js_sweep_s;
    }
    let mut notes = lead.notes.clone();
    if files.len() > 1 {
        notes.push(format!(
            "merged from {} shards: the wall times are their sums; the latency run and the \
             digest check are shard 0's",
            files.len()
        ));
    }
    let runs = PaperRuns {
        campaign: lead.campaign.clone(),
        shard: None,
        command: lead.command.clone(),
        records: given
            .into_values()
            .map(|(_, v)| serde_json::from_value(v))
            .collect::<Result<_, _>>()?,
        js_sweep,
        digest_check: lead.digest_check.clone(),
        latency: lead.latency.clone(),
        notes,
        wall,
        cpus: lead.cpus,
        jobs: lead.jobs,
        load_average_start: lead.load_average_start,
    };
    assemble(&req, runs)
}

/// The figures of `records` of `case` by `f`: a cell with the p95 over seeds.
pub fn cell_of(
    records: &[RunRecord],
    case: &str,
    f: &dyn Fn(&RunRecord) -> Option<f64>,
    paper: Option<PaperValue>,
    per_run: &str,
) -> Cell {
    let v: Vec<f64> = records
        .iter()
        .filter(|r| r.case == case)
        .filter_map(f)
        .filter(|x| x.is_finite())
        .collect();
    let d = Dist::of(&v);
    Cell {
        value: d.map(|d| d.p95),
        paper,
        statistic: format!("p95 over {} seeds of {per_run}", v.len()),
        over_seeds: d,
        source: format!("records[case = {case}]"),
        also: BTreeMap::new(),
    }
}

/// A sweep threshold as a cell (the declared-loss criterion; the true slip beside it).
pub fn js_cell(
    grid: &GridReport,
    roles: &BTreeMap<String, String>,
    role: &str,
    paper: Option<PaperValue>,
) -> Cell {
    let Some(c) = roles.get(role).and_then(|id| grid.find(id)) else {
        return Cell {
            paper,
            ..Cell::none(&format!("sweep role `{role}` not run"))
        };
    };
    let mut also = BTreeMap::new();
    also.insert("truth_slip_js_db".into(), c.truth_slip.js_db);
    also.insert("cn0_eff_dbhz".into(), c.declared_loss.cn0_eff_dbhz);
    also.insert("oracle_rule_js_db".into(), c.oracle.rule_js_db);
    also.insert("oracle_mc_js_db".into(), c.oracle.mc_js_db);
    Cell {
        value: c.declared_loss.js_db,
        paper,
        statistic: format!(
            "J/S where the first declared loss of lock per channel-minute crosses {} ({} \
             seeds x {} s jammed per point; {})",
            grid.criteria.rate_per_min,
            grid.settings.seeds,
            grid.settings.jam_s,
            c.declared_loss.note
        ),
        over_seeds: None,
        source: format!("js_sweep.combinations[id = {}]", c.id),
        also,
    }
}

/// Table 2 from the records and the sweep (the one definition of every cell).
pub fn table2(
    records: &[RunRecord],
    grid: &GridReport,
    roles: &BTreeMap<String, String>,
) -> Table2 {
    use paper_figures as pf;
    let pv = |x: Option<f64>| x.map(PaperValue::Value);
    let blk = |b: Option<ErrorBlock>, k: &str, last: bool| -> Option<f64> {
        let b = b?;
        let s = match k {
            "pos" => Some(b.pos_m),
            "vel" => b.vel_mps,
            _ => b.att_arcmin,
        }?;
        Some(if last { s.last } else { s.p95 })
    };
    let integ = |k: &'static str| move |r: &RunRecord| blk(r.integrated, k, false);
    let outage = |k: &'static str| move |r: &RunRecord| blk(r.outage, k, true);
    let free = |k: &'static str| move |r: &RunRecord| blk(r.free_inertial, k, true);
    let over_integrated = "the p95 over time from convergence to the outage (per run)";
    let at_outage_end = "the error at the end of the outage (per run)";
    let at_ins_end = &format!("the error after {INS_ONLY_S} s free-inertial (per run)");
    let over_pvt = &format!(
        "the p95 over time of the receiver's PVT error from {GNSS_SETTLE_S} s to the end (per run)"
    );
    Table2 {
        integrated: Column {
            pos_m: cell_of(
                records,
                "table2",
                &integ("pos"),
                pv(pf::INTEGRATED[0]),
                over_integrated,
            ),
            vel_mps: cell_of(
                records,
                "table2",
                &integ("vel"),
                pv(pf::INTEGRATED[1]),
                over_integrated,
            ),
            att_arcmin: cell_of(
                records,
                "table2",
                &integ("att"),
                pv(pf::INTEGRATED[2]),
                over_integrated,
            ),
            js_db: js_cell(
                grid,
                roles,
                "aided",
                Some(PaperValue::Range(pf::JS_INTEGRATED_DB)),
            ),
        },
        gnss_only: Column {
            pos_m: cell_of(
                records,
                "gnss_only",
                &|r| r.gnss_pvt.map(|p| p.pos_m.p95),
                pv(pf::GNSS_ONLY[0]),
                over_pvt,
            ),
            vel_mps: cell_of(
                records,
                "gnss_only",
                &|r| r.gnss_pvt.map(|p| p.vel_mps.p95),
                pv(pf::GNSS_ONLY[1]),
                over_pvt,
            ),
            att_arcmin: Cell::none("no attitude: a single-antenna receiver (the paper's \"-\")"),
            js_db: js_cell(
                grid,
                roles,
                "unaided",
                Some(PaperValue::Range(pf::JS_GNSS_ONLY_DB)),
            ),
        },
        ins_only: Column {
            pos_m: cell_of(
                records,
                "ins_only",
                &free("pos"),
                pv(pf::INS_ONLY[0]),
                at_ins_end,
            ),
            vel_mps: cell_of(
                records,
                "ins_only",
                &free("vel"),
                pv(pf::INS_ONLY[1]),
                at_ins_end,
            ),
            att_arcmin: cell_of(
                records,
                "ins_only",
                &free("att"),
                pv(pf::INS_ONLY[2]),
                at_ins_end,
            ),
            js_db: Cell::none("no receiver in this mode (the paper's \"-\")"),
        },
        autonomous: Column {
            pos_m: cell_of(
                records,
                "table2",
                &outage("pos"),
                pv(pf::AUTONOMOUS[0]),
                at_outage_end,
            ),
            vel_mps: cell_of(
                records,
                "table2",
                &outage("vel"),
                pv(pf::AUTONOMOUS[1]),
                at_outage_end,
            ),
            att_arcmin: cell_of(
                records,
                "table2",
                &outage("att"),
                pv(pf::AUTONOMOUS[2]),
                at_outage_end,
            ),
            js_db: Cell::none("no GNSS in this mode (the paper's \"-\")"),
        },
    }
}

fn split_of(records: &[RunRecord], case: &str, which: &str) -> AttitudeSplit {
    let pick = |b: &RunRecord| -> Option<ErrorBlock> {
        match which {
            "integrated" => b.integrated,
            "autonomous" => b.outage,
            _ => b.free_inertial,
        }
    };
    let last = which != "integrated";
    let per_run = if last {
        "the error at the end (per run)"
    } else {
        "the p95 over time from convergence to the outage (per run)"
    };
    let get = |f: fn(&ErrorBlock) -> Option<ErrStats>| {
        move |r: &RunRecord| {
            pick(r)
                .and_then(|b| f(&b))
                .map(|s| if last { s.last } else { s.p95 })
        }
    };
    AttitudeSplit {
        att_arcmin: cell_of(records, case, &get(|b| b.att_arcmin), None, per_run),
        att_pivot_axis_arcmin: cell_of(
            records,
            case,
            &get(|b| b.att_pivot_axis_arcmin),
            None,
            per_run,
        ),
        att_about_pivot_arcmin: cell_of(
            records,
            case,
            &get(|b| b.att_about_pivot_arcmin),
            None,
            per_run,
        ),
    }
}

/// A case's usual row figures.
fn case_metrics(records: &[RunRecord], case: &str) -> BTreeMap<String, Cell> {
    let mut m = BTreeMap::new();
    let integ = "the p95 over time from convergence to the outage (per run)";
    m.insert(
        "integrated_vel_mps".into(),
        cell_of(
            records,
            case,
            &|r| r.integrated.and_then(|b| b.vel_mps).map(|s| s.p95),
            None,
            integ,
        ),
    );
    m.insert(
        "integrated_pos_m".into(),
        cell_of(
            records,
            case,
            &|r| r.integrated.map(|b| b.pos_m.p95),
            None,
            integ,
        ),
    );
    m.insert(
        "outage_pos_m".into(),
        cell_of(
            records,
            case,
            &|r| r.outage.map(|b| b.pos_m.last),
            None,
            "the position error at the end of the outage (per run)",
        ),
    );
    m.insert(
        "outage_vel_mps".into(),
        cell_of(
            records,
            case,
            &|r| r.outage.and_then(|b| b.vel_mps).map(|s| s.last),
            None,
            "the velocity error at the end of the outage (per run)",
        ),
    );
    m.insert(
        "losses_of_lock".into(),
        cell_of(
            records,
            case,
            &|r| Some(r.tracking.losses_of_lock as f64),
            None,
            "the losses of lock before the outage (per run)",
        ),
    );
    m.insert(
        "aided_fraction".into(),
        cell_of(
            records,
            case,
            &|r| Some(r.tracking.aided_fraction),
            None,
            "the fraction of channel status samples tracking aided before the outage (per run)",
        ),
    );
    m.insert(
        "vel_rejected_chi2".into(),
        cell_of(
            records,
            case,
            &|r| Some(r.nav.vel_rejected_chi2 as f64),
            None,
            "the GNSS velocities the EKF's chi-square gate rejected (per run)",
        ),
    );
    m
}

fn case_row(r: &PaperReport, case: &str) -> Row {
    let def = r.cases.iter().find(|c| c.id == case);
    Row {
        id: case.into(),
        title: def.map_or(case.to_string(), |d| d.title.clone()),
        source: format!("records[case = {case}]"),
        metrics: case_metrics(&r.records, case),
        command: def.map_or(String::new(), |d| d.command.clone()),
    }
}

fn baseline_row(r: &PaperReport, seeds: &[u64]) -> Row {
    let records: Vec<RunRecord> = r
        .records
        .iter()
        .filter(|x| x.case == "table2" && seeds.contains(&x.seed))
        .cloned()
        .collect();
    let def = r.cases.iter().find(|c| c.id == "table2");
    Row {
        id: "baseline".into(),
        title: format!(
            "the Table 2 runs of the same seeds ({})",
            seeds
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        source: "records[case = table2]".into(),
        metrics: case_metrics(&records, "table2"),
        command: def.map_or(String::new(), |d| d.command.clone()),
    }
}

fn js_row(r: &PaperReport, role: &str, title: &str) -> Option<Row> {
    let id = r.js_roles.get(role)?;
    let c = r.js_sweep.find(id)?;
    let mut m = BTreeMap::new();
    m.insert(
        "js_db".into(),
        js_cell(
            &r.js_sweep,
            &r.js_roles,
            role,
            c.oracle.paper_js_db.map(PaperValue::Range),
        ),
    );
    let mut t = Cell::none("the same runs by the true-slip criterion");
    t.value = c.truth_slip.js_db;
    t.source = format!("js_sweep.combinations[id = {id}]");
    m.insert("truth_slip_js_db".into(), t);
    let mut rule = Cell::none("the oracle's rule 3 sigma + theta_e <= 90 deg (no oscillator)");
    rule.value = c.oracle.rule_js_db;
    rule.source = format!("js_sweep.combinations[id = {id}].oracle");
    m.insert("oracle_rule_js_db".into(), rule);
    Some(Row {
        id: role.into(),
        title: title.into(),
        source: format!("js_sweep.combinations[id = {id}]"),
        metrics: m,
        command: c.command.clone(),
    })
}

/// A short description of the scenario value at `key` (for the sections' words).
fn resolved_text(r: &PaperReport, section: &str, pointer: &str) -> String {
    r.scenario_resolved
        .get(section)
        .and_then(|v| v.pointer(pointer))
        .map_or("?".into(), |v| v.to_string())
}

/// A number of the resolved scenario, as the report prints it.
fn resolved_num(r: &PaperReport, section: &str, pointer: &str) -> String {
    r.scenario_resolved
        .get(section)
        .and_then(|v| v.pointer(pointer))
        .and_then(|v| v.as_f64())
        .map_or("?".into(), crate::paper_report::num)
}

/// Fill everything computed from the records and the sweep: the attitude split, the
/// figures of the text, the deviation and beyond sections, the bounds, the figure list.
pub fn complete(r: &mut PaperReport) {
    use paper_figures as pf;
    let rec = r.records.clone();
    for (k, case) in [
        ("integrated", "table2"),
        ("autonomous", "table2"),
        ("ins_only", "ins_only"),
    ] {
        r.attitude_split.insert(k.into(), split_of(&rec, case, k));
    }
    r.convergence_s = cell_of(
        &rec,
        "table2",
        &|x| x.convergence_s,
        Some(PaperValue::Range(pf::CONVERGENCE_S)),
        "the convergence time (per run: the end of the last 1-s window before the outage \
         whose mean velocity error exceeds 1.5 x the RMS of the last 50 s)",
    );
    r.gyro_bias_initial_radps = cell_of(
        &rec,
        "table2",
        &|x| x.gyro_bias_error.map(|g| g.initial_radps),
        Some(PaperValue::Value(pf::GYRO_BIAS_INITIAL_RADPS)),
        "|true gyro bias| at t = 0, the estimate's initial error (per run)",
    );
    r.gyro_bias_final_radps = cell_of(
        &rec,
        "table2",
        &|x| x.gyro_bias_error.map(|g| g.final_radps),
        Some(PaperValue::Value(pf::GYRO_BIAS_FINAL_RADPS)),
        "|estimate - truth| at the end of the integrated phase, the truth at the same instant (per run)",
    );
    r.consistency_vel_inside_2sigma = cell_of(
        &rec,
        "table2",
        &|x| x.vel_inside_2sigma_fraction,
        None,
        "the fraction of 1-Hz epochs from 30 s to the outage with every ECEF velocity error \
         inside the filter's +-2 sigma (0.95^3 = 0.86 for independent Gaussian axes)",
    );
    let a = r.table2.integrated.js_db.value;
    let u = r.table2.gnss_only.js_db.value;
    r.gain_db = Cell {
        value: a.zip(u).map(|(a, u)| a - u),
        paper: Some(PaperValue::Value(pf::GAIN_DB)),
        statistic: "the integrated column's J/S threshold minus the GNSS-only column's".into(),
        over_seeds: None,
        source: format!(
            "js_sweep.combinations[id = {}] - [id = {}]",
            r.js_roles.get("aided").map_or("?", String::as_str),
            r.js_roles.get("unaided").map_or("?", String::as_str)
        ),
        also: BTreeMap::new(),
    };
    let beyond_seeds: Vec<u64> = r
        .cases
        .iter()
        .find(|c| c.kind == CaseKind::Variant)
        .map_or(Vec::new(), |c| c.seeds.clone());
    let has_case = |r: &PaperReport, id: &str| r.cases.iter().any(|c| c.id == id);
    let quick_note = "not run with --quick".to_string();

    // Deviations from the paper, each with a measurement.
    let mut dev = Vec::new();
    {
        let mut rows = vec![baseline_row(r, &beyond_seeds)];
        let mut notes = Vec::new();
        if has_case(r, "no-attitude-motion") {
            rows.push(case_row(r, "no-attitude-motion"));
        } else {
            notes.push(format!("the run without attitude motion: {quick_note}"));
        }
        dev.push(Section {
            id: "trajectory".into(),
            title: "Trajectory definition".into(),
            paper: "a sinusoidal trajectory of 50 g peak acceleration and 50 g/s peak jerk; \
                    no attitude motion is given"
                .into(),
            navbox: format!(
                "`{}`: a linear sinusoid with roll/pitch/yaw oscillations that make the \
                 sensor errors observable (our reading); measured over its first minute: \
                 peak acceleration {} g, peak jerk {} g/s, peak angular rate {} deg/s, \
                 attitude up to {} deg from the start",
                resolved_text(r, "trajectory_measured", "/kind").trim_matches('"'),
                resolved_num(r, "trajectory_measured", "/peak_accel_g"),
                resolved_num(r, "trajectory_measured", "/peak_jerk_gps"),
                resolved_num(r, "trajectory_measured", "/peak_rate_dps"),
                resolved_num(r, "trajectory_measured", "/max_attitude_excursion_deg"),
            ),
            rows,
            notes,
        });
    }
    {
        let mut rows = Vec::new();
        for (role, id) in r.js_roles.clone() {
            if let Some(o) = role
                .strip_prefix("aided:")
                .or_else(|| (role == "aided").then_some(""))
            {
                let osc = r
                    .js_sweep
                    .find(&id)
                    .map_or(o.to_string(), |c| c.oscillator.clone());
                rows.extend(js_row(r, &role, &format!("EKF-aided, oscillator {osc}")));
            }
        }
        rows.extend(js_row(
            r,
            "truth",
            "truth-aided (the loops' limit), the scenario's oscillator",
        ));
        let mut notes: Vec<String> = r
            .notes
            .iter()
            .filter(|n| n.contains("oscillator"))
            .cloned()
            .collect();
        if !r.js_roles.contains_key("truth") {
            notes.push(format!("the truth-aided sweep: {quick_note}"));
        }
        dev.push(Section {
            id: "oscillator".into(),
            title: "Oscillator".into(),
            paper: "a Wiener-frequency oscillator with S = 11 (the paper writes rad^2/s^2; \
                    Allan deviation ~1e-10 at 1 s); how the receiver handled its clock is not \
                    said"
                .into(),
            navbox: format!(
                "the receiver clock of the scenario: {}, clock aiding {}",
                resolved_text(r, "gnss", "/signals/clock"),
                resolved_text(r, "gnss", "/tracking/clock_aiding")
            ),
            rows,
            notes,
        });
    }
    for (id, title, paper, ours, roles) in [
        (
            "discriminator",
            "Discriminator",
            "coherent tracking of the L3OC pilot (\"the non-coherent mode was not used\"); \
             the discriminator is not named",
            format!(
                "pilot PLL discriminator {}; the alternative measured beside it",
                resolved_text(r, "gnss", "/tracking/pll/discriminator_pilot")
            ),
            vec![
                ("unaided", "unaided, the scenario's discriminator"),
                (
                    "unaided-alt-discriminator",
                    "unaided, the alternative discriminator",
                ),
                ("aided", "EKF-aided, the scenario's discriminator"),
                (
                    "aided-alt-discriminator",
                    "EKF-aided, the alternative discriminator",
                ),
            ],
        ),
        (
            "jammer-q",
            "Jammer spectral separation Q",
            "not stated (J/S thresholds only)",
            "Q = 2 (broadband noise) for Table 2; Q = 1 (narrowband) beside it: at a fixed \
             (C/N0)_eff a J/S is worth Q times more"
                .to_string(),
            vec![
                ("unaided", "unaided, Q = 2"),
                ("unaided-q1", "unaided, Q = 1"),
                ("aided", "EKF-aided, Q = 2"),
                ("aided-q1", "EKF-aided, Q = 1"),
            ],
        ),
        (
            "lock-criterion",
            "Lock criterion",
            "not stated; the oracle's rule for a pure PLL is 3 sigma + theta_e <= 90 deg",
            "the declared loss of lock (the receiver's lock detectors) at 1 first loss per \
             channel-minute; beside it, from the same runs, the true slip (simulation truth, \
             half a cycle on 200 ms means) at the same rate, and the rule"
                .to_string(),
            vec![("unaided", "unaided"), ("aided", "EKF-aided")],
        ),
    ] {
        let mut rows = Vec::new();
        let mut notes = Vec::new();
        for (role, t) in roles {
            match js_row(r, role, t) {
                Some(x) => rows.push(x),
                None => notes.push(format!("{t}: {quick_note}")),
            }
        }
        if id == "lock-criterion" {
            notes.extend(r.js_sweep.notes.iter().cloned());
        }
        dev.push(Section {
            id: id.into(),
            title: title.into(),
            paper: paper.into(),
            navbox: ours,
            rows,
            notes,
        });
    }
    r.deviations = dev;

    // Beyond the paper.
    let mut beyond = Vec::new();
    for (id, title, paper, ours, cases) in [
        (
            "delay",
            "Receiver delay",
            "not modelled (a stated gap)",
            "the PVT is fused at its time of validity on a snapshot of the filter, the \
             samples since predicted again; the naive scheme fuses it at arrival",
            vec!["delay-100ms", "delay-100ms-at-arrival"],
        ),
        (
            "lever-arm",
            "Antenna lever arm",
            "not modelled (a stated gap)",
            "the nav computer moves the solution to the antenna (position, velocity) and the \
             aiding with it; uncompensated it assumes the antenna at the IMU",
            vec!["lever-1.5m", "lever-1.5m-uncompensated"],
        ),
        (
            "aiding-latency",
            "Aiding latency compensation",
            "the aiding's timing is not discussed",
            "each aiding message carries its time of validity and the receiver extrapolates \
             it (position, velocity, acceleration, jerk) to each correlation interval; \
             without it the aiding is used as if current",
            vec!["aiding-not-extrapolated"],
        ),
    ] {
        let mut rows = vec![baseline_row(r, &beyond_seeds)];
        let mut notes = Vec::new();
        for c in cases {
            if has_case(r, c) {
                rows.push(case_row(r, c));
            } else {
                notes.push(format!("case {c}: {quick_note}"));
            }
        }
        if id == "aiding-latency" {
            rows.extend(js_row(
                r,
                "aided",
                "J/S threshold, EKF-aided, with extrapolation",
            ));
            match js_row(
                r,
                "aided-no-extrapolation",
                "J/S threshold, EKF-aided, aiding used as if current",
            ) {
                Some(x) => rows.push(x),
                None => notes.push(format!("the sweep without extrapolation: {quick_note}")),
            }
        }
        beyond.push(Section {
            id: id.into(),
            title: title.into(),
            paper: paper.into(),
            navbox: ours.into(),
            rows,
            notes,
        });
    }
    {
        let mut rows = Vec::new();
        for (role, id) in r.js_roles.clone() {
            let Some(c) = r.js_sweep.find(&id) else {
                continue;
            };
            let osc = c.oscillator.clone();
            let base = role.split(':').next().unwrap_or("");
            let title = match base {
                "unaided" if c.combo.jammer_q == 2.0 && c.combo.discriminator.is_none() => {
                    format!("unaided, oscillator {osc}")
                }
                "aided" if c.combo.jammer_q == 2.0 && c.combo.discriminator.is_none() => {
                    format!("EKF-aided, clock estimated once, oscillator {osc}")
                }
                "aided-0.7hz" => {
                    format!("EKF-aided at 0.7 Hz, clock estimated once, oscillator {osc}")
                }
                "aided-clock-none" => format!(
                    "EKF-aided, no clock estimate ({} Hz per channel), oscillator {osc}",
                    c.combo.pll_bw_hz
                ),
                _ => continue,
            };
            rows.extend(js_row(r, &role, &title));
        }
        let mut notes: Vec<String> = r
            .notes
            .iter()
            .filter(|n| n.contains("oscillator"))
            .cloned()
            .collect();
        if !r.js_roles.keys().any(|k| k.starts_with("aided-clock-none")) {
            notes.push(format!("the sweeps without a clock estimate: {quick_note}"));
        }
        beyond.push(Section {
            id: "oscillator-and-clock".into(),
            title: "Oscillator grades; the clock estimated once vs per channel".into(),
            paper: "one oscillator; the clock estimate is not discussed".into(),
            navbox: format!(
                "the receiver clock estimated once for all channels ({} = {}) and fed to every \
                 aided loop, or not at all (each aided channel then tracks it itself at \
                 aided_without_clock_bw_hz)",
                keys::CLOCK_AIDING,
                resolved_text(r, "gnss", "/tracking/clock_aiding")
            ),
            rows,
            notes,
        });
    }
    r.beyond = beyond;

    // The bounds.
    let t = &r.table2;
    let ratio = t
        .ins_only
        .pos_m
        .value
        .zip(t.autonomous.pos_m.value)
        .map(|(a, b)| a / b.max(1e-9));
    let bias = r
        .gyro_bias_final_radps
        .value
        .zip(r.gyro_bias_initial_radps.over_seeds.map(|d| d.p50))
        .map(|(f, i)| f / i.max(1e-30));
    let bounds = vec![
        (
            "table2.integrated.vel_mps",
            t.integrated.vel_mps.value,
            "<",
            0.01,
        ),
        (
            "table2.integrated.pos_m",
            t.integrated.pos_m.value,
            "<",
            0.5,
        ),
        (
            "table2.integrated.att_arcmin",
            t.integrated.att_arcmin.value,
            "<",
            10.0,
        ),
        (
            "table2.autonomous.pos_m",
            t.autonomous.pos_m.value,
            "<",
            100.0,
        ),
        (
            "table2.autonomous.vel_mps",
            t.autonomous.vel_mps.value,
            "<",
            0.5,
        ),
        ("table2.gnss_only.pos_m", t.gnss_only.pos_m.value, "<", 5.0),
        (
            "table2.gnss_only.vel_mps",
            t.gnss_only.vel_mps.value,
            "<",
            2.0,
        ),
        (
            "table2.ins_only.pos_m / table2.autonomous.pos_m",
            ratio,
            ">",
            2.0,
        ),
        ("convergence_s", r.convergence_s.value, "<", 300.5),
        (
            "gyro_bias_final_radps / p50 of gyro_bias_initial_radps",
            bias,
            "<",
            0.5,
        ),
        ("table2.gnss_only.js_db", t.gnss_only.js_db.value, ">", 44.0),
        ("table2.gnss_only.js_db", t.gnss_only.js_db.value, "<", 56.0),
        (
            "gain_db (aided - unaided J/S threshold)",
            r.gain_db.value,
            ">",
            8.0,
        ),
        (
            "processes.digest_check (three-process digest == in-process digest: 1)",
            Some(f64::from(u8::from(r.processes.digest_check.equal))),
            ">",
            0.5,
        ),
    ]
    .into_iter()
    .map(|(what, value, op, bound)| Bound {
        what: what.into(),
        pass: value.is_some_and(|v| if op == "<" { v < bound } else { v > bound }),
        value,
        op: op.into(),
        bound,
    })
    .collect::<Vec<_>>();
    r.bounds = bounds;
    r.figures = crate::paper_report::figure_list(r);
}

/// Compute everything that is computed from the records and the sweep again (Table 2 and
/// what `complete` fills): after records of several campaigns were merged, or to render
/// an older `paper.json` with this build's definitions.
pub fn recompute(r: &mut PaperReport) {
    r.table2 = table2(&r.records, &r.js_sweep, &r.js_roles);
    complete(r);
}

/// Read `paper.json` and `series.json` back from a paper output directory.
pub fn read_back(dir: &Path) -> anyhow::Result<(PaperReport, SeriesFile)> {
    let read = |name: &str| -> anyhow::Result<String> {
        let p = dir.join(name);
        navbox_common::fsutil::read_input_text(&p)
            .map_err(|e| anyhow::anyhow!("{}: {}", p.display(), e.source))
    };
    let report: PaperReport = serde_json::from_str(&read("paper.json")?)
        .with_context(|| format!("{}", dir.join("paper.json").display()))?;
    let series: SeriesFile = serde_json::from_str(&read("series.json")?)
        .with_context(|| format!("{}", dir.join("series.json").display()))?;
    Ok((report, series))
}

/// `navbox paper --render DIR`: Table 2 and every figure computed again from `DIR`'s
/// `paper.json` and `series.json`, and the reports and figures written again.
pub fn render_again(dir: &Path) -> anyhow::Result<()> {
    let (mut r, s) = read_back(dir)?;
    recompute(&mut r);
    crate::paper_report::write_all(&r, &s, dir)?;
    say!(
        "navbox paper: Table 2 and every figure computed again from the {} records; \
         paper.json, report.md, report.html and {} figures written in {}",
        r.records.len(),
        r.figures.len(),
        dir.display()
    );
    Ok(())
}

/// `navbox paper`: [`paper`], then Table 2 beside the paper's, the bounds and where the
/// outputs are printed; an error when a documented bound is missed.
pub fn command(req: &PaperRequest, term: &AtomicBool) -> anyhow::Result<()> {
    if let Some(sh) = req.shard {
        let r = paper_shard(req, term).context("navbox paper")?;
        say!(
            "navbox paper: shard {}/{}: {} runs and {} sweep runs in {:.0} s wall; {} written \
             (navbox merge joins it with the other shards' into the campaign's report)",
            sh.index,
            sh.count,
            r.records.len(),
            r.js_sweep.records.len(),
            r.wall.total_s,
            req.out_dir.join(SHARD_FILE).display()
        );
        return Ok(());
    }
    let r = paper(req, term).context("navbox paper")?;
    print_report(&r, &req.out_dir)
}

/// Table 2 of `r` beside the paper's, the bounds and where the outputs (in `out`) are
/// printed; an error when a documented bound is missed.
pub fn print_report(r: &PaperReport, out: &Path) -> anyhow::Result<()> {
    let t = &r.table2;
    say!(
        "navbox paper{}: {} seeds per column, {:.0} s wall; Table 2 (navbox / paper):",
        if r.quick { " --quick" } else { "" },
        r.runs,
        r.wall.total_s
    );
    let f = |c: &Cell| c.value.map_or("-".to_string(), crate::paper_report::num);
    let p = |c: &Cell| match c.paper {
        None => "-".to_string(),
        Some(PaperValue::Value(v)) => crate::paper_report::num(v),
        Some(PaperValue::Range([x, y])) => format!(
            "{}..{}",
            crate::paper_report::num(x),
            crate::paper_report::num(y)
        ),
    };
    say!(
        "  {:<12} {:>22} {:>22} {:>22} {:>22}",
        "",
        "integrated",
        "GNSS only",
        "INS only",
        "autonomous"
    );
    for (name, k) in [
        ("pos_m", 0),
        ("vel_mps", 1),
        ("att_arcmin", 2),
        ("js_db", 3),
    ] {
        let cell = |c: &Column| {
            let x = [&c.pos_m, &c.vel_mps, &c.att_arcmin, &c.js_db][k];
            format!("{} / {}", f(x), p(x))
        };
        say!(
            "  {:<12} {:>22} {:>22} {:>22} {:>22}",
            name,
            cell(&t.integrated),
            cell(&t.gnss_only),
            cell(&t.ins_only),
            cell(&t.autonomous)
        );
    }
    say!(
        "  convergence {} s, gain {} dB, digest check {}",
        f(&r.convergence_s),
        f(&r.gain_db),
        if r.processes.digest_check.equal {
            "equal"
        } else {
            "DIFFERENT"
        }
    );
    for b in &r.bounds {
        say!(
            "  {} {} {} {}: {}",
            if b.pass { "pass" } else { "FAIL" },
            b.what,
            b.op,
            crate::paper_report::num(b.bound),
            b.value.map_or("-".to_string(), crate::paper_report::num)
        );
    }
    say!(
        "  outputs in {} (report.html, report.md, paper.json)",
        out.display()
    );
    if !r.bounds_pass() {
        anyhow::bail!(
            "a bound was missed (see the Bounds section of {})",
            out.join("report.md").display()
        );
    }
    Ok(())
}

/// A made-up run of seed `seed` of case `c` (the `ci`-th): figures that differ by case and
/// seed.
#[cfg(test)]
pub(crate) fn synthetic_run(c: &CaseDef, ci: usize, seed: u64) -> (RunRecord, Option<RunSeries>) {
    let es = |base: f64| ErrStats::of(&[base, 2.0 * base, 1.5 * base]);
    let block = |base: f64| ErrorBlock {
        pos_m: es(base * 10.0),
        pos_horizontal_m: es(base * 8.0),
        vel_mps: Some(es(base * 0.1)),
        att_arcmin: Some(es(base)),
        att_pivot_axis_arcmin: Some(es(base * 0.2)),
        att_about_pivot_arcmin: Some(es(base * 0.9)),
    };
    let k = seed as f64 + ci as f64 * 0.1;
    let ekf = c.kind != CaseKind::InsOnly;
    let record = RunRecord {
        case: c.id.clone(),
        seed,
        processes: if c.three_processes.contains(&seed) {
            "three-processes".into()
        } else {
            "in-process".into()
        },
        digest: format!("d{seed}"),
        wall_s: 30.0 + k,
        duration_s: 900.0,
        integrated: ekf.then(|| block(0.01 * k)),
        outage: (c.kind != CaseKind::GnssOnly && ekf).then(|| block(1.0 * k)),
        free_inertial: (!ekf).then(|| block(50.0 * k)),
        gnss_pvt: Some(PvtErrors {
            from_s: 10.0,
            to_s: 300.0,
            fixes: 2900,
            fix_rate: 1.0,
            pos_m: es(0.2 * k),
            vel_mps: es(0.1 * k),
        }),
        convergence_s: ekf.then_some(280.0 + k),
        gyro_bias_error: ekf.then_some(GyroBiasError {
            initial_radps: 8e-7 * k,
            final_radps: 4e-8 * k,
            final_t_s: 300.0,
        }),
        vel_inside_2sigma_fraction: ekf.then_some(0.8 + 0.01 * k),
        tracking: TrackingCounts::default(),
        nav: NavCounts::default(),
    };
    let series = (c.kind == CaseKind::Table2).then(|| {
        let n = 900;
        let t_s: Vec<f64> = (0..n).map(f64::from).collect();
        RunSeries {
            case: c.id.clone(),
            seed,
            vel_err_ecef_mps: t_s
                .iter()
                .map(|t| [0.1 / (1.0 + t), -0.05 / (1.0 + t), 0.002])
                .collect(),
            vel_sigma_ecef_mps: t_s.iter().map(|t| [0.1 / (1.0 + t).sqrt(); 3]).collect(),
            vel_err_mps: t_s.iter().map(|t| 0.1 / (1.0 + t)).collect(),
            pos_err_m: t_s
                .iter()
                .map(|t| if *t > 300.0 { (t - 300.0) * 0.02 } else { 0.05 })
                .collect(),
            att_err_arcmin: vec![0.3; n as usize],
            gyro_bias_err_radps: t_s[..300].iter().map(|t| 8e-7 / (1.0 + t / 30.0)).collect(),
            t_s,
        }
    });
    (record, series)
}

/// A made-up latency figure.
#[cfg(test)]
pub(crate) fn synthetic_latency() -> LatencyFigure {
    use navbox_common::report::LatencySummary;
    LatencyFigure {
        scenario: SCENARIO.into(),
        duration_s: 10.0,
        receive: "event".into(),
        dir: "latency".into(),
        stages: vec![LatencyStage {
            stage: "aiding.receiver_received".into(),
            what: "IMU -> receiver".into(),
            summary_us: LatencySummary {
                count: 1000,
                p50: 120.0,
                p99: 800.0,
                p999: 1500.0,
                max: 2100.0,
            },
            histogram: histogram_of(&[[0.5, 120.0], [0.99, 800.0], [1.0, 2100.0]]),
        }],
        command: "navbox latency".into(),
    }
}

/// A report of made-up runs (for the rendering tests): every Table 2 column, the
/// variants, a sweep with the main roles.
#[cfg(test)]
pub(crate) fn synthetic() -> (PaperReport, SeriesFile) {
    use crate::jssweep::{
        ComboReport, Criteria, CurvePoint, OracleFigures, Threshold, WindowStats,
    };
    let req = PaperRequest::defaults(false, PathBuf::from("/nonexistent"), PathBuf::new());
    let mut req = req;
    req.plan.runs = 3;
    req.plan.beyond_runs = 2;
    let defs = cases(&req);
    let mut records = Vec::new();
    let mut series = SeriesFile {
        scenario: SCENARIO.into(),
        runs: Vec::new(),
    };
    for (ci, c) in defs.iter().enumerate() {
        for &seed in &c.seeds {
            let (r, s) = synthetic_run(c, ci, seed);
            records.push(r);
            series.runs.extend(s);
        }
    }
    let curve = |lo: f64| -> Vec<CurvePoint> {
        (0..5)
            .map(|i| {
                let js = lo + 2.0 * i as f64;
                let rate = 10f64.powf((js - lo - 5.0) / 2.0);
                CurvePoint {
                    js_db: js,
                    cn0_eff_dbhz: 30.0 - js / 3.0,
                    first_loss_rate_per_min: Some(rate),
                    first_slip_rate_per_min: Some(rate * 0.7),
                    lock_fraction: 1.0,
                    aided_fraction: 0.5,
                    window: WindowStats::default(),
                    runs: 3,
                }
            })
            .collect()
    };
    let roles = [
        ("unaided", SweepAiding::None, 42.0, 44.0),
        ("aided", SweepAiding::Ins, 1.0, 56.0),
    ];
    let settings = SweepSettings {
        signal: Signal::GloL3Oc,
        seeds: 3,
        seed0: 1,
        plan: JsPlan::Adaptive {
            step_db: 2.0,
            fine_db: 1.0,
        },
        jam_s: 30.0,
        aiding_delay_ms: 1.0,
        threads: 2,
        extra: Vec::new(),
    };
    let mut js_roles = BTreeMap::new();
    let combinations = roles
        .iter()
        .map(|(role, aiding, bw, lo)| {
            let combo = Combo {
                aiding: *aiding,
                pll_bw_hz: *bw,
                oscillator: None,
                discriminator: None,
                clock: None,
                jammer_q: 2.0,
                extrapolation: true,
            };
            let id = format!("{role}-combo");
            js_roles.insert(role.to_string(), id.clone());
            ComboReport {
                id,
                bandwidth_key: combo.bandwidth_key().into(),
                command: jssweep::combo_command(&combo, &settings),
                t_on_s: combo.t_on_s(),
                combo,
                resolved: BTreeMap::new(),
                oscillator: "wiener-s11".into(),
                discriminator: "normalised-coherent".into(),
                curve: curve(*lo),
                declared_loss: Threshold {
                    js_db: Some(lo + 5.3),
                    cn0_eff_dbhz: Some(20.0 - lo / 10.0),
                    note: "between".into(),
                },
                truth_slip: Threshold {
                    js_db: Some(lo + 5.9),
                    cn0_eff_dbhz: Some(19.0 - lo / 10.0),
                    note: "between".into(),
                },
                oracle: OracleFigures {
                    rule_js_db: Some(lo + 6.8),
                    rule_cn0_eff_dbhz: Some(22.3),
                    mc_js_db: Some(lo + 4.85),
                    mc_source: Some("oracle".into()),
                    paper_js_db: Some([lo + 6.0, lo + 8.0]),
                },
                runs: 15,
            }
        })
        .collect();
    let grid = GridReport {
        base_scenario: jssweep::BASE_SCENARIO.into(),
        settings,
        criteria: Criteria {
            rate_per_min: 1.0,
            declared_loss: "declared".into(),
            truth_slip: "truth".into(),
        },
        combinations,
        truth_slip_events: 12,
        notes: Vec::new(),
        command: "navbox paper".into(),
        runs: 30,
        campaign: serde_json::Value::Null,
        shard: None,
        records: Vec::new(),
        wall_s: 100.0,
    };
    let sc = load(SCENARIO, &[]).unwrap();
    let mut scenario_resolved = BTreeMap::new();
    let v = serde_json::to_value(&sc).unwrap();
    for k in ["trajectory", "imu", "gnss", "nav"] {
        scenario_resolved.insert(k.to_string(), v[k].clone());
    }
    scenario_resolved.insert(
        "trajectory_measured".into(),
        trajectory_measured(&sc).unwrap(),
    );
    let mut r = PaperReport {
        navbox_version: "0.1.0".into(),
        git_commit: "abc".into(),
        command: "navbox paper".into(),
        quick: false,
        scenario: SCENARIO.into(),
        scenario_overrides: Vec::new(),
        scenario_resolved,
        seeds: req.seeds(),
        runs: req.plan.runs,
        table2: table2(&records, &grid, &js_roles),
        attitude_split: BTreeMap::new(),
        convergence_s: Cell::none(""),
        gyro_bias_initial_radps: Cell::none(""),
        gyro_bias_final_radps: Cell::none(""),
        gain_db: Cell::none(""),
        consistency_vel_inside_2sigma: Cell::none(""),
        cases: defs,
        processes: ProcessesDone {
            plan: ProcessPlan::All,
            summary: "every seed".into(),
            three_process_runs: 9,
            in_process_runs: 4,
            digest_check: DigestCheck {
                alone: true,
                case: "table2".into(),
                seed: 1,
                duration_s: 900.0,
                three_process_digest: "d1".into(),
                in_process_digest: "d1".into(),
                equal: true,
                three_process_wall_s: 41.5,
                in_process_wall_s: 27.25,
            },
        },
        js_roles,
        js_sweep: grid,
        deviations: Vec::new(),
        beyond: Vec::new(),
        latency: Some(synthetic_latency()),
        figures: Vec::new(),
        bounds: Vec::new(),
        records,
        wall: WallTimes {
            total_s: 1234.5,
            latency_s: 12.5,
            digest_check_s: 70.25,
            runs_s: 800.75,
            js_sweep_s: 350.5,
        },
        cpus: 2,
        jobs: 2,
        load_average_start: Some([1.5, 1.25, 0.75]),
        notes: vec!["a note".into()],
    };
    complete(&mut r);
    (r, series)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Nearest-rank: over 30 values the p95 is the 29th, the p50 the 15th.
    #[test]
    fn distributions_are_nearest_rank() {
        let v: Vec<f64> = (1..=30).map(f64::from).collect();
        let d = Dist::of(&v).unwrap();
        assert_eq!((d.n, d.p50, d.p95, d.max), (30, 15.0, 29.0, 30.0));
        assert!(Dist::of(&[]).is_none());
    }

    /// The histogram of an HDR curve keeps its mass and puts it where the values are (the
    /// distribution function interpolated in log(us) between the curve's points).
    #[test]
    fn the_latency_histogram_sums_to_one_where_the_samples_are() {
        // Half at <= 30 us, 90 % at <= 50 us, 99 % at <= 500 us, all at <= 2 ms.
        let curve = [[0.5, 30.0], [0.9, 50.0], [0.99, 500.0], [1.0, 2000.0]];
        let h = histogram_of(&curve);
        let total: f64 = h.iter().map(|b| b[2]).sum();
        assert!((total - 1.0).abs() < 1e-9, "{h:?}");
        let below_100: f64 = h
            .iter()
            .filter(|b| b[1] <= 100.0 + 1e-9)
            .map(|b| b[2])
            .sum();
        let expected = 0.9 + 0.09 * (100f64 / 50.0).ln() / (500f64 / 50.0).ln();
        assert!(
            (below_100 - expected).abs() < 1e-9,
            "{below_100} {expected} {h:?}"
        );
        assert!(h.iter().filter(|b| b[0] >= 2000.0).all(|b| b[2] == 0.0));
        assert!(h.iter().all(|b| b[0] < b[1] && b[2] >= 0.0));
    }

    /// The cases: the Table 2 columns on three processes per the plan, the variants on the
    /// first `beyond_runs` seeds in process, each case's scenario loads.
    #[test]
    fn the_cases_load_and_run_where_the_plan_says() {
        let mut req = PaperRequest::defaults(true, PathBuf::from("/nonexistent"), PathBuf::new());
        req.plan.runs = 3;
        let cs = cases(&req);
        assert_eq!(cs[0].id, "table2");
        for c in &cs {
            let sc = c.scenario(&req, c.seeds[0]).unwrap();
            match c.kind {
                CaseKind::Variant => {
                    assert_eq!(c.seeds, vec![1]);
                    assert!(c.three_processes.is_empty());
                }
                _ => {
                    assert_eq!(c.seeds, vec![1, 2, 3]);
                    assert_eq!(c.three_processes, c.seeds);
                }
            }
            assert_eq!(sc.gnss.mode, gnss_receiver::GnssMode::Tracking, "{}", c.id);
        }
        let ins = cs.iter().find(|c| c.id == "ins_only").unwrap();
        let sc = ins.scenario(&req, 1).unwrap();
        assert_eq!(
            sc.nav.filter,
            nav_computer::engine::FilterKind::FreeInertial
        );
        assert_eq!(sc.duration_s, INS_ONLY_S);
        req.plan.processes = ProcessPlan::First;
        assert!(cases(&req).iter().all(|c| c.three_processes.len() <= 1));
    }
}

/// The orchestration and the merge of sharded paper campaigns, on a stand-in system (made-up
/// runs and a made-up closed loop for the sweeps): what is tested is which runs each shard
/// does and how the shards' are joined, not the physics (`tests/paper.rs` runs the system).
#[cfg(test)]
mod shard_tests {
    use super::*;
    use serde_json::Value;

    /// Made-up runs; their wall times depend on `wall_offset_s` (how long runs take is not
    /// what they measured).
    struct Fake {
        wall_offset_s: f64,
    }

    impl Fake {
        fn item_run(&self, case: &CaseDef, seed: u64, item: usize) -> ItemRun {
            let ci = cases(&request())
                .iter()
                .position(|c| c.id == case.id)
                .unwrap();
            let (mut record, series) = synthetic_run(case, ci, seed);
            record.wall_s += self.wall_offset_s;
            ItemRun {
                item,
                record,
                series,
            }
        }
    }

    impl Runner for Fake {
        fn latency(&self) -> anyhow::Result<LatencyFigure> {
            Ok(synthetic_latency())
        }
        fn digest_check(
            &self,
            case: &CaseDef,
            item: usize,
        ) -> anyhow::Result<(DigestCheck, ItemRun)> {
            let r = self.item_run(case, case.seeds[0], item);
            Ok((
                DigestCheck {
                    alone: false,
                    case: case.id.clone(),
                    seed: case.seeds[0],
                    duration_s: 900.0,
                    three_process_digest: r.record.digest.clone(),
                    in_process_digest: r.record.digest.clone(),
                    equal: true,
                    three_process_wall_s: 40.0 + self.wall_offset_s,
                    in_process_wall_s: 20.0 + self.wall_offset_s,
                },
                r,
            ))
        }
        fn run(
            &self,
            case: &CaseDef,
            seed: u64,
            _three: bool,
            item: usize,
        ) -> anyhow::Result<ItemRun> {
            Ok(self.item_run(case, seed, item))
        }
        fn sweep(
            &self,
            combos: &[Combo],
            settings: &SweepSettings,
            command: &str,
            shard: Option<Shard>,
        ) -> anyhow::Result<GridReport> {
            crate::jssweep::fake_grid(combos, settings, command, shard)
        }
    }

    fn request() -> PaperRequest {
        let mut req = PaperRequest::defaults(true, PathBuf::from("/nonexistent"), PathBuf::new());
        req.plan.runs = 3;
        req.plan.beyond_runs = 2;
        req.jobs = 2;
        req.command = "navbox paper --quick --runs 3 --beyond-runs 2".into();
        req
    }

    fn shard_runs(count: usize, wall_offset_s: f64) -> Vec<PaperRuns> {
        let term = AtomicBool::new(false);
        (0..count)
            .map(|index| {
                let mut req = request();
                req.shard = Some(Shard { index, count });
                run_campaign(&req, &Fake { wall_offset_s }, &term).unwrap()
            })
            .collect()
    }

    /// The shards' files as `navbox merge` finds them: `DIR/shard-i/paper-shard.json`.
    fn write_shards(dir: &Path, shards: &[PaperRuns]) -> Vec<PathBuf> {
        shards
            .iter()
            .map(|r| {
                let d = dir.join(format!("shard-{}", r.shard.map_or(0, |s| s.index)));
                std::fs::create_dir_all(&d).unwrap();
                std::fs::write(d.join(SHARD_FILE), serde_json::to_vec(r).unwrap()).unwrap();
                d
            })
            .collect()
    }

    /// A report's JSON without how long its runs took (and a merge's note saying so).
    fn measured(r: &PaperReport) -> Value {
        let mut v = serde_json::to_value(r).unwrap();
        let o = v.as_object_mut().unwrap();
        o.remove("wall");
        let dc = &mut o["processes"]["digest_check"];
        dc["three_process_wall_s"] = Value::Null;
        dc["in_process_wall_s"] = Value::Null;
        for r in o["records"].as_array_mut().unwrap() {
            r["wall_s"] = Value::Null;
        }
        let notes = o["notes"].as_array_mut().unwrap();
        notes.retain(|n| !n.as_str().unwrap().starts_with("merged from"));
        v
    }

    /// Three shards of a campaign (each with other wall times) merged give the unsharded
    /// campaign's report and series: every figure, the sweep, the digest check and the
    /// latency run; each run is in one shard, and shard 0 has the digest check and the
    /// latency run.
    #[test]
    fn three_paper_shards_merged_are_the_unsharded_campaign() {
        let term = AtomicBool::new(false);
        let req = request();
        let whole = run_campaign(&req, &Fake { wall_offset_s: 0.0 }, &term).unwrap();
        let n_runs = whole.records.len();
        assert!(n_runs > 9, "{n_runs}");
        let (report, series) = assemble(&req, whole).unwrap();

        let shards = shard_runs(3, 7.5);
        let mut items: Vec<usize> = shards
            .iter()
            .flat_map(|s| {
                let sh = s.shard.unwrap();
                s.records.iter().map(move |r| {
                    assert!(sh.owns(r.item), "{} in shard {}", r.item, sh.index);
                    r.item
                })
            })
            .collect();
        items.sort();
        assert_eq!(items, (0..n_runs).collect::<Vec<_>>());
        assert!(shards[0].digest_check.is_some() && shards[0].latency.is_some());
        assert!(
            shards[1..]
                .iter()
                .all(|s| s.digest_check.is_none() && s.latency.is_none())
        );
        // The sweeps' combinations are shared out too.
        assert!(shards.iter().all(|s| !s.js_sweep.records.is_empty()));

        let dir = tempfile::tempdir().unwrap();
        let mut dirs = write_shards(dir.path(), &shards);
        dirs.reverse(); // the order they are given in does not matter
        let crate::merge::Merged::Paper(b) = crate::merge::merge(&dirs, dir.path()).unwrap() else {
            panic!("not merged as a paper campaign")
        };
        let (merged, merged_series) = *b;
        assert_eq!(merged_series, series);
        assert_eq!(
            serde_json::to_string_pretty(&measured(&merged)).unwrap(),
            serde_json::to_string_pretty(&measured(&report)).unwrap()
        );
        // The wall times are the shards' sums.
        let sum: f64 = shards.iter().map(|s| s.wall.runs_s).sum();
        assert_eq!(merged.wall.runs_s, sum);
        assert!(
            merged
                .notes
                .iter()
                .any(|n| n.starts_with("merged from 3 shards"))
        );
    }

    /// A merge without a shard names the runs and the shard missing; a shard of another
    /// plan is refused, naming the key.
    #[test]
    fn a_missing_paper_shard_or_another_campaign_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let shards = shard_runs(3, 0.0);
        let dirs = write_shards(dir.path(), &shards);
        let err = crate::merge::merge(&dirs[..2], dir.path())
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("[\"2/3\"]") && err.contains("table2 seed 3"),
            "{err}"
        );

        let mut other = shards[2].clone();
        other.campaign["plan"]["runs"] = 4.into();
        let d = dir.path().join("other");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join(SHARD_FILE), serde_json::to_vec(&other).unwrap()).unwrap();
        let err = crate::merge::merge(&[dirs[0].clone(), dirs[1].clone(), d], dir.path())
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("another campaign") && err.contains("plan"),
            "{err}"
        );
    }
}
