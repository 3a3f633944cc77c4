//! Measurement-level observables (`gnss.mode = "spp"`), the receiver model that stands in
//! for the tracking loops: the signal environment of [`crate::sim::environment`] (geometry from broadcast ephemerides, receiver clock, atmosphere,
//! C/N0 with antenna pattern and jamming), and code/carrier/Doppler noise and loss of lock
//! from the tracking-loop formulas of `shared/reference/tracking-oracle.md` (Kaplan &
//! Hegarty 2nd ed. ch. 5) instead of loops. The correlator-level tracking receiver
//! (`crate::tracking::bank`) sits behind the same [`Observables`] trait.
//!
//! Per tracked satellite at true reception time t (GPS time), antenna at r (ECEF):
//! - light time: tau = |R3(omega_e tau) r_s(t - tau) - r| / c, iterated (Sagnac rotation
//!   of the satellite position into the ECEF frame of reception);
//! - pseudorange P = rho + c (dt_r - dt_s) + I + T + e_code, with dt_s the broadcast
//!   satellite clock incl. relativity minus gamma TGD, gamma = (f_L1 / f)^2 (GPS orbits);
//! - carrier phase L = (rho + c (dt_r - dt_s) - I + T) / lambda + N + e_phase, cycles,
//!   N a random integer drawn at each (re)lock (the phase is the accumulated geometric range
//!   change, written in closed form);
//! - Doppler D = -(los . (v_s - v_r) + c (ddt_r - ddt_s)) / lambda + e_dop, Hz (positive
//!   for an approaching satellite, as RINEX);
//! - I: Klobuchar scaled by (f_L1 / f)^2 (code delay, carrier advance); T: Saastamoinen.
//!   The same models correct the SPP, so with atmosphere on the only errors are the
//!   receiver's (no residual atmosphere, multipath or SISRE is simulated: not done).
//!
//! Noise (C/N0 = (C/N0)_eff linear, Hz; T the coherent integration time):
//! - code: sigma = sqrt(Bn_dll D / (2 C/N0)) chips (coherent DLL, pilot), times
//!   sqrt(1 + 2 / ((2 - D) T C/N0)) for a data signal (noncoherent EMLP squaring loss);
//! - carrier: sigma^2 = Bn_pll / (C/N0) rad^2 (pilot), times (1 + 1 / (2 T C/N0)) (Costas);
//! - Doppler: carrier-phase-derived over `doppler_interval_s` T_d:
//!   sigma_D = sqrt(2) sigma_phase / (2 pi T_d) Hz (two independent phase samples);
//! - each is a first-order Gauss-Markov sequence with the loop's correlation time
//!   1 / (4 Bn) (code, phase) and T_d (Doppler), so 1 ms epochs have the right spectrum.
//!
//! Loss of lock (oracle): carrier when 3 sigma_PLL + theta_e > 90 deg (pilot) / 45 deg
//! (Costas), sigma_PLL^2 = thermal + the oscillator's phase variance through the 3rd-order
//! loop at the signal's carrier (`int S_phi |1 - H|^2 df` of the configured power-law
//! oscillator, [`crate::tracking::jitter::pll_oscillator_phase_variance_rad2`]; the paper's
//! Wiener-frequency oscillator gives 0.3049 S_f / omega0^3, omega0 = Bn / 0.7845,
//! S_f = S (f / f_ref)^2), theta_e = |LOS jerk| / omega0^3 with the truth LOS jerk; no carrier and no Doppler then, and the next locked epoch has a new
//! ambiguity and the RINEX LLI bit 0. Code when 3 sigma_DLL > D / 2 chips (the carrier-aided
//! DLL's dynamic error is neglected): no pseudorange.

use crate::aiding::EpochAiding;
use crate::gnss::{C_MPS, GpsTime, SatId};
use crate::observables::{ChannelObs, EpochObs, Observables};
use crate::sim::environment::SignalEnvironment;
use crate::tracking::jitter::pll_oscillator_phase_variance_rad2;
use crate::tracking::jitter::{dll_sigma_chips, omega0_3rd_order, pll_sigma_rad};
use navbox_common::config::ConfigError;
use navbox_common::rng::{self, NavRng};
use navbox_trajectory::TruthSample;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::PI;

