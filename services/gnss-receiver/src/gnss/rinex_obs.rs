//! RINEX observation files, versions 2.x and 3.x (fixed-column, RINEX 2.11 tables A1/A2 and
//! RINEX 3.04 tables A1-A3). GPS and GLONASS satellites are kept; records of other systems
//! are read past and counted in [`ObsData::skipped_other_system`].
//!
//! Epochs are converted to GPS time: the file's time system is GPS unless TIME OF FIRST OBS
//! says `GLO` (UTC epochs, + leap seconds). A value written as exactly 0.000 is read as
//! missing (several RINEX 2 writers use it for "no observation").

use super::rinex::{
    RinexError, RinexErrorKind, Src, check_epoch, full_year, header_label, read_text, rinex_header,
};
use super::time::{GpsTime, gps_minus_utc_s};
use super::{GnssSystem, SatId};
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::path::Path;

/// Header fields the PVT uses.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObsHeader {
    pub version: f64,
    /// Header satellite system letter (G, R, M, ...).
    pub system: char,
    pub marker_name: String,
    /// APPROX POSITION XYZ, ECEF, m (surveyed for geodetic stations).
    pub approx_pos_ecef_m: Option<Vector3<f64>>,
    pub interval_s: Option<f64>,
    pub time_of_first_obs: Option<GpsTime>,
    /// Time system of the epochs (GPS, GLO, ...).
    pub time_system: String,
    /// Observation codes per system letter, in file order (RINEX 2: the one list, copied to
    /// every system).
    pub obs_types: BTreeMap<char, Vec<String>>,
    pub leap_seconds: Option<i32>,
}

/// One observation: value, loss-of-lock indicator, signal-strength indicator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObsValue {
    /// Pseudorange m, carrier phase cycles, Doppler Hz or signal strength dB-Hz.
    pub value: f64,
    pub lli: Option<u8>,
    pub ssi: Option<u8>,
}

/// A satellite's observations at one epoch, indexed like the header's code list.
#[derive(Debug, Clone, PartialEq)]
pub struct SatObs {
    pub sat: SatId,
    pub obs: Vec<Option<ObsValue>>,
}

/// One observation epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsEpoch {
    /// Receiver-clock epoch in GPS time (time of validity of the measurements).
    pub t: GpsTime,
    /// Epoch flag: 0 OK, 1 power failure since the previous epoch.
    pub flag: u8,
    /// Line of the epoch header in the file (1-based).
    pub line: usize,
    /// Receiver clock offset if the file gives it, s.
    pub rx_clock_offset_s: Option<f64>,
    pub sats: Vec<SatObs>,
}

/// A parsed observation file.
#[derive(Debug, Clone, Default)]
pub struct ObsData {
    pub file: String,
    pub header: ObsHeader,
    pub epochs: Vec<ObsEpoch>,
    /// Satellite records of systems other than GPS and GLONASS, read and dropped.
    pub skipped_other_system: usize,
    /// Event records (flags 2-6) read past.
    pub event_records: usize,
}

impl ObsHeader {
    /// Index of the first of `codes` present for `system`.
    pub fn obs_index(&self, system: GnssSystem, codes: &[&str]) -> Option<usize> {
        let list = self.obs_types.get(&system.letter())?;
        codes.iter().find_map(|c| list.iter().position(|x| x == c))
    }
}

impl SatObs {
    pub fn value(&self, idx: Option<usize>) -> Option<f64> {
        idx.and_then(|i| self.obs.get(i).copied().flatten())
            .map(|v| v.value)
    }
}

/// Reads and parses an observation file.
pub fn read_obs(path: &Path) -> Result<ObsData, RinexError> {
    let text = read_text(path)?;
    parse_obs(&text, &path.display().to_string())
}

