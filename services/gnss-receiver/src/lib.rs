//! # gnss-receiver
//!
//! The GNSS receiver model of navbox, three modes behind one process interface:
//! - `spp` (the default): the measurement-level receiver of [`receiver`]: the broadcast GPS and
//!   GLONASS constellations, pseudorange / carrier / Doppler observables at each PVT epoch
//!   with noise from C/N0, jamming and loop bandwidths (the formulas of
//!   `tracking-oracle.md`, not yet tracking loops), solved by the WLS single-point solver
//!   with RAIM of [`gnss::spp`], with the covariances the solver computes. It writes
//!   `receiver.obs` (RINEX 3) and `receiver.nav` beside `nmea.log`.
//! - `pvt-noise`: the true antenna position and velocity plus Gaussian noise of a configured
//!   covariance, so a filter fed by it is perfectly informed; the integrity scenarios inject
//!   their faults here.
//! - `replay`: PVTs from a file ([`replay`]: navbox CSV, RTKLIB `.pos`, NMEA).
//!
//! Every mode writes `nmea.log` and can serve the NMEA stream on a TCP port
//! (`gnss.nmea_tcp_port`). The tracking-loop receiver (a later issue) replaces the
//! measurement-level noise behind the same observables interface.
//!
//! The receiver reads the nav computer's aiding (the declared aiding-link latency is its
//! look-ahead): with `gnss.measurement.observables.aided_pll_bw_hz` set, the
//! measurement-level model narrows its carrier loops to that bandwidth while aiding is valid
//! and fresh, and their dynamic stress becomes the residual the aiding leaves.
//!
//! ## Layers
//! Bottom up, after gnss-sdr's kernels / blocks / glue; each module names only those below
//! it (the workspace's `services/navbox/tests/layering.rs` fails on any cycle):
//! - kernels: [`gnss`] (time, ephemerides, atmosphere, the single-point solver, file
//!   formats), [`aiding`] (extrapolation and LOS projection of the nav computer's aiding, and
//!   [`aiding::EpochAiding`], the aiding one step is given);
//! - the world: [`sim`] (signals, oscillator, jammers, the signal environment);
//! - the record: [`observables`] (per-channel observables and the models' interface);
//! - the loops: [`tracking`] (kernels, channel, the channel bank);
//! - the receiver assembly: [`receiver`] (the measurement-level model, and `SimReceiver`: a
//!   model and the solver), [`config`], [`replay`], [`output`], and `PvtSource` here;
//! - the service boundary: [`wire`] (the bank on the protocol's topics) and [`service`].

pub mod aiding;
pub mod config;
pub mod gnss;
pub mod observables;
pub mod output;
pub mod receiver;
pub mod replay;
pub mod service;
pub mod sim;
// The tracking code writes `!(x <= bound)` on purpose, so that a NaN counts as out of
// bounds; clippy 1.95 flags that form (neg_cmp_op_on_partial_ord). Allowed for that module
// only, from here, until its owners settle it.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub mod tracking;
pub mod wire;

pub use config::{GnssConfig, GnssFault, GnssMode};

use receiver::{MeasurementObservables, ReceiverView, SimReceiver};
use tracking::bank::TrackingObservables;

use nalgebra::{Matrix3, Vector3};
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
use navbox_common::rng::{self, NavRng};
use navbox_protocol::{GnssPvt, fix_type, pvt_flags};
use navbox_trajectory::TruthSample;
use rand_distr::{Distribution, StandardNormal};

/// Where PVTs come from.
pub enum PvtSource {
    /// The `pvt-noise` model on a fixed epoch grid.
    Noise {
        model: Box<PvtNoiseModel>,
        period_ns: u64,
        next_ns: u64,
    },
    /// Recorded PVTs.
    Replay { pvts: Vec<GnssPvt>, next: usize },
    /// A RINEX file solved epoch by epoch: PVTs and observables.
    Rinex {
        epochs: Vec<(GnssPvt, navbox_protocol::GnssObservables)>,
        next: usize,
    },
    /// The simulated measurement-level receiver (`spp`).
    Spp(Box<SimSource<MeasurementObservables>>),
    /// The simulated tracking receiver (the loops).
    Tracking(Box<SimSource<TrackingObservables>>),
}

/// A simulated receiver on its step grid: observables every `step_ns` (the PVT period, or
/// the tracking loops' 1 ms interval), a PVT every `period_ns`.
pub struct SimSource<M> {
    /// The receiver.
    pub rx: SimReceiver<M>,
    cfg: GnssConfig,
    period_ns: u64,
    step_ns: u64,
    next_ns: u64,
}

