//! `navbox export`: recordings (postcard) back to CSV, one file per recording, through `csv`
//! row structs whose field names carry frame and unit as on the wire (vectors flattened to
//! `<name>_<axis>_<unit>`).

use navbox_common::fsutil::{AtomicFile, FileError};
use navbox_protocol::{
    Aiding, ChannelStatus, GnssPvt, Health, ImuSample, Message, NavSolution, Progress,
    TrackingEvent,
};
use navbox_runtime::record::{RecordError, read_recording, recording_type};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    File(#[from] FileError),
    #[error("{path}: {source}")]
    Csv { path: PathBuf, source: csv::Error },
    #[error("{0}: no such directory (expected a run's output directory or its rec/ directory)")]
    NoInput(PathBuf),
    #[error("{0}: holds no recording (*.nbrec)")]
    Empty(PathBuf),
}

/// A message type with a flat CSV row struct. (`csv` cannot write nested structs, so the
/// header columns are spelled out in each row.)
trait CsvRow: Message {
    type Row: Serialize;
    fn row(&self) -> Self::Row;
}

macro_rules! header_fields {
    ($h:expr) => {{
        let h: &navbox_protocol::Header = $h;
        (
            h.seq,
            h.t_valid_ns,
            h.t_pub_mono_ns,
            h.source_id,
            h.seq_epoch,
        )
    }};
}

#[derive(Serialize)]
struct ImuRow {
    seq: u64,
    t_valid_ns: u64,
    t_pub_mono_ns: u64,
    source_id: u32,
    seq_epoch: u32,
    delta_angle_body_x_rad: f64,
    delta_angle_body_y_rad: f64,
    delta_angle_body_z_rad: f64,
    delta_velocity_body_x_mps: f64,
    delta_velocity_body_y_mps: f64,
    delta_velocity_body_z_mps: f64,
    interval_ns: u64,
    flags: u32,
}

impl CsvRow for ImuSample {
    type Row = ImuRow;
    fn row(&self) -> ImuRow {
        let (seq, t_valid_ns, t_pub_mono_ns, source_id, seq_epoch) = header_fields!(&self.header);
        let [ax, ay, az] = self.delta_angle_body_rad;
        let [vx, vy, vz] = self.delta_velocity_body_mps;
        ImuRow {
            seq,
            t_valid_ns,
            t_pub_mono_ns,
            source_id,
            seq_epoch,
            delta_angle_body_x_rad: ax,
            delta_angle_body_y_rad: ay,
            delta_angle_body_z_rad: az,
            delta_velocity_body_x_mps: vx,
            delta_velocity_body_y_mps: vy,
            delta_velocity_body_z_mps: vz,
            interval_ns: self.interval_ns,
            flags: self.flags,
        }
    }
}

#[derive(Serialize)]
struct GnssPvtRow {
    seq: u64,
    t_valid_ns: u64,
    t_pub_mono_ns: u64,
    source_id: u32,
    seq_epoch: u32,
    pos_ecef_x_m: f64,
    pos_ecef_y_m: f64,
    pos_ecef_z_m: f64,
    vel_ecef_x_mps: f64,
    vel_ecef_y_mps: f64,
    vel_ecef_z_mps: f64,
    pos_cov_ecef_xx_m2: f64,
    pos_cov_ecef_xy_m2: f64,
    pos_cov_ecef_xz_m2: f64,
    pos_cov_ecef_yy_m2: f64,
    pos_cov_ecef_yz_m2: f64,
    pos_cov_ecef_zz_m2: f64,
    vel_cov_ecef_xx_m2ps2: f64,
    vel_cov_ecef_xy_m2ps2: f64,
    vel_cov_ecef_xz_m2ps2: f64,
    vel_cov_ecef_yy_m2ps2: f64,
    vel_cov_ecef_yz_m2ps2: f64,
    vel_cov_ecef_zz_m2ps2: f64,
    clock_bias_s: f64,
    clock_drift_s_per_s: f64,
    clock_bias_var_s2: f64,
    clock_drift_var_s2_per_s2: f64,
    gps_week: u32,
    gps_tow_s: f64,
    flags: u32,
    pdop: f32,
    hdop: f32,
    vdop: f32,
    sats_used: u16,
    sats_tracked: u16,
    fix_type: u8,
}

