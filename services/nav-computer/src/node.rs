//! The nav-computer process: the only module of this crate that touches the transport.
//!
//! Lockstep rule: IMU sample `t` is processed once the receiver's watermark shows every PVT
//! with epoch `<= t - gnss_output_delay` published; those PVTs are applied before the sample
//! (a PVT "arrives" `output_delay` after its epoch). Before blocking, and every 100 samples,
//! the nav computer announces its own watermark (last sample processed), which the IMU
//! front-end uses for flow control and the receiver for its aiding rule.
//! Real time: samples are processed as they arrive and PVTs as they arrive; nobody waits.

use crate::engine::{InitialState, ResolvedNavConfig};
use crate::pipeline::{NavPipeline, PipelineConfig};
use navbox_common::record::Recorder;
use navbox_common::service::{
    LatencyHist, ProcessReport, RunConfig, ServiceError, TopicCounters, handshake, health_message,
};
use navbox_common::time::{Mode, s_to_ns};
use navbox_common::transport::{
    Domain, Endpoint, PeerProgress, ProgressPub, Received, Sub, SubStats, TransportError,
    WaitError, termination_requested, wait_until,
};
use navbox_protocol::{
    AIDING, Aiding, GNSS_PVT, GnssPvt, HEALTH, Health, IMU, ImuSample, NAV_SOLUTION, NavSolution,
    PROGRESS_GNSS, PROGRESS_NAV, SourceId, health_state, imu_flags,
};
use serde::{Deserialize, Serialize};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// Everything the nav-computer process needs (written by the launcher as JSON). It holds
/// the initial state, never the trajectory: after t = 0 the nav computer never sees truth.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavProcessConfig {
    pub run: RunConfig,
    pub nav: ResolvedNavConfig,
    pub initial_state: InitialState,
    /// Declared receiver output delay (the PVT arrives this long after its epoch), s.
    pub gnss_output_delay_s: f64,
}

fn counters(s: SubStats) -> TopicCounters {
    TopicCounters {
        published: 0,
        received: s.received,
        seq_gaps: s.seq_gaps,
        rejected: s.rejected,
    }
}

