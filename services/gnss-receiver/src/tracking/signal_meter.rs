//! The channel's signal meter: prompt amplitude, C/N0 and the noise floor, referred to the
//! receiver's thermal noise floor (an "AGC-referenced" estimate).
//!
//! ## Why
//! The amplitude-normalised discriminators (`Q / A_hat`, the coherent DLL) need the prompt
//! amplitude `A = sqrt(2 (C/N0)_eff T)` in noise-sigma units. Estimated from the prompt alone,
//! at the aided regime's 5..8 dB-Hz (per-epoch SNR 0.003..0.006), a 1 s average is +-27 %
//! in amplitude: the loop's gain wanders with it, and the channel-level Monte Carlo loses
//! 1.1 dB of J/S against the true amplitude (65.8 against 66.9 dB, 1 Hz aided). A receiver
//! knows more than its prompt: its front end's gain (the AGC) is its own setting, so every
//! correlator output is available in *absolute* units, referred to the thermal noise floor
//! `N0`. In those units the jammer raises the noise (`N0_eff = r N0`, `r >= 1`, measured by
//! the noise correlator) while the signal power `C` stays what it was: it changes only with
//! the geometry and the antenna (seconds to minutes). So the meter estimates the two apart:
//! - the **noise floor** `r_hat`: the front end's gain gives its shape at once (the AGC
//!   measures the in-band power over thousands of samples each millisecond); the noise
//!   correlator's power calibrates its level, `r_hat = r c`, `c` the noise correlator's
//!   `|N|^2 / 2` averaged over `noise_time_constant_s` (1 s: +-2.2 %, slowly varying; the
//!   calibration is what converts the in-band power to the post-correlation floor, i.e. the
//!   jammer's spectral separation);
//! - the **signal amplitude** in thermal units, `A_th = sqrt(2 T C / N0)`, by a one-state
//!   Kalman filter on the wiped prompt scaled to absolute units, `P sqrt(r_hat)` (complex,
//!   random-walk amplitude, measurement variance `r_hat` per component). Its gain is
//!   `sqrt(q / r_hat)`: with `q = (T / tau)^2` the time constant is `tau` unjammed and
//!   `tau sqrt(r)` jammed, so the estimate leans on the clean epochs it has seen and on as
//!   many jammed ones as it takes (at `r = 9300`, 40 dB, a 0.1 s `tau` becomes 9.6 s and the
//!   amplitude stays within ~12 %);
//! - then `A = sqrt(A_th^2 / r_hat)` and `(C/N0)_eff = A_th^2 / (2 T r_hat)`.
//!
//! A Kalman filter that leans on its past is slow to see the signal itself go (a blockage,
//! a loss of lock: the wiped prompt then averages to nothing). So every window of the lock
//! detectors the window's own coherent mean (absolute units) is tested against the
//! estimate: a magnitude below it by more than [`WINDOW_RESET_SIGMAS`] of its noise (the
//! window's `sqrt(r / M)` and the estimate's; a false alarm below 3e-7 per window) restarts
//! the filter at the window's mean. A vanished
//! 45 dB-Hz signal is then seen within one window; at the aided regime's floor (jammed to
//! 5 dB-Hz, where the window's noise is 40 % of the amplitude) no faster than the phase-lock
//! detector sees it, which is the physics.
//!
//! Signals not yet wiped (pull-in) and data signals use the power form instead: `(|P|^2 -
//! |N|^2) r_hat`, an unbiased estimate of `A_th^2` whose variance grows as `r_hat^2`, averaged
//! with inverse-variance weights `1 / r_hat^2` over `tau` (an exponential average of the
//! weighted values and of the weights).
//!
//! ## Model and simplifications
//! The correlator model ([`super::correlator`]) draws every output in noise-sigma units (unit
//! variance per component); the meter un-normalises them with the true `r` of the interval
//! (from the signal environment: nominal over effective C/N0), which stands for the front
//! end's known gain and a calibration that has converged. Its only knowledge error is then
//! the noise correlator's statistical one (the AGC's own, ~1 %, is neglected). A jammer
//! whose spectral separation changes (several jammers switching) would need the
//! calibration to re-converge (~1 s); that is not modelled.
//! The coherent amplitude of a jittering phase reads `A E[cos dphi]`; under the normalised
//! discriminator that exactly offsets the describing-function gain of `sin(dphi)` (unit
//! effective gain) at the cost of `exp(sigma^2)` more noise, as before.

