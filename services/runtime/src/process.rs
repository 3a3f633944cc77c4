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
//!
//! Started by the launcher, a process learns scenario time 0 on `CLOCK_MONOTONIC` through the
//! start handshake on stdin; started by systemd (`--epoch-file FILE`), from the epoch file
//! `navbox epoch` wrote when the system started ([`write_epoch`]). Either way, a real-time
//! process that starts after time 0 has passed was restarted into a running system: it
//! *rejoins* ([`Service::rejoin`]) instead of starting from the beginning.
//!
//! Under systemd (`Type=notify`) it tells the service manager `READY=1` once its ports are
//! open and it knows time 0, a `STATUS=` line on each change of state, and `WATCHDOG=1` from
//! the runner's loop at half the `WatchdogSec=` period, so a stalled loop gets the process
//! restarted. It locks its memory (`mlockall`) when allowed and says in its log when not.

use crate::carrier::IpcCarrier;
use crate::clock::MonotonicClock;
use crate::faults::FaultStage;
use crate::runner::{ReceiveMode, RunError, Runner, RunnerConfig};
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
use std::cell::RefCell;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::rc::Rc;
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
    /// Where the domain's iceoryx2 root directory lives (default
    /// `transport::DEFAULT_ROOT_BASE`, under `/tmp`); a deployment names one outside `/tmp`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ipc_root: Option<PathBuf>,
    /// How a waiting process learns that its inputs arrived (`run.receive`).
    #[serde(default)]
    pub receive: ReceiveMode,
    /// CPUs per process name (`run.cpu_affinity`); a process not named keeps its CPUs.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub cpu_affinity: std::collections::BTreeMap<String, Vec<usize>>,
    /// `SCHED_FIFO` priority per process name (`run.fifo_priority`).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub fifo_priority: std::collections::BTreeMap<String, u8>,
    /// What the process writes into `out_dir` as it runs (default: everything).
    #[serde(default, skip_serializing_if = "Recording::is_all")]
    pub recording: Recording,
    /// Topic faults to inject on this process's outputs (`navbox chaos`; see
    /// [`crate::faults`]). Empty: no fault stage at all.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<crate::faults::TopicFault>,
}

/// What a service process writes into the run directory while it runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Recording {
    /// Every message to `rec/` and the receiver's side outputs (RINEX, NMEA): what
    /// `navbox run` evaluates afterwards. Grows with the run (~0.5 GB per simulated hour).
    #[default]
    All,
    /// Nothing that grows with the run: no recordings, no side outputs (reports, logs and
    /// the nav computer's fixed-size checkpoint only). For soaks: a monitor evaluates the
    /// live topics instead (`navbox soak`).
    None,
}

impl Recording {
    pub fn is_all(&self) -> bool {
        *self == Recording::All
    }
}

