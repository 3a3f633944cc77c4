//! Scenarios: typed, validated TOML, built in or from a file, with `--set key=value`
//! overrides. Each section's type belongs to the service that uses it; this module composes
//! them and validates the whole once, at start.

use gnss_receiver::GnssConfig;
use imu_frontend::imu_model::ImuModelConfig;
use nav_computer::engine::NavConfig;
use navbox_common::config::{ConfigError, apply_overrides, from_table, parse_toml};
use navbox_common::time::Mode;
use navbox_trajectory::TrajectoryConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Scenario time 0 in GPS time. Each key defaults on its own, so `--set start.gps_tow_s=100`
/// keeps the default week.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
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
    /// GNSS PVTs from this CSV file, with `gnss.mode = "replay"` (format:
    /// `gnss_receiver::replay`). Relative paths are relative to the scenario file.
    pub gnss_csv: Option<PathBuf>,
}

/// `[run]`: process supervision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// Wall time a process waits on a silent peer before checking it, s.
    #[serde(default = "default_peer_timeout")]
    pub peer_timeout_s: f64,
}

fn default_peer_timeout() -> f64 {
    5.0
}

impl Default for RunSection {
    fn default() -> Self {
        RunSection {
            peer_timeout_s: default_peer_timeout(),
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
    ("gnss-jump", include_str!("../scenarios/gnss-jump.toml")),
    ("gnss-ramp", include_str!("../scenarios/gnss-ramp.toml")),
    (
        "gnss-jamming",
        include_str!("../scenarios/gnss-jamming.toml"),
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
    let mut sc: Scenario = from_table(&source, table)?;
    if let Some(base) = base {
        for p in [sc.replay.imu_csv.as_mut(), sc.replay.gnss_csv.as_mut()]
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

impl Scenario {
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
        self.trajectory.validate()?;
        self.imu.validate()?;
        self.gnss.validate()?;
        self.nav.validate(self.imu.rate_hz)?;
        match (self.gnss.mode, &self.replay.gnss_csv) {
            (gnss_receiver::GnssMode::Replay, None) => {
                return err(
                    "replay.gnss_csv",
                    "gnss.mode = \"replay\" needs a PVT file".into(),
                );
            }
            (gnss_receiver::GnssMode::Replay, Some(p)) => {
                gnss_receiver::replay::read_gnss_replay(
                    p,
                    self.start.gps_week,
                    self.start.gps_tow_s,
                )
                .map_err(|e| ConfigError::key("replay.gnss_csv", e.to_string()))?;
            }
            (_, Some(_)) => {
                return err(
                    "replay.gnss_csv",
                    "set gnss.mode = \"replay\" to use a PVT file".into(),
                );
            }
            _ => {}
        }
        if let Some(p) = &self.replay.imu_csv {
            // Parsed once here so a bad file is refused before any process starts.
            let data = imu_frontend::replay::read_replay(p)
                .map_err(|e| ConfigError::key("replay.imu_csv", e.to_string()))?;
            if data.samples.is_empty() {
                return err(
                    "replay.imu_csv",
                    format!("{}: holds no IMU sample", p.display()),
                );
            }
            let file_rate_hz = 1.0 / data.nominal_dt_s;
            if ((file_rate_hz - self.imu.rate_hz) / self.imu.rate_hz).abs() > 0.01 {
                return err(
                    "imu.rate_hz",
                    format!(
                        "is {} Hz but {} is sampled at {:.6} Hz (median spacing {} s): \
                         set --set imu.rate_hz={}",
                        self.imu.rate_hz,
                        p.display(),
                        file_rate_hz,
                        data.nominal_dt_s,
                        file_rate_hz.round()
                    ),
                );
            }
        }
        Ok(())
    }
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
    fn float_leaves(v: &toml::Value, key: &str, bad: f64, out: &mut Vec<(String, String)>) {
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
            toml::Value::Float(_) => {
                out.push((key.to_string(), toml::Value::Float(bad).to_string()))
            }
            toml::Value::Array(a) => {
                // Replace the first float found anywhere inside the array.
                fn poison(v: &mut toml::Value, bad: f64) -> bool {
                    match v {
                        toml::Value::Float(x) => {
                            *x = bad;
                            true
                        }
                        toml::Value::Array(a) => a.iter_mut().any(|x| poison(x, bad)),
                        toml::Value::Table(t) => t.iter_mut().any(|(_, x)| poison(x, bad)),
                        _ => false,
                    }
                }
                let mut arr = toml::Value::Array(a.clone());
                if poison(&mut arr, bad) {
                    out.push((key.to_string(), arr.to_string()));
                }
            }
            _ => {}
        }
    }

    /// NaN and infinity are refused for every numeric setting of every built-in scenario,
    /// and the error names the key (no check of the form `!(x < 0)` that NaN slips through).
    #[test]
    fn nan_and_infinity_are_refused_for_every_numeric_key() {
        let mut checked = 0;
        let mut wrong: Vec<String> = Vec::new();
        for (name, _) in BUILTIN {
            let sc = load(name, &[]).unwrap();
            let table =
                toml::Value::Table(parse_toml("resolved", &toml::to_string(&sc).unwrap()).unwrap());
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let mut leaves = Vec::new();
                float_leaves(&table, "", bad, &mut leaves);
                for (key, value) in leaves {
                    let r = load(name, &[format!("{key}={value}")]);
                    let e = r
                        .err()
                        .unwrap_or_else(|| panic!("{name}: {key} = {value} was accepted"));
                    assert!(
                        e.key.starts_with(&key) || key.starts_with(&e.key),
                        "{name}: {key} = {value}: the error names {}: {e}",
                        e.key
                    );
                    checked += 1;
                }
            }
        }
        wrong.sort();
        wrong.dedup();
        assert!(wrong.is_empty(), "{}", wrong.join("\n"));
        assert!(checked > 300, "{checked} keys checked");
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
