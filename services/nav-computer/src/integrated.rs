//! Integrated navigation around the 27-state EKF ([`crate::ekf`]): initialisation (eq. 11),
//! the separate position loop, integrity control, lever-arm compensation and fusion of GNSS
//! at its time of validity (processing-delay compensation).
//!
//! * **Initialisation.** Until the first valid PVT the state is predicted by the strapdown
//!   from the scenario's initial state. At the first valid PVT the filter starts (eq. 11):
//!   V from the GNSS velocity, X from the GNSS position (both moved from the antenna to the
//!   IMU), q from the current attitude with the configured alignment uncertainty.
//! * **Position loop** (the paper's separate loop): X is propagated by the mechanization from
//!   the EKF's V; a 3x3 covariance `P_x` grows by `P_vv dt^2 + q_x dt` and a GNSS position
//!   corrects X with gain `K = P_x (P_x + R_X)^-1`. It feeds the gravity model (so the vertical
//!   channel is not unstable while GNSS is available) and the aiding geometry. Simplification:
//!   no X-V cross-covariance is kept (position is not in the EKF state, as in the paper).
//! * **Integrity.** Each GNSS velocity is tested by the EKF's chi-square gate and each GNSS
//!   position by the same test on the position-loop innovation (3 dof, `nis_threshold`);
//!   failures are rejected, counted and never touch the state.
//! * **Lever arm** `l` (body axes, antenna relative to the IMU): the PVT is of the antenna, so
//!   the IMU position is `X_ant - C l` and velocity `V_ant - C (w_eb x l)`, with `w_eb` from
//!   the compensated gyro increments minus Earth rate.
//! * **Time of validity.** The filter keeps a snapshot after every covariance propagation
//!   on the grid of `covariance_every_n` IMU samples, and the raw IMU increments of the last
//!   `history_s`; a PVT with epoch `e` is fused on the latest snapshot at or before `e`: the
//!   samples from the snapshot to `e` are predicted again (none when `e` is on the grid), the
//!   PVT fused, and the samples since `e` predicted again. So the GNSS rate need not align
//!   with the covariance grid, only with the IMU samples (the scenario checks that). A PVT
//!   older than the history, or whose epoch is not an IMU sample time, is fused at arrival
//!   and counted (`fused_late`). With `delay_compensation = false` every PVT is fused at
//!   arrival as if it were valid now (the naive scheme, for comparison).

use crate::ekf::{
    Ekf, EkfConfig, EkfInitialSigmas, EkfSettings, InitialSigmaSettings, UpdateStatus,
};
use crate::strapdown::{GravityHeight, ImuIncrement, NavState, Strapdown, StrapdownConfig};
use nalgebra::{Cholesky, Matrix3, Vector3};
use navbox_common::config::ConfigError;
use navbox_common::earth::omega_ie_ecef;
use navbox_common::imu_grade::ImuStats;
use navbox_protocol::GnssPvt;
use serde::{Deserialize, Serialize};

/// `[nav.integration]` as the scenario writes it. The filter's two sub-sections hold
/// optional values whose defaults follow the IMU (`[imu]`); [`IntegrationConfig::resolve`]
/// turns the section into the [`ResolvedIntegration`] the nav computer runs with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IntegrationConfig {
    pub ekf: EkfSettings,
    pub initial_sigmas: InitialSigmaSettings,
    /// GNSS antenna relative to the IMU, body axes, m (what the nav computer assumes).
    pub lever_arm_body_m: [f64; 3],
    /// Fuse each PVT at its time of validity (true) or at arrival (false, naive).
    pub delay_compensation: bool,
    /// How far back PVTs can be fused at their time of validity, s.
    pub history_s: f64,
    /// Position-loop process noise, m^2/s.
    pub pos_loop_q_m2ps: f64,
    /// Use GNSS positions in the position loop.
    pub position_updates: bool,
    /// Seconds without a valid PVT after which the mode is "GNSS outage".
    pub outage_after_s: f64,
    /// The position loop restarts from the GNSS fix when every fix has failed its
    /// chi-square test for this long, s (a loop that has diverged never recovers by itself;
    /// longer than any fault it should ride out, e.g. the 1 s jump of `gnss-jump`).
    pub pos_loop_reset_after_s: f64,
    /// Static coarse alignment at the start (vehicle at rest), s; 0 = take the scenario's
    /// initial attitude. Levelling from the mean specific force, gyrocompassing from the mean
    /// angular rate; expected accuracy: level ~ accel bias / g (1e-4 g: 0.34 arcmin), heading
    /// ~ east gyro bias / (omega_ie cos lat) (0.1 deg/h at 55.75 deg: ~40 arcmin) plus the
    /// noise averaged over the window.
    pub alignment_s: f64,
    /// The aiding sent to the receiver is flagged valid only after the filter has run
    /// integrated this long, s: the receiver's 1 Hz loops need the INS acceleration to a
    /// few mm/s^2 (tracking-oracle trap 2), which takes the EKF tens of seconds from its
    /// start (measured on the default run: 0.12 m/s^2 in the first 5 s, 0.01 after 30 s).
    /// The filter's own covariance cannot gate it: it is conservative by a factor of tens
    /// in attitude.
    pub aiding_settle_s: f64,
    /// ... and no longer than this into a GNSS outage, s (the free INS drifts off the
    /// loop's budget; the receiver then widens to unaided and reacquires).
    pub aiding_max_outage_s: f64,
}

