//! The nav computer as a [`Service`]: driven by the IMU, one step per IMU sample.
//!
//! Inputs: `imu` drives the steps; `gnss_pvt` has the receiver's declared output delay
//! (`gnss.output_delay_s`) as look-ahead, so the step at IMU time `t` has taken in every
//! PVT of epoch `<= t - output_delay` first (a PVT "arrives" `output_delay` after its epoch
//! and is fused at its time of validity by the engine's snapshots). Outputs: aiding
//! (`nav.aiding_rate_hz`) and the navigation solution (`nav.solution_rate_hz`) at the IMU
//! samples on their grids. After t = 0 the nav computer never sees truth.

use crate::checkpoint::{Checkpoint, CheckpointWriter};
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
    /// Real time, a restarted nav computer: the scenario time it joined at, s.
    pub rejoined_at_s: Option<f64>,
    /// Where the attitude of that restart came from: `checkpoint` (its time of validity in
    /// `rejoin_checkpoint_s`) or `configuration` (no usable checkpoint: the configured
    /// initial attitude).
    pub rejoin_attitude_from: Option<String>,
    pub rejoin_checkpoint_s: Option<f64>,
    /// Re-initialisations from GNSS started (a restart of the nav computer or of the IMU
    /// front-end), and the epoch of the fix the last one completed on, s.
    pub reinitialisations: u64,
    pub reinitialised_from_gnss_at_s: Option<f64>,
    /// Fixes a re-initialisation did not start on: the INS did not confirm them (a
    /// receiver in a loop transition).
    pub reinit_fixes_unconfirmed: u64,
    /// Restarts of the IMU front-end seen (a new publisher epoch on `imu`).
    pub imu_restarts: u64,
    /// `nav.gnss_update` other than `"pvt"`: the measurement-level update's counters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measurements: Option<crate::measurement_update::MeasurementStats>,
}

/// The nav computer's [`navbox_protocol::Health::conditions`] bits (`navbox_protocol::nav_conditions`).
pub use navbox_protocol::nav_conditions;

/// The health messages say `RECOVERED` (and `DEGRADED`) this long after a recovery, s.
pub const RECOVERY_HEALTH_S: f64 = 10.0;

/// The nav computer service.
pub struct NavComputer {
    engine: NavEngine,
    /// Aiding grid period, ns (`1 / nav.aiding_rate_hz`).
    aid_period_ns: u64,
    /// Solution grid period, ns (`1 / nav.solution_rate_hz`).
    sol_period_ns: u64,
    /// Time of validity of the previous step's IMU sample, ns (none before the first).
    prev_imu_t_ns: Option<u64>,
    d_pvt_ns: u64,
    /// The IMU sample of the coming step (applied on delivery).
    current: Option<ImuSample>,
    initial_state: InitialState,
    /// Publisher epoch of the IMU stream (a new one: the front-end restarted).
    imu_epoch: Option<u32>,
    imu_restarts: u64,
    checkpoint: Option<CheckpointWriter>,
    next_checkpoint_ns: u64,
    rejoin: Option<RejoinFigures>,
    /// A re-initialisation was reported complete (logged once).
    reinit_reported: bool,
    /// `nav.gnss_update` is not `"pvt"`: take the receiver's observables.
    observables: bool,
}

#[derive(Debug, Clone)]
struct RejoinFigures {
    at_s: f64,
    attitude_from: &'static str,
    checkpoint_s: Option<f64>,
}

/// The period of an output grid of `rate_hz`, ns (at least 1).
fn grid_period_ns(rate_hz: f64) -> u64 {
    ((1e9 / rate_hz).round() as u64).max(1)
}

/// Whether a grid time `n * period_ns` (n >= 0) lies in `(prev_ns, t_ns]`: the sample at
/// `t_ns` is the first at or after it. At a nominal rate that divides the grid exactly
/// (1000 Hz, aiding at 100 Hz) this is `t_ns % period_ns == 0`, as the sample-count grid
/// it replaces was.
fn crosses_grid(prev_ns: i128, t_ns: u64, period_ns: u64) -> bool {
    let p = period_ns as i128;
    (t_ns as i128).div_euclid(p) > prev_ns.div_euclid(p)
}

/// Checkpoint period, scenario ns.
const CHECKPOINT_PERIOD_NS: u64 = 1_000_000_000;

impl NavComputer {
    pub fn new(cfg: &NavComputerConfig) -> Result<Self, ServiceError> {
        Ok(NavComputer {
            engine: {
                let mut e = NavEngine::new(&cfg.nav, &cfg.initial_state);
                // The covariance work after the aiding is out (`after_publish`).
                e.set_deferred_covariance(true);
                e
            },
            aid_period_ns: grid_period_ns(cfg.nav.aiding_rate_hz),
            sol_period_ns: grid_period_ns(cfg.nav.solution_rate_hz),
            prev_imu_t_ns: None,
            d_pvt_ns: s_to_ns(cfg.gnss_output_delay_s),
            current: None,
            initial_state: cfg.initial_state,
            imu_epoch: None,
            imu_restarts: 0,
            checkpoint: None,
            next_checkpoint_ns: 0,
            rejoin: None,
            reinit_reported: false,
            observables: cfg.nav.gnss_update != crate::measurement_update::GnssUpdate::Pvt,
        })
    }

