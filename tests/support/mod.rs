//! Helpers of the multi-process end-to-end tests: the real binaries (the ones cargo built
//! for this test run, never a stale copy), `navbox` into a private output directory, its
//! summary, its children, and the shared-memory leftovers of its iceoryx2 domain.
//!
//! Every `navbox run` creates its own iceoryx2 domain (prefix `nbx_r<launcher pid>-...`),
//! so tests run in parallel without seeing each other.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Path of one of the binaries. Cargo builds every binary of the `navbox` package (the
/// launcher and the three services) before this test and names them here, so the test runs
/// exactly the code of this build.
pub fn bin(name: &str) -> PathBuf {
    PathBuf::from(match name {
        "navbox" => env!("CARGO_BIN_EXE_navbox"),
        "imu-frontend" => env!("CARGO_BIN_EXE_imu-frontend"),
        "gnss-receiver" => env!("CARGO_BIN_EXE_gnss-receiver"),
        "nav-computer" => env!("CARGO_BIN_EXE_nav-computer"),
        other => panic!("no binary {other}"),
    })
}

mod test_dir;
pub use test_dir::{TestDir, test_dir};

/// A fresh, empty output directory for one test.
pub fn out_dir(test: &str) -> TestDir {
    test_dir(&format!("e2e-{test}"))
}

/// A fresh directory for a test's input files (never the run's `--out`, which navbox owns).
pub fn input_dir(test: &str) -> TestDir {
    out_dir(&format!("{test}-input"))
}

/// `navbox run <args> --out <dir>`, waited for.
pub fn navbox_run(out: &Path, args: &[&str]) -> Output {
    Command::new(bin("navbox"))
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("spawn navbox")
}

/// `navbox run <args> --out <dir>`, which must succeed; its `summary.json`.
pub fn navbox_run_ok(out: &Path, args: &[&str]) -> serde_json::Value {
    let o = navbox_run(out, args);
    assert!(
        o.status.success(),
        "navbox run {args:?} failed: {}",
        stderr_of(&o)
    );
    summary(out)
}

/// `navbox run ...` started in the background.
pub fn navbox_spawn(out: &Path, args: &[&str]) -> Child {
    Command::new(bin("navbox"))
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn navbox")
}

pub fn summary(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json parses")
}

pub fn get<'a>(v: &'a serde_json::Value, pointer: &str) -> &'a serde_json::Value {
    v.pointer(pointer)
        .unwrap_or_else(|| panic!("summary has no {pointer}"))
}

pub fn f64_at(v: &serde_json::Value, pointer: &str) -> f64 {
    get(v, pointer)
        .as_f64()
        .unwrap_or_else(|| panic!("{pointer} is not a number"))
}

/// Children of `pid` with the given command name (from /proc).
pub fn children_named(pid: u32, name: &str) -> Vec<u32> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/proc") {
        for e in rd.flatten() {
            let Ok(child) = e.file_name().to_string_lossy().parse::<u32>() else {
                continue;
            };
            let Ok(stat) = std::fs::read_to_string(format!("/proc/{child}/stat")) else {
                continue;
            };
            // pid (comm) state ppid ...
            let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else {
                continue;
            };
            let comm = &stat[open + 1..close];
            let ppid = stat[close + 2..]
                .split(' ')
                .nth(1)
                .and_then(|s| s.parse::<u32>().ok());
            if ppid == Some(pid) && name.starts_with(comm) {
                out.push(child);
            }
        }
    }
    out
}

/// Wait until `pid` has a child named `name`; returns its pid.
pub fn wait_for_child(pid: u32, name: &str, timeout: Duration) -> Option<u32> {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if let Some(c) = children_named(pid, name).first() {
            return Some(*c);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// Files of the iceoryx2 domain of launcher `pid` still present (in /dev/shm and under the
/// domain root directory).
pub fn ipc_leftovers(launcher_pid: u32) -> Vec<PathBuf> {
    let shm_prefix = format!("nbx_r{launcher_pid}-");
    let root_prefix = format!("r{launcher_pid}-");
    let mut out = Vec::new();
    for (dir, prefix) in [
        ("/dev/shm", &shm_prefix),
        ("/tmp/navbox-iox2", &root_prefix),
    ] {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(prefix.as_str()) {
                    out.push(e.path());
                }
            }
        }
    }
    out
}

pub fn send_signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a process this test started.
    unsafe { libc::kill(pid as i32, sig) };
}

pub fn stderr_of(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// RTKLIB `rnx2rtkp` single-point solution of an observation + navigation file pair with
/// settings comparable to navbox's solver (L1, broadcast ionosphere, Saastamoinen, 10 deg
/// mask, GPS): `(tow in 0.1 s, ECEF x/y/z m)` per epoch. `None` if rnx2rtkp is not
/// installed, which fails instead when `NAVBOX_REQUIRE_EXTERNAL=1` (CI).
pub fn rnx2rtkp_spp(obs: &Path, nav: &Path, work: &Path) -> Option<Vec<(i64, [f64; 3])>> {
    if Command::new("rnx2rtkp").arg("-?").output().is_err() {
        assert!(
            std::env::var("NAVBOX_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "rnx2rtkp not installed (apt-get install rtklib)"
        );
        eprintln!("skipped: rnx2rtkp not installed");
        return None;
    }
    let conf = work.join("spp.conf");
    std::fs::write(
        &conf,
        "pos1-posmode=single\npos1-frequency=l1\npos1-elmask=10\npos1-ionoopt=brdc\n\
         pos1-tropopt=saas\npos1-navsys=1\npos1-sateph=brdc\nout-solformat=xyz\nout-timeform=tow\n",
    )
    .expect("write rnx2rtkp config");
    let pos = work.join("rtk.pos");
    let st = Command::new("rnx2rtkp")
        .arg("-k")
        .arg(&conf)
        .arg("-o")
        .arg(&pos)
        .arg(obs)
        .arg(nav)
        .output()
        .expect("run rnx2rtkp");
    assert!(
        st.status.success(),
        "rnx2rtkp: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    let text = std::fs::read_to_string(&pos).expect("rnx2rtkp output");
    Some(
        text.lines()
            .filter(|l| !l.starts_with('%') && !l.trim().is_empty())
            .filter_map(|l| {
                let f: Vec<f64> = l
                    .split_whitespace()
                    .take(5)
                    .filter_map(|x| x.parse().ok())
                    .collect();
                (f.len() == 5).then(|| ((f[1] * 10.0).round() as i64, [f[2], f[3], f[4]]))
            })
            .collect(),
    )
}

/// `navbox run <args>` must fail, and its stderr must contain every one of `needles`.
pub fn assert_run_refused(out: &Path, args: &[&str], needles: &[&str]) {
    let o = navbox_run(out, args);
    assert!(!o.status.success(), "navbox accepted {args:?}");
    let err = stderr_of(&o);
    for n in needles {
        assert!(err.contains(n), "stderr lacks {n:?}: {err}");
    }
}

/// Point the per-process configs `navbox install` wrote under `etc` at a private iceoryx2
/// domain, root and output directory below `dir`, so that tests of installed systems run
/// side by side.
pub fn retarget_installed_configs(etc: &Path, dir: &Path, domain: &str) {
    for p in ["nav-computer", "gnss-receiver", "imu-frontend"] {
        let f = etc.join(format!("{p}.json"));
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
        v["run"]["domain"] = domain.into();
        v["run"]["out_dir"] = dir.join("out").display().to_string().into();
        v["run"]["ipc_root"] = dir.join("iox2").display().to_string().into();
        std::fs::write(&f, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }
}
