//! Topic faults injected in a process's publish path (`navbox chaos`): the stage sits
//! between the runner and the iceoryx2 publishers of the IPC carrier (`carrier.rs`), after
//! the runner has stamped the header (sequence, publish time) and recorded the message, so
//! the recording shows what the service produced and the consumers see the corrupted stream.
//!
//! Each fault acts on one topic this process publishes, on the messages whose time of
//! validity lies in `[start_s, start_s + duration_s)`, each affected with `probability`
//! (drawn from the run's seeded stream `faults.<topic>.<kind>`, so a run is reproducible):
//!
//! | kind | what the consumer receives | what the consumer must do |
//! |---|---|---|
//! | `drop` | nothing | count a sequence gap at the next message |
//! | `dup` | the message twice | refuse the second (same sequence: `duplicate_seq`) |
//! | `reorder` | the next message first, then this one | refuse this one (older sequence) |
//! | `nan` | a NaN in the payload | refuse it (`non_finite`), never propagate it |
//! | `backwards` | its time of validity 0.5 s earlier | refuse it (`not_monotonic`) |
//! | `delay` | the message `delay_ms` late (order kept) | use it late or count it late |
//! | `fill` | nothing during the window, then all of it at once | lose what overflows its queue, counted as gaps |
//!
//! Off (no fault configured) the carrier has no stage at all: one `Option` test per publish.
//! Held messages (delay, fill, reorder) are released from [`FaultStage::poll`], which the
//! carrier calls on every turn of the runner's loop; what is still held when the process
//! ends is counted as `unsent_at_end`.

use navbox_common::rng::NavRng;
use navbox_protocol::{Msg, TopicId};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// How far back `backwards` moves a message's time of validity, ns.
pub const BACKWARDS_STEP_NS: u64 = 500_000_000;

/// The kinds of topic fault (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TopicFaultKind {
    Drop,
    Dup,
    Reorder,
    Nan,
    Backwards,
    Delay,
    Fill,
}

impl TopicFaultKind {
    pub const ALL: [TopicFaultKind; 7] = [
        TopicFaultKind::Drop,
        TopicFaultKind::Dup,
        TopicFaultKind::Reorder,
        TopicFaultKind::Nan,
        TopicFaultKind::Backwards,
        TopicFaultKind::Delay,
        TopicFaultKind::Fill,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            TopicFaultKind::Drop => "drop",
            TopicFaultKind::Dup => "dup",
            TopicFaultKind::Reorder => "reorder",
            TopicFaultKind::Nan => "nan",
            TopicFaultKind::Backwards => "backwards",
            TopicFaultKind::Delay => "delay",
            TopicFaultKind::Fill => "fill",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == s)
    }
}

/// One topic fault, as the launcher writes it into the publishing process's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicFault {
    pub kind: TopicFaultKind,
    /// Topic key (`imu`, `gnss_pvt`, `aiding`).
    pub topic: String,
    /// Window start, scenario time of validity, s.
    pub start_s: f64,
    /// Window length, s.
    pub duration_s: f64,
    /// Probability that a message of the window is affected (`fill` and `delay`: all are).
    pub probability: f64,
    /// `delay`: how long each message is held, ms.
    #[serde(default)]
    pub delay_ms: f64,
}

/// The topics a fault may target: those with a consumer among the three processes.
pub const FAULT_TOPICS: [TopicId; 3] = [TopicId::Imu, TopicId::GnssPvt, TopicId::Aiding];

/// The topic of a key, if faults may target it.
pub fn fault_topic(key: &str) -> Option<TopicId> {
    FAULT_TOPICS.into_iter().find(|t| t.key() == key)
}

