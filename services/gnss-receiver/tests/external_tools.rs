//! External checks of the receiver's standard outputs with third-party tools:
//! - RTKLIB `rnx2rtkp` single-point positioning on our `receiver.obs` + `receiver.nav`
//!   (broadcast ionosphere, Saastamoinen, 10 deg mask) lands within `MAX_RTKLIB_ERR_M` of
//!   the simulated truth;
//! - gpsd, reading our NMEA stream from the receiver's TCP server, reports a 3-D fix (TPV
//!   mode 3) whose position and speed match our own solution.
//!
//! Packages (Debian): `rtklib` (rnx2rtkp), `gpsd` and `gpsd-clients` (gpspipe). Without a
//! tool the test prints "skipped: <tool> not installed" and passes, unless
//! `NAVBOX_REQUIRE_EXTERNAL=1`, when it fails.

mod common;

use common::{have, out_dir};
use gnss_receiver::gnss::GpsTime;
use gnss_receiver::output::{NmeaServer, ObsHeaderInfo, RinexObsWriter, nmea_epoch};
use gnss_receiver::receiver::SimReceiver;
use gnss_receiver::sim::{Signal, SignalsConfig, SystemName};
use nalgebra::{UnitQuaternion, Vector3};
use navbox_common::earth::{Geodetic, c_ned_to_ecef, ecef_to_geodetic, geodetic_to_ecef};
use navbox_common::fsutil::write_atomic;
use navbox_protocol::GnssPvt;
use navbox_trajectory::TruthSample;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Bound on every rnx2rtkp epoch's 3-D error against truth, m. Our simulation's only
/// errors are the receiver's code noise (L1 C/A, 0.1 Hz coherent-aided DLL, D = 1 chip:
/// 0.4..0.6 m per satellite, correlated over 2.5 s) and the small differences between
/// RTKLIB's and our atmosphere/orbit code; with PDOP ~2 that is ~1 m 3-D, and 3 m keeps a
/// margin for the worst geometry of the minute.
const MAX_RTKLIB_ERR_M: f64 = 3.0;
/// RMS bound over the minute, m.
const MAX_RTKLIB_RMS_M: f64 = 1.5;
/// gpsd vs our solution: NMEA resolution is 1e-5 arc minute (1.9 cm) and 1 mm in height.
const MAX_GPSD_HORIZ_M: f64 = 0.05;
const MAX_GPSD_ALT_M: f64 = 0.01;
const MAX_GPSD_SPEED_MPS: f64 = 0.01;

const WEEK: u32 = 1712;
const TOW0: f64 = 259_200.0;

fn truth_at(p0: Vector3<f64>, v: Vector3<f64>, t_s: f64) -> TruthSample {
    TruthSample {
        t_s,
        pos_ecef_m: p0 + v * t_s,
        vel_ecef_mps: v,
        acc_ecef_mps2: Vector3::zeros(),
        jerk_ecef_mps3: Vector3::zeros(),
        q_body_to_ecef: UnitQuaternion::identity(),
        omega_ib_body_radps: Vector3::zeros(),
        specific_force_body_mps2: Vector3::zeros(),
    }
}

fn moscow() -> Vector3<f64> {
    geodetic_to_ecef(&Geodetic::from_degrees(55.75, 37.62, 200.0))
}

struct Run {
    pvts: Vec<GnssPvt>,
    nmea: Vec<String>,
}

