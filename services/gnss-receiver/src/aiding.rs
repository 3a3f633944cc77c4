//! Use of the nav computer's aiding in the receiver (the receiver side of the split).
//!
//! The nav computer sends the antenna's ECEF position, velocity, acceleration and jerk with
//! their time of validity ([`navbox_protocol::Aiding`]); it does not know the satellites.
//! The receiver, which knows the satellite geometry, (1) extrapolates the aiding to the
//! instant it needs (the middle of each correlation interval) and (2) projects it onto each
//! line of sight: the range rate, range acceleration and range jerk of the paper's
//! eq. (17)-(19), with the exact curvature terms. The tracking loops (next step) steer their
//! NCOs by these and track only the residual.

use nalgebra::Vector3;
use navbox_common::earth::omega_ie_ecef;
use navbox_protocol::Aiding;

/// The nav computer's aiding given to one receiver step: the latest message delivered, and
/// in real time the switch to it inside the step (lockstep hands aiding over at step
/// boundaries: no switch). Passed into the epoch as it is; each receiver model checks it
/// against its own maximum age at its own instants.
#[derive(Debug, Clone, Copy, Default)]
pub struct EpochAiding<'a> {
    /// The latest aiding delivered (`None`: none yet).
    pub latest: Option<&'a Aiding>,
    /// Real time: the latest took over from the one before it inside this step.
    pub switch: Option<AidingSwitch<'a>>,
}

/// A switch of aiding inside a step: the one in effect before it and the instant the latest
/// took over, as when a receiver's processor rewrites its NCOs in the middle of a
/// correlation interval.
#[derive(Debug, Clone, Copy)]
pub struct AidingSwitch<'a> {
    /// The aiding in effect before `at_ns` (`None`: none).
    pub previous: Option<&'a Aiding>,
    /// Scenario time the latest aiding arrived and took over, ns.
    pub at_ns: u64,
}

impl<'a> EpochAiding<'a> {
    /// No aiding.
    pub const NONE: EpochAiding<'static> = EpochAiding {
        latest: None,
        switch: None,
    };
}

/// The latest aiding without a switch (lockstep, tests, benchmarks).
impl<'a> From<Option<&'a Aiding>> for EpochAiding<'a> {
    fn from(latest: Option<&'a Aiding>) -> Self {
        EpochAiding {
            latest,
            switch: None,
        }
    }
}

/// Antenna kinematics at one instant, ECEF.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    pub pos_ecef_m: Vector3<f64>,
    pub vel_ecef_mps: Vector3<f64>,
    pub acc_ecef_mps2: Vector3<f64>,
    pub jerk_ecef_mps3: Vector3<f64>,
}

impl Kinematics {
    /// The true antenna kinematics of a trajectory sample (simulation truth).
    pub fn from_truth(t: &navbox_trajectory::TruthSample) -> Self {
        Kinematics {
            pos_ecef_m: t.pos_ecef_m,
            vel_ecef_mps: t.vel_ecef_mps,
            acc_ecef_mps2: t.acc_ecef_mps2,
            jerk_ecef_mps3: t.jerk_ecef_mps3,
        }
    }
}

/// An aiding message carrying the true kinematics of `tr` with time of validity
/// `t_valid_ns`, flagged valid and integrated: the nav computer at its best (the receiver's
/// `aiding_source = "truth"` experiment, tests and benchmarks).
pub fn aiding_from_truth(tr: &navbox_trajectory::TruthSample, t_valid_ns: u64) -> Aiding {
    Aiding {
        header: navbox_protocol::Header {
            t_valid_ns,
            ..Default::default()
        },
        pos_ecef_m: tr.pos_ecef_m.into(),
        vel_ecef_mps: tr.vel_ecef_mps.into(),
        acc_ecef_mps2: tr.acc_ecef_mps2.into(),
        jerk_ecef_mps3: tr.jerk_ecef_mps3.into(),
        flags: navbox_protocol::aiding_flags::VALID | navbox_protocol::aiding_flags::INTEGRATED,
        ..Default::default()
    }
}

/// Why an aiding message is not used at a time ([`age_if_usable`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unusable {
    /// Not flagged valid by the nav computer (e.g. by its integrity control).
    NotValid,
    /// Further than the age limit from the time it would be used at.
    Stale,
}