impl RunConfig {
    pub fn rec_dir(&self) -> PathBuf {
        self.out_dir.join("rec")
    }
    /// Where a service writes its side outputs (RINEX, NMEA), if it writes them.
    pub fn side_output_dir(&self) -> Option<&Path> {
        match self.recording {
            Recording::All => Some(&self.out_dir),
            Recording::None => None,
        }
    }
    pub fn proc_dir(&self) -> PathBuf {
        self.out_dir.join("proc")
    }
    /// The scenario's end.
    pub fn end(&self) -> ScenarioTime {
        ScenarioTime::from_s(self.duration_s)
    }
    /// The runner settings of this run. In real time a peer that died is waited for
    /// [`PEER_REJOIN_WAIT`] (it may be restarted and rejoin); in lockstep it fails the run.
    pub fn runner_config(&self) -> RunnerConfig {
        let mut c = RunnerConfig::new(self.mode, self.end());
        c.peer_timeout = std::time::Duration::from_secs_f64(self.peer_timeout_s);
        c.receive = self.receive;
        if self.mode == Mode::Realtime {
            c.peer_rejoin_wait = Some(PEER_REJOIN_WAIT.max(2 * c.peer_timeout));
        }
        c
    }
    /// The iceoryx2 domain of this run.
    pub fn domain(&self) -> Result<Domain, TransportError> {
        match &self.ipc_root {
            Some(base) => Domain::with_root_base(&self.domain, base),
            None => Domain::new(&self.domain),
        }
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
        for (i, f) in self.faults.iter().enumerate() {
            f.validate()
                .map_err(|e| ConfigError::new("run", format!("run.faults[{i}]"), e))?;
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

/// Real time: how long a process waits for a peer whose node died or is gone to rejoin
/// before it fails (systemd restarts a unit after `RestartSec=`, the launcher's `--restart`
/// at once; either takes well under a second plus the process's own start).
pub const PEER_REJOIN_WAIT: std::time::Duration = std::time::Duration::from_secs(30);

/// A process that starts this long after scenario time 0 has passed joins a running system.
/// The first step it takes is this far ahead of now, so it is on time.
pub const JOIN_LEAD_NS: u64 = 50_000_000;

/// Exit status of a process stopped by SIGTERM, SIGINT or SIGHUP (128 + SIGTERM): not a
/// failure (units list it in `SuccessExitStatus=`), not a completed run either.
pub const EXIT_TERMINATED: u8 = 143;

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
        // An I/O cause in full (out of descriptors: the limit; see io_error_text).
        let st = match s.downcast_ref::<std::io::Error>() {
            Some(io) => navbox_common::fsutil::io_error_text(io),
            None => s.to_string(),
        };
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
    /// Service configuration written by the launcher or `navbox install` (JSON).
    #[arg(long)]
    config: PathBuf,
    /// Take scenario time 0 from this epoch file (written by `navbox epoch`, e.g. by
    /// `navbox-epoch.service`) instead of the launcher's start handshake on stdin.
    #[arg(long)]
    epoch_file: Option<PathBuf>,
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
    let mut notify = SdNotify::from_env();
    match run_process(process, &args, build, &term, &mut notify) {
        Ok(r) => {
            tracing::info!(outcome = %r.outcome, completed_s = r.completed_s, "{name} finished");
            notify.send(&[sd_notify::NotifyState::Stopping, status("finished")]);
            ExitCode::SUCCESS
        }
        Err(ProcessError::Run(RunError::Terminated)) => {
            tracing::info!("{name} stopped on request (signal)");
            notify.send(&[
                sd_notify::NotifyState::Stopping,
                status("stopped on request"),
            ]);
            ExitCode::from(EXIT_TERMINATED)
        }
        Err(e) => {
            report_fatal(name, &e);
            let text = format!("failed: {e}");
            notify.send(&[status(&text)]);
            ExitCode::FAILURE
        }
    }
}

fn status(text: &str) -> sd_notify::NotifyState<'_> {
    sd_notify::NotifyState::Status(text)
}

/// The service manager's notification socket (systemd `Type=notify`) and its watchdog:
/// inert when the process was not started by one (`NOTIFY_SOCKET` unset).
pub struct SdNotify {
    enabled: bool,
    /// Send `WATCHDOG=1` this often: half of `WATCHDOG_USEC`, as `sd_watchdog_enabled(3)`
    /// advises.
    watchdog_period: Option<std::time::Duration>,
    last_ping: std::time::Instant,
}

impl SdNotify {
    pub fn from_env() -> Self {
        SdNotify {
            enabled: std::env::var_os("NOTIFY_SOCKET").is_some(),
            watchdog_period: sd_notify::watchdog_enabled().map(|d| d / 2),
            last_ping: std::time::Instant::now(),
        }
    }
    /// The watchdog period in use (half of `WatchdogSec=`), if the watchdog is on.
    pub fn watchdog_period(&self) -> Option<std::time::Duration> {
        self.watchdog_period
    }
    fn send(&mut self, states: &[sd_notify::NotifyState]) {
        if !self.enabled {
            return;
        }
        if let Err(e) = sd_notify::notify(states) {
            tracing::warn!(error = %e, "cannot notify the service manager (NOTIFY_SOCKET)");
            self.enabled = false;
        }
    }
}

impl crate::runner::Liveness for SdNotify {
    fn alive(&mut self) {
        let Some(period) = self.watchdog_period else {
            return;
        };
        if self.last_ping.elapsed() >= period {
            self.last_ping = std::time::Instant::now();
            self.send(&[sd_notify::NotifyState::Watchdog]);
        }
    }
    fn status(&mut self, text: &str) {
        self.send(&[status(text)]);
    }
}

/// Whether this process may lock its memory without later allocations failing:
/// `CAP_IPC_LOCK`, or an unlimited `RLIMIT_MEMLOCK` (`LimitMEMLOCK=infinity`). With a
/// finite limit `mlockall(MCL_FUTURE)` would succeed and then make an allocation beyond the
/// limit fail, so it is not tried.
fn memory_lock_allowed() -> Result<(), String> {
    const CAP_IPC_LOCK: u32 = 14;
    let cap = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1 << CAP_IPC_LOCK) != 0);
    if cap {
        return Ok(());
    }
    let mut rl = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit on a struct we own.
    if unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut rl) } == 0
        && rl.rlim_cur == libc::RLIM_INFINITY
    {
        return Ok(());
    }
    Err(format!(
        "RLIMIT_MEMLOCK is {} KiB and the process lacks CAP_IPC_LOCK (set LimitMEMLOCK=infinity \
         in the unit, or `ulimit -l unlimited`)",
        rl.rlim_cur / 1024
    ))
}

