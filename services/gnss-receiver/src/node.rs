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
    /// Aiding published -> taken here.
    latency: LatencyHist,
    /// Real time: the monotonic time of scenario time 0 (`t0`), so that the end-to-end
    /// latency from the IMU sample's time of validity to the aiding being here is one
    /// monotonic difference, `rx - (t0 + t_valid)`.
    origin_mono_ns: Option<u64>,
    /// IMU time of validity -> aiding taken here (real time only).
    end_to_end: LatencyHist,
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
            if let Some(o) = self.origin_mono_ns {
                self.end_to_end
                    .record_ns(r.rx_mono_ns as i64 - (o + a.header.t_valid_ns) as i64);
            }
        }
        Ok(())
    }
}

/// Real time: stop waiting for aiding events this long before a PVT is due (event waits
/// overshoot their timeout by several ms) and poll on absolute 1 ms ticks instead.
const EVENT_WAIT_MARGIN_NS: u64 = 10_000_000;
/// The poll tick of the last stretch before a PVT: the 1 ms correlation interval.
const TICK_NS: u64 = 1_000_000;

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
        origin_mono_ns: None,
        end_to_end: LatencyHist::new(),
        last_t_valid_ns: None,
        valid: 0,
    };
    let mut nav_sub = ep.subscriber(&PROGRESS_NAV)?;
    let rec_dir = cfg.run.rec_dir();
    let mut pvt_rec = Recorder::<GnssPvt>::create(&rec_dir, GNSS_PVT.key)?;
    let mut health_rec = Recorder::<Health>::create(&rec_dir, "health_gnss")?;

    let mut outputs = ReceiverOutputs::create(
        &cfg.run.out_dir,
        source.measurement_receiver(),
        &traj.truth(0.0).pos_ecef_m,
        cfg.gnss.nmea_tcp_port,
    )?;
    let t0 = handshake()?;
    if cfg.run.mode == Mode::Realtime {
        aiding.origin_mono_ns = Some(t0);
    }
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
                    // Until the epoch is due, take aiding as it arrives, so
                    // `aiding_to_receiver` is the transport's latency and not the PVT
                    // period: woken by the nav computer's notify while the epoch is far
                    // (iceoryx2's timed wait overshoots its timeout by up to ~5 ms here),
                    // then on absolute 1 ms ticks, the tracking loops' correlation
                    // interval; the pacer's exact sleep takes the last tick.
                    if let Some(due) = pacer.due_mono(e + d_out) {
                        loop {
                            let now = mono_now_ns();
                            if now + EVENT_WAIT_MARGIN_NS >= due {
                                break;
                            }
                            ep.wait(Duration::from_nanos(due - now - EVENT_WAIT_MARGIN_NS))?;
                            aiding.drain()?;
                            if navbox_common::transport::termination_requested(term) {
                                return Err(navbox_common::transport::WaitError::Terminated.into());
                            }
                        }
                        let mut tick = due.saturating_sub(EVENT_WAIT_MARGIN_NS);
                        while tick + TICK_NS < due {
                            tick += TICK_NS;
                            if mono_now_ns() < tick {
                                navbox_common::time::sleep_until_mono(tick);
                            }
                            aiding.drain()?;
                        }
                    }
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
            outputs.write_epoch(source.measurement_receiver(), &pvt)?;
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
    if aiding.origin_mono_ns.is_some() {
        report
            .latency_us
            .insert("imu_valid_to_receiver".into(), aiding.end_to_end.summary());
    }
    report.deadline_misses = late_pvts;
    if let Some(port) = outputs.nmea_port() {
        report.extra.insert("nmea_tcp_port".into(), f64::from(port));
    }
    report
        .extra
        .insert("aiding_valid".into(), aiding.valid as f64);
    let h = report.close(completed, wall0, &result);
    if let Ok(sent) = health_pub.publish(&h) {
        let _ = health_rec.write(&sent);
    }
    // Recordings are finished (renamed to their final names) only for a complete run.
    if result.is_ok() {
        outputs.finish()?;
    }
    if result.is_ok() {
        pvt_rec.finish()?;
        health_rec.finish()?;
    }
    report.write(&cfg.run.proc_dir())?;
    let _ = mono_now_ns();
    result.map(|()| report)
}

