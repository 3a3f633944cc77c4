//! `navbox run`: one scenario on the three processes, end to end.

use crate::evaluate::{RunFacts, print_summary, summarise};
use crate::scenario::Scenario;
use crate::supervise::{SuperviseError, run_services};
use anyhow::Context;
use gnss_receiver::node::ReceiverProcessConfig;
use imu_frontend::node::FrontendProcessConfig;
use imu_frontend::source::SourceConfig;
use nav_computer::engine::InitialState;
use nav_computer::node::NavProcessConfig;
use navbox_common::service::{ProcessReport, RunConfig};
use navbox_common::transport::Domain;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// A run to do.
pub struct RunRequest {
    pub scenario: Scenario,
    pub out_dir: PathBuf,
    /// Where the service binaries are.
    pub bin_dir: PathBuf,
    /// Print the human-readable summary.
    pub print: bool,
}

fn write_json<T: serde::Serialize>(path: &Path, v: &T) -> anyhow::Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(v)?)
        .with_context(|| tmp.display().to_string())?;
    std::fs::rename(&tmp, path).with_context(|| path.display().to_string())?;
    Ok(())
}

/// The per-process configuration files of a run.
pub struct ProcessConfigs {
    pub frontend: FrontendProcessConfig,
    pub receiver: ReceiverProcessConfig,
    pub nav: NavProcessConfig,
}

/// Split a scenario into what each process gets. The nav computer gets the initial state
/// (truth at t = 0 plus the scenario's initial errors), never the trajectory.
pub fn process_configs(
    sc: &Scenario,
    domain: &Domain,
    out_dir: &Path,
) -> anyhow::Result<ProcessConfigs> {
    let run = RunConfig {
        scenario: sc.name.clone(),
        seed: sc.seed,
        mode: sc.mode,
        duration_s: sc.duration_s,
        start_gps_week: sc.start.gps_week,
        start_gps_tow_s: sc.start.gps_tow_s,
        domain: domain.id.clone(),
        out_dir: out_dir.to_path_buf(),
        peer_timeout_s: sc.run.peer_timeout_s,
    };
    let traj = navbox_trajectory::build(&sc.trajectory)?;
    let t0 = traj.truth(0.0);
    let initial_state = InitialState::with_error(
        t0.pos_ecef_m,
        t0.vel_ecef_mps,
        t0.q_body_to_ecef,
        &sc.nav.initial_error,
    );
    Ok(ProcessConfigs {
        frontend: FrontendProcessConfig {
            run: run.clone(),
            source: SourceConfig {
                trajectory: sc.trajectory.clone(),
                imu: sc.imu.clone(),
                replay_imu_csv: sc.replay.imu_csv.clone(),
            },
        },
        receiver: ReceiverProcessConfig {
            run: run.clone(),
            trajectory: sc.trajectory.clone(),
            gnss: sc.gnss.clone(),
            aiding_delay_s: sc.nav.aiding_delay_s,
            replay_gnss_csv: sc.replay.gnss_csv.clone(),
        },
        nav: NavProcessConfig {
            run,
            nav: sc.resolve_nav()?,
            initial_state,
            gnss_output_delay_s: sc.gnss.output_delay_s,
        },
    })
}

/// Run a scenario on the three processes and evaluate it. Returns the summary.
pub fn run(req: &RunRequest, term: &AtomicBool) -> anyhow::Result<Value> {
    let out = &req.out_dir;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for sub in ["rec", "proc", "config", "logs"] {
        let _ = std::fs::remove_dir_all(out.join(sub));
    }
    for f in ["summary.json", "nav.csv"] {
        let _ = std::fs::remove_file(out.join(f));
    }
    std::fs::create_dir_all(out.join("config"))?;
    let out_abs = std::fs::canonicalize(out)?;
    let domain = Domain::unique();
    let sc = &req.scenario;
    std::fs::write(out.join("scenario.toml"), toml::to_string(sc)?)?;
    let cfgs = process_configs(sc, &domain, &out_abs)?;
    write_json(&out.join("config/imu-frontend.json"), &cfgs.frontend)?;
    write_json(&out.join("config/gnss-receiver.json"), &cfgs.receiver)?;
    write_json(&out.join("config/nav-computer.json"), &cfgs.nav)?;

    let wall0 = Instant::now();
    let result = run_services(&req.bin_dir, out, term, Duration::from_millis(200), |_| {});
    let wall_s = wall0.elapsed().as_secs_f64();
    // Whatever happened, the domain's shared memory must not outlive the run.
    // iceoryx2 keeps one persistent file per domain by design (the global management
    // segment, a node counter, created without ownership). The domain is ours alone, so it
    // is removed with the rest; anything else left is a process that did not clean up.
    let leftovers: Vec<PathBuf> = domain
        .leftover_files()
        .into_iter()
        .filter(|f| !f.to_string_lossy().ends_with(".global_mgmt"))
        .collect();
    for f in &leftovers {
        tracing::warn!(file = %f.display(), "shared-memory file left by a process");
    }
    let removed = domain.remove_leftovers();
    let outcomes = match result {
        Ok(o) => o,
        Err(e) => {
            if removed > 0 {
                eprintln!(
                    "navbox: removed {removed} shared-memory files left by the stopped processes"
                );
            }
            return Err(match e {
                SuperviseError::Interrupted { .. } => {
                    anyhow::Error::new(e).context("run interrupted")
                }
                other => anyhow::Error::new(other),
            });
        }
    };
    let mut reports = BTreeMap::new();
    for o in &outcomes {
        let p = out.join("proc").join(format!("{}.json", o.name));
        reports.insert(
            o.name.clone(),
            ProcessReport::read(&p).with_context(|| format!("report of {}", o.name))?,
        );
    }
    let traj = navbox_trajectory::build(&sc.trajectory)?;
    let facts = RunFacts {
        scenario: sc,
        wall_s,
        outcomes: &outcomes,
        reports: &reports,
        ipc_leftovers: leftovers.len(),
    };
    let summary = summarise(out, traj.as_ref(), &facts)?;
    if req.print {
        print_summary(&summary, out);
    }
    Ok(summary)
}
