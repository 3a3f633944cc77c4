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

/// `(f_L1 / f)^2`: how an L1 ionospheric delay or an L1 group delay (TGD) scales to a signal
/// of carrier `carrier_hz` (IS-GPS-200 20.3.3.3.3.2, gamma).
pub fn l1_scale(carrier_hz: f64) -> f64 {
    (GPS_L1_HZ / carrier_hz).powi(2)
}

#[cfg(test)]
mod tests {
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
