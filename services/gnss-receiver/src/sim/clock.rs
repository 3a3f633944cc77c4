//! Receiver clock: a power-law oscillator common to all channels, with an optional
//! g-sensitivity, and the carrier-phase jitter it leaves in a 3rd-order PLL.
//!
//! ## Model
//! The fractional frequency y(t) of the oscillator has the one-sided PSD
//! `S_y(f) = h0 + h_-1 / f + h_-2 / f^2` (white FM, flicker FM, random-walk FM; IEEE Std
//! 1139, Barnes et al. 1971 "Characterization of frequency stability"); the clock's time
//! error is `x = integral of y`. `bias_s` is x (receiver time minus GPS time) and
//! `drift_s_per_s` is y (over the last step, below). Its Allan variance is (NIST SP 1065, table of power-law noises)
//! `sigma_y^2(tau) = h0 / (2 tau) + 2 ln2 h_-1 + (2 pi^2 / 3) h_-2 tau` ([`PowerLaw::allan_variance`]).
//! Every term is drawn exactly at whatever step the caller takes, so the statistics do not
//! depend on the step (tested at 1 ms and at 1 s):
//! - **random-walk FM**: y is a Wiener process of intensity `q = 2 pi^2 h_-2` (1/s; Brown &
//!   Hwang's two-state clock model), drawn with x jointly from
//!   `Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]` (stream `gnss.clock`, instance 0);
//! - **white FM**: x takes an independent increment of variance `h0 / 2 * dt` (the same
//!   model's phase random walk; stream `gnss.clock.white-fm`). With x sampled at the steps its
//!   Allan variance is exactly `h0 / (2 tau)` (the second difference of a random walk), with
//!   no measurement bandwidth to choose;
//! - **flicker FM**: a sum of first-order Gauss-Markov (Ornstein-Uhlenbeck) frequency
//!   processes (Keshner, "1/f noise", Proc. IEEE 70(3) 1982: flicker as a superposition of
//!   relaxation processes with log-uniform time constants), `FLICKER_COMPONENTS` = 19 time
//!   constants `T_k = 1e-4 s * r^k`, `r = sqrt(10)` (2 per decade, 1e-4 .. 1e5 s), each of
//!   stationary variance `s`. A component's one-sided PSD is `4 s T / (1 + (2 pi f T)^2)`;
//!   summed over a geometric ladder it approximates the integral over `ln T` divided by
//!   `ln r`: `(1 / ln r) int_0^inf 4 s / (1 + (2 pi f T)^2) dT = s / (f ln r)`, so
//!   `h_-1 = s / ln r`, i.e. `s = h_-1 ln r`. The ripple of the ladder around 1/f is
//!   `2 sech(pi^2 / ln r)` (Poisson summation of the sech-shaped kernel in ln f): 8e-4 at 2
//!   per decade (5 % at 1 per decade). With the ends of the ladder the PSD is within 0.2 %
//!   of `h_-1 / f` from 1e-3 to 1 Hz, 1 % at 1e-4 and 10 Hz, 2.2 % low at 100 Hz and 21 %
//!   at 1 kHz (the top corner is 1.6 kHz); its Allan variance (closed form,
//!   `(4 D(tau) - D(2 tau)) / (2 tau^2)` per component with
//!   `D(t) = 2 s T^2 (t/T - 1 + e^(-t/T))`, tested) is within 1 % of `2 ln2 h_-1` over
//!   tau = 0.01 .. 1000 s, 2.5 % at 1e4 s and 7 % at 1 ms; beyond ~1e5 s the slowest
//!   component is a random walk, then flat. Each component's frequency and its integral
//!   are drawn jointly from their exact 2x2 covariance over dt (`phi = e^(-dt/T)`):
//!   `Var y = s (1 - phi^2)`,
//!   `Cov = s T (1 - phi)^2`, `Var x = 2 s T^2 (a - (1 - phi) - (1 - phi)^2 / 2)`,
//!   `a = dt / T` (a series in a below 0.5, where the closed form cancels). The components
//!   start in their stationary distribution (stream `gnss.clock.flicker-fm`, the components
//!   in order, two normals each per step), so the initial frequency is
//!   `drift_init_s_per_s` plus a zero-mean offset of variance `19 s` (TCXO: 4.7e-10).
//!   Flicker noise's variance grows without bound (logarithmically) with the span; the
//!   ladder's bounds are where this model stops being 1/f, stated above;
//! - **g-sensitivity** (optional): `y_g = Gamma . f_b / g0`, f_b the true specific force in
//!   body (IMU) axes, Gamma the fractional frequency per g along those axes (the crystal
//!   taken aligned with them; typical TCXO 1e-9 per g, Kaplan & Hegarty 2nd ed. ch. 5 on
//!   vibration-induced oscillator phase noise; g0 the standard gravity). It is part of y (and of `drift_s_per_s`) and integrated into x by
//!   the trapezoid rule between the specific forces given at consecutive steps (exact for a
//!   force linear over the step). A static receiver sees 1 g: a constant offset, like the
//!   2-g tip-over of a crystal. Not in the tracking loops' `pll_oscillator_phase_variance_rad2`: it is a known
//!   function of the IMU's measurement, removable by aiding.
//!
//! `drift_s_per_s` is the frequency over the last step as phase differences see it (what a
//! Doppler or a carrier phase rate measures): the white- and flicker-FM parts are their
//! means over the step (white FM has no instantaneous value, its mean over dt has variance
//! `h0 / (2 dt)`: 7e-10 for a TCXO at 1 ms; the fastest flicker components, 0.1 ms, change
//! within a 1 ms step); the random-walk part and the g-sensitivity are their values at the
//! step's end, as the Wiener clock had it (they differ from their means by
//! `sqrt(q dt / 3)`, 1e-11 for a TCXO at 1 ms, and by `Gamma jerk dt / 2`).
//!
//! ## Presets (`gnss.signals.clock.oscillator`)
//! NovAtel's published receiver-clock defaults (h0, h_-1, h_-2; the ones issue 15 names):
//! `tcxo` (VCTCXO) 1e-21, 1e-20, 2e-20; `ocxo` 2.51e-26, 2.51e-23, 2.51e-22; `rubidium`
//! 1.0e-23, 1.0e-22, 1.3e-26; `ideal`: no clock noise at all; `paper`: the paper's
//! Wiener-frequency oscillator, S = 11 rad^2/s^3 at 1202.025 MHz (the paper writes rad^2/s^2;
//! `q = S / (2 pi f)^2`, h_-2 = S / ((2 pi f)^2 2 pi^2) = 9.77e-21, random-walk FM only),
//! drawn exactly as the Wiener clock before it (same stream, same draws, same q) so every
//! run that keeps it keeps its digest; `custom`: all three given. `h0`, `h_minus1`,
//! `h_minus2` override a preset's values.
//!
//! ## Simplifications
//! No white or flicker PM (they matter to a PLL only far above its bandwidth), no aging, no
//! temperature model, no vibration spectrum beyond the quasi-static g-sensitivity (the
//! specific force is taken at the receiver's steps: 1 kHz tracking, the epochs in `spp`);
//! flicker FM is 1/f only inside its ladder (above); the g-sensitivity is not in the
//! tracking loops' aiding.

