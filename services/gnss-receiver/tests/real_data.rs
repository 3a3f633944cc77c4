//! The PVT solver on the shipped real data (`/work/shared/data/rinex`, see its README):
//! accuracy against the surveyed station position, RAIM on an injected fault, bad-input
//! errors, and the mixed GPS+GLONASS path on pseudoranges generated from the real 2012
//! broadcast ephemerides.

use gnss_receiver::gnss::atmosphere::{klobuchar_l1_m, saastamoinen_m};
use gnss_receiver::gnss::rinex::RinexErrorKind;
use gnss_receiver::gnss::spp::SatMeasurement;
use gnss_receiver::gnss::{
    C_MPS, EpochMeasurements, Error, GPS_L1_HZ, GnssSystem, GpsTime, NavData, SatId, SppOptions,
    glonass_g1_hz, read_nav, read_obs, solve_epoch, solve_file, solve_obs, write_pvt_csv,
};
use nalgebra::Vector3;
use navbox_common::earth::{Geodetic, c_ned_to_ecef, ecef_to_geodetic, geodetic_to_ecef};
use std::path::{Path, PathBuf};

/// Required 3D RMS against the header position (issue 4).
const MAX_RMS_3D_M: f64 = 3.0;
/// Bound on any single epoch's 3D error (rnx2rtkp reaches 4.2 m max on this file).
const MAX_ERR_3D_M: f64 = 8.0;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/rinex")
        .join(name)
}

fn errors_3d(sols: &[gnss_receiver::gnss::EpochSolution], truth: &Vector3<f64>) -> Vec<f64> {
    sols.iter()
        .filter(|s| s.has_fix())
        .map(|s| (s.pos_ecef_m - truth).norm())
        .collect()
}

