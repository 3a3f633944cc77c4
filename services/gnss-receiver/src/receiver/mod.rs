//! The receiver assembled from its parts (gnss-sdr's glue layer): the navigation data of the
//! configuration, a receiver model ([`Model`]: the measurement-level model of [`measurement`],
//! or the tracking loops of [`crate::tracking::bank`]) in the simulated world of
//! [`crate::sim`], and the WLS single-point solver with RAIM
//! ([`crate::gnss::spp::solve_epoch_signals`]) that turns the model's observables into the
//! protocol's [`GnssPvt`] each PVT epoch. [`SimReceiver`] holds its model by type, so a caller
//! that built the loops reads their bank directly.
//!
//! Default constellation: the shipped 2012-10-31 broadcast files (GPS `brdc3050.12n`,
//! GLONASS `brdc3050.12g`), embedded in the binary with `include_str!`, so the default
//! scenario needs no file and no path compiled in. Files given in the configuration are read
//! at construction instead.

pub mod measurement;

pub use measurement::{MeasurementModelConfig, MeasurementObservables};

use crate::aiding::EpochAiding;
use crate::gnss::rinex_nav::parse_nav;
use crate::gnss::spp::{EpochSolution, MeasSignal, SppOptions, solve_epoch_signals};
use crate::gnss::{C_MPS, EpochMeasurements, GpsTime, NavData, spp::SatMeasurement};
use crate::observables::{EpochObs, Observables};
use crate::sim::environment::{SignalEnvironment, SignalsConfig, SystemName};
use crate::sim::jamming::Jamming;
use crate::tracking::bank::{TrackingConfig, TrackingObservables};
use nalgebra::Vector3;
use navbox_common::config::ConfigError;
use navbox_protocol::{GnssPvt, pvt_flags};
use navbox_trajectory::TruthSample;
use std::sync::Arc;

/// The built-in GPS broadcast ephemeris (RINEX 2.10, 2012-10-31).
pub const BUILTIN_GPS_NAV: &str = include_str!("../../data/rinex/brdc3050.12n");
/// The built-in GLONASS broadcast ephemeris (RINEX 2.10, 2012-10-31).
pub const BUILTIN_GLONASS_NAV: &str = include_str!("../../data/rinex/brdc3050.12g");

/// Errors building the receiver.
#[derive(Debug, thiserror::Error)]
pub enum ReceiverError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("cannot read navigation file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Rinex(#[from] crate::gnss::rinex::RinexError),
}

/// One navigation source: its system, name and text, kept for `receiver.nav` (GPS) and
/// `receiver.gnav` (GLONASS).
#[derive(Debug, Clone)]
pub struct NavSource {
    pub system: crate::gnss::GnssSystem,
    pub name: String,
    pub text: Arc<str>,
}

/// The navigation sources of a signals configuration (built-in or from files).
pub fn nav_sources(cfg: &SignalsConfig) -> Result<Vec<NavSource>, ReceiverError> {
    let load = |system: crate::gnss::GnssSystem,
                file: &Option<String>,
                builtin: &str,
                name: &str|
     -> Result<NavSource, ReceiverError> {
        match file {
            None => Ok(NavSource {
                system,
                name: name.to_string(),
                text: Arc::from(builtin),
            }),
            Some(p) => {
                let text = navbox_common::fsutil::read_input_text(std::path::Path::new(p))
                    .map_err(|e| ReceiverError::Io {
                        path: p.clone(),
                        source: e.source,
                    })?;
                Ok(NavSource {
                    system,
                    name: p.clone(),
                    text: Arc::from(text),
                })
            }
        }
    };
    let sys = &cfg.systems;
    let mut sources = Vec::new();
    if sys.contains(&SystemName::Gps) {
        sources.push(load(
            crate::gnss::GnssSystem::Gps,
            &cfg.nav_gps_file,
            BUILTIN_GPS_NAV,
            "builtin:brdc3050.12n",
        )?);
    }
    if sys.contains(&SystemName::Glonass) {
        sources.push(load(
            crate::gnss::GnssSystem::Glonass,
            &cfg.nav_glonass_file,
            BUILTIN_GLONASS_NAV,
            "builtin:brdc3050.12g",
        )?);
    }
    Ok(sources)
}

