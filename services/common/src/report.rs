//! What a service process reports about its run: per-topic counters, latency summaries and
//! the end-of-run report (`<out>/proc/<process>.json`). Plain data, written by the runner
//! and read back, typed, by the launcher.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Percentiles of a latency distribution, microseconds.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LatencySummary {
    pub count: u64,
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// A latency histogram (1 ns .. 100 s, 3 significant digits), recorded in ns.
#[derive(Debug, Clone)]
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
    pub fn is_empty(&self) -> bool {
        self.h.is_empty()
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
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct TopicCounters {
    /// Messages this process published.
    pub published: u64,
    /// Messages this process accepted (delivered to its service, or queued for it).
    pub received: u64,
    /// Messages missing between accepted ones (lost to queue overflow or never sent).
    pub seq_gaps: u64,
    /// Messages refused: duplicate or out-of-order sequence or time, non-finite or
    /// implausible content (by reason in [`ProcessReport::rejected`]).
    pub rejected: u64,
    /// Real time: messages that arrived after the step that was due to use them.
    pub late: u64,
    /// Accepted but never due before the run ended (e.g. aiding valid after the last epoch).
    pub unused_at_end: u64,
    /// Publisher restarts seen (a new publisher epoch).
    pub restarts: u64,
}

impl TopicCounters {
    /// The producer's view (published) joined with the consumer's (everything else).
    pub fn joined(producer: &TopicCounters, consumer: &TopicCounters) -> TopicCounters {
        TopicCounters {
            published: producer.published,
            ..*consumer
        }
    }
}

/// A peer this process waited on was alive but silent past the peer timeout (stopped,
/// stalled, starved of CPU): when that was noticed and when the peer was heard again.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PeerSilence {
    pub peer: String,
    /// `CLOCK_MONOTONIC` when the silence was noticed, ns.
    pub detected_mono_ns: u64,
    /// How long the peer had been silent then, ms.
    pub silent_ms_at_detection: f64,
    /// `CLOCK_MONOTONIC` when it was heard again, ns (0: not before the end).
    pub resumed_mono_ns: u64,
}

/// Outcome of a process.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ProcessReport {
    pub process: String,
    /// `ok`, or the error that stopped it.
    pub outcome: String,
    /// Per topic key (`imu`, `gnss_pvt`, `aiding`, `progress_nav`, ...): what this process
    /// published and/or received.
    pub topics: BTreeMap<String, TopicCounters>,
    /// Rejected inputs by `<topic>.<reason>` (`imu.non_finite`, `gnss_pvt.not_monotonic`).
    pub rejected: BTreeMap<String, u64>,
    /// Latency summaries by stage name (real time; in lockstep they measure queueing).
    pub latency_us: BTreeMap<String, LatencySummary>,
    /// Real-time steps started later than their deadline by more than the threshold.
    pub deadline_misses: u64,
    /// Largest real-time lateness at the start of a step, us.
    pub max_lateness_us: f64,
    /// Steps run.
    pub steps: u64,
    /// Scenario time this process completed, s.
    pub completed_s: f64,
    pub wall_s: f64,
    pub cpu_s: f64,
    pub max_rss_kb: u64,
    /// The service's own typed figures (each service documents its struct).
    pub figures: serde_json::Value,
    /// Silences of live peers noticed by the runner (at most the first 1024).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub peer_silences: Vec<PeerSilence>,
}

impl ProcessReport {
    /// Counters of a topic (zero if this process did not touch it).
    pub fn topic(&self, key: &str) -> TopicCounters {
        self.topics.get(key).copied().unwrap_or_default()
    }
    /// A latency summary (empty if not measured).
    pub fn latency(&self, key: &str) -> LatencySummary {
        self.latency_us.get(key).copied().unwrap_or_default()
    }
    /// The service's figures as its typed struct.
    pub fn figures_as<T: serde::de::DeserializeOwned>(&self) -> Result<T, serde_json::Error> {
        T::deserialize(&self.figures)
    }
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
    fn report_round_trips_through_json() {
        let mut r = ProcessReport {
            process: "nav-computer".into(),
            outcome: "ok".into(),
            figures: serde_json::json!({"imu_accepted": 3}),
            ..Default::default()
        };
        r.topics.insert(
            "imu".into(),
            TopicCounters {
                received: 30000,
                ..Default::default()
            },
        );
        let text = serde_json::to_string(&r).unwrap();
        let back: ProcessReport = serde_json::from_str(&text).unwrap();
        assert_eq!(back, r);
        assert_eq!(back.topic("imu").received, 30000);
        assert_eq!(back.topic("aiding"), TopicCounters::default());
        #[derive(Deserialize)]
        struct F {
            imu_accepted: u64,
        }
        assert_eq!(back.figures_as::<F>().unwrap().imu_accepted, 3);
    }
}
