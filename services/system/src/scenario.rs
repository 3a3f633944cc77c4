//! Scenarios: typed, validated TOML, built in or from a file, with `--set key=value`
//! overrides. Each section's type belongs to the service that uses it; this module composes
//! them and validates the whole once, at start.

use gnss_receiver::GnssConfig;
use imu_frontend::imu_model::ImuModelConfig;
use nav_computer::engine::{FilterKind, NavConfig, ResolvedNavConfig};
use navbox_common::config::{ConfigError, apply_overrides, from_table, parse_toml};
use navbox_common::time::Mode;
use navbox_trajectory::TrajectoryConfig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Scenario time 0 in GPS time. Each field defaults on its own, so a partial `[start]`
/// (or `--set start.gps_tow_s=...`) merges into the default epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartEpoch {
    pub gps_week: u32,
    pub gps_tow_s: f64,
}

impl Default for StartEpoch {
    /// 2012-10-31 00:00:00 GPS time (week 1712, Wednesday), the day of the shipped broadcast
    /// ephemerides.
    fn default() -> Self {
        StartEpoch {
            gps_week: 1712,
            gps_tow_s: 259_200.0,
        }
    }
}

/// `[replay]`: run on recorded data instead of simulation.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    /// IMU samples from this CSV file (format: `imu_frontend::replay`). Relative paths are
    /// relative to the scenario file.
    pub imu_csv: Option<PathBuf>,
    /// GNSS PVTs from this file, with `gnss.mode = "replay"`: navbox CSV, RTKLIB `.pos` or
    /// NMEA (formats: `gnss_receiver::replay`). Relative paths are relative to the scenario
    /// file. `gnss_csv`, its name before other formats, is accepted as an alias.
    #[serde(alias = "gnss_csv")]
    pub gnss_file: Option<PathBuf>,
    /// `gnss.mode = "rinex"`: the RINEX observation file (2.x or 3.x) the receiver solves
    /// epoch by epoch, and its navigation file. Relative paths are relative to the scenario
    /// file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rinex_obs: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rinex_nav: Option<PathBuf>,
    /// The format of `gnss_file`: "auto" (detected from the content, the default) or
    /// "csv", "rtklib-pos", "nmea", which the content must then match.
    #[serde(default)]
    pub gnss_format: gnss_receiver::replay::GnssFileFormat,
    /// A reference trajectory to evaluate against (any GNSS replay format): with it the
    /// summary's errors, outages and plots are against it; a replay without it has no error
    /// figures at all. Relative paths are relative to the scenario file.
    pub reference_file: Option<PathBuf>,
    /// Its format, as `gnss_format`.
    #[serde(default)]
    pub reference_format: gnss_receiver::replay::GnssFileFormat,
    /// The point the reference describes: `imu` (default) or `antenna`
    /// (`nav.integration.lever_arm_body_m` from the IMU).
    #[serde(default)]
    pub reference_point: ReferencePoint,
    /// IMU replay: how to read `imu_csv` (units, axes, time offset).
    #[serde(default)]
    pub imu: imu_frontend::replay::ImuFileFormat,
}

/// `replay.reference_point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReferencePoint {
    #[default]
    Imu,
    Antenna,
}

/// `[run]`: process supervision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// Wall time a process waits on a silent peer before checking it, s.
    #[serde(default = "default_peer_timeout")]
    pub peer_timeout_s: f64,
    /// Wall time the launcher gives each process (started or restarted) to become ready
    /// (its ports open, `READY` on stdout) before it stops the run naming it, s.
    #[serde(default = "default_start_timeout")]
    pub start_timeout_s: f64,
    /// How a waiting process learns that its inputs arrived: `event` (block on the
    /// iceoryx2 wake listener) or `poll` (spin on the subscribers, a core each).
    #[serde(default)]
    pub receive: navbox_runtime::runner::ReceiveMode,
    /// CPUs each process runs on, by process name (`imu-frontend`, `gnss-receiver`,
    /// `nav-computer`), as systemd's `CPUAffinity=`: e.g. a busy-polling nav computer on a
    /// core of its own. A process not named keeps the launcher's CPUs.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub cpu_affinity: BTreeMap<String, Vec<usize>>,
    /// `SCHED_FIFO` priority (1-99) per process name, as systemd's
    /// `CPUSchedulingPolicy=fifo` + `CPUSchedulingPriority=`; a process not named runs
    /// under the normal scheduler. Where not permitted, the process says so and runs on.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub fifo_priority: BTreeMap<String, u8>,
    /// `[run.bridge]`: some processes in a second iceoryx2 domain behind a Zenoh bridge
    /// pair (`navbox run --behind-bridge`); none: all three in one domain.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bridge: Option<BridgeSection>,
}

/// `[run.bridge]`: the processes behind a bridge (the launcher starts the two bridge ends,
/// see the `bridged` module).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeSection {
    /// The processes in the second domain, behind the bridge: one or two of
    /// `imu-frontend`, `gnss-receiver`, `nav-computer`.
    pub behind: Vec<String>,
    /// The endpoint the launcher's end (`host-a`) listens on and the other end (`host-b`)
    /// connects to, `tcp/<address>:<port>`; none: `tcp/127.0.0.1:<a free port>` (loopback).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub listen: Option<String>,
    /// Topics carried on top of those the processes on each side read (e.g. `nav_solution`
    /// for a monitor on the launcher's side).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub topics: Vec<String>,
}

impl BridgeSection {
    /// The processes behind the bridge, checked: known, not repeated, at least one and not
    /// all three. Errors name the key (`run.bridge.behind`).
    pub fn behind_ids(&self) -> Result<Vec<navbox_protocol::SourceId>, ConfigError> {
        let key = "run.bridge.behind";
        let bad = |why: String| ConfigError::new("scenario", key, why);
        let mut ids = Vec::new();
        for name in &self.behind {
            let id = navbox_bridge::topics::parse_process(name).map_err(|_| {
                bad(format!(
                    "no such process `{name}` (the processes are {})",
                    navbox_runtime::process::PROCESS_NAMES.join(", ")
                ))
            })?;
            if ids.contains(&id) {
                return Err(bad(format!("`{name}` is named twice")));
            }
            ids.push(id);
        }
        if ids.is_empty() {
            return Err(bad(
                "names no process: give one or two of imu-frontend, gnss-receiver, \
                 nav-computer"
                    .into(),
            ));
        }
        if ids.len() >= navbox_runtime::process::PROCESS_NAMES.len() {
            return Err(bad(
                "names all three processes: a bridge needs at least one on the launcher's \
                 side (put one or two behind it)"
                    .into(),
            ));
        }
        Ok(ids)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        self.behind_ids()?;
        if let Some(e) = &self.listen {
            navbox_bridge::config::check_endpoint("listen", e)
                .map_err(|x| ConfigError::new("scenario", "run.bridge.listen", x.to_string()))?;
        }
        for t in &self.topics {
            navbox_bridge::topics::Bridged::parse(t)
                .map_err(|x| ConfigError::new("scenario", "run.bridge.topics", x.to_string()))?;
        }
        Ok(())
    }
}