/// The navigation data of the sources.
pub fn nav_data(sources: &[NavSource]) -> Result<Arc<NavData>, ReceiverError> {
    let mut nav = NavData::default();
    for s in sources {
        nav.merge(parse_nav(&s.text, &s.name)?);
    }
    Ok(Arc::new(nav))
}

/// A receiver model the assembly can build: it validates its configuration and takes the
/// signal environment it measures.
pub trait Model: Observables + Sized {
    /// Its configuration section.
    type Config;
    /// The model of `cfg` measuring the world of `signals`, `nav` and `jamming`; `seed` is the
    /// scenario seed.
    fn build(
        cfg: &Self::Config,
        signals: &SignalsConfig,
        nav: Arc<NavData>,
        jamming: Jamming,
        seed: u64,
    ) -> Result<Self, ReceiverError>;
}

/// Measurement level (`gnss.mode = "spp"`).
impl Model for MeasurementObservables {
    type Config = MeasurementModelConfig;
    fn build(
        cfg: &MeasurementModelConfig,
        signals: &SignalsConfig,
        nav: Arc<NavData>,
        jamming: Jamming,
        seed: u64,
    ) -> Result<Self, ReceiverError> {
        cfg.validate("gnss.measurement")?;
        let env = SignalEnvironment::new(signals, nav, jamming, seed, false)?;
        Ok(MeasurementObservables::new(cfg, env, seed))
    }
}

/// Correlator-level tracking loops (`gnss.mode = "tracking"`).
impl Model for TrackingObservables {
    type Config = TrackingConfig;
    fn build(
        cfg: &TrackingConfig,
        signals: &SignalsConfig,
        nav: Arc<NavData>,
        jamming: Jamming,
        seed: u64,
    ) -> Result<Self, ReceiverError> {
        let env = SignalEnvironment::new(signals, nav, jamming, seed, true)?;
        Ok(TrackingObservables::new(cfg, env, seed)?)
    }
}

/// A simulated receiver: a receiver model `M` and the single-point solver.
pub struct SimReceiver<M> {
    signals: SignalsConfig,
    nav: Arc<NavData>,
    sources: Vec<NavSource>,
    obs: M,
    spp: SppOptions,
    last_solution: Option<EpochSolution>,
    last_fix_pos: Option<Vector3<f64>>,
    meas: EpochMeasurements,
    signals_meas: Vec<MeasSignal>,
    /// `gnss.few_satellites`: only this many satellites (highest elevation) reach the solver.
    kept: Option<usize>,
    /// GLONASS minus GPS clock of the last fix with both, m (for the observables).
    isb_m: Option<f64>,
}

/// What a receiver's file outputs read of it (RINEX header and epochs, NMEA satellites),
/// whatever its model.
pub struct ReceiverView<'a> {
    signals: &'a SignalsConfig,
    nav: &'a NavData,
    sources: &'a [NavSource],
    obs: &'a EpochObs,
    solution: Option<&'a EpochSolution>,
}

impl SimReceiver<MeasurementObservables> {
    /// The measurement-level receiver of `signals` with the default loop parameters and no
    /// jammer (tests, benchmarks, tools).
    pub fn measurement(signals: &SignalsConfig, seed: u64) -> Result<Self, ReceiverError> {
        Self::new(
            signals,
            Jamming::default(),
            &MeasurementModelConfig::default(),
            seed,
        )
    }
}

impl SimReceiver<TrackingObservables> {
    /// The tracking receiver of `signals` with the default loops and no jammer.
    pub fn tracking(signals: &SignalsConfig, seed: u64) -> Result<Self, ReceiverError> {
        Self::new(
            signals,
            Jamming::default(),
            &TrackingConfig::default(),
            seed,
        )
    }
}

