//! The common clock estimate under faults (issue 15: "lost channels, few channels, a jammed
//! subset and a clock jump must not pull the healthy channels off"): the whole bank on the
//! paper's 50 g trajectory, every channel on L3OC, an isotropic antenna (45 dB-Hz each),
//! the loops aided at 1 Hz by the truth (exact aiding isolates the clock), a TCXO (the
//! oscillator a nav box has, the one the estimate exists for). Each property holds on every
//! seed of a set.

use super::bank::{BankEvent, BankEventKind, TrackingConfig, TrackingObservables};
use super::channel::ChannelEvent;
use crate::gnss::SatId;
use crate::receiver::SimReceiver;
use crate::sim::clock::{ClockJump, OscillatorKind};
use crate::sim::environment::SignalsConfig;
use crate::sim::jamming::{JammerConfig, Jamming};
use crate::sim::signals::Signal;
use navbox_protocol::Aiding;
use navbox_trajectory::{TrajectoryConfig, TrajectoryKind, build};
use std::collections::BTreeMap;

/// What one run saw per satellite after `from_s`: losses of lock and true slips.
#[derive(Debug, Default, Clone, Copy)]
struct PerSat {
    losses: u32,
    slips: u32,
    aided_at_end: bool,
}

struct Outcome {
    per_sat: BTreeMap<SatId, PerSat>,
    clock_jumps: u64,
    contributors_at_end: usize,
}

/// Runs `secs` with `jammers` and clock `jumps`, truth aiding every 10 ms from the start
/// (engaged after 0.5 s), counting from `from_s`.
fn run(
    seed: u64,
    jammers: Vec<JammerConfig>,
    jumps: Vec<ClockJump>,
    secs: u64,
    from_s: f64,
) -> Outcome {
    let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).unwrap();
    let mut sig = SignalsConfig {
        signal_gps: Signal::GloL3Oc,
        signal_glonass: Signal::GloL3Oc,
        antenna_gain_db: vec![[0.0, 0.0], [90.0, 0.0]],
        ..SignalsConfig::default()
    };
    sig.clock.oscillator = OscillatorKind::Tcxo;
    sig.clock.jumps = jumps;
    let jam = Jamming::new(&jammers, "test.jammers").unwrap();
    let cfg = TrackingConfig::default();
    let mut rx = SimReceiver::<TrackingObservables>::new(&sig, jam, &cfg, seed).unwrap();
    let mut aiding: Option<Aiding> = None;
    let mut per_sat: BTreeMap<SatId, PerSat> = BTreeMap::new();
    let mut events: Vec<BankEvent> = Vec::new();
    for k in 0..=secs * 1000 {
        let t_ns = k * 1_000_000;
        let tr = traj.truth(t_ns as f64 * 1e-9);
        rx.observe(t_ns, &tr, 1712, 259_200.0, aiding.as_ref());
        if k % 10 == 0 {
            aiding = Some(crate::aiding::aiding_from_truth(&tr, t_ns));
        }
        if k % 100 == 0 && k > 0 {
            rx.solve(t_ns, 1712, 259_200.0);
            let bank = rx.model_mut();
            events.clear();
            bank.take_events(&mut events);
            for e in &events {
                if e.t
                    .diff_s(crate::gnss::GpsTime::from_week_tow(1712, 259_200.0))
                    < from_s
                {
                    continue;
                }
                let s = per_sat.entry(e.sat).or_default();
                match e.event {
                    BankEventKind::Channel(ChannelEvent::LossOfLock { .. }) => s.losses += 1,
                    BankEventKind::TruthSlip { .. } => s.slips += 1,
                    _ => {}
                }
            }
        }
    }
    let bank = rx.model();
    for (sat, o, _) in bank.channels() {
        per_sat.entry(sat).or_default().aided_at_end = o.is_some_and(|o| o.aided);
    }
    Outcome {
        per_sat,
        clock_jumps: bank.clock_jumps(),
        contributors_at_end: bank.clock_contributors(),
    }
}

/// A broadband jammer at `js_db` from `t_on_s` (1 s ramp).
fn broadband(js_db: f64, t_on_s: f64) -> JammerConfig {
    JammerConfig {
        js_profile_db: vec![[0.0, -200.0], [t_on_s, -200.0], [t_on_s + 1.0, js_db]],
        q: 2.0,
        on_off: None,
        sats: Vec::new(),
        repeat_s: None,
    }
}

/// A jammer on `sats` only at `js_db` from `t_on_s`.
fn on_sats(js_db: f64, t_on_s: f64, sats: Vec<String>) -> JammerConfig {
    JammerConfig {
        sats,
        ..broadband(js_db, t_on_s)
    }
}

