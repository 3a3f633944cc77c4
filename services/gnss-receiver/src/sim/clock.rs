//! Receiver clock: bias and drift of a Wiener-frequency (random-walk FM) oscillator, common
//! to all channels.
//!
//! Model (paper; tracking oracle): the oscillator phase at the reference carrier f_ref has a
//! frequency that is a Wiener process with PSD S (rad^2/s^3; the paper writes rad^2/s^2).
//! Discrete step over dt, state [phase rad, frequency rad/s]: x+ = F x + w,
//! F = [[1, dt], [0, 1]], Q = S [[dt^3/3, dt^2/2], [dt^2/2, dt]]. In seconds: bias =
//! phase / (2 pi f_ref), drift = frequency / (2 pi f_ref), so the drift random-walk intensity
//! is q = S / (2 pi f_ref)^2 s^2/s^3 and the Allan variance is sigma_y^2(tau) = q tau / 3
//! (S = 11 at 1202.025 MHz: sigma_y(1 s) = 2.5e-10).

use navbox_common::rng::{self, NavRng};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Receiver clock settings (part of the receiver config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockConfig {
    /// Phase PSD of the Wiener-frequency oscillator at `ref_carrier_hz`, rad^2/s^3.
    #[serde(default = "default_psd")]
    pub oscillator_psd_rad2ps3: f64,
    /// Carrier at which the PSD is stated, Hz (the paper's L3OC).
    #[serde(default = "default_ref_hz")]
    pub ref_carrier_hz: f64,
    /// Initial bias (receiver time minus GPS time), s.
    #[serde(default = "default_bias")]
    pub bias_init_s: f64,
    /// Initial drift, s/s.
    #[serde(default = "default_drift")]
    pub drift_init_s_per_s: f64,
}

fn default_psd() -> f64 {
    11.0
}
fn default_ref_hz() -> f64 {
    1_202.025e6
}
fn default_bias() -> f64 {
    1.0e-4
}
fn default_drift() -> f64 {
    1.0e-8
}

impl Default for ClockConfig {
    fn default() -> Self {
        ClockConfig {
            oscillator_psd_rad2ps3: default_psd(),
            ref_carrier_hz: default_ref_hz(),
            bias_init_s: default_bias(),
            drift_init_s_per_s: default_drift(),
        }
    }
}

/// The receiver clock process.
#[derive(Debug, Clone)]
pub struct ReceiverClock {
    /// Drift random-walk intensity q = S / (2 pi f_ref)^2, s^2/s^3.
    q_s2ps3: f64,
    bias_s: f64,
    drift_s_per_s: f64,
    rng: NavRng,
}

impl ReceiverClock {
    /// RNG stream `gnss.clock`, instance 0.
    pub fn new(cfg: &ClockConfig, seed: u64) -> Self {
        let w = 2.0 * PI * cfg.ref_carrier_hz;
        ReceiverClock {
            q_s2ps3: cfg.oscillator_psd_rad2ps3 / (w * w),
            bias_s: cfg.bias_init_s,
            drift_s_per_s: cfg.drift_init_s_per_s,
            rng: rng::stream(seed, "gnss.clock", 0),
        }
    }

    /// Advances the clock by `dt_s` (>= 0) with an exact draw of the discrete noise.
    pub fn step(&mut self, dt_s: f64) {
        if dt_s <= 0.0 {
            return;
        }
        let q = self.q_s2ps3;
        // Cholesky of q [[dt^3/3, dt^2/2], [dt^2/2, dt]].
        let l11 = (q * dt_s.powi(3) / 3.0).sqrt();
        let l21 = q * dt_s * dt_s / 2.0 / l11.max(f64::MIN_POSITIVE);
        let l22 = (q * dt_s - l21 * l21).max(0.0).sqrt();
        let z1: f64 = StandardNormal.sample(&mut self.rng);
        let z2: f64 = StandardNormal.sample(&mut self.rng);
        self.bias_s += self.drift_s_per_s * dt_s + l11 * z1;
        self.drift_s_per_s += l21 * z1 + l22 * z2;
    }

    pub fn bias_s(&self) -> f64 {
        self.bias_s
    }
    pub fn drift_s_per_s(&self) -> f64 {
        self.drift_s_per_s
    }
    /// Drift random-walk intensity, s^2/s^3.
    pub fn q_s2ps3(&self) -> f64 {
        self.q_s2ps3
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Drift variance grows as q t and the Allan variance matches q tau / 3, over an
    /// ensemble of clocks (independent seeds), stepped at 1 ms.
    #[test]
    fn drift_variance_and_allan_variance() {
        let cfg = ClockConfig {
            bias_init_s: 0.0,
            drift_init_s_per_s: 0.0,
            ..Default::default()
        };
        let n = 400;
        let tau = 1.0;
        let (mut var_drift, mut avar) = (0.0, 0.0);
        let mut q = 0.0;
        for seed in 0..n {
            let mut c = ReceiverClock::new(&cfg, seed);
            q = c.q_s2ps3();
            let mut x = [0.0; 3];
            for (k, xk) in x.iter_mut().enumerate() {
                if k > 0 {
                    for _ in 0..1000 {
                        c.step(1e-3);
                    }
                }
                *xk = c.bias_s();
            }
            var_drift += c.drift_s_per_s().powi(2);
            // Overlapping-free Allan variance from three phase samples tau apart.
            avar += (x[2] - 2.0 * x[1] + x[0]).powi(2) / (2.0 * tau * tau);
        }
        let (var_drift, avar) = (var_drift / n as f64, avar / n as f64);
        let expect_drift = q * 2.0 * tau;
        // Chi-square with 400 dof: 1-sigma relative error 7 %; accept 25 %.
        assert!(
            (var_drift / expect_drift - 1.0).abs() < 0.25,
            "{var_drift} vs {expect_drift}"
        );
        // The first Allan sample starts from zero drift: E = q tau / 3 exactly for the
        // random-walk FM process regardless of the initial drift.
        let expect_avar = q * tau / 3.0;
        assert!(
            (avar / expect_avar - 1.0).abs() < 0.25,
            "{avar} vs {expect_avar}"
        );
        // S = 11 rad^2/s^3 at L3: sigma_y(1 s) ~ 2.5e-10 (oracle: 1e-10 .. 2.5e-10).
        assert!(((q / 3.0).sqrt() - 2.5e-10).abs() < 0.1e-10);
    }

    #[test]
    fn deterministic_and_drift_integrates() {
        let cfg = ClockConfig {
            oscillator_psd_rad2ps3: 0.0,
            ..Default::default()
        };
        let mut c = ReceiverClock::new(&cfg, 1);
        c.step(10.0);
        assert!((c.bias_s() - (1e-4 + 1e-7)).abs() < 1e-18);
        let mut a = ReceiverClock::new(&ClockConfig::default(), 7);
        let mut b = ReceiverClock::new(&ClockConfig::default(), 7);
        for _ in 0..100 {
            a.step(0.1);
            b.step(0.1);
        }
        assert_eq!(a.bias_s(), b.bias_s());
    }
}
