//! Pipeline benchmark (not a test): prints figures measured side by side in one run.
//!
//! 1. Raw iceoryx2 one-hop latency (`navbox_runtime::hop`, the same measurement
//!    `navbox latency` runs beside the system): two threads, each with its own node in a
//!    private domain, 1 kHz `ImuSample`s published + notified, the receiver blocked on its
//!    wake listener (the same event-driven path the services use).
//! 2. The real three-process pipeline in real time (`static`, 5 s): `imu_to_nav` latency
//!    beside the raw hop, and the ratio.
//! 3. Lockstep throughput (simulated seconds per wall second) of the free-inertial
//!    `paper-hd` and of the default scenario (EKF + measurement-level receiver), each over
//!    three processes and in one process (`--in-process`), side by side.
//!
//! Run: `cargo bench -p navbox --bench pipeline`
//! (optional: `NAVBOX_BENCH_SIM_S=600` for a longer throughput run).

use navbox_common::report::LatencySummary;
use navbox_runtime::runner::ReceiveMode;
use std::path::PathBuf;
use std::process::Command;

fn raw_hop(samples: u64) -> LatencySummary {
    let stop = std::sync::atomic::AtomicBool::new(false);
    navbox_runtime::hop::raw_hop(samples, 1_000_000, ReceiveMode::Event, &stop)
        .expect("raw hop")
        .hist
        .summary()
}

fn navbox(args: &[&str], out: &std::path::Path) -> serde_json::Value {
    // Cargo builds the package's binaries before its benchmarks.
    let navbox = PathBuf::from(env!("CARGO_BIN_EXE_navbox"));
    let o = Command::new(&navbox)
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("navbox");
    assert!(
        o.status.success(),
        "navbox failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
        .expect("json")
}

fn main() {
    let sim_s: f64 = std::env::var("NAVBOX_BENCH_SIM_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(120.0);
    let tmp = tempfile::Builder::new()
        .prefix("navbox-bench-")
        .tempdir()
        .expect("temporary directory");
    let hop = raw_hop(5000);
    let rt = navbox(
        &[
            "--scenario",
            "static",
            "--mode",
            "realtime",
            "--duration-s",
            "5",
        ],
        &tmp.path().join("rt"),
    );
    // Lockstep throughput, three processes and one process, on the same scenarios.
    let mut throughput = Vec::new();
    for (label, scenario) in [
        ("free-inertial paper-hd", "paper-hd"),
        ("default (EKF + spp)", "default"),
    ] {
        for (how, extra) in [("3 processes", None), ("in process", Some("--in-process"))] {
            let mut args = vec!["--scenario", scenario, "--mode", "lockstep", "--duration-s"];
            let d = sim_s.to_string();
            args.push(&d);
            if let Some(x) = extra {
                args.push(x);
            }
            let v = navbox(
                &args,
                &tmp.path()
                    .join(format!("ls-{scenario}-{}", extra.is_some())),
            );
            throughput.push((label, how, v));
        }
    }
    let f =
        |v: &serde_json::Value, p: &str| v.pointer(p).and_then(|x| x.as_f64()).unwrap_or(f64::NAN);

    println!("navbox pipeline benchmark (one run, figures side by side)");
    println!("  one-hop latency, event-driven (us)    p50      p99    p99.9      max");
    println!(
        "    raw iceoryx2 hop (threads)      {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
        hop.p50, hop.p99, hop.p999, hop.max
    );
    for (label, key) in [
        ("imu_to_nav (3 processes, RT)", "imu_to_nav"),
        ("imu_to_aiding (t_valid -> pub)", "imu_to_aiding"),
        ("aiding_to_receiver", "aiding_to_receiver"),
        ("imu_valid_to_receiver", "imu_valid_to_receiver"),
    ] {
        let n = format!("/latency_us/{key}");
        println!(
            "    {label:<31} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
            f(&rt, &format!("{n}/p50")),
            f(&rt, &format!("{n}/p99")),
            f(&rt, &format!("{n}/p999")),
            f(&rt, &format!("{n}/max"))
        );
    }
    println!(
        "    ratio imu_to_nav / raw hop, p50: {:.2}",
        f(&rt, "/latency_us/imu_to_nav/p50") / hop.p50
    );
    for (label, how, v) in &throughput {
        println!(
            "  lockstep {label}, {how}: {:.0} s simulated in {:.2} s wall = {:.1} x real time",
            f(v, "/completed_s"),
            f(v, "/wall_s"),
            f(v, "/realtime_factor")
        );
    }
    println!(
        "  realtime IMU throughput: {:.2} Hz, deadline misses {}",
        f(&rt, "/throughput/imu_rate_hz"),
        rt.pointer("/deadline_misses/imu-frontend")
            .cloned()
            .unwrap_or_default()
    );
}
