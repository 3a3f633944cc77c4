//! Closed-loop tests of the channel against closed forms and the oracle, over several seeds.

use super::acquisition::{reacquisition_window, search_cost};
use super::channel::{Channel, ChannelEvent, ChannelOutput, ChannelState, LossReason};
use super::config::ChannelConfig;
use super::correlator::dbhz_to_hz;
use super::harness::{Aiding, Moments, SlipCounter, Truth, constant_jerk, seeds, sinusoid, still};
use super::loop_filter::{
    LoopOrder, noise_bandwidth_hz, oscillator_phase_variance_rad2, thermal_phase_variance_rad2,
};
use crate::sim::clock::{ClockConfig, OscillatorKind, ReceiverClock};
use crate::sim::signals::Signal;
use std::f64::consts::TAU;

const G: f64 = 9.80665;

/// The paper's Wiener-frequency oscillator (S = 11 rad^2/s^3 at L3).
fn clock(seed: u64) -> ReceiverClock {
    ReceiverClock::new(
        &ClockConfig {
            oscillator: OscillatorKind::Paper,
            bias_init_s: 0.0,
            drift_init_s_per_s: 0.0,
            ..Default::default()
        },
        seed,
    )
    .expect("the paper's oscillator")
}

/// Epochs of valid aiding before a channel engages (the default `pll.aiding_engage_s`).
fn engage_epochs() -> usize {
    (ChannelConfig::default().pll.aiding_engage_s / 1e-3).round() as usize
}

fn hot(cfg: &ChannelConfig, signal: Signal, seed: u64, truth: &Truth, cn0_hz: f64) -> Channel {
    let mut ch = Channel::new(cfg, signal, seed, 0, 0.0).unwrap();
    ch.start_tracking(&truth.hot_start(cn0_hz));
    ch
}

fn losses(o: &ChannelOutput) -> Vec<LossReason> {
    o.events
        .iter()
        .filter_map(|e| match e {
            ChannelEvent::LossOfLock { reason, .. } => Some(*reason),
            _ => None,
        })
        .collect()
}

/// Variance (rad^2) of the true carrier-phase error of a hot-started unaided channel, static
/// LOS, after `skip_s`, over `secs`.
fn phase_error_variance(
    cfg: &ChannelConfig,
    seed: u64,
    cn0_dbhz: f64,
    secs: f64,
    skip_s: f64,
) -> f64 {
    let cn0 = dbhz_to_hz(cn0_dbhz);
    let mut truth = Truth::new(Signal::GloL3Oc, still(), None);
    let mut ch = hot(cfg, Signal::GloL3Oc, seed, &truth, cn0);
    let mut m = Moments::default();
    let n = (secs / 1e-3) as usize;
    for k in 0..n {
        let o = ch.step(&truth.next(cn0, Aiding::None));
        assert_eq!(
            o.state,
            ChannelState::TrackingUnaided,
            "seed {seed} lost at {k}: {:?}",
            losses(&o)
        );
        if k as f64 * 1e-3 >= skip_s {
            m.push(o.truth.carrier_phase_error_cyc * TAU);
        }
    }
    m.var()
}

