//! Introspection: `navbox export --format mcap` read back with the `mcap` crate, and
//! `navbox top` against a running real-time three-process system (its output captured, and
//! its screen under tmux), which must leave the run's own results untouched.

mod support;
use navbox_protocol::{
    Aiding, ChannelStatus, GnssPvt, Health, ImuSample, Message, NavSolution, Progress,
    TrackingEvent,
};
use navbox_runtime::record::{read_recording, recording_type};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};
use support::*;

/// The tests of this file run one at a time: each runs a system, and a lockstep run beside a
/// real-time one starves the real-time one on a 2-core machine.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Messages in a recording, read with the runtime's own reader.
fn recording_count(path: &Path) -> (usize, String) {
    fn n<T: Message>(p: &Path) -> usize {
        read_recording::<T>(p).expect("recording reads").len()
    }
    let ty = recording_type(path).expect("recording type");
    let count = match ty.as_str() {
        t if t == ImuSample::TYPE_NAME => n::<ImuSample>(path),
        t if t == GnssPvt::TYPE_NAME => n::<GnssPvt>(path),
        t if t == Aiding::TYPE_NAME => n::<Aiding>(path),
        t if t == NavSolution::TYPE_NAME => n::<NavSolution>(path),
        t if t == Health::TYPE_NAME => n::<Health>(path),
        t if t == Progress::TYPE_NAME => n::<Progress>(path),
        t if t == ChannelStatus::TYPE_NAME => n::<ChannelStatus>(path),
        t if t == TrackingEvent::TYPE_NAME => n::<TrackingEvent>(path),
        other => panic!("{}: unknown type {other}", path.display()),
    };
    (count, ty)
}

