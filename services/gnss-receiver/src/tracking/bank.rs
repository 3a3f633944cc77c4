//! The channel bank: the tracking receiver's observables (`gnss.mode = "tracking"`).
//!
//! Every correlation interval (1 ms) it takes the true signal of each satellite on a channel
//! from the [`SignalEnvironment`] (code phase = the received code's transmit time times Rc;
//! carrier phase relative to the nominal replica, including the common oscillator phase;
//! (C/N0)_eff under the jammers), projects the nav computer's aiding onto the line of sight at
//! the middle of the interval, and steps the [`Channel`]. At any instant its observables are
//! read off the NCOs: pseudorange `c (t_rx - code_phase / Rc)`, carrier phase (RINEX `L` =
//! minus the NCO's accumulated phase), Doppler from the loop, C/N0 from the estimator, LLI
//! from the lock detector; their sigmas for the solver's weights from the estimated C/N0 and
//! the bandwidths in use.
//!
//! ## Aiding
//! The latest aiding delivered (time of validity at or before the step minus the declared
//! aiding-link latency) is extrapolated from its time of validity to the middle of the
//! interval with its acceleration and jerk ([`crate::aiding::extrapolate`]: latency
//! compensation, oracle trap 3) and projected on the satellite's line of sight
//! ([`crate::aiding::los`], eq. 17-19). Aiding older than `aiding_max_age_s`, or not flagged
//! valid by the nav computer, makes the channel widen back to its unaided bandwidth. The
//! aiding comes into each interval as an argument ([`crate::aiding::EpochAiding`]: the latest
//! message and, in real time, the instant it took over inside the interval); its validity and
//! age are checked once per interval (and once for the previous aiding of a switched one),
//! for all channels, by `check_aiding`.
//!
//! ## The common clock in aided mode (oracle trap 1)
//! The receiver-oscillator drift is common to all channels and not in the INS aiding; left
//! in a 1 Hz loop's residual it costs 73 deg rms (S = 11 rad^2/s^3). The bank runs a
//! **common clock loop**: each interval it averages the carrier discriminators of the
//! aided channels (weighted by their C/N0 estimates, in metres of range so that L1 and L3
//! channels add), filters the mean with a 3rd-order loop of bandwidth `clock_loop_bw_hz`
//! (5 Hz) and feeds its drift to every aided NCO with the aiding. The common mode then sees
//! the clock loop and the channel loop in parallel (a wider, still 3rd-order loop: stable
//! for any pair of bandwidths), the differential mode only the 1 Hz channel loop. The
//! clock loop's noise is the mean of N discriminators: at 12 channels and 5 Hz it adds
//! 5/12 of a 1 Hz loop's thermal variance and leaves 6.5 deg of oscillator, about 1.5 dB
//! of the aided J/S limit (the optimum for 12 channels; fewer channels want it wider).
//!
//! The loop starts from the first PVT's clock-drift solution (from unaided Dopplers) and is
//! re-seeded from each PVT while no channel is aided. A PVT's drift is *not* used while the
//! loop runs: it is measured on NCOs already steered by the loop's drift, and re-setting
//! the feed-forward to it counts the loop's own residual twice (a positive feedback that
//! runs away in seconds). With `clock_aiding = "none"` no drift is fed and an aided channel
//! runs at `pll.aided_without_clock_bw_hz` instead (it then tracks the oscillator itself).

//! ## Start
//! At the scenario's start the receiver is taken to be running already: the channels of the
//! first selection start tracking unaided from a hot start (the state a completed pull-in
//! leaves). Satellites that join later, and channels that lose lock, go through the search
//! model of [`super::acquisition`] and pull-in.

use super::acquisition::SearchConfig;
use super::channel::{
    AidingInput, AidingStatus, Channel, ChannelError, ChannelEvent, ChannelOutput, EpochInput,
    HotStart, LossReason,
};
use super::config::{ChannelConfig, DllConfig, LockConfig, PllConfig};
use super::jitter::{dll_sigma_chips, pll_sigma_rad};
use super::nco::LongPhase;
use super::truth::{SLIP_BLOCK_INTERVALS, TrueSlipCounter};
use crate::aiding::EpochAiding;
use crate::gnss::{C_MPS, GpsTime, SatId};
use crate::observables::{ChannelObs, EpochObs, Observables};
use crate::sim::environment::{SatSignal, SignalEnvironment};
use navbox_common::config::ConfigError;
use navbox_protocol::Aiding;
use navbox_trajectory::TruthSample;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

pub use super::clock_estimator::ClockAiding;
use super::clock_estimator::{ClockEstimator, OutlierScreen};

/// What the loops are aided by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AidingSource {
    /// The nav computer's aiding (the system).
    #[default]
    Nav,
    /// Experiment: the nav computer's aiding messages with their timing kept and their
    /// kinematics replaced by the true antenna's at their time of validity (the loops'
    /// limit with perfect aiding: `navbox js-sweep --aiding truth`).
    Truth,
}

/// `[gnss.tracking]`: the tracking receiver. Defaults: the paper's loops (3rd-order PLL
/// 42 Hz unaided, 1 Hz aided; DLL 0.1 Hz carrier-aided), 1 ms correlation intervals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingConfig {
    /// Carrier loop (bandwidths per mode).
    pub pll: PllConfig,
    /// Code loop.
    pub dll: DllConfig,
    /// Lock detection, C/N0 estimation, symbol sync.
    pub lock: LockConfig,
    /// Acquisition and reacquisition search.
    pub search: SearchConfig,
    /// Aiding older than this (from its time of validity to the middle of the interval) is
    /// stale: the channel widens to unaided, s.
    pub aiding_max_age_s: f64,
    /// The receiver-clock drift fed forward with the aiding.
    pub clock_aiding: ClockAiding,
    /// Noise bandwidth of the common clock loop, Hz.
    pub clock_loop_bw_hz: f64,
    /// Per-channel status messages (`gnss_tracking`), Hz.
    pub status_rate_hz: f64,
    /// Where the aiding's kinematics come from.
    pub aiding_source: AidingSource,
    /// Extrapolate the aiding from its time of validity to each interval's middle with its
    /// velocity, acceleration and jerk (latency compensation, oracle trap 3); `false` uses
    /// it as if it were current (the naive receiver, for the latency experiment).
    pub aiding_extrapolation: bool,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        TrackingConfig {
            pll: PllConfig::default(),
            dll: DllConfig::default(),
            lock: LockConfig::default(),
            search: SearchConfig::default(),
            aiding_max_age_s: 0.05,
            clock_aiding: ClockAiding::default(),
            clock_loop_bw_hz: 5.0,
            status_rate_hz: 10.0,
            aiding_source: AidingSource::Nav,
            aiding_extrapolation: true,
        }
    }
}

impl TrackingConfig {
    /// The channel configuration (1 ms correlation intervals).
    pub fn channel_config(&self) -> ChannelConfig {
        ChannelConfig {
            integration_s: INTERVAL_S,
            pll: self.pll.clone(),
            dll: self.dll.clone(),
            lock: self.lock.clone(),
            search: self.search.clone(),
        }
    }

