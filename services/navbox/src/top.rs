//! `navbox top`: a live, read-only view of a running system.
//!
//! It attaches to the system's iceoryx2 domain as the one observer
//! ([`navbox_runtime::transport::observe`]: one subscriber per topic, nothing published, no
//! event port, safe overflow required, so it can neither block nor slow a publisher; the IMU,
//! aiding, health, observables and watermarks taken as headers only) and shows, per refresh,
//! the observer's tallies and health view and what this module makes of the messages:
//!
//! * **topics**: rate (messages seen per second over the refresh), latency publish -> seen
//!   by the monitor (p50 and max; it includes the monitor's own poll period,
//!   [`POLL`]), gaps the monitor saw (sequence jumps inside a publisher's stream: its own
//!   queue overflowed, or the system lost them) and publisher restarts; the attach state of
//!   each topic;
//! * **pipeline**: IMU published -> aiding published (the nav computer's turn-around, from
//!   the `imu_t_pub_mono_ns` each aiding carries), p50 / max;
//! * **channels** (`gnss_tracking`, the newest [`ChannelStatus`] of each): satellite, lock
//!   state, C/N0, PLL / DLL bandwidths, aided flag, lock indicator, aiding age; losses of
//!   lock since attach (`gnss_events`);
//! * **nav**: the filter's mode (`nav_solution`), its health state and conditions, the
//!   integrity rejections it counts, divergence recoveries seen since attach (rising edges of
//!   `RECOVERED`), RAIM alarms in the PVTs, and the normalised innovation of each GNSS
//!   velocity against the nav solution at the PVT's epoch ([`vel_nis`]);
//! * **processes**: pid and liveness (the domain's node list), CPU and RSS (`/proc/<pid>`),
//!   and from each process's health: state, deadline misses, late inputs, sequence gaps.
//!
//! Which system: `--run DIR` (a `navbox run` output directory, or a configuration directory
//! or file such as the installed `/etc/navbox`), `--domain ID [--ipc-root DIR]`, or, with
//! neither, the one running system found among the launcher's domains and the installed
//! configuration. No running system: a clear error at once (nothing is created in the
//! domain). The system going away: a last line saying so, exit 0.

use navbox_protocol::{
    ChannelStatus, GnssPvt, Health, Msg, NavSolution, SourceId, channel_flags, channel_state,
    health_state, nav_conditions, nav_mode, pvt_flags, tracking_event_kind,
};
use navbox_runtime::process::{ProcessConfig, RunConfig};
use navbox_runtime::transport::observe::{
    NodeInfo, OBSERVED_TOPICS, OBSERVER_NODE_NAME, Observed, Observer, ObserverSpec, Take, Tallies,
    TopicAttach, list_nodes, observer_config,
};
use navbox_runtime::transport::{DEFAULT_ROOT_BASE, Domain, PeerState};
use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How often the monitor copies out its queues (the IMU queue holds ~1 s at 1 kHz).
pub const POLL: Duration = Duration::from_millis(10);

/// The installed configuration (`navbox install`'s default confdir).
pub const INSTALLED_CONFIG_DIR: &str = "/etc/navbox";

const PROCESSES: [SourceId; 3] = [
    SourceId::ImuFrontend,
    SourceId::GnssReceiver,
    SourceId::NavComputer,
];

/// The system to watch.
#[derive(Debug, Clone)]
pub struct Target {
    pub domain: Domain,
    /// Where it was found, for the frame's title.
    pub from: String,
}

/// What the user asked for.
#[derive(Debug, Clone, Default)]
pub struct TopRequest {
    pub run: Option<PathBuf>,
    pub domain: Option<String>,
    pub ipc_root: Option<PathBuf>,
    pub interval_s: f64,
    pub once: bool,
}

