//! Integrated navigation around the 27-state EKF ([`crate::ekf`]): initialisation (eq. 11),
//! the separate position loop, integrity control, lever-arm compensation and fusion of GNSS
//! at its time of validity (processing-delay compensation).
//!
//! * **Initialisation.** Until the first valid PVT the state is predicted by the strapdown
//!   from the scenario's initial state. At the first valid PVT the filter starts (eq. 11):
//!   V from the GNSS velocity, X from the GNSS position (both moved from the antenna to the
//!   IMU), q from the current attitude with the configured alignment uncertainty.
//! * **Position loop** (the paper's separate loop): X is propagated by the mechanization from
//!   the EKF's V; a 3x3 covariance `P_x` grows by `P_vv dt^2 + q_x dt` and a GNSS position
//!   corrects X with gain `K = P_x (P_x + R_X)^-1`. It feeds the gravity model (so the vertical
//!   channel is not unstable while GNSS is available) and the aiding geometry. Simplification:
//!   no X-V cross-covariance is kept (position is not in the EKF state, as in the paper).
//! * **Integrity.** Each GNSS velocity is tested by the EKF's chi-square gate and each GNSS
//!   position by the same test on the position-loop innovation (3 dof, `nis_threshold`);
//!   failures are rejected, counted and never touch the state.
//! * **Lever arm** `l` (body axes, antenna relative to the IMU): the PVT is of the antenna, so
//!   the IMU position is `X_ant - C l` and velocity `V_ant - C (w_eb x l)`, with `w_eb` from
//!   the compensated gyro increments minus Earth rate.
//! * **Time of validity.** The filter keeps a snapshot after every covariance propagation
//!   on the grid of `covariance_every_n` IMU samples, and the raw IMU increments of the last
//!   `history_s`; a PVT with epoch `e` is fused on the latest snapshot at or before `e`: the
//!   samples from the snapshot to `e` are predicted again (none when `e` is on the grid), the
//!   PVT fused, and the samples since `e` predicted again. So the GNSS rate need not align
//!   with the covariance grid, only with the IMU samples (the scenario checks that). A PVT
//!   older than the history, or whose epoch is not an IMU sample time, is fused at arrival
//!   and counted (`fused_late`). With `delay_compensation = false` every PVT is fused at
//!   arrival as if it were valid now (the naive scheme, for comparison).

use crate::alignment::{
    Alignment, AlignmentWindow, MAX_MATCH_EPOCHS, MAX_WINDOW_ROTATION_RAD, MatchEpoch,
    QuietDetector, RestRates, align_by_vector_matching, align_in_motion, attitude_cov_ecef,
};
use crate::ekf::{
    Ekf, EkfConfig, EkfInitialSigmas, EkfSettings, InitialSigmaSettings, UpdateOutcome,
    UpdateStatus,
};
use crate::measurement_update::{CHI2_1DOF_999, ClockStates, GnssUpdate, Loop, MeasurementStats};
use crate::strapdown::{GravityHeight, ImuIncrement, NavState, Strapdown, StrapdownConfig};
use nalgebra::{Cholesky, Matrix3, Matrix4, Vector3, Vector4};
use navbox_common::config::ConfigError;
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic, gravity_ecef, omega_ie_ecef};
use navbox_common::imu_grade::{ImuGrade, ImuStats};
use navbox_protocol::{GnssObservables, GnssPvt, sat_obs_flags};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// `[nav.integration]` as the scenario writes it. The filter's two sub-sections hold
/// optional values whose defaults follow the IMU (`[imu]`); [`IntegrationConfig::resolve`]
/// turns the section into the [`ResolvedIntegration`] the nav computer runs with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IntegrationConfig {
    pub ekf: EkfSettings,
    pub initial_sigmas: InitialSigmaSettings,
    /// GNSS antenna relative to the IMU, body axes, m (what the nav computer assumes).
    pub lever_arm_body_m: [f64; 3],
    /// Fuse each PVT at its time of validity (true) or at arrival (false, naive).
    pub delay_compensation: bool,
    /// How far back PVTs can be fused at their time of validity, s.
    pub history_s: f64,
    /// Position-loop process noise, m^2/s (unset: by the IMU, see
    /// [`default_pos_loop_q_m2ps`]).
    pub pos_loop_q_m2ps: Option<f64>,
    /// Use GNSS positions in the position loop.
    pub position_updates: bool,
    /// Where a GNSS position corrects the navigation: the paper's loop (default) or the
    /// EKF's position states.
    pub position_fusion: PositionFusion,
    /// Seconds without a valid PVT after which the mode is "GNSS outage".
    pub outage_after_s: f64,
    /// The position loop restarts from the GNSS fix when every fix has failed its
    /// chi-square test for this long, s (a loop that has diverged never recovers by itself;
    /// longer than any fault it should ride out, e.g. the 1 s jump of `gnss-jump`).
    pub pos_loop_reset_after_s: f64,
    /// Static coarse alignment at the start (vehicle at rest), s; 0 = take the scenario's
    /// initial attitude. Levelling from the mean specific force, gyrocompassing from the mean
    /// angular rate; expected accuracy: level ~ accel bias / g (1e-4 g: 0.34 arcmin), heading
    /// ~ east gyro bias / (omega_ie cos lat) (0.1 deg/h at 55.75 deg: ~40 arcmin) plus the
    /// noise averaged over the window.
    pub alignment_s: f64,
    /// The aiding sent to the receiver is flagged valid only after the filter has run
    /// integrated this long, s: the receiver's 1 Hz loops need the INS acceleration to a
    /// few mm/s^2 (tracking-oracle trap 2), which takes the EKF tens of seconds from its
    /// start (measured on the default run: 0.12 m/s^2 in the first 5 s, 0.01 after 30 s).
    /// The filter's own covariance cannot gate it: it is conservative by a factor of tens
    /// in attitude.
    pub aiding_settle_s: f64,
    /// ... and no longer than this into a GNSS outage, s (the free INS drifts off the
    /// loop's budget; the receiver then widens to unaided and reacquires).
    pub aiding_max_outage_s: f64,
    /// Where the initial attitude comes from (see [`AlignmentMode`]).
    pub alignment: AlignmentMode,
    /// The in-motion alignment (and the re-alignment after a divergence) waits for a
    /// straight window at least this fast, m/s.
    pub align_speed_mps: f64,
    /// The GNSS course is the heading when the vehicle moves straight (a land vehicle
    /// without sideslip). Needed by the in-motion alignment and by the re-alignment of the
    /// attitude after a divergence; false for vehicles that crab or slip.
    pub course_heading: bool,
    /// Zero-velocity updates at standstill (IMU quiet and speed small).
    pub zupt: bool,
    /// The standstill detector's window, s.
    pub zupt_window_s: f64,
    /// IMU quiet: every gyro axis' standard deviation over the window at most this, rad/s.
    pub zupt_gyro_sigma_radps: f64,
    /// ... and every accelerometer axis' at most this, m/s^2.
    pub zupt_accel_sigma_mps2: f64,
    /// Speed guard: the latest GNSS speed (GNSS fresh) at most this, or the INS speed at most
    /// 5 times it (no GNSS for a second: the INS may have drifted), m/s.
    pub zupt_max_speed_mps: f64,
    /// The zero-velocity pseudo-measurement's 1-sigma per axis, m/s. Applied at 10 Hz and
    /// taken as independent, while its errors (creeping, rocking, the detector's lag) are
    /// correlated over a stop: 5 cm/s (50 updates in a 5 s stop: ~7 mm/s together). At
    /// 1 cm/s the car scenario's filter left its stops overconfident and rejected the GNSS
    /// velocities after the 60 s outage.
    pub zupt_sigma_mps: f64,
    /// Detect divergence and recover (re-initialise from GNSS).
    pub recovery: bool,
    /// Divergence: every GNSS velocity rejected for this long (at least 3 of them), s.
    pub divergence_after_s: f64,
    /// Divergence: the mean NIS of the GNSS velocities (exponential, 10 s time constant,
    /// each NIS capped at 100) above this, s; 3 expected.
    pub divergence_nis_mean: f64,
    /// Model error of the INS added to the reported GNSS velocity covariance, 1-sigma per
    /// axis, m/s (unset: by `imu.grade`). See docs/models.md, "Innovation gate and model error".
    pub gnss_vel_model_sigma_mps: Option<f64>,
    /// ... and to the position covariance, m.
    pub gnss_pos_model_sigma_m: Option<f64>,
    /// Velocity process noise estimated from the GNSS velocity innovations (covariance
    /// matching, see [`AdaptiveVelocityNoise`]), added to `ekf.vel_model_noise_*`. Unset: on
    /// for a replayed MEMS (a real sensor whose errors no simulator drew), off otherwise.
    #[serde(default)]
    pub adaptive_model_noise: Option<bool>,
}

/// `nav.integration.alignment`: where the initial attitude comes from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AlignmentMode {
    /// `static` if `alignment_s > 0`; simulated IMU: `given`; replayed IMU: `in-motion`.
    #[default]
    Auto,
    /// The scenario's attitude at t = 0 (`[trajectory]` plus `nav.initial_error`).
    Given,
    /// Static coarse alignment over `alignment_s` (a gyro that senses Earth rate).
    Static,
    /// Levelling and heading from GNSS once moving straight (any gyro).
    InMotion,
}

/// The alignment the nav computer runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ResolvedAlignment {
    Given,
    Static,
    InMotion,
}

/// What the resolution of `[nav.integration]` needs from the rest of the scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResolveContext {
    pub grade: ImuGrade,
    /// The IMU is replayed from a file (no truth to start from).
    pub imu_replayed: bool,
    /// Start latitude (for the gyrocompassing check), deg.
    pub lat_deg: f64,
}

impl Default for ResolveContext {
    /// A simulated tactical IMU at the default start latitude.
    fn default() -> Self {
        ResolveContext {
            grade: ImuGrade::Tactical,
            imu_replayed: false,
            lat_deg: 55.75,
        }
    }
}

/// The INS model error added to the GNSS covariances by default: (velocity m/s, position
/// m). Zero for the paper's tactical IMU and better, simulated (its model is the
/// simulator's). For MEMS, the errors of a MEMS prediction that its white-noise model does
/// not hold (vibration, scale nonlinearity, g-sensitivity, time-tag jitter): 2 cm/s and
/// 2 cm simulated, so RTK sigmas of 1 cm do not make the gate reject the filter's own model
/// error; 5 cm/s for a replayed MEMS, a real sensor whose errors no simulator drew
/// (measured on walk_0827: at 2-3 cm/s 10 % of its RTK velocities fail the gate in the
/// turns, at 5 cm/s 1 %; docs/own-data.md).
pub fn default_gnss_model_sigmas(ctx: &ResolveContext) -> (f64, f64) {
    match (ctx.grade, ctx.imu_replayed) {
        (ImuGrade::Mems, false) => (0.02, 0.02),
        (ImuGrade::Mems, true) => (REPLAYED_MEMS_VEL_MODEL_SIGMA_MPS, 0.02),
        (ImuGrade::Ideal | ImuGrade::Navigation | ImuGrade::Tactical | ImuGrade::Custom, _) => {
            (0.0, 0.0)
        }
    }
}

/// See [`default_gnss_model_sigmas`].
pub const REPLAYED_MEMS_VEL_MODEL_SIGMA_MPS: f64 = 0.05;

/// The position loop's process noise by default, m^2/s: how far the position integrated
/// from the EKF's velocity wanders between fixes beyond the velocity covariance. 1e-4 for a
/// simulated IMU (its errors are the filter's model) and any replayed IMU but MEMS; 0.1 for
/// a replayed MEMS: its velocity between fixes is good to 0.1-0.3 m/s, not the few mm/s its
/// covariance says, and a loop that trusts it lags 1-cm RTK fixes by decimetres
/// (walk_0827, horizontal RMS at the fix epochs: 0.27 m at 1e-4, 0.02 m at 0.1).
pub fn default_pos_loop_q_m2ps(ctx: &ResolveContext) -> f64 {
    match (ctx.grade, ctx.imu_replayed) {
        (ImuGrade::Mems, true) => REPLAYED_MEMS_POS_LOOP_Q_M2PS,
        _ => 1e-4,
    }
}

/// See [`default_pos_loop_q_m2ps`].
pub const REPLAYED_MEMS_POS_LOOP_Q_M2PS: f64 = 0.1;

/// `nav.integration.position_fusion`: where a GNSS position corrects the navigation.
///
/// The default is the paper's loop for every IMU. The EKF's states are the exact 30-state
/// filter and help where the IMU follows its model between fixes (the simulated `car`, 30
/// seeds: outages end 0.34 m off at the median instead of 0.46 m); on the real walk_0827,
/// whose MEMS needs the loop's 0.1 m^2/s of process noise, they change nothing measurable,
/// so a recording keeps the paper's loop unless its user chooses (docs/models.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PositionFusion {
    /// The paper's separate position loop (eq. 16-17): a position corrects the position
    /// only; the EKF's 27 states learn from the velocity.
    #[default]
    Loop,
    /// The position as three more states of the EKF (30 in all, [`crate::ekf`]'s `position`
    /// module): a position also corrects the velocity, the attitude and the sensor errors.
    /// With the PVT-level update only (`nav.gnss_update = "pvt"`).
    Ekf,
}

impl PositionFusion {
    pub fn name(self) -> &'static str {
        match self {
            PositionFusion::Loop => "loop",
            PositionFusion::Ekf => "ekf",
        }
    }
}

/// Velocity process noise by default for a replayed MEMS, m/s per sqrt(s) (the paper's
/// `n_DF`, 0 for a simulated IMU, whose errors are the filter's model): a real unit's
/// errors the 27 states do not hold (vibration, g-sensitivity, a hand's motion between
/// samples). At 0 the velocity covariance of a hand-held consumer MEMS collapses: on
/// walk_0827's raw log the first fixes after a 10-s outage were all rejected for 3 s and
/// the filter "recovered" on healthy data. 10-s outages of the walk, end error (40-50 s,
/// 60-70 s): 3.21/2.00 m at 0; 3.24/1.28 m at 0.015 (the flat optimum is 0.01-0.02; 3.63/2.35
/// m at 0.05). The recovery after the RINEX walk's 13.5-s gap without a fix needs 0.1.
pub const REPLAYED_MEMS_VEL_PROCESS_NOISE_MPS_PER_SQRT_S: f64 = 0.015;

/// Angle random walk the filter assumes at least for a replayed MEMS, rad/sqrt(s) (2.1
/// deg/sqrt(h)): what a consumer MEMS's rates wander by at 1 s in a vehicle or a hand, not
/// its datasheet's white noise. drive_0708's at the opening stop, engine idling: 1-s means
/// 1e-4-1.4e-3 rad/s per axis (the per-sample 0.05 rad/s of the vibration averages out, so
/// it is not white noise at the sample rate); in motion its errors are larger still (turns,
/// road). With the grade's figure the filter is sure of its attitude between fixes and the
/// GNSS velocities after a turn fail the gate: drive_0708 10-s outages 7.5 m RMS at their
/// ends with 8 recoveries, 4.8 m with this and no adaptive noise; walk_0827 2.78 -> 2.49 m.
pub const REPLAYED_MEMS_GYRO_ARW_RAD_PER_SQRT_S: f64 = 6e-4;

/// Turn-on bias sigmas the filter assumes by default for a replayed MEMS (gyro rad/s,
/// accelerometer m/s^2) where they exceed the grade's: 0.2 deg/s and 0.2 m/s^2, the
/// consumer MEMS class (a real unit's turn-on bias, not the in-run figure of the grade's
/// 10 deg/h and 2 mg). The EKF estimates them in the first minute of motion; with the
/// grade's figures it is sure of biases it does not know, rejects the GNSS in the turns and
/// "recovers" on healthy data (walk_0827: 11 recoveries with the grade's, 0 with these).
pub const REPLAYED_MEMS_GYRO_BIAS_SIGMA_RADPS: f64 = 0.2 * std::f64::consts::PI / 180.0;
pub const REPLAYED_MEMS_ACCEL_BIAS_SIGMA_MPS2: f64 = 0.2;

/// Rest the GNSS confirms before the filter starts, at least this long (s), gives the
/// filter its initial gyro bias ([`crate::alignment::RestRates`]).
pub const MIN_REST_FOR_GYRO_BIAS_S: f64 = 1.0;
/// The GNSS speed of that rest, at most, m/s: stricter than the zero-velocity updates'
/// `zupt_max_speed_mps` (a vehicle creeping off pitches; its gyros read more than the bias).
pub const REST_MAX_SPEED_MPS: f64 = 0.05;
/// A mean rate at rest beyond this many of the prior's gyro-bias sigmas (on any axis) is
/// taken for a slow turn, not a bias, and not used.
pub const REST_BIAS_PLAUSIBLE_SIGMAS: f64 = 3.0;

impl Default for IntegrationConfig {
    fn default() -> Self {
        IntegrationConfig {
            ekf: EkfSettings::default(),
            initial_sigmas: InitialSigmaSettings::default(),
            lever_arm_body_m: [0.0; 3],
            delay_compensation: true,
            history_s: 0.5,
            pos_loop_q_m2ps: None,
            position_updates: true,
            position_fusion: PositionFusion::Loop,
            outage_after_s: 1.0,
            pos_loop_reset_after_s: 5.0,
            alignment_s: 0.0,
            aiding_settle_s: 30.0,
            aiding_max_outage_s: 10.0,
            alignment: AlignmentMode::Auto,
            align_speed_mps: 3.0,
            course_heading: true,
            zupt: true,
            zupt_window_s: 0.5,
            zupt_gyro_sigma_radps: 0.005,
            zupt_accel_sigma_mps2: 0.05,
            zupt_max_speed_mps: 0.2,
            zupt_sigma_mps: 0.05,
            recovery: true,
            divergence_after_s: 3.0,
            divergence_nis_mean: 30.0,
            gnss_vel_model_sigma_mps: None,
            gnss_pos_model_sigma_m: None,
            adaptive_model_noise: None,
        }
    }
}

