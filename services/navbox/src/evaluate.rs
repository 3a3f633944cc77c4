//! After a run: errors against truth (computed here, outside the nav computer), `nav.csv`,
//! `summary.json` and the human-readable summary.

use crate::scenario::Scenario;
use crate::supervise::ChildOutcome;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use navbox_common::earth::{c_ned_to_ecef, ecef_to_geodetic};
use navbox_common::record::{read_recording, recording_path, stream_digest};
use navbox_common::service::{LatencySummary, ProcessReport, TopicCounters};
use navbox_common::units::RAD_TO_ARCMIN;
use navbox_protocol::{IMU, ImuSample, NAV_SOLUTION, NavSolution};
use navbox_trajectory::Trajectory;
use serde::Serialize;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

/// `{rms, p95, max, final}` of an error magnitude over time.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct ErrStats {
    pub rms: f64,
    pub p95: f64,
    pub max: f64,
    #[serde(rename = "final")]
    pub last: f64,
}

impl ErrStats {
    pub fn of(values: &[f64]) -> ErrStats {
        if values.is_empty() {
            return ErrStats::default();
        }
        let rms = (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt();
        let mut sorted = values.to_vec();
        sorted.sort_by(|a, b| a.total_cmp(b));
        // Nearest-rank 95th percentile.
        let idx = ((0.95 * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
        ErrStats {
            rms,
            p95: sorted[idx],
            max: sorted[sorted.len() - 1],
            last: values[values.len() - 1],
        }
    }
}

/// One evaluated solution epoch.
pub struct EpochError {
    pub t_s: f64,
    pub nav: NavSolution,
    pub pos_err_ned_m: Vector3<f64>,
    pub vel_err_ned_mps: Vector3<f64>,
    /// Small rotation (nav attitude relative to truth) about local north, east, down, rad.
    pub att_err_ned_rad: Vector3<f64>,
    /// Component of that rotation about the true body X axis (the pivot axis of both
    /// triads), rad: the part eq. (2) leaves unobservable (see README, Table 2).
    pub att_err_about_body_x_rad: f64,
    pub true_pos_ecef_m: Vector3<f64>,
    pub true_vel_ecef_mps: Vector3<f64>,
    pub true_q: UnitQuaternion<f64>,
}

pub fn q_of(q: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// Errors of every nav solution against the trajectory's truth.
pub fn evaluate(traj: &dyn Trajectory, sols: &[NavSolution]) -> Vec<EpochError> {
    sols.iter()
        .map(|s| {
            let t_s = s.header.t_valid_ns as f64 * 1e-9;
            let tr = traj.truth(t_s);
            let geo = ecef_to_geodetic(&tr.pos_ecef_m);
            let c_e_n = c_ned_to_ecef(geo.lat_rad, geo.lon_rad).transpose();
            let dq = q_of(&s.q_body_to_ecef) * tr.q_body_to_ecef.inverse();
            let x_ecef = tr.q_body_to_ecef * Vector3::x();
            EpochError {
                att_err_about_body_x_rad: x_ecef.dot(&dq.scaled_axis()),
                t_s,
                nav: *s,
                pos_err_ned_m: c_e_n * (Vector3::from(s.pos_ecef_m) - tr.pos_ecef_m),
                vel_err_ned_mps: c_e_n * (Vector3::from(s.vel_ecef_mps) - tr.vel_ecef_mps),
                att_err_ned_rad: c_e_n * dq.scaled_axis(),
                true_pos_ecef_m: tr.pos_ecef_m,
                true_vel_ecef_mps: tr.vel_ecef_mps,
                true_q: tr.q_body_to_ecef,
            }
        })
        .collect()
}

/// Error statistics over a set of epochs: `pos_m`, `vel_mps`, `att_arcmin` (the whole
/// attitude error), and its split into `att_pivot_axis_arcmin` (the direction error of the
/// body X axis: tilt and heading of the pivot axis) and `att_about_pivot_arcmin` (rotation
/// about it, which eq. (2)'s pivot-axis misalignments make unobservable).
pub fn error_block(e: &[&EpochError]) -> Value {
    let pos: Vec<f64> = e.iter().map(|x| x.pos_err_ned_m.norm()).collect();
    let vel: Vec<f64> = e.iter().map(|x| x.vel_err_ned_mps.norm()).collect();
    let att: Vec<f64> = e
        .iter()
        .map(|x| x.att_err_ned_rad.norm() * RAD_TO_ARCMIN)
        .collect();
    let about: Vec<f64> = e
        .iter()
        .map(|x| x.att_err_about_body_x_rad.abs() * RAD_TO_ARCMIN)
        .collect();
    let pivot: Vec<f64> = att
        .iter()
        .zip(&about)
        .map(|(a, b)| (a * a - b * b).max(0.0).sqrt())
        .collect();
    json!({
        "pos_m": ErrStats::of(&pos),
        "vel_mps": ErrStats::of(&vel),
        "att_arcmin": ErrStats::of(&att),
        "att_pivot_axis_arcmin": ErrStats::of(&pivot),
        "att_about_pivot_arcmin": ErrStats::of(&about),
    })
}

/// Roll, pitch, yaw (rad) of a body->ECEF attitude relative to local NED.
fn rpy(q: &UnitQuaternion<f64>, pos: &Vector3<f64>) -> (f64, f64, f64) {
    let geo = ecef_to_geodetic(pos);
    let c_n_b =
        c_ned_to_ecef(geo.lat_rad, geo.lon_rad).transpose() * q.to_rotation_matrix().matrix();
    let pitch = (-c_n_b[(2, 0)]).clamp(-1.0, 1.0).asin();
    let roll = c_n_b[(2, 1)].atan2(c_n_b[(2, 2)]);
    let yaw = c_n_b[(1, 0)].atan2(c_n_b[(0, 0)]);
    (roll, pitch, yaw)
}

/// Write `nav.csv`: the solution at 10 Hz with truth and errors. Written to a temp file and
/// renamed.
pub fn write_nav_csv(path: &Path, epochs: &[EpochError]) -> std::io::Result<()> {
    let tmp = path.with_extension("csv.tmp");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
    writeln!(
        w,
        "t_s,pos_ecef_x_m,pos_ecef_y_m,pos_ecef_z_m,vel_ecef_x_mps,vel_ecef_y_mps,vel_ecef_z_mps,roll_deg,pitch_deg,yaw_deg,\
true_pos_ecef_x_m,true_pos_ecef_y_m,true_pos_ecef_z_m,true_vel_ecef_x_mps,true_vel_ecef_y_mps,true_vel_ecef_z_mps,true_roll_deg,true_pitch_deg,true_yaw_deg,\
err_pos_n_m,err_pos_e_m,err_pos_d_m,err_vel_n_mps,err_vel_e_mps,err_vel_d_mps,err_att_n_arcmin,err_att_e_arcmin,err_att_d_arcmin,\
err_pos_m,err_vel_mps,err_att_arcmin,mode"
    )?;
    for e in epochs
        .iter()
        .filter(|e| e.nav.header.t_valid_ns % 100_000_000 == 0)
    {
        let p = Vector3::from(e.nav.pos_ecef_m);
        let v = Vector3::from(e.nav.vel_ecef_mps);
        let (r, pi, y) = rpy(&q_of(&e.nav.q_body_to_ecef), &p);
        let (tr, tp, ty) = rpy(&e.true_q, &e.true_pos_ecef_m);
        let a = e.att_err_ned_rad * RAD_TO_ARCMIN;
        writeln!(
            w,
            "{:.3},{:.4},{:.4},{:.4},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.4},{:.4},{:.4},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.7},{:.7},{:.7},{:.5},{:.5},{:.5},{:.6},{:.7},{:.5},{}",
            e.t_s,
            p.x,
            p.y,
            p.z,
            v.x,
            v.y,
            v.z,
            r.to_degrees(),
            pi.to_degrees(),
            y.to_degrees(),
            e.true_pos_ecef_m.x,
            e.true_pos_ecef_m.y,
            e.true_pos_ecef_m.z,
            e.true_vel_ecef_mps.x,
            e.true_vel_ecef_mps.y,
            e.true_vel_ecef_mps.z,
            tr.to_degrees(),
            tp.to_degrees(),
            ty.to_degrees(),
            e.pos_err_ned_m.x,
            e.pos_err_ned_m.y,
            e.pos_err_ned_m.z,
            e.vel_err_ned_mps.x,
            e.vel_err_ned_mps.y,
            e.vel_err_ned_mps.z,
            a.x,
            a.y,
            a.z,
            e.pos_err_ned_m.norm(),
            e.vel_err_ned_mps.norm(),
            a.norm(),
            e.nav.mode
        )?;
    }
    w.flush()?;
    drop(w);
    std::fs::rename(tmp, path)
}

/// Per-second IMU publish counts in real time: (mean rate, min and max count over whole
/// seconds of monotonic time).
pub fn imu_throughput(imu: &[ImuSample]) -> (f64, u64, u64) {
    if imu.len() < 2 {
        return (0.0, 0, 0);
    }
    let t0 = imu[0].header.t_pub_mono_ns;
    let t1 = imu[imu.len() - 1].header.t_pub_mono_ns;
    let rate = (imu.len() - 1) as f64 / ((t1 - t0) as f64 * 1e-9);
    let whole = (t1 - t0) / 1_000_000_000;
    let mut counts = vec![0u64; whole as usize];
    for s in imu {
        let sec = (s.header.t_pub_mono_ns - t0) / 1_000_000_000;
        if sec < whole {
            counts[sec as usize] += 1;
        }
    }
    (
        rate,
        counts.iter().copied().min().unwrap_or(0),
        counts.iter().copied().max().unwrap_or(0),
    )
}

/// True sensor biases at the start and the end of a run: ((gyro, accel) initial, (gyro, accel) final).
pub type TrueBiases = (([f64; 3], [f64; 3]), ([f64; 3], [f64; 3]));

fn norm3(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The navigation figures of a run (errors against truth), as in `summary.json`.
///
/// Free-inertial runs: `errors.free_inertial` over the whole run. EKF runs:
/// - `errors.all`: the whole run;
/// - `convergence_s`: the end of the last 1-s window before the first outage (or the end)
///   whose mean velocity error exceeds 1.5 times the velocity-error RMS of the last 50 s
///   before it (`convergence_threshold_mps`): where the error reaches its steady level;
/// - `errors.integrated`: from `convergence_s` to the first outage (or the end);
/// - `errors.outage`: during the first outage (`final` = at its end);
/// - `sensor_errors.{gyro_bias_radps,accel_bias_mps2}.{initial,final}`: magnitude of the
///   bias estimation error at t = 0 (estimate 0) and at the end of the integrated phase.
pub fn nav_figures(
    traj: &dyn Trajectory,
    sols: &[NavSolution],
    sc: &Scenario,
    truth: Option<TrueBiases>,
) -> Value {
    let epochs = evaluate(traj, sols);
    let all: Vec<&EpochError> = epochs.iter().collect();
    if sc.nav.filter == nav_computer::engine::FilterKind::FreeInertial {
        return json!({ "errors": { "free_inertial": error_block(&all) } });
    }
    // The first outage: the configured one, or else the first span in which the nav
    // computer itself reported `GNSS_OUTAGE` (loss of lock under jamming, no fix), from the
    // last valid fix before it (`outage_after_s` earlier than the mode switch) to its end.
    let outage = sc
        .gnss
        .outages_s
        .first()
        .copied()
        .or_else(|| reported_outage(&epochs, sc.nav.integration.outage_after_s));
    let t_int_end = outage
        .map(|o| o[0])
        .unwrap_or(sc.duration_s)
        .min(sc.duration_s);
    let integ: Vec<&EpochError> = epochs
        .iter()
        .filter(|e| e.t_s <= t_int_end && e.nav.mode == navbox_protocol::nav_mode::INTEGRATED)
        .collect();
    let mut out = json!({ "errors": { "all": error_block(&all) } });
    if integ.is_empty() {
        return out;
    }
    let ref_win: Vec<f64> = integ
        .iter()
        .filter(|e| e.t_s >= t_int_end - 50.0)
        .map(|e| e.vel_err_ned_mps.norm())
        .collect();
    let ref_rms = (ref_win.iter().map(|v| v * v).sum::<f64>() / ref_win.len().max(1) as f64).sqrt();
    let thr = 1.5 * ref_rms;
    let t0 = integ[0].t_s;
    let mut convergence = t0;
    let mut w_start = t0;
    while w_start < t_int_end {
        let w: Vec<f64> = integ
            .iter()
            .filter(|e| e.t_s >= w_start && e.t_s < w_start + 1.0)
            .map(|e| e.vel_err_ned_mps.norm())
            .collect();
        if !w.is_empty() && w.iter().sum::<f64>() / w.len() as f64 > thr {
            convergence = (w_start + 1.0).min(t_int_end);
        }
        w_start += 1.0;
    }
    let steady: Vec<&EpochError> = integ
        .iter()
        .copied()
        .filter(|e| e.t_s >= convergence)
        .collect();
    out["errors"]["integrated"] = error_block(&steady);
    out["convergence_s"] = json!(convergence);
    out["convergence_threshold_mps"] = json!(thr);
    if let Some(o) = outage {
        let during: Vec<&EpochError> = epochs
            .iter()
            .filter(|e| e.t_s >= o[0] && e.t_s <= o[1].min(sc.duration_s))
            .collect();
        if !during.is_empty() {
            out["errors"]["outage"] = error_block(&during);
        }
    }
    if let Some(((g0, a0), (g1, a1))) = truth {
        let last = integ[integ.len() - 1].nav;
        out["sensor_errors"] = json!({
            "gyro_bias_radps": { "initial": norm3(g0), "final": norm3(sub3(g1, last.gyro_bias_body_radps)) },
            "accel_bias_mps2": { "initial": norm3(a0), "final": norm3(sub3(a1, last.accel_bias_body_mps2)) },
        });
    }
    out
}

/// `[start_s, end_s]` of the first span of solutions in `GNSS_OUTAGE` mode; the start is
/// moved back by `outage_after_s`, the time the nav computer waits before declaring it.
fn reported_outage(epochs: &[EpochError], outage_after_s: f64) -> Option<[f64; 2]> {
    use navbox_protocol::nav_mode::GNSS_OUTAGE;
    let first = epochs.iter().position(|e| e.nav.mode == GNSS_OUTAGE)?;
    let end = epochs[first..]
        .iter()
        .take_while(|e| e.nav.mode == GNSS_OUTAGE)
        .last()?
        .t_s;
    Some([(epochs[first].t_s - outage_after_s).max(0.0), end])
}

fn merge_json(into: &mut Value, from: Value) {
    if let (Value::Object(a), Value::Object(b)) = (into, from) {
        for (k, v) in b {
            match a.get_mut(&k) {
                Some(existing) if existing.is_object() && v.is_object() => merge_json(existing, v),
                _ => {
                    a.insert(k, v);
                }
            }
        }
    }
}

/// Receiver figures from the PVT recording against the antenna truth: `gnss.{fix_rate,
/// sats_mean, pdop_mean, pos_err_m, vel_err_mps}` (error blocks `{rms, p95, max, final}` over
/// the fixes) and `gnss.raim.{alarms, exclusions}`.
pub fn gnss_figures(
    traj: &dyn Trajectory,
    gnss: &gnss_receiver::GnssConfig,
    pvts: &[navbox_protocol::GnssPvt],
) -> Value {
    use navbox_protocol::{fix_type, pvt_flags};
    let fixes: Vec<&navbox_protocol::GnssPvt> = pvts
        .iter()
        .filter(|p| p.fix_type == fix_type::FIX_3D && p.flags & pvt_flags::VALID != 0)
        .collect();
    let n = fixes.len().max(1) as f64;
    let mut pos = Vec::with_capacity(fixes.len());
    let mut vel = Vec::with_capacity(fixes.len());
    // NEES of the reported covariances against truth (3 degrees of freedom each).
    let (mut nees_pos, mut nees_vel) = (0.0, 0.0);
    let nees = |e: Vector3<f64>, cov: &[f64; 9]| {
        nalgebra::Matrix3::from_row_slice(cov)
            .try_inverse()
            .map_or(f64::NAN, |inv| e.dot(&(inv * e)))
    };
    for p in &fixes {
        let t = gnss.antenna_truth(&traj.truth(p.header.t_valid_ns as f64 * 1e-9));
        let (ep, ev) = (
            Vector3::from(p.pos_ecef_m) - t.pos_ecef_m,
            Vector3::from(p.vel_ecef_mps) - t.vel_ecef_mps,
        );
        nees_pos += nees(ep, &p.pos_cov_ecef_m2);
        nees_vel += nees(ev, &p.vel_cov_ecef_m2ps2);
        pos.push(ep.norm());
        vel.push(ev.norm());
    }
    json!({
        "fix_rate": fixes.len() as f64 / pvts.len().max(1) as f64,
        "sats_mean": fixes.iter().map(|p| p.sats_used as f64).sum::<f64>() / n,
        "pdop_mean": fixes.iter().map(|p| p.pdop as f64).sum::<f64>() / n,
        "pos_err_m": ErrStats::of(&pos),
        "vel_err_mps": ErrStats::of(&vel),
        "pos_nees_mean": nees_pos / n,
        "vel_nees_mean": nees_vel / n,
        "raim": {
            "alarms": pvts.iter().filter(|p| p.flags & pvt_flags::RAIM_ALARM != 0).count(),
            "exclusions": pvts.iter().filter(|p| p.flags & pvt_flags::RAIM_EXCLUSION != 0).count(),
        },
    })
}

/// Everything `summary.json` is made from.
pub struct RunFacts<'a> {
    pub scenario: &'a Scenario,
    pub wall_s: f64,
    pub outcomes: &'a [ChildOutcome],
    pub reports: &'a BTreeMap<String, ProcessReport>,
    pub ipc_leftovers: usize,
}

/// Evaluate a finished run in `out_dir` and write `nav.csv` and `summary.json`.
pub fn summarise(out_dir: &Path, traj: &dyn Trajectory, f: &RunFacts) -> anyhow::Result<Value> {
    let rec = out_dir.join("rec");
    let sols: Vec<NavSolution> = read_recording(&recording_path(&rec, NAV_SOLUTION.key))?;
    let imu: Vec<ImuSample> = read_recording(&recording_path(&rec, IMU.key))?;
    let pvts: Vec<navbox_protocol::GnssPvt> =
        read_recording(&recording_path(&rec, navbox_protocol::GNSS_PVT.key))?;
    let epochs = evaluate(traj, &sols);
    write_nav_csv(&out_dir.join("nav.csv"), &epochs)?;

    let rep = |p: &str| f.reports.get(p).cloned().unwrap_or_default();
    let (imu_r, gnss_r, nav_r) = (
        rep("imu-frontend"),
        rep("gnss-receiver"),
        rep("nav-computer"),
    );
    let t = |r: &ProcessReport, k: &str| r.topics.get(k).copied().unwrap_or_default();
    let merge = |publ: TopicCounters, recv: TopicCounters| TopicCounters {
        published: publ.published,
        received: recv.received,
        seq_gaps: recv.seq_gaps,
        rejected: recv.rejected,
    };
    let health_published: u64 = ["health_imu", "health_gnss", "health_nav"]
        .iter()
        .filter_map(|k| std::fs::metadata(recording_path(&rec, k)).ok().map(|_| *k))
        .map(|k| {
            read_recording::<navbox_protocol::Health>(&recording_path(&rec, k))
                .map(|v| v.len() as u64)
                .unwrap_or(0)
        })
        .sum();
    let messages = json!({
        "imu": merge(t(&imu_r, "imu"), t(&nav_r, "imu")),
        "gnss_pvt": merge(t(&gnss_r, "gnss_pvt"), t(&nav_r, "gnss_pvt")),
        "aiding": merge(t(&nav_r, "aiding"), t(&gnss_r, "aiding")),
        "nav_solution": t(&nav_r, "nav_solution"),
        "progress_nav": merge(t(&nav_r, "progress_nav"), t(&gnss_r, "progress_nav")),
        "progress_gnss": merge(t(&gnss_r, "progress_gnss"), t(&nav_r, "progress_gnss")),
        "health": TopicCounters { published: health_published, ..Default::default() },
    });
    let lat = |r: &ProcessReport, k: &str| {
        r.latency_us
            .get(k)
            .copied()
            .unwrap_or_else(LatencySummary::default)
    };
    let mut processes = serde_json::Map::new();
    for o in f.outcomes {
        processes.insert(o.name.clone(), json!({ "exit_code": o.exit_code, "signal": o.signal, "max_rss_kb": o.max_rss_kb, "cpu_s": o.cpu_s }));
    }
    let (imu_rate, imu_min, imu_max) = imu_throughput(&imu);
    let truth0 = traj.truth(0.0);
    let sim_s = sols
        .last()
        .map(|s| s.header.t_valid_ns as f64 * 1e-9)
        .unwrap_or(0.0);
    let mut rejected = serde_json::Map::new();
    for (k, v) in nav_r.extra.iter().chain(imu_r.extra.iter()) {
        if k.starts_with("rejected_") || k.starts_with("replay_") {
            rejected.insert(k.clone(), json!(v));
        }
    }
    let summary = json!({
        "scenario": f.scenario.name,
        "description": f.scenario.description,
        "seed": f.scenario.seed,
        "mode": f.scenario.mode.as_str(),
        "duration_s": f.scenario.duration_s,
        "wall_s": f.wall_s,
        "realtime_factor": if f.wall_s > 0.0 { sim_s / f.wall_s } else { 0.0 },
        "imu_grade": serde_json::to_value(f.scenario.imu.grade)?,
        "messages": messages,
        "latency_us": {
            "imu_to_nav": lat(&nav_r, "imu_to_nav"),
            "imu_to_aiding": lat(&nav_r, "imu_to_aiding"),
            "aiding_to_receiver": lat(&gnss_r, "aiding_to_receiver"),
            "imu_valid_to_receiver": lat(&gnss_r, "imu_valid_to_receiver"),
        },
        "deadline_misses": {
            "imu-frontend": imu_r.deadline_misses,
            "gnss-receiver": gnss_r.deadline_misses,
            "nav-computer": nav_r.deadline_misses,
        },
        "processes": processes,
        "throughput": { "imu_rate_hz": imu_rate, "imu_per_s_min": imu_min, "imu_per_s_max": imu_max },
        "rejected": rejected,
        "digest": stream_digest(&sols),
        "gnss": gnss_figures(traj, &f.scenario.gnss, &pvts),
        "truth": { "pos_ecef_m_start": [truth0.pos_ecef_m.x, truth0.pos_ecef_m.y, truth0.pos_ecef_m.z] },
        "ipc": { "leftover_files": f.ipc_leftovers },
    });
    let mut summary = summary;
    let truth = match (
        imu_frontend::source::true_biases(&imu_r.extra, "initial"),
        imu_frontend::source::true_biases(&imu_r.extra, "final"),
    ) {
        (Some(a), Some(b)) => Some((a, b)),
        _ => None,
    };
    merge_json(&mut summary, nav_figures(traj, &sols, f.scenario, truth));
    let mut nav_extra = serde_json::Map::new();
    for (k, v) in &nav_r.extra {
        nav_extra.insert(k.clone(), json!(v));
    }
    summary["nav"] = Value::Object(nav_extra);
    let path = out_dir.join("summary.json");
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(&summary)?)?;
    std::fs::rename(&tmp, &path)?;
    Ok(summary)
}

/// The human-readable summary printed at the end of `navbox run`.
pub fn print_summary(s: &Value, out_dir: &Path) {
    let g = |p: &str| s.pointer(p).cloned().unwrap_or(Value::Null);
    let num = |p: &str| g(p).as_f64().unwrap_or(f64::NAN);
    println!();
    println!(
        "navbox run: {} ({}), seed {}, {} mode",
        g("/scenario").as_str().unwrap_or("?"),
        g("/imu_grade"),
        g("/seed"),
        g("/mode").as_str().unwrap_or("?")
    );
    println!(
        "  {:.1} s simulated in {:.2} s wall ({:.1}x real time)",
        num("/duration_s"),
        num("/wall_s"),
        num("/realtime_factor")
    );
    println!("  messages        published  received  seq_gaps  rejected");
    for k in ["imu", "gnss_pvt", "aiding", "nav_solution"] {
        println!(
            "    {:<12} {:>10} {:>9} {:>9} {:>9}",
            k,
            g(&format!("/messages/{k}/published")).to_string(),
            g(&format!("/messages/{k}/received")).to_string(),
            g(&format!("/messages/{k}/seq_gaps")).to_string(),
            g(&format!("/messages/{k}/rejected")).to_string()
        );
    }
    println!("  latency (us)                p50      p99    p99.9      max");
    for k in [
        "imu_to_nav",
        "imu_to_aiding",
        "aiding_to_receiver",
        "imu_valid_to_receiver",
    ] {
        if s.pointer(&format!("/latency_us/{k}/count"))
            .and_then(Value::as_u64)
            .is_none_or(|n| n == 0)
        {
            continue;
        }
        println!(
            "    {:<22} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
            k,
            num(&format!("/latency_us/{k}/p50")),
            num(&format!("/latency_us/{k}/p99")),
            num(&format!("/latency_us/{k}/p999")),
            num(&format!("/latency_us/{k}/max"))
        );
    }
    if g("/mode").as_str() == Some("realtime") {
        println!(
            "  IMU throughput {:.2} Hz (per second: {}..{}), deadline misses: imu {} gnss {} nav {}",
            num("/throughput/imu_rate_hz"),
            g("/throughput/imu_per_s_min"),
            g("/throughput/imu_per_s_max"),
            g("/deadline_misses/imu-frontend"),
            g("/deadline_misses/gnss-receiver"),
            g("/deadline_misses/nav-computer")
        );
    }
    if let Some(Value::Object(blocks)) = s.pointer("/errors") {
        for (name, _) in blocks {
            println!("  errors.{name:<14}  rms        p95        max      final");
            for (k, label, unit) in [
                ("pos_m", "pos_m", "m"),
                ("vel_mps", "vel_mps", "m/s"),
                ("att_arcmin", "att_arcmin", "arcmin"),
                (
                    "att_pivot_axis_arcmin",
                    " pivot axis",
                    "arcmin (tilt+heading of body X)",
                ),
                (
                    "att_about_pivot_arcmin",
                    " about it",
                    "arcmin (unobservable, eq. 2)",
                ),
            ] {
                if s.pointer(&format!("/errors/{name}/{k}")).is_none() {
                    continue;
                }
                println!(
                    "    {:<12} {:>10.4} {:>10.4} {:>10.4} {:>10.4}  {unit}",
                    label,
                    num(&format!("/errors/{name}/{k}/rms")),
                    num(&format!("/errors/{name}/{k}/p95")),
                    num(&format!("/errors/{name}/{k}/max")),
                    num(&format!("/errors/{name}/{k}/final"))
                );
            }
        }
    }
    if let Some(g) = s.pointer("/gnss").filter(|g| g.get("fix_rate").is_some()) {
        let f = |p: &str| g.pointer(p).and_then(Value::as_f64).unwrap_or(f64::NAN);
        println!(
            "  gnss: fix rate {:.3}, {:.1} sats, PDOP {:.2}; PVT error p95 {:.3} m, {:.4} m/s; \
             NEES {:.2} / {:.2}; RAIM alarms {}, exclusions {}",
            f("/fix_rate"),
            f("/sats_mean"),
            f("/pdop_mean"),
            f("/pos_err_m/p95"),
            f("/vel_err_mps/p95"),
            f("/pos_nees_mean"),
            f("/vel_nees_mean"),
            f("/raim/alarms"),
            f("/raim/exclusions")
        );
    }
    if let Some(c) = s.pointer("/convergence_s").and_then(Value::as_f64) {
        println!("  convergence {c:.0} s");
    }
    if let Some(g) = s.pointer("/sensor_errors/gyro_bias_radps") {
        println!(
            "  gyro-bias estimation error {:.3e} -> {:.3e} rad/s, accel-bias {:.3e} -> {:.3e} m/s^2",
            g["initial"].as_f64().unwrap_or(f64::NAN),
            g["final"].as_f64().unwrap_or(f64::NAN),
            num("/sensor_errors/accel_bias_mps2/initial"),
            num("/sensor_errors/accel_bias_mps2/final")
        );
    }
    println!("  digest {}", g("/digest").as_str().unwrap_or("?"));
    println!("  outputs in {}", out_dir.display());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_stats_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(|x| x as f64).collect();
        let s = ErrStats::of(&v);
        assert_eq!(s.p95, 95.0);
        assert_eq!(s.max, 100.0);
        assert_eq!(s.last, 100.0);
        assert!((s.rms - (v.iter().map(|x| x * x).sum::<f64>() / 100.0).sqrt()).abs() < 1e-12);
        assert_eq!(ErrStats::of(&[]), ErrStats::default());
    }

    #[test]
    fn throughput_counts_whole_seconds() {
        let imu: Vec<ImuSample> = (0..2500u64)
            .map(|k| {
                let mut s = ImuSample::default();
                s.header.t_pub_mono_ns = 5_000_000_000 + k * 1_000_000;
                s
            })
            .collect();
        let (rate, min, max) = imu_throughput(&imu);
        assert!((rate - 1000.0).abs() < 1e-6);
        assert_eq!((min, max), (1000, 1000));
    }
}
