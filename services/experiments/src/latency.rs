//! `navbox latency`: the end-to-end latency of the aiding path, stage by stage, in real time,
//! beside the raw iceoryx2 hop measured in the same run.
//!
//! For each receive mode asked for (`event`, `poll` or both, one run each) the scenario runs
//! on the three processes in real time (`navbox run` itself, with `run.receive` set), while
//! a side publisher/subscriber pair in this process ([`navbox_runtime::hop`], the same
//! payload, rate and receive mode) measures the raw one-hop latency on the same machine at
//! the same time. Every stage is a difference on one clock: the runtime's `CLOCK_MONOTONIC`
//! with the one mapping `t_mono = t0 + t_valid` every process shares, so each stage is
//! "time of validity -> this event" and stages of three processes add up along the chain.
//! The runner records the histograms (`valid_to_pub.*`, `valid_to_rx.*`, `valid_to_use.*`,
//! `hop.*`, `step`) and a per-sample trace into each process's report; this module only
//! picks them up, checks the trace (every traced sample's stamps are non-decreasing along
//! the chain) and writes the table, `latency.json` and `latency.svg`.
//!
//! Lockstep is refused: there the services run ahead of each other by design, and the same
//! histograms measure the depth of that run-ahead (queueing), not latency.

use crate::run::run;
use anyhow::Context;
use navbox_common::fsutil::write_atomic;
use navbox_common::report::{LatencyHist, LatencySummary, ProcessReport};
use navbox_common::time::Mode;
use navbox_runtime::hop::raw_hop;
use navbox_runtime::runner::ReceiveMode;
use navbox_system::launch::RunRequest;
use navbox_system::say;
use navbox_system::scenario::Scenario;
use navbox_system::supervise::Restart;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// A stage: its name in `latency.json`, the process that measures it and its key in that
/// process's report (`latency_us`). All are "time of validity -> event", us.
pub const STAGES: &[(&str, &str, &str)] = &[
    ("imu.published", "imu-frontend", "valid_to_pub.imu"),
    ("imu.nav_received", "nav-computer", "valid_to_rx.imu"),
    ("imu.prediction_done", "nav-computer", "valid_to_use.imu"),
    ("aiding.published", "nav-computer", "valid_to_pub.aiding"),
    (
        "aiding.receiver_received",
        "gnss-receiver",
        "valid_to_rx.aiding",
    ),
    ("aiding.applied", "gnss-receiver", "valid_to_use.aiding"),
    (
        "gnss_pvt.published",
        "gnss-receiver",
        "valid_to_pub.gnss_pvt",
    ),
    (
        "gnss_pvt.nav_received",
        "nav-computer",
        "valid_to_rx.gnss_pvt",
    ),
    ("gnss_pvt.fused", "nav-computer", "valid_to_use.gnss_pvt"),
];

/// Other figures of the same runs (not "since validity"): each hop (publish -> receipt,
/// us) and each service's step time; `parts` also carries the receiver's
/// `receiver.aiding_age_at_use` (its `imu_to_tracking_us`: the aiding's age at the middle of
/// the correlation interval that used it, in scenario time).
pub const PARTS: &[(&str, &str, &str)] = &[
    ("hop.imu", "nav-computer", "hop.imu"),
    ("hop.aiding", "gnss-receiver", "hop.aiding"),
    ("hop.gnss_pvt", "nav-computer", "hop.gnss_pvt"),
    ("step.imu-frontend", "imu-frontend", "step"),
    ("step.nav-computer", "nav-computer", "step"),
    ("step.gnss-receiver", "gnss-receiver", "step"),
];

/// The chains whose stamps must be non-decreasing for every traced sample.
pub const CHAINS: &[&[&str]] = &[
    &[
        "imu.published",
        "imu.nav_received",
        "imu.prediction_done",
        "aiding.published",
        "aiding.receiver_received",
        "aiding.applied",
    ],
    &[
        "gnss_pvt.published",
        "gnss_pvt.nav_received",
        "gnss_pvt.fused",
    ],
];

/// iceoryx2 hops on the path IMU -> nav computer -> receiver.
pub const HOPS_IN_PATH: u32 = 2;

/// The per-sample check of one chain.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TraceCheck {
    /// Traced samples (times of validity) with a stamp at every stage of the chain.
    pub samples: u64,
    /// Of those, samples whose stamps decrease somewhere along the chain (or precede the
    /// time of validity): 0 unless two stages used different clocks.
    pub not_monotone: u64,
    /// The first offence, in words.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_offence: Option<String>,
}

/// A target of issue 11 and how this run did.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Target {
    pub what: String,
    pub bound: f64,
    pub value: f64,
    pub met: bool,
}

