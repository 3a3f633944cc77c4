//! WGS-84 Earth model: constants, geodetic <-> ECEF, local-level frames, gravity.
//!
//! Frames: ECEF is WGS-84 Earth-centred Earth-fixed; NED is the local north-east-down frame
//! at a geodetic point. All quantities are SI (m, s, rad). Sources: NIMA TR8350.2 (WGS-84),
//! Groves, *Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems*,
//! 2nd ed. (eq. 2.112-2.113 curvilinear <-> Cartesian, eq. 2.142 J2 gravitation).

use nalgebra::{Matrix3, Vector3};

/// Semi-major axis, m.
pub const WGS84_A_M: f64 = 6_378_137.0;
/// Flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared.
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// Semi-minor axis, m.
pub const WGS84_B_M: f64 = WGS84_A_M * (1.0 - WGS84_F);
/// Earth's gravitational constant (WGS-84), m^3/s^2.
pub const WGS84_GM_M3PS2: f64 = 3.986_004_418e14;
/// Earth rotation rate, rad/s (WGS-84; the paper's value).
pub const OMEGA_IE_RADPS: f64 = 7.292_115e-5;
/// Second zonal harmonic.
pub const WGS84_J2: f64 = 1.082_629_821_313e-3;
/// Normal gravity at the equator and the pole, m/s^2 (Somigliana).
pub const GAMMA_E_MPS2: f64 = 9.780_325_335_9;
pub const GAMMA_P_MPS2: f64 = 9.832_184_937_8;
/// Somigliana's constant k = (b gamma_p - a gamma_e) / (a gamma_e).
pub const SOMIGLIANA_K: f64 = 0.001_931_852_652_41;

/// Earth rotation vector in ECEF, rad/s.
pub fn omega_ie_ecef() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, OMEGA_IE_RADPS)
}

/// Geodetic coordinates on WGS-84: latitude and longitude in rad, height above the ellipsoid
/// in m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub height_m: f64,
}

impl Geodetic {
    pub fn from_degrees(lat_deg: f64, lon_deg: f64, height_m: f64) -> Self {
        Geodetic {
            lat_rad: lat_deg.to_radians(),
            lon_rad: lon_deg.to_radians(),
            height_m,
        }
    }
}

/// Transverse (prime-vertical) radius of curvature R_E(lat), m.
pub fn radius_transverse_m(lat_rad: f64) -> f64 {
    let s = lat_rad.sin();
    WGS84_A_M / (1.0 - WGS84_E2 * s * s).sqrt()
}

/// Meridian radius of curvature R_N(lat), m.
pub fn radius_meridian_m(lat_rad: f64) -> f64 {
    let s = lat_rad.sin();
    WGS84_A_M * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s * s).powf(1.5)
}

/// Geodetic -> ECEF position, m (Groves eq. 2.112).
pub fn geodetic_to_ecef(g: &Geodetic) -> Vector3<f64> {
    let re = radius_transverse_m(g.lat_rad);
    let (sl, cl) = g.lat_rad.sin_cos();
    let (so, co) = g.lon_rad.sin_cos();
    Vector3::new(
        (re + g.height_m) * cl * co,
        (re + g.height_m) * cl * so,
        (re * (1.0 - WGS84_E2) + g.height_m) * sl,
    )
}

/// ECEF -> geodetic (iterative, converges to < 1e-12 rad / 1e-6 m within a few iterations for
/// any point further than 1 km from the Earth's centre).
pub fn ecef_to_geodetic(r: &Vector3<f64>) -> Geodetic {
    let p = (r.x * r.x + r.y * r.y).sqrt();
    let lon = r.y.atan2(r.x);
    if p < 1e-9 {
        // On the polar axis.
        let lat = if r.z >= 0.0 {
            core::f64::consts::FRAC_PI_2
        } else {
            -core::f64::consts::FRAC_PI_2
        };
        return Geodetic {
            lat_rad: lat,
            lon_rad: 0.0,
            height_m: r.z.abs() - WGS84_B_M,
        };
    }
    // Bowring's initial guess, then Newton-like fixed-point refinement.
    let mut lat = (r.z / (p * (1.0 - WGS84_E2))).atan();
    let mut h = 0.0;
    for _ in 0..8 {
        let re = radius_transverse_m(lat);
        let (sl, cl) = lat.sin_cos();
        h = if cl.abs() > 1e-3 {
            p / cl - re
        } else {
            r.z / sl - re * (1.0 - WGS84_E2)
        };
        let new_lat = (r.z / (p * (1.0 - WGS84_E2 * re / (re + h)))).atan();
        let done = (new_lat - lat).abs() < 1e-14;
        lat = new_lat;
        if done {
            break;
        }
    }
    Geodetic {
        lat_rad: lat,
        lon_rad: lon,
        height_m: h,
    }
}

/// Rotation matrix NED -> ECEF at (lat, lon): `v_ecef = C * v_ned`.
pub fn c_ned_to_ecef(lat_rad: f64, lon_rad: f64) -> Matrix3<f64> {
    let (sl, cl) = lat_rad.sin_cos();
    let (so, co) = lon_rad.sin_cos();
    Matrix3::new(
        -sl * co,
        -so,
        -cl * co, //
        -sl * so,
        co,
        -cl * so, //
        cl,
        0.0,
        -sl,
    )
}

/// Somigliana normal gravity magnitude on the ellipsoid, m/s^2.
pub fn somigliana_gravity_mps2(lat_rad: f64) -> f64 {
    let s2 = lat_rad.sin().powi(2);
    GAMMA_E_MPS2 * (1.0 + SOMIGLIANA_K * s2) / (1.0 - WGS84_E2 * s2).sqrt()
}

