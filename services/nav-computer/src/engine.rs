//! The navigation engine: everything the nav computer computes, without any transport, so a
//! test, a replay or a Monte Carlo drives it directly.
//!
//! Issue scope (foundation): free-inertial navigation. Each IMU sample is validated and
//! passed to the strapdown prediction (paper eq. 5-10); GNSS PVTs are validated and counted
//! and their height feeds the gravity model (the paper's measure against vertical-channel
//! instability, `gravity_height = "gnss"`), but they do not correct the solution yet (the
//! 27-state EKF of the next issue does).

use crate::integrated::{
    IntegratedNav, IntegrationConfig, PositionFusion, ResolveContext, ResolvedIntegration,
};
use crate::measurement_update::GnssUpdate;
use crate::strapdown::{GravityHeight, ImuIncrement, NavState, Strapdown, StrapdownConfig};
use nalgebra::{UnitQuaternion, Vector3};
use navbox_common::config::ConfigError;
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
use navbox_common::imu_grade::ImuStats;
use navbox_common::units::ARCMIN_TO_RAD;
use navbox_protocol::{
    Aiding, GnssObservables, GnssPvt, ImuSample, NavSolution, aiding_flags, nav_mode, pvt_flags,
};
use serde::{Deserialize, Serialize};

/// Where the height for the gravity model comes from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GravityHeightSource {
    /// The latest valid GNSS height (the initial height until the first PVT): the vertical
    /// channel is no longer unstable.
    #[default]
    Gnss,
    /// The initial height throughout (for vehicles that stay at one height).
    Initial,
    /// The INS's own height: the free, unstable vertical channel (time constant ~570 s).
    Ins,
}

/// Which navigation the nav computer runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FilterKind {
    /// The paper's 27-state EKF with GNSS velocity updates and the position loop.
    #[default]
    Ekf,
    /// Strapdown only: GNSS feeds nothing but the gravity height.
    FreeInertial,
}

/// Initial navigation errors added to the truth at t = 0 by the launcher (local NED frame and
/// body roll/pitch/yaw), so the nav computer starts from an imperfect state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialError {
    #[serde(default)]
    pub pos_ned_m: [f64; 3],
    #[serde(default)]
    pub vel_ned_mps: [f64; 3],
    /// Attitude error as a small rotation about local north, east, down, arcmin.
    #[serde(default)]
    pub att_ned_arcmin: [f64; 3],
}

/// `[nav]` section of a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavConfig {
    /// Aiding output rate to the receiver, Hz (default 100).
    #[serde(default = "default_aiding_rate")]
    pub aiding_rate_hz: f64,
    /// Navigation solution output rate, Hz (default 100).
    #[serde(default = "default_solution_rate")]
    pub solution_rate_hz: f64,
    /// Declared latency of the aiding link, s (> 0; the lockstep look-ahead of the receiver
    /// over the nav computer). Default 1 ms.
    #[serde(default = "default_aiding_delay")]
    pub aiding_delay_s: f64,
    /// `"ekf"` (default) or `"free-inertial"`.
    #[serde(default)]
    pub filter: FilterKind,
    /// Free-inertial only: where gravity's height comes from.
    #[serde(default)]
    pub gravity_height: GravityHeightSource,
    /// EKF and position loop settings.
    #[serde(default)]
    pub integration: IntegrationConfig,
    /// Mechanization options, of the free-inertial strapdown and of the EKF's prediction
    /// alike (the only place they are set).
    #[serde(default)]
    pub strapdown: StrapdownConfig,
    #[serde(default)]
    pub initial_error: InitialError,
    /// How GNSS corrects the filter: `"pvt"` (default, the paper's), `"measurements"`
    /// (each pseudorange and range rate, with the receiver clock as states) or `"auto"`
    /// (measurements when the receiver has no fix, below 4 satellites). See
    /// [`crate::measurement_update`].
    #[serde(default)]
    pub gnss_update: GnssUpdate,
}

fn default_aiding_rate() -> f64 {
    100.0
}
fn default_solution_rate() -> f64 {
    100.0
}
fn default_aiding_delay() -> f64 {
    0.001
}

impl Default for NavConfig {
    fn default() -> Self {
        NavConfig {
            aiding_rate_hz: default_aiding_rate(),
            solution_rate_hz: default_solution_rate(),
            aiding_delay_s: default_aiding_delay(),
            filter: FilterKind::default(),
            gravity_height: GravityHeightSource::default(),
            integration: IntegrationConfig::default(),
            strapdown: StrapdownConfig::default(),
            initial_error: InitialError::default(),
            gnss_update: GnssUpdate::default(),
        }
    }
}

/// The nav computer's configuration, resolved once from the scenario by
/// [`NavConfig::resolve`]: every value concrete and each in one place. The IMU rate is
/// `imu.rate_hz`, the mechanization options are `nav.strapdown` (for the free-inertial
/// strapdown and the EKF alike), the filter's noise and initial sigmas follow `[imu]` unless
/// overridden under `nav.integration.ekf` / `nav.integration.initial_sigmas`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResolvedNavConfig {
    /// IMU sample rate, Hz (`imu.rate_hz`): output decimation, the filter's history and
    /// snapshot grid.
    pub imu_rate_hz: f64,
    /// Aiding output rate, Hz (at most `imu_rate_hz`; a time grid, need not divide it).
    pub aiding_rate_hz: f64,
    /// Navigation solution output rate, Hz (at most `imu_rate_hz`; a time grid).
    pub solution_rate_hz: f64,
    pub filter: FilterKind,
    pub gravity_height: GravityHeightSource,
    pub strapdown: StrapdownConfig,
    pub integration: ResolvedIntegration,
    #[serde(default)]
    pub gnss_update: GnssUpdate,
}

