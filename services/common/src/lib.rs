//! Shared machinery of the navbox services.
//!
//! Only [`transport`] touches iceoryx2; everything else is plain Rust that a test, a replay
//! or a Monte Carlo can drive without shared memory.

pub mod earth;
pub mod rng;
pub mod time;
pub mod transport;
pub mod config;
pub mod record;
pub mod service;
