//! The gnss-receiver process: the only module of this crate that touches the transport.
//!
//! Lockstep: the PVT of epoch `e` is computed once the nav computer's watermark has reached
//! `e - aiding_delay` (every aiding with time of validity `<= e - aiding_delay` is then in
//! the queue); before waiting, the receiver announces that all PVTs with epoch `< e` are out.
//! Real time: the PVT of epoch `e` is published at `t0 + e + output_delay`, with whatever
//! aiding has arrived.

use crate::GnssConfig;
use navbox_common::record::Recorder;
use navbox_common::service::{
    LatencyHist, ProcessReport, RunConfig, ServiceError, handshake, health_message,
};
use navbox_common::time::{
    LockstepPacer, Mode, Pacer, RealtimePacer, mono_now_ns, ns_to_s, s_to_ns,
};
use navbox_common::transport::{
    Domain, Endpoint, PeerProgress, ProgressPub, Sub, TransportError, wait_until,
};
use navbox_protocol::{
    AIDING, Aiding, GNSS_PVT, GnssPvt, HEALTH, Health, PROGRESS_GNSS, PROGRESS_NAV, SourceId,
    aiding_flags, health_state,
};
use navbox_trajectory::TrajectoryConfig;
use serde::{Deserialize, Serialize};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// Everything the receiver process needs (written by the launcher as JSON).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReceiverProcessConfig {
    pub run: RunConfig,
    pub trajectory: TrajectoryConfig,
    pub gnss: GnssConfig,
    /// Declared latency of the aiding link (nav computer -> receiver loops), s. > 0.
    pub aiding_delay_s: f64,
    /// `gnss.mode = "replay"`: the PVT file.
    pub replay_gnss_csv: Option<std::path::PathBuf>,
}

/// The PVT source of a receiver configuration.
pub fn pvt_source(
    cfg: &GnssConfig,
    seed: u64,
    replay: Option<&std::path::Path>,
    week: u32,
    tow: f64,
) -> Result<crate::PvtSource, ServiceError> {
    match (cfg.mode, replay) {
        (crate::GnssMode::Replay, Some(p)) => {
            let r = crate::replay::read_gnss_replay(p, week, tow)
                .map_err(|e| ServiceError::Other(e.to_string()))?;
            Ok(crate::PvtSource::replay(r))
        }
        (crate::GnssMode::Replay, None) => Err(ServiceError::Other(
            "gnss.mode = \"replay\" needs replay.gnss_csv".into(),
        )),
        (crate::GnssMode::PvtNoise, _) => Ok(crate::PvtSource::noise(cfg, seed)),
        (crate::GnssMode::Spp, _) => {
            crate::PvtSource::measurement(cfg, seed).map_err(|e| ServiceError::Other(e.to_string()))
        }
    }
}

struct AidingIn {
    sub: Sub<Aiding>,
    latency: LatencyHist,
    last_t_valid_ns: Option<u64>,
    valid: u64,
}

impl AidingIn {
    fn drain(&mut self) -> Result<(), TransportError> {
        while let Some(r) = self.sub.try_recv()? {
            let a = r.msg;
            let finite = a
                .pos_ecef_m
                .iter()
                .chain(&a.vel_ecef_mps)
                .chain(&a.acc_ecef_mps2)
                .chain(&a.jerk_ecef_mps3)
                .all(|v| v.is_finite());
            let ordered = self.last_t_valid_ns.is_none_or(|t| a.header.t_valid_ns > t);
            if !finite || !ordered {
                self.sub.reject();
                continue;
            }
            self.last_t_valid_ns = Some(a.header.t_valid_ns);
            if a.flags & aiding_flags::VALID != 0 {
                self.valid += 1;
            }
            self.latency
                .record_ns(r.rx_mono_ns as i64 - a.header.t_pub_mono_ns as i64);
        }
        Ok(())
    }
}

