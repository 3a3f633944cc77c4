//! The 27-state extended Kalman filter of Shatilov & Nagin (2012), eq. (4), (11)-(15): a pure
//! library block (no transport, no allocation after construction).
//!
//! # State (eq. 4), layout defined once in [`idx`]
//! `x = [V_ecef (3, m/s), q_body_to_ecef (4: w, x, y, z), b_g (3, rad/s), m_g (7), b_a (3,
//! m/s^2), m_a (7)]`. The misalignment matrices are in the pivot-axis form of eq. (2),
//! `m = [[m11,0,0],[m21,m22,m23],[m31,m32,m33]]`, stored "by rows" (eq. 4): `m11, m21, m22,
//! m23, m31, m32, m33` ([`PIVOT_ELEMENTS`]). Sensor model (eq. 1, increments over `T`):
//! `dtheta~ = (I + m_g) dtheta + b_g T + n`, `dv~ = (I + m_a) dv + b_a T + n`.
//!
//! # Prediction, eq. (12)-(13)
//! `f` is the one strapdown mechanization of the codebase ([`Strapdown::predict`], eq. 5-10),
//! applied to the compensated increments (eq. 8 and 10, `(I + m)^-1 ~ I - m`):
//! `dtheta_c = (I - m_g)(dtheta~ - b_g T)`, `dv_c = (I - m_a)(dv~ - b_a T)`; the error terms are
//! Wiener processes (`b, m` constant in `f`). `f` is defined for any 4-vector `q` by
//! normalising it first; the output `q` is normalised by the mechanization.
//!
//! The covariance uses the analytic Jacobian `F = df/dx` (see [`Ekf::predict`] for the chain
//! rule). Only the first 7 rows of `F` (V and q) differ from the identity, so the product of
//! `N` transitions has the same structure; the filter accumulates `Phi = F_N ... F_1` (top
//! 7 rows only, a 7x7 by 7x27 product per sample) and applies `P <- Phi P Phi^T + Q_N` every
//! [`EkfConfig::covariance_every_n`] samples (and before every update), exploiting the block
//! structure (a 7x27 by 27x27 product). `Phi` is exact; the only approximation is
//! `Q_N = sum_k Q_k` instead of `sum_k Phi_{N<-k} Q_k Phi_{N<-k}^T`: the white noise injected
//! in the `N` samples is not transported through the remaining samples of the block. For
//! N = 10 at 1 kHz and 50 g that changes the velocity-noise contribution by ~1e-3 of itself
//! (attitude noise times `|f| N T` against the accelerometer white noise) and is invisible
//! against the bias/scale terms; the test `accumulated_propagation_matches_dense_per_sample`
//! measures the difference against a dense `F P F^T + Q` every sample.
//!
//! # Quaternion covariance
//! The attitude is the 4-vector `q` as in the paper; its covariance block lives in the 3-D
//! tangent space of the unit sphere at `q`: a small rotation `dtheta` about ECEF axes,
//! `q' = [1, dtheta/2] (x) q`, is the perturbation `dq = Xi(q) dtheta / 2` with
//! `Xi(q) = [-v^T; w I - [v x]]` (4x3, orthonormal columns, `Xi^T q = 0`). `F` annihilates
//! the radial direction `[0, q, 0]` (f normalises its input) and `Q` has none, so `P` is
//! singular along it by construction: it is positive definite on the 26-dimensional complement
//! (what the tests check), not on R^27. After an update the additive correction (eq. 14) is
//! applied to `q`, `q` is normalised and `P <- N P N^T`, `N = blockdiag(I3, I4 - q q^T, I20)`,
//! re-projects the block onto the tangent space of the new `q` (first-order consistent: the
//! normalisation's Jacobian at unit `q` is `I4 - q q^T`).
//!
//! # Update, eq. (14)
//! GNSS velocity, `H = [I3 0]`; chi-square test of the innovation (NIS against
//! [`EkfConfig::nis_threshold`]) before anything is touched; Joseph-form covariance update.

use crate::strapdown::{GravityHeight, ImuIncrement, NavState, Strapdown, StrapdownConfig};
use nalgebra::{
    Cholesky, Matrix3, Matrix3x4, Matrix4, Matrix4x3, Quaternion, SMatrix, SVector, UnitQuaternion,
    Vector3, Vector4,
};
use navbox_common::config::ConfigError;
use navbox_common::earth::{OMEGA_IE_RADPS, c_ned_to_ecef, ecef_to_geodetic, skew};
use navbox_common::imu_grade::ImuStats;
use navbox_common::units::ARCMIN_TO_RAD;
use serde::{Deserialize, Serialize};

/// Number of states (eq. 4).
pub const N_STATES: usize = 27;

/// The state layout: start index and length of each block of `x` (eq. 4).
pub mod idx {
    /// Velocity in ECEF, m/s.
    pub const V: usize = 0;
    pub const N_V: usize = 3;
    /// Attitude quaternion body -> ECEF, `[w, x, y, z]`.
    pub const Q: usize = 3;
    pub const N_Q: usize = 4;
    /// Gyro bias, rad/s.
    pub const BG: usize = 7;
    pub const N_BG: usize = 3;
    /// Gyro scale/misalignment, pivot-axis elements by rows.
    pub const MG: usize = 10;
    pub const N_MG: usize = 7;
    /// Accelerometer bias, m/s^2.
    pub const BA: usize = 17;
    pub const N_BA: usize = 3;
    /// Accelerometer scale/misalignment, pivot-axis elements by rows.
    pub const MA: usize = 20;
    pub const N_MA: usize = 7;
    /// The navigation block (V, q): the only rows of the transition that differ from I.
    pub const NAV: usize = V;
    pub const N_NAV: usize = N_V + N_Q;
    /// The sensor-error block (b_g, m_g, b_a, m_a): constant in `f` (Wiener processes).
    pub const ERR: usize = BG;
    pub const N_ERR: usize = super::N_STATES - N_NAV;
}

const _: () = {
    use idx::*;
    assert!(V == 0);
    assert!(V + N_V == Q);
    assert!(Q + N_Q == BG);
    assert!(BG + N_BG == MG);
    assert!(MG + N_MG == BA);
    assert!(BA + N_BA == MA);
    assert!(MA + N_MA == N_STATES);
    assert!(N_STATES == 27);
    assert!(NAV + N_NAV == ERR && ERR + N_ERR == N_STATES);
};

/// Covariance matrix type (stack).
pub type Covariance = SMatrix<f64, N_STATES, N_STATES>;
/// State vector type.
pub type StateVector = SVector<f64, N_STATES>;
/// Rows of the transition that differ from the identity (V and q rows).
type NavRows = SMatrix<f64, { idx::N_NAV }, N_STATES>;

/// The free elements of a pivot-axis matrix (eq. 2) as (row, column), in state order ("by
/// rows", eq. 4): m11, m21, m22, m23, m31, m32, m33.
pub const PIVOT_ELEMENTS: [(usize, usize); 7] =
    [(0, 0), (1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2)];

/// Chi-square 99.9 % quantile for 3 degrees of freedom.
pub const CHI2_3DOF_999: f64 = 16.266;
/// Default of `nav.integration.ekf.covariance_every_n`.
pub const DEFAULT_COVARIANCE_EVERY_N: u32 = 10;
/// Default initial velocity sigma, m/s (replaced at the start by the first fix's).
pub const DEFAULT_INITIAL_VEL_SIGMA_MPS: f64 = 0.1;
/// Default initial attitude sigmas about local north, east, down, rad (a coarse alignment:
/// 6 arcmin level, 60 arcmin heading).
pub const DEFAULT_INITIAL_ATTITUDE_NED_RAD: [f64; 3] = [
    6.0 * ARCMIN_TO_RAD,
    6.0 * ARCMIN_TO_RAD,
    60.0 * ARCMIN_TO_RAD,
];

