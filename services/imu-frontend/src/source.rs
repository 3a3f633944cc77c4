//! Where IMU samples come from: the simulator (trajectory truth through the paper's error
//! model) or a replay file. Pure Rust, no transport: tests and Monte Carlo drive it directly.

use crate::imu_model::{ImuErrorModel, ImuErrorState, ImuModelConfig};
use crate::replay::{ReplayData, Representation, read_replay};
use navbox_common::service::{RunConfig, ServiceError};
use navbox_common::time::s_to_ns;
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
    },
}

/// A stream of IMU samples (headers carry only the time of validity; the publisher fills
/// the rest).
pub struct ImuSource {
    kind: Kind,
    k: u64,
    last: bool,
    interval_ns: u64,
}

impl ImuSource {
    pub fn new(cfg: &SourceConfig, run: &RunConfig) -> Result<Self, ServiceError> {
        let params = cfg.imu.params()?;
        let dt_ns = (1e9 / cfg.imu.rate_hz).round() as u64;
        let kind = match &cfg.replay_imu_csv {
            None => {
                let traj = navbox_trajectory::build(&cfg.trajectory)?;
                let n = (run.duration_s * cfg.imu.rate_hz).round() as u64;
                Kind::Simulated {
                    traj,
                    model: Box::new(ImuErrorModel::new(&params, run.seed)),
                    dt_ns,
                    n,
                }
            }
            Some(path) => {
                let data = read_replay(path).map_err(|e| ServiceError::Other(e.to_string()))?;
                let interval_ns = s_to_ns(data.nominal_dt_s);
                return Ok(ImuSource {
                    kind: Kind::Replay { data },
                    k: 0,
                    last: false,
                    interval_ns,
                });
            }
        };
        Ok(ImuSource {
            kind,
            k: 0,
            last: false,
            interval_ns: dt_ns,
        })
    }

    /// Nominal sample interval, ns.
    pub fn nominal_interval_ns(&self) -> u64 {
        self.interval_ns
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
            Kind::Replay { data } => {
                let i = self.k as usize;
                let r = data.samples.get(i)?;
                self.k += 1;
                s.header.t_valid_ns = s_to_ns(r.t_s);
                s.delta_angle_body_rad = r.delta_angle_body_rad.into();
                s.delta_velocity_body_mps = r.delta_velocity_body_mps.into();
                s.interval_ns = s_to_ns(r.dt_s);
                let from_rates = data.representation == Representation::Rate;
                s.flags = imu_flags::REPLAY | if from_rates { imu_flags::FROM_RATES } else { 0 };
                self.last = self.k as usize == data.samples.len();
            }
        }
        Some(s)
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

    /// Source counters for the report (replay rejections by reason).
    pub fn counters(&self) -> Vec<(String, u64)> {
        match &self.kind {
            Kind::Simulated { .. } => vec![],
            Kind::Replay { data } => vec![
                ("replay_non_finite".into(), data.rejected.non_finite),
                ("replay_duplicate_time".into(), data.rejected.duplicate_time),
                ("replay_time_backwards".into(), data.rejected.time_backwards),
                ("replay_gaps".into(), data.gaps.len() as u64),
            ],
        }
    }
}

/// Put the simulator's true sensor errors at the start and the end of the run into a report
/// (`true_<quantity>_<axis>_<unit>_{initial,final}`), for the evaluation of the estimates.
pub fn report_true_errors(
    extra: &mut std::collections::BTreeMap<String, f64>,
    initial: &ImuErrorState,
    last: &ImuErrorState,
) {
    for (when, st) in [("initial", initial), ("final", last)] {
        for (i, ax) in ["x", "y", "z"].iter().enumerate() {
            extra.insert(
                format!("true_gyro_bias_{ax}_radps_{when}"),
                st.gyro_bias_radps[i],
            );
            extra.insert(
                format!("true_accel_bias_{ax}_mps2_{when}"),
                st.accel_bias_mps2[i],
            );
        }
    }
}

/// Read back what [`report_true_errors`] wrote: (gyro bias, accel bias) at `when`.
pub fn true_biases(
    extra: &std::collections::BTreeMap<String, f64>,
    when: &str,
) -> Option<([f64; 3], [f64; 3])> {
    let mut g = [0.0; 3];
    let mut a = [0.0; 3];
    for (i, ax) in ["x", "y", "z"].iter().enumerate() {
        g[i] = *extra.get(&format!("true_gyro_bias_{ax}_radps_{when}"))?;
        a[i] = *extra.get(&format!("true_accel_bias_{ax}_mps2_{when}"))?;
    }
    Some((g, a))
}
