//! The launcher's work after the processes have ended (reading the recordings, the
//! evaluation against the truth, `nav.csv`, the plots, `summary.json`; the export of a
//! run), done so that SIGINT/SIGTERM/SIGHUP are honoured in every phase of it.
//!
//! The work runs on a worker thread ([`guarded`]); the launcher's thread watches the
//! termination flag meanwhile. On a signal it stops the process at once, whatever the
//! worker is doing (a loop in a library cannot be asked to stop): it removes every file
//! being written ([`navbox_common::fsutil::abandon_writes`]: a file with its final name is
//! whole, no `.tmp` is left), says in which phase it was and what had been written, and
//! exits with status 1. The worker names its phases with [`phase`]; what it completed it
//! reports with [`written`].

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Exit status of a launcher stopped by a signal during its post-processing (its outputs
/// are incomplete: a failure).
pub const EXIT_INTERRUPTED: i32 = 1;

struct State {
    what: &'static str,
    phase: String,
    since: Option<Instant>,
    written: Vec<String>,
}

static STATE: Mutex<State> = Mutex::new(State {
    what: "",
    phase: String::new(),
    since: None,
    written: Vec::new(),
});

fn state() -> std::sync::MutexGuard<'static, State> {
    STATE.lock().unwrap_or_else(|p| p.into_inner())
}

/// The worker enters a phase (`"writing the plots (plots/errors.svg)"`). Cheap; a no-op
/// outside [`guarded`] in effect (nobody reads it).
pub fn phase(what: impl Into<String>) {
    let mut s = state();
    s.phase = what.into();
    s.since = Some(Instant::now());
}

/// The worker completed an output (`"nav.csv"`).
pub fn written(file: impl Into<String>) {
    state().written.push(file.into());
}

/// What an interruption says: the phase, how long it had run, what was written.
fn interrupted_message() -> String {
    let s = state();
    let phase = if s.phase.is_empty() {
        "starting".to_string()
    } else {
        s.phase.clone()
    };
    let since = s
        .since
        .map(|t| format!(" for {:.1} s", t.elapsed().as_secs_f64()))
        .unwrap_or_default();
    let written = if s.written.is_empty() {
        "nothing written yet".to_string()
    } else {
        format!("written: {}", s.written.join(", "))
    };
    format!(
        "interrupted (SIGINT/SIGTERM/SIGHUP) during {}: {phase}{since}; {written}",
        s.what
    )
}

/// Run `work` (the post-processing `what`, e.g. "the evaluation of the run") on a worker
/// thread and return its result; on a termination request meanwhile, exit the process
/// (see the module docs) and never return.
pub fn guarded<T: Send + 'static>(
    term: &AtomicBool,
    what: &'static str,
    work: impl FnOnce() -> anyhow::Result<T> + Send + 'static,
) -> anyhow::Result<T> {
    {
        let mut s = state();
        s.what = what;
        s.phase.clear();
        s.since = None;
        s.written.clear();
    }
    if term.load(Ordering::Relaxed) {
        stop();
    }
    let (tx, rx) = std::sync::mpsc::channel();
    let worker = std::thread::Builder::new()
        .name("post-run".into())
        .spawn(move || {
            let _ = tx.send(work());
        })
        .map_err(|e| anyhow::anyhow!("cannot start the post-processing thread: {e}"))?;
    loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(r) => {
                let _ = worker.join();
                return r;
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                if term.load(Ordering::Relaxed) {
                    stop();
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                // The worker panicked: its message went to stderr through the panic hook.
                let _ = worker.join();
                anyhow::bail!("{what}: the post-processing thread panicked");
            }
        }
    }
}

/// Stop now: remove the files being written, say where it was, exit non-zero.
fn stop() -> ! {
    let msg = interrupted_message();
    let removed = navbox_common::fsutil::abandon_writes();
    let removed = if removed.is_empty() {
        String::new()
    } else {
        let names: Vec<String> = removed.iter().map(|p| p.display().to_string()).collect();
        format!(
            "; removed the partial {} (never renamed into place)",
            names.join(", ")
        )
    };
    use std::io::Write as _;
    let _ = writeln!(
        std::io::stderr(),
        "navbox: error: {msg}{removed}; the outputs of this run are incomplete"
    );
    std::process::exit(EXIT_INTERRUPTED);
}