    /// Keep a checkpoint in `path` (once per second of scenario time), which a restarted
    /// nav computer starts from (see [`crate::checkpoint`]). Without it a restart takes the
    /// configured initial attitude.
    pub fn with_checkpoint(mut self, path: &std::path::Path) -> Self {
        self.checkpoint = Some(CheckpointWriter::new(path));
        self
    }

    fn write_checkpoint(&mut self, t: ScenarioTime) {
        let Some(w) = self.checkpoint.as_mut() else {
            return;
        };
        if t.ns() < self.next_checkpoint_ns || self.engine.awaiting_gnss() {
            return;
        }
        self.next_checkpoint_ns = t.ns() - t.ns() % CHECKPOINT_PERIOD_NS + CHECKPOINT_PERIOD_NS;
        let s = self.engine.state();
        let q = s.q_body_to_ecef;
        let c = Checkpoint {
            t_valid_ns: t.ns(),
            state: InitialState {
                pos_ecef_m: s.pos_ecef_m.into(),
                vel_ecef_mps: s.vel_ecef_mps.into(),
                q_body_to_ecef: [q.w, q.i, q.j, q.k],
            },
        };
        if let Err(e) = w.write(&c) {
            // A checkpoint is a convenience for a later restart: losing one degrades that
            // restart, never this run. Said once, then no more checkpoints.
            tracing::warn!(
                path = %w.path().display(),
                error = %navbox_common::fsutil::io_error_text(&e),
                "cannot write the nav computer's checkpoint; a restart will take the \
                 configured initial attitude"
            );
            self.checkpoint = None;
        }
    }

    /// The current state as a starting point (attitude kept, position and velocity a guess).
    fn current_start(&self) -> InitialState {
        let s = self.engine.state();
        let q = s.q_body_to_ecef;
        InitialState {
            pos_ecef_m: s.pos_ecef_m.into(),
            vel_ecef_mps: s.vel_ecef_mps.into(),
            q_body_to_ecef: [q.w, q.i, q.j, q.k],
        }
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
            rejoined_at_s: self.rejoin.as_ref().map(|r| r.at_s),
            rejoin_attitude_from: self.rejoin.as_ref().map(|r| r.attitude_from.to_string()),
            rejoin_checkpoint_s: self.rejoin.as_ref().and_then(|r| r.checkpoint_s),
            reinitialisations: e.reinitialisations,
            reinitialised_from_gnss_at_s: e.reinitialised_at_ns.map(|t| t as f64 * 1e-9),
            reinit_fixes_unconfirmed: e
                .integrated()
                .map(|i| i.start_fixes_unconfirmed)
                .unwrap_or(0),
            imu_restarts: self.imu_restarts,
            measurements: e
                .integrated()
                .filter(|_| self.observables)
                .map(|i| i.meas_stats),
        }
    }
}

