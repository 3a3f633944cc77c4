//! One tracking channel: correlators, discriminators, loop filters, NCOs, lock detectors,
//! symbol sync, INS aiding and the state machine, stepped once per correlation interval.
//!
//! ## States
//! ```text
//! Acquisition --detected--> PullIn --locked, code settled, overlay synced--> TrackingUnaided
//!      ^                      |  timeout / sync failed                        |  ^  aiding valid /
//!      |                      v                                               v  |  not valid
//!      +------------------- Lost (reacquisition search) <--loss of lock-- TrackingAided
//! ```
//! - **Acquisition / Lost**: the search of [`super::acquisition`] around the NCOs'
//!   open-loop prediction (Lost) or over the cold window (Acquisition); no correlators run.
//!   While Lost with valid aiding, the carrier NCO follows the aiding plus the residual
//!   frequency held at the loss; otherwise it holds the last frequency. The code NCO stays
//!   carrier-aided.
//! - **PullIn**: FLL-assisted PLL (Kaplan p. 181) with a Costas discriminator and the
//!   sign-insensitive FLL (data bits and an unsynchronised overlay flip the prompt), a
//!   noncoherent DLL at the pull-in bandwidth. Frequency pull ends after
//!   `pull_in_lock_windows` passed phase-lock windows with the code settled; a pilot then
//!   synchronises its overlay ([`super::sync::OverlaySync`]), which also resolves the half
//!   cycle (the NCO is turned by 0.5 cycle if the loop sat on the wrong side).
//! - **TrackingUnaided**: the configured pilot / data discriminators at the unaided
//!   bandwidths; the data signal's bit sync runs in the background.
//! - **TrackingAided**: entered once the aiding has been valid for `aiding_engage_s` while
//!   tracking; left (back to unaided, widened) as soon as it is stale, missing or bad: never
//!   a loss of lock by itself.
//!
//! Every loss of lock carries a [`LossReason`]: the C/N0 estimate below the mode's minimum,
//! the phase-lock indicator, the code-lock (centring) test (each through its fail counter),
//! the pull-in timeout, or repeated overlay-sync failure.
//!
//! ## Aiding: what enters the carrier NCO
//! The caller projects the nav computer's aiding on the line of sight and extrapolates it to
//! the middle of this correlation interval ([`crate::aiding`]): range rate, acceleration and
//! jerk. The NCO Doppler of the interval is the feed-forward plus the loop's residual:
//!
//! ```text
//! f_NCO = -(rdot_mid + rjerk T^2 / 24 + c ddt_rx) / lambda  +  f_loop
//! ```
//!
//! (the first term is the interval's mean range rate). **Receiver clock (tracking oracle
//! trap 1):** the common oscillator's drift, as estimated by the navigation filter and sent
//! with the aiding (`clock_drift_s_per_s`), is fed forward in the same sum, so the loop's
//! residual holds only the drift's estimation error; the aided bandwidth is `aided_bw_hz`
//! (1 Hz). When the drift estimate is flagged invalid the oscillator stays in the residual
//! and the channel uses `aided_without_clock_bw_hz` (3 Hz, near the oracle's optimum 2.85 Hz
//! for S = 11 rad^2/s^3) instead: at 1 Hz the oscillator alone is 73 deg rms.
//!
//! **Switching (trap 5):** the loop keeps its 3rd order in every mode and its states become
//! residuals of the feed-forward. Engaging: after `aiding_engage_s` (0.5 s) of valid aiding
//! the residual frequency is the window's mean NCO-minus-feed-forward Doppler and the
//! residual rate zero: the 42 Hz loop's own rate state is too noisy (Hz/s) and biased by its
//! dynamic error to hand to a 1 Hz loop, where each Hz/s is a 108 deg transient (see
//! `PllConfig::aiding_engage_s`). Dropping the aiding, or the clock drift coming or going
//! while aided: the states (and this interval's correction) are shifted by the change of the
//! feed-forward, the last one extrapolated over one interval, so the NCO Doppler is
//! continuous and the widened loop starts on the INS's dynamics. A constant aiding
//! acceleration error then leaves no steady-state phase error.
//!
//! ## Observables
//! From the NCOs at the end of each interval: code phase (chips; transmit time = code phase
//! / Rc, the pseudorange's support), accumulated carrier phase (cycles, Doppler sign; RINEX
//! `L` is its negative), the loop's Doppler estimate, the C/N0 estimate, the lock state, the
//! discriminator output, and the LLI flags: `cycle_slip_possible` (a failed phase-lock window
//! or a new carrier ambiguity this interval; the caller ORs it over an observation period)
//! and `half_cycle_ambiguous` (data signals: the Costas half cycle is resolved only by the
//! navigation message, not modelled). The truth errors are reported apart, for tests and
//! experiments only.

use super::acquisition::{
    SearchKind, SearchPass, cold_window, evaluate_pass, reacquisition_window,
};
use super::config::{ChannelConfig, LockModeConfig};
use super::correlator::{
    CorrelatorError, CorrelatorModel, IntervalErrors, SignalStructure, SymbolGenerator, dbhz_to_hz,
    hz_to_dbhz,
};
use super::discriminators::{
    DllDiscriminator, Iq, PllDiscriminator, dll_coherent_chips, dll_emle_normalised_chips,
    dll_emlp_chips, fll_atan_hz, pll_costas_cyc,
};
use super::lock_detector::{
    CN0_FLOOR_HZ, Cn0Estimator, Cn0EstimatorKind, CodeLockDetector, LockCounter, PhaseLockDetector,
    PhaseLockIndicator,
};
use super::loop_filter::{CarrierLoopFilter, CodeLoopFilter, design_bandwidth_hz};
use super::nco::{CarrierNco, CodeNco, LongPhase};
use super::signal_meter::SignalMeter;
use super::sync::{BitSync, OverlaySync, SyncAttempt};
use crate::gnss::C_MPS;
use crate::sim::signals::Signal;
use navbox_common::config::ConfigError;
use navbox_common::rng::{self, NavRng};
use serde::{Deserialize, Serialize};

/// A channel's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ChannelState {
    /// Cold search.
    Acquisition,
    /// FLL-assisted pull-in and symbol sync.
    PullIn,
    /// Tracking on the loops alone.
    TrackingUnaided,
    /// Tracking the residual of the INS aiding at the narrow bandwidth.
    TrackingAided,
    /// Lock lost: reacquisition search around the prediction.
    Lost,
}

impl ChannelState {
    /// Tracking (observables valid).
    pub fn tracking(self) -> bool {
        matches!(
            self,
            ChannelState::TrackingUnaided | ChannelState::TrackingAided
        )
    }
}

