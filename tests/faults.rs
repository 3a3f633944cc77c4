//! Faults a new user (or an operator) runs into, each of which once ended in a hang, a
//! panic, a misleading timeout or a success over wrong output. Each ends in a clear error
//! naming its cause, or in correct behaviour.

mod support;
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use support::*;

/// Rate samples at rest (level, heading north at 55.75 N, the `static` start) at `times_s`.
fn rest_imu_csv(times_s: impl Iterator<Item = f64>) -> String {
    let mut text = String::from(
        "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2\n",
    );
    for t in times_s {
        text.push_str(&format!("{t:.4},4.1e-5,0,-6.0e-5,0,0,-9.815\n"));
    }
    text
}

fn replay_set(path: &std::path::Path) -> String {
    format!("replay.imu_csv=\"{}\"", path.display())
}

/// Scenario values that once deadlocked or panicked a process are refused at load, naming
/// the key and the range.
#[test]
fn absurd_settings_are_refused_naming_the_key() {
    let d = out_dir("absurd");
    assert_run_refused(
        &d,
        &["--scenario", "static", "--duration-s", "0.0004"],
        &["duration_s", "shorter than one IMU period"],
    );
    assert_run_refused(
        &d,
        &["--scenario", "static", "--set", "imu.rate_hz=1e9"],
        &["imu.rate_hz", "[1, 10000]"],
    );
    assert_run_refused(
        &d,
        &["--scenario", "static", "--set", "run.peer_timeout_s=1e30"],
        &["run.peer_timeout_s", "[0.1, 3600]"],
    );
    // A scenario's name becomes a directory: nothing may escape the output root.
    let inp = input_dir("absurd");
    let file = inp.join("escape.toml");
    std::fs::write(
        &file,
        "name = \"../x\"\nduration_s = 1.0\n[trajectory]\nkind = \"static\"\n",
    )
    .unwrap();
    assert_run_refused(
        &d,
        &["--scenario", file.to_str().unwrap()],
        &["name", "[A-Za-z0-9._-]"],
    );
}

/// An override of one key of a table the built-in scenario leaves at its defaults merges
/// into those defaults.
#[test]
fn an_override_merges_into_the_defaults() {
    let d = out_dir("merge");
    let s = navbox_run_ok(
        &d,
        &[
            "--scenario",
            "static",
            "--duration-s",
            "1",
            "--set",
            "start.gps_tow_s=259300",
            "--set",
            "gnss.mode=\"pvt-noise\"",
        ],
    );
    assert_eq!(get(&s, "/messages/gnss_pvt/published"), 11);
}

/// Replay files that used to deadlock the lockstep run: header only (refused), a stream
/// that starts at 100 s, and a 150 ms hole in the stream (bridged).
#[test]
fn replay_streams_with_late_starts_and_holes_do_not_deadlock() {
    let inp = input_dir("replay-gaps");
    let empty = inp.join("empty.csv");
    std::fs::write(&empty, rest_imu_csv(std::iter::empty())).unwrap();
    assert_run_refused(
        &out_dir("replay-empty"),
        &[
            "--scenario",
            "static",
            "--duration-s",
            "1",
            "--set",
            &replay_set(&empty),
        ],
        &["replay.imu_csv", "holds no IMU sample"],
    );

    let late = inp.join("late.csv");
    std::fs::write(
        &late,
        rest_imu_csv((100_000..=101_000).map(|k| k as f64 * 1e-3)),
    )
    .unwrap();
    let t0 = Instant::now();
    let s = navbox_run_ok(
        &out_dir("replay-late"),
        &[
            "--scenario",
            "static",
            "--duration-s",
            "101",
            "--set",
            "gnss.mode=\"pvt-noise\"",
            "--set",
            &replay_set(&late),
        ],
    );
    assert_eq!(get(&s, "/messages/imu/received"), 1000);
    assert!((f64_at(&s, "/completed_s") - 101.0).abs() < 1e-6);
    eprintln!(
        "stream starting at 100 s: {:.1} s wall",
        t0.elapsed().as_secs_f64()
    );

    let holey = inp.join("holey.csv");
    std::fs::write(
        &holey,
        rest_imu_csv(
            (0..=3000)
                .filter(|k| !(1500..1650).contains(k))
                .map(|k| k as f64 * 1e-3),
        ),
    )
    .unwrap();
    let s = navbox_run_ok(
        &out_dir("replay-hole"),
        &[
            "--scenario",
            "static",
            "--duration-s",
            "3",
            "--set",
            "gnss.mode=\"pvt-noise\"",
            "--set",
            &replay_set(&holey),
        ],
    );
    // The sample after the hole spans it (its increment covers the whole 151 ms).
    assert_eq!(get(&s, "/rejected/replay.gaps"), 1);
    assert_eq!(get(&s, "/messages/imu/received"), 2850);
    assert!((f64_at(&s, "/completed_s") - 3.0).abs() < 1e-6);
}