impl CsvRow for GnssPvt {
    type Row = GnssPvtRow;
    fn row(&self) -> GnssPvtRow {
        let (seq, t_valid_ns, t_pub_mono_ns, source_id, seq_epoch) = header_fields!(&self.header);
        let p = self.pos_cov_ecef_m2;
        let v = self.vel_cov_ecef_m2ps2;
        GnssPvtRow {
            seq,
            t_valid_ns,
            t_pub_mono_ns,
            source_id,
            seq_epoch,
            pos_ecef_x_m: self.pos_ecef_m[0],
            pos_ecef_y_m: self.pos_ecef_m[1],
            pos_ecef_z_m: self.pos_ecef_m[2],
            vel_ecef_x_mps: self.vel_ecef_mps[0],
            vel_ecef_y_mps: self.vel_ecef_mps[1],
            vel_ecef_z_mps: self.vel_ecef_mps[2],
            pos_cov_ecef_xx_m2: p[0],
            pos_cov_ecef_xy_m2: p[1],
            pos_cov_ecef_xz_m2: p[2],
            pos_cov_ecef_yy_m2: p[4],
            pos_cov_ecef_yz_m2: p[5],
            pos_cov_ecef_zz_m2: p[8],
            vel_cov_ecef_xx_m2ps2: v[0],
            vel_cov_ecef_xy_m2ps2: v[1],
            vel_cov_ecef_xz_m2ps2: v[2],
            vel_cov_ecef_yy_m2ps2: v[4],
            vel_cov_ecef_yz_m2ps2: v[5],
            vel_cov_ecef_zz_m2ps2: v[8],
            clock_bias_s: self.clock_bias_s,
            clock_drift_s_per_s: self.clock_drift_s_per_s,
            clock_bias_var_s2: self.clock_bias_var_s2,
            clock_drift_var_s2_per_s2: self.clock_drift_var_s2_per_s2,
            gps_week: self.gps_week,
            gps_tow_s: self.gps_tow_s,
            flags: self.flags,
            pdop: self.pdop,
            hdop: self.hdop,
            vdop: self.vdop,
            sats_used: self.sats_used,
            sats_tracked: self.sats_tracked,
            fix_type: self.fix_type,
        }
    }
}

#[derive(Serialize)]
struct AidingRow {
    seq: u64,
    t_valid_ns: u64,
    t_pub_mono_ns: u64,
    source_id: u32,
    seq_epoch: u32,
    imu_seq: u64,
    imu_t_pub_mono_ns: u64,
    pos_ecef_x_m: f64,
    pos_ecef_y_m: f64,
    pos_ecef_z_m: f64,
    vel_ecef_x_mps: f64,
    vel_ecef_y_mps: f64,
    vel_ecef_z_mps: f64,
    acc_ecef_x_mps2: f64,
    acc_ecef_y_mps2: f64,
    acc_ecef_z_mps2: f64,
    jerk_ecef_x_mps3: f64,
    jerk_ecef_y_mps3: f64,
    jerk_ecef_z_mps3: f64,
    pos_var_ecef_x_m2: f64,
    pos_var_ecef_y_m2: f64,
    pos_var_ecef_z_m2: f64,
    vel_var_ecef_x_m2ps2: f64,
    vel_var_ecef_y_m2ps2: f64,
    vel_var_ecef_z_m2ps2: f64,
    flags: u32,
}