use nalgebra::Vector3;
use navbox_common::config::ConfigError;
use navbox_common::rng::{self, NavRng};
use navbox_common::units::G0_MPS2;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Deserializer, Serialize};
use std::f64::consts::{LN_2, PI};

/// The paper's oscillator: phase PSD of its Wiener frequency at [`PAPER_REF_CARRIER_HZ`],
/// rad^2/s^3.
pub const PAPER_PSD_RAD2PS3: f64 = 11.0;
/// The carrier the paper's PSD is stated at (GLONASS L3OC), Hz.
pub const PAPER_REF_CARRIER_HZ: f64 = 1_202.025e6;

/// Number of Gauss-Markov components of the flicker-FM ladder.
pub const FLICKER_COMPONENTS: usize = 19;
/// Time constant of the fastest flicker component, s.
pub const FLICKER_TAU_MIN_S: f64 = 1e-4;
/// Components per decade of time constant (ratio `r = 10^(1 / this)`).
pub const FLICKER_PER_DECADE: f64 = 2.0;
/// Flicker components at least this slow are drawn on the coarse grid, s.
pub const FLICKER_SLOW_TAU_S: f64 = 0.3;
/// The coarse grid of the slow flicker components, s.
pub const FLICKER_SLOW_STEP_S: f64 = 0.01;