/// The integration settings the nav computer runs with: [`IntegrationConfig`] with the
/// filter's configuration and initial sigmas resolved against the IMU's statistics. The
/// other fields are the scenario's, copied once by [`IntegrationConfig::resolve`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResolvedIntegration {
    pub ekf: EkfConfig,
    pub initial_sigmas: EkfInitialSigmas,
    /// See [`IntegrationConfig`] for these.
    pub lever_arm_body_m: [f64; 3],
    pub delay_compensation: bool,
    pub history_s: f64,
    pub pos_loop_q_m2ps: f64,
    pub position_updates: bool,
    pub position_fusion: PositionFusion,
    pub outage_after_s: f64,
    pub pos_loop_reset_after_s: f64,
    pub alignment_s: f64,
    pub aiding_settle_s: f64,
    pub aiding_max_outage_s: f64,
    pub alignment: ResolvedAlignment,
    pub align_speed_mps: f64,
    pub course_heading: bool,
    pub zupt: bool,
    pub zupt_window_s: f64,
    pub zupt_gyro_sigma_radps: f64,
    pub zupt_accel_sigma_mps2: f64,
    pub zupt_max_speed_mps: f64,
    pub zupt_sigma_mps: f64,
    pub recovery: bool,
    pub divergence_after_s: f64,
    pub divergence_nis_mean: f64,
    pub gnss_vel_model_sigma_mps: f64,
    pub gnss_pos_model_sigma_m: f64,
    #[serde(default)]
    pub adaptive_model_noise: bool,
}

impl IntegrationConfig {
    /// Validates the section and resolves the filter's defaults from `imu` (the statistics
    /// of the IMU declared in `[imu]`, noise per sample at `imu.rate_hz`). Errors name
    /// `nav.integration.<key>`, `nav.integration.ekf.<key>` or
    /// `nav.integration.initial_sigmas.<key>`.
    pub fn resolve(
        &self,
        imu: &ImuStats,
        ctx: &ResolveContext,
    ) -> Result<ResolvedIntegration, ConfigError> {
        // A real consumer MEMS replayed from a file: its defaults are a real sensor's, not the
        // grade's (the REPLAYED_MEMS_* constants); a simulated one keeps the grade's.
        let replayed_mems = ctx.imu_replayed && ctx.grade == ImuGrade::Mems;
        let mut ekf = self.ekf.resolve(imu)?;
        if replayed_mems {
            if self.ekf.vel_model_noise_mps_per_sqrt_s.is_none() {
                ekf.vel_model_noise_mps_per_sqrt_s = REPLAYED_MEMS_VEL_PROCESS_NOISE_MPS_PER_SQRT_S;
            }
            if self.ekf.gyro_noise_sigma_radps.is_none() {
                ekf.gyro_noise_psd_rad2ps = ekf
                    .gyro_noise_psd_rad2ps
                    .max(REPLAYED_MEMS_GYRO_ARW_RAD_PER_SQRT_S.powi(2));
            }
        }
        let mut initial_sigmas = self.initial_sigmas.resolve(imu)?;
        if replayed_mems {
            if self.initial_sigmas.gyro_bias_radps.is_none() {
                initial_sigmas.gyro_bias_radps = initial_sigmas
                    .gyro_bias_radps
                    .max(REPLAYED_MEMS_GYRO_BIAS_SIGMA_RADPS);
            }
            if self.initial_sigmas.accel_bias_mps2.is_none() {
                initial_sigmas.accel_bias_mps2 = initial_sigmas
                    .accel_bias_mps2
                    .max(REPLAYED_MEMS_ACCEL_BIAS_SIGMA_MPS2);
            }
        }
        let k = |s: &str| format!("nav.integration.{s}");
        if self
            .lever_arm_body_m
            .iter()
            .any(|v| !v.is_finite() || v.abs() > 100.0)
        {
            return Err(ConfigError::key(
                k("lever_arm_body_m"),
                "each component must be finite and within 100 m",
            ));
        }
        if !(self.history_s.is_finite() && (0.0..=5.0).contains(&self.history_s)) {
            return Err(ConfigError::key(k("history_s"), "must be in [0, 5] s"));
        }
        let pos_loop_q_m2ps = self
            .pos_loop_q_m2ps
            .unwrap_or_else(|| default_pos_loop_q_m2ps(ctx));
        if !(pos_loop_q_m2ps.is_finite() && pos_loop_q_m2ps >= 0.0) {
            return Err(ConfigError::key(
                k("pos_loop_q_m2ps"),
                "must be finite and >= 0",
            ));
        }
        if !(self.alignment_s.is_finite() && (0.0..=3600.0).contains(&self.alignment_s)) {
            return Err(ConfigError::key(k("alignment_s"), "must be in [0, 3600] s"));
        }
        for (key, v) in [
            ("aiding_settle_s", self.aiding_settle_s),
            ("aiding_max_outage_s", self.aiding_max_outage_s),
        ] {
            if !(v.is_finite() && (0.0..=3600.0).contains(&v)) {
                return Err(ConfigError::key(k(key), "must be in [0, 3600] s"));
            }
        }
        if !(self.outage_after_s.is_finite() && self.outage_after_s > 0.0) {
            return Err(ConfigError::key(k("outage_after_s"), "must be > 0"));
        }
        if !(self.pos_loop_reset_after_s.is_finite() && self.pos_loop_reset_after_s > 0.0) {
            return Err(ConfigError::key(k("pos_loop_reset_after_s"), "must be > 0"));
        }
        for (key, v, lo, hi) in [
            ("align_speed_mps", self.align_speed_mps, 0.1, 100.0),
            ("zupt_window_s", self.zupt_window_s, 0.05, 10.0),
            (
                "zupt_gyro_sigma_radps",
                self.zupt_gyro_sigma_radps,
                0.0,
                1.0,
            ),
            (
                "zupt_accel_sigma_mps2",
                self.zupt_accel_sigma_mps2,
                0.0,
                10.0,
            ),
            ("zupt_max_speed_mps", self.zupt_max_speed_mps, 0.0, 10.0),
            ("zupt_sigma_mps", self.zupt_sigma_mps, 1e-4, 10.0),
            ("divergence_after_s", self.divergence_after_s, 0.1, 3600.0),
            ("divergence_nis_mean", self.divergence_nis_mean, 3.0, 1e6),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(ConfigError::key(
                    k(key),
                    format!("must be in [{lo}, {hi}], got {v}"),
                ));
            }
        }
        let (vel_model, pos_model) = default_gnss_model_sigmas(ctx);
        let mut model = [vel_model, pos_model];
        for (i, (key, v)) in [
            ("gnss_vel_model_sigma_mps", self.gnss_vel_model_sigma_mps),
            ("gnss_pos_model_sigma_m", self.gnss_pos_model_sigma_m),
        ]
        .into_iter()
        .enumerate()
        {
            if let Some(v) = v {
                if !(v.is_finite() && (0.0..=100.0).contains(&v)) {
                    return Err(ConfigError::key(k(key), "must be in [0, 100]"));
                }
                model[i] = v;
            }
        }
        let alignment = match self.alignment {
            AlignmentMode::Auto if self.alignment_s > 0.0 => ResolvedAlignment::Static,
            // In motion needs the course as the heading; a vehicle whose course is not its
            // heading (course_heading = false) starts from the given attitude instead.
            AlignmentMode::Auto if ctx.imu_replayed && self.course_heading => {
                ResolvedAlignment::InMotion
            }
            AlignmentMode::Auto | AlignmentMode::Given => ResolvedAlignment::Given,
            AlignmentMode::Static => ResolvedAlignment::Static,
            AlignmentMode::InMotion => ResolvedAlignment::InMotion,
        };
        if alignment == ResolvedAlignment::Static {
            if self.alignment_s <= 0.0 {
                return Err(ConfigError::key(
                    k("alignment_s"),
                    "alignment = \"static\" needs alignment_s > 0 (the averaging time at rest)",
                ));
            }
            // Gyrocompassing: heading error ~ east gyro bias / (omega_ie cos lat).
            let cos_lat = ctx.lat_deg.to_radians().cos().max(1e-3);
            let heading_err_rad =
                (imu.gyro.bias_sigma / (navbox_common::earth::OMEGA_IE_RADPS * cos_lat)).atan();
            if heading_err_rad > 10f64.to_radians() {
                return Err(ConfigError::key(
                    k("alignment"),
                    format!(
                        "a static coarse alignment needs a gyro that senses Earth rate: a gyro \
                         bias of {:.3} deg/h gives a heading error of {:.0} deg at latitude \
                         {:.1} deg; use alignment = \"in-motion\" (heading from the GNSS course)",
                        imu.gyro.bias_sigma / navbox_common::units::DEG_PER_H_TO_RADPS,
                        heading_err_rad.to_degrees(),
                        ctx.lat_deg
                    ),
                ));
            }
        }
        if alignment == ResolvedAlignment::InMotion && !self.course_heading {
            return Err(ConfigError::key(
                k("course_heading"),
                "alignment = \"in-motion\" takes the heading from the GNSS course: it needs \
                 course_heading = true",
            ));
        }
        Ok(ResolvedIntegration {
            ekf,
            initial_sigmas,
            lever_arm_body_m: self.lever_arm_body_m,
            delay_compensation: self.delay_compensation,
            history_s: self.history_s,
            pos_loop_q_m2ps,
            position_updates: self.position_updates,
            position_fusion: self.position_fusion,
            outage_after_s: self.outage_after_s,
            pos_loop_reset_after_s: self.pos_loop_reset_after_s,
            alignment_s: self.alignment_s,
            aiding_settle_s: self.aiding_settle_s,
            aiding_max_outage_s: self.aiding_max_outage_s,
            alignment,
            align_speed_mps: self.align_speed_mps,
            course_heading: self.course_heading,
            zupt: self.zupt,
            zupt_window_s: self.zupt_window_s,
            zupt_gyro_sigma_radps: self.zupt_gyro_sigma_radps,
            zupt_accel_sigma_mps2: self.zupt_accel_sigma_mps2,
            zupt_max_speed_mps: self.zupt_max_speed_mps,
            zupt_sigma_mps: self.zupt_sigma_mps,
            recovery: self.recovery,
            divergence_after_s: self.divergence_after_s,
            divergence_nis_mean: self.divergence_nis_mean,
            gnss_vel_model_sigma_mps: model[0],
            gnss_pos_model_sigma_m: model[1],
            adaptive_model_noise: self.adaptive_model_noise.unwrap_or(replayed_mems),
        })
    }
}

/// Velocity process noise estimated from the GNSS velocity innovations by covariance
/// matching (Mehra 1972; Mohamed and Schwarz 1999 for INS/GNSS): a real sensor's model
/// errors (vibration rectification, g-sensitivity, scale nonlinearity in turns) are not the
/// 27 states' and come in bursts, so a fixed `n_DF` is too small in a car's turns and too
/// large everywhere else. With the right model the innovation `nu` of a GNSS velocity
/// has `E[nu^T nu] = tr S`, `S = H P H^T + R`; the excess per axis over the span `T` since
/// the last fused velocity is velocity noise the propagation lacked, `(nu^T nu - tr S) / 3T`
/// (m/s)^2/s. Each sample clipped to +-[`ADAPTIVE_NOISE_MAX_MPS_PER_SQRT_S`]^2 (one wild fix
/// moves the mean by little), their exponential mean (time constant
/// [`ADAPTIVE_NOISE_TIME_CONSTANT_S`]; negative samples count, so healthy epochs pull it
/// back down), floored at 0, is added to the propagation. Rejected velocities
/// count: they are where the evidence is. A filter that has diverged (innovations of metres
/// per second) outgrows the cap and is still caught by the divergence detector; a
/// persistent GNSS velocity fault raises the noise no faster than the detector's
/// `divergence_after_s` would take the fix anyway. Returns from a coast
/// ([`CoastReturn`]) are not samples: the coast has its own judgement.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AdaptiveVelocityNoise {
    /// Exponential mean of the clipped excess, (m/s)^2/s (within +-cap; may be negative).
    mean_m2ps3: f64,
    samples: u64,
    sum_sigma: f64,
    max_sigma: f64,
}

/// Time constant of [`AdaptiveVelocityNoise`]'s mean, s: a car's turn or a hand's swing
/// lasts seconds; the detector's `divergence_after_s` is 3.
pub const ADAPTIVE_NOISE_TIME_CONSTANT_S: f64 = 5.0;
/// The adaptive velocity process noise at most, m/s per sqrt(s): 10 times what the worst
/// real recording here needed (drive_0708: ~0.2 fixed to take every healthy velocity).
pub const ADAPTIVE_NOISE_MAX_MPS_PER_SQRT_S: f64 = 0.5;
/// The span since the last fused velocity a sample divides by, at most, s.
const ADAPTIVE_NOISE_MAX_SPAN_S: f64 = 3.0;

impl AdaptiveVelocityNoise {
    /// Adds the innovation `nu` (m/s) with its covariance `s` over `span_s` since the last
    /// fused velocity, weighted by `dt_s` since the last velocity tried; returns the noise
    /// to propagate, (m/s)^2/s.
    pub fn add(&mut self, nu: &Vector3<f64>, s: &Matrix3<f64>, span_s: f64, dt_s: f64) -> f64 {
        let excess = (nu.norm_squared() - s.trace()) / 3.0;
        let span = span_s.clamp(1e-3, ADAPTIVE_NOISE_MAX_SPAN_S);
        let sample = excess / span;
        if sample.is_finite() && dt_s.is_finite() && dt_s > 0.0 {
            let alpha = (dt_s / ADAPTIVE_NOISE_TIME_CONSTANT_S).min(1.0);
            let cap = ADAPTIVE_NOISE_MAX_MPS_PER_SQRT_S.powi(2);
            // Each sample clipped to the cap: one wild fix (a multipath glitch, a bad epoch)
            // moves the mean by alpha times the cap at most; a run of them is what raises it.
            let sample = sample.clamp(-cap, cap);
            self.mean_m2ps3 += alpha * (sample - self.mean_m2ps3);
        }
        let q = self.psd_m2ps3();
        self.samples += 1;
        self.sum_sigma += q.sqrt();
        self.max_sigma = self.max_sigma.max(q.sqrt());
        q
    }

    /// The noise to propagate, (m/s)^2/s per axis.
    pub fn psd_m2ps3(&self) -> f64 {
        self.mean_m2ps3.max(0.0)
    }

    /// Largest and mean 1-sigma over the samples, m/s per sqrt(s).
    pub fn max_and_mean(&self) -> Option<(f64, f64)> {
        (self.samples > 0).then(|| (self.max_sigma, self.sum_sigma / self.samples as f64))
    }
}

/// Counters of the integration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegrationStats {
    pub vel_updates: u64,
    pub vel_rejected_chi2: u64,
    pub pos_updates: u64,
    pub pos_rejected_chi2: u64,
    /// Position-loop restarts from the GNSS fix after `pos_loop_reset_after_s` of rejections.
    pub pos_resets: u64,
    pub fused_at_validity: u64,
    pub fused_late: u64,
    /// Sum of the NIS of accepted velocity updates (mean = sum / vel_updates).
    pub vel_nis_sum: f64,
    /// Divergences detected and recovered from, by cause: a run of rejected GNSS
    /// velocities, a persistently high NIS, a storm of position-loop restarts.
    pub divergences: u64,
    pub divergence_vel_rejected: u64,
    pub divergence_nis: u64,
    pub divergence_pos_resets: u64,
    /// Attitude re-aligned from the GNSS course after a divergence (at the recovery or at
    /// the next straight window).
    pub realignments: u64,
    /// Sensor-error estimates found not credible (beyond 3 sigma) and reset at a recovery.
    pub sensor_errors_reset: u64,
    /// Scenario time of the first and the last recovery, s.
    pub first_recovery_s: Option<f64>,
    pub last_recovery_s: Option<f64>,
    /// Longest span of consecutive rejected GNSS velocities (first to last rejection), s.
    pub longest_vel_rejected_s: f64,
    /// Zero-velocity updates fused / rejected by the gate.
    pub zupt_updates: u64,
    pub zupt_rejected: u64,
    /// When the filter started (first fix, or the in-motion alignment), s.
    pub started_s: Option<f64>,
    /// Returns from a coast where the first two GNSS velocities agreed with each other and
    /// not with the INS, and the velocity covariance was inflated to take them (see
    /// [`CoastReanchor`]); the largest inflation factor of the variance.
    #[serde(default)]
    pub coast_reanchors: u64,
    #[serde(default)]
    pub coast_reanchor_max_inflation: f64,
    /// Scenario time of the last one, s.
    #[serde(default)]
    pub last_coast_reanchor_s: Option<f64>,
    /// The filter started from the gyro bias read at rest before it (see
    /// [`crate::alignment::RestRates`]): the time at rest, s, and the bias's 1-sigma, rad/s.
    #[serde(default)]
    pub rest_gyro_bias_time_s: Option<f64>,
    #[serde(default)]
    pub rest_gyro_bias_sigma_radps: Option<f64>,
    /// The adaptive velocity process noise ([`AdaptiveVelocityNoise`]): its largest value
    /// and its mean over the velocity updates, m/s per sqrt(s) (None: off).
    #[serde(default)]
    pub adaptive_vel_noise_max_mps_per_sqrt_s: Option<f64>,
    #[serde(default)]
    pub adaptive_vel_noise_mean_mps_per_sqrt_s: Option<f64>,
}

