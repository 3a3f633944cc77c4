//! What every navbox service process shares: its run parameters, the start handshake with
//! the launcher, latency histograms and the end-of-run report file.

use crate::time::{Mode, MonoNs};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

/// Run parameters every service receives from the launcher (part of its config file).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub scenario: String,
    pub seed: u64,
    pub mode: Mode,
    pub duration_s: f64,
    /// GPS week and time of week of scenario time 0.
    pub start_gps_week: u32,
    pub start_gps_tow_s: f64,
    /// iceoryx2 domain id (see `transport::Domain`).
    pub domain: String,
    /// Run output directory (recordings go to `<out>/rec`, reports to `<out>/proc`).
    pub out_dir: PathBuf,
    /// How long (wall time) a process waits for a peer before checking whether it is alive,
    /// and failing if it is dead or stays silent, s.
    pub peer_timeout_s: f64,
}

impl RunConfig {
    pub fn rec_dir(&self) -> PathBuf {
        self.out_dir.join("rec")
    }
    pub fn proc_dir(&self) -> PathBuf {
        self.out_dir.join("proc")
    }
}

/// Start handshake on stdin/stdout: the service prints `READY` once all its ports exist, then
/// waits for `START <t0_mono_ns>` from the launcher. Returns `t0_mono_ns`: the monotonic time of
/// scenario time 0 (used in real time; in lockstep only for reference).
pub fn handshake() -> std::io::Result<MonoNs> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "READY")?;
    out.flush()?;
    let mut line = String::new();
    let n = std::io::stdin().lock().read_line(&mut line)?;
    if n == 0 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            "launcher closed stdin before START",
        ));
    }
    let t0 = line
        .trim()
        .strip_prefix("START ")
        .and_then(|v| v.parse::<u64>().ok())
        .ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("expected `START <t0_mono_ns>`, got {line:?}"),
            )
        })?;
    Ok(t0)
}

/// Percentiles of a latency distribution, microseconds.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct LatencySummary {
    pub count: u64,
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// A latency histogram (1 ns .. 100 s, 3 significant digits), recorded in ns.
pub struct LatencyHist {
    h: hdrhistogram::Histogram<u64>,
}

impl Default for LatencyHist {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHist {
    pub fn new() -> Self {
        // Bounds are constants that hdrhistogram accepts.
        let h = hdrhistogram::Histogram::new_with_bounds(1, 100_000_000_000, 3)
            .expect("valid histogram bounds");
        LatencyHist { h }
    }
    /// Record a latency, ns. Negative differences (clock mapping of another process) are
    /// recorded as 0 and values above the range saturate.
    pub fn record_ns(&mut self, ns: i64) {
        self.h.saturating_record(ns.max(0) as u64);
    }
    pub fn summary(&self) -> LatencySummary {
        if self.h.is_empty() {
            return LatencySummary::default();
        }
        let us = |v: u64| v as f64 / 1000.0;
        LatencySummary {
            count: self.h.len(),
            p50: us(self.h.value_at_quantile(0.5)),
            p99: us(self.h.value_at_quantile(0.99)),
            p999: us(self.h.value_at_quantile(0.999)),
            max: us(self.h.max()),
        }
    }
}

/// Counters of one topic as seen by one process.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct TopicCounters {
    pub published: u64,
    pub received: u64,
    pub seq_gaps: u64,
    pub rejected: u64,
}

/// What a service writes to `<out>/proc/<process>.json` when it stops.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ProcessReport {
    pub process: String,
    /// `ok`, or the error that stopped it.
    pub outcome: String,
    /// Per topic key: what this process published and/or received.
    pub topics: BTreeMap<String, TopicCounters>,
    pub latency_us: BTreeMap<String, LatencySummary>,
    pub deadline_misses: u64,
    /// Scenario time this process completed, s.
    pub completed_s: f64,
    pub wall_s: f64,
    pub cpu_s: f64,
    pub max_rss_kb: u64,
    /// Service-specific figures (counts by reason, states, ...).
    pub extra: BTreeMap<String, f64>,
}

impl ProcessReport {
    pub fn topic(&mut self, key: &str) -> &mut TopicCounters {
        self.topics.entry(key.to_string()).or_default()
    }

