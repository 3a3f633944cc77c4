//! Strapdown inertial mechanization in ECEF (Shatilov & Nagin 2012, eq. 5-10): the EKF's
//! prediction step for attitude, velocity and position.
//!
//! Frames: ECEF is WGS-84 Earth-centred Earth-fixed; body is the IMU frame (X forward,
//! Y right, Z down). `q_body_to_ecef` rotates body vectors into ECEF, `v_ecef = q * v_body`.
//! Units SI. The IMU input of one step is the pair of increments over `(t_{k-1}, t_k]`:
//! the integral of the measured inertial angular rate (`delta_angle_body_rad`) and of the
//! measured specific force (`delta_velocity_body_mps`), both in body axes. For rate samples
//! the front end forms the increment by the paper's trapezoid `rho_k = T/2 (Omega_k +
//! Omega_{k-1})` (eq. 7), so the increment form is the paper's eq. (7).
//!
//! One step (all terms to second order in the step `T`, the paper's 1 ms):
//! - attitude, eq. (5)-(7): `q_k = Delta*(omega_ie T) (x) q_{k-1} (x) Q(rho_k)`, with the
//!   optional previous-sample coning term `rho_k = dtheta_k + dtheta_{k-1} x dtheta_k / 12`;
//! - velocity, eq. (9)-(10) in increment form:
//!   `V_k = V_{k-1} + dV_sf + (g(X~) - 2 Omega_ie V_mid) T`, where the specific-force increment
//!   `dV_sf = C(q_{k-1}) [dv + dtheta x dv / 2 + sculling] - (T/2) Omega_ie C(q_{k-1}) dv`
//!   is what the paper's trapezoid `T/2 [C(q_k) A_k + C(q_{k-1}) A_{k-1}]` amounts to (the
//!   body's rotation over the interval, `dtheta x dv / 2`, and the Earth's, `-(T/2) Omega_ie`),
//!   and Coriolis and gravity are evaluated at the interval's midpoint;
//! - position: trapezoid `X_k = X_{k-1} + T/2 (V_k + V_{k-1})`.

use crate::attitude::{quat_about_z, quat_from_rotation_vector};
use nalgebra::{UnitQuaternion, Vector3};
use navbox_common::earth::{OMEGA_IE_RADPS, ecef_to_geodetic, geodetic_to_ecef, gravity_ecef};

/// Closer than this to the Earth's centre (m) the gravity model is singular; gravity is taken
/// as zero there so that a diverged state still yields finite numbers (detecting divergence is
/// the caller's job).
const MIN_GRAVITY_RADIUS_M: f64 = 1_000.0;

/// Navigation state of the mechanization.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavState {
    /// Position of the IMU in ECEF, m.
    pub pos_ecef_m: Vector3<f64>,
    /// Velocity of the IMU relative to the Earth, in ECEF axes, m/s (`V` of eq. 9).
    pub vel_ecef_mps: Vector3<f64>,
    /// Attitude: rotates body vectors into ECEF (`q_b^e` of eq. 5).
    pub q_body_to_ecef: UnitQuaternion<f64>,
}

/// IMU increments over one interval `(t_{k-1}, t_k]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuIncrement {
    /// Integral of the measured inertial angular rate over the interval, body axes, rad
    /// (`rho_k` of eq. 7 before the coning term).
    pub delta_angle_body_rad: Vector3<f64>,
    /// Integral of the measured specific force over the interval, body axes, m/s
    /// (`T/2 (A_k + A_{k-1})` of eq. 10 in body axes).
    pub delta_velocity_body_mps: Vector3<f64>,
    /// Interval length `T = t_k - t_{k-1}`, s.
    pub dt_s: f64,
}

/// Options of the mechanization. Both corrections default to on.
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct StrapdownConfig {
    /// Add the previous-sample coning term `dtheta_{k-1} x dtheta_k / 12` to the rotation
    /// vector of eq. (7).
    pub coning_correction: bool,
    /// Add the previous-sample sculling term
    /// `(dtheta_{k-1} x dv_k + dv_{k-1} x dtheta_k) / 12` to the velocity increment.
    pub sculling_correction: bool,
}

impl Default for StrapdownConfig {
    fn default() -> Self {
        StrapdownConfig {
            coning_correction: true,
            sculling_correction: true,
        }
    }
}

/// How gravity's position argument `X~` of eq. (10) is formed. The paper: "X~ is formed so as
/// to exclude vertical-channel instability".
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GravityHeight {
    /// Gravity at the INS position itself. The vertical channel is then free and unstable
    /// (error grows as `cosh(sqrt(2g/R) t)`, time constant ~570 s).
    Ins,
    /// Gravity at the INS latitude and longitude with the height replaced by this WGS-84
    /// ellipsoidal height, m (e.g. from GNSS or a barometer). Removes the positive feedback of
    /// height error through gravity.
    Reference(f64),
}