/// Why the filter was judged diverged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DivergenceCause {
    /// Every GNSS velocity rejected for `divergence_after_s`.
    VelocityRejected,
    /// The mean NIS of the GNSS velocities above `divergence_nis_mean`.
    HighNis,
    /// Two position-loop restarts within three `pos_loop_reset_after_s`.
    PositionRestarts,
    /// After a recovery without a straight window, the attitude disagreed with the GNSS
    /// course at the next one.
    HeadingMismatch,
}

/// One recovery: when, why, and what was re-initialised.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoveryEvent {
    /// Epoch of the GNSS fix it re-initialised from, scenario time, s.
    pub t_s: f64,
    pub cause: DivergenceCause,
    /// The attitude was re-aligned from the GNSS course (else: kept, its covariance
    /// inflated, re-alignment pending).
    pub realigned: bool,
    /// Sensor-error elements reset (not credible).
    pub sensor_errors_reset: u32,
    /// The evidence it acted on, as the detector saw it at that epoch.
    #[serde(default)]
    pub evidence: RecoveryEvidence,
}

/// What a divergence detector had seen when it fired: a diverged filter shows a run of
/// rejections and a high mean NIS together; a mis-modelled measurement noise shows isolated
/// rejections with a mean NIS near its 3.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoveryEvidence {
    /// GNSS velocities rejected in a row, and for how long, s.
    pub velocity_rejected_run: u32,
    pub velocity_rejected_for_s: f64,
    /// The NIS of the last GNSS velocity (3 dof) and its 10-s mean (each capped at 100).
    pub last_velocity_nis: f64,
    pub velocity_nis_mean: f64,
    /// Position-loop restarts so far.
    pub position_restarts: u64,
}

/// The return from a coast (for more than `outage_after_s` no fused GNSS velocity, nor an
/// epoch whose range rates observe the whole velocity, see [`RangeRateGeometry`]): the
/// INS drifted over it by what its model says, or by more. A real MEMS drifts by more (its
/// bias instability and scale errors in a walker's turns are not white), so its velocity
/// covariance is optimistic when the fixes come back: on the RINEX walk the five velocities
/// after a 14-s coast had NIS 99-146 and were all rejected, until the divergence detector
/// "recovered" a filter that was only off by its drift.
///
/// What tells a drifted INS from a bad fix: two fixes in a row that agree with each other
/// (their innovations differ by no more than their own noise allows, the same chi-square
/// gate) and not with the INS. Then the INS is what is wrong, by about the innovation, and
/// the velocity covariance (its block in `P`, as noise the model lacks: its covariances
/// with the attitude and the sensor errors kept, see [`Ekf::inflate_velocity_covariance`])
/// is scaled by the least factor that brings the innovation's NIS to its expected value
/// (3), and the second fix is fused. A
/// single fix that disagrees, or two that disagree with each other, are rejected as before;
/// a filter that really diverged goes on failing the gate afterwards, and the divergence
/// detector still acts on that. Off with `nav.integration.recovery = false`.
#[derive(Debug, Clone, Copy)]
struct CoastReturn {
    /// The first velocity after the coast, ns.
    returned_ns: u64,
    /// The first fix's innovation, its covariance, and its NIS held out of the NIS average
    /// (with the weight it would have had) until the second says what it was.
    first: Option<HeldFix>,
}

#[derive(Debug, Clone, Copy)]
struct HeldFix {
    nu: Vector3<f64>,
    r_v: Matrix3<f64>,
    nis: f64,
    alpha: f64,
}

/// One re-anchoring, as logged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoastReanchor {
    pub t_s: f64,
    /// NIS of the two fixes before the inflation, and of the second after it.
    pub first_nis: f64,
    pub second_nis: f64,
    pub fused_nis: f64,
    /// The velocity variance's scale factor.
    pub inflation: f64,
}

/// The second fix must come this soon after the first velocity of the return, ns.
const COAST_RETURN_WINDOW_NS: u64 = 3_000_000_000;
/// The NIS a re-anchored fix is brought to (its expected value, 3 dof).
const COAST_REANCHOR_NIS: f64 = 3.0;
/// The most the velocity variance is scaled by (beyond: not a drift, left to the detector).
const COAST_REANCHOR_MAX_INFLATION: f64 = 1e6;

/// The largest velocity-and-drift DOP at which an epoch's fused range rates count as
/// observing the velocity (see [`RangeRateGeometry`]). 10, as a common GDOP mask (the same
/// `G` as a fix's position-and-bias DOP, the same value): four satellites spread over the
/// sky give 3-5 (the RINEX walk's 4-satellite fixes: PDOP 4.7 on average), four within a
/// few degrees of each other (one line of sight seen four times) tens to infinity.
const MAX_RANGE_RATE_DOP: f64 = 10.0;

/// The line-of-sight geometry of one epoch's fused range rates: the normal matrix
/// `N = G^T G` of the rows `[-u^T, 1]` (each range rate's partials on the velocity and the
/// receiver clock drift, `u` the unit line of sight). The velocity counts as observed at
/// the epoch (it ends the coast of [`CoastReturn`], as a fused PVT velocity does) only when
/// the range rates span all four unknowns: at least 4 of them and a velocity-and-drift DOP
/// `sqrt(trace(N^-1))` of at most [`MAX_RANGE_RATE_DOP`]. With fewer, or a degenerate
/// geometry (collinear or nearly), some combination of the velocity and the drift is left
/// unobserved, and the clock drift (a random walk of 0.6 m/s/sqrt(s), see
/// [`crate::measurement_update`]) is no constraint: the INS drifts on in that direction as
/// in a coast, and the coast runs on. On the RINEX walk with `nav.gnss_update = "auto"`
/// (range rates only at the epochs without a fix, so never 4 of them) the first fixes after
/// 2-3 s of 3 range rates had NIS 20-50; after the 2-satellite window (1 range rate an
/// epoch), 500.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RangeRateGeometry {
    normal: Matrix4<f64>,
    n: u32,
}

impl RangeRateGeometry {
    fn new() -> Self {
        RangeRateGeometry {
            normal: Matrix4::zeros(),
            n: 0,
        }
    }

    /// One fused range rate along the unit line of sight `u` (receiver to satellite).
    fn add(&mut self, u: &Vector3<f64>) {
        let g = Vector4::new(-u.x, -u.y, -u.z, 1.0);
        self.normal += g * g.transpose();
        self.n += 1;
    }

    /// The velocity-and-drift DOP, or None with fewer than 4 range rates or a singular
    /// geometry.
    fn dop(&self) -> Option<f64> {
        if self.n < 4 {
            return None;
        }
        let q = Cholesky::new(self.normal)?.inverse();
        let d = q.trace();
        (d.is_finite() && d > 0.0).then(|| d.sqrt())
    }

    /// The epoch's range rates observe the whole velocity (and the drift).
    fn observes_velocity(&self) -> bool {
        self.dop().is_some_and(|d| d <= MAX_RANGE_RATE_DOP)
    }
}

/// The least `lambda >= 1` with `nu^T (lambda P + R)^-1 nu <= target` (bisection in
/// `ln lambda`; the NIS falls monotonically with `lambda`), or None beyond `max`.
fn covariance_inflation(
    nu: &Vector3<f64>,
    p: &Matrix3<f64>,
    r: &Matrix3<f64>,
    target: f64,
    max: f64,
) -> Option<f64> {
    let nis =
        |lambda: f64| Cholesky::new(p * lambda + r).map_or(f64::INFINITY, |c| nu.dot(&c.solve(nu)));
    if nis(1.0) <= target {
        return Some(1.0);
    }
    // NaN (a singular S) fails too.
    if nis(max).is_nan() || nis(max) > target {
        return None;
    }
    let (mut lo, mut hi) = (0.0f64, max.ln());
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if nis(mid.exp()) <= target {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(hi.exp())
}

/// At most this many recovery events are kept (the counters are exact).
pub const MAX_RECOVERY_EVENTS: usize = 256;
/// Attitude covariance inflation at a recovery without a re-alignment: level, heading
/// 1-sigma floors, rad.
const RECOVERY_LEVEL_SIGMA_RAD: f64 = 0.034_906_585_039_886_59; // 2 deg
const RECOVERY_HEADING_SIGMA_RAD: f64 = 0.174_532_925_199_432_95; // 10 deg
/// Time constant of the NIS average, s.
const NIS_TIME_CONSTANT_S: f64 = 10.0;
/// The most time one velocity update stands for in the NIS average, s. Weighted by its whole
/// interval, the first update after a 13-s outage replaced the average: on the RINEX walk
/// one large NIS after coasting (101, the MEMS's drift) was a "divergence".
const NIS_MAX_WEIGHT_S: f64 = 1.0;
/// A sensor-error estimate beyond this many initial sigmas is not credible.
const CREDIBLE_SIGMAS: f64 = 3.0;

#[derive(Clone)]
struct Snapshot {
    t_ns: u64,
    ekf: Ekf,
    pos_cov: Matrix3<f64>,
    pos_vel_cov: Matrix3<f64>,
    pos_rejected_since_ns: Option<u64>,
    omega_eb_body: Vector3<f64>,
    clock: Option<ClockStates>,
}

#[derive(Clone, Copy)]
struct ImuRecord {
    t_ns: u64,
    inc: ImuIncrement,
    /// Standstill detected at this sample (a zero-velocity update on the grid).
    zupt: Zupt,
    /// The state after this sample (used to start the filter at a PVT's epoch).
    state_after: NavState,
}

enum Phase {
    /// Static coarse alignment: averaging the increments at rest until `until_ns`.
    Aligning {
        sum_dtheta: Vector3<f64>,
        sum_dv: Vector3<f64>,
        until_ns: u64,
    },
    /// Before the first valid PVT: the strapdown alone.
    Waiting(Strapdown),
    Running(Box<Ekf>),
}

/// The integrated navigation block.
pub struct IntegratedNav {
    cfg: ResolvedIntegration,
    phase: Phase,
    pos_cov: Matrix3<f64>,
    /// Cross-covariance of the position-loop error with the EKF's velocity error,
    /// `E[dx dv^T]`: a velocity error integrates coherently into position (`T^2` growth over
    /// an outage), which `P_vv dt^2` per step alone would miss by the factor `T / dt`.
    pos_vel_cov: Matrix3<f64>,
    /// Epoch of the first of the current run of rejected position fixes.
    pos_rejected_since_ns: Option<u64>,
    /// Last compensated body rate relative to the Earth, rad/s (for the lever-arm velocity).
    omega_eb_body: Vector3<f64>,
    /// The snapshots of the history, oldest first: a ring (each holds a whole filter, tens
    /// of kilobytes; a `Vec` shifted them all at every drop of the oldest, 30 % of the
    /// closed loop's instructions).
    snapshots: VecDeque<Snapshot>,
    /// The most snapshots held.
    snapshots_max: usize,
    imu_ring: Vec<ImuRecord>,
    imu_head: usize,
    imu_len: usize,
    last_t_ns: u64,
    last_valid_gnss_ns: Option<u64>,
    /// Snapshot period (one covariance block), ns.
    snap_period_ns: u64,
    initial: NavState,
    strapdown_cfg: StrapdownConfig,
    /// End of the alignment (PVTs before it are not used to start the filter).
    aligned_at_ns: u64,
    /// When the filter started running (or last recovered), ns.
    running_since_ns: Option<u64>,
    /// Least velocity sigma the filter starts with, m/s (0: the fix's own; see
    /// [`IntegratedNav::confirm_first_fix`]).
    start_vel_sigma_floor_mps: f64,
    /// Re-initialisation: start only on a fix the INS confirms; the previous candidate.
    confirm_first_fix: bool,
    candidate: Option<StartCandidate>,
    /// Fixes not taken to start the filter because the INS did not confirm them.
    pub start_fixes_unconfirmed: u64,
    pub stats: IntegrationStats,
    /// Standstill detector on the raw IMU.
    quiet: QuietDetector,
    /// The gyro rates at the standstills before the filter starts.
    rest: RestRates,
    /// Latest valid GNSS epoch and horizontal speed.
    last_gnss_speed: Option<(u64, f64)>,
    /// Start of the current alignment window: epoch, velocity and position (ECEF).
    anchor: Option<(u64, Vector3<f64>, Vector3<f64>)>,
    /// The latest valid fixes (epoch, velocity ECEF), oldest first from `fixes_head`: the
    /// epochs of a vector-matching alignment window (fixed ring, no allocation).
    fixes: [(u64, Vector3<f64>); MAX_MATCH_EPOCHS],
    fixes_head: usize,
    fixes_len: usize,
    /// Divergence detector: first epoch and count of the current run of rejected GNSS
    /// velocities; NIS average; last position-loop restart.
    vel_rejected_since_ns: Option<u64>,
    vel_rejected_run: u32,
    nis_mean: f64,
    /// Velocity process noise from the innovations (`adaptive_model_noise`), and the epoch
    /// of the last fused GNSS velocity (its span).
    adaptive: AdaptiveVelocityNoise,
    last_vel_accepted_ns: Option<u64>,
    /// The NIS of the last GNSS velocity update tried.
    last_vel_nis: f64,
    last_fused_ns: Option<u64>,
    last_pos_reset_ns: Option<u64>,
    realign_pending: bool,
    /// Predicting again recorded samples (no counting).
    replaying: bool,
    /// Leave the covariance work of a sample (propagation, snapshot) to
    /// [`IntegratedNav::complete_prediction`], so the state is out first (see
    /// [`IntegratedNav::set_deferred_covariance`]).
    defer_covariance: bool,
    /// A snapshot due on the grid at this sample, deferred.
    snapshot_due: Option<u64>,
    last_recovery_ns: Option<u64>,
    events: Vec<RecoveryEvent>,
    /// The return from a coast being judged (see [`CoastReturn`]).
    coast: Option<CoastReturn>,
    /// The last epoch whose fused range rates observed the whole velocity and clock drift
    /// ([`RangeRateGeometry::observes_velocity`], measurement-level update), ns.
    last_velocity_observed_ns: Option<u64>,
    /// The last re-anchoring (see [`CoastReturn`]).
    pub last_coast_reanchor: Option<CoastReanchor>,
    /// `nav.gnss_update` (see [`crate::measurement_update`]).
    gnss_update: GnssUpdate,
    /// The receiver clock states of the measurement-level update (None: not started, or
    /// the PVT-level update).
    clock: Option<ClockStates>,
    pub meas_stats: MeasurementStats,
}

/// A velocity update of the EKF with the position loop's cross-covariance carried along
/// (the velocity rows of the gain: `K_v = P_vv S^-1`, so `P_xv <- P_xv (I - K_v)^T`).
fn velocity_update(
    ekf: &mut Ekf,
    pos_vel_cov: &mut Matrix3<f64>,
    v_meas: &Vector3<f64>,
    r_v: &Matrix3<f64>,
    gate: f64,
) -> UpdateOutcome {
    let pvv_prior = ekf.velocity_covariance();
    let out = ekf.update_velocity_gated(v_meas, r_v, gate);
    if out.accepted()
        && let Some(s_inv) = (pvv_prior + (r_v + r_v.transpose()) * 0.5).try_inverse()
    {
        let k_v = pvv_prior * s_inv;
        *pos_vel_cov *= (Matrix3::identity() - k_v).transpose();
    }
    out
}

/// The return from a coast ([`CoastReturn`]): if the second rejected fix `second` agrees
/// with the first (`first`) within their noise (`gate`), inflate the velocity covariance by
/// the least factor that brings the second's NIS to [`COAST_REANCHOR_NIS`] and fuse it
/// (gated as usual). Returns the update and the factor, or None (nothing changed).
fn coast_reanchor(
    ekf: &mut Ekf,
    pos_vel_cov: &mut Matrix3<f64>,
    first: &HeldFix,
    second: &HeldFix,
    v_meas: &Vector3<f64>,
    gate: f64,
) -> Option<(UpdateOutcome, f64)> {
    let d = second.nu - first.nu;
    let c_d = first.r_v + second.r_v;
    let c_d = (c_d + c_d.transpose()) * 0.5;
    let agree = Cholesky::new(c_d).is_some_and(|c| d.dot(&c.solve(&d)) <= gate);
    if !agree {
        return None;
    }
    let pvv = ekf.velocity_covariance();
    let r = (second.r_v + second.r_v.transpose()) * 0.5;
    let lambda = covariance_inflation(
        &second.nu,
        &pvv,
        &r,
        COAST_REANCHOR_NIS,
        COAST_REANCHOR_MAX_INFLATION,
    )?;
    // The velocity block only (see [`Ekf::inflate_velocity_covariance`]); the position
    // loop's cross-covariance `P_xv` kept likewise.
    ekf.inflate_velocity_covariance(lambda);
    let out = velocity_update(ekf, pos_vel_cov, v_meas, &second.r_v, gate);
    Some((out, lambda))
}

/// A zero-velocity update at a sample: none, gated by the chi-square test (GNSS fresh: the
/// test catches the detector's lag when the vehicle creeps off), or not gated (no GNSS: a
/// filter that drifted in the outage is what the stop must correct).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Zupt {
    None,
    Gated,
    Ungated,
}

/// The IMU history covers at least this (an in-motion alignment window and the delay), s.
const ALIGN_HISTORY_S: f64 = 2.0;
/// A PVT epoch between IMU samples is moved to the sample before it, at most this
/// earlier, ns (50 ms: a 20-Hz IMU; any longer and the INS's own motion over the interval
/// matters more than the shift).
const MAX_SNAP_NS: u64 = 50_000_000;
/// The window of a vector-matching alignment in turns, ns (1.9 s: inside the
/// [`ALIGN_HISTORY_S`] of IMU history, 8 fixes at 4 Hz).
const MATCH_WINDOW_NS: u64 = 1_900_000_000;