/// `latency.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LatencyReport {
    pub scenario: String,
    pub duration_s: f64,
    /// What the figures are (always real-time latency: lockstep is refused).
    pub measures: String,
    pub modes: Vec<String>,
    /// `<mode>/<stage>`: time of validity -> stage, us (see [`STAGES`]).
    pub stages: BTreeMap<String, LatencySummary>,
    /// `<mode>/<part>`: hops (publish -> receipt) and step times, us (see [`PARTS`]).
    pub parts: BTreeMap<String, LatencySummary>,
    /// IMU time of validity -> the receiver's correlation interval that applied the aiding
    /// (`aiding.applied`), us. Contains the declared aiding latency `nav.aiding_delay_s`
    /// (the receiver applies aiding no earlier, by design) and the wait for the next
    /// correlation interval.
    pub end_to_end: BTreeMap<String, LatencySummary>,
    /// IMU time of validity -> the aiding taken in by the receiver
    /// (`aiding.receiver_received`), us: the path itself, without the declared hold.
    pub pipeline: BTreeMap<String, LatencySummary>,
    /// The raw iceoryx2 one-hop latency measured beside the system in the same run (same
    /// payload, rate and receive mode), us.
    pub baseline_hop: BTreeMap<String, LatencySummary>,
    /// `pipeline.p50 / (HOPS_IN_PATH x baseline_hop.p50)`: the whole path (the IMU
    /// front-end's publication, both hops, the prediction, the aiding) against the raw
    /// transport alone (1 = nothing but the hops).
    pub overhead_ratio: BTreeMap<String, f64>,
    /// `(hop.imu.p50 + hop.aiding.p50) / (HOPS_IN_PATH x baseline_hop.p50)`: the path's two
    /// hops as the system sees them (its publish path, recording, wake-up and receive path)
    /// against the raw hop: what the runtime adds to the transport itself.
    pub hop_ratio: BTreeMap<String, f64>,
    /// `<mode>`: the CPUs each process ran on (`run.cpu_affinity`, or
    /// [`default_pinning`]); empty: the scheduler's choice.
    pub cpu_affinity: BTreeMap<String, BTreeMap<String, Vec<usize>>>,
    pub hops_in_path: u32,
    /// The declared aiding-link latency of the scenario, s.
    pub aiding_delay_s: f64,
    /// `<mode>/<chain's first stage>`: the per-sample monotonicity check.
    pub trace: BTreeMap<String, TraceCheck>,
    pub targets: Vec<Target>,
    /// Cores this machine has (spinning receivers need one each).
    pub cpus: usize,
    pub notes: Vec<String>,
    /// `<mode>`: a run with processes behind a bridge (`--behind-bridge`): the bridge's
    /// hops, beside `baseline_hop` (the raw iceoryx2 hop) and `parts` (whose `hop.*` then
    /// cross the bridge). Empty without a bridge.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub bridge: BTreeMap<String, BridgeHops>,
}

/// The hops of a bridge pair in one run, per `<receiving end>/<topic>` (inbound) or
/// `<sending end>/<topic>` (outbound), us, from the ends' reports
/// (`proc/bridge-<end>.json`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BridgeHops {
    /// The processes behind the bridge.
    pub behind: Vec<String>,
    /// The sending end's put -> taken by the receiving end: the Zenoh link.
    pub link_hop: BTreeMap<String, LatencySummary>,
    /// Published by the producer (one domain) -> republished by the receiving end (the
    /// other): what a consumer behind the bridge sees on top of a local hop.
    pub published_to_republished: BTreeMap<String, LatencySummary>,
    /// Published by the producer -> taken by the sending end: the iceoryx2 hop into the
    /// bridge (one domain, one clock).
    pub into_bridge: BTreeMap<String, LatencySummary>,
    /// Per end, how the monotonic clocks of the two ends were aligned (one host: one
    /// `CLOCK_MONOTONIC`; across hosts: the offset of the bridge's own ping exchange).
    pub alignment: BTreeMap<String, String>,
}