impl<M: Model> SimReceiver<M> {
    /// Builds the receiver of `signals` with `jamming` and the model of `model`; `seed` is
    /// the scenario seed (streams `gnss.clock*`, `gnss.obs.<sat>` / `gnss.tracking.*`).
    pub fn new(
        signals: &SignalsConfig,
        jamming: Jamming,
        model: &M::Config,
        seed: u64,
    ) -> Result<Self, ReceiverError> {
        signals.validate("gnss.signals")?;
        let sources = nav_sources(signals)?;
        let nav = nav_data(&sources)?;
        let sys = &signals.systems;
        let n = signals.channels;
        // The simulated atmosphere and orbits are the models the solver corrects with, so
        // only the receiver's own noise (given per measurement) enters the weights.
        let spp = SppOptions {
            elevation_mask_deg: signals.elevation_mask_deg,
            use_gps: sys.contains(&SystemName::Gps),
            use_glonass: sys.contains(&SystemName::Glonass),
            ionosphere: signals.ionosphere,
            troposphere: signals.troposphere,
            use_broadcast_accuracy: false,
            iono_residual_fraction: 0.0,
            tropo_residual_zenith_m: 0.0,
            ..SppOptions::default()
        };
        let obs = M::build(model, signals, nav.clone(), jamming, seed)?;
        Ok(SimReceiver {
            signals: signals.clone(),
            nav,
            sources,
            obs,
            spp,
            last_solution: None,
            last_fix_pos: None,
            meas: EpochMeasurements {
                t_rx: GpsTime::new(0, 0.0),
                sats: Vec::with_capacity(n),
            },
            signals_meas: Vec::with_capacity(n),
            kept: None,
            isb_m: None,
        })
    }

    /// The receiver model (the tracking receiver's bank: its counters, channels, events).
    pub fn model(&self) -> &M {
        &self.obs
    }
    pub fn model_mut(&mut self) -> &mut M {
        &mut self.obs
    }