/// The age of `a` at scenario time `t_ns`, s (negative: `a` is valid later), where it may be
/// used then: flagged valid by the nav computer, and no further than `max_age_s` from
/// `t_ns`. Both receiver models (the loops' bank and the measurement-level model) check
/// their aiding with it.
pub fn age_if_usable(a: &Aiding, t_ns: u64, max_age_s: f64) -> Result<f64, Unusable> {
    if a.flags & navbox_protocol::aiding_flags::VALID == 0 {
        return Err(Unusable::NotValid);
    }
    let age_s = (t_ns as f64 - a.header.t_valid_ns as f64) * 1e-9;
    if age_s.is_nan() || age_s.abs() > max_age_s {
        return Err(Unusable::Stale);
    }
    Ok(age_s)
}

/// Extrapolate the aiding from its time of validity to scenario time `t_ns` by the cubic
/// `p + v dt + a dt^2/2 + j dt^3/6` (jerk held constant). `dt` may be negative.
pub fn extrapolate(a: &Aiding, t_ns: u64) -> Kinematics {
    let dt = (t_ns as f64 - a.header.t_valid_ns as f64) * 1e-9;
    let (p, v, acc, j) = (
        Vector3::from(a.pos_ecef_m),
        Vector3::from(a.vel_ecef_mps),
        Vector3::from(a.acc_ecef_mps2),
        Vector3::from(a.jerk_ecef_mps3),
    );
    Kinematics {
        pos_ecef_m: p + v * dt + acc * (dt * dt / 2.0) + j * (dt * dt * dt / 6.0),
        vel_ecef_mps: v + acc * dt + j * (dt * dt / 2.0),
        acc_ecef_mps2: acc + j * dt,
        jerk_ecef_mps3: j,
    }
}

/// Line-of-sight derivatives of the range from satellite to receiver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LosAiding {
    /// Range, m.
    pub range_m: f64,
    /// Range rate (eq. 17, `Vaid`), m/s.
    pub range_rate_mps: f64,
    /// Range acceleration (eq. 18-19, `Aaid`, with the curvature term), m/s^2.
    pub range_accel_mps2: f64,
    /// Range jerk, m/s^3.
    pub range_jerk_mps3: f64,
}

impl LosAiding {
    /// A zenith tropospheric delay (and its derivatives) mapped to elevation `el_rad` by
    /// Saastamoinen's `1 / sin el` (the model's own mapping); zero at or below the horizon.
    pub fn slant(&self, el_rad: f64) -> LosAiding {
        if el_rad <= 0.0 {
            return LosAiding::ZERO;
        }
        let m = 1.0 / el_rad.sin();
        LosAiding {
            range_m: self.range_m * m,
            range_rate_mps: self.range_rate_mps * m,
            range_accel_mps2: self.range_accel_mps2 * m,
            range_jerk_mps3: self.range_jerk_mps3 * m,
        }
    }

    /// Nothing along the line of sight.
    pub const ZERO: LosAiding = LosAiding {
        range_m: 0.0,
        range_rate_mps: 0.0,
        range_accel_mps2: 0.0,
        range_jerk_mps3: 0.0,
    };
}

/// The satellite's ECEF acceleration from its position and velocity: point-mass gravitation
/// plus the rotating-frame terms (J2 and luni-solar terms neglected: < 1e-4 m/s^2 at GNSS
/// altitudes, 4e-6 of the 50 g receiver dynamics). Its jerk is neglected likewise.
pub fn satellite_acc_ecef_mps2(
    pos_ecef_m: &Vector3<f64>,
    vel_ecef_mps: &Vector3<f64>,
) -> Vector3<f64> {
    const GM: f64 = 3.986_004_418e14;
    let r = pos_ecef_m.norm();
    let w = omega_ie_ecef();
    -pos_ecef_m * (GM / (r * r * r)) - 2.0 * w.cross(vel_ecef_mps) - w.cross(&w.cross(pos_ecef_m))
}