    /// Checks every key; errors name `<prefix>.<key>`.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        self.channel_config().validate().map_err(|c| {
            ConfigError::new(
                c.source_name,
                c.key.replacen("tracking.", &format!("{prefix}."), 1),
                c.problem,
            )
        })?;
        let err = |k: &str, p: String| ConfigError::key(format!("{prefix}.{k}"), p);
        if !(self.aiding_max_age_s.is_finite() && (1e-3..=1.0).contains(&self.aiding_max_age_s)) {
            return Err(err(
                "aiding_max_age_s",
                format!("must be in [0.001, 1] s, got {}", self.aiding_max_age_s),
            ));
        }
        if !(self.clock_loop_bw_hz.is_finite() && (0.5..=50.0).contains(&self.clock_loop_bw_hz)) {
            return Err(err(
                "clock_loop_bw_hz",
                format!("must be in [0.5, 50] Hz, got {}", self.clock_loop_bw_hz),
            ));
        }
        if !(self.status_rate_hz.is_finite() && (0.1..=100.0).contains(&self.status_rate_hz)) {
            return Err(err(
                "status_rate_hz",
                format!("must be in [0.1, 100] Hz, got {}", self.status_rate_hz),
            ));
        }
        Ok(())
    }
}

/// The correlation interval, s.
pub const INTERVAL_S: f64 = 1e-3;

/// The noise of the reported Doppler, as a multiple of `sigma_phase (cycles) x Bn`: measured
/// 0.38 Hz rms at 42 Hz and ~45 dB-Hz (`sigma_phase` 0.0058 cycles) on the paper's 50 g
/// trajectory (0.27 Hz static), test `paper_hd_dynamics_unaided`; used for the solver's
/// Doppler weights.
const DOPPLER_SIGMA_PER_PHASE_SIGMA_BN: f64 = 1.6;
/// The correlation interval, ns.
pub const INTERVAL_NS: u64 = 1_000_000;

/// One channel and its satellite.
struct Slot {
    sat: SatId,
    ch: Channel,
    /// True phases at the end of the previous interval.
    code_end: LongPhase,
    carrier_end: LongPhase,
    last: Option<ChannelOutput>,
    /// The last interval's signal (geometry for the observables).
    signal: Option<SatSignal>,
    /// Joined at this interval (its phases are those at its end: nothing to step yet).
    fresh: bool,
    /// The aided Doppler's support: the NCO phase corrected by the smoothed discriminator.
    doppler: AidedDoppler,
    /// Simulation truth: the channel's true cycle slips.
    slips: TrueSlipCounter,
    /// This interval's contribution to the common clock measurement: discriminator (m,
    /// Doppler sign) and its variance (m^2).
    clock_y: Option<(f64, f64)>,
    /// Screening of this channel's contributions.
    screen: OutlierScreen,
}

/// The aided channel's Doppler, measured independently of the aiding.
///
/// An aided 1 Hz loop follows the signal only within its bandwidth: an aiding error at the
/// manoeuvre frequency (an attitude error times 50 g, oscillating at 1 rad/s) passes half
/// into the NCO (`(omega / omega0)^3` = 0.49 at 1 Hz). A Doppler read off the NCO then
/// carries the INS's own error back to the filter that must estimate it (measured: 0.05 m/s
/// against a reported 0.7 mm/s). What the loop failed to follow is in its discriminator:
/// the true phase is the NCO's plus the phase error `e`, so the true Doppler is the NCO's
/// plus `de/dt`. The bank smooths `e` (`PHASE_SMOOTHING_S`) and adds its rate over the last
/// `DOPPLER_WINDOW` intervals to the loop's end-of-interval Doppler (which already carries
/// the aiding's dynamics). The error of `de/dt` being the window's mean rather than its end
/// is a fraction `omega T_d / 2` (5% at 1 rad/s) of an already small leak; its noise is the
/// smoothed discriminator's at both ends of the window.
struct AidedDoppler {
    ring: Box<[f64; DOPPLER_WINDOW]>,
    /// Valid consecutive entries (reset by a loss of lock or a possible slip).
    len: usize,
    head: usize,
    e_smoothed_cyc: f64,
}

/// Intervals in the aided Doppler's window.
const DOPPLER_WINDOW: usize = 100;
/// Time constant of the discriminator smoothing for the aided Doppler, s.
const PHASE_SMOOTHING_S: f64 = 0.02;

impl AidedDoppler {
    fn new() -> Self {
        AidedDoppler {
            ring: Box::new([0.0; DOPPLER_WINDOW]),
            len: 0,
            head: 0,
            e_smoothed_cyc: 0.0,
        }
    }

    fn reset(&mut self) {
        self.len = 0;
        self.e_smoothed_cyc = 0.0;
    }

    /// One interval of the channel's output.
    fn push(&mut self, o: &ChannelOutput) {
        if !(o.aided && o.observables_valid) || o.cycle_slip_possible {
            self.reset();
            return;
        }
        let alpha = INTERVAL_S / PHASE_SMOOTHING_S;
        self.e_smoothed_cyc = if self.len == 0 {
            o.phase_residual_cyc
        } else {
            self.e_smoothed_cyc + alpha * (o.phase_residual_cyc - self.e_smoothed_cyc)
        };
        self.ring[self.head] = self.e_smoothed_cyc;
        self.head = (self.head + 1) % DOPPLER_WINDOW;
        self.len = (self.len + 1).min(DOPPLER_WINDOW);
    }

    /// The rate of the smoothed phase error over the window, Hz, once it is full.
    fn residual_rate_hz(&self) -> Option<f64> {
        if self.len < DOPPLER_WINDOW {
            return None;
        }
        let newest = self.ring[(self.head + DOPPLER_WINDOW - 1) % DOPPLER_WINDOW];
        let oldest = self.ring[self.head];
        Some((newest - oldest) / ((DOPPLER_WINDOW - 1) as f64 * INTERVAL_S))
    }

    /// 1-sigma of [`Self::residual_rate_hz`] at C/N0 `cn0_hz` (linear): the smoothed
    /// coherent discriminator's noise at both ends of the window.
    fn sigma_hz(cn0_hz: f64) -> f64 {
        let alpha = INTERVAL_S / PHASE_SMOOTHING_S;
        let e_cyc = 1.0 / (2.0 * PI * (2.0 * cn0_hz * INTERVAL_S).sqrt());
        let smoothed = e_cyc * (alpha / (2.0 - alpha)).sqrt();
        2f64.sqrt() * smoothed / ((DOPPLER_WINDOW - 1) as f64 * INTERVAL_S)
    }
}

/// Counters of the tracking receiver (for the report and `summary.json`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingStats {
    /// Channels in use at the end.
    pub channels: u64,
    /// Channel-intervals stepped.
    pub channel_intervals: u64,
    /// Of them, tracking (observables valid).
    pub tracking_intervals: u64,
    /// Of them, tracking aided.
    pub aided_intervals: u64,
    /// Losses of lock: C/N0 too low.
    pub loss_of_lock_low_cn0: u64,
    /// Losses of lock: phase-lock indicator.
    pub loss_of_lock_phase: u64,
    /// Losses of lock: code lock.
    pub loss_of_lock_code: u64,
    /// Losses of lock: pull-in timed out.
    pub loss_of_lock_pull_in: u64,
    /// Losses of lock: overlay sync failed.
    pub loss_of_lock_overlay: u64,
    /// Searches that found the signal again after a loss of lock.
    pub reacquisitions: u64,
    /// Cold acquisitions (satellites that joined).
    pub acquisitions: u64,
    /// Aided tracking engaged.
    pub aiding_engaged: u64,
    /// Aided tracking dropped (back to unaided).
    pub aiding_dropped: u64,
    /// Events that did not fit a channel's per-interval buffer.
    pub events_dropped: u64,
    /// Simulation truth: carrier cycle slips ([`super::truth`]).
    #[serde(default)]
    pub truth_slips: u64,
}