/// Parses the text of an observation file; `file` names it in errors.
pub fn parse_obs(text: &str, file: &str) -> Result<ObsData, RinexError> {
    let src = Src { file };
    let lines: Vec<&str> = text.lines().collect();
    let (version, file_type, end) = rinex_header(&src, &lines)?;
    let major = version.floor() as i64;
    if file_type != 'O' {
        return Err(src.err(
            1,
            "RINEX VERSION / TYPE: file type",
            RinexErrorKind::BadHeader(format!(
                "file type {file_type:?} is not an observation file"
            )),
        ));
    }
    let first = lines[0];
    let mut h = ObsHeader {
        version,
        system: Src::cols(first, 40, 41).chars().next().unwrap_or('G'),
        time_system: String::new(),
        ..Default::default()
    };
    if h.system == ' ' {
        h.system = 'G';
    }
    let mut v2_types: Vec<String> = Vec::new();
    let mut v2_count: Option<usize> = None;
    let mut v3_cur: Option<(char, usize)> = None;
    for (k, l) in lines.iter().enumerate().take(end).skip(1) {
        let ln = k + 1;
        match header_label(l) {
            "MARKER NAME" => h.marker_name = Src::cols(l, 0, 60).trim().to_string(),
            "APPROX POSITION XYZ" => {
                let x = src.f64(l, ln, 0, 14, "APPROX POSITION XYZ: X")?;
                let y = src.f64(l, ln, 14, 28, "APPROX POSITION XYZ: Y")?;
                let z = src.f64(l, ln, 28, 42, "APPROX POSITION XYZ: Z")?;
                h.approx_pos_ecef_m = Some(Vector3::new(x, y, z));
            }
            "INTERVAL" => h.interval_s = src.opt_f64(l, ln, 0, 10, "INTERVAL")?,
            "LEAP SECONDS" => h.leap_seconds = Some(src.i64(l, ln, 0, 6, "LEAP SECONDS")? as i32),
            "TIME OF FIRST OBS" => {
                let y = src.i64(l, ln, 0, 6, "TIME OF FIRST OBS: year")?;
                let mo = src.i64(l, ln, 6, 12, "TIME OF FIRST OBS: month")?;
                let d = src.i64(l, ln, 12, 18, "TIME OF FIRST OBS: day")?;
                let hh = src.i64(l, ln, 18, 24, "TIME OF FIRST OBS: hour")?;
                let mi = src.i64(l, ln, 24, 30, "TIME OF FIRST OBS: minute")?;
                let s = src.f64(l, ln, 30, 43, "TIME OF FIRST OBS: second")?;
                check_epoch(&src, ln, "TIME OF FIRST OBS", (mo, d, hh, mi, s))?;
                h.time_system = Src::cols(l, 48, 51).trim().to_string();
                h.time_of_first_obs = Some(GpsTime::from_gps_calendar(
                    y as i32, mo as u32, d as u32, hh as u32, mi as u32, s,
                ));
            }
            "# / TYPES OF OBSERV" => {
                if let Some(n) = src.opt_i64(l, ln, 0, 6, "# / TYPES OF OBSERV: count")? {
                    v2_count = Some(n as usize);
                }
                for k in 0..9 {
                    let c = Src::cols(l, 10 + 6 * k, 12 + 6 * k).trim();
                    if !c.is_empty() {
                        v2_types.push(c.to_string());
                    }
                }
            }
            "SYS / # / OBS TYPES" => {
                let sys = Src::cols(l, 0, 1).chars().next().unwrap_or(' ');
                if sys != ' ' {
                    let n = src.i64(l, ln, 3, 6, "SYS / # / OBS TYPES: count")? as usize;
                    v3_cur = Some((sys, n));
                    h.obs_types.insert(sys, Vec::new());
                }
                let Some((sys, _)) = v3_cur else {
                    return Err(src.err(
                        ln,
                        "SYS / # / OBS TYPES",
                        RinexErrorKind::BadHeader("continuation line without a system".into()),
                    ));
                };
                let list = h.obs_types.entry(sys).or_default();
                for k in 0..13 {
                    let c = Src::cols(l, 7 + 4 * k, 10 + 4 * k).trim();
                    if !c.is_empty() {
                        list.push(c.to_string());
                    }
                }
            }
            _ => {}
        }
    }
    // The body starts at index `i`; as a 1-based line number it is END OF HEADER, named by
    // errors about the header as a whole.
    let i = end + 1;
    if major == 2 {
        let n = v2_count.ok_or_else(|| {
            src.err(
                i,
                "# / TYPES OF OBSERV",
                RinexErrorKind::BadHeader("missing".into()),
            )
        })?;
        if n != v2_types.len() {
            return Err(src.err(
                i,
                "# / TYPES OF OBSERV",
                RinexErrorKind::BadHeader(format!("count {n} but {} codes listed", v2_types.len())),
            ));
        }
        for s in ['G', 'R', 'E', 'S', 'J', 'C', 'I'] {
            h.obs_types.insert(s, v2_types.clone());
        }
    } else {
        if h.obs_types.is_empty() {
            return Err(src.err(
                i,
                "SYS / # / OBS TYPES",
                RinexErrorKind::BadHeader("missing".into()),
            ));
        }
        if let Some((sys, n)) = v3_cur {
            let got = h.obs_types[&sys].len();
            if got != n {
                return Err(src.err(
                    i,
                    "SYS / # / OBS TYPES",
                    RinexErrorKind::BadHeader(format!("{sys}: count {n} but {got} codes listed")),
                ));
            }
        }
    }
    let utc_epochs = match h.time_system.as_str() {
        "" | "GPS" | "GAL" => false,
        "GLO" => true,
        other => {
            return Err(src.err(
                0,
                "TIME OF FIRST OBS: time system",
                RinexErrorKind::BadHeader(format!("time system {other:?} not supported")),
            ));
        }
    };

    let mut data = ObsData {
        file: file.to_string(),
        header: h,
        ..Default::default()
    };
    let mut p = Parser {
        src,
        lines: &lines,
        i,
        utc_epochs,
    };
    while p.i < p.lines.len() {
        if p.lines[p.i].trim().is_empty() {
            p.i += 1;
            continue;
        }
        if major == 2 {
            p.epoch_v2(&mut data)?;
        } else {
            p.epoch_v3(&mut data)?;
        }
    }
    Ok(data)
}

