//! The receiver clock estimated once for all channels (tracking oracle trap 1).
//!
//! The receiver's oscillator is one process common to every channel, and it is not in the
//! INS aiding: left in a 1 Hz aided loop's residual, a TCXO alone is ~70 deg rms at L3.
//! Every aided channel's carrier discriminator measures the same clock error (in metres of
//! range, whatever its wavelength) plus its own thermal noise and its own residual of the
//! aiding. So the bank combines them, weighted by their noise, into one measurement of the
//! common error `z = sum w_i y_i / sum w_i` (`y_i = lambda_i e_i`, `w_i = 1 / var(y_i)`,
//! variance `R = 1 / sum w_i` per interval: N channels at one C/N0 give N times one
//! channel's SNR), and estimates the clock from it.
//!
//! ## The estimator ([`ClockAiding::Common`], the default)
//! A Kalman filter of the clock's phase and rate, in metres: `c'' = w_f`, `c' = f + w_p`,
//! with the oscillator's power-law coefficients (the receiver knows its own oscillator from
//! its datasheet): random-walk FM `q_f = c^2 2 pi^2 h_-2` (m^2/s^3), white FM
//! `q_p = c^2 h0 / 2` (m^2/s), flicker FM split between the two at the filter's own time
//! constant `tau` (its Allan variance `2 ln2 h_-1` matched half by white FM,
//! `h0' = 2 ln2 h_-1 tau`, half by random-walk FM, `h_-2' = 3 ln2 h_-1 / (2 pi^2 tau)`: a
//! two-state model cannot hold a 1/f process, and the filter's time scale is where it
//! matters). Its states are the phase error of the NCOs' clock part and the clock rate; each
//! interval it predicts, takes the common measurement (`h = [1, 0]`), and steers the NCOs'
//! clock rate for the next interval to take out the estimated phase error (`u = f + e / T`,
//! the drift fed forward `-u / c`). Its gain follows the number of channels and their C/N0
//! through `R` (the steady-state bandwidth, from the closed-form Riccati solution
//! `p12 = sqrt(q_f R_c)`, `p11 = sqrt(R_c (2 p12 + q_p))`, `R_c = R T`, is
//! `omega_n = (q_f / R_c)^(1/4)`: 7 rad/s for a TCXO on 12 channels at 6.9 dB-Hz, 64 rad/s
//! at 45 dB-Hz; none at all for an ideal oscillator). It starts from a PVT's clock-drift
//! solution with that solution's variance, and takes later solutions as measurements of the
//! rate while no channel contributes; an ideal oscillator's filter then converges on the
//! seed's error and stops (a fixed-gain design never stops, or never starts).
//!
//! The channels' own loops run in parallel on their full discriminator (as with the old
//! fixed loop): the common mode sees both (the channel loop adds its 1 Hz), the
//! differential mode only the channel's loop. A fixed-gain loop in parallel with another is
//! still a stable loop; the filter's model ignores the channels' share of the common mode,
//! which costs it a little optimality (the 1 Hz loops add ~20 % to the common mode's noise)
//! and buys a common mode tracked at 1 Hz or more even when the oscillator is so good that
//! the filter itself barely moves (an INS error common to all lines of sight).
//!
//! Against the previous design (a fixed 5 Hz 3rd-order loop, kept as [`ClockAiding::Loop`])
//! the filter is the optimal 2nd-order loop for random-walk FM (the 3rd order is not:
//! ~25 % more phase error at its own best bandwidth), its bandwidth follows the channels
//! (5 Hz is right only for 12 channels at the aided floor with S = 11), and with a good
//! oscillator it adds no noise at all (the fixed loop added 5/12 of a 1 Hz loop's thermal
//! noise whatever the oscillator: 1.5 dB of the aided J/S limit).
//!
//! ## Robustness
//! - **Lost and few channels:** only aided, tracking channels whose NCO carries the estimate
//!   contribute; `R` follows them, so the filter narrows as they go and coasts (frequency
//!   held) with none. With one channel it is that channel's optimal clock loop. It stays
//!   valid while it coasts for less than [`MAX_COAST_S`].
//! - **A jammed subset:** a jammed channel's weight falls with its C/N0 (its meter's estimate,
//!   AGC-referenced), so four channels at 5 dB-Hz beside eight at 45 dB-Hz move the
//!   estimate by 1e-4 of their error; and they get the clean channels' clock in return.
//! - **An outlier channel** (a slip, a bad line of sight): a channel whose mean residual
//!   against the common measurement over a 100 ms block exceeds [`OUTLIER_SIGMAS`] of its
//!   noise is left out of the common measurement for [`OUTLIER_HOLD_S`].
//! - **A clock jump** (a phase or frequency step of the oscillator, common to all channels):
//!   a CUSUM of the common measurement's 20 ms means in units of their expected spread
//!   ([`JUMP_CUSUM_K`], [`JUMP_CUSUM_H`]) opens the rate's covariance by
//!   [`JUMP_RATE_SIGMA`], so the filter pulls in at once; counted in
//!   [`ClockEstimator::jumps`].

