//! Correlator-level signal model: early / prompt / late and a noise correlator per channel and
//! integrate-and-dump interval, from the true code-phase and carrier errors (tracking oracle,
//! "Correlator outputs"; Kaplan & Hegarty 2nd ed. ch. 5, the correlator model behind its
//! tracking-error analysis).
//!
//! For correlator X at replica offset `Delta_X` (chips; early `+D/2`, late `-D/2`, so that
//! the early replica is the one ahead in code phase) and the errors of the interval, *true
//! minus replica*, `dtau` (code, chips, at the interval's middle), `dphi` (carrier, at the
//! middle) and `df` (mean frequency, Hz):
//!
//! ```text
//! I_X = A d R(dtau - Delta_X) sinc(pi df T) cos(2 pi dphi) + nI_X
//! Q_X = A d R(dtau - Delta_X) sinc(pi df T) sin(2 pi dphi) + nQ_X
//! A   = sqrt(2 (C/N0)_eff T)
//! ```
//!
//! with `d = +-1` the symbol (data bit times overlay chip), `R` the BPSK triangle
//! ([`bpsk_autocorrelation`]: all three modelled signals are BPSK: L1 C/A BPSK(1), L5Q and
//! L3OC BPSK(10)), and noise of unit variance per component, I and Q independent, epochs
//! independent, correlated across the correlators by `R(Delta_i - Delta_j)` through a
//! Cholesky factor computed once ([`CorrelatorModel::noise_covariance`]). The per-epoch SNR is
//! `A^2 / 2 = C/N0 T` (signal power over the total noise power `E|n|^2 = 2`). The noise
//! correlator sits far off the peak (`R = 0` with the signal and with the others): it
//! measures the noise floor for the C/N0 estimators.
//!
//! The carrier error is taken linear over the interval (the NCO holds a constant Doppler and
//! the truth's curvature over 1 ms is <= 2.5e-4 cycle at 50 g), which gives the exact mean
//! `exp(j dphi_mid) sinc(pi df T)`. The integrate-and-dump interval is taken aligned with the
//! replica's code period, as in real receivers, so one symbol applies per interval: the
//! symbol is the one of the code period at the interval's middle ([`SymbolGenerator`]).
//!
//! Symbols: L1 C/A carries 50 bps data, 20 code periods per bit (IS-GPS-200), random bits
//! from `rng::stream(seed, "gnss.tracking.data-bits", instance)`; L3OC pilot the NH10 overlay
//! `0000110101` (GLONASS CDMA ICD L3, 1 ms chips), L5Q the NH20 `00000100110101001110`
//! (IS-GPS-705): `0 -> +1`, `1 -> -1`. Bit or overlay edges fall on code-period boundaries,
//! counted from the true code phase (transmit time in chips, see [`super`]).
//!
//! (C/N0)_eff under jamming ([`cn0_eff_hz`]): `1 / (1/(C/N0) + (J/S)/(Q Rc))`, Q the jammer's
//! spectral separation coefficient (1 narrowband, ~1.5 matched spectrum, ~2 wideband;
//! tracking oracle; Betz's spectral separation coefficient).

use super::discriminators::Iq;
use super::nco::LongPhase;
use crate::sim::signals::{Signal, SignalParams};
use navbox_common::rng::{self, NavRng};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use std::f64::consts::{PI, TAU};

/// NH10 overlay code of the GLONASS L3OC pilot, `0000110101`, as +-1 per 1 ms code period.
pub const NH10_L3OC_PILOT: [i8; 10] = [1, 1, 1, 1, -1, -1, 1, -1, 1, -1];
/// NH20 overlay code of GPS L5Q, `00000100110101001110`, as +-1 per 1 ms code period.
pub const NH20_L5Q: [i8; 20] = [
    1, 1, 1, 1, 1, -1, 1, 1, -1, -1, 1, -1, 1, -1, 1, 1, -1, -1, -1, 1,
];

/// Index of the early, prompt, late and noise correlators in [`CorrelatorModel`] arrays.
pub const EARLY: usize = 0;
/// See [`EARLY`].
pub const PROMPT: usize = 1;
/// See [`EARLY`].
pub const LATE: usize = 2;
/// See [`EARLY`].
pub const NOISE: usize = 3;

