//! IMU replay from a CSV file.
//!
//! # Format
//!
//! A CSV text file, one IMU sample per row, comma-separated, fields may be padded with
//! spaces. Lines starting with `#` are comments and blank lines are ignored. The first
//! non-comment line is a **required header** that declares the representation, exactly one
//! of (in this order):
//!
//! | representation | header |
//! |---|---|
//! | rates | `t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2` |
//! | increments | `t_s,dtheta_x_rad,dtheta_y_rad,dtheta_z_rad,dv_x_mps,dv_y_mps,dv_z_mps` |
//!
//! - `t_s`: scenario time of validity of the row, seconds.
//! - Axes: the IMU body frame, X forward, Y right, Z down (FRD). SI units: rad/s and m/s^2
//!   (rates: angular rate and specific force, i.e. an accelerometer at rest reads about
//!   `-9.8` on Z when level), rad and m/s (increments).
//! - An increment row at `t` covers `(t_prev, t]`, `t_prev` being the previous row's time;
//!   the first increment row therefore has no known start and only starts the stream (its
//!   values are not used).
//! - Rate rows are converted to increments by the trapezoid (the paper's eq. 7):
//!   `dtheta_k = T/2 (w_k + w_{k-1})`, `dv_k = T/2 (a_k + a_{k-1})`, `T = t_k - t_{k-1}`;
//!   the first rate row only starts the stream.
//!
//! Example:
//!
//! ```text
//! # 1 kHz, level, at rest
//! t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2
//! 0.000,0,0,4.1e-5,0,0,-9.815
//! 0.001,0,0,4.1e-5,0,0,-9.815
//! ```
//!
//! A third header is the `imu.csv` that `navbox export` writes (`seq,t_valid_ns,...,
//! delta_angle_body_x_rad,...,delta_velocity_body_z_mps,interval_ns,flags`): its increments
//! and intervals are taken exactly, so a simulated run replays bit for bit.
//!
//! # Declared conventions ([`ImuFileFormat`], `replay.imu.*` in a scenario)
//!
//! - `gyro_unit`: `rad` (rad/s, rad; default) or `deg` (deg/s, deg);
//! - `accel_unit`: `mps2` (m/s^2, m/s; default) or `g` (g0 = 9.80665 m/s^2, g0 s);
//! - `axes`: `frd` (forward-right-down, navbox's body frame; default), `flu`
//!   (forward-left-up: Y and Z negated), or `rotation` with `rotation_file_to_body`, the
//!   3x3 matrix (rows) taking the file's axes to body FRD axes (orthonormal, det +1);
//! - `time_offset_s`: added to the file's `t_s` to give scenario time (the GNSS time tags
//!   define scenario time; a logger whose IMU clock runs 0.35 s behind the GNSS receiver's
//!   has `time_offset_s = 0.35`).
//!
//! Units are converted and axes rotated at this one boundary; the rest of navbox sees SI
//! FRD increments.
//!
//! # Policy
//!
//! - **Refuse the file** (a [`ReplayError`] naming file, line and column): missing or wrong
//!   header, a field that is not a number, a row with a number of columns other than 7,
//!   unreadable file or invalid UTF-8. Example:
//!   `imu.csv:17: column `gyro_y_radps`: not a number: "abc"`.
//! - **Reject the row, count it, keep going** (never propagated to the output): a NaN or
//!   infinite value (`NaN`, `inf` parse as numbers), a time equal to the last accepted time
//!   (duplicate), a time before it (backwards). Later rows are referred to the last
//!   accepted row: for rates the trapezoid spans the rejected row; for increments the
//!   rejected row's increment is lost and the next sample covers only its own interval
//!   `(t_rejected, t]`, leaving a gap `(t_prev, t_rejected]` in the stream that the nav
//!   computer bridges (and counts) rather than integrating gravity over time the
//!   increment does not cover.
//! - **Count and report gaps**: an accepted sample whose `dt_s` exceeds 1.5 times the
//!   nominal interval (the median `dt_s` of the file) is listed in [`ReplayData::gaps`]; it
//!   is kept.

use std::fmt;
use std::path::Path;

use nalgebra::Vector3;

/// Column names of the rate representation.
pub const RATE_COLUMNS: [&str; 7] = [
    "t_s",
    "gyro_x_radps",
    "gyro_y_radps",
    "gyro_z_radps",
    "accel_x_mps2",
    "accel_y_mps2",
    "accel_z_mps2",
];
/// Column names of the increment representation.
pub const INCREMENT_COLUMNS: [&str; 7] = [
    "t_s",
    "dtheta_x_rad",
    "dtheta_y_rad",
    "dtheta_z_rad",
    "dv_x_mps",
    "dv_y_mps",
    "dv_z_mps",
];
/// A sample whose interval exceeds this many nominal intervals is a gap.
pub const GAP_FACTOR: f64 = 1.5;
/// The longest gap that is bridged as a gap, s: the sample after it spans the whole
/// interval (the trapezoid of rates, or the file's increments) and the strapdown integrates
/// it over its own interval. A longer interval is an **outage of the IMU**: still bridged
/// (the nav computer has nothing else), but counted apart, reported as a typed health
/// condition (`imu_conditions::OUTAGE`) and warned about. 0.5 s: at walking or driving
/// dynamics a held rate over half a second is already a decimetre-level error.
pub const IMU_OUTAGE_S: f64 = 0.5;
/// [`IMU_OUTAGE_S`] in ns.
pub const IMU_OUTAGE_NS: u64 = 500_000_000;
/// At most this many rejected rows are kept in [`ReplayData::rejected_rows`] (the counters
/// are always exact).
pub const MAX_REJECTED_ROWS_KEPT: usize = 1000;