/// Project receiver kinematics onto the line of sight of a satellite (position, velocity,
/// acceleration in ECEF; jerk neglected). With `d = x_rx - x_sat`, `rho = |d|`, `u = d/rho`:
/// `rho' = u.dv`, `rho'' = u.da + (|dv|^2 - rho'^2)/rho`,
/// `rho''' = u.dj + 3 (dv.da - rho' rho'')/rho`.
pub fn los(
    rx: &Kinematics,
    sat_pos: &Vector3<f64>,
    sat_vel: &Vector3<f64>,
    sat_acc: &Vector3<f64>,
) -> LosAiding {
    let d = rx.pos_ecef_m - sat_pos;
    let dv = rx.vel_ecef_mps - sat_vel;
    let da = rx.acc_ecef_mps2 - sat_acc;
    let dj = rx.jerk_ecef_mps3;
    let rho = d.norm();
    let u = d / rho;
    let r1 = u.dot(&dv);
    let r2 = u.dot(&da) + (dv.norm_squared() - r1 * r1) / rho;
    let r3 = u.dot(&dj) + 3.0 * (dv.dot(&da) - r1 * r2) / rho;
    LosAiding {
        range_m: rho,
        range_rate_mps: r1,
        range_accel_mps2: r2,
        range_jerk_mps3: r3,
    }
}

/// The tropospheric delay at zenith and its first three time derivatives, as the
/// receiver's model (Saastamoinen, the solver's) predicts them at the aided antenna
/// kinematics; [`LosAiding::slant`] maps them to a satellite. The delay follows the
/// antenna's height, so a 50 g vertical manoeuvre moves it by ~0.1 m/s and ~0.15 m/s^2 on a
/// low satellite (gradient ~3e-4 per metre of height at sea level): thirty times the aided
/// loop's acceleration budget (tracking-oracle trap 2) unless it is fed forward with the
/// geometric range. The height's derivatives are the local vertical's components of
/// velocity, acceleration and jerk (the frame's curvature terms are below 0.1 m/s^2, i.e.
/// 3e-5 m/s^2 of delay); the elevation is held over the interval (its rate, ~1e-4 rad/s
/// from the satellite's motion, moves the delay by millimetres per second and is tracked by
/// the loop). One evaluation serves every channel of an interval.
pub fn troposphere_zenith(rx: &Kinematics) -> LosAiding {
    TropoModel::at(&rx.pos_ecef_m).zenith(rx)
}

/// The zenith tropospheric delay's height profile around a point: its value and first three
/// height derivatives there, and the local down direction. Built once per aiding message
/// (five Saastamoinen evaluations and a geodetic conversion), it serves every interval the
/// message is extrapolated to: within the metres an aiding's 10 ms moves, the Taylor series
/// in the height is exact to ~1e-9 m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TropoModel {
    pos_ecef_m: Vector3<f64>,
    down_ecef: Vector3<f64>,
    /// Delay (m) and its derivatives in height (m/m, 1/m, 1/m^2) at `pos_ecef_m`.
    d: [f64; 4],
}

impl TropoModel {
    /// The profile at `pos_ecef_m`.
    pub fn at(pos_ecef_m: &Vector3<f64>) -> Self {
        use crate::gnss::atmosphere::saastamoinen_m;
        use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
        let geo = ecef_to_geodetic(pos_ecef_m);
        let down_ecef = c_ned_to_ecef(geo.lat_rad, geo.lon_rad)
            .column(2)
            .into_owned();
        // Height derivatives of the model by central differences (the model is smooth; 50 m
        // steps keep round-off at 1e-12 m/m).
        const DH: f64 = 50.0;
        let t = |h: f64| saastamoinen_m(geo.lat_rad, h, std::f64::consts::FRAC_PI_2);
        let (tm, t0, tp) = (t(geo.height_m - DH), t(geo.height_m), t(geo.height_m + DH));
        let (tm2, tp2) = (t(geo.height_m - 2.0 * DH), t(geo.height_m + 2.0 * DH));
        let d1 = (tp - tm) / (2.0 * DH);
        let d2 = (tp - 2.0 * t0 + tm) / (DH * DH);
        let d3 = (tp2 - 2.0 * tp + 2.0 * tm - tm2) / (2.0 * DH * DH * DH);
        TropoModel {
            pos_ecef_m: *pos_ecef_m,
            down_ecef,
            d: [t0, d1, d2, d3],
        }
    }

