//! `navbox`: the launcher. See `navbox --help`.

use anyhow::Context;
use clap::{Parser, Subcommand};
use navbox::run::{RunRequest, run};
use navbox::scenario::{BUILTIN, load};
use navbox_common::time::Mode;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "navbox",
    about = "navbox: tightly-coupled GNSS/INS (Shatilov & Nagin 2012) as three processes over iceoryx2"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario on the three processes and print a summary.
    Run(RunArgs),
    /// List the built-in scenarios.
    Scenarios,
    /// Turn a run's recordings (postcard) back into CSV.
    Export {
        /// A run's output directory (or its `rec/` directory).
        #[arg(long = "in")]
        input: PathBuf,
        /// Where to write the CSV files (default: `<in>/csv`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(clap::Args, Default)]
struct RunArgs {
    /// Built-in scenario name or TOML file.
    #[arg(long, default_value = "default")]
    scenario: String,
    /// lockstep (deterministic, as fast as possible) or realtime.
    #[arg(long)]
    mode: Option<Mode>,
    /// Override the scenario duration, s.
    #[arg(long)]
    duration_s: Option<f64>,
    /// Override the scenario seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Output directory (default: navbox-out/<scenario>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override any scenario value: --set imu.grade=ideal (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

fn main() -> ExitCode {
    navbox_common::service::init_logging("navbox");
    let cli = Cli::parse();
    match dispatch(cli.cmd.unwrap_or(Cmd::Run(RunArgs {
        scenario: "default".into(),
        ..Default::default()
    }))) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("navbox: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn dispatch(cmd: Cmd) -> anyhow::Result<()> {
    match cmd {
        Cmd::Scenarios => {
            for (name, _) in BUILTIN {
                let sc = load(name, &[]).map_err(|e| anyhow::anyhow!("{e}"))?;
                println!("{name:<10} {:>6.0} s  {}", sc.duration_s, sc.description);
            }
            Ok(())
        }
        Cmd::Export { input, out } => {
            let rec = if input.join("rec").is_dir() {
                input.join("rec")
            } else {
                input.clone()
            };
            let out = out.unwrap_or_else(|| input.join("csv"));
            for (path, rows) in navbox::export::export_dir(&rec, &out)? {
                println!("{:>9} rows  {}", rows, path.display());
            }
            Ok(())
        }
        Cmd::Run(a) => {
            let mut set = a.set.clone();
            if let Some(d) = a.duration_s {
                set.push(format!("duration_s={d}"));
            }
            if let Some(s) = a.seed {
                set.push(format!("seed={s}"));
            }
            if let Some(m) = a.mode {
                set.push(format!("mode=\"{}\"", m.as_str()));
            }
            let scenario =
                load(&a.scenario, &set).map_err(|e| anyhow::anyhow!("invalid scenario: {e}"))?;
            let out = a
                .out
                .unwrap_or_else(|| PathBuf::from("navbox-out").join(&scenario.name));
            let term = navbox_common::transport::install_termination_handler();
            let req = RunRequest {
                scenario,
                out_dir: out,
                bin_dir: navbox::supervise::bin_dir(),
                print: true,
            };
            run(&req, &term).context("navbox run")?;
            Ok(())
        }
    }
}
