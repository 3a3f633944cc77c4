//! Measurement-receiver timing (a benchmark, not a test): the cost of one 1 ms observables
//! epoch with 12 tracked channels and of one 10 Hz PVT solve, side by side in one criterion
//! group (`receiver`).
//!
//! - `observe_1ms_12ch`: [`SimReceiver::observe`], the epoch that runs every 1 ms
//!   between PVT epochs. Time advances 1 ms per iteration on the paper-hd trajectory (50 g,
//!   50 g/s), so no iteration reuses a result; the once-a-second satellite re-selection is
//!   in the mean, amortised over the 1000 epochs of its second as in the receiver.
//! - `solve_epoch_signals_12sat`: the WLS position + Doppler velocity + RAIM solve alone, on
//!   the 12 measurements of one epoch built once as `pvt_at` builds them, warm-started from
//!   the previous fix as `pvt_at` is after its first epoch.
//!   `solve_epoch_signals_12sat_cold` is the same solve from the Earth's centre (the first
//!   epoch).
//! - `pvt_at_12sat`: [`SimReceiver::pvt_at`] whole (observables + solve + the
//!   `GnssPvt`), also stepped 1 ms per iteration so its observables cost is the same as above.
//!
//! The truth samples are computed before each timed batch (`iter_custom`), so the trajectory
//! evaluation is not in the figures. Receiver: the default configuration (GPS L1 C/A +
//! GLONASS-orbit L3OC, 10 deg mask, 12 channels, built-in 2012-10-31 broadcast ephemerides),
//! start epoch GPS week 1712, tow 259200 s, paper-hd start at 55.75 N 37.62 E; the setup
//! panics unless exactly 12 channels are tracked with a pseudorange.
//!
//! Budget: one core spends `(1000 t_observe + 10 t_solve) / 1 s` on the receiver model at
//! 1 kHz observables and 10 Hz PVT. After the criterion report the bench prints that
//! fraction from the mean time per iteration over all timed iterations of this run (warm-up
//! included; criterion's own estimates are in its report above it).
//!
//! - `observe_1ms_12ch_tracking_aided`: the same epoch with the tracking receiver (12
//!   channels of correlators, discriminators, loop filters, NCOs and lock detectors, the
//!   aiding's extrapolation and LOS projection, the common clock loop), aided at 1 Hz by
//!   truth aiding at 100 Hz; its ratio to the measurement-level epoch is printed.
//!
//! Run: `cargo bench -p gnss-receiver --bench receiver`.

use criterion::Criterion;
use gnss_receiver::gnss::spp::SatMeasurement;
use gnss_receiver::gnss::{
    C_MPS, EpochMeasurements, EpochSolution, GnssSystem, MeasSignal, solve_epoch_signals,
};
use gnss_receiver::receiver::{MeasurementObservables, Model, SimReceiver};
use gnss_receiver::sim::SignalsConfig;
use gnss_receiver::tracking::bank::TrackingObservables;
use navbox_protocol::Aiding;
use navbox_trajectory::{Trajectory, TrajectoryConfig, TrajectoryKind, TruthSample, build};
use std::cell::Cell;
use std::hint::black_box;
use std::time::{Duration, Instant};

const START_WEEK: u32 = 1712;
const START_TOW_S: f64 = 259_200.0;
const CHANNELS: usize = 12;
const STEP_NS: u64 = 1_000_000;
const SEED: u64 = 1;

/// Total timed iterations and time of one benchmark, for the budget summary.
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
    /// Mean time per iteration, s (None before any iteration).
    fn mean_s(&self) -> Option<f64> {
        let n = self.iters.get();
        (n > 0).then(|| self.time.get().as_secs_f64() / n as f64)
    }
}

/// A receiver stepped 1 ms per epoch along a trajectory.
struct Stepper<M> {
    rx: SimReceiver<M>,
    traj: Box<dyn Trajectory>,
    t_ns: u64,
    truths: Vec<(u64, TruthSample)>,
    /// The aiding each epoch sees (truth kinematics at 100 Hz), when aided.
    aiding: Vec<Option<Aiding>>,
    aided: bool,
}

/// Truth aiding valid at `t_ns` (the nav computer's message at its best).
fn truth_aiding(tr: &TruthSample, t_ns: u64) -> Aiding {
    gnss_receiver::aiding::aiding_from_truth(tr, t_ns)
}

impl Stepper<MeasurementObservables> {
    fn new() -> Self {
        Self::with(
            SimReceiver::measurement(&SignalsConfig::default(), SEED).expect("receiver"),
            false,
        )
    }
}

