//! GNSS replay: recorded PVTs from the files users have, as the receiver's output
//! (`gnss.mode = "replay"`), and the same files read as a reference trajectory for
//! evaluation.
//!
//! # Formats
//! - **CSV** ([`csv_format`]): navbox's own columns, ECEF or geodetic, with an optional
//!   `quality` column; also the `gnss_pvt.csv` written by `navbox export`.
//! - **RTKLIB `.pos`** ([`rtklib_pos`]): `rnx2rtkp` / `rtkpost` / `rtkrcv` solutions, llh
//!   (degrees or d m s) or xyz, time as GPST week/tow or calendar (GPST, UTC or JST), with
//!   the Q flag, the sigmas and (when written) velocities.
//! - **NMEA 0183** ([`nmea_log`]): GGA (position, fix quality, satellites, HDOP), RMC and
//!   VTG (speed and course), GST (sigmas), ZDA (date), GSA (PDOP); any talker.
//!
//! # Detection ([`detect_format`])
//! On the first line that is neither blank nor a `#` comment (after a UTF-8 byte-order mark,
//! which is skipped in every format): `$` starts NMEA, `%` starts an RTKLIB header, a line
//! with a comma is a CSV header, and a line of whitespace-separated numbers is a
//! header-less `.pos`. Anything else is refused, naming the line. A declared format
//! (`replay.gnss_format`) is checked against the detected one.
//!
//! # Time
//! Rows carry scenario time (CSV `t_s`) or absolute time (`.pos`, NMEA), which is turned
//! into scenario time with the scenario's start epoch (`start.gps_week`,
//! `start.gps_tow_s`): UTC (NMEA, `.pos` in UTC) through the GPS-UTC leap seconds of the
//! date, JST as UTC + 9 h. A row before the start refuses the file with the start it would
//! need.
//!
//! # Policy (the IMU replay's, `imu_frontend::replay`, where the two can agree)
//! - **Refuse the file**, naming file, line and field: a malformed row (not a number, wrong
//!   column count, unknown header or sentence layout), a NaN or infinite value, a value
//!   outside its physical range (latitude beyond +-90 deg, longitude beyond +-180 deg, a
//!   height outside [-2 km, 100 km], a speed above 10 km/s, a sigma that is not in
//!   (0, 10 km] for positions or (0, 1 km/s] for velocities, so 0 and 1e30 are refused), an
//!   unknown quality, a row before the scenario start. A GNSS file has few rows and each is
//!   a fix the filter trusts, so a corrupt value stops the run instead of being skipped
//!   (the IMU replay skips non-finite samples among thousands).
//! - **Reject the row, count it, keep going**: a time equal to the last accepted one
//!   (duplicate) or before it (backwards), as the IMU replay does; an NMEA sentence whose
//!   checksum does not match (line noise; the receiver itself would drop it).
//! - **Count**: gaps (an interval above 1.5 times the median), epochs the file marks as no
//!   fix (NMEA quality 0 / status V: replayed as no-fix PVTs), ignored NMEA sentences.
//!
//! # Weighting ([`Quality`])
//! A quality (RTKLIB Q, GGA fix quality, the CSV `quality` column) floors the sigmas: each
//! axis's sigma is raised to at least the quality's floor, keeping the correlations. Files
//! without sigmas (NMEA without GST) get the quality's typical sigma (horizontal: UERE x
//! HDOP; vertical 1.7 times it); a file with sigmas and no quality (navbox's CSV without the
//! column) is used as written. Velocities a file does not carry (a `.pos` without them, the
//! vertical of NMEA) are differenced from the neighbouring positions, with their sigmas.

pub mod csv_format;
pub mod nmea_log;
pub mod rinex_replay;
pub mod rtklib_pos;
pub mod velocity_delay;

use crate::gnss::time::GpsTime;
use nalgebra::{Matrix3, Vector3};
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
use navbox_protocol::{GnssPvt, fix_type, pvt_flags};
use serde::{Deserialize, Serialize};
use std::path::Path;

pub use csv_format::{ECEF_COLUMNS, GEODETIC_COLUMNS};

/// An interval longer than this many median intervals is a gap.
pub const GAP_FACTOR: f64 = 1.5;
/// At most this many rejected rows are kept in [`GnssLog::rejected_rows`].
pub const MAX_REJECTED_ROWS_KEPT: usize = 1000;
/// Plausible ellipsoidal heights, m.
pub const HEIGHT_RANGE_M: (f64, f64) = (-2_000.0, 100_000.0);
/// Largest plausible speed, m/s.
pub const MAX_SPEED_MPS: f64 = 10_000.0;
/// Largest plausible position sigma, m.
pub const MAX_POS_SIGMA_M: f64 = 10_000.0;
/// Largest plausible velocity sigma, m/s.
pub const MAX_VEL_SIGMA_MPS: f64 = 1_000.0;
/// Sigma of a velocity component nothing is known about (an isolated fix), m/s.
pub const UNKNOWN_VEL_SIGMA_MPS: f64 = 100.0;

/// A replay file's format.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GnssFileFormat {
    /// Detected from the content ([`detect_format`]).
    #[default]
    Auto,
    Csv,
    RtklibPos,
    Nmea,
}

impl GnssFileFormat {
    pub fn as_str(self) -> &'static str {
        match self {
            GnssFileFormat::Auto => "auto",
            GnssFileFormat::Csv => "csv",
            GnssFileFormat::RtklibPos => "rtklib-pos",
            GnssFileFormat::Nmea => "nmea",
        }
    }
}

