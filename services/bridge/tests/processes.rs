//! The three service processes with the nav computer in a second iceoryx2 domain behind a
//! Zenoh bridge pair on loopback (feature `zenoh`). The processes and the bridges are
//! started by this harness, not by `navbox run` (the launcher does not start bridges yet):
//! it does the launcher's handshake by hand (each `READY`, then `START <t0>`), with the
//! per-process configurations `navbox run` wrote for the local reference run, re-pointed
//! at the two domains.
//!
//! Needs the service binaries of the same tree: `cargo build --release -p navbox --bins`
//! (or `NAVBOX_BIN_DIR`); the bridge binary is this package's own.
#![cfg(feature = "zenoh")]

mod support;

use navbox_protocol::NavSolution;
use navbox_runtime::record::{read_recording, recording_path, stream_digest};
use navbox_runtime::transport::Domain;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const SERVICES: [&str; 3] = ["imu-frontend", "gnss-receiver", "nav-computer"];

/// One multi-process run at a time (five processes each, two of them real time on 2 cores).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn bin_dir() -> PathBuf {
    let d = std::env::var_os("NAVBOX_BIN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/release"));
    for b in ["navbox", "imu-frontend", "gnss-receiver", "nav-computer"] {
        assert!(
            d.join(b).is_file(),
            "{} missing: build the service binaries first (cargo build --release -p navbox \
             --bins) or set NAVBOX_BIN_DIR",
            d.join(b).display()
        );
    }
    d
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}

/// The local reference run (`navbox run`), its digest, and its configurations.
fn local_run(dir: &Path, mode: &str, duration_s: u32) -> serde_json::Value {
    let out = Command::new(bin_dir().join("navbox"))
        .args(["run", "--scenario", "default", "--mode", mode])
        .args(["--duration-s", &duration_s.to_string(), "--out"])
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "navbox run: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

struct Proc {
    name: String,
    child: Child,
    stdin: Option<ChildStdin>,
    log: PathBuf,
    status: Option<std::process::ExitStatus>,
}

struct Harness {
    procs: Vec<Proc>,
    lines: mpsc::Receiver<(usize, String)>,
    tx: mpsc::Sender<(usize, String)>,
    errors: Vec<(String, String)>,
}

impl Harness {
    fn new() -> Self {
        let (tx, lines) = mpsc::channel();
        Harness {
            procs: Vec::new(),
            lines,
            tx,
            errors: Vec::new(),
        }
    }

    fn spawn(&mut self, name: &str, cmd: &mut Command, log: PathBuf) -> usize {
        let logf = std::fs::File::create(&log).unwrap();
        let mut child = cmd
            .env(
                navbox_runtime::process::LAUNCHER_PID_ENV,
                std::process::id().to_string(),
            )
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(logf)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        let i = self.procs.len();
        let out = child.stdout.take().unwrap();
        let tx = self.tx.clone();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines() {
                let Ok(l) = l else { break };
                if tx.send((i, l)).is_err() {
                    break;
                }
            }
        });
        let stdin = child.stdin.take();
        self.procs.push(Proc {
            name: name.into(),
            child,
            stdin,
            log,
            status: None,
        });
        i
    }

    fn take_line(&mut self, timeout: Duration) -> Option<(usize, String)> {
        let (i, l) = self.lines.recv_timeout(timeout).ok()?;
        if let Some(e) = l.strip_prefix("ERROR: ") {
            self.errors
                .push((self.procs[i].name.clone(), e.to_string()));
        }
        Some((i, l))
    }

    fn wait_ready(&mut self, which: &[usize], within: Duration) {
        let mut ready: Vec<usize> = Vec::new();
        let by = Instant::now() + within;
        while which.iter().any(|w| !ready.contains(w)) {
            let left = by.saturating_duration_since(Instant::now());
            assert!(
                !left.is_zero(),
                "not READY within {within:?}: {}",
                self.tails()
            );
            if let Some((i, l)) = self.take_line(left.min(Duration::from_millis(50)))
                && l == "READY"
            {
                ready.push(i);
            }
            self.reap();
            if let Some(p) = self.procs.iter().find(|p| p.status.is_some()) {
                panic!("{} exited before READY: {}", p.name, self.tails_of(p));
            }
        }
    }

    fn start(&mut self, which: &[usize]) {
        let t0 = navbox_runtime::clock::mono_now().ns() + 200_000_000;
        for i in which {
            let s = self.procs[*i].stdin.as_mut().unwrap();
            writeln!(s, "START {t0}").and_then(|()| s.flush()).unwrap();
        }
    }

    fn reap(&mut self) {
        for p in &mut self.procs {
            if p.status.is_none() {
                p.status = p.child.try_wait().unwrap();
            }
        }
    }

    /// Until every process has exited (bounded: on a timeout all are killed, the test fails).
    fn wait_all(&mut self, within: Duration) {
        let by = Instant::now() + within;
        loop {
            while self.take_line(Duration::from_millis(10)).is_some() {}
            self.reap();
            if self.procs.iter().all(|p| p.status.is_some()) {
                break;
            }
            if Instant::now() > by {
                let t = self.tails();
                self.kill_all();
                panic!("not finished within {within:?}: {t}");
            }
        }
        while self.take_line(Duration::from_millis(50)).is_some() {}
    }

    fn kill(&mut self, i: usize) {
        let _ = self.procs[i].child.kill();
    }

    fn kill_all(&mut self) {
        for p in &mut self.procs {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
    }

    fn status(&self, name: &str) -> std::process::ExitStatus {
        self.procs
            .iter()
            .find(|p| p.name == name)
            .and_then(|p| p.status)
            .unwrap()
    }

    fn error_of(&self, name: &str) -> Option<&str> {
        self.errors
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, e)| e.as_str())
    }

    fn tails_of(&self, p: &Proc) -> String {
        let t = std::fs::read_to_string(&p.log).unwrap_or_default();
        let lines: Vec<&str> = t.lines().collect();
        let tail = lines[lines.len().saturating_sub(8)..].join("\n    ");
        format!("\n  {} ({:?}):\n    {tail}", p.name, p.status)
    }

    fn tails(&self) -> String {
        self.procs.iter().map(|p| self.tails_of(p)).collect()
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        self.kill_all();
    }
}