/// The three service processes' names (as in `run.cpu_affinity` and the units).
pub const PROCESS_NAMES: [&str; 3] = [
    SourceId::SERVICES[0].process_name(),
    SourceId::SERVICES[1].process_name(),
    SourceId::SERVICES[2].process_name(),
];

/// CPUs online on this machine.
pub fn online_cpus() -> usize {
    // SAFETY: sysconf takes a name only.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n < 1 { 1 } else { n as usize }
}

/// Run this process on `cpus` (`sched_setaffinity`), as systemd's `CPUAffinity=` does for
/// the units.
pub fn pin_to_cpus(cpus: &[usize]) -> Result<(), String> {
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET writes inside it for indices
    // below CPU_SETSIZE (checked); sched_setaffinity reads the set we own.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        for &c in cpus {
            if c >= libc::CPU_SETSIZE as usize {
                return Err(format!("CPU {c} is beyond CPU_SETSIZE"));
            }
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(format!(
                "sched_setaffinity({cpus:?}): {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    Ok(())
}

/// Real time: timed waits (the wake listener's `ppoll`, `clock_nanosleep`) wake when asked,
/// not up to the default 50 us timer slack later.
fn tighten_timer_slack() {
    // SAFETY: prctl with an integer argument.
    if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) } != 0 {
        tracing::warn!(
            "timer slack not reduced: {}",
            std::io::Error::last_os_error()
        );
    }
}

/// Lock the process's memory (`mlockall(MCL_CURRENT | MCL_FUTURE)`) when allowed, so no page
/// fault or swap-in lands in the real-time loop; say in the log which it was. Returns
/// whether memory is locked.
pub fn lock_memory() -> bool {
    if let Err(why) = memory_lock_allowed() {
        tracing::warn!("memory not locked (pages may fault in the loop): {why}");
        return false;
    }
    // SAFETY: mlockall takes flags only.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        tracing::info!("memory locked (mlockall MCL_CURRENT | MCL_FUTURE)");
        true
    } else {
        let e = std::io::Error::last_os_error();
        tracing::warn!("memory not locked (pages may fault in the loop): mlockall: {e}");
        false
    }
}

