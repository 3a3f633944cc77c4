//! Receiver simulation: the signal environment (constellation, geometry, atmosphere, C/N0,
//! jamming, the receiver oscillator), the measurement-level observables model, and the
//! simulated receiver (an observables model + the single-point PVT).

pub mod clock;
pub mod environment;
pub mod jamming;
pub mod observables;
pub mod receiver;
pub mod signals;

pub use clock::{
    ClockConfig, OscillatorKind, OscillatorModel, PowerLaw, ReceiverClock,
    pll_oscillator_phase_variance_rad2, pll_oscillator_phase_variance_terms_rad2,
};
pub use environment::{SatSignal, SignalEnvironment, SignalsConfig, SystemName};
pub use jamming::{JammerConfig, Jamming};
pub use observables::{
    ChannelObs, EpochObs, MeasurementModelConfig, MeasurementObservables, Observables,
};
pub use receiver::{Model, NavSource, ReceiverError, SimReceiver};
pub use signals::{Signal, SignalParams};
