//! Hatch carrier smoothing of code pseudoranges (Hatch 1982; RTCA DO-229 / DO-253 use the
//! same filter with a 100 s time constant):
//!
//!   P_s(k) = P(k) / n + (1 - 1/n) (P_s(k-1) + Phi(k) - Phi(k-1)),  n = min(k, N),
//!
//! with `Phi` a carrier phase in metres ([`SmoothingCarrier`]) and N the window in epochs,
//! `window_s / dt` rounded (at least 1):
//! - the L1 carrier for an L1 code: the carrier advances the ionospheric delay with the
//!   opposite sign of the code (code-carrier divergence, 2 dI/dt), so the window is short
//!   (default 100 s, the DO-229 time constant);
//! - the divergence-free carrier for an L1 code when a second phase exists:
//!   `lambda1 L1 + 2 (lambda1 L1 - lambda2 L2) / (gamma - 1)`, gamma = (f1/f2)^2, which
//!   carries +I1 like the code (Hwang, McGraw & Bader 1999, "Enhanced differential GPS
//!   carrier-smoothed code processing using dual-frequency measurements"), so the code keeps
//!   its single-frequency noise and inter-signal biases and loses the divergence;
//! - the ionosphere-free carrier for the ionosphere-free code (no divergence either).
//!
//! Without divergence the window is long (default 600 s; beyond it the multipath of a
//! static antenna, correlated over minutes, is hardly averaged further, and a missed small
//! slip would bias the code for longer).
//!
//! The filter restarts (n = 1, the raw code) on:
//! - a loss-of-lock indicator with bit 0 set on any phase used (RINEX LLI; bit 2, "under
//!   anti-spoofing", is not a slip);
//! - a missing phase;
//! - a gap: the satellite absent at the previous epoch of the file, or the epochs more than
//!   `max_gap_s` apart;
//! - an epoch flag 1 (power failure) for every satellite;
//! - a geometry-free phase jump (`L1 - L2` in metres, dual frequency only) of more than
//!   `slip_geometry_free_m` between epochs;
//! - a code-minus-carrier jump: the raw code more than `slip_code_carrier_m` from the
//!   prediction `P_s(k-1) + Phi(k) - Phi(k-1)` (slips of many cycles, clock steps of the
//!   code only);
//! - a change of combination (the satellite moving between single and dual frequency).

use super::SatId;
use super::time::GpsTime;
use std::collections::BTreeMap;

/// The carrier a code is smoothed with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum SmoothingCarrier {
    /// L1 carrier of an L1 code (divergent: short window).
    L1,
    /// Dual-frequency divergence-free carrier of an L1 code.
    DivergenceFree,
    /// Ionosphere-free carrier of the ionosphere-free code.
    IonoFree,
}

impl SmoothingCarrier {
    pub fn as_str(self) -> &'static str {
        match self {
            SmoothingCarrier::L1 => "L1 carrier",
            SmoothingCarrier::DivergenceFree => "divergence-free dual-frequency carrier",
            SmoothingCarrier::IonoFree => "ionosphere-free carrier",
        }
    }

    /// The phase combination, m, from the L1 phase and (for the dual-frequency carriers)
    /// the second one, cycles; `f1_hz`, `f2_hz` their frequencies.
    pub fn phase_m(self, l1_cyc: f64, l2_cyc: Option<f64>, f1_hz: f64, f2_hz: f64) -> Option<f64> {
        let p1 = super::C_MPS / f1_hz * l1_cyc;
        let gamma = (f1_hz / f2_hz).powi(2);
        match (self, l2_cyc) {
            (SmoothingCarrier::L1, _) => Some(p1),
            (_, None) => None,
            (SmoothingCarrier::DivergenceFree, Some(l2)) => {
                let gf = p1 - super::C_MPS / f2_hz * l2;
                Some(p1 + 2.0 * gf / (gamma - 1.0))
            }
            (SmoothingCarrier::IonoFree, Some(l2)) => {
                let p2 = super::C_MPS / f2_hz * l2;
                Some((gamma * p1 - p2) / (gamma - 1.0))
            }
        }
    }
}

