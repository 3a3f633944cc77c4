//! The only module of navbox that touches iceoryx2.
//!
//! * [`Domain`]: an isolated iceoryx2 domain (own file prefix and root directory), one per run,
//!   so runs and tests never see each other, and its leftovers can be found and removed.
//! * [`Endpoint`]: a process's node plus its own *wake* event service
//!   (`navbox/v1/wake/<process>`). Publish/subscribe never wakes a sleeper, so every
//!   [`Pub`] notifies the wake services of the processes that consume its topic, and a process
//!   blocks on its one wake listener.
//! * [`Pub`] / [`Sub`]: typed ports opened from a [`Topic`] constant. A `Pub` either stamps
//!   the header itself ([`Pub::publish`]: sequence number, source, publisher epoch, publish
//!   time) or sends a header the runner stamped ([`Pub::send`]); a `Sub` checks it on receipt
//!   (sequence gaps, duplicates, out-of-order, restarts).
//!
//! The runner's side of it (the IPC carrier, `carrier.rs`) builds on these; monitors (`navbox
//! top`, the soak's, chaos's) attach read-only through the one observer, [`observe`].

pub mod observe;

use crate::clock::mono_now;
fn mono_now_ns() -> u64 {
    mono_now().ns()
}
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use navbox_protocol::{Message, MonoNs, SourceId, Topic};
use std::path::PathBuf;
use std::time::Duration;

/// Errors of the transport layer. iceoryx2's own error types are rendered into text here so
/// no other module depends on them.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("invalid domain id `{0}`: use 1-24 characters of [a-z0-9-]")]
    BadDomain(String),
    #[error("invalid iceoryx2 root directory `{}`: give an absolute UTF-8 path", .0.display())]
    BadRoot(PathBuf),
    #[error("iceoryx2 {what}: {detail}")]
    Iceoryx { what: String, detail: String },
}

fn iox<E: core::fmt::Debug>(what: impl Into<String>) -> impl FnOnce(E) -> TransportError {
    let what = what.into();
    move |e| TransportError::Iceoryx {
        what,
        // iceoryx2 reports an exhausted descriptor table as an internal failure: say it.
        detail: match navbox_common::fsutil::descriptor_exhaustion() {
            Some(why) => format!("{e:?}: {why}"),
            None => format!("{e:?}"),
        },
    }
}

/// Where the launcher's domains keep their iceoryx2 root directories (one per run).
pub const DEFAULT_ROOT_BASE: &str = "/tmp/navbox-iox2";

/// An isolated iceoryx2 domain: file prefix `nbx_<id>_` and root directory `<base>/<id>/`
/// (`base` is [`DEFAULT_ROOT_BASE`] unless the run's configuration names another, as a
/// deployment does: `/run/navbox/iox2`, outside `/tmp` so `PrivateTmp=` cannot split it).
/// Each `navbox run` (and each test) uses its own.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Domain {
    pub id: String,
    root_base: PathBuf,
}

impl Domain {
    /// A domain under [`DEFAULT_ROOT_BASE`].
    pub fn new(id: &str) -> Result<Self, TransportError> {
        Self::with_root_base(id, std::path::Path::new(DEFAULT_ROOT_BASE))
    }

    /// A domain whose root directory is `<base>/<id>/` (`base` absolute).
    pub fn with_root_base(id: &str, base: &std::path::Path) -> Result<Self, TransportError> {
        if !base.is_absolute() || base.to_str().is_none() {
            return Err(TransportError::BadRoot(base.to_path_buf()));
        }
        let ok = !id.is_empty()
            && id.len() <= 24
            && id
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
        if ok {
            Ok(Domain {
                id: id.to_string(),
                root_base: base.to_path_buf(),
            })
        } else {
            Err(TransportError::BadDomain(id.to_string()))
        }
    }

    /// A fresh domain id for this process: `r<pid>-<mono ns, base 36>`.
    pub fn unique() -> Self {
        let mut n = mono_now_ns();
        let mut s = String::new();
        while n > 0 {
            let d = (n % 36) as u32;
            s.insert(0, char::from_digit(d, 36).unwrap_or('0'));
            n /= 36;
        }
        Domain {
            id: format!("r{}-{}", std::process::id(), s),
            root_base: PathBuf::from(DEFAULT_ROOT_BASE),
        }
    }

    pub fn prefix(&self) -> String {
        format!("nbx_{}_", self.id)
    }

    pub fn root_dir(&self) -> PathBuf {
        self.root_base.join(format!("{}/", self.id))
    }

