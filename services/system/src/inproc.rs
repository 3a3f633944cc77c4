//! In-process runs: the three services driven by the one runner in this process, with
//! in-memory queues and the same gate, so the result equals the three-process lockstep run
//! message for message (the digest test). Monte Carlo, sweeps and `navbox run --in-process`
//! use it.

use crate::scenario::Scenario;
use crate::system::SystemConfig;
use navbox_common::report::ProcessReport;
use navbox_common::time::{Mode, MonoTime, RealtimeMap};
use navbox_protocol::{GnssPvt, NavSolution, TopicId};
use navbox_runtime::clock::{Clock, ManualClock};
use navbox_runtime::runner::{NoCarrier, RunError, Runner, Sink};
use navbox_runtime::sink::MemorySink;
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// Run a built system in this process into `sink`. `outputs`: where the receiver writes its
/// side outputs (none for Monte Carlo). Real time needs a clock (a [`ManualClock`] makes it
/// deterministic); lockstep ignores it.
pub fn run_system(
    sys: &SystemConfig,
    sink: &mut dyn Sink,
    outputs: Option<&Path>,
    clock: &dyn Clock,
    term: &AtomicBool,
) -> (Result<(), RunError>, Vec<ProcessReport>) {
    let services = match sys.services(outputs) {
        Ok(s) => s,
        Err(e) => {
            return (
                Err(RunError::Service {
                    process: "navbox",
                    source: e,
                }),
                Vec::new(),
            );
        }
    };
    let mut rc = sys.run.runner_config();
    if sys.run.mode == Mode::Realtime {
        rc.realtime = Some(RealtimeMap {
            t0: clock.now().plus_ns(1_000_000),
        });
    }
    let runner = Runner::new(services, NoCarrier, clock, sink, rc, term);
    let (res, outcome) = runner.run();
    (res, outcome.reports)
}

/// What an in-process run produced (in memory).
pub struct InProcRun {
    pub reports: Vec<ProcessReport>,
    pub solutions: Vec<NavSolution>,
    pub pvts: Vec<GnssPvt>,
    /// The aiding the receiver's steps took in.
    pub aiding_delivered: Vec<navbox_protocol::Aiding>,
    /// The tracking receiver's channel status and events (empty for other receivers).
    pub tracking_status: Vec<navbox_protocol::ChannelStatus>,
    pub tracking_events: Vec<navbox_protocol::TrackingEvent>,
}

impl InProcRun {
    pub fn report(&self, process: &str) -> Option<&ProcessReport> {
        self.reports.iter().find(|r| r.process == process)
    }
    pub fn imu_figures(&self) -> Option<imu_frontend::service::ImuFigures> {
        self.report("imu-frontend")?.figures_as().ok()
    }
    pub fn nav_figures(&self) -> Option<nav_computer::service::NavFigures> {
        self.report("nav-computer")?.figures_as().ok()
    }
    /// The integration's counters (EKF runs).
    pub fn integration(&self) -> Option<nav_computer::integrated::IntegrationStats> {
        self.nav_figures()?.integration
    }
    /// The simulator's true sensor errors (simulated IMU).
    pub fn true_errors(&self) -> Option<imu_frontend::service::TrueSensorErrors> {
        self.imu_figures()?.true_errors
    }
}

/// Run a scenario in this process, evaluating in memory. Lockstep (deterministic) unless
/// the scenario says real time, which is then run on a manual clock: every deadline is met
/// exactly, which gives the lockstep result too (a test of the real-time gate).
pub fn run_in_process(sc: &Scenario) -> anyhow::Result<InProcRun> {
    run_in_process_until(sc, &AtomicBool::new(false))
}

/// [`run_in_process`], stopped (with an error, never a partial result) when `term` is set:
/// a campaign's runs end at a signal instead of finishing their scenario first.
pub fn run_in_process_until(sc: &Scenario, term: &AtomicBool) -> anyhow::Result<InProcRun> {
    let sys = SystemConfig::from_scenario(sc, "inproc", Path::new("."))?;
    let mut sink = MemorySink::keeping(&[
        TopicId::NavSolution,
        TopicId::GnssPvt,
        TopicId::GnssTracking,
        TopicId::GnssEvents,
    ]);
    let clock = ManualClock::starting_at(MonoTime::from_ns(1_000_000_000));
    let (res, reports) = run_system(&sys, &mut sink, None, &clock, term);
    res?;
    let solutions = sink.published_as(TopicId::NavSolution);
    let pvts = sink.published_as(TopicId::GnssPvt);
    let aiding_delivered = sink.delivered_as(TopicId::Aiding);
    Ok(InProcRun {
        reports,
        solutions,
        pvts,
        aiding_delivered,
        tracking_status: sink.published_as(TopicId::GnssTracking),
        tracking_events: sink.published_as(TopicId::GnssEvents),
    })
}
