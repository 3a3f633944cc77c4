//! # navbox-system: the system assembled and run
//!
//! Everything between a scenario and a finished run of the three service processes, and
//! nothing about what the run means:
//!
//! - [`scenario`]: the scenario file (the built-in ones in `scenarios/`), its keys and
//!   `--set` overrides; [`keys`]: the keys the sweeps and the paper set, in one table;
//! - [`system`]: the scenario turned into each process's configuration;
//! - [`inproc`]: the same three services on one runner in this process (in-memory
//!   queues), as `navbox run --in-process`, `navbox mc` and the sweeps run them;
//! - [`outdir`]: the run output directory (one run at a time, nothing left of an earlier
//!   one);
//! - [`supervise`]: starting, supervising (`wait4`, restarts, a hook on the loop) and
//!   stopping the three processes; [`launch`]: one run, the directory prepared, the
//!   processes run (or the system in process), the domain cleaned up and the reports read;
//! - [`bridged`]: a run with some processes behind a bridge (`[run.bridge]`): the two
//!   domains and the two bridge ends' configurations;
//! - [`postrun`]: the post-processing guard that honours SIGINT/SIGTERM/SIGHUP after a run.
//!
//! Supervision sits here, below the experiments, not in the launcher: `navbox soak`,
//! `navbox chaos`, `navbox latency` and `navbox paper` run the three processes too (with a
//! hook on the supervision loop: a soak's monitor, a fault injector), and an experiments
//! crate that depended on the launcher would point back up.
//!
//! May depend on: the protocol, `navbox-common`, `navbox-runtime`, the trajectory and the
//! three service libraries. Not on the experiments (`navbox-experiments`) or the launcher
//! (`navbox`), which depend on it.

/// Print a line on standard output; a closed pipe (`navbox ... | head`) silently ends the
/// printing, never the program (and never with a panic). Every command's printing goes
/// through it (`navbox_system::say!`).
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

pub mod bridged;
pub mod inproc;
pub mod keys;
pub mod launch;
pub mod outdir;
pub mod postrun;
pub mod scenario;
pub mod supervise;
pub mod system;
