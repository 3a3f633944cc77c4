//! What an observer makes of what it receives: per-topic tallies, the health view and the
//! loss accounting. Pure bookkeeping (no iceoryx2, no clock): fed headers and receive times,
//! so it is tested with synthetic messages.
//!
//! **Sequence accounting**, per topic and per publisher (`source_id`; `health` has one per
//! process), keyed by the publisher instance (`seq_epoch`, new at each restart):
//! * `received`: accepted, in order; `rejected`: an old or repeated sequence number of the
//!   same instance (a duplicate, or a message overtaken), never handed on;
//! * a sequence jump inside an instance is a loss, charged to the **observer's own queue**
//!   when that drain found the queue full (its safe overflow overwrote the oldest: the
//!   queue only grows between drains and the observer is its only reader, so an overflow
//!   since the last drain leaves it full, and what it lost precedes the drain's first
//!   message of that publisher), else to the **system** (`gaps_upstream`: never sent, e.g.
//!   a dropped message);
//! * the sequence number of an instance's first message seen is what the instance published
//!   before the observer saw any (`missed_at_start`: before the observer attached, or a
//!   restarted publisher's), charged to the observer's queue instead when that drain found
//!   it full.
//!
//! `seq_gaps()` (all three) is what `transport::Sub` counts as `seq_gaps` for the same
//! stream, so a monitor's figures mean what a subscriber's do.

use navbox_common::report::LatencyHist;
use navbox_protocol::{Header, Health, MonoNs, SourceId, health_state};
use std::collections::BTreeMap;

/// What the tallies use of a message beyond its header.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Extra {
    None,
    /// The publish time of the message this one was computed from, ns (`Aiding`: the IMU
    /// sample's `imu_t_pub_mono_ns`; 0: none).
    Upstream(MonoNs),
    /// A health message: the health view's input.
    Health(Health),
}

/// One message as a drain took it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    pub header: Header,
    pub extra: Extra,
    /// `CLOCK_MONOTONIC` when the observer took it, ns.
    pub rx_ns: MonoNs,
}

/// Sequence counters of one stream (one topic, one or every publisher).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Accepted, in order.
    pub received: u64,
    /// An old or repeated sequence number of the same publisher instance: not handed on.
    pub rejected: u64,
    /// Missing inside an instance's stream, the observer's queue not full: the system's.
    pub gaps_upstream: u64,
    /// Lost to the observer's own queue (it was full at the drain that found the jump).
    pub gaps_own_queue: u64,
    /// Published by an instance before the first of its messages the observer saw.
    pub missed_at_start: u64,
    /// New publisher instances after the first.
    pub restarts: u64,
}

impl Counts {
    /// Every sequence number not received: what `transport::Sub` counts as `seq_gaps`.
    pub fn seq_gaps(&self) -> u64 {
        self.gaps_upstream + self.gaps_own_queue + self.missed_at_start
    }

    /// Jumps inside instances' streams (the observer's losses and the system's).
    pub fn jumps(&self) -> u64 {
        self.gaps_upstream + self.gaps_own_queue
    }

    fn add(&mut self, o: &Counts) {
        self.received += o.received;
        self.rejected += o.rejected;
        self.gaps_upstream += o.gaps_upstream;
        self.gaps_own_queue += o.gaps_own_queue;
        self.missed_at_start += o.missed_at_start;
        self.restarts += o.restarts;
    }
}

#[derive(Debug, Clone, Default)]
struct SourceTally {
    counts: Counts,
    /// (instance, sequence number) of the newest accepted message.
    last: Option<(u32, u64)>,
}

/// Latency histograms of the messages accepted since the last [`Tallies::reset_windows`],
/// ns (created on first use: a histogram is ~230 kB).
#[derive(Debug, Clone, Default)]
pub struct Window {
    /// Messages accepted in the window.
    pub count: u64,
    seen: Option<LatencyHist>,
    valid_to_pub: Option<LatencyHist>,
    upstream_to_pub: Option<LatencyHist>,
}

