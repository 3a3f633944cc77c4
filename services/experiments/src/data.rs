//! The data tools: `navbox pvt` (the receiver's PVT solver on RINEX files) and `navbox
//! import-imu` (a raw IMU log and its RTKLIB time tags to navbox's IMU CSV). Each calls the
//! service library that owns the format and prints what it did.

use anyhow::Context as _;
use navbox_system::say;
use std::path::{Path, PathBuf};

/// `navbox import-imu`: `log` and its RTKLIB `.tag` (default: the log's name + `.tag`) to
/// navbox's rate CSV `out` (see `imu_frontend::rtklib_tag`), with what was imported printed.
pub fn import_imu(
    log: &Path,
    tag: Option<PathBuf>,
    columns: imu_frontend::rtklib_tag::Columns,
    latency_s: f64,
    start_gps_week: u32,
    start_gps_tow_s: f64,
    out: &Path,
) -> anyhow::Result<()> {
    let tag = tag.unwrap_or_else(|| {
        let mut t = log.as_os_str().to_os_string();
        t.push(".tag");
        PathBuf::from(t)
    });
    let imp = imu_frontend::rtklib_tag::import(
        log,
        &tag,
        columns,
        latency_s,
        start_gps_week,
        start_gps_tow_s,
    )?;
    imu_frontend::rtklib_tag::write_csv(out, &imp)?;
    let (first, last) = (
        imp.samples.first().map_or(f64::NAN, |s| s.0),
        imp.samples.last().map_or(f64::NAN, |s| s.0),
    );
    say!(
        "navbox import-imu: {} samples, t_s {first:.3} .. {last:.3} ({} lines skipped, \
         {} ticks not increasing); receipt {:.1} / {:.1} / {:.1} ms after the tick \
         (min / median / max over {} tags), tick clock {:+.0} ppm against the host{}",
        imp.samples.len(),
        imp.bad_lines,
        imp.non_increasing_ticks,
        imp.receipt_delay_s[0] * 1e3,
        imp.receipt_delay_s[1] * 1e3,
        imp.receipt_delay_s[2] * 1e3,
        imp.tag_pairs,
        imp.tick_drift_ppm,
        if imp.crlf_restored {
            "; the tags count CRLF line ends the log has lost: accounted for"
        } else {
            ""
        }
    );
    say!("  written {}", out.display());
    Ok(())
}

/// `navbox pvt`: the receiver's PVT solver on a RINEX observation file and its navigation
/// files; writes `out/pvt.csv` and prints the fixes' figures (against the header's approximate
/// position when it has one).
pub fn pvt(
    obs: &Path,
    nav: &[PathBuf],
    out: &Path,
    opts: &gnss_receiver::gnss::PvtOptions,
) -> anyhow::Result<()> {
    use gnss_receiver::gnss;
    let mut nav_data = gnss::read_nav(&nav[0])?;
    for n in &nav[1..] {
        nav_data.merge(gnss::read_nav(n)?);
    }
    let obs_data = gnss::read_obs(obs)?;
    let names: Vec<String> = nav.iter().map(|p| p.display().to_string()).collect();
    let run = gnss::solve_obs(&obs_data, &nav_data, &names.join("+"), opts)?;
    for w in &run.warnings {
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "navbox pvt: warning: {w}");
    }
    let sols = run.solutions;
    std::fs::create_dir_all(out)
        .with_context(|| format!("--out {}: cannot create it as a directory", out.display()))?;
    let csv = out.join("pvt.csv");
    gnss::write_pvt_csv(&csv, &sols)?;
    let fixes: Vec<&gnss::EpochSolution> = sols.iter().filter(|s| s.has_fix()).collect();
    say!("navbox pvt: {} epochs, {} fixes", sols.len(), fixes.len());
    for n in &run.notes {
        say!("  {n}");
    }
    if !fixes.is_empty() {
        let n = fixes.len() as f64;
        let sats = fixes.iter().map(|s| s.sats_used.len() as f64).sum::<f64>() / n;
        let pdop = fixes.iter().map(|s| s.dop.pdop).sum::<f64>() / n;
        let alarms = sols.iter().filter(|s| s.raim.fault_detected).count();
        let excl = sols.iter().filter(|s| s.raim.excluded.is_some()).count();
        say!(
            "  satellites used (mean) {sats:.1}, PDOP (mean) {pdop:.2}, RAIM detections {alarms}, exclusions {excl}"
        );
        if let Some(truth) = obs_data.header.approx_pos_ecef_m {
            let errs: Vec<f64> = fixes
                .iter()
                .map(|s| (s.pos_ecef_m - truth).norm())
                .collect();
            let rms = (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
            let max = errs.iter().copied().fold(0.0, f64::max);
            say!("  against the header APPROX POSITION XYZ: 3D RMS {rms:.2} m, max {max:.2} m");
        }
    }
    for (reason, count) in gnss::pvt_file::rejection_counts(&sols) {
        say!("  satellites rejected: {reason}: {count}");
    }
    say!("  written {}", csv.display());
    Ok(())
}
