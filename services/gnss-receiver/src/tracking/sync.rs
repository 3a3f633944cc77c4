//! Symbol synchronisation: the overlay-code phase of a pilot (NH10 on L3OCp, NH20 on L5Q) and
//! the data-bit edge of L1 C/A, from the prompt I of a (Costas-)locked carrier loop.
//!
//! - [`OverlaySync`]: accumulates prompt I into one bin per overlay chip position
//!   (`period mod L`) over K code periods per bin, correlates the bins with every rotation of
//!   the code and takes the best if it beats the next best by `min_ratio` (the NH10 / NH20
//!   periodic sidelobes are <= 2/10 and <= 4/20) and stands `min_z` noise sigmas out. The sign
//!   of the winning correlation resolves the Costas loop's half-cycle ambiguity: the pilot
//!   then needs no 180 deg-insensitive discriminator any more.
//! - [`BitSync`]: a histogram of prompt-I sign changes over the 20 positions of a bit
//!   (the histogram method, Kaplan & Hegarty 2nd ed. ch. 5); the edge is the position
//!   with the most changes, accepted if it has `min_ratio` times the next and at least
//!   `min_count` changes. Data signals keep the half-cycle ambiguity (resolved by the
//!   navigation message's preamble, not modelled).

/// The outcome of one synchronisation attempt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SyncAttempt<T> {
    /// Synchronised.
    Locked(T),
    /// No clear winner: the next attempt starts.
    Ambiguous,
}

/// Result of an overlay synchronisation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OverlayLock {
    /// Offset s (code periods) such that the overlay chip of the receiver's code period p is
    /// `code[(p + s) mod L]`.
    pub offset_periods: i64,
    /// The locked carrier sits half a cycle off (the winning correlation was negative).
    pub inverted: bool,
}

/// Overlay-code synchroniser (fixed storage for codes up to 20 chips).
#[derive(Debug, Clone, PartialEq)]
pub struct OverlaySync {
    code: &'static [i8],
    periods_per_bin: u32,
    min_ratio: f64,
    min_z: f64,
    bins: [f64; 20],
    pushed: u32,
    first_period: i64,
}

impl OverlaySync {
    /// For `code` (<= 20 chips), `periods_per_bin` code periods summed per bin.
    pub fn new(code: &'static [i8], periods_per_bin: u32, min_ratio: f64, min_z: f64) -> Self {
        assert!(code.len() <= 20, "overlay codes up to 20 chips");
        OverlaySync {
            code,
            periods_per_bin: periods_per_bin.max(1),
            min_ratio,
            min_z,
            bins: [0.0; 20],
            pushed: 0,
            first_period: 0,
        }
    }

    /// Starts over.
    pub fn restart(&mut self) {
        self.bins = [0.0; 20];
        self.pushed = 0;
    }

    /// Epochs one attempt takes.
    pub fn epochs_per_attempt(&self) -> u32 {
        self.periods_per_bin * self.code.len() as u32
    }

    /// Adds the prompt I of the receiver's code period `period`. When an attempt completes,
    /// returns its outcome.
    pub fn push(&mut self, period: i64, prompt_i: f64) -> Option<SyncAttempt<OverlayLock>> {
        let l = self.code.len() as i64;
        if l == 0 {
            return Some(SyncAttempt::Locked(OverlayLock {
                offset_periods: 0,
                inverted: false,
            }));
        }
        if self.pushed == 0 {
            self.first_period = period;
        }
        self.bins[period.rem_euclid(l) as usize] += prompt_i;
        self.pushed += 1;
        if self.pushed < self.epochs_per_attempt() {
            return None;
        }
        let (mut best, mut best_s, mut second) = (0.0f64, 0i64, 0.0f64);
        for s in 0..l {
            let mut c = 0.0;
            for j in 0..l {
                c += self.bins[j as usize] * f64::from(self.code[((j + s) % l) as usize]);
            }
            if c.abs() > best.abs() {
                second = second.max(best.abs());
                best = c;
                best_s = s;
            } else {
                second = second.max(c.abs());
            }
        }
        // Noise of one correlation: sum of L bins of K unit-variance samples each.
        let sigma = f64::from(self.pushed).sqrt();
        let ok = best.abs() >= self.min_ratio * second && best.abs() >= self.min_z * sigma;
        self.restart();
        Some(if ok {
            SyncAttempt::Locked(OverlayLock {
                offset_periods: best_s,
                inverted: best < 0.0,
            })
        } else {
            SyncAttempt::Ambiguous
        })
    }
}

/// Data-bit synchroniser by the sign-change histogram.
#[derive(Debug, Clone, PartialEq)]
pub struct BitSync {
    periods_per_bit: u32,
    epochs_needed: u32,
    min_ratio: f64,
    min_count: u32,
    hist: [u32; 20],
    pushed: u32,
    prev_sign: f64,
}