/// A fix a re-initialisation may start on, waiting for the next one to confirm it.
#[derive(Debug, Clone, Copy)]
struct StartCandidate {
    epoch_ns: u64,
    gnss_vel_ecef_mps: Vector3<f64>,
    gnss_vel_cov_ecef_m2ps2: Matrix3<f64>,
    /// The strapdown's velocity at the epoch.
    ins_vel_ecef_mps: Vector3<f64>,
}

/// Chi-square bound (3 degrees of freedom, 99.9 %) of the start-fix confirmation.
const CONFIRM_CHI2: f64 = 16.27;
/// Velocity noise added to each fix's own in the confirmation, m/s: receivers under-report
/// their velocity noise when their loops run unaided (seen: 0.07 m/s reported, 0.1-0.2 m/s
/// real).
const CONFIRM_VEL_FLOOR_MPS: f64 = 0.1;

fn lever(cfg: &ResolvedIntegration) -> Vector3<f64> {
    Vector3::from(cfg.lever_arm_body_m)
}

impl IntegratedNav {
    /// `imu_rate_hz`: the IMU's sample rate (`imu.rate_hz`), for the history buffer and the
    /// snapshot grid (every `covariance_every_n` sample periods, the periods as the IMU
    /// front-end stamps them: `round(1e9 / rate)` ns).
    pub fn new(
        cfg: &ResolvedIntegration,
        initial: NavState,
        strapdown: StrapdownConfig,
        imu_rate_hz: f64,
    ) -> Self {
        let n_snap = ((cfg.history_s * imu_rate_hz).ceil() as usize).max(1) + 2;
        let n_snap = n_snap / cfg.ekf.covariance_every_n.max(1) as usize + 2;
        // The IMU history also holds an alignment window (up to ~1.5 s between two fixes).
        let n_imu = ((cfg.history_s.max(ALIGN_HISTORY_S) * imu_rate_hz).ceil() as usize).max(1) + 2;
        let imu_period_ns = ((1e9 / imu_rate_hz).round() as u64).max(1);
        IntegratedNav {
            cfg: *cfg,
            phase: if cfg.alignment == ResolvedAlignment::Static {
                Phase::Aligning {
                    sum_dtheta: Vector3::zeros(),
                    sum_dv: Vector3::zeros(),
                    until_ns: (cfg.alignment_s * 1e9).round() as u64,
                }
            } else {
                Phase::Waiting(Strapdown::new(initial, strapdown))
            },
            pos_cov: Matrix3::zeros(),
            pos_vel_cov: Matrix3::zeros(),
            pos_rejected_since_ns: None,
            omega_eb_body: Vector3::zeros(),
            snapshots: VecDeque::with_capacity(n_snap),
            snapshots_max: n_snap,
            imu_ring: vec![
                ImuRecord {
                    t_ns: 0,
                    inc: ImuIncrement {
                        delta_angle_body_rad: Vector3::zeros(),
                        delta_velocity_body_mps: Vector3::zeros(),
                        dt_s: 0.0
                    },
                    zupt: Zupt::None,
                    state_after: initial,
                };
                n_imu
            ],
            imu_head: 0,
            imu_len: 0,
            last_t_ns: 0,
            last_valid_gnss_ns: None,
            snap_period_ns: cfg.ekf.covariance_every_n.max(1) as u64 * imu_period_ns,
            initial,
            strapdown_cfg: strapdown,
            aligned_at_ns: if cfg.alignment == ResolvedAlignment::Static {
                (cfg.alignment_s * 1e9).round() as u64
            } else {
                0
            },
            running_since_ns: None,
            start_vel_sigma_floor_mps: 0.0,
            confirm_first_fix: false,
            candidate: None,
            start_fixes_unconfirmed: 0,
            stats: IntegrationStats::default(),
            quiet: QuietDetector::new((cfg.zupt_window_s * imu_rate_hz).round() as usize),
            rest: RestRates::default(),
            last_gnss_speed: None,
            anchor: None,
            fixes: [(0, Vector3::zeros()); MAX_MATCH_EPOCHS],
            fixes_head: 0,
            fixes_len: 0,
            vel_rejected_since_ns: None,
            vel_rejected_run: 0,
            last_vel_nis: 0.0,
            nis_mean: 3.0,
            adaptive: AdaptiveVelocityNoise::default(),
            last_vel_accepted_ns: None,
            last_fused_ns: None,
            last_pos_reset_ns: None,
            realign_pending: false,
            replaying: false,
            defer_covariance: false,
            snapshot_due: None,
            last_recovery_ns: None,
            events: Vec::new(),
            coast: None,
            last_velocity_observed_ns: None,
            last_coast_reanchor: None,
            gnss_update: GnssUpdate::Pvt,
            clock: None,
            meas_stats: MeasurementStats::default(),
        }
    }

    /// Defer each sample's covariance work (the propagation every `covariance_every_n`
    /// samples and the grid snapshot) until [`IntegratedNav::complete_prediction`], which the
    /// nav computer's service calls once the step's aiding is published: the aiding is made
    /// of the state alone, and the propagation (tens of microseconds of 27x27 products)
    /// is then off the aiding path's latency. Anything that needs the covariance
    /// (a GNSS update, the next sample) completes it first, so the filter's numbers do not
    /// change; only a reader of the attitude covariance between the two sees it one
    /// propagation old.
    pub fn set_deferred_covariance(&mut self, on: bool) {
        self.defer_covariance = on;
    }

    /// Do the deferred covariance work of the last sample (see
    /// [`IntegratedNav::set_deferred_covariance`]); nothing if none is pending.
    pub fn complete_prediction(&mut self) {
        let Phase::Running(e) = &mut self.phase else {
            self.snapshot_due = None;
            return;
        };
        e.propagate_if_due();
        if let Some(t) = self.snapshot_due.take() {
            e.propagate_covariance();
            self.push_snapshot(t);
        }
    }

    /// A re-initialisation (a restart into a running system): the filter starts only on a
    /// fix the INS confirms, and with at least `vel_sigma_mps` of velocity uncertainty.
    /// The receiver the fixes come from is itself in a transition then (its aided loops
    /// lost their aiding when the nav computer went, and widened), which shows as fixes a
    /// few m/s off with their usual small covariance; started on one, the filter would
    /// reject every later, good fix. Confirmed: the velocity change between two
    /// consecutive fixes matches the strapdown's over the same epochs (chi-square, 3 dof,
    /// 99.9 %), which a transient does not. A start at scenario time 0 is unchanged.
    pub fn confirm_first_fix(&mut self, vel_sigma_mps: f64) {
        self.confirm_first_fix = true;
        self.start_vel_sigma_floor_mps = vel_sigma_mps;
    }

    /// Re-initialisation: is the fix of epoch `e` (INS state `st` there) confirmed by the
    /// previous one? Keeps it as the next candidate either way.
    fn confirmed(&mut self, e: u64, p: &GnssPvt, st: &NavState) -> bool {
        let v_g = Vector3::from(p.vel_ecef_mps);
        let r_v = Matrix3::from_row_slice(&p.vel_cov_ecef_m2ps2);
        let prev = self.candidate.replace(StartCandidate {
            epoch_ns: e,
            gnss_vel_ecef_mps: v_g,
            gnss_vel_cov_ecef_m2ps2: r_v,
            ins_vel_ecef_mps: st.vel_ecef_mps,
        });
        let ok = prev.is_some_and(|c1| {
            let d = (v_g - c1.gnss_vel_ecef_mps) - (st.vel_ecef_mps - c1.ins_vel_ecef_mps);
            let floor = 2.0 * CONFIRM_VEL_FLOOR_MPS * CONFIRM_VEL_FLOOR_MPS;
            let s = r_v + c1.gnss_vel_cov_ecef_m2ps2 + Matrix3::identity() * floor;
            e > c1.epoch_ns
                && Cholesky::new((s + s.transpose()) * 0.5)
                    .is_some_and(|c| d.dot(&c.solve(&d)) < CONFIRM_CHI2)
        });
        if !ok {
            self.start_fixes_unconfirmed += 1;
        }
        ok
    }

    pub fn state(&self) -> &NavState {
        match &self.phase {
            Phase::Aligning { .. } => &self.initial,
            Phase::Waiting(s) => s.state(),
            Phase::Running(e) => e.state(),
        }
    }

    pub fn ekf(&self) -> Option<&Ekf> {
        match &self.phase {
            Phase::Running(e) => Some(e),
            Phase::Waiting(_) | Phase::Aligning { .. } => None,
        }
    }

    /// The position's covariance, m^2 ECEF: the loop's, or the EKF's position states'.
    pub fn position_covariance(&self) -> Matrix3<f64> {
        match &self.phase {
            Phase::Running(e) => e.position_state_covariance().unwrap_or(self.pos_cov),
            Phase::Waiting(_) | Phase::Aligning { .. } => self.pos_cov,
        }
    }

    pub fn running(&self) -> bool {
        matches!(self.phase, Phase::Running(_))
    }

    /// The aiding is good enough for the receiver's aided loops: running for
    /// `aiding_settle_s`, and not more than `aiding_max_outage_s` without a valid PVT.
    pub fn aiding_ready(&self) -> bool {
        let ns = |s: f64| (s * 1e9) as u64;
        self.running()
            && self
                .running_since_ns
                .is_some_and(|t0| self.last_t_ns >= t0 + ns(self.cfg.aiding_settle_s))
            && self
                .last_valid_gnss_ns
                .is_some_and(|t| self.last_t_ns <= t + ns(self.cfg.aiding_max_outage_s))
    }

    /// In outage: running, and no valid PVT for `outage_after_s`.
    pub fn in_outage(&self) -> bool {
        self.running()
            && self
                .last_valid_gnss_ns
                .is_none_or(|t| self.last_t_ns > t + (self.cfg.outage_after_s * 1e9) as u64)
    }

    pub fn acceleration_ecef_mps2(&self) -> Vector3<f64> {
        match &self.phase {
            Phase::Aligning { .. } => Vector3::zeros(),
            Phase::Waiting(s) => s.acceleration_ecef_mps2(),
            Phase::Running(e) => e.acceleration_ecef_mps2(),
        }
    }

    /// Antenna position and velocity (ECEF) from the IMU state.
    pub fn antenna_kinematics(&self) -> (Vector3<f64>, Vector3<f64>) {
        let s = self.state();
        let l = lever(&self.cfg);
        let c = s.q_body_to_ecef;
        (
            s.pos_ecef_m + c * l,
            s.vel_ecef_mps + c * self.omega_eb_body.cross(&l),
        )
    }

    fn step(&mut self, t_ns: u64, inc: &ImuIncrement, zupt: Zupt) {
        // A replay after a rollback predicts many samples at once: nothing to defer for.
        self.complete_prediction();
        let defer = self.defer_covariance && !self.replaying;
        let omega_e_body = |q: &nalgebra::UnitQuaternion<f64>| q.inverse() * omega_ie_ecef();
        // The covariance grid is set by time: this sample is the first at or after a grid
        // time `n * snap_period_ns` (at a nominal rate that divides the grid, as 1000 Hz
        // does, exactly the samples with `t % period == 0`).
        let p = self.snap_period_ns;
        let on_grid =
            t_ns / p > self.last_t_ns / p || t_ns.is_multiple_of(p) && self.last_t_ns == 0;
        match &mut self.phase {
            Phase::Aligning {
                sum_dtheta,
                sum_dv,
                until_ns,
            } => {
                *sum_dtheta += inc.delta_angle_body_rad;
                *sum_dv += inc.delta_velocity_body_mps;
                if t_ns >= *until_ns {
                    let q = coarse_alignment(&self.initial.pos_ecef_m, sum_dtheta, sum_dv);
                    let st = NavState {
                        pos_ecef_m: self.initial.pos_ecef_m,
                        vel_ecef_mps: Vector3::zeros(),
                        q_body_to_ecef: q,
                    };
                    self.phase = Phase::Waiting(Strapdown::new(st, self.strapdown_cfg));
                    self.aligned_at_ns = t_ns;
                }
            }
            Phase::Waiting(s) => {
                s.predict(inc, GravityHeight::Ins);
                if inc.dt_s > 0.0 {
                    self.omega_eb_body = inc.delta_angle_body_rad / inc.dt_s
                        - omega_e_body(&s.state().q_body_to_ecef);
                }
            }
            Phase::Running(e) => {
                let c = e.compensate(inc);
                if defer {
                    e.predict_deferred(inc, GravityHeight::Ins);
                } else {
                    e.predict(inc, GravityHeight::Ins);
                }
                if inc.dt_s > 0.0 {
                    self.omega_eb_body =
                        c.delta_angle_body_rad / inc.dt_s - omega_e_body(&e.state().q_body_to_ecef);
                }
                // Position loop: dx' = dx + dv dt, with the X-V cross-covariance (the
                // EKF propagates its own position states).
                let dt = inc.dt_s;
                if !e.has_position_states() {
                    let pvv = e.velocity_covariance();
                    let pxv = self.pos_vel_cov;
                    self.pos_cov += (pxv + pxv.transpose()) * dt
                        + pvv * (dt * dt)
                        + Matrix3::identity() * (self.cfg.pos_loop_q_m2ps * dt);
                    self.pos_vel_cov += pvv * dt;
                }
                if let Some(c) = self.clock.as_mut() {
                    c.propagate(dt);
                }
                if zupt != Zupt::None && on_grid {
                    // Zero-velocity update on the covariance grid (10 Hz at 100 Hz / 10).
                    let r = Matrix3::identity() * self.cfg.zupt_sigma_mps.powi(2);
                    let gate = if zupt == Zupt::Gated {
                        self.cfg.ekf.nis_threshold
                    } else {
                        f64::INFINITY
                    };
                    let out =
                        velocity_update(e, &mut self.pos_vel_cov, &Vector3::zeros(), &r, gate);
                    if !self.replaying {
                        if out.accepted() {
                            self.stats.zupt_updates += 1;
                        } else {
                            self.stats.zupt_rejected += 1;
                        }
                    }
                }
                if self.cfg.delay_compensation && on_grid {
                    // A clean snapshot on the grid: a PVT rolls back to the latest one at or
                    // before its epoch.
                    if defer {
                        self.snapshot_due = Some(t_ns);
                    } else {
                        e.propagate_covariance();
                        self.push_snapshot(t_ns);
                    }
                }
            }
        }
        self.last_t_ns = t_ns;
    }

    fn push_snapshot(&mut self, t_ns: u64) {
        let Phase::Running(e) = &self.phase else {
            return;
        };
        let keep_ns = (self.cfg.history_s * 1e9) as u64;
        // Drop snapshots older than the history (oldest first), then append (reusing slots).
        let oldest_ok = t_ns.saturating_sub(keep_ns);
        let drop_n = self
            .snapshots
            .iter()
            .take_while(|s| s.t_ns < oldest_ok)
            .count();
        if drop_n > 0 {
            self.snapshots.drain(..drop_n);
        }
        if self.snapshots.len() >= self.snapshots_max {
            self.snapshots.pop_front();
        }
        self.snapshots.push_back(Snapshot {
            t_ns,
            ekf: (**e).clone(),
            pos_cov: self.pos_cov,
            pos_vel_cov: self.pos_vel_cov,
            pos_rejected_since_ns: self.pos_rejected_since_ns,
            omega_eb_body: self.omega_eb_body,
            clock: self.clock,
        });
    }

    /// One IMU sample (raw increments, already validated), time of validity `t_ns`.
    pub fn on_imu(&mut self, t_ns: u64, inc: &ImuIncrement) {
        let zupt = self.standstill(t_ns, inc);
        self.step(t_ns, inc, zupt);
        let n = self.imu_ring.len();
        self.imu_ring[self.imu_head] = ImuRecord {
            t_ns,
            inc: *inc,
            zupt,
            state_after: *self.state(),
        };
        self.imu_head = (self.imu_head + 1) % n;
        self.imu_len = (self.imu_len + 1).min(n);
    }

    /// The recorded state at time `t` (the initial state for t = 0), if still in the history.
    fn state_at(&self, t: u64) -> Option<NavState> {
        if t == 0 {
            return Some(self.initial);
        }
        let n = self.imu_ring.len();
        (0..self.imu_len)
            .map(|k| self.imu_ring[(self.imu_head + n - 1 - k) % n])
            .find(|r| r.t_ns == t)
            .map(|r| r.state_after)
    }

    /// A PVT whose epoch falls between two IMU samples (a recording: the receiver's and
    /// the IMU's clocks tick apart) moved to the last sample before it, at most
    /// [`MAX_SNAP_NS`] earlier: the position carried back with the PVT's velocity, the
    /// velocity kept (its change over a few ms is below its noise). `None` when the epoch
    /// is a sample time (every simulated run) or no sample is near enough.
    fn snap_to_sample(&self, p: &GnssPvt) -> Option<GnssPvt> {
        let e = p.header.t_valid_ns;
        if !self.cfg.delay_compensation || e >= self.last_t_ns || self.state_at(e).is_some() {
            return None;
        }
        let n = self.imu_ring.len();
        let t = (0..self.imu_len)
            .map(|k| self.imu_ring[(self.imu_head + n - 1 - k) % n].t_ns)
            .find(|&t| t <= e)?;
        if e - t > MAX_SNAP_NS || self.state_at(t).is_none() {
            return None;
        }
        let dt_s = (e - t) as f64 * 1e-9;
        let mut q = *p;
        q.header.t_valid_ns = t;
        for k in 0..3 {
            q.pos_ecef_m[k] -= p.vel_ecef_mps[k] * dt_s;
        }
        Some(q)
    }

