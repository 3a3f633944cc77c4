//! The other end's `CLOCK_MONOTONIC` seen from here: NTP's four timestamps per ping, the
//! sample of least round trip kept (its offset is the least disturbed by queueing).
//!
//! `t1` ping sent (here), `t2` ping received (there), `t3` pong sent (there), `t4` pong
//! received (here). Offset `theta = ((t2 - t1) + (t3 - t4)) / 2` (there minus here),
//! round trip `delta = (t4 - t1) - (t3 - t2)`; the true offset is within `delta / 2` of
//! `theta` whatever the asymmetry of the two directions.

use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct OffsetSample {
    /// There minus here, ns.
    pub offset_ns: i64,
    pub rtt_ns: u64,
}

/// One sample from four timestamps; `None` if they are inconsistent (a pong answering
/// before the ping was sent here, a negative round trip): such a sample is dropped.
pub fn sample(t1: u64, t2: u64, t3: u64, t4: u64) -> Option<OffsetSample> {
    let (t1, t2, t3, t4) = (t1 as i128, t2 as i128, t3 as i128, t4 as i128);
    if t4 < t1 || t3 < t2 {
        return None;
    }
    let rtt = (t4 - t1) - (t3 - t2);
    if rtt < 0 {
        return None;
    }
    let off = ((t2 - t1) + (t3 - t4)) / 2;
    Some(OffsetSample {
        offset_ns: i64::try_from(off).ok()?,
        rtt_ns: u64::try_from(rtt).ok()?,
    })
}

/// The estimate: the sample of least round trip so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct OffsetEstimator {
    pub best: Option<OffsetSample>,
    pub samples: u64,
    pub rejected: u64,
}

impl OffsetEstimator {
    pub fn take(&mut self, t1: u64, t2: u64, t3: u64, t4: u64) {
        match sample(t1, t2, t3, t4) {
            Some(s) => {
                self.samples += 1;
                if self.best.is_none_or(|b| s.rtt_ns < b.rtt_ns) {
                    self.best = Some(s);
                }
            }
            None => self.rejected += 1,
        }
    }

    /// A time `t` of the other end's clock on this end's clock.
    pub fn to_local(&self, t_there: u64) -> Option<u64> {
        let b = self.best?;
        Some((t_there as i128 - b.offset_ns as i128).clamp(0, u64::MAX as i128) as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_offset_is_exact_for_a_symmetric_path_and_within_half_the_rtt_otherwise() {
        // The other clock is 1_000_000 ns ahead; 30 us each way, 5 us to answer.
        let theta = 1_000_000i64;
        let (t1, up, turn, down) = (10_000u64, 30_000u64, 5_000u64, 30_000u64);
        let t2 = (t1 as i64 + up as i64 + theta) as u64;
        let t3 = t2 + turn;
        let t4 = (t3 as i64 - theta) as u64 + down;
        assert_eq!(
            sample(t1, t2, t3, t4),
            Some(OffsetSample {
                offset_ns: theta,
                rtt_ns: 60_000
            })
        );
        // Asymmetric: 10 us up, 90 us down: the error is (up - down)/2 = -40 us, within rtt/2.
        let t2 = (t1 as i64 + 10_000 + theta) as u64;
        let t3 = t2 + turn;
        let t4 = (t3 as i64 - theta) as u64 + 90_000;
        let s = sample(t1, t2, t3, t4).unwrap();
        assert_eq!(s.offset_ns - theta, -40_000);
        assert!((s.offset_ns - theta).unsigned_abs() <= s.rtt_ns / 2);
    }

    #[test]
    fn the_least_round_trip_wins_and_inconsistent_samples_are_dropped() {
        let mut e = OffsetEstimator::default();
        // (t1, t2, t3, t4) on one clock (offset 0), queueing delays of various sizes.
        e.take(0, 500, 600, 5_000); // rtt 4900, offset -1950
        e.take(10_000, 10_050, 10_060, 10_110); // rtt 100, offset 0
        e.take(20_000, 23_000, 23_010, 23_100); // rtt 3090, offset 1455
        e.take(30_000, 29_000, 28_000, 30_100); // answered before received: dropped
        e.take(40_000, 0, 0, 39_000); // pong before the ping: dropped
        assert_eq!(e.samples, 3);
        assert_eq!(e.rejected, 2);
        assert_eq!(
            e.best,
            Some(OffsetSample {
                offset_ns: 0,
                rtt_ns: 100
            })
        );
        assert_eq!(e.to_local(1234), Some(1234));
        assert_eq!(OffsetEstimator::default().to_local(1), None);
        // Extreme values do not overflow: an offset beyond i64 is no sample.
        assert_eq!(sample(0, u64::MAX, u64::MAX, 1), None);
    }
}
