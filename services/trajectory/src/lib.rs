//! Analytic vehicle trajectories in ECEF: exact truth at any time.
//!
//! Every trajectory is defined in the **fixed** (Earth-fixed, non-rotating with the vehicle)
//! local NED tangent frame of its start point `(lat0, lon0, h0)`:
//! `pos_ecef(t) = r0 + C_ned_to_ecef(lat0, lon0) d_ned(t)` exactly, and its attitude is given
//! as roll/pitch/yaw (aerospace ZYX Euler angles, body -> that fixed NED frame). Because the
//! frame is Earth-fixed, `omega_eb = omega_nb` follows from the Euler-angle rates in closed form.
//! Position, velocity, acceleration and jerk are closed-form derivatives; nothing is
//! differentiated numerically.
//!
//! Physics (paper eq. 9 form, ECEF): specific force
//! `f_b = C_e^b (a_e + 2 w_ie x v_e - g(r))` with `g = navbox_common::earth::gravity_ecef`
//! (J2 gravitation + centrifugal); inertial rate `omega_ib_b = omega_eb_b + C_e^b w_ie`.
//!
//! Body frame: X forward, Y right, Z down. `q_body_to_ecef`: `v_ecef = q * v_body`.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use navbox_common::earth::{self, Geodetic};
use serde::{Deserialize, Serialize};

mod profiles;

use profiles::{Aircraft, Car, PaperHd, Static};

/// Exact truth of a trajectory at one instant. All vectors SI; `_ecef` vectors in ECEF,
/// `_body` vectors in body axes (X forward, Y right, Z down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// Scenario time, s.
    pub t_s: f64,
    pub pos_ecef_m: Vector3<f64>,
    /// Velocity relative to the Earth, in ECEF axes (d/dt of `pos_ecef_m`), m/s.
    pub vel_ecef_mps: Vector3<f64>,
    /// d/dt of `vel_ecef_mps`, m/s^2.
    pub acc_ecef_mps2: Vector3<f64>,
    /// d/dt of `acc_ecef_mps2`, m/s^3.
    pub jerk_ecef_mps3: Vector3<f64>,
    /// Attitude, body -> ECEF: `v_ecef = q * v_body`.
    pub q_body_to_ecef: UnitQuaternion<f64>,
    /// Angular rate of the body relative to inertial space, body axes, rad/s (what a gyro
    /// triad measures).
    pub omega_ib_body_radps: Vector3<f64>,
    /// Specific force (non-gravitational acceleration), body axes, m/s^2 (what an
    /// accelerometer triad measures).
    pub specific_force_body_mps2: Vector3<f64>,
}

/// A trajectory: exact truth at any scenario time.
pub trait Trajectory: Send + Sync {
    /// Truth at scenario time `t_s` (s). Valid for any finite `t_s`, also negative.
    fn truth(&self, t_s: f64) -> TruthSample;
    /// The kind name, as in [`list`].
    fn name(&self) -> &'static str;
}

/// Configuration errors name the offending key (`trajectory.peak_accel_g: must be > 0`);
/// the type is the workspace's one.
pub use navbox_common::config::ConfigError;

/// Gauss-Legendre 6-node rule on [-1, 1]: (node, weight).
// Digits as tabulated (Abramowitz & Stegun 25.4.30); the last one rounds away in f64.
#[allow(clippy::excessive_precision)]
const GL6: [(f64, f64); 6] = [
    (-0.932_469_514_203_152_1, 0.171_324_492_379_170_3),
    (-0.661_209_386_466_264_5, 0.360_761_573_048_138_6),
    (-0.238_619_186_083_196_9, 0.467_913_934_572_691_0),
    (0.238_619_186_083_196_9, 0.467_913_934_572_691_0),
    (0.661_209_386_466_264_5, 0.360_761_573_048_138_6),
    (0.932_469_514_203_152_1, 0.171_324_492_379_170_3),
];

