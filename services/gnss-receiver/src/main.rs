//! gnss-receiver: `gnss-receiver --config FILE.json` (started by `navbox run`).

use anyhow::Context;
use clap::Parser;
use gnss_receiver::node::{ReceiverProcessConfig, run};
use navbox_common::service::{init_logging, read_service_config};
use std::process::ExitCode;

#[derive(Parser)]
#[command(about = "navbox GNSS receiver model (started by `navbox run`)")]
struct Args {
    /// Service configuration written by the launcher (JSON).
    #[arg(long)]
    config: std::path::PathBuf,
}

fn main() -> ExitCode {
    init_logging("gnss-receiver");
    let args = Args::parse();
    match run_main(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The launcher shows the tail of this log when a service fails.
            eprintln!("gnss-receiver: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run_main(args: &Args) -> anyhow::Result<()> {
    let term = navbox_common::transport::install_termination_handler();
    let cfg: ReceiverProcessConfig =
        read_service_config(&args.config).context("reading the service configuration")?;
    let report = run(&cfg, &term).context("gnss-receiver")?;
    tracing::info!(outcome = %report.outcome, completed_s = report.completed_s, "gnss-receiver finished");
    Ok(())
}