impl TopicFault {
    /// Check what a hand-written configuration could get wrong; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if fault_topic(&self.topic).is_none() {
            return Err(format!(
                "topic {:?}: faults act on imu, gnss_pvt or aiding",
                self.topic
            ));
        }
        if !(self.start_s.is_finite() && self.start_s >= 0.0) {
            return Err(format!("start_s {}: must be finite and >= 0", self.start_s));
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return Err(format!(
                "duration_s {}: must be finite and > 0",
                self.duration_s
            ));
        }
        if !(self.probability > 0.0 && self.probability <= 1.0) {
            return Err(format!(
                "probability {}: must be in (0, 1]",
                self.probability
            ));
        }
        if self.kind == TopicFaultKind::Delay
            && !(self.delay_ms.is_finite() && self.delay_ms > 0.0 && self.delay_ms <= 60_000.0)
        {
            return Err(format!("delay_ms {}: must be in (0, 60000]", self.delay_ms));
        }
        Ok(())
    }
}

/// What one fault did (written to `<out>/proc/<process>.faults.json` at the end).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultStats {
    pub fault: TopicFault,
    /// Messages affected.
    pub injected: u64,
    /// `CLOCK_MONOTONIC` of the first and last affected message, ns (0: none).
    pub first_mono_ns: u64,
    pub last_mono_ns: u64,
    /// Messages still held (delay, fill, reorder) when the process ended: never sent.
    pub unsent_at_end: u64,
}

struct Active {
    topic: TopicId,
    start_ns: u64,
    end_ns: u64,
    delay_ns: u64,
    rng: NavRng,
    stats: FaultStats,
    /// `reorder`: the message waiting for its successor.
    slot: Option<Msg>,
    /// `delay`, `fill`: held messages, (release time, message), in publish order.
    held: VecDeque<(u64, Msg)>,
}

/// The fault stage of one process (see the module docs).
pub struct FaultStage {
    active: Vec<Active>,
}

/// Make one float of the payload NaN (the first the consumer checks).
fn poison(msg: &mut Msg) {
    match msg {
        Msg::Imu(m) => m.delta_angle_body_rad[0] = f64::NAN,
        Msg::GnssPvt(m) => m.pos_ecef_m[0] = f64::NAN,
        Msg::Aiding(m) => m.pos_ecef_m[0] = f64::NAN,
        Msg::NavSolution(m) => m.pos_ecef_m[0] = f64::NAN,
        _ => {}
    }
}

impl FaultStage {
    /// The stage for `faults` (those of other topics are ignored by the caller); `seed`:
    /// the run's seed.
    pub fn new(faults: &[TopicFault], seed: u64) -> Self {
        let active = faults
            .iter()
            .enumerate()
            .filter_map(|(i, f)| {
                let topic = fault_topic(&f.topic)?;
                Some(Active {
                    topic,
                    start_ns: (f.start_s * 1e9) as u64,
                    end_ns: ((f.start_s + f.duration_s) * 1e9) as u64,
                    delay_ns: (f.delay_ms * 1e6) as u64,
                    rng: navbox_common::rng::stream(
                        seed,
                        &format!("faults.{}.{}", f.topic, f.kind.as_str()),
                        i as u32,
                    ),
                    stats: FaultStats {
                        fault: f.clone(),
                        injected: 0,
                        first_mono_ns: 0,
                        last_mono_ns: 0,
                        unsent_at_end: 0,
                    },
                    slot: None,
                    held: VecDeque::new(),
                })
            })
            .collect();
        FaultStage { active }
    }

    /// Whether any fault acts on `topic` (the carrier asks once per publisher).
    pub fn touches(&self, topic: TopicId) -> bool {
        self.active.iter().any(|a| a.topic == topic)
    }