/// Smoothing settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HatchOptions {
    /// Window with the (divergent) L1 carrier, s.
    pub window_single_s: f64,
    /// Window with a dual-frequency carrier (divergence-free or ionosphere-free), s.
    pub window_dual_s: f64,
    /// Longest interval between consecutive epochs the filter bridges, s.
    pub max_gap_s: f64,
    /// Geometry-free phase jump treated as a cycle slip, m.
    pub slip_geometry_free_m: f64,
    /// Code-minus-carrier jump treated as a slip, m.
    pub slip_code_carrier_m: f64,
}

impl Default for HatchOptions {
    fn default() -> Self {
        HatchOptions {
            window_single_s: 100.0,
            window_dual_s: 600.0,
            max_gap_s: 60.0,
            slip_geometry_free_m: 0.10,
            slip_code_carrier_m: 10.0,
        }
    }
}

/// Why a satellite's filter restarted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum RestartReason {
    /// First epoch of the satellite.
    Start,
    LossOfLock,
    NoPhase,
    Gap,
    PowerFailure,
    GeometryFreeJump,
    CodeCarrierJump,
    CombinationChanged,
}

impl RestartReason {
    pub fn as_str(self) -> &'static str {
        match self {
            RestartReason::Start => "first epoch",
            RestartReason::LossOfLock => "loss of lock (LLI)",
            RestartReason::NoPhase => "no carrier phase",
            RestartReason::Gap => "gap",
            RestartReason::PowerFailure => "power failure (epoch flag 1)",
            RestartReason::GeometryFreeJump => "cycle slip (geometry-free jump)",
            RestartReason::CodeCarrierJump => "code-carrier jump",
            RestartReason::CombinationChanged => "carrier changed (a second phase missing or back)",
        }
    }
}

/// One satellite's measurement for the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HatchInput {
    /// Raw code, m.
    pub code_m: f64,
    /// Carrier phase of the same combination, m (None: missing).
    pub phase_m: Option<f64>,
    /// Geometry-free phase `lambda1 L1 - lambda2 L2`, m (dual frequency only).
    pub geometry_free_m: Option<f64>,
    /// A loss-of-lock indicator (bit 0) on a phase used.
    pub loss_of_lock: bool,
    /// What `phase_m` is.
    pub carrier: SmoothingCarrier,
}

/// The filter's output for one satellite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HatchOutput {
    /// Smoothed code, m (the raw code on a restart or without phase).
    pub code_m: f64,
    /// Epochs averaged, `n` of the recursion (1 on a restart).
    pub n: u32,
    /// The window in epochs, N.
    pub window: u32,
    /// Why the filter restarted at this epoch, if it did.
    pub restart: Option<RestartReason>,
}

impl HatchOutput {
    /// Ratio of the smoothed code's white-noise sigma to the raw code's: 1/sqrt(n) while the
    /// window fills, 1/sqrt(2N - 1) in the steady state (the first-order recursion with gain
    /// 1/N). White noise only: multipath correlated over the window is reduced less, which
    /// the caller's floor on this factor accounts for.
    pub fn white_noise_factor(&self) -> f64 {
        let n_eff = if self.n < self.window {
            f64::from(self.n)
        } else {
            f64::from(2 * self.window - 1)
        };
        1.0 / n_eff.max(1.0).sqrt()
    }
}

#[derive(Debug, Clone, Copy)]
struct State {
    carrier: SmoothingCarrier,
    n: u32,
    smoothed_m: f64,
    phase_m: f64,
    geometry_free_m: Option<f64>,
    t: GpsTime,
    epoch: usize,
}

/// Per-satellite Hatch filters over the epochs of a file.
#[derive(Debug, Clone, Default)]
pub struct HatchFilter {
    opts: HatchOptions,
    states: BTreeMap<SatId, State>,
    /// Restarts by reason (the first epoch of each satellite included).
    pub restarts: BTreeMap<RestartReason, usize>,
}

impl HatchFilter {
    pub fn new(opts: HatchOptions) -> Self {
        HatchFilter {
            opts,
            ..Default::default()
        }
    }

    /// Forget every satellite (an epoch flag 1: power failure); the next update of each
    /// restarts with [`RestartReason::PowerFailure`].
    pub fn power_failure(&mut self) {
        for s in self.states.values_mut() {
            // An epoch index that can never be "previous" marks the state as interrupted.
            s.epoch = usize::MAX;
        }
    }

