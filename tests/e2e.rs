//! Multi-process end-to-end tests: the real `navbox`, `imu-frontend`, `gnss-receiver` and
//! `nav-computer` binaries over iceoryx2, each run in its own iceoryx2 domain.
//! Cargo builds the binaries they run (`CARGO_BIN_EXE_*`), so they never test stale code.

mod support;
use std::io::Read;
use std::time::Duration;
use support::*;

/// Acceptance: lockstep, 30 s, seed 7: every IMU sample published and received exactly once
/// and in order; a second identical run gives the same digest; nothing left in /dev/shm.
#[test]
fn lockstep_static_delivers_every_sample_once_and_is_deterministic() {
    let a = out_dir("lockstep-a");
    let b = out_dir("lockstep-b");
    let args = [
        "--scenario",
        "static",
        "--mode",
        "lockstep",
        "--duration-s",
        "30",
        "--seed",
        "7",
    ];
    for d in [&a, &b] {
        let child = navbox_spawn(d, &args);
        let pid = child.id();
        let o = child.wait_with_output().unwrap();
        assert!(o.status.success(), "navbox failed: {}", stderr_of(&o));
        assert!(
            ipc_leftovers(pid).is_empty(),
            "leftovers: {:?}",
            ipc_leftovers(pid)
        );
    }
    let (sa, sb) = (summary(&a), summary(&b));
    for s in [&sa, &sb] {
        assert_eq!(get(s, "/messages/imu/published"), 30000);
        assert_eq!(get(s, "/messages/imu/received"), 30000);
        assert_eq!(get(s, "/messages/imu/seq_gaps"), 0);
        assert_eq!(get(s, "/messages/imu/rejected"), 0);
        // 10 Hz PVT from t = 0 to 30 s inclusive, all fused by the rule.
        assert_eq!(get(s, "/messages/gnss_pvt/published"), 301);
        assert_eq!(get(s, "/messages/gnss_pvt/received"), 301);
        assert_eq!(
            get(s, "/messages/aiding/published"),
            get(s, "/messages/aiding/received")
        );
        assert_eq!(get(s, "/messages/aiding/seq_gaps"), 0);
        assert_eq!(
            get(s, "/ipc/leftover_files"),
            0,
            "processes must clean up their own shared memory"
        );
        for p in ["imu-frontend", "gnss-receiver", "nav-computer"] {
            assert_eq!(get(s, &format!("/processes/{p}/exit_code")), 0);
        }
        assert!(f64_at(s, "/latency_us/imu_to_nav/count") >= 30000.0);
    }
    assert_eq!(
        get(&sa, "/digest"),
        get(&sb, "/digest"),
        "lockstep must be bit-identical across runs"
    );
    // The recording holds every sample, in order.
    let csv_dir = a.join("csv");
    let o = std::process::Command::new(bin("navbox"))
        .args(["export", "--in"])
        .arg(&a)
        .arg("--out")
        .arg(&csv_dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    let text = std::fs::read_to_string(csv_dir.join("imu.csv")).unwrap();
    let seqs: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(seqs, (0..30000).collect::<Vec<u64>>());
    // nav.csv at 10 Hz with named columns.
    let nav = std::fs::read_to_string(a.join("nav.csv")).unwrap();
    assert!(nav.lines().next().unwrap().starts_with("t_s,pos_ecef_x_m"));
    assert_eq!(nav.lines().count(), 1 + 300);
    assert!(nav.lines().next().unwrap().ends_with(",mode,mode_name"));
    // nav.nmea: GGA, RMC, VTG per nav.csv row, and a TXT at each change of mode.
    let nmea = std::fs::read_to_string(a.join("nav.nmea")).unwrap();
    assert_eq!(
        nmea.lines().filter(|l| l.starts_with("$GNGGA")).count(),
        300
    );
    assert!(nmea.lines().any(|l| l.starts_with("$GNTXT")));
}

/// A different seed gives a different noise realisation (the digest is not a constant).
#[test]
fn seed_changes_the_digest() {
    let a = out_dir("seed-a");
    let b = out_dir("seed-b");
    let [sa, sb] = [(&a, "1"), (&b, "2")].map(|(d, seed)| {
        navbox_run_ok(
            d,
            &["--scenario", "static", "--duration-s", "2", "--seed", seed],
        )
    });
    assert_ne!(get(&sa, "/digest"), get(&sb, "/digest"));
}

/// Acceptance: ideal sensors, static, 600 s: drift < 0.01 m. The gravity model takes its
/// height from GNSS, so the drift left is that height's noise through the gravity gradient:
/// this acceptance is measured with the foundation's `pvt-noise` receiver (0.2 m per axis).
/// The default measurement-level receiver's ~0.3 m vertical noise gives 1.3 cm.
#[test]
fn ideal_static_drifts_less_than_a_centimetre_in_600_s() {
    let d = out_dir("ideal-static");
    let s = navbox_run_ok(
        &d,
        &[
            "--scenario",
            "static",
            "--duration-s",
            "600",
            "--set",
            "imu.grade=ideal",
            "--set",
            "gnss.mode=pvt-noise",
        ],
    );
    let max = f64_at(&s, "/errors/free_inertial/pos_m/max");
    assert!(max < 0.01, "static ideal drift {max} m");
}

/// Acceptance: ideal sensors, the paper's 50 g trajectory, 600 s: drift < 1 m.
#[test]
fn ideal_paper_hd_drifts_less_than_a_metre_in_600_s() {
    let d = out_dir("ideal-paper-hd");
    let s = navbox_run_ok(
        &d,
        &[
            "--scenario",
            "paper-hd",
            "--duration-s",
            "600",
            "--set",
            "imu.grade=ideal",
        ],
    );
    let max = f64_at(&s, "/errors/free_inertial/pos_m/max");
    assert!(max < 1.0, "paper-hd ideal drift {max} m");
    assert_eq!(get(&s, "/messages/imu/received"), 600_000);
}

/// Real time: 5 s at 1 kHz paced by absolute deadlines; every sample delivered, latency
/// percentiles present (their values are the benchmark's business).
#[test]
fn realtime_static_paces_at_1khz() {
    let d = out_dir("realtime");
    let s = navbox_run_ok(
        &d,
        &[
            "--scenario",
            "static",
            "--mode",
            "realtime",
            "--duration-s",
            "5",
        ],
    );
    assert_eq!(get(&s, "/mode"), "realtime");
    assert_eq!(get(&s, "/messages/imu/published"), 5000);
    assert_eq!(get(&s, "/messages/imu/received"), 5000);
    assert_eq!(get(&s, "/latency_us/measures"), "latency");
    // Rates and latencies are figures of the benchmark, not of a test: here only that they
    // were measured.
    assert!(f64_at(&s, "/throughput/imu_rate_hz") > 0.0);
    for path in ["imu_to_nav", "imu_to_aiding"] {
        assert!(f64_at(&s, &format!("/latency_us/{path}/count")) > 0.0);
        let p50 = f64_at(&s, &format!("/latency_us/{path}/p50"));
        let p99 = f64_at(&s, &format!("/latency_us/{path}/p99"));
        assert!(p50 > 0.0 && p99 >= p50, "{path}: p50 {p50} p99 {p99}");
    }
    // End to end: every aiding taken by the receiver is measured from its IMU sample's time
    // of validity, which is earlier than its publication, so sample by sample (and so at
    // every percentile) it is at least the publish -> receiver hop.
    let aidings = f64_at(&s, "/messages/aiding/received");
    assert!(aidings >= 490.0, "{aidings} aidings");
    assert_eq!(
        f64_at(&s, "/latency_us/imu_valid_to_receiver/count"),
        aidings
    );
    for p in ["p50", "p99", "max"] {
        let e2e = f64_at(&s, &format!("/latency_us/imu_valid_to_receiver/{p}"));
        let hop = f64_at(&s, &format!("/latency_us/aiding_to_receiver/{p}"));
        assert!(e2e >= hop, "{p}: end to end {e2e} us < hop {hop} us");
    }
}

/// A child killed with SIGKILL is reported with its name and signal, the run fails, and
/// no shared-memory file of the run remains.
#[test]
fn killed_child_is_reported_and_the_run_fails_cleanly() {
    let d = out_dir("kill");
    let mut child = navbox_spawn(
        &d,
        &[
            "--scenario",
            "static",
            "--mode",
            "realtime",
            "--duration-s",
            "60",
        ],
    );
    let pid = child.id();
    let nav =
        wait_for_child(pid, "nav-computer", Duration::from_secs(20)).expect("nav-computer started");
    std::thread::sleep(Duration::from_millis(1500));
    send_signal(nav, libc::SIGKILL);
    let status = child.wait().unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(!status.success(), "run must fail");
    assert!(
        err.contains("nav-computer") && err.contains("signal 9"),
        "stderr: {err}"
    );
    assert!(
        ipc_leftovers(pid).is_empty(),
        "leftovers: {:?}",
        ipc_leftovers(pid)
    );
}

/// SIGINT stops the run: children stopped, no shared-memory file remains.
#[test]
fn sigint_stops_the_run_and_leaves_no_shared_memory() {
    let d = out_dir("sigint");
    let mut child = navbox_spawn(
        &d,
        &[
            "--scenario",
            "static",
            "--mode",
            "realtime",
            "--duration-s",
            "60",
        ],
    );
    let pid = child.id();
    wait_for_child(pid, "imu-frontend", Duration::from_secs(20)).expect("imu-frontend started");
    std::thread::sleep(Duration::from_millis(1500));
    send_signal(pid, libc::SIGINT);
    let status = child.wait().unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(!status.success());
    assert!(err.contains("interrupted"), "stderr: {err}");
    assert!(children_named(pid, "nav-computer").is_empty());
    assert!(
        ipc_leftovers(pid).is_empty(),
        "leftovers: {:?}",
        ipc_leftovers(pid)
    );
}

/// A scenario with an unknown key is refused, naming the key; so is a bad value.
#[test]
fn bad_scenario_is_refused_naming_the_key() {
    let d = out_dir("bad-scenario");
    let input = input_dir("bad-scenario");
    let file = input.join("bad.toml");
    std::fs::write(&file, "name = \"bad\"\nduration_s = 10.0\n[trajectory]\nkind = \"static\"\n[imu]\ngrade = \"tactical\"\nnoise_scale = 2.0\n").unwrap();
    assert_run_refused(
        &d,
        &["--scenario", file.to_str().unwrap()],
        &["imu.noise_scale", "unknown field"],
    );
    assert!(!d.join("summary.json").exists());
    assert_run_refused(
        &d,
        &["--scenario", "static", "--set", "imu.grade=platinum"],
        &["imu.grade"],
    );
}

/// An IMU replay file with a non-numeric field is refused, naming line and column.
#[test]
fn replay_file_with_a_non_numeric_field_is_refused() {
    let d = out_dir("bad-replay");
    let input = input_dir("bad-replay");
    let csv = input.join("imu.csv");
    std::fs::write(
        &csv,
        "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2\n\
0.000,0,0,0,0,0,-9.81\n0.001,0,abc,0,0,0,-9.81\n",
    )
    .unwrap();
    let set = format!("replay.imu_csv=\"{}\"", csv.display());
    assert_run_refused(
        &d,
        &["--scenario", "static", "--duration-s", "1", "--set", &set],
        &["imu.csv:3", "gyro_y_radps"],
    );
}

/// Replay of a valid file runs end to end and rejects (and counts) bad rows.
#[test]
fn replay_runs_end_to_end_and_counts_rejected_rows() {
    let d = out_dir("replay");
    let input = input_dir("replay");
    let csv = input.join("imu.csv");
    // At rest, level, heading north at 55.75N (the static trajectory's start): the file
    // holds 2 s of rate samples with one NaN row and one duplicate time.
    let mut text = String::from(
        "# static, FRD\nt_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2\n",
    );
    for k in 0..=2000 {
        let t = k as f64 * 1e-3;
        text.push_str(&format!("{t:.3},4.1e-5,0,-6.0e-5,0,0,-9.815\n"));
        if k == 500 {
            text.push_str(&format!("{t:.3},4.1e-5,0,-6.0e-5,0,0,-9.815\n"));
        }
        if k == 700 {
            text.push_str("0.7005,NaN,0,0,0,0,-9.815\n");
        }
    }
    std::fs::write(&csv, text).unwrap();
    let s = navbox_run_ok(
        &d,
        &[
            "--scenario",
            "static",
            "--duration-s",
            "2",
            "--set",
            &format!("replay.imu_csv=\"{}\"", csv.display()),
        ],
    );
    assert_eq!(get(&s, "/messages/imu/published"), 2000);
    assert_eq!(get(&s, "/messages/imu/received"), 2000);
    let rej = get(&s, "/rejected");
    assert_eq!(get(&s, "/rejected/replay.non_finite"), 1, "{rej}");
    assert_eq!(get(&s, "/rejected/replay.duplicate_time"), 1, "{rej}");
}

/// `navbox scenarios` lists the built-ins.
#[test]
fn scenarios_are_listed() {
    let o = std::process::Command::new(bin("navbox"))
        .arg("scenarios")
        .output()
        .unwrap();
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for name in ["default", "static", "paper-hd", "aircraft"] {
        assert!(text.contains(name), "{text}");
    }
}

/// One system however it runs: with the receiver's loops aided by the nav computer (so the
/// aiding changes the PVTs, hence the nav solution), three processes over iceoryx2, one
/// process (`--in-process`) and a Monte Carlo run of the same seed give the same
/// nav-solution digest, and the receiver took in the same aiding stream.
#[test]
fn three_processes_one_process_and_monte_carlo_run_the_same_aided_system() {
    use navbox_runtime::record::{read_recording, recording_path, stream_digest};
    let d = out_dir("one-system");
    let base = [
        "--scenario",
        "default",
        "--duration-s",
        "20",
        "--seed",
        "11",
        // The aiding is valid after 5 s integrated (the default waits 30 s for the EKF).
        "--set",
        "nav.integration.aiding_settle_s=5.0",
    ];
    let ipc = d.join("ipc");
    let one = d.join("one");
    let s_ipc = navbox_run_ok(&ipc, &base);
    let mut in_proc: Vec<&str> = base.to_vec();
    in_proc.push("--in-process");
    let s_one = navbox_run_ok(&one, &in_proc);
    assert_eq!(get(&s_ipc, "/processes_run"), "three-processes");
    assert_eq!(get(&s_one, "/processes_run"), "in-process");
    // The aiding reached the receiver's loops: most epochs ran aided.
    let aided = f64_at(&s_ipc, "/receiver/aided_epochs");
    assert!(aided > 100.0, "{aided} aided epochs of 201");
    assert_eq!(get(&s_ipc, "/digest"), get(&s_one, "/digest"));
    let aiding = |dir: &std::path::Path| {
        let mut v: Vec<navbox_protocol::Aiding> =
            read_recording(&recording_path(&dir.join("rec"), "aiding_delivered")).unwrap();
        // The IMU sample's publish time (for the latency chain) is machine time, like the
        // header's publish time the digest leaves out.
        v.iter_mut().for_each(|a| a.imu_t_pub_mono_ns = 0);
        (v.len(), stream_digest(&v))
    };
    let (n_ipc, a_ipc) = aiding(&ipc);
    assert!(n_ipc > 1900, "{n_ipc} aiding messages delivered");
    assert_eq!(
        (n_ipc, a_ipc),
        aiding(&one),
        "delivered aiding streams differ"
    );

    // Unaided (the default 30 s settling is longer than the run), the same seed gives
    // another solution: the aiding does change the outputs.
    let plain = navbox_run_ok(&d.join("plain"), &base[..6]);
    assert_ne!(get(&plain, "/digest"), get(&s_ipc, "/digest"));
    assert_eq!(get(&plain, "/receiver/aided_epochs"), 0);

    let mc_out = d.join("mc");
    let o = std::process::Command::new(bin("navbox"))
        .args([
            "mc",
            "--scenario",
            "default",
            "--duration-s",
            "20",
            "--seed",
            "10",
            "--runs",
            "3",
            "--set",
            "nav.integration.aiding_settle_s=5.0",
            "--out",
        ])
        .arg(&mc_out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    let mc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(mc_out.join("mc.json")).unwrap()).unwrap();
    let runs = get(&mc, "/runs").as_array().unwrap();
    assert_eq!(runs.len(), 3);
    let run11 = runs
        .iter()
        .find(|r| r["seed"] == 11)
        .expect("seed 11 in the Monte Carlo");
    assert_eq!(
        run11["digest"],
        *get(&s_ipc, "/digest"),
        "Monte Carlo and three-process digests differ"
    );
    assert_ne!(runs[0]["digest"], runs[1]["digest"]);
    // Distributions at the summary's paths.
    let p95 = f64_at(&mc, "/errors/all/pos_m/final/p95");
    let max = f64_at(&mc, "/errors/all/pos_m/final/max");
    assert!(p95 > 0.0 && p95 <= max);
}

/// The RMS figure of `navbox pvt`'s stdout ("3D RMS 1.16 m").
fn pvt_rms(stdout: &str) -> f64 {
    stdout
        .split("3D RMS ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no RMS in: {stdout}"))
}

