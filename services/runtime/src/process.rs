//! The process glue every service binary shares: `<service> --config FILE.json` reads its
//! configuration (written by the launcher), builds its [`Service`], opens its iceoryx2 ports,
//! does the start handshake, runs the one [`Runner`] and writes its report.
//!
//! Failure handling, the same in every service:
//! - the process dies with its launcher (`PR_SET_PDEATHSIG` = SIGTERM, checked against the
//!   launcher's pid in `NAVBOX_LAUNCHER_PID`), so a `kill -9` of the launcher orphans nothing;
//! - SIGINT, SIGTERM and SIGHUP stop it cleanly (its iceoryx2 resources are released);
//! - a fatal error (or a panic) is written as one `ERROR: ...` line to standard output,
//!   which is the launcher's pipe, not a file: the cause reaches the user even when the disk
//!   is full and the log cannot be written; it also goes to the log (stderr), best effort;
//! - the report is written atomically to `<out>/proc/<process>.json`, also after a failure.

use crate::carrier::IpcCarrier;
use crate::clock::MonotonicClock;
use crate::runner::{RunError, Runner, RunnerConfig};
use crate::sink::FileSink;
use crate::transport::{Domain, TransportError};
use navbox_common::config::ConfigError;
use navbox_common::fsutil::{FileError, read_input_text, write_atomic};
use navbox_common::report::ProcessReport;
use navbox_common::service::{Service, ServiceError};
use navbox_common::time::{Mode, MonoTime, RealtimeMap, ScenarioTime};
use navbox_protocol::{SourceId, TopicId};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Run parameters every service process receives from the launcher.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub scenario: String,
    pub seed: u64,
    pub mode: Mode,
    pub duration_s: f64,
    /// iceoryx2 domain id (see [`Domain`]).
    pub domain: String,
    /// Run output directory (recordings go to `<out>/rec`, reports to `<out>/proc`).
    pub out_dir: PathBuf,
    /// Wall time a process waits on a silent peer before checking it, s.
    pub peer_timeout_s: f64,
    /// The services of the run.
    pub members: Vec<SourceId>,
}

impl RunConfig {
    pub fn rec_dir(&self) -> PathBuf {
        self.out_dir.join("rec")
    }
    pub fn proc_dir(&self) -> PathBuf {
        self.out_dir.join("proc")
    }
    /// The scenario's end.
    pub fn end(&self) -> ScenarioTime {
        ScenarioTime::from_s(self.duration_s)
    }
    /// The runner settings of this run.
    pub fn runner_config(&self) -> RunnerConfig {
        let mut c = RunnerConfig::new(self.mode, self.end());
        c.peer_timeout = std::time::Duration::from_secs_f64(self.peer_timeout_s);
        c
    }
    /// Check the values a launcher could not have produced (a hand-written file).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return Err(ConfigError::new(
                "run",
                "run.duration_s",
                "must be finite and > 0",
            ));
        }
        if !(self.peer_timeout_s.is_finite() && (0.1..=3600.0).contains(&self.peer_timeout_s)) {
            return Err(ConfigError::new(
                "run",
                "run.peer_timeout_s",
                format!("must be in [0.1, 3600] s, got {}", self.peer_timeout_s),
            ));
        }
        Ok(())
    }
}

/// A service process's configuration file: the run, and the service's own section.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessConfig<S> {
    pub run: RunConfig,
    pub service: S,
}

/// Why a service process stopped.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    File(#[from] FileError),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("start handshake: {0}")]
    Handshake(String),
    /// A resource limit of the operating system too low to run.
    #[error("{0}")]
    Limit(String),
}

/// Process-wide termination flag set by SIGINT, SIGTERM and SIGHUP. iceoryx2's own
/// handlers are disabled (see `transport`), so there is one mechanism everywhere.
pub fn install_termination_handler() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        // Registration only fails for forbidden signals; these are always allowed.
        let _ = signal_hook::flag::register(sig, Arc::clone(&flag));
    }
    flag
}

