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

/// The first message of each period of this length (by time of validity) is traced stage
/// by stage ([`ProcessReport::latency_trace_ns`]): 100 ms, on the grid of the IMU (1 kHz),
/// the aiding (100 Hz) and the PVT (10 Hz) alike, where the first of each period is the one
/// on the multiple; at a rate that does not divide it (166.667 Hz) the first after it.
pub const LATENCY_TRACE_PERIOD_NS: u64 = 100_000_000;
/// At most this many traced samples per stage (10 min of real time at 10 per second).
pub const LATENCY_TRACE_MAX: usize = 6000;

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
    /// Forget every value, keeping the allocation.
    pub fn reset(&mut self) {
        self.h.reset();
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
    /// The HDR percentile distribution: `(quantile, us)` points at quantiles that close in
    /// on 1 by halving the distance (2 ticks per halving), ending with the maximum at 1.
    /// Empty when nothing was recorded.
    pub fn curve(&self) -> Vec<[f64; 2]> {
        let mut out: Vec<[f64; 2]> = Vec::with_capacity(48);
        if self.h.is_empty() {
            return out;
        }
        for v in self.h.iter_quantiles(2) {
            let q = v.quantile_iterated_to();
            let us = self.h.highest_equivalent(v.value_iterated_to()) as f64 / 1000.0;
            if out.last().is_none_or(|l| q > l[0]) {
                out.push([q, us]);
            }
        }
        let max = self.h.max() as f64 / 1000.0;
        match out.last_mut() {
            Some(l) if l[0] >= 1.0 => l[1] = max,
            _ => out.push([1.0, max]),
        }
        out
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

/// A neighbour of this process (a producer of its inputs, a consumer of its outputs) was
/// silent past the peer timeout (stopped, stalled, starved of CPU, dead): when that was
/// noticed, what its process was doing, and when it was heard again. Every process
/// announces its watermark at least every quarter of the timeout, so the silence is the
/// time since it was last heard, measured on the detector's `CLOCK_MONOTONIC`; it is
/// noticed within `peer_timeout_s` + 50 ms (one turn of the detector's loop) of the last
/// sign of life.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PeerSilence {
    pub peer: String,
    /// `CLOCK_MONOTONIC` when the silence was noticed, ns.
    pub detected_mono_ns: u64,
    /// How long the peer had been silent then (since last heard), ms: the detection delay.
    pub silent_ms_at_detection: f64,
    /// `CLOCK_MONOTONIC` when it was heard again, ns (0: not before the end).
    pub resumed_mono_ns: u64,
    /// Its classification then: `stopped`, `traced`, `blocked-io`, `sleeping`, `running`,
    /// `zombie` (its process, from `/proc`), `dead`, `gone` (its iceoryx2 node), `unknown`.
    #[serde(default)]
    pub state: String,
    /// The facts behind it: `stopped (pid 123: state T, wchan do_signal_stop)`.
    #[serde(default)]
    pub condition: String,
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
    /// The same stages' HDR percentile distributions, `[quantile, us]` points
    /// ([`LatencyHist::curve`]): what `navbox latency` plots.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub latency_curves_us: BTreeMap<String, Vec<[f64; 2]>>,
    /// Real time: per-sample stage stamps of traced messages (the first of each
    /// [`LATENCY_TRACE_PERIOD_NS`]), by stage name (as `latency_us`):
    /// `[t_valid_ns, ns since (t0 + t_valid) on CLOCK_MONOTONIC]`, at most
    /// [`LATENCY_TRACE_MAX`] per stage. One clock mapping for every process, so a sample's
    /// stamps from three processes compare directly.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub latency_trace_ns: BTreeMap<String, Vec<(u64, i64)>>,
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
    fn curve_is_monotone_and_ends_at_the_maximum() {
        let mut h = LatencyHist::new();
        assert!(h.curve().is_empty());
        // A long tail: 1..=10000 us, squared spacing.
        for i in 1..=10_000i64 {
            h.record_ns(i * i * 10);
        }
        let c = h.curve();
        assert!(c.len() > 10, "{c:?}");
        for w in c.windows(2) {
            assert!(w[1][0] > w[0][0], "quantiles increase: {w:?}");
            assert!(w[1][1] >= w[0][1], "values never decrease: {w:?}");
        }
        let last = c.last().unwrap();
        assert_eq!(last[0], 1.0);
        assert_eq!(last[1], h.summary().max);
        let s = h.summary();
        let at = |q: f64| c.iter().find(|p| p[0] >= q).unwrap()[1];
        assert!(
            (at(0.5) - s.p50).abs() <= s.p50 * 0.01,
            "{} vs {}",
            at(0.5),
            s.p50
        );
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
