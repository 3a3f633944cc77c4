//! Plots of a run against its truth (a simulation's trajectory or the user's reference):
//! `plots/errors.svg` (position error, horizontal and vertical, and velocity error over
//! time, GNSS outages shaded) and `plots/innovations.svg` (GNSS minus INS at each GNSS epoch,
//! position and velocity, before the fix is fused: the innovations of the position loop
//! and of the EKF's velocity update, without the lever arm).
//!
//! SVG through `plotters` (its SVG backend, as `navbox js-sweep`'s curve): text is written
//! as SVG text, so no font file is needed and every plot has its captions and axis labels.

use crate::errors::EpochError;
use anyhow::Context;
use nalgebra::Vector3;
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
use navbox_protocol::{GnssPvt, NavSolution, pvt_flags};
use navbox_system::scenario::Scenario;
use plotters::prelude::*;
use std::path::Path;

/// A named, coloured series of (t, value).
pub(crate) type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

/// One panel: named series of (t, value) with a y label.
pub(crate) struct Panel<'a> {
    pub title: &'a str,
    pub y_label: &'a str,
    pub series: Vec<Series<'a>>,
}

/// The axis range of a panel: over its finite points, widened to a non-empty span; `None`
/// when it has no finite point. (An axis over an empty or infinite range sends plotters'
/// tick computation into a loop that never ends: every range drawn comes from here.)
fn panel_range(p: &Panel) -> Option<([f64; 2], [f64; 2])> {
    let (mut t0, mut t1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (_, _, pts) in &p.series {
        for &(t, y) in pts.iter().filter(|(t, y)| t.is_finite() && y.is_finite()) {
            t0 = t0.min(t);
            t1 = t1.max(t);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if !(t0.is_finite() && t1.is_finite() && y0.is_finite() && y1.is_finite()) {
        return None;
    }
    // A span of at least 1 (s, or the unit) around a single value; 5 % margins in y.
    let widen = |a: f64, b: f64| {
        if b - a > 0.0 {
            (a, b)
        } else {
            (a - 0.5, b + 0.5)
        }
    };
    let (t0, t1) = widen(t0, t1);
    let (y0, y1) = widen(y0, y1);
    let pad = 0.05 * (y1 - y0);
    let r = ([t0, t1], [y0 - pad, y1 + pad]);
    (r.0.iter().chain(&r.1).all(|v| v.is_finite()) && r.0[1] > r.0[0] && r.1[1] > r.1[0])
        .then_some(r)
}

/// Panels one above the other against scenario time, the spans `shaded` in grey, written
/// atomically to `path` (rendered in memory first: no half-written SVG under its name). A
/// panel without a finite point is drawn empty over [0, 1] and says so in its title.
pub(crate) fn draw(path: &Path, panels: &[Panel], outages: &[[f64; 2]]) -> anyhow::Result<()> {
    let ranges: Vec<Option<([f64; 2], [f64; 2])>> = panels.iter().map(panel_range).collect();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1200, 400 * panels.len() as u32))
            .into_drawing_area();
        draw_into(&root, panels, &ranges, outages)?;
        root.present()?;
    }
    navbox_common::fsutil::write_atomic(path, svg.as_bytes())?;
    Ok(())
}

fn draw_into<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    panels: &[Panel],
    ranges: &[Option<([f64; 2], [f64; 2])>],
    outages: &[[f64; 2]],
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let areas = root.split_evenly((panels.len(), 1));
    for ((area, p), range) in areas.iter().zip(panels).zip(ranges.iter().copied()) {
        let ([t0, t1], [ylo, yhi]) = range.unwrap_or(([0.0, 1.0], [0.0, 1.0]));
        let title = if range.is_some() {
            p.title.to_string()
        } else {
            format!("{} (no finite data)", p.title)
        };
        let mut b = ChartBuilder::on(area);
        b.margin(10)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .caption(title, ("sans-serif", 22));
        let mut chart = b.build_cartesian_2d(t0..t1, ylo..yhi)?;
        chart
            .configure_mesh()
            .x_desc("scenario time (s)")
            .y_desc(p.y_label)
            .draw()?;
        for o in outages.iter().filter(|o| o[1] > t0 && o[0] < t1) {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(o[0].max(t0), ylo), (o[1].min(t1), yhi)],
                RGBColor(230, 230, 230).filled(),
            )))?;
        }
        for (name, color, pts) in &p.series {
            let finite = pts
                .iter()
                .copied()
                .filter(|(t, y)| t.is_finite() && y.is_finite());
            let s = chart.draw_series(LineSeries::new(finite, color))?;
            let c = *color;
            s.label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 16))
            .draw()?;
    }
    Ok(())
}