    /// A valid GNSS PVT (antenna, epoch `p.header.t_valid_ns`), arrived now.
    pub fn on_gnss(&mut self, p: &GnssPvt) {
        self.complete_prediction();
        let snapped = self.snap_to_sample(p);
        let p = snapped.as_ref().unwrap_or(p);
        let e = p.header.t_valid_ns;
        self.last_valid_gnss_ns = Some(self.last_valid_gnss_ns.map_or(e, |t| t.max(e)));
        self.last_gnss_speed = Some((e, Vector3::from(p.vel_ecef_mps).norm()));
        let i = (self.fixes_head + self.fixes_len) % MAX_MATCH_EPOCHS;
        self.fixes[i] = (e, Vector3::from(p.vel_ecef_mps));
        if self.fixes_len < MAX_MATCH_EPOCHS {
            self.fixes_len += 1;
        } else {
            self.fixes_head = (self.fixes_head + 1) % MAX_MATCH_EPOCHS;
        }
        if matches!(self.phase, Phase::Aligning { .. }) {
            return;
        }
        if let Phase::Waiting(_) = &self.phase {
            if e < self.aligned_at_ns {
                return;
            }
            // In-motion alignment: the filter starts at the first straight window.
            let align = if self.cfg.alignment == ResolvedAlignment::InMotion {
                match self.window_alignment(p).or_else(|| self.turn_alignment(p)) {
                    Some(a) => Some(a),
                    None => {
                        self.advance_anchor(p);
                        return;
                    }
                }
            } else {
                None
            };
            let Phase::Waiting(s) = &self.phase else {
                return;
            };
            // Eq. (11): start the filter at the PVT's epoch from the GNSS fix and the attitude
            // of that epoch, then predict forward through the samples since.
            let now = self.last_t_ns;
            let Some(st) = self
                .state_at(e)
                .or(if e >= now { Some(*s.state()) } else { None })
            else {
                return;
            };
            if self.confirm_first_fix && !self.confirmed(e, p, &st) {
                return;
            }
            let l = lever(&self.cfg);
            let c = align.map_or(st.q_body_to_ecef, |a| a.q_body_to_ecef);
            let x = Vector3::from(p.pos_ecef_m) - c * l;
            let v = Vector3::from(p.vel_ecef_mps) - c * self.omega_eb_body.cross(&l);
            let (r_v, r_x) = self.gnss_covariances(p);
            let mut sig = self.cfg.initial_sigmas;
            sig.vel_mps = (r_v.trace() / 3.0)
                .sqrt()
                .max(1e-4)
                .max(self.start_vel_sigma_floor_mps);
            if let Some(a) = align {
                sig.attitude_ned_rad = a.sigma_ned_rad;
            }
            let init = NavState {
                pos_ecef_m: x,
                vel_ecef_mps: v,
                q_body_to_ecef: c,
            };
            if let Ok(mut ekf) = Ekf::new(self.cfg.ekf, self.strapdown_cfg, init, &sig) {
                // The gyro bias read at rest, where it beats the prior and the prior finds it
                // plausible: a mean rate beyond 3 sigma of it is a slow steady turn at rest
                // (a turntable, a person turning on the spot), not a bias. Within that, the
                // two cannot be told apart by the gyros (docs/models.md).
                if let Some(r) = self.rest.estimate(MIN_REST_FOR_GYRO_BIAS_S)
                    && r.sigma_radps < sig.gyro_bias_radps
                    && r.bias_radps.amax() <= REST_BIAS_PLAUSIBLE_SIGMAS * sig.gyro_bias_radps
                {
                    ekf.seed_gyro_bias(r.bias_radps, r.sigma_radps);
                    self.stats.rest_gyro_bias_time_s = Some(r.time_s);
                    self.stats.rest_gyro_bias_sigma_radps = Some(r.sigma_radps);
                }
                if self.cfg.position_fusion == PositionFusion::Ekf {
                    ekf.enable_position_states(r_x, self.cfg.pos_loop_q_m2ps);
                }
                self.pos_cov = r_x;
                self.pos_vel_cov = Matrix3::zeros();
                self.pos_rejected_since_ns = None;
                self.phase = Phase::Running(Box::new(ekf));
                self.snapshots.clear();
                self.last_t_ns = e.min(now);
                self.running_since_ns.get_or_insert(self.last_t_ns);
                self.stats.started_s.get_or_insert(e as f64 * 1e-9);
                self.last_fused_ns = Some(e);
                self.anchor = None;
                self.advance_anchor(p);
                if self.cfg.delay_compensation {
                    // The first snapshot, on the grid or not: the next PVTs roll back to it.
                    self.push_snapshot(self.last_t_ns);
                }
                if e < now {
                    self.replay_after(e, now);
                }
            }
            return;
        }
        self.fuse_at_validity(e, &mut |me| me.fuse(p));
        self.advance_anchor(p);
    }

    /// Fuses a measurement of epoch `e` with `fuse` at its time of validity: roll back to
    /// the latest snapshot at or before the epoch, predict to it, fuse, store the fused
    /// state as that snapshot, predict forward again through the history. Without delay
    /// compensation, or when the history no longer reaches the epoch, fused now (late).
    fn fuse_at_validity(&mut self, e: u64, fuse: &mut dyn FnMut(&mut Self)) {
        let now = self.last_t_ns;
        let at_validity = self.cfg.delay_compensation && e < now;
        // The latest snapshot at or before the epoch. Off the snapshot grid (a GNSS period
        // that is not a multiple of the covariance period), the samples from the snapshot to
        // the epoch are predicted again first; the epoch must be an IMU sample time in the
        // history, and the history must still hold every sample after the snapshot.
        let snap = if at_validity {
            self.snapshots
                .iter()
                .rposition(|s| s.t_ns <= e)
                .filter(|&i| {
                    let t = self.snapshots[i].t_ns;
                    self.ring_holds_samples_after(t) && (t == e || self.state_at(e).is_some())
                })
        } else {
            None
        };
        let Some(i) = snap else {
            if at_validity {
                self.stats.fused_late += 1;
            }
            fuse(self);
            return;
        };
        let s = self.snapshots[i].clone();
        self.snapshots.truncate(i + 1);
        self.phase = Phase::Running(Box::new(s.ekf));
        self.pos_cov = s.pos_cov;
        self.pos_vel_cov = s.pos_vel_cov;
        self.pos_rejected_since_ns = s.pos_rejected_since_ns;
        self.omega_eb_body = s.omega_eb_body;
        self.clock = s.clock;
        self.last_t_ns = s.t_ns;
        if s.t_ns < e {
            self.replay_after(s.t_ns, e);
            self.snapshots.truncate(i + 1);
        }
        if let Phase::Running(k) = &mut self.phase {
            // A clean covariance at the epoch, as on the grid (a no-op there).
            k.propagate_covariance();
        }
        fuse(self);
        // The fused state replaces the snapshot: later measurements have later epochs, so
        // none rolls back to before this one.
        if let Phase::Running(k) = &self.phase {
            self.snapshots[i] = Snapshot {
                t_ns: e,
                ekf: (**k).clone(),
                pos_cov: self.pos_cov,
                pos_vel_cov: self.pos_vel_cov,
                pos_rejected_since_ns: self.pos_rejected_since_ns,
                omega_eb_body: self.omega_eb_body,
                clock: self.clock,
            };
        }
        self.replay_after(e, now);
        self.stats.fused_at_validity += 1;
    }

    /// Whether the IMU history holds every sample after `t` (it holds the latest
    /// `history_s` of samples; until it has wrapped, every sample since the start).
    fn ring_holds_samples_after(&self, t: u64) -> bool {
        let n = self.imu_ring.len();
        // Once full, `imu_head` is the oldest record.
        self.imu_len < n || self.imu_ring[self.imu_head].t_ns <= t
    }

    /// Predict again the recorded samples with `e < t <= now`.
    fn replay_after(&mut self, e: u64, now: u64) {
        let n = self.imu_ring.len();
        let start = (self.imu_head + n - self.imu_len) % n;
        self.replaying = true;
        for k in 0..self.imu_len {
            let r = self.imu_ring[(start + k) % n];
            if r.t_ns > e && r.t_ns <= now {
                self.step(r.t_ns, &r.inc, r.zupt);
            }
        }
        self.replaying = false;
    }

    /// Standstill at this sample (first pass; the flag is recorded with the sample, so a
    /// prediction again replays the same zero-velocity updates): the IMU quiet over the
    /// window and the speed small (GNSS fresh: its speed; else the INS's).
    fn standstill(&mut self, t_ns: u64, inc: &ImuIncrement) -> Zupt {
        if !self.cfg.zupt || inc.dt_s <= 0.0 {
            return Zupt::None;
        }
        self.quiet.push(
            &(inc.delta_angle_body_rad / inc.dt_s),
            &(inc.delta_velocity_body_mps / inc.dt_s),
        );
        let quiet = self.quiet.quiet(
            self.cfg.zupt_gyro_sigma_radps,
            self.cfg.zupt_accel_sigma_mps2,
            // Earth rate and a large MEMS bias pass, any turn does not.
            0.02,
        );
        if !self.running() {
            // Before the filter: the rates of a standstill the GNSS confirms (a quiet IMU
            // alone may be a slow steady turn) are the gyro bias.
            let slow = matches!(self.last_gnss_speed,
                Some((tg, v)) if t_ns <= tg + 1_000_000_000 && v <= REST_MAX_SPEED_MPS);
            if quiet && slow && matches!(self.phase, Phase::Waiting(_)) {
                self.rest
                    .add(&(inc.delta_angle_body_rad / inc.dt_s), inc.dt_s);
            } else {
                self.rest.interrupt();
            }
            return Zupt::None;
        }
        if !quiet {
            return Zupt::None;
        }
        let (ok, kind) = match self.last_gnss_speed {
            Some((tg, v)) if t_ns <= tg + 1_000_000_000 => {
                (v <= self.cfg.zupt_max_speed_mps, Zupt::Gated)
            }
            _ => (
                self.state().vel_ecef_mps.norm() <= 5.0 * self.cfg.zupt_max_speed_mps,
                Zupt::Ungated,
            ),
        };
        if ok { kind } else { Zupt::None }
    }

    /// Summed raw increments over `(a, e]` from the IMU history, if it holds them all.
    fn sums_between(&self, a: u64, e: u64) -> Option<(Vector3<f64>, Vector3<f64>)> {
        if !self.ring_holds_samples_after(a) || e <= a {
            return None;
        }
        let n = self.imu_ring.len();
        let (mut th, mut dv, mut last) = (Vector3::zeros(), Vector3::zeros(), 0);
        for k in 0..self.imu_len {
            let r = self.imu_ring[(self.imu_head + n - self.imu_len + k) % n];
            if r.t_ns > a && r.t_ns <= e {
                th += r.inc.delta_angle_body_rad;
                dv += r.inc.delta_velocity_body_mps;
                last = r.t_ns;
            }
        }
        (last == e).then_some((th, dv))
    }

    /// The in-motion alignment of the window from the anchor to this PVT, if it qualifies.
    fn window_alignment(&self, p: &GnssPvt) -> Option<Alignment> {
        let (ta, va, _) = self.anchor?;
        let e = p.header.t_valid_ns;
        let (th, dv) = self.sums_between(ta, e)?;
        let r_v = Matrix3::from_row_slice(&p.vel_cov_ecef_m2ps2);
        align_in_motion(
            &AlignmentWindow {
                dt_s: (e - ta) as f64 * 1e-9,
                vel_start_ecef_mps: va,
                vel_end_ecef_mps: Vector3::from(p.vel_ecef_mps),
                pos_ecef_m: Vector3::from(p.pos_ecef_m),
                sum_dtheta_body_rad: th,
                sum_dv_body_mps: dv,
                vel_sigma_mps: (r_v.trace() / 3.0).sqrt() + self.cfg.gnss_vel_model_sigma_mps,
                accel_bias_sigma_mps2: self.cfg.initial_sigmas.accel_bias_mps2,
            },
            self.cfg.align_speed_mps,
        )
    }

    /// The vector-matching alignment ([`align_by_vector_matching`]) of the last
    /// [`MATCH_WINDOW_NS`] of fixes up to this PVT, when that window turns (more than
    /// [`MAX_WINDOW_ROTATION_RAD`] of summed gyro increments: a straight window is left to
    /// [`align_in_motion`], which also needs no horizontal acceleration). The attitude is
    /// of the last IMU sample at or before the PVT's epoch.
    fn turn_alignment(&self, p: &GnssPvt) -> Option<Alignment> {
        let e = p.header.t_valid_ns;
        let fix = |k: usize| self.fixes[(self.fixes_head + k) % MAX_MATCH_EPOCHS];
        let first = (0..self.fixes_len).find(|&k| fix(k).0 + MATCH_WINDOW_NS >= e)?;
        let (t0, v0) = fix(first);
        if self.fixes_len - first < 4 || !self.ring_holds_samples_after(t0) {
            return None;
        }
        let pos = Vector3::from(p.pos_ecef_m);
        let geo = ecef_to_geodetic(&pos);
        let c_ne = c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
        let g_n = c_ne.transpose() * gravity_ecef(&pos);
        let n = self.imu_ring.len();
        let mut c_b0_b = Matrix3::identity();
        let mut u = Vector3::zeros();
        let mut turned = Vector3::zeros();
        let mut epochs = [MatchEpoch::default(); MAX_MATCH_EPOCHS];
        let mut m = 0;
        let mut k = first + 1;
        let record = |k: usize, u: Vector3<f64>, epochs: &mut [MatchEpoch], m: &mut usize| {
            let (tk, vk) = fix(k);
            let dt_s = (tk - t0) as f64 * 1e-9;
            epochs[*m] = MatchEpoch {
                dt_s,
                u_body0_mps: u,
                u_ned_mps: c_ne.transpose() * (vk - v0) - g_n * dt_s,
            };
            *m += 1;
        };
        for j in 0..self.imu_len {
            let r = self.imu_ring[(self.imu_head + n - self.imu_len + j) % n];
            if r.t_ns <= t0 || r.t_ns > e {
                continue;
            }
            // Fixes before this sample: their epoch's integral is complete.
            while k < self.fixes_len && fix(k).0 < r.t_ns {
                record(k, u, &mut epochs, &mut m);
                k += 1;
            }
            let th = r.inc.delta_angle_body_rad;
            let dv = r.inc.delta_velocity_body_mps;
            u += c_b0_b * (dv + 0.5 * th.cross(&dv));
            c_b0_b *= *nalgebra::Rotation3::new(th).matrix();
            turned += th;
        }
        while k < self.fixes_len && fix(k).0 <= e {
            record(k, u, &mut epochs, &mut m);
            k += 1;
        }
        if turned.norm() <= MAX_WINDOW_ROTATION_RAD {
            return None;
        }
        let r_v = Matrix3::from_row_slice(&p.vel_cov_ecef_m2ps2);
        let sigma_v = (r_v.trace() / 3.0).sqrt() + self.cfg.gnss_vel_model_sigma_mps;
        let (c_n_b0, sigma_ned_rad) = align_by_vector_matching(
            &epochs[..m],
            sigma_v,
            self.cfg.initial_sigmas.accel_bias_mps2,
        )?;
        let c_nb = c_n_b0 * c_b0_b;
        let rot = nalgebra::Rotation3::from_matrix_unchecked(c_nb);
        let (roll_rad, pitch_rad, yaw_rad) = rot.euler_angles();
        Some(Alignment {
            q_body_to_ecef: nalgebra::UnitQuaternion::from_matrix(&(c_ne * c_nb)),
            sigma_ned_rad,
            roll_rad,
            pitch_rad,
            yaw_rad,
        })
    }

    /// Move the alignment window on: a new anchor once the window is a second long (or
    /// none yet).
    fn advance_anchor(&mut self, p: &GnssPvt) {
        let e = p.header.t_valid_ns;
        if self
            .anchor
            .is_none_or(|(ta, _, _)| e >= ta + 1_000_000_000 || e <= ta)
        {
            self.anchor = Some((
                e,
                Vector3::from(p.vel_ecef_mps),
                Vector3::from(p.pos_ecef_m),
            ));
        }
    }

    /// GNSS covariances with the INS model error added (see `gnss_*_model_sigma_*`).
    fn gnss_covariances(&self, p: &GnssPvt) -> (Matrix3<f64>, Matrix3<f64>) {
        let r_v = Matrix3::from_row_slice(&p.vel_cov_ecef_m2ps2)
            + Matrix3::identity() * self.cfg.gnss_vel_model_sigma_mps.powi(2);
        let r_x = Matrix3::from_row_slice(&p.pos_cov_ecef_m2)
            + Matrix3::identity() * self.cfg.gnss_pos_model_sigma_m.powi(2);
        (r_v, r_x)
    }

    /// The recoveries so far (the first [`MAX_RECOVERY_EVENTS`]).
    pub fn recovery_events(&self) -> &[RecoveryEvent] {
        &self.events
    }

    /// A recovery within the last `within_s` of scenario time.
    pub fn recovered_within(&self, within_s: f64) -> bool {
        self.last_recovery_ns
            .is_some_and(|t| self.last_t_ns <= t + (within_s * 1e9) as u64)
    }

    /// The standstill detector fires at the latest sample.
    pub fn at_standstill(&self) -> bool {
        let n = self.imu_ring.len();
        self.imu_len > 0 && self.imu_ring[(self.imu_head + n - 1) % n].zupt != Zupt::None
    }

