//! Acquisition and reacquisition: a time, cost and detection model of the code x Doppler
//! search, not a simulated search over correlator outputs.
//!
//! ## The model
//! - **Cells.** Code cells of `code_cell_chips` (0.5 chip) over the whole code (cold search)
//!   or over `+-U_code` around the predicted code phase (reacquisition); Doppler bins of
//!   `doppler_bin_hz` over `+-U_f` around the predicted Doppler. `cells = code_cells x
//!   doppler_bins`, the grid centred on the prediction.
//! - **Dwell and time.** Each cell is integrated coherently over `coherent_s` and summed
//!   noncoherently `noncoherent_sums` times: `dwell = coherent_s x noncoherent_sums`. The
//!   engine processes `parallel_code_cells` code cells of one Doppler bin per dwell (an FFT
//!   over one code period processes all of them), so a pass takes
//!   `ceil(code_cells / parallel_code_cells) x doppler_bins` dwells. The channel runs no
//!   correlators while searching; the pass's time passes epoch by epoch.
//! - **Detection.** At the end of a pass the receiver takes the best cell above the threshold
//!   (max search). The statistic of a cell is `S = sum_n |z_n|^2` (unit noise variance per
//!   component), `chi^2` with `2N` degrees of freedom, non-central with
//!   `lambda = N A^2 R(dtau)^2 sinc^2(pi df T)`, where `dtau`, `df` are the true signal's
//!   offsets from the centre of the cell it falls in (from the truth, so the straddle loss is
//!   the actual one, not an average) and `A^2 = 2 (C/N0)_eff T` with the pass's mean
//!   (C/N0)_eff. The threshold gives `false_alarm_per_cell` on noise ([`detection_threshold`]),
//!   `Pd` is the non-central tail ([`detection_probability`]; a Poisson mixture of central
//!   tails, exact). One Bernoulli draw decides detection; a false alarm somewhere among the
//!   other cells (`1 - (1 - Pfa)^(cells - 1)`) costs `verify_s` when there is no detection.
//!   A signal outside the window cannot be detected.
//! - **Result.** On detection the NCOs are set to the cell's centre: the pull-in starts with
//!   the residual `dtau` (<= 0.25 chip) and `df` (<= 125 Hz, inside the FLL's +-250 Hz).
//! - **Windows.** Cold: the whole code and `+-cold_doppler_halfwidth_hz`. Reacquisition
//!   around the NCOs' open-loop prediction, with an uncertainty that grows with the time `t`
//!   since the loss: aided (valid aiding steers the carrier NCO) `U_f = U_f0 + v_err / lambda`,
//!   `U_code = U_c0 + v_err t / chip`; unaided (the NCO holds its last Doppler) `U_f = U_f0 +
//!   a_max t / lambda`, `U_code = U_c0 + (U_f0 lambda t + a_max t^2 / 2) / chip`; both capped
//!   at the cold window. `a_max` is the dynamics bound (50 g), `v_err` the aiding's velocity
//!   error bound.
//!
//! Simplifications: the truth is evaluated at the end of the pass (the dynamics during a
//! pass, 0.4 s cold, are not smeared over the cells); neighbouring cells' partial
//! correlation is ignored; the code-period count (the millisecond ambiguity) of a cold
//! acquisition is taken from the truth (in a receiver it comes from the overlay sync and the
//! navigation message's time tag).

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::correlator::{bpsk_autocorrelation, sinc};

/// Search settings. Defaults: 1 ms x 10 noncoherent, Pfa 1e-6 per cell, 0.5 chip x 250 Hz
/// cells, 20,460 code cells per dwell (one L3OC / L5 code period at 0.5 chip), 20 ms to
/// verify a false alarm, cold +-6 kHz; reacquisition +-3 chips and +-250 Hz growing with 50 g
/// unaided or 0.5 m/s aided.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchConfig {
    /// Coherent integration per dwell step, s.
    pub coherent_s: f64,
    /// Noncoherent sums per dwell.
    pub noncoherent_sums: u32,
    /// False-alarm probability per cell.
    pub false_alarm_per_cell: f64,
    /// Code cell, chips.
    pub code_cell_chips: f64,
    /// Doppler bin, Hz.
    pub doppler_bin_hz: f64,
    /// Code cells processed in parallel per dwell.
    pub parallel_code_cells: u32,
    /// Time lost verifying (and rejecting) a false alarm, s.
    pub verify_s: f64,
    /// Half-width of the cold Doppler search around its centre, Hz.
    pub cold_doppler_halfwidth_hz: f64,
    /// Code half-width of a reacquisition right after the loss, chips.
    pub reacq_code_halfwidth_chips: f64,
    /// Doppler half-width of a reacquisition right after the loss, Hz.
    pub reacq_doppler_halfwidth_hz: f64,
    /// Dynamics bound for the growth of an unaided prediction's uncertainty, m/s^2.
    pub reacq_dynamics_accel_mps2: f64,
    /// Bound on the aiding's LOS velocity error for an aided prediction, m/s.
    pub reacq_aided_velocity_error_mps: f64,
}

