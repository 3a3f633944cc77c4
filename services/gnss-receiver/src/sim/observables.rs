//! Measurement-level observables: geometry from broadcast ephemerides, receiver clock,
//! atmosphere, C/N0 with antenna pattern and jamming, and code/carrier/Doppler noise and
//! loss of lock from the tracking-loop formulas of `shared/reference/tracking-oracle.md`
//! (Kaplan & Hegarty 2nd ed. ch. 5). A correlator/tracking-loop model replaces this one
//! behind the same [`Observables`] trait.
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
//! (Costas), sigma_PLL^2 = thermal + oscillator 0.3049 S_f / omega0^3 (3rd-order loop,
//! omega0 = Bn / 0.7845, S_f = S (f / f_ref)^2), theta_e = |LOS jerk| / omega0^3 with the
//! truth LOS jerk; no carrier and no Doppler then, and the next locked epoch has a new
//! ambiguity and the RINEX LLI bit 0. Code when 3 sigma_DLL > D / 2 chips (the carrier-aided
//! DLL's dynamic error is neglected): no pseudorange.

use super::clock::{ClockConfig, ReceiverClock};
use super::signals::{Signal, SignalParams};
use crate::gnss::atmosphere::{klobuchar_l1_m, saastamoinen_m};
use crate::gnss::geometry::{l1_scale, sagnac_rotate};
use crate::gnss::rinex_nav::{GLO_VALIDITY_S, GPS_VALIDITY_S};
use crate::gnss::{C_MPS, GnssSystem, GpsTime, NavData, SatId, SatState};
use nalgebra::Vector3;
use navbox_common::config::ConfigError;
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
use navbox_common::rng::{self, NavRng};
use navbox_protocol::Aiding;
use navbox_trajectory::TruthSample;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::sync::Arc;

/// A constellation selectable in the configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SystemName {
    Gps,
    Glonass,
}

impl SystemName {
    pub fn system(self) -> GnssSystem {
        match self {
            SystemName::Gps => GnssSystem::Gps,
            SystemName::Glonass => GnssSystem::Glonass,
        }
    }
}

/// Observables settings. Defaults: GPS + GLONASS, GPS orbits with L1 C/A, GLONASS orbits
/// with L3OC, 10 deg mask, 12 channels, 45 dB-Hz at zenith, patch-antenna pattern, no
/// jammer, Q = 2, DLL 0.1 Hz / 1 chip, PLL 42 Hz (3rd order, the paper's unaided receiver), T = 1 ms, Doppler over
/// 0.1 s, ionosphere and troposphere on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservablesConfig {
    #[serde(default = "default_systems")]
    pub systems: Vec<SystemName>,
    /// Signal flown on the GPS orbits.
    #[serde(default = "default_signal_gps")]
    pub signal_gps: Signal,
    /// Signal flown on the GLONASS orbits.
    #[serde(default = "default_signal_glonass")]
    pub signal_glonass: Signal,
    #[serde(default = "default_mask")]
    pub elevation_mask_deg: f64,
    #[serde(default = "default_channels")]
    pub channels: usize,
    /// C/N0 at zenith with 0 dB antenna gain, dB-Hz.
    #[serde(default = "default_cn0")]
    pub cn0_zenith_dbhz: f64,
    /// Antenna gain relative to zenith, piecewise linear in elevation:
    /// [[elevation_deg, gain_db], ...], ascending elevation.
    #[serde(default = "default_antenna")]
    pub antenna_gain_db: Vec<[f64; 2]>,
    /// Jammer-to-signal ratio, piecewise linear in scenario time (held beyond the ends):
    /// [[t_s, js_db], ...]; empty = no jammer.
    #[serde(default)]
    pub js_profile_db: Vec<[f64; 2]>,
    /// Spectral separation coefficient Q of (C/N0)_eff = 1 / (1/(C/N0) + (J/S)/(Q Rc)).
    #[serde(default = "default_q")]
    pub jammer_q: f64,
    #[serde(default = "default_dll_bw")]
    pub dll_bw_hz: f64,
    /// Early-late spacing D, chips.
    #[serde(default = "default_dll_spacing")]
    pub dll_spacing_chips: f64,
    /// PLL noise bandwidth (3rd-order loop), Hz.
    #[serde(default = "default_pll_bw")]
    pub pll_bw_hz: f64,
    /// INS-aided carrier loop bandwidth, Hz: while the nav computer's aiding is valid and
    /// fresh, the carrier loops run at this bandwidth and their dynamic stress is the LOS
    /// jerk the aiding leaves (truth minus the aiding extrapolated to the epoch). Unset: the
    /// aiding is received but not used (the loops stay at `pll_bw_hz`).
    #[serde(default)]
    pub aided_pll_bw_hz: Option<f64>,
    /// Aiding older than this at an epoch (from its time of validity) is stale: the loops
    /// widen back to `pll_bw_hz`, s.
    #[serde(default = "default_aiding_max_age")]
    pub aiding_max_age_s: f64,
    /// Coherent integration time T, s.
    #[serde(default = "default_t")]
    pub integration_s: f64,
    /// Doppler measurement interval T_d, s.
    #[serde(default = "default_doppler_interval")]
    pub doppler_interval_s: f64,
    #[serde(default = "default_true")]
    pub ionosphere: bool,
    #[serde(default = "default_true")]
    pub troposphere: bool,
    /// Receiver clock.
    #[serde(default)]
    pub clock: ClockConfig,
}

