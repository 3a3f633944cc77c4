//! The imu-frontend process: the only module of this crate that touches the transport.
//!
//! Lockstep: sample `k` is published only while it is at most `IMU_LOCKSTEP_AHEAD` samples
//! ahead of the nav computer's watermark, so the IMU queue never overflows and no sample is
//! dropped; the nav computer is woken every 64 samples and before the front-end blocks.
//! Real time: sample `k` is published at the absolute deadline `t0 + t_k` and notified at
//! once; a sample produced later than half a period after its deadline is a deadline miss.

use crate::source::ImuSource;
use navbox_common::record::Recorder;
use navbox_common::service::{
    ProcessReport, RunConfig, ServiceError, TopicCounters, handshake, health_message,
};
use navbox_common::time::{LockstepPacer, Mode, Pace, Pacer, RealtimePacer};
use navbox_common::transport::{
    Domain, Endpoint, PeerProgress, WaitError, termination_requested, wait_until,
};
use navbox_protocol::{
    HEALTH, Health, IMU, IMU_LOCKSTEP_AHEAD, ImuSample, PROGRESS_NAV, SourceId, health_state,
    imu_flags,
};
use serde::{Deserialize, Serialize};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// Everything the front-end process needs (written by the launcher as JSON).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontendProcessConfig {
    pub run: RunConfig,
    pub source: crate::source::SourceConfig,
}

/// Run the front-end until its stream ends (or it fails / is told to stop).
pub fn run(cfg: &FrontendProcessConfig, term: &AtomicBool) -> Result<ProcessReport, ServiceError> {
    let wall0 = std::time::Instant::now();
    let mut source = ImuSource::new(&cfg.source, &cfg.run)?;
    let domain = Domain::new(&cfg.run.domain)?;
    let ep = Endpoint::new(&domain, SourceId::ImuFrontend)?;
    let mut imu_pub = ep.publisher(&IMU, &[SourceId::NavComputer])?;
    let mut health_pub = ep.publisher(&HEALTH, &[])?;
    let mut nav_sub = ep.subscriber(&PROGRESS_NAV)?;
    let rec_dir = cfg.run.rec_dir();
    let mut imu_rec = Recorder::<ImuSample>::create(&rec_dir, IMU.key)?;
    let mut health_rec = Recorder::<Health>::create(&rec_dir, "health_imu")?;

    let t0 = handshake()?;
    let mut pacer: Box<dyn Pacer> = match cfg.run.mode {
        Mode::Lockstep => Box::new(LockstepPacer),
        Mode::Realtime => Box::new(RealtimePacer::new(t0)),
    };
    let lockstep = cfg.run.mode == Mode::Lockstep;
    let timeout = Duration::from_secs_f64(cfg.run.peer_timeout_s);
    let mut nav = PeerProgress::default();
    let mut report = ProcessReport {
        process: SourceId::ImuFrontend.process_name().into(),
        ..Default::default()
    };
    let ahead_ns = IMU_LOCKSTEP_AHEAD * source.nominal_interval_ns();
    let mut last_t = 0u64;
    let mut next_health = 0u64;

    let truth_initial = source.error_state();
    let result: Result<(), ServiceError> = (|| {
        let mut count = 0u64;
        while let Some(mut s) = source.next_sample() {
            let t = s.header.t_valid_ns;
            if lockstep {
                if let Some(need) = t.checked_sub(ahead_ns).filter(|n| *n > 0) {
                    nav.update(&mut nav_sub)?;
                    if !nav.reached(need) {
                        imu_pub.notify()?;
                        wait_until(&ep, term, &[SourceId::NavComputer], timeout, || {
                            nav.update(&mut nav_sub)?;
                            Ok(nav.reached(need))
                        })?;
                    }
                }
            } else {
                if let Pace::Late(_) = pacer.pace(t) {
                    report.deadline_misses += 1;
                }
                if termination_requested(term) {
                    return Err(WaitError::Terminated.into());
                }
            }
            if source.is_last() {
                s.flags |= imu_flags::END_OF_STREAM;
            }
            let sent = imu_pub.publish(&s)?;
            imu_rec.write(&sent)?;
            count += 1;
            if !lockstep || count.is_multiple_of(64) {
                imu_pub.notify()?;
            }
            last_t = t;
            if t >= next_health {
                report.topic(IMU.key).published = imu_pub.published();
                let h = health_message(t, health_state::RUNNING, &report);
                health_rec.write(&health_pub.publish(&h)?)?;
                next_health += 1_000_000_000;
            }
        }
        imu_pub.notify()?;
        // Stay until the nav computer has consumed everything.
        wait_until(&ep, term, &[SourceId::NavComputer], timeout, || {
            nav.update(&mut nav_sub)?;
            Ok(nav.inputs_drained)
        })?;
        Ok(())
    })();

    report.topic(IMU.key).published = imu_pub.published();
    let ns = nav_sub.stats();
    *report.topic(PROGRESS_NAV.key) = TopicCounters {
        published: 0,
        received: ns.received,
        seq_gaps: ns.seq_gaps,
        rejected: ns.rejected,
    };
    if let (Some(a), Some(b)) = (truth_initial, source.error_state()) {
        crate::source::report_true_errors(&mut report.extra, &a, &b);
    }
    for (k, v) in source.counters() {
        report.extra.insert(k.to_string(), v as f64);
    }
    let h = report.close(last_t, wall0, &result);
    if let Ok(sent) = health_pub.publish(&h) {
        let _ = health_rec.write(&sent);
    }
    if result.is_ok() {
        imu_rec.finish()?;
        health_rec.finish()?;
    }
    report.write(&cfg.run.proc_dir())?;
    result.map(|()| report)
}
