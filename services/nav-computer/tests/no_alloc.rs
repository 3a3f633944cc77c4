//! The EKF's predict and update do not allocate (a counting global allocator).
//!
//! Only allocations made by the thread under test are counted: the test harness's own threads
//! (its result channel, its slow-test timer) may allocate at any moment, and on a loaded CI
//! machine one of them did, failing a run whose code under test was allocation-free.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use nav_computer::ekf::{Ekf, EkfConfig, EkfInitialSigmas};
use nav_computer::strapdown::{GravityHeight, ImuIncrement, NavState, StrapdownConfig};
use navbox_common::alloc_count::{Counting, allocations_in};
use navbox_common::imu_grade::ImuGrade;

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn predict_and_update_do_not_allocate() {
    let nav = NavState {
        pos_ecef_m: Vector3::new(3_000_000.0, 2_300_000.0, 5_200_000.0),
        vel_ecef_mps: Vector3::new(100.0, -50.0, 20.0),
        q_body_to_ecef: UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
    };
    let imu = ImuGrade::Tactical.stats(1000.0).unwrap();
    let mut ekf = Ekf::new(
        EkfConfig::for_imu(&imu),
        StrapdownConfig::default(),
        nav,
        &EkfInitialSigmas::for_imu(&imu),
    )
    .unwrap();
    let inc = ImuIncrement {
        delta_angle_body_rad: Vector3::new(1e-4, -2e-4, 3e-4),
        delta_velocity_body_mps: Vector3::new(0.01, 0.002, -0.0098),
        dt_s: 1e-3,
    };
    let r_v = Matrix3::identity() * 1e-4;
    let mut accepted = 0;
    let allocations = allocations_in(|| {
        for k in 1..=2_000 {
            ekf.predict(&inc, GravityHeight::Ins);
            if k % 100 == 0 {
                let z = ekf.state().vel_ecef_mps + Vector3::new(0.01, 0.0, -0.01);
                let (nu, s) = ekf.velocity_innovation(&z, &r_v);
                assert!(nu.norm() > 0.0 && s[(0, 0)] > 0.0);
                accepted += ekf.update_velocity(&z, &r_v).accepted() as u32;
                // A rejected one too.
                ekf.update_velocity(&(z + Vector3::new(50.0, 0.0, 0.0)), &r_v);
            }
        }
        ekf.propagate_covariance();
    });
    assert!(accepted > 0);
    // The counter itself sees an allocation on this thread.
    assert_eq!(
        allocations_in(|| drop(std::hint::black_box(vec![0u8; 64]))),
        1
    );
    assert_eq!(allocations, 0, "allocations in predict/update");
}
