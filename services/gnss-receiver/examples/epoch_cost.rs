//! A fixed amount of receiver work, for instruction counts (not a benchmark: no timing).
//! Under `valgrind --tool=callgrind` the counts are deterministic, where the benches'
//! wall-clock figures move with the machine's load.
//!
//! - `epoch_cost bank N`: N aided 1 ms intervals of the 12 GLONASS L3OC channels of the
//!   `tracking` bench's `step_1ms_12ch_aided` (same setup: 50 g / 1 rad/s LOS sinusoids,
//!   45 dB-Hz, hot start, 3000 intervals to engage the aiding first).
//! - `epoch_cost receiver N`: N aided 1 ms epochs of the tracking receiver of the `receiver`
//!   bench's `observe_1ms_12ch_tracking_aided` (paper-hd, truth aiding at 100 Hz, 2 s of
//!   setup).
//! - `epoch_cost receiver-loop N`: the same epochs as the closed loop steps them
//!   (`SimReceiver::advance` between the 10 Hz PVT epochs, whose solve reads the
//!   observables); before `advance` existed this was `observe` every epoch, i.e. `receiver`.
//!
//! Run: `cargo build --release -p gnss-receiver --example epoch_cost`, then
//! `valgrind --tool=callgrind --toggle-collect='*epoch_cost*timed*' target/release/examples/epoch_cost bank 10000`
//! and divide the collected Ir by N.

use gnss_receiver::gnss::C_MPS;
use gnss_receiver::receiver::SimReceiver;
use gnss_receiver::sim::{Signal, SignalsConfig};
use gnss_receiver::tracking::bank::TrackingObservables;
use gnss_receiver::tracking::{
    AidingInput, AidingStatus, Channel, ChannelConfig, EpochInput, HotStart, LongPhase,
};
use navbox_trajectory::{TrajectoryConfig, TrajectoryKind, build};
use std::hint::black_box;

const CHANNELS: usize = 12;
const T_S: f64 = 1e-3;
const CN0_HZ: f64 = 31_623.0;

struct Los {
    phi: f64,
    lambda_m: f64,
    chip_m: f64,
    k: u64,
}

impl Los {
    fn motion(&self, t: f64) -> [f64; 4] {
        let a = 50.0 * 9.80665;
        let (s, c) = (t + self.phi).sin_cos();
        [a * s, a * c, -a * s, -a * c]
    }
    fn phases(&self, k: u64) -> (LongPhase, LongPhase) {
        let r = self.motion(k as f64 * T_S)[0];
        (
            LongPhase::new(k as i64 * 10_230, 0.0).plus(-r / self.chip_m),
            LongPhase::ZERO.plus(-r / self.lambda_m),
        )
    }
    fn next(&mut self) -> EpochInput {
        let (c0, p0) = self.phases(self.k);
        let (c1, p1) = self.phases(self.k + 1);
        let m = self.motion((self.k as f64 + 0.5) * T_S);
        self.k += 1;
        EpochInput {
            code_phase_start_chips: c0,
            code_phase_end_chips: c1,
            carrier_phase_start_cyc: p0,
            carrier_phase_end_cyc: p1,
            cn0_eff_hz: CN0_HZ,
            noise_floor_ratio: 1.0,
            aiding: AidingInput {
                status: AidingStatus::Valid,
                range_rate_mps: m[1],
                range_accel_mps2: m[2],
                range_jerk_mps3: m[3],
                clock_drift_s_per_s: 0.0,
                clock_drift_valid: true,
            },
        }
    }
}

#[inline(never)]
fn timed_bank(channels: &mut [Channel], inputs: &[EpochInput]) {
    for epoch in inputs.chunks(CHANNELS) {
        for (ch, inp) in channels.iter_mut().zip(epoch) {
            black_box(ch.step(inp));
        }
    }
}