/// What the file's columns hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Representation {
    /// Angular rate (rad/s) and specific force (m/s^2).
    Rate,
    /// Angle (rad) and velocity (m/s) increments.
    Increment,
}

impl Representation {
    pub fn columns(self) -> &'static [&'static str; 7] {
        match self {
            Representation::Rate => &RATE_COLUMNS,
            Representation::Increment => &INCREMENT_COLUMNS,
        }
    }
}

/// One accepted sample, as increments over `(t_s - dt_s, t_s]`, body (FRD) axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplaySample {
    /// End of the interval (the row's time of validity), s.
    pub t_s: f64,
    /// Interval length since the previous accepted row, s (> 0).
    pub dt_s: f64,
    pub delta_angle_body_rad: Vector3<f64>,
    pub delta_velocity_body_mps: Vector3<f64>,
    /// 1-based line number in the file.
    pub line: u64,
}

/// Why a row was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RejectReason {
    /// NaN or infinite value in this column (the first such column of the row).
    NonFinite { column: &'static str },
    /// Same time as the last accepted row.
    DuplicateTime,
    /// Earlier than the last accepted row.
    TimeBackwards,
}

impl fmt::Display for RejectReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RejectReason::NonFinite { column } => write!(f, "column `{column}`: not finite"),
            RejectReason::DuplicateTime => f.write_str("duplicate time"),
            RejectReason::TimeBackwards => f.write_str("time going backwards"),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RejectedRow {
    pub line: u64,
    /// The row's `t_s` as read (may be NaN).
    pub t_s: f64,
    pub reason: RejectReason,
}

/// Counters of rejected rows by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectCounts {
    pub non_finite: u64,
    pub duplicate_time: u64,
    pub time_backwards: u64,
}

impl RejectCounts {
    pub fn total(&self) -> u64 {
        self.non_finite + self.duplicate_time + self.time_backwards
    }
}

/// Gaps in a stream of time tags, against a nominal period: an interval between two
/// consecutive samples longer than [`GAP_FACTOR`] periods is a gap, and its duration is
/// that interval (the time the sample after it spans). Integer nanoseconds, so whether an
/// interval of exactly 1.5 periods is a gap does not depend on rounding (it is not).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapCounter {
    nominal_ns: u64,
    last_ns: Option<u64>,
    /// Gaps seen.
    pub gaps: u64,
    /// Their durations summed, ns.
    pub total_ns: u64,
    /// The longest, ns, and the time of validity of the sample that ends it.
    pub longest_ns: u64,
    pub longest_end_ns: Option<u64>,
    /// Gaps longer than [`IMU_OUTAGE_S`] (also counted in `gaps`): outages of the IMU.
    pub outages: u64,
    /// Their durations summed, ns.
    pub outage_total_ns: u64,
}

impl GapCounter {
    /// Gaps against a nominal period of `nominal_ns` (e.g. `1 / imu.rate_hz`).
    pub fn new(nominal_ns: u64) -> Self {
        GapCounter {
            nominal_ns: nominal_ns.max(1),
            last_ns: None,
            gaps: 0,
            total_ns: 0,
            longest_ns: 0,
            longest_end_ns: None,
            outages: 0,
            outage_total_ns: 0,
        }
    }

    /// Whether the interval `dt_ns` is an outage of the IMU (longer than [`IMU_OUTAGE_S`]).
    pub fn is_outage(dt_ns: u64) -> bool {
        dt_ns > IMU_OUTAGE_NS
    }

    /// The next sample's time tag; returns the interval it ends if that is a gap, ns.
    pub fn observe(&mut self, t_ns: u64) -> Option<u64> {
        let prev = self.last_ns.replace(t_ns)?;
        let dt = t_ns.checked_sub(prev)?;
        // dt > GAP_FACTOR * nominal, GAP_FACTOR = 3/2, in integers.
        if u128::from(dt) * 2 <= u128::from(self.nominal_ns) * 3 {
            return None;
        }
        self.gaps += 1;
        self.total_ns += dt;
        if Self::is_outage(dt) {
            self.outages += 1;
            self.outage_total_ns += dt;
        }
        if dt > self.longest_ns {
            self.longest_ns = dt;
            self.longest_end_ns = Some(t_ns);
        }
        Some(dt)
    }
}

/// An interval longer than [`GAP_FACTOR`] nominal intervals (the sample is kept).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gap {
    /// Line of the sample that ends the gap.
    pub line: u64,
    pub t_s: f64,
    pub dt_s: f64,
}

/// The accepted content of a replay file.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayData {
    pub representation: Representation,
    /// Time of the first accepted row (start of the first sample's interval); `None` if the
    /// file has no accepted row.
    pub t0_s: Option<f64>,
    pub samples: Vec<ReplaySample>,
    /// Median `dt_s` of the samples, s (NaN with no samples).
    pub nominal_dt_s: f64,
    pub rejected: RejectCounts,
    /// Details of the first [`MAX_REJECTED_ROWS_KEPT`] rejected rows.
    pub rejected_rows: Vec<RejectedRow>,
    pub gaps: Vec<Gap>,
}