    /// Smooths `input` of `sat` at file epoch `epoch` (0-based, consecutive), time `t`.
    pub fn update(
        &mut self,
        sat: SatId,
        epoch: usize,
        t: GpsTime,
        input: &HatchInput,
    ) -> HatchOutput {
        let o = self.opts;
        let window_s = match input.carrier {
            SmoothingCarrier::L1 => o.window_single_s,
            SmoothingCarrier::DivergenceFree | SmoothingCarrier::IonoFree => o.window_dual_s,
        };
        let prev = self.states.get(&sat).copied();
        let dt = prev.map_or(0.0, |p| t.diff_s(p.t));
        let window = if dt > 0.0 {
            (window_s / dt).round().clamp(1.0, 1e6) as u32
        } else {
            1
        };
        let restart = match (prev, input.phase_m) {
            (_, None) => Some(RestartReason::NoPhase),
            (None, _) => Some(RestartReason::Start),
            (Some(p), Some(phase)) => {
                if p.epoch == usize::MAX {
                    Some(RestartReason::PowerFailure)
                } else if p.carrier != input.carrier {
                    Some(RestartReason::CombinationChanged)
                } else if epoch == 0 || p.epoch != epoch - 1 || !(dt > 0.0 && dt <= o.max_gap_s) {
                    Some(RestartReason::Gap)
                } else if input.loss_of_lock {
                    Some(RestartReason::LossOfLock)
                } else if matches!((p.geometry_free_m, input.geometry_free_m),
                    (Some(a), Some(b)) if (b - a).abs() > o.slip_geometry_free_m)
                {
                    Some(RestartReason::GeometryFreeJump)
                } else if (input.code_m - (p.smoothed_m + phase - p.phase_m)).abs()
                    > o.slip_code_carrier_m
                {
                    Some(RestartReason::CodeCarrierJump)
                } else {
                    None
                }
            }
        };
        let out = match (restart, prev, input.phase_m) {
            (None, Some(p), Some(phase)) => {
                let n = (p.n + 1).min(window);
                let k = f64::from(n);
                let predicted = p.smoothed_m + phase - p.phase_m;
                HatchOutput {
                    code_m: input.code_m / k + (1.0 - 1.0 / k) * predicted,
                    n,
                    window,
                    restart: None,
                }
            }
            _ => HatchOutput {
                code_m: input.code_m,
                n: 1,
                window,
                restart,
            },
        };
        if let Some(r) = restart {
            *self.restarts.entry(r).or_insert(0) += 1;
        }
        match input.phase_m {
            Some(phase) => {
                self.states.insert(
                    sat,
                    State {
                        carrier: input.carrier,
                        n: out.n,
                        smoothed_m: out.code_m,
                        phase_m: phase,
                        geometry_free_m: input.geometry_free_m,
                        t,
                        epoch,
                    },
                );
            }
            None => {
                self.states.remove(&sat);
            }
        }
        out
    }