    /// The iceoryx2 configuration of this domain.
    pub fn config(&self) -> Result<Config, TransportError> {
        let mut config = Config::default();
        config.global.prefix =
            FileName::new(self.prefix().as_bytes()).map_err(iox("domain prefix"))?;
        let root = self.root_dir();
        let root = Path::new(root.to_string_lossy().as_bytes()).map_err(iox("domain root path"))?;
        config.global.set_root_path(&root);
        Ok(config)
    }

    /// Files this domain left behind: in `/dev/shm` with its prefix, and anything under its
    /// root directory.
    pub fn leftover_files(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        let prefix = self.prefix();
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    out.push(e.path());
                }
            }
        }
        fn walk(p: &std::path::Path, out: &mut Vec<PathBuf>) {
            if let Ok(rd) = std::fs::read_dir(p) {
                for e in rd.flatten() {
                    let path = e.path();
                    if path.is_dir() {
                        walk(&path, out);
                    } else {
                        out.push(path);
                    }
                }
            }
        }
        walk(&self.root_dir(), &mut out);
        out
    }

    /// Remove what the domains of dead launchers left behind (a launcher killed with SIGKILL
    /// cannot clean up its own): every `nbx_r<pid>-*` file in `/dev/shm` and root directory
    /// `/tmp/navbox-iox2/r<pid>-*` whose `<pid>` is no longer a running process. Domains of
    /// live launchers are never touched. Returns how many files were removed.
    pub fn remove_stale() -> usize {
        fn dead_pid(name: &str, prefix: &str) -> bool {
            let Some(rest) = name.strip_prefix(prefix) else {
                return false;
            };
            let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<i32>().ok()) else {
                return false;
            };
            // SAFETY: kill with signal 0 only checks for the process's existence.
            let alive = unsafe { libc::kill(pid, 0) } == 0
                || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM);
            !alive
        }
        let mut n = 0;
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                if dead_pid(&e.file_name().to_string_lossy(), "nbx_r")
                    && std::fs::remove_file(e.path()).is_ok()
                {
                    n += 1;
                }
            }
        }
        if let Ok(rd) = std::fs::read_dir(DEFAULT_ROOT_BASE) {
            for e in rd.flatten() {
                if dead_pid(&e.file_name().to_string_lossy(), "r") {
                    let files = Domain {
                        id: e.file_name().to_string_lossy().to_string(),
                        root_base: PathBuf::from(DEFAULT_ROOT_BASE),
                    }
                    .leftover_files()
                    .len();
                    if std::fs::remove_dir_all(e.path()).is_ok() {
                        n += files;
                    }
                }
            }
        }
        n
    }

    /// Remove every leftover file and the root directory. Returns how many files were removed.
    /// Only for after all processes of the domain have stopped.
    pub fn remove_leftovers(&self) -> usize {
        let files = self.leftover_files();
        let mut n = 0;
        for f in &files {
            if std::fs::remove_file(f).is_ok() {
                n += 1;
            }
        }
        let _ = std::fs::remove_dir_all(self.root_dir());
        n
    }
}

/// Liveness of a peer process as iceoryx2 sees its node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerState {
    Alive,
    /// The process died without cleaning up (crash, SIGKILL).
    Dead,
    /// No node of that name: never started, or stopped cleanly.
    Absent,
}

fn wake_service_name(p: SourceId) -> String {
    format!("navbox/v1/wake/{}", p.process_name())
}

/// A process's presence in a domain.
pub struct Endpoint {
    node: Node<ipc::Service>,
    config: Config,
    source: SourceId,
    seq_epoch: u32,
    _wake_service: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    wake: Listener<ipc::Service>,
}