fn default_systems() -> Vec<SystemName> {
    vec![SystemName::Gps, SystemName::Glonass]
}
fn default_signal_gps() -> Signal {
    Signal::GpsL1Ca
}
fn default_signal_glonass() -> Signal {
    Signal::GloL3Oc
}
fn default_mask() -> f64 {
    10.0
}
fn default_channels() -> usize {
    12
}
fn default_cn0() -> f64 {
    45.0
}
/// A generic patch antenna: 0 dB at zenith, -2 dB at 30 deg, -5 dB at 10 deg, -10 dB at
/// the horizon (typical of survey/aviation patch elements).
fn default_antenna() -> Vec<[f64; 2]> {
    vec![
        [0.0, -10.0],
        [5.0, -7.0],
        [10.0, -5.0],
        [20.0, -3.0],
        [30.0, -2.0],
        [45.0, -1.0],
        [60.0, -0.5],
        [90.0, 0.0],
    ]
}
fn default_q() -> f64 {
    2.0
}
fn default_dll_bw() -> f64 {
    0.1
}
fn default_dll_spacing() -> f64 {
    1.0
}
/// The paper's unaided bandwidth: a 3rd-order loop needs about 42 Hz to hold its 50 g/s
/// jerk (4.6 deg dynamic error, tracking-oracle.md); 15 Hz loses lock on `paper-hd`.
fn default_pll_bw() -> f64 {
    42.0
}
fn default_t() -> f64 {
    1e-3
}
fn default_aiding_max_age() -> f64 {
    0.1
}
fn default_doppler_interval() -> f64 {
    0.1
}
fn default_true() -> bool {
    true
}

impl Default for ObservablesConfig {
    fn default() -> Self {
        ObservablesConfig {
            systems: default_systems(),
            signal_gps: default_signal_gps(),
            signal_glonass: default_signal_glonass(),
            elevation_mask_deg: default_mask(),
            channels: default_channels(),
            cn0_zenith_dbhz: default_cn0(),
            antenna_gain_db: default_antenna(),
            js_profile_db: Vec::new(),
            jammer_q: default_q(),
            dll_bw_hz: default_dll_bw(),
            dll_spacing_chips: default_dll_spacing(),
            pll_bw_hz: default_pll_bw(),
            aided_pll_bw_hz: None,
            aiding_max_age_s: default_aiding_max_age(),
            integration_s: default_t(),
            doppler_interval_s: default_doppler_interval(),
            ionosphere: true,
            troposphere: true,
            clock: ClockConfig::default(),
        }
    }
}