impl Default for IntegrationConfig {
    fn default() -> Self {
        IntegrationConfig {
            ekf: EkfSettings::default(),
            initial_sigmas: InitialSigmaSettings::default(),
            lever_arm_body_m: [0.0; 3],
            delay_compensation: true,
            history_s: 0.5,
            pos_loop_q_m2ps: 1e-4,
            position_updates: true,
            outage_after_s: 1.0,
            pos_loop_reset_after_s: 5.0,
            alignment_s: 0.0,
            aiding_settle_s: 30.0,
            aiding_max_outage_s: 10.0,
        }
    }
}

/// The integration settings the nav computer runs with: [`IntegrationConfig`] with the
/// filter's configuration and initial sigmas resolved against the IMU's statistics. The
/// other fields are the scenario's, copied once by [`IntegrationConfig::resolve`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResolvedIntegration {
    pub ekf: EkfConfig,
    pub initial_sigmas: EkfInitialSigmas,
    /// See [`IntegrationConfig`] for these.
    pub lever_arm_body_m: [f64; 3],
    pub delay_compensation: bool,
    pub history_s: f64,
    pub pos_loop_q_m2ps: f64,
    pub position_updates: bool,
    pub outage_after_s: f64,
    pub pos_loop_reset_after_s: f64,
    pub alignment_s: f64,
    pub aiding_settle_s: f64,
    pub aiding_max_outage_s: f64,
}

impl IntegrationConfig {
    /// Validates the section and resolves the filter's defaults from `imu` (the statistics
    /// of the IMU declared in `[imu]`, noise per sample at `imu.rate_hz`). Errors name
    /// `nav.integration.<key>`, `nav.integration.ekf.<key>` or
    /// `nav.integration.initial_sigmas.<key>`.
    pub fn resolve(&self, imu: &ImuStats) -> Result<ResolvedIntegration, ConfigError> {
        let ekf = self.ekf.resolve(imu)?;
        let initial_sigmas = self.initial_sigmas.resolve(imu)?;
        let k = |s: &str| format!("nav.integration.{s}");
        if self
            .lever_arm_body_m
            .iter()
            .any(|v| !v.is_finite() || v.abs() > 100.0)
        {
            return Err(ConfigError::key(
                k("lever_arm_body_m"),
                "each component must be finite and within 100 m",
            ));
        }
        if !(self.history_s.is_finite() && (0.0..=5.0).contains(&self.history_s)) {
            return Err(ConfigError::key(k("history_s"), "must be in [0, 5] s"));
        }
        if !(self.pos_loop_q_m2ps.is_finite() && self.pos_loop_q_m2ps >= 0.0) {
            return Err(ConfigError::key(
                k("pos_loop_q_m2ps"),
                "must be finite and >= 0",
            ));
        }
        if !(self.alignment_s.is_finite() && (0.0..=3600.0).contains(&self.alignment_s)) {
            return Err(ConfigError::key(k("alignment_s"), "must be in [0, 3600] s"));
        }
        for (key, v) in [
            ("aiding_settle_s", self.aiding_settle_s),
            ("aiding_max_outage_s", self.aiding_max_outage_s),
        ] {
            if !(v.is_finite() && (0.0..=3600.0).contains(&v)) {
                return Err(ConfigError::key(k(key), "must be in [0, 3600] s"));
            }
        }
        if !(self.outage_after_s.is_finite() && self.outage_after_s > 0.0) {
            return Err(ConfigError::key(k("outage_after_s"), "must be > 0"));
        }
        if !(self.pos_loop_reset_after_s.is_finite() && self.pos_loop_reset_after_s > 0.0) {
            return Err(ConfigError::key(k("pos_loop_reset_after_s"), "must be > 0"));
        }
        Ok(ResolvedIntegration {
            ekf,
            initial_sigmas,
            lever_arm_body_m: self.lever_arm_body_m,
            delay_compensation: self.delay_compensation,
            history_s: self.history_s,
            pos_loop_q_m2ps: self.pos_loop_q_m2ps,
            position_updates: self.position_updates,
            outage_after_s: self.outage_after_s,
            pos_loop_reset_after_s: self.pos_loop_reset_after_s,
            alignment_s: self.alignment_s,
            aiding_settle_s: self.aiding_settle_s,
            aiding_max_outage_s: self.aiding_max_outage_s,
        })
    }
}

