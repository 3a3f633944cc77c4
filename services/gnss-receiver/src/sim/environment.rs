//! The signal environment both receiver models see: the broadcast constellation, satellite
//! selection for the channels, light-time geometry with the Sagnac rotation, satellite clock
//! and group delay, Klobuchar and Saastamoinen delays, C/N0 from elevation and the antenna
//! pattern, the scenario's jammers, and the one receiver-oscillator process common to all
//! channels.
//!
//! It is the world, below the receivers that measure it (it names none of them): the
//! measurement-level model (`receiver::measurement`) asks it at its epochs, the tracking
//! receiver (`tracking::bank`) every correlation interval (1 ms), which is why the
//! satellite states can be taken from a per-satellite cubic Hermite interpolation on a 1 s
//! grid of the broadcast orbit ([`SatelliteCache`]): for a GNSS orbit (omega 1.46e-4 rad/s,
//! r 2.6e7 m) its error is `(dt^4 / 384) omega^4 r` = 3e-11 m, against ~1 us per evaluation
//! saved (a GLONASS state is an RK4 step).

use super::clock::{ClockConfig, OscillatorModel, ReceiverClock};
use super::jamming::{Jamming, cn0_eff_hz, interp};
use super::signals::{Signal, SignalParams};
use crate::gnss::atmosphere::{klobuchar_l1_m, saastamoinen_m};
use crate::gnss::geometry::{l1_scale, sagnac_rotate};
use crate::gnss::rinex_nav::{GLO_VALIDITY_S, GPS_VALIDITY_S};
use crate::gnss::{C_MPS, GnssSystem, GpsTime, NavData, SatId, SatState};
use nalgebra::Vector3;
use navbox_common::config::ConfigError;
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
use serde::{Deserialize, Serialize};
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

/// `[gnss.signals]`: what is in the sky and how the antenna and front end see it, shared by
/// the measurement-level and the tracking receiver. Defaults: GPS + GLONASS orbits of the
/// shipped broadcast files, GPS orbits flying L1 C/A and GLONASS orbits the paper's L3OC,
/// 10 deg mask, 12 channels, 45 dB-Hz at zenith, a patch-antenna pattern, atmosphere on,
/// a TCXO ([`ClockConfig`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SignalsConfig {
    /// GPS navigation file (RINEX 2/3); None = the built-in `brdc3050.12n`.
    pub nav_gps_file: Option<String>,
    /// GLONASS navigation file (RINEX 2/3); None = the built-in `brdc3050.12g`.
    pub nav_glonass_file: Option<String>,
    pub systems: Vec<SystemName>,
    /// Signal flown on the GPS orbits.
    pub signal_gps: Signal,
    /// Signal flown on the GLONASS orbits.
    pub signal_glonass: Signal,
    pub elevation_mask_deg: f64,
    pub channels: usize,
    /// C/N0 at zenith with 0 dB antenna gain, dB-Hz.
    pub cn0_zenith_dbhz: f64,
    /// Antenna gain relative to zenith, piecewise linear in elevation:
    /// [[elevation_deg, gain_db], ...], ascending elevation.
    pub antenna_gain_db: Vec<[f64; 2]>,
    pub ionosphere: bool,
    pub troposphere: bool,
    /// Receiver clock (the oscillator common to all channels).
    pub clock: ClockConfig,
}

impl Default for SignalsConfig {
    fn default() -> Self {
        SignalsConfig {
            nav_gps_file: None,
            nav_glonass_file: None,
            systems: vec![SystemName::Gps, SystemName::Glonass],
            signal_gps: Signal::GpsL1Ca,
            signal_glonass: Signal::GloL3Oc,
            elevation_mask_deg: 10.0,
            channels: 12,
            cn0_zenith_dbhz: 45.0,
            antenna_gain_db: default_antenna(),
            ionosphere: true,
            troposphere: true,
            clock: ClockConfig::default(),
        }
    }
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

impl SignalsConfig {
    /// Checks ranges; the error names the key under `prefix` (e.g. `gnss.signals`).
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let err =
            |k: &str, p: String| Err(ConfigError::new("scenario", format!("{prefix}.{k}"), p));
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
        if !(self.cn0_zenith_dbhz.is_finite() && (0.0..=70.0).contains(&self.cn0_zenith_dbhz)) {
            return err(
                "cn0_zenith_dbhz",
                format!("must be in [0, 70] dB-Hz, got {}", self.cn0_zenith_dbhz),
            );
        }
        let tab = &self.antenna_gain_db;
        if tab.is_empty()
            || tab.iter().flatten().any(|x| !x.is_finite())
            || tab.windows(2).any(|w| w[1][0] < w[0][0])
        {
            return err(
                "antenna_gain_db",
                "needs [[elevation_deg, gain_db], ...]: finite, ascending elevation".into(),
            );
        }
        self.clock.resolve(&format!("{prefix}.clock"))?;
        Ok(())
    }

