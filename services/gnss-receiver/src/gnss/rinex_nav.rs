//! RINEX navigation files: 2.10/2.11 GPS (`N`) and GLONASS (`G`), and 3.x (`N`, GPS/GLONASS/
//! mixed; records of other systems are skipped). Fixed-column parsing per the RINEX 2.11 and
//! 3.04 format tables; Fortran `D` exponents accepted. GLONASS kilometre values become metres
//! here, at this one boundary.
//!
//! Ephemeris selection ([`NavData::gps_ephemeris`], [`NavData::glonass_ephemeris`]): the record
//! whose reference epoch is nearest to the requested time, if within the validity window;
//! an unhealthy nearest record is an explicit [`EphemerisError::Unhealthy`], never skipped
//! silently in favour of an older healthy one.

use super::glonass_eph::GloEphemeris;
use super::gps_eph::GpsEphemeris;
use super::rinex::{
    RinexError, RinexErrorKind, Src, check_epoch, full_year, header_label, read_text, rinex_header,
};
use super::time::{GpsTime, gps_minus_utc_s};
use super::{GnssSystem, SatId};
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::path::Path;
use thiserror::Error;

/// Validity half-window of a GPS ephemeris around toe, s: the 4-hour curve fit of IS-GPS-200
/// 20.3.4.4 gives +-2 h; a 5-minute margin accepts the usual upload jitter of toe.
pub const GPS_VALIDITY_S: f64 = 7200.0 + 300.0;
/// Validity half-window of a GLONASS ephemeris around tb, s: records are every 30 min, so
/// +-15 min covers every instant; a 5-minute margin bridges one late record.
pub const GLO_VALIDITY_S: f64 = 900.0 + 300.0;

/// Navigation file header contents that the PVT uses.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NavHeader {
    /// RINEX version, e.g. 2.10, 3.04.
    pub version: f64,
    /// Klobuchar alpha_0..3 (s, s/semicircle, s/semicircle^2, s/semicircle^3).
    pub ion_alpha: Option<[f64; 4]>,
    /// Klobuchar beta_0..3 (s, s/semicircle, ...).
    pub ion_beta: Option<[f64; 4]>,
    /// GPS-UTC leap seconds from the LEAP SECONDS line.
    pub leap_seconds: Option<i32>,
}

/// Parsed navigation data of one or more files.
#[derive(Debug, Clone, Default)]
pub struct NavData {
    pub header: NavHeader,
    /// GPS records by PRN, sorted by toe.
    pub gps: BTreeMap<u8, Vec<GpsEphemeris>>,
    /// GLONASS records by slot, sorted by tb.
    pub glonass: BTreeMap<u8, Vec<GloEphemeris>>,
}

/// Why no ephemeris is usable for a satellite at an epoch.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EphemerisError {
    #[error("{sat}: no ephemeris in the navigation data")]
    NotInFile { sat: SatId },
    #[error(
        "{sat}: nearest ephemeris reference epoch is {nearest_dt_s:.0} s from the requested time, outside the +-{window_s:.0} s validity window"
    )]
    Stale {
        sat: SatId,
        /// Requested time minus nearest reference epoch, s.
        nearest_dt_s: f64,
        window_s: f64,
    },
    #[error("{sat}: ephemeris flagged unhealthy (health {health:#x})")]
    Unhealthy { sat: SatId, health: u32 },
}

impl NavData {
    /// The broadcast Klobuchar coefficients (alpha, beta) of the files read: `None` when no
    /// file carries both `ION ALPHA` and `ION BETA` (RINEX 2) or `IONOSPHERIC CORR` GPSA and
    /// GPSB (RINEX 3), or when they are all zero (some converters write zeros for
    /// "unknown"). The caller decides the fallback (see `SppOptions::klobuchar_fallback`).
    pub fn klobuchar(&self) -> Option<([f64; 4], [f64; 4])> {
        match (self.header.ion_alpha, self.header.ion_beta) {
            (Some(a), Some(b)) if a.iter().chain(&b).any(|x| *x != 0.0) => Some((a, b)),
            _ => None,
        }
    }

