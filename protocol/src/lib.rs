//! # navbox wire protocol
//!
//! Every message that crosses a process boundary lives here, together with the topic that
//! carries it (the table of topics: `docs/architecture.md`, "Topics"). The rules:
//!
//! * Messages are fixed-size `#[repr(C)]` `Copy` structs, no heap, deriving iceoryx2's
//!   `ZeroCopySend` with an explicit, **versioned** `type_name`. iceoryx2 checks only type name,
//!   size and alignment when a port is opened, so any layout change must bump the version in
//!   the type name (and in the service name).
//! * Every message starts with a [`Header`]: per-publisher sequence number, time of validity
//!   (scenario time, ns), publish time (`CLOCK_MONOTONIC`, ns) and source id.
//! * Names carry their frame and unit: `<quantity>_<frame>_<unit>`. Rotations are always named
//!   `q_a_to_b` (a vector in `a` is rotated into `b`). Quaternions are stored `[w, x, y, z]`.
//! * 3x3 covariance matrices are stored row-major in `[f64; 9]`.
//! * Each service name is paired with its message type exactly once, in a [`Topic`] constant,
//!   with its capacities set explicitly.
//! * Each message is described once, beside its struct ([`describe::Describe`]: its fields'
//!   columns, units, frames and code tables); the exports, `nav.csv`'s wire columns and the
//!   replays' export columns are generated from it, and a test refuses a description that
//!   leaves a field out.
//!
//! postcard (through the serde derives) is used for recordings and replay files only, never on
//! the shared-memory path.

#![deny(unsafe_code)]

pub mod describe;

use core::marker::PhantomData;
use describe::{CodeTable, Describe, Field, Frame, UPPER_3X3, WXYZ};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Nanoseconds of scenario time (time of validity). Scenario time 0 is the scenario's start
/// epoch, which is tied to GPS time by the scenario (`start.gps_week`, `start.gps_tow_s`).
pub type ScenarioNs = u64;
/// Nanoseconds of `CLOCK_MONOTONIC` on this machine. Only latency and deadlines use it.
pub type MonoNs = u64;

/// Who published a message. Stable numbers: they are recorded in files.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum SourceId {
    ImuFrontend = 1,
    GnssReceiver = 2,
    NavComputer = 3,
    Launcher = 4,
}

impl SourceId {
    pub const ALL: [SourceId; 4] = [
        SourceId::ImuFrontend,
        SourceId::GnssReceiver,
        SourceId::NavComputer,
        SourceId::Launcher,
    ];
    /// The three service processes (every source but the launcher).
    pub const SERVICES: [SourceId; 3] = [
        SourceId::ImuFrontend,
        SourceId::GnssReceiver,
        SourceId::NavComputer,
    ];

    pub fn from_u32(v: u32) -> Option<SourceId> {
        Self::ALL.into_iter().find(|s| *s as u32 == v)
    }

    /// The sources' numbers and process names.
    pub const TABLE: CodeTable = CodeTable {
        codes: &[
            (
                SourceId::ImuFrontend as u32,
                SourceId::ImuFrontend.process_name(),
            ),
            (
                SourceId::GnssReceiver as u32,
                SourceId::GnssReceiver.process_name(),
            ),
            (
                SourceId::NavComputer as u32,
                SourceId::NavComputer.process_name(),
            ),
            (SourceId::Launcher as u32, SourceId::Launcher.process_name()),
        ],
        unknown: "unknown",
    };

    /// The process name (also the binary name).
    pub const fn process_name(self) -> &'static str {
        match self {
            SourceId::ImuFrontend => "imu-frontend",
            SourceId::GnssReceiver => "gnss-receiver",
            SourceId::NavComputer => "nav-computer",
            SourceId::Launcher => "navbox",
        }
    }
}

/// The header every message starts with.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.Header.v1")]
pub struct Header {
    /// Per-publisher sequence number, 0 for the first message of a publisher instance,
    /// incremented by exactly one per message. A jump is a sequence gap.
    pub seq: u64,
    /// Time of validity: scenario time at which the content is true, ns.
    pub t_valid_ns: ScenarioNs,
    /// `CLOCK_MONOTONIC` when the message was handed to the transport, ns.
    pub t_pub_mono_ns: MonoNs,
    /// [`SourceId`] of the publisher as `u32`.
    pub source_id: u32,
    /// Publisher instance: a random-free, run-unique number set at publisher start
    /// (`t_start_mono_ns` folded to 32 bits). A restarted publisher has a new one, so a
    /// subscriber can tell "restart" from "sequence gap".
    pub seq_epoch: u32,
}

impl Describe for Header {
    const FIELDS: &'static [Field<Self>] = &[
        field!(seq),
        field!(t_valid_ns).unit("ns"),
        field!(t_pub_mono_ns).unit("ns"),
        field!(source_id).codes(&SourceId::TABLE),
        field!(seq_epoch),
    ];
}

// ---------------------------------------------------------------------------------------
// IMU
// ---------------------------------------------------------------------------------------

/// [`ImuSample::flags`] bits.
pub mod imu_flags {
    /// Produced by the simulator (trajectory + error model).
    pub const SIMULATED: u32 = 1 << 0;
    /// Replayed from a file.
    pub const REPLAY: u32 = 1 << 1;
    /// Increments were formed from rate samples by the trapezoid rule (paper eq. 7);
    /// otherwise they are true integrals over the interval.
    pub const FROM_RATES: u32 = 1 << 2;
    /// A sensor channel saturated during the interval.
    pub const SATURATED: u32 = 1 << 3;
    /// Last sample of the stream: no more samples follow.
    pub const END_OF_STREAM: u32 = 1 << 4;
}

/// One IMU interval: angular and velocity increments in the IMU body frame over
/// `(t_valid_ns - interval_ns, t_valid_ns]`.
///
/// Body frame: the IMU case frame, X forward (the pivot axis of both triads, paper eq. 2),
/// Y right, Z down. Increments include the sensor errors (what the IMU measured).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.ImuSample.v1")]
pub struct ImuSample {
    pub header: Header,
    /// Integral of the measured angular rate (body w.r.t. inertial, in body axes), rad.
    pub delta_angle_body_rad: [f64; 3],
    /// Integral of the measured specific force (in body axes), m/s.
    pub delta_velocity_body_mps: [f64; 3],
    /// Length of the interval the increments cover, ns.
    pub interval_ns: u64,
    /// [`imu_flags`] bits.
    pub flags: u32,
    pub reserved: u32,
}

impl Describe for ImuSample {
    const FIELDS: &'static [Field<Self>] = &[
        field!(header).header(),
        field!(delta_angle_body_rad).xyz("rad", Frame::Body),
        field!(delta_velocity_body_mps).xyz("mps", Frame::Body),
        field!(interval_ns).unit("ns"),
        field!(flags).note("`imu_flags` bits"),
        field!(reserved).reserved(),
    ];
}

// ---------------------------------------------------------------------------------------
// GNSS
// ---------------------------------------------------------------------------------------

