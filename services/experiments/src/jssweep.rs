//! `navbox js-sweep`: the receiver's jamming tolerance, measured on the closed loop, over the
//! axes that decide it (aiding, bandwidth, oscillator, discriminator, clock estimate,
//! jammer spectrum), one command.
//!
//! Each point of a curve is a set of in-process runs (the same runner and services as the
//! deployed system, [`navbox_system::inproc::run_in_process`]) of the paper's 50 g trajectory
//! (`paper-hd`, tactical IMU, the EKF) with the tracking receiver, every channel on one
//! signal (L3OC unless told), an isotropic antenna (every satellite at the nominal 45 dB-Hz,
//! so the J/S axis means what the oracle's does), and a jammer of spectral separation Q
//! (2 broadband unless told) that steps, over one second, from nothing to the point's J/S
//! at `t_on` and stays there. `t_on` comes after the loops have settled in the mode under
//! test: aided by the EKF only once the aiding is valid (`nav.integration.aiding_settle_s`
//! = 30 s, plus the engage time), aided by the truth or unaided after 10 s.
//!
//! A sweep is a list of [`Combo`]s (the CLI makes the product of its axis lists); every
//! run of every combination goes through one work queue on all threads, in rounds: the
//! first round runs each combination's points, later rounds add points where the
//! thresholds need them ([`JsPlan::Adaptive`]).
//!
//! ## Criteria (stated, as the issue asks), both from the same runs
//! - **Declared loss**: the first loss of lock (`LOSS_OF_LOCK`) of each channel that was
//!   tracking at `t_on`, after the jammer's ramp.
//! - **True slip**: the first `TRUTH_SLIP` event of each such channel (simulation truth: the
//!   channel's true carrier-phase error, averaged over 200 ms, jumped by more than half a
//!   cycle; the oracle's Monte-Carlo criterion).
//!
//! For each, the rate per channel-minute is estimated over all seeds as (first events) /
//! (channel-minutes exposed until the first event or the end), the exponential-hazard
//! maximum-likelihood estimate with censoring. The threshold is the J/S at which that rate
//! crosses 1 per minute (the oracle's correlator Monte Carlo used "first-slip rate 1/min"),
//! interpolated in log rate between the points that bracket it. The lock fraction (status
//! samples with valid observables) is reported beside it.
//!
//! ## Records and shards (issue 18)
//! `js-sweep.json` holds every run's record ([`SweepRecord`]: combination, J/S, seed and
//! its [`WindowStats`]) and the sweep's `campaign` ([`campaign`]); every curve, threshold
//! and the global `truth_slip_events` are computed from the records, in (combination, J/S,
//! seed) order whatever order the runs finished in. `--shard i/N` runs the work items `k`
//! with `k mod N = i` ([`work_item`]): with fixed points each run (numbered in the grid's
//! order); with an adaptive plan each combination, all its rounds (its later points depend
//! on all its seeds). [`merge`] replays the plan on the shards' records and writes the
//! unsharded sweep's report, byte for byte. The wall time and the threads are printed, not
//! written, and the recorded command has no `--out`, `--threads` or `--shard`: the same
//! sweep gives the same file.

use crate::mc::Shard;
use gnss_receiver::sim::jamming::cn0_eff_hz;
use gnss_receiver::sim::signals::Signal;
use navbox_protocol::{
    ChannelStatus, TrackingEvent, channel_flags, loss_reason, tracking_event_kind,
};
use navbox_system::inproc::run_in_process_until;
use navbox_system::keys;
use navbox_system::say;
use navbox_system::scenario::{Scenario, load};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The simulation-only true-slip event (the tracking oracle's criterion).
pub const TRUTH_SLIP: u8 = tracking_event_kind::TRUTH_SLIP;

/// What aids the loops.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum SweepAiding {
    /// Unaided: the nav computer's aiding never becomes valid; the swept bandwidth is the
    /// unaided PLL's.
    None,
    /// The EKF's aiding (the real closed loop); the swept bandwidth is the aided PLL's.
    Ins,
    /// Truth aiding with the same timing (the loops' limit); aided bandwidth.
    Truth,
}

impl SweepAiding {
    pub fn name(self) -> &'static str {
        match self {
            SweepAiding::None => "none",
            SweepAiding::Ins => "ins",
            SweepAiding::Truth => "truth",
        }
    }
    pub fn aided(self) -> bool {
        self != SweepAiding::None
    }
}

/// The receiver oscillator (`gnss.signals.clock.oscillator`, see [`keys::OSCILLATOR`]).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Oscillator {
    Tcxo,
    Ocxo,
    Rubidium,
    Ideal,
    Paper,
    Custom,
}

impl Oscillator {
    pub fn name(self) -> &'static str {
        match self {
            Oscillator::Tcxo => "tcxo",
            Oscillator::Ocxo => "ocxo",
            Oscillator::Rubidium => "rubidium",
            Oscillator::Ideal => "ideal",
            Oscillator::Paper => "paper",
            Oscillator::Custom => "custom",
        }
    }
}

/// The pilot PLL discriminator ([`keys::PLL_DISCRIMINATOR_PILOT`]).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Discriminator {
    NormalisedCoherent,
    NormalisedAtan2,
    Atan2,
}

impl Discriminator {
    pub fn name(self) -> &'static str {
        match self {
            Discriminator::NormalisedCoherent => "normalised-coherent",
            Discriminator::NormalisedAtan2 => "normalised-atan2",
            Discriminator::Atan2 => "atan2",
        }
    }
    fn of_name(s: &str) -> Option<Discriminator> {
        serde_json::from_value(Value::String(s.to_string())).ok()
    }
}

/// The receiver clock in the aided loops ([`keys::CLOCK_AIDING`]).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum ClockAxis {
    /// Estimated once, common to all channels.
    Common,
    /// Not estimated: each aided channel tracks it in its own loop (at
    /// `aided_without_clock_bw_hz`).
    None,
}

impl ClockAxis {
    pub fn name(self) -> &'static str {
        match self {
            ClockAxis::Common => "common",
            ClockAxis::None => "none",
        }
    }
    /// The scenario value of this choice (the one mapping, in [`keys`]).
    pub fn scenario_value(self) -> &'static str {
        match self {
            ClockAxis::Common => keys::CLOCK_AIDING_COMMON,
            ClockAxis::None => keys::CLOCK_AIDING_NONE,
        }
    }
    /// The choice a scenario value means (`None`: not one of ours).
    pub fn of_scenario_value(v: &str) -> Option<ClockAxis> {
        [ClockAxis::Common, ClockAxis::None]
            .into_iter()
            .find(|c| c.scenario_value() == v)
    }
}

/// One combination of the sweep's axes. `None` axes are left as the base scenario has them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Combo {
    pub aiding: SweepAiding,
    /// PLL noise bandwidth of the mode under test, Hz: the unaided loop's for `none`; the
    /// aided loop's otherwise (`aided_bw_hz`, or `aided_without_clock_bw_hz` when the clock
    /// is not estimated).
    pub pll_bw_hz: f64,
    pub oscillator: Option<Oscillator>,
    pub discriminator: Option<Discriminator>,
    /// Aided combinations only (`None` for unaided ones: the clock estimate serves the aided
    /// loops).
    pub clock: Option<ClockAxis>,
    /// The jammer's spectral separation Q (1 narrowband, 2 broadband noise).
    pub jammer_q: f64,
    /// The receiver extrapolates the aiding to each interval (`false`: naive).
    pub extrapolation: bool,
}

/// The nominal C/N0 of every satellite (isotropic antenna), dB-Hz.
pub const CN0_DBHZ: f64 = 45.0;
/// The jammer's ramp from nothing to the point's J/S, s.
pub const RAMP_S: f64 = 1.0;
/// The threshold's event rate, per channel-minute.
pub const CRITERION_PER_MIN: f64 = 1.0;
/// The base scenario of every sweep run.
pub const BASE_SCENARIO: &str = "paper-hd";
/// The limits of an adaptive sweep's J/S points, dB.
pub const JS_LIMITS_DB: (f64, f64) = (10.0, 100.0);
/// Rounds an adaptive sweep adds after its first.
pub const MAX_ADAPTIVE_ROUNDS: usize = 6;

impl Combo {
    /// When the jammer starts, s.
    pub fn t_on_s(&self) -> f64 {
        match self.aiding {
            SweepAiding::Ins => 40.0,
            SweepAiding::None | SweepAiding::Truth => 10.0,
        }
    }

    /// The scenario key the swept bandwidth is written to.
    pub fn bandwidth_key(&self) -> &'static str {
        match (self.aiding, self.clock) {
            (SweepAiding::None, _) => keys::PLL_UNAIDED_BW_HZ,
            (_, Some(ClockAxis::None)) => keys::PLL_AIDED_WITHOUT_CLOCK_BW_HZ,
            _ => keys::PLL_AIDED_BW_HZ,
        }
    }

    /// Fill an aided combination's unset clock axis from the base scenario (so the swept
    /// bandwidth goes to the key the loops use); unaided combinations have none.
    pub fn normalised(mut self, base: &Scenario) -> Combo {
        if !self.aiding.aided() {
            self.clock = None;
        } else if self.clock.is_none() {
            self.clock = keys::resolved(base, keys::CLOCK_AIDING)
                .as_str()
                .and_then(ClockAxis::of_scenario_value);
        }
        self
    }

    /// The overrides of one run (applied to [`BASE_SCENARIO`]); the settings' own
    /// overrides come last.
    pub fn overrides(&self, s: &SweepSettings, js_db: f64, seed: u64) -> Vec<String> {
        use keys::{set, set_str};
        let t_on = self.t_on_s();
        let sig = serde_json::to_value(s.signal)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default();
        let delay_s = (s.aiding_delay_ms * 1e-3).max(1e-6);
        let mut v = vec![
            set(keys::DURATION_S, t_on + s.jam_s),
            set(keys::SEED, seed),
            set_str(keys::NAV_FILTER, "ekf"),
            set_str(keys::GNSS_MODE, "tracking"),
            set_str(keys::SIGNAL_GPS, &sig),
            set_str(keys::SIGNAL_GLONASS, &sig),
            set(keys::ANTENNA_GAIN_DB, "[[0.0, 0.0], [90.0, 0.0]]"),
            set(
                keys::JAMMERS,
                format!(
                    "[{{js_profile_db = [[0.0, -200.0], [{t_on}, -200.0], [{}, {js_db}]], q = {}}}]",
                    t_on + RAMP_S,
                    self.jammer_q
                ),
            ),
            set(keys::AIDING_DELAY_S, delay_s),
            // The aiding must not go stale because of the injected delay itself.
            set(keys::AIDING_MAX_AGE_S, (delay_s + 0.05).min(1.0)),
            set(keys::AIDING_EXTRAPOLATION, self.extrapolation),
        ];
        match self.aiding {
            SweepAiding::None => v.push(set(keys::AIDING_SETTLE_S, 3600.0)),
            SweepAiding::Ins => {}
            SweepAiding::Truth => v.push(set_str(keys::AIDING_SOURCE, "truth")),
        }
        v.push(set(self.bandwidth_key(), self.pll_bw_hz));
        if let Some(o) = self.oscillator {
            v.push(set_str(keys::OSCILLATOR, o.name()));
        }
        if let Some(d) = self.discriminator {
            v.push(set_str(keys::PLL_DISCRIMINATOR_PILOT, d.name()));
        }
        if let Some(c) = self.clock {
            v.push(set_str(keys::CLOCK_AIDING, c.scenario_value()));
        }
        v.extend(s.extra.iter().cloned());
        v
    }

    /// The scenario of one point and seed.
    pub fn scenario(&self, s: &SweepSettings, js_db: f64, seed: u64) -> Result<Scenario, String> {
        load(BASE_SCENARIO, &self.overrides(s, js_db, seed)).map_err(|e| e.to_string())
    }

    /// Effective C/N0 of the swept signal at J/S `js_db`, dB-Hz.
    pub fn cn0_eff_dbhz(&self, signal: Signal, js_db: f64) -> f64 {
        let rc = signal.params().chip_rate_cps;
        let c = cn0_eff_hz(
            10f64.powf(CN0_DBHZ / 10.0),
            10f64.powf(js_db / 10.0) / self.jammer_q,
            rc,
        );
        10.0 * c.log10()
    }

    /// The default J/S range of this combination, dB: unaided 40..56, aided 54..72 at
    /// Q = 2, moved by 10 log10(Q / 2) (a J/S is worth Q times more at another Q).
    pub fn default_range_db(&self) -> (f64, f64) {
        let (lo, hi) = if self.aiding.aided() {
            (54.0, 72.0)
        } else {
            (40.0, 56.0)
        };
        let shift = (10.0 * (self.jammer_q / 2.0).log10()).round();
        (lo + shift, hi + shift)
    }
}