/// The satellites a seed's run tracks (the first 12 by elevation at the start).
fn satellites(seed: u64) -> Vec<String> {
    let o = run(seed, Vec::new(), Vec::new(), 2, 0.0);
    o.per_sat.keys().map(|s| s.to_string()).collect()
}

/// A frequency jump of the oscillator, common to every channel, for `seed`: the channels
/// that lost lock or slipped from 5 s on, and the jumps the estimate detected.
fn jump_run(seed: u64, js_db: f64, freq_s_per_s: f64) -> (Vec<(SatId, PerSat)>, u64, bool) {
    let o = run(
        seed,
        vec![broadband(js_db, 3.0)],
        vec![ClockJump {
            t_s: 10.0,
            phase_s: 0.0,
            freq_s_per_s,
        }],
        16,
        5.0,
    );
    let bad = o
        .per_sat
        .iter()
        .filter(|(_, s)| s.losses > 0 || s.slips > 0)
        .map(|(k, v)| (*k, *v))
        .collect();
    let all_aided = o.per_sat.values().all(|s| s.aided_at_end);
    (bad, o.clock_jumps, all_aided)
}

/// A TCXO frequency jump (2e-9: 2.4 Hz at L3, the size of a crystal's micro-jump) with
/// every channel jammed to 13 dB-Hz (J/S 60 dB, where the common estimate is narrowest,
/// ~10 rad/s): no channel loses lock or slips, all stay aided; 3 seeds. (At this C/N0 the
/// limit is ~3e-9: 5e-9 slips every channel once, common mode, and 1e-8 loses them.)
#[test]
fn a_clock_jump_at_the_aided_floor_pulls_no_channel_off() {
    for seed in 1..=3 {
        let (bad, _, all_aided) = jump_run(seed, 60.0, 2e-9);
        assert!(bad.is_empty() && all_aided, "seed {seed}: {bad:?}");
    }
}

/// A large jump (3e-8: 36 Hz at L3) unjammed (45 dB-Hz): detected by the estimate's jump
/// test, which opens its rate's covariance, and absorbed without a loss or a slip; 3 seeds.
/// (1e-7 slips every channel once.)
#[test]
fn a_large_clock_jump_is_detected_and_absorbed() {
    for seed in 1..=3 {
        let (bad, jumps, all_aided) = jump_run(seed, -100.0, 3e-8);
        assert!(jumps >= 1, "seed {seed}: the jump was not detected");
        assert!(bad.is_empty() && all_aided, "seed {seed}: {bad:?}");
    }
}

/// Four satellites jammed far beyond their loops (J/S 80 dB on them alone: they lose lock),
/// the other eight clean: the eight keep lock without a slip and stay aided, with the clock
/// estimated from them; 3 seeds.
#[test]
fn a_jammed_subset_does_not_pull_the_healthy_channels() {
    for seed in 1..=3 {
        let sats = satellites(seed);
        let jammed: Vec<String> = sats.iter().take(4).cloned().collect();
        let o = run(
            seed,
            vec![on_sats(80.0, 3.0, jammed.clone())],
            Vec::new(),
            15,
            3.0,
        );
        for (sat, s) in &o.per_sat {
            if jammed.contains(&sat.to_string()) {
                continue;
            }
            assert!(
                s.losses == 0 && s.slips == 0 && s.aided_at_end,
                "seed {seed}: healthy {sat} {s:?}"
            );
        }
        assert!(
            o.per_sat
                .iter()
                .filter(|(sat, _)| jammed.contains(&sat.to_string()))
                .all(|(_, s)| s.losses > 0),
            "seed {seed}: the jammed ones should lose lock: {:?}",
            o.per_sat
        );
        assert!(
            o.contributors_at_end >= 8,
            "seed {seed}: {}",
            o.contributors_at_end
        );
    }
}

/// Nine of twelve satellites lost (their signal jammed away, J/S 100 dB), then two more at
/// 10 s: the last three, then the last one, keep lock without a slip, aided; 3 seeds.
#[test]
fn lost_and_few_channels_keep_the_rest_locked() {
    for seed in 1..=3 {
        let sats = satellites(seed);
        let first: Vec<String> = sats.iter().take(9).cloned().collect();
        let second: Vec<String> = sats.iter().skip(9).take(2).cloned().collect();
        let last = sats[11].clone();
        let o = run(
            seed,
            vec![on_sats(100.0, 3.0, first), on_sats(100.0, 10.0, second)],
            Vec::new(),
            18,
            3.0,
        );
        let s = o
            .per_sat
            .iter()
            .find(|(sat, _)| sat.to_string() == last)
            .map(|(_, s)| *s)
            .unwrap();
        assert!(
            s.losses == 0 && s.slips == 0 && s.aided_at_end,
            "seed {seed}: the last channel {last} {s:?}"
        );
        assert_eq!(o.contributors_at_end, 1, "seed {seed}");
    }
}