/// Angle unit of the gyro columns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AngleUnit {
    #[default]
    Rad,
    Deg,
}

/// Unit of the accelerometer columns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AccelUnit {
    #[default]
    Mps2,
    G,
}

/// Axis convention of the file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Axes {
    /// Forward, right, down (navbox's body frame).
    #[default]
    Frd,
    /// Forward, left, up.
    Flu,
    /// `rotation_file_to_body`.
    Rotation,
}

/// How to read an IMU file (`replay.imu.*`): units, axes, time offset. See the module doc.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuFileFormat {
    pub gyro_unit: AngleUnit,
    pub accel_unit: AccelUnit,
    pub axes: Axes,
    /// With `axes = "rotation"`: rows of the matrix taking file axes to body (FRD) axes.
    pub rotation_file_to_body: [[f64; 3]; 3],
    /// Scenario time = file time + this, s.
    pub time_offset_s: f64,
}

impl Default for ImuFileFormat {
    fn default() -> Self {
        ImuFileFormat {
            gyro_unit: AngleUnit::Rad,
            accel_unit: AccelUnit::Mps2,
            axes: Axes::Frd,
            rotation_file_to_body: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            time_offset_s: 0.0,
        }
    }
}

impl ImuFileFormat {
    /// The matrix taking file axes to body axes.
    pub fn file_to_body(&self) -> nalgebra::Matrix3<f64> {
        match self.axes {
            Axes::Frd => nalgebra::Matrix3::identity(),
            Axes::Flu => nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)),
            Axes::Rotation => {
                let r = self.rotation_file_to_body;
                nalgebra::Matrix3::new(
                    r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
                )
            }
        }
    }

    /// Checks the values; `Err((key, problem))` names the key under `replay.imu`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        if !(self.time_offset_s.is_finite() && self.time_offset_s.abs() <= 86_400.0) {
            return Err((
                "time_offset_s".into(),
                format!(
                    "must be finite and within a day, got {}",
                    self.time_offset_s
                ),
            ));
        }
        let r = self.file_to_body();
        if r.iter().any(|v| !v.is_finite()) {
            return Err((
                "rotation_file_to_body".into(),
                "values must be finite".into(),
            ));
        }
        let err = (r * r.transpose() - nalgebra::Matrix3::identity())
            .abs()
            .max();
        if err > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 {
            return Err((
                "rotation_file_to_body".into(),
                format!(
                    "must be a rotation (orthonormal rows, determinant +1): |R R^T - I| = \
                     {err:.2e}, det = {:.6}",
                    r.determinant()
                ),
            ));
        }
        if self.axes != Axes::Rotation
            && self.rotation_file_to_body != Self::default().rotation_file_to_body
        {
            return Err((
                "rotation_file_to_body".into(),
                "is used only with axes = \"rotation\"".into(),
            ));
        }
        Ok(())
    }

    /// Apply the declared units, axes and time offset to parsed data (in place).
    fn apply(&self, data: &mut ReplayData) {
        let rot = self.file_to_body();
        let g = match self.gyro_unit {
            AngleUnit::Rad => 1.0,
            AngleUnit::Deg => std::f64::consts::PI / 180.0,
        };
        let a = match self.accel_unit {
            AccelUnit::Mps2 => 1.0,
            AccelUnit::G => navbox_common::units::G0_MPS2,
        };
        let identity = *self == Self::default();
        if identity {
            return;
        }
        for s in &mut data.samples {
            s.delta_angle_body_rad = rot * s.delta_angle_body_rad * g;
            s.delta_velocity_body_mps = rot * s.delta_velocity_body_mps * a;
            s.t_s += self.time_offset_s;
        }
        if let Some(t) = data.t0_s.as_mut() {
            *t += self.time_offset_s;
        }
        for gap in &mut data.gaps {
            gap.t_s += self.time_offset_s;
        }
    }
}

/// Columns of `navbox export`'s `imu.csv` that the replay reads (others ignored); a test
/// checks them against the sample's description in the protocol crate.
const EXPORT_COLUMNS: [&str; 8] = [
    "t_valid_ns",
    "delta_angle_body_x_rad",
    "delta_angle_body_y_rad",
    "delta_angle_body_z_rad",
    "delta_velocity_body_x_mps",
    "delta_velocity_body_y_mps",
    "delta_velocity_body_z_mps",
    "interval_ns",
];

/// A file refused as a whole. Messages start with `file:line:`.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: no header row (a header is required, see the replay format)")]
    MissingHeader { file: String },
    #[error(
        "{file}:{line}: header: expected `{}` (rates) or `{}` (increments), found `{found}`",
        RATE_COLUMNS.join(","),
        INCREMENT_COLUMNS.join(",")
    )]
    BadHeader {
        file: String,
        line: u64,
        found: String,
    },
    #[error("{file}:{line}: expected 7 columns, found {found}")]
    ColumnCount {
        file: String,
        line: u64,
        found: usize,
    },
    #[error("{file}:{line}: column `{column}`: not a number: {value:?}")]
    NotANumber {
        file: String,
        line: u64,
        column: &'static str,
        value: String,
    },
    #[error("{file}:{line}: {message}")]
    Csv {
        file: String,
        line: u64,
        message: String,
    },
}