impl Default for SearchConfig {
    fn default() -> Self {
        SearchConfig {
            coherent_s: 1e-3,
            noncoherent_sums: 10,
            false_alarm_per_cell: 1e-6,
            code_cell_chips: 0.5,
            doppler_bin_hz: 250.0,
            parallel_code_cells: 20_460,
            verify_s: 0.02,
            cold_doppler_halfwidth_hz: 6_000.0,
            reacq_code_halfwidth_chips: 3.0,
            reacq_doppler_halfwidth_hz: 250.0,
            reacq_dynamics_accel_mps2: 490.0,
            reacq_aided_velocity_error_mps: 0.5,
        }
    }
}

/// Kind of search.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SearchKind {
    /// The whole code and the cold Doppler window.
    Cold,
    /// Around the prediction after a loss of lock.
    Reacquisition,
}

/// The searched region around the prediction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchWindow {
    /// Code half-width, chips; `None` for the whole code.
    pub code_halfwidth_chips: Option<f64>,
    /// Doppler half-width, Hz.
    pub doppler_halfwidth_hz: f64,
}

/// Time and size of one pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchCost {
    /// Code cells of the window.
    pub code_cells: u64,
    /// Doppler bins of the window.
    pub doppler_bins: u64,
    /// Code cells x Doppler bins.
    pub cells: u64,
    /// One dwell, s.
    pub dwell_s: f64,
    /// Dwells per pass.
    pub dwells: u64,
    /// One pass, s.
    pub pass_s: f64,
}

/// The cost of searching `window` of a code of `code_length_chips`.
pub fn search_cost(
    cfg: &SearchConfig,
    window: &SearchWindow,
    code_length_chips: f64,
) -> SearchCost {
    let code_cells = match window.code_halfwidth_chips {
        None => (code_length_chips / cfg.code_cell_chips).ceil() as u64,
        Some(u) => {
            let full = (code_length_chips / cfg.code_cell_chips).ceil() as u64;
            (2 * (u / cfg.code_cell_chips).ceil() as u64 + 1).min(full)
        }
    };
    let doppler_bins = 2 * (window.doppler_halfwidth_hz / cfg.doppler_bin_hz).ceil() as u64 + 1;
    let dwell_s = cfg.coherent_s * f64::from(cfg.noncoherent_sums);
    let dwells = code_cells.div_ceil(u64::from(cfg.parallel_code_cells.max(1))) * doppler_bins;
    SearchCost {
        code_cells,
        doppler_bins,
        cells: code_cells * doppler_bins,
        dwell_s,
        dwells,
        pass_s: dwells as f64 * dwell_s,
    }
}

/// The cold window: the whole code, `+-cold_doppler_halfwidth_hz`.
pub fn cold_window(cfg: &SearchConfig) -> SearchWindow {
    SearchWindow {
        code_halfwidth_chips: None,
        doppler_halfwidth_hz: cfg.cold_doppler_halfwidth_hz,
    }
}

/// The reacquisition window `since_loss_s` after a loss of lock (growth model in the module
/// doc), for a carrier of `wavelength_m`, chips of `chip_m` and a code of
/// `code_length_chips`; `aided`: valid aiding steers the prediction.
pub fn reacquisition_window(
    cfg: &SearchConfig,
    since_loss_s: f64,
    aided: bool,
    wavelength_m: f64,
    chip_m: f64,
    code_length_chips: f64,
) -> SearchWindow {
    let t = since_loss_s.max(0.0);
    let (uf, uc) = if aided {
        let v = cfg.reacq_aided_velocity_error_mps;
        (
            cfg.reacq_doppler_halfwidth_hz + v / wavelength_m,
            cfg.reacq_code_halfwidth_chips + v * t / chip_m,
        )
    } else {
        let a = cfg.reacq_dynamics_accel_mps2;
        let uf0 = cfg.reacq_doppler_halfwidth_hz;
        (
            uf0 + a * t / wavelength_m,
            cfg.reacq_code_halfwidth_chips + (uf0 * wavelength_m * t + 0.5 * a * t * t) / chip_m,
        )
    };
    SearchWindow {
        code_halfwidth_chips: (uc < 0.5 * code_length_chips).then_some(uc),
        doppler_halfwidth_hz: uf.min(cfg.cold_doppler_halfwidth_hz),
    }
}