/// Solution quality as files report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Quality {
    /// RTK, integer ambiguities fixed (RTKLIB Q 1, GGA 4).
    Fix,
    /// RTK float (Q 2, GGA 5).
    Float,
    /// SBAS-corrected (Q 3, GGA 9 on some receivers).
    Sbas,
    /// Differential code (Q 4, GGA 2).
    Dgps,
    /// Single point (Q 5, GGA 1, 3 and 8).
    Single,
    /// Precise point positioning (Q 6).
    Ppp,
    /// Dead reckoning / estimated (GGA 6).
    DeadReckoning,
}

impl Quality {
    /// RTKLIB's Q flag 1..=6.
    pub fn from_rtklib_q(q: i64) -> Option<Self> {
        Some(match q {
            1 => Quality::Fix,
            2 => Quality::Float,
            3 => Quality::Sbas,
            4 => Quality::Dgps,
            5 => Quality::Single,
            6 => Quality::Ppp,
            _ => return None,
        })
    }

    /// A CSV `quality` value: a name (`fix`, `float`, `sbas`, `dgps`, `single`, `ppp`,
    /// `dr`; case-insensitive) or an RTKLIB Q number.
    pub fn from_name(s: &str) -> Option<Self> {
        if let Ok(q) = s.parse::<i64>() {
            return Self::from_rtklib_q(q);
        }
        Some(match s.to_ascii_lowercase().as_str() {
            "fix" | "fixed" => Quality::Fix,
            "float" => Quality::Float,
            "sbas" => Quality::Sbas,
            "dgps" => Quality::Dgps,
            "single" => Quality::Single,
            "ppp" => Quality::Ppp,
            "dr" | "dead-reckoning" => Quality::DeadReckoning,
            _ => return None,
        })
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Quality::Fix => "fix",
            Quality::Float => "float",
            Quality::Sbas => "sbas",
            Quality::Dgps => "dgps",
            Quality::Single => "single",
            Quality::Ppp => "ppp",
            Quality::DeadReckoning => "dr",
        }
    }

    /// Floor on each position sigma, m: about the accuracy such a solution really has,
    /// whatever its formal sigma says (an RTK filter's 5 mm does not include antenna,
    /// multipath and base-coordinate errors).
    pub fn pos_sigma_floor_m(self) -> f64 {
        match self {
            Quality::Fix => 0.02,
            Quality::Float => 0.10,
            Quality::Ppp => 0.05,
            Quality::Sbas | Quality::Dgps => 0.30,
            Quality::Single => 0.50,
            Quality::DeadReckoning => 5.0,
        }
    }

    /// Floor on each velocity sigma, m/s.
    pub fn vel_sigma_floor_mps(self) -> f64 {
        match self {
            Quality::Fix | Quality::Ppp => 0.02,
            Quality::Float | Quality::Sbas | Quality::Dgps | Quality::Single => 0.05,
            Quality::DeadReckoning => 0.5,
        }
    }

    /// User equivalent range error for a file without sigmas (horizontal sigma = UERE x
    /// HDOP), m.
    pub fn uere_m(self) -> f64 {
        match self {
            Quality::Fix => 0.02,
            Quality::Float => 0.20,
            Quality::Ppp => 0.10,
            Quality::Sbas | Quality::Dgps => 0.50,
            Quality::Single => 1.50,
            Quality::DeadReckoning => 10.0,
        }
    }

    /// Horizontal velocity sigma for a file without one (NMEA speed and course), m/s.
    pub fn vel_sigma_default_mps(self) -> f64 {
        match self {
            Quality::Fix | Quality::Ppp => 0.05,
            Quality::Float | Quality::Sbas | Quality::Dgps | Quality::Single => 0.10,
            Quality::DeadReckoning => 1.0,
        }
    }
}

/// Ratio of the vertical to the horizontal sigma for files without sigmas (a typical
/// VDOP / HDOP).
pub const VERTICAL_TO_HORIZONTAL_SIGMA: f64 = 1.7;

/// Errors of the GNSS replay and reference readers. Messages start with `file:line:`.
#[derive(Debug, thiserror::Error)]
pub enum GnssReplayError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}:{line}: {problem}")]
    Bad {
        file: String,
        line: u64,
        problem: String,
    },
    /// The format cannot be detected, or is not the declared one.
    #[error("{file}: {problem}")]
    Format { file: String, problem: String },
}

/// A time as a file gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum FileTime {
    /// Scenario time, s (navbox's CSV).
    Scenario(f64),
    /// GPS time.
    Gps(GpsTime),
}

/// The frame a covariance was given in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Frame {
    Ecef,
    /// Local north/east/down at the fix.
    Ned,
}

/// A covariance as given, m^2 or (m/s)^2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Cov {
    pub m: Matrix3<f64>,
    pub frame: Frame,
}

impl Cov {
    pub fn diag(s: [f64; 3], frame: Frame) -> Self {
        Cov {
            m: Matrix3::from_diagonal(&Vector3::new(s[0] * s[0], s[1] * s[1], s[2] * s[2])),
            frame,
        }
    }

    /// Each axis's sigma raised to at least `floor`, correlations kept.
    fn floored(self, floor: f64) -> Self {
        let s: Vec<f64> = (0..3).map(|i| self.m[(i, i)].max(0.0).sqrt()).collect();
        let mut m = self.m;
        for i in 0..3 {
            for j in 0..3 {
                let rho = if s[i] > 0.0 && s[j] > 0.0 {
                    self.m[(i, j)] / (s[i] * s[j])
                } else {
                    f64::from(u8::from(i == j))
                };
                m[(i, j)] = rho * s[i].max(floor) * s[j].max(floor);
            }
        }
        Cov {
            m,
            frame: self.frame,
        }
    }

    fn ecef(&self, c_ned_to_ecef: &Matrix3<f64>) -> Matrix3<f64> {
        match self.frame {
            Frame::Ecef => self.m,
            Frame::Ned => c_ned_to_ecef * self.m * c_ned_to_ecef.transpose(),
        }
    }
}

