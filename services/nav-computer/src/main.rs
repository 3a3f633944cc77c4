//! nav-computer: `nav-computer --config FILE.json` (started by `navbox run`).

use anyhow::Context;
use clap::Parser;
use nav_computer::node::{NavProcessConfig, run};
use navbox_common::service::{init_logging, read_service_config};

#[derive(Parser)]
#[command(about = "navbox navigation computer (started by `navbox run`)")]
struct Args {
    /// Service configuration written by the launcher (JSON).
    #[arg(long)]
    config: std::path::PathBuf,
}

fn main() -> anyhow::Result<()> {
    init_logging("nav-computer");
    let args = Args::parse();
    let term = navbox_common::transport::install_termination_handler();
    let cfg: NavProcessConfig =
        read_service_config(&args.config).context("reading the service configuration")?;
    let report = run(&cfg, &term).context("nav-computer")?;
    tracing::info!(
        imu = report.topics.get("imu").map(|t| t.received),
        "nav-computer finished"
    );
    Ok(())
}
