//! Starting, supervising and stopping the three service processes (and, in a run behind a
//! bridge, the two bridge ends beside them: [`ChildSpec`]).
//!
//! * Each child is started with `--config <out>/config/<name>.json`, stdin/stdout piped for
//!   the start handshake (`READY` / `START <t0_mono_ns>`), stderr to `<out>/logs/<name>.log`.
//! * Children are reaped with `wait4`, which also yields their CPU time and peak RSS.
//! * A child that exits non-zero or by a signal fails the run: the others get SIGTERM, then
//!   SIGKILL after a grace period, and the error names the child, its status and its log.
//! * With [`Restart::OnFailure`] (`navbox run --restart on-failure`, real time only) a child
//!   that fails is started again instead, up to [`MAX_RESTARTS`] times, with the same
//!   configuration and the run's `START t0`: it finds time 0 passed and rejoins the running
//!   system (see `navbox_runtime::process`). Its log continues in the same file.
//! * Bridge ends ([`ChildSpec::service`] false) take part in the `READY` handshake (every
//!   child ready, then `START` to the services only); one that dies fails the run like a
//!   dead service, named by its label; they are never restarted.
//! * SIGINT/SIGTERM to the launcher stop the children the same way.
//! * A [`SupervisorHook`] ([`run_services_hooked`]) is called on every turn of the supervision
//!   loop with the live children ([`Children`]: pids, signals, restarts): a soak's monitor
//!   samples them, a fault injector may kill or stop one (and the restart policy applies).
//! * Afterwards the domain's shared-memory files are checked and removed.

use crossbeam::channel::{RecvTimeoutError, unbounded};
use navbox_common::fsutil::{FileError, io_error_text};
use navbox_common::time::MonoNs;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// The three service binaries, in start order.
pub const SERVICES: [&str; 3] = ["nav-computer", "gnss-receiver", "imu-frontend"];

/// One child of a run: a service process, or a bridge end beside them.
#[derive(Debug, Clone, PartialEq)]
pub struct ChildSpec {
    /// Its file stem (`<out>/config/<name>.json`, `<out>/logs/<name>.log`) and the name of
    /// its [`ChildOutcome`].
    pub name: String,
    /// How errors name it (a service: its name).
    pub label: String,
    pub program: PathBuf,
    /// Arguments before `--config <out>/config/<name>.json` (a subcommand).
    pub args: Vec<String>,
    /// A service: sent `START <t0>`, restarted under [`Restart::OnFailure`]. A bridge end:
    /// neither (no stdin), its failure fails the run.
    pub service: bool,
}

impl ChildSpec {
    /// The service binary `name` in `bin_dir`.
    pub fn service(bin_dir: &Path, name: &str) -> Self {
        ChildSpec {
            name: name.to_string(),
            label: name.to_string(),
            program: bin_dir.join(name),
            args: Vec::new(),
            service: true,
        }
    }
    /// The three services, in start order ([`SERVICES`]).
    pub fn services(bin_dir: &Path) -> Vec<Self> {
        SERVICES.iter().map(|n| Self::service(bin_dir, n)).collect()
    }
}

/// What the launcher does when a child fails.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Restart {
    /// The run fails (the default: a failure is reported, not hidden).
    #[default]
    No,
    /// Start the child again; it rejoins the running system (real time only).
    OnFailure,
}

/// Restarts of one child before its failure fails the run (systemd's `StartLimitBurst=`).
pub const MAX_RESTARTS: u32 = 5;

/// How one child ended.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ChildOutcome {
    pub name: String,
    /// Exit code; `None` if killed by a signal.
    pub exit_code: Option<i32>,
    pub signal: Option<i32>,
    /// Of its last run (a restarted child's earlier runs are not counted).
    pub cpu_s: f64,
    pub max_rss_kb: u64,
    /// Times it was restarted after a failure.
    pub restarts: u32,
}

impl ChildOutcome {
    pub fn ok(&self) -> bool {
        self.exit_code == Some(0)
    }
    pub fn describe(&self) -> String {
        match (self.exit_code, self.signal) {
            (Some(c), _) => format!("exited with status {c}"),
            (None, Some(s)) => format!("killed by signal {s} ({})", signal_name(s)),
            _ => "ended".into(),
        }
    }
}

