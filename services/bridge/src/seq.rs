//! Sequence accounting on the receiving end: per topic, per publisher instance
//! (`source_id`, `seq_epoch`), what a subscriber beside the producer would have seen.
//! And the link's own sequence per sending end (a frame lost or reordered on the link).

use serde::Serialize;
use std::collections::BTreeMap;

/// Counters of one topic as it came over the link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SeqCounts {
    /// Frames of the topic taken in (decoded), late ones included.
    pub frames: u64,
    /// Messages missing between frames of one publisher instance.
    pub seq_gaps: u64,
    /// Frames whose sequence number was not above the last one's (duplicate or out of
    /// order): republished as they came (the consumer's own check refuses them, as it would
    /// beside the producer) and counted here.
    pub late: u64,
    /// New publisher instances after the first (a restarted producer).
    pub restarts: u64,
    /// Frames on the topic's key that did not decode.
    pub decode_failures: u64,
}

/// Per publisher instance, the last sequence number.
#[derive(Debug, Default, Clone)]
pub struct SeqTracker {
    last: BTreeMap<u32, (u32, u64)>,
    pub counts: SeqCounts,
}

impl SeqTracker {
    /// Take in a header's (`source_id`, `seq_epoch`, `seq`).
    pub fn take(&mut self, source_id: u32, seq_epoch: u32, seq: u64) {
        self.counts.frames += 1;
        match self.last.get(&source_id).copied() {
            Some((epoch, last)) if epoch == seq_epoch => {
                if seq <= last {
                    self.counts.late += 1;
                    return;
                }
                self.counts.seq_gaps += seq - last - 1;
            }
            Some(_) => {
                self.counts.restarts += 1;
                self.counts.seq_gaps += seq;
            }
            // A bridge joins at the start of a run, before any message: a first message
            // with seq > 0 means the ones before it were lost (as `transport::Sub` counts).
            None => self.counts.seq_gaps += seq,
        }
        self.last.insert(source_id, (seq_epoch, seq));
    }

    pub fn decode_failure(&mut self) {
        self.counts.decode_failures += 1;
    }
}

/// The link sequence of one sending end.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LinkCounts {
    pub frames: u64,
    /// Frames of the sender never seen (between two seen).
    pub gaps: u64,
    /// Frames that came after a later one of the same sender.
    pub reordered: u64,
    #[serde(skip)]
    last: Option<u64>,
}

impl LinkCounts {
    pub fn take(&mut self, link_seq: u64) {
        self.frames += 1;
        match self.last {
            Some(l) if link_seq <= l => self.reordered += 1,
            Some(l) => {
                self.gaps += link_seq - l - 1;
                self.last = Some(link_seq);
            }
            None => {
                self.gaps += link_seq;
                self.last = Some(link_seq);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_late_and_restarts_are_counted_like_a_local_subscriber() {
        let mut t = SeqTracker::default();
        // (source, epoch, seq)
        for (s, e, q) in [
            (1, 7, 0),
            (1, 7, 1),
            (1, 7, 4), // 2 missing
            (1, 7, 4), // duplicate
            (1, 7, 3), // older
            (1, 7, 5),
            (2, 9, 0), // another publisher (health: every process)
            (1, 8, 2), // restart, 0 and 1 missing
            (2, 9, 1),
        ] {
            t.take(s, e, q);
        }
        assert_eq!(
            t.counts,
            SeqCounts {
                frames: 9,
                seq_gaps: 4,
                late: 2,
                restarts: 1,
                decode_failures: 0
            }
        );
    }

    #[test]
    fn the_link_sequence_counts_lost_and_reordered_frames() {
        let mut l = LinkCounts::default();
        for q in [0, 1, 2, 5, 3, 6] {
            l.take(q);
        }
        assert_eq!((l.frames, l.gaps, l.reordered), (6, 2, 1));
    }
}