    /// Publish `msg` through the stage at `now_ns` (`CLOCK_MONOTONIC`): `send` puts a
    /// message on the wire. A message of a topic with held messages queues behind them, so
    /// a delay never reorders.
    pub fn publish<E>(
        &mut self,
        msg: &Msg,
        now_ns: u64,
        send: &mut dyn FnMut(&Msg) -> Result<(), E>,
    ) -> Result<(), E> {
        let topic = msg.topic();
        let t = msg.header().t_valid_ns;
        let Some(a) = self.active.iter_mut().find(|a| {
            a.topic == topic
                && ((t >= a.start_ns && t < a.end_ns) || !a.held.is_empty() || a.slot.is_some())
        }) else {
            return send(msg);
        };
        let in_window = t >= a.start_ns && t < a.end_ns;
        let hit = in_window
            && match a.stats.fault.kind {
                TopicFaultKind::Delay | TopicFaultKind::Fill => true,
                _ => a.rng.random::<f64>() < a.stats.fault.probability,
            };
        // A reorder's injection is the message held back, not the one that overtakes it.
        let counts = hit && !(a.stats.fault.kind == TopicFaultKind::Reorder && a.slot.is_some());
        if counts {
            a.stats.injected += 1;
            if a.stats.first_mono_ns == 0 {
                a.stats.first_mono_ns = now_ns;
            }
            a.stats.last_mono_ns = now_ns;
        }
        match a.stats.fault.kind {
            TopicFaultKind::Drop if hit => Ok(()),
            TopicFaultKind::Dup if hit => {
                send(msg)?;
                send(msg)
            }
            TopicFaultKind::Nan if hit => {
                let mut m = *msg;
                poison(&mut m);
                send(&m)
            }
            TopicFaultKind::Backwards if hit => {
                let mut m = *msg;
                let h = m.header_mut();
                h.t_valid_ns = h.t_valid_ns.saturating_sub(BACKWARDS_STEP_NS);
                send(&m)
            }
            TopicFaultKind::Reorder => match a.slot.take() {
                // This message overtakes the held one.
                Some(held) => {
                    send(msg)?;
                    send(&held)
                }
                None if hit => {
                    a.slot = Some(*msg);
                    Ok(())
                }
                None => send(msg),
            },
            TopicFaultKind::Delay => {
                let release = if hit { now_ns + a.delay_ns } else { now_ns };
                let release = a.held.back().map_or(release, |(r, _)| release.max(*r));
                a.held.push_back((release, *msg));
                a.release(now_ns, send)
            }
            TopicFaultKind::Fill => {
                if hit {
                    // Held until the window is over, then sent as one burst.
                    a.held.push_back((u64::MAX, *msg));
                    Ok(())
                } else {
                    for (r, _) in a.held.iter_mut() {
                        *r = now_ns;
                    }
                    a.held.push_back((now_ns, *msg));
                    a.release(now_ns, send)
                }
            }
            _ => send(msg),
        }
    }

    /// Send the held messages whose time has come.
    pub fn poll<E>(
        &mut self,
        now_ns: u64,
        send: &mut dyn FnMut(&Msg) -> Result<(), E>,
    ) -> Result<(), E> {
        for a in &mut self.active {
            a.release(now_ns, send)?;
        }
        Ok(())
    }

    /// What each fault did so far.
    pub fn stats(&self) -> Vec<FaultStats> {
        self.active
            .iter()
            .map(|a| FaultStats {
                unsent_at_end: a.held.len() as u64 + a.slot.is_some() as u64,
                ..a.stats.clone()
            })
            .collect()
    }
}

