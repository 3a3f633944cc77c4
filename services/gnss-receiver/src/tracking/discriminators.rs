//! Discriminators: carrier phase (PLL), carrier frequency (FLL) and code phase (DLL), from
//! correlator outputs normalised to unit noise variance per component
//! ([`super::correlator`]).
//!
//! Units: phase errors in cycles (`_cyc`), frequency errors in Hz, code errors in chips. Every
//! error is *true minus replica* (positive: the signal leads the NCO), so the loops add it.
//!
//! ## PLL
//! - [`pll_atan2_cyc`]: `atan2(Q, I) / 2 pi`, the pure-PLL discriminator of a pilot after
//!   overlay wipe-off: linear over +-180 deg at high SNR (Kaplan & Hegarty 2nd ed.
//!   ch. 5, PLL discriminator table). At low per-epoch SNR `rho = C/N0 T` its slope collapses to
//!   `K(rho) = 1 - exp(-rho) + sqrt(pi rho) erfc(sqrt(rho))` ([`atan2_gain`], derived below),
//!   ~ `sqrt(pi rho)` for `rho << 1`: 0.46 at 20 dB-Hz, 0.31 at 16, 0.17 at 10 (T = 1 ms),
//!   under the 1/(a3 b3) = 0.379 that Kaplan's 3rd-order loop needs (tracking oracle trap 4).
//!   Derivation: the phase `theta` of `A e^{j phi} + n` has a density `p(theta - phi)`, so
//!   `dE[theta]/dphi = -int theta p'(theta) dtheta = 1 - 2 pi p(pi)`, and `p(pi)` (the
//!   Rician phase density opposite the signal) is closed form.
//! - [`pll_atan2_normalised_cyc`]: atan2 divided by `K(rho_hat)`: unit gain, but its noise is
//!   still ~2.1x the linear discriminator's at `rho << 1` (`(pi^2/3) / (pi rho)` against
//!   `1 / (2 rho)` rad^2).
//! - [`pll_costas_cyc`]: `atan(Q / I) / 2 pi`, insensitive to data bits and to an un-wiped
//!   overlay code, +-90 deg (Kaplan's PLL table); squaring loss `1 + 1/(2 T C/N0)`.
//! - [`pll_coherent_normalised_cyc`]: `Q / A_hat / 2 pi` with `A_hat` the prompt amplitude
//!   estimated by the channel (the magnitude of a long average of the wiped prompt). `E[Q] =
//!   A sin(dphi)`, so the gain is `A / A_hat` ~ 1 at every SNR and the noise is the linear
//!   `1 / (2 rho)` rad^2: no squaring loss and no low-SNR gain collapse. **This is the
//!   default for pilots** (tracking oracle: ~3 dB more J/S than normalised atan2 in both
//!   regimes, 48.9 against 45.8 dB unaided at 42 Hz, 67.7 against 64.9 dB aided at 1 Hz).
//!   Its S-curve is `sin(dphi)`: restoring over +-180 deg like atan2, with lower gain far
//!   from lock, which only matters in pull-in (where the channel uses Costas).
//! - [`pll_decision_directed_cyc`]: `Q sign(I) / A_hat`, the same for data signals.
//!
//! ## FLL
//! Cross and dot products of two consecutive prompts (Kaplan's FLL table):
//! [`fll_atan2_hz`] (`atan2(cross, dot) / (2 pi T)`, +-1/(2T)) for wiped pilots and
//! [`fll_atan_hz`] (`atan(cross / dot) / (2 pi T)`, +-1/(4T) = +-250 Hz at 1 ms) when a data
//! bit or overlay chip may flip between the two.
//!
//! ## DLL
//! Triangle correlation, early/late at +-D/2 (D <= 1 chip), linear for |dtau| <= D/2:
//! - [`dll_coherent_chips`]: `(I_E - I_L) / (2 A_hat)` (pilot, PLL locked):
//!   `sigma^2 = Bn D / (2 C/N0)` chip^2 (tracking oracle).
//! - [`dll_emlp_chips`]: `(|E|^2 - |L|^2) / (4 (1 - D/2) A_hat^2)`, noncoherent early minus
//!   late power (Kaplan's DLL table) normalised by the estimated prompt power: unit gain at
//!   every SNR and the oracle's squaring loss `1 + 2 / ((2 - D) T C/N0)`. Normalising by the
//!   interval's own `|E|^2 + |L|^2` instead (the textbook "normalised" form) puts the noise
//!   floor in the gain: at 35 dB-Hz and D = 1 the slope is 0.44, the loop narrows and its
//!   jitter reads ~25 % below the formula.
//! - [`dll_emle_normalised_chips`]: `(1 - D/2) (|E| - |L|) / (|E| + |L|)`, the envelope
//!   normalised by itself: needs no amplitude, so it is the pull-in's discriminator (where
//!   the SNR is high and the amplitude estimate not yet settled).

