//! The local (fixed NED frame) profiles, closed form with analytic derivatives.

use nalgebra::Vector3;
use navbox_common::units::G0_MPS2;

use crate::{ConfigError, LocalProfile, LocalState, TrajectoryConfig};

fn check(key: &str, ok: bool, msg: &str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::key(format!("trajectory.{key}"), msg))
    }
}

/// At rest, level, at a fixed heading.
pub(crate) struct Static {
    pub heading_rad: f64,
}

impl LocalProfile for Static {
    fn local(&self, _t_s: f64) -> LocalState {
        LocalState {
            euler_rad: Vector3::new(0.0, 0.0, self.heading_rad),
            ..LocalState::default()
        }
    }
}

/// One Euler-angle oscillation `centre + amplitude sin(omega t)`.
#[derive(Debug, Clone, Copy)]
struct Swing {
    centre_rad: f64,
    amplitude_rad: f64,
    omega_radps: f64,
}

impl Swing {
    fn at(&self, t_s: f64) -> (f64, f64) {
        let (s, c) = (self.omega_radps * t_s).sin_cos();
        (
            self.centre_rad + self.amplitude_rad * s,
            self.amplitude_rad * self.omega_radps * c,
        )
    }
}

/// The paper's high-dynamics sinusoid: `d(t) = A sin(w t) u` with `A w^2` = peak
/// acceleration and `A w^3` = peak jerk, plus roll/pitch/yaw sinusoids at incommensurate
/// frequencies. At t = 0: d = 0, attitude = (0, 0, heading), velocity = A w u.
pub(crate) struct PaperHd {
    amplitude_m: f64,
    omega_radps: f64,
    axis_ned: Vector3<f64>,
    roll: Swing,
    pitch: Swing,
    yaw: Swing,
}

impl PaperHd {
    pub(crate) fn from_config(cfg: &TrajectoryConfig) -> Result<Self, ConfigError> {
        let acc_g = cfg.peak_accel_g.unwrap_or(50.0);
        check("peak_accel_g", acc_g > 0.0, "must be > 0")?;
        let jerk_gps = cfg.peak_jerk_gps.unwrap_or(50.0);
        check("peak_jerk_gps", jerk_gps > 0.0, "must be > 0")?;
        let az = cfg.azimuth_deg.unwrap_or(45.0).to_radians();
        let el_deg = cfg.elevation_deg.unwrap_or(30.0);
        check(
            "elevation_deg",
            el_deg.abs() <= 90.0,
            "must be within [-90, 90]",
        )?;
        let el = el_deg.to_radians();
        let swing = |amp_key: &str, amp_deg: f64, w_key: &str, w: f64, centre: f64| {
            check(amp_key, amp_deg >= 0.0, "must be >= 0")?;
            check(w_key, w >= 0.0, "must be >= 0")?;
            Ok::<_, ConfigError>(Swing {
                centre_rad: centre,
                amplitude_rad: amp_deg.to_radians(),
                omega_radps: w,
            })
        };
        let roll = swing(
            "roll_amplitude_deg",
            cfg.roll_amplitude_deg.unwrap_or(20.0),
            "roll_omega_radps",
            cfg.roll_omega_radps.unwrap_or(0.31),
            0.0,
        )?;
        let pitch_deg = cfg.pitch_amplitude_deg.unwrap_or(10.0);
        check(
            "pitch_amplitude_deg",
            pitch_deg < 80.0,
            "must be < 80 (Euler-angle singularity at 90)",
        )?;
        let pitch = swing(
            "pitch_amplitude_deg",
            pitch_deg,
            "pitch_omega_radps",
            cfg.pitch_omega_radps.unwrap_or(0.23),
            0.0,
        )?;
        let yaw = swing(
            "yaw_amplitude_deg",
            cfg.yaw_amplitude_deg.unwrap_or(30.0),
            "yaw_omega_radps",
            cfg.yaw_omega_radps.unwrap_or(0.17),
            cfg.heading_deg.to_radians(),
        )?;
        let acc = acc_g * G0_MPS2;
        let omega = jerk_gps / acc_g;
        Ok(PaperHd {
            amplitude_m: acc / (omega * omega),
            omega_radps: omega,
            axis_ned: Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), -el.sin()),
            roll,
            pitch,
            yaw,
        })
    }
}

impl LocalProfile for PaperHd {
    fn local(&self, t_s: f64) -> LocalState {
        let (s, c) = (self.omega_radps * t_s).sin_cos();
        let a = self.amplitude_m;
        let w = self.omega_radps;
        let u = self.axis_ned;
        let (r, dr) = self.roll.at(t_s);
        let (p, dp) = self.pitch.at(t_s);
        let (y, dy) = self.yaw.at(t_s);
        LocalState {
            pos_ned_m: (a * s) * u,
            vel_ned_mps: (a * w * c) * u,
            acc_ned_mps2: (-a * w * w * s) * u,
            jerk_ned_mps3: (-a * w * w * w * c) * u,
            euler_rad: Vector3::new(r, p, y),
            euler_rate_radps: Vector3::new(dr, dp, dy),
        }
    }
}

