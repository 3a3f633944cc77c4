//! The one runner: drives one or more [`Service`]s through a run.
//!
//! Two choices are made once, at construction:
//! - the **gate** ([`Mode`]): *lockstep* (`step(t)` runs once every producer the service
//!   reads has passed `t - lookahead`, and no consumer's queue could overflow: deterministic,
//!   as fast as possible) or *real time* (`step(t)` runs at the deadline `t0 + t` of the one
//!   [`RealtimeMap`]; nobody waits, late inputs are counted);
//! - the **carrier** ([`Carrier`]): how messages reach services that are not in this process
//!   (iceoryx2 ports for the deployed system, [`NoCarrier`] when every service of the run is
//!   local). Between local services messages go through in-memory queues.
//!
//! Everything else is here, once: the as-of delivery rule (see `navbox_common::service`),
//! progress watermarks and flow control, the drain-and-exit handshake, liveness of peers,
//! counters, latency histograms, health messages and the reports.
//!
//! ## Lockstep synchronisation
//! Conservative discrete-event synchronisation with the declared link latencies as
//! look-ahead. Each service announces a *lower bound* on the time of validity of anything it
//! will still publish (its "watermark", `Progress.completed_through_ns`): the time of its next
//! step minus 1 ns when that is known (its own schedule, or the head of its driving queue),
//! else its last completed step (or its driving producer's watermark, whichever is later).
//! Announcing the next step's bound, not only the last one done, is what keeps a run
//! deadlock-free across gaps: an IMU stream that starts at 100 s, or has a 150 ms hole,
//! lets the receiver run ahead to it. Every service announces before it blocks (and every
//! `announce_every_steps` steps), so with positive look-aheads on every edge of the cycle
//! some service can always step.
//!
//! Flow control is the same watermark seen backwards: a producer keeps at most half a
//! consumer's queue of messages beyond that consumer's watermark, so nothing is ever dropped.
//!
//! ## Shutdown
//! A service whose steps are over announces *outputs complete*; it then takes in whatever its
//! producers still send until they are complete too (what was never due is counted as
//! `unused_at_end`), announces *inputs drained*, and exits once every consumer of its outputs
//! has drained: no message is lost at shutdown.
//!
//! ## In one process
//! Local services are visited in a fixed order (own-scheduled ones first, in the order given,
//! then the driven ones), so an in-process run is deterministic; since what each step sees
//! is fixed by the as-of rule, it equals the three-process lockstep run message for message.
//! If no local service can step and nothing can arrive, that is a deadlock: reported with who
//! waits on whom, never a hang.

use crate::clock::Clock;
use crate::record::RecordError;
use crate::transport::{PeerState, SubStats, TransportError};
use navbox_common::report::{
    LATENCY_TRACE_MAX, LATENCY_TRACE_PERIOD_NS, LatencyHist, PeerSilence, ProcessReport,
    TopicCounters,
};
use navbox_common::service::{InputSpec, Outbox, Rejection, Service, ServiceError};
use navbox_common::time::{Mode, MonoTime, RealtimeMap, ScenarioTime};
use navbox_protocol::{Health, Msg, Progress, SourceId, TopicId, health_state};
use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How a process that waits for its inputs learns that they arrived.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReceiveMode {
    /// Block on the process's wake listener (iceoryx2 event service) until a producer
    /// notifies, a poll period passes or the last stretch before a deadline
    /// ([`crate::carrier::SPIN_MARGIN_NS`]), which is spun so the deadline is met on time:
    /// no CPU while idle between deadlines.
    #[default]
    Event,
    /// A process with data inputs spins on its subscribers (`has_samples`, with
    /// `sched_yield` between checks) instead of blocking: a core busy all the time, for nav
    /// boxes that dedicate one to each consuming process. A source (the IMU front-end) has
    /// nothing to spin on and paces its deadlines as in `Event`.
    Poll,
}

impl ReceiveMode {
    pub fn as_str(self) -> &'static str {
        match self {
            ReceiveMode::Event => "event",
            ReceiveMode::Poll => "poll",
        }
    }
}

/// How the runner runs.
#[derive(Debug, Clone)]
pub struct RunnerConfig {
    pub mode: Mode,
    /// Real time: scenario time 0 on `CLOCK_MONOTONIC` (required in real time).
    pub realtime: Option<RealtimeMap>,
    /// The run's end; inputs valid more than 1 s after it are refused as corrupt.
    pub end: ScenarioTime,
    /// Wall time a service waits on a silent peer before checking whether it is alive.
    pub peer_timeout: Duration,
    /// Real time: how long a peer whose node died or is gone is waited for before that
    /// fails the run (it may be restarted and rejoin: systemd's `Restart=`, the launcher's
    /// `--restart`). `None`: a dead or gone peer fails at once (lockstep, where a restart
    /// cannot rejoin).
    pub peer_rejoin_wait: Option<Duration>,
    /// Lockstep: announce the watermark at least every this many steps.
    pub announce_every_steps: u32,
    /// Lockstep: wake consumers at least every this many published messages.
    pub notify_every_publishes: u32,
    /// At most this many steps of one service before the others get a turn.
    pub batch_steps: u32,
    /// Real time: a step that starts later than its deadline by more than this is a
    /// deadline miss, ns.
    pub deadline_miss_ns: u64,
    /// Real time: an input used more than this after it was due counts as late, ns.
    pub late_tolerance_ns: u64,
    /// Health message period, scenario ns.
    pub health_period_ns: u64,
    /// How a waiting process learns that inputs arrived (given to the carrier once).
    pub receive: ReceiveMode,
}

impl RunnerConfig {
    pub fn new(mode: Mode, end: ScenarioTime) -> Self {
        RunnerConfig {
            mode,
            realtime: None,
            end,
            peer_timeout: Duration::from_secs(5),
            peer_rejoin_wait: None,
            announce_every_steps: 10,
            notify_every_publishes: 64,
            batch_steps: 256,
            deadline_miss_ns: 500_000,
            late_tolerance_ns: 10_000_000,
            health_period_ns: 1_000_000_000,
            receive: ReceiveMode::Event,
        }
    }
}

/// Why a run stopped before its end.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("termination requested (signal)")]
    Terminated,
    #[error("{process}: {source}")]
    Service {
        process: &'static str,
        #[source]
        source: ServiceError,
    },
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("{peer} died (its iceoryx2 node is dead) while {waiting}")]
    PeerDied { peer: &'static str, waiting: String },
    #[error(
        "{peer} is gone (its iceoryx2 node is not in the domain: it exited, or the domain's \
         shared memory was removed under the running system) while {waiting}"
    )]
    PeerGone { peer: &'static str, waiting: String },
    #[error("{peer} is alive but silent for {silent_s:.1} s, {condition}, while {waiting}")]
    PeerSilent {
        peer: &'static str,
        silent_s: f64,
        /// What its process is doing (`stopped (pid 123: state T, ...)`).
        condition: String,
        waiting: String,
    },
    #[error("cannot tell whether {peer} is alive while {waiting}: {source}")]
    PeerCheck {
        peer: &'static str,
        waiting: String,
        #[source]
        source: TransportError,
    },
    #[error("deadlock: no service can step and nothing can arrive ({0})")]
    Deadlock(String),
    #[error("real-time run without a scenario-to-monotonic mapping")]
    NoRealtimeMap,
}

/// Something that arrived from a remote peer. (Kept unboxed on purpose: items live in one
/// reused buffer, and boxing would allocate per message.)
#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)]
pub enum Incoming {
    Data { msg: Msg, rx: MonoTime },
    Progress { from: SourceId, progress: Progress },
}

