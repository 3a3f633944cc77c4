//! The GNSS receiver as a [`Service`]: one step per receiver epoch.
//!
//! Input: the nav computer's aiding. In lockstep, with the declared aiding-link latency as
//! look-ahead (`nav.aiding_delay_s`): the step of epoch `e` sees the aiding valid at or
//! before `e - aiding_delay` (the latest one is used). In real time the aiding is taken the
//! moment it arrives and is in effect from that instant, inside the correlation interval
//! in progress too (the NCOs are rewritten when aiding comes in, as in a hardware
//! receiver): the step is given the aiding with the instant it took over
//! ([`crate::aiding::EpochAiding`]), its latency is what it really is, and the extrapolation
//! to each interval spans it. Every delivered aiding is recorded
//! as `aiding_delivered`. Output: the PVT of epoch `e`, released `gnss.output_delay_s` after the
//! epoch (the receiver's processing delay: real time holds it until then).
//!
//! Side outputs (`nmea.log`, its TCP stream, RINEX) are written when the service is given
//! an output directory, and committed only when the run completes.

use crate::aiding::{AidingSwitch, EpochAiding};
use crate::output::ReceiverOutputs;
use crate::tracking::bank::{AidingSource, TrackingStats};
use crate::{GnssConfig, GnssMode, PvtSource};
use navbox_common::report::{LatencyHist, LatencySummary};
use navbox_common::service::{InputSpec, Outbox, Rejection, Service, ServiceError};
use navbox_common::time::{ScenarioTime, s_to_ns};
use navbox_protocol::{Aiding, Msg, SourceId, TopicId, aiding_flags, pvt_flags};
use navbox_trajectory::{Trajectory, TrajectoryConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The receiver's section of its process configuration.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReceiverConfig {
    /// The vehicle's trajectory (truth for the signal model; never sent to the nav computer).
    pub trajectory: TrajectoryConfig,
    pub gnss: GnssConfig,
    /// Declared latency of the aiding link (nav computer -> receiver loops), s. > 0.
    pub aiding_delay_s: f64,
    /// `gnss.mode = "replay"`: the PVT file.
    pub replay_gnss_file: Option<PathBuf>,
    /// `gnss.mode = "rinex"`: the observation and navigation files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay_rinex_obs: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay_rinex_nav: Option<PathBuf>,
    /// Publish each epoch's observables (`gnss_observables`) beside its PVT, for a
    /// measurement-level filter (`rinex` and `spp` have them).
    #[serde(default)]
    pub publish_observables: bool,
    /// GPS week and time of week of scenario time 0.
    pub start_gps_week: u32,
    pub start_gps_tow_s: f64,
}

/// The receiver's figures in its report (`figures` of `proc/gnss-receiver.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReceiverFigures {
    /// Receiver epochs computed.
    pub epochs: u64,
    /// Epochs whose loops ran aided (`pvt_flags::AIDED`).
    pub aided_epochs: u64,
    /// Aiding messages taken in, and those flagged valid by the nav computer.
    pub aiding_received: u64,
    pub aiding_valid: u64,
    /// The NMEA TCP port served (the ephemeral one when 0 was asked for).
    pub nmea_tcp_port: Option<u16>,
    /// `gnss.mode = "tracking"`: the channel bank's counters.
    pub tracking: Option<TrackingStats>,
    /// IMU sample's time of validity -> the correlation interval that applied its aiding
    /// (the interval's middle), us: the aiding's age at use, what the extrapolation spans.
    /// In real time only aiding that has arrived is used, so this is the end-to-end latency
    /// of the aiding path as the loops see it.
    pub imu_to_tracking_us: LatencySummary,
    /// Real time, a restarted receiver: the scenario time it joined the running system at,
    /// s (its channels started there; unaided until valid, fresh aiding arrives).
    pub rejoined_at_s: Option<f64>,
}

