//! RINEX 3.04 observation file writer (RINEX 3.04 format description, sections 5.1-5.4 and
//! tables A2/A3). Header records written: RINEX VERSION / TYPE, PGM / RUN BY / DATE,
//! MARKER NAME, MARKER TYPE, OBSERVER / AGENCY, REC # / TYPE / VERS, ANT # / TYPE,
//! APPROX POSITION XYZ, ANTENNA: DELTA H/E/N, SYS / # / OBS TYPES, SIGNAL STRENGTH UNIT,
//! TIME OF FIRST OBS, SYS / PHASE SHIFT, GLONASS SLOT / FRQ # and GLONASS COD/PHS/BIS
//! (when GLONASS is present), END OF HEADER.
//!
//! Epochs are the receiver-clock time tags (GPS time scale). Each satellite line carries
//! pseudorange (m), phase (cycles), Doppler (Hz), C/N0 (dB-Hz) of its system's signal; the
//! LLI digit (bit 0: lock lost) on the phase, the signal strength indicator
//! (1..9 = floor(C/N0 / 6), RINEX 3.04 5.7) on code, phase and Doppler; blanks for a missing
//! value. The PGM / RUN BY / DATE date is the first observation epoch (not the wall clock),
//! so the same run gives the same bytes.

use crate::gnss::{GnssSystem, GpsTime};
use crate::observables::EpochObs;
use crate::sim::Signal;
use nalgebra::Vector3;
use navbox_common::fsutil::{AtomicFile, FileError};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Header contents chosen by the caller.
#[derive(Debug, Clone)]
pub struct ObsHeaderInfo {
    pub marker_name: String,
    pub approx_pos_ecef_m: Vector3<f64>,
    /// The signal of each system present, in output order.
    pub systems: Vec<(GnssSystem, Signal)>,
    /// GLONASS slot and frequency number pairs (from the navigation data).
    pub glonass_slots: Vec<(u8, i8)>,
}

/// Streaming RINEX 3.04 observation writer.
pub struct RinexObsWriter {
    out: AtomicFile,
    info: ObsHeaderInfo,
    header_done: bool,
    line: String,
}

fn hline(out: &mut String, content: &str, label: &str) {
    let c: String = content.chars().take(60).collect();
    let _ = writeln!(out, "{c:<60}{label:<20}");
}

/// Calendar of `t` rounded to 0.1 us, seconds never printed as 60.
fn calendar_1e7(t: GpsTime) -> (i32, u32, u32, u32, u32, f64) {
    let s = t.to_gps_calendar().5;
    let mut tr = t.add_s((s * 1e7).round() / 1e7 - s);
    let mut cal = tr.to_gps_calendar();
    if cal.5 >= 59.999_999_95 {
        tr = tr.add_s(1e-7);
        cal = tr.to_gps_calendar();
        cal.5 = (cal.5 * 1e7).round() / 1e7;
    }
    cal
}

/// RINEX signal strength indicator from C/N0, dB-Hz.
pub fn ssi(cn0_dbhz: f64) -> u8 {
    (cn0_dbhz / 6.0).floor().clamp(1.0, 9.0) as u8
}

impl RinexObsWriter {
    /// Opens `<path>.tmp`; the header is written with the first epoch.
    pub fn create(path: &Path, info: ObsHeaderInfo) -> Result<Self, FileError> {
        let out = AtomicFile::create(path)?;
        Ok(RinexObsWriter {
            out,
            info,
            header_done: false,
            line: String::with_capacity(256),
        })
    }

    /// The header text for a first observation at `t_first`.
    pub fn header(info: &ObsHeaderInfo, t_first: GpsTime) -> String {
        let mut h = String::new();
        let sys_char = match info.systems.as_slice() {
            [(s, _)] => s.letter(),
            _ => 'M',
        };
        hline(
            &mut h,
            &format!(
                "{:9.2}{:11}{:<20}{:<20}",
                3.04, "", "OBSERVATION DATA", sys_char
            ),
            "RINEX VERSION / TYPE",
        );
        let (y, mo, d, hh, mi, s) = calendar_1e7(t_first);
        let date = format!(
            "{y:04}{mo:02}{d:02} {hh:02}{mi:02}{:02} GPS",
            s.floor() as u32
        );
        hline(
            &mut h,
            &format!("{:<20}{:<20}{:<20}", "navbox-gnss", "navbox", date),
            "PGM / RUN BY / DATE",
        );
        hline(&mut h, &info.marker_name, "MARKER NAME");
        hline(&mut h, "NON_GEODETIC", "MARKER TYPE");
        hline(
            &mut h,
            &format!("{:<20}{:<40}", "navbox", "navbox"),
            "OBSERVER / AGENCY",
        );
        hline(
            &mut h,
            &format!(
                "{:<20}{:<20}{:<20}",
                "0",
                "NAVBOX MEAS-LEVEL",
                env!("CARGO_PKG_VERSION")
            ),
            "REC # / TYPE / VERS",
        );
        hline(
            &mut h,
            &format!("{:<20}{:<20}", "0", "NAVBOX PATCH"),
            "ANT # / TYPE",
        );
        let p = info.approx_pos_ecef_m;
        hline(
            &mut h,
            &format!("{:14.4}{:14.4}{:14.4}", p.x, p.y, p.z),
            "APPROX POSITION XYZ",
        );
        hline(
            &mut h,
            &format!("{:14.4}{:14.4}{:14.4}", 0.0, 0.0, 0.0),
            "ANTENNA: DELTA H/E/N",
        );
        for (sys, sig) in &info.systems {
            let codes = sig.params().rinex_codes();
            let mut c = format!("{}  {:3}", sys.letter(), codes.len());
            for code in &codes {
                c.push(' ');
                c.push_str(code);
            }
            hline(&mut h, &c, "SYS / # / OBS TYPES");
        }
        hline(&mut h, "DBHZ", "SIGNAL STRENGTH UNIT");
        hline(
            &mut h,
            &format!("{y:6}{mo:6}{d:6}{hh:6}{mi:6}{s:13.7}     GPS"),
            "TIME OF FIRST OBS",
        );
        for (sys, sig) in &info.systems {
            hline(
                &mut h,
                &format!(
                    "{} {} {:8.5}",
                    sys.letter(),
                    sig.params().rinex_codes()[1],
                    0.0
                ),
                "SYS / PHASE SHIFT",
            );
        }
        if info.systems.iter().any(|(s, _)| *s == GnssSystem::Glonass) {
            let slots = &info.glonass_slots;
            let chunks: Vec<&[(u8, i8)]> = if slots.is_empty() {
                vec![&[][..]]
            } else {
                slots.chunks(8).collect()
            };
            for (i, chunk) in chunks.iter().enumerate() {
                let mut c = if i == 0 {
                    format!("{:3} ", slots.len())
                } else {
                    "    ".to_string()
                };
                for (slot, k) in *chunk {
                    let _ = write!(c, "R{slot:02} {k:2} ");
                }
                hline(&mut h, &c, "GLONASS SLOT / FRQ #");
            }
            hline(
                &mut h,
                " C1C    0.000 C1P    0.000 C2C    0.000 C2P    0.000",
                "GLONASS COD/PHS/BIS",
            );
        }
        hline(&mut h, "", "END OF HEADER");
        h
    }