impl BridgeHops {
    /// From the reports of the bridge ends (`navbox_bridge::bridge::BridgeReport` as JSON).
    pub fn from_reports(behind: Vec<String>, reports: &[serde_json::Value]) -> Self {
        let fig = |v: &serde_json::Value| LatencySummary {
            count: v["count"].as_u64().unwrap_or(0),
            p50: v["p50_us"].as_f64().unwrap_or(f64::NAN),
            p99: v["p99_us"].as_f64().unwrap_or(f64::NAN),
            p999: v["p999_us"].as_f64().unwrap_or(f64::NAN),
            max: v["max_us"].as_f64().unwrap_or(f64::NAN),
        };
        let mut h = BridgeHops {
            behind,
            ..Default::default()
        };
        for r in reports {
            let end = r["name"].as_str().unwrap_or("?");
            let put = |m: &mut BTreeMap<String, LatencySummary>, k: &str, v| {
                let s = fig(v);
                if s.count > 0 {
                    m.insert(format!("{end}/{k}"), s);
                }
            };
            if let Some(i) = r["inbound"].as_object() {
                for (k, t) in i {
                    put(&mut h.link_hop, k, &t["bridge_hop_us"]);
                    put(&mut h.published_to_republished, k, &t["end_to_end_us"]);
                }
            }
            if let Some(o) = r["outbound"].as_object() {
                for (k, t) in o {
                    put(&mut h.into_bridge, k, &t["local_hop_us"]);
                }
            }
            h.alignment.insert(
                end.to_string(),
                r["latency_alignment"].as_str().unwrap_or("").to_string(),
            );
        }
        h
    }
}

/// A latency measurement to do.
pub struct LatencyRequest {
    /// The scenario (its mode must be real time).
    pub scenario: Scenario,
    pub modes: Vec<ReceiveMode>,
    pub out_dir: PathBuf,
    pub bin_dir: PathBuf,
    /// Show a progress bar.
    pub progress: bool,
}

/// The text that says what lockstep latency figures are, for the refusal and the docs.
pub const LOCKSTEP_REFUSAL: &str = "navbox latency measures real time only (--mode realtime): \
     in lockstep the services run ahead of each other as far as their queues allow, so the \
     same histograms measure the depth of that run-ahead (e.g. imu_to_nav p50 4.4 ms), not \
     latency";

/// One mode's figures, gathered from its run.
struct ModeRun {
    mode: ReceiveMode,
    cpu_affinity: BTreeMap<String, Vec<usize>>,
    reports: BTreeMap<String, ProcessReport>,
    hop: LatencyHist,
    /// Behind a bridge: the processes behind it and the ends' reports.
    bridge: Option<(Vec<String>, Vec<serde_json::Value>)>,
}