fn signal_name(s: i32) -> &'static str {
    match s {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        _ => "other",
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SuperviseError {
    #[error(
        "cannot start {name} ({path}: its process and the pipes of its stdin/stdout): {}",
        io_error_text(source),
        path = .path.display()
    )]
    Spawn {
        name: String,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{} {} before it was ready{}; its log {}:\n{}", .0.name, .0.status, .0.cause, .0.log.display(), .0.tail)]
    NotReady(Box<ChildFailure>),
    #[error("{} {}{}; the run was stopped. Its log {}:\n{}", .0.name, .0.status, .0.cause, .0.log.display(), .0.tail)]
    ChildFailed(Box<ChildFailure>),
    #[error(
        "not ready within {timeout_s} s (run.start_timeout_s): {names} (still starting; their logs are in {logs})"
    )]
    StartTimeout {
        timeout_s: f64,
        names: String,
        logs: PathBuf,
    },
    #[error("interrupted (SIGINT/SIGTERM); the processes were stopped")]
    Interrupted { outcomes: Vec<ChildOutcome> },
    #[error(transparent)]
    File(#[from] FileError),
    /// The start handshake's `START` could not be written to a child's stdin.
    #[error(
        "cannot send START to {name} (its stdin, a pipe): {}; the run was stopped",
        io_error_text(source)
    )]
    Start {
        name: String,
        source: std::io::Error,
    },
}

/// A child that failed: who, how, its own words, its log.
#[derive(Debug)]
pub struct ChildFailure {
    pub name: String,
    /// `exited with status 1`, `killed by signal 9 (SIGKILL)`.
    pub status: String,
    /// The child's own account of its error (its `ERROR:` line), when it gave one.
    pub cause: String,
    pub log: PathBuf,
    pub tail: String,
}

struct Running {
    name: String,
    label: String,
    service: bool,
    child: Child,
    stdin: Option<ChildStdin>,
    log: PathBuf,
    outcome: Option<ChildOutcome>,
    /// The child's `ERROR:` lines.
    errors: Vec<String>,
    /// Its stdout reader has seen end of file (the child closed its pipe: it exited).
    eof: bool,
    /// Which start of this child it is (0: the first; a restart counts one up), so lines
    /// of an earlier one are not taken for the new one's.
    generation: u32,
}

/// What a child's stdout reader thread forwards: (child, generation, ...).
enum Line {
    Text(usize, u32, String),
    Eof(usize, u32),
}

fn cause_of(r: &Running) -> String {
    match r.errors.last() {
        Some(e) => format!(": {e}"),
        None => String::new(),
    }
}

/// Take what the readers forwarded (at most `wait` for the first line).
fn collect(
    rx: &crossbeam::channel::Receiver<Line>,
    running: &mut [Running],
    ready: &mut [bool],
    wait: Duration,
) {
    let mut first = true;
    loop {
        let got = if first {
            rx.recv_timeout(wait)
        } else {
            rx.try_recv().map_err(|_| RecvTimeoutError::Timeout)
        };
        first = false;
        match got {
            Ok(Line::Text(i, g, _)) | Ok(Line::Eof(i, g)) if running[i].generation != g => {}
            Ok(Line::Text(i, _, line)) => {
                let l = line.trim();
                if l == "READY" {
                    ready[i] = true;
                } else if let Some(e) = l.strip_prefix("ERROR: ") {
                    running[i].errors.push(e.to_string());
                }
            }
            Ok(Line::Eof(i, _)) => running[i].eof = true,
            Err(_) => return,
        }
    }
}

/// After a child exited, give its reader a moment to forward its last lines.
fn settle(
    rx: &crossbeam::channel::Receiver<Line>,
    running: &mut [Running],
    ready: &mut [bool],
    i: usize,
) {
    let end = Instant::now() + Duration::from_millis(500);
    while !running[i].eof && Instant::now() < end {
        collect(rx, running, ready, Duration::from_millis(20));
    }
}

/// Last `n` lines of a log file (for error messages).
pub fn log_tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    let start = lines.len().saturating_sub(n);
    lines[start..]
        .iter()
        .map(|l| format!("    {l}"))
        .collect::<Vec<_>>()
        .join("\n")
}