/// Reads a replay file (format in the module documentation). Error messages name the file
/// as `path` is displayed. The file is read into memory first.
pub fn read_replay(path: impl AsRef<Path>) -> Result<ReplayData, ReplayError> {
    read_replay_as(path, &ImuFileFormat::default())
}

/// [`read_replay`] with declared units, axes and time offset.
pub fn read_replay_as(
    path: impl AsRef<Path>,
    format: &ImuFileFormat,
) -> Result<ReplayData, ReplayError> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let bytes = navbox_common::fsutil::read_input(path).map_err(|e| ReplayError::Io {
        file: file.clone(),
        source: e.source,
    })?;
    let mut data = parse_replay(&bytes, &file)?;
    format.apply(&mut data);
    Ok(data)
}

/// `navbox export`'s `imu.csv`: increments and intervals exactly as recorded.
fn parse_export(bytes: &[u8], file: &str) -> Result<ReplayData, ReplayError> {
    let text = std::str::from_utf8(bytes).map_err(|e| ReplayError::Csv {
        file: file.to_string(),
        line: 0,
        message: e.to_string(),
    })?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text.lines().enumerate();
    let (_, header) = lines.next().ok_or(ReplayError::MissingHeader {
        file: file.to_string(),
    })?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let col: Vec<usize> = EXPORT_COLUMNS
        .iter()
        .map(|c| names.iter().position(|n| n == c).unwrap_or(usize::MAX))
        .collect();
    let mut data = ReplayData {
        representation: Representation::Increment,
        t0_s: None,
        samples: Vec::new(),
        nominal_dt_s: f64::NAN,
        rejected: RejectCounts::default(),
        rejected_rows: Vec::new(),
        gaps: Vec::new(),
    };
    let mut last_t: Option<u64> = None;
    for (i, l) in lines {
        let line = i as u64 + 1;
        if l.trim().is_empty() || l.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        if f.len() != names.len() {
            return Err(ReplayError::ColumnCount {
                file: file.to_string(),
                line,
                found: f.len(),
            });
        }
        let bad = |k: usize| ReplayError::NotANumber {
            file: file.to_string(),
            line,
            column: EXPORT_COLUMNS[k],
            value: f[col[k]].to_string(),
        };
        let int = |k: usize| f[col[k]].parse::<u64>().map_err(|_| bad(k));
        let num = |k: usize| f[col[k]].parse::<f64>().map_err(|_| bad(k));
        let t = int(0)?;
        let v = [num(1)?, num(2)?, num(3)?, num(4)?, num(5)?, num(6)?];
        let dt = int(7)?;
        if let Some(k) = v.iter().position(|x| !x.is_finite()) {
            data.rejected.non_finite += 1;
            if data.rejected_rows.len() < MAX_REJECTED_ROWS_KEPT {
                data.rejected_rows.push(RejectedRow {
                    line,
                    t_s: t as f64 * 1e-9,
                    reason: RejectReason::NonFinite {
                        column: EXPORT_COLUMNS[k + 1],
                    },
                });
            }
            continue;
        }
        if let Some(lt) = last_t
            && t <= lt
        {
            let reason = if t == lt {
                data.rejected.duplicate_time += 1;
                RejectReason::DuplicateTime
            } else {
                data.rejected.time_backwards += 1;
                RejectReason::TimeBackwards
            };
            if data.rejected_rows.len() < MAX_REJECTED_ROWS_KEPT {
                data.rejected_rows.push(RejectedRow {
                    line,
                    t_s: t as f64 * 1e-9,
                    reason,
                });
            }
            continue;
        }
        if dt == 0 || dt > t {
            return Err(ReplayError::Csv {
                file: file.to_string(),
                line,
                message: format!("column `interval_ns`: {dt} ns is not in (0, t_valid_ns]"),
            });
        }
        data.t0_s.get_or_insert((t - dt) as f64 * 1e-9);
        last_t = Some(t);
        data.samples.push(ReplaySample {
            t_s: t as f64 * 1e-9,
            dt_s: dt as f64 * 1e-9,
            delta_angle_body_rad: Vector3::new(v[0], v[1], v[2]),
            delta_velocity_body_mps: Vector3::new(v[3], v[4], v[5]),
            line,
        });
    }
    finish_stats(&mut data);
    Ok(data)
}

/// Nominal interval (median) and gaps of parsed samples.
fn finish_stats(data: &mut ReplayData) {
    if data.samples.is_empty() {
        return;
    }
    let mut dts: Vec<f64> = data.samples.iter().map(|s| s.dt_s).collect();
    dts.sort_by(f64::total_cmp);
    let n = dts.len();
    data.nominal_dt_s = if n % 2 == 1 {
        dts[n / 2]
    } else {
        0.5 * (dts[n / 2 - 1] + dts[n / 2])
    };
    let limit = GAP_FACTOR * data.nominal_dt_s;
    data.gaps = data
        .samples
        .iter()
        .filter(|s| s.dt_s > limit)
        .map(|s| Gap {
            line: s.line,
            t_s: s.t_s,
            dt_s: s.dt_s,
        })
        .collect();
}

