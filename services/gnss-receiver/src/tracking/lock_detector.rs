//! Lock detectors and C/N0 estimators over windows of correlator outputs (unit noise
//! variance per component, [`super::correlator`]). All keep running sums only: no buffers.
//!
//! - [`PhaseLockDetector`]: `cos 2 phi = NBD / NBP`, `NBD = sum_b (I_b^2 - Q_b^2)`,
//!   `NBP = sum_b (I_b^2 + Q_b^2)` over the window, `I_b`, `Q_b` the coherent sums of block b
//!   (Kaplan & Hegarty 2nd ed. ch. 5, phase lock detector; gnss-sdr `lock_detectors.cc`).
//!   Blocks must not straddle a symbol edge: 1 epoch before symbol sync (then the indicator is
//!   sign-insensitive but scaled by `A^2 / (A^2 + 2)`), 20 epochs after bit sync on L1 C/A,
//!   the whole window on a wiped pilot (scaled by `M A^2 / (M A^2 + 2)`, usable at 8 dB-Hz
//!   with a 1-2 s window).
//! - [`Cn0Estimator`]: NWPR (narrow-wideband power ratio, Van Dierendonck; Kaplan ch. 5,
//!   C/N0 meter), M2M4 (second and fourth moments, Pauluzzi & Beaulieu 2000), SNV
//!   (signal-to-noise variance) and a coherent noise-referenced estimator for wiped pilots:
//!   `rho = (|mean P|^2 - Pn/M) / Pn`, `Pn = mean |N|^2` from the noise correlator.
//!   The noncoherent ones are badly biased below ~20 dB-Hz with 20 ms windows (tracking
//!   oracle); the coherent one is unbiased at any C/N0 for a locked, wiped pilot, with a
//!   relative error ~ `sqrt(2 / (M rho))` (1 s at 8 dB-Hz: +-56 % in power; 2 s: +-40 %).
//! - [`CodeLockDetector`]: is the correlation peak at the prompt? A significance test of the
//!   strongest of E/P/L (coherent on a wiped pilot: `X = |sum P|^2 / (M Pn)` ~ Exp(1) on
//!   noise, against `-ln(Pfa)`; noncoherent: a z-test of `ln(mean |X|^2 / Pn)` against
//!   `sqrt(2 / M)`) and a centring test (prompt signal amplitude >= `(1 - D/2)` x early's and
//!   late's, noise floor removed: the peak inside the DLL's linear range `|dtau| <= D/2`, the
//!   oracle's code rule). It fails only when a significant signal sits off the prompt: an
//!   absent signal is the C/N0 test's verdict.
//! - [`LockCounter`]: gnss-sdr's fail counter (+1 on a failed window, -1 on a passed one, loss
//!   above a maximum), so single bad windows at low C/N0 do not drop lock.

use super::discriminators::Iq;
use serde::{Deserialize, Serialize};

/// Phase-lock indicator `cos 2 phi` over a window of `window_epochs`, in coherent blocks of
/// `block_epochs`.
#[derive(Debug, Clone, PartialEq)]
pub struct PhaseLockDetector {
    window_epochs: u32,
    block_epochs: u32,
    n: u32,
    nb: u32,
    block_i: f64,
    block_q: f64,
    nbd: f64,
    nbp: f64,
    /// Sum of the in-phase prompts over the window (a wiped pilot's coherent sum).
    sum_i: f64,
    last: f64,
    last_in_phase_mean: f64,
}

impl PhaseLockDetector {
    /// A window of `window_epochs` (>= 1) in blocks of `block_epochs` (>= 1; the window is
    /// rounded up to whole blocks).
    pub fn new(window_epochs: u32, block_epochs: u32) -> Self {
        let mut d = PhaseLockDetector {
            window_epochs: 1,
            block_epochs: 1,
            n: 0,
            nb: 0,
            block_i: 0.0,
            block_q: 0.0,
            nbd: 0.0,
            nbp: 0.0,
            sum_i: 0.0,
            last: 0.0,
            last_in_phase_mean: 0.0,
        };
        d.reconfigure(window_epochs, block_epochs);
        d
    }

    /// New window and block lengths; restarts the window.
    pub fn reconfigure(&mut self, window_epochs: u32, block_epochs: u32) {
        let b = block_epochs.max(1);
        self.block_epochs = b;
        self.window_epochs = window_epochs.max(1).div_ceil(b) * b;
        self.restart();
    }