/// A no-fix PVT at `p`'s epoch (time of validity, GPS week and second kept).
fn no_fix_like(p: &GnssPvt) -> GnssPvt {
    let mut q = GnssPvt {
        fix_type: fix_type::NONE,
        ..Default::default()
    };
    q.header = p.header;
    q.gps_week = p.gps_week;
    q.gps_tow_s = p.gps_tow_s;
    q
}

impl PvtSource {
    pub fn noise(cfg: &GnssConfig, seed: u64) -> Self {
        PvtSource::Noise {
            model: Box::new(PvtNoiseModel::new(cfg, seed)),
            period_ns: cfg.period_ns(),
            next_ns: 0,
        }
    }

    /// A replayed PVT file. The configured outages (`gnss.outages_s`, as in a simulated
    /// receiver) blank the file's epochs inside them: each becomes a no-fix PVT at its own
    /// time of validity, so a user tries an outage on a recording without editing it.
    pub fn replay(r: replay::GnssReplay, cfg: &GnssConfig) -> Self {
        let mut pvts = r.pvts;
        for p in pvts
            .iter_mut()
            .filter(|p| cfg.in_outage(p.header.t_valid_ns))
        {
            *p = no_fix_like(p);
        }
        PvtSource::Replay { pvts, next: 0 }
    }

    /// A solved RINEX file; the configured outages blank its epochs as in [`Self::replay`]
    /// (no fix, no observables).
    pub fn rinex(r: replay::rinex_replay::RinexReplay, cfg: &GnssConfig) -> Self {
        let mut epochs = r.epochs;
        for (p, o) in epochs
            .iter_mut()
            .filter(|(p, _)| cfg.in_outage(p.header.t_valid_ns))
        {
            *p = no_fix_like(p);
            let header = o.header;
            *o = navbox_protocol::GnssObservables::default();
            o.header = header;
        }
        PvtSource::Rinex { epochs, next: 0 }
    }

    /// The observables of the epoch the last [`PvtSource::step`] returned a PVT for, where
    /// the source has them (`rinex`; `spp` outside outages). `start_*`: the scenario start.
    pub fn observables(
        &self,
        start_gps_week: u32,
        start_gps_tow_s: f64,
    ) -> Option<navbox_protocol::GnssObservables> {
        match self {
            PvtSource::Rinex { epochs, next } => {
                next.checked_sub(1).and_then(|k| epochs.get(k)).map(|e| e.1)
            }
            PvtSource::Spp(s) => s.observables(start_gps_week, start_gps_tow_s),
            _ => None,
        }
    }

    /// The simulated receiver of `cfg` (`spp` or `tracking`).
    pub fn sim(cfg: &GnssConfig, seed: u64) -> Result<Self, receiver::ReceiverError> {
        Ok(match cfg.mode {
            GnssMode::Tracking => {
                PvtSource::Tracking(Box::new(SimSource::new(cfg, &cfg.tracking, seed)?))
            }
            _ => PvtSource::Spp(Box::new(SimSource::new(cfg, &cfg.measurement, seed)?)),
        })
    }

