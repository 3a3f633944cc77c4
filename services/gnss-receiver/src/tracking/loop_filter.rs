//! Loop filters in state-space form: the 3rd-order (or 2nd-order) PLL with FLL assist, and
//! the 1st- or 2nd-order DLL.
//!
//! ## Structure (Kaplan & Hegarty 2nd ed., table 5.6 and the FLL-assisted PLL of p. 181)
//! Natural frequencies from the noise bandwidth: 3rd order `omega0 = Bn / 0.7845`,
//! `a3 = 1.1`, `b3 = 2.4`; 2nd order `omega0 = Bn / 0.53`, `a2 = 1.414`; 1st order
//! `omega0 = 4 Bn`. Integrators are Kaplan's trapezoidal "digital integrators"
//! (`y_n = y_{n-1} + T x_n`, output `(y_n + y_{n-1}) / 2`). The 3rd-order PLL with 2nd-order
//! FLL assist, phase error `e` (cycles) and frequency error `e_f` (Hz):
//!
//! ```text
//! a'   = a + T (omega0^3 e + omega0f^2 e_f)                    frequency rate, Hz/s
//! w'   = w + T ((a + a')/2 + a3 omega0^2 e + a2 omega0f e_f)   frequency, Hz
//! f    = (w + w')/2 + b3 omega0 e                              NCO Doppler of the next interval
//! ```
//!
//! The states are the physical frequency and frequency-rate estimates, and the bandwidths
//! enter only the gains: changing a bandwidth mid-stream changes the next correction, never
//! the states, so there is no transient ([`CarrierLoopFilter::set_bandwidths`]); re-expressing
//! the loop in residuals of a feed-forward (INS aiding) is a shift of the states
//! ([`CarrierLoopFilter::shift_states`]).
//!
//! ## The discrete loop and its real bandwidth
//! The filter sits in the loop of [`super::channel`]: the NCO holds each output for one whole
//! interval, the discriminator measures the mean error over the interval it integrated, so
//! the correction from interval k drives interval k+1. [`noise_bandwidth_hz`] computes the
//! noise bandwidth of exactly that loop from its closed-loop impulse response
//! (`Bn = sum h_k^2 / (2 T)`, for white discriminator noise to the interval-mean NCO phase).
//! At T = 1 ms a 42 Hz design has 45.5 Hz, 10 -> 10.19, 30 -> 31.7, 60 -> 67.4, 1 -> 1.000
//! (the tracking oracle's figures, reproduced by the tests). [`design_bandwidth_hz`] inverts
//! it (the BnT correction).
//!
//! Steady-state errors of the discrete loop equal the continuous ones exactly (the last
//! integrator must ramp at the input's highest derivative): 3rd order `theta_e = jerk /
//! omega0^3`, 2nd order `accel / omega0^2`, 1st order `velocity / omega0`.

use serde::{Deserialize, Serialize};

/// Kaplan table 5.6, 3rd order: `Bn = 0.7845 omega0`.
pub const THIRD_ORDER_BN_PER_OMEGA0: f64 = 0.7845;
/// Kaplan table 5.6, 3rd order: `a3`.
pub const THIRD_ORDER_A3: f64 = 1.1;
/// Kaplan table 5.6, 3rd order: `b3`.
pub const THIRD_ORDER_B3: f64 = 2.4;
/// Kaplan table 5.6, 2nd order: `Bn = 0.53 omega0`.
pub const SECOND_ORDER_BN_PER_OMEGA0: f64 = 0.53;
/// Kaplan table 5.6, 2nd order: `a2`.
pub const SECOND_ORDER_A2: f64 = 1.414;
/// Kaplan table 5.6, 1st order: `Bn = omega0 / 4`.
pub const FIRST_ORDER_BN_PER_OMEGA0: f64 = 0.25;

/// Loop order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoopOrder {
    /// Tracks a phase step; a constant rate leaves `rate / omega0`.
    First,
    /// Tracks a rate; a constant acceleration leaves `accel / omega0^2`.
    Second,
    /// Tracks an acceleration; a constant jerk leaves `jerk / omega0^3`.
    Third,
}