/// The filter's configuration, resolved: every value concrete, each set in one place. Built
/// by [`EkfSettings::resolve`] from the scenario (unset values from the IMU's statistics,
/// `[imu]`), or by [`EkfConfig::for_imu`] for an IMU's model with no overrides. The rate
/// does not appear: the white noise is held as its power spectral density.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EkfConfig {
    /// Gyro white noise as angle-random-walk PSD, rad^2/s (`sigma^2 / rate` of the per-sample
    /// sigma at the IMU rate).
    pub gyro_noise_psd_rad2ps: f64,
    /// Accelerometer white noise as velocity-random-walk PSD, (m/s)^2/s.
    pub accel_noise_psd_m2ps3: f64,
    /// Wiener intensity of the gyro bias, rad/s per sqrt(s).
    pub gyro_bias_walk_radps_per_sqrt_s: f64,
    /// Wiener intensity of the gyro scale factors (m11, m22, m33), 1/sqrt(s).
    pub gyro_scale_walk_per_sqrt_s: f64,
    /// Wiener intensity of the gyro misalignments (m21, m23, m31, m32), rad/sqrt(s).
    pub gyro_misalign_walk_rad_per_sqrt_s: f64,
    /// Wiener intensity of the accelerometer bias, m/s^2 per sqrt(s).
    pub accel_bias_walk_mps2_per_sqrt_s: f64,
    /// Wiener intensity of the accelerometer scale factors, 1/sqrt(s).
    pub accel_scale_walk_per_sqrt_s: f64,
    /// Wiener intensity of the accelerometer misalignments, rad/sqrt(s).
    pub accel_misalign_walk_rad_per_sqrt_s: f64,
    /// Extra velocity process noise (the paper's `n_DF` of eq. 10: model errors), m/s per
    /// sqrt(s).
    pub vel_model_noise_mps_per_sqrt_s: f64,
    /// Propagate `P` every this many IMU samples (accumulating the transition in between);
    /// 1 = every sample.
    pub covariance_every_n: u32,
    /// Innovation test: a velocity update whose NIS exceeds this is rejected.
    pub nis_threshold: f64,
}

impl EkfConfig {
    /// The filter's model of an IMU with these statistics: its noise and Wiener
    /// intensities, no extra model noise, the default cadence and gate.
    pub fn for_imu(imu: &ImuStats) -> Self {
        EkfConfig {
            gyro_noise_psd_rad2ps: imu.gyro_noise_psd_rad2ps(),
            accel_noise_psd_m2ps3: imu.accel_noise_psd_m2ps3(),
            gyro_bias_walk_radps_per_sqrt_s: imu.gyro.bias_walk_per_sqrt_s,
            gyro_scale_walk_per_sqrt_s: imu.gyro.scale_walk_per_sqrt_s,
            gyro_misalign_walk_rad_per_sqrt_s: imu.gyro.misalign_walk_rad_per_sqrt_s,
            accel_bias_walk_mps2_per_sqrt_s: imu.accel.bias_walk_per_sqrt_s,
            accel_scale_walk_per_sqrt_s: imu.accel.scale_walk_per_sqrt_s,
            accel_misalign_walk_rad_per_sqrt_s: imu.accel.misalign_walk_rad_per_sqrt_s,
            vel_model_noise_mps_per_sqrt_s: 0.0,
            covariance_every_n: DEFAULT_COVARIANCE_EVERY_N,
            nis_threshold: CHI2_3DOF_999,
        }
    }

    /// Checks every value; the error names the scenario key it comes from
    /// (`nav.integration.ekf.<key>`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let key = |k: &str| format!("{EKF_KEY}.{k}");
        for (k, v) in [
            ("gyro_noise_sigma_radps", self.gyro_noise_psd_rad2ps),
            ("accel_noise_sigma_mps2", self.accel_noise_psd_m2ps3),
            (
                "gyro_bias_walk_radps_per_sqrt_s",
                self.gyro_bias_walk_radps_per_sqrt_s,
            ),
            (
                "gyro_scale_walk_per_sqrt_s",
                self.gyro_scale_walk_per_sqrt_s,
            ),
            (
                "gyro_misalign_walk_rad_per_sqrt_s",
                self.gyro_misalign_walk_rad_per_sqrt_s,
            ),
            (
                "accel_bias_walk_mps2_per_sqrt_s",
                self.accel_bias_walk_mps2_per_sqrt_s,
            ),
            (
                "accel_scale_walk_per_sqrt_s",
                self.accel_scale_walk_per_sqrt_s,
            ),
            (
                "accel_misalign_walk_rad_per_sqrt_s",
                self.accel_misalign_walk_rad_per_sqrt_s,
            ),
            (
                "vel_model_noise_mps_per_sqrt_s",
                self.vel_model_noise_mps_per_sqrt_s,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::key(key(k), "must be finite and >= 0"));
            }
        }
        if self.covariance_every_n == 0 {
            return Err(ConfigError::key(key("covariance_every_n"), "must be >= 1"));
        }
        if !(self.nis_threshold.is_finite() && self.nis_threshold > 0.0) {
            return Err(ConfigError::key(
                key("nis_threshold"),
                "must be finite and > 0",
            ));
        }
        Ok(())
    }
}

/// Where the scenario keeps the filter's settings.
pub const EKF_KEY: &str = "nav.integration.ekf";
/// Where the scenario keeps the filter's initial sigmas.
pub const INITIAL_SIGMAS_KEY: &str = "nav.integration.initial_sigmas";

/// `[nav.integration.ekf]` as the scenario writes it. The noise values are optional: unset,
/// each is the filter's model of the IMU declared in `[imu]` (its grade's table entry plus
/// any `imu.*` override), so `imu.grade` tunes the filter; set, it overrides that model.
/// Resolved by [`EkfSettings::resolve`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EkfSettings {
    /// Gyro white noise, 1 sigma per sample at `imu.rate_hz`, rad/s. Enters as angle random
    /// walk `sigma^2 / rate` rad^2/s on the attitude.
    pub gyro_noise_sigma_radps: Option<f64>,
    /// Accelerometer white noise, 1 sigma per sample at `imu.rate_hz`, m/s^2. Enters as
    /// velocity random walk `sigma^2 / rate` (m/s)^2/s.
    pub accel_noise_sigma_mps2: Option<f64>,
    /// Wiener intensity of the gyro bias, rad/s per sqrt(s).
    pub gyro_bias_walk_radps_per_sqrt_s: Option<f64>,
    /// Wiener intensity of the gyro scale factors (m11, m22, m33), 1/sqrt(s).
    pub gyro_scale_walk_per_sqrt_s: Option<f64>,
    /// Wiener intensity of the gyro misalignments (m21, m23, m31, m32), rad/sqrt(s).
    pub gyro_misalign_walk_rad_per_sqrt_s: Option<f64>,
    /// Wiener intensity of the accelerometer bias, m/s^2 per sqrt(s).
    pub accel_bias_walk_mps2_per_sqrt_s: Option<f64>,
    /// Wiener intensity of the accelerometer scale factors, 1/sqrt(s).
    pub accel_scale_walk_per_sqrt_s: Option<f64>,
    /// Wiener intensity of the accelerometer misalignments, rad/sqrt(s).
    pub accel_misalign_walk_rad_per_sqrt_s: Option<f64>,
    /// Extra velocity process noise (the paper's `n_DF` of eq. 10: model errors), m/s per
    /// sqrt(s). Default 0, as the paper allows ("in a number of cases it can be taken
    /// zero"), but for a replayed MEMS (the integration's
    /// `REPLAYED_MEMS_VEL_PROCESS_NOISE_MPS_PER_SQRT_S`; the filter does not look up the
    /// layer that configures it).
    pub vel_model_noise_mps_per_sqrt_s: Option<f64>,
    /// Propagate `P` every this many IMU samples (accumulating the transition in between);
    /// 1 = every sample. Default 10.
    pub covariance_every_n: u32,
    /// Innovation test: a velocity update whose NIS exceeds this is rejected. Default the
    /// 99.9 % chi-square quantile for 3 dof.
    pub nis_threshold: f64,
}

impl Default for EkfSettings {
    fn default() -> Self {
        EkfSettings {
            gyro_noise_sigma_radps: None,
            accel_noise_sigma_mps2: None,
            gyro_bias_walk_radps_per_sqrt_s: None,
            gyro_scale_walk_per_sqrt_s: None,
            gyro_misalign_walk_rad_per_sqrt_s: None,
            accel_bias_walk_mps2_per_sqrt_s: None,
            accel_scale_walk_per_sqrt_s: None,
            accel_misalign_walk_rad_per_sqrt_s: None,
            vel_model_noise_mps_per_sqrt_s: None,
            covariance_every_n: DEFAULT_COVARIANCE_EVERY_N,
            nis_threshold: CHI2_3DOF_999,
        }
    }
}

