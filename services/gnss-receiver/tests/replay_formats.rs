//! The GNSS replay formats on files real tools write: RTKLIB's `.pos` of the shared real
//! RINEX (rnx2rtkp, when installed; skipped otherwise unless `NAVBOX_REQUIRE_EXTERNAL=1`),
//! navbox's own NMEA (through its writer), and the bad-input cases of issue 10, each refused
//! naming file, line and field.

mod common;

use common::{have, out_dir, rnx2rtkp_pos};
use gnss_receiver::output::{SatInView, nmea_epoch};
use gnss_receiver::replay::{
    GnssFileFormat, Quality, read_gnss_log, read_gnss_replay, read_gnss_replay_as, read_reference,
    replay_from_log,
};
use nalgebra::{Matrix3, Vector3};
use navbox_common::earth::{Geodetic, c_ned_to_ecef, ecef_to_geodetic, geodetic_to_ecef};
use navbox_protocol::{GnssPvt, pvt_flags};
use std::path::{Path, PathBuf};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/rinex")
        .join(name)
}

/// The surveyed position of station 3040 (header of `30400920.05o`).
fn station() -> Vector3<f64> {
    Vector3::new(-3978242.4348, 3382841.1715, 3649902.7667)
}

/// Scenario start at the first epoch of the shared observation file (2005-04-02 00:00 GPST).
const WEEK: u32 = 1316;
const TOW: f64 = 518_400.0;

#[test]
fn rnx2rtkp_pos_files_of_the_real_rinex_replay_as_gnss_input() {
    if !have("rnx2rtkp", "-?") {
        return;
    }
    let dir = out_dir("replay-pos");
    let (obs, nav) = (data("30400920.05o"), data("30400920.05n"));
    let xyz = rnx2rtkp_pos(
        &obs,
        &nav,
        &dir,
        "xyz.pos",
        "out-solformat=xyz\nout-timeform=tow\n",
    );
    let llh = rnx2rtkp_pos(
        &obs,
        &nav,
        &dir,
        "llh.pos",
        "out-solformat=llh\nout-timeform=hms\n",
    );
    let utc = rnx2rtkp_pos(
        &obs,
        &nav,
        &dir,
        "utc.pos",
        "out-solformat=llh\nout-timeform=hms\nout-timesys=utc\nout-outvel=on\n",
    );
    let a = read_gnss_log(&xyz, GnssFileFormat::Auto, WEEK, TOW).unwrap();
    let b = read_gnss_log(&llh, GnssFileFormat::RtklibPos, WEEK, TOW).unwrap();
    let c = read_gnss_log(&utc, GnssFileFormat::Auto, WEEK, TOW).unwrap();
    for l in [&a, &b, &c] {
        assert_eq!(l.format, GnssFileFormat::RtklibPos);
        assert_eq!(l.epochs.len(), 120, "{}", l.file);
        assert_eq!(l.rejected.total(), 0);
        assert_eq!(l.gaps, 0);
    }
    // The three forms agree epoch by epoch: same times (UTC converted with the 13 leap
    // seconds of 2005), positions within the rounding of the llh form (1e-9 deg, 0.1 mm).
    let mut worst = 0.0f64;
    for ((x, y), z) in a.epochs.iter().zip(&b.epochs).zip(&c.epochs) {
        assert_eq!(x.t_s, y.t_s);
        assert!((x.t_s - z.t_s).abs() < 1e-9, "{} vs {}", x.t_s, z.t_s);
        let (fx, fy, fz) = (x.fix.unwrap(), y.fix.unwrap(), z.fix.unwrap());
        worst = worst
            .max((fx.pos_ecef_m - fy.pos_ecef_m).norm())
            .max((fx.pos_ecef_m - fz.pos_ecef_m).norm());
        assert_eq!(fx.quality, Some(Quality::Single));
        assert_eq!(fx.sats_used, fy.sats_used);
        // The covariances agree too (xyz against llh's rotated NEU terms), to the 4
        // decimals of the sigmas.
        let (cx, cy) = (fx.pos_cov_ecef_m2.unwrap(), fy.pos_cov_ecef_m2.unwrap());
        assert!(
            (cx - cy).abs().max() < 0.01 * cx.abs().max(),
            "{cx} vs {cy}"
        );
        // rnx2rtkp estimated no velocity (no Doppler in the file): its zero block is "none".
        assert!(fz.vel_ecef_mps.is_none());
    }
    assert!(worst < 2e-3, "forms differ by {worst} m");
    assert_eq!(a.epochs[0].t_s, 0.0);
    assert_eq!(a.epochs[119].t_s, 3570.0);

    // As the receiver's replay: 120 valid PVTs, velocity differenced from the static
    // positions (a few cm/s), sigmas as RTKLIB wrote them (above the single floor).
    let r = read_gnss_replay(&xyz, WEEK, TOW).unwrap();
    assert_eq!(r.pvts.len(), 120);
    assert!(r.pvts.iter().all(|p| p.flags & pvt_flags::VALID != 0));
    assert_eq!((r.velocities_differenced, r.with_quality), (120, 120));
    let rms = (r
        .pvts
        .iter()
        .map(|p| (Vector3::from(p.pos_ecef_m) - station()).norm_squared())
        .sum::<f64>()
        / 120.0)
        .sqrt();
    let vmax = r
        .pvts
        .iter()
        .map(|p| Vector3::from(p.vel_ecef_mps).norm())
        .fold(0.0, f64::max);
    eprintln!(
        "rnx2rtkp .pos replayed: 120 PVTs, 3-D RMS {rms:.3} m from the station, differenced speed max {vmax:.3} m/s"
    );
    assert!(rms < 3.0 && vmax < 0.2, "{rms} {vmax}");
    assert_eq!(r.pvts[1].header.t_valid_ns, 30_000_000_000);
    assert_eq!(
        (r.pvts[1].gps_week, r.pvts[1].gps_tow_s),
        (WEEK, TOW + 30.0)
    );

    // The same file as a reference trajectory.
    let reference = read_reference(&llh, GnssFileFormat::Auto, WEEK, TOW).unwrap();
    assert_eq!(reference.points.len(), 120);
    assert!(reference.gaps.is_empty());
    let mid = reference.at(15.0).unwrap();
    let expect = (b.epochs[0].fix.unwrap().pos_ecef_m + b.epochs[1].fix.unwrap().pos_ecef_m) / 2.0;
    assert!((mid.pos_ecef_m - expect).norm() < 1e-6);

    // A declared format that is not the content's is refused.
    let e = read_gnss_replay_as(&xyz, GnssFileFormat::Nmea, WEEK, TOW)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("declared as nmea but its content reads as rtklib-pos"),
        "{e}"
    );

    // One bad line: refused, naming the line and the field.
    let text = std::fs::read_to_string(&llh).unwrap();
    let first = text.lines().position(|l| !l.starts_with('%')).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let bad_line = first + 50;
    let fields: Vec<&str> = lines[bad_line].split_whitespace().collect();
    lines[bad_line] = lines[bad_line].replacen(fields[2], "135.5", 1);
    let bad = dir.join("bad.pos");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let e = read_gnss_replay(&bad, WEEK, TOW).unwrap_err().to_string();
    assert!(
        e.starts_with(&format!(
            "{}:{}: field `latitude(deg)`: latitude 135.5 deg",
            bad.display(),
            bad_line + 1
        )),
        "{e}"
    );
}

