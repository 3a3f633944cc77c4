//! PVT over a RINEX observation file (`navbox pvt --obs FILE --nav FILE --out DIR`) and the
//! epoch-by-epoch CSV output.

use super::GnssSystem;
use super::rinex::RinexError;
use super::rinex_nav::{NavData, read_nav};
use super::rinex_obs::{ObsData, read_obs};
use super::spp::Rejection;
use super::spp::{
    EpochMeasurements, EpochSolution, FixStatus, SatMeasurement, SppOptions, solve_epoch,
};
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of the file-level PVT.
#[derive(Debug, Error)]
pub enum Error {
    #[error(transparent)]
    Rinex(#[from] RinexError),
    /// An observation epoch that no ephemeris of the navigation data covers.
    #[error(
        "{obs_file}:{line}: field `epoch`: epoch {epoch} (GPS week {week}, tow {tow_s:.1} s) is outside the validity of every ephemeris in {nav_file} ({coverage})"
    )]
    EpochOutsideEphemeris {
        obs_file: String,
        line: usize,
        epoch: String,
        week: u32,
        tow_s: f64,
        nav_file: String,
        coverage: String,
    },
    #[error("{file}: observation file has no `{code}` pseudorange for GPS")]
    NoPseudorange { file: String, code: String },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// The L1 C/A measurements of an observation file, epoch by epoch (C1/C1C pseudorange,
/// D1/D1C Doppler when present).
pub fn measurements_from_obs(obs: &ObsData) -> Vec<EpochMeasurements> {
    let h = &obs.header;
    let idx = |sys: GnssSystem| {
        (
            h.obs_index(sys, &["C1C", "C1"]),
            h.obs_index(sys, &["D1C", "D1"]),
        )
    };
    let (gps_pr, gps_d) = idx(GnssSystem::Gps);
    let (glo_pr, glo_d) = idx(GnssSystem::Glonass);
    obs.epochs
        .iter()
        .map(|e| EpochMeasurements {
            t_rx: e.t,
            sats: e
                .sats
                .iter()
                .filter_map(|s| {
                    let (pi, di) = match s.sat.system {
                        GnssSystem::Gps => (gps_pr, gps_d),
                        GnssSystem::Glonass => (glo_pr, glo_d),
                    };
                    Some(SatMeasurement {
                        sat: s.sat,
                        pseudorange_m: s.value(pi)?,
                        doppler_hz: s.value(di),
                    })
                })
                .collect(),
        })
        .collect()
}

/// Solves every epoch of parsed data; `nav_file` names the navigation source in errors.
/// Each epoch starts from the previous fix. An epoch whose satellites all lack a valid
/// ephemeris because the navigation data do not cover it is an error (wrong nav file);
/// single satellites without a usable ephemeris are listed in `rejected`.
pub fn solve_obs(
    obs: &ObsData,
    nav: &NavData,
    nav_file: &str,
    opts: &SppOptions,
) -> Result<Vec<EpochSolution>, Error> {
    let meas = measurements_from_obs(obs);
    if obs
        .header
        .obs_index(GnssSystem::Gps, &["C1C", "C1"])
        .is_none()
        && obs
            .header
            .obs_index(GnssSystem::Glonass, &["C1C", "C1"])
            .is_none()
    {
        return Err(Error::NoPseudorange {
            file: obs.file.clone(),
            code: "C1".into(),
        });
    }
    let mut out = Vec::with_capacity(meas.len());
    let mut prev = None;
    for (m, e) in meas.iter().zip(&obs.epochs) {
        let systems: Vec<GnssSystem> = [GnssSystem::Gps, GnssSystem::Glonass]
            .into_iter()
            .filter(|s| m.sats.iter().any(|x| x.sat.system == *s))
            .collect();
        if !systems.is_empty() && !systems.iter().any(|s| nav.covers(*s, m.t_rx)) {
            let (week, tow_s) = m.t_rx.week_tow();
            let (y, mo, d, h, mi, s) = m.t_rx.to_gps_calendar();
            let coverage = systems
                .iter()
                .map(|s| match nav.span(*s) {
                    Some((a, b)) => {
                        let (wa, ta) = a.week_tow();
                        let (wb, tb) = b.week_tow();
                        format!("{} reference epochs from week {wa} tow {ta:.0} s to week {wb} tow {tb:.0} s", s.letter())
                    }
                    None => format!("no {} records", s.letter()),
                })
                .collect::<Vec<_>>()
                .join("; ");
            return Err(Error::EpochOutsideEphemeris {
                obs_file: obs.file.clone(),
                line: e.line,
                epoch: format!("{y:04}-{mo:02}-{d:02} {h:02}:{mi:02}:{s:06.3} GPS"),
                week,
                tow_s,
                nav_file: nav_file.to_string(),
                coverage,
            });
        }
        let sol = solve_epoch(nav, m, opts, prev);
        if sol.has_fix() {
            prev = Some(sol.pos_ecef_m);
        }
        out.push(sol);
    }
    Ok(out)
}

