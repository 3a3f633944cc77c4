//! The one live observer of a running system: read-only subscribers, tallies, the health
//! view and the loss accounting, shared by `navbox top`, the soak monitor and the chaos
//! injector.
//!
//! An [`Observer`] is a node of its own (named by its user: `navbox-top`, `navbox-soak`,
//! `navbox-chaos`, never a process's name) with one subscriber on each topic it was asked
//! for ([`ObserverSpec`]) and nothing else. Each topic is taken either as whole messages
//! (handed to the caller) or as headers only (tallied, nothing handed on: `top` does not copy
//! the 1-kHz IMU stream out). Whatever is taken, [`Tallies`] count it: messages and sequence
//! gaps per topic and publisher, the observer's own queue losses apart from the system's,
//! the newest time of validity and publish time, the latency of each hop from the headers'
//! times, and the newest [`Health`](navbox_protocol::Health) of each process
//! ([`tally::HealthView`]). What makes it read-only, and why the system cannot tell it is there:
//!
//! * **No flow control, gating or shutdown.** Those run on the progress watermarks of the
//!   consumers declared in `TopicId::consumers()` and on the wake event services. An observer
//!   publishes nothing (no watermark, no health), opens no notifier and no listener (it is never
//!   woken and wakes no one; it polls), and is not a member of the run.
//! * **No back-pressure.** Every navbox topic is created with safe overflow
//!   (`Topic::safe_overflow`): a full subscriber queue has its oldest sample overwritten, and
//!   the publisher's send never waits for a subscriber (iceoryx2's `try_send`/`blocking_send`
//!   only retry when safe overflow is off). The observer *requires* safe overflow when it
//!   opens a service, so it refuses to attach to a topic whose publisher could block on it.
//!   Its queue is the service's maximum subscriber buffer (for `imu` 1024 samples, ~1 s at
//!   1 kHz; the publisher's memory is sized for that maximum already, so this costs the
//!   system nothing). It copies each sample out (or its header) and releases it at once, so
//!   it never holds the publisher's memory. A slow or stopped observer loses its own oldest
//!   samples, which it counts as its own losses (`gaps_own_queue`); the system's queues are
//!   separate per subscriber.
//! * **Nothing created, nothing cleaned.** Services are only opened, never created (a topic
//!   that does not exist is reported absent). The observer's node does not remove dead
//!   nodes' resources (iceoryx2 does so by default on node creation, service open and node
//!   drop): a crashed process stays visible as dead to its peers, as it would without the
//!   observer. A launcher that wants its monitor to see a run from its first message, or
//!   with a deeper queue than the topic's (the soak's, [`MonitorQueues`]), creates those
//!   services itself before it starts the processes: the domain's owner creates them, as
//!   the processes would, the observer still only opens them.
//!
//! What it costs the system: one more queue push per message on each publisher (tens of ns),
//! one subscriber slot per topic (navbox topics allow 4), and while attached, its node's
//! files in the domain (released when it detaches; the launcher waits for that, bounded, see
//! [`foreign_live_nodes`]).

pub mod tally;

pub use tally::{Counts, HealthView, ProcessHealth, ProcessState, Tallies, TopicTally, Window};

use super::{Domain, PeerState, TransportError, iox};
use crate::clock::mono_now;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use navbox_protocol::{
    AIDING, Aiding, ChannelStatus, GNSS_EVENTS, GNSS_OBSERVABLES, GNSS_PVT, GNSS_TRACKING,
    GnssObservables, GnssPvt, HEALTH, Health, IMU, ImuSample, Message, Msg, NAV_SOLUTION,
    NavSolution, PROGRESS_GNSS, PROGRESS_IMU, PROGRESS_NAV, Progress, SourceId, Topic,
    TrackingEvent,
};
use tally::{Extra, Seen};

/// The name of `navbox top`'s observer node (each observer's name is distinct from every
/// process name, so a runner's peer liveness check never mistakes it for a peer).
pub const OBSERVER_NODE_NAME: &str = "navbox-top";

/// The node name of a launcher's [`MonitorQueues`].
pub const MONITOR_QUEUES_NODE_NAME: &str = "navbox-launcher";

