//! A tracking channel allocates nothing per interval (a counting global allocator), through
//! every state: cold acquisition, pull-in, overlay sync, unaided and aided tracking, a
//! jamming burst with its loss of lock, reacquisition.
//!
//! Only allocations made by the thread under test are counted (the harness's own threads may
//! allocate at any moment), as in `nav-computer/tests/no_alloc.rs`.

use gnss_receiver::gnss::C_MPS;
use gnss_receiver::sim::Signal;
use gnss_receiver::tracking::{
    AidingInput, AidingStatus, Channel, ChannelConfig, ChannelEvent, EpochInput, LongPhase,
};
use navbox_common::alloc_count::{Counting, allocations_in};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_channel_step_does_not_allocate() {
    let signal = Signal::GloL3Oc;
    let p = signal.params();
    let (lambda, chip) = (C_MPS / p.carrier_hz, C_MPS / p.chip_rate_cps);
    let t_s = 1e-3;
    // 20 g, 1 rad/s on the LOS.
    let a = 20.0 * 9.80665;
    let motion = |t: f64| {
        let (s, c) = t.sin_cos();
        [a * s, a * c, -a * s, -a * c]
    };
    let phases = |k: u64| {
        let r = motion(k as f64 * t_s)[0];
        (
            LongPhase::new(k as i64 * 10_230, 0.0).plus(-r / chip),
            LongPhase::ZERO.plus(-r / lambda),
        )
    };
    let mut ch = Channel::new(&ChannelConfig::default(), signal, 1, 0, 0.0).unwrap();
    let (mut code, mut carrier) = phases(0);
    let mut seen = [false; 5];
    let allocations = allocations_in(|| {
        for k in 0..20_000u64 {
            let (code_end, carrier_end) = phases(k + 1);
            let m = motion((k as f64 + 0.5) * t_s);
            let aiding = AidingInput {
                status: if k > 3000 {
                    AidingStatus::Valid
                } else {
                    AidingStatus::Missing
                },
                range_rate_mps: m[1],
                range_accel_mps2: m[2],
                range_jerk_mps3: m[3],
                clock_drift_s_per_s: 0.0,
                clock_drift_valid: true,
            };
            let cn0_hz = if (8000..14_000).contains(&k) {
                0.0
            } else {
                31_623.0
            };
            let o = ch.step(&EpochInput {
                code_phase_start_chips: code,
                code_phase_end_chips: code_end,
                carrier_phase_start_cyc: carrier,
                carrier_phase_end_cyc: carrier_end,
                cn0_eff_hz: cn0_hz,
                noise_floor_ratio: 1.0,
                aiding,
            });
            for e in o.events.iter() {
                let i = match e {
                    ChannelEvent::Acquired { .. } => 0,
                    ChannelEvent::OverlaySynced { .. } => 1,
                    ChannelEvent::AidingEngaged { .. } => 2,
                    ChannelEvent::LossOfLock { .. } => 3,
                    ChannelEvent::SearchPassCompleted { .. } => 4,
                    _ => continue,
                };
                seen[i] = true;
            }
            code = code_end;
            carrier = carrier_end;
        }
    });
    assert_eq!(seen, [true; 5], "every state visited");
    assert_eq!(
        allocations_in(|| drop(std::hint::black_box(vec![0u8; 64]))),
        1
    );
    assert_eq!(allocations, 0, "allocations in Channel::step");
}

/// The channel bank (12 channels aided by the truth, the common clock loop, observables
/// for the PVT) allocates nothing per 1 ms interval between the once-a-second satellite
/// re-selections (which build their candidate list, and give a rising satellite its
/// channel).
#[test]
fn an_aided_bank_interval_does_not_allocate() {
    use gnss_receiver::aiding::aiding_from_truth;
    use gnss_receiver::receiver::SimReceiver;
    use gnss_receiver::sim::SignalsConfig;
    use navbox_trajectory::{TrajectoryConfig, TrajectoryKind, build};
    let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).unwrap();
    let mut rx = SimReceiver::tracking(&SignalsConfig::default(), 3).unwrap();
    let step = |rx: &mut SimReceiver<_>, k: u64| {
        let t_ns = k * 1_000_000;
        let tr = traj.truth(t_ns as f64 * 1e-9);
        let t_a = t_ns.saturating_sub(1_000_000) / 10_000_000 * 10_000_000;
        let a = aiding_from_truth(&traj.truth(t_a as f64 * 1e-9), t_a);
        rx.observe(t_ns, &tr, 1712, 259_200.0, Some(&a));
        if k.is_multiple_of(100) {
            rx.solve(t_ns, 1712, 259_200.0);
        }
    };
    for k in 0..=2_500 {
        step(&mut rx, k);
    }
    let b = rx.model();
    assert!(b.stats().aided_intervals > 0, "{:?}", b.stats());
    // Intervals 2501..2999: inside one selection second, the 10 Hz solves excluded.
    let mut n = 0;
    for k in 2_501..3_000u64 {
        if k % 100 == 0 {
            step(&mut rx, k);
            continue;
        }
        n += allocations_in(|| step(&mut rx, k));
    }
    assert_eq!(n, 0, "{n} allocations in 495 aided bank intervals");
}