/// [`GnssPvt::fix_type`] values.
pub mod fix_type {
    pub const NONE: u8 = 0;
    pub const FIX_2D: u8 = 2;
    pub const FIX_3D: u8 = 3;

    /// The values' names.
    pub const TABLE: super::CodeTable = super::CodeTable {
        codes: &[
            (NONE as u32, "none"),
            (FIX_2D as u32, "2d"),
            (FIX_3D as u32, "3d"),
        ],
        unknown: "unknown",
    };
}

/// [`GnssPvt::flags`] bits.
pub mod pvt_flags {
    /// Position, velocity and their covariances are valid.
    pub const VALID: u32 = 1 << 0;
    /// Produced by the `pvt-noise` model (truth + noise), not by a PVT solver.
    pub const MODEL_PVT_NOISE: u32 = 1 << 1;
    /// Receiver integrity monitoring raised an alarm for this epoch.
    pub const RAIM_ALARM: u32 = 1 << 2;
    /// A satellite was excluded by the receiver's integrity monitoring.
    pub const RAIM_EXCLUSION: u32 = 1 << 3;
    /// A fault was injected by the scenario (for integrity tests; the nav computer must not
    /// read this bit, it is for the evaluation only).
    pub const INJECTED_FAULT: u32 = 1 << 4;
    /// The receiver's loops were aided by the nav computer for this epoch.
    pub const AIDED: u32 = 1 << 5;
}

/// A GNSS position/velocity/time solution at its measurement epoch.
///
/// `header.t_valid_ns` is the measurement epoch in scenario time; the solution is published
/// `output_delay` later (declared in the scenario). Position and velocity are of the antenna
/// phase centre, in ECEF (WGS-84).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.GnssPvt.v1")]
pub struct GnssPvt {
    pub header: Header,
    pub pos_ecef_m: [f64; 3],
    pub vel_ecef_mps: [f64; 3],
    /// Position covariance R_X, row-major 3x3, m^2.
    pub pos_cov_ecef_m2: [f64; 9],
    /// Velocity covariance R_V, row-major 3x3, (m/s)^2.
    pub vel_cov_ecef_m2ps2: [f64; 9],
    /// Receiver clock bias (receiver time minus GPS time), s.
    pub clock_bias_s: f64,
    /// Receiver clock drift, s/s.
    pub clock_drift_s_per_s: f64,
    pub clock_bias_var_s2: f64,
    pub clock_drift_var_s2_per_s2: f64,
    /// Measurement epoch in GPS time: week number and time of week, for file outputs.
    pub gps_tow_s: f64,
    pub gps_week: u32,
    /// [`pvt_flags`] bits.
    pub flags: u32,
    pub pdop: f32,
    pub hdop: f32,
    pub vdop: f32,
    pub sats_used: u16,
    pub sats_tracked: u16,
    /// [`fix_type`] value.
    pub fix_type: u8,
    pub reserved: [u8; 7],
}

/// The columns' order is not the struct's: `gps_week` before `gps_tow_s`, as the exports
/// have always been written.
impl Describe for GnssPvt {
    const FIELDS: &'static [Field<Self>] = &[
        field!(header).header(),
        field!(pos_ecef_m).xyz("m", Frame::Ecef),
        field!(vel_ecef_mps).xyz("mps", Frame::Ecef),
        field!(pos_cov_ecef_m2).elements(UPPER_3X3, "m2", Frame::Ecef),
        field!(vel_cov_ecef_m2ps2).elements(UPPER_3X3, "m2ps2", Frame::Ecef),
        field!(clock_bias_s).unit("s"),
        field!(clock_drift_s_per_s).unit("s_per_s"),
        field!(clock_bias_var_s2).unit("s2"),
        field!(clock_drift_var_s2_per_s2).unit("s2_per_s2"),
        field!(gps_week),
        field!(gps_tow_s).unit("s"),
        field!(flags).note("`pvt_flags` bits"),
        field!(pdop),
        field!(hdop),
        field!(vdop),
        field!(sats_used),
        field!(sats_tracked),
        field!(fix_type).codes(&fix_type::TABLE),
        field!(reserved).reserved(),
    ];
}

/// Most satellites one [`GnssObservables`] message carries.
pub const MAX_OBS_SATS: usize = 16;

/// [`SatObservation::flags`] bits.
pub mod sat_obs_flags {
    /// `range_rate_mps` and its sigma are present (the epoch had a Doppler for it).
    pub const HAS_RANGE_RATE: u8 = 1 << 0;
    /// The single-point solution of the epoch used this satellite (RAIM did not exclude it).
    pub const USED_IN_FIX: u8 = 1 << 1;
    /// The pseudorange is the ionosphere-free dual-frequency combination.
    pub const IONO_FREE: u8 = 1 << 2;
}

/// One satellite's measurement of a receiver epoch, with what the receiver derived from the
/// ephemeris, so that a consumer needs only its own position, velocity and clock:
/// `pseudorange_m = |sat_pos_ecef_m - r_antenna| + clock_bias_m + noise` and
/// `range_rate_mps = los . (sat_vel_ecef_mps - v_antenna) + clock_drift_mps + noise`, `los`
/// the unit vector antenna -> satellite. The satellite clock (and group delay), the modelled
/// ionosphere (Klobuchar, or none for an ionosphere-free code) and troposphere
/// (Saastamoinen) are already removed; the satellite position and velocity are at
/// transmission, rotated into the ECEF frame of reception (Sagnac).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.SatObservation.v1")]
pub struct SatObservation {
    pub sat_pos_ecef_m: [f64; 3],
    pub sat_vel_ecef_mps: [f64; 3],
    /// Corrected pseudorange, m (see the struct's doc).
    pub pseudorange_m: f64,
    /// Its 1-sigma: receiver noise, broadcast orbit/clock and residual atmosphere, m.
    pub pseudorange_sigma_m: f64,
    /// Corrected range rate (`-lambda * Doppler` with the satellite clock drift removed),
    /// m/s.
    pub range_rate_mps: f64,
    pub range_rate_sigma_mps: f64,
    /// Elevation at the receiver's reference position, rad.
    pub elevation_rad: f64,
    /// `b'G'` (GPS) or `b'R'` (GLONASS).
    pub system: u8,
    /// PRN (GPS) or slot (GLONASS).
    pub prn: u8,
    /// [`sat_obs_flags`] bits.
    pub flags: u8,
    pub reserved: [u8; 5],
}

/// The observables of one receiver epoch (`header.t_valid_ns`, scenario time, the same epoch
/// as the [`GnssPvt`] published with it): what a measurement-level filter fuses.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.GnssObservables.v1")]
pub struct GnssObservables {
    pub header: Header,
    /// The satellites, `sats[..n_sats]`.
    pub sats: [SatObservation; MAX_OBS_SATS],
    pub gps_tow_s: f64,
    pub gps_week: u32,
    pub n_sats: u8,
    /// Satellites of the epoch's single-point fix (0: no fix at this epoch).
    pub sats_in_fix: u8,
    pub reserved: [u8; 2],
}