/// Largest accepted h coefficient: 1e-12 is sigma_y(1 s) ~ 1e-6 for white FM, seven
/// orders above a poor crystal; a larger value is a unit mistake.
const H_MAX: f64 = 1e-12;
/// Largest accepted g-sensitivity per axis, per g (100 x a poor quartz crystal's).
const G_SENSITIVITY_MAX_PER_G: f64 = 1e-6;

/// h-coefficients of a power-law oscillator: `S_y(f) = h0 + h_-1 / f + h_-2 / f^2`
/// (one-sided PSD of the fractional frequency, 1/Hz).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PowerLaw {
    /// White FM, s (= 1/Hz).
    pub h0_s: f64,
    /// Flicker FM, dimensionless.
    pub h_minus1: f64,
    /// Random-walk FM, 1/s.
    pub h_minus2_per_s: f64,
}

impl PowerLaw {
    /// Allan variance at averaging time `tau_s`:
    /// `h0 / (2 tau) + 2 ln2 h_-1 + (2 pi^2 / 3) h_-2 tau` (NIST SP 1065).
    pub fn allan_variance(&self, tau_s: f64) -> f64 {
        self.h0_s / (2.0 * tau_s)
            + 2.0 * LN_2 * self.h_minus1
            + 2.0 * PI * PI / 3.0 * self.h_minus2_per_s * tau_s
    }
}

/// `h_-2` (1/s) of a Wiener-frequency oscillator given as the phase PSD `psd_rad2ps3`
/// (rad^2/s^3) at `carrier_hz`: `S / ((2 pi f)^2 2 pi^2)` (the convention of the removed
/// `oscillator_psd_rad2ps3`: the drift random-walk intensity is `S / (2 pi f)^2 = 2 pi^2 h_-2`).
pub fn h_minus2_from_phase_psd(psd_rad2ps3: f64, carrier_hz: f64) -> f64 {
    let w = 2.0 * PI * carrier_hz;
    psd_rad2ps3 / (w * w * 2.0 * PI * PI)
}

/// The oscillator presets of `gnss.signals.clock.oscillator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OscillatorKind {
    /// VCTCXO: h0 1e-21, h_-1 1e-20, h_-2 2e-20 (NovAtel's default).
    Tcxo,
    /// OCXO: 2.51e-26, 2.51e-23, 2.51e-22.
    Ocxo,
    /// Rubidium: 1.0e-23, 1.0e-22, 1.3e-26.
    Rubidium,
    /// No clock noise at all.
    Ideal,
    /// The paper's Wiener frequency, S = 11 rad^2/s^3 at 1202.025 MHz.
    Paper,
    /// All of `h0`, `h_minus1`, `h_minus2` given.
    Custom,
}

impl OscillatorKind {
    /// The preset's coefficients (`None` for `custom`).
    pub fn preset(self) -> Option<PowerLaw> {
        let p = |h0_s, h_minus1, h_minus2_per_s| PowerLaw {
            h0_s,
            h_minus1,
            h_minus2_per_s,
        };
        match self {
            OscillatorKind::Tcxo => Some(p(1e-21, 1e-20, 2e-20)),
            OscillatorKind::Ocxo => Some(p(2.51e-26, 2.51e-23, 2.51e-22)),
            OscillatorKind::Rubidium => Some(p(1.0e-23, 1.0e-22, 1.3e-26)),
            OscillatorKind::Ideal => Some(PowerLaw::default()),
            OscillatorKind::Paper => Some(p(
                0.0,
                0.0,
                h_minus2_from_phase_psd(PAPER_PSD_RAD2PS3, PAPER_REF_CARRIER_HZ),
            )),
            OscillatorKind::Custom => None,
        }
    }
}

/// `[gnss.signals.clock]`: the receiver oscillator (part of the receiver config). Defaults:
/// a TCXO (what a navigation box has), no g-sensitivity, bias 1e-4 s, drift 1e-8.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "ClockConfigToml")]
pub struct ClockConfig {
    pub oscillator: OscillatorKind,
    /// White-FM coefficient h0, s (overrides the preset's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub h0: Option<f64>,
    /// Flicker-FM coefficient h_-1 (overrides the preset's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub h_minus1: Option<f64>,
    /// Random-walk-FM coefficient h_-2, 1/s (overrides the preset's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub h_minus2: Option<f64>,
    /// Fractional frequency offset per g of specific force along the body (IMU) x, y, z
    /// axes (the crystal aligned with them), 1/g.
    pub g_sensitivity_per_g: [f64; 3],
    /// Initial bias (receiver time minus GPS time), s.
    pub bias_init_s: f64,
    /// Initial drift (fractional frequency), s/s.
    pub drift_init_s_per_s: f64,
    /// Clock jumps (a fault: an oscillator's phase or frequency step, common to every
    /// channel), applied when the scenario passes their time.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub jumps: Vec<ClockJump>,
}