impl EkfSettings {
    /// The filter's configuration for an IMU with the statistics `imu` (noise per sample at
    /// `imu.rate_hz`): each unset value from `imu`, each set one as given. Errors name
    /// `nav.integration.ekf.<key>`.
    pub fn resolve(&self, imu: &ImuStats) -> Result<EkfConfig, ConfigError> {
        // A noise sigma is checked before it is squared (a negative one would pass as PSD).
        let sigma = |k: &str, set: Option<f64>, model: f64| -> Result<f64, ConfigError> {
            let v = set.unwrap_or(model);
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::key(
                    format!("{EKF_KEY}.{k}"),
                    "must be finite and >= 0",
                ));
            }
            Ok(v)
        };
        let model = EkfConfig::for_imu(imu);
        let gyro_sigma = sigma(
            "gyro_noise_sigma_radps",
            self.gyro_noise_sigma_radps,
            imu.gyro.noise_sigma,
        )?;
        let accel_sigma = sigma(
            "accel_noise_sigma_mps2",
            self.accel_noise_sigma_mps2,
            imu.accel.noise_sigma,
        )?;
        let or = |set: Option<f64>, model: f64| set.unwrap_or(model);
        let c = EkfConfig {
            gyro_noise_psd_rad2ps: gyro_sigma.powi(2) / imu.rate_hz,
            accel_noise_psd_m2ps3: accel_sigma.powi(2) / imu.rate_hz,
            gyro_bias_walk_radps_per_sqrt_s: or(
                self.gyro_bias_walk_radps_per_sqrt_s,
                model.gyro_bias_walk_radps_per_sqrt_s,
            ),
            gyro_scale_walk_per_sqrt_s: or(
                self.gyro_scale_walk_per_sqrt_s,
                model.gyro_scale_walk_per_sqrt_s,
            ),
            gyro_misalign_walk_rad_per_sqrt_s: or(
                self.gyro_misalign_walk_rad_per_sqrt_s,
                model.gyro_misalign_walk_rad_per_sqrt_s,
            ),
            accel_bias_walk_mps2_per_sqrt_s: or(
                self.accel_bias_walk_mps2_per_sqrt_s,
                model.accel_bias_walk_mps2_per_sqrt_s,
            ),
            accel_scale_walk_per_sqrt_s: or(
                self.accel_scale_walk_per_sqrt_s,
                model.accel_scale_walk_per_sqrt_s,
            ),
            accel_misalign_walk_rad_per_sqrt_s: or(
                self.accel_misalign_walk_rad_per_sqrt_s,
                model.accel_misalign_walk_rad_per_sqrt_s,
            ),
            vel_model_noise_mps_per_sqrt_s: self.vel_model_noise_mps_per_sqrt_s.unwrap_or(0.0),
            covariance_every_n: self.covariance_every_n,
            nis_threshold: self.nis_threshold,
        };
        c.validate()?;
        Ok(c)
    }
}

/// 1-sigma initial uncertainties, the diagonal of `P0` (eq. 11), resolved. Built by
/// [`InitialSigmaSettings::resolve`] or [`EkfInitialSigmas::for_imu`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EkfInitialSigmas {
    /// Velocity, per ECEF axis, m/s.
    pub vel_mps: f64,
    /// Attitude error about local north, east, down at the initial position, rad.
    pub attitude_ned_rad: [f64; 3],
    pub gyro_bias_radps: f64,
    /// Scale-factor elements m11, m22, m33.
    pub gyro_scale: f64,
    /// Misalignment elements m21, m23, m31, m32, rad.
    pub gyro_misalign_rad: f64,
    pub accel_bias_mps2: f64,
    pub accel_scale: f64,
    pub accel_misalign_rad: f64,
}

impl EkfInitialSigmas {
    /// Velocity and attitude at their defaults, the sensor errors the IMU's 1-sigma values.
    pub fn for_imu(imu: &ImuStats) -> Self {
        EkfInitialSigmas {
            vel_mps: DEFAULT_INITIAL_VEL_SIGMA_MPS,
            attitude_ned_rad: DEFAULT_INITIAL_ATTITUDE_NED_RAD,
            gyro_bias_radps: imu.gyro.bias_sigma,
            gyro_scale: imu.gyro.scale_sigma,
            gyro_misalign_rad: imu.gyro.misalign_sigma_rad,
            accel_bias_mps2: imu.accel.bias_sigma,
            accel_scale: imu.accel.scale_sigma,
            accel_misalign_rad: imu.accel.misalign_sigma_rad,
        }
    }

    /// Every sigma finite and >= 0; the error names `nav.integration.initial_sigmas.<key>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let a = self.attitude_ned_rad;
        for (k, v) in [
            ("vel_mps", self.vel_mps),
            ("attitude_ned_rad", a[0]),
            ("attitude_ned_rad", a[1]),
            ("attitude_ned_rad", a[2]),
            ("gyro_bias_radps", self.gyro_bias_radps),
            ("gyro_scale", self.gyro_scale),
            ("gyro_misalign_rad", self.gyro_misalign_rad),
            ("accel_bias_mps2", self.accel_bias_mps2),
            ("accel_scale", self.accel_scale),
            ("accel_misalign_rad", self.accel_misalign_rad),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::key(
                    format!("{INITIAL_SIGMAS_KEY}.{k}"),
                    "must be finite and >= 0",
                ));
            }
        }
        Ok(())
    }
}

/// `[nav.integration.initial_sigmas]` as the scenario writes it: velocity and attitude with
/// fixed defaults (0.1 m/s; 6, 6, 60 arcmin), the sensor-error sigmas optional (unset: the
/// 1-sigma values of the IMU declared in `[imu]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitialSigmaSettings {
    /// Velocity, per ECEF axis, m/s.
    pub vel_mps: f64,
    /// Attitude error about local north, east, down at the initial position, rad.
    pub attitude_ned_rad: [f64; 3],
    pub gyro_bias_radps: Option<f64>,
    /// Scale-factor elements m11, m22, m33.
    pub gyro_scale: Option<f64>,
    /// Misalignment elements m21, m23, m31, m32, rad.
    pub gyro_misalign_rad: Option<f64>,
    pub accel_bias_mps2: Option<f64>,
    pub accel_scale: Option<f64>,
    pub accel_misalign_rad: Option<f64>,
}

impl Default for InitialSigmaSettings {
    fn default() -> Self {
        InitialSigmaSettings {
            vel_mps: DEFAULT_INITIAL_VEL_SIGMA_MPS,
            attitude_ned_rad: DEFAULT_INITIAL_ATTITUDE_NED_RAD,
            gyro_bias_radps: None,
            gyro_scale: None,
            gyro_misalign_rad: None,
            accel_bias_mps2: None,
            accel_scale: None,
            accel_misalign_rad: None,
        }
    }
}

impl InitialSigmaSettings {
    /// Each unset sensor sigma from `imu`; errors name `nav.integration.initial_sigmas.<key>`.
    pub fn resolve(&self, imu: &ImuStats) -> Result<EkfInitialSigmas, ConfigError> {
        let m = EkfInitialSigmas::for_imu(imu);
        let s = EkfInitialSigmas {
            vel_mps: self.vel_mps,
            attitude_ned_rad: self.attitude_ned_rad,
            gyro_bias_radps: self.gyro_bias_radps.unwrap_or(m.gyro_bias_radps),
            gyro_scale: self.gyro_scale.unwrap_or(m.gyro_scale),
            gyro_misalign_rad: self.gyro_misalign_rad.unwrap_or(m.gyro_misalign_rad),
            accel_bias_mps2: self.accel_bias_mps2.unwrap_or(m.accel_bias_mps2),
            accel_scale: self.accel_scale.unwrap_or(m.accel_scale),
            accel_misalign_rad: self.accel_misalign_rad.unwrap_or(m.accel_misalign_rad),
        };
        s.validate()?;
        Ok(s)
    }
}

