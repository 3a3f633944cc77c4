//! The nav computer as a [`Service`]: driven by the IMU, one step per IMU sample.
//!
//! Inputs: `imu` drives the steps; `gnss_pvt` has the receiver's declared output delay
//! (`gnss.output_delay_s`) as look-ahead, so the step at IMU time `t` has taken in every
//! PVT of epoch `<= t - output_delay` first (a PVT "arrives" `output_delay` after its epoch
//! and is fused at its time of validity by the engine's snapshots). Outputs: aiding
//! (`nav.aiding_rate_hz`) and the navigation solution (`nav.solution_rate_hz`) at the IMU
//! samples on their grids. After t = 0 the nav computer never sees truth.

use crate::engine::{InitialState, NavEngine, ResolvedNavConfig};
use crate::integrated::{IntegrationStats, RecoveryEvent};
use navbox_common::service::{InputSpec, Outbox, Rejection, Service, ServiceError};
use navbox_common::time::{ScenarioTime, s_to_ns};
use navbox_protocol::{ImuSample, Msg, SourceId, TopicId};
use serde::{Deserialize, Serialize};

/// The nav computer's section of its process configuration: the resolved filter
/// configuration (rate and noise from `[imu]`, see `NavConfig::resolve`) and the initial
/// state, never the trajectory.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavComputerConfig {
    pub nav: ResolvedNavConfig,
    pub initial_state: InitialState,
    /// Declared receiver output delay (the PVT arrives this long after its epoch), s.
    pub gnss_output_delay_s: f64,
}

/// The nav computer's figures in its report (`figures` of `proc/nav-computer.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavFigures {
    pub imu_accepted: u64,
    pub gnss_accepted: u64,
    /// PVTs without a fix (receiver outage).
    pub gnss_no_fix: u64,
    /// Gaps in the IMU stream bridged by holding the next sample's rates.
    pub imu_gaps_bridged: u64,
    /// Integrated runs (EKF): the integration's counters.
    pub integration: Option<IntegrationStats>,
    /// Mean NIS of the accepted GNSS velocity updates (3 expected).
    pub ekf_vel_nis_mean: Option<f64>,
    /// Each divergence recovery: time, cause, whether the attitude was re-aligned.
    pub recoveries: Vec<RecoveryEvent>,
}

/// The nav computer's [`navbox_protocol::Health::conditions`] bits (`navbox_protocol::nav_conditions`).
pub use navbox_protocol::nav_conditions;

/// The health messages say `RECOVERED` (and `DEGRADED`) this long after a recovery, s.
pub const RECOVERY_HEALTH_S: f64 = 10.0;

/// The nav computer service.
pub struct NavComputer {
    engine: NavEngine,
    imu_period_ns: u64,
    aid_every: u64,
    sol_every: u64,
    d_pvt_ns: u64,
    /// The IMU sample of the coming step (applied on delivery).
    current: Option<ImuSample>,
}

impl NavComputer {
    pub fn new(cfg: &NavComputerConfig) -> Result<Self, ServiceError> {
        let rate = cfg.nav.imu_rate_hz;
        Ok(NavComputer {
            engine: NavEngine::new(&cfg.nav, &cfg.initial_state),
            imu_period_ns: (1e9 / rate).round() as u64,
            aid_every: (rate / cfg.nav.aiding_rate_hz).round() as u64,
            sol_every: (rate / cfg.nav.solution_rate_hz).round() as u64,
            d_pvt_ns: s_to_ns(cfg.gnss_output_delay_s),
            current: None,
        })
    }

    pub fn engine(&self) -> &NavEngine {
        &self.engine
    }

    pub fn typed_figures(&self) -> NavFigures {
        let e = &self.engine;
        let integration = e.integrated().map(|i| i.stats);
        NavFigures {
            imu_accepted: e.imu_accepted,
            gnss_accepted: e.gnss_accepted,
            gnss_no_fix: e.gnss_no_fix,
            imu_gaps_bridged: e.imu_gaps_bridged,
            ekf_vel_nis_mean: integration
                .filter(|s| s.vel_updates > 0)
                .map(|s| s.vel_nis_sum / s.vel_updates as f64),
            integration,
            recoveries: e
                .integrated()
                .map(|i| i.recovery_events().to_vec())
                .unwrap_or_default(),
        }
    }
}

impl Service for NavComputer {
    fn id(&self) -> SourceId {
        SourceId::NavComputer
    }
    fn inputs(&self) -> Vec<InputSpec> {
        vec![
            InputSpec::driving(TopicId::Imu),
            InputSpec::with_lookahead(TopicId::GnssPvt, self.d_pvt_ns),
        ]
    }
    fn outputs(&self) -> Vec<TopicId> {
        vec![TopicId::Aiding, TopicId::NavSolution]
    }
    fn next_step(&self) -> Option<ScenarioTime> {
        None
    }
    fn deliver(&mut self, msg: &Msg) -> Result<(), Rejection> {
        match msg {
            Msg::Imu(s) => {
                self.engine.on_imu(s)?;
                self.current = Some(*s);
                Ok(())
            }
            Msg::GnssPvt(p) => self.engine.on_gnss(p),
            _ => Ok(()),
        }
    }
    fn step(&mut self, t: ScenarioTime, out: &mut Outbox) -> Result<(), ServiceError> {
        let Some(s) = self.current.take() else {
            return Ok(());
        };
        let k = t.ns() / self.imu_period_ns;
        if k.is_multiple_of(self.aid_every) {
            out.publish(self.engine.aiding(s.header.seq, s.header.t_pub_mono_ns));
        }
        if k.is_multiple_of(self.sol_every) {
            out.publish(self.engine.solution(s.header.seq));
        }
        Ok(())
    }
    fn figures(&self) -> serde_json::Value {
        serde_json::to_value(self.typed_figures()).unwrap_or_default()
    }
    /// `DEGRADED` for [`RECOVERY_HEALTH_S`] after a divergence recovery; the conditions
    /// say what the filter is doing.
    fn health(&self) -> navbox_common::service::ServiceHealth {
        use navbox_protocol::health_state;
        let mut conditions = 0;
        let mut state = health_state::RUNNING;
        if let Some(i) = self.engine.integrated() {
            if !i.running() {
                conditions |= nav_conditions::INITIALISING;
            }
            if i.in_outage() {
                conditions |= nav_conditions::GNSS_OUTAGE;
            }
            if i.at_standstill() {
                conditions |= nav_conditions::STANDSTILL;
            }
            if i.recovered_within(RECOVERY_HEALTH_S) {
                conditions |= nav_conditions::RECOVERED;
                state = health_state::DEGRADED;
            }
        }
        navbox_common::service::ServiceHealth { state, conditions }
    }
}
