//! NMEA 0183 logs (one sentence per line, any talker: GP, GN, GL, GA, GB, ...).
//!
//! Sentences with the same UTC time form one epoch; sentences without a time (VTG, GSA)
//! belong to the epoch of the sentence before them.
//! - **GGA**: time, position (latitude, longitude, altitude above the geoid plus the geoid
//!   separation = ellipsoidal height; an empty separation is 0, i.e. the altitude is taken as
//!   ellipsoidal, which is what navbox writes), fix quality (0 and 7 "manual": no fix;
//!   1, 3, 8 single; 2 dgps; 4 fix; 5 float; 6 dead reckoning; 9 sbas), satellites, HDOP.
//!   An epoch without GGA has no height and is ignored (counted).
//! - **RMC** / **VTG**: speed over ground and true course: north/east velocity (VTG's km/h,
//!   else its knots, else RMC's); a mode indicator `N` (not valid) drops it. RMC's date.
//! - **GST**: 1-sigma latitude, longitude and altitude errors (m) as the position sigmas.
//! - **ZDA**: the date. **GSA**: PDOP.
//! - Other sentences (GSV, GLL, TXT, proprietary `$P...`) are ignored and counted.
//!
//! Date: from RMC or ZDA; before the first one, the UTC date of the scenario start, and a
//! time of day more than 12 h earlier than the previous epoch's is the next day.
//! Checksums: a sentence whose `*hh` does not match is rejected and counted (line noise);
//! a sentence without one is taken as is. NMEA has no vertical velocity (see the replay's
//! differencing).

use super::{
    Cov, FileTime, Frame, GnssReplayError, Quality, RawEpoch, RawFix, RawVelocity, check_finite,
    check_height_m, check_lat_deg, check_lon_deg, check_pos_sigma_m,
};
use crate::gnss::time::{GpsTime, civil_from_days, days_from_civil, gps_minus_utc_s};
use navbox_common::earth::{Geodetic, geodetic_to_ecef};
use navbox_common::units::KNOT_TO_MPS;

/// The parse of a log.
pub(crate) struct NmeaParse {
    pub epochs: Vec<RawEpoch>,
    pub ignored_sentences: u64,
    pub bad_checksum_lines: Vec<u64>,
}

#[derive(Debug, Clone, Copy)]
struct Gga {
    line: u64,
    /// None: no fix (quality 0/7 or empty position).
    fix: Option<(Geodetic, Quality, Option<u16>, Option<f64>)>,
}

#[derive(Debug, Default)]
struct Pending {
    line: u64,
    tod_ms: i64,
    date: Option<(i32, u32, u32)>,
    gga: Option<Gga>,
    /// (speed m/s, course deg) from VTG, and from RMC.
    vtg: Option<(f64, f64)>,
    rmc: Option<(f64, f64)>,
    /// sigmas lat, lon, alt, m.
    gst: Option<[f64; 3]>,
    pdop: Option<f64>,
}

fn hex(c: &str) -> Option<u8> {
    u8::from_str_radix(c, 16).ok().filter(|_| c.len() == 2)
}

