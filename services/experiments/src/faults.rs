//! Fault injection (`navbox chaos`): the fault grammar, the injector the supervision loop
//! calls, and the analysis that says, for each fault, who detected it, how fast, what the
//! system did and whether (and how fast) it recovered.
//!
//! ## Grammar (`--faults SPEC`)
//! ```text
//! SPEC    := ITEM ("," ITEM)*
//! ITEM    := kill:PROCESS@T | stop:PROCESS@T[+D]
//!          | KIND:TOPIC@T+D[:P]          KIND = drop|dup|reorder|nan|backwards|fill
//!          | delay:TOPIC@T+D[:MS]
//!          | random:NAME=N ("," NAME=N)*  NAME = kill|stop|KIND|delay
//! PROCESS := imu-frontend|gnss-receiver|nav-computer   (or imu|gnss|nav)
//! TOPIC   := imu|gnss_pvt|aiding
//! T, D    := a time: 12, 12s, 1.5s, 500ms (scenario time; D a duration)
//! ```
//! `stop` sends SIGSTOP at `T` and SIGCONT after `D` (default 1.5 x the scenario's
//! `run.peer_timeout_s`: past the peers' deadline, short of the point where they give up).
//! `P`: the probability that a message of the window is affected (default 1). `MS`: the
//! delay (default 50 ms). `random:` draws N faults of each named kind from the run's seed:
//! their times are spread over [15 %, 85 %] of the run, one per slot of equal width (so
//! faults never overlap their recoveries), their targets drawn uniformly.
//!
//! Process faults are executed by the [`Injector`] from the launcher's supervision loop
//! (real time: scenario time `T` is `t0 + T` on `CLOCK_MONOTONIC`); topic faults by the
//! runtime's fault stage in the publishing process (`navbox_runtime::faults`).

use navbox_common::report::ProcessReport;
use navbox_common::time::MonoNs;
use navbox_protocol::{Health, Msg, TrackingEvent, aiding_drop_reason, tracking_event_kind};
use navbox_runtime::faults::{FaultStats, TopicFault, TopicFaultKind, fault_topic};
use navbox_runtime::transport::observe::{
    MonitorQueues, Observed, Observer, ObserverSpec, Take, observer_config,
};
use navbox_system::say;
use navbox_system::supervise::{
    ChildOutcome, ChildView, Children, MAX_RESTARTS, SERVICES, SupervisorHook,
};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The kinds of fault, process and topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// SIGKILL; the launcher restarts the process and it rejoins.
    Kill,
    /// SIGSTOP, then SIGCONT after the duration.
    Stop,
    Topic(TopicFaultKind),
}

impl FaultKind {
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Kill => "kill",
            FaultKind::Stop => "stop",
            FaultKind::Topic(k) => k.as_str(),
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "kill" => Some(FaultKind::Kill),
            "stop" => Some(FaultKind::Stop),
            _ => TopicFaultKind::parse(s).map(FaultKind::Topic),
        }
    }
    pub fn is_process(self) -> bool {
        matches!(self, FaultKind::Kill | FaultKind::Stop)
    }
}

/// One fault to inject.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fault {
    pub kind: FaultKind,
    /// A process (`nav-computer`) or a topic key (`imu`).
    pub target: String,
    /// Scenario time of the injection, s.
    pub at_s: f64,
    /// Stop: how long stopped; topic faults: the window, s. `None`: the default.
    pub duration_s: Option<f64>,
    /// Probability (drop, dup, reorder, nan, backwards, fill) or delay in ms (delay).
    pub param: Option<f64>,
}

/// A parsed `--faults` value: explicit faults and random draws (by kind, how many).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultSpec {
    pub faults: Vec<Fault>,
    pub random: Vec<(FaultKind, u32)>,
}

/// A `--faults` value that cannot be used; names the token.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("--faults: {token:?}: {problem}")]
pub struct FaultSpecError {
    pub token: String,
    pub problem: String,
}

fn err(token: &str, problem: impl Into<String>) -> FaultSpecError {
    FaultSpecError {
        token: token.to_string(),
        problem: problem.into(),
    }
}

