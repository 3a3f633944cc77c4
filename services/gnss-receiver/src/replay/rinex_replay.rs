//! `gnss.mode = "rinex"`: a RINEX observation file and its navigation file solved epoch by
//! epoch by navbox's own single-point solver ([`crate::gnss::pvt_file::solve_obs`]: code,
//! Doppler, Hatch carrier smoothing, the ionosphere-free code where the file's pair allows
//! it, RAIM), published as PVTs and observables in scenario time.
//!
//! Time: an epoch's receiver time tag (GPST) minus the scenario start (`start.gps_week`,
//! `start.gps_tow_s`) is its time of validity, to the nanosecond, as the PVT replay maps its
//! rows; an epoch before the start is refused with the file, line and field. The whole file
//! is solved when the receiver starts (536 epochs of the walk: a few ms), so a bad file
//! fails before the run.
//!
//! Few satellites (`gnss.few_satellites`): in each window only the `keep` satellites of
//! highest elevation (at the epoch's fix without the window) are left in the observation
//! epochs, and the file is solved again: the window's epochs then have no fix below 4
//! satellites, and their observables carry what remains.

use crate::config::FewSatellites;
use crate::gnss::pvt_file::{self, PvtOptions, PvtRun};
use crate::gnss::rinex::RinexError;
use crate::gnss::rinex_nav::{NavData, read_nav};
use crate::gnss::rinex_obs::{ObsData, read_obs};
use crate::gnss::spp::{CorrectedObs, EpochSolution};
use crate::gnss::{C_MPS, GpsTime};
use crate::row_major;
use navbox_protocol::{
    GnssObservables, GnssPvt, MAX_OBS_SATS, SatObservation, fix_type, pvt_flags, sat_obs_flags,
};
use std::path::Path;
use thiserror::Error;

/// Errors of the RINEX replay; each names the file, and the line and field where there is
/// one.
#[derive(Debug, Error)]
pub enum RinexReplayError {
    #[error(transparent)]
    Rinex(#[from] RinexError),
    #[error(transparent)]
    Pvt(#[from] pvt_file::Error),
    #[error(
        "{file}:{line}: field `epoch`: epoch {epoch} GPST (week {week}, tow {tow} s) is before the \
         scenario start (week {start_week}, tow {start_tow} s): set start.gps_week = {week} and \
         start.gps_tow_s to the file's first epoch or earlier"
    )]
    BeforeStart {
        file: String,
        line: usize,
        epoch: String,
        week: u32,
        tow: String,
        start_week: u32,
        start_tow: String,
    },
    #[error("{file}: no observation epoch in the file")]
    Empty { file: String },
}

/// The solved file: one PVT and one observables message per epoch, in time order.
#[derive(Debug, Clone)]
pub struct RinexReplay {
    pub epochs: Vec<(GnssPvt, GnssObservables)>,
    /// How the measurements were formed and what the user must know (`navbox pvt`'s notes
    /// and warnings).
    pub notes: Vec<String>,
    pub warnings: Vec<String>,
}

/// Reads and solves `obs` with `nav`; scenario time 0 is GPS week `start_week`, time of week
/// `start_tow_s`.
pub fn read_rinex_replay(
    obs: &Path,
    nav: &Path,
    start_week: u32,
    start_tow_s: f64,
    few: &[FewSatellites],
) -> Result<RinexReplay, RinexReplayError> {
    let nav_data = read_nav(nav)?;
    let obs_data = read_obs(obs)?;
    rinex_replay(
        &obs_data,
        &nav_data,
        &nav.display().to_string(),
        start_week,
        start_tow_s,
        few,
    )
}