/// A step of the receiver clock at scenario time `t_s`: its bias by `phase_s` and its
/// frequency by `freq_s_per_s` (a TCXO's frequency jump is ~1e-9 and below; a clock-steering
/// receiver's bias steps are whole milliseconds, which the loops see as a code jump).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockJump {
    /// When, scenario time, s.
    pub t_s: f64,
    /// Bias step, s.
    #[serde(default)]
    pub phase_s: f64,
    /// Frequency step, s/s.
    #[serde(default)]
    pub freq_s_per_s: f64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        ClockConfig {
            oscillator: OscillatorKind::Tcxo,
            h0: None,
            h_minus1: None,
            h_minus2: None,
            g_sensitivity_per_g: [0.0; 3],
            bias_init_s: 1.0e-4,
            drift_init_s_per_s: 1.0e-8,
            jumps: Vec::new(),
        }
    }
}

/// What a scenario may write under `gnss.signals.clock`: [`ClockConfig`] plus the removed
/// keys, which are refused with what replaced them (by their key path).
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct ClockConfigToml {
    oscillator: OscillatorKind,
    h0: Option<f64>,
    h_minus1: Option<f64>,
    h_minus2: Option<f64>,
    g_sensitivity_per_g: [f64; 3],
    bias_init_s: f64,
    drift_init_s_per_s: f64,
    jumps: Vec<ClockJump>,
    #[serde(deserialize_with = "removed_psd")]
    oscillator_psd_rad2ps3: (),
    #[serde(deserialize_with = "removed_ref_carrier")]
    ref_carrier_hz: (),
}

impl Default for ClockConfigToml {
    fn default() -> Self {
        let d = ClockConfig::default();
        ClockConfigToml {
            oscillator: d.oscillator,
            h0: d.h0,
            h_minus1: d.h_minus1,
            h_minus2: d.h_minus2,
            g_sensitivity_per_g: d.g_sensitivity_per_g,
            bias_init_s: d.bias_init_s,
            drift_init_s_per_s: d.drift_init_s_per_s,
            jumps: d.jumps,
            oscillator_psd_rad2ps3: (),
            ref_carrier_hz: (),
        }
    }
}

impl From<ClockConfigToml> for ClockConfig {
    fn from(t: ClockConfigToml) -> Self {
        ClockConfig {
            oscillator: t.oscillator,
            h0: t.h0,
            h_minus1: t.h_minus1,
            h_minus2: t.h_minus2,
            g_sensitivity_per_g: t.g_sensitivity_per_g,
            bias_init_s: t.bias_init_s,
            drift_init_s_per_s: t.drift_init_s_per_s,
            jumps: t.jumps,
        }
    }
}

fn removed_psd<'de, D: Deserializer<'de>>(_: D) -> Result<(), D::Error> {
    Err(serde::de::Error::custom(
        "removed: the oscillator is a power-law model now. The paper's S = 11 rad^2/s^3 at \
         1202.025 MHz is `oscillator = \"paper\"`; another Wiener-frequency S stated at a \
         carrier f is `oscillator = \"custom\"` with h0 = 0, h_minus1 = 0 and \
         h_minus2 = S / ((2 pi f)^2 2 pi^2)",
    ))
}

fn removed_ref_carrier<'de, D: Deserializer<'de>>(_: D) -> Result<(), D::Error> {
    Err(serde::de::Error::custom(
        "removed with oscillator_psd_rad2ps3: the h coefficients (h0, h_minus1, h_minus2) \
         are of the fractional frequency and need no carrier; a Wiener-frequency S stated \
         at f is h_minus2 = S / ((2 pi f)^2 2 pi^2)",
    ))
}

