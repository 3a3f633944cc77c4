//! `navbox run`: one scenario on the three processes, end to end.

use crate::evaluate::{RunFacts, print_summary, summarise};
use crate::scenario::Scenario;
use crate::supervise::{
    NoHook, Restart, SERVICES, SuperviseError, SupervisorHook, run_services_hooked,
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
    /// Print the human-readable summary.
    pub print: bool,
    /// Run the three services in this process (same runner, in-memory queues).
    pub in_process: bool,
    /// What to do when a service process fails (three processes, real time).
    pub restart: Restart,
}

/// Run a scenario (on the three processes, or in this process) and evaluate it. Returns
/// the summary.
pub fn run(req: &RunRequest, term: &AtomicBool) -> anyhow::Result<crate::evaluate::Summary> {
    run_hooked(req, term, &mut NoHook, &[])
}

/// [`run`] with a hook on the supervision loop (three processes only) and topic faults
/// written into the publishing processes' configurations (`navbox chaos`).
pub fn run_hooked(
    req: &RunRequest,
    term: &AtomicBool,
    hook: &mut dyn SupervisorHook,
    topic_faults: &[TopicFault],
) -> anyhow::Result<crate::evaluate::Summary> {
    let out = &req.out_dir;
    if req.restart != Restart::No && (req.in_process || req.scenario.mode != Mode::Realtime) {
        anyhow::bail!(
            "--restart on-failure needs three processes in real time (--mode realtime): in \
             lockstep a restarted process cannot rejoin (its peers wait on watermarks it lost; \
             a lockstep run is a deterministic replay, run it again instead)"
        );
    }
    let sc = &req.scenario;
    let Prepared {
        lock: _lock,
        domain,
        mut sys,
    } = prepare(out, sc)?;
    sys.run.faults = topic_faults.to_vec();
    let wall0 = Instant::now();
    if req.in_process {
        return run_in_this_process(req, &sys, term, wall0);
    }
    sys.write_process_configs(&out.join("config"))?;
    hook.domain_open(&domain);
    let result = run_services_hooked(
        &req.bin_dir,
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
    let (leftovers, removed) = clean_up_domain_files(&domain);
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
    let mut reports = BTreeMap::new();
    for o in &outcomes {
        let p = out.join("proc").join(format!("{}.json", o.name));
        let text = navbox_common::fsutil::read_input_text(&p)
            .with_context(|| format!("report of {}", o.name))?;
        let r: ProcessReport = serde_json::from_str(&text)
            .with_context(|| format!("report of {} ({})", o.name, p.display()))?;
        reports.insert(o.name.clone(), r);
    }
    let summary = evaluate_guarded(
        term,
        sc.clone(),
        out.clone(),
        wall_s,
        Some(outcomes),
        reports,
        leftovers.len(),
    )?;
    if req.print {
        print_summary(&summary, out);
    }
    Ok(summary)
}

/// The evaluation of a finished run (`nav.csv`, the plots, `summary.json`), in the
/// post-processing guard: a signal stops it at once, in whichever phase, with no file left
/// half-written ([`crate::postrun`]).
fn evaluate_guarded(
    term: &AtomicBool,
    sc: Scenario,
    out: PathBuf,
    wall_s: f64,
    outcomes: Option<Vec<crate::supervise::ChildOutcome>>,
    reports: BTreeMap<String, ProcessReport>,
    ipc_leftovers: usize,
) -> anyhow::Result<crate::evaluate::Summary> {
    crate::postrun::guarded(term, "the evaluation of the run", move || {
        crate::postrun::phase("building the trajectory");
        let traj = navbox_trajectory::build(&sc.trajectory)?;
        let facts = RunFacts {
            scenario: &sc,
            wall_s,
            outcomes: outcomes.as_deref(),
            reports: &reports,
            ipc_leftovers,
        };
        summarise(&out, traj.as_ref(), &facts)
    })
}

/// A run directory made ready for the three processes: locked, `config/` created, the
/// scenario written, stale shared memory of dead runs removed, a fresh iceoryx2 domain and
/// the system's configuration (`navbox run`, `navbox soak`).
pub(crate) struct Prepared {
    pub lock: crate::outdir::OutDirLock,
    pub domain: Domain,
    pub sys: SystemConfig,
}

pub(crate) fn prepare(out: &std::path::Path, sc: &Scenario) -> anyhow::Result<Prepared> {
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
pub(crate) fn clean_up_domain_files(domain: &Domain) -> (Vec<PathBuf>, usize) {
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
) -> anyhow::Result<crate::evaluate::Summary> {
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
    let summary = evaluate_guarded(
        term,
        req.scenario.clone(),
        out.clone(),
        wall_s,
        None,
        reports,
        0,
    )?;
    if req.print {
        print_summary(&summary, out);
    }
    Ok(summary)
}
