//! GNSS PVT replay from a CSV file: how users bring their own receiver logs.
//!
//! # Format
//! A header row is required and declares the position representation, exactly one of:
//!
//! | frame | header |
//! |---|---|
//! | ECEF | `t_s,x_ecef_m,y_ecef_m,z_ecef_m,vx_ecef_mps,vy_ecef_mps,vz_ecef_mps,pos_sigma_m,vel_sigma_mps` |
//! | geodetic | `t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps` |
//!
//! `t_s` is the measurement epoch in scenario time (s); position is of the antenna (WGS-84,
//! ellipsoidal height); velocity in ECEF or local north/east/down; `pos_sigma_m` and
//! `vel_sigma_mps` are 1-sigma per axis (the covariance is `sigma^2 I`). `#` starts a
//! comment line.
//!
//! # Policy
//! The file is refused, with file, line and column, for: a missing or unknown header, a wrong
//! column count, a non-numeric or non-finite field, a non-positive sigma, a time not after
//! the previous row (non-monotonic). Gaps longer than 1.5 times the median interval are
//! counted and reported (the nav computer bridges them by prediction).

use crate::gps_time;
use nalgebra::{Matrix3, Vector3};
use navbox_common::earth::{Geodetic, c_ned_to_ecef, geodetic_to_ecef};
use navbox_protocol::{GnssPvt, fix_type, pvt_flags};
use std::path::Path;

pub const ECEF_COLUMNS: [&str; 9] = [
    "t_s",
    "x_ecef_m",
    "y_ecef_m",
    "z_ecef_m",
    "vx_ecef_mps",
    "vy_ecef_mps",
    "vz_ecef_mps",
    "pos_sigma_m",
    "vel_sigma_mps",
];
pub const GEODETIC_COLUMNS: [&str; 9] = [
    "t_s",
    "lat_deg",
    "lon_deg",
    "height_m",
    "vn_mps",
    "ve_mps",
    "vd_mps",
    "pos_sigma_m",
    "vel_sigma_mps",
];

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
}

/// A parsed PVT file.
#[derive(Debug, Clone)]
pub struct GnssReplay {
    /// PVTs in time order, headers carrying only the time of validity.
    pub pvts: Vec<GnssPvt>,
    /// Intervals longer than 1.5 times the median.
    pub gaps: usize,
}

pub fn read_gnss_replay(
    path: &Path,
    start_gps_week: u32,
    start_gps_tow_s: f64,
) -> Result<GnssReplay, GnssReplayError> {
    let file = path.display().to_string();
    let text = navbox_common::fsutil::read_input_text(path).map_err(|e| GnssReplayError::Io {
        file: file.clone(),
        source: e.source,
    })?;
    parse_gnss_replay(&text, &file, start_gps_week, start_gps_tow_s)
}