/// The surveyed position of station 3040 (`APPROX POSITION XYZ` of `30400920.05o`).
const STATION_3040_ECEF_M: [f64; 3] = [-3978242.4348, 3382841.1715, 3649902.7667];

/// `navbox pvt` on the shipped real observation file lands within 3 m (3-D RMS) of the
/// surveyed station position in the file header, and at least 20 % closer to it than
/// rnx2rtkp's single-frequency solution with comparable settings (issue 10).
#[test]
fn pvt_on_real_rinex_is_within_3_m_of_the_station() {
    let d = out_dir("pvt");
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../gnss-receiver/data/rinex");
    let o = std::process::Command::new(bin("navbox"))
        .arg("pvt")
        .arg("--obs")
        .arg(data.join("30400920.05o"))
        .arg("--nav")
        .arg(data.join("30400920.05n"))
        .arg("--out")
        .arg(&d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    let rms = pvt_rms(&text);
    assert!(rms < 3.0, "3-D RMS {rms} m");
    // It says what it used: the dual-frequency carrier smooths the C/A code.
    assert!(text.contains("divergence-free"), "{text}");
    assert!(o.stderr.is_empty(), "{}", stderr_of(&o));
    let csv = std::fs::read_to_string(d.join("pvt.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    for col in ["x_ecef_m", "y_ecef_m", "z_ecef_m", "pdop", "sats_used"] {
        assert!(header.contains(col), "{header}");
    }
    assert_eq!(csv.lines().count(), 121);

    // Beside RTKLIB's single-point solution on the same files with comparable settings
    // (L1, broadcast ionosphere, Saastamoinen, 10 deg mask): within 1 m RMS epoch by epoch,
    // and at least 20 % closer to the station.
    let Some(theirs) = rnx2rtkp_spp(&data.join("30400920.05o"), &data.join("30400920.05n"), &d)
    else {
        return;
    };
    let ours: Vec<(i64, [f64; 3])> = csv
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let v = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok());
            Some(((v(1)? * 10.0).round() as i64, [v(3)?, v(4)?, v(5)?]))
        })
        .collect();
    let mut d2 = Vec::new();
    for (t, a) in &ours {
        if let Some((_, b)) = theirs.iter().find(|(u, _)| u == t) {
            d2.push((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2));
        }
    }
    assert!(d2.len() >= 110, "{} common epochs", d2.len());
    let rms = (d2.iter().sum::<f64>() / d2.len() as f64).sqrt();
    eprintln!(
        "navbox pvt vs rnx2rtkp: 3-D RMS difference {rms:.3} m over {} epochs",
        d2.len()
    );
    assert!(rms < 1.0, "navbox pvt vs rnx2rtkp: {rms} m RMS");
    let truth = STATION_3040_ECEF_M;
    let theirs_rms = (theirs
        .iter()
        .map(|(_, p)| (0..3).map(|i| (p[i] - truth[i]).powi(2)).sum::<f64>())
        .sum::<f64>()
        / theirs.len() as f64)
        .sqrt();
    let ours_rms = pvt_rms(&text);
    eprintln!(
        "3-D RMS against the station: navbox pvt {ours_rms:.2} m, rnx2rtkp {theirs_rms:.2} m"
    );
    assert!(
        ours_rms <= 0.8 * theirs_rms,
        "navbox pvt {ours_rms} m is not 20 % closer than rnx2rtkp {theirs_rms} m"
    );
}