impl Describe for SatObservation {
    const FIELDS: &'static [Field<Self>] = &[
        field!(sat_pos_ecef_m).xyz("m", Frame::Ecef),
        field!(sat_vel_ecef_mps).xyz("mps", Frame::Ecef),
        field!(pseudorange_m).unit("m"),
        field!(pseudorange_sigma_m).unit("m"),
        field!(range_rate_mps).unit("mps"),
        field!(range_rate_sigma_mps).unit("mps"),
        field!(elevation_rad).unit("rad"),
        field!(system, prn),
        field!(flags).note("`sat_obs_flags` bits"),
        field!(reserved).reserved(),
    ];
}

impl<'a> From<&'a [SatObservation; MAX_OBS_SATS]> for describe::Raw<'a> {
    fn from(v: &'a [SatObservation; MAX_OBS_SATS]) -> describe::Raw<'a> {
        describe::Raw::Rows(core::mem::size_of_val(v))
    }
}

/// The epoch's own columns; its satellites are rows ([`describe::DescribeRows`]): a CSV has
/// one row per satellite, the epoch's columns repeated.
impl Describe for GnssObservables {
    const FIELDS: &'static [Field<Self>] = &[
        field!(header).header(),
        field!(sats).rows(),
        field!(gps_tow_s).unit("s"),
        field!(gps_week),
        field!(n_sats),
        field!(sats_in_fix).note("satellites of the epoch's single-point fix (0: no fix)"),
        field!(reserved).reserved(),
    ];
}

impl describe::DescribeRows for GnssObservables {
    type Row = SatObservation;
    fn rows(&self) -> &[SatObservation] {
        self.satellites()
    }
}

impl GnssObservables {
    /// The satellites present.
    pub fn satellites(&self) -> &[SatObservation] {
        &self.sats[..(self.n_sats as usize).min(MAX_OBS_SATS)]
    }
}

// ---------------------------------------------------------------------------------------
// Aiding: nav computer -> receiver
// ---------------------------------------------------------------------------------------

/// [`Aiding::flags`] bits.
pub mod aiding_flags {
    /// The content is usable for aiding.
    pub const VALID: u32 = 1 << 0;
    /// The nav computer is in integrated mode (sensor errors being estimated).
    pub const INTEGRATED: u32 = 1 << 1;
    /// The nav computer runs free-inertial (no GNSS correction applied).
    pub const FREE_INERTIAL: u32 = 1 << 2;
}

/// Kinematics of the GNSS antenna phase centre for the receiver's loops.
///
/// `header.t_valid_ns` is the time of validity of the IMU sample the state derives from
/// (`imu_seq`); the receiver extrapolates position/velocity/acceleration/jerk from there to
/// the middle of each correlation interval. Per-satellite line-of-sight projections (paper
/// eq. 17-19) are done by the receiver, which knows the satellite geometry.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.Aiding.v1")]
pub struct Aiding {
    pub header: Header,
    /// Sequence number of the IMU sample this aiding derives from.
    pub imu_seq: u64,
    /// Publish time of that IMU sample (`CLOCK_MONOTONIC`), for the latency chain.
    pub imu_t_pub_mono_ns: MonoNs,
    pub pos_ecef_m: [f64; 3],
    pub vel_ecef_mps: [f64; 3],
    /// Kinematic acceleration in ECEF (paper: A = C(q) A~ - 2 Omega V + g), m/s^2.
    pub acc_ecef_mps2: [f64; 3],
    /// Time derivative of `acc_ecef_mps2`, m/s^3.
    pub jerk_ecef_mps3: [f64; 3],
    /// Diagonal of the position covariance, m^2.
    pub pos_var_ecef_m2: [f64; 3],
    /// Diagonal of the velocity covariance, (m/s)^2.
    pub vel_var_ecef_m2ps2: [f64; 3],
    /// [`aiding_flags`] bits.
    pub flags: u32,
    pub reserved: u32,
}

impl Describe for Aiding {
    const FIELDS: &'static [Field<Self>] = &[
        field!(header).header(),
        field!(imu_seq),
        field!(imu_t_pub_mono_ns).unit("ns"),
        field!(pos_ecef_m).xyz("m", Frame::Ecef),
        field!(vel_ecef_mps).xyz("mps", Frame::Ecef),
        field!(acc_ecef_mps2).xyz("mps2", Frame::Ecef),
        field!(jerk_ecef_mps3).xyz("mps3", Frame::Ecef),
        field!(pos_var_ecef_m2).xyz("m2", Frame::Ecef),
        field!(vel_var_ecef_m2ps2).xyz("m2ps2", Frame::Ecef),
        field!(flags).note("`aiding_flags` bits"),
        field!(reserved).reserved(),
    ];
}

// ---------------------------------------------------------------------------------------
// Navigation solution
// ---------------------------------------------------------------------------------------

/// [`NavSolution::mode`] values.
pub mod nav_mode {
    /// No valid solution yet (no fix, the filter not started): not a position to use.
    pub const INITIALISING: u32 = 0;
    pub const FREE_INERTIAL: u32 = 1;
    pub const INTEGRATED: u32 = 2;
    pub const GNSS_OUTAGE: u32 = 3;
    /// The filter is aligning: position, velocity and their variances are the latest
    /// GNSS fix (of the antenna, carried to the time of validity with its velocity; at
    /// most 1 s old), the attitude is not valid (variances pi^2). Added without a new
    /// type name: the layout is unchanged and a consumer that does not know the value
    /// must treat it as "not integrated".
    pub const ALIGNING: u32 = 4;

    /// The modes' names, as every display and file writes them (`unknown` for a value
    /// this version does not know).
    pub const TABLE: super::CodeTable = super::CodeTable {
        codes: &[
            (INITIALISING, "initialising"),
            (FREE_INERTIAL, "free-inertial"),
            (INTEGRATED, "integrated"),
            (GNSS_OUTAGE, "gnss-outage"),
            (ALIGNING, "aligning"),
        ],
        unknown: "unknown",
    };

    /// The mode's name ([`TABLE`]).
    pub fn name(mode: u32) -> &'static str {
        TABLE.name(mode)
    }
}

/// The nav computer's solution, of the IMU (body frame origin), at the time of validity of
/// IMU sample `imu_seq`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.NavSolution.v2")]
pub struct NavSolution {
    pub header: Header,
    pub imu_seq: u64,
    pub pos_ecef_m: [f64; 3],
    pub vel_ecef_mps: [f64; 3],
    /// Attitude, body to ECEF, `[w, x, y, z]`, unit norm.
    pub q_body_to_ecef: [f64; 4],
    pub pos_var_ecef_m2: [f64; 3],
    pub vel_var_ecef_m2ps2: [f64; 3],
    /// Attitude error variance about ECEF axes, rad^2.
    pub att_var_ecef_rad2: [f64; 3],
    /// Estimated gyro bias (EKF; 0 when free-inertial), body axes, rad/s.
    pub gyro_bias_body_radps: [f64; 3],
    /// Estimated accelerometer bias (EKF; 0 when free-inertial), body axes, m/s^2.
    pub accel_bias_body_mps2: [f64; 3],
    /// [`nav_mode`] value.
    pub mode: u32,
    pub reserved: u32,
}