    pub fn signal_of(&self, s: GnssSystem) -> Signal {
        match s {
            GnssSystem::Gps => self.signal_gps,
            GnssSystem::Glonass => self.signal_glonass,
        }
    }
}

/// Everything true about one satellite's signal at the antenna at one instant of
/// reception.
#[derive(Debug, Clone, Copy)]
pub struct SatSignal {
    pub sat: SatId,
    pub signal: Signal,
    pub params: SignalParams,
    /// Satellite state at transmission, rotated into the ECEF frame of reception.
    pub sat_pos_ecef_m: Vector3<f64>,
    pub sat_vel_ecef_mps: Vector3<f64>,
    /// Unit line of sight, receiver to satellite, ECEF.
    pub los_ecef: Vector3<f64>,
    /// Geometric range, m, and its rate (satellite minus receiver velocity along the LOS).
    pub range_m: f64,
    pub range_rate_mps: f64,
    pub el_rad: f64,
    pub az_rad: f64,
    /// Satellite clock for this signal (broadcast bias minus the scaled group delay), s,
    /// and its drift, s/s.
    pub sat_clock_s: f64,
    pub sat_clock_drift_s_per_s: f64,
    /// Ionospheric code delay (the carrier is advanced by as much), m; tropospheric delay, m.
    pub iono_m: f64,
    pub trop_m: f64,
    /// Nominal C/N0 with the antenna pattern, dB-Hz, and linear (Hz); effective C/N0 under
    /// the jammers, linear Hz; the strongest J/S on it, dB.
    pub cn0_dbhz: f64,
    pub cn0_hz: f64,
    pub cn0_eff_hz: f64,
    pub js_db: Option<f64>,
}

/// The broadcast record a satellite's simulated orbit follows.
#[derive(Debug, Clone)]
enum Pinned {
    Gps(crate::gnss::gps_eph::GpsEphemeris),
    Glonass(crate::gnss::glonass_eph::GloEphemeris),
}

impl Pinned {
    fn state_at(&self, t: GpsTime) -> SatState {
        match self {
            Pinned::Gps(e) => e.state_at(t),
            Pinned::Glonass(e) => e.state_at(t),
        }
    }
    /// Still within its validity window at `t`.
    fn valid_at(&self, t: GpsTime) -> bool {
        match self {
            Pinned::Gps(e) => {
                t.diff_s(e.toe).abs() <= GPS_VALIDITY_S.max(e.fit_interval_h * 1800.0)
            }
            Pinned::Glonass(e) => t.diff_s(e.tb).abs() <= GLO_VALIDITY_S,
        }
    }
}

/// Cubic Hermite interpolation of one satellite's orbit on a 1 s grid. The orbit follows
/// one broadcast record for as long as that record is valid (the record the receiver would
/// select changes every hour or two, and consecutive records differ by a metre: a step of
/// the simulated truth that would break the loops); past its validity the next record is
/// taken (a step then, documented).
#[derive(Debug, Clone)]
struct SatelliteCache {
    eph: Pinned,
    /// (grid second, state) at the two ends of the current interval.
    a: (i64, SatState),
    b: (i64, SatState),
}

/// Interpolation grid of [`SatelliteCache`], s.
const CACHE_STEP_S: i64 = 1;

/// A value per satellite, indexed directly by system and number (a satellite's state is
/// looked up several times per channel-interval: a search tree's comparisons of `SatId`
/// cost more than the interpolation itself).
#[derive(Debug, Clone)]
struct SatTable<T> {
    slots: Vec<Option<T>>,
}

impl<T> SatTable<T> {
    fn new() -> Self {
        SatTable {
            slots: (0..2 * 256).map(|_| None).collect(),
        }
    }
    fn index(sat: SatId) -> usize {
        let system = match sat.system {
            GnssSystem::Gps => 0,
            GnssSystem::Glonass => 1,
        };
        system * 256 + usize::from(sat.prn)
    }
    fn get(&self, sat: SatId) -> Option<&T> {
        self.slots[Self::index(sat)].as_ref()
    }
    fn insert(&mut self, sat: SatId, v: T) {
        self.slots[Self::index(sat)] = Some(v);
    }
    fn remove(&mut self, sat: SatId) -> Option<T> {
        self.slots[Self::index(sat)].take()
    }
}

