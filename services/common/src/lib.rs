//! The pure shared layer of navbox: Earth model, time types, units, configuration,
//! deterministic random streams, file rules, and the service interface.
//!
//! Nothing here touches shared memory, a clock or a process: the algorithm crates
//! (trajectory, imu-frontend, gnss-receiver, nav-computer) depend on this crate only, and
//! `navbox-runtime` (transport, runner, recordings) builds on it.

pub mod alloc_count;
pub mod config;
pub mod earth;
pub mod fsutil;
pub mod imu_grade;
pub mod report;
pub mod rng;
pub mod service;
pub mod time;
pub mod units;