impl BitSync {
    /// Bits of `periods_per_bit` (<= 20) code periods, decided after `epochs_needed`.
    pub fn new(periods_per_bit: u32, epochs_needed: u32, min_ratio: f64, min_count: u32) -> Self {
        assert!((1..=20).contains(&periods_per_bit));
        BitSync {
            periods_per_bit,
            epochs_needed,
            min_ratio,
            min_count,
            hist: [0; 20],
            pushed: 0,
            prev_sign: 0.0,
        }
    }

    /// Starts over.
    pub fn restart(&mut self) {
        self.hist = [0; 20];
        self.pushed = 0;
        self.prev_sign = 0.0;
    }

    /// Adds the prompt I of code period `period`; when a decision is due returns
    /// the outcome: `Locked(edge)` with bits starting at periods
    /// `p = edge (mod periods_per_bit)`, or `Ambiguous` (starts over).
    pub fn push(&mut self, period: i64, prompt_i: f64) -> Option<SyncAttempt<i64>> {
        let s = prompt_i.signum();
        if self.prev_sign != 0.0 && s != self.prev_sign {
            let n = i64::from(self.periods_per_bit);
            self.hist[period.rem_euclid(n) as usize] += 1;
        }
        self.prev_sign = s;
        self.pushed += 1;
        if self.pushed < self.epochs_needed {
            return None;
        }
        let n = self.periods_per_bit as usize;
        let (mut best, mut best_j, mut second) = (0u32, 0usize, 0u32);
        for (j, &h) in self.hist[..n].iter().enumerate() {
            if h > best {
                second = second.max(best);
                best = h;
                best_j = j;
            } else {
                second = second.max(h);
            }
        }
        let ok = best >= self.min_count && f64::from(best) >= self.min_ratio * f64::from(second);
        self.restart();
        Some(if ok {
            SyncAttempt::Locked(best_j as i64)
        } else {
            SyncAttempt::Ambiguous
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tracking::correlator::{NH10_L3OC_PILOT, NH20_L5Q};
    use navbox_common::rng;
    use rand_distr::{Distribution, StandardNormal};

    /// The overlay offset and the half-cycle sign are found at 30 dB-Hz in one attempt for
    /// every offset and both signs, over several seeds.
    #[test]
    fn overlay_sync_finds_offset_and_sign() {
        let a = (2.0f64 * 1000.0 * 1e-3).sqrt(); // 30 dB-Hz
        for code in [&NH10_L3OC_PILOT[..], &NH20_L5Q[..]] {
            let l = code.len() as i64;
            for seed in 0..3u64 {
                let mut r = rng::stream(seed, "test.tracking.overlay", 0);
                for true_s in 0..l {
                    for sign in [1.0, -1.0] {
                        let mut s = OverlaySync::new(code, 10, 2.0, 6.0);
                        let mut res = None;
                        for p in 1000..1000 + 10 * l {
                            let chip = f64::from(code[((p + true_s) % l) as usize]);
                            let n: f64 = StandardNormal.sample(&mut r);
                            res = res.or(s.push(p, sign * a * chip + n));
                        }
                        let Some(SyncAttempt::Locked(lock)) = res else {
                            panic!("no lock: {res:?}")
                        };
                        assert_eq!(lock.offset_periods, true_s);
                        assert_eq!(lock.inverted, sign < 0.0);
                    }
                }
            }
        }
    }

    /// Noise alone is rejected (the z test), and the bit edge of random 50 bps bits is found
    /// from 1 s at 35 dB-Hz.
    #[test]
    fn sync_rejects_noise_and_finds_bit_edges() {
        let mut r = rng::stream(5, "test.tracking.bitsync", 0);
        let mut accepted = 0;
        for _ in 0..50 {
            let mut s = OverlaySync::new(&NH10_L3OC_PILOT, 10, 2.0, 6.0);
            for p in 0..100 {
                if let Some(SyncAttempt::Locked(_)) = s.push(p, StandardNormal.sample(&mut r)) {
                    accepted += 1;
                }
            }
        }
        assert_eq!(accepted, 0);
        let a = (2.0f64 * 3162.0 * 1e-3).sqrt();
        for edge in [0i64, 7, 19] {
            let mut b = BitSync::new(20, 1000, 2.0, 8);
            let mut bit = 1.0;
            let mut res = None;
            for p in 0..1000i64 {
                if (p - edge).rem_euclid(20) == 0 && rand::Rng::random::<bool>(&mut r) {
                    bit = -bit;
                }
                let n: f64 = StandardNormal.sample(&mut r);
                res = res.or(b.push(p, bit * a + n));
            }
            assert_eq!(res.unwrap(), SyncAttempt::Locked(edge));
        }
    }
}