/// Parses an NMEA log (BOM removed). `start` is the scenario start (its UTC date is the
/// date before the first RMC/ZDA).
pub(crate) fn parse(text: &str, file: &str, start: GpsTime) -> Result<NmeaParse, GnssReplayError> {
    let bad = |line: u64, problem: String| GnssReplayError::Bad {
        file: file.to_string(),
        line,
        problem,
    };
    let mut out = NmeaParse {
        epochs: Vec::new(),
        ignored_sentences: 0,
        bad_checksum_lines: Vec::new(),
    };
    // The UTC date of the scenario start.
    let (sy, sm, sd, ..) = start.to_gps_calendar();
    let start_utc = start.add_s(-f64::from(gps_minus_utc_s(sy, sm, sd)));
    let (uy, um, ud, ..) = start_utc.to_gps_calendar();
    let mut date = (uy, um, ud);
    let mut last_tod_ms: Option<i64> = None;
    let mut pending: Option<Pending> = None;

    // Closes an epoch: its date (its own, or the running one with the rollover rule).
    let finish = |p: Pending,
                  date: &mut (i32, u32, u32),
                  last_tod_ms: &mut Option<i64>,
                  out: &mut NmeaParse| {
        match p.date {
            Some(d) => *date = d,
            None => {
                if last_tod_ms.is_some_and(|l| p.tod_ms < l - 12 * 3_600_000) {
                    let (y, m, d) = *date;
                    *date = civil_from_days(days_from_civil(y, m, d) + 1);
                }
            }
        }
        *last_tod_ms = Some(p.tod_ms);
        let Some(gga) = p.gga else {
            out.ignored_sentences += 1;
            return;
        };
        let (y, m, d) = *date;
        let ms = p.tod_ms;
        let t = GpsTime::from_utc_calendar(
            y,
            m,
            d,
            (ms / 3_600_000) as u32,
            ((ms / 60_000) % 60) as u32,
            (ms % 60_000) as f64 * 1e-3,
            gps_minus_utc_s(y, m, d),
        );
        let fix = gga.fix.map(|(g, quality, sats, hdop)| {
            let vel = match p.vtg.or(p.rmc) {
                Some((speed, course)) => {
                    let c = course.to_radians();
                    RawVelocity::Horizontal {
                        vn_mps: speed * c.cos(),
                        ve_mps: speed * c.sin(),
                    }
                }
                None => RawVelocity::None,
            };
            RawFix {
                pos_ecef_m: geodetic_to_ecef(&g),
                pos_cov: p.gst.map(|s| Cov::diag(s, Frame::Ned)),
                vel,
                quality: Some(quality),
                sats_used: sats,
                hdop,
                pdop: p.pdop,
            }
        });
        out.epochs.push(RawEpoch {
            line: gga.line.min(p.line),
            time: FileTime::Gps(t),
            fix,
        });
    };

    for (i, raw) in text.lines().enumerate() {
        let ln = i as u64 + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        if !(l.starts_with('$') || l.starts_with('!')) {
            return Err(bad(
                ln,
                format!(
                    "not an NMEA sentence (expected `$...`): {:?}",
                    l.chars().take(40).collect::<String>()
                ),
            ));
        }
        let (body, checksum) = match l[1..].rsplit_once('*') {
            Some((b, c)) => (b, Some(c.trim())),
            None => (&l[1..], None),
        };
        if let Some(c) = checksum {
            let ok = hex(c).is_some_and(|h| h == body.bytes().fold(0u8, |a, b| a ^ b));
            if !ok {
                out.bad_checksum_lines.push(ln);
                continue;
            }
        }
        let f: Vec<&str> = body.split(',').collect();
        let addr = f[0];
        if l.starts_with('!') || addr.starts_with('P') || addr.len() < 5 {
            out.ignored_sentences += 1;
            continue;
        }
        let kind = &addr[addr.len() - 3..];
        let field = |k: usize| f.get(k).copied().unwrap_or("").trim();
        let num = |k: usize, name: &str| -> Result<Option<f64>, GnssReplayError> {
            let s = field(k);
            if s.is_empty() {
                return Ok(None);
            }
            let x: f64 = s
                .parse()
                .map_err(|_| bad(ln, format!("field `{kind} {name}`: not a number: {s:?}")))?;
            check_finite(x)
                .map(Some)
                .map_err(|e| bad(ln, format!("field `{kind} {name}`: {e}")))
        };
        // hhmmss(.sss) -> ms of the day.
        let tod = |k: usize| -> Result<Option<i64>, GnssReplayError> {
            let s = field(k);
            if s.is_empty() {
                return Ok(None);
            }
            let v: Option<i64> = (|| {
                if s.len() < 6 || !s.is_char_boundary(6) {
                    return None;
                }
                let h: i64 = s[0..2].parse().ok()?;
                let m: i64 = s[2..4].parse().ok()?;
                let sec: f64 = s[4..].parse().ok()?;
                (h < 24 && m < 60 && (0.0..61.0).contains(&sec))
                    .then(|| h * 3_600_000 + m * 60_000 + (sec * 1000.0).round() as i64)
            })();
            v.map(Some).ok_or_else(|| {
                bad(
                    ln,
                    format!("field `{kind} time`: not a UTC time hhmmss.ss: {s:?}"),
                )
            })
        };
        let angle =
            |k: usize, deg_digits: usize, name: &str| -> Result<Option<f64>, GnssReplayError> {
                let s = field(k);
                if s.is_empty() {
                    return Ok(None);
                }
                let ok = s.len() > deg_digits + 1 && s.is_char_boundary(deg_digits);
                let parsed = ok
                    .then(|| {
                        (
                            s[..deg_digits].parse::<f64>().ok(),
                            s[deg_digits..].parse::<f64>().ok(),
                        )
                    })
                    .and_then(|(d, m)| d.zip(m));
                match parsed {
                    Some((d, m)) if (0.0..60.0).contains(&m) && d >= 0.0 => Ok(Some(d + m / 60.0)),
                    _ => Err(bad(
                        ln,
                        format!(
                            "field `{kind} {name}`: not a {} angle: {s:?}",
                            if deg_digits == 2 {
                                "ddmm.mm"
                            } else {
                                "dddmm.mm"
                            }
                        ),
                    )),
                }
            };
        let time = match kind {
            "GGA" | "RMC" | "GST" | "ZDA" => tod(1)?,
            _ => None,
        };
        if let Some(t) = time
            && pending.as_ref().is_none_or(|p| p.tod_ms != t)
        {
            if let Some(p) = pending.take() {
                finish(p, &mut date, &mut last_tod_ms, &mut out);
            }
            pending = Some(Pending {
                line: ln,
                tod_ms: t,
                ..Default::default()
            });
        }
        let Some(p) = pending.as_mut() else {
            // A time-less sentence before any epoch.
            out.ignored_sentences += 1;
            continue;
        };
        match kind {
            "GGA" if time.is_some() => {
                let q = field(6);
                let quality = match q {
                    "0" | "7" | "" => None,
                    "1" | "3" | "8" => Some(Quality::Single),
                    "2" => Some(Quality::Dgps),
                    "4" => Some(Quality::Fix),
                    "5" => Some(Quality::Float),
                    "6" => Some(Quality::DeadReckoning),
                    "9" => Some(Quality::Sbas),
                    other => {
                        return Err(bad(
                            ln,
                            format!("field `GGA fix quality`: not 0..9: {other:?}"),
                        ));
                    }
                };
                let lat = angle(2, 2, "latitude")?;
                let lon = angle(4, 3, "longitude")?;
                let fix = match (quality, lat, lon) {
                    (Some(quality), Some(lat), Some(lon)) => {
                        let lat = match field(3) {
                            "N" => lat,
                            "S" => -lat,
                            h => {
                                return Err(bad(
                                    ln,
                                    format!("field `GGA N/S`: {h:?} is not N or S"),
                                ));
                            }
                        };
                        let lon = match field(5) {
                            "E" => lon,
                            "W" => -lon,
                            h => {
                                return Err(bad(
                                    ln,
                                    format!("field `GGA E/W`: {h:?} is not E or W"),
                                ));
                            }
                        };
                        let lat = check_lat_deg(lat)
                            .map_err(|e| bad(ln, format!("field `GGA latitude`: {e}")))?;
                        let lon = check_lon_deg(lon)
                            .map_err(|e| bad(ln, format!("field `GGA longitude`: {e}")))?;
                        let alt = num(9, "altitude")?.ok_or_else(|| {
                            bad(ln, "field `GGA altitude`: empty with a fix".into())
                        })?;
                        let sep = num(11, "geoid separation")?.unwrap_or(0.0);
                        let h = check_height_m(alt + sep)
                            .map_err(|e| bad(ln, format!("field `GGA altitude`: {e}")))?;
                        let sats = num(7, "satellites")?.map(|x| x.clamp(0.0, 999.0) as u16);
                        let hdop = num(8, "HDOP")?.filter(|x| *x > 0.0);
                        Some((Geodetic::from_degrees(lat, lon, h), quality, sats, hdop))
                    }
                    _ => None,
                };
                p.gga = Some(Gga { line: ln, fix });
            }
            "RMC" if time.is_some() => {
                let d = field(9);
                if !d.is_empty() {
                    let dd: Option<(u32, u32, i32)> =
                        (d.len() == 6 && d.is_char_boundary(2) && d.is_char_boundary(4))
                            .then(|| {
                                Some((
                                    d[0..2].parse().ok()?,
                                    d[2..4].parse().ok()?,
                                    d[4..6].parse().ok()?,
                                ))
                            })
                            .flatten()
                            .filter(|(dd, mm, _)| (1..=31).contains(dd) && (1..=12).contains(mm));
                    let (dd, mm, yy) =
                        dd.ok_or_else(|| bad(ln, format!("field `RMC date`: not ddmmyy: {d:?}")))?;
                    // Two-digit years: 1980-2079.
                    let y = if yy >= 80 { 1900 + yy } else { 2000 + yy };
                    p.date = Some((y, mm, dd));
                }
                let valid = field(2) == "A" && field(12) != "N";
                if valid
                    && let Some(v) =
                        speed_course(num(7, "speed")?.map(|k| k * KNOT_TO_MPS), num(8, "course")?)
                {
                    p.rmc = Some(v);
                }
            }
            "VTG" => {
                if field(9) != "N" {
                    let kmh = if field(8) == "K" {
                        num(7, "speed km/h")?.map(|v| v / 3.6)
                    } else {
                        None
                    };
                    let kn = if field(6) == "N" {
                        num(5, "speed knots")?.map(|v| v * KNOT_TO_MPS)
                    } else {
                        None
                    };
                    if let Some(v) = speed_course(kmh.or(kn), num(1, "course")?) {
                        p.vtg = Some(v);
                    }
                }
            }
            "GST" if time.is_some() => {
                let s: [Option<f64>; 3] = [
                    num(6, "latitude sigma")?,
                    num(7, "longitude sigma")?,
                    num(8, "altitude sigma")?,
                ];
                if let [Some(a), Some(b), Some(c)] = s {
                    for (v, name) in [
                        (a, "latitude sigma"),
                        (b, "longitude sigma"),
                        (c, "altitude sigma"),
                    ] {
                        check_pos_sigma_m(v)
                            .map_err(|e| bad(ln, format!("field `GST {name}`: {e}")))?;
                    }
                    p.gst = Some([a, b, c]);
                }
            }
            "ZDA" if time.is_some() => {
                let (d, m, y) = (num(2, "day")?, num(3, "month")?, num(4, "year")?);
                if let (Some(d), Some(m), Some(y)) = (d, m, y) {
                    if !((1.0..=31.0).contains(&d)
                        && (1.0..=12.0).contains(&m)
                        && (1980.0..=2200.0).contains(&y))
                    {
                        return Err(bad(
                            ln,
                            format!("field `ZDA date`: not a date: {d} {m} {y}"),
                        ));
                    }
                    p.date = Some((y as i32, m as u32, d as u32));
                }
            }
            "GSA" => {
                p.pdop = num(15, "PDOP")?.filter(|x| *x > 0.0);
            }
            _ => out.ignored_sentences += 1,
        }
    }
    if let Some(p) = pending.take() {
        finish(p, &mut date, &mut last_tod_ms, &mut out);
    }
    Ok(out)
}

