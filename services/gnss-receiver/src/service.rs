//! The GNSS receiver as a [`Service`]: one step per receiver epoch.
//!
//! Input: the nav computer's aiding, with the declared aiding-link latency as look-ahead
//! (`nav.aiding_delay_s`): the step of epoch `e` sees the aiding valid at or before
//! `e - aiding_delay` (the latest one is used; every delivered aiding is recorded as
//! `aiding_delivered`). Output: the PVT of epoch `e`, released `gnss.output_delay_s` after the
//! epoch (the receiver's processing delay: real time holds it until then).
//!
//! Side outputs (`nmea.log`, its TCP stream, RINEX) are written when the service is given
//! an output directory, and committed only when the run completes.

use crate::output::ReceiverOutputs;
use crate::{GnssConfig, GnssMode, PvtSource};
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
    pub replay_gnss_csv: Option<PathBuf>,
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
}

/// The PVT source of a receiver configuration.
pub fn pvt_source(cfg: &ReceiverConfig, seed: u64) -> Result<PvtSource, ServiceError> {
    match (cfg.gnss.mode, cfg.replay_gnss_csv.as_deref()) {
        (GnssMode::Replay, Some(p)) => {
            let r = crate::replay::read_gnss_replay(p, cfg.start_gps_week, cfg.start_gps_tow_s)
                .map_err(|e| ServiceError::Input(e.to_string()))?;
            Ok(PvtSource::replay(r))
        }
        (GnssMode::Replay, None) => Err(ServiceError::Other(
            "gnss.mode = \"replay\" needs replay.gnss_csv".into(),
        )),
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
    fig: ReceiverFigures,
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
                source.sim_receiver(),
                &traj.truth(0.0).pos_ecef_m,
                cfg.gnss.nmea_tcp_port,
            )?),
            None => None,
        };
        let fig = ReceiverFigures {
            nmea_tcp_port: outputs.as_ref().and_then(|o| o.nmea_port()),
            ..Default::default()
        };
        Ok(Receiver {
            t_end_ns: s_to_ns(duration_s),
            d_aid_ns: s_to_ns(cfg.aiding_delay_s),
            d_out_ns: s_to_ns(cfg.gnss.output_delay_s),
            cfg: cfg.clone(),
            traj,
            source,
            outputs,
            aiding: None,
            fig,
        })
    }

    pub fn typed_figures(&self) -> &ReceiverFigures {
        &self.fig
    }
}

impl Service for Receiver {
    fn id(&self) -> SourceId {
        SourceId::GnssReceiver
    }
    fn inputs(&self) -> Vec<InputSpec> {
        vec![InputSpec::with_lookahead(TopicId::Aiding, self.d_aid_ns).recorded()]
    }
    fn outputs(&self) -> Vec<TopicId> {
        vec![TopicId::GnssPvt]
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
            self.aiding = Some(*a);
        }
        Ok(())
    }
    fn step(&mut self, t: ScenarioTime, out: &mut Outbox) -> Result<(), ServiceError> {
        let truth = self.traj.truth(t.as_s());
        let Some(pvt) = self.source.step(
            &truth,
            self.cfg.start_gps_week,
            self.cfg.start_gps_tow_s,
            self.aiding.as_ref(),
        ) else {
            return Ok(());
        };
        if let Some(o) = self.outputs.as_mut() {
            o.write_epoch(self.source.sim_receiver(), &pvt)?;
        }
        self.fig.epochs += 1;
        if pvt.flags & pvt_flags::AIDED != 0 {
            self.fig.aided_epochs += 1;
        }
        out.publish_at(pvt, t.plus_ns(self.d_out_ns));
        Ok(())
    }
    fn figures(&self) -> serde_json::Value {
        serde_json::to_value(&self.fig).unwrap_or_default()
    }
    fn finish(&mut self, complete: bool) -> Result<(), ServiceError> {
        match self.outputs.take() {
            Some(o) if complete => Ok(o.finish()?),
            _ => Ok(()),
        }
    }
}
