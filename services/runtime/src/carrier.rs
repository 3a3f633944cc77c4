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
    AIDING, Aiding, ChannelStatus, GNSS_EVENTS, GNSS_OBSERVABLES, GNSS_PVT, GNSS_TRACKING,
    GnssObservables, GnssPvt, HEALTH, Health, IMU, ImuSample, Msg, NAV_SOLUTION, NavSolution,
    Progress, SourceId, TopicId, TrackingEvent, progress_topic,
};
use std::cell::RefCell;
use std::rc::Rc;
use std::time::Duration;

/// The publisher and subscriber of any data topic: one variant per [`TopicId`], with its
/// message type and `Topic` constant (one list, so a new topic is one line here). Public
/// for the bridge (`navbox-bridge`), which carries any topic and adds only the progress
/// ports around these.
macro_rules! any_endpoints {
    ($($v:ident: $t:ty = $c:expr),* $(,)?) => {
        /// A publisher of one data topic.
        pub enum AnyPub {
            $($v(Pub<$t>),)*
        }

        /// A subscriber of one data topic.
        pub enum AnySub {
            $($v(Sub<$t>),)*
        }

        impl AnyPub {
            pub fn open(ep: &Endpoint, topic: TopicId, wake: &[SourceId]) -> Result<Self, TransportError> {
                Ok(match topic {
                    $(TopicId::$v => AnyPub::$v(ep.publisher(&$c, wake)?),)*
                })
            }
            pub fn topic(&self) -> TopicId {
                match self {
                    $(AnyPub::$v(_) => TopicId::$v,)*
                }
            }
            pub fn send(&mut self, msg: &Msg) -> Result<(), TransportError> {
                match (self, msg) {
                    $((AnyPub::$v(p), Msg::$v(m)) => p.send(m),)*
                    _ => Ok(()),
                }
            }
            pub fn notify(&mut self) -> Result<(), TransportError> {
                match self {
                    $(AnyPub::$v(p) => p.notify(),)*
                }
            }
        }

        impl AnySub {
            pub fn open(ep: &Endpoint, topic: TopicId) -> Result<Self, TransportError> {
                Ok(match topic {
                    $(TopicId::$v => AnySub::$v(ep.subscriber(&$c)?),)*
                })
            }
            pub fn topic(&self) -> TopicId {
                match self {
                    $(AnySub::$v(_) => TopicId::$v,)*
                }
            }
            pub fn drain(&mut self, into: &mut Vec<Incoming>) -> Result<(), TransportError> {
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
            pub fn stats(&self) -> SubStats {
                match self {
                    $(AnySub::$v(s) => s.stats(),)*
                }
            }
            pub fn has_samples(&self) -> Result<bool, TransportError> {
                match self {
                    $(AnySub::$v(s) => s.has_samples(),)*
                }
            }
            pub fn set_joined_late(&mut self) {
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
    GnssObservables: GnssObservables = GNSS_OBSERVABLES,
}

/// Real time: block on the wake listener until this long before a deadline, then spin
/// (checking the subscribers) for the rest. A timed wait, like `clock_nanosleep`, returns
/// tens of microseconds late on this kind of machine (wake-up from idle, timer slack); the
/// spin makes the deadline on time, and an input arriving meanwhile is taken at once.
/// Costs at most this much of a core per deadline (a 1 kHz source: up to 25 %).
pub const SPIN_MARGIN_NS: u64 = 250_000;
/// Longest single block (so liveness and the termination flag are checked).
const POLL: Duration = Duration::from_millis(50);
/// Real time, event mode: an input whose latency matters ([`Carrier::expect_arrivals`]) is
/// spun for from this long before its expected publication (the last one's publish time
/// plus the learnt period; as long before as a deadline, for the same reason: a timed
/// block returns late) ...
pub const ARRIVAL_SPIN_BEFORE_NS: u64 = SPIN_MARGIN_NS;
/// ... to this long after it, then the carrier blocks again. A wake-up from a blocked wait
/// costs a hop tens of microseconds on a VM; at the 100 Hz of the aiding these 450 us are
/// 4.5 % of a core.
pub const ARRIVAL_SPIN_AFTER_NS: u64 = 200_000;

/// The rhythm of one watched input: its period learnt from the publish times of what
/// arrives (nothing declared can know the producer's pace in real time; the publish time,
/// not the receipt, so that a late wake-up does not push the next window late).
#[derive(Debug, Clone)]
struct ArrivalWatch {
    topic: TopicId,
    last_pub: Option<MonoTime>,
    period_ns: Option<u64>,
    /// Arrivals in a row that did not fit the learnt period (a changed rate relearns).
    misfits: u32,
}

impl ArrivalWatch {
    fn arrived(&mut self, published: MonoTime) {
        if let Some(last) = self.last_pub {
            if published <= last {
                // Duplicate, reordered or a restarted publisher's clock: not a rhythm.
                return;
            }
            let dt = published.ns() - last.ns();
            match self.period_ns {
                None => self.period_ns = Some(dt),
                Some(p) if dt * 2 >= p && dt * 2 <= p * 3 => {
                    // Within [0.5, 1.5] periods: follow slowly (jitter averages out).
                    let p = p as i64 + (dt as i64 - p as i64) / 8;
                    self.period_ns = Some(p.max(1) as u64);
                    self.misfits = 0;
                }
                Some(_) => {
                    self.misfits += 1;
                    if self.misfits >= 8 {
                        self.period_ns = Some(dt);
                        self.misfits = 0;
                    }
                }
            }
        }
        self.last_pub = Some(published);
    }
    /// The spin window around the next expected arrival.
    fn window(&self) -> Option<(MonoTime, MonoTime)> {
        let due = self.last_pub?.plus_ns(self.period_ns?);
        Some((
            MonoTime::from_ns(due.ns().saturating_sub(ARRIVAL_SPIN_BEFORE_NS)),
            due.plus_ns(ARRIVAL_SPIN_AFTER_NS),
        ))
    }
}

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
    /// Inputs spun for around their expected arrival in event mode.
    watches: Vec<ArrivalWatch>,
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
            watches: Vec::new(),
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
        if self.receive != ReceiveMode::Poll {
            self.progress_pub.notify()?;
        }
        Ok(())
    }
    fn notify(&mut self) -> Result<(), RunError> {
        // Busy-poll: the consumers spin on their subscribers (every consumer of a data
        // topic has data inputs) and a source paces itself on its deadlines, so nobody
        // waits for a wake-up; its syscall (a few us per publish) would only delay the
        // publisher and, on a shared core, the consumer behind it.
        if self.receive == ReceiveMode::Poll {
            return Ok(());
        }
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
        let first = into.len();
        for s in &mut self.subs {
            s.drain(into)?;
        }
        if !self.watches.is_empty() {
            for inc in &into[first..] {
                if let Incoming::Data { msg, .. } = inc
                    && let Some(w) = self.watches.iter_mut().find(|w| w.topic == msg.topic())
                {
                    w.arrived(MonoTime::from_ns(msg.header().t_pub_mono_ns));
                }
            }
        }
        Ok(())
    }
    fn set_receive(&mut self, mode: ReceiveMode) {
        self.receive = mode;
    }
    fn expect_arrivals(&mut self, topic: TopicId) {
        if self.subs.iter().any(|s| s.topic() == topic)
            && !self.watches.iter().any(|w| w.topic == topic)
        {
            self.watches.push(ArrivalWatch {
                topic,
                last_pub: None,
                period_ns: None,
                misfits: 0,
            });
        }
    }
    fn wait(&mut self, clock: &dyn Clock, until: Option<MonoTime>) -> Result<(), RunError> {
        let now = clock.now();
        // Busy-poll: a process with data inputs spins on them (a core of its own); a source
        // waits for its deadlines like an event-driven one (nothing can arrive early).
        if self.receive == ReceiveMode::Poll && !self.subs.is_empty() {
            let poll_end = now.plus_ns(POLL.as_nanos() as u64);
            let limit = until.map_or(poll_end, |u| u.min(poll_end));
            return self.spin_until(clock, limit);
        }
        // The earliest spin window of a watched input that has not passed yet.
        let window = self
            .watches
            .iter()
            .filter_map(ArrivalWatch::window)
            .filter(|(_, end)| *end > now)
            .min();
        if let Some((start, end)) = window
            && start <= now
        {
            return self.spin_until(clock, until.map_or(end, |u| u.min(end)));
        }
        // Block until the deadline's spin margin or the window, whichever comes first.
        let spin_from = until.map(|u| MonoTime::from_ns(u.ns().saturating_sub(SPIN_MARGIN_NS)));
        let wake = match (spin_from, window) {
            (Some(a), Some((b, _))) => Some(a.min(b)),
            (a, w) => a.or(w.map(|(b, _)| b)),
        };
        match (until, wake) {
            (Some(u), _) if u <= now => {}
            (Some(u), Some(w)) if w <= now => self.spin_until(clock, u)?,
            (_, Some(w)) => {
                let d = Duration::from_nanos(w.ns() - now.ns()).min(POLL);
                self.ep.wait(d)?;
            }
            (_, None) => {
                self.ep.wait(POLL)?;
            }
        }
        Ok(())
    }
    fn peer_state(&self, peer: SourceId) -> Result<(PeerState, Option<u32>), TransportError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn watch() -> ArrivalWatch {
        ArrivalWatch {
            topic: TopicId::Aiding,
            last_pub: None,
            period_ns: None,
            misfits: 0,
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn the_window_follows_the_learnt_period_of_the_publications() {
        let mut w = watch();
        assert_eq!(w.window(), None, "nothing to expect before two arrivals");
        w.arrived(MonoTime::from_ns(100 * MS));
        assert_eq!(w.window(), None);
        // 10 ms with +-50 us of jitter.
        for (k, jitter) in [(1u64, 50_000i64), (2, -50_000), (3, 20_000), (4, 0)] {
            let t = (100 * MS + k * 10 * MS) as i64 + jitter;
            w.arrived(MonoTime::from_ns(t as u64));
        }
        let p = w.period_ns.unwrap();
        assert!(p.abs_diff(10 * MS) < 60_000, "{p}");
        let (start, end) = w.window().unwrap();
        let due = 140 * MS + p;
        assert_eq!(start.ns(), due - ARRIVAL_SPIN_BEFORE_NS);
        assert_eq!(end.ns(), due + ARRIVAL_SPIN_AFTER_NS);
    }

    #[test]
    fn gaps_duplicates_and_reordering_do_not_teach_a_wrong_period() {
        let mut w = watch();
        for k in 0..4 {
            w.arrived(MonoTime::from_ns(k * 10 * MS));
        }
        assert_eq!(w.period_ns, Some(10 * MS));
        // A lost message (20 ms), a duplicate, one from the past: the period stands.
        w.arrived(MonoTime::from_ns(50 * MS));
        w.arrived(MonoTime::from_ns(50 * MS));
        w.arrived(MonoTime::from_ns(45 * MS));
        assert_eq!(w.period_ns, Some(10 * MS));
        assert_eq!(w.last_pub, Some(MonoTime::from_ns(50 * MS)));
    }

    #[test]
    fn a_changed_rate_is_relearnt() {
        let mut w = watch();
        for k in 0..4 {
            w.arrived(MonoTime::from_ns(k * 10 * MS));
        }
        // The producer drops to 25 Hz: eight misfits in a row and the new period holds.
        let mut t = 30 * MS;
        for _ in 0..8 {
            t += 40 * MS;
            w.arrived(MonoTime::from_ns(t));
        }
        assert_eq!(w.period_ns, Some(40 * MS));
    }
}
