//! IMU grades: the one table of sensor error statistics. The IMU simulator
//! (`imu_frontend::imu_model`) draws its errors from it and the filter
//! (`nav_computer::ekf`) takes its process noise, Wiener intensities and the initial sigmas
//! of its sensor-error states from it, so the filter's default model *is* the simulated IMU.
//!
//! Statistics per sensor triad ([`TriadStats`]; gyro in rad/s, accelerometer in m/s^2), all
//! 1 sigma, for the error model of the paper's eq. (1)-(2)
//! (`w~ = (I + m) W + b + n`, `m` in the pivot-axis form):
//! - initial bias `b`, scale factor (`m11, m22, m33`), misalignment (`m21, m23, m31, m32`, rad);
//! - white noise `n`, stated as 1 sigma **per sample at a stated rate** (the paper's Table 1
//!   gives it per 1 kHz sample). At another rate the per-sample sigma scales with
//!   `sqrt(rate / stated rate)`, which keeps the random walk fixed:
//!   `ARW = sigma sqrt(T)` rad/sqrt(s), `VRW = sigma sqrt(T)` m/s/sqrt(s), and the power
//!   spectral density `sigma^2 T` that the filter integrates ([`TriadStats::noise_psd`]);
//! - Wiener intensities `q` of bias, scale and misalignment (units per sqrt(s): the value
//!   walks by `q sqrt(dt) N(0,1)`). The paper gives none; the grades follow two documented
//!   rules: **10 % of the 1-sigma value per sqrt(hour)** for biases and scale factors (the
//!   thermally driven terms, [`WALK_FRACTION_PER_SQRT_H`]) and **1 %** for misalignments
//!   ([`MISALIGN_WALK_FRACTION_PER_SQRT_H`]), which the mechanical mounting holds far more
//!   stable (at 10 %/sqrt(h) the misalignment walk alone dominates the Table 2 outage error).
//!
//! Grades ([`ImuGrade`]):
//! - `ideal`: every statistic zero.
//! - `tactical`: the paper's Table 1: gyro bias 0.1 deg/h, scale 1e-4, misalignment 5 arcmin,
//!   noise 1.8e-7 rad/s; accelerometer bias 1e-4 g, scale 1e-4, misalignment 5 arcmin,
//!   noise 1.72e-5 m/s^2 (per 1 kHz sample: ARW 5.69e-9 rad/sqrt(s) = 1.96e-5 deg/sqrt(h),
//!   VRW 5.44e-7 m/s/sqrt(s) = 3.26e-5 m/s/sqrt(h)).
//! - `navigation`: a navigation-grade (ring-laser / fibre-optic gyro) IMU of our choosing, ten
//!   times better than `tactical` in bias and scale: gyro bias 0.01 deg/h, scale 1e-5,
//!   misalignment 0.5 arcmin, ARW 0.002 deg/sqrt(h); accelerometer bias 1e-5 g (10 ug),
//!   scale 1e-5, misalignment 0.5 arcmin, VRW 1e-5 m/s/sqrt(s). It gyrocompasses to
//!   ~4 arcmin at 55 deg latitude, where `tactical` reaches ~40 arcmin and `mems` nothing.
//! - `mems`: an industrial MEMS IMU of our choosing (ADIS16470 / BMI088 class after factory
//!   calibration): gyro bias 10 deg/h, scale 1e-3, misalignment 1 mrad,
//!   ARW 0.3 deg/sqrt(h); accelerometer bias 2 mg, scale 1e-3, misalignment 1 mrad,
//!   VRW 0.05 m/s/sqrt(h).
//! - `custom`: no table entry; every statistic must be given by the user
//!   ([`ImuGrade::stats`] returns `None`).

use crate::units::{
    ARCMIN_TO_RAD, DEG_PER_H_TO_RADPS, DEG_PER_SQRT_H_TO_RAD_PER_SQRT_S, G0_MPS2, MG_TO_MPS2,
    MRAD_TO_RAD, SQRT_S_PER_SQRT_H,
};
use serde::{Deserialize, Serialize};

/// Rate at which the table states the per-sample noise sigmas (Table 1: per 1 kHz sample), Hz.
pub const GRADE_NOISE_RATE_HZ: f64 = 1000.0;
/// Wiener intensity rule for biases and scale factors: fraction of the 1-sigma value per
/// sqrt(hour).
pub const WALK_FRACTION_PER_SQRT_H: f64 = 0.1;
/// Wiener intensity rule for misalignments: fraction of the 1-sigma value per sqrt(hour)
/// (5 arcmin drifts 0.05 arcmin/sqrt(h)).
pub const MISALIGN_WALK_FRACTION_PER_SQRT_H: f64 = 0.01;