impl NavConfig {
    /// Validates the section and resolves it for an IMU with the statistics `imu`
    /// (`imu.rate_hz` and the error statistics of `[imu]`, noise per sample at that rate).
    /// Output periods must be whole numbers of IMU samples. Errors name the full key
    /// (`nav.<key>`, `nav.integration.<key>`, `nav.integration.ekf.<key>`, ...).
    pub fn resolve(&self, imu: &ImuStats) -> Result<ResolvedNavConfig, ConfigError> {
        self.resolve_with(imu, &ResolveContext::default())
    }

    /// [`NavConfig::resolve`] with what the grade- and source-dependent defaults need
    /// (`nav.integration.alignment = "auto"`, the INS model error by `imu.grade`).
    pub fn resolve_with(
        &self,
        imu: &ImuStats,
        ctx: &ResolveContext,
    ) -> Result<ResolvedNavConfig, ConfigError> {
        let imu_rate_hz = imu.rate_hz;
        let err = |k: &str, p: String| Err(ConfigError::new("scenario", format!("nav.{k}"), p));
        for (k, v) in [
            ("aiding_rate_hz", self.aiding_rate_hz),
            ("solution_rate_hz", self.solution_rate_hz),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= imu_rate_hz) {
                return err(
                    k,
                    format!("must be in (0, imu.rate_hz = {imu_rate_hz}], got {v}"),
                );
            }
            // No divisor rule: the output grids are set by time (the first sample at or
            // after each grid time), so any rate up to the IMU's own is served.
        }
        if !(self.aiding_delay_s.is_finite()
            && self.aiding_delay_s >= 1e-6
            && self.aiding_delay_s <= 1.0)
        {
            return err(
                "aiding_delay_s",
                format!(
                    "must be in [1e-6, 1] s (never zero: it is a physical latency), got {}",
                    self.aiding_delay_s
                ),
            );
        }
        let integration = self.integration.resolve(imu, ctx)?;
        if self.gnss_update != GnssUpdate::Pvt && integration.position_fusion == PositionFusion::Ekf
        {
            // The measurement-level update keeps its position (and the receiver clock) in
            // the loop: position states in the EKF are the PVT-level update's.
            return err(
                "integration.position_fusion",
                format!(
                    "\"ekf\" needs nav.gnss_update = \"pvt\" (the measurement-level update keeps \
                     the position in the loop), got nav.gnss_update = \"{}\"",
                    self.gnss_update.name()
                ),
            );
        }
        let e = &self.initial_error;
        for (k, v) in [
            ("pos_ned_m", e.pos_ned_m),
            ("vel_ned_mps", e.vel_ned_mps),
            ("att_ned_arcmin", e.att_ned_arcmin),
        ] {
            if v.iter().any(|x| !x.is_finite()) {
                return err(
                    &format!("initial_error.{k}"),
                    format!("values must be finite, got {v:?}"),
                );
            }
        }
        Ok(ResolvedNavConfig {
            imu_rate_hz,
            aiding_rate_hz: self.aiding_rate_hz,
            solution_rate_hz: self.solution_rate_hz,
            filter: self.filter,
            gravity_height: self.gravity_height,
            strapdown: self.strapdown,
            integration,
            gnss_update: self.gnss_update,
        })
    }
}

/// The initial state handed to the nav computer (truth at t = 0 plus `initial_error`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialState {
    pub pos_ecef_m: [f64; 3],
    pub vel_ecef_mps: [f64; 3],
    /// `[w, x, y, z]`
    pub q_body_to_ecef: [f64; 4],
}

impl InitialState {
    /// Apply `err` to a true state.
    pub fn with_error(
        pos: Vector3<f64>,
        vel: Vector3<f64>,
        q: UnitQuaternion<f64>,
        err: &InitialError,
    ) -> Self {
        let geo = ecef_to_geodetic(&pos);
        let c = c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
        let p = pos + c * Vector3::from(err.pos_ned_m);
        let v = vel + c * Vector3::from(err.vel_ned_mps);
        let rot_ned = Vector3::from(err.att_ned_arcmin) * ARCMIN_TO_RAD;
        let dq = UnitQuaternion::from_scaled_axis(c * rot_ned);
        let q = dq * q;
        InitialState {
            pos_ecef_m: p.into(),
            vel_ecef_mps: v.into(),
            q_body_to_ecef: [q.w, q.i, q.j, q.k],
        }
    }

    pub fn nav_state(&self) -> NavState {
        let [w, x, y, z] = self.q_body_to_ecef;
        NavState {
            pos_ecef_m: Vector3::from(self.pos_ecef_m),
            vel_ecef_mps: Vector3::from(self.vel_ecef_mps),
            q_body_to_ecef: UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
        }
    }
}

pub use navbox_common::service::Rejection;

/// Plausibility bounds of an IMU sample: beyond them the sample is refused as
/// `implausible` (a corrupt value, not a manoeuvre). Far above any navigation, tactical or
/// MEMS sensor's range (2000 deg/s, 100 g are typical full scales), so they never cut a real
/// measurement.
pub const MAX_ANGULAR_RATE_RADPS: f64 = 100.0;
pub const MAX_SPECIFIC_FORCE_MPS2: f64 = 2000.0;