struct Parser<'a, 'b> {
    src: Src<'a>,
    lines: &'b [&'b str],
    i: usize,
    utc_epochs: bool,
}

impl Parser<'_, '_> {
    fn line(&self, idx: usize, what: &str) -> Result<&str, RinexError> {
        self.lines.get(idx).copied().ok_or_else(|| {
            self.src.err(
                self.lines.len(),
                what,
                RinexErrorKind::TruncatedRecord("the file ends inside an epoch".into()),
            )
        })
    }

    fn epoch_time(
        &self,
        ln: usize,
        (y, mo, d, h, mi, s): (i32, i64, i64, i64, i64, f64),
        leap: Option<i32>,
    ) -> Result<GpsTime, RinexError> {
        check_epoch(&self.src, ln, "epoch", (mo, d, h, mi, s))?;
        let (mo, d, h, mi) = (mo as u32, d as u32, h as u32, mi as u32);
        Ok(if self.utc_epochs {
            let leap = leap.unwrap_or_else(|| gps_minus_utc_s(y, mo, d));
            GpsTime::from_utc_calendar(y, mo, d, h, mi, s, leap)
        } else {
            GpsTime::from_gps_calendar(y, mo, d, h, mi, s)
        })
    }

    /// Reads `n` observation fields of 16 columns from `ntypes`-wide records starting at
    /// line `self.i`, column `col0` of the first line, 5 per line (RINEX 2) or one line
    /// (RINEX 3, `per_line` = usize::MAX).
    fn obs_fields(
        &self,
        text: &str,
        ln: usize,
        col0: usize,
        k: usize,
        code: &str,
    ) -> Result<Option<ObsValue>, RinexError> {
        let a = col0 + 16 * k;
        let v = self.src.opt_f64(text, ln, a, a + 14, code)?;
        let digit = |c: usize| {
            Src::cols(text, c, c + 1)
                .chars()
                .next()
                .and_then(|ch| ch.to_digit(10))
                .map(|d| d as u8)
        };
        Ok(v.filter(|x| *x != 0.0).map(|value| ObsValue {
            value,
            lli: digit(a + 14),
            ssi: digit(a + 15),
        }))
    }

