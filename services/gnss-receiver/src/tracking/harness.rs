//! Test harness: truth phases of one satellite channel from a LOS motion and an optional
//! receiver clock, the aiding a perfect (or perturbed) nav computer would send, slip counting.

use super::channel::{AidingInput, AidingStatus, EpochInput, HotStart};
use super::nco::LongPhase;
use crate::gnss::C_MPS;
use crate::sim::clock::ReceiverClock;
use crate::sim::signals::Signal;

/// Seeds `base..base + n`, `base` from `NAVBOX_TRACKING_SEED_BASE` (default 0): CI runs the
/// fixed set; a sweep over other bases checks that no property rests on lucky seeds.
pub(crate) fn seeds(n: u64) -> std::ops::Range<u64> {
    let base = std::env::var("NAVBOX_TRACKING_SEED_BASE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    base..base + n
}

/// LOS range motion: `t -> [range - range(0), rate, accel, jerk]` (m, m/s, m/s^2, m/s^3).
pub(crate) type Motion = Box<dyn Fn(f64) -> [f64; 4]>;

/// Constant range.
pub(crate) fn still() -> Motion {
    Box::new(|_| [0.0; 4])
}

/// The paper's sinusoid on the LOS: peak acceleration `a` m/s^2 at `w` rad/s (50 g, 1 rad/s:
/// 490 m/s^2 and 490 m/s^3), starting at the jerk's peak.
pub(crate) fn sinusoid(a: f64, w: f64) -> Motion {
    Box::new(move |t| {
        let (s, c) = (w * t).sin_cos();
        [a / (w * w) * s, a / w * c, -a * s, -a * w * c]
    })
}

/// Constant jerk `j` m/s^3 from rest.
pub(crate) fn constant_jerk(j: f64) -> Motion {
    Box::new(move |t| [j * t * t * t / 6.0, j * t * t / 2.0, j * t, j])
}

/// What the caller feeds as aiding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Aiding {
    None,
    /// The true LOS derivatives at mid-interval; `clock`: with the true mean clock drift.
    Exact {
        clock: bool,
    },
    /// Exact, plus a constant acceleration error from `since_s` on (the velocity error ramps
    /// consistently).
    AccelError {
        clock: bool,
        accel_error_mps2: f64,
        since_s: f64,
    },
    /// Flagged stale (values exact).
    Stale,
}

pub(crate) struct Truth {
    pub t_s: f64,
    pub wavelength_m: f64,
    pub chip_m: f64,
    pub chips_per_epoch: i64,
    motion: Motion,
    clock: Option<ReceiverClock>,
    pub k: u64,
    bias_s: f64,
    code_start: LongPhase,
    carrier_start: LongPhase,
    /// C/N0 drops below this nominal one are a jammer's ([`Truth::noise_floor_ratio`]).
    pub jammed_from_hz: Option<f64>,
}

impl Truth {
    pub fn new(signal: Signal, motion: Motion, clock: Option<ReceiverClock>) -> Self {
        let p = signal.params();
        let t_s = 1e-3;
        let bias_s = clock.as_ref().map_or(0.0, |c| c.bias_s());
        let mut tr = Truth {
            t_s,
            wavelength_m: p.wavelength_m(),
            chip_m: p.chip_m(),
            chips_per_epoch: (p.chip_rate_cps * t_s).round() as i64,
            motion,
            clock,
            k: 0,
            bias_s,
            code_start: LongPhase::ZERO,
            carrier_start: LongPhase::ZERO,
            jammed_from_hz: None,
        };
        let (c, p) = tr.phases(0, bias_s);
        tr.code_start = c;
        tr.carrier_start = p;
        tr
    }

    fn phases(&self, k: u64, bias_s: f64) -> (LongPhase, LongPhase) {
        let t = k as f64 * self.t_s;
        let r = (self.motion)(t)[0] + C_MPS * bias_s;
        (
            LongPhase::new(k as i64 * self.chips_per_epoch, 0.0).plus(-r / self.chip_m),
            LongPhase::ZERO.plus(-r / self.wavelength_m),
        )
    }

    /// The noise floor a C/N0 of `cn0_eff_hz` means: with `jammed_from` set, the drop from
    /// that nominal C/N0 is a jammer's (the noise floor rises); otherwise the signal's.
    pub fn noise_floor_ratio(&self, cn0_eff_hz: f64) -> f64 {
        match self.jammed_from_hz {
            Some(nominal) if cn0_eff_hz > 0.0 => (nominal / cn0_eff_hz).clamp(1.0, 1e12),
            Some(_) => 1e12,
            None => 1.0,
        }
    }

    /// Time at the start of the next interval, s.
    pub fn t(&self) -> f64 {
        self.k as f64 * self.t_s
    }