/// Closed-loop thermal jitter of the pilot PLL (default `Q / A_hat` discriminator) against
/// `Bn_eff / (C/N0)` with the discrete loop's real bandwidth, over Bn in {1, 10, 42} Hz and
/// C/N0 in {25, 35, 45} dB-Hz (30 instead of 25 at 42 Hz: 22 deg rms there is beyond the
/// theory, +23 %). First-order correction for jitter: the amplitude estimate `|mean P|` of
/// a fast-jittering phase is `A E[cos dphi] = A exp(-sigma^2/2)`, so the noise referred to the
/// phase is `exp(sigma^2)` larger at unit gain: `sigma^2 = sigma_lin^2 exp(sigma_lin^2)`
/// (+4.6 % at 42 Hz / 30 dB-Hz, < 1.1 % at the other points). The variance pooled over the
/// seeds within 10 % of that (the spread between seed sets is ~2.5 % at these lengths; the
/// 1 Hz loop's lightly damped pair makes its error correlated over ~5 s, hence 6 x 300 s).
#[test]
fn thermal_jitter_matches_bn_over_cn0() {
    for (bn, n_seeds, secs) in [(42.0, 4u64, 20.0), (10.0, 4, 40.0), (1.0, 6, 300.0)] {
        let mut cfg = ChannelConfig::default();
        cfg.pll.unaided_bw_hz = bn;
        let bn_eff = noise_bandwidth_hz(LoopOrder::Third, bn, 1e-3);
        let low = if bn > 40.0 { 30.0 } else { 25.0 };
        for cn0_dbhz in [low, 35.0, 45.0] {
            let v: f64 = seeds(n_seeds)
                .map(|s| phase_error_variance(&cfg, s, cn0_dbhz, secs, 2.0 / bn))
                .sum::<f64>()
                / n_seeds as f64;
            let lin = thermal_phase_variance_rad2(bn_eff, dbhz_to_hz(cn0_dbhz));
            let want = lin * lin.exp();
            println!(
                "jitter Bn {bn} (eff {bn_eff:.2}) C/N0 {cn0_dbhz}: {:.3} deg vs {:.3} deg \
                 (linear {:.3}): {:+.1} %",
                v.sqrt().to_degrees(),
                want.sqrt().to_degrees(),
                lin.sqrt().to_degrees(),
                100.0 * (v / want - 1.0)
            );
            assert!(
                (v / want - 1.0).abs() < 0.10,
                "Bn {bn} C/N0 {cn0_dbhz}: {v} vs {want}"
            );
        }
    }
}

/// Closed-loop code jitter of the carrier-aided DLL (2nd order, 2 Hz so it is measurable in
/// seconds, D = 1 chip) against the oracle's formulas: coherent `Bn D / (2 C/N0)` chip^2 and
/// noncoherent EMLP with its squaring loss `[1 + 2 / ((2 - D) T C/N0)]`, at 35 and 45 dB-Hz;
/// the variance pooled over 8 seeds x 60 s within 12 %.
#[test]
fn dll_jitter_matches_the_formulas() {
    use super::discriminators::DllDiscriminator;
    let bn_eff = noise_bandwidth_hz(LoopOrder::Second, 2.0, 1e-3);
    for disc in [
        DllDiscriminator::Coherent,
        DllDiscriminator::NoncoherentEmlp,
    ] {
        let mut cfg = ChannelConfig::default();
        cfg.dll.unaided_bw_hz = 2.0;
        cfg.dll.discriminator_pilot = disc;
        for cn0_dbhz in [35.0, 45.0] {
            let cn0 = dbhz_to_hz(cn0_dbhz);
            let mut v = 0.0;
            for seed in seeds(8) {
                let mut truth = Truth::new(Signal::GloL3Oc, sinusoid(10.0 * G, 1.0), None);
                let mut ch = hot(&cfg, Signal::GloL3Oc, seed, &truth, cn0);
                let mut m = Moments::default();
                for k in 0..60_000 {
                    let o = ch.step(&truth.next(cn0, Aiding::None));
                    assert!(o.state.tracking());
                    if k >= 2000 {
                        m.push(o.truth.code_phase_error_chips);
                    }
                }
                v += m.var() / 8.0;
            }
            let mut want = bn_eff * 1.0 / (2.0 * cn0);
            if disc == DllDiscriminator::NoncoherentEmlp {
                want *= 1.0 + 2.0 / (1.0 * 1e-3 * cn0);
            }
            println!(
                "DLL {disc:?} {cn0_dbhz} dB-Hz: {:.4} chip vs {:.4} ({:+.1} %)",
                v.sqrt(),
                want.sqrt(),
                100.0 * (v / want - 1.0)
            );
            assert!(
                (v / want - 1.0).abs() < 0.12,
                "{disc:?} {cn0_dbhz}: {v} vs {want}"
            );
        }
    }
}