/// `P(chi^2_{2n} > x)` for `n >= 1` (the regularised upper incomplete gamma `Q(n, x/2)`).
pub fn chi2_upper_tail(x: f64, n: u32) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let h = 0.5 * x;
    let mut term = (-h).exp();
    let mut sum = term;
    for k in 1..n {
        term *= h / f64::from(k);
        sum += term;
    }
    sum.min(1.0)
}

/// Threshold on `S = sum_{n=1}^{N} |z_n|^2` for a false-alarm probability `pfa` per cell.
pub fn detection_threshold(pfa: f64, n: u32) -> f64 {
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while chi2_upper_tail(hi, n) > pfa {
        hi *= 2.0;
    }
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if chi2_upper_tail(mid, n) > pfa {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Per-dwell-step signal power `|s|^2 = 2 (C/N0) T R(dtau)^2 sinc^2(pi df T)` of a cell whose
/// centre is off the signal by `code_offset_chips` and `doppler_offset_hz`.
pub fn cell_signal_power(
    cn0_hz: f64,
    coherent_s: f64,
    code_offset_chips: f64,
    doppler_offset_hz: f64,
) -> f64 {
    let r = bpsk_autocorrelation(code_offset_chips)
        * sinc(std::f64::consts::PI * doppler_offset_hz * coherent_s);
    2.0 * cn0_hz * coherent_s * r * r
}

/// `P(S > threshold)` for `S` non-central `chi^2_{2N}` with non-centrality `N |s|^2`: the
/// Poisson mixture `sum_j Pois(j; lambda/2) Q(N + j, threshold/2)`, every term in logs (no
/// underflow at any SNR).
pub fn detection_probability(signal_power: f64, n: u32, threshold: f64) -> f64 {
    let mu = 0.5 * f64::from(n) * signal_power.max(0.0);
    let x = 0.5 * threshold;
    if x <= 0.0 {
        return 1.0;
    }
    let ln_x = x.ln();
    // q = Q(n, x) = sum_{k < n} e^-x x^k / k!; ln_fact = ln((n - 1)!).
    let (mut q, mut ln_fact) = (0.0, 0.0);
    for k in 0..n {
        if k > 0 {
            ln_fact += f64::from(k).ln();
        }
        q += (-x + f64::from(k) * ln_x - ln_fact).exp();
    }
    if mu == 0.0 {
        return q.min(1.0);
    }
    let ln_mu = mu.ln();
    let jmax = (mu + 12.0 * mu.sqrt() + 40.0) as u32;
    let (mut sum, mut ln_jfact) = (0.0, 0.0);
    for j in 0..=jmax {
        if j > 0 {
            let k = n + j - 1;
            ln_fact += f64::from(k).ln();
            q += (-x + f64::from(k) * ln_x - ln_fact).exp();
            ln_jfact += f64::from(j).ln();
        }
        let w = (-mu + f64::from(j) * ln_mu - ln_jfact).exp();
        sum += w * q.min(1.0);
    }
    sum.min(1.0)
}

/// One search pass in progress.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchPass {
    /// Cold or reacquisition.
    pub kind: SearchKind,
    /// The searched region.
    pub window: SearchWindow,
    /// Its size and time.
    pub cost: SearchCost,
    epochs_total: u64,
    epochs_done: u64,
    cn0_sum_hz: f64,
}

impl SearchPass {
    /// A pass over `window` at epochs of `t_s` (plus `extra_s`, a false-alarm verification
    /// carried over from the previous pass).
    pub fn new(
        kind: SearchKind,
        cfg: &SearchConfig,
        window: SearchWindow,
        code_length_chips: f64,
        t_s: f64,
        extra_s: f64,
    ) -> Self {
        let cost = search_cost(cfg, &window, code_length_chips);
        let epochs_total = ((cost.pass_s + extra_s) / t_s).round().max(1.0) as u64;
        SearchPass {
            kind,
            window,
            cost,
            epochs_total,
            epochs_done: 0,
            cn0_sum_hz: 0.0,
        }
    }

    /// One epoch of searching at (C/N0)_eff `cn0_eff_hz`; `true` when the pass completes.
    pub fn step(&mut self, cn0_eff_hz: f64) -> bool {
        self.epochs_done += 1;
        self.cn0_sum_hz += cn0_eff_hz;
        self.epochs_done >= self.epochs_total
    }

    /// Epochs this pass takes (including a carried-over verification).
    pub fn epochs_total(&self) -> u64 {
        self.epochs_total
    }

    /// Mean (C/N0)_eff over the epochs so far, Hz.
    pub fn mean_cn0_hz(&self) -> f64 {
        self.cn0_sum_hz / (self.epochs_done.max(1) as f64)
    }
}

/// The outcome of a pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchOutcome {
    /// The true cell crossed the threshold.
    pub detected: bool,
    /// A false alarm was verified and rejected (costs `verify_s` on the next pass).
    pub false_alarm: bool,
    /// The truth fell inside the window.
    pub in_window: bool,
    /// Correction from the predicted code phase to the detected cell's centre, chips.
    pub code_correction_chips: f64,
    /// Correction from the predicted Doppler to the detected bin's centre, Hz.
    pub doppler_correction_hz: f64,
    /// Detection probability of the true cell in this pass.
    pub pd: f64,
}