/// How messages reach services that are not in this process.
pub trait Carrier {
    /// The services of the run reached through this carrier.
    fn remote_members(&self) -> &[SourceId];
    /// This process's publisher epoch (a restarted publisher has a new one).
    fn seq_epoch(&self) -> u32;
    /// Send a message of a local service to the remote consumers of its topic (and to
    /// monitors). The header is already stamped.
    fn publish(&mut self, msg: &Msg) -> Result<(), RunError>;
    /// Send a local service's watermark.
    fn publish_progress(&mut self, from: SourceId, p: &Progress) -> Result<(), RunError>;
    /// Wake the remote consumers of what was published since the last call.
    fn notify(&mut self) -> Result<(), RunError>;
    /// Everything remote peers sent since the last call, appended to `into`.
    fn receive(&mut self, into: &mut Vec<Incoming>) -> Result<(), RunError>;
    /// Block until a remote peer may have sent something, `until` has come, or a short
    /// poll period has passed (`until = None`).
    fn wait(&mut self, clock: &dyn Clock, until: Option<MonoTime>) -> Result<(), RunError>;
    /// How the remote peer's node looks, and its process id where known.
    fn peer_state(&self, peer: SourceId) -> Result<(PeerState, Option<u32>), TransportError>;
    /// Header-level receive counters of a topic (sequence gaps, duplicates, restarts).
    fn input_stats(&self, topic: TopicId) -> SubStats;
    /// Counters of the progress topics (key, counters).
    fn progress_counters(&self) -> Vec<(&'static str, TopicCounters)>;
    /// How [`Carrier::wait`] waits (set once by the runner from its configuration; a
    /// carrier with nothing to receive ignores it).
    fn set_receive(&mut self, mode: ReceiveMode) {
        let _ = mode;
    }
    /// Real time: `topic` is an input whose latency matters (an on-arrival input); an
    /// event-driven carrier may spin for it around its expected arrival instead of paying a
    /// wake-up (see `IpcCarrier`). Not called in lockstep.
    fn expect_arrivals(&mut self, topic: TopicId) {
        let _ = topic;
    }
}

/// Who the runner tells that it is alive: under systemd the service manager's watchdog
/// (`WATCHDOG=1` from this loop, so a stalled loop is a dead process), and its status line.
pub trait Liveness {
    /// Called on every turn of the runner's loop (and at least every 50 ms while it
    /// waits); cheap, the implementation decides how often to pass it on.
    fn alive(&mut self);
    /// A change of state worth showing (`systemctl status`): waiting on a dead peer, the
    /// peer back, finishing.
    fn status(&mut self, text: &str) {
        let _ = text;
    }
}

/// The carrier of a run whose services are all in this process: nothing is remote.
#[derive(Debug, Default)]
pub struct NoCarrier;

impl Carrier for NoCarrier {
    fn remote_members(&self) -> &[SourceId] {
        &[]
    }
    fn seq_epoch(&self) -> u32 {
        0
    }
    fn publish(&mut self, _msg: &Msg) -> Result<(), RunError> {
        Ok(())
    }
    fn publish_progress(&mut self, _from: SourceId, _p: &Progress) -> Result<(), RunError> {
        Ok(())
    }
    fn notify(&mut self) -> Result<(), RunError> {
        Ok(())
    }
    fn receive(&mut self, _into: &mut Vec<Incoming>) -> Result<(), RunError> {
        Ok(())
    }
    fn wait(&mut self, clock: &dyn Clock, until: Option<MonoTime>) -> Result<(), RunError> {
        if let Some(u) = until {
            clock.sleep_until(u);
        }
        Ok(())
    }
    fn peer_state(&self, _peer: SourceId) -> Result<(PeerState, Option<u32>), TransportError> {
        Ok((PeerState::Absent, None))
    }
    fn input_stats(&self, _topic: TopicId) -> SubStats {
        SubStats::default()
    }
    fn progress_counters(&self) -> Vec<(&'static str, TopicCounters)> {
        Vec::new()
    }
}

/// Where published and delivered messages are recorded.
pub trait Sink {
    /// Before the run: `from` will publish `published` and be delivered `delivered` (its
    /// inputs marked `record`). A file sink creates their recordings now, so a stream on
    /// which nothing comes is a valid empty recording, not an absent file.
    fn open_streams(
        &mut self,
        from: SourceId,
        published: &[TopicId],
        delivered: &[TopicId],
    ) -> Result<(), RunError> {
        let _ = (from, published, delivered);
        Ok(())
    }
    /// A local service published `msg` (header stamped).
    fn published(&mut self, from: SourceId, msg: &Msg) -> Result<(), RunError>;
    /// A message was delivered to a local service on an input marked `record`.
    fn delivered(&mut self, to: SourceId, msg: &Msg) -> Result<(), RunError>;
    /// The run is over; `complete` recordings are committed, others discarded.
    fn finish(&mut self, complete: bool) -> Result<(), RunError>;
}

/// A sink that records nothing.
#[derive(Debug, Default)]
pub struct NullSink;

impl Sink for NullSink {
    fn published(&mut self, _from: SourceId, _msg: &Msg) -> Result<(), RunError> {
        Ok(())
    }
    fn delivered(&mut self, _to: SourceId, _msg: &Msg) -> Result<(), RunError> {
        Ok(())
    }
    fn finish(&mut self, _complete: bool) -> Result<(), RunError> {
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Phase {
    Running,
    OutputsComplete,
    InputsDrained,
    Exited,
}

#[derive(Debug, Clone, Copy)]
struct Arrived {
    msg: Msg,
}

struct InputState {
    spec: InputSpec,
    producer: Option<SourceId>,
    queue: VecDeque<Arrived>,
    counters: TopicCounters,
    last_t: Option<u64>,
    /// Publish -> receipt.
    hop: LatencyHist,
    /// Real time: time of validity (mapped) -> receipt.
    valid_to_rx: LatencyHist,
    /// Real time: time of validity (mapped) -> the end of the step that used it (the
    /// nav computer's prediction done, the receiver's correlation interval that applied
    /// the aiding, the EKF update that fused the PVT).
    valid_to_use: LatencyHist,
    /// Real time: traced samples' stamps (see `LATENCY_TRACE_PERIOD_NS`), receipt and use.
    trace_rx: Vec<(u64, i64)>,
    trace_use: Vec<(u64, i64)>,
}

struct OutputState {
    topic: TopicId,
    /// Consumers that take part in flow control (members of the run).
    consumers: Vec<SourceId>,
    /// Times of validity of messages sent but not yet passed by every consumer's watermark.
    inflight: VecDeque<ScenarioTime>,
    /// At most this many in flight (half the consumer queue).
    cap: usize,
    seq: u64,
    counters: TopicCounters,
    /// Real time: time of validity (mapped) -> published.
    valid_to_pub: LatencyHist,
    /// Real time: traced samples' publish stamps.
    trace_pub: Vec<(u64, i64)>,
}

/// Why a service could not step.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Blocked {
    /// Lockstep: a producer has not passed `need` yet.
    Input {
        producer: SourceId,
        topic: TopicId,
        need: ScenarioTime,
    },
    /// The driving queue is empty and its producer still running.
    Driving { producer: SourceId, topic: TopicId },
    /// Lockstep: a consumer's queue would fill.
    FlowControl { consumer: SourceId, topic: TopicId },
    /// Real time: the step's deadline has not come.
    Deadline(MonoTime),
    /// No more steps.
    Finished,
}

struct Node {
    svc: Box<dyn Service>,
    id: SourceId,
    inputs: Vec<InputState>,
    driving: Option<usize>,
    outputs: Vec<OutputState>,
    /// Last completed step.
    wm: Option<ScenarioTime>,
    last_announced: Option<(u64, bool, bool)>,
    phase: Phase,
    held: VecDeque<(ScenarioTime, Msg)>,
    blocked: Option<Blocked>,
    steps: u64,
    steps_since_announce: u32,
    deadline_misses: u64,
    max_late_ns: u64,
    rejected: BTreeMap<String, u64>,
    next_health: ScenarioTime,
    health_seq: u64,
    outbox: Outbox,
    /// Wall time of each step (the service's own computation), ns.
    step_time: LatencyHist,
    /// Real time: (input, time of validity) of what the current step was delivered.
    used: Vec<(usize, u64)>,
}

/// A remote peer as seen here.
#[derive(Debug, Clone, Copy)]
struct PeerView {
    bound: Option<ScenarioTime>,
    outputs_complete: bool,
    inputs_drained: bool,
    last_heard: Instant,
    /// A producer of a local input or a consumer of a local output: its progress is
    /// subscribed to, so it is heard at least every heartbeat while it runs.
    neighbour: bool,
    /// Silent past the peer timeout, noticed, not heard since.
    silence_noticed: bool,
}

/// How far past `peer_timeout` a silence may be noticed (see [`Runner::check_peers`]): the
/// longest block of the carrier's wait, after which the runner's loop turns again.
pub const PEER_CHECK_PERIOD: Duration = Duration::from_millis(50);

/// The heartbeat of a runner for a peer timeout: its watermarks are announced at least
/// this often (unchanged or not), so a live process is heard well within the timeout.
pub fn heartbeat_period(peer_timeout: Duration) -> Duration {
    (peer_timeout / 4).max(Duration::from_millis(10))
}

/// What a finished run hands back: one report per local service.
pub struct RunOutcome {
    pub reports: Vec<ProcessReport>,
}

/// The runner. See the module docs.
pub struct Runner<'a, C: Carrier> {
    nodes: Vec<Node>,
    carrier: C,
    clock: &'a dyn Clock,
    sink: &'a mut dyn Sink,
    cfg: RunnerConfig,
    term: &'a AtomicBool,
    peers: BTreeMap<SourceId, PeerView>,
    incoming: Vec<Incoming>,
    publishes_since_notify: u32,
    waiting_since: Option<Instant>,
    wall0: Instant,
    liveness: Option<&'a mut dyn Liveness>,
    /// The dead or gone peer being waited for to rejoin (real time), once announced.
    awaiting_rejoin: Option<SourceId>,
    silences: Vec<PeerSilence>,
    /// When this runner last published its watermarks (any of its nodes).
    last_announce: Instant,
}

/// At most this many peer silences are kept for the report.
const MAX_SILENCES: usize = 1024;

const NS_1S: u64 = 1_000_000_000;

/// Record a traced stamp (`ns` since the sample's time of validity) if the sample is the
/// first of its trace period (on the grid itself where samples lie on it: 1 kHz, 100 Hz,
/// 10 Hz; the first after each grid point at a rate that does not divide it, where a test
/// "on the grid" would trace nothing) and there is room (the buffers are sized at start:
/// no allocation).
fn trace(buf: &mut Vec<(u64, i64)>, t_valid_ns: u64, ns: i64) {
    let period = t_valid_ns / LATENCY_TRACE_PERIOD_NS;
    let first_of_period = match buf.last() {
        Some((t, _)) => period > t / LATENCY_TRACE_PERIOD_NS,
        None => period >= 1 || t_valid_ns == 0,
    };
    if first_of_period && buf.len() < buf.capacity().min(LATENCY_TRACE_MAX) {
        buf.push((t_valid_ns, ns));
    }
}

impl<'a, C: Carrier> Runner<'a, C> {
    /// Build a runner over `services` (visited in this order; own-scheduled before driven).
    pub fn new(
        services: Vec<Box<dyn Service>>,
        carrier: C,
        clock: &'a dyn Clock,
        sink: &'a mut dyn Sink,
        cfg: RunnerConfig,
        term: &'a AtomicBool,
    ) -> Self {
        let mut carrier = carrier;
        carrier.set_receive(cfg.receive);
        if cfg.mode == Mode::Realtime {
            for spec in services.iter().flat_map(|s| s.inputs()) {
                if spec.on_arrival {
                    carrier.expect_arrivals(spec.topic);
                }
            }
        }
        // Trace buffers only in real time (lockstep figures are queue depths).
        let trace_cap = if cfg.mode == Mode::Realtime {
            LATENCY_TRACE_MAX
        } else {
            0
        };
        let mut members: Vec<SourceId> = services.iter().map(|s| s.id()).collect();
        members.extend_from_slice(carrier.remote_members());
        let now = Instant::now();
        let peers = carrier
            .remote_members()
            .iter()
            .map(|p| {
                (
                    *p,
                    PeerView {
                        bound: None,
                        outputs_complete: false,
                        inputs_drained: false,
                        last_heard: now,
                        neighbour: services.iter().any(|s| {
                            s.inputs().iter().any(|i| i.topic.producer() == Some(*p))
                                || s.outputs().iter().any(|t| t.consumers().contains(p))
                        }),
                        silence_noticed: false,
                    },
                )
            })
            .collect();
        let mut nodes: Vec<Node> = services
            .into_iter()
            .map(|svc| {
                let id = svc.id();
                let specs = svc.inputs();
                let driving = specs.iter().position(|s| s.drives);
                let inputs = specs
                    .into_iter()
                    .map(|spec| InputState {
                        producer: spec.topic.producer(),
                        queue: VecDeque::with_capacity(spec.topic.subscriber_buffer() + 16),
                        counters: TopicCounters::default(),
                        last_t: None,
                        hop: LatencyHist::new(),
                        valid_to_rx: LatencyHist::new(),
                        valid_to_use: LatencyHist::new(),
                        trace_rx: Vec::with_capacity(trace_cap),
                        trace_use: Vec::with_capacity(trace_cap),
                        spec,
                    })
                    .collect();
                let outputs = svc
                    .outputs()
                    .into_iter()
                    .map(|topic| {
                        let consumers: Vec<SourceId> = topic
                            .consumers()
                            .iter()
                            .copied()
                            .filter(|c| members.contains(c))
                            .collect();
                        let cap = (topic.subscriber_buffer()
                            / navbox_protocol::LOCKSTEP_AHEAD_FRACTION_DEN)
                            .max(1);
                        OutputState {
                            topic,
                            consumers,
                            inflight: VecDeque::with_capacity(cap + 1),
                            cap,
                            seq: 0,
                            counters: TopicCounters::default(),
                            valid_to_pub: LatencyHist::new(),
                            trace_pub: Vec::with_capacity(trace_cap),
                        }
                    })
                    .collect();
                Node {
                    svc,
                    id,
                    inputs,
                    driving,
                    outputs,
                    wm: None,
                    last_announced: None,
                    phase: Phase::Running,
                    held: VecDeque::with_capacity(16),
                    blocked: None,
                    steps: 0,
                    steps_since_announce: 0,
                    deadline_misses: 0,
                    max_late_ns: 0,
                    rejected: BTreeMap::new(),
                    next_health: ScenarioTime::ZERO,
                    health_seq: 0,
                    outbox: Outbox::with_capacity(16),
                    step_time: LatencyHist::new(),
                    used: Vec::with_capacity(64),
                }
            })
            .collect();
        // Own-scheduled services first (their order kept), then the driven ones: at one
        // instant of real time a held output is released and a source steps before the
        // service it feeds, exactly as lockstep orders them.
        nodes.sort_by_key(|n| n.driving.is_some());
        Runner {
            nodes,
            carrier,
            clock,
            sink,
            cfg,
            term,
            peers,
            incoming: Vec::with_capacity(1024),
            publishes_since_notify: 0,
            waiting_since: None,
            wall0: Instant::now(),
            liveness: None,
            awaiting_rejoin: None,
            silences: Vec::new(),
            last_announce: now,
        }
    }