use super::loop_filter::{CarrierLoopFilter, LoopOrder};
use crate::gnss::C_MPS;
pub use crate::sim::clock::PowerLaw;
use serde::{Deserialize, Serialize};
use std::f64::consts::{LN_2, PI};

/// Where the aided NCO's receiver-clock drift comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClockAiding {
    /// The clock estimated once for all channels by a Kalman filter of the oscillator's
    /// model on the aided channels' combined discriminators (default).
    #[default]
    Common,
    /// The previous design, for comparison: a fixed-bandwidth 3rd-order loop
    /// (`clock_loop_bw_hz`) on the C/N0-weighted mean discriminator.
    Loop,
    /// None: every aided channel tracks the oscillator itself, at
    /// `pll.aided_without_clock_bw_hz`.
    None,
}

/// Longest coast (no contributing channel) before the estimate is no longer used, s.
pub const MAX_COAST_S: f64 = 1.0;
/// A channel off the common measurement by this many sigmas over a block is left out.
pub const OUTLIER_SIGMAS: f64 = 6.0;
/// Intervals per outlier block (100 ms).
pub const OUTLIER_BLOCK: u32 = 100;
/// How long an outlier channel stays out, s.
pub const OUTLIER_HOLD_S: f64 = 1.0;
/// The jump test's CUSUM allowance and threshold, in sigmas of a 20 ms block mean: a false
/// alarm every ~10^6 blocks (~6 h) on noise; a jump that holds the mean at 3 sigma (the
/// bounded discriminator's most at the aided floor) is seen in 4 blocks.
pub const JUMP_CUSUM_K: f64 = 1.5;
/// See [`JUMP_CUSUM_K`].
pub const JUMP_CUSUM_H: f64 = 6.0;
/// Intervals per jump-test block (20 ms).
pub const JUMP_BLOCK: u32 = 20;
/// A detected jump opens the rate's covariance by this much (1-sigma, s/s).
pub const JUMP_RATE_SIGMA: f64 = 1e-8;
/// The phase uncertainty at a seed, m (the NCOs' clock part starts where the channels'
/// loops left it: the seed is a frequency).
pub const SEED_PHASE_SIGMA_M: f64 = 0.01;
/// A PVT's clock-drift sigma when the solver gives none, s/s.
pub const DEFAULT_PVT_DRIFT_SIGMA: f64 = 1e-9;
/// Largest phase gain per interval of the filter as a loop.
pub const MAX_PHASE_GAIN: f64 = 0.5;

/// The common clock estimate (see the module doc).
#[derive(Debug, Clone)]
pub struct ClockEstimator {
    mode: ClockAiding,
    t_s: f64,
    /// Process noises of the model: random-walk FM on the frequency (m^2/s^3), white FM on
    /// the phase (m^2/s), and the flicker FM's Allan variance times c^2 (m^2/s^2).
    q_f: f64,
    q_p: f64,
    flicker_m2ps2: f64,
    /// Frequency estimate and the rate fed for the next interval, m/s (Doppler sign:
    /// `-c x drift`).
    freq_mps: f64,
    out_mps: f64,
    /// The fixed loop of [`ClockAiding::Loop`].
    fixed: CarrierLoopFilter,
    drift_s_per_s: f64,
    seeded: bool,
    coast_intervals: u64,
    contributors: usize,
    /// The filter's covariance of (phase error of the NCOs' clock part, m; clock rate, m/s).
    p_ee: f64,
    p_ef: f64,
    p_ff: f64,
    /// The last interval's measurement variance, m^2 (for the flicker split while coasting).
    last_r_m2: f64,
    /// Jump test: the block's sum of the measurement, of its variance, intervals, and the
    /// blocks in a row beyond the threshold.
    jump_sum: f64,
    jump_var: f64,
    jump_n: u32,
    cusum_pos: f64,
    cusum_neg: f64,
    jumps: u64,
}