fn default_peer_timeout() -> f64 {
    5.0
}

fn default_start_timeout() -> f64 {
    30.0
}

impl Default for RunSection {
    fn default() -> Self {
        RunSection {
            peer_timeout_s: default_peer_timeout(),
            start_timeout_s: default_start_timeout(),
            receive: Default::default(),
            cpu_affinity: BTreeMap::new(),
            fifo_priority: BTreeMap::new(),
            bridge: None,
        }
    }
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub duration_s: f64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_mode")]
    pub mode: Mode,
    #[serde(default)]
    pub start: StartEpoch,
    pub trajectory: TrajectoryConfig,
    #[serde(default)]
    pub imu: ImuModelConfig,
    #[serde(default)]
    pub replay: ReplayConfig,
    #[serde(default)]
    pub gnss: GnssConfig,
    #[serde(default)]
    pub nav: NavConfig,
    #[serde(default)]
    pub run: RunSection,
}

fn default_mode() -> Mode {
    Mode::Lockstep
}

/// The built-in scenarios: (name, TOML text).
pub const BUILTIN: &[(&str, &str)] = &[
    ("default", include_str!("../scenarios/default.toml")),
    ("static", include_str!("../scenarios/static.toml")),
    ("paper-hd", include_str!("../scenarios/paper-hd.toml")),
    ("aircraft", include_str!("../scenarios/aircraft.toml")),
    (
        "paper-table2",
        include_str!("../scenarios/paper-table2.toml"),
    ),
    (
        "paper-table2-tracking",
        include_str!("../scenarios/paper-table2-tracking.toml"),
    ),
    ("gnss-jump", include_str!("../scenarios/gnss-jump.toml")),
    ("gnss-ramp", include_str!("../scenarios/gnss-ramp.toml")),
    ("car", include_str!("../scenarios/car.toml")),
    (
        "gnss-jamming",
        include_str!("../scenarios/gnss-jamming.toml"),
    ),
    (
        "soak-jamming",
        include_str!("../scenarios/soak-jamming.toml"),
    ),
];

/// Load a scenario by built-in name or file path and apply overrides.
pub fn load(name_or_file: &str, overrides: &[String]) -> Result<Scenario, ConfigError> {
    let (source, text, base) =
        if let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_file) {
            (
                format!("built-in scenario `{name_or_file}`"),
                text.to_string(),
                None,
            )
        } else {
            let path = Path::new(name_or_file);
            if !path.exists() {
                let names: Vec<&str> = BUILTIN.iter().map(|(n, _)| *n).collect();
                return Err(ConfigError::new(
                    name_or_file,
                    ".",
                    format!(
                        "no such built-in scenario or file (built-ins: {})",
                        names.join(", ")
                    ),
                ));
            }
            let text = navbox_common::fsutil::read_input_text(path)
                .map_err(|e| ConfigError::new(name_or_file, ".", e.source.to_string()))?;
            (
                name_or_file.to_string(),
                text,
                path.parent().map(Path::to_path_buf),
            )
        };
    let mut table = parse_toml(&source, &text)?;
    apply_overrides(&mut table, overrides)?;
    placeholder_trajectory_for_replay(&mut table);
    let mut sc: Scenario = from_table(&source, table)?;
    if let Some(base) = base {
        for p in [
            sc.replay.imu_csv.as_mut(),
            sc.replay.gnss_file.as_mut(),
            sc.replay.reference_file.as_mut(),
            sc.replay.rinex_obs.as_mut(),
            sc.replay.rinex_nav.as_mut(),
        ]
        .into_iter()
        .flatten()
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
    }
    sc.validate().map_err(|mut e| {
        e.source_name = source.clone();
        e
    })?;
    Ok(sc)
}

/// A replay of a recorded IMU has no trajectory of its own: without a `[trajectory]` section
/// it gets the placeholder `kind = "static"` (at the default latitude, which only enters
/// the configuration check of a static alignment), so a user's replay scenario need not
/// invent one. A simulated run still has to name its trajectory.
fn placeholder_trajectory_for_replay(table: &mut toml::Table) {
    let replays_imu = table.get("replay").and_then(|r| r.get("imu_csv")).is_some();
    if replays_imu && !table.contains_key("trajectory") {
        let mut t = toml::Table::new();
        t.insert("kind".into(), toml::Value::String("static".into()));
        table.insert("trajectory".into(), toml::Value::Table(t));
    }
}

impl Scenario {
    /// The nav computer's configuration, resolved from `[imu]` and `[nav]`: the one place
    /// where the filter's rate (`imu.rate_hz`) and its noise and initial-sigma defaults (the
    /// statistics of `[imu]`: the grade's table entry plus `imu.*` overrides) are taken,
    /// and overrides under `nav.integration.ekf` / `nav.integration.initial_sigmas` applied.
    /// [`Scenario::validate`] runs it (with the cross-section checks), so at load time every
    /// error is found; the launcher hands its result to the nav computer. A pure function of
    /// the scenario: whoever calls it gets the same configuration.
    pub fn resolve_nav(&self) -> Result<ResolvedNavConfig, ConfigError> {
        let imu = self.imu.stats()?;
        self.nav.resolve_with(
            &imu,
            &nav_computer::integrated::ResolveContext {
                grade: self.imu.grade,
                imu_replayed: self.replay.imu_csv.is_some(),
                lat_deg: self.trajectory.lat_deg,
            },
        )
    }

