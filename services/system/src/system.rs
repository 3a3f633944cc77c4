//! A scenario as a system: the run parameters and each service's configuration, built once
//! and then either written as the three process configuration files (`navbox run`) or
//! turned into the three services in this process (`navbox run --in-process`, `navbox mc`).
//! Both paths start from the same values, so they run the same system.

use crate::scenario::Scenario;
use gnss_receiver::service::{Receiver, ReceiverConfig};
use imu_frontend::service::{ImuFrontend, ImuFrontendConfig};
use imu_frontend::source::SourceConfig;
use nav_computer::engine::InitialState;
use nav_computer::service::{NavComputer, NavComputerConfig};
use navbox_common::fsutil::write_atomic;
use navbox_common::service::{Service, ServiceError};
use navbox_protocol::SourceId;
use navbox_runtime::process::{ProcessConfig, RunConfig};
use std::path::Path;

/// The services of a run, in the order the in-process runner visits them.
pub const MEMBERS: [SourceId; 3] = [
    SourceId::ImuFrontend,
    SourceId::GnssReceiver,
    SourceId::NavComputer,
];

/// Everything the three services are built from.
#[derive(Debug, Clone)]
pub struct SystemConfig {
    pub run: RunConfig,
    pub imu: ImuFrontendConfig,
    pub receiver: ReceiverConfig,
    pub nav: NavComputerConfig,
}

impl SystemConfig {
    /// Split a scenario into what each service gets. The nav computer gets the initial state
    /// (truth at t = 0 plus the scenario's initial errors), never the trajectory.
    pub fn from_scenario(sc: &Scenario, domain: &str, out_dir: &Path) -> anyhow::Result<Self> {
        let run = RunConfig {
            scenario: sc.name.clone(),
            seed: sc.seed,
            mode: sc.mode,
            duration_s: sc.duration_s,
            domain: domain.to_string(),
            out_dir: out_dir.to_path_buf(),
            peer_timeout_s: sc.run.peer_timeout_s,
            members: MEMBERS.to_vec(),
            ipc_root: None,
            receive: sc.run.receive,
            cpu_affinity: sc.run.cpu_affinity.clone(),
            fifo_priority: sc.run.fifo_priority.clone(),
            recording: Default::default(),
            faults: Vec::new(),
        };
        let traj = navbox_trajectory::build(&sc.trajectory)?;
        let t0 = traj.truth(0.0);
        let initial_state = InitialState::with_error(
            t0.pos_ecef_m,
            t0.vel_ecef_mps,
            t0.q_body_to_ecef,
            &sc.nav.initial_error,
        );
        Ok(SystemConfig {
            run,
            imu: SourceConfig {
                trajectory: sc.trajectory.clone(),
                imu: sc.imu.clone(),
                replay_imu_csv: sc.replay.imu_csv.clone(),
                replay_imu_format: sc.replay.imu,
            },
            receiver: ReceiverConfig {
                trajectory: sc.trajectory.clone(),
                gnss: sc.gnss.clone(),
                aiding_delay_s: sc.nav.aiding_delay_s,
                replay_gnss_file: sc.replay.gnss_file.clone(),
                replay_rinex_obs: sc.replay.rinex_obs.clone(),
                replay_rinex_nav: sc.replay.rinex_nav.clone(),
                publish_observables: sc.nav.gnss_update
                    != nav_computer::measurement_update::GnssUpdate::Pvt,
                start_gps_week: sc.start.gps_week,
                start_gps_tow_s: sc.start.gps_tow_s,
            },
            nav: NavComputerConfig {
                nav: sc.resolve_nav()?,
                initial_state,
                gnss_output_delay_s: sc.gnss.output_delay_s,
            },
        })
    }

    /// The three services in this process; the receiver writes its side outputs (NMEA,
    /// RINEX) into `outputs` when given.
    pub fn services(&self, outputs: Option<&Path>) -> Result<Vec<Box<dyn Service>>, ServiceError> {
        let r = &self.run;
        Ok(vec![
            Box::new(ImuFrontend::new(&self.imu, r.duration_s, r.seed)?),
            Box::new(Receiver::new(
                &self.receiver,
                r.duration_s,
                r.seed,
                outputs,
            )?),
            Box::new(NavComputer::new(&self.nav)?),
        ])
    }

    /// Write `<dir>/<process>.json` for each service process.
    pub fn write_process_configs(&self, dir: &Path) -> anyhow::Result<()> {
        self.write_process_configs_in(dir, |_| None)
    }

    /// [`SystemConfig::write_process_configs`] with some processes in another iceoryx2
    /// domain (`Some(id)`: behind a bridge: the `bridged` module).
    pub fn write_process_configs_in(
        &self,
        dir: &Path,
        domain_of: impl Fn(SourceId) -> Option<String>,
    ) -> anyhow::Result<()> {
        fn one<S: serde::Serialize>(
            dir: &Path,
            p: SourceId,
            mut run: RunConfig,
            domain: Option<String>,
            service: &S,
        ) -> anyhow::Result<()> {
            if let Some(d) = domain {
                run.domain = d;
            }
            let cfg = ProcessConfig { run, service };
            let text = serde_json::to_string_pretty(&cfg)?;
            write_atomic(
                &dir.join(format!("{}.json", p.process_name())),
                text.as_bytes(),
            )?;
            Ok(())
        }
        let run = || self.run.clone();
        use SourceId::{GnssReceiver, ImuFrontend, NavComputer};
        one(dir, ImuFrontend, run(), domain_of(ImuFrontend), &self.imu)?;
        one(
            dir,
            GnssReceiver,
            run(),
            domain_of(GnssReceiver),
            &self.receiver,
        )?;
        one(dir, NavComputer, run(), domain_of(NavComputer), &self.nav)?;
        Ok(())
    }
}
