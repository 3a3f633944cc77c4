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
