//! The tracking channel's configuration: typed, unit-suffixed, defaulted, validated once.
//! Not wired into the scenario yet (a later step of issue 9).

use super::acquisition::SearchConfig;
use super::discriminators::{DllDiscriminator, PllDiscriminator};
use super::lock_detector::{Cn0EstimatorKind, PhaseLockIndicator};
use super::loop_filter::LoopOrder;
use crate::sim::signals::Signal;
use navbox_common::config::ConfigError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One channel's settings. Defaults: the paper's receiver (1 ms, 3rd-order PLL 42 Hz
/// unaided / 1 Hz aided, DLL 0.1 Hz carrier-aided, coherent discriminators on pilots).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChannelConfig {
    /// Coherent integration (one correlation interval), s.
    pub integration_s: f64,
    /// Carrier loop.
    pub pll: PllConfig,
    /// Code loop.
    pub dll: DllConfig,
    /// Lock detection, C/N0 estimation, symbol sync.
    pub lock: LockConfig,
    /// Acquisition and reacquisition search.
    pub search: SearchConfig,
}

/// Carrier loop settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PllConfig {
    /// PLL order (2 or 3; Kaplan table 5.6). The FLL assist is one order lower.
    pub order: LoopOrder,
    /// PLL noise bandwidth during pull-in, Hz.
    pub pull_in_bw_hz: f64,
    /// FLL-assist noise bandwidth during pull-in, Hz (0 = no FLL).
    pub fll_pull_in_bw_hz: f64,
    /// PLL noise bandwidth tracking unaided, Hz (the paper's 42).
    pub unaided_bw_hz: f64,
    /// PLL noise bandwidth tracking aided with a valid receiver-clock drift in the aiding, Hz.
    pub aided_bw_hz: f64,
    /// PLL noise bandwidth tracking aided without a valid clock drift, Hz: the loop then
    /// tracks the oscillator itself (S = 11 rad^2/s^3: ~2.85 Hz is optimal, tracking oracle
    /// trap 1).
    pub aided_without_clock_bw_hz: f64,
    /// Interpret the bandwidths as the discrete loop's effective noise bandwidth and design
    /// for it ([`super::loop_filter::design_bandwidth_hz`]); `false`: Kaplan's design values
    /// as the paper and gnss-sdr use them (42 Hz designed = 45.5 Hz effective at 1 ms).
    pub correct_discrete_bandwidth: bool,
    /// Discriminator on pilots after overlay sync.
    pub discriminator_pilot: PllDiscriminator,
    /// Discriminator on data signals.
    pub discriminator_data: PllDiscriminator,
    /// Per-signal choice overriding the two above, e.g. `{ glo-l3oc = "atan2" }` (a data
    /// signal given a pilot-only discriminator falls back to Costas, which follows the bits).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub discriminator_by_signal: BTreeMap<Signal, PllDiscriminator>,
    /// Aiding must be valid this long (tracking unaided) before the loop narrows, s. The
    /// aided loop starts from the mean over it of NCO-minus-feed-forward Doppler as its
    /// residual frequency (noise `sqrt(2) sigma_phase / W`: 0.017 Hz for the 42 Hz loop at
    /// 45 dB-Hz over 0.5 s, a 1.5 deg peak at 1 Hz; the instantaneous frequency state is
    /// ~0.1 Hz noisy) and from a zero residual rate: the 42 Hz loop's rate state carries Hz/s
    /// of noise plus its dynamic bias `a3 omega0^2 theta_e`, and each 1 Hz/s of rate error
    /// left in a 1 Hz loop is a 0.30 cycle (108 deg) transient (trap 5).
    pub aiding_engage_s: f64,
    /// Time constant of the prompt-amplitude estimate feeding the normalised
    /// discriminators, unaided, s.
    pub amplitude_time_constant_unaided_s: f64,
    /// The same, aided, s (long: the aided regime runs at 5..10 dB-Hz). Both are the
    /// unjammed time constants of the [`super::signal_meter::SignalMeter`]: under a jammer
    /// raising the noise floor by `r` they lengthen by `sqrt(r)`.
    pub amplitude_time_constant_aided_s: f64,
    /// Time constant of the noise correlator's calibration of the noise floor (the front
    /// end's gain gives its shape at once), s.
    pub noise_floor_time_constant_s: f64,
}