pub fn parse_gnss_replay(
    text: &str,
    file: &str,
    week: u32,
    tow: f64,
) -> Result<GnssReplay, GnssReplayError> {
    let bad = |line: usize, problem: String| GnssReplayError::Bad {
        file: file.to_string(),
        line: line as u64 + 1,
        problem,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let Some((hl, header)) = lines.next() else {
        return Err(bad(0, "no header row".into()));
    };
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let geodetic = if cols == ECEF_COLUMNS {
        false
    } else if cols == GEODETIC_COLUMNS {
        true
    } else {
        return Err(bad(
            hl,
            format!(
                "unknown header `{header}` (expected `{}` or `{}`)",
                ECEF_COLUMNS.join(","),
                GEODETIC_COLUMNS.join(",")
            ),
        ));
    };
    let names = if geodetic {
        GEODETIC_COLUMNS
    } else {
        ECEF_COLUMNS
    };
    // The csv crate splits each row (quoted fields, padding) once the line is known.
    let mut pvts = Vec::new();
    let mut last_t: Option<f64> = None;
    for (ln, l) in lines {
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(false)
            .trim(csv::Trim::All)
            .from_reader(l.as_bytes());
        let rec = match rdr.records().next() {
            Some(Ok(r)) => r,
            _ => return Err(bad(ln, "unreadable CSV row".into())),
        };
        if rec.len() != 9 {
            return Err(bad(ln, format!("{} columns, expected 9", rec.len())));
        }
        let mut v = [0.0f64; 9];
        for (i, f) in rec.iter().enumerate() {
            let x: f64 = f
                .parse()
                .map_err(|_| bad(ln, format!("column `{}`: not a number: {f:?}", names[i])))?;
            if !x.is_finite() {
                return Err(bad(ln, format!("column `{}`: not finite: {f:?}", names[i])));
            }
            v[i] = x;
        }
        let t = v[0];
        if t < 0.0 || last_t.is_some_and(|p| t <= p) {
            return Err(bad(
                ln,
                format!("column `t_s`: time {t} not after the previous row (non-monotonic)"),
            ));
        }
        if v[7] <= 0.0 || v[8] <= 0.0 {
            return Err(bad(ln, "sigmas must be > 0".into()));
        }
        last_t = Some(t);
        let (pos, vel, c_ned) = if geodetic {
            let g = Geodetic::from_degrees(v[1], v[2], v[3]);
            let c = c_ned_to_ecef(g.lat_rad, g.lon_rad);
            (geodetic_to_ecef(&g), c * Vector3::new(v[4], v[5], v[6]), c)
        } else {
            (
                Vector3::new(v[1], v[2], v[3]),
                Vector3::new(v[4], v[5], v[6]),
                Matrix3::identity(),
            )
        };
        let _ = c_ned;
        let t_ns = (t * 1e9).round() as u64;
        let mut p = GnssPvt {
            pos_ecef_m: pos.into(),
            vel_ecef_mps: vel.into(),
            fix_type: fix_type::FIX_3D,
            flags: pvt_flags::VALID,
            ..Default::default()
        };
        p.header.t_valid_ns = t_ns;
        let (pv, vv) = (v[7] * v[7], v[8] * v[8]);
        p.pos_cov_ecef_m2 = [pv, 0.0, 0.0, 0.0, pv, 0.0, 0.0, 0.0, pv];
        p.vel_cov_ecef_m2ps2 = [vv, 0.0, 0.0, 0.0, vv, 0.0, 0.0, 0.0, vv];
        let (w, s) = gps_time(week, tow, t_ns);
        p.gps_week = w;
        p.gps_tow_s = s;
        pvts.push(p);
    }
    let mut dts: Vec<u64> = pvts
        .windows(2)
        .map(|w| w[1].header.t_valid_ns - w[0].header.t_valid_ns)
        .collect();
    dts.sort_unstable();
    let gaps = match dts.get(dts.len() / 2) {
        Some(&med) => pvts
            .windows(2)
            .filter(|w| (w[1].header.t_valid_ns - w[0].header.t_valid_ns) * 2 > med * 3)
            .count(),
        None => 0,
    };
    Ok(GnssReplay { pvts, gaps })
}

#[cfg(test)]
mod tests {
    use super::*;

    const ECEF: &str = "t_s,x_ecef_m,y_ecef_m,z_ecef_m,vx_ecef_mps,vy_ecef_mps,vz_ecef_mps,pos_sigma_m,vel_sigma_mps\n";

    #[test]
    fn parses_ecef_and_geodetic_rows() {
        let text = format!(
            "# log\n{ECEF}0.0,2849886.7,2196297.2,5248995.9,0,0,0,0.5,0.05\n0.1,2849886.7,2196297.2,5248995.9,1,0,0,0.5,0.05\n"
        );
        let r = parse_gnss_replay(&text, "g.csv", 1712, 0.0).unwrap();
        assert_eq!(r.pvts.len(), 2);
        assert_eq!(r.pvts[1].header.t_valid_ns, 100_000_000);
        assert_eq!(r.pvts[1].vel_cov_ecef_m2ps2[4], 0.05 * 0.05);
        let geo = "t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps\n0.0,55.75,37.62,200,1,0,0,0.5,0.05\n";
        let g = parse_gnss_replay(geo, "g.csv", 1712, 0.0).unwrap();
        let v = Vector3::from(g.pvts[0].vel_ecef_mps);
        assert!((v.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let e = parse_gnss_replay(&format!("{ECEF}0.0,1,2,x,0,0,0,1,1\n"), "g.csv", 0, 0.0)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "g.csv:2: column `z_ecef_m`: not a number: \"x\"");
        let e = parse_gnss_replay(
            &format!("{ECEF}0.2,1,2,3,0,0,0,1,1\n0.1,1,2,3,0,0,0,1,1\n"),
            "g.csv",
            0,
            0.0,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("g.csv:3: column `t_s`") && e.contains("non-monotonic"),
            "{e}"
        );
        let e = parse_gnss_replay("t,x\n", "g.csv", 0, 0.0)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("g.csv:1: unknown header"), "{e}");
        let e = parse_gnss_replay(&format!("{ECEF}0.0,1,2,3\n"), "g.csv", 0, 0.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("4 columns"), "{e}");
    }

    #[test]
    fn gaps_are_counted() {
        let mut text = ECEF.to_string();
        for t in [0.0, 0.1, 0.2, 0.5, 0.6] {
            text.push_str(&format!("{t},1,2,3,0,0,0,1,1\n"));
        }
        assert_eq!(parse_gnss_replay(&text, "g.csv", 0, 0.0).unwrap().gaps, 1);
    }
}