impl TrackingStats {
    /// All losses of lock.
    pub fn loss_of_lock_events(&self) -> u64 {
        self.loss_of_lock_low_cn0
            + self.loss_of_lock_phase
            + self.loss_of_lock_code
            + self.loss_of_lock_pull_in
            + self.loss_of_lock_overlay
    }
    /// Fraction of channel-intervals with valid observables.
    pub fn locked_fraction(&self) -> f64 {
        self.tracking_intervals as f64 / self.channel_intervals.max(1) as f64
    }
}

/// A channel event with its satellite and time (for the events topic).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BankEvent {
    /// True GPS time of the interval's end.
    pub t: GpsTime,
    /// The channel's satellite.
    pub sat: SatId,
    /// What happened.
    pub event: BankEventKind,
}

/// What a bank event reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BankEventKind {
    /// The channel's own event.
    Channel(ChannelEvent),
    /// Simulation truth: the channel's carrier slipped by `cycles` ([`super::truth`]; not
    /// the receiver's knowledge, for experiments).
    TruthSlip {
        /// Signed size, cycles.
        cycles: f64,
    },
}

/// The tracking receiver's observables.
pub struct TrackingObservables {
    cfg: TrackingConfig,
    chcfg: ChannelConfig,
    env: SignalEnvironment,
    seed: u64,
    slots: Vec<Slot>,
    /// The observables of the last interval, built when first asked for
    /// ([`Observables::last`]): a closed loop reads them at its PVT epochs only, and their
    /// sigmas, C/N0 in dB-Hz and pseudoranges were 6 % of an interval's instructions. They
    /// are made of what the interval left (the slots' outputs and signals, the clock) and
    /// nothing an outside call can change before they are read (the `&mut` methods touch
    /// the events, the clock estimate and the blockage only), so they
    /// are the values an eager fill gave.
    out: std::cell::OnceCell<EpochObs>,
    /// The true time of the last interval (the observables' epoch).
    out_t: Option<GpsTime>,
    /// The channel list of the observables before the last ones, kept for reuse (no
    /// allocation per interval).
    out_spare: std::cell::Cell<Vec<ChannelObs>>,
    started: bool,
    clock: ClockEstimator,
    stats: TrackingStats,
    events: Vec<BankEvent>,
    /// Satellites blocked (no signal) at this interval: GNSS outages.
    blocked: bool,
    /// Age of the aiding used in the last interval (its middle minus the aiding's time of
    /// validity), s, if it was valid.
    aiding_age_s: Option<f64>,
    /// The tropospheric height profile of the last aiding message (its time of validity and
    /// position as the key).
    tropo: Option<((u64, [f64; 3]), crate::aiding::TropoModel)>,
}

/// An interval's aiding after its one check ([`TrackingObservables::check_aiding`]).
enum CheckedAiding {
    /// No aiding delivered yet.
    Absent,
    /// Not flagged valid (`Bad`) or too old (`Stale`).
    Refused(AidingStatus),
    /// Valid and fresh: its age at the interval's middle (s), its kinematics extrapolated
    /// there and the zenith troposphere at them.
    Fresh {
        age_s: f64,
        kin: crate::aiding::Kinematics,
        zenith: crate::aiding::LosAiding,
    },
}

/// The feed-forward of an interval whose aiding changed inside it: `old` for the fraction
/// `w_old` of it, `new` for the rest (the NCO's mean rate over the interval). A status
/// change is not blended: the new aiding decides the whole interval (the channels'
/// engagement needs many intervals of valid aiding anyway).
fn blend(old: &AidingInput, new: &AidingInput, w_old: f64) -> AidingInput {
    if old.status != AidingStatus::Valid || new.status != AidingStatus::Valid {
        return *new;
    }
    let mix = |a: f64, b: f64| w_old * a + (1.0 - w_old) * b;
    AidingInput {
        range_rate_mps: mix(old.range_rate_mps, new.range_rate_mps),
        range_accel_mps2: mix(old.range_accel_mps2, new.range_accel_mps2),
        range_jerk_mps3: mix(old.range_jerk_mps3, new.range_jerk_mps3),
        ..*new
    }
}

/// The noise floor over the thermal one on this satellite's channel, `N0_eff / N0`: the
/// nominal C/N0 (antenna pattern, no jammer) over the effective one. A blockage removes the
/// signal, not the jammer, so this is computed before it.
fn noise_floor_ratio(g: &SatSignal) -> f64 {
    if g.cn0_eff_hz > 0.0 {
        (g.cn0_hz / g.cn0_eff_hz).clamp(1.0, 1e12)
    } else {
        1e12
    }
}

/// A stable per-satellite instance number for the random streams.
fn instance(sat: SatId) -> u32 {
    (sat.system as u32) * 100 + u32::from(sat.prn)
}

impl TrackingObservables {
    /// The bank of `cfg` in `env`; random streams `gnss.tracking.*` of `seed`.
    pub fn new(
        cfg: &TrackingConfig,
        env: SignalEnvironment,
        seed: u64,
    ) -> Result<Self, ConfigError> {
        cfg.validate("gnss.tracking")?;
        let n = env.config().channels;
        // The receiver knows its oscillator (its datasheet): the simulated one's model.
        let osc = env.oscillator().power_law;
        Ok(TrackingObservables {
            chcfg: cfg.channel_config(),
            cfg: cfg.clone(),
            env,
            seed,
            slots: Vec::with_capacity(n),
            out: std::cell::OnceCell::from(EpochObs {
                channels: Vec::with_capacity(n),
                ..Default::default()
            }),
            out_t: None,
            out_spare: std::cell::Cell::new(Vec::new()),
            started: false,
            clock: ClockEstimator::new(cfg.clock_aiding, osc, INTERVAL_S, cfg.clock_loop_bw_hz),
            stats: TrackingStats::default(),
            events: Vec::with_capacity(64),
            blocked: false,
            aiding_age_s: None,
            tropo: None,
        })
    }

    /// The counters so far.
    pub fn stats(&self) -> TrackingStats {
        let mut s = self.stats;
        s.channels = self.slots.len() as u64;
        s
    }

    /// The events since the last call (drained).
    pub fn take_events(&mut self, into: &mut Vec<BankEvent>) {
        into.append(&mut self.events);
    }

    /// Age of the aiding the last interval used, s (None: no valid, fresh aiding).
    pub fn aiding_age_s(&self) -> Option<f64> {
        self.aiding_age_s
    }

    /// Clock jumps the common clock estimate detected.
    pub fn clock_jumps(&self) -> u64 {
        self.clock.jumps()
    }

    /// Channels that fed the common clock estimate at the last interval.
    pub fn clock_contributors(&self) -> usize {
        self.clock.contributors()
    }

    /// The common clock loop is feeding the aided NCOs.
    pub fn clock_aided(&self) -> bool {
        self.clock.valid()
    }