    /// Drops the partial window (and aligns the next block to the next epoch).
    pub fn restart(&mut self) {
        self.n = 0;
        self.nb = 0;
        self.block_i = 0.0;
        self.block_q = 0.0;
        self.nbd = 0.0;
        self.nbp = 0.0;
        self.sum_i = 0.0;
    }

    /// Adds one prompt; returns `cos 2 phi` when a window completes.
    pub fn push(&mut self, prompt: Iq) -> Option<f64> {
        self.block_i += prompt.i;
        self.block_q += prompt.q;
        self.sum_i += prompt.i;
        self.nb += 1;
        self.n += 1;
        if self.nb == self.block_epochs {
            let (i2, q2) = (self.block_i * self.block_i, self.block_q * self.block_q);
            self.nbd += i2 - q2;
            self.nbp += i2 + q2;
            self.nb = 0;
            self.block_i = 0.0;
            self.block_q = 0.0;
        }
        if self.n < self.window_epochs {
            return None;
        }
        let v = if self.nbp > 0.0 {
            self.nbd / self.nbp
        } else {
            0.0
        };
        self.last_in_phase_mean = self.sum_i / f64::from(self.n);
        self.restart();
        self.last = v;
        Some(v)
    }

    /// The mean in-phase prompt of the last completed window (noise-sigma units): over a
    /// wiped pilot's window, `A E[cos dphi]` plus noise of variance `1 / M`. Divided by the
    /// estimated amplitude it is the amplitude-referenced lock indicator
    /// ([`PhaseLockIndicator::InPhase`]).
    pub fn last_in_phase_mean(&self) -> f64 {
        self.last_in_phase_mean
    }

    /// The last completed window's indicator.
    pub fn last(&self) -> f64 {
        self.last
    }

    /// Window length, epochs.
    pub fn window_epochs(&self) -> u32 {
        self.window_epochs
    }
}

/// Which phase-lock indicator a tracking mode tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PhaseLockIndicator {
    /// `cos 2 phi = NBD / NBP` (Kaplan; gnss-sdr): needs no amplitude, sign-insensitive;
    /// its noise at a low SNR comes from `Q` as much as from `I`.
    #[serde(rename = "cos2phi")]
    Cos2Phi,
    /// `mean I / A_hat` over the window, `A_hat` the signal meter's amplitude (wiped pilots
    /// only; others use `cos 2 phi`): in lock `E[cos dphi]`, with noise `1 / (sqrt(M)
    /// A_hat)`. At the aided floor (7 dB-Hz, 1 s windows) a threshold of 0.25 fails 3 % of
    /// the windows of a locked loop, where `cos 2 phi` at 0.3 fails 9 %; a loop that has
    /// lost phase fails it 60 % of the time.
    InPhase,
}

/// Which C/N0 estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Cn0EstimatorKind {
    /// Narrow-wideband power ratio over blocks (needs symbol-free blocks).
    Nwpr,
    /// Second and fourth moments (sign-insensitive, no noise reference).
    M2m4,
    /// Signal-to-noise variance from |I| (sign-insensitive).
    Snv,
    /// Coherent noise-referenced (wiped pilot, PLL locked).
    Coherent,
    /// Referred to the thermal noise floor by the channel's
    /// [`super::signal_meter::SignalMeter`] (the front end's gain known): the estimator only
    /// counts the windows; the channel reads the meter at each window's end.
    Referenced,
}

/// Smallest estimate returned, Hz (-20 dB-Hz): estimators whose signal power comes out
/// negative report this.
pub const CN0_FLOOR_HZ: f64 = 0.01;

/// A windowed C/N0 estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct Cn0Estimator {
    kind: Cn0EstimatorKind,
    t_s: f64,
    window_epochs: u32,
    /// NWPR block length M.
    block_epochs: u32,
    n: u32,
    nb: u32,
    s1_i: f64,
    s1_q: f64,
    s2: f64,
    s4: f64,
    s_abs_i: f64,
    s_noise: f64,
    block_i: f64,
    block_q: f64,
    block_wbp: f64,
    np_sum: f64,
    blocks: u32,
}