use super::discriminators::Iq;

/// Smallest amplitude estimate used by the normalised discriminators (0 dB-Hz at 1 ms).
pub const AMPLITUDE_FLOOR_CN0_HZ: f64 = 1.0;

/// The relative uncertainty of the amplitude held over a loss of lock.
pub const HELD_AMPLITUDE_SIGMA: f64 = 0.3;

/// A window whose coherent amplitude is this many sigmas below the estimate restarts it.
pub const WINDOW_RESET_SIGMAS: f64 = 5.0;

/// One channel's signal meter (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct SignalMeter {
    t_s: f64,
    /// Noise-floor ratio estimate `N0_eff / N0`, and the noise correlator's calibration of
    /// it (mean `|N|^2 / 2`, 1 when right).
    noise_floor: f64,
    calibration: f64,
    alpha_noise: f64,
    /// Coherent amplitude estimate in thermal units (complex, wiped prompt) and its
    /// per-component variance.
    amp: Iq,
    amp_var: f64,
    /// Process noise per interval and component of the amplitude's random walk.
    q: f64,
    /// The coherent estimate is running (the prompt is wiped).
    coherent: bool,
    /// Power form: exponential averages of `w x` and `w`, `w = 1 / r_hat^2`.
    pow_num: f64,
    pow_den: f64,
    alpha: f64,
    /// The consistency window: its length, the epochs in it, the sum of the scaled prompts
    /// and of the noise floor.
    window: u32,
    win_n: u32,
    win_sum: Iq,
    win_r: f64,
    /// Restarts by the window test (a vanished or reappeared signal).
    resets: u64,
    /// The coherent amplitude (thermal units) when the coherent estimate last stopped (a
    /// loss of lock): a jammer does not change the signal's power, so it is the prior of
    /// the next start.
    held_a_th: Option<f64>,
}

impl SignalMeter {
    /// A meter for intervals of `t_s`, signal time constant `tau_s` (unjammed), noise-floor
    /// time constant `noise_tau_s`; it starts at 0 dB-Hz, unjammed.
    pub fn new(t_s: f64, tau_s: f64, noise_tau_s: f64) -> Self {
        let mut m = SignalMeter {
            t_s,
            noise_floor: 1.0,
            calibration: 1.0,
            alpha_noise: (t_s / noise_tau_s).min(1.0),
            amp: Iq::default(),
            amp_var: 0.0,
            q: 0.0,
            coherent: false,
            pow_num: 0.0,
            pow_den: 1.0,
            alpha: 0.0,
            window: 20,
            win_n: 0,
            win_sum: Iq::default(),
            win_r: 0.0,
            resets: 0,
            held_a_th: None,
        };
        m.set_time_constant(tau_s);
        m.seed(AMPLITUDE_FLOOR_CN0_HZ, 1.0);
        m
    }

    /// The signal time constant (unjammed), s: a mode change.
    pub fn set_time_constant(&mut self, tau_s: f64) {
        let k = (self.t_s / tau_s).min(1.0);
        self.q = k * k;
        self.alpha = k;
    }

    /// The consistency window, intervals (the lock detectors' window of the mode).
    pub fn set_window(&mut self, epochs: u32) {
        self.window = epochs.max(1);
        self.clear_window();
    }

    fn clear_window(&mut self) {
        self.win_n = 0;
        self.win_sum = Iq::default();
        self.win_r = 0.0;
    }

    /// Restarts by the window test so far.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// Starts at `cn0_hz` (effective, linear) with the noise floor at `noise_floor_ratio`,
    /// the coherent estimate on the in-phase axis (a hot start: the loop locked).
    pub fn seed(&mut self, cn0_hz: f64, noise_floor_ratio: f64) {
        let r = noise_floor_ratio.max(1.0);
        self.noise_floor = r;
        let a_th2 = 2.0 * self.t_s * cn0_hz.max(0.0) * r;
        let w = 1.0 / (r * r);
        self.pow_num = w * a_th2;
        self.pow_den = w;
        self.amp = Iq::new(a_th2.sqrt(), 0.0);
        self.amp_var = self.steady_variance(r);
        self.coherent = false;
        self.held_a_th = None;
        self.clear_window();
    }