/// Longest sub-interval of the composite Gauss-Legendre rule, s. With 6 nodes the rule is
/// exact to degree 11; for the profiles here (spectral content below ~3 rad/s) the relative
/// error on a 0.05 s panel is ~(0.05*3)^12/12! < 1e-18.
const MAX_PANEL_S: f64 = 0.05;

/// Exact sensor increments over `(t0_s, t1_s]`: the integrals of `omega_ib_body_radps`
/// (rad) and of `specific_force_body_mps2` (m/s), by composite 6-node Gauss-Legendre
/// quadrature (panels <= 0.05 s). These are plain integrals of the body-axis signals (what
/// ideal rate-integrating sensors output), not rotation vectors: coning/sculling are left to
/// the strapdown algorithm. Returns zeros if `t1_s <= t0_s`.
pub fn true_increments(
    traj: &dyn Trajectory,
    t0_s: f64,
    t1_s: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let mut dtheta = Vector3::zeros();
    let mut dv = Vector3::zeros();
    if t1_s.partial_cmp(&t0_s) != Some(core::cmp::Ordering::Greater) {
        return (dtheta, dv);
    }
    let n = ((t1_s - t0_s) / MAX_PANEL_S).ceil().max(1.0) as usize;
    let h = (t1_s - t0_s) / n as f64;
    for i in 0..n {
        let mid = t0_s + (i as f64 + 0.5) * h;
        let mut pt = Vector3::zeros();
        let mut pv = Vector3::zeros();
        for (x, w) in GL6 {
            let s = traj.truth(mid + 0.5 * h * x);
            pt += w * s.omega_ib_body_radps;
            pv += w * s.specific_force_body_mps2;
        }
        dtheta += 0.5 * h * pt;
        dv += 0.5 * h * pv;
    }
    (dtheta, dv)
}

/// Which trajectory to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrajectoryKind {
    Static,
    PaperHd,
    Aircraft,
    /// Urban driving: stops, sharp turns (see `car` in [`list`]).
    Car,
}

impl TrajectoryKind {
    pub fn name(self) -> &'static str {
        match self {
            TrajectoryKind::Static => "static",
            TrajectoryKind::PaperHd => "paper-hd",
            TrajectoryKind::Aircraft => "aircraft",
            TrajectoryKind::Car => "car",
        }
    }
}