/// IMU quality grade (`imu.grade`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImuGrade {
    /// No errors at all: the simulated output equals the true increments bit for bit.
    Ideal,
    /// A navigation-grade IMU (RLG / FOG class): ten times better than tactical.
    Navigation,
    /// The paper's Table 1.
    #[default]
    Tactical,
    /// A typical industrial MEMS IMU (ADIS16470 / BMI088 class, calibrated).
    Mems,
    /// No grade defaults: every statistic is given in the scenario.
    Custom,
}

/// Error statistics of one sensor triad (gyro: rad/s; accelerometer: m/s^2), 1 sigma.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriadStats {
    /// Initial bias, rad/s | m/s^2.
    pub bias_sigma: f64,
    /// Initial scale-factor error (m11, m22, m33), dimensionless.
    pub scale_sigma: f64,
    /// Initial misalignment (m21, m23, m31, m32), rad.
    pub misalign_sigma_rad: f64,
    /// White noise per sample at the `rate_hz` of the enclosing [`ImuStats`], rad/s | m/s^2.
    pub noise_sigma: f64,
    /// Bias Wiener intensity, (rad/s | m/s^2) per sqrt(s).
    pub bias_walk_per_sqrt_s: f64,
    /// Scale-factor Wiener intensity, 1/sqrt(s).
    pub scale_walk_per_sqrt_s: f64,
    /// Misalignment Wiener intensity, rad/sqrt(s).
    pub misalign_walk_rad_per_sqrt_s: f64,
}

impl TriadStats {
    pub const ZERO: TriadStats = TriadStats {
        bias_sigma: 0.0,
        scale_sigma: 0.0,
        misalign_sigma_rad: 0.0,
        noise_sigma: 0.0,
        bias_walk_per_sqrt_s: 0.0,
        scale_walk_per_sqrt_s: 0.0,
        misalign_walk_rad_per_sqrt_s: 0.0,
    };

    /// A table entry: the 1-sigmas, the noise given per sample at [`GRADE_NOISE_RATE_HZ`] and
    /// converted to `rate_hz` at constant random walk, the walks by the two rules.
    fn graded(
        bias: f64,
        scale: f64,
        misalign_rad: f64,
        noise_at_grade_rate: f64,
        rate_hz: f64,
    ) -> Self {
        let w = WALK_FRACTION_PER_SQRT_H / SQRT_S_PER_SQRT_H;
        let wm = MISALIGN_WALK_FRACTION_PER_SQRT_H / SQRT_S_PER_SQRT_H;
        TriadStats {
            bias_sigma: bias,
            scale_sigma: scale,
            misalign_sigma_rad: misalign_rad,
            noise_sigma: noise_at_grade_rate * (rate_hz / GRADE_NOISE_RATE_HZ).sqrt(),
            bias_walk_per_sqrt_s: w * bias,
            scale_walk_per_sqrt_s: w * scale,
            misalign_walk_rad_per_sqrt_s: wm * misalign_rad,
        }
    }

    /// Power spectral density of the white noise, `sigma^2 / rate_hz` = `sigma^2 T`
    /// ((rad/s)^2 s = rad^2/s | (m/s)^2/s): the variance per second it adds to the integrated
    /// angle | velocity. `rate_hz` is the rate at which `noise_sigma` is per sample.
    pub fn noise_psd(&self, rate_hz: f64) -> f64 {
        self.noise_sigma.powi(2) / rate_hz
    }

    /// Random walk of the white noise, `sigma sqrt(T)`: rad/sqrt(s) (ARW) | m/s/sqrt(s) (VRW).
    pub fn random_walk_per_sqrt_s(&self, rate_hz: f64) -> f64 {
        self.noise_sigma / rate_hz.sqrt()
    }
}

/// Error statistics of an IMU: both triads, with the rate their per-sample noise refers to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuStats {
    /// Sample rate, Hz: the noise sigmas are per sample at this rate.
    pub rate_hz: f64,
    pub gyro: TriadStats,
    pub accel: TriadStats,
}

impl ImuStats {
    /// All zero (the `ideal` grade).
    pub fn zero(rate_hz: f64) -> Self {
        ImuStats {
            rate_hz,
            gyro: TriadStats::ZERO,
            accel: TriadStats::ZERO,
        }
    }

    /// Gyro white noise as angle-random-walk PSD, rad^2/s.
    pub fn gyro_noise_psd_rad2ps(&self) -> f64 {
        self.gyro.noise_psd(self.rate_hz)
    }