    /// A new pull-in: the coherent estimate stops (the prompt is not wiped yet); the power
    /// form and the held amplitude stay (a reacquisition after a jammer finds the signal as
    /// strong as it was).
    pub fn restart(&mut self) {
        self.stop_coherent();
        self.clear_window();
    }

    /// Starts the coherent estimate on the in-phase axis (the prompt has just been wiped:
    /// overlay sync at the end of pull-in), from the best prior there is: the power form's
    /// estimate of the pull-in's intervals (unbiased; precise unjammed, useless under a
    /// strong jammer) combined with the amplitude held from before the last loss of lock
    /// (the signal's power, which a jammer does not change; 30 % in amplitude), unless the
    /// two disagree beyond 3 sigma (the signal itself changed: a blockage). The variance of
    /// the start is the combination's, so the first intervals decide when it is poor.
    pub fn start_coherent(&mut self) {
        let r = self.noise_floor_ratio();
        let pf = self.power_form();
        // Variance of the power form: one interval's `(|P|^2 - |N|^2) r` has variance
        // ~ 4 A_th^2 r + 8 r^2 (signal x noise and noise x noise terms), over the exponential
        // average's alpha / 2 effective intervals.
        let var_pf = ((4.0 * pf * r + 8.0 * r * r) * 0.5 * self.alpha).max(1e-12);
        let (a2, var_a2) = match self.held_a_th {
            Some(h) => {
                let h2 = h * h;
                let var_h = (2.0 * HELD_AMPLITUDE_SIGMA * h2).powi(2).max(1e-12);
                if (h2 - pf).abs() > 3.0 * (var_h + var_pf).sqrt() {
                    (pf, var_pf)
                } else {
                    let (wh, wp) = (1.0 / var_h, 1.0 / var_pf);
                    ((wh * h2 + wp * pf) / (wh + wp), 1.0 / (wh + wp))
                }
            }
            None => (pf, var_pf),
        };
        let a = a2.max(0.0).sqrt();
        // The amplitude's variance per component from A^2's (delta method), at least the
        // filter's steady state.
        let var_a = var_a2 / (4.0 * a2.max(1e-9));
        self.amp = Iq::new(a, 0.0);
        self.amp_var = var_a.max(self.steady_variance(r));
        self.coherent = true;
        self.clear_window();
    }

    /// Runs the coherent estimate from the seed (a hot start: the seed is the truth of a
    /// locked loop, as certain as the steady state).
    pub fn start_coherent_from_seed(&mut self) {
        self.coherent = true;
        self.clear_window();
    }

    /// Stops the coherent estimate (the prompt is no longer wiped: lock lost, pull-in),
    /// holding its amplitude as the prior of the next start.
    pub fn stop_coherent(&mut self) {
        if self.coherent {
            self.held_a_th = Some(self.signal_power_thermal().sqrt());
        }
        self.coherent = false;
    }

    /// The Kalman filter's steady-state variance at noise floor `r` (a priori form).
    fn steady_variance(&self, r: f64) -> f64 {
        let q = self.q;
        0.5 * (q + (q * q + 4.0 * q * r).sqrt())
    }

    /// One interval: the wiped (or raw) prompt and the noise correlator, in noise-sigma
    /// units, and the interval's true noise-floor ratio `N0_eff / N0` (>= 1; what the front
    /// end's known gain reveals). The prompt feeds the coherent estimate when it is running.
    pub fn push(&mut self, prompt: Iq, noise: Iq, noise_floor_ratio: f64) {
        let r_true = if noise_floor_ratio.is_finite() {
            noise_floor_ratio.max(1.0)
        } else {
            1.0
        };
        // The calibration as it stood before this interval: including this interval's noise
        // correlator would correlate the scale with the noise it scales (a bias in the power
        // form).
        self.noise_floor = r_true * self.calibration;
        let r = self.noise_floor.max(1e-3);
        self.calibration += self.alpha_noise * (0.5 * noise.power() - self.calibration);
        let x = (prompt.power() - noise.power()) * r;
        let w = 1.0 / (r * r);
        let a = self.alpha;
        self.pow_num += a * (w * x - self.pow_num);
        self.pow_den += a * (w - self.pow_den);
        if self.coherent {
            let s = r.sqrt();
            let p_var = self.amp_var + self.q;
            let k = p_var / (p_var + r);
            let (pi, pq) = (prompt.i * s, prompt.q * s);
            self.amp.i += k * (pi - self.amp.i);
            self.amp.q += k * (pq - self.amp.q);
            self.amp_var = (1.0 - k) * p_var;
            self.win_sum.i += pi;
            self.win_sum.q += pq;
            self.win_r += r;
            self.win_n += 1;
            if self.win_n >= self.window {
                self.window_test();
            }
        }
    }

