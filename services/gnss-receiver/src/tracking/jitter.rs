//! The tracking loops' noise formulas (Kaplan & Hegarty 2nd ed. ch. 5, the tracking oracle):
//! code and carrier thermal jitter, the oscillator's phase jitter through Kaplan's 3rd-order
//! loop, and that loop's natural frequency. Pure kernels:
//! the measurement-level model draws its noise from them and the channel bank reports its
//! observables' sigmas with them.

use crate::sim::clock::PowerLaw;
use crate::tracking::loop_filter::{THIRD_ORDER_A3, THIRD_ORDER_B3, THIRD_ORDER_BN_PER_OMEGA0};
use std::f64::consts::PI;
use std::sync::OnceLock;

/// Code tracking jitter, chips: coherent DLL for a pilot, noncoherent EMLP otherwise.
pub fn dll_sigma_chips(bn_hz: f64, d_chips: f64, cn0_hz: f64, t_s: f64, pilot: bool) -> f64 {
    let coherent = (bn_hz * d_chips / (2.0 * cn0_hz)).sqrt();
    if pilot {
        coherent
    } else {
        coherent * (1.0 + 2.0 / ((2.0 - d_chips) * t_s * cn0_hz)).sqrt()
    }
}

/// PLL thermal jitter, rad: coherent (pilot) or Costas (data, squaring loss).
pub fn pll_sigma_rad(bn_hz: f64, cn0_hz: f64, t_s: f64, pilot: bool) -> f64 {
    let v = bn_hz / cn0_hz;
    if pilot {
        v.sqrt()
    } else {
        (v * (1.0 + 1.0 / (2.0 * t_s * cn0_hz))).sqrt()
    }
}

/// Natural frequency of Kaplan's 3rd-order loop of noise bandwidth `bn_hz`, rad/s.
pub fn omega0_3rd_order(bn_hz: f64) -> f64 {
    bn_hz / 0.7845
}

/// Phase jitter of a Wiener-frequency oscillator of phase PSD `s_rad2ps3` through a
/// 3rd-order loop, rad^2: S / (2 (a3 b3 - 1) omega0^3), the closed form of the random-walk
/// FM term of [`pll_oscillator_phase_variance_rad2`].
pub fn oscillator_phase_var_rad2(s_rad2ps3: f64, bn_hz: f64) -> f64 {
    s_rad2ps3 / (2.0 * (1.1 * 2.4 - 1.0) * omega0_3rd_order(bn_hz).powi(3))
}

/// The three dimensionless loop integrals `I_n = int_0^inf u^(n-2) |1 - H(j u)|^2 du`
/// (n = 0, -1, -2) of Kaplan's 3rd-order loop at omega0 = 1, `|1 - H(ju)|^2 = u^6 / P(u^2)`,
/// `P(w) = w^3 + (a3^2 - 2 b3) w^2 + (b3^2 - 2 a3) w + 1` (a3 = 1.1, b3 = 2.4). Trapezoid
/// rule in `v = ln u` over [-40, 40], step 0.02: the integrand in v is analytic in the
/// strip |Im v| < 0.22 (the angle of the closed-loop poles from the imaginary axis) and
/// falls off at least as e^(-|v|), so the rule's error is ~e^(-2 pi 0.22 / 0.02) and the
/// truncation ~e^(-40): the result is exact to rounding (tested against the closed forms of
/// the white and random-walk terms and a residue evaluation of the flicker one, 1e-12).
fn kaplan_third_order_integrals() -> &'static [f64; 3] {
    static I: OnceLock<[f64; 3]> = OnceLock::new();
    I.get_or_init(|| {
        let (a, b) = (THIRD_ORDER_A3, THIRD_ORDER_B3);
        let (c2, c1) = (a * a - 2.0 * b, b * b - 2.0 * a);
        let h = 0.02;
        let n = (40.0 / h) as i32;
        let mut s = [0.0; 3];
        for k in -n..=n {
            let u = (f64::from(k) * h).exp();
            let w = u * u;
            // u^(n-2) G(u) du = u^(n-1) G(u) dv, G = u^6 / P(u^2).
            let g = w * w * w / (((w + c2) * w + c1) * w + 1.0);
            s[0] += g / u;
            s[1] += g / w;
            s[2] += g / (w * u);
        }
        s.map(|x| x * h)
    })
}

/// Carrier-phase variance (rad^2) that Kaplan's 3rd-order PLL (continuous-time,
/// `H(s) = (a3 w0 s^2 + b3 w0^2 s + w0^3) / (s^3 + a3 w0 s^2 + b3 w0^2 s + w0^3)`,
/// `w0 = Bn / 0.7845`, Kaplan & Hegarty 2nd ed. table 5.6) of noise bandwidth `bn_hz`
/// leaves from the oscillator `h` at carrier `carrier_hz`, per term `[white FM, flicker FM,
/// random-walk FM]`: `int_0^inf S_phi(f) |1 - H(f)|^2 df` with
/// `S_phi(f) = f_c^2 S_y(f) / f^2` (tracking oracle). With `u = 2 pi f / w0` each term is
/// `f_c^2 h_n (2 pi / w0)^(1-n) I_n` with the dimensionless integrals of
/// [`kaplan_third_order_integrals`] (numerical, exact to rounding): white FM falls as
/// Bn^-1, flicker as Bn^-2, random walk as Bn^-3 (`0.3049 S / w0^3`, the oracle's closed
/// form). The g-sensitivity is not in it. For a discrete loop at Bn T not small (42 Hz at
/// 1 ms is 45.5 Hz in effect) pass the loop's actual noise bandwidth.
pub fn pll_oscillator_phase_variance_terms_rad2(
    h: &PowerLaw,
    carrier_hz: f64,
    bn_hz: f64,
) -> [f64; 3] {
    let i = kaplan_third_order_integrals();
    let g = 2.0 * PI * THIRD_ORDER_BN_PER_OMEGA0 / bn_hz; // 2 pi / w0, s
    let fc2 = carrier_hz * carrier_hz;
    [
        fc2 * h.h0_s * g * i[0],
        fc2 * h.h_minus1 * g * g * i[1],
        fc2 * h.h_minus2_per_s * g * g * g * i[2],
    ]
}

/// The sum of [`pll_oscillator_phase_variance_terms_rad2`], rad^2.
pub fn pll_oscillator_phase_variance_rad2(h: &PowerLaw, carrier_hz: f64, bn_hz: f64) -> f64 {
    pll_oscillator_phase_variance_terms_rad2(h, carrier_hz, bn_hz)
        .iter()
        .sum()
}

#[cfg(test)]
#[path = "jitter_tests.rs"]
mod tests;
