//! The service interface: each navbox process is a [`Service`], a step function over
//! scenario time that holds no transport and reads no clock.
//!
//! A service declares what it reads ([`InputSpec`]: a topic, the look-ahead it may assume on
//! it, whether its messages drive the service's steps) and what it writes ([`TopicId`]s).
//! The runner (`navbox-runtime`) decides *when* `step(t)` may run (the gate: lockstep
//! watermarks or real-time deadlines) and *how* messages move (the carrier: iceoryx2 ports
//! or in-memory queues), and owns the start and drain handshakes, counters, health and the
//! report. The same service value therefore runs as a process of the deployed system, in
//! one process with the others (Monte Carlo, sweeps), or under a test with a fake clock.
//!
//! ## The as-of rule
//! Before `step(t)` the runner delivers, in arrival order, every queued message of a
//! non-driving input with `t_valid + lookahead <= t`, then (for a driven service) the
//! driving message whose `t_valid` is `t`. A message is delivered exactly once. In lockstep
//! the runner waits until every producer has passed `t - lookahead`, so the delivered set
//! is the same however the processes are scheduled: that is what makes a run deterministic
//! and the in-process digest equal to the three-process one. In real time nobody waits: the
//! same rule selects among what has arrived, and what arrives after it was due is counted
//! as late.

use crate::config::ConfigError;
use crate::fsutil::FileError;
use crate::time::ScenarioTime;
use navbox_protocol::{Msg, SourceId, TopicId};

/// One input of a service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputSpec {
    pub topic: TopicId,
    /// Declared latency of the link, ns: `step(t)` sees the messages valid at or before
    /// `t - lookahead_ns`. It is a physical latency of the system (never 0 for an edge of
    /// the closed loop) and the look-ahead that lets lockstep run the services in parallel.
    pub lookahead_ns: u64,
    /// The service steps at the times of validity of this input's messages (the nav
    /// computer on the IMU). At most one input drives; its look-ahead is 0.
    pub drives: bool,
    /// Record every delivered message (`rec/<key>_delivered.nbrec`), so the input a service
    /// actually used can be compared between runs.
    pub record: bool,
    /// Real time only: hand each message to the service the moment it arrives
    /// ([`Service::deliver_at`], with the arrival instant), not at the service's next step,
    /// the way a receiver's processor writes its NCOs when aiding comes in rather than at
    /// the next correlator dump. Lockstep keeps the as-of rule with the look-ahead (that is
    /// what makes it deterministic).
    pub on_arrival: bool,
}

impl InputSpec {
    pub const fn driving(topic: TopicId) -> Self {
        InputSpec {
            topic,
            lookahead_ns: 0,
            drives: true,
            record: false,
            on_arrival: false,
        }
    }
    pub const fn with_lookahead(topic: TopicId, lookahead_ns: u64) -> Self {
        InputSpec {
            topic,
            lookahead_ns,
            drives: false,
            record: false,
            on_arrival: false,
        }
    }
    pub const fn recorded(mut self) -> Self {
        self.record = true;
        self
    }
    /// See [`InputSpec::on_arrival`].
    pub const fn on_arrival(mut self) -> Self {
        self.on_arrival = true;
        self
    }
}

/// Why an input message was refused. Counted per topic and reason; a refused message
/// never reaches the service's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Rejection {
    /// A NaN or infinite value.
    NonFinite,
    /// Time of validity not after the previous accepted one (duplicate or out of order).
    NotMonotonic,
    /// Time of validity far beyond the end of the run (a corrupt timestamp).
    TimeOutOfRange,
    /// Interval length not positive or not matching the time step.
    BadInterval,
    /// Finite but physically implausible (beyond the sensor's range, a variance <= 0 ...).
    Implausible,
}

impl Rejection {
    pub fn as_str(self) -> &'static str {
        match self {
            Rejection::NonFinite => "non_finite",
            Rejection::NotMonotonic => "not_monotonic",
            Rejection::TimeOutOfRange => "time_out_of_range",
            Rejection::BadInterval => "bad_interval",
            Rejection::Implausible => "implausible",
        }
    }
}

/// A message a step produced, with its release time: `None` = now; `Some(r)` = not before
/// scenario time `r` (real time holds it until its deadline; lockstep publishes it at once,
/// since consumers apply it by the as-of rule anyway).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outgoing {
    pub msg: Msg,
    pub release: Option<ScenarioTime>,
}