fn reap(pid: i32, nohang: bool) -> Option<ChildOutcome> {
    let mut status = 0i32;
    let mut ru: libc::rusage = unsafe { core::mem::zeroed() };
    // SAFETY: wait4 on our own child pid with valid out-pointers.
    let r = unsafe {
        libc::wait4(
            pid,
            &mut status,
            if nohang { libc::WNOHANG } else { 0 },
            &mut ru,
        )
    };
    if r != pid {
        return None;
    }
    let cpu = ru.ru_utime.tv_sec as f64
        + ru.ru_utime.tv_usec as f64 * 1e-6
        + ru.ru_stime.tv_sec as f64
        + ru.ru_stime.tv_usec as f64 * 1e-6;
    let (exit_code, signal) = if libc::WIFEXITED(status) {
        (Some(libc::WEXITSTATUS(status)), None)
    } else if libc::WIFSIGNALED(status) {
        (None, Some(libc::WTERMSIG(status)))
    } else {
        (None, None)
    };
    Some(ChildOutcome {
        name: String::new(),
        exit_code,
        signal,
        cpu_s: cpu,
        max_rss_kb: ru.ru_maxrss as u64,
        restarts: 0,
    })
}

fn send_signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a pid we spawned and have not reaped.
    unsafe { libc::kill(pid as i32, sig) };
}

/// Signal child `pid` and everything it started: each child leads its own process group
/// (spawned with `process_group(0)`), so a child's own children (a wrapper script's
/// process, a helper) are stopped with it instead of outliving the run, holding its stdout.
fn signal_group(pid: u32, sig: i32) {
    // SAFETY: kill(2) on the process group our child leads (the group id is its pid, which
    // is not reused while the group has members).
    unsafe { libc::kill(-(pid as i32), sig) };
}

/// Start child `i` (`name`), its stdout forwarded to `tx`; stderr to its log, appended to
/// after a restart.
fn spawn_child(
    spec: &ChildSpec,
    out_dir: &Path,
    i: usize,
    generation: u32,
    tx: &crossbeam::channel::Sender<Line>,
) -> Result<Running, SuperviseError> {
    let name = spec.name.as_str();
    let path = spec.program.clone();
    let log = out_dir.join("logs").join(format!("{name}.log"));
    let cfg = out_dir.join("config").join(format!("{name}.json"));
    let log_file = if generation == 0 {
        std::fs::File::create(&log).map_err(|e| FileError::new(&log, "creating", e))?
    } else {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&log)
            .map_err(|e| FileError::new(&log, "opening", e))?;
        writeln!(f, "--- navbox: restart {generation} of {name} ---")
            .map_err(|e| FileError::new(&log, "writing", e))?;
        f
    };
    let spawned = Command::new(&path)
        .args(&spec.args)
        .arg("--config")
        .arg(&cfg)
        .env(
            navbox_runtime::process::LAUNCHER_PID_ENV,
            std::process::id().to_string(),
        )
        .stdin(if spec.service {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::piped())
        .stderr(log_file)
        .process_group(0)
        .spawn();
    let mut child = spawned.map_err(|source| SuperviseError::Spawn {
        name: spec.label.clone(),
        path,
        source,
    })?;
    let stdout = child.stdout.take();
    let stdin = child.stdin.take();
    let tx = tx.clone();
    std::thread::spawn(move || {
        if let Some(out) = stdout {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                let _ = tx.send(Line::Text(i, generation, line));
            }
        }
        let _ = tx.send(Line::Eof(i, generation));
    });
    Ok(Running {
        name: name.to_string(),
        label: spec.label.clone(),
        service: spec.service,
        child,
        stdin,
        log,
        outcome: None,
        errors: Vec::new(),
        eof: false,
        generation,
    })
}

/// A child as a [`SupervisorHook`] sees it.
#[derive(Debug, Clone, Copy)]
pub struct ChildView<'a> {
    pub name: &'a str,
    pub pid: u32,
    /// Which start of this child (0: the first; each restart counts one up).
    pub generation: u32,
    /// Started and not yet reaped.
    pub running: bool,
}