    /// The events since the last call (drained), each with its channel's C/N0 estimate,
    /// dB-Hz (0 when the channel has no output or has left).
    pub fn drain_events(&mut self) -> impl Iterator<Item = (BankEvent, f64)> + '_ {
        let slots = &self.slots;
        self.events.drain(..).map(move |e| {
            let cn0 = slots
                .iter()
                .find(|s| s.sat == e.sat)
                .and_then(|s| s.last.map(|o| o.cn0_est_dbhz()))
                .unwrap_or(0.0);
            (e, cn0)
        })
    }

    /// The channels now: satellite, last output, last signal.
    pub fn channels(
        &self,
    ) -> impl Iterator<Item = (SatId, Option<&ChannelOutput>, Option<&SatSignal>)> {
        self.slots
            .iter()
            .map(|s| (s.sat, s.last.as_ref(), s.signal.as_ref()))
    }

    /// A PVT's clock-drift solution and its variance: seeds the common clock estimate, and
    /// updates it while no channel contributes ([`ClockEstimator::pvt_drift`]).
    pub fn on_clock_solution(&mut self, drift_s_per_s: f64, drift_var_s2ps2: f64) {
        self.clock.pvt_drift(drift_s_per_s, drift_var_s2ps2);
    }

    /// No signal reaches the antenna (a GNSS outage) while `blocked`.
    pub fn set_blocked(&mut self, blocked: bool) {
        self.blocked = blocked;
    }

    /// True code and carrier phase of a signal received at true time `t`, both in the
    /// frame of the receiver's replicas, which run on its oscillator: the carrier phase is
    /// relative to the nominal carrier replica (so it carries the oscillator's phase,
    /// `-c dt_r / lambda`), and the code phase is the transmit time on the satellite's clock
    /// *minus the receiver clock's offset*, times Rc. Their rates then agree with carrier
    /// aiding (`Rc (1 + Doppler / f_c)`, the oscillator drift in both), as in a receiver
    /// whose NCOs and dumps all run on its clock, and `pseudorange = c (t - code / Rc)` with
    /// `t` the instant of the dump.
    fn true_phases(&self, g: &SatSignal, t: GpsTime) -> (LongPhase, LongPhase) {
        let dt_r = self.env.clock_bias_s();
        let rc = g.params.chip_rate_cps;
        // Transmit time on the satellite's clock: t - (rho + I + T)/c + dt_s; less dt_r; in
        // chips, the whole seconds of t in integer chips.
        let delay_s = (g.range_m + g.iono_m + g.trop_m) / C_MPS - g.sat_clock_s + dt_r;
        let code = LongPhase::new(t.whole_s() * rc as i64, rc * (t.frac_s() - delay_s));
        // Carrier: minus the phase range (code delay with the ionosphere advancing, the
        // receiver oscillator's phase in dt_r) over lambda.
        let lambda = g.params.wavelength_m();
        let carrier = LongPhase::from_f64(
            -(g.range_m + C_MPS * (dt_r - g.sat_clock_s) - g.iono_m + g.trop_m) / lambda,
        );
        (code, carrier)
    }

    /// The aiding `aiding` for the interval (or the part of it) whose middle is `t_mid_ns`,
    /// checked once for all channels: not flagged valid by the nav computer, or older than
    /// `aiding_max_age_s` there, it is refused (the channels widen to unaided); else it is
    /// extrapolated to `t_mid_ns` with the zenith troposphere at those kinematics.
    fn check_aiding(&mut self, aiding: Option<&Aiding>, t_mid_ns: u64) -> CheckedAiding {
        let Some(a) = aiding else {
            return CheckedAiding::Absent;
        };
        let age_s = match crate::aiding::age_if_usable(a, t_mid_ns, self.cfg.aiding_max_age_s) {
            Ok(age_s) => age_s,
            Err(crate::aiding::Unusable::NotValid) => {
                return CheckedAiding::Refused(AidingStatus::Bad);
            }
            Err(crate::aiding::Unusable::Stale) => {
                return CheckedAiding::Refused(AidingStatus::Stale);
            }
        };
        let kin = if self.cfg.aiding_extrapolation {
            crate::aiding::extrapolate(a, t_mid_ns)
        } else {
            crate::aiding::extrapolate(a, a.header.t_valid_ns)
        };
        let zenith = if self.env.config().troposphere {
            // One height profile per aiding message (keyed by its time of validity and
            // position), moved to each interval's extrapolated height.
            let key = (a.header.t_valid_ns, a.pos_ecef_m);
            let model = match &self.tropo {
                Some((k0, m)) if *k0 == key => *m,
                _ => {
                    let m = crate::aiding::TropoModel::at(&nalgebra::Vector3::from(a.pos_ecef_m));
                    self.tropo = Some((key, m));
                    m
                }
            };
            model.zenith(&kin)
        } else {
            crate::aiding::LosAiding::ZERO
        };
        CheckedAiding::Fresh { age_s, kin, zenith }
    }

    /// The checked aiding on the line of sight of the channel receiving `g`.
    fn aiding_input(&self, g: &SatSignal, aiding: &CheckedAiding) -> AidingInput {
        let (k, tz) = match aiding {
            CheckedAiding::Absent => return AidingInput::NONE,
            CheckedAiding::Refused(status) => {
                return AidingInput {
                    status: *status,
                    ..AidingInput::NONE
                };
            }
            CheckedAiding::Fresh { kin, zenith, .. } => (kin, zenith),
        };
        let sat_acc =
            crate::aiding::satellite_acc_ecef_mps2(&g.sat_pos_ecef_m, &g.sat_vel_ecef_mps);
        let l = crate::aiding::los(k, &g.sat_pos_ecef_m, &g.sat_vel_ecef_mps, &sat_acc);
        let tr = tz.slant(g.el_rad);
        AidingInput {
            status: AidingStatus::Valid,
            // The carrier Doppler is -(rho' + T' + c (ddt_r - ddt_s)) / lambda: fold the
            // tropospheric delay's rate and the satellite clock's drift into the range rate;
            // the receiver's clock comes separately.
            range_rate_mps: l.range_rate_mps + tr.range_rate_mps
                - C_MPS * g.sat_clock_drift_s_per_s,
            range_accel_mps2: l.range_accel_mps2 + tr.range_accel_mps2,
            range_jerk_mps3: l.range_jerk_mps3 + tr.range_jerk_mps3,
            clock_drift_s_per_s: self.clock.drift_s_per_s(),
            clock_drift_valid: self.clock.valid(),
        }
    }

    /// A channel for `sat`: hot (tracking) at the start, else searching around the Doppler
    /// the geometry predicts.
    fn new_slot(
        &self,
        sat: SatId,
        g: &SatSignal,
        t: GpsTime,
        hot: bool,
    ) -> Result<Slot, ChannelError> {
        let lambda = g.params.wavelength_m();
        let doppler = -(g.range_rate_mps
            + C_MPS * (self.env.clock_drift_s_per_s() - g.sat_clock_drift_s_per_s))
            / lambda;
        let mut ch = Channel::new(&self.chcfg, g.signal, self.seed, instance(sat), doppler)?;
        let (code, carrier) = self.true_phases(g, t);
        if hot {
            ch.start_tracking(&HotStart {
                code_phase_chips: code,
                carrier_phase_cyc: carrier,
                carrier_doppler_hz: doppler,
                carrier_doppler_rate_hz_per_s: 0.0,
                cn0_hz: g.cn0_eff_hz,
                noise_floor_ratio: noise_floor_ratio(g),
            });
        }
        Ok(Slot {
            sat,
            ch,
            code_end: code,
            carrier_end: carrier,
            last: None,
            signal: Some(*g),
            fresh: true,
            doppler: AidedDoppler::new(),
            slips: TrueSlipCounter::new(
                SLIP_BLOCK_INTERVALS,
                if g.params.pilot { 0.5 } else { 0.25 },
            ),
            clock_y: None,
            screen: OutlierScreen::default(),
        })
    }

    fn count(&mut self, sat: SatId, t: GpsTime, o: &ChannelOutput) {
        let s = &mut self.stats;
        s.channel_intervals += 1;
        s.tracking_intervals += u64::from(o.observables_valid);
        s.aided_intervals += u64::from(o.aided && o.observables_valid);
        s.events_dropped += u64::from(o.events.dropped);
        for e in o.events.iter() {
            match e {
                ChannelEvent::LossOfLock { reason, .. } => match reason {
                    LossReason::LowCn0 => s.loss_of_lock_low_cn0 += 1,
                    LossReason::PhaseLock => s.loss_of_lock_phase += 1,
                    LossReason::CodeLock => s.loss_of_lock_code += 1,
                    LossReason::PullInTimeout => s.loss_of_lock_pull_in += 1,
                    LossReason::OverlaySyncFailed => s.loss_of_lock_overlay += 1,
                },
                ChannelEvent::Acquired { kind, .. } => {
                    if matches!(kind, super::acquisition::SearchKind::Reacquisition) {
                        s.reacquisitions += 1;
                    } else {
                        s.acquisitions += 1;
                    }
                }
                ChannelEvent::AidingEngaged { .. } => s.aiding_engaged += 1,
                ChannelEvent::AidingDropped { .. } => s.aiding_dropped += 1,
                _ => {}
            }
            if self.events.len() < self.events.capacity() {
                self.events.push(BankEvent {
                    t,
                    sat,
                    event: BankEventKind::Channel(*e),
                });
            } else {
                s.events_dropped += 1;
            }
        }
    }

    /// The last interval's observables are out of date: their channel list goes back for
    /// reuse.
    fn invalidate_observables(&mut self, t: GpsTime) {
        self.out_t = Some(t);
        if let Some(old) = self.out.take() {
            let mut channels = old.channels;
            channels.clear();
            self.out_spare.set(channels);
        }
    }

    /// The observables read off the channels at the true time of the last interval.
    fn observables(&self) -> EpochObs {
        let mut out = EpochObs {
            channels: self.out_spare.take(),
            ..Default::default()
        };
        let Some(t) = self.out_t else {
            return out;
        };
        let dt_r = self.env.clock_bias_s();
        let t_rx = t.add_s(dt_r);
        out.channels.clear();
        out.t_gps = Some(t);
        out.t_rx = Some(t_rx);
        out.clock_bias_s = dt_r;
        out.clock_drift_s_per_s = self.env.clock_drift_s_per_s();
        let mut any_aided = false;
        for s in &self.slots {
            let (Some(o), Some(g)) = (s.last.as_ref(), s.signal.as_ref()) else {
                continue;
            };
            any_aided |= o.aided;
            let sp = g.params;
            let lambda = sp.wavelength_m();
            let cn0_hz = o.cn0_est_hz.max(1.0);
            let code_sigma_m = dll_sigma_chips(
                o.dll_bw_hz,
                self.chcfg.dll.spacing_chips,
                cn0_hz,
                INTERVAL_S,
                sp.pilot,
            ) * sp.chip_m();
            let phase_sigma_rad = pll_sigma_rad(o.pll_bw_hz, cn0_hz, INTERVAL_S, sp.pilot);
            // Aided: the window Doppler of the corrected phase (aiding-independent); else
            // (and until the window is full) the loop's.
            let (doppler_hz, doppler_sigma_hz) = match s.doppler.residual_rate_hz() {
                Some(r) => (o.carrier_doppler_end_hz + r, AidedDoppler::sigma_hz(cn0_hz)),
                None => (
                    o.carrier_doppler_end_hz,
                    DOPPLER_SIGMA_PER_PHASE_SIGMA_BN * phase_sigma_rad / (2.0 * PI)
                        * o.pll_bw_hz.max(1.0),
                ),
            };
            // Settling after a pull-in: tracked, not yet fit for navigation.
            let valid = o.observables_valid && !o.settling;
            // Pseudorange: c (t - code / Rc) = c (t_rx - t_tx) (see `true_phases`; the whole
            // seconds subtracted in integers).
            let rc = sp.chip_rate_cps;
            let code_s = o
                .code_phase_chips
                .minus(LongPhase::new(t.whole_s() * rc as i64, 0.0))
                / rc;
            let pr = C_MPS * (t.frac_s() - code_s);
            let mut lli = 0u8;
            if o.cycle_slip_possible {
                lli |= 1;
            }
            if o.half_cycle_ambiguous {
                lli |= 2;
            }
            out.channels.push(ChannelObs {
                sat: s.sat,
                signal: g.signal,
                carrier_hz: sp.carrier_hz,
                elevation_deg: g.el_rad.to_degrees(),
                azimuth_deg: g.az_rad.to_degrees(),
                cn0_dbhz: o.cn0_est_dbhz(),
                pseudorange_m: valid.then_some(pr),
                carrier_phase_cyc: valid.then(|| -o.carrier_phase_cyc.to_f64()),
                doppler_hz: valid.then_some(doppler_hz),
                lli,
                code_sigma_m,
                carrier_sigma_cyc: phase_sigma_rad / (2.0 * PI),
                doppler_sigma_hz,
                pll_stress_deg: (o.phase_residual_cyc * 360.0).abs(),
            });
            let _ = lambda;
        }
        out.aided = any_aided;
        out
    }
}