    /// Adds another file's records (e.g. a GLONASS `.g` to a GPS `.n`); header values already
    /// present are kept, missing ones are taken from `other`.
    pub fn merge(&mut self, other: NavData) {
        let h = &mut self.header;
        h.ion_alpha = h.ion_alpha.or(other.header.ion_alpha);
        h.ion_beta = h.ion_beta.or(other.header.ion_beta);
        h.leap_seconds = h.leap_seconds.or(other.header.leap_seconds);
        for (prn, v) in other.gps {
            self.gps.entry(prn).or_default().extend(v);
        }
        for (slot, v) in other.glonass {
            self.glonass.entry(slot).or_default().extend(v);
        }
        self.sort_dedup();
    }

    fn sort_dedup(&mut self) {
        for v in self.gps.values_mut() {
            v.sort_by(|a, b| a.toe.diff_s(b.toe).total_cmp(&0.0));
            v.dedup_by(|a, b| a.toe == b.toe && a.iode == b.iode);
        }
        for v in self.glonass.values_mut() {
            v.sort_by(|a, b| a.tb.diff_s(b.tb).total_cmp(&0.0));
            v.dedup_by(|a, b| a.tb == b.tb);
        }
    }

    /// The GPS ephemeris for `prn` with the toe nearest to `t` (GPS time), within
    /// `window_s` (use [`GPS_VALIDITY_S`]; a longer fit interval widens it).
    pub fn gps_ephemeris(
        &self,
        prn: u8,
        t: GpsTime,
        window_s: f64,
    ) -> Result<&GpsEphemeris, EphemerisError> {
        select(SatId::gps(prn), self.gps.get(&prn), |e| {
            (
                t.diff_s(e.toe),
                window_s.max(e.fit_interval_h * 1800.0),
                e.health,
            )
        })
    }

    /// The GLONASS ephemeris for `slot` with the tb nearest to `t` (GPS time), within
    /// `window_s` (use [`GLO_VALIDITY_S`]).
    pub fn glonass_ephemeris(
        &self,
        slot: u8,
        t: GpsTime,
        window_s: f64,
    ) -> Result<&GloEphemeris, EphemerisError> {
        select(SatId::glonass(slot), self.glonass.get(&slot), |e| {
            (t.diff_s(e.tb), window_s, e.health)
        })
    }

    /// Whether any record of `system` is valid (by its window, health ignored) at `t`.
    pub fn covers(&self, system: GnssSystem, t: GpsTime) -> bool {
        match system {
            GnssSystem::Gps => self
                .gps
                .values()
                .flatten()
                .any(|e| t.diff_s(e.toe).abs() <= GPS_VALIDITY_S.max(e.fit_interval_h * 1800.0)),
            GnssSystem::Glonass => self
                .glonass
                .values()
                .flatten()
                .any(|e| t.diff_s(e.tb).abs() <= GLO_VALIDITY_S),
        }
    }

    /// Earliest and latest reference epochs of `system`'s records.
    pub fn span(&self, system: GnssSystem) -> Option<(GpsTime, GpsTime)> {
        let ts: Vec<GpsTime> = match system {
            GnssSystem::Gps => self.gps.values().flatten().map(|e| e.toe).collect(),
            GnssSystem::Glonass => self.glonass.values().flatten().map(|e| e.tb).collect(),
        };
        let first = ts
            .iter()
            .copied()
            .reduce(|a, b| if b < a { b } else { a })?;
        let last = ts
            .iter()
            .copied()
            .reduce(|a, b| if b > a { b } else { a })?;
        Some((first, last))
    }
}

/// The record nearest in time, if within its validity window and healthy. `info` gives a
/// record's (time offset from the epoch wanted, s; validity window, s; health word).
fn select<T>(
    sat: SatId,
    recs: Option<&Vec<T>>,
    info: impl Fn(&T) -> (f64, f64, u32),
) -> Result<&T, EphemerisError> {
    let recs = recs
        .filter(|v| !v.is_empty())
        .ok_or(EphemerisError::NotInFile { sat })?;
    let best = nearest(recs, |e| info(e).0);
    let (dt, window_s, health) = info(best);
    if dt.abs() > window_s {
        return Err(EphemerisError::Stale {
            sat,
            nearest_dt_s: dt,
            window_s,
        });
    }
    if health != 0 {
        return Err(EphemerisError::Unhealthy { sat, health });
    }
    Ok(best)
}