impl Describe for NavSolution {
    const FIELDS: &'static [Field<Self>] = &[
        field!(header).header(),
        field!(imu_seq),
        field!(pos_ecef_m).xyz("m", Frame::Ecef),
        field!(vel_ecef_mps).xyz("mps", Frame::Ecef),
        field!(q_body_to_ecef).elements(WXYZ, "", Frame::Ecef),
        field!(pos_var_ecef_m2).xyz("m2", Frame::Ecef),
        field!(vel_var_ecef_m2ps2).xyz("m2ps2", Frame::Ecef),
        field!(att_var_ecef_rad2).xyz("rad2", Frame::Ecef),
        field!(gyro_bias_body_radps).xyz("radps", Frame::Body),
        field!(accel_bias_body_mps2).xyz("mps2", Frame::Body),
        field!(mode).codes_named(&nav_mode::TABLE),
        field!(reserved).reserved(),
    ];
}

// ---------------------------------------------------------------------------------------
// Health and progress
// ---------------------------------------------------------------------------------------

/// [`Health::state`] values.
pub mod health_state {
    pub const STARTING: u32 = 0;
    pub const RUNNING: u32 = 1;
    /// Running in a reduced mode (a peer silent, inputs late or rejected).
    pub const DEGRADED: u32 = 2;
    pub const STOPPING: u32 = 3;
    pub const FAILED: u32 = 4;

    /// The states' names, as every display writes them (`unknown` for a value this
    /// version does not know).
    pub const TABLE: super::CodeTable = super::CodeTable {
        codes: &[
            (STARTING, "starting"),
            (RUNNING, "running"),
            (DEGRADED, "degraded"),
            (STOPPING, "stopping"),
            (FAILED, "failed"),
        ],
        unknown: "unknown",
    };

    /// The state's name ([`TABLE`]).
    pub fn name(state: u32) -> &'static str {
        TABLE.name(state)
    }
}

/// The nav computer's [`Health::conditions`] bits.
pub mod nav_conditions {
    /// The filter has not started (waiting for a fix, aligning).
    pub const INITIALISING: u32 = 1 << 0;
    /// No valid PVT for `outage_after_s`.
    pub const GNSS_OUTAGE: u32 = 1 << 1;
    /// Standstill detected: zero-velocity updates.
    pub const STANDSTILL: u32 = 1 << 2;
    /// The filter diverged and was re-initialised from GNSS in the last 10 s.
    pub const RECOVERED: u32 = 1 << 3;

    /// The bits and their names, as every display writes them.
    pub const NAMES: [(u32, &str); 4] = [
        (INITIALISING, "initialising"),
        (GNSS_OUTAGE, "gnss-outage"),
        (STANDSTILL, "standstill"),
        (RECOVERED, "recovered"),
    ];
}

/// The IMU front-end's [`Health::conditions`] bits.
pub mod imu_conditions {
    /// An outage of the IMU in the last 10 s: an interval between two samples longer than
    /// `imu_frontend::replay::IMU_OUTAGE_S` (bridged by the sample after it, but reported).
    pub const OUTAGE: u32 = 1 << 0;
}

/// Periodic status of one process (1 Hz of scenario time, plus once at stop).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.Health.v1")]
pub struct Health {
    pub header: Header,
    /// [`health_state`] value.
    pub state: u32,
    /// Bit set of per-process conditions (see each service's docs).
    pub conditions: u32,
    /// Messages received on all input topics.
    pub inputs_received: u64,
    /// Input messages rejected (NaN/Inf, out of order, duplicate, failed integrity).
    pub inputs_rejected: u64,
    /// Sequence gaps seen on input topics (messages lost).
    pub input_seq_gaps: u64,
    /// Inputs that arrived after they were needed (real time only).
    pub inputs_late: u64,
    /// Messages published on all output topics.
    pub outputs_published: u64,
    /// Real-time deadlines missed.
    pub deadline_misses: u64,
    /// CPU time used so far (user + system), s.
    pub cpu_s: f64,
    /// Peak resident set size so far, KiB.
    pub max_rss_kb: u64,
}

impl Describe for Health {
    const FIELDS: &'static [Field<Self>] = &[
        field!(header).header(),
        field!(state).codes(&health_state::TABLE),
        field!(conditions).note("the process's bits: `nav_conditions`, `imu_conditions`"),
        field!(inputs_received),
        field!(inputs_rejected),
        field!(input_seq_gaps),
        field!(inputs_late),
        field!(outputs_published),
        field!(deadline_misses),
        field!(cpu_s).unit("s"),
        field!(max_rss_kb).unit("kb"),
    ];
}

// ---------------------------------------------------------------------------------------
// Tracking receiver: per-channel status and events
// ---------------------------------------------------------------------------------------

/// [`ChannelStatus::state`] values.
pub mod channel_state {
    pub const ACQUISITION: u8 = 0;
    pub const PULL_IN: u8 = 1;
    pub const TRACKING_UNAIDED: u8 = 2;
    pub const TRACKING_AIDED: u8 = 3;
    pub const LOST: u8 = 4;

    /// The states' names, as every display writes them (`unknown` for a value this
    /// version does not know).
    pub const TABLE: super::CodeTable = super::CodeTable {
        codes: &[
            (ACQUISITION as u32, "acquisition"),
            (PULL_IN as u32, "pull-in"),
            (TRACKING_UNAIDED as u32, "tracking-unaided"),
            (TRACKING_AIDED as u32, "tracking-aided"),
            (LOST as u32, "lost"),
        ],
        unknown: "unknown",
    };

    /// The state's name ([`TABLE`]).
    pub fn name(state: u8) -> &'static str {
        TABLE.name(state.into())
    }
}

/// [`ChannelStatus::flags`] bits.
pub mod channel_flags {
    /// Code and carrier observables valid (tracking).
    pub const OBSERVABLES_VALID: u8 = 1 << 0;
    /// The carrier NCO is steered by the INS aiding.
    pub const AIDED: u8 = 1 << 1;
    /// The receiver-clock drift is fed forward too (the common clock loop runs).
    pub const CLOCK_AIDED: u8 = 1 << 2;
    /// A cycle slip may have happened since the last status (RINEX LLI bit 0).
    pub const CYCLE_SLIP: u8 = 1 << 3;
}

/// One tracking channel's status (gnss-receiver, `gnss.tracking.status_rate_hz`, one
/// message per channel in use).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.ChannelStatus.v1")]
pub struct ChannelStatus {
    pub header: Header,
    /// Satellite: RINEX system letter (`b'G'`, `b'R'`) and number.
    pub system: u8,
    pub prn: u8,
    /// [`channel_state`] value.
    pub state: u8,
    /// [`channel_flags`] bits.
    pub flags: u8,
    /// Channel index in the receiver's bank.
    pub channel: u32,
    /// C/N0 estimate, dB-Hz.
    pub cn0_est_dbhz: f64,
    /// Carrier and code loop noise bandwidths in use, Hz.
    pub pll_bw_hz: f64,
    pub dll_bw_hz: f64,
    /// PLL discriminator output of the last interval, cycles.
    pub phase_residual_cyc: f64,
    /// Phase-lock indicator `cos 2 phi` of the last window.
    pub phase_lock_indicator: f64,
    /// Carrier Doppler estimate, Hz.
    pub doppler_hz: f64,
    /// Age of the aiding used in the last interval (interval middle minus the aiding's
    /// time of validity), s; 0 when unaided.
    pub aiding_age_s: f64,
}

