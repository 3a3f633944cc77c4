//! `navbox chaos`: faults injected into a real-time three-process run, one test per fault
//! family. Each asserts counts and verdicts (injected, who detected it, rejected and
//! counted exactly, recovered, nothing lost that was acknowledged), never a wall-clock
//! figure: detection and recovery times are printed by the command, not asserted.

mod support;
use std::process::Command;
use support::*;

/// At rest, the EKF integrated with the tracking receiver, the loops aided from 2 s, a
/// peer timeout of 0.5 s (so a stop of the default 0.75 s is past the peers' deadline).
const BASE: &[&str] = &[
    "--scenario",
    "static",
    "--set",
    "nav.filter=\"ekf\"",
    "--set",
    "nav.integration.aiding_settle_s=2",
    "--set",
    "gnss.tracking.aiding_max_age_s=0.05",
    "--set",
    "run.peer_timeout_s=0.5",
];

/// `navbox chaos` on `faults` for `duration_s`; must succeed. Returns chaos.json, the
/// output directory and the launcher's pid (its iceoryx2 domain's prefix).
fn chaos(test: &str, duration_s: &str, faults: &str) -> (serde_json::Value, TestDir, u32) {
    let d = out_dir(test);
    let child = Command::new(bin("navbox"))
        .arg("chaos")
        .args(BASE)
        .args(["--duration-s", duration_s, "--faults", faults, "--out"])
        .arg(&d)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn navbox chaos");
    let pid = child.id();
    let o = child.wait_with_output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "navbox chaos failed: {}\n{out}",
        stderr_of(&o)
    );
    eprintln!("{out}");
    assert!(out.contains("detect ms p50/max"), "no table: {out}");
    let text = std::fs::read_to_string(d.join("chaos.json")).expect("chaos.json");
    let r: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(get(&r, "/run_ok"), true);
    assert_eq!(get(&r, "/shm_leftover_files"), 0);
    (r, d, pid)
}

fn faults_of<'a>(r: &'a serde_json::Value, kind: &str) -> Vec<&'a serde_json::Value> {
    get(r, "/faults")
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["kind"] == kind)
        .collect()
}

fn detected_by(f: &serde_json::Value) -> String {
    f["detected_by"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect::<Vec<_>>()
        .join("; ")
}

fn report(d: &std::path::Path, p: &str) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(d.join("proc").join(format!("{p}.json"))).unwrap(),
    )
    .unwrap()
}

/// Messages the fault stage of `p` affected, per `<kind>:<topic>`.
fn injected(d: &std::path::Path, p: &str, kind: &str, topic: &str) -> u64 {
    let s: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(d.join("proc").join(format!("{p}.faults.json"))).unwrap(),
    )
    .unwrap();
    s.as_array()
        .unwrap()
        .iter()
        .filter(|x| x["fault"]["kind"] == kind && x["fault"]["topic"] == topic)
        .map(|x| x["injected"].as_u64().unwrap())
        .sum()
}

fn rejected(r: &serde_json::Value, key: &str) -> u64 {
    r["rejected"][key].as_u64().unwrap_or(0)
}

fn assert_accounting(r: &serde_json::Value, topics: &[&str], rule: &str) {
    for t in topics {
        let a = get(r, &format!("/accounting/{t}"));
        assert_eq!(a["ok"], true, "{t}: {a}");
        assert_eq!(a["rule"], rule, "{t}: {a}");
    }
}

fn assert_nav_finite(d: &std::path::Path) {
    let nav = std::fs::read_to_string(d.join("nav.csv")).unwrap();
    assert!(!nav.to_lowercase().contains("nan"), "NaN in nav.csv");
}