/// Trajectory configuration (`[trajectory]` section). Kind parameters are optional; an
/// unset one takes the default documented on it; setting a parameter of another kind is an
/// error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryConfig {
    /// `"static" | "paper-hd" | "aircraft" | "car"`.
    pub kind: TrajectoryKind,
    /// Start latitude, deg (default 55.75).
    #[serde(default = "default_lat_deg")]
    pub lat_deg: f64,
    /// Start longitude, deg (default 37.62).
    #[serde(default = "default_lon_deg")]
    pub lon_deg: f64,
    /// Start height above the WGS-84 ellipsoid, m (default 200).
    #[serde(default = "default_height_m")]
    pub height_m: f64,
    /// Heading (yaw about local down from north), deg (default 0). `static`: the heading;
    /// `paper-hd`: the centre of the yaw oscillation; `aircraft`: the mean track.
    #[serde(default)]
    pub heading_deg: f64,

    // --- paper-hd: d(t) = A sin(w t) u, w = jerk/acc, A = acc/w^2 ---
    /// paper-hd: peak acceleration, in g = 9.80665 m/s^2 (default 50).
    pub peak_accel_g: Option<f64>,
    /// paper-hd: peak jerk, g/s (default 50); omega = peak_jerk / peak_accel.
    pub peak_jerk_gps: Option<f64>,
    /// paper-hd: azimuth of the oscillation axis from north, deg (default 45).
    pub azimuth_deg: Option<f64>,
    /// paper-hd: elevation of the oscillation axis above the horizon, deg (default 30).
    pub elevation_deg: Option<f64>,
    /// paper-hd: roll = roll_amplitude sin(roll_omega t); default 20 deg.
    pub roll_amplitude_deg: Option<f64>,
    /// paper-hd: default 0.31 rad/s.
    pub roll_omega_radps: Option<f64>,
    /// paper-hd: pitch = pitch_amplitude sin(pitch_omega t); default 10 deg (must be < 80).
    pub pitch_amplitude_deg: Option<f64>,
    /// paper-hd: default 0.23 rad/s.
    pub pitch_omega_radps: Option<f64>,
    /// paper-hd: yaw = heading + yaw_amplitude sin(yaw_omega t); default 30 deg.
    pub yaw_amplitude_deg: Option<f64>,
    /// paper-hd: default 0.17 rad/s.
    pub yaw_omega_radps: Option<f64>,

    // --- aircraft: track frame (x along heading, y right, up):
    //     x = v t, y = A_w (1 - cos(w_w t)), up = A_c sin(w_c t) ---
    /// aircraft: along-track speed, m/s (default 120); car: cruise speed (default 12).
    pub speed_mps: Option<f64>,
    /// aircraft: lateral weave amplitude A_w, m (default 1600).
    pub weave_amplitude_m: Option<f64>,
    /// aircraft: weave angular frequency w_w, rad/s (default 0.04; period 157 s).
    pub weave_omega_radps: Option<f64>,
    /// aircraft: climb/descent amplitude A_c, m (default 100).
    pub climb_amplitude_m: Option<f64>,
    /// aircraft: climb angular frequency w_c, rad/s (default 0.02).
    pub climb_omega_radps: Option<f64>,

    // --- car: stop, accelerate, cruise a block, slow, turn 90 deg, ... (see `Car`) ---
    /// car: speed through the turns, m/s (default 5).
    pub turn_speed_mps: Option<f64>,
    /// car: length of each cruise at `speed_mps`, m (default 100).
    pub block_length_m: Option<f64>,
    /// car: duration of each stop, s (default 6; two stops per cycle, the first at t = 0).
    pub stop_s: Option<f64>,
    /// car: peak longitudinal acceleration and braking, m/s^2 (default 2).
    pub accel_mps2: Option<f64>,
    /// car: peak yaw rate in the turns, deg/s (default 45: a 90 deg turn in 4 s).
    pub turn_rate_dps: Option<f64>,
}

fn default_lat_deg() -> f64 {
    55.75
}
fn default_lon_deg() -> f64 {
    37.62
}
fn default_height_m() -> f64 {
    200.0
}

impl TrajectoryConfig {
    /// A configuration of `kind` with every other field at its default.
    pub fn new(kind: TrajectoryKind) -> Self {
        TrajectoryConfig {
            kind,
            lat_deg: default_lat_deg(),
            lon_deg: default_lon_deg(),
            height_m: default_height_m(),
            heading_deg: 0.0,
            peak_accel_g: None,
            peak_jerk_gps: None,
            azimuth_deg: None,
            elevation_deg: None,
            roll_amplitude_deg: None,
            roll_omega_radps: None,
            pitch_amplitude_deg: None,
            pitch_omega_radps: None,
            yaw_amplitude_deg: None,
            yaw_omega_radps: None,
            speed_mps: None,
            weave_amplitude_m: None,
            weave_omega_radps: None,
            climb_amplitude_m: None,
            climb_omega_radps: None,
            turn_speed_mps: None,
            block_length_m: None,
            stop_s: None,
            accel_mps2: None,
            turn_rate_dps: None,
        }
    }