/// `12`, `12s`, `1.5s`, `500ms` -> seconds.
fn parse_time(s: &str) -> Option<f64> {
    let (num, scale) = if let Some(v) = s.strip_suffix("ms") {
        (v, 1e-3)
    } else if let Some(v) = s.strip_suffix('s') {
        (v, 1.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num.parse().ok()?;
    (v.is_finite() && v >= 0.0).then_some(v * scale)
}

/// The full process name of `s` (`nav` -> `nav-computer`).
pub fn process_name(s: &str) -> Option<&'static str> {
    match s {
        "imu" | "imu-frontend" => Some("imu-frontend"),
        "gnss" | "gnss-receiver" => Some("gnss-receiver"),
        "nav" | "nav-computer" => Some("nav-computer"),
        _ => None,
    }
}

/// Parse a `--faults` value (see the module docs).
pub fn parse_faults(spec: &str) -> Result<FaultSpec, FaultSpecError> {
    let mut out = FaultSpec::default();
    let mut in_random = false;
    for token in spec.split(',').map(str::trim) {
        if token.is_empty() {
            return Err(err(spec, "empty item (two commas, or a trailing comma)"));
        }
        // `random:kill=3,stop=2`: the items after `random:` without a `:` belong to it.
        let body = if let Some(r) = token.strip_prefix("random:") {
            in_random = true;
            Some(r)
        } else if in_random && !token.contains(':') {
            Some(token)
        } else {
            in_random = false;
            None
        };
        if let Some(body) = body {
            let (name, n) = body
                .split_once('=')
                .ok_or_else(|| err(token, "expected KIND=N, e.g. random:kill=3,stop=2"))?;
            let kind = FaultKind::parse(name).ok_or_else(|| {
                err(
                    token,
                    format!("unknown fault kind {name:?} (kill, stop, drop, dup, reorder, nan, backwards, delay, fill)"),
                )
            })?;
            let n: u32 = n
                .parse()
                .ok()
                .filter(|n| (1..=100).contains(n))
                .ok_or_else(|| err(token, "N must be a whole number in 1..=100"))?;
            out.random.push((kind, n));
            continue;
        }
        let (kind_s, rest) = token.split_once(':').ok_or_else(|| {
            err(
                token,
                "expected KIND:TARGET@TIME, e.g. kill:nav-computer@20s",
            )
        })?;
        let kind = FaultKind::parse(kind_s).ok_or_else(|| {
            err(
                token,
                format!("unknown fault kind {kind_s:?} (kill, stop, drop, dup, reorder, nan, backwards, delay, fill, random)"),
            )
        })?;
        let (target, when) = rest
            .split_once('@')
            .ok_or_else(|| err(token, "expected TARGET@TIME after the kind"))?;
        let target = if kind.is_process() {
            process_name(target).ok_or_else(|| {
                err(
                    token,
                    format!(
                        "unknown process {target:?} (imu-frontend, gnss-receiver, nav-computer)"
                    ),
                )
            })?
        } else {
            fault_topic(target)
                .ok_or_else(|| {
                    err(
                        token,
                        format!("topic {target:?}: topic faults act on imu, gnss_pvt or aiding"),
                    )
                })?
                .key()
        };
        let (when, param) = match when.split_once(':') {
            Some((w, p)) => (w, Some(p)),
            None => (when, None),
        };
        let (at, dur) = match when.split_once('+') {
            Some((a, d)) => (a, Some(d)),
            None => (when, None),
        };
        let at_s = parse_time(at).ok_or_else(|| {
            err(
                token,
                format!("time {at:?}: expected e.g. 20s, 1.5s, 500ms"),
            )
        })?;
        let duration_s = match dur {
            Some(d) => Some(parse_time(d).filter(|d| *d > 0.0).ok_or_else(|| {
                err(
                    token,
                    format!("duration {d:?}: expected e.g. 2s, 500ms (> 0)"),
                )
            })?),
            None => None,
        };
        if kind == FaultKind::Kill && (duration_s.is_some() || param.is_some()) {
            return Err(err(token, "kill takes no duration or parameter"));
        }
        if kind == FaultKind::Stop && param.is_some() {
            return Err(err(token, "stop takes no parameter (stop:PROCESS@T+D)"));
        }
        if !kind.is_process() && duration_s.is_none() {
            return Err(err(token, "a topic fault needs a window: KIND:TOPIC@T+D"));
        }
        let param = match param {
            None => None,
            Some(p) => {
                let v: f64 = p
                    .parse()
                    .map_err(|_| err(token, format!("parameter {p:?} is not a number")))?;
                let ok = match kind {
                    FaultKind::Topic(TopicFaultKind::Delay) => v > 0.0 && v <= 60_000.0,
                    _ => v > 0.0 && v <= 1.0,
                };
                if !ok {
                    return Err(err(
                        token,
                        match kind {
                            FaultKind::Topic(TopicFaultKind::Delay) => {
                                format!("delay {v} ms: must be in (0, 60000]")
                            }
                            _ => format!("probability {v}: must be in (0, 1]"),
                        },
                    ));
                }
                Some(v)
            }
        };
        out.faults.push(Fault {
            kind,
            target: target.to_string(),
            at_s,
            duration_s,
            param,
        });
    }
    Ok(out)
}

/// Default window of a random topic fault, s.
const RANDOM_TOPIC_WINDOW_S: f64 = 0.5;
/// Default window of a random fill, s.
const RANDOM_FILL_WINDOW_S: f64 = 1.5;
/// Default probability of a random drop/dup/reorder/nan/backwards.
const RANDOM_PROBABILITY: f64 = 0.2;
/// Default delay, ms.
const DEFAULT_DELAY_MS: f64 = 50.0;

impl FaultSpec {
    /// The faults of a run of `duration_s`: random draws expanded (from `seed`), defaults
    /// filled in (`peer_timeout_s` sets the default stop), sorted by time. Refuses faults
    /// outside the run and more kills of one process than the launcher restarts.
    pub fn resolve(
        &self,
        duration_s: f64,
        peer_timeout_s: f64,
        seed: u64,
    ) -> Result<Vec<Fault>, FaultSpecError> {
        let mut faults = self.faults.clone();
        let n_random: u32 = self.random.iter().map(|(_, n)| n).sum();
        if n_random > 0 {
            let mut rng = navbox_common::rng::stream(seed, "chaos.random", 0);
            let mut kinds: Vec<FaultKind> = self
                .random
                .iter()
                .flat_map(|(k, n)| std::iter::repeat_n(*k, *n as usize))
                .collect();
            // Shuffle the kinds over the slots (Fisher-Yates).
            for i in (1..kinds.len()).rev() {
                let j = rng.random_range(0..=i);
                kinds.swap(i, j);
            }
            let (lo, hi) = (0.15 * duration_s, 0.85 * duration_s);
            let slot = (hi - lo) / kinds.len() as f64;
            for (i, kind) in kinds.into_iter().enumerate() {
                let at_s = lo + slot * (i as f64 + rng.random::<f64>() * 0.5);
                let target = if kind == FaultKind::Kill {
                    // Among the processes the launcher may still restart.
                    let kills = |p: &str| {
                        faults
                            .iter()
                            .filter(|f| f.kind == FaultKind::Kill && f.target == p)
                            .count()
                    };
                    let open: Vec<&str> = SERVICES
                        .iter()
                        .copied()
                        .filter(|p| kills(p) < MAX_RESTARTS as usize)
                        .collect();
                    if open.is_empty() {
                        return Err(err(
                            "random:kill",
                            format!(
                                "more kills than the launcher restarts ({MAX_RESTARTS} per process)"
                            ),
                        ));
                    }
                    open[rng.random_range(0..open.len())].to_string()
                } else if kind.is_process() {
                    SERVICES[rng.random_range(0..SERVICES.len())].to_string()
                } else {
                    let topics = navbox_runtime::faults::FAULT_TOPICS;
                    topics[rng.random_range(0..topics.len())].key().to_string()
                };
                faults.push(Fault {
                    kind,
                    target,
                    at_s: (at_s * 1000.0).round() / 1000.0,
                    duration_s: None,
                    param: None,
                });
            }
        }
        let n_explicit = self.faults.len();
        for (i, f) in faults.iter_mut().enumerate() {
            let explicit = i < n_explicit;
            let token = format!("{}:{}@{}s", f.kind.name(), f.target, f.at_s);
            if f.at_s >= duration_s {
                return Err(err(
                    &token,
                    format!(
                        "at {} s is not before the end of the run ({duration_s} s)",
                        f.at_s
                    ),
                ));
            }
            match f.kind {
                FaultKind::Kill => {}
                FaultKind::Stop => {
                    f.duration_s.get_or_insert(1.5 * peer_timeout_s);
                }
                FaultKind::Topic(k) => {
                    f.duration_s.get_or_insert(match k {
                        // Longer than the IMU queue (1024 samples at 1 kHz): it overflows.
                        TopicFaultKind::Fill => RANDOM_FILL_WINDOW_S,
                        _ => RANDOM_TOPIC_WINDOW_S,
                    });
                    f.param.get_or_insert(match k {
                        TopicFaultKind::Delay => DEFAULT_DELAY_MS,
                        _ if explicit => 1.0,
                        _ => RANDOM_PROBABILITY,
                    });
                }
            }
        }
        for p in SERVICES {
            let kills = faults
                .iter()
                .filter(|f| f.kind == FaultKind::Kill && f.target == p)
                .count();
            if kills > MAX_RESTARTS as usize {
                return Err(err(
                    &format!("kill:{p}"),
                    format!(
                        "{kills} kills of {p}: the launcher restarts a process at most {MAX_RESTARTS} times"
                    ),
                ));
            }
        }
        faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        Ok(faults)
    }
}

/// The topic faults of `faults`, as the runtime's fault stage takes them.
pub fn topic_faults(faults: &[Fault]) -> Vec<TopicFault> {
    faults
        .iter()
        .filter_map(|f| match f.kind {
            FaultKind::Topic(kind) => Some(TopicFault {
                kind,
                topic: f.target.clone(),
                start_s: f.at_s,
                duration_s: f.duration_s.unwrap_or(RANDOM_TOPIC_WINDOW_S),
                probability: match kind {
                    TopicFaultKind::Delay => 1.0,
                    _ => f.param.unwrap_or(1.0),
                },
                delay_ms: match kind {
                    TopicFaultKind::Delay => f.param.unwrap_or(DEFAULT_DELAY_MS),
                    _ => 0.0,
                },
            }),
            _ => None,
        })
        .collect()
}

/// What the injector did with one process fault.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ProcessInjection {
    /// Index into the resolved faults.
    pub fault: usize,
    pub pid: u32,
    /// `CLOCK_MONOTONIC` of the signal, ns (0: never sent: the run ended first).
    pub injected_mono_ns: u64,
    /// Stop: when SIGCONT was sent.
    pub continued_mono_ns: u64,
    /// Kill: when the launcher reaped the child, and how it ended.
    pub reaped_mono_ns: u64,
    pub exit: String,
    /// Kill: when the restarted child was ready and sent the run's START.
    pub rejoined_mono_ns: u64,
}

