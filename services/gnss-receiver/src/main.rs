//! gnss-receiver: `gnss-receiver --config FILE.json` (started by `navbox run`).

use anyhow::Context;
use clap::Parser;
use gnss_receiver::node::{ReceiverProcessConfig, run};
use navbox_common::service::{init_logging, read_service_config};

#[derive(Parser)]
#[command(about = "navbox GNSS receiver model (started by `navbox run`)")]
struct Args {
    /// Service configuration written by the launcher (JSON).
    #[arg(long)]
    config: std::path::PathBuf,
}

fn main() -> anyhow::Result<()> {
    init_logging("gnss-receiver");
    let args = Args::parse();
    let term = navbox_common::transport::install_termination_handler();
    let cfg: ReceiverProcessConfig =
        read_service_config(&args.config).context("reading the service configuration")?;
    let report = run(&cfg, &term).context("gnss-receiver")?;
    tracing::info!(
        pvts = report.topics.get("gnss_pvt").map(|t| t.published),
        "gnss-receiver finished"
    );
    Ok(())
}