    fn paper_hd_fields(&self) -> [(&'static str, Option<f64>); 10] {
        [
            ("peak_accel_g", self.peak_accel_g),
            ("peak_jerk_gps", self.peak_jerk_gps),
            ("azimuth_deg", self.azimuth_deg),
            ("elevation_deg", self.elevation_deg),
            ("roll_amplitude_deg", self.roll_amplitude_deg),
            ("roll_omega_radps", self.roll_omega_radps),
            ("pitch_amplitude_deg", self.pitch_amplitude_deg),
            ("pitch_omega_radps", self.pitch_omega_radps),
            ("yaw_amplitude_deg", self.yaw_amplitude_deg),
            ("yaw_omega_radps", self.yaw_omega_radps),
        ]
    }

    fn car_fields(&self) -> [(&'static str, Option<f64>); 5] {
        [
            ("turn_speed_mps", self.turn_speed_mps),
            ("block_length_m", self.block_length_m),
            ("stop_s", self.stop_s),
            ("accel_mps2", self.accel_mps2),
            ("turn_rate_dps", self.turn_rate_dps),
        ]
    }

    fn aircraft_fields(&self) -> [(&'static str, Option<f64>); 5] {
        [
            ("speed_mps", self.speed_mps),
            ("weave_amplitude_m", self.weave_amplitude_m),
            ("weave_omega_radps", self.weave_omega_radps),
            ("climb_amplitude_m", self.climb_amplitude_m),
            ("climb_omega_radps", self.climb_omega_radps),
        ]
    }

    /// Checks every key; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let key = |k: &str| format!("trajectory.{k}");
        let finite = |k: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(ConfigError::key(key(k), "must be finite"))
            }
        };
        finite("lat_deg", self.lat_deg)?;
        if self.lat_deg.abs() > 90.0 {
            return Err(ConfigError::key(key("lat_deg"), "must be within [-90, 90]"));
        }
        finite("lon_deg", self.lon_deg)?;
        finite("height_m", self.height_m)?;
        if !(-12_000.0..=1.0e7).contains(&self.height_m) {
            return Err(ConfigError::key(
                key("height_m"),
                "must be within [-12000, 1e7]",
            ));
        }
        finite("heading_deg", self.heading_deg)?;
        let kind = self.kind;
        let foreign =
            |fields: &[(&'static str, Option<f64>)], owner: &str| -> Result<(), ConfigError> {
                for (k, v) in fields {
                    if v.is_some() {
                        return Err(ConfigError::key(
                            key(k),
                            format!("is a parameter of kind `{owner}`, not of `{}`", kind.name()),
                        ));
                    }
                }
                Ok(())
            };
        for (k, v) in self
            .paper_hd_fields()
            .iter()
            .chain(self.aircraft_fields().iter())
            .chain(self.car_fields().iter())
        {
            if let Some(v) = v {
                finite(k, *v)?;
            }
        }
        match kind {
            TrajectoryKind::Static => {
                foreign(&self.paper_hd_fields(), "paper-hd")?;
                foreign(&self.aircraft_fields(), "aircraft")?;
                foreign(&self.car_fields(), "car")?;
            }
            TrajectoryKind::PaperHd => {
                foreign(&self.aircraft_fields(), "aircraft")?;
                foreign(&self.car_fields(), "car")?;
                PaperHd::from_config(self)?;
            }
            TrajectoryKind::Aircraft => {
                foreign(&self.paper_hd_fields(), "paper-hd")?;
                foreign(&self.car_fields(), "car")?;
                Aircraft::from_config(self)?;
            }
            TrajectoryKind::Car => {
                foreign(&self.paper_hd_fields(), "paper-hd")?;
                foreign(&self.aircraft_fields()[1..], "aircraft")?;
                Car::from_config(self)?;
            }
        }
        Ok(())
    }
}

/// Builds the configured trajectory (validates first).
pub fn build(cfg: &TrajectoryConfig) -> Result<Box<dyn Trajectory>, ConfigError> {
    cfg.validate()?;
    let origin = Geodetic::from_degrees(cfg.lat_deg, cfg.lon_deg, cfg.height_m);
    let heading_rad = cfg.heading_deg.to_radians();
    Ok(match cfg.kind {
        TrajectoryKind::Static => {
            Box::new(InLocalFrame::new("static", origin, Static { heading_rad }))
        }
        TrajectoryKind::PaperHd => Box::new(InLocalFrame::new(
            "paper-hd",
            origin,
            PaperHd::from_config(cfg)?,
        )),
        TrajectoryKind::Aircraft => Box::new(InLocalFrame::new(
            "aircraft",
            origin,
            Aircraft::from_config(cfg)?,
        )),
        TrajectoryKind::Car => Box::new(InLocalFrame::new("car", origin, Car::from_config(cfg)?)),
    })
}

/// The available trajectory kinds: (name, one-line description).
pub fn list() -> &'static [(&'static str, &'static str)] {
    &[
        ("static", "at rest, level, at heading_deg"),
        (
            "paper-hd",
            "the paper's high dynamics: sinusoid with 50 g peak acceleration and 50 g/s peak jerk along az 45 / el 30 deg, plus roll/pitch/yaw oscillations",
        ),
        (
            "aircraft",
            "120 m/s cruise with S-turns (+-28 deg heading, coordinated bank ~15 deg) and gentle climb/descent",
        ),
        (
            "car",
            "urban driving: stops, 12 m/s blocks, 90 deg turns at 5 m/s (45 deg/s peak yaw rate), 2 m/s^2",
        ),
    ]
}