    fn epoch_v2(&mut self, data: &mut ObsData) -> Result<(), RinexError> {
        let src = self.src;
        let l = self.lines[self.i];
        let ln = self.i + 1;
        let Some((flag, n)) = self.epoch_flag(data, l, ln, 28)? else {
            return Ok(());
        };
        let t = self.epoch_time(
            ln,
            (
                full_year(src.i64(l, ln, 0, 3, "epoch year")?),
                src.i64(l, ln, 3, 6, "epoch month")?,
                src.i64(l, ln, 6, 9, "epoch day")?,
                src.i64(l, ln, 9, 12, "epoch hour")?,
                src.i64(l, ln, 12, 15, "epoch minute")?,
                src.f64(l, ln, 15, 26, "epoch second")?,
            ),
            data.header.leap_seconds,
        )?;
        let rx_clk = src.opt_f64(l, ln, 68, 80, "receiver clock offset")?;
        // Satellite list, 12 per line, continued on following lines at column 33.
        let mut sats: Vec<(Option<SatId>, char)> = Vec::with_capacity(n);
        let mut li = self.i;
        for k in 0..n {
            if k > 0 && k % 12 == 0 {
                li += 1;
            }
            let text = self.line(li, "satellite list")?;
            let c = 32 + 3 * (k % 12);
            let sys_c = Src::cols(text, c, c + 1).chars().next().unwrap_or(' ');
            let prn = src.i64(text, li + 1, c + 1, c + 3, "satellite PRN")?;
            let sys_c = if sys_c == ' ' {
                data.header.system
            } else {
                sys_c
            };
            let sat = match GnssSystem::from_letter(sys_c) {
                Some(sys) if (1..=99).contains(&prn) => Some(SatId {
                    system: sys,
                    prn: prn as u8,
                }),
                Some(_) => {
                    return Err(src.err(
                        li + 1,
                        "satellite PRN",
                        RinexErrorKind::BadValue(format!("{prn}")),
                    ));
                }
                None => None,
            };
            sats.push((sat, sys_c));
        }
        li += 1;
        let mut epoch = ObsEpoch {
            t,
            flag: flag as u8,
            line: ln,
            rx_clock_offset_s: rx_clk,
            sats: Vec::with_capacity(n),
        };
        for (sat, sys_c) in sats {
            let types = data
                .header
                .obs_types
                .get(&sys_c)
                .cloned()
                .unwrap_or_default();
            let nl = types.len().div_ceil(5).max(1);
            let mut obs = Vec::with_capacity(types.len());
            for (k, code) in types.iter().enumerate() {
                let text = self.line(li + k / 5, code)?;
                obs.push(self.obs_fields(text, li + k / 5 + 1, 0, k % 5, code)?);
            }
            li += nl;
            match sat {
                Some(sat) if flag != 6 => epoch.sats.push(SatObs { sat, obs }),
                Some(_) => {}
                None => data.skipped_other_system += 1,
            }
        }
        self.i = li;
        finish_epoch(data, epoch);
        Ok(())
    }

    fn epoch_v3(&mut self, data: &mut ObsData) -> Result<(), RinexError> {
        let src = self.src;
        let l = self.lines[self.i];
        let ln = self.i + 1;
        if !l.starts_with('>') {
            return Err(src.err(
                ln,
                "epoch record",
                RinexErrorKind::BadValue("expected an epoch line starting with '>'".into()),
            ));
        }
        let Some((flag, n)) = self.epoch_flag(data, l, ln, 31)? else {
            return Ok(());
        };
        let t = self.epoch_time(
            ln,
            (
                src.i64(l, ln, 2, 6, "epoch year")? as i32,
                src.i64(l, ln, 7, 9, "epoch month")?,
                src.i64(l, ln, 10, 12, "epoch day")?,
                src.i64(l, ln, 13, 15, "epoch hour")?,
                src.i64(l, ln, 16, 18, "epoch minute")?,
                src.f64(l, ln, 18, 29, "epoch second")?,
            ),
            data.header.leap_seconds,
        )?;
        let rx_clk = src.opt_f64(l, ln, 41, 56, "receiver clock offset")?;
        let mut epoch = ObsEpoch {
            t,
            flag: flag as u8,
            line: ln,
            rx_clock_offset_s: rx_clk,
            sats: Vec::with_capacity(n),
        };
        for k in 0..n {
            let li = self.i + 1 + k;
            let text = self.line(li, "satellite record")?;
            if text.starts_with('>') {
                return Err(src.err(
                    li + 1,
                    "satellite record",
                    RinexErrorKind::TruncatedRecord(format!(
                        "epoch of line {ln} announces {n} satellites, found {k}"
                    )),
                ));
            }
            let sys_c = Src::cols(text, 0, 1).chars().next().unwrap_or(' ');
            let prn = src.i64(text, li + 1, 1, 3, "satellite PRN")?;
            let Some(types) = data.header.obs_types.get(&sys_c) else {
                return Err(src.err(
                    li + 1,
                    "satellite system",
                    RinexErrorKind::BadValue(format!(
                        "system {sys_c:?} has no SYS / # / OBS TYPES"
                    )),
                ));
            };
            match GnssSystem::from_letter(sys_c) {
                Some(sys) if sys_c != ' ' => {
                    let mut obs = Vec::with_capacity(types.len());
                    for (j, code) in types.iter().enumerate() {
                        obs.push(self.obs_fields(text, li + 1, 3, j, code)?);
                    }
                    if flag != 6 {
                        epoch.sats.push(SatObs {
                            sat: SatId {
                                system: sys,
                                prn: prn as u8,
                            },
                            obs,
                        });
                    }
                }
                _ => data.skipped_other_system += 1,
            }
        }
        self.i += 1 + n;
        finish_epoch(data, epoch);
        Ok(())
    }