    /// What the file outputs (RINEX, NMEA satellites) read of a simulated receiver, when
    /// that is the source.
    pub fn receiver_view(&self) -> Option<ReceiverView<'_>> {
        match self {
            PvtSource::Spp(s) => Some(s.rx.view()),
            PvtSource::Tracking(s) => Some(s.rx.view()),
            _ => None,
        }
    }

    /// Time of the next step not after `t_end_ns`, if any: the next PVT epoch, or (tracking)
    /// the end of the next correlation interval.
    pub fn next_step(&self, t_end_ns: u64) -> Option<u64> {
        match self {
            PvtSource::Noise { next_ns, .. } => Some(*next_ns).filter(|e| *e <= t_end_ns),
            PvtSource::Spp(s) => s.next_step(t_end_ns),
            PvtSource::Tracking(s) => s.next_step(t_end_ns),
            PvtSource::Replay { pvts, next } => pvts
                .get(*next)
                .map(|p| p.header.t_valid_ns)
                .filter(|e| *e <= t_end_ns),
            PvtSource::Rinex { epochs, next } => epochs
                .get(*next)
                .map(|p| p.0.header.t_valid_ns)
                .filter(|e| *e <= t_end_ns),
        }
    }

    /// A restarted receiver joining a running system: its next step becomes the first one
    /// at or after `t_ns` (on its own grid), nothing earlier is computed. A simulated
    /// receiver then starts its channels at that step as it does at scenario time 0 (the
    /// almanac, the ephemerides and the last position survive a restart of the process: a
    /// warm start). Returns the number of steps skipped.
    pub fn skip_to(&mut self, t_ns: u64) -> u64 {
        let on_grid = |next: &mut u64, step: u64| {
            let step = step.max(1);
            let target = t_ns.div_ceil(step) * step;
            let skipped = target.saturating_sub(*next) / step;
            *next = (*next).max(target);
            skipped
        };
        match self {
            PvtSource::Noise {
                period_ns, next_ns, ..
            } => on_grid(next_ns, *period_ns),
            PvtSource::Spp(s) => on_grid(&mut s.next_ns, s.step_ns),
            PvtSource::Tracking(s) => on_grid(&mut s.next_ns, s.step_ns),
            PvtSource::Replay { pvts, next } => {
                let first = pvts.partition_point(|p| p.header.t_valid_ns < t_ns);
                let skipped = first.saturating_sub(*next);
                *next = (*next).max(first);
                skipped as u64
            }
            PvtSource::Rinex { epochs, next } => {
                let first = epochs.partition_point(|p| p.0.header.t_valid_ns < t_ns);
                let skipped = first.saturating_sub(*next);
                *next = (*next).max(first);
                skipped as u64
            }
        }
    }

    /// The step [`PvtSource::next_step`] returned (`truth` of the IMU at that time, used by
    /// the models only; `aiding`: the nav computer's aiding of this step with its switch
    /// time, for the loops): the PVT when the
    /// step is a PVT epoch.
    pub fn step(
        &mut self,
        truth: &TruthSample,
        start_gps_week: u32,
        start_gps_tow_s: f64,
        aiding: aiding::EpochAiding<'_>,
    ) -> Option<GnssPvt> {
        match self {
            PvtSource::Noise {
                model,
                period_ns,
                next_ns,
            } => {
                let p = model.measure(truth, *next_ns, start_gps_week, start_gps_tow_s);
                *next_ns += *period_ns;
                Some(p)
            }
            PvtSource::Replay { pvts, next } => {
                let p = pvts.get(*next).copied().unwrap_or_default();
                *next += 1;
                Some(p)
            }
            PvtSource::Rinex { epochs, next } => {
                let p = epochs.get(*next).map(|e| e.0).unwrap_or_default();
                *next += 1;
                Some(p)
            }
            PvtSource::Spp(s) => s.step(truth, start_gps_week, start_gps_tow_s, aiding),
            PvtSource::Tracking(s) => s.step(truth, start_gps_week, start_gps_tow_s, aiding),
        }
    }
}

impl<M: receiver::Model> SimSource<M> {
    /// The receiver of `cfg` with the model of `model`.
    fn new(
        cfg: &GnssConfig,
        model: &M::Config,
        seed: u64,
    ) -> Result<Self, receiver::ReceiverError> {
        let jamming = cfg.jamming()?;
        let rx = SimReceiver::<M>::new(&cfg.signals, jamming, model, seed)?;
        let period_ns = cfg.period_ns();
        let step_ns = rx.interval_ns().unwrap_or(period_ns);
        Ok(SimSource {
            rx,
            cfg: cfg.clone(),
            period_ns,
            step_ns,
            next_ns: 0,
        })
    }

    fn next_step(&self, t_end_ns: u64) -> Option<u64> {
        Some(self.next_ns).filter(|e| *e <= t_end_ns)
    }

    /// The corrected observables of the last PVT epoch (measurement level, outside outages).
    fn observables(
        &self,
        start_gps_week: u32,
        start_gps_tow_s: f64,
    ) -> Option<navbox_protocol::GnssObservables> {
        if self.rx.interval_ns().is_some() {
            return None;
        }
        let e = self.next_ns.checked_sub(self.step_ns)?;
        if self.cfg.in_outage(e) {
            return None;
        }
        self.rx.last_observables(e, start_gps_week, start_gps_tow_s)
    }

