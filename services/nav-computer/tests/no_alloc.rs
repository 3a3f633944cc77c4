//! The EKF's predict and update do not allocate (a counting global allocator; this file holds
//! a single test so no other test allocates concurrently).

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use nav_computer::ekf::{Ekf, EkfConfig, EkfInitialSigmas};
use nav_computer::strapdown::{GravityHeight, ImuIncrement, NavState};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn predict_and_update_do_not_allocate() {
    let nav = NavState {
        pos_ecef_m: Vector3::new(3_000_000.0, 2_300_000.0, 5_200_000.0),
        vel_ecef_mps: Vector3::new(100.0, -50.0, 20.0),
        q_body_to_ecef: UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
    };
    let mut ekf = Ekf::new(EkfConfig::default(), nav, &EkfInitialSigmas::default()).unwrap();
    let inc = ImuIncrement {
        delta_angle_body_rad: Vector3::new(1e-4, -2e-4, 3e-4),
        delta_velocity_body_mps: Vector3::new(0.01, 0.002, -0.0098),
        dt_s: 1e-3,
    };
    let r_v = Matrix3::identity() * 1e-4;
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    let mut accepted = 0;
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
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(accepted > 0);
    assert_eq!(after - before, 0, "allocations in predict/update");
}
