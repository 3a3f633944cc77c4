//! `imu-frontend --config FILE.json`: the IMU front-end process (started by `navbox run`, or
//! by its systemd unit). All of it is the [`ImuFrontend`] service and the shared runner.

use imu_frontend::service::{ImuFrontend, ImuFrontendConfig};
use navbox_protocol::SourceId;
use navbox_runtime::process::service_main;

fn main() -> std::process::ExitCode {
    service_main::<ImuFrontendConfig>(SourceId::ImuFrontend, |cfg, run| {
        Ok(Box::new(ImuFrontend::new(cfg, run.duration_s, run.seed)?))
    })
}
