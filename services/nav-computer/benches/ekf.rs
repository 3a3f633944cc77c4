//! EKF timing (not a test): predict (state + covariance, amortised per 1 kHz sample) with the
//! accumulated structured propagation, the update step, and a naive dense `F P F^T + Q` every
//! sample measured in the same run. Input: increments of the paper-hd trajectory through the
//! tactical IMU model, precomputed so that only the filter is timed.

use imu_frontend::imu_model::{ImuErrorModel, ImuGrade, ImuModelConfig};
use nalgebra::{Matrix3, Vector3};
use nav_computer::ekf::{Ekf, EkfConfig, EkfInitialSigmas};
use nav_computer::strapdown::{GravityHeight, ImuIncrement, NavState, StrapdownConfig};
use navbox_trajectory::{TrajectoryConfig, TrajectoryKind, build, true_increments};
use std::hint::black_box;
use std::time::Instant;

const DT_S: f64 = 1e-3;
const N_INCREMENTS: usize = PREDICT_SAMPLES;
const PREDICT_SAMPLES: usize = 200_000;
const DENSE_SAMPLES: usize = 40_000;
const UPDATE_EVERY: usize = 100;

fn main() {
    let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).expect("trajectory");
    let params = ImuModelConfig::new(ImuGrade::Tactical)
        .params()
        .expect("imu params");
    let mut imu = ImuErrorModel::new(&params, 1);
    let incs: Vec<ImuIncrement> = (1..=N_INCREMENTS)
        .map(|k| {
            let (dth, dv) = true_increments(traj.as_ref(), (k - 1) as f64 * DT_S, k as f64 * DT_S);
            let (mth, mv) = imu.apply(dth, dv, DT_S);
            ImuIncrement {
                delta_angle_body_rad: mth,
                delta_velocity_body_mps: mv,
                dt_s: DT_S,
            }
        })
        .collect();
    let vels: Vec<Vector3<f64>> = (0..=N_INCREMENTS)
        .map(|k| traj.truth(k as f64 * DT_S).vel_ecef_mps)
        .collect();
    let t0 = traj.truth(0.0);
    let nav = NavState {
        pos_ecef_m: t0.pos_ecef_m,
        vel_ecef_mps: t0.vel_ecef_mps,
        q_body_to_ecef: t0.q_body_to_ecef,
    };
    let sig = EkfInitialSigmas::for_imu(&params.stats);
    let r_v = Matrix3::identity() * 1e-4;
    let gh = GravityHeight::Ins;
    let new_ekf = |n: u32| {
        Ekf::new(
            EkfConfig {
                covariance_every_n: n,
                ..EkfConfig::for_imu(&params.stats)
            },
            StrapdownConfig::default(),
            nav,
            &sig,
        )
        .expect("ekf")
    };

    // Predict, accumulated propagation (default N = 10) and every sample (N = 1).
    let mut per_sample = Vec::new();
    for n in [10u32, 1] {
        let mut ekf = new_ekf(n);
        let start = Instant::now();
        for k in 0..PREDICT_SAMPLES {
            ekf.predict(black_box(&incs[k % N_INCREMENTS]), gh);
        }
        let us = start.elapsed().as_secs_f64() * 1e6 / PREDICT_SAMPLES as f64;
        black_box(ekf.covariance());
        per_sample.push(us);
        println!("predict, structured, covariance every {n:>2} samples: {us:.3} us/sample");
    }

    // Update: interleaved with predicts (1 update per 100 samples), timing the update only.
    let mut ekf = new_ekf(10);
    let mut update_s = 0.0;
    let mut n_upd = 0usize;
    for k in 0..PREDICT_SAMPLES {
        let i = k % N_INCREMENTS;
        ekf.predict(&incs[i], gh);
        if (k + 1) % UPDATE_EVERY == 0 {
            let z = vels[i + 1] + Vector3::new(0.003, -0.002, 0.001);
            let start = Instant::now();
            let o = ekf.update_velocity(black_box(&z), &r_v);
            update_s += start.elapsed().as_secs_f64();
            black_box(o);
            n_upd += 1;
        }
    }
    let upd_us = update_s * 1e6 / n_upd as f64;
    println!(
        "  ({} accepted, {} rejected)",
        ekf.accepted_updates(),
        ekf.rejected_updates()
    );
    println!(
        "update_velocity (incl. flushing <= 10 pending samples into P): {upd_us:.3} us ({n_upd} updates)"
    );

    // Naive dense F P F^T + Q every sample.
    let mut ekf = new_ekf(10);
    let start = Instant::now();
    for k in 0..DENSE_SAMPLES {
        ekf.predict_dense_reference(black_box(&incs[k % N_INCREMENTS]), gh);
    }
    let dense_us = start.elapsed().as_secs_f64() * 1e6 / DENSE_SAMPLES as f64;
    black_box(ekf.covariance());
    println!("predict, naive dense 27x27 F P F^T every sample: {dense_us:.3} us/sample");
    println!(
        "ratio dense / structured(N=10): {:.1}x; dense / structured(N=1): {:.1}x",
        dense_us / per_sample[0],
        dense_us / per_sample[1]
    );
    println!(
        "CPU share at 1 kHz (structured, N=10, plus 10 Hz updates): {:.3} %",
        (per_sample[0] * 1000.0 + upd_us * 10.0) * 1e-6 * 100.0
    );
}