/// The receiver's standard outputs in the run directory, written by every run:
/// `nmea.log` (NMEA 0183, also served on `gnss.nmea_tcp_port` when set) and, in the modes
/// with observables (`spp`), `receiver.obs` (RINEX 3 observations), `receiver.nav` (the GPS
/// navigation file used, verbatim) and `receiver.gnav` (the GLONASS one, when GLONASS orbits
/// are flown; RINEX 2 cannot mix systems in one file). Files are written to temporary names and
/// renamed only when the run completes.
pub struct ReceiverOutputs {
    rinex: Option<RinexOutputs>,
    nmea: std::io::BufWriter<std::fs::File>,
    nmea_tmp: std::path::PathBuf,
    nmea_path: std::path::PathBuf,
    server: Option<crate::output::NmeaServer>,
}

struct RinexOutputs {
    obs: crate::output::rinex_obs_writer::RinexObsWriter,
    /// (path, text) of each navigation file used.
    nav: Vec<(std::path::PathBuf, std::sync::Arc<str>)>,
}

impl ReceiverOutputs {
    /// `rx`: the measurement receiver, when the mode has one; `nmea_tcp_port`: serve NMEA.
    pub fn create(
        dir: &std::path::Path,
        rx: Option<&crate::sim::receiver::MeasurementReceiver>,
        approx_pos_ecef_m: &nalgebra::Vector3<f64>,
        nmea_tcp_port: Option<u16>,
    ) -> Result<Self, ServiceError> {
        use crate::output::rinex_obs_writer::{ObsHeaderInfo, RinexObsWriter};
        let rinex = match rx {
            Some(rx) => Some(RinexOutputs {
                obs: RinexObsWriter::create(
                    &dir.join("receiver.obs"),
                    ObsHeaderInfo {
                        marker_name: "NAVBOX".into(),
                        approx_pos_ecef_m: *approx_pos_ecef_m,
                        systems: rx.observed_systems(),
                        glonass_slots: rx.glonass_slots(),
                    },
                )?,
                nav: rx
                    .nav_sources()
                    .iter()
                    .map(|s| {
                        let name = match s.system {
                            crate::gnss::GnssSystem::Gps => "receiver.nav",
                            crate::gnss::GnssSystem::Glonass => "receiver.gnav",
                        };
                        (dir.join(name), s.text.clone())
                    })
                    .collect(),
            }),
            None => None,
        };
        let nmea_path = dir.join("nmea.log");
        let nmea_tmp = crate::output::tmp_path(&nmea_path);
        let nmea = std::io::BufWriter::new(std::fs::File::create(&nmea_tmp)?);
        let server = match nmea_tcp_port {
            Some(port) => {
                let srv = crate::output::NmeaServer::bind(port).map_err(|e| {
                    ServiceError::Other(format!(
                        "gnss.nmea_tcp_port = {port}: cannot listen on 127.0.0.1:{port}: {e}"
                    ))
                })?;
                tracing::info!(port = srv.port(), "serving NMEA on 127.0.0.1");
                Some(srv)
            }
            None => None,
        };
        Ok(ReceiverOutputs {
            rinex,
            nmea,
            nmea_tmp,
            nmea_path,
            server,
        })
    }

    /// The NMEA server's port (the ephemeral one when 0 was asked for).
    pub fn nmea_port(&self) -> Option<u16> {
        self.server.as_ref().map(|s| s.port())
    }

    pub fn write_epoch(
        &mut self,
        rx: Option<&crate::sim::receiver::MeasurementReceiver>,
        pvt: &GnssPvt,
    ) -> Result<(), ServiceError> {
        use crate::output::nmea::nmea_epoch;
        use std::io::Write;
        let sats = match rx {
            Some(rx) => {
                if let Some(r) = self.rinex.as_mut()
                    && !rx.last_obs().channels.is_empty()
                {
                    r.obs.write_epoch(rx.last_obs())?;
                }
                rx.sats_in_view()
            }
            None => Vec::new(),
        };
        let text: String = nmea_epoch(pvt, &sats).concat();
        self.nmea.write_all(text.as_bytes())?;
        if let Some(srv) = &self.server {
            srv.send(&text);
        }
        Ok(())
    }

    pub fn finish(mut self) -> Result<(), ServiceError> {
        use std::io::Write;
        if let Some(r) = self.rinex {
            r.obs.finish()?;
            for (path, text) in &r.nav {
                crate::output::write_nav_copy(path, text)?;
            }
        }
        self.nmea.flush()?;
        drop(self.nmea);
        std::fs::rename(&self.nmea_tmp, &self.nmea_path)?;
        Ok(())
    }
}