    /// Report liveness to `l` from the loop (see [`Liveness`]).
    pub fn with_liveness(mut self, l: &'a mut dyn Liveness) -> Self {
        self.liveness = Some(l);
        self
    }

    fn status(&mut self, text: &str) {
        if let Some(l) = self.liveness.as_mut() {
            l.status(text);
        }
    }

    fn realtime(&self) -> Option<RealtimeMap> {
        match self.cfg.mode {
            Mode::Lockstep => None,
            Mode::Realtime => self.cfg.realtime,
        }
    }

    fn is_local(&self, p: SourceId) -> Option<usize> {
        self.nodes.iter().position(|n| n.id == p)
    }

    /// Run to the end. On success every local service ran all its steps and every message
    /// it was sent was accounted for. The reports are returned in both cases.
    pub fn run(mut self) -> (Result<(), RunError>, RunOutcome) {
        let result = self.run_inner();
        let complete = result.is_ok();
        let mut finish_err: Option<RunError> = None;
        for n in &mut self.nodes {
            if let Err(e) = n.svc.finish(complete) {
                finish_err.get_or_insert(RunError::Service {
                    process: n.id.process_name(),
                    source: e,
                });
            }
        }
        // The final health message of every service (STOPPING or FAILED).
        let state = if complete && finish_err.is_none() {
            health_state::STOPPING
        } else {
            health_state::FAILED
        };
        for i in 0..self.nodes.len() {
            let t = self.nodes[i].wm.unwrap_or_default();
            let _ = self.publish_health(i, t, Some(state));
        }
        let _ = self.carrier.notify();
        let sink_res = self.sink.finish(complete && finish_err.is_none());
        let result = match (result, finish_err, sink_res) {
            (Err(e), _, _) => Err(e),
            (Ok(()), Some(e), _) => Err(e),
            (Ok(()), None, Err(e)) => Err(e),
            (Ok(()), None, Ok(())) => Ok(()),
        };
        let reports = self.reports(&result);
        (result, RunOutcome { reports })
    }

