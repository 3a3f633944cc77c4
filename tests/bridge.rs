//! `navbox run --behind-bridge`: some processes in a second iceoryx2 domain behind a Zenoh
//! bridge pair (loopback), both ends started and supervised by the launcher.
//!
//! Without the `zenoh` feature (the workspace build, CI): the refusals, and that a bridged
//! run fails fast naming the feature, leaving nothing behind. With it (`cargo test
//! --release -p navbox --features zenoh --test bridge`): the acceptance tests, a lockstep
//! digest equal to the local run's, a killed bridge end named by the launcher, and a real
//! time run's bridge latency beside the iceoryx2 hop.

mod support;
use std::process::Command;
use std::time::Instant;
use support::*;

/// Impossible subsets and in-process mode are refused by key, before anything starts (in
/// either build: the scenario is checked before the transport is).
#[test]
fn impossible_subsets_are_refused_by_key() {
    let d = out_dir("bridge-refused");
    let run = d.join("run");
    for (behind, needles) in [
        (
            "imu-frontend,gnss-receiver,nav-computer",
            &["run.bridge.behind", "names all three"][..],
        ),
        (
            "navputer",
            &["run.bridge.behind", "no such process `navputer`"][..],
        ),
        (
            "nav-computer,nav-computer",
            &["run.bridge.behind", "named twice"][..],
        ),
    ] {
        assert_run_refused(
            &run,
            &["--duration-s", "1", "--behind-bridge", behind],
            needles,
        );
        assert!(!run.exists(), "{behind}: the run directory was made");
    }
    assert_run_refused(
        &run,
        &["--duration-s", "1", "--set", "run.bridge.behind=[]"],
        &["run.bridge.behind", "names no process"],
    );
    assert_run_refused(
        &run,
        &[
            "--duration-s",
            "1",
            "--set",
            "run.bridge={behind = [\"nav-computer\"], listen = \"udp/1.2.3.4:5\"}",
        ],
        &["run.bridge.listen", "TCP only"],
    );
    assert_run_refused(
        &run,
        &[
            "--duration-s",
            "1",
            "--in-process",
            "--behind-bridge",
            "nav-computer",
        ],
        &["run.bridge", "--in-process"],
    );
    assert!(!run.exists());
}

