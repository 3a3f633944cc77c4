//! Read-only attachment to a running system's domain, for monitors (`navbox top`).
//!
//! An [`Observer`] is a node of its own (`navbox-top`) with one subscriber per topic and
//! nothing else. What makes it read-only, and why the system cannot tell it is there:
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
//!   system nothing). It copies each sample out and releases it at once, so it never holds
//!   the publisher's memory. A slow or stopped observer loses its own oldest samples, which
//!   it counts as its own losses; the system's queues are separate per subscriber.
//! * **Nothing created, nothing cleaned.** Services are only opened, never created (a topic
//!   that does not exist is reported absent). The observer's node does not remove dead
//!   nodes' resources (iceoryx2 does so by default on node creation, service open and node
//!   drop): a crashed process stays visible as dead to its peers, as it would without the
//!   observer.
//!
//! What it costs the system: one more queue push per message on each publisher (tens of ns),
//! one subscriber slot per topic (navbox topics allow 4), and while attached, its node's
//! files in the domain (released when it detaches; the launcher waits for that, bounded, see
//! [`foreign_live_nodes`]).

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

/// The name of an observer's node (distinct from every process name, so a runner's peer
/// liveness check never mistakes it for a peer).
pub const OBSERVER_NODE_NAME: &str = "navbox-top";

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

macro_rules! observed_topics {
    ($($v:ident: $t:ty = $c:expr => $wrap:expr),* $(,)?) => {
        enum AnyObsSub {
            $($v(PsFactory<$t>, Subscriber<ipc::Service, $t, ()>),)*
        }

        /// The topics an observer watches, by key, in display order.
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

        impl AnyObsSub {
            /// Copy out every queued sample.
            fn drain(&self, into: &mut Vec<(Observed, u64)>) -> Result<(), String> {
                match self {
                    $(AnyObsSub::$v(_, s) => loop {
                        match s.receive() {
                            Ok(Some(sample)) => {
                                let m: $t = *sample.payload();
                                drop(sample);
                                into.push((($wrap)(m), mono_now().ns()));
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

struct ObsTopic {
    key: &'static str,
    sub: Option<AnyObsSub>,
    attach: TopicAttach,
}

/// A read-only presence in a running system's domain (see the module docs).
pub struct Observer {
    node: Node<ipc::Service>,
    config: Config,
    topics: Vec<ObsTopic>,
}

impl Observer {
    /// Create the observer's node in the domain configured by `config` (see
    /// [`observer_config`]) and open every topic that exists.
    pub fn attach(config: &Config) -> Result<Self, TransportError> {
        let name = NodeName::new(OBSERVER_NODE_NAME).map_err(iox("node name"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(iox("observer node creation"))?;
        let mut o = Observer {
            node,
            config: config.clone(),
            topics: OBSERVED_TOPICS
                .iter()
                .map(|k| ObsTopic {
                    key: k,
                    sub: None,
                    attach: TopicAttach::Absent,
                })
                .collect(),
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

    /// Copy out everything queued on every attached topic, with its receive time
    /// (`CLOCK_MONOTONIC`, ns). A topic whose receive fails (its shared memory removed under
    /// it) is dropped and reported refused; never an error for the caller.
    pub fn poll(&mut self, into: &mut Vec<(Observed, u64)>) {
        for t in &mut self.topics {
            if let Some(s) = &t.sub
                && let Err(e) = s.drain(into)
            {
                t.sub = None;
                t.attach = TopicAttach::Refused(format!("receive failed: {e}"));
            }
        }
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
        let mut obs = Observer::attach(&config).unwrap();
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
        drop(obs);
        assert!(foreign_live_nodes(&domain, &["imu-frontend", "nav-computer"]).is_empty());
        drop((publ, sub, imu, nav));
        domain.remove_leftovers();
    }
}