fn bank(n: usize) {
    let signal = Signal::GloL3Oc;
    let p = signal.params();
    let cfg = ChannelConfig::default();
    let mut channels = Vec::new();
    let mut los = Vec::new();
    for i in 0..CHANNELS {
        let l = Los {
            phi: i as f64 * 0.5,
            lambda_m: C_MPS / p.carrier_hz,
            chip_m: C_MPS / p.chip_rate_cps,
            k: 0,
        };
        let (code, carrier) = l.phases(0);
        let m = l.motion(0.0);
        let mut ch = Channel::new(&cfg, signal, 1, i as u32, 0.0).expect("channel");
        ch.start_tracking(&HotStart {
            code_phase_chips: code,
            carrier_phase_cyc: carrier,
            carrier_doppler_hz: -m[1] / l.lambda_m,
            carrier_doppler_rate_hz_per_s: -m[2] / l.lambda_m,
            cn0_hz: CN0_HZ,
            noise_floor_ratio: 1.0,
        });
        channels.push(ch);
        los.push(l);
    }
    let mut inputs = |n: usize| -> Vec<EpochInput> {
        let mut v = Vec::with_capacity(n * CHANNELS);
        for _ in 0..n {
            for l in &mut los {
                v.push(l.next());
            }
        }
        v
    };
    let setup = inputs(3000);
    for epoch in setup.chunks(CHANNELS) {
        for (ch, inp) in channels.iter_mut().zip(epoch) {
            ch.step(inp);
        }
    }
    let timed = inputs(n);
    timed_bank(&mut channels, &timed);
    let mut sum = 0.0;
    for ch in &channels {
        assert!(ch.state().tracking(), "a channel lost lock");
    }
    for (ch, inp) in channels.iter_mut().zip(&timed[timed.len() - CHANNELS..]) {
        let o = ch.step(inp);
        assert!(o.aided, "not aided");
        sum += o.carrier_phase_cyc.minus(LongPhase::ZERO);
    }
    println!("bank: {n} aided intervals of {CHANNELS} channels; check {sum:.9e}");
}

type Epoch = (u64, navbox_trajectory::TruthSample, navbox_protocol::Aiding);

#[inline(never)]
fn timed_receiver(rx: &mut SimReceiver<TrackingObservables>, epochs: &[Epoch], closed_loop: bool) {
    for (t, tr, a) in epochs {
        if closed_loop {
            rx.advance(*t, tr, 1712, 259_200.0, Some(a));
        } else {
            let o = rx.observe(*t, tr, 1712, 259_200.0, Some(a));
            black_box(o.channels.len());
        }
        if t.is_multiple_of(100_000_000) {
            black_box(rx.solve(*t, 1712, 259_200.0));
        }
    }
}

fn receiver(n: usize, closed_loop: bool) {
    let mut rx = SimReceiver::tracking(&SignalsConfig::default(), 1).expect("receiver");
    let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).expect("trajectory");
    let epochs = |from: u64, n: usize| -> Vec<Epoch> {
        (0..n as u64)
            .map(|k| {
                let t = (from + k) * 1_000_000;
                let t_a = t.saturating_sub(1_000_000) / 10_000_000 * 10_000_000;
                let a =
                    gnss_receiver::aiding::aiding_from_truth(&traj.truth(t_a as f64 * 1e-9), t_a);
                (t, traj.truth(t as f64 * 1e-9), a)
            })
            .collect()
    };
    let tr = traj.truth(0.0);
    rx.observe(0, &tr, 1712, 259_200.0, None);
    for (t, tr, a) in epochs(1, 2000) {
        rx.observe(t, &tr, 1712, 259_200.0, Some(&a));
        if t.is_multiple_of(100_000_000) {
            rx.solve(t, 1712, 259_200.0);
        }
    }
    let timed = epochs(2001, n);
    timed_receiver(&mut rx, &timed, closed_loop);
    let obs = rx.last_obs();
    let sum: f64 = obs.channels.iter().filter_map(|c| c.pseudorange_m).sum();
    println!(
        "receiver: {n} aided epochs, {} channels; check {sum:.9e}",
        obs.channels.len()
    );
}

fn main() {
    let mut args = std::env::args().skip(1);
    let what = args.next().unwrap_or_else(|| "bank".into());
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(10_000);
    match what.as_str() {
        "bank" => bank(n),
        "receiver" => receiver(n, false),
        "receiver-loop" => receiver(n, true),
        w => panic!("unknown {w}: bank, receiver or receiver-loop"),
    }
}
