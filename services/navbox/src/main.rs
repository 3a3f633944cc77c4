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
    /// Monte Carlo: N seeds in process (no shared memory) on all cores; writes mc.json.
    Mc(McArgs),
    /// The receiver's PVT solver (single point: dual-frequency where the file allows, carrier
    /// smoothed) on a RINEX observation + navigation file.
    Pvt {
        /// RINEX observation file (2.x or 3.x).
        #[arg(long)]
        obs: PathBuf,
        /// RINEX navigation file (GPS and/or GLONASS; several allowed).
        #[arg(long, required = true)]
        nav: Vec<PathBuf>,
        /// Output directory for pvt.csv.
        #[arg(long, default_value = "navbox-out/pvt")]
        out: PathBuf,
        /// Elevation mask, deg.
        #[arg(long, default_value_t = 10.0)]
        elevation_mask_deg: f64,
        /// auto (ionosphere-free code for P(Y) pairs, else L1 + Klobuchar smoothed with the
        /// dual-frequency carrier), iono-free (for every pair), or l1 (single frequency).
        #[arg(long, default_value = "auto")]
        frequencies: gnss_receiver::gnss::Frequencies,
        /// Raw code: no Hatch carrier smoothing.
        #[arg(long)]
        no_smoothing: bool,
    },
    /// List the built-in scenarios.
    Scenarios,
    /// Lay out a systemd deployment under a prefix: the binaries, one unit per process and
    /// the target grouping them, the per-process configurations (see deploy/README.md).
    Install(InstallArgs),
    /// Write the epoch file: scenario time 0 on CLOCK_MONOTONIC for processes started
    /// without the launcher (`--epoch-file`; navbox-epoch.service runs this).
    Epoch {
        /// The epoch file to write.
        #[arg(long)]
        file: PathBuf,
        /// Scenario time 0 is this far from now, s (time for the processes to start).
        #[arg(long, default_value_t = 2.0)]
        margin_s: f64,
    },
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
    /// Run the three services in this process (the same runner, in-memory queues) instead
    /// of three processes over iceoryx2.
    #[arg(long)]
    in_process: bool,
    /// Real time: a service process that fails is started again and rejoins the running
    /// system (`on-failure`, at most 5 times each), as systemd's `Restart=on-failure` does.
    #[arg(long, value_enum, default_value_t = navbox::supervise::Restart::No)]
    restart: navbox::supervise::Restart,
}

#[derive(clap::Args)]
struct InstallArgs {
    /// Installation prefix: binaries in PREFIX/bin, units in PREFIX/lib/systemd/system.
    #[arg(long, default_value = "/usr/local")]
    prefix: PathBuf,
    /// Stage the files under DESTDIR (the paths inside them still name PREFIX).
    #[arg(long)]
    destdir: Option<PathBuf>,
    /// The per-process configurations (default: /etc/navbox for the prefixes /usr and
    /// /usr/local, else PREFIX/etc/navbox).
    #[arg(long)]
    confdir: Option<PathBuf>,
    /// CPUAffinity= of the three processes (a core kept for them, e.g. with isolcpus=).
    #[arg(long, default_value = "1")]
    cpus: String,
    /// Built-in scenario name or TOML file the configurations are made from.
    #[arg(long, default_value = "default")]
    scenario: String,
    /// Override the scenario duration, s (a deployment runs for this long, then stops).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Override any scenario value (repeatable); the mode is always realtime.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

#[derive(clap::Args)]
struct McArgs {
    /// Built-in scenario name or TOML file.
    #[arg(long, default_value = "default")]
    scenario: String,
    /// Number of runs (seeds seed0 .. seed0 + runs - 1).
    #[arg(long, default_value_t = 30)]
    runs: usize,
    /// First seed (default: the scenario's seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Override the scenario duration, s.
    #[arg(long)]
    duration_s: Option<f64>,
    /// Worker threads (default: the number of cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Output directory (default: navbox-out/<scenario>-mc).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override any scenario value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

/// Print a line on standard output; a closed pipe (`navbox ... | head`) silently ends the
/// printing, never the program (and never with a panic).
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

fn main() -> ExitCode {
    navbox_runtime::process::init_logging("navbox");
    if let Err(e) = navbox_runtime::process::ensure_open_file_limit() {
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "navbox: error: {e}");
        return ExitCode::FAILURE;
    }
    let cli = Cli::parse();
    match dispatch(cli.cmd.unwrap_or(Cmd::Run(RunArgs {
        scenario: "default".into(),
        ..Default::default()
    }))) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            use std::io::Write as _;
            let _ = writeln!(std::io::stderr(), "navbox: error: {}", error_chain(&e));
            ExitCode::FAILURE
        }
    }
}