/// Run the measurement; writes `latency.json` and `latency.svg` into the output directory
/// (and each mode's run into `<out>/<mode>/`). [`check`] then says whether the figures are
/// sound (every stage measured, every trace monotone).
pub fn measure(req: &LatencyRequest, term: &AtomicBool) -> anyhow::Result<LatencyReport> {
    if req.scenario.mode != Mode::Realtime {
        anyhow::bail!("{LOCKSTEP_REFUSAL}");
    }
    if req.modes.is_empty() {
        anyhow::bail!("no receive mode to measure");
    }
    let out = &req.out_dir;
    if req.scenario.run.bridge.is_some() && !navbox_system::bridged::zenoh_built() {
        anyhow::bail!(navbox_system::bridged::no_zenoh_message());
    }
    let _lock = navbox_system::outdir::prepare(out)?;
    let mut runs = Vec::with_capacity(req.modes.len());
    for (k, &mode) in req.modes.iter().enumerate() {
        let mut sc = req.scenario.clone();
        sc.run.receive = mode;
        if sc.run.cpu_affinity.is_empty() {
            sc.run.cpu_affinity = default_pinning(mode, navbox_runtime::process::online_cpus());
        }
        runs.push(run_one(req, sc, mode, k, term)?);
    }
    let report = assemble(&req.scenario, &runs)?;
    write_atomic(
        &out.join("latency.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    let svg = plot_svg(&report, &runs)?;
    write_atomic(&out.join("latency.svg"), svg.as_bytes())?;
    Ok(report)
}

/// The CPUs `navbox latency` gives each process when the scenario names none
/// (`run.cpu_affinity`). Event-driven: none (the scheduler places a woken process on an
/// idle core best). Busy-poll needs a core per spinner: the receiver on the first core and
/// the nav computer on the last; the IMU front-end, which only runs around its deadlines,
/// shares the nav computer's core on two cores (the nav computer has nothing to do until
/// the IMU has published, so they hand over instead of colliding; beside the receiver,
/// whose correlation interval ends at the same instant as each IMU sample, both would be
/// late) and gets its own core from three cores up.
pub fn default_pinning(mode: ReceiveMode, cpus: usize) -> BTreeMap<String, Vec<usize>> {
    let mut m = BTreeMap::new();
    if mode != ReceiveMode::Poll || cpus < 2 {
        return m;
    }
    let last = cpus - 1;
    m.insert("gnss-receiver".to_string(), vec![0]);
    m.insert("nav-computer".to_string(), vec![last]);
    let imu = if cpus >= 3 { last - 1 } else { last };
    m.insert("imu-frontend".to_string(), vec![imu]);
    m
}

fn run_one(
    req: &LatencyRequest,
    sc: Scenario,
    mode: ReceiveMode,
    k: usize,
    term: &AtomicBool,
) -> anyhow::Result<ModeRun> {
    let dir = mode_dir(&req.out_dir, mode);
    let duration_s = sc.duration_s;
    let cpu_affinity = sc.run.cpu_affinity.clone();
    let behind = sc.run.bridge.as_ref().map(|b| b.behind.clone());
    let samples = (duration_s * 1000.0).round().max(1.0) as u64;
    let stop = AtomicBool::new(false);
    let run_req = RunRequest {
        scenario: sc,
        out_dir: dir.clone(),
        bin_dir: req.bin_dir.clone(),
        print: false,
        in_process: false,
        restart: Restart::No,
    };
    let bar = if req.progress {
        let b = crate::progress::bar((duration_s * 10.0).round() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(&format!(
                "latency {} ({}/{}) [{{elapsed_precise}}] {{bar:40}} {{msg}}",
                mode.as_str(),
                k + 1,
                req.modes.len()
            ))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let done = AtomicBool::new(false);
    let (res, hop) = std::thread::scope(|s| {
        let hop = s.spawn(|| raw_hop(samples, 1_000_000, mode, &stop));
        let ticker = s.spawn(|| {
            let t0 = std::time::Instant::now();
            while !done.load(Ordering::Relaxed) {
                let e = t0.elapsed().as_secs_f64();
                bar.set_position(((e * 10.0) as u64).min(bar.length().unwrap_or(0)));
                bar.set_message(format!("{e:.0} / {duration_s:.0} s"));
                std::thread::sleep(std::time::Duration::from_millis(200));
            }
        });
        let res = run(&run_req, term);
        stop.store(true, Ordering::Relaxed);
        done.store(true, Ordering::Relaxed);
        let _ = ticker.join();
        let hop = hop.join();
        (res, hop)
    });
    bar.finish_and_clear();
    res.with_context(|| format!("the {} run (in {})", mode.as_str(), dir.display()))?;
    let hop = match hop {
        Ok(Ok(h)) => h,
        Ok(Err(e)) => return Err(anyhow::Error::new(e).context("the raw-hop baseline")),
        Err(_) => anyhow::bail!("the raw-hop baseline thread panicked"),
    };
    let mut reports = BTreeMap::new();
    for p in ["imu-frontend", "nav-computer", "gnss-receiver"] {
        let path = dir.join("proc").join(format!("{p}.json"));
        let text = navbox_common::fsutil::read_input_text(&path)
            .with_context(|| format!("report of {p}"))?;
        let r: ProcessReport =
            serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
        reports.insert(p.to_string(), r);
    }
    let bridge = match behind {
        Some(behind) => {
            let mut ends = Vec::new();
            for end in [navbox_system::bridged::END_A, navbox_system::bridged::END_B] {
                let path = dir.join("proc").join(format!("bridge-{end}.json"));
                let text = navbox_common::fsutil::read_input_text(&path)
                    .with_context(|| format!("report of bridge end {end}"))?;
                ends.push(
                    serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?,
                );
            }
            Some((behind, ends))
        }
        None => None,
    };
    Ok(ModeRun {
        mode,
        cpu_affinity,
        reports,
        hop: hop.hist,
        bridge,
    })
}

fn stage_of(run: &ModeRun, process: &str, key: &str) -> LatencySummary {
    run.reports
        .get(process)
        .map(|r| r.latency(key))
        .unwrap_or_default()
}

/// Check each chain of one run, sample by sample.
fn check_chain(run: &ModeRun, chain: &[&str]) -> TraceCheck {
    let traces: Vec<BTreeMap<u64, i64>> = chain
        .iter()
        .map(|name| {
            STAGES
                .iter()
                .find(|(n, _, _)| n == name)
                .and_then(|(_, p, key)| run.reports.get(*p)?.latency_trace_ns.get(*key))
                .map(|v| v.iter().copied().collect())
                .unwrap_or_default()
        })
        .collect();
    let mut c = TraceCheck::default();
    let Some(first) = traces.first() else {
        return c;
    };
    for &t in first.keys() {
        let stamps: Option<Vec<i64>> = traces.iter().map(|m| m.get(&t).copied()).collect();
        let Some(stamps) = stamps else { continue };
        c.samples += 1;
        let mut prev = (0i64, "time of validity");
        let mut bad = None;
        for (ns, name) in stamps.iter().zip(chain.iter()) {
            if *ns < prev.0 {
                bad = Some(format!(
                    "t_valid {:.3} s: {name} at +{:.1} us before {} at +{:.1} us",
                    t as f64 * 1e-9,
                    *ns as f64 * 1e-3,
                    prev.1,
                    prev.0 as f64 * 1e-3
                ));
                break;
            }
            prev = (*ns, name);
        }
        if let Some(b) = bad {
            c.not_monotone += 1;
            c.first_offence.get_or_insert(b);
        }
    }
    c
}

fn assemble(sc: &Scenario, runs: &[ModeRun]) -> anyhow::Result<LatencyReport> {
    let cpus = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let mut r = LatencyReport {
        scenario: sc.name.clone(),
        duration_s: sc.duration_s,
        measures: "latency (real time, CLOCK_MONOTONIC, one t0 mapping for every process)".into(),
        modes: runs.iter().map(|m| m.mode.as_str().to_string()).collect(),
        hops_in_path: HOPS_IN_PATH,
        aiding_delay_s: sc.nav.aiding_delay_s,
        cpus,
        ..Default::default()
    };
    for run in runs {
        let m = run.mode.as_str();
        for (name, p, key) in STAGES {
            r.stages
                .insert(format!("{m}/{name}"), stage_of(run, p, key));
        }
        for (name, p, key) in PARTS {
            let s = stage_of(run, p, key);
            if s.count > 0 {
                r.parts.insert(format!("{m}/{name}"), s);
            }
        }
        // The receiver's own figure: the aiding's age at use in scenario time (what the
        // loops extrapolate over), for comparison with `aiding.applied`.
        if let Some(age) = run
            .reports
            .get("gnss-receiver")
            .and_then(|r| r.figures.get("imu_to_tracking_us"))
            .and_then(|v| LatencySummary::deserialize(v).ok())
            .filter(|s| s.count > 0)
        {
            r.parts
                .insert(format!("{m}/receiver.aiding_age_at_use"), age);
        }
        let e2e = stage_of(run, "gnss-receiver", "valid_to_use.aiding");
        let pipe = stage_of(run, "gnss-receiver", "valid_to_rx.aiding");
        let hop = run.hop.summary();
        r.end_to_end.insert(m.to_string(), e2e);
        r.pipeline.insert(m.to_string(), pipe);
        r.baseline_hop.insert(m.to_string(), hop);
        let per_raw = |v: f64| {
            if hop.p50 > 0.0 {
                v / (HOPS_IN_PATH as f64 * hop.p50)
            } else {
                f64::NAN
            }
        };
        let ratio = per_raw(pipe.p50);
        r.overhead_ratio.insert(m.to_string(), ratio);
        let part = |k: &str| r.parts.get(&format!("{m}/{k}")).map_or(f64::NAN, |s| s.p50);
        let hops = part("hop.imu") + part("hop.aiding");
        r.hop_ratio.insert(m.to_string(), per_raw(hops));
        r.cpu_affinity
            .insert(m.to_string(), run.cpu_affinity.clone());
        if let Some((behind, ends)) = &run.bridge {
            r.bridge.insert(
                m.to_string(),
                BridgeHops::from_reports(behind.clone(), ends),
            );
        }
        for chain in CHAINS {
            r.trace
                .insert(format!("{m}/{}", chain[0]), check_chain(run, chain));
        }
        let mut target = |what: String, bound: f64, value: f64| {
            r.targets.push(Target {
                what,
                bound,
                value,
                met: value <= bound,
            });
        };
        match run.mode {
            ReceiveMode::Event => {
                target("event: end_to_end p50, us".into(), 150.0, e2e.p50);
                target("event: end_to_end p99, us".into(), 500.0, e2e.p99);
                target("event: pipeline p50, us".into(), 150.0, pipe.p50);
                target("event: pipeline p99, us".into(), 500.0, pipe.p99);
            }
            ReceiveMode::Poll => {
                target("poll: end_to_end p50, us".into(), 15.0, e2e.p50);
                target("poll: pipeline p50, us".into(), 15.0, pipe.p50);
            }
        }
        target(format!("{m}: overhead ratio"), 2.0, ratio);
    }
    r.notes.push(
        "end_to_end: the receiver takes the aiding the moment it arrives and it is in effect \
         from then on, inside the correlation interval in progress too (its NCOs are rewritten \
         mid-interval); the declared nav.aiding_delay_s is lockstep's look-ahead only. \
         pipeline stops where the aiding is in the receiver's hands"
            .to_string(),
    );
    if let Some(b) = r.bridge.values().next() {
        r.notes.push(format!(
            "behind a bridge ({}): the stages and hop.* cross it (Zenoh on loopback, two \
             bridge processes more on the same cores), so the targets, set for one iceoryx2 \
             domain, are not expected to be met; bridge.<mode> has the bridge's own hops \
             beside baseline_hop, the raw iceoryx2 hop",
            b.behind.join(", ")
        ));
    }
    if runs.iter().any(|m| m.mode == ReceiveMode::Poll) {
        r.notes.push(format!(
            "poll: the nav computer and the receiver spin on their subscribers and so does the \
             baseline's receiver; the IMU front-end spins the last {} us before each deadline. \
             On {cpus} cores they cannot all have a core: a spinner whose core is taken sees \
             its message only when it gets it back (see cpu_affinity)",
            navbox_runtime::carrier::SPIN_MARGIN_NS / 1000
        ));
    }
    Ok(r)
}

/// Refuse a report whose stages were not all measured or whose trace is not monotone.
pub fn check(r: &LatencyReport) -> anyhow::Result<()> {
    let missing: Vec<&String> = r
        .stages
        .iter()
        .filter(|(_, s)| s.count == 0)
        .map(|(k, _)| k)
        .collect();
    if !missing.is_empty() {
        anyhow::bail!(
            "stages never measured: {:?} (is the scenario's receiver and EKF in the loop?)",
            missing
        );
    }
    for (k, c) in &r.trace {
        if c.samples == 0 {
            anyhow::bail!("trace {k}: no sample was traced through the whole chain");
        }
        if c.not_monotone > 0 {
            anyhow::bail!(
                "trace {k}: {} of {} samples not monotone along the chain (first: {})",
                c.not_monotone,
                c.samples,
                c.first_offence.as_deref().unwrap_or("?")
            );
        }
    }
    Ok(())
}

/// The table: p50/p99/p99.9/max per stage and mode.
pub fn table(r: &LatencyReport) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "navbox latency: {} in real time, {} s per mode, {} cores; stages in us since the \
         time of validity (of the IMU sample; of the epoch for gnss_pvt)",
        r.scenario, r.duration_s, r.cpus
    );
    let row = |t: &mut String, name: &str, s: &LatencySummary| {
        let _ = writeln!(
            t,
            "  {name:<34} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            s.count, s.p50, s.p99, s.p999, s.max
        );
    };
    for m in &r.modes {
        let _ = writeln!(
            t,
            "  [{m}] {:<28} {:>8} {:>9} {:>9} {:>9} {:>9}",
            "stage", "count", "p50", "p99", "p99.9", "max"
        );
        for (name, _, _) in STAGES {
            if let Some(s) = r.stages.get(&format!("{m}/{name}")) {
                row(&mut t, name, s);
            }
        }
        let _ = writeln!(t, "  [{m}] publish -> receipt, step times:");
        for name in PARTS
            .iter()
            .map(|p| p.0)
            .chain(["receiver.aiding_age_at_use"])
        {
            if let Some(s) = r.parts.get(&format!("{m}/{name}")) {
                row(&mut t, name, s);
            }
        }
        if let Some(s) = r.baseline_hop.get(m) {
            row(&mut t, "raw iceoryx2 hop (same run)", s);
        }
        if let Some(b) = r.bridge.get(m) {
            let _ = writeln!(
                t,
                "  [{m}] through the bridge ({} behind it; hop.* above cross it):",
                b.behind.join(", ")
            );
            for (what, map) in [
                ("into", &b.into_bridge),
                ("link", &b.link_hop),
                ("pub->republished", &b.published_to_republished),
            ] {
                for (k, s) in map {
                    row(&mut t, &format!("bridge {what} {k}"), s);
                }
            }
            for (end, a) in &b.alignment {
                let _ = writeln!(t, "  [{m}] clocks at {end}: {a}");
            }
        }
        let _ = writeln!(
            t,
            "  [{m}] end_to_end (IMU valid -> aiding applied) p50 {:.1} us; pipeline (-> \
             receiver received) p50 {:.1} us; overhead {:.2} x {} raw hops (the two hops \
             alone {:.2} x); cpus {}",
            r.end_to_end.get(m).map_or(f64::NAN, |s| s.p50),
            r.pipeline.get(m).map_or(f64::NAN, |s| s.p50),
            r.overhead_ratio.get(m).copied().unwrap_or(f64::NAN),
            r.hops_in_path,
            r.hop_ratio.get(m).copied().unwrap_or(f64::NAN),
            match r.cpu_affinity.get(m) {
                Some(a) if !a.is_empty() => a
                    .iter()
                    .map(|(p, c)| format!("{p} {c:?}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                _ => "unpinned".to_string(),
            }
        );
    }
    for (k, c) in &r.trace {
        let _ = writeln!(
            t,
            "  trace {k}: {} samples, {} not monotone",
            c.samples, c.not_monotone
        );
    }
    for g in &r.targets {
        let _ = writeln!(
            t,
            "  target {:<32} <= {:>6.1}: {:>9.2} {}",
            g.what,
            g.bound,
            g.value,
            if g.met { "met" } else { "MISSED" }
        );
    }
    for n in &r.notes {
        let _ = writeln!(t, "  note: {n}");
    }
    t
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

/// `(1 / (1 - q), us)` of a curve; the maximum (q = 1) is drawn at `1 / (1 / count)`.
fn hdr_points(curve: &[[f64; 2]], count: u64) -> Vec<(f64, f64)> {
    let x_max = count.max(2) as f64;
    curve
        .iter()
        .map(|p| {
            let x = if p[0] >= 1.0 {
                x_max
            } else {
                (1.0 / (1.0 - p[0])).min(x_max)
            };
            (x, p[1].max(0.1))
        })
        .collect()
}

/// The HDR percentile plot: x = 1 / (1 - quantile), log (1 = p0, 100 = p99, 1000 = p99.9),
/// y = us, log.
fn plot_svg(r: &LatencyReport, runs: &[ModeRun]) -> anyhow::Result<String> {
    use plotters::prelude::*;
    let mut series: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for run in runs {
        let m = run.mode.as_str();
        for (label, p, key) in [
            (
                "end_to_end (aiding applied)",
                "gnss-receiver",
                "valid_to_use.aiding",
            ),
            (
                "pipeline (receiver received)",
                "gnss-receiver",
                "valid_to_rx.aiding",
            ),
            ("aiding published", "nav-computer", "valid_to_pub.aiding"),
            ("imu nav received", "nav-computer", "valid_to_rx.imu"),
        ] {
            let Some(rep) = run.reports.get(p) else {
                continue;
            };
            if let Some(c) = rep.latency_curves_us.get(key) {
                series.push((
                    format!("{m}: {label}"),
                    hdr_points(c, rep.latency(key).count),
                ));
            }
        }
        let h = run.hop.summary();
        series.push((
            format!("{m}: raw iceoryx2 hop"),
            hdr_points(&run.hop.curve(), h.count),
        ));
    }
    let (mut x1, mut y0, mut y1) = (10.0f64, f64::MAX, f64::MIN);
    for (_, pts) in &series {
        for &(x, y) in pts {
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if y0.is_nan() || y1.is_nan() || y0 >= y1 {
        y0 = 1.0;
        y1 = 10.0;
    }
    let colors = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (1000, 620)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let title = format!(
            "navbox latency, {} in real time ({} s per mode, {} cores)",
            r.scenario, r.duration_s, r.cpus
        );
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(
                (1.0f64..x1 * 1.2).log_scale(),
                (y0 * 0.8..y1 * 1.25).log_scale(),
            )
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("1 / (1 - quantile)   (10 = p90, 100 = p99, 1000 = p99.9)")
            .y_desc("us since time of validity (hop: since publish)")
            .draw()
            .map_err(plot_err)?;
        for (k, (name, pts)) in series.iter().enumerate() {
            let c = colors[k % colors.len()];
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
                .map_err(plot_err)?
                .label(name.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

/// Where a mode's run lives under the output directory.
pub fn mode_dir(out: &Path, mode: ReceiveMode) -> PathBuf {
    out.join(mode.as_str())
}

/// `navbox latency`: [`measure`], its table printed, then [`check`]'s verdict.
pub fn command(req: &LatencyRequest, term: &std::sync::atomic::AtomicBool) -> anyhow::Result<()> {
    let r = measure(req, term).context("navbox latency")?;
    let out = &req.out_dir;
    say!("{}", table(&r));
    say!(
        "  written {} and {}",
        out.join("latency.json").display(),
        out.join("latency.svg").display()
    );
    check(&r).context("navbox latency")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (process, report key, trace)
    type Trace<'a> = (&'a str, &'a str, Vec<(u64, i64)>);

    fn run_with_traces(traces: &[Trace]) -> ModeRun {
        let mut reports: BTreeMap<String, ProcessReport> = BTreeMap::new();
        for (p, key, t) in traces {
            reports
                .entry(p.to_string())
                .or_default()
                .latency_trace_ns
                .insert(key.to_string(), t.clone());
        }
        ModeRun {
            mode: ReceiveMode::Event,
            cpu_affinity: BTreeMap::new(),
            reports,
            hop: LatencyHist::new(),
            bridge: None,
        }
    }

    /// The bridge's hops are taken from the ends' reports by end and topic; a topic with no
    /// sample is left out, each end's alignment kept as it said.
    #[test]
    fn the_bridge_hops_come_from_the_ends_reports() {
        let fig = |n: u64, p50: f64, p99: f64| {
            serde_json::json!({"count": n, "p50_us": p50, "p99_us": p99, "p999_us": p99,
                "max_us": p99, "negative": 0})
        };
        let a = serde_json::json!({
            "name": "host-a", "latency_alignment": "host-b: same clock",
            "outbound": {"imu": {"frames_sent": 5, "local_hop_us": fig(5, 40.0, 900.0)},
                         "gnss_observables": {"frames_sent": 0, "local_hop_us": fig(0, 0.0, 0.0)}},
            "inbound": {"aiding": {"frames": 3, "bridge_hop_us": fig(3, 180.0, 3400.0),
                                   "end_to_end_us": fig(3, 330.0, 4800.0)}},
        });
        let b = serde_json::json!({
            "name": "host-b", "latency_alignment": "host-a: ping offset 12 ns",
            "outbound": {},
            "inbound": {"imu": {"frames": 5, "bridge_hop_us": fig(5, 250.0, 4300.0),
                                "end_to_end_us": fig(5, 340.0, 4500.0)}},
        });
        let h = BridgeHops::from_reports(vec!["nav-computer".into()], &[a, b]);
        assert_eq!(h.behind, ["nav-computer"]);
        assert_eq!(
            h.into_bridge.keys().collect::<Vec<_>>(),
            ["host-a/imu"],
            "a topic with no sample is left out"
        );
        assert_eq!(h.into_bridge["host-a/imu"].p99, 900.0);
        assert_eq!(h.link_hop["host-b/imu"].p50, 250.0);
        assert_eq!(h.link_hop["host-a/aiding"].count, 3);
        assert_eq!(h.published_to_republished["host-b/imu"].p99, 4500.0);
        assert_eq!(h.alignment["host-b"], "host-a: ping offset 12 ns");
        assert_eq!(h.alignment["host-a"], "host-b: same clock");
    }

    #[test]
    fn the_trace_check_finds_a_stage_stamped_on_another_clock() {
        let chain = CHAINS[1];
        let good = run_with_traces(&[
            (
                "gnss-receiver",
                "valid_to_pub.gnss_pvt",
                vec![(0, 10), (100, 12)],
            ),
            (
                "nav-computer",
                "valid_to_rx.gnss_pvt",
                vec![(0, 40), (100, 40)],
            ),
            (
                "nav-computer",
                "valid_to_use.gnss_pvt",
                vec![(0, 90), (100, 41)],
            ),
        ]);
        let c = check_chain(&good, chain);
        assert_eq!((c.samples, c.not_monotone), (2, 0), "{c:?}");
        // The second sample is received before it was published; a sample missing a stage
        // is not counted.
        let bad = run_with_traces(&[
            (
                "gnss-receiver",
                "valid_to_pub.gnss_pvt",
                vec![(0, 10), (100, 50), (200, 1)],
            ),
            (
                "nav-computer",
                "valid_to_rx.gnss_pvt",
                vec![(0, 40), (100, 40)],
            ),
            (
                "nav-computer",
                "valid_to_use.gnss_pvt",
                vec![(0, 90), (100, 41)],
            ),
        ]);
        let c = check_chain(&bad, chain);
        assert_eq!((c.samples, c.not_monotone), (2, 1), "{c:?}");
        assert!(
            c.first_offence
                .unwrap()
                .contains("before gnss_pvt.published")
        );
        // A stamp before the time of validity itself.
        let early = run_with_traces(&[
            ("gnss-receiver", "valid_to_pub.gnss_pvt", vec![(0, -5)]),
            ("nav-computer", "valid_to_rx.gnss_pvt", vec![(0, 40)]),
            ("nav-computer", "valid_to_use.gnss_pvt", vec![(0, 90)]),
        ]);
        assert_eq!(check_chain(&early, chain).not_monotone, 1);
    }

    #[test]
    fn hdr_points_put_the_maximum_at_the_count() {
        let p = hdr_points(&[[0.0, 1.0], [0.5, 2.0], [0.99, 5.0], [1.0, 9.0]], 1000);
        assert_eq!(p[0], (1.0, 1.0));
        assert!((p[1].0 - 2.0).abs() < 1e-9);
        assert!((p[2].0 - 100.0).abs() < 1e-6);
        assert_eq!(p[3], (1000.0, 9.0));
    }
}