    /// Divergence recovery at the PVT `p` (epoch `e`, the filter at `e`): velocity and
    /// position from GNSS, attitude re-aligned from the window if there is one (else kept
    /// with its covariance inflated and a re-alignment pending), sensor errors kept where
    /// credible, the position loop restarted, the aiding flagged invalid until it settles
    /// again.
    fn recover(&mut self, p: &GnssPvt, cause: DivergenceCause, align: Option<Alignment>) {
        let e = p.header.t_valid_ns;
        let (r_v, r_x) = self.gnss_covariances(p);
        let l = lever(&self.cfg);
        let omega = self.omega_eb_body;
        let initial_sigmas = self.cfg.initial_sigmas;
        let evidence = RecoveryEvidence {
            velocity_rejected_run: self.vel_rejected_run,
            velocity_rejected_for_s: self
                .vel_rejected_since_ns
                .map_or(0.0, |t| e.saturating_sub(t) as f64 * 1e-9),
            last_velocity_nis: self.last_vel_nis,
            velocity_nis_mean: self.nis_mean,
            position_restarts: self.stats.pos_resets,
        };
        let Phase::Running(ekf) = &mut self.phase else {
            return;
        };
        let st = *ekf.state();
        let q = align.map_or(st.q_body_to_ecef, |a| a.q_body_to_ecef);
        let x = Vector3::from(p.pos_ecef_m) - q * l;
        let v = Vector3::from(p.vel_ecef_mps) - q * omega.cross(&l);
        let att_cov = match align {
            Some(a) => attitude_cov_ecef(&x, a.sigma_ned_rad),
            None => {
                ekf.propagate_covariance();
                ekf.attitude_covariance_ecef()
                    + attitude_cov_ecef(
                        &x,
                        [
                            RECOVERY_LEVEL_SIGMA_RAD,
                            RECOVERY_LEVEL_SIGMA_RAD,
                            RECOVERY_HEADING_SIGMA_RAD,
                        ],
                    )
            }
        };
        let reset = ekf.reinitialise_navigation(
            NavState {
                pos_ecef_m: x,
                vel_ecef_mps: v,
                q_body_to_ecef: q,
            },
            &r_v,
            &att_cov,
            &initial_sigmas,
            CREDIBLE_SIGMAS,
        );
        self.pos_cov = (r_x + r_x.transpose()) * 0.5;
        self.pos_vel_cov = Matrix3::zeros();
        ekf.reset_position_states(self.pos_cov);
        self.pos_rejected_since_ns = None;
        self.vel_rejected_since_ns = None;
        self.vel_rejected_run = 0;
        self.nis_mean = 3.0;
        self.realign_pending = align.is_none() && self.cfg.course_heading;
        self.running_since_ns = Some(e);
        self.last_recovery_ns = Some(e);
        let t_s = e as f64 * 1e-9;
        let st = &mut self.stats;
        if cause == DivergenceCause::HeadingMismatch {
            st.realignments += 1;
        } else {
            st.divergences += 1;
            match cause {
                DivergenceCause::VelocityRejected => st.divergence_vel_rejected += 1,
                DivergenceCause::HighNis => st.divergence_nis += 1,
                DivergenceCause::PositionRestarts => st.divergence_pos_resets += 1,
                DivergenceCause::HeadingMismatch => {}
            }
            if align.is_some() {
                st.realignments += 1;
            }
        }
        st.sensor_errors_reset += reset as u64;
        st.first_recovery_s.get_or_insert(t_s);
        st.last_recovery_s = Some(t_s);
        if self.events.len() < MAX_RECOVERY_EVENTS {
            self.events.push(RecoveryEvent {
                t_s,
                cause,
                realigned: align.is_some(),
                sensor_errors_reset: reset as u32,
                evidence,
            });
        }
        tracing::warn!(
            t_s,
            cause = ?cause,
            realigned = align.is_some(),
            sensor_errors_reset = reset,
            velocity_rejected_run = evidence.velocity_rejected_run,
            velocity_rejected_for_s = evidence.velocity_rejected_for_s,
            last_velocity_nis = evidence.last_velocity_nis,
            velocity_nis_mean = evidence.velocity_nis_mean,
            "filter diverged: re-initialised from the GNSS fix"
        );
    }

    /// `nav.gnss_update` (set once, before the first GNSS input).
    pub fn set_gnss_update(&mut self, mode: GnssUpdate) {
        self.gnss_update = mode;
    }

    pub fn gnss_update(&self) -> GnssUpdate {
        self.gnss_update
    }

    /// The clock states of the measurement-level update, once started.
    pub fn clock(&self) -> Option<&ClockStates> {
        self.clock.as_ref()
    }

    /// The receiver clock from a fused PVT (filter running, measurement-level modes):
    /// bias and drift with their variances, or the position / velocity variance traces
    /// when the receiver gives none. Uncorrelated with the loop's position.
    pub fn clock_from_pvt(&mut self, p: &GnssPvt) {
        if self.gnss_update == GnssUpdate::Pvt || !self.running() {
            return;
        }
        const C: f64 = 299_792_458.0;
        let tr = |m: &[f64; 9]| m[0] + m[4] + m[8];
        let var_b = if p.clock_bias_var_s2 > 0.0 {
            p.clock_bias_var_s2 * C * C
        } else {
            tr(&p.pos_cov_ecef_m2)
        };
        let var_d = if p.clock_drift_var_s2_per_s2 > 0.0 {
            p.clock_drift_var_s2_per_s2 * C * C
        } else {
            tr(&p.vel_cov_ecef_m2ps2)
        };
        // The PVT is of its epoch; the filter and its snapshots since may be later: the
        // clock moved on to each (so that a later roll-back finds it).
        let e = p.header.t_valid_ns;
        let c = ClockStates::new(p.clock_bias_s * C, var_b, p.clock_drift_s_per_s * C, var_d);
        let at = |t: u64| {
            let mut c = c;
            c.propagate(t.saturating_sub(e) as f64 * 1e-9);
            Some(c)
        };
        for s in self.snapshots.iter_mut().filter(|s| s.t_ns >= e) {
            s.clock = at(s.t_ns);
        }
        self.clock = at(self.last_t_ns);
    }

    /// An epoch's observables (antenna, epoch `o.header.t_valid_ns`), arrived now: fused
    /// at their time of validity as a PVT is (roll back to the snapshot at or before the
    /// epoch, predict to it, fuse, predict forward again), satellite by satellite. Needs the
    /// filter running and the clock started (from a PVT).
    pub fn on_observables(&mut self, o: &GnssObservables) {
        self.complete_prediction();
        if !self.running() || self.clock.is_none() {
            return;
        }
        let e = o.header.t_valid_ns;
        self.fuse_at_validity(e, &mut |me| me.fuse_observables(o));
    }

    /// The scalar updates of one epoch (see [`crate::measurement_update`]): every
    /// pseudorange, then every range rate, each gated.
    fn fuse_observables(&mut self, o: &GnssObservables) {
        let l = lever(&self.cfg);
        let omega = self.omega_eb_body;
        let (Phase::Running(ekf), Some(clock)) = (&mut self.phase, self.clock.as_mut()) else {
            return;
        };
        let sats = o.satellites();
        if sats.is_empty() {
            return;
        }
        let st = *ekf.state();
        let c = st.q_body_to_ecef;
        let lever_ecef = c * l;
        let mut lp = Loop {
            pos_ecef_m: st.pos_ecef_m,
            pos_cov: &mut self.pos_cov,
            pos_vel_cov: &mut self.pos_vel_cov,
            clock,
        };
        let ms = &mut self.meas_stats;
        if lp.keep_consistent(&ekf.velocity_covariance()) {
            ms.covariance_repairs += 1;
        }
        ms.epochs += 1;
        ms.sats_sum += sats.len() as u64;
        // Pseudoranges. A clock jump: every one rejected with one common innovation.
        let mut rejected = Vec::with_capacity(sats.len());
        let mut accepted = 0;
        let mut geometry = RangeRateGeometry::new();
        for s in sats {
            let sp = Vector3::from(s.sat_pos_ecef_m);
            let sigma = s.pseudorange_sigma_m;
            if !(sigma.is_finite() && sigma > 0.0) {
                ms.pseudorange_rejected += 1;
                continue;
            }
            let (nu, var, h) = lp.pseudorange_innovation(&sp, &lever_ecef, s.pseudorange_m, sigma);
            if !(nu.is_finite() && var > 0.0) || nu * nu / var > CHI2_1DOF_999 {
                ms.pseudorange_rejected += 1;
                rejected.push(nu);
                continue;
            }
            lp.update_pseudorange(&h, nu, var);
            ms.pseudorange_updates += 1;
            accepted += 1;
        }
        if accepted == 0 && rejected.len() >= 2 {
            let mean = rejected.iter().sum::<f64>() / rejected.len() as f64;
            let spread = rejected
                .iter()
                .map(|r| (r - mean).abs())
                .fold(0.0, f64::max);
            if mean.is_finite() && spread < 30.0 && mean.abs() > 1e3 {
                lp.clock.bias_m += mean;
                lp.clock.cov[(0, 0)] += 100.0 * 100.0;
                ms.clock_jumps += 1;
            }
        }
        ekf.set_position_ecef_m(lp.pos_ecef_m);
        // Range rates: differenced between satellites, the drift after (see
        // [`crate::measurement_update`], "Range rate").
        struct Rr {
            u: Vector3<f64>,
            sat_vel: Vector3<f64>,
            rr: f64,
            sigma: f64,
        }
        let mut rrs: Vec<Rr> = Vec::with_capacity(sats.len());
        for s in sats
            .iter()
            .filter(|s| s.flags & sat_obs_flags::HAS_RANGE_RATE != 0)
        {
            let sigma = s.range_rate_sigma_mps;
            let d = Vector3::from(s.sat_pos_ecef_m) - (lp.pos_ecef_m + lever_ecef);
            if !(sigma.is_finite() && sigma > 0.0 && s.range_rate_mps.is_finite()) {
                ms.range_rate_rejected += 1;
                continue;
            }
            rrs.push(Rr {
                u: d / d.norm(),
                sat_vel: Vector3::from(s.sat_vel_ecef_mps),
                rr: s.range_rate_mps,
                sigma,
            });
        }
        // Each range rate less what the current velocity predicts, without the drift.
        let residuals = |ekf: &Ekf, rrs: &[Rr]| -> Vec<f64> {
            let st = ekf.state();
            let v_ant = st.vel_ecef_mps + st.q_body_to_ecef * omega.cross(&l);
            rrs.iter()
                .map(|r| r.rr - r.u.dot(&(r.sat_vel - v_ant)))
                .collect()
        };
        // Screening: each against the median (the drift's robust estimate), by its own
        // predicted spread.
        if !rrs.is_empty() {
            let r0 = residuals(ekf, &rrs);
            let mut sorted = r0.clone();
            sorted.sort_by(|a, b| a.total_cmp(b));
            let m = sorted.len();
            let med = if m % 2 == 0 {
                0.5 * (sorted[m / 2 - 1] + sorted[m / 2])
            } else {
                sorted[m / 2]
            };
            let pvv = ekf.velocity_covariance();
            let mut k = 0;
            rrs.retain(|r| {
                let var = (r.u.transpose() * pvv * r.u)[0] + r.sigma * r.sigma;
                let z = r0[k] - med;
                k += 1;
                let keep = m == 1 || z * z / var <= CHI2_1DOF_999;
                if !keep {
                    ms.range_rate_rejected += 1;
                }
                keep
            });
        }
        if rrs.len() >= 2 {
            // The reference: the most precise.
            let iref = (0..rrs.len())
                .min_by(|&a, &b| rrs[a].sigma.total_cmp(&rrs[b].sigma))
                .unwrap_or(0);
            let others: Vec<usize> = (0..rrs.len()).filter(|&i| i != iref).collect();
            let n = others.len();
            let sr2 = rrs[iref].sigma * rrs[iref].sigma;
            let mut r_cov = nalgebra::DMatrix::<f64>::from_element(n, n, sr2);
            for (a, &i) in others.iter().enumerate() {
                r_cov[(a, a)] += rrs[i].sigma * rrs[i].sigma;
            }
            if let Some(chol) = nalgebra::Cholesky::new(r_cov) {
                let l_inv = chol
                    .l()
                    .try_inverse()
                    .unwrap_or_else(|| nalgebra::DMatrix::identity(n, n));
                // d(rr_j - rr_ref)/dV = -(u_j - u_ref), whitened row by row.
                let h: Vec<Vector3<f64>> =
                    others.iter().map(|&j| -(rrs[j].u - rrs[iref].u)).collect();
                for a in 0..n {
                    let r = residuals(ekf, &rrs);
                    let mut nu_w = 0.0;
                    let mut h_w = Vector3::zeros();
                    for (b, &j) in others.iter().enumerate().take(a + 1) {
                        nu_w += l_inv[(a, b)] * (r[j] - r[iref]);
                        h_w += l_inv[(a, b)] * h[b];
                    }
                    let pvv = ekf.velocity_covariance();
                    if lp.keep_consistent(&pvv) {
                        ms.covariance_repairs += 1;
                    }
                    let var = (h_w.transpose() * pvv * h_w)[0] + 1.0;
                    let Some(k_v) = ekf.update_velocity_line(&h_w, nu_w, var) else {
                        continue;
                    };
                    lp.update_velocity_only(&h_w, nu_w, var, &k_v);
                }
            }
        }
        if !rrs.is_empty() {
            // The drift: the weighted mean residual at the corrected velocity.
            let r = residuals(ekf, &rrs);
            let w: Vec<f64> = rrs.iter().map(|x| 1.0 / (x.sigma * x.sigma)).collect();
            let sw: f64 = w.iter().sum();
            let mean = r.iter().zip(&w).map(|(r, w)| r * w).sum::<f64>() / sw;
            let u_mean = rrs
                .iter()
                .zip(&w)
                .fold(Vector3::zeros(), |a, (x, w)| a + x.u * *w)
                / sw;
            let var = 1.0 / sw + (u_mean.transpose() * ekf.velocity_covariance() * u_mean)[0];
            lp.update_drift(mean, var);
            ms.range_rate_updates += rrs.len() as u64;
            for x in &rrs {
                geometry.add(&x.u);
            }
        }
        ekf.set_position_ecef_m(lp.pos_ecef_m);
        let e = o.header.t_valid_ns;
        if geometry.observes_velocity() {
            // The whole velocity observed: not a coast (see [`RangeRateGeometry`]). Fewer
            // range rates, or a degenerate geometry, leave the coast running.
            self.last_velocity_observed_ns = Some(e);
        }
        if accepted > 0 {
            self.last_valid_gnss_ns = Some(self.last_valid_gnss_ns.map_or(e, |t| t.max(e)));
        }
    }