/// Verdict of a measurement update.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateStatus {
    /// Fused.
    Accepted,
    /// NIS above the threshold: rejected by the chi-square test, state untouched.
    RejectedChiSquare,
    /// Non-finite measurement or a non-positive-definite innovation covariance: not fused.
    RejectedInvalid,
}

/// Result of [`Ekf::update_velocity`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateOutcome {
    /// Normalised innovation squared `nu^T S^-1 nu` (infinite if `S` is not positive definite).
    pub nis: f64,
    pub status: UpdateStatus,
}

impl UpdateOutcome {
    pub fn accepted(&self) -> bool {
        self.status == UpdateStatus::Accepted
    }
}

/// The 27-state EKF.
#[derive(Debug, Clone)]
pub struct Ekf {
    config: EkfConfig,
    /// Holds V and q (and the position used for gravity only: the position loop is separate).
    strapdown: Strapdown,
    gyro_bias_radps: Vector3<f64>,
    gyro_m: SVector<f64, 7>,
    accel_bias_mps2: Vector3<f64>,
    accel_m: SVector<f64, 7>,
    /// Mirror of the strapdown's increment history (its fields are private): the compensated
    /// increments of the last step, inputs of the coning/sculling terms of `F`.
    prev_dtheta_c_rad: Vector3<f64>,
    prev_dv_c_mps: Vector3<f64>,
    /// Covariance as of the last propagation.
    p: Covariance,
    /// Rows V, q of the transition accumulated since the last propagation (rows ERR.. are I).
    phi_nav: NavRows,
    pending_samples: u32,
    pending_dt_s: f64,
    accepted_updates: u64,
    rejected_updates: u64,
    /// The position as a state (`nav.integration.position_fusion = "ekf"`, [`position`]);
    /// None: the paper's separate position loop outside the filter.
    pos: Option<position::PositionStates>,
    /// Velocity process noise the integration adds from what the innovations show
    /// ([`Ekf::set_adaptive_vel_noise`]), (m/s)^2/s; 0 unless it sets one.
    adaptive_vel_psd_m2ps3: f64,
}

/// `[w, x, y, z]` of a quaternion.
fn quat_to_vec(q: &UnitQuaternion<f64>) -> Vector4<f64> {
    Vector4::new(q.w, q.i, q.j, q.k)
}

/// `Xi(q)`: `dq = Xi(q) dtheta / 2` for a small rotation `dtheta` about ECEF axes applied on
/// the left, `q' = [1, dtheta/2] (x) q`.
fn xi(q: &UnitQuaternion<f64>) -> Matrix4x3<f64> {
    let v = q.imag();
    let b = Matrix3::identity() * q.w - skew(&v);
    Matrix4x3::new(
        -v.x,
        -v.y,
        -v.z, //
        b[(0, 0)],
        b[(0, 1)],
        b[(0, 2)], //
        b[(1, 0)],
        b[(1, 1)],
        b[(1, 2)], //
        b[(2, 0)],
        b[(2, 1)],
        b[(2, 2)],
    )
}

/// Right Jacobian of the rotation-vector exponential: `Exp(rho + d) ~ Exp(rho) Exp(J_r d)`.
fn right_jacobian(rho: &Vector3<f64>) -> Matrix3<f64> {
    let s = skew(rho);
    let t2 = rho.norm_squared();
    let (a, b) = if t2 < 1e-8 {
        // (1 - cos t)/t^2 and (t - sin t)/t^3 as series; truncation < t^4/720 < 2e-19.
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t = t2.sqrt();
        ((1.0 - t.cos()) / t2, (t - t.sin()) / (t2 * t))
    };
    Matrix3::identity() - s * a + s * s * b
}

/// The pivot-axis matrix (eq. 2) from its 7 elements by rows.
fn pivot_matrix(m: &SVector<f64, 7>) -> Matrix3<f64> {
    let mut out = Matrix3::zeros();
    for (k, &(i, j)) in PIVOT_ELEMENTS.iter().enumerate() {
        out[(i, j)] = m[k];
    }
    out
}

/// `d[(I - m) u] / d m_hat` (3x7): column k is `-E_k u` for the element `(i, j)` of
/// [`PIVOT_ELEMENTS`], i.e. `-u_j` in row `i`.
fn d_comp_d_m(u: &Vector3<f64>) -> SMatrix<f64, 3, 7> {
    let mut d = SMatrix::<f64, 3, 7>::zeros();
    for (k, &(i, j)) in PIVOT_ELEMENTS.iter().enumerate() {
        d[(i, k)] = -u[j];
    }
    d
}

impl Ekf {
    /// Starts the filter at `initial` (eq. 11: V from a GNSS fix, q from an alignment; sensor
    /// errors zero), `P0 = diag(sigmas^2)` with the attitude sigmas (about local NED at
    /// `initial.pos_ecef_m`) mapped to the quaternion block by `Xi(q)/2`. `strapdown`: the
    /// mechanization options of the prediction (the scenario's `nav.strapdown`).
    pub fn new(
        config: EkfConfig,
        strapdown: StrapdownConfig,
        initial: NavState,
        sigmas: &EkfInitialSigmas,
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        sigmas.validate()?;
        let mut p = Covariance::zeros();
        for i in 0..idx::N_V {
            p[(idx::V + i, idx::V + i)] = sigmas.vel_mps.powi(2);
        }
        let geo = ecef_to_geodetic(&initial.pos_ecef_m);
        let c_ne = c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
        let att_ned =
            Matrix3::from_diagonal(&Vector3::from(sigmas.attitude_ned_rad).map(|s| s * s));
        let att_ecef = c_ne * att_ned * c_ne.transpose();
        let xq = xi(&initial.q_body_to_ecef);
        p.fixed_view_mut::<4, 4>(idx::Q, idx::Q)
            .copy_from(&(xq * att_ecef * xq.transpose() * 0.25));
        let m_var = |scale: f64, mis: f64| {
            SVector::<f64, 7>::from_iterator(
                PIVOT_ELEMENTS
                    .iter()
                    .map(|&(i, j)| if i == j { scale * scale } else { mis * mis }),
            )
        };
        for i in 0..3 {
            p[(idx::BG + i, idx::BG + i)] = sigmas.gyro_bias_radps.powi(2);
            p[(idx::BA + i, idx::BA + i)] = sigmas.accel_bias_mps2.powi(2);
        }
        let mg = m_var(sigmas.gyro_scale, sigmas.gyro_misalign_rad);
        let ma = m_var(sigmas.accel_scale, sigmas.accel_misalign_rad);
        for k in 0..7 {
            p[(idx::MG + k, idx::MG + k)] = mg[k];
            p[(idx::MA + k, idx::MA + k)] = ma[k];
        }
        Ok(Ekf {
            config,
            strapdown: Strapdown::new(initial, strapdown),
            gyro_bias_radps: Vector3::zeros(),
            gyro_m: SVector::zeros(),
            accel_bias_mps2: Vector3::zeros(),
            accel_m: SVector::zeros(),
            prev_dtheta_c_rad: Vector3::zeros(),
            prev_dv_c_mps: Vector3::zeros(),
            p,
            phi_nav: Self::identity_nav_rows(),
            pending_samples: 0,
            pending_dt_s: 0.0,
            accepted_updates: 0,
            rejected_updates: 0,
            pos: None,
            adaptive_vel_psd_m2ps3: 0.0,
        })
    }

    fn identity_nav_rows() -> NavRows {
        NavRows::identity()
    }

    /// The compensated increments (eq. 8 and 10): `dtheta_c = (I - m_g)(dtheta~ - b_g T)`,
    /// `dv_c = (I - m_a)(dv~ - b_a T)`, body axes, rad and m/s, with the current estimates.
    /// `dv_c / T` is the compensated specific force `A~` of the aiding acceleration
    /// `A = C(q) A~ - 2 Omega V + g`.
    pub fn compensate(&self, inc: &ImuIncrement) -> ImuIncrement {
        let mg = pivot_matrix(&self.gyro_m);
        let ma = pivot_matrix(&self.accel_m);
        let ug = inc.delta_angle_body_rad - self.gyro_bias_radps * inc.dt_s;
        let ua = inc.delta_velocity_body_mps - self.accel_bias_mps2 * inc.dt_s;
        ImuIncrement {
            delta_angle_body_rad: ug - mg * ug,
            delta_velocity_body_mps: ua - ma * ua,
            dt_s: inc.dt_s,
        }
    }