/// The columns' order is not the struct's: `channel` before `state` and `flags`, as the
/// exports have always been written.
impl Describe for ChannelStatus {
    const FIELDS: &'static [Field<Self>] = &[
        field!(header).header(),
        field!(system, prn),
        field!(channel),
        field!(state).codes(&channel_state::TABLE),
        field!(flags).note("`channel_flags` bits"),
        field!(cn0_est_dbhz).unit("dbhz"),
        field!(pll_bw_hz).unit("hz"),
        field!(dll_bw_hz).unit("hz"),
        field!(phase_residual_cyc).unit("cyc"),
        field!(phase_lock_indicator),
        field!(doppler_hz).unit("hz"),
        field!(aiding_age_s).unit("s"),
    ];
}

/// [`TrackingEvent::kind`] values.
pub mod tracking_event_kind {
    /// A search found the signal; pull-in starts (`duration_s`: the search's time).
    pub const ACQUIRED: u8 = 1;
    /// Pull-in complete, tracking (`duration_s`: the pull-in's time).
    pub const TRACKING_STARTED: u8 = 2;
    /// Lock lost (`reason`: a [`loss_reason`](super::loss_reason) value).
    pub const LOSS_OF_LOCK: u8 = 3;
    /// Aided tracking engaged (the loop narrowed).
    pub const AIDING_ENGAGED: u8 = 4;
    /// Aided tracking left: back to unaided, still tracking (`reason`: an
    /// [`aiding_drop_reason`](super::aiding_drop_reason) value).
    pub const AIDING_DROPPED: u8 = 5;
    /// Simulation truth, not the receiver's knowledge: the channel's carrier slipped (its
    /// true phase error, averaged over 200 ms, moved by half a discriminator period or
    /// more; `duration_s` carries the signed size in cycles). Only simulated receivers emit
    /// it; experiments (J/S sweeps) count it as the tracking oracle's slip criterion.
    pub const TRUTH_SLIP: u8 = 6;

    /// The kinds' names.
    pub const TABLE: super::CodeTable = super::CodeTable {
        codes: &[
            (ACQUIRED as u32, "acquired"),
            (TRACKING_STARTED as u32, "tracking_started"),
            (LOSS_OF_LOCK as u32, "loss_of_lock"),
            (AIDING_ENGAGED as u32, "aiding_engaged"),
            (AIDING_DROPPED as u32, "aiding_dropped"),
            (TRUTH_SLIP as u32, "truth_slip"),
        ],
        unknown: "unknown",
    };
}

/// [`TrackingEvent::reason`] values for a loss of lock.
pub mod loss_reason {
    pub const LOW_CN0: u8 = 1;
    pub const PHASE_LOCK: u8 = 2;
    pub const CODE_LOCK: u8 = 3;
    pub const PULL_IN_TIMEOUT: u8 = 4;
    pub const OVERLAY_SYNC_FAILED: u8 = 5;

    /// The codes' names, as every display and file writes them (`other` for a code this
    /// version does not know).
    pub const TABLE: super::CodeTable = super::CodeTable {
        codes: &[
            (LOW_CN0 as u32, "low_cn0"),
            (PHASE_LOCK as u32, "phase_lock"),
            (CODE_LOCK as u32, "code_lock"),
            (PULL_IN_TIMEOUT as u32, "pull_in_timeout"),
            (OVERLAY_SYNC_FAILED as u32, "overlay_sync_failed"),
        ],
        unknown: "other",
    };

    /// The code's name ([`TABLE`]).
    pub fn name(code: u8) -> &'static str {
        TABLE.name(code.into())
    }
}

/// The satellite systems' codes on the wire (`system` of [`ChannelStatus`],
/// [`TrackingEvent`], [`SatObservation`]): the RINEX system letter.
pub mod sat_system {
    pub const GPS: u8 = b'G';
    pub const GLONASS: u8 = b'R';

    /// The systems' names.
    pub const TABLE: super::CodeTable = super::CodeTable {
        codes: &[(GPS as u32, "gps"), (GLONASS as u32, "glonass")],
        unknown: "unknown",
    };
}

/// A satellite's wire identity (system letter [`sat_system`] and number) as every display
/// and file writes it: `G05`, `R12`.
pub fn sat_label(system: u8, prn: u8) -> String {
    format!("{}{prn:02}", char::from(system))
}

/// [`TrackingEvent::reason`] values for a dropped aiding.
pub mod aiding_drop_reason {
    pub const MISSING: u8 = 1;
    pub const STALE: u8 = 2;
    pub const FLAGGED_BAD: u8 = 3;

    /// The codes' names (`other` for a code this version does not know).
    pub const TABLE: super::CodeTable = super::CodeTable {
        codes: &[
            (MISSING as u32, "missing"),
            (STALE as u32, "stale"),
            (FLAGGED_BAD as u32, "flagged_bad"),
        ],
        unknown: "other",
    };
}

/// [`TrackingEvent::search`] values (acquisitions).
pub mod search_kind {
    pub const NONE: u8 = 0;
    pub const COLD: u8 = 1;
    pub const REACQUISITION: u8 = 2;

    /// The values' names.
    pub const TABLE: super::CodeTable = super::CodeTable {
        codes: &[
            (NONE as u32, "none"),
            (COLD as u32, "cold"),
            (REACQUISITION as u32, "reacquisition"),
        ],
        unknown: "unknown",
    };
}

/// A typed event of one tracking channel (gnss-receiver), at the end of the correlation
/// interval it happened in.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.TrackingEvent.v1")]
pub struct TrackingEvent {
    pub header: Header,
    /// Satellite: RINEX system letter and number.
    pub system: u8,
    pub prn: u8,
    /// [`tracking_event_kind`] value.
    pub kind: u8,
    /// [`loss_reason`] or [`aiding_drop_reason`] value (0: none).
    pub reason: u8,
    /// [`search_kind`] value (acquisitions).
    pub search: u8,
    pub reserved: [u8; 3],
    /// C/N0 estimate at the event, dB-Hz.
    pub cn0_est_dbhz: f64,
    /// Search or pull-in time (see the kind), s; 0 otherwise.
    pub duration_s: f64,
}

impl Describe for TrackingEvent {
    const FIELDS: &'static [Field<Self>] = &[
        field!(header).header(),
        field!(system, prn),
        field!(kind).codes(&tracking_event_kind::TABLE),
        field!(reason).note("by `kind`: a `loss_reason` or an `aiding_drop_reason` (0: none)"),
        field!(search).codes(&search_kind::TABLE),
        field!(reserved).reserved(),
        field!(cn0_est_dbhz).unit("dbhz"),
        field!(duration_s).unit("s"),
    ];
}