/// A Wiener-frequency oscillator (S = 11 rad^2/s^3 at L3) through the 3rd-order loop at 4 and
/// 5 Hz (9.1 and 6.5 deg rms), thermal noise negligible (80 dB-Hz): the phase variance pooled
/// over seeds within 15 % of S / (2 (a3 b3 - 1) omega0^3) (measured +2 % at 5 Hz, +5 % at 4 Hz
/// on average over seed sets, spread ~3 %). Lower bandwidths drift further from the linear
/// formula (the `sin` discriminator's gain `E[cos dphi]`) while their slow error needs ever
/// longer runs to measure (7 % spread over 400 s at 3 Hz).
#[test]
fn oscillator_jitter_matches_the_wiener_formula() {
    for (bn, n_seeds, secs) in [(5.0, 20u64, 40.0), (4.0, 30, 60.0)] {
        let mut cfg = ChannelConfig::default();
        cfg.pll.unaided_bw_hz = bn;
        // The unaided phase-lock threshold is set for a 42 Hz loop's fast thermal jitter; the
        // slow excursions of a 9 deg rms oscillator error can trip it. This test is about the
        // loop: the detector is opened.
        cfg.lock.unaided.phase_lock_threshold = -0.9;
        let cn0 = dbhz_to_hz(80.0);
        let mut pooled = 0.0;
        for seed in seeds(n_seeds) {
            let mut truth = Truth::new(Signal::GloL3Oc, still(), Some(clock(seed)));
            let mut ch = hot(&cfg, Signal::GloL3Oc, seed, &truth, cn0);
            let mut m = Moments::default();
            for k in 0..(secs / 1e-3) as usize {
                let o = ch.step(&truth.next(cn0, Aiding::None));
                assert!(o.state.tracking());
                if k > 3000 {
                    m.push(o.truth.carrier_phase_error_cyc * TAU);
                }
            }
            pooled += m.var() / n_seeds as f64;
        }
        let want = oscillator_phase_variance_rad2(11.0, bn);
        println!(
            "oscillator Bn {bn}: {:.2} deg vs {:.2} deg ({:+.1} %)",
            pooled.sqrt().to_degrees(),
            want.sqrt().to_degrees(),
            100.0 * (pooled / want - 1.0)
        );
        assert!(
            (pooled / want - 1.0).abs() < 0.15,
            "Bn {bn}: {pooled} vs {want}"
        );
    }
}

/// Constant LOS jerk: the mean phase error settles at -2 pi j / lambda / omega0^3 (the phase is
/// minus the range): 50 g/s at 42 Hz (4.61 deg) and a jerk giving ~20 deg at 10 Hz, within
/// 10 % on each of 3 seeds.
#[test]
fn constant_jerk_dynamic_stress_error() {
    for (bn, jerk) in [(42.0, 490.0), (10.0, 28.7)] {
        let mut cfg = ChannelConfig::default();
        cfg.pll.unaided_bw_hz = bn;
        let cn0 = dbhz_to_hz(45.0);
        for seed in seeds(3) {
            let mut truth = Truth::new(Signal::GloL3Oc, constant_jerk(jerk), None);
            let want = LoopOrder::Third.steady_state_error(bn, -TAU * jerk / truth.wavelength_m);
            let mut ch = hot(&cfg, Signal::GloL3Oc, seed, &truth, cn0);
            let mut m = Moments::default();
            for k in 0..4000 {
                let o = ch.step(&truth.next(cn0, Aiding::None));
                assert!(o.state.tracking());
                if k >= 1500 {
                    m.push(o.truth.carrier_phase_error_cyc * TAU);
                }
            }
            println!(
                "jerk {jerk} m/s^3 at {bn} Hz: {:.3} deg vs {:.3} deg",
                m.mean().to_degrees(),
                want.to_degrees()
            );
            assert!(
                (m.mean() / want - 1.0).abs() < 0.10,
                "{bn} Hz: {} vs {want}",
                m.mean()
            );
        }
    }
}

/// The paper's dynamics (50 g, 50 g/s, 1 rad/s on the LOS), L3OC at 45 dB-Hz, unaided at
/// 42 Hz from a cold acquisition: acquired, pulled in, overlay synced (offset 0, the count
/// being the truth's), then 30 s without a slip (200 ms means) or a loss, on 4 seeds.
#[test]
fn sinusoid_50g_unaided_42hz_from_cold_start() {
    let cfg = ChannelConfig::default();
    let cn0 = dbhz_to_hz(45.0);
    for seed in seeds(4) {
        let mut truth = Truth::new(Signal::GloL3Oc, sinusoid(50.0 * G, 1.0), None);
        let mut ch = Channel::new(&cfg, Signal::GloL3Oc, seed, 3, 0.0).unwrap();
        let mut slips = SlipCounter::new(200, 0.5);
        let (mut acquired, mut synced, mut started) = (false, false, None);
        let mut err = Moments::default();
        for k in 0..32_000 {
            let o = ch.step(&truth.next(cn0, Aiding::None));
            for e in o.events.iter() {
                match e {
                    ChannelEvent::Acquired { .. } => acquired = true,
                    ChannelEvent::OverlaySynced { offset_periods, .. } => {
                        assert_eq!(*offset_periods, 0);
                        synced = true;
                    }
                    ChannelEvent::TrackingStarted { .. } => started = Some(k),
                    ChannelEvent::LossOfLock { reason, .. } => {
                        panic!("seed {seed}: loss {reason:?} at {k}")
                    }
                    _ => {}
                }
            }
            if let Some(s) = started
                && k > s
            {
                assert_eq!(o.state, ChannelState::TrackingUnaided);
                slips.push(o.truth.carrier_phase_error_cyc);
                if k > s + 1000 {
                    err.push(o.truth.code_phase_error_chips);
                }
            }
        }
        let s = started.expect("tracking started");
        assert!(acquired && synced);
        assert!(s < 2000, "seed {seed}: acquisition + pull-in took {s} ms");
        assert_eq!(slips.slips, 0, "seed {seed}");
        // Code: the 0.1 Hz carrier-aided coherent DLL, well inside a chip.
        assert!(
            err.rms() < 0.05,
            "seed {seed}: code rms {} chips",
            err.rms()
        );
    }
}

