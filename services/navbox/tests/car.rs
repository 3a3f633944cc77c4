//! The `car` scenario (issue 10): a MEMS IMU and an RTK receiver in town, as the regression
//! test of users' own drives. Properties over seeds, in process (the same numbers as the
//! three-process lockstep run), plus the export -> replay round trip through the binary.

mod common;

use navbox_experiments::evaluate::{EpochError, OutageFigures, evaluate, outage_figures};
use navbox_protocol::nav_mode;
use navbox_system::inproc::{InProcRun, run_in_process};
use navbox_system::scenario::{Scenario, load};
use std::path::Path;

const SEEDS: [u64; 4] = [1, 2, 3, 4];

fn scenario(seed: u64, set: &[&str]) -> Scenario {
    let mut set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    set.push(format!("seed={seed}"));
    load("car", &set).expect("car scenario")
}

struct Evaluated {
    run: InProcRun,
    epochs: Vec<EpochError>,
    outages: Vec<OutageFigures>,
    sc: Scenario,
}

fn run(seed: u64, set: &[&str]) -> Evaluated {
    let sc = scenario(seed, set);
    let run = run_in_process(&sc).expect("run");
    let traj = navbox_trajectory::build(&sc.trajectory).unwrap();
    let epochs = evaluate(traj.as_ref(), &run.solutions);
    let antenna = |t: f64| Some(sc.gnss.antenna_truth(&traj.truth(t)).pos_ecef_m);
    let outages = outage_figures(&epochs, &run.pvts, &sc, &antenna);
    Evaluated {
        run,
        epochs,
        outages,
        sc,
    }
}

fn horizontal(e: &EpochError) -> f64 {
    e.pos_err_ned_m.x.hypot(e.pos_err_ned_m.y)
}

/// The acceptance on the default `car` scenario, for every seed:
/// - integrated horizontal RMS <= 0.1 m (every epoch with GNSS, from 10 s after the filter
///   starts, except the 10 s after each outage);
/// - no stretch of more than 5 s in which every GNSS velocity is rejected;
/// - after each outage the error is back under 0.5 m within 10 s of GNSS returning;
/// - each outage's final error beside a constant-velocity extrapolation of the last fix,
///   which it beats by a factor of 10 at least;
/// - and no divergence to recover from in the first place.
#[test]
fn the_car_with_default_settings_meets_the_acceptance_over_seeds() {
    for seed in SEEDS {
        let r = run(seed, &[]);
        let st = r.run.integration().expect("EKF");
        let started = st.started_s.expect("the filter started");
        let after_outage = |t: f64| {
            r.sc.gnss
                .outages_s
                .iter()
                .any(|o| t >= o[0] && t <= o[1] + 10.0)
        };
        let integrated: Vec<f64> = r
            .epochs
            .iter()
            .filter(|e| {
                e.nav.mode == nav_mode::INTEGRATED
                    && e.t_s >= started + 10.0
                    && !after_outage(e.t_s)
            })
            .map(horizontal)
            .collect();
        assert!(
            integrated.len() > 40_000,
            "seed {seed}: {}",
            integrated.len()
        );
        let rms = (integrated.iter().map(|v| v * v).sum::<f64>() / integrated.len() as f64).sqrt();
        println!("seed {seed}: integrated horizontal RMS {rms:.4} m, {st:?}");
        assert!(rms <= 0.1, "seed {seed}: integrated horizontal RMS {rms} m");
        assert!(
            st.longest_vel_rejected_s <= 5.0,
            "seed {seed}: {} s of rejected velocities",
            st.longest_vel_rejected_s
        );
        assert_eq!(st.divergences, 0, "seed {seed}: {st:?}");
        assert_eq!(r.outages.len(), 3, "seed {seed}: {:?}", r.outages);
        for o in &r.outages {
            println!("seed {seed}: {o:?}");
            let back = o.recovered_after_s.expect("recovered");
            assert!(back <= 10.0, "seed {seed}: {o:?}");
            let cv = o.cv_baseline_pos_m_final.expect("baseline");
            assert!(cv >= 10.0 * o.pos_m_final, "seed {seed}: {o:?}");
        }
    }
}

