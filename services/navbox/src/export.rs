//! `navbox export`: recordings (postcard) back to CSV, one file per topic, columns named
//! with frame and unit as on the wire.

use navbox_common::record::{RecordError, read_recording, recording_type};
use navbox_protocol::{Aiding, GnssPvt, Header, Health, ImuSample, Message, NavSolution, Progress};
use std::io::Write;
use std::path::{Path, PathBuf};

fn h_cols() -> &'static str {
    "seq,t_valid_ns,t_pub_mono_ns,source_id,seq_epoch"
}
fn h_vals(h: &Header) -> String {
    format!(
        "{},{},{},{},{}",
        h.seq, h.t_valid_ns, h.t_pub_mono_ns, h.source_id, h.seq_epoch
    )
}
fn arr(name: &str, axes: &[&str], unit: &str) -> String {
    axes.iter()
        .map(|a| format!("{name}_{a}_{unit}"))
        .collect::<Vec<_>>()
        .join(",")
}
fn vals(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:e}"))
        .collect::<Vec<_>>()
        .join(",")
}
const XYZ: &[&str] = &["x", "y", "z"];
const M9: &[&str] = &["xx", "xy", "xz", "yx", "yy", "yz", "zx", "zy", "zz"];

/// A message type that can be written as a CSV row.
trait CsvRow: Message {
    fn columns() -> String;
    fn row(&self) -> String;
}

impl CsvRow for ImuSample {
    fn columns() -> String {
        format!(
            "{},{},{},interval_ns,flags",
            h_cols(),
            arr("delta_angle_body", XYZ, "rad"),
            arr("delta_velocity_body", XYZ, "mps")
        )
    }
    fn row(&self) -> String {
        format!(
            "{},{},{},{},{}",
            h_vals(&self.header),
            vals(&self.delta_angle_body_rad),
            vals(&self.delta_velocity_body_mps),
            self.interval_ns,
            self.flags
        )
    }
}

impl CsvRow for GnssPvt {
    fn columns() -> String {
        format!(
            "{},{},{},{},{},clock_bias_s,clock_drift_s_per_s,clock_bias_var_s2,clock_drift_var_s2_per_s2,gps_week,gps_tow_s,flags,pdop,hdop,vdop,sats_used,sats_tracked,fix_type",
            h_cols(),
            arr("pos_ecef", XYZ, "m"),
            arr("vel_ecef", XYZ, "mps"),
            arr("pos_cov_ecef", M9, "m2"),
            arr("vel_cov_ecef", M9, "m2ps2")
        )
    }
    fn row(&self) -> String {
        format!(
            "{},{},{},{},{},{:e},{:e},{:e},{:e},{},{},{},{},{},{},{},{},{}",
            h_vals(&self.header),
            vals(&self.pos_ecef_m),
            vals(&self.vel_ecef_mps),
            vals(&self.pos_cov_ecef_m2),
            vals(&self.vel_cov_ecef_m2ps2),
            self.clock_bias_s,
            self.clock_drift_s_per_s,
            self.clock_bias_var_s2,
            self.clock_drift_var_s2_per_s2,
            self.gps_week,
            self.gps_tow_s,
            self.flags,
            self.pdop,
            self.hdop,
            self.vdop,
            self.sats_used,
            self.sats_tracked,
            self.fix_type
        )
    }
}

impl CsvRow for Aiding {
    fn columns() -> String {
        format!(
            "{},imu_seq,imu_t_pub_mono_ns,{},{},{},{},{},{},flags",
            h_cols(),
            arr("pos_ecef", XYZ, "m"),
            arr("vel_ecef", XYZ, "mps"),
            arr("acc_ecef", XYZ, "mps2"),
            arr("jerk_ecef", XYZ, "mps3"),
            arr("pos_var_ecef", XYZ, "m2"),
            arr("vel_var_ecef", XYZ, "m2ps2")
        )
    }
    fn row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{}",
            h_vals(&self.header),
            self.imu_seq,
            self.imu_t_pub_mono_ns,
            vals(&self.pos_ecef_m),
            vals(&self.vel_ecef_mps),
            vals(&self.acc_ecef_mps2),
            vals(&self.jerk_ecef_mps3),
            vals(&self.pos_var_ecef_m2),
            vals(&self.vel_var_ecef_m2ps2),
            self.flags
        )
    }
}