    /// Appends one epoch (header first if not yet written). Epochs without a time tag or
    /// without any channel are skipped.
    pub fn write_epoch(&mut self, obs: &EpochObs) -> Result<(), FileError> {
        let Some(t_rx) = obs.t_rx else { return Ok(()) };
        if !self.header_done {
            let h = Self::header(&self.info, t_rx);
            self.out.write_all(h.as_bytes())?;
            self.header_done = true;
        }
        let chans: Vec<_> = obs
            .channels
            .iter()
            .filter(|c| self.info.systems.iter().any(|(s, _)| *s == c.sat.system))
            .collect();
        if chans.is_empty() {
            return Ok(());
        }
        let (y, mo, d, hh, mi, s) = calendar_1e7(t_rx);
        let l = &mut self.line;
        l.clear();
        let _ = writeln!(
            l,
            "> {y:04} {mo:02} {d:02} {hh:02} {mi:02}{s:11.7}  0{:3}",
            chans.len()
        );
        self.out.write_all(l.as_bytes())?;
        for c in chans {
            l.clear();
            let q = ssi(c.cn0_dbhz);
            let _ = write!(l, "{}", c.sat);
            let mut field = |v: Option<f64>, lli: u8, ssi: Option<u8>| match v {
                Some(v) => {
                    let _ = write!(l, "{v:14.3}");
                    if lli == 0 {
                        l.push(' ')
                    } else {
                        let _ = write!(l, "{lli}");
                    }
                    match ssi {
                        Some(q) => {
                            let _ = write!(l, "{q}");
                        }
                        None => l.push(' '),
                    }
                }
                None => l.push_str("                "),
            };
            field(c.pseudorange_m, 0, Some(q));
            field(c.carrier_phase_cyc, c.lli, Some(q));
            field(c.doppler_hz, 0, Some(q));
            field(Some(c.cn0_dbhz), 0, None);
            let trimmed = l.trim_end().len();
            l.truncate(trimmed);
            l.push('\n');
            self.out.write_all(l.as_bytes())?;
        }
        Ok(())
    }

    /// Flushes and renames `<path>.tmp` to `<path>`. A file without epochs gets a header
    /// with a zero first-observation time.
    pub fn finish(mut self) -> Result<PathBuf, FileError> {
        if !self.header_done {
            let h = Self::header(&self.info, GpsTime::new(0, 0.0));
            self.out.write_all(h.as_bytes())?;
        }
        self.out.commit()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_records_are_80_columns_with_labels() {
        let info = ObsHeaderInfo {
            marker_name: "NAVBOX".into(),
            approx_pos_ecef_m: Vector3::new(2_850_000.0, 2_200_000.0, 5_250_000.0),
            systems: vec![
                (GnssSystem::Gps, Signal::GpsL1Ca),
                (GnssSystem::Glonass, Signal::GloL3Oc),
            ],
            glonass_slots: (1..=10).map(|s| (s, 0i8)).collect(),
        };
        let h = RinexObsWriter::header(
            &info,
            GpsTime::from_gps_calendar(2012, 10, 31, 0, 0, 0.0001),
        );
        for l in h.lines() {
            assert!(l.len() <= 80, "{l}");
        }
        assert!(h.starts_with(
            "     3.04           OBSERVATION DATA    M                   RINEX VERSION / TYPE\n"
        ));
        assert!(h.contains("G    4 C1C L1C D1C S1C"));
        assert!(h.contains("R    4 C3Q L3Q D3Q S3Q"));
        assert!(h.contains(
            "  2012    10    31     0     0    0.0001000     GPS         TIME OF FIRST OBS"
        ));
        assert!(h.ends_with(&format!("{:60}{:<20}\n", "", "END OF HEADER")));
        assert_eq!(ssi(45.0), 7);
        assert_eq!(ssi(5.0), 1);
    }
}
