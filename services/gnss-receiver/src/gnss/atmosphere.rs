//! Atmospheric delays for single-frequency L1 code.
//!
//! - Ionosphere: Klobuchar broadcast model, IS-GPS-200 section 20.3.3.5.2.5 (figure 20-4),
//!   for the GPS L1 frequency; scale by (f_L1 / f)^2 for other frequencies.
//! - Troposphere: Saastamoinen total (hydrostatic + wet) delay with a standard atmosphere
//!   (pressure, temperature from height; 70 % relative humidity) and 1/cos(z) mapping, the
//!   form RTKLIB uses (`tropmodel`), so our figures are comparable with rnx2rtkp.

use super::C_MPS;
use std::f64::consts::PI;

/// Klobuchar alpha coefficients used when the navigation data carry none: RTKLIB's
/// `ion_default` (rtkcmn.c, `ionmodel()`, labelled "2004/1/1"), which RTKLIB applies in the
/// same situation, so a fallback solution stays comparable with rnx2rtkp's. Units as
/// broadcast: s, s/semicircle, s/semicircle^2, s/semicircle^3.
pub const KLOBUCHAR_DEFAULT_ALPHA: [f64; 4] = [0.1118e-7, -0.7451e-8, -0.5961e-7, 0.1192e-6];
/// Klobuchar beta coefficients of the same fallback (RTKLIB `ion_default`): s, s/semicircle,
/// s/semicircle^2, s/semicircle^3.
pub const KLOBUCHAR_DEFAULT_BETA: [f64; 4] = [0.1167e6, -0.2294e6, -0.1311e6, 0.1049e7];

/// Klobuchar L1 ionospheric delay, m.
///
/// `lat_rad`, `lon_rad`: user geodetic position; `az_rad`, `el_rad`: satellite azimuth and
/// elevation; `gps_tow_s`: GPS time of week; `alpha`, `beta`: broadcast coefficients.
pub fn klobuchar_l1_m(
    lat_rad: f64,
    lon_rad: f64,
    az_rad: f64,
    el_rad: f64,
    gps_tow_s: f64,
    alpha: &[f64; 4],
    beta: &[f64; 4],
) -> f64 {
    if el_rad <= 0.0 {
        return 0.0;
    }
    // Semicircles.
    let e = el_rad / PI;
    let phi_u = lat_rad / PI;
    let lam_u = lon_rad / PI;
    let psi = 0.0137 / (e + 0.11) - 0.022;
    let phi_i = (phi_u + psi * az_rad.cos()).clamp(-0.416, 0.416);
    let lam_i = lam_u + psi * az_rad.sin() / (phi_i * PI).cos();
    let phi_m = phi_i + 0.064 * ((lam_i - 1.617) * PI).cos();
    let t = (4.32e4 * lam_i + gps_tow_s).rem_euclid(86_400.0);
    let f = 1.0 + 16.0 * (0.53 - e).powi(3);
    let poly = |c: &[f64; 4]| c[0] + phi_m * (c[1] + phi_m * (c[2] + phi_m * c[3]));
    let per = poly(beta).max(72_000.0);
    let amp = poly(alpha).max(0.0);
    let x = 2.0 * PI * (t - 50_400.0) / per;
    let delay_s = if x.abs() < 1.57 {
        f * (5.0e-9 + amp * (1.0 - x * x / 2.0 + x.powi(4) / 24.0))
    } else {
        f * 5.0e-9
    };
    delay_s * C_MPS
}