/// Counters of the integration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegrationStats {
    pub vel_updates: u64,
    pub vel_rejected_chi2: u64,
    pub pos_updates: u64,
    pub pos_rejected_chi2: u64,
    /// Position-loop restarts from the GNSS fix after `pos_loop_reset_after_s` of rejections.
    pub pos_resets: u64,
    pub fused_at_validity: u64,
    pub fused_late: u64,
    /// Sum of the NIS of accepted velocity updates (mean = sum / vel_updates).
    pub vel_nis_sum: f64,
}

#[derive(Clone)]
struct Snapshot {
    t_ns: u64,
    ekf: Ekf,
    pos_cov: Matrix3<f64>,
    pos_vel_cov: Matrix3<f64>,
    pos_rejected_since_ns: Option<u64>,
    omega_eb_body: Vector3<f64>,
}

#[derive(Clone, Copy)]
struct ImuRecord {
    t_ns: u64,
    inc: ImuIncrement,
    /// The state after this sample (used to start the filter at a PVT's epoch).
    state_after: NavState,
}

enum Phase {
    /// Static coarse alignment: averaging the increments at rest until `until_ns`.
    Aligning {
        sum_dtheta: Vector3<f64>,
        sum_dv: Vector3<f64>,
        until_ns: u64,
    },
    /// Before the first valid PVT: the strapdown alone.
    Waiting(Strapdown),
    Running(Box<Ekf>),
}

/// The integrated navigation block.
pub struct IntegratedNav {
    cfg: ResolvedIntegration,
    phase: Phase,
    pos_cov: Matrix3<f64>,
    /// Cross-covariance of the position-loop error with the EKF's velocity error,
    /// `E[dx dv^T]`: a velocity error integrates coherently into position (`T^2` growth over
    /// an outage), which `P_vv dt^2` per step alone would miss by the factor `T / dt`.
    pos_vel_cov: Matrix3<f64>,
    /// Epoch of the first of the current run of rejected position fixes.
    pos_rejected_since_ns: Option<u64>,
    /// Last compensated body rate relative to the Earth, rad/s (for the lever-arm velocity).
    omega_eb_body: Vector3<f64>,
    snapshots: Vec<Snapshot>,
    imu_ring: Vec<ImuRecord>,
    imu_head: usize,
    imu_len: usize,
    last_t_ns: u64,
    last_valid_gnss_ns: Option<u64>,
    /// Snapshot period (one covariance block), ns.
    snap_period_ns: u64,
    initial: NavState,
    strapdown_cfg: StrapdownConfig,
    /// End of the alignment (PVTs before it are not used to start the filter).
    aligned_at_ns: u64,
    /// When the filter first started running, ns.
    running_since_ns: Option<u64>,
    /// Least velocity sigma the filter starts with, m/s (0: the fix's own; see
    /// [`IntegratedNav::confirm_first_fix`]).
    start_vel_sigma_floor_mps: f64,
    /// Re-initialisation: start only on a fix the INS confirms; the previous candidate.
    confirm_first_fix: bool,
    candidate: Option<StartCandidate>,
    /// Fixes not taken to start the filter because the INS did not confirm them.
    pub start_fixes_unconfirmed: u64,
    pub stats: IntegrationStats,
}

/// A fix a re-initialisation may start on, waiting for the next one to confirm it.
#[derive(Debug, Clone, Copy)]
struct StartCandidate {
    epoch_ns: u64,
    gnss_vel_ecef_mps: Vector3<f64>,
    gnss_vel_cov_ecef_m2ps2: Matrix3<f64>,
    /// The strapdown's velocity at the epoch.
    ins_vel_ecef_mps: Vector3<f64>,
}

/// Chi-square bound (3 degrees of freedom, 99.9 %) of the start-fix confirmation.
const CONFIRM_CHI2: f64 = 16.27;
/// Velocity noise added to each fix's own in the confirmation, m/s: receivers under-report
/// their velocity noise when their loops run unaided (seen: 0.07 m/s reported, 0.1-0.2 m/s
/// real).
const CONFIRM_VEL_FLOOR_MPS: f64 = 0.1;

fn lever(cfg: &ResolvedIntegration) -> Vector3<f64> {
    Vector3::from(cfg.lever_arm_body_m)
}