/// A copy of the navigation file without its `ION ALPHA` / `ION BETA` lines: `navbox pvt`
/// warns on stderr, naming the file, falls back to RTKLIB's default Klobuchar coefficients
/// and stays within 0.5 m RMS of the unmodified result.
#[test]
fn pvt_without_ionosphere_lines_warns_and_stays_close() {
    let d = out_dir("pvt-noion");
    let input = input_dir("pvt-noion");
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../gnss-receiver/data/rinex");
    let nav = std::fs::read_to_string(data.join("30400920.05n")).unwrap();
    let stripped: String = nav
        .lines()
        .filter(|l| !l.contains("ION ALPHA") && !l.contains("ION BETA"))
        .map(|l| format!("{l}\n"))
        .collect();
    let nav_copy = input.join("noion.05n");
    std::fs::write(&nav_copy, stripped).unwrap();
    let run = |nav: &std::path::Path, out: &std::path::Path| {
        let o = std::process::Command::new(bin("navbox"))
            .arg("pvt")
            .arg("--obs")
            .arg(data.join("30400920.05o"))
            .arg("--nav")
            .arg(nav)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr_of(&o));
        o
    };
    let full = run(&data.join("30400920.05n"), &d.join("full"));
    let copy = run(&nav_copy, &d.join("copy"));
    let err = stderr_of(&copy);
    assert!(
        err.contains("warning") && err.contains("noion.05n") && err.contains("ION ALPHA"),
        "{err}"
    );
    assert!(err.contains("default Klobuchar"), "{err}");
    let (a, b) = (
        pvt_rms(&String::from_utf8_lossy(&full.stdout)),
        pvt_rms(&String::from_utf8_lossy(&copy.stdout)),
    );
    eprintln!("navbox pvt 3-D RMS: with ION lines {a:.2} m, without {b:.2} m");
    assert!((a - b).abs() <= 0.5, "{a} vs {b}");
}