/// [`read_rinex_replay`] on parsed data.
pub fn rinex_replay(
    obs: &ObsData,
    nav: &NavData,
    nav_file: &str,
    start_week: u32,
    start_tow_s: f64,
    few: &[FewSatellites],
) -> Result<RinexReplay, RinexReplayError> {
    if obs.epochs.is_empty() {
        return Err(RinexReplayError::Empty {
            file: obs.file.clone(),
        });
    }
    let start = GpsTime::from_week_tow(start_week, start_tow_s);
    let mut t_ns = Vec::with_capacity(obs.epochs.len());
    for e in &obs.epochs {
        let t = (e.t.diff_s(start) * 1e9).round();
        if !(t.is_finite() && t >= 0.0) {
            let (week, tow) = e.t.week_tow();
            let (y, mo, d, h, mi, s) = e.t.to_gps_calendar();
            return Err(RinexReplayError::BeforeStart {
                file: obs.file.clone(),
                line: e.line,
                epoch: format!("{y:04}-{mo:02}-{d:02} {h:02}:{mi:02}:{s:06.3}"),
                week,
                tow: crate::replay::tow_to_ns_text(tow),
                start_week,
                start_tow: crate::replay::tow_to_ns_text(start_tow_s),
            });
        }
        t_ns.push(t as u64);
    }
    let opts = PvtOptions {
        observables: true,
        doppler_from_carrier: true,
        ..Default::default()
    };
    let mut run = pvt_file::solve_obs(obs, nav, nav_file, &opts)?;
    if !few.is_empty() {
        let limited = limit_satellites(obs, &run, &t_ns, few);
        run = pvt_file::solve_obs(&limited, nav, nav_file, &opts)?;
    }
    let mut isb = None;
    let epochs = run
        .solutions
        .iter()
        .zip(&run.observables)
        .zip(&t_ns)
        .map(|((sol, o), &t)| {
            let (week, tow) = crate::gps_time(start_week, start_tow_s, t);
            let pvt = pvt_from_solution(sol, t, week, tow);
            isb = inter_system_bias_m(sol).or(isb);
            let valid = pvt.flags & pvt_flags::VALID != 0;
            let msg = observables_message(o, sol, valid, isb, t, week, tow);
            (pvt, msg)
        })
        .collect();
    Ok(RinexReplay {
        epochs,
        notes: run.notes,
        warnings: run.warnings,
    })
}

/// The observation data with, in each window of `few`, only the `keep` satellites of
/// highest elevation at the epoch's fix in `run` (epochs without a fix: the same satellites
/// as the last epoch with one).
fn limit_satellites(obs: &ObsData, run: &PvtRun, t_ns: &[u64], few: &[FewSatellites]) -> ObsData {
    let mut out = obs.clone();
    let mut keep_sats = Vec::new();
    for (k, e) in out.epochs.iter_mut().enumerate() {
        let t_s = t_ns[k] as f64 * 1e-9;
        let Some(w) = few.iter().find(|w| t_s >= w.start_s && t_s < w.end_s) else {
            continue;
        };
        let sol = &run.solutions[k];
        if sol.has_fix() {
            let mut by_el: Vec<_> = sol.sats_used.iter().zip(&sol.elevations_deg).collect();
            by_el.sort_by(|a, b| b.1.total_cmp(a.1));
            keep_sats = by_el.iter().take(w.keep).map(|(s, _)| **s).collect();
        }
        e.sats.retain(|s| keep_sats.contains(&s.sat));
    }
    out
}

/// The PVT message of a solution: `VALID` (and a 3-D fix) with a position and a Doppler
/// velocity; RAIM bits from the solver.
pub fn pvt_from_solution(sol: &EpochSolution, t_valid_ns: u64, week: u32, tow_s: f64) -> GnssPvt {
    let mut pvt = GnssPvt::default();
    pvt.header.t_valid_ns = t_valid_ns;
    pvt.gps_week = week;
    pvt.gps_tow_s = tow_s;
    pvt.sats_tracked = (sol.sats_used.len() + sol.rejected.len()) as u16;
    if sol.has_fix() {
        pvt.pos_ecef_m = sol.pos_ecef_m.into();
        pvt.pos_cov_ecef_m2 = row_major(&sol.pos_cov_ecef_m2);
        pvt.clock_bias_s = sol.clock_bias_gps_m.or(sol.clock_bias_glo_m).unwrap_or(0.0) / C_MPS;
        pvt.sats_used = sol.sats_used.len() as u16;
        pvt.pdop = sol.dop.pdop as f32;
        pvt.hdop = sol.dop.hdop as f32;
        pvt.vdop = sol.dop.vdop as f32;
        if let (Some(v), Some(vc), Some(d)) = (
            sol.vel_ecef_mps,
            sol.vel_cov_ecef_m2ps2,
            sol.clock_drift_mps,
        ) {
            pvt.vel_ecef_mps = v.into();
            pvt.vel_cov_ecef_m2ps2 = row_major(&vc);
            pvt.clock_drift_s_per_s = d / C_MPS;
            pvt.clock_drift_var_s2_per_s2 =
                sol.clock_drift_var_m2ps2.unwrap_or(0.0) / (C_MPS * C_MPS);
            pvt.flags |= pvt_flags::VALID;
            pvt.fix_type = fix_type::FIX_3D;
        }
    }
    if sol.raim.alarm {
        pvt.flags |= pvt_flags::RAIM_ALARM;
    }
    if sol.raim.excluded.is_some() {
        pvt.flags |= pvt_flags::RAIM_EXCLUSION;
    }
    pvt
}