/// Parses replay CSV text; `file` labels the error messages.
pub fn parse_replay(bytes: &[u8], file: &str) -> Result<ReplayData, ReplayError> {
    // Line numbers: the csv crate's record position is where it started scanning, i.e.
    // before any skipped comment or blank lines, so a record's line is derived from the
    // reader's byte offset after the record instead (line of its last byte).
    let newlines: Vec<usize> = bytes
        .iter()
        .enumerate()
        .filter_map(|(i, &b)| (b == b'\n').then_some(i))
        .collect();
    let line_ending_before = |end: u64| -> u64 {
        let last = (end as usize).saturating_sub(1);
        1 + newlines.partition_point(|&p| p < last) as u64
    };
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(bytes);
    // Line of the record that starts scanning at byte `start` (for errors, whose position
    // is the scan start): skip blank and comment lines as the reader does.
    let line_of_record_from = |start: u64| -> u64 {
        let mut b = start as usize;
        while b < bytes.len() {
            let end = bytes[b..]
                .iter()
                .position(|&c| c == b'\n')
                .map_or(bytes.len(), |i| b + i);
            let content = &bytes[b..end];
            let blank = content.iter().all(|c| c.is_ascii_whitespace());
            if !(blank || content.first() == Some(&b'#')) {
                break;
            }
            b = end + 1;
        }
        1 + newlines.partition_point(|&p| p < b) as u64
    };
    let csv_err = |e: csv::Error| {
        let line = e
            .position()
            .map(|p| line_of_record_from(p.byte()))
            .unwrap_or(0);
        match e.into_kind() {
            csv::ErrorKind::Io(source) => ReplayError::Io {
                file: file.to_string(),
                source,
            },
            csv::ErrorKind::Utf8 { err, .. } => ReplayError::Csv {
                file: file.to_string(),
                line,
                message: err.to_string(),
            },
            kind => ReplayError::Csv {
                file: file.to_string(),
                line,
                message: format!("{kind:?}"),
            },
        }
    };
    let mut rec = csv::StringRecord::new();
    if !rdr.read_record(&mut rec).map_err(csv_err)? {
        return Err(ReplayError::MissingHeader {
            file: file.to_string(),
        });
    }
    let header_line = line_ending_before(rdr.position().byte());
    let fields: Vec<&str> = rec
        .iter()
        .enumerate()
        .map(|(i, f)| {
            if i == 0 {
                f.trim_start_matches('\u{feff}')
            } else {
                f
            }
        })
        .collect();
    if EXPORT_COLUMNS.iter().all(|c| fields.contains(c)) {
        return parse_export(bytes, file);
    }
    let representation = if fields == RATE_COLUMNS {
        Representation::Rate
    } else if fields == INCREMENT_COLUMNS {
        Representation::Increment
    } else {
        return Err(ReplayError::BadHeader {
            file: file.to_string(),
            line: header_line,
            found: fields.join(","),
        });
    };
    let columns = representation.columns();

    let mut data = ReplayData {
        representation,
        t0_s: None,
        samples: Vec::new(),
        nominal_dt_s: f64::NAN,
        rejected: RejectCounts::default(),
        rejected_rows: Vec::new(),
        gaps: Vec::new(),
    };
    // Last accepted row: time and (rates only) the values.
    let mut last: Option<(f64, [f64; 6])> = None;
    // Time of the latest row with a finite, increasing time, accepted or not: an increment
    // row covers only the interval since the row before it, even if that row was rejected.
    let mut last_row_t: Option<f64> = None;
    let reject = |data: &mut ReplayData, line: u64, t_s: f64, reason: RejectReason| {
        match reason {
            RejectReason::NonFinite { .. } => data.rejected.non_finite += 1,
            RejectReason::DuplicateTime => data.rejected.duplicate_time += 1,
            RejectReason::TimeBackwards => data.rejected.time_backwards += 1,
        }
        if data.rejected_rows.len() < MAX_REJECTED_ROWS_KEPT {
            data.rejected_rows.push(RejectedRow { line, t_s, reason });
        }
    };

    while rdr.read_record(&mut rec).map_err(csv_err)? {
        let line = line_ending_before(rdr.position().byte());
        if rec.len() != 7 {
            return Err(ReplayError::ColumnCount {
                file: file.to_string(),
                line,
                found: rec.len(),
            });
        }
        let mut v = [0.0f64; 7];
        for (i, field) in rec.iter().enumerate() {
            v[i] = field.parse::<f64>().map_err(|_| ReplayError::NotANumber {
                file: file.to_string(),
                line,
                column: columns[i],
                value: field.to_string(),
            })?;
        }
        let t = v[0];
        let row_start = last_row_t;
        if t.is_finite() && last_row_t.is_none_or(|lt| t > lt) {
            last_row_t = Some(t);
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            reject(
                &mut data,
                line,
                t,
                RejectReason::NonFinite { column: columns[i] },
            );
            continue;
        }
        let vals = [v[1], v[2], v[3], v[4], v[5], v[6]];
        let Some((t_prev, prev)) = last else {
            data.t0_s = Some(t);
            last = Some((t, vals));
            continue;
        };
        if t == t_prev {
            reject(&mut data, line, t, RejectReason::DuplicateTime);
            continue;
        }
        if t < t_prev {
            reject(&mut data, line, t, RejectReason::TimeBackwards);
            continue;
        }
        let dt_since_accepted = t - t_prev;
        // Rates: the trapezoid spans the rejected rows. Increments: the row's increment
        // covers only (previous row, t]; the time before that is a gap the consumer sees.
        let dt = match (representation, row_start) {
            (Representation::Increment, Some(rs)) if rs > t_prev && rs < t => t - rs,
            _ => dt_since_accepted,
        };
        let (dth, dv) = match representation {
            Representation::Rate => {
                let h = 0.5 * dt;
                (
                    Vector3::new(
                        h * (vals[0] + prev[0]),
                        h * (vals[1] + prev[1]),
                        h * (vals[2] + prev[2]),
                    ),
                    Vector3::new(
                        h * (vals[3] + prev[3]),
                        h * (vals[4] + prev[4]),
                        h * (vals[5] + prev[5]),
                    ),
                )
            }
            Representation::Increment => (
                Vector3::new(vals[0], vals[1], vals[2]),
                Vector3::new(vals[3], vals[4], vals[5]),
            ),
        };
        data.samples.push(ReplaySample {
            t_s: t,
            dt_s: dt,
            delta_angle_body_rad: dth,
            delta_velocity_body_mps: dv,
            line,
        });
        last = Some((t, vals));
    }

    finish_stats(&mut data);
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The export columns read back are columns of the sample's description (what
    /// `navbox export` writes).
    #[test]
    fn the_export_columns_read_are_the_descriptions() {
        let described = navbox_protocol::describe::column_names::<navbox_protocol::ImuSample>();
        for c in EXPORT_COLUMNS {
            assert!(described.iter().any(|d| d == c), "{c} not in {described:?}");
        }
    }

    const RATE_HDR: &str =
        "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2\n";
    const INC_HDR: &str = "t_s,dtheta_x_rad,dtheta_y_rad,dtheta_z_rad,dv_x_mps,dv_y_mps,dv_z_mps\n";

    fn parse(text: &str) -> Result<ReplayData, ReplayError> {
        parse_replay(text.as_bytes(), "imu.csv")
    }

    /// Rows at 1 kHz from `t = k0 * 1e-3`, with `f(t)` giving the 6 values.
    fn rows(k: std::ops::Range<u32>, f: impl Fn(f64) -> [f64; 6]) -> String {
        k.map(|k| {
            let t = k as f64 * 1e-3;
            let v = f(t);
            format!(
                "{t},{},{},{},{},{},{}\n",
                v[0], v[1], v[2], v[3], v[4], v[5]
            )
        })
        .collect()
    }

    /// The trapezoid is exact for a linear rate: increments equal the analytic integral.
    /// An increment row after a rejected one covers only its own interval: the lost
    /// interval stays a gap instead of being silently stretched over this increment.
    #[test]
    fn increment_after_a_rejected_row_covers_only_its_own_interval() {
        let text = format!(
            "{}\n0.000,0,0,0,0,0,0\n0.001,1e-6,0,0,0,0,-0.0098\n0.002,NaN,0,0,0,0,-0.0098\n0.003,1e-6,0,0,0,0,-0.0098\n",
            INCREMENT_COLUMNS.join(",")
        );
        let d = parse(&text).unwrap();
        assert_eq!(d.rejected.non_finite, 1);
        assert_eq!(d.samples.len(), 2);
        assert!((d.samples[1].t_s - 0.003).abs() < 1e-12);
        assert!(
            (d.samples[1].dt_s - 0.001).abs() < 1e-12,
            "{}",
            d.samples[1].dt_s
        );
    }

    #[test]
    fn rate_rows_convert_exactly_on_a_linear_signal() {
        let w = |t: f64| {
            [
                0.1 + 2.0 * t,
                -0.3 * t,
                1e-3,
                9.0 - t,
                0.5 * t,
                -9.8 + 3.0 * t,
            ]
        };
        let text = format!("# linear rates\n{RATE_HDR}{}", rows(0..2001, w));
        let d = parse(&text).unwrap();
        assert_eq!(d.representation, Representation::Rate);
        assert_eq!(d.samples.len(), 2000);
        assert_eq!(d.t0_s, Some(0.0));
        assert!((d.nominal_dt_s - 1e-3).abs() < 1e-15);
        assert!(d.gaps.is_empty() && d.rejected.total() == 0);
        let integral = |t0: f64, t1: f64| {
            let (a, b) = (w(t0), w(t1));
            // Linear: integral = (t1 - t0) * mean of the end values, evaluated independently as
            // c0 (t1 - t0) + c1 (t1^2 - t0^2) / 2.
            let c1: Vec<f64> = (0..6).map(|i| (b[i] - a[i]) / (t1 - t0)).collect();
            let c0: Vec<f64> = (0..6).map(|i| a[i] - c1[i] * t0).collect();
            (0..6)
                .map(|i| c0[i] * (t1 - t0) + c1[i] * (t1 * t1 - t0 * t0) / 2.0)
                .collect::<Vec<f64>>()
        };
        let mut worst = 0.0f64;
        let mut t_prev = 0.0;
        for s in &d.samples {
            let exact = integral(t_prev, s.t_s);
            let got = [
                s.delta_angle_body_rad.x,
                s.delta_angle_body_rad.y,
                s.delta_angle_body_rad.z,
                s.delta_velocity_body_mps.x,
                s.delta_velocity_body_mps.y,
                s.delta_velocity_body_mps.z,
            ];
            for i in 0..6 {
                worst = worst.max((got[i] - exact[i]).abs());
            }
            t_prev = s.t_s;
        }
        println!("rate -> increment, linear signal: max abs error {worst:.2e}");
        assert!(worst < 1e-15, "{worst}");
        // The comment line counts: the header is line 2, the first data row line 3.
        assert_eq!(d.samples[0].line, 4);
    }

    #[test]
    fn increment_rows_are_taken_as_is() {
        let text = format!(
            "{INC_HDR}0.000,9,9,9,9,9,9\n0.001,1e-6,2e-6,3e-6,0,0,-0.0098\n0.002,1,2,3,4,5,6\n"
        );
        let d = parse(&text).unwrap();
        assert_eq!(d.representation, Representation::Increment);
        assert_eq!(d.samples.len(), 2);
        assert_eq!(
            d.samples[0].delta_angle_body_rad,
            Vector3::new(1e-6, 2e-6, 3e-6)
        );
        assert_eq!(
            d.samples[0].delta_velocity_body_mps,
            Vector3::new(0.0, 0.0, -0.0098)
        );
        assert_eq!(
            d.samples[1].delta_velocity_body_mps,
            Vector3::new(4.0, 5.0, 6.0)
        );
        assert!((d.samples[1].dt_s - 1e-3).abs() < 1e-15);
    }

    #[test]
    fn non_numeric_field_names_line_and_column() {
        let mut text = format!("# a comment\n# another\n{RATE_HDR}");
        text += &rows(0..12, |_| [0.0; 6]); // lines 4..=15
        text += "# a comment in the data\n"; // line 16
        text += "0.012,0, abc ,0,0,0,0\n"; // line 17
        let e = parse(&text).unwrap_err();
        assert_eq!(
            e.to_string(),
            "imu.csv:17: column `gyro_y_radps`: not a number: \"abc\""
        );
        assert!(matches!(
            e,
            ReplayError::NotANumber {
                line: 17,
                column: "gyro_y_radps",
                ..
            }
        ));
        // Blank lines, CRLF line ends and a last line without a newline keep the count.
        let text = format!(
            "\r\n# c\r\n{}\r\n\r\n0,0,0,0,0,0,0\r\n\r\n# c\r\n0.001,0,0,0,0,q,0",
            RATE_HDR.trim_end()
        );
        let e = parse(&text).unwrap_err();
        assert_eq!(
            e.to_string(),
            "imu.csv:8: column `accel_y_mps2`: not a number: \"q\""
        );
        let e = parse(&format!("\n\n{}\n0,0,0,0,0,0,0\n", "t_s,a,b,c,d,e,f")).unwrap_err();
        assert!(matches!(e, ReplayError::BadHeader { line: 3, .. }), "{e}");
        let mut raw = format!("{RATE_HDR}0,0,0,0,0,0,0\n").into_bytes();
        raw.extend_from_slice(b"\n# c\n0.001,0,\xff,0,0,0,0\n");
        let e = parse_replay(&raw, "imu.csv").unwrap_err();
        assert!(e.to_string().starts_with("imu.csv:5: invalid utf-8"), "{e}");
        let e = parse(&format!("{INC_HDR}0.0,1,2,3,4,5,\n")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "imu.csv:2: column `dv_z_mps`: not a number: \"\""
        );
    }

    #[test]
    fn wrong_column_count_is_refused() {
        let e = parse(&format!("{RATE_HDR}0.0,0,0,0,0,0,0\n0.001,0,0,0,0,0\n")).unwrap_err();
        assert_eq!(e.to_string(), "imu.csv:3: expected 7 columns, found 6");
        let e = parse(&format!("{RATE_HDR}0.0,0,0,0,0,0,0,0\n")).unwrap_err();
        assert!(
            matches!(
                e,
                ReplayError::ColumnCount {
                    line: 2,
                    found: 8,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn wrong_or_missing_header_is_refused() {
        let e = parse("").unwrap_err();
        assert!(matches!(e, ReplayError::MissingHeader { .. }), "{e}");
        let e = parse("# only a comment\n").unwrap_err();
        assert!(matches!(e, ReplayError::MissingHeader { .. }), "{e}");
        // No header: data first.
        let e = parse("0.0,0,0,0,0,0,0\n").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("imu.csv:1: header: expected `t_s,gyro_x_radps,"),
            "{e}"
        );
        assert!(e.to_string().ends_with("found `0.0,0,0,0,0,0,0`"), "{e}");
        // Mixed / misspelt / reordered header.
        for h in [
            "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,dv_x_mps,dv_y_mps,dv_z_mps",
            "t,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2",
            "t_s,gyro_y_radps,gyro_x_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2",
        ] {
            let e = parse(&format!("{h}\n0,0,0,0,0,0,0\n")).unwrap_err();
            assert!(matches!(e, ReplayError::BadHeader { line: 1, .. }), "{e}");
        }
        // Spaces around names are fine.
        assert!(parse("t_s, gyro_x_radps ,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2\n").is_ok());
    }

    #[test]
    fn non_finite_duplicate_and_backwards_rows_are_rejected_and_counted() {
        let text = format!(
            "{RATE_HDR}\
             0.000,1,1,1,1,1,1\n\
             0.001,1,1,1,1,1,1\n\
             0.002,NaN,1,1,1,1,1\n\
             0.002,1,1,1,1,1,inf\n\
             0.002,1,1,1,1,1,1\n\
             0.002,1,1,1,1,1,1\n\
             0.0015,1,1,1,1,1,1\n\
             nan,1,1,1,1,1,1\n\
             0.003,1,1,1,1,1,1\n"
        );
        let d = parse(&text).unwrap();
        assert_eq!(
            d.rejected,
            RejectCounts {
                non_finite: 3,
                duplicate_time: 1,
                time_backwards: 1
            }
        );
        let reasons: Vec<(u64, RejectReason)> =
            d.rejected_rows.iter().map(|r| (r.line, r.reason)).collect();
        assert_eq!(
            reasons,
            vec![
                (
                    4,
                    RejectReason::NonFinite {
                        column: "gyro_x_radps"
                    }
                ),
                (
                    5,
                    RejectReason::NonFinite {
                        column: "accel_z_mps2"
                    }
                ),
                (7, RejectReason::DuplicateTime),
                (8, RejectReason::TimeBackwards),
                (9, RejectReason::NonFinite { column: "t_s" }),
            ]
        );
        assert_eq!(d.rejected_rows[2].reason.to_string(), "duplicate time");
        // Accepted: 0.001, 0.002 (line 6), 0.003; nothing non-finite reaches the output.
        let t: Vec<f64> = d.samples.iter().map(|s| s.t_s).collect();
        assert_eq!(t, vec![0.001, 0.002, 0.003]);
        for s in &d.samples {
            assert!(
                s.delta_angle_body_rad
                    .iter()
                    .chain(s.delta_velocity_body_mps.iter())
                    .all(|x| x.is_finite())
            );
            assert!(s.dt_s > 0.0);
        }
        assert!(d.gaps.is_empty());
    }

    /// Gaps against the nominal period: counted with their total and longest duration,
    /// exactly 1.5 periods is not one, the first sample opens none.
    #[test]
    fn the_gap_counter_counts_intervals_beyond_one_and_a_half_periods() {
        // 166.667 Hz: 6 ms nominal.
        let mut g = GapCounter::new(6_000_000);
        let times_ms = [6, 12, 18, 27, 33, 233, 239, 251];
        let gaps: Vec<Option<u64>> = times_ms.iter().map(|t| g.observe(t * 1_000_000)).collect();
        assert_eq!(
            gaps,
            vec![
                None,
                None,
                None,
                None,
                None,
                Some(200_000_000),
                None,
                Some(12_000_000)
            ]
        );
        assert_eq!(g.gaps, 2);
        assert_eq!(g.total_ns, 212_000_000);
        assert_eq!(
            (g.longest_ns, g.longest_end_ns),
            (200_000_000, Some(233_000_000))
        );
        // 9.000001 ms is one.
        let mut g = GapCounter::new(6_000_000);
        g.observe(0);
        assert_eq!(g.observe(9_000_001), Some(9_000_001));
    }

    #[test]
    fn gaps_are_counted_and_reported() {
        let mut text = INC_HDR.to_string();
        text += &rows(0..100, |_| [0.0; 6]);
        text += &rows(102..200, |_| [0.0; 6]); // 0.099 -> 0.102: 3 intervals
        text += &rows(201..203, |_| [0.0; 6]); // 0.199 -> 0.201: 2 intervals
        let d = parse(&text).unwrap();
        assert!((d.nominal_dt_s - 1e-3).abs() < 1e-12);
        assert_eq!(d.gaps.len(), 2);
        assert!((d.gaps[0].t_s - 0.102).abs() < 1e-12 && (d.gaps[0].dt_s - 3e-3).abs() < 1e-12);
        assert_eq!(d.gaps[0].line, 102);
        assert!((d.gaps[1].dt_s - 2e-3).abs() < 1e-12);
        assert_eq!(d.samples.len(), 99 + 98 + 2);
        // 1.4 intervals is not a gap.
        let d = parse(&format!(
            "{INC_HDR}0,0,0,0,0,0,0\n0.001,0,0,0,0,0,0\n0.002,0,0,0,0,0,0\n0.0034,0,0,0,0,0,0\n"
        ))
        .unwrap();
        assert!(d.gaps.is_empty());
    }

    #[test]
    fn read_replay_from_a_file() {
        let tmp = tempfile::Builder::new()
            .prefix("navbox-replay-test-")
            .tempdir()
            .unwrap();
        let path = tmp.path().join("replay.csv");
        std::fs::write(
            &path,
            format!("{RATE_HDR}0.0,0,0,0,0,0,0\n0.001,x,0,0,0,0,0\n"),
        )
        .unwrap();
        let e = read_replay(&path).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "{}:3: column `gyro_x_radps`: not a number: \"x\"",
                path.display()
            )
        );
        std::fs::write(
            &path,
            format!("{RATE_HDR}0.0,0,0,0,0,0,-9.8\n0.001,0,0,0,0,0,-9.8\n"),
        )
        .unwrap();
        let d = read_replay(&path).unwrap();
        assert!((d.samples[0].delta_velocity_body_mps.z + 9.8e-3).abs() < 1e-15);
        std::fs::remove_file(&path).unwrap();
        let e = read_replay(&path).unwrap_err();
        assert!(matches!(e, ReplayError::Io { .. }), "{e}");
    }
}