impl ObservablesConfig {
    /// Checks ranges; the error names the key under `prefix` (e.g. `gnss.measurement`).
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let err =
            |k: &str, p: String| Err(ConfigError::new("scenario", format!("{prefix}.{k}"), p));
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if self.systems.is_empty() {
            return err("systems", "needs at least one of gps, glonass".into());
        }
        if !(0.0..90.0).contains(&self.elevation_mask_deg) {
            return err(
                "elevation_mask_deg",
                format!("must be in [0, 90), got {}", self.elevation_mask_deg),
            );
        }
        if !(1..=64).contains(&self.channels) {
            return err(
                "channels",
                format!("must be in 1..=64, got {}", self.channels),
            );
        }
        for (k, v) in [
            ("dll_bw_hz", self.dll_bw_hz),
            ("pll_bw_hz", self.pll_bw_hz),
            ("integration_s", self.integration_s),
            ("doppler_interval_s", self.doppler_interval_s),
            ("jammer_q", self.jammer_q),
            ("aiding_max_age_s", self.aiding_max_age_s),
            ("aided_pll_bw_hz", self.aided_pll_bw_hz.unwrap_or(1.0)),
        ] {
            if !pos(v) {
                return err(k, format!("must be finite and > 0, got {v}"));
            }
        }
        if !(self.dll_spacing_chips > 0.0 && self.dll_spacing_chips < 2.0) {
            return err(
                "dll_spacing_chips",
                format!("must be in (0, 2), got {}", self.dll_spacing_chips),
            );
        }
        if !self.cn0_zenith_dbhz.is_finite() {
            return err("cn0_zenith_dbhz", "must be finite".into());
        }
        for (k, tab) in [
            ("antenna_gain_db", &self.antenna_gain_db),
            ("js_profile_db", &self.js_profile_db),
        ] {
            if tab.iter().flatten().any(|x| !x.is_finite())
                || tab.windows(2).any(|w| w[1][0] < w[0][0])
            {
                return err(
                    k,
                    "entries must be finite with ascending first column".into(),
                );
            }
        }
        if self.antenna_gain_db.is_empty() {
            return err(
                "antenna_gain_db",
                "needs at least one [elevation_deg, gain_db]".into(),
            );
        }
        let c = &self.clock;
        if !(c.oscillator_psd_rad2ps3.is_finite() && c.oscillator_psd_rad2ps3 >= 0.0) {
            return err(
                "clock.oscillator_psd_rad2ps3",
                format!("must be finite and >= 0, got {}", c.oscillator_psd_rad2ps3),
            );
        }
        if !pos(c.ref_carrier_hz) {
            return err(
                "clock.ref_carrier_hz",
                format!("must be finite and > 0, got {}", c.ref_carrier_hz),
            );
        }
        if !(c.bias_init_s.is_finite() && c.bias_init_s.abs() <= 1.0) {
            return err(
                "clock.bias_init_s",
                format!("must be within [-1, 1] s, got {}", c.bias_init_s),
            );
        }
        if !(c.drift_init_s_per_s.is_finite() && c.drift_init_s_per_s.abs() <= 1e-3) {
            return err(
                "clock.drift_init_s_per_s",
                format!("must be within [-1e-3, 1e-3], got {}", c.drift_init_s_per_s),
            );
        }
        Ok(())
    }

    pub fn signal_of(&self, s: GnssSystem) -> Signal {
        match s {
            GnssSystem::Gps => self.signal_gps,
            GnssSystem::Glonass => self.signal_glonass,
        }
    }
}

/// Piecewise-linear interpolation in a table of [x, y], held beyond the ends.
pub fn interp(table: &[[f64; 2]], x: f64) -> f64 {
    match table {
        [] => 0.0,
        [only] => only[1],
        _ => {
            if x <= table[0][0] {
                return table[0][1];
            }
            for w in table.windows(2) {
                if x <= w[1][0] {
                    let span = w[1][0] - w[0][0];
                    if span <= 0.0 {
                        return w[1][1];
                    }
                    return w[0][1] + (w[1][1] - w[0][1]) * (x - w[0][0]) / span;
                }
            }
            table[table.len() - 1][1]
        }
    }
}

/// (C/N0)_eff under a jammer (oracle), all linear: C/N0 in Hz, J/S ratio, Rc in chips/s.
pub fn cn0_eff_hz(cn0_hz: f64, js_ratio: f64, q: f64, chip_rate_cps: f64) -> f64 {
    1.0 / (1.0 / cn0_hz + js_ratio / (q * chip_rate_cps))
}

/// Code tracking jitter, chips: coherent DLL for a pilot, noncoherent EMLP otherwise.
pub fn dll_sigma_chips(bn_hz: f64, d_chips: f64, cn0_hz: f64, t_s: f64, pilot: bool) -> f64 {
    let coherent = (bn_hz * d_chips / (2.0 * cn0_hz)).sqrt();
    if pilot {
        coherent
    } else {
        coherent * (1.0 + 2.0 / ((2.0 - d_chips) * t_s * cn0_hz)).sqrt()
    }
}

