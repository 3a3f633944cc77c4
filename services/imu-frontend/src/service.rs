//! The IMU front-end as a [`Service`]: one step per IMU sample, at its time of validity.
//!
//! It reads nothing; it publishes [`ImuSample`]s on `imu`. In lockstep the runner keeps it
//! at most half the nav computer's IMU queue ahead (flow control); in real time sample `k`
//! is published at its deadline `t0 + t_k` (a sample started more than 0.5 ms late is a
//! deadline miss).

use crate::replay::GapCounter;
use crate::source::{ImuSource, ReplayCounts, SourceConfig};
use navbox_common::service::{InputSpec, Outbox, Rejection, Service, ServiceError};
use navbox_common::time::ScenarioTime;
use navbox_protocol::{Msg, SourceId, TopicId, imu_flags};
use serde::{Deserialize, Serialize};

/// The front-end's section of its process configuration.
pub type ImuFrontendConfig = SourceConfig;

/// True sensor errors of the simulator at the start and the end of the run (for evaluating
/// the filter's estimates), body axes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrueSensorErrors {
    pub gyro_bias_radps_initial: [f64; 3],
    pub gyro_bias_radps_final: [f64; 3],
    pub accel_bias_mps2_initial: [f64; 3],
    pub accel_bias_mps2_final: [f64; 3],
}

/// The front-end's figures in its report (`figures` of `proc/imu-frontend.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuFigures {
    /// Samples produced.
    pub samples: u64,
    /// Simulated runs: the true sensor errors.
    pub true_errors: Option<TrueSensorErrors>,
    /// Replay runs: what the file parser refused.
    pub replay: Option<ReplayCounts>,
    /// Real time, a restarted front-end: the time of validity of its first sample after
    /// the restart, s (the samples before it were generated and dropped, never published).
    pub rejoined_at_s: Option<f64>,
    /// Gaps in the published stream: intervals between consecutive samples longer than 1.5
    /// periods of `imu.rate_hz` (`replay::GapCounter`); each is one sample whose increment
    /// spans the whole interval.
    #[serde(default)]
    pub gaps: u64,
    /// Their intervals summed, s.
    #[serde(default)]
    pub gap_s_total: f64,
    /// The longest interval, s (0 without a gap) ...
    #[serde(default)]
    pub longest_gap_s: f64,
    /// ... and the time of validity of the sample that ends it, s (`null` without a gap).
    #[serde(default)]
    pub longest_gap_end_s: Option<f64>,
    /// Outages of the IMU: gaps longer than `replay::IMU_OUTAGE_S` (0.5 s), also counted
    /// in `gaps`; bridged like any gap, but reported (`imu_conditions::OUTAGE`, a warning).
    #[serde(default)]
    pub outages: u64,
    /// Their intervals summed, s.
    #[serde(default)]
    pub outage_s_total: f64,
}

/// The IMU front-end service.
pub struct ImuFrontend {
    source: ImuSource,
    initial: Option<crate::imu_model::ImuErrorState>,
    samples: u64,
    rejoined_at_s: Option<f64>,
    gaps: GapCounter,
    /// Time of validity of the sample that ended the last IMU outage, ns.
    last_outage_end_ns: Option<u64>,
    /// Time of validity of the latest sample, ns.
    last_t_ns: u64,
}

/// The health says `DEGRADED` with `imu_conditions::OUTAGE` this long after an outage, ns.
pub const OUTAGE_HEALTH_NS: u64 = 10_000_000_000;

/// Gaps logged one by one (then only counted).
const GAPS_LOGGED: u64 = 10;

impl ImuFrontend {
    pub fn new(cfg: &ImuFrontendConfig, duration_s: f64, seed: u64) -> Result<Self, ServiceError> {
        let source = ImuSource::new(cfg, duration_s, seed)?;
        Ok(ImuFrontend {
            initial: source.error_state(),
            source,
            samples: 0,
            rejoined_at_s: None,
            gaps: GapCounter::new((1e9 / cfg.imu.rate_hz).round() as u64),
            last_outage_end_ns: None,
            last_t_ns: 0,
        })
    }

