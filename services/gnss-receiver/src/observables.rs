//! The observables record: what a receiver model measures per channel at an epoch
//! ([`ChannelObs`], [`EpochObs`]: pseudorange, carrier phase, Doppler, C/N0, their modelled
//! sigmas, LLI), and the [`Observables`] interface a model offers the receiver assembly. The
//! single-point solver, the RINEX writer and NMEA read the record; the models (measurement
//! level, tracking loops) fill it. Plain data and a trait: it depends on the kernels and the
//! signal definitions only, so the models and the assembly above it can all name it.

use crate::aiding::EpochAiding;
use crate::gnss::{GpsTime, SatId};
use crate::sim::signals::Signal;
use navbox_trajectory::TruthSample;

/// One channel's observables at an epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelObs {
    pub sat: SatId,
    pub signal: Signal,
    pub carrier_hz: f64,
    pub elevation_deg: f64,
    pub azimuth_deg: f64,
    /// Effective C/N0 (antenna pattern and jamming applied), dB-Hz.
    pub cn0_dbhz: f64,
    /// None when the code is not locked.
    pub pseudorange_m: Option<f64>,
    /// Accumulated carrier phase, cycles; None when the carrier is not locked.
    pub carrier_phase_cyc: Option<f64>,
    /// Carrier Doppler, Hz (positive approaching); None when the carrier is not locked.
    pub doppler_hz: Option<f64>,
    /// RINEX loss-of-lock indicator (bit 0: lock lost since the previous epoch).
    pub lli: u8,
    /// 1-sigma noise of the values above (m, cycles, Hz), as modelled.
    pub code_sigma_m: f64,
    pub carrier_sigma_cyc: f64,
    pub doppler_sigma_hz: f64,
    /// 3 sigma_PLL + theta_e, deg (lock margin against 90 / 45 deg).
    pub pll_stress_deg: f64,
}

/// All channels of one epoch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpochObs {
    /// True GPS time of reception.
    pub t_gps: Option<GpsTime>,
    /// Receiver-clock time tag (t_gps + clock bias): the RINEX epoch.
    pub t_rx: Option<GpsTime>,
    pub clock_bias_s: f64,
    pub clock_drift_s_per_s: f64,
    /// The carrier loops ran aided (valid, fresh aiding and `aided_pll_bw_hz` set).
    pub aided: bool,
    pub channels: Vec<ChannelObs>,
}

/// The observables interface of a receiver model, what the receiver assembly steps and reads.
/// It names no implementation: the measurement-level model and the tracking loops implement
/// it in their own modules, and the assembly holds the one it built by its type.
pub trait Observables {
    /// Observables at true GPS time `t` of reception, antenna truth `truth` (its `t_s` is
    /// scenario time, for the jamming profile), with the nav computer's aiding of this step
    /// (and its switch time, for a model that integrates over intervals).
    fn epoch(&mut self, t: GpsTime, truth: &TruthSample, aiding: EpochAiding<'_>) -> &EpochObs;
    /// [`Observables::epoch`] for a caller that does not read the observables now (a closed
    /// loop between its PVT epochs): a model may then build them only when
    /// [`Observables::last`] asks.
    fn advance(&mut self, t: GpsTime, truth: &TruthSample, aiding: EpochAiding<'_>) {
        self.epoch(t, truth, aiding);
    }
    /// The last epoch's observables.
    fn last(&self) -> &EpochObs;
    /// The model's correlation interval, ns, when it must be stepped every interval (the
    /// tracking loops); `None`: it can be asked at the PVT epochs only.
    fn interval_ns(&self) -> Option<u64> {
        None
    }
    /// The receiver's PVT clock solution at true time `t` with its drift variance (s^2/s^2):
    /// the tracking receiver's common clock estimate starts from it.
    fn on_pvt(
        &mut self,
        t: GpsTime,
        clock_bias_s: f64,
        clock_drift_s_per_s: f64,
        clock_drift_var_s2ps2: f64,
    ) {
        let _ = (t, clock_bias_s, clock_drift_s_per_s, clock_drift_var_s2ps2);
    }
    /// No signal reaches the antenna while `blocked` (a GNSS outage of the scenario).
    fn set_blocked(&mut self, blocked: bool) {
        let _ = blocked;
    }
}