/// Copy the reference run's configurations into `dir`, the nav computer in domain `db`,
/// the others in `da`.
fn bridged_configs(reference: &Path, dir: &Path, da: &Domain, db: &Domain, peer_timeout_s: f64) {
    for sub in ["config", "rec", "proc", "logs", "state"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    for name in SERVICES {
        let text =
            std::fs::read_to_string(reference.join("config").join(format!("{name}.json"))).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["run"]["out_dir"] = dir.to_string_lossy().into();
        v["run"]["domain"] = if name == "nav-computer" {
            &db.id
        } else {
            &da.id
        }
        .as_str()
        .into();
        v["run"]["peer_timeout_s"] = peer_timeout_s.into();
        std::fs::write(
            dir.join("config").join(format!("{name}.json")),
            serde_json::to_string_pretty(&v).unwrap(),
        )
        .unwrap();
    }
}

struct Bridged {
    h: Harness,
    services: Vec<usize>,
    bridge_a: usize,
    bridge_b: usize,
    dir: PathBuf,
    link: String,
}

/// Start both bridge ends and the three processes in `dir` and START them.
fn start_bridged(dir: &Path, da: &Domain, db: &Domain, peer_timeout_s: f64) -> Bridged {
    let bins = bin_dir();
    let port = free_port();
    let link = support::link_name("run");
    let mut h = Harness::new();
    let bridge = env!("CARGO_BIN_EXE_navbox-bridge");
    let pt = peer_timeout_s.to_string();
    let bridge_a = h.spawn(
        "bridge host-a",
        Command::new(bridge)
            .args(["--name", "host-a", "--link", &link, "--domain", &da.id])
            .args(["--local", "imu-frontend,gnss-receiver"])
            .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
            .args(["--peer-timeout-s", &pt, "--report"])
            .arg(dir.join("bridge-a.json")),
        dir.join("logs/bridge-a.log"),
    );
    let bridge_b = h.spawn(
        "bridge host-b",
        Command::new(bridge)
            .args(["--name", "host-b", "--link", &link, "--domain", &db.id])
            .args(["--local", "nav-computer"])
            .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
            .args(["--peer-timeout-s", &pt, "--report"])
            .arg(dir.join("bridge-b.json")),
        dir.join("logs/bridge-b.log"),
    );
    h.wait_ready(&[bridge_a, bridge_b], Duration::from_secs(30));
    let mut services = Vec::new();
    for name in SERVICES {
        services.push(
            h.spawn(
                name,
                Command::new(bins.join(name))
                    .arg("--config")
                    .arg(dir.join("config").join(format!("{name}.json"))),
                dir.join("logs").join(format!("{name}.log")),
            ),
        );
    }
    h.wait_ready(&services, Duration::from_secs(30));
    h.start(&services);
    Bridged {
        h,
        services,
        bridge_a,
        bridge_b,
        dir: dir.to_path_buf(),
        link,
    }
}

fn digest_of(dir: &Path) -> String {
    let sols: Vec<NavSolution> =
        read_recording(&recording_path(&dir.join("rec"), "nav_solution")).unwrap();
    assert!(!sols.is_empty());
    stream_digest(&sols)
}

fn report(dir: &Path, end: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join(format!("bridge-{end}.json"))).unwrap())
        .unwrap()
}