/// Why lock was lost. When the phase- or code-lock detector fires while the C/N0 test is
/// failing (its fail count above zero, or the last estimate below the mode's minimum), the
/// reason is [`LossReason::LowCn0`]: the weak signal is the cause, the lost lock its
/// consequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LossReason {
    /// The C/N0 estimate stayed below the mode's minimum (or was failing when another
    /// detector fired).
    LowCn0,
    /// The phase-lock indicator stayed below its threshold.
    PhaseLock,
    /// A significant correlation peak stayed off the prompt.
    CodeLock,
    /// Pull-in did not lock within its timeout.
    PullInTimeout,
    /// The overlay code could not be synchronised.
    OverlaySyncFailed,
}

/// Quality of the aiding for this interval, as flagged by the caller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AidingStatus {
    /// Fresh and good: used.
    Valid,
    /// Too old to extrapolate.
    Stale,
    /// None received.
    #[default]
    Missing,
    /// Flagged bad by the nav computer (e.g. integrity).
    Bad,
}

/// INS aiding for one interval, projected on this channel's line of sight and extrapolated to
/// the middle of the interval by the caller ([`crate::aiding::los`] and
/// [`crate::aiding::extrapolate`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AidingInput {
    /// The caller's verdict on this interval's aiding; only `Valid` is used.
    pub status: AidingStatus,
    /// Rate of the range whose negative over lambda is the carrier Doppler (geometric range
    /// rate plus any satellite-clock and atmospheric rates the caller folds in), m/s.
    pub range_rate_mps: f64,
    /// Its rate, m/s^2.
    pub range_accel_mps2: f64,
    /// Its second rate, m/s^3.
    pub range_jerk_mps3: f64,
    /// Receiver-clock drift estimate (common to all channels), s/s.
    pub clock_drift_s_per_s: f64,
    /// The drift estimate is valid.
    pub clock_drift_valid: bool,
}

impl AidingInput {
    /// No aiding.
    pub const NONE: AidingInput = AidingInput {
        status: AidingStatus::Missing,
        range_rate_mps: 0.0,
        range_accel_mps2: 0.0,
        range_jerk_mps3: 0.0,
        clock_drift_s_per_s: 0.0,
        clock_drift_valid: false,
    };
}

/// One interval's input: the truth at its two ends, the effective C/N0, the aiding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochInput {
    /// True code phase of the received signal (its transmit time times Rc), chips, at the
    /// start of the interval.
    pub code_phase_start_chips: LongPhase,
    /// The same at the end.
    pub code_phase_end_chips: LongPhase,
    /// True carrier phase relative to the receiver's nominal replica (including the common
    /// receiver-oscillator phase; rate = carrier Doppler), cycles, at the start.
    pub carrier_phase_start_cyc: LongPhase,
    /// The same at the end.
    pub carrier_phase_end_cyc: LongPhase,
    /// (C/N0)_eff over the interval, linear Hz (0: no signal).
    pub cn0_eff_hz: f64,
    /// The noise floor over the thermal one, `N0_eff / N0 >= 1` (the jammers' share: what
    /// the receiver's front end, whose gain it sets itself, reveals; 1 unjammed). Feeds the
    /// [`SignalMeter`].
    pub noise_floor_ratio: f64,
    /// INS aiding for this interval.
    pub aiding: AidingInput,
}

/// A typed event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ChannelEvent {
    /// A search pass ended.
    SearchPassCompleted {
        /// Cold or reacquisition.
        kind: SearchKind,
        /// Cells searched.
        cells: u64,
        /// Duration of the pass (including a carried-over false-alarm verification), s.
        pass_s: f64,
        /// Detection probability of the true cell (0 if outside the window).
        detection_probability: f64,
        /// Detected.
        detected: bool,
        /// A false alarm was verified and rejected.
        false_alarm: bool,
    },
    /// The signal was found; pull-in starts.
    Acquired {
        /// Cold or reacquisition.
        kind: SearchKind,
        /// Time since the search started, s.
        search_s: f64,
        /// Passes it took.
        passes: u32,
    },
    /// Overlay code synchronised (pilot).
    OverlaySynced {
        /// Overlay offset of the receiver's code-period count, periods.
        offset_periods: i64,
        /// The carrier NCO was turned by half a cycle.
        half_cycle_corrected: bool,
    },
    /// Data-bit edge found.
    BitSynced {
        /// Bits start at code periods `p = edge_period (mod 20)`.
        edge_period: i64,
    },
    /// Pull-in complete.
    TrackingStarted {
        /// Duration of the pull-in, s.
        pull_in_s: f64,
    },
    /// Aided tracking engaged.
    AidingEngaged {
        /// The receiver-clock drift is fed forward too (bandwidth `aided_bw_hz`).
        clock_drift_aided: bool,
    },
    /// Aided tracking left (the channel widens to unaided and keeps tracking).
    AidingDropped {
        /// Why the aiding was not used.
        status: AidingStatus,
    },
    /// Lock lost.
    LossOfLock {
        /// Why.
        reason: LossReason,
        /// The state it was lost from.
        state: ChannelState,
    },
}

/// Events of one interval (fixed capacity, no allocation).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChannelEvents {
    events: [Option<ChannelEvent>; 4],
    len: usize,
    /// Events that did not fit.
    pub dropped: u32,
}

impl ChannelEvents {
    fn push(&mut self, e: ChannelEvent) {
        if self.len < self.events.len() {
            self.events[self.len] = Some(e);
            self.len += 1;
        } else {
            self.dropped += 1;
        }
    }
    /// The events in order.
    pub fn iter(&self) -> impl Iterator<Item = &ChannelEvent> {
        self.events[..self.len].iter().flatten()
    }
    /// Number of events.
    pub fn len(&self) -> usize {
        self.len
    }
    /// No events.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// Simulation truth of the interval (not a receiver observable): for tests and experiments.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TruthDiagnostics {
    /// True minus NCO carrier phase at the interval's middle, cycles.
    pub carrier_phase_error_cyc: f64,
    /// True minus NCO code phase at the interval's middle, chips.
    pub code_phase_error_chips: f64,
    /// True minus NCO mean Doppler over the interval, Hz.
    pub doppler_error_hz: f64,
}