#[test]
fn real_file_within_3_m_rms_of_the_surveyed_position() {
    let obs = read_obs(&data("30400920.05o")).unwrap();
    let truth = obs.header.approx_pos_ecef_m.unwrap();
    let sols = solve_file(
        &data("30400920.05o"),
        &data("30400920.05n"),
        &SppOptions::default(),
    )
    .unwrap();
    assert_eq!(sols.len(), 120);
    let fixes = sols.iter().filter(|s| s.has_fix()).count();
    let e = errors_3d(&sols, &truth);
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    let max = e.iter().fold(0.0f64, |m, x| m.max(*x));
    // Local-frame bias and spread.
    let g = ecef_to_geodetic(&truth);
    let c = c_ned_to_ecef(g.lat_rad, g.lon_rad);
    let mut mean_ned = Vector3::zeros();
    for s in sols.iter().filter(|s| s.has_fix()) {
        mean_ned += c.transpose() * (s.pos_ecef_m - truth);
    }
    mean_ned /= fixes as f64;
    let alarms = sols.iter().filter(|s| s.raim.alarm).count();
    let detections = sols.iter().filter(|s| s.raim.fault_detected).count();
    let exclusions = sols.iter().filter(|s| s.raim.excluded.is_some()).count();
    let sats = sols.iter().map(|s| s.sats_used.len()).sum::<usize>() as f64 / fixes as f64;
    let pdop = sols.iter().map(|s| s.dop.pdop).sum::<f64>() / fixes as f64;
    // Covariance consistency: mean of the 3D error squared over the trace of R_X.
    let nees = sols
        .iter()
        .filter(|s| s.has_fix())
        .map(|s| {
            let d = s.pos_ecef_m - truth;
            (d.transpose() * s.pos_cov_ecef_m2.try_inverse().unwrap() * d)[0]
        })
        .sum::<f64>()
        / fixes as f64;
    let t_mean = sols
        .iter()
        .map(|s| s.raim.test_statistic / s.raim.dof.max(1) as f64)
        .sum::<f64>()
        / fixes as f64;
    eprintln!(
        "30400920.05o: {fixes}/120 fixes, 3D RMS {rms:.2} m, max {max:.2} m, mean NED error \
         [{:.2} {:.2} {:.2}] m, sats {sats:.1}, PDOP {pdop:.2}, NEES {nees:.2} (3 ideal), \
         mean T/dof {t_mean:.2}, RAIM detections {detections} exclusions {exclusions} alarms {alarms}",
        mean_ned.x, mean_ned.y, mean_ned.z
    );
    assert_eq!(fixes, 120);
    assert!(rms < MAX_RMS_3D_M, "3D RMS {rms} m");
    assert!(max < MAX_ERR_3D_M, "max {max} m");
    // The velocity is unavailable: the file has no Doppler.
    assert!(sols.iter().all(|s| s.vel_ecef_mps.is_none()));

    let dir = std::env::temp_dir().join(format!("navbox-h4-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("pvt.csv");
    write_pvt_csv(&csv, &sols).unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 121);
    assert!(text.starts_with("t_gps_week,t_gps_tow_s,fix,x_ecef_m,y_ecef_m,z_ecef_m,"));
    assert!(
        text.lines()
            .nth(1)
            .unwrap()
            .starts_with("1316,518400.000,3d,-39782")
    );
    assert!(!dir.join("pvt.csv.tmp").exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn raim_detects_and_excludes_a_50_m_pseudorange_step() {
    let mut obs = read_obs(&data("30400920.05o")).unwrap();
    let nav = read_nav(&data("30400920.05n")).unwrap();
    let truth = obs.header.approx_pos_ecef_m.unwrap();
    let c1 = obs.header.obs_index(GnssSystem::Gps, &["C1"]);
    let faulty = SatId::gps(20);
    // A 50 m step from epoch 40 on.
    for e in obs.epochs.iter_mut().skip(40) {
        for s in e.sats.iter_mut().filter(|s| s.sat == faulty) {
            if let Some(v) = c1.and_then(|i| s.obs[i].as_mut()) {
                v.value += 50.0;
            }
        }
    }
    let sols = solve_obs(&obs, &nav, "30400920.05n", &SppOptions::default()).unwrap();
    let after: Vec<_> = sols[40..]
        .iter()
        .filter(|s| s.rejected.iter().all(|r| r.0 != faulty) || s.raim.excluded == Some(faulty))
        .collect();
    let with_sat = sols[40..]
        .iter()
        .filter(|s| s.sats_used.contains(&faulty) || s.raim.excluded == Some(faulty))
        .count();
    let detected = sols[40..].iter().filter(|s| s.raim.fault_detected).count();
    let excluded_right = sols[40..]
        .iter()
        .filter(|s| s.raim.excluded == Some(faulty))
        .count();
    let e = errors_3d(&sols[40..], &truth);
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    eprintln!(
        "RAIM, 50 m step on {faulty} for {} epochs ({with_sat} with {faulty} above the mask): \
         detected {detected}, {faulty} excluded {excluded_right}, 3D RMS after {rms:.2} m",
        after.len()
    );
    assert!(with_sat > 50);
    assert_eq!(detected, with_sat, "every epoch with the fault is detected");
    assert_eq!(
        excluded_right, with_sat,
        "and the faulty satellite is the one excluded"
    );
    assert!(rms < MAX_RMS_3D_M);
}

#[test]
fn truncated_nav_record_is_an_error_naming_file_line_and_field() {
    let text = std::fs::read_to_string(data("30400920.05n")).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    // Remove broadcast-orbit line 4 (file line 25) of the second record (lines 21-28); the
    // third record then starts at line 28, where the record is found short.
    let removed = lines.remove(24);
    assert!(removed.starts_with("   "));
    let dir = std::env::temp_dir().join(format!("navbox-h4-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.05n");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let err = solve_file(&data("30400920.05o"), &bad, &SppOptions::default()).unwrap_err();
    let msg = err.to_string();
    eprintln!("truncated record: {msg}");
    match err {
        Error::Rinex(e) => {
            assert_eq!(e.file, bad.display().to_string());
            assert_eq!(e.line, 28, "the line where the next record starts");
            assert!(matches!(e.kind, RinexErrorKind::TruncatedRecord(_)));
            assert_eq!(e.field, "broadcast orbit line 7");
        }
        other => panic!("{other}"),
    }
    assert!(
        msg.contains("bad.05n:28: field `broadcast orbit line 7`"),
        "{msg}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn epoch_outside_ephemeris_validity_is_an_error_naming_file_line_and_field() {
    // 2005 observations with the 2012 navigation file.
    let err = solve_file(
        &data("30400920.05o"),
        &data("brdc3050.12n"),
        &SppOptions::default(),
    )
    .unwrap_err();
    let msg = err.to_string();
    eprintln!("outside validity: {msg}");
    match &err {
        Error::EpochOutsideEphemeris { obs_file, line, .. } => {
            assert!(obs_file.ends_with("30400920.05o"));
            assert_eq!(*line, 18, "first epoch line");
        }
        other => panic!("{other}"),
    }
    assert!(msg.contains("30400920.05o:18: field `epoch`"), "{msg}");
    assert!(msg.contains("brdc3050.12n"), "{msg}");

    // Per satellite: a stale or missing ephemeris is a stated rejection, never silent.
    let nav = read_nav(&data("30400920.05n")).unwrap();
    let t = GpsTime::from_gps_calendar(2005, 4, 3, 12, 0, 0.0);
    let e = nav.gps_ephemeris(3, t, 7500.0).unwrap_err();
    assert!(
        e.to_string()
            .contains("outside the +-7500 s validity window"),
        "{e}"
    );
}

/// Generates pseudoranges and Dopplers for a receiver at `r` moving at `v`, with clock
/// biases per system, from the broadcast ephemerides: an explicit light-time solution on
/// the true geometric range (the solver instead starts from the pseudorange).
struct Scene {
    r: Vector3<f64>,
    v: Vector3<f64>,
    clk_gps_m: f64,
    clk_glo_m: f64,
    drift_mps: f64,
}

fn simulate(nav: &NavData, sc: &Scene, t_rx: GpsTime) -> EpochMeasurements {
    let geo = ecef_to_geodetic(&sc.r);
    let c = c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
    let w = navbox_common::earth::OMEGA_IE_RADPS;
    let mut sats = Vec::new();
    let gps: Vec<SatId> = nav.gps.keys().map(|p| SatId::gps(*p)).collect();
    let glo: Vec<SatId> = nav.glonass.keys().map(|p| SatId::glonass(*p)).collect();
    for sat in gps.into_iter().chain(glo) {
        // True reception time in GPS time.
        let (clk, f_hz) = match sat.system {
            GnssSystem::Gps => (sc.clk_gps_m, GPS_L1_HZ),
            GnssSystem::Glonass => {
                let Ok(e) = nav.glonass_ephemeris(sat.prn, t_rx, 1200.0) else {
                    continue;
                };
                (sc.clk_glo_m, glonass_g1_hz(e.freq_num))
            }
        };
        let t_true = t_rx.add_s(-clk / C_MPS);
        let state = |t: GpsTime| match sat.system {
            GnssSystem::Gps => nav
                .gps_ephemeris(sat.prn, t, 7500.0)
                .ok()
                .map(|e| e.state_at(t)),
            GnssSystem::Glonass => nav
                .glonass_ephemeris(sat.prn, t, 1200.0)
                .ok()
                .map(|e| e.state_at(t)),
        };
        let Some(_) = state(t_true) else { continue };
        let mut tau = 0.07;
        let mut st = state(t_true).unwrap();
        let mut rs = st.pos_ecef_m;
        for _ in 0..10 {
            st = state(t_true.add_s(-tau)).unwrap();
            let th = w * tau;
            rs = Vector3::new(
                th.cos() * st.pos_ecef_m.x + th.sin() * st.pos_ecef_m.y,
                -th.sin() * st.pos_ecef_m.x + th.cos() * st.pos_ecef_m.y,
                st.pos_ecef_m.z,
            );
            tau = (rs - sc.r).norm() / C_MPS;
        }
        let los = (rs - sc.r).normalize();
        let ned = c.transpose() * los;
        let el = (-ned.z).asin();
        let az = ned.y.atan2(ned.x);
        if el.to_degrees() < 5.0 {
            continue;
        }
        let iono = klobuchar_l1_m(
            geo.lat_rad,
            geo.lon_rad,
            az,
            el,
            t_rx.tow_s(),
            nav.header.ion_alpha.as_ref().unwrap(),
            nav.header.ion_beta.as_ref().unwrap(),
        ) * (GPS_L1_HZ / f_hz).powi(2);
        let trop = saastamoinen_m(geo.lat_rad, geo.height_m, el);
        let dts = st.clock_bias_s - st.group_delay_l1_s;
        let pr = C_MPS * tau + clk - C_MPS * dts + iono + trop;
        // Range rate from a numerical derivative of the geometric range and the tropospheric
        // delay (independent of the solver's analytic Sagnac-rate form), plus clock drifts.
        let range_at = |dt: f64| {
            let s = state(t_true.add_s(dt - tau)).unwrap();
            let th = w * tau;
            let rr = sc.r + sc.v * dt;
            let p = Vector3::new(
                th.cos() * s.pos_ecef_m.x + th.sin() * s.pos_ecef_m.y,
                -th.sin() * s.pos_ecef_m.x + th.cos() * s.pos_ecef_m.y,
                s.pos_ecef_m.z,
            );
            // The tropospheric delay follows the antenna's height (elevation held).
            let g = ecef_to_geodetic(&rr);
            (p - rr).norm() + saastamoinen_m(g.lat_rad, g.height_m, el)
        };
        let rate =
            (range_at(0.05) - range_at(-0.05)) / 0.1 + sc.drift_mps - C_MPS * st.clock_drift_s_s;
        sats.push(SatMeasurement {
            sat,
            pseudorange_m: pr,
            doppler_hz: Some(-rate * f_hz / C_MPS),
        });
    }
    EpochMeasurements { t_rx, sats }
}

#[test]
fn mixed_gps_glonass_recovers_a_known_position_velocity_and_inter_system_bias() {
    let mut nav = read_nav(&data("brdc3050.12n")).unwrap();
    nav.merge(read_nav(&data("brdc3050.12g")).unwrap());
    let sc = Scene {
        r: geodetic_to_ecef(&Geodetic::from_degrees(55.75, 37.62, 200.0)),
        v: Vector3::new(30.0, -20.0, 5.0),
        clk_gps_m: 12_345.6,
        clk_glo_m: 12_345.6 + 87.3,
        drift_mps: 15.0,
    };
    let mut worst = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..12 {
        let t =
            GpsTime::from_gps_calendar(2012, 10, 31, 1, 0, 0.0).add_s(1800.0 * f64::from(k) + 7.0);
        let m = simulate(&nav, &sc, t);
        let n_glo = m
            .sats
            .iter()
            .filter(|s| s.sat.system == GnssSystem::Glonass)
            .count();
        assert!(n_glo >= 3, "epoch {k}: {n_glo} GLONASS");
        let s = solve_epoch(&nav, &m, &SppOptions::default(), None);
        assert!(s.has_fix(), "{:?}", s.status);
        assert!(s.sats_used.iter().any(|x| x.system == GnssSystem::Glonass));
        assert!(!s.raim.fault_detected);
        let dp = (s.pos_ecef_m - sc.r).norm();
        let isb = s.clock_bias_glo_m.unwrap() - s.clock_bias_gps_m.unwrap();
        let dv = (s.vel_ecef_mps.unwrap() - sc.v).norm();
        worst.0 = worst.0.max(dp);
        worst.1 = worst.1.max((isb - 87.3).abs());
        worst.2 = worst.2.max(dv);
        assert!((s.clock_drift_mps.unwrap() - 15.0).abs() < 1e-3);
    }
    eprintln!(
        "mixed GPS+GLONASS synthetic: worst position {:.1e} m, ISB {:.1e} m, velocity {:.1e} m/s",
        worst.0, worst.1, worst.2
    );
    assert!(
        worst.0 < 1e-3 && worst.1 < 1e-3 && worst.2 < 1e-3,
        "{worst:?}"
    );

    // GLONASS alone still fixes (its own clock), and fewer than 4 satellites is a no-fix.
    let t = GpsTime::from_gps_calendar(2012, 10, 31, 6, 0, 7.0);
    let m = simulate(&nav, &sc, t);
    let glo_only = SppOptions {
        use_gps: false,
        ..Default::default()
    };
    let s = solve_epoch(&nav, &m, &glo_only, None);
    assert!(s.has_fix() && (s.pos_ecef_m - sc.r).norm() < 1e-3);
    assert!(s.clock_bias_gps_m.is_none());
    let few = EpochMeasurements {
        t_rx: m.t_rx,
        sats: m
            .sats
            .iter()
            .filter(|x| x.sat.system == GnssSystem::Gps)
            .take(3)
            .copied()
            .collect(),
    };
    let s = solve_epoch(&nav, &few, &SppOptions::default(), None);
    assert!(!s.has_fix(), "{:?}", s.status);
}