/// kill -9 of each process in turn: the launcher detects it (wait4), restarts it, it
/// rejoins and the navigation error is back within the bound; the killed processes'
/// shared memory is cleaned up (nothing of the run's iceoryx2 domain is left in /dev/shm);
/// what the killed processes had not consumed is counted at the restart boundary.
#[test]
fn kill_and_restart_is_detected_recovered_and_leaves_no_shared_memory() {
    let (r, _d, pid) = chaos(
        "kill",
        "14",
        "kill:nav-computer@4s,kill:imu-frontend@7s,kill:gnss-receiver@10s",
    );
    let kills = faults_of(&r, "kill");
    assert_eq!(kills.len(), 3);
    for f in &kills {
        assert_eq!(f["injected"], true, "{f}");
        assert!(
            detected_by(f).contains("launcher: wait4 (killed by signal 9"),
            "{f}"
        );
        assert_eq!(f["recovered"], true, "{f}");
        assert!(f["recovery_s"].as_f64().unwrap() >= 0.0);
    }
    let by = |target: &str| detected_by(kills.iter().find(|f| f["target"] == target).unwrap());
    assert!(by("imu-frontend").contains("nav-computer: imu publisher restart"));
    assert!(by("gnss-receiver").contains("nav-computer: gnss_pvt publisher restart"));
    for p in ["nav-computer", "imu-frontend", "gnss-receiver"] {
        assert_eq!(get(&r, &format!("/restarts/{p}")), 1, "{p}");
    }
    assert_eq!(get(&r, "/kinds/kill/injected"), 3);
    assert_eq!(get(&r, "/kinds/kill/recovered"), 3);
    // Every topic lost both ends in turn: each report covers only its process's last run,
    // so the accounting says it cannot compare (and passes nothing off as checked).
    assert_accounting(
        &r,
        &["imu", "gnss_pvt", "aiding"],
        "both-restarted-unchecked",
    );
    assert!(ipc_leftovers(pid).is_empty(), "{:?}", ipc_leftovers(pid));
}

/// SIGSTOP past the peers' deadline, then SIGCONT: the IMU front-end's silence is
/// noticed by the nav computer's peer liveness; the nav computer's by the receiver, whose
/// aiding goes stale; nobody is restarted, and all recover after SIGCONT.
#[test]
fn a_stopped_process_is_detected_by_its_peers_and_recovers_after_sigcont() {
    let (r, d, _) = chaos("stop", "12", "stop:imu-frontend@4s,stop:nav-computer@8s");
    let stops = faults_of(&r, "stop");
    assert_eq!(stops.len(), 2);
    let imu = stops
        .iter()
        .find(|f| f["target"] == "imu-frontend")
        .unwrap();
    let nav = stops
        .iter()
        .find(|f| f["target"] == "nav-computer")
        .unwrap();
    assert!(
        detected_by(imu).contains("nav-computer: peer liveness"),
        "{imu}"
    );
    assert!(
        detected_by(imu).contains("imu-frontend: itself, deadline misses"),
        "{imu}"
    );
    assert!(
        detected_by(nav).contains("gnss-receiver: aiding stale"),
        "{nav}"
    );
    for f in &stops {
        assert_eq!(f["injected"], true, "{f}");
        assert_eq!(f["recovered"], true, "{f}");
        assert_eq!(f["duration_s"], 0.75);
    }
    for p in ["nav-computer", "imu-frontend", "gnss-receiver"] {
        assert_eq!(get(&r, &format!("/restarts/{p}")), 0, "{p}");
    }
    // The silence was noticed once and its end seen.
    let n = report(&d, "nav-computer");
    let sil = n["peer_silences"].as_array().unwrap();
    assert_eq!(sil.len(), 1, "{sil:?}");
    assert_eq!(sil[0]["peer"], "imu-frontend");
    assert!(
        sil[0]["resumed_mono_ns"].as_u64().unwrap() > sil[0]["detected_mono_ns"].as_u64().unwrap()
    );
    assert_accounting(&r, &["imu", "gnss_pvt", "aiding"], "exact");
}

/// NaN payloads on each topic are refused at the consumer and counted, one for one with
/// what the fault stage injected; the navigation solution stays finite.
#[test]
fn nan_payloads_are_rejected_counted_and_never_propagated() {
    let (r, d, _) = chaos(
        "nan",
        "10",
        "nan:imu@3s+1s:0.2,nan:gnss_pvt@5s+1s,nan:aiding@7s+1s:0.5",
    );
    let nav = report(&d, "nav-computer");
    let rx = report(&d, "gnss-receiver");
    let n_imu = injected(&d, "imu-frontend", "nan", "imu");
    let n_pvt = injected(&d, "gnss-receiver", "nan", "gnss_pvt");
    let n_aid = injected(&d, "nav-computer", "nan", "aiding");
    assert!(
        n_imu > 100 && n_pvt == 10 && n_aid > 20,
        "{n_imu} {n_pvt} {n_aid}"
    );
    assert_eq!(rejected(&nav, "imu.non_finite"), n_imu);
    assert_eq!(rejected(&nav, "gnss_pvt.non_finite"), n_pvt);
    assert_eq!(rejected(&rx, "aiding.non_finite"), n_aid);
    for f in faults_of(&r, "nan") {
        assert_eq!(f["detected"], true, "{f}");
        assert_eq!(f["recovered"], true, "{f}");
    }
    assert_eq!(get(&r, "/kinds/nan/detected"), 3);
    assert_nav_finite(&d);
    assert_accounting(&r, &["imu", "gnss_pvt", "aiding"], "exact");
}