/// Reads an observation and a navigation file and solves every epoch.
pub fn solve_file(obs: &Path, nav: &Path, opts: &SppOptions) -> Result<Vec<EpochSolution>, Error> {
    let nav_data = read_nav(nav)?;
    let obs_data = read_obs(obs)?;
    solve_obs(&obs_data, &nav_data, &nav.display().to_string(), opts)
}

/// CSV header of [`write_pvt_csv`].
pub const PVT_CSV_HEADER: &str = "t_gps_week,t_gps_tow_s,fix,x_ecef_m,y_ecef_m,z_ecef_m,\
clock_bias_gps_m,clock_bias_glo_m,vx_ecef_mps,vy_ecef_mps,vz_ecef_mps,clock_drift_mps,\
cov_xx_m2,cov_yy_m2,cov_zz_m2,cov_xy_m2,cov_xz_m2,cov_yz_m2,gdop,pdop,hdop,vdop,tdop,\
sats_used,sats_used_list,raim_available,raim_test_statistic,raim_threshold,raim_fault_detected,\
raim_alarm,raim_excluded";

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or(String::new(), |x| format!("{x:.prec$}"))
}

/// Writes the solutions as CSV to `path` (via `path.tmp` and a rename, so a reader never
/// sees a half-written file). Rows without a fix have empty position fields and the reason
/// in `fix`.
pub fn write_pvt_csv(path: &Path, sols: &[EpochSolution]) -> Result<(), Error> {
    let tmp = path.with_extension("csv.tmp");
    let werr = |source| Error::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(werr)?);
    writeln!(f, "{PVT_CSV_HEADER}").map_err(werr)?;
    for s in sols {
        let (week, tow) = s.t_rx.week_tow();
        let fix = match &s.status {
            FixStatus::Fix3d => "3d".to_string(),
            FixStatus::NoFix(r) => format!("none:{r:?}").replace(',', ";"),
        };
        let ok = s.has_fix();
        let p = |x: f64, prec: usize| {
            if ok {
                format!("{x:.prec$}")
            } else {
                String::new()
            }
        };
        let c = &s.pos_cov_ecef_m2;
        let v = s.vel_ecef_mps;
        let used: Vec<String> = s.sats_used.iter().map(|x| x.to_string()).collect();
        writeln!(
            f,
            "{week},{tow:.3},{fix},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{:.3},{},{},{}",
            p(s.pos_ecef_m.x, 4),
            p(s.pos_ecef_m.y, 4),
            p(s.pos_ecef_m.z, 4),
            opt(s.clock_bias_gps_m, 4),
            opt(s.clock_bias_glo_m, 4),
            opt(v.map(|v| v.x), 4),
            opt(v.map(|v| v.y), 4),
            opt(v.map(|v| v.z), 4),
            opt(s.clock_drift_mps, 4),
            p(c[(0, 0)], 5),
            p(c[(1, 1)], 5),
            p(c[(2, 2)], 5),
            p(c[(0, 1)], 5),
            p(c[(0, 2)], 5),
            p(c[(1, 2)], 5),
            p(s.dop.gdop, 3),
            p(s.dop.pdop, 3),
            p(s.dop.hdop, 3),
            p(s.dop.vdop, 3),
            p(s.dop.tdop, 3),
            s.sats_used.len(),
            used.join(" "),
            u8::from(s.raim.available),
            s.raim.test_statistic,
            s.raim.threshold,
            u8::from(s.raim.fault_detected),
            u8::from(s.raim.alarm),
            s.raim.excluded.map_or(String::new(), |x| x.to_string()),
        )
        .map_err(werr)?;
    }
    f.flush().map_err(werr)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(werr)?;
    Ok(())
}

/// Counts of rejection reasons over solutions (for summaries).
pub fn rejection_counts(sols: &[EpochSolution]) -> std::collections::BTreeMap<String, usize> {
    let mut m = std::collections::BTreeMap::new();
    for s in sols {
        for (_, r) in &s.rejected {
            let k = match r {
                Rejection::Ephemeris(e) => match e {
                    super::rinex_nav::EphemerisError::NotInFile { .. } => "no ephemeris",
                    super::rinex_nav::EphemerisError::Stale { .. } => "stale ephemeris",
                    super::rinex_nav::EphemerisError::Unhealthy { .. } => "unhealthy",
                },
                Rejection::SystemDisabled => "system disabled",
                Rejection::ImplausiblePseudorange => "implausible pseudorange",
                Rejection::BelowMask { .. } => "below mask",
                Rejection::RaimExcluded => "RAIM excluded",
            };
            *m.entry(k.to_string()).or_insert(0) += 1;
        }
    }
    m
}
