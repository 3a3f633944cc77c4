//! The deployment: `navbox install` lays out binaries, units and configurations that
//! `systemd-analyze verify` accepts, and the processes run as systemd starts them (from
//! their installed configurations and the epoch file, telling a notification socket
//! `READY=1`, `STATUS=` and `WATCHDOG=1`), a process restarted by hand rejoining.
//! No systemd is needed to run these (no unit is started): `systemd-analyze` is, and CI
//! installs it; elsewhere its check says "skipped".

mod support;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use support::*;

const UNITS: [&str; 5] = [
    "navbox.target",
    "navbox-epoch.service",
    "navbox-nav-computer.service",
    "navbox-gnss-receiver.service",
    "navbox-imu-frontend.service",
];
const PROCESSES: [&str; 3] = ["nav-computer", "gnss-receiver", "imu-frontend"];

fn install(prefix: &Path, confdir: &Path, extra: &[&str]) {
    let o = Command::new(bin("navbox"))
        .arg("install")
        .arg("--prefix")
        .arg(prefix)
        .arg("--confdir")
        .arg(confdir)
        .args(extra)
        .output()
        .expect("navbox install");
    assert!(o.status.success(), "navbox install: {}", stderr_of(&o));
}

/// `navbox install --prefix DIR`: everything under DIR, the units naming the installed
/// binaries and configurations; `systemd-analyze verify` passes on every unit with nothing
/// to say (it exits 0 on unknown keys too, so its output must be empty).
#[test]
fn install_lays_out_units_that_systemd_analyze_verifies() {
    let d = out_dir("install");
    let prefix = d.join("usr");
    let confdir = d.join("etc/navbox");
    install(
        &prefix,
        &confdir,
        &["--scenario", "static", "--duration-s", "3600"],
    );
    for b in ["navbox", "imu-frontend", "gnss-receiver", "nav-computer"] {
        let p = prefix.join("bin").join(b);
        let mode =
            std::os::unix::fs::PermissionsExt::mode(&std::fs::metadata(&p).unwrap().permissions());
        assert_eq!(mode & 0o111, 0o111, "{} not executable", p.display());
    }
    let unitdir = prefix.join("lib/systemd/system");
    for u in UNITS {
        let text = std::fs::read_to_string(unitdir.join(u)).unwrap();
        assert!(!text.contains('@'), "{u}: a placeholder is left");
        if let Some(p) = PROCESSES
            .iter()
            .find(|p| u == format!("navbox-{p}.service"))
        {
            let exec = format!(
                "ExecStart={}/{p} --config {}/{p}.json --epoch-file /run/navbox/epoch",
                prefix.join("bin").display(),
                confdir.display()
            );
            assert!(text.contains(&exec), "{u}: {text}");
        }
    }
    assert!(prefix.join("lib/sysusers.d/navbox.conf").is_file());
    assert!(prefix.join("share/doc/navbox/README.md").is_file());
    assert!(prefix.join("share/doc/navbox/docs/operations.md").is_file());
    // The per-process configurations: real time, the deployment's domain, its iceoryx2
    // root outside /tmp, its state directory.
    for p in PROCESSES {
        let text = std::fs::read_to_string(confdir.join(format!("{p}.json"))).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(get(&v, "/run/mode"), "realtime");
        assert_eq!(get(&v, "/run/domain"), "navbox");
        assert_eq!(get(&v, "/run/ipc_root"), "/run/navbox/iox2");
        assert_eq!(get(&v, "/run/out_dir"), "/var/lib/navbox");
        assert_eq!(get(&v, "/run/duration_s"), 3600.0);
    }
    // DESTDIR-style: staged elsewhere, the paths inside still name the prefix.
    let stage = d.join("stage");
    let o = Command::new(bin("navbox"))
        .args([
            "install",
            "--prefix",
            "/opt/navbox",
            "--scenario",
            "static",
            "--destdir",
        ])
        .arg(&stage)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    let staged = std::fs::read_to_string(
        stage.join("opt/navbox/lib/systemd/system/navbox-imu-frontend.service"),
    )
    .unwrap();
    assert!(staged.contains(
        "ExecStart=/opt/navbox/bin/imu-frontend --config /opt/navbox/etc/navbox/imu-frontend.json"
    ));
    assert!(
        stage
            .join("opt/navbox/etc/navbox/nav-computer.json")
            .is_file()
    );

    match Command::new("systemd-analyze").arg("--version").output() {
        Ok(o) if o.status.success() => {}
        _ => {
            assert!(
                std::env::var("NAVBOX_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
                "systemd-analyze not installed (apt-get install systemd)"
            );
            eprintln!("skipped: systemd-analyze not installed (apt-get install systemd)");
            return;
        }
    }
    for u in UNITS {
        let o = Command::new("systemd-analyze")
            .arg("verify")
            .arg(unitdir.join(u))
            .output()
            .expect("systemd-analyze");
        let said = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(o.status.success() && said.trim().is_empty(), "{u}: {said}");
    }
}

/// What one notification socket received, line by line.
fn listen(sock: UnixDatagram) -> std::thread::JoinHandle<Vec<String>> {
    std::thread::spawn(move || {
        let _ = sock.set_read_timeout(Some(Duration::from_millis(200)));
        let mut lines = Vec::new();
        let mut buf = [0u8; 4096];
        let mut quiet_since = Instant::now();
        loop {
            match sock.recv(&mut buf) {
                Ok(n) => {
                    quiet_since = Instant::now();
                    let text = String::from_utf8_lossy(&buf[..n]).to_string();
                    let stop = text.contains("STOPPING=1");
                    lines.extend(text.lines().map(str::to_string));
                    if stop {
                        return lines;
                    }
                }
                Err(_) if quiet_since.elapsed() > Duration::from_secs(5) => return lines,
                Err(_) => {}
            }
        }
    })
}

struct Hand {
    dir: TestDir,
    domain: String,
}

impl Hand {
    /// Installed configurations, moved to a private domain and directories for the test.
    fn new(test: &str, duration_s: &str) -> Hand {
        let dir = out_dir(test);
        let domain = format!("t{}-{test}", std::process::id());
        install(
            &dir.join("usr"),
            &dir.join("etc"),
            &[
                "--scenario",
                "static",
                "--duration-s",
                duration_s,
                "--set",
                "nav.filter=\"ekf\"",
            ],
        );
        retarget_installed_configs(&dir.join("etc"), &dir, &domain);
        std::fs::create_dir_all(dir.join("logs")).unwrap();
        Hand { dir, domain }
    }

    fn epoch(&self, margin_s: &str) {
        let o = Command::new(bin("navbox"))
            .args(["epoch", "--margin-s", margin_s, "--file"])
            .arg(self.dir.join("epoch"))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr_of(&o));
    }

    /// Start `p` as its unit does (installed binary, --config, --epoch-file, no stdin),
    /// with a notification socket and a 1 s watchdog; returns it and its listener.
    fn start(&self, p: &str, run: u32) -> (Child, std::thread::JoinHandle<Vec<String>>) {
        let sock_path = self.dir.join(format!("{p}-{run}.sock"));
        let sock = UnixDatagram::bind(&sock_path).expect("notification socket");
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join("logs").join(format!("{p}.log")))
            .unwrap();
        let child = Command::new(self.dir.join("usr/bin").join(p))
            .arg("--config")
            .arg(self.dir.join("etc").join(format!("{p}.json")))
            .arg("--epoch-file")
            .arg(self.dir.join("epoch"))
            .env("NOTIFY_SOCKET", &sock_path)
            .env("WATCHDOG_USEC", "1000000")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start the process");
        (child, listen(sock))
    }

    fn log(&self, p: &str) -> String {
        std::fs::read_to_string(self.dir.join("logs").join(format!("{p}.log"))).unwrap()
    }
}