    /// Prediction over one IMU sample (eq. 12-13, 15): the state by the strapdown
    /// mechanization of the compensated increments; the transition accumulated, and `P`
    /// propagated every [`EkfConfig::covariance_every_n`] samples. No allocation.
    ///
    /// `inc`: raw (measured) increments, body axes. `gravity`: how the mechanization forms
    /// `X~` for `g(X~)` (eq. 10).
    pub fn predict(&mut self, inc: &ImuIncrement, gravity: GravityHeight) {
        self.predict_deferred(inc, gravity);
        self.propagate_if_due();
    }

    /// [`Ekf::predict`] without the covariance propagation this sample may be due for: the
    /// state (what the aiding is made of) is ready at once, and the propagation (the bulk of
    /// the cost, every `covariance_every_n` samples) waits for [`Ekf::propagate_if_due`],
    /// or the next prediction or update, whichever comes first. The numbers are those of
    /// [`Ekf::predict`]; only [`Ekf::covariance`] read in between is one propagation old
    /// ([`Ekf::velocity_covariance`] is always current).
    pub fn predict_deferred(&mut self, inc: &ImuIncrement, gravity: GravityHeight) {
        self.propagate_if_due();
        let f_nav = self.predict_state_and_jacobian(inc, gravity);
        self.accumulate(&f_nav, inc.dt_s);
    }

    /// Propagate `P` if `covariance_every_n` samples are pending.
    pub fn propagate_if_due(&mut self) {
        if self.pending_samples >= self.config.covariance_every_n {
            self.propagate_covariance();
        }
    }

    /// Reference implementation of the prediction with a dense `P = F P F^T + Q` every sample
    /// (27x27 products, no use of the structure). For benchmarks and for measuring the error of
    /// the accumulated propagation; not for service use.
    pub fn predict_dense_reference(&mut self, inc: &ImuIncrement, gravity: GravityHeight) {
        self.propagate_covariance();
        let f_nav = self.predict_state_and_jacobian(inc, gravity);
        let mut f = Covariance::identity();
        f.fixed_rows_mut::<{ idx::N_NAV }>(idx::NAV)
            .copy_from(&f_nav);
        self.p = f * self.p * f.transpose();
        self.pending_dt_s = inc.dt_s;
        self.add_process_noise();
        self.pending_dt_s = 0.0;
        self.symmetrise();
    }

    /// Steps the state and returns the V and q rows of `F = df/dx` evaluated at the state
    /// before the step. Chain rule (T = dt, W = [omega_ie x], C = C(q_{k-1}), primes: after):
    /// - compensation: `d dtheta_c/d b_g = -(I - M_g) T`, `d dtheta_c/d m_g = -E_k u_g`, same
    ///   for the accelerometers;
    /// - attitude `q' = D* (x) q (x) Q(rho)`, `rho = dtheta_c + prev x dtheta_c / 12`:
    ///   `dq'/dq = Xi(q') C(D*) Xi(q)^T`, `dq'/d rho = Xi(q') C(q') J_r(rho) / 2`;
    /// - velocity `V' = V + dv_sf + g T - 2 T W V_mid`, so `dV'/dV = I - 2TW + 2T^2 W^2` and
    ///   `dV'/d dv_sf = I - T W`; `dv_sf = C s - (T/2) W C dv_c`,
    ///   `s = dv_c + dtheta_c x dv_c / 2 + (prev_dtheta x dv_c + prev_dv x dtheta_c) / 12`,
    ///   `d dv_sf/dq = 2 (-[C s x] + (T/2) W [C dv_c x]) Xi(q)^T`.
    ///
    /// Dropped: the dependence of `g` on `V` through the midpoint position (`X + V T/2`):
    /// `|dg/dX| T^2/2 ~ 3e-6 * 5e-7 = 1.5e-12` against the unit diagonal.
    fn predict_state_and_jacobian(
        &mut self,
        inc: &ImuIncrement,
        gravity: GravityHeight,
    ) -> NavRows {
        let t = inc.dt_s;
        let sd_cfg = *self.strapdown.config();
        let NavState {
            q_body_to_ecef: q0, ..
        } = *self.strapdown.state();
        let mg = pivot_matrix(&self.gyro_m);
        let ma = pivot_matrix(&self.accel_m);
        let ug = inc.delta_angle_body_rad - self.gyro_bias_radps * t;
        let ua = inc.delta_velocity_body_mps - self.accel_bias_mps2 * t;
        let i_mg = Matrix3::identity() - mg;
        let i_ma = Matrix3::identity() - ma;
        let dth = i_mg * ug;
        let dv = i_ma * ua;
        let comp = ImuIncrement {
            delta_angle_body_rad: dth,
            delta_velocity_body_mps: dv,
            dt_s: t,
        };
        self.strapdown.predict(&comp, gravity);
        let q1 = self.strapdown.state().q_body_to_ecef;

        let prev_th = self.prev_dtheta_c_rad;
        let prev_dv = self.prev_dv_c_mps;
        self.prev_dtheta_c_rad = dth;
        self.prev_dv_c_mps = dv;

        let w = skew(&Vector3::new(0.0, 0.0, OMEGA_IE_RADPS));
        let c0 = *q0.to_rotation_matrix().matrix();
        let c1 = *q1.to_rotation_matrix().matrix();
        let xi0 = xi(&q0);
        let xi1 = xi(&q1);
        let eye = Matrix3::identity();

        // Attitude.
        let (rho, drho_dth) = if sd_cfg.coning_correction {
            (
                dth + prev_th.cross(&dth) / 12.0,
                eye + skew(&prev_th) / 12.0,
            )
        } else {
            (dth, eye)
        };
        let c_earth = Matrix3::new(
            (OMEGA_IE_RADPS * t).cos(),
            (OMEGA_IE_RADPS * t).sin(),
            0.0,
            -(OMEGA_IE_RADPS * t).sin(),
            (OMEGA_IE_RADPS * t).cos(),
            0.0,
            0.0,
            0.0,
            1.0,
        );
        let f_qq: Matrix4<f64> = xi1 * c_earth * xi0.transpose();
        let dq_dth: Matrix4x3<f64> = xi1 * (c1 * right_jacobian(&rho) * drho_dth) * 0.5;

        // Velocity.
        let (s, ds_ddv, ds_dth) = if sd_cfg.sculling_correction {
            (
                dv + dth.cross(&dv) * 0.5 + (prev_th.cross(&dv) + prev_dv.cross(&dth)) / 12.0,
                eye + skew(&dth) * 0.5 + skew(&prev_th) / 12.0,
                -skew(&dv) * 0.5 + skew(&prev_dv) / 12.0,
            )
        } else {
            (
                dv + dth.cross(&dv) * 0.5,
                eye + skew(&dth) * 0.5,
                -skew(&dv) * 0.5,
            )
        };
        let i_tw = eye - w * t;
        let f_vv = eye - w * (2.0 * t) + w * w * (2.0 * t * t);
        let ddvsf_dtheta = -skew(&(c0 * s)) + w * skew(&(c0 * dv)) * (0.5 * t);
        let f_vq: Matrix3x4<f64> = i_tw * ddvsf_dtheta * xi0.transpose() * 2.0;
        let dv_dth = i_tw * c0 * ds_dth;
        let dv_ddv = i_tw * (c0 * ds_ddv - w * c0 * (0.5 * t));

        let mut f = NavRows::zeros();
        f.fixed_view_mut::<3, 3>(idx::V, idx::V).copy_from(&f_vv);
        f.fixed_view_mut::<3, 4>(idx::V, idx::Q).copy_from(&f_vq);
        f.fixed_view_mut::<4, 4>(idx::Q, idx::Q).copy_from(&f_qq);
        // Gyro errors -> V and q.
        let dth_dbg = i_mg * (-t);
        let dth_dmg = d_comp_d_m(&ug);
        f.fixed_view_mut::<3, 3>(idx::V, idx::BG)
            .copy_from(&(dv_dth * dth_dbg));
        f.fixed_view_mut::<3, 7>(idx::V, idx::MG)
            .copy_from(&(dv_dth * dth_dmg));
        f.fixed_view_mut::<4, 3>(idx::Q, idx::BG)
            .copy_from(&(dq_dth * dth_dbg));
        f.fixed_view_mut::<4, 7>(idx::Q, idx::MG)
            .copy_from(&(dq_dth * dth_dmg));
        // Accelerometer errors -> V.
        f.fixed_view_mut::<3, 3>(idx::V, idx::BA)
            .copy_from(&(dv_ddv * i_ma * (-t)));
        f.fixed_view_mut::<3, 7>(idx::V, idx::MA)
            .copy_from(&(dv_ddv * d_comp_d_m(&ua)));
        f
    }