/// What the launcher's monitor saw on the wire, across every restart of every process
/// (a restarted process's recordings cover only its last run: a killed one never commits
/// its files).
#[derive(Debug, Default)]
pub struct Monitored {
    /// Navigation solutions, decimated to [`MONITOR_NAV_PERIOD_NS`]: (t_valid_ns, position
    /// ECEF m, mode).
    pub nav: Vec<(u64, [f64; 3], u32)>,
    /// Health of every process.
    pub health: Vec<Health>,
    pub gnss_events: Vec<TrackingEvent>,
}

/// The monitor keeps one navigation solution per this period of scenario time, ns.
pub const MONITOR_NAV_PERIOD_NS: u64 = 10_000_000;

/// The chaos monitor's observer node.
pub const CHAOS_OBSERVER_NODE_NAME: &str = "navbox-chaos";

/// The chaos monitor in the launcher: the runtime's one observer
/// ([`navbox_runtime::transport::observe`]) on the navigation solution, health and tracking
/// events, polled from the supervision loop (every turn: its 10-ms default period, which the
/// detection times' resolution depends on). The services are made before the children start
/// ([`MonitorQueues`], with the topics' own depths), so it sees the run from its first
/// message. What it keeps ([`Monitored`]) is the history the analysis reads afterwards.
pub struct Monitor {
    obs: Observer,
    _queues: MonitorQueues,
    buf: Vec<(Observed, u64)>,
}

impl Monitor {
    pub fn open(
        domain: &navbox_runtime::transport::Domain,
    ) -> Result<Self, navbox_runtime::transport::TransportError> {
        use navbox_protocol::{GNSS_EVENTS, HEALTH, NAV_SOLUTION};
        let queues = MonitorQueues::create(
            domain,
            &[(NAV_SOLUTION.key, 0), (HEALTH.key, 0), (GNSS_EVENTS.key, 0)],
        )?;
        let spec = ObserverSpec::new(CHAOS_OBSERVER_NODE_NAME)
            .watch(NAV_SOLUTION.key, Take::Messages)
            .watch(HEALTH.key, Take::Messages)
            .watch(GNSS_EVENTS.key, Take::Messages);
        let obs = Observer::attach(&observer_config(domain)?, &spec)?;
        let m = Monitor {
            obs,
            _queues: queues,
            buf: Vec::new(),
        };
        m.check()?;
        Ok(m)
    }

    fn check(&self) -> Result<(), navbox_runtime::transport::TransportError> {
        match self.obs.not_attached() {
            None => Ok(()),
            Some((key, attach)) => Err(navbox_runtime::transport::TransportError::Iceoryx {
                what: format!("chaos monitor on {key}"),
                detail: format!("{attach:?}"),
            }),
        }
    }

    /// Take what arrived into `into`.
    pub fn poll(
        &mut self,
        into: &mut Monitored,
    ) -> Result<(), navbox_runtime::transport::TransportError> {
        self.buf.clear();
        self.obs.poll(&mut self.buf);
        for (o, _) in &self.buf {
            match o {
                Observed::Data(Msg::NavSolution(n)) => {
                    let t = n.header.t_valid_ns;
                    if into
                        .nav
                        .last()
                        .is_none_or(|l| t >= l.0 + MONITOR_NAV_PERIOD_NS || t < l.0)
                    {
                        into.nav.push((t, n.pos_ecef_m, n.mode));
                    }
                }
                Observed::Data(Msg::Health(h)) => into.health.push(*h),
                Observed::Data(Msg::GnssEvents(e)) => into.gnss_events.push(*e),
                _ => {}
            }
        }
        self.check()
    }
}

/// Executes the process faults from the supervision loop (a [`SupervisorHook`]) and
/// monitors the system meanwhile.
pub struct Injector {
    faults: Vec<Fault>,
    pub injections: Vec<ProcessInjection>,
    /// Scenario time 0 on `CLOCK_MONOTONIC` (known at the first tick).
    pub t0_mono_ns: MonoNs,
    monitor: Option<Monitor>,
    pub seen: Monitored,
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a child pid the supervision loop reports as running.
    unsafe { libc::kill(pid as i32, sig) };
}

impl Injector {
    pub fn new(faults: &[Fault]) -> Self {
        let injections = faults
            .iter()
            .enumerate()
            .filter(|(_, f)| f.kind.is_process())
            .map(|(i, _)| ProcessInjection {
                fault: i,
                ..Default::default()
            })
            .collect();
        Injector {
            faults: faults.to_vec(),
            injections,
            t0_mono_ns: 0,
            monitor: None,
            seen: Monitored::default(),
        }
    }

    /// SIGCONT every child still stopped (the run is ending or failing).
    pub fn continue_all(&mut self) {
        for inj in &mut self.injections {
            if inj.injected_mono_ns != 0
                && inj.continued_mono_ns == 0
                && self.faults[inj.fault].kind == FaultKind::Stop
            {
                signal(inj.pid, libc::SIGCONT);
                inj.continued_mono_ns = navbox_runtime::clock::mono_now().ns();
            }
        }
    }
}

impl Injector {
    fn poll_monitor(&mut self) {
        if let Some(m) = &mut self.monitor
            && let Err(e) = m.poll(&mut self.seen)
        {
            tracing::warn!(error = %e, "the chaos monitor failed; detection and recovery figures stop here");
            self.monitor = None;
        }
    }
}

impl SupervisorHook for Injector {
    fn domain_open(&mut self, domain: &navbox_runtime::transport::Domain) {
        match Monitor::open(domain) {
            Ok(m) => self.monitor = Some(m),
            Err(e) => tracing::warn!(error = %e, "cannot open the chaos monitor"),
        }
    }
    fn domain_closing(&mut self) {
        self.poll_monitor();
        self.monitor = None;
    }
    fn tick(&mut self, t0: MonoNs, children: &Children<'_>) {
        self.t0_mono_ns = t0;
        self.poll_monitor();
        let now = navbox_runtime::clock::mono_now().ns();
        for inj in &mut self.injections {
            let f = &self.faults[inj.fault];
            if inj.injected_mono_ns == 0 {
                let due = t0 + (f.at_s * 1e9) as u64;
                if now < due {
                    continue;
                }
                // A child being restarted is hit once it runs again.
                let Some(c) = children.iter().find(|c| c.name == f.target && c.running) else {
                    continue;
                };
                let sig = match f.kind {
                    FaultKind::Kill => libc::SIGKILL,
                    _ => libc::SIGSTOP,
                };
                signal(c.pid, sig);
                inj.pid = c.pid;
                inj.injected_mono_ns = navbox_runtime::clock::mono_now().ns();
                tracing::warn!(fault = f.kind.name(), process = %f.target, pid = c.pid, at_s = f.at_s, "fault injected");
            } else if f.kind == FaultKind::Stop && inj.continued_mono_ns == 0 {
                let cont = inj.injected_mono_ns + (f.duration_s.unwrap_or(0.0) * 1e9) as u64;
                if now >= cont {
                    signal(inj.pid, libc::SIGCONT);
                    inj.continued_mono_ns = navbox_runtime::clock::mono_now().ns();
                }
            }
        }
    }
    fn exited(&mut self, child: ChildView<'_>, outcome: &ChildOutcome, at: MonoNs) {
        let faults = &self.faults;
        if let Some(inj) = self.injections.iter_mut().find(|i| {
            faults[i.fault].kind == FaultKind::Kill
                && i.pid == child.pid
                && i.injected_mono_ns != 0
                && i.reaped_mono_ns == 0
        }) {
            inj.reaped_mono_ns = at;
            inj.exit = outcome.describe();
        }
    }
    fn rejoined(&mut self, child: ChildView<'_>, at: MonoNs) {
        let faults = &self.faults;
        if let Some(inj) = self.injections.iter_mut().find(|i| {
            faults[i.fault].kind == FaultKind::Kill
                && faults[i.fault].target == child.name
                && i.reaped_mono_ns != 0
                && i.rejoined_mono_ns == 0
        }) {
            inj.rejoined_mono_ns = at;
        }
    }
}

