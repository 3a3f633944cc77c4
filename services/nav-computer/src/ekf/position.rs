//! Position states inside the EKF (`nav.integration.position_fusion = "ekf"`): the 27 states
//! of eq. (4) plus the position `X` (ECEF, m), 30 in all, so a GNSS position corrects the
//! velocity, the attitude and the sensor errors through their correlations with `X`, not
//! only the position.
//!
//! # Why
//! The paper corrects the EKF with GNSS velocities only and keeps the position in a separate
//! loop (eq. 16-17): with a code receiver's metre-level positions the velocity carries most
//! of what GNSS knows about the attitude. An RTK position (1-2 cm) knows more: a tilt error
//! `d_theta` shows in position as `g d_theta t^2 / 2` (0.1 deg: 8.6 mm after 0.1 s, 0.86 m
//! after 10 s), while the receiver's velocity is good to a few cm/s and lags. On the
//! simulated `car` (MEMS, RTK-grade fixes, 30 seeds) the outages end 0.34 m off at the
//! median instead of 0.46 m (docs/models.md).
//!
//! # Model (the block form of the 30-state filter)
//! `P = [[P_xx, P_xe], [P_ex, P_ee]]` with `P_ee` the EKF's 27x27. The position error obeys
//! `dX' = dV`; its effect on the EKF's own dynamics (gravity gradient, the Earth-rate terms
//! of the position) is neglected, as in the separate loop (a Schuler-period effect, ~1e-6
//! m/s^2 per m). Over the samples between two propagations of `P` the EKF accumulates the
//! transition `Phi` of its 27 states (top 7 rows); beside it this module accumulates
//! `A = sum_k T_k Phi_k[V rows]`, the position change per initial error, so that at the
//! propagation
//! * `P_xx <- P_xx + A P_ex + P_xe A^T + A P_ee A^T + (q_x T + q_v T^3 / 3) I`,
//! * `P_xe <- (P_xe + A P_ee) Phi^T`, plus `q_v T^2 / 2` on the velocity columns,
//!
//! with `T` the propagated time, `q_v` the EKF's velocity random walk (accelerometer white
//! noise plus `n_DF`) and `q_x` the loop's own process noise
//! (`nav.integration.pos_loop_q_m2ps`), kept for what the velocity states miss.
//! Updates are the joint Kalman update of the 30 states: a velocity measurement corrects
//! `X` by `P_xv S^-1 nu`, a position measurement corrects the 27 states by
//! `P_ex S^-1 nu`. Cost: a 3x27 by 27x27 product per propagation (every
//! `covariance_every_n` samples) and a 3x27 accumulation per sample: the `car` Monte Carlo
//! (30 runs, the whole system) took 11 % longer (52.5 s against 47.2 s).

use super::{Ekf, N_STATES, StateVector, UpdateOutcome, UpdateStatus, idx, quat_to_vec};
use crate::strapdown::NavState;
use nalgebra::{Cholesky, Matrix3, Matrix4, SMatrix, Vector3};

/// `E[dX de^T]` and friends: the position rows of the 30-state covariance.
#[derive(Debug, Clone)]
pub(super) struct PositionStates {
    /// `P_xx`, m^2, ECEF.
    pub(super) p_xx: Matrix3<f64>,
    /// `P_xe`, the position error with the EKF's 27 states.
    pub(super) p_xe: SMatrix<f64, 3, N_STATES>,
    /// `A` of the module docs, accumulated since the last propagation.
    pub(super) a: SMatrix<f64, 3, N_STATES>,
    /// The position's own process noise, m^2/s.
    pub(super) q_m2ps: f64,
}

impl PositionStates {
    fn new(p_xx: Matrix3<f64>, q_m2ps: f64) -> Self {
        PositionStates {
            p_xx: (p_xx + p_xx.transpose()) * 0.5,
            p_xe: SMatrix::zeros(),
            a: SMatrix::zeros(),
            q_m2ps,
        }
    }
}

impl Ekf {
    /// Makes the position a state of the filter (see the module docs), starting with
    /// covariance `p_xx` (m^2, ECEF) uncorrelated with the 27 states, and `q_m2ps` (m^2/s)
    /// of position process noise.
    pub fn enable_position_states(&mut self, p_xx: Matrix3<f64>, q_m2ps: f64) {
        self.propagate_covariance();
        self.pos = Some(PositionStates::new(p_xx, q_m2ps));
    }