/// Saastamoinen tropospheric delay with a standard atmosphere, m.
///
/// `lat_rad`, `height_m`: user geodetic latitude and ellipsoidal height; `el_rad`: elevation.
/// Zero for a non-positive elevation. The standard atmosphere is used from -500 m to 10 km
/// (RTKLIB clamps the height at 0 and returns 0 outside -100 m .. 10 km; both are jumps
/// that a tracking loop following a low or high flight would see as steps of metres); above
/// 10 km the 10 km delay decays with the 6.5 km scale height of the stratosphere's
/// hydrostatic delay, so the delay is continuous in height everywhere.
pub fn saastamoinen_m(lat_rad: f64, height_m: f64, el_rad: f64) -> f64 {
    const REL_HUMIDITY: f64 = 0.7;
    const TOP_M: f64 = 1.0e4;
    const SCALE_ABOVE_M: f64 = 6.5e3;
    if el_rad <= 0.0 || !height_m.is_finite() {
        return 0.0;
    }
    let h = height_m.clamp(-500.0, TOP_M);
    let pressure_hpa = 1013.25 * (1.0 - 2.2557e-5 * h).powf(5.2568);
    let temp_k = 15.0 - 6.5e-3 * h + 273.16;
    let e_hpa = 6.108 * REL_HUMIDITY * ((17.15 * temp_k - 4684.0) / (temp_k - 38.45)).exp();
    let z = PI / 2.0 - el_rad;
    let hydro = 0.002_276_8 * pressure_hpa
        / (1.0 - 0.002_66 * (2.0 * lat_rad).cos() - 0.000_28 * h / 1e3)
        / z.cos();
    let wet = 0.002_277 * (1255.0 / temp_k + 0.05) * e_hpa / z.cos();
    let above = (height_m - TOP_M).max(0.0);
    (hydro + wet) * (-above / SCALE_ABOVE_M).exp()
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALPHA: [f64; 4] = [0.1676e-7, -0.7451e-8, -0.1192e-6, 0.1192e-6];
    const BETA: [f64; 4] = [0.1188e6, -0.6554e5, -0.3277e6, 0.3277e6];

    #[test]
    fn klobuchar_night_floor_and_day_peak() {
        // At night the model is the 5 ns floor times the obliquity factor; at zenith
        // F = 1 + 16 (0.53 - 0.5)^3.
        let lat = 35f64.to_radians();
        let lon = 139f64.to_radians();
        let local_midnight_tow = (86_400.0 - 139.0 / 180.0 * 43_200.0) % 86_400.0;
        let zen = klobuchar_l1_m(lat, lon, 0.0, PI / 2.0, local_midnight_tow, &ALPHA, &BETA);
        let f = 1.0 + 16.0 * 0.03f64.powi(3);
        assert!((zen - 5e-9 * f * C_MPS).abs() < 1e-9, "{zen}");
        // Peak at 14:00 local time, above the floor, and a low satellite sees ~3x more.
        let t14 = (50_400.0 - 139.0 / 180.0 * 43_200.0f64).rem_euclid(86_400.0);
        let day = klobuchar_l1_m(lat, lon, 0.0, PI / 2.0, t14, &ALPHA, &BETA);
        let low = klobuchar_l1_m(lat, lon, 0.0, 10f64.to_radians(), t14, &ALPHA, &BETA);
        assert!(day > zen * 1.5 && day < 30.0, "{day}");
        assert!(low / day > 2.3 && low / day < 3.5, "{}", low / day);
        // Obliquity factor at 10 deg: 1 + 16 (0.53 - 0.0556)^3 = 2.71.
    }

    #[test]
    fn saastamoinen_is_continuous_in_height() {
        // No step anywhere a flight goes: below the sea, through 0, 10 km and above.
        let el = 20f64.to_radians();
        let mut prev = saastamoinen_m(0.9, -400.0, el);
        let mut h = -400.0;
        while h < 30_000.0 {
            h += 1.0;
            let t = saastamoinen_m(0.9, h, el);
            assert!(
                t > 0.0 && t < prev && prev - t < 2e-3,
                "{h} m: {prev} -> {t}"
            );
            prev = t;
        }
    }

    #[test]
    fn saastamoinen_zenith_delay() {
        // Zenith hydrostatic delay at sea level, 1013.25 hPa, 45 deg: 2.3077 m (Davis et
        // al. 1985 form 0.0022768 P / (1 - 0.00266 cos 2 phi - 0.00028 H)); wet ~0.12 m for
        // 15 C, 70 % humidity; total ~2.43 m.
        let z = saastamoinen_m(45f64.to_radians(), 0.0, PI / 2.0);
        assert!((z - 2.428).abs() < 0.01, "{z}");
        // Lower at altitude, larger at low elevation (1/sin el).
        assert!(saastamoinen_m(0.8, 2000.0, PI / 2.0) < 0.8 * z);
        let low = saastamoinen_m(45f64.to_radians(), 0.0, 10f64.to_radians());
        assert!((low / z - 1.0 / 10f64.to_radians().sin()).abs() < 1e-9);
    }
}