/// Write `dir/errors.svg` and `dir/innovations.svg`. Returns the files written.
pub fn write_plots(
    dir: &Path,
    epochs: &[EpochError],
    sols: &[NavSolution],
    pvts: &[GnssPvt],
    sc: &Scenario,
) -> anyhow::Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // 10 Hz is plenty for a picture (the first epoch at or after each 100 ms, as nav.csv).
    let e10: Vec<&EpochError> = crate::errors::first_per_period(
        epochs.iter().map(|e| e.nav.header.t_valid_ns),
        crate::errors::OUTPUT_PERIOD_NS,
    )
    .map(|i| &epochs[i])
    .collect();
    let hor: Vec<(f64, f64)> = e10
        .iter()
        .map(|e| (e.t_s, e.pos_err_ned_m.x.hypot(e.pos_err_ned_m.y)))
        .collect();
    let ver: Vec<(f64, f64)> = e10.iter().map(|e| (e.t_s, -e.pos_err_ned_m.z)).collect();
    let vel: Vec<(f64, f64)> = e10
        .iter()
        .filter_map(|e| e.vel_err_ned_mps.map(|v| (e.t_s, v.norm())))
        .collect();
    let outages: Vec<[f64; 2]> = sc.gnss.outages_s.clone();
    let errors = dir.join("errors.svg");
    let mut panels = vec![Panel {
        title: "position error",
        y_label: "m",
        series: vec![("horizontal", RED, hor), ("up", BLUE, ver)],
    }];
    if !vel.is_empty() {
        panels.push(Panel {
            title: "velocity error",
            y_label: "m/s",
            series: vec![("|v error|", RED, vel)],
        });
    }
    draw(&errors, &panels, &outages).with_context(|| errors.display().to_string())?;

    // GNSS minus INS at the GNSS epochs, in local NED, from the solution valid at the epoch
    // (published before that fix arrived: the a-priori state), or the latest before it
    // within an IMU period and a half where no solution lies exactly on the epoch (a
    // replay's GNSS epochs need not fall on its IMU samples).
    let max_before_ns = (1.5e9 / sc.imu.rate_hz) as u64;
    let mut pos_n = Vec::new();
    let mut pos_e = Vec::new();
    let mut vel_h = Vec::new();
    for p in pvts.iter().filter(|p| p.flags & pvt_flags::VALID != 0) {
        let t = p.header.t_valid_ns;
        let k = sols.partition_point(|s| s.header.t_valid_ns <= t);
        let Some(s) = k
            .checked_sub(1)
            .and_then(|k| sols.get(k))
            .filter(|s| t - s.header.t_valid_ns <= max_before_ns)
        else {
            continue;
        };
        let x = Vector3::from(s.pos_ecef_m);
        let geo = ecef_to_geodetic(&x);
        let c = c_ned_to_ecef(geo.lat_rad, geo.lon_rad).transpose();
        let q = crate::errors::q_of(&s.q_body_to_ecef);
        let l = Vector3::from(sc.nav.integration.lever_arm_body_m);
        let dp = c * (Vector3::from(p.pos_ecef_m) - (x + q * l));
        let dv = c * (Vector3::from(p.vel_ecef_mps) - Vector3::from(s.vel_ecef_mps));
        let ts = t as f64 * 1e-9;
        pos_n.push((ts, dp.x));
        pos_e.push((ts, dp.y));
        vel_h.push((ts, dv.x.hypot(dv.y)));
    }
    let innovations = dir.join("innovations.svg");
    if !pos_n.is_empty() {
        draw(
            &innovations,
            &[
                Panel {
                    title: "GNSS - INS position (innovation)",
                    y_label: "m",
                    series: vec![("north", RED, pos_n), ("east", BLUE, pos_e)],
                },
                Panel {
                    title: "GNSS - INS velocity, horizontal (innovation)",
                    y_label: "m/s",
                    series: vec![("|dv| horizontal", RED, vel_h)],
                },
            ],
            &outages,
        )
        .with_context(|| innovations.display().to_string())?;
        Ok(vec![errors, innovations])
    } else {
        Ok(vec![errors])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Panels with no point, only non-finite points or a single point are drawn (a range
    /// taken from them once sent plotters' tick computation into an endless loop).
    #[test]
    fn degenerate_panels_are_drawn_and_the_file_is_whole() {
        let tmp = tempfile::Builder::new()
            .prefix("navbox-plots-")
            .tempdir()
            .unwrap();
        let dir = tmp.path().join("plots");
        let path = dir.join("p.svg");
        let panels = [
            Panel {
                title: "empty",
                y_label: "m",
                series: vec![("a", RED, vec![])],
            },
            Panel {
                title: "not finite",
                y_label: "m",
                series: vec![("b", RED, vec![(0.0, f64::NAN), (f64::INFINITY, 1.0)])],
            },
            Panel {
                title: "one point",
                y_label: "m",
                series: vec![("c", BLUE, vec![(3.0, 2.0), (4.0, f64::NEG_INFINITY)])],
            },
        ];
        draw(&path, &panels, &[[1.0, 2.0], [f64::NAN, 5.0]]).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.trim_end().ends_with("</svg>"), "{svg}");
        assert!(svg.contains("empty (no finite data)") && svg.contains("one point"));
        assert!(!navbox_common::fsutil::tmp_path(&path).exists());
    }
}