impl CsvRow for Aiding {
    type Row = AidingRow;
    fn row(&self) -> AidingRow {
        let (seq, t_valid_ns, t_pub_mono_ns, source_id, seq_epoch) = header_fields!(&self.header);
        let [px, py, pz] = self.pos_ecef_m;
        let [vx, vy, vz] = self.vel_ecef_mps;
        let [ax, ay, az] = self.acc_ecef_mps2;
        let [jx, jy, jz] = self.jerk_ecef_mps3;
        let [pvx, pvy, pvz] = self.pos_var_ecef_m2;
        let [vvx, vvy, vvz] = self.vel_var_ecef_m2ps2;
        AidingRow {
            seq,
            t_valid_ns,
            t_pub_mono_ns,
            source_id,
            seq_epoch,
            imu_seq: self.imu_seq,
            imu_t_pub_mono_ns: self.imu_t_pub_mono_ns,
            pos_ecef_x_m: px,
            pos_ecef_y_m: py,
            pos_ecef_z_m: pz,
            vel_ecef_x_mps: vx,
            vel_ecef_y_mps: vy,
            vel_ecef_z_mps: vz,
            acc_ecef_x_mps2: ax,
            acc_ecef_y_mps2: ay,
            acc_ecef_z_mps2: az,
            jerk_ecef_x_mps3: jx,
            jerk_ecef_y_mps3: jy,
            jerk_ecef_z_mps3: jz,
            pos_var_ecef_x_m2: pvx,
            pos_var_ecef_y_m2: pvy,
            pos_var_ecef_z_m2: pvz,
            vel_var_ecef_x_m2ps2: vvx,
            vel_var_ecef_y_m2ps2: vvy,
            vel_var_ecef_z_m2ps2: vvz,
            flags: self.flags,
        }
    }
}

#[derive(Serialize)]
struct NavSolutionRow {
    seq: u64,
    t_valid_ns: u64,
    t_pub_mono_ns: u64,
    source_id: u32,
    seq_epoch: u32,
    imu_seq: u64,
    pos_ecef_x_m: f64,
    pos_ecef_y_m: f64,
    pos_ecef_z_m: f64,
    vel_ecef_x_mps: f64,
    vel_ecef_y_mps: f64,
    vel_ecef_z_mps: f64,
    q_body_to_ecef_w: f64,
    q_body_to_ecef_x: f64,
    q_body_to_ecef_y: f64,
    q_body_to_ecef_z: f64,
    pos_var_ecef_x_m2: f64,
    pos_var_ecef_y_m2: f64,
    pos_var_ecef_z_m2: f64,
    vel_var_ecef_x_m2ps2: f64,
    vel_var_ecef_y_m2ps2: f64,
    vel_var_ecef_z_m2ps2: f64,
    att_var_ecef_x_rad2: f64,
    att_var_ecef_y_rad2: f64,
    att_var_ecef_z_rad2: f64,
    gyro_bias_body_x_radps: f64,
    gyro_bias_body_y_radps: f64,
    gyro_bias_body_z_radps: f64,
    accel_bias_body_x_mps2: f64,
    accel_bias_body_y_mps2: f64,
    accel_bias_body_z_mps2: f64,
    mode: u32,
}

impl CsvRow for NavSolution {
    type Row = NavSolutionRow;
    fn row(&self) -> NavSolutionRow {
        let (seq, t_valid_ns, t_pub_mono_ns, source_id, seq_epoch) = header_fields!(&self.header);
        let [px, py, pz] = self.pos_ecef_m;
        let [vx, vy, vz] = self.vel_ecef_mps;
        let [qw, qx, qy, qz] = self.q_body_to_ecef;
        let [pvx, pvy, pvz] = self.pos_var_ecef_m2;
        let [vvx, vvy, vvz] = self.vel_var_ecef_m2ps2;
        let [avx, avy, avz] = self.att_var_ecef_rad2;
        let [gx, gy, gz] = self.gyro_bias_body_radps;
        let [bx, by, bz] = self.accel_bias_body_mps2;
        NavSolutionRow {
            seq,
            t_valid_ns,
            t_pub_mono_ns,
            source_id,
            seq_epoch,
            imu_seq: self.imu_seq,
            pos_ecef_x_m: px,
            pos_ecef_y_m: py,
            pos_ecef_z_m: pz,
            vel_ecef_x_mps: vx,
            vel_ecef_y_mps: vy,
            vel_ecef_z_mps: vz,
            q_body_to_ecef_w: qw,
            q_body_to_ecef_x: qx,
            q_body_to_ecef_y: qy,
            q_body_to_ecef_z: qz,
            pos_var_ecef_x_m2: pvx,
            pos_var_ecef_y_m2: pvy,
            pos_var_ecef_z_m2: pvz,
            vel_var_ecef_x_m2ps2: vvx,
            vel_var_ecef_y_m2ps2: vvy,
            vel_var_ecef_z_m2ps2: vvz,
            att_var_ecef_x_rad2: avx,
            att_var_ecef_y_rad2: avy,
            att_var_ecef_z_rad2: avz,
            gyro_bias_body_x_radps: gx,
            gyro_bias_body_y_radps: gy,
            gyro_bias_body_z_radps: gz,
            accel_bias_body_x_mps2: bx,
            accel_bias_body_y_mps2: by,
            accel_bias_body_z_mps2: bz,
            mode: self.mode,
        }
    }
}