/// A build without the Zenoh transport refuses a bridged run at once, naming the feature
/// and the build command: non-zero, no run directory, no shared memory.
#[cfg(not(feature = "zenoh"))]
#[test]
fn without_zenoh_a_bridged_run_fails_fast_naming_the_feature() {
    let d = out_dir("bridge-no-zenoh");
    let run = d.join("run");
    let t0 = Instant::now();
    let child = Command::new(bin("navbox"))
        .args([
            "run",
            "--duration-s",
            "5",
            "--behind-bridge",
            "nav-computer",
        ])
        .arg("--out")
        .arg(&run)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let o = child.wait_with_output().unwrap();
    let took = t0.elapsed();
    let err = stderr_of(&o);
    assert!(!o.status.success(), "accepted: {err}");
    for n in [
        "cargo feature `zenoh`",
        "cargo build --release -p navbox --bins --features zenoh",
        "--behind-bridge",
    ] {
        assert!(err.contains(n), "stderr lacks {n:?}: {err}");
    }
    assert!(!run.exists(), "the run directory was made");
    assert_eq!(ipc_leftovers(pid), Vec::<std::path::PathBuf>::new());
    // So is `navbox bridge` itself, as navbox-bridge does (exit 2).
    let o = Command::new(bin("navbox"))
        .args([
            "bridge", "--name", "host-b", "--link", "l1", "--domain", "d1",
        ])
        .args(["--local", "nav-computer", "--listen", "tcp/127.0.0.1:1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr_of(&o).contains("cargo feature `zenoh`"));
    eprintln!("refused in {:.2} s: {err}", took.as_secs_f64());
}

/// With the Zenoh transport: the acceptance tests through `navbox run --behind-bridge`.
#[cfg(feature = "zenoh")]
mod zenoh {
    use super::*;
    use std::time::Duration;

    /// One multi-process run at a time (five processes each, two of them real time on 2
    /// cores).
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

    fn serial() -> std::sync::MutexGuard<'static, ()> {
        SERIAL.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn report(dir: &std::path::Path, end: &str) -> serde_json::Value {
        let p = dir.join("proc").join(format!("bridge-{end}.json"));
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
    }

    /// The child of `launcher` whose command line contains `needle` (the bridge ends are
    /// `navbox bridge --config <out>/config/bridge-<end>.json`).
    fn child_with_arg(launcher: u32, needle: &str) -> Option<u32> {
        children_named(launcher, "navbox").into_iter().find(|c| {
            std::fs::read(format!("/proc/{c}/cmdline"))
                .map(|b| String::from_utf8_lossy(&b).contains(needle))
                .unwrap_or(false)
        })
    }

    /// Acceptance: a lockstep run with the nav computer behind a Zenoh bridge (loopback)
    /// gives the digest of the local run.
    #[test]
    fn lockstep_through_the_bridge_gives_the_local_digest() {
        let _one = serial();
        let d = out_dir("bridge-lockstep");
        let args = ["--mode", "lockstep", "--duration-s", "30"];
        let local = navbox_run_ok(&d.join("local"), &args);
        let dir = d.join("bridged");
        let t0 = Instant::now();
        let o = navbox_run(
            &dir,
            &[&args[..], &["--behind-bridge", "nav-computer"]].concat(),
        );
        let wall = t0.elapsed();
        let out = String::from_utf8_lossy(&o.stdout).to_string();
        assert!(o.status.success(), "{out}\n{}", stderr_of(&o));
        let bridged = summary(&dir);
        let want = local["digest"].as_str().unwrap();
        assert_eq!(bridged["digest"].as_str().unwrap(), want, "{out}");
        for end in ["host-a", "host-b"] {
            let r = report(&dir, end);
            assert_eq!(r["outcome"], "completed", "{r:#}");
            for (k, t) in r["inbound"].as_object().unwrap() {
                for c in ["seq_gaps", "late", "decode_failures"] {
                    assert_eq!(t[c], 0, "{end} {k}.{c} in {r:#}");
                }
            }
            assert!(
                out.contains(&format!("bridge end `{end}`")),
                "summary lacks {end}: {out}"
            );
        }
        let rb = report(&dir, "host-b");
        assert!(rb["inbound"]["imu"]["frames"].as_u64().unwrap() >= 30_000);
        // The nav computer ran in the second domain, the others in the run's.
        let cfg = |p: &str| -> serde_json::Value {
            serde_json::from_str(
                &std::fs::read_to_string(dir.join("config").join(format!("{p}.json"))).unwrap(),
            )
            .unwrap()
        };
        let (dn, di) = (cfg("nav-computer"), cfg("imu-frontend"));
        assert_ne!(dn["run"]["domain"], di["run"]["domain"]);
        assert_eq!(cfg("gnss-receiver")["run"]["domain"], di["run"]["domain"]);
        eprintln!(
            "lockstep 30 s through the bridge: {:.1} s wall (local run {:.1} s); digest {want}\n{}",
            wall.as_secs_f64(),
            local["wall_s"].as_f64().unwrap_or(f64::NAN),
            out.lines()
                .filter(|l| l.contains("bridge") || l.starts_with("  "))
                .filter(|l| l.contains("bridge end") || l.contains("peer"))
                .collect::<Vec<_>>()
                .join("\n")
        );
    }

    /// Acceptance: killing a bridge end mid-run is detected like a dead peer and reported
    /// by name; everything stops, nothing is left in shared memory.
    #[test]
    fn a_killed_bridge_end_is_reported_by_name() {
        let _one = serial();
        let d = out_dir("bridge-kill");
        let dir = d.join("run");
        let child = navbox_spawn(
            &dir,
            &[
                "--mode",
                "lockstep",
                "--duration-s",
                "3600",
                "--set",
                "run.peer_timeout_s=1",
                "--behind-bridge",
                "nav-computer",
            ],
        );
        let pid = child.id();
        // Mid-run: the nav computer has written progress (its recording grows).
        let b = {
            let by = Instant::now() + Duration::from_secs(60);
            loop {
                let ready = children_named(pid, "nav-computer").len() == 1
                    && std::fs::metadata(dir.join("logs/nav-computer.log"))
                        .is_ok_and(|m| m.len() > 0);
                if let Some(b) = child_with_arg(pid, "bridge-host-b.json")
                    && ready
                {
                    break b;
                }
                assert!(Instant::now() < by, "no bridge end host-b under {pid}");
                std::thread::sleep(Duration::from_millis(50));
            }
        };
        std::thread::sleep(Duration::from_millis(2500));
        let killed = Instant::now();
        send_signal(b, libc::SIGKILL);
        let o = child.wait_with_output().unwrap();
        let took = killed.elapsed();
        let err = stderr_of(&o);
        assert!(!o.status.success(), "{err}");
        assert!(
            err.contains("bridge end `host-b` (the side of nav-computer) killed by signal 9"),
            "{err}"
        );
        assert_eq!(ipc_leftovers(pid), Vec::<std::path::PathBuf>::new());
        for p in ["imu-frontend", "gnss-receiver", "nav-computer", "navbox"] {
            assert!(children_named(pid, p).is_empty(), "{p} left running");
        }
        eprintln!(
            "killed bridge end: the run stopped {:.1} s later:\n{}",
            took.as_secs_f64(),
            err.lines()
                .filter(|l| l.contains("error"))
                .collect::<Vec<_>>()
                .join("\n")
        );
    }

    /// Acceptance: a real-time run reports the bridge's latency p50/p99 beside the
    /// iceoryx2 hop (`navbox latency --behind-bridge`), saying how clocks were aligned.
    #[test]
    fn navbox_latency_reports_the_bridge_beside_the_iceoryx2_hop() {
        let _one = serial();
        let d = out_dir("bridge-latency");
        let o = Command::new(bin("navbox"))
            .args(["latency", "--duration-s", "10", "--receive", "event"])
            .args(["--behind-bridge", "nav-computer", "--out"])
            .arg(d.join("lat"))
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout).to_string();
        assert!(o.status.success(), "{out}\n{}", stderr_of(&o));
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(d.join("lat").join("latency.json")).unwrap(),
        )
        .unwrap();
        let b = &r["bridge"]["event"];
        assert_eq!(b["behind"], serde_json::json!(["nav-computer"]));
        for k in ["link_hop", "published_to_republished"] {
            let s = &b[k]["host-b/imu"];
            assert!(s["count"].as_u64().unwrap() > 5_000, "{k}: {b:#}");
            assert!(s["p50"].as_f64().unwrap() <= s["p99"].as_f64().unwrap());
        }
        assert!(b["into_bridge"]["host-a/imu"]["count"].as_u64().unwrap() > 5_000);
        assert!(r["baseline_hop"]["event"]["count"].as_u64().unwrap() > 0);
        let align = b["alignment"]["host-b"].as_str().unwrap();
        assert!(align.contains("same clock"), "{align}");
        assert!(out.contains("through the bridge"), "{out}");
        eprintln!("{out}");
    }
}