impl Observables for TrackingObservables {
    /// One correlation interval ending at true time `t` (call every 1 ms).
    fn epoch(&mut self, t: GpsTime, truth: &TruthSample, aiding: EpochAiding<'_>) -> &EpochObs {
        self.advance(t, truth, aiding);
        self.last()
    }

    /// The aiding's switch time, in real time: an interval containing it integrates the
    /// previous aiding up to it and the latest after it (each checked and extrapolated to
    /// the middle of its part, the interval's feed-forward their time-weighted mean, exact
    /// for the NCO's mean rate); one that starts after it uses the latest throughout.
    fn advance(&mut self, t: GpsTime, truth: &TruthSample, aiding: EpochAiding<'_>) {
        self.env.advance_clock(t, &truth.specific_force_body_mps2);
        let r = truth.pos_ecef_m;
        let v = truth.vel_ecef_mps;
        if self.env.reselect_if_due(t, &r) {
            let selected: Vec<SatId> = self.env.selected().to_vec();
            // Satellites no longer selected leave their channels; new ones get a channel.
            self.slots.retain(|s| selected.contains(&s.sat));
            for sat in selected {
                if self.slots.iter().any(|s| s.sat == sat) {
                    continue;
                }
                if let Some(g) = self.env.signal(sat, t, truth.t_s, &r, &v)
                    && let Ok(slot) = self.new_slot(sat, &g, t, !self.started)
                {
                    self.slots.push(slot);
                }
            }
            self.slots.sort_unstable_by_key(|s| s.sat);
            self.started = true;
        }
        let t_end_ns = navbox_common::time::s_to_ns(truth.t_s);
        let t_mid_ns = navbox_common::time::s_to_ns(truth.t_s - 0.5 * INTERVAL_S);
        // A switch of aiding inside this interval (real time): the previous aiding over
        // [start, at), the new one over [at, end), each at the middle of its part.
        let split = aiding.switch.and_then(|s| {
            let (prev, at) = (s.previous, s.at_ns);
            let start = t_end_ns.saturating_sub(INTERVAL_NS);
            (at > start && at < t_end_ns).then(|| {
                let w_prev = (at - start) as f64 / INTERVAL_NS as f64;
                (prev, w_prev, start.midpoint(at), at.midpoint(t_end_ns))
            })
        });
        let t_use_ns = split.as_ref().map_or(t_mid_ns, |s| s.3);
        let latest = self.check_aiding(aiding.latest, t_use_ns);
        let previous =
            split.map(|(prev, w_prev, mid_prev, _)| (self.check_aiding(prev, mid_prev), w_prev));
        self.aiding_age_s = match latest {
            CheckedAiding::Fresh { age_s, .. } => Some(age_s),
            _ => None,
        };
        // The clock loop's input: C/N0-weighted mean discriminator of the aided channels
        // whose NCO carries its drift, metres.
        let (mut clk_sum_m, mut clk_w, mut clk_n) = (0.0, 0.0, 0usize);
        for i in 0..self.slots.len() {
            if std::mem::take(&mut self.slots[i].fresh) {
                continue;
            }
            let sat = self.slots[i].sat;
            let Some(g) = self.env.signal(sat, t, truth.t_s, &r, &v) else {
                continue;
            };
            let (code, carrier) = self.true_phases(&g, t);
            let inp = EpochInput {
                code_phase_start_chips: self.slots[i].code_end,
                code_phase_end_chips: code,
                carrier_phase_start_cyc: self.slots[i].carrier_end,
                carrier_phase_end_cyc: carrier,
                cn0_eff_hz: if self.blocked { 0.0 } else { g.cn0_eff_hz },
                noise_floor_ratio: noise_floor_ratio(&g),
                aiding: {
                    let new = self.aiding_input(&g, &latest);
                    match &previous {
                        Some((prev, w_prev)) => blend(&self.aiding_input(&g, prev), &new, *w_prev),
                        None => new,
                    }
                },
            };
            let o = self.slots[i].ch.step(&inp);
            let slot = &mut self.slots[i];
            slot.clock_y = None;
            if o.aided && o.observables_valid && inp.aiding.clock_drift_valid {
                // The coherent discriminator's noise, 1 / (2 rho) rad^2, in metres.
                let lambda = g.params.wavelength_m();
                let rho = o.cn0_est_hz * INTERVAL_S;
                let var = lambda * lambda / (8.0 * PI * PI * rho.max(1e-9));
                slot.clock_y = Some((o.phase_residual_cyc * lambda, var));
                if slot.screen.admitted() {
                    clk_sum_m += o.phase_residual_cyc * lambda / var;
                    clk_w += 1.0 / var;
                    clk_n += 1;
                }
            } else {
                slot.screen.reset();
            }
            slot.code_end = code;
            slot.carrier_end = carrier;
            slot.signal = Some(g);
            slot.last = Some(o);
            slot.doppler.push(&o);
            let slip = if o.observables_valid {
                slot.slips.push(o.truth.carrier_phase_error_cyc)
            } else {
                slot.slips.restart();
                None
            };
            self.count(sat, t, &o);
            if let Some(cycles) = slip {
                self.stats.truth_slips += 1;
                if self.events.len() < self.events.capacity() {
                    self.events.push(BankEvent {
                        t,
                        sat,
                        event: BankEventKind::TruthSlip { cycles },
                    });
                } else {
                    self.stats.events_dropped += 1;
                }
            }
        }
        let common = (clk_n > 0).then(|| (clk_sum_m / clk_w, 1.0 / clk_w));
        if let Some((z, _)) = common {
            for s in &mut self.slots {
                if let Some((y, var)) = s.clock_y.take() {
                    s.screen.push(y - z, var, INTERVAL_S);
                }
            }
        }
        self.clock.update(common, clk_n);
        self.invalidate_observables(t);
    }