/// The strapdown mechanization: state plus the previous interval's increments (needed by the
/// coning and sculling terms). Stack-only, no allocation.
#[derive(Clone, Debug)]
pub struct Strapdown {
    state: NavState,
    config: StrapdownConfig,
    /// Rotation rate of the navigation frame relative to inertial space about ECEF Z, rad/s.
    /// `OMEGA_IE_RADPS` in service; tests set it to zero to exercise the attitude kernel in an
    /// inertial frame (gravity keeps its centrifugal term either way).
    earth_rate_radps: f64,
    prev_delta_angle_body_rad: Vector3<f64>,
    prev_delta_velocity_body_mps: Vector3<f64>,
    accel_ecef_mps2: Vector3<f64>,
}

impl Strapdown {
    /// Starts the mechanization at `initial` (ECEF position/velocity, body-to-ECEF attitude).
    /// The increment history is empty: the first step carries no coning/sculling term.
    pub fn new(initial: NavState, config: StrapdownConfig) -> Self {
        Self::with_earth_rate(initial, config, OMEGA_IE_RADPS)
    }

    /// As [`Strapdown::new`], with the frame rotation rate `earth_rate_radps` (rad/s, about
    /// ECEF Z) as a parameter; zero makes "ECEF" an inertial frame.
    fn with_earth_rate(initial: NavState, config: StrapdownConfig, earth_rate_radps: f64) -> Self {
        Strapdown {
            state: initial,
            config,
            earth_rate_radps,
            prev_delta_angle_body_rad: Vector3::zeros(),
            prev_delta_velocity_body_mps: Vector3::zeros(),
            accel_ecef_mps2: Vector3::zeros(),
        }
    }

    /// One prediction step over `inc.dt_s`, paper eq. (5)-(10) (see the module docs for the
    /// exact scheme). Zero allocation; finite input gives finite output.
    pub fn predict(&mut self, inc: &ImuIncrement, gravity_height: GravityHeight) {
        let dt_s = inc.dt_s;
        let dtheta = inc.delta_angle_body_rad;
        let dv = inc.delta_velocity_body_mps;
        let omega_ie_ecef_radps = Vector3::new(0.0, 0.0, self.earth_rate_radps);
        let NavState {
            pos_ecef_m: pos_prev,
            vel_ecef_mps: vel_prev,
            q_body_to_ecef: q_prev,
        } = self.state;

        // Attitude, eq. (5)-(7).
        let rho_body_rad = coning_rotation_vector(
            &self.prev_delta_angle_body_rad,
            &dtheta,
            self.config.coning_correction,
        );
        let q_new = quat_about_z(-self.earth_rate_radps * dt_s)
            * q_prev
            * quat_from_rotation_vector(&rho_body_rad);
        let q_new = UnitQuaternion::new_normalize(q_new.into_inner());

        // Specific-force increment in ECEF (the trapezoid term of eq. 10): body rotation over
        // the interval (dtheta x dv / 2, sculling) in the frame of t_{k-1}, then the Earth's
        // rotation over the interval to first order.
        let dv_comp_body_mps = compensated_delta_velocity_body(
            &self.prev_delta_angle_body_rad,
            &self.prev_delta_velocity_body_mps,
            &dtheta,
            &dv,
            self.config.sculling_correction,
        );
        let dv_raw_ecef_mps = q_prev * dv;
        let dv_sf_ecef_mps =
            q_prev * dv_comp_body_mps - omega_ie_ecef_radps.cross(&dv_raw_ecef_mps) * (0.5 * dt_s);

        // Gravity g(X~) at the interval's midpoint; Coriolis at the midpoint velocity
        // (predicted with Coriolis at V_{k-1}: the O(T^2) error of that prediction enters
        // multiplied by 2 omega_ie T, i.e. at O(T^3)).
        let pos_mid_ecef_m = pos_prev + vel_prev * (0.5 * dt_s);
        let g_ecef_mps2 = gravity_at(&pos_mid_ecef_m, gravity_height);
        let coriolis_prev_mps2 = -2.0 * omega_ie_ecef_radps.cross(&vel_prev);
        let vel_mid_ecef_mps =
            vel_prev + (dv_sf_ecef_mps + (g_ecef_mps2 + coriolis_prev_mps2) * dt_s) * 0.5;
        let coriolis_mid_mps2 = -2.0 * omega_ie_ecef_radps.cross(&vel_mid_ecef_mps);
        let dvel_ecef_mps = dv_sf_ecef_mps + (g_ecef_mps2 + coriolis_mid_mps2) * dt_s;
        let vel_new = vel_prev + dvel_ecef_mps;

        // Position: trapezoid.
        let pos_new = pos_prev + (vel_prev + vel_new) * (0.5 * dt_s);

        if dt_s > 0.0 {
            self.accel_ecef_mps2 = dvel_ecef_mps / dt_s;
        }
        self.state = NavState {
            pos_ecef_m: pos_new,
            vel_ecef_mps: vel_new,
            q_body_to_ecef: q_new,
        };
        self.prev_delta_angle_body_rad = dtheta;
        self.prev_delta_velocity_body_mps = dv;
    }

    /// The current navigation state (at `t_k` of the last step).
    pub fn state(&self) -> &NavState {
        &self.state
    }