impl ClockEstimator {
    /// An estimator of `mode` for intervals of `t_s`, with the receiver's model of its
    /// oscillator (its datasheet's power-law coefficients, the one-sided PSD of the
    /// fractional frequency `S_y(f) = h0 + h_-1 / f + h_-2 / f^2`); `loop_bw_hz` is the fixed
    /// loop's bandwidth ([`ClockAiding::Loop`]).
    pub fn new(mode: ClockAiding, model: PowerLaw, t_s: f64, loop_bw_hz: f64) -> Self {
        let c2 = C_MPS * C_MPS;
        ClockEstimator {
            mode,
            t_s,
            q_f: c2 * 2.0 * PI * PI * model.h_minus2_per_s.max(0.0),
            q_p: c2 * 0.5 * model.h0_s.max(0.0),
            flicker_m2ps2: c2 * 2.0 * LN_2 * model.h_minus1.max(0.0),
            freq_mps: 0.0,
            out_mps: 0.0,
            fixed: CarrierLoopFilter::new(LoopOrder::Third, t_s, loop_bw_hz, 0.0, 0.0),
            drift_s_per_s: 0.0,
            seeded: false,
            coast_intervals: 0,
            contributors: 0,
            p_ee: 0.0,
            p_ef: 0.0,
            p_ff: 0.0,
            last_r_m2: 1.0,
            jump_sum: 0.0,
            jump_var: 0.0,
            jump_n: 0,
            cusum_pos: 0.0,
            cusum_neg: 0.0,
            jumps: 0,
        }
    }

    /// The mode.
    pub fn mode(&self) -> ClockAiding {
        self.mode
    }

    /// Starts the estimate at a drift (s/s) of variance `drift_var_s2ps2` (a PVT's clock-
    /// drift solution); later solutions while no channel contributes are measurements of
    /// the frequency ([`ClockEstimator::pvt_drift`]).
    pub fn seed(&mut self, drift_s_per_s: f64, drift_var_s2ps2: f64) {
        if self.mode == ClockAiding::None || !drift_s_per_s.is_finite() {
            return;
        }
        let u = -C_MPS * drift_s_per_s;
        self.freq_mps = u;
        self.out_mps = u;
        self.fixed.reset(u, 0.0);
        self.drift_s_per_s = drift_s_per_s;
        self.p_ee = SEED_PHASE_SIGMA_M * SEED_PHASE_SIGMA_M;
        self.p_ef = 0.0;
        self.p_ff = C_MPS * C_MPS * drift_var_s2ps2.max(0.0);
        self.seeded = true;
        self.coast_intervals = 0;
        self.cusum_pos = 0.0;
        self.cusum_neg = 0.0;
        self.jump_n = 0;
        self.jump_sum = 0.0;
        self.jump_var = 0.0;
    }

    /// A PVT's clock-drift solution (s/s, variance s^2/s^2): seeds the estimate, or, while
    /// no channel contributes, updates its frequency as a measurement. While channels
    /// contribute it is not used: it is measured on the same discriminators (the aided
    /// Doppler is the NCO plus the discriminator's rate), so it would count them twice.
    pub fn pvt_drift(&mut self, drift_s_per_s: f64, drift_var_s2ps2: f64) {
        if self.mode == ClockAiding::None || !drift_s_per_s.is_finite() {
            return;
        }
        let var = if drift_var_s2ps2.is_finite() && drift_var_s2ps2 > 0.0 {
            drift_var_s2ps2
        } else {
            DEFAULT_PVT_DRIFT_SIGMA * DEFAULT_PVT_DRIFT_SIGMA
        };
        if !self.valid() || self.mode == ClockAiding::Loop {
            if self.contributors == 0 {
                self.seed(drift_s_per_s, var);
            }
            return;
        }
        if self.contributors > 0 {
            return;
        }
        // Frequency measurement: h = [0, 1].
        let z = -C_MPS * drift_s_per_s;
        let r = C_MPS * C_MPS * var;
        let s = self.p_ff + r;
        let (ke, kf) = (self.p_ef / s, self.p_ff / s);
        let inn = z - self.freq_mps;
        self.freq_mps += kf * inn;
        let e = ke * inn;
        let (pee, pef, pff) = (self.p_ee, self.p_ef, self.p_ff);
        self.p_ee = pee - ke * pef;
        self.p_ef = pef - ke * pff;
        self.p_ff = pff - kf * pff;
        // The phase estimate moves by `e`: the NCOs take it over the next interval.
        self.out_mps = self.freq_mps + e / self.t_s;
        self.drift_s_per_s = -self.out_mps / C_MPS;
    }