impl IntegratedNav {
    /// `imu_rate_hz`: the IMU's sample rate (`imu.rate_hz`), for the history buffer and the
    /// snapshot grid (every `covariance_every_n` sample periods, the periods as the IMU
    /// front-end stamps them: `round(1e9 / rate)` ns).
    pub fn new(
        cfg: &ResolvedIntegration,
        initial: NavState,
        strapdown: StrapdownConfig,
        imu_rate_hz: f64,
    ) -> Self {
        let n_imu = ((cfg.history_s * imu_rate_hz).ceil() as usize).max(1) + 2;
        let n_snap = n_imu / cfg.ekf.covariance_every_n.max(1) as usize + 2;
        let imu_period_ns = ((1e9 / imu_rate_hz).round() as u64).max(1);
        IntegratedNav {
            cfg: *cfg,
            phase: if cfg.alignment_s > 0.0 {
                Phase::Aligning {
                    sum_dtheta: Vector3::zeros(),
                    sum_dv: Vector3::zeros(),
                    until_ns: (cfg.alignment_s * 1e9).round() as u64,
                }
            } else {
                Phase::Waiting(Strapdown::new(initial, strapdown))
            },
            pos_cov: Matrix3::zeros(),
            pos_vel_cov: Matrix3::zeros(),
            pos_rejected_since_ns: None,
            omega_eb_body: Vector3::zeros(),
            snapshots: Vec::with_capacity(n_snap),
            imu_ring: vec![
                ImuRecord {
                    t_ns: 0,
                    inc: ImuIncrement {
                        delta_angle_body_rad: Vector3::zeros(),
                        delta_velocity_body_mps: Vector3::zeros(),
                        dt_s: 0.0
                    },
                    state_after: initial,
                };
                n_imu
            ],
            imu_head: 0,
            imu_len: 0,
            last_t_ns: 0,
            last_valid_gnss_ns: None,
            snap_period_ns: cfg.ekf.covariance_every_n.max(1) as u64 * imu_period_ns,
            initial,
            strapdown_cfg: strapdown,
            aligned_at_ns: (cfg.alignment_s * 1e9).round() as u64,
            running_since_ns: None,
            start_vel_sigma_floor_mps: 0.0,
            confirm_first_fix: false,
            candidate: None,
            start_fixes_unconfirmed: 0,
            stats: IntegrationStats::default(),
        }
    }

    /// A re-initialisation (a restart into a running system): the filter starts only on a
    /// fix the INS confirms, and with at least `vel_sigma_mps` of velocity uncertainty.
    /// The receiver the fixes come from is itself in a transition then (its aided loops
    /// lost their aiding when the nav computer went, and widened), which shows as fixes a
    /// few m/s off with their usual small covariance; started on one, the filter would
    /// reject every later, good fix. Confirmed: the velocity change between two
    /// consecutive fixes matches the strapdown's over the same epochs (chi-square, 3 dof,
    /// 99.9 %), which a transient does not. A start at scenario time 0 is unchanged.
    pub fn confirm_first_fix(&mut self, vel_sigma_mps: f64) {
        self.confirm_first_fix = true;
        self.start_vel_sigma_floor_mps = vel_sigma_mps;
    }

    /// Re-initialisation: is the fix of epoch `e` (INS state `st` there) confirmed by the
    /// previous one? Keeps it as the next candidate either way.
    fn confirmed(&mut self, e: u64, p: &GnssPvt, st: &NavState) -> bool {
        let v_g = Vector3::from(p.vel_ecef_mps);
        let r_v = Matrix3::from_row_slice(&p.vel_cov_ecef_m2ps2);
        let prev = self.candidate.replace(StartCandidate {
            epoch_ns: e,
            gnss_vel_ecef_mps: v_g,
            gnss_vel_cov_ecef_m2ps2: r_v,
            ins_vel_ecef_mps: st.vel_ecef_mps,
        });
        let ok = prev.is_some_and(|c1| {
            let d = (v_g - c1.gnss_vel_ecef_mps) - (st.vel_ecef_mps - c1.ins_vel_ecef_mps);
            let floor = 2.0 * CONFIRM_VEL_FLOOR_MPS * CONFIRM_VEL_FLOOR_MPS;
            let s = r_v + c1.gnss_vel_cov_ecef_m2ps2 + Matrix3::identity() * floor;
            e > c1.epoch_ns
                && Cholesky::new((s + s.transpose()) * 0.5)
                    .is_some_and(|c| d.dot(&c.solve(&d)) < CONFIRM_CHI2)
        });
        if !ok {
            self.start_fixes_unconfirmed += 1;
        }
        ok
    }

    pub fn state(&self) -> &NavState {
        match &self.phase {
            Phase::Aligning { .. } => &self.initial,
            Phase::Waiting(s) => s.state(),
            Phase::Running(e) => e.state(),
        }
    }

    pub fn ekf(&self) -> Option<&Ekf> {
        match &self.phase {
            Phase::Running(e) => Some(e),
            Phase::Waiting(_) | Phase::Aligning { .. } => None,
        }
    }

    pub fn position_covariance(&self) -> Matrix3<f64> {
        self.pos_cov
    }