    /// Write atomically (temp file + rename).
    pub fn write(&self, proc_dir: &Path) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(proc_dir)?;
        let path = proc_dir.join(format!("{}.json", self.process));
        let tmp = path.with_extension("json.tmp");
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, &path)?;
        Ok(path)
    }

    pub fn read(path: &Path) -> std::io::Result<Self> {
        let text = std::fs::read_to_string(path)?;
        serde_json::from_str(&text).map_err(|e| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{}: {e}", path.display()),
            )
        })
    }
}

/// Install the tracing subscriber of a service: logs to stderr, level from `NAVBOX_LOG`
/// (default `info`). Log levels: error = the process stops; warn = degraded but running;
/// info = lifecycle; debug/trace = diagnostics, never on the per-sample path above debug.
pub fn init_logging(process: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("NAVBOX_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
    tracing::debug!(process, "logging initialised");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_percentiles() {
        let mut h = LatencyHist::new();
        for i in 1..=1000 {
            h.record_ns(i * 1000);
        }
        let s = h.summary();
        assert_eq!(s.count, 1000);
        assert!((s.p50 - 500.0).abs() < 1.0, "{s:?}");
        assert!((s.p99 - 990.0).abs() < 1.0, "{s:?}");
        assert!((s.max - 1000.0).abs() < 1.0, "{s:?}");
        h.record_ns(-5);
        assert_eq!(h.summary().count, 1001);
    }

    #[test]
    fn report_round_trip_and_atomic_write() {
        let dir = std::env::temp_dir().join(format!("navbox-report-{}", std::process::id()));
        let mut r = ProcessReport {
            process: "nav-computer".into(),
            outcome: "ok".into(),
            ..Default::default()
        };
        r.topic("imu").received = 30000;
        let p = r.write(&dir).unwrap();
        assert!(!p.with_extension("json.tmp").exists());
        assert_eq!(ProcessReport::read(&p).unwrap(), r);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// Health message from a process's counters (time of validity `t_valid_ns`).
pub fn health_message(
    t_valid_ns: u64,
    state: u32,
    report: &ProcessReport,
) -> navbox_protocol::Health {
    let (cpu_s, max_rss_kb) = crate::time::process_usage();
    let mut h = navbox_protocol::Health {
        state,
        cpu_s,
        max_rss_kb,
        deadline_misses: report.deadline_misses,
        ..Default::default()
    };
    h.header.t_valid_ns = t_valid_ns;
    for c in report.topics.values() {
        h.inputs_received += c.received;
        h.inputs_rejected += c.rejected;
        h.input_seq_gaps += c.seq_gaps;
        h.outputs_published += c.published;
    }
    h.inputs_late = report.extra.get("inputs_late").copied().unwrap_or(0.0) as u64;
    // Inputs refused by integrity tests (chi-square), beyond the header/content checks.
    h.inputs_rejected += report
        .extra
        .get("integrity_rejected")
        .copied()
        .unwrap_or(0.0) as u64;
    h
}

impl ProcessReport {
    /// Close the report at the end of a run (completed scenario time, wall and CPU time, peak
    /// RSS, outcome) and return the final health message (`STOPPING`, or `FAILED`).
    pub fn close(
        &mut self,
        completed_ns: u64,
        wall0: std::time::Instant,
        result: &Result<(), ServiceError>,
    ) -> navbox_protocol::Health {
        self.completed_s = crate::time::ns_to_s(completed_ns);
        self.wall_s = wall0.elapsed().as_secs_f64();
        let (cpu, rss) = crate::time::process_usage();
        self.cpu_s = cpu;
        self.max_rss_kb = rss;
        self.outcome = match result {
            Ok(()) => "ok".into(),
            Err(e) => e.to_string(),
        };
        let state = if result.is_ok() {
            navbox_protocol::health_state::STOPPING
        } else {
            navbox_protocol::health_state::FAILED
        };
        health_message(completed_ns, state, self)
    }
}

/// Errors that stop a service process.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Wait(#[from] crate::transport::WaitError),
    #[error(transparent)]
    Transport(#[from] crate::transport::TransportError),
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("{0}")]
    Other(String),
}

/// Read a service's JSON config file (written by the launcher), refusing unknown keys.
pub fn read_service_config<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ServiceError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| ServiceError::Other(format!("{}: {e}", path.display())))?;
    let mut de = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        ServiceError::Config(crate::config::ConfigError::new(
            path.display().to_string(),
            e.path().to_string(),
            e.into_inner().to_string(),
        ))
    })
}
