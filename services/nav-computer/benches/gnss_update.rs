//! Cost of a GNSS update (not a test): the PVT-level update against the measurement-level
//! one with 2, 4 and 8 satellites, each the whole `on_gnss` / `on_observables` call of the
//! integration (roll back to the snapshot, fuse, predict forward again: the PVT arrives 20
//! ms after its epoch, 2 samples at 100 Hz), and the clock states' cost per IMU sample.
//! MEMS grade at 100 Hz on the static trajectory; synthetic satellites 20 000 km away.
//!
//! `cargo bench -p nav-computer --bench gnss_update`

use nalgebra::Vector3;
use nav_computer::integrated::{IntegratedNav, IntegrationConfig, ResolveContext};
use nav_computer::measurement_update::GnssUpdate;
use nav_computer::strapdown::{ImuIncrement, NavState, StrapdownConfig};
use navbox_common::imu_grade::ImuGrade;
use navbox_protocol::{GnssObservables, GnssPvt, SatObservation, pvt_flags, sat_obs_flags};
use navbox_trajectory::{TrajectoryConfig, TrajectoryKind, build, true_increments};
use std::hint::black_box;
use std::time::Instant;

const RATE_HZ: f64 = 100.0;
const EPOCHS: usize = 3000;

fn observables(t_ns: u64, pos: &Vector3<f64>, n: usize) -> GnssObservables {
    let mut o = GnssObservables::default();
    o.header.t_valid_ns = t_ns;
    o.n_sats = n as u8;
    for (k, s) in o.sats.iter_mut().take(n).enumerate() {
        let a = k as f64 * 2.4;
        let up = pos.normalize();
        let east = Vector3::z().cross(&up).normalize();
        let north = up.cross(&east);
        let dir = (up * 0.6 + (east * a.cos() + north * a.sin()) * 0.8).normalize();
        let sat = pos + dir * 2.0e7;
        let vs = east * 3000.0 * a.sin();
        *s = SatObservation {
            sat_pos_ecef_m: sat.into(),
            sat_vel_ecef_mps: vs.into(),
            pseudorange_m: (sat - pos).norm() + 100.0,
            pseudorange_sigma_m: 3.0,
            range_rate_mps: dir.dot(&vs),
            range_rate_sigma_mps: 0.1,
            elevation_rad: 0.6,
            system: b'G',
            prn: k as u8 + 1,
            flags: sat_obs_flags::HAS_RANGE_RATE,
            reserved: [0; 5],
        };
    }
    o
}

fn main() {
    let traj = build(&TrajectoryConfig::new(TrajectoryKind::Static)).expect("trajectory");
    let imu = ImuGrade::Mems.stats(RATE_HZ).expect("mems");
    let cfg = IntegrationConfig::default()
        .resolve(&imu, &ResolveContext::default())
        .expect("config");
    let t0 = traj.truth(0.0);
    let start = NavState {
        pos_ecef_m: t0.pos_ecef_m,
        vel_ecef_mps: t0.vel_ecef_mps,
        q_body_to_ecef: t0.q_body_to_ecef,
    };
    let dt = 1.0 / RATE_HZ;
    let period_ns = (1e9 / RATE_HZ) as u64;
    let (dth, dv) = true_increments(traj.as_ref(), 0.0, dt);
    let inc = ImuIncrement {
        delta_angle_body_rad: dth,
        delta_velocity_body_mps: dv,
        dt_s: dt,
    };
    let pvt_at = |t_ns: u64| {
        let mut p = GnssPvt::default();
        p.header.t_valid_ns = t_ns;
        p.pos_ecef_m = t0.pos_ecef_m.into();
        p.pos_cov_ecef_m2 = [4.0, 0.0, 0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 4.0];
        p.vel_cov_ecef_m2ps2 = [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.01];
        p.clock_bias_s = 100.0 / 299_792_458.0;
        p.flags = pvt_flags::VALID;
        p.sats_used = 8;
        p
    };
    // (label, mode, satellites): PVT-level, then measurement-level with n satellites.
    let cases = [
        (
            "PVT-level update (velocity 3x3 in the EKF + position loop)",
            GnssUpdate::Pvt,
            0,
        ),
        (
            "measurement-level, 2 satellites",
            GnssUpdate::Measurements,
            2,
        ),
        (
            "measurement-level, 4 satellites",
            GnssUpdate::Measurements,
            4,
        ),
        (
            "measurement-level, 8 satellites",
            GnssUpdate::Measurements,
            8,
        ),
    ];
    for (label, mode, n) in cases {
        let mut nav = IntegratedNav::new(&cfg, start, StrapdownConfig::default(), RATE_HZ);
        nav.set_gnss_update(mode);
        let mut k: u64 = 0;
        let step = |nav: &mut IntegratedNav, k: &mut u64| {
            *k += 1;
            nav.on_imu(*k * period_ns, &inc);
        };
        // Start on a PVT, then 10 Hz GNSS; time only the update calls.
        for _ in 0..10 {
            step(&mut nav, &mut k);
        }
        nav.on_gnss(&pvt_at(k * period_ns));
        nav.clock_from_pvt(&pvt_at(k * period_ns));
        assert!(nav.running(), "{label}: the filter did not start");
        assert!(n == 0 || nav.clock().is_some(), "{label}: no clock");
        let mut upd_s = 0.0;
        let mut imu_s = 0.0;
        for _ in 0..EPOCHS {
            let t_imu = Instant::now();
            for _ in 0..10 {
                step(&mut nav, &mut k);
            }
            imu_s += t_imu.elapsed().as_secs_f64();
            let epoch = (k - 2) * period_ns;
            let t = Instant::now();
            if n == 0 {
                nav.on_gnss(black_box(&pvt_at(epoch)));
            } else {
                nav.on_observables(black_box(&observables(epoch, &t0.pos_ecef_m, n)));
            }
            upd_s += t.elapsed().as_secs_f64();
        }
        black_box(nav.state());
        println!(
            "{label}: {:.1} us per update (incl. the roll-back and 2 samples predicted again), \
             {:.2} us per IMU sample; updates: {:?}",
            upd_s * 1e6 / EPOCHS as f64,
            imu_s * 1e6 / (EPOCHS * 10) as f64,
            (nav.stats.pos_updates, nav.meas_stats)
        );
    }
}
