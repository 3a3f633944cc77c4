//! The iceoryx2 carrier: how the runner of one service process reaches the others.
//!
//! For its service it opens, from the `Topic` constants of the protocol: a publisher per
//! output topic (waking the processes that consume it), a subscriber per input topic, the
//! health publisher, its own progress publisher and the progress subscribers of its
//! neighbours (the producers of its inputs and the consumers of its outputs, the peers its
//! gate and its shutdown depend on). `receive` reads the progress subscribers *before* the
//! data subscribers: a watermark read before the data guarantees that every message it
//! covers is already in the data queues.

use crate::clock::Clock;
use crate::faults::FaultStage;
use crate::runner::{Carrier, Incoming, ReceiveMode, RunError};
use crate::transport::{Domain, Endpoint, PeerState, Pub, Sub, SubStats, TransportError};
use navbox_common::report::TopicCounters;
use navbox_common::time::MonoTime;
use navbox_protocol::{
    AIDING, Aiding, ChannelStatus, GNSS_EVENTS, GNSS_PVT, GNSS_TRACKING, GnssPvt, HEALTH, Health,
    IMU, ImuSample, Msg, NAV_SOLUTION, NavSolution, Progress, SourceId, TopicId, TrackingEvent,
    progress_topic,
};
use std::cell::RefCell;
use std::rc::Rc;
use std::time::Duration;

/// The publisher and subscriber of any data topic: one variant per [`TopicId`], with its
/// message type and `Topic` constant (one list, so a new topic is one line here).
macro_rules! any_endpoints {
    ($($v:ident: $t:ty = $c:expr),* $(,)?) => {
        enum AnyPub {
            $($v(Pub<$t>),)*
        }

        enum AnySub {
            $($v(Sub<$t>),)*
        }

        impl AnyPub {
            fn open(ep: &Endpoint, topic: TopicId, wake: &[SourceId]) -> Result<Self, TransportError> {
                Ok(match topic {
                    $(TopicId::$v => AnyPub::$v(ep.publisher(&$c, wake)?),)*
                })
            }
            fn topic(&self) -> TopicId {
                match self {
                    $(AnyPub::$v(_) => TopicId::$v,)*
                }
            }
            fn send(&mut self, msg: &Msg) -> Result<(), TransportError> {
                match (self, msg) {
                    $((AnyPub::$v(p), Msg::$v(m)) => p.send(m),)*
                    _ => Ok(()),
                }
            }
            fn notify(&mut self) -> Result<(), TransportError> {
                match self {
                    $(AnyPub::$v(p) => p.notify(),)*
                }
            }
        }

        impl AnySub {
            fn open(ep: &Endpoint, topic: TopicId) -> Result<Self, TransportError> {
                Ok(match topic {
                    $(TopicId::$v => AnySub::$v(ep.subscriber(&$c)?),)*
                })
            }
            fn topic(&self) -> TopicId {
                match self {
                    $(AnySub::$v(_) => TopicId::$v,)*
                }
            }
            fn drain(&mut self, into: &mut Vec<Incoming>) -> Result<(), TransportError> {
                match self {
                    $(AnySub::$v(s) => {
                        while let Some(r) = s.try_recv()? {
                            into.push(Incoming::Data {
                                msg: Msg::$v(r.msg),
                                rx: MonoTime::from_ns(r.rx_mono_ns),
                            });
                        }
                    })*
                }
                Ok(())
            }
            fn stats(&self) -> SubStats {
                match self {
                    $(AnySub::$v(s) => s.stats(),)*
                }
            }
            fn has_samples(&self) -> Result<bool, TransportError> {
                match self {
                    $(AnySub::$v(s) => s.has_samples(),)*
                }
            }
            fn set_joined_late(&mut self) {
                match self {
                    $(AnySub::$v(s) => s.set_joined_late(),)*
                }
            }
        }
    };
}

any_endpoints! {
    Imu: ImuSample = IMU,
    GnssPvt: GnssPvt = GNSS_PVT,
    Aiding: Aiding = AIDING,
    NavSolution: NavSolution = NAV_SOLUTION,
    Health: Health = HEALTH,
    GnssTracking: ChannelStatus = GNSS_TRACKING,
    GnssEvents: TrackingEvent = GNSS_EVENTS,
}