    /// Reads an epoch line's flag (at `flag_col`) and satellite count (the 3 columns after).
    /// Event records (flags 2-5: header lines or comments follow) are counted and skipped:
    /// `None`. A flag above 6 is an error.
    fn epoch_flag(
        &mut self,
        data: &mut ObsData,
        l: &str,
        ln: usize,
        flag_col: usize,
    ) -> Result<Option<(i64, usize)>, RinexError> {
        let src = self.src;
        let flag = src
            .opt_i64(l, ln, flag_col, flag_col + 1, "epoch flag")?
            .unwrap_or(0);
        let n = src.i64(l, ln, flag_col + 1, flag_col + 4, "number of satellites")? as usize;
        if (2..=5).contains(&flag) {
            self.i += 1 + n;
            data.event_records += 1;
            return Ok(None);
        }
        if flag > 6 {
            return Err(src.err(
                ln,
                "epoch flag",
                RinexErrorKind::BadValue(format!("{flag}")),
            ));
        }
        Ok(Some((flag, n)))
    }
}

/// A read epoch: kept, or counted as an event when its flag is 6 (cycle slip records).
fn finish_epoch(data: &mut ObsData, epoch: ObsEpoch) {
    if epoch.flag == 6 {
        data.event_records += 1;
    } else {
        data.epochs.push(epoch);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn real() -> ObsData {
        read_obs(&Path::new(env!("CARGO_MANIFEST_DIR")).join("data/rinex/30400920.05o")).unwrap()
    }

    #[test]
    fn parses_the_real_rinex2_file() {
        let o = real();
        assert_eq!(o.header.version, 2.10);
        assert_eq!(o.header.obs_types[&'G'], ["L1", "C1", "L2", "P2"]);
        assert_eq!(o.header.interval_s, Some(30.0));
        let p = o.header.approx_pos_ecef_m.unwrap();
        assert_eq!(p, Vector3::new(-3978242.4348, 3382841.1715, 3649902.7667));
        assert_eq!(o.epochs.len(), 120);
        assert_eq!(o.event_records, 1);
        let e0 = &o.epochs[0];
        assert_eq!(e0.t.week_tow(), (1316, 518_400.0));
        assert_eq!(e0.sats.len(), 9);
        assert_eq!(e0.sats[0].sat, SatId::gps(3));
        let c1 = o.header.obs_index(GnssSystem::Gps, &["C1"]);
        assert_eq!(e0.sats[0].value(c1), Some(24801780.917));
        let l1 = e0.sats[0].obs[0].unwrap();
        assert_eq!(l1.value, -41706426.668);
        // The receiver's time tags drift off the 30 s grid by milliseconds (0:59:29.996).
        assert!((o.epochs[119].t.diff_s(e0.t) - 119.0 * 30.0).abs() < 0.01);
    }

    /// A header line: content padded to 60 columns, then the label.
    fn hl(content: &str, label: &str) -> String {
        format!("{content:<60}{label}\n")
    }

    /// An observation field: F14.3, LLI, SSI.
    fn field(v: Option<f64>, lli: char, ssi: char) -> String {
        match v {
            Some(v) => format!("{v:14.3}{lli}{ssi}"),
            None => " ".repeat(16),
        }
    }

    #[test]
    fn rinex2_continuation_lli_ssi_and_errors() {
        let mut s = hl(
            "     2.11           OBSERVATION DATA    M (MIXED)",
            "RINEX VERSION / TYPE",
        );
        s += &hl(
            "     6    L1    C1    D1    S1    P2    L2",
            "# / TYPES OF OBSERV",
        );
        s += &hl(
            "  2012    10    31     0     0    0.0000000     GPS",
            "TIME OF FIRST OBS",
        );
        s += &hl("", "END OF HEADER");
        s += " 12 10 31  0  0  0.0000000  0 13G01G02G03G04G05G06G07G08G09G10G11G12\n";
        s += &format!("{:32}R01\n", "");
        for k in 0..13 {
            s += &field(Some(1234567.123), '4', '5');
            s += &field(Some(20_000_000.0 + f64::from(k)), ' ', ' ');
            s += &field(Some(-123.456), ' ', '7');
            s += &field(Some(45.0), ' ', ' ');
            s += &field(None, ' ', ' ');
            s += "\n";
            s += &field(Some(1.0), '1', ' ');
            s += "\n";
        }
        let o = parse_obs(&s, "m.obs").unwrap();
        let e = &o.epochs[0];
        assert_eq!(e.sats.len(), 13);
        assert_eq!(e.sats[12].sat, SatId::glonass(1));
        let v = e.sats[12].obs[0].unwrap();
        assert_eq!((v.value, v.lli, v.ssi), (1234567.123, Some(4), Some(5)));
        assert_eq!(e.sats[12].obs[1].unwrap().value, 20_000_012.0);
        assert_eq!(e.sats[12].obs[2].unwrap().ssi, Some(7));
        assert_eq!(e.sats[12].obs[5].unwrap().lli, Some(1));
        assert!(e.sats[12].obs[4].is_none());

        // A truncated epoch names the field and the line past the end.
        let cut: String = s
            .lines()
            .take(s.lines().count() - 1)
            .collect::<Vec<_>>()
            .join("\n");
        let err = parse_obs(&cut, "m.obs").unwrap_err();
        assert!(
            matches!(err.kind, RinexErrorKind::TruncatedRecord(_)),
            "{err}"
        );
        assert!(err.to_string().starts_with("m.obs:"), "{err}");
        // A non-numeric observation.
        let bad = s.replacen("   1234567.123", "   12345x7.123", 1);
        let err = parse_obs(&bad, "m.obs").unwrap_err();
        assert_eq!((err.line, err.field.as_str()), (7, "L1"));
        // Unknown version.
        let err = parse_obs(&s.replacen("     2.11 ", "     1.00 ", 1), "m.obs").unwrap_err();
        assert!(matches!(err.kind, RinexErrorKind::UnknownVersion(_)));
    }

    #[test]
    fn parses_rinex3() {
        let mut s = hl(
            "     3.04           OBSERVATION DATA    M",
            "RINEX VERSION / TYPE",
        );
        s += &hl("G    4 C1C L1C D1C S1C", "SYS / # / OBS TYPES");
        s += &hl("R    2 C1C D1C", "SYS / # / OBS TYPES");
        s += &hl("E    1 C1C", "SYS / # / OBS TYPES");
        s += &hl(
            "  2012    10    31     1     0    0.0000000     GPS",
            "TIME OF FIRST OBS",
        );
        s += &hl("", "END OF HEADER");
        s += "> 2012 10 31 01 00  0.0000000  0  3\n";
        s += &format!(
            "G05{}{}{}{}\n",
            field(Some(20_000_000.123), ' ', '5'),
            field(Some(105_100_000.123), '4', '5'),
            field(Some(-1234.567), ' ', '7'),
            field(Some(45.0), ' ', ' ')
        );
        s += &format!(
            "R12{}{}\n",
            field(Some(21_000_000.456), ' ', ' '),
            field(Some(2345.678), ' ', ' ')
        );
        s += &format!("E11{}\n", field(Some(23_000_000.0), ' ', ' '));
        let o = parse_obs(&s, "m3.obs").unwrap();
        assert_eq!(o.skipped_other_system, 1);
        let e = &o.epochs[0];
        assert_eq!(e.t.week_tow(), (1712, 259_200.0 + 3600.0));
        let d = o.header.obs_index(GnssSystem::Gps, &["D1C"]);
        assert_eq!(e.sats[0].value(d), Some(-1234.567));
        assert_eq!(e.sats[0].obs[0].unwrap().ssi, Some(5));
        assert_eq!(e.sats[0].obs[1].unwrap().lli, Some(4));
        let d = o.header.obs_index(GnssSystem::Glonass, &["D1C"]);
        assert_eq!(e.sats[1].value(d), Some(2345.678));
        assert_eq!(e.sats[1].sat, SatId::glonass(12));
    }
}