/// Code loop settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DllConfig {
    /// DLL order (1 or 2).
    pub order: LoopOrder,
    /// Early-late spacing D, chips, in (0, 1].
    pub spacing_chips: f64,
    /// DLL noise bandwidth during pull-in, Hz.
    pub pull_in_bw_hz: f64,
    /// DLL noise bandwidth tracking unaided, Hz.
    pub unaided_bw_hz: f64,
    /// DLL noise bandwidth tracking aided, Hz.
    pub aided_bw_hz: f64,
    /// DLL noise bandwidth for the first `settle_s` of tracking after a pull-in, Hz: the
    /// pull-in ends with the code within `lock.pull_in_code_settled_chips` (0.1 chip, 3 m on
    /// L3OC), which a 0.1 Hz loop works off with a 5 s time constant, under the PVT's feet;
    /// at 1 Hz it is gone in about 2 s (a receiver's usual bandwidth step-down).
    pub settle_bw_hz: f64,
    /// How long the DLL runs at `settle_bw_hz` after a pull-in, s (0: no step-down).
    pub settle_s: f64,
    /// Discriminator on pilots once the overlay is synchronised (data signals always use
    /// the noncoherent EMLP).
    pub discriminator_pilot: DllDiscriminator,
}

/// Lock-detection settings of one mode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LockModeConfig {
    /// Window of the phase-lock indicator, the C/N0 estimator and the code-lock detector, s.
    pub window_s: f64,
    /// The phase-lock indicator tested.
    pub phase_lock_indicator: PhaseLockIndicator,
    /// The indicator below which a window fails.
    pub phase_lock_threshold: f64,
    /// C/N0 estimate below which a window fails, dB-Hz.
    pub cn0_min_dbhz: f64,
    /// Net failed windows of one detector beyond which lock is lost.
    pub max_fails: u32,
}

/// Lock detection, C/N0 estimation and symbol sync.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LockConfig {
    /// Pull-in: the phase-lock indicator (1 ms blocks) must pass `pull_in_lock_windows`
    /// consecutive windows; the C/N0 and code-lock tests are not applied.
    pub pull_in: LockModeConfig,
    /// Tracking unaided (20 ms windows: the 42 Hz loop's fast jitter).
    pub unaided: LockModeConfig,
    /// Tracking aided (1 s windows: the aided regime runs at 5..10 dB-Hz).
    pub aided: LockModeConfig,
    /// Consecutive passed pull-in windows to end the frequency pull.
    pub pull_in_lock_windows: u32,
    /// Mean |DLL error| over a pull-in window below which the code counts as settled, chips.
    pub pull_in_code_settled_chips: f64,
    /// Pull-in (frequency pull + symbol sync) longer than this loses lock, s.
    pub pull_in_timeout_s: f64,
    /// C/N0 estimator on pilots (after overlay sync).
    pub cn0_estimator_pilot: Cn0EstimatorKind,
    /// C/N0 estimator on data signals and during pull-in.
    pub cn0_estimator_data: Cn0EstimatorKind,
    /// False-alarm probability per window of the code-lock significance test.
    pub code_lock_false_alarm: f64,
    /// Code periods summed per bin in one overlay-sync attempt.
    pub overlay_periods_per_bin: u32,
    /// Bit-sync histogram length, s.
    pub bit_sync_s: f64,
}

impl Default for ChannelConfig {
    fn default() -> Self {
        ChannelConfig {
            integration_s: 1e-3,
            pll: PllConfig::default(),
            dll: DllConfig::default(),
            lock: LockConfig::default(),
            search: SearchConfig::default(),
        }
    }
}