/// Watches the supervision loop after the start: a soak's monitor, `navbox chaos`'s fault
/// injector. Called from the launcher's one supervision thread; a turn must not block for
/// long (the loop also reaps and restarts the children). Every method has a no-op default.
pub trait SupervisorHook {
    /// Every child is ready; scenario time 0 is `t0` (`CLOCK_MONOTONIC`, ns), sent to them
    /// right after this returns.
    fn started(&mut self, t0: MonoNs) {
        let _ = t0;
    }
    /// One turn of the loop (every [`SupervisorHook::period`] while the children run).
    fn tick(&mut self, t0: MonoNs, children: &Children<'_>) {
        let _ = (t0, children);
    }
    /// How long the loop sleeps between turns (a monitor that must keep up with queues
    /// asks for less than the default 10 ms).
    fn period(&self) -> Duration {
        Duration::from_millis(10)
    }
    /// A child was reaped at `at_mono_ns` (`CLOCK_MONOTONIC`).
    fn exited(&mut self, child: ChildView<'_>, outcome: &ChildOutcome, at_mono_ns: MonoNs) {
        let _ = (child, outcome, at_mono_ns);
    }
    /// A restarted child said `READY` and was sent the run's `START` (it rejoins).
    fn rejoined(&mut self, child: ChildView<'_>, at_mono_ns: MonoNs) {
        let _ = (child, at_mono_ns);
    }
    /// The run's iceoryx2 domain exists (before the children start): a hook may attach
    /// to it read-only (a monitor).
    fn domain_open(&mut self, domain: &navbox_runtime::transport::Domain) {
        let _ = domain;
    }
    /// The children are gone and the domain is about to be checked and removed: release
    /// whatever the hook opened in it.
    fn domain_closing(&mut self) {}
}

/// The hook that observes nothing.
pub struct NoHook;
impl SupervisorHook for NoHook {}

fn view(r: &Running) -> ChildView<'_> {
    ChildView {
        name: &r.name,
        pid: r.child.id(),
        generation: r.generation,
        running: r.outcome.is_none(),
    }
}

/// The children as the supervision loop sees them during a turn.
pub struct Children<'a> {
    running: &'a [Running],
    restarts: &'a [u32],
}

impl Children<'_> {
    /// The children, in start order (the bridge ends, if any, then [`SERVICES`]).
    pub fn iter(&self) -> impl Iterator<Item = ChildView<'_>> {
        self.running.iter().map(view)
    }
    /// The children's names, in start order (the bridge ends, if any, then [`SERVICES`]).
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.running.iter().map(|r| r.name.as_str())
    }
    fn live(&self, name: &str) -> Option<&Running> {
        self.running
            .iter()
            .find(|r| r.name == name && r.outcome.is_none())
    }
    /// The pid of child `name` while it runs (`None` after it exited, until a restart).
    pub fn pid(&self, name: &str) -> Option<u32> {
        self.live(name).map(|r| r.child.id())
    }
    /// Send signal `sig` to child `name` (e.g. `SIGKILL`, `SIGSTOP`, `SIGCONT`); false when
    /// it is not running.
    pub fn signal(&self, name: &str, sig: i32) -> bool {
        match self.live(name) {
            Some(r) => {
                send_signal(r.child.id(), sig);
                true
            }
            None => false,
        }
    }
    /// Times child `name` was restarted after a failure so far.
    pub fn restarts(&self, name: &str) -> u32 {
        self.running
            .iter()
            .position(|r| r.name == name)
            .and_then(|i| self.restarts.get(i).copied())
            .unwrap_or(0)
    }
}

/// How the launcher supervises its services.
#[derive(Debug, Clone, Copy)]
pub struct Supervision {
    /// How far in the future scenario time 0 is placed after all are ready.
    pub realtime_margin: Duration,
    /// What to do when a child fails after the start (see [`Restart`]).
    pub restart: Restart,
    /// How long each child (started or restarted) has to become ready
    /// (`run.start_timeout_s`).
    pub start_timeout: Duration,
}

/// Start the services, run them to completion and return how each ended.
pub fn run_services(
    bin_dir: &Path,
    out_dir: &Path,
    term: &AtomicBool,
    policy: Supervision,
    on_start: impl FnOnce(MonoNs),
) -> Result<Vec<ChildOutcome>, SuperviseError> {
    run_services_hooked(bin_dir, out_dir, term, policy, on_start, &mut NoHook)
}

/// [`run_services`] with a [`SupervisorHook`] called from the supervision loop.
pub fn run_services_hooked(
    bin_dir: &Path,
    out_dir: &Path,
    term: &AtomicBool,
    policy: Supervision,
    on_start: impl FnOnce(MonoNs),
    hook: &mut dyn SupervisorHook,
) -> Result<Vec<ChildOutcome>, SuperviseError> {
    let children = ChildSpec::services(bin_dir);
    run_children_hooked(&children, out_dir, term, policy, on_start, hook)
}