/// Least velocity sigma a re-initialised EKF starts with, m/s (see
/// `IntegratedNav::confirm_first_fix`): a confirmed fix may still be a few tenths of m/s
/// off while the receiver settles; the next fixes correct that in a few updates.
pub const REINIT_VEL_SIGMA_MPS: f64 = 0.5;

/// Per-sample acceleration history for the acceleration and jerk fit (fixed size, no
/// allocation): JERK_SPAN + 1 samples, 11 ms at 1 kHz.
const JERK_SPAN: usize = 10;

/// Least-squares quadratic `a(tau) = c0 + c1 tau + c2 tau^2` through (time ns, acceleration)
/// samples, `tau` from `t_eval`: returns `(c0, c1)`, the acceleration and jerk at `t_eval`.
/// None if the samples do not determine a quadratic (fewer than three distinct times).
fn fit_acceleration_and_jerk(
    samples: impl Iterator<Item = (u64, Vector3<f64>)>,
    t_eval_ns: u64,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    // One column per axis.
    let mut rhs = nalgebra::Matrix3::<f64>::zeros();
    for (ti, ai) in samples {
        let tau = (ti as f64 - t_eval_ns as f64) * 1e-9;
        let b = Vector3::new(1.0, tau, tau * tau);
        m += b * b.transpose();
        rhs += b * ai.transpose();
    }
    let c = m.try_inverse()? * rhs;
    Some((
        c.row(0).transpose().into_owned(),
        c.row(1).transpose().into_owned(),
    ))
}

enum Core {
    Free(Strapdown),
    Integrated(Box<IntegratedNav>),
}

/// The navigation engine (free-inertial or integrated).
pub struct NavEngine {
    cfg: ResolvedNavConfig,
    core: Core,
    initial_height_m: f64,
    gnss_height_m: Option<f64>,
    last_imu_t_ns: Option<u64>,
    last_gnss_t_ns: Option<u64>,
    /// The latest accepted PVT with a fix: the solution while the filter aligns.
    last_fix: Option<GnssPvt>,
    /// Ring of the last JERK_SPAN+1 per-sample ECEF accelerations and their times.
    acc_ring: [(u64, Vector3<f64>); JERK_SPAN + 1],
    acc_count: usize,
    pub imu_accepted: u64,
    pub gnss_accepted: u64,
    /// PVTs without a fix (a receiver outage: not a bad input).
    pub gnss_no_fix: u64,
    /// Gaps in the IMU stream bridged by holding the rates of the sample after the gap.
    pub imu_gaps_bridged: u64,
    /// Re-initialisation in progress ([`NavEngine::reinitialise`]): waiting for the first
    /// valid GNSS fix after an IMU sample.
    awaiting_gnss: bool,
    /// Epoch of the GNSS fix the last re-initialisation took position and velocity from, ns.
    pub reinitialised_at_ns: Option<u64>,
    /// See [`NavEngine::set_deferred_covariance`].
    cfg_defer_covariance: bool,
    /// Re-initialisations started.
    pub reinitialisations: u64,
}

/// A fix at most this old (1 s) is the solution while the filter aligns, ns.
pub const ALIGNING_MAX_FIX_AGE_NS: u64 = 1_000_000_000;

impl NavEngine {
    pub fn new(cfg: &ResolvedNavConfig, init: &InitialState) -> Self {
        let state = init.nav_state();
        let initial_height_m = ecef_to_geodetic(&state.pos_ecef_m).height_m;
        NavEngine {
            cfg: cfg.clone(),
            core: match cfg.filter {
                FilterKind::FreeInertial => Core::Free(Strapdown::new(state, cfg.strapdown)),
                FilterKind::Ekf => Core::Integrated(Box::new({
                    let mut i =
                        IntegratedNav::new(&cfg.integration, state, cfg.strapdown, cfg.imu_rate_hz);
                    i.set_gnss_update(cfg.gnss_update);
                    i
                })),
            },
            initial_height_m,
            gnss_height_m: None,
            last_imu_t_ns: None,
            last_gnss_t_ns: None,
            last_fix: None,
            acc_ring: [(0, Vector3::zeros()); JERK_SPAN + 1],
            acc_count: 0,
            imu_accepted: 0,
            gnss_accepted: 0,
            gnss_no_fix: 0,
            imu_gaps_bridged: 0,
            awaiting_gnss: false,
            reinitialised_at_ns: None,
            cfg_defer_covariance: false,
            reinitialisations: 0,
        }
    }

    /// Start again from `start` and re-initialise from GNSS: after a restart of the nav
    /// computer (`start`: its last checkpoint) or of the IMU front-end (`start`: the
    /// current state), when the samples of the gap are missing and extrapolating over it
    /// would be a guess. The state's history and filter are dropped; the attitude of
    /// `start` is kept, its position and velocity are only a guess that the first valid
    /// GNSS fix after the next IMU sample replaces (EKF: the filter starts there as at
    /// scenario time 0, eq. 11; free-inertial: the strapdown takes the fix's position and
    /// velocity). Counters are kept. Never called in lockstep, so determinism is untouched.
    pub fn reinitialise(&mut self, start: &InitialState) {
        let counters = (
            self.imu_accepted,
            self.gnss_accepted,
            self.gnss_no_fix,
            self.imu_gaps_bridged,
            self.reinitialisations,
            self.gnss_height_m,
        );
        let defer = self.cfg_defer_covariance;
        *self = NavEngine::new(&self.cfg, start);
        self.cfg_defer_covariance = defer;
        (
            self.imu_accepted,
            self.gnss_accepted,
            self.gnss_no_fix,
            self.imu_gaps_bridged,
            self.reinitialisations,
            self.gnss_height_m,
        ) = counters;
        self.reinitialisations += 1;
        self.awaiting_gnss = true;
        if let Core::Integrated(i) = &mut self.core {
            i.confirm_first_fix(REINIT_VEL_SIGMA_MPS);
            i.set_deferred_covariance(self.cfg_defer_covariance);
        }
    }