impl Cn0Estimator {
    /// An estimator of `kind` over `window_epochs` of `t_s` each; NWPR uses blocks of
    /// `block_epochs` (the window is rounded up to whole blocks; others ignore it).
    pub fn new(kind: Cn0EstimatorKind, window_epochs: u32, block_epochs: u32, t_s: f64) -> Self {
        let mut e = Cn0Estimator {
            kind,
            t_s,
            window_epochs: 1,
            block_epochs: 1,
            n: 0,
            nb: 0,
            s1_i: 0.0,
            s1_q: 0.0,
            s2: 0.0,
            s4: 0.0,
            s_abs_i: 0.0,
            s_noise: 0.0,
            block_i: 0.0,
            block_q: 0.0,
            block_wbp: 0.0,
            np_sum: 0.0,
            blocks: 0,
        };
        e.reconfigure(kind, window_epochs, block_epochs);
        e
    }

    /// New kind and window; restarts.
    pub fn reconfigure(&mut self, kind: Cn0EstimatorKind, window_epochs: u32, block_epochs: u32) {
        self.kind = kind;
        let b = if kind == Cn0EstimatorKind::Nwpr {
            block_epochs.max(2)
        } else {
            1
        };
        self.block_epochs = b;
        self.window_epochs = window_epochs.max(b).div_ceil(b) * b;
        self.restart();
    }

    /// Drops the partial window.
    pub fn restart(&mut self) {
        let (kind, t_s, w, b) = (self.kind, self.t_s, self.window_epochs, self.block_epochs);
        *self = Cn0Estimator {
            kind,
            t_s,
            window_epochs: w,
            block_epochs: b,
            n: 0,
            nb: 0,
            s1_i: 0.0,
            s1_q: 0.0,
            s2: 0.0,
            s4: 0.0,
            s_abs_i: 0.0,
            s_noise: 0.0,
            block_i: 0.0,
            block_q: 0.0,
            block_wbp: 0.0,
            np_sum: 0.0,
            blocks: 0,
        };
    }

    /// The estimator's kind.
    pub fn kind(&self) -> Cn0EstimatorKind {
        self.kind
    }

    /// Adds one epoch (prompt, noise correlator); returns C/N0 (linear Hz, >=
    /// [`CN0_FLOOR_HZ`]) when a window completes.
    pub fn push(&mut self, prompt: Iq, noise: Iq) -> Option<f64> {
        let p2 = prompt.power();
        self.n += 1;
        self.s1_i += prompt.i;
        self.s1_q += prompt.q;
        self.s2 += p2;
        self.s4 += p2 * p2;
        self.s_abs_i += prompt.i.abs();
        self.s_noise += noise.power();
        if self.kind == Cn0EstimatorKind::Nwpr {
            self.block_i += prompt.i;
            self.block_q += prompt.q;
            self.block_wbp += p2;
            self.nb += 1;
            if self.nb == self.block_epochs {
                let nbp = self.block_i * self.block_i + self.block_q * self.block_q;
                if self.block_wbp > 0.0 {
                    self.np_sum += nbp / self.block_wbp;
                }
                self.blocks += 1;
                self.nb = 0;
                self.block_i = 0.0;
                self.block_q = 0.0;
                self.block_wbp = 0.0;
            }
        }
        if self.n < self.window_epochs {
            return None;
        }
        let m = f64::from(self.n);
        let rho = match self.kind {
            Cn0EstimatorKind::Nwpr => {
                let mu = self.np_sum / f64::from(self.blocks.max(1));
                let mb = f64::from(self.block_epochs);
                (mu - 1.0) / (mb - mu)
            }
            Cn0EstimatorKind::M2m4 => {
                let (m2, m4) = (self.s2 / m, self.s4 / m);
                let pd = (2.0 * m2 * m2 - m4).max(0.0).sqrt();
                pd / (m2 - pd)
            }
            Cn0EstimatorKind::Snv => {
                let ps = (self.s_abs_i / m).powi(2);
                ps / (self.s2 / m - ps)
            }
            Cn0EstimatorKind::Coherent | Cn0EstimatorKind::Referenced => {
                let pn = self.s_noise / m;
                let (mi, mq) = (self.s1_i / m, self.s1_q / m);
                (mi * mi + mq * mq - pn / m) / pn
            }
        };
        self.restart();
        let cn0 = rho / self.t_s;
        Some(if cn0.is_finite() && cn0 > CN0_FLOOR_HZ {
            cn0
        } else {
            CN0_FLOOR_HZ
        })
    }
}

