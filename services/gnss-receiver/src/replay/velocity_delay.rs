//! The time tags of a file's velocities, checked against its own positions.
//!
//! Receivers and post-processors often write a velocity that is not valid at the epoch's
//! time tag: a Kalman filter's velocity state lags the motion, a Doppler is averaged over
//! the interval before the epoch. RTKLIB's kinematic `.pos` of the walk_0827 recording is
//! an example: its velocities agree with the central differences of its own RTK positions
//! to 0.03 m/s per axis when read 0.14 s later, and to 0.10 m/s at their time tags. Fed as
//! they are, a filter that trusts them to their stated 0.05 m/s rejects every turn.
//!
//! [`estimate`] finds the delay that best aligns the velocities with the position
//! differences (least squares over the moving epochs, 0..[`MAX_DELAY_S`] in
//! [`DELAY_STEP_S`] steps) and says whether it is significant; [`retime`] moves each
//! velocity to its own time of validity by interpolating the file's velocities at
//! `t + delay`. A velocity that cannot be interpolated (the file's last epochs, or across
//! a gap) is dropped, so the replay differences positions there instead.
//!
//! The central difference `(x[k+1] - x[k-1]) / 2 dt` is the mean velocity over the two
//! intervals: unbiased in time, smoothed. The delay is therefore measured against a
//! time-correct signal whatever the file's velocity filter is.

use super::{GAP_FACTOR, GnssLog};
use nalgebra::Vector3;

/// The longest delay considered, s.
pub const MAX_DELAY_S: f64 = 0.5;
/// The search step, s.
pub const DELAY_STEP_S: f64 = 0.005;
/// Epochs slower than this (central difference) do not count: at a standstill every delay
/// fits.
pub const MIN_SPEED_MPS: f64 = 0.3;
/// Fewer moving epochs than this: no estimate.
pub const MIN_EPOCHS: usize = 20;
/// The delay is applied only if it takes the mean squared residual to at most this
/// fraction of its value at the time tags, and is at least [`MIN_APPLIED_DELAY_S`].
pub const SIGNIFICANT_RATIO: f64 = 0.5;
pub const MIN_APPLIED_DELAY_S: f64 = 0.02;

/// What [`estimate`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityDelay {
    /// The best delay, s (velocities are valid this long before their time tag).
    pub delay_s: f64,
    /// RMS per axis of velocity minus central difference at the time tags, m/s.
    pub rms_at_tags_mps: f64,
    /// ... and at the best delay, m/s.
    pub rms_at_delay_mps: f64,
    /// Moving epochs used.
    pub epochs: usize,
    /// Significant (see [`SIGNIFICANT_RATIO`]): the replay re-times the velocities.
    pub significant: bool,
}

/// A fix epoch: time, position, the file's velocity if any.
type Fix = (f64, Vector3<f64>, Option<Vector3<f64>>);

/// The log's fix epochs.
fn fixes(log: &GnssLog) -> Vec<Fix> {
    log.epochs
        .iter()
        .filter_map(|e| {
            e.fix
                .as_ref()
                .map(|f| (e.t_s, f.pos_ecef_m, f.vel_ecef_mps))
        })
        .collect()
}

fn max_dt(log: &GnssLog) -> f64 {
    if log.nominal_dt_s.is_finite() {
        GAP_FACTOR * log.nominal_dt_s
    } else {
        0.0
    }
}

/// The file's velocity at `t`, interpolated between the fixes around it (both with a
/// velocity, at most `max_dt` apart).
fn velocity_at(f: &[Fix], t: f64, max_dt: f64) -> Option<Vector3<f64>> {
    let j = f.partition_point(|x| x.0 <= t);
    let (a, b) = (f.get(j.checked_sub(1)?)?, f.get(j));
    if a.0 == t {
        return a.2;
    }
    let b = b?;
    if b.0 - a.0 > max_dt {
        return None;
    }
    let (va, vb) = (a.2?, b.2?);
    let w = (t - a.0) / (b.0 - a.0);
    Some(va + (vb - va) * w)
}

/// The delay of the file's velocities against its positions; `None` where the file has
/// no velocities or too few moving epochs to tell.
pub fn estimate(log: &GnssLog) -> Option<VelocityDelay> {
    let f = fixes(log);
    let max_dt = max_dt(log);
    if max_dt <= 0.0 {
        return None;
    }
    // Central differences at evenly spaced interior fixes, moving.
    let mut cd: Vec<(f64, Vector3<f64>)> = Vec::new();
    for k in 1..f.len().saturating_sub(1) {
        let (d1, d2) = (f[k].0 - f[k - 1].0, f[k + 1].0 - f[k].0);
        if d1 > max_dt || d2 > max_dt || (d1 - d2).abs() > 1e-3 * d1.max(d2) {
            continue;
        }
        let v = (f[k + 1].1 - f[k - 1].1) / (d1 + d2);
        if v.norm() >= MIN_SPEED_MPS {
            cd.push((f[k].0, v));
        }
    }
    // The same epochs at every delay: those the file's velocities cover up to the longest.
    let steps = (MAX_DELAY_S / DELAY_STEP_S).round() as usize;
    cd.retain(|(t, _)| {
        (0..=steps).all(|i| velocity_at(&f, t + i as f64 * DELAY_STEP_S, max_dt).is_some())
    });
    if cd.len() < MIN_EPOCHS {
        return None;
    }
    let mse = |tau: f64| -> f64 {
        cd.iter()
            .map(|(t, v)| (velocity_at(&f, t + tau, max_dt).expect("covered") - v).norm_squared())
            .sum::<f64>()
            / (3 * cd.len()) as f64
    };
    let at_tags = mse(0.0);
    let (best_i, best) = (0..=steps).map(|i| (i, mse(i as f64 * DELAY_STEP_S))).fold(
        (0, f64::INFINITY),
        |acc, x| if x.1 < acc.1 { x } else { acc },
    );
    let delay_s = best_i as f64 * DELAY_STEP_S;
    Some(VelocityDelay {
        delay_s,
        rms_at_tags_mps: at_tags.sqrt(),
        rms_at_delay_mps: best.sqrt(),
        epochs: cd.len(),
        significant: delay_s >= MIN_APPLIED_DELAY_S && best <= SIGNIFICANT_RATIO * at_tags,
    })
}