/// The PVT source of a receiver configuration.
pub fn pvt_source(cfg: &ReceiverConfig, seed: u64) -> Result<PvtSource, ServiceError> {
    match (cfg.gnss.mode, cfg.replay_gnss_file.as_deref()) {
        (GnssMode::Replay, Some(p)) => {
            let r = crate::replay::read_gnss_replay(p, cfg.start_gps_week, cfg.start_gps_tow_s)
                .map_err(|e| ServiceError::Input(e.to_string()))?;
            if let Some(d) = r.velocity_delay.filter(|d| d.significant) {
                tracing::info!(
                    "replay: the file's velocities lag its positions by {:.3} s ({:.3} -> {:.3} \
                     m/s RMS per axis against their central differences, {} moving epochs): \
                     replayed at their time of validity",
                    d.delay_s,
                    d.rms_at_tags_mps,
                    d.rms_at_delay_mps,
                    d.epochs
                );
            }
            Ok(PvtSource::replay(r, &cfg.gnss))
        }
        (GnssMode::Replay, None) => Err(ServiceError::Other(
            "gnss.mode = \"replay\" needs replay.gnss_file".into(),
        )),
        (GnssMode::Rinex, _) => match (&cfg.replay_rinex_obs, &cfg.replay_rinex_nav) {
            (Some(o), Some(n)) => {
                let r = crate::replay::rinex_replay::read_rinex_replay(
                    o,
                    n,
                    cfg.start_gps_week,
                    cfg.start_gps_tow_s,
                    &cfg.gnss.few_satellites,
                )
                .map_err(|e| ServiceError::Input(e.to_string()))?;
                for w in &r.warnings {
                    tracing::warn!("{w}");
                }
                for n in &r.notes {
                    tracing::info!("rinex: {n}");
                }
                Ok(PvtSource::rinex(r, &cfg.gnss))
            }
            _ => Err(ServiceError::Other(
                "gnss.mode = \"rinex\" needs replay.rinex_obs and replay.rinex_nav".into(),
            )),
        },
        (GnssMode::PvtNoise, _) => Ok(PvtSource::noise(&cfg.gnss, seed)),
        (GnssMode::Spp | GnssMode::Tracking, _) => {
            PvtSource::sim(&cfg.gnss, seed).map_err(|e| ServiceError::Other(e.to_string()))
        }
    }
}

/// The receiver service.
pub struct Receiver {
    cfg: ReceiverConfig,
    traj: Box<dyn Trajectory>,
    source: PvtSource,
    outputs: Option<ReceiverOutputs>,
    t_end_ns: u64,
    d_aid_ns: u64,
    d_out_ns: u64,
    aiding: Option<Aiding>,
    /// Real time: the aiding before the latest one and the instant the latest took over,
    /// until the interval containing that instant has run.
    switch: Option<(Option<Aiding>, u64)>,
    fig: ReceiverFigures,
    /// Tracking: status period, ns (0: no tracking receiver).
    status_period_ns: u64,
    aiding_age: LatencyHist,
    events: Vec<navbox_protocol::TrackingEvent>,
}

impl Receiver {
    /// A receiver for a run of `duration_s` with scenario seed `seed`; with `out_dir`, it
    /// writes `nmea.log` and (with observables) RINEX there.
    pub fn new(
        cfg: &ReceiverConfig,
        duration_s: f64,
        seed: u64,
        out_dir: Option<&Path>,
    ) -> Result<Self, ServiceError> {
        cfg.gnss.validate()?;
        let traj = navbox_trajectory::build(&cfg.trajectory)?;
        let source = pvt_source(cfg, seed)?;
        let outputs = match out_dir {
            Some(dir) => Some(ReceiverOutputs::create(
                dir,
                source.receiver_view(),
                &traj.truth(0.0).pos_ecef_m,
                cfg.gnss.nmea_tcp_port,
            )?),
            None => None,
        };
        let fig = ReceiverFigures {
            nmea_tcp_port: outputs.as_ref().and_then(|o| o.nmea_port()),
            ..Default::default()
        };
        let status_period_ns = if cfg.gnss.mode == GnssMode::Tracking {
            s_to_ns(1.0 / cfg.gnss.tracking.status_rate_hz).max(1_000_000)
        } else {
            0
        };
        Ok(Receiver {
            status_period_ns,
            aiding_age: LatencyHist::new(),
            events: Vec::with_capacity(64),
            t_end_ns: s_to_ns(duration_s),
            d_aid_ns: s_to_ns(cfg.aiding_delay_s),
            d_out_ns: s_to_ns(cfg.gnss.output_delay_s),
            cfg: cfg.clone(),
            traj,
            source,
            outputs,
            aiding: None,
            switch: None,
            fig,
        })
    }

    pub fn typed_figures(&self) -> &ReceiverFigures {
        &self.fig
    }

    /// Tracking: the interval's events, the channels' status every status period, and the
    /// aiding's age at use.
    fn publish_tracking(&mut self, t: ScenarioTime, out: &mut Outbox) {
        let t_ns = t.ns();
        let PvtSource::Tracking(s) = &mut self.source else {
            return;
        };
        let bank = s.rx.model_mut();
        if let Some(age) = bank.aiding_age_s() {
            self.aiding_age.record_ns((age * 1e9).round() as i64);
        }
        crate::wire::drain_events(bank, t_ns, &mut self.events);
        for e in self.events.drain(..) {
            out.publish(e);
        }
        if t_ns.is_multiple_of(self.status_period_ns) {
            for s in crate::wire::status_messages(bank, t_ns) {
                out.publish(s);
            }
        }
    }
}