impl Drop for Hand {
    /// The domain's shared memory goes with the test (the launcher does this for its runs).
    fn drop(&mut self) {
        let prefix = format!("nbx_{}_", self.domain);
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        let _ = std::fs::remove_dir_all(self.dir.join("iox2"));
    }
}

/// The three processes started as their units start them, without the launcher: each
/// reads its installed configuration and the epoch file, says `READY=1` with a `STATUS=`
/// line, pings `WATCHDOG=1` from its loop (every 0.5 s for a 1 s `WatchdogSec`), says
/// whether its memory is locked, and ends with `STOPPING=1`. The IMU front-end, killed and
/// started again by hand (as `Restart=on-failure` would), rejoins: it finds time 0 passed.
#[test]
fn processes_started_as_units_notify_ping_the_watchdog_and_rejoin() {
    let h = Hand::new("hand", "6");
    h.epoch("1");
    let mut running: Vec<(String, Child, std::thread::JoinHandle<Vec<String>>)> = Vec::new();
    for p in PROCESSES {
        let (c, l) = h.start(p, 0);
        running.push((p.to_string(), c, l));
    }
    std::thread::sleep(Duration::from_millis(2500));
    let imu = running.iter_mut().find(|r| r.0 == "imu-frontend").unwrap();
    imu.1.kill().unwrap();
    let _ = imu.1.wait();
    let (c, l) = h.start("imu-frontend", 1);
    let first_imu = std::mem::replace(&mut imu.1, c);
    let first_imu_notes = std::mem::replace(&mut imu.2, l);
    drop(first_imu);
    for (p, c, _) in &mut running {
        let st = c.wait().unwrap();
        assert!(st.success(), "{p} {st}: {}", h.log(p));
    }
    let first = first_imu_notes.join().unwrap();
    assert!(first.iter().any(|l| l == "READY=1"), "{first:?}");
    for (p, _, notes) in running {
        let lines = notes.join().unwrap();
        assert!(lines.iter().any(|l| l == "READY=1"), "{p}: {lines:?}");
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with("STATUS=running (realtime)")),
            "{p}: {lines:?}"
        );
        let pings = lines.iter().filter(|l| *l == "WATCHDOG=1").count();
        assert!(pings >= 2, "{p}: {pings} watchdog pings: {lines:?}");
        assert!(lines.iter().any(|l| l == "STOPPING=1"), "{p}: {lines:?}");
        let log = h.log(&p);
        assert!(
            log.contains("memory locked") || log.contains("memory not locked"),
            "{p}: {log}"
        );
        if p == "imu-frontend" {
            assert!(
                lines
                    .iter()
                    .any(|l| l.starts_with("STATUS=running (realtime): rejoined at")),
                "{lines:?}"
            );
            assert!(log.contains("restarted into a running system"), "{log}");
        }
    }
    // The nav computer saw one IMU restart and no gap.
    let nav: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(h.dir.join("out/proc/nav-computer.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(get(&nav, "/topics/imu/restarts"), 1);
    assert_eq!(get(&nav, "/topics/imu/seq_gaps"), 0);
    assert_eq!(get(&nav, "/figures/imu_restarts"), 1);
}

/// An epoch file of another boot, or none, is refused with what to do.
#[test]
fn a_missing_or_foreign_epoch_is_refused_naming_the_file() {
    let h = Hand::new("epoch", "2");
    let (mut c, _) = h.start("imu-frontend", 0);
    assert!(!c.wait().unwrap().success());
    assert!(
        h.log("imu-frontend").contains("navbox epoch"),
        "{}",
        h.log("imu-frontend")
    );
    std::fs::write(h.dir.join("epoch"), "123 not-this-boot\n").unwrap();
    let (mut c, _) = h.start("imu-frontend", 1);
    assert!(!c.wait().unwrap().success());
    assert!(
        h.log("imu-frontend").contains("another boot"),
        "{}",
        h.log("imu-frontend")
    );
}