    /// `Phi <- F Phi` on the V, q rows (the others stay the identity).
    fn accumulate(&mut self, f_nav: &NavRows, dt_s: f64) {
        let f_nn = f_nav.fixed_columns::<{ idx::N_NAV }>(idx::NAV);
        let mut next = f_nn * self.phi_nav;
        let mut err_cols = next.fixed_columns_mut::<{ idx::N_ERR }>(idx::ERR);
        err_cols += f_nav.fixed_columns::<{ idx::N_ERR }>(idx::ERR);
        self.phi_nav = next;
        self.accumulate_position_states(dt_s);
        self.pending_samples += 1;
        if dt_s.is_finite() && dt_s > 0.0 {
            self.pending_dt_s += dt_s;
        }
    }

    /// Applies the accumulated transition: `P <- Phi P Phi^T + Q` (structured: `Phi` is the
    /// identity below its first 7 rows). Called automatically; public so a caller can bring
    /// [`Ekf::covariance`] up to the current sample.
    pub fn propagate_covariance(&mut self) {
        if self.pending_samples == 0 {
            return;
        }
        self.propagate_position_states();
        let a = self.phi_nav;
        let ap: NavRows = a * self.p; // 7 x 27
        let top: SMatrix<f64, { idx::N_NAV }, { idx::N_NAV }> = ap * a.transpose();
        let cross = ap.fixed_columns::<{ idx::N_ERR }>(idx::ERR).into_owned();
        self.p
            .fixed_view_mut::<{ idx::N_NAV }, { idx::N_NAV }>(idx::NAV, idx::NAV)
            .copy_from(&top);
        self.p
            .fixed_view_mut::<{ idx::N_NAV }, { idx::N_ERR }>(idx::NAV, idx::ERR)
            .copy_from(&cross);
        self.p
            .fixed_view_mut::<{ idx::N_ERR }, { idx::N_NAV }>(idx::ERR, idx::NAV)
            .copy_from(&cross.transpose());
        self.add_process_noise();
        self.symmetrise();
        self.phi_nav = Self::identity_nav_rows();
        self.pending_samples = 0;
        self.pending_dt_s = 0.0;
    }

    /// `P += Q` for the pending time `pending_dt_s` (P = G G^T of eq. 13, diagonal in the
    /// noise sources): velocity random walk (isotropic in ECEF since the noise is isotropic in
    /// body axes), angle random walk mapped by `Xi(q) Xi(q)^T / 4 = (I - q q^T) / 4`, and the
    /// Wiener increments of the sensor errors.
    fn add_process_noise(&mut self) {
        let c = &self.config;
        let dt = self.pending_dt_s;
        let vrw2 = self.velocity_noise_psd_m2ps3();
        let arw2 = c.gyro_noise_psd_rad2ps;
        for i in 0..idx::N_V {
            self.p[(idx::V + i, idx::V + i)] += vrw2 * dt;
        }
        let q = quat_to_vec(&self.strapdown.state().q_body_to_ecef);
        let qq = (Matrix4::identity() - q * q.transpose()) * (0.25 * arw2 * dt);
        let mut pq = self.p.fixed_view_mut::<4, 4>(idx::Q, idx::Q);
        pq += qq;
        for i in 0..3 {
            self.p[(idx::BG + i, idx::BG + i)] += c.gyro_bias_walk_radps_per_sqrt_s.powi(2) * dt;
            self.p[(idx::BA + i, idx::BA + i)] += c.accel_bias_walk_mps2_per_sqrt_s.powi(2) * dt;
        }
        for (k, &(i, j)) in PIVOT_ELEMENTS.iter().enumerate() {
            let (g, a) = if i == j {
                (c.gyro_scale_walk_per_sqrt_s, c.accel_scale_walk_per_sqrt_s)
            } else {
                (
                    c.gyro_misalign_walk_rad_per_sqrt_s,
                    c.accel_misalign_walk_rad_per_sqrt_s,
                )
            };
            self.p[(idx::MG + k, idx::MG + k)] += g * g * dt;
            self.p[(idx::MA + k, idx::MA + k)] += a * a * dt;
        }
    }

    fn symmetrise(&mut self) {
        for i in 0..N_STATES {
            for j in (i + 1)..N_STATES {
                let m = 0.5 * (self.p[(i, j)] + self.p[(j, i)]);
                self.p[(i, j)] = m;
                self.p[(j, i)] = m;
            }
        }
    }

    /// The velocity random walk the covariance propagates, (m/s)^2/s per axis: the
    /// accelerometer noise, the configured model noise (`n_DF`) and the adaptive part.
    fn velocity_noise_psd_m2ps3(&self) -> f64 {
        let c = &self.config;
        c.accel_noise_psd_m2ps3
            + c.vel_model_noise_mps_per_sqrt_s.powi(2)
            + self.adaptive_vel_psd_m2ps3
    }

    /// Sets the adaptive velocity process noise, (m/s)^2/s per axis, added to the configured
    /// model noise from the next propagation on: the integration's estimate of the INS
    /// model error the innovations show beyond the filter's own covariance (negative or
    /// non-finite values are taken as 0).
    pub fn set_adaptive_vel_noise(&mut self, psd_m2ps3: f64) {
        self.adaptive_vel_psd_m2ps3 = if psd_m2ps3.is_finite() {
            psd_m2ps3.max(0.0)
        } else {
            0.0
        };
    }

    /// Velocity covariance at the current sample (exact, including the not yet propagated
    /// transition), m^2/s^2, ECEF.
    fn current_velocity_covariance(&self) -> Matrix3<f64> {
        let a_v = self.phi_nav.fixed_rows::<3>(idx::V);
        let mut pvv = a_v * self.p * a_v.transpose();
        let vrw2 = self.velocity_noise_psd_m2ps3();
        pvv += Matrix3::identity() * (vrw2 * self.pending_dt_s);
        (pvv + pvv.transpose()) * 0.5
    }

    /// Innovation of a GNSS velocity `vel_meas_ecef_mps` (m/s, ECEF, same time of validity as
    /// the filter) and its covariance `S = H P H^T + R` (m^2/s^2), for integrity checks and
    /// delay compensation. Uses the covariance at the current sample.
    pub fn velocity_innovation(
        &self,
        vel_meas_ecef_mps: &Vector3<f64>,
        r_v_ecef: &Matrix3<f64>,
    ) -> (Vector3<f64>, Matrix3<f64>) {
        let nu = vel_meas_ecef_mps - self.strapdown.state().vel_ecef_mps;
        let s = self.current_velocity_covariance() + (r_v_ecef + r_v_ecef.transpose()) * 0.5;
        (nu, s)
    }

    /// GNSS velocity update (eq. 14), `H = [I3 0]`: `vel_meas_ecef_mps` m/s ECEF at the
    /// filter's current time, `r_v_ecef` its covariance (m^2/s^2, ECEF). Chi-square gate first:
    /// if `NIS > nis_threshold` (or the input is invalid) nothing is changed except the
    /// rejection counter. Otherwise: Kalman gain, Joseph-form covariance, additive state
    /// correction, `q` normalised and its covariance re-projected, `P` symmetrised.
    pub fn update_velocity(
        &mut self,
        vel_meas_ecef_mps: &Vector3<f64>,
        r_v_ecef: &Matrix3<f64>,
    ) -> UpdateOutcome {
        self.update_velocity_gated(vel_meas_ecef_mps, r_v_ecef, self.config.nis_threshold)
    }