/// Velocity as a file gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum RawVelocity {
    /// Not in the file.
    None,
    /// Three components, ECEF, with their covariance if given.
    Full {
        vel_ecef_mps: Vector3<f64>,
        cov: Option<Cov>,
    },
    /// North and east only (NMEA speed and course), m/s.
    Horizontal { vn_mps: f64, ve_mps: f64 },
}

/// A fix as parsed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RawFix {
    pub pos_ecef_m: Vector3<f64>,
    pub pos_cov: Option<Cov>,
    pub vel: RawVelocity,
    pub quality: Option<Quality>,
    pub sats_used: Option<u16>,
    pub hdop: Option<f64>,
    pub pdop: Option<f64>,
}

/// An epoch as parsed: a fix, or a "no fix" the file states.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RawEpoch {
    pub line: u64,
    pub time: FileTime,
    pub fix: Option<RawFix>,
}

/// One epoch of a GNSS file, in scenario time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssEpoch {
    /// First line of the epoch in the file (1-based).
    pub line: u64,
    /// Scenario time, s (>= 0).
    pub t_s: f64,
    /// GPS week and time of week of the epoch.
    pub gps_week: u32,
    pub gps_tow_s: f64,
    /// `None`: the file says there was no fix at this epoch.
    pub fix: Option<GnssFix>,
}

/// A fix of a GNSS file, as written (no floor, no default, nothing differenced).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssFix {
    /// Antenna position, ECEF (WGS-84), m.
    pub pos_ecef_m: Vector3<f64>,
    /// Position covariance, ECEF, m^2, if the file gives sigmas.
    pub pos_cov_ecef_m2: Option<Matrix3<f64>>,
    /// Velocity, ECEF, m/s, if the file gives all three components.
    pub vel_ecef_mps: Option<Vector3<f64>>,
    /// Velocity covariance, ECEF, (m/s)^2, if given.
    pub vel_cov_ecef_m2ps2: Option<Matrix3<f64>>,
    /// North and east velocity when only those are given (NMEA), m/s.
    pub vel_horizontal_ne_mps: Option<[f64; 2]>,
    pub quality: Option<Quality>,
    pub sats_used: Option<u16>,
    pub hdop: Option<f64>,
    pub pdop: Option<f64>,
}

/// Why a row was rejected (and counted).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RejectReason {
    DuplicateTime,
    TimeBackwards,
    BadChecksum,
}

/// A rejected row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RejectedRow {
    pub line: u64,
    pub reason: RejectReason,
}

/// Counters of rejected rows.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectCounts {
    pub duplicate_time: u64,
    pub time_backwards: u64,
    pub bad_checksum: u64,
}

impl RejectCounts {
    pub fn total(&self) -> u64 {
        self.duplicate_time + self.time_backwards + self.bad_checksum
    }
}

/// A GNSS file read into epochs.
#[derive(Debug, Clone, PartialEq)]
pub struct GnssLog {
    pub file: String,
    /// The format read (never `Auto`).
    pub format: GnssFileFormat,
    /// Accepted epochs, in time order.
    pub epochs: Vec<GnssEpoch>,
    pub rejected: RejectCounts,
    /// The first [`MAX_REJECTED_ROWS_KEPT`] rejected rows.
    pub rejected_rows: Vec<RejectedRow>,
    /// NMEA sentences of types not used (GSV, TXT, proprietary, ...).
    pub ignored_sentences: u64,
    /// Median interval between accepted epochs, s (NaN with fewer than two).
    pub nominal_dt_s: f64,
    /// Intervals longer than [`GAP_FACTOR`] times the median.
    pub gaps: usize,
}

/// The text without a leading UTF-8 byte-order mark.
pub(crate) fn strip_bom(text: &str) -> &str {
    text.strip_prefix('\u{feff}').unwrap_or(text)
}

/// The format of a file's text (see the module documentation); `Err` names the first line
/// and what was expected.
pub fn detect_format(text: &str) -> Result<GnssFileFormat, String> {
    let text = strip_bom(text);
    let Some((i, l)) = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i, l.trim()))
        .find(|(_, l)| !l.is_empty() && !l.starts_with('#'))
    else {
        return Err("no content (only blank or `#` comment lines)".into());
    };
    if l.starts_with('$') || l.starts_with('!') {
        Ok(GnssFileFormat::Nmea)
    } else if l.starts_with('%') {
        Ok(GnssFileFormat::RtklibPos)
    } else if l.contains(',') {
        Ok(GnssFileFormat::Csv)
    } else if l.split_whitespace().count() >= 5
        && l.split_whitespace().take(5).all(|t| {
            t.chars()
                .all(|c| c.is_ascii_digit() || "+-.:/eE".contains(c))
        })
    {
        Ok(GnssFileFormat::RtklibPos)
    } else {
        Err(format!(
            "line {}: cannot tell the format from {:?}: expected an NMEA sentence (`$...`), an \
             RTKLIB .pos header (`%...`) or solution line, or a CSV header (`t_s,...`)",
            i + 1,
            l.chars().take(60).collect::<String>()
        ))
    }
}

/// Reads a GNSS file into epochs. `format = Auto` detects it; a declared format must match
/// the detected one (else [`GnssReplayError::Format`]).
pub fn read_gnss_log(
    path: &Path,
    format: GnssFileFormat,
    start_gps_week: u32,
    start_gps_tow_s: f64,
) -> Result<GnssLog, GnssReplayError> {
    let file = path.display().to_string();
    let text = navbox_common::fsutil::read_input_text(path).map_err(|e| GnssReplayError::Io {
        file: file.clone(),
        source: e.source,
    })?;
    parse_gnss_log(&text, &file, format, start_gps_week, start_gps_tow_s)
}