/// The run configuration in a process configuration file, or in the first of the three
/// files in a directory (`DIR`, `DIR/config`).
fn run_config_at(path: &Path) -> anyhow::Result<(RunConfig, PathBuf)> {
    let files: Vec<PathBuf> = if path.is_file() {
        vec![path.to_path_buf()]
    } else if path.is_dir() {
        let mut v = Vec::new();
        for d in [path.join("config"), path.to_path_buf()] {
            for p in PROCESSES {
                v.push(d.join(format!("{}.json", p.process_name())));
            }
        }
        v
    } else {
        anyhow::bail!("--run {}: no such file or directory", path.display());
    };
    let Some(file) = files.iter().find(|f| f.is_file()) else {
        anyhow::bail!(
            "--run {}: holds no process configuration (looked for config/<process>.json and \
             <process>.json: give a `navbox run` output directory or an installed \
             configuration directory such as {INSTALLED_CONFIG_DIR})",
            path.display()
        );
    };
    let text = navbox_common::fsutil::read_input_text(file)?;
    let cfg: ProcessConfig<serde_json::Value> = serde_json::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "{}: not a navbox process configuration: {e}",
            file.display()
        )
    })?;
    Ok((cfg.run, file.clone()))
}

/// The member nodes of `domain` that are alive.
fn live_members(domain: &Domain) -> Vec<NodeInfo> {
    let Ok(config) = observer_config(domain) else {
        return Vec::new();
    };
    if !domain.root_dir().is_dir() {
        return Vec::new();
    }
    list_nodes(&config)
        .into_iter()
        .filter(|n| {
            n.state == PeerState::Alive && PROCESSES.iter().any(|p| p.process_name() == n.name)
        })
        .collect()
}