/// A progress watermark: the publisher has completed everything with a time of validity
/// `<= completed_through_ns` (and will publish nothing older). `u64::MAX` means the
/// publisher's stream has ended. Used for lockstep synchronisation and flow control.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("navbox.Progress.v1")]
pub struct Progress {
    pub header: Header,
    pub completed_through_ns: ScenarioNs,
    /// 1 when the publisher has published all of its outputs (its streams have ended).
    pub outputs_complete: u32,
    /// 1 when the publisher has also consumed all of its inputs and is about to exit; its
    /// producers may then stop (a producer never exits while a consumer still reads).
    pub inputs_drained: u32,
}

impl Describe for Progress {
    const FIELDS: &'static [Field<Self>] = &[
        field!(header).header(),
        field!(completed_through_ns).unit("ns"),
        field!(outputs_complete),
        field!(inputs_drained),
    ];
}

impl Progress {
    pub const FINISHED: ScenarioNs = u64::MAX;
}

// ---------------------------------------------------------------------------------------
// Compile-time layout checks: a size change without a type_name bump is a silent
// incompatibility between processes, so sizes are pinned here.
// ---------------------------------------------------------------------------------------

const _: () = assert!(core::mem::size_of::<Header>() == 32);
const _: () = assert!(core::mem::size_of::<ImuSample>() == 96);
const _: () = assert!(core::mem::size_of::<GnssPvt>() == 296);
const _: () = assert!(core::mem::size_of::<Aiding>() == 200);
const _: () = assert!(core::mem::size_of::<NavSolution>() == 248);
const _: () = assert!(core::mem::size_of::<Health>() == 104);
const _: () = assert!(core::mem::size_of::<Progress>() == 48);
const _: () = assert!(core::mem::size_of::<SatObservation>() == 96);
const _: () = assert!(core::mem::size_of::<GnssObservables>() == 32 + 16 * 96 + 16);

/// Every message type: it has a header and a name for files.
pub trait Message:
    ZeroCopySend + Copy + Default + core::fmt::Debug + Serialize + for<'de> Deserialize<'de> + 'static
{
    /// The versioned type name (same as iceoryx2's).
    const TYPE_NAME: &'static str;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! impl_message {
    ($t:ty, $name:literal) => {
        impl Message for $t {
            const TYPE_NAME: &'static str = $name;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    };
}
impl_message!(ImuSample, "navbox.ImuSample.v1");
impl_message!(GnssPvt, "navbox.GnssPvt.v1");
impl_message!(Aiding, "navbox.Aiding.v1");
impl_message!(NavSolution, "navbox.NavSolution.v2");
impl_message!(Health, "navbox.Health.v1");
impl_message!(Progress, "navbox.Progress.v1");
impl_message!(ChannelStatus, "navbox.ChannelStatus.v1");
impl_message!(TrackingEvent, "navbox.TrackingEvent.v1");
impl_message!(GnssObservables, "navbox.GnssObservables.v1");

// ---------------------------------------------------------------------------------------
// Topics
// ---------------------------------------------------------------------------------------

/// A service name paired with its message type and its capacities. Publisher and subscriber
/// both open the service from this one constant, so they cannot disagree.
///
/// Every topic also has an event service of the same name (iceoryx2 keys services by name
/// *and* messaging pattern): publishers notify it after sending so a blocked subscriber wakes.
#[derive(Debug)]
pub struct Topic<T: Message> {
    /// Versioned iceoryx2 service name.
    pub service: &'static str,
    /// Short name used in files and `summary.json` (`messages.<key>`).
    pub key: &'static str,
    /// Per-subscriber queue length.
    pub subscriber_buffer: usize,
    /// Samples kept for late-joining subscribers.
    pub history: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Overwrite the oldest sample when a subscriber queue is full (never block the
    /// publisher). Lockstep flow control guarantees the queue never fills there; a
    /// sequence gap reveals any overwrite.
    pub safe_overflow: bool,
    _t: PhantomData<fn() -> T>,
}

impl<T: Message> Topic<T> {
    pub const fn new(
        service: &'static str,
        key: &'static str,
        subscriber_buffer: usize,
        max_publishers: usize,
        max_subscribers: usize,
    ) -> Self {
        Topic {
            service,
            key,
            subscriber_buffer,
            history: 0,
            max_publishers,
            max_subscribers,
            safe_overflow: true,
            _t: PhantomData,
        }
    }
}

/// IMU samples, 1 kHz, imu-frontend -> nav-computer. The queue holds the worst consumer stall
/// in real time (~1 s) and the lockstep look-ahead ([`LOCKSTEP_AHEAD_FRACTION_DEN`]).
pub const IMU: Topic<ImuSample> = Topic::new("navbox/v1/imu", "imu", 1024, 1, 4);
/// GNSS PVT, 10 Hz, gnss-receiver -> nav-computer.
pub const GNSS_PVT: Topic<GnssPvt> = Topic::new("navbox/v1/gnss/pvt", "gnss_pvt", 64, 1, 4);
/// Aiding, 100 Hz default, nav-computer -> gnss-receiver.
pub const AIDING: Topic<Aiding> = Topic::new("navbox/v1/nav/aiding", "aiding", 256, 1, 4);
/// Navigation solution, nav-computer -> anyone (monitors).
pub const NAV_SOLUTION: Topic<NavSolution> =
    Topic::new("navbox/v2/nav/solution", "nav_solution", 256, 1, 4);
/// Health of every process, 1 Hz.
pub const HEALTH: Topic<Health> = Topic::new("navbox/v1/health", "health", 64, 4, 4);
/// Per-channel tracking status, gnss-receiver -> anyone (monitors, recorder).
pub const GNSS_TRACKING: Topic<ChannelStatus> =
    Topic::new("navbox/v1/gnss/tracking", "gnss_tracking", 256, 1, 4);
/// Tracking events (acquisition, loss of lock, aiding engaged/dropped), gnss-receiver ->
/// anyone.
pub const GNSS_EVENTS: Topic<TrackingEvent> =
    Topic::new("navbox/v1/gnss/events", "gnss_events", 256, 1, 4);
/// Per-epoch observables, gnss-receiver -> nav-computer (published only by the receivers
/// that have them, `gnss.mode = "rinex"` or `"spp"`, and only when the nav computer may fuse
/// them: `nav.gnss_update` other than `"pvt"`).
pub const GNSS_OBSERVABLES: Topic<GnssObservables> =
    Topic::new("navbox/v1/gnss/observables", "gnss_observables", 64, 1, 4);
/// Progress watermark of the IMU front-end (read by the nav computer).
pub const PROGRESS_IMU: Topic<Progress> =
    Topic::new("navbox/v1/progress/imu", "progress_imu", 64, 1, 4);
/// Progress watermark of the nav computer (read by imu-frontend and gnss-receiver).
pub const PROGRESS_NAV: Topic<Progress> =
    Topic::new("navbox/v1/progress/nav", "progress_nav", 64, 1, 4);
/// Progress watermark of the receiver (read by nav-computer).
pub const PROGRESS_GNSS: Topic<Progress> =
    Topic::new("navbox/v1/progress/gnss", "progress_gnss", 64, 1, 4);

/// The progress topic of a process.
pub fn progress_topic(p: SourceId) -> Option<&'static Topic<Progress>> {
    match p {
        SourceId::ImuFrontend => Some(&PROGRESS_IMU),
        SourceId::GnssReceiver => Some(&PROGRESS_GNSS),
        SourceId::NavComputer => Some(&PROGRESS_NAV),
        SourceId::Launcher => None,
    }
}

// ---------------------------------------------------------------------------------------
// The system's wiring: which data topics exist, who produces and who consumes them.
// ---------------------------------------------------------------------------------------

/// A data topic (every topic but the progress watermarks), as a value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum TopicId {
    Imu,
    GnssPvt,
    Aiding,
    NavSolution,
    Health,
    GnssTracking,
    GnssEvents,
    GnssObservables,
}

impl TopicId {
    pub const ALL: [TopicId; 8] = [
        TopicId::Imu,
        TopicId::GnssPvt,
        TopicId::Aiding,
        TopicId::NavSolution,
        TopicId::Health,
        TopicId::GnssTracking,
        TopicId::GnssEvents,
        TopicId::GnssObservables,
    ];

    /// The short name used in files and `summary.json`.
    pub fn key(self) -> &'static str {
        match self {
            TopicId::Imu => IMU.key,
            TopicId::GnssPvt => GNSS_PVT.key,
            TopicId::Aiding => AIDING.key,
            TopicId::NavSolution => NAV_SOLUTION.key,
            TopicId::Health => HEALTH.key,
            TopicId::GnssTracking => GNSS_TRACKING.key,
            TopicId::GnssEvents => GNSS_EVENTS.key,
            TopicId::GnssObservables => GNSS_OBSERVABLES.key,
        }
    }

    /// The queue length of each subscriber, messages.
    pub fn subscriber_buffer(self) -> usize {
        match self {
            TopicId::Imu => IMU.subscriber_buffer,
            TopicId::GnssPvt => GNSS_PVT.subscriber_buffer,
            TopicId::Aiding => AIDING.subscriber_buffer,
            TopicId::NavSolution => NAV_SOLUTION.subscriber_buffer,
            TopicId::Health => HEALTH.subscriber_buffer,
            TopicId::GnssTracking => GNSS_TRACKING.subscriber_buffer,
            TopicId::GnssEvents => GNSS_EVENTS.subscriber_buffer,
            TopicId::GnssObservables => GNSS_OBSERVABLES.subscriber_buffer,
        }
    }

    /// The versioned type name of the topic's messages (what its recording holds).
    pub fn type_name(self) -> &'static str {
        match self {
            TopicId::Imu => ImuSample::TYPE_NAME,
            TopicId::GnssPvt => GnssPvt::TYPE_NAME,
            TopicId::Aiding => Aiding::TYPE_NAME,
            TopicId::NavSolution => NavSolution::TYPE_NAME,
            TopicId::Health => Health::TYPE_NAME,
            TopicId::GnssTracking => ChannelStatus::TYPE_NAME,
            TopicId::GnssEvents => TrackingEvent::TYPE_NAME,
            TopicId::GnssObservables => GnssObservables::TYPE_NAME,
        }
    }

    /// The one process that publishes the topic (`None`: every process publishes it).
    pub fn producer(self) -> Option<SourceId> {
        match self {
            TopicId::Imu => Some(SourceId::ImuFrontend),
            TopicId::GnssPvt
            | TopicId::GnssTracking
            | TopicId::GnssEvents
            | TopicId::GnssObservables => Some(SourceId::GnssReceiver),
            TopicId::Aiding | TopicId::NavSolution => Some(SourceId::NavComputer),
            TopicId::Health => None,
        }
    }

    /// The processes of the system that consume the topic (monitors and recorders outside
    /// the system are not listed: they take no part in flow control or shutdown).
    pub fn consumers(self) -> &'static [SourceId] {
        match self {
            TopicId::Imu | TopicId::GnssPvt | TopicId::GnssObservables => &[SourceId::NavComputer],
            TopicId::Aiding => &[SourceId::GnssReceiver],
            TopicId::NavSolution
            | TopicId::Health
            | TopicId::GnssTracking
            | TopicId::GnssEvents => &[],
        }
    }
}