    /// Whether the position is a state ([`Ekf::enable_position_states`]).
    pub fn has_position_states(&self) -> bool {
        self.pos.is_some()
    }

    /// The position restarted (from a fix, after a re-initialisation): covariance `p_xx`,
    /// no correlation with the 27 states. No effect without position states.
    pub fn reset_position_states(&mut self, p_xx: Matrix3<f64>) {
        self.propagate_covariance();
        if let Some(ps) = self.pos.as_mut() {
            *ps = PositionStates::new(p_xx, ps.q_m2ps);
        }
    }

    /// `P_xx` at the current sample (m^2, ECEF, the pending transition included), or None
    /// without position states.
    pub fn position_state_covariance(&self) -> Option<Matrix3<f64>> {
        let ps = self.pos.as_ref()?;
        let (p_xx, _) = self.propagated_position_blocks(ps);
        Some(p_xx)
    }

    /// The position blocks propagated over the pending samples (module docs), from the
    /// covariance as of the last propagation.
    fn propagated_position_blocks(
        &self,
        ps: &PositionStates,
    ) -> (Matrix3<f64>, SMatrix<f64, 3, N_STATES>) {
        let t = self.pending_dt_s;
        if self.pending_samples == 0 {
            return (ps.p_xx, ps.p_xe);
        }
        let qv = self.velocity_noise_psd_m2ps3();
        let a_p: SMatrix<f64, 3, N_STATES> = ps.a * self.p;
        let cross = ps.p_xe * ps.a.transpose();
        let mut p_xx = ps.p_xx
            + cross
            + cross.transpose()
            + a_p * ps.a.transpose()
            + Matrix3::identity() * (ps.q_m2ps * t + qv * t * t * t / 3.0);
        p_xx = (p_xx + p_xx.transpose()) * 0.5;
        let m = ps.p_xe + a_p;
        let mut p_xe = m;
        p_xe.fixed_columns_mut::<{ idx::N_NAV }>(idx::NAV)
            .copy_from(&(m * self.phi_nav.transpose()));
        let mut pxv = p_xe.fixed_columns_mut::<3>(idx::V);
        pxv += Matrix3::identity() * (qv * t * t * 0.5);
        (p_xx, p_xe)
    }

    /// The position part of [`Ekf::propagate_covariance`], before `P_ee` moves on.
    pub(super) fn propagate_position_states(&mut self) {
        if let Some(ps) = self.pos.as_ref() {
            let (p_xx, p_xe) = self.propagated_position_blocks(ps);
            let ps = self.pos.as_mut().expect("checked above");
            ps.p_xx = p_xx;
            ps.p_xe = p_xe;
            ps.a = SMatrix::zeros();
        }
    }

    /// The per-sample part: `A += T Phi[V rows]` with the transition just accumulated.
    pub(super) fn accumulate_position_states(&mut self, dt_s: f64) {
        if let Some(ps) = self.pos.as_mut()
            && dt_s.is_finite()
            && dt_s > 0.0
        {
            ps.a += self.phi_nav.fixed_rows::<3>(idx::V) * dt_s;
        }
    }

    /// The position part of a velocity update with gain rows `kt = S^-1 H P` (H on the
    /// velocity, `p_rows = H P` before the update, `s_inv_pxv_t = S^-1 P_vx`): `X += P_xv S^-1
    /// nu`, `P_xx -= P_xv S^-1 P_vx`, `P_xe -= P_xv S^-1 H P`. Called before `P_ee` changes.
    pub(super) fn velocity_update_position(
        &mut self,
        nu: &Vector3<f64>,
        chol: &Cholesky<f64, nalgebra::U3>,
        p_rows: &SMatrix<f64, 3, N_STATES>,
    ) -> Option<Vector3<f64>> {
        let ps = self.pos.as_mut()?;
        let pxv: Matrix3<f64> = ps.p_xe.fixed_columns::<3>(idx::V).into_owned();
        let k_x: Matrix3<f64> = chol.solve(&pxv.transpose()).transpose();
        ps.p_xx -= k_x * pxv.transpose();
        ps.p_xx = (ps.p_xx + ps.p_xx.transpose()) * 0.5;
        ps.p_xe -= k_x * p_rows;
        Some(k_x * nu)
    }