impl Active {
    fn release<E>(
        &mut self,
        now_ns: u64,
        send: &mut dyn FnMut(&Msg) -> Result<(), E>,
    ) -> Result<(), E> {
        while let Some((r, m)) = self.held.front().copied() {
            if r > now_ns {
                break;
            }
            self.held.pop_front();
            send(&m)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_protocol::ImuSample;

    fn imu(seq: u64, t_ms: u64) -> Msg {
        let mut m = ImuSample::default();
        m.header.seq = seq;
        m.header.t_valid_ns = t_ms * 1_000_000;
        Msg::Imu(m)
    }

    fn fault(kind: TopicFaultKind, p: f64) -> TopicFault {
        TopicFault {
            kind,
            topic: "imu".into(),
            start_s: 0.010,
            duration_s: 0.010,
            probability: p,
            delay_ms: 5.0,
        }
    }

    /// Feed messages at 1 ms (t = now = k ms) through a stage; returns what went out.
    fn run(f: TopicFault, n: u64) -> (Vec<Msg>, FaultStats) {
        let mut st = FaultStage::new(&[f], 7);
        let mut out = Vec::new();
        for k in 0..n {
            let mut send = |m: &Msg| -> Result<(), ()> {
                out.push(*m);
                Ok(())
            };
            st.publish(&imu(k, k), k * 1_000_000, &mut send).unwrap();
            st.poll(k * 1_000_000, &mut send).unwrap();
        }
        (out, st.stats().remove(0))
    }

    fn seqs(v: &[Msg]) -> Vec<u64> {
        v.iter().map(|m| m.header().seq).collect()
    }

    #[test]
    fn every_kind_does_what_it_says_inside_its_window_only() {
        let (out, s) = run(fault(TopicFaultKind::Drop, 1.0), 30);
        assert_eq!(s.injected, 10);
        assert_eq!(out.len(), 20);
        assert!(!seqs(&out).iter().any(|q| (10..20).contains(q)));

        let (out, s) = run(fault(TopicFaultKind::Dup, 1.0), 30);
        assert_eq!((s.injected, out.len()), (10, 40));

        let (out, s) = run(fault(TopicFaultKind::Nan, 1.0), 30);
        assert_eq!(out.iter().filter(|m| !m.is_finite()).count(), 10);
        assert_eq!(s.injected, 10);

        let (out, _) = run(fault(TopicFaultKind::Backwards, 1.0), 30);
        let back = out
            .iter()
            .filter(|m| m.header().t_valid_ns < m.header().seq * 1_000_000);
        assert_eq!(back.count(), 10);

        // Reorder at p = 1: pairs swap (10,11) -> 11,10 ...; every message goes out once.
        let (out, s) = run(fault(TopicFaultKind::Reorder, 1.0), 30);
        assert_eq!(out.len(), 30);
        assert_eq!(&seqs(&out)[10..14], &[11, 10, 13, 12]);
        assert_eq!(s.injected, 5);

        // Delay 5 ms: order kept, every message out, the window's messages 5 ms late.
        let (out, s) = run(fault(TopicFaultKind::Delay, 1.0), 40);
        assert_eq!(seqs(&out), (0..40).collect::<Vec<_>>());
        assert_eq!((s.injected, s.unsent_at_end), (10, 0));

        // Fill: nothing during the window, then the burst before message 20.
        let (out, s) = run(fault(TopicFaultKind::Fill, 1.0), 30);
        assert_eq!(seqs(&out), (0..30).collect::<Vec<_>>());
        assert_eq!(s.injected, 10);
    }

    #[test]
    fn a_probability_picks_a_reproducible_fraction() {
        let f = TopicFault {
            duration_s: 10.0,
            ..fault(TopicFaultKind::Drop, 0.25)
        };
        let (a, sa) = run(f.clone(), 10_010);
        let (b, _) = run(f, 10_010);
        assert_eq!(seqs(&a), seqs(&b));
        let frac = sa.injected as f64 / 10_000.0;
        assert!((frac - 0.25).abs() < 0.02, "{frac}");
    }

    #[test]
    fn held_messages_at_the_end_are_counted_unsent() {
        let (out, s) = run(
            TopicFault {
                duration_s: 1.0,
                ..fault(TopicFaultKind::Fill, 1.0)
            },
            30,
        );
        assert_eq!(out.len(), 10);
        assert_eq!(s.unsent_at_end, 20);
    }

    #[test]
    fn validation_names_the_field() {
        let mut f = fault(TopicFaultKind::Delay, 1.0);
        f.delay_ms = 0.0;
        assert!(f.validate().unwrap_err().contains("delay_ms"));
        f.topic = "health".into();
        assert!(f.validate().unwrap_err().contains("topic"));
    }
}