impl Endpoint {
    pub fn new(domain: &Domain, source: SourceId) -> Result<Self, TransportError> {
        let config = domain.config()?;
        let name = NodeName::new(source.process_name()).map_err(iox("node name"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(iox("node creation"))?;
        let svc = event_service(&node, &wake_service_name(source))?;
        let wake = svc
            .listener_builder()
            .create()
            .map_err(iox("wake listener"))?;
        let t = mono_now_ns();
        let seq_epoch = ((t >> 32) ^ t) as u32 | 1;
        Ok(Endpoint {
            node,
            config,
            source,
            seq_epoch,
            _wake_service: svc,
            wake,
        })
    }

    pub fn source(&self) -> SourceId {
        self.source
    }

    /// This process's publisher epoch (see [`navbox_protocol::Header::seq_epoch`]).
    pub fn seq_epoch(&self) -> u32 {
        self.seq_epoch
    }

    /// A publisher on `topic` that wakes the processes in `wake` after each notify.
    pub fn publisher<T: Message>(
        &self,
        topic: &Topic<T>,
        wake: &[SourceId],
    ) -> Result<Pub<T>, TransportError> {
        let service = pubsub_service(&self.node, topic)?;
        // Every navbox topic has safe overflow (a full subscriber queue loses its oldest
        // sample), so no subscriber can make `send` wait. Should a topic ever turn it off,
        // a full queue drops the new sample for that subscriber instead of blocking the
        // publisher (iceoryx2's default is `RetryUntilDelivered`): a monitor attached with
        // `observe` must never slow the system down.
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(4)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(iox(format!("publisher {}", topic.service)))?;
        let mut notifiers = Vec::with_capacity(wake.len());
        for p in wake {
            let ev = event_service(&self.node, &wake_service_name(*p))?;
            notifiers.push(
                ev.notifier_builder()
                    .create()
                    .map_err(iox("wake notifier"))?,
            );
        }
        Ok(Pub {
            publisher,
            notifiers,
            seq: 0,
            source: self.source as u32,
            seq_epoch: self.seq_epoch,
            key: topic.key,
            dirty: false,
        })
    }

    pub fn subscriber<T: Message>(&self, topic: &Topic<T>) -> Result<Sub<T>, TransportError> {
        let service = pubsub_service(&self.node, topic)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(topic.subscriber_buffer)
            .create()
            .map_err(iox(format!("subscriber {}", topic.service)))?;
        Ok(Sub {
            subscriber,
            stats: SubStats::default(),
            last: None,
            key: topic.key,
            joined_late: false,
        })
    }

    /// Block until some producer wakes this process, or `timeout` passes. All pending
    /// notifications are consumed. Returns true if woken by a notification.
    /// A wait interrupted by a signal (SIGCONT after a stop, a handled SIGTERM) returns
    /// `false` like a timeout; the caller checks its termination flag and loops.
    ///
    /// The wait is `ppoll` on the listener's socket: iceoryx2's own timed wait sets
    /// `SO_RCVTIMEO`, which the kernel counts in scheduler ticks (4 ms here), far too coarse
    /// to wake before a 1 ms deadline; `ppoll` runs on a high-resolution timer.
    ///
    /// A non-blocking drain comes first. iceoryx2 keeps a `NOTIFIED` state in shared memory
    /// beside the socket, and while it is set, notifiers send no datagram (the listener is
    /// known to be notified already). The listener's own drain can leave that state set with
    /// the socket empty. A `ppoll` straight away would then sleep through notifications
    /// that are already pending. That was a lost wake-up, seen as lockstep runs stalling in
    /// 50 ms steps. `try_wait` clears the state, and only then is the socket the whole truth.
    pub fn wait(&self, timeout: Duration) -> Result<bool, TransportError> {
        use iceoryx2::prelude::FileDescriptorBased;
        match self.wake.try_wait(|_| {}) {
            Ok(0) => {}
            Ok(_) => return Ok(true),
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => return Ok(false),
            Err(e) => return Err(iox("wake wait")(e)),
        }
        // SAFETY: the descriptor belongs to the listener, which outlives this call; it is
        // only polled here, never closed or read.
        let fd = unsafe { self.wake.file_descriptor().native_handle() };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd we own, a valid timeout, no signal mask change.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
        if rc < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                return Ok(false);
            }
            return Err(TransportError::Iceoryx {
                what: "wake wait (ppoll)".into(),
                detail: e.to_string(),
            });
        }
        if rc == 0 {
            return Ok(false);
        }
        match self.wake.try_wait(|_| {}) {
            Ok(n) => Ok(n > 0),
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(iox("wake wait")(e)),
        }
    }

    /// Consume pending notifications without blocking.
    pub fn drain_wakeups(&self) -> Result<(), TransportError> {
        self.wake.try_wait(|_| {}).map_err(iox("wake try_wait"))?;
        Ok(())
    }