/// The integrated system on three processes: paper-table2 (300 s integrated, 600 s outage)
/// converges, fuses every PVT at its time of validity and bridges the outage.
#[test]
fn paper_table2_on_three_processes() {
    let d = out_dir("paper-table2");
    let s = navbox_run_ok(&d, &["--scenario", "paper-table2"]);
    assert_eq!(get(&s, "/messages/imu/received"), 900_000);
    assert!(f64_at(&s, "/errors/integrated/vel_mps/p95") < 0.01);
    assert!(f64_at(&s, "/errors/outage/pos_m/final") < 60.0);
    assert!(f64_at(&s, "/convergence_s") <= 300.0);
    assert_eq!(f64_at(&s, "/nav/integration/fused_late"), 0.0);
    assert!(f64_at(&s, "/nav/integration/fused_at_validity") > 2990.0);
    assert_eq!(f64_at(&s, "/nav/gnss_no_fix"), 6000.0);
    assert_eq!(
        get(&s, "/messages/gnss_pvt/rejected"),
        0,
        "no-fix epochs are not rejections"
    );
    assert!(
        f64_at(&s, "/sensor_errors/gyro_bias_radps/final")
            < f64_at(&s, "/sensor_errors/gyro_bias_radps/initial")
    );
}

/// Recorded GNSS PVTs (a CSV file, no receiver model) drive the EKF end to end.
#[test]
fn gnss_pvt_replay_file_drives_the_filter() {
    let d = out_dir("gnss-replay");
    let input = input_dir("gnss-replay");
    let csv = input.join("pvt.csv");
    let mut text = String::from(
        "# static receiver, geodetic\nt_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps\n",
    );
    for k in 0..=200 {
        text.push_str(&format!(
            "{:.1},55.75,37.62,200.0,0,0,0,0.3,0.01\n",
            k as f64 * 0.1
        ));
    }
    std::fs::write(&csv, text).unwrap();
    let s = navbox_run_ok(
        &d,
        &[
            "--scenario",
            "static",
            "--duration-s",
            "20",
            "--set",
            "nav.filter=\"ekf\"",
            "--set",
            "gnss.mode=\"replay\"",
            "--set",
            &format!("replay.gnss_csv=\"{}\"", csv.display()),
            // The replay's errors are against a reference: the receiver's own (static) point.
            "--set",
            &format!("replay.reference_file=\"{}\"", csv.display()),
        ],
    );
    assert_eq!(get(&s, "/truth/source").as_str(), Some("reference"), "{s}");
    assert_eq!(get(&s, "/messages/gnss_pvt/published"), 201);
    assert_eq!(get(&s, "/messages/gnss_pvt/received"), 201);
    assert!(f64_at(&s, "/nav/integration/vel_updates") > 190.0);
    assert!(f64_at(&s, "/errors/all/pos_m/max") < 1.0, "{s}");

    // A malformed PVT file is refused before anything starts, naming line and column.
    std::fs::write(&csv, "t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps\n0.0,55.75,east,200,0,0,0,1,1\n").unwrap();
    let set = format!("replay.gnss_csv=\"{}\"", csv.display());
    assert_run_refused(
        &d,
        &[
            "--scenario",
            "static",
            "--set",
            "gnss.mode=\"replay\"",
            "--set",
            &set,
        ],
        &["pvt.csv:2", "lon_deg"],
    );
}