impl Default for PllConfig {
    fn default() -> Self {
        PllConfig {
            order: LoopOrder::Third,
            pull_in_bw_hz: 42.0,
            fll_pull_in_bw_hz: 10.0,
            unaided_bw_hz: 42.0,
            aided_bw_hz: 1.0,
            aided_without_clock_bw_hz: 3.0,
            correct_discrete_bandwidth: false,
            aiding_engage_s: 0.5,
            discriminator_pilot: PllDiscriminator::NormalisedCoherent,
            discriminator_data: PllDiscriminator::Costas,
            discriminator_by_signal: BTreeMap::new(),
            amplitude_time_constant_unaided_s: 0.1,
            amplitude_time_constant_aided_s: 1.0,
            noise_floor_time_constant_s: 1.0,
        }
    }
}

impl Default for DllConfig {
    fn default() -> Self {
        DllConfig {
            order: LoopOrder::Second,
            spacing_chips: 1.0,
            pull_in_bw_hz: 2.0,
            unaided_bw_hz: 0.1,
            aided_bw_hz: 0.1,
            settle_bw_hz: 1.0,
            settle_s: 2.0,
            discriminator_pilot: DllDiscriminator::Coherent,
        }
    }
}

impl Default for LockModeConfig {
    fn default() -> Self {
        LockModeConfig {
            window_s: 0.02,
            phase_lock_indicator: PhaseLockIndicator::Cos2Phi,
            phase_lock_threshold: 0.3,
            cn0_min_dbhz: 20.0,
            max_fails: 10,
        }
    }
}

impl Default for LockConfig {
    fn default() -> Self {
        LockConfig {
            pull_in: LockModeConfig {
                window_s: 0.02,
                phase_lock_indicator: PhaseLockIndicator::Cos2Phi,
                phase_lock_threshold: 0.5,
                cn0_min_dbhz: 0.0,
                max_fails: 0,
            },
            unaided: LockModeConfig::default(),
            aided: LockModeConfig {
                window_s: 1.0,
                phase_lock_indicator: PhaseLockIndicator::InPhase,
                phase_lock_threshold: 0.25,
                cn0_min_dbhz: 3.0,
                max_fails: 2,
            },
            pull_in_lock_windows: 5,
            pull_in_code_settled_chips: 0.1,
            pull_in_timeout_s: 3.0,
            cn0_estimator_pilot: Cn0EstimatorKind::Referenced,
            cn0_estimator_data: Cn0EstimatorKind::M2m4,
            code_lock_false_alarm: 1e-3,
            overlay_periods_per_bin: 10,
            bit_sync_s: 1.0,
        }
    }
}

fn check(ok: bool, key: &str, problem: &str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::key(format!("tracking.{key}"), problem))
    }
}

impl PllConfig {
    /// The discriminator a channel of `signal` (a pilot or not) uses once its symbols are
    /// handled: the per-signal choice, else the pilot's or the data signal's.
    pub fn discriminator_for(&self, signal: Signal, pilot: bool) -> PllDiscriminator {
        self.discriminator_by_signal
            .get(&signal)
            .copied()
            .unwrap_or(if pilot {
                self.discriminator_pilot
            } else {
                self.discriminator_data
            })
    }
}

