//! Time: scenario time and `CLOCK_MONOTONIC`, kept apart by type, with the one mapping
//! between them.
//!
//! * [`ScenarioTime`]: nanoseconds since the scenario's start epoch (time of validity).
//!   Every algorithm works in it; it is the same number in lockstep and in real time.
//! * [`MonoTime`]: `CLOCK_MONOTONIC` on this machine, only for latency and deadlines. The
//!   clock itself lives in `navbox-runtime` (it is injected into the runner, so tests can
//!   drive it); this crate only names the type.
//! * [`RealtimeMap`]: in real time the launcher fixes `t_mono = t0 + t_scenario` and gives
//!   `t0` to every process, so a latency across processes is one monotonic difference.
//!
//! On the wire both are plain `u64` nanoseconds (`t_valid_ns`, `t_pub_mono_ns`).

use serde::{Deserialize, Serialize};

pub use navbox_protocol::{MonoNs, ScenarioNs};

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

/// A point of scenario time: nanoseconds since the scenario's start epoch.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct ScenarioTime(u64);

impl ScenarioTime {
    pub const ZERO: ScenarioTime = ScenarioTime(0);
    /// Later than any scenario: "never" / "finished".
    pub const END: ScenarioTime = ScenarioTime(u64::MAX);

    pub const fn from_ns(ns: u64) -> Self {
        ScenarioTime(ns)
    }
    /// From seconds (rounded to the nanosecond; negative or non-finite saturates to 0).
    pub fn from_s(s: f64) -> Self {
        ScenarioTime(s_to_ns(s))
    }
    pub const fn ns(self) -> u64 {
        self.0
    }
    pub fn as_s(self) -> f64 {
        ns_to_s(self.0)
    }
    /// `self - d`, or `None` before the scenario's start.
    pub fn checked_sub_ns(self, d: u64) -> Option<Self> {
        self.0.checked_sub(d).map(ScenarioTime)
    }
    /// `self + d`, saturating at [`ScenarioTime::END`].
    pub fn plus_ns(self, d: u64) -> Self {
        ScenarioTime(self.0.saturating_add(d))
    }
    /// `self - earlier` in ns (0 if `earlier` is later).
    pub fn since(self, earlier: ScenarioTime) -> u64 {
        self.0.saturating_sub(earlier.0)
    }
}

impl core::fmt::Display for ScenarioTime {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if *self == ScenarioTime::END {
            write!(f, "end")
        } else {
            write!(f, "{:.6} s", self.as_s())
        }
    }
}

/// A point of `CLOCK_MONOTONIC` time, ns.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct MonoTime(u64);

impl MonoTime {
    pub const fn from_ns(ns: u64) -> Self {
        MonoTime(ns)
    }
    pub const fn ns(self) -> u64 {
        self.0
    }
    pub fn plus_ns(self, d: u64) -> Self {
        MonoTime(self.0.saturating_add(d))
    }
    /// `self - earlier` in ns, negative if `earlier` is later.
    pub fn minus(self, earlier: MonoTime) -> i64 {
        self.0 as i64 - earlier.0 as i64
    }
}

/// Real time: the one mapping `t_mono = t0 + t_scenario`, fixed by the launcher.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RealtimeMap {
    /// `CLOCK_MONOTONIC` at scenario time 0.
    pub t0: MonoTime,
}

impl RealtimeMap {
    /// When scenario time `t` is due on this machine.
    pub fn mono_of(&self, t: ScenarioTime) -> MonoTime {
        self.t0.plus_ns(t.ns())
    }
    /// The scenario time of a monotonic instant (`None` before scenario time 0).
    pub fn scenario_of(&self, m: MonoTime) -> Option<ScenarioTime> {
        m.ns().checked_sub(self.t0.ns()).map(ScenarioTime::from_ns)
    }
}

/// Run mode of a whole navbox run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// As fast as possible, deterministic; services synchronise on progress watermarks and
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
    fn scenario_time_arithmetic_and_the_realtime_map() {
        let t = ScenarioTime::from_s(1.5);
        assert_eq!(t.ns(), 1_500_000_000);
        assert_eq!(t.checked_sub_ns(2 * NS_PER_S), None);
        assert_eq!(ScenarioTime::END.plus_ns(5), ScenarioTime::END);
        let map = RealtimeMap {
            t0: MonoTime::from_ns(10 * NS_PER_S),
        };
        assert_eq!(map.mono_of(t).ns(), 11_500_000_000);
        assert_eq!(map.scenario_of(map.mono_of(t)), Some(t));
        assert_eq!(map.scenario_of(MonoTime::from_ns(5)), None);
        assert_eq!(MonoTime::from_ns(5).minus(MonoTime::from_ns(7)), -2);
    }

    #[test]
    fn mode_parses() {
        assert_eq!("lockstep".parse::<Mode>().unwrap(), Mode::Lockstep);
        assert!("fast".parse::<Mode>().unwrap_err().contains("fast"));
    }
}
