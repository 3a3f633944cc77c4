//! A raw IMU log with its RTKLIB time-tag file (`str2str -t` / `.tag`) to navbox's rate CSV
//! (`navbox import-imu`).
//!
//! The `.tag` file: a 64-byte header (`TIMETAG RTKLIB ...`, the host tick at the start in
//! its last 4 bytes), the start time as a `u32` of seconds since 1970-01-01 (GPST) and an
//! `f64` fraction, then `(tick_ms: u32, file_pos: u32)` pairs, little-endian: the host's
//! millisecond tick since the start when the bytes up to `file_pos` had been received.
//!
//! The log: one sample per line, comma-separated, with the IMU's own millisecond tick
//! counter in one column (`--columns` names them). Each sample is timed by **its own
//! tick**, anchored to GPST by the tag: for every tag pair, the last whole line received
//! before its `file_pos` gives `host_time - tick / 1000`, and the smallest of these (the
//! least-delayed receipt) is the offset. A sample is thus never later than its receipt;
//! `latency_s` says how long before its earliest receipt a sample was taken (default 0).
//! The receipt delays (min, median, max) and the drift of the tick clock against the host
//! (the slope of the least delays, per 10 s window) are reported.
//!
//! A log whose tag positions run past its end by one byte per line was written with CRLF
//! line ends and has lost its CRs (a copy through a text-mode tool): detected and
//! accounted for, and said so.
//!
//! The values are written as they are in the log (in the log's units: declare them with
//! `replay.imu.gyro_unit` / `accel_unit`); a line that is truncated or not numbers is
//! skipped and counted (a raw log's first and last lines often are), a tick that does not
//! increase is skipped and counted.

use std::path::Path;

/// GPS time zero (1980-01-06) in seconds since 1970-01-01.
const GPS_EPOCH_UNIX_S: f64 = 315_964_800.0;
const SECONDS_PER_WEEK: f64 = 604_800.0;
const HEADER_BYTES: usize = 64;

/// Errors, each naming the file (and the line or byte where there is one).
#[derive(Debug, thiserror::Error)]
pub enum TagImportError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}: {problem}")]
    Format { file: String, problem: String },
}

/// The log's columns: where the gyro, accelerometer and tick are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Columns {
    pub gyro: [usize; 3],
    pub accel: [usize; 3],
    pub tick_ms: usize,
    pub count: usize,
}

impl std::str::FromStr for Columns {
    type Err = String;
    /// Comma-separated names, one per column of the log: `ax,ay,az,gx,gy,gz,tick_ms`;
    /// `-` for a column to ignore.
    fn from_str(s: &str) -> Result<Self, String> {
        let names: Vec<&str> = s.split(',').map(str::trim).collect();
        let find = |n: &str| {
            names.iter().position(|x| *x == n).ok_or_else(|| {
                format!("--columns {s}: no column `{n}` (need ax, ay, az, gx, gy, gz, tick_ms)")
            })
        };
        for n in &names {
            if !matches!(
                *n,
                "ax" | "ay" | "az" | "gx" | "gy" | "gz" | "tick_ms" | "-"
            ) {
                return Err(format!("--columns {s}: unknown column name `{n}`"));
            }
        }
        Ok(Columns {
            gyro: [find("gx")?, find("gy")?, find("gz")?],
            accel: [find("ax")?, find("ay")?, find("az")?],
            tick_ms: find("tick_ms")?,
            count: names.len(),
        })
    }
}

/// One sample: `(t_s or tick_ms, gyro xyz, accel xyz)`, in the log's units.
pub type Sample = (f64, [f64; 3], [f64; 3]);

/// What the import found.
#[derive(Debug, Clone, PartialEq)]
pub struct TagImport {
    /// `(t_s, gyro xyz, accel xyz)` in scenario time and the log's units.
    pub samples: Vec<Sample>,
    /// Lines skipped: truncated or not numbers; ticks not increasing.
    pub bad_lines: usize,
    pub non_increasing_ticks: usize,
    /// Receipt delay after the sample's tick-time, s: min (0 + latency by construction),
    /// median, max.
    pub receipt_delay_s: [f64; 3],
    /// Drift of the tick clock against the host, parts per million (the slope of the
    /// least receipt delays over the log).
    pub tick_drift_ppm: f64,
    /// The log's CRs were lost (see the module documentation).
    pub crlf_restored: bool,
    pub tag_pairs: usize,
}