    /// [`Ekf::update_velocity`] with the chi-square gate at `nis_threshold` (infinity: no
    /// gate, for a pseudo-measurement whose detector is the test, the zero-velocity update).
    pub fn update_velocity_gated(
        &mut self,
        vel_meas_ecef_mps: &Vector3<f64>,
        r_v_ecef: &Matrix3<f64>,
        nis_threshold: f64,
    ) -> UpdateOutcome {
        let (nu, s) = self.velocity_innovation(vel_meas_ecef_mps, r_v_ecef);
        let reject = |this: &mut Self, nis: f64, status| {
            this.rejected_updates += 1;
            UpdateOutcome { nis, status }
        };
        if !(nu.iter().all(|x| x.is_finite()) && r_v_ecef.iter().all(|x| x.is_finite())) {
            return reject(self, f64::INFINITY, UpdateStatus::RejectedInvalid);
        }
        let Some(chol) = Cholesky::new(s) else {
            return reject(self, f64::INFINITY, UpdateStatus::RejectedInvalid);
        };
        let nis = nu.dot(&chol.solve(&nu));
        // NaN NIS fails the gate too.
        if nis.is_nan() || nis > nis_threshold {
            return reject(self, nis, UpdateStatus::RejectedChiSquare);
        }
        self.propagate_covariance();
        let r = (r_v_ecef + r_v_ecef.transpose()) * 0.5;
        let p_rows: SMatrix<f64, 3, N_STATES> = self.p.fixed_rows::<3>(idx::V).into_owned();
        // K^T = S^-1 H P.
        let kt: SMatrix<f64, 3, N_STATES> = chol.solve(&p_rows);
        let k = kt.transpose();
        // Joseph form (I - KH) P (I - KH)^T + K R K^T with H = [I 0]:
        // A = P - K (HP); A (I - KH)^T = A - (A H^T) K^T.
        let a: Covariance = self.p - k * p_rows;
        let a_ht: SMatrix<f64, N_STATES, 3> = a.fixed_columns::<3>(idx::V).into_owned();
        let dx_pos = self.velocity_update_position(&nu, &chol, &p_rows);
        self.p = a - a_ht * kt + k * (r * kt);
        let dx: StateVector = k * nu;
        self.apply_correction(&dx);
        if let Some(d) = dx_pos {
            self.shift_position(&d);
        }
        self.project_quaternion_covariance();
        self.symmetrise();
        self.accepted_updates += 1;
        UpdateOutcome {
            nis,
            status: UpdateStatus::Accepted,
        }
    }

    /// One scalar measurement of the velocity along `h_v` (`H = [h_v^T 0]`), a row of a
    /// joint update with states outside the EKF (the measurement-level update's receiver
    /// clock drift): `innovation` (m/s) and `s_total`, the joint innovation variance
    /// `h_v^T P_vv h_v + (the other states' part) + R` ((m/s)^2), come from the caller. Gain
    /// `K = P H^T / s_total`, `P <- P - K s_total K^T` (the joint update's marginal on the
    /// 27 states, the cross-covariance with the outside states taken as zero), `q`
    /// normalised and re-projected, `P` symmetrised. The caller gates. Returns `K`'s velocity
    /// rows.
    pub fn update_velocity_line(
        &mut self,
        h_v: &Vector3<f64>,
        innovation: f64,
        s_total: f64,
    ) -> Option<Vector3<f64>> {
        if !(innovation.is_finite() && s_total.is_finite() && s_total > 0.0) {
            return None;
        }
        self.propagate_covariance();
        let p_rows: SMatrix<f64, 3, N_STATES> = self.p.fixed_rows::<3>(idx::V).into_owned();
        let k: StateVector = (h_v.transpose() * p_rows).transpose() / s_total;
        let dx_pos = self.velocity_line_update_position(h_v, innovation, s_total, &p_rows);
        self.p -= k * k.transpose() * s_total;
        let dx: StateVector = k * innovation;
        self.apply_correction(&dx);
        if let Some(d) = dx_pos {
            self.shift_position(&d);
        }
        self.project_quaternion_covariance();
        self.symmetrise();
        self.accepted_updates += 1;
        Some(k.fixed_rows::<3>(idx::V).into_owned())
    }

    /// `x <- x + dx`; `q` additively, then normalised (eq. 14 with the unit-norm constraint).
    fn apply_correction(&mut self, dx: &StateVector) {
        let s = *self.strapdown.state();
        let q = quat_to_vec(&s.q_body_to_ecef) + dx.fixed_rows::<4>(idx::Q);
        let q = UnitQuaternion::new_normalize(Quaternion::new(q[0], q[1], q[2], q[3]));
        self.strapdown.set_state(NavState {
            pos_ecef_m: s.pos_ecef_m,
            vel_ecef_mps: s.vel_ecef_mps + dx.fixed_rows::<3>(idx::V),
            q_body_to_ecef: q,
        });
        self.gyro_bias_radps += dx.fixed_rows::<3>(idx::BG);
        self.gyro_m += dx.fixed_rows::<7>(idx::MG);
        self.accel_bias_mps2 += dx.fixed_rows::<3>(idx::BA);
        self.accel_m += dx.fixed_rows::<7>(idx::MA);
    }

    /// `P <- N P N^T`, `N = blockdiag(I3, I4 - q q^T, I20)`.
    fn project_quaternion_covariance(&mut self) {
        let q = quat_to_vec(&self.strapdown.state().q_body_to_ecef);
        let n = Matrix4::identity() - q * q.transpose();
        let rows = n * self.p.fixed_rows::<4>(idx::Q);
        self.p.fixed_rows_mut::<4>(idx::Q).copy_from(&rows);
        let cols = self.p.fixed_columns::<4>(idx::Q) * n.transpose();
        self.p.fixed_columns_mut::<4>(idx::Q).copy_from(&cols);
        self.project_position_quaternion();
    }

    /// The navigation state (V, q estimated; position as integrated from V or set by the
    /// position loop), at the last IMU sample.
    pub fn state(&self) -> &NavState {
        self.strapdown.state()
    }

    /// The full state vector `x` of eq. (4).
    pub fn state_vector(&self) -> StateVector {
        let s = self.strapdown.state();
        let mut x = StateVector::zeros();
        x.fixed_rows_mut::<3>(idx::V).copy_from(&s.vel_ecef_mps);
        x.fixed_rows_mut::<4>(idx::Q)
            .copy_from(&quat_to_vec(&s.q_body_to_ecef));
        x.fixed_rows_mut::<3>(idx::BG)
            .copy_from(&self.gyro_bias_radps);
        x.fixed_rows_mut::<7>(idx::MG).copy_from(&self.gyro_m);
        x.fixed_rows_mut::<3>(idx::BA)
            .copy_from(&self.accel_bias_mps2);
        x.fixed_rows_mut::<7>(idx::MA).copy_from(&self.accel_m);
        x
    }

