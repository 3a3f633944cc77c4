//! `[gnss]`: the receiver's configuration (one section per part: the signal environment,
//! the jammers, the measurement-level model, the tracking loops).

use crate::receiver::measurement::MeasurementModelConfig;
use crate::sim::environment::SignalsConfig;
use crate::sim::jamming::{JammerConfig, Jamming};
use crate::tracking::bank::TrackingConfig;
use nalgebra::Vector3;
use navbox_common::config::ConfigError;
use navbox_trajectory::TruthSample;
use serde::{Deserialize, Serialize};

/// Receiver model selection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GnssMode {
    /// Correlator-level tracking loops (`gnss.tracking`) on the broadcast constellation,
    /// aided by the nav computer, solved by the single-point solver; writes RINEX and NMEA.
    /// The default: the closed loop the system is named for.
    #[default]
    Tracking,
    /// Truth + Gaussian noise with the configured covariance.
    PvtNoise,
    /// PVTs from a file (`replay.gnss_file`), no receiver model.
    Replay,
    /// Measurement level: observables of the broadcast constellation (`sim`) with noise
    /// from the loop formulas instead of loops, solved by the single-point solver with RAIM
    /// (`gnss::spp`); writes RINEX and NMEA.
    Spp,
    /// A RINEX observation file (`replay.rinex_obs`) with its navigation file
    /// (`replay.rinex_nav`) solved epoch by epoch by the single-point solver
    /// (the `replay::rinex_replay` module): PVTs and observables in scenario time.
    Rinex,
}

/// `[[gnss.few_satellites]]`: from `start_s` to `end_s` only the `keep` satellites of
/// highest elevation reach the solver (`spp` and `rinex`): below 4 there is no fix, and the
/// observables carry the satellites that remain (for a measurement-level filter).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FewSatellites {
    pub start_s: f64,
    pub end_s: f64,
    pub keep: usize,
}

/// `[gnss]` section of a scenario.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GnssConfig {
    #[serde(default)]
    pub mode: GnssMode,
    /// PVT output rate, Hz. The period must be a whole number of milliseconds.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// Delay from measurement epoch to publication of the PVT, s (receiver processing
    /// latency). It is also the lockstep look-ahead of the nav computer over the receiver.
    #[serde(default = "default_output_delay_s")]
    pub output_delay_s: f64,
    /// 1-sigma position noise per local axis (north, east, down), m.
    #[serde(default = "default_pos_sigma")]
    pub pos_sigma_ned_m: [f64; 3],
    /// 1-sigma velocity noise per local axis (north, east, down), m/s.
    #[serde(default = "default_vel_sigma")]
    pub vel_sigma_ned_mps: [f64; 3],
    /// Correlation time of the position noise (first-order Gauss-Markov), s; 0 = white.
    #[serde(default)]
    pub pos_corr_time_s: f64,
    /// Number of satellites reported as used (the model has no satellites; for outputs only).
    #[serde(default = "default_sats")]
    pub sats_used: u16,
    /// True GNSS antenna position relative to the IMU, body axes, m (the PVT is of the
    /// antenna).
    #[serde(default)]
    pub antenna_lever_arm_body_m: [f64; 3],
    /// GNSS outages `[[start_s, end_s], ...]`: epochs in `[start, end)` have no fix.
    #[serde(default)]
    pub outages_s: Vec<[f64; 2]>,
    /// Repeat the outages with this period, s: an epoch is in an outage when
    /// `t mod outages_repeat_s` is (absent: once). Every outage must lie in
    /// `[0, outages_repeat_s]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outages_repeat_s: Option<f64>,
    /// Injected faults (integrity tests): errors added to the PVT, not to its covariance.
    #[serde(default)]
    pub faults: Vec<GnssFault>,
    /// Windows with few satellites (`spp`, `rinex`), see [`FewSatellites`].
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub few_satellites: Vec<FewSatellites>,
    /// The satellites, signals, antenna, atmosphere and oscillator (`spp` and `tracking`).
    #[serde(default)]
    pub signals: SignalsConfig,
    /// Jammers (`[[gnss.jammers]]`): J/S versus time, broadband or per satellite.
    #[serde(default)]
    pub jammers: Vec<JammerConfig>,
    /// `mode = "spp"`: the measurement-level model's loop parameters.
    #[serde(default)]
    pub measurement: MeasurementModelConfig,
    /// `mode = "tracking"`: the tracking loops.
    #[serde(default)]
    pub tracking: TrackingConfig,
    /// Serve the NMEA stream (the lines of `nmea.log`) on `127.0.0.1:<port>` while running;
    /// 0 = an ephemeral port (logged and in the process report); absent = no server.
    #[serde(default)]
    pub nmea_tcp_port: Option<u16>,
}