impl Stepper<TrackingObservables> {
    /// The tracking receiver (the loops), aided by the truth at 100 Hz after 2 s of
    /// unaided tracking (so the timed epochs are aided, 1 Hz, clock loop running).
    fn tracking() -> Self {
        let mut s = Self::with(
            SimReceiver::tracking(&SignalsConfig::default(), SEED).expect("receiver"),
            true,
        );
        s.prepare(2000);
        for k in 0..s.truths.len() {
            let (t, tr) = s.truths[k];
            s.rx.observe(t, &tr, START_WEEK, START_TOW_S, s.aiding[k].as_ref());
            if t.is_multiple_of(100_000_000) {
                s.rx.solve(t, START_WEEK, START_TOW_S);
            }
        }
        let bank = s.rx.model();
        let aided = bank
            .channels()
            .filter(|(_, o, _)| o.is_some_and(|o| o.aided))
            .count();
        assert_eq!(
            aided, CHANNELS,
            "bench setup: {aided} channels aided, want {CHANNELS}"
        );
        s
    }
}

impl<M: Model> Stepper<M> {
    fn with(rx: SimReceiver<M>, aided: bool) -> Self {
        assert_eq!(rx.signals().channels, CHANNELS);
        let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).expect("trajectory");
        let mut s = Stepper {
            rx,
            traj,
            t_ns: 0,
            truths: Vec::new(),
            aiding: Vec::new(),
            aided,
        };
        let tr = s.traj.truth(0.0);
        s.rx.observe(0, &tr, START_WEEK, START_TOW_S, None);
        // The loops have observables from their second interval on.
        s.rx.observe(STEP_NS, &s.traj.truth(1e-3), START_WEEK, START_TOW_S, None);
        s.t_ns = STEP_NS;
        let obs = s.rx.last_obs();
        let tracked = obs
            .channels
            .iter()
            .filter(|c| c.pseudorange_m.is_some())
            .count();
        assert!(
            obs.channels.len() == CHANNELS && tracked == CHANNELS,
            "bench setup: {} channels, {tracked} with a pseudorange; want exactly {CHANNELS}",
            obs.channels.len()
        );
        s
    }

    /// The truths of the next `n` epochs (outside the timed section).
    fn prepare(&mut self, n: u64) {
        self.truths.clear();
        self.aiding.clear();
        for _ in 0..n {
            self.t_ns += STEP_NS;
            let t = self.t_ns;
            self.truths.push((t, self.traj.truth(t as f64 * 1e-9)));
            // The latest 100 Hz message at least 1 ms old (the declared link latency).
            let t_a = (t - STEP_NS) / 10_000_000 * 10_000_000;
            self.aiding.push(
                self.aided
                    .then(|| truth_aiding(&self.traj.truth(t_a as f64 * 1e-9), t_a)),
            );
        }
    }
}

/// The SPP inputs of one epoch, as `SimReceiver::pvt_at` builds them.
fn solve_inputs<M: Model>(rx: &SimReceiver<M>) -> (EpochMeasurements, Vec<MeasSignal>) {
    let obs = rx.last_obs();
    let mut meas = EpochMeasurements {
        t_rx: obs.t_rx.expect("t_rx"),
        sats: Vec::new(),
    };
    let mut signals = Vec::new();
    for ch in &obs.channels {
        let Some(pr) = ch.pseudorange_m else { continue };
        meas.sats.push(SatMeasurement {
            sat: ch.sat,
            pseudorange_m: pr,
            doppler_hz: ch.doppler_hz,
        });
        signals.push(MeasSignal {
            carrier_hz: Some(ch.carrier_hz),
            code_sigma_m: Some(ch.code_sigma_m),
            doppler_sigma_mps: Some(ch.doppler_sigma_hz * C_MPS / ch.carrier_hz),
        });
    }
    (meas, signals)
}

fn check_solution(sol: &EpochSolution, what: &str) {
    assert!(
        sol.has_fix() && sol.vel_ecef_mps.is_some(),
        "{what}: no 3-D fix with velocity"
    );
    assert_eq!(sol.sats_used.len(), CHANNELS, "{what}: satellites used");
}