    fn run_inner(&mut self) -> Result<(), RunError> {
        if self.cfg.mode == Mode::Realtime && self.cfg.realtime.is_none() {
            return Err(RunError::NoRealtimeMap);
        }
        for n in &self.nodes {
            let mut published: Vec<TopicId> = n.outputs.iter().map(|o| o.topic).collect();
            published.push(TopicId::Health);
            let delivered: Vec<TopicId> = n
                .inputs
                .iter()
                .filter(|i| i.spec.record)
                .map(|i| i.spec.topic)
                .collect();
            self.sink.open_streams(n.id, &published, &delivered)?;
        }
        self.pump()?;
        for i in 0..self.nodes.len() {
            self.announce(i, false)?;
        }
        self.carrier.notify()?;
        loop {
            if self.term.load(Ordering::Relaxed) {
                return Err(RunError::Terminated);
            }
            if let Some(l) = self.liveness.as_mut() {
                l.alive();
            }
            if self.last_announce.elapsed() >= heartbeat_period(self.cfg.peer_timeout) {
                for i in 0..self.nodes.len() {
                    self.announce(i, true)?;
                }
            }
            self.pump()?;
            let mut progressed = self.deliver_arrivals()?;
            progressed |= self.release_held()?;
            for i in 0..self.nodes.len() {
                progressed |= self.run_node(i)?;
            }
            progressed |= self.advance_phases()?;
            if self.nodes.iter().all(|n| n.phase == Phase::Exited) {
                self.carrier.notify()?;
                return Ok(());
            }
            if progressed {
                self.waiting_since = None;
                if let Some(p) = self.awaiting_rejoin.take() {
                    tracing::info!(peer = p.process_name(), "the peer is back; running");
                    self.status(&format!("running ({} is back)", p.process_name()));
                }
                if self.realtime().is_some() {
                    self.carrier.notify()?;
                }
                continue;
            }
            // Nobody can step: say how far we are, wake the others, then wait.
            for i in 0..self.nodes.len() {
                self.announce(i, false)?;
            }
            self.carrier.notify()?;
            self.publishes_since_notify = 0;
            self.wait()?;
        }
    }

    /// Take in what remote peers sent.
    fn pump(&mut self) -> Result<(), RunError> {
        let mut incoming = std::mem::take(&mut self.incoming);
        incoming.clear();
        self.carrier.receive(&mut incoming)?;
        let now = Instant::now();
        for item in incoming.drain(..) {
            let from = match item {
                Incoming::Data { msg, rx } => {
                    self.route_local(None, &msg, rx);
                    msg.topic().producer()
                }
                Incoming::Progress { from, progress } => {
                    if let Some(v) = self.peers.get_mut(&from) {
                        let b = ScenarioTime::from_ns(progress.completed_through_ns);
                        v.bound = Some(v.bound.map_or(b, |o| o.max(b)));
                        v.outputs_complete |= progress.outputs_complete != 0;
                        v.inputs_drained |= progress.inputs_drained != 0;
                    }
                    Some(from)
                }
            };
            if let Some(p) = from
                && let Some(v) = self.peers.get_mut(&p)
            {
                v.last_heard = now;
                if v.silence_noticed {
                    v.silence_noticed = false;
                    self.heard_again(p);
                }
            }
        }
        self.incoming = incoming;
        self.check_peers(now);
        Ok(())
    }

    /// A peer noticed silent is heard again: said once, and the end of its silence kept.
    fn heard_again(&mut self, p: SourceId) {
        let now = self.clock.now().ns();
        if let Some(s) = self
            .silences
            .iter_mut()
            .rev()
            .find(|s| s.peer == p.process_name())
        {
            s.resumed_mono_ns = now;
            tracing::info!(
                peer = p.process_name(),
                silent_ms = (now - s.detected_mono_ns) as f64 * 1e-6 + s.silent_ms_at_detection,
                "the silent peer is heard again"
            );
        }
        self.status(&format!("running ({} is heard again)", p.process_name()));
    }

    /// Peer liveness: every neighbour (a producer of a local input, a consumer of a local
    /// output) that has not drained announces its watermark at least every heartbeat, so
    /// one not heard from for `peer_timeout` is stalled, whether this process waits on it
    /// or not. It is noticed on the first turn of the loop past that (the loop turns at
    /// least every [`PEER_CHECK_PERIOD`]: the noticed silence is at most `peer_timeout` +
    /// that period + this process's longest turn), once per silence: a warning with its
    /// process's condition (stopped, blocked, running, ...), a `degraded` status, and a
    /// [`PeerSilence`] in the report. What to do about it (wait, fail after twice the
    /// timeout, wait for a dead peer to rejoin) is decided where this process waits on it
    /// ([`Runner::wait`]).
    fn check_peers(&mut self, now: Instant) {
        let timeout = self.cfg.peer_timeout;
        let silent: Vec<(SourceId, Duration)> = self
            .peers
            .iter()
            .filter(|(_, v)| v.neighbour && !v.inputs_drained && !v.silence_noticed)
            .filter_map(|(p, v)| {
                let s = now.saturating_duration_since(v.last_heard);
                (s > timeout).then_some((*p, s))
            })
            .collect();
        for (peer, silent) in silent {
            if let Some(v) = self.peers.get_mut(&peer) {
                v.silence_noticed = true;
            }
            let (state, condition) = self.peer_condition(peer);
            tracing::warn!(
                peer = peer.process_name(),
                silent_ms = silent.as_secs_f64() * 1e3,
                timeout_ms = timeout.as_secs_f64() * 1e3,
                condition = %condition,
                "peer silent past the peer timeout"
            );
            self.status(&format!(
                "degraded: {} is silent ({state})",
                peer.process_name()
            ));
            if self.silences.len() < MAX_SILENCES {
                self.silences.push(PeerSilence {
                    peer: peer.process_name().to_string(),
                    detected_mono_ns: self.clock.now().ns(),
                    silent_ms_at_detection: silent.as_secs_f64() * 1e3,
                    resumed_mono_ns: 0,
                    state: state.to_string(),
                    condition,
                });
            }
        }
    }