/// A deliberately diverged start: the given initial attitude 90 deg off in heading, GNSS
/// from 30 s (the car is then braking for its first turn). The filter starts on it,
/// diverges, is re-initialised and re-aligned from the GNSS course, and is back (position
/// under 0.5 m, velocity under 0.1 m/s, heading under 2 deg) within 10 s of GNSS, with the
/// events in its figures.
#[test]
fn a_90_deg_heading_error_at_the_start_recovers_within_10_s_of_gnss() {
    for seed in [1, 2, 3] {
        let r = run(
            seed,
            &[
                "nav.integration.alignment=\"given\"",
                "nav.initial_error.att_ned_arcmin=[0.0, 0.0, 5400.0]",
                "gnss.outages_s=[[0.0, 30.0], [250.0, 290.0]]",
            ],
        );
        let figs = r.run.nav_figures().unwrap();
        let st = figs.integration.unwrap();
        assert!(st.divergences >= 1, "seed {seed}: {st:?}");
        assert!(!figs.recoveries.is_empty() && figs.recoveries.iter().any(|e| e.realigned));
        let last = figs.recoveries.last().unwrap().t_s;
        assert!(last <= 40.0, "seed {seed}: {:?}", figs.recoveries);
        for e in r.epochs.iter().filter(|e| e.t_s >= 40.0 && e.t_s < 250.0) {
            let v = e.vel_err_ned_mps.unwrap().norm();
            let att = e.att_err_ned_rad.unwrap().norm();
            assert!(
                e.pos_err_ned_m.norm() < 0.5 && v < 0.1 && att < 2f64.to_radians(),
                "seed {seed} at {} s: {} m, {v} m/s, {} deg",
                e.t_s,
                e.pos_err_ned_m.norm(),
                att.to_degrees()
            );
        }
    }
}

fn navbox_bin() -> &'static str {
    env!("CARGO_BIN_EXE_navbox")
}