/// PLL thermal jitter, rad: coherent (pilot) or Costas (data, squaring loss).
pub fn pll_sigma_rad(bn_hz: f64, cn0_hz: f64, t_s: f64, pilot: bool) -> f64 {
    let v = bn_hz / cn0_hz;
    if pilot {
        v.sqrt()
    } else {
        (v * (1.0 + 1.0 / (2.0 * t_s * cn0_hz))).sqrt()
    }
}

/// Natural frequency of Kaplan's 3rd-order loop of noise bandwidth `bn_hz`, rad/s.
pub fn omega0_3rd_order(bn_hz: f64) -> f64 {
    bn_hz / 0.7845
}

/// Oscillator phase jitter through a 3rd-order loop, rad^2: S / (2 (a3 b3 - 1) omega0^3).
pub fn oscillator_phase_var_rad2(s_rad2ps3: f64, bn_hz: f64) -> f64 {
    s_rad2ps3 / (2.0 * (1.1 * 2.4 - 1.0) * omega0_3rd_order(bn_hz).powi(3))
}

/// One channel's observables at an epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelObs {
    pub sat: SatId,
    pub signal: Signal,
    pub carrier_hz: f64,
    pub elevation_deg: f64,
    pub azimuth_deg: f64,
    /// Effective C/N0 (antenna pattern and jamming applied), dB-Hz.
    pub cn0_dbhz: f64,
    /// None when the code is not locked.
    pub pseudorange_m: Option<f64>,
    /// Accumulated carrier phase, cycles; None when the carrier is not locked.
    pub carrier_phase_cyc: Option<f64>,
    /// Carrier Doppler, Hz (positive approaching); None when the carrier is not locked.
    pub doppler_hz: Option<f64>,
    /// RINEX loss-of-lock indicator (bit 0: lock lost since the previous epoch).
    pub lli: u8,
    /// 1-sigma noise of the values above (m, cycles, Hz), as modelled.
    pub code_sigma_m: f64,
    pub carrier_sigma_cyc: f64,
    pub doppler_sigma_hz: f64,
    /// 3 sigma_PLL + theta_e, deg (lock margin against 90 / 45 deg).
    pub pll_stress_deg: f64,
}

/// All channels of one epoch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpochObs {
    /// True GPS time of reception.
    pub t_gps: Option<GpsTime>,
    /// Receiver-clock time tag (t_gps + clock bias): the RINEX epoch.
    pub t_rx: Option<GpsTime>,
    pub clock_bias_s: f64,
    pub clock_drift_s_per_s: f64,
    /// The carrier loops ran aided (valid, fresh aiding and `aided_pll_bw_hz` set).
    pub aided: bool,
    pub channels: Vec<ChannelObs>,
}

/// The observables interface: a measurement-level model now, tracking loops later.
pub trait Observables {
    /// Observables at true GPS time `t` of reception, antenna truth `truth` (its `t_s` is
    /// scenario time, for the jamming profile), with the nav computer's aiding if any.
    fn epoch(&mut self, t: GpsTime, truth: &TruthSample, aiding: Option<&Aiding>) -> &EpochObs;
    /// The last epoch's observables.
    fn last(&self) -> &EpochObs;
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

/// Geometry of one satellite at an epoch.
struct Geometry {
    state: SatState,
    range_m: f64,
    range_rate_mps: f64,
    los: Vector3<f64>,
    el_rad: f64,
    az_rad: f64,
}

/// The measurement-level observables model.
pub struct MeasurementObservables {
    cfg: ObservablesConfig,
    nav: Arc<NavData>,
    seed: u64,
    clock: ReceiverClock,
    last_t: Option<GpsTime>,
    states: BTreeMap<SatId, ChannelState>,
    /// Satellites selected for the channels, re-selected every second.
    selected: Vec<SatId>,
    last_selection: Option<GpsTime>,
    out: EpochObs,
}

/// Re-selection interval of the tracked satellites, s.
const RESELECT_S: f64 = 1.0;

impl MeasurementObservables {
    pub fn new(cfg: &ObservablesConfig, nav: Arc<NavData>, seed: u64) -> Self {
        MeasurementObservables {
            clock: ReceiverClock::new(&cfg.clock, seed),
            cfg: cfg.clone(),
            nav,
            seed,
            last_t: None,
            states: BTreeMap::new(),
            selected: Vec::with_capacity(cfg.channels),
            last_selection: None,
            out: EpochObs {
                channels: Vec::with_capacity(cfg.channels),
                ..Default::default()
            },
        }
    }