    /// Velocity update (EKF) and position update (position loop) with integrity tests, then
    /// the divergence detector (and the recovery it calls for).
    fn fuse(&mut self, p: &GnssPvt) {
        let e = p.header.t_valid_ns;
        // The window ending at this epoch, for a pending re-alignment (before the update).
        let window = if self.realign_pending && self.cfg.recovery {
            self.window_alignment(p)
        } else {
            None
        };
        let (r_v, r_x) = self.gnss_covariances(p);
        let l = lever(&self.cfg);
        let omega = self.omega_eb_body;
        let Phase::Running(ekf) = &mut self.phase else {
            return;
        };
        let st = *ekf.state();
        let c = st.q_body_to_ecef;
        let v_imu = Vector3::from(p.vel_ecef_mps) - c * omega.cross(&l);
        let gate = self.cfg.ekf.nis_threshold;
        let dt_s = self
            .last_fused_ns
            .map_or(0.0, |t| e.saturating_sub(t) as f64 * 1e-9);
        self.last_fused_ns = Some(e);
        if dt_s > self.cfg.outage_after_s {
            // After an outage a run of rejections starts afresh (the outage is not part of it).
            self.vel_rejected_since_ns = None;
            self.vel_rejected_run = 0;
            let coasted = self
                .last_velocity_observed_ns
                .is_none_or(|t| e.saturating_sub(t) as f64 * 1e-9 > self.cfg.outage_after_s);
            if self.cfg.recovery && coasted && self.coast.is_none() {
                self.coast = Some(CoastReturn {
                    returned_ns: e,
                    first: None,
                });
            }
        }
        if self.cfg.adaptive_model_noise && dt_s > 0.0 && dt_s <= self.cfg.outage_after_s {
            let (nu, s) = ekf.velocity_innovation(&v_imu, &r_v);
            let span_s = self
                .last_vel_accepted_ns
                .map_or(dt_s, |t| e.saturating_sub(t) as f64 * 1e-9);
            let q = self.adaptive.add(&nu, &s, span_s, dt_s);
            ekf.set_adaptive_vel_noise(q);
            if let Some((max, mean)) = self.adaptive.max_and_mean() {
                self.stats.adaptive_vel_noise_max_mps_per_sqrt_s = Some(max);
                self.stats.adaptive_vel_noise_mean_mps_per_sqrt_s = Some(mean);
            }
        }
        let mut out = velocity_update(ekf, &mut self.pos_vel_cov, &v_imu, &r_v, gate);
        let alpha = (dt_s.min(NIS_MAX_WEIGHT_S) / NIS_TIME_CONSTANT_S).min(1.0);
        let mut held = false;
        let returning = self
            .coast
            .filter(|c| e <= c.returned_ns + COAST_RETURN_WINDOW_NS);
        if returning.is_none() {
            self.coast = None;
        }
        let mut late_nis = None;
        if let Some(c) = returning {
            if out.status == UpdateStatus::RejectedChiSquare {
                let (nu, _) = ekf.velocity_innovation(&v_imu, &r_v);
                let this = HeldFix {
                    nu,
                    r_v,
                    nis: out.nis,
                    alpha,
                };
                match c.first {
                    None => {
                        held = true;
                        self.coast = Some(CoastReturn {
                            first: Some(this),
                            ..c
                        });
                    }
                    Some(first) => {
                        match coast_reanchor(
                            ekf,
                            &mut self.pos_vel_cov,
                            &first,
                            &this,
                            &v_imu,
                            gate,
                        ) {
                            Some((fused, inflation)) => {
                                let t_s = e as f64 * 1e-9;
                                let ev = CoastReanchor {
                                    t_s,
                                    first_nis: first.nis,
                                    second_nis: out.nis,
                                    fused_nis: fused.nis,
                                    inflation,
                                };
                                tracing::info!(
                                    t_s,
                                    first_nis = ev.first_nis,
                                    second_nis = ev.second_nis,
                                    fused_nis = ev.fused_nis,
                                    inflation,
                                    "return from a coast: two GNSS velocities agree with \
                                     each other and not with the INS; its velocity \
                                     covariance inflated and the fix fused"
                                );
                                self.last_coast_reanchor = Some(ev);
                                let st = &mut self.stats;
                                st.coast_reanchors += 1;
                                st.coast_reanchor_max_inflation =
                                    st.coast_reanchor_max_inflation.max(inflation);
                                st.last_coast_reanchor_s = Some(t_s);
                                out = fused;
                                self.coast = None;
                            }
                            None => {
                                // They disagree: the first counts as it was; this one is
                                // held in its place.
                                late_nis = Some(first);
                                held = true;
                                self.coast = Some(CoastReturn {
                                    first: Some(this),
                                    ..c
                                });
                            }
                        }
                    }
                }
            } else {
                late_nis = c.first;
                self.coast = None;
            }
        } else if let Some(c) = self.coast.take() {
            late_nis = c.first;
        }
        if let Some(f) = late_nis {
            self.nis_mean += f.alpha * (f.nis.min(100.0) - self.nis_mean);
        }
        self.last_vel_nis = out.nis;
        if !held {
            self.nis_mean += alpha * (out.nis.min(100.0) - self.nis_mean);
        }
        if self.nis_mean.is_nan() {
            self.nis_mean = 100.0;
        }
        match out.status {
            UpdateStatus::Accepted => {
                self.last_vel_accepted_ns = Some(e);
                self.stats.vel_updates += 1;
                self.stats.vel_nis_sum += out.nis;
                self.vel_rejected_since_ns = None;
                self.vel_rejected_run = 0;
            }
            UpdateStatus::RejectedChiSquare | UpdateStatus::RejectedInvalid => {
                self.stats.vel_rejected_chi2 += 1;
                let since = *self.vel_rejected_since_ns.get_or_insert(e);
                self.vel_rejected_run += 1;
                self.stats.longest_vel_rejected_s = self
                    .stats
                    .longest_vel_rejected_s
                    .max(e.saturating_sub(since) as f64 * 1e-9);
            }
        }
        let mut divergence = None;
        if self.cfg.position_updates {
            let st = *ekf.state();
            let x_meas = Vector3::from(p.pos_ecef_m) - st.q_body_to_ecef * l;
            let nu = x_meas - st.pos_ecef_m;
            let in_ekf = ekf.has_position_states();
            let p_xx = ekf.position_state_covariance().unwrap_or(self.pos_cov);
            let s = p_xx + (r_x + r_x.transpose()) * 0.5;
            match Cholesky::new(s) {
                None => self.stats.pos_rejected_chi2 += 1,
                Some(chol) => {
                    let nis = nu.dot(&chol.solve(&nu));
                    if nis.is_nan() || nis > self.cfg.ekf.nis_threshold {
                        self.stats.pos_rejected_chi2 += 1;
                        let since = *self.pos_rejected_since_ns.get_or_insert(e);
                        let reset_ns = (self.cfg.pos_loop_reset_after_s * 1e9) as u64;
                        if nis.is_finite() && e.saturating_sub(since) >= reset_ns {
                            // Every fix for that long says the loop is wrong: restart it from
                            // the fix. Two restarts close together: the velocity is what is
                            // wrong, the filter has diverged.
                            ekf.set_position_ecef_m(x_meas);
                            self.pos_cov = (r_x + r_x.transpose()) * 0.5;
                            self.pos_vel_cov = Matrix3::zeros();
                            ekf.reset_position_states(self.pos_cov);
                            self.pos_rejected_since_ns = None;
                            self.stats.pos_resets += 1;
                            if self
                                .last_pos_reset_ns
                                .is_some_and(|t| e <= t + 3 * reset_ns)
                            {
                                divergence = Some(DivergenceCause::PositionRestarts);
                            }
                            self.last_pos_reset_ns = Some(e);
                        }
                    } else if in_ekf {
                        // The 30-state update (gated above with the same S).
                        self.pos_rejected_since_ns = None;
                        let out = ekf.update_position_gated(&x_meas, &r_x, f64::INFINITY);
                        if out.accepted() {
                            self.stats.pos_updates += 1;
                        } else {
                            self.stats.pos_rejected_chi2 += 1;
                        }
                    } else {
                        self.pos_rejected_since_ns = None;
                        let k = chol.solve(&self.pos_cov).transpose();
                        ekf.set_position_ecef_m(st.pos_ecef_m + k * nu);
                        let ikh = Matrix3::identity() - k;
                        self.pos_cov =
                            ikh * self.pos_cov * ikh.transpose() + k * r_x * k.transpose();
                        self.pos_cov = (self.pos_cov + self.pos_cov.transpose()) * 0.5;
                        self.pos_vel_cov = ikh * self.pos_vel_cov;
                        self.stats.pos_updates += 1;
                    }
                }
            }
        }
        if !self.cfg.recovery {
            return;
        }
        let after_ns = (self.cfg.divergence_after_s * 1e9) as u64;
        if self.vel_rejected_run >= 3
            && self
                .vel_rejected_since_ns
                .is_some_and(|t| e.saturating_sub(t) >= after_ns)
        {
            divergence = Some(DivergenceCause::VelocityRejected);
        }
        let settled = self
            .running_since_ns
            .is_some_and(|t| e >= t + (NIS_TIME_CONSTANT_S * 1e9) as u64);
        if divergence.is_none() && settled && self.nis_mean > self.cfg.divergence_nis_mean {
            divergence = Some(DivergenceCause::HighNis);
        }
        if let Some(cause) = divergence {
            let align = if self.cfg.course_heading {
                self.window_alignment(p)
            } else {
                None
            };
            self.recover(p, cause, align);
            return;
        }
        if let Some(a) = window {
            // A recovery kept the attitude: compare it with the GNSS course now that the
            // vehicle moves straight, and re-align if they disagree.
            self.realign_pending = false;
            if let Phase::Running(ekf) = &mut self.phase {
                ekf.propagate_covariance();
                let q = ekf.state().q_body_to_ecef;
                let own = ekf.attitude_covariance_ecef().trace().sqrt();
                let diff = q.angle_to(&a.q_body_to_ecef);
                let allowed = (3.0 * own.hypot(a.sigma_ned_rad[2])).max(5f64.to_radians());
                if diff > allowed {
                    self.recover(p, DivergenceCause::HeadingMismatch, Some(a));
                }
            }
        }
    }
}