impl CsvRow for NavSolution {
    fn columns() -> String {
        format!(
            "{},imu_seq,{},{},q_body_to_ecef_w,q_body_to_ecef_x,q_body_to_ecef_y,q_body_to_ecef_z,{},{},{},mode",
            h_cols(),
            arr("pos_ecef", XYZ, "m"),
            arr("vel_ecef", XYZ, "mps"),
            arr("pos_var_ecef", XYZ, "m2"),
            arr("vel_var_ecef", XYZ, "m2ps2"),
            arr("att_var_ecef", XYZ, "rad2")
        )
    }
    fn row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{}",
            h_vals(&self.header),
            self.imu_seq,
            vals(&self.pos_ecef_m),
            vals(&self.vel_ecef_mps),
            vals(&self.q_body_to_ecef),
            vals(&self.pos_var_ecef_m2),
            vals(&self.vel_var_ecef_m2ps2),
            vals(&self.att_var_ecef_rad2),
            self.mode
        )
    }
}

impl CsvRow for Health {
    fn columns() -> String {
        format!(
            "{},state,conditions,inputs_received,inputs_rejected,input_seq_gaps,inputs_late,outputs_published,deadline_misses,cpu_s,max_rss_kb",
            h_cols()
        )
    }
    fn row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{},{}",
            h_vals(&self.header),
            self.state,
            self.conditions,
            self.inputs_received,
            self.inputs_rejected,
            self.input_seq_gaps,
            self.inputs_late,
            self.outputs_published,
            self.deadline_misses,
            self.cpu_s,
            self.max_rss_kb
        )
    }
}

impl CsvRow for Progress {
    fn columns() -> String {
        format!(
            "{},completed_through_ns,outputs_complete,inputs_drained",
            h_cols()
        )
    }
    fn row(&self) -> String {
        format!(
            "{},{},{},{}",
            h_vals(&self.header),
            self.completed_through_ns,
            self.outputs_complete,
            self.inputs_drained
        )
    }
}

fn write_csv<T: CsvRow>(src: &Path, dst: &Path) -> Result<usize, RecordError> {
    let msgs: Vec<T> = read_recording(src)?;
    let io = |source| RecordError::Io {
        path: dst.to_path_buf(),
        source,
    };
    let tmp = dst.with_extension("csv.tmp");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(io)?);
    writeln!(w, "{}", T::columns()).map_err(io)?;
    for m in &msgs {
        writeln!(w, "{}", m.row()).map_err(io)?;
    }
    w.flush().map_err(io)?;
    drop(w);
    std::fs::rename(&tmp, dst).map_err(io)?;
    Ok(msgs.len())
}

/// Export every `*.nbrec` in `rec_dir` to `<out_dir>/<name>.csv`. Returns (file, rows).
pub fn export_dir(rec_dir: &Path, out_dir: &Path) -> Result<Vec<(PathBuf, usize)>, RecordError> {
    std::fs::create_dir_all(out_dir).map_err(|source| RecordError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(rec_dir)
        .map_err(|source| RecordError::Io {
            path: rec_dir.to_path_buf(),
            source,
        })?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "nbrec"))
        .collect();
    files.sort();
    let mut out = Vec::new();
    for src in files {
        let stem = src
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        let dst = out_dir.join(format!("{stem}.csv"));
        let ty = recording_type(&src)?;
        let n = match ty.as_str() {
            t if t == ImuSample::TYPE_NAME => write_csv::<ImuSample>(&src, &dst)?,
            t if t == GnssPvt::TYPE_NAME => write_csv::<GnssPvt>(&src, &dst)?,
            t if t == Aiding::TYPE_NAME => write_csv::<Aiding>(&src, &dst)?,
            t if t == NavSolution::TYPE_NAME => write_csv::<NavSolution>(&src, &dst)?,
            t if t == Health::TYPE_NAME => write_csv::<Health>(&src, &dst)?,
            t if t == Progress::TYPE_NAME => write_csv::<Progress>(&src, &dst)?,
            other => {
                return Err(RecordError::WrongType {
                    path: src.clone(),
                    found: other.to_string(),
                    expected: "a navbox message type".into(),
                });
            }
        };
        out.push((dst, n));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_common::record::Recorder;

    #[test]
    fn export_writes_one_row_per_message_with_named_columns() {
        let dir = std::env::temp_dir().join(format!("navbox-export-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut r = Recorder::<ImuSample>::create(&dir, "imu").unwrap();
        for k in 0..5u64 {
            let mut s = ImuSample::default();
            s.header.seq = k;
            s.delta_angle_body_rad = [1e-6 * k as f64, 0.0, 0.0];
            r.write(&s).unwrap();
        }
        r.finish().unwrap();
        let out = export_dir(&dir, &dir.join("csv")).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].1, 5);
        let text = std::fs::read_to_string(&out[0].0).unwrap();
        let mut lines = text.lines();
        let header = lines.next().unwrap();
        assert!(header.contains("delta_angle_body_x_rad") && header.contains("t_valid_ns"));
        let cols = header.split(',').count();
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len(), 5);
        assert!(rows.iter().all(|r| r.split(',').count() == cols));
        assert_eq!(
            rows[3].split(',').nth(5).unwrap().parse::<f64>().unwrap(),
            3e-6
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