/// [`read_gnss_log`] on text; `file` names it in errors.
pub fn parse_gnss_log(
    text: &str,
    file: &str,
    format: GnssFileFormat,
    start_gps_week: u32,
    start_gps_tow_s: f64,
) -> Result<GnssLog, GnssReplayError> {
    let text = strip_bom(text);
    let detected = detect_format(text).map_err(|problem| GnssReplayError::Format {
        file: file.to_string(),
        problem,
    })?;
    if format != GnssFileFormat::Auto && format != detected {
        return Err(GnssReplayError::Format {
            file: file.to_string(),
            problem: format!(
                "declared as {} but its content reads as {} (see the detection rule of the \
                 GNSS replay formats)",
                format.as_str(),
                detected.as_str()
            ),
        });
    }
    let start = GpsTime::from_week_tow(start_gps_week, start_gps_tow_s);
    let mut ignored = 0u64;
    let mut checksum_rows = Vec::new();
    let raw = match detected {
        GnssFileFormat::Csv => csv_format::parse(text, file)?,
        GnssFileFormat::RtklibPos => rtklib_pos::parse(text, file)?,
        GnssFileFormat::Nmea | GnssFileFormat::Auto => {
            let r = nmea_log::parse(text, file, start)?;
            ignored = r.ignored_sentences;
            checksum_rows = r.bad_checksum_lines;
            r.epochs
        }
    };
    let mut log = accept(raw, file, start, detected)?;
    log.ignored_sentences = ignored;
    log.rejected.bad_checksum = checksum_rows.len() as u64;
    for line in checksum_rows {
        if log.rejected_rows.len() < MAX_REJECTED_ROWS_KEPT {
            log.rejected_rows.push(RejectedRow {
                line,
                reason: RejectReason::BadChecksum,
            });
        }
    }
    log.rejected_rows.sort_by_key(|r| r.line);
    Ok(log)
}

/// A time of week as the refusal below prints it: to the nanosecond (the resolution every
/// epoch is kept in), trailing zeros after the milliseconds dropped. Setting
/// `start.gps_tow_s` to the printed value puts the start exactly on that epoch.
pub fn tow_to_ns_text(tow_s: f64) -> String {
    let mut s = format!("{tow_s:.9}");
    while s.ends_with('0') && s.len() > s.find('.').map_or(0, |p| p + 4) {
        s.pop();
    }
    s
}

/// Scenario time of an epoch, refusing times before the start. The comparison is made in
/// whole nanoseconds of scenario time (what the epoch becomes, `t_valid_ns`), so an epoch
/// that lies on the start to the nanosecond is at `t = 0`, however the two times were
/// written (a calendar second and a time of week split into seconds and a fraction differ in
/// the last bits of the fraction, and a difference of -5e-14 s is no earlier than the start).
fn scenario_time(
    t: FileTime,
    start: GpsTime,
    file: &str,
    line: u64,
) -> Result<(f64, GpsTime), GnssReplayError> {
    let (t_s, gps) = match t {
        FileTime::Scenario(t_s) => (t_s, start.add_s(t_s)),
        FileTime::Gps(g) => (g.diff_s(start), g),
    };
    let t_ns = (t_s * 1e9).round();
    if !t_ns.is_finite() || t_ns < 0.0 {
        let (w, tow) = start.week_tow();
        let (gw, gtow) = gps.week_tow();
        let (y, mo, d, h, mi, s) = gps.to_gps_calendar();
        return Err(GnssReplayError::Bad {
            file: file.to_string(),
            line,
            problem: match t {
                FileTime::Scenario(_) => {
                    format!("time {t_s} s is before the scenario start (t_s >= 0)")
                }
                FileTime::Gps(_) => format!(
                    "epoch {y:04}-{mo:02}-{d:02} {h:02}:{mi:02}:{s:06.3} GPST (week {gw}, tow \
                     {} s) is before the scenario start (week {w}, tow {} s, {:.9} s later): \
                     set start.gps_week = {gw} and start.gps_tow_s to the file's first epoch \
                     or earlier",
                    tow_to_ns_text(gtow),
                    tow_to_ns_text(tow),
                    -t_s
                ),
            },
        });
    }
    // On the start to the nanosecond: exactly the start.
    Ok((t_s.max(0.0), gps))
}

