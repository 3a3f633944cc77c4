//! The tracking loops' noise formulas (Kaplan & Hegarty 2nd ed. ch. 5, the tracking oracle):
//! code and carrier thermal jitter and the 3rd-order loop's natural frequency. Pure kernels:
//! the measurement-level model draws its noise from them and the channel bank reports its
//! observables' sigmas with them.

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
/// FM term of [`crate::sim::clock::pll_oscillator_phase_variance_rad2`].
pub fn oscillator_phase_var_rad2(s_rad2ps3: f64, bn_hz: f64) -> f64 {
    s_rad2ps3 / (2.0 * (1.1 * 2.4 - 1.0) * omega0_3rd_order(bn_hz).powi(3))
}