/// Acceptance: a lockstep run with the nav computer behind a Zenoh bridge (loopback) gives
/// the digest of the local run.
#[test]
fn lockstep_through_the_bridge_gives_the_local_digest() {
    let _one = serial();
    let tmp = tempfile::tempdir().unwrap();
    let local = tmp.path().join("local");
    let summary = local_run(&local, "lockstep", 30);
    let want = summary["digest"].as_str().unwrap().to_string();
    assert_eq!(
        digest_of(&local),
        want,
        "the digest is computed as summary.json's"
    );
    let doms = support::Domains::new();
    let (da, db) = (&doms.0, &doms.1);
    let dir = tmp.path().join("bridged");
    bridged_configs(&local, &dir, da, db, 5.0);
    let t0 = Instant::now();
    let mut b = start_bridged(&dir, da, db, 5.0);
    b.h.wait_all(Duration::from_secs(300));
    let wall = t0.elapsed();
    for i in b.services.iter().chain([&b.bridge_a, &b.bridge_b]) {
        let p = &b.h.procs[*i];
        assert!(
            p.status.unwrap().success(),
            "{} failed: {}",
            p.name,
            b.h.tails_of(p)
        );
    }
    assert_eq!(
        digest_of(&dir),
        want,
        "the digest through the bridge differs"
    );
    let (ra, rb) = (report(&dir, "a"), report(&dir, "b"));
    for r in [&ra, &rb] {
        assert_eq!(r["outcome"], "completed", "{r:#}");
        for (k, t) in r["inbound"].as_object().unwrap() {
            for c in ["seq_gaps", "late", "decode_failures"] {
                assert_eq!(t[c], 0, "{k}.{c} in {r:#}");
            }
        }
    }
    assert!(rb["inbound"]["imu"]["frames"].as_u64().unwrap() >= 30_000);
    eprintln!(
        "lockstep 30 s through the bridge (link {}): {:.1} s wall (local run {:.1} s); digest {want}",
        b.link,
        wall.as_secs_f64(),
        summary["wall_s"].as_f64().unwrap_or(f64::NAN),
    );
    drop(b);
    for d in [da, db] {
        support::clean(d);
    }
}