// ---------------------------------------------------------------------------------------
// Analysis
// ---------------------------------------------------------------------------------------

/// Median and maximum of a distribution.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct P50Max {
    pub count: usize,
    pub p50: Option<f64>,
    pub max: Option<f64>,
}

impl P50Max {
    pub fn of(values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        P50Max {
            count: v.len(),
            p50: (!v.is_empty()).then(|| v[(v.len() - 1) / 2]),
            max: v.last().copied(),
        }
    }
}

/// One fault and what became of it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FaultOutcome {
    pub kind: String,
    pub target: String,
    pub at_s: f64,
    pub duration_s: Option<f64>,
    pub param: Option<f64>,
    /// Whether it was injected, and how many messages it affected (topic faults).
    pub injected: bool,
    pub messages_affected: Option<u64>,
    pub detected: bool,
    /// Who saw it: `<process>: <counter or event>` each.
    pub detected_by: Vec<String>,
    /// Injection -> the first timed detection, ms.
    pub detection_ms: Option<f64>,
    /// What the system did, in words.
    pub response: String,
    pub recovered: bool,
    /// The end of the fault (kill: the kill; stop: SIGCONT; topic fault: the window's end)
    /// -> recovered: the process back (a killed one restarted, ready and rejoined) and the
    /// nav position error within the bound and held there 1 s, s.
    pub recovery_s: Option<f64>,
}

/// Per kind: `chaos.json`'s `kinds.<kind>`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct KindSummary {
    pub injected: usize,
    pub detected: usize,
    pub recovered: usize,
    pub detection_ms: P50Max,
    pub recovery_s: P50Max,
    pub detected_by: Vec<String>,
}

/// "Nothing lost that was acknowledged", per topic (see [`account`]).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Accounting {
    /// Published by the producer's last run, plus extra copies the faults sent
    /// (dup, reorder), minus what the faults still held at the end.
    pub expected: u64,
    /// The consumer's received (accepted; including what was never due before the end,
    /// `unused_at_end`) + rejected + seq_gaps.
    pub accounted: u64,
    /// `exact` (no restart: expected == accounted), `consumer-restarted` (the difference
    /// was consumed by the killed consumer or lost with it at the restart boundary: >= 0),
    /// `producer-restarted` (the consumer also counted the killed producer's messages:
    /// accounted >= expected), `both-restarted-unchecked` (each side's report covers only
    /// its last run: not checkable).
    pub rule: String,
    /// expected - accounted under `consumer-restarted`.
    pub lost_at_restart_boundary: u64,
    pub ok: bool,
}

/// `chaos.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ChaosReport {
    pub scenario: String,
    pub seed: u64,
    pub duration_s: f64,
    pub faults_spec: String,
    /// Nav position error bound of "recovered", m.
    pub nav_bound_m: f64,
    /// The run ended with every process finished (after its restarts).
    pub run_ok: bool,
    pub kinds: BTreeMap<String, KindSummary>,
    pub accounting: BTreeMap<String, Accounting>,
    /// Shared-memory files processes left in the run's domain (the launcher removes them).
    pub shm_leftover_files: u64,
    pub restarts: BTreeMap<String, u64>,
    pub faults: Vec<FaultOutcome>,
}

/// What a finished chaos run left to analyse.
pub struct RunData {
    pub reports: BTreeMap<String, ProcessReport>,
    pub stage: BTreeMap<String, Vec<FaultStats>>,
    pub health: BTreeMap<String, Vec<Health>>,
    pub gnss_events: Vec<TrackingEvent>,
    /// Monitored navigation solutions: (t_s, position error m, mode).
    pub nav: Vec<(f64, Option<f64>, u32)>,
    pub restarts: BTreeMap<String, u64>,
    pub shm_leftover_files: u64,
}

impl RunData {
    /// Read a run's reports and fault-stage counters; the navigation error (against the
    /// trajectory's truth), health and events from what the monitor saw.
    pub fn load(
        out: &Path,
        seen: &Monitored,
        traj: &dyn navbox_trajectory::Trajectory,
    ) -> anyhow::Result<Self> {
        use anyhow::Context;
        let mut reports = BTreeMap::new();
        let mut stage = BTreeMap::new();
        for p in SERVICES {
            let path = out.join("proc").join(format!("{p}.json"));
            let text = navbox_common::fsutil::read_input_text(&path)?;
            let r: ProcessReport = serde_json::from_str(&text)
                .with_context(|| format!("report {}", path.display()))?;
            reports.insert(p.to_string(), r);
            let fp = out.join("proc").join(format!("{p}.faults.json"));
            if fp.exists() {
                let text = navbox_common::fsutil::read_input_text(&fp)?;
                let s: Vec<FaultStats> = serde_json::from_str(&text)
                    .with_context(|| format!("fault counters {}", fp.display()))?;
                stage.insert(p.to_string(), s);
            }
        }
        let mut health: BTreeMap<String, Vec<Health>> = BTreeMap::new();
        for h in &seen.health {
            if let Some(p) = navbox_protocol::SourceId::from_u32(h.header.source_id) {
                health
                    .entry(p.process_name().to_string())
                    .or_default()
                    .push(*h);
            }
        }
        let gnss_events = seen.gnss_events.clone();
        let nav = seen
            .nav
            .iter()
            .map(|(t, pos, mode)| {
                let t_s = *t as f64 * 1e-9;
                let truth = traj.truth(t_s).pos_ecef_m;
                let err = (nalgebra::Vector3::from(*pos) - truth).norm();
                (t_s, Some(err), *mode)
            })
            .collect();
        let summary: serde_json::Value = serde_json::from_str(
            &navbox_common::fsutil::read_input_text(&out.join("summary.json"))?,
        )?;
        let restarts = SERVICES
            .iter()
            .map(|p| {
                let n = summary
                    .pointer(&format!("/processes/{p}/restarts"))
                    .and_then(|v| v.as_u64())
                    .unwrap_or(0);
                (p.to_string(), n)
            })
            .collect();
        let shm_leftover_files = summary
            .pointer("/ipc/leftover_files")
            .and_then(|v| v.as_u64())
            .unwrap_or(0);
        Ok(RunData {
            reports,
            stage,
            health,
            gnss_events,
            nav,
            restarts,
            shm_leftover_files,
        })
    }
}

/// Producer and consumer process of a fault topic.
fn ends(topic: &str) -> (&'static str, &'static str) {
    match topic {
        "imu" => ("imu-frontend", "nav-computer"),
        "gnss_pvt" => ("gnss-receiver", "nav-computer"),
        _ => ("nav-computer", "gnss-receiver"),
    }
}