/// The same dynamics aided at 1 Hz with exact aiding, the S = 11 oscillator in the carrier
/// phase and its exact drift in the aiding (trap 1): no slip over 30 s and a phase error of a
/// few degrees; the drift flagged invalid, the channel uses its 3 Hz fallback and holds
/// (oscillator 14 deg rms there); the 1 Hz loop without the drift would carry 73 deg.
#[test]
fn sinusoid_50g_aided_1hz_with_exact_aiding_and_clock() {
    let cfg = ChannelConfig::default();
    let cn0 = dbhz_to_hz(45.0);
    for seed in seeds(4) {
        for with_clock in [true, false] {
            let mut truth = Truth::new(Signal::GloL3Oc, sinusoid(50.0 * G, 1.0), Some(clock(seed)));
            let mut ch = hot(&cfg, Signal::GloL3Oc, seed, &truth, cn0);
            let mut slips = SlipCounter::new(200, 0.5);
            let mut m = Moments::default();
            for k in 0..30_000 {
                let o = ch.step(&truth.next(cn0, Aiding::Exact { clock: with_clock }));
                if k >= engage_epochs() {
                    assert_eq!(o.state, ChannelState::TrackingAided, "seed {seed} at {k}");
                    assert_eq!(o.pll_bw_hz, if with_clock { 1.0 } else { 3.0 });
                }
                slips.push(o.truth.carrier_phase_error_cyc);
                if k > 5000 {
                    m.push(o.truth.carrier_phase_error_cyc * TAU);
                }
            }
            assert_eq!(slips.slips, 0, "seed {seed} clock {with_clock}");
            let rms = m.rms().to_degrees();
            println!("aided 1 Hz seed {seed} clock {with_clock}: {rms:.2} deg rms");
            if with_clock {
                assert!(rms < 3.0, "{rms}");
            } else {
                assert!(rms < 25.0, "{rms}");
            }
        }
    }
    assert!(
        oscillator_phase_variance_rad2(11.0, 1.0)
            .sqrt()
            .to_degrees()
            > 70.0
    );
}

