//! Clocks: `CLOCK_MONOTONIC` for the deployed system, a manual clock for tests. The runner
//! takes its clock as a value ([`Clock`]), so a test drives time itself.

use navbox_common::time::{MonoTime, NS_PER_S};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// A monotonic clock the runner reads and sleeps on.
pub trait Clock: Send + Sync {
    fn now(&self) -> MonoTime;
    /// Sleep until `t` (returns at once if `t` has passed).
    fn sleep_until(&self, t: MonoTime);
}

/// `CLOCK_MONOTONIC` now.
pub fn mono_now() -> MonoTime {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    MonoTime::from_ns(ts.tv_sec as u64 * NS_PER_S + ts.tv_nsec as u64)
}

/// Sleep until an absolute `CLOCK_MONOTONIC` time (`clock_nanosleep(TIMER_ABSTIME)`), so
/// pacing never accumulates drift. An interrupted sleep (a signal: SIGCONT after a stop,
/// a handled SIGTERM) is resumed; the caller checks its termination flag afterwards.
pub fn sleep_until_mono(t: MonoTime) {
    let ts = libc::timespec {
        tv_sec: (t.ns() / NS_PER_S) as libc::time_t,
        tv_nsec: (t.ns() % NS_PER_S) as libc::c_long,
    };
    loop {
        // SAFETY: plain syscall with a valid timespec; the remainder pointer may be null
        // for TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR || mono_now() >= t {
            return;
        }
    }
}

/// The system's `CLOCK_MONOTONIC`.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now(&self) -> MonoTime {
        mono_now()
    }
    fn sleep_until(&self, t: MonoTime) {
        sleep_until_mono(t)
    }
}

/// A clock that only moves when told: `sleep_until` jumps to the requested instant. For
/// tests of real-time behaviour that must not depend on the machine's load.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    now_ns: Arc<AtomicU64>,
}

impl ManualClock {
    pub fn starting_at(t: MonoTime) -> Self {
        ManualClock {
            now_ns: Arc::new(AtomicU64::new(t.ns())),
        }
    }
    /// Move the clock forward by `ns`.
    pub fn advance_ns(&self, ns: u64) {
        self.now_ns.fetch_add(ns, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> MonoTime {
        MonoTime::from_ns(self.now_ns.load(Ordering::SeqCst))
    }
    fn sleep_until(&self, t: MonoTime) {
        self.now_ns.fetch_max(t.ns(), Ordering::SeqCst);
    }
}

/// CPU time (user + system) of this process, s, and its peak RSS, KiB.
pub fn process_usage() -> (f64, u64) {
    // SAFETY: getrusage fills the struct we own.
    let mut ru: libc::rusage = unsafe { core::mem::zeroed() };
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
    fn monotonic_sleep_reaches_its_absolute_deadline() {
        let c = MonotonicClock;
        let t = c.now().plus_ns(2_000_000);
        c.sleep_until(t);
        assert!(c.now() >= t);
    }

    #[test]
    fn manual_clock_moves_only_when_told() {
        let c = ManualClock::starting_at(MonoTime::from_ns(100));
        assert_eq!(c.now().ns(), 100);
        c.sleep_until(MonoTime::from_ns(50));
        assert_eq!(c.now().ns(), 100, "never backwards");
        c.sleep_until(MonoTime::from_ns(1_000));
        assert_eq!(c.now().ns(), 1_000);
        c.advance_ns(5);
        assert_eq!(c.clone().now().ns(), 1_005);
    }
}
