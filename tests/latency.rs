//! `navbox latency`: a short real-time run in both receive modes (the real binaries over
//! iceoryx2). No wall-clock figure is asserted (the machine's load decides those); what is
//! asserted is the structure: every stage measured, percentiles ordered, each traced
//! sample's stamps non-decreasing along the chain (one clock across three processes), the
//! baseline measured in the same run, the plot written; and that lockstep is refused.

mod support;
use navbox_experiments::latency::{CHAINS, STAGES};
use std::process::Command;
use support::*;

fn navbox_latency(out: &std::path::Path, args: &[&str]) -> std::process::Output {
    Command::new(bin("navbox"))
        .arg("latency")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("spawn navbox")
}

fn summary_ok(v: &serde_json::Value, what: &str) {
    let f = |k: &str| {
        v.get(k)
            .and_then(|x| x.as_f64())
            .unwrap_or_else(|| panic!("{what}.{k} missing in {v}"))
    };
    assert!(f("count") > 0.0, "{what}: {v}");
    let (p50, p99, p999, max) = (f("p50"), f("p99"), f("p999"), f("max"));
    assert!(
        0.0 <= p50 && p50 <= p99 && p99 <= p999 && p999 <= max,
        "{what}: {v}"
    );
}

#[test]
fn latency_both_modes_every_stage_measured_and_monotone() {
    let d = out_dir("latency");
    let o = navbox_latency(
        &d,
        &[
            "--scenario",
            "default",
            "--duration-s",
            "3",
            "--receive",
            "both",
        ],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "navbox latency failed: {}\n{stdout}",
        stderr_of(&o)
    );
    let text = std::fs::read_to_string(d.join("latency.json")).expect("latency.json");
    let j: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert_eq!(j["modes"], serde_json::json!(["event", "poll"]));
    let stages = j["stages"].as_object().expect("stages");
    for mode in ["event", "poll"] {
        for stage in [
            "imu.published",
            "imu.nav_received",
            "imu.prediction_done",
            "aiding.published",
            "aiding.receiver_received",
            "aiding.applied",
            "gnss_pvt.published",
            "gnss_pvt.nav_received",
            "gnss_pvt.fused",
        ] {
            let k = format!("{mode}/{stage}");
            summary_ok(&stages[&k], &k);
        }
        // (Percentiles of different stages are of different sample sets, every IMU
        // sample against every tenth for the aiding, so they need not be ordered; the
        // per-sample trace below is the monotonicity check.)
        for k in ["end_to_end", "pipeline", "baseline_hop"] {
            summary_ok(&j[k][mode], &format!("{k}.{mode}"));
        }
        assert_eq!(
            j["end_to_end"][mode],
            stages[&format!("{mode}/aiding.applied")]
        );
        // Applied after received, for the same samples (the aiding messages).
        assert!(
            j["end_to_end"][mode]["p50"].as_f64().unwrap()
                >= j["pipeline"][mode]["p50"].as_f64().unwrap()
        );
        let ratio = j["overhead_ratio"][mode].as_f64().expect("ratio");
        assert!(ratio.is_finite() && ratio > 0.0, "{ratio}");
        for chain in ["imu.published", "gnss_pvt.published"] {
            let t = &j["trace"][format!("{mode}/{chain}")];
            assert!(t["samples"].as_u64().unwrap() >= 10, "{mode}/{chain}: {t}");
            assert_eq!(t["not_monotone"], 0, "{mode}/{chain}: {t}");
        }
        // Each mode ran as its own run, with its receive mode in its scenario.
        let sc = std::fs::read_to_string(d.join(mode).join("scenario.toml")).unwrap();
        assert!(sc.contains(&format!("receive = \"{mode}\"")), "{sc}");
    }
    let svg = std::fs::read_to_string(d.join("latency.svg")).expect("latency.svg");
    assert!(svg.starts_with("<svg") && svg.contains("raw iceoryx2 hop"));
    assert!(stdout.contains("aiding.applied") && stdout.contains("p99.9"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn latency_refuses_lockstep_and_says_why() {
    let d = out_dir("latency-lockstep");
    let o = navbox_latency(&d, &["--scenario", "static", "--mode", "lockstep"]);
    assert!(!o.status.success());
    let e = stderr_of(&o);
    assert!(
        e.contains("real time only") && e.contains("run-ahead"),
        "{e}"
    );
    assert!(!d.join("latency.json").exists());
    let _ = std::fs::remove_dir_all(&d);
}

/// The stage accounting itself, deterministic: the system in one process in real time on a
/// manual clock (time moves only when every service waits for a deadline, so computation
/// takes no time). Every stage is then exactly its declared hold: 0 for publication,
/// receipt and application of the aiding (real time applies it the moment it arrives; the
/// declared aiding-link latency is lockstep's look-ahead only), the receiver's output delay
/// for the PVT's publication, receipt and fusion. A stage stamped at the wrong event (receipt instead of
/// use, a held PVT stamped when computed instead of when released) or on another mapping
/// gives other values. (Step time is zero here, so "before" and "after" a step look the
/// same; the step time is its own figure, `step`.)
#[test]
fn on_a_manual_clock_each_stage_is_exactly_its_declared_hold() {
    let sc = navbox_system::scenario::load(
        "default",
        &["duration_s=2".into(), "mode=\"realtime\"".into()],
    )
    .unwrap();
    let d_out_us = sc.gnss.output_delay_s * 1e6;
    assert!(d_out_us > 0.0 && sc.nav.aiding_delay_s > 0.0);
    let run = navbox_system::inproc::run_in_process(&sc).unwrap();
    let expected = |stage: &str| match stage {
        s if s.starts_with("gnss_pvt.") => d_out_us,
        _ => 0.0,
    };
    for (stage, process, key) in STAGES {
        let r = run.report(process).unwrap();
        let s = r.latency(key);
        assert!(s.count > 0, "{stage}: {s:?}");
        let want = expected(stage);
        // HDR: 3 significant digits.
        for v in [s.p50, s.p99, s.max] {
            assert!(
                (v - want).abs() <= want * 1e-3 + 1e-9,
                "{stage}: {s:?}, want {want} us"
            );
        }
        // Curve and trace beside the summary.
        let c = &r.latency_curves_us[*key];
        assert_eq!(c.last().unwrap()[1], s.max, "{stage}");
        let t = &r.latency_trace_ns[*key];
        assert!(!t.is_empty(), "{stage}");
        for (tv, ns) in t {
            assert!(tv.is_multiple_of(navbox_common::report::LATENCY_TRACE_PERIOD_NS));
            assert_eq!(*ns as f64, want * 1e3, "{stage} at {tv}");
        }
    }
    // Every chain's stages exist for the same traced samples.
    for chain in CHAINS {
        let (_, p, k) = STAGES.iter().find(|(n, _, _)| *n == chain[0]).unwrap();
        let first: Vec<u64> = run.report(p).unwrap().latency_trace_ns[*k]
            .iter()
            .map(|x| x.0)
            .collect();
        assert!(first.len() >= 10, "{chain:?}");
    }
    // Each service's step time is measured too (in every mode).
    for p in ["imu-frontend", "nav-computer", "gnss-receiver"] {
        assert!(run.report(p).unwrap().latency("step").count > 0, "{p}");
    }
}