    /// The estimate is fed to the aided NCOs: seeded, and not coasting for longer than
    /// [`MAX_COAST_S`].
    pub fn valid(&self) -> bool {
        self.mode != ClockAiding::None
            && self.seeded
            && (self.coast_intervals as f64 * self.t_s) <= MAX_COAST_S
    }

    /// Channels that fed the last update.
    pub fn contributors(&self) -> usize {
        self.contributors
    }

    /// The drift fed forward for the next interval, s/s.
    pub fn drift_s_per_s(&self) -> f64 {
        self.drift_s_per_s
    }

    /// The filter's phase error variance after the last update, m^2 (the common error every
    /// aided channel carries; 0 for the fixed loop).
    pub fn phase_error_var_m2(&self) -> f64 {
        self.p_ee
    }

    /// Clock jumps detected.
    pub fn jumps(&self) -> u64 {
        self.jumps
    }

    /// The filter's clock-rate variance, (m/s)^2.
    pub fn rate_var_m2ps2(&self) -> f64 {
        self.p_ff
    }

    /// Steady-state gains `(k1, k2)` (1/s, 1/s^2) and phase variance (m^2) for measurement
    /// variance `r_m2` per interval (the continuous-time Riccati solution; flicker split at
    /// its own time constant): what the filter converges to with a steady measurement, and
    /// the rule-level prediction of its cost.
    pub fn steady_state(&self, r_m2: f64) -> (f64, f64, f64) {
        let rc = (r_m2 * self.t_s).max(1e-30);
        let solve = |q_f: f64, q_p: f64| {
            let p12 = (q_f * rc).sqrt();
            let p11 = (rc * (2.0 * p12 + q_p)).sqrt();
            (p11, p12)
        };
        let (mut q_f, mut q_p) = (self.q_f, self.q_p);
        if self.flicker_m2ps2 > 0.0 {
            let (_, p12) = solve(q_f, q_p);
            let k2 = p12 / rc;
            let tau = if k2 > 0.0 { 1.0 / k2.sqrt() } else { 1.0 };
            // Half the flicker's Allan variance (times c^2) as white FM at tau: Allan
            // variance c^2 h0' / (2 tau) = half, q_p' = c^2 h0' / 2 = half tau; half as
            // random-walk FM: c^2 (2 pi^2 / 3) h_-2' tau = half, q_f' = 3 half / tau.
            let half = 0.5 * self.flicker_m2ps2;
            q_p += half * tau;
            q_f += 3.0 * half / tau;
        }
        let (p11, p12) = solve(q_f, q_p);
        (p11 / rc, p12 / rc, p11)
    }

    /// The model's process noises `(q_f, q_p)` at measurement variance `r_m2`, with the
    /// flicker FM split at the steady-state filter's time constant (module doc).
    fn process_noise(&self, r_m2: f64) -> (f64, f64) {
        let (mut q_f, mut q_p) = (self.q_f, self.q_p);
        if self.flicker_m2ps2 > 0.0 {
            let rc = (r_m2 * self.t_s).max(1e-30);
            let p12 = (self.q_f * rc).sqrt();
            let k2 = p12 / rc;
            let tau = if k2 > 0.0 { 1.0 / k2.sqrt() } else { 1.0 };
            let half = 0.5 * self.flicker_m2ps2;
            q_p += half * tau;
            q_f += 3.0 * half / tau;
        }
        (q_f, q_p)
    }