fn record(h: &mut Option<LatencyHist>, ns: i64) {
    h.get_or_insert_with(LatencyHist::new).record_ns(ns);
}

fn reset(h: &mut Option<LatencyHist>) {
    if let Some(h) = h {
        h.reset();
    }
}

impl Window {
    /// Published -> taken by the observer (`rx - t_pub_mono_ns`): the observer's view,
    /// its poll period included, not the system's hop.
    pub fn seen(&self) -> Option<&LatencyHist> {
        self.seen.as_ref().filter(|h| !h.is_empty())
    }
    /// Valid -> published (`t_pub_mono_ns - (t0 + t_valid_ns)`), when the time zero is
    /// known ([`Tallies::set_time_zero`]; real time only).
    pub fn valid_to_pub(&self) -> Option<&LatencyHist> {
        self.valid_to_pub.as_ref().filter(|h| !h.is_empty())
    }
    /// Upstream published -> published ([`Extra::Upstream`]; `aiding`: the nav computer's
    /// turn-around from the IMU sample's publication).
    pub fn upstream_to_pub(&self) -> Option<&LatencyHist> {
        self.upstream_to_pub.as_ref().filter(|h| !h.is_empty())
    }
    fn reset(&mut self) {
        self.count = 0;
        reset(&mut self.seen);
        reset(&mut self.valid_to_pub);
        reset(&mut self.upstream_to_pub);
    }
}

/// Everything an observer counted on one topic.
#[derive(Debug, Clone, Default)]
pub struct TopicTally {
    sources: BTreeMap<u32, SourceTally>,
    /// Of the newest accepted message: time of validity, publish time, receive time, ns.
    pub last_t_valid_ns: Option<u64>,
    pub last_t_pub_mono_ns: Option<MonoNs>,
    pub last_rx_ns: Option<MonoNs>,
    window: Window,
}

impl TopicTally {
    /// Over every publisher.
    pub fn counts(&self) -> Counts {
        let mut c = Counts::default();
        for s in self.sources.values() {
            c.add(&s.counts);
        }
        c
    }
    /// Of one publisher (`source_id`).
    pub fn source(&self, source_id: u32) -> Option<Counts> {
        self.sources.get(&source_id).map(|s| s.counts)
    }
    /// Since the last [`Tallies::reset_windows`].
    pub fn window(&self) -> &Window {
        &self.window
    }
}

/// A process's state, from [`Health::state`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcessState {
    Starting,
    Running,
    Degraded,
    Stopping,
    Failed,
    /// A value this version does not know.
    Unknown(u32),
}

impl ProcessState {
    pub fn from_code(state: u32) -> Self {
        match state {
            health_state::STARTING => ProcessState::Starting,
            health_state::RUNNING => ProcessState::Running,
            health_state::DEGRADED => ProcessState::Degraded,
            health_state::STOPPING => ProcessState::Stopping,
            health_state::FAILED => ProcessState::Failed,
            other => ProcessState::Unknown(other),
        }
    }
    /// As every display writes it.
    pub fn name(self) -> &'static str {
        match self {
            ProcessState::Starting => health_state::name(health_state::STARTING),
            ProcessState::Running => health_state::name(health_state::RUNNING),
            ProcessState::Degraded => health_state::name(health_state::DEGRADED),
            ProcessState::Stopping => health_state::name(health_state::STOPPING),
            ProcessState::Failed => health_state::name(health_state::FAILED),
            ProcessState::Unknown(c) => health_state::name(c),
        }
    }
}