    /// Leave each IMU sample's covariance work to [`NavEngine::complete_prediction`] (see
    /// `IntegratedNav::set_deferred_covariance`): the service calls it once the aiding of
    /// the sample is published.
    pub fn set_deferred_covariance(&mut self, on: bool) {
        self.cfg_defer_covariance = on;
        if let Core::Integrated(i) = &mut self.core {
            i.set_deferred_covariance(on);
        }
    }

    /// The deferred covariance work of the last IMU sample, if any.
    pub fn complete_prediction(&mut self) {
        if let Core::Integrated(i) = &mut self.core {
            i.complete_prediction();
        }
    }

    /// A re-initialisation is waiting for its GNSS fix.
    pub fn awaiting_gnss(&self) -> bool {
        self.awaiting_gnss
    }

    pub fn state(&self) -> &NavState {
        match &self.core {
            Core::Free(s) => s.state(),
            Core::Integrated(i) => i.state(),
        }
    }

    /// The integrated block, when the EKF runs.
    pub fn integrated(&self) -> Option<&IntegratedNav> {
        match &self.core {
            Core::Integrated(i) => Some(i),
            Core::Free(_) => None,
        }
    }

    fn predict(&mut self, t_ns: u64, inc: &ImuIncrement, gh: GravityHeight) {
        match &mut self.core {
            Core::Free(s) => s.predict(inc, gh),
            Core::Integrated(i) => i.on_imu(t_ns, inc),
        }
    }

    fn acceleration(&self) -> Vector3<f64> {
        match &self.core {
            Core::Free(s) => s.acceleration_ecef_mps2(),
            Core::Integrated(i) => i.acceleration_ecef_mps2(),
        }
    }

    /// Validate and apply one IMU sample (strapdown prediction). Zero allocation.
    pub fn on_imu(&mut self, s: &ImuSample) -> Result<(), Rejection> {
        let finite = s
            .delta_angle_body_rad
            .iter()
            .chain(&s.delta_velocity_body_mps)
            .all(|v| v.is_finite());
        if !finite {
            return Err(Rejection::NonFinite);
        }
        let t = s.header.t_valid_ns;
        let prev = self.last_imu_t_ns.unwrap_or(0);
        if self.last_imu_t_ns.is_some() && t <= prev {
            return Err(Rejection::NotMonotonic);
        }
        if s.interval_ns == 0 || s.interval_ns > 1_000_000_000 || (t - prev) < s.interval_ns / 2 {
            return Err(Rejection::BadInterval);
        }
        let dt_s = s.interval_ns as f64 * 1e-9;
        let rate = Vector3::from(s.delta_angle_body_rad).norm() / dt_s;
        let force = Vector3::from(s.delta_velocity_body_mps).norm() / dt_s;
        if rate > MAX_ANGULAR_RATE_RADPS || force > MAX_SPECIFIC_FORCE_MPS2 {
            return Err(Rejection::Implausible);
        }
        let inc = ImuIncrement {
            delta_angle_body_rad: Vector3::from(s.delta_angle_body_rad),
            delta_velocity_body_mps: Vector3::from(s.delta_velocity_body_mps),
            dt_s: s.interval_ns as f64 * 1e-9,
        };
        let gh = match self.cfg.gravity_height {
            GravityHeightSource::Gnss => {
                GravityHeight::Reference(self.gnss_height_m.unwrap_or(self.initial_height_m))
            }
            GravityHeightSource::Initial => GravityHeight::Reference(self.initial_height_m),
            GravityHeightSource::Ins => GravityHeight::Ins,
        };
        // A gap before this sample (lost or rejected samples): bridge it by holding this
        // sample's rates over the missing time, so time and gravity stay consistent.
        if let Some(p) = self.last_imu_t_ns {
            let missing = (t - p).saturating_sub(s.interval_ns);
            if missing > s.interval_ns / 2 {
                let k = missing as f64 / s.interval_ns as f64;
                let bridge = ImuIncrement {
                    delta_angle_body_rad: inc.delta_angle_body_rad * k,
                    delta_velocity_body_mps: inc.delta_velocity_body_mps * k,
                    dt_s: missing as f64 * 1e-9,
                };
                self.predict(p + missing, &bridge, gh);
                self.imu_gaps_bridged += 1;
            }
        }
        self.predict(t, &inc, gh);
        self.last_imu_t_ns = Some(t);
        // The strapdown's acceleration is the interval's mean velocity change: it is valid
        // at the middle of the interval, half a sample before `t`.
        self.acc_ring[self.acc_count % (JERK_SPAN + 1)] =
            (t - s.interval_ns / 2, self.acceleration());
        self.acc_count += 1;
        self.imu_accepted += 1;
        Ok(())
    }