use crate::gnss::stats::ln_gamma;
use std::f64::consts::{PI, TAU};

/// One correlator's in-phase and quadrature output (unit noise variance per component).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Iq {
    /// In-phase.
    pub i: f64,
    /// Quadrature.
    pub q: f64,
}

impl Iq {
    /// `(i, q)`.
    pub const fn new(i: f64, q: f64) -> Self {
        Iq { i, q }
    }
    /// `I^2 + Q^2`.
    pub fn power(self) -> f64 {
        self.i * self.i + self.q * self.q
    }
    /// `sqrt(I^2 + Q^2)`.
    pub fn magnitude(self) -> f64 {
        self.i.hypot(self.q)
    }
    /// Both components times `s` (symbol wipe-off with `s = +-1`).
    #[must_use]
    pub fn scaled(self, s: f64) -> Self {
        Iq::new(self.i * s, self.q * s)
    }
}

/// Pure-PLL discriminator `atan2(Q, I) / 2 pi`, cycles in (-0.5, 0.5].
pub fn pll_atan2_cyc(prompt: Iq) -> f64 {
    prompt.q.atan2(prompt.i) / TAU
}

/// Costas discriminator `atan(Q / I) / 2 pi`, cycles in [-0.25, 0.25].
pub fn pll_costas_cyc(prompt: Iq) -> f64 {
    if prompt.i == 0.0 {
        return if prompt.q >= 0.0 { 0.25 } else { -0.25 };
    }
    (prompt.q / prompt.i).atan() / TAU
}

/// Amplitude-normalised coherent discriminator `Q / A_hat / 2 pi`, cycles (unbounded; mean
/// `(A / A_hat) sin(2 pi dphi) / 2 pi`). `amplitude` is the estimated prompt amplitude in
/// noise-sigma units, > 0.
pub fn pll_coherent_normalised_cyc(prompt: Iq, amplitude: f64) -> f64 {
    prompt.q / amplitude / TAU
}

/// Decision-directed normalised discriminator `Q sign(I) / A_hat / 2 pi` for data signals,
/// cycles.
pub fn pll_decision_directed_cyc(prompt: Iq, amplitude: f64) -> f64 {
    prompt.q * prompt.i.signum() / amplitude / TAU
}

/// atan2 divided by its small-error gain at the estimated per-epoch SNR `rho = C/N0 T`:
/// unit gain at every SNR, cycles.
pub fn pll_atan2_normalised_cyc(prompt: Iq, rho: f64) -> f64 {
    pll_atan2_cyc(prompt) / atan2_gain(rho).max(1e-3)
}

/// Slope at zero error of `E[atan2(Q, I)]` for per-epoch SNR `rho = C/N0 T` (= A^2 / 2):
/// `1 - exp(-rho) + sqrt(pi rho) erfc(sqrt(rho))` (derivation in the module doc).
/// 0.462 at 20 dB-Hz and 0.314 at 16 dB-Hz for T = 1 ms (the oracle's 0.45 / 0.30);
/// -> `sqrt(pi rho)` as rho -> 0, -> 1 as rho -> infinity.
pub fn atan2_gain(rho: f64) -> f64 {
    if rho <= 0.0 {
        return 0.0;
    }
    let s = rho.sqrt();
    1.0 - (-rho).exp() + (PI * rho).sqrt() * erfc(s)
}