/// GLONASS minus GPS receiver clock of a fix with both systems, m.
pub fn inter_system_bias_m(sol: &EpochSolution) -> Option<f64> {
    Some(sol.clock_bias_glo_m? - sol.clock_bias_gps_m?)
}

/// The observables message of an epoch: the corrected measurements (the highest
/// [`MAX_OBS_SATS`] by elevation if there are more), flagged with their use in the fix.
/// `valid_fix`: the epoch's PVT is valid (then `sats_in_fix` is its satellite count).
/// One receiver clock for all: the GPS one. GLONASS pseudoranges have the inter-system
/// bias `isb_glo_minus_gps_m` (of the last fix with both systems) removed, and are left out
/// without one.
pub fn observables_message(
    obs: &[CorrectedObs],
    sol: &EpochSolution,
    valid_fix: bool,
    isb_glo_minus_gps_m: Option<f64>,
    t_valid_ns: u64,
    week: u32,
    tow_s: f64,
) -> GnssObservables {
    let mut m = GnssObservables::default();
    m.header.t_valid_ns = t_valid_ns;
    m.gps_week = week;
    m.gps_tow_s = tow_s;
    let isb = |o: &CorrectedObs| match o.sat.system {
        crate::gnss::GnssSystem::Gps => Some(0.0),
        crate::gnss::GnssSystem::Glonass => isb_glo_minus_gps_m,
    };
    let mut order: Vec<&CorrectedObs> = obs
        .iter()
        .filter(|o| !sol.rejected.iter().any(|(s, _)| *s == o.sat) && isb(o).is_some())
        .collect();
    order.sort_by(|a, b| b.elevation_rad.total_cmp(&a.elevation_rad));
    for (slot, o) in m.sats.iter_mut().zip(order.iter().take(MAX_OBS_SATS)) {
        let mut flags = 0;
        if o.range_rate_mps.is_some() {
            flags |= sat_obs_flags::HAS_RANGE_RATE;
        }
        if sol.has_fix() && sol.sats_used.contains(&o.sat) {
            flags |= sat_obs_flags::USED_IN_FIX;
        }
        if o.iono_free {
            flags |= sat_obs_flags::IONO_FREE;
        }
        *slot = SatObservation {
            sat_pos_ecef_m: o.sat_pos_ecef_m.into(),
            sat_vel_ecef_mps: o.sat_vel_ecef_mps.into(),
            pseudorange_m: o.pseudorange_m - isb(o).unwrap_or(0.0),
            pseudorange_sigma_m: o.pseudorange_sigma_m,
            range_rate_mps: o.range_rate_mps.unwrap_or(0.0),
            range_rate_sigma_mps: o.range_rate_sigma_mps,
            elevation_rad: o.elevation_rad,
            system: o.sat.system.wire(),
            prn: o.sat.prn,
            flags,
            reserved: [0; 5],
        };
    }
    m.n_sats = order.len().min(MAX_OBS_SATS) as u8;
    m.sats_in_fix = if valid_fix {
        sol.sats_used.len().min(255) as u8
    } else {
        0
    };
    m
}
