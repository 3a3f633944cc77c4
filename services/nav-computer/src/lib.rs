//! # nav-computer
//!
//! The navigation computer of navbox: the strapdown mechanization of Shatilov & Nagin (2012),
//! eq. (5)-(10), written as the prediction step of the EKF, and the engine that turns IMU
//! samples and GNSS PVTs into a navigation solution and aiding for the receiver.
//!
//! Layers: [`strapdown`] and [`attitude`] are pure kernels; [`engine`] is the stateful block
//! (no transport); [`service`] the step function the runner drives.

pub mod alignment;
pub mod attitude;
pub mod checkpoint;
pub mod ekf;
pub mod engine;
pub mod integrated;
pub mod measurement_update;
pub mod service;
pub mod strapdown;