/// Normalised BPSK autocorrelation (triangle) at `offset_chips`: `max(0, 1 - |x|)`.
pub fn bpsk_autocorrelation(offset_chips: f64) -> f64 {
    (1.0 - offset_chips.abs()).max(0.0)
}

/// `sin(x) / x`, 1 at 0 (`x` in rad).
pub fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-6 {
        1.0 - x * x / 6.0
    } else {
        x.sin() / x
    }
}

/// Prompt amplitude `A = sqrt(2 C/N0 T)` in noise-sigma units, `cn0_hz` linear (Hz).
pub fn prompt_amplitude(cn0_hz: f64, t_s: f64) -> f64 {
    (2.0 * cn0_hz.max(0.0) * t_s).sqrt()
}

/// dB-Hz to linear Hz.
pub fn dbhz_to_hz(cn0_dbhz: f64) -> f64 {
    10f64.powf(0.1 * cn0_dbhz)
}

/// Linear Hz to dB-Hz (-inf for 0).
pub fn hz_to_dbhz(cn0_hz: f64) -> f64 {
    10.0 * cn0_hz.log10()
}

/// Effective C/N0 (Hz) under a jammer of jammer-to-signal power ratio `js_ratio` (linear)
/// and spectral separation coefficient `jammer_q`, for chip rate `chip_rate_cps`:
/// `1 / (1/(C/N0) + (J/S)/(Q Rc))` (tracking oracle).
pub fn cn0_eff_hz(cn0_hz: f64, js_ratio: f64, jammer_q: f64, chip_rate_cps: f64) -> f64 {
    1.0 / (1.0 / cn0_hz + js_ratio / (jammer_q * chip_rate_cps))
}

/// A signal's modulation as the correlators see it: code, overlay code, data bits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalStructure {
    /// The signal.
    pub signal: Signal,
    /// Its carrier, chip rate and code length.
    pub params: SignalParams,
    /// Overlay (secondary) code, one +-1 chip per primary code period; empty for none.
    pub overlay: &'static [i8],
    /// Primary code periods per data bit; 0 for a pilot.
    pub data_bit_code_periods: u32,
}

impl SignalStructure {
    /// The structure of `signal` (L1 C/A: 50 bps over 20 periods; L3OC pilot: NH10; L5Q:
    /// NH20).
    pub fn of(signal: Signal) -> Self {
        let params = signal.params();
        let (overlay, data_bit_code_periods): (&'static [i8], u32) = match signal {
            Signal::GpsL1Ca => (&[], 20),
            Signal::GpsL5Q => (&NH20_L5Q, 0),
            Signal::GloL3Oc => (&NH10_L3OC_PILOT, 0),
        };
        SignalStructure {
            signal,
            params,
            overlay,
            data_bit_code_periods,
        }
    }

    /// Dataless (pilot) component.
    pub fn pilot(&self) -> bool {
        self.data_bit_code_periods == 0
    }

    /// Primary code length, chips.
    pub fn code_length_chips(&self) -> i64 {
        i64::from(self.params.code_length_chips)
    }

    /// Index of the primary code period that contains `code_phase_chips`.
    pub fn code_period(&self, code_phase_chips: LongPhase) -> i64 {
        code_phase_chips
            .whole()
            .div_euclid(self.code_length_chips())
    }

    /// Overlay chip (+-1) of code period `period` shifted by `offset` periods; +1 without an
    /// overlay.
    pub fn overlay_chip(&self, period: i64, offset: i64) -> f64 {
        if self.overlay.is_empty() {
            return 1.0;
        }
        let n = self.overlay.len() as i64;
        f64::from(self.overlay[(period + offset).rem_euclid(n) as usize])
    }
}

/// The transmitted symbol stream of one channel: data bits (drawn when the bit index
/// advances) times the overlay chip.
#[derive(Debug, Clone)]
pub struct SymbolGenerator {
    structure: SignalStructure,
    rng: NavRng,
    bit_index: i64,
    bit: f64,
}

impl SymbolGenerator {
    /// Data bits from `rng::stream(seed, "gnss.tracking.data-bits", instance)`.
    pub fn new(structure: SignalStructure, seed: u64, instance: u32) -> Self {
        SymbolGenerator {
            structure,
            rng: rng::stream(seed, "gnss.tracking.data-bits", instance),
            bit_index: i64::MIN,
            bit: 1.0,
        }
    }