    /// The covariance over one interval (the control keeps the phase estimate at zero).
    fn predict(&mut self, r_m2: f64) {
        let t = self.t_s;
        let (q_f, q_p) = self.process_noise(r_m2);
        let (pee, pef, pff) = (self.p_ee, self.p_ef, self.p_ff);
        self.p_ee = pee + 2.0 * t * pef + t * t * pff + q_p * t + q_f * t * t * t / 3.0;
        self.p_ef = pef + t * pff + 0.5 * q_f * t * t;
        self.p_ff = pff + q_f * t;
    }

    /// One interval with the common measurement `(z_m, r_m2)` (the weighted mean
    /// discriminator of `contributors` channels in metres, Doppler sign, and its variance),
    /// or none (coasting: the frequency held).
    pub fn update(&mut self, measurement: Option<(f64, f64)>, contributors: usize) {
        self.contributors = contributors;
        if self.mode == ClockAiding::Common && self.seeded {
            let r = measurement.map_or(self.last_r_m2, |m| m.1);
            self.predict(r);
        }
        let Some((z, r)) = measurement.filter(|(z, r)| z.is_finite() && *r > 0.0) else {
            self.coast_intervals += 1;
            self.out_mps = match self.mode {
                ClockAiding::Loop => self.fixed.freq_hz(),
                _ => self.freq_mps,
            };
            self.drift_s_per_s = -self.out_mps / C_MPS;
            return;
        };
        self.last_r_m2 = r;
        self.coast_intervals = 0;
        match self.mode {
            ClockAiding::None => {}
            ClockAiding::Loop => {
                self.out_mps = self.fixed.update(z, 0.0);
            }
            ClockAiding::Common => {
                // Phase measurement, h = [1, 0]; the gain clamped where a measurement
                // variance that is too small would make the loop ring (module doc).
                let s = self.p_ee + r;
                let mut ke = self.p_ee / s;
                let mut kf = self.p_ef / s;
                if ke > MAX_PHASE_GAIN {
                    kf *= MAX_PHASE_GAIN / ke;
                    ke = MAX_PHASE_GAIN;
                }
                let e = ke * z;
                self.freq_mps += kf * z;
                // Joseph form (the gain may be the clamped one).
                let (pee, pef, pff) = (self.p_ee, self.p_ef, self.p_ff);
                let a = 1.0 - ke;
                self.p_ee = a * a * pee + ke * ke * r;
                self.p_ef = a * (pef - kf * pee) + ke * kf * r;
                self.p_ff = pff - 2.0 * kf * pef + kf * kf * (pee + r);
                // Deadbeat: the NCOs take the phase correction over the next interval.
                self.out_mps = self.freq_mps + e / self.t_s;
                let p11 = self.p_ee;
                self.jump_test(z, r, p11);
            }
        }
        self.drift_s_per_s = -self.out_mps / C_MPS;
    }

    fn jump_test(&mut self, z: f64, r: f64, p11: f64) {
        self.jump_sum += z;
        self.jump_var += r;
        self.jump_n += 1;
        if self.jump_n < JUMP_BLOCK {
            return;
        }
        let n = f64::from(self.jump_n);
        let mean = self.jump_sum / n;
        let sigma = (self.jump_var / (n * n) + p11).sqrt();
        self.jump_sum = 0.0;
        self.jump_var = 0.0;
        self.jump_n = 0;
        // Two one-sided CUSUMs of the normalised block means: the coherent discriminator is
        // bounded (|sin| <= 1, lambda / 2 pi in metres), so at the aided floor a block mean
        // can reach only ~3 sigma however large the jump; a run of them adds up.
        let x = mean / sigma.max(1e-12);
        self.cusum_pos = (self.cusum_pos + x - JUMP_CUSUM_K).max(0.0);
        self.cusum_neg = (self.cusum_neg - x - JUMP_CUSUM_K).max(0.0);
        if self.cusum_pos > JUMP_CUSUM_H || self.cusum_neg > JUMP_CUSUM_H {
            self.cusum_pos = 0.0;
            self.cusum_neg = 0.0;
            self.jumps += 1;
            // The rate is no longer known: open its covariance (a jump of up to
            // JUMP_RATE_SIGMA), so the filter pulls in at once.
            self.p_ff += (C_MPS * JUMP_RATE_SIGMA).powi(2);
        }
    }
}