/// Time order (duplicates and backwards rows rejected and counted), scenario time, ECEF
/// covariances, gaps.
fn accept(
    raw: Vec<RawEpoch>,
    file: &str,
    start: GpsTime,
    format: GnssFileFormat,
) -> Result<GnssLog, GnssReplayError> {
    let mut log = GnssLog {
        file: file.to_string(),
        format,
        epochs: Vec::with_capacity(raw.len()),
        rejected: RejectCounts::default(),
        rejected_rows: Vec::new(),
        ignored_sentences: 0,
        nominal_dt_s: f64::NAN,
        gaps: 0,
    };
    let mut last_ns: Option<u64> = None;
    for r in raw {
        let (t_s, gps) = scenario_time(r.time, start, file, r.line)?;
        let t_ns = (t_s * 1e9).round() as u64;
        if let Some(last) = last_ns
            && t_ns <= last
        {
            let reason = if t_ns == last {
                log.rejected.duplicate_time += 1;
                RejectReason::DuplicateTime
            } else {
                log.rejected.time_backwards += 1;
                RejectReason::TimeBackwards
            };
            if log.rejected_rows.len() < MAX_REJECTED_ROWS_KEPT {
                log.rejected_rows.push(RejectedRow {
                    line: r.line,
                    reason,
                });
            }
            continue;
        }
        last_ns = Some(t_ns);
        let (gps_week, gps_tow_s) = gps.week_tow();
        let fix = r.fix.map(|f| {
            let g = ecef_to_geodetic(&f.pos_ecef_m);
            let c = c_ned_to_ecef(g.lat_rad, g.lon_rad);
            let (vel_ecef_mps, vel_cov_ecef_m2ps2, vel_horizontal_ne_mps) = match f.vel {
                RawVelocity::None => (None, None, None),
                RawVelocity::Full { vel_ecef_mps, cov } => {
                    (Some(vel_ecef_mps), cov.map(|v| v.ecef(&c)), None)
                }
                RawVelocity::Horizontal { vn_mps, ve_mps } => (None, None, Some([vn_mps, ve_mps])),
            };
            GnssFix {
                pos_ecef_m: f.pos_ecef_m,
                pos_cov_ecef_m2: f.pos_cov.map(|p| p.ecef(&c)),
                vel_ecef_mps,
                vel_cov_ecef_m2ps2,
                vel_horizontal_ne_mps,
                quality: f.quality,
                sats_used: f.sats_used,
                hdop: f.hdop,
                pdop: f.pdop,
            }
        });
        log.epochs.push(GnssEpoch {
            line: r.line,
            t_s,
            gps_week,
            gps_tow_s,
            fix,
        });
    }
    let mut dts: Vec<f64> = log.epochs.windows(2).map(|w| w[1].t_s - w[0].t_s).collect();
    dts.sort_by(f64::total_cmp);
    if let Some(&med) = dts.get(dts.len() / 2) {
        log.nominal_dt_s = med;
        log.gaps = dts.iter().filter(|d| **d > GAP_FACTOR * med).count();
    }
    Ok(log)
}

// ---------------------------------------------------------------------------------------
// Checks shared by the parsers: each returns the problem text ("must be ...").
// ---------------------------------------------------------------------------------------

/// A number for a message: plain, or in exponent form when very large or small (1e30).
pub(crate) fn show(x: f64) -> String {
    if x != 0.0 && x.is_finite() && !(1e-4..1e7).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

pub(crate) fn check_finite(x: f64) -> Result<f64, String> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("not finite: {x}"))
    }
}

pub(crate) fn check_lat_deg(x: f64) -> Result<f64, String> {
    check_finite(x)?;
    if (-90.0..=90.0).contains(&x) {
        Ok(x)
    } else {
        Err(format!("latitude {} deg is outside [-90, 90]", show(x)))
    }
}

pub(crate) fn check_lon_deg(x: f64) -> Result<f64, String> {
    check_finite(x)?;
    if (-180.0..=180.0).contains(&x) {
        Ok(x)
    } else {
        Err(format!("longitude {} deg is outside [-180, 180]", show(x)))
    }
}

pub(crate) fn check_height_m(x: f64) -> Result<f64, String> {
    check_finite(x)?;
    if (HEIGHT_RANGE_M.0..=HEIGHT_RANGE_M.1).contains(&x) {
        Ok(x)
    } else {
        Err(format!(
            "height {} m is outside [{}, {}] m",
            show(x),
            HEIGHT_RANGE_M.0,
            HEIGHT_RANGE_M.1
        ))
    }
}

/// An ECEF position whose geodetic height is plausible.
pub(crate) fn check_ecef_m(p: &Vector3<f64>) -> Result<(), String> {
    for x in p.iter() {
        check_finite(*x)?;
    }
    let h = ecef_to_geodetic(p).height_m;
    check_height_m(h)
        .map(|_| ())
        .map_err(|e| format!("ECEF position [{:.3}, {:.3}, {:.3}] m: {e}", p.x, p.y, p.z))
}

pub(crate) fn check_pos_sigma_m(x: f64) -> Result<f64, String> {
    check_finite(x)?;
    if x > 0.0 && x <= MAX_POS_SIGMA_M {
        Ok(x)
    } else {
        Err(format!(
            "sigma {} m is not in (0, {MAX_POS_SIGMA_M}]",
            show(x)
        ))
    }
}

pub(crate) fn check_vel_sigma_mps(x: f64) -> Result<f64, String> {
    check_finite(x)?;
    if x > 0.0 && x <= MAX_VEL_SIGMA_MPS {
        Ok(x)
    } else {
        Err(format!(
            "sigma {} m/s is not in (0, {MAX_VEL_SIGMA_MPS}]",
            show(x)
        ))
    }
}

pub(crate) fn check_speed_mps(v: &Vector3<f64>) -> Result<(), String> {
    for x in v.iter() {
        check_finite(*x)?;
    }
    if v.norm() <= MAX_SPEED_MPS {
        Ok(())
    } else {
        Err(format!(
            "speed {:.1} m/s is above {MAX_SPEED_MPS} m/s",
            v.norm()
        ))
    }
}

// ---------------------------------------------------------------------------------------
// Replay: the receiver's PVTs from a file.
// ---------------------------------------------------------------------------------------

/// A parsed PVT file, as the receiver replays it.
#[derive(Debug, Clone)]
pub struct GnssReplay {
    /// PVTs in time order (no-fix epochs included, without `pvt_flags::VALID`), headers
    /// carrying only the time of validity.
    pub pvts: Vec<GnssPvt>,
    /// Intervals longer than [`GAP_FACTOR`] times the median.
    pub gaps: usize,
    pub format: GnssFileFormat,
    pub rejected: RejectCounts,
    /// Epochs the file marks as no fix.
    pub no_fix_epochs: usize,
    /// Fixes whose velocity (all of it, or its vertical) was differenced from positions.
    pub velocities_differenced: usize,
    /// Fixes whose sigmas came from the quality table (no sigmas in the file).
    pub sigmas_defaulted: usize,
    /// Fixes with a quality (so floored sigmas).
    pub with_quality: usize,
    /// The delay of the file's velocities against its positions, where it could be told
    /// ([`velocity_delay`]); re-timed if significant.
    pub velocity_delay: Option<velocity_delay::VelocityDelay>,
}