    /// True Doppler (Hz) and its rate at the start of the next interval.
    pub fn doppler(&self) -> (f64, f64) {
        let m = (self.motion)(self.t());
        let drift = self.clock.as_ref().map_or(0.0, |c| c.drift_s_per_s());
        (
            -(m[1] + C_MPS * drift) / self.wavelength_m,
            -m[2] / self.wavelength_m,
        )
    }

    /// A hot start on the truth of the next interval's start.
    pub fn hot_start(&self, cn0_hz: f64) -> HotStart {
        let (f, fr) = self.doppler();
        HotStart {
            code_phase_chips: self.code_start,
            carrier_phase_cyc: self.carrier_start,
            carrier_doppler_hz: f,
            carrier_doppler_rate_hz_per_s: fr,
            cn0_hz,
            noise_floor_ratio: self.noise_floor_ratio(cn0_hz),
        }
    }

    /// The next interval's input.
    pub fn next(&mut self, cn0_eff_hz: f64, aiding: Aiding) -> EpochInput {
        let t0 = self.t();
        let b0 = self.bias_s;
        if let Some(c) = self.clock.as_mut() {
            c.step(self.t_s);
        }
        let b1 = self.clock.as_ref().map_or(0.0, |c| c.bias_s());
        let (code_end, carrier_end) = self.phases(self.k + 1, b1);
        let tm = t0 + 0.5 * self.t_s;
        let m = (self.motion)(tm);
        let drift = (b1 - b0) / self.t_s;
        let mut a = AidingInput {
            status: AidingStatus::Valid,
            range_rate_mps: m[1],
            range_accel_mps2: m[2],
            range_jerk_mps3: m[3],
            clock_drift_s_per_s: drift,
            clock_drift_valid: false,
        };
        match aiding {
            Aiding::None => a = AidingInput::NONE,
            Aiding::Exact { clock } => a.clock_drift_valid = clock,
            Aiding::AccelError {
                clock,
                accel_error_mps2,
                since_s,
            } => {
                a.clock_drift_valid = clock;
                if tm > since_s {
                    a.range_rate_mps += accel_error_mps2 * (tm - since_s);
                    a.range_accel_mps2 += accel_error_mps2;
                }
            }
            Aiding::Stale => a.status = AidingStatus::Stale,
        }
        let inp = EpochInput {
            code_phase_start_chips: self.code_start,
            code_phase_end_chips: code_end,
            carrier_phase_start_cyc: self.carrier_start,
            carrier_phase_end_cyc: carrier_end,
            cn0_eff_hz,
            noise_floor_ratio: self.noise_floor_ratio(cn0_eff_hz),
            aiding: a,
        };
        self.code_start = code_end;
        self.carrier_start = carrier_end;
        self.bias_s = b1;
        self.k += 1;
        inp
    }
}

/// Slips counted on block means of the true phase error (the oracle: 200 ms means): a block
/// mean more than half a cycle from the reference counts one slip and re-references.
pub(crate) struct SlipCounter {
    block: usize,
    threshold_cyc: f64,
    sum: f64,
    n: usize,
    reference: Option<f64>,
    pub slips: u32,
    pub first_slip_block: Option<usize>,
    blocks: usize,
}

impl SlipCounter {
    /// Blocks of `block` epochs; a slip is a block mean off the reference by more than
    /// `threshold_cyc` (0.5 for pilots, 0.25 for Costas: half-cycle slips).
    pub fn new(block: usize, threshold_cyc: f64) -> Self {
        SlipCounter {
            block,
            threshold_cyc,
            sum: 0.0,
            n: 0,
            reference: None,
            slips: 0,
            first_slip_block: None,
            blocks: 0,
        }
    }
    pub fn push(&mut self, err_cyc: f64) {
        self.sum += err_cyc;
        self.n += 1;
        if self.n < self.block {
            return;
        }
        let m = self.sum / self.n as f64;
        self.sum = 0.0;
        self.n = 0;
        self.blocks += 1;
        match self.reference {
            None => self.reference = Some(m),
            Some(r) => {
                if (m - r).abs() > self.threshold_cyc {
                    self.slips += 1;
                    self.first_slip_block.get_or_insert(self.blocks);
                    let q = 2.0 * self.threshold_cyc;
                    self.reference = Some(r + ((m - r) / q).round() * q);
                }
            }
        }
    }
}

/// Running mean and variance.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Moments {
    pub n: f64,
    pub sum: f64,
    pub sum2: f64,
    pub max_abs: f64,
}

impl Moments {
    pub fn push(&mut self, x: f64) {
        self.n += 1.0;
        self.sum += x;
        self.sum2 += x * x;
        self.max_abs = self.max_abs.max(x.abs());
    }
    pub fn mean(&self) -> f64 {
        self.sum / self.n
    }
    pub fn var(&self) -> f64 {
        self.sum2 / self.n - self.mean().powi(2)
    }
    pub fn rms(&self) -> f64 {
        (self.sum2 / self.n).sqrt()
    }
}