    /// What a peer is: its node (`dead`, `gone`) or its process's condition (`stopped`,
    /// `sleeping`, ...: [`crate::procstat`]), and the words for it.
    fn peer_condition(&self, peer: SourceId) -> (&'static str, String) {
        match self.carrier.peer_state(peer) {
            Ok((PeerState::Alive, Some(pid))) => {
                let c = crate::procstat::condition(pid);
                (c.class, c.describe(pid))
            }
            Ok((PeerState::Alive, None)) => ("unknown", "its node is alive, pid unknown".into()),
            Ok((PeerState::Dead, pid)) => (
                "dead",
                format!(
                    "its iceoryx2 node is dead{}",
                    pid.map(|p| format!(" (pid {p})")).unwrap_or_default()
                ),
            ),
            Ok((PeerState::Absent, _)) => ("gone", "its iceoryx2 node is not in the domain".into()),
            Err(e) => ("unknown", format!("cannot look: {e}")),
        }
    }

    /// Put a message into the input queues of the local services that read its topic
    /// (checking it on the way in). `from`: the local node that published it, if any.
    fn route_local(&mut self, from: Option<usize>, msg: &Msg, rx: MonoTime) {
        let topic = msg.topic();
        let end_ns = self.cfg.end.ns().saturating_add(NS_1S);
        let rt = self.realtime();
        for (i, n) in self.nodes.iter_mut().enumerate() {
            if Some(i) == from {
                continue;
            }
            let Some(inp) = n.inputs.iter_mut().find(|s| s.spec.topic == topic) else {
                continue;
            };
            let h = msg.header();
            let verdict = if !msg.is_finite() {
                Err(Rejection::NonFinite)
            } else if h.t_valid_ns > end_ns {
                Err(Rejection::TimeOutOfRange)
            } else if inp.last_t.is_some_and(|t| h.t_valid_ns <= t) {
                Err(Rejection::NotMonotonic)
            } else {
                Ok(())
            };
            match verdict {
                Ok(()) => {
                    inp.last_t = Some(h.t_valid_ns);
                    inp.counters.received += 1;
                    inp.hop.record_ns(rx.ns() as i64 - h.t_pub_mono_ns as i64);
                    if let Some(map) = rt {
                        let ns = rx.minus(map.mono_of(ScenarioTime::from_ns(h.t_valid_ns)));
                        inp.valid_to_rx.record_ns(ns);
                        trace(&mut inp.trace_rx, h.t_valid_ns, ns);
                    }
                    inp.queue.push_back(Arrived { msg: *msg });
                }
                Err(r) => {
                    inp.counters.rejected += 1;
                    *n.rejected
                        .entry(format!("{}.{}", topic.key(), r.as_str()))
                        .or_default() += 1;
                }
            }
        }
    }

    /// Lower bound on the time of validity of anything node `i` will still publish (see the
    /// module docs); also "has consumed its inputs up to here".
    fn lower_bound(&self, i: usize) -> Option<ScenarioTime> {
        let n = &self.nodes[i];
        if n.phase >= Phase::OutputsComplete {
            return Some(ScenarioTime::END);
        }
        let next = match n.driving {
            Some(d) => match n.inputs[d].queue.front() {
                Some(a) => ScenarioTime::from_ns(a.msg.header().t_valid_ns).checked_sub_ns(1),
                None => {
                    let p = n.inputs[d].producer;
                    match p.and_then(|p| self.producer_view(p, false)) {
                        Some((b, complete)) => {
                            if complete {
                                Some(ScenarioTime::END)
                            } else {
                                b
                            }
                        }
                        None => None,
                    }
                }
            },
            None => match n.svc.next_step() {
                Some(t) => t.checked_sub_ns(1),
                None => Some(ScenarioTime::END),
            },
        };
        match (n.wm, next) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        }
    }

    /// (bound, outputs complete) of a producer, local or remote. A producer that is not a
    /// member of the run is complete (nothing will come from it). `deep`: for a local driven
    /// producer use its full lower bound, else its last step (avoids recursion).
    fn producer_view(&self, p: SourceId, deep: bool) -> Option<(Option<ScenarioTime>, bool)> {
        if let Some(j) = self.is_local(p) {
            let n = &self.nodes[j];
            let complete = n.phase >= Phase::OutputsComplete;
            let b = if deep || n.driving.is_none() {
                self.lower_bound(j)
            } else {
                n.wm
            };
            return Some((b, complete));
        }
        if let Some(v) = self.peers.get(&p) {
            return Some((v.bound, v.outputs_complete));
        }
        Some((Some(ScenarioTime::END), true))
    }

    fn reached(&self, p: SourceId, need: ScenarioTime) -> bool {
        match self.producer_view(p, true) {
            Some((_, true)) => true,
            Some((b, false)) => b.is_some_and(|b| b >= need),
            None => true,
        }
    }

    /// How far consumer `c` has consumed (its lower bound), and whether it has drained.
    fn consumer_view(&self, c: SourceId) -> (Option<ScenarioTime>, bool) {
        if let Some(j) = self.is_local(c) {
            let n = &self.nodes[j];
            return (self.lower_bound(j), n.phase >= Phase::InputsDrained);
        }
        match self.peers.get(&c) {
            Some(v) => (
                if v.outputs_complete {
                    Some(ScenarioTime::END)
                } else {
                    v.bound
                },
                v.inputs_drained,
            ),
            None => (Some(ScenarioTime::END), true),
        }
    }

    /// May node `i` step now, and at which time?
    fn gate(&mut self, i: usize) -> Result<ScenarioTime, Blocked> {
        let t = {
            let n = &self.nodes[i];
            if n.phase != Phase::Running {
                return Err(Blocked::Finished);
            }
            match n.driving {
                Some(d) => match n.inputs[d].queue.front() {
                    Some(a) => ScenarioTime::from_ns(a.msg.header().t_valid_ns),
                    None => {
                        let topic = n.inputs[d].spec.topic;
                        return match n.inputs[d].producer {
                            Some(p) if !self.producer_view(p, false).is_some_and(|v| v.1) => {
                                Err(Blocked::Driving { producer: p, topic })
                            }
                            _ => Err(Blocked::Finished),
                        };
                    }
                },
                None => match n.svc.next_step() {
                    Some(t) => t,
                    None => return Err(Blocked::Finished),
                },
            }
        };
        match self.realtime() {
            None => {
                let n = &self.nodes[i];
                for inp in n.inputs.iter().filter(|s| !s.spec.drives) {
                    let (Some(p), Some(need)) =
                        (inp.producer, t.checked_sub_ns(inp.spec.lookahead_ns))
                    else {
                        continue;
                    };
                    if !self.reached(p, need) {
                        return Err(Blocked::Input {
                            producer: p,
                            topic: inp.spec.topic,
                            need,
                        });
                    }
                }
                // Flow control: drop what every consumer has passed, then check the room.
                for o in 0..self.nodes[i].outputs.len() {
                    let n_consumers = self.nodes[i].outputs[o].consumers.len();
                    if n_consumers == 0 {
                        continue;
                    }
                    // The consumer furthest behind, and how far it is.
                    let mut behind: Option<(SourceId, Option<ScenarioTime>)> = None;
                    for k in 0..n_consumers {
                        let c = self.nodes[i].outputs[o].consumers[k];
                        let (b, _) = self.consumer_view(c);
                        if behind.is_none_or(|(_, w)| b < w) {
                            behind = Some((c, b));
                        }
                    }
                    let Some((slowest, passed)) = behind else {
                        continue;
                    };
                    let out = &mut self.nodes[i].outputs[o];
                    if let Some(passed) = passed {
                        while out.inflight.front().is_some_and(|t| *t <= passed) {
                            out.inflight.pop_front();
                        }
                    }
                    if out.inflight.len() >= out.cap {
                        return Err(Blocked::FlowControl {
                            consumer: slowest,
                            topic: out.topic,
                        });
                    }
                }
                Ok(t)
            }
            Some(map) => {
                if self.nodes[i].driving.is_none() {
                    let due = map.mono_of(t);
                    if self.clock.now() < due {
                        return Err(Blocked::Deadline(due));
                    }
                }
                Ok(t)
            }
        }
    }