/// Moves every fix's velocity to its time of validity (`delay_s` before its time tag):
/// the file's velocity at `t + delay_s`. Returns how many were dropped (not
/// interpolable).
pub fn retime(log: &mut GnssLog, delay_s: f64) -> usize {
    let f = fixes(log);
    let max_dt = max_dt(log);
    let mut dropped = 0;
    for e in log.epochs.iter_mut() {
        let t = e.t_s;
        if let Some(fix) = e.fix.as_mut()
            && fix.vel_ecef_mps.is_some()
        {
            fix.vel_ecef_mps = velocity_at(&f, t + delay_s, max_dt);
            if fix.vel_ecef_mps.is_none() {
                fix.vel_cov_ecef_m2ps2 = None;
                dropped += 1;
            }
        }
    }
    dropped
}

/// [`estimate`], then [`retime`] if significant: what the replay and the reference do.
pub fn align(log: &mut GnssLog) -> Option<VelocityDelay> {
    let d = estimate(log)?;
    if d.significant {
        retime(log, d.delay_s);
    }
    Some(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{GnssEpoch, GnssFileFormat, GnssFix, RejectCounts};

    /// A 4 Hz track on a circle (radius 5 m, 1.5 m/s) whose velocities are written
    /// `lag_s` late.
    fn circle(lag_s: f64, n: usize) -> GnssLog {
        let (r, w) = (5.0, 0.3);
        let pos = |t: f64| Vector3::new(r * (w * t).cos(), r * (w * t).sin(), 0.0);
        let vel = |t: f64| Vector3::new(-r * w * (w * t).sin(), r * w * (w * t).cos(), 0.0);
        let epochs = (0..n)
            .map(|k| {
                let t = k as f64 * 0.25;
                GnssEpoch {
                    line: k as u64 + 1,
                    t_s: t,
                    gps_week: 0,
                    gps_tow_s: t,
                    fix: Some(GnssFix {
                        pos_ecef_m: pos(t) + Vector3::new(6.4e6, 0.0, 0.0),
                        pos_cov_ecef_m2: None,
                        vel_ecef_mps: Some(vel(t - lag_s)),
                        vel_cov_ecef_m2ps2: None,
                        vel_horizontal_ne_mps: None,
                        quality: None,
                        sats_used: None,
                        hdop: None,
                        pdop: None,
                    }),
                }
            })
            .collect();
        GnssLog {
            file: "circle".into(),
            format: GnssFileFormat::Csv,
            epochs,
            rejected: RejectCounts::default(),
            rejected_rows: Vec::new(),
            ignored_sentences: 0,
            nominal_dt_s: 0.25,
            gaps: 0,
        }
    }

    #[test]
    fn a_lag_is_found_to_the_step_and_removed() {
        for lag in [0.05, 0.14, 0.3] {
            let mut log = circle(lag, 200);
            let d = estimate(&log).expect("estimate");
            assert!((d.delay_s - lag).abs() <= DELAY_STEP_S, "{lag}: {d:?}");
            assert!(d.significant, "{d:?}");
            let dropped = retime(&mut log, d.delay_s);
            // Only the last epochs (t + delay past the end) lose their velocity.
            assert!(dropped <= (lag / 0.25).ceil() as usize + 1, "{dropped}");
            let again = estimate(&log).expect("estimate");
            assert!(again.delay_s <= DELAY_STEP_S, "{again:?}");
            assert!(!again.significant);
        }
    }

    #[test]
    fn time_correct_velocities_are_left_alone() {
        let mut log = circle(0.0, 200);
        let before = log.clone();
        let d = align(&mut log).expect("estimate");
        assert!(!d.significant, "{d:?}");
        assert_eq!(log, before);
    }

    #[test]
    fn a_standstill_or_a_short_file_gives_no_estimate() {
        assert!(estimate(&circle(0.1, 10)).is_none());
        let mut log = circle(0.1, 200);
        for e in &mut log.epochs {
            let f = e.fix.as_mut().unwrap();
            f.pos_ecef_m = Vector3::new(6.4e6, 0.0, 0.0);
            f.vel_ecef_mps = Some(Vector3::zeros());
        }
        assert!(estimate(&log).is_none());
    }
}