/// Decides a completed pass from the truth's offsets from the prediction:
/// `code_error_chips` (true minus predicted; reduced modulo the code for a whole-code
/// search) and `doppler_error_hz`.
pub fn evaluate_pass<R: Rng>(
    cfg: &SearchConfig,
    pass: &SearchPass,
    code_length_chips: f64,
    code_error_chips: f64,
    doppler_error_hz: f64,
    rng: &mut R,
) -> SearchOutcome {
    let dc = cfg.code_cell_chips;
    let df = cfg.doppler_bin_hz;
    let half_bins = (pass.cost.doppler_bins / 2) as f64;
    let m = (doppler_error_hz / df).round();
    let mut in_window = m.abs() <= half_bins;
    let doppler_residual = doppler_error_hz - m * df;
    let (code_correction, code_residual) = match pass.window.code_halfwidth_chips {
        None => {
            let d = code_error_chips.rem_euclid(code_length_chips);
            let i = (d / dc).round();
            let mut corr = i * dc;
            if corr >= code_length_chips - 0.5 * dc {
                corr -= code_length_chips;
            }
            let mut res = d - i * dc;
            if res > 0.5 * code_length_chips {
                res -= code_length_chips;
            }
            (corr, res)
        }
        Some(_) => {
            let half = (pass.cost.code_cells / 2) as f64;
            let i = (code_error_chips / dc).round();
            in_window &= i.abs() <= half;
            (i * dc, code_error_chips - i * dc)
        }
    };
    let thr = detection_threshold(cfg.false_alarm_per_cell, cfg.noncoherent_sums);
    let pd = if in_window {
        let s = cell_signal_power(
            pass.mean_cn0_hz(),
            cfg.coherent_s,
            code_residual,
            doppler_residual,
        );
        detection_probability(s, cfg.noncoherent_sums, thr)
    } else {
        0.0
    };
    // Fixed draw order: detection, then false alarm.
    let u_det: f64 = rng.random();
    let u_fa: f64 = rng.random();
    let detected = u_det < pd;
    let p_fa =
        1.0 - (1.0 - cfg.false_alarm_per_cell).powf(pass.cost.cells.saturating_sub(1) as f64);
    SearchOutcome {
        detected,
        false_alarm: !detected && u_fa < p_fa,
        in_window,
        code_correction_chips: code_correction,
        doppler_correction_hz: m * df,
        pd,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tracking::correlator::{CorrelatorModel, IntervalErrors, dbhz_to_hz};
    use navbox_common::rng;

    #[test]
    fn cost_of_cold_and_reacquisition_passes() {
        let cfg = SearchConfig::default();
        let cold = search_cost(
            &cfg,
            &SearchWindow {
                code_halfwidth_chips: None,
                doppler_halfwidth_hz: 6000.0,
            },
            10_230.0,
        );
        assert_eq!((cold.code_cells, cold.doppler_bins), (20_460, 49));
        assert_eq!(cold.dwells, 49);
        assert!((cold.pass_s - 0.49).abs() < 1e-12);
        let re = search_cost(
            &cfg,
            &SearchWindow {
                code_halfwidth_chips: Some(3.0),
                doppler_halfwidth_hz: 250.0,
            },
            10_230.0,
        );
        assert_eq!((re.code_cells, re.doppler_bins, re.cells), (13, 3, 39));
        assert!((re.pass_s - 0.03).abs() < 1e-12);
    }

    #[test]
    fn threshold_and_tails() {
        // chi^2_2 tail is exp(-x/2).
        assert!((chi2_upper_tail(4.0, 1) - (-2.0f64).exp()).abs() < 1e-15);
        let t = detection_threshold(1e-6, 10);
        assert!((chi2_upper_tail(t, 10) / 1e-6 - 1.0).abs() < 1e-6);
        // Pd -> Pfa with no signal, -> 1 with a strong one, monotone between.
        assert!((detection_probability(0.0, 10, t) / 1e-6 - 1.0).abs() < 1e-6);
        assert!(detection_probability(50.0, 10, t) > 1.0 - 1e-12);
        let mut prev = 0.0;
        for k in 0..60 {
            let p = detection_probability(0.1 * k as f64, 10, t);
            assert!(p >= prev - 1e-15);
            prev = p;
        }
        // Large SNR: no underflow, and the mean of the statistic (2N + lambda) sits at Pd ~ 0.5.
        let p = detection_probability(1000.0, 10, 10_020.0);
        assert!((p - 0.5).abs() < 0.03, "{p}");
    }

    /// The detection probability of the model against a Monte Carlo of the same statistic on
    /// the correlator model's prompt (offset cells, two C/N0), 3 seeds: within 0.03.
    #[test]
    fn detection_probability_matches_correlator_monte_carlo() {
        let n = 10;
        let thr = detection_threshold(1e-3, n);
        for seed in 0..3 {
            let mut m = CorrelatorModel::new(1.0, 1e-3, seed, 2).unwrap();
            for (cn0_dbhz, dtau, df) in [(30.0, 0.2, 80.0), (33.0, 0.25, 125.0), (28.0, 0.0, 0.0)] {
                let err = IntervalErrors {
                    code_phase_error_chips: dtau,
                    carrier_phase_error_cyc: 0.3,
                    doppler_error_hz: df,
                };
                let cn0 = dbhz_to_hz(cn0_dbhz);
                let trials = 3000;
                let mut hits = 0;
                for _ in 0..trials {
                    let mut s = 0.0;
                    for _ in 0..n {
                        s += m.correlate(&err, cn0, 1.0).prompt.power();
                    }
                    hits += (s > thr) as u32;
                }
                let pd = detection_probability(cell_signal_power(cn0, 1e-3, dtau, df), n, thr);
                let mc = f64::from(hits) / f64::from(trials);
                assert!((mc - pd).abs() < 0.03, "{cn0_dbhz} dB-Hz: MC {mc} vs {pd}");
            }
        }
    }

    #[test]
    fn pass_outcome_uses_the_cell_the_truth_falls_in() {
        let cfg = SearchConfig::default();
        let mut r = rng::stream(1, "test.tracking.search", 0);
        let w = SearchWindow {
            code_halfwidth_chips: Some(3.0),
            doppler_halfwidth_hz: 250.0,
        };
        let mut pass = SearchPass::new(SearchKind::Reacquisition, &cfg, w, 10_230.0, 1e-3, 0.0);
        while !pass.step(dbhz_to_hz(45.0)) {}
        assert_eq!(pass.epochs_total(), 30);
        let o = evaluate_pass(&cfg, &pass, 10_230.0, 1.3, -160.0, &mut r);
        assert!(o.detected && o.in_window);
        assert_eq!(
            (o.code_correction_chips, o.doppler_correction_hz),
            (1.5, -250.0)
        );
        let o = evaluate_pass(&cfg, &pass, 10_230.0, 4.0, 0.0, &mut r);
        assert!(!o.in_window && !o.detected);
        // Whole code: the error wraps.
        let cold = SearchWindow {
            code_halfwidth_chips: None,
            doppler_halfwidth_hz: 6000.0,
        };
        let pass = SearchPass::new(SearchKind::Cold, &cfg, cold, 10_230.0, 1e-3, 0.0);
        let o = evaluate_pass(&cfg, &pass, 10_230.0, -0.1, 10.0, &mut r);
        assert!(o.in_window);
        assert!((o.code_correction_chips - 0.0).abs() < 1e-12);
        let o = evaluate_pass(&cfg, &pass, 10_230.0, 10_229.9, 10.0, &mut r);
        assert!(
            (o.code_correction_chips - 0.0).abs() < 1e-9,
            "{}",
            o.code_correction_chips
        );
    }
}