    /// The typed figures (also in the report as JSON).
    pub fn typed_figures(&self) -> ImuFigures {
        ImuFigures {
            samples: self.samples,
            true_errors: match (self.initial, self.source.error_state()) {
                (Some(a), Some(b)) => Some(TrueSensorErrors {
                    gyro_bias_radps_initial: a.gyro_bias_radps.into(),
                    gyro_bias_radps_final: b.gyro_bias_radps.into(),
                    accel_bias_mps2_initial: a.accel_bias_mps2.into(),
                    accel_bias_mps2_final: b.accel_bias_mps2.into(),
                }),
                _ => None,
            },
            replay: self.source.replay_counts(),
            rejoined_at_s: self.rejoined_at_s,
            gaps: self.gaps.gaps,
            gap_s_total: self.gaps.total_ns as f64 * 1e-9,
            longest_gap_s: self.gaps.longest_ns as f64 * 1e-9,
            longest_gap_end_s: self.gaps.longest_end_ns.map(|t| t as f64 * 1e-9),
            outages: self.gaps.outages,
            outage_s_total: self.gaps.outage_total_ns as f64 * 1e-9,
        }
    }
}

impl Service for ImuFrontend {
    fn id(&self) -> SourceId {
        SourceId::ImuFrontend
    }
    fn inputs(&self) -> Vec<InputSpec> {
        Vec::new()
    }
    fn outputs(&self) -> Vec<TopicId> {
        vec![TopicId::Imu]
    }
    fn next_step(&self) -> Option<ScenarioTime> {
        self.source.peek_time()
    }
    fn deliver(&mut self, _msg: &Msg) -> Result<(), Rejection> {
        Ok(())
    }
    fn step(&mut self, t: ScenarioTime, out: &mut Outbox) -> Result<(), ServiceError> {
        let Some(mut s) = self.source.next_sample() else {
            return Err(ServiceError::Other(format!(
                "no IMU sample at {t} although one was announced"
            )));
        };
        if self.source.is_last() {
            s.flags |= imu_flags::END_OF_STREAM;
        }
        self.last_t_ns = s.header.t_valid_ns;
        let gap = self.gaps.observe(s.header.t_valid_ns);
        if let Some(dt_ns) = gap
            && GapCounter::is_outage(dt_ns)
        {
            self.last_outage_end_ns = Some(s.header.t_valid_ns);
            tracing::warn!(
                "IMU outage: {:.3} s without a sample before {t}{}, more than {} s: bridged by \
                 the sample after it, reported (imu.outages)",
                dt_ns as f64 * 1e-9,
                self.source
                    .last_line()
                    .map(|l| format!(" (file line {l})"))
                    .unwrap_or_default(),
                crate::replay::IMU_OUTAGE_S
            );
        } else if let Some(dt_ns) = gap
            && self.gaps.gaps <= GAPS_LOGGED
        {
            let line = self
                .source
                .last_line()
                .map(|l| format!(" (file line {l})"))
                .unwrap_or_default();
            tracing::warn!(
                "IMU gap: {:.6} s without a sample before {t}{line}, more than 1.5 periods{}",
                dt_ns as f64 * 1e-9,
                if self.gaps.gaps == GAPS_LOGGED {
                    "; further gaps are only counted"
                } else {
                    ""
                }
            );
        }
        self.samples += 1;
        out.publish(s);
        Ok(())
    }
    /// The samples valid before `at` are generated and dropped: the simulated sensor's
    /// errors (biases, their walks) are those of the same sensor at `at`, as if the process
    /// had never stopped, and nothing stale is published. The new process has a new
    /// publisher epoch (`Header::seq_epoch`), from which consumers tell a restart from a gap.
    fn rejoin(&mut self, at: ScenarioTime) -> Result<String, ServiceError> {
        let mut skipped = 0u64;
        while self.source.peek_time().is_some_and(|t| t < at) {
            if self.source.next_sample().is_none() {
                break;
            }
            skipped += 1;
        }
        let first = self.source.peek_time();
        self.rejoined_at_s = first.map(|t| t.as_s());
        Ok(match first {
            Some(t) => format!(
                "IMU front-end resumes at {t}: {skipped} samples before it were dropped, a new \
                 sequence epoch starts"
            ),
            None => format!("IMU front-end joined after its last sample ({skipped} dropped)"),
        })
    }
    fn figures(&self) -> serde_json::Value {
        serde_json::to_value(self.typed_figures()).unwrap_or_default()
    }
    /// `DEGRADED` with `imu_conditions::OUTAGE` for [`OUTAGE_HEALTH_NS`] after an outage
    /// of the IMU (a gap longer than `replay::IMU_OUTAGE_S`).
    fn health(&self) -> navbox_common::service::ServiceHealth {
        use navbox_protocol::{health_state, imu_conditions};
        match self.last_outage_end_ns {
            Some(e) if self.last_t_ns <= e + OUTAGE_HEALTH_NS => {
                navbox_common::service::ServiceHealth {
                    state: health_state::DEGRADED,
                    conditions: imu_conditions::OUTAGE,
                }
            }
            _ => navbox_common::service::ServiceHealth {
                state: health_state::RUNNING,
                conditions: 0,
            },
        }
    }
}