    /// Cross-section validation; each section validates itself too.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |k: &str, p: String| Err(ConfigError::new("scenario", k, p));
        // The name becomes a directory name (navbox-out/<name>): one plain path component.
        let name_ok = !self.name.is_empty()
            && self.name.len() <= 64
            && !self.name.starts_with('.')
            && self
                .name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.');
        if !name_ok {
            return err(
                "name",
                format!(
                    "must be 1-64 characters of [A-Za-z0-9._-], not starting with '.', got {:?}",
                    self.name
                ),
            );
        }
        if !(self.imu.rate_hz.is_finite() && (1.0..=10_000.0).contains(&self.imu.rate_hz)) {
            return err(
                "imu.rate_hz",
                format!("must be in [1, 10000] Hz, got {}", self.imu.rate_hz),
            );
        }
        if !(self.duration_s.is_finite()
            && self.duration_s > 0.0
            && self.duration_s <= 7.0 * 86400.0)
        {
            return err(
                "duration_s",
                format!("must be in (0, 604800] s, got {}", self.duration_s),
            );
        }
        if !(self.start.gps_tow_s.is_finite() && (0.0..604_800.0).contains(&self.start.gps_tow_s)) {
            return err(
                "start.gps_tow_s",
                format!("must be in [0, 604800), got {}", self.start.gps_tow_s),
            );
        }
        if self.duration_s * self.imu.rate_hz < 1.0 - 1e-9 {
            return err(
                "duration_s",
                format!(
                    "{} s is shorter than one IMU period ({} s at imu.rate_hz = {})",
                    self.duration_s,
                    1.0 / self.imu.rate_hz,
                    self.imu.rate_hz
                ),
            );
        }
        if !(self.run.peer_timeout_s.is_finite()
            && (0.1..=3600.0).contains(&self.run.peer_timeout_s))
        {
            return err(
                "run.peer_timeout_s",
                format!("must be in [0.1, 3600] s, got {}", self.run.peer_timeout_s),
            );
        }
        if !(self.run.start_timeout_s.is_finite()
            && (0.1..=3600.0).contains(&self.run.start_timeout_s))
        {
            return err(
                "run.start_timeout_s",
                format!("must be in [0.1, 3600] s, got {}", self.run.start_timeout_s),
            );
        }
        if let Some(b) = &self.run.bridge {
            b.validate()?;
        }
        let cpus = navbox_runtime::process::online_cpus();
        let process_key = |table: &str, process: &str| -> Result<String, ConfigError> {
            let key = format!("run.{table}.{process}");
            if navbox_runtime::process::PROCESS_NAMES.contains(&process) {
                Ok(key)
            } else {
                Err(ConfigError::new(
                    "scenario",
                    &key,
                    format!(
                        "no such process (the processes are {})",
                        navbox_runtime::process::PROCESS_NAMES.join(", ")
                    ),
                ))
            }
        };
        for (process, list) in &self.run.cpu_affinity {
            let key = process_key("cpu_affinity", process)?;
            if list.is_empty() {
                return err(&key, "must name at least one CPU".into());
            }
            if let Some(c) = list.iter().find(|c| **c >= cpus) {
                return err(
                    &key,
                    format!(
                        "CPU {c} does not exist: this machine has CPUs 0-{}",
                        cpus - 1
                    ),
                );
            }
        }
        for (process, prio) in &self.run.fifo_priority {
            let key = process_key("fifo_priority", process)?;
            if !(1..=99).contains(prio) {
                return err(&key, format!("must be in [1, 99], got {prio}"));
            }
        }
        self.trajectory.validate()?;
        self.imu.validate()?;
        self.gnss.validate()?;
        let nav = self.resolve_nav()?;
        self.check_fusion_timing(&nav)?;
        match (self.gnss.mode, &self.replay.gnss_file) {
            (gnss_receiver::GnssMode::Replay, None) => {
                return err(
                    "replay.gnss_file",
                    "gnss.mode = \"replay\" needs a PVT file".into(),
                );
            }
            (gnss_receiver::GnssMode::Replay, Some(p)) => {
                // Read with the declared format here (a mismatch is refused); the receiver
                // detects the same format from the same content.
                let r = gnss_receiver::replay::read_gnss_replay_as(
                    p,
                    self.replay.gnss_format,
                    self.start.gps_week,
                    self.start.gps_tow_s,
                )
                .map_err(|e| ConfigError::key("replay.gnss_file", e.to_string()))?;
                if r.pvts.is_empty() {
                    return err(
                        "replay.gnss_file",
                        format!("{}: holds no GNSS epoch", p.display()),
                    );
                }
            }
            (_, Some(_)) => {
                return err(
                    "replay.gnss_file",
                    "set gnss.mode = \"replay\" to use a PVT file".into(),
                );
            }
            _ => {}
        }
        match (
            self.gnss.mode,
            &self.replay.rinex_obs,
            &self.replay.rinex_nav,
        ) {
            (gnss_receiver::GnssMode::Rinex, Some(o), Some(n)) => {
                // Solved once here so a bad file is refused before any process starts.
                gnss_receiver::replay::rinex_replay::read_rinex_replay(
                    o,
                    n,
                    self.start.gps_week,
                    self.start.gps_tow_s,
                    &self.gnss.few_satellites,
                )
                .map_err(|e| ConfigError::key("replay.rinex_obs", e.to_string()))?;
            }
            (gnss_receiver::GnssMode::Rinex, o, _) => {
                return err(
                    if o.is_none() {
                        "replay.rinex_obs"
                    } else {
                        "replay.rinex_nav"
                    },
                    "gnss.mode = \"rinex\" needs replay.rinex_obs and replay.rinex_nav".into(),
                );
            }
            (_, Some(_), _) | (_, _, Some(_)) => {
                return err(
                    "replay.rinex_obs",
                    "set gnss.mode = \"rinex\" to use RINEX files".into(),
                );
            }
            _ => {}
        }
        if self.nav.gnss_update != nav_computer::measurement_update::GnssUpdate::Pvt
            && !matches!(
                self.gnss.mode,
                gnss_receiver::GnssMode::Rinex | gnss_receiver::GnssMode::Spp
            )
        {
            return err(
                "nav.gnss_update",
                "the measurement-level update needs the receiver's observables: \
                 gnss.mode = \"rinex\" or \"spp\""
                    .into(),
            );
        }
        if let Some(p) = &self.replay.reference_file {
            let r = gnss_receiver::replay::read_reference(
                p,
                self.replay.reference_format,
                self.start.gps_week,
                self.start.gps_tow_s,
            )
            .map_err(|e| ConfigError::key("replay.reference_file", e.to_string()))?;
            if r.points.is_empty() {
                return err(
                    "replay.reference_file",
                    format!("{}: holds no position", p.display()),
                );
            }
        }
        self.replay
            .imu
            .validate()
            .map_err(|e| ConfigError::key(format!("replay.imu.{}", e.0), e.1))?;
        if self.replay.imu != Default::default() && self.replay.imu_csv.is_none() {
            return err(
                "replay.imu",
                "describes an IMU file: set replay.imu_csv too".into(),
            );
        }
        if let Some(p) = &self.replay.imu_csv {
            // Parsed once here so a bad file is refused before any process starts.
            let data = imu_frontend::replay::read_replay_as(p, &self.replay.imu)
                .map_err(|e| ConfigError::key("replay.imu_csv", e.to_string()))?;
            if data.samples.is_empty() {
                return err(
                    "replay.imu_csv",
                    format!("{}: holds no IMU sample", p.display()),
                );
            }
            // Each sample is integrated over its own interval and the output grids are set
            // by time, so a file at another rate than imu.rate_hz runs (a warning in the
            // summary, `imu_rate_mismatch`); only a file whose typical interval is itself
            // an IMU outage cannot be integrated.
            if data.nominal_dt_s.is_nan() || data.nominal_dt_s > imu_frontend::replay::IMU_OUTAGE_S
            {
                return err(
                    "replay.imu_csv",
                    format!(
                        "{}: the samples are {:.6} s apart (median), more than the {} s an \
                         IMU gap may last: not an IMU stream that can be integrated",
                        p.display(),
                        data.nominal_dt_s,
                        imu_frontend::replay::IMU_OUTAGE_S
                    ),
                );
            }
        }
        Ok(())
    }

    /// GNSS fusion at the time of validity needs each PVT epoch to be an IMU sample time
    /// within the nav computer's history. The covariance grid need not align with the GNSS
    /// epochs: a PVT is fused from the latest snapshot at or before its epoch (see
    /// `nav_computer::integrated`). Checked here, with messages naming every key involved,
    /// instead of PVTs "fused late" without a word.
    fn check_fusion_timing(&self, nav: &ResolvedNavConfig) -> Result<(), ConfigError> {
        let ig = &nav.integration;
        if nav.filter != FilterKind::Ekf || !ig.delay_compensation {
            return Ok(());
        }
        let imu_period_ns = (1e9 / self.imu.rate_hz).round() as u64;
        let gnss_period_ns = self.gnss.period_ns();
        // Replayed PVTs carry the file's epochs, not the gnss.rate_hz grid.
        if !matches!(
            self.gnss.mode,
            gnss_receiver::GnssMode::Replay | gnss_receiver::GnssMode::Rinex
        ) && (imu_period_ns == 0 || !gnss_period_ns.is_multiple_of(imu_period_ns))
        {
            return Err(ConfigError::key(
                "gnss.rate_hz",
                format!(
                    "the GNSS period ({} ms) is not a whole number of IMU periods \
                     (imu.rate_hz = {} Hz, {} ms): the PVT epochs would fall between IMU \
                     samples and could not be fused at their time of validity",
                    gnss_period_ns as f64 * 1e-6,
                    self.imu.rate_hz,
                    imu_period_ns as f64 * 1e-6
                ),
            ));
        }
        // A PVT arrives output_delay_s after its epoch and rolls back to a snapshot up to one
        // covariance period before it: both must lie inside the history.
        let cov_period_s = ig.ekf.covariance_every_n as f64 / self.imu.rate_hz;
        let needed_s = self.gnss.output_delay_s + cov_period_s;
        if needed_s >= ig.history_s {
            return Err(ConfigError::key(
                "nav.integration.history_s",
                format!(
                    "{} s does not cover gnss.output_delay_s ({} s) plus one covariance \
                     period (nav.integration.ekf.covariance_every_n = {} samples at \
                     imu.rate_hz = {} Hz: {} s): PVTs would be fused late; make it > {} s",
                    ig.history_s,
                    self.gnss.output_delay_s,
                    ig.ekf.covariance_every_n,
                    self.imu.rate_hz,
                    cov_period_s,
                    needed_s
                ),
            ));
        }
        Ok(())
    }
}