/// Where a step puts its outputs (capacity reserved once; no allocation per step).
#[derive(Debug, Default)]
pub struct Outbox {
    items: Vec<Outgoing>,
}

impl Outbox {
    pub fn with_capacity(n: usize) -> Self {
        Outbox {
            items: Vec::with_capacity(n),
        }
    }
    /// Publish now. The header's `t_valid_ns` must be set; the runner fills the rest.
    pub fn publish(&mut self, msg: impl Into<Msg>) {
        self.items.push(Outgoing {
            msg: msg.into(),
            release: None,
        });
    }
    /// Publish at scenario time `release` (a processing delay of the modelled device).
    pub fn publish_at(&mut self, msg: impl Into<Msg>, release: ScenarioTime) {
        self.items.push(Outgoing {
            msg: msg.into(),
            release: Some(release),
        });
    }
    pub fn drain(&mut self) -> std::vec::Drain<'_, Outgoing> {
        self.items.drain(..)
    }
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

/// A service's own view of its health, carried in every health message (1 Hz of scenario
/// time and at the end). `state` is a `navbox_protocol::health_state` value; `conditions` a
/// bit set each service documents.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServiceHealth {
    pub state: u32,
    pub conditions: u32,
}

/// Errors that stop a service.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    File(#[from] FileError),
    /// Bad input data (a file's content), with where it is.
    #[error("{0}")]
    Input(String),
    #[error("{0}")]
    Other(String),
}

/// A navbox service: a step function over scenario time.
///
/// Contract:
/// - every message a step publishes has `t_valid_ns >= t` (a service never publishes into
///   its past), so "my next step is at t" tells consumers that nothing older will come;
/// - `step` is called with strictly increasing `t`;
/// - a service holds no transport and reads no clock; randomness comes from its seeded
///   streams, so the same inputs give the same outputs.
pub trait Service {
    /// Which process this service is.
    fn id(&self) -> SourceId;
    /// What it reads (asked once, at start).
    fn inputs(&self) -> Vec<InputSpec>;
    /// What it writes (asked once, at start). Health is published by the runner.
    fn outputs(&self) -> Vec<TopicId>;
    /// A service with its own schedule: the time of its next step, `None` when it has no
    /// more (its outputs are complete). A driven service returns `None`: its steps are the
    /// times of validity of its driving input.
    fn next_step(&self) -> Option<ScenarioTime>;
    /// Take one input message (due by the as-of rule, or the driving message of the coming
    /// step). `Err` refuses it: it is counted and must leave the state untouched.
    fn deliver(&mut self, msg: &Msg) -> Result<(), Rejection>;
    /// Real time, an [`InputSpec::on_arrival`] input: take `msg`, which arrived at scenario
    /// time `at` (between two steps). The default is [`Service::deliver`].
    fn deliver_at(&mut self, msg: &Msg, at: ScenarioTime) -> Result<(), Rejection> {
        let _ = at;
        self.deliver(msg)
    }
    /// Compute everything for scenario time `t`.
    fn step(&mut self, t: ScenarioTime, out: &mut Outbox) -> Result<(), ServiceError>;
    /// The step's work that its outputs do not wait for (the nav computer's covariance
    /// propagation): called by the runner right after the step's outputs are published,
    /// in every mode, so it is off the latency path and the results do not depend on it.
    fn after_publish(&mut self) {}
    /// Health as the service sees it.
    fn health(&self) -> ServiceHealth {
        ServiceHealth {
            state: navbox_protocol::health_state::RUNNING,
            conditions: 0,
        }
    }
    /// Real time only: this process starts into a system that has been running since
    /// scenario time 0 (it was restarted), and its first step comes at or after `at`. The
    /// service skips what it can no longer do in time (an own schedule before `at`) and
    /// prepares to re-initialise from its inputs; it never publishes anything valid before
    /// `at` (no stale data). Returns what it did, for the process's log. Never called in
    /// lockstep, in process or in Monte Carlo runs, so it cannot affect their results.
    fn rejoin(&mut self, at: ScenarioTime) -> Result<String, ServiceError> {
        Ok(format!("joining at {at}"))
    }
    /// The service's typed figures for its report (a serialised struct it documents).
    fn figures(&self) -> serde_json::Value;
    /// The run is over (`complete`: it ran to its end; false: it stopped on an error or a
    /// signal). Side outputs (RINEX, NMEA files) are committed only when complete.
    fn finish(&mut self, complete: bool) -> Result<(), ServiceError> {
        let _ = complete;
        Ok(())
    }
}