/// The iceoryx2 configuration of `domain` as an observer uses it: the domain's own (its
/// prefix and root directory, e.g. a deployment's under `/run/navbox/iox2`), with every
/// automatic clean-up of dead nodes off.
pub fn observer_config(domain: &Domain) -> Result<Config, TransportError> {
    let mut config = domain.config()?;
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
    Ok(config)
}

/// A node of the domain as iceoryx2 lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// The node's name (`imu-frontend`, ..., `navbox-top`); empty if unreadable.
    pub name: String,
    pub state: PeerState,
    /// The process that created the node.
    pub pid: Option<i32>,
}

/// Every node of the domain (alive or dead). Reads the domain's node directory only; creates
/// nothing. A domain without a root directory has no nodes.
pub fn list_nodes(config: &Config) -> Vec<NodeInfo> {
    let mut out = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |ns| {
        let (id, details, state) = match &ns {
            NodeState::Alive(v) => (
                *iceoryx2::node::NodeView::id(v),
                iceoryx2::node::NodeView::details(v).clone(),
                PeerState::Alive,
            ),
            NodeState::Dead(v) => (
                *iceoryx2::node::NodeView::id(v),
                iceoryx2::node::NodeView::details(v).clone(),
                PeerState::Dead,
            ),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                return CallbackProgression::Continue;
            }
        };
        out.push(NodeInfo {
            name: details
                .map(|d| d.name().as_str().to_string())
                .unwrap_or_default(),
            state,
            pid: id.pid::<ipc::Service>().ok().map(|p| p.value()),
        });
        CallbackProgression::Continue
    });
    out
}

/// Live nodes of `domain` whose names are not in `members` (observers such as `navbox top`).
/// The launcher gives them a moment to detach before it counts the domain's leftover files.
pub fn foreign_live_nodes(domain: &Domain, members: &[&str]) -> Vec<NodeInfo> {
    let Ok(config) = observer_config(domain) else {
        return Vec::new();
    };
    list_nodes(&config)
        .into_iter()
        .filter(|n| n.state == PeerState::Alive && !members.contains(&n.name.as_str()))
        .collect()
}

/// What an observer received.
#[derive(Debug, Clone, Copy)]
// Copied by value like `Msg` itself (the data variant is a wire message); boxing would cost an
// allocation per message.
#[allow(clippy::large_enum_variant)]
pub enum Observed {
    /// A data message (any `TopicId`).
    Data(Msg),
    /// A progress watermark of process `from`.
    Progress { from: SourceId, progress: Progress },
}

/// How one topic is attached.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TopicAttach {
    /// Subscribed, with this queue length; the service has this many subscribers
    /// (the observer included) at the last look.
    Attached { buffer: usize, subscribers: usize },
    /// The service does not exist (not published in this system, or not yet).
    Absent,
    /// It exists but the observer could not attach (no subscriber slot left, a
    /// safe-overflow mismatch, a type mismatch ...): the reason.
    Refused(String),
}

/// How an observer takes a topic's messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Take {
    /// Whole messages, handed to the caller of [`Observer::poll`] (and tallied).
    Messages,
    /// Headers only (and what the tallies use of the payload: a health message, an aiding's
    /// IMU publish time): tallied, nothing handed on.
    Headers,
}

/// What an observer watches: its node's name and the topics, by key, with how each is
/// taken. [`Observer::poll`] drains the topics in this order.
#[derive(Debug, Clone)]
pub struct ObserverSpec {
    pub node_name: &'static str,
    pub topics: Vec<(&'static str, Take)>,
}

impl ObserverSpec {
    /// No topic yet.
    pub fn new(node_name: &'static str) -> Self {
        ObserverSpec {
            node_name,
            topics: Vec::new(),
        }
    }
    /// Every topic ([`OBSERVED_TOPICS`]), as whole messages.
    pub fn every_topic(node_name: &'static str) -> Self {
        ObserverSpec {
            node_name,
            topics: OBSERVED_TOPICS
                .iter()
                .map(|k| (*k, Take::Messages))
                .collect(),
        }
    }
    /// Watch `key` (again: change how it is taken).
    pub fn watch(mut self, key: &'static str, take: Take) -> Self {
        match self.topics.iter_mut().find(|(k, _)| *k == key) {
            Some(t) => t.1 = take,
            None => self.topics.push((key, take)),
        }
        self
    }
}

/// What the tallies use of a payload beyond its header.
trait Tallied {
    fn extra(&self) -> Extra {
        Extra::None
    }
}
impl Tallied for ImuSample {}
impl Tallied for GnssPvt {}
impl Tallied for NavSolution {}
impl Tallied for ChannelStatus {}
impl Tallied for TrackingEvent {}
impl Tallied for GnssObservables {}
impl Tallied for Progress {}
impl Tallied for Aiding {
    fn extra(&self) -> Extra {
        Extra::Upstream(self.imu_t_pub_mono_ns)
    }
}
impl Tallied for Health {
    fn extra(&self) -> Extra {
        Extra::Health(*self)
    }
}

/// The key of the topic an observed message came on.
pub fn observed_key(o: &Observed) -> &'static str {
    match o {
        Observed::Data(m) => m.topic().key(),
        Observed::Progress { from, .. } => match from {
            SourceId::ImuFrontend => PROGRESS_IMU.key,
            SourceId::GnssReceiver => PROGRESS_GNSS.key,
            _ => PROGRESS_NAV.key,
        },
    }
}

