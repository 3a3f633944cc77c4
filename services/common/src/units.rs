//! Unit conversions, defined once for the workspace.
//!
//! Every constant is named `<UNIT>_TO_<UNIT>` (or is the SI value of one unit, `G0_MPS2`,
//! `PPM`): multiply a value in the first unit by it to get the second, e.g.
//! `0.1 * DEG_PER_H_TO_RADPS` is 0.1 deg/h in rad/s and `att_rad * RAD_TO_ARCMIN` is in
//! arcmin. Inside the code everything is SI (m, s, rad); these constants are for the one
//! boundary where a value in a customary unit (a data sheet, the paper's Table 1, a report
//! line) is converted.

use core::f64::consts::PI;

/// One arc-minute in radians.
pub const ARCMIN_TO_RAD: f64 = PI / (180.0 * 60.0);
/// One radian in arc-minutes (for reporting attitude errors).
pub const RAD_TO_ARCMIN: f64 = 180.0 * 60.0 / PI;
/// One degree per hour in rad/s (gyro bias and drift figures).
pub const DEG_PER_H_TO_RADPS: f64 = PI / (180.0 * 3600.0);
/// One degree per sqrt(hour) in rad per sqrt(second) (angle random walk:
/// `1 sqrt(h) = 60 sqrt(s)`).
pub const DEG_PER_SQRT_H_TO_RAD_PER_SQRT_S: f64 = PI / (180.0 * 60.0);
/// sqrt(s) per sqrt(h): divide a "per sqrt(hour)" figure (random walk, Wiener intensity) by
/// this to get it per sqrt(second).
pub const SQRT_S_PER_SQRT_H: f64 = 60.0;
/// Standard gravity, m/s^2 (the "g" of sensor specifications such as "1e-4 g" or "50 g";
/// a unit, never the physical gravity, which is `earth::gravity_ecef`).
pub const G0_MPS2: f64 = 9.806_65;
/// One milli-g in m/s^2 (accelerometer bias figures).
pub const MG_TO_MPS2: f64 = 1e-3 * G0_MPS2;
/// One part per million, dimensionless (scale-factor figures).
pub const PPM: f64 = 1e-6;
/// One milliradian in radians (misalignment figures).
pub const MRAD_TO_RAD: f64 = 1e-3;
/// One knot (nautical mile per hour, 1852 m) in m/s.
pub const KNOT_TO_MPS: f64 = 1852.0 / 3600.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_match_their_definitions() {
        assert!((60.0 * ARCMIN_TO_RAD - 1f64.to_radians()).abs() < 1e-18);
        assert!((ARCMIN_TO_RAD * RAD_TO_ARCMIN - 1.0).abs() < 1e-15);
        assert!((3600.0 * DEG_PER_H_TO_RADPS - 1f64.to_radians()).abs() < 1e-18);
        // 1 deg/sqrt(h) = (pi/180) rad / sqrt(3600 s).
        assert!(
            (DEG_PER_SQRT_H_TO_RAD_PER_SQRT_S - 1f64.to_radians() / 3600f64.sqrt()).abs() < 1e-18
        );
        assert_eq!(SQRT_S_PER_SQRT_H, 3600f64.sqrt());
        assert!((1000.0 * MG_TO_MPS2 - G0_MPS2).abs() < 1e-15);
        assert!((KNOT_TO_MPS - 0.514_444).abs() < 1e-6);
        assert_eq!(PPM * 1e6, 1.0);
        assert_eq!(MRAD_TO_RAD * 1e3, 1.0);
    }

    /// The Table 1 figures in SI, as the oracle (`ins-oracles.md`) states them.
    #[test]
    fn table_1_figures_in_si() {
        assert!((0.1 * DEG_PER_H_TO_RADPS - 4.848_136_811e-7).abs() < 1e-16);
        assert!((5.0 * ARCMIN_TO_RAD - 1.454_441_043e-3).abs() < 1e-12);
        assert!((1e-4 * G0_MPS2 - 9.806_65e-4).abs() < 1e-18);
    }
}