    pub fn config(&self) -> &ObservablesConfig {
        &self.cfg
    }

    fn state_at(&self, sat: SatId, t: GpsTime) -> Option<SatState> {
        match sat.system {
            GnssSystem::Gps => self
                .nav
                .gps_ephemeris(sat.prn, t, GPS_VALIDITY_S)
                .ok()
                .map(|e| e.state_at(t)),
            GnssSystem::Glonass => self
                .nav
                .glonass_ephemeris(sat.prn, t, GLO_VALIDITY_S)
                .ok()
                .map(|e| e.state_at(t)),
        }
    }

    /// Light-time-iterated geometry of `sat` for reception at `t` at `r`, moving at `v`.
    fn geometry(
        &self,
        sat: SatId,
        t: GpsTime,
        r: &Vector3<f64>,
        v: &Vector3<f64>,
    ) -> Option<Geometry> {
        let mut tau = 0.075;
        let mut st = self.state_at(sat, t.add_s(-tau))?;
        let mut rs = st.pos_ecef_m;
        for _ in 0..4 {
            st = self.state_at(sat, t.add_s(-tau))?;
            rs = sagnac_rotate(&st.pos_ecef_m, tau);
            tau = (rs - r).norm() / C_MPS;
        }
        let d = rs - r;
        let range_m = d.norm();
        let los = d / range_m;
        let vs = sagnac_rotate(&st.vel_ecef_mps, tau);
        let geo = ecef_to_geodetic(r);
        let ned = c_ned_to_ecef(geo.lat_rad, geo.lon_rad).transpose() * los;
        Some(Geometry {
            state: st,
            range_m,
            range_rate_mps: los.dot(&(vs - v)),
            los,
            el_rad: (-ned.z).asin(),
            az_rad: ned.y.atan2(ned.x).rem_euclid(2.0 * PI),
        })
    }