/// One process as its health messages show it, across its restarts.
#[derive(Debug, Clone)]
pub struct ProcessHealth {
    /// The newest health message (accepted in sequence).
    pub latest: Health,
    pub state: ProcessState,
    /// Publisher instances seen (1 + restarts since the observer attached).
    pub instances: u32,
    /// The counters of the earlier instances (their last health), which a restarted
    /// process starts again from 0.
    carried_deadline_misses: u64,
    carried_input_seq_gaps: u64,
    carried_inputs_late: u64,
    carried_inputs_rejected: u64,
    /// Rising edges of each [`Health::conditions`] bit since the observer attached (across
    /// restarts: an instance starting with the bit set after one that ended with it set is
    /// no new edge).
    onsets: [u64; 32],
}

impl ProcessHealth {
    fn new(h: &Health) -> Self {
        let mut p = ProcessHealth {
            latest: *h,
            state: ProcessState::from_code(h.state),
            instances: 1,
            carried_deadline_misses: 0,
            carried_input_seq_gaps: 0,
            carried_inputs_late: 0,
            carried_inputs_rejected: 0,
            onsets: [0; 32],
        };
        p.count_onsets(0, h.conditions);
        p
    }

    fn see(&mut self, h: &Health) {
        if h.header.seq_epoch != self.latest.header.seq_epoch {
            let l = &self.latest;
            self.carried_deadline_misses += l.deadline_misses;
            self.carried_input_seq_gaps += l.input_seq_gaps;
            self.carried_inputs_late += l.inputs_late;
            self.carried_inputs_rejected += l.inputs_rejected;
            self.instances += 1;
        }
        self.count_onsets(self.latest.conditions, h.conditions);
        self.latest = *h;
        self.state = ProcessState::from_code(h.state);
    }

    fn count_onsets(&mut self, before: u32, now: u32) {
        let rising = now & !before;
        for (b, n) in self.onsets.iter_mut().enumerate() {
            if rising & (1 << b) != 0 {
                *n += 1;
            }
        }
    }

    /// Deadline misses of every instance seen.
    pub fn deadline_misses(&self) -> u64 {
        self.carried_deadline_misses + self.latest.deadline_misses
    }
    /// Input sequence gaps of every instance seen.
    pub fn input_seq_gaps(&self) -> u64 {
        self.carried_input_seq_gaps + self.latest.input_seq_gaps
    }
    /// Late inputs of every instance seen.
    pub fn inputs_late(&self) -> u64 {
        self.carried_inputs_late + self.latest.inputs_late
    }
    /// Rejected inputs of every instance seen.
    pub fn inputs_rejected(&self) -> u64 {
        self.carried_inputs_rejected + self.latest.inputs_rejected
    }
    /// Rising edges of condition `bit` (one bit of [`Health::conditions`]) since attach.
    pub fn onsets(&self, bit: u32) -> u64 {
        match bit.trailing_zeros() {
            b if b < 32 && bit == 1 << b => self.onsets[b as usize],
            _ => 0,
        }
    }
}

/// The newest health of every process, by `source_id`.
#[derive(Debug, Clone, Default)]
pub struct HealthView {
    procs: BTreeMap<u32, ProcessHealth>,
}

impl HealthView {
    pub fn of(&self, p: SourceId) -> Option<&ProcessHealth> {
        self.procs.get(&(p as u32))
    }
    /// Every process heard from, by `source_id`.
    pub fn iter(&self) -> impl Iterator<Item = (u32, &ProcessHealth)> {
        self.procs.iter().map(|(k, v)| (*k, v))
    }
    fn see(&mut self, h: &Health) {
        match self.procs.get_mut(&h.header.source_id) {
            Some(p) => p.see(h),
            None => {
                self.procs.insert(h.header.source_id, ProcessHealth::new(h));
            }
        }
    }
}

/// An observer's tallies of every topic it watches, and the health view.
#[derive(Debug, Clone, Default)]
pub struct Tallies {
    topics: BTreeMap<&'static str, TopicTally>,
    health: HealthView,
    t0: Option<MonoNs>,
}

impl Tallies {
    /// Scenario time 0 on `CLOCK_MONOTONIC` (the run's `START`): enables the windows'
    /// valid -> published latency. Only meaningful in real time (a lockstep run's publish
    /// times are not paced by the scenario): leave it `None` there.
    pub fn set_time_zero(&mut self, t0: Option<MonoNs>) {
        self.t0 = t0;
    }