impl Service for NavComputer {
    fn id(&self) -> SourceId {
        SourceId::NavComputer
    }
    fn inputs(&self) -> Vec<InputSpec> {
        let mut v = vec![
            InputSpec::driving(TopicId::Imu),
            InputSpec::with_lookahead(TopicId::GnssPvt, self.d_pvt_ns),
        ];
        if self.observables {
            // The observables are published with their epoch's PVT: the same look-ahead.
            v.push(InputSpec::with_lookahead(
                TopicId::GnssObservables,
                self.d_pvt_ns,
            ));
        }
        v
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
                let epoch = s.header.seq_epoch;
                if self.imu_epoch.is_some_and(|e| e != epoch) {
                    // The front-end restarted: the samples of its downtime do not exist.
                    // Bridging them would extrapolate the last rates over the gap; instead
                    // keep the attitude and re-initialise from the next GNSS fix.
                    self.imu_restarts += 1;
                    let start = self.current_start();
                    self.engine.reinitialise(&start);
                    self.reinit_reported = false;
                    tracing::warn!(
                        t_s = s.header.t_valid_ns as f64 * 1e-9,
                        "the IMU front-end restarted (new sequence epoch): re-initialising \
                         from GNSS, attitude kept"
                    );
                }
                self.imu_epoch = Some(epoch);
                self.engine.on_imu(s)?;
                self.current = Some(*s);
                Ok(())
            }
            Msg::GnssPvt(p) => self.engine.on_gnss(p),
            Msg::GnssObservables(o) => self.engine.on_observables(o),
            _ => Ok(()),
        }
    }
    fn step(&mut self, t: ScenarioTime, out: &mut Outbox) -> Result<(), ServiceError> {
        let Some(s) = self.current.take() else {
            return Ok(());
        };
        if !self.reinit_reported
            && let Some(e) = self.engine.reinitialised_at_ns
            && !self.engine.awaiting_gnss()
        {
            self.reinit_reported = true;
            tracing::info!(
                fix_epoch_s = e as f64 * 1e-9,
                t_s = t.as_s(),
                "re-initialised from GNSS: position and velocity from the fix"
            );
        }
        self.write_checkpoint(t);
        // The grids are set by time: each output fires at the first sample at or after
        // each of its grid times, whatever the IMU's rate or jitter. The first sample
        // covers `(t - interval, t]`.
        let t_ns = s.header.t_valid_ns;
        let prev = match self.prev_imu_t_ns {
            Some(p) => p as i128,
            None => t_ns as i128 - s.interval_ns.max(1) as i128,
        };
        self.prev_imu_t_ns = Some(t_ns);
        if crosses_grid(prev, t_ns, self.aid_period_ns) {
            out.publish(self.engine.aiding(s.header.seq, s.header.t_pub_mono_ns));
        }
        if crosses_grid(prev, t_ns, self.sol_period_ns) {
            out.publish(self.engine.solution(s.header.seq));
        }
        Ok(())
    }
    fn after_publish(&mut self) {
        self.engine.complete_prediction();
    }
    /// Start again from the checkpoint's attitude (else the configured one) and
    /// re-initialise from the first GNSS fix after `at` (see [`NavEngine::reinitialise`]).
    fn rejoin(&mut self, at: ScenarioTime) -> Result<String, ServiceError> {
        let ckpt = match self.checkpoint.as_ref() {
            Some(w) => Checkpoint::read(w.path()).map_err(|e| {
                ServiceError::Other(format!(
                    "{}: reading the checkpoint: {}",
                    w.path().display(),
                    navbox_common::fsutil::io_error_text(&e)
                ))
            })?,
            None => None,
        };
        let (start, from, ckpt_s) = match ckpt {
            Some(c) if c.t_valid_ns <= at.ns() => {
                (c.state, "checkpoint", Some(c.t_valid_ns as f64 * 1e-9))
            }
            _ => (self.initial_state, "configuration", None),
        };
        self.engine.reinitialise(&start);
        self.next_checkpoint_ns = at.ns();
        self.rejoin = Some(RejoinFigures {
            at_s: at.as_s(),
            attitude_from: from,
            checkpoint_s: ckpt_s,
        });
        Ok(match ckpt_s {
            Some(c) => format!(
                "nav computer joins at {at}: attitude from its checkpoint of {c:.3} s, \
                 position and velocity from the next GNSS fix"
            ),
            None => format!(
                "nav computer joins at {at}: no usable checkpoint, attitude from the \
                 configured initial state; position and velocity from the next GNSS fix"
            ),
        })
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

#[cfg(test)]
mod tests {
    use super::*;

    /// At an exact nominal grid (1000 Hz, outputs at 100 and 10 Hz) the time grid fires at
    /// exactly the samples the sample-count grid did (`t % period == 0`), so the digests of
    /// the built-in scenarios do not change.
    #[test]
    fn the_time_grid_equals_the_sample_grid_at_an_exact_rate() {
        for period in [10_000_000u64, 100_000_000, 1_000_000] {
            let mut prev = -1_000_000i128;
            for k in 0..5_000u64 {
                let t = k * 1_000_000;
                assert_eq!(crosses_grid(prev, t, period), t % period == 0, "t {t}");
                prev = t as i128;
            }
        }
    }

    /// Jittered, gappy time tags (6-9 ms, a 0.3-s gap): every grid time gets exactly one
    /// output, at the first sample at or after it, whatever the seed.
    #[test]
    fn the_time_grid_fires_once_per_grid_time_on_jittered_tags() {
        for seed in 1..=20u64 {
            let period = grid_period_ns(10.0);
            let mut x = seed;
            let mut t = 2_000_000_000u64;
            let mut times = Vec::new();
            for k in 0..3_000u64 {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                t += 6_000_000 + (x >> 33) % 3_000_001 + if k == 1_000 { 300_000_000 } else { 0 };
                times.push(t);
            }
            let mut fired = std::collections::BTreeSet::new();
            let mut prev = times[0] as i128 - 6_000_000;
            for (i, &t) in times.iter().enumerate() {
                if crosses_grid(prev, t, period) {
                    fired.insert(i);
                }
                prev = t as i128;
            }
            // Brute force: for every grid time after the first sample's interval began, the
            // first sample at or after it.
            let mut expected = std::collections::BTreeSet::new();
            let start = (times[0] - 6_000_000) / period + 1;
            let mut g = start * period;
            while g <= *times.last().unwrap() {
                expected.insert(times.partition_point(|&t| t < g));
                g += period;
            }
            assert_eq!(fired, expected, "seed {seed}");
            assert!(fired.len() > 200, "seed {seed}: {}", fired.len());
        }
    }
}