    /// Step node `i` while its gate is open (at most a batch). Returns whether it stepped.
    fn run_node(&mut self, i: usize) -> Result<bool, RunError> {
        let mut stepped = false;
        for _ in 0..self.cfg.batch_steps {
            let t = match self.gate(i) {
                Ok(t) => t,
                Err(b) => {
                    self.nodes[i].blocked = Some(b);
                    break;
                }
            };
            self.nodes[i].blocked = None;
            stepped = true;
            let rt = self.realtime();
            // Real-time lateness of an own-scheduled step.
            if let Some(map) = rt
                && self.nodes[i].driving.is_none()
            {
                let late = self.clock.now().minus(map.mono_of(t)).max(0) as u64;
                let n = &mut self.nodes[i];
                n.max_late_ns = n.max_late_ns.max(late);
                if late > self.cfg.deadline_miss_ns {
                    n.deadline_misses += 1;
                }
            }
            // The as-of rule: every due message of the non-driving inputs, in arrival order.
            let prev = self.nodes[i].wm;
            for j in 0..self.nodes[i].inputs.len() {
                if self.nodes[i].inputs[j].spec.drives {
                    continue;
                }
                loop {
                    let n = &mut self.nodes[i];
                    let inp = &mut n.inputs[j];
                    let Some(a) = inp.queue.front().copied() else {
                        break;
                    };
                    let due = ScenarioTime::from_ns(a.msg.header().t_valid_ns)
                        .plus_ns(inp.spec.lookahead_ns);
                    if due > t {
                        break;
                    }
                    inp.queue.pop_front();
                    if rt.is_some()
                        && prev.is_some_and(|p| due <= p)
                        && t.since(due) > self.cfg.late_tolerance_ns
                    {
                        inp.counters.late += 1;
                    }
                    let record = inp.spec.record;
                    if self.deliver(i, j, &a.msg, record)? && rt.is_some() {
                        self.nodes[i].used.push((j, a.msg.header().t_valid_ns));
                    }
                }
            }
            if let Some(d) = self.nodes[i].driving {
                let a = self.nodes[i].inputs[d]
                    .queue
                    .pop_front()
                    .expect("gate found the driving message");
                let record = self.nodes[i].inputs[d].spec.record;
                if !self.deliver(i, d, &a.msg, record)? {
                    // Refused: nothing to compute for it; its time is consumed.
                    let n = &mut self.nodes[i];
                    n.wm = Some(n.wm.map_or(t, |w| w.max(t)));
                    n.used.clear();
                    continue;
                }
                if rt.is_some() {
                    self.nodes[i].used.push((d, a.msg.header().t_valid_ns));
                }
            }
            let mut outbox = std::mem::take(&mut self.nodes[i].outbox);
            let started = self.clock.now();
            let res = self.nodes[i].svc.step(t, &mut outbox);
            let done = self.clock.now();
            {
                // Step time; real time: what this step used, from its time of validity to
                // the step's end (before its outputs are published).
                let n = &mut self.nodes[i];
                n.step_time.record_ns(done.minus(started));
                if let Some(map) = rt {
                    for (j, tv) in n.used.drain(..) {
                        let inp = &mut n.inputs[j];
                        let ns = done.minus(map.mono_of(ScenarioTime::from_ns(tv)));
                        inp.valid_to_use.record_ns(ns);
                        trace(&mut inp.trace_use, tv, ns);
                    }
                }
            }
            if let Err(e) = res {
                self.nodes[i].outbox = outbox;
                return Err(RunError::Service {
                    process: self.nodes[i].id.process_name(),
                    source: e,
                });
            }
            for item in outbox.drain() {
                match (rt, item.release) {
                    (Some(_), Some(r)) if r > t => {
                        let held = &mut self.nodes[i].held;
                        let at = held.partition_point(|(h, _)| *h <= r);
                        held.insert(at, (r, item.msg));
                    }
                    _ => self.publish(i, item.msg)?,
                }
            }
            self.nodes[i].outbox = outbox;
            if rt.is_some() {
                // Out now: wake the consumers before the work they do not wait for.
                self.carrier.notify()?;
            }
            self.nodes[i].svc.after_publish();
            let n = &mut self.nodes[i];
            n.wm = Some(t);
            n.steps += 1;
            n.steps_since_announce += 1;
            if t >= n.next_health {
                n.next_health = t.plus_ns(self.cfg.health_period_ns);
                self.publish_health(i, t, None)?;
            }
            if rt.is_none() && self.nodes[i].steps_since_announce >= self.cfg.announce_every_steps {
                self.announce(i, false)?;
            }
        }
        Ok(stepped)
    }

    /// Real time: hand the on-arrival inputs' messages ([`InputSpec::on_arrival`]) to their
    /// services now, at the instant they are taken in; their use is stamped when the
    /// service has applied them. Returns whether anything was delivered.
    fn deliver_arrivals(&mut self) -> Result<bool, RunError> {
        let Some(map) = self.realtime() else {
            return Ok(false);
        };
        let mut any = false;
        for i in 0..self.nodes.len() {
            if self.nodes[i].phase != Phase::Running {
                continue;
            }
            for j in 0..self.nodes[i].inputs.len() {
                if !self.nodes[i].inputs[j].spec.on_arrival {
                    continue;
                }
                while let Some(a) = self.nodes[i].inputs[j].queue.pop_front() {
                    any = true;
                    let now = self.clock.now();
                    let at = map.scenario_of(now).unwrap_or_default();
                    let record = self.nodes[i].inputs[j].spec.record;
                    if !self.deliver_to(i, j, &a.msg, record, Some(at))? {
                        continue;
                    }
                    let done = self.clock.now();
                    let tv = a.msg.header().t_valid_ns;
                    let inp = &mut self.nodes[i].inputs[j];
                    let ns = done.minus(map.mono_of(ScenarioTime::from_ns(tv)));
                    inp.valid_to_use.record_ns(ns);
                    trace(&mut inp.trace_use, tv, ns);
                }
            }
        }
        Ok(any)
    }

    /// Deliver one message to node `i`'s service; count a refusal. Returns whether it was
    /// accepted.
    fn deliver(&mut self, i: usize, j: usize, msg: &Msg, record: bool) -> Result<bool, RunError> {
        self.deliver_to(i, j, msg, record, None)
    }

    /// [`Runner::deliver`], `at`: the arrival instant of an on-arrival input.
    fn deliver_to(
        &mut self,
        i: usize,
        j: usize,
        msg: &Msg,
        record: bool,
        at: Option<ScenarioTime>,
    ) -> Result<bool, RunError> {
        let n = &mut self.nodes[i];
        let res = match at {
            Some(at) => n.svc.deliver_at(msg, at),
            None => n.svc.deliver(msg),
        };
        match res {
            Ok(()) => {
                if record {
                    self.sink.delivered(n.id, msg)?;
                }
                Ok(true)
            }
            Err(r) => {
                let c = &mut n.inputs[j].counters;
                c.received -= 1;
                c.rejected += 1;
                *n.rejected
                    .entry(format!("{}.{}", msg.topic().key(), r.as_str()))
                    .or_default() += 1;
                Ok(false)
            }
        }
    }