/// The axis lists of a sweep; [`product`] makes its combinations.
#[derive(Debug, Clone, PartialEq)]
pub struct Axes {
    pub aiding: Vec<SweepAiding>,
    /// The aided loops' bandwidths, Hz (for `ins` and `truth`).
    pub aided_bw_hz: Vec<f64>,
    /// The unaided loop's bandwidths, Hz (for `none`).
    pub unaided_bw_hz: Vec<f64>,
    /// `None`: the base scenario's value.
    pub oscillator: Vec<Option<Oscillator>>,
    pub discriminator: Vec<Option<Discriminator>>,
    pub clock: Vec<Option<ClockAxis>>,
    pub jammer_q: Vec<f64>,
    pub extrapolation: bool,
}

/// Every combination of the axes, in the order aiding, oscillator, discriminator, clock,
/// Q, bandwidth. An unaided combination takes the unaided bandwidths and no clock axis
/// (the clock estimate serves the aided loops), so it is not repeated per clock choice.
pub fn product(a: &Axes) -> Vec<Combo> {
    let mut out = Vec::new();
    for &aiding in &a.aiding {
        let (bws, clocks): (&[f64], Vec<Option<ClockAxis>>) = if aiding.aided() {
            (&a.aided_bw_hz, a.clock.clone())
        } else {
            (&a.unaided_bw_hz, vec![None])
        };
        for &oscillator in &a.oscillator {
            for &discriminator in &a.discriminator {
                for &clock in &clocks {
                    for &jammer_q in &a.jammer_q {
                        for &pll_bw_hz in bws {
                            out.push(Combo {
                                aiding,
                                pll_bw_hz,
                                oscillator,
                                discriminator,
                                clock,
                                jammer_q,
                                extrapolation: a.extrapolation,
                            });
                        }
                    }
                }
            }
        }
    }
    out
}

/// How the J/S points of each combination are chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum JsPlan {
    /// Exactly these points for every combination (`--js-db`).
    Fixed { js_db: Vec<f64> },
    /// Each combination's default range at `step_db`, then, in further rounds (at most
    /// [`MAX_ADAPTIVE_ROUNDS`]), points beyond the range until each threshold is bracketed
    /// (up to four `step_db` steps further a round), and points at `fine_db` around each bracketed
    /// crossing (the bracketing points' interval and one step either side). `step_db = fine_db = 1`: the plain 1 dB
    /// sweep; `step_db = 2, fine_db = 1`: coarse, then fine around the crossing.
    Adaptive { step_db: f64, fine_db: f64 },
}

/// Settings common to every combination of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSettings {
    pub signal: Signal,
    /// Seeds per J/S point (first seed `seed0`).
    pub seeds: u64,
    pub seed0: u64,
    pub plan: JsPlan,
    /// How long each point is jammed, s.
    pub jam_s: f64,
    /// Declared aiding-link latency (`nav.aiding_delay_s`), ms: the injected aiding delay.
    pub aiding_delay_ms: f64,
    /// Worker threads (not written: how a sweep ran is not what it measured, and shards
    /// run with their own).
    #[serde(default, skip_serializing)]
    pub threads: usize,
    /// Further scenario overrides (`KEY=VALUE`, applied last).
    pub extra: Vec<String>,
}

/// What one run measured in its jammed window.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowStats {
    /// Channels tracking at the jammer's onset.
    pub channels: u64,
    /// Of them, those that declared a loss of lock after the ramp.
    pub first_losses: u64,
    /// Channel-minutes exposed (to the first declared loss, or the end).
    pub exposure_min: f64,
    /// Of them, those whose true carrier phase slipped after the ramp (`TRUTH_SLIP`).
    pub first_truth_slips: u64,
    /// Channel-minutes exposed (to the first true slip, or the end).
    pub truth_exposure_min: f64,
    /// Status samples of those channels in the window, and of them tracking / aided.
    pub samples: u64,
    pub tracking_samples: u64,
    pub aided_samples: u64,
    /// Every declared loss of lock and every true slip in the window (a channel can lose,
    /// reacquire and lose again).
    pub losses: u64,
    pub truth_slips: u64,
    /// The first declared losses by reason: the C/N0 estimate below the mode's floor, the
    /// phase-lock indicator, anything else (code lock, pull-in, overlay).
    pub first_loss_low_cn0: u64,
    pub first_loss_phase_lock: u64,
    pub first_loss_other: u64,
}

impl WindowStats {
    fn add(&mut self, o: &WindowStats) {
        self.channels += o.channels;
        self.first_losses += o.first_losses;
        self.exposure_min += o.exposure_min;
        self.first_truth_slips += o.first_truth_slips;
        self.truth_exposure_min += o.truth_exposure_min;
        self.samples += o.samples;
        self.tracking_samples += o.tracking_samples;
        self.aided_samples += o.aided_samples;
        self.losses += o.losses;
        self.truth_slips += o.truth_slips;
        self.first_loss_low_cn0 += o.first_loss_low_cn0;
        self.first_loss_phase_lock += o.first_loss_phase_lock;
        self.first_loss_other += o.first_loss_other;
    }
}

/// The window statistics of one run's status and event streams; jammer on at `t_on_s`
/// (ramp [`RAMP_S`]), run end `t_end_s`. Each channel tracking at the onset counts its
/// first declared loss and its first true slip separately, each with its own exposure.
pub fn window_stats(
    status: &[ChannelStatus],
    events: &[TrackingEvent],
    t_on_s: f64,
    t_end_s: f64,
) -> WindowStats {
    let ns = |s: f64| (s * 1e9).round() as u64;
    let (on, from, end) = (ns(t_on_s), ns(t_on_s + RAMP_S), ns(t_end_s));
    // The channels tracking at the onset: the last status at or before it.
    let mut at_onset: BTreeMap<(u8, u8), bool> = BTreeMap::new();
    for s in status.iter().filter(|s| s.header.t_valid_ns <= on) {
        at_onset.insert(
            (s.system, s.prn),
            s.flags & channel_flags::OBSERVABLES_VALID != 0,
        );
    }
    let tracked: Vec<(u8, u8)> = at_onset
        .iter()
        .filter(|(_, ok)| **ok)
        .map(|(k, _)| *k)
        .collect();
    let mut w = WindowStats {
        channels: tracked.len() as u64,
        ..Default::default()
    };
    let minutes = |until: u64| (until.saturating_sub(from)) as f64 * 1e-9 / 60.0;
    for sat in &tracked {
        let of_kind = |kind: u8| -> Vec<&TrackingEvent> {
            events
                .iter()
                .filter(|e| {
                    (e.system, e.prn) == *sat
                        && e.kind == kind
                        && e.header.t_valid_ns > from
                        && e.header.t_valid_ns <= end
                })
                .collect()
        };
        let losses = of_kind(tracking_event_kind::LOSS_OF_LOCK);
        w.losses += losses.len() as u64;
        let until = match losses.first() {
            Some(e) => {
                w.first_losses += 1;
                match e.reason {
                    loss_reason::LOW_CN0 => w.first_loss_low_cn0 += 1,
                    loss_reason::PHASE_LOCK => w.first_loss_phase_lock += 1,
                    _ => w.first_loss_other += 1,
                }
                e.header.t_valid_ns
            }
            None => end,
        };
        w.exposure_min += minutes(until);
        let slips = of_kind(TRUTH_SLIP);
        w.truth_slips += slips.len() as u64;
        let until = match slips.first() {
            Some(e) => {
                w.first_truth_slips += 1;
                e.header.t_valid_ns
            }
            None => end,
        };
        w.truth_exposure_min += minutes(until);
        for s in status.iter().filter(|s| {
            (s.system, s.prn) == *sat && s.header.t_valid_ns > from && s.header.t_valid_ns <= end
        }) {
            w.samples += 1;
            w.tracking_samples += u64::from(s.flags & channel_flags::OBSERVABLES_VALID != 0);
            w.aided_samples += u64::from(s.flags & channel_flags::AIDED != 0);
        }
    }
    w
}

/// One point of a curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurvePoint {
    pub js_db: f64,
    /// (C/N0)_eff of the swept signal at 45 dB-Hz nominal, dB-Hz.
    pub cn0_eff_dbhz: f64,
    /// First declared losses of lock per channel-minute (`null`: no channel exposed).
    pub first_loss_rate_per_min: Option<f64>,
    /// First true slips per channel-minute (`null`: no channel exposed).
    pub first_slip_rate_per_min: Option<f64>,
    /// Fraction of status samples tracking, and tracking aided.
    pub lock_fraction: f64,
    pub aided_fraction: f64,
    /// Totals over seeds.
    pub window: WindowStats,
    pub runs: u64,
}

/// Which of the two criteria.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Criterion {
    DeclaredLoss,
    TruthSlip,
}

impl CurvePoint {
    pub fn rate(&self, c: Criterion) -> Option<f64> {
        match c {
            Criterion::DeclaredLoss => self.first_loss_rate_per_min,
            Criterion::TruthSlip => self.first_slip_rate_per_min,
        }
    }
}

/// A threshold by one criterion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Threshold {
    /// The J/S at which the criterion is crossed, dB; `null` if not inside the swept
    /// points (`note` says which side, or that no such event was seen).
    pub js_db: Option<f64>,
    /// (C/N0)_eff at it, dB-Hz.
    pub cn0_eff_dbhz: Option<f64>,
    pub note: String,
}

/// The oracle's and the paper's figures for a combination (where they have one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OracleFigures {
    /// The rule 3 sigma + theta_e <= 90 deg (thermal jitter Bn / (C/N0) of a pilot PLL,
    /// the third-order loop's dynamic error at the worst LOS jerk for unaided loops, none
    /// for aided ones; no oscillator), as J/S at 45 dB-Hz and this Q, dB; `null` for a
    /// data signal or a second-order loop.
    pub rule_js_db: Option<f64>,
    pub rule_cn0_eff_dbhz: Option<f64>,
    /// The oracle's correlator-level Monte Carlo (thermal only, ideal aiding, first-slip
    /// rate 1/min on 200 ms means), dB, where it has this setting.
    pub mc_js_db: Option<f64>,
    pub mc_source: Option<String>,
    /// The paper's figure `[min, max]`, dB (its Q is not stated).
    pub paper_js_db: Option<[f64; 2]>,
}

/// One combination's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComboReport {
    /// A readable unique name: `<aiding>-<bw>hz-<oscillator>-<discriminator>[-clock-<c>]-q<Q>[-no-extrapolation]`.
    pub id: String,
    pub combo: Combo,
    /// The key the bandwidth was written to.
    pub bandwidth_key: String,
    /// What the combination's scenario ran, read back from it (`keys::RESOLVED_KEYS`).
    pub resolved: BTreeMap<String, Value>,
    /// The oscillator and discriminator that ran (named from `resolved`).
    pub oscillator: String,
    pub discriminator: String,
    /// `navbox js-sweep` for this combination alone.
    pub command: String,
    pub t_on_s: f64,
    pub curve: Vec<CurvePoint>,
    pub declared_loss: Threshold,
    pub truth_slip: Threshold,
    pub oracle: OracleFigures,
    pub runs: u64,
}

/// The criteria, in words.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Criteria {
    pub rate_per_min: f64,
    pub declared_loss: String,
    pub truth_slip: String,
}

/// `js-sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridReport {
    pub base_scenario: String,
    pub settings: SweepSettings,
    pub criteria: Criteria,
    pub combinations: Vec<ComboReport>,
    /// `TRUTH_SLIP` events seen over every run (0: the receiver emits none yet, and every
    /// true-slip threshold is `null`).
    pub truth_slip_events: u64,
    pub notes: Vec<String>,
    /// The command that made it (without `--out`, `--threads` and `--shard`: where and how
    /// it ran is not what it measured).
    pub command: String,
    pub runs: u64,
    /// What was run ([`campaign`]): shards of one sweep have the same.
    #[serde(default)]
    pub campaign: Value,
    /// Where this file is one shard of a sweep (`--shard i/N`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// Every run, in (combination, J/S, seed) order: the curves and thresholds are computed
    /// from these, and [`merge`] joins shards by them.
    #[serde(default)]
    pub records: Vec<SweepRecord>,
    /// Wall time, s (printed, not written: the same sweep gives the same file).
    #[serde(default, skip_serializing)]
    pub wall_s: f64,
}

