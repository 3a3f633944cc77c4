//! One run of the system, before anything is made of it: the run directory made ready
//! ([`prepare`]: locked, the scenario written, stale shared memory removed, a fresh iceoryx2
//! domain), the three service processes started and supervised ([`crate::supervise`]) or the
//! same services run in this process ([`crate::inproc`]), the domain's shared memory removed
//! and the processes' reports read back ([`Ran`]).
//!
//! What a run means, its evaluation against truth (`nav.csv`, `summary.json`), is the
//! experiments' (`navbox_experiments::run` is `navbox run`'s work: this, then the
//! evaluation).

use crate::bridged::{BridgeRan, SplitPlan};
use crate::outdir::OutDirLock;
use crate::scenario::Scenario;
use crate::supervise::{
    ChildOutcome, ChildSpec, NoHook, Restart, SERVICES, SuperviseError, SupervisorHook,
    run_children_hooked,
};
use crate::system::SystemConfig;
use anyhow::Context;
use navbox_common::fsutil::write_atomic;
use navbox_common::report::ProcessReport;
use navbox_common::time::Mode;
use navbox_runtime::faults::TopicFault;
use navbox_runtime::transport::Domain;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// A run to do.
pub struct RunRequest {
    pub scenario: Scenario,
    pub out_dir: PathBuf,
    /// Where the service binaries are.
    pub bin_dir: PathBuf,
    /// Print the human-readable summary (the evaluation's: `navbox_experiments::run`).
    pub print: bool,
    /// Run the three services in this process (same runner, in-memory queues).
    pub in_process: bool,
    /// What to do when a service process fails (three processes, real time).
    pub restart: Restart,
}

/// A finished run, before its evaluation.
pub struct Ran {
    /// The output directory's lock: held until whoever evaluates the run is done.
    pub lock: OutDirLock,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// How each child process ended (three processes; `None` in process).
    pub outcomes: Option<Vec<ChildOutcome>>,
    /// Each process's report, by process name.
    pub reports: BTreeMap<String, ProcessReport>,
    /// Shared-memory files the processes left behind (0 in process).
    pub ipc_leftovers: usize,
    /// The bridge ends of a run behind a bridge (`run.bridge`), `host-a` then `host-b`.
    pub bridges: Vec<BridgeRan>,
}

/// Run a scenario on the three processes, or in this process.
pub fn launch(req: &RunRequest, term: &AtomicBool) -> anyhow::Result<Ran> {
    launch_hooked(req, term, &mut NoHook, &[])
}