/// Unaided -> aided on the 50 g sinusoid: no slip, and no transient beyond the 42 Hz loop's
/// own error before the switch plus 6 deg: the aided loop inherits the phase error (an initial
/// phase error decays without overshoot) and the engagement window's residual-frequency noise
/// (`sqrt(2) sigma_phase / 0.5 s` = 0.017 Hz at 45 dB-Hz, a 0.24 cycle/Hz peak response at
/// 1 Hz: 1.5 deg per sigma, 4.5 deg at 3 sigma, +1 deg of 1 Hz thermal). A naive re-expression
/// of the 42 Hz loop's rate state costs ~100 deg here. The 1 Hz loop then works its error off
/// with Kaplan's lightly damped pair (roots -0.149 +- 0.673j omega0: a 5.3 s time constant at
/// 1 Hz) and is below 1.5 deg (0.6 deg rms) 20 s after the switch. 3 seeds.
#[test]
fn unaided_to_aided_switch_is_transient_free() {
    let cfg = ChannelConfig::default();
    let cn0 = dbhz_to_hz(45.0);
    for seed in seeds(3) {
        let mut truth = Truth::new(Signal::GloL3Oc, sinusoid(50.0 * G, 1.0), None);
        let mut ch = hot(&cfg, Signal::GloL3Oc, seed, &truth, cn0);
        let mut slips = SlipCounter::new(200, 0.5);
        let (mut before, mut after, mut late) =
            (Moments::default(), Moments::default(), Moments::default());
        let mut engaged = false;
        for k in 0..30_000 {
            let aiding = if k < 3000 {
                Aiding::None
            } else {
                Aiding::Exact { clock: true }
            };
            let o = ch.step(&truth.next(cn0, aiding));
            engaged |= o
                .events
                .iter()
                .any(|e| matches!(e, ChannelEvent::AidingEngaged { .. }));
            let e = o.truth.carrier_phase_error_cyc * 360.0;
            slips.push(o.truth.carrier_phase_error_cyc);
            match k {
                2000..3000 => before.push(e),
                3000..8000 => after.push(e),
                23_500.. => late.push(e),
                _ => {}
            }
        }
        assert!(engaged);
        assert_eq!(slips.slips, 0);
        assert!(
            after.max_abs < before.max_abs + 6.0,
            "seed {seed}: after {} vs before {}",
            after.max_abs,
            before.max_abs
        );
        assert!(
            late.max_abs < 1.5 && late.rms() < 0.6,
            "seed {seed}: {late:?}"
        );
    }
}

/// A constant aiding acceleration error (1 mg, the velocity error ramping with it) in aided
/// mode: the 3rd-order loop, kept through the switch, has no steady-state phase error; a
/// 2nd-order loop at the same 1 Hz carries the closed-form 2 pi da / lambda / omega0^2
/// (~4 deg per mg, trap 5). 2 seeds each.
#[test]
fn aiding_acceleration_error_leaves_no_steady_error_in_3rd_order() {
    let cn0 = dbhz_to_hz(45.0);
    let da = 1e-3 * G;
    for order in [LoopOrder::Third, LoopOrder::Second] {
        let mut cfg = ChannelConfig::default();
        cfg.pll.order = order;
        for seed in seeds(2) {
            // 5 g: the 2nd-order loop must track unaided until the aiding engages.
            let mut truth = Truth::new(Signal::GloL3Oc, sinusoid(5.0 * G, 1.0), None);
            let mut ch = hot(&cfg, Signal::GloL3Oc, seed, &truth, cn0);
            let mut m = Moments::default();
            let aiding = Aiding::AccelError {
                clock: true,
                accel_error_mps2: da,
                since_s: 0.0,
            };
            for k in 0..30_000 {
                let o = ch.step(&truth.next(cn0, aiding));
                assert_eq!(
                    k >= engage_epochs(),
                    o.state == ChannelState::TrackingAided,
                    "{order:?} seed {seed} at {k}: {:?} {:?}",
                    o.state,
                    losses(&o)
                );
                if k >= 25_000 {
                    m.push(o.truth.carrier_phase_error_cyc * TAU);
                }
            }
            // The aiding overstates the range rate by da t: the NCO's Doppler -(rate + da t) /
            // lambda falls below the truth's, a residual phase acceleration +2 pi da / lambda.
            let closed = LoopOrder::Second.steady_state_error(1.0, TAU * da / truth.wavelength_m);
            println!(
                "{order:?} with 1 mg aiding error: {:.3} deg (2nd-order closed form {:.3})",
                m.mean().to_degrees(),
                closed.to_degrees()
            );
            match order {
                LoopOrder::Third => assert!(m.mean().to_degrees().abs() < 0.3, "{}", m.mean()),
                _ => assert!(
                    (m.mean() / closed - 1.0).abs() < 0.15,
                    "{} vs {closed}",
                    m.mean()
                ),
            }
        }
    }
}