fn read(path: &Path) -> Result<Vec<u8>, TagImportError> {
    std::fs::read(path).map_err(|source| TagImportError::Io {
        file: path.display().to_string(),
        source,
    })
}

/// Imports `log` timed by `tag` (see the module documentation); times become scenario
/// time with the scenario's start (`start_gps_week`, `start_gps_tow_s`).
pub fn import(
    log: &Path,
    tag: &Path,
    columns: Columns,
    latency_s: f64,
    start_gps_week: u32,
    start_gps_tow_s: f64,
) -> Result<TagImport, TagImportError> {
    let tag_file = tag.display().to_string();
    let log_file = log.display().to_string();
    let fmt = |file: &str, problem: String| TagImportError::Format {
        file: file.to_string(),
        problem,
    };
    let t = read(tag)?;
    if t.len() < HEADER_BYTES + 12 || !t.starts_with(b"TIMETAG RTKLIB") {
        return Err(fmt(
            &tag_file,
            "not an RTKLIB time-tag file (no `TIMETAG RTKLIB` header)".into(),
        ));
    }
    let u32_at = |o: usize| u32::from_le_bytes([t[o], t[o + 1], t[o + 2], t[o + 3]]);
    // The tag's start in scenario time, formed from whole seconds first (no 1e9-s sums).
    let start_s = (u32_at(HEADER_BYTES) as f64
        - GPS_EPOCH_UNIX_S
        - start_gps_week as f64 * SECONDS_PER_WEEK
        - start_gps_tow_s)
        + f64::from_le_bytes(
            t[HEADER_BYTES + 4..HEADER_BYTES + 12]
                .try_into()
                .expect("8 bytes"),
        );
    let body = &t[HEADER_BYTES + 12..];
    if body.len() % 8 != 0 {
        return Err(fmt(
            &tag_file,
            format!(
                "{} bytes of pairs: not whole (tick, position) pairs",
                body.len()
            ),
        ));
    }
    let pairs: Vec<(u32, u32)> = body
        .chunks_exact(8)
        .map(|c| {
            (
                u32::from_le_bytes([c[0], c[1], c[2], c[3]]),
                u32::from_le_bytes([c[4], c[5], c[6], c[7]]),
            )
        })
        .collect();
    if pairs.is_empty() {
        return Err(fmt(&tag_file, "no time tags".into()));
    }
    let raw = read(log)?;
    let text = String::from_utf8_lossy(&raw);
    let lines: Vec<&str> = text.split('\n').collect();
    // Byte position just past each line as written (LF, or CRLF whose CRs were lost).
    let last_pos = pairs.iter().map(|p| p.1).max().unwrap_or(0) as usize;
    let crlf_restored = last_pos > raw.len();
    if crlf_restored && last_pos > raw.len() + lines.len() {
        return Err(fmt(
            &tag_file,
            format!(
                "time tags reach byte {last_pos} of a {}-byte log ({}): another log's tags?",
                raw.len(),
                log_file
            ),
        ));
    }
    let mut ends = Vec::with_capacity(lines.len());
    let mut pos = 0usize;
    for l in &lines {
        pos += l.len() + 1 + usize::from(crlf_restored && !l.ends_with('\r'));
        ends.push(pos);
    }
    // Parse the lines.
    let mut parsed: Vec<Option<Sample>> = Vec::with_capacity(lines.len());
    let mut bad_lines = 0;
    let mut non_increasing_ticks = 0;
    let mut last_tick = f64::NEG_INFINITY;
    for l in &lines {
        let l = l.trim_end_matches('\r');
        if l.trim().is_empty() {
            parsed.push(None);
            continue;
        }
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        let num = |i: usize| {
            f.get(i)
                .and_then(|x| x.parse::<f64>().ok())
                .filter(|v| v.is_finite())
        };
        let row = (f.len() == columns.count)
            .then(|| {
                Some((
                    num(columns.tick_ms)?,
                    [
                        num(columns.gyro[0])?,
                        num(columns.gyro[1])?,
                        num(columns.gyro[2])?,
                    ],
                    [
                        num(columns.accel[0])?,
                        num(columns.accel[1])?,
                        num(columns.accel[2])?,
                    ],
                ))
            })
            .flatten();
        match row {
            None => {
                bad_lines += 1;
                parsed.push(None);
            }
            Some(r) if r.0 <= last_tick => {
                non_increasing_ticks += 1;
                parsed.push(None);
            }
            Some(r) => {
                last_tick = r.0;
                parsed.push(Some(r));
            }
        }
    }
    // Receipt: for each pair, the last whole sample line ending at or before its position.
    let mut delays: Vec<(f64, f64)> = Vec::with_capacity(pairs.len());
    for &(tick, fpos) in &pairs {
        let k = ends.partition_point(|&e| e <= fpos as usize);
        if let Some(j) = (0..k).rev().find(|&j| parsed[j].is_some()) {
            let host = tick as f64 * 1e-3;
            let sample = parsed[j].expect("some").0 * 1e-3;
            delays.push((host, host - sample));
        }
    }
    if delays.is_empty() {
        return Err(fmt(
            &log_file,
            "no sample line before any time tag: the tags are not of this log?".into(),
        ));
    }
    let offset = delays.iter().map(|d| d.1).fold(f64::INFINITY, f64::min);
    let mut rel: Vec<f64> = delays.iter().map(|d| d.1 - offset).collect();
    rel.sort_by(f64::total_cmp);
    let receipt_delay_s = [
        rel[0] + latency_s,
        rel[rel.len() / 2] + latency_s,
        rel[rel.len() - 1] + latency_s,
    ];
    // Drift: the least delay of each 10-s window of host time, fitted by least squares.
    let mut mins: std::collections::BTreeMap<i64, (f64, f64)> = Default::default();
    for &(h, d) in &delays {
        let e = mins.entry((h / 10.0).floor() as i64).or_insert((h, d));
        if d < e.1 {
            *e = (h, d);
        }
    }
    let pts: Vec<(f64, f64)> = mins.into_values().collect();
    let tick_drift_ppm = if pts.len() >= 3 {
        let n = pts.len() as f64;
        let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
        let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
        let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        if sxx > 0.0 { -sxy / sxx * 1e6 } else { 0.0 }
    } else {
        0.0
    };
    let samples = parsed
        .into_iter()
        .flatten()
        .map(|(tick, g, a)| (start_s + (tick * 1e-3 + offset) - latency_s, g, a))
        .collect();
    Ok(TagImport {
        samples,
        bad_lines,
        non_increasing_ticks,
        receipt_delay_s,
        tick_drift_ppm,
        crlf_restored,
        tag_pairs: pairs.len(),
    })
}