/// Duplicates, reordered messages and time going backwards are refused and counted, one
/// for one: a duplicate or an overtaken message by its sequence number, a message valid
/// before the last accepted one by its time of validity.
#[test]
fn duplicates_reorder_and_backwards_are_rejected_and_counted() {
    let (r, d, _) = chaos(
        "dup-reorder-back",
        "10",
        "dup:imu@2s+1s:0.2,reorder:gnss_pvt@4s+2s:0.5,backwards:imu@6s+1s:0.1,dup:aiding@7s+1s:0.3",
    );
    let nav = report(&d, "nav-computer");
    let rx = report(&d, "gnss-receiver");
    let dup = injected(&d, "imu-frontend", "dup", "imu");
    let reo = injected(&d, "gnss-receiver", "reorder", "gnss_pvt");
    let back = injected(&d, "imu-frontend", "backwards", "imu");
    let dup_aid = injected(&d, "nav-computer", "dup", "aiding");
    assert!(dup > 0 && reo > 0 && back > 0 && dup_aid > 0);
    assert_eq!(rejected(&nav, "imu.duplicate_seq"), dup);
    assert_eq!(rejected(&nav, "gnss_pvt.duplicate_seq"), reo);
    assert_eq!(rejected(&nav, "imu.not_monotonic"), back);
    assert_eq!(rejected(&rx, "aiding.duplicate_seq"), dup_aid);
    for kind in ["dup", "reorder", "backwards"] {
        for f in faults_of(&r, kind) {
            assert_eq!(f["detected"], true, "{f}");
            assert_eq!(f["recovered"], true, "{f}");
        }
    }
    assert_nav_finite(&d);
    assert_accounting(&r, &["imu", "gnss_pvt", "aiding"], "exact");
}

/// Dropped messages are counted as sequence gaps, one for one; a burst larger than the
/// consumer's queue (the publisher held 1.5 s of IMU, 1500 samples, for a 1024-sample
/// queue) loses what overflows, counted as gaps too (how much depends on whether the
/// consumer wakes mid-burst); a delay is counted late. Every message is still accounted
/// for, exactly.
#[test]
fn drops_and_a_filled_queue_are_counted_as_gaps() {
    let (r, d, _) = chaos(
        "drop-fill",
        "10",
        "drop:gnss_pvt@2s+2s:0.3,fill:imu@5s+1.5s,delay:aiding@8s+1s:30",
    );
    let nav = report(&d, "nav-computer");
    let dropped = injected(&d, "gnss-receiver", "drop", "gnss_pvt");
    assert!(dropped > 0);
    assert_eq!(nav["topics"]["gnss_pvt"]["seq_gaps"], dropped);
    let filled = injected(&d, "imu-frontend", "fill", "imu");
    assert_eq!(filled, 1500);
    // How much of the burst overflows depends on whether the consumer wakes while it is
    // being sent; the verdict follows the count.
    let gaps = nav["topics"]["imu"]["seq_gaps"].as_u64().unwrap();
    // Never more than the burst (messages published around it can be overwritten too, so
    // the queue size is no exact bound).
    assert!(gaps <= filled, "{gaps} of a burst of {filled}");
    let fill = faults_of(&r, "fill");
    assert_eq!(fill[0]["detected"], gaps > 0, "{}", fill[0]);
    assert_eq!(fill[0]["recovered"], true, "{}", fill[0]);
    for kind in ["drop", "delay"] {
        let f = faults_of(&r, kind);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0]["detected"], true, "{}", f[0]);
        assert_eq!(f[0]["recovered"], true, "{}", f[0]);
    }
    assert_nav_finite(&d);
    assert_accounting(&r, &["imu", "gnss_pvt", "aiding"], "exact");
}

/// A bad `--faults` value is refused before anything runs, naming the token.
#[test]
fn a_bad_fault_spec_names_the_token() {
    let d = out_dir("bad-spec");
    let o = Command::new(bin("navbox"))
        .args(["chaos", "--faults", "kill:nav@2s,explode:imu@1s", "--out"])
        .arg(&d)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = stderr_of(&o);
    assert!(
        e.contains("\"explode:imu@1s\"") && e.contains("unknown fault kind"),
        "{e}"
    );
    assert!(!d.join("chaos.json").exists());
}