/// PVTs along a moving trajectory: east at 12 m/s, north at 5 m/s, climbing slowly, 10 Hz.
fn moving_pvts() -> Vec<GnssPvt> {
    let g0 = Geodetic::from_degrees(55.75, 37.62, 200.0);
    let p0 = geodetic_to_ecef(&g0);
    let c = c_ned_to_ecef(g0.lat_rad, g0.lon_rad);
    let v = c * Vector3::new(5.0, 12.0, -0.2);
    (0..100)
        .map(|k| {
            let t = f64::from(k) * 0.1;
            let mut p = GnssPvt {
                pos_ecef_m: (p0 + v * t).into(),
                vel_ecef_mps: v.into(),
                gps_week: 1712,
                gps_tow_s: 259_200.0 + 60.0 + t,
                flags: pvt_flags::VALID,
                sats_used: 9,
                pdop: 1.7,
                hdop: 0.9,
                vdop: 1.4,
                ..Default::default()
            };
            p.header.t_valid_ns = ((60.0 + t) * 1e9).round() as u64;
            p
        })
        .collect()
}

#[test]
fn navbox_nmea_replays_within_the_format_resolution() {
    let dir = out_dir("replay-nmea");
    let pvts = moving_pvts();
    let sats = [SatInView {
        sat: gnss_receiver::gnss::SatId::gps(5),
        elevation_deg: 45.0,
        azimuth_deg: 120.0,
        cn0_dbhz: 45.0,
        used: true,
    }];
    let mut text = String::new();
    for p in &pvts {
        text.push_str(&nmea_epoch(p, &sats).concat());
    }
    let path = dir.join("nmea.log");
    std::fs::write(&path, &text).unwrap();
    let log = read_gnss_log(&path, GnssFileFormat::Auto, 1712, 259_200.0).unwrap();
    assert_eq!(log.format, GnssFileFormat::Nmea);
    assert_eq!(log.epochs.len(), pvts.len());
    assert_eq!(log.rejected.total(), 0);
    assert!(log.ignored_sentences >= pvts.len() as u64, "GSV ignored");
    let r = replay_from_log(&log);
    // Resolution of navbox's NMEA: 1e-5 arc minute (1.9 cm north, 1.0 cm east here), 1 mm
    // height, time in centiseconds; speed 1e-3 knot (0.5 mm/s) and course 0.01 deg.
    let (mut dh, mut du, mut dv, mut dvu) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (a, b) in pvts.iter().zip(&r.pvts) {
        assert_eq!(a.header.t_valid_ns, b.header.t_valid_ns);
        assert_eq!((a.gps_week, b.sats_used), (b.gps_week, 9));
        assert!((f64::from(b.hdop) - 0.9).abs() < 1e-6 && (f64::from(b.pdop) - 1.7).abs() < 1e-6);
        let g = ecef_to_geodetic(&Vector3::from(a.pos_ecef_m));
        let c = c_ned_to_ecef(g.lat_rad, g.lon_rad);
        let d = c.transpose() * (Vector3::from(b.pos_ecef_m) - Vector3::from(a.pos_ecef_m));
        let w = c.transpose() * (Vector3::from(b.vel_ecef_mps) - Vector3::from(a.vel_ecef_mps));
        dh = dh.max(d.x.hypot(d.y));
        du = du.max(d.z.abs());
        dv = dv.max(w.x.hypot(w.y));
        dvu = dvu.max(w.z.abs());
    }
    eprintln!(
        "navbox NMEA replayed: {} epochs, max horizontal {dh:.4} m, height {du:.4} m, \
         horizontal velocity {dv:.4} m/s, differenced vertical velocity {dvu:.4} m/s",
        r.pvts.len()
    );
    assert!(dh < 0.011 && du < 0.0006, "{dh} {du}");
    assert!(dv < 0.003, "{dv}");
    // The vertical velocity is differenced from 1 mm heights over 0.2 s.
    assert!(dvu < 0.01, "{dvu}");
    // Without GST the sigmas come from the quality (GGA 1 = single: 1.5 m x HDOP 0.9).
    let cov = Matrix3::from_row_slice(&r.pvts[10].pos_cov_ecef_m2);
    let g = ecef_to_geodetic(&Vector3::from(r.pvts[10].pos_ecef_m));
    let c = c_ned_to_ecef(g.lat_rad, g.lon_rad);
    let ned = c.transpose() * cov * c;
    assert!((ned[(0, 0)].sqrt() - 1.35).abs() < 1e-9, "{ned}");
    assert_eq!(r.sigmas_defaulted, pvts.len());
    // As a reference trajectory: positions at the PVT epochs, none between 10 Hz samples
    // that are not there.
    let reference = read_reference(&path, GnssFileFormat::Nmea, 1712, 259_200.0).unwrap();
    assert_eq!(reference.points.len(), pvts.len());
    assert!(reference.at(65.0).is_some() && reference.at(59.0).is_none());
}