    /// Validate and take one GNSS PVT: it corrects the integrated solution (EKF) and feeds
    /// the gravity height. A PVT without a fix is counted (`gnss_no_fix`), not refused.
    pub fn on_gnss(&mut self, p: &GnssPvt) -> Result<(), Rejection> {
        if p.flags & pvt_flags::VALID == 0 {
            self.gnss_no_fix += 1;
            return Ok(());
        }
        // Variances must be positive and below (1000 km)^2: a sigma of 1e30 is corrupt.
        let cov_ok = |c: &[f64; 9]| [c[0], c[4], c[8]].iter().all(|v| *v > 0.0 && *v < 1e12);
        let finite = p
            .pos_ecef_m
            .iter()
            .chain(&p.vel_ecef_mps)
            .chain(&p.pos_cov_ecef_m2)
            .chain(&p.vel_cov_ecef_m2ps2)
            .all(|v| v.is_finite());
        if !finite {
            return Err(Rejection::NonFinite);
        }
        if !cov_ok(&p.pos_cov_ecef_m2) || !cov_ok(&p.vel_cov_ecef_m2ps2) {
            return Err(Rejection::Implausible);
        }
        if self
            .last_gnss_t_ns
            .is_some_and(|t| p.header.t_valid_ns <= t)
        {
            return Err(Rejection::NotMonotonic);
        }
        if self.awaiting_gnss && self.last_imu_t_ns.is_none() {
            // Re-initialising and no IMU sample since: nothing to align the fix with yet.
            return Ok(());
        }
        self.last_gnss_t_ns = Some(p.header.t_valid_ns);
        self.gnss_height_m = Some(ecef_to_geodetic(&Vector3::from(p.pos_ecef_m)).height_m);
        self.gnss_accepted += 1;
        self.last_fix = Some(*p);
        match &mut self.core {
            Core::Integrated(i) => {
                match i.gnss_update() {
                    GnssUpdate::Pvt => i.on_gnss(p),
                    GnssUpdate::Auto => {
                        i.on_gnss(p);
                        i.clock_from_pvt(p);
                    }
                    // The PVT starts the filter (and its clock); then the measurements.
                    GnssUpdate::Measurements => {
                        if !i.running() {
                            i.on_gnss(p);
                        }
                        if i.clock().is_none() {
                            i.clock_from_pvt(p);
                        }
                    }
                }
                if self.awaiting_gnss && i.running() {
                    self.awaiting_gnss = false;
                    self.reinitialised_at_ns = Some(p.header.t_valid_ns);
                }
            }
            Core::Free(s) if self.awaiting_gnss => {
                // The fix is of the antenna: move it to the IMU with the configured lever arm.
                let st = *s.state();
                let l = Vector3::from(self.cfg.integration.lever_arm_body_m);
                let state = NavState {
                    pos_ecef_m: Vector3::from(p.pos_ecef_m) - st.q_body_to_ecef * l,
                    vel_ecef_mps: Vector3::from(p.vel_ecef_mps),
                    q_body_to_ecef: st.q_body_to_ecef,
                };
                *s = Strapdown::new(state, self.cfg.strapdown);
                self.awaiting_gnss = false;
                self.reinitialised_at_ns = Some(p.header.t_valid_ns);
            }
            Core::Free(_) => {}
        }
        Ok(())
    }

    /// Take one epoch's observables: fused satellite by satellite when `nav.gnss_update`
    /// asks for it (`"measurements"`; `"auto"`: only when the epoch has no valid fix of 4
    /// satellites or more, which the PVT then brings). Non-finite content is refused.
    pub fn on_observables(&mut self, o: &GnssObservables) -> Result<(), Rejection> {
        if !o.is_finite() {
            return Err(Rejection::NonFinite);
        }
        let Core::Integrated(i) = &mut self.core else {
            return Ok(());
        };
        let fuse = match i.gnss_update() {
            GnssUpdate::Pvt => false,
            GnssUpdate::Measurements => true,
            GnssUpdate::Auto => o.sats_in_fix < 4,
        };
        if fuse && !self.awaiting_gnss && self.last_imu_t_ns.is_some() {
            i.on_observables(o);
        }
        Ok(())
    }

    /// Kinematic acceleration (ECEF, m/s^2) and jerk (m/s^3) at the time of the last sample.
    ///
    /// Each sample's acceleration is the mean over its interval, valid half a sample
    /// earlier; a jerk taken as the chord over the span is valid half a span earlier still.
    /// Both lags matter to the aided loops: at the paper's 50 g/s they are 0.25 m/s^2 and
    /// 2.7 m/s^3 (fifty times the 5 mm/s^2 budget of tracking-oracle trap 2). So a quadratic
    /// is fitted by least squares to the last JERK_SPAN + 1 accelerations at their true
    /// times and evaluated, with its slope, at the last sample's time of validity.
    pub fn acceleration_and_jerk(&self) -> (Vector3<f64>, Vector3<f64>) {
        let n = self.acc_count.min(JERK_SPAN + 1);
        if n == 0 {
            return (Vector3::zeros(), Vector3::zeros());
        }
        let newest = self.acc_ring[(self.acc_count - 1) % (JERK_SPAN + 1)];
        let t_eval = self.last_imu_t_ns.unwrap_or(newest.0);
        if n < 3 {
            return (newest.1, Vector3::zeros());
        }
        fit_acceleration_and_jerk(
            (0..n).map(|k| self.acc_ring[(self.acc_count - 1 - k) % (JERK_SPAN + 1)]),
            t_eval,
        )
        .unwrap_or((newest.1, Vector3::zeros()))
    }