/// Find the system to watch (see the module docs).
pub fn resolve(req: &TopRequest) -> anyhow::Result<Target> {
    if let Some(run) = &req.run {
        let (cfg, file) = run_config_at(run)?;
        let domain = cfg.domain()?;
        return Ok(Target {
            from: format!("{} (domain {})", file.display(), domain.id),
            domain,
        });
    }
    if let Some(id) = &req.domain {
        let domain = match &req.ipc_root {
            Some(base) => Domain::with_root_base(id, base)?,
            None => Domain::new(id)?,
        };
        return Ok(Target {
            from: format!("domain {id} under {}", domain.root_dir().display()),
            domain,
        });
    }
    let mut candidates: Vec<Target> = Vec::new();
    if let Ok(rd) = std::fs::read_dir(DEFAULT_ROOT_BASE) {
        let mut ids: Vec<String> = rd
            .flatten()
            .filter(|e| e.path().is_dir())
            .map(|e| e.file_name().to_string_lossy().to_string())
            .collect();
        ids.sort();
        for id in ids {
            if let Ok(domain) = Domain::new(&id) {
                candidates.push(Target {
                    from: format!("domain {id} under {DEFAULT_ROOT_BASE}"),
                    domain,
                });
            }
        }
    }
    if let Ok((cfg, file)) = run_config_at(Path::new(INSTALLED_CONFIG_DIR))
        && let Ok(domain) = cfg.domain()
    {
        candidates.push(Target {
            from: format!("{} (domain {})", file.display(), domain.id),
            domain,
        });
    }
    let running: Vec<Target> = candidates
        .into_iter()
        .filter(|t| !live_members(&t.domain).is_empty())
        .collect();
    match running.len() {
        0 => anyhow::bail!(
            "no running navbox system found (no live process in the domains under \
             {DEFAULT_ROOT_BASE} nor in the one {INSTALLED_CONFIG_DIR} configures); start one \
             (`navbox run --mode realtime`, or systemctl start navbox.target) or name it \
             with --run DIR / --domain ID"
        ),
        1 => Ok(running.into_iter().next().expect("one")),
        _ => anyhow::bail!(
            "{} navbox systems are running: {}; choose one with --run DIR or --domain ID",
            running.len(),
            running
                .iter()
                .map(|t| t.from.clone())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

// ---------------------------------------------------------------------------------------
// What the monitor makes of the messages (pure: fed messages, asked for a frame).
// ---------------------------------------------------------------------------------------

/// Normalised innovation squared of a GNSS velocity against the nav solution at the PVT's
/// epoch: `d^T (P_v + R_V)^-1 d` with `d` the velocity difference (ECEF), `P_v` the nav
/// solution's velocity variances and `R_V` the PVT's velocity covariance. It is what the
/// filter's chi-square gate tests (3 degrees of freedom: 7.81 at 95 %), as seen from
/// outside: without the model error the filter adds to `R_V` and without the lever arm's
/// rotation term (`w x l`), so a little larger than the filter's own. `None` if the
/// covariance is not positive definite.
pub fn vel_nis(pvt: &GnssPvt, nav: &NavSolution) -> Option<f64> {
    use nalgebra::{Matrix3, Vector3};
    let d = Vector3::from(pvt.vel_ecef_mps) - Vector3::from(nav.vel_ecef_mps);
    let s = Matrix3::from_row_slice(&pvt.vel_cov_ecef_m2ps2)
        + Matrix3::from_diagonal(&Vector3::from(nav.vel_var_ecef_m2ps2));
    let chol = s.cholesky()?;
    let nis = d.dot(&chol.solve(&d));
    nis.is_finite().then_some(nis)
}

/// Losses of lock and the newest status of one channel.
#[derive(Debug, Clone, Default)]
struct ChannelView {
    status: ChannelStatus,
    losses: u64,
}

/// A process as the frame shows it.
#[derive(Debug, Clone, Default)]
pub struct ProcView {
    pub name: &'static str,
    pub pid: Option<i32>,
    pub state: Option<PeerState>,
    pub cpu_pct: Option<f64>,
    pub rss_kb: Option<u64>,
    pub health: Option<Health>,
}

/// What `top` makes of the messages beyond the observer's tallies and health view.
#[derive(Debug, Default)]
pub struct Monitor {
    attach: BTreeMap<&'static str, TopicAttach>,
    channels: BTreeMap<u32, ChannelView>,
    loss_by_sat: BTreeMap<(u8, u8), u64>,
    nav_history: VecDeque<NavSolution>,
    nav_last: Option<NavSolution>,
    raim_alarms: u64,
    nis_window: Vec<f64>,
    nis_last: Option<f64>,
    window_start_ns: u64,
}

/// What `top` watches: every topic; only the ones it reads (PVT, nav solution, channel
/// status, tracking events) as whole messages, the rest as headers for the tallies and the
/// health view (no copy of the 1-kHz IMU stream).
pub fn observer_spec() -> ObserverSpec {
    let mut spec = ObserverSpec::every_topic(OBSERVER_NODE_NAME);
    for t in &mut spec.topics {
        if ![
            navbox_protocol::GNSS_PVT.key,
            navbox_protocol::NAV_SOLUTION.key,
            navbox_protocol::GNSS_TRACKING.key,
            navbox_protocol::GNSS_EVENTS.key,
        ]
        .contains(&t.0)
        {
            t.1 = Take::Headers;
        }
    }
    spec
}

/// Nav solutions kept to match a PVT's epoch (100 Hz: 3 s, longer than any PVT delay).
const NAV_HISTORY: usize = 300;

impl Monitor {
    pub fn new(now_ns: u64) -> Self {
        Monitor {
            window_start_ns: now_ns,
            ..Default::default()
        }
    }

    /// Record one message (the observer has tallied it).
    pub fn see(&mut self, o: &Observed) {
        let Observed::Data(m) = o else { return };
        match m {
            Msg::GnssTracking(c) => {
                self.channels.entry(c.channel).or_default().status = *c;
            }
            Msg::GnssEvents(e) if e.kind == tracking_event_kind::LOSS_OF_LOCK => {
                *self.loss_by_sat.entry((e.system, e.prn)).or_default() += 1;
                for v in self.channels.values_mut() {
                    if (v.status.system, v.status.prn) == (e.system, e.prn) {
                        v.losses += 1;
                    }
                }
            }
            Msg::NavSolution(n) => {
                self.nav_last = Some(*n);
                if self.nav_history.len() == NAV_HISTORY {
                    self.nav_history.pop_front();
                }
                self.nav_history.push_back(*n);
            }
            Msg::GnssPvt(p) => {
                if p.flags & pvt_flags::RAIM_ALARM != 0 {
                    self.raim_alarms += 1;
                }
                if p.flags & pvt_flags::VALID != 0 {
                    // The nav solution at the PVT's epoch (or the newest before it, within
                    // 10 ms): published before the PVT arrived, so it is the prediction.
                    let e = p.header.t_valid_ns;
                    let nav = self
                        .nav_history
                        .iter()
                        .rev()
                        .find(|n| n.header.t_valid_ns <= e)
                        .filter(|n| e - n.header.t_valid_ns <= 10_000_000);
                    if let Some(nav) = nav
                        && nav.mode == nav_mode::INTEGRATED
                        && let Some(nis) = vel_nis(p, nav)
                    {
                        self.nis_last = Some(nis);
                        self.nis_window.push(nis);
                    }
                }
            }
            _ => {}
        }
    }

    pub fn set_attach(&mut self, topics: Vec<(&'static str, TopicAttach)>) {
        self.attach = topics.into_iter().collect();
    }

    /// Render a frame over the window since the last one (`now_ns`), and start a new window
    /// (the tallies' too).
    pub fn frame(
        &mut self,
        title: &str,
        procs: &[ProcView],
        tallies: &mut Tallies,
        now_ns: u64,
    ) -> String {
        let dt_s = (now_ns.saturating_sub(self.window_start_ns) as f64 * 1e-9).max(1e-3);
        let mut f = String::new();
        let _ = writeln!(f, "navbox top  {title}  (window {dt_s:.1} s)");
        let _ = writeln!(f);
        let _ = writeln!(
            f,
            "{:<14} {:>10} {:>10} {:>10} {:>8} {:>8} {:>9}  attach",
            "topic", "rate_hz", "lat_p50_ms", "lat_max_ms", "gaps", "restarts", "total"
        );
        for key in OBSERVED_TOPICS {
            let c = tallies.counts(key);
            let (count, seen) = match tallies.topic(key) {
                Some(t) => (t.window().count, t.window().seen().map(|h| h.summary())),
                None => (0, None),
            };
            let ms = |us: Option<f64>| match us {
                Some(us) => format!("{:.3}", us * 1e-3),
                None => "-".into(),
            };
            let attach = match self.attach.get(key) {
                Some(TopicAttach::Attached { subscribers, .. }) => {
                    format!("ok ({subscribers} subscribers)")
                }
                Some(TopicAttach::Absent) | None => "absent".into(),
                Some(TopicAttach::Refused(why)) => format!("refused: {why}"),
            };
            let _ = writeln!(
                f,
                "{:<14} {:>10.1} {:>10} {:>10} {:>8} {:>8} {:>9}  {}",
                key,
                count as f64 / dt_s,
                ms(seen.map(|s| s.p50)),
                ms(seen.map(|s| s.max)),
                c.jumps(),
                c.restarts,
                c.received + c.rejected,
                attach
            );
        }
        let pipeline = tallies
            .topic(navbox_protocol::AIDING.key)
            .and_then(|t| t.window().upstream_to_pub())
            .map(|h| h.summary());
        let us = |v: Option<f64>| match v {
            Some(us) => format!("{us:.0}"),
            None => "-".into(),
        };
        let _ = writeln!(
            f,
            "pipeline: imu published -> aiding published p50 {} us, max {} us ({} aidings)",
            us(pipeline.map(|s| s.p50)),
            us(pipeline.map(|s| s.max)),
            pipeline.map_or(0, |s| s.count)
        );

        let _ = writeln!(f);
        let _ = writeln!(
            f,
            "{:<3} {:<4} {:<17} {:>9} {:>9} {:>9} {:<5} {:>7} {:>11} {:>6}",
            "ch",
            "sat",
            "state",
            "cn0_dbhz",
            "pll_bw_hz",
            "dll_bw_hz",
            "aided",
            "lock_pi",
            "aid_age_ms",
            "losses"
        );
        if self.channels.is_empty() {
            let _ = writeln!(
                f,
                "    (no channel status seen: gnss.mode without tracking?)"
            );
        }
        for (ch, v) in &self.channels {
            let c = &v.status;
            let _ = writeln!(
                f,
                "{:<3} {:<4} {:<17} {:>9.1} {:>9.1} {:>9.2} {:<5} {:>7.2} {:>11.1} {:>6}",
                ch,
                navbox_protocol::sat_label(c.system, c.prn),
                channel_state::name(c.state),
                c.cn0_est_dbhz,
                c.pll_bw_hz,
                c.dll_bw_hz,
                if c.flags & channel_flags::AIDED != 0 {
                    "yes"
                } else {
                    "no"
                },
                c.phase_lock_indicator,
                c.aiding_age_s * 1e3,
                v.losses
            );
        }

        let _ = writeln!(f);
        let mode = self.nav_last.map(|n| nav_mode::name(n.mode)).unwrap_or("-");
        let nav_health = tallies.health().of(SourceId::NavComputer);
        let (state, conds, rejected) = match nav_health {
            Some(v) => (
                v.state.name(),
                nav_condition_names(v.latest.conditions),
                v.latest.inputs_rejected.to_string(),
            ),
            None => ("-", "-".into(), "-".into()),
        };
        let recoveries = nav_health.map_or(0, |v| v.onsets(nav_conditions::RECOVERED));
        self.nis_window.sort_unstable_by(f64::total_cmp);
        let nis_p50 = if self.nis_window.is_empty() {
            "-".to_string()
        } else {
            format!("{:.2}", self.nis_window[self.nis_window.len() / 2])
        };
        let _ = writeln!(
            f,
            "nav: mode {mode}, health {state} [{conds}], integrity rejections {rejected}, \
             recoveries {} (since attach), RAIM alarms {}",
            recoveries, self.raim_alarms
        );
        let _ = writeln!(
            f,
            "     GNSS velocity innovation NIS (3 dof, gate 7.81): last {}, p50 {nis_p50} over {} PVTs",
            self.nis_last
                .map(|v| format!("{v:.2}"))
                .unwrap_or_else(|| "-".into()),
            self.nis_window.len()
        );
        self.nis_window.clear();

        let _ = writeln!(f);
        let _ = writeln!(
            f,
            "{:<14} {:>8} {:<6} {:>6} {:>9} {:<9} {:>9} {:>7} {:>8}",
            "process", "pid", "node", "cpu_%", "rss_kb", "health", "deadl_miss", "late", "seq_gaps"
        );
        for p in procs {
            let opt = |v: Option<String>| v.unwrap_or_else(|| "-".into());
            let h = p.health;
            let _ = writeln!(
                f,
                "{:<14} {:>8} {:<6} {:>6} {:>9} {:<9} {:>9} {:>7} {:>8}",
                p.name,
                opt(p.pid.map(|v| v.to_string())),
                match p.state {
                    Some(PeerState::Alive) => "alive",
                    Some(PeerState::Dead) => "dead",
                    _ => "absent",
                },
                opt(p.cpu_pct.map(|v| format!("{v:.1}"))),
                opt(p.rss_kb.map(|v| v.to_string())),
                h.map(|h| health_state::name(h.state)).unwrap_or("-"),
                opt(h.map(|h| h.deadline_misses.to_string())),
                opt(h.map(|h| h.inputs_late.to_string())),
                opt(h.map(|h| h.input_seq_gaps.to_string())),
            );
        }
        self.window_start_ns = now_ns;
        tallies.reset_windows();
        f
    }

    /// The newest health of process `p`, from the observer's health view.
    pub fn health_of(tallies: &Tallies, p: SourceId) -> Option<Health> {
        tallies.health().of(p).map(|v| v.latest)
    }
}

fn nav_condition_names(c: u32) -> String {
    let names: Vec<&str> = nav_conditions::NAMES
        .into_iter()
        .filter(|(b, _)| c & b != 0)
        .map(|(_, n)| n)
        .collect();
    if names.is_empty() {
        "nominal".into()
    } else {
        names.join(",")
    }
}

// ---------------------------------------------------------------------------------------
// /proc
// ---------------------------------------------------------------------------------------

/// CPU time (user + system, clock ticks) and RSS (KiB) of `pid`.
fn proc_sample(pid: i32) -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // pid (comm) state ppid ... : fields after the closing parenthesis, utime is the 12th.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split(' ').collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse::<u64>().ok())
        .unwrap_or(0);
    Some((ticks, rss))
}

fn clock_ticks_per_s() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as f64 } else { 100.0 }
}

/// Pid, liveness, CPU (since the previous sample) and RSS of each process.
fn sample_procs(
    nodes: &[NodeInfo],
    cpu_prev: &mut BTreeMap<i32, (u64, Instant)>,
    tick_s: f64,
) -> Vec<ProcView> {
    PROCESSES
        .iter()
        .map(|p| {
            let node = nodes
                .iter()
                .filter(|n| n.name == p.process_name())
                .max_by_key(|n| n.state == PeerState::Alive);
            let pid = node.and_then(|n| n.pid);
            let mut v = ProcView {
                name: p.process_name(),
                pid,
                state: node.map(|n| n.state),
                ..Default::default()
            };
            if let Some(pid) = pid
                && node.map(|n| n.state) == Some(PeerState::Alive)
                && let Some((ticks, rss)) = proc_sample(pid)
            {
                let now = Instant::now();
                if let Some((t0, i0)) = cpu_prev.get(&pid) {
                    let dt = now.duration_since(*i0).as_secs_f64();
                    if dt > 0.0 {
                        v.cpu_pct = Some(ticks.saturating_sub(*t0) as f64 / tick_s / dt * 100.0);
                    }
                }
                cpu_prev.insert(pid, (ticks, now));
                v.rss_kb = Some(rss);
            }
            v
        })
        .collect()
}

// ---------------------------------------------------------------------------------------
// The loop
// ---------------------------------------------------------------------------------------

fn mono_ns() -> u64 {
    navbox_runtime::clock::mono_now().ns()
}

/// How `navbox top` ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopEnd {
    /// `--once`: one frame printed.
    Once,
    /// The system's processes are gone.
    SystemGone,
    /// SIGINT / SIGTERM.
    Interrupted,
}