/// Writes the import as navbox's rate CSV (values in the log's units), atomically.
pub fn write_csv(path: &Path, imp: &TagImport) -> Result<(), navbox_common::fsutil::FileError> {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(imp.samples.len() * 80);
    s.push_str(
        "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2\n",
    );
    for (t, g, a) in &imp.samples {
        let _ = writeln!(
            s,
            "{t:.6},{},{},{},{},{},{}",
            g[0], g[1], g[2], a[0], a[1], a[2]
        );
    }
    navbox_common::fsutil::write_atomic(path, s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A log of `n` samples every 6 ms from tick 1000 and its tag: each line received 15 ms
    /// (plus 0..5 ms) after its tick, the host clock started at tick 990.
    fn files(dir: &Path, crlf_lost: bool) -> (std::path::PathBuf, std::path::PathBuf) {
        let mut log = String::from("0.1,0.2,1.0,0.5\n"); // truncated first line
        let mut ends = Vec::new();
        let mut pos = log.len() + usize::from(crlf_lost);
        for k in 0..400u32 {
            let l = format!(
                "0.01,0.02,1.0,{},0.0,0.1,{}\n",
                k as f64 * 0.1,
                1000 + 6 * k
            );
            pos += l.len() + usize::from(crlf_lost);
            ends.push((1000 + 6 * k, pos));
            log.push_str(&l);
        }
        let mut tag = Vec::new();
        tag.extend_from_slice(b"TIMETAG RTKLIB EX");
        tag.resize(HEADER_BYTES, 0);
        tag.extend_from_slice(&1_756_402_240u32.to_le_bytes());
        tag.extend_from_slice(&0.5f64.to_le_bytes());
        for (i, (tick, pos)) in ends.iter().enumerate().step_by(3) {
            let host = tick - 990 + 15 + ((i / 3) as u32 % 6);
            tag.extend_from_slice(&host.to_le_bytes());
            tag.extend_from_slice(&(*pos as u32).to_le_bytes());
        }
        let (l, t) = (dir.join("imu.csv"), dir.join("imu.csv.tag"));
        std::fs::write(&l, log).unwrap();
        std::fs::write(&t, tag).unwrap();
        (l, t)
    }

    #[test]
    fn samples_are_timed_by_their_tick_and_anchored_at_the_least_delayed_receipt() {
        for crlf_lost in [false, true] {
            let tmp = tempfile::Builder::new()
                .prefix(&format!("navbox-tag-{crlf_lost}-"))
                .tempdir()
                .unwrap();
            let (l, t) = files(tmp.path(), crlf_lost);
            let cols: Columns = "ax,ay,az,gx,gy,gz,tick_ms".parse().unwrap();
            // Scenario start = the tag's start time (1756402240.5 s since 1970, GPST).
            let s = 1_756_402_240.0 - GPS_EPOCH_UNIX_S;
            let week = (s / SECONDS_PER_WEEK).floor();
            let tow = s - week * SECONDS_PER_WEEK + 0.5;
            let imp = import(&l, &t, cols, 0.0, week as u32, tow).unwrap();
            assert_eq!(imp.crlf_restored, crlf_lost);
            assert_eq!(imp.samples.len(), 400);
            assert_eq!(imp.bad_lines, 1, "the truncated first line");
            // host(tick) = tick - 990 + 15 ms at the least: sample k at (10 + 15 + 6 k) ms.
            for (k, (ts, g, a)) in imp.samples.iter().enumerate().step_by(50) {
                assert!((ts - (0.025 + 0.006 * k as f64)).abs() < 1e-9, "{k}: {ts}");
                assert_eq!(g[0], k as f64 * 0.1);
                assert_eq!(a[2], 1.0);
            }
            assert!(imp.receipt_delay_s[0].abs() < 1e-12);
            assert!((imp.receipt_delay_s[2] - 0.005).abs() < 1e-9);
            assert!(imp.tick_drift_ppm.abs() < 100.0, "{}", imp.tick_drift_ppm);
        }
    }

    #[test]
    fn bad_columns_and_foreign_tags_are_named() {
        assert!(
            "ax,ay,az,gx,gy,tick_ms"
                .parse::<Columns>()
                .unwrap_err()
                .contains("gz")
        );
        assert!(
            "ax,ay,az,gx,gy,gz,tick"
                .parse::<Columns>()
                .unwrap_err()
                .contains("tick")
        );
        let tmp = tempfile::Builder::new()
            .prefix("navbox-tag-bad-")
            .tempdir()
            .unwrap();
        let (l, t) = files(tmp.path(), false);
        std::fs::write(&l, "0.01,0.02,1.0,0,0,0.1,1000\n").unwrap();
        let cols: Columns = "ax,ay,az,gx,gy,gz,tick_ms".parse().unwrap();
        let e = import(&l, &t, cols, 0.0, 2381, 0.0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("imu.csv.tag") && e.contains("another log"),
            "{e}"
        );
        std::fs::write(&t, b"not a tag").unwrap();
        let e = import(&l, &t, cols, 0.0, 2381, 0.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("TIMETAG"), "{e}");
    }
}
