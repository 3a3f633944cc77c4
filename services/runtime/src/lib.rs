//! # navbox runtime
//!
//! What runs the services: the one [`runner`] (gate: lockstep or real time; carrier:
//! iceoryx2 or in-memory), the iceoryx2 [`transport`] (the only module that touches
//! iceoryx2) and its [`carrier`], injected [`clock`]s, [`record`]ings and their [`sink`]s,
//! and the [`process`] glue of the service binaries; [`faults`]: the topic-fault stage of
//! `navbox chaos`, off unless configured.

pub mod carrier;
pub mod clock;
pub mod faults;
pub mod hop;
pub mod process;
pub mod procstat;
pub mod record;
pub mod runner;
pub mod sink;
pub mod transport;