    pub fn running(&self) -> bool {
        matches!(self.phase, Phase::Running(_))
    }

    /// The aiding is good enough for the receiver's aided loops: running for
    /// `aiding_settle_s`, and not more than `aiding_max_outage_s` without a valid PVT.
    pub fn aiding_ready(&self) -> bool {
        let ns = |s: f64| (s * 1e9) as u64;
        self.running()
            && self
                .running_since_ns
                .is_some_and(|t0| self.last_t_ns >= t0 + ns(self.cfg.aiding_settle_s))
            && self
                .last_valid_gnss_ns
                .is_some_and(|t| self.last_t_ns <= t + ns(self.cfg.aiding_max_outage_s))
    }

    /// In outage: running, and no valid PVT for `outage_after_s`.
    pub fn in_outage(&self) -> bool {
        self.running()
            && self
                .last_valid_gnss_ns
                .is_none_or(|t| self.last_t_ns > t + (self.cfg.outage_after_s * 1e9) as u64)
    }

    pub fn acceleration_ecef_mps2(&self) -> Vector3<f64> {
        match &self.phase {
            Phase::Aligning { .. } => Vector3::zeros(),
            Phase::Waiting(s) => s.acceleration_ecef_mps2(),
            Phase::Running(e) => e.acceleration_ecef_mps2(),
        }
    }

    /// Antenna position and velocity (ECEF) from the IMU state.
    pub fn antenna_kinematics(&self) -> (Vector3<f64>, Vector3<f64>) {
        let s = self.state();
        let l = lever(&self.cfg);
        let c = s.q_body_to_ecef;
        (
            s.pos_ecef_m + c * l,
            s.vel_ecef_mps + c * self.omega_eb_body.cross(&l),
        )
    }

    fn step(&mut self, t_ns: u64, inc: &ImuIncrement) {
        let omega_e_body = |q: &nalgebra::UnitQuaternion<f64>| q.inverse() * omega_ie_ecef();
        match &mut self.phase {
            Phase::Aligning {
                sum_dtheta,
                sum_dv,
                until_ns,
            } => {
                *sum_dtheta += inc.delta_angle_body_rad;
                *sum_dv += inc.delta_velocity_body_mps;
                if t_ns >= *until_ns {
                    let q = coarse_alignment(&self.initial.pos_ecef_m, sum_dtheta, sum_dv);
                    let st = NavState {
                        pos_ecef_m: self.initial.pos_ecef_m,
                        vel_ecef_mps: Vector3::zeros(),
                        q_body_to_ecef: q,
                    };
                    self.phase = Phase::Waiting(Strapdown::new(st, self.strapdown_cfg));
                    self.aligned_at_ns = t_ns;
                }
            }
            Phase::Waiting(s) => {
                s.predict(inc, GravityHeight::Ins);
                if inc.dt_s > 0.0 {
                    self.omega_eb_body = inc.delta_angle_body_rad / inc.dt_s
                        - omega_e_body(&s.state().q_body_to_ecef);
                }
            }
            Phase::Running(e) => {
                let c = e.compensate(inc);
                e.predict(inc, GravityHeight::Ins);
                if inc.dt_s > 0.0 {
                    self.omega_eb_body =
                        c.delta_angle_body_rad / inc.dt_s - omega_e_body(&e.state().q_body_to_ecef);
                }
                // Position loop: dx' = dx + dv dt, with the X-V cross-covariance.
                let dt = inc.dt_s;
                let pvv = e.velocity_covariance();
                let pxv = self.pos_vel_cov;
                self.pos_cov += (pxv + pxv.transpose()) * dt
                    + pvv * (dt * dt)
                    + Matrix3::identity() * (self.cfg.pos_loop_q_m2ps * dt);
                self.pos_vel_cov += pvv * dt;
                if self.cfg.delay_compensation && t_ns.is_multiple_of(self.snap_period_ns) {
                    // A clean snapshot on the grid: a PVT rolls back to the latest one at or
                    // before its epoch.
                    e.propagate_covariance();
                    self.push_snapshot(t_ns);
                }
            }
        }
        self.last_t_ns = t_ns;
    }

    fn push_snapshot(&mut self, t_ns: u64) {
        let Phase::Running(e) = &self.phase else {
            return;
        };
        let keep_ns = (self.cfg.history_s * 1e9) as u64;
        // Drop snapshots older than the history (oldest first), then append (reusing slots).
        let oldest_ok = t_ns.saturating_sub(keep_ns);
        let drop_n = self
            .snapshots
            .iter()
            .take_while(|s| s.t_ns < oldest_ok)
            .count();
        if drop_n > 0 {
            self.snapshots.drain(..drop_n);
        }
        if self.snapshots.len() == self.snapshots.capacity() {
            self.snapshots.remove(0);
        }
        self.snapshots.push(Snapshot {
            t_ns,
            ekf: (**e).clone(),
            pos_cov: self.pos_cov,
            pos_vel_cov: self.pos_vel_cov,
            pos_rejected_since_ns: self.pos_rejected_since_ns,
            omega_eb_body: self.omega_eb_body,
        });
    }