/// Stale aiding while aided: the channel widens back to 42 Hz unaided (event with the
/// status), keeps lock through 3 s of 50 g dynamics, and re-engages when the aiding returns.
#[test]
fn stale_aiding_widens_and_keeps_lock() {
    let cfg = ChannelConfig::default();
    let cn0 = dbhz_to_hz(45.0);
    for seed in seeds(3) {
        let mut truth = Truth::new(Signal::GloL3Oc, sinusoid(50.0 * G, 1.0), None);
        let mut ch = hot(&cfg, Signal::GloL3Oc, seed, &truth, cn0);
        let mut slips = SlipCounter::new(200, 0.5);
        let (mut dropped, mut engaged) = (0, 0);
        for k in 0..12_000 {
            let a = if (4000..7000).contains(&k) {
                Aiding::Stale
            } else {
                Aiding::Exact { clock: true }
            };
            let o = ch.step(&truth.next(cn0, a));
            assert!(o.state.tracking(), "seed {seed}: {:?} at {k}", losses(&o));
            for e in o.events.iter() {
                match e {
                    ChannelEvent::AidingDropped { status } => {
                        assert_eq!(*status, super::channel::AidingStatus::Stale);
                        dropped += 1;
                    }
                    ChannelEvent::AidingEngaged { .. } => engaged += 1,
                    _ => {}
                }
            }
            if (4001..7000).contains(&k) {
                assert_eq!(
                    (o.state, o.pll_bw_hz),
                    (ChannelState::TrackingUnaided, 42.0)
                );
            }
            slips.push(o.truth.carrier_phase_error_cyc);
        }
        assert_eq!((dropped, engaged), (1, 2));
        assert_eq!(slips.slips, 0);
    }
}

/// Jamming burst: C/N0 from 45 dB-Hz to nothing. The channel declares a loss with its reason
/// (LowCn0: the signal is gone) within its detectors' windows (unaided 20 ms x 11 fails, aided
/// 1 s x 3), searches around its prediction with passes whose duration is the cost model's
/// for the window at their start, and reacquires at the end of the first pass or the one after
/// once the signal is back, then pulls in and tracks. Unaided (static LOS, 2 s burst) and
/// aided (50 g with exact aiding, 8 s burst), 3 seeds each.
#[test]
fn loss_of_lock_and_reacquisition_after_a_burst() {
    let cfg = ChannelConfig::default();
    let cn0 = dbhz_to_hz(45.0);
    for aided in [false, true] {
        for seed in seeds(3) {
            let motion = if aided {
                sinusoid(50.0 * G, 1.0)
            } else {
                still()
            };
            let mut truth = Truth::new(Signal::GloL3Oc, motion, None);
            let lambda = truth.wavelength_m;
            let chip = truth.chip_m;
            let mut ch = hot(&cfg, Signal::GloL3Oc, seed, &truth, cn0);
            let aiding = if aided {
                Aiding::Exact { clock: true }
            } else {
                Aiding::None
            };
            let (off, on) = (2000u64, if aided { 10_000u64 } else { 4000 });
            let mut loss_at = None;
            let mut pass_start = 0u64;
            let mut passes_after_return = 0;
            let mut pass_time_after_return = 0.0;
            let mut acquired_at = None;
            let mut tracking_at = None;
            for k in 0..on + 4000 {
                let c = if (off..on).contains(&k) { 0.0 } else { cn0 };
                let o = ch.step(&truth.next(c, aiding));
                for e in o.events.iter() {
                    match *e {
                        ChannelEvent::LossOfLock { reason, state } => {
                            assert!(loss_at.is_none(), "seed {seed}: second loss at {k}");
                            assert_eq!(
                                reason,
                                LossReason::LowCn0,
                                "seed {seed} aided {aided} at {k}"
                            );
                            assert!(state.tracking());
                            loss_at = Some(k);
                            pass_start = k;
                        }
                        ChannelEvent::SearchPassCompleted {
                            pass_s, detected, ..
                        } => {
                            let since = (pass_start - loss_at.unwrap()) as f64 * 1e-3;
                            let w = reacquisition_window(
                                &cfg.search,
                                since,
                                aided,
                                lambda,
                                chip,
                                10_230.0,
                            );
                            let model = search_cost(&cfg.search, &w, 10_230.0).pass_s;
                            // A verified false alarm adds verify_s to the next pass.
                            let extra = pass_s - model;
                            assert!(
                                extra.abs() < 1e-9 || (extra - cfg.search.verify_s).abs() < 1e-9,
                                "pass {pass_s} s vs model {model} s"
                            );
                            if k >= on {
                                passes_after_return += 1;
                                pass_time_after_return += pass_s;
                            }
                            if detected {
                                assert!(k >= on, "seed {seed}: detected during the burst");
                            }
                            pass_start = k;
                        }
                        ChannelEvent::Acquired { .. } => acquired_at = Some(k),
                        ChannelEvent::TrackingStarted { .. } => tracking_at = Some(k),
                        _ => {}
                    }
                }
            }
            let loss = loss_at.expect("loss declared");
            assert!(
                loss > off && loss - off < if aided { 7500 } else { 500 },
                "{loss}"
            );
            let acq = acquired_at.expect("reacquired");
            assert!(
                (1..=2).contains(&passes_after_return),
                "{passes_after_return} passes"
            );
            // From the return to detection: at most the passes that completed after it.
            let dt = (acq - on) as f64 * 1e-3;
            assert!(
                dt <= pass_time_after_return + 1e-3,
                "{dt} vs {pass_time_after_return}"
            );
            let trk = tracking_at.expect("tracking again");
            assert!(trk > acq && trk - acq < 1500, "pull-in {} ms", trk - acq);
            println!(
                "burst aided {aided} seed {seed}: loss after {} ms, reacquired {:.0} ms after return \
                 ({passes_after_return} passes), tracking {} ms later",
                loss - off,
                dt * 1e3,
                trk - acq
            );
        }
    }
}