    /// See [`PvtSource::step`].
    fn step(
        &mut self,
        truth: &TruthSample,
        start_gps_week: u32,
        start_gps_tow_s: f64,
        aiding: aiding::EpochAiding<'_>,
    ) -> Option<GnssPvt> {
        let SimSource {
            rx,
            cfg,
            period_ns,
            step_ns,
            next_ns,
        } = self;
        let e = *next_ns;
        *next_ns += *step_ns;
        let outage = cfg.in_outage(e);
        let is_epoch = e.is_multiple_of(*period_ns);
        let antenna = cfg.antenna_truth(truth);
        if rx.interval_ns().is_some() {
            // The loops run through outages (the signal is gone: they lose lock
            // and search again when it returns).
            rx.set_blocked(outage);
            rx.advance(e, &antenna, start_gps_week, start_gps_tow_s, aiding);
            if !is_epoch {
                return None;
            }
            return Some(rx.solve(e, start_gps_week, start_gps_tow_s));
        }
        if outage {
            return Some(no_fix_pvt(e, start_gps_week, start_gps_tow_s));
        }
        if !cfg.few_satellites.is_empty() {
            rx.set_satellites_kept(cfg.satellites_kept(e));
        }
        Some(rx.pvt_at(e, &antenna, start_gps_week, start_gps_tow_s, aiding))
    }
}

/// A PVT without a fix at `t_valid_ns` (an outage), its GPS time set from the scenario's start.
fn no_fix_pvt(t_valid_ns: u64, start_gps_week: u32, start_gps_tow_s: f64) -> GnssPvt {
    let mut p = GnssPvt {
        fix_type: fix_type::NONE,
        ..Default::default()
    };
    p.header.t_valid_ns = t_valid_ns;
    let (w, s) = gps_time(start_gps_week, start_gps_tow_s, t_valid_ns);
    p.gps_week = w;
    p.gps_tow_s = s;
    p
}

/// The `pvt-noise` receiver: truth + noise, covariance = the noise's covariance.
pub struct PvtNoiseModel {
    cfg: GnssConfig,
    pos_rng: NavRng,
    vel_rng: NavRng,
    /// Current position noise in NED (Gauss-Markov state), m.
    pos_noise_ned_m: Vector3<f64>,
    started: bool,
}

impl PvtNoiseModel {
    /// RNG streams: `gnss.pvt-noise.pos` and `gnss.pvt-noise.vel`, instance 0.
    pub fn new(cfg: &GnssConfig, seed: u64) -> Self {
        PvtNoiseModel {
            cfg: cfg.clone(),
            pos_rng: rng::stream(seed, "gnss.pvt-noise.pos", 0),
            vel_rng: rng::stream(seed, "gnss.pvt-noise.vel", 0),
            pos_noise_ned_m: Vector3::zeros(),
            started: false,
        }
    }

    fn normal3(rng: &mut NavRng) -> Vector3<f64> {
        Vector3::new(
            StandardNormal.sample(rng),
            StandardNormal.sample(rng),
            StandardNormal.sample(rng),
        )
    }