    /// What the file outputs read.
    pub fn view(&self) -> ReceiverView<'_> {
        ReceiverView {
            signals: &self.signals,
            nav: &self.nav,
            sources: &self.sources,
            obs: self.obs.last(),
            solution: self.last_solution.as_ref(),
        }
    }

    pub fn signals(&self) -> &SignalsConfig {
        &self.signals
    }
    pub fn nav(&self) -> &NavData {
        &self.nav
    }
    /// The navigation texts used (for `receiver.nav`).
    pub fn nav_sources(&self) -> &[NavSource] {
        &self.sources
    }
    /// The solver options in use.
    pub fn spp_options(&self) -> &SppOptions {
        &self.spp
    }

    /// GPS time of scenario time `t_ns` from the scenario's start epoch.
    pub fn gps_time(start_week: u32, start_tow_s: f64, t_ns: u64) -> GpsTime {
        let whole = (t_ns / 1_000_000_000) as i64;
        let frac = (t_ns % 1_000_000_000) as f64 * 1e-9;
        GpsTime::from_week_tow(start_week, start_tow_s)
            .add_s(whole as f64)
            .add_s(frac)
    }

    /// Observables only (e.g. every 1 ms between PVT epochs).
    pub fn observe<'a>(
        &mut self,
        t_valid_ns: u64,
        truth_antenna: &TruthSample,
        start_week: u32,
        start_tow_s: f64,
        aiding: impl Into<EpochAiding<'a>>,
    ) -> &EpochObs {
        let t = Self::gps_time(start_week, start_tow_s, t_valid_ns);
        self.obs.epoch(t, truth_antenna, aiding.into())
    }

    /// [`SimReceiver::observe`] without reading the observables (a closed loop between its
    /// PVT epochs): the tracking receiver then builds them only if they are asked for
    /// ([`SimReceiver::last_obs`], [`SimReceiver::solve`]). The same state and numbers.
    pub fn advance<'a>(
        &mut self,
        t_valid_ns: u64,
        truth_antenna: &TruthSample,
        start_week: u32,
        start_tow_s: f64,
        aiding: impl Into<EpochAiding<'a>>,
    ) {
        let t = Self::gps_time(start_week, start_tow_s, t_valid_ns);
        self.obs.advance(t, truth_antenna, aiding.into());
    }

    /// Observables of the epoch and their PVT. `VALID` (and `fix_type` 3D) only with a 3-D
    /// position fix and a Doppler velocity; RAIM alarm / exclusion bits from the solver.
    pub fn pvt_at<'a>(
        &mut self,
        t_valid_ns: u64,
        truth_antenna: &TruthSample,
        start_week: u32,
        start_tow_s: f64,
        aiding: impl Into<EpochAiding<'a>>,
    ) -> GnssPvt {
        self.observe(t_valid_ns, truth_antenna, start_week, start_tow_s, aiding);
        self.solve(t_valid_ns, start_week, start_tow_s)
    }

    /// The model's correlation interval when it must be stepped every interval (tracking).
    pub fn interval_ns(&self) -> Option<u64> {
        self.obs.interval_ns()
    }

    /// No signal reaches the antenna while `blocked` (tracking: a GNSS outage).
    pub fn set_blocked(&mut self, blocked: bool) {
        self.obs.set_blocked(blocked);
    }

    /// From now on only the `kept` satellites of highest elevation reach the solver (None:
    /// all of them).
    pub fn set_satellites_kept(&mut self, kept: Option<usize>) {
        self.kept = kept;
    }

    /// The observables of the last solved epoch, corrected at the last fix (None before the
    /// first fix).
    pub fn last_observables(
        &self,
        t_valid_ns: u64,
        start_week: u32,
        start_tow_s: f64,
    ) -> Option<navbox_protocol::GnssObservables> {
        let r = self.last_fix_pos?;
        let sol = self.last_solution.as_ref()?;
        let obs = crate::gnss::spp::corrected_observables(
            &self.nav,
            &self.meas,
            &self.signals_meas,
            &[],
            &self.spp,
            &r,
        );
        let (week, tow) = crate::gps_time(start_week, start_tow_s, t_valid_ns);
        let valid = sol.has_fix() && sol.vel_ecef_mps.is_some();
        Some(crate::replay::rinex_replay::observables_message(
            &obs, sol, valid, self.isb_m, t_valid_ns, week, tow,
        ))
    }

    /// The PVT of the last observed epoch (`t_valid_ns`: its scenario time).
    pub fn solve(&mut self, t_valid_ns: u64, start_week: u32, start_tow_s: f64) -> GnssPvt {
        let pvt = self.solve_inner(t_valid_ns, start_week, start_tow_s);
        if pvt.flags & pvt_flags::VALID != 0
            && let Some(t) = self.obs.last().t_gps
        {
            let drift_var = self
                .last_solution
                .as_ref()
                .and_then(|s| s.clock_drift_var_m2ps2)
                .map_or(f64::NAN, |v| v / (C_MPS * C_MPS));
            self.obs
                .on_pvt(t, pvt.clock_bias_s, pvt.clock_drift_s_per_s, drift_var);
        }
        pvt
    }

    fn solve_inner(&mut self, t_valid_ns: u64, start_week: u32, start_tow_s: f64) -> GnssPvt {
        let obs = self.obs.last();
        self.meas.sats.clear();
        self.signals_meas.clear();
        if let Some(t_rx) = obs.t_rx {
            self.meas.t_rx = t_rx;
        }
        for ch in &obs.channels {
            let Some(pr) = ch.pseudorange_m else { continue };
            self.meas.sats.push(SatMeasurement {
                sat: ch.sat,
                pseudorange_m: pr,
                doppler_hz: ch.doppler_hz,
            });
            self.signals_meas.push(MeasSignal {
                carrier_hz: Some(ch.carrier_hz),
                code_sigma_m: Some(ch.code_sigma_m),
                doppler_sigma_mps: Some(ch.doppler_sigma_hz * C_MPS / ch.carrier_hz),
            });
        }
        if let Some(k) = self.kept {
            let mut el: Vec<(crate::gnss::SatId, f64)> = obs
                .channels
                .iter()
                .filter(|c| c.pseudorange_m.is_some())
                .map(|c| (c.sat, c.elevation_deg))
                .collect();
            el.sort_by(|a, b| b.1.total_cmp(&a.1));
            el.truncate(k);
            let mut j = 0;
            let signals = &mut self.signals_meas;
            self.meas.sats.retain(|m| {
                let keep = el.iter().any(|(s, _)| *s == m.sat);
                if !keep {
                    signals.remove(j);
                } else {
                    j += 1;
                }
                keep
            });
        }
        let tracked = self.meas.sats.len();
        let sol = solve_epoch_signals(
            &self.nav,
            &self.meas,
            &self.signals_meas,
            &self.spp,
            self.last_fix_pos,
        );
        let (week, tow) = crate::gps_time(start_week, start_tow_s, t_valid_ns);
        let mut pvt = crate::replay::rinex_replay::pvt_from_solution(&sol, t_valid_ns, week, tow);
        pvt.sats_tracked = tracked as u16;
        if sol.has_fix() {
            self.last_fix_pos = Some(sol.pos_ecef_m);
        }
        if obs.aided {
            pvt.flags |= pvt_flags::AIDED;
        }
        if self.kept.is_some() || self.isb_m.is_some() || sol.clock_bias_glo_m.is_some() {
            self.isb_m = crate::replay::rinex_replay::inter_system_bias_m(&sol).or(self.isb_m);
        }
        self.last_solution = Some(sol);
        pvt
    }

    /// The last epoch's observables (for the RINEX writer and NMEA GSV).
    pub fn last_obs(&self) -> &EpochObs {
        self.obs.last()
    }
    /// The last PVT epoch's full solution (residuals, rejections, RAIM report).
    pub fn last_solution(&self) -> Option<&EpochSolution> {
        self.last_solution.as_ref()
    }
}

