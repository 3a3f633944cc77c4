//! Numerically controlled oscillators: the carrier NCO (phase in cycles, Doppler in Hz) and the
//! carrier-aided code NCO (phase in chips, rate in chips/s).
//!
//! Both hold their phase as a [`LongPhase`]: a whole number of cycles (or chips) in an `i64`
//! and a fraction in `[0, 1)` in an `f64`. Each step adds `rate * T` to the fraction and
//! carries the whole part, so the resolution stays at the fraction's ~1e-16 whatever the
//! accumulated phase: after an hour at 5 kHz Doppler (1.8e7 cycles) a plain `f64` would hold
//! the phase to ~4e-9 cycle and drift by its rounding every step; this one keeps ~1e-13 (the
//! rounding of 3.6e6 additions to a number below 2). The `i64` holds 2.9e5 years of a
//! 1 GHz count.
//!
//! The NCO frequency is constant over each correlation interval (hardware NCOs hold their
//! phase increment between dumps); the loops change it once per interval. Sign: the carrier
//! phase is the phase of the received carrier relative to the receiver's nominal-frequency
//! replica, so its rate is the carrier Doppler (positive for an approaching satellite; RINEX
//! `L` is its negative), see the module doc of [`super`].

use crate::gnss::time::floor_split;

/// A phase (carrier, cycles) or code phase (chips) kept as whole + fraction, exactly
/// accumulable over any run length. The unit is given by the name of the field that holds
/// it (`carrier_phase_cyc`, `code_phase_chips`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LongPhase {
    whole: i64,
    /// In `[0, 1)`.
    frac: f64,
}

impl LongPhase {
    /// Zero.
    pub const ZERO: LongPhase = LongPhase {
        whole: 0,
        frac: 0.0,
    };

    /// `whole + frac` for any finite `frac` (normalised into `[0, 1)`).
    pub fn new(whole: i64, frac: f64) -> Self {
        LongPhase { whole, frac: 0.0 }.plus(frac)
    }

    /// From a plain number (exact up to the `f64`'s own resolution at that magnitude).
    pub fn from_f64(x: f64) -> Self {
        let (w, f) = floor_split(x);
        LongPhase {
            whole: w,
            frac: 0.0,
        }
        .plus(f)
    }

    /// The whole part (floor).
    pub fn whole(self) -> i64 {
        self.whole
    }

    /// The fraction, in `[0, 1)`.
    pub fn frac(self) -> f64 {
        self.frac
    }

    /// As one `f64` (loses resolution above ~1e7 units: for output only).
    pub fn to_f64(self) -> f64 {
        self.whole as f64 + self.frac
    }

    /// `self + delta`, `delta` of any sign (|delta| well below 2^52).
    #[must_use]
    pub fn plus(self, delta: f64) -> Self {
        let (w, mut frac) = floor_split(self.frac + delta);
        let mut whole = self.whole + w;
        // `f - floor(f)` can round up to exactly 1.0 for tiny negative `f`.
        if frac >= 1.0 {
            frac -= 1.0;
            whole += 1;
        }
        LongPhase { whole, frac }
    }

    /// `self - other` as an `f64` (exact to the fractions' resolution for any magnitudes whose
    /// difference is well below 2^52).
    pub fn minus(self, other: LongPhase) -> f64 {
        (self.whole - other.whole) as f64 + (self.frac - other.frac)
    }

    /// The point half-way between `self` and `other`.
    #[must_use]
    pub fn midpoint(self, other: LongPhase) -> Self {
        self.plus(0.5 * other.minus(self))
    }
}

/// The carrier NCO: accumulated carrier phase and the Doppler it is set to for the current
/// interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarrierNco {
    carrier_phase_cyc: LongPhase,
    carrier_doppler_hz: f64,
}

impl CarrierNco {
    /// At phase `carrier_phase_cyc` with Doppler `carrier_doppler_hz`.
    pub fn new(carrier_phase_cyc: LongPhase, carrier_doppler_hz: f64) -> Self {
        CarrierNco {
            carrier_phase_cyc,
            carrier_doppler_hz,
        }
    }

    /// Sets the Doppler (Hz) held over the next interval.
    pub fn set_doppler_hz(&mut self, carrier_doppler_hz: f64) {
        self.carrier_doppler_hz = carrier_doppler_hz;
    }

    /// Doppler of the current interval, Hz.
    pub fn doppler_hz(&self) -> f64 {
        self.carrier_doppler_hz
    }

    /// Accumulated carrier phase, cycles.
    pub fn phase_cyc(&self) -> LongPhase {
        self.carrier_phase_cyc
    }

    /// Shifts the phase by `delta_cyc` (a half-cycle correction after overlay sync).
    pub fn shift_phase_cyc(&mut self, delta_cyc: f64) {
        self.carrier_phase_cyc = self.carrier_phase_cyc.plus(delta_cyc);
    }

    /// Advances over one interval of `t_s` seconds at the held Doppler; returns the phase at
    /// the start and the end of the interval.
    pub fn advance(&mut self, t_s: f64) -> (LongPhase, LongPhase) {
        let start = self.carrier_phase_cyc;
        self.carrier_phase_cyc = start.plus(self.carrier_doppler_hz * t_s);
        (start, self.carrier_phase_cyc)
    }
}