/// A fault added to the PVT for epochs in `[start_s, end_s)`: a step in position and
/// velocity, plus a position ramp (a consistent spoofer also moves the velocity by the ramp
/// rate, which is added to the velocity). Local NED axes at the antenna.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GnssFault {
    pub start_s: f64,
    pub end_s: f64,
    #[serde(default)]
    pub pos_step_ned_m: [f64; 3],
    #[serde(default)]
    pub vel_step_ned_mps: [f64; 3],
    #[serde(default)]
    pub pos_ramp_ned_mps: [f64; 3],
}

fn default_rate_hz() -> f64 {
    10.0
}
fn default_output_delay_s() -> f64 {
    0.02
}
/// Default noise: the paper's Table 2 "GNSS receiver alone (high dynamics)" row, 0.7 m and
/// 0.8 m/s at +-2 sigma, read as a 3-D figure: per-axis sigma = 0.7/(2 sqrt 3) = 0.20 m and
/// 0.8/(2 sqrt 3) = 0.23 m/s.
fn default_pos_sigma() -> [f64; 3] {
    [0.20, 0.20, 0.20]
}
fn default_vel_sigma() -> [f64; 3] {
    [0.23, 0.23, 0.23]
}
fn default_sats() -> u16 {
    8
}

impl Default for GnssConfig {
    fn default() -> Self {
        GnssConfig {
            mode: GnssMode::default(),
            rate_hz: default_rate_hz(),
            output_delay_s: default_output_delay_s(),
            pos_sigma_ned_m: default_pos_sigma(),
            vel_sigma_ned_mps: default_vel_sigma(),
            pos_corr_time_s: 0.0,
            sats_used: default_sats(),
            antenna_lever_arm_body_m: [0.0; 3],
            outages_s: Vec::new(),
            outages_repeat_s: None,
            faults: Vec::new(),
            few_satellites: Vec::new(),
            signals: SignalsConfig::default(),
            jammers: Vec::new(),
            measurement: MeasurementModelConfig::default(),
            tracking: TrackingConfig::default(),
            nmea_tcp_port: None,
        }
    }
}

