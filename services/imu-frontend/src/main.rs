//! imu-frontend: `imu-frontend --config FILE.json` (started by `navbox run`).

use anyhow::Context;
use clap::Parser;
use imu_frontend::node::{FrontendProcessConfig, run};
use navbox_common::service::{init_logging, read_service_config};

#[derive(Parser)]
#[command(about = "navbox IMU front-end (started by `navbox run`)")]
struct Args {
    /// Service configuration written by the launcher (JSON).
    #[arg(long)]
    config: std::path::PathBuf,
}

fn main() -> anyhow::Result<()> {
    init_logging("imu-frontend");
    let args = Args::parse();
    let term = navbox_common::transport::install_termination_handler();
    let cfg: FrontendProcessConfig =
        read_service_config(&args.config).context("reading the service configuration")?;
    let report = run(&cfg, &term).context("imu-frontend")?;
    tracing::info!(
        imu = report.topics.get("imu").map(|t| t.published),
        "imu-frontend finished"
    );
    Ok(())
}