/// Both observation-level receivers, in the three-process run, write RINEX observations,
/// the navigation file they used and NMEA; RTKLIB's `rnx2rtkp` solves the RINEX pair
/// within a few metres of the truth: the measurement-level model (`spp`) and the loops
/// (`tracking`, the default: pseudorange from the code NCO, phase and Doppler from the
/// carrier NCO, C/N0 from the estimator).
#[test]
fn spp_receiver_run_writes_rinex_and_nmea_that_rtklib_accepts() {
    rinex_through_rtklib("spp", "spp-rinex");
}

#[test]
fn tracking_receiver_rinex_from_the_loops_goes_through_rtklib() {
    rinex_through_rtklib("tracking", "tracking-rinex");
}

fn rinex_through_rtklib(mode: &str, dir: &str) {
    let d = out_dir(dir);
    let mode_set = format!("gnss.mode=\"{mode}\"");
    let s = navbox_run_ok(
        &d,
        &[
            "--scenario",
            "static",
            "--duration-s",
            "30",
            "--set",
            "gnss.signals.systems=[\"gps\"]",
            "--set",
            &mode_set,
        ],
    );
    assert_eq!(get(&s, "/messages/gnss_pvt/published"), 301);
    // The loops have no observables in the first interval (the t = 0 epoch): 300 of 301.
    assert!(
        f64_at(&s, "/gnss/fix_rate") >= 300.0 / 301.0,
        "{}",
        get(&s, "/gnss")
    );
    assert!(f64_at(&s, "/gnss/sats_mean") >= 5.0);
    assert!(
        f64_at(&s, "/gnss/pos_err_m/p95") < 3.0,
        "{}",
        get(&s, "/gnss")
    );
    assert_eq!(get(&s, "/gnss/raim/alarms"), 0);
    let nmea = std::fs::read_to_string(d.join("nmea.log")).unwrap();
    assert!(nmea.lines().filter(|l| l.starts_with("$GPGGA")).count() >= 300);
    let obs = std::fs::read_to_string(d.join("receiver.obs")).unwrap();
    assert!(obs.contains("RINEX VERSION / TYPE") && obs.contains("END OF HEADER"));
    assert!(d.join("receiver.nav").exists());
    assert!(
        !d.join("receiver.gnav").exists(),
        "GPS only: no GLONASS file"
    );

    let Some(sol) = rnx2rtkp_spp(&d.join("receiver.obs"), &d.join("receiver.nav"), &d) else {
        return;
    };
    let truth = get(&s, "/truth/pos_ecef_m_start")
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect::<Vec<_>>();
    let errs: Vec<f64> = sol
        .iter()
        .map(|(_, x)| {
            ((x[0] - truth[0]).powi(2) + (x[1] - truth[1]).powi(2) + (x[2] - truth[2]).powi(2))
                .sqrt()
        })
        .collect();
    assert!(errs.len() >= 250, "rnx2rtkp solved {} epochs", errs.len());
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    // The simulated errors are the receiver's code noise (0.4-0.6 m per satellite, PDOP ~2)
    // and the same broadcast iono / Saastamoinen models rnx2rtkp removes: ~1 m 3-D.
    eprintln!(
        "{mode}: rnx2rtkp 3-D RMS {rms:.2} m over {} epochs",
        errs.len()
    );
    assert!(rms < 3.0, "rnx2rtkp 3-D RMS {rms} m");
}