    /// Re-initialise the navigation block after a divergence (or an in-motion re-alignment):
    /// V, q (and the position used for gravity) replaced by `state`, their covariance by
    /// `vel_cov_ecef_m2ps2` and an attitude covariance about ECEF axes `att_cov_ecef_rad2`
    /// (mapped to the quaternion block), the cross-covariances between the navigation block
    /// and the sensor errors cleared (the old ones belong to the diverged state).
    ///
    /// Sensor errors: an estimate beyond `credible_sigmas` times its initial sigma
    /// (`initial`) is not credible and is reset to zero with its initial variance; the others
    /// are kept with their variance, which is raised to at least a quarter of the initial
    /// one (`(sigma0/2)^2`), since what the diverged filter learnt is suspect. Returns how
    /// many sensor-error elements were reset.
    pub fn reinitialise_navigation(
        &mut self,
        state: NavState,
        vel_cov_ecef_m2ps2: &Matrix3<f64>,
        att_cov_ecef_rad2: &Matrix3<f64>,
        initial: &EkfInitialSigmas,
        credible_sigmas: f64,
    ) -> usize {
        self.propagate_covariance();
        self.strapdown.set_state(state);
        let mut reset = 0;
        let mut check = |x: &mut f64, p: &mut f64, sigma0: f64| {
            if x.abs() > credible_sigmas * sigma0 || !x.is_finite() {
                *x = 0.0;
                *p = sigma0 * sigma0;
                reset += 1;
            } else {
                *p = p.max(0.25 * sigma0 * sigma0);
            }
        };
        let mut diag: [f64; N_STATES] = [0.0; N_STATES];
        for (i, d) in diag.iter_mut().enumerate() {
            *d = self.p[(i, i)];
        }
        for i in 0..3 {
            check(
                &mut self.gyro_bias_radps[i],
                &mut diag[idx::BG + i],
                initial.gyro_bias_radps,
            );
            check(
                &mut self.accel_bias_mps2[i],
                &mut diag[idx::BA + i],
                initial.accel_bias_mps2,
            );
        }
        for (k, &(i, j)) in PIVOT_ELEMENTS.iter().enumerate() {
            let (sg, sa) = if i == j {
                (initial.gyro_scale, initial.accel_scale)
            } else {
                (initial.gyro_misalign_rad, initial.accel_misalign_rad)
            };
            check(&mut self.gyro_m[k], &mut diag[idx::MG + k], sg);
            check(&mut self.accel_m[k], &mut diag[idx::MA + k], sa);
        }
        // Sensor-error block: keep the correlations among the kept elements, scaled to the
        // new variances; reset elements lose theirs.
        let old = self.p;
        for i in idx::ERR..N_STATES {
            for j in idx::ERR..N_STATES {
                self.p[(i, j)] = if i == j {
                    diag[i]
                } else {
                    let (pi, pj) = (old[(i, i)], old[(j, j)]);
                    if pi > 0.0 && pj > 0.0 {
                        old[(i, j)] / (pi * pj).sqrt() * (diag[i] * diag[j]).sqrt()
                    } else {
                        0.0
                    }
                };
            }
        }
        for i in 0..idx::N_NAV {
            for j in 0..N_STATES {
                self.p[(i, j)] = 0.0;
                self.p[(j, i)] = 0.0;
            }
        }
        if let Some(ps) = self.pos.as_mut() {
            ps.p_xe
                .fixed_columns_mut::<{ idx::N_NAV }>(idx::NAV)
                .fill(0.0);
        }
        self.p
            .fixed_view_mut::<3, 3>(idx::V, idx::V)
            .copy_from(&((vel_cov_ecef_m2ps2 + vel_cov_ecef_m2ps2.transpose()) * 0.5));
        let xq = xi(&state.q_body_to_ecef);
        self.p
            .fixed_view_mut::<4, 4>(idx::Q, idx::Q)
            .copy_from(&(xq * att_cov_ecef_rad2 * xq.transpose() * 0.25));
        self.symmetrise();
        reset
    }

    /// Replaces the position used by the gravity model (ECEF, m): the separate position loop
    /// feeds its estimate here.
    pub fn set_position_ecef_m(&mut self, pos_ecef_m: Vector3<f64>) {
        let s = *self.strapdown.state();
        self.strapdown.set_state(NavState { pos_ecef_m, ..s });
    }

    /// Forget the previous increments (after a gap in IMU data).
    pub fn reset_increment_history(&mut self) {
        self.strapdown.reset_increment_history();
        self.prev_dtheta_c_rad = Vector3::zeros();
        self.prev_dv_c_mps = Vector3::zeros();
    }

    /// Estimated gyro bias, rad/s, body axes.
    pub fn gyro_bias_radps(&self) -> Vector3<f64> {
        self.gyro_bias_radps
    }
    /// Start the gyro bias from an independent measurement of it (the rates at rest before
    /// the filter started, [`crate::alignment::RestRates`]): the estimate set to `bias_radps`,
    /// its covariance block to `sigma_radps^2 I` and its cross-covariances to zero (the
    /// measurement owes nothing to the filter's other states).
    pub fn seed_gyro_bias(&mut self, bias_radps: Vector3<f64>, sigma_radps: f64) {
        if !(bias_radps.iter().all(|x| x.is_finite()) && sigma_radps.is_finite()) {
            return;
        }
        self.propagate_covariance();
        self.gyro_bias_radps = bias_radps;
        for i in idx::BG..idx::BG + idx::N_BG {
            self.p.row_mut(i).fill(0.0);
            self.p.column_mut(i).fill(0.0);
            self.p[(i, i)] = sigma_radps * sigma_radps;
        }
        if let Some(ps) = self.pos.as_mut() {
            ps.p_xe.fixed_columns_mut::<3>(idx::BG).fill(0.0);
        }
    }

    /// Estimated gyro scale/misalignment matrix (pivot-axis form, eq. 2).
    pub fn gyro_m(&self) -> Matrix3<f64> {
        pivot_matrix(&self.gyro_m)
    }
    /// Estimated accelerometer bias, m/s^2, body axes.
    pub fn accel_bias_mps2(&self) -> Vector3<f64> {
        self.accel_bias_mps2
    }
    /// Estimated accelerometer scale/misalignment matrix (pivot-axis form, eq. 2).
    pub fn accel_m(&self) -> Matrix3<f64> {
        pivot_matrix(&self.accel_m)
    }

    /// The covariance `P` as of the last propagation (see [`Ekf::pending_samples`]; call
    /// [`Ekf::propagate_covariance`] first for the current sample).
    pub fn covariance(&self) -> &Covariance {
        &self.p
    }

    /// IMU samples whose transition is accumulated but not yet applied to `P`.
    pub fn pending_samples(&self) -> u32 {
        self.pending_samples
    }

    /// Scales the velocity error's variance block `P_vv` by `factor` (>= 1), its
    /// covariances with the other states (and the position states') kept: the variance
    /// added, `(factor - 1) P_vv`, is noise the model lacks, correlated with none of its
    /// states. For a velocity covariance found optimistic (the return from a coast,
    /// `integrated::CoastReturn`). Propagates first, so it applies at the current sample.
    ///
    /// Not the rows and columns scaled by `sqrt(factor)` (the correlations kept): that
    /// says the modelled sensor errors explain the extra drift in their old proportion, so
    /// the fix fused next shrinks their variance as a perfect velocity would while it
    /// corrects them by only `1/sqrt(factor)` of that; after a few re-anchorings the sensor
    /// errors are overconfident and stop being learnt (the RINEX walk with
    /// `nav.gnss_update = "auto"`, a coast judged by 4 range rates: seven re-anchorings of
    /// x20-x450 before its 2-satellite window, which then ended 32.3 m off the reference;
    /// 14.7 m with the velocity block alone).
    pub fn inflate_velocity_covariance(&mut self, factor: f64) {
        if !(factor.is_finite() && factor >= 1.0) {
            return;
        }
        self.propagate_covariance();
        let mut pvv = self.p.fixed_view_mut::<3, 3>(idx::V, idx::V);
        pvv *= factor;
        self.symmetrise();
    }

    /// Velocity covariance at the current sample, m^2/s^2, ECEF.
    pub fn velocity_covariance(&self) -> Matrix3<f64> {
        self.current_velocity_covariance()
    }

    /// Covariance of the attitude error as a small rotation about ECEF axes (rad^2),
    /// `4 Xi(q)^T P_qq Xi(q)`, as of the last propagation.
    pub fn attitude_covariance_ecef(&self) -> Matrix3<f64> {
        let x = xi(&self.strapdown.state().q_body_to_ecef);
        x.transpose() * self.p.fixed_view::<4, 4>(idx::Q, idx::Q) * x * 4.0
    }

    /// The ECEF kinematic acceleration of the last interval (eq. 9, the paper's aiding
    /// acceleration `A = C(q) A~ - 2 Omega V + g` from compensated specific force), m/s^2.
    pub fn acceleration_ecef_mps2(&self) -> Vector3<f64> {
        self.strapdown.acceleration_ecef_mps2()
    }

    /// Velocity updates fused / rejected so far.
    pub fn accepted_updates(&self) -> u64 {
        self.accepted_updates
    }
    pub fn rejected_updates(&self) -> u64 {
        self.rejected_updates
    }

    pub fn config(&self) -> &EkfConfig {
        &self.config
    }
}

mod position;

#[cfg(test)]
mod tests;