    fn last(&self) -> &EpochObs {
        self.out.get_or_init(|| self.observables())
    }

    fn interval_ns(&self) -> Option<u64> {
        Some(INTERVAL_NS)
    }

    fn on_pvt(
        &mut self,
        t: GpsTime,
        clock_bias_s: f64,
        clock_drift_s_per_s: f64,
        clock_drift_var_s2ps2: f64,
    ) {
        let _ = (t, clock_bias_s);
        self.on_clock_solution(clock_drift_s_per_s, clock_drift_var_s2ps2);
    }

    fn set_blocked(&mut self, blocked: bool) {
        TrackingObservables::set_blocked(self, blocked);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::receiver::SimReceiver;
    use crate::sim::environment::SignalsConfig;
    use nalgebra::{UnitQuaternion, Vector3};
    use navbox_common::earth::{Geodetic, geodetic_to_ecef};

    fn static_truth(t_s: f64) -> TruthSample {
        TruthSample {
            t_s,
            pos_ecef_m: geodetic_to_ecef(&Geodetic::from_degrees(55.75, 37.62, 200.0)),
            vel_ecef_mps: Vector3::zeros(),
            acc_ecef_mps2: Vector3::zeros(),
            jerk_ecef_mps3: Vector3::zeros(),
            q_body_to_ecef: UnitQuaternion::identity(),
            omega_ib_body_radps: Vector3::zeros(),
            specific_force_body_mps2: Vector3::zeros(),
        }
    }

    /// A static receiver, hot-started: every channel keeps tracking and the observables
    /// read off the loops agree with the true pseudorange to the code loop's noise.
    #[test]
    fn static_tracking_observables_match_the_truth() {
        let mut rx = SimReceiver::tracking(&SignalsConfig::default(), 3).unwrap();
        let n = 3000u64;
        let mut prev: Option<Vec<(f64, f64)>> = None;
        let (mut e2, mut m) = (0.0, 0.0);
        for k in 0..=n {
            let t_ns = k * INTERVAL_NS;
            rx.observe(
                t_ns,
                &static_truth(t_ns as f64 * 1e-9),
                1712,
                259_200.0,
                None,
            );
            let b = rx.model();
            let now: Vec<(f64, f64)> = b
                .slots
                .iter()
                .map(|s| {
                    (
                        s.carrier_end.to_f64(),
                        s.last.map_or(0.0, |o| o.carrier_doppler_hz),
                    )
                })
                .collect();
            if let Some(p) = &prev
                && k > 1000
            {
                for (a, b) in p.iter().zip(&now) {
                    let true_dop = (b.0 - a.0) / INTERVAL_S;
                    e2 += (b.1 - true_dop).powi(2);
                    m += 1.0;
                }
            }
            prev = Some(now);
        }
        eprintln!(
            "loop Doppler vs true mean Doppler of the interval: rms {:.3} Hz",
            (e2 / m).sqrt()
        );
        let bank = rx.model();
        for (sat, o, g) in bank.channels() {
            let (o, g) = (o.unwrap(), g.unwrap());
            eprintln!(
                "{sat} {:?} cn0 {:.1} (true {:.1}) err phase {:.4} cyc code {:.4} chips dop {:.3} Hz",
                o.state,
                o.cn0_est_dbhz(),
                10.0 * g.cn0_eff_hz.log10(),
                o.truth.carrier_phase_error_cyc,
                o.truth.code_phase_error_chips,
                o.truth.doppler_error_hz
            );
        }
        let obs = rx.model().last().clone();
        let t = obs.t_gps.unwrap();
        let _ = t;
        for c in &obs.channels {
            eprintln!("{} pr {:?} dop {:?}", c.sat, c.pseudorange_m, c.doppler_hz);
        }
        let st = bank.stats();
        assert_eq!(st.loss_of_lock_events(), 0, "{st:?}");
        assert!(st.locked_fraction() > 0.99, "{st:?}");
    }
}

#[cfg(test)]
mod dynamics {
    use super::*;
    use crate::aiding::AidingSwitch;
    use crate::receiver::SimReceiver;
    use crate::sim::environment::SignalsConfig;
    use nalgebra::Vector3;
    use navbox_protocol::pvt_flags;
    use navbox_trajectory::{Trajectory, TrajectoryConfig, TrajectoryKind, build};

