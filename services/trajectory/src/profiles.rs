//! The local (fixed NED frame) profiles, closed form with analytic derivatives.

use nalgebra::Vector3;
use navbox_common::units::G0_MPS2;

use crate::{ConfigError, GL6, LocalProfile, LocalState, TrajectoryConfig};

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

/// One leg of the car's route: over `duration_s` the speed goes from `v0_mps` to `v1_mps`
/// and the heading turns by `turn_rad`, both along the smooth step
/// `h(x) = x - sin(2 pi x) / (2 pi)`, `x = tau / T`, whose first and second derivatives
/// vanish at both ends: speed, acceleration and jerk, heading, yaw rate and yaw
/// acceleration are continuous from leg to leg.
#[derive(Debug, Clone, Copy)]
struct Leg {
    t0_s: f64,
    duration_s: f64,
    v0_mps: f64,
    v1_mps: f64,
    heading0_rad: f64,
    turn_rad: f64,
}

/// `h(x)` and its first three derivatives with respect to `x`.
fn smooth_step(x: f64) -> [f64; 4] {
    let w = 2.0 * std::f64::consts::PI;
    let (s, c) = (w * x).sin_cos();
    [x - s / w, 1.0 - c, w * s, w * w * c]
}

impl Leg {
    /// Speed and heading with their first three time derivatives at `tau` into the leg.
    fn kinematics(&self, tau_s: f64) -> ([f64; 4], [f64; 4]) {
        let t = self.duration_s;
        let h = smooth_step((tau_s / t).clamp(0.0, 1.0));
        let dv = self.v1_mps - self.v0_mps;
        let v = [
            self.v0_mps + dv * h[0],
            dv * h[1] / t,
            dv * h[2] / (t * t),
            dv * h[3] / (t * t * t),
        ];
        let p = self.turn_rad;
        let psi = [
            self.heading0_rad + p * h[0],
            p * h[1] / t,
            p * h[2] / (t * t),
            p * h[3] / (t * t * t),
        ];
        (v, psi)
    }

    /// Horizontal velocity (north, east) at `tau`.
    fn vel_ne(&self, tau_s: f64) -> [f64; 2] {
        let (v, psi) = self.kinematics(tau_s);
        let (s, c) = psi[0].sin_cos();
        [v[0] * c, v[0] * s]
    }

    /// Displacement (north, east) from the leg's start to `tau`: composite 6-node
    /// Gauss-Legendre on panels of at most 0.125 s (the velocity's spectral content is
    /// below ~2 rad/s, so a panel's relative error is ~(0.125 * 2)^12 / 12! ~ 1e-16).
    fn displacement_ne(&self, tau0_s: f64, tau1_s: f64) -> [f64; 2] {
        let mut d = [0.0; 2];
        if tau1_s <= tau0_s {
            return d;
        }
        let n = ((tau1_s - tau0_s) / 0.125).ceil().max(1.0) as usize;
        let h = (tau1_s - tau0_s) / n as f64;
        for i in 0..n {
            let mid = tau0_s + (i as f64 + 0.5) * h;
            for (x, w) in GL6 {
                let v = self.vel_ne(mid + 0.5 * h * x);
                d[0] += 0.5 * h * w * v[0];
                d[1] += 0.5 * h * w * v[1];
            }
        }
        d
    }
}

/// Urban driving, repeated: from a stop, accelerate to `speed_mps`, cruise a block,
/// slow to `turn_speed_mps`, turn 90 deg (peak yaw rate `turn_rate_dps`), accelerate, cruise,
/// slow, turn again, accelerate, cruise, and brake to a stop (`stop_s`); the next half turns
/// the other way, so a cycle (2 stops, 4 turns) ends at the start heading. Longitudinal
/// acceleration peaks at `accel_mps2`. The body rolls out of the turn and pitches with the
/// longitudinal acceleration (0.01 rad per m/s^2 each, a soft passenger car), on a level road.
/// Every leg's duration is a whole number of 0.1 s, so leg boundaries fall on IMU samples.
/// The route is periodic: position after `k` cycles is `k` times the cycle's displacement plus
/// the position within the cycle. Before t = 0 the car stands at the start.
pub(crate) struct Car {
    legs: Vec<Leg>,
    /// Nodes every 0.5 s: (time, north-east position), to integrate from.
    /// (time in the cycle, north-east position, index of its leg).
    nodes: Vec<(f64, [f64; 2], usize)>,
    /// Duration of one cycle, s.
    pub(crate) cycle_s: f64,
    cycle_ne_m: [f64; 2],
}

/// Roll (out of the turn) and pitch (nose up when accelerating) per m/s^2 of lateral and
/// longitudinal acceleration, rad/(m/s^2).
const CAR_ROLL_PER_MPS2: f64 = 0.01;
const CAR_PITCH_PER_MPS2: f64 = 0.01;