/// Every sentence of an NMEA text has a valid checksum; returns the number of GGA sentences.
fn check_nmea(text: &str) -> usize {
    let mut gga = 0;
    for line in text.lines() {
        let body = line
            .strip_prefix('$')
            .unwrap_or_else(|| panic!("not NMEA: {line:?}"));
        let (body, sum) = body.rsplit_once('*').expect("checksum");
        let x = body.bytes().fold(0u8, |a, b| a ^ b);
        assert_eq!(format!("{x:02X}"), sum, "checksum of {line:?}");
        gga += usize::from(body[2..].starts_with("GGA"));
    }
    gga
}

/// `nmea.log` is written in every receiver mode (here `pvt-noise`, which has no observables
/// and so no RINEX files), one GGA per epoch with valid checksums.
#[test]
fn pvt_noise_run_writes_nmea_and_no_rinex() {
    let d = out_dir("pvt-noise-nmea");
    navbox_run_ok(
        &d,
        &[
            "--scenario",
            "static",
            "--duration-s",
            "5",
            "--set",
            "gnss.mode=\"pvt-noise\"",
        ],
    );
    let nmea = std::fs::read_to_string(d.join("nmea.log")).unwrap();
    assert_eq!(check_nmea(&nmea), 51);
    assert!(!d.join("receiver.obs").exists() && !d.join("receiver.nav").exists());
}