    /// The position part of a scalar velocity update along `h_v` ([`Ekf::update_velocity_line`]).
    pub(super) fn velocity_line_update_position(
        &mut self,
        h_v: &Vector3<f64>,
        innovation: f64,
        s_total: f64,
        p_rows: &SMatrix<f64, 3, N_STATES>,
    ) -> Option<Vector3<f64>> {
        let ps = self.pos.as_mut()?;
        let pxv: Matrix3<f64> = ps.p_xe.fixed_columns::<3>(idx::V).into_owned();
        let k_x = pxv * h_v / s_total;
        ps.p_xx -= k_x * k_x.transpose() * s_total;
        ps.p_xx = (ps.p_xx + ps.p_xx.transpose()) * 0.5;
        ps.p_xe -= k_x * (h_v.transpose() * p_rows);
        Some(k_x * innovation)
    }

    /// Moves the position state by `dx` (m, ECEF).
    pub(super) fn shift_position(&mut self, dx: &Vector3<f64>) {
        let s = *self.strapdown.state();
        self.strapdown.set_state(NavState {
            pos_ecef_m: s.pos_ecef_m + dx,
            ..s
        });
    }

    /// `P_xe`'s quaternion columns onto the tangent space of `q` (as the EKF's own block).
    pub(super) fn project_position_quaternion(&mut self) {
        let q = quat_to_vec(&self.strapdown.state().q_body_to_ecef);
        if let Some(ps) = self.pos.as_mut() {
            let n = Matrix4::identity() - q * q.transpose();
            let cols = ps.p_xe.fixed_columns::<4>(idx::Q) * n.transpose();
            ps.p_xe.fixed_columns_mut::<4>(idx::Q).copy_from(&cols);
        }
    }

    /// GNSS position update of the 30 states (`H = [I3 0]` on `X`): `x_meas` the IMU's
    /// position (m, ECEF; the lever arm already taken off), `r_x` its covariance (m^2).
    /// Chi-square gate at `nis_threshold` first; nothing changes on a rejection but the
    /// counter. Returns the outcome; without position states, rejected as invalid.
    pub fn update_position_gated(
        &mut self,
        x_meas: &Vector3<f64>,
        r_x: &Matrix3<f64>,
        nis_threshold: f64,
    ) -> UpdateOutcome {
        self.propagate_covariance();
        let reject = |this: &mut Self, nis: f64, status| {
            this.rejected_updates += 1;
            UpdateOutcome { nis, status }
        };
        let Some(ps) = self.pos.as_ref() else {
            return reject(self, f64::INFINITY, UpdateStatus::RejectedInvalid);
        };
        let nu = x_meas - self.strapdown.state().pos_ecef_m;
        if !(nu.iter().all(|x| x.is_finite()) && r_x.iter().all(|x| x.is_finite())) {
            return reject(self, f64::INFINITY, UpdateStatus::RejectedInvalid);
        }
        let r = (r_x + r_x.transpose()) * 0.5;
        let Some(chol) = Cholesky::new(ps.p_xx + r) else {
            return reject(self, f64::INFINITY, UpdateStatus::RejectedInvalid);
        };
        let nis = nu.dot(&chol.solve(&nu));
        if nis.is_nan() || nis > nis_threshold {
            return reject(self, nis, UpdateStatus::RejectedChiSquare);
        }
        let p_xx = ps.p_xx;
        let p_xe = ps.p_xe;
        // K_e^T = S^-1 P_xe (3x27), K_x^T = S^-1 P_xx.
        let ke_t: SMatrix<f64, 3, N_STATES> = chol.solve(&p_xe);
        let kx_t: Matrix3<f64> = chol.solve(&p_xx);
        let dx_e: StateVector = ke_t.transpose() * nu;
        let dx_x = kx_t.transpose() * nu;
        self.p -= p_xe.transpose() * ke_t;
        let ps = self.pos.as_mut().expect("checked above");
        ps.p_xe = p_xe - kx_t.transpose() * p_xe;
        // Joseph form on the position block: (I - K) P (I - K)^T + K R K^T.
        let ikh = Matrix3::identity() - kx_t.transpose();
        ps.p_xx = ikh * p_xx * ikh.transpose() + kx_t.transpose() * r * kx_t;
        ps.p_xx = (ps.p_xx + ps.p_xx.transpose()) * 0.5;
        self.apply_correction(&dx_e);
        self.shift_position(&dx_x);
        self.project_quaternion_covariance();
        self.symmetrise();
        self.accepted_updates += 1;
        UpdateOutcome {
            nis,
            status: UpdateStatus::Accepted,
        }
    }
}