/// Any data message, tagged by its topic (what a runner routes between services).
// The observables (1.6 kB) make every Msg that large: a Msg is Copy and moves through the
// in-process queues by value; boxing would lose Copy for every topic. The copy is a few
// hundred ns per message, far below a step.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Msg {
    Imu(ImuSample),
    GnssPvt(GnssPvt),
    Aiding(Aiding),
    NavSolution(NavSolution),
    Health(Health),
    GnssTracking(ChannelStatus),
    GnssEvents(TrackingEvent),
    GnssObservables(GnssObservables),
}

macro_rules! msg_dispatch {
    ($self:expr, $m:ident => $e:expr) => {
        match $self {
            Msg::Imu($m) => $e,
            Msg::GnssPvt($m) => $e,
            Msg::Aiding($m) => $e,
            Msg::NavSolution($m) => $e,
            Msg::Health($m) => $e,
            Msg::GnssTracking($m) => $e,
            Msg::GnssEvents($m) => $e,
            Msg::GnssObservables($m) => $e,
        }
    };
}

impl Msg {
    pub fn topic(&self) -> TopicId {
        match self {
            Msg::Imu(_) => TopicId::Imu,
            Msg::GnssPvt(_) => TopicId::GnssPvt,
            Msg::Aiding(_) => TopicId::Aiding,
            Msg::NavSolution(_) => TopicId::NavSolution,
            Msg::Health(_) => TopicId::Health,
            Msg::GnssTracking(_) => TopicId::GnssTracking,
            Msg::GnssEvents(_) => TopicId::GnssEvents,
            Msg::GnssObservables(_) => TopicId::GnssObservables,
        }
    }
    pub fn header(&self) -> &Header {
        msg_dispatch!(self, m => &m.header)
    }
    pub fn header_mut(&mut self) -> &mut Header {
        msg_dispatch!(self, m => &mut m.header)
    }
    /// Every floating-point field of the content is finite.
    pub fn is_finite(&self) -> bool {
        msg_dispatch!(self, m => m.is_finite())
    }
    /// The versioned type name of the content.
    pub fn type_name(&self) -> &'static str {
        fn name<T: Message>(_: &T) -> &'static str {
            T::TYPE_NAME
        }
        let n = msg_dispatch!(self, m => name(m));
        debug_assert_eq!(n, self.topic().type_name());
        n
    }
}

/// A message type taken back out of a [`Msg`].
pub trait FromMsg: Sized {
    /// The message, if `m` holds one of this type.
    fn from_msg(m: &Msg) -> Option<Self>;
}