fn receiver_benches(
    c: &mut Criterion,
    observe: &Tally,
    solve: &Tally,
    pvt: &Tally,
    tracking: &Tally,
) {
    let mut g = c.benchmark_group("receiver");
    g.measurement_time(Duration::from_secs(3));
    g.warm_up_time(Duration::from_secs(1));

    // 1. One 1 ms observables epoch, 12 channels.
    let mut s = Stepper::new();
    g.bench_function("observe_1ms_12ch", |b| {
        b.iter_custom(|iters| {
            s.prepare(iters);
            let start = Instant::now();
            for (t, tr) in &s.truths {
                let o = s.rx.observe(*t, tr, START_WEEK, START_TOW_S, None);
                black_box(o.channels.len());
            }
            let el = start.elapsed();
            observe.add(iters, el);
            el
        })
    });
    drop(s);

    // 1b. The same epoch with the tracking receiver: 12 channels of correlators, loops,
    // lock detectors, the aiding's extrapolation and LOS projection, the clock loop.
    let mut s = Stepper::tracking();
    g.bench_function("observe_1ms_12ch_tracking_aided", |b| {
        b.iter_custom(|iters| {
            s.prepare(iters);
            let start = Instant::now();
            for (k, (t, tr)) in s.truths.iter().enumerate() {
                let o =
                    s.rx.observe(*t, tr, START_WEEK, START_TOW_S, s.aiding[k].as_ref());
                black_box(o.channels.len());
            }
            let el = start.elapsed();
            tracking.add(iters, el);
            el
        })
    });
    drop(s);

    // 2. The 10 Hz solve alone, on one epoch's 12 measurements.
    let mut s = Stepper::new();
    // A few PVT epochs first, so the warm start is the receiver's steady state.
    for _ in 0..5 {
        s.prepare(100);
        let (t, tr) = *s.truths.last().expect("truth");
        s.rx.pvt_at(t, &tr, START_WEEK, START_TOW_S, None);
    }
    let x_prev = s.rx.last_solution().expect("solution").pos_ecef_m;
    s.prepare(100);
    let (t, tr) = *s.truths.last().expect("truth");
    s.rx.observe(t, &tr, START_WEEK, START_TOW_S, None);
    let (meas, signals) = solve_inputs(&s.rx);
    assert_eq!(meas.sats.len(), CHANNELS, "solve inputs");
    let (nav, opts) = (s.rx.nav(), s.rx.spp_options());
    let warm = solve_epoch_signals(nav, &meas, &signals, opts, Some(x_prev));
    check_solution(&warm, "warm solve");
    let cold = solve_epoch_signals(nav, &meas, &signals, opts, None);
    check_solution(&cold, "cold solve");
    let n_glo = meas
        .sats
        .iter()
        .filter(|m| m.sat.system == GnssSystem::Glonass)
        .count();
    eprintln!(
        "solve inputs: {} satellites ({} GPS, {n_glo} GLONASS), {} used; iterations warm {} / \
         cold {}; RAIM available {}",
        meas.sats.len(),
        meas.sats.len() - n_glo,
        warm.sats_used.len(),
        warm.iterations,
        cold.iterations,
        warm.raim.available
    );
    g.bench_function("solve_epoch_signals_12sat", |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                let sol = solve_epoch_signals(
                    black_box(nav),
                    black_box(&meas),
                    black_box(&signals),
                    opts,
                    black_box(Some(x_prev)),
                );
                black_box(sol);
            }
            let el = start.elapsed();
            solve.add(iters, el);
            el
        })
    });
    g.bench_function("solve_epoch_signals_12sat_cold", |b| {
        b.iter(|| {
            solve_epoch_signals(
                black_box(nav),
                black_box(&meas),
                black_box(&signals),
                opts,
                black_box(None),
            )
        })
    });

    // 3. pvt_at whole, stepped 1 ms.
    g.bench_function("pvt_at_12sat", |b| {
        b.iter_custom(|iters| {
            s.prepare(iters);
            let start = Instant::now();
            for (t, tr) in &s.truths {
                let p = s.rx.pvt_at(*t, tr, START_WEEK, START_TOW_S, None);
                black_box(p);
            }
            let el = start.elapsed();
            pvt.add(iters, el);
            el
        })
    });
    g.finish();
    let last = s.rx.last_solution().expect("solution");
    assert_eq!(last.sats_used.len(), CHANNELS, "pvt_at: satellites used");
}

fn main() {
    let (observe, solve, pvt, tracking) = (
        Tally::default(),
        Tally::default(),
        Tally::default(),
        Tally::default(),
    );
    let mut c = Criterion::default().configure_from_args();
    receiver_benches(&mut c, &observe, &solve, &pvt, &tracking);
    c.final_summary();
    // `cargo test --benches` runs each benchmark once: no figures from that.
    if observe.iters.get() < 1000 {
        return;
    }
    if let (Some(to), Some(ts), Some(tp)) = (observe.mean_s(), solve.mean_s(), pvt.mean_s()) {
        let us = |s: f64| s * 1e6;
        let share = 1000.0 * to + 10.0 * ts;
        let share_pvt = 990.0 * to + 10.0 * tp;
        eprintln!(
            "mean per call (all timed iterations of this run): observe {:.2} us ({} calls), \
             solve {:.2} us ({} calls), pvt_at {:.2} us ({} calls)",
            us(to),
            observe.iters.get(),
            us(ts),
            solve.iters.get(),
            us(tp),
            pvt.iters.get()
        );
        eprintln!(
            "one-core budget: 1000 observe/s + 10 solve/s = {:.2} % of a core; \
             990 observe/s + 10 pvt_at/s = {:.2} %",
            share * 100.0,
            share_pvt * 100.0
        );
        if let Some(tt) = tracking.mean_s() {
            eprintln!(
                "tracking receiver (loops, aided): {:.2} us per 1 ms epoch of 12 channels \
                 (budget 20 us), {:.1}x the measurement-level epoch; 1000 epochs/s + 10 \
                 solves/s = {:.2} % of a core",
                us(tt),
                tt / to,
                (1000.0 * tt + 10.0 * ts) * 100.0
            );
        }
    }
}