    /// One IMU sample (raw increments, already validated), time of validity `t_ns`.
    pub fn on_imu(&mut self, t_ns: u64, inc: &ImuIncrement) {
        self.step(t_ns, inc);
        let n = self.imu_ring.len();
        self.imu_ring[self.imu_head] = ImuRecord {
            t_ns,
            inc: *inc,
            state_after: *self.state(),
        };
        self.imu_head = (self.imu_head + 1) % n;
        self.imu_len = (self.imu_len + 1).min(n);
    }

    /// The recorded state at time `t` (the initial state for t = 0), if still in the history.
    fn state_at(&self, t: u64) -> Option<NavState> {
        if t == 0 {
            return Some(self.initial);
        }
        let n = self.imu_ring.len();
        (0..self.imu_len)
            .map(|k| self.imu_ring[(self.imu_head + n - 1 - k) % n])
            .find(|r| r.t_ns == t)
            .map(|r| r.state_after)
    }

    /// A valid GNSS PVT (antenna, epoch `p.header.t_valid_ns`), arrived now.
    pub fn on_gnss(&mut self, p: &GnssPvt) {
        let e = p.header.t_valid_ns;
        self.last_valid_gnss_ns = Some(self.last_valid_gnss_ns.map_or(e, |t| t.max(e)));
        if matches!(self.phase, Phase::Aligning { .. }) {
            return;
        }
        if let Phase::Waiting(s) = &self.phase {
            if e < self.aligned_at_ns {
                return;
            }
            // Eq. (11): start the filter at the PVT's epoch from the GNSS fix and the attitude
            // of that epoch, then predict forward through the samples since.
            let now = self.last_t_ns;
            let Some(st) = self
                .state_at(e)
                .or(if e >= now { Some(*s.state()) } else { None })
            else {
                return;
            };
            if self.confirm_first_fix && !self.confirmed(e, p, &st) {
                return;
            }
            let l = lever(&self.cfg);
            let c = st.q_body_to_ecef;
            let x = Vector3::from(p.pos_ecef_m) - c * l;
            let v = Vector3::from(p.vel_ecef_mps) - c * self.omega_eb_body.cross(&l);
            let r_v = Matrix3::from_row_slice(&p.vel_cov_ecef_m2ps2);
            let mut sig = self.cfg.initial_sigmas;
            sig.vel_mps = (r_v.trace() / 3.0)
                .sqrt()
                .max(1e-4)
                .max(self.start_vel_sigma_floor_mps);
            let init = NavState {
                pos_ecef_m: x,
                vel_ecef_mps: v,
                q_body_to_ecef: c,
            };
            if let Ok(ekf) = Ekf::new(self.cfg.ekf, self.strapdown_cfg, init, &sig) {
                self.pos_cov = Matrix3::from_row_slice(&p.pos_cov_ecef_m2);
                self.pos_vel_cov = Matrix3::zeros();
                self.pos_rejected_since_ns = None;
                self.phase = Phase::Running(Box::new(ekf));
                self.snapshots.clear();
                self.last_t_ns = e.min(now);
                self.running_since_ns.get_or_insert(self.last_t_ns);
                if self.cfg.delay_compensation {
                    // The first snapshot, on the grid or not: the next PVTs roll back to it.
                    self.push_snapshot(self.last_t_ns);
                }
                if e < now {
                    self.replay_after(e, now);
                }
            }
            return;
        }
        let now = self.last_t_ns;
        let at_validity = self.cfg.delay_compensation && e < now;
        // The latest snapshot at or before the epoch. Off the snapshot grid (a GNSS period
        // that is not a multiple of the covariance period), the samples from the snapshot to
        // the epoch are predicted again first; the epoch must be an IMU sample time in the
        // history, and the history must still hold every sample after the snapshot.
        let snap = if at_validity {
            self.snapshots
                .iter()
                .rposition(|s| s.t_ns <= e)
                .filter(|&i| {
                    let t = self.snapshots[i].t_ns;
                    self.ring_holds_samples_after(t) && (t == e || self.state_at(e).is_some())
                })
        } else {
            None
        };
        match snap {
            Some(i) => {
                // Roll back to the snapshot, predict to the epoch, fuse, predict forward again
                // through the history.
                let s = self.snapshots[i].clone();
                self.snapshots.truncate(i + 1);
                self.phase = Phase::Running(Box::new(s.ekf));
                self.pos_cov = s.pos_cov;
                self.pos_vel_cov = s.pos_vel_cov;
                self.pos_rejected_since_ns = s.pos_rejected_since_ns;
                self.omega_eb_body = s.omega_eb_body;
                self.last_t_ns = s.t_ns;
                if s.t_ns < e {
                    self.replay_after(s.t_ns, e);
                    self.snapshots.truncate(i + 1);
                }
                if let Phase::Running(k) = &mut self.phase {
                    // A clean covariance at the epoch, as on the grid (a no-op there).
                    k.propagate_covariance();
                }
                self.fuse(p);
                // The fused state replaces the snapshot: later PVTs have later epochs, so
                // none rolls back to before this one.
                self.snapshots[i] = Snapshot {
                    t_ns: e,
                    ekf: match &self.phase {
                        Phase::Running(k) => (**k).clone(),
                        Phase::Waiting(_) | Phase::Aligning { .. } => unreachable!("running"),
                    },
                    pos_cov: self.pos_cov,
                    pos_vel_cov: self.pos_vel_cov,
                    pos_rejected_since_ns: self.pos_rejected_since_ns,
                    omega_eb_body: self.omega_eb_body,
                };
                self.replay_after(e, now);
                self.stats.fused_at_validity += 1;
            }
            None => {
                if self.cfg.delay_compensation && e < now {
                    self.stats.fused_late += 1;
                }
                self.fuse(p);
            }
        }
    }