/// The bad inputs of issue 10 through the file readers: a BOM is accepted, a latitude of
/// 100 deg, a sigma of 1e30 or 0 and a NaN are refused naming file, line and field.
#[test]
fn bad_inputs_are_refused_naming_file_line_and_field() {
    let dir = out_dir("replay-bad");
    let geo = "t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps\n";
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let ok = write(
        "bom.csv",
        &format!("\u{feff}{geo}0.0,55.75,37.62,200,0,0,0,0.5,0.05\n"),
    );
    assert_eq!(
        read_gnss_replay(&ok, 1712, 259_200.0).unwrap().pvts.len(),
        1
    );
    for (row, field, what) in [
        (
            "0.0,100,37.62,200,0,0,0,0.5,0.05",
            "lat_deg",
            "latitude 100 deg",
        ),
        (
            "0.0,55.75,37.62,200,0,0,0,1e30,0.05",
            "pos_sigma_m",
            "sigma 1e30 m",
        ),
        (
            "0.0,55.75,37.62,200,0,0,0,0,0.05",
            "pos_sigma_m",
            "sigma 0 m",
        ),
        (
            "0.0,55.75,37.62,NaN,0,0,0,0.5,0.05",
            "height_m",
            "not finite",
        ),
    ] {
        let p = write("bad.csv", &format!("\u{feff}# a comment\n{geo}{row}\n"));
        let e = read_gnss_replay(&p, 1712, 259_200.0)
            .unwrap_err()
            .to_string();
        let want = format!("{}:3: column `{field}`: {what}", p.display());
        assert!(e.starts_with(&want), "{e}\nwanted {want}");
    }
    // NMEA and .pos likewise.
    let p = write(
        "bad.nmea",
        &gnss_receiver::output::nmea::finish(
            "GPGGA,000044.00,5545.00000,N,03737.20000,E,1,12,0.8,1e30,M,0.0,M,,",
        ),
    );
    let e = read_gnss_replay(&p, 1712, 259_200.0)
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with(&format!("{}:1: field `GGA altitude`", p.display())),
        "{e}"
    );
}