    /// The window's coherent amplitude against the estimate (see the module doc).
    fn window_test(&mut self) {
        let m = f64::from(self.win_n);
        let mean = Iq::new(self.win_sum.i / m, self.win_sum.q / m);
        let var_w = self.win_r / (m * m);
        self.clear_window();
        let sigma = (var_w + self.amp_var).sqrt();
        // One-sided: a window well below the estimate (the signal went). A window above it
        // is as likely noise at a low SNR (a Rayleigh tail), and a signal that returns is a
        // reacquisition, which restarts the meter anyway.
        if self.amp.magnitude() - mean.magnitude() > WINDOW_RESET_SIGMAS * sigma {
            self.amp = mean;
            self.amp_var = var_w;
            self.resets += 1;
        }
    }

    fn power_form(&self) -> f64 {
        if self.pow_den > 0.0 {
            (self.pow_num / self.pow_den).max(0.0)
        } else {
            0.0
        }
    }

    /// `A_th^2 = 2 T C / N0`: the signal power in thermal-noise units.
    pub fn signal_power_thermal(&self) -> f64 {
        if self.coherent {
            (self.amp.power() - 2.0 * self.amp_var).max(0.0)
        } else {
            self.power_form()
        }
    }

    /// The noise-floor ratio estimate `N0_eff / N0`.
    pub fn noise_floor_ratio(&self) -> f64 {
        self.noise_floor.max(1e-3)
    }

    /// The prompt amplitude now, in noise-sigma units (floored at 0 dB-Hz).
    pub fn amplitude(&self) -> f64 {
        (self.signal_power_thermal() / self.noise_floor_ratio())
            .sqrt()
            .max((2.0 * AMPLITUDE_FLOOR_CN0_HZ * self.t_s).sqrt())
    }

    /// `(C/N0)_eff` now, linear Hz.
    pub fn cn0_eff_hz(&self) -> f64 {
        self.signal_power_thermal() / (2.0 * self.t_s * self.noise_floor_ratio())
    }

