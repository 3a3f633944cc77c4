//! Time: scenario time and `CLOCK_MONOTONIC`, kept apart by name, and the two run modes
//! (lockstep and real time) behind one [`Pacer`] interface.
//!
//! * Scenario time ([`ScenarioNs`]): nanoseconds since the scenario's start epoch. Every
//!   algorithm works in it; it is the same number in lockstep and in real time.
//! * Monotonic time ([`MonoNs`]): `CLOCK_MONOTONIC`, only for latency and deadlines. In real
//!   time the launcher fixes one mapping `t_mono = t0_mono + t_scenario` and gives `t0_mono`
//!   to every process, so a latency across processes is one monotonic difference.

pub use navbox_protocol::{MonoNs, ScenarioNs};
use serde::{Deserialize, Serialize};

pub const NS_PER_S: u64 = 1_000_000_000;

/// Seconds (f64) to whole nanoseconds, rounded to nearest. Negative or non-finite input is
/// a programming error upstream (config validation rejects it) and saturates to 0.
pub fn s_to_ns(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e9).round() as u64
    } else {
        0
    }
}

/// Nanoseconds to seconds.
pub fn ns_to_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// `CLOCK_MONOTONIC` now, ns.
pub fn mono_now_ns() -> MonoNs {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * NS_PER_S + ts.tv_nsec as u64
}

/// Sleep until an absolute `CLOCK_MONOTONIC` time (`clock_nanosleep(TIMER_ABSTIME)`), so
/// pacing never accumulates drift. Returns early (false) if interrupted by a signal.
pub fn sleep_until_mono(t: MonoNs) -> bool {
    let ts = libc::timespec {
        tv_sec: (t / NS_PER_S) as libc::time_t,
        tv_nsec: (t % NS_PER_S) as libc::c_long,
    };
    // SAFETY: plain syscall with a valid timespec; the remainder pointer may be null for TIMER_ABSTIME.
    let rc = unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            core::ptr::null_mut(),
        )
    };
    rc == 0
}

/// Run mode of a whole navbox run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// As fast as possible, deterministic; processes synchronise on progress watermarks and
    /// nothing is ever dropped.
    Lockstep,
    /// Paced by `CLOCK_MONOTONIC` with absolute deadlines; nobody waits for late inputs.
    Realtime,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "realtime",
        }
    }
}

impl core::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "lockstep" => Ok(Mode::Lockstep),
            "realtime" => Ok(Mode::Realtime),
            other => Err(format!(
                "unknown mode `{other}` (expected lockstep or realtime)"
            )),
        }
    }
}

/// What happened when a producer waited for the time of its next output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// On time (or lockstep: always).
    OnTime,
    /// Real time: the deadline had already passed by this much when we got there, ns.
    Late(u64),
}

/// The clock a producer is paced by: one interface, two modes.
pub trait Pacer {
    fn mode(&self) -> Mode;
    /// Wait until output for scenario time `t` is due. Lockstep: returns at once (progress is
    /// governed by watermarks). Real time: sleeps until `t0_mono + t`.
    fn pace(&mut self, t: ScenarioNs) -> Pace;
    /// The monotonic time at which scenario time `t` is due (real time), if defined.
    fn due_mono(&self, t: ScenarioNs) -> Option<MonoNs>;
}

/// Lockstep: no pacing.
#[derive(Debug, Default)]
pub struct LockstepPacer;

impl Pacer for LockstepPacer {
    fn mode(&self) -> Mode {
        Mode::Lockstep
    }
    fn pace(&mut self, _t: ScenarioNs) -> Pace {
        Pace::OnTime
    }
    fn due_mono(&self, _t: ScenarioNs) -> Option<MonoNs> {
        None
    }
}

/// Real time: absolute deadlines `t0_mono + t`. A deadline counts as missed when the producer
/// reaches it later than `miss_threshold_ns` (default: half a 1 kHz period).
#[derive(Debug)]
pub struct RealtimePacer {
    pub t0_mono_ns: MonoNs,
    pub miss_threshold_ns: u64,
    pub misses: u64,
    pub max_late_ns: u64,
}

impl RealtimePacer {
    pub fn new(t0_mono_ns: MonoNs) -> Self {
        RealtimePacer {
            t0_mono_ns,
            miss_threshold_ns: 500_000,
            misses: 0,
            max_late_ns: 0,
        }
    }
}

impl Pacer for RealtimePacer {
    fn mode(&self) -> Mode {
        Mode::Realtime
    }
    fn pace(&mut self, t: ScenarioNs) -> Pace {
        let due = self.t0_mono_ns + t;
        let now = mono_now_ns();
        if now < due {
            while !sleep_until_mono(due) {
                if mono_now_ns() >= due {
                    break;
                }
            }
            Pace::OnTime
        } else {
            let late = now - due;
            self.max_late_ns = self.max_late_ns.max(late);
            if late > self.miss_threshold_ns {
                self.misses += 1;
                Pace::Late(late)
            } else {
                Pace::OnTime
            }
        }
    }
    fn due_mono(&self, t: ScenarioNs) -> Option<MonoNs> {
        Some(self.t0_mono_ns + t)
    }
}

/// CPU time (user + system) and peak RSS of this process.
pub fn process_usage() -> (f64, u64) {
    let mut ru: libc::rusage = unsafe { core::mem::zeroed() };
    // SAFETY: getrusage fills the struct we own.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let cpu = ru.ru_utime.tv_sec as f64
        + ru.ru_utime.tv_usec as f64 * 1e-6
        + ru.ru_stime.tv_sec as f64
        + ru.ru_stime.tv_usec as f64 * 1e-6;
    (cpu, ru.ru_maxrss as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_nanoseconds_round_trip() {
        assert_eq!(s_to_ns(0.001), 1_000_000);
        assert_eq!(s_to_ns(600.0), 600 * NS_PER_S);
        assert_eq!(s_to_ns(f64::NAN), 0);
        assert_eq!(s_to_ns(-1.0), 0);
        assert!((ns_to_s(1_500_000_000) - 1.5).abs() < 1e-15);
    }

    #[test]
    fn realtime_pacer_sleeps_to_absolute_deadlines_and_counts_misses() {
        let t0 = mono_now_ns() + 2_000_000;
        let mut p = RealtimePacer::new(t0);
        assert_eq!(p.pace(1_000_000), Pace::OnTime);
        assert!(mono_now_ns() >= t0 + 1_000_000);
        // A deadline far in the past is a miss.
        let mut late = RealtimePacer::new(mono_now_ns() - 10 * NS_PER_S);
        assert!(matches!(late.pace(0), Pace::Late(l) if l >= 10 * NS_PER_S));
        assert_eq!(late.misses, 1);
    }

    #[test]
    fn mode_parses() {
        assert_eq!("lockstep".parse::<Mode>().unwrap(), Mode::Lockstep);
        assert!("fast".parse::<Mode>().unwrap_err().contains("fast"));
    }
}