/// Gravitational acceleration (mass attraction only) in ECEF with the J2 term, m/s^2
/// (Groves eq. 2.142).
pub fn gravitation_ecef(r: &Vector3<f64>) -> Vector3<f64> {
    let r2 = r.norm_squared();
    let rn = r2.sqrt();
    let zr2 = r.z * r.z / r2;
    let k = 1.5 * WGS84_J2 * WGS84_A_M * WGS84_A_M / r2;
    let c = -WGS84_GM_M3PS2 / (r2 * rn);
    Vector3::new(
        c * r.x * (1.0 + k * (1.0 - 5.0 * zr2)),
        c * r.y * (1.0 + k * (1.0 - 5.0 * zr2)),
        c * r.z * (1.0 + k * (3.0 - 5.0 * zr2)),
    )
}

/// Gravity in ECEF = gravitation (J2) + centrifugal acceleration of the Earth's rotation,
/// m/s^2. This is `g(X)` of the paper's eq. (9): the specific force of a body at rest in
/// ECEF is `-gravity_ecef(r)`.
pub fn gravity_ecef(r: &Vector3<f64>) -> Vector3<f64> {
    let w2 = OMEGA_IE_RADPS * OMEGA_IE_RADPS;
    gravitation_ecef(r) + Vector3::new(w2 * r.x, w2 * r.y, 0.0)
}

/// Jacobian of [`gravity_ecef`] with respect to position, 1/s^2 (central differences with a
/// 1 m step; gravity varies on a scale of the Earth's radius, so this is exact to ~1e-13).
pub fn gravity_gradient_ecef(r: &Vector3<f64>) -> Matrix3<f64> {
    let mut j = Matrix3::zeros();
    for i in 0..3 {
        let mut d = Vector3::zeros();
        d[i] = 1.0;
        let col = (gravity_ecef(&(r + d)) - gravity_ecef(&(r - d))) / 2.0;
        j.set_column(i, &col);
    }
    j
}

/// Skew-symmetric matrix such that `skew(a) * b = a x b`.
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn constants_match_the_oracle() {
        assert!((WGS84_E2 - 6.694_379_990_14e-3).abs() < 1e-14);
        // Somigliana's k from its definition.
        let k = (WGS84_B_M * GAMMA_P_MPS2 - WGS84_A_M * GAMMA_E_MPS2) / (WGS84_A_M * GAMMA_E_MPS2);
        assert!((k - SOMIGLIANA_K).abs() < 1e-11, "{k}");
        assert!(
            (somigliana_gravity_mps2(core::f64::consts::FRAC_PI_2) - GAMMA_P_MPS2).abs() < 1e-9
        );
    }

    /// J2 gravity differs from Somigliana normal gravity by a few mGal (ins-oracles.md:
    /// -4.4 mGal at the equator, +4.8 at 45 deg, -11.8 at the pole).
    #[test]
    fn j2_gravity_against_somigliana() {
        for (lat_deg, expect_mgal) in [(0.0, -4.4), (45.0, 4.8), (90.0, -11.8)] {
            let g = Geodetic::from_degrees(lat_deg, 10.0, 0.0);
            let r = geodetic_to_ecef(&g);
            let down = c_ned_to_ecef(g.lat_rad, g.lon_rad).column(2).into_owned();
            let gd = gravity_ecef(&r).dot(&down);
            let diff_mgal = (gd - somigliana_gravity_mps2(g.lat_rad)) * 1e5;
            assert!(
                (diff_mgal - expect_mgal).abs() < 0.3,
                "lat {lat_deg}: {diff_mgal} mGal"
            );
            // Gravity is normal to the ellipsoid to within the J2 model's deflection (< 10 urad).
            let g_vec = gravity_ecef(&r);
            let tilt = (g_vec.normalize() - down).norm();
            assert!(tilt < 1e-5, "tilt {tilt}");
        }
    }

    #[test]
    fn ned_frame_is_orthonormal_and_down_points_inward() {
        let c = c_ned_to_ecef(0.9, 0.6);
        assert!((c.transpose() * c - Matrix3::identity()).norm() < 1e-15);
        assert!((c.determinant() - 1.0).abs() < 1e-15);
        let r = geodetic_to_ecef(&Geodetic {
            lat_rad: 0.9,
            lon_rad: 0.6,
            height_m: 0.0,
        });
        assert!(c.column(2).dot(&r.normalize()) < -0.99);
    }

    proptest! {
        #[test]
        fn geodetic_round_trip(lat in -89.9f64..89.9, lon in -180.0f64..180.0, h in -1000.0f64..1.0e6) {
            let g = Geodetic::from_degrees(lat, lon, h);
            let back = ecef_to_geodetic(&geodetic_to_ecef(&g));
            prop_assert!((back.lat_rad - g.lat_rad).abs() < 1e-11);
            prop_assert!((back.lon_rad - g.lon_rad).abs() < 1e-11);
            prop_assert!((back.height_m - g.height_m).abs() < 1e-5);
        }
    }

    #[test]
    fn gravity_gradient_matches_free_air_gradient() {
        let g = Geodetic::from_degrees(55.75, 37.62, 200.0);
        let r = geodetic_to_ecef(&g);
        let down = c_ned_to_ecef(g.lat_rad, g.lon_rad).column(2).into_owned();
        let dg = gravity_gradient_ecef(&r) * (-down); // one metre up
        // Free-air gradient about -3.086e-6 1/s^2 (0.3086 mGal/m).
        let vertical = dg.dot(&down);
        assert!((vertical + 3.086e-6).abs() < 0.05e-6, "{vertical}");
    }
}