    /// Replaces the navigation state (EKF correction). The increment history used by the
    /// coning and sculling terms is kept: it describes the IMU data, not the state.
    pub fn set_state(&mut self, s: NavState) {
        self.state = s;
    }

    /// Forgets the previous increments (after a gap in IMU data), so that the next step
    /// carries no coning/sculling term.
    pub fn reset_increment_history(&mut self) {
        self.prev_delta_angle_body_rad = Vector3::zeros();
        self.prev_delta_velocity_body_mps = Vector3::zeros();
    }

    /// The configuration in use.
    pub fn config(&self) -> &StrapdownConfig {
        &self.config
    }

    /// The paper's ECEF kinematic acceleration (eq. 9) averaged over the last interval,
    /// `A = C(q) A~ - 2 Omega_ie V + g(X~)` = `(V_k - V_{k-1}) / T`, m/s^2, ECEF axes.
    /// Zero before the first step with `dt_s > 0`; a step with `dt_s <= 0` leaves it unchanged.
    pub fn acceleration_ecef_mps2(&self) -> Vector3<f64> {
        self.accel_ecef_mps2
    }
}

/// Rotation vector of one interval, body axes, rad: `dtheta_k` plus, if `coning`, the
/// previous-sample coning term `dtheta_{k-1} x dtheta_k / 12` (eq. 7's `rho_k` refined).
fn coning_rotation_vector(
    prev_dtheta_rad: &Vector3<f64>,
    dtheta_rad: &Vector3<f64>,
    coning: bool,
) -> Vector3<f64> {
    if coning {
        dtheta_rad + prev_dtheta_rad.cross(dtheta_rad) / 12.0
    } else {
        *dtheta_rad
    }
}

/// Velocity increment in the body frame of `t_{k-1}`, m/s: `dv + dtheta x dv / 2` (rotation
/// compensation) plus, if `sculling`, `(dtheta_{k-1} x dv_k + dv_{k-1} x dtheta_k) / 12`.
fn compensated_delta_velocity_body(
    prev_dtheta_rad: &Vector3<f64>,
    prev_dv_mps: &Vector3<f64>,
    dtheta_rad: &Vector3<f64>,
    dv_mps: &Vector3<f64>,
    sculling: bool,
) -> Vector3<f64> {
    let mut out = dv_mps + dtheta_rad.cross(dv_mps) * 0.5;
    if sculling {
        out += (prev_dtheta_rad.cross(dv_mps) + prev_dv_mps.cross(dtheta_rad)) / 12.0;
    }
    out
}