/// A resolved, validated oscillator.
#[derive(Debug, Clone, PartialEq)]
pub struct OscillatorModel {
    pub kind: OscillatorKind,
    pub power_law: PowerLaw,
    /// Drift random-walk intensity `q = 2 pi^2 h_-2`, 1/s (for `paper` without an h_-2
    /// override, computed as before: `S / (2 pi f_ref)^2`, so its draws are bit-identical).
    pub random_walk_intensity_per_s: f64,
    /// Fractional frequency per g along the body axes, 1/g.
    pub g_sensitivity_per_g: Vector3<f64>,
}

impl ClockConfig {
    /// The oscillator of this configuration, checked; errors name the key under `prefix`
    /// (`gnss.signals.clock`): NaN, infinite, negative or absurd coefficients, a `custom`
    /// oscillator without all three coefficients, g-sensitivities beyond 1e-6 per g,
    /// initial bias beyond 1 s or drift beyond 1e-3.
    pub fn resolve(&self, prefix: &str) -> Result<OscillatorModel, ConfigError> {
        let err = |k: &str, p: String| Err(ConfigError::key(format!("{prefix}.{k}"), p));
        let mut h = self.oscillator.preset().unwrap_or_default();
        for (key, value, slot) in [
            ("h0", self.h0, &mut h.h0_s),
            ("h_minus1", self.h_minus1, &mut h.h_minus1),
            ("h_minus2", self.h_minus2, &mut h.h_minus2_per_s),
        ] {
            match value {
                Some(v) if !(v.is_finite() && (0.0..=H_MAX).contains(&v)) => {
                    return err(key, format!("must be in [0, {H_MAX:e}], got {v}"));
                }
                Some(v) => *slot = v,
                None if self.oscillator == OscillatorKind::Custom => {
                    return err(
                        key,
                        "required with oscillator = \"custom\" (all of h0, h_minus1, h_minus2)"
                            .into(),
                    );
                }
                None => {}
            }
        }
        let g = self.g_sensitivity_per_g;
        if !g
            .iter()
            .all(|x| x.is_finite() && x.abs() <= G_SENSITIVITY_MAX_PER_G)
        {
            return err(
                "g_sensitivity_per_g",
                format!(
                    "each axis must be finite, within +-{G_SENSITIVITY_MAX_PER_G:e} per g \
                     (a TCXO is ~1e-9), got {g:?}"
                ),
            );
        }
        if !(self.bias_init_s.is_finite() && self.bias_init_s.abs() <= 1.0) {
            return err(
                "bias_init_s",
                format!("must be within [-1, 1] s, got {}", self.bias_init_s),
            );
        }
        if self.jumps.windows(2).any(|w| w[1].t_s < w[0].t_s) {
            return Err(ConfigError::key(
                format!("{prefix}.jumps"),
                "must be in ascending t_s",
            ));
        }
        for (i, j) in self.jumps.iter().enumerate() {
            for (k, v, hi) in [
                ("t_s", j.t_s, 1e9),
                ("phase_s", j.phase_s.abs(), 1.0),
                ("freq_s_per_s", j.freq_s_per_s.abs(), 1e-3),
            ] {
                if !(v.is_finite() && (0.0..=hi).contains(&v)) {
                    return Err(ConfigError::key(
                        format!("{prefix}.jumps[{i}].{k}"),
                        format!("must be finite, within {hi} (in size) and t_s >= 0, got {v}"),
                    ));
                }
            }
        }
        if !(self.drift_init_s_per_s.is_finite() && self.drift_init_s_per_s.abs() <= 1e-3) {
            return err(
                "drift_init_s_per_s",
                format!(
                    "must be within [-1e-3, 1e-3], got {}",
                    self.drift_init_s_per_s
                ),
            );
        }
        let q = if self.oscillator == OscillatorKind::Paper && self.h_minus2.is_none() {
            // Exactly the Wiener clock's q (and so its draws).
            let w = 2.0 * PI * PAPER_REF_CARRIER_HZ;
            PAPER_PSD_RAD2PS3 / (w * w)
        } else {
            2.0 * PI * PI * h.h_minus2_per_s
        };
        Ok(OscillatorModel {
            kind: self.oscillator,
            power_law: h,
            random_walk_intensity_per_s: q,
            g_sensitivity_per_g: Vector3::from(g),
        })
    }
}

/// One Gauss-Markov component of the flicker ladder, with its discretization for the last
/// step length.
#[derive(Debug, Clone)]
struct FlickerComponent {
    tau_s: f64,
    /// Stationary variance of its frequency, (s/s)^2.
    var: f64,
    /// Its frequency, s/s.
    y: f64,
    /// Step (dt, phi, T (1 - phi), Cholesky l_yy, l_xy, l_xx) for `dt`.
    step: Option<[f64; 6]>,
}