    /// One drain of topic `key`'s queue of `capacity` messages, in arrival order. Writes
    /// into `accepted` whether each was accepted (rejected ones are not to be handed on).
    pub fn see_drain(
        &mut self,
        key: &'static str,
        capacity: usize,
        batch: &[Seen],
        accepted: &mut Vec<bool>,
    ) {
        accepted.clear();
        // The queue was full: an overflow since the last drain may have lost the oldest.
        let full = !batch.is_empty() && batch.len() >= capacity;
        let mut first_of: Vec<u32> = Vec::new();
        for s in batch {
            let src = s.header.source_id;
            let after_overflow = full && !first_of.contains(&src);
            if !first_of.contains(&src) {
                first_of.push(src);
            }
            accepted.push(self.see_one(key, s, after_overflow));
        }
    }

    /// One message not from a full queue (a test's, or a drain of one).
    pub fn see(&mut self, key: &'static str, s: &Seen) -> bool {
        self.see_one(key, s, false)
    }

    fn see_one(&mut self, key: &'static str, s: &Seen, after_overflow: bool) -> bool {
        let t = self.topics.entry(key).or_default();
        let h = &s.header;
        let st = t.sources.entry(h.source_id).or_default();
        let c = &mut st.counts;
        let unseen = match st.last {
            Some((epoch, last)) if epoch == h.seq_epoch => {
                if h.seq <= last {
                    c.rejected += 1;
                    return false;
                }
                h.seq - last - 1
            }
            Some(_) => {
                c.restarts += 1;
                h.seq
            }
            None => h.seq,
        };
        let in_stream = matches!(st.last, Some((epoch, _)) if epoch == h.seq_epoch);
        match (after_overflow, in_stream) {
            (true, _) => c.gaps_own_queue += unseen,
            (false, true) => c.gaps_upstream += unseen,
            (false, false) => c.missed_at_start += unseen,
        }
        st.last = Some((h.seq_epoch, h.seq));
        c.received += 1;
        t.last_t_valid_ns = Some(h.t_valid_ns);
        t.last_t_pub_mono_ns = Some(h.t_pub_mono_ns);
        t.last_rx_ns = Some(s.rx_ns);
        let w = &mut t.window;
        w.count += 1;
        record(&mut w.seen, s.rx_ns as i64 - h.t_pub_mono_ns as i64);
        if let Some(t0) = self.t0 {
            record(
                &mut w.valid_to_pub,
                h.t_pub_mono_ns as i64 - (t0 + h.t_valid_ns) as i64,
            );
        }
        match &s.extra {
            Extra::Upstream(up) if *up > 0 => {
                record(&mut w.upstream_to_pub, h.t_pub_mono_ns as i64 - *up as i64);
            }
            Extra::Health(hl) => self.health.see(hl),
            _ => {}
        }
        true
    }

    /// Topic `key`'s tally (`None`: nothing received on it).
    pub fn topic(&self, key: &str) -> Option<&TopicTally> {
        self.topics.get(key)
    }

    /// Topic `key`'s counts (zero: nothing received on it).
    pub fn counts(&self, key: &str) -> Counts {
        self.topic(key).map(TopicTally::counts).unwrap_or_default()
    }

    /// The newest health of every process.
    pub fn health(&self) -> &HealthView {
        &self.health
    }