    /// How iceoryx2 sees the node of peer process `peer`, and the pid of its process
    /// (alive or dead). An error when the nodes cannot be listed (out of descriptors, say):
    /// never taken for a peer that is gone.
    pub fn peer_state(&self, peer: SourceId) -> Result<(PeerState, Option<u32>), TransportError> {
        let mut state = PeerState::Absent;
        let mut pid = None;
        let want = peer.process_name();
        Node::<ipc::Service>::list(&self.config, |ns| {
            let (details, id, dead) = match &ns {
                NodeState::Alive(v) => (
                    iceoryx2::node::NodeView::details(v).clone(),
                    Some(*iceoryx2::node::NodeView::id(v)),
                    false,
                ),
                NodeState::Dead(v) => (
                    iceoryx2::node::NodeView::details(v).clone(),
                    Some(*iceoryx2::node::NodeView::id(v)),
                    true,
                ),
                _ => (None, None, false),
            };
            if let Some(d) = details
                && d.name().as_str() == want
            {
                state = if dead {
                    PeerState::Dead
                } else {
                    PeerState::Alive
                };
                pid = id
                    .and_then(|i| i.pid::<ipc::Service>().ok())
                    .map(|p| p.value() as u32);
                if !dead {
                    return CallbackProgression::Stop;
                }
            }
            CallbackProgression::Continue
        })
        .map_err(iox(format!(
            "listing the domain's nodes (to see whether {want} is alive)"
        )))?;
        Ok((state, pid))
    }
}

fn event_service(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, TransportError> {
    let sn = ServiceName::new(name).map_err(iox(format!("service name {name}")))?;
    node.service_builder(&sn)
        .event()
        .max_notifiers(8)
        .max_listeners(2)
        .open_or_create()
        .map_err(iox(format!("event service {name}")))
}

fn pubsub_service<T: Message>(
    node: &Node<ipc::Service>,
    topic: &Topic<T>,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    TransportError,
> {
    pubsub_service_with_depth(node, topic, topic.subscriber_buffer)
}

/// Create (or open) `topic`'s service with the topic's own capacities but a subscriber
/// queue of up to `depth` (at least the topic's): the processes' services (`depth` the
/// topic's) and a launcher's monitored ones, made deeper for its observer
/// (`observe::MonitorQueues`).
pub(crate) fn pubsub_service_with_depth<T: Message>(
    node: &Node<ipc::Service>,
    topic: &Topic<T>,
    depth: usize,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    TransportError,
> {
    let sn =
        ServiceName::new(topic.service).map_err(iox(format!("service name {}", topic.service)))?;
    node.service_builder(&sn)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(depth.max(topic.subscriber_buffer))
        .history_size(topic.history)
        .max_publishers(topic.max_publishers)
        .max_subscribers(topic.max_subscribers)
        .enable_safe_overflow(topic.safe_overflow)
        .open_or_create()
        .map_err(iox(format!("service {}", topic.service)))
}

/// A typed publisher that owns the header: sequence numbers, source id, publisher epoch and
/// publish time are filled here and nowhere else.
pub struct Pub<T: Message> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifiers: Vec<Notifier<ipc::Service>>,
    seq: u64,
    source: u32,
    seq_epoch: u32,
    key: &'static str,
    dirty: bool,
}

impl<T: Message> Pub<T> {
    /// Publish `msg` (its `header.t_valid_ns` must be set). The header's other fields are
    /// overwritten; the message as sent is returned for recording.
    pub fn publish(&mut self, msg: &T) -> Result<T, TransportError> {
        let mut m = *msg;
        let h = m.header_mut();
        h.seq = self.seq;
        h.source_id = self.source;
        h.seq_epoch = self.seq_epoch;
        h.t_pub_mono_ns = mono_now_ns();
        self.send(&m)?;
        Ok(m)
    }

    /// Send `msg` with the header as it is (stamped by the runner).
    pub fn send(&mut self, msg: &T) -> Result<(), TransportError> {
        let m = *msg;
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(iox(format!("loan on {}", self.key)))?;
        let sample = sample.write_payload(m);
        sample
            .send()
            .map_err(iox(format!("send on {}", self.key)))?;
        self.seq += 1;
        self.dirty = true;
        Ok(())
    }

    /// Wake the consuming processes (if anything was published since the last notify).
    pub fn notify(&mut self) -> Result<(), TransportError> {
        if self.dirty {
            for n in &self.notifiers {
                n.notify()
                    .map_err(iox(format!("notify for {}", self.key)))?;
            }
            self.dirty = false;
        }
        Ok(())
    }

    pub fn published(&self) -> u64 {
        self.seq
    }

    pub fn key(&self) -> &'static str {
        self.key
    }
}

/// Receive-side counters of one topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SubStats {
    /// Messages accepted.
    pub received: u64,
    /// Messages missing between accepted ones (lost to overflow or never sent).
    pub seq_gaps: u64,
    /// Messages rejected by the header check (duplicate or out-of-order sequence number).
    /// Content checks (NaN, time going backwards) add to this through [`Sub::reject`].
    pub rejected: u64,
    /// Publisher restarts seen (a new publisher epoch).
    pub restarts: u64,
}