    /// The navigation solution at the last IMU sample. The free-inertial engine estimates no
    /// variances (reported as 0); the EKF reports its velocity and attitude variances, the
    /// position loop its position variance.
    pub fn solution(&self, imu_seq: u64) -> NavSolution {
        let s = self.state();
        let q = s.q_body_to_ecef;
        let mut m = NavSolution {
            imu_seq,
            pos_ecef_m: s.pos_ecef_m.into(),
            vel_ecef_mps: s.vel_ecef_mps.into(),
            q_body_to_ecef: [q.w, q.i, q.j, q.k],
            mode: nav_mode::FREE_INERTIAL,
            ..Default::default()
        };
        if let Core::Integrated(i) = &self.core {
            let t = self.last_imu_t_ns.unwrap_or(0);
            if !i.running()
                && let Some(p) = self.last_fix.filter(|p| {
                    p.header.t_valid_ns <= t && t - p.header.t_valid_ns <= ALIGNING_MAX_FIX_AGE_NS
                })
            {
                // Until the filter is aligned its inertial position is not a solution: the
                // GNSS fix is (of the antenna: without an attitude the lever arm cannot be
                // applied), carried to `t` with its velocity, with its own covariance.
                let dt_s = (t - p.header.t_valid_ns) as f64 * 1e-9;
                for k in 0..3 {
                    m.pos_ecef_m[k] = p.pos_ecef_m[k] + p.vel_ecef_mps[k] * dt_s;
                    m.vel_ecef_mps[k] = p.vel_ecef_mps[k];
                    m.pos_var_ecef_m2[k] =
                        p.pos_cov_ecef_m2[4 * k] + p.vel_cov_ecef_m2ps2[4 * k] * dt_s * dt_s;
                    m.vel_var_ecef_m2ps2[k] = p.vel_cov_ecef_m2ps2[4 * k];
                    m.att_var_ecef_rad2[k] = std::f64::consts::PI.powi(2);
                }
                m.mode = nav_mode::ALIGNING;
                m.header.t_valid_ns = t;
                return m;
            }
            m.mode = if !i.running() {
                nav_mode::INITIALISING
            } else if i.in_outage() {
                nav_mode::GNSS_OUTAGE
            } else {
                nav_mode::INTEGRATED
            };
            if let Some(ekf) = i.ekf() {
                let pv = ekf.velocity_covariance();
                let pa = ekf.attitude_covariance_ecef();
                let px = i.position_covariance();
                for k in 0..3 {
                    m.vel_var_ecef_m2ps2[k] = pv[(k, k)];
                    m.att_var_ecef_rad2[k] = pa[(k, k)];
                    m.pos_var_ecef_m2[k] = px[(k, k)];
                }
                m.gyro_bias_body_radps = ekf.gyro_bias_radps().into();
                m.accel_bias_body_mps2 = ekf.accel_bias_mps2().into();
            }
        }
        m.header.t_valid_ns = self.last_imu_t_ns.unwrap_or(0);
        m
    }