    /// The symbol (+-1) of the code period containing the true code phase
    /// `code_phase_chips`.
    pub fn symbol(&mut self, code_phase_chips: LongPhase) -> f64 {
        let s = &self.structure;
        let period = s.code_period(code_phase_chips);
        let mut d = 1.0;
        if s.data_bit_code_periods > 0 {
            let b = period.div_euclid(i64::from(s.data_bit_code_periods));
            if b != self.bit_index {
                self.bit_index = b;
                self.bit = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
            }
            d = self.bit;
        }
        d * s.overlay_chip(period, 0)
    }
}

/// The errors of one interval, true minus replica.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IntervalErrors {
    /// Code-phase error at the interval's middle, chips.
    pub code_phase_error_chips: f64,
    /// Carrier-phase error at the interval's middle, cycles.
    pub carrier_phase_error_cyc: f64,
    /// Mean carrier-frequency (Doppler) error over the interval, Hz.
    pub doppler_error_hz: f64,
}

/// Outputs of one interval, unit noise variance per component.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CorrelatorOutput {
    /// Early, `+D/2`.
    pub early: Iq,
    /// Prompt.
    pub prompt: Iq,
    /// Late, `-D/2`.
    pub late: Iq,
    /// Far off-peak: noise only.
    pub noise: Iq,
}

/// Errors of a correlator configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CorrelatorError {
    /// Early-late spacing outside (0, 1] chip.
    #[error("early-late spacing {0} chips outside (0, 1]")]
    Spacing(f64),
    /// Non-positive integration time.
    #[error("integration time {0} s not positive")]
    IntegrationTime(f64),
}

/// The correlator model of one channel: E/P/L/noise offsets, the noise's Cholesky factor, its
/// random stream.
#[derive(Debug, Clone)]
pub struct CorrelatorModel {
    offsets_chips: [f64; 4],
    chol: [[f64; 4]; 4],
    t_s: f64,
    rng: NavRng,
}

/// Offset of the noise correlator from the prompt, chips (well beyond the triangle's support
/// for any early-late spacing <= 1 chip).
pub const NOISE_CORRELATOR_OFFSET_CHIPS: f64 = 100.0;

impl CorrelatorModel {
    /// Early and late at `+-spacing_chips / 2` (`0 < D <= 1`), integration `t_s`, noise from
    /// `rng::stream(seed, "gnss.tracking.correlator-noise", instance)`.
    pub fn new(
        spacing_chips: f64,
        t_s: f64,
        seed: u64,
        instance: u32,
    ) -> Result<Self, CorrelatorError> {
        if spacing_chips.is_nan() || spacing_chips <= 0.0 || spacing_chips > 1.0 {
            return Err(CorrelatorError::Spacing(spacing_chips));
        }
        if t_s.is_nan() || t_s <= 0.0 {
            return Err(CorrelatorError::IntegrationTime(t_s));
        }
        let offsets_chips = [
            0.5 * spacing_chips,
            0.0,
            -0.5 * spacing_chips,
            NOISE_CORRELATOR_OFFSET_CHIPS,
        ];
        let cov = covariance(&offsets_chips);
        let chol = cholesky(&cov).ok_or(CorrelatorError::Spacing(spacing_chips))?;
        Ok(CorrelatorModel {
            offsets_chips,
            chol,
            t_s,
            rng: rng::stream(seed, "gnss.tracking.correlator-noise", instance),
        })
    }

    /// Replica offsets of early, prompt, late, noise, chips.
    pub fn offsets_chips(&self) -> [f64; 4] {
        self.offsets_chips
    }

    /// The noise covariance of each component across the correlators, `R(Delta_i - Delta_j)`.
    pub fn noise_covariance(&self) -> [[f64; 4]; 4] {
        covariance(&self.offsets_chips)
    }

    /// Integration time, s.
    pub fn t_s(&self) -> f64 {
        self.t_s
    }