/// Scenario time at or after `from_s` from which the nav position error stays within
/// `bound_m` for `hold_s` (None: never, or no truth).
fn nav_ok_from(
    nav: &[(f64, Option<f64>, u32)],
    from_s: f64,
    bound_m: f64,
    hold_s: f64,
) -> Option<f64> {
    let rows: Vec<&(f64, Option<f64>, u32)> = nav.iter().filter(|r| r.0 >= from_s).collect();
    let mut start: Option<f64> = None;
    for r in rows {
        match r.1 {
            Some(e) if e <= bound_m => {
                let s = *start.get_or_insert(r.0);
                if r.0 - s >= hold_s {
                    return Some(s);
                }
            }
            _ => start = None,
        }
    }
    // Within the bound to the end of the run (shorter than hold_s): still recovered.
    start
}

/// A fault not reported within this long of its start (health is 1 Hz) was not reported;
/// a later increase belongs to something else, ns.
const HEALTH_HORIZON_NS: u64 = 2_500_000_000;

/// When the consumer's health first reported a fault that began at `first_ns`: the first
/// health message published after it whose counter exceeds the last value the same run of
/// the consumer (its publisher epoch) had reported before it (0 for a run started since),
/// (t_pub_mono_ns, delta).
fn health_detection(
    health: &[Health],
    first_ns: u64,
    counter: fn(&Health) -> u64,
) -> Option<(u64, u64)> {
    health
        .iter()
        .filter(|h| {
            h.header.t_pub_mono_ns >= first_ns
                && h.header.t_pub_mono_ns <= first_ns.saturating_add(HEALTH_HORIZON_NS)
        })
        .find_map(|h| {
            let before = health
                .iter()
                .filter(|b| {
                    b.header.seq_epoch == h.header.seq_epoch && b.header.t_pub_mono_ns < first_ns
                })
                .map(counter)
                .max()
                .unwrap_or(0);
            (counter(h) > before).then(|| (h.header.t_pub_mono_ns, counter(h) - before))
        })
}

/// Check "nothing lost that was acknowledged" on `topic`: every message the producer
/// published (and the consumer's iceoryx2 queue accepted) is accepted (used, or counted
/// `unused_at_end`), refused and counted, or counted as a gap (overflow, drop) at the
/// consumer; with a restarted consumer the rest is what the killed one had taken or
/// lost with its queue at the restart boundary.
pub fn account(d: &RunData, topic: &str) -> Accounting {
    let (prod, cons) = ends(topic);
    let published = d
        .reports
        .get(prod)
        .map(|r| r.topic(topic).published)
        .unwrap_or(0);
    let c = d
        .reports
        .get(cons)
        .map(|r| r.topic(topic))
        .unwrap_or_default();
    let mut extra = 0u64;
    let mut unsent = 0u64;
    for s in d.stage.get(prod).into_iter().flatten() {
        if s.fault.topic != topic {
            continue;
        }
        match s.fault.kind {
            // The copy is refused: one more message on the consumer's side.
            TopicFaultKind::Dup => extra += s.injected,
            // The overtaken message is counted as a gap, then refused when it arrives.
            TopicFaultKind::Reorder => extra += s.injected,
            _ => {}
        }
        unsent += s.unsent_at_end;
    }
    let expected = (published + extra).saturating_sub(unsent);
    // `unused_at_end` is part of `received` (accepted, then never due).
    let accounted = c.received + c.rejected + c.seq_gaps;
    let (pr, cr) = (
        d.restarts.get(prod).copied().unwrap_or(0),
        d.restarts.get(cons).copied().unwrap_or(0),
    );
    let (rule, ok, lost) = match (pr > 0, cr > 0) {
        (false, false) => ("exact", expected == accounted, 0),
        (false, true) => (
            "consumer-restarted",
            accounted <= expected,
            expected.saturating_sub(accounted),
        ),
        (true, false) => ("producer-restarted", accounted >= expected, 0),
        // Each side's report covers only its last run: nothing to compare.
        (true, true) => ("both-restarted-unchecked", true, 0),
    };
    Accounting {
        expected,
        accounted,
        rule: rule.into(),
        lost_at_restart_boundary: lost,
        ok,
    }
}