/// One run of a sweep: its combination (index into `combinations`), J/S and seed, and
/// what it measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepRecord {
    pub combo: usize,
    pub js_db: f64,
    pub seed: u64,
    pub window: WindowStats,
}

impl GridReport {
    /// The combination with this id.
    pub fn find(&self, id: &str) -> Option<&ComboReport> {
        self.combinations.iter().find(|c| c.id == id)
    }
}

/// One run to do.
#[derive(Debug, Clone, Copy)]
struct Job {
    combo: usize,
    js_db: f64,
    seed: u64,
}

/// A J/S value as a map key (0.001 dB resolution).
fn js_key(js_db: f64) -> i64 {
    (js_db * 1000.0).round() as i64
}

/// The records of a sweep by (combination, J/S key, seed): the order every statistic is
/// accumulated in, whatever order the runs finished in (so the same runs give the same
/// bits, sharded or not).
type Records = BTreeMap<(usize, i64, u64), SweepRecord>;

/// The per-point totals of `records`: (combination, J/S key) -> (J/S, totals, runs).
fn stats_of(records: &Records) -> BTreeMap<(usize, i64), (f64, WindowStats, u64)> {
    let mut stats: BTreeMap<(usize, i64), (f64, WindowStats, u64)> = BTreeMap::new();
    for (&(combo, key, _), r) in records {
        let e = stats
            .entry((combo, key))
            .or_insert((r.js_db, WindowStats::default(), 0));
        e.1.add(&r.window);
        e.2 += 1;
    }
    stats
}

/// The work item of a run, for sharding ([`Shard::owns`]): with fixed points, the run
/// itself, numbered (combination, point, seed) in the grid's order; with an adaptive plan,
/// its combination (whose later points depend on all its seeds' results, so a combination
/// is one shard's). `None`: not a run of the plan's fixed points.
fn work_item(s: &SweepSettings, combo: usize, js_db: f64, seed: u64) -> Option<usize> {
    match &s.plan {
        JsPlan::Fixed { js_db: pts } => {
            let j = pts.iter().position(|p| js_key(*p) == js_key(js_db))?;
            let k = seed.checked_sub(s.seed0).filter(|k| *k < s.seeds)?;
            Some((combo * pts.len() + j) * s.seeds as usize + k as usize)
        }
        JsPlan::Adaptive { .. } => Some(combo),
    }
}

/// What runs a round's jobs (of these normalised combinations).
type Exec<'a> = dyn FnMut(&[Combo], &[Job]) -> anyhow::Result<Vec<(Job, WindowStats)>> + 'a;

/// The plan of a sweep, round by round (see [`JsPlan`]): `exec` runs (or, for a merge,
/// looks up) each round's jobs of `shard` and returns what they measured; the next round's
/// points come from every record so far. Returns the records.
fn drive(
    combos: &[Combo],
    s: &SweepSettings,
    shard: Option<Shard>,
    exec: &mut Exec<'_>,
) -> anyhow::Result<Records> {
    let mut records = Records::new();
    let mut round: Vec<(usize, f64)> = combos
        .iter()
        .enumerate()
        .flat_map(|(i, c)| initial_points(c, &s.plan).into_iter().map(move |p| (i, p)))
        .collect();
    let mut rounds = 0;
    while !round.is_empty() {
        rounds += 1;
        let mut jobs: Vec<Job> = Vec::new();
        for &(combo, js_db) in &round {
            for k in 0..s.seeds {
                let seed = s.seed0 + k;
                let mine = shard
                    .is_none_or(|sh| work_item(s, combo, js_db, seed).is_some_and(|i| sh.owns(i)));
                let key = (combo, js_key(js_db), seed);
                let again = records.contains_key(&key)
                    || jobs
                        .iter()
                        .any(|j| (j.combo, js_key(j.js_db), j.seed) == key);
                if mine && !again {
                    jobs.push(Job { combo, js_db, seed });
                }
            }
        }
        for (job, window) in exec(combos, &jobs)? {
            records.insert(
                (job.combo, js_key(job.js_db), job.seed),
                SweepRecord {
                    combo: job.combo,
                    js_db: job.js_db,
                    seed: job.seed,
                    window,
                },
            );
        }
        round.clear();
        if let JsPlan::Adaptive { step_db, fine_db } = s.plan
            && rounds <= MAX_ADAPTIVE_ROUNDS
        {
            let stats = stats_of(&records);
            for (i, c) in combos.iter().enumerate() {
                let curve = curve_of(c, s.signal, &stats, i);
                for p in more_points(&curve, step_db, fine_db) {
                    round.push((i, p));
                }
            }
        }
    }
    Ok(records)
}

/// The combinations normalised against the base scenario, and each one's scenario at its
/// first point (what the report reads back), failing on a bad setting before any run.
fn prepare(combos: &[Combo], s: &SweepSettings) -> anyhow::Result<(Vec<Combo>, Vec<Scenario>)> {
    if combos.is_empty() {
        anyhow::bail!("js-sweep: no combination to run");
    }
    let base = load(BASE_SCENARIO, &s.extra).map_err(|e| anyhow::anyhow!("js-sweep: {e}"))?;
    let combos: Vec<Combo> = combos.iter().map(|c| c.clone().normalised(&base)).collect();
    let mut firsts = Vec::with_capacity(combos.len());
    for c in &combos {
        let p = initial_points(c, &s.plan)
            .first()
            .copied()
            .ok_or_else(|| anyhow::anyhow!("js-sweep: no J/S point"))?;
        let sc = c
            .scenario(s, p, s.seed0)
            .map_err(|e| anyhow::anyhow!("js-sweep ({}): {e}", describe(c)))?;
        firsts.push(sc);
    }
    Ok((combos, firsts))
}

/// What a sweep is, for telling shards of one from another ([`crate::mc::campaign_of`]
/// for the base scenario with the settings' overrides, plus the digest of the normalised
/// combinations and the settings, which hold the seeds and the J/S plan).
pub fn campaign(combos: &[Combo], s: &SweepSettings) -> anyhow::Result<Value> {
    let base = load(BASE_SCENARIO, &s.extra).map_err(|e| anyhow::anyhow!("js-sweep: {e}"))?;
    let mut c = crate::mc::campaign_of("js-sweep", &base);
    let grid = serde_json::to_string(&(combos, s))?;
    c.insert(
        "grid_sha256".into(),
        Value::String(crate::mc::sha256_hex(grid.as_bytes())),
    );
    c.insert("combinations".into(), combos.len().into());
    c.insert("seed0".into(), s.seed0.into());
    c.insert("seeds".into(), s.seeds.into());
    Ok(Value::Object(c))
}