impl GnssConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |k: &str, p: String| Err(ConfigError::new("scenario", format!("gnss.{k}"), p));
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 100.0) {
            return err(
                "rate_hz",
                format!("must be in (0, 100], got {}", self.rate_hz),
            );
        }
        let period_ms = 1000.0 / self.rate_hz;
        if (period_ms - period_ms.round()).abs() > 1e-9 {
            return err(
                "rate_hz",
                format!("period {period_ms} ms is not a whole number of milliseconds"),
            );
        }
        if !(self.output_delay_s.is_finite() && (0.0..=1.0).contains(&self.output_delay_s)) {
            return err(
                "output_delay_s",
                format!("must be in [0, 1] s, got {}", self.output_delay_s),
            );
        }
        for (k, v) in [
            ("pos_sigma_ned_m", self.pos_sigma_ned_m),
            ("vel_sigma_ned_mps", self.vel_sigma_ned_mps),
        ] {
            if v.iter().any(|x| !x.is_finite() || *x < 0.0) {
                return err(k, format!("each sigma must be finite and >= 0, got {v:?}"));
            }
        }
        if self
            .antenna_lever_arm_body_m
            .iter()
            .any(|v| !v.is_finite() || v.abs() > 100.0)
        {
            return err(
                "antenna_lever_arm_body_m",
                "each component must be finite and within 100 m".into(),
            );
        }
        if !self.faults.is_empty() && self.mode != GnssMode::PvtNoise {
            return err(
                "faults",
                format!(
                    "faults are injected by the pvt-noise model only; set gnss.mode = \"pvt-noise\" (mode is \"{}\")",
                    match self.mode {
                        GnssMode::PvtNoise => "pvt-noise",
                        GnssMode::Replay => "replay",
                        GnssMode::Spp => "spp",
                        GnssMode::Tracking => "tracking",
                        GnssMode::Rinex => "rinex",
                    }
                ),
            );
        }
        for f in &self.faults {
            let vals = f
                .pos_step_ned_m
                .iter()
                .chain(&f.vel_step_ned_mps)
                .chain(&f.pos_ramp_ned_mps);
            if !(f.start_s.is_finite() && f.end_s.is_finite() && f.end_s > f.start_s)
                || vals.clone().any(|v| !v.is_finite())
            {
                return err(
                    "faults",
                    format!("each fault needs finite values and start_s < end_s, got {f:?}"),
                );
            }
        }
        for w in &self.few_satellites {
            if !(w.start_s.is_finite()
                && w.end_s.is_finite()
                && w.start_s >= 0.0
                && w.end_s > w.start_s)
            {
                return err(
                    "few_satellites",
                    format!("each window needs finite 0 <= start_s < end_s, got {w:?}"),
                );
            }
            if !matches!(self.mode, GnssMode::Spp | GnssMode::Rinex) {
                return err(
                    "few_satellites",
                    "windows with few satellites need gnss.mode = \"spp\" or \"rinex\"".into(),
                );
            }
        }
        for o in &self.outages_s {
            if !(o[0].is_finite() && o[1].is_finite() && o[0] >= 0.0 && o[1] > o[0]) {
                return err(
                    "outages_s",
                    format!("each outage is [start_s, end_s] with 0 <= start < end, got {o:?}"),
                );
            }
        }
        if let Some(r) = self.outages_repeat_s {
            let last = self.outages_s.iter().map(|o| o[1]).fold(0.0, f64::max);
            if !(r.is_finite() && r > 0.0 && last <= r) {
                return err(
                    "outages_repeat_s",
                    format!(
                        "must be finite and > 0 with every outage inside [0, outages_repeat_s], \
                         got {r} (outages end at {last} s)"
                    ),
                );
            }
        }
        self.signals.validate("gnss.signals")?;
        self.measurement.validate("gnss.measurement")?;
        self.tracking.validate("gnss.tracking")?;
        self.jamming()?;
        if !(self.pos_corr_time_s.is_finite() && self.pos_corr_time_s >= 0.0) {
            return err(
                "pos_corr_time_s",
                format!("must be >= 0, got {}", self.pos_corr_time_s),
            );
        }
        Ok(())
    }

    /// The jammers, resolved.
    pub fn jamming(&self) -> Result<Jamming, ConfigError> {
        Jamming::new(&self.jammers, "gnss.jammers")
    }

    /// Is epoch `t_ns` inside a configured outage?
    pub fn in_outage(&self, t_ns: u64) -> bool {
        let t = t_ns as f64 * 1e-9;
        let t = match self.outages_repeat_s {
            Some(p) => t.rem_euclid(p),
            None => t,
        };
        self.outages_s.iter().any(|o| t >= o[0] && t < o[1])
    }

    /// Truth at the antenna: the IMU truth moved by the lever arm
    /// (`r + C l`, `v + C (w_eb x l)`).
    pub fn antenna_truth(&self, imu: &TruthSample) -> TruthSample {
        let l = Vector3::from(self.antenna_lever_arm_body_m);
        if l == Vector3::zeros() {
            return *imu;
        }
        let c = imu.q_body_to_ecef;
        let w_eb = imu.omega_ib_body_radps - c.inverse() * navbox_common::earth::omega_ie_ecef();
        let mut t = *imu;
        t.pos_ecef_m = imu.pos_ecef_m + c * l;
        t.vel_ecef_mps = imu.vel_ecef_mps + c * w_eb.cross(&l);
        t
    }

    /// The number of satellites kept at epoch `t_ns` (None: all).
    pub fn satellites_kept(&self, t_ns: u64) -> Option<usize> {
        let t = t_ns as f64 * 1e-9;
        self.few_satellites
            .iter()
            .find(|w| t >= w.start_s && t < w.end_s)
            .map(|w| w.keep)
    }

    /// PVT period, ns.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}