fn nearest<T>(recs: &[T], dt: impl Fn(&T) -> f64) -> &T {
    let mut best = &recs[0];
    for r in recs {
        if dt(r).abs() < dt(best).abs() {
            best = r;
        }
    }
    best
}

/// Reads and parses a navigation file.
pub fn read_nav(path: &Path) -> Result<NavData, RinexError> {
    let text = read_text(path)?;
    parse_nav(&text, &path.display().to_string())
}

/// File types a navigation header may declare.
#[derive(Debug, Clone, Copy, PartialEq)]
enum NavKind {
    /// RINEX 2 GPS.
    Gps2,
    /// RINEX 2 GLONASS.
    Glo2,
    /// RINEX 3 (any system; each record names its own).
    V3,
}

/// Parses the text of a navigation file; `file` names it in errors.
pub fn parse_nav(text: &str, file: &str) -> Result<NavData, RinexError> {
    let src = Src { file };
    let lines: Vec<&str> = text.lines().collect();
    let (version, file_type, end) = rinex_header(&src, &lines)?;
    let kind = match (version.floor() as i64, file_type) {
        (2, 'N') => NavKind::Gps2,
        (2, 'G') => NavKind::Glo2,
        (3, 'N') => NavKind::V3,
        (_, t) => {
            return Err(src.err(
                1,
                "RINEX VERSION / TYPE: file type",
                RinexErrorKind::BadHeader(format!(
                    "file type {t:?} is not a GPS/GLONASS navigation file"
                )),
            ));
        }
    };

    let mut nav = NavData {
        header: NavHeader {
            version,
            ..Default::default()
        },
        ..Default::default()
    };
    for (k, l) in lines.iter().enumerate().take(end).skip(1) {
        let ln = k + 1;
        match header_label(l) {
            "ION ALPHA" => nav.header.ion_alpha = Some(four(&src, l, ln, 2, "ION ALPHA")?),
            "ION BETA" => nav.header.ion_beta = Some(four(&src, l, ln, 2, "ION BETA")?),
            "IONOSPHERIC CORR" => match Src::cols(l, 0, 4) {
                "GPSA" => {
                    nav.header.ion_alpha = Some(four(&src, l, ln, 5, "IONOSPHERIC CORR GPSA")?)
                }
                "GPSB" => {
                    nav.header.ion_beta = Some(four(&src, l, ln, 5, "IONOSPHERIC CORR GPSB")?)
                }
                _ => {}
            },
            "LEAP SECONDS" => {
                nav.header.leap_seconds = Some(src.i64(l, ln, 0, 6, "LEAP SECONDS")? as i32);
            }
            _ => {}
        }
    }
    let mut i = end + 1;
    while i < lines.len() {
        let l = lines[i];
        if l.trim().is_empty() {
            i += 1;
            continue;
        }
        let ln = i + 1;
        match kind {
            NavKind::Gps2 => {
                let body = record_lines(&src, &lines, i, 7, 3, "GPS")?;
                let e = parse_gps(&src, &body, ln, false)?;
                nav.gps.entry(e.prn).or_default().push(e);
                i += 8;
            }
            NavKind::Glo2 => {
                let body = record_lines(&src, &lines, i, 3, 3, "GLONASS")?;
                let e = parse_glo(&src, &body, ln, false, nav.header.leap_seconds)?;
                nav.glonass.entry(e.slot).or_default().push(e);
                i += 4;
            }
            NavKind::V3 => {
                let sys = l.chars().next().unwrap_or(' ');
                let n_cont = match sys {
                    'G' | 'E' | 'C' | 'J' | 'I' => 7,
                    'R' | 'S' => 3,
                    other => {
                        return Err(src.err(
                            ln,
                            "satellite system",
                            RinexErrorKind::BadValue(format!("unknown system letter {other:?}")),
                        ));
                    }
                };
                let body = record_lines(&src, &lines, i, n_cont, 4, &sys.to_string())?;
                i += n_cont + 1;
                // RINEX 3.05 adds a fourth GLONASS continuation line (status flags etc.).
                if sys == 'R' && i < lines.len() && is_continuation(lines[i], 4) {
                    i += 1;
                }
                match sys {
                    'G' => {
                        let e = parse_gps(&src, &body, ln, true)?;
                        nav.gps.entry(e.prn).or_default().push(e);
                    }
                    'R' => {
                        let e = parse_glo(&src, &body, ln, true, nav.header.leap_seconds)?;
                        nav.glonass.entry(e.slot).or_default().push(e);
                    }
                    _ => {}
                }
            }
        }
    }
    nav.sort_dedup();
    Ok(nav)
}