    /// The zenith delay and its time derivatives for a receiver with kinematics `rx` (near
    /// the profile's point): the profile moved to `rx`'s height by its Taylor series, then the
    /// chain rule with the height's derivatives.
    pub fn zenith(&self, rx: &Kinematics) -> LosAiding {
        let down = self.down_ecef;
        let dh = -down.dot(&(rx.pos_ecef_m - self.pos_ecef_m));
        let [t0, d1, d2, d3] = self.d;
        let t0 = t0 + dh * (d1 + dh * (0.5 * d2 + dh * d3 / 6.0));
        let d1 = d1 + dh * (d2 + 0.5 * dh * d3);
        let d2 = d2 + dh * d3;
        let (h1, h2, h3) = (
            -down.dot(&rx.vel_ecef_mps),
            -down.dot(&rx.acc_ecef_mps2),
            -down.dot(&rx.jerk_ecef_mps3),
        );
        LosAiding {
            range_m: t0,
            range_rate_mps: d1 * h1,
            range_accel_mps2: d1 * h2 + d2 * h1 * h1,
            range_jerk_mps3: d1 * h3 + 3.0 * d2 * h1 * h2 + d3 * h1 * h1 * h1,
        }
    }
}

/// The slant tropospheric delay and its derivatives at elevation `el_rad` (Saastamoinen's
/// mapping: the zenith value over `sin el`, held over the interval).
pub fn troposphere_los(rx: &Kinematics, el_rad: f64) -> LosAiding {
    troposphere_zenith(rx).slant(el_rad)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Aiding is used only when flagged valid and within the age limit on either side of the
    /// time it is used at (the one rule of both receiver models).
    #[test]
    fn aiding_is_usable_when_valid_and_within_its_age() {
        let mut a = Aiding::default();
        a.header.t_valid_ns = 1_000_000_000;
        let at = |a: &Aiding, t_ns: u64| age_if_usable(a, t_ns, 0.05);
        assert_eq!(at(&a, 1_010_000_000), Err(Unusable::NotValid));
        a.flags = navbox_protocol::aiding_flags::VALID;
        assert!((at(&a, 1_010_000_000).unwrap() - 0.01).abs() < 1e-12);
        assert!((at(&a, 990_000_000).unwrap() + 0.01).abs() < 1e-12);
        assert_eq!(at(&a, 1_050_000_000), Ok(0.05));
        assert_eq!(at(&a, 1_050_000_001), Err(Unusable::Stale));
        assert_eq!(at(&a, 949_999_999), Err(Unusable::Stale));
    }

    /// A receiver on a 50 g, 1 rad/s sinusoid and a satellite in uniform motion: the LOS
    /// derivatives match finite differences of the range.
    #[test]
    fn los_derivatives_match_finite_differences_of_the_range() {
        let a = 490.0;
        let rx = |t: f64| {
            let s = (t.sin(), t.cos());
            Kinematics {
                pos_ecef_m: Vector3::new(2.85e6 + a * s.0, 2.2e6 + 0.5 * a * s.0, 5.25e6),
                vel_ecef_mps: Vector3::new(a * s.1, 0.5 * a * s.1, 0.0),
                acc_ecef_mps2: Vector3::new(-a * s.0, -0.5 * a * s.0, 0.0),
                jerk_ecef_mps3: Vector3::new(-a * s.1, -0.5 * a * s.1, 0.0),
            }
        };
        let sat_v = Vector3::new(1200.0, -2500.0, 800.0);
        let sat = |t: f64| Vector3::new(1.5e7, 1.0e7, 1.8e7) + sat_v * t;
        let range = |t: f64| (rx(t).pos_ecef_m - sat(t)).norm();
        for &t in &[0.1, 0.7, 1.9, 3.3] {
            let l = los(&rx(t), &sat(t), &sat_v, &Vector3::zeros());
            // Steps balance truncation against round-off on a 3e7 m range.
            let h = 1e-3;
            let d1 = (range(t + h) - range(t - h)) / (2.0 * h);
            let d2 = (range(t + h) - 2.0 * range(t) + range(t - h)) / (h * h);
            let h = 1e-2;
            let d3 = (range(t + 2.0 * h) - 2.0 * range(t + h) + 2.0 * range(t - h)
                - range(t - 2.0 * h))
                / (2.0 * h * h * h);
            assert!(
                (l.range_rate_mps - d1).abs() < 1e-3,
                "{} vs {d1}",
                l.range_rate_mps
            );
            assert!(
                (l.range_accel_mps2 - d2).abs() < 5e-3 * d2.abs().max(1.0),
                "{} vs {d2}",
                l.range_accel_mps2
            );
            assert!(
                (l.range_jerk_mps3 - d3).abs() < 2e-2 * d3.abs().max(1.0),
                "{} vs {d3}",
                l.range_jerk_mps3
            );
        }
    }

    /// For motion that is a cubic in time (constant jerk) the extrapolation is exact, forward
    /// and backward, in position, velocity, acceleration and jerk (to round-off).
    #[test]
    fn extrapolation_is_exact_for_cubic_motion() {
        let (p0, v0, a0, j0) = (
            Vector3::new(2.8e6, 2.2e6, 5.2e6),
            Vector3::new(120.0, -40.0, 15.0),
            Vector3::new(300.0, -90.0, 45.0),
            Vector3::new(-480.0, 200.0, 60.0),
        );
        let at = |dt: f64| {
            (
                p0 + v0 * dt + a0 * (dt * dt / 2.0) + j0 * (dt * dt * dt / 6.0),
                v0 + a0 * dt + j0 * (dt * dt / 2.0),
                a0 + j0 * dt,
            )
        };
        let mut ad = Aiding::default();
        ad.header.t_valid_ns = 5_000_000_000;
        ad.pos_ecef_m = p0.into();
        ad.vel_ecef_mps = v0.into();
        ad.acc_ecef_mps2 = a0.into();
        ad.jerk_ecef_mps3 = j0.into();
        for dt_ms in [-20i64, -1, 0, 1, 7, 50, 100, 250] {
            let k = extrapolate(&ad, (5_000_000_000 + dt_ms * 1_000_000) as u64);
            let (p, v, a) = at(dt_ms as f64 * 1e-3);
            assert!(
                (k.pos_ecef_m - p).norm() < 1e-8,
                "{dt_ms} ms: {}",
                (k.pos_ecef_m - p).norm()
            );
            assert!((k.vel_ecef_mps - v).norm() < 1e-10, "{dt_ms} ms");
            assert!((k.acc_ecef_mps2 - a).norm() < 1e-10, "{dt_ms} ms");
            assert_eq!(k.jerk_ecef_mps3, j0);
        }
    }

    /// Extrapolating 100 ms of the 50 g sinusoid with jerk leaves millimetres; without
    /// acceleration and jerk, metres (tracking-oracle trap 3).
    #[test]
    fn cubic_extrapolation_of_the_aiding() {
        let a0 = 490.0;
        let mut ad = Aiding::default();
        ad.header.t_valid_ns = 1_000_000_000;
        let t = 1.0f64;
        ad.pos_ecef_m = [a0 * t.sin(), 0.0, 0.0];
        ad.vel_ecef_mps = [a0 * t.cos(), 0.0, 0.0];
        ad.acc_ecef_mps2 = [-a0 * t.sin(), 0.0, 0.0];
        ad.jerk_ecef_mps3 = [-a0 * t.cos(), 0.0, 0.0];
        let k = extrapolate(&ad, 1_100_000_000);
        let truth = a0 * 1.1f64.sin();
        assert!(
            (k.pos_ecef_m.x - truth).abs() < 5e-3,
            "{}",
            k.pos_ecef_m.x - truth
        );
        let vel_only = ad.pos_ecef_m[0] + ad.vel_ecef_mps[0] * 0.1;
        assert!((vel_only - truth).abs() > 1.0);
    }

    /// Gravitation GM/r^2 (0.565 m/s^2 at GPS radius) plus centrifugal w^2 r and Coriolis
    /// -2 w x v, evaluated by hand for a satellite on the x axis.
    #[test]
    fn satellite_acceleration_has_the_rotating_frame_terms() {
        let (r, vy) = (2.656e7, 1000.0);
        let a = satellite_acc_ecef_mps2(&Vector3::new(r, 0.0, 0.0), &Vector3::new(0.0, vy, 3000.0));
        let w = navbox_common::earth::OMEGA_IE_RADPS;
        let expect_x = -3.986_004_418e14 / (r * r) + w * w * r + 2.0 * w * vy;
        assert!((a.x - expect_x).abs() < 1e-12, "{} vs {expect_x}", a.x);
        assert!(a.y.abs() < 1e-12 && a.z.abs() < 1e-12);
    }
}