    fn rms(v: &[f64]) -> f64 {
        (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
    }

    fn truth_aiding(tr: &TruthSample, t_ns: u64) -> Aiding {
        crate::aiding::aiding_from_truth(tr, t_ns)
    }

    /// Runs the paper's 50 g trajectory for `secs` with truth aiding every 10 ms (or none);
    /// PVT every 100 ms. Returns (position errors, velocity errors) of the fixes after
    /// `settle_s`, and the bank's counters. `arrival_ns`: `None`, the aiding valid at an
    /// interval's end drives the next interval whole (lockstep's as-of rule); `Some(d)`, it
    /// arrives `d` after its time of validity, inside the next interval, and takes over
    /// there (real time, the switch time passed with the aiding).
    fn run(
        traj: &dyn Trajectory,
        secs: u64,
        aided: bool,
        settle_s: f64,
        seed: u64,
        arrival_ns: Option<u64>,
    ) -> (Vec<f64>, Vec<f64>, TrackingStats) {
        let mut rx = SimReceiver::tracking(&SignalsConfig::default(), seed).unwrap();
        let (mut pe, mut ve) = (Vec::new(), Vec::new());
        let mut aiding: Option<Aiding> = None;
        let mut in_flight: Option<(Aiding, u64)> = None;
        for k in 0..=secs * 1000 {
            let t_ns = k * INTERVAL_NS;
            let tr = traj.truth(t_ns as f64 * 1e-9);
            let switch = in_flight.take().map(|(a, at)| (aiding.replace(a), at));
            let feed = EpochAiding {
                latest: aiding.as_ref(),
                switch: switch.as_ref().map(|(prev, at)| AidingSwitch {
                    previous: prev.as_ref(),
                    at_ns: *at,
                }),
            };
            rx.observe(t_ns, &tr, 1712, 259_200.0, feed);
            if aided && k % 10 == 0 {
                let a = truth_aiding(&tr, t_ns);
                match arrival_ns {
                    None => aiding = Some(a),
                    Some(d) => in_flight = Some((a, t_ns + d)),
                }
            }
            if k % 100 == 0 && k > 0 {
                let p = rx.solve(t_ns, 1712, 259_200.0);
                if p.flags & pvt_flags::VALID != 0 && tr.t_s >= settle_s {
                    pe.push((Vector3::from(p.pos_ecef_m) - tr.pos_ecef_m).norm());
                    ve.push((Vector3::from(p.vel_ecef_mps) - tr.vel_ecef_mps).norm());
                }
            }
        }
        let st = rx.model().stats();
        (pe, ve, st)
    }

    /// The paper's 50 g / 50 g/s trajectory, unaided 42 Hz loops, 10 s: every channel keeps
    /// lock (the jerk stress is 4.6 deg at L3, 6 deg at L1) and the PVT from the loops is
    /// decimetre-level in position and well within the paper's "GNSS only" velocity
    /// (0.8 m/s at 2 sigma, Table 2): measured 0.05 m and 0.12 m/s rms. The velocity needs
    /// the Doppler's dynamic-bias correction (`DOPPLER_BIAS_SMOOTHING_S`): 0.31 m/s without.
    #[test]
    fn paper_hd_dynamics_unaided() {
        let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).unwrap();
        let (pe, ve, st) = run(traj.as_ref(), 10, false, 0.0, 5, None);
        eprintln!(
            "paper-hd unaided: pos rms {:.3} m, vel rms {:.3} m/s, {st:?}",
            rms(&pe),
            rms(&ve)
        );
        assert_eq!(st.loss_of_lock_events(), 0, "{st:?}");
        assert_eq!(pe.len(), 100);
        assert!(
            rms(&pe) < 1.0 && rms(&ve) < 0.2,
            "{} {}",
            rms(&pe),
            rms(&ve)
        );
    }

    /// Truth aiding (the INS at its best) on the same trajectory over two seeds: every
    /// channel engages aided (1 Hz, the common clock loop feeding the oscillator's drift),
    /// none loses lock through 20 s of 50 g, and the aided Dopplers give centimetre-per-
    /// second velocity (measured 0.003 m/s rms against 0.31 unaided). The same holds in real
    /// time's way of applying it: the aiding arriving 0.3 ms after its time of validity, in
    /// the middle of a correlation interval, and taking over there (the interval's
    /// feed-forward the time-weighted mean of the previous aiding before the switch and the
    /// new one after, each extrapolated to its part).
    #[test]
    fn paper_hd_truth_aided_keeps_lock_at_1_hz_as_of_and_switched_inside_intervals() {
        let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).unwrap();
        for arrival_ns in [None, Some(300_000)] {
            for seed in [5, 6] {
                let (pe, ve, st) = run(traj.as_ref(), 20, true, 2.0, seed, arrival_ns);
                eprintln!(
                    "paper-hd truth-aided, arrival {arrival_ns:?}, seed {seed}: pos rms {:.3} m, \
                     vel rms {:.4} m/s, {st:?}",
                    rms(&pe),
                    rms(&ve)
                );
                assert_eq!(st.loss_of_lock_events(), 0, "{arrival_ns:?} {st:?}");
                assert_eq!(st.aiding_engaged, st.channels, "{arrival_ns:?} {st:?}");
                assert!(
                    st.aided_intervals as f64 > 0.9 * st.channel_intervals as f64,
                    "{arrival_ns:?} {st:?}"
                );
                assert!(
                    rms(&pe) < 1.0 && rms(&ve) < 0.03,
                    "{arrival_ns:?}: {} {}",
                    rms(&pe),
                    rms(&ve)
                );
            }
        }
    }

