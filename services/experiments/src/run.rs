//! `navbox run`'s work: one run of the system ([`navbox_system::launch`]: three processes or
//! in process) evaluated against truth ([`crate::evaluate`]: `nav.csv`, the plots,
//! `summary.json`), and its summary printed when asked. `navbox chaos`, `navbox latency` and
//! `navbox paper` run the system through here too.

use crate::evaluate::{RunFacts, Summary, print_summary, summarise};
use navbox_common::report::ProcessReport;
use navbox_runtime::faults::TopicFault;
use navbox_system::launch::{Ran, RunRequest, launch_hooked};
use navbox_system::scenario::Scenario;
use navbox_system::supervise::{ChildOutcome, NoHook, SupervisorHook};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

/// Run a scenario (on the three processes, or in this process) and evaluate it. Returns
/// the summary.
pub fn run(req: &RunRequest, term: &AtomicBool) -> anyhow::Result<Summary> {
    run_hooked(req, term, &mut NoHook, &[])
}

/// [`run`] with a hook on the supervision loop (three processes only) and topic faults
/// written into the publishing processes' configurations (`navbox chaos`).
pub fn run_hooked(
    req: &RunRequest,
    term: &AtomicBool,
    hook: &mut dyn SupervisorHook,
    topic_faults: &[TopicFault],
) -> anyhow::Result<Summary> {
    let Ran {
        lock: _lock,
        wall_s,
        outcomes,
        reports,
        ipc_leftovers,
        bridges,
    } = launch_hooked(req, term, hook, topic_faults)?;
    let out = &req.out_dir;
    let summary = evaluate_guarded(
        term,
        req.scenario.clone(),
        out.clone(),
        wall_s,
        outcomes,
        reports,
        ipc_leftovers,
    )?;
    if req.print {
        print_summary(&summary, out);
        for b in &bridges {
            for l in b.summary_lines() {
                navbox_system::say!("{l}");
            }
        }
    }
    Ok(summary)
}

/// The evaluation of a finished run (`nav.csv`, the plots, `summary.json`), in the
/// post-processing guard: a signal stops it at once, in whichever phase, with no file left
/// half-written ([`navbox_system::postrun`]).
fn evaluate_guarded(
    term: &AtomicBool,
    sc: Scenario,
    out: PathBuf,
    wall_s: f64,
    outcomes: Option<Vec<ChildOutcome>>,
    reports: BTreeMap<String, ProcessReport>,
    ipc_leftovers: usize,
) -> anyhow::Result<Summary> {
    navbox_system::postrun::guarded(term, "the evaluation of the run", move || {
        navbox_system::postrun::phase("building the trajectory");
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