/// Simulates `dur_s` at `rate_hz`, GPS L1 C/A only, writing receiver.obs, receiver.nav and
/// nmea.log into `dir`.
fn simulate(dir: &Path, vel_enu_mps: [f64; 3], dur_s: f64, rate_hz: f64) -> Run {
    let cfg = SignalsConfig {
        systems: vec![SystemName::Gps],
        ..Default::default()
    };
    let mut rx = SimReceiver::measurement(&cfg, 42).unwrap();
    let p0 = moscow();
    let c = c_ned_to_ecef(55.75f64.to_radians(), 37.62f64.to_radians());
    let v = c * Vector3::new(vel_enu_mps[1], vel_enu_mps[0], -vel_enu_mps[2]);
    let mut w = RinexObsWriter::create(
        &dir.join("receiver.obs"),
        ObsHeaderInfo {
            marker_name: "NAVBOX".into(),
            approx_pos_ecef_m: p0,
            systems: vec![(gnss_receiver::gnss::GnssSystem::Gps, Signal::GpsL1Ca)],
            glonass_slots: vec![],
        },
    )
    .unwrap();
    let n = (dur_s * rate_hz).round() as u64;
    let period_ns = (1e9 / rate_hz).round() as u64;
    let mut run = Run {
        pvts: Vec::new(),
        nmea: Vec::new(),
    };
    for k in 0..n {
        let t_ns = k * period_ns;
        let pvt = rx.pvt_at(t_ns, &truth_at(p0, v, t_ns as f64 * 1e-9), WEEK, TOW0, None);
        w.write_epoch(rx.last_obs()).unwrap();
        let sats = rx.view().sats_in_view();
        run.nmea.push(nmea_epoch(&pvt, &sats).concat());
        run.pvts.push(pvt);
    }
    w.finish().unwrap();
    write_atomic(
        &dir.join("receiver.nav"),
        rx.nav_sources()[0].text.as_bytes(),
    )
    .unwrap();
    write_atomic(&dir.join("nmea.log"), run.nmea.concat().as_bytes()).unwrap();
    run
}

#[test]
fn rnx2rtkp_single_point_matches_truth() {
    if !have("rnx2rtkp", "-?") {
        return;
    }
    let dir = out_dir("rtklib");
    let run = simulate(&dir, [0.0; 3], 60.0, 10.0);
    let own: Vec<f64> = run
        .pvts
        .iter()
        .map(|p| (Vector3::from(p.pos_ecef_m) - moscow()).norm())
        .collect();
    let own_rms = (own.iter().map(|e| e * e).sum::<f64>() / own.len() as f64).sqrt();
    println!("navbox SPP on the same observables: 3-D RMS {own_rms:.3} m");
    let conf = dir.join("spp.conf");
    std::fs::write(
        &conf,
        "pos1-posmode=single\npos1-frequency=l1\npos1-elmask=10\npos1-ionoopt=brdc\n\
         pos1-tropopt=saas\npos1-navsys=1\npos1-sateph=brdc\nout-solformat=xyz\n",
    )
    .unwrap();
    let pos = dir.join("rtklib.pos");
    let st = Command::new("rnx2rtkp")
        .arg("-k")
        .arg(&conf)
        .args(["-p", "0", "-m", "10", "-e", "-o"])
        .arg(&pos)
        .arg(dir.join("receiver.obs"))
        .arg(dir.join("receiver.nav"))
        .output()
        .expect("run rnx2rtkp");
    assert!(
        st.status.success(),
        "rnx2rtkp failed: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    let text = std::fs::read_to_string(&pos).unwrap();
    let truth = moscow();
    let mut errs = Vec::new();
    let mut mean = Vector3::zeros();
    for l in text
        .lines()
        .filter(|l| !l.starts_with('%') && !l.trim().is_empty())
    {
        let f: Vec<f64> = l
            .split_whitespace()
            .skip(2)
            .take(3)
            .filter_map(|x| x.parse().ok())
            .collect();
        assert_eq!(f.len(), 3, "unparsed line {l}");
        let e = Vector3::new(f[0], f[1], f[2]) - truth;
        mean += c_ned_to_ecef(55.75f64.to_radians(), 37.62f64.to_radians()).transpose() * e;
        errs.push(e.norm());
    }
    assert!(
        errs.len() >= 590,
        "rnx2rtkp solved {} of 600 epochs:\n{text:.2000}",
        errs.len()
    );
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    let max = errs.iter().cloned().fold(0.0, f64::max);
    mean /= errs.len() as f64;
    println!(
        "rnx2rtkp single point vs truth: {} epochs, 3-D RMS {rms:.3} m, max {max:.3} m, mean NED [{:.2} {:.2} {:.2}] m",
        errs.len(),
        mean.x,
        mean.y,
        mean.z
    );
    assert!(max < MAX_RTKLIB_ERR_M, "max {max}");
    assert!(rms < MAX_RTKLIB_RMS_M, "rms {rms}");
}

/// Value of a numeric JSON field in a flat gpsd report line.
fn json_num(line: &str, key: &str) -> Option<f64> {
    let pat = format!("\"{key}\":");
    let i = line.find(&pat)? + pat.len();
    let rest = &line[i..];
    let end = rest.find([',', '}']).unwrap_or(rest.len());
    rest[..end].trim().parse().ok()
}

fn json_str<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let pat = format!("\"{key}\":\"");
    let i = line.find(&pat)? + pat.len();
    let rest = &line[i..];
    Some(&rest[..rest.find('"')?])
}