/// `navbox scenarios`: each built-in scenario's name, duration and description on a line.
pub fn print_builtin() -> anyhow::Result<()> {
    use std::io::Write;
    let w = BUILTIN.iter().map(|(n, _)| n.len()).max().unwrap_or(0);
    let mut out = std::io::stdout().lock();
    for (name, _) in BUILTIN {
        let sc = load(name, &[]).map_err(|e| anyhow::anyhow!("{e}"))?;
        let line = writeln!(
            out,
            "{name:<w$} {:>6.0} s  {}",
            sc.duration_s, sc.description
        );
        // A closed pipe (`navbox scenarios | head`) ends the listing, quietly.
        match line {
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
            other => other?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_loads_and_validates() {
        for (name, _) in BUILTIN {
            let sc = load(name, &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(sc.duration_s > 0.0);
        }
    }

    #[test]
    fn unknown_key_is_refused_with_its_path() {
        let e = load("static", &["imu.grad=ideal".into()]).unwrap_err();
        assert!(e.to_string().contains("imu.grad"), "{e}");
        let e = load("static", &["bogus=1".into()]).unwrap_err();
        assert!(e.to_string().contains("bogus"), "{e}");
    }

    #[test]
    fn real_time_placement_names_real_processes_cpus_and_priorities() {
        let ok = load(
            "static",
            &[
                r#"run.cpu_affinity={"nav-computer"=[0]}"#.into(),
                r#"run.fifo_priority={"imu-frontend"=60}"#.into(),
            ],
        )
        .unwrap();
        assert_eq!(ok.run.cpu_affinity["nav-computer"], vec![0]);
        assert_eq!(ok.run.fifo_priority["imu-frontend"], 60);
        for (set, key) in [
            (r#"run.cpu_affinity={"nav"=[0]}"#, "run.cpu_affinity.nav"),
            (
                r#"run.cpu_affinity={"nav-computer"=[]}"#,
                "run.cpu_affinity.nav-computer",
            ),
            (
                r#"run.cpu_affinity={"nav-computer"=[4096]}"#,
                "run.cpu_affinity.nav-computer",
            ),
            (
                r#"run.fifo_priority={"imu-frontend"=0}"#,
                "run.fifo_priority.imu-frontend",
            ),
            (
                r#"run.fifo_priority={"receiver"=10}"#,
                "run.fifo_priority.receiver",
            ),
        ] {
            let e = load("static", &[set.into()]).unwrap_err();
            assert_eq!(e.key, key, "{set}: {e}");
        }
    }

    #[test]
    fn bad_value_is_refused_with_its_key() {
        let e = load("static", &["imu.grade=platinum".into()]).unwrap_err();
        assert_eq!(e.key, "imu.grade", "{e}");
        let e = load("static", &["duration_s=-5".into()]).unwrap_err();
        assert_eq!(e.key, "duration_s", "{e}");
        let e = load("static", &["gnss.rate_hz=3".into()]).unwrap_err();
        assert_eq!(e.key, "gnss.rate_hz", "{e}");
    }

    #[test]
    fn override_changes_the_value() {
        let sc = load("paper-hd", &["imu.grade=ideal".into(), "seed=42".into()]).unwrap();
        assert_eq!(sc.seed, 42);
        assert_eq!(
            sc.imu,
            load("static", &["imu.grade=ideal".into()]).unwrap().imu
        );
    }

    /// Every floating-point leaf of a resolved scenario (tables and arrays), as
    /// (dotted key, the value with that leaf replaced by `bad`, in TOML syntax).
    /// Every float of `v` (at `key`), wherever it is (nested tables, arrays, arrays of
    /// tables), as `(key to --set, value with that one float poisoned with bad, the path the
    /// error must name)`. A float inside an array is set by setting the whole array (a
    /// `--set` key has no index), and its error names the element (`k[0].q`).
    fn float_leaves(v: &toml::Value, key: &str, bad: f64, out: &mut Vec<(String, String, String)>) {
        match v {
            toml::Value::Table(t) => {
                for (k, x) in t {
                    let key = if key.is_empty() {
                        k.clone()
                    } else {
                        format!("{key}.{k}")
                    };
                    float_leaves(x, &key, bad, out);
                }
            }
            toml::Value::Float(_) => out.push((
                key.to_string(),
                toml::Value::Float(bad).to_string(),
                key.to_string(),
            )),
            toml::Value::Array(_) => {
                // The paths of the floats inside, then one poisoned copy per float.
                fn paths(v: &toml::Value, at: &str, out: &mut Vec<String>) {
                    match v {
                        toml::Value::Float(_) => out.push(at.to_string()),
                        toml::Value::Array(a) => {
                            for (i, x) in a.iter().enumerate() {
                                paths(x, &format!("{at}[{i}]"), out);
                            }
                        }
                        toml::Value::Table(t) => {
                            for (k, x) in t {
                                paths(x, &format!("{at}.{k}"), out);
                            }
                        }
                        _ => {}
                    }
                }
                fn poison(v: &mut toml::Value, at: &str, target: &str, bad: f64) {
                    match v {
                        toml::Value::Float(x) if at == target => *x = bad,
                        toml::Value::Array(a) => {
                            for (i, x) in a.iter_mut().enumerate() {
                                poison(x, &format!("{at}[{i}]"), target, bad);
                            }
                        }
                        toml::Value::Table(t) => {
                            for (k, x) in t.iter_mut() {
                                poison(x, &format!("{at}.{k}"), target, bad);
                            }
                        }
                        _ => {}
                    }
                }
                let mut found = Vec::new();
                paths(v, key, &mut found);
                for target in found {
                    let mut arr = v.clone();
                    poison(&mut arr, key, &target, bad);
                    out.push((key.to_string(), arr.to_string(), target));
                }
            }
            _ => {}
        }
    }

    /// Settings that no built-in has but whose nested numbers must be refused as well: an
    /// array of tables with an inline table inside (a jammer with its on/off gating and
    /// repeat), a GNSS fault, repeated outages.
    const NESTED: &[&str] = &[
        "gnss.jammers=[{js_profile_db = [[0.0, 10.0], [5.0, 20.0]], q = 2.0, \
         on_off = {period_s = 1.0, on_s = 0.5, start_s = 0.0, end_s = 8.0}, repeat_s = 10.0}]",
        "gnss.faults=[{start_s = 1.0, end_s = 2.0, pos_step_ned_m = [1.0, 0.0, 0.0], \
         vel_step_ned_mps = [0.0, 0.5, 0.0], pos_ramp_ned_mps = [0.0, 0.0, 0.1]}]",
        "gnss.outages_s=[[1.0, 2.0]]",
        "gnss.outages_repeat_s=10.0",
    ];

    /// NaN and infinity are refused for every numeric setting of every built-in scenario,
    /// nested at any depth (tables, arrays, arrays of tables, and the nested settings of
    /// [`NESTED`] that no built-in has), and the error names the full path of the number
    /// (`gnss.jammers[0].on_off.end_s`): the refusal is a property of loading
    /// (`navbox_common::config::refuse_non_finite`), not of each section's range checks.
    #[test]
    fn nan_and_infinity_are_refused_for_every_numeric_key() {
        let mut checked = 0;
        let mut nested_checked = 0;
        let mut wrong: Vec<String> = Vec::new();
        for (name, _) in BUILTIN {
            // The built-in with the nested settings it accepts.
            let mut base: Vec<String> = Vec::new();
            for n in NESTED {
                let mut with = base.clone();
                with.push((*n).to_string());
                if load(name, &with).is_ok() {
                    base = with;
                }
            }
            let sc = load(name, &base).unwrap();
            let table =
                toml::Value::Table(parse_toml("resolved", &toml::to_string(&sc).unwrap()).unwrap());
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let mut leaves = Vec::new();
                float_leaves(&table, "", bad, &mut leaves);
                for (key, value, path) in leaves {
                    let mut set = base.clone();
                    set.push(format!("{key}={value}"));
                    match load(name, &set) {
                        Ok(_) => wrong.push(format!("{name}: {path} = {bad} was accepted")),
                        Err(e) if e.key != path => {
                            wrong.push(format!("{name}: {path} = {bad}: the error names {e}"))
                        }
                        Err(_) => {}
                    }
                    checked += 1;
                    nested_checked += usize::from(path.contains('['));
                }
            }
        }
        wrong.sort();
        wrong.dedup();
        assert!(wrong.is_empty(), "{}", wrong.join("\n"));
        assert!(checked > 300, "{checked} keys checked");
        assert!(
            nested_checked > 100,
            "{nested_checked} numbers inside arrays checked"
        );
    }

    /// A replay of a recorded IMU needs no `[trajectory]` (it gets the static placeholder);
    /// a simulated run without one is refused, naming the section.
    #[test]
    fn only_a_replay_may_leave_out_the_trajectory() {
        let tmp = tempfile::Builder::new()
            .prefix("navbox-no-traj-")
            .tempdir()
            .unwrap();
        let dir = tmp.path();
        let walk = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/walk_0827");
        let f = dir.join("r.toml");
        std::fs::write(
            &f,
            format!(
                "name = \"r\"\nduration_s = 1.0\n[imu]\ngrade = \"mems\"\nrate_hz = 166.6667\n\
                 [replay]\nimu_csv = \"{}\"\ngnss_file = \"{}\"\n[gnss]\nmode = \"replay\"\n",
                walk.join("imu_1730_sf_navbox.csv").display(),
                walk.join("gnss_1730_sf.pos").display()
            ),
        )
        .unwrap();
        let sc = load(f.to_str().unwrap(), &[]).unwrap();
        assert_eq!(
            sc.trajectory.kind,
            navbox_trajectory::TrajectoryKind::Static
        );
        let g = dir.join("s.toml");
        std::fs::write(&g, "name = \"s\"\nduration_s = 1.0\n").unwrap();
        let e = load(g.to_str().unwrap(), &[]).unwrap_err();
        assert!(e.to_string().contains("trajectory"), "{e}");
    }

    /// The nested numbers of a scenario file (not an override) are refused by path too.
    #[test]
    fn a_non_finite_number_nested_in_a_file_is_refused_by_its_path() {
        let tmp = tempfile::Builder::new()
            .prefix("navbox-nested-nan-")
            .tempdir()
            .unwrap();
        let dir = tmp.path();
        let f = dir.join("n.toml");
        std::fs::write(
            &f,
            "name = \"n\"\nduration_s = 1.0\n[trajectory]\nkind = \"static\"\n[imu]\n\
             grade = \"tactical\"\n[gnss.signals]\nelevation_mask_deg = 10.0\n\
             [[gnss.jammers]]\njs_profile_db = [[0.0, 10.0]]\n\
             on_off = { period_s = 1.0, on_s = 0.5, end_s = inf }\n",
        )
        .unwrap();
        let e = load(f.to_str().unwrap(), &[]).unwrap_err();
        assert_eq!(e.key, "gnss.jammers[0].on_off.end_s", "{e}");
        assert!(e.to_string().contains("finite"), "{e}");
    }

    /// A bad value in each section is refused with the key path as the user writes it.
    #[test]
    fn a_bad_value_of_each_section_names_its_real_path() {
        for (set, key) in [
            ("duration_s=-5", "duration_s"),
            ("start.gps_tow_s=-1", "start.gps_tow_s"),
            ("trajectory.lat_deg=100", "trajectory.lat_deg"),
            ("imu.rate_hz=0", "imu.rate_hz"),
            (
                "imu.gyro_bias_sigma_radps=-1e-6",
                "imu.gyro_bias_sigma_radps",
            ),
            ("imu.accel_m=[[0,1,0],[0,0,0],[0,0,0]]", "imu.accel_m"),
            ("replay.imu_csv=\"/nonexistent/imu.csv\"", "replay.imu_csv"),
            ("gnss.output_delay_s=2", "gnss.output_delay_s"),
            ("gnss.signals.channels=0", "gnss.signals.channels"),
            (
                "gnss.signals.clock.h_minus2=-1e-20",
                "gnss.signals.clock.h_minus2",
            ),
            ("gnss.signals.clock.h0=nan", "gnss.signals.clock.h0"),
            (
                "gnss.signals.clock.g_sensitivity_per_g=[0.0, inf, 0.0]",
                "gnss.signals.clock.g_sensitivity_per_g[1]",
            ),
            (
                "gnss.signals.clock.oscillator=\"custom\"",
                "gnss.signals.clock.h0",
            ),
            // Above the IMU rate (any rate up to it is served: the grids are set by time).
            ("nav.aiding_rate_hz=3000", "nav.aiding_rate_hz"),
            ("nav.aiding_delay_s=0", "nav.aiding_delay_s"),
            ("nav.integration.history_s=9", "nav.integration.history_s"),
            (
                "nav.integration.lever_arm_body_m=[0, 1e3, 0]",
                "nav.integration.lever_arm_body_m",
            ),
            (
                "nav.integration.ekf.nis_threshold=-1",
                "nav.integration.ekf.nis_threshold",
            ),
            (
                "nav.integration.ekf.gyro_noise_sigma_radps=-1e-7",
                "nav.integration.ekf.gyro_noise_sigma_radps",
            ),
            (
                "nav.integration.ekf.accel_bias_walk_mps2_per_sqrt_s=nan",
                "nav.integration.ekf.accel_bias_walk_mps2_per_sqrt_s",
            ),
            (
                "nav.integration.ekf.covariance_every_n=0",
                "nav.integration.ekf.covariance_every_n",
            ),
            // A wrong type is named by the deserialiser, with the same path.
            (
                "nav.integration.ekf.covariance_every_n=-3",
                "nav.integration.ekf.covariance_every_n",
            ),
            (
                "nav.integration.initial_sigmas.accel_bias_mps2=-1",
                "nav.integration.initial_sigmas.accel_bias_mps2",
            ),
            (
                "nav.integration.initial_sigmas.attitude_ned_rad=[0.1, nan, 0.1]",
                "nav.integration.initial_sigmas.attitude_ned_rad[1]",
            ),
            (
                "nav.strapdown.coning_correction=3",
                "nav.strapdown.coning_correction",
            ),
            (
                "nav.initial_error.att_ned_arcmin=[nan, 0, 0]",
                "nav.initial_error.att_ned_arcmin[0]",
            ),
            ("run.peer_timeout_s=0", "run.peer_timeout_s"),
        ] {
            let e = load("paper-table2", &[set.into()]).unwrap_err();
            assert_eq!(e.key, key, "--set {set}: {e}");
            assert!(e.to_string().contains(key), "{e}");
        }
    }

    /// The oscillator is the scenario's choice: the paper's scenarios run the paper's, the
    /// others a TCXO; the removed Wiener-oscillator keys say what replaced them, by path.
    #[test]
    fn the_oscillator_is_chosen_and_the_old_keys_say_what_replaced_them() {
        use gnss_receiver::sim::OscillatorKind;
        for (name, kind) in [
            ("default", OscillatorKind::Paper),
            ("paper-hd", OscillatorKind::Paper),
            ("paper-table2", OscillatorKind::Paper),
            ("aircraft", OscillatorKind::Tcxo),
            ("static", OscillatorKind::Tcxo),
        ] {
            let sc = load(name, &[]).unwrap();
            assert_eq!(sc.gnss.signals.clock.oscillator, kind, "{name}");
        }
        let sc = load(
            "static",
            &[
                "gnss.signals.clock.oscillator=\"ocxo\"".into(),
                "gnss.signals.clock.h0=1e-24".into(),
            ],
        )
        .unwrap();
        assert_eq!(sc.gnss.signals.clock.h0, Some(1e-24));
        for key in ["oscillator_psd_rad2ps3", "ref_carrier_hz"] {
            let e = load("paper-hd", &[format!("gnss.signals.clock.{key}=11.0")]).unwrap_err();
            assert_eq!(e.key, format!("gnss.signals.clock.{key}"), "{e}");
            assert!(
                e.problem.contains("h_minus2 = S / ((2 pi f)^2 2 pi^2)"),
                "{e}"
            );
        }
    }

    /// The keys that were removed from the filter's section say so by their path.
    #[test]
    fn the_filter_rate_and_mechanization_are_not_set_in_the_ekf_section() {
        for set in [
            "nav.integration.ekf.imu_rate_hz=100",
            "nav.integration.ekf.strapdown.coning_correction=false",
        ] {
            let e = load("paper-table2", &[set.into()]).unwrap_err();
            assert!(e.key.starts_with("nav.integration.ekf."), "{e}");
            assert!(e.problem.contains("unknown field"), "{e}");
        }
        // nav.strapdown is the one place, and the nav computer gets exactly it.
        let sc = load(
            "paper-table2",
            &["nav.strapdown.sculling_correction=false".into()],
        )
        .unwrap();
        assert!(!sc.resolve_nav().unwrap().strapdown.sculling_correction);
    }

    /// The filter's rate is imu.rate_hz, and its noise follows it at constant random walk.
    #[test]
    fn the_filter_runs_at_the_imu_rate() {
        let a = load("paper-table2", &[]).unwrap().resolve_nav().unwrap();
        let sc = load("paper-table2", &["imu.rate_hz=200".into()]).unwrap();
        let b = sc.resolve_nav().unwrap();
        assert_eq!((a.imu_rate_hz, b.imu_rate_hz), (1000.0, 200.0));
        let rel = |x: f64, y: f64| (x / y - 1.0).abs();
        assert!(
            rel(
                a.integration.ekf.gyro_noise_psd_rad2ps,
                b.integration.ekf.gyro_noise_psd_rad2ps
            ) < 1e-12
        );
        // An explicit per-sample sigma is per sample at imu.rate_hz.
        let c = load(
            "paper-table2",
            &[
                "imu.rate_hz=200".into(),
                "nav.integration.ekf.accel_noise_sigma_mps2=1e-4".into(),
            ],
        )
        .unwrap()
        .resolve_nav()
        .unwrap();
        assert_eq!(c.integration.ekf.accel_noise_psd_m2ps3, 1e-8 / 200.0);
        // The launcher hands the nav computer this resolved configuration.
        let sys = crate::system::SystemConfig::from_scenario(&sc, "test", Path::new(".")).unwrap();
        assert_eq!(sys.nav.nav, b);
    }

    /// `imu.grade = "mems"` gives a filter tuned for MEMS: more process noise, faster walks,
    /// larger initial sensor sigmas than tactical, each exactly the simulated MEMS IMU's.
    #[test]
    fn mems_grade_tunes_the_filter_for_mems() {
        let tac = load("paper-table2", &[]).unwrap();
        let mems = load("paper-table2", &["imu.grade=mems".into()]).unwrap();
        let t = tac.resolve_nav().unwrap().integration;
        let m = mems.resolve_nav().unwrap().integration;
        for (name, tv, mv) in [
            (
                "gyro noise",
                t.ekf.gyro_noise_psd_rad2ps,
                m.ekf.gyro_noise_psd_rad2ps,
            ),
            (
                "accel noise",
                t.ekf.accel_noise_psd_m2ps3,
                m.ekf.accel_noise_psd_m2ps3,
            ),
            (
                "gyro bias walk",
                t.ekf.gyro_bias_walk_radps_per_sqrt_s,
                m.ekf.gyro_bias_walk_radps_per_sqrt_s,
            ),
            (
                "accel bias walk",
                t.ekf.accel_bias_walk_mps2_per_sqrt_s,
                m.ekf.accel_bias_walk_mps2_per_sqrt_s,
            ),
            (
                "gyro scale walk",
                t.ekf.gyro_scale_walk_per_sqrt_s,
                m.ekf.gyro_scale_walk_per_sqrt_s,
            ),
            (
                "gyro bias",
                t.initial_sigmas.gyro_bias_radps,
                m.initial_sigmas.gyro_bias_radps,
            ),
            (
                "accel bias",
                t.initial_sigmas.accel_bias_mps2,
                m.initial_sigmas.accel_bias_mps2,
            ),
            (
                "gyro scale",
                t.initial_sigmas.gyro_scale,
                m.initial_sigmas.gyro_scale,
            ),
            (
                "accel scale",
                t.initial_sigmas.accel_scale,
                m.initial_sigmas.accel_scale,
            ),
        ] {
            assert!(mv > 5.0 * tv, "{name}: mems {mv:e} vs tactical {tv:e}");
        }
        // The simulated MEMS IMU (what the front-end draws from) and the filter's model of it.
        let p = mems.imu.params().unwrap().stats;
        assert_eq!(
            m.ekf.gyro_noise_psd_rad2ps,
            p.gyro.noise_sigma.powi(2) / p.rate_hz
        );
        assert_eq!(
            m.ekf.accel_noise_psd_m2ps3,
            p.accel.noise_sigma.powi(2) / p.rate_hz
        );
        assert_eq!(
            m.ekf.gyro_bias_walk_radps_per_sqrt_s,
            p.gyro.bias_walk_per_sqrt_s
        );
        assert_eq!(
            m.ekf.gyro_scale_walk_per_sqrt_s,
            p.gyro.scale_walk_per_sqrt_s
        );
        assert_eq!(
            m.ekf.gyro_misalign_walk_rad_per_sqrt_s,
            p.gyro.misalign_walk_rad_per_sqrt_s
        );
        assert_eq!(
            m.ekf.accel_bias_walk_mps2_per_sqrt_s,
            p.accel.bias_walk_per_sqrt_s
        );
        assert_eq!(
            m.ekf.accel_scale_walk_per_sqrt_s,
            p.accel.scale_walk_per_sqrt_s
        );
        assert_eq!(
            m.ekf.accel_misalign_walk_rad_per_sqrt_s,
            p.accel.misalign_walk_rad_per_sqrt_s
        );
        assert_eq!(m.initial_sigmas.gyro_bias_radps, p.gyro.bias_sigma);
        assert_eq!(m.initial_sigmas.gyro_scale, p.gyro.scale_sigma);
        assert_eq!(
            m.initial_sigmas.gyro_misalign_rad,
            p.gyro.misalign_sigma_rad
        );
        assert_eq!(m.initial_sigmas.accel_bias_mps2, p.accel.bias_sigma);
        assert_eq!(m.initial_sigmas.accel_scale, p.accel.scale_sigma);
        assert_eq!(
            m.initial_sigmas.accel_misalign_rad,
            p.accel.misalign_sigma_rad
        );
        // What is not a property of the IMU does not change with the grade.
        assert_eq!(m.ekf.nis_threshold, t.ekf.nis_threshold);
        assert_eq!(m.ekf.covariance_every_n, t.ekf.covariance_every_n);
        assert_eq!(m.initial_sigmas.vel_mps, t.initial_sigmas.vel_mps);
        assert_eq!(
            m.initial_sigmas.attitude_ned_rad,
            t.initial_sigmas.attitude_ned_rad
        );
        // An imu.* override is part of the declared IMU, so the filter follows it too; a
        // nav.integration.* override wins over both.
        let o = load(
            "paper-table2",
            &[
                "imu.grade=mems".into(),
                "imu.gyro_bias_sigma_radps=1e-5".into(),
                "nav.integration.initial_sigmas.accel_scale=5e-3".into(),
            ],
        )
        .unwrap()
        .resolve_nav()
        .unwrap()
        .integration;
        assert_eq!(o.initial_sigmas.gyro_bias_radps, 1e-5);
        assert_eq!(o.initial_sigmas.accel_scale, 5e-3);
    }

    /// `custom` has no defaults: a missing statistic is named; given all, simulator and filter
    /// both take them.
    #[test]
    fn custom_grade_needs_every_statistic_and_tunes_the_filter() {
        let e = load("paper-table2", &["imu.grade=custom".into()]).unwrap_err();
        assert_eq!(e.key, "imu.gyro_bias_sigma_radps", "{e}");
        let mut set = vec!["imu.grade=custom".to_string()];
        for (k, v) in [
            ("gyro_bias_sigma_radps", 1e-6),
            ("gyro_scale_sigma", 2e-4),
            ("gyro_misalign_sigma_rad", 3e-4),
            ("gyro_noise_sigma_radps", 4e-6),
            ("gyro_bias_walk_radps_per_sqrt_s", 5e-9),
            ("gyro_scale_walk_per_sqrt_s", 6e-7),
            ("gyro_misalign_walk_rad_per_sqrt_s", 7e-8),
            ("accel_bias_sigma_mps2", 8e-3),
            ("accel_scale_sigma", 9e-4),
            ("accel_misalign_sigma_rad", 1e-3),
            ("accel_noise_sigma_mps2", 1.1e-4),
            ("accel_bias_walk_mps2_per_sqrt_s", 1.2e-6),
            ("accel_scale_walk_per_sqrt_s", 1.3e-7),
        ] {
            set.push(format!("imu.{k}={v:e}"));
        }
        let e = load("paper-table2", &set).unwrap_err();
        assert_eq!(e.key, "imu.accel_misalign_walk_rad_per_sqrt_s", "{e}");
        set.push("imu.accel_misalign_walk_rad_per_sqrt_s=1.4e-8".into());
        let sc = load("paper-table2", &set).unwrap();
        let n = sc.resolve_nav().unwrap().integration;
        assert_eq!(n.initial_sigmas.accel_bias_mps2, 8e-3);
        assert_eq!(n.ekf.accel_misalign_walk_rad_per_sqrt_s, 1.4e-8);
        assert_eq!(n.ekf.gyro_noise_psd_rad2ps, 4e-6f64.powi(2) / 1000.0);
    }

    /// The GNSS epochs must be IMU sample times and the history must reach back to the
    /// snapshot before each PVT; the covariance grid itself need not align with the GNSS.
    #[test]
    fn fusion_timing_is_checked_against_the_imu_and_gnss_rates() {
        let set = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        // 4 Hz GNSS on a 100 ms covariance grid (100 Hz, every 10 samples): accepted.
        assert!(load("paper-table2", &set(&["imu.rate_hz=100", "gnss.rate_hz=4"])).is_ok());
        // 8 Hz (125 ms) between the 10 ms IMU samples: refused, naming both rates.
        let e = load("paper-table2", &set(&["imu.rate_hz=100", "gnss.rate_hz=8"])).unwrap_err();
        assert_eq!(e.key, "gnss.rate_hz", "{e}");
        assert!(e.problem.contains("imu.rate_hz"), "{e}");
        // ... unless PVTs are fused at arrival anyway.
        assert!(
            load(
                "paper-table2",
                &set(&[
                    "imu.rate_hz=100",
                    "gnss.rate_hz=8",
                    "nav.integration.delay_compensation=false"
                ])
            )
            .is_ok()
        );
        // A history shorter than the output delay plus one covariance period.
        let e = load(
            "paper-table2",
            &set(&["nav.integration.ekf.covariance_every_n=500"]),
        )
        .unwrap_err();
        assert_eq!(e.key, "nav.integration.history_s", "{e}");
        for k in [
            "gnss.output_delay_s",
            "nav.integration.ekf.covariance_every_n",
            "imu.rate_hz",
        ] {
            assert!(e.problem.contains(k), "{e}");
        }
    }

    /// An IMU recording at another rate than imu.rate_hz runs (a warning in the summary,
    /// with the measured rate); one whose median interval is itself an IMU outage is
    /// refused, naming the file.
    #[test]
    fn a_replay_file_at_another_rate_runs_and_one_that_cannot_be_integrated_is_refused() {
        let tmp = tempfile::Builder::new()
            .prefix("navbox-scenario-")
            .tempdir()
            .unwrap();
        let dir = tmp.path();
        let write = |name: &str, dt_s: f64| {
            let csv = dir.join(name);
            let mut text = String::from(
                "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2\n",
            );
            for k in 0..=200 {
                text.push_str(&format!("{:.3},0,0,0,0,0,-9.81\n", k as f64 * dt_s));
            }
            std::fs::write(&csv, text).unwrap();
            format!("replay.imu_csv=\"{}\"", csv.display())
        };
        let file = write("imu-100hz.csv", 0.01);
        let sc = load("static", std::slice::from_ref(&file)).unwrap();
        assert_eq!(sc.resolve_nav().unwrap().imu_rate_hz, 1000.0);
        let sc = load("static", &[file, "imu.rate_hz=100".into()]).unwrap();
        assert_eq!(sc.resolve_nav().unwrap().imu_rate_hz, 100.0);
        let slow = write("imu-1hz.csv", 1.0);
        let e = load("static", &[slow, "duration_s=100".into()]).unwrap_err();
        assert_eq!(e.key, "replay.imu_csv", "{e}");
        assert!(
            e.problem.contains("imu-1hz.csv") && e.problem.contains("0.5 s"),
            "{e}"
        );
    }

    /// The scenario reference (docs/scenarios.md) parses as a scenario, every key commented in it
    /// (`# key = value`) is a real key with a valid value, and every key of every resolved
    /// built-in scenario is in it: the documentation and the code cannot drift.
    #[test]
    fn the_scenario_reference_parses_and_documents_every_key() {
        let readme = include_str!("../../../docs/scenarios.md");
        let start = readme
            .find("```toml\n# The scenario reference")
            .expect("docs/scenarios.md has the scenario reference");
        let block = &readme[start + 8..];
        let block = &block[..block.find("```").expect("closed block")];
        let table = parse_toml("docs/scenarios.md", block).expect("the reference is TOML");
        let mut documented = std::collections::BTreeSet::new();
        fn keys(v: &toml::Value, key: &str, out: &mut std::collections::BTreeSet<String>) {
            if let toml::Value::Table(t) = v {
                for (k, x) in t {
                    let key = if key.is_empty() {
                        k.clone()
                    } else {
                        format!("{key}.{k}")
                    };
                    keys(x, &key, out);
                }
            } else {
                out.insert(key.to_string());
            }
        }
        keys(&toml::Value::Table(table.clone()), "", &mut documented);
        let sc: Scenario = from_table("docs/scenarios.md", table).unwrap_or_else(|e| panic!("{e}"));
        sc.validate()
            .unwrap_or_else(|e| panic!("docs/scenarios.md reference: {e}"));
        // Commented keys, in the context of the table header above them.
        let mut section = String::new();
        let mut wrong = Vec::new();
        for line in block.lines() {
            let l = line.trim();
            if let Some(h) = l.strip_prefix('[') {
                section = h.split(']').next().unwrap_or("").to_string();
                continue;
            }
            let Some(c) = l.strip_prefix("# ") else {
                continue;
            };
            let Some((k, v)) = c.split_once(" = ") else {
                continue;
            };
            if !k
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
            {
                continue;
            }
            let v = v.split("  #").next().unwrap_or(v).trim();
            let key = if section.is_empty() {
                k.to_string()
            } else {
                format!("{section}.{k}")
            };
            let mut t = parse_toml("docs/scenarios.md", block).unwrap();
            apply_overrides(&mut t, &[format!("{key}={v}")]).unwrap();
            // Keys of another trajectory kind are checked with that kind (the first that
            // takes them).
            let mut result =
                from_table::<Scenario>("docs/scenarios.md", t.clone()).and_then(|sc| sc.validate());
            if section == "trajectory" {
                for kind in ["aircraft", "car"] {
                    if result.is_ok() {
                        break;
                    }
                    let mut tk = t.clone();
                    apply_overrides(&mut tk, &[format!("trajectory.kind=\"{kind}\"")]).unwrap();
                    result = from_table::<Scenario>("docs/scenarios.md", tk)
                        .and_then(|sc| sc.validate());
                }
            }
            if let Err(e) = result {
                // A file that does not exist here is fine; an unknown key is not.
                if e.problem.contains("unknown field") || !e.key.starts_with("replay.") {
                    wrong.push(format!("{key} = {v}: {e}"));
                }
            }
            documented.insert(key);
        }
        assert!(
            wrong.is_empty(),
            "docs/scenarios.md reference: {}",
            wrong.join("\n")
        );
        let mut missing = std::collections::BTreeSet::new();
        for (name, _) in BUILTIN {
            let sc = load(name, &[]).unwrap();
            let t = parse_toml("resolved", &toml::to_string(&sc).unwrap()).unwrap();
            let mut ks = std::collections::BTreeSet::new();
            keys(&toml::Value::Table(t), "", &mut ks);
            missing.extend(ks.difference(&documented).cloned());
        }
        assert!(
            missing.is_empty(),
            "keys docs/scenarios.md does not document: {missing:?}"
        );
    }

    #[test]
    fn resolved_scenario_round_trips_through_toml() {
        let sc = load("aircraft", &[]).unwrap();
        let text = toml::to_string(&sc).unwrap();
        let back: Scenario =
            from_table("resolved", parse_toml("resolved", &text).unwrap()).unwrap();
        assert_eq!(back, sc);
    }
}