impl ReceiverView<'_> {
    /// The last epoch's observables (for the RINEX writer).
    pub fn last_obs(&self) -> &EpochObs {
        self.obs
    }
    /// The navigation texts used (for `receiver.nav`).
    pub fn nav_sources(&self) -> &[NavSource] {
        self.sources
    }
    /// The systems observed with the signal each flies, in RINEX output order.
    pub fn observed_systems(&self) -> Vec<(crate::gnss::GnssSystem, crate::sim::signals::Signal)> {
        let o = self.signals;
        o.systems
            .iter()
            .map(|s| (s.system(), o.signal_of(s.system())))
            .collect()
    }

    /// The satellites of the last epoch as NMEA GSV/GSA want them.
    pub fn sats_in_view(&self) -> Vec<crate::output::nmea::SatInView> {
        let used = self
            .solution
            .map(|s| s.sats_used.clone())
            .unwrap_or_default();
        self.obs
            .channels
            .iter()
            .map(|ch| crate::output::nmea::SatInView {
                sat: ch.sat,
                elevation_deg: ch.elevation_deg,
                azimuth_deg: ch.azimuth_deg,
                cn0_dbhz: ch.cn0_dbhz,
                used: used.contains(&ch.sat),
            })
            .collect()
    }

    /// GLONASS (slot, frequency number) pairs of the navigation data.
    pub fn glonass_slots(&self) -> Vec<(u8, i8)> {
        self.nav
            .glonass
            .iter()
            .filter_map(|(slot, ephs)| ephs.first().map(|e| (*slot, e.freq_num)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, UnitQuaternion};
    use navbox_common::earth::{Geodetic, geodetic_to_ecef};

    pub(crate) fn static_truth(t_s: f64) -> TruthSample {
        TruthSample {
            t_s,
            pos_ecef_m: geodetic_to_ecef(&Geodetic::from_degrees(55.75, 37.62, 200.0)),
            vel_ecef_mps: Vector3::zeros(),
            acc_ecef_mps2: Vector3::zeros(),
            jerk_ecef_mps3: Vector3::zeros(),
            q_body_to_ecef: UnitQuaternion::identity(),
            omega_ib_body_radps: Vector3::zeros(),
            specific_force_body_mps2: Vector3::zeros(),
        }
    }

    /// A measurement-level receiver of `signals` with the default loops.
    pub(crate) fn measurement_rx(
        signals: &SignalsConfig,
        seed: u64,
    ) -> SimReceiver<MeasurementObservables> {
        let m = MeasurementModelConfig::default();
        SimReceiver::<MeasurementObservables>::new(signals, Jamming::default(), &m, seed).unwrap()
    }

    fn run(cfg: &SignalsConfig, seed: u64, n: u64) -> Vec<GnssPvt> {
        let mut rx = measurement_rx(cfg, seed);
        (0..n)
            .map(|k| {
                let t_ns = k * 100_000_000;
                rx.pvt_at(
                    t_ns,
                    &static_truth(t_ns as f64 * 1e-9),
                    1712,
                    259_200.0,
                    None,
                )
            })
            .collect()
    }

    /// Static receiver, default config (GPS L1 C/A + GLONASS-orbit L3OC), 30 s at 10 Hz:
    /// fixes every epoch, metre-level error, NEES consistent with the reported covariance.
    #[test]
    fn static_fix_accuracy_and_consistency() {
        let out = run(&SignalsConfig::default(), 1, 300);
        let truth = static_truth(0.0).pos_ecef_m;
        let (mut nees, mut err2, mut verr2, mut n) = (0.0, 0.0, 0.0, 0.0);
        for p in &out {
            assert!(
                p.flags & pvt_flags::VALID != 0,
                "no fix at {}",
                p.header.t_valid_ns
            );
            assert!(p.sats_used >= 8 && p.pdop < 3.0);
            let e = Vector3::from(p.pos_ecef_m) - truth;
            let c = Matrix3::from_row_slice(&p.pos_cov_ecef_m2);
            nees += (e.transpose() * c.try_inverse().unwrap() * e)[0];
            err2 += e.norm_squared();
            verr2 += Vector3::from(p.vel_ecef_mps).norm_squared();
            n += 1.0;
        }
        let (nees, rms, vrms) = (nees / n, (err2 / n).sqrt(), (verr2 / n).sqrt());
        eprintln!("static: 3D RMS {rms:.3} m, vel RMS {vrms:.4} m/s, mean NEES {nees:.2}");
        assert!(rms < 1.5, "{rms}");
        assert!(vrms < 0.05, "{vrms}");
        // Correlated code noise (tau 2.5 s) over 30 s: a wide band around 3.
        assert!((0.5..9.0).contains(&nees), "{nees}");
    }

    #[test]
    fn same_seed_same_output_and_channels_are_independent() {
        let cfg = SignalsConfig::default();
        assert_eq!(run(&cfg, 7, 20), run(&cfg, 7, 20));
        assert_ne!(run(&cfg, 7, 2)[1].pos_ecef_m, run(&cfg, 8, 2)[1].pos_ecef_m);
        // Fewer channels: the satellites tracked in both have identical observables.
        let mut few = cfg.clone();
        few.channels = 6;
        let mut a = measurement_rx(&cfg, 3);
        let mut b = measurement_rx(&few, 3);
        for k in 0..5u64 {
            let tr = static_truth(k as f64 * 0.1);
            a.pvt_at(k * 100_000_000, &tr, 1712, 259_200.0, None);
            b.pvt_at(k * 100_000_000, &tr, 1712, 259_200.0, None);
        }
        assert_eq!(b.last_obs().channels.len(), 6);
        for cb in &b.last_obs().channels {
            let ca = a
                .last_obs()
                .channels
                .iter()
                .find(|c| c.sat == cb.sat)
                .unwrap();
            assert_eq!(ca, cb);
        }
    }

    /// A strong jammer ramps C/N0 down: carrier lock goes first, then code, then the fix.
    #[test]
    fn jamming_loses_carrier_then_code() {
        let cfg = SignalsConfig {
            systems: vec![SystemName::Glonass],
            ..Default::default()
        };
        let jam = Jamming::new(
            &[crate::sim::jamming::JammerConfig {
                js_profile_db: vec![[0.0, 0.0], [10.0, 100.0]],
                q: 2.0,
                on_off: None,
                sats: Vec::new(),
                repeat_s: None,
            }],
            "gnss.jammers",
        )
        .unwrap();
        let m = MeasurementModelConfig::default();
        let mut rx = SimReceiver::<MeasurementObservables>::new(&cfg, jam, &m, 1).unwrap();
        let (mut carrier_lost_js, mut code_lost_js) = (None, None);
        for k in 0..100u64 {
            let t = k as f64 * 0.1;
            rx.pvt_at(k * 100_000_000, &static_truth(t), 1712, 259_200.0, None);
            let chans = &rx.last_obs().channels;
            let js = 10.0 * t;
            if carrier_lost_js.is_none() && chans.iter().any(|c| c.carrier_phase_cyc.is_none()) {
                carrier_lost_js = Some(js);
            }
            if code_lost_js.is_none() && chans.iter().any(|c| c.pseudorange_m.is_none()) {
                code_lost_js = Some(js);
            }
        }
        let (cl, dl) = (carrier_lost_js.unwrap(), code_lost_js.unwrap());
        eprintln!(
            "L3OC, 42 Hz PLL: first carrier loss at J/S {cl:.0} dB, first code loss at {dl:.0} dB"
        );
        // Oracle: 42 Hz holds to 50.8 dB at 45 dB-Hz with 4.6 deg of jerk stress; static
        // (no stress) 3 sigma = 90 deg at 21.9 dB-Hz, J/S 51.3 dB, nearly independent of
        // the nominal C/N0 once the jammer dominates; the ramp is sampled every 1 dB.
        assert!((51.0..=52.0).contains(&cl), "{cl}");
        assert!(dl > cl + 5.0, "{dl}");
    }

    /// 1 ms epochs work: phase advances consistently with the Doppler.
    #[test]
    fn millisecond_epochs_phase_and_doppler_agree() {
        let mut rx = measurement_rx(&SignalsConfig::default(), 2);
        let tr = static_truth(0.0);
        let o0 = rx.observe(0, &tr, 1712, 259_200.0, None).clone();
        let mut o1 = o0.clone();
        for k in 1..=100u64 {
            o1 = rx
                .observe(
                    k * 1_000_000,
                    &static_truth(k as f64 * 1e-3),
                    1712,
                    259_200.0,
                    None,
                )
                .clone();
        }
        for c1 in &o1.channels {
            let c0 = o0.channels.iter().find(|c| c.sat == c1.sat).unwrap();
            let dphi = c1.carrier_phase_cyc.unwrap() - c0.carrier_phase_cyc.unwrap();
            let d_mean = 0.5 * (c0.doppler_hz.unwrap() + c1.doppler_hz.unwrap());
            // -D * 0.1 s vs the phase change, within noise (< 0.1 cycle).
            assert!(
                (dphi + d_mean * 0.1).abs() < 0.1,
                "{}: {dphi} vs {}",
                c1.sat,
                -d_mean * 0.1
            );
        }
    }
}

#[cfg(test)]
mod paper_hd {
    use super::*;
    use nalgebra::Matrix3;
    use navbox_trajectory::{TrajectoryConfig, TrajectoryKind, build};

    struct Figures {
        fix_rate: f64,
        pos95_m: f64,
        vel95_mps: f64,
        nees_pos: f64,
        nees_vel: f64,
        lock_rate: f64,
    }

    fn fly(pll_bw_hz: f64, dur_s: f64) -> Figures {
        let traj = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).unwrap();
        let m = MeasurementModelConfig {
            pll_bw_hz,
            ..Default::default()
        };
        let mut rx = SimReceiver::<MeasurementObservables>::new(
            &SignalsConfig::default(),
            Jamming::default(),
            &m,
            11,
        )
        .unwrap();
        let n = (dur_s * 10.0) as u64;
        let (mut pe, mut ve, mut np, mut nv) = (Vec::new(), Vec::new(), 0.0, 0.0);
        let (mut locked, mut chans) = (0usize, 0usize);
        for k in 0..n {
            let t_ns = k * 100_000_000;
            let tr = traj.truth(t_ns as f64 * 1e-9);
            let p = rx.pvt_at(t_ns, &tr, 1712, 259_200.0, None);
            let o = rx.last_obs();
            chans += o.channels.len();
            locked += o
                .channels
                .iter()
                .filter(|c| c.carrier_phase_cyc.is_some())
                .count();
            if p.flags & pvt_flags::VALID == 0 {
                continue;
            }
            let e = Vector3::from(p.pos_ecef_m) - tr.pos_ecef_m;
            let v = Vector3::from(p.vel_ecef_mps) - tr.vel_ecef_mps;
            np += (e.transpose()
                * Matrix3::from_row_slice(&p.pos_cov_ecef_m2)
                    .try_inverse()
                    .unwrap()
                * e)[0];
            nv += (v.transpose()
                * Matrix3::from_row_slice(&p.vel_cov_ecef_m2ps2)
                    .try_inverse()
                    .unwrap()
                * v)[0];
            pe.push(e.norm());
            ve.push(v.norm());
        }
        let m = pe.len().max(1) as f64;
        let p95 = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v.get(((v.len() as f64) * 0.95) as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        Figures {
            fix_rate: pe.len() as f64 / n as f64,
            pos95_m: p95(&mut pe),
            vel95_mps: p95(&mut ve),
            nees_pos: np / m,
            nees_vel: nv / m,
            lock_rate: locked as f64 / chans.max(1) as f64,
        }
    }

    /// paper-hd (50 g, 50 g/s) with the default GPS L1 C/A + GLONASS-orbit L3OC receiver.
    /// At the paper's unaided 42 Hz PLL the carrier holds (theta_e 4.6 deg at L3, 6 deg at
    /// L1 against 90 / 45 deg); at 15 Hz the jerk stress (~100..130 deg) breaks carrier
    /// lock at the manoeuvre peaks, so Doppler (and VALID) drop there.
    #[test]
    fn paper_hd_pvt_accuracy_and_nees() {
        let f = fly(42.0, 60.0);
        eprintln!(
            "paper-hd, PLL 42 Hz: fix {:.3}, carrier lock {:.3}, pos 95% {:.3} m, vel 95% {:.4} m/s, NEES pos {:.2} vel {:.2}",
            f.fix_rate, f.lock_rate, f.pos95_m, f.vel95_mps, f.nees_pos, f.nees_vel
        );
        assert!(f.fix_rate > 0.99 && f.lock_rate > 0.99);
        assert!(f.pos95_m < 1.0 && f.vel95_mps < 0.1);
        let g = fly(15.0, 60.0);
        eprintln!(
            "paper-hd, PLL 15 Hz: fix {:.3}, carrier lock {:.3}, pos 95% {:.3} m, vel 95% {:.4} m/s, NEES pos {:.2} vel {:.2}",
            g.fix_rate, g.lock_rate, g.pos95_m, g.vel95_mps, g.nees_pos, g.nees_vel
        );
        assert!(g.lock_rate < f.lock_rate);
    }
}