/// Reads a PVT file for `gnss.mode = "replay"`, detecting its format.
pub fn read_gnss_replay(
    path: &Path,
    start_gps_week: u32,
    start_gps_tow_s: f64,
) -> Result<GnssReplay, GnssReplayError> {
    read_gnss_replay_as(path, GnssFileFormat::Auto, start_gps_week, start_gps_tow_s)
}

/// [`read_gnss_replay`] with a declared format (checked against the content).
pub fn read_gnss_replay_as(
    path: &Path,
    format: GnssFileFormat,
    start_gps_week: u32,
    start_gps_tow_s: f64,
) -> Result<GnssReplay, GnssReplayError> {
    let log = read_gnss_log(path, format, start_gps_week, start_gps_tow_s)?;
    Ok(replay_from_log(&log))
}

/// [`read_gnss_replay`] on text (format detected); `file` names it in errors.
pub fn parse_gnss_replay(
    text: &str,
    file: &str,
    start_gps_week: u32,
    start_gps_tow_s: f64,
) -> Result<GnssReplay, GnssReplayError> {
    let log = parse_gnss_log(
        text,
        file,
        GnssFileFormat::Auto,
        start_gps_week,
        start_gps_tow_s,
    )?;
    Ok(replay_from_log(&log))
}

/// Position covariance of a fix for the filter: as given, floored by the quality, or the
/// quality's default without sigmas; NED rotation `c`.
fn pos_cov_for_filter(f: &GnssFix, c: &Matrix3<f64>) -> (Matrix3<f64>, bool) {
    let q = f.quality.unwrap_or(Quality::Single);
    match (f.pos_cov_ecef_m2, f.quality) {
        (Some(p), None) => (p, false),
        (Some(p), Some(q)) => {
            // Floored per local axis (where sigmas are usually given).
            let cov = Cov {
                m: c.transpose() * p * c,
                frame: Frame::Ned,
            };
            (cov.floored(q.pos_sigma_floor_m()).ecef(c), false)
        }
        (None, _) => {
            let h = (q.uere_m() * f.hdop.unwrap_or(1.0).max(0.5)).max(q.pos_sigma_floor_m());
            let cov = Cov::diag([h, h, VERTICAL_TO_HORIZONTAL_SIGMA * h], Frame::Ned);
            (cov.ecef(c), true)
        }
    }
}

/// Turns epochs into the receiver's PVTs: sigmas floored or defaulted by quality, missing
/// velocity components differenced from the neighbouring fixes (central where both
/// neighbours are within [`GAP_FACTOR`] median intervals, one-sided at an end or a gap,
/// [`UNKNOWN_VEL_SIGMA_MPS`] for an isolated fix). The file's velocities are first moved to
/// their time of validity where they measurably lag its positions ([`velocity_delay`]).
pub fn replay_from_log(log: &GnssLog) -> GnssReplay {
    let mut aligned = log.clone();
    let velocity_delay = velocity_delay::align(&mut aligned);
    let log = &aligned;
    let max_dt = if log.nominal_dt_s.is_finite() {
        GAP_FACTOR * log.nominal_dt_s
    } else {
        f64::INFINITY
    };
    let fixes: Vec<(usize, &GnssFix)> = log
        .epochs
        .iter()
        .enumerate()
        .filter_map(|(i, e)| e.fix.as_ref().map(|f| (i, f)))
        .collect();
    let mut out = GnssReplay {
        pvts: Vec::with_capacity(log.epochs.len()),
        gaps: log.gaps,
        format: log.format,
        rejected: log.rejected,
        no_fix_epochs: log.epochs.len() - fixes.len(),
        velocities_differenced: 0,
        sigmas_defaulted: 0,
        with_quality: 0,
        velocity_delay,
    };
    // Position covariances once.
    let covs: Vec<(Matrix3<f64>, Matrix3<f64>, bool)> = fixes
        .iter()
        .map(|(_, f)| {
            let g = ecef_to_geodetic(&f.pos_ecef_m);
            let c = c_ned_to_ecef(g.lat_rad, g.lon_rad);
            let (p, defaulted) = pos_cov_for_filter(f, &c);
            (c, p, defaulted)
        })
        .collect();
    // Differenced velocity at fix k: ECEF velocity and covariance.
    let differenced = |k: usize| -> Option<(Vector3<f64>, Matrix3<f64>)> {
        let t = |j: usize| log.epochs[fixes[j].0].t_s;
        let prev = k.checked_sub(1).filter(|&j| t(k) - t(j) <= max_dt);
        let next = Some(k + 1).filter(|&j| j < fixes.len() && t(j) - t(k) <= max_dt);
        let (a, b) = match (prev, next) {
            (Some(a), Some(b)) => (a, b),
            (Some(a), None) => (a, k),
            (None, Some(b)) => (k, b),
            (None, None) => return None,
        };
        let dt = t(b) - t(a);
        let v = (fixes[b].1.pos_ecef_m - fixes[a].1.pos_ecef_m) / dt;
        let cov = (covs[a].1 + covs[b].1) / (dt * dt);
        Some((v, cov))
    };
    let mut fix_k = 0usize;
    for (i, e) in log.epochs.iter().enumerate() {
        let mut p = GnssPvt::default();
        p.header.t_valid_ns = (e.t_s * 1e9).round() as u64;
        p.gps_week = e.gps_week;
        p.gps_tow_s = e.gps_tow_s;
        let Some(f) = e.fix.as_ref() else {
            p.fix_type = fix_type::NONE;
            out.pvts.push(p);
            continue;
        };
        debug_assert_eq!(fixes[fix_k].0, i);
        let (c, pos_cov, defaulted) = covs[fix_k];
        out.sigmas_defaulted += usize::from(defaulted);
        out.with_quality += usize::from(f.quality.is_some());
        let q = f.quality.unwrap_or(Quality::Single);
        let vel_floor = |m: Matrix3<f64>| match f.quality {
            Some(q) => Cov {
                m: c.transpose() * m * c,
                frame: Frame::Ned,
            }
            .floored(q.vel_sigma_floor_mps())
            .ecef(&c),
            None => m,
        };
        let unknown = UNKNOWN_VEL_SIGMA_MPS * UNKNOWN_VEL_SIGMA_MPS;
        let (vel, vel_cov) = match (f.vel_ecef_mps, f.vel_horizontal_ne_mps) {
            (Some(v), _) => {
                let cov = f.vel_cov_ecef_m2ps2.unwrap_or_else(|| {
                    Cov::diag([q.vel_sigma_default_mps(); 3], Frame::Ned).ecef(&c)
                });
                (v, vel_floor(cov))
            }
            (None, Some([vn, ve])) => {
                // Vertical from the heights: the differenced ECEF velocity's down component.
                let (vd, var_d) = match differenced(fix_k) {
                    Some((v, cov)) => {
                        let ned = c.transpose() * cov * c;
                        ((c.transpose() * v).z, ned[(2, 2)])
                    }
                    None => (0.0, unknown),
                };
                out.velocities_differenced += 1;
                let h = q.vel_sigma_default_mps();
                let ned = Matrix3::from_diagonal(&Vector3::new(h * h, h * h, var_d));
                (
                    c * Vector3::new(vn, ve, vd),
                    vel_floor(c * ned * c.transpose()),
                )
            }
            (None, None) => {
                out.velocities_differenced += 1;
                match differenced(fix_k) {
                    Some((v, cov)) => (v, vel_floor(cov)),
                    None => (Vector3::zeros(), Matrix3::identity() * unknown),
                }
            }
        };
        p.pos_ecef_m = f.pos_ecef_m.into();
        p.vel_ecef_mps = vel.into();
        p.pos_cov_ecef_m2 = row_major(&pos_cov);
        p.vel_cov_ecef_m2ps2 = row_major(&vel_cov);
        p.fix_type = fix_type::FIX_3D;
        p.flags = pvt_flags::VALID;
        p.sats_used = f.sats_used.unwrap_or(0);
        p.hdop = f.hdop.unwrap_or(0.0) as f32;
        p.pdop = f.pdop.unwrap_or(0.0) as f32;
        out.pvts.push(p);
        fix_k += 1;
    }
    out
}

fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    // Symmetrised, so rounding in the rotations leaves no asymmetry.
    let s = (m + m.transpose()) * 0.5;
    [
        s[(0, 0)],
        s[(0, 1)],
        s[(0, 2)],
        s[(1, 0)],
        s[(1, 1)],
        s[(1, 2)],
        s[(2, 0)],
        s[(2, 1)],
        s[(2, 2)],
    ]
}

// ---------------------------------------------------------------------------------------
// Reference trajectory for evaluation.
// ---------------------------------------------------------------------------------------

/// One point of a reference trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferencePoint {
    /// Scenario time, s.
    pub t_s: f64,
    /// Position, ECEF, m (of whatever point the file describes: the user states it).
    pub pos_ecef_m: Vector3<f64>,
    /// Velocity, ECEF, m/s, where the file gives all three components.
    pub vel_ecef_mps: Option<Vector3<f64>>,
}

/// A reference trajectory: the fixes of a GNSS file in any replay format (no-fix epochs
/// dropped, nothing floored or differenced), with the gaps across which it is not
/// interpolated.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceTrajectory {
    pub file: String,
    pub format: GnssFileFormat,
    pub points: Vec<ReferencePoint>,
    /// Median interval, s (NaN with fewer than two points).
    pub nominal_dt_s: f64,
    /// Longest interval interpolated across, s: [`GAP_FACTOR`] times the median.
    pub max_interval_s: f64,
    /// Intervals longer than `max_interval_s`: (start, end) scenario times, s.
    pub gaps: Vec<(f64, f64)>,
    /// Rows rejected while reading (duplicates, backwards, bad checksums).
    pub rejected: RejectCounts,
    /// The delay of the file's velocities found (and removed if significant).
    pub velocity_delay: Option<velocity_delay::VelocityDelay>,
}

impl ReferenceTrajectory {
    /// Position (and velocity where both neighbours have one) at `t_s`: linear
    /// interpolation between the neighbouring points; `None` before the first point, after
    /// the last, or inside a gap.
    pub fn at(&self, t_s: f64) -> Option<ReferencePoint> {
        let pts = &self.points;
        let k = pts.partition_point(|p| p.t_s < t_s);
        if let Some(p) = pts.get(k)
            && p.t_s == t_s
        {
            return Some(*p);
        }
        let (a, b) = (pts.get(k.checked_sub(1)?)?, pts.get(k)?);
        if b.t_s - a.t_s > self.max_interval_s {
            return None;
        }
        let w = (t_s - a.t_s) / (b.t_s - a.t_s);
        Some(ReferencePoint {
            t_s,
            pos_ecef_m: a.pos_ecef_m + (b.pos_ecef_m - a.pos_ecef_m) * w,
            vel_ecef_mps: a
                .vel_ecef_mps
                .zip(b.vel_ecef_mps)
                .map(|(va, vb)| va + (vb - va) * w),
        })
    }
}