    /// The coherent estimate is running.
    pub fn coherent(&self) -> bool {
        self.coherent
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_common::rng;
    use rand_distr::{Distribution, StandardNormal};

    /// A locked, wiped prompt at `cn0_eff_hz` with its noise correlator.
    fn draw(rng: &mut navbox_common::rng::NavRng, cn0_eff_hz: f64) -> (Iq, Iq) {
        let a = (2.0 * cn0_eff_hz * 1e-3).sqrt();
        let mut n = || -> f64 { StandardNormal.sample(rng) };
        (Iq::new(a + n(), n()), Iq::new(n(), n()))
    }

    fn db(x: f64) -> f64 {
        10f64.powf(x / 10.0)
    }

    /// Unjammed, at 45 and 25 dB-Hz: the coherent and the power forms read the true C/N0
    /// (mean over 20 s of the estimate, 4 seeds, within 3 % / 10 %).
    #[test]
    fn reads_the_true_cn0_unjammed() {
        for (cn0_dbhz, tol_coh, tol_pow) in [(45.0, 0.02, 0.03), (25.0, 0.05, 0.10)] {
            for seed in 0..4 {
                let mut g = rng::stream(seed, "test.meter", 0);
                let mut m = SignalMeter::new(1e-3, 0.1, 1.0);
                let mut p = m.clone();
                m.seed(db(cn0_dbhz), 1.0);
                m.start_coherent();
                p.seed(db(cn0_dbhz), 1.0);
                let (mut sum_c, mut sum_p, mut n) = (0.0, 0.0, 0.0);
                for k in 0..22_000 {
                    let (pr, no) = draw(&mut g, db(cn0_dbhz));
                    m.push(pr, no, 1.0);
                    p.push(pr, no, 1.0);
                    if k >= 2000 {
                        sum_c += m.cn0_eff_hz();
                        sum_p += p.cn0_eff_hz();
                        n += 1.0;
                    }
                }
                let (c, pw) = (sum_c / n / db(cn0_dbhz), sum_p / n / db(cn0_dbhz));
                assert!((c - 1.0).abs() < tol_coh, "{cn0_dbhz} coherent {c}");
                assert!((pw - 1.0).abs() < tol_pow, "{cn0_dbhz} power {pw}");
            }
        }
    }

    /// A jammer rising 40 dB in 1 s, from 45 dB-Hz, at the aided time constant (1 s): the
    /// amplitude follows the noise floor, not the signal's time constant: mean error under
    /// 0.3 dB during the ramp and 0.2..1 s after it, rms under 0.5 dB; held at 40 dB for
    /// 30 s the rms error stays under 10 % (a prompt-only 1 s average is +-27 % there), over
    /// 3 seeds.
    #[test]
    fn follows_a_jammer_through_the_noise_floor() {
        let nominal = db(45.0);
        for seed in 0..3 {
            let mut g = rng::stream(seed, "test.meter", 1);
            let mut m = SignalMeter::new(1e-3, 1.0, 1.0);
            m.seed(nominal, 1.0);
            m.start_coherent_from_seed();
            let mut ramp = (0.0, 0.0, 0.0);
            let mut after = (0.0, 0.0);
            let mut hold = (0.0, 0.0);
            for k in 0..32_000 {
                let t = k as f64 * 1e-3;
                let r = db((40.0 * t).min(40.0));
                let cn0 = nominal / r;
                let (pr, no) = draw(&mut g, cn0);
                m.push(pr, no, r);
                let ratio = m.amplitude() / (2.0 * cn0 * 1e-3).sqrt();
                let err_db = 20.0 * ratio.log10();
                if t < 1.0 {
                    ramp.0 += err_db;
                    ramp.1 += err_db * err_db;
                    ramp.2 += 1.0;
                } else if (1.2..2.0).contains(&t) {
                    after.0 += err_db;
                    after.1 += 1.0;
                } else if t >= 2.0 {
                    hold.0 += (ratio - 1.0).powi(2);
                    hold.1 += 1.0;
                }
            }
            let (mean_ramp, rms_ramp) = (ramp.0 / ramp.2, (ramp.1 / ramp.2).sqrt());
            let mean_after = after.0 / after.1;
            let rms_hold = (hold.0 / hold.1).sqrt();
            assert!(
                mean_ramp.abs() < 0.3 && rms_ramp < 0.5,
                "seed {seed}: ramp mean {mean_ramp} rms {rms_ramp} dB"
            );
            assert!(mean_after.abs() < 0.3, "seed {seed}: after {mean_after} dB");
            assert!(rms_hold < 0.10, "seed {seed}: hold {rms_hold}");
        }
    }

    /// The signal itself disappearing (blockage, no jammer) at the aided time constant
    /// (1 s) and window (1 s): from 40 dB-Hz the C/N0 reads below 10 dB-Hz at the end of
    /// the first whole window after it (the window test), and the window test never fires
    /// over 60 s of a steady signal at 40 or at 8 dB-Hz (jammed from 45), 3 seeds.
    #[test]
    fn a_vanished_signal_is_noticed_within_a_window() {
        for seed in 0..3 {
            let mut g = rng::stream(seed, "test.meter", 2);
            let mut m = SignalMeter::new(1e-3, 1.0, 1.0);
            m.set_window(1000);
            m.seed(db(40.0), 1.0);
            m.start_coherent_from_seed();
            for _ in 0..60_500 {
                let (pr, no) = draw(&mut g, db(40.0));
                m.push(pr, no, 1.0);
            }
            assert_eq!(m.resets(), 0, "seed {seed}");
            for _ in 0..1500 {
                let (pr, no) = draw(&mut g, 0.0);
                m.push(pr, no, 1.0);
            }
            assert!(m.cn0_eff_hz() < db(10.0), "seed {seed}: {}", m.cn0_eff_hz());
            let mut j = SignalMeter::new(1e-3, 1.0, 1.0);
            j.set_window(1000);
            let r = db(45.0) / db(8.0);
            j.seed(db(8.0), r);
            j.start_coherent_from_seed();
            for _ in 0..60_000 {
                let (pr, no) = draw(&mut g, db(8.0));
                j.push(pr, no, r);
            }
            assert_eq!(j.resets(), 0, "seed {seed}: jammed");
        }
    }
}