/// One code-lock window's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CodeLockTest {
    /// The strongest of early, prompt and late holds a significant signal (false-alarm
    /// probability per correlator and window as configured).
    pub significant: bool,
    /// The prompt's signal amplitude (noise floor removed) is at least `(1 - D/2)` times the
    /// early's and the late's: the peak is within the discriminator's linear range
    /// `|dtau| <= D/2` (triangle).
    pub centred: bool,
}

impl CodeLockTest {
    /// Passed unless a significant signal sits off the prompt (an absent signal is the C/N0
    /// test's business, not the code loop's).
    pub fn passed(self) -> bool {
        !self.significant || self.centred
    }
}

/// Code-lock detector: is the correlation peak at the prompt? Coherent sums (wiped pilot) or
/// mean powers (noncoherent) of early, prompt and late over a window; the noise correlator
/// gives the floor.
#[derive(Debug, Clone, PartialEq)]
pub struct CodeLockDetector {
    window_epochs: u32,
    coherent: bool,
    threshold: f64,
    /// `(1 - D/2)^2`.
    centre_ratio: f64,
    n: u32,
    sum: [Iq; 3],
    s_p2: [f64; 3],
    s_n2: f64,
}

impl CodeLockDetector {
    /// Coherent (wiped pilot) or noncoherent over `window_epochs`; `false_alarm` the
    /// probability per window of calling noise a signal (coherent: `X = |sum P|^2 / (M Pn)`
    /// ~ Exp(1) against `-ln(Pfa)`; noncoherent: a z-test of `ln(mean |X|^2 / Pn)` against
    /// its noise-only deviation `sqrt(2 / M)`).
    /// `spacing_chips` is the early-late spacing D.
    pub fn new(window_epochs: u32, coherent: bool, false_alarm: f64, spacing_chips: f64) -> Self {
        let mut d = CodeLockDetector {
            window_epochs: 1,
            coherent,
            threshold: 0.0,
            centre_ratio: (1.0 - 0.5 * spacing_chips).powi(2),
            n: 0,
            sum: [Iq::default(); 3],
            s_p2: [0.0; 3],
            s_n2: 0.0,
        };
        d.reconfigure(window_epochs, coherent, false_alarm);
        d
    }

    /// New window and mode; restarts.
    pub fn reconfigure(&mut self, window_epochs: u32, coherent: bool, false_alarm: f64) {
        let pfa = false_alarm.clamp(1e-12, 0.5);
        self.window_epochs = window_epochs.max(1);
        self.coherent = coherent;
        self.threshold = if coherent {
            -pfa.ln()
        } else {
            normal_upper_quantile(pfa)
        };
        self.restart();
    }

    /// Drops the partial window.
    pub fn restart(&mut self) {
        self.n = 0;
        self.sum = [Iq::default(); 3];
        self.s_p2 = [0.0; 3];
        self.s_n2 = 0.0;
    }

    /// Adds one epoch; returns the verdict when a window completes.
    pub fn push(&mut self, early: Iq, prompt: Iq, late: Iq, noise: Iq) -> Option<CodeLockTest> {
        self.n += 1;
        for (k, x) in [early, prompt, late].into_iter().enumerate() {
            self.sum[k].i += x.i;
            self.sum[k].q += x.q;
            self.s_p2[k] += x.power();
        }
        self.s_n2 += noise.power();
        if self.n < self.window_epochs {
            return None;
        }
        let m = f64::from(self.n);
        let pn = self.s_n2 / m;
        let test = if self.coherent {
            let p = self.sum.map(|s| s.power());
            let strongest = p[0].max(p[1]).max(p[2]);
            // The noise's share of |sum X|^2 is M Pn.
            let floor = m * pn;
            CodeLockTest {
                significant: strongest / floor > self.threshold,
                centred: p[1] - floor >= self.centre_ratio * (p[0].max(p[2]) - floor),
            }
        } else {
            let p = self.s_p2.map(|s| s / m);
            let strongest = p[0].max(p[1]).max(p[2]);
            CodeLockTest {
                // ln of a ratio of two independent means of M exponentials: ~normal with
                // variance 2/M (the log takes out the skew of a 20-epoch mean).
                significant: (strongest / pn).ln() / (2.0 / m).sqrt() > self.threshold,
                centred: p[1] - pn >= self.centre_ratio * (p[0].max(p[2]) - pn),
            }
        };
        self.restart();
        Some(test)
    }
}