impl LoopOrder {
    /// `omega0` (rad/s) of a loop of this order with noise bandwidth `bn_hz` (Kaplan
    /// table 5.6).
    pub fn omega0_radps(self, bn_hz: f64) -> f64 {
        match self {
            LoopOrder::First => bn_hz / FIRST_ORDER_BN_PER_OMEGA0,
            LoopOrder::Second => bn_hz / SECOND_ORDER_BN_PER_OMEGA0,
            LoopOrder::Third => bn_hz / THIRD_ORDER_BN_PER_OMEGA0,
        }
    }

    /// Steady-state error (same unit as the phase) for a constant `n`-th derivative of the
    /// input, n = the order (velocity, acceleration, jerk): `d^n / omega0^n` (Kaplan
    /// table 5.6).
    pub fn steady_state_error(self, bn_hz: f64, derivative: f64) -> f64 {
        let w0 = self.omega0_radps(bn_hz);
        match self {
            LoopOrder::First => derivative / w0,
            LoopOrder::Second => derivative / (w0 * w0),
            LoopOrder::Third => derivative / (w0 * w0 * w0),
        }
    }
}

/// Thermal phase variance of a coherent (pilot) PLL, `Bn / (C/N0)` rad^2 (Kaplan ch. 5
/// PLL thermal noise without the squaring loss; tracking oracle). `cn0_hz` linear.
pub fn thermal_phase_variance_rad2(bn_hz: f64, cn0_hz: f64) -> f64 {
    bn_hz / cn0_hz
}

/// Phase variance of a Wiener-frequency oscillator of phase PSD `psd_rad2ps3` (rad^2/s^3)
/// through a 3rd-order loop of bandwidth `bn_hz`: `S / (2 (a3 b3 - 1) omega0^3)`
/// (= 0.3049 S / omega0^3, tracking oracle).
pub fn oscillator_phase_variance_rad2(psd_rad2ps3: f64, bn_hz: f64) -> f64 {
    let w0 = LoopOrder::Third.omega0_radps(bn_hz);
    psd_rad2ps3 / (2.0 * (THIRD_ORDER_A3 * THIRD_ORDER_B3 - 1.0) * w0 * w0 * w0)
}

/// The carrier loop filter: a 2nd- or 3rd-order PLL with an FLL assist one order lower
/// (Kaplan p. 181). Phase errors in cycles, frequency errors and the output in Hz; the
/// states are the loop's frequency (Hz) and frequency-rate (Hz/s) estimates.
#[derive(Debug, Clone, PartialEq)]
pub struct CarrierLoopFilter {
    order: LoopOrder,
    t_s: f64,
    pll_omega0_radps: f64,
    fll_omega0_radps: f64,
    freq_hz: f64,
    freq_rate_hz_per_s: f64,
}

impl CarrierLoopFilter {
    /// A filter of PLL order `order` (second or third; first is taken as second) at update
    /// interval `t_s`, PLL bandwidth `pll_bn_hz` (0 = PLL off) and FLL bandwidth `fll_bn_hz`
    /// (0 = FLL off), starting at frequency `freq_hz` with zero rate.
    pub fn new(order: LoopOrder, t_s: f64, pll_bn_hz: f64, fll_bn_hz: f64, freq_hz: f64) -> Self {
        let order = match order {
            LoopOrder::First => LoopOrder::Second,
            o => o,
        };
        let mut f = CarrierLoopFilter {
            order,
            t_s,
            pll_omega0_radps: 0.0,
            fll_omega0_radps: 0.0,
            freq_hz,
            freq_rate_hz_per_s: 0.0,
        };
        f.set_bandwidths(pll_bn_hz, fll_bn_hz);
        f
    }