fn dispatch(cmd: Cmd) -> anyhow::Result<()> {
    match cmd {
        Cmd::Mc(a) => {
            let mut set = a.set.clone();
            if let Some(d) = a.duration_s {
                set.push(format!("duration_s={d}"));
            }
            let sc =
                load(&a.scenario, &set).map_err(|e| anyhow::anyhow!("invalid scenario: {e}"))?;
            let seed0 = a.seed.unwrap_or(sc.seed);
            let threads = a.threads.unwrap_or_else(|| {
                std::thread::available_parallelism()
                    .map(|n| n.get())
                    .unwrap_or(1)
            });
            let out = a
                .out
                .unwrap_or_else(|| PathBuf::from("navbox-out").join(format!("{}-mc", sc.name)));
            std::fs::create_dir_all(&out)
                .with_context(|| format!("--out {}: cannot create it", out.display()))?;
            let t0 = std::time::Instant::now();
            let runs = navbox::mc::monte_carlo(&sc, a.runs, seed0, threads, true)?;
            let wall = t0.elapsed().as_secs_f64();
            let j = navbox::mc::mc_json(&sc, &runs, wall);
            let path = out.join("mc.json");
            navbox_common::fsutil::write_atomic(
                &path,
                serde_json::to_string_pretty(&j)?.as_bytes(),
            )?;
            say!(
                "navbox mc: {} runs of {} ({} s each) in {:.1} s on {} threads",
                runs.len(),
                sc.name,
                sc.duration_s,
                wall,
                threads
            );
            // Each error block's headline statistic over runs: the error at the end for
            // free-inertial runs and outages, the p95 over time for the integrated phase.
            let stat_of = |block: &str| match block {
                "free_inertial" | "outage" => "final",
                _ => "p95",
            };
            if let Some(serde_json::Value::Object(blocks)) = j.pointer("/errors") {
                for (block, v) in blocks {
                    let stat = stat_of(block);
                    for (k, unit) in [
                        ("pos_m", "m"),
                        ("vel_mps", "m/s"),
                        ("att_arcmin", "arcmin"),
                        ("att_pivot_axis_arcmin", "arcmin"),
                    ] {
                        let g = |p: &str| {
                            v.pointer(&format!("/{k}/{stat}/{p}"))
                                .and_then(|v| v.as_f64())
                                .unwrap_or(f64::NAN)
                        };
                        say!(
                            "  {block}.{k}.{stat}: p50 {:>10.4}  p95 {:>10.4}  max {:>10.4} {unit}",
                            g("p50"),
                            g("p95"),
                            g("max")
                        );
                    }
                }
            }
            for p in ["convergence_s", "sensor_errors/gyro_bias_radps/final"] {
                if let Some(v) = j.pointer(&format!("/{p}")) {
                    let g = |s: &str| v.get(s).and_then(|x| x.as_f64()).unwrap_or(f64::NAN);
                    say!(
                        "  {}: p50 {:.4e}  p95 {:.4e}  max {:.4e}",
                        p.replace('/', "."),
                        g("p50"),
                        g("p95"),
                        g("max")
                    );
                }
            }
            say!("  written {}", path.display());
            Ok(())
        }
        Cmd::Pvt {
            obs,
            nav,
            out,
            elevation_mask_deg,
            frequencies,
            no_smoothing,
        } => {
            let opts = gnss_receiver::gnss::PvtOptions {
                spp: gnss_receiver::gnss::SppOptions {
                    elevation_mask_deg,
                    ..Default::default()
                },
                frequencies,
                hatch: (!no_smoothing).then(Default::default),
                ..Default::default()
            };
            pvt(&obs, &nav, &out, &opts)
        }
        Cmd::Scenarios => {
            use std::io::Write;
            let w = BUILTIN.iter().map(|(n, _)| n.len()).max().unwrap_or(0);
            let mut out = std::io::stdout().lock();
            for (name, _) in BUILTIN {
                let sc = load(name, &[]).map_err(|e| anyhow::anyhow!("{e}"))?;
                let line = writeln!(
                    out,
                    "{name:<w$} {:>6.0} s  {}",
                    sc.duration_s, sc.description
                );
                // A closed pipe (`navbox scenarios | head`) ends the listing, quietly.
                match line {
                    Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
                    other => other?,
                }
            }
            Ok(())
        }
        Cmd::Install(a) => {
            let mut set = a.set.clone();
            if let Some(d) = a.duration_s {
                set.push(format!("duration_s={d}"));
            }
            set.push("mode=\"realtime\"".into());
            let scenario =
                load(&a.scenario, &set).map_err(|e| anyhow::anyhow!("invalid scenario: {e}"))?;
            let req = navbox::install::InstallRequest {
                prefix: a.prefix,
                destdir: a.destdir,
                confdir: a.confdir,
                cpus: a.cpus,
                scenario,
                bin_dir: navbox::supervise::bin_dir(),
            };
            let done = navbox::install::install(&req).context("navbox install")?;
            for f in &done.files {
                say!("  {}", f.display());
            }
            say!(
                "installed: binaries in {}, units in {}, configurations in {}",
                done.bindir.display(),
                done.unitdir.display(),
                done.confdir.display()
            );
            say!(
                "then (as root): systemd-sysusers && systemctl daemon-reload && \
                 systemctl enable --now navbox.target"
            );
            Ok(())
        }
        Cmd::Epoch { file, margin_s } => {
            if !(margin_s.is_finite() && (0.0..=3600.0).contains(&margin_s)) {
                anyhow::bail!("--margin-s {margin_s}: must be in [0, 3600] s");
            }
            let t0 = navbox_runtime::process::write_epoch(
                &file,
                std::time::Duration::from_secs_f64(margin_s),
            )?;
            say!(
                "epoch {} written: scenario time 0 at CLOCK_MONOTONIC {} ns",
                file.display(),
                t0.ns()
            );
            Ok(())
        }
        Cmd::Export { input, out } => {
            if !input.is_dir() {
                anyhow::bail!(
                    "--in {}: no such directory (give a run's output directory)",
                    input.display()
                );
            }
            let rec = if input.join("rec").is_dir() {
                input.join("rec")
            } else {
                input.clone()
            };
            let out = out.unwrap_or_else(|| input.join("csv"));
            for (path, rows) in navbox::export::export_dir(&rec, &out)? {
                say!("{:>9} rows  {}", rows, path.display());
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
            let term = navbox_runtime::process::install_termination_handler();
            let req = RunRequest {
                scenario,
                out_dir: out,
                bin_dir: navbox::supervise::bin_dir(),
                print: true,
                in_process: a.in_process,
                restart: a.restart,
            };
            run(&req, &term).context("navbox run")?;
            Ok(())
        }
    }
}

fn pvt(
    obs: &std::path::Path,
    nav: &[PathBuf],
    out: &std::path::Path,
    opts: &gnss_receiver::gnss::PvtOptions,
) -> anyhow::Result<()> {
    use gnss_receiver::gnss;
    let mut nav_data = gnss::read_nav(&nav[0])?;
    for n in &nav[1..] {
        nav_data.merge(gnss::read_nav(n)?);
    }
    let obs_data = gnss::read_obs(obs)?;
    let names: Vec<String> = nav.iter().map(|p| p.display().to_string()).collect();
    let run = gnss::solve_obs(&obs_data, &nav_data, &names.join("+"), opts)?;
    for w in &run.warnings {
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "navbox pvt: warning: {w}");
    }
    let sols = run.solutions;
    std::fs::create_dir_all(out)
        .with_context(|| format!("--out {}: cannot create it as a directory", out.display()))?;
    let csv = out.join("pvt.csv");
    gnss::write_pvt_csv(&csv, &sols)?;
    let fixes: Vec<&gnss::EpochSolution> = sols.iter().filter(|s| s.has_fix()).collect();
    say!("navbox pvt: {} epochs, {} fixes", sols.len(), fixes.len());
    for n in &run.notes {
        say!("  {n}");
    }
    if !fixes.is_empty() {
        let n = fixes.len() as f64;
        let sats = fixes.iter().map(|s| s.sats_used.len() as f64).sum::<f64>() / n;
        let pdop = fixes.iter().map(|s| s.dop.pdop).sum::<f64>() / n;
        let alarms = sols.iter().filter(|s| s.raim.fault_detected).count();
        let excl = sols.iter().filter(|s| s.raim.excluded.is_some()).count();
        say!(
            "  satellites used (mean) {sats:.1}, PDOP (mean) {pdop:.2}, RAIM detections {alarms}, exclusions {excl}"
        );
        if let Some(truth) = obs_data.header.approx_pos_ecef_m {
            let errs: Vec<f64> = fixes
                .iter()
                .map(|s| (s.pos_ecef_m - truth).norm())
                .collect();
            let rms = (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
            let max = errs.iter().copied().fold(0.0, f64::max);
            say!("  against the header APPROX POSITION XYZ: 3D RMS {rms:.2} m, max {max:.2} m");
        }
    }
    for (reason, count) in gnss::pvt_file::rejection_counts(&sols) {
        say!("  satellites rejected: {reason}: {count}");
    }
    say!("  written {}", csv.display());
    Ok(())
}

/// An error and its causes on one line, each cause once (a cause whose text is already in
/// the message is not repeated).
fn error_chain(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for c in e.chain() {
        let c = c.to_string();
        if text.contains(&c) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&c);
    }
    text
}
