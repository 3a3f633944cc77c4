//! Where IMU samples come from: the simulator (trajectory truth through the paper's error
//! model) or a replay file. Pure Rust, no transport: tests and Monte Carlo drive it directly.

use crate::imu_model::{ImuErrorModel, ImuErrorState, ImuModelConfig};
use crate::replay::{ImuFileFormat, ReplayData, Representation, read_replay_as};
use navbox_common::service::ServiceError;
use navbox_common::time::{ScenarioTime, s_to_ns};
use navbox_protocol::{ImuSample, imu_flags};
use navbox_trajectory::{Trajectory, TrajectoryConfig, true_increments};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// What the front-end needs to produce samples.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceConfig {
    pub trajectory: TrajectoryConfig,
    pub imu: ImuModelConfig,
    /// Replay this CSV file instead of simulating.
    pub replay_imu_csv: Option<PathBuf>,
    /// How to read it (units, axes, time offset).
    #[serde(default)]
    pub replay_imu_format: ImuFileFormat,
}

enum Kind {
    Simulated {
        traj: Box<dyn Trajectory>,
        model: Box<ImuErrorModel>,
        dt_ns: u64,
        n: u64,
    },
    Replay {
        data: ReplayData,
        /// The samples valid in the run (`t <= duration_s`): the first this many; the
        /// rest are not published.
        in_run: usize,
    },
}

/// A stream of IMU samples (headers carry only the time of validity; the publisher fills
/// the rest).
pub struct ImuSource {
    kind: Kind,
    k: u64,
    last: bool,
    interval_ns: u64,
    /// Replay: the file line of the sample just returned.
    line: Option<u64>,
}

impl ImuSource {
    /// The source of a run of `duration_s` with scenario seed `seed`.
    pub fn new(cfg: &SourceConfig, duration_s: f64, seed: u64) -> Result<Self, ServiceError> {
        let params = cfg.imu.params()?;
        let dt_ns = (1e9 / cfg.imu.rate_hz).round() as u64;
        let kind = match &cfg.replay_imu_csv {
            None => {
                let traj = navbox_trajectory::build(&cfg.trajectory)?;
                let n = (duration_s * cfg.imu.rate_hz + 1e-6).floor() as u64;
                Kind::Simulated {
                    traj,
                    model: Box::new(ImuErrorModel::new(&params, seed)),
                    dt_ns,
                    n,
                }
            }
            Some(path) => {
                let data = read_replay_as(path, &cfg.replay_imu_format)
                    .map_err(|e| ServiceError::Input(e.to_string()))?;
                let interval_ns = s_to_ns(data.nominal_dt_s);
                let end_ns = s_to_ns(duration_s);
                let in_run = data.samples.partition_point(|r| s_to_ns(r.t_s) <= end_ns);
                return Ok(ImuSource {
                    kind: Kind::Replay { data, in_run },
                    k: 0,
                    last: false,
                    interval_ns,
                    line: None,
                });
            }
        };
        Ok(ImuSource {
            kind,
            k: 0,
            last: false,
            interval_ns: dt_ns,
            line: None,
        })
    }

    /// Nominal sample interval, ns.
    pub fn nominal_interval_ns(&self) -> u64 {
        self.interval_ns
    }

    /// Time of validity of the next sample, or `None` at the end.
    pub fn peek_time(&self) -> Option<ScenarioTime> {
        match &self.kind {
            Kind::Simulated { dt_ns, n, .. } => {
                (self.k < *n).then(|| ScenarioTime::from_ns((self.k + 1) * *dt_ns))
            }
            Kind::Replay { data, in_run } => data.samples[..*in_run]
                .get(self.k as usize)
                .map(|r| ScenarioTime::from_ns(s_to_ns(r.t_s))),
        }
    }

    /// The next sample, or `None` at the end.
    pub fn next_sample(&mut self) -> Option<ImuSample> {
        let mut s = ImuSample::default();
        match &mut self.kind {
            Kind::Simulated {
                traj,
                model,
                dt_ns,
                n,
            } => {
                if self.k >= *n {
                    return None;
                }
                self.k += 1;
                let t1 = self.k * *dt_ns;
                let t0 = t1 - *dt_ns;
                let (dth, dv) = true_increments(traj.as_ref(), t0 as f64 * 1e-9, t1 as f64 * 1e-9);
                let (dth, dv) = model.apply(dth, dv, *dt_ns as f64 * 1e-9);
                s.header.t_valid_ns = t1;
                s.delta_angle_body_rad = dth.into();
                s.delta_velocity_body_mps = dv.into();
                s.interval_ns = *dt_ns;
                s.flags = imu_flags::SIMULATED;
                self.last = self.k == *n;
            }
            Kind::Replay { data, in_run } => {
                let i = self.k as usize;
                let r = data.samples[..*in_run].get(i)?;
                self.k += 1;
                s.header.t_valid_ns = s_to_ns(r.t_s);
                s.delta_angle_body_rad = r.delta_angle_body_rad.into();
                s.delta_velocity_body_mps = r.delta_velocity_body_mps.into();
                s.interval_ns = s_to_ns(r.dt_s);
                let from_rates = data.representation == Representation::Rate;
                s.flags = imu_flags::REPLAY | if from_rates { imu_flags::FROM_RATES } else { 0 };
                self.last = self.k as usize == *in_run;
                self.line = Some(r.line);
            }
        }
        Some(s)
    }

    /// Replay: the line of the file the sample just returned came from.
    pub fn last_line(&self) -> Option<u64> {
        self.line
    }

    /// Was the sample just returned the last one?
    pub fn is_last(&self) -> bool {
        self.last
    }

    /// The simulator's true sensor errors now (for evaluation), if simulated.
    pub fn error_state(&self) -> Option<ImuErrorState> {
        match &self.kind {
            Kind::Simulated { model, .. } => Some(model.current()),
            Kind::Replay { .. } => None,
        }
    }

    /// What the replay parser refused and the gaps it found (`None` when simulating).
    pub fn replay_counts(&self) -> Option<ReplayCounts> {
        match &self.kind {
            Kind::Simulated { .. } => None,
            Kind::Replay { data, in_run } => Some(ReplayCounts {
                non_finite: data.rejected.non_finite,
                duplicate_time: data.rejected.duplicate_time,
                time_backwards: data.rejected.time_backwards,
                gaps: data.gaps.len() as u64,
                after_end: (data.samples.len() - in_run) as u64,
                median_rate_hz: 1.0 / data.nominal_dt_s,
                mean_rate_hz: mean_rate_hz(data),
            }),
        }
    }
}

/// Rows of an IMU replay file refused by the parser, by reason, and the gaps found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayCounts {
    pub non_finite: u64,
    pub duplicate_time: u64,
    pub time_backwards: u64,
    /// Intervals above 1.5 times the file's median interval.
    pub gaps: u64,
    /// Samples valid after the run's end (`duration_s`): not published.
    #[serde(default)]
    pub after_end: u64,
    /// The file's rate from its median interval, Hz (the nominal rate of the sensor).
    #[serde(default)]
    pub median_rate_hz: f64,
    /// Samples per second over the file (gaps included), Hz.
    #[serde(default)]
    pub mean_rate_hz: f64,
}

/// Samples per second of a replay file over its whole span (0 with fewer than 2 samples).
pub fn mean_rate_hz(data: &ReplayData) -> f64 {
    match (data.samples.first(), data.samples.last()) {
        (Some(a), Some(b)) if b.t_s > a.t_s => (data.samples.len() - 1) as f64 / (b.t_s - a.t_s),
        _ => 0.0,
    }
}