    /// Changes the PLL and FLL noise bandwidths (Hz, 0 = off) from the next update on. The
    /// states are untouched.
    pub fn set_bandwidths(&mut self, pll_bn_hz: f64, fll_bn_hz: f64) {
        self.pll_omega0_radps = self.order.omega0_radps(pll_bn_hz.max(0.0));
        // The FLL assist is one order below the PLL.
        let fll_order = match self.order {
            LoopOrder::Third => LoopOrder::Second,
            _ => LoopOrder::First,
        };
        self.fll_omega0_radps = fll_order.omega0_radps(fll_bn_hz.max(0.0));
    }

    /// One update with the phase error (cycles; 0 when the PLL is off) and the frequency
    /// error (Hz; 0 when the FLL is off) of the interval just integrated; returns the NCO
    /// Doppler (Hz) for the next interval.
    pub fn update(&mut self, phase_error_cyc: f64, freq_error_hz: f64) -> f64 {
        let t = self.t_s;
        let (w0, wf) = (self.pll_omega0_radps, self.fll_omega0_radps);
        let (e, ef) = (phase_error_cyc, freq_error_hz);
        let w = self.freq_hz;
        match self.order {
            LoopOrder::Third => {
                let a = self.freq_rate_hz_per_s;
                let a_new = a + t * (w0 * w0 * w0 * e + wf * wf * ef);
                let w_new = w + t
                    * (0.5 * (a + a_new)
                        + THIRD_ORDER_A3 * w0 * w0 * e
                        + SECOND_ORDER_A2 * wf * ef);
                self.freq_rate_hz_per_s = a_new;
                self.freq_hz = w_new;
                0.5 * (w + w_new) + THIRD_ORDER_B3 * w0 * e
            }
            _ => {
                let w_new = w + t * (w0 * w0 * e + wf * ef);
                self.freq_hz = w_new;
                0.5 * (w + w_new) + SECOND_ORDER_A2 * w0 * e
            }
        }
    }

    /// The proportional path's gain: the part of the next NCO Doppler that is the phase
    /// error times this (Hz per cycle), not in the frequency state.
    pub fn proportional_gain_hz_per_cyc(&self) -> f64 {
        match self.order {
            LoopOrder::Third => THIRD_ORDER_B3 * self.pll_omega0_radps,
            _ => SECOND_ORDER_A2 * self.pll_omega0_radps,
        }
    }

    /// Subtracts a feed-forward's frequency (Hz) and frequency rate (Hz/s) from the states
    /// (negative values add it back): the switch between total and residual states.
    pub fn shift_states(&mut self, delta_freq_hz: f64, delta_freq_rate_hz_per_s: f64) {
        self.freq_hz -= delta_freq_hz;
        if self.order == LoopOrder::Third {
            self.freq_rate_hz_per_s -= delta_freq_rate_hz_per_s;
        }
    }

    /// Sets the states (acquisition).
    pub fn reset(&mut self, freq_hz: f64, freq_rate_hz_per_s: f64) {
        self.freq_hz = freq_hz;
        self.freq_rate_hz_per_s = if self.order == LoopOrder::Third {
            freq_rate_hz_per_s
        } else {
            0.0
        };
    }

    /// Frequency state, Hz.
    pub fn freq_hz(&self) -> f64 {
        self.freq_hz
    }

    /// Frequency-rate state, Hz/s (0 for a 2nd-order PLL).
    pub fn freq_rate_hz_per_s(&self) -> f64 {
        self.freq_rate_hz_per_s
    }

    /// PLL order.
    pub fn order(&self) -> LoopOrder {
        self.order
    }
}

/// The code loop filter: 1st or 2nd order (a 3rd order is taken as 2nd). Errors in chips,
/// output (the code NCO's correction to the carrier-aided rate) in chips/s.
#[derive(Debug, Clone, PartialEq)]
pub struct CodeLoopFilter {
    order: LoopOrder,
    t_s: f64,
    omega0_radps: f64,
    rate_cps: f64,
}