/// Real time: stop waiting for events this long before a deadline (iceoryx2's timed wait
/// overshoots its timeout by several ms on a loaded machine) and sleep on absolute ticks of
/// the 1 ms correlation interval instead.
const EVENT_WAIT_MARGIN_NS: u64 = 10_000_000;
const TICK_NS: u64 = 1_000_000;
/// Longest single block (so liveness and the termination flag are checked).
const POLL: Duration = Duration::from_millis(50);

/// The carrier of one service process over iceoryx2.
pub struct IpcCarrier {
    ep: Endpoint,
    remote: Vec<SourceId>,
    pubs: Vec<AnyPub>,
    subs: Vec<AnySub>,
    progress_pub: Pub<Progress>,
    progress_subs: Vec<(SourceId, Sub<Progress>)>,
    receive: ReceiveMode,
    /// Topic faults (`navbox chaos`); `None`, the normal case, costs one test per publish.
    faults: Option<Rc<RefCell<FaultStage>>>,
}

/// Send on the publisher of `msg`'s topic.
fn send_on(pubs: &mut [AnyPub], msg: &Msg) -> Result<(), TransportError> {
    let t = msg.topic();
    match pubs.iter_mut().find(|p| p.topic() == t) {
        Some(p) => p.send(msg),
        None => Ok(()),
    }
}

impl IpcCarrier {
    /// Open the ports of service `local` (reading `inputs`, writing `outputs`) in `domain`,
    /// in a run whose services are `members`.
    pub fn open(
        domain: &Domain,
        local: SourceId,
        inputs: &[TopicId],
        outputs: &[TopicId],
        members: &[SourceId],
    ) -> Result<Self, TransportError> {
        let ep = Endpoint::new(domain, local)?;
        let remote: Vec<SourceId> = members.iter().copied().filter(|m| *m != local).collect();
        let is_member = |p: &SourceId| remote.contains(p);
        let mut pubs = Vec::with_capacity(outputs.len() + 1);
        for t in outputs {
            let wake: Vec<SourceId> = t.consumers().iter().copied().filter(is_member).collect();
            pubs.push(AnyPub::open(&ep, *t, &wake)?);
        }
        pubs.push(AnyPub::open(&ep, TopicId::Health, &[])?);
        let mut subs = Vec::with_capacity(inputs.len());
        for t in inputs {
            subs.push(AnySub::open(&ep, *t)?);
        }
        // Neighbours: producers of the inputs, consumers of the outputs.
        let mut neighbours: Vec<SourceId> = Vec::new();
        for t in inputs {
            if let Some(p) = t.producer().filter(is_member)
                && !neighbours.contains(&p)
            {
                neighbours.push(p);
            }
        }
        for t in outputs {
            for c in t.consumers().iter().copied().filter(is_member) {
                if !neighbours.contains(&c) {
                    neighbours.push(c);
                }
            }
        }
        let own = progress_topic(local).ok_or_else(|| TransportError::Iceoryx {
            what: "progress topic".into(),
            detail: format!("{} has none", local.process_name()),
        })?;
        let progress_pub = ep.publisher(own, &neighbours)?;
        let mut progress_subs = Vec::with_capacity(neighbours.len());
        for n in &neighbours {
            if let Some(t) = progress_topic(*n) {
                progress_subs.push((*n, ep.subscriber(t)?));
            }
        }
        Ok(IpcCarrier {
            ep,
            remote,
            pubs,
            subs,
            progress_pub,
            progress_subs,
            receive: ReceiveMode::Event,
            faults: None,
        })
    }

    /// Put a fault stage in the publish path (see [`crate::faults`]); the caller keeps a
    /// handle to read its counters at the end.
    pub fn set_faults(&mut self, stage: Rc<RefCell<FaultStage>>) {
        self.faults = Some(stage);
    }

    /// Busy-poll wait: spin on the subscribers until one has a message or `limit` comes.
    /// The wake notifications that pile up meanwhile are consumed on the way in.
    fn spin_until(&mut self, clock: &dyn Clock, limit: MonoTime) -> Result<(), RunError> {
        self.ep.drain_wakeups()?;
        loop {
            for s in &self.subs {
                if s.has_samples()? {
                    return Ok(());
                }
            }
            for (_, s) in &self.progress_subs {
                if s.has_samples()? {
                    return Ok(());
                }
            }
            if clock.now() >= limit {
                return Ok(());
            }
            // Give the core to another runnable thread, if any, and come straight back
            // (on a core of its own this returns at once): spinners that share cores then
            // take turns at scheduler speed instead of waiting out each other's time slices.
            std::thread::yield_now();
        }
    }