/// Run the nav computer until the IMU stream ends (or it fails / is told to stop).
pub fn run(cfg: &NavProcessConfig, term: &AtomicBool) -> Result<ProcessReport, ServiceError> {
    let wall0 = std::time::Instant::now();
    let mut pipe = NavPipeline::new(&PipelineConfig {
        nav: cfg.nav.clone(),
        initial_state: cfg.initial_state,
        gnss_output_delay_ns: s_to_ns(cfg.gnss_output_delay_s),
        lockstep: cfg.run.mode == Mode::Lockstep,
    });
    let domain = Domain::new(&cfg.run.domain)?;
    let ep = Endpoint::new(&domain, SourceId::NavComputer)?;
    let mut imu_sub = ep.subscriber(&IMU)?;
    let mut pvt_sub = ep.subscriber(&GNSS_PVT)?;
    let mut gnss_prog_sub = ep.subscriber(&PROGRESS_GNSS)?;
    let mut sol_pub = ep.publisher(&NAV_SOLUTION, &[])?;
    let mut aid_pub = ep.publisher(&AIDING, &[SourceId::GnssReceiver])?;
    let mut progress = ProgressPub::new(
        &ep,
        &PROGRESS_NAV,
        &[SourceId::ImuFrontend, SourceId::GnssReceiver],
    )?;
    let mut health_pub = ep.publisher(&HEALTH, &[])?;
    let rec_dir = cfg.run.rec_dir();
    let mut sol_rec = Recorder::<NavSolution>::create(&rec_dir, NAV_SOLUTION.key)?;
    let mut aid_rec = Recorder::<Aiding>::create(&rec_dir, AIDING.key)?;
    let mut health_rec = Recorder::<Health>::create(&rec_dir, "health_nav")?;

    let t0 = handshake()?;
    let lockstep = cfg.run.mode == Mode::Lockstep;
    let timeout = Duration::from_secs_f64(cfg.run.peer_timeout_s);
    let d_pvt = s_to_ns(cfg.gnss_output_delay_s);
    let mut gnss = PeerProgress::default();
    let mut imu_to_nav = LatencyHist::new();
    let mut imu_to_aiding = LatencyHist::new();
    let mut report = ProcessReport {
        process: SourceId::NavComputer.process_name().into(),
        ..Default::default()
    };
    let mut last_t = 0u64;
    let mut next_health = 0u64;

    // Drain the PVT queue into the pipeline (applied by the arrival rule).
    fn take_pvts(sub: &mut Sub<GnssPvt>, pipe: &mut NavPipeline) -> Result<(), TransportError> {
        while let Some(r) = sub.try_recv()? {
            pipe.push_pvt(r.msg);
        }
        Ok(())
    }

    let result: Result<(), ServiceError> = (|| {
        let mut next: Option<Received<ImuSample>> = None;
        let mut ended = false;
        let mut since_announce = 0u32;
        while !ended {
            if next.is_none() {
                next = imu_sub.try_recv()?;
            }
            let Some(r) = next else {
                // Nothing to do: tell the others how far we are, then sleep until woken.
                if lockstep {
                    progress.announce(last_t, false, false)?;
                }
                aid_pub.notify()?;
                wait_until(&ep, term, &[SourceId::ImuFrontend], timeout, || {
                    next = imu_sub.try_recv()?;
                    Ok(next.is_some())
                })?;
                continue;
            };
            let t = r.msg.header.t_valid_ns;
            if lockstep {
                if let Some(need) = t.checked_sub(d_pvt) {
                    gnss.update(&mut gnss_prog_sub)?;
                    if !gnss.reached(need) {
                        progress.announce(last_t, false, false)?;
                        aid_pub.notify()?;
                        wait_until(&ep, term, &[SourceId::GnssReceiver], timeout, || {
                            gnss.update(&mut gnss_prog_sub)?;
                            Ok(gnss.reached(need))
                        })?;
                    }
                }
            } else if termination_requested(term) {
                return Err(WaitError::Terminated.into());
            }
            next = None;
            take_pvts(&mut pvt_sub, &mut pipe)?;
            imu_to_nav.record_ns(r.rx_mono_ns as i64 - r.msg.header.t_pub_mono_ns as i64);
            if r.msg.flags & imu_flags::END_OF_STREAM != 0 {
                ended = true;
            }
            let (outcome, pvt_rejected) = pipe.on_imu(&r.msg);
            for _ in 0..pvt_rejected {
                pvt_sub.reject();
            }
            let Ok(out) = outcome else {
                imu_sub.reject();
                continue;
            };
            last_t = t;
            if let Some(a) = out.aiding {
                let sent = aid_pub.publish(&a)?;
                aid_rec.write(&sent)?;
                // Latency chain: IMU time of validity -> aiding published. Real time maps the
                // time of validity onto the monotonic clock (t0 + t); lockstep has no such
                // mapping, so the IMU publish time stands in.
                let origin = if lockstep {
                    r.msg.header.t_pub_mono_ns
                } else {
                    t0 + t
                };
                imu_to_aiding.record_ns(sent.header.t_pub_mono_ns as i64 - origin as i64);
                if !lockstep {
                    aid_pub.notify()?;
                }
            }
            if let Some(s) = out.solution {
                sol_rec.write(&sol_pub.publish(&s)?)?;
            }
            since_announce += 1;
            if lockstep && since_announce >= 100 {
                progress.announce(last_t, false, false)?;
                since_announce = 0;
            }
            if t >= next_health {
                fill(&mut report, &imu_sub, &pvt_sub, &sol_pub, &aid_pub);
                if let Some(i) = pipe.engine().integrated() {
                    let rej = i.stats.vel_rejected_chi2 + i.stats.pos_rejected_chi2;
                    report.extra.insert("integrity_rejected".into(), rej as f64);
                }
                let h = health_message(t, health_state::RUNNING, &report);
                health_rec.write(&health_pub.publish(&h)?)?;
                next_health += 1_000_000_000;
            }
        }
        // End: all outputs published. Drain the receiver's PVTs until it says its stream
        // ended, then say we have drained, then wait until the receiver has drained ours.
        progress.announce(u64::MAX, true, false)?;
        aid_pub.notify()?;
        wait_until(&ep, term, &[SourceId::GnssReceiver], timeout, || {
            gnss.update(&mut gnss_prog_sub)?;
            take_pvts(&mut pvt_sub, &mut pipe)?;
            Ok(gnss.outputs_complete)
        })?;
        take_pvts(&mut pvt_sub, &mut pipe)?;
        progress.announce(u64::MAX, true, true)?;
        wait_until(&ep, term, &[SourceId::GnssReceiver], timeout, || {
            gnss.update(&mut gnss_prog_sub)?;
            Ok(gnss.inputs_drained)
        })?;
        Ok(())
    })();

    fill(&mut report, &imu_sub, &pvt_sub, &sol_pub, &aid_pub);
    report.topic(PROGRESS_NAV.key).published = progress.published();
    *report.topic(PROGRESS_GNSS.key) = counters(gnss_prog_sub.stats());
    report
        .latency_us
        .insert("imu_to_nav".into(), imu_to_nav.summary());
    report
        .latency_us
        .insert("imu_to_aiding".into(), imu_to_aiding.summary());
    for (k, v) in &pipe.rejections {
        report.extra.insert(format!("rejected_{k}"), *v as f64);
    }
    let engine = pipe.engine();
    if let Some(i) = engine.integrated() {
        let st = i.stats;
        for (k, v) in [
            ("ekf_vel_updates", st.vel_updates),
            ("ekf_vel_rejected_chi2", st.vel_rejected_chi2),
            ("pos_loop_updates", st.pos_updates),
            ("pos_loop_rejected_chi2", st.pos_rejected_chi2),
            ("pos_loop_resets", st.pos_resets),
            ("gnss_fused_at_validity", st.fused_at_validity),
            ("gnss_fused_late", st.fused_late),
            (
                "integrity_rejected",
                st.vel_rejected_chi2 + st.pos_rejected_chi2,
            ),
        ] {
            report.extra.insert(k.into(), v as f64);
        }
        if st.vel_updates > 0 {
            report.extra.insert(
                "ekf_vel_nis_mean".into(),
                st.vel_nis_sum / st.vel_updates as f64,
            );
        }
    }
    for (k, v) in [
        ("imu_accepted", engine.imu_accepted),
        ("gnss_accepted", engine.gnss_accepted),
        ("imu_gaps_bridged", engine.imu_gaps_bridged),
        ("gnss_pending_at_end", pipe.pending_pvts() as u64),
        ("inputs_late", pipe.pvt_late),
        ("gnss_no_fix", pipe.gnss_no_fix),
    ] {
        report.extra.insert(k.into(), v as f64);
    }
    let h = report.close(last_t, wall0, &result);
    if let Ok(sent) = health_pub.publish(&h) {
        let _ = health_rec.write(&sent);
    }
    if result.is_ok() {
        sol_rec.finish()?;
        aid_rec.finish()?;
        health_rec.finish()?;
    }
    report.write(&cfg.run.proc_dir())?;
    result.map(|()| report)
}

fn fill(
    report: &mut ProcessReport,
    imu: &Sub<ImuSample>,
    pvt: &Sub<GnssPvt>,
    sol: &navbox_common::transport::Pub<NavSolution>,
    aid: &navbox_common::transport::Pub<Aiding>,
) {
    *report.topic(IMU.key) = counters(imu.stats());
    *report.topic(GNSS_PVT.key) = counters(pvt.stats());
    report.topic(NAV_SOLUTION.key).published = sol.published();
    report.topic(AIDING.key).published = aid.published();
}