fn sh(args: &[&str]) -> std::process::Output {
    let out = std::process::Command::new(navbox_bin())
        .args(args)
        .output()
        .expect("navbox runs");
    assert!(
        out.status.success(),
        "navbox {args:?}: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// A fresh `navbox-car-<name>-XXXXXX` directory with `sim/`: the `car` scenario run in
/// process for `duration_s` (with `extra` options) and exported to `sim/csv`.
fn simulated_drive(
    name: &str,
    duration_s: u32,
    extra: &[&str],
) -> (common::TestDir, std::path::PathBuf) {
    let base = common::test_dir(&format!("car-{name}"));
    let sim = base.join("sim");
    let d = duration_s.to_string();
    let mut args = vec![
        "run",
        "--scenario",
        "car",
        "--in-process",
        "--duration-s",
        &d,
    ];
    args.extend_from_slice(extra);
    args.extend(["--out", sim.to_str().unwrap()]);
    sh(&args);
    sh(&["export", "--in", sim.to_str().unwrap()]);
    (base, sim)
}

/// Round trip: a simulated car run exported (`navbox export`) and replayed from its own IMU
/// and GNSS files gives the same solution to rounding (the export writes every value exactly,
/// but only the upper triangle of each PVT covariance, which the simulator leaves asymmetric
/// in the last bit). With the run's own PVTs as the reference
/// (`replay.reference_file`, of the antenna) the replay has error figures and plots;
/// without a reference it has none at all, and says so.
#[test]
fn an_exported_run_replays_to_the_same_solution() {
    let (base, sim) = simulated_drive("roundtrip", 150, &[]);
    let csv = sim.join("csv");
    assert!(csv.join("imu.csv").is_file() && csv.join("gnss_pvt.csv").is_file());
    // The simulated MEMS's gyro noise, as the simulation's filter has it (a replayed MEMS's
    // default angle random walk is larger).
    let gyro_sigma = navbox_common::imu_grade::ImuGrade::Mems
        .stats(100.0)
        .unwrap()
        .gyro
        .noise_sigma;
    let scenario = |reference: bool| {
        format!(
            "name = \"car-replay\"\nduration_s = 150.0\n\
             [trajectory]\nkind = \"car\"\nheading_deg = 30.0\n\
             [imu]\ngrade = \"mems\"\nrate_hz = 100.0\n\
             gyro_bias_sigma_radps = 8.7e-4\naccel_bias_sigma_mps2 = 0.05\n\
             [replay]\nimu_csv = \"sim/csv/imu.csv\"\ngnss_file = \"sim/csv/gnss_pvt.csv\"\n{}\
             [gnss]\nmode = \"replay\"\noutput_delay_s = 0.05\n\
             [nav]\nfilter = \"ekf\"\n[nav.integration]\nlever_arm_body_m = [0.5, 0.0, -1.2]\n\
             gnss_vel_model_sigma_mps = 0.02\npos_loop_q_m2ps = 1e-4\n\
             adaptive_model_noise = false\n\
             [nav.integration.initial_sigmas]\ngyro_bias_radps = 8.7e-4\naccel_bias_mps2 = 0.05\n\
             [nav.integration.ekf]\nvel_model_noise_mps_per_sqrt_s = 0.0\ngyro_noise_sigma_radps = {gyro_sigma:e}\n",
            if reference {
                "reference_file = \"sim/csv/gnss_pvt.csv\"\nreference_point = \"antenna\"\n"
            } else {
                ""
            }
        )
    };
    // A replayed MEMS gets a real sensor's defaults (consumer-class turn-on biases, 5 cm/s
    // model error, velocity process noise, its adaptive part and an angle random walk floor,
    // a position loop that follows the fixes): the scenario states the
    // simulated MEMS's values, so the replay runs the same filter as the simulation.
    for reference in [true, false] {
        let file = base.join(format!("replay-{reference}.toml"));
        std::fs::write(&file, scenario(reference)).unwrap();
        let out = base.join(format!("replay-{reference}"));
        let o = sh(&[
            "run",
            "--scenario",
            file.to_str().unwrap(),
            "--in-process",
            "--out",
            out.to_str().unwrap(),
        ]);
        let (a, b) = (summary(&sim), summary(&out));
        // Replayed: auto alignment is in-motion, as the car scenario sets it.
        assert_eq!(
            b["nav"]["integration"]["started_s"],
            a["nav"]["integration"]["started_s"]
        );
        let rec = |d: &Path| -> Vec<navbox_protocol::NavSolution> {
            navbox_runtime::record::read_recording(&navbox_runtime::record::recording_path(
                &d.join("rec"),
                navbox_protocol::NAV_SOLUTION.key,
            ))
            .unwrap()
        };
        let (sa, sb) = (rec(&sim), rec(&out));
        assert_eq!(sa.len(), sb.len());
        let worst = sa
            .iter()
            .zip(&sb)
            .map(|(x, y)| {
                assert_eq!(x.header.t_valid_ns, y.header.t_valid_ns);
                let d: f64 = (0..3)
                    .map(|k| (x.pos_ecef_m[k] - y.pos_ecef_m[k]).powi(2))
                    .sum();
                d.sqrt()
            })
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-6,
            "replay differs from the simulation by {worst} m"
        );
        if reference {
            assert_eq!(b["truth"]["source"], "reference");
            let rms = b["errors"]["all"]["pos_horizontal_m"]["rms"]
                .as_f64()
                .unwrap();
            assert!(rms < 1.0, "{rms}");
            assert!(out.join("plots/errors.svg").is_file());
            assert!(out.join("plots/innovations.svg").is_file());
            assert_eq!(
                b["outages"].as_array().unwrap().len(),
                1,
                "{}",
                b["outages"]
            );
        } else {
            assert_eq!(b["truth"]["source"], "none");
            assert!(b["errors"]["all"].is_null() && b["errors"]["integrated"].is_null());
            assert!(b["gnss"]["pos_err_m"].is_null());
            assert_eq!(b["outages"].as_array().unwrap().len(), 0);
            assert!(!out.join("plots").exists());
            assert!(
                String::from_utf8_lossy(&o.stderr).contains("no error figures"),
                "{}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
    }
}

/// The kept-back real drive's checks (issue 16) on a simulated car replayed as a user's
/// recording with nothing but the defaults: a MEMS IMU at 100 Hz and RTK fixes at 4 Hz
/// (1-2 cm), the scenario naming only the files, the grade, the rate and the lever arm (no
/// `[trajectory]`: a replay gets the placeholder). The replay's real-sensor defaults
/// (consumer-class turn-on biases, 5 cm/s model error) are looser than the simulated MEMS:
/// no divergence recovery, horizontal RMS <= 0.10 m against the fixes over the whole run
/// from its first solution (aligning until the in-motion alignment), and a position from
/// the first nav.csv row on.
#[test]
fn a_drive_replayed_with_the_defaults_follows_its_fixes_from_the_start() {
    let (base, _sim) = simulated_drive("defaults", 300, &["--set", "gnss.outages_s=[]"]);
    let file = base.join("drive.toml");
    std::fs::write(
        &file,
        "name = \"drive\"\nduration_s = 300.0\n\
         [imu]\ngrade = \"mems\"\nrate_hz = 100.0\n\
         [replay]\nimu_csv = \"sim/csv/imu.csv\"\ngnss_file = \"sim/csv/gnss_pvt.csv\"\n\
         reference_file = \"sim/csv/gnss_pvt.csv\"\nreference_point = \"antenna\"\n\
         [gnss]\nmode = \"replay\"\n\
         [nav]\nfilter = \"ekf\"\n[nav.integration]\nlever_arm_body_m = [0.5, 0.0, -1.2]\n",
    )
    .unwrap();
    let out = base.join("replay");
    sh(&[
        "run",
        "--scenario",
        file.to_str().unwrap(),
        "--in-process",
        "--out",
        out.to_str().unwrap(),
    ]);
    let s = summary(&out);
    assert_eq!(s["nav"]["integration"]["divergences"], 0, "{}", s["nav"]);
    let rms = s["errors"]["all"]["pos_horizontal_m"]["rms"]
        .as_f64()
        .unwrap();
    println!("drive with defaults: horizontal RMS {rms:.4} m over the whole run");
    assert!(rms <= 0.10, "horizontal RMS {rms} m");
    let nav = std::fs::read_to_string(out.join("nav.csv")).unwrap();
    let first = nav.lines().nth(1).unwrap();
    assert!(
        !first.split(',').nth(1).unwrap().is_empty() && first.ends_with(",aligning"),
        "{first}"
    );
}