impl ChannelConfig {
    /// Checks ranges once, naming the bad key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let t = self.integration_s;
        check(
            t > 0.0 && t <= 0.02,
            "integration_s",
            "must be in (0, 0.02] s",
        )?;
        let p = &self.pll;
        check(
            p.order != LoopOrder::First,
            "pll.order",
            "a PLL is 2nd or 3rd order",
        )?;
        for (k, v) in [
            ("pll.pull_in_bw_hz", p.pull_in_bw_hz),
            ("pll.unaided_bw_hz", p.unaided_bw_hz),
            ("pll.aided_bw_hz", p.aided_bw_hz),
            ("pll.aided_without_clock_bw_hz", p.aided_without_clock_bw_hz),
        ] {
            check(
                v > 0.0 && v * t <= 0.15,
                k,
                "must be > 0 with Bn T <= 0.15 (stability)",
            )?;
        }
        check(
            p.fll_pull_in_bw_hz >= 0.0 && p.fll_pull_in_bw_hz * t <= 0.05,
            "pll.fll_pull_in_bw_hz",
            "must be >= 0 with Bn T <= 0.05",
        )?;
        check(
            p.aiding_engage_s >= 0.0 && p.aiding_engage_s <= 10.0,
            "pll.aiding_engage_s",
            "must be in [0, 10] s",
        )?;
        for (k, v) in [
            (
                "pll.amplitude_time_constant_unaided_s",
                p.amplitude_time_constant_unaided_s,
            ),
            (
                "pll.amplitude_time_constant_aided_s",
                p.amplitude_time_constant_aided_s,
            ),
            (
                "pll.noise_floor_time_constant_s",
                p.noise_floor_time_constant_s,
            ),
        ] {
            check(
                v.is_finite() && v >= t && v <= 100.0,
                k,
                "must be in [integration_s, 100] s",
            )?;
        }
        let d = &self.dll;
        check(
            d.order != LoopOrder::Third,
            "dll.order",
            "a DLL is 1st or 2nd order",
        )?;
        check(
            d.spacing_chips > 0.0 && d.spacing_chips <= 1.0,
            "dll.spacing_chips",
            "must be in (0, 1] chip",
        )?;
        for (k, v) in [
            ("dll.pull_in_bw_hz", d.pull_in_bw_hz),
            ("dll.unaided_bw_hz", d.unaided_bw_hz),
            ("dll.aided_bw_hz", d.aided_bw_hz),
            ("dll.settle_bw_hz", d.settle_bw_hz),
        ] {
            check(v > 0.0 && v * t <= 0.05, k, "must be > 0 with Bn T <= 0.05")?;
        }
        check(
            d.settle_s.is_finite() && (0.0..=60.0).contains(&d.settle_s),
            "dll.settle_s",
            "must be in [0, 60] s",
        )?;
        let l = &self.lock;
        for (k, m) in [
            ("lock.pull_in", &l.pull_in),
            ("lock.unaided", &l.unaided),
            ("lock.aided", &l.aided),
        ] {
            check(
                m.window_s >= t && m.window_s <= 10.0,
                &format!("{k}.window_s"),
                "must be in [integration_s, 10] s",
            )?;
            check(
                m.phase_lock_threshold > -1.0 && m.phase_lock_threshold < 1.0,
                &format!("{k}.phase_lock_threshold"),
                "must be in (-1, 1)",
            )?;
            check(
                m.cn0_min_dbhz.is_finite() && (-20.0..=60.0).contains(&m.cn0_min_dbhz),
                &format!("{k}.cn0_min_dbhz"),
                "must be in [-20, 60] dB-Hz",
            )?;
        }
        check(
            l.pull_in_timeout_s.is_finite()
                && l.pull_in_timeout_s <= 600.0
                && l.pull_in_timeout_s > l.pull_in.window_s * f64::from(l.pull_in_lock_windows),
            "lock.pull_in_timeout_s",
            "must exceed pull_in_lock_windows pull-in windows, and be <= 600 s",
        )?;
        check(
            l.pull_in_code_settled_chips.is_finite()
                && l.pull_in_code_settled_chips > 0.0
                && l.pull_in_code_settled_chips <= 1.0,
            "lock.pull_in_code_settled_chips",
            "must be in (0, 1] chip",
        )?;
        check(
            l.code_lock_false_alarm > 0.0 && l.code_lock_false_alarm < 0.5,
            "lock.code_lock_false_alarm",
            "must be in (0, 0.5)",
        )?;
        check(
            l.overlay_periods_per_bin >= 1,
            "lock.overlay_periods_per_bin",
            "must be >= 1",
        )?;
        check(
            l.bit_sync_s.is_finite() && (0.1..=60.0).contains(&l.bit_sync_s),
            "lock.bit_sync_s",
            "must be in [0.1, 60] s",
        )?;
        let s = &self.search;
        check(
            s.coherent_s.is_finite() && s.coherent_s > 0.0 && s.coherent_s <= 0.1,
            "search.coherent_s",
            "must be in (0, 0.1] s",
        )?;
        check(
            s.noncoherent_sums >= 1,
            "search.noncoherent_sums",
            "must be >= 1",
        )?;
        check(
            s.false_alarm_per_cell > 0.0 && s.false_alarm_per_cell < 0.1,
            "search.false_alarm_per_cell",
            "must be in (0, 0.1)",
        )?;
        check(
            s.code_cell_chips > 0.0 && s.code_cell_chips <= 1.0,
            "search.code_cell_chips",
            "must be in (0, 1] chip",
        )?;
        check(
            s.doppler_bin_hz > 0.0 && s.doppler_bin_hz * t <= 0.5,
            "search.doppler_bin_hz",
            "must be > 0 and the residual (half a bin) inside the FLL's 1/(4T)",
        )?;
        check(
            s.parallel_code_cells >= 1,
            "search.parallel_code_cells",
            "must be >= 1",
        )?;
        for (k, v, hi) in [
            (
                "search.cold_doppler_halfwidth_hz",
                s.cold_doppler_halfwidth_hz,
                1e5,
            ),
            (
                "search.reacq_doppler_halfwidth_hz",
                s.reacq_doppler_halfwidth_hz,
                1e5,
            ),
            (
                "search.reacq_code_halfwidth_chips",
                s.reacq_code_halfwidth_chips,
                1e6,
            ),
            (
                "search.reacq_dynamics_accel_mps2",
                s.reacq_dynamics_accel_mps2,
                1e4,
            ),
            (
                "search.reacq_aided_velocity_error_mps",
                s.reacq_aided_velocity_error_mps,
                1e4,
            ),
            ("search.verify_s", s.verify_s, 10.0),
        ] {
            check(
                v.is_finite() && (0.0..=hi).contains(&v),
                k,
                &format!("must be in [0, {hi}]"),
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_documents_deserialise() {
        use navbox_common::config::{from_table, parse_toml};
        let load =
            |text: &str| from_table::<ChannelConfig>("test", parse_toml("test", text).unwrap());
        let c = ChannelConfig::default();
        c.validate().unwrap();
        assert_eq!(load("").unwrap(), c);
        // Partial documents take the defaults; unknown keys are refused, by path.
        let p = load("[pll]\naided_bw_hz = 0.7\ndiscriminator_pilot = \"atan2\"\n").unwrap();
        assert_eq!(p.pll.aided_bw_hz, 0.7);
        assert_eq!(p.pll.unaided_bw_hz, 42.0);
        assert_eq!(p.pll.discriminator_pilot, PllDiscriminator::Atan2);
        let q = load("[pll.discriminator_by_signal]\nglo-l3oc = \"atan2\"\n").unwrap();
        assert_eq!(
            q.pll.discriminator_for(Signal::GloL3Oc, true),
            PllDiscriminator::Atan2
        );
        assert_eq!(
            q.pll.discriminator_for(Signal::GpsL5Q, true),
            PllDiscriminator::NormalisedCoherent
        );
        assert_eq!(
            q.pll.discriminator_for(Signal::GpsL1Ca, false),
            PllDiscriminator::Costas
        );
        let e = load("[pll]\naided_bw = 0.7\n").unwrap_err();
        assert!(e.key.contains("pll"), "{e}");
        let mut bad = ChannelConfig::default();
        bad.dll.spacing_chips = 1.5;
        let e = bad.validate().unwrap_err();
        assert_eq!(e.key, "tracking.dll.spacing_chips");
    }
}