/// Static coarse alignment (at rest): body-to-ECEF attitude from the summed increments over
/// the alignment window. Levelling: at rest the specific force is `-g`, so local down in body
/// axes is `-dv/|dv|`. Gyrocompassing: the horizontal part of the measured Earth rate points
/// north. Returns `C_b^e = C_n^e C_b^n` as a quaternion.
pub fn coarse_alignment(
    pos_ecef_m: &Vector3<f64>,
    sum_dtheta: &Vector3<f64>,
    sum_dv: &Vector3<f64>,
) -> nalgebra::UnitQuaternion<f64> {
    let down_b = -sum_dv.normalize();
    let w = sum_dtheta;
    let north_b = (w - down_b * w.dot(&down_b)).normalize();
    let east_b = down_b.cross(&north_b);
    // Rows of C_b^n are the NED axes expressed in body axes.
    let c_b_n = Matrix3::from_rows(&[north_b.transpose(), east_b.transpose(), down_b.transpose()]);
    let geo = navbox_common::earth::ecef_to_geodetic(pos_ecef_m);
    let c_n_e = navbox_common::earth::c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
    nalgebra::UnitQuaternion::from_matrix(&(c_n_e * c_b_n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_common::earth::{
        Geodetic, OMEGA_IE_RADPS, c_ned_to_ecef, geodetic_to_ecef, gravity_ecef,
    };
    use navbox_common::units::{DEG_PER_H_TO_RADPS, G0_MPS2, RAD_TO_ARCMIN};

    /// A car drive (navbox-trajectory) as an ideal 100 Hz IMU and 4 Hz truth PVTs of
    /// 1 cm / 2 cm/s (no noise: the filter's job is only to stay on it).
    struct Drive {
        traj: Box<dyn navbox_trajectory::Trajectory>,
        nav: IntegratedNav,
        k: u64,
        /// From this time on, this accelerometer bias (body, m/s^2) the filter has not seen.
        accel_step: Option<(f64, Vector3<f64>)>,
        /// A gyro bias of the IMU throughout (body, rad/s).
        gyro_bias: Vector3<f64>,
    }

    impl Drive {
        fn new(alignment: AlignmentMode) -> Self {
            let traj = navbox_trajectory::build(&navbox_trajectory::TrajectoryConfig::new(
                navbox_trajectory::TrajectoryKind::Car,
            ))
            .unwrap();
            let imu = ImuGrade::Mems.stats(100.0).unwrap();
            let cfg = IntegrationConfig {
                alignment,
                ..Default::default()
            }
            .resolve(
                &imu,
                &ResolveContext {
                    grade: ImuGrade::Mems,
                    ..Default::default()
                },
            )
            .unwrap();
            let t0 = traj.truth(0.0);
            let init = NavState {
                pos_ecef_m: t0.pos_ecef_m,
                vel_ecef_mps: t0.vel_ecef_mps,
                q_body_to_ecef: t0.q_body_to_ecef,
            };
            Drive {
                nav: IntegratedNav::new(&cfg, init, StrapdownConfig::default(), 100.0),
                traj,
                k: 0,
                accel_step: None,
                gyro_bias: Vector3::zeros(),
            }
        }

        /// Run to `t_s`, GNSS at 4 Hz unless `gnss` says no at that time.
        fn run_to(&mut self, t_s: f64, gnss: impl Fn(f64) -> bool) {
            while (self.k as f64) * 0.01 < t_s - 1e-9 {
                self.k += 1;
                let (t0, t1) = ((self.k - 1) as f64 * 0.01, self.k as f64 * 0.01);
                let (mut dth, mut dv) =
                    navbox_trajectory::true_increments(self.traj.as_ref(), t0, t1);
                dth += self.gyro_bias * 0.01;
                if let Some((ts, b)) = self.accel_step
                    && t1 > ts
                {
                    dv += b * 0.01;
                }
                let t_ns = self.k * 10_000_000;
                self.nav.on_imu(
                    t_ns,
                    &ImuIncrement {
                        delta_angle_body_rad: dth,
                        delta_velocity_body_mps: dv,
                        dt_s: 0.01,
                    },
                );
                if self.k.is_multiple_of(25) && gnss(t1) {
                    let p = self.fix(Vector3::zeros());
                    self.nav.on_gnss(&p);
                }
            }
        }

        /// The true fix at the current sample (1 cm, 2 cm/s sigmas), its velocity off by
        /// `vel_err_ned_mps`.
        fn fix(&self, vel_err_ned_mps: Vector3<f64>) -> GnssPvt {
            let tr = self.traj.truth(self.k as f64 * 0.01);
            let geo = navbox_common::earth::ecef_to_geodetic(&tr.pos_ecef_m);
            let off = c_ned_to_ecef(geo.lat_rad, geo.lon_rad) * vel_err_ned_mps;
            let mut p = GnssPvt {
                pos_ecef_m: tr.pos_ecef_m.into(),
                vel_ecef_mps: (tr.vel_ecef_mps + off).into(),
                flags: navbox_protocol::pvt_flags::VALID,
                fix_type: navbox_protocol::fix_type::FIX_3D,
                ..Default::default()
            };
            for i in 0..3 {
                p.pos_cov_ecef_m2[4 * i] = 1e-4;
                p.vel_cov_ecef_m2ps2[4 * i] = 4e-4;
            }
            p.header.t_valid_ns = self.k * 10_000_000;
            p
        }

        fn vel_err(&self) -> f64 {
            let t = self.k as f64 * 0.01;
            (self.nav.state().vel_ecef_mps - self.traj.truth(t).vel_ecef_mps).norm()
        }
        fn heading_err_rad(&self) -> f64 {
            let t = self.k as f64 * 0.01;
            self.nav
                .state()
                .q_body_to_ecef
                .angle_to(&self.traj.truth(t).q_body_to_ecef)
        }
    }

    /// The in-motion alignment starts the filter once the car drives straight at 3 m/s
    /// (~10 s: the stop, then the start of the acceleration) with its heading from the
    /// course, and the filter stays on the drive without any recovery.
    #[test]
    fn the_in_motion_alignment_starts_the_filter_from_the_course() {
        let mut d = Drive::new(AlignmentMode::InMotion);
        d.run_to(8.0, |_| true);
        assert!(!d.nav.running(), "not moving fast enough yet");
        d.run_to(14.0, |_| true);
        assert!(d.nav.running());
        let started = d.nav.stats.started_s.unwrap();
        assert!((9.0..13.0).contains(&started), "started at {started} s");
        assert!(
            d.heading_err_rad() < 1f64.to_radians(),
            "{}",
            d.heading_err_rad()
        );
        d.run_to(120.0, |_| true);
        assert!(d.vel_err() < 0.02, "{}", d.vel_err());
        assert_eq!(d.nav.stats.divergences, 0, "{:?}", d.nav.stats);
        assert_eq!(d.nav.stats.vel_rejected_chi2, 0, "{:?}", d.nav.stats);
    }

    /// A consumer MEMS's gyro bias (0.15-0.2 deg/s) read at the drive's opening stop: the
    /// filter starts from it, within its sigma (the Earth rate), where the prior is the
    /// replayed MEMS's 0.2 deg/s; with the grade's own 10 deg/h prior (below the Earth rate)
    /// it is not used; without the standstill detector there is none.
    #[test]
    fn the_gyro_bias_read_at_the_opening_stop_starts_the_filter() {
        let bias = Vector3::new(546.0, -338.0, -684.0) * DEG_PER_H_TO_RADPS;
        let run_with = |bias: Vector3<f64>, prior_radps: Option<f64>, zupt: bool| {
            let mut d = Drive::new(AlignmentMode::InMotion);
            d.gyro_bias = bias;
            if let Some(s) = prior_radps {
                d.nav.cfg.initial_sigmas.gyro_bias_radps = s;
            }
            d.nav.cfg.zupt = zupt;
            d.run_to(14.0, |_| true);
            assert!(d.nav.running());
            let Phase::Running(e) = &d.nav.phase else {
                unreachable!()
            };
            (d.nav.stats, e.gyro_bias_radps())
        };
        let run = |prior_radps, zupt| run_with(bias, prior_radps, zupt);
        let (st, b) = run(Some(REPLAYED_MEMS_GYRO_BIAS_SIGMA_RADPS), true);
        let t = st.rest_gyro_bias_time_s.expect("read at rest");
        // The 6-s stop and the first second of creeping off below 5 cm/s, less the
        // detector's window and the last 0.5 s before the rest ended.
        assert!((4.0..=6.5).contains(&t), "{t} s at rest");
        let sigma = st.rest_gyro_bias_sigma_radps.unwrap();
        assert!(
            (OMEGA_IE_RADPS..1.5 * OMEGA_IE_RADPS).contains(&sigma),
            "{sigma}"
        );
        // Estimated since the start too: within 2 sigma of the truth.
        assert!(
            (b - bias).norm() < 2.0 * sigma,
            "{:?} deg/h",
            (b - bias) / DEG_PER_H_TO_RADPS
        );
        let (st, _) = run(None, true);
        assert_eq!(
            st.rest_gyro_bias_time_s, None,
            "the grade's prior beats the Earth rate"
        );
        // A steady 0.7 deg/s about the vertical at rest (beyond 3 sigma of the 0.2-deg/s
        // prior: a slow turn on the spot, not a bias) is not taken for one.
        let turn = Vector3::new(0.0, 0.0, 0.7f64.to_radians());
        let (st, _) = run_with(turn, Some(REPLAYED_MEMS_GYRO_BIAS_SIGMA_RADPS), true);
        assert_eq!(st.rest_gyro_bias_time_s, None, "a turn at rest");
        let (st, b) = run(Some(REPLAYED_MEMS_GYRO_BIAS_SIGMA_RADPS), false);
        assert_eq!(st.rest_gyro_bias_time_s, None);
        assert!(
            (b - bias).norm() > 10.0 * sigma,
            "not yet estimated from the drive"
        );
    }

    /// At a stop without GNSS (the 6 s stop at 91.2 s of the car's cycle, GNSS out from 85 s
    /// to 100 s, and an accelerometer bias of 6 mg appearing with the outage) the
    /// zero-velocity updates hold the velocity: at the end of the stop the error is a few cm/s,
    /// far below the same run's without them.
    #[test]
    fn zero_velocity_updates_hold_a_stop_without_gnss() {
        let mut with = Drive::new(AlignmentMode::Given);
        let mut without = Drive::new(AlignmentMode::Given);
        without.nav.cfg.zupt = false;
        for d in [&mut with, &mut without] {
            d.accel_step = Some((85.0, Vector3::new(0.05, 0.03, 0.0)));
            d.run_to(97.0, |t| !(85.0..100.0).contains(&t));
        }
        assert!(with.nav.stats.zupt_updates > 30, "{:?}", with.nav.stats);
        assert_eq!(without.nav.stats.zupt_updates, 0);
        assert!(with.vel_err() < 0.05, "with ZUPT {}", with.vel_err());
        assert!(
            with.vel_err() < 0.2 * without.vel_err(),
            "with {} without {}",
            with.vel_err(),
            without.vel_err()
        );
        // No ZUPT while cruising straight at constant speed (quiet IMU, GNSS says moving).
        let mut d = Drive::new(AlignmentMode::Given);
        d.run_to(9.0, |_| true);
        let n = d.nav.stats.zupt_updates;
        // The stop (0-6 s) and the first ~1.5 s of creeping off below 0.2 m/s.
        assert!((50..=80).contains(&n), "{n}");
        d.run_to(26.0, |_| true);
        assert_eq!(d.nav.stats.zupt_updates, n, "none while driving");
    }

    /// A running filter knocked 2 m/s off with a tiny covariance (a diverged, overconfident
    /// filter) rejects the GNSS velocities, detects it and is back within 10 s, the event
    /// recorded with its cause.
    #[test]
    fn a_2_mps_velocity_error_is_detected_and_recovered_within_10_s() {
        let mut d = Drive::new(AlignmentMode::Given);
        d.run_to(60.0, |_| true);
        assert_eq!(d.nav.stats.divergences, 0);
        let sig = d.nav.cfg.initial_sigmas;
        let Phase::Running(e) = &mut d.nav.phase else {
            panic!("running")
        };
        let mut st = *e.state();
        let geo = navbox_common::earth::ecef_to_geodetic(&st.pos_ecef_m);
        st.vel_ecef_mps += c_ned_to_ecef(geo.lat_rad, geo.lon_rad) * Vector3::new(2.0, 0.0, 0.0);
        let tiny = Matrix3::identity() * 1e-6;
        e.reinitialise_navigation(st, &tiny, &(tiny * 1e-4), &sig, 3.0);
        d.run_to(70.0, |_| true);
        let ev = d.nav.recovery_events();
        assert!(!ev.is_empty(), "{:?}", d.nav.stats);
        assert_eq!(ev[0].cause, DivergenceCause::VelocityRejected);
        assert!(ev[0].t_s <= 64.0, "{ev:?}");
        assert!(d.vel_err() < 0.05, "velocity error {} at 70 s", d.vel_err());
        assert!(d.nav.recovered_within(10.0));
    }

    /// The first GNSS velocity after a 15-s outage is far off (the MEMS coasted; here an
    /// outlier of 1 m/s against a 2 cm/s sigma): one NIS of 100 is one sample of the NIS
    /// average, not all of it, so it is no "divergence"; the filter takes the next fixes.
    #[test]
    fn one_large_nis_after_an_outage_is_not_a_divergence() {
        let mut d = Drive::new(AlignmentMode::Given);
        d.run_to(75.0, |t| !(60.0..=75.0).contains(&t));
        let p = d.fix(Vector3::new(1.0, 0.0, 0.0));
        d.nav.on_gnss(&p);
        assert!(d.nav.last_vel_nis > 100.0, "{}", d.nav.last_vel_nis);
        d.run_to(90.0, |_| true);
        assert_eq!(d.nav.stats.divergences, 0, "{:?}", d.nav.recovery_events());
        assert!(d.vel_err() < 0.05, "{}", d.vel_err());
    }

    /// The return from a coast on which the INS drifted beyond its covariance (an
    /// accelerometer error the filter has not seen, over the outage): the first two
    /// fixes agree with each other and not with the INS, so its velocity covariance is
    /// inflated and the second is fused: a re-anchoring, not a divergence recovery, and the
    /// filter follows the fixes again.
    #[test]
    fn a_drift_beyond_the_covariance_over_a_coast_is_reanchored_not_recovered() {
        let mut d = Drive::new(AlignmentMode::Given);
        d.run_to(60.0, |_| true);
        // A drift the model does not have, over the coast only (as a MEMS's in a walker's
        // turns): 0.05 m/s^2 for 15 s.
        d.accel_step = Some((60.0, Vector3::new(0.04, -0.03, 0.0)));
        d.run_to(75.0, |t| t > 75.0);
        d.accel_step = None;
        let off = d.vel_err();
        d.run_to(76.0, |_| true);
        println!(
            "coast 60-75 s: INS {off:.2} m/s off at the return; {:?}",
            d.nav.last_coast_reanchor
        );
        assert!(
            off > 0.5,
            "the drift is beyond the velocity's sigma: {off} m/s"
        );
        assert_eq!(d.nav.stats.coast_reanchors, 1);
        let ev = d.nav.last_coast_reanchor.expect("logged");
        assert!(
            ev.first_nis > crate::ekf::CHI2_3DOF_999 && ev.second_nis > crate::ekf::CHI2_3DOF_999
        );
        assert!(ev.inflation > 1.0 && ev.fused_nis <= COAST_REANCHOR_NIS + 1e-6);
        d.run_to(90.0, |_| true);
        assert_eq!(d.nav.stats.divergences, 0, "{:?}", d.nav.recovery_events());
        assert!(d.vel_err() < 0.05, "{}", d.vel_err());
    }

    /// After a coast, two fixes that disagree with each other (here by 2 m/s) say nothing
    /// about the INS: both are rejected, nothing is inflated.
    #[test]
    fn two_disagreeing_fixes_after_a_coast_are_rejected_not_reanchored() {
        let mut d = Drive::new(AlignmentMode::Given);
        d.run_to(75.0, |t| !(60.0..=75.0).contains(&t));
        let rejected = d.nav.stats.vel_rejected_chi2;
        d.nav.on_gnss(&d.fix(Vector3::new(1.0, 0.0, 0.0)));
        d.run_to(75.25, |_| false);
        d.nav.on_gnss(&d.fix(Vector3::new(-1.0, 0.0, 0.0)));
        assert_eq!(d.nav.stats.vel_rejected_chi2, rejected + 2);
        assert_eq!(d.nav.stats.coast_reanchors, 0);
        assert!(d.nav.last_coast_reanchor.is_none());
        d.run_to(90.0, |_| true);
        assert_eq!(d.nav.stats.divergences, 0, "{:?}", d.nav.recovery_events());
        assert!(d.vel_err() < 0.05, "{}", d.vel_err());
    }

    /// What ends a coast at a measurement-level epoch: range rates that span the velocity
    /// and the clock drift. 1, 2 or 3 range rates, or any number along one line of sight
    /// (or nearly), keep the coast running; 4 spread over the sky end it.
    #[test]
    fn only_range_rates_that_span_the_velocity_and_drift_end_a_coast() {
        // Unit line of sight, local east-north-up (the judgement is rotation-invariant).
        let los = |az_deg: f64, el_deg: f64| {
            let (az, el) = (az_deg.to_radians(), el_deg.to_radians());
            Vector3::new(el.cos() * az.sin(), el.cos() * az.cos(), el.sin())
        };
        let judge = |sky: &[(f64, f64)]| {
            let mut g = RangeRateGeometry::new();
            for &(az, el) in sky {
                g.add(&los(az, el));
            }
            (g.observes_velocity(), g.dop())
        };
        // Too few: the coast runs on, however well spread.
        assert_eq!(judge(&[]), (false, None));
        assert_eq!(judge(&[(0.0, 40.0)]), (false, None));
        assert_eq!(judge(&[(0.0, 40.0), (120.0, 40.0)]), (false, None));
        assert_eq!(
            judge(&[(0.0, 40.0), (120.0, 40.0), (240.0, 40.0)]),
            (false, None)
        );
        // Four (and five) spread over the sky: all four unknowns.
        let (ok, dop) = judge(&[(0.0, 40.0), (120.0, 40.0), (240.0, 40.0), (0.0, 90.0)]);
        assert!(ok && dop.unwrap() < 5.0, "{dop:?}");
        let (ok, dop) = judge(&[(10.0, 15.0), (130.0, 60.0), (250.0, 30.0), (300.0, 70.0)]);
        assert!(ok && dop.unwrap() < 5.0, "{dop:?}");
        let (ok, dop) = judge(&[
            (10.0, 15.0),
            (130.0, 60.0),
            (250.0, 30.0),
            (300.0, 70.0),
            (60.0, 45.0),
        ]);
        assert!(ok && dop.unwrap() < 5.0, "{dop:?}");
        // Four (or more) along one line of sight: one combination observed, four times.
        let (ok, dop) = judge(&[(30.0, 50.0); 4]);
        assert!(!ok, "{dop:?}");
        let (ok, dop) = judge(&[(30.0, 50.0); 8]);
        assert!(!ok, "{dop:?}");
        // Nearly collinear (within 1 degree), and three satellites with one counted twice.
        let (ok, dop) = judge(&[(0.0, 40.0), (1.0, 40.0), (0.0, 41.0), (1.0, 41.0)]);
        assert!(
            !ok && dop.is_none_or(|d| d > 10.0 * MAX_RANGE_RATE_DOP),
            "{dop:?}"
        );
        let (ok, dop) = judge(&[(0.0, 40.0), (0.0, 40.0), (120.0, 40.0), (240.0, 40.0)]);
        assert!(!ok, "{dop:?}");
    }

    /// The inflation is the least factor that brings the NIS to its target.
    #[test]
    fn the_covariance_inflation_is_the_least_that_reaches_the_target() {
        let p = Matrix3::from_diagonal(&Vector3::new(0.01, 0.02, 0.04));
        let r = Matrix3::identity() * 4e-4;
        let nu = Vector3::new(0.5, -0.3, 0.2);
        let nis = |l: f64| {
            let s = p * l + r;
            nu.dot(&(s.try_inverse().unwrap() * nu))
        };
        assert!(nis(1.0) > 10.0);
        let l = covariance_inflation(&nu, &p, &r, 3.0, 1e6).unwrap();
        assert!((nis(l) - 3.0).abs() < 1e-6, "{}", nis(l));
        assert!(nis(l * 0.999) > 3.0);
        assert_eq!(
            covariance_inflation(&(nu * 1e-3), &p, &r, 3.0, 1e6),
            Some(1.0)
        );
        assert_eq!(covariance_inflation(&(nu * 1e4), &p, &r, 3.0, 10.0), None);
    }

    /// Exact increments at rest give the exact attitude; a 1e-4 g accel bias tilts it by
    /// ~b/g, a 0.1 deg/h east gyro bias turns the heading by ~eps/(omega cos lat).
    #[test]
    fn coarse_alignment_accuracy_follows_the_textbook_limits() {
        let g = Geodetic::from_degrees(55.75, 37.62, 200.0);
        let r = geodetic_to_ecef(&g);
        let c_n_e = c_ned_to_ecef(g.lat_rad, g.lon_rad);
        let c_b_n = *nalgebra::Rotation3::from_euler_angles(0.02, -0.01, 1.2).matrix();
        let q_true = nalgebra::UnitQuaternion::from_matrix(&(c_n_e * c_b_n));
        let t = 60.0;
        let dtheta = q_true.inverse() * omega_ie_ecef() * t;
        let dv = q_true.inverse() * (-gravity_ecef(&r)) * t;
        let q = coarse_alignment(&r, &dtheta, &dv);
        // Levelling finds the plumb line: the J2 gravity's direction differs from the
        // ellipsoid normal (which defines NED) by ~5 urad here.
        assert!(q.angle_to(&q_true) < 1e-5, "{}", q.angle_to(&q_true));
        // Accel bias on body x: level error ~ b/g.
        let b = 1e-4 * G0_MPS2;
        // Error as a small rotation about local north, east, down, arcmin.
        let err_ned = |q: &nalgebra::UnitQuaternion<f64>| {
            (c_n_e.transpose() * (q * q_true.inverse()).scaled_axis()) * RAD_TO_ARCMIN
        };
        let q = coarse_alignment(&r, &dtheta, &(dv + Vector3::new(b * t, 0.0, 0.0)));
        let e = err_ned(&q);
        let tilt = e.x.hypot(e.y);
        assert!((tilt - 0.344).abs() < 0.02, "level error {tilt}'");
        // East gyro bias: heading error ~ eps / (omega_ie cos lat).
        let eps = 0.1 * DEG_PER_H_TO_RADPS;
        let east_b = c_b_n.transpose() * Vector3::new(0.0, 1.0, 0.0);
        let q = coarse_alignment(&r, &(dtheta + east_b * eps * t), &dv);
        let heading = err_ned(&q).z.abs();
        let expect = (eps / (OMEGA_IE_RADPS * g.lat_rad.cos())).atan() * RAD_TO_ARCMIN;
        assert!(
            (heading - expect).abs() < 0.02 * expect,
            "heading error {heading}' vs {expect}'"
        );
    }

    /// Covariance matching: innovations as large as their covariance says leave no extra
    /// noise; an excess raises it towards excess / span, never past the cap; healthy epochs
    /// pull it back down; a non-finite innovation changes nothing.
    #[test]
    fn the_adaptive_velocity_noise_follows_the_excess_of_the_innovations() {
        let s = Matrix3::identity() * 0.01;
        let mut a = AdaptiveVelocityNoise::default();
        assert_eq!(a.max_and_mean(), None);
        // |nu|^2 = tr S exactly: no excess.
        let nu_ok = Vector3::new(0.1, 0.1, 0.1);
        for _ in 0..100 {
            assert!(a.add(&nu_ok, &s, 0.25, 0.25) < 1e-15);
        }
        // An excess per axis of (0.38 - 0.03) / 3 (m/s)^2 over 0.25 s, approached with the
        // 5-s time constant (from a fresh estimate).
        let nu_big = Vector3::new(0.6, 0.1, 0.1);
        let excess = (nu_big.norm_squared() - s.trace()) / 3.0;
        let target = excess / 0.25;
        let mut a = AdaptiveVelocityNoise::default();
        let mut q = 0.0;
        for _ in 0..20 {
            q = a.add(&nu_big, &s, 0.25, 0.25);
        }
        // 20 steps of alpha 0.05: 1 - 0.95^20 of the way to the sample (clipped to the cap).
        let expected =
            target.min(ADAPTIVE_NOISE_MAX_MPS_PER_SQRT_S.powi(2)) * (1.0 - 0.95f64.powi(20));
        assert!(
            (q - expected).abs() < 1e-9 * expected.max(1.0),
            "{q} vs {expected}"
        );
        // A run of huge excesses approaches the cap, never passes it.
        let cap = ADAPTIVE_NOISE_MAX_MPS_PER_SQRT_S.powi(2);
        for _ in 0..200 {
            q = a.add(&Vector3::repeat(100.0), &s, 0.25, 0.25);
            assert!(q <= cap);
        }
        assert!(q > 0.99 * cap, "{q}");
        // Healthy epochs (below their covariance) bring it back to 0.
        for _ in 0..400 {
            q = a.add(&Vector3::zeros(), &s, 0.25, 0.25);
        }
        assert_eq!(q, 0.0);
        // One wild innovation (100 m/s) after a healthy stretch: at most alpha times the cap.
        let mut b = AdaptiveVelocityNoise::default();
        let q1 = b.add(&Vector3::repeat(100.0), &s, 0.25, 0.25);
        assert!(q1 <= 0.05 * cap + 1e-15, "{q1}");
        // NaN: ignored.
        let before = a.psd_m2ps3();
        assert_eq!(a.add(&Vector3::repeat(f64::NAN), &s, 0.25, 0.25), before);
        let (max, mean) = a.max_and_mean().unwrap();
        assert!(
            max <= ADAPTIVE_NOISE_MAX_MPS_PER_SQRT_S
                && max > 0.99 * ADAPTIVE_NOISE_MAX_MPS_PER_SQRT_S
        );
        assert!(mean > 0.0 && mean < max);
    }

    /// A replayed MEMS gets the adaptive velocity noise and the angle random walk floor; a
    /// simulated one neither; set keys win.
    #[test]
    fn a_replayed_mems_gets_the_adaptive_noise_and_the_angle_random_walk_floor() {
        let imu = ImuGrade::Mems.stats(100.0).unwrap();
        let ctx = |imu_replayed| ResolveContext {
            grade: ImuGrade::Mems,
            imu_replayed,
            ..Default::default()
        };
        let sim = IntegrationConfig::default()
            .resolve(&imu, &ctx(false))
            .unwrap();
        let rep = IntegrationConfig::default()
            .resolve(&imu, &ctx(true))
            .unwrap();
        assert!(!sim.adaptive_model_noise && rep.adaptive_model_noise);
        assert_eq!(sim.ekf.gyro_noise_psd_rad2ps, imu.gyro_noise_psd_rad2ps());
        assert!(imu.gyro_noise_psd_rad2ps() < REPLAYED_MEMS_GYRO_ARW_RAD_PER_SQRT_S.powi(2));
        assert_eq!(
            rep.ekf.gyro_noise_psd_rad2ps,
            REPLAYED_MEMS_GYRO_ARW_RAD_PER_SQRT_S.powi(2)
        );
        let mut set = IntegrationConfig {
            adaptive_model_noise: Some(false),
            ..Default::default()
        };
        set.ekf.gyro_noise_sigma_radps = Some(1e-4);
        let r = set.resolve(&imu, &ctx(true)).unwrap();
        assert!(!r.adaptive_model_noise);
        assert!((r.ekf.gyro_noise_psd_rad2ps - 1e-8 / 100.0).abs() < 1e-20);
    }
}
