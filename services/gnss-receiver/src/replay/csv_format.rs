//! GNSS CSV: navbox's replay columns, and the `gnss_pvt.csv` of `navbox export`.
//!
//! A header row is required; its columns are matched by name (any order), and must be
//! exactly one of these sets (an unknown or missing column refuses the file, naming it):
//!
//! | frame | columns |
//! |---|---|
//! | ECEF | `t_s,x_ecef_m,y_ecef_m,z_ecef_m,vx_ecef_mps,vy_ecef_mps,vz_ecef_mps,pos_sigma_m,vel_sigma_mps` |
//! | geodetic | `t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps` |
//! | `navbox export` | the columns of its `gnss_pvt.csv` (`t_valid_ns`, `pos_ecef_x_m`, ..., full covariances, `flags`, `fix_type`, ...) |
//!
//! plus, for the first two, an optional `quality` column: `fix`, `float`, `sbas`, `dgps`,
//! `single`, `ppp`, `dr` or an RTKLIB Q number 1..6 (see [`super::Quality`] for the sigma
//! floors it sets).
//!
//! `t_s` is the measurement epoch in scenario time (s); the position is of the antenna
//! (WGS-84, ellipsoidal height); velocity in ECEF or local north/east/down; `pos_sigma_m`
//! and `vel_sigma_mps` are 1-sigma per axis (`sigma^2 I`). `#` starts a comment line. An
//! exported row without `pvt_flags::VALID` is a no-fix epoch.