    /// Stamp, record and send a message of node `i`.
    fn publish(&mut self, i: usize, mut msg: Msg) -> Result<(), RunError> {
        let now = self.clock.now();
        let epoch = self.carrier.seq_epoch();
        let id = self.nodes[i].id;
        let topic = msg.topic();
        let rt = self.realtime();
        {
            let n = &mut self.nodes[i];
            let Some(out) = n.outputs.iter_mut().find(|o| o.topic == topic) else {
                return Err(RunError::Service {
                    process: id.process_name(),
                    source: ServiceError::Other(format!(
                        "published on {} which it did not declare",
                        topic.key()
                    )),
                });
            };
            let h = msg.header_mut();
            h.seq = out.seq;
            h.source_id = id as u32;
            h.seq_epoch = epoch;
            h.t_pub_mono_ns = now.ns();
            let t_valid = ScenarioTime::from_ns(h.t_valid_ns);
            out.seq += 1;
            out.counters.published += 1;
            if !out.consumers.is_empty() && rt.is_none() {
                out.inflight.push_back(t_valid);
            }
            if let Some(map) = rt {
                let ns = now.minus(map.mono_of(t_valid));
                out.valid_to_pub.record_ns(ns);
                trace(&mut out.trace_pub, t_valid.ns(), ns);
            }
        }
        self.sink.published(id, &msg)?;
        self.route_local(Some(i), &msg, now);
        self.carrier.publish(&msg)?;
        self.publishes_since_notify += 1;
        if rt.is_none() && self.publishes_since_notify >= self.cfg.notify_every_publishes {
            self.carrier.notify()?;
            self.publishes_since_notify = 0;
        }
        Ok(())
    }

    /// The health message of node `i` at scenario time `t` (`state`: override).
    fn publish_health(
        &mut self,
        i: usize,
        t: ScenarioTime,
        state: Option<u32>,
    ) -> Result<(), RunError> {
        let (cpu_s, max_rss_kb) = crate::clock::process_usage();
        // The transport's header checks (sequence gaps, duplicate or older sequence
        // numbers) count there, not in the runner's counters: both go into the health.
        let (mut gaps, mut refused) = (0u64, 0u64);
        for inp in &self.nodes[i].inputs {
            let st = self.carrier.input_stats(inp.spec.topic);
            gaps += st.seq_gaps;
            refused += st.rejected;
        }
        let n = &mut self.nodes[i];
        let sh = n.svc.health();
        let mut h = Health {
            state: state.unwrap_or(sh.state),
            conditions: sh.conditions,
            deadline_misses: n.deadline_misses,
            cpu_s,
            max_rss_kb,
            ..Default::default()
        };
        h.input_seq_gaps = gaps;
        h.inputs_rejected = refused;
        for inp in &n.inputs {
            h.inputs_received += inp.counters.received;
            h.inputs_rejected += inp.counters.rejected;
            h.input_seq_gaps += inp.counters.seq_gaps;
            h.inputs_late += inp.counters.late;
        }
        h.outputs_published = n.outputs.iter().map(|o| o.counters.published).sum();
        h.header.t_valid_ns = t.ns();
        h.header.seq = n.health_seq;
        h.header.source_id = n.id as u32;
        h.header.seq_epoch = self.carrier.seq_epoch();
        h.header.t_pub_mono_ns = self.clock.now().ns();
        n.health_seq += 1;
        let msg = Msg::Health(h);
        self.sink.published(n.id, &msg)?;
        self.carrier.publish(&msg)
    }

    /// Release held outputs whose time has come (real time).
    fn release_held(&mut self) -> Result<bool, RunError> {
        let Some(map) = self.realtime() else {
            return Ok(false);
        };
        let now = self.clock.now();
        let mut any = false;
        for i in 0..self.nodes.len() {
            while let Some((r, msg)) = self.nodes[i].held.front().copied() {
                if now < map.mono_of(r) {
                    break;
                }
                self.nodes[i].held.pop_front();
                let late = now.minus(map.mono_of(r)).max(0) as u64;
                if late > self.cfg.deadline_miss_ns {
                    self.nodes[i].deadline_misses += 1;
                }
                self.publish(i, msg)?;
                any = true;
            }
        }
        Ok(any)
    }

    /// Publish node `i`'s watermark if it changed (`force`: also if not: the heartbeat).
    fn announce(&mut self, i: usize, force: bool) -> Result<(), RunError> {
        let bound = self.lower_bound(i);
        let n = &self.nodes[i];
        let oc = n.phase >= Phase::OutputsComplete;
        let dr = n.phase >= Phase::InputsDrained;
        // No bound yet (a driven service before its producer's first watermark): nothing
        // can be claimed, not even by the heartbeat.
        let Some(b) = bound else {
            return Ok(());
        };
        let state = (b.ns(), oc, dr);
        if n.last_announced == Some(state) && !force {
            self.nodes[i].steps_since_announce = 0;
            return Ok(());
        }
        self.last_announce = Instant::now();
        let mut p = Progress {
            completed_through_ns: b.ns(),
            outputs_complete: oc as u32,
            inputs_drained: dr as u32,
            ..Default::default()
        };
        p.header.t_valid_ns = b.ns().min(u64::MAX - 1);
        let id = n.id;
        self.carrier.publish_progress(id, &p)?;
        let n = &mut self.nodes[i];
        n.last_announced = Some(state);
        n.steps_since_announce = 0;
        Ok(())
    }

    /// Move services through outputs complete -> inputs drained -> exited.
    fn advance_phases(&mut self) -> Result<bool, RunError> {
        let mut changed = false;
        for i in 0..self.nodes.len() {
            match self.nodes[i].phase {
                Phase::Running => {
                    let done = matches!(self.nodes[i].blocked, Some(Blocked::Finished))
                        && self.nodes[i].held.is_empty();
                    if done {
                        self.nodes[i].phase = Phase::OutputsComplete;
                        self.announce(i, false)?;
                        changed = true;
                    }
                }
                Phase::OutputsComplete => {
                    let producers: Vec<SourceId> = self.nodes[i]
                        .inputs
                        .iter()
                        .filter_map(|s| s.producer)
                        .collect();
                    if producers
                        .iter()
                        .all(|p| self.producer_view(*p, false).is_none_or(|v| v.1))
                    {
                        let n = &mut self.nodes[i];
                        for inp in &mut n.inputs {
                            inp.counters.unused_at_end += inp.queue.len() as u64;
                            inp.queue.clear();
                        }
                        n.phase = Phase::InputsDrained;
                        self.announce(i, false)?;
                        changed = true;
                    }
                }
                Phase::InputsDrained => {
                    let consumers: Vec<SourceId> = self.nodes[i]
                        .outputs
                        .iter()
                        .flat_map(|o| o.consumers.iter().copied())
                        .collect();
                    if consumers.iter().all(|c| self.consumer_view(*c).1) {
                        self.nodes[i].phase = Phase::Exited;
                        changed = true;
                    }
                }
                Phase::Exited => {}
            }
        }
        Ok(changed)
    }

