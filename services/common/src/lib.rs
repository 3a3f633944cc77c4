//! Shared machinery of the navbox services.
//!
//! Only [`transport`] touches iceoryx2; everything else is plain Rust that a test, a replay
//! or a Monte Carlo can drive without shared memory.

pub mod config;
pub mod earth;
pub mod imu_grade;
pub mod record;
pub mod rng;
pub mod service;
pub mod time;
pub mod transport;
pub mod units;