/// Data signal (L1 C/A, Costas, 50 bps) and the NH20 pilot (L5Q): cold acquisition, pull-in,
/// bit sync at the true edge / overlay sync at offset 0, no (half-)cycle slip over 10 s of
/// moderate dynamics (5 g sinusoid), 2 seeds.
#[test]
fn data_and_nh20_signals_acquire_sync_and_track() {
    let cfg = ChannelConfig::default();
    let cn0 = dbhz_to_hz(45.0);
    for signal in [Signal::GpsL1Ca, Signal::GpsL5Q] {
        for seed in seeds(2) {
            let mut truth = Truth::new(signal, sinusoid(5.0 * G, 1.0), None);
            let mut ch = Channel::new(&cfg, signal, seed, 1, 0.0).unwrap();
            let thr = if signal == Signal::GpsL1Ca { 0.25 } else { 0.5 };
            let mut slips = SlipCounter::new(200, thr);
            let (mut started, mut synced) = (None, false);
            for k in 0..12_000 {
                let o = ch.step(&truth.next(cn0, Aiding::None));
                for e in o.events.iter() {
                    match *e {
                        ChannelEvent::TrackingStarted { .. } => started = Some(k),
                        ChannelEvent::BitSynced { edge_period } => {
                            assert_eq!(edge_period, 0);
                            synced = true;
                        }
                        ChannelEvent::OverlaySynced { offset_periods, .. } => {
                            assert_eq!(offset_periods, 0);
                            synced = true;
                        }
                        ChannelEvent::LossOfLock { reason, .. } => {
                            panic!("{signal:?} seed {seed}: loss {reason:?} at {k}")
                        }
                        _ => {}
                    }
                }
                if started.is_some_and(|s| k > s) {
                    slips.push(o.truth.carrier_phase_error_cyc);
                    assert_eq!(o.half_cycle_ambiguous, signal == Signal::GpsL1Ca);
                }
            }
            assert!(started.is_some() && synced, "{signal:?} seed {seed}");
            assert_eq!(slips.slips, 0, "{signal:?} seed {seed}");
        }
    }
}