/// Analyse a finished chaos run: one outcome per fault, the per-kind summary, the
/// accounting per topic.
pub fn analyse(
    faults: &[Fault],
    inj: &Injector,
    d: &RunData,
    nav_bound_m: f64,
) -> (Vec<FaultOutcome>, BTreeMap<String, KindSummary>) {
    const HOLD_S: f64 = 1.0;
    let t0 = inj.t0_mono_ns;
    let to_s = |mono: u64| (mono as f64 - t0 as f64) * 1e-9;
    let mut outcomes = Vec::new();
    for (i, f) in faults.iter().enumerate() {
        let mut o = FaultOutcome {
            kind: f.kind.name().into(),
            target: f.target.clone(),
            at_s: f.at_s,
            duration_s: f.duration_s,
            param: f.param,
            injected: false,
            messages_affected: None,
            detected: false,
            detected_by: Vec::new(),
            detection_ms: None,
            response: String::new(),
            recovered: false,
            recovery_s: None,
        };
        let mut detections: Vec<f64> = Vec::new();
        match f.kind {
            FaultKind::Kill | FaultKind::Stop => {
                let Some(pi) = inj.injections.iter().find(|p| p.fault == i) else {
                    continue;
                };
                o.injected = pi.injected_mono_ns != 0;
                if !o.injected {
                    o.response = "not injected: the run ended first".into();
                    outcomes.push(o);
                    continue;
                }
                let at = pi.injected_mono_ns;
                let inj_s = to_s(at);
                if f.kind == FaultKind::Kill {
                    if pi.reaped_mono_ns != 0 {
                        o.detected_by.push(format!("launcher: wait4 ({})", pi.exit));
                        detections.push((pi.reaped_mono_ns - at) as f64 * 1e-6);
                    }
                    peer_detections(f, d, at, inj_s, &mut o, &mut detections, t0);
                    let back = (pi.rejoined_mono_ns != 0).then(|| to_s(pi.rejoined_mono_ns));
                    o.response = match back {
                        Some(b) => format!(
                            "restarted by the launcher; ready and rejoined {:.2} s after the kill",
                            b - inj_s
                        ),
                        None => "not restarted before the end of the run".into(),
                    };
                    if let Some(b) = back
                        && let Some(ok) = nav_ok_from(&d.nav, b, nav_bound_m, HOLD_S)
                    {
                        o.recovered = true;
                        o.recovery_s = Some(ok.max(b) - inj_s);
                    }
                } else {
                    peer_detections(f, d, at, inj_s, &mut o, &mut detections, t0);
                    // The stopped process itself, once continued: its health reports the
                    // deadlines it missed (untimed: it could not say so while stopped).
                    let own = d.health.get(&f.target).map(Vec::as_slice).unwrap_or(&[]);
                    if let Some((_, n)) = health_detection(own, at, |h| h.deadline_misses) {
                        o.detected_by.push(format!(
                            "{}: itself, deadline misses (+{n} in its next health)",
                            f.target
                        ));
                    }
                    let cont = (pi.continued_mono_ns != 0).then(|| to_s(pi.continued_mono_ns));
                    o.response = match cont {
                        Some(c) => format!(
                            "stopped {:.2} s; continued and caught up; no restart",
                            c - inj_s
                        ),
                        None => "never continued".into(),
                    };
                    if let Some(c) = cont
                        && let Some(ok) = nav_ok_from(&d.nav, c, nav_bound_m, HOLD_S)
                    {
                        o.recovered = true;
                        o.recovery_s = Some(ok.max(c) - c);
                    }
                }
            }
            FaultKind::Topic(kind) => {
                let (prod, cons) = ends(&f.target);
                let start = f.at_s;
                let end = f.at_s + f.duration_s.unwrap_or(0.0);
                let st = d.stage.get(prod).and_then(|v| {
                    v.iter().find(|s| {
                        s.fault.kind == kind
                            && s.fault.topic == f.target
                            && (s.fault.start_s - start).abs() < 1e-9
                    })
                });
                let Some(st) = st else {
                    o.response = format!(
                        "no counters from {prod} (killed after the fault: its stage's counters died with it)"
                    );
                    outcomes.push(o);
                    continue;
                };
                o.injected = st.injected > 0;
                o.messages_affected = Some(st.injected);
                let producer_killed_after = inj.injections.iter().any(|p| {
                    let pf = &faults[p.fault];
                    pf.kind == FaultKind::Kill
                        && pf.target == prod
                        && p.injected_mono_ns != 0
                        && to_s(p.injected_mono_ns) >= start
                });
                if !o.injected {
                    o.response = if producer_killed_after {
                        format!(
                            "not counted: {prod} was killed after the window and its fault counters died with it"
                        )
                    } else {
                        "no message fell in the window with the fault drawn".into()
                    };
                    outcomes.push(o);
                    continue;
                }
                let r = d.reports.get(cons).cloned().unwrap_or_default();
                let c = r.topic(&f.target);
                let key = &f.target;
                let (counter, what): (fn(&Health) -> u64, String) = match kind {
                    TopicFaultKind::Drop => (
                        |h| h.input_seq_gaps,
                        format!("{cons}: {key}.seq_gaps ({} in the run)", c.seq_gaps),
                    ),
                    TopicFaultKind::Fill => (
                        |h| h.input_seq_gaps,
                        format!(
                            "{cons}: {key}.seq_gaps ({} in the run: the burst overflowed its queue)",
                            c.seq_gaps
                        ),
                    ),
                    TopicFaultKind::Dup | TopicFaultKind::Reorder => (
                        |h| h.inputs_rejected,
                        format!(
                            "{cons}: rejected {key}.duplicate_seq ({} in the run)",
                            r.rejected
                                .get(&format!("{key}.duplicate_seq"))
                                .copied()
                                .unwrap_or(0)
                        ),
                    ),
                    TopicFaultKind::Nan => (
                        |h| h.inputs_rejected,
                        format!(
                            "{cons}: rejected {key}.non_finite ({} in the run)",
                            r.rejected
                                .get(&format!("{key}.non_finite"))
                                .copied()
                                .unwrap_or(0)
                        ),
                    ),
                    TopicFaultKind::Backwards => (
                        |h| h.inputs_rejected,
                        format!(
                            "{cons}: rejected {key}.not_monotonic ({} in the run)",
                            r.rejected
                                .get(&format!("{key}.not_monotonic"))
                                .copied()
                                .unwrap_or(0)
                        ),
                    ),
                    TopicFaultKind::Delay => (
                        |h| h.inputs_late,
                        format!(
                            "{cons}: {key} late ({} in the run), hop latency max {:.1} ms",
                            c.late,
                            r.latency(&format!("hop.{key}")).max * 1e-3
                        ),
                    ),
                };
                let health = d.health.get(cons).map(Vec::as_slice).unwrap_or(&[]);
                if let Some((t, n)) = health_detection(health, st.first_mono_ns, counter) {
                    o.detected = true;
                    o.detected_by.push(format!("{what}; health +{n}"));
                    detections.push((t as f64 - st.first_mono_ns as f64) * 1e-6);
                } else if kind == TopicFaultKind::Delay
                    && r.latency(&format!("hop.{key}")).max * 1e-3 >= 0.5 * f.param.unwrap_or(0.0)
                {
                    // The driving IMU input is never "late": the delay shows in its hop latency.
                    o.detected = true;
                    o.detected_by.push(what);
                }
                o.response = match kind {
                    TopicFaultKind::Fill if !o.detected => format!(
                        "the burst of {} fit in {cons}'s queue: nothing lost",
                        st.injected
                    ),
                    TopicFaultKind::Drop | TopicFaultKind::Fill => {
                        format!("{cons} counted the missing messages as gaps and ran on")
                    }
                    TopicFaultKind::Delay => format!("{cons} used the messages late"),
                    _ => {
                        format!("{cons} refused the bad messages (never delivered to its service)")
                    }
                };
                let finite = d
                    .nav
                    .iter()
                    .filter(|n| n.0 >= start)
                    .all(|n| n.1.is_none_or(f64::is_finite));
                if finite && let Some(ok) = nav_ok_from(&d.nav, end, nav_bound_m, HOLD_S) {
                    o.recovered = true;
                    o.recovery_s = Some(ok.max(end) - end);
                }
            }
        }
        o.detected |= !o.detected_by.is_empty();
        o.detection_ms = detections.iter().copied().reduce(f64::min);
        outcomes.push(o);
    }
    let mut kinds: BTreeMap<String, KindSummary> = BTreeMap::new();
    let mut det: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut rec: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for o in outcomes.iter().filter(|o| o.injected) {
        let k = kinds.entry(o.kind.clone()).or_default();
        k.injected += 1;
        k.detected += o.detected as usize;
        k.recovered += o.recovered as usize;
        for b in &o.detected_by {
            // The detector without its counts: `nav-computer: rejected imu.non_finite`.
            let who = b.split(" (").next().unwrap_or(b).to_string();
            if !k.detected_by.contains(&who) {
                k.detected_by.push(who);
            }
        }
        det.entry(o.kind.clone())
            .or_default()
            .extend(o.detection_ms);
        rec.entry(o.kind.clone()).or_default().extend(o.recovery_s);
    }
    for (name, k) in kinds.iter_mut() {
        k.detection_ms = P50Max::of(det.get(name).map(Vec::as_slice).unwrap_or(&[]));
        k.recovery_s = P50Max::of(rec.get(name).map(Vec::as_slice).unwrap_or(&[]));
    }
    (outcomes, kinds)
}

/// Who among the peers saw a process fault on `f.target` injected at `at` (mono ns).
fn peer_detections(
    f: &Fault,
    d: &RunData,
    at: u64,
    inj_s: f64,
    o: &mut FaultOutcome,
    detections: &mut Vec<f64>,
    t0: u64,
) {
    // The runners' peer-liveness check: a live peer silent past the peer timeout.
    for (p, r) in &d.reports {
        if let Some(s) = r
            .peer_silences
            .iter()
            .find(|s| s.peer == f.target && s.detected_mono_ns >= at)
        {
            o.detected_by.push(format!(
                "{p}: peer liveness (silent {:.0} ms)",
                s.silent_ms_at_detection
            ));
            detections.push((s.detected_mono_ns - at) as f64 * 1e-6);
        }
    }
    match f.target.as_str() {
        "nav-computer" => {
            // The receiver's aided channels: aiding older than its maximum age is dropped.
            let t_ns = (inj_s * 1e9).max(0.0) as u64;
            if let Some(e) = d.gnss_events.iter().find(|e| {
                e.kind == tracking_event_kind::AIDING_DROPPED
                    && e.reason == aiding_drop_reason::STALE
                    && e.header.t_valid_ns >= t_ns
            }) {
                o.detected_by
                    .push("gnss-receiver: aiding stale, channels fall back to unaided".into());
                let mono = t0 + e.header.t_valid_ns;
                detections.push((mono as f64 - at as f64) * 1e-6);
            }
        }
        "gnss-receiver" => {
            if let Some(n) = d
                .nav
                .iter()
                .find(|n| n.0 >= inj_s && n.2 == navbox_protocol::nav_mode::GNSS_OUTAGE)
            {
                o.detected_by.push("nav-computer: GNSS outage mode".into());
                detections.push((n.0 - inj_s) * 1e3);
            }
            if f.kind == FaultKind::Kill
                && d.reports
                    .get("nav-computer")
                    .is_some_and(|r| r.topic("gnss_pvt").restarts > 0)
            {
                o.detected_by
                    .push("nav-computer: gnss_pvt publisher restart (new sequence epoch)".into());
            }
        }
        "imu-frontend"
            if f.kind == FaultKind::Kill
                && d.reports
                    .get("nav-computer")
                    .is_some_and(|r| r.topic("imu").restarts > 0) =>
        {
            o.detected_by
                .push("nav-computer: imu publisher restart (new sequence epoch)".into());
        }
        _ => {}
    }
}