/// A finite but absurd IMU value (1e300 rad/s) is refused as implausible and counted; the
/// solution stays finite and the run says so.
#[test]
fn an_absurd_imu_value_is_refused_not_propagated() {
    let inp = input_dir("absurd-imu");
    let csv = inp.join("imu.csv");
    let mut text = rest_imu_csv((0..=2000).map(|k| k as f64 * 1e-3));
    text = text.replacen("1.0000,4.1e-5,", "1.0000,1e300,", 1);
    std::fs::write(&csv, text).unwrap();
    // The errors of a replay are against a reference: the static point the rows were made at.
    let reference = inp.join("reference.csv");
    let mut r = String::from(
        "t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps\n",
    );
    for k in 0..=20 {
        r.push_str(&format!(
            "{:.1},55.75,37.62,200.0,0,0,0,0.01,0.001\n",
            k as f64 * 0.1
        ));
    }
    std::fs::write(&reference, r).unwrap();
    let d = out_dir("absurd-imu");
    let s = navbox_run_ok(
        &d,
        &[
            "--scenario",
            "static",
            "--duration-s",
            "2",
            "--set",
            "gnss.mode=\"pvt-noise\"",
            "--set",
            &replay_set(&csv),
            "--set",
            &format!("replay.reference_file=\"{}\"", reference.display()),
        ],
    );
    // The row's rate enters the two increments around it (trapezoid, eq. 7): both refused.
    assert_eq!(get(&s, "/rejected/imu.implausible"), 2);
    assert_eq!(get(&s, "/nav/imu_accepted"), 1998);
    assert!(f64_at(&s, "/errors/free_inertial/pos_m/max") < 1.0);
    let nav = std::fs::read_to_string(d.join("nav.csv")).unwrap();
    assert!(!nav.to_lowercase().contains("nan"), "NaN in nav.csv");
}

/// Input paths that are not regular files are refused by name and never block (a FIFO
/// would block a reader forever).
#[test]
fn inputs_that_are_not_regular_files_are_refused() {
    let inp = input_dir("not-files");
    let d = out_dir("not-files");
    assert_run_refused(
        &d,
        &["--scenario", inp.to_str().unwrap()],
        &["is a directory"],
    );
    let fifo = inp.join("imu.fifo");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo with a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let t0 = Instant::now();
    assert_run_refused(
        &d,
        &["--scenario", "static", "--set", &replay_set(&fifo)],
        &["replay.imu_csv", "a FIFO"],
    );
    assert!(t0.elapsed() < Duration::from_secs(20));
    assert_run_refused(
        &d,
        &[
            "--scenario",
            "static",
            "--set",
            "replay.imu_csv=\"/dev/zero\"",
        ],
        &["a device"],
    );
}

/// `navbox export` of a missing directory fails and creates nothing; `navbox pvt --out` on
/// an existing file names the path.
#[test]
fn export_and_pvt_name_bad_paths() {
    let d = out_dir("bad-paths");
    let missing = d.join("no-such-run");
    let o = Command::new(bin("navbox"))
        .args(["export", "--in"])
        .arg(&missing)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr_of(&o).contains("no-such-run"), "{}", stderr_of(&o));
    assert!(!missing.exists(), "export created the missing directory");

    let file = d.join("a-file");
    std::fs::write(&file, "x").unwrap();
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../gnss-receiver/data/rinex");
    let o = Command::new(bin("navbox"))
        .arg("pvt")
        .arg("--obs")
        .arg(data.join("30400920.05o"))
        .arg("--nav")
        .arg(data.join("30400920.05n"))
        .arg("--out")
        .arg(&file)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = stderr_of(&o);
    assert!(err.contains(&file.display().to_string()), "{err}");
    assert_eq!(
        err.matches("File exists").count(),
        1,
        "cause printed once: {err}"
    );
}

/// Two runs on one output directory at once: the second is refused while the first runs
/// (and the first's output is whole).
#[test]
fn a_second_run_on_the_same_output_directory_is_refused() {
    let d = out_dir("same-out");
    let mut first = navbox_spawn(
        &d,
        &[
            "--scenario",
            "static",
            "--mode",
            "realtime",
            "--duration-s",
            "4",
        ],
    );
    wait_for_child(first.id(), "nav-computer", Duration::from_secs(20)).expect("first started");
    assert_run_refused(
        &d,
        &["--scenario", "static", "--duration-s", "1"],
        &["another navbox run is using"],
    );
    assert!(first.wait().unwrap().success());
    let s = summary(&d);
    assert_eq!(get(&s, "/messages/imu/received"), 4000);
}