/// Run the receiver process until its scenario ends (or it fails / is told to stop).
pub fn run(cfg: &ReceiverProcessConfig, term: &AtomicBool) -> Result<ProcessReport, ServiceError> {
    cfg.gnss.validate()?;
    let wall0 = std::time::Instant::now();
    let traj = navbox_trajectory::build(&cfg.trajectory)?;
    let mut source = pvt_source(
        &cfg.gnss,
        cfg.run.seed,
        cfg.replay_gnss_csv.as_deref(),
        cfg.run.start_gps_week,
        cfg.run.start_gps_tow_s,
    )?;
    let domain = Domain::new(&cfg.run.domain)?;
    let ep = Endpoint::new(&domain, SourceId::GnssReceiver)?;
    let mut pvt_pub = ep.publisher(&GNSS_PVT, &[SourceId::NavComputer])?;
    let mut progress = ProgressPub::new(&ep, &PROGRESS_GNSS, &[SourceId::NavComputer])?;
    let mut health_pub = ep.publisher(&HEALTH, &[])?;
    let mut aiding = AidingIn {
        sub: ep.subscriber(&AIDING)?,
        latency: LatencyHist::new(),
        last_t_valid_ns: None,
        valid: 0,
    };
    let mut nav_sub = ep.subscriber(&PROGRESS_NAV)?;
    let rec_dir = cfg.run.rec_dir();
    let mut pvt_rec = Recorder::<GnssPvt>::create(&rec_dir, GNSS_PVT.key)?;
    let mut health_rec = Recorder::<Health>::create(&rec_dir, "health_gnss")?;

    let mut outputs = match source.measurement_receiver() {
        Some(rx) => Some(ReceiverOutputs::create(
            &cfg.run.out_dir,
            rx,
            &traj.truth(0.0).pos_ecef_m,
        )?),
        None => None,
    };
    let t0 = handshake()?;
    let mut pacer: Box<dyn Pacer> = match cfg.run.mode {
        Mode::Lockstep => Box::new(LockstepPacer),
        Mode::Realtime => Box::new(RealtimePacer::new(t0)),
    };
    let timeout = Duration::from_secs_f64(cfg.run.peer_timeout_s);
    let d_aid = s_to_ns(cfg.aiding_delay_s);
    let d_out = s_to_ns(cfg.gnss.output_delay_s);
    let t_end = s_to_ns(cfg.run.duration_s);
    let mut nav = PeerProgress::default();
    let mut report = ProcessReport {
        process: SourceId::GnssReceiver.process_name().into(),
        ..Default::default()
    };
    let mut late_pvts = 0u64;
    let mut next_health = 0u64;
    let mut completed = 0u64;

    let result: Result<(), ServiceError> = (|| {
        while let Some(e) = source.next_epoch(t_end) {
            match cfg.run.mode {
                Mode::Lockstep => {
                    if e > 0 {
                        // Every PVT with an epoch before `e` is out.
                        progress.announce(e - 1, false, false)?;
                    }
                    pvt_pub.notify()?;
                    // Aiding valid at or before `e - aiding_delay` must be in the queue.
                    if let Some(need) = e.checked_sub(d_aid).filter(|n| *n > 0) {
                        wait_until(&ep, term, &[SourceId::NavComputer], timeout, || {
                            nav.update(&mut nav_sub)?;
                            Ok(nav.reached(need))
                        })?;
                    }
                }
                Mode::Realtime => {
                    if let navbox_common::time::Pace::Late(_) = pacer.pace(e + d_out) {
                        late_pvts += 1;
                    }
                    if navbox_common::transport::termination_requested(term) {
                        return Err(navbox_common::transport::WaitError::Terminated.into());
                    }
                }
            }
            aiding.drain()?;
            let truth = traj.truth(ns_to_s(e));
            let pvt = source.produce(&truth, cfg.run.start_gps_week, cfg.run.start_gps_tow_s);
            if let (Some(o), Some(rx)) = (outputs.as_mut(), source.measurement_receiver()) {
                o.write_epoch(rx, &pvt)?;
            }
            let sent = pvt_pub.publish(&pvt)?;
            pvt_rec.write(&sent)?;
            pvt_pub.notify()?;
            completed = e;
            if e >= next_health {
                report.topic(GNSS_PVT.key).published = pvt_pub.published();
                report.topic(AIDING.key).received = aiding.sub.stats().received;
                let h = health_message(e, health_state::RUNNING, &report);
                health_rec.write(&health_pub.publish(&h)?)?;
                next_health += 1_000_000_000;
            }
        }
        // End of stream: all PVTs are out. Keep consuming aiding until the nav computer has
        // published everything, then say so and wait until it has drained its inputs.
        progress.announce(u64::MAX, true, false)?;
        pvt_pub.notify()?;
        wait_until(&ep, term, &[SourceId::NavComputer], timeout, || {
            nav.update(&mut nav_sub)?;
            aiding.drain()?;
            Ok(nav.outputs_complete)
        })?;
        aiding.drain()?;
        progress.announce(u64::MAX, true, true)?;
        wait_until(&ep, term, &[SourceId::NavComputer], timeout, || {
            nav.update(&mut nav_sub)?;
            Ok(nav.inputs_drained)
        })?;
        Ok(())
    })();

    let st = aiding.sub.stats();
    *report.topic(AIDING.key) = navbox_common::service::TopicCounters {
        published: 0,
        received: st.received,
        seq_gaps: st.seq_gaps,
        rejected: st.rejected,
    };
    report.topic(GNSS_PVT.key).published = pvt_pub.published();
    report.topic(PROGRESS_GNSS.key).published = progress.published();
    let ns = nav_sub.stats();
    *report.topic(PROGRESS_NAV.key) = navbox_common::service::TopicCounters {
        published: 0,
        received: ns.received,
        seq_gaps: ns.seq_gaps,
        rejected: ns.rejected,
    };
    report
        .latency_us
        .insert("aiding_to_receiver".into(), aiding.latency.summary());
    report.deadline_misses = late_pvts;
    report
        .extra
        .insert("aiding_valid".into(), aiding.valid as f64);
    let h = report.close(completed, wall0, &result);
    if let Ok(sent) = health_pub.publish(&h) {
        let _ = health_rec.write(&sent);
    }
    // Recordings are finished (renamed to their final names) only for a complete run.
    if let Some(o) = outputs
        && result.is_ok()
    {
        o.finish()?;
    }
    if result.is_ok() {
        pvt_rec.finish()?;
        health_rec.finish()?;
    }
    report.write(&cfg.run.proc_dir())?;
    let _ = mono_now_ns();
    result.map(|()| report)
}