/// `[gnss.measurement]`: the measurement-level model's loop parameters (its noise and
/// loss-of-lock rules). Defaults: DLL 0.1 Hz / 1 chip, PLL 42 Hz (3rd order, the paper's
/// unaided receiver), T = 1 ms, Doppler over 0.1 s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeasurementModelConfig {
    pub dll_bw_hz: f64,
    /// Early-late spacing D, chips.
    pub dll_spacing_chips: f64,
    /// PLL noise bandwidth (3rd-order loop), Hz.
    pub pll_bw_hz: f64,
    /// INS-aided carrier loop bandwidth, Hz: while the nav computer's aiding is valid and
    /// fresh, the carrier loops run at this bandwidth and their dynamic stress is the LOS
    /// jerk the aiding leaves (truth minus the aiding extrapolated to the epoch). Unset: the
    /// aiding is received but not used (the loops stay at `pll_bw_hz`).
    pub aided_pll_bw_hz: Option<f64>,
    /// Aiding older than this at an epoch (from its time of validity) is stale: the loops
    /// widen back to `pll_bw_hz`, s.
    pub aiding_max_age_s: f64,
    /// Coherent integration time T, s.
    pub integration_s: f64,
    /// Doppler measurement interval T_d, s.
    pub doppler_interval_s: f64,
}

impl Default for MeasurementModelConfig {
    fn default() -> Self {
        MeasurementModelConfig {
            dll_bw_hz: 0.1,
            dll_spacing_chips: 1.0,
            pll_bw_hz: 42.0,
            aided_pll_bw_hz: None,
            aiding_max_age_s: 0.1,
            integration_s: 1e-3,
            doppler_interval_s: 0.1,
        }
    }
}

impl MeasurementModelConfig {
    /// Checks ranges; the error names the key under `prefix` (e.g. `gnss.measurement`).
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let err =
            |k: &str, p: String| Err(ConfigError::new("scenario", format!("{prefix}.{k}"), p));
        for (k, v, lo, hi) in [
            ("dll_bw_hz", self.dll_bw_hz, 1e-4, 100.0),
            ("pll_bw_hz", self.pll_bw_hz, 0.1, 500.0),
            ("integration_s", self.integration_s, 1e-4, 0.1),
            ("doppler_interval_s", self.doppler_interval_s, 1e-3, 10.0),
            ("aiding_max_age_s", self.aiding_max_age_s, 1e-4, 10.0),
            (
                "aided_pll_bw_hz",
                self.aided_pll_bw_hz.unwrap_or(1.0),
                0.1,
                500.0,
            ),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return err(k, format!("must be in [{lo}, {hi}], got {v}"));
            }
        }
        if !(self.dll_spacing_chips > 0.0 && self.dll_spacing_chips < 2.0) {
            return err(
                "dll_spacing_chips",
                format!("must be in (0, 2), got {}", self.dll_spacing_chips),
            );
        }
        Ok(())
    }
}

/// Per-satellite tracking state (kept while the satellite is out of view, so its RNG stream
/// continues and the other channels are unaffected by its presence).
#[derive(Debug, Clone)]
struct ChannelState {
    rng: NavRng,
    last_t: Option<GpsTime>,
    /// Normalised (unit-variance) Gauss-Markov noise states: code, phase, Doppler.
    gm: [f64; 3],
    carrier_locked: bool,
    ambiguity_cyc: f64,
    /// Lock was lost (or the channel dropped) since the last reported phase.
    lli_pending: bool,
}

/// The measurement-level observables model.
pub struct MeasurementObservables {
    cfg: MeasurementModelConfig,
    env: SignalEnvironment,
    seed: u64,
    states: BTreeMap<SatId, ChannelState>,
    selected: Vec<SatId>,
    out: EpochObs,
}

impl MeasurementObservables {
    pub fn new(cfg: &MeasurementModelConfig, env: SignalEnvironment, seed: u64) -> Self {
        let n = env.config().channels;
        MeasurementObservables {
            cfg: cfg.clone(),
            env,
            seed,
            states: BTreeMap::new(),
            selected: Vec::with_capacity(n),
            out: EpochObs {
                channels: Vec::with_capacity(n),
                ..Default::default()
            },
        }
    }