#[test]
fn gpsd_reports_our_3d_fix() {
    if !have("gpsd", "-V") || !have("gpspipe", "-V") {
        return;
    }
    let dir = out_dir("gpsd");
    // Moving 20 m/s east, 5 m/s north, so the speed check means something.
    let run = simulate(&dir, [20.0, 5.0, 0.0], 30.0, 10.0);
    assert!(
        std::fs::read_to_string(dir.join("nmea.log"))
            .unwrap()
            .contains("GGA")
    );
    let srv = NmeaServer::bind(0).unwrap();
    let gpsd_port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let mut gpsd = Command::new("gpsd")
        .args(["-N", "-n", "-b", "-S", &gpsd_port.to_string()])
        .arg(format!("tcp://127.0.0.1:{}", srv.port()))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start gpsd");
    let t0 = Instant::now();
    while srv.clients() == 0 && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(srv.clients() > 0, "gpsd did not connect to the NMEA server");
    let mut pipe = Command::new("gpspipe")
        .args(["-w", "-n", "40", "-x", "10"])
        .arg(format!("127.0.0.1:{gpsd_port}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start gpspipe");
    let stdout = pipe.stdout.take().unwrap();
    let lines = std::thread::spawn(move || {
        BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<_>>()
    });
    std::thread::sleep(Duration::from_millis(300));
    for epoch in &run.nmea {
        srv.send(epoch);
        std::thread::sleep(Duration::from_millis(20));
        if lines.is_finished() {
            break;
        }
    }
    let _ = pipe.wait();
    let lines = lines.join().unwrap();
    let _ = gpsd.kill();
    let _ = gpsd.wait();
    // Our epochs by their UTC time string.
    let ours = |time: &str| -> Option<&GnssPvt> {
        run.pvts.iter().find(|p| {
            let utc = GpsTime::from_week_tow(p.gps_week, p.gps_tow_s).add_s(-16.0 + 1e-6);
            let (_, _, _, h, m, s) = utc.to_gps_calendar();
            time.contains(&format!(
                "T{h:02}:{m:02}:{:06.3}",
                (s * 100.0).floor() / 100.0
            ))
        })
    };
    let mut checked = 0;
    for l in lines.iter().filter(|l| l.contains("\"class\":\"TPV\"")) {
        if json_num(l, "mode") != Some(3.0) {
            continue;
        }
        let time = json_str(l, "time").unwrap_or("");
        let Some(p) = ours(time) else { continue };
        let geo = ecef_to_geodetic(&Vector3::from(p.pos_ecef_m));
        let c = c_ned_to_ecef(geo.lat_rad, geo.lon_rad).transpose() * Vector3::from(p.vel_ecef_mps);
        let (lat, lon) = (json_num(l, "lat").unwrap(), json_num(l, "lon").unwrap());
        let alt = json_num(l, "altHAE")
            .or_else(|| json_num(l, "alt"))
            .unwrap();
        let speed = json_num(l, "speed").unwrap();
        let dn = (lat - geo.lat_rad.to_degrees()).to_radians() * 6.371e6;
        let de = (lon - geo.lon_rad.to_degrees()).to_radians() * 6.371e6 * geo.lat_rad.cos();
        assert!(
            dn.hypot(de) < MAX_GPSD_HORIZ_M,
            "{l}: horizontal {} m",
            dn.hypot(de)
        );
        assert!(
            (alt - geo.height_m).abs() < MAX_GPSD_ALT_M,
            "{l}: alt {alt} vs {}",
            geo.height_m
        );
        assert!(
            (speed - c.x.hypot(c.y)).abs() < MAX_GPSD_SPEED_MPS,
            "{l}: speed {speed} vs {}",
            c.x.hypot(c.y)
        );
        checked += 1;
    }
    println!("gpsd: {checked} TPV mode-3 reports matched our solution");
    assert!(
        checked >= 3,
        "no matching TPV mode 3 from gpsd; got:\n{}",
        lines.join("\n")
    );
}