/// What the tallies see of an observed message (received at `rx_ns`).
pub fn seen_of(o: &Observed, rx_ns: u64) -> Seen {
    let (header, extra) = match o {
        Observed::Data(Msg::Aiding(a)) => (a.header, a.extra()),
        Observed::Data(Msg::Health(h)) => (h.header, h.extra()),
        Observed::Data(m) => (*m.header(), Extra::None),
        Observed::Progress { progress, .. } => (progress.header, Extra::None),
    };
    Seen {
        header,
        extra,
        rx_ns,
    }
}

macro_rules! observed_topics {
    ($($v:ident: $t:ty = $c:expr => $wrap:expr),* $(,)?) => {
        enum AnyObsSub {
            $($v(PsFactory<$t>, Subscriber<ipc::Service, $t, ()>),)*
        }

        /// A service a launcher created for its monitor.
        enum AnyFactory {
            $($v(#[allow(dead_code)] PsFactory<$t>),)*
        }

        /// The topics an observer can watch, by key, in display order.
        pub const OBSERVED_TOPICS: &[&str] = &[$($c.key,)*];

        fn open_any(node: &Node<ipc::Service>, key: &str) -> Result<(AnyObsSub, usize), TopicAttach> {
            match key {
                $(k if k == $c.key => {
                    let (f, s, b) = open_sub(node, &$c)?;
                    Ok((AnyObsSub::$v(f, s), b))
                })*
                _ => Err(TopicAttach::Absent),
            }
        }

        fn create_any(
            node: &Node<ipc::Service>,
            key: &str,
            depth: usize,
        ) -> Result<AnyFactory, TransportError> {
            match key {
                $(k if k == $c.key => Ok(AnyFactory::$v(super::pubsub_service_with_depth(node, &$c, depth)?)),)*
                other => Err(TransportError::Iceoryx {
                    what: format!("monitor queue {other}"),
                    detail: "no such topic".into(),
                }),
            }
        }

        impl AnyObsSub {
            /// Take every queued sample: what the tallies see into `staged`, the message
            /// itself into `into` when taken whole (`marks`: its index there, or `usize::MAX`).
            fn drain(
                &self,
                take: Take,
                staged: &mut Vec<Seen>,
                marks: &mut Vec<usize>,
                into: &mut Vec<(Observed, u64)>,
            ) -> Result<(), String> {
                match self {
                    $(AnyObsSub::$v(_, s) => loop {
                        match s.receive() {
                            Ok(Some(sample)) => {
                                let p: &$t = sample.payload();
                                let header = *p.header();
                                let extra = p.extra();
                                let whole = (take == Take::Messages).then(|| ($wrap)(*p));
                                drop(sample);
                                let rx_ns = mono_now().ns();
                                staged.push(Seen { header, extra, rx_ns });
                                match whole {
                                    Some(m) => {
                                        marks.push(into.len());
                                        into.push((m, rx_ns));
                                    }
                                    None => marks.push(usize::MAX),
                                }
                            }
                            Ok(None) => return Ok(()),
                            Err(e) => return Err(format!("{e:?}")),
                        }
                    },)*
                }
            }

            /// Subscribers of the service now (the observer's own included).
            fn subscribers(&self) -> usize {
                match self {
                    $(AnyObsSub::$v(f, _) => f.dynamic_config().number_of_subscribers(),)*
                }
            }
        }
    };
}

fn progress_of(from: SourceId) -> impl Fn(Progress) -> Observed {
    move |progress| Observed::Progress { from, progress }
}

observed_topics! {
    Imu: ImuSample = IMU => |m| Observed::Data(Msg::Imu(m)),
    GnssPvt: GnssPvt = GNSS_PVT => |m| Observed::Data(Msg::GnssPvt(m)),
    Aiding: Aiding = AIDING => |m| Observed::Data(Msg::Aiding(m)),
    NavSolution: NavSolution = NAV_SOLUTION => |m| Observed::Data(Msg::NavSolution(m)),
    Health: Health = HEALTH => |m| Observed::Data(Msg::Health(m)),
    GnssTracking: ChannelStatus = GNSS_TRACKING => |m| Observed::Data(Msg::GnssTracking(m)),
    GnssEvents: TrackingEvent = GNSS_EVENTS => |m| Observed::Data(Msg::GnssEvents(m)),
    GnssObservables: GnssObservables = GNSS_OBSERVABLES => |m| Observed::Data(Msg::GnssObservables(m)),
    ProgressImu: Progress = PROGRESS_IMU => progress_of(SourceId::ImuFrontend),
    ProgressNav: Progress = PROGRESS_NAV => progress_of(SourceId::NavComputer),
    ProgressGnss: Progress = PROGRESS_GNSS => progress_of(SourceId::GnssReceiver),
}

/// Open an existing service (never create it) requiring safe overflow, and subscribe with
/// the service's largest queue.
type PsFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// An opened service, the observer's subscriber on it, and the subscriber's queue length.
type ObsPort<T> = (PsFactory<T>, Subscriber<ipc::Service, T, ()>, usize);

fn open_sub<T: Message>(
    node: &Node<ipc::Service>,
    topic: &Topic<T>,
) -> Result<ObsPort<T>, TopicAttach> {
    let sn = ServiceName::new(topic.service)
        .map_err(|e| TopicAttach::Refused(format!("service name: {e:?}")))?;
    let service = node
        .service_builder(&sn)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .open()
        .map_err(|e| match e {
            PublishSubscribeOpenError::DoesNotExist
            | PublishSubscribeOpenError::IsMarkedForDestruction => TopicAttach::Absent,
            PublishSubscribeOpenError::IncompatibleOverflowBehavior => TopicAttach::Refused(
                "the service has no safe overflow: a subscriber could block its publisher".into(),
            ),
            other => TopicAttach::Refused(format!("{other:?}")),
        })?;
    let buffer = service.static_config().subscriber_max_buffer_size();
    let sub = service
        .subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|e| TopicAttach::Refused(format!("{e:?}")))?;
    Ok((service, sub, buffer))
}

/// Services a launcher creates in its own run's domain **before it starts the processes**,
/// for its monitor: so the monitor's [`Observer`] finds them at once and sees the run from
/// its first message, and, with a `depth` above the topic's, subscribes with that deeper
/// queue (the soak's monitor: 8192 nav solutions, ~2 s at the lockstep's pace). The
/// processes then open the services with their own capacities, which these satisfy. This is
/// the domain's owner creating services as the processes would: the observer itself still
/// creates nothing. A deeper maximum enlarges the publisher's shared memory of that topic
/// (its samples are sized for every subscriber's largest queue), which is why the soak asks
/// for depth only on the topics no process consumes. Keep it until the observer has
/// detached.
pub struct MonitorQueues {
    _services: Vec<AnyFactory>,
    _node: Node<ipc::Service>,
}

impl MonitorQueues {
    /// Create the services of `topics` (key, subscriber queue depth: 0 for the topic's own).
    pub fn create(domain: &Domain, topics: &[(&str, usize)]) -> Result<Self, TransportError> {
        let config = observer_config(domain)?;
        let name = NodeName::new(MONITOR_QUEUES_NODE_NAME).map_err(iox("node name"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(iox("monitor queues node creation"))?;
        let mut services = Vec::with_capacity(topics.len());
        for (key, depth) in topics {
            services.push(create_any(&node, key, *depth)?);
        }
        Ok(MonitorQueues {
            _services: services,
            _node: node,
        })
    }
}

struct ObsTopic {
    key: &'static str,
    take: Take,
    sub: Option<AnyObsSub>,
    attach: TopicAttach,
    buffer: usize,
}

/// A read-only presence in a running system's domain (see the module docs).
pub struct Observer {
    node: Node<ipc::Service>,
    config: Config,
    topics: Vec<ObsTopic>,
    tallies: Tallies,
    staged: Vec<Seen>,
    marks: Vec<usize>,
    accepted: Vec<bool>,
}

impl Observer {
    /// Create the observer's node in the domain configured by `config` (see
    /// [`observer_config`]) and open every topic of `spec` that exists.
    pub fn attach(config: &Config, spec: &ObserverSpec) -> Result<Self, TransportError> {
        if SourceId::ALL
            .iter()
            .any(|p| p.process_name() == spec.node_name)
        {
            return Err(TransportError::Iceoryx {
                what: "observer node name".into(),
                detail: format!("`{}` is a process's name", spec.node_name),
            });
        }
        let name = NodeName::new(spec.node_name).map_err(iox("node name"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(iox("observer node creation"))?;
        let mut o = Observer {
            node,
            config: config.clone(),
            topics: spec
                .topics
                .iter()
                .map(|(k, take)| ObsTopic {
                    key: k,
                    take: *take,
                    sub: None,
                    attach: TopicAttach::Absent,
                    buffer: 0,
                })
                .collect(),
            tallies: Tallies::default(),
            staged: Vec::new(),
            marks: Vec::new(),
            accepted: Vec::new(),
        };
        o.reopen();
        Ok(o)
    }

    /// Try again to open the topics that are not attached (a service created since, a
    /// subscriber slot freed).
    pub fn reopen(&mut self) {
        for t in &mut self.topics {
            if t.sub.is_none() {
                match open_any(&self.node, t.key) {
                    Ok((s, buffer)) => {
                        t.sub = Some(s);
                        t.buffer = buffer;
                        t.attach = TopicAttach::Attached {
                            buffer,
                            subscribers: 0,
                        };
                    }
                    Err(a) => t.attach = a,
                }
            }
        }
    }

    /// Take everything queued on every attached topic, in the spec's order: tallied, and
    /// the messages of the topics taken whole appended to `into` with their receive time
    /// (`CLOCK_MONOTONIC`, ns), in arrival order. Only accepted messages are handed on (an
    /// old or repeated sequence number is counted, not handed on). A topic whose receive
    /// fails (its shared memory removed under it) is dropped and reported refused; never an
    /// error for the caller.
    pub fn poll(&mut self, into: &mut Vec<(Observed, u64)>) {
        for t in &mut self.topics {
            let Some(s) = &t.sub else { continue };
            self.staged.clear();
            self.marks.clear();
            let start = into.len();
            let res = s.drain(t.take, &mut self.staged, &mut self.marks, into);
            self.tallies
                .see_drain(t.key, t.buffer, &self.staged, &mut self.accepted);
            // Remove what was refused (rare: a duplicate or overtaken message).
            if self.accepted.iter().any(|a| !a) {
                let mut k = 0;
                let mut keep = self
                    .marks
                    .iter()
                    .zip(&self.accepted)
                    .filter(|(m, _)| **m != usize::MAX)
                    .map(|(_, a)| *a);
                into.retain(|_| {
                    let i = k;
                    k += 1;
                    i < start || keep.next().unwrap_or(true)
                });
            }
            if let Err(e) = res {
                t.sub = None;
                t.attach = TopicAttach::Refused(format!("receive failed: {e}"));
            }
        }
    }

    /// What the observer counted.
    pub fn tallies(&self) -> &Tallies {
        &self.tallies
    }

    /// The tallies, to set the time zero or start new windows.
    pub fn tallies_mut(&mut self) -> &mut Tallies {
        &mut self.tallies
    }

    /// How each topic is attached, by key.
    pub fn topics(&self) -> Vec<(&'static str, TopicAttach)> {
        self.topics
            .iter()
            .map(|t| {
                let attach = match (&t.sub, &t.attach) {
                    (Some(s), TopicAttach::Attached { buffer, .. }) => TopicAttach::Attached {
                        buffer: *buffer,
                        subscribers: s.subscribers(),
                    },
                    (_, a) => a.clone(),
                };
                (t.key, attach)
            })
            .collect()
    }

    /// The first topic of the spec that is not attached, and how it stands.
    pub fn not_attached(&self) -> Option<(&'static str, TopicAttach)> {
        self.topics()
            .into_iter()
            .find(|(_, a)| !matches!(a, TopicAttach::Attached { .. }))
    }

    /// Every node of the domain.
    pub fn nodes(&self) -> Vec<NodeInfo> {
        list_nodes(&self.config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::Endpoint;
    use navbox_protocol::Header;

    /// Monitors attached to every topic at once: each topic leaves room for two beside the
    /// system's own subscribers (the consumers of a data topic; for a progress watermark, the
    /// process's neighbours, as the carrier subscribes them).
    #[test]
    fn every_topic_leaves_room_for_two_monitors() {
        use navbox_protocol::{TopicId, progress_topic};
        let data_max = |t: TopicId| match t {
            TopicId::Imu => IMU.max_subscribers,
            TopicId::GnssPvt => GNSS_PVT.max_subscribers,
            TopicId::Aiding => AIDING.max_subscribers,
            TopicId::NavSolution => NAV_SOLUTION.max_subscribers,
            TopicId::Health => HEALTH.max_subscribers,
            TopicId::GnssTracking => GNSS_TRACKING.max_subscribers,
            TopicId::GnssEvents => GNSS_EVENTS.max_subscribers,
            TopicId::GnssObservables => GNSS_OBSERVABLES.max_subscribers,
        };
        for t in TopicId::ALL {
            assert!(t.consumers().len() + 2 <= data_max(t), "{t:?}");
        }
        for p in [
            SourceId::ImuFrontend,
            SourceId::GnssReceiver,
            SourceId::NavComputer,
        ] {
            let mut readers = std::collections::BTreeSet::new();
            for t in TopicId::ALL {
                if t.producer() == Some(p) {
                    readers.extend(t.consumers().iter().copied());
                }
                if t.consumers().contains(&p)
                    && let Some(producer) = t.producer()
                {
                    readers.insert(producer);
                }
            }
            let topic = progress_topic(p).unwrap();
            assert!(
                readers.len() + 2 <= topic.max_subscribers,
                "{}: {} readers",
                topic.key,
                readers.len()
            );
        }
    }

    /// The observer never reads: the publisher is not held up (every send returns), the
    /// system's own subscriber gets everything, and the observer keeps only the newest
    /// samples its queue holds (its own loss, seen as a sequence gap).
    #[test]
    fn a_stalled_observer_loses_its_own_oldest_samples_and_never_holds_up_the_publisher() {
        let domain = Domain::unique();
        let imu = Endpoint::new(&domain, SourceId::ImuFrontend).unwrap();
        let nav = Endpoint::new(&domain, SourceId::NavComputer).unwrap();
        let mut publ = imu.publisher(&IMU, &[]).unwrap();
        let mut sub = nav.subscriber(&IMU).unwrap();
        let config = observer_config(&domain).unwrap();
        let mut obs =
            Observer::attach(&config, &ObserverSpec::every_topic(OBSERVER_NODE_NAME)).unwrap();
        let attach: std::collections::BTreeMap<_, _> = obs.topics().into_iter().collect();
        assert_eq!(
            attach["imu"],
            TopicAttach::Attached {
                buffer: IMU.subscriber_buffer,
                subscribers: 2
            }
        );
        // Services nobody created are reported absent, not created.
        assert_eq!(attach["nav_solution"], TopicAttach::Absent);
        let names: Vec<String> = list_nodes(&config).into_iter().map(|n| n.name).collect();
        assert!(names.iter().any(|n| n == OBSERVER_NODE_NAME), "{names:?}");
        let foreign = foreign_live_nodes(&domain, &["imu-frontend", "nav-computer"]);
        assert_eq!(foreign.len(), 1);
        assert_eq!(foreign[0].pid, Some(std::process::id() as i32));

        let n = 3 * IMU.subscriber_buffer as u64;
        let mut received = 0;
        for k in 0..n {
            let s = ImuSample {
                header: Header {
                    t_valid_ns: k * 1_000_000,
                    ..Default::default()
                },
                ..Default::default()
            };
            publ.publish(&s).unwrap();
            while sub.try_recv().unwrap().is_some() {
                received += 1;
            }
        }
        assert_eq!(received, n);
        assert_eq!(sub.stats().seq_gaps, 0);
        let mut got = Vec::new();
        obs.poll(&mut got);
        let seqs: Vec<u64> = got
            .iter()
            .map(|(o, _)| match o {
                Observed::Data(m) => m.header().seq,
                Observed::Progress { progress, .. } => progress.header.seq,
            })
            .collect();
        let buffer = IMU.subscriber_buffer as u64;
        assert_eq!(seqs.len() as u64, buffer);
        assert_eq!(seqs[0], n - buffer, "the newest samples are kept");
        assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1));
        // Its tallies: the older samples were lost to its own queue, not by the system.
        let c = obs.tallies().counts("imu");
        assert_eq!(
            (c.received, c.gaps_own_queue, c.gaps_upstream),
            (buffer, n - buffer, 0)
        );
        drop(obs);
        assert!(foreign_live_nodes(&domain, &["imu-frontend", "nav-computer"]).is_empty());
        drop((publ, sub, imu, nav));
        domain.remove_leftovers();
    }

    /// A launcher's monitor queues: the observer finds the services before any process
    /// opens them, with the deeper queue; a topic taken as headers is tallied (health view
    /// included) and nothing of it handed on; the processes open the services with their
    /// own capacities; nothing is left once all is dropped.
    #[test]
    fn monitor_queues_give_the_observer_a_deeper_queue_and_headers_are_only_tallied() {
        let domain = Domain::unique();
        let queues =
            MonitorQueues::create(&domain, &[("health", 512), ("nav_solution", 0)]).unwrap();
        let config = observer_config(&domain).unwrap();
        let spec = ObserverSpec::new("navbox-test")
            .watch("health", Take::Headers)
            .watch("nav_solution", Take::Messages)
            .watch("imu", Take::Messages);
        let mut obs = Observer::attach(&config, &spec).unwrap();
        let attach: std::collections::BTreeMap<_, _> = obs.topics().into_iter().collect();
        assert!(matches!(
            attach["health"],
            TopicAttach::Attached { buffer: 512, .. }
        ));
        assert!(matches!(
            attach["nav_solution"],
            TopicAttach::Attached { buffer, .. } if buffer == NAV_SOLUTION.subscriber_buffer
        ));
        assert_eq!(attach["imu"], TopicAttach::Absent);
        assert_eq!(obs.not_attached().map(|t| t.0), Some("imu"));
        // A process's name is refused for an observer.
        assert!(Observer::attach(&config, &ObserverSpec::new("nav-computer")).is_err());

        let nav = Endpoint::new(&domain, SourceId::NavComputer).unwrap();
        let mut hp = nav.publisher(&HEALTH, &[]).unwrap();
        let mut np = nav.publisher(&NAV_SOLUTION, &[]).unwrap();
        for k in 0..600u64 {
            let h = Health {
                header: Header {
                    t_valid_ns: k,
                    ..Default::default()
                },
                state: navbox_protocol::health_state::DEGRADED,
                deadline_misses: k,
                ..Default::default()
            };
            hp.publish(&h).unwrap();
        }
        // A nav solution, a copy of it (same sequence number: refused), the next one.
        let first = np.publish(&NavSolution::default()).unwrap();
        np.send(&first).unwrap();
        np.publish(&NavSolution::default()).unwrap();
        let mut got = Vec::new();
        obs.poll(&mut got);
        let seqs: Vec<u64> = got
            .iter()
            .map(|(o, _)| match o {
                Observed::Data(Msg::NavSolution(n)) => n.header.seq,
                _ => u64::MAX,
            })
            .collect();
        // (`send` counts the copy as published: the next is number 2, one the system never
        // sent.)
        assert_eq!(seqs, [0, 2], "only the nav solutions, the copy refused");
        let c = obs.tallies().counts("nav_solution");
        assert_eq!((c.rejected, c.gaps_upstream, c.gaps_own_queue), (1, 1, 0));
        let c = obs.tallies().counts("health");
        assert_eq!((c.received, c.gaps_own_queue), (512, 600 - 512));
        let v = obs.tallies().health().of(SourceId::NavComputer).unwrap();
        assert_eq!(v.state, ProcessState::Degraded);
        assert_eq!(v.deadline_misses(), 599);
        drop((hp, np, nav, obs, queues));
        domain.remove_leftovers();
    }
}