    /// Accelerometer white noise as velocity-random-walk PSD, (m/s)^2/s.
    pub fn accel_noise_psd_m2ps3(&self) -> f64 {
        self.accel.noise_psd(self.rate_hz)
    }
}

impl ImuGrade {
    /// The table entry of the grade at `rate_hz` (noise per sample at that rate); `None` for
    /// `custom`, which has none.
    pub fn stats(self, rate_hz: f64) -> Option<ImuStats> {
        let per_sample_at_grade_rate = |rw_per_sqrt_s: f64| {
            // A random walk rw per sqrt(s) is a per-sample sigma rw / sqrt(T).
            rw_per_sqrt_s / (1.0 / GRADE_NOISE_RATE_HZ).sqrt()
        };
        let (gyro, accel) = match self {
            ImuGrade::Custom => return None,
            ImuGrade::Ideal => (TriadStats::ZERO, TriadStats::ZERO),
            ImuGrade::Tactical => (
                TriadStats::graded(
                    0.1 * DEG_PER_H_TO_RADPS,
                    1e-4,
                    5.0 * ARCMIN_TO_RAD,
                    1.8e-7,
                    rate_hz,
                ),
                TriadStats::graded(1e-4 * G0_MPS2, 1e-4, 5.0 * ARCMIN_TO_RAD, 1.72e-5, rate_hz),
            ),
            ImuGrade::Navigation => {
                let arw_rad_per_sqrt_s = 0.002 * DEG_PER_SQRT_H_TO_RAD_PER_SQRT_S;
                let vrw_mps_per_sqrt_s = 1e-5;
                (
                    TriadStats::graded(
                        0.01 * DEG_PER_H_TO_RADPS,
                        1e-5,
                        0.5 * ARCMIN_TO_RAD,
                        per_sample_at_grade_rate(arw_rad_per_sqrt_s),
                        rate_hz,
                    ),
                    TriadStats::graded(
                        1e-5 * G0_MPS2,
                        1e-5,
                        0.5 * ARCMIN_TO_RAD,
                        per_sample_at_grade_rate(vrw_mps_per_sqrt_s),
                        rate_hz,
                    ),
                )
            }
            ImuGrade::Mems => {
                let arw_rad_per_sqrt_s = 0.3 * DEG_PER_SQRT_H_TO_RAD_PER_SQRT_S;
                let vrw_mps_per_sqrt_s = 0.05 / SQRT_S_PER_SQRT_H;
                (
                    TriadStats::graded(
                        10.0 * DEG_PER_H_TO_RADPS,
                        1e-3,
                        1.0 * MRAD_TO_RAD,
                        per_sample_at_grade_rate(arw_rad_per_sqrt_s),
                        rate_hz,
                    ),
                    TriadStats::graded(
                        2.0 * MG_TO_MPS2,
                        1e-3,
                        1.0 * MRAD_TO_RAD,
                        per_sample_at_grade_rate(vrw_mps_per_sqrt_s),
                        rate_hz,
                    ),
                )
            }
        };
        Some(ImuStats {
            rate_hz,
            gyro,
            accel,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tactical_is_table_1() {
        let s = ImuGrade::Tactical.stats(1000.0).unwrap();
        assert!((s.gyro.bias_sigma - 4.848_136_811e-7).abs() < 1e-15);
        assert!((s.accel.bias_sigma - 9.806_65e-4).abs() < 1e-15);
        assert!((s.gyro.misalign_sigma_rad - 1.454_441_043e-3).abs() < 1e-12);
        assert_eq!(s.accel.misalign_sigma_rad, s.gyro.misalign_sigma_rad);
        assert_eq!((s.gyro.scale_sigma, s.accel.scale_sigma), (1e-4, 1e-4));
        // Exactly the paper's per-1-kHz-sample figures.
        assert_eq!((s.gyro.noise_sigma, s.accel.noise_sigma), (1.8e-7, 1.72e-5));
        // ARW 1.96e-5 deg/sqrt(h), VRW 3.26e-5 m/s/sqrt(h).
        let arw = s.gyro.random_walk_per_sqrt_s(s.rate_hz) / DEG_PER_SQRT_H_TO_RAD_PER_SQRT_S;
        let vrw = s.accel.random_walk_per_sqrt_s(s.rate_hz) * SQRT_S_PER_SQRT_H;
        assert!((arw - 1.96e-5).abs() < 0.01e-5, "{arw}");
        assert!((vrw - 3.26e-5).abs() < 0.01e-5, "{vrw}");
    }

    #[test]
    fn noise_keeps_its_random_walk_at_any_rate() {
        for grade in [ImuGrade::Tactical, ImuGrade::Mems] {
            let a = grade.stats(1000.0).unwrap();
            for rate in [100.0, 200.0, 250.0, 400.0] {
                let b = grade.stats(rate).unwrap();
                for (ta, tb) in [(a.gyro, b.gyro), (a.accel, b.accel)] {
                    let (pa, pb) = (ta.noise_psd(1000.0), tb.noise_psd(rate));
                    assert!((pb / pa - 1.0).abs() < 1e-12, "{grade:?} {rate}");
                    // Everything else does not depend on the rate.
                    assert_eq!(ta.bias_sigma, tb.bias_sigma);
                    assert_eq!(ta.bias_walk_per_sqrt_s, tb.bias_walk_per_sqrt_s);
                }
            }
        }
    }

    #[test]
    fn walks_follow_the_documented_rules() {
        for grade in [ImuGrade::Tactical, ImuGrade::Mems] {
            let s = grade.stats(1000.0).unwrap();
            for t in [s.gyro, s.accel] {
                // 10 %/sqrt(h) of the sigma for bias and scale, 1 % for misalignment.
                let per_sqrt_h = |q: f64, sigma: f64| q * SQRT_S_PER_SQRT_H / sigma;
                assert!((per_sqrt_h(t.bias_walk_per_sqrt_s, t.bias_sigma) - 0.1).abs() < 1e-12);
                assert!((per_sqrt_h(t.scale_walk_per_sqrt_s, t.scale_sigma) - 0.1).abs() < 1e-12);
                assert!(
                    (per_sqrt_h(t.misalign_walk_rad_per_sqrt_s, t.misalign_sigma_rad) - 0.01).abs()
                        < 1e-12
                );
            }
        }
    }

    #[test]
    fn mems_is_worse_than_tactical_everywhere_and_matches_its_data_sheet() {
        let t = ImuGrade::Tactical.stats(1000.0).unwrap();
        let m = ImuGrade::Mems.stats(1000.0).unwrap();
        for (a, b) in [(t.gyro, m.gyro), (t.accel, m.accel)] {
            assert!(b.bias_sigma > 10.0 * a.bias_sigma);
            assert!(b.scale_sigma > a.scale_sigma);
            assert!(b.noise_sigma > 100.0 * a.noise_sigma);
            assert!(b.bias_walk_per_sqrt_s > a.bias_walk_per_sqrt_s);
        }
        assert!((m.gyro.bias_sigma / DEG_PER_H_TO_RADPS - 10.0).abs() < 1e-12);
        assert!((m.accel.bias_sigma / MG_TO_MPS2 - 2.0).abs() < 1e-12);
        let arw = m.gyro.random_walk_per_sqrt_s(m.rate_hz) / DEG_PER_SQRT_H_TO_RAD_PER_SQRT_S;
        let vrw = m.accel.random_walk_per_sqrt_s(m.rate_hz) * SQRT_S_PER_SQRT_H;
        assert!(
            (arw - 0.3).abs() < 1e-12 && (vrw - 0.05).abs() < 1e-12,
            "{arw} {vrw}"
        );
    }

    #[test]
    fn navigation_is_better_than_tactical_everywhere() {
        let n = ImuGrade::Navigation.stats(1000.0).unwrap();
        let t = ImuGrade::Tactical.stats(1000.0).unwrap();
        for (a, b) in [(n.gyro, t.gyro), (n.accel, t.accel)] {
            assert!(a.bias_sigma * 5.0 < b.bias_sigma);
            assert!(a.scale_sigma * 5.0 < b.scale_sigma);
            assert!(a.misalign_sigma_rad * 5.0 < b.misalign_sigma_rad);
            assert!(a.noise_sigma < b.noise_sigma * 1e3);
        }
        assert!((n.gyro.bias_sigma / DEG_PER_H_TO_RADPS - 0.01).abs() < 1e-15);
        let arw = n.gyro.random_walk_per_sqrt_s(n.rate_hz) / DEG_PER_SQRT_H_TO_RAD_PER_SQRT_S;
        assert!((arw - 0.002).abs() < 1e-12, "{arw}");
    }

    #[test]
    fn ideal_is_zero_and_custom_has_no_entry() {
        assert_eq!(ImuGrade::Ideal.stats(100.0), Some(ImuStats::zero(100.0)));
        assert_eq!(ImuGrade::Custom.stats(100.0), None);
    }
}
