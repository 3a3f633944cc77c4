//! RTKLIB solution files (`.pos`, as written by rnx2rtkp, rtkpost and rtkrcv; RTKLIB
//! manual, appendix "Output file formats").
//!
//! Header lines start with `%`. The column-label line (`%  GPST  latitude(deg) ...`) gives
//! the time system (`GPST`, `UTC`, `JST`) and the position form; the comment
//! `(lat/lon/height=WGS84/ellipsoidal, ...)` the height. Solution lines, whitespace
//! separated:
//!
//! `time  position(3, or 7 in d m s)  Q  ns  sd1 sd2 sd3  sd12 sd23 sd31  age  ratio  [velocity(3)  sdv1 sdv2 sdv3  sdv12 sdv23 sdv31]`
//!
//! - time: GPS week and time of week (`1316 518400.000`) or calendar
//!   (`2005/04/02 00:00:00.000`), in the header's time system (GPST when there is no
//!   header);
//! - position: llh `latitude(deg) longitude(deg) height(m)` (or `d m s d m s height`), or xyz
//!   `x-ecef(m) y-ecef(m) z-ecef(m)`; `e/n/u-baseline` (relative) output is refused, as are
//!   geodetic (geoid) heights (navbox has no geoid model: write ellipsoidal heights);
//! - Q: 1 fix, 2 float, 3 sbas, 4 dgps, 5 single, 6 ppp ([`super::Quality`]); ns:
//!   satellites;
//! - sigmas: llh `sdn sde sdu` and `sdne sdeu sdun`, xyz `sdx sdy sdz` and
//!   `sdxy sdyz sdzx`, the cross terms being `sign(c) sqrt(|c|)` of the covariance `c`; a
//!   covariance that rounding left not positive definite loses its cross terms;
//! - velocity (`out-outvel=on`): llh `vn ve vu` (m/s) with `sdvn ...`, xyz `vx vy vz`. RTKLIB
//!   writes zeros, sigmas included, when it estimated no velocity: such a block means "no
//!   velocity", not a zero sigma.
//!
//! Without a header, the form is taken from the values (an xyz position is ~6.4e6 m from
//! the centre, a latitude within +-90).

