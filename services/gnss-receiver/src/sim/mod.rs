//! Receiver simulation: signals, receiver clock, measurement-level observables and the
//! measurement receiver (observables + single-point PVT).

pub mod clock;
pub mod observables;
pub mod receiver;
pub mod signals;

pub use clock::{ClockConfig, ReceiverClock};
pub use observables::{
    ChannelObs, EpochObs, MeasurementObservables, Observables, ObservablesConfig, SystemName,
};
pub use receiver::{MeasurementReceiver, MeasurementReceiverConfig, NavSource, ReceiverError};
pub use signals::{Signal, SignalParams};