/// Acceptance: killing the bridge mid-run is detected like a dead peer and reported by name.
/// The nav computer sees the members the killed end stood for die (their iceoryx2 nodes
/// were the bridge's); the other end names the killed one; every process stops, none hangs.
#[test]
fn a_killed_bridge_is_a_dead_peer_named_by_both_sides() {
    let _one = serial();
    let tmp = tempfile::tempdir().unwrap();
    let local = tmp.path().join("local");
    local_run(&local, "lockstep", 5);
    let doms = support::Domains::new();
    let (da, db) = (&doms.0, &doms.1);
    let dir = tmp.path().join("bridged");
    // A run long enough to be killed in the middle.
    bridged_configs(&local, &dir, da, db, 1.0);
    for name in SERVICES {
        let p = dir.join("config").join(format!("{name}.json"));
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        v["run"]["duration_s"] = 600.0.into();
        std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }
    let mut b = start_bridged(&dir, da, db, 1.0);
    std::thread::sleep(Duration::from_millis(1500));
    b.h.reap();
    assert!(
        b.h.procs.iter().all(|p| p.status.is_none()),
        "{}",
        b.h.tails()
    );
    let killed_at = Instant::now();
    b.h.kill(b.bridge_b);
    b.h.wait_all(Duration::from_secs(60));
    let took = killed_at.elapsed();
    use std::os::unix::process::ExitStatusExt;
    assert_eq!(b.h.status("bridge host-b").signal(), Some(9));
    for name in SERVICES.iter().chain(&["bridge host-a"]) {
        assert!(
            !b.h.status(name).success(),
            "{name} ended well after the bridge was killed"
        );
    }
    let nav = b.h.error_of("nav-computer").unwrap_or_default().to_string();
    assert!(
        nav.contains("died (its iceoryx2 node is dead)")
            && (nav.contains("imu-frontend") || nav.contains("gnss-receiver")),
        "nav-computer: {nav}"
    );
    let a =
        b.h.error_of("bridge host-a")
            .unwrap_or_default()
            .to_string();
    assert!(
        a.contains("bridge end `host-b` (the side of nav-computer) not heard"),
        "bridge host-a: {a}"
    );
    let ra = report(&b.dir, "a");
    assert_eq!(ra["outcome"], "failed");
    eprintln!(
        "killed bridge: all stopped {:.1} s later\n  nav-computer: {nav}\n  bridge host-a: {a}\n  imu-frontend: {}\n  gnss-receiver: {}",
        took.as_secs_f64(),
        b.h.error_of("imu-frontend").unwrap_or("-"),
        b.h.error_of("gnss-receiver").unwrap_or("-"),
    );
    drop(b);
    for d in [da, db] {
        support::clean(d);
    }
}

/// Acceptance: a real-time run reports the bridge's latency p50/p99 beside the iceoryx2 hop.
/// The nav computer's own `hop.imu` is IMU published (domain A) -> taken by the nav
/// computer (domain B): through the bridge, on this machine's one clock.
#[test]
fn realtime_through_the_bridge_reports_latency_beside_the_local_hop() {
    let _one = serial();
    let tmp = tempfile::tempdir().unwrap();
    let local = tmp.path().join("local");
    let summary = local_run(&local, "realtime", 10);
    let doms = support::Domains::new();
    let (da, db) = (&doms.0, &doms.1);
    let dir = tmp.path().join("bridged");
    bridged_configs(&local, &dir, da, db, 5.0);
    let mut b = start_bridged(&dir, da, db, 5.0);
    b.h.wait_all(Duration::from_secs(120));
    for i in b.services.iter().chain([&b.bridge_a, &b.bridge_b]) {
        let p = &b.h.procs[*i];
        assert!(
            p.status.unwrap().success(),
            "{} failed: {}",
            p.name,
            b.h.tails_of(p)
        );
    }
    let nav: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("proc/nav-computer.json")).unwrap())
            .unwrap();
    let (ra, rb) = (report(&dir, "a"), report(&dir, "b"));
    let hop_local = &summary["latency_us"]["imu_to_nav"];
    let hop_bridged = &nav["latency_us"]["hop.imu"];
    let bridge = &rb["inbound"]["imu"]["bridge_hop_us"];
    let into_bridge = &ra["outbound"]["imu"]["local_hop_us"];
    let e2e = &rb["inbound"]["imu"]["end_to_end_us"];
    assert!(bridge["count"].as_u64().unwrap() > 5_000, "{rb:#}");
    assert!(
        rb["latency_alignment"]
            .as_str()
            .unwrap()
            .contains("same clock")
    );
    eprintln!(
        "real time, IMU -> nav computer (us):\n  local run, iceoryx2 hop: {hop_local}\n  \
         bridged run, nav computer's hop.imu: {hop_bridged}\n  of which: into bridge A (iceoryx2) \
         {into_bridge}\n  bridge A put -> bridge B taken (zenoh) {bridge}\n  published -> \
         republished in B {e2e}\n  alignment: {}",
        rb["latency_alignment"]
    );
    drop(b);
    for d in [da, db] {
        support::clean(d);
    }
}