/// One interval's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelOutput {
    /// State after this interval.
    pub state: ChannelState,
    /// Code NCO phase at the end of the interval, chips.
    pub code_phase_chips: LongPhase,
    /// Carrier NCO accumulated phase at the end of the interval, cycles (Doppler sign).
    pub carrier_phase_cyc: LongPhase,
    /// The loop's carrier Doppler estimate (feed-forward plus frequency state), Hz; while
    /// searching, the NCO's open-loop prediction.
    pub carrier_doppler_hz: f64,
    /// Rate of `carrier_doppler_hz` (feed-forward plus the loop's rate state), Hz/s.
    pub carrier_doppler_rate_hz_per_s: f64,
    /// The Doppler at the end of the interval (the instant of the observables): the
    /// feed-forward, which is the mean over the interval, moved half an interval on by its
    /// rate, plus the loop's frequency state moved back by its lead ([`FREQ_STATE_LEAD`]
    /// intervals, measured), Hz. At 50 g this is what keeps the Doppler from carrying a
    /// velocity error of `a x lead` (0.5 m/s for one interval).
    pub carrier_doppler_end_hz: f64,
    /// Code NCO rate of the interval, chips/s.
    pub code_rate_cps: f64,
    /// C/N0 estimate, linear Hz: while tracking with the referenced estimator the signal
    /// meter's current one, else the last window's ([`ChannelOutput::cn0_est_dbhz`]).
    pub cn0_est_hz: f64,
    /// PLL noise bandwidth in use (nominal, as configured), Hz.
    pub pll_bw_hz: f64,
    /// DLL noise bandwidth in use, Hz.
    pub dll_bw_hz: f64,
    /// Carrier NCO steered by the aiding.
    pub aided: bool,
    /// PLL discriminator output of the interval, cycles.
    pub phase_residual_cyc: f64,
    /// Last phase-lock indicator `cos 2 phi`.
    pub phase_lock_indicator: f64,
    /// Code phase and carrier observables valid (tracking).
    pub observables_valid: bool,
    /// Tracking, but still settling after a pull-in (the DLL at its settle bandwidth,
    /// `dll.settle_s`): the loops hold the signal, the observables carry the pull-in's
    /// transient (metres of code, hertz of Doppler at 50 g), so a receiver keeps them out of
    /// its navigation solution until it ends.
    pub settling: bool,
    /// Lock was lost in this interval.
    pub loss_of_lock: bool,
    /// A carrier cycle slip may have happened in this interval (RINEX LLI bit 0).
    pub cycle_slip_possible: bool,
    /// The carrier phase has an unresolved half-cycle ambiguity (RINEX LLI bit 1).
    pub half_cycle_ambiguous: bool,
    /// Typed events of this interval.
    pub events: ChannelEvents,
    /// Simulation truth (not an observable).
    pub truth: TruthDiagnostics,
}

impl ChannelOutput {
    /// The C/N0 estimate, dB-Hz.
    pub fn cn0_est_dbhz(&self) -> f64 {
        hz_to_dbhz(self.cn0_est_hz)
    }
}

/// Hot start: the state a completed pull-in and symbol sync would leave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HotStart {
    /// Code NCO phase at the start of the next interval, chips (with the code-period count
    /// of the truth, so the overlay offset is 0).
    pub code_phase_chips: LongPhase,
    /// Carrier NCO phase at the start of the next interval, cycles (the half cycle resolved).
    pub carrier_phase_cyc: LongPhase,
    /// Carrier Doppler, Hz.
    pub carrier_doppler_hz: f64,
    /// Carrier Doppler rate, Hz/s.
    pub carrier_doppler_rate_hz_per_s: f64,
    /// C/N0 for the first amplitude estimate, linear Hz.
    pub cn0_hz: f64,
    /// The noise floor over the thermal one at the start (1 unjammed).
    pub noise_floor_ratio: f64,
}

/// Errors of a channel's construction.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChannelError {
    /// A configuration value out of range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The correlator model refused its settings.
    #[error(transparent)]
    Correlator(#[from] CorrelatorError),
}

/// How far ahead of the interval's end the 3rd-order loop filter's frequency state is, in
/// intervals: the state is the frequency for the next interval's NCO, integrated by the
/// trapezoid. Measured on the 50 g trajectory (regression of its error on the Doppler
/// rate, `tracking::bank` test `paper_hd_dynamics_unaided`): 1.05 intervals after the end.
pub const FREQ_STATE_LEAD: f64 = 1.05;

/// Time constant of the smoothed phase error that corrects the frequency state's dynamic
/// bias in the reported Doppler, s. Under jerk a 3rd-order loop holds a steady phase error
/// (theta_e = jerk / omega0^3: 6 deg at 42 Hz and 50 g/s) and its NCO runs at the frequency
/// state *plus* the proportional term `b3 omega0 theta_e` (2 Hz there): the state alone is
/// off by that, in phase with the jerk (0.8 Hz rms on the paper's trajectory, 0.15 m/s at
/// L1). The correction adds the proportional gain times the phase error smoothed over this
/// time constant: measured 0.36 Hz rms after it (`tracking::bank` tests); 0.1 s balances
/// the discriminator's noise against the lag of a jerk that changes at 1 rad/s.
pub const DOPPLER_BIAS_SMOOTHING_S: f64 = 0.1;

/// The feed-forward Doppler of one interval, and its rates for one-interval extrapolation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct FeedForward {
    doppler_hz: f64,
    doppler_rate_hz_per_s: f64,
    doppler_accel_hz_per_s2: f64,
}

impl FeedForward {
    fn from_aiding(a: &AidingInput, with_clock: bool, wavelength_m: f64, t_s: f64) -> Self {
        let clock_mps = if with_clock {
            a.clock_drift_s_per_s * C_MPS
        } else {
            0.0
        };
        let mean_rate_mps = a.range_rate_mps + a.range_jerk_mps3 * t_s * t_s / 24.0;
        FeedForward {
            doppler_hz: -(mean_rate_mps + clock_mps) / wavelength_m,
            doppler_rate_hz_per_s: -a.range_accel_mps2 / wavelength_m,
            doppler_accel_hz_per_s2: -a.range_jerk_mps3 / wavelength_m,
        }
    }