fn four(
    src: &Src<'_>,
    l: &str,
    ln: usize,
    start: usize,
    field: &str,
) -> Result<[f64; 4], RinexError> {
    let mut out = [0.0; 4];
    for (k, o) in out.iter_mut().enumerate() {
        let a = start + 12 * k;
        *o = src.f64(l, ln, a, a + 12, &format!("{field}[{k}]"))?;
    }
    Ok(out)
}

/// A continuation line starts with `indent` blanks and is not blank.
fn is_continuation(l: &str, indent: usize) -> bool {
    l.len() > indent && l.as_bytes()[..indent].iter().all(|&b| b == b' ')
}

/// The first line of a record at `start` and its `n_cont` continuation lines, or a
/// truncated-record error naming the line where the next record or the end of file came.
fn record_lines<'a>(
    src: &Src<'_>,
    lines: &[&'a str],
    start: usize,
    n_cont: usize,
    indent: usize,
    what: &str,
) -> Result<Vec<&'a str>, RinexError> {
    let mut body = vec![lines[start]];
    for k in 1..=n_cont {
        let idx = start + k;
        match lines.get(idx) {
            Some(l) if is_continuation(l, indent) => body.push(l),
            found => {
                let (line, how) = match found {
                    Some(_) => (idx + 1, "a new record starts"),
                    None => (lines.len(), "the file ends"),
                };
                return Err(src.err(
                    line,
                    &format!("broadcast orbit line {k}"),
                    RinexErrorKind::TruncatedRecord(format!(
                        "{what} record of line {} has {} of {} lines when {how}",
                        start + 1,
                        k,
                        n_cont + 1
                    )),
                ));
            }
        }
    }
    Ok(body)
}

/// Reads the four D19.12 fields of continuation line `k` (1-based) starting at column
/// `start`; blank fields are `None`.
fn orbit_fields(
    src: &Src<'_>,
    body: &[&str],
    ln0: usize,
    k: usize,
    start: usize,
    names: [&str; 4],
) -> Result<[Option<f64>; 4], RinexError> {
    let mut out = [None; 4];
    for (j, o) in out.iter_mut().enumerate() {
        if names[j] == "spare" {
            continue;
        }
        let a = start + 19 * j;
        *o = src.opt_f64(body[k], ln0 + k, a, a + 19, names[j])?;
    }
    Ok(out)
}

fn required(src: &Src<'_>, v: Option<f64>, ln: usize, name: &str) -> Result<f64, RinexError> {
    v.ok_or_else(|| src.err(ln, name, RinexErrorKind::BadValue("blank".into())))
}

const GPS_ORBIT_NAMES: [[&str; 4]; 7] = [
    ["IODE", "Crs", "Delta n", "M0"],
    ["Cuc", "e", "Cus", "sqrt(A)"],
    ["Toe", "Cic", "OMEGA0", "Cis"],
    ["i0", "Crc", "omega", "OMEGA DOT"],
    ["IDOT", "codes on L2", "GPS week", "L2 P flag"],
    ["SV accuracy", "SV health", "TGD", "IODC"],
    ["transmission time", "fit interval", "spare", "spare"],
];

/// The first line of a navigation record: the satellite number and the epoch, whose columns
/// differ between RINEX 2 and 3, then three clock fields starting at `clock_col`. The
/// broadcast-orbit lines that follow are indented by `orbit_indent`.
struct RecordEpoch {
    number: i64,
    year: i32,
    month: u32,
    day: u32,
    hour: u32,
    minute: u32,
    second: f64,
    clock_col: usize,
    orbit_indent: usize,
}