#[derive(Serialize)]
struct HealthRow {
    seq: u64,
    t_valid_ns: u64,
    t_pub_mono_ns: u64,
    source_id: u32,
    seq_epoch: u32,
    state: u32,
    conditions: u32,
    inputs_received: u64,
    inputs_rejected: u64,
    input_seq_gaps: u64,
    inputs_late: u64,
    outputs_published: u64,
    deadline_misses: u64,
    cpu_s: f64,
    max_rss_kb: u64,
}

impl CsvRow for Health {
    type Row = HealthRow;
    fn row(&self) -> HealthRow {
        let (seq, t_valid_ns, t_pub_mono_ns, source_id, seq_epoch) = header_fields!(&self.header);
        HealthRow {
            seq,
            t_valid_ns,
            t_pub_mono_ns,
            source_id,
            seq_epoch,
            state: self.state,
            conditions: self.conditions,
            inputs_received: self.inputs_received,
            inputs_rejected: self.inputs_rejected,
            input_seq_gaps: self.input_seq_gaps,
            inputs_late: self.inputs_late,
            outputs_published: self.outputs_published,
            deadline_misses: self.deadline_misses,
            cpu_s: self.cpu_s,
            max_rss_kb: self.max_rss_kb,
        }
    }
}

/// The system letter and number as one field (`G05`, `R12`).
fn sat_name(system: u8, prn: u8) -> String {
    format!("{}{prn:02}", char::from(system))
}

#[derive(Serialize)]
struct ChannelStatusRow {
    seq: u64,
    t_valid_ns: u64,
    t_pub_mono_ns: u64,
    source_id: u32,
    seq_epoch: u32,
    sat: String,
    channel: u32,
    state: u8,
    flags: u8,
    cn0_est_dbhz: f64,
    pll_bw_hz: f64,
    dll_bw_hz: f64,
    phase_residual_cyc: f64,
    phase_lock_indicator: f64,
    doppler_hz: f64,
    aiding_age_s: f64,
}

impl CsvRow for ChannelStatus {
    type Row = ChannelStatusRow;
    fn row(&self) -> ChannelStatusRow {
        let (seq, t_valid_ns, t_pub_mono_ns, source_id, seq_epoch) = header_fields!(&self.header);
        ChannelStatusRow {
            seq,
            t_valid_ns,
            t_pub_mono_ns,
            source_id,
            seq_epoch,
            sat: sat_name(self.system, self.prn),
            channel: self.channel,
            state: self.state,
            flags: self.flags,
            cn0_est_dbhz: self.cn0_est_dbhz,
            pll_bw_hz: self.pll_bw_hz,
            dll_bw_hz: self.dll_bw_hz,
            phase_residual_cyc: self.phase_residual_cyc,
            phase_lock_indicator: self.phase_lock_indicator,
            doppler_hz: self.doppler_hz,
            aiding_age_s: self.aiding_age_s,
        }
    }
}

#[derive(Serialize)]
struct TrackingEventRow {
    seq: u64,
    t_valid_ns: u64,
    t_pub_mono_ns: u64,
    source_id: u32,
    seq_epoch: u32,
    sat: String,
    kind: u8,
    reason: u8,
    search: u8,
    cn0_est_dbhz: f64,
    duration_s: f64,
}

