//! # imu-frontend
//!
//! The IMU front-end of navbox: IMU samples at 1 kHz, either simulated (a trajectory's
//! exact truth passed through the paper's error model, eq. 1-2 and Table 1) or replayed
//! from a CSV file.
//!
//! Layers: [`imu_model`] and [`replay`] are pure kernels, [`source`] the stateful sample
//! stream, [`service`] the step function the runner drives (no transport in this crate).

pub mod imu_model;
pub mod replay;
pub mod rtklib_tag;
pub mod service;
pub mod source;