    /// One interval's outputs for errors `err`, effective C/N0 `cn0_eff_hz` (linear Hz) and
    /// symbol `symbol` (+-1). Draws 8 normals in a fixed order (I of E/P/L/N, then Q).
    pub fn correlate(
        &mut self,
        err: &IntervalErrors,
        cn0_eff_hz: f64,
        symbol: f64,
    ) -> CorrelatorOutput {
        let mut zi = [0.0f64; 4];
        let mut zq = [0.0f64; 4];
        for z in zi.iter_mut() {
            *z = StandardNormal.sample(&mut self.rng);
        }
        for z in zq.iter_mut() {
            *z = StandardNormal.sample(&mut self.rng);
        }
        let amp = prompt_amplitude(cn0_eff_hz, self.t_s)
            * symbol
            * sinc(PI * err.doppler_error_hz * self.t_s);
        let (s, c) = (TAU * err.carrier_phase_error_cyc).sin_cos();
        let mut out = [Iq::default(); 4];
        for (x, o) in out.iter_mut().enumerate() {
            let r = bpsk_autocorrelation(err.code_phase_error_chips - self.offsets_chips[x]);
            let row = &self.chol[x];
            let (mut ni, mut nq) = (0.0, 0.0);
            for j in 0..=x {
                ni += row[j] * zi[j];
                nq += row[j] * zq[j];
            }
            *o = Iq::new(amp * r * c + ni, amp * r * s + nq);
        }
        CorrelatorOutput {
            early: out[EARLY],
            prompt: out[PROMPT],
            late: out[LATE],
            noise: out[NOISE],
        }
    }
}

fn covariance(offsets: &[f64; 4]) -> [[f64; 4]; 4] {
    let mut c = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            c[i][j] = bpsk_autocorrelation(offsets[i] - offsets[j]);
        }
    }
    c
}