/// `E[cos(n theta)]` for `theta` the phase of `A + noise` (unit variance per component,
/// per-epoch SNR `rho = A^2 / 2`, true phase 0): the Rician phase's Fourier coefficients,
/// `Gamma(n/2 + 1) / n! rho^(n/2) 1F1(n/2; n + 1; -rho)`, computed through Kummer's
/// transformation `e^-rho 1F1(n/2 + 1; n + 1; rho)` (a series of positive terms).
pub fn rician_phase_moment(n: u32, rho: f64) -> f64 {
    if n == 0 {
        return 1.0;
    }
    if rho <= 0.0 {
        return 0.0;
    }
    if rho > 200.0 {
        // The series' terms peak near k = rho (e^rho overflows); the phase is Gaussian
        // there, variance 1 / (2 rho): E[cos n theta] = exp(-n^2 / (4 rho)) to O(rho^-2).
        return (-f64::from(n * n) / (4.0 * rho)).exp();
    }
    let (a, b) = (0.5 * f64::from(n) + 1.0, f64::from(n) + 1.0);
    // 1F1(a; b; rho) = sum_k (a)_k / (b)_k rho^k / k!
    let (mut term, mut sum, mut k) = (1.0f64, 1.0f64, 0.0f64);
    loop {
        term *= (a + k) / (b + k) * rho / (k + 1.0);
        sum += term;
        k += 1.0;
        if term <= 1e-17 * sum || k > 10_000.0 {
            break;
        }
    }
    // Gamma(n/2 + 1) / Gamma(n + 1) rho^(n/2) e^-rho, in logarithms.
    let log = ln_gamma(0.5 * f64::from(n) + 1.0) - ln_gamma(f64::from(n) + 1.0)
        + 0.5 * f64::from(n) * rho.ln()
        - rho;
    log.exp() * sum
}

/// Closed-form output variance (rad^2) of the PLL discriminators at zero phase error for
/// per-epoch SNR `rho = C/N0 T` (noise only; the tracking oracle's comparison):
/// - atan2: `E[theta^2] = pi^2/3 + 4 sum_n (-1)^n E[cos n theta] / n^2` (the Fourier series
///   of `theta^2` on `(-pi, pi]`), `1/(2 rho)` at a high SNR, `pi^2/3` (uniform) at none;
/// - normalised atan2: that over `K(rho)^2` ([`atan2_gain`]);
/// - Costas `atan(Q/I)`, the phase folded to `(-pi/2, pi/2]`: a quarter of the same series
///   for `2 theta`, `E[cos 2n theta]`;
/// - `Q / A` with the amplitude known: exactly `1 / (2 rho)`.
pub fn discriminator_noise_variance_rad2(d: PllDiscriminator, pilot: bool, rho: f64) -> f64 {
    let series = |double: bool| {
        let mut s = PI * PI / 3.0;
        for n in 1..=400u32 {
            let m = rician_phase_moment(if double { 2 * n } else { n }, rho);
            let sign = if n % 2 == 0 { 1.0 } else { -1.0 };
            s += 4.0 * sign * m / f64::from(n * n);
            if m < 1e-18 {
                break;
            }
        }
        s
    };
    match (d, pilot) {
        (PllDiscriminator::Atan2, true) => series(false),
        (PllDiscriminator::NormalisedAtan2, true) => {
            series(false) / atan2_gain(rho).max(1e-3).powi(2)
        }
        (PllDiscriminator::NormalisedCoherent, _) => 1.0 / (2.0 * rho),
        _ => 0.25 * series(true),
    }
}

/// Complementary error function, |error| < 1e-13 over the reals (power series of erf below
/// 2.5, continued fraction of erfc above).
pub fn erfc(x: f64) -> f64 {
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    if x < 2.5 {
        // erf(x) = 2/sqrt(pi) sum (-1)^n x^(2n+1) / (n! (2n+1))
        let x2 = x * x;
        let mut term = x; // (-1)^n x^(2n+1) / n!
        let mut sum = x;
        let mut n = 0.0;
        loop {
            n += 1.0;
            term *= -x2 / n;
            let add = term / (2.0 * n + 1.0);
            sum += add;
            if add.abs() <= 1e-17 * sum.abs() {
                break;
            }
        }
        1.0 - 2.0 / PI.sqrt() * sum
    } else {
        // erfc(x) = exp(-x^2)/sqrt(pi) / (x + (1/2)/(x + 1/(x + (3/2)/(x + 2/(x + ...)))))
        let mut f = x;
        for k in (1..=60).rev() {
            f = x + 0.5 * k as f64 / f;
        }
        (-x * x).exp() / PI.sqrt() / f
    }
}