/// A three-process lockstep run exported to MCAP: every recording is a channel with its
/// type's JSON schema, every message is there once (count per channel = the recording's),
/// log times are monotone per channel and each message's JSON carries its header.
#[test]
fn mcap_export_accounts_for_every_message_of_a_run() {
    let _serial = one_at_a_time();
    let d = out_dir("mcap");
    navbox_run_ok(
        &d,
        &["--scenario", "default", "--duration-s", "3", "--seed", "7"],
    );
    let out = d.join("run.mcap");
    let o = Command::new(bin("navbox"))
        .args(["export", "--format", "mcap", "--in"])
        .arg(&d)
        .output()
        .expect("spawn navbox export");
    assert!(o.status.success(), "export failed: {}", stderr_of(&o));
    let bytes = std::fs::read(&out).expect("run.mcap written");

    let mut expected: BTreeMap<String, (usize, String)> = BTreeMap::new();
    for e in std::fs::read_dir(d.join("rec")).unwrap().flatten() {
        let p: PathBuf = e.path();
        if p.extension().is_some_and(|x| x == "nbrec") {
            let stem = p.file_stem().unwrap().to_string_lossy().to_string();
            expected.insert(format!("/navbox/{stem}"), recording_count(&p));
        }
    }
    for topic in ["/navbox/imu", "/navbox/gnss_pvt", "/navbox/gnss_tracking"] {
        assert!(expected.contains_key(topic), "the run recorded {topic}");
    }

    let summary = mcap::Summary::read(&bytes)
        .expect("summary reads")
        .expect("the file has a summary section");
    let stats = summary.stats.as_ref().expect("statistics");
    let total: usize = expected.values().map(|(n, _)| n).sum();
    assert_eq!(stats.message_count as usize, total);
    assert_eq!(summary.channels.len(), expected.len());
    for ch in summary.channels.values() {
        let (n, ty) = expected.get(&ch.topic).unwrap_or_else(|| {
            panic!(
                "channel {} is not a recording: {:?}",
                ch.topic,
                expected.keys()
            )
        });
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        assert_eq!(&schema.name, ty, "{}", ch.topic);
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(ch.message_encoding, "json");
        let js: serde_json::Value = serde_json::from_slice(&schema.data).expect("schema JSON");
        assert_eq!(js["title"], ty.as_str());
        assert!(js["properties"]["t_valid_ns"].is_object(), "{}", ch.topic);
        assert_eq!(
            // A channel without messages (an empty recording) has no count entry.
            stats
                .channel_message_counts
                .get(&ch.id)
                .copied()
                .unwrap_or(0) as usize,
            *n,
            "{}",
            ch.topic
        );
    }

    // Read every message back: counts, monotone log time, the header in the JSON.
    let mut seen: BTreeMap<String, (usize, u64)> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("messages read") {
        let m = m.expect("message reads");
        let e = seen.entry(m.channel.topic.clone()).or_insert((0, 0));
        assert!(
            m.log_time >= e.1,
            "{}: log time {} after {}",
            m.channel.topic,
            m.log_time,
            e.1
        );
        *e = (e.0 + 1, m.log_time);
        let v: serde_json::Value = serde_json::from_slice(&m.data).expect("message JSON");
        assert_eq!(v["t_valid_ns"].as_u64(), Some(m.log_time));
        assert_eq!(v["t_pub_mono_ns"].as_u64(), Some(m.publish_time));
        assert!(m.publish_time > 0, "{}: no publish time", m.channel.topic);
    }
    for (topic, (n, _)) in &expected {
        assert_eq!(seen.get(topic).map_or(0, |s| s.0), *n, "{topic}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// `navbox top --run DIR --once` until the system is up (it refuses while no process is
/// alive), bounded.
fn top_once_when_up(d: &Path) -> String {
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        let o: Output = Command::new(bin("navbox"))
            .args(["top", "--once", "--interval-s", "2", "--run"])
            .arg(d)
            .output()
            .expect("spawn navbox top");
        let text = String::from_utf8_lossy(&o.stdout).to_string();
        if o.status.success() {
            return text;
        }
        let err = stderr_of(&o);
        assert!(
            err.contains("no running navbox system"),
            "top failed otherwise: {err}"
        );
        assert!(Instant::now() < end, "the system never came up: {err}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The rows of a frame's topic table: key -> rate.
fn topic_rates(frame: &str) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    let mut in_table = false;
    for l in frame.lines() {
        if l.starts_with("topic ") {
            in_table = true;
            continue;
        }
        if in_table {
            let f: Vec<&str> = l.split_whitespace().collect();
            match (f.first(), f.get(1).and_then(|r| r.parse::<f64>().ok())) {
                (Some(k), Some(rate)) => {
                    out.insert(k.to_string(), rate);
                }
                _ => break,
            }
        }
    }
    out
}

/// What every frame of a running default-scenario system shows.
fn assert_frame_of_running_system(frame: &str) {
    let rates = topic_rates(frame);
    for key in [
        "imu",
        "gnss_pvt",
        "aiding",
        "nav_solution",
        "gnss_tracking",
        "progress_imu",
        "progress_nav",
        "progress_gnss",
    ] {
        let r = rates.get(key).copied();
        assert!(r.is_some_and(|r| r > 0.0), "{key}: rate {r:?} in\n{frame}");
    }
    // Health is 1 Hz: a window may fall between two; it has been seen. Tracking events
    // come only with events (acquisitions, losses): named.
    let health_total = frame
        .lines()
        .find(|l| l.starts_with("health "))
        .and_then(|l| l.split_whitespace().nth(6).map(str::to_string));
    assert!(
        health_total
            .as_deref()
            .and_then(|t| t.parse::<u64>().ok())
            .is_some_and(|t| t > 0),
        "health total {health_total:?}:\n{frame}"
    );
    assert!(rates.contains_key("gnss_events"), "{frame}");
    let states = [
        "acquisition",
        "pull-in",
        "tracking-unaided",
        "tracking-aided",
        "lost",
    ];
    let channel_rows: Vec<&str> = frame
        .lines()
        .filter(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            f.len() >= 3 && f[0].parse::<u32>().is_ok() && states.contains(&f[2])
        })
        .collect();
    assert!(
        channel_rows.len() >= 4,
        "channels with lock states:\n{frame}"
    );
    assert!(frame.contains("nav: mode "), "{frame}");
    for p in ["imu-frontend", "gnss-receiver", "nav-computer"] {
        let row = frame
            .lines()
            .find(|l| l.starts_with(p))
            .unwrap_or_else(|| panic!("no row for {p}:\n{frame}"));
        let f: Vec<&str> = row.split_whitespace().collect();
        assert!(f[1].parse::<u32>().is_ok(), "{p}: pid in {row}");
        assert_eq!(f[2], "alive", "{row}");
    }
}

fn tmux_available() -> bool {
    let ok = Command::new("tmux")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var("NAVBOX_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "tmux not installed (apt-get install tmux)"
        );
        eprintln!("skipped the tmux screen check: tmux not installed");
    }
    ok
}

/// A private tmux server, killed when the test ends (also when it fails).
struct TmuxServer(String);

impl Drop for TmuxServer {
    fn drop(&mut self) {
        let _ = tmux(&self.0, &["kill-server"]);
    }
}

/// tmux on a private server socket.
fn tmux(sock: &str, args: &[&str]) -> Output {
    Command::new("tmux")
        .arg("-L")
        .arg(sock)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("spawn tmux")
}

/// `navbox top` against a real-time three-process run: `--once` prints a frame naming every
/// topic with a nonzero rate, the channels with their lock states and the three processes;
/// the live view under tmux draws the same screen and leaves by itself when the system
/// stops. The run is unaffected: nothing lost, no shared memory left.
#[test]
fn top_shows_a_running_system_and_leaves_it_untouched() {
    let _serial = one_at_a_time();
    let d = out_dir("top");
    let run = navbox_spawn(
        &d,
        &[
            "--scenario",
            "default",
            "--mode",
            "realtime",
            "--duration-s",
            "12",
        ],
    );
    let launcher = run.id();
    wait_for_child(launcher, "imu-frontend", Duration::from_secs(20)).expect("imu-frontend");
    let frame = top_once_when_up(&d);
    assert_frame_of_running_system(&frame);

    let sock = format!("navbox-test-{}", std::process::id());
    let tmux_ok = tmux_available();
    let _server = TmuxServer(sock.clone());
    if tmux_ok {
        let cmd = format!(
            "{} top --interval-s 1 --run {}; echo TOP-EXIT=$?; sleep 60",
            bin("navbox").display(),
            d.display()
        );
        let o = tmux(
            &sock,
            &[
                "new-session",
                "-d",
                "-s",
                "top",
                "-x",
                "200",
                "-y",
                "80",
                &cmd,
            ],
        );
        assert!(o.status.success(), "tmux: {}", stderr_of(&o));
        // The live screen: a full frame (refreshed in place).
        let end = Instant::now() + Duration::from_secs(20);
        let screen = loop {
            let s =
                String::from_utf8_lossy(&tmux(&sock, &["capture-pane", "-p", "-t", "top"]).stdout)
                    .to_string();
            if s.contains("process ") && s.contains("nav-computer") {
                break s;
            }
            assert!(Instant::now() < end, "no frame on the screen:\n{s}");
            std::thread::sleep(Duration::from_millis(200));
        };
        assert_eq!(
            screen.matches("navbox top ").count(),
            1,
            "one frame, redrawn in place:\n{screen}"
        );
        assert_frame_of_running_system(&screen);
    }

    let out = run.wait_with_output().expect("run ends");
    assert!(out.status.success(), "the run failed: {}", stderr_of(&out));
    if tmux_ok {
        // The monitor saw the system go and left on its own, with status 0.
        let end = Instant::now() + Duration::from_secs(20);
        loop {
            let s =
                String::from_utf8_lossy(&tmux(&sock, &["capture-pane", "-p", "-t", "top"]).stdout)
                    .to_string();
            if s.contains("TOP-EXIT=") {
                assert!(s.contains("has stopped"), "{s}");
                assert!(s.contains("TOP-EXIT=0"), "{s}");
                break;
            }
            assert!(Instant::now() < end, "top did not leave:\n{s}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    // Nothing lost or rejected on any data topic. (Progress watermarks are left out: each
    // supersedes the one before, and their 64-deep queues overflow whenever a consumer is
    // starved for more than 64 ms, as happens on a loaded 2-core machine with no monitor
    // attached at all.)
    let s = summary(&d);
    for (topic, m) in get(&s, "/messages").as_object().expect("messages") {
        if topic.starts_with("progress_") {
            continue;
        }
        assert_eq!(m["seq_gaps"], 0, "{topic} lost messages: {m}");
        assert_eq!(m["rejected"], 0, "{topic}: {m}");
    }
    for topic in ["imu", "gnss_pvt", "aiding"] {
        assert_eq!(
            get(&s, &format!("/messages/{topic}/published")),
            get(&s, &format!("/messages/{topic}/received")),
            "{topic}"
        );
    }
    assert_eq!(get(&s, "/ipc/leftover_files"), 0);
    assert!(
        ipc_leftovers(launcher).is_empty(),
        "{:?}",
        ipc_leftovers(launcher)
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// With no system running, `navbox top` says so at once (no hang), whether it is pointed
/// at a finished run, at a domain that does not exist, or at nothing; and it creates
/// nothing in the domain.
#[test]
fn top_without_a_system_says_so_and_creates_nothing() {
    let _serial = one_at_a_time();
    let d = out_dir("top-none");
    navbox_run_ok(&d, &["--scenario", "static", "--duration-s", "1"]);
    let domain: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("config/nav-computer.json")).unwrap())
            .unwrap();
    let id = domain["run"]["domain"].as_str().unwrap().to_string();
    for args in [
        vec!["--run".to_string(), d.display().to_string()],
        vec!["--domain".to_string(), id.clone()],
        vec!["--domain".into(), "nbx-no-such-domain".into()],
    ] {
        let mut child = Command::new(bin("navbox"))
            .arg("top")
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn navbox top");
        let end = Instant::now() + Duration::from_secs(20);
        while child.try_wait().unwrap().is_none() {
            if Instant::now() > end {
                let _ = child.kill();
                panic!("navbox top {args:?} hung with no system running");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let o = child.wait_with_output().unwrap();
        assert!(!o.status.success(), "{args:?}");
        let err = stderr_of(&o);
        assert!(err.contains("no running navbox system"), "{args:?}: {err}");
    }
    assert!(
        !Path::new("/tmp/navbox-iox2").join(&id).exists(),
        "top created the finished run's domain"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// A system started as its systemd units start it (the installed configuration with its own
/// iceoryx2 root outside the launcher's, the epoch file, no launcher): `navbox top --run
/// <confdir>` finds it, follows an IMU front-end killed and started again (a publisher
/// restart, no gap) and leaves by itself, status 0, when the system stops.
#[test]
fn top_watches_a_system_started_from_its_installed_configuration() {
    let _serial = one_at_a_time();
    let dir = out_dir("top-units");
    let etc = dir.join("etc");
    let o = Command::new(bin("navbox"))
        .arg("install")
        .arg("--prefix")
        .arg(dir.join("usr"))
        .arg("--confdir")
        .arg(&etc)
        .args(["--scenario", "default", "--duration-s", "9"])
        .output()
        .expect("navbox install");
    assert!(o.status.success(), "navbox install: {}", stderr_of(&o));
    // A private domain, root and output directory, so tests run side by side.
    let domain = format!("u{}-top", std::process::id());
    let names = ["nav-computer", "gnss-receiver", "imu-frontend"];
    retarget_installed_configs(&etc, &dir, &domain);
    let o = Command::new(bin("navbox"))
        .args(["epoch", "--margin-s", "1", "--file"])
        .arg(dir.join("epoch"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr_of(&o));
    let start = |p: &str| {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join(format!("{p}.log")))
            .unwrap();
        Command::new(dir.join("usr/bin").join(p))
            .arg("--config")
            .arg(etc.join(format!("{p}.json")))
            .arg("--epoch-file")
            .arg(dir.join("epoch"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start the process")
    };
    let mut procs: Vec<(&str, std::process::Child)> =
        names.iter().map(|p| (*p, start(p))).collect();
    // The monitor, live, its frames on a pipe.
    let first = top_once_when_up(&etc);
    assert_frame_of_running_system(&first);
    let top = Command::new(bin("navbox"))
        .args(["top", "--interval-s", "0.5", "--run"])
        .arg(&etc)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn navbox top");
    let mut top = top;
    let mut top_out = top.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut top_out, &mut text);
        text
    });
    std::thread::sleep(Duration::from_millis(1500));
    let imu = procs.iter_mut().find(|p| p.0 == "imu-frontend").unwrap();
    imu.1.kill().unwrap();
    let _ = imu.1.wait();
    imu.1 = start("imu-frontend");
    for (p, c) in &mut procs {
        let st = c.wait().unwrap();
        assert!(
            st.success(),
            "{p} {st}: {}",
            std::fs::read_to_string(dir.join(format!("{p}.log"))).unwrap_or_default()
        );
    }
    let pid = top.id();
    let end = Instant::now() + Duration::from_secs(20);
    while top.try_wait().unwrap().is_none() {
        if Instant::now() > end {
            let _ = top.kill();
            panic!("navbox top (pid {pid}) did not leave when the system stopped");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = top.wait_with_output().unwrap();
    let text = reader.join().unwrap();
    assert!(o.status.success(), "top: {}", stderr_of(&o));
    assert!(text.contains("has stopped"), "{text}");
    // The IMU front-end's new instance: one restart, no message missed by the monitor.
    let last = text.rsplit("navbox top ").next().unwrap();
    let imu_row: Vec<&str> = last
        .lines()
        .find(|l| l.starts_with("imu "))
        .expect("imu row")
        .split_whitespace()
        .collect();
    assert_eq!(imu_row[5], "1", "imu restarts: {last}");
    let nav: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("out/proc/nav-computer.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(get(&nav, "/topics/imu/seq_gaps"), 0);
    let prefix = format!("nbx_{domain}_");
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