/// Reads and range-checks the epoch line of a GPS or GLONASS record; `number` names the
/// satellite field in errors ("PRN", "slot").
fn record_epoch(
    src: &Src<'_>,
    l: &str,
    ln: usize,
    v3: bool,
    number: &str,
) -> Result<RecordEpoch, RinexError> {
    let (number, year, mo, d, h, mi, s, clock_col, orbit_indent) = if v3 {
        (
            src.i64(l, ln, 1, 3, number)?,
            src.i64(l, ln, 4, 8, "epoch year")? as i32,
            src.i64(l, ln, 9, 11, "epoch month")?,
            src.i64(l, ln, 12, 14, "epoch day")?,
            src.i64(l, ln, 15, 17, "epoch hour")?,
            src.i64(l, ln, 18, 20, "epoch minute")?,
            src.i64(l, ln, 21, 23, "epoch second")? as f64,
            23,
            4,
        )
    } else {
        (
            src.i64(l, ln, 0, 2, number)?,
            full_year(src.i64(l, ln, 2, 5, "epoch year")?),
            src.i64(l, ln, 5, 8, "epoch month")?,
            src.i64(l, ln, 8, 11, "epoch day")?,
            src.i64(l, ln, 11, 14, "epoch hour")?,
            src.i64(l, ln, 14, 17, "epoch minute")?,
            src.f64(l, ln, 17, 22, "epoch second")?,
            22,
            3,
        )
    };
    check_epoch(src, ln, "epoch", (mo, d, h, mi, s))?;
    Ok(RecordEpoch {
        number,
        year,
        month: mo as u32,
        day: d as u32,
        hour: h as u32,
        minute: mi as u32,
        second: s,
        clock_col,
        orbit_indent,
    })
}

/// GPS record (RINEX 2 or RINEX 3 `G`): epoch Toc in GPS time.
fn parse_gps(
    src: &Src<'_>,
    body: &[&str],
    ln: usize,
    v3: bool,
) -> Result<GpsEphemeris, RinexError> {
    let l = body[0];
    let ep = record_epoch(src, l, ln, v3, "PRN")?;
    let toc = GpsTime::from_gps_calendar(ep.year, ep.month, ep.day, ep.hour, ep.minute, ep.second);
    let mut af = [0.0; 3];
    for (k, name) in ["af0", "af1", "af2"].iter().enumerate() {
        let c = ep.clock_col + 19 * k;
        af[k] = src.f64(l, ln, c, c + 19, name)?;
    }
    gps_common(
        src,
        body,
        ln,
        prn_u8(src, ep.number, ln)?,
        toc,
        af,
        ep.orbit_indent,
    )
}

fn prn_u8(src: &Src<'_>, prn: i64, ln: usize) -> Result<u8, RinexError> {
    if (1..=99).contains(&prn) {
        Ok(prn as u8)
    } else {
        Err(src.err(
            ln,
            "PRN",
            RinexErrorKind::BadValue(format!("{prn} out of 1..99")),
        ))
    }
}

fn gps_common(
    src: &Src<'_>,
    body: &[&str],
    ln: usize,
    prn: u8,
    toc: GpsTime,
    af: [f64; 3],
    start: usize,
) -> Result<GpsEphemeris, RinexError> {
    let mut o = [[None; 4]; 7];
    for (k, names) in GPS_ORBIT_NAMES.iter().enumerate() {
        // Spare fields are not read: real files carry garbage there (brdc3050.12n line
        // 320: `0.499063314480-269`).
        o[k] = orbit_fields(src, body, ln, k + 1, start, *names)?;
    }
    // Lines 1-5 (orbit) are required; lines 6-7 are often abbreviated, blanks read as 0.
    let mut r = [[0.0; 4]; 7];
    for k in 0..7 {
        for j in 0..4 {
            r[k][j] = if k < 4 || (k == 4 && j == 2) || (k == 5 && j == 1) {
                required(src, o[k][j], ln + k + 1, GPS_ORBIT_NAMES[k][j])?
            } else {
                o[k][j].unwrap_or(0.0)
            };
        }
    }
    let week = r[4][2];
    if !(0.0..10_000.0).contains(&week) {
        return Err(src.err(
            ln + 5,
            "GPS week",
            RinexErrorKind::BadValue(format!("{week}")),
        ));
    }
    let toe_s = r[2][0];
    if !(0.0..604_800.0).contains(&toe_s) {
        return Err(src.err(
            ln + 3,
            "Toe",
            RinexErrorKind::BadValue(format!("{toe_s} s of week")),
        ));
    }
    if r[1][3] < 1000.0 || !(0.0..1.0).contains(&r[1][1]) {
        return Err(src.err(
            ln + 2,
            "sqrt(A), e",
            RinexErrorKind::BadValue(format!("sqrt(A) {} e {}", r[1][3], r[1][1])),
        ));
    }
    // The week goes with toe; guard against files that give toc's week across a boundary.
    let mut toe = GpsTime::from_week_tow(week as u32, toe_s);
    let gap = toe.diff_s(toc);
    if gap > 302_400.0 {
        toe = toe.add_s(-604_800.0);
    } else if gap < -302_400.0 {
        toe = toe.add_s(604_800.0);
    }
    Ok(GpsEphemeris {
        prn,
        toc,
        af0_s: af[0],
        af1_s_s: af[1],
        af2_s_s2: af[2],
        iode: r[0][0] as u32,
        crs_m: r[0][1],
        delta_n_radps: r[0][2],
        m0_rad: r[0][3],
        cuc_rad: r[1][0],
        e: r[1][1],
        cus_rad: r[1][2],
        sqrt_a_sqrtm: r[1][3],
        toe,
        cic_rad: r[2][1],
        omega0_rad: r[2][2],
        cis_rad: r[2][3],
        i0_rad: r[3][0],
        crc_m: r[3][1],
        omega_rad: r[3][2],
        omega_dot_radps: r[3][3],
        idot_radps: r[4][0],
        week: week as u32,
        sv_accuracy_m: r[5][0],
        health: r[5][1] as u32,
        tgd_s: r[5][2],
        iodc: r[5][3] as u32,
        transmission_tow_s: r[6][0],
        fit_interval_h: r[6][1],
        source_line: ln,
    })
}

