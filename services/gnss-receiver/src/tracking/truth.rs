//! Simulation truth about the loops, for experiments and tests only (never an input to the
//! receiver): carrier cycle slips counted the way the tracking oracle's Monte Carlo counts
//! them.
//!
//! A **true slip**: the true carrier-phase error (truth minus NCO), averaged over blocks of
//! 200 ms, moves by more than half the discriminator's period from its reference (0.5 cycle
//! on pilots, whose discriminators span a whole cycle; 0.25 on data signals, Costas: half
//! cycles). The reference then moves by whole periods to the block's mean, so a loop that
//! slipped and locked again one cycle on counts once, and one that keeps slipping counts at
//! every block that moves on. The 200 ms mean keeps the loop's own jitter (30 deg rms at the
//! aided floor) from reading as slips.

/// Intervals per block of the true-slip test (200 ms at 1 ms).
pub const SLIP_BLOCK_INTERVALS: usize = 200;

/// Counts true carrier slips of one channel (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct TrueSlipCounter {
    block: usize,
    threshold_cyc: f64,
    sum: f64,
    n: usize,
    reference: Option<f64>,
    /// Slips counted since the start.
    pub slips: u32,
}

impl TrueSlipCounter {
    /// Blocks of `block` intervals; slips of more than `threshold_cyc` (0.5 pilots, 0.25
    /// Costas).
    pub fn new(block: usize, threshold_cyc: f64) -> Self {
        TrueSlipCounter {
            block: block.max(1),
            threshold_cyc,
            sum: 0.0,
            n: 0,
            reference: None,
            slips: 0,
        }
    }

    /// Forgets the reference (the loop lost lock: a new reference when it tracks again).
    pub fn restart(&mut self) {
        self.sum = 0.0;
        self.n = 0;
        self.reference = None;
    }

    /// One interval's true phase error, cycles; the slip (whole periods, signed) when a
    /// block completes and has moved.
    pub fn push(&mut self, err_cyc: f64) -> Option<f64> {
        self.sum += err_cyc;
        self.n += 1;
        if self.n < self.block {
            return None;
        }
        let m = self.sum / self.n as f64;
        self.sum = 0.0;
        self.n = 0;
        match self.reference {
            None => {
                self.reference = Some(m);
                None
            }
            Some(r) => {
                if (m - r).abs() > self.threshold_cyc {
                    let q = 2.0 * self.threshold_cyc;
                    let periods = ((m - r) / q).round();
                    self.reference = Some(r + periods * q);
                    self.slips += 1;
                    Some(periods * q)
                } else {
                    None
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A steady error with jitter counts nothing; one whole-cycle jump counts once, the
    /// reference follows it; a half-cycle jump on a Costas counter counts.
    #[test]
    fn counts_jumps_of_the_block_mean() {
        let mut c = TrueSlipCounter::new(10, 0.5);
        for k in 0..1000 {
            assert_eq!(c.push(0.1 + 0.2 * ((k % 7) as f64 - 3.0) / 3.0), None);
        }
        let mut slipped = Vec::new();
        for _ in 0..100 {
            if let Some(s) = c.push(1.1) {
                slipped.push(s);
            }
        }
        assert_eq!(slipped, vec![1.0]);
        assert_eq!(c.slips, 1);
        let mut d = TrueSlipCounter::new(10, 0.25);
        for _ in 0..20 {
            d.push(0.0);
        }
        let s: Vec<f64> = (0..20).filter_map(|_| d.push(-0.5)).collect();
        assert_eq!(s, vec![-0.5]);
    }
}
