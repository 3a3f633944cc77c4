//! Signal geometry shared by the simulator (`sim`) and the solver (`gnss::spp`), so both use
//! the same Earth-rotation and frequency-scaling conventions.

use super::GPS_L1_HZ;
use super::gps_eph::OMEGA_E_GPS_RADPS;
use nalgebra::Vector3;

/// Rotate an ECEF vector of the transmission epoch by `omega_e tau` about z into the ECEF
/// frame of the reception epoch (Sagnac correction; `tau` = signal travel time, s).
pub fn sagnac_rotate(v: &Vector3<f64>, tau_s: f64) -> Vector3<f64> {
    let x = OMEGA_E_GPS_RADPS * tau_s;
    // Light times are tens of milliseconds (x ~ 6e-6): the series is exact in f64 there
    // (the next terms, x^4/24 and x^5/120, are below 1e-22) and a sin_cos is not needed.
    let (s, c) = if x.abs() < 1e-3 {
        let x2 = x * x;
        (x * (1.0 - x2 / 6.0), 1.0 - 0.5 * x2 * (1.0 - x2 / 12.0))
    } else {
        x.sin_cos()
    };
    Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z)
}

/// Azimuth in `[0, 2 pi)` from the north and east components of a direction:
/// `atan2(east, north).rem_euclid(2 pi)`, bit for bit. `atan2` is within `[-pi, pi]`, where
/// the remainder is the value itself (exact), so only the negative half moves by `2 pi`; the
/// `f64` remainder is a software `fmod` on baseline x86-64 (~40 instructions per call, once
/// per channel and interval in the signal model).
pub fn azimuth_rad(north: f64, east: f64) -> f64 {
    let a = east.atan2(north);
    if a < 0.0 {
        a + 2.0 * std::f64::consts::PI
    } else {
        a
    }
}

/// `(f_L1 / f)^2`: how an L1 ionospheric delay or an L1 group delay (TGD) scales to a signal
/// of carrier `carrier_hz` (IS-GPS-200 20.3.3.3.3.2, gamma).
pub fn l1_scale(carrier_hz: f64) -> f64 {
    (GPS_L1_HZ / carrier_hz).powi(2)
}

#[cfg(test)]
mod tests {
    #[test]
    fn azimuth_is_the_euclidean_remainder_of_atan2() {
        use std::f64::consts::PI;
        let mut pts = vec![
            (0.0, 0.0),
            (-0.0, 0.0),
            (0.0, -0.0),
            (-0.0, -0.0),
            (-1.0, 0.0),
            (-1.0, -0.0),
            (-1.0, -1e-300),
            (1.0, -1e-300),
            (f64::NAN, 1.0),
        ];
        for k in 0..3600 {
            let a = k as f64 * 0.1f64.to_radians() - PI;
            pts.push((a.cos(), a.sin()));
            pts.push((3.7 * a.cos(), -2.1 * a.sin()));
        }
        for (n, e) in pts {
            let want = e.atan2(n).rem_euclid(2.0 * PI);
            assert_eq!(
                super::azimuth_rad(n, e).to_bits(),
                want.to_bits(),
                "north {n:e} east {e:e}"
            );
        }
    }

    use super::*;

    #[test]
    fn sagnac_rotation_and_l1_scale() {
        let v = Vector3::new(2.0e7, 0.0, 1.0e7);
        let r = sagnac_rotate(&v, 0.07);
        assert!((r.norm() - v.norm()).abs() < 1e-6);
        // omega tau = 5.1e-6 rad: the y component moves by -x omega tau.
        assert!((r.y + 2.0e7 * OMEGA_E_GPS_RADPS * 0.07).abs() < 1e-3);
        assert_eq!(l1_scale(GPS_L1_HZ), 1.0);
        // L5: (154 / 115)^2.
        assert!((l1_scale(1_176.45e6) - (154.0f64 / 115.0).powi(2)).abs() < 1e-12);
    }
}