impl FlickerComponent {
    /// The discretization over `dt_s`, cached for the step it was last asked for.
    fn step_coefficients(&mut self, dt_s: f64) -> [f64; 6] {
        match self.step {
            Some(k) if k[0] == dt_s => k,
            _ => {
                let k = self.coefficients(dt_s);
                self.step = Some(k);
                k
            }
        }
    }

    /// Exact discretization over `dt_s` (see the module doc).
    fn coefficients(&self, dt_s: f64) -> [f64; 6] {
        let (t, s) = (self.tau_s, self.var);
        let a = dt_s / t;
        let em = -(-a).exp_m1(); // 1 - phi
        let phi = 1.0 - em;
        let var_y = s * em * (2.0 - em);
        let cov = s * t * em * em;
        // a - (1 - phi) - (1 - phi)^2 / 2 = sum_{n>=3} (-1)^(n+1) (2^(n-1) - 2) a^n / n!.
        let g = if a < 0.5 {
            let (mut term, mut sum) = (a * a / 2.0, 0.0); // a^n / n! from n = 2
            for n in 3..=30 {
                term *= a / n as f64;
                let c = (2f64.powi(n - 1) - 2.0) * term;
                sum += if n % 2 == 1 { c } else { -c };
            }
            sum
        } else {
            a - em - em * em / 2.0
        };
        let var_x = 2.0 * s * t * t * g;
        let l_yy = var_y.sqrt();
        let l_xy = if l_yy > 0.0 { cov / l_yy } else { 0.0 };
        let l_xx = (var_x - l_xy * l_xy).max(0.0).sqrt();
        [dt_s, phi, t * em, l_yy, l_xy, l_xx]
    }
}

/// The parts of the clock's frequency ([`ReceiverClock::drift_s_per_s`]), s/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftComponents {
    /// Random-walk FM (with the initial drift), at the last step's end.
    pub random_walk_s_per_s: f64,
    /// White FM, its mean over the last step (0 before the first).
    pub white_fm_s_per_s: f64,
    /// Flicker FM, its mean over the last step (before the first: the components' sum).
    pub flicker_s_per_s: f64,
    /// g-sensitivity at the last specific force.
    pub g_sensitivity_s_per_s: f64,
}

/// The receiver clock process.
#[derive(Debug, Clone)]
pub struct ReceiverClock {
    model: OscillatorModel,
    bias_s: f64,
    /// Random-walk-FM frequency (with the initial drift), s/s.
    rw_drift_s_per_s: f64,
    flicker: Vec<FlickerComponent>,
    /// The first of `flicker` with a time constant of at least [`FLICKER_SLOW_TAU_S`]: those
    /// are drawn on the coarse grid (see [`ReceiverClock::step`]).
    flicker_slow_from: usize,
    /// Time left in the slow components' coarse interval, s, and their mean frequency over
    /// it, s/s.
    flicker_slow_dt_s: f64,
    flicker_slow_sum_s_per_s: f64,
    /// Mean white-FM and flicker-FM frequency over the last step, s/s.
    white_mean_s_per_s: f64,
    flicker_mean_s_per_s: f64,
    g_drift_s_per_s: f64,
    rng_rw: NavRng,
    rng_white: NavRng,
    rng_flicker: NavRng,
}