/// The standard outputs of a measurement-level run in the run directory: `receiver.obs`
/// (RINEX 3 observations), `receiver.nav` (the GPS navigation file used, verbatim, RINEX 2)
/// and `nmea.log` (NMEA 0183). Each is written to a temporary name and renamed at the end.
pub struct ReceiverOutputs {
    obs: crate::output::rinex_obs_writer::RinexObsWriter,
    nmea: std::io::BufWriter<std::fs::File>,
    nmea_tmp: std::path::PathBuf,
    nmea_path: std::path::PathBuf,
    nav_text: std::sync::Arc<str>,
    nav_path: std::path::PathBuf,
}

impl ReceiverOutputs {
    pub fn create(
        dir: &std::path::Path,
        rx: &crate::sim::receiver::MeasurementReceiver,
        approx_pos_ecef_m: &nalgebra::Vector3<f64>,
    ) -> Result<Self, ServiceError> {
        use crate::output::rinex_obs_writer::{ObsHeaderInfo, RinexObsWriter};
        let systems = rx.observed_systems();
        let obs = RinexObsWriter::create(
            &dir.join("receiver.obs"),
            ObsHeaderInfo {
                marker_name: "NAVBOX".into(),
                approx_pos_ecef_m: *approx_pos_ecef_m,
                systems,
                glonass_slots: rx.glonass_slots(),
            },
        )?;
        let nmea_path = dir.join("nmea.log");
        let nmea_tmp = crate::output::tmp_path(&nmea_path);
        let nmea = std::io::BufWriter::new(std::fs::File::create(&nmea_tmp)?);
        let nav_text = rx
            .nav_sources()
            .first()
            .map(|s| s.text.clone())
            .unwrap_or_else(|| std::sync::Arc::from(""));
        Ok(ReceiverOutputs {
            obs,
            nmea,
            nmea_tmp,
            nmea_path,
            nav_text,
            nav_path: dir.join("receiver.nav"),
        })
    }

    pub fn write_epoch(
        &mut self,
        rx: &crate::sim::receiver::MeasurementReceiver,
        pvt: &GnssPvt,
    ) -> Result<(), ServiceError> {
        use crate::output::nmea::nmea_epoch;
        use std::io::Write;
        if pvt.fix_type == navbox_protocol::fix_type::NONE && rx.last_obs().channels.is_empty() {
            return Ok(());
        }
        self.obs.write_epoch(rx.last_obs())?;
        let sats = rx.sats_in_view();
        for line in nmea_epoch(pvt, &sats) {
            self.nmea.write_all(line.as_bytes())?;
        }
        Ok(())
    }

    pub fn finish(mut self) -> Result<(), ServiceError> {
        use std::io::Write;
        self.obs.finish()?;
        self.nmea.flush()?;
        drop(self.nmea);
        std::fs::rename(&self.nmea_tmp, &self.nmea_path)?;
        crate::output::write_nav_copy(&self.nav_path, &self.nav_text)?;
        Ok(())
    }
}