impl CsvRow for TrackingEvent {
    type Row = TrackingEventRow;
    fn row(&self) -> TrackingEventRow {
        let (seq, t_valid_ns, t_pub_mono_ns, source_id, seq_epoch) = header_fields!(&self.header);
        TrackingEventRow {
            seq,
            t_valid_ns,
            t_pub_mono_ns,
            source_id,
            seq_epoch,
            sat: sat_name(self.system, self.prn),
            kind: self.kind,
            reason: self.reason,
            search: self.search,
            cn0_est_dbhz: self.cn0_est_dbhz,
            duration_s: self.duration_s,
        }
    }
}

#[derive(Serialize)]
struct ProgressRow {
    seq: u64,
    t_valid_ns: u64,
    t_pub_mono_ns: u64,
    source_id: u32,
    seq_epoch: u32,
    completed_through_ns: u64,
    outputs_complete: u32,
    inputs_drained: u32,
}

impl CsvRow for Progress {
    type Row = ProgressRow;
    fn row(&self) -> ProgressRow {
        let (seq, t_valid_ns, t_pub_mono_ns, source_id, seq_epoch) = header_fields!(&self.header);
        ProgressRow {
            seq,
            t_valid_ns,
            t_pub_mono_ns,
            source_id,
            seq_epoch,
            completed_through_ns: self.completed_through_ns,
            outputs_complete: self.outputs_complete,
            inputs_drained: self.inputs_drained,
        }
    }
}

fn write_csv<T: CsvRow>(src: &Path, dst: &Path) -> Result<usize, ExportError> {
    let msgs: Vec<T> = read_recording(src)?;
    let csv_err = |source| ExportError::Csv {
        path: dst.to_path_buf(),
        source,
    };
    let mut file = AtomicFile::create(dst)?;
    {
        let mut w = csv::Writer::from_writer(file.writer());
        for m in &msgs {
            w.serialize(m.row()).map_err(csv_err)?;
        }
        w.flush().map_err(|e| csv_err(e.into()))?;
    }
    file.commit()?;
    Ok(msgs.len())
}

/// Export every `*.nbrec` in `rec_dir` to `<out_dir>/<name>.csv`. Returns (file, rows).
pub fn export_dir(rec_dir: &Path, out_dir: &Path) -> Result<Vec<(PathBuf, usize)>, ExportError> {
    if !rec_dir.is_dir() {
        return Err(ExportError::NoInput(rec_dir.to_path_buf()));
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(rec_dir)
        .map_err(|e| FileError::new(rec_dir, "listing", e))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "nbrec"))
        .collect();
    if files.is_empty() {
        return Err(ExportError::Empty(rec_dir.to_path_buf()));
    }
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
            t if t == ChannelStatus::TYPE_NAME => write_csv::<ChannelStatus>(&src, &dst)?,
            t if t == TrackingEvent::TYPE_NAME => write_csv::<TrackingEvent>(&src, &dst)?,
            other => {
                return Err(RecordError::WrongType {
                    path: src.clone(),
                    found: other.to_string(),
                    expected: "a navbox message type".into(),
                }
                .into());
            }
        };
        out.push((dst, n));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_runtime::record::Recorder;

    #[test]
    fn export_writes_one_row_per_message_with_named_columns() {
        let dir = std::env::temp_dir().join(format!("navbox-export-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut r = Recorder::for_type::<ImuSample>(&dir, "imu").unwrap();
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

    #[test]
    fn a_missing_or_empty_input_is_an_error() {
        let dir = std::env::temp_dir().join(format!("navbox-export-e-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let e = export_dir(&dir, &dir.join("csv")).unwrap_err();
        assert!(matches!(e, ExportError::NoInput(_)), "{e}");
        assert!(
            !dir.join("csv").exists(),
            "nothing created for a missing input"
        );
        std::fs::create_dir_all(&dir).unwrap();
        assert!(matches!(
            export_dir(&dir, &dir.join("csv")).unwrap_err(),
            ExportError::Empty(_)
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