    /// Restarts other than the first epoch of a satellite.
    pub fn restarts_after_start(&self) -> usize {
        self.restarts
            .iter()
            .filter(|(r, _)| **r != RestartReason::Start)
            .map(|(_, n)| n)
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(code: f64, phase: f64) -> HatchInput {
        HatchInput {
            code_m: code,
            phase_m: Some(phase),
            geometry_free_m: Some(0.0),
            loss_of_lock: false,
            carrier: SmoothingCarrier::IonoFree,
        }
    }

    #[test]
    fn averages_code_noise_along_the_carrier_and_restarts_on_slips() {
        let opts = HatchOptions {
            window_dual_s: 300.0,
            ..Default::default()
        };
        let mut f = HatchFilter::new(opts);
        let sat = SatId::gps(5);
        let t0 = GpsTime::from_week_tow(1316, 518_400.0);
        // A range growing 100 m per epoch, code noise alternating +-1 m, a carrier with an
        // arbitrary constant offset.
        let mut last = None;
        for k in 0..40usize {
            let rho = 2.0e7 + 100.0 * k as f64;
            let noise = if k % 2 == 0 { 1.0 } else { -1.0 };
            let out = f.update(
                sat,
                k,
                t0.add_s(30.0 * k as f64),
                &input(rho + noise, rho - 1234.5),
            );
            // The window is known from the second epoch on (the spacing).
            assert_eq!(out.window, if k == 0 { 1 } else { 10 });
            assert_eq!(out.n, (k as u32 + 1).min(10));
            last = Some((out, rho));
        }
        let (out, rho) = last.unwrap();
        // The alternating noise is averaged down to ~1/N.
        assert!((out.code_m - rho).abs() < 0.15, "{}", out.code_m - rho);
        assert!((out.white_noise_factor() - 1.0 / 19f64.sqrt()).abs() < 1e-12);
        assert_eq!(f.restarts_after_start(), 0);

        // A loss of lock, a gap, a geometry-free jump and a code-carrier jump each restart.
        let t = |k: usize| t0.add_s(30.0 * k as f64);
        let mut i = input(2.0e7, 0.0);
        i.loss_of_lock = true;
        assert_eq!(
            f.update(sat, 40, t(40), &i).restart,
            Some(RestartReason::LossOfLock)
        );
        assert_eq!(
            f.update(sat, 42, t(42), &input(2.0e7, 0.0)).restart,
            Some(RestartReason::Gap)
        );
        let mut j = input(2.0e7, 0.0);
        j.geometry_free_m = Some(0.2);
        assert_eq!(
            f.update(sat, 43, t(43), &j).restart,
            Some(RestartReason::GeometryFreeJump)
        );
        let mut c = input(2.0e7 + 50.0, 0.0);
        c.geometry_free_m = Some(0.2);
        let out = f.update(sat, 44, t(44), &c);
        assert_eq!(out.restart, Some(RestartReason::CodeCarrierJump));
        assert_eq!((out.n, out.code_m), (1, 2.0e7 + 50.0));
        f.power_failure();
        let mut p = input(2.0e7 + 50.0, 0.0);
        p.geometry_free_m = Some(0.2);
        assert_eq!(
            f.update(sat, 45, t(45), &p).restart,
            Some(RestartReason::PowerFailure)
        );
        let mut n = p;
        n.phase_m = None;
        let out = f.update(sat, 46, t(46), &n);
        assert_eq!(out.restart, Some(RestartReason::NoPhase));
        assert_eq!(f.restarts_after_start(), 6);
    }

    #[test]
    fn dual_frequency_carriers_follow_the_code_ionosphere() {
        use crate::gnss::GPS_L1_HZ;
        use crate::gnss::signals::GPS_L2_HZ;
        // Phases of a range rho with an L1 delay I (the carrier advances by I / f^2), in
        // cycles, with arbitrary integer ambiguities.
        let (f1, f2) = (GPS_L1_HZ, GPS_L2_HZ);
        let gamma = (f1 / f2).powi(2);
        let cyc = |rho: f64, i1: f64, f: f64, amb: f64| {
            (rho - i1 * (f1 / f).powi(2)) * f / crate::gnss::C_MPS + amb
        };
        let at = |rho: f64, i1: f64| {
            let (l1, l2) = (cyc(rho, i1, f1, 1234.0), cyc(rho, i1, f2, -987.0));
            (
                SmoothingCarrier::DivergenceFree
                    .phase_m(l1, Some(l2), f1, f2)
                    .unwrap(),
                SmoothingCarrier::IonoFree
                    .phase_m(l1, Some(l2), f1, f2)
                    .unwrap(),
                SmoothingCarrier::L1.phase_m(l1, None, f1, f2).unwrap(),
            )
        };
        let (d0, i0, l0) = at(2.0e7, 3.0);
        let (d1, i1, l1) = at(2.0e7 + 500.0, 7.0);
        // Changes: divergence-free +dI (like the code), ionosphere-free none, L1 -dI.
        assert!((d1 - d0 - 504.0).abs() < 1e-6, "{}", d1 - d0);
        assert!((i1 - i0 - 500.0).abs() < 1e-6, "{}", i1 - i0);
        assert!((l1 - l0 - 496.0).abs() < 1e-6, "{}", l1 - l0);
        assert!(gamma > 1.6);
        assert!(
            SmoothingCarrier::IonoFree
                .phase_m(1.0, None, f1, f2)
                .is_none()
        );
    }
}