    /// Highest-elevation satellites above the mask with a healthy, valid ephemeris.
    fn select(&mut self, t: GpsTime, r: &Vector3<f64>) {
        let geo = ecef_to_geodetic(r);
        let c = c_ned_to_ecef(geo.lat_rad, geo.lon_rad).transpose();
        let mask = self.cfg.elevation_mask_deg.to_radians();
        let mut cands: Vec<(f64, SatId)> = Vec::new();
        for sys in &self.cfg.systems {
            let sats: Vec<SatId> = match sys {
                SystemName::Gps => self.nav.gps.keys().map(|p| SatId::gps(*p)).collect(),
                SystemName::Glonass => self
                    .nav
                    .glonass
                    .keys()
                    .map(|p| SatId::glonass(*p))
                    .collect(),
            };
            for sat in sats {
                if let Some(st) = self.state_at(sat, t.add_s(-0.075)) {
                    let los = (st.pos_ecef_m - r).normalize();
                    let el = (-(c * los).z).asin();
                    if el >= mask {
                        cands.push((el, sat));
                    }
                }
            }
        }
        cands.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let new: Vec<SatId> = cands.iter().take(self.cfg.channels).map(|c| c.1).collect();
        // A satellite dropped from the channels loses lock.
        for s in &self.selected {
            if !new.contains(s)
                && let Some(cs) = self.states.get_mut(s)
            {
                cs.carrier_locked = false;
                cs.lli_pending = true;
                cs.last_t = None;
            }
        }
        self.selected = new;
        self.last_selection = Some(t);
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
    fn epoch(&mut self, t: GpsTime, truth: &TruthSample, aiding: Option<&Aiding>) -> &EpochObs {
        if let Some(t0) = self.last_t {
            self.clock.step(t.diff_s(t0));
        }
        self.last_t = Some(t);
        let r = truth.pos_ecef_m;
        if self
            .last_selection
            .is_none_or(|t0| t.diff_s(t0).abs() >= RESELECT_S)
        {
            self.select(t, &r);
        }
        let cfg_mask = self.cfg.elevation_mask_deg.to_radians();
        let dt_r = self.clock.bias_s();
        let ddt_r = self.clock.drift_s_per_s();
        let geo = ecef_to_geodetic(&r);
        let tow = t.tow_s();
        let js_ratio = if self.cfg.js_profile_db.is_empty() {
            0.0
        } else {
            10f64.powf(interp(&self.cfg.js_profile_db, truth.t_s) / 10.0)
        };
        self.out.channels.clear();
        self.out.t_gps = Some(t);
        self.out.t_rx = Some(t.add_s(dt_r));
        self.out.clock_bias_s = dt_r;
        self.out.clock_drift_s_per_s = ddt_r;
        // Aiding: valid, fresh, and an aided bandwidth configured.
        let t_ns = navbox_common::time::s_to_ns(truth.t_s);
        let aided = match (self.cfg.aided_pll_bw_hz, aiding) {
            (Some(bw), Some(a))
                if a.flags & navbox_protocol::aiding_flags::VALID != 0
                    && (truth.t_s - a.header.t_valid_ns as f64 * 1e-9).abs()
                        <= self.cfg.aiding_max_age_s =>
            {
                Some((bw, crate::aiding::extrapolate(a, t_ns)))
            }
            _ => None,
        };
        self.out.aided = aided.is_some();
        let bn = aided.map_or(self.cfg.pll_bw_hz, |(bw, _)| bw);
        let selected = std::mem::take(&mut self.selected);
        for &sat in &selected {
            let Some(g) = self.geometry(sat, t, &r, &truth.vel_ecef_mps) else {
                continue;
            };
            if g.el_rad < cfg_mask {
                continue;
            }
            let cfg = &self.cfg;
            let signal = cfg.signal_of(sat.system);
            let sp: SignalParams = signal.params();
            let f = sp.carrier_hz;
            let lambda = sp.wavelength_m();
            // Atmosphere.
            let iono = match (
                cfg.ionosphere,
                &self.nav.header.ion_alpha,
                &self.nav.header.ion_beta,
            ) {
                (true, Some(a), Some(b)) => {
                    klobuchar_l1_m(geo.lat_rad, geo.lon_rad, g.az_rad, g.el_rad, tow, a, b)
                        * l1_scale(f)
                }
                _ => 0.0,
            };
            let trop = if cfg.troposphere {
                saastamoinen_m(geo.lat_rad, geo.height_m, g.el_rad)
            } else {
                0.0
            };
            // Satellite clock for this signal.
            let dts = g.state.clock_bias_s - l1_scale(f) * g.state.group_delay_l1_s;
            // C/N0.
            let el_deg = g.el_rad.to_degrees();
            let cn0_dbhz = cfg.cn0_zenith_dbhz + interp(&cfg.antenna_gain_db, el_deg);
            let cn0_hz = cn0_eff_hz(
                10f64.powf(cn0_dbhz / 10.0),
                js_ratio,
                cfg.jammer_q,
                sp.chip_rate_cps,
            );
            let t_int = cfg.integration_s;
            let sig_code_chips = dll_sigma_chips(
                cfg.dll_bw_hz,
                cfg.dll_spacing_chips,
                cn0_hz,
                t_int,
                sp.pilot,
            );
            let sig_phase_rad = pll_sigma_rad(bn, cn0_hz, t_int, sp.pilot);
            let s_f = cfg.clock.oscillator_psd_rad2ps3 * (f / cfg.clock.ref_carrier_hz).powi(2);
            let sig_pll_total = (sig_phase_rad.powi(2) + oscillator_phase_var_rad2(s_f, bn)).sqrt();
            // The dynamics the loop must follow: all of it unaided, the residual aided.
            let jerk_ecef = match &aided {
                Some((_, k)) => truth.jerk_ecef_mps3 - k.jerk_ecef_mps3,
                None => truth.jerk_ecef_mps3,
            };
            let jerk_los_mps3 = g.los.dot(&jerk_ecef).abs();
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
                let rr = g.range_rate_mps + C_MPS * (ddt_r - g.state.clock_drift_s_s);
                dop = Some(-rr / lambda + sig_dop_hz * cs.gm[2]);
            } else if cs.carrier_locked {
                cs.carrier_locked = false;
                cs.lli_pending = true;
            }
            self.out.channels.push(ChannelObs {
                sat,
                signal,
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
        self.selected = selected;
        &self.out
    }

    fn last(&self) -> &EpochObs {
        &self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
            let eff = cn0_eff_hz(f64::INFINITY, 1.0, q, rc);
            assert!((10.0 * eff.log10() - db).abs() < 1e-9);
        }
        // Oracle row: 45 dB-Hz, Q = 2, J/S 50.8 dB -> 22.3 dB-Hz.
        let eff = cn0_eff_hz(10f64.powf(4.5), 10f64.powf(5.08), 2.0, rc);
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