    /// Start new latency windows on every topic.
    pub fn reset_windows(&mut self) {
        for t in self.topics.values_mut() {
            t.window.reset();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_protocol::nav_conditions;

    fn seen(source: SourceId, epoch: u32, seq: u64, t_pub: u64, rx: u64) -> Seen {
        Seen {
            header: Header {
                seq,
                t_valid_ns: seq * 10_000_000,
                t_pub_mono_ns: t_pub,
                source_id: source as u32,
                seq_epoch: epoch,
            },
            extra: Extra::None,
            rx_ns: rx,
        }
    }

    fn health(source: SourceId, epoch: u32, seq: u64, conditions: u32, misses: u64) -> Seen {
        let mut s = seen(source, epoch, seq, 1, 1);
        s.extra = Extra::Health(Health {
            header: s.header,
            state: health_state::RUNNING,
            conditions,
            deadline_misses: misses,
            input_seq_gaps: 2 * misses,
            ..Default::default()
        });
        s
    }

    const NAV: SourceId = SourceId::NavComputer;

    #[test]
    fn counts_match_a_subscriber_of_the_same_stream() {
        let mut t = Tallies::default();
        // Attached after 3 were published; a jump of 2; a duplicate; a restart at seq 1.
        for (e, q) in [(7, 3), (7, 4), (7, 7), (7, 7), (7, 5), (9, 1), (9, 2)] {
            t.see("nav_solution", &seen(NAV, e, q, 0, 0));
        }
        let c = t.counts("nav_solution");
        assert_eq!(
            c,
            Counts {
                received: 5,
                rejected: 2,
                gaps_upstream: 2,
                gaps_own_queue: 0,
                missed_at_start: 3 + 1,
                restarts: 1,
            }
        );
        // transport::Sub: first seq 3, jump 2, restart seq 1.
        assert_eq!(c.seq_gaps(), 6);
        assert_eq!(c.jumps(), 2);
    }

    #[test]
    fn publishers_of_one_topic_are_counted_apart() {
        let mut t = Tallies::default();
        for (src, seq) in [(1, 0), (3, 0), (1, 1), (3, 1), (1, 2), (3, 2)] {
            let s = SourceId::from_u32(src).unwrap();
            t.see("health", &seen(s, 7, seq, 0, 0));
        }
        assert_eq!(t.counts("health").seq_gaps(), 0);
        t.see("health", &seen(SourceId::ImuFrontend, 7, 5, 0, 0));
        t.see("health", &seen(NAV, 9, 0, 0, 0));
        let c = t.counts("health");
        assert_eq!((c.jumps(), c.restarts, c.received), (2, 1, 8));
        let imu = t.topic("health").unwrap().source(1).unwrap();
        assert_eq!((imu.gaps_upstream, imu.received), (2, 4));
    }

    #[test]
    fn a_jump_after_a_full_drain_is_the_observers_own_loss() {
        let mut t = Tallies::default();
        let mut acc = Vec::new();
        let a: Vec<Seen> = (0..4).map(|q| seen(NAV, 1, q, 0, 0)).collect();
        t.see_drain("nav_solution", 4, &a, &mut acc);
        assert_eq!(acc, [true; 4]);
        // The queue (4) was full at the next drain: what is missing before it is the
        // observer's; the jump inside the drain is the system's.
        let b: Vec<Seen> = [10, 11, 13, 14].map(|q| seen(NAV, 1, q, 0, 0)).to_vec();
        t.see_drain("nav_solution", 4, &b, &mut acc);
        let c = t.counts("nav_solution");
        assert_eq!((c.gaps_own_queue, c.gaps_upstream), (6, 1));
        // Not full: a jump is the system's.
        let d: Vec<Seen> = [16].map(|q| seen(NAV, 1, q, 0, 0)).to_vec();
        t.see_drain("nav_solution", 4, &d, &mut acc);
        let c = t.counts("nav_solution");
        assert_eq!((c.gaps_own_queue, c.gaps_upstream, c.received), (6, 2, 9));
        // A full first drain: what came before was lost to the queue, not before attach.
        let mut t = Tallies::default();
        let e: Vec<Seen> = (5..9).map(|q| seen(NAV, 1, q, 0, 0)).collect();
        t.see_drain("nav_solution", 4, &e, &mut acc);
        let c = t.counts("nav_solution");
        assert_eq!((c.gaps_own_queue, c.missed_at_start), (5, 0));
    }

    #[test]
    fn rejected_messages_are_flagged_and_not_timed() {
        let mut t = Tallies::default();
        let mut acc = Vec::new();
        let b: Vec<Seen> = [0, 1, 1, 0, 2].map(|q| seen(NAV, 1, q, 100, 150)).to_vec();
        t.see_drain("aiding", 64, &b, &mut acc);
        assert_eq!(acc, [true, true, false, false, true]);
        assert_eq!(t.topic("aiding").unwrap().window().count, 3);
    }

    #[test]
    fn windows_hold_the_hop_latencies_until_reset() {
        let mut t = Tallies::default();
        t.set_time_zero(Some(1_000_000_000));
        let mut s = seen(NAV, 1, 0, 1_000_000_000 + 250_000, 1_000_000_000 + 300_000);
        s.extra = Extra::Upstream(1_000_000_000 + 150_000);
        t.see("aiding", &s);
        let w = t.topic("aiding").unwrap().window();
        let us = |h: Option<&LatencyHist>| h.map(|h| h.summary().max.round());
        assert_eq!(us(w.seen()), Some(50.0));
        assert_eq!(us(w.valid_to_pub()), Some(250.0));
        assert_eq!(us(w.upstream_to_pub()), Some(100.0));
        let last = t.topic("aiding").unwrap();
        assert_eq!(
            (last.last_t_valid_ns, last.last_rx_ns),
            (Some(0), Some(1_000_300_000))
        );
        t.reset_windows();
        let w = t.topic("aiding").unwrap().window();
        assert!(w.seen().is_none() && w.valid_to_pub().is_none() && w.count == 0);
        // An upstream time of 0 (none) and no time zero: nothing to time but the hop seen.
        let mut t = Tallies::default();
        let mut s = seen(NAV, 1, 0, 10, 20);
        s.extra = Extra::Upstream(0);
        t.see("aiding", &s);
        let w = t.topic("aiding").unwrap().window();
        assert!(w.upstream_to_pub().is_none() && w.valid_to_pub().is_none());
        assert!(w.seen().is_some());
    }

    #[test]
    fn the_health_view_carries_counters_over_restarts_and_counts_condition_onsets() {
        let mut t = Tallies::default();
        let r = nav_conditions::RECOVERED;
        let s = nav_conditions::STANDSTILL;
        // Instance 5: misses 3 then 4; RECOVERED rises twice (0, r, r, 0, r|s).
        for (q, c, m) in [(0, 0, 3), (1, r, 3), (2, r, 4), (3, 0, 4), (4, r | s, 4)] {
            t.see("health", &health(NAV, 5, q, c, m));
            // Another process's conditions are its own.
            t.see("health", &health(SourceId::GnssReceiver, 2, q, r, 1));
        }
        // A restart (instance 6) counts from 0 again; its first health keeps RECOVERED
        // set: no new edge.
        t.see("health", &health(NAV, 6, 0, r, 1));
        let v = t.health().of(NAV).unwrap();
        assert_eq!(v.instances, 2);
        assert_eq!(v.deadline_misses(), 4 + 1);
        assert_eq!(v.input_seq_gaps(), 8 + 2);
        assert_eq!(v.onsets(r), 2);
        assert_eq!(v.onsets(s), 1);
        assert_eq!(v.onsets(r | s), 0, "one bit at a time");
        assert_eq!(v.state, ProcessState::Running);
        assert_eq!(v.latest.header.seq_epoch, 6);
        let g = t.health().of(SourceId::GnssReceiver).unwrap();
        assert_eq!((g.onsets(r), g.deadline_misses()), (1, 1));
        assert!(t.health().of(SourceId::ImuFrontend).is_none());
        assert_eq!(ProcessState::from_code(99), ProcessState::Unknown(99));
        assert_eq!(ProcessState::from_code(99).name(), "unknown");
        assert_eq!(ProcessState::Degraded.name(), "degraded");
    }
}