/// An aircraft weaving about a mean track. Track frame (x along `heading`, y to its right,
/// up): `x = v t`, `y = A_w (1 - cos(w_w t))`, `up = A_c sin(w_c t)`. Attitude: yaw and pitch
/// along the velocity (yaw = heading + atan2(y', v), pitch = atan2(up', |v_horizontal|)),
/// roll = coordinated bank `atan(|v_h| yaw' / g0)`. Defaults: 120 m/s, heading swing
/// +-28 deg, lateral acceleration <= 2.56 m/s^2, bank <= ~15 deg, climb rate <= 2 m/s.
pub(crate) struct Aircraft {
    heading_rad: f64,
    speed_mps: f64,
    weave_m: f64,
    weave_radps: f64,
    climb_m: f64,
    climb_radps: f64,
}

impl Aircraft {
    pub(crate) fn from_config(cfg: &TrajectoryConfig) -> Result<Self, ConfigError> {
        let a = Aircraft {
            heading_rad: cfg.heading_deg.to_radians(),
            speed_mps: cfg.speed_mps.unwrap_or(120.0),
            weave_m: cfg.weave_amplitude_m.unwrap_or(1600.0),
            weave_radps: cfg.weave_omega_radps.unwrap_or(0.04),
            climb_m: cfg.climb_amplitude_m.unwrap_or(100.0),
            climb_radps: cfg.climb_omega_radps.unwrap_or(0.02),
        };
        check("speed_mps", a.speed_mps > 0.0, "must be > 0")?;
        check("weave_amplitude_m", a.weave_m >= 0.0, "must be >= 0")?;
        check("weave_omega_radps", a.weave_radps >= 0.0, "must be >= 0")?;
        check("climb_amplitude_m", a.climb_m >= 0.0, "must be >= 0")?;
        check("climb_omega_radps", a.climb_radps >= 0.0, "must be >= 0")?;
        // Keep the flight path angle well away from the Euler singularity.
        check(
            "climb_amplitude_m",
            a.climb_m * a.climb_radps < a.speed_mps,
            "peak climb rate climb_amplitude_m * climb_omega_radps must be < speed_mps",
        )?;
        Ok(a)
    }
}

impl LocalProfile for Aircraft {
    fn local(&self, t_s: f64) -> LocalState {
        let v = self.speed_mps;
        let (aw, ww) = (self.weave_m, self.weave_radps);
        let (ac, wc) = (self.climb_m, self.climb_radps);
        let (sw, cw) = (ww * t_s).sin_cos();
        let (sc, cc) = (wc * t_s).sin_cos();
        // Track frame derivatives: along x, right y, up u.
        let x = [v * t_s, v, 0.0, 0.0];
        let y = [
            aw * (1.0 - cw),
            aw * ww * sw,
            aw * ww * ww * cw,
            -aw * ww * ww * ww * sw,
        ];
        let u = [
            ac * sc,
            ac * wc * cc,
            -ac * wc * wc * sc,
            -ac * wc * wc * wc * cc,
        ];
        let (sh, ch) = self.heading_rad.sin_cos();
        let ned = |i: usize| Vector3::new(x[i] * ch - y[i] * sh, x[i] * sh + y[i] * ch, -u[i]);

        // Yaw along the horizontal velocity.
        let d = v * v + y[1] * y[1];
        let yaw = self.heading_rad + y[1].atan2(v);
        let dyaw = v * y[2] / d;
        let ddyaw = v * (y[3] * d - y[2] * 2.0 * y[1] * y[2]) / (d * d);
        // Pitch = flight path angle.
        let s = d.sqrt();
        let ds = y[1] * y[2] / s;
        let pitch = u[1].atan2(s);
        let dpitch = (s * u[2] - u[1] * ds) / (d + u[1] * u[1]);
        // Coordinated bank.
        let k = s * dyaw / G0_MPS2;
        let dk = (ds * dyaw + s * ddyaw) / G0_MPS2;
        let roll = k.atan();
        let droll = dk / (1.0 + k * k);
        LocalState {
            pos_ned_m: ned(0),
            vel_ned_mps: ned(1),
            acc_ned_mps2: ned(2),
            jerk_ned_mps3: ned(3),
            euler_rad: Vector3::new(roll, pitch, yaw),
            euler_rate_radps: Vector3::new(droll, dpitch, dyaw),
        }
    }
}