/// `gnss.nmea_tcp_port` serves the NMEA stream while the system runs (real time here): a
/// TCP client receives the same sentences, checksums right, as `nmea.log`.
#[test]
fn receiver_serves_nmea_on_its_tcp_port() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let d = out_dir("nmea-tcp");
    let set = format!("gnss.nmea_tcp_port={port}");
    let child = navbox_spawn(
        &d,
        &[
            "--scenario",
            "static",
            "--mode",
            "realtime",
            "--duration-s",
            "4",
            "--set",
            &set,
        ],
    );
    let t0 = std::time::Instant::now();
    let mut conn = loop {
        match std::net::TcpStream::connect(("127.0.0.1", port)) {
            Ok(c) => break c,
            Err(e) if t0.elapsed() < Duration::from_secs(10) => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => panic!("no NMEA server on port {port}: {e}"),
        }
    };
    conn.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut got = String::new();
    // The server closes the connection when the receiver ends.
    let _ = conn.read_to_string(&mut got);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    let streamed = got.lines().count();
    let gga = check_nmea(&got);
    assert!(gga >= 20, "{gga} GGA sentences over TCP");
    // The default receiver flies GPS and GLONASS orbits: both navigation files are copied,
    // verbatim, beside the observations.
    let gnav = std::fs::read_to_string(d.join("receiver.gnav")).unwrap();
    assert!(gnav.lines().next().unwrap().contains("GLONASS NAV DATA"));
    let nav = std::fs::read_to_string(d.join("receiver.nav")).unwrap();
    assert!(nav.lines().next().unwrap().contains("NAV"));
    assert!(!nav.contains("GLONASS NAV DATA"));
    let log = std::fs::read_to_string(d.join("nmea.log")).unwrap();
    // What was streamed is the tail of the log, line for line.
    let log_lines: Vec<&str> = log.lines().collect();
    let tail = &log_lines[log_lines.len() - streamed..];
    assert_eq!(tail, got.lines().collect::<Vec<_>>().as_slice());
}