use super::{
    Cov, FileTime, Frame, GnssReplayError, Quality, RawEpoch, RawFix, RawVelocity, check_ecef_m,
    check_finite, check_height_m, check_lat_deg, check_lon_deg, check_pos_sigma_m, check_speed_mps,
    check_vel_sigma_mps,
};
use crate::gnss::time::{GpsTime, gps_minus_utc_s};
use nalgebra::{Matrix3, Vector3};
use navbox_common::earth::{Geodetic, c_ned_to_ecef, geodetic_to_ecef};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TimeSystem {
    Gpst,
    Utc,
    Jst,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PosForm {
    LlhDeg,
    LlhDms,
    Xyz,
}

/// What the header says (or the first line implies).
#[derive(Debug, Clone, Copy)]
struct Layout {
    time: TimeSystem,
    form: Option<PosForm>,
}

fn header_layout(
    lines: &[(usize, &str)],
    bad: &dyn Fn(usize, String) -> GnssReplayError,
) -> Result<Layout, GnssReplayError> {
    let mut layout = Layout {
        time: TimeSystem::Gpst,
        form: None,
    };
    for (ln, l) in lines {
        let body = l.trim_start_matches('%').trim();
        if body.contains("=WGS84/geodetic") {
            return Err(bad(
                *ln,
                "header: heights are geodetic (above RTKLIB's geoid); navbox has no geoid \
                 model: write ellipsoidal heights (out-height=ellipsoidal)"
                    .into(),
            ));
        }
        if body.contains("-baseline(m)") {
            return Err(bad(
                *ln,
                "header: e/n/u-baseline positions are relative to a base station: write llh \
                 or xyz (out-solformat=llh or xyz)"
                    .into(),
            ));
        }
        let form = if body.contains("latitude(deg)") {
            Some(PosForm::LlhDeg)
        } else if body.contains("latitude(d'\")") {
            Some(PosForm::LlhDms)
        } else if body.contains("x-ecef(m)") {
            Some(PosForm::Xyz)
        } else {
            None
        };
        if let Some(f) = form {
            layout.form = Some(f);
            layout.time = match body.split_whitespace().next() {
                Some("GPST") => TimeSystem::Gpst,
                Some("UTC") => TimeSystem::Utc,
                Some("JST") => TimeSystem::Jst,
                other => {
                    return Err(bad(
                        *ln,
                        format!(
                            "header: time system {:?} not supported (GPST, UTC or JST)",
                            other.unwrap_or("")
                        ),
                    ));
                }
            };
        }
    }
    Ok(layout)
}

/// Parses `.pos` text (BOM removed); `file` names it in errors.
pub(crate) fn parse(text: &str, file: &str) -> Result<Vec<RawEpoch>, GnssReplayError> {
    let bad = |line: usize, problem: String| GnssReplayError::Bad {
        file: file.to_string(),
        line: line as u64 + 1,
        problem,
    };
    let all: Vec<(usize, &str)> = text.lines().enumerate().collect();
    let head: Vec<(usize, &str)> = all
        .iter()
        .copied()
        .filter(|(_, l)| l.trim_start().starts_with('%'))
        .collect();
    let mut layout = header_layout(&head, &bad)?;
    let mut out = Vec::new();
    for (ln, l) in all {
        let t = l.trim();
        if t.is_empty() || t.starts_with('%') || t.starts_with('#') {
            continue;
        }
        let tok: Vec<&str> = t.split_whitespace().collect();
        let num = |i: usize, name: &str| -> Result<f64, GnssReplayError> {
            let f = tok.get(i).ok_or_else(|| {
                bad(
                    ln,
                    format!("field `{name}`: missing ({} fields)", tok.len()),
                )
            })?;
            let x: f64 = f
                .parse()
                .map_err(|_| bad(ln, format!("field `{name}`: not a number: {f:?}")))?;
            check_finite(x).map_err(|e| bad(ln, format!("field `{name}`: {e}")))
        };
        // Time: calendar (date with '/') or week + tow.
        let calendar = tok.first().is_some_and(|s| s.contains('/'));
        let time = if calendar {
            let date: Vec<&str> = tok[0].split('/').collect();
            let clock: Vec<&str> = tok.get(1).map_or(vec![], |c| c.split(':').collect());
            let int =
                |s: Option<&&str>, name: &str, lo: i64, hi: i64| -> Result<i64, GnssReplayError> {
                    let v = s
                        .and_then(|s| s.parse::<i64>().ok())
                        .filter(|v| (lo..=hi).contains(v))
                        .ok_or_else(|| {
                            bad(
                                ln,
                                format!(
                                    "field `{name}`: not a valid {name}: {:?}",
                                    s.copied().unwrap_or("")
                                ),
                            )
                        })?;
                    Ok(v)
                };
            let y = int(date.first(), "year", 1980, 2200)?;
            let mo = int(date.get(1), "month", 1, 12)?;
            let d = int(date.get(2), "day", 1, 31)?;
            let h = int(clock.first(), "hour", 0, 23)?;
            let mi = int(clock.get(1), "minute", 0, 59)?;
            let s: f64 = clock
                .get(2)
                .and_then(|s| s.parse().ok())
                .filter(|s: &f64| (0.0..61.0).contains(s))
                .ok_or_else(|| {
                    bad(
                        ln,
                        format!(
                            "field `second`: not a valid second: {:?}",
                            clock.get(2).copied().unwrap_or("")
                        ),
                    )
                })?;
            let (y, mo, d, h, mi) = (y as i32, mo as u32, d as u32, h as u32, mi as u32);
            match layout.time {
                TimeSystem::Gpst => GpsTime::from_gps_calendar(y, mo, d, h, mi, s),
                TimeSystem::Utc => {
                    GpsTime::from_utc_calendar(y, mo, d, h, mi, s, gps_minus_utc_s(y, mo, d))
                }
                TimeSystem::Jst => {
                    // JST = UTC + 9 h: the UTC date decides the leap seconds.
                    let jst_as_gps =
                        GpsTime::from_gps_calendar(y, mo, d, h, mi, s).add_s(-9.0 * 3600.0);
                    let (uy, um, ud, ..) = jst_as_gps.to_gps_calendar();
                    jst_as_gps.add_s(f64::from(gps_minus_utc_s(uy, um, ud)))
                }
            }
        } else {
            let week = num(0, "GPS week")?;
            let tow = num(1, "time of week")?;
            if week < 0.0 || week.fract() != 0.0 || !(0.0..604_800.0).contains(&tow) {
                return Err(bad(
                    ln,
                    format!(
                        "field `time`: not a GPS week and time of week: {} {}",
                        tok[0],
                        tok.get(1).unwrap_or(&"")
                    ),
                ));
            }
            let g = GpsTime::from_week_tow(week as u32, tow);
            match layout.time {
                TimeSystem::Gpst => g,
                TimeSystem::Utc | TimeSystem::Jst => {
                    return Err(bad(ln, "field `time`: week/tow with a UTC or JST header; write GPST (out-timesys=gpst)".into()));
                }
            }
        };
        // Position form: the header's, else from the values.
        let form = match layout.form {
            Some(f) => f,
            None => {
                let (a, b, c) = (
                    num(2, "position 1")?,
                    num(3, "position 2")?,
                    num(4, "position 3")?,
                );
                let f = if (a * a + b * b + c * c).sqrt() > 1e6 {
                    PosForm::Xyz
                } else {
                    PosForm::LlhDeg
                };
                layout.form = Some(f);
                f
            }
        };
        let npos = if form == PosForm::LlhDms { 7 } else { 3 };
        let i0 = 2 + npos;
        let (pos, frame, names) = match form {
            PosForm::Xyz => {
                let p = Vector3::new(
                    num(2, "x-ecef(m)")?,
                    num(3, "y-ecef(m)")?,
                    num(4, "z-ecef(m)")?,
                );
                check_ecef_m(&p)
                    .map_err(|e| bad(ln, format!("fields `x-ecef(m)`..`z-ecef(m)`: {e}")))?;
                (
                    p,
                    Frame::Ecef,
                    [
                        "sdx(m)", "sdy(m)", "sdz(m)", "sdxy(m)", "sdyz(m)", "sdzx(m)",
                    ],
                )
            }
            PosForm::LlhDeg | PosForm::LlhDms => {
                let (lat, lon, h) = if form == PosForm::LlhDeg {
                    (
                        num(2, "latitude(deg)")?,
                        num(3, "longitude(deg)")?,
                        num(4, "height(m)")?,
                    )
                } else {
                    let dms = |i: usize, name: &str| -> Result<f64, GnssReplayError> {
                        let d = num(i, name)?;
                        let m = num(i + 1, name)?;
                        let s = num(i + 2, name)?;
                        if !(0.0..60.0).contains(&m) || !(0.0..60.0).contains(&s) {
                            return Err(bad(
                                ln,
                                format!(
                                    "field `{name}`: minutes/seconds outside [0, 60): {d} {m} {s}"
                                ),
                            ));
                        }
                        // RTKLIB writes the sign on the degrees ("-35 07 55.4").
                        let sign = if d < 0.0 || tok[i].starts_with('-') {
                            -1.0
                        } else {
                            1.0
                        };
                        Ok(sign * (d.abs() + m / 60.0 + s / 3600.0))
                    };
                    (
                        dms(2, "latitude(d'\")")?,
                        dms(5, "longitude(d'\")")?,
                        num(8, "height(m)")?,
                    )
                };
                let lat_name = if form == PosForm::LlhDeg {
                    "latitude(deg)"
                } else {
                    "latitude(d'\")"
                };
                let lon_name = if form == PosForm::LlhDeg {
                    "longitude(deg)"
                } else {
                    "longitude(d'\")"
                };
                let lat =
                    check_lat_deg(lat).map_err(|e| bad(ln, format!("field `{lat_name}`: {e}")))?;
                let lon =
                    check_lon_deg(lon).map_err(|e| bad(ln, format!("field `{lon_name}`: {e}")))?;
                let h =
                    check_height_m(h).map_err(|e| bad(ln, format!("field `height(m)`: {e}")))?;
                (
                    geodetic_to_ecef(&Geodetic::from_degrees(lat, lon, h)),
                    Frame::Ned,
                    [
                        "sdn(m)", "sde(m)", "sdu(m)", "sdne(m)", "sdeu(m)", "sdun(m)",
                    ],
                )
            }
        };
        let q = num(i0, "Q")?;
        let quality = Quality::from_rtklib_q(q as i64)
            .filter(|_| q.fract() == 0.0)
            .ok_or_else(|| bad(ln, format!("field `Q`: {q} is not a solution quality 1..6 (fix, float, sbas, dgps, single, ppp)")))?;
        let ns = num(i0 + 1, "ns")?;
        if ns < 0.0 || ns.fract() != 0.0 || ns > 999.0 {
            return Err(bad(ln, format!("field `ns`: not a satellite count: {ns}")));
        }
        let sd: Vec<f64> = (0..6)
            .map(|k| num(i0 + 2 + k, names[k]))
            .collect::<Result<_, _>>()?;
        for k in 0..3 {
            check_pos_sigma_m(sd[k]).map_err(|e| bad(ln, format!("field `{}`: {e}", names[k])))?;
        }
        let cov = covariance(&sd, frame);
        // Velocity block after age and ratio, when present.
        let iv = i0 + 2 + 6 + 2;
        let vel = if tok.len() >= iv + 9 {
            let vnames: [&str; 9] = match form {
                PosForm::Xyz => [
                    "vx(m/s)", "vy(m/s)", "vz(m/s)", "sdvx", "sdvy", "sdvz", "sdvxy", "sdvyz",
                    "sdvzx",
                ],
                _ => [
                    "vn(m/s)", "ve(m/s)", "vu(m/s)", "sdvn", "sdve", "sdvu", "sdvne", "sdveu",
                    "sdvun",
                ],
            };
            let v: Vec<f64> = (0..9)
                .map(|k| num(iv + k, vnames[k]))
                .collect::<Result<_, _>>()?;
            if v.iter().all(|x| *x == 0.0) {
                RawVelocity::None
            } else {
                for k in 3..6 {
                    check_vel_sigma_mps(v[k])
                        .map_err(|e| bad(ln, format!("field `{}`: {e}", vnames[k])))?;
                }
                let vel_ecef = match form {
                    PosForm::Xyz => Vector3::new(v[0], v[1], v[2]),
                    _ => {
                        let g = navbox_common::earth::ecef_to_geodetic(&pos);
                        c_ned_to_ecef(g.lat_rad, g.lon_rad) * Vector3::new(v[0], v[1], -v[2])
                    }
                };
                check_speed_mps(&vel_ecef).map_err(|e| bad(ln, format!("velocity: {e}")))?;
                RawVelocity::Full {
                    vel_ecef_mps: vel_ecef,
                    cov: Some(covariance(&v[3..9], frame)),
                }
            }
        } else if tok.len() == iv || tok.len() == iv - 2 {
            // Without velocity (age and ratio optional in some writers).
            RawVelocity::None
        } else {
            return Err(bad(
                ln,
                format!(
                    "{} fields: expected {} (or {} with velocity) for this layout",
                    tok.len(),
                    iv,
                    iv + 9
                ),
            ));
        };
        out.push(RawEpoch {
            line: ln as u64 + 1,
            time: FileTime::Gps(time),
            fix: Some(RawFix {
                pos_ecef_m: pos,
                pos_cov: Some(cov),
                vel,
                quality: Some(quality),
                sats_used: Some(ns as u16),
                hdop: None,
                pdop: None,
            }),
        });
    }
    Ok(out)
}

/// Covariance from RTKLIB's `sd1 sd2 sd3 sd12 sd23 sd31` (cross terms `sign(c) sqrt|c|`),
/// in ECEF (xyz) or NED (llh, given as north/east/up). Not positive definite after
/// rounding: the diagonal only.
fn covariance(sd: &[f64], frame: Frame) -> Cov {
    let c = |s: f64| s.signum() * s * s;
    let (v1, v2, v3) = (sd[0] * sd[0], sd[1] * sd[1], sd[2] * sd[2]);
    let (c12, c23, c31) = (c(sd[3]), c(sd[4]), c(sd[5]));
    let m = match frame {
        Frame::Ecef => Matrix3::new(v1, c12, c31, c12, v2, c23, c31, c23, v3),
        // n, e, u -> n, e, d: covariances with the third axis change sign.
        Frame::Ned => Matrix3::new(v1, c12, -c31, c12, v2, -c23, -c31, -c23, v3),
    };
    let m = if m.cholesky().is_some() {
        m
    } else {
        Matrix3::from_diagonal(&Vector3::new(v1, v2, v3))
    };
    Cov { m, frame }
}

#[cfg(test)]
mod tests {
    use super::super::*;
    use navbox_common::earth::ecef_to_geodetic;

    const XYZ: &str = "% program   : RTKLIB ver.2.4.3\n\
% (x/y/z-ecef=WGS84,Q=1:fix,2:float,3:sbas,4:dgps,5:single,6:ppp,ns=# of satellites)\n\
%  GPST              x-ecef(m)      y-ecef(m)      z-ecef(m)   Q  ns   sdx(m)   sdy(m)   sdz(m)  sdxy(m)  sdyz(m)  sdzx(m) age(s)  ratio\n\
1316 518400.000  -3978242.1417   3382841.4873   3649902.2001   5   8   3.9513   4.9993   3.4203  -3.9164   3.2210  -2.6139   0.00    0.0\n\
1316 518430.000  -3978242.1416   3382841.8470   3649902.4963   1   8   0.0040   0.0050   0.0030   0.0000   0.0000   0.0000   1.00  999.9\n";

    const LLH: &str = "% (lat/lon/height=WGS84/ellipsoidal,Q=1:fix,2:float,3:sbas,4:dgps,5:single,6:ppp,ns=# of satellites)\n\
%  GPST                  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio\n\
2005/04/02 00:00:00.000   35.132062061  139.624297408    75.4613   5   8   2.8437   2.4327   6.1887   1.1128  -2.7934  -2.6062   0.00    0.0\n\
2005/04/02 00:00:30.000   35.132063036  139.624294400    75.8223   5   8   2.8510   2.4312   6.1802   1.1136  -2.7836  -2.6110   0.00    0.0\n";

    fn log(text: &str) -> Result<GnssLog, GnssReplayError> {
        parse_gnss_log(text, "r.pos", GnssFileFormat::Auto, 1316, 518_400.0)
    }

    /// The refusal of an epoch before the start names the start to set; set to the digit,
    /// it is accepted (the comparison is in whole nanoseconds, as the epoch is kept), for a
    /// calendar epoch against a week/tow start and for sub-millisecond epochs.
    #[test]
    fn the_advised_start_is_accepted_to_the_digit() {
        let head = "%  GPST                  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio\n";
        for (first, tow) in [
            ("2025/08/28 17:30:39.749", 408_639.749),
            ("2025/08/28 17:30:39.7496", 408_639.749_6),
            ("2025/08/28 17:30:39.999999999", 408_639.999_999_999),
            ("2381 408639.123456789", 408_639.123_456_789),
        ] {
            let text = format!(
                "{head}{first}   40.096691600 -105.147166500  1601.4350   1  25   0.0099   0.0099   0.0100   0.0000   0.0000   0.0000   0.00    0.0\n"
            );
            // The epoch itself as the start, written as the user would write it.
            let l = parse_gnss_log(&text, "w.pos", GnssFileFormat::Auto, 2381, tow)
                .unwrap_or_else(|e| panic!("{first}: {e}"));
            assert_eq!((l.epochs[0].t_s * 1e9).round(), 0.0, "{first}");
            // A start 1 ms later is refused; the advice, followed to the digit, is accepted.
            let e = parse_gnss_log(&text, "w.pos", GnssFileFormat::Auto, 2381, tow + 1e-3)
                .unwrap_err()
                .to_string();
            let advised: f64 = e
                .split("(week 2381, tow ")
                .nth(1)
                .and_then(|r| r.split(' ').next())
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("no tow in {e}"));
            let l = parse_gnss_log(&text, "w.pos", GnssFileFormat::Auto, 2381, advised)
                .unwrap_or_else(|e| panic!("{first}: the advised start {advised} refused: {e}"));
            assert_eq!((l.epochs[0].t_s * 1e9).round(), 0.0, "{first}");
        }
    }

    #[test]
    fn xyz_with_week_tow_and_the_q_flag() {
        let l = log(XYZ).unwrap();
        assert_eq!(l.format, GnssFileFormat::RtklibPos);
        assert_eq!(l.epochs.len(), 2);
        assert_eq!((l.epochs[0].t_s, l.epochs[1].t_s), (0.0, 30.0));
        let f = l.epochs[0].fix.unwrap();
        assert_eq!(f.pos_ecef_m.x, -3978242.1417);
        assert_eq!(f.quality, Some(Quality::Single));
        assert_eq!(f.sats_used, Some(8));
        let c = f.pos_cov_ecef_m2.unwrap();
        assert!((c[(0, 0)] - 3.9513f64.powi(2)).abs() < 1e-9);
        assert!((c[(0, 1)] + 3.9164f64.powi(2)).abs() < 1e-9, "sign kept");
        assert!((c[(0, 2)] + 2.6139f64.powi(2)).abs() < 1e-9, "sdzx is x-z");
        // The fix's 4 mm is floored to 2 cm... per local axis, in the replay.
        let r = replay_from_log(&l);
        let p = &r.pvts[1];
        let g = ecef_to_geodetic(&Vector3::from(p.pos_ecef_m));
        let cn = c_ned_to_ecef(g.lat_rad, g.lon_rad);
        let ned = cn.transpose() * Matrix3::from_row_slice(&p.pos_cov_ecef_m2) * cn;
        for i in 0..3 {
            assert!(ned[(i, i)].sqrt() >= 0.02 - 1e-12, "{ned}");
        }
        // No velocity in the file: differenced from the two positions.
        assert_eq!(r.velocities_differenced, 2);
        let v = Vector3::from(p.vel_ecef_mps);
        assert!((v.y - (3382841.8470 - 3382841.4873) / 30.0).abs() < 1e-9);
    }

    #[test]
    fn llh_calendar_and_utc() {
        let l = log(LLH).unwrap();
        let f = l.epochs[0].fix.unwrap();
        let g = ecef_to_geodetic(&f.pos_ecef_m);
        assert!((g.lat_rad.to_degrees() - 35.132062061).abs() < 1e-9);
        assert!((g.height_m - 75.4613).abs() < 1e-6);
        assert_eq!(l.epochs[1].t_s, 30.0);
        // NEU cross terms: n-u covariance (sdun) becomes -n-d in NED.
        let cn = c_ned_to_ecef(g.lat_rad, g.lon_rad);
        let ned = cn.transpose() * f.pos_cov_ecef_m2.unwrap() * cn;
        assert!((ned[(0, 2)] - 2.6062f64.powi(2)).abs() < 1e-6, "{ned}");
        assert!((ned[(2, 2)] - 6.1887f64.powi(2)).abs() < 1e-6);
        // UTC epochs: 23:59:47 UTC on 2005-04-01 is 00:00:00 GPST (13 leap seconds).
        let utc = LLH
            .replace("%  GPST ", "%  UTC  ")
            .replace("2005/04/02 00:00:00.000", "2005/04/01 23:59:47.000")
            .replace("2005/04/02 00:00:30.000", "2005/04/02 00:00:17.000");
        let u = log(&utc).unwrap();
        assert_eq!((u.epochs[0].t_s, u.epochs[1].t_s), (0.0, 30.0));
        let jst = LLH
            .replace("%  GPST ", "%  JST  ")
            .replace("2005/04/02 00:00:00.000", "2005/04/02 08:59:47.000")
            .replace("2005/04/02 00:00:30.000", "2005/04/02 09:00:17.000");
        assert_eq!(log(&jst).unwrap().epochs[1].t_s, 30.0);
        // Velocity block of zeros: no velocity (RTKLIB without Doppler).
        let zeros = "    0.00000    0.00000    0.00000   0.00000  0.00000  0.00000  0.00000  0.00000  0.00000";
        let with_v: String = LLH
            .lines()
            .map(|l| {
                if l.starts_with('%') {
                    format!("{l}\n")
                } else {
                    format!("{l}{zeros}\n")
                }
            })
            .collect();
        let v = log(&with_v).unwrap();
        assert!(v.epochs[0].fix.unwrap().vel_ecef_mps.is_none());
        let moving = with_v.replacen(zeros, "    1.00000    2.00000   -0.50000   0.01000  0.01000  0.02000  0.00000  0.00000  0.00000", 1);
        let m = log(&moving).unwrap().epochs[0].fix.unwrap();
        let vn = cn.transpose() * m.vel_ecef_mps.unwrap();
        assert!((vn - Vector3::new(1.0, 2.0, 0.5)).norm() < 1e-9, "{vn}");
    }

    #[test]
    fn bad_lines_are_refused_naming_line_and_field() {
        let e = |t: String| log(&t).unwrap_err().to_string();
        let m = e(LLH.replace("35.132063036", "100.000000000"));
        assert!(
            m.starts_with("r.pos:4: field `latitude(deg)`: latitude 100 deg"),
            "{m}"
        );
        let m = e(LLH.replacen("2.8510", "0.0000", 1));
        assert!(m.starts_with("r.pos:4: field `sdn(m)`: sigma 0 m"), "{m}");
        let m = e(LLH.replacen("2.8510", "1e30", 1));
        assert!(m.starts_with("r.pos:4: field `sdn(m)`: sigma 1e30"), "{m}");
        let m = e(LLH.replacen("75.8223", "nan", 1));
        assert!(
            m.starts_with("r.pos:4: field `height(m)`: not finite"),
            "{m}"
        );
        let m = e(LLH.replacen("   5   8   2.8510", "   7   8   2.8510", 1));
        assert!(m.starts_with("r.pos:4: field `Q`: 7 is not"), "{m}");
        let m = e(LLH.replacen("2.7836  -2.6110   0.00    0.0", "2.7836", 1));
        assert!(
            m.starts_with("r.pos:4: field `sdun(m)`: missing (12 fields)"),
            "{m}"
        );
        let m = e(XYZ.replacen("3382841.8470", "3382841.84x0", 1));
        assert!(
            m.starts_with("r.pos:5: field `y-ecef(m)`: not a number"),
            "{m}"
        );
        let m = e(LLH.replace("WGS84/ellipsoidal", "WGS84/geodetic"));
        assert!(
            m.starts_with("r.pos:1: header: heights are geodetic"),
            "{m}"
        );
        // Before the scenario start: the start it needs.
        let m = parse_gnss_log(XYZ, "r.pos", GnssFileFormat::Auto, 1712, 259_200.0)
            .unwrap_err()
            .to_string();
        assert!(
            m.starts_with("r.pos:4: epoch 2005-04-02 00:00:00.000 GPST (week 1316"),
            "{m}"
        );
        assert!(m.contains("start.gps_week = 1316"), "{m}");
    }

    #[test]
    fn headerless_lines_and_dms() {
        let body: String = XYZ
            .lines()
            .filter(|l| !l.starts_with('%'))
            .map(|l| format!("{l}\n"))
            .collect();
        let l = log(&body).unwrap();
        assert_eq!(l.epochs[0].fix.unwrap().pos_ecef_m.z, 3649902.2001);
        let dms = "% (lat/lon/height=WGS84/ellipsoidal,Q=1:fix)\n\
%  GPST                    latitude(d'\")   longitude(d'\")  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)  sdne(m)  sdeu(m)  sdue(m) age(s)  ratio\n\
2005/04/02 00:00:00.000   35 07 55.42342  139 37 27.47067    75.4613   5   8   2.8437   2.4327   6.1887   1.1128  -2.7934  -2.6062   0.00    0.0\n";
        let f = log(dms).unwrap().epochs[0].fix.unwrap();
        let g = ecef_to_geodetic(&f.pos_ecef_m);
        assert!((g.lat_rad.to_degrees() - (35.0 + 7.0 / 60.0 + 55.42342 / 3600.0)).abs() < 1e-12);
    }
}
