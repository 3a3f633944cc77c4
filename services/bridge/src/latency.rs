//! Latency histograms (hdrhistogram, ns, 3 significant digits) and their report figures.

use hdrhistogram::Histogram;
use serde::Serialize;

/// Latencies above this are clamped (recorded as this): 60 s.
const MAX_NS: u64 = 60_000_000_000;

#[derive(Debug, Clone)]
pub struct Latency {
    h: Histogram<u64>,
    /// Samples whose end came before their start (clocks not aligned well enough):
    /// recorded as 0.
    negative: u64,
}

impl Default for Latency {
    fn default() -> Self {
        Latency {
            // Bounds 1 ns..60 s at 3 digits: always valid.
            h: Histogram::new_with_bounds(1, MAX_NS, 3).unwrap_or_else(|_| {
                Histogram::new(3).unwrap_or_else(|_| unreachable!("3 significant digits"))
            }),
            negative: 0,
        }
    }
}

/// What the reports show: microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Figures {
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    /// Samples that came out negative (misaligned clocks), counted as 0.
    pub negative: u64,
}

impl Latency {
    /// `end - start`, both ns on one clock (or aligned to one).
    pub fn record(&mut self, start_ns: u64, end_ns: u64) {
        let d = if end_ns < start_ns {
            self.negative += 1;
            0
        } else {
            end_ns - start_ns
        };
        self.h.saturating_record(d.clamp(1, MAX_NS));
    }

    pub fn figures(&self) -> Figures {
        let us = |ns: u64| ns as f64 / 1e3;
        if self.h.is_empty() {
            return Figures {
                negative: self.negative,
                ..Default::default()
            };
        }
        Figures {
            count: self.h.len(),
            p50_us: us(self.h.value_at_quantile(0.50)),
            p99_us: us(self.h.value_at_quantile(0.99)),
            p999_us: us(self.h.value_at_quantile(0.999)),
            max_us: us(self.h.max()),
            negative: self.negative,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_in_microseconds_and_negatives_counted() {
        let mut l = Latency::default();
        assert_eq!(l.figures().count, 0);
        for k in 1..=100u64 {
            l.record(1_000, 1_000 + k * 1_000); // 1..100 us
        }
        l.record(10, 5);
        let f = l.figures();
        assert_eq!(f.count, 101);
        assert_eq!(f.negative, 1);
        assert!((f.p50_us - 50.0).abs() < 1.5, "{f:?}");
        assert!((f.p99_us - 99.0).abs() < 1.5, "{f:?}");
        assert!((f.max_us - 100.0).abs() < 0.1, "{f:?}");
    }
}