/// An NMEA port already taken stops the run at start with an error naming the key.
#[test]
fn busy_nmea_port_is_refused_with_the_key() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let set = format!("gnss.nmea_tcp_port={port}");
    assert_run_refused(
        &out_dir("nmea-busy"),
        &["--scenario", "static", "--duration-s", "2", "--set", &set],
        &["gnss.nmea_tcp_port", "Address already in use"],
    );
}

/// `navbox js-sweep` end to end (unaided 42 Hz, L3OC, a short coarse sweep over two seeds):
/// it writes `js-sweep.json` with a threshold where the oracle puts it (rule 50.8 dB,
/// correlator Monte Carlo ~48.6 dB; inside 44..52 dB here), a lock fraction that falls as
/// J/S rises, the table and the SVG plot beside it.
#[test]
fn js_sweep_writes_the_threshold_curve_and_plot() {
    let d = out_dir("js-sweep");
    let o = std::process::Command::new(bin("navbox"))
        .args([
            "js-sweep",
            "--aiding",
            "none",
            "--pll-bw-hz",
            "42",
            "--seeds",
            "2",
            "--js-db",
            "44,48,52",
            "--jam-s",
            "10",
            "--out",
        ])
        .arg(&d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("js-sweep.json")).unwrap()).unwrap();
    let combos = get(&j, "/combinations").as_array().unwrap();
    assert_eq!(combos.len(), 1);
    let t = f64_at(&j, "/combinations/0/declared_loss/js_db");
    assert!((44.0..52.0).contains(&t), "threshold {t} dB");
    let curve = get(&j, "/combinations/0/curve").as_array().unwrap();
    assert_eq!(curve.len(), 3);
    let lock: Vec<f64> = curve
        .iter()
        .map(|p| p["lock_fraction"].as_f64().unwrap())
        .collect();
    assert!(lock[0] > 0.95 && lock[2] < 0.5, "{lock:?}");
    assert!(lock.windows(2).all(|w| w[1] <= w[0] + 1e-9), "{lock:?}");
    for p in curve {
        assert_eq!(p["runs"], 2);
        assert!(p["window"]["channels"].as_u64().unwrap() >= 16, "{p}");
    }
    let svg = std::fs::read_to_string(d.join("js-sweep.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("threshold"));
    let md = std::fs::read_to_string(d.join("js-sweep.md")).unwrap();
    assert!(
        md.contains("navbox js-sweep --aiding none --pll-bw-hz 42"),
        "{md}"
    );
}

/// A grid over two axes is their product in one command, and an axis value the scenarios
/// do not know is refused by name before anything runs.
#[test]
fn js_sweep_runs_the_product_of_its_axes_and_names_a_bad_value() {
    let d = out_dir("js-sweep-grid");
    let o = std::process::Command::new(bin("navbox"))
        .args([
            "js-sweep",
            "--aiding",
            "none,ins",
            "--jammer-q",
            "1,2",
            "--seeds",
            "1",
            "--js-db",
            "30",
            "--jam-s",
            "5",
            "--out",
        ])
        .arg(&d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("js-sweep.json")).unwrap()).unwrap();
    let combos = get(&j, "/combinations").as_array().unwrap();
    assert_eq!(combos.len(), 4);
    let mut seen: Vec<(String, f64)> = combos
        .iter()
        .map(|c| {
            (
                c["combo"]["aiding"].as_str().unwrap().to_string(),
                c["combo"]["jammer_q"].as_f64().unwrap(),
            )
        })
        .collect();
    seen.sort_by(|a, b| a.partial_cmp(b).unwrap());
    assert_eq!(
        seen,
        [
            ("ins".to_string(), 1.0),
            ("ins".to_string(), 2.0),
            ("none".to_string(), 1.0),
            ("none".to_string(), 2.0)
        ]
    );
    for c in combos {
        // The jammer each combination ran with is the one it says.
        assert_eq!(c["curve"][0]["runs"], 1);
    }
    let o = std::process::Command::new(bin("navbox"))
        .args([
            "js-sweep",
            "--aiding",
            "ins",
            "--set",
            "gnss.tracking.pll.no_such_key=1",
            "--out",
        ])
        .arg(out_dir("js-sweep-bad").path())
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr_of(&o).contains("no_such_key"), "{}", stderr_of(&o));
}
