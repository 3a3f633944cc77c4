//! The simulated world the receiver lives in: the signals the satellites send
//! ([`signals`]), the receiver's oscillator ([`clock`]), the jammers ([`jamming`]), and the
//! signal environment that combines them with the broadcast constellation, geometry and
//! atmosphere ([`environment`]: each satellite's true signal at the antenna). No receiver
//! here: the models that measure this world (the measurement-level model, the tracking
//! loops) and the receiver assembled from them are in the `tracking` and
//! `receiver` modules above it.

pub mod clock;
pub mod environment;
pub mod jamming;
pub mod signals;

pub use clock::{ClockConfig, OscillatorKind, OscillatorModel, PowerLaw, ReceiverClock};
pub use environment::{SatSignal, SignalEnvironment, SignalsConfig, SystemName};
pub use jamming::{JammerConfig, Jamming};
pub use signals::{Signal, SignalParams};