impl CodeLoopFilter {
    /// A filter of order `order` at interval `t_s` and bandwidth `bn_hz`, zero state.
    pub fn new(order: LoopOrder, t_s: f64, bn_hz: f64) -> Self {
        let order = match order {
            LoopOrder::Third => LoopOrder::Second,
            o => o,
        };
        CodeLoopFilter {
            order,
            t_s,
            omega0_radps: order.omega0_radps(bn_hz),
            rate_cps: 0.0,
        }
    }

    /// Changes the bandwidth (Hz) from the next update on; the state is untouched.
    pub fn set_bandwidth(&mut self, bn_hz: f64) {
        self.omega0_radps = self.order.omega0_radps(bn_hz.max(0.0));
    }

    /// One update with the code error (chips) of the interval just integrated; returns the
    /// rate correction (chips/s) for the next interval.
    pub fn update(&mut self, code_error_chips: f64) -> f64 {
        let w0 = self.omega0_radps;
        let e = code_error_chips;
        match self.order {
            LoopOrder::First => w0 * e,
            _ => {
                let r = self.rate_cps;
                let r_new = r + self.t_s * w0 * w0 * e;
                self.rate_cps = r_new;
                0.5 * (r + r_new) + SECOND_ORDER_A2 * w0 * e
            }
        }
    }

    /// Sets the rate state, chips/s.
    pub fn reset(&mut self, rate_cps: f64) {
        self.rate_cps = rate_cps;
    }

    /// Rate state, chips/s.
    pub fn rate_cps(&self) -> f64 {
        self.rate_cps
    }
}

/// One loop of the channel's timing with a unit-gain linear discriminator: the NCO holds the
/// filter's output over each interval, the discriminator returns the mean error over it.
/// `input(k)` is the true phase at the start of interval k (the mean over the interval is
/// taken as the mean of its two ends); `noise(k)` is added to the discriminator output.
/// Returns the sequence of interval-mean errors (true minus NCO, without the noise).
fn run_linear_loop(
    order: LoopOrder,
    bn_hz: f64,
    t_s: f64,
    n: usize,
    mut input: impl FnMut(usize) -> f64,
    mut noise: impl FnMut(usize) -> f64,
    mut on_error: impl FnMut(usize, f64),
) {
    let mut carrier = CarrierLoopFilter::new(order, t_s, bn_hz, 0.0, 0.0);
    let mut code = CodeLoopFilter::new(order, t_s, bn_hz);
    let mut phase = 0.0;
    let mut rate = 0.0;
    let mut theta0 = input(0);
    for k in 0..n {
        let theta1 = input(k + 1);
        let mean_nco = phase + 0.5 * rate * t_s;
        let err = 0.5 * (theta0 + theta1) - mean_nco;
        on_error(k, err);
        let e = err + noise(k);
        phase += rate * t_s;
        rate = match order {
            LoopOrder::First => code.update(e),
            _ => carrier.update(e, 0.0),
        };
        theta0 = theta1;
    }
}

/// Noise bandwidth (Hz) of the discrete loop the channel runs (filter of `order` designed
/// for `bn_design_hz`, update interval `t_s`, one-interval NCO hold, interval-mean
/// discriminator), from its closed-loop impulse response: `sum h_k^2 / (2 T)`.
pub fn noise_bandwidth_hz(order: LoopOrder, bn_design_hz: f64, t_s: f64) -> f64 {
    let w0 = order.omega0_radps(bn_design_hz);
    let n = (80.0 / (w0 * t_s)).ceil() as usize + 200;
    let mut sum = 0.0;
    // Unit impulse of discriminator noise at k = 0 and no input: the response of the
    // interval-mean NCO phase is h_k = -err_k (h_0 = 0: the NCO moves from k = 1 on).
    run_linear_loop(
        order,
        bn_design_hz,
        t_s,
        n,
        |_| 0.0,
        |k| if k == 0 { 1.0 } else { 0.0 },
        |_, err| sum += err * err,
    );
    sum / (2.0 * t_s)
}

