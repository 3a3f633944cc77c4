//! The error kernel: what a run is judged against ([`Truth`]), the error of each solution
//! epoch ([`evaluate_against`]), and the 10-Hz grid of `nav.csv`, `nav.nmea` and the plots
//! ([`first_per_period`]). Its own module so that the figures (`evaluate`), the plots and the
//! NMEA writer read it without importing each other.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
use navbox_protocol::{NavSolution, nav_mode};
use navbox_trajectory::Trajectory;

/// What the solutions are evaluated against: a simulation's trajectory (position,
/// velocity, attitude, exact), or a reference trajectory the user gave
/// (`replay.reference_file`: positions, velocities where the file has them, no attitude),
/// of the IMU or of the antenna.
pub enum Truth<'a> {
    Trajectory(&'a dyn Trajectory),
    Reference {
        reference: &'a gnss_receiver::replay::ReferenceTrajectory,
        /// The reference is of this point, body axes from the IMU (zero: of the IMU).
        point_body_m: Vector3<f64>,
    },
}

/// Truth at one instant (what the source has of it).
#[derive(Debug, Clone, Copy)]
pub struct TruthPoint {
    pub pos_ecef_m: Vector3<f64>,
    pub vel_ecef_mps: Option<Vector3<f64>>,
    pub q_body_to_ecef: Option<UnitQuaternion<f64>>,
}

impl Truth<'_> {
    /// Truth at `t_s`, `None` where the reference has none (before, after, in a gap).
    pub fn at(&self, t_s: f64) -> Option<TruthPoint> {
        match self {
            Truth::Trajectory(t) => {
                let s = t.truth(t_s);
                Some(TruthPoint {
                    pos_ecef_m: s.pos_ecef_m,
                    vel_ecef_mps: Some(s.vel_ecef_mps),
                    q_body_to_ecef: Some(s.q_body_to_ecef),
                })
            }
            Truth::Reference { reference, .. } => reference.at(t_s).map(|p| TruthPoint {
                pos_ecef_m: p.pos_ecef_m,
                vel_ecef_mps: p.vel_ecef_mps,
                q_body_to_ecef: None,
            }),
        }
    }

    /// The point of the vehicle the truth describes, body axes from the IMU.
    fn point_body_m(&self) -> Vector3<f64> {
        match self {
            Truth::Trajectory(_) => Vector3::zeros(),
            Truth::Reference { point_body_m, .. } => *point_body_m,
        }
    }
}

/// One evaluated solution epoch.
pub struct EpochError {
    pub t_s: f64,
    pub nav: NavSolution,
    pub pos_err_ned_m: Vector3<f64>,
    /// `None` where the truth has no velocity (a reference without it).
    pub vel_err_ned_mps: Option<Vector3<f64>>,
    /// Small rotation (nav attitude relative to truth) about local north, east, down, rad;
    /// `None` without a true attitude (a reference trajectory).
    pub att_err_ned_rad: Option<Vector3<f64>>,
    /// Component of that rotation about the true body X axis (the pivot axis of both
    /// triads), rad: the part eq. (2) leaves unobservable (see docs/figures.md, Table 2).
    pub att_err_about_body_x_rad: Option<f64>,
    pub true_pos_ecef_m: Vector3<f64>,
    pub true_vel_ecef_mps: Option<Vector3<f64>>,
    pub true_q: Option<UnitQuaternion<f64>>,
}

pub fn q_of(q: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// Errors of every nav solution against the trajectory's truth.
pub fn evaluate(traj: &dyn Trajectory, sols: &[NavSolution]) -> Vec<EpochError> {
    evaluate_against(&Truth::Trajectory(traj), sols)
}

/// Errors of every nav solution against `truth`, at the epochs where it has a value. Against
/// a reference of another point than the IMU the solution is moved to that point first.
/// Errors are judged from the first valid solution: one initialising (`nav_mode`
/// 0: no fix yet, the filter not started) is no position and has none; one aligning (4, the
/// GNSS fix) has no attitude error.
pub fn evaluate_against(truth: &Truth, sols: &[NavSolution]) -> Vec<EpochError> {
    let point = truth.point_body_m();
    sols.iter()
        .filter(|s| s.mode != nav_mode::INITIALISING)
        .filter_map(|s| {
            let t_s = s.header.t_valid_ns as f64 * 1e-9;
            let tr = truth.at(t_s)?;
            let geo = ecef_to_geodetic(&tr.pos_ecef_m);
            let c_e_n = c_ned_to_ecef(geo.lat_rad, geo.lon_rad).transpose();
            let q_nav = q_of(&s.q_body_to_ecef);
            // An aligning solution is the GNSS fix: of the antenna already (a reference is
            // of the antenna too; a simulated truth of the IMU then differs by the lever arm).
            let pos = if s.mode == nav_mode::ALIGNING {
                Vector3::from(s.pos_ecef_m)
            } else {
                Vector3::from(s.pos_ecef_m) + q_nav * point
            };
            let dq = tr
                .q_body_to_ecef
                .filter(|_| s.mode != nav_mode::ALIGNING)
                .map(|q| q_nav * q.inverse());
            Some(EpochError {
                att_err_about_body_x_rad: tr
                    .q_body_to_ecef
                    .zip(dq)
                    .map(|(q, dq)| (q * Vector3::x()).dot(&dq.scaled_axis())),
                t_s,
                nav: *s,
                pos_err_ned_m: c_e_n * (pos - tr.pos_ecef_m),
                vel_err_ned_mps: tr
                    .vel_ecef_mps
                    .map(|v| c_e_n * (Vector3::from(s.vel_ecef_mps) - v)),
                att_err_ned_rad: dq.map(|dq| c_e_n * dq.scaled_axis()),
                true_pos_ecef_m: tr.pos_ecef_m,
                true_vel_ecef_mps: tr.vel_ecef_mps,
                true_q: tr.q_body_to_ecef,
            })
        })
        .collect()
}

/// The period of `nav.csv` and the plots, ns (10 Hz).
pub const OUTPUT_PERIOD_NS: u64 = 100_000_000;

/// Indices of the items that are the first at or after a multiple of `period_ns` (`t_ns`
/// ascending): item `i` if a multiple lies in `(t[i-1], t[i]]` (the first item: if it lies
/// on one). The decimation of `nav.csv` and the plots. Where items lie on the grid (1 kHz,
/// 100 Hz) these are exactly the items on it; at a rate that does not divide the period
/// (166.667 Hz, a replay's jittered time tags) no item lies on it, and a filter
/// `t % period == 0` kept nothing at all.
pub fn first_per_period(
    t_ns: impl IntoIterator<Item = u64>,
    period_ns: u64,
) -> impl Iterator<Item = usize> {
    let period_ns = period_ns.max(1);
    let mut prev: Option<u64> = None;
    t_ns.into_iter().enumerate().filter_map(move |(i, t)| {
        let keep = match prev {
            None => t.is_multiple_of(period_ns),
            Some(p) => t / period_ns > p / period_ns,
        };
        prev = Some(t);
        keep.then_some(i)
    })
}