    pub fn config(&self) -> &MeasurementModelConfig {
        &self.cfg
    }
}

fn gm_step(x: &mut f64, dt_s: Option<f64>, tau_s: f64, rng: &mut NavRng) {
    let z: f64 = StandardNormal.sample(rng);
    match dt_s {
        Some(dt) => {
            let phi = (-dt.max(0.0) / tau_s).exp();
            *x = phi * *x + (1.0 - phi * phi).sqrt() * z;
        }
        None => *x = z,
    }
}

impl Observables for MeasurementObservables {
    fn epoch(&mut self, t: GpsTime, truth: &TruthSample, aiding: EpochAiding<'_>) -> &EpochObs {
        self.env.advance_clock(t, &truth.specific_force_body_mps2);
        let r = truth.pos_ecef_m;
        if self.env.reselect_if_due(t, &r) {
            // A satellite dropped from the channels loses lock.
            for s in &self.selected {
                if !self.env.selected().contains(s)
                    && let Some(cs) = self.states.get_mut(s)
                {
                    cs.carrier_locked = false;
                    cs.lli_pending = true;
                    cs.last_t = None;
                }
            }
            self.selected.clear();
            self.selected.extend_from_slice(self.env.selected());
        }
        let mask = self.env.config().elevation_mask_deg.to_radians();
        let dt_r = self.env.clock_bias_s();
        let ddt_r = self.env.clock_drift_s_per_s();
        let osc = self.env.oscillator().power_law;
        self.out.channels.clear();
        self.out.t_gps = Some(t);
        self.out.t_rx = Some(t.add_s(dt_r));
        self.out.clock_bias_s = dt_r;
        self.out.clock_drift_s_per_s = ddt_r;
        // Aiding: valid, fresh, and an aided bandwidth configured; checked here once for the
        // epoch. The model has no correlation intervals: the latest aiding holds for the
        // whole epoch, a switch inside it changes nothing.
        let t_ns = navbox_common::time::s_to_ns(truth.t_s);
        let aided = match (self.cfg.aided_pll_bw_hz, aiding.latest) {
            (Some(bw), Some(a))
                if crate::aiding::age_if_usable(a, t_ns, self.cfg.aiding_max_age_s).is_ok() =>
            {
                Some((bw, crate::aiding::extrapolate(a, t_ns)))
            }
            _ => None,
        };
        self.out.aided = aided.is_some();
        let bn = aided.map_or(self.cfg.pll_bw_hz, |(bw, _)| bw);
        for i in 0..self.selected.len() {
            let sat = self.selected[i];
            let Some(g) = self.env.signal(sat, t, truth.t_s, &r, &truth.vel_ecef_mps) else {
                continue;
            };
            if g.el_rad < mask {
                continue;
            }
            let cfg = &self.cfg;
            let sp = g.params;
            let f = sp.carrier_hz;
            let lambda = sp.wavelength_m();
            let (iono, trop, dts) = (g.iono_m, g.trop_m, g.sat_clock_s);
            let el_deg = g.el_rad.to_degrees();
            let cn0_hz = g.cn0_eff_hz;
            let t_int = cfg.integration_s;
            let sig_code_chips = dll_sigma_chips(
                cfg.dll_bw_hz,
                cfg.dll_spacing_chips,
                cn0_hz,
                t_int,
                sp.pilot,
            );
            let sig_phase_rad = pll_sigma_rad(bn, cn0_hz, t_int, sp.pilot);
            let sig_pll_total =
                (sig_phase_rad.powi(2) + pll_oscillator_phase_variance_rad2(&osc, f, bn)).sqrt();
            // The dynamics the loop must follow: all of it unaided, the residual aided.
            let jerk_ecef = match &aided {
                Some((_, k)) => truth.jerk_ecef_mps3 - k.jerk_ecef_mps3,
                None => truth.jerk_ecef_mps3,
            };
            let jerk_los_mps3 = g.los_ecef.dot(&jerk_ecef).abs();
            let theta_e = 2.0 * PI * jerk_los_mps3 / lambda / omega0_3rd_order(bn).powi(3);
            let stress_deg = (3.0 * sig_pll_total + theta_e).to_degrees();
            let limit_deg = if sp.pilot { 90.0 } else { 45.0 };
            let carrier_ok = stress_deg <= limit_deg;
            let code_ok = 3.0 * sig_code_chips <= cfg.dll_spacing_chips / 2.0;
            let sig_dop_hz = 2f64.sqrt() * sig_phase_rad / (2.0 * PI * cfg.doppler_interval_s);
            let taus = [
                1.0 / (4.0 * cfg.dll_bw_hz),
                1.0 / (4.0 * bn),
                cfg.doppler_interval_s,
            ];
            let seed = self.seed;
            let cs = self.states.entry(sat).or_insert_with(|| ChannelState {
                rng: rng::stream(seed, &format!("gnss.obs.{sat}"), 0),
                last_t: None,
                gm: [0.0; 3],
                carrier_locked: false,
                ambiguity_cyc: 0.0,
                lli_pending: false,
            });
            let dt = cs.last_t.map(|t0| t.diff_s(t0));
            for (x, tau) in cs.gm.iter_mut().zip(taus) {
                gm_step(x, dt, tau, &mut cs.rng);
            }
            cs.last_t = Some(t);
            let code_sigma_m = sig_code_chips * sp.chip_m();
            let clk_m = C_MPS * (dt_r - dts);
            let pseudorange_m =
                code_ok.then(|| g.range_m + clk_m + iono + trop + code_sigma_m * cs.gm[0]);
            let carrier_ok = carrier_ok && code_ok;
            let mut lli = 0;
            let (mut phase, mut dop) = (None, None);
            if carrier_ok {
                if !cs.carrier_locked {
                    cs.ambiguity_cyc = f64::from(cs.rng.random_range(-100_000i32..=100_000));
                    cs.carrier_locked = true;
                }
                if cs.lli_pending {
                    lli |= 1;
                    cs.lli_pending = false;
                }
                let sig_cyc = sig_phase_rad / (2.0 * PI);
                phase = Some(
                    (g.range_m + clk_m - iono + trop) / lambda
                        + cs.ambiguity_cyc
                        + sig_cyc * cs.gm[1],
                );
                // The phase's rate: geometry, clocks and the tropospheric delay following
                // the antenna's height (0.1 m/s at 500 m/s vertical; its elevation-rate
                // part, mm/s, and the ionosphere's, 0.3 mm/s, are neglected).
                let trop_rate_mps = if trop != 0.0 {
                    crate::aiding::troposphere_los(
                        &crate::aiding::Kinematics::from_truth(truth),
                        g.el_rad,
                    )
                    .range_rate_mps
                } else {
                    0.0
                };
                let rr =
                    g.range_rate_mps + trop_rate_mps + C_MPS * (ddt_r - g.sat_clock_drift_s_per_s);
                dop = Some(-rr / lambda + sig_dop_hz * cs.gm[2]);
            } else if cs.carrier_locked {
                cs.carrier_locked = false;
                cs.lli_pending = true;
            }
            self.out.channels.push(ChannelObs {
                sat,
                signal: g.signal,
                carrier_hz: f,
                elevation_deg: el_deg,
                azimuth_deg: g.az_rad.to_degrees(),
                cn0_dbhz: 10.0 * cn0_hz.log10(),
                pseudorange_m,
                carrier_phase_cyc: phase,
                doppler_hz: dop,
                lli,
                code_sigma_m,
                carrier_sigma_cyc: sig_phase_rad / (2.0 * PI),
                doppler_sigma_hz: sig_dop_hz,
                pll_stress_deg: stress_deg,
            });
        }
        &self.out
    }