/// The reference trajectory of a log's fixes, its velocities at their time of validity
/// (as the replay re-times them: [`velocity_delay`]).
pub fn reference_from_log(log: &GnssLog) -> ReferenceTrajectory {
    let mut aligned = log.clone();
    let velocity_delay = velocity_delay::align(&mut aligned);
    let log = &aligned;
    let points: Vec<ReferencePoint> = log
        .epochs
        .iter()
        .filter_map(|e| {
            e.fix.as_ref().map(|f| ReferencePoint {
                t_s: e.t_s,
                pos_ecef_m: f.pos_ecef_m,
                vel_ecef_mps: f.vel_ecef_mps,
            })
        })
        .collect();
    let mut dts: Vec<f64> = points.windows(2).map(|w| w[1].t_s - w[0].t_s).collect();
    dts.sort_by(f64::total_cmp);
    let nominal_dt_s = dts.get(dts.len() / 2).copied().unwrap_or(f64::NAN);
    let max_interval_s = if nominal_dt_s.is_finite() {
        GAP_FACTOR * nominal_dt_s
    } else {
        0.0
    };
    let gaps = points
        .windows(2)
        .filter(|w| w[1].t_s - w[0].t_s > max_interval_s)
        .map(|w| (w[0].t_s, w[1].t_s))
        .collect();
    ReferenceTrajectory {
        file: log.file.clone(),
        format: log.format,
        points,
        nominal_dt_s,
        max_interval_s,
        gaps,
        rejected: log.rejected,
        velocity_delay,
    }
}

/// Reads a reference trajectory (for evaluating a run) from a file in any replay format.
/// Times become scenario time with the scenario's start epoch.
pub fn read_reference(
    path: &Path,
    format: GnssFileFormat,
    start_gps_week: u32,
    start_gps_tow_s: f64,
) -> Result<ReferenceTrajectory, GnssReplayError> {
    let log = read_gnss_log(path, format, start_gps_week, start_gps_tow_s)?;
    Ok(reference_from_log(&log))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detection_by_first_content_line() {
        assert_eq!(
            detect_format("\u{feff}$GPGGA,...\n"),
            Ok(GnssFileFormat::Nmea)
        );
        assert_eq!(
            detect_format("# log\n\n% program : RTKLIB\n"),
            Ok(GnssFileFormat::RtklibPos)
        );
        assert_eq!(
            detect_format("1316 518400.000  -3978242.1417   3382841.4873   3649902.2001   5   8\n"),
            Ok(GnssFileFormat::RtklibPos)
        );
        assert_eq!(
            detect_format("2005/04/02 00:00:00.000   35.132062061  139.624297408    75.4613   5\n"),
            Ok(GnssFileFormat::RtklibPos)
        );
        assert_eq!(detect_format("# c\nt_s,x\n"), Ok(GnssFileFormat::Csv));
        let e = detect_format("\n\nhello world\n").unwrap_err();
        assert!(e.starts_with("line 3: cannot tell the format"), "{e}");
        assert!(detect_format("# only\n").is_err());
    }

    #[test]
    fn quality_names_and_floors() {
        assert_eq!(Quality::from_name("FIX"), Some(Quality::Fix));
        assert_eq!(Quality::from_name("2"), Some(Quality::Float));
        assert_eq!(Quality::from_name("5"), Some(Quality::Single));
        assert_eq!(Quality::from_name("7"), None);
        assert_eq!(Quality::from_name("rtk"), None);
        let c = Cov {
            m: Matrix3::new(1e-4, 0.5e-4, 0.0, 0.5e-4, 1e-4, 0.0, 0.0, 0.0, 4.0),
            frame: Frame::Ned,
        }
        .floored(0.02);
        // 1 cm raised to 2 cm with the correlation 0.5 kept; 2 m untouched.
        assert!((c.m[(0, 0)] - 4e-4).abs() < 1e-15);
        assert!((c.m[(0, 1)] - 2e-4).abs() < 1e-15);
        assert!((c.m[(2, 2)] - 4.0).abs() < 1e-12);
    }

    #[test]
    fn reference_interpolates_but_not_across_gaps() {
        let mut pts = Vec::new();
        for (t, x) in [(0.0, 0.0), (1.0, 1.0), (2.0, 2.0), (5.0, 5.0), (6.0, 6.0)] {
            pts.push(ReferencePoint {
                t_s: t,
                pos_ecef_m: Vector3::new(6.4e6 + x, 0.0, 0.0),
                vel_ecef_mps: Some(Vector3::new(1.0, 0.0, 0.0)),
            });
        }
        let log = GnssLog {
            file: "r".into(),
            format: GnssFileFormat::Csv,
            epochs: pts
                .iter()
                .map(|p| GnssEpoch {
                    line: 1,
                    t_s: p.t_s,
                    gps_week: 0,
                    gps_tow_s: 0.0,
                    fix: Some(GnssFix {
                        pos_ecef_m: p.pos_ecef_m,
                        pos_cov_ecef_m2: None,
                        vel_ecef_mps: p.vel_ecef_mps,
                        vel_cov_ecef_m2ps2: None,
                        vel_horizontal_ne_mps: None,
                        quality: None,
                        sats_used: None,
                        hdop: None,
                        pdop: None,
                    }),
                })
                .collect(),
            rejected: RejectCounts::default(),
            rejected_rows: vec![],
            ignored_sentences: 0,
            nominal_dt_s: 1.0,
            gaps: 1,
        };
        let r = reference_from_log(&log);
        assert_eq!(r.gaps, vec![(2.0, 5.0)]);
        let p = r.at(1.25).unwrap();
        assert!((p.pos_ecef_m.x - 6.4e6 - 1.25).abs() < 1e-9);
        assert_eq!(p.vel_ecef_mps, Some(Vector3::new(1.0, 0.0, 0.0)));
        assert_eq!(r.at(2.0).unwrap().t_s, 2.0);
        assert!(r.at(3.0).is_none(), "inside the gap");
        assert!(r.at(-0.1).is_none() && r.at(6.1).is_none());
        assert!(r.at(5.5).is_some());
    }
}