use super::{
    Cov, FileTime, Frame, GnssReplayError, Quality, RawEpoch, RawFix, RawVelocity, check_ecef_m,
    check_finite, check_height_m, check_lat_deg, check_lon_deg, check_pos_sigma_m, check_speed_mps,
    check_vel_sigma_mps,
};
use nalgebra::{Matrix3, Vector3};
use navbox_common::earth::{Geodetic, c_ned_to_ecef, geodetic_to_ecef};
use navbox_protocol::describe::column_names;
use navbox_protocol::{GnssPvt, pvt_flags};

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
/// The columns of `navbox export`'s `gnss_pvt.csv`: those of the PVT's description in the
/// protocol crate (`navbox_protocol::describe`), so a field added to the message is read
/// back without an edit here.
pub fn export_columns() -> Vec<String> {
    column_names::<GnssPvt>()
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Layout {
    Ecef,
    Geodetic,
    Export,
}

/// Column positions by name.
struct Columns {
    layout: Layout,
    names: Vec<String>,
    quality: Option<usize>,
}

impl Columns {
    fn of(&self, name: &str) -> usize {
        // Present by construction (the header matched a layout).
        self.names.iter().position(|n| n == name).unwrap_or(0)
    }
}

fn header(cols: &[&str]) -> Result<Columns, String> {
    let names: Vec<String> = cols.iter().map(|c| c.to_string()).collect();
    let has = |set: &[&str]| set.iter().all(|c| cols.contains(c));
    let export = export_columns();
    let export: Vec<&str> = export.iter().map(String::as_str).collect();
    let candidates: [(Layout, &[&str]); 3] = [
        (Layout::Ecef, &ECEF_COLUMNS),
        (Layout::Geodetic, &GEODETIC_COLUMNS),
        (Layout::Export, &export),
    ];
    let expected = || {
        format!(
            "expected `{}` or `{}` (each with an optional `quality`), or navbox export's gnss_pvt.csv",
            ECEF_COLUMNS.join(","),
            GEODETIC_COLUMNS.join(",")
        )
    };
    // The layout with the most of its columns present decides which names are wrong.
    let (layout, set) = candidates
        .iter()
        .max_by_key(|(_, set)| set.iter().filter(|c| cols.contains(c)).count())
        .copied()
        .unwrap_or((Layout::Ecef, &ECEF_COLUMNS));
    let matched = set.iter().filter(|c| cols.contains(c)).count();
    if matched == 0 {
        return Err(format!(
            "unknown header `{}` ({})",
            cols.join(","),
            expected()
        ));
    }
    for (i, c) in cols.iter().enumerate() {
        if cols[..i].contains(c) {
            return Err(format!("header: column `{c}` appears twice"));
        }
        let optional = *c == "quality" && layout != Layout::Export;
        if !set.contains(c) && !optional {
            return Err(format!(
                "unknown header `{}`: column `{c}` is not one of the {} layout ({})",
                cols.join(","),
                match layout {
                    Layout::Ecef => "ECEF",
                    Layout::Geodetic => "geodetic",
                    Layout::Export => "navbox export",
                },
                expected()
            ));
        }
    }
    if !has(set) {
        let missing: Vec<&str> = set.iter().filter(|c| !cols.contains(c)).copied().collect();
        return Err(format!(
            "unknown header `{}`: missing column(s) `{}` ({})",
            cols.join(","),
            missing.join("`, `"),
            expected()
        ));
    }
    let quality = cols.iter().position(|c| *c == "quality");
    Ok(Columns {
        layout,
        names,
        quality,
    })
}

/// Parses the CSV text (BOM already removed) into epochs; `file` names it in errors.
pub(crate) fn parse(text: &str, file: &str) -> Result<Vec<RawEpoch>, GnssReplayError> {
    let bad = |line: usize, problem: String| GnssReplayError::Bad {
        file: file.to_string(),
        line: line as u64 + 1,
        problem,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let Some((hl, head)) = lines.next() else {
        return Err(bad(0, "no header row".into()));
    };
    let head_cols: Vec<&str> = head.split(',').map(str::trim).collect();
    let cols = header(&head_cols).map_err(|p| bad(hl, p))?;
    let n = cols.names.len();
    let mut out = Vec::new();
    for (ln, l) in lines {
        // The csv crate splits the row (quoted fields, padding) once the line is known.
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(false)
            .trim(csv::Trim::All)
            .from_reader(l.as_bytes());
        let rec = match rdr.records().next() {
            Some(Ok(r)) => r,
            _ => return Err(bad(ln, "unreadable CSV row".into())),
        };
        if rec.len() != n {
            return Err(bad(ln, format!("{} columns, expected {n}", rec.len())));
        }
        let num = |name: &str| -> Result<f64, GnssReplayError> {
            let f = rec.get(cols.of(name)).unwrap_or("");
            let x: f64 = f
                .parse()
                .map_err(|_| bad(ln, format!("column `{name}`: not a number: {f:?}")))?;
            check_finite(x).map_err(|e| bad(ln, format!("column `{name}`: {e}: {f:?}")))
        };
        let check = |name: &str, r: Result<f64, String>| {
            r.map_err(|e| bad(ln, format!("column `{name}`: {e}")))
        };
        let quality = match cols.quality {
            Some(i) => {
                let v = rec.get(i).unwrap_or("");
                Some(Quality::from_name(v).ok_or_else(|| {
                    bad(
                        ln,
                        format!(
                            "column `quality`: unknown quality {v:?} (fix, float, sbas, dgps, \
                             single, ppp, dr, or RTKLIB Q 1..6)"
                        ),
                    )
                })?)
            }
            None => None,
        };
        let epoch = match cols.layout {
            Layout::Ecef | Layout::Geodetic => {
                let t = num("t_s")?;
                let ps = check("pos_sigma_m", check_pos_sigma_m(num("pos_sigma_m")?))?;
                let vs = check("vel_sigma_mps", check_vel_sigma_mps(num("vel_sigma_mps")?))?;
                let (pos, vel, frame) = if cols.layout == Layout::Geodetic {
                    let lat = check("lat_deg", check_lat_deg(num("lat_deg")?))?;
                    let lon = check("lon_deg", check_lon_deg(num("lon_deg")?))?;
                    let h = check("height_m", check_height_m(num("height_m")?))?;
                    let g = Geodetic::from_degrees(lat, lon, h);
                    let c = c_ned_to_ecef(g.lat_rad, g.lon_rad);
                    let ned = Vector3::new(num("vn_mps")?, num("ve_mps")?, num("vd_mps")?);
                    (geodetic_to_ecef(&g), c * ned, Frame::Ned)
                } else {
                    let p = Vector3::new(num("x_ecef_m")?, num("y_ecef_m")?, num("z_ecef_m")?);
                    check_ecef_m(&p)
                        .map_err(|e| bad(ln, format!("columns `x_ecef_m`..`z_ecef_m`: {e}")))?;
                    let v = Vector3::new(
                        num("vx_ecef_mps")?,
                        num("vy_ecef_mps")?,
                        num("vz_ecef_mps")?,
                    );
                    (p, v, Frame::Ecef)
                };
                check_speed_mps(&vel).map_err(|e| bad(ln, format!("velocity: {e}")))?;
                RawEpoch {
                    line: ln as u64 + 1,
                    time: FileTime::Scenario(t),
                    fix: Some(RawFix {
                        pos_ecef_m: pos,
                        pos_cov: Some(Cov::diag([ps; 3], frame)),
                        vel: RawVelocity::Full {
                            vel_ecef_mps: vel,
                            cov: Some(Cov::diag([vs; 3], frame)),
                        },
                        quality,
                        sats_used: None,
                        hdop: None,
                        pdop: None,
                    }),
                }
            }
            Layout::Export => {
                let t_ns = num("t_valid_ns")?;
                if t_ns < 0.0 || t_ns.fract() != 0.0 {
                    return Err(bad(
                        ln,
                        format!("column `t_valid_ns`: not a whole number of ns >= 0: {t_ns}"),
                    ));
                }
                let flags = num("flags")? as u32;
                let t = FileTime::Scenario(t_ns * 1e-9);
                let fix = if flags & pvt_flags::VALID == 0 {
                    None
                } else {
                    let p = Vector3::new(
                        num("pos_ecef_x_m")?,
                        num("pos_ecef_y_m")?,
                        num("pos_ecef_z_m")?,
                    );
                    check_ecef_m(&p)
                        .map_err(|e| bad(ln, format!("columns `pos_ecef_*_m`: {e}")))?;
                    let v = Vector3::new(
                        num("vel_ecef_x_mps")?,
                        num("vel_ecef_y_mps")?,
                        num("vel_ecef_z_mps")?,
                    );
                    check_speed_mps(&v).map_err(|e| bad(ln, format!("velocity: {e}")))?;
                    let cov = |prefix: &str,
                               unit: &str,
                               vel: bool|
                     -> Result<Matrix3<f64>, GnssReplayError> {
                        let g = |ij: &str| num(&format!("{prefix}_{ij}_{unit}"));
                        let (xx, xy, xz, yy, yz, zz) =
                            (g("xx")?, g("xy")?, g("xz")?, g("yy")?, g("yz")?, g("zz")?);
                        for (ij, v) in [("xx", xx), ("yy", yy), ("zz", zz)] {
                            let name = format!("{prefix}_{ij}_{unit}");
                            let s = v.max(0.0).sqrt();
                            let r = if v <= 0.0 {
                                Err(format!("variance {v} is not > 0"))
                            } else if vel {
                                check_vel_sigma_mps(s)
                            } else {
                                check_pos_sigma_m(s)
                            };
                            r.map_err(|e| bad(ln, format!("column `{name}`: {e}")))?;
                        }
                        Ok(Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz))
                    };
                    let pc = cov("pos_cov_ecef", "m2", false)?;
                    let vc = cov("vel_cov_ecef", "m2ps2", true)?;
                    let opt = |name: &str| -> Result<Option<f64>, GnssReplayError> {
                        let x = num(name)?;
                        Ok((x > 0.0).then_some(x))
                    };
                    Some(RawFix {
                        pos_ecef_m: p,
                        pos_cov: Some(Cov {
                            m: pc,
                            frame: Frame::Ecef,
                        }),
                        vel: RawVelocity::Full {
                            vel_ecef_mps: v,
                            cov: Some(Cov {
                                m: vc,
                                frame: Frame::Ecef,
                            }),
                        },
                        quality: None,
                        sats_used: opt("sats_used")?.map(|x| x as u16),
                        hdop: opt("hdop")?,
                        pdop: opt("pdop")?,
                    })
                };
                RawEpoch {
                    line: ln as u64 + 1,
                    time: t,
                    fix,
                }
            }
        };
        out.push(epoch);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::super::*;
    use nalgebra::Vector3;

    const ECEF: &str = "t_s,x_ecef_m,y_ecef_m,z_ecef_m,vx_ecef_mps,vy_ecef_mps,vz_ecef_mps,pos_sigma_m,vel_sigma_mps\n";
    const GEO: &str =
        "t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps\n";

    fn err(text: &str) -> String {
        parse_gnss_replay(text, "g.csv", 1712, 0.0)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn parses_ecef_and_geodetic_rows() {
        let text = format!(
            "# log\n{ECEF}0.0,2849886.7,2196297.2,5248995.9,0,0,0,0.5,0.05\n0.1,2849886.7,2196297.2,5248995.9,1,0,0,0.5,0.05\n"
        );
        let r = parse_gnss_replay(&text, "g.csv", 1712, 0.0).unwrap();
        assert_eq!(r.pvts.len(), 2);
        assert_eq!(r.format, GnssFileFormat::Csv);
        assert_eq!(r.pvts[1].header.t_valid_ns, 100_000_000);
        assert_eq!(r.pvts[1].vel_cov_ecef_m2ps2[4], 0.05 * 0.05);
        assert_eq!(r.pvts[1].pos_cov_ecef_m2[8], 0.5 * 0.5);
        assert_eq!(r.with_quality, 0);
        let geo = format!("{GEO}0.0,55.75,37.62,200,1,0,0,0.5,0.05\n");
        let g = parse_gnss_replay(&geo, "g.csv", 1712, 0.0).unwrap();
        let v = Vector3::from(g.pvts[0].vel_ecef_mps);
        assert!((v.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_bom_and_any_column_order_are_accepted() {
        let text = format!("\u{feff}{ECEF}0.0,2849886.7,2196297.2,5248995.9,0,0,0,0.5,0.05\n");
        assert_eq!(
            parse_gnss_replay(&text, "g.csv", 1712, 0.0)
                .unwrap()
                .pvts
                .len(),
            1
        );
        let text = "pos_sigma_m,vel_sigma_mps,t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps\n\
                    0.5,0.05,0.0,55.75,37.62,200,0,0,0\n";
        assert_eq!(
            parse_gnss_replay(text, "g.csv", 1712, 0.0)
                .unwrap()
                .pvts
                .len(),
            1
        );
    }

    #[test]
    fn the_quality_column_floors_the_sigmas() {
        let text = String::from(
            "t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps,quality\n\
             0.0,55.75,37.62,200,0,0,0,0.01,0.001,fix\n\
             0.1,55.75,37.62,200,0,0,0,0.01,0.001,2\n\
             0.2,55.75,37.62,200,0,0,0,3.0,0.2,single\n",
        );
        let r = parse_gnss_replay(&text, "g.csv", 1712, 0.0).unwrap();
        assert_eq!(r.with_quality, 3);
        let var = |k: usize| {
            (r.pvts[k].pos_cov_ecef_m2[0]
                + r.pvts[k].pos_cov_ecef_m2[4]
                + r.pvts[k].pos_cov_ecef_m2[8])
                / 3.0
        };
        let vvar = |k: usize| {
            (r.pvts[k].vel_cov_ecef_m2ps2[0]
                + r.pvts[k].vel_cov_ecef_m2ps2[4]
                + r.pvts[k].vel_cov_ecef_m2ps2[8])
                / 3.0
        };
        // 1 cm "fix" -> 2 cm; 1 cm "float" -> 10 cm; 3 m "single" as written.
        assert!((var(0).sqrt() - 0.02).abs() < 1e-9, "{}", var(0).sqrt());
        assert!((var(1).sqrt() - 0.10).abs() < 1e-9);
        assert!((var(2).sqrt() - 3.0).abs() < 1e-9);
        assert!((vvar(0).sqrt() - 0.02).abs() < 1e-9);
        assert!((vvar(2).sqrt() - 0.2).abs() < 1e-9);
        let e = err(&text.replace(",fix\n", ",rtk\n"));
        assert!(
            e.starts_with("g.csv:2: column `quality`: unknown quality \"rtk\""),
            "{e}"
        );
    }

    #[test]
    fn navbox_export_rows_replay_with_their_full_covariances() {
        let head = super::export_columns().join(",");
        let row = |seq: u32, t_ns: u64, flags: u32| {
            format!(
                "{seq},{t_ns},0,2,0,2849886.7,2196297.2,5248995.9,1.5,0,-0.5,\
                 0.04,0.01,0,0.05,0,0.09,0.0004,0,0,0.0004,0,0.0009,\
                 1e-4,1e-8,1e-18,1e-20,1712,259200.1,{flags},1.8,0.9,1.5,8,11,3\n"
            )
        };
        let text = format!(
            "{head}\n{}{}",
            row(0, 100_000_000, 1),
            row(1, 200_000_000, 0)
        );
        let r = parse_gnss_replay(&text, "gnss_pvt.csv", 1712, 259_200.0).unwrap();
        assert_eq!(r.pvts.len(), 2);
        let p = &r.pvts[0];
        assert_eq!(p.header.t_valid_ns, 100_000_000);
        assert_eq!(
            p.pos_cov_ecef_m2,
            [0.04, 0.01, 0.0, 0.01, 0.05, 0.0, 0.0, 0.0, 0.09]
        );
        assert_eq!(p.vel_cov_ecef_m2ps2[8], 0.0009);
        assert_eq!(p.vel_ecef_mps, [1.5, 0.0, -0.5]);
        assert_eq!((p.sats_used, p.hdop), (8, 0.9));
        assert_eq!(r.pvts[1].flags & navbox_protocol::pvt_flags::VALID, 0);
        assert_eq!(r.no_fix_epochs, 1);
    }

    #[test]
    fn errors_name_file_line_and_column() {
        assert_eq!(
            err(&format!("{ECEF}0.0,1,2,x,0,0,0,1,1\n")),
            "g.csv:2: column `z_ecef_m`: not a number: \"x\""
        );
        let e = err("t,x\n");
        assert!(e.starts_with("g.csv:1: unknown header"), "{e}");
        let e = err(&format!("{ECEF}0.0,1,2,3\n"));
        assert!(e.contains("4 columns"), "{e}");
        let e = err(&GEO.replace("vd_mps", "vdown_mps"));
        assert!(
            e.starts_with("g.csv:1: unknown header") && e.contains("`vdown_mps`"),
            "{e}"
        );
        // Out-of-range and non-finite values, zero and absurd sigmas.
        let row = |r: &str| err(&format!("# c\n{GEO}{r}\n"));
        let e = row("0.0,100,37.62,200,0,0,0,0.5,0.05");
        assert!(
            e.starts_with("g.csv:3: column `lat_deg`: latitude 100 deg"),
            "{e}"
        );
        let e = row("0.0,55,37.62,200,0,0,0,1e30,0.05");
        assert!(
            e.starts_with("g.csv:3: column `pos_sigma_m`: sigma 1e30"),
            "{e}"
        );
        let e = row("0.0,55,37.62,200,0,0,0,0,0.05");
        assert!(
            e.starts_with("g.csv:3: column `pos_sigma_m`: sigma 0 m is not in"),
            "{e}"
        );
        let e = row("0.0,55,37.62,200,0,0,0,0.5,0");
        assert!(e.starts_with("g.csv:3: column `vel_sigma_mps`"), "{e}");
        let e = row("0.0,55,NaN,200,0,0,0,0.5,0.05");
        assert!(
            e.starts_with("g.csv:3: column `lon_deg`: not finite"),
            "{e}"
        );
        let e = row("0.0,55,37,2e6,0,0,0,0.5,0.05");
        assert!(e.starts_with("g.csv:3: column `height_m`"), "{e}");
        let e = row("-1.0,55,37,200,0,0,0,0.5,0.05");
        assert!(
            e.starts_with("g.csv:3: time -1 s is before the scenario start"),
            "{e}"
        );
        let e = err(&format!("{ECEF}0.0,1,2,3,0,0,0,1,1\n"));
        assert!(
            e.starts_with("g.csv:2: columns `x_ecef_m`..`z_ecef_m`"),
            "{e}"
        );
    }

    #[test]
    fn duplicate_and_backwards_rows_are_rejected_and_counted_and_gaps_counted() {
        let mut text = ECEF.to_string();
        for t in [0.0, 0.1, 0.1, 0.2, 0.15, 0.5, 0.6] {
            text.push_str(&format!("{t},2849886.7,2196297.2,5248995.9,0,0,0,1,1\n"));
        }
        let log = parse_gnss_log(&text, "g.csv", GnssFileFormat::Auto, 0, 0.0).unwrap();
        assert_eq!(log.epochs.len(), 5);
        assert_eq!(log.rejected.duplicate_time, 1);
        assert_eq!(log.rejected.time_backwards, 1);
        assert_eq!(
            log.rejected_rows.iter().map(|r| r.line).collect::<Vec<_>>(),
            vec![4, 6]
        );
        assert_eq!(log.gaps, 1);
        assert_eq!(parse_gnss_replay(&text, "g.csv", 0, 0.0).unwrap().gaps, 1);
    }
}