impl Car {
    pub(crate) fn from_config(cfg: &TrajectoryConfig) -> Result<Self, ConfigError> {
        let speed = cfg.speed_mps.unwrap_or(12.0);
        let turn_speed = cfg.turn_speed_mps.unwrap_or(5.0);
        let block = cfg.block_length_m.unwrap_or(100.0);
        let stop = cfg.stop_s.unwrap_or(6.0);
        let accel = cfg.accel_mps2.unwrap_or(2.0);
        let turn_rate = cfg.turn_rate_dps.unwrap_or(45.0).to_radians();
        check(
            "speed_mps",
            speed > 0.0 && speed <= 60.0,
            "must be in (0, 60]",
        )?;
        check(
            "turn_speed_mps",
            turn_speed > 0.0 && turn_speed <= speed,
            "must be in (0, speed_mps]",
        )?;
        check(
            "block_length_m",
            block > 0.0 && block <= 10_000.0,
            "must be in (0, 10000]",
        )?;
        check(
            "stop_s",
            (0.0..=600.0).contains(&stop),
            "must be in [0, 600]",
        )?;
        check(
            "accel_mps2",
            accel > 0.0 && accel <= 10.0,
            "must be in (0, 10]",
        )?;
        check(
            "turn_rate_dps",
            turn_rate > 0.0 && turn_rate <= 180f64.to_radians(),
            "must be in (0, 180]",
        )?;
        let round = |t: f64| ((t * 10.0).ceil() / 10.0).max(0.1);
        let ramp = |v0: f64, v1: f64| round(2.0 * (v1 - v0).abs() / accel);
        let cruise = round(block / speed);
        let turn_t = round(2.0 * std::f64::consts::FRAC_PI_2 / turn_rate);
        let mut plan: Vec<(f64, f64, f64, f64)> = Vec::new(); // (T, v0, v1, turn)
        for side in [1.0, -1.0] {
            let turn = side * std::f64::consts::FRAC_PI_2;
            if stop > 0.0 {
                plan.push((round(stop), 0.0, 0.0, 0.0));
            }
            plan.push((ramp(0.0, speed), 0.0, speed, 0.0));
            for _ in 0..2 {
                plan.push((cruise, speed, speed, 0.0));
                plan.push((ramp(speed, turn_speed), speed, turn_speed, 0.0));
                plan.push((turn_t, turn_speed, turn_speed, turn));
                plan.push((ramp(turn_speed, speed), turn_speed, speed, 0.0));
            }
            plan.push((cruise, speed, speed, 0.0));
            plan.push((ramp(speed, 0.0), speed, 0.0, 0.0));
        }
        let mut legs = Vec::with_capacity(plan.len());
        let (mut t0, mut psi, mut pos) = (0.0, cfg.heading_deg.to_radians(), [0.0f64; 2]);
        let mut nodes = Vec::new();
        for (duration_s, v0, v1, turn) in plan {
            let leg = Leg {
                t0_s: t0,
                duration_s,
                v0_mps: v0,
                v1_mps: v1,
                heading0_rad: psi,
                turn_rad: turn,
            };
            // Nodes every 0.5 s inside the leg, each integrated from the previous one.
            let mut tau = 0.0;
            let mut p = pos;
            while tau < duration_s - 1e-9 {
                nodes.push((t0 + tau, p, legs.len()));
                let next = (tau + 0.5).min(duration_s);
                let d = leg.displacement_ne(tau, next);
                p = [p[0] + d[0], p[1] + d[1]];
                tau = next;
            }
            pos = p;
            t0 += duration_s;
            psi += turn;
            legs.push(leg);
        }
        Ok(Car {
            legs,
            nodes,
            cycle_s: t0,
            cycle_ne_m: pos,
        })
    }
}

impl LocalProfile for Car {
    fn local(&self, t_s: f64) -> LocalState {
        let t_s = t_s.max(0.0);
        let k = (t_s / self.cycle_s).floor();
        let tc = t_s - k * self.cycle_s;
        let i = self.nodes.partition_point(|n| n.0 <= tc).saturating_sub(1);
        let (tn, pn, li) = self.nodes[i];
        let leg = &self.legs[li];
        let tau = tc - leg.t0_s;
        let d = leg.displacement_ne(tn - leg.t0_s, tau);
        let (v, psi) = leg.kinematics(tau);
        let (s, c) = psi[0].sin_cos();
        // Velocity v (c, s); derivatives by the product rule, u = (c, s), n = (-s, c):
        // a = v' u + v psi' n; j = (v'' - v psi'^2) u + (2 v' psi' + v psi'') n.
        let u = Vector3::new(c, s, 0.0);
        let n = Vector3::new(-s, c, 0.0);
        let lat = v[0] * psi[1];
        let dlat = v[1] * psi[1] + v[0] * psi[2];
        LocalState {
            pos_ned_m: Vector3::new(
                k * self.cycle_ne_m[0] + pn[0] + d[0],
                k * self.cycle_ne_m[1] + pn[1] + d[1],
                0.0,
            ),
            vel_ned_mps: u * v[0],
            acc_ned_mps2: u * v[1] + n * lat,
            jerk_ned_mps3: u * (v[2] - v[0] * psi[1] * psi[1])
                + n * (2.0 * v[1] * psi[1] + v[0] * psi[2]),
            euler_rad: Vector3::new(-CAR_ROLL_PER_MPS2 * lat, CAR_PITCH_PER_MPS2 * v[1], psi[0]),
            euler_rate_radps: Vector3::new(
                -CAR_ROLL_PER_MPS2 * dlat,
                CAR_PITCH_PER_MPS2 * v[2],
                psi[1],
            ),
        }
    }
}