/// A message as received.
#[derive(Debug, Clone, Copy)]
pub struct Received<T> {
    pub msg: T,
    /// `CLOCK_MONOTONIC` at receipt, ns.
    pub rx_mono_ns: MonoNs,
}

/// A typed subscriber that checks headers.
pub struct Sub<T: Message> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    stats: SubStats,
    last: Option<(u32, u64)>,
    key: &'static str,
    /// Subscribed to a publisher that was already running (this process rejoined): what
    /// it sent before is not missing, so the first message's sequence number is no gap.
    joined_late: bool,
}

impl<T: Message> Sub<T> {
    /// Next accepted message, if any. Duplicates and out-of-order messages are counted as
    /// rejected and skipped; sequence gaps are counted.
    pub fn try_recv(&mut self) -> Result<Option<Received<T>>, TransportError> {
        loop {
            let Some(sample) = self
                .subscriber
                .receive()
                .map_err(iox(format!("receive on {}", self.key)))?
            else {
                return Ok(None);
            };
            let msg = *sample.payload();
            drop(sample);
            let rx_mono_ns = mono_now_ns();
            let h = msg.header();
            match self.last {
                Some((epoch, last)) if epoch == h.seq_epoch => {
                    if h.seq <= last {
                        self.stats.rejected += 1;
                        continue;
                    }
                    self.stats.seq_gaps += h.seq - last - 1;
                }
                Some(_) => {
                    self.stats.restarts += 1;
                    self.stats.seq_gaps += h.seq;
                }
                None if self.joined_late => {}
                None => self.stats.seq_gaps += h.seq,
            }
            self.last = Some((h.seq_epoch, h.seq));
            self.stats.received += 1;
            return Ok(Some(Received { msg, rx_mono_ns }));
        }
    }

    /// Whether a message is waiting (without taking it): what a busy-polling receiver
    /// spins on.
    pub fn has_samples(&self) -> Result<bool, TransportError> {
        self.subscriber
            .has_samples()
            .map_err(iox(format!("has_samples on {}", self.key)))
    }

    /// This process joined a running system: see `joined_late`.
    pub fn set_joined_late(&mut self) {
        self.joined_late = true;
    }

    /// Count a received message as rejected by a content check (it was counted as received).
    pub fn reject(&mut self) {
        self.stats.received -= 1;
        self.stats.rejected += 1;
    }

    pub fn stats(&self) -> SubStats {
        self.stats
    }

    pub fn key(&self) -> &'static str {
        self.key
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_protocol::{IMU, ImuSample};

    /// The lost wake-up `Endpoint::wait` guards against: a notification is pending in
    /// iceoryx2's shared state while the socket is empty, because the datagram of an
    /// earlier notification was consumed and later notifiers send none. The wait must see
    /// it at once instead of sleeping through it to its timeout.
    #[test]
    fn a_notification_pending_with_an_empty_socket_wakes_the_wait() {
        let domain = Domain::unique();
        let rx = Endpoint::new(&domain, SourceId::NavComputer).unwrap();
        let tx = Endpoint::new(&domain, SourceId::ImuFrontend).unwrap();
        let mut publ = tx.publisher(&IMU, &[SourceId::NavComputer]).unwrap();
        publ.publish(&ImuSample::default()).unwrap();
        publ.notify().unwrap();
        // Consume the datagram behind iceoryx2's back, the state staying `NOTIFIED`.
        use iceoryx2::prelude::FileDescriptorBased;
        // SAFETY: the listener's descriptor, alive for the whole test; one read into a
        // local buffer.
        let fd = unsafe { rx.wake.file_descriptor().native_handle() };
        let mut buf = [0u8; 64];
        // SAFETY: a valid buffer of the given length.
        let n = unsafe { libc::recv(fd, buf.as_mut_ptr().cast(), buf.len(), libc::MSG_DONTWAIT) };
        assert!(n > 0, "the first notification sent a datagram");
        // A second notification while the state says `NOTIFIED`: no datagram.
        publ.publish(&ImuSample::default()).unwrap();
        publ.notify().unwrap();
        let woken = rx.wait(Duration::from_secs(2)).unwrap();
        assert!(woken, "the pending notification was slept through");
        drop((publ, tx, rx));
        domain.remove_leftovers();
    }
}