/// Per-channel outlier screening of the common measurement (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OutlierScreen {
    sum_m: f64,
    var_m2: f64,
    n: u32,
    hold: u64,
}

impl OutlierScreen {
    /// The channel may contribute this interval.
    pub fn admitted(&self) -> bool {
        self.hold == 0
    }

    /// One interval's residual of the channel against the common measurement (metres) and
    /// the channel's own variance (m^2); `t_s` the interval.
    pub fn push(&mut self, residual_m: f64, var_m2: f64, t_s: f64) {
        if self.hold > 0 {
            self.hold -= 1;
            return;
        }
        self.sum_m += residual_m;
        self.var_m2 += var_m2;
        self.n += 1;
        if self.n < OUTLIER_BLOCK {
            return;
        }
        let n = f64::from(self.n);
        let z = (self.sum_m / n).abs() / (self.var_m2 / (n * n)).sqrt();
        *self = OutlierScreen::default();
        if z > OUTLIER_SIGMAS {
            self.hold = (OUTLIER_HOLD_S / t_s).round() as u64;
        }
    }

    /// Forgets (the channel stopped contributing).
    pub fn reset(&mut self) {
        *self = OutlierScreen::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const L3_M: f64 = C_MPS / 1_202.025e6;

    /// The closed-form design matches the textbook: pure random-walk FM gives the optimal
    /// 2nd-order loop, `k2 = sqrt(q_f / R_c)`, `k1 = sqrt(2) k2^(1/2)`; the phase variance
    /// matches the direct estimate for a TCXO on 12 channels at 6.9 dB-Hz (0.086 rad^2 at
    /// L3); an ideal oscillator gives no gain at all.
    #[test]
    fn the_design_is_the_riccati_solution() {
        let rw = PowerLaw {
            h0_s: 0.0,
            h_minus1: 0.0,
            h_minus2_per_s: 2e-20,
        };
        let e = ClockEstimator::new(ClockAiding::Common, rw, 1e-3, 5.0);
        let r = 1e-2;
        let (k1, k2, _) = e.steady_state(r);
        let rc = r * 1e-3;
        let q_f = C_MPS * C_MPS * 2.0 * PI * PI * 2e-20;
        assert!((k2 / (q_f / rc).sqrt() - 1.0).abs() < 1e-12);
        assert!((k1 / (2f64.sqrt() * k2.sqrt()) - 1.0).abs() < 1e-12);
        // TCXO, 12 channels at 6.9 dB-Hz on L3.
        let tcxo = PowerLaw {
            h0_s: 1e-21,
            h_minus1: 0.0,
            h_minus2_per_s: 2e-20,
        };
        let e = ClockEstimator::new(ClockAiding::Common, tcxo, 1e-3, 5.0);
        let rho = 10f64.powf(0.69) * 1e-3;
        let var1 = L3_M * L3_M / (8.0 * PI * PI * rho);
        let (_, _, p11) = e.steady_state(var1 / 12.0);
        let rad2 = p11 * (2.0 * PI / L3_M).powi(2);
        assert!((rad2 - 0.086).abs() < 0.006, "{rad2}");
        let ideal = ClockEstimator::new(
            ClockAiding::Common,
            PowerLaw {
                h0_s: 0.0,
                h_minus1: 0.0,
                h_minus2_per_s: 0.0,
            },
            1e-3,
            5.0,
        );
        let (k1, k2, p11) = ideal.steady_state(var1);
        assert_eq!((k1, k2, p11), (0.0, 0.0, 0.0));
    }

    /// Driven by a simulated random-walk-FM clock measured in white noise, the filter's
    /// actual phase error matches its own steady-state variance within 15 % (4 seeds x 60 s),
    /// and the error of a fixed 5 Hz 3rd-order loop on the same data is larger.
    #[test]
    fn tracks_a_random_walk_clock_as_designed() {
        use navbox_common::rng;
        use rand_distr::{Distribution, StandardNormal};
        let h2 = 2e-20;
        let model = PowerLaw {
            h0_s: 0.0,
            h_minus1: 0.0,
            h_minus2_per_s: h2,
        };
        let t = 1e-3;
        let q_f = C_MPS * C_MPS * 2.0 * PI * PI * h2;
        let r: f64 = 1e-2; // m^2 per interval
        let (mut e2_kf, mut e2_fixed, mut n, mut p11) = (0.0, 0.0, 0.0, 0.0);
        for seed in 0..4 {
            let mut g = rng::stream(seed, "test.clock-estimator", 0);
            let mut kf = ClockEstimator::new(ClockAiding::Common, model, t, 5.0);
            let mut fx = ClockEstimator::new(ClockAiding::Loop, model, t, 5.0);
            kf.seed(0.0, 1e-20);
            fx.seed(0.0, 1e-20);
            let (mut c, mut f) = (0.0f64, 0.0f64);
            let (mut psi_kf, mut psi_fx) = (0.0f64, 0.0f64);
            for k in 0..70_000 {
                let w: f64 = StandardNormal.sample(&mut g);
                let v: f64 = StandardNormal.sample(&mut g);
                f += (q_f * t).sqrt() * w;
                c += f * t;
                let noise = r.sqrt() * v;
                kf.update(Some((c - psi_kf + noise, r)), 12);
                fx.update(Some((c - psi_fx + noise, r)), 12);
                psi_kf += -C_MPS * kf.drift_s_per_s() * t;
                psi_fx += -C_MPS * fx.drift_s_per_s() * t;
                if k >= 10_000 {
                    e2_kf += (c - psi_kf).powi(2);
                    e2_fixed += (c - psi_fx).powi(2);
                    n += 1.0;
                }
            }
            p11 = kf.phase_error_var_m2();
        }
        let (v_kf, v_fx) = (e2_kf / n, e2_fixed / n);
        assert!((v_kf / p11 - 1.0).abs() < 0.15, "{v_kf} vs {p11}");
        assert!(v_fx > v_kf, "fixed {v_fx} vs filter {v_kf}");
    }

    /// A clock frequency jump seen on the common measurement at a high SNR is detected (the
    /// CUSUM of 20 ms blocks) and opens the rate's covariance; steady noise alone never is
    /// (60 s).
    #[test]
    fn a_frequency_jump_is_detected_and_noise_is_not() {
        use navbox_common::rng;
        use rand_distr::{Distribution, StandardNormal};
        let model = PowerLaw {
            h0_s: 1e-21,
            h_minus1: 1e-20,
            h_minus2_per_s: 2e-20,
        };
        let t = 1e-3;
        let r: f64 = 1e-5;
        let mut g = rng::stream(1, "test.clock-estimator", 1);
        let mut kf = ClockEstimator::new(ClockAiding::Common, model, t, 5.0);
        kf.seed(0.0, 1e-20);
        let (mut c, mut psi) = (0.0f64, 0.0f64);
        for k in 0..62_000 {
            let f = if k >= 60_000 { 2.0 } else { 0.0 }; // 2 m/s: 6.7e-9
            c += f * t;
            let v: f64 = StandardNormal.sample(&mut g);
            kf.update(Some((c - psi + r.sqrt() * v, r)), 12);
            psi += -C_MPS * kf.drift_s_per_s() * t;
            if k == 59_999 {
                assert_eq!(kf.jumps(), 0);
            }
        }
        assert_eq!(kf.jumps(), 1);
        // And the estimate has caught up with the new frequency.
        assert!(
            (-C_MPS * kf.drift_s_per_s() - 2.0).abs() < 0.2,
            "{}",
            kf.drift_s_per_s()
        );
    }

    /// The outlier screen leaves out a channel 1 m off (at 1 cm noise) for its hold time and
    /// admits a healthy one throughout.
    #[test]
    fn the_outlier_screen_holds_out_a_biased_channel() {
        let mut ok = OutlierScreen::default();
        let mut bad = OutlierScreen::default();
        let mut out = 0;
        for k in 0..3000 {
            let noise = if k % 2 == 0 { 0.01 } else { -0.01 };
            ok.push(noise, 1e-4, 1e-3);
            bad.push(1.0 + noise, 1e-4, 1e-3);
            assert!(ok.admitted());
            out += u32::from(!bad.admitted());
        }
        assert!(out > 2000, "{out}");
    }
}