/// The `z` with `P(N(0,1) > z) = p`, by bisection on [`super::discriminators::erfc`].
fn normal_upper_quantile(p: f64) -> f64 {
    let (mut lo, mut hi) = (-10.0f64, 10.0f64);
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if 0.5 * super::discriminators::erfc(mid / std::f64::consts::SQRT_2) > p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// gnss-sdr's lock-fail counter: +1 per failed window, -1 per passed one (not below 0);
/// exceeded above `max_fails`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LockCounter {
    fails: u32,
    max_fails: u32,
}

impl LockCounter {
    /// A counter at zero that trips above `max_fails`.
    pub fn new(max_fails: u32) -> Self {
        LockCounter {
            fails: 0,
            max_fails,
        }
    }
    /// Records one window; returns `true` when the count exceeds the maximum.
    pub fn record(&mut self, passed: bool) -> bool {
        if passed {
            self.fails = self.fails.saturating_sub(1);
        } else {
            self.fails += 1;
        }
        self.fails > self.max_fails
    }
    /// Back to zero, with a new maximum.
    pub fn reset(&mut self, max_fails: u32) {
        self.fails = 0;
        self.max_fails = max_fails;
    }
    /// Net failed windows.
    pub fn fails(&self) -> u32 {
        self.fails
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tracking::correlator::{CorrelatorModel, IntervalErrors, dbhz_to_hz, hz_to_dbhz};

    fn run<F: FnMut(&crate::tracking::correlator::CorrelatorOutput)>(
        seed: u64,
        cn0_dbhz: f64,
        dphi_cyc: f64,
        n: usize,
        mut f: F,
    ) {
        let mut m = CorrelatorModel::new(1.0, 1e-3, seed, 1).unwrap();
        let err = IntervalErrors {
            carrier_phase_error_cyc: dphi_cyc,
            ..Default::default()
        };
        let cn0 = if cn0_dbhz.is_finite() {
            dbhz_to_hz(cn0_dbhz)
        } else {
            0.0
        };
        for _ in 0..n {
            f(&m.correlate(&err, cn0, 1.0));
        }
    }

    /// The estimators are near-unbiased where they should be: all four at 40 dB-Hz with
    /// 100 ms windows (the noncoherent ones carry their small-window ratio bias, M2M4's
    /// ~+0.4 dB: accepted to 0.6 dB, the coherent one to 0.2 dB); the coherent one also at
    /// 8 dB-Hz with 2 s windows, where M2M4 is useless. Mean over 20 windows, 3 seeds.
    #[test]
    fn cn0_estimators_against_truth() {
        let kinds = [
            Cn0EstimatorKind::Nwpr,
            Cn0EstimatorKind::M2m4,
            Cn0EstimatorKind::Snv,
            Cn0EstimatorKind::Coherent,
        ];
        for seed in 0..3 {
            for kind in kinds {
                let mut e = Cn0Estimator::new(kind, 100, 20, 1e-3);
                let mut est = Vec::new();
                run(seed, 40.0, 0.0, 2000, |o| {
                    est.extend(e.push(o.prompt, o.noise))
                });
                assert_eq!(est.len(), 20);
                let mean_db = hz_to_dbhz(est.iter().sum::<f64>() / est.len() as f64);
                let tol = if kind == Cn0EstimatorKind::Coherent {
                    0.2
                } else {
                    0.6
                };
                assert!((mean_db - 40.0).abs() < tol, "{kind:?}: {mean_db}");
            }
            let mut coh = Cn0Estimator::new(Cn0EstimatorKind::Coherent, 2000, 1, 1e-3);
            let mut m2m4 = Cn0Estimator::new(Cn0EstimatorKind::M2m4, 2000, 1, 1e-3);
            let (mut a, mut b) = (Vec::new(), Vec::new());
            run(seed, 8.0, 0.0, 40_000, |o| {
                a.extend(coh.push(o.prompt, o.noise));
                b.extend(m2m4.push(o.prompt, o.noise));
            });
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            let db = hz_to_dbhz(mean(&a));
            assert!((db - 8.0).abs() < 1.0, "coherent at 8 dB-Hz: {db}");
            // M2M4's spread at 8 dB-Hz, 2 s: its per-window standard deviation exceeds the
            // signal (the oracle's "badly biased / useless" regime).
            let mb = mean(&b);
            let sd = (b.iter().map(|x| (x - mb).powi(2)).sum::<f64>() / b.len() as f64).sqrt();
            assert!(sd > 0.5 * dbhz_to_hz(8.0), "m2m4 sd {sd}");
        }
    }

    /// cos 2phi: ~ cos(2 dphi) scaled by the block SNR; 0 on average on noise alone; a
    /// 45 deg error reads ~0.
    #[test]
    fn phase_lock_indicator() {
        for seed in 0..3 {
            let mut d = PhaseLockDetector::new(20, 20);
            let mut v = Vec::new();
            run(seed, 40.0, 0.0, 2000, |o| v.extend(d.push(o.prompt)));
            let m = v.iter().sum::<f64>() / v.len() as f64;
            assert!(m > 0.95, "{m}");
            let mut v = Vec::new();
            let mut d = PhaseLockDetector::new(20, 20);
            run(seed, 40.0, 0.125, 2000, |o| v.extend(d.push(o.prompt)));
            let m = v.iter().sum::<f64>() / v.len() as f64;
            assert!(m.abs() < 0.1, "45 deg: {m}");
            let mut v = Vec::new();
            let mut d = PhaseLockDetector::new(20, 1);
            run(seed, f64::NEG_INFINITY, 0.0, 20_000, |o| {
                v.extend(d.push(o.prompt))
            });
            let m = v.iter().sum::<f64>() / v.len() as f64;
            assert!(m.abs() < 0.05, "noise: {m}");
        }
    }

    /// Code lock: significant and centred at 8 dB-Hz (coherent, 2 s) and 38 dB-Hz
    /// (noncoherent, 20 ms), also 0.4 chip off; 0.8 chip off (40 dB-Hz) is caught; noise
    /// alone is insignificant beyond the false-alarm rate (and so passes: the C/N0 test
    /// handles absence).
    #[test]
    fn code_lock_detector() {
        let run_code = |seed: u64, cn0_dbhz: f64, dtau: f64, n: usize, d: &mut CodeLockDetector| {
            let mut m = CorrelatorModel::new(1.0, 1e-3, seed, 1).unwrap();
            let err = IntervalErrors {
                code_phase_error_chips: dtau,
                ..Default::default()
            };
            let cn0 = if cn0_dbhz.is_finite() {
                dbhz_to_hz(cn0_dbhz)
            } else {
                0.0
            };
            let mut v = Vec::new();
            for _ in 0..n {
                let o = m.correlate(&err, cn0, 1.0);
                v.extend(d.push(o.early, o.prompt, o.late, o.noise));
            }
            v
        };
        for seed in 0..3 {
            let v = run_code(
                seed,
                8.0,
                0.0,
                20_000,
                &mut CodeLockDetector::new(2000, true, 1e-3, 1.0),
            );
            assert!(v.iter().filter(|x| x.significant).count() >= 6, "{v:?}");
            assert!(v.iter().all(|x| x.passed()));
            let v = run_code(
                seed,
                38.0,
                0.0,
                2000,
                &mut CodeLockDetector::new(20, false, 1e-3, 1.0),
            );
            assert!(v.iter().filter(|x| x.significant).count() >= 95);
            assert!(v.iter().all(|x| x.passed()));
            let v = run_code(
                seed,
                40.0,
                0.8,
                2000,
                &mut CodeLockDetector::new(20, false, 1e-3, 1.0),
            );
            assert!(v.iter().filter(|x| !x.centred).count() >= 97);
            let caught = v.iter().filter(|x| !x.passed()).count();
            assert!(caught >= 95, "off-centre caught in {caught} of 100 windows");
            let v = run_code(
                seed,
                f64::NEG_INFINITY,
                0.0,
                20_000,
                &mut CodeLockDetector::new(20, false, 1e-2, 1.0),
            );
            let fa = v.iter().filter(|x| x.significant).count();
            // Pfa 1e-2 per correlator, the strongest of three: <= 3 %.
            assert!(fa < 50, "false alarms {fa} of 1000");
        }
        assert!((normal_upper_quantile(0.02275) - 2.0).abs() < 1e-3);
        let mut l = LockCounter::new(2);
        assert!(!l.record(false) && !l.record(true) && !l.record(false) && !l.record(false));
        assert!(l.record(false));
    }
}