/// Lower Cholesky factor of a symmetric positive-definite 4x4 matrix.
fn cholesky(a: &[[f64; 4]; 4]) -> Option<[[f64; 4]; 4]> {
    let mut l = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..=i {
            let mut s = a[i][j];
            for (x, y) in l[i][..j].iter().zip(&l[j][..j]) {
                s -= x * y;
            }
            if i == j {
                if s <= 1e-12 {
                    return None;
                }
                l[i][j] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    Some(l)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Noise only: the sample covariance across E/P/L/N matches R(Delta_i - Delta_j) for I
    /// and for Q, I and Q are uncorrelated, unit variance. Over 3 seeds and two spacings.
    #[test]
    fn noise_covariance_matches_the_autocorrelation() {
        for &d in &[1.0, 0.5] {
            for seed in 0..3 {
                let mut m = CorrelatorModel::new(d, 1e-3, seed, 7).unwrap();
                let want = m.noise_covariance();
                let n = 60_000;
                let mut ci = [[0.0; 4]; 4];
                let mut cq = [[0.0; 4]; 4];
                let mut ciq = 0.0;
                for _ in 0..n {
                    let o = m.correlate(&IntervalErrors::default(), 0.0, 1.0);
                    let x = [o.early, o.prompt, o.late, o.noise];
                    for i in 0..4 {
                        for j in 0..4 {
                            ci[i][j] += x[i].i * x[j].i;
                            cq[i][j] += x[i].q * x[j].q;
                        }
                    }
                    ciq += o.prompt.i * o.early.q;
                }
                // Standard error ~ sqrt(2/n) = 0.006: accept 0.025.
                for i in 0..4 {
                    for j in 0..4 {
                        let (a, b) = (ci[i][j] / n as f64, cq[i][j] / n as f64);
                        assert!(
                            (a - want[i][j]).abs() < 0.025,
                            "I {i}{j}: {a} vs {}",
                            want[i][j]
                        );
                        assert!((b - want[i][j]).abs() < 0.025, "Q {i}{j}: {b}");
                    }
                }
                assert!((ciq / n as f64).abs() < 0.025);
                // Early-prompt correlation 1 - D/2, early-late 1 - D.
                assert!((want[EARLY][PROMPT] - (1.0 - d / 2.0)).abs() < 1e-12);
                assert!((want[EARLY][LATE] - (1.0 - d)).abs() < 1e-12);
                assert_eq!(want[NOISE][PROMPT], 0.0);
            }
        }
    }

    /// Signal terms: the means of I and Q match A R(dtau - Delta) sinc(pi df T) cos/sin(dphi)
    /// with A = sqrt(2 C/N0 T), for several error sets, symbols and C/N0.
    #[test]
    fn signal_terms_match_amplitude_triangle_and_sinc() {
        let t = 1e-3;
        let mut m = CorrelatorModel::new(1.0, t, 3, 0).unwrap();
        let cases = [
            (45.0, 0.0, 0.0, 0.0, 1.0),
            (40.0, 0.2, 0.1, 150.0, -1.0),
            (35.0, -0.4, -0.3, -400.0, 1.0),
            (30.0, 0.7, 0.45, 0.0, 1.0),
        ];
        for (cn0_dbhz, dtau, dphi, df, sym) in cases {
            let err = IntervalErrors {
                code_phase_error_chips: dtau,
                carrier_phase_error_cyc: dphi,
                doppler_error_hz: df,
            };
            let cn0 = dbhz_to_hz(cn0_dbhz);
            let n = 20_000;
            let mut sum = [Iq::default(); 4];
            for _ in 0..n {
                let o = m.correlate(&err, cn0, sym);
                for (s, x) in sum.iter_mut().zip([o.early, o.prompt, o.late, o.noise]) {
                    s.i += x.i / n as f64;
                    s.q += x.q / n as f64;
                }
            }
            let a = (2.0 * cn0 * t).sqrt();
            for (x, s) in sum.iter().enumerate() {
                let r = bpsk_autocorrelation(dtau - m.offsets_chips()[x]);
                let amp = sym * a * r * sinc(PI * df * t);
                let (wi, wq) = (amp * (TAU * dphi).cos(), amp * (TAU * dphi).sin());
                // Standard error 1/sqrt(n) = 0.007.
                assert!(
                    (s.i - wi).abs() < 0.03 && (s.q - wq).abs() < 0.03,
                    "{x}: {s:?} vs {wi} {wq}"
                );
            }
        }
        assert!((sinc(PI * 0.5) - 2.0 / PI).abs() < 1e-12);
        assert_eq!(bpsk_autocorrelation(1.5), 0.0);
        // 45 dB-Hz, 1 ms: A = 7.95.
        assert!((prompt_amplitude(dbhz_to_hz(45.0), t) - 7.953).abs() < 1e-3);
    }

    #[test]
    fn symbols_follow_the_overlay_and_the_bits() {
        let l3 = SignalStructure::of(Signal::GloL3Oc);
        let mut g = SymbolGenerator::new(l3, 1, 0);
        let n = l3.code_length_chips();
        for k in 0..30 {
            let s = g.symbol(LongPhase::new(k * n + 5000, 0.5));
            assert_eq!(s, f64::from(NH10_L3OC_PILOT[(k % 10) as usize]));
        }
        let l1 = SignalStructure::of(Signal::GpsL1Ca);
        let mut g = SymbolGenerator::new(l1, 1, 0);
        let n = l1.code_length_chips();
        let mut flips = 0;
        let mut prev = g.symbol(LongPhase::new(0, 0.0));
        for k in 1..2000 {
            let s = g.symbol(LongPhase::new(k * n + 100, 0.0));
            if k % 20 != 0 {
                assert_eq!(s, prev, "bit changed inside a bit at {k}");
            } else if s != prev {
                flips += 1;
            }
            prev = s;
        }
        // 99 bit edges, about half flip.
        assert!((30..70).contains(&flips), "{flips}");
    }

    #[test]
    fn effective_cn0_under_jamming() {
        let rc = 10.23e6;
        // J/S = 0: nominal; with Q = 2, 10 log10(Q Rc) = 73.1 dB-Hz (oracle).
        assert!((cn0_eff_hz(dbhz_to_hz(45.0), 0.0, 2.0, rc) - dbhz_to_hz(45.0)).abs() < 1e-9);
        assert!((hz_to_dbhz(2.0 * rc) - 73.1).abs() < 0.05);
        // J/S = 50.8 dB -> 22.3 dB-Hz (oracle's unaided 42 Hz rule).
        let e = hz_to_dbhz(cn0_eff_hz(dbhz_to_hz(45.0), 10f64.powf(5.08), 2.0, rc));
        assert!((e - 22.3).abs() < 0.1, "{e}");
    }
}
