//! `nav.nmea`: the nav computer's solution as NMEA 0183 (GGA, RMC, VTG at 10 Hz, the rows
//! of `nav.csv`), for a consumer that reads positions from NMEA: a GGA consumer sees by its
//! fix quality what the solution is, and a `TXT` sentence says it in words at each change
//! of mode.
//!
//! | nav mode | GGA quality | RMC/VTG mode | TXT at the change |
//! |---|---|---|---|
//! | initialising | 0 (no position fields) | N | warning |
//! | aligning (the GNSS fix, of the antenna, no attitude) | 1 | A | warning |
//! | integrated | 1 | A | notice |
//! | gnss-outage, free-inertial | 6 (estimated) | E | warning |
//!
//! Position and velocity are the solution's: of the IMU once integrated, of the antenna
//! while aligning (as in `nav.csv`). Satellites used and HDOP are the latest GNSS fix's at or
//! before the solution's time of validity; in an outage the HDOP is empty and 0 satellites
//! are used. Quality 1 is written for the integrated solution whatever the GNSS fix type
//! (RTK fixed or float is not carried by the PVT message).

use crate::errors::{OUTPUT_PERIOD_NS, first_per_period};
use gnss_receiver::gnss::GpsTime;
use gnss_receiver::output::nmea::{NmeaFix, TxtSeverity, position_sentences, txt};
use navbox_common::fsutil::AtomicFile;
use navbox_protocol::{GnssPvt, NavSolution, nav_mode, pvt_flags};
use navbox_system::scenario::StartEpoch;
use std::io::Write;
use std::path::Path;

const TALKER: &str = "GN";

/// GGA quality and, at a change into the mode, the TXT severity and text.
fn mode_quality(mode: u32) -> (u8, TxtSeverity, &'static str) {
    match mode {
        nav_mode::INITIALISING => (
            0,
            TxtSeverity::Warning,
            "initialising: no GNSS fix yet - no position",
        ),
        nav_mode::ALIGNING => (
            1,
            TxtSeverity::Warning,
            "aligning: GNSS fix of the antenna - no attitude",
        ),
        nav_mode::INTEGRATED => (1, TxtSeverity::Notice, "integrated: GNSS/INS solution"),
        nav_mode::GNSS_OUTAGE => (
            6,
            TxtSeverity::Warning,
            "gnss-outage: inertial coasting - estimated",
        ),
        nav_mode::FREE_INERTIAL => (
            6,
            TxtSeverity::Warning,
            "free-inertial: no GNSS - estimated",
        ),
        _ => (0, TxtSeverity::Error, "unknown nav mode - no position"),
    }
}

/// The sentences of the solutions at the rows of `nav.csv` (`sols` and `pvts` in time
/// order; `start`: the GPS time of scenario time 0).
pub fn nav_sentences(sols: &[NavSolution], pvts: &[GnssPvt], start: &StartEpoch) -> Vec<String> {
    let t0 = GpsTime::from_week_tow(start.gps_week, start.gps_tow_s);
    let mut out = Vec::new();
    let mut last_mode = None;
    for s in first_per_period(sols.iter().map(|s| s.header.t_valid_ns), OUTPUT_PERIOD_NS)
        .map(|i| &sols[i])
    {
        let (quality, severity, text) = mode_quality(s.mode);
        if last_mode != Some(s.mode) {
            out.push(txt(TALKER, severity, text));
            last_mode = Some(s.mode);
        }
        let k = pvts.partition_point(|p| p.header.t_valid_ns <= s.header.t_valid_ns);
        let gnss = k
            .checked_sub(1)
            .map(|k| &pvts[k])
            .filter(|p| p.flags & pvt_flags::VALID != 0 && quality == 1);
        let fix = NmeaFix {
            t_gps: t0.add_s(s.header.t_valid_ns as f64 * 1e-9),
            pos_ecef_m: s.pos_ecef_m,
            vel_ecef_mps: s.vel_ecef_mps,
            gga_quality: quality,
            sats_used: gnss.map(|p| p.sats_used).unwrap_or(0),
            hdop: gnss.map(|p| p.hdop),
        };
        out.extend(position_sentences(TALKER, &fix));
    }
    out
}

/// Write `nav.nmea` (atomically).
pub fn write_nav_nmea(
    path: &Path,
    sols: &[NavSolution],
    pvts: &[GnssPvt],
    start: &StartEpoch,
) -> anyhow::Result<()> {
    let mut file = AtomicFile::create(path)?;
    for s in nav_sentences(sols, pvts, start) {
        file.writer().write_all(s.as_bytes())?;
    }
    file.commit()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_protocol::Header;

    fn sol(t_s: f64, mode: u32) -> NavSolution {
        NavSolution {
            header: Header {
                t_valid_ns: (t_s * 1e9).round() as u64,
                ..Default::default()
            },
            pos_ecef_m: [2_849_889.5, 2_196_295.9, 5_248_993.4],
            mode,
            ..Default::default()
        }
    }

    /// Each mode is flagged by its GGA quality and announced once by a TXT at the change:
    /// an aligning solution is a GNSS fix with a warning, an outage quality 6 without
    /// satellites, an initialising one has no position.
    #[test]
    fn each_mode_has_its_quality_and_a_txt_at_the_change() {
        let modes = [
            nav_mode::INITIALISING,
            nav_mode::ALIGNING,
            nav_mode::ALIGNING,
            nav_mode::INTEGRATED,
            nav_mode::GNSS_OUTAGE,
            nav_mode::INTEGRATED,
        ];
        let sols: Vec<NavSolution> = modes
            .iter()
            .enumerate()
            .map(|(i, m)| sol(i as f64 * 0.1, *m))
            .collect();
        let pvts = [GnssPvt {
            header: Header {
                t_valid_ns: 50_000_000,
                ..Default::default()
            },
            flags: pvt_flags::VALID,
            sats_used: 7,
            hdop: 1.2,
            ..Default::default()
        }];
        let v = nav_sentences(&sols, &pvts, &StartEpoch::default());
        let ggas: Vec<&String> = v.iter().filter(|s| s.starts_with("$GNGGA")).collect();
        let txts: Vec<&String> = v.iter().filter(|s| s.starts_with("$GNTXT")).collect();
        assert_eq!(ggas.len(), 6);
        let field = |s: &str, k: usize| s.split(',').nth(k).unwrap().to_string();
        let q: Vec<String> = ggas.iter().map(|s| field(s, 6)).collect();
        assert_eq!(q, ["0", "1", "1", "1", "6", "1"]);
        assert_eq!(field(ggas[0], 2), "", "no position while initialising");
        assert_eq!(
            (field(ggas[1], 7), field(ggas[1], 8)),
            ("07".into(), "1.2".into())
        );
        assert_eq!(
            (field(ggas[4], 7), field(ggas[4], 8)),
            ("00".into(), "".into())
        );
        // A TXT at each change only (not on the repeated aligning epoch).
        assert_eq!(txts.len(), 5, "{txts:?}");
        assert!(txts[1].contains(",01,aligning"), "{}", txts[1]);
        assert!(txts[2].contains(",02,integrated"), "{}", txts[2]);
        assert!(txts[3].contains(",01,gnss-outage"), "{}", txts[3]);
    }
}