/// Kinematics in the fixed local NED frame of the start point (all closed form).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct LocalState {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_mps: Vector3<f64>,
    pub acc_ned_mps2: Vector3<f64>,
    pub jerk_ned_mps3: Vector3<f64>,
    /// Roll, pitch, yaw (ZYX, body -> NED), rad.
    pub euler_rad: Vector3<f64>,
    /// Time derivatives of `euler_rad`, rad/s.
    pub euler_rate_radps: Vector3<f64>,
}

pub(crate) trait LocalProfile: Send + Sync {
    fn local(&self, t_s: f64) -> LocalState;
}

/// A local profile placed on the Earth at `origin`.
struct InLocalFrame<P> {
    name: &'static str,
    r0_ecef_m: Vector3<f64>,
    c_ned_to_ecef: Matrix3<f64>,
    q_ned_to_ecef: UnitQuaternion<f64>,
    profile: P,
}

impl<P: LocalProfile> InLocalFrame<P> {
    fn new(name: &'static str, origin: Geodetic, profile: P) -> Self {
        let c = earth::c_ned_to_ecef(origin.lat_rad, origin.lon_rad);
        InLocalFrame {
            name,
            r0_ecef_m: earth::geodetic_to_ecef(&origin),
            c_ned_to_ecef: c,
            q_ned_to_ecef: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                c,
            )),
            profile,
        }
    }
}

impl<P: LocalProfile> Trajectory for InLocalFrame<P> {
    fn truth(&self, t_s: f64) -> TruthSample {
        let l = self.profile.local(t_s);
        let c = &self.c_ned_to_ecef;
        let pos = self.r0_ecef_m + c * l.pos_ned_m;
        let vel = c * l.vel_ned_mps;
        let acc = c * l.acc_ned_mps2;
        let jerk = c * l.jerk_ned_mps3;
        let (roll, pitch, yaw) = (l.euler_rad.x, l.euler_rad.y, l.euler_rad.z);
        let (droll, dpitch, dyaw) = (
            l.euler_rate_radps.x,
            l.euler_rate_radps.y,
            l.euler_rate_radps.z,
        );
        let q_body_to_ned = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        let q = self.q_ned_to_ecef * q_body_to_ned;
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        // ZYX Euler kinematics: omega_nb_b = [dr - dy sp, dp cr + dy sr cp, -dp sr + dy cr cp].
        let omega_nb_body = Vector3::new(
            droll - dyaw * sp,
            dpitch * cr + dyaw * sr * cp,
            -dpitch * sr + dyaw * cr * cp,
        );
        let w_ie = earth::omega_ie_ecef();
        let omega_ib_body = omega_nb_body + q.inverse_transform_vector(&w_ie);
        let f_ecef = acc + 2.0 * w_ie.cross(&vel) - earth::gravity_ecef(&pos);
        TruthSample {
            t_s,
            pos_ecef_m: pos,
            vel_ecef_mps: vel,
            acc_ecef_mps2: acc,
            jerk_ecef_mps3: jerk,
            q_body_to_ecef: q,
            omega_ib_body_radps: omega_ib_body,
            specific_force_body_mps2: q.inverse_transform_vector(&f_ecef),
        }
    }

    fn name(&self) -> &'static str {
        self.name
    }
}

#[cfg(test)]
mod tests;