/// The design bandwidth (Hz) whose discrete loop has noise bandwidth `bn_effective_hz`
/// (inverse of [`noise_bandwidth_hz`] by bisection): 42 Hz effective at 1 ms needs a
/// ~38.9 Hz design.
pub fn design_bandwidth_hz(order: LoopOrder, bn_effective_hz: f64, t_s: f64) -> f64 {
    let (mut lo, mut hi) = (0.3 * bn_effective_hz, bn_effective_hz);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if noise_bandwidth_hz(order, mid, t_s) < bn_effective_hz {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 1e-3;

    /// The last interval-mean error of a noise-free loop driven by `input`.
    fn final_error(order: LoopOrder, bn: f64, secs: f64, input: impl Fn(f64) -> f64) -> f64 {
        let n = (secs / T) as usize;
        let mut last = 0.0;
        run_linear_loop(
            order,
            bn,
            T,
            n,
            |k| input(k as f64 * T),
            |_| 0.0,
            |_, e| last = e,
        );
        last
    }

    /// Step, ramp, acceleration and jerk responses per order: zero where the order tracks
    /// the derivative, the closed form d^n / omega0^n where it is the order's limit.
    #[test]
    fn steady_state_errors_per_order() {
        let cases: [(LoopOrder, f64); 3] = [
            (LoopOrder::First, 2.0),
            (LoopOrder::Second, 10.0),
            (LoopOrder::Third, 18.0),
        ];
        for (order, bn) in cases {
            let secs = 60.0 / order.omega0_radps(bn) + 2.0;
            let step = final_error(order, bn, secs, |_| 0.3);
            let ramp = final_error(order, bn, secs, |t| 5.0 * t);
            let acc = final_error(order, bn, secs, |t| 0.5 * 40.0 * t * t);
            let jerk = final_error(order, bn, secs, |t| 100.0 * t * t * t / 6.0);
            assert!(step.abs() < 1e-6 * 0.3, "{order:?} step {step}");
            match order {
                LoopOrder::First => {
                    let want = order.steady_state_error(bn, 5.0);
                    assert!((ramp / want - 1.0).abs() < 1e-6, "{ramp} vs {want}");
                }
                LoopOrder::Second => {
                    assert!(ramp.abs() < 1e-6 * 5.0);
                    let want = order.steady_state_error(bn, 40.0);
                    assert!((acc / want - 1.0).abs() < 1e-6, "{acc} vs {want}");
                }
                LoopOrder::Third => {
                    assert!(
                        ramp.abs() < 1e-6 * 5.0 && acc.abs() < 1e-6 * 20.0,
                        "{ramp} {acc}"
                    );
                    let want = order.steady_state_error(bn, 100.0);
                    assert!((jerk / want - 1.0).abs() < 1e-6, "{jerk} vs {want}");
                }
            }
        }
    }

    /// The discrete loop's real noise bandwidth: the oracle's figures for Kaplan's 3rd-order
    /// loop at 1 ms, and the design correction that hits a target.
    #[test]
    fn discrete_noise_bandwidth_matches_the_oracle() {
        for (design, eff) in [
            (1.0, 1.000),
            (10.0, 10.19),
            (30.0, 31.7),
            (42.0, 45.5),
            (60.0, 67.4),
        ] {
            let b = noise_bandwidth_hz(LoopOrder::Third, design, T);
            assert!((b - eff).abs() < 0.006 * eff, "{design} Hz: {b} vs {eff}");
        }
        // Small BnT: the discrete bandwidth is the design's, every order.
        for order in [LoopOrder::First, LoopOrder::Second, LoopOrder::Third] {
            let b = noise_bandwidth_hz(order, 0.5, T);
            assert!((b / 0.5 - 1.0).abs() < 2e-3, "{order:?}: {b}");
        }
        let d = design_bandwidth_hz(LoopOrder::Third, 42.0, T);
        assert!((noise_bandwidth_hz(LoopOrder::Third, d, T) - 42.0).abs() < 1e-3);
        assert!((38.0..40.0).contains(&d), "{d}");
    }

    /// A bandwidth change mid-stream is transient-free: a 3rd-order loop in steady state on a
    /// frequency ramp (zero error) switched from 42 Hz to 1 Hz stays at zero error; the
    /// states are unchanged by the switch.
    #[test]
    fn bandwidth_change_has_no_transient() {
        let mut f = CarrierLoopFilter::new(LoopOrder::Third, T, 42.0, 0.0, 0.0);
        let (mut phase, mut doppler) = (0.0f64, 0.0f64);
        let truth = |t: f64| 100.0 * t + 0.5 * 30.0 * t * t; // cycles: 100 Hz + 30 Hz/s
        let mut max_after = 0.0f64;
        for k in 0..20_000 {
            let t0 = k as f64 * T;
            let err = 0.5 * (truth(t0) + truth(t0 + T)) - (phase + 0.5 * doppler * T);
            if k == 10_000 {
                let (w, a) = (f.freq_hz(), f.freq_rate_hz_per_s());
                f.set_bandwidths(1.0, 0.0);
                assert_eq!((w, a), (f.freq_hz(), f.freq_rate_hz_per_s()));
                assert!(err.abs() < 1e-9);
            }
            if k > 10_000 {
                max_after = max_after.max(err.abs());
            }
            phase += doppler * T;
            doppler = f.update(err, 0.0);
        }
        assert!(max_after < 1e-8, "{max_after}");
        assert!((f.freq_rate_hz_per_s() - 30.0).abs() < 1e-6);
    }

    /// FLL assist: a 2nd-order FLL alone (PLL off) tracks a frequency ramp with zero
    /// frequency error and a constant frequency acceleration d with d / omega0f^2; the
    /// 1st-order FLL of a 2nd-order PLL leaves rate / omega0f on a ramp. Exact in discrete
    /// time as for the phase loops.
    #[test]
    fn fll_assist_steady_state() {
        let (rate, jerk) = (200.0, 50.0); // Hz/s, Hz/s^2
        let cases = [
            (
                LoopOrder::Third,
                10.0,
                jerk,
                LoopOrder::Second.steady_state_error(10.0, jerk),
            ),
            (LoopOrder::Third, 10.0, 0.0, 0.0),
            (
                LoopOrder::Second,
                5.0,
                0.0,
                LoopOrder::First.steady_state_error(5.0, rate),
            ),
        ];
        for (order, bn, d, want) in cases {
            let mut f = CarrierLoopFilter::new(order, T, 0.0, bn, 0.0);
            let truth_f = |t: f64| rate * t + 0.5 * d * t * t;
            let (mut nco, mut ef) = (0.0, 0.0);
            for k in 0..20_000 {
                ef = truth_f((k as f64 + 0.5) * T) - nco;
                nco = f.update(0.0, ef);
            }
            assert!(
                (ef - want).abs() < 1e-6 * (1.0 + want.abs()),
                "{order:?}: {ef} vs {want}"
            );
        }
    }

    #[test]
    fn closed_form_figures_of_the_oracle() {
        let deg = |rad2: f64| rad2.sqrt().to_degrees();
        // sigma_osc(S = 11): 124 deg @0.7 Hz, 73 @1, 26 @2, 6.5 @5 (oracle).
        for (bn, want) in [(0.7, 124.0), (1.0, 73.0), (2.0, 26.0), (5.0, 6.5)] {
            let s = deg(oscillator_phase_variance_rad2(11.0, bn));
            assert!((s / want - 1.0).abs() < 0.02, "{bn}: {s} vs {want}");
        }
        // theta_e of the full 50 g/s jerk at L3 (707,760 deg/s^3): 4.61 deg @42 Hz, 12.7 @30.
        let jerk = 707_760.0;
        let e = LoopOrder::Third.steady_state_error(42.0, jerk);
        assert!((e - 4.61).abs() < 0.02, "{e}");
        assert!((LoopOrder::Third.steady_state_error(30.0, jerk) - 12.7).abs() < 0.05);
    }
}