    pub fn endpoint(&self) -> &Endpoint {
        &self.ep
    }

    /// This process joins a running system (it was restarted): the publishers it
    /// subscribed to have been sending before, and their earlier messages are not gaps.
    pub fn set_joined_late(&mut self) {
        for s in &mut self.subs {
            s.set_joined_late();
        }
        for (_, s) in &mut self.progress_subs {
            s.set_joined_late();
        }
    }
}

impl Carrier for IpcCarrier {
    fn remote_members(&self) -> &[SourceId] {
        &self.remote
    }
    fn seq_epoch(&self) -> u32 {
        self.ep.seq_epoch()
    }
    fn publish(&mut self, msg: &Msg) -> Result<(), RunError> {
        match &self.faults {
            None => send_on(&mut self.pubs, msg)?,
            Some(f) => {
                let pubs = &mut self.pubs;
                f.borrow_mut()
                    .publish(msg, crate::clock::mono_now().ns(), &mut |m| {
                        send_on(pubs, m)
                    })?
            }
        }
        Ok(())
    }
    fn publish_progress(&mut self, _from: SourceId, p: &Progress) -> Result<(), RunError> {
        self.progress_pub.publish(p)?;
        self.progress_pub.notify()?;
        Ok(())
    }
    fn notify(&mut self) -> Result<(), RunError> {
        for p in &mut self.pubs {
            p.notify()?;
        }
        Ok(())
    }
    fn receive(&mut self, into: &mut Vec<Incoming>) -> Result<(), RunError> {
        if let Some(f) = &self.faults {
            let pubs = &mut self.pubs;
            f.borrow_mut()
                .poll(crate::clock::mono_now().ns(), &mut |m| send_on(pubs, m))?;
        }
        // Watermarks first: what they cover is then already in the data queues.
        for (from, s) in &mut self.progress_subs {
            while let Some(r) = s.try_recv()? {
                into.push(Incoming::Progress {
                    from: *from,
                    progress: r.msg,
                });
            }
        }
        for s in &mut self.subs {
            s.drain(into)?;
        }
        Ok(())
    }
    fn set_receive(&mut self, mode: ReceiveMode) {
        self.receive = mode;
    }
    fn wait(&mut self, clock: &dyn Clock, until: Option<MonoTime>) -> Result<(), RunError> {
        let now = clock.now();
        if self.receive == ReceiveMode::Poll {
            let poll_end = now.plus_ns(POLL.as_nanos() as u64);
            let limit = until.map_or(poll_end, |u| u.min(poll_end));
            return self.spin_until(clock, limit);
        }
        match until {
            None => {
                self.ep.wait(POLL)?;
            }
            Some(u) if u <= now => {}
            Some(u) => {
                let left = u.ns() - now.ns();
                if left > EVENT_WAIT_MARGIN_NS {
                    let d = Duration::from_nanos(left - EVENT_WAIT_MARGIN_NS).min(POLL);
                    self.ep.wait(d)?;
                } else {
                    clock.sleep_until(u.min(now.plus_ns(TICK_NS)));
                }
            }
        }
        Ok(())
    }
    fn peer_state(&self, peer: SourceId) -> PeerState {
        self.ep.peer_state(peer)
    }
    fn input_stats(&self, topic: TopicId) -> SubStats {
        self.subs
            .iter()
            .find(|s| s.topic() == topic)
            .map(|s| s.stats())
            .unwrap_or_default()
    }
    fn progress_counters(&self) -> Vec<(&'static str, TopicCounters)> {
        let mut v = Vec::with_capacity(self.progress_subs.len() + 1);
        v.push((
            self.progress_pub.key(),
            TopicCounters {
                published: self.progress_pub.published(),
                ..Default::default()
            },
        ));
        for (_, s) in &self.progress_subs {
            let st = s.stats();
            v.push((
                s.key(),
                TopicCounters {
                    received: st.received,
                    seq_gaps: st.seq_gaps,
                    rejected: st.rejected,
                    restarts: st.restarts,
                    ..Default::default()
                },
            ));
        }
        v
    }
}