/// [`launch`] with a hook on the supervision loop (three processes only) and topic faults
/// written into the publishing processes' configurations (`navbox chaos`).
pub fn launch_hooked(
    req: &RunRequest,
    term: &AtomicBool,
    hook: &mut dyn SupervisorHook,
    topic_faults: &[TopicFault],
) -> anyhow::Result<Ran> {
    let out = &req.out_dir;
    if req.restart != Restart::No && (req.in_process || req.scenario.mode != Mode::Realtime) {
        anyhow::bail!(
            "--restart on-failure needs three processes in real time (--mode realtime): in \
             lockstep a restarted process cannot rejoin (its peers wait on watermarks it lost; \
             a lockstep run is a deterministic replay, run it again instead)"
        );
    }
    if let Some(b) = &req.scenario.run.bridge {
        // Refused before anything is made: no run directory touched, no shared memory.
        b.behind_ids()?;
        if req.in_process {
            anyhow::bail!(
                "run.bridge (--behind-bridge): a run behind a bridge is three processes over \
                 iceoryx2 in two domains; --in-process has neither"
            );
        }
        if req.restart != Restart::No {
            anyhow::bail!(
                "run.bridge (--behind-bridge) with --restart on-failure: not supported (a \
                 bridge end does not follow a restarted process across the link)"
            );
        }
        if !crate::bridged::zenoh_built() {
            anyhow::bail!(crate::bridged::no_zenoh_message());
        }
    }
    let sc = &req.scenario;
    let Prepared {
        lock,
        domain,
        mut sys,
    } = prepare(out, sc)?;
    sys.run.faults = topic_faults.to_vec();
    let wall0 = Instant::now();
    if req.in_process {
        return run_in_this_process(req, &sys, term, wall0, lock);
    }
    // Behind a bridge: a second domain for the processes behind it, and the two ends.
    let split: Option<(SplitPlan, Domain)> = match &sc.run.bridge {
        Some(b) => {
            let domain_b = Domain::unique();
            let endpoint = crate::bridged::endpoint(b, crate::bridged::free_loopback_port)
                .context("a free loopback port for the bridge")?;
            let plan = crate::bridged::plan(
                b,
                &sc.run,
                &domain.id,
                &domain_b.id,
                &sys.run.out_dir,
                &endpoint,
            )?;
            Some((plan, domain_b))
        }
        None => None,
    };
    let mut children = Vec::new();
    match &split {
        Some((plan, domain_b)) => {
            sys.write_process_configs_in(&out.join("config"), |p| {
                plan.behind.contains(&p).then(|| domain_b.id.clone())
            })?;
            for end in &plan.ends {
                let cfg = out.join("config").join(format!("{}.json", end.stem()));
                write_atomic(&cfg, serde_json::to_string_pretty(&end.config)?.as_bytes())?;
                children.push(ChildSpec {
                    name: end.stem(),
                    label: end.label(),
                    program: req.bin_dir.join("navbox"),
                    args: vec!["bridge".into()],
                    service: false,
                });
            }
            tracing::info!(
                behind = %plan.ends[1].config.local.join(","),
                endpoint = %plan.endpoint,
                domain_b = %domain_b.id,
                "processes behind a bridge"
            );
        }
        None => sys.write_process_configs(&out.join("config"))?,
    }
    children.extend(ChildSpec::services(&req.bin_dir));
    hook.domain_open(&domain);
    let result = run_children_hooked(
        &children,
        out,
        term,
        crate::supervise::Supervision {
            realtime_margin: Duration::from_millis(200),
            restart: req.restart,
            start_timeout: Duration::from_secs_f64(req.scenario.run.start_timeout_s),
        },
        |_| {},
        hook,
    );
    let wall_s = wall0.elapsed().as_secs_f64();
    hook.domain_closing();
    let (mut leftovers, mut removed) = clean_up_domain_files(&domain);
    if let Some((_, domain_b)) = &split {
        let (l, r) = clean_up_domain_files(domain_b);
        leftovers.extend(l);
        removed += r;
    }
    let outcomes = match result {
        Ok(o) => o,
        Err(e) => {
            if removed > 0 {
                tracing::info!(
                    files = removed,
                    "removed the shared-memory files of the stopped processes"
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
    let (bridge_outcomes, outcomes): (Vec<ChildOutcome>, Vec<ChildOutcome>) = outcomes
        .into_iter()
        .partition(|o| !SERVICES.contains(&o.name.as_str()));
    let bridges = match &split {
        Some((plan, _)) => plan
            .ends
            .iter()
            .zip(bridge_outcomes)
            .map(|(end, outcome)| BridgeRan {
                label: end.label(),
                outcome,
                report: end
                    .config
                    .report
                    .as_deref()
                    .and_then(|p| std::fs::read_to_string(p).ok())
                    .and_then(|t| serde_json::from_str(&t).ok()),
            })
            .collect(),
        None => Vec::new(),
    };
    let mut reports = BTreeMap::new();
    for o in &outcomes {
        let p = out.join("proc").join(format!("{}.json", o.name));
        let text = navbox_common::fsutil::read_input_text(&p)
            .with_context(|| format!("report of {}", o.name))?;
        let r: ProcessReport = serde_json::from_str(&text)
            .with_context(|| format!("report of {} ({})", o.name, p.display()))?;
        reports.insert(o.name.clone(), r);
    }
    Ok(Ran {
        lock,
        wall_s,
        outcomes: Some(outcomes),
        reports,
        ipc_leftovers: leftovers.len(),
        bridges,
    })
}

/// A run directory made ready for the three processes: locked, `config/` created, the
/// scenario written, stale shared memory of dead runs removed, a fresh iceoryx2 domain and
/// the system's configuration (`navbox run`, `navbox soak`).
pub struct Prepared {
    pub lock: OutDirLock,
    pub domain: Domain,
    pub sys: SystemConfig,
}

pub fn prepare(out: &std::path::Path, sc: &Scenario) -> anyhow::Result<Prepared> {
    let lock = crate::outdir::prepare(out)?;
    std::fs::create_dir_all(out.join("config"))
        .with_context(|| format!("creating {}", out.join("config").display()))?;
    let out_abs = std::fs::canonicalize(out)?;
    let stale = Domain::remove_stale();
    if stale > 0 {
        tracing::warn!(
            files = stale,
            "removed shared memory left by dead navbox runs"
        );
    }
    let domain = Domain::unique();
    write_atomic(&out.join("scenario.toml"), toml::to_string(sc)?.as_bytes())?;
    let sys = SystemConfig::from_scenario(sc, &domain.id, &out_abs)?;
    Ok(Prepared { lock, domain, sys })
}

/// Whatever happened, the domain's shared memory must not outlive the run.
/// iceoryx2 keeps one persistent file per domain by design (the global management
/// segment, a node counter, created without ownership). The domain is ours alone, so it
/// is removed with the rest; anything else left is a process that did not clean up.
/// Returns (the files left by a process, the files removed).
pub fn clean_up_domain_files(domain: &Domain) -> (Vec<PathBuf>, usize) {
    // A monitor (`navbox top`) detaches once the system's nodes are gone: give it a moment,
    // so its files are neither counted as the processes' leftovers nor removed under it.
    let detach_by = Instant::now() + Duration::from_secs(2);
    while !navbox_runtime::transport::observe::foreign_live_nodes(domain, &SERVICES).is_empty()
        && Instant::now() < detach_by
    {
        std::thread::sleep(Duration::from_millis(20));
    }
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
    (leftovers, removed)
}

/// `navbox run --in-process`: the same services and runner in this process, recordings and
/// reports written as the three processes write them.
fn run_in_this_process(
    req: &RunRequest,
    sys: &SystemConfig,
    term: &AtomicBool,
    wall0: Instant,
    lock: OutDirLock,
) -> anyhow::Result<Ran> {
    let out = &req.out_dir;
    let mut sink = navbox_runtime::sink::FileSink::new(&out.join("rec"));
    let clock = navbox_runtime::clock::MonotonicClock;
    let (res, reports) =
        crate::inproc::run_system(sys, &mut sink, Some(out.as_path()), &clock, term);
    let wall_s = wall0.elapsed().as_secs_f64();
    for r in &reports {
        navbox_runtime::process::write_report(&out.join("proc"), r)?;
    }
    res.context("in-process run")?;
    let reports: BTreeMap<String, ProcessReport> = reports
        .into_iter()
        .map(|r| (r.process.clone(), r))
        .collect();
    Ok(Ran {
        lock,
        wall_s,
        outcomes: None,
        reports,
        ipc_leftovers: 0,
        bridges: Vec::new(),
    })
}