    /// The blend of a switch inside an interval: by time, valid aiding only.
    #[test]
    fn an_aiding_switch_blends_the_feed_forward_by_time() {
        let a = |rr: f64| AidingInput {
            status: AidingStatus::Valid,
            range_rate_mps: rr,
            range_accel_mps2: 10.0 * rr,
            range_jerk_mps3: -rr,
            clock_drift_s_per_s: 1e-9,
            clock_drift_valid: true,
        };
        let b = blend(&a(100.0), &a(200.0), 0.25);
        assert!((b.range_rate_mps - 175.0).abs() < 1e-12, "{b:?}");
        assert!((b.range_accel_mps2 - 1750.0).abs() < 1e-9, "{b:?}");
        assert!((b.range_jerk_mps3 + 175.0).abs() < 1e-12, "{b:?}");
        assert_eq!(blend(&a(100.0), &a(200.0), 0.0), a(200.0));
        // A status change is not blended: the new aiding decides.
        let stale = AidingInput {
            status: AidingStatus::Stale,
            ..a(100.0)
        };
        assert_eq!(blend(&stale, &a(200.0), 0.9), a(200.0));
        assert_eq!(blend(&a(200.0), &stale, 0.9), stale);
    }

    /// The feed-forward the bank builds from exact aiding (truth at the middle of each
    /// interval) matches the true mean Doppler of the interval (carrier-phase differences
    /// of the simulated signal): LOS projection with the satellite's rotating-frame
    /// acceleration, its clock drift and the tropospheric delay's rate. Without the
    /// troposphere term the error was 0.4 Hz rms (0.09 m/s, 1 Hz max) on this trajectory.
    #[test]
    fn feed_forward_matches_the_true_doppler() {
        let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).unwrap();
        let mut rx = SimReceiver::tracking(&SignalsConfig::default(), 5).unwrap();
        let mut prev: Vec<(SatId, f64)> = Vec::new();
        let (mut e2, mut n, mut emax) = (0.0, 0.0, 0.0f64);
        for k in 0..=5000u64 {
            let t_ns = k * INTERVAL_NS;
            rx.observe(t_ns, &traj.truth(t_ns as f64 * 1e-9), 1712, 259_200.0, None);
            let b = rx.model_mut();
            let t_mid_ns = t_ns.saturating_sub(INTERVAL_NS / 2);
            let a = truth_aiding(&traj.truth(t_mid_ns as f64 * 1e-9), t_mid_ns);
            let now: Vec<(SatId, f64, SatSignal)> = b
                .slots
                .iter()
                .map(|s| (s.sat, s.carrier_end.to_f64(), s.signal.unwrap()))
                .collect();
            for &(sat, phase, g) in &now {
                let Some(&(_, p0)) = prev.iter().find(|p| p.0 == sat) else {
                    continue;
                };
                let checked = b.check_aiding(Some(&a), t_mid_ns);
                let ai = b.aiding_input(&g, &checked);
                let ff = -(ai.range_rate_mps
                    + ai.range_jerk_mps3 * INTERVAL_S * INTERVAL_S / 24.0
                    + C_MPS * b.env.clock_drift_s_per_s())
                    / g.params.wavelength_m();
                let e = ff - (phase - p0) / INTERVAL_S;
                e2 += e * e;
                n += 1.0;
                emax = emax.max(e.abs());
            }
            prev = now.iter().map(|&(s, p, _)| (s, p)).collect();
        }
        let rms_hz = (e2 / n).sqrt();
        eprintln!("feed-forward minus true Doppler: rms {rms_hz:.4} Hz, max {emax:.4} Hz");
        // The oscillator's drift is sampled at the interval's end, not its mean: a few
        // hundredths of a hertz.
        assert!(rms_hz < 0.03 && emax < 0.15, "{rms_hz} {emax}");
    }
}
/// The observables' sigmas against the truth (simulation truth of each channel's code error)
/// through a jamming cycle with losses and reacquisitions.
#[cfg(test)]
mod consistency {
    use super::*;
    use crate::receiver::SimReceiver;
    use crate::sim::environment::SignalsConfig;
    use crate::sim::jamming::{JammerConfig, Jamming};
    use navbox_trajectory::{TrajectoryConfig, TrajectoryKind, build};

    /// `gnss-jamming`'s jammer on the paper's 50 g trajectory, unaided (J/S to 60 dB: every
    /// channel lost, reacquired as it fades): over the pseudoranges the PVT is given, the
    /// rms code error over the reported sigma stays within 0.6..1.6 in every 3 dB C/N0 bin
    /// of the pilots with 100 samples or more, and under 2 for the data signal (L1 C/A)
    /// above 36 dB-Hz. It used to reach 4.7 (pilots) and 7.5 (L1 C/A) just after
    /// reacquisition: the pull-in leaves up to 0.1 chip of code error, a 0.1 Hz DLL works it
    /// off with a 5 s time constant (now a 1 Hz settle, with the channel kept out of the
    /// PVT), and the wide loop's noisy rate state was handed to the narrow one (now reset).
    #[test]
    fn code_sigmas_hold_through_a_jamming_cycle() {
        let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).unwrap();
        let mut sig = SignalsConfig::default();
        sig.clock.oscillator = crate::sim::clock::OscillatorKind::Paper;
        let j = JammerConfig {
            js_profile_db: vec![
                [0.0, 0.0],
                [150.0, 0.0],
                [250.0, 60.0],
                [300.0, 60.0],
                [350.0, 0.0],
            ],
            q: 2.0,
            on_off: None,
            sats: vec![],
            repeat_s: None,
        };
        let jam = Jamming::new(&[j], "j").unwrap();
        let t = TrackingConfig::default();
        let mut rx = SimReceiver::<TrackingObservables>::new(&sig, jam, &t, 1).unwrap();
        let mut bins = std::collections::BTreeMap::<(i64, bool), (f64, f64, u64)>::new();
        for k in 0..=360_000u64 {
            let t_ns = k * INTERVAL_NS;
            let tr = traj.truth(t_ns as f64 * 1e-9);
            rx.observe(t_ns, &tr, 1712, 259_200.0, None);
            if k % 100 != 0 || k == 0 {
                continue;
            }
            rx.solve(t_ns, 1712, 259_200.0);
            let b = rx.model();
            for c in b
                .last()
                .channels
                .iter()
                .filter(|c| c.pseudorange_m.is_some())
            {
                let sl = b.slots.iter().find(|s| s.sat == c.sat).unwrap();
                let (o, g) = (sl.last.unwrap(), sl.signal.unwrap());
                let err_m = o.truth.code_phase_error_chips * g.params.chip_m();
                let bin = (10.0 * g.cn0_eff_hz.log10() / 3.0).floor() as i64 * 3;
                let e = bins.entry((bin, g.params.pilot)).or_insert((0.0, 0.0, 0));
                e.0 += err_m * err_m;
                e.1 += c.code_sigma_m * c.code_sigma_m;
                e.2 += 1;
            }
        }
        for ((cn0, pilot), (e2, s2, n)) in bins {
            let ratio = (e2 / s2).sqrt();
            eprintln!(
                "C/N0 {cn0}..{} dB-Hz, pilot {pilot}: {n} pseudoranges, rms error {:.3} m, \
                 rms sigma {:.3} m, ratio {ratio:.2}",
                cn0 + 3,
                (e2 / n as f64).sqrt(),
                (s2 / n as f64).sqrt()
            );
            if pilot && n >= 100 {
                assert!((0.6..1.6).contains(&ratio), "pilot {cn0} dB-Hz: {ratio}");
            } else if !pilot && cn0 >= 36 && n >= 100 {
                assert!(ratio < 2.0, "L1 C/A {cn0} dB-Hz: {ratio}");
            }
        }
    }
}