/// The grid of the exact evaluations of a signal's slowly varying terms, s
/// ([`SignalEnvironment::slow_terms`]).
pub const SLOW_TERMS_GRID_S: f64 = 0.01;

/// A satellite's slowly varying terms (iono m, trop m, C/N0 dB-Hz, C/N0 Hz) at their last
/// exact evaluation and the one before it (when recent).
#[derive(Debug, Clone, Copy)]
struct SlowTerms {
    t_last: GpsTime,
    last: [f64; 4],
    prev: Option<(GpsTime, [f64; 4])>,
}

/// Re-selection interval of the tracked satellites, s.
pub const RESELECT_S: f64 = 1.0;

/// The signal environment of a run.
pub struct SignalEnvironment {
    cfg: SignalsConfig,
    nav: Arc<NavData>,
    jamming: Jamming,
    clock: ReceiverClock,
    clock_t: Option<GpsTime>,
    /// The clock's first time (the scenario's start) and the jumps not applied yet.
    clock_t0: Option<GpsTime>,
    clock_jumps_done: usize,
    selected: Vec<SatId>,
    last_selection: Option<GpsTime>,
    /// Interpolate satellite states (the tracking receiver's 1 ms steps).
    interpolate: bool,
    cache: SatTable<SatelliteCache>,
    /// The last antenna position's geodetic position and local-level frame.
    /// Each satellite's slowly varying terms at their last two exact evaluations.
    slow: SatTable<SlowTerms>,
    /// Each satellite's last light time `(reception time, tau)`: the next call's start.
    light_time: SatTable<(GpsTime, f64)>,
    frame: Option<(
        Vector3<f64>,
        navbox_common::earth::Geodetic,
        nalgebra::Matrix3<f64>,
    )>,
}

impl SignalEnvironment {
    /// The environment of `cfg` over `nav`, with `jamming`; RNG streams `gnss.clock*`
    /// ([`ReceiverClock::new`]). `interpolate`: take satellite states from the Hermite
    /// cache. Fails on a bad `gnss.signals.clock`.
    pub fn new(
        cfg: &SignalsConfig,
        nav: Arc<NavData>,
        jamming: Jamming,
        seed: u64,
        interpolate: bool,
    ) -> Result<Self, ConfigError> {
        Ok(SignalEnvironment {
            clock: ReceiverClock::new(&cfg.clock, seed)?,
            cfg: cfg.clone(),
            nav,
            jamming,
            clock_t: None,
            clock_t0: None,
            clock_jumps_done: 0,
            selected: Vec::with_capacity(cfg.channels),
            last_selection: None,
            interpolate,
            cache: SatTable::new(),
            light_time: SatTable::new(),
            slow: SatTable::new(),
            frame: None,
        })
    }

    pub fn config(&self) -> &SignalsConfig {
        &self.cfg
    }
    pub fn nav(&self) -> &Arc<NavData> {
        &self.nav
    }
    pub fn jamming(&self) -> &Jamming {
        &self.jamming
    }

    /// Step the receiver oscillator to true GPS time `t`, where the crystal feels the true
    /// specific force `specific_force_body_mps2` (body axes, m/s^2: the truth's
    /// `specific_force_body_mps2`, for the g-sensitivity). The first call only sets the time
    /// and the force.
    pub fn advance_clock(&mut self, t: GpsTime, specific_force_body_mps2: &Vector3<f64>) {
        match self.clock_t {
            Some(t0) => self
                .clock
                .step_with_specific_force(t.diff_s(t0), specific_force_body_mps2),
            None => self.clock.set_specific_force(specific_force_body_mps2),
        }
        self.clock_t = Some(t);
        let t0 = *self.clock_t0.get_or_insert(t);
        let jumps = &self.cfg.clock.jumps;
        while let Some(j) = jumps.get(self.clock_jumps_done) {
            if t.diff_s(t0) < j.t_s {
                break;
            }
            self.clock.jump(j.phase_s, j.freq_s_per_s);
            self.clock_jumps_done += 1;
        }
    }
    /// The receiver's oscillator.
    pub fn oscillator(&self) -> &OscillatorModel {
        self.clock.model()
    }
    /// Receiver clock bias (receiver minus GPS time), s, and drift, s/s.
    pub fn clock_bias_s(&self) -> f64 {
        self.clock.bias_s()
    }
    pub fn clock_drift_s_per_s(&self) -> f64 {
        self.clock.drift_s_per_s()
    }

