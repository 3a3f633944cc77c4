//! Quaternion helpers for the strapdown mechanization.
//!
//! Convention: a quaternion `q_a_to_b` rotates vectors of frame `a` into frame `b`,
//! `v_b = q_a_to_b * v_a` (nalgebra [`UnitQuaternion`], Hamilton product, scalar first in the
//! paper's notation `[w, x, y, z]`). Angles in rad.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Below this rotation angle (rad) `Q(rho)` uses its Taylor series: the truncation error of the
/// series at this angle is ~ angle^6/322560 ~ 3e-30, far below f64 resolution.
const SMALL_ANGLE_RAD: f64 = 1e-4;

/// The exact rotation-vector-to-quaternion map `Q(rho)` of the paper's eq. (7):
/// `Q(rho) = [cos(|rho|/2), sin(|rho|/2) rho/|rho|]`.
///
/// `rho_rad` is a rotation vector (axis times angle, rad) in the frame the rotation acts in;
/// the result rotates by `|rho_rad|` about `rho_rad`. Exact for any angle, smooth through zero
/// (no division by zero; the zero vector gives the identity).
pub fn quat_from_rotation_vector(rho_rad: &Vector3<f64>) -> UnitQuaternion<f64> {
    let angle2 = rho_rad.norm_squared();
    let (w, k) = if angle2 < SMALL_ANGLE_RAD * SMALL_ANGLE_RAD {
        // cos(x/2) and sin(x/2)/x as series in x^2.
        (
            1.0 - angle2 / 8.0 + angle2 * angle2 / 384.0,
            0.5 - angle2 / 48.0 + angle2 * angle2 / 3840.0,
        )
    } else {
        let angle = angle2.sqrt();
        let (s, c) = (0.5 * angle).sin_cos();
        (c, s / angle)
    };
    let v = rho_rad * k;
    // |(w, v)| = 1 up to rounding; renormalise so the invariant is exact.
    UnitQuaternion::new_normalize(Quaternion::new(w, v.x, v.y, v.z))
}

/// Inverse of [`quat_from_rotation_vector`]: the rotation vector (rad) of `q`, angle in
/// `[0, pi]`. Accurate for small angles (uses `atan2`, not `acos`).
pub fn rotation_vector_from_quat(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    // Choose the representative with a non-negative scalar part (angle <= pi).
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let s = v.norm();
    if s < 1e-300 {
        return Vector3::zeros();
    }
    let angle = 2.0 * s.atan2(w);
    v * (angle / s)
}

/// Quaternion of a rotation by `angle_rad` about the ECEF Z axis (the Earth's spin axis).
///
/// With `angle_rad = -omega_ie T` this is the paper's conjugate Earth-rotation quaternion
/// `Delta*` of eq. (6): ECEF axes at `t_k` rotated `omega_ie T` past their inertial
/// orientation at `t_{k-1}`, so an inertially fixed vector appears rotated by `-omega_ie T`.
pub fn quat_about_z(angle_rad: f64) -> UnitQuaternion<f64> {
    let (s, c) = (0.5 * angle_rad).sin_cos();
    UnitQuaternion::new_unchecked(Quaternion::new(c, 0.0, 0.0, s))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAX_ERR_RAD: f64 = 1e-15;

    #[test]
    fn rotation_vector_round_trip_and_nalgebra_agree() {
        for rho in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1e-9, -2e-9, 3e-9),
            Vector3::new(9e-5, 1e-5, -2e-5),
            Vector3::new(1.1e-4, 0.0, 0.0),
            Vector3::new(0.3, -0.2, 0.1),
            Vector3::new(2.0, 1.0, -0.5),
        ] {
            let q = quat_from_rotation_vector(&rho);
            let back = rotation_vector_from_quat(&q);
            assert!(
                (back - rho).norm() <= MAX_ERR_RAD * (1.0 + rho.norm()),
                "{rho}"
            );
            // Independent reference (nalgebra's axis-angle construction).
            let reference = UnitQuaternion::from_scaled_axis(rho);
            let err = rotation_vector_from_quat(&(q * reference.inverse())).norm();
            assert!(err <= MAX_ERR_RAD * (1.0 + rho.norm()), "{rho}: {err}");
        }
    }

    #[test]
    fn about_z_rotates_x_towards_y() {
        let q = quat_about_z(core::f64::consts::FRAC_PI_2);
        let v = q * Vector3::x();
        assert!((v - Vector3::y()).norm() < MAX_ERR_RAD);
    }
}
