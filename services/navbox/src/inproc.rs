//! In-process runs: the three service libraries driven in one process, without shared
//! memory, by exactly the lockstep rules of the multi-process run (`nav-computer::pipeline`,
//! the PVT arrival rule `epoch + output_delay <= t`), so the nav-solution digest of an
//! in-process run equals the three-process lockstep digest for the same scenario and seed.
//! This is what Monte Carlo uses.

use crate::run::process_configs;
use crate::scenario::Scenario;
use imu_frontend::source::ImuSource;
use nav_computer::pipeline::{NavPipeline, PipelineConfig, stamp_in_process};
use navbox_common::time::s_to_ns;
use navbox_common::transport::Domain;
use navbox_protocol::{NavSolution, SourceId, imu_flags};
use std::collections::BTreeMap;
use std::path::Path;

/// What an in-process run produced.
pub struct InProcRun {
    pub solutions: Vec<NavSolution>,
    pub imu_samples: u64,
    pub pvts: u64,
    pub aidings: u64,
    pub rejections: BTreeMap<&'static str, u64>,
    /// True sensor biases at the start and the end (simulated IMU only).
    pub true_biases: Option<crate::evaluate::TrueBiases>,
    /// Integration counters (EKF runs).
    pub integration: Option<nav_computer::integrated::IntegrationStats>,
}

/// Run a scenario in this process (lockstep semantics whatever `scenario.mode` says).
pub fn run_in_process(sc: &Scenario) -> anyhow::Result<InProcRun> {
    let domain = Domain::new("inproc")?;
    let cfgs = process_configs(sc, &domain, Path::new("."))?;
    let mut source = ImuSource::new(&cfgs.frontend.source, &cfgs.frontend.run)?;
    let traj = navbox_trajectory::build(&sc.trajectory)?;
    let mut receiver = gnss_receiver::node::pvt_source(
        &sc.gnss,
        sc.seed,
        sc.replay.gnss_csv.as_deref(),
        sc.start.gps_week,
        sc.start.gps_tow_s,
    )?;
    let d_pvt = s_to_ns(sc.gnss.output_delay_s);
    let mut pipe = NavPipeline::new(&PipelineConfig {
        nav: cfgs.nav.nav.clone(),
        initial_state: cfgs.nav.initial_state,
        gnss_output_delay_ns: d_pvt,
        lockstep: true,
    });
    let t_end = s_to_ns(sc.duration_s);
    let (mut imu_seq, mut pvt_seq, mut aid_seq, mut sol_seq) = (0u64, 0u64, 0u64, 0u64);
    let truth_initial = source.error_state();
    let mut solutions = Vec::with_capacity((sc.duration_s * sc.nav.solution_rate_hz) as usize + 1);
    while let Some(mut s) = source.next_sample() {
        if source.is_last() {
            s.flags |= imu_flags::END_OF_STREAM;
        }
        stamp_in_process(&mut s, &mut imu_seq, SourceId::ImuFrontend);
        let t = s.header.t_valid_ns;
        while let Some(e) = receiver.next_epoch(t_end).filter(|e| e + d_pvt <= t) {
            let truth = traj.truth(e as f64 * 1e-9);
            let mut pvt = receiver.produce(&truth, sc.start.gps_week, sc.start.gps_tow_s);
            stamp_in_process(&mut pvt, &mut pvt_seq, SourceId::GnssReceiver);
            pipe.push_pvt(pvt);
        }
        let (outcome, _) = pipe.on_imu(&s);
        if let Ok(out) = outcome {
            if let Some(mut a) = out.aiding {
                stamp_in_process(&mut a, &mut aid_seq, SourceId::NavComputer);
            }
            if let Some(mut sol) = out.solution {
                stamp_in_process(&mut sol, &mut sol_seq, SourceId::NavComputer);
                solutions.push(sol);
            }
        }
    }
    let true_biases = match (truth_initial, source.error_state()) {
        (Some(a), Some(b)) => Some((
            (a.gyro_bias_radps.into(), a.accel_bias_mps2.into()),
            (b.gyro_bias_radps.into(), b.accel_bias_mps2.into()),
        )),
        _ => None,
    };
    Ok(InProcRun {
        solutions,
        imu_samples: imu_seq,
        pvts: pvt_seq,
        aidings: aid_seq,
        rejections: pipe.rejections.clone(),
        true_biases,
        integration: pipe.engine().integrated().map(|i| i.stats),
    })
}