/// GLONASS record (RINEX 2 `G` or RINEX 3 `R`): epoch tb in UTC, converted to GPS time
/// with the header's LEAP SECONDS (else the built-in table).
fn parse_glo(
    src: &Src<'_>,
    body: &[&str],
    ln: usize,
    v3: bool,
    leap: Option<i32>,
) -> Result<GloEphemeris, RinexError> {
    let l = body[0];
    let ep = record_epoch(src, l, ln, v3, "slot")?;
    let (y, mo, d) = (ep.year, ep.month, ep.day);
    let leap_s = leap.unwrap_or_else(|| gps_minus_utc_s(y, mo, d));
    let tb = GpsTime::from_utc_calendar(y, mo, d, ep.hour, ep.minute, ep.second, leap_s);
    let (start0, start) = (ep.clock_col, ep.orbit_indent);
    let minus_tau_n = src.f64(l, ln, start0, start0 + 19, "-TauN")?;
    let gamma_n = src.f64(l, ln, start0 + 19, start0 + 38, "GammaN")?;
    let tk_s = src
        .opt_f64(l, ln, start0 + 38, start0 + 57, "message frame time")?
        .unwrap_or(0.0);
    let names = [
        ["X", "X velocity", "X acceleration", "health"],
        ["Y", "Y velocity", "Y acceleration", "frequency number"],
        ["Z", "Z velocity", "Z acceleration", "age of operation"],
    ];
    let mut pos = [0.0; 3];
    let mut vel = [0.0; 3];
    let mut acc = [0.0; 3];
    let mut extra = [0.0; 3];
    for k in 0..3 {
        let f = orbit_fields(src, body, ln, k + 1, start, names[k])?;
        // km, km/s, km/s^2 in the file -> m, m/s, m/s^2 here (the one unit boundary).
        pos[k] = required(src, f[0], ln + k + 1, names[k][0])? * 1e3;
        vel[k] = required(src, f[1], ln + k + 1, names[k][1])? * 1e3;
        acc[k] = required(src, f[2], ln + k + 1, names[k][2])? * 1e3;
        extra[k] = if k == 1 {
            required(src, f[3], ln + 2, names[1][3])?
        } else {
            f[3].unwrap_or(0.0)
        };
    }
    // Some writers store k as an unsigned byte (brdc3050.12g line 3612: 254 = -2).
    let freq = if extra[1] > 127.0 {
        extra[1] - 256.0
    } else {
        extra[1]
    };
    if !(-7.0..=13.0).contains(&freq) {
        return Err(src.err(
            ln + 2,
            "frequency number",
            RinexErrorKind::BadValue(format!("{freq}")),
        ));
    }
    let r = Vector3::from(pos).norm();
    if !(2.0e7..3.0e7).contains(&r) {
        return Err(src.err(
            ln + 1,
            "X, Y, Z",
            RinexErrorKind::BadValue(format!("orbit radius {r:.0} m is not a GLONASS orbit")),
        ));
    }
    Ok(GloEphemeris {
        slot: prn_u8(src, ep.number, ln)?,
        tb,
        tau_n_s: -minus_tau_n,
        gamma_n,
        tk_s,
        pos_ecef_m: Vector3::from(pos),
        vel_ecef_mps: Vector3::from(vel),
        acc_lunisolar_ecef_mps2: Vector3::from(acc),
        health: extra[0] as u32,
        freq_num: freq as i8,
        age_days: extra[2] as u32,
        source_line: ln,
        grid: Default::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GPS2: &str =
        "     2              NAVIGATION DATA                         RINEX VERSION / TYPE
    0.1676D-07 -0.7451D-08 -0.1192D-06  0.1192D-06          ION ALPHA
    0.1188D+06 -0.6554D+05 -0.3277D+06  0.3277D+06          ION BETA
    16                                                      LEAP SECONDS
                                                            END OF HEADER
 1 12 10 31  0  0  0.0 0.280183739960D-03 0.170530256582D-11 0.000000000000D+00
    0.160000000000D+02-0.343750000000D+02 0.477555606394D-08-0.712852183121D+00
   -0.175461173058D-05 0.135910103563D-02 0.710599124432D-05 0.515370994186D+04
    0.259200000000D+06 0.204890966415D-07 0.229351786584D+01 0.149011611938D-07
    0.960012929923D+00 0.242218750000D+03 0.504015801138D+00-0.808212236712D-08
   -0.432160858377D-09 0.000000000000D+00 0.171200000000D+04 0.000000000000D+00
    0.200000000000D+01 0.000000000000D+00 0.838190317154D-08 0.160000000000D+02
    0.252000000000D+06 0.400000000000D+01
";

    #[test]
    fn parses_a_gps_record_with_d_exponents_and_short_last_line() {
        let nav = parse_nav(GPS2, "t.n").unwrap();
        let e = &nav.gps[&1][0];
        assert_eq!(e.toe.week_tow(), (1712, 259_200.0));
        assert_eq!(e.toc, e.toe);
        assert_eq!(e.iode, 16);
        assert!((e.sqrt_a_sqrtm - 5153.70994186).abs() < 1e-9);
        assert!((e.tgd_s - 0.838190317154e-8).abs() < 1e-20);
        assert_eq!(e.fit_interval_h, 4.0);
        assert_eq!(nav.header.leap_seconds, Some(16));
        assert_eq!(nav.header.ion_alpha.unwrap()[0], 0.1676e-7);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        // Truncated record: last line removed and a new record follows.
        let mut lines: Vec<&str> = GPS2.lines().collect();
        let rec: Vec<&str> = lines[5..].to_vec();
        lines.truncate(lines.len() - 1);
        lines.extend(rec.iter());
        let e = parse_nav(&lines.join("\n"), "t.n").unwrap_err();
        assert_eq!(e.line, 13);
        assert!(matches!(e.kind, RinexErrorKind::TruncatedRecord(_)), "{e}");
        assert!(
            e.to_string()
                .starts_with("t.n:13: field `broadcast orbit line 7`"),
            "{e}"
        );

        // Non-numeric field.
        let bad = GPS2.replace("0.515370994186D+04", "0.5153709941X6D+04");
        let e = parse_nav(&bad, "t.n").unwrap_err();
        assert_eq!((e.line, e.field.as_str()), (8, "sqrt(A)"));
        assert!(matches!(e.kind, RinexErrorKind::NonNumeric(_)));

        // Unknown version.
        let bad = GPS2.replacen("     2    ", "     4.01 ", 1);
        let e = parse_nav(&bad, "t.n").unwrap_err();
        assert!(matches!(e.kind, RinexErrorKind::UnknownVersion(_)), "{e}");
        assert_eq!(e.line, 1);

        // Bad header: no END OF HEADER.
        let bad = GPS2.replace("END OF HEADER", "COMMENT");
        let e = parse_nav(&bad, "t.n").unwrap_err();
        assert!(matches!(e.kind, RinexErrorKind::BadHeader(_)), "{e}");
    }

    #[test]
    fn selection_reports_stale_and_unhealthy_explicitly() {
        let nav = parse_nav(GPS2, "t.n").unwrap();
        let toe = nav.gps[&1][0].toe;
        assert!(
            nav.gps_ephemeris(1, toe.add_s(7000.0), GPS_VALIDITY_S)
                .is_ok()
        );
        let e = nav
            .gps_ephemeris(1, toe.add_s(-3.0 * 3600.0), GPS_VALIDITY_S)
            .unwrap_err();
        assert!(
            matches!(e, EphemerisError::Stale { nearest_dt_s, .. } if nearest_dt_s == -10_800.0),
            "{e}"
        );
        assert!(matches!(
            nav.gps_ephemeris(2, toe, GPS_VALIDITY_S),
            Err(EphemerisError::NotInFile { .. })
        ));
        let sick = GPS2.replace(
            "    0.200000000000D+01 0.000000000000D+00 0.838190317154D-08",
            "    0.200000000000D+01 0.100000000000D+01 0.838190317154D-08",
        );
        let nav = parse_nav(&sick, "t.n").unwrap();
        let e = nav.gps_ephemeris(1, toe, GPS_VALIDITY_S).unwrap_err();
        assert!(
            matches!(e, EphemerisError::Unhealthy { health: 1, .. }),
            "{e}"
        );
    }

    #[test]
    fn parses_rinex3_mixed_records_and_skips_other_systems() {
        let v3 = "     3.04           N: GNSS NAV DATA    M: MIXED            RINEX VERSION / TYPE
GPSA   1.6760D-08 -7.4510D-09 -1.1920D-07  1.1920D-07       IONOSPHERIC CORR
GPSB   1.1880D+05 -6.5540D+04 -3.2770D+05  3.2770D+05       IONOSPHERIC CORR
    16                                                      LEAP SECONDS
                                                            END OF HEADER
G01 2012 10 31 00 00 00 2.801837399600D-04 1.705302565820D-12 0.000000000000D+00
     1.600000000000D+01-3.437500000000D+01 4.775556063940D-09-7.128521831210D-01
    -1.754611730580D-06 1.359101035630D-03 7.105991244320D-06 5.153709941860D+03
     2.592000000000D+05 2.048909664150D-08 2.293517865840D+00 1.490116119380D-08
     9.600129299230D-01 2.422187500000D+02 5.040158011380D-01-8.082122367120D-09
    -4.321608583770D-10 0.000000000000D+00 1.712000000000D+03 0.000000000000D+00
     2.000000000000D+00 0.000000000000D+00 8.381903171540D-09 1.600000000000D+01
     2.520000000000D+05 4.000000000000D+00
S20 2012 10 31 00 00 00 0.000000000000D+00 0.000000000000D+00 0.000000000000D+00
     1.000000000000D+00 0.000000000000D+00 0.000000000000D+00 0.000000000000D+00
     1.000000000000D+00 0.000000000000D+00 0.000000000000D+00 0.000000000000D+00
     1.000000000000D+00 0.000000000000D+00 0.000000000000D+00 0.000000000000D+00
R03 2012 10 31 00 15 00 1.236097887158D-04 0.000000000000D+00 1.077000000000D+04
    -2.380982128906D+04 2.289457321167D-01-3.725290298462D-09 0.000000000000D+00
    -8.908935546875D+03 2.536134719849D-01 9.313225746155D-10 5.000000000000D+00
     2.209434082031D+03 3.556049346924D+00-1.862645149231D-09 0.000000000000D+00
";
        let nav = parse_nav(v3, "t.rnx").unwrap();
        assert_eq!(nav.gps[&1][0].iode, 16);
        let g = &nav.glonass[&3][0];
        assert_eq!(g.freq_num, 5);
        assert!((g.pos_ecef_m.x + 2.380982128906e7).abs() < 1e-3);
        assert!((g.tau_n_s + 1.236097887158e-4).abs() < 1e-16);
        // tb = 00:15 UTC + 16 s.
        assert_eq!(g.tb.week_tow(), (1712, 259_200.0 + 916.0));
        assert!(nav.header.ion_beta.is_some());
    }
}