impl ReceiverClock {
    /// The clock of `cfg` (checked: the errors name keys under `gnss.signals.clock`). RNG
    /// streams: `gnss.clock` (random-walk FM), `gnss.clock.white-fm`,
    /// `gnss.clock.flicker-fm` (its initial states, then its steps), instance 0 each: a
    /// term switched on or off changes no other term's noise.
    pub fn new(cfg: &ClockConfig, seed: u64) -> Result<Self, ConfigError> {
        let model = cfg.resolve("gnss.signals.clock")?;
        let mut rng_flicker = rng::stream(seed, "gnss.clock.flicker-fm", 0);
        let mut flicker = Vec::new();
        if model.power_law.h_minus1 > 0.0 {
            let ln_r = std::f64::consts::LN_10 / FLICKER_PER_DECADE;
            let var = model.power_law.h_minus1 * ln_r;
            flicker.reserve_exact(FLICKER_COMPONENTS);
            for k in 0..FLICKER_COMPONENTS {
                let z: f64 = StandardNormal.sample(&mut rng_flicker);
                flicker.push(FlickerComponent {
                    tau_s: FLICKER_TAU_MIN_S * (k as f64 * ln_r).exp(),
                    var,
                    y: var.sqrt() * z,
                    step: None,
                });
            }
        }
        let flicker_slow_from = flicker
            .iter()
            .position(|c| c.tau_s >= FLICKER_SLOW_TAU_S)
            .unwrap_or(flicker.len());
        let flicker_slow_sum_s_per_s = 0.0;
        Ok(ReceiverClock {
            flicker_slow_from,
            flicker_slow_dt_s: 0.0,
            flicker_slow_sum_s_per_s,
            bias_s: cfg.bias_init_s,
            rw_drift_s_per_s: cfg.drift_init_s_per_s,
            white_mean_s_per_s: 0.0,
            flicker_mean_s_per_s: flicker.iter().map(|c| c.y).fold(0.0, |a, y| a + y),
            flicker,
            g_drift_s_per_s: 0.0,
            rng_rw: rng::stream(seed, "gnss.clock", 0),
            rng_white: rng::stream(seed, "gnss.clock.white-fm", 0),
            rng_flicker,
            model,
        })
    }

    /// The oscillator it runs.
    pub fn model(&self) -> &OscillatorModel {
        &self.model
    }

    /// Sets the true specific force (body axes, m/s^2) the crystal feels now, without
    /// advancing time (the first sample of a run; the g-sensitivity term starts at zero).
    pub fn set_specific_force(&mut self, specific_force_body_mps2: &Vector3<f64>) {
        self.g_drift_s_per_s =
            self.model.g_sensitivity_per_g.dot(specific_force_body_mps2) / G0_MPS2;
    }

    /// Advances the clock by `dt_s` to a time where the crystal feels
    /// `specific_force_body_mps2` (body axes, m/s^2): the noise terms as [`Self::step`], the
    /// g-sensitivity by the trapezoid rule between the previous and this specific force.
    pub fn step_with_specific_force(&mut self, dt_s: f64, specific_force_body_mps2: &Vector3<f64>) {
        let g_before = self.g_drift_s_per_s;
        self.set_specific_force(specific_force_body_mps2);
        if dt_s <= 0.0 {
            return;
        }
        self.step_noise(dt_s);
        if self.model.g_sensitivity_per_g != Vector3::zeros() {
            self.bias_s += 0.5 * (g_before + self.g_drift_s_per_s) * dt_s;
        }
    }

    /// Advances the clock by `dt_s` (> 0; otherwise nothing) with exact draws of every
    /// noise term; the g-sensitivity term (if any) is held at the last specific force.
    /// Draw order: random-walk FM (two normals), white FM (one), flicker (two per
    /// component, in order); a term that is zero draws nothing.
    pub fn step(&mut self, dt_s: f64) {
        if dt_s <= 0.0 {
            return;
        }
        self.step_noise(dt_s);
        if self.g_drift_s_per_s != 0.0 {
            self.bias_s += self.g_drift_s_per_s * dt_s;
        }
    }