/// A chaos run to do.
pub struct ChaosRequest {
    /// The run (mode real time and `--restart on-failure` are forced).
    pub run: navbox_system::launch::RunRequest,
    pub spec_text: String,
    pub spec: FaultSpec,
    pub nav_bound_m: f64,
}

/// `navbox chaos`: run the scenario in real time on three processes with the faults
/// injected, analyse and write `chaos.json`. Returns the report (the run's own failure
/// is an error: a chaos run whose system did not survive says so).
pub fn run_chaos(
    req: &mut ChaosRequest,
    term: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<ChaosReport> {
    let sc = &mut req.run.scenario;
    sc.mode = navbox_common::time::Mode::Realtime;
    req.run.restart = navbox_system::supervise::Restart::OnFailure;
    req.run.in_process = false;
    let faults = req
        .spec
        .resolve(sc.duration_s, sc.run.peer_timeout_s, sc.seed)?;
    let mut inj = Injector::new(&faults);
    let topic = topic_faults(&faults);
    let res = crate::run::run_hooked(&req.run, term, &mut inj, &topic);
    inj.continue_all();
    let out = &req.run.out_dir;
    let run_ok = match &res {
        Ok(_) => true,
        Err(e) => {
            tracing::error!(error = %format!("{e:#}"), "the chaos run failed");
            false
        }
    };
    if !run_ok {
        // Without reports there is nothing to analyse: the failure is the result.
        res?;
    }
    let traj = navbox_trajectory::build(&req.run.scenario.trajectory)?;
    let d = RunData::load(out, &inj.seen, traj.as_ref())?;
    let (outcomes, kinds) = analyse(&faults, &inj, &d, req.nav_bound_m);
    let accounting = navbox_runtime::faults::FAULT_TOPICS
        .iter()
        .map(|t| (t.key().to_string(), account(&d, t.key())))
        .collect();
    let sc = &req.run.scenario;
    let report = ChaosReport {
        scenario: sc.name.clone(),
        seed: sc.seed,
        duration_s: sc.duration_s,
        faults_spec: req.spec_text.clone(),
        nav_bound_m: req.nav_bound_m,
        run_ok,
        kinds,
        accounting,
        shm_leftover_files: d.shm_leftover_files,
        restarts: d.restarts.clone(),
        faults: outcomes,
    };
    navbox_common::fsutil::write_atomic(
        &out.join("chaos.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    Ok(report)
}

/// The printed table.
pub fn table(r: &ChaosReport) -> String {
    let fmt = |v: Option<f64>, d: usize| v.map_or("-".to_string(), |x| format!("{x:.d$}"));
    let mut s = format!(
        "{:<10} {:>8} {:>8} {:>9} {:>16} {:>16}  detected by\n",
        "fault", "injected", "detected", "recovered", "detect ms p50/max", "recover s p50/max"
    );
    for (k, v) in &r.kinds {
        s.push_str(&format!(
            "{:<10} {:>8} {:>8} {:>9} {:>16} {:>16}  {}\n",
            k,
            v.injected,
            v.detected,
            v.recovered,
            format!(
                "{}/{}",
                fmt(v.detection_ms.p50, 0),
                fmt(v.detection_ms.max, 0)
            ),
            format!("{}/{}", fmt(v.recovery_s.p50, 2), fmt(v.recovery_s.max, 2)),
            v.detected_by.join("; ")
        ));
    }
    s.push_str("accounting (nothing lost that was acknowledged):\n");
    for (t, a) in &r.accounting {
        s.push_str(&format!(
            "  {:<9} expected {:>7} accounted {:>7}  {}{}  {}\n",
            t,
            a.expected,
            a.accounted,
            a.rule,
            if a.lost_at_restart_boundary > 0 {
                format!(" ({} at the restart boundary)", a.lost_at_restart_boundary)
            } else {
                String::new()
            },
            if a.ok { "ok" } else { "VIOLATED" }
        ));
    }
    s
}

/// `navbox chaos`: [`run_chaos`], then each fault (detected by whom, recovered how fast)
/// and the per-kind table printed.
pub fn command(req: &mut ChaosRequest, term: &std::sync::atomic::AtomicBool) -> anyhow::Result<()> {
    use anyhow::Context as _;
    let r = run_chaos(req, term).context("navbox chaos")?;
    let out = &req.run.out_dir;
    say!(
        "navbox chaos: {} ({} s, seed {}), {} faults, restarts {:?}, shared-memory leftovers {}",
        r.scenario,
        r.duration_s,
        r.seed,
        r.faults.len(),
        r.restarts,
        r.shm_leftover_files
    );
    for f in &r.faults {
        say!(
            "  {:>7.2} s {:<9} {:<13} {} | {} | {}",
            f.at_s,
            f.kind,
            f.target,
            if f.detected_by.is_empty() {
                "undetected".to_string()
            } else {
                f.detected_by.join("; ")
            },
            f.response,
            match (f.injected, f.recovery_s) {
                (false, _) => "not injected".to_string(),
                (true, Some(s)) => format!("recovered in {s:.2} s"),
                (true, None) => "NOT recovered".into(),
            }
        );
    }
    say!("{}", table(&r));
    say!("  chaos.json in {}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grammar_parses_every_kind() {
        let s = parse_faults(
            "kill:nav-computer@20s,stop:gnss@30s+2s,drop:imu@10s+1s:0.1,dup:gnss_pvt@5+500ms,\
             reorder:imu@1s+1s,nan:aiding@2s+1s:0.5,backwards:imu@3s+1s,delay:gnss_pvt@4s+1s:80,\
             fill:imu@6s+2s,random:kill=3,stop=2",
        )
        .unwrap();
        assert_eq!(s.faults.len(), 9);
        assert_eq!(s.faults[1].target, "gnss-receiver");
        assert_eq!(s.faults[1].duration_s, Some(2.0));
        assert_eq!(s.faults[2].param, Some(0.1));
        assert_eq!(s.faults[3].duration_s, Some(0.5));
        assert_eq!(s.faults[7].param, Some(80.0));
        assert_eq!(s.random, vec![(FaultKind::Kill, 3), (FaultKind::Stop, 2)]);
    }

    #[test]
    fn parse_errors_name_the_token() {
        for (spec, token, words) in [
            (
                "kill:nav@20s,explode:imu@1s",
                "explode:imu@1s",
                "unknown fault kind",
            ),
            ("kill:navv@20s", "kill:navv@20s", "unknown process"),
            (
                "drop:health@1s+1s",
                "drop:health@1s+1s",
                "imu, gnss_pvt or aiding",
            ),
            ("drop:imu@1s", "drop:imu@1s", "needs a window"),
            ("drop:imu@1s+1s:2", "drop:imu@1s+1s:2", "probability"),
            ("kill:nav@x", "kill:nav@x", "time"),
            ("kill:nav@1s+2s", "kill:nav@1s+2s", "no duration"),
            ("random:kill=0", "random:kill=0", "1..=100"),
            ("kill:nav@1s,,", "kill:nav@1s,,", "empty item"),
        ] {
            let e = parse_faults(spec).unwrap_err();
            assert_eq!(e.token, token, "{spec}");
            assert!(e.to_string().contains(words), "{spec}: {e}");
        }
    }

    #[test]
    fn random_faults_are_spread_reproducible_and_bounded() {
        let s = parse_faults("random:kill=3,stop=2,nan=2").unwrap();
        for seed in 0..20 {
            let a = s.resolve(60.0, 1.0, seed).unwrap();
            assert_eq!(a, s.resolve(60.0, 1.0, seed).unwrap());
            assert_eq!(a.len(), 7);
            for w in a.windows(2) {
                // One per slot of (0.7 * 60 / 7) s, drawn in its first half.
                assert!(
                    w[1].at_s - w[0].at_s >= 0.5 * 0.7 * 60.0 / 7.0 - 1e-3,
                    "{a:?}"
                );
            }
            assert!(a.iter().all(|f| f.at_s >= 9.0 && f.at_s < 51.0));
            assert!(
                a.iter()
                    .filter(|f| f.kind == FaultKind::Stop)
                    .all(|f| f.duration_s == Some(1.5))
            );
        }
        assert_ne!(
            s.resolve(60.0, 1.0, 1).unwrap(),
            s.resolve(60.0, 1.0, 2).unwrap()
        );
        // Random kills spread over the processes the launcher may still restart.
        let k = parse_faults("random:kill=15")
            .unwrap()
            .resolve(100.0, 1.0, 3)
            .unwrap();
        for p in SERVICES {
            assert_eq!(k.iter().filter(|f| f.target == p).count(), 5);
        }
        assert!(
            parse_faults("random:kill=16")
                .unwrap()
                .resolve(100.0, 1.0, 3)
                .is_err()
        );
        let e = parse_faults("kill:nav@70s")
            .unwrap()
            .resolve(60.0, 1.0, 0)
            .unwrap_err();
        assert!(e.to_string().contains("before the end"), "{e}");
        let six = (1..=6)
            .map(|k| format!("kill:nav@{k}s"))
            .collect::<Vec<_>>()
            .join(",");
        let e = parse_faults(&six)
            .unwrap()
            .resolve(60.0, 1.0, 0)
            .unwrap_err();
        assert!(e.to_string().contains("at most 5"), "{e}");
    }

    #[test]
    fn nav_recovery_needs_the_bound_held() {
        let nav: Vec<(f64, Option<f64>, u32)> = (0..100)
            .map(|k| {
                let t = k as f64 * 0.1;
                (
                    t,
                    Some(if (3.0..5.0).contains(&t) || (5.5..5.7).contains(&t) {
                        10.0
                    } else {
                        1.0
                    }),
                    2,
                )
            })
            .collect();
        let ok = nav_ok_from(&nav, 3.0, 2.0, 1.0).unwrap();
        assert!((ok - 5.7).abs() < 1e-9, "{ok}");
        assert_eq!(nav_ok_from(&nav, 0.0, 0.5, 1.0), None);
    }

    fn data(
        published: u64,
        c: navbox_common::report::TopicCounters,
        restarts: [u64; 2],
    ) -> RunData {
        let mut reports = BTreeMap::new();
        let mut prod = ProcessReport::default();
        prod.topics.insert(
            "imu".into(),
            navbox_common::report::TopicCounters {
                published,
                ..Default::default()
            },
        );
        let mut cons = ProcessReport::default();
        cons.topics.insert("imu".into(), c);
        reports.insert("imu-frontend".to_string(), prod);
        reports.insert("nav-computer".to_string(), cons);
        RunData {
            reports,
            stage: BTreeMap::new(),
            health: BTreeMap::new(),
            gnss_events: Vec::new(),
            nav: Vec::new(),
            restarts: [
                ("imu-frontend".to_string(), restarts[0]),
                ("nav-computer".to_string(), restarts[1]),
            ]
            .into(),
            shm_leftover_files: 0,
        }
    }

    #[test]
    fn accounting_rules() {
        use navbox_common::report::TopicCounters;
        let c = TopicCounters {
            received: 900,
            rejected: 60,
            seq_gaps: 40,
            unused_at_end: 5,
            ..Default::default()
        };
        // Nothing restarted: every message accounted for, exactly (unused is received).
        let a = account(&data(1000, c, [0, 0]), "imu");
        assert_eq!((a.rule.as_str(), a.ok, a.accounted), ("exact", true, 1000));
        assert!(!account(&data(1001, c, [0, 0]), "imu").ok);
        // A restarted consumer: the difference is the restart boundary, never negative.
        let a = account(&data(1500, c, [0, 1]), "imu");
        assert_eq!((a.ok, a.lost_at_restart_boundary), (true, 500));
        assert!(!account(&data(900, c, [0, 1]), "imu").ok);
        // A restarted producer: the consumer saw at least the last producer's messages.
        assert!(account(&data(800, c, [1, 0]), "imu").ok);
        assert!(!account(&data(1200, c, [1, 0]), "imu").ok);
        // A dup adds a copy the consumer refuses; a held message at the end was never sent.
        let mut d = data(990, c, [0, 0]);
        let f = TopicFault {
            kind: TopicFaultKind::Dup,
            topic: "imu".into(),
            start_s: 1.0,
            duration_s: 1.0,
            probability: 1.0,
            delay_ms: 0.0,
        };
        d.stage.insert(
            "imu-frontend".into(),
            vec![FaultStats {
                fault: f,
                injected: 12,
                first_mono_ns: 1,
                last_mono_ns: 2,
                unsent_at_end: 2,
            }],
        );
        assert!(account(&d, "imu").ok);
    }

    #[test]
    fn health_detection_compares_within_one_run_of_the_consumer() {
        let h = |t: u64, epoch: u32, rejected: u64| {
            let mut x = Health {
                inputs_rejected: rejected,
                ..Default::default()
            };
            x.header.t_pub_mono_ns = t;
            x.header.seq_epoch = epoch;
            x
        };
        let rej: fn(&Health) -> u64 = |h| h.inputs_rejected;
        // Same run: 5 before the fault, 5 at the next health (nothing new), 9 after.
        let v = [h(10, 1, 5), h(20, 1, 5), h(30, 1, 9)];
        assert_eq!(health_detection(&v, 15, rej), Some((30, 4)));
        // The consumer restarted after the fault: its new run counts from 0.
        let v = [h(10, 1, 5), h(20, 2, 0), h(30, 2, 2)];
        assert_eq!(health_detection(&v, 15, rej), Some((30, 2)));
        assert_eq!(health_detection(&[h(10, 1, 5), h(20, 1, 5)], 15, rej), None);
    }

    #[test]
    fn percentiles() {
        let p = P50Max::of(&[3.0, 1.0, 2.0, f64::NAN]);
        assert_eq!((p.count, p.p50, p.max), (3, Some(2.0), Some(3.0)));
        assert_eq!(P50Max::of(&[]).p50, None);
    }
}