/// (speed, course) if the speed is known and the course is, or the speed is zero.
fn speed_course(speed: Option<f64>, course: Option<f64>) -> Option<(f64, f64)> {
    match (speed, course) {
        (Some(s), Some(c)) => Some((s, c)),
        (Some(0.0), None) => Some((0.0, 0.0)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::super::*;
    use crate::output::nmea::finish;
    use navbox_common::earth::ecef_to_geodetic;

    fn log(text: &str) -> Result<GnssLog, GnssReplayError> {
        // 2012-10-31 00:00 GPST.
        parse_gnss_log(text, "n.log", GnssFileFormat::Auto, 1712, 259_200.0)
    }

    #[test]
    fn gga_rmc_vtg_gst_make_an_epoch() {
        let mut t = String::new();
        t += &finish(
            "GPGGA,000044.00,5545.00000,N,03737.20000,E,4,12,0.8,150.000,M,50.0,M,1.0,0001",
        );
        t += &finish("GPRMC,000044.00,A,5545.00000,N,03737.20000,E,19.438,90.00,311012,,,A");
        t += &finish("GPGSA,A,3,05,,,,,,,,,,,,1.6,0.8,1.4");
        t += &finish("GPGSV,1,1,01,05,45,123,44");
        t += &finish("GPVTG,90.00,T,,M,19.438,N,36.000,K,A");
        t += &finish("GPGST,000044.00,0.5,0.03,0.02,45.0,0.021,0.022,0.035");
        t += &finish(
            "GPGGA,000044.10,5545.00000,N,03737.20100,E,4,12,0.8,150.000,M,50.0,M,1.0,0001",
        );
        let l = log(&t).unwrap();
        assert_eq!(l.format, GnssFileFormat::Nmea);
        assert_eq!(l.epochs.len(), 2);
        assert_eq!(l.ignored_sentences, 1, "GSV");
        // 00:00:44 UTC = 00:01:00 GPST (16 leap seconds in 2012).
        assert!((l.epochs[0].t_s - 60.0).abs() < 1e-9, "{}", l.epochs[0].t_s);
        assert!((l.epochs[1].t_s - 60.1).abs() < 1e-9);
        let f = l.epochs[0].fix.unwrap();
        let g = ecef_to_geodetic(&f.pos_ecef_m);
        assert!((g.lat_rad.to_degrees() - 55.75).abs() < 1e-12);
        assert!((g.height_m - 200.0).abs() < 1e-6, "altitude + separation");
        assert_eq!(f.quality, Some(Quality::Fix));
        assert_eq!(
            (f.sats_used, f.hdop, f.pdop),
            (Some(12), Some(0.8), Some(1.6))
        );
        // VTG's 36 km/h east.
        let [vn, ve] = f.vel_horizontal_ne_mps.unwrap();
        assert!(vn.abs() < 1e-9 && (ve - 10.0).abs() < 1e-9, "{vn} {ve}");
        let c = f.pos_cov_ecef_m2.unwrap();
        assert!(
            (c.trace() - (0.021f64.powi(2) + 0.022f64.powi(2) + 0.035f64.powi(2))).abs() < 1e-12
        );
        // The replay: 2 cm floor of a fix leaves GST's 2.1 cm; vertical velocity
        // differenced; the second epoch has no GST: UERE x HDOP.
        let r = replay_from_log(&l);
        assert_eq!(r.velocities_differenced, 2);
        assert_eq!(r.sigmas_defaulted, 1);
        assert_eq!(r.pvts[0].sats_used, 12);
    }

    #[test]
    fn no_fix_checksums_dates_and_rollover() {
        let mut t = String::new();
        t += &finish("GPGGA,235959.00,,,,,0,00,99.9,,,,,,");
        t += &finish("GPRMC,235959.00,V,,,,,,,301012,,,N");
        t += "$GPGGA,000000.00,5545.00000,N,03737.20000,E,1,08,1.0,200.000,M,0.0,M,,*00\r\n";
        t += &finish("GPGGA,000001.00,5545.00000,N,03737.20000,E,1,08,1.0,200.000,M,0.0,M,,");
        let l = parse_gnss_log(&t, "n.log", GnssFileFormat::Auto, 1712, 259_100.0).unwrap();
        assert_eq!(l.rejected.bad_checksum, 1);
        assert_eq!(l.rejected_rows[0].line, 3);
        assert_eq!(l.epochs.len(), 2);
        assert!(l.epochs[0].fix.is_none(), "quality 0");
        // 23:59:59 UTC on 2012-10-30 then 00:00:01 on the 31st (rollover after RMC's date).
        assert!((l.epochs[1].t_s - l.epochs[0].t_s - 2.0).abs() < 1e-9);
        let r = replay_from_log(&l);
        assert_eq!(r.no_fix_epochs, 1);
        assert_eq!(r.pvts[0].flags & navbox_protocol::pvt_flags::VALID, 0);
        // GGA only, no date: the scenario start's date, rolling over at midnight.
        let mut g = String::new();
        g += &finish("GNGGA,235959.50,5545.00000,N,03737.20000,E,1,08,1.0,200.000,M,0.0,M,,");
        g += &finish("GNGGA,000000.50,5545.00000,N,03737.20000,E,1,08,1.0,200.000,M,0.0,M,,");
        let l = parse_gnss_log(&g, "n.log", GnssFileFormat::Auto, 1712, 259_100.0).unwrap();
        assert!((l.epochs[1].t_s - l.epochs[0].t_s - 1.0).abs() < 1e-9);
    }

    #[test]
    fn bad_sentences_name_line_and_field() {
        let e = |t: &str| log(t).unwrap_err().to_string();
        let m = e(&finish(
            "GPGGA,000044.00,9545.00000,N,03737.20000,E,1,12,0.8,150.0,M,50.0,M,,",
        ));
        assert!(
            m.starts_with("n.log:1: field `GGA latitude`: latitude 95.75 deg"),
            "{m}"
        );
        let m = e(&format!(
            "{}{}",
            finish("GPGGA,000044.00,5545.00000,N,03737.20000,E,1,12,0.8,150.0,M,50.0,M,,"),
            finish("GPGST,000044.00,0.5,0.03,0.02,45.0,0.0,0.022,0.035")
        ));
        assert!(
            m.starts_with("n.log:2: field `GST latitude sigma`: sigma 0 m"),
            "{m}"
        );
        let m = e(&finish(
            "GPGGA,000044.00,5545.00000,X,03737.20000,E,1,12,0.8,150.0,M,50.0,M,,",
        ));
        assert!(m.starts_with("n.log:1: field `GGA N/S`"), "{m}");
        let m = e(&finish(
            "GPGGA,000044.00,5575.00000,N,03737.20000,E,1,12,0.8,150.0,M,50.0,M,,",
        ));
        assert!(
            m.starts_with("n.log:1: field `GGA latitude`: not a ddmm.mm angle"),
            "{m}"
        );
        let m = e(&finish(
            "GPGGA,000044.00,5545.00000,N,03737.20000,E,1,12,0.8,NaN,M,50.0,M,,",
        ));
        assert!(
            m.starts_with("n.log:1: field `GGA altitude`: not finite"),
            "{m}"
        );
        let m = e("hello\n");
        assert!(m.contains("cannot tell the format"), "{m}");
        let m = e(&format!(
            "{}garbage\n",
            finish("GPGGA,000044.00,,,,,0,00,,,,,,,")
        ));
        assert!(m.starts_with("n.log:2: not an NMEA sentence"), "{m}");
    }
}