/// [`run_services_hooked`] on any list of children (the services and bridge ends beside
/// them), started in its order: every child `READY`, then `START` to the services. The
/// outcomes are in the same order.
pub fn run_children_hooked(
    children: &[ChildSpec],
    out_dir: &Path,
    term: &AtomicBool,
    policy: Supervision,
    on_start: impl FnOnce(MonoNs),
    hook: &mut dyn SupervisorHook,
) -> Result<Vec<ChildOutcome>, SuperviseError> {
    let Supervision {
        realtime_margin,
        restart,
        start_timeout,
    } = policy;
    let logs = out_dir.join("logs");
    std::fs::create_dir_all(&logs)
        .map_err(|e| FileError::new(&logs, "creating the directory", e))?;
    let (ready_tx, ready_rx) = unbounded::<Line>();
    let mut running: Vec<Running> = Vec::new();
    for (i, spec) in children.iter().enumerate() {
        match spawn_child(spec, out_dir, i, 0, &ready_tx) {
            Ok(r) => running.push(r),
            Err(e) => {
                stop_all(&mut running, Duration::from_secs(2));
                return Err(e);
            }
        }
    }

    // Handshake: all READY, then START.
    let mut ready = vec![false; children.len()];
    let deadline = Instant::now() + start_timeout;
    while !ready.iter().all(|r| *r) {
        if navbox_common_term(term) {
            let outcomes = stop_all(&mut running, Duration::from_secs(3));
            return Err(SuperviseError::Interrupted { outcomes });
        }
        if let Some(f) = poll_exits(&mut running) {
            settle(&ready_rx, &mut running, &mut ready, f);
            let r = &running[f];
            let status = r.outcome.as_ref().map(|o| o.describe()).unwrap_or_default();
            let (name, log, cause) = (r.label.clone(), r.log.clone(), cause_of(r));
            stop_all(&mut running, Duration::from_secs(2));
            return Err(SuperviseError::NotReady(Box::new(ChildFailure {
                name,
                status,
                cause,
                tail: log_tail(&log, 12),
                log,
            })));
        }
        if Instant::now() > deadline {
            let names: Vec<&str> = running
                .iter()
                .zip(&ready)
                .filter(|(_, r)| !**r)
                .map(|(c, _)| c.label.as_str())
                .collect();
            let names = names.join(", ");
            stop_all(&mut running, Duration::from_secs(2));
            return Err(SuperviseError::StartTimeout {
                timeout_s: start_timeout.as_secs_f64(),
                names,
                logs,
            });
        }
        collect(
            &ready_rx,
            &mut running,
            &mut ready,
            Duration::from_millis(20),
        );
    }
    let t0 = navbox_runtime::clock::mono_now().ns() + realtime_margin.as_nanos() as u64;
    on_start(t0);
    hook.started(t0);
    for i in 0..running.len() {
        if let Some(mut stdin) = running[i].stdin.take()
            && let Err(source) = writeln!(stdin, "START {t0}").and_then(|()| stdin.flush())
        {
            let name = running[i].label.clone();
            stop_all(&mut running, Duration::from_secs(2));
            return Err(SuperviseError::Start { name, source });
        }
    }

    // Supervise until all have exited.
    let mut restarts = vec![0u32; children.len()];
    // When each restarted child must be ready by (a restart that never becomes ready would
    // leave the others waiting on it for ever).
    let mut ready_by: Vec<Option<Instant>> = vec![None; children.len()];
    loop {
        if navbox_common_term(term) {
            let outcomes = stop_all(&mut running, Duration::from_secs(5));
            return Err(SuperviseError::Interrupted { outcomes });
        }
        collect(&ready_rx, &mut running, &mut ready, Duration::ZERO);
        let now = Instant::now();
        let late: Vec<&str> = (0..running.len())
            .filter(|&i| !ready[i] && ready_by[i].is_some_and(|t| now > t))
            .map(|i| running[i].label.as_str())
            .collect();
        if !late.is_empty() {
            let names = format!("{} (restarted)", late.join(", "));
            stop_all(&mut running, Duration::from_secs(3));
            return Err(SuperviseError::StartTimeout {
                timeout_s: start_timeout.as_secs_f64(),
                names,
                logs,
            });
        }
        // A restarted child that is ready gets the run's time 0: it rejoins.
        for i in 0..running.len() {
            if ready[i]
                && let Some(mut stdin) = running[i].stdin.take()
            {
                if let Err(source) = writeln!(stdin, "START {t0}").and_then(|()| stdin.flush()) {
                    let name = running[i].label.clone();
                    stop_all(&mut running, Duration::from_secs(3));
                    return Err(SuperviseError::Start { name, source });
                }
                ready_by[i] = None;
                hook.rejoined(view(&running[i]), navbox_runtime::clock::mono_now().ns());
            }
        }
        if let Some(f) = poll_exits(&mut running) {
            let o = running[f].outcome.clone().unwrap_or_default();
            hook.exited(
                view(&running[f]),
                &o,
                navbox_runtime::clock::mono_now().ns(),
            );
            if !o.ok()
                && running[f].service
                && restart == Restart::OnFailure
                && restarts[f] < MAX_RESTARTS
            {
                settle(&ready_rx, &mut running, &mut ready, f);
                restarts[f] += 1;
                let r = &running[f];
                tracing::warn!(
                    child = %r.name,
                    status = %o.describe(),
                    cause = %cause_of(r),
                    restart = restarts[f],
                    "child failed; restarting it (it rejoins the running system)"
                );
                let generation = r.generation + 1;
                ready[f] = false;
                running[f] = spawn_child(&children[f], out_dir, f, generation, &ready_tx)?;
                ready_by[f] = Some(Instant::now() + start_timeout);
                continue;
            }
            if !o.ok() {
                settle(&ready_rx, &mut running, &mut ready, f);
                let r = &running[f];
                let (name, log, cause) = (r.label.clone(), r.log.clone(), cause_of(r));
                stop_all(&mut running, Duration::from_secs(3));
                return Err(SuperviseError::ChildFailed(Box::new(ChildFailure {
                    name,
                    status: o.describe(),
                    cause,
                    tail: log_tail(&log, 12),
                    log,
                })));
            }
        }
        hook.tick(
            t0,
            &Children {
                running: &running,
                restarts: &restarts,
            },
        );
        if running.iter().all(|r| r.outcome.is_some()) {
            return Ok(running
                .into_iter()
                .zip(restarts.iter().copied())
                .filter_map(|(r, n)| r.outcome.map(|o| ChildOutcome { restarts: n, ..o }))
                .collect());
        }
        std::thread::sleep(hook.period());
    }
}