macro_rules! impl_msg_conversions {
    ($t:ident, $variant:ident) => {
        impl From<$t> for Msg {
            fn from(m: $t) -> Msg {
                Msg::$variant(m)
            }
        }
        impl FromMsg for $t {
            fn from_msg(m: &Msg) -> Option<Self> {
                match m {
                    Msg::$variant(x) => Some(*x),
                    _ => None,
                }
            }
        }
    };
}
impl_msg_conversions!(ImuSample, Imu);
impl_msg_conversions!(GnssPvt, GnssPvt);
impl_msg_conversions!(Aiding, Aiding);
impl_msg_conversions!(NavSolution, NavSolution);
impl_msg_conversions!(Health, Health);
impl_msg_conversions!(ChannelStatus, GnssTracking);
impl_msg_conversions!(TrackingEvent, GnssEvents);
impl_msg_conversions!(GnssObservables, GnssObservables);

fn all_finite<'a>(v: impl IntoIterator<Item = &'a f64>) -> bool {
    v.into_iter().all(|x| x.is_finite())
}

impl ImuSample {
    pub fn is_finite(&self) -> bool {
        all_finite(
            self.delta_angle_body_rad
                .iter()
                .chain(&self.delta_velocity_body_mps),
        )
    }
}
impl GnssPvt {
    pub fn is_finite(&self) -> bool {
        all_finite(
            self.pos_ecef_m
                .iter()
                .chain(&self.vel_ecef_mps)
                .chain(&self.pos_cov_ecef_m2)
                .chain(&self.vel_cov_ecef_m2ps2)
                .chain([
                    &self.clock_bias_s,
                    &self.clock_drift_s_per_s,
                    &self.clock_bias_var_s2,
                    &self.clock_drift_var_s2_per_s2,
                    &self.gps_tow_s,
                ]),
        ) && [self.pdop, self.hdop, self.vdop]
            .iter()
            .all(|x| x.is_finite())
    }
}
impl ChannelStatus {
    pub fn is_finite(&self) -> bool {
        all_finite([
            &self.cn0_est_dbhz,
            &self.pll_bw_hz,
            &self.dll_bw_hz,
            &self.phase_residual_cyc,
            &self.phase_lock_indicator,
            &self.doppler_hz,
            &self.aiding_age_s,
        ])
    }
}
impl TrackingEvent {
    pub fn is_finite(&self) -> bool {
        all_finite([&self.cn0_est_dbhz, &self.duration_s])
    }
}
impl GnssObservables {
    pub fn is_finite(&self) -> bool {
        self.gps_tow_s.is_finite()
            && self.satellites().iter().all(|s| {
                all_finite(s.sat_pos_ecef_m.iter().chain(&s.sat_vel_ecef_mps).chain([
                    &s.pseudorange_m,
                    &s.pseudorange_sigma_m,
                    &s.range_rate_mps,
                    &s.range_rate_sigma_mps,
                    &s.elevation_rad,
                ]))
            })
    }
}
impl Aiding {
    pub fn is_finite(&self) -> bool {
        all_finite(
            self.pos_ecef_m
                .iter()
                .chain(&self.vel_ecef_mps)
                .chain(&self.acc_ecef_mps2)
                .chain(&self.jerk_ecef_mps3)
                .chain(&self.pos_var_ecef_m2)
                .chain(&self.vel_var_ecef_m2ps2),
        )
    }
}
impl NavSolution {
    pub fn is_finite(&self) -> bool {
        all_finite(
            self.pos_ecef_m
                .iter()
                .chain(&self.vel_ecef_mps)
                .chain(&self.q_body_to_ecef)
                .chain(&self.pos_var_ecef_m2)
                .chain(&self.vel_var_ecef_m2ps2)
                .chain(&self.att_var_ecef_rad2)
                .chain(&self.gyro_bias_body_radps)
                .chain(&self.accel_bias_body_mps2),
        )
    }
}
impl Health {
    pub fn is_finite(&self) -> bool {
        self.cpu_s.is_finite()
    }
}

/// In lockstep a producer runs at most this fraction of a consumer's queue ahead of the
/// consumer's watermark, so no queue can overflow (e.g. the IMU front-end stays at most 512
/// samples ahead of the nav computer).
pub const LOCKSTEP_AHEAD_FRACTION_DEN: usize = 2;

#[cfg(test)]
mod tests {
    use super::*;

    fn type_name_of<T: ZeroCopySend>() -> &'static str {
        // SAFETY-free: type_name is an unsafe fn only because implementors promise
        // uniqueness; calling it has no preconditions.
        #[allow(unsafe_code)]
        unsafe {
            <T as ZeroCopySend>::type_name()
        }
    }

    #[test]
    fn type_names_match_message_trait_and_are_versioned() {
        fn check<T: Message>() {
            assert_eq!(type_name_of::<T>(), T::TYPE_NAME);
            assert!(T::TYPE_NAME.starts_with("navbox."));
            assert!(T::TYPE_NAME.contains(".v"));
        }
        check::<ImuSample>();
        check::<GnssPvt>();
        check::<Aiding>();
        check::<NavSolution>();
        check::<Health>();
        check::<Progress>();
        check::<GnssObservables>();
    }

    #[test]
    fn service_names_are_versioned_and_unique() {
        let names = [
            IMU.service,
            GNSS_PVT.service,
            AIDING.service,
            NAV_SOLUTION.service,
            HEALTH.service,
            PROGRESS_IMU.service,
            PROGRESS_NAV.service,
            PROGRESS_GNSS.service,
        ];
        for (i, a) in names.iter().enumerate() {
            assert!(a.starts_with("navbox/v"), "{a}");
            for b in &names[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }

    #[test]
    fn the_wiring_is_consistent() {
        for t in TopicId::ALL {
            for c in t.consumers() {
                assert_ne!(Some(*c), t.producer(), "{t:?} consumed by its producer");
            }
        }
        let mut m = Msg::from(ImuSample::default());
        m.header_mut().t_valid_ns = 7;
        assert_eq!(m.header().t_valid_ns, 7);
        assert_eq!(m.topic().key(), "imu");
        assert!(m.is_finite());
        if let Msg::Imu(s) = &mut m {
            s.delta_angle_body_rad[1] = f64::NAN;
        }
        assert!(!m.is_finite());
    }

    #[test]
    fn source_ids_round_trip() {
        for s in SourceId::ALL {
            assert_eq!(SourceId::from_u32(s as u32), Some(s));
        }
        assert_eq!(SourceId::from_u32(99), None);
    }

    /// Every loss-of-lock code has its own name, and an unknown one reads `other`; the
    /// satellite label is the system letter and a two-digit number.
    #[test]
    fn wire_codes_decode_to_names_once() {
        use std::collections::BTreeSet;
        let codes = [
            loss_reason::LOW_CN0,
            loss_reason::PHASE_LOCK,
            loss_reason::CODE_LOCK,
            loss_reason::PULL_IN_TIMEOUT,
            loss_reason::OVERLAY_SYNC_FAILED,
        ];
        let names: BTreeSet<&str> = codes.iter().map(|&c| loss_reason::name(c)).collect();
        assert_eq!(names.len(), codes.len());
        assert!(!names.contains("other"));
        assert_eq!(loss_reason::name(200), "other");
        assert_eq!(sat_label(b'G', 5), "G05");
        assert_eq!(sat_label(b'R', 12), "R12");
    }
}