    fn extrapolated(self, dt_s: f64) -> Self {
        FeedForward {
            doppler_hz: self.doppler_hz
                + self.doppler_rate_hz_per_s * dt_s
                + 0.5 * self.doppler_accel_hz_per_s2 * dt_s * dt_s,
            doppler_rate_hz_per_s: self.doppler_rate_hz_per_s + self.doppler_accel_hz_per_s2 * dt_s,
            doppler_accel_hz_per_s2: self.doppler_accel_hz_per_s2,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PullInPhase {
    Frequency,
    Overlay,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    PullIn,
    Unaided,
    Aided,
}

/// Bandwidths actually designed, per mode (after the optional BnT correction), Hz.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Designed {
    pll_pull_in: f64,
    pll_unaided: f64,
    pll_aided: f64,
    pll_aided_without_clock: f64,
}

/// Overlay-sync attempts before the pull-in gives up.
const OVERLAY_ATTEMPTS: u32 = 5;

/// One tracking channel.
#[derive(Debug, Clone)]
pub struct Channel {
    cfg: ChannelConfig,
    structure: SignalStructure,
    t_s: f64,
    wavelength_m: f64,
    chip_m: f64,
    designed: Designed,
    state: ChannelState,
    epoch: u64,
    correlator: CorrelatorModel,
    symbols: SymbolGenerator,
    search_rng: NavRng,
    carrier_nco: CarrierNco,
    code_nco: CodeNco,
    carrier_filter: CarrierLoopFilter,
    code_filter: CodeLoopFilter,
    /// Carrier loop output for the coming interval (a residual when the feed-forward is on).
    loop_doppler_hz: f64,
    /// DLL output for the coming interval, chips/s.
    dll_rate_cps: f64,
    ff: FeedForward,
    /// (aiding fed forward, clock drift fed forward).
    ff_key: (bool, bool),
    pld: PhaseLockDetector,
    cn0_est: Cn0Estimator,
    code_lock: CodeLockDetector,
    pld_fails: LockCounter,
    cn0_fails: LockCounter,
    code_fails: LockCounter,
    cn0_hz: f64,
    pld_last: f64,
    /// Prompt amplitude, C/N0 and noise floor ([`SignalMeter`]).
    meter: SignalMeter,
    /// The PLL discriminator of this signal in tracking.
    discriminator: PllDiscriminator,
    prev_prompt: Option<Iq>,
    overlay_sync: OverlaySync,
    overlay_offset: Option<i64>,
    overlay_attempts: u32,
    bit_sync: BitSync,
    bit_edge: Option<i64>,
    pld_align_pending: bool,
    half_cycle_ambiguous: bool,
    pull_in_phase: PullInPhase,
    pull_in_epochs: u64,
    pull_in_lock_run: u32,
    dll_err_sum: f64,
    dll_err_n: u32,
    search: SearchPass,
    search_start_epoch: u64,
    search_passes: u32,
    pending_verify_s: f64,
    loss_epoch: u64,
    hold_doppler_hz: f64,
    hold_residual_doppler_hz: f64,
    pll_bw_hz: f64,
    dll_bw_hz: f64,
    phase_residual_cyc: f64,
    /// The phase error smoothed over [`DOPPLER_BIAS_SMOOTHING_S`], cycles.
    phase_residual_smoothed_cyc: f64,
    slip_flag: bool,
    /// Intervals left at the DLL's settle bandwidth after a pull-in.
    dll_settle_left: u32,
    engage_needed: u32,
    engage_epochs: u32,
    engage_residual_doppler_sum_hz: f64,
    engage_clock: bool,
}

impl Channel {
    /// A channel for `signal` in cold acquisition around `cold_doppler_center_hz`; random
    /// streams `gnss.tracking.correlator-noise`, `gnss.tracking.data-bits`,
    /// `gnss.tracking.search`, instance `instance`.
    pub fn new(
        cfg: &ChannelConfig,
        signal: Signal,
        seed: u64,
        instance: u32,
        cold_doppler_center_hz: f64,
    ) -> Result<Self, ChannelError> {
        cfg.validate()?;
        let t = cfg.integration_s;
        let structure = SignalStructure::of(signal);
        let p = structure.params;
        let design = |bw: f64| {
            if cfg.pll.correct_discrete_bandwidth {
                design_bandwidth_hz(cfg.pll.order, bw, t)
            } else {
                bw
            }
        };
        let designed = Designed {
            pll_pull_in: design(cfg.pll.pull_in_bw_hz),
            pll_unaided: design(cfg.pll.unaided_bw_hz),
            pll_aided: design(cfg.pll.aided_bw_hz),
            pll_aided_without_clock: design(cfg.pll.aided_without_clock_bw_hz),
        };
        let window = |m: &LockModeConfig| (m.window_s / t).round().max(1.0) as u32;
        let l = &cfg.lock;
        let search = SearchPass::new(
            SearchKind::Cold,
            &cfg.search,
            cold_window(&cfg.search),
            structure.code_length_chips() as f64,
            t,
            0.0,
        );
        let mut ch = Channel {
            cfg: cfg.clone(),
            structure,
            t_s: t,
            wavelength_m: p.wavelength_m(),
            chip_m: p.chip_m(),
            designed,
            state: ChannelState::Acquisition,
            epoch: 0,
            correlator: CorrelatorModel::new(cfg.dll.spacing_chips, t, seed, instance)?,
            symbols: SymbolGenerator::new(structure, seed, instance),
            search_rng: rng::stream(seed, "gnss.tracking.search", instance),
            carrier_nco: CarrierNco::new(LongPhase::ZERO, cold_doppler_center_hz),
            code_nco: CodeNco::new(LongPhase::ZERO, p.chip_rate_cps, p.carrier_hz),
            carrier_filter: CarrierLoopFilter::new(
                cfg.pll.order,
                t,
                designed.pll_pull_in,
                cfg.pll.fll_pull_in_bw_hz,
                cold_doppler_center_hz,
            ),
            code_filter: CodeLoopFilter::new(cfg.dll.order, t, cfg.dll.pull_in_bw_hz),
            loop_doppler_hz: cold_doppler_center_hz,
            dll_rate_cps: 0.0,
            ff: FeedForward::default(),
            ff_key: (false, false),
            pld: PhaseLockDetector::new(window(&l.pull_in), 1),
            cn0_est: Cn0Estimator::new(l.cn0_estimator_data, window(&l.pull_in), 20, t),
            code_lock: CodeLockDetector::new(
                window(&l.pull_in),
                false,
                l.code_lock_false_alarm,
                cfg.dll.spacing_chips,
            ),
            pld_fails: LockCounter::new(l.unaided.max_fails),
            cn0_fails: LockCounter::new(l.unaided.max_fails),
            code_fails: LockCounter::new(l.unaided.max_fails),
            cn0_hz: 0.0,
            pld_last: 0.0,
            discriminator: cfg.pll.discriminator_for(signal, structure.pilot()),
            meter: SignalMeter::new(
                t,
                cfg.pll.amplitude_time_constant_unaided_s,
                cfg.pll.noise_floor_time_constant_s,
            ),
            prev_prompt: None,
            overlay_sync: OverlaySync::new(structure.overlay, l.overlay_periods_per_bin, 2.0, 6.0),
            overlay_offset: None,
            overlay_attempts: 0,
            bit_sync: BitSync::new(
                structure.data_bit_code_periods.clamp(1, 20),
                (l.bit_sync_s / t).round() as u32,
                2.0,
                8,
            ),
            bit_edge: None,
            pld_align_pending: false,
            half_cycle_ambiguous: true,
            pull_in_phase: PullInPhase::Frequency,
            pull_in_epochs: 0,
            pull_in_lock_run: 0,
            dll_err_sum: 0.0,
            dll_err_n: 0,
            search,
            search_start_epoch: 0,
            search_passes: 0,
            pending_verify_s: 0.0,
            loss_epoch: 0,
            hold_doppler_hz: cold_doppler_center_hz,
            hold_residual_doppler_hz: 0.0,
            pll_bw_hz: cfg.pll.pull_in_bw_hz,
            dll_bw_hz: cfg.dll.pull_in_bw_hz,
            phase_residual_cyc: 0.0,
            phase_residual_smoothed_cyc: 0.0,
            slip_flag: false,
            dll_settle_left: 0,
            engage_needed: ((cfg.pll.aiding_engage_s / t).round() as u32).max(1),
            engage_epochs: 0,
            engage_residual_doppler_sum_hz: 0.0,
            engage_clock: false,
        };
        ch.apply_mode(Mode::PullIn, false);
        Ok(ch)
    }

    /// Hot start into unaided tracking (tests, benchmarks, a warm restart).
    pub fn start_tracking(&mut self, h: &HotStart) {
        self.carrier_nco = CarrierNco::new(h.carrier_phase_cyc, h.carrier_doppler_hz);
        self.code_nco.set_phase_chips(h.code_phase_chips);
        self.carrier_filter
            .reset(h.carrier_doppler_hz, h.carrier_doppler_rate_hz_per_s);
        self.loop_doppler_hz = h.carrier_doppler_hz;
        self.code_filter.reset(0.0);
        self.dll_rate_cps = 0.0;
        self.ff = FeedForward::default();
        self.ff_key = (false, false);
        self.engage_epochs = 0;
        self.engage_residual_doppler_sum_hz = 0.0;
        self.meter.seed(h.cn0_hz, h.noise_floor_ratio);
        self.cn0_hz = h.cn0_hz;
        self.prev_prompt = None;
        if self.structure.pilot() {
            self.overlay_offset = Some(0);
            self.half_cycle_ambiguous = false;
            self.meter.start_coherent_from_seed();
        } else {
            self.overlay_offset = None;
            self.half_cycle_ambiguous = true;
        }
        self.bit_edge = None;
        self.bit_sync.restart();
        self.state = ChannelState::TrackingUnaided;
        self.apply_mode(Mode::Unaided, false);
    }

    /// The state.
    pub fn state(&self) -> ChannelState {
        self.state
    }

    /// The configuration in use.
    pub fn config(&self) -> &ChannelConfig {
        &self.cfg
    }

    /// The signal's structure.
    pub fn structure(&self) -> &SignalStructure {
        &self.structure
    }

    /// The search pass in progress (Acquisition and Lost).
    pub fn search_pass(&self) -> Option<&SearchPass> {
        matches!(self.state, ChannelState::Acquisition | ChannelState::Lost).then_some(&self.search)
    }

    /// Steps one correlation interval.
    pub fn step(&mut self, inp: &EpochInput) -> ChannelOutput {
        self.epoch += 1;
        self.slip_flag = false;
        let mut events = ChannelEvents::default();
        let state_before = self.state;
        let truth = match self.state {
            ChannelState::Acquisition | ChannelState::Lost => self.step_search(inp, &mut events),
            _ => self.step_tracking(inp, &mut events),
        };
        let lost = state_before != ChannelState::Lost
            && state_before != ChannelState::Acquisition
            && self.state == ChannelState::Lost;
        let searching = matches!(self.state, ChannelState::Acquisition | ChannelState::Lost);
        if searching {
            self.phase_residual_cyc = 0.0;
            self.phase_residual_smoothed_cyc = 0.0;
        }
        ChannelOutput {
            state: self.state,
            code_phase_chips: self.code_nco.phase_chips(),
            carrier_phase_cyc: self.carrier_nco.phase_cyc(),
            carrier_doppler_hz: if searching {
                self.carrier_nco.doppler_hz()
            } else {
                self.ff.doppler_hz + self.carrier_filter.freq_hz()
            },
            carrier_doppler_rate_hz_per_s: if searching {
                0.0
            } else {
                self.ff.doppler_rate_hz_per_s + self.carrier_filter.freq_rate_hz_per_s()
            },
            carrier_doppler_end_hz: if searching {
                self.carrier_nco.doppler_hz()
            } else {
                self.ff.doppler_hz
                    + 0.5 * self.t_s * self.ff.doppler_rate_hz_per_s
                    + self.carrier_filter.freq_hz()
                    - FREQ_STATE_LEAD * self.t_s * self.carrier_filter.freq_rate_hz_per_s()
                    + self.carrier_filter.proportional_gain_hz_per_cyc()
                        * self.phase_residual_smoothed_cyc
            },
            code_rate_cps: self.code_nco.rate_cps(),
            cn0_est_hz: self.cn0_now_hz().max(1e-3),
            pll_bw_hz: self.pll_bw_hz,
            dll_bw_hz: self.dll_bw_hz,
            aided: self.state == ChannelState::TrackingAided,
            phase_residual_cyc: self.phase_residual_cyc,
            phase_lock_indicator: self.pld_last,
            observables_valid: self.state.tracking(),
            settling: self.state.tracking() && self.dll_settle_left > 0,
            loss_of_lock: lost,
            cycle_slip_possible: self.slip_flag || lost,
            half_cycle_ambiguous: self.half_cycle_ambiguous,
            events,
            truth,
        }
    }

    /// The C/N0 estimate now: the signal meter's while tracking with the referenced
    /// estimator (it follows a jammer within milliseconds, where a window estimate is up to
    /// a window old), else the last window's.
    fn cn0_now_hz(&self) -> f64 {
        if self.state.tracking() && self.cn0_est.kind() == Cn0EstimatorKind::Referenced {
            self.meter.cn0_eff_hz().max(CN0_FLOOR_HZ)
        } else {
            self.cn0_hz
        }
    }

    fn window_epochs(&self, m: &LockModeConfig) -> u32 {
        (m.window_s / self.t_s).round().max(1.0) as u32
    }

    /// Bandwidths, detector windows and counters of a mode. `clock`: the aided loop has the
    /// clock drift fed forward.
    fn apply_mode(&mut self, mode: Mode, clock: bool) {
        let c = &self.cfg;
        let pilot_synced = self.structure.pilot() && self.overlay_offset.is_some();
        let (pll_nominal, pll_designed, fll, dll, lock, tau) = match mode {
            Mode::PullIn => (
                c.pll.pull_in_bw_hz,
                self.designed.pll_pull_in,
                c.pll.fll_pull_in_bw_hz,
                c.dll.pull_in_bw_hz,
                c.lock.pull_in.clone(),
                c.pll.amplitude_time_constant_unaided_s,
            ),
            Mode::Unaided => (
                c.pll.unaided_bw_hz,
                self.designed.pll_unaided,
                0.0,
                c.dll.unaided_bw_hz,
                c.lock.unaided.clone(),
                c.pll.amplitude_time_constant_unaided_s,
            ),
            Mode::Aided => {
                let (n, d) = if clock {
                    (c.pll.aided_bw_hz, self.designed.pll_aided)
                } else {
                    (
                        c.pll.aided_without_clock_bw_hz,
                        self.designed.pll_aided_without_clock,
                    )
                };
                (
                    n,
                    d,
                    0.0,
                    c.dll.aided_bw_hz,
                    c.lock.aided.clone(),
                    c.pll.amplitude_time_constant_aided_s,
                )
            }
        };
        self.carrier_filter.set_bandwidths(pll_designed, fll);
        let dll = if self.dll_settle_left > 0 && mode != Mode::PullIn {
            c.dll.settle_bw_hz
        } else {
            dll
        };
        self.code_filter.set_bandwidth(dll);
        self.pll_bw_hz = pll_nominal;
        self.dll_bw_hz = dll;
        self.meter.set_time_constant(tau);
        let w = self.window_epochs(&lock);
        let block = if mode == Mode::PullIn {
            1
        } else if pilot_synced {
            w
        } else if self.bit_edge.is_some() {
            self.structure.data_bit_code_periods
        } else {
            1
        };
        self.pld.reconfigure(w, block);
        self.meter.set_window(w);
        let kind = if pilot_synced && mode != Mode::PullIn {
            c.lock.cn0_estimator_pilot
        } else {
            c.lock.cn0_estimator_data
        };
        self.cn0_est.reconfigure(kind, w, 20);
        self.code_lock.reconfigure(
            w,
            pilot_synced && mode != Mode::PullIn,
            c.lock.code_lock_false_alarm,
        );
        self.pld_fails.reset(lock.max_fails);
        self.cn0_fails.reset(lock.max_fails);
        self.code_fails.reset(lock.max_fails);
    }

    fn truth_errors(
        inp: &EpochInput,
        c0: LongPhase,
        c1: LongPhase,
        k0: LongPhase,
        k1: LongPhase,
        t_s: f64,
    ) -> (IntervalErrors, LongPhase, LongPhase) {
        let true_code_mid = inp
            .code_phase_start_chips
            .midpoint(inp.code_phase_end_chips);
        let nco_code_mid = k0.midpoint(k1);
        let err = IntervalErrors {
            code_phase_error_chips: true_code_mid.minus(nco_code_mid),
            carrier_phase_error_cyc: inp
                .carrier_phase_start_cyc
                .midpoint(inp.carrier_phase_end_cyc)
                .minus(c0.midpoint(c1)),
            doppler_error_hz: (inp.carrier_phase_end_cyc.minus(inp.carrier_phase_start_cyc)
                - c1.minus(c0))
                / t_s,
        };
        (err, true_code_mid, nco_code_mid)
    }

    fn step_tracking(&mut self, inp: &EpochInput, ev: &mut ChannelEvents) -> TruthDiagnostics {
        let t = self.t_s;
        // 1. Aiding-driven mode changes, before this interval's NCO is set.
        let aid_ok = inp.aiding.status == AidingStatus::Valid;
        let clock_ok = inp.aiding.clock_drift_valid;
        let mut engaged_now = false;
        match self.state {
            ChannelState::TrackingUnaided
                if aid_ok
                    && self.engage_epochs >= self.engage_needed
                    && clock_ok == self.engage_clock =>
            {
                self.state = ChannelState::TrackingAided;
                self.apply_mode(Mode::Aided, clock_ok);
                engaged_now = true;
                ev.push(ChannelEvent::AidingEngaged {
                    clock_drift_aided: clock_ok,
                });
            }
            ChannelState::TrackingAided if !aid_ok => {
                self.state = ChannelState::TrackingUnaided;
                self.apply_mode(Mode::Unaided, false);
                ev.push(ChannelEvent::AidingDropped {
                    status: inp.aiding.status,
                });
            }
            _ => {}
        }
        // 2. The feed-forward; the loop re-expressed when its composition changes.
        let aided = self.state == ChannelState::TrackingAided;
        let key = (aided, aided && clock_ok);
        let ff = if aided {
            FeedForward::from_aiding(&inp.aiding, key.1, self.wavelength_m, t)
        } else {
            FeedForward::default()
        };
        if engaged_now {
            // Residual states: the engagement window's mean NCO-minus-feed-forward Doppler and
            // a zero residual rate (see `PllConfig::aiding_engage_s`); the 3rd order is kept.
            let w_res = self.engage_residual_doppler_sum_hz / f64::from(self.engage_epochs.max(1));
            self.carrier_filter.reset(w_res, 0.0);
            self.loop_doppler_hz = w_res;
        } else if key != self.ff_key {
            // Aiding dropped (add back the last feed-forward, extrapolated over one interval:
            // exact to the INS's rate, so the widened loop starts on its dynamics), or the
            // clock drift came or went while aided (its term moves between feed-forward and
            // residual).
            let prev = if self.ff_key.0 {
                self.ff.extrapolated(t)
            } else {
                FeedForward::default()
            };
            let d = ff.doppler_hz - prev.doppler_hz;
            self.carrier_filter
                .shift_states(d, ff.doppler_rate_hz_per_s - prev.doppler_rate_hz_per_s);
            self.loop_doppler_hz -= d;
            if aided && self.ff_key.0 {
                let (n, dsg) = if key.1 {
                    (self.cfg.pll.aided_bw_hz, self.designed.pll_aided)
                } else {
                    (
                        self.cfg.pll.aided_without_clock_bw_hz,
                        self.designed.pll_aided_without_clock,
                    )
                };
                self.carrier_filter.set_bandwidths(dsg, 0.0);
                self.pll_bw_hz = n;
            }
        }
        self.ff_key = key;
        self.ff = ff;
        // 3. NCOs over the interval.
        let f_nco = ff.doppler_hz + self.loop_doppler_hz;
        self.carrier_nco.set_doppler_hz(f_nco);
        self.code_nco
            .set_rate_carrier_aided(f_nco, self.dll_rate_cps);
        let (c0, c1) = self.carrier_nco.advance(t);
        let (k0, k1) = self.code_nco.advance(t);
        // The engagement window: unaided with valid aiding, NCO minus feed-forward Doppler.
        if self.state == ChannelState::TrackingUnaided && aid_ok {
            if self.engage_epochs > 0 && self.engage_clock != clock_ok {
                self.engage_epochs = 0;
                self.engage_residual_doppler_sum_hz = 0.0;
            }
            self.engage_clock = clock_ok;
            let c = FeedForward::from_aiding(&inp.aiding, clock_ok, self.wavelength_m, t);
            self.engage_residual_doppler_sum_hz += f_nco - c.doppler_hz;
            self.engage_epochs += 1;
        } else {
            self.engage_epochs = 0;
            self.engage_residual_doppler_sum_hz = 0.0;
        }
        // 4. Correlators.
        let (err, true_code_mid, nco_code_mid) = Self::truth_errors(inp, c0, c1, k0, k1, t);
        let symbol = self.symbols.symbol(true_code_mid);
        let corr = self.correlator.correlate(&err, inp.cn0_eff_hz, symbol);
        // 5. Symbol wipe-off with the receiver's own overlay estimate.
        let period = self.structure.code_period(nco_code_mid);
        let wipe = match self.overlay_offset {
            Some(s) if self.structure.pilot() => self.structure.overlay_chip(period, s),
            _ => 1.0,
        };
        let (e, p, l) = (
            corr.early.scaled(wipe),
            corr.prompt.scaled(wipe),
            corr.late.scaled(wipe),
        );
        let pilot_synced = self.structure.pilot() && self.overlay_offset.is_some();
        // 6. Discriminators (with the amplitude estimated before this interval) and loops.
        let in_pull_in = self.state == ChannelState::PullIn;
        let amplitude = self.meter.amplitude();
        let (phase_err, freq_err) = if in_pull_in {
            let f = self.prev_prompt.map_or(0.0, |q| fll_atan_hz(q, p, t));
            (pll_costas_cyc(p), f)
        } else {
            let d: PllDiscriminator = self.discriminator;
            let rho = 0.5 * amplitude * amplitude;
            (d.phase_error_cyc(p, pilot_synced, amplitude, rho), 0.0)
        };
        let spacing = self.cfg.dll.spacing_chips;
        let dll_err = if in_pull_in {
            dll_emle_normalised_chips(e, l, spacing)
        } else if pilot_synced && self.cfg.dll.discriminator_pilot == DllDiscriminator::Coherent {
            dll_coherent_chips(e, l, amplitude)
        } else {
            dll_emlp_chips(e, l, spacing, amplitude)
        };
        self.phase_residual_cyc = phase_err;
        self.phase_residual_smoothed_cyc += (self.t_s / DOPPLER_BIAS_SMOOTHING_S).min(1.0)
            * (phase_err - self.phase_residual_smoothed_cyc);
        self.loop_doppler_hz = self.carrier_filter.update(phase_err, freq_err);
        self.dll_rate_cps = self.code_filter.update(dll_err);
        if self.dll_settle_left > 0 && !in_pull_in {
            self.dll_settle_left -= 1;
            if self.dll_settle_left == 0 {
                let bw = if self.state == ChannelState::TrackingAided {
                    self.cfg.dll.aided_bw_hz
                } else {
                    self.cfg.dll.unaided_bw_hz
                };
                // The wide loop's rate state is its noise (mm/s of chips at 1 Hz), which the
                // narrow loop would integrate for seconds (0.6 m over 5 s, measured): the true
                // code-carrier divergence rate is a few cm/s at most, so it restarts at zero,
                // as at the end of pull-in.
                self.code_filter.reset(0.0);
                self.code_filter.set_bandwidth(bw);
                self.dll_bw_hz = bw;
            }
        }
        self.prev_prompt = Some(p);
        // The signal meter after use.
        self.meter.push(p, corr.noise, inp.noise_floor_ratio);
        // 7. Lock detectors.
        if self.pld_align_pending
            && let Some(edge) = self.bit_edge
            && (period - edge).rem_euclid(i64::from(self.structure.data_bit_code_periods)) == 0
        {
            let w = self.pld.window_epochs();
            self.pld
                .reconfigure(w, self.structure.data_bit_code_periods);
            self.pld_align_pending = false;
        }
        let pld = self.pld.push(p);
        if let Some(v) = pld {
            self.pld_last = v;
        }
        if let Some(c) = self.cn0_est.push(p, corr.noise) {
            self.cn0_hz = if self.cn0_est.kind() == Cn0EstimatorKind::Referenced {
                self.meter.cn0_eff_hz().max(CN0_FLOOR_HZ)
            } else {
                c
            };
            if self.state.tracking() {
                let min = self.mode_lock().cn0_min_dbhz;
                if self.cn0_fails.record(self.cn0_hz >= dbhz_to_hz(min)) {
                    self.declare_loss(LossReason::LowCn0, inp, ev);
                    return self.diag(&err);
                }
            }
        }
        let code_test = self.code_lock.push(e, p, l, corr.noise);
        // 8. State logic.
        if in_pull_in {
            self.dll_err_sum += dll_err;
            self.dll_err_n += 1;
            self.step_pull_in(pld, period, corr.prompt.scaled(1.0), inp, ev);
        } else {
            if let Some(test) = code_test
                && self.code_fails.record(test.passed())
            {
                self.declare_loss(LossReason::CodeLock, inp, ev);
                return self.diag(&err);
            }
            if let Some(cos2phi) = pld {
                let mode = self.mode_lock();
                let thr = mode.phase_lock_threshold;
                let v = if mode.phase_lock_indicator == PhaseLockIndicator::InPhase && pilot_synced
                {
                    self.pld.last_in_phase_mean() / self.meter.amplitude()
                } else {
                    cos2phi
                };
                if v < thr {
                    self.slip_flag = true;
                }
                if self.pld_fails.record(v >= thr) {
                    self.declare_loss(LossReason::PhaseLock, inp, ev);
                    return self.diag(&err);
                }
            }
            if !self.structure.pilot()
                && self.bit_edge.is_none()
                && let Some(r) = self.bit_sync.push(period, p.i)
                && let SyncAttempt::Locked(edge) = r
            {
                self.bit_edge = Some(edge);
                self.pld_align_pending = true;
                ev.push(ChannelEvent::BitSynced { edge_period: edge });
            }
        }
        self.diag(&err)
    }

    fn diag(&self, err: &IntervalErrors) -> TruthDiagnostics {
        TruthDiagnostics {
            carrier_phase_error_cyc: err.carrier_phase_error_cyc,
            code_phase_error_chips: err.code_phase_error_chips,
            doppler_error_hz: err.doppler_error_hz,
        }
    }

    fn mode_lock(&self) -> &LockModeConfig {
        match self.state {
            ChannelState::TrackingAided => &self.cfg.lock.aided,
            ChannelState::TrackingUnaided => &self.cfg.lock.unaided,
            _ => &self.cfg.lock.pull_in,
        }
    }

    fn step_pull_in(
        &mut self,
        pld: Option<f64>,
        period: i64,
        raw_prompt: Iq,
        inp: &EpochInput,
        ev: &mut ChannelEvents,
    ) {
        self.pull_in_epochs += 1;
        let thr = self.cfg.lock.pull_in.phase_lock_threshold;
        if let Some(v) = pld {
            let settled = self.dll_err_n > 0
                && (self.dll_err_sum / f64::from(self.dll_err_n)).abs()
                    < self.cfg.lock.pull_in_code_settled_chips;
            self.dll_err_sum = 0.0;
            self.dll_err_n = 0;
            if v >= thr && settled {
                self.pull_in_lock_run += 1;
            } else {
                self.pull_in_lock_run = 0;
                if self.pull_in_phase == PullInPhase::Overlay {
                    self.pull_in_phase = PullInPhase::Frequency;
                    self.overlay_sync.restart();
                }
            }
            if self.pull_in_phase == PullInPhase::Frequency
                && self.pull_in_lock_run >= self.cfg.lock.pull_in_lock_windows
            {
                if self.structure.pilot() {
                    self.pull_in_phase = PullInPhase::Overlay;
                    self.overlay_sync.restart();
                    // This interval's prompt is the overlay sync's first.
                } else {
                    self.enter_tracking(ev);
                    return;
                }
            }
        }
        if self.pull_in_phase == PullInPhase::Overlay
            && let Some(r) = self.overlay_sync.push(period, raw_prompt.i)
        {
            match r {
                SyncAttempt::Locked(lock) => {
                    self.overlay_offset = Some(lock.offset_periods);
                    if lock.inverted {
                        self.carrier_nco.shift_phase_cyc(0.5);
                    }
                    self.half_cycle_ambiguous = false;
                    ev.push(ChannelEvent::OverlaySynced {
                        offset_periods: lock.offset_periods,
                        half_cycle_corrected: lock.inverted,
                    });
                    self.enter_tracking(ev);
                    return;
                }
                SyncAttempt::Ambiguous => {
                    self.overlay_attempts += 1;
                    if self.overlay_attempts >= OVERLAY_ATTEMPTS {
                        self.declare_loss(LossReason::OverlaySyncFailed, inp, ev);
                        return;
                    }
                }
            }
        }
        if self.pull_in_epochs as f64 * self.t_s > self.cfg.lock.pull_in_timeout_s {
            self.declare_loss(LossReason::PullInTimeout, inp, ev);
        }
    }

    fn enter_tracking(&mut self, ev: &mut ChannelEvents) {
        self.state = ChannelState::TrackingUnaided;
        // The pull-in's frequency transient drove the code through the carrier aiding; the
        // DLL's rate state holds that transient, not a code-carrier divergence: tracking
        // starts from a zero rate (else it unwinds at 0.1 Hz, ~0.3 chip off on the way).
        self.code_filter.reset(0.0);
        self.dll_rate_cps = 0.0;
        self.dll_settle_left = (self.cfg.dll.settle_s / self.t_s).round() as u32;
        if self.structure.pilot() && self.overlay_offset.is_some() {
            self.meter.start_coherent();
        }
        self.bit_edge = None;
        self.bit_sync.restart();
        self.apply_mode(Mode::Unaided, false);
        self.slip_flag = true;
        ev.push(ChannelEvent::TrackingStarted {
            pull_in_s: self.pull_in_epochs as f64 * self.t_s,
        });
    }

    fn enter_pull_in(&mut self, doppler_hz: f64) {
        self.state = ChannelState::PullIn;
        self.carrier_filter.reset(doppler_hz, 0.0);
        self.loop_doppler_hz = doppler_hz;
        self.code_filter.reset(0.0);
        self.dll_rate_cps = 0.0;
        self.ff = FeedForward::default();
        self.ff_key = (false, false);
        self.overlay_offset = None;
        self.overlay_attempts = 0;
        self.overlay_sync.restart();
        self.bit_edge = None;
        self.pld_align_pending = false;
        self.half_cycle_ambiguous = true;
        self.prev_prompt = None;
        self.meter.restart();
        self.pull_in_phase = PullInPhase::Frequency;
        self.pull_in_epochs = 0;
        self.pull_in_lock_run = 0;
        self.dll_err_sum = 0.0;
        self.dll_err_n = 0;
        self.apply_mode(Mode::PullIn, false);
    }

    fn declare_loss(&mut self, reason: LossReason, inp: &EpochInput, ev: &mut ChannelEvents) {
        let reason = match reason {
            LossReason::PhaseLock | LossReason::CodeLock
                if self.cn0_fails.fails() > 0
                    || self.cn0_hz < dbhz_to_hz(self.mode_lock().cn0_min_dbhz) =>
            {
                LossReason::LowCn0
            }
            r => r,
        };
        ev.push(ChannelEvent::LossOfLock {
            reason,
            state: self.state,
        });
        let aided = self.state == ChannelState::TrackingAided;
        self.hold_doppler_hz = self.ff.doppler_hz + self.carrier_filter.freq_hz();
        self.hold_residual_doppler_hz = if aided {
            self.carrier_filter.freq_hz()
        } else {
            0.0
        };
        self.state = ChannelState::Lost;
        self.meter.stop_coherent();
        self.loss_epoch = self.epoch;
        self.search_start_epoch = self.epoch;
        self.search_passes = 0;
        self.pending_verify_s = 0.0;
        self.ff = FeedForward::default();
        self.ff_key = (false, false);
        self.start_pass(inp.aiding.status == AidingStatus::Valid);
    }

    fn start_pass(&mut self, aided: bool) {
        let (kind, window) = if self.state == ChannelState::Acquisition {
            (SearchKind::Cold, cold_window(&self.cfg.search))
        } else {
            let since = (self.epoch - self.loss_epoch) as f64 * self.t_s;
            (
                SearchKind::Reacquisition,
                reacquisition_window(
                    &self.cfg.search,
                    since,
                    aided,
                    self.wavelength_m,
                    self.chip_m,
                    self.structure.code_length_chips() as f64,
                ),
            )
        };
        self.search = SearchPass::new(
            kind,
            &self.cfg.search,
            window,
            self.structure.code_length_chips() as f64,
            self.t_s,
            self.pending_verify_s,
        );
        self.pending_verify_s = 0.0;
    }

    fn step_search(&mut self, inp: &EpochInput, ev: &mut ChannelEvents) -> TruthDiagnostics {
        let t = self.t_s;
        let aid_ok = inp.aiding.status == AidingStatus::Valid;
        let f = if self.state == ChannelState::Lost && aid_ok {
            FeedForward::from_aiding(
                &inp.aiding,
                inp.aiding.clock_drift_valid,
                self.wavelength_m,
                t,
            )
            .doppler_hz
                + self.hold_residual_doppler_hz
        } else {
            self.hold_doppler_hz
        };
        self.carrier_nco.set_doppler_hz(f);
        self.code_nco.set_rate_carrier_aided(f, 0.0);
        let (c0, c1) = self.carrier_nco.advance(t);
        let (k0, k1) = self.code_nco.advance(t);
        let (err, _, _) = Self::truth_errors(inp, c0, c1, k0, k1, t);
        if !self.search.step(inp.cn0_eff_hz) {
            return self.diag(&err);
        }
        let code_len = self.structure.code_length_chips() as f64;
        let code_err = inp.code_phase_end_chips.minus(k1);
        let doppler_err = inp.carrier_phase_end_cyc.minus(inp.carrier_phase_start_cyc) / t - f;
        let o = evaluate_pass(
            &self.cfg.search,
            &self.search,
            code_len,
            code_err,
            doppler_err,
            &mut self.search_rng,
        );
        self.search_passes += 1;
        ev.push(ChannelEvent::SearchPassCompleted {
            kind: self.search.kind,
            cells: self.search.cost.cells,
            pass_s: self.search.epochs_total() as f64 * t,
            detection_probability: o.pd,
            detected: o.detected,
            false_alarm: o.false_alarm,
        });
        if o.detected {
            let mut c = k1.plus(o.code_correction_chips);
            if self.search.window.code_halfwidth_chips.is_none() {
                // Whole-code search: the code-period count is taken from the truth (in a
                // receiver: overlay sync and the navigation message's time tag).
                let k = (inp.code_phase_end_chips.minus(c) / code_len).round();
                c = c.plus(k * code_len);
            }
            self.code_nco.set_phase_chips(c);
            let f_new = f + o.doppler_correction_hz;
            self.carrier_nco.set_doppler_hz(f_new);
            ev.push(ChannelEvent::Acquired {
                kind: self.search.kind,
                search_s: (self.epoch - self.search_start_epoch) as f64 * t,
                passes: self.search_passes,
            });
            self.enter_pull_in(f_new);
        } else {
            if o.false_alarm {
                self.pending_verify_s = self.cfg.search.verify_s;
            }
            self.start_pass(aid_ok);
        }
        self.diag(&err)
    }
}