fn navbox_common_term(term: &AtomicBool) -> bool {
    term.load(std::sync::atomic::Ordering::Relaxed)
}

/// Reap any exited child; returns the index of the first newly exited one.
fn poll_exits(running: &mut [Running]) -> Option<usize> {
    let mut first = None;
    for (i, r) in running.iter_mut().enumerate() {
        if r.outcome.is_none()
            && let Some(mut o) = reap(r.child.id() as i32, true)
        {
            o.name = r.name.clone();
            r.outcome = Some(o);
            first.get_or_insert(i);
        }
    }
    first
}

/// SIGTERM every live child, wait up to `grace`, then SIGKILL and reap.
fn stop_all(running: &mut [Running], grace: Duration) -> Vec<ChildOutcome> {
    // The children live when the stop began: only their groups are signalled (a group
    // reaped long ago may have no members left, its number free for another process).
    let live: Vec<bool> = running.iter().map(|r| r.outcome.is_none()).collect();
    for r in running.iter_mut() {
        r.stdin = None;
        if r.outcome.is_none() {
            signal_group(r.child.id(), libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + grace;
    while running.iter().any(|r| r.outcome.is_none()) && Instant::now() < deadline {
        poll_exits(running);
        std::thread::sleep(Duration::from_millis(10));
    }
    for (r, live) in running.iter_mut().zip(live) {
        // What the child started goes with it, whether the child itself ended in the grace
        // time or not.
        if live {
            signal_group(r.child.id(), libc::SIGKILL);
        }
        if r.outcome.is_none()
            && let Some(mut o) = reap(r.child.id() as i32, false)
        {
            o.name = r.name.clone();
            r.outcome = Some(o);
        }
    }
    running.iter().filter_map(|r| r.outcome.clone()).collect()
}

/// Directory of the running launcher binary (the service binaries live beside it).
pub fn bin_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}