    /// The PVT at epoch `t_valid_ns` for the IMU truth `truth` (moved to the antenna by the
    /// configured lever arm). Inside an outage: a no-fix PVT (noise streams not advanced, so
    /// an outage does not change the noise after it). The header's time of validity is
    /// set; the publisher fills the rest of the header.
    pub fn measure(
        &mut self,
        truth: &TruthSample,
        t_valid_ns: u64,
        start_gps_week: u32,
        start_gps_tow_s: f64,
    ) -> GnssPvt {
        if self.cfg.in_outage(t_valid_ns) {
            let mut pvt = no_fix_pvt(t_valid_ns, start_gps_week, start_gps_tow_s);
            pvt.flags = pvt_flags::MODEL_PVT_NOISE;
            return pvt;
        }
        let antenna = self.cfg.antenna_truth(truth);
        let truth = &antenna;
        let sp = Vector3::from(self.cfg.pos_sigma_ned_m);
        let sv = Vector3::from(self.cfg.vel_sigma_ned_mps);
        let w = Self::normal3(&mut self.pos_rng);
        let phi = if self.cfg.pos_corr_time_s > 0.0 {
            (-1.0 / (self.cfg.rate_hz * self.cfg.pos_corr_time_s)).exp()
        } else {
            0.0
        };
        self.pos_noise_ned_m = if self.started {
            self.pos_noise_ned_m * phi + w.component_mul(&sp) * (1.0 - phi * phi).sqrt()
        } else {
            w.component_mul(&sp)
        };
        self.started = true;
        let vel_noise_ned = Self::normal3(&mut self.vel_rng).component_mul(&sv);

        let geo = ecef_to_geodetic(&truth.pos_ecef_m);
        let c = c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
        let mut pos = truth.pos_ecef_m + c * self.pos_noise_ned_m;
        let mut vel = truth.vel_ecef_mps + c * vel_noise_ned;
        let t_s = t_valid_ns as f64 * 1e-9;
        let mut faulted = false;
        for f in self
            .cfg
            .faults
            .iter()
            .filter(|f| t_s >= f.start_s && t_s < f.end_s)
        {
            let ramp = Vector3::from(f.pos_ramp_ned_mps);
            pos += c * (Vector3::from(f.pos_step_ned_m) + ramp * (t_s - f.start_s));
            vel += c * (Vector3::from(f.vel_step_ned_mps) + ramp);
            faulted = true;
        }
        let pos_cov = c * Matrix3::from_diagonal(&sp.component_mul(&sp)) * c.transpose();
        let vel_cov = c * Matrix3::from_diagonal(&sv.component_mul(&sv)) * c.transpose();

        let mut pvt = GnssPvt::default();
        pvt.header.t_valid_ns = t_valid_ns;
        pvt.pos_ecef_m = pos.into();
        pvt.vel_ecef_mps = vel.into();
        pvt.pos_cov_ecef_m2 = row_major(&pos_cov);
        pvt.vel_cov_ecef_m2ps2 = row_major(&vel_cov);
        let (week, tow) = gps_time(start_gps_week, start_gps_tow_s, t_valid_ns);
        pvt.gps_week = week;
        pvt.gps_tow_s = tow;
        pvt.flags = pvt_flags::VALID
            | pvt_flags::MODEL_PVT_NOISE
            | if faulted {
                pvt_flags::INJECTED_FAULT
            } else {
                0
            };
        pvt.fix_type = fix_type::FIX_3D;
        pvt.sats_used = self.cfg.sats_used;
        pvt.sats_tracked = self.cfg.sats_used;
        // No geometry in this model: DOPs are reported as the ratio of the reported sigmas to
        // a 1 m UERE, which is what a consumer would compute from the covariance.
        pvt.pdop = (sp.norm_squared()).sqrt() as f32;
        pvt.hdop = (sp.x * sp.x + sp.y * sp.y).sqrt() as f32;
        pvt.vdop = sp.z as f32;
        pvt
    }
}

/// 3x3 matrix to the wire's row-major layout.
pub fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