/// Attach to `target` and print frames to `out` every `interval_s` (one with `once`), until
/// the system goes away or `term` is set.
pub fn top(
    target: &Target,
    interval_s: f64,
    once: bool,
    term: &AtomicBool,
    out: &mut dyn std::io::Write,
) -> anyhow::Result<TopEnd> {
    if !(interval_s.is_finite() && (0.1..=60.0).contains(&interval_s)) {
        anyhow::bail!("--interval-s {interval_s}: must be in [0.1, 60] s");
    }
    // Never create anything in a domain with nobody in it.
    if live_members(&target.domain).is_empty() {
        anyhow::bail!(
            "no running navbox system in {} (no live imu-frontend, gnss-receiver or \
             nav-computer node under {}); start one or check --run / --domain",
            target.from,
            target.domain.root_dir().display()
        );
    }
    let config = observer_config(&target.domain)?;
    let mut obs = Observer::attach(&config, &observer_spec())?;
    let mut mon = Monitor::new(mono_ns());
    let interval = Duration::from_secs_f64(interval_s);
    // SAFETY: isatty on the standard output descriptor.
    let tty = !once && unsafe { libc::isatty(1) == 1 };
    let tick_s = clock_ticks_per_s();
    let mut cpu_prev: BTreeMap<i32, (u64, Instant)> = BTreeMap::new();
    let mut buf = Vec::new();
    let mut next_frame = Instant::now() + interval;
    let mut next_reopen = Instant::now() + Duration::from_millis(500);
    // The first CPU sample, so the first frame has a rate.
    let _ = sample_procs(&obs.nodes(), &mut cpu_prev, tick_s);
    loop {
        if term.load(Ordering::Relaxed) {
            return Ok(TopEnd::Interrupted);
        }
        buf.clear();
        obs.poll(&mut buf);
        for (o, _) in &buf {
            mon.see(o);
        }
        let now = Instant::now();
        let mut gone = false;
        if now >= next_reopen {
            obs.reopen();
            // Detach soon after the system stops (its launcher waits for monitors to go).
            gone = !obs.nodes().iter().any(|n| {
                n.state == PeerState::Alive && PROCESSES.iter().any(|p| p.process_name() == n.name)
            });
            next_reopen = now + Duration::from_millis(200);
        }
        if now >= next_frame || gone {
            let nodes = obs.nodes();
            let mut procs = sample_procs(&nodes, &mut cpu_prev, tick_s);
            for p in &mut procs {
                p.health = PROCESSES
                    .iter()
                    .find(|s| s.process_name() == p.name)
                    .and_then(|s| Monitor::health_of(obs.tallies(), *s));
            }
            mon.set_attach(obs.topics());
            let frame = mon.frame(&target.from, &procs, obs.tallies_mut(), mono_ns());
            let alive = procs.iter().any(|p| p.state == Some(PeerState::Alive));
            let text = if tty {
                format!("\x1b[H\x1b[2J{frame}")
            } else {
                format!("{frame}\n")
            };
            if out
                .write_all(text.as_bytes())
                .and_then(|_| out.flush())
                .is_err()
            {
                // A closed pipe (`navbox top | head`): nothing more to show.
                return Ok(TopEnd::Interrupted);
            }
            if once && !gone {
                return Ok(TopEnd::Once);
            }
            if gone || !alive {
                let _ = writeln!(
                    out,
                    "navbox top: the system in {} has stopped (no live process left)",
                    target.from
                );
                return Ok(TopEnd::SystemGone);
            }
            next_frame = now + interval;
        }
        std::thread::sleep(POLL);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_protocol::{Header, ImuSample, TrackingEvent};
    use navbox_runtime::transport::observe::{observed_key, seen_of};

    fn header(source: SourceId, epoch: u32, seq: u64, t_valid_ns: u64, t_pub: u64) -> Header {
        Header {
            seq,
            t_valid_ns,
            t_pub_mono_ns: t_pub,
            source_id: source as u32,
            seq_epoch: epoch,
        }
    }

    fn health(epoch: u32, seq: u64, source: SourceId, conditions: u32) -> Observed {
        Observed::Data(Msg::Health(Health {
            header: header(source, epoch, seq, seq * 1_000_000_000, 1),
            conditions,
            state: health_state::DEGRADED,
            ..Default::default()
        }))
    }

    /// Feed `o` to the tallies, as the observer does, and to the monitor.
    fn feed(m: &mut Monitor, t: &mut Tallies, o: &Observed, rx_ns: u64) {
        t.see(observed_key(o), &seen_of(o, rx_ns));
        m.see(o);
    }

    #[test]
    fn top_takes_whole_only_the_messages_it_reads() {
        let spec = observer_spec();
        assert_eq!(spec.topics.len(), OBSERVED_TOPICS.len());
        let whole: Vec<&str> = spec
            .topics
            .iter()
            .filter(|(_, t)| *t == Take::Messages)
            .map(|(k, _)| *k)
            .collect();
        assert_eq!(
            whole,
            ["gnss_pvt", "nav_solution", "gnss_tracking", "gnss_events"]
        );
    }

    fn nav_at(t_ms: u64, vel: [f64; 3]) -> NavSolution {
        NavSolution {
            header: header(SourceId::NavComputer, 1, t_ms, t_ms * 1_000_000, 1),
            vel_ecef_mps: vel,
            vel_var_ecef_m2ps2: [0.5, 0.5, 0.5],
            mode: nav_mode::INTEGRATED,
            ..Default::default()
        }
    }

    fn pvt_at(t_ms: u64, vel: [f64; 3]) -> GnssPvt {
        let mut p = GnssPvt {
            header: header(SourceId::GnssReceiver, 1, t_ms, t_ms * 1_000_000, 1),
            vel_ecef_mps: vel,
            flags: pvt_flags::VALID,
            ..Default::default()
        };
        p.vel_cov_ecef_m2ps2 = [0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.5];
        p
    }

    #[test]
    fn the_velocity_innovation_is_the_quadratic_form_of_the_summed_covariance() {
        // S = I: the NIS is |d|^2.
        let n = nav_at(0, [1.0, 2.0, 3.0]);
        let p = pvt_at(0, [2.0, 2.0, 5.0]);
        assert!((vel_nis(&p, &n).unwrap() - 5.0).abs() < 1e-12);
        // A correlated covariance: d^T S^-1 d with S = [[2,1,0],[1,2,0],[0,0,1]] + 0.
        let mut p2 = p;
        p2.vel_cov_ecef_m2ps2 = [2.0, 1.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 1.0];
        let mut n2 = n;
        n2.vel_var_ecef_m2ps2 = [0.0; 3];
        p2.vel_ecef_mps = [2.0, 2.0, 3.0];
        // d = (1, 0, 0); S^-1[0][0] = 2/3.
        assert!((vel_nis(&p2, &n2).unwrap() - 2.0 / 3.0).abs() < 1e-12);
        // Not positive definite: no ratio.
        p2.vel_cov_ecef_m2ps2 = [0.0; 9];
        assert!(vel_nis(&p2, &n2).is_none());
    }

    #[test]
    fn a_pvt_is_compared_with_the_nav_solution_at_its_epoch() {
        let mut m = Monitor::new(0);
        for k in 0..=10u64 {
            let t = k * 10;
            m.see(&Observed::Data(Msg::NavSolution(nav_at(
                t,
                [t as f64, 0.0, 0.0],
            ))));
        }
        // Epoch 50 ms: the nav solution of 50 ms has the same velocity.
        m.see(&Observed::Data(Msg::GnssPvt(pvt_at(50, [50.0, 0.0, 0.0]))));
        assert_eq!(m.nis_last, Some(0.0));
        // Epoch 55 ms: the one of 50 ms (the newest before), 5 m/s apart: NIS 25.
        m.see(&Observed::Data(Msg::GnssPvt(pvt_at(55, [55.0, 0.0, 0.0]))));
        assert!((m.nis_last.unwrap() - 25.0).abs() < 1e-9);
        // An epoch with no nav solution within 10 ms is not compared.
        m.see(&Observed::Data(Msg::GnssPvt(pvt_at(500, [0.0; 3]))));
        assert_eq!(m.nis_window.len(), 2);
    }

    #[test]
    fn a_frame_shows_rates_channels_and_losses_then_starts_a_new_window() {
        let mut m = Monitor::new(0);
        let mut t = Tallies::default();
        for k in 0..500u64 {
            let s = ImuSample {
                header: header(SourceId::ImuFrontend, 3, k, k * 1_000_000, 1_000),
                ..Default::default()
            };
            feed(&mut m, &mut t, &Observed::Data(Msg::Imu(s)), 1_000 + 20_000);
        }
        // Two skipped on the IMU stream, one restart of it.
        for (e, k) in [(3, 502), (4, 0)] {
            let s = ImuSample {
                header: header(SourceId::ImuFrontend, e, k, k * 1_000_000, 1_000),
                ..Default::default()
            };
            feed(&mut m, &mut t, &Observed::Data(Msg::Imu(s)), 1_000 + 20_000);
        }
        // The nav computer's health: degraded, RECOVERED risen twice.
        let r = nav_conditions::RECOVERED;
        for (k, c) in [0, r, 0, r].into_iter().enumerate() {
            feed(
                &mut m,
                &mut t,
                &health(1, k as u64, SourceId::NavComputer, c),
                2,
            );
        }
        for (ch, state, flags) in [
            (0u32, channel_state::TRACKING_AIDED, channel_flags::AIDED),
            (1, channel_state::LOST, 0),
        ] {
            let c = ChannelStatus {
                header: header(SourceId::GnssReceiver, 1, ch as u64, 0, 1),
                system: b'R',
                prn: 8 + ch as u8,
                state,
                flags,
                channel: ch,
                cn0_est_dbhz: 41.5,
                ..Default::default()
            };
            feed(&mut m, &mut t, &Observed::Data(Msg::GnssTracking(c)), 2);
        }
        let e = TrackingEvent {
            header: header(SourceId::GnssReceiver, 1, 0, 0, 1),
            system: b'R',
            prn: 9,
            kind: tracking_event_kind::LOSS_OF_LOCK,
            ..Default::default()
        };
        feed(&mut m, &mut t, &Observed::Data(Msg::GnssEvents(e)), 2);
        let f = m.frame("test", &[], &mut t, 500_000_000);
        let imu = f.lines().find(|l| l.starts_with("imu ")).unwrap();
        let cols: Vec<&str> = imu.split_whitespace().collect();
        assert_eq!(cols[1], "1004.0", "502 messages in 0.5 s: {imu}");
        assert_eq!(cols[2], "0.020", "latency 20 us: {imu}");
        assert_eq!(
            &cols[4..7],
            ["2", "1", "502"],
            "gaps, restarts, total: {imu}"
        );
        let nav = f.lines().find(|l| l.starts_with("nav: ")).unwrap();
        assert!(
            nav.contains("health degraded") && nav.contains("recoveries 2"),
            "{nav}"
        );
        let r08 = f.lines().find(|l| l.contains("R08")).unwrap();
        assert!(
            r08.contains("tracking-aided") && r08.contains("yes"),
            "{r08}"
        );
        let r09 = f.lines().find(|l| l.contains("R09")).unwrap();
        assert!(
            r09.contains("lost") && r09.trim_end().ends_with('1'),
            "{r09}"
        );
        for key in OBSERVED_TOPICS {
            assert!(
                f.lines().any(|l| l.starts_with(&format!("{key} "))),
                "{key}"
            );
        }
        // The next window has seen nothing.
        let f2 = m.frame("test", &[], &mut t, 1_000_000_000);
        let imu2 = f2.lines().find(|l| l.starts_with("imu ")).unwrap();
        assert_eq!(imu2.split_whitespace().nth(1), Some("0.0"));
    }
}