/// File descriptors a navbox process needs (iceoryx2 keeps ~20-40 open per process: shared
/// memory segments, event sockets, its node's files; plus logs, recordings and pipes).
pub const MIN_OPEN_FILES: u64 = 64;

/// Make sure this process may open [`MIN_OPEN_FILES`] files: raise the soft limit towards the
/// hard one if needed, or name the limit as the cause (iceoryx2 itself reports only an
/// "internal failure" when it runs out of descriptors).
pub fn ensure_open_file_limit() -> Result<u64, String> {
    // SAFETY: getrlimit/setrlimit on a struct we own.
    let mut rl = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut rl) } != 0 {
        return Ok(0);
    }
    if rl.rlim_cur >= MIN_OPEN_FILES {
        return Ok(rl.rlim_cur);
    }
    if rl.rlim_max >= MIN_OPEN_FILES {
        let want = libc::rlimit {
            rlim_cur: rl.rlim_max.min(1024),
            rlim_max: rl.rlim_max,
        };
        if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &want) } == 0 {
            return Ok(want.rlim_cur);
        }
    }
    Err(format!(
        "the file-descriptor limit (RLIMIT_NOFILE) is {} (hard {}); a navbox process needs at \
         least {MIN_OPEN_FILES}: raise it (ulimit -n {MIN_OPEN_FILES}, or LimitNOFILE= in a unit)",
        rl.rlim_cur, rl.rlim_max
    ))
}

/// The environment variable through which the launcher tells its children its pid.
pub const LAUNCHER_PID_ENV: &str = "NAVBOX_LAUNCHER_PID";

/// Die (SIGTERM) when the launcher dies; exit at once if it is already gone.
pub fn die_with_parent() {
    // SAFETY: prctl(PR_SET_PDEATHSIG) takes a signal number; no memory is passed.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) };
    if let Some(launcher) = std::env::var(LAUNCHER_PID_ENV)
        .ok()
        .and_then(|v| v.parse::<i32>().ok())
    {
        // SAFETY: getppid has no preconditions.
        if unsafe { libc::getppid() } != launcher {
            let _ = writeln!(
                std::io::stderr(),
                "the launcher (pid {launcher}) is gone; exiting"
            );
            std::process::exit(3);
        }
    }
}

/// Logs to stderr (the process's log file), no colour codes, level from `NAVBOX_LOG`
/// (default `info`). Levels: error = the process stops; warn = degraded but running;
/// info = lifecycle; debug/trace = diagnostics, never per sample above debug. A log that
/// cannot be written (disk full) is dropped, never a panic.
pub fn init_logging(process: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("NAVBOX_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .with_target(false)
        .log_internal_errors(false)
        .try_init();
    tracing::debug!(process, "logging initialised");
}

/// Report a fatal error: one line on stdout (the launcher's pipe), and the log. Causes
/// already contained in the message are not repeated.
pub fn report_fatal(process: &str, e: &dyn std::error::Error) {
    let mut text = e.to_string();
    let mut src = e.source();
    while let Some(s) = src {
        let st = s.to_string();
        if !text.contains(&st) {
            text.push_str(": ");
            text.push_str(&st);
        }
        src = s.source();
    }
    let line = text.replace('\n', " | ");
    let _ = writeln!(std::io::stdout(), "ERROR: {line}");
    let _ = std::io::stdout().flush();
    let _ = writeln!(std::io::stderr(), "{process}: error: {text}");
}

/// Start handshake on stdin/stdout: print `READY` once all ports exist, then wait for
/// `START <t0_mono_ns>` from the launcher. Returns `t0`, the monotonic time of scenario
/// time 0 (real time; in lockstep for reference only).
pub fn handshake() -> Result<MonoTime, ProcessError> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "READY").map_err(|e| ProcessError::Handshake(e.to_string()))?;
    out.flush()
        .map_err(|e| ProcessError::Handshake(e.to_string()))?;
    drop(out);
    let mut line = String::new();
    let n = std::io::stdin()
        .lock()
        .read_line(&mut line)
        .map_err(|e| ProcessError::Handshake(e.to_string()))?;
    if n == 0 {
        return Err(ProcessError::Handshake(
            "the launcher closed stdin before START".into(),
        ));
    }
    line.trim()
        .strip_prefix("START ")
        .and_then(|v| v.parse::<u64>().ok())
        .map(MonoTime::from_ns)
        .ok_or_else(|| {
            ProcessError::Handshake(format!("expected `START <t0_mono_ns>`, got {line:?}"))
        })
}

