//! The PVT solver on the shipped real data (`/work/shared/data/rinex`, see its README):
//! accuracy against the surveyed station position, RAIM on an injected fault, bad-input
//! errors, and the mixed GPS+GLONASS path on pseudoranges generated from the real 2012
//! broadcast ephemerides.

use gnss_receiver::gnss::atmosphere::{klobuchar_l1_m, saastamoinen_m};
use gnss_receiver::gnss::hatch::{RestartReason, SmoothingCarrier};
use gnss_receiver::gnss::rinex::RinexErrorKind;
use gnss_receiver::gnss::spp::SatMeasurement;
use gnss_receiver::gnss::{
    C_MPS, EpochMeasurements, Error, Frequencies, GPS_L1_HZ, GnssSystem, GpsTime, KlobucharSource,
    NavData, PvtOptions, SatId, SppOptions, glonass_g1_hz, read_nav, read_obs, solve_epoch,
    solve_file, solve_obs, write_pvt_csv,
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
    let run = solve_file(
        &data("30400920.05o"),
        &data("30400920.05n"),
        &PvtOptions::default(),
    )
    .unwrap();
    assert!(run.warnings.is_empty(), "{:?}", run.warnings);
    assert_eq!(run.klobuchar, KlobucharSource::Broadcast);
    let sols = &run.solutions;
    assert_eq!(sols.len(), 120);
    let fixes = sols.iter().filter(|s| s.has_fix()).count();
    let e = errors_3d(sols, &truth);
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

    let tmp = tempfile::Builder::new()
        .prefix("navbox-h4-")
        .tempdir()
        .unwrap();
    let dir = tmp.path();
    let csv = dir.join("pvt.csv");
    write_pvt_csv(&csv, sols).unwrap();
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
    let sols = solve_obs(&obs, &nav, "30400920.05n", &PvtOptions::default())
        .unwrap()
        .solutions;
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
    let tmp = tempfile::Builder::new()
        .prefix("navbox-h4-bad-")
        .tempdir()
        .unwrap();
    let dir = tmp.path();
    let bad = dir.join("bad.05n");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let err = solve_file(&data("30400920.05o"), &bad, &PvtOptions::default()).unwrap_err();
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
}

