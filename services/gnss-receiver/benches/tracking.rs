//! Tracking-loop timing (a benchmark, not a test): one 1 ms correlation interval of 12
//! channels (correlators + discriminators + loops + NCOs + lock detectors), in one criterion
//! group (`tracking`), against the budget of 20 us per interval for 12 channels.
//!
//! - `step_1ms_12ch_unaided`: 12 GLONASS L3OC channels hot-started in unaided tracking
//!   (42 Hz), each on its own 50 g / 1 rad/s LOS sinusoid (phases spread over the channels),
//!   45 dB-Hz.
//! - `step_1ms_12ch_aided`: the same with exact aiding fed forward, 1 Hz loops (the aided
//!   path: feed-forward, longer windows).
//! - `correlate_1ms_12ch`: the correlator model alone (8 normals, E/P/L/noise), for the
//!   share of the random numbers.
//!
//! The true phases and the aiding of each channel are computed before each timed batch of
//! 1000 intervals (`iter_custom`), so the truth is not in the figures. After the criterion
//! report the bench prints the mean per interval over all timed iterations of this run.
//!
//! Run: `cargo bench -p gnss-receiver --bench tracking`.

use criterion::Criterion;
use gnss_receiver::gnss::C_MPS;
use gnss_receiver::sim::Signal;
use gnss_receiver::tracking::correlator::{CorrelatorModel, IntervalErrors};
use gnss_receiver::tracking::{
    AidingInput, AidingStatus, Channel, ChannelConfig, EpochInput, HotStart, LongPhase,
};
use std::cell::Cell;
use std::hint::black_box;
use std::time::{Duration, Instant};

const CHANNELS: usize = 12;
const T_S: f64 = 1e-3;
const BATCH: u64 = 1000;
const CN0_HZ: f64 = 31_623.0; // 45 dB-Hz

#[derive(Default)]
struct Tally {
    iters: Cell<u64>,
    time: Cell<Duration>,
}

impl Tally {
    fn add(&self, iters: u64, time: Duration) {
        self.iters.set(self.iters.get() + iters);
        self.time.set(self.time.get() + time);
    }
    fn mean_us(&self) -> Option<f64> {
        let n = self.iters.get();
        (n > 0).then(|| self.time.get().as_secs_f64() * 1e6 / n as f64)
    }
}

/// One channel's truth: a 50 g, 1 rad/s LOS sinusoid with phase `phi`.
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
    fn next(&mut self, aided: bool) -> EpochInput {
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
                status: if aided {
                    AidingStatus::Valid
                } else {
                    AidingStatus::Missing
                },
                range_rate_mps: m[1],
                range_accel_mps2: m[2],
                range_jerk_mps3: m[3],
                clock_drift_s_per_s: 0.0,
                clock_drift_valid: true,
            },
        }
    }
}

struct Bank {
    channels: Vec<Channel>,
    los: Vec<Los>,
    inputs: Vec<EpochInput>,
    aided: bool,
}

impl Bank {
    fn new(aided: bool) -> Self {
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
        let mut b = Bank {
            channels,
            los,
            inputs: Vec::with_capacity(BATCH as usize * CHANNELS),
            aided,
        };
        // Past the aiding's engagement and the detectors' first windows.
        for _ in 0..3 {
            b.prepare(BATCH);
            b.run();
        }
        let want = if aided { 1.0 } else { 42.0 };
        for ch in &b.channels {
            assert!(ch.state().tracking(), "bench setup: {:?}", ch.state());
        }
        b.prepare(1);
        for (i, ch) in b.channels.iter_mut().enumerate() {
            let o = ch.step(&b.inputs[i]);
            assert_eq!(o.pll_bw_hz, want, "bench setup: bandwidth");
        }
        b
    }

    fn prepare(&mut self, n: u64) {
        self.inputs.clear();
        for _ in 0..n {
            for l in &mut self.los {
                self.inputs.push(l.next(self.aided));
            }
        }
    }

    fn run(&mut self) {
        for epoch in self.inputs.chunks(CHANNELS) {
            for (ch, inp) in self.channels.iter_mut().zip(epoch) {
                black_box(ch.step(inp));
            }
        }
    }
}

fn timed(iters: u64, tally: &Tally, mut batch: impl FnMut(u64) -> Duration) -> Duration {
    let mut total = Duration::ZERO;
    let mut left = iters;
    while left > 0 {
        let n = left.min(BATCH);
        total += batch(n);
        left -= n;
    }
    tally.add(iters, total);
    total
}

fn main() {
    let (unaided, aided, corr) = (Tally::default(), Tally::default(), Tally::default());
    let mut c = Criterion::default().configure_from_args();
    {
        let mut g = c.benchmark_group("tracking");
        g.measurement_time(Duration::from_secs(3));
        g.warm_up_time(Duration::from_secs(1));
        for (name, is_aided, tally) in [
            ("step_1ms_12ch_unaided", false, &unaided),
            ("step_1ms_12ch_aided", true, &aided),
        ] {
            let mut bank = Bank::new(is_aided);
            g.bench_function(name, |b| {
                b.iter_custom(|iters| {
                    timed(iters, tally, |n| {
                        bank.prepare(n);
                        let start = Instant::now();
                        bank.run();
                        start.elapsed()
                    })
                })
            });
            for ch in &bank.channels {
                assert!(ch.state().tracking(), "{name}: a channel lost lock");
            }
        }
        let mut models: Vec<CorrelatorModel> = (0..CHANNELS)
            .map(|i| CorrelatorModel::new(1.0, T_S, 1, i as u32).expect("correlator"))
            .collect();
        let err = IntervalErrors {
            code_phase_error_chips: 0.01,
            carrier_phase_error_cyc: 0.02,
            doppler_error_hz: 1.0,
        };
        g.bench_function("correlate_1ms_12ch", |b| {
            b.iter_custom(|iters| {
                timed(iters, &corr, |n| {
                    let start = Instant::now();
                    for _ in 0..n {
                        for m in models.iter_mut() {
                            black_box(m.correlate(black_box(&err), CN0_HZ, 1.0));
                        }
                    }
                    start.elapsed()
                })
            })
        });
        g.finish();
    }
    c.final_summary();
    // `cargo test --benches` runs each benchmark once: no figures from that.
    if unaided.iters.get() < 1000 {
        return;
    }
    if let (Some(u), Some(a), Some(k)) = (unaided.mean_us(), aided.mean_us(), corr.mean_us()) {
        eprintln!(
            "mean per 1 ms interval, 12 channels (all timed iterations of this run): unaided \
             {u:.2} us, aided {a:.2} us, correlators alone {k:.2} us; budget 20 us: {:.0} % / \
             {:.0} %; one core at 1 kHz: {:.2} % / {:.2} %",
            100.0 * u / 20.0,
            100.0 * a / 20.0,
            u * 1e3 / 1e6 * 100.0,
            a * 1e3 / 1e6 * 100.0
        );
    }
}
