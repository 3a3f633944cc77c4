//! Recorded GNSS in the formats users have, driving the integrated filter in process:
//! navbox's own NMEA (through its writer), RTKLIB's `.pos` of the shared real RINEX (when
//! rnx2rtkp is installed; skipped otherwise unless `NAVBOX_REQUIRE_EXTERNAL=1`), and the
//! scenario keys `replay.gnss_file` (alias `gnss_csv`) and `replay.gnss_format`.

mod common;

use gnss_receiver::output::nmea_epoch;
use nalgebra::Vector3;
use navbox_common::earth::{Geodetic, ecef_to_geodetic, geodetic_to_ecef};
use navbox_protocol::{GnssPvt, pvt_flags};
use navbox_system::inproc::run_in_process;
use navbox_system::scenario::load;
use std::path::Path;
use std::process::Command;

fn dir(name: &str) -> common::TestDir {
    common::test_dir(&format!("gnss-formats-{name}"))
}

fn set(path: &Path) -> String {
    format!("replay.gnss_file=\"{}\"", path.display())
}

/// The largest 3-D distance of the filter's solutions from a static truth, after `t0_s`.
fn max_error_after(sols: &[navbox_protocol::NavSolution], truth: &Vector3<f64>, t0_s: f64) -> f64 {
    sols.iter()
        .filter(|s| s.header.t_valid_ns as f64 * 1e-9 >= t0_s)
        .map(|s| (Vector3::from(s.pos_ecef_m) - truth).norm())
        .fold(0.0, f64::max)
}

/// A static receiver's NMEA log (10 Hz, 20 s, at the `static` scenario's point), written by
/// navbox's NMEA writer, replayed into the EKF with the IMU simulated.
#[test]
fn an_nmea_log_drives_the_filter() {
    let d = dir("nmea");
    let g = Geodetic::from_degrees(55.75, 37.62, 200.0);
    let truth = geodetic_to_ecef(&g);
    let mut text = String::new();
    for k in 0..=200u32 {
        let t = f64::from(k) * 0.1;
        let p = GnssPvt {
            pos_ecef_m: truth.into(),
            gps_week: 1712,
            gps_tow_s: 259_200.0 + t,
            flags: pvt_flags::VALID,
            sats_used: 8,
            hdop: 0.9,
            ..Default::default()
        };
        text.push_str(&nmea_epoch(&p, &[]).concat());
    }
    let log = d.join("nmea.log");
    std::fs::write(&log, text).unwrap();
    let sc = load(
        "static",
        &[
            "duration_s=20".into(),
            "nav.filter=\"ekf\"".into(),
            "gnss.mode=\"replay\"".into(),
            set(&log),
            "replay.gnss_format=\"nmea\"".into(),
        ],
    )
    .unwrap();
    let r = run_in_process(&sc).unwrap();
    assert_eq!(r.pvts.len(), 201);
    let i = r.integration().unwrap();
    assert!(i.vel_updates > 150, "{i:?}");
    assert_eq!(i.vel_rejected_chi2, 0, "{i:?}");
    let e = max_error_after(&r.solutions, &truth, 5.0);
    eprintln!(
        "NMEA replay: {} velocity updates, max position error after 5 s {e:.3} m",
        i.vel_updates
    );
    assert!(e < 0.5, "{e}");
}

/// rnx2rtkp's single-point `.pos` of the real 2005 station file, replayed with the scenario
/// started at its first epoch and the (simulated, static) vehicle at the surveyed position.
#[test]
fn an_rtklib_pos_of_the_real_rinex_drives_the_filter() {
    if Command::new("rnx2rtkp").arg("-?").output().is_err() {
        assert!(
            std::env::var("NAVBOX_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "rnx2rtkp not installed (apt-get install rtklib)"
        );
        eprintln!("skipped: rnx2rtkp not installed");
        return;
    }
    let d = dir("pos");
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../gnss-receiver/data/rinex");
    let conf = d.join("spp.conf");
    std::fs::write(
        &conf,
        "pos1-posmode=single\npos1-frequency=l1\npos1-elmask=10\npos1-ionoopt=brdc\n\
         pos1-tropopt=saas\npos1-navsys=1\npos1-sateph=brdc\nout-solformat=llh\n",
    )
    .unwrap();
    let pos = d.join("rtk.pos");
    let st = Command::new("rnx2rtkp")
        .arg("-k")
        .arg(&conf)
        .arg("-o")
        .arg(&pos)
        .arg(data.join("30400920.05o"))
        .arg(data.join("30400920.05n"))
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let truth = Vector3::new(-3978242.4348, 3382841.1715, 3649902.7667);
    let g = ecef_to_geodetic(&truth);
    let sc = load(
        "static",
        &[
            "duration_s=600".into(),
            "nav.filter=\"ekf\"".into(),
            "gnss.mode=\"replay\"".into(),
            "start.gps_week=1316".into(),
            "start.gps_tow_s=518400.0".into(),
            format!("trajectory.lat_deg={}", g.lat_rad.to_degrees()),
            format!("trajectory.lon_deg={}", g.lon_rad.to_degrees()),
            format!("trajectory.height_m={}", g.height_m),
            set(&pos),
        ],
    )
    .unwrap();
    let r = run_in_process(&sc).unwrap();
    // Epochs every 30 s from 0 to 600 s.
    assert_eq!(r.pvts.len(), 21);
    let i = r.integration().unwrap();
    let e = max_error_after(&r.solutions, &truth, 60.0);
    eprintln!(
        ".pos replay: {} position updates, max position error after 60 s {e:.2} m",
        i.pos_updates
    );
    assert!(i.pos_updates >= 15, "{i:?}");
    assert!(e < 5.0, "{e}");
    // Without the start epoch the file is refused, with the start it needs.
    let e = load(
        "static",
        &[
            "nav.filter=\"ekf\"".into(),
            "gnss.mode=\"replay\"".into(),
            set(&pos),
        ],
    )
    .unwrap_err();
    assert_eq!(e.key, "replay.gnss_file");
    assert!(e.problem.contains("start.gps_week = 1316"), "{e}");
}

#[test]
fn the_old_key_is_an_alias_and_a_declared_format_is_checked() {
    let d = dir("keys");
    let csv = d.join("pvt.csv");
    std::fs::write(
        &csv,
        "t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps,quality\n\
         0.0,55.75,37.62,200,0,0,0,0.01,0.01,fix\n1.0,55.75,37.62,200,0,0,0,0.01,0.01,fix\n",
    )
    .unwrap();
    let base = ["gnss.mode=\"replay\"".to_string()];
    let old = format!("replay.gnss_csv=\"{}\"", csv.display());
    let sc = load("static", &[base[0].clone(), old]).unwrap();
    assert_eq!(sc.replay.gnss_file.as_deref(), Some(csv.as_path()));
    let e = load(
        "static",
        &[
            base[0].clone(),
            set(&csv),
            "replay.gnss_format=\"rtklib-pos\"".into(),
        ],
    )
    .unwrap_err();
    assert_eq!(e.key, "replay.gnss_file", "{e}");
    assert!(
        e.problem
            .contains("declared as rtklib-pos but its content reads as csv"),
        "{e}"
    );
    let e = load(
        "static",
        &[
            base[0].clone(),
            set(&csv),
            "replay.gnss_format=\"ubx\"".into(),
        ],
    )
    .unwrap_err();
    assert!(e.to_string().contains("replay.gnss_format"), "{e}");
    assert!(
        load(
            "static",
            &[
                base[0].clone(),
                set(&csv),
                "replay.gnss_format=\"csv\"".into()
            ]
        )
        .is_ok()
    );
}