    /// What node `i` is waiting for, in words (for errors).
    fn describe_wait(&self, i: usize) -> Option<(SourceId, String)> {
        let n = &self.nodes[i];
        let me = n.id.process_name();
        let bound_of = |p: SourceId| -> String {
            match self.producer_view(p, true) {
                Some((_, true)) => "its outputs are complete".into(),
                Some((Some(b), false)) => format!("it announced {b}"),
                _ => "it has announced nothing".into(),
            }
        };
        match n.phase {
            Phase::Running => match n.blocked? {
                Blocked::Input {
                    producer,
                    topic,
                    need,
                } => Some((
                    producer,
                    format!(
                        "{me} waits for {} to pass {need} on {} ({})",
                        producer.process_name(),
                        topic.key(),
                        bound_of(producer)
                    ),
                )),
                Blocked::Driving { producer, topic } => Some((
                    producer,
                    format!(
                        "{me} waits for {} on {} ({})",
                        topic.key(),
                        producer.process_name(),
                        bound_of(producer)
                    ),
                )),
                Blocked::FlowControl { consumer, topic } => Some((
                    consumer,
                    format!(
                        "{me} waits for {} to consume {} (flow control)",
                        consumer.process_name(),
                        topic.key()
                    ),
                )),
                Blocked::Deadline(_) | Blocked::Finished => None,
            },
            Phase::OutputsComplete => n
                .inputs
                .iter()
                .filter_map(|s| s.producer)
                .find(|p| !self.producer_view(*p, false).is_none_or(|v| v.1))
                .map(|p| {
                    (
                        p,
                        format!(
                            "{me} has finished and waits for {} to finish its outputs",
                            p.process_name()
                        ),
                    )
                }),
            Phase::InputsDrained => n
                .outputs
                .iter()
                .flat_map(|o| o.consumers.iter().copied())
                .find(|c| !self.consumer_view(*c).1)
                .map(|c| {
                    (
                        c,
                        format!(
                            "{me} has finished and waits for {} to drain its inputs",
                            c.process_name()
                        ),
                    )
                }),
            Phase::Exited => None,
        }
    }

    /// Nobody can step: wait for a deadline or for a peer, checking the peers we wait on.
    fn wait(&mut self) -> Result<(), RunError> {
        let until = self.realtime().and_then(|map| {
            self.nodes
                .iter()
                .filter_map(|n| {
                    let step = match n.blocked {
                        Some(Blocked::Deadline(d)) => Some(d),
                        _ => None,
                    };
                    let held = n.held.front().map(|(r, _)| map.mono_of(*r));
                    match (step, held) {
                        (Some(a), Some(b)) => Some(a.min(b)),
                        (a, b) => a.or(b),
                    }
                })
                .min()
        });
        let waits: Vec<(SourceId, String)> = (0..self.nodes.len())
            .filter_map(|i| self.describe_wait(i))
            .collect();
        let remote_wait = waits.iter().find(|(p, _)| self.peers.contains_key(p));
        if until.is_none() && remote_wait.is_none() {
            // Nothing to wait for locally and nobody remote to wait on.
            let what = if waits.is_empty() {
                "no service is waiting on anything".to_string()
            } else {
                waits
                    .iter()
                    .map(|(_, w)| w.clone())
                    .collect::<Vec<_>>()
                    .join("; ")
            };
            return Err(RunError::Deadlock(what));
        }
        if let Some((peer, waiting)) = remote_wait.cloned() {
            let started = *self.waiting_since.get_or_insert_with(Instant::now);
            let heard = self
                .peers
                .get(&peer)
                .map(|v| v.last_heard)
                .unwrap_or(started);
            let silent = heard.max(started).elapsed();
            if silent > self.cfg.peer_timeout {
                let state = match self.carrier.peer_state(peer) {
                    Ok((s, _)) => s,
                    Err(source) => {
                        return Err(RunError::PeerCheck {
                            peer: peer.process_name(),
                            waiting,
                            source,
                        });
                    }
                };
                if state != PeerState::Alive
                    && self.cfg.peer_rejoin_wait.is_some_and(|w| silent <= w)
                {
                    // Real time: it may be restarted (systemd, `navbox run --restart`) and
                    // rejoin; wait for it, saying so once.
                    if self.awaiting_rejoin != Some(peer) {
                        self.awaiting_rejoin = Some(peer);
                        tracing::warn!(
                            peer = peer.process_name(),
                            state = ?state,
                            waiting = %waiting,
                            "peer is not running; waiting for it to rejoin"
                        );
                        self.status(&format!(
                            "degraded: {} is not running, waiting for it to rejoin",
                            peer.process_name()
                        ));
                    }
                    return self.carrier.wait(self.clock, until);
                }
                match state {
                    PeerState::Dead => {
                        return Err(RunError::PeerDied {
                            peer: peer.process_name(),
                            waiting,
                        });
                    }
                    PeerState::Absent => {
                        return Err(RunError::PeerGone {
                            peer: peer.process_name(),
                            waiting,
                        });
                    }
                    PeerState::Alive if silent > 2 * self.cfg.peer_timeout => {
                        return Err(RunError::PeerSilent {
                            peer: peer.process_name(),
                            silent_s: silent.as_secs_f64(),
                            condition: self.peer_condition(peer).1,
                            waiting,
                        });
                    }
                    // Noticed (and reported) by check_peers; waited for up to twice the
                    // timeout.
                    PeerState::Alive => {}
                }
            }
        }
        self.carrier.wait(self.clock, until)
    }

    fn reports(&self, result: &Result<(), RunError>) -> Vec<ProcessReport> {
        let (cpu_s, max_rss_kb) = crate::clock::process_usage();
        let wall_s = self.wall0.elapsed().as_secs_f64();
        self.nodes
            .iter()
            .map(|n| {
                let mut r = ProcessReport {
                    process: n.id.process_name().to_string(),
                    outcome: match result {
                        Ok(()) => "ok".into(),
                        Err(e) => e.to_string(),
                    },
                    rejected: n.rejected.clone(),
                    deadline_misses: n.deadline_misses,
                    max_lateness_us: n.max_late_ns as f64 * 1e-3,
                    steps: n.steps,
                    completed_s: n.wm.map(|w| w.as_s()).unwrap_or(0.0),
                    wall_s,
                    cpu_s,
                    max_rss_kb,
                    figures: n.svc.figures(),
                    peer_silences: self.silences.clone(),
                    ..Default::default()
                };
                for inp in &n.inputs {
                    let key = inp.spec.topic.key();
                    let s = self.carrier.input_stats(inp.spec.topic);
                    let mut c = inp.counters;
                    c.seq_gaps += s.seq_gaps;
                    c.rejected += s.rejected;
                    c.restarts += s.restarts;
                    if s.rejected > 0 {
                        *r.rejected
                            .entry(format!("{key}.duplicate_seq"))
                            .or_default() += s.rejected;
                    }
                    r.topics.entry(key.to_string()).or_default().received = c.received;
                    let e = r.topics.entry(key.to_string()).or_default();
                    *e = TopicCounters {
                        published: e.published,
                        ..c
                    };
                    add_stage(&mut r, format!("hop.{key}"), &inp.hop, &[]);
                    add_stage(
                        &mut r,
                        format!("valid_to_rx.{key}"),
                        &inp.valid_to_rx,
                        &inp.trace_rx,
                    );
                    add_stage(
                        &mut r,
                        format!("valid_to_use.{key}"),
                        &inp.valid_to_use,
                        &inp.trace_use,
                    );
                }
                for o in &n.outputs {
                    let key = o.topic.key();
                    r.topics.entry(key.to_string()).or_default().published = o.counters.published;
                    add_stage(
                        &mut r,
                        format!("valid_to_pub.{key}"),
                        &o.valid_to_pub,
                        &o.trace_pub,
                    );
                }
                add_stage(&mut r, "step".to_string(), &n.step_time, &[]);
                for (key, c) in self.carrier.progress_counters() {
                    r.topics.insert(key.to_string(), c);
                }
                r
            })
            .collect()
    }
}

/// A stage of a report: its summary, its percentile curve and its trace (when measured).
fn add_stage(r: &mut ProcessReport, key: String, h: &LatencyHist, trace: &[(u64, i64)]) {
    if h.is_empty() {
        return;
    }
    r.latency_us.insert(key.clone(), h.summary());
    r.latency_curves_us.insert(key.clone(), h.curve());
    if !trace.is_empty() {
        r.latency_trace_ns.insert(key, trace.to_vec());
    }
}