/// The epoch file: scenario time 0 on `CLOCK_MONOTONIC` for processes started without the
/// launcher, one line `<t0_mono_ns> <boot id>`. `CLOCK_MONOTONIC` counts from boot, so an
/// epoch of another boot is refused rather than misread.
fn boot_id() -> String {
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id")
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

/// Write a new epoch, `margin` from now, to `path` (atomically). Returns `t0`.
pub fn write_epoch(path: &Path, margin: std::time::Duration) -> Result<MonoTime, FileError> {
    let t0 = crate::clock::mono_now().plus_ns(margin.as_nanos() as u64);
    write_atomic(path, format!("{} {}\n", t0.ns(), boot_id()).as_bytes())?;
    Ok(t0)
}

/// Read the epoch in `path`.
pub fn read_epoch(path: &Path) -> Result<MonoTime, ProcessError> {
    let text = read_input_text(path).map_err(|e| {
        ProcessError::Handshake(format!(
            "{e} (the epoch file is written when the system starts: `navbox epoch --file {}`, \
             navbox-epoch.service)",
            path.display()
        ))
    })?;
    let mut it = text.split_whitespace();
    let t0 = it
        .next()
        .and_then(|v| v.parse::<u64>().ok())
        .ok_or_else(|| {
            ProcessError::Handshake(format!(
                "{}: expected `<t0_mono_ns> <boot id>`, got {text:?}",
                path.display()
            ))
        })?;
    let boot = it.next().unwrap_or_default();
    if boot != boot_id() {
        return Err(ProcessError::Handshake(format!(
            "{}: written during another boot ({boot:?}); CLOCK_MONOTONIC has restarted since: \
             start the system again (navbox-epoch.service)",
            path.display()
        )));
    }
    Ok(MonoTime::from_ns(t0))
}

fn run_process<S: DeserializeOwned>(
    process: SourceId,
    args: &Args,
    build: impl FnOnce(&S, &RunConfig) -> Result<Box<dyn Service>, ServiceError>,
    term: &AtomicBool,
    notify: &mut SdNotify,
) -> Result<ProcessReport, ProcessError> {
    let cfg: ProcessConfig<S> = read_process_config(&args.config)?;
    cfg.run.validate()?;
    let mut svc = build(&cfg.service, &cfg.run)?;
    if svc.id() != process {
        return Err(ProcessError::Service(ServiceError::Other(format!(
            "the {} binary built a {} service",
            process.process_name(),
            svc.id().process_name()
        ))));
    }
    let inputs: Vec<TopicId> = svc.inputs().iter().map(|s| s.topic).collect();
    let outputs = svc.outputs();
    let domain = cfg.run.domain()?;
    let mut carrier = IpcCarrier::open(&domain, process, &inputs, &outputs, &cfg.run.members)?;
    let faults: Vec<crate::faults::TopicFault> = cfg
        .run
        .faults
        .iter()
        .filter(|f| crate::faults::fault_topic(&f.topic).is_some_and(|t| outputs.contains(&t)))
        .cloned()
        .collect();
    let stage = (!faults.is_empty()).then(|| {
        tracing::warn!(
            faults = faults.len(),
            "fault injection on this process's outputs"
        );
        Rc::new(RefCell::new(FaultStage::new(&faults, cfg.run.seed)))
    });
    if let Some(s) = &stage {
        carrier.set_faults(Rc::clone(s));
    }
    let mut file_sink;
    let mut null_sink = crate::runner::NullSink;
    let sink: &mut dyn crate::runner::Sink = match cfg.run.recording {
        Recording::All => {
            file_sink = FileSink::new(&cfg.run.rec_dir());
            &mut file_sink
        }
        Recording::None => &mut null_sink,
    };
    lock_memory();
    if let Some(cpus) = cfg.run.cpu_affinity.get(process.process_name()) {
        pin_to_cpus(cpus).map_err(|e| {
            ProcessError::Limit(format!("run.cpu_affinity.{}: {e}", process.process_name()))
        })?;
        tracing::info!(?cpus, "pinned (run.cpu_affinity)");
    }
    if let Some(&prio) = cfg.run.fifo_priority.get(process.process_name()) {
        let p = libc::sched_param {
            sched_priority: i32::from(prio),
        };
        // SAFETY: plain syscall on this process with a parameter we own.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
            tracing::info!(prio, "SCHED_FIFO (run.fifo_priority)");
        } else {
            tracing::warn!(
                prio,
                "run.fifo_priority not applied (normal scheduling): sched_setscheduler: {}",
                std::io::Error::last_os_error()
            );
        }
    }
    if cfg.run.mode == Mode::Realtime {
        tighten_timer_slack();
    }
    let t0 = match &args.epoch_file {
        Some(f) => read_epoch(f)?,
        None => handshake()?,
    };
    let name = process.process_name();
    let now = crate::clock::mono_now();
    let mode = cfg.run.mode.as_str();
    let state = if cfg.run.mode == Mode::Realtime && now > t0 {
        // Time 0 has passed: this process was restarted into a running system.
        let at = ScenarioTime::from_ns(now.ns() - t0.ns() + JOIN_LEAD_NS);
        let what = svc.rejoin(at)?;
        carrier.set_joined_late();
        tracing::warn!(
            at_s = at.as_s(),
            "{name} restarted into a running system: {what}"
        );
        format!("running ({mode}): rejoined at {at}: {what}")
    } else {
        format!("running ({mode})")
    };
    if let Some(p) = notify.watchdog_period() {
        tracing::info!(
            period_ms = p.as_millis() as u64,
            "watchdog pings (sd_notify)"
        );
    }
    notify.send(&[sd_notify::NotifyState::Ready, status(&state)]);
    let mut rc = cfg.run.runner_config();
    rc.realtime = Some(RealtimeMap { t0 });
    let clock = MonotonicClock;
    let runner = Runner::new(vec![svc], carrier, &clock, sink, rc, term).with_liveness(notify);
    let (result, outcome) = runner.run();
    let report = outcome.reports.into_iter().next().unwrap_or_default();
    let written = write_report(&cfg.run.proc_dir(), &report);
    if let Some(s) = &stage {
        let path = cfg.run.proc_dir().join(format!("{name}.faults.json"));
        let text = serde_json::to_string_pretty(&s.borrow().stats())
            .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
        write_atomic(&path, text.as_bytes())?;
    }
    result?;
    written?;
    Ok(report)
}