/// GPS week and time of week of scenario time `t_ns`.
pub fn gps_time(start_week: u32, start_tow_s: f64, t_ns: u64) -> (u32, f64) {
    const WEEK_S: f64 = 604_800.0;
    let tow = start_tow_s + t_ns as f64 * 1e-9;
    let extra = (tow / WEEK_S).floor();
    (start_week + extra as u32, tow - extra * WEEK_S)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;
    use navbox_common::earth::{Geodetic, geodetic_to_ecef};

    fn truth() -> TruthSample {
        TruthSample {
            t_s: 0.0,
            pos_ecef_m: geodetic_to_ecef(&Geodetic::from_degrees(55.75, 37.62, 200.0)),
            vel_ecef_mps: Vector3::new(10.0, -5.0, 1.0),
            acc_ecef_mps2: Vector3::zeros(),
            jerk_ecef_mps3: Vector3::zeros(),
            q_body_to_ecef: UnitQuaternion::identity(),
            omega_ib_body_radps: Vector3::zeros(),
            specific_force_body_mps2: Vector3::zeros(),
        }
    }

    /// The reported covariance is the covariance of the added noise (NEES ~ 3).
    #[test]
    fn reported_covariance_matches_the_noise() {
        let cfg = GnssConfig {
            pos_sigma_ned_m: [0.5, 1.0, 2.0],
            vel_sigma_ned_mps: [0.1, 0.1, 0.3],
            ..Default::default()
        };
        let mut m = PvtNoiseModel::new(&cfg, 3);
        let t = truth();
        let n = 20000;
        let (mut nees_p, mut nees_v) = (0.0, 0.0);
        for k in 0..n {
            let p = m.measure(&t, k * 100_000_000, 1712, 259_200.0);
            let pc = Matrix3::from_row_slice(&p.pos_cov_ecef_m2);
            let vc = Matrix3::from_row_slice(&p.vel_cov_ecef_m2ps2);
            let dp = Vector3::from(p.pos_ecef_m) - t.pos_ecef_m;
            let dv = Vector3::from(p.vel_ecef_mps) - t.vel_ecef_mps;
            nees_p += (dp.transpose() * pc.try_inverse().unwrap() * dp)[0];
            nees_v += (dv.transpose() * vc.try_inverse().unwrap() * dv)[0];
        }
        let (nees_p, nees_v) = (nees_p / n as f64, nees_v / n as f64);
        // Mean NEES of 3-D Gaussian errors: 3, standard error sqrt(6/n) = 0.017.
        assert!((nees_p - 3.0).abs() < 0.06, "{nees_p}");
        assert!((nees_v - 3.0).abs() < 0.06, "{nees_v}");
    }

    #[test]
    fn same_seed_same_noise_other_seed_other_noise() {
        let cfg = GnssConfig::default();
        let a = PvtNoiseModel::new(&cfg, 1).measure(&truth(), 0, 1712, 0.0);
        let b = PvtNoiseModel::new(&cfg, 1).measure(&truth(), 0, 1712, 0.0);
        let c = PvtNoiseModel::new(&cfg, 2).measure(&truth(), 0, 1712, 0.0);
        assert_eq!(a, b);
        assert_ne!(a.pos_ecef_m, c.pos_ecef_m);
    }

    #[test]
    fn gauss_markov_position_noise_is_correlated() {
        let cfg = GnssConfig {
            pos_corr_time_s: 10.0,
            ..Default::default()
        };
        let mut m = PvtNoiseModel::new(&cfg, 5);
        let t = truth();
        let xs: Vec<f64> = (0..20000)
            .map(|k| m.measure(&t, k * 100_000_000, 0, 0.0).pos_ecef_m[0] - t.pos_ecef_m[0])
            .collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        let cov1 = xs
            .windows(2)
            .map(|w| (w[0] - mean) * (w[1] - mean))
            .sum::<f64>()
            / (xs.len() - 1) as f64;
        let rho = cov1 / var;
        let expect = (-0.1f64 / 10.0).exp();
        assert!(
            (rho - expect).abs() < 0.01,
            "lag-1 correlation {rho} vs {expect}"
        );
    }

    #[test]
    fn config_validation_names_the_key() {
        let bad = GnssConfig {
            rate_hz: 3.0,
            ..Default::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "gnss.rate_hz");
        let bad = GnssConfig {
            vel_sigma_ned_mps: [0.1, f64::NAN, 0.1],
            ..Default::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "gnss.vel_sigma_ned_mps");
        assert!(GnssConfig::default().validate().is_ok());
        // Faults belong to the pvt-noise model; asking for them with the (default) spp
        // receiver is an error, not a silent no-op.
        let fault = GnssFault {
            start_s: 1.0,
            end_s: 2.0,
            pos_step_ned_m: [5.0, 0.0, 0.0],
            vel_step_ned_mps: [0.0; 3],
            pos_ramp_ned_mps: [0.0; 3],
        };
        let bad = GnssConfig {
            faults: vec![fault.clone()],
            ..Default::default()
        };
        let e = bad.validate().unwrap_err();
        assert_eq!(e.key, "gnss.faults");
        assert!(e.problem.contains("pvt-noise"), "{}", e.problem);
        let ok = GnssConfig {
            mode: GnssMode::PvtNoise,
            faults: vec![fault],
            ..Default::default()
        };
        assert!(ok.validate().is_ok());
    }

    #[test]
    fn repeating_outages_recur_every_period_and_a_bad_period_is_refused() {
        let mut cfg = GnssConfig {
            outages_s: vec![[100.0, 140.0]],
            outages_repeat_s: Some(600.0),
            ..Default::default()
        };
        assert!(cfg.validate().is_ok());
        let s = 1_000_000_000u64;
        for k in 0..6u64 {
            assert!(cfg.in_outage((k * 600 + 120) * s));
            assert!(!cfg.in_outage((k * 600 + 99) * s));
            assert!(!cfg.in_outage((k * 600 + 140) * s));
        }
        cfg.outages_repeat_s = Some(120.0);
        assert_eq!(cfg.validate().unwrap_err().key, "gnss.outages_repeat_s");
        cfg.outages_repeat_s = None;
        assert!(
            !cfg.in_outage(720 * s),
            "without a period an outage happens once"
        );
    }

    #[test]
    fn gps_time_rolls_over_the_week() {
        assert_eq!(gps_time(1712, 604_799.5, 1_000_000_000), (1713, 0.5));
    }
}