/// Read a service's JSON configuration file, refusing unknown keys; errors name the key.
pub fn read_process_config<S: DeserializeOwned>(
    path: &Path,
) -> Result<ProcessConfig<S>, ProcessError> {
    let text = read_input_text(path)?;
    let mut de = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        ProcessError::Config(ConfigError::new(
            path.display().to_string(),
            e.path().to_string(),
            e.into_inner().to_string(),
        ))
    })
}

/// Write a report to `<proc_dir>/<process>.json`, atomically.
pub fn write_report(proc_dir: &Path, r: &ProcessReport) -> Result<PathBuf, FileError> {
    let path = proc_dir.join(format!("{}.json", r.process));
    let text =
        serde_json::to_string_pretty(r).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
    write_atomic(&path, text.as_bytes())?;
    Ok(path)
}

#[derive(clap::Parser)]
struct Args {
    /// Service configuration written by the launcher (JSON).
    #[arg(long)]
    config: PathBuf,
}

/// The whole `main` of a service binary: `build` turns the service's configuration section
/// into its [`Service`].
pub fn service_main<S: DeserializeOwned>(
    process: SourceId,
    build: impl FnOnce(&S, &RunConfig) -> Result<Box<dyn Service>, ServiceError>,
) -> ExitCode {
    let name = process.process_name();
    die_with_parent();
    init_logging(name);
    std::panic::set_hook(Box::new(move |info| {
        let _ = writeln!(std::io::stdout(), "ERROR: panic: {info}");
        let _ = writeln!(std::io::stderr(), "{name}: panic: {info}");
    }));
    let args = <Args as clap::Parser>::parse();
    if let Err(e) = ensure_open_file_limit() {
        report_fatal(name, &ProcessError::Limit(e));
        return ExitCode::FAILURE;
    }
    let term = install_termination_handler();
    match run_process(process, &args.config, build, &term) {
        Ok(r) => {
            tracing::info!(outcome = %r.outcome, completed_s = r.completed_s, "{name} finished");
            ExitCode::SUCCESS
        }
        Err(e) => {
            report_fatal(name, &e);
            ExitCode::FAILURE
        }
    }
}

fn run_process<S: DeserializeOwned>(
    process: SourceId,
    config: &Path,
    build: impl FnOnce(&S, &RunConfig) -> Result<Box<dyn Service>, ServiceError>,
    term: &AtomicBool,
) -> Result<ProcessReport, ProcessError> {
    let cfg: ProcessConfig<S> = read_process_config(config)?;
    cfg.run.validate()?;
    let svc = build(&cfg.service, &cfg.run)?;
    if svc.id() != process {
        return Err(ProcessError::Service(ServiceError::Other(format!(
            "the {} binary built a {} service",
            process.process_name(),
            svc.id().process_name()
        ))));
    }
    let inputs: Vec<TopicId> = svc.inputs().iter().map(|s| s.topic).collect();
    let outputs = svc.outputs();
    let domain = Domain::new(&cfg.run.domain)?;
    let carrier = IpcCarrier::open(&domain, process, &inputs, &outputs, &cfg.run.members)?;
    let mut sink = FileSink::new(&cfg.run.rec_dir());
    let t0 = handshake()?;
    let mut rc = cfg.run.runner_config();
    rc.realtime = Some(RealtimeMap { t0 });
    let clock = MonotonicClock;
    let runner = Runner::new(vec![svc], carrier, &clock, &mut sink, rc, term);
    let (result, outcome) = runner.run();
    let report = outcome.reports.into_iter().next().unwrap_or_default();
    let written = write_report(&cfg.run.proc_dir(), &report);
    result?;
    written?;
    Ok(report)
}