    /// The satellites on the channels: re-selected every [`RESELECT_S`] (highest elevation
    /// above the mask with a healthy, valid ephemeris). Returns whether a re-selection ran.
    pub fn reselect_if_due(&mut self, t: GpsTime, r: &Vector3<f64>) -> bool {
        if self
            .last_selection
            .is_some_and(|t0| t.diff_s(t0).abs() < RESELECT_S)
        {
            return false;
        }
        self.select(t, r);
        true
    }

    /// The satellites currently on the channels.
    pub fn selected(&self) -> &[SatId] {
        &self.selected
    }

    fn state_direct(&self, sat: SatId, t: GpsTime) -> Option<SatState> {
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

    fn pin(&self, sat: SatId, t: GpsTime) -> Option<Pinned> {
        match sat.system {
            GnssSystem::Gps => self
                .nav
                .gps_ephemeris(sat.prn, t, GPS_VALIDITY_S)
                .ok()
                .map(|e| Pinned::Gps(e.clone())),
            GnssSystem::Glonass => self
                .nav
                .glonass_ephemeris(sat.prn, t, GLO_VALIDITY_S)
                .ok()
                .map(|e| Pinned::Glonass(e.clone())),
        }
    }

    /// The satellite's state at transmit time `t`.
    pub fn state_at(&mut self, sat: SatId, t: GpsTime) -> Option<SatState> {
        if !self.interpolate {
            return self.state_direct(sat, t);
        }
        let k = t.whole_s().div_euclid(CACHE_STEP_S) * CACHE_STEP_S;
        let current = self.cache.get(sat).map(|c| c.a.0);
        if current != Some(k) {
            let old = self.cache.remove(sat);
            let eph = match old.as_ref().map(|c| &c.eph) {
                Some(e) if e.valid_at(t) => e.clone(),
                _ => self.pin(sat, t)?,
            };
            let at = |s: i64| (s, eph.state_at(GpsTime::new(s, 0.0)));
            // Reuse the previous interval's right end when moving on by one step.
            let a = match &old {
                Some(c) if c.b.0 == k && c.eph.valid_at(t) => c.b,
                _ => at(k),
            };
            let b = at(k + CACHE_STEP_S);
            self.cache.insert(sat, SatelliteCache { eph, a, b });
        }
        let c = self.cache.get(sat)?;
        let h = CACHE_STEP_S as f64;
        let x = t.diff_s(GpsTime::new(c.a.0, 0.0)) / h;
        Some(hermite(&c.a.1, &c.b.1, x, h))
    }

    /// The geodetic position and local-level frame of the antenna at `r`, once per position
    /// (every channel of an interval shares them).
    fn receiver_frame(
        &mut self,
        r: &Vector3<f64>,
    ) -> (navbox_common::earth::Geodetic, nalgebra::Matrix3<f64>) {
        match &self.frame {
            Some((at, g, c)) if at == r => (*g, *c),
            _ => {
                let g = ecef_to_geodetic(r);
                let c = c_ned_to_ecef(g.lat_rad, g.lon_rad);
                self.frame = Some((*r, g, c));
                (g, c)
            }
        }
    }

    /// The slowly varying terms of `sat`'s signal at `t`: ionospheric and tropospheric
    /// delay (m), nominal C/N0 (dB-Hz and linear). Computed exactly every
    /// [`SLOW_TERMS_GRID_S`] and extrapolated linearly from the last two between (they move
    /// by centimetres per second at 50 g: the tropospheric delay's 0.15 m/s^2 leaves
    /// ~1e-5 m over 10 ms, 0.01 deg of L3 carrier; the sky's ionosphere far less), which
    /// saves the Klobuchar and Saastamoinen models, the antenna table and a power of ten on
    /// nine of every ten channel-intervals.
    fn slow_terms(
        &mut self,
        sat: SatId,
        t: GpsTime,
        geo: &navbox_common::earth::Geodetic,
        az_rad: f64,
        el_rad: f64,
        carrier_hz: f64,
    ) -> [f64; 4] {
        // Extrapolate only with two exact evaluations (a value held before the second one
        // would step at it: 4 Hz of Doppler in one interval).
        if let Some(c) = self.slow.get(sat)
            && let Some((t_prev, v_prev)) = c.prev
        {
            let dt = t.diff_s(c.t_last);
            if (0.0..SLOW_TERMS_GRID_S).contains(&dt) {
                let k = dt / c.t_last.diff_s(t_prev);
                let mut v = c.last;
                for (x, p) in v.iter_mut().zip(v_prev) {
                    *x += k * (*x - p);
                }
                return v;
            }
        }
        let cfg = &self.cfg;
        // The solver's model: the broadcast coefficients, or RTKLIB's defaults when the
        // navigation data carry none (so truth and correction agree in kind either way).
        let iono_m = if cfg.ionosphere {
            let (a, b) = self.nav.klobuchar().unwrap_or((
                crate::gnss::atmosphere::KLOBUCHAR_DEFAULT_ALPHA,
                crate::gnss::atmosphere::KLOBUCHAR_DEFAULT_BETA,
            ));
            klobuchar_l1_m(geo.lat_rad, geo.lon_rad, az_rad, el_rad, t.tow_s(), &a, &b)
                * l1_scale(carrier_hz)
        } else {
            0.0
        };
        let trop_m = if cfg.troposphere {
            saastamoinen_m(geo.lat_rad, geo.height_m, el_rad)
        } else {
            0.0
        };
        let cn0_dbhz = cfg.cn0_zenith_dbhz + interp(&cfg.antenna_gain_db, el_rad.to_degrees());
        let v = [iono_m, trop_m, cn0_dbhz, 10f64.powf(cn0_dbhz / 10.0)];
        let prev = self
            .slow
            .get(sat)
            .filter(|c| {
                let gap = t.diff_s(c.t_last);
                gap > 0.0 && gap <= 2.0 * SLOW_TERMS_GRID_S
            })
            .map(|c| (c.t_last, c.last));
        self.slow.insert(
            sat,
            SlowTerms {
                t_last: t,
                last: v,
                prev,
            },
        );
        v
    }

    /// Light-time-iterated signal of `sat` received at true time `t` by an antenna at `r`
    /// moving at `v` (scenario time `t_s` for the jammers).
    pub fn signal(
        &mut self,
        sat: SatId,
        t: GpsTime,
        t_s: f64,
        r: &Vector3<f64>,
        v: &Vector3<f64>,
    ) -> Option<SatSignal> {
        // Light time: the iteration contracts by |rho'|/c ~ 1e-5 per step, so from 75 ms
        // three steps leave ~1e-19 s; from this satellite's light time of the last call
        // (within ~1e-8 s of this one at a 1 ms step) two leave less.
        let (mut tau, steps) = match self.light_time.get(sat) {
            Some(&(t_prev, tau_prev)) if t.diff_s(t_prev).abs() <= 0.1 => (tau_prev, 1),
            _ => (0.075, 2),
        };
        let mut st = self.state_at(sat, t.add_s(-tau))?;
        let mut rs = sagnac_rotate(&st.pos_ecef_m, tau);
        for _ in 0..steps {
            tau = (rs - r).norm() / C_MPS;
            st = self.state_at(sat, t.add_s(-tau))?;
            rs = sagnac_rotate(&st.pos_ecef_m, tau);
        }
        tau = (rs - r).norm() / C_MPS;
        self.light_time.insert(sat, (t, tau));
        let d = rs - r;
        let range_m = d.norm();
        let los = d / range_m;
        let vs = sagnac_rotate(&st.vel_ecef_mps, tau);
        let (geo, c_ne) = self.receiver_frame(r);
        let ned = c_ne.transpose() * los;
        let el_rad = (-ned.z).asin();
        let az_rad = crate::gnss::geometry::azimuth_rad(ned.x, ned.y);
        let signal = self.cfg.signal_of(sat.system);
        let params = signal.params();
        let f = params.carrier_hz;
        let slow = self.slow_terms(sat, t, &geo, az_rad, el_rad, f);
        let (iono_m, trop_m, cn0_dbhz, cn0_hz) = (slow[0], slow[1], slow[2], slow[3]);
        let cn0_eff = if self.jamming.is_empty() {
            cn0_hz
        } else {
            cn0_eff_hz(
                cn0_hz,
                self.jamming.js_over_q(t_s, sat),
                params.chip_rate_cps,
            )
        };
        Some(SatSignal {
            sat,
            signal,
            params,
            sat_pos_ecef_m: rs,
            sat_vel_ecef_mps: vs,
            los_ecef: los,
            range_m,
            range_rate_mps: los.dot(&(vs - v)),
            el_rad,
            az_rad,
            sat_clock_s: st.clock_bias_s - l1_scale(f) * st.group_delay_l1_s,
            sat_clock_drift_s_per_s: st.clock_drift_s_s,
            iono_m,
            trop_m,
            cn0_dbhz,
            cn0_hz,
            cn0_eff_hz: cn0_eff,
            js_db: if self.jamming.is_empty() {
                None
            } else {
                self.jamming.js_db(t_s, sat)
            },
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
                if let Some(st) = self.state_direct(sat, t.add_s(-0.075)) {
                    let los = (st.pos_ecef_m - r).normalize();
                    let el = (-(c * los).z).asin();
                    if el >= mask {
                        cands.push((el, sat));
                    }
                }
            }
        }
        cands.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        self.selected.clear();
        self.selected
            .extend(cands.iter().take(self.cfg.channels).map(|c| c.1));
        self.last_selection = Some(t);
    }
}

/// Cubic Hermite interpolation of position (from positions and velocities at both ends),
/// its derivative for the velocity, linear clock with the mean drift; `x` in [0, 1] of an
/// interval of `h` s.
fn hermite(a: &SatState, b: &SatState, x: f64, h: f64) -> SatState {
    let (x2, x3) = (x * x, x * x * x);
    let h00 = 2.0 * x3 - 3.0 * x2 + 1.0;
    let h10 = x3 - 2.0 * x2 + x;
    let h01 = -2.0 * x3 + 3.0 * x2;
    let h11 = x3 - x2;
    let pos = a.pos_ecef_m * h00
        + a.vel_ecef_mps * (h10 * h)
        + b.pos_ecef_m * h01
        + b.vel_ecef_mps * (h11 * h);
    let d00 = (6.0 * x2 - 6.0 * x) / h;
    let d10 = 3.0 * x2 - 4.0 * x + 1.0;
    let d01 = (-6.0 * x2 + 6.0 * x) / h;
    let d11 = 3.0 * x2 - 2.0 * x;
    let vel = a.pos_ecef_m * d00 + a.vel_ecef_mps * d10 + b.pos_ecef_m * d01 + b.vel_ecef_mps * d11;
    SatState {
        pos_ecef_m: pos,
        vel_ecef_mps: vel,
        clock_bias_s: a.clock_bias_s + (b.clock_bias_s - a.clock_bias_s) * x,
        clock_drift_s_s: a.clock_drift_s_s + (b.clock_drift_s_s - a.clock_drift_s_s) * x,
        group_delay_l1_s: a.group_delay_l1_s,
        sisre_sigma_m: a.sisre_sigma_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gnss::rinex_nav::parse_nav;
    use crate::receiver::{BUILTIN_GLONASS_NAV, BUILTIN_GPS_NAV};

    fn env(interpolate: bool) -> SignalEnvironment {
        let mut nav = parse_nav(BUILTIN_GPS_NAV, "gps").unwrap();
        nav.merge(parse_nav(BUILTIN_GLONASS_NAV, "glo").unwrap());
        SignalEnvironment::new(
            &SignalsConfig::default(),
            Arc::new(nav),
            Jamming::default(),
            1,
            interpolate,
        )
        .unwrap()
    }

    /// The Hermite cache reproduces the broadcast orbit to well below a millimetre (and the
    /// velocity to a micrometre per second), GPS and GLONASS, anywhere in the interval.
    #[test]
    fn interpolated_satellite_states_match_the_ephemeris() {
        let (mut direct, mut cached) = (env(false), env(true));
        let t0 = GpsTime::from_week_tow(1712, 259_200.0);
        let r = navbox_common::earth::geodetic_to_ecef(
            &navbox_common::earth::Geodetic::from_degrees(55.75, 37.62, 200.0),
        );
        direct.reselect_if_due(t0, &r);
        let sats = direct.selected().to_vec();
        assert!(sats.len() >= 8);
        let (mut dp, mut dv) = (0.0f64, 0.0f64);
        for k in 0..3000 {
            let t = t0.add_s(k as f64 * 0.0137);
            for s in &sats {
                let (a, b) = (
                    direct.state_at(*s, t).unwrap(),
                    cached.state_at(*s, t).unwrap(),
                );
                dp = dp.max((a.pos_ecef_m - b.pos_ecef_m).norm());
                dv = dv.max((a.vel_ecef_mps - b.vel_ecef_mps).norm());
            }
        }
        assert!(dp < 1e-4 && dv < 1e-5, "position {dp} m, velocity {dv} m/s");
    }
}