impl Service for Receiver {
    fn id(&self) -> SourceId {
        SourceId::GnssReceiver
    }
    fn inputs(&self) -> Vec<InputSpec> {
        // Lockstep: the declared aiding latency as look-ahead. Real time: taken the moment
        // it arrives and in effect from then on, also inside a correlation interval.
        vec![
            InputSpec::with_lookahead(TopicId::Aiding, self.d_aid_ns)
                .recorded()
                .on_arrival(),
        ]
    }
    fn outputs(&self) -> Vec<TopicId> {
        let mut v = if self.status_period_ns > 0 {
            vec![TopicId::GnssPvt, TopicId::GnssTracking, TopicId::GnssEvents]
        } else {
            vec![TopicId::GnssPvt]
        };
        if self.cfg.publish_observables {
            v.push(TopicId::GnssObservables);
        }
        v
    }
    fn next_step(&self) -> Option<ScenarioTime> {
        self.source
            .next_step(self.t_end_ns)
            .map(ScenarioTime::from_ns)
    }
    fn deliver(&mut self, msg: &Msg) -> Result<(), Rejection> {
        if let Msg::Aiding(a) = msg {
            self.fig.aiding_received += 1;
            if a.flags & aiding_flags::VALID != 0 {
                self.fig.aiding_valid += 1;
            }
            let mut a = *a;
            if self.cfg.gnss.mode == GnssMode::Tracking
                && self.cfg.gnss.tracking.aiding_source == AidingSource::Truth
            {
                // Experiment: the message's timing, the true antenna's kinematics.
                let tr = self
                    .cfg
                    .gnss
                    .antenna_truth(&self.traj.truth(a.header.t_valid_ns as f64 * 1e-9));
                let t = crate::aiding::aiding_from_truth(&tr, a.header.t_valid_ns);
                a.pos_ecef_m = t.pos_ecef_m;
                a.vel_ecef_mps = t.vel_ecef_mps;
                a.acc_ecef_mps2 = t.acc_ecef_mps2;
                a.jerk_ecef_mps3 = t.jerk_ecef_mps3;
                a.flags |= aiding_flags::VALID;
            }
            self.aiding = Some(a);
        }
        Ok(())
    }
    fn deliver_at(&mut self, msg: &Msg, at: ScenarioTime) -> Result<(), Rejection> {
        let prev = self.aiding;
        self.deliver(msg)?;
        // Two arrivals before one step (a late step): the older aiding holds until the
        // newer arrival.
        let prev = self.switch.map_or(prev, |(p, _)| p);
        self.switch = Some((prev, at.ns()));
        Ok(())
    }
    fn step(&mut self, t: ScenarioTime, out: &mut Outbox) -> Result<(), ServiceError> {
        let truth = self.traj.truth(t.as_s());
        let mut latest = self.aiding;
        let mut switch = None;
        if let Some((prev, at)) = self.switch {
            if at >= t.ns() {
                // Arrived after this interval's end (the step runs late): not in it yet.
                latest = prev;
            } else {
                self.switch = None;
                switch = Some((prev, at));
            }
        }
        let aiding = EpochAiding {
            latest: latest.as_ref(),
            switch: switch.as_ref().map(|(prev, at)| AidingSwitch {
                previous: prev.as_ref(),
                at_ns: *at,
            }),
        };
        let pvt = self.source.step(
            &truth,
            self.cfg.start_gps_week,
            self.cfg.start_gps_tow_s,
            aiding,
        );
        if self.status_period_ns > 0 {
            self.publish_tracking(t, out);
        }
        let Some(pvt) = pvt else {
            return Ok(());
        };
        if let Some(o) = self.outputs.as_mut() {
            o.write_epoch(self.source.receiver_view(), &pvt)?;
        }
        self.fig.epochs += 1;
        if pvt.flags & pvt_flags::AIDED != 0 {
            self.fig.aided_epochs += 1;
        }
        if self.cfg.publish_observables
            && let Some(o) = self
                .source
                .observables(self.cfg.start_gps_week, self.cfg.start_gps_tow_s)
        {
            out.publish_at(o, t.plus_ns(self.d_out_ns));
        }
        out.publish_at(pvt, t.plus_ns(self.d_out_ns));
        Ok(())
    }
    fn rejoin(&mut self, at: ScenarioTime) -> Result<String, ServiceError> {
        let skipped = self.source.skip_to(at.ns());
        let first = self.next_step().unwrap_or(at);
        self.fig.rejoined_at_s = Some(first.as_s());
        Ok(format!(
            "receiver joins at {first} ({skipped} steps before it skipped); its loops run \
             unaided until valid aiding no older than the configured maximum age arrives"
        ))
    }
    fn figures(&self) -> serde_json::Value {
        let mut f = self.fig.clone();
        f.tracking = match &self.source {
            PvtSource::Tracking(s) => Some(s.rx.model().stats()),
            _ => None,
        };
        f.imu_to_tracking_us = self.aiding_age.summary();
        serde_json::to_value(&f).unwrap_or_default()
    }
    fn finish(&mut self, complete: bool) -> Result<(), ServiceError> {
        match self.outputs.take() {
            Some(o) if complete => Ok(o.finish()?),
            _ => Ok(()),
        }
    }
}