    /// Whether the IMU history holds every sample after `t` (it holds the latest
    /// `history_s` of samples; until it has wrapped, every sample since the start).
    fn ring_holds_samples_after(&self, t: u64) -> bool {
        let n = self.imu_ring.len();
        // Once full, `imu_head` is the oldest record.
        self.imu_len < n || self.imu_ring[self.imu_head].t_ns <= t
    }

    /// Predict again the recorded samples with `e < t <= now`.
    fn replay_after(&mut self, e: u64, now: u64) {
        let n = self.imu_ring.len();
        let start = (self.imu_head + n - self.imu_len) % n;
        for k in 0..self.imu_len {
            let r = self.imu_ring[(start + k) % n];
            if r.t_ns > e && r.t_ns <= now {
                self.step(r.t_ns, &r.inc);
            }
        }
    }

    /// Velocity update (EKF) and position update (position loop) with integrity tests.
    fn fuse(&mut self, p: &GnssPvt) {
        let Phase::Running(ekf) = &mut self.phase else {
            return;
        };
        let l = lever(&self.cfg);
        let st = *ekf.state();
        let c = st.q_body_to_ecef;
        let v_imu = Vector3::from(p.vel_ecef_mps) - c * self.omega_eb_body.cross(&l);
        let r_v = Matrix3::from_row_slice(&p.vel_cov_ecef_m2ps2);
        let pvv_prior = ekf.velocity_covariance();
        let out = ekf.update_velocity(&v_imu, &r_v);
        match out.status {
            UpdateStatus::Accepted => {
                self.stats.vel_updates += 1;
                self.stats.vel_nis_sum += out.nis;
                // The velocity rows of the EKF gain (H = [I 0]): K_v = P_vv S^-1, so the
                // cross-covariance becomes P_xv (I - K_v)^T.
                if let Some(s_inv) = (pvv_prior + (r_v + r_v.transpose()) * 0.5).try_inverse() {
                    let k_v = pvv_prior * s_inv;
                    self.pos_vel_cov *= (Matrix3::identity() - k_v).transpose();
                }
            }
            UpdateStatus::RejectedChiSquare | UpdateStatus::RejectedInvalid => {
                self.stats.vel_rejected_chi2 += 1
            }
        }
        if !self.cfg.position_updates {
            return;
        }
        let st = *ekf.state();
        let x_meas = Vector3::from(p.pos_ecef_m) - st.q_body_to_ecef * l;
        let r_x = Matrix3::from_row_slice(&p.pos_cov_ecef_m2);
        let nu = x_meas - st.pos_ecef_m;
        let s = self.pos_cov + (r_x + r_x.transpose()) * 0.5;
        let Some(chol) = Cholesky::new(s) else {
            self.stats.pos_rejected_chi2 += 1;
            return;
        };
        let nis = nu.dot(&chol.solve(&nu));
        if nis.is_nan() || nis > self.cfg.ekf.nis_threshold {
            self.stats.pos_rejected_chi2 += 1;
            let e = p.header.t_valid_ns;
            let since = *self.pos_rejected_since_ns.get_or_insert(e);
            let reset_ns = (self.cfg.pos_loop_reset_after_s * 1e9) as u64;
            if nis.is_finite() && e.saturating_sub(since) >= reset_ns {
                // Every fix for that long says the loop is wrong: restart it from the fix.
                ekf.set_position_ecef_m(x_meas);
                self.pos_cov = (r_x + r_x.transpose()) * 0.5;
                self.pos_vel_cov = Matrix3::zeros();
                self.pos_rejected_since_ns = None;
                self.stats.pos_resets += 1;
            }
            return;
        }
        self.pos_rejected_since_ns = None;
        let k = chol.solve(&self.pos_cov).transpose();
        ekf.set_position_ecef_m(st.pos_ecef_m + k * nu);
        let ikh = Matrix3::identity() - k;
        self.pos_cov = ikh * self.pos_cov * ikh.transpose() + k * r_x * k.transpose();
        self.pos_cov = (self.pos_cov + self.pos_cov.transpose()) * 0.5;
        self.pos_vel_cov = ikh * self.pos_vel_cov;
        self.stats.pos_updates += 1;
    }
}