    /// The noise terms and the drift's integral over `dt_s` > 0 (everything but the
    /// g-sensitivity).
    fn step_noise(&mut self, dt_s: f64) {
        let q = self.model.random_walk_intensity_per_s;
        if q > 0.0 {
            // Cholesky of q [[dt^3/3, dt^2/2], [dt^2/2, dt]] (the Wiener clock's draw, kept
            // operation for operation: the paper's oscillator is bit-identical to it).
            let l11 = (q * dt_s.powi(3) / 3.0).sqrt();
            let l21 = q * dt_s * dt_s / 2.0 / l11.max(f64::MIN_POSITIVE);
            let l22 = (q * dt_s - l21 * l21).max(0.0).sqrt();
            let z1: f64 = StandardNormal.sample(&mut self.rng_rw);
            let z2: f64 = StandardNormal.sample(&mut self.rng_rw);
            self.bias_s += self.rw_drift_s_per_s * dt_s + l11 * z1;
            self.rw_drift_s_per_s += l21 * z1 + l22 * z2;
        } else {
            self.bias_s += self.rw_drift_s_per_s * dt_s;
        }
        let h0 = self.model.power_law.h0_s;
        if h0 > 0.0 {
            let z: f64 = StandardNormal.sample(&mut self.rng_white);
            let dx = (0.5 * h0 * dt_s).sqrt() * z;
            self.bias_s += dx;
            self.white_mean_s_per_s = dx / dt_s;
        }
        if !self.flicker.is_empty() {
            // Fast components every step; the slow ones (time constants of 0.3 s and more)
            // hold their frequency over the coarse grid of FLICKER_SLOW_STEP_S and are drawn
            // exactly over it at its points, the phase then corrected to their exact
            // integral: exact at the grid points, a constant frequency between (what it
            // misses is their change over 10 ms, ~1e-13 s of phase for a TCXO).
            let slow_from = self.flicker_slow_from;
            let rng = &mut self.rng_flicker;
            let mut dx = 0.0;
            for c in &mut self.flicker[..slow_from] {
                let k = c.step_coefficients(dt_s);
                let z1: f64 = StandardNormal.sample(rng);
                let z2: f64 = StandardNormal.sample(rng);
                dx += k[2] * c.y + k[4] * z1 + k[5] * z2;
                c.y = k[1] * c.y + k[3] * z1;
            }
            // The slow components over the coarse interval in progress run at its mean
            // frequency (drawn exactly at the interval's start, over the whole of it); a
            // step that crosses the interval's end takes the next one's for its remainder.
            let mut left = dt_s;
            while left > 0.0 {
                if self.flicker_slow_dt_s <= 0.0 {
                    self.draw_slow_flicker(dt_s.max(FLICKER_SLOW_STEP_S));
                }
                let part = left.min(self.flicker_slow_dt_s);
                dx += self.flicker_slow_sum_s_per_s * part;
                self.flicker_slow_dt_s -= part;
                left -= part;
                if self.flicker_slow_dt_s < 1e-12 {
                    self.flicker_slow_dt_s = 0.0;
                }
            }
            self.bias_s += dx;
            self.flicker_mean_s_per_s = dx / dt_s;
        }
    }

    /// A step of the bias (s) and of the frequency (s/s), now.
    pub fn jump(&mut self, phase_s: f64, freq_s_per_s: f64) {
        self.bias_s += phase_s;
        self.rw_drift_s_per_s += freq_s_per_s;
    }

    /// Draws the slow flicker components over the coming coarse interval of `span_s`: their
    /// new frequencies and, as the interval's mean frequency, their exact integral over it.
    fn draw_slow_flicker(&mut self, span_s: f64) {
        let slow_from = self.flicker_slow_from;
        let rng = &mut self.rng_flicker;
        let mut integral = 0.0;
        for c in &mut self.flicker[slow_from..] {
            let k = c.step_coefficients(span_s);
            let z1: f64 = StandardNormal.sample(rng);
            let z2: f64 = StandardNormal.sample(rng);
            integral += k[2] * c.y + k[4] * z1 + k[5] * z2;
            c.y = k[1] * c.y + k[3] * z1;
        }
        self.flicker_slow_sum_s_per_s = integral / span_s;
        self.flicker_slow_dt_s = span_s;
    }

    /// Clock bias (receiver time minus GPS time), s.
    pub fn bias_s(&self) -> f64 {
        self.bias_s
    }
    /// Clock drift (fractional frequency) over the last step, s/s: the white- and
    /// flicker-FM means over the step, the random walk and the g-sensitivity at its end
    /// (module doc). Only the terms that are on are added (the paper's is its random walk,
    /// bit for bit).
    pub fn drift_s_per_s(&self) -> f64 {
        let mut y = self.rw_drift_s_per_s;
        if self.model.power_law.h0_s > 0.0 {
            y += self.white_mean_s_per_s;
        }
        if !self.flicker.is_empty() {
            y += self.flicker_mean_s_per_s;
        }
        if self.g_drift_s_per_s != 0.0 {
            y += self.g_drift_s_per_s;
        }
        y
    }
    /// The drift's parts.
    pub fn drift_components(&self) -> DriftComponents {
        DriftComponents {
            random_walk_s_per_s: self.rw_drift_s_per_s,
            white_fm_s_per_s: self.white_mean_s_per_s,
            flicker_s_per_s: self.flicker_mean_s_per_s,
            g_sensitivity_s_per_s: self.g_drift_s_per_s,
        }
    }
}

#[cfg(test)]
#[path = "clock_tests.rs"]
mod tests;