/// FLL discriminator `atan2(cross, dot) / (2 pi T)`, Hz, for two consecutive prompts of a
/// wiped pilot: +-1/(2T).
pub fn fll_atan2_hz(previous: Iq, current: Iq, t_s: f64) -> f64 {
    let cross = previous.i * current.q - current.i * previous.q;
    let dot = previous.i * current.i + previous.q * current.q;
    cross.atan2(dot) / (TAU * t_s)
}

/// FLL discriminator `atan(cross / dot) / (2 pi T)`, Hz, insensitive to a sign flip between
/// the two prompts (data bit, overlay chip): +-1/(4T).
pub fn fll_atan_hz(previous: Iq, current: Iq, t_s: f64) -> f64 {
    let cross = previous.i * current.q - current.i * previous.q;
    let dot = previous.i * current.i + previous.q * current.q;
    if dot == 0.0 {
        return 0.0;
    }
    (cross / dot).atan() / (TAU * t_s)
}

/// Coherent DLL discriminator `(I_E - I_L) / (2 A_hat)`, chips; unit slope for
/// |dtau| <= D/2 (triangle correlation, D <= 1 chip).
pub fn dll_coherent_chips(early: Iq, late: Iq, amplitude: f64) -> f64 {
    (early.i - late.i) / (2.0 * amplitude)
}

/// Noncoherent early-minus-late power normalised by the estimated prompt amplitude
/// (noise-sigma units): `(|E|^2 - |L|^2) / (4 (1 - D/2) A_hat^2)`, chips; unit slope for
/// |dtau| <= D/2 (triangle correlation, D <= 1 chip; the noise terms cancel in the mean).
pub fn dll_emlp_chips(early: Iq, late: Iq, spacing_chips: f64, amplitude: f64) -> f64 {
    (early.power() - late.power()) / (4.0 * (1.0 - 0.5 * spacing_chips) * amplitude * amplitude)
}

/// Self-normalised noncoherent early-minus-late envelope
/// `(1 - D/2)(|E| - |L|)/(|E| + |L|)`, chips; unit slope for |dtau| <= D/2 at high SNR
/// (triangle correlation, D <= 1 chip).
pub fn dll_emle_normalised_chips(early: Iq, late: Iq, spacing_chips: f64) -> f64 {
    let (e, l) = (early.magnitude(), late.magnitude());
    let s = e + l;
    if s == 0.0 {
        return 0.0;
    }
    (1.0 - 0.5 * spacing_chips) * (e - l) / s
}

/// The PLL discriminator a channel uses once the pilot's overlay code (or the data signal's
/// bits) are handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PllDiscriminator {
    /// [`pll_atan2_cyc`] (pilots only).
    Atan2,
    /// [`pll_atan2_normalised_cyc`] (pilots only).
    NormalisedAtan2,
    /// [`pll_costas_cyc`].
    Costas,
    /// [`pll_coherent_normalised_cyc`] on pilots, [`pll_decision_directed_cyc`] on data.
    NormalisedCoherent,
}

impl PllDiscriminator {
    /// Phase error, cycles, of a prompt already wiped of any known symbol; `amplitude` the
    /// estimated prompt amplitude and `rho` the estimated C/N0 T.
    pub fn phase_error_cyc(self, prompt: Iq, pilot: bool, amplitude: f64, rho: f64) -> f64 {
        match (self, pilot) {
            (PllDiscriminator::Atan2, true) => pll_atan2_cyc(prompt),
            (PllDiscriminator::NormalisedAtan2, true) => pll_atan2_normalised_cyc(prompt, rho),
            (PllDiscriminator::NormalisedCoherent, true) => {
                pll_coherent_normalised_cyc(prompt, amplitude)
            }
            (PllDiscriminator::NormalisedCoherent, false) => {
                pll_decision_directed_cyc(prompt, amplitude)
            }
            // Data signals: any 360 deg discriminator would follow the bits.
            (PllDiscriminator::Costas | PllDiscriminator::Atan2, _)
            | (PllDiscriminator::NormalisedAtan2, false) => pll_costas_cyc(prompt),
        }
    }
}