#[test]
fn epoch_outside_ephemeris_validity_is_an_error_naming_file_line_and_field() {
    // 2005 observations with the 2012 navigation file.
    let err = solve_file(
        &data("30400920.05o"),
        &data("brdc3050.12n"),
        &PvtOptions::default(),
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

fn rms_3d(sols: &[gnss_receiver::gnss::EpochSolution], truth: &Vector3<f64>) -> f64 {
    let e = errors_3d(sols, truth);
    assert!(!e.is_empty(), "no fix");
    (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
}

/// Upper bound on `navbox pvt`'s default solution (L1 code + broadcast Klobuchar, smoothed
/// with the divergence-free L1/L2 carrier) on the real file, m (measured 1.16; rnx2rtkp
/// single frequency 1.49, see `external_tools.rs`).
const MAX_RMS_DEFAULT_M: f64 = 1.19;

/// The documented figures of each way of using the real file, one test, so the table of
/// docs/figures.md and the reasons for the default are checked: smoothing helps, the divergence-free
/// carrier helps more than the L1 carrier, and the ionosphere-free code of this C/A + P2
/// receiver is worse (its P1-C1 satellite biases are uncorrected, 2.55 times).
#[test]
fn real_file_variants_single_dual_smoothed() {
    let obs = read_obs(&data("30400920.05o")).unwrap();
    let nav = read_nav(&data("30400920.05n")).unwrap();
    let truth = obs.header.approx_pos_ecef_m.unwrap();
    let with = |frequencies, hatch: bool| {
        let o = PvtOptions {
            frequencies,
            hatch: hatch.then(Default::default),
            ..Default::default()
        };
        let run = solve_obs(&obs, &nav, "30400920.05n", &o).unwrap();
        assert_eq!(run.solutions.iter().filter(|s| s.has_fix()).count(), 120);
        (rms_3d(&run.solutions, &truth), run)
    };
    let (l1_raw, _) = with(Frequencies::L1, false);
    let (l1_smoothed, l1s) = with(Frequencies::L1, true);
    let (auto_raw, _) = with(Frequencies::Auto, false);
    let (auto, run) = with(Frequencies::Auto, true);
    let (if_raw, ifr) = with(Frequencies::IonoFree, false);
    let (if_smoothed, _) = with(Frequencies::IonoFree, true);
    eprintln!(
        "30400920.05o 3-D RMS: L1 raw {l1_raw:.3} m, L1 + L1-carrier smoothing {l1_smoothed:.3} m, \
         auto raw {auto_raw:.3} m, auto (L1 + divergence-free smoothing) {auto:.3} m, \
         ionosphere-free C1+P2 raw {if_raw:.3} m, smoothed {if_smoothed:.3} m"
    );
    for n in &run.notes {
        eprintln!("  {n}");
    }
    // The default: no ionosphere-free code for C/A + P2, every measurement smoothed with
    // the divergence-free carrier except the restarts.
    assert_eq!(run.iono_free_measurements, 0);
    let df = run.smoothed_measurements[&SmoothingCarrier::DivergenceFree];
    assert!(df > 1000, "{df}");
    assert!(
        run.notes[0].contains("C1 code + Klobuchar"),
        "{}",
        run.notes[0]
    );
    assert!(run.notes[0].contains("C1+P2 not used"), "{}", run.notes[0]);
    // LLI-flagged slips restart the filter (the file has 6 LLI-flagged L1 phases, some on
    // satellites below the mask or at their first epoch).
    assert!(run.hatch_restarts[&RestartReason::LossOfLock] >= 2);
    assert!(l1s.smoothed_measurements[&SmoothingCarrier::L1] > 1000);
    assert!(ifr.iono_free_measurements > 1000 && ifr.single_measurements < 10);
    assert!(ifr.notes[0].contains("forced"), "{}", ifr.notes[0]);
    // The order of the figures.
    assert!((auto_raw - l1_raw).abs() < 1e-9, "raw auto is raw L1 here");
    assert!(auto < l1_smoothed && l1_smoothed < l1_raw);
    assert!(auto < MAX_RMS_DEFAULT_M, "{auto}");
    assert!(if_smoothed < if_raw && if_smoothed > 2.0 * auto);
}

/// A copy of the navigation file without its `ION ALPHA` / `ION BETA` lines: a warning
/// naming the file, RTKLIB's default coefficients instead (never a silent zero), and a
/// solution within 0.5 m RMS of the one with the broadcast coefficients.
#[test]
fn a_navigation_file_without_ionosphere_lines_warns_and_falls_back() {
    let text = std::fs::read_to_string(data("30400920.05n")).unwrap();
    let stripped: String = text
        .lines()
        .filter(|l| !l.contains("ION ALPHA") && !l.contains("ION BETA"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(text.lines().count(), stripped.lines().count() + 2);
    let tmp = tempfile::Builder::new()
        .prefix("navbox-noion-")
        .tempdir()
        .unwrap();
    let dir = tmp.path();
    let path = dir.join("noion.05n");
    std::fs::write(&path, stripped).unwrap();
    let truth = read_obs(&data("30400920.05o"))
        .unwrap()
        .header
        .approx_pos_ecef_m
        .unwrap();
    let full = solve_file(
        &data("30400920.05o"),
        &data("30400920.05n"),
        &PvtOptions::default(),
    )
    .unwrap();
    let run = solve_file(&data("30400920.05o"), &path, &PvtOptions::default()).unwrap();
    assert_eq!(run.klobuchar, KlobucharSource::Fallback);
    assert_eq!(run.warnings.len(), 1, "{:?}", run.warnings);
    let w = &run.warnings[0];
    assert!(w.contains("noion.05n") && w.contains("ION ALPHA"), "{w}");
    assert!(w.contains("RTKLIB's default Klobuchar"), "{w}");
    let (a, b) = (
        rms_3d(&full.solutions, &truth),
        rms_3d(&run.solutions, &truth),
    );
    // Without any correction (the behaviour the issue reported) the same file is far off.
    let none = PvtOptions {
        spp: SppOptions {
            klobuchar_fallback: None,
            ..Default::default()
        },
        ..Default::default()
    };
    let bare = solve_file(&data("30400920.05o"), &path, &none).unwrap();
    assert_eq!(bare.klobuchar, KlobucharSource::Missing);
    assert!(
        bare.warnings[0].contains("no ionospheric correction"),
        "{}",
        bare.warnings[0]
    );
    let c = rms_3d(&bare.solutions, &truth);
    eprintln!(
        "without ION lines: default coefficients {b:.3} m (broadcast {a:.3} m), no correction {c:.3} m"
    );
    assert!((b - a).abs() < 0.5, "{b} vs {a}");
    assert!(c > 2.0 * a, "{c}");
}

/// Dual-frequency P1/P2 observations generated from the real 2005 ephemerides for a static
/// receiver at the station, with an ionosphere three times the broadcast Klobuchar model's
/// (as on a disturbed day) and deterministic code noise: the default solution uses the
/// ionosphere-free combination (P(Y) on both frequencies), which removes the ionosphere the
/// L1 solution cannot, and carrier smoothing averages the noise.
#[test]
fn ionosphere_free_p1_p2_removes_an_ionosphere_klobuchar_misses() {
    use gnss_receiver::gnss::rinex_obs::{ObsData, ObsEpoch, ObsHeader, ObsValue, SatObs};
    use gnss_receiver::gnss::signals::GPS_L2_HZ;
    let nav = read_nav(&data("30400920.05n")).unwrap();
    let (alpha, beta) = nav.klobuchar().unwrap();
    let truth = Vector3::new(-3978242.4348, 3382841.1715, 3649902.7667);
    let geo = ecef_to_geodetic(&truth);
    let c = c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
    let gamma = (GPS_L1_HZ / GPS_L2_HZ).powi(2);
    let (lam1, lam2) = (C_MPS / GPS_L1_HZ, C_MPS / GPS_L2_HZ);
    let w = navbox_common::earth::OMEGA_IE_RADPS;
    let clk_m = 3000.0;
    let mut header = ObsHeader {
        version: 2.11,
        system: 'G',
        approx_pos_ecef_m: Some(truth),
        ..Default::default()
    };
    header.obs_types.insert(
        'G',
        ["P1", "P2", "L1", "L2", "D1", "D2"]
            .map(String::from)
            .to_vec(),
    );
    let mut obs = ObsData {
        file: "synthetic.obs".into(),
        header,
        ..Default::default()
    };
    let mut seed = 12345u64;
    let mut noise = || {
        // Uniform in [-1, 1) m from a 64-bit LCG (Knuth's MMIX constants).
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    };
    // Range + clocks + troposphere (the broadcast clock: P1/P2 ionosphere-free), the L1
    // ionosphere (three times Klobuchar) and c TGD of a satellite at receive time `t`.
    let model = |prn: u8, t: GpsTime| -> Option<(f64, f64, f64)> {
        let t_true = t.add_s(-clk_m / C_MPS);
        let eph = nav.gps_ephemeris(prn, t_true, 7500.0).ok()?;
        let mut tau = 0.07;
        let mut st = eph.state_at(t_true);
        let mut rs = st.pos_ecef_m;
        for _ in 0..10 {
            st = eph.state_at(t_true.add_s(-tau));
            let th = w * tau;
            rs = Vector3::new(
                th.cos() * st.pos_ecef_m.x + th.sin() * st.pos_ecef_m.y,
                -th.sin() * st.pos_ecef_m.x + th.cos() * st.pos_ecef_m.y,
                st.pos_ecef_m.z,
            );
            tau = (rs - truth).norm() / C_MPS;
        }
        let ned = c.transpose() * (rs - truth).normalize();
        let el = (-ned.z).asin();
        if el.to_degrees() < 5.0 {
            return None;
        }
        let az = ned.y.atan2(ned.x);
        let i1 = 3.0 * klobuchar_l1_m(geo.lat_rad, geo.lon_rad, az, el, t.tow_s(), &alpha, &beta);
        let trop = saastamoinen_m(geo.lat_rad, geo.height_m, el);
        let base = C_MPS * tau + clk_m - C_MPS * st.clock_bias_s + trop;
        Some((base, i1, C_MPS * st.group_delay_l1_s))
    };
    for k in 0..60 {
        let t = GpsTime::from_gps_calendar(2005, 4, 2, 0, 0, 30.0 * f64::from(k));
        let mut sats = Vec::new();
        for prn in nav.gps.keys().copied() {
            let Some((base, i1, tgd)) = model(prn, t) else {
                continue;
            };
            let p1 = base + tgd + i1 + 0.5 * noise();
            let p2 = base + gamma * tgd + gamma * i1 + 0.5 * noise();
            let l1 = (base - i1) / lam1 + 1.0e6;
            let l2 = (base - gamma * i1) / lam2 - 2.0e6;
            // Dopplers: the phase rates (the ionosphere advances the carrier), from a
            // central difference over +-0.5 s.
            let (Some((b_a, i_a, _)), Some((b_b, i_b, _))) =
                (model(prn, t.add_s(-0.5)), model(prn, t.add_s(0.5)))
            else {
                continue;
            };
            let d1 = -((b_b - b_a) - (i_b - i_a)) / lam1;
            let d2 = -((b_b - b_a) - gamma * (i_b - i_a)) / lam2;
            let v = |value: f64| {
                Some(ObsValue {
                    value,
                    lli: None,
                    ssi: None,
                })
            };
            sats.push(SatObs {
                sat: SatId::gps(prn),
                obs: vec![v(p1), v(p2), v(l1), v(l2), v(d1), v(d2)],
            });
        }
        obs.epochs.push(ObsEpoch {
            t,
            flag: 0,
            line: 1 + k as usize,
            rx_clock_offset_s: None,
            sats,
        });
    }
    let solve = |frequencies, hatch: bool| {
        let o = PvtOptions {
            frequencies,
            hatch: hatch.then(Default::default),
            ..Default::default()
        };
        solve_obs(&obs, &nav, "30400920.05n", &o).unwrap()
    };
    let auto = solve(Frequencies::Auto, true);
    let auto_raw = solve(Frequencies::Auto, false);
    let l1 = solve(Frequencies::L1, false);
    assert!(auto.single_measurements == 0 && auto.iono_free_measurements > 300);
    assert!(
        auto.notes[0].contains("ionosphere-free code P1+P2"),
        "{}",
        auto.notes[0]
    );
    assert!(
        auto.notes[0].contains("no TGD, no DCB"),
        "{}",
        auto.notes[0]
    );
    let (a, r, s) = (
        rms_3d(&auto.solutions, &truth),
        rms_3d(&auto_raw.solutions, &truth),
        rms_3d(&l1.solutions, &truth),
    );
    eprintln!(
        "synthetic P1/P2, 3x Klobuchar ionosphere: L1 {s:.3} m, ionosphere-free raw {r:.3} m, smoothed {a:.3} m"
    );
    assert!(s > 2.0, "L1 + Klobuchar misses 2/3 of the ionosphere: {s}");
    // The ionosphere-free Doppler: the static receiver's velocity to mm/s (the receiver
    // clock is constant: no drift).
    let vmax = auto
        .solutions
        .iter()
        .map(|x| x.vel_ecef_mps.unwrap().norm())
        .fold(0.0, f64::max);
    let drift = auto
        .solutions
        .iter()
        .map(|x| x.clock_drift_mps.unwrap().abs())
        .fold(0.0, f64::max);
    eprintln!("ionosphere-free Doppler: max speed {vmax:.1e} m/s, max clock drift {drift:.1e} m/s");
    assert!(vmax < 5e-3 && drift < 5e-3, "{vmax} {drift}");
    assert!(
        auto.notes[0].contains("Doppler ionosphere-free D1+D2"),
        "{}",
        auto.notes[0]
    );
    assert!(r < 3.0 && a < 0.5 * r, "raw {r}, smoothed {a}");
}