/// Static coarse alignment (at rest): body-to-ECEF attitude from the summed increments over
/// the alignment window. Levelling: at rest the specific force is `-g`, so local down in body
/// axes is `-dv/|dv|`. Gyrocompassing: the horizontal part of the measured Earth rate points
/// north. Returns `C_b^e = C_n^e C_b^n` as a quaternion.
pub fn coarse_alignment(
    pos_ecef_m: &Vector3<f64>,
    sum_dtheta: &Vector3<f64>,
    sum_dv: &Vector3<f64>,
) -> nalgebra::UnitQuaternion<f64> {
    let down_b = -sum_dv.normalize();
    let w = sum_dtheta;
    let north_b = (w - down_b * w.dot(&down_b)).normalize();
    let east_b = down_b.cross(&north_b);
    // Rows of C_b^n are the NED axes expressed in body axes.
    let c_b_n = Matrix3::from_rows(&[north_b.transpose(), east_b.transpose(), down_b.transpose()]);
    let geo = navbox_common::earth::ecef_to_geodetic(pos_ecef_m);
    let c_n_e = navbox_common::earth::c_ned_to_ecef(geo.lat_rad, geo.lon_rad);
    nalgebra::UnitQuaternion::from_matrix(&(c_n_e * c_b_n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_common::earth::{
        Geodetic, OMEGA_IE_RADPS, c_ned_to_ecef, geodetic_to_ecef, gravity_ecef,
    };
    use navbox_common::units::{DEG_PER_H_TO_RADPS, G0_MPS2, RAD_TO_ARCMIN};

    /// Exact increments at rest give the exact attitude; a 1e-4 g accel bias tilts it by
    /// ~b/g, a 0.1 deg/h east gyro bias turns the heading by ~eps/(omega cos lat).
    #[test]
    fn coarse_alignment_accuracy_follows_the_textbook_limits() {
        let g = Geodetic::from_degrees(55.75, 37.62, 200.0);
        let r = geodetic_to_ecef(&g);
        let c_n_e = c_ned_to_ecef(g.lat_rad, g.lon_rad);
        let c_b_n = *nalgebra::Rotation3::from_euler_angles(0.02, -0.01, 1.2).matrix();
        let q_true = nalgebra::UnitQuaternion::from_matrix(&(c_n_e * c_b_n));
        let t = 60.0;
        let dtheta = q_true.inverse() * omega_ie_ecef() * t;
        let dv = q_true.inverse() * (-gravity_ecef(&r)) * t;
        let q = coarse_alignment(&r, &dtheta, &dv);
        // Levelling finds the plumb line: the J2 gravity's direction differs from the
        // ellipsoid normal (which defines NED) by ~5 urad here.
        assert!(q.angle_to(&q_true) < 1e-5, "{}", q.angle_to(&q_true));
        // Accel bias on body x: level error ~ b/g.
        let b = 1e-4 * G0_MPS2;
        // Error as a small rotation about local north, east, down, arcmin.
        let err_ned = |q: &nalgebra::UnitQuaternion<f64>| {
            (c_n_e.transpose() * (q * q_true.inverse()).scaled_axis()) * RAD_TO_ARCMIN
        };
        let q = coarse_alignment(&r, &dtheta, &(dv + Vector3::new(b * t, 0.0, 0.0)));
        let e = err_ned(&q);
        let tilt = e.x.hypot(e.y);
        assert!((tilt - 0.344).abs() < 0.02, "level error {tilt}'");
        // East gyro bias: heading error ~ eps / (omega_ie cos lat).
        let eps = 0.1 * DEG_PER_H_TO_RADPS;
        let east_b = c_b_n.transpose() * Vector3::new(0.0, 1.0, 0.0);
        let q = coarse_alignment(&r, &(dtheta + east_b * eps * t), &dv);
        let heading = err_ned(&q).z.abs();
        let expect = (eps / (OMEGA_IE_RADPS * g.lat_rad.cos())).atan() * RAD_TO_ARCMIN;
        assert!(
            (heading - expect).abs() < 0.02 * expect,
            "heading error {heading}' vs {expect}'"
        );
    }
}
