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
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count_one() {
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn allocations_in(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.with(Cell::get);
    COUNTING.with(|on| on.set(true));
    f();
    COUNTING.with(|on| on.set(false));
    ALLOCATIONS.with(Cell::get) - before
}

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