/// The code NCO, carrier-aided: its rate over an interval is
/// `Rc (1 + f_D / f_c) + r_dll`, with `f_D` the carrier NCO's Doppler of the same interval and
/// `r_dll` the DLL's correction (chips/s). Carrier aiding removes the code dynamics, so the
/// DLL tracks only code-carrier divergence and its own errors (Kaplan & Hegarty 2nd ed.
/// ch. 5, carrier-aided code loop; gnss-sdr `dll_pll_veml_tracking.cc`:
/// `code_freq = Rc - filt + doppler Rc / fc`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CodeNco {
    code_phase_chips: LongPhase,
    code_rate_cps: f64,
    chip_rate_cps: f64,
    carrier_hz: f64,
}

impl CodeNco {
    /// At `code_phase_chips`, for a signal of nominal chip rate `chip_rate_cps` on carrier
    /// `carrier_hz`; the rate starts at the nominal chip rate.
    pub fn new(code_phase_chips: LongPhase, chip_rate_cps: f64, carrier_hz: f64) -> Self {
        CodeNco {
            code_phase_chips,
            code_rate_cps: chip_rate_cps,
            chip_rate_cps,
            carrier_hz,
        }
    }

    /// Sets the rate for the next interval from the carrier NCO's Doppler (Hz) and the DLL's
    /// correction (chips/s).
    pub fn set_rate_carrier_aided(&mut self, carrier_doppler_hz: f64, dll_correction_cps: f64) {
        self.code_rate_cps =
            self.chip_rate_cps * (1.0 + carrier_doppler_hz / self.carrier_hz) + dll_correction_cps;
    }

    /// Rate of the current interval, chips/s.
    pub fn rate_cps(&self) -> f64 {
        self.code_rate_cps
    }

    /// Accumulated code phase, chips.
    pub fn phase_chips(&self) -> LongPhase {
        self.code_phase_chips
    }

    /// Sets the code phase (acquisition).
    pub fn set_phase_chips(&mut self, code_phase_chips: LongPhase) {
        self.code_phase_chips = code_phase_chips;
    }

    /// Advances over one interval of `t_s` seconds; returns the phase at the start and end.
    pub fn advance(&mut self, t_s: f64) -> (LongPhase, LongPhase) {
        let start = self.code_phase_chips;
        self.code_phase_chips = start.plus(self.code_rate_cps * t_s);
        (start, self.code_phase_chips)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_phase_normalises_and_subtracts() {
        let p = LongPhase::new(3, 2.25);
        assert_eq!((p.whole(), p.frac()), (5, 0.25));
        let q = LongPhase::new(3, -0.75);
        assert_eq!((q.whole(), q.frac()), (2, 0.25));
        assert_eq!(p.minus(q), 3.0);
        assert_eq!(q.minus(p), -3.0);
        let m = q.midpoint(p);
        assert_eq!((m.whole(), m.frac()), (3, 0.75));
        let tiny = LongPhase::ZERO.plus(-1e-300);
        assert!(tiny.frac() < 1.0 && tiny.frac() >= 0.0);
        assert_eq!(LongPhase::from_f64(-2.5).minus(LongPhase::ZERO), -2.5);
    }

    /// One hour of 1 ms steps at a Doppler whose per-step increment is an exact binary
    /// fraction: the accumulated phase equals the exact integer product, where a plain `f64`
    /// accumulator is off by its rounding.
    #[test]
    fn an_hour_of_steps_keeps_full_resolution() {
        // 4321.125 Hz * 1 ms is not exact in binary; use an increment that is, so the exact
        // answer is known: dphi = 4.321125 rounded to a multiple of 2^-40.
        let dphi = (4.321_125_f64 * 2f64.powi(40)).round() / 2f64.powi(40);
        let n: i64 = 3_600_000;
        let mut nco = CarrierNco::new(LongPhase::new(1_000_000_000, 0.5), dphi / 1e-3);
        let mut plain = 1_000_000_000.5_f64;
        for _ in 0..n {
            // rate * T reproduces dphi to 1 ulp; add dphi itself to the plain accumulator.
            nco.carrier_phase_cyc = nco.carrier_phase_cyc.plus(dphi);
            plain += dphi;
        }
        let m = (dphi * 2f64.powi(40)) as i128 * n as i128;
        let whole = 1_000_000_000_i64 + (m >> 40) as i64;
        let frac = 0.5 + (m & ((1 << 40) - 1)) as f64 / 2f64.powi(40);
        let exact = LongPhase::new(whole, frac);
        let err = nco.phase_cyc().minus(exact).abs();
        assert!(err < 1e-9, "long-phase error {err} cycles");
        let plain_err = (plain - exact.to_f64()).abs();
        assert!(plain_err > 10.0 * err, "plain {plain_err} vs long {err}");
        // And the NCO's own advance (rate * T) agrees with the exact sum to ~1e-9 cycle too.
        let mut nco2 = CarrierNco::new(LongPhase::ZERO, dphi / 1e-3);
        for _ in 0..n {
            nco2.advance(1e-3);
        }
        let exact2 = LongPhase::new(
            (m >> 40) as i64,
            (m & ((1 << 40) - 1)) as f64 / 2f64.powi(40),
        );
        assert!(nco2.phase_cyc().minus(exact2).abs() < 1e-6);
    }

    #[test]
    fn code_rate_is_carrier_aided() {
        let mut c = CodeNco::new(LongPhase::ZERO, 10.23e6, 1_202.025e6);
        c.set_rate_carrier_aided(1_202.025, 0.5);
        // 1 ppm Doppler -> +10.23 chips/s, plus the DLL's 0.5.
        assert!((c.rate_cps() - (10.23e6 + 10.23 + 0.5)).abs() < 1e-6);
        let (s, e) = c.advance(1e-3);
        assert!((e.minus(s) - c.rate_cps() * 1e-3).abs() < 1e-9);
    }
}