/// Gravity `g(X~)` (J2 gravitation + centrifugal, ECEF, m/s^2) with `X~` formed from the ECEF
/// position `pos_ecef_m` according to `gravity_height`.
fn gravity_at(pos_ecef_m: &Vector3<f64>, gravity_height: GravityHeight) -> Vector3<f64> {
    let min_r2 = MIN_GRAVITY_RADIUS_M * MIN_GRAVITY_RADIUS_M;
    if pos_ecef_m.norm_squared() < min_r2 {
        return Vector3::zeros();
    }
    let x_tilde_ecef_m = match gravity_height {
        GravityHeight::Ins => *pos_ecef_m,
        GravityHeight::Reference(height_m) => {
            let mut geo = ecef_to_geodetic(pos_ecef_m);
            geo.height_m = height_m;
            geodetic_to_ecef(&geo)
        }
    };
    if x_tilde_ecef_m.norm_squared() < min_r2 {
        return Vector3::zeros();
    }
    gravity_ecef(&x_tilde_ecef_m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attitude::rotation_vector_from_quat;
    use core::f64::consts::PI;
    use nalgebra::{Matrix3, Rotation3};
    use navbox_common::earth::{Geodetic, c_ned_to_ecef, radius_meridian_m, radius_transverse_m};
    use navbox_common::units::{ARCMIN_TO_RAD, DEG_PER_H_TO_RADPS, G0_MPS2};

    const DT_S: f64 = 1e-3;

    // Test 1: stationary, ideal sensors, 600 s.
    const STATIONARY_DURATION_S: f64 = 600.0;
    const MAX_STATIONARY_POS_ERR_M: f64 = 0.01;
    const MAX_STATIONARY_VEL_ERR_MPS: f64 = 1e-4;
    const MAX_STATIONARY_ATT_ERR_RAD: f64 = 1e-3 * ARCMIN_TO_RAD;

    /// A body at rest in ECEF: its true state and its exact increments over `DT_S`.
    struct Site {
        geo: Geodetic,
        c_ned_to_ecef: Matrix3<f64>,
        truth: NavState,
        inc: ImuIncrement,
    }

    /// At rest at 55.75 N, 37.62 E, 200 m, level, heading `heading_deg`. The body rate is
    /// `C_e^b omega_ie` and the specific force `-C_e^b g(r)`, both constant, so the increments
    /// `C_e^b omega_ie T` and `-C_e^b g(r) T` are exact.
    fn site(heading_deg: f64) -> Site {
        let geo = Geodetic::from_degrees(55.75, 37.62, 200.0);
        let pos_ecef_m = geodetic_to_ecef(&geo);
        let c_ned_to_ecef = c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
        let c_body_to_ned =
            Rotation3::from_axis_angle(&Vector3::z_axis(), heading_deg.to_radians());
        let c_body_to_ecef = c_ned_to_ecef * c_body_to_ned.matrix();
        let q_body_to_ecef =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_body_to_ecef));
        let c_ecef_to_body = c_body_to_ecef.transpose();
        let inc = ImuIncrement {
            delta_angle_body_rad: c_ecef_to_body * Vector3::new(0.0, 0.0, OMEGA_IE_RADPS) * DT_S,
            delta_velocity_body_mps: -(c_ecef_to_body * gravity_ecef(&pos_ecef_m)) * DT_S,
            dt_s: DT_S,
        };
        Site {
            geo,
            c_ned_to_ecef,
            truth: NavState {
                pos_ecef_m,
                vel_ecef_mps: Vector3::zeros(),
                q_body_to_ecef,
            },
            inc,
        }
    }

    fn steps(duration_s: f64) -> usize {
        (duration_s / DT_S).round() as usize
    }

    /// Runs a stationary scenario with the given (possibly corrupted) increment.
    fn run_stationary(
        site: &Site,
        inc: &ImuIncrement,
        duration_s: f64,
        gh: GravityHeight,
    ) -> NavState {
        let mut sd = Strapdown::new(site.truth, StrapdownConfig::default());
        for _ in 0..steps(duration_s) {
            sd.predict(inc, gh);
        }
        *sd.state()
    }

    /// Errors of `s` against the site's truth in NED: position, velocity, attitude (rotation
    /// vector of `q_ins q_true^-1`).
    fn ned_errors(site: &Site, s: &NavState) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let c_ecef_to_ned = site.c_ned_to_ecef.transpose();
        let dpos = c_ecef_to_ned * (s.pos_ecef_m - site.truth.pos_ecef_m);
        let dvel = c_ecef_to_ned * (s.vel_ecef_mps - site.truth.vel_ecef_mps);
        let datt = c_ecef_to_ned
            * rotation_vector_from_quat(&(s.q_body_to_ecef * site.truth.q_body_to_ecef.inverse()));
        (dpos, dvel, datt)
    }

    fn horizontal(v: &Vector3<f64>) -> f64 {
        v.x.hypot(v.y)
    }

    #[test]
    fn stationary_ideal_sensors_do_not_drift() {
        let site = site(30.0);
        for gh in [GravityHeight::Ins, GravityHeight::Reference(200.0)] {
            let s = run_stationary(&site, &site.inc, STATIONARY_DURATION_S, gh);
            let (dpos, dvel, datt) = ned_errors(&site, &s);
            eprintln!(
                "stationary {gh:?}: pos {:.3e} m, vel {:.3e} m/s, att {:.3e} arcmin",
                dpos.norm(),
                dvel.norm(),
                datt.norm() / ARCMIN_TO_RAD
            );
            assert!(dpos.norm() < MAX_STATIONARY_POS_ERR_M, "{gh:?}: {dpos}");
            assert!(dvel.norm() < MAX_STATIONARY_VEL_ERR_MPS, "{gh:?}: {dvel}");
            assert!(datt.norm() < MAX_STATIONARY_ATT_ERR_RAD, "{gh:?}: {datt}");
        }
    }

    // Test 2: coning (ins-oracles.md), attitude kernel in an inertial frame.
    const CONE_HALF_ANGLE_RAD: f64 = PI / 180.0;
    const CONE_RATE_RADPS: f64 = 2.0 * PI * 10.0;
    const CONING_DURATION_S: f64 = 10.0;
    /// The drift is measured between two instants at the same cone phase (1 s and 10 s,
    /// whole cone periods) so that the periodic part of the error and the first step (which
    /// has no previous sample) drop out.
    const CONING_SLOPE_START_S: f64 = 1.0;
    const MAX_CONING_DRIFT_REL_ERR: f64 = 0.02;
    const MAX_CONING_DRIFT_CORRECTED_RADPS: f64 = 2e-8;

    /// Exact coning attitude, body to inertial.
    fn cone_q(t_s: f64) -> UnitQuaternion<f64> {
        let (s, c) = (0.5 * CONE_HALF_ANGLE_RAD).sin_cos();
        let (sp, cp) = (CONE_RATE_RADPS * t_s).sin_cos();
        UnitQuaternion::new_normalize(nalgebra::Quaternion::new(c, 0.0, s * cp, s * sp))
    }

    /// Exact integral over (t0, t1] of the coning body rate
    /// `w = [-2 W sin^2(b/2), -W sin b sin(W t), W sin b cos(W t)]`.
    fn cone_increment(t0_s: f64, t1_s: f64) -> Vector3<f64> {
        let w = CONE_RATE_RADPS;
        let sb = CONE_HALF_ANGLE_RAD.sin();
        let half = (0.5 * w * (t1_s - t0_s)).sin();
        let (sm, cm) = (0.5 * w * (t0_s + t1_s)).sin_cos();
        Vector3::new(
            -2.0 * w * (0.5 * CONE_HALF_ANGLE_RAD).sin().powi(2) * (t1_s - t0_s),
            -2.0 * sb * sm * half, // sin b (cos W t1 - cos W t0)
            2.0 * sb * cm * half,  // sin b (sin W t1 - sin W t0)
        )
    }

    /// Attitude drift about the cone axis (inertial X), rad/s.
    fn coning_drift_radps(coning_correction: bool) -> f64 {
        let initial = NavState {
            pos_ecef_m: site(0.0).truth.pos_ecef_m,
            vel_ecef_mps: Vector3::zeros(),
            q_body_to_ecef: cone_q(0.0),
        };
        let config = StrapdownConfig {
            coning_correction,
            sculling_correction: true,
        };
        let mut sd = Strapdown::with_earth_rate(initial, config, 0.0);
        let err_about_axis = |sd: &Strapdown, t_s: f64| {
            rotation_vector_from_quat(&(sd.state().q_body_to_ecef * cone_q(t_s).inverse())).x
        };
        let (k_start, k_end) = (steps(CONING_SLOPE_START_S), steps(CONING_DURATION_S));
        let mut err_start = 0.0;
        for k in 1..=k_end {
            let (t0, t1) = ((k - 1) as f64 * DT_S, k as f64 * DT_S);
            let inc = ImuIncrement {
                delta_angle_body_rad: cone_increment(t0, t1),
                delta_velocity_body_mps: Vector3::zeros(),
                dt_s: DT_S,
            };
            sd.predict(&inc, GravityHeight::Ins);
            if k == k_start {
                err_start = err_about_axis(&sd, t1);
            }
        }
        (err_about_axis(&sd, CONING_DURATION_S) - err_start)
            / (CONING_DURATION_S - CONING_SLOPE_START_S)
    }

    #[test]
    fn coning_drift_matches_oracle() {
        let w = CONE_RATE_RADPS;
        let expect = -w.powi(3) * CONE_HALF_ANGLE_RAD.powi(2) * DT_S.powi(2) / 12.0;
        assert!((expect + 6.29e-6).abs() < 0.01e-6, "{expect}");
        let uncorrected = coning_drift_radps(false);
        let corrected = coning_drift_radps(true);
        eprintln!(
            "coning drift: uncorrected {uncorrected:.4e} rad/s (law {expect:.4e}), corrected {corrected:.3e} rad/s"
        );
        assert!(
            ((uncorrected - expect) / expect).abs() < MAX_CONING_DRIFT_REL_ERR,
            "{uncorrected} vs {expect}"
        );
        assert!(
            corrected.abs() < MAX_CONING_DRIFT_CORRECTED_RADPS,
            "{corrected}"
        );
    }

    // Test 3: stationary error laws (ins-oracles.md table), 600 s, GravityHeight::Reference.
    const ERROR_LAW_DURATION_S: f64 = 600.0;
    const SITE_HEIGHT_M: f64 = 200.0;
    /// Measured vs law. The laws ignore Earth-rate coupling; compare magnitudes, which the
    /// Foucault rotation (~2 deg at 600 s) does not change to first order.
    const MAX_ERROR_LAW_REL_ERR: f64 = 0.01;
    /// Our law (local g and radius) vs the oracle's rounded table figures (g0, R = 6371 km).
    const MAX_LAW_VS_TABLE_REL_ERR: f64 = 0.002;
    const ACCEL_BIAS_MPS2: f64 = 1e-4 * G0_MPS2;
    const GYRO_BIAS_RADPS: f64 = 0.1 * DEG_PER_H_TO_RADPS;

    fn rel_err(measured: f64, expect: f64) -> f64 {
        ((measured - expect) / expect).abs()
    }

    /// Local gravity magnitude (m/s^2) and Schuler radius (Gaussian mean radius of curvature
    /// plus height, m) of the site; `omega_s^2 = g / R`.
    fn schuler(site: &Site) -> (f64, f64) {
        let g = gravity_ecef(&site.truth.pos_ecef_m).norm();
        let r = (radius_meridian_m(site.geo.lat_rad) * radius_transverse_m(site.geo.lat_rad))
            .sqrt()
            + site.geo.height_m;
        (g, r)
    }

    fn with_bias(
        inc: &ImuIncrement,
        gyro_radps: Vector3<f64>,
        accel_mps2: Vector3<f64>,
    ) -> ImuIncrement {
        ImuIncrement {
            delta_angle_body_rad: inc.delta_angle_body_rad + gyro_radps * inc.dt_s,
            delta_velocity_body_mps: inc.delta_velocity_body_mps + accel_mps2 * inc.dt_s,
            dt_s: inc.dt_s,
        }
    }

    #[test]
    fn horizontal_accel_bias_follows_schuler_law() {
        let site = site(30.0);
        let (g, r) = schuler(&site);
        let ws = (g / r).sqrt();
        let t = ERROR_LAW_DURATION_S;
        let b = ACCEL_BIAS_MPS2;
        let expect_pos = b / (ws * ws) * (1.0 - (ws * t).cos());
        let expect_vel = b / ws * (ws * t).sin();
        assert!(
            rel_err(expect_pos, 168.7) < MAX_LAW_VS_TABLE_REL_ERR,
            "{expect_pos}"
        );
        assert!(
            rel_err(expect_vel, 0.536) < MAX_LAW_VS_TABLE_REL_ERR,
            "{expect_vel}"
        );

        let inc = with_bias(&site.inc, Vector3::zeros(), Vector3::new(b, 0.0, 0.0));
        let s = run_stationary(&site, &inc, t, GravityHeight::Reference(SITE_HEIGHT_M));
        let (dpos, dvel, _) = ned_errors(&site, &s);
        let (pos, vel) = (horizontal(&dpos), horizontal(&dvel));
        eprintln!(
            "accel bias: pos {pos:.3} m (law {expect_pos:.3}), vel {vel:.4} m/s (law {expect_vel:.4})"
        );
        assert!(
            rel_err(pos, expect_pos) < MAX_ERROR_LAW_REL_ERR,
            "{pos} vs {expect_pos}"
        );
        assert!(
            rel_err(vel, expect_vel) < MAX_ERROR_LAW_REL_ERR,
            "{vel} vs {expect_vel}"
        );
    }

    #[test]
    fn horizontal_gyro_bias_follows_schuler_law() {
        let site = site(30.0);
        let (g, r) = schuler(&site);
        let ws = (g / r).sqrt();
        let t = ERROR_LAW_DURATION_S;
        let eps = GYRO_BIAS_RADPS;
        let expect_pos = r * eps * (t - (ws * t).sin() / ws);
        let expect_vel = r * eps * (1.0 - (ws * t).cos());
        assert!(
            rel_err(expect_pos, 166.6) < MAX_LAW_VS_TABLE_REL_ERR,
            "{expect_pos}"
        );
        assert!(
            rel_err(expect_vel, 0.818) < MAX_LAW_VS_TABLE_REL_ERR,
            "{expect_vel}"
        );

        let inc = with_bias(&site.inc, Vector3::new(eps, 0.0, 0.0), Vector3::zeros());
        let s = run_stationary(&site, &inc, t, GravityHeight::Reference(SITE_HEIGHT_M));
        let (dpos, dvel, _) = ned_errors(&site, &s);
        let (pos, vel) = (horizontal(&dpos), horizontal(&dvel));
        eprintln!(
            "gyro bias: pos {pos:.3} m (law {expect_pos:.3}), vel {vel:.4} m/s (law {expect_vel:.4})"
        );
        assert!(
            rel_err(pos, expect_pos) < MAX_ERROR_LAW_REL_ERR,
            "{pos} vs {expect_pos}"
        );
        assert!(
            rel_err(vel, expect_vel) < MAX_ERROR_LAW_REL_ERR,
            "{vel} vs {expect_vel}"
        );
    }

    #[test]
    fn vertical_gyro_bias_gives_linear_heading_error() {
        let site = site(30.0);
        let t = ERROR_LAW_DURATION_S;
        let eps = GYRO_BIAS_RADPS;
        let expect = eps * t;
        assert!(rel_err(expect / ARCMIN_TO_RAD, 1.0) < MAX_LAW_VS_TABLE_REL_ERR);

        let inc = with_bias(&site.inc, Vector3::new(0.0, 0.0, eps), Vector3::zeros());
        let s = run_stationary(&site, &inc, t, GravityHeight::Reference(SITE_HEIGHT_M));
        let (_, _, datt) = ned_errors(&site, &s);
        let heading = datt.z.abs();
        eprintln!(
            "vertical gyro bias: heading {:.5} arcmin (law {:.5})",
            heading / ARCMIN_TO_RAD,
            expect / ARCMIN_TO_RAD
        );
        assert!(
            rel_err(heading, expect) < MAX_ERROR_LAW_REL_ERR,
            "{heading} vs {expect}"
        );
    }

    #[test]
    fn vertical_channel_is_unstable_with_ins_height_and_open_with_reference() {
        let site = site(30.0);
        let t = ERROR_LAW_DURATION_S;
        let b = ACCEL_BIAS_MPS2;
        let g = gravity_ecef(&site.truth.pos_ecef_m).norm();
        let r = site.truth.pos_ecef_m.norm();
        let w = (2.0 * g / r).sqrt();
        let expect_ins = b / (w * w) * ((w * t).cosh() - 1.0);
        let expect_ref = 0.5 * b * t * t;

        let inc = with_bias(&site.inc, Vector3::zeros(), Vector3::new(0.0, 0.0, b));
        let (dpos_ins, _, _) =
            ned_errors(&site, &run_stationary(&site, &inc, t, GravityHeight::Ins));
        let (dpos_ref, _, _) = ned_errors(
            &site,
            &run_stationary(&site, &inc, t, GravityHeight::Reference(SITE_HEIGHT_M)),
        );
        let (dz_ins, dz_ref) = (dpos_ins.z.abs(), dpos_ref.z.abs());
        eprintln!(
            "vertical accel bias: Ins {dz_ins:.3} m (law {expect_ins:.3}), Reference {dz_ref:.3} m (law {expect_ref:.3})"
        );
        assert!(dz_ins > dz_ref * 1.05, "{dz_ins} vs {dz_ref}");
        assert!(
            rel_err(dz_ins, expect_ins) < MAX_ERROR_LAW_REL_ERR,
            "{dz_ins} vs {expect_ins}"
        );
        assert!(
            rel_err(dz_ref, expect_ref) < MAX_ERROR_LAW_REL_ERR,
            "{dz_ref} vs {expect_ref}"
        );
    }

    // A body at rest in inertial space (supported against gravitation): in ECEF it circles
    // the polar axis at 262 m/s, which exercises Coriolis, the centrifugal part of g, the
    // Earth-rotation terms of the attitude and velocity updates and the position trapezoid.
    const INERTIAL_REST_DURATION_S: f64 = 600.0;
    const MAX_INERTIAL_REST_POS_ERR_M: f64 = 1e-4;
    const MAX_INERTIAL_REST_VEL_ERR_MPS: f64 = 1e-6;
    /// Accumulated rounding of 600 000 Earth-rotation quaternion products (measured ~8e-12).
    const MAX_INERTIAL_REST_ATT_ERR_RAD: f64 = 1e-10;

    #[test]
    fn body_at_rest_in_inertial_space_is_tracked_exactly() {
        let site = site(30.0);
        let w_ecef = Vector3::new(0.0, 0.0, OMEGA_IE_RADPS);
        let r0 = site.truth.pos_ecef_m;
        let q0 = site.truth.q_body_to_ecef;
        // Inertial rate zero; specific force -gravitation, constant in inertial and body axes.
        let gravitation = navbox_common::earth::gravitation_ecef(&r0);
        let inc = ImuIncrement {
            delta_angle_body_rad: Vector3::zeros(),
            delta_velocity_body_mps: -(q0.inverse() * gravitation) * DT_S,
            dt_s: DT_S,
        };
        let initial = NavState {
            vel_ecef_mps: -w_ecef.cross(&r0),
            ..site.truth
        };
        let t = INERTIAL_REST_DURATION_S;
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -OMEGA_IE_RADPS * t);
        let r_true = rot * r0;
        let v_true = -w_ecef.cross(&r_true);
        let q_true = rot * q0;
        for gh in [GravityHeight::Ins, GravityHeight::Reference(SITE_HEIGHT_M)] {
            let mut sd = Strapdown::new(initial, StrapdownConfig::default());
            for _ in 0..steps(t) {
                sd.predict(&inc, gh);
            }
            let s = sd.state();
            let dpos = (s.pos_ecef_m - r_true).norm();
            let dvel = (s.vel_ecef_mps - v_true).norm();
            let datt = rotation_vector_from_quat(&(s.q_body_to_ecef * q_true.inverse())).norm();
            eprintln!(
                "inertial rest {gh:?}: pos {dpos:.3e} m, vel {dvel:.3e} m/s, att {datt:.3e} rad"
            );
            assert!(dpos < MAX_INERTIAL_REST_POS_ERR_M, "{gh:?}: {dpos}");
            assert!(dvel < MAX_INERTIAL_REST_VEL_ERR_MPS, "{gh:?}: {dvel}");
            assert!(datt < MAX_INERTIAL_REST_ATT_ERR_RAD, "{gh:?}: {datt}");
        }
    }

    // Test 4: quaternion kinematics, constant body rate about a fixed axis.
    const KINEMATICS_DURATION_S: f64 = 1.0;
    const MAX_KINEMATICS_ERR_RAD: f64 = 1e-12;

    #[test]
    fn constant_rate_matches_exact_rotation() {
        let site = site(30.0);
        let rate_body_radps = Vector3::new(0.3, -1.1, 2.0);
        let inc = ImuIncrement {
            delta_angle_body_rad: rate_body_radps * DT_S,
            delta_velocity_body_mps: site.inc.delta_velocity_body_mps,
            dt_s: DT_S,
        };
        for coning_correction in [false, true] {
            let config = StrapdownConfig {
                coning_correction,
                sculling_correction: true,
            };
            let mut sd = Strapdown::new(site.truth, config);
            for _ in 0..steps(KINEMATICS_DURATION_S) {
                sd.predict(&inc, GravityHeight::Ins);
            }
            // q(t) = exp(-omega_ie t / 2 about Z) q0 exp(w t / 2), built independently of the
            // kernel with nalgebra's axis-angle constructors.
            let t = KINEMATICS_DURATION_S;
            let exact = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -OMEGA_IE_RADPS * t)
                * site.truth.q_body_to_ecef
                * UnitQuaternion::from_scaled_axis(rate_body_radps * t);
            let err =
                rotation_vector_from_quat(&(sd.state().q_body_to_ecef * exact.inverse())).norm();
            eprintln!("constant rate (coning {coning_correction}): {err:.3e} rad");
            assert!(err < MAX_KINEMATICS_ERR_RAD, "{err}");
        }
    }

    // Test 5: the kinematic acceleration estimate at rest.
    const MAX_REST_ACCEL_MPS2: f64 = 1e-9;

    #[test]
    fn acceleration_at_rest_is_zero() {
        let site = site(30.0);
        for gh in [GravityHeight::Ins, GravityHeight::Reference(SITE_HEIGHT_M)] {
            let mut sd = Strapdown::new(site.truth, StrapdownConfig::default());
            for _ in 0..1000 {
                sd.predict(&site.inc, gh);
            }
            let a = sd.acceleration_ecef_mps2().norm();
            eprintln!("acceleration at rest {gh:?}: {a:.3e} m/s^2");
            assert!(a < MAX_REST_ACCEL_MPS2, "{gh:?}: {a}");
        }
    }

    // Sculling kernel: angular oscillation about X in phase with a linear one along Y
    // rectifies into a mean specific force along Z of A J1(phi0).
    const SCULL_ANGLE_RAD: f64 = 0.01;
    const SCULL_ACCEL_MPS2: f64 = 1.0;
    const SCULL_RATE_RADPS: f64 = 2.0 * PI * 10.0;
    const SCULL_DURATION_S: f64 = 1.0;
    const MAX_SCULL_REL_ERR_CORRECTED: f64 = 1e-5;

    /// Velocity (inertial frame, m/s) accumulated over `SCULL_DURATION_S` by the kernel.
    fn scull_velocity(sculling: bool) -> Vector3<f64> {
        let (w, phi0, a) = (SCULL_RATE_RADPS, SCULL_ANGLE_RAD, SCULL_ACCEL_MPS2);
        let mut vel = Vector3::zeros();
        let (mut prev_dth, mut prev_dv) = (Vector3::zeros(), Vector3::zeros());
        for k in 1..=steps(SCULL_DURATION_S) {
            let (t0, t1) = ((k - 1) as f64 * DT_S, k as f64 * DT_S);
            let half = (0.5 * w * DT_S).sin();
            let (sm, cm) = (0.5 * w * (t0 + t1)).sin_cos();
            let dth = Vector3::new(2.0 * phi0 * cm * half, 0.0, 0.0);
            let dv = Vector3::new(0.0, 2.0 * a / w * sm * half, 0.0);
            let rot_prev = Rotation3::from_axis_angle(&Vector3::x_axis(), phi0 * (w * t0).sin());
            vel += rot_prev
                * compensated_delta_velocity_body(&prev_dth, &prev_dv, &dth, &dv, sculling);
            (prev_dth, prev_dv) = (dth, dv);
        }
        vel
    }

    #[test]
    fn sculling_term_removes_rectification_error() {
        let x = SCULL_ANGLE_RAD;
        let j1 = x / 2.0 - x.powi(3) / 16.0 + x.powi(5) / 384.0;
        let expect_z = SCULL_ACCEL_MPS2 * j1 * SCULL_DURATION_S;
        let err_without = (scull_velocity(false).z - expect_z).abs() / expect_z;
        let err_with = (scull_velocity(true).z - expect_z).abs() / expect_z;
        eprintln!(
            "sculling rectification rel. error: without {err_without:.3e}, with {err_with:.3e}"
        );
        assert!(err_with < MAX_SCULL_REL_ERR_CORRECTED, "{err_with}");
        assert!(err_without > 10.0 * err_with, "{err_without} vs {err_with}");
    }

    #[test]
    fn degenerate_finite_input_gives_finite_output() {
        let site = site(30.0);
        let mut sd = Strapdown::new(site.truth, StrapdownConfig::default());
        let zero = ImuIncrement {
            delta_angle_body_rad: Vector3::zeros(),
            delta_velocity_body_mps: Vector3::zeros(),
            dt_s: 0.0,
        };
        let huge_angle = ImuIncrement {
            delta_angle_body_rad: Vector3::new(1e3, -2e3, 5.0),
            delta_velocity_body_mps: Vector3::new(1e3, 0.0, 0.0),
            dt_s: DT_S,
        };
        sd.predict(&zero, GravityHeight::Ins);
        sd.predict(&huge_angle, GravityHeight::Reference(0.0));
        // A (diverged) state at the Earth's centre and on the polar axis.
        for pos in [Vector3::zeros(), Vector3::new(0.0, 0.0, 6.4e6)] {
            sd.set_state(NavState {
                pos_ecef_m: pos,
                ..site.truth
            });
            for gh in [GravityHeight::Ins, GravityHeight::Reference(100.0)] {
                sd.predict(&site.inc, gh);
                sd.predict(&zero, gh);
            }
        }
        let s = sd.state();
        assert!(s.pos_ecef_m.iter().all(|v| v.is_finite()));
        assert!(s.vel_ecef_mps.iter().all(|v| v.is_finite()));
        assert!(s.q_body_to_ecef.coords.iter().all(|v| v.is_finite()));
        assert!(sd.acceleration_ecef_mps2().iter().all(|v| v.is_finite()));
        assert!((s.q_body_to_ecef.norm() - 1.0).abs() < 1e-15);
    }
}