/// Same seed, same inputs: identical outputs, bit for bit; another seed differs.
#[test]
fn channel_is_deterministic() {
    let run = |seed: u64| {
        let cfg = ChannelConfig::default();
        let cn0 = dbhz_to_hz(40.0);
        let mut truth = Truth::new(Signal::GloL3Oc, sinusoid(10.0 * G, 1.0), Some(clock(1)));
        let mut ch = Channel::new(&cfg, Signal::GloL3Oc, seed, 0, 0.0).unwrap();
        let mut v = Vec::new();
        for k in 0..3000 {
            let a = if k > 2000 {
                Aiding::Exact { clock: true }
            } else {
                Aiding::None
            };
            let o = ch.step(&truth.next(cn0, a));
            v.push((
                o.carrier_phase_cyc.frac().to_bits(),
                o.code_phase_chips.frac().to_bits(),
            ));
        }
        v
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

/// The lock limit of the loops by Monte Carlo, as the oracle measures it: the fraction of
/// runs without a slip (200 ms means of the true phase error, first slip per run) against
/// C/N0, with the lock detectors opened (the loop's limit, not the detector's), on the 50 g
/// sinusoid, 16 seeds, 60 s at the C/N0 (so the 50 % point is a first-slip rate of ~1/min).
/// Unaided at 42 Hz from a hot start at the C/N0; aided at 1 Hz with exact aiding (clock
/// drift included), the C/N0 ramped down from 45 dB-Hz at 2 dB/s first (the
/// amplitude estimate follows a ramp; a step of tens of dB inside its 1 s time constant
/// would leave the normalised loop's gain below 1/(a3 b3) for seconds), then 60 s. Prints
/// the C/N0 where half the runs hold and the J/S it means (45 dB-Hz nominal, Q = 2, Rc =
/// 10.23 Mcps), per discriminator.
/// `cargo test --release -p gnss-receiver --lib lock_threshold_monte_carlo -- --ignored --nocapture`
#[test]
#[ignore]
fn lock_threshold_monte_carlo() {
    use super::discriminators::PllDiscriminator;
    let open = |cfg: &mut ChannelConfig| {
        for m in [&mut cfg.lock.unaided, &mut cfg.lock.aided] {
            m.max_fails = u32::MAX / 2;
        }
    };
    let js_db = |cn0_dbhz: f64| {
        let (nom, eff) = (dbhz_to_hz(45.0), dbhz_to_hz(cn0_dbhz));
        10.0 * (2.0 * 10.23e6 * (1.0 / eff - 1.0 / nom)).log10()
    };
    let n_seeds = 16;
    let cases: [(&str, bool, Vec<f64>); 2] = [
        (
            "unaided 42 Hz",
            false,
            (0..=10).map(|i| 29.0 - i as f64).collect(),
        ),
        (
            "aided 1 Hz",
            true,
            (0..=10).map(|i| 13.0 - i as f64).collect(),
        ),
    ];
    for (label, aided, grid) in cases {
        for disc in [
            PllDiscriminator::NormalisedCoherent,
            PllDiscriminator::NormalisedAtan2,
            PllDiscriminator::Atan2,
        ] {
            let mut cfg = ChannelConfig::default();
            cfg.pll.discriminator_pilot = disc;
            open(&mut cfg);
            let mut curve = Vec::new();
            for &cn0_dbhz in &grid {
                let mut held = 0;
                for seed in seeds(n_seeds) {
                    let mut truth = Truth::new(Signal::GloL3Oc, sinusoid(50.0 * G, 1.0), None);
                    // The C/N0 drops are a jammer's (the paper's case).
                    truth.jammed_from_hz = Some(dbhz_to_hz(45.0));
                    let start_dbhz = if aided { 45.0 } else { cn0_dbhz };
                    let mut ch = hot(&cfg, Signal::GloL3Oc, seed, &truth, dbhz_to_hz(start_dbhz));
                    let ramp_s = if aided {
                        (45.0 - cn0_dbhz) / 2.0 + 1.0
                    } else {
                        0.0
                    };
                    let hold_s = 60.0;
                    let n = ((ramp_s + hold_s) / 1e-3) as usize;
                    let mut slips = SlipCounter::new(200, 0.5);
                    let aiding = if aided {
                        Aiding::Exact { clock: true }
                    } else {
                        Aiding::None
                    };
                    for k in 0..n {
                        let t = k as f64 * 1e-3;
                        let c = if t < 1.0 || !aided {
                            start_dbhz
                        } else {
                            (45.0 - 2.0 * (t - 1.0)).max(cn0_dbhz)
                        };
                        let o = ch.step(&truth.next(dbhz_to_hz(c), aiding));
                        slips.push(o.truth.carrier_phase_error_cyc);
                        if slips.slips > 0 || !o.state.tracking() {
                            break;
                        }
                    }
                    held += (slips.slips == 0 && ch.state().tracking()) as u32;
                }
                curve.push((cn0_dbhz, f64::from(held) / n_seeds as f64));
            }
            // Highest C/N0 on the grid where fewer than half hold, interpolated upwards.
            let mut thr = f64::NAN;
            for w in curve.windows(2) {
                let ((c_hi, f_hi), (c_lo, f_lo)) = (w[0], w[1]);
                if f_hi >= 0.5 && f_lo < 0.5 {
                    thr = c_lo + (0.5 - f_lo) / (f_hi - f_lo) * (c_hi - c_lo);
                    break;
                }
            }
            let pts: Vec<String> = curve
                .iter()
                .map(|(c, f)| format!("{c:.0}:{f:.2}"))
                .collect();
            println!(
                "{label} {disc:?}: holds to {thr:.1} dB-Hz (J/S {:.1} dB); {}",
                js_db(thr),
                pts.join(" ")
            );
        }
    }
}