    /// Aiding for the receiver at the last IMU sample.
    pub fn aiding(&self, imu_seq: u64, imu_t_pub_mono_ns: u64) -> Aiding {
        let s = self.state();
        let (acc, jerk) = self.acceleration_and_jerk();
        // Of the antenna (lever arm applied to position and velocity; the lever-arm terms of
        // acceleration and jerk are neglected).
        let (pos, vel, flags) = match &self.core {
            Core::Integrated(i) if i.running() => {
                let (p, v) = i.antenna_kinematics();
                let valid = if i.aiding_ready() {
                    aiding_flags::VALID
                } else {
                    0
                };
                (p, v, valid | aiding_flags::INTEGRATED)
            }
            // Free inertial (no GNSS correction, or before the filter starts): never good
            // enough for the aided loops.
            _ => (s.pos_ecef_m, s.vel_ecef_mps, aiding_flags::FREE_INERTIAL),
        };
        let mut a = Aiding {
            imu_seq,
            imu_t_pub_mono_ns,
            pos_ecef_m: pos.into(),
            vel_ecef_mps: vel.into(),
            acc_ecef_mps2: acc.into(),
            jerk_ecef_mps3: jerk.into(),
            flags,
            ..Default::default()
        };
        if let Some(ekf) = self.integrated().and_then(|i| i.ekf()) {
            let pv = ekf.velocity_covariance();
            let px = self
                .integrated()
                .map(|i| i.position_covariance())
                .unwrap_or_default();
            for k in 0..3 {
                a.vel_var_ecef_m2ps2[k] = pv[(k, k)];
                a.pos_var_ecef_m2[k] = px[(k, k)];
            }
        }
        a.header.t_valid_ns = self.last_imu_t_ns.unwrap_or(0);
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_common::earth::{Geodetic, geodetic_to_ecef, gravity_ecef, omega_ie_ecef};
    use navbox_common::imu_grade::ImuGrade;
    use navbox_protocol::imu_flags;

    fn tactical() -> ImuStats {
        ImuGrade::Tactical.stats(1000.0).unwrap()
    }

    fn resolved() -> ResolvedNavConfig {
        NavConfig::default().resolve(&tactical()).unwrap()
    }

    #[test]
    fn position_fusion_is_the_loop_unless_chosen_and_ekf_needs_the_pvt_update() {
        let replayed = ResolveContext {
            imu_replayed: true,
            ..ResolveContext::default()
        };
        let fusion = |c: &NavConfig, ctx: &ResolveContext| {
            c.resolve_with(&tactical(), ctx)
                .map(|r| r.integration.position_fusion)
        };
        let mut c = NavConfig::default();
        for ctx in [ResolveContext::default(), replayed] {
            assert_eq!(fusion(&c, &ctx).unwrap(), PositionFusion::Loop);
        }
        c.integration.position_fusion = PositionFusion::Ekf;
        assert_eq!(fusion(&c, &replayed).unwrap(), PositionFusion::Ekf);
        // The measurement-level update refuses "ekf", by name.
        c.gnss_update = GnssUpdate::Auto;
        let e = fusion(&c, &replayed).unwrap_err().to_string();
        assert!(
            e.contains("nav.integration.position_fusion") && e.contains("auto"),
            "{e}"
        );
    }

    fn at_rest() -> (InitialState, Vector3<f64>, UnitQuaternion<f64>) {
        let p = geodetic_to_ecef(&Geodetic::from_degrees(55.75, 37.62, 200.0));
        let geo = ecef_to_geodetic(&p);
        let c = c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
        let q = UnitQuaternion::from_matrix(&c);
        (
            InitialState::with_error(p, Vector3::zeros(), q, &InitialError::default()),
            p,
            q,
        )
    }

    fn rest_sample(k: u64, p: &Vector3<f64>, q: &UnitQuaternion<f64>) -> ImuSample {
        let dt = 1e-3;
        let mut s = ImuSample {
            delta_angle_body_rad: (q.inverse() * omega_ie_ecef() * dt).into(),
            delta_velocity_body_mps: (q.inverse() * (-gravity_ecef(p)) * dt).into(),
            interval_ns: 1_000_000,
            flags: imu_flags::SIMULATED,
            ..Default::default()
        };
        s.header.t_valid_ns = k * 1_000_000;
        s
    }

    #[test]
    fn rejects_non_finite_duplicate_and_backwards_samples_without_touching_the_state() {
        let (init, p, q) = at_rest();
        let mut e = NavEngine::new(&resolved(), &init);
        assert_eq!(e.on_imu(&rest_sample(1, &p, &q)), Ok(()));
        let before = *e.state();
        let mut bad = rest_sample(2, &p, &q);
        bad.delta_velocity_body_mps[1] = f64::NAN;
        assert_eq!(e.on_imu(&bad), Err(Rejection::NonFinite));
        assert_eq!(
            e.on_imu(&rest_sample(1, &p, &q)),
            Err(Rejection::NotMonotonic)
        );
        let mut zero = rest_sample(2, &p, &q);
        zero.interval_ns = 0;
        assert_eq!(e.on_imu(&zero), Err(Rejection::BadInterval));
        assert_eq!(*e.state(), before);
        assert_eq!(e.on_imu(&rest_sample(2, &p, &q)), Ok(()));
        assert_eq!(e.imu_accepted, 2);
    }

    /// A missing sample at rest is bridged: the state matches an uninterrupted run.
    #[test]
    fn a_gap_is_bridged_so_time_and_gravity_stay_consistent() {
        let (init, p, q) = at_rest();
        let mut full = NavEngine::new(&resolved(), &init);
        let mut gappy = NavEngine::new(&resolved(), &init);
        for k in 1..=1000u64 {
            full.on_imu(&rest_sample(k, &p, &q)).unwrap();
            if k != 500 && k != 501 {
                gappy.on_imu(&rest_sample(k, &p, &q)).unwrap();
            }
        }
        assert_eq!(gappy.imu_gaps_bridged, 1);
        let d = (full.state().pos_ecef_m - gappy.state().pos_ecef_m).norm();
        let dv = (full.state().vel_ecef_mps - gappy.state().vel_ecef_mps).norm();
        assert!(d < 1e-9 && dv < 1e-9, "{d} m, {dv} m/s");
        // Without bridging, 2 ms of gravity would be missing: ~2e-2 m/s.
    }

    #[test]
    fn initial_error_is_applied_in_local_axes() {
        let (_, p, q) = at_rest();
        let err = InitialError {
            pos_ned_m: [0.0, 0.0, -10.0],
            vel_ned_mps: [1.0, 0.0, 0.0],
            att_ned_arcmin: [0.0, 0.0, 60.0],
        };
        let s = InitialState::with_error(p, Vector3::zeros(), q, &err).nav_state();
        let dh = ecef_to_geodetic(&s.pos_ecef_m).height_m - ecef_to_geodetic(&p).height_m;
        assert!((dh - 10.0).abs() < 1e-6, "{dh}");
        assert!((s.vel_ecef_mps.norm() - 1.0).abs() < 1e-12);
        assert!((s.q_body_to_ecef.angle_to(&q) - 1f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn jerk_of_a_linear_acceleration_ramp_is_its_slope() {
        let (init, _, _) = at_rest();
        let mut e = NavEngine::new(&resolved(), &init);
        for k in 0..=JERK_SPAN as u64 + 3 {
            e.acc_ring[e.acc_count % (JERK_SPAN + 1)] =
                (k * 1_000_000, Vector3::new(2.0 * k as f64 * 1e-3, 0.0, 0.0));
            e.acc_count += 1;
        }
        let (_, j) = e.acceleration_and_jerk();
        assert!((j.x - 2.0).abs() < 1e-9, "{j}");
    }

    fn fix(t_ns: u64, p: &Vector3<f64>, vel: [f64; 3]) -> GnssPvt {
        let mut f = GnssPvt {
            pos_ecef_m: (*p).into(),
            vel_ecef_mps: vel,
            flags: pvt_flags::VALID,
            fix_type: navbox_protocol::fix_type::FIX_3D,
            ..Default::default()
        };
        for k in [0, 4, 8] {
            f.pos_cov_ecef_m2[k] = 0.04;
            f.vel_cov_ecef_m2ps2[k] = 0.0025;
        }
        f.header.t_valid_ns = t_ns;
        f
    }

    /// A re-initialisation does not start on the fixes of a receiver in a transition (two
    /// fixes metres per second off, each with its usual small covariance) but on the first
    /// fix the INS confirms, and the filter then takes the good fixes in.
    #[test]
    fn a_reinitialisation_starts_on_a_confirmed_fix_not_on_a_transient() {
        let (init, p, q) = at_rest();
        let mut e = NavEngine::new(&resolved(), &init);
        let mut k = 0u64;
        // 20 ms of receiver delay: the fix of epoch E is taken at E + 20 ms.
        let mut run_to = |e: &mut NavEngine, ms: u64, fixes: &[(u64, [f64; 3])]| {
            while k < ms {
                k += 1;
                e.on_imu(&rest_sample(k, &p, &q)).unwrap();
                for (epoch_ms, v) in fixes {
                    if k == epoch_ms + 20 {
                        e.on_gnss(&fix(epoch_ms * 1_000_000, &p, *v)).unwrap();
                    }
                }
            }
        };
        let good = [0.0; 3];
        let before: Vec<(u64, [f64; 3])> = (1..20).map(|i| (i * 100, good)).collect();
        run_to(&mut e, 2000, &before);
        assert!(e.integrated().unwrap().running());
        let start = InitialState {
            vel_ecef_mps: [0.3, 0.0, 0.0],
            ..init
        };
        e.reinitialise(&start);
        assert!(e.awaiting_gnss());
        let after = [
            (2100, [1.5, 0.0, 0.5]),
            (2200, [0.7, 0.3, 0.2]),
            (2300, good),
            (2400, good),
            (2500, good),
            (2600, good),
            (2700, good),
        ];
        run_to(&mut e, 2800, &after);
        assert!(!e.awaiting_gnss());
        assert_eq!(e.reinitialised_at_ns, Some(2_400_000_000));
        let i = e.integrated().unwrap();
        assert_eq!(i.start_fixes_unconfirmed, 3);
        assert!(i.stats.vel_updates >= 3, "{:?}", i.stats);
        let v = e.state().vel_ecef_mps.norm();
        assert!(v < 0.05, "velocity after the re-initialisation {v} m/s");
        assert_eq!(e.reinitialisations, 1);
    }

    #[test]
    fn validation_names_keys() {
        let cfg = NavConfig {
            aiding_rate_hz: 3000.0,
            ..Default::default()
        };
        assert_eq!(
            cfg.resolve(&tactical()).unwrap_err().key,
            "nav.aiding_rate_hz"
        );
        let cfg = NavConfig {
            aiding_delay_s: 0.0,
            ..Default::default()
        };
        assert_eq!(
            cfg.resolve(&tactical()).unwrap_err().key,
            "nav.aiding_delay_s"
        );
        let mut cfg = NavConfig::default();
        cfg.initial_error.vel_ned_mps[1] = f64::NAN;
        assert_eq!(
            cfg.resolve(&tactical()).unwrap_err().key,
            "nav.initial_error.vel_ned_mps"
        );
        assert!(NavConfig::default().resolve(&tactical()).is_ok());
    }

    /// The aiding's acceleration and jerk from interval-mean accelerations: on the paper's
    /// 50 g, 1 rad/s sinusoid the fit at the last sample's time is within 1 mm/s^2 and
    /// 0.05 m/s^3 of the truth; the last sample and an 11-sample chord (what it replaced)
    /// are 0.24 m/s^2 and 2.7 m/s^3 off.
    #[test]
    fn acceleration_and_jerk_are_valid_at_the_last_sample() {
        let (a0, w, t_step) = (490.0, 1.0, 1e-3);
        let mean = |t: f64| a0 * ((w * (t - t_step)).cos() - (w * t).cos()) / (w * t_step);
        let (mut worst_a, mut worst_j, mut old_a, mut old_j) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for end in 100..2000u64 {
            let t_end_ns = end * 1_000_000;
            let samples = (0..=JERK_SPAN as u64).map(|k| {
                let t = (end - k) as f64 * t_step;
                (
                    t_end_ns - k * 1_000_000 - 500_000,
                    Vector3::new(mean(t), 0.0, 0.0),
                )
            });
            let (a, j) = fit_acceleration_and_jerk(samples, t_end_ns).unwrap();
            let t = end as f64 * t_step;
            worst_a = worst_a.max((a.x - a0 * (w * t).sin()).abs());
            worst_j = worst_j.max((j.x - a0 * w * (w * t).cos()).abs());
            old_a = old_a.max((mean(t) - a0 * (w * t).sin()).abs());
            let chord =
                (mean(t) - mean(t - JERK_SPAN as f64 * t_step)) / (JERK_SPAN as f64 * t_step);
            old_j = old_j.max((chord - a0 * w * (w * t).cos()).abs());
        }
        assert!(
            worst_a < 1e-3 && worst_j < 0.05,
            "fit: {worst_a} m/s^2, {worst_j} m/s^3"
        );
        assert!(old_a > 0.2 && old_j > 2.0, "old: {old_a} {old_j}");
    }
}