/// Run every combination; `progress(done, planned)` after each run (`planned` grows when
/// a round adds points). `command` is recorded as the grid's command.
pub fn run_grid(
    combos: &[Combo],
    s: &SweepSettings,
    command: &str,
    progress: &(dyn Fn(usize, usize) + Sync),
    term: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<GridReport> {
    run_grid_shard(combos, s, command, None, progress, term)
}

/// [`run_grid`], or only the work items of `shard` (see [`work_item`]): the report then
/// holds that shard's records (and curves of them alone); [`merge`] joins the shards.
pub fn run_grid_shard(
    combos: &[Combo],
    s: &SweepSettings,
    command: &str,
    shard: Option<Shard>,
    progress: &(dyn Fn(usize, usize) + Sync),
    term: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<GridReport> {
    let t0 = std::time::Instant::now();
    let mut planned = 0usize;
    let done = AtomicUsize::new(0);
    let mut r = grid_of(combos, s, command, shard, &mut |combos, jobs| {
        planned += jobs.len();
        let planned_now = planned;
        run_jobs(
            combos,
            s,
            jobs,
            &|| progress(done.fetch_add(1, Ordering::Relaxed) + 1, planned_now),
            term,
        )
    })?;
    r.wall_s = t0.elapsed().as_secs_f64();
    Ok(r)
}

/// The sweep (or `shard` of it) of `combos` whose runs `exec` does.
fn grid_of(
    combos: &[Combo],
    s: &SweepSettings,
    command: &str,
    shard: Option<Shard>,
    exec: &mut Exec<'_>,
) -> anyhow::Result<GridReport> {
    let (combos, firsts) = prepare(combos, s)?;
    let records = drive(&combos, s, shard, exec)?;
    let mut r = report(&combos, &firsts, s, command, &records)?;
    r.shard = shard;
    Ok(r)
}

/// The sweep's options as `navbox js-sweep` takes them (the axes' lists, empty for their
/// default; the plan; the settings): [`SweepArgs::resolve`] checks each, naming its option,
/// and makes the combinations and the settings.
#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// What aids the loops, a list: none (the unaided bandwidth swept), ins (the EKF),
    /// truth (the loops' limit).
    #[arg(long, value_delimiter = ',', required = true)]
    pub aiding: Vec<SweepAiding>,
    /// The aided loops' PLL noise bandwidth, Hz, a list (default 1). With `--aiding none`
    /// alone it is the unaided loop's (as `--unaided-bw-hz`).
    #[arg(long, value_delimiter = ',')]
    pub pll_bw_hz: Vec<f64>,
    /// The unaided loop's PLL noise bandwidth, Hz, a list (default 42).
    #[arg(long, value_delimiter = ',')]
    pub unaided_bw_hz: Vec<f64>,
    /// Receiver oscillators, a list: tcxo, ocxo, rubidium, ideal, paper, custom (scenario
    /// key gnss.signals.clock.oscillator; default: the scenario's own).
    #[arg(long, value_delimiter = ',')]
    pub oscillator: Vec<Oscillator>,
    /// Pilot PLL discriminators, a list: normalised-coherent, normalised-atan2, atan2
    /// (default: the scenario's own).
    #[arg(long, value_delimiter = ',')]
    pub discriminator: Vec<Discriminator>,
    /// The receiver clock in the aided loops, a list: common (estimated once for all
    /// channels) or none (each aided channel runs at aided_without_clock_bw_hz, which the
    /// swept bandwidth then sets). Default: the scenario's own. Not an axis of unaided runs.
    #[arg(long, value_delimiter = ',')]
    pub clock: Vec<ClockAxis>,
    /// The jammer's spectral separation Q, a list: 1 narrowband, 2 broadband noise
    /// (default 2; the paper does not say which it used).
    #[arg(long, value_delimiter = ',')]
    pub jammer_q: Vec<f64>,
    /// Signal on every channel: glo-l3oc (the paper's), gps-l5q, gps-l1-ca.
    #[arg(long, default_value = "glo-l3oc")]
    pub signal: String,
    /// Seeds per J/S point.
    #[arg(long, default_value_t = 4)]
    pub seeds: u64,
    /// J/S points for every combination, dB: a list `40,44,48` or a range `FROM:TO:STEP`.
    /// Default: each combination's range (unaided 40..56, aided 54..72 dB at Q = 2, moved
    /// by 10 log10(Q/2)) at 1 dB, extended until the thresholds are bracketed.
    #[arg(long, conflicts_with_all = ["coarse_fine", "coarse_db", "fine_db"])]
    pub js_db: Option<String>,
    /// Coarse, then fine: the default ranges at 2 dB, then 1 dB around each crossing.
    #[arg(long)]
    pub coarse_fine: bool,
    /// The coarse step of --coarse-fine, dB (default 2).
    #[arg(long)]
    pub coarse_db: Option<f64>,
    /// The fine step around the crossings, dB (default 1).
    #[arg(long)]
    pub fine_db: Option<f64>,
    /// Jammed time per point, s.
    #[arg(long, default_value_t = 30.0)]
    pub jam_s: f64,
    /// Injected aiding delay (the declared aiding-link latency), ms.
    #[arg(long, default_value_t = 1.0)]
    pub aiding_delay_ms: f64,
    /// The receiver uses the aiding as if current (no timestamp-based extrapolation).
    #[arg(long)]
    pub no_extrapolation: bool,
}

impl SweepArgs {
    /// The combinations and settings of these options, with `seed0` the first seed and
    /// `set` the overrides of every run (the threads: the number of cores).
    pub fn resolve(
        &self,
        seed0: u64,
        set: &[String],
    ) -> anyhow::Result<(Vec<Combo>, SweepSettings)> {
        let signal: Signal = serde_json::from_value(serde_json::Value::String(self.signal.clone()))
            .map_err(|_| {
                anyhow::anyhow!(
                    "--signal {:?}: expected glo-l3oc, gps-l5q or gps-l1-ca",
                    self.signal
                )
            })?;
        let only_unaided = self.aiding.iter().all(|x| *x == SweepAiding::None);
        if only_unaided && !self.pll_bw_hz.is_empty() && !self.unaided_bw_hz.is_empty() {
            anyhow::bail!(
                "--pll-bw-hz and --unaided-bw-hz: with --aiding none alone --pll-bw-hz is the \
                 unaided bandwidth; give one of them"
            );
        }
        let (aided_bw, unaided_bw) = if only_unaided && !self.pll_bw_hz.is_empty() {
            (vec![1.0], self.pll_bw_hz.clone())
        } else {
            (
                if self.pll_bw_hz.is_empty() {
                    vec![1.0]
                } else {
                    self.pll_bw_hz.clone()
                },
                if self.unaided_bw_hz.is_empty() {
                    vec![42.0]
                } else {
                    self.unaided_bw_hz.clone()
                },
            )
        };
        for (flag, v) in [("--pll-bw-hz", &aided_bw), ("--unaided-bw-hz", &unaided_bw)] {
            if let Some(b) = v
                .iter()
                .find(|b| !(b.is_finite() && **b > 0.0 && **b <= 150.0))
            {
                anyhow::bail!("{flag} {b}: must be in (0, 150] Hz");
            }
        }
        let jammer_q = if self.jammer_q.is_empty() {
            vec![2.0]
        } else {
            self.jammer_q.clone()
        };
        if let Some(q) = jammer_q
            .iter()
            .find(|q| !(q.is_finite() && **q > 0.0 && **q <= 10.0))
        {
            anyhow::bail!("--jammer-q {q}: must be in (0, 10] (1 narrowband, 2 broadband)");
        }
        if !(self.jam_s.is_finite() && (5.0..=3600.0).contains(&self.jam_s)) {
            anyhow::bail!("--jam-s {}: must be in [5, 3600] s", self.jam_s);
        }
        if !(self.aiding_delay_ms.is_finite() && (0.0..=500.0).contains(&self.aiding_delay_ms)) {
            anyhow::bail!(
                "--aiding-delay-ms {}: must be in [0, 500] ms",
                self.aiding_delay_ms
            );
        }
        if self.seeds == 0 || self.seeds > 1000 {
            anyhow::bail!("--seeds {}: must be in 1..=1000", self.seeds);
        }
        let plan = match &self.js_db {
            Some(s) => JsPlan::Fixed {
                js_db: parse_points(s)?,
            },
            None => {
                let coarse = self.coarse_fine || self.coarse_db.is_some();
                let step_db = self.coarse_db.unwrap_or(if coarse { 2.0 } else { 1.0 });
                let fine_db = self.fine_db.unwrap_or(1.0);
                for (flag, v) in [("--coarse-db", step_db), ("--fine-db", fine_db)] {
                    if !(v.is_finite() && (0.1..=10.0).contains(&v)) {
                        anyhow::bail!("{flag} {v}: must be in [0.1, 10] dB");
                    }
                }
                if fine_db > step_db {
                    anyhow::bail!(
                        "--fine-db {fine_db}: must not exceed the coarse step ({step_db} dB)"
                    );
                }
                JsPlan::Adaptive { step_db, fine_db }
            }
        };
        fn some_or_scenario<T>(v: Vec<T>) -> Vec<Option<T>> {
            if v.is_empty() {
                vec![None]
            } else {
                v.into_iter().map(Some).collect()
            }
        }
        let combos = product(&Axes {
            aiding: self.aiding.clone(),
            aided_bw_hz: aided_bw,
            unaided_bw_hz: unaided_bw,
            oscillator: some_or_scenario(self.oscillator.clone()),
            discriminator: some_or_scenario(self.discriminator.clone()),
            clock: some_or_scenario(self.clock.clone()),
            jammer_q,
            extrapolation: !self.no_extrapolation,
        });
        let settings = SweepSettings {
            signal,
            seeds: self.seeds,
            seed0,
            plan,
            jam_s: self.jam_s,
            aiding_delay_ms: self.aiding_delay_ms,
            extra: set.to_vec(),
            threads: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
        };
        Ok((combos, settings))
    }
}

/// `40,44,48` or `40:60:2` (inclusive).
pub fn parse_points(s: &str) -> anyhow::Result<Vec<f64>> {
    let bad = || anyhow::anyhow!("--js-db {s:?}: expected `a,b,c` or `from:to:step` in dB");
    let v: Vec<f64> = if s.contains(':') {
        let p: Vec<f64> = s
            .split(':')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        let [a, b, st] = p[..] else { return Err(bad()) };
        if !(st > 0.0 && b >= a && ((b - a) / st) < 1000.0) {
            return Err(bad());
        }
        let n = ((b - a) / st + 1e-9).floor() as usize;
        (0..=n).map(|k| a + k as f64 * st).collect()
    } else {
        s.split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?
    };
    if v.is_empty() || v.iter().any(|x| !x.is_finite() || x.abs() > 150.0) {
        return Err(bad());
    }
    Ok(v)
}

/// The sweep of `combos` (or `shard`'s share) on a made-up closed loop, for the tests of
/// what drives sweeps (the paper's shards).
#[cfg(test)]
pub(crate) fn fake_grid(
    combos: &[Combo],
    s: &SweepSettings,
    command: &str,
    shard: Option<Shard>,
) -> anyhow::Result<GridReport> {
    grid_of(combos, s, command, shard, &mut tests::fake_runs)
}

/// Merges the `js-sweep.json` of a sweep's shards (read and checked by
/// [`crate::mc::read_shard_files`]): the plan is replayed round by round on the shards'
/// records (so an adaptive sweep's later points are the ones the unsharded run chose),
/// every run it needs must be there (else the runs and their shards are named), and the
/// report is computed again from the records: byte-identical to the unsharded sweep's.
pub fn merge(files: &[crate::mc::ShardFile]) -> anyhow::Result<GridReport> {
    use crate::mc::{Keyed, collect_records, missing_error, shard_count};
    let first: GridReport = serde_json::from_value(files[0].json.clone())
        .map_err(|e| anyhow::anyhow!("{}: not a js-sweep report: {e}", files[0].name))?;
    let s = &first.settings;
    let combos: Vec<Combo> = first.combinations.iter().map(|c| c.combo.clone()).collect();
    let what = |combo: usize, js_db: f64, seed: u64| {
        let id = first.combinations.get(combo).map_or("?", |c| c.id.as_str());
        format!("{id} at {js_db} dB seed {seed}")
    };
    let given = collect_records(files, "records", &|v| {
        let r: SweepRecord = serde_json::from_value(v.clone()).map_err(|e| e.to_string())?;
        let item = work_item(s, r.combo, r.js_db, r.seed)
            .filter(|_| r.combo < combos.len())
            .ok_or_else(|| format!("{}: not a run of the sweep", what(r.combo, r.js_db, r.seed)))?;
        Ok(Keyed {
            key: vec![r.combo as i64, js_key(r.js_db), r.seed as i64],
            item,
            what: what(r.combo, r.js_db, r.seed),
        })
    })?;
    let (combos, firsts) = prepare(&combos, s)?;
    let given: Records = given
        .into_values()
        .map(|(_, v)| {
            let r: SweepRecord = serde_json::from_value(v)?;
            Ok(((r.combo, js_key(r.js_db), r.seed), r))
        })
        .collect::<anyhow::Result<_>>()?;
    // Replay: each round's runs from the records; a combination with a run missing is not
    // followed further (its later points are not known).
    let mut missing: Vec<(String, usize)> = Vec::new();
    let mut incomplete = std::collections::BTreeSet::new();
    let records = drive(&combos, s, None, &mut |_, jobs| {
        let mut out = Vec::with_capacity(jobs.len());
        let mut gaps = Vec::new();
        for j in jobs.iter().filter(|j| !incomplete.contains(&j.combo)) {
            match given.get(&(j.combo, js_key(j.js_db), j.seed)) {
                Some(r) => out.push((*j, r.window)),
                None => {
                    let item = work_item(s, j.combo, j.js_db, j.seed).unwrap_or(j.combo);
                    missing.push((what(j.combo, j.js_db, j.seed), item));
                    gaps.push(j.combo);
                }
            }
        }
        incomplete.extend(gaps);
        Ok(out)
    })?;
    if !missing.is_empty() {
        return Err(missing_error(
            &missing,
            "runs of the sweep's plan".into(),
            shard_count(files),
        )
        .into());
    }
    if let Some((_, r)) = given.iter().find(|(k, _)| !records.contains_key(k)) {
        anyhow::bail!(
            "{}: not a point the sweep's plan reaches with these records",
            what(r.combo, r.js_db, r.seed)
        );
    }
    report(&combos, &firsts, s, &first.command, &records)
}

/// The report of `records` (every statistic from them, in their order).
fn report(
    combos: &[Combo],
    firsts: &[Scenario],
    s: &SweepSettings,
    command: &str,
    records: &Records,
) -> anyhow::Result<GridReport> {
    let stats = stats_of(records);
    let truth_slip_events: u64 = stats.values().map(|(_, w, _)| w.truth_slips).sum();
    let mut reports = Vec::with_capacity(combos.len());
    let mut ids: BTreeMap<String, usize> = BTreeMap::new();
    for (i, (c, sc)) in combos.iter().zip(firsts).enumerate() {
        let curve = curve_of(c, s.signal, &stats, i);
        let declared = threshold_of(&curve, Criterion::DeclaredLoss, c, s.signal, true);
        let truth = threshold_of(
            &curve,
            Criterion::TruthSlip,
            c,
            s.signal,
            truth_slip_events > 0,
        );
        let resolved: BTreeMap<String, Value> = keys::RESOLVED_KEYS
            .iter()
            .map(|k| (k.to_string(), keys::resolved(sc, k)))
            .collect();
        let oscillator = keys::oscillator_name(sc);
        let discriminator = keys::resolved(sc, keys::PLL_DISCRIMINATOR_PILOT)
            .as_str()
            .unwrap_or("?")
            .to_string();
        let mut id = combo_id(c, &oscillator, &discriminator);
        let n = ids.entry(id.clone()).or_insert(0);
        *n += 1;
        if *n > 1 {
            id = format!("{id}-{n}");
        }
        reports.push(ComboReport {
            runs: curve.iter().map(|p| p.runs).sum(),
            oracle: oracle_figures(c, s.signal, sc, &discriminator),
            id,
            bandwidth_key: c.bandwidth_key().to_string(),
            command: combo_command(c, s),
            t_on_s: c.t_on_s(),
            resolved,
            oscillator,
            discriminator,
            curve,
            declared_loss: declared,
            truth_slip: truth,
            combo: c.clone(),
        });
    }
    let mut notes = Vec::new();
    if truth_slip_events == 0 {
        notes.push(format!(
            "no TRUTH_SLIP event (kind {TRUTH_SLIP}) in any run: this receiver build does not \
             emit them yet (or no true slip happened), so every true-slip threshold is null"
        ));
    }
    Ok(GridReport {
        base_scenario: BASE_SCENARIO.into(),
        settings: s.clone(),
        criteria: Criteria {
            rate_per_min: CRITERION_PER_MIN,
            declared_loss: format!(
                "first declared loss of lock (LOSS_OF_LOCK) per channel-minute crosses \
                 {CRITERION_PER_MIN} (exponential-hazard MLE over seeds: first losses / \
                 exposed channel-minutes; channels tracking at the jammer's onset, counted \
                 from the end of its {RAMP_S} s ramp)"
            ),
            truth_slip: format!(
                "first true slip (TRUTH_SLIP: the true carrier-phase error, averaged over \
                 200 ms, jumped by more than half a cycle) per channel-minute crosses \
                 {CRITERION_PER_MIN}, the same estimator over the same runs"
            ),
        },
        truth_slip_events,
        runs: records.len() as u64,
        combinations: reports,
        notes,
        command: command.to_string(),
        campaign: campaign(combos, s)?,
        shard: None,
        records: records.values().copied().collect(),
        wall_s: 0.0,
    })
}

/// A combination in words (for errors).
fn describe(c: &Combo) -> String {
    format!(
        "{} aiding, PLL {} Hz, oscillator {}, discriminator {}, clock {}, Q {}",
        c.aiding.name(),
        c.pll_bw_hz,
        c.oscillator.map_or("(scenario's)", Oscillator::name),
        c.discriminator.map_or("(scenario's)", Discriminator::name),
        c.clock.map_or("(scenario's)", ClockAxis::name),
        c.jammer_q
    )
}

fn combo_id(c: &Combo, oscillator: &str, discriminator: &str) -> String {
    let mut id = format!(
        "{}-{}hz-{oscillator}-{discriminator}",
        c.aiding.name(),
        c.pll_bw_hz
    );
    if let Some(k) = c.clock {
        id.push_str(&format!("-clock-{}", k.name()));
    }
    id.push_str(&format!("-q{}", c.jammer_q));
    if !c.extrapolation {
        id.push_str("-no-extrapolation");
    }
    id
}

/// `navbox js-sweep` for one combination with these settings.
pub fn combo_command(c: &Combo, s: &SweepSettings) -> String {
    let mut v = vec![
        "navbox js-sweep".to_string(),
        format!("--aiding {}", c.aiding.name()),
        format!("--pll-bw-hz {}", c.pll_bw_hz),
    ];
    if let Some(o) = c.oscillator {
        v.push(format!("--oscillator {}", o.name()));
    }
    if let Some(d) = c.discriminator {
        v.push(format!("--discriminator {}", d.name()));
    }
    if let Some(k) = c.clock {
        v.push(format!("--clock {}", k.name()));
    }
    v.push(format!("--jammer-q {}", c.jammer_q));
    if !c.extrapolation {
        v.push("--no-extrapolation".into());
    }
    if s.signal != Signal::GloL3Oc {
        let sig = serde_json::to_value(s.signal)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default();
        v.push(format!("--signal {sig}"));
    }
    v.push(format!("--seeds {} --seed {}", s.seeds, s.seed0));
    v.push(format!("--jam-s {}", s.jam_s));
    if s.aiding_delay_ms != 1.0 {
        v.push(format!("--aiding-delay-ms {}", s.aiding_delay_ms));
    }
    match &s.plan {
        JsPlan::Fixed { js_db } => v.push(format!(
            "--js-db {}",
            js_db
                .iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(",")
        )),
        JsPlan::Adaptive { step_db, fine_db } => {
            if *step_db != 1.0 || *fine_db != 1.0 {
                v.push(format!("--coarse-db {step_db} --fine-db {fine_db}"));
            }
        }
    }
    for e in &s.extra {
        v.push(format!("--set '{e}'"));
    }
    v.join(" ")
}

/// The first round's points of a combination.
fn initial_points(c: &Combo, plan: &JsPlan) -> Vec<f64> {
    match plan {
        JsPlan::Fixed { js_db } => js_db.clone(),
        JsPlan::Adaptive { step_db, .. } => {
            let (lo, hi) = c.default_range_db();
            let n = ((hi - lo) / step_db + 1e-9).floor() as usize;
            (0..=n).map(|k| lo + k as f64 * step_db).collect()
        }
    }
}

/// The points an adaptive plan adds after a round, for both criteria: beyond the range
/// where a threshold is not bracketed (one, two and four `step_db` steps beyond the last
/// point), and at `fine_db` around a
/// bracketed crossing. Points already run are not repeated; none outside [`JS_LIMITS_DB`].
pub fn more_points(curve: &[CurvePoint], step_db: f64, fine_db: f64) -> Vec<f64> {
    let have = |x: f64| curve.iter().any(|p| (p.js_db - x).abs() < 1e-6);
    let mut out: Vec<f64> = Vec::new();
    let add = |x: f64, out: &mut Vec<f64>| {
        if (JS_LIMITS_DB.0..=JS_LIMITS_DB.1).contains(&x)
            && !have(x)
            && !out.iter().any(|o| (o - x).abs() < 1e-6)
        {
            out.push(x);
        }
    };
    let (Some(lo), Some(hi)) = (curve.first(), curve.last()) else {
        return out;
    };
    for c in [Criterion::DeclaredLoss, Criterion::TruthSlip] {
        // A criterion whose event was never seen at any point has nothing to bracket.
        let seen = curve.iter().any(|p| match c {
            Criterion::DeclaredLoss => p.window.first_losses > 0,
            Criterion::TruthSlip => p.window.first_truth_slips > 0,
        });
        if !seen && c == Criterion::TruthSlip {
            continue;
        }
        match crossing(curve, c) {
            Crossing::Between(a, b) => {
                let mut x = a - fine_db;
                while x <= b + fine_db + 1e-9 {
                    add(x, &mut out);
                    x += fine_db;
                }
            }
            Crossing::NotReached => {
                for k in [1, 2, 4] {
                    add(hi.js_db + k as f64 * step_db, &mut out);
                }
            }
            Crossing::AtLowest => {
                for k in [1, 2, 4] {
                    add(lo.js_db - k as f64 * step_db, &mut out);
                }
            }
            Crossing::NoData => {}
        }
    }
    out.sort_by(|a, b| a.total_cmp(b));
    out
}

/// Where a criterion's rate crosses [`CRITERION_PER_MIN`] on a curve (sorted by J/S).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Crossing {
    /// Between these two points' J/S.
    Between(f64, f64),
    /// Below the criterion at every point.
    NotReached,
    /// At or above it at the lowest point.
    AtLowest,
    NoData,
}