/// The DLL discriminator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DllDiscriminator {
    /// [`dll_coherent_chips`] (pilots with the PLL locked); data signals use EMLP.
    Coherent,
    /// [`dll_emlp_chips`].
    NoncoherentEmlp,
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_common::rng;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn erfc_matches_known_values() {
        for (x, v) in [
            (0.0, 1.0),
            (0.5, 0.479_500_122_186_953_5),
            (1.0, 0.157_299_207_050_285_13),
            (2.0, 4.677_734_981_047_266e-3),
            (3.0, 2.209_049_699_858_544e-5),
            (5.0, 1.537_459_794_428_034_8e-12),
            (-1.0, 1.842_700_792_949_715),
        ] {
            let e = erfc(x);
            assert!(
                (e - v).abs() < 1e-13 + 1e-10 * v,
                "erfc({x}) = {e}, want {v}"
            );
        }
    }

    #[test]
    fn noise_free_discriminators_are_exact_in_their_linear_range() {
        let a = 10.0;
        for &phi in &[-0.2, -0.05, 0.0, 0.03, 0.2] {
            let p = Iq::new(a * (TAU * phi).cos(), a * (TAU * phi).sin());
            assert!((pll_atan2_cyc(p) - phi).abs() < 1e-12);
            assert!((pll_costas_cyc(p) - phi).abs() < 1e-12);
            // A data bit flips nothing for Costas.
            assert!((pll_costas_cyc(p.scaled(-1.0)) - phi).abs() < 1e-12);
            let lin = (TAU * phi).sin() / TAU;
            assert!((pll_coherent_normalised_cyc(p, a) - lin).abs() < 1e-12);
            assert!((pll_decision_directed_cyc(p.scaled(-1.0), a) - lin).abs() < 1e-12);
        }
        // FLL: a 40 Hz rotation over 1 ms, and sign flips for the atan form.
        let t = 1e-3;
        let p0 = Iq::new(a, 0.0);
        let w = TAU * 40.0 * t;
        let p1 = Iq::new(a * w.cos(), a * w.sin());
        assert!((fll_atan2_hz(p0, p1, t) - 40.0).abs() < 1e-9);
        assert!((fll_atan_hz(p0, p1.scaled(-1.0), t) - 40.0).abs() < 1e-9);
        // DLL: triangle, D = 1, dtau = 0.2 chip.
        let (d, dtau) = (1.0, 0.2);
        let tri = |x: f64| (1.0 - x.abs()).max(0.0);
        let e = Iq::new(a * tri(dtau - d / 2.0), 0.0);
        let l = Iq::new(a * tri(dtau + d / 2.0), 0.0);
        assert!((dll_coherent_chips(e, l, a) - dtau).abs() < 1e-12);
        assert!((dll_emle_normalised_chips(e, l, d) - dtau).abs() < 1e-12);
        assert!((dll_emlp_chips(e, l, d, a) - dtau).abs() < 1e-12);
        let d = 0.5;
        let e = Iq::new(0.0, a * tri(-0.1 - d / 2.0));
        let l = Iq::new(0.0, a * tri(-0.1 + d / 2.0));
        assert!((dll_emle_normalised_chips(e, l, d) + 0.1).abs() < 1e-12);
        assert!((dll_emlp_chips(e, l, d, a) + 0.1).abs() < 1e-12);
    }

    /// Gain of atan2 against C/N0 by Monte Carlo with common random numbers (the same noise at
    /// +dphi and -dphi, dphi = 0.2 rad), against the closed form K(rho), from rho << 1
    /// (where K ~ sqrt(pi C/N0 T)) to the high-SNR unit gain. The estimate's noise comes from
    /// the rare +-180 deg wraps that *are* the gain loss (`1 - K = 2 pi p(pi)`): each of
    /// 4 seeds within 4.5 %, their mean within 2 %.
    #[test]
    fn atan2_gain_versus_cn0_matches_the_closed_form() {
        let t = 1e-3;
        let phi: f64 = 0.2; // rad
        let seeds = 4;
        for &cn0_dbhz in &[10.0, 16.0, 20.0, 25.0, 35.0, 45.0] {
            let rho = 10f64.powf(cn0_dbhz / 10.0) * t;
            let a = (2.0 * rho).sqrt();
            let k = atan2_gain(rho);
            let mut mean_gain = 0.0;
            for seed in 0..seeds {
                let mut r = rng::stream(seed, "test.tracking.disc-gain", cn0_dbhz as u32);
                let n = 200_000;
                let (mut sum_atan, mut sum_lin) = (0.0, 0.0);
                for _ in 0..n {
                    let ni: f64 = StandardNormal.sample(&mut r);
                    let nq: f64 = StandardNormal.sample(&mut r);
                    let p = |s: f64| Iq::new(a * phi.cos() + ni, s * a * phi.sin() + nq);
                    sum_atan += pll_atan2_cyc(p(1.0)) - pll_atan2_cyc(p(-1.0));
                    sum_lin += pll_coherent_normalised_cyc(p(1.0), a)
                        - pll_coherent_normalised_cyc(p(-1.0), a);
                }
                let gain = |s: f64| s / n as f64 * TAU / (2.0 * phi);
                let g = gain(sum_atan);
                assert!(
                    (g / k - 1.0).abs() < 0.045,
                    "{cn0_dbhz} dB-Hz: atan2 gain {g}, K {k}"
                );
                mean_gain += g / seeds as f64;
                // The normalised coherent discriminator has unit small-error gain at every SNR
                // (sin(phi)/phi here; the common noise cancels exactly).
                assert!((gain(sum_lin) - phi.sin() / phi).abs() < 1e-9);
            }
            assert!(
                (mean_gain / k - 1.0).abs() < 0.02,
                "{cn0_dbhz} dB-Hz: {mean_gain} vs {k}"
            );
        }
        // The closed form: the oracle's 0.45 at 20 dB-Hz and 0.30 at 16 dB-Hz (exact 0.462,
        // 0.314), below 1/(a3 b3) = 0.379 at 16; the small-SNR asymptote sqrt(pi C/N0 T).
        assert!((atan2_gain(0.1) - 0.4621).abs() < 1e-3);
        assert!((atan2_gain(10f64.powf(1.6) * 1e-3) - 0.3141).abs() < 1e-3);
        assert!(atan2_gain(1e-3 * 10f64.powf(1.6)) < 1.0 / (1.1 * 2.4));
        for cn0_dbhz in [0.0, 5.0, 10.0] {
            let rho = 10f64.powf(cn0_dbhz / 10.0) * t;
            let small = (PI * rho).sqrt();
            let k = atan2_gain(rho);
            assert!(
                k < small && (k / small - 1.0).abs() < 0.06,
                "{k} vs sqrt(pi rho) {small}"
            );
        }
    }

    #[test]
    fn closed_form_noise_at_three_snrs() {
        // Monte Carlo of every pilot discriminator's output variance at zero phase error
        // against its closed form (`discriminator_noise_variance_rad2`), at 10, 20 and
        // 30 dB-Hz (T = 1 ms: rho = 0.01, 0.1, 1), 400 000 draws each: within 2 %
        // (the estimator's relative error is ~0.3 % for the bounded ones, ~0.2 % for Q/A).
        // And the oracle's reading: normalised atan2 ~2x the linear discriminator's variance
        // below ~1 per-epoch SNR (1.83x at rho = 1, 30 dB-Hz; the oracle's 1.3x is at
        // 5 dB, rho = 3.2).
        let mut r = rng::stream(3, "test.tracking.disc-closed-form", 0);
        let n = 400_000;
        for cn0_dbhz in [10.0, 20.0, 30.0] {
            let rho = 10f64.powf(cn0_dbhz / 10.0) * 1e-3;
            let a = (2.0 * rho).sqrt();
            let (mut s_atan, mut s_norm, mut s_lin, mut s_costas) = (0.0, 0.0, 0.0, 0.0);
            for _ in 0..n {
                let ni: f64 = StandardNormal.sample(&mut r);
                let p = Iq::new(a + ni, StandardNormal.sample(&mut r));
                s_atan += (pll_atan2_cyc(p) * TAU).powi(2);
                s_norm += (pll_atan2_normalised_cyc(p, rho) * TAU).powi(2);
                s_lin += (pll_coherent_normalised_cyc(p, a) * TAU).powi(2);
                s_costas += (pll_costas_cyc(p) * TAU).powi(2);
            }
            let m = n as f64;
            for (d, v) in [
                (PllDiscriminator::Atan2, s_atan / m),
                (PllDiscriminator::NormalisedAtan2, s_norm / m),
                (PllDiscriminator::NormalisedCoherent, s_lin / m),
                (PllDiscriminator::Costas, s_costas / m),
            ] {
                let want = discriminator_noise_variance_rad2(d, true, rho);
                assert!(
                    (v / want - 1.0).abs() < 0.02,
                    "{d:?} at {cn0_dbhz} dB-Hz: {v} vs {want}"
                );
            }
            let ratio =
                discriminator_noise_variance_rad2(PllDiscriminator::NormalisedAtan2, true, rho)
                    / discriminator_noise_variance_rad2(
                        PllDiscriminator::NormalisedCoherent,
                        true,
                        rho,
                    );
            let expect = if cn0_dbhz < 25.0 { 1.8..2.3 } else { 1.6..2.0 };
            assert!(
                expect.contains(&ratio),
                "{cn0_dbhz} dB-Hz: atan2 / linear {ratio}"
            );
        }
        // The moments' limits: 1 - 1/(4 rho) at a high SNR (n = 1), 0 without signal.
        let rho = 1000.0;
        assert!((rician_phase_moment(1, rho) - (1.0 - 1.0 / (4.0 * rho))).abs() < 1e-6);
        assert_eq!(rician_phase_moment(3, 0.0), 0.0);
        assert!(
            (discriminator_noise_variance_rad2(PllDiscriminator::Atan2, true, 1e-9)
                - PI * PI / 3.0)
                .abs()
                < 1e-3
        );
    }

    /// Output-noise variance at low SNR, referred to the input through the gain: atan2 (even
    /// normalised) ~2x the linear Q/A discriminator (tracking oracle), and Q/A exactly
    /// 1/(2 rho) rad^2. Costas has the squaring loss 1 + 1/(2 rho) at moderate SNR.
    #[test]
    fn low_snr_noise_of_atan2_is_twice_the_linear_discriminators() {
        let t = 1e-3;
        let mut r = rng::stream(1, "test.tracking.disc-noise", 0);
        let rho = 10f64.powf(1.0) * t; // 10 dB-Hz
        let a = (2.0 * rho).sqrt();
        let n = 200_000;
        let (mut s_atan, mut s_lin) = (0.0, 0.0);
        for _ in 0..n {
            let ni: f64 = StandardNormal.sample(&mut r);
            let p = Iq::new(a + ni, StandardNormal.sample(&mut r));
            s_atan += (pll_atan2_normalised_cyc(p, rho) * TAU).powi(2);
            s_lin += (pll_coherent_normalised_cyc(p, a) * TAU).powi(2);
        }
        let (v_atan, v_lin) = (s_atan / n as f64, s_lin / n as f64);
        assert!((v_lin * 2.0 * rho - 1.0).abs() < 0.02, "{v_lin}");
        let ratio = v_atan / v_lin;
        assert!((1.8..2.3).contains(&ratio), "atan2 / linear noise {ratio}");
        // Costas at 35 dB-Hz: variance of atan(Q/I) ~ (1 + 1/(2 rho)) / (2 rho).
        let rho = 10f64.powf(3.5) * t;
        let a = (2.0 * rho).sqrt();
        let mut s = 0.0;
        for _ in 0..n {
            let ni: f64 = StandardNormal.sample(&mut r);
            let p = Iq::new(a + ni, StandardNormal.sample(&mut r));
            s += (pll_costas_cyc(p) * TAU).powi(2);
        }
        let v = s / n as f64;
        let want = (1.0 + 1.0 / (2.0 * rho)) / (2.0 * rho);
        assert!((v / want - 1.0).abs() < 0.05, "costas {v} vs {want}");
    }
}