    fn last(&self) -> &EpochObs {
        &self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::jamming::{cn0_eff_hz, interp};
    use crate::sim::signals::Signal;
    use crate::tracking::jitter::oscillator_phase_var_rad2;

    /// Oracle: for Rc = 10.23 Mcps, 10 log10(Q Rc) = 70.1 / 71.9 / 73.1 dB-Hz for
    /// Q = 1 / 1.5 / 2: at that J/S, (C/N0)_eff is 3 dB below C/N0 when C/N0 = Q Rc / (J/S)
    /// ... equivalently with no signal noise, (C/N0)_eff = Q Rc / (J/S).
    #[test]
    fn jamming_cn0_matches_the_oracle() {
        let rc = 10.23e6;
        for (q, expect_db) in [(1.0, 70.1), (1.5, 71.9), (2.0, 73.1)] {
            let db = 10.0 * f64::log10(q * rc);
            assert!((db - expect_db).abs() < 0.05, "{db} vs {expect_db}");
            // J/S = 0 dB with an infinite C/N0: (C/N0)_eff = Q Rc.
            let eff = cn0_eff_hz(f64::INFINITY, 1.0 / q, rc);
            assert!((10.0 * eff.log10() - db).abs() < 1e-9);
        }
        // Oracle row: 45 dB-Hz, Q = 2, J/S 50.8 dB -> 22.3 dB-Hz.
        let eff = cn0_eff_hz(10f64.powf(4.5), 10f64.powf(5.08) / 2.0, rc);
        assert!(
            (10.0 * eff.log10() - 22.3).abs() < 0.1,
            "{}",
            10.0 * eff.log10()
        );
    }

    #[test]
    fn noise_formulas() {
        // Coherent DLL, L3OC at 45 dB-Hz, 0.1 Hz, D = 1: sqrt(0.1 / (2 * 31623)) chips.
        let cn0 = 10f64.powf(4.5);
        let s = dll_sigma_chips(0.1, 1.0, cn0, 1e-3, true);
        assert!((s - 1.2574e-3).abs() < 1e-6, "{s}");
        // Oracle trap 6: 4..8 dB-Hz, coherent: 2.3..4.1 m (29.3 m chips).
        let chip = Signal::GloL3Oc.params().chip_m();
        let m8 = dll_sigma_chips(0.1, 1.0, 10f64.powf(0.8), 1e-3, true) * chip;
        let m4 = dll_sigma_chips(0.1, 1.0, 10f64.powf(0.4), 1e-3, true) * chip;
        assert!(
            (m8 - 2.6).abs() < 0.1 && (m4 - 4.1).abs() < 0.1,
            "{m8} {m4}"
        );
        // Noncoherent EMLP there: 42..117 m.
        let n4 = dll_sigma_chips(0.1, 1.0, 10f64.powf(0.4), 1e-3, false) * chip;
        assert!((n4 - 117.0).abs() < 3.0, "{n4}");
        // PLL pilot: sigma^2 = Bn / (C/N0); 42 Hz at 22.3 dB-Hz plus theta_e 4.61 deg ~ 90 deg.
        let sp = pll_sigma_rad(42.0, 10f64.powf(2.23), 1e-3, true);
        let om = omega0_3rd_order(42.0);
        let theta = 2.0 * PI * 490.0 / Signal::GloL3Oc.params().wavelength_m() / om.powi(3);
        assert!(
            (theta.to_degrees() - 4.61).abs() < 0.05,
            "{}",
            theta.to_degrees()
        );
        let rule = (3.0 * sp + theta).to_degrees();
        assert!((rule - 90.0).abs() < 2.0, "{rule}");
        // Costas adds 1 + 1/(2 T C/N0).
        let c = pll_sigma_rad(15.0, cn0, 1e-3, false) / pll_sigma_rad(15.0, cn0, 1e-3, true);
        assert!((c * c - (1.0 + 1.0 / (2e-3 * cn0))).abs() < 1e-12);
        // Oscillator jitter, S = 11: 73 deg at 1 Hz, 0.27 deg at 42 Hz.
        assert!((oscillator_phase_var_rad2(11.0, 1.0).sqrt().to_degrees() - 73.0).abs() < 1.0);
        assert!((oscillator_phase_var_rad2(11.0, 42.0).sqrt().to_degrees() - 0.27).abs() < 0.01);
    }

    #[test]
    fn interpolation_holds_the_ends() {
        let t = [[0.0, -10.0], [10.0, 0.0]];
        assert_eq!(interp(&t, -5.0), -10.0);
        assert_eq!(interp(&t, 5.0), -5.0);
        assert_eq!(interp(&t, 50.0), 0.0);
    }
}