fn crossing(curve: &[CurvePoint], c: Criterion) -> Crossing {
    let pts: Vec<(f64, f64)> = curve
        .iter()
        .filter_map(|p| p.rate(c).map(|r| (p.js_db, r)))
        .collect();
    if pts.is_empty() {
        return Crossing::NoData;
    }
    match pts.iter().position(|p| p.1 >= CRITERION_PER_MIN) {
        None => Crossing::NotReached,
        Some(0) => Crossing::AtLowest,
        Some(i) => Crossing::Between(pts[i - 1].0, pts[i].0),
    }
}

/// The J/S where the rate crosses the criterion: the first point at or above it and the
/// point before, interpolated in log rate (a zero rate below is taken as 1/100 of the
/// criterion: the interpolation then leans on the upper point).
pub fn threshold(curve: &[CurvePoint], c: Criterion) -> (Option<f64>, String) {
    let pts: Vec<(f64, f64)> = curve
        .iter()
        .filter_map(|p| p.rate(c).map(|r| (p.js_db, r)))
        .collect();
    match crossing(curve, c) {
        Crossing::NoData => (None, "no channel was tracking at the onset".into()),
        Crossing::NotReached => (
            None,
            "not reached: the loops hold at every J/S swept (raise the range)".into(),
        ),
        Crossing::AtLowest => (
            None,
            "already crossed at the lowest J/S swept (lower the range)".into(),
        ),
        Crossing::Between(ja, jb) => {
            let a = pts.iter().find(|p| p.0 == ja).copied().unwrap_or((ja, 0.0));
            let b = pts.iter().find(|p| p.0 == jb).copied().unwrap_or((jb, 1.0));
            let floor = CRITERION_PER_MIN / 100.0;
            let la = a.1.max(floor).ln();
            let lb = b.1.max(floor).min(1e6).ln();
            let lc = CRITERION_PER_MIN.ln();
            let f = if lb > la {
                ((lc - la) / (lb - la)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            (
                Some(a.0 + f * (b.0 - a.0)),
                format!("between {} and {} dB", a.0, b.0),
            )
        }
    }
}

fn threshold_of(
    curve: &[CurvePoint],
    c: Criterion,
    combo: &Combo,
    signal: Signal,
    events_exist: bool,
) -> Threshold {
    if !events_exist {
        return Threshold {
            js_db: None,
            cn0_eff_dbhz: None,
            note: "no TRUTH_SLIP events in this sweep (not emitted by this receiver build)".into(),
        };
    }
    let (js_db, note) = threshold(curve, c);
    Threshold {
        cn0_eff_dbhz: js_db.map(|t| combo.cn0_eff_dbhz(signal, t)),
        js_db,
        note,
    }
}

/// The curve of combination `i` from the accumulated statistics (sorted by J/S).
fn curve_of(
    c: &Combo,
    signal: Signal,
    stats: &BTreeMap<(usize, i64), (f64, WindowStats, u64)>,
    i: usize,
) -> Vec<CurvePoint> {
    let rate = |n: u64, exp: f64| (exp > 0.0).then(|| n as f64 / exp);
    stats
        .range((i, i64::MIN)..=(i, i64::MAX))
        .map(|(_, (js, w, runs))| CurvePoint {
            js_db: *js,
            cn0_eff_dbhz: c.cn0_eff_dbhz(signal, *js),
            first_loss_rate_per_min: rate(w.first_losses, w.exposure_min),
            first_slip_rate_per_min: rate(w.first_truth_slips, w.truth_exposure_min),
            lock_fraction: w.tracking_samples as f64 / w.samples.max(1) as f64,
            aided_fraction: w.aided_samples as f64 / w.samples.max(1) as f64,
            window: *w,
            runs: *runs,
        })
        .collect()
}

/// Run `jobs` on `s.threads` workers; `tick` after each.
fn run_jobs(
    combos: &[Combo],
    s: &SweepSettings,
    jobs: &[Job],
    tick: &(dyn Fn() + Sync),
    term: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<Vec<(Job, WindowStats)>> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<anyhow::Result<(Job, WindowStats)>>> = Mutex::new(Vec::new());
    std::thread::scope(|sc| {
        for _ in 0..s.threads.max(1) {
            sc.spawn(|| {
                loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&job) = jobs.get(j) else {
                        break;
                    };
                    let c = &combos[job.combo];
                    let r = (|| {
                        let scn = c
                            .scenario(s, job.js_db, job.seed)
                            .map_err(|e| anyhow::anyhow!("js-sweep: {e}"))?;
                        let run = run_in_process_until(&scn, term)?;
                        let w = window_stats(
                            &run.tracking_status,
                            &run.tracking_events,
                            c.t_on_s(),
                            scn.duration_s,
                        );
                        Ok((job, w))
                    })();
                    let failed = r.is_err();
                    results.lock().unwrap_or_else(|p| p.into_inner()).push(r);
                    tick();
                    if failed {
                        // Stop the others at their next job: the sweep has failed.
                        next.store(jobs.len(), Ordering::Relaxed);
                    }
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
        .into_iter()
        .collect()
}

/// The worst line-of-sight jerk of the paper's trajectory, m/s^3 (the oracle's).
pub const LOS_JERK_MPS3: f64 = 490.0;

/// The oracle's rule-of-thumb threshold: 3 sigma + theta_e <= 90 deg for a pilot PLL of
/// noise bandwidth `bn_hz`, thermal jitter sigma^2 = Bn / (C/N0) rad^2, third-order
/// dynamic error theta_e = jerk / omega0^3 (omega0 = Bn / 0.7845) at `jerk_mps3` on a
/// carrier of wavelength `lambda_m`. Returns ((C/N0)_eff, J/S at `cn0_dbhz` nominal and
/// spectral separation `q`, chip rate `rc_cps`), dB-Hz and dB; `None` where no J/S holds.
pub fn rule_threshold(
    bn_hz: f64,
    jerk_mps3: f64,
    lambda_m: f64,
    q: f64,
    rc_cps: f64,
    cn0_dbhz: f64,
) -> Option<(f64, f64)> {
    let omega0 = bn_hz / 0.7845;
    let theta_e_deg = 360.0 * (jerk_mps3 / lambda_m) / omega0.powi(3);
    let sigma_deg = (90.0 - theta_e_deg) / 3.0;
    if sigma_deg <= 0.0 {
        return None;
    }
    let sigma_rad = sigma_deg.to_radians();
    let cn0_eff = bn_hz / (sigma_rad * sigma_rad);
    let js = (1.0 / cn0_eff - 1.0 / 10f64.powf(cn0_dbhz / 10.0)) * q * rc_cps;
    (js > 0.0).then(|| (10.0 * cn0_eff.log10(), 10.0 * js.log10()))
}

/// The oracle's correlator Monte-Carlo figures (L3OC, 45 dB-Hz, Q = 2, third-order loop,
/// thermal only, ideal aiding): (aided, bandwidth, discriminator, J/S, source).
const ORACLE_MC: &[(bool, f64, Discriminator, f64, &str)] = &[
    (
        false,
        42.0,
        Discriminator::NormalisedCoherent,
        48.85,
        "oracle correlator MC, linear Q/A (first MC ~48.6)",
    ),
    (
        false,
        42.0,
        Discriminator::NormalisedAtan2,
        45.75,
        "oracle correlator MC, normalised atan2",
    ),
    (
        true,
        1.0,
        Discriminator::NormalisedCoherent,
        67.70,
        "oracle correlator MC, linear Q/A, thermal only",
    ),
    (
        true,
        1.0,
        Discriminator::NormalisedAtan2,
        64.91,
        "oracle correlator MC, normalised atan2, thermal only (first MC ~65.1)",
    ),
    (
        true,
        0.7,
        Discriminator::NormalisedAtan2,
        66.6,
        "oracle first correlator MC (its aided figures fit atan2)",
    ),
];

fn oracle_figures(c: &Combo, signal: Signal, sc: &Scenario, discriminator: &str) -> OracleFigures {
    let p = signal.params();
    let lambda = 299_792_458.0 / p.carrier_hz;
    let third = keys::resolved(sc, "gnss.tracking.pll.order").as_str() == Some("third");
    let jerk = if c.aiding.aided() { 0.0 } else { LOS_JERK_MPS3 };
    let rule = (p.pilot && third)
        .then(|| {
            rule_threshold(
                c.pll_bw_hz,
                jerk,
                lambda,
                c.jammer_q,
                p.chip_rate_cps,
                CN0_DBHZ,
            )
        })
        .flatten();
    let disc = Discriminator::of_name(discriminator);
    let mc = (signal == Signal::GloL3Oc && third)
        .then(|| {
            ORACLE_MC.iter().find(|(aided, bw, d, _, _)| {
                *aided == c.aiding.aided()
                    && (bw - c.pll_bw_hz).abs() < 1e-9
                    && Some(*d) == disc
                    && c.clock != Some(ClockAxis::None)
            })
        })
        .flatten();
    let shift = 10.0 * (c.jammer_q / 2.0).log10();
    let paper = if c.aiding.aided() {
        (0.7..=1.0).contains(&c.pll_bw_hz).then_some([67.0, 70.0])
    } else {
        ((c.pll_bw_hz - 42.0).abs() < 1e-9).then_some([50.0, 52.0])
    };
    OracleFigures {
        rule_js_db: rule.map(|r| r.1),
        rule_cn0_eff_dbhz: rule.map(|r| r.0),
        mc_js_db: mc.map(|m| m.3 + shift),
        mc_source: mc.map(|m| {
            if (c.jammer_q - 2.0).abs() < 1e-12 {
                m.4.to_string()
            } else {
                format!("{} (given at Q = 2; here + 10 log10(Q/2))", m.4)
            }
        }),
        paper_js_db: paper,
    }
}

/// Write `js-sweep.json` into `dir` (created), atomically.
pub fn write_report_json(r: &GridReport, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .map_err(|e| anyhow::anyhow!("--out {}: cannot create it: {e}", dir.display()))?;
    navbox_common::fsutil::write_atomic(
        &dir.join("js-sweep.json"),
        serde_json::to_string_pretty(r)?.as_bytes(),
    )?;
    Ok(())
}

/// Write `js-sweep.json`, `js-sweep.md` and `js-sweep.svg` into `dir`, each atomically.
pub fn write_outputs(r: &GridReport, dir: &Path) -> anyhow::Result<()> {
    write_report_json(r, dir)?;
    navbox_common::fsutil::write_atomic(&dir.join("js-sweep.md"), markdown(r).as_bytes())?;
    let svg = plot_svg(r, &|_| true, "")?;
    navbox_common::fsutil::write_atomic(&dir.join("js-sweep.svg"), svg.as_bytes())?;
    Ok(())
}

/// `x` with one decimal, or `-`.
fn f1(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.1}"))
}

/// `js-sweep.md`: one row per combination, with its command.
pub fn markdown(r: &GridReport) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    let _ = writeln!(t, "# navbox js-sweep\n");
    let _ = writeln!(
        t,
        "`{}`: {} combinations, {} runs; {} seeds per point, {} s jammed, base scenario `{}`, \
         signal {:?}.\n",
        r.command,
        r.combinations.len(),
        r.runs,
        r.settings.seeds,
        r.settings.jam_s,
        r.base_scenario,
        r.settings.signal
    );
    let _ = writeln!(t, "- declared loss: {}", r.criteria.declared_loss);
    let _ = writeln!(t, "- true slip: {}", r.criteria.truth_slip);
    for n in &r.notes {
        let _ = writeln!(t, "- note: {n}");
    }
    let _ = writeln!(
        t,
        "\n| # | aiding | PLL Hz | oscillator | discriminator | clock | Q | extrapolation | \
         threshold J/S dB (declared) | (C/N0)eff dB-Hz | threshold J/S dB (true slip) | \
         oracle rule dB | oracle MC dB | paper dB | runs | command |"
    );
    let _ = writeln!(
        t,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for (i, c) in r.combinations.iter().enumerate() {
        let _ = writeln!(
            t,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | `{}` |",
            i + 1,
            c.combo.aiding.name(),
            c.combo.pll_bw_hz,
            c.oscillator,
            c.discriminator,
            c.combo.clock.map_or("-", ClockAxis::name),
            c.combo.jammer_q,
            if c.combo.extrapolation { "yes" } else { "no" },
            c.declared_loss
                .js_db
                .map_or(c.declared_loss.note.clone(), |v| format!("**{v:.1}**")),
            f1(c.declared_loss.cn0_eff_dbhz),
            c.truth_slip
                .js_db
                .map_or("-".to_string(), |v| format!("{v:.1}")),
            f1(c.oracle.rule_js_db),
            f1(c.oracle.mc_js_db),
            c.oracle
                .paper_js_db
                .map_or("-".into(), |p| format!("{}..{}", p[0], p[1])),
            c.runs,
            c.command
        );
    }
    t
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

/// A palette of distinguishable colours.
pub(crate) const PALETTE: [plotters::style::RGBColor; 10] = [
    plotters::style::RGBColor(31, 119, 180),
    plotters::style::RGBColor(214, 39, 40),
    plotters::style::RGBColor(44, 160, 44),
    plotters::style::RGBColor(255, 127, 14),
    plotters::style::RGBColor(148, 103, 189),
    plotters::style::RGBColor(140, 86, 75),
    plotters::style::RGBColor(227, 119, 194),
    plotters::style::RGBColor(127, 127, 127),
    plotters::style::RGBColor(188, 189, 34),
    plotters::style::RGBColor(23, 190, 207),
];

/// The curves as an SVG: first declared-loss rate per channel-minute (log) against J/S,
/// one curve per combination `keep` selects, solid when aided by the EKF, dotted by the
/// truth, dashed unaided; the criterion line; below, each combination's thresholds
/// (declared loss, true slip) beside the oracle's rule and the paper's range. `title`
/// names what made it (empty: the grid's command).
pub fn plot_svg(
    r: &GridReport,
    keep: &dyn Fn(&ComboReport) -> bool,
    title: &str,
) -> anyhow::Result<String> {
    use plotters::prelude::*;
    let combos: Vec<(usize, &ComboReport)> = r
        .combinations
        .iter()
        .enumerate()
        .filter(|(_, c)| keep(c))
        .collect();
    let mut buf = String::new();
    {
        let h = 640 + 22 * combos.len() as u32;
        let root = SVGBackend::with_string(&mut buf, (1200, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let (top, bottom) = root.split_vertically(h - 300);
        let (lo, hi) = combos
            .iter()
            .flat_map(|(_, c)| c.curve.iter().map(|p| p.js_db))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
        let (lo, hi) = if lo < hi {
            (lo - 0.5, hi + 0.5)
        } else if lo.is_finite() {
            (lo - 1.0, lo + 1.0)
        } else {
            (0.0, 1.0)
        };
        let caption = if title.is_empty() {
            format!(
                "J/S sweep ({} seeds x {} s per point): {}",
                r.settings.seeds, r.settings.jam_s, r.command
            )
        } else {
            title.to_string()
        };
        let mut chart = ChartBuilder::on(&top)
            .caption(caption, ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            // Up to 1e5 so the legend sits above the data (rates are drawn clamped to 1e3).
            .build_cartesian_2d(lo..hi, (1e-2f64..1e5).log_scale())
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("J/S, dB")
            .y_desc("first declared losses per channel-minute (0 drawn at 0.01)")
            .draw()
            .map_err(plot_err)?;
        chart
            .draw_series(LineSeries::new(
                [(lo, CRITERION_PER_MIN), (hi, CRITERION_PER_MIN)],
                BLACK.mix(0.4),
            ))
            .map_err(plot_err)?
            .label("criterion: 1 per channel-minute")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.mix(0.4)));
        for (k, (i, c)) in combos.iter().enumerate() {
            let col = PALETTE[k % PALETTE.len()];
            let pts: Vec<(f64, f64)> = c
                .curve
                .iter()
                .filter_map(|p| {
                    p.first_loss_rate_per_min
                        .map(|v| (p.js_db, v.clamp(1e-2, 1e3)))
                })
                .collect();
            let label = format!(
                "{}: {}  (threshold {})",
                i + 1,
                c.id,
                c.declared_loss
                    .js_db
                    .map_or("outside the range".into(), |t| format!("{t:.1} dB"))
            );
            let style = col.stroke_width(2);
            let anno = match c.combo.aiding {
                SweepAiding::Ins => chart
                    .draw_series(LineSeries::new(pts.iter().copied(), style))
                    .map_err(plot_err)?,
                SweepAiding::Truth => chart
                    .draw_series(DashedLineSeries::new(pts.iter().copied(), 2, 4, style))
                    .map_err(plot_err)?,
                SweepAiding::None => chart
                    .draw_series(DashedLineSeries::new(pts.iter().copied(), 10, 6, style))
                    .map_err(plot_err)?,
            };
            anno.label(label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], col.stroke_width(2)));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, col.filled())))
                .map_err(plot_err)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(plot_err)?;

        // Thresholds by combination.
        let n = combos.len().max(1) as f64;
        let vals: Vec<f64> = combos
            .iter()
            .flat_map(|(_, c)| {
                [
                    c.declared_loss.js_db,
                    c.truth_slip.js_db,
                    c.oracle.rule_js_db,
                    c.oracle.mc_js_db,
                    c.oracle.paper_js_db.map(|p| p[1]),
                    c.oracle.paper_js_db.map(|p| p[0]),
                ]
            })
            .flatten()
            .collect();
        let (ylo, yhi) = vals
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        let (ylo, yhi) = if ylo < yhi {
            (ylo - 2.0, yhi + 2.0)
        } else if ylo.is_finite() {
            (ylo - 3.0, ylo + 3.0)
        } else {
            (0.0, 1.0)
        };
        let mut ch = ChartBuilder::on(&bottom)
            .caption(
                "thresholds by combination (numbers as above): filled = declared loss, open = true slip, \
                 x = oracle rule, triangle = oracle MC, bar = paper",
                ("sans-serif", 14),
            )
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(0.5f64..n + 0.5, ylo..yhi)
            .map_err(plot_err)?;
        ch.configure_mesh()
            .x_desc("combination")
            .y_desc("J/S threshold, dB")
            .x_labels(combos.len().clamp(1, 40))
            .x_label_formatter(&|x| {
                let k = x.round();
                if (x - k).abs() < 1e-6 && k >= 1.0 && k <= n {
                    combos
                        .get(k as usize - 1)
                        .map(|(i, _)| (i + 1).to_string())
                        .unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .draw()
            .map_err(plot_err)?;
        for (k, (_, c)) in combos.iter().enumerate() {
            let x = k as f64 + 1.0;
            let col = PALETTE[k % PALETTE.len()];
            if let Some(p) = c.oracle.paper_js_db {
                ch.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.3, p[0]), (x + 0.3, p[1])],
                    RGBColor(200, 200, 200).filled(),
                )))
                .map_err(plot_err)?;
            }
            if let Some(t) = c.declared_loss.js_db {
                ch.draw_series(std::iter::once(Circle::new((x, t), 6, col.filled())))
                    .map_err(plot_err)?;
            }
            if let Some(t) = c.truth_slip.js_db {
                ch.draw_series(std::iter::once(Circle::new((x, t), 8, col.stroke_width(2))))
                    .map_err(plot_err)?;
            }
            if let Some(t) = c.oracle.rule_js_db {
                ch.draw_series(std::iter::once(Cross::new(
                    (x, t),
                    6,
                    BLACK.stroke_width(2),
                )))
                .map_err(plot_err)?;
            }
            if let Some(t) = c.oracle.mc_js_db {
                ch.draw_series(std::iter::once(TriangleMarker::new(
                    (x + 0.15, t),
                    6,
                    BLACK.stroke_width(1),
                )))
                .map_err(plot_err)?;
            }
        }
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

/// `navbox js-sweep`: the sweep (or `shard` of it) of `combos` run with a progress bar,
/// `command` recorded as its command; its outputs written in `out` (a shard's: its records
/// alone) and its curves and thresholds printed.
pub fn sweep(
    combos: &[Combo],
    settings: &SweepSettings,
    shard: Option<Shard>,
    command: &str,
    out: &Path,
    term: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<()> {
    let bar = crate::progress::bar(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "js-sweep [{elapsed_precise}] {bar:40} {pos}/{len} runs (more once the crossings are known), eta {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let r = run_grid_shard(
        combos,
        settings,
        command,
        shard,
        &|done, planned| {
            bar.set_length(planned as u64);
            bar.set_position(done as u64);
        },
        term,
    )?;
    bar.finish_and_clear();
    say!(
        "navbox js-sweep: {} combinations, {} runs ({} seeds per point, {} s jammed) in {:.1} s on {} threads{}",
        r.combinations.len(),
        r.runs,
        settings.seeds,
        settings.jam_s,
        r.wall_s,
        settings.threads,
        shard
            .map(|s| format!(", shard {}/{}", s.index, s.count))
            .unwrap_or_default()
    );
    if shard.is_some() {
        // A shard's curves are of its runs alone: only its records are written.
        write_report_json(&r, out)?;
        say!("  written {}", out.join("js-sweep.json").display());
        return Ok(());
    }
    write_outputs(&r, out)?;
    print_report(&r, out);
    Ok(())
}

/// A sweep's curves and thresholds (a run's or a merge's), printed.
pub fn print_report(r: &GridReport, out: &Path) {
    if let [c] = r.combinations.as_slice() {
        say!(
            "  {:>6} {:>10} {:>10} {:>12} {:>12} {:>8}  first losses by reason (cn0/phase/other)",
            "J/S dB",
            "C/N0eff",
            "lock",
            "loss/ch-min",
            "slip/ch-min",
            "aided"
        );
        let r3 = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
        for p in &c.curve {
            say!(
                "  {:>6.1} {:>10.1} {:>10.3} {:>12} {:>12} {:>8.3}  {}/{}/{}",
                p.js_db,
                p.cn0_eff_dbhz,
                p.lock_fraction,
                r3(p.first_loss_rate_per_min),
                r3(p.first_slip_rate_per_min),
                p.aided_fraction,
                p.window.first_loss_low_cn0,
                p.window.first_loss_phase_lock,
                p.window.first_loss_other
            );
        }
    }
    let t = |x: &Threshold| match x.js_db {
        Some(v) => format!(
            "{v:.1} dB ({:.1} dB-Hz)",
            x.cn0_eff_dbhz.unwrap_or(f64::NAN)
        ),
        None => x.note.clone(),
    };
    for (i, c) in r.combinations.iter().enumerate() {
        say!("  {:>2} {}", i + 1, c.id);
        say!(
            "       declared loss {}; true slip {}",
            t(&c.declared_loss),
            t(&c.truth_slip)
        );
        let o = &c.oracle;
        let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.1}"));
        say!(
            "       oracle rule {} dB, MC {} dB{}; paper {}",
            f(o.rule_js_db),
            f(o.mc_js_db),
            o.mc_source
                .as_ref()
                .map(|s| format!(" ({s})"))
                .unwrap_or_default(),
            o.paper_js_db
                .map_or("-".to_string(), |p| format!("{}..{} dB", p[0], p[1]))
        );
    }
    for n in &r.notes {
        say!("  note: {n}");
    }
    say!(
        "  outputs in {} (js-sweep.json, js-sweep.md, js-sweep.svg)",
        out.display()
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `navbox js-sweep`'s options as the command line gives them.
    fn sweep_args(args: &[&str]) -> SweepArgs {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            a: SweepArgs,
        }
        let argv = std::iter::once("js-sweep").chain(args.iter().copied());
        <Cli as clap::Parser>::try_parse_from(argv).unwrap().a
    }

    /// The options' defaults make the documented combinations and plan; a bad value is
    /// refused naming its option.
    #[test]
    fn sweep_options_resolve_to_combinations_or_name_the_option() {
        let (combos, s) = sweep_args(&["--aiding", "none,ins"])
            .resolve(7, &["nav.x=1".into()])
            .unwrap();
        let bw: Vec<(SweepAiding, f64)> = combos.iter().map(|c| (c.aiding, c.pll_bw_hz)).collect();
        assert_eq!(bw, [(SweepAiding::None, 42.0), (SweepAiding::Ins, 1.0)]);
        assert!(combos.iter().all(|c| c.jammer_q == 2.0 && c.extrapolation));
        assert_eq!((s.seed0, s.seeds, s.jam_s), (7, 4, 30.0));
        assert_eq!(s.extra, ["nav.x=1"]);
        assert!(
            matches!(s.plan, JsPlan::Adaptive { step_db, fine_db } if step_db == 1.0 && fine_db == 1.0)
        );
        let (_, s) = sweep_args(&["--aiding", "ins", "--js-db", "40:44:2"])
            .resolve(1, &[])
            .unwrap();
        assert!(matches!(&s.plan, JsPlan::Fixed { js_db } if js_db == &[40.0, 42.0, 44.0]));
        for (args, needle) in [
            (
                &[
                    "--aiding",
                    "none",
                    "--pll-bw-hz",
                    "5",
                    "--unaided-bw-hz",
                    "3",
                ][..],
                "--pll-bw-hz and --unaided-bw-hz",
            ),
            (
                &["--aiding", "ins", "--pll-bw-hz", "0"][..],
                "--pll-bw-hz 0",
            ),
            (
                &["--aiding", "ins", "--jammer-q", "11"][..],
                "--jammer-q 11",
            ),
            (&["--aiding", "ins", "--jam-s", "2"][..], "--jam-s 2"),
            (
                &["--aiding", "ins", "--aiding-delay-ms", "900"][..],
                "--aiding-delay-ms 900",
            ),
            (&["--aiding", "ins", "--seeds", "0"][..], "--seeds 0"),
            (&["--aiding", "ins", "--js-db", "40:30:1"][..], "--js-db"),
            (
                &["--aiding", "ins", "--coarse-db", "1", "--fine-db", "2"][..],
                "--fine-db 2",
            ),
            (
                &["--aiding", "ins", "--signal", "gal-e1"][..],
                "--signal \"gal-e1\"",
            ),
        ] {
            let e = sweep_args(args).resolve(1, &[]).unwrap_err().to_string();
            assert!(e.contains(needle), "{args:?}: {e}");
        }
    }
    use navbox_protocol::Header;

    fn status(t_s: f64, prn: u8, valid: bool) -> ChannelStatus {
        ChannelStatus {
            header: Header {
                t_valid_ns: (t_s * 1e9) as u64,
                ..Default::default()
            },
            system: b'R',
            prn,
            flags: if valid {
                channel_flags::OBSERVABLES_VALID
            } else {
                0
            },
            ..Default::default()
        }
    }

    fn event(t_s: f64, prn: u8, kind: u8, reason: u8) -> TrackingEvent {
        TrackingEvent {
            header: Header {
                t_valid_ns: (t_s * 1e9) as u64,
                ..Default::default()
            },
            system: b'R',
            prn,
            kind,
            reason,
            ..Default::default()
        }
    }

    /// Two channels tracking at the onset (10 s), a third not; one declares a loss at 20 s
    /// and stays lost, the other slips (truth) at 15 s and 25 s without declaring anything:
    /// each criterion counts its own first event with its own exposure after the 1 s ramp.
    #[test]
    fn window_statistics_count_first_losses_and_first_slips_separately() {
        let mut st = Vec::new();
        for k in 0..=400 {
            let t = k as f64 * 0.1;
            st.push(status(t, 1, true));
            st.push(status(t, 2, t < 20.0));
            st.push(status(t, 3, false));
        }
        let ev = [
            event(
                20.0,
                2,
                tracking_event_kind::LOSS_OF_LOCK,
                loss_reason::PHASE_LOCK,
            ),
            event(15.0, 1, TRUTH_SLIP, 0),
            event(25.0, 1, TRUTH_SLIP, 0),
            // Before the ramp's end: not counted.
            event(10.5, 2, TRUTH_SLIP, 0),
        ];
        let w = window_stats(&st, &ev, 10.0, 40.0);
        assert_eq!(w.channels, 2);
        assert_eq!(w.first_losses, 1);
        assert!((w.exposure_min - (9.0 + 29.0) / 60.0).abs() < 1e-9, "{w:?}");
        assert_eq!(w.losses, 1);
        assert_eq!(w.first_loss_phase_lock, 1);
        assert_eq!(w.first_truth_slips, 1);
        assert_eq!(w.truth_slips, 2);
        // Channel 1 slips at 15 s (4 s exposed), channel 2 never (29 s).
        assert!(
            (w.truth_exposure_min - (4.0 + 29.0) / 60.0).abs() < 1e-9,
            "{w:?}"
        );
        // 2 x 290 samples after the ramp; channel 2 tracking for 9 s of them.
        assert_eq!(w.samples, 580);
        assert_eq!(w.tracking_samples, 290 + 89);
    }

    fn point(js: f64, rate: f64) -> CurvePoint {
        CurvePoint {
            js_db: js,
            cn0_eff_dbhz: 0.0,
            first_loss_rate_per_min: Some(rate),
            first_slip_rate_per_min: Some(rate * 0.5),
            lock_fraction: 1.0,
            aided_fraction: 0.0,
            window: WindowStats {
                first_losses: u64::from(rate > 0.0),
                ..Default::default()
            },
            runs: 1,
        }
    }

    /// The threshold interpolates in log rate between the bracketing points and says
    /// when the range does not bracket it.
    #[test]
    fn threshold_interpolates_in_log_rate() {
        let c = [point(40.0, 0.0), point(44.0, 0.1), point(48.0, 10.0)];
        let (t, _) = threshold(&c, Criterion::DeclaredLoss);
        assert!((t.unwrap() - 46.0).abs() < 1e-9, "{t:?}");
        assert!(threshold(&c[..2], Criterion::DeclaredLoss).0.is_none());
        assert!(threshold(&c[2..], Criterion::DeclaredLoss).0.is_none());
        // The true-slip rate is half: it crosses 1/min between 44 and 48 dB too, later.
        let (ts, _) = threshold(&c, Criterion::TruthSlip);
        assert!(ts.unwrap() > t.unwrap(), "{ts:?}");
    }

    /// A hazard rising 10x per 3 dB: wherever its crossing lies in 20..90 dB, an adaptive
    /// 2 dB / 1 dB plan started on the default range ends with the crossing bracketed by
    /// points 1 dB apart (and so a threshold within 1 dB of the true crossing).
    #[test]
    fn adaptive_points_bracket_the_crossing_at_the_fine_step() {
        for crossing_db in [23.3, 41.7, 48.2, 55.5, 61.1, 71.9, 80.4] {
            let rate = |js: f64| 10f64.powf((js - crossing_db) / 3.0);
            let combo = Combo {
                aiding: SweepAiding::Ins,
                pll_bw_hz: 1.0,
                oscillator: None,
                discriminator: None,
                clock: None,
                jammer_q: 2.0,
                extrapolation: true,
            };
            let plan = JsPlan::Adaptive {
                step_db: 2.0,
                fine_db: 1.0,
            };
            let mut pts = initial_points(&combo, &plan);
            for _ in 0..MAX_ADAPTIVE_ROUNDS {
                pts.sort_by(|a, b| a.total_cmp(b));
                let curve: Vec<CurvePoint> = pts.iter().map(|&x| point(x, rate(x))).collect();
                let more = more_points(&curve, 2.0, 1.0);
                if more.is_empty() {
                    break;
                }
                pts.extend(more);
            }
            pts.sort_by(|a, b| a.total_cmp(b));
            let curve: Vec<CurvePoint> = pts.iter().map(|&x| point(x, rate(x))).collect();
            match crossing(&curve, Criterion::DeclaredLoss) {
                Crossing::Between(a, b) => {
                    assert!((b - a - 1.0).abs() < 1e-9, "{crossing_db}: {a}..{b}");
                    assert!(
                        a < crossing_db && crossing_db <= b,
                        "{crossing_db}: {a}..{b}"
                    );
                }
                other => panic!("{crossing_db}: {other:?} over {pts:?}"),
            }
            let t = threshold(&curve, Criterion::DeclaredLoss).0.unwrap();
            assert!((t - crossing_db).abs() < 1.0, "{crossing_db}: {t}");
        }
    }

    /// The rule reproduces the oracle's table: unaided 42 Hz 50.8 dB at 22.3 dB-Hz, aided
    /// 1 Hz 67.5 dB, 0.7 Hz 69.0 dB (L3OC, 45 dB-Hz, Q = 2); Q = 1 is 3 dB lower.
    #[test]
    fn the_rule_of_thumb_matches_the_oracle_table() {
        let p = Signal::GloL3Oc.params();
        let lambda = 299_792_458.0 / p.carrier_hz;
        let r = |bn: f64, jerk: f64, q: f64| {
            rule_threshold(bn, jerk, lambda, q, p.chip_rate_cps, 45.0).unwrap()
        };
        let (cn0, js) = r(42.0, LOS_JERK_MPS3, 2.0);
        assert!(
            (js - 50.8).abs() < 0.05 && (cn0 - 22.3).abs() < 0.05,
            "{js} {cn0}"
        );
        assert!((r(1.0, 0.0, 2.0).1 - 67.5).abs() < 0.05);
        assert!((r(0.7, 0.0, 2.0).1 - 69.0).abs() < 0.05);
        assert!((r(1.0, 0.0, 2.0).1 - r(1.0, 0.0, 1.0).1 - 3.01).abs() < 0.01);
        // 10 Hz unaided: 342 deg of dynamic error, no J/S holds.
        assert!(rule_threshold(10.0, LOS_JERK_MPS3, lambda, 2.0, p.chip_rate_cps, 45.0).is_none());
    }

    fn settings() -> SweepSettings {
        SweepSettings {
            signal: Signal::GloL3Oc,
            seeds: 1,
            seed0: 1,
            plan: JsPlan::Fixed {
                js_db: vec![40.0, 44.0, 48.0],
            },
            jam_s: 30.0,
            aiding_delay_ms: 1.0,
            threads: 1,
            extra: Vec::new(),
        }
    }

    /// Each axis reaches its key: the bandwidth goes to the key the mode's loops use, the
    /// discriminator and clock to theirs, Q into the jammer.
    #[test]
    fn each_axis_reaches_its_scenario_key() {
        let s = settings();
        let base = load(BASE_SCENARIO, &[]).unwrap();
        let aided = Combo {
            aiding: SweepAiding::Truth,
            pll_bw_hz: 0.7,
            oscillator: None,
            discriminator: Some(Discriminator::Atan2),
            clock: Some(ClockAxis::None),
            jammer_q: 1.0,
            extrapolation: false,
        }
        .normalised(&base);
        let sc = aided.scenario(&s, 60.0, 3).unwrap();
        assert_eq!(sc.seed, 3);
        let r = |k: &str| keys::resolved(&sc, k);
        assert_eq!(r(keys::PLL_AIDED_WITHOUT_CLOCK_BW_HZ), 0.7);
        assert_eq!(r(keys::PLL_DISCRIMINATOR_PILOT), "atan2");
        assert_eq!(r(keys::CLOCK_AIDING), keys::CLOCK_AIDING_NONE);
        assert_eq!(r(keys::AIDING_SOURCE), "truth");
        assert_eq!(r(keys::AIDING_EXTRAPOLATION), false);
        assert_eq!(r("gnss.jammers")[0]["q"], 1.0);
        let unaided = Combo {
            aiding: SweepAiding::None,
            pll_bw_hz: 30.0,
            oscillator: None,
            discriminator: None,
            clock: Some(ClockAxis::Common),
            jammer_q: 2.0,
            extrapolation: true,
        }
        .normalised(&base);
        assert_eq!(unaided.clock, None, "the clock axis is the aided loops'");
        let sc = unaided.scenario(&s, 45.0, 1).unwrap();
        assert_eq!(keys::resolved(&sc, keys::PLL_UNAIDED_BW_HZ), 30.0);
        // An aided combination without a clock choice takes the base scenario's, so its
        // bandwidth goes where the loops read it.
        let ins = Combo {
            aiding: SweepAiding::Ins,
            pll_bw_hz: 1.0,
            oscillator: None,
            discriminator: None,
            clock: None,
            jammer_q: 2.0,
            extrapolation: true,
        }
        .normalised(&base);
        assert_eq!(ins.clock, Some(ClockAxis::Common));
        assert_eq!(ins.bandwidth_key(), keys::PLL_AIDED_BW_HZ);
        // Q moves the default range by 10 log10(Q/2).
        let mut q1 = ins.clone();
        q1.jammer_q = 1.0;
        assert_eq!(q1.default_range_db(), (51.0, 69.0));
    }

    /// The brief's grid: 2 oscillators x 2 aided bandwidths x 2 discriminators x 3 aidings
    /// is 2 x 2 x 2 aided x 2 + 2 x 2 unaided (one unaided bandwidth) = 20 combinations, and
    /// an unaided combination is never repeated per clock choice.
    #[test]
    fn the_product_skips_the_aided_axes_for_unaided_loops() {
        let a = Axes {
            aiding: vec![SweepAiding::None, SweepAiding::Ins, SweepAiding::Truth],
            aided_bw_hz: vec![0.7, 1.0],
            unaided_bw_hz: vec![42.0],
            oscillator: vec![Some(Oscillator::Tcxo), Some(Oscillator::Ocxo)],
            discriminator: vec![
                Some(Discriminator::NormalisedCoherent),
                Some(Discriminator::Atan2),
            ],
            clock: vec![Some(ClockAxis::Common), Some(ClockAxis::None)],
            jammer_q: vec![2.0],
            extrapolation: true,
        };
        let v = product(&a);
        assert_eq!(v.len(), 2 * 2 * 2 * 2 * 2 + 2 * 2);
        let unaided: Vec<&Combo> = v.iter().filter(|c| !c.aiding.aided()).collect();
        assert_eq!(unaided.len(), 4);
        assert!(
            unaided
                .iter()
                .all(|c| c.clock.is_none() && c.pll_bw_hz == 42.0)
        );
        for (i, x) in v.iter().enumerate() {
            assert!(!v[i + 1..].contains(x), "{x:?} twice");
        }
    }

    fn report_of(curves: Vec<(Combo, Vec<CurvePoint>)>) -> GridReport {
        let combinations = curves
            .into_iter()
            .enumerate()
            .map(|(i, (combo, curve))| {
                let (t, note) = threshold(&curve, Criterion::DeclaredLoss);
                ComboReport {
                    id: format!("c{i}"),
                    bandwidth_key: combo.bandwidth_key().into(),
                    command: combo_command(&combo, &settings()),
                    t_on_s: combo.t_on_s(),
                    combo,
                    resolved: BTreeMap::new(),
                    oscillator: "wiener-s11".into(),
                    discriminator: "normalised-coherent".into(),
                    declared_loss: Threshold {
                        js_db: t,
                        cn0_eff_dbhz: None,
                        note,
                    },
                    truth_slip: Threshold {
                        js_db: None,
                        cn0_eff_dbhz: None,
                        note: String::new(),
                    },
                    oracle: OracleFigures {
                        rule_js_db: Some(50.8),
                        rule_cn0_eff_dbhz: None,
                        mc_js_db: None,
                        mc_source: None,
                        paper_js_db: Some([50.0, 52.0]),
                    },
                    runs: curve.len() as u64,
                    curve,
                }
            })
            .collect();
        GridReport {
            base_scenario: BASE_SCENARIO.into(),
            settings: settings(),
            criteria: Criteria {
                rate_per_min: 1.0,
                declared_loss: String::new(),
                truth_slip: String::new(),
            },
            combinations,
            truth_slip_events: 0,
            notes: Vec::new(),
            command: "navbox js-sweep --aiding none,ins".into(),
            runs: 6,
            campaign: Value::Null,
            shard: None,
            records: Vec::new(),
            wall_s: 0.0,
        }
    }

    /// A made-up closed loop, in reverse order (the order runs finish in must not matter):
    /// first losses rising with J/S past a crossing of the combination's, shifted per seed,
    /// with exposures whose sum depends on the order it is taken in.
    pub(super) fn fake_runs(
        combos: &[Combo],
        jobs: &[Job],
    ) -> anyhow::Result<Vec<(Job, WindowStats)>> {
        Ok(jobs
            .iter()
            .rev()
            .map(|j| {
                let crossing = if combos[j.combo].aiding.aided() {
                    63.3
                } else {
                    47.7
                };
                let losses = (j.js_db - crossing + 0.7 * j.seed as f64).clamp(0.0, 8.0) as u64;
                let w = WindowStats {
                    channels: 8,
                    first_losses: losses,
                    exposure_min: (8 - losses) as f64 * 0.5 + losses as f64 * 0.1 / j.seed as f64,
                    samples: 800,
                    tracking_samples: 800 - 90 * losses,
                    losses,
                    first_loss_phase_lock: losses,
                    ..Default::default()
                };
                (*j, w)
            })
            .collect())
    }

    /// An adaptive sweep (later points chosen from all seeds' results) in two shards of
    /// its combinations: the merge replays the plan on the records and gives the unsharded
    /// report's JSON; without a shard it names it.
    #[test]
    fn adaptive_shards_merged_are_the_unsharded_sweep() {
        let mut s = settings();
        s.seeds = 3;
        s.plan = JsPlan::Adaptive {
            step_db: 2.0,
            fine_db: 1.0,
        };
        let c = |aiding, pll_bw_hz| Combo {
            aiding,
            pll_bw_hz,
            oscillator: None,
            discriminator: None,
            clock: None,
            jammer_q: 2.0,
            extrapolation: true,
        };
        let combos = [
            c(SweepAiding::None, 42.0),
            c(SweepAiding::Ins, 1.0),
            c(SweepAiding::Truth, 0.7),
        ];
        let whole = grid_of(&combos, &s, "navbox js-sweep", None, &mut fake_runs).unwrap();
        for r in &whole.combinations {
            assert!(
                r.declared_loss.js_db.is_some(),
                "{}: {:?}",
                r.id,
                r.declared_loss
            );
            // The fine points around the crossing were added.
            assert!(r.curve.iter().any(|p| p.js_db % 2.0 != 0.0), "{}", r.id);
        }
        let files: Vec<crate::mc::ShardFile> = (0..2)
            .map(|index| {
                let sh = Shard { index, count: 2 };
                let r = grid_of(&combos, &s, "navbox js-sweep", Some(sh), &mut fake_runs).unwrap();
                crate::mc::ShardFile {
                    name: format!("shard-{index}"),
                    json: serde_json::to_value(&r).unwrap(),
                    shard: r.shard,
                }
            })
            .collect();
        // Shard 1 has the second combination, with every round of it.
        let owned: Vec<&Value> = files[1].json["records"]
            .as_array()
            .unwrap()
            .iter()
            .collect();
        assert!(owned.iter().all(|r| r["combo"] == 1));
        assert_eq!(owned.len() as u64, whole.combinations[1].runs);
        let merged = merge(&files).unwrap();
        assert_eq!(
            serde_json::to_string_pretty(&merged).unwrap(),
            serde_json::to_string_pretty(&whole).unwrap()
        );
        let err = merge(&files[..1]).unwrap_err().to_string();
        assert!(
            err.contains("[\"1/2\"]") && err.contains("ins-1hz"),
            "{err}"
        );
    }

    /// The plot and the table render (SVG, no font files needed): one curve per
    /// combination with its threshold, a table row per combination with its command; the
    /// report round-trips through its JSON.
    #[test]
    fn the_plot_and_the_table_render_every_combination() {
        let c = |aiding, bw| Combo {
            aiding,
            pll_bw_hz: bw,
            oscillator: None,
            discriminator: None,
            clock: None,
            jammer_q: 2.0,
            extrapolation: true,
        };
        let r = report_of(vec![
            (
                c(SweepAiding::None, 42.0),
                vec![point(40.0, 0.0), point(44.0, 0.1), point(48.0, 10.0)],
            ),
            (
                c(SweepAiding::Ins, 1.0),
                vec![point(56.0, 0.0), point(60.0, 0.1), point(64.0, 10.0)],
            ),
        ]);
        let svg = plot_svg(&r, &|_| true, "").unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..200]);
        assert!(svg.contains("threshold 46.0 dB") && svg.contains("threshold 62.0 dB"));
        let md = markdown(&r);
        assert!(md.contains("**46.0**") && md.contains("**62.0**"), "{md}");
        assert!(
            md.contains("`navbox js-sweep --aiding ins --pll-bw-hz 1"),
            "{md}"
        );
        let mut back: GridReport =
            serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        // The threads are not written (how it ran, not what it measured).
        assert_eq!(back.settings.threads, 0);
        back.settings.threads = r.settings.threads;
        assert_eq!(back, r);
        // A report of before the records (with its wall time and threads) still reads.
        let mut old = serde_json::to_value(&r).unwrap();
        let o = old.as_object_mut().unwrap();
        o.remove("campaign");
        o.remove("records");
        o.insert("wall_s".into(), serde_json::json!(12.5));
        old["settings"]["threads"] = serde_json::json!(2);
        let old: GridReport = serde_json::from_value(old).unwrap();
        assert_eq!((old.wall_s, old.settings.threads), (12.5, 2));
        assert!(old.records.is_empty());
    }
}