/// A real-time run survives a process being stopped and continued (Ctrl-Z / `fg`, a
/// debugger, a loaded machine): the stall shows as deadline misses, not as a crash.
#[test]
fn a_stopped_and_continued_process_is_a_stall_not_a_crash() {
    let d = out_dir("sigstop");
    let child = navbox_spawn(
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
    let pid = child.id();
    let imu = wait_for_child(pid, "imu-frontend", Duration::from_secs(20)).expect("started");
    std::thread::sleep(Duration::from_millis(1500));
    send_signal(imu, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(600));
    send_signal(imu, libc::SIGCONT);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    let s = summary(&d);
    assert!(
        f64_at(&s, "/deadline_misses/imu-frontend") >= 100.0,
        "{}",
        get(&s, "/deadline_misses")
    );
    assert_eq!(get(&s, "/messages/imu/published"), 5000);
}

/// `kill -9` of the launcher: its children die with it (no orphan keeps running), and the
/// next run removes the shared memory the dead run left.
#[test]
fn children_die_with_a_killed_launcher_and_its_shared_memory_is_cleaned_next_time() {
    let d = out_dir("kill-launcher");
    let mut launcher = navbox_spawn(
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
    let pid = launcher.id();
    let kids: Vec<u32> = ["imu-frontend", "gnss-receiver", "nav-computer"]
        .iter()
        .map(|n| wait_for_child(pid, n, Duration::from_secs(20)).expect("child started"))
        .collect();
    std::thread::sleep(Duration::from_millis(1000));
    send_signal(pid, libc::SIGKILL);
    let _ = launcher.wait();
    let end = Instant::now() + Duration::from_secs(10);
    while kids.iter().any(|k| process_alive(*k)) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        !kids.iter().any(|k| process_alive(*k)),
        "orphaned children still run"
    );
    // Whatever the killed run left, the next run removes.
    navbox_run_ok(
        &out_dir("kill-launcher-next"),
        &["--scenario", "static", "--duration-s", "1"],
    );
    assert!(ipc_leftovers(pid).is_empty(), "{:?}", ipc_leftovers(pid));
}

/// A closed standard output (`navbox ... | head`) ends the printing, not the run, and
/// never panics.
#[test]
fn a_closed_stdout_is_not_a_panic() {
    for args in [
        vec!["scenarios"],
        vec!["run", "--scenario", "static", "--duration-s", "1"],
    ] {
        let d = out_dir("closed-stdout");
        let mut child = Command::new(bin("navbox"))
            .args(&args)
            .args(if args[0] == "run" {
                vec!["--out".to_string(), d.display().to_string()]
            } else {
                vec![]
            })
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let mut err = String::new();
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        let st = child.wait().unwrap();
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(st.success(), "{args:?}: {st:?} {err}");
    }
}

/// Logs are plain text (no terminal colour codes).
#[test]
fn logs_carry_no_colour_codes() {
    let d = out_dir("logs");
    navbox_run_ok(&d, &["--scenario", "static", "--duration-s", "1"]);
    for p in ["imu-frontend", "gnss-receiver", "nav-computer"] {
        let log = std::fs::read_to_string(d.join("logs").join(format!("{p}.log"))).unwrap();
        assert!(!log.contains('\u{1b}'), "{p}.log has escape codes");
        assert!(log.contains(&format!("{p} finished")), "{p}.log: {log}");
    }
}

/// A full disk: the child that cannot write says why through its pipe, and the launcher
/// reports "No space left on device" with the file, not an empty log tail.
#[test]
fn a_full_disk_is_reported_with_its_cause() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: mounting a small tmpfs needs root");
        return;
    }
    let d = out_dir("disk-full");
    // A private mount namespace: the 256 KiB file system exists for this run only.
    let script = format!(
        "mount -t tmpfs -o size=256k tmpfs {dir} && exec {navbox} run --scenario static --duration-s 60 --set 'gnss.mode=\"pvt-noise\"' --out {dir}/run",
        dir = d.display(),
        navbox = bin("navbox").display()
    );
    let o = Command::new("unshare")
        .args(["-m", "--propagation", "private", "sh", "-c", &script])
        .output()
        .unwrap();
    let err = stderr_of(&o);
    assert!(!o.status.success(), "a run on a full disk succeeded: {err}");
    assert!(err.contains("No space left on device"), "{err}");
    assert!(
        err.contains(".nbrec") || err.contains(".log") || err.contains(".json"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

fn process_alive(pid: u32) -> bool {
    // A zombie (exited, not yet reaped by its new parent) counts as gone.
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !stat
            .rsplit(')')
            .next()
            .is_some_and(|rest| rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

/// A file-descriptor limit too low for iceoryx2 is named as the cause (iceoryx2 itself says
/// only "internal failure"); a low soft limit under a higher hard one is raised and runs.
#[test]
fn a_low_file_descriptor_limit_is_named_or_raised() {
    let d = out_dir("nofile");
    let o = Command::new("prlimit")
        .arg("--nofile=32")
        .arg(bin("navbox"))
        .args(["run", "--scenario", "static", "--duration-s", "1", "--out"])
        .arg(&d)
        .output()
        .expect("prlimit (util-linux)");
    assert!(!o.status.success());
    assert!(
        stderr_of(&o).contains("file-descriptor limit"),
        "{}",
        stderr_of(&o)
    );
    let o = Command::new("prlimit")
        .arg("--nofile=32:4096")
        .arg(bin("navbox"))
        .args(["run", "--scenario", "static", "--duration-s", "1", "--out"])
        .arg(&d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
}

/// The scenario of the restart tests: at rest, the EKF integrated with the tracking
/// receiver, aiding valid 2 s after the filter starts (instead of 30 s), so the loops are
/// aided within the run and the fall-back to unaided tracking can be seen.
const RESTART_SCENARIO: &[&str] = &[
    "--scenario",
    "static",
    "--mode",
    "realtime",
    "--duration-s",
    "16",
    "--restart",
    "on-failure",
    "--set",
    "nav.filter=\"ekf\"",
    "--set",
    "nav.integration.aiding_settle_s=2",
    "--set",
    "gnss.tracking.aiding_max_age_s=0.05",
    "--set",
    "gnss.tracking.pll.unaided_bw_hz=42",
];
const AIDING_MAX_AGE_NS: u64 = 50_000_000;
const UNAIDED_PLL_BW_HZ: f64 = 42.0;

/// A real-time three-process run in which `victim` is killed with SIGKILL once the loops
/// run aided; the launcher (`--restart on-failure`) starts it again and it rejoins. Waits
/// for the restarted process, then for the end of the run, which must succeed. Returns the
/// summary and the output directory.
fn run_with_a_restart(test: &str, victim: &str) -> (serde_json::Value, TestDir) {
    let d = out_dir(test);
    let mut launcher = navbox_spawn(&d, RESTART_SCENARIO);
    let pid = launcher.id();
    let first = wait_for_child(pid, victim, Duration::from_secs(20)).expect("victim started");
    // Scenario time ~4.5 s: the filter has run and the loops have been aided for a while.
    std::thread::sleep(Duration::from_millis(4500));
    send_signal(first, libc::SIGKILL);
    let end = Instant::now() + Duration::from_secs(20);
    let mut second = None;
    while second.is_none() && Instant::now() < end {
        second = children_named(pid, victim)
            .into_iter()
            .find(|c| *c != first);
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(second.is_some(), "{victim} was not restarted");
    let status = launcher.wait().unwrap();
    let mut err = String::new();
    launcher
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(status.success(), "the run failed: {err}");
    assert!(err.contains("restarting it"), "{err}");
    let s = summary(&d);
    assert_eq!(get(&s, &format!("/processes/{victim}/restarts")), 1);
    assert_eq!(get(&s, "/ipc/leftover_files"), 0);
    (s, d)
}

fn read_rec<T: navbox_protocol::Message>(d: &std::path::Path, key: &str) -> Vec<T> {
    navbox_runtime::record::read_recording(&d.join("rec").join(format!("{key}.nbrec")))
        .unwrap_or_else(|e| panic!("recording {key}: {e}"))
}

/// The navigation solution has recovered by the end of the run: at rest, against truth.
fn assert_recovered(s: &serde_json::Value) {
    let pos = f64_at(s, "/errors/all/pos_m/final");
    let vel = f64_at(s, "/errors/all/vel_mps/final");
    assert!(pos < 1.0 && vel < 0.05, "final error {pos} m, {vel} m/s");
    let updates = f64_at(s, "/nav/integration/vel_updates");
    let rejected = f64_at(s, "/nav/integration/vel_rejected_chi2");
    assert!(
        updates > 4.0 * rejected,
        "{updates} velocity updates, {rejected} rejected: the filter did not take the fixes in"
    );
}

/// A killed nav computer is restarted and rejoins: it re-initialises from GNSS (attitude
/// from its checkpoint) and says so; meanwhile the receiver's aided loops, their aiding
/// gone, fall back to unaided tracking once the last aiding is older than
/// `gnss.tracking.aiding_max_age_s` and widen to the unaided bandwidth, until the new nav
/// computer's aiding is valid again; no false gap is counted.
#[test]
fn a_killed_nav_computer_rejoins_and_the_receiver_tracks_unaided_meanwhile() {
    use navbox_protocol::{
        Aiding, ChannelStatus, TrackingEvent, aiding_drop_reason, aiding_flags, channel_flags,
        channel_state, tracking_event_kind,
    };
    let (s, d) = run_with_a_restart("restart-nav", "nav-computer");
    // The nav computer says what it did.
    let joined = f64_at(&s, "/nav/rejoined_at_s");
    let reinit = f64_at(&s, "/nav/reinitialised_from_gnss_at_s");
    assert!(
        joined > 1.0 && reinit >= joined - 0.1 && reinit < 16.0,
        "{joined} {reinit}"
    );
    assert_eq!(get(&s, "/nav/rejoin_attitude_from"), "checkpoint");
    assert!(f64_at(&s, "/nav/rejoin_checkpoint_s") <= joined);
    assert_eq!(get(&s, "/nav/reinitialisations"), 1);
    let log = std::fs::read_to_string(d.join("logs/nav-computer.log")).unwrap();
    assert!(log.contains("re-initialised from GNSS"), "{log}");
    // No false gap storm: the new subscribers did not count what was sent before them.
    for t in ["imu", "gnss_pvt"] {
        assert_eq!(get(&s, &format!("/messages/{t}/seq_gaps")), 0, "{t}");
    }
    assert_recovered(&s);

    // The receiver's side, from its recordings: the aiding it took in, by nav computer.
    let aiding: Vec<Aiding> = read_rec(&d, "aiding_delivered");
    let old_epoch = aiding[0].header.seq_epoch;
    let last_old = aiding
        .iter()
        .filter(|a| a.header.seq_epoch == old_epoch)
        .map(|a| a.header.t_valid_ns)
        .max()
        .unwrap();
    let new: Vec<&Aiding> = aiding
        .iter()
        .filter(|a| a.header.seq_epoch != old_epoch)
        .collect();
    assert!(!new.is_empty(), "no aiding from the restarted nav computer");
    let first_new = new[0].header.t_valid_ns;
    let valid_again = new
        .iter()
        .find(|a| a.flags & aiding_flags::VALID != 0)
        .map(|a| a.header.t_valid_ns)
        .expect("the restarted nav computer's aiding became valid");
    let events: Vec<TrackingEvent> = read_rec(&d, "gnss_events");
    let drops: Vec<&TrackingEvent> = events
        .iter()
        .filter(|e| e.kind == tracking_event_kind::AIDING_DROPPED && e.header.t_valid_ns > last_old)
        .collect();
    assert!(!drops.is_empty(), "no channel left aided tracking");
    if first_new > last_old + AIDING_MAX_AGE_NS + 2_000_000 {
        // Nothing arrived in between: the aiding went stale, exactly at its maximum age
        // (checked at the middle of each 1 ms interval).
        for e in &drops {
            assert_eq!(e.reason, aiding_drop_reason::STALE);
            let age = e.header.t_valid_ns - last_old;
            assert!(
                age > AIDING_MAX_AGE_NS && age <= AIDING_MAX_AGE_NS + 3_000_000,
                "dropped at age {age} ns"
            );
        }
    }
    // Widened: between the drop and valid aiding, every channel tracks unaided at the
    // unaided bandwidth.
    let first_drop = drops.iter().map(|e| e.header.t_valid_ns).min().unwrap();
    let status: Vec<ChannelStatus> = read_rec(&d, "gnss_tracking");
    let between: Vec<&ChannelStatus> = status
        .iter()
        .filter(|c| {
            c.header.t_valid_ns > first_drop + 5_000_000 && c.header.t_valid_ns < valid_again
        })
        .collect();
    assert!(!between.is_empty());
    for c in &between {
        assert_eq!(c.state, channel_state::TRACKING_UNAIDED, "{c:?}");
        assert_eq!(c.flags & channel_flags::AIDED, 0);
        assert_eq!(c.pll_bw_hz, UNAIDED_PLL_BW_HZ);
    }
    // And aided again once the new nav computer's aiding is valid.
    assert!(events.iter().any(
        |e| e.kind == tracking_event_kind::AIDING_ENGAGED && e.header.t_valid_ns >= valid_again
    ));
}

/// A killed IMU front-end is restarted and resumes with a new sequence epoch: the nav
/// computer counts one publisher restart and no gap, refuses no sample (the new stream
/// starts after the old one: nothing stale), and re-initialises from GNSS over the gap.
#[test]
fn a_killed_imu_frontend_resumes_with_a_new_epoch_and_no_gap_storm() {
    let (s, d) = run_with_a_restart("restart-imu", "imu-frontend");
    assert_eq!(get(&s, "/messages/imu/restarts"), 1);
    assert_eq!(get(&s, "/messages/imu/seq_gaps"), 0);
    assert_eq!(get(&s, "/messages/imu/rejected"), 0);
    assert_eq!(get(&s, "/nav/imu_restarts"), 1);
    assert_eq!(get(&s, "/nav/reinitialisations"), 1);
    let resumed = f64_at(&s, "/imu/rejoined_at_s");
    assert!(f64_at(&s, "/nav/reinitialised_from_gnss_at_s") >= resumed - 0.1);
    // The restarted front-end published nothing valid before it resumed.
    let imu: Vec<navbox_protocol::ImuSample> = read_rec(&d, "imu");
    assert!((imu[0].header.t_valid_ns as f64 * 1e-9 - resumed).abs() < 1e-9);
    assert_eq!(imu[0].header.seq, 0);
    assert_recovered(&s);
}

/// A killed receiver is restarted and rejoins: its PVTs resume with a new epoch, counted as
/// one restart and no gap by the nav computer, and the filter keeps running on them.
#[test]
fn a_killed_receiver_rejoins_and_the_filter_keeps_running() {
    let (s, d) = run_with_a_restart("restart-gnss", "gnss-receiver");
    assert_eq!(get(&s, "/messages/gnss_pvt/restarts"), 1);
    assert_eq!(get(&s, "/messages/gnss_pvt/seq_gaps"), 0);
    assert_eq!(get(&s, "/messages/gnss_pvt/rejected"), 0);
    let joined = f64_at(&s, "/receiver/rejoined_at_s");
    let pvts: Vec<navbox_protocol::GnssPvt> = read_rec(&d, "gnss_pvt");
    assert!(pvts[0].header.t_valid_ns as f64 * 1e-9 >= joined - 1e-9);
    assert_eq!(get(&s, "/nav/reinitialisations"), 0);
    assert_recovered(&s);
}

/// Wait for `child`; past `limit` (a bound for a hang, never a figure asserted) it is
/// killed with SIGKILL and `None` returned. Its stdout and stderr are collected.
fn wait_or_kill(mut child: std::process::Child, limit: Duration) -> Option<std::process::Output> {
    let end = Instant::now() + limit;
    while Instant::now() < end {
        if child.try_wait().unwrap().is_some() {
            return Some(child.wait_with_output().unwrap());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    send_signal(child.id(), libc::SIGKILL);
    let o = child.wait_with_output().unwrap();
    eprintln!("killed after {limit:?}; stderr: {}", stderr_of(&o));
    None
}

/// A rest IMU at 166.6667 Hz whose clock is 0.1 ms off the scenario's (no sample lies on a
/// multiple of 100 ms, as with a real logger), and a reference at 10 Hz.
fn odd_rate_replay(inp: &std::path::Path, duration_s: f64) -> Vec<String> {
    let csv = inp.join("imu-166.csv");
    let n = (duration_s / 0.006) as u64;
    std::fs::write(&csv, rest_imu_csv((1..=n).map(|k| k as f64 * 0.006 + 1e-4))).unwrap();
    let reference = inp.join("reference.csv");
    let mut r = String::from(
        "t_s,lat_deg,lon_deg,height_m,vn_mps,ve_mps,vd_mps,pos_sigma_m,vel_sigma_mps\n",
    );
    for k in 0..=(duration_s * 10.0) as u64 {
        r.push_str(&format!(
            "{:.1},55.75,37.62,200.0,0,0,0,0.01,0.001\n",
            k as f64 * 0.1
        ));
    }
    std::fs::write(&reference, r).unwrap();
    vec![
        "--set".into(),
        "gnss.mode=\"pvt-noise\"".into(),
        "--set".into(),
        replay_set(&csv),
        "--set".into(),
        format!("replay.reference_file=\"{}\"", reference.display()),
        "--set".into(),
        "imu.rate_hz=166.6667".into(),
        "--set".into(),
        "nav.aiding_rate_hz=166.6667".into(),
        "--set".into(),
        "nav.solution_rate_hz=166.6667".into(),
    ]
}

/// A run at a rate that does not divide 10 Hz (an IMU at 166.6667 Hz) ends, with the 10 Hz
/// outputs in it: nav.csv has the first solution at or after each 100 ms and the plots are
/// drawn. (The decimation kept only solutions exactly on the 100 ms grid: none at this
/// rate, so nav.csv was empty and the plot's axis range was empty, on which plotters' tick
/// computation spun at 100 % CPU for ever.)
#[test]
fn a_run_at_a_rate_that_does_not_divide_10_hz_ends_with_its_outputs() {
    let inp = input_dir("odd-rate");
    let d = out_dir("odd-rate");
    let mut args: Vec<String> = ["--scenario", "static", "--duration-s", "4"]
        .map(String::from)
        .to_vec();
    args.extend(odd_rate_replay(&inp, 4.0));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = wait_or_kill(navbox_spawn(&d, &args), Duration::from_secs(120))
        .expect("the launcher never finished its post-processing");
    assert!(o.status.success(), "{}", stderr_of(&o));
    let nav = std::fs::read_to_string(d.join("nav.csv")).unwrap();
    let t: Vec<f64> = nav
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    // One row per 100 ms tick the solution passes (0.1 .. 3.9 s), each the first solution
    // at or after its tick, so within one IMU period of it.
    assert_eq!(t.len(), 39, "{} rows: {nav}", t.len());
    for (k, t) in t.iter().enumerate() {
        let tick = (k + 1) as f64 * 0.1;
        assert!(*t >= tick - 1e-9 && *t < tick + 0.006, "row {k}: t = {t}");
    }
    assert!(d.join("plots/errors.svg").is_file());
    assert!(d.join("plots/innovations.svg").is_file() || !nav.is_empty());
}

/// SIGINT and SIGTERM stop the launcher in its post-processing, whatever it is doing:
/// here its worker is blocked opening the plot's file, made a FIFO with no reader. It
/// stops at once, names the phase and what it had written, leaves no half-written file
/// (nav.csv whole, no summary.json, no .tmp of its own) and exits non-zero. (It ignored
/// both signals there: they only set the flag the supervision loop reads.)
#[test]
fn a_signal_during_post_processing_stops_the_launcher_cleanly() {
    for (sig, name) in [(libc::SIGINT, "sigint"), (libc::SIGTERM, "sigterm")] {
        let d = out_dir(&format!("postrun-{name}"));
        let child = navbox_spawn(
            &d,
            &[
                "--scenario",
                "static",
                "--mode",
                "realtime",
                "--duration-s",
                "3",
                "--set",
                "gnss.mode=\"pvt-noise\"",
            ],
        );
        let pid = child.id();
        // The run directory is prepared before the processes start; the plots are written
        // after they end (3 s of real time later).
        wait_for_child(pid, "nav-computer", Duration::from_secs(20)).expect("started");
        std::fs::create_dir_all(d.join("plots")).unwrap();
        let fifo = d.join("plots/errors.svg.tmp");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: mkfifo with a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        // In the post-processing: nav.csv, then nav.nmea are written (each whole, by a
        // rename) before the figures and the plots. Waiting for nav.csv alone, the signal
        // came once, under load, while nav.nmea was being written.
        let end = Instant::now() + Duration::from_secs(60);
        let written = || d.join("nav.csv").exists() && d.join("nav.nmea").exists();
        while !written() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(written(), "{name}: no nav.csv and nav.nmea");
        send_signal(pid, sig);
        let o = wait_or_kill(child, Duration::from_secs(60))
            .unwrap_or_else(|| panic!("{name}: the launcher ignored the signal"));
        let err = stderr_of(&o);
        assert!(!o.status.success(), "{name}: {err}");
        assert!(
            err.contains("interrupted") && err.contains("during the evaluation of the run"),
            "{name}: {err}"
        );
        assert!(
            err.contains("writing the plots") || err.contains("computing the figures"),
            "{name}: the phase is not named: {err}"
        );
        assert!(err.contains("written: nav.csv"), "{name}: {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
        // nav.csv is whole (30 rows and the header), summary.json was never written, and
        // no temporary file of the launcher's is left (the FIFO is the test's).
        let nav = std::fs::read_to_string(d.join("nav.csv")).unwrap();
        assert_eq!(nav.lines().count(), 31, "{name}: {nav}");
        assert!(!d.join("summary.json").exists(), "{name}");
        let mut tmp = Vec::new();
        for dir in [
            d.to_path_buf(),
            d.join("plots"),
            d.join("rec"),
            d.join("proc"),
        ] {
            for e in std::fs::read_dir(&dir).unwrap().flatten() {
                let p = e.path();
                if p.to_string_lossy().ends_with(".tmp") && p != fifo {
                    tmp.push(p);
                }
            }
        }
        assert!(tmp.is_empty(), "{name}: left {tmp:?}");
    }
}

/// A rate so low that a topic gets no message in the run: its recording is a valid empty
/// file, and the run says which topic had nothing and why (one message every 20 s in a
/// 3 s run), never "No such file" about the recording.
#[test]
fn a_topic_without_messages_is_named_with_the_reason() {
    let d = out_dir("no-messages");
    let base = [
        "--scenario",
        "static",
        "--duration-s",
        "3",
        "--set",
        "gnss.mode=\"pvt-noise\"",
    ];
    let o = navbox_run(
        &d,
        &[&base[..], &["--set", "nav.solution_rate_hz=0.05"]].concat(),
    );
    let err = stderr_of(&o);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains(
            "the run produced no messages on topic nav_solution (published by nav-computer)"
        ) && err.contains(
            "nav.solution_rate_hz = 0.05 Hz is one message every 20 s, longer than the run"
        ),
        "{err}"
    );
    assert!(!err.contains("No such file"), "{err}");
    let sols: Vec<navbox_protocol::NavSolution> = read_rec(&d, "nav_solution");
    assert!(sols.is_empty());
    // An empty aiding stream: the run succeeds, its recordings exist and are empty.
    let s = navbox_run_ok(
        &d,
        &[&base[..], &["--set", "nav.aiding_rate_hz=0.05"]].concat(),
    );
    assert_eq!(get(&s, "/messages/aiding/published"), 0);
    for key in ["aiding", "aiding_delivered"] {
        let v: Vec<navbox_protocol::Aiding> = read_rec(&d, key);
        assert!(v.is_empty(), "{key}");
    }
}

/// A 0.2 s hole in an IMU replay is counted as a gap with its duration, in the front-end's
/// report and in summary.json (`imu.gaps`, `imu.gap_s_total`, `imu.longest_gap_s`) and as
/// a warning; the samples after the run's end are not replayed (they were published and
/// refused by the nav computer as `time_out_of_range`).
#[test]
fn an_imu_gap_is_counted_with_its_duration() {
    let inp = input_dir("imu-gap");
    let csv = inp.join("gap.csv");
    // 1 kHz over 0..3.5 s, nothing in (1.500, 1.700): the sample at 1.700 s spans 0.2 s.
    std::fs::write(
        &csv,
        rest_imu_csv(
            (1..=3500)
                .filter(|k| !(1501..1700).contains(k))
                .map(|k| k as f64 * 1e-3),
        ),
    )
    .unwrap();
    let d = out_dir("imu-gap");
    let s = navbox_run_ok(
        &d,
        &[
            "--scenario",
            "static",
            "--duration-s",
            "3",
            "--set",
            "gnss.mode=\"pvt-noise\"",
            "--set",
            &replay_set(&csv),
        ],
    );
    assert_eq!(get(&s, "/imu/gaps"), 1);
    assert!((f64_at(&s, "/imu/gap_s_total") - 0.2).abs() < 1e-9);
    assert!((f64_at(&s, "/imu/longest_gap_s") - 0.2).abs() < 1e-9);
    assert!((f64_at(&s, "/imu/longest_gap_end_s") - 1.7).abs() < 1e-9);
    let warnings = get(&s, "/warnings").to_string();
    assert!(
        warnings.contains("1 gap(s)") && warnings.contains("0.200 s"),
        "{warnings}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("proc/imu-frontend.json")).unwrap())
            .unwrap();
    assert_eq!(report["figures"]["gaps"], 1);
    // The 500 samples after 3 s: not replayed, counted, nothing refused downstream.
    assert_eq!(get(&s, "/imu/replay/after_end"), 500);
    // Rows at 1..3000 ms but the 199 of the hole; the first row opens the first interval.
    assert_eq!(get(&s, "/messages/imu/published"), 3000 - 199 - 1);
    assert_eq!(get(&s, "/messages/imu/rejected"), 0);
    assert!((f64_at(&s, "/completed_s") - 3.0).abs() < 1e-6);
}

/// A stopped (SIGSTOP) nav computer is reported by the processes that hear it, the IMU
/// front-end and the receiver, as `stopped`, once it has been silent for
/// `run.peer_timeout_s`, within the documented bound (the timeout plus one 50 ms turn of
/// the detector's loop) as the detector measures it on its own clock, and as heard again
/// after SIGCONT. (Nobody waits on the nav computer in real time, so it was noticed only
/// when the others finished and waited for it to drain, and failed there after twice the
/// timeout: 11 s with the default 5 s.)
#[test]
fn a_stopped_nav_computer_is_reported_within_the_peer_timeout() {
    const TIMEOUT_MS: f64 = 500.0;
    const CHECK_MS: f64 = 50.0;
    let d = out_dir("stall-nav");
    let child = navbox_spawn(
        &d,
        &[
            "--scenario",
            "static",
            "--mode",
            "realtime",
            "--duration-s",
            "5",
            "--set",
            "gnss.mode=\"pvt-noise\"",
            "--set",
            "run.peer_timeout_s=0.5",
        ],
    );
    let pid = child.id();
    let nav = wait_for_child(pid, "nav-computer", Duration::from_secs(20)).expect("started");
    std::thread::sleep(Duration::from_millis(1500));
    send_signal(nav, libc::SIGSTOP);
    // 1.5 timeouts: past the peers' deadline, short of twice it.
    std::thread::sleep(Duration::from_millis(750));
    send_signal(nav, libc::SIGCONT);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    for detector in ["imu-frontend", "gnss-receiver"] {
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(d.join(format!("proc/{detector}.json"))).unwrap(),
        )
        .unwrap();
        let sil = r["peer_silences"]
            .as_array()
            .unwrap_or_else(|| panic!("{detector}: {r}"));
        assert_eq!(sil.len(), 1, "{detector}: {sil:?}");
        let s = &sil[0];
        assert_eq!(s["peer"], "nav-computer", "{detector}");
        assert_eq!(s["state"], "stopped", "{detector}: {s}");
        assert!(
            s["condition"]
                .as_str()
                .unwrap()
                .contains(&format!("pid {nav}")),
            "{detector}: {s}"
        );
        let delay = s["silent_ms_at_detection"].as_f64().unwrap();
        assert!(
            (TIMEOUT_MS..=TIMEOUT_MS + CHECK_MS).contains(&delay),
            "{detector}: noticed after {delay} ms"
        );
        assert!(
            s["resumed_mono_ns"].as_u64().unwrap() > s["detected_mono_ns"].as_u64().unwrap(),
            "{detector}: {s}"
        );
    }
    let s = summary(&d);
    let w = get(&s, "/warnings").to_string();
    assert!(
        w.contains("nav-computer was silent past run.peer_timeout_s"),
        "{w}"
    );
    assert!(w.contains("stopped (pid"), "{w}");
}

/// A process that never becomes ready (here a nav computer that hangs before opening its
/// ports, ignoring SIGTERM, with a child of its own holding its stdout) is named by the
/// launcher after `run.start_timeout_s`, stopped with everything it started, and the run
/// fails: no hang, no success.
#[test]
fn a_process_that_never_becomes_ready_is_named_after_the_start_timeout() {
    use std::os::unix::fs::PermissionsExt;
    let d = out_dir("never-ready");
    let bins = input_dir("never-ready");
    // The launcher finds its services beside its own executable (the real one, symlinks
    // resolved), so the test's launcher is a copy.
    std::fs::copy(bin("navbox"), bins.join("navbox")).unwrap();
    for name in ["imu-frontend", "gnss-receiver"] {
        std::os::unix::fs::symlink(bin(name), bins.join(name)).unwrap();
    }
    let hang = bins.join("nav-computer");
    let pids = bins.join("pids");
    std::fs::write(
        &hang,
        format!(
            "#!/bin/sh\ntrap '' TERM INT\nsleep 600 &\necho $$ $! > {}\nwait\n",
            pids.display()
        ),
    )
    .unwrap();
    std::fs::set_permissions(&hang, std::fs::Permissions::from_mode(0o755)).unwrap();
    let child = Command::new(bins.join("navbox"))
        .args(["run", "--scenario", "default", "--duration-s", "2"])
        .args(["--set", "run.start_timeout_s=2"])
        .arg("--out")
        .arg(&d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = wait_or_kill(child, Duration::from_secs(60)).expect("the launcher ends");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a run without a nav computer failed");
    assert!(
        err.contains("not ready within 2 s") && err.contains("nav-computer"),
        "{err}"
    );
    // Nothing it started is left: the script and its sleep are gone.
    let pids = std::fs::read_to_string(&pids).expect("the script ran");
    for pid in pids.split_whitespace() {
        let pid: u32 = pid.parse().unwrap();
        assert!(!process_alive(pid), "{pid} left running ({pids})");
    }
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_dir_all(&bins);
}

/// A signal stops a campaign's runs where they are (not after each has finished its
/// scenario): `navbox mc` exits 1 naming the signal and writes no mc.json.
#[test]
fn a_signal_stops_a_monte_carlo_in_its_runs() {
    let d = out_dir("mc-signal");
    let child = Command::new(bin("navbox"))
        .args(["mc", "--runs", "4", "--duration-s", "3600", "--out"])
        .arg(&d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    send_signal(child.id(), libc::SIGTERM);
    // An hour of scenario per run: only a run that stops at the signal ends in this bound.
    let o = wait_or_kill(child, Duration::from_secs(60)).expect("navbox mc ends at SIGTERM");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("termination requested"), "{err}");
    assert!(!d.join("mc.json").exists());
    let _ = std::fs::remove_dir_all(&d);
}
