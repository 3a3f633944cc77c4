//! Plots of a run against its truth (a simulation's trajectory or the user's reference):
//! `plots/errors.svg` (position error, horizontal and vertical, and velocity error over
//! time, GNSS outages shaded) and `plots/innovations.svg` (GNSS minus INS at each GNSS epoch,
//! position and velocity, before the fix is fused: the innovations of the position loop
//! and of the EKF's velocity update, without the lever arm).
//!
//! SVG through `plotters` (its SVG backend, as `navbox js-sweep`'s curve): text is written
//! as SVG text, so no font file is needed and every plot has its captions and axis labels.

use crate::evaluate::EpochError;
use crate::scenario::Scenario;
use anyhow::Context;
use nalgebra::Vector3;
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
use navbox_protocol::{GnssPvt, NavSolution, pvt_flags};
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

/// Panels one above the other against scenario time, the spans `shaded` in grey.
pub(crate) fn draw(path: &Path, panels: &[Panel], outages: &[[f64; 2]]) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (1200, 400 * panels.len() as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((panels.len(), 1));
    for (area, p) in areas.iter().zip(panels) {
        let (mut t0, mut t1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (_, _, pts) in &p.series {
            for &(t, y) in pts {
                t0 = t0.min(t);
                t1 = t1.max(t);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
        if t0 >= t1 {
            t1 = t0 + 1.0;
        }
        if y0.is_nan() || y1.is_nan() || y0 >= y1 {
            y0 -= 1.0;
            y1 += 1.0;
        }
        let pad = 0.05 * (y1 - y0);
        let mut b = ChartBuilder::on(area);
        b.margin(10)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .caption(p.title, ("sans-serif", 22));
        let mut chart = b.build_cartesian_2d(t0..t1, (y0 - pad)..(y1 + pad))?;
        chart
            .configure_mesh()
            .x_desc("scenario time (s)")
            .y_desc(p.y_label)
            .draw()?;
        for o in outages {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(o[0], y0 - pad), (o[1], y1 + pad)],
                RGBColor(230, 230, 230).filled(),
            )))?;
        }
        for (name, color, pts) in &p.series {
            let s = chart.draw_series(LineSeries::new(pts.iter().copied(), color))?;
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
    root.present()?;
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
    // 10 Hz is plenty for a picture.
    let e10: Vec<&EpochError> = epochs
        .iter()
        .filter(|e| e.nav.header.t_valid_ns % 100_000_000 == 0)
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
    // (published before that fix arrived: the a-priori state).
    let mut pos_n = Vec::new();
    let mut pos_e = Vec::new();
    let mut vel_h = Vec::new();
    for p in pvts.iter().filter(|p| p.flags & pvt_flags::VALID != 0) {
        let t = p.header.t_valid_ns;
        let k = sols.partition_point(|s| s.header.t_valid_ns < t);
        let Some(s) = sols.get(k).filter(|s| s.header.t_valid_ns == t) else {
            continue;
        };
        let x = Vector3::from(s.pos_ecef_m);
        let geo = ecef_to_geodetic(&x);
        let c = c_ned_to_ecef(geo.lat_rad, geo.lon_rad).transpose();
        let q = crate::evaluate::q_of(&s.q_body_to_ecef);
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
