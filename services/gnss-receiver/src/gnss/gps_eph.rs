//! GPS broadcast ephemeris: satellite position, velocity and clock (IS-GPS-200 section
//! 20.3.3.3.3 and Table 20-IV; velocity by analytic differentiation of the same model).
//!
//! Frame: WGS-84 ECEF at the instant of evaluation (the caller rotates for Earth rotation
//! during signal flight). Angles in the RINEX file are already radians.

use super::SatState;
use super::time::GpsTime;
use nalgebra::Vector3;

/// Earth's gravitational constant for GPS orbits, m^3/s^2 (IS-GPS-200 Table 20-IV).
pub const GM_GPS_M3PS2: f64 = 3.986_005e14;
/// Earth rotation rate for GPS orbits, rad/s (IS-GPS-200: 7.2921151467e-5; navbox's
/// `OMEGA_IE_RADPS` is the rounded 7.292115e-5, which differs by 3 mm over 2 h of tk).
pub const OMEGA_E_GPS_RADPS: f64 = 7.292_115_146_7e-5;
/// Relativistic clock constant F = -2 sqrt(GM) / c^2, s/m^(1/2) (IS-GPS-200 20.3.3.3.3.1).
pub const F_REL_S_PER_SQRTM: f64 = -4.442_807_633e-10;

/// One GPS broadcast ephemeris record (RINEX units: s, rad, m).
#[derive(Debug, Clone, PartialEq)]
pub struct GpsEphemeris {
    pub prn: u8,
    /// Time of clock (GPS time).
    pub toc: GpsTime,
    pub af0_s: f64,
    pub af1_s_s: f64,
    pub af2_s_s2: f64,
    pub iode: u32,
    pub crs_m: f64,
    pub delta_n_radps: f64,
    pub m0_rad: f64,
    pub cuc_rad: f64,
    /// Eccentricity.
    pub e: f64,
    pub cus_rad: f64,
    pub sqrt_a_sqrtm: f64,
    /// Time of ephemeris (GPS time, week from the record's GPS week field).
    pub toe: GpsTime,
    pub cic_rad: f64,
    pub omega0_rad: f64,
    pub cis_rad: f64,
    pub i0_rad: f64,
    pub crc_m: f64,
    /// Argument of perigee.
    pub omega_rad: f64,
    pub omega_dot_radps: f64,
    pub idot_radps: f64,
    /// GPS week of toe (continuous).
    pub week: u32,
    /// SV accuracy (URA), m.
    pub sv_accuracy_m: f64,
    /// SV health word, 0 = all signals OK.
    pub health: u32,
    /// L1-L2 group delay differential TGD, s.
    pub tgd_s: f64,
    pub iodc: u32,
    pub transmission_tow_s: f64,
    /// Curve-fit interval, h (0 when not given: 4 h).
    pub fit_interval_h: f64,
    /// First line of the record in its file, for diagnostics.
    pub source_line: usize,
}

/// Solves Kepler's equation E - e sin E = M by Newton iteration (|dE| < 1e-14 rad).
pub fn eccentric_anomaly(m_rad: f64, e: f64) -> f64 {
    let mut ek = m_rad;
    for _ in 0..30 {
        let d = (ek - e * ek.sin() - m_rad) / (1.0 - e * ek.cos());
        ek -= d;
        if d.abs() < 1e-14 {
            break;
        }
    }
    ek
}

impl GpsEphemeris {
    /// Satellite state at GPS time `t` (transmit time): ECEF position and velocity, clock
    /// offset including the relativistic term F e sqrt(A) sin E, and TGD for L1 users
    /// (`clock_bias_s - group_delay_l1_s` is the L1 C/A satellite clock correction).
    pub fn state_at(&self, t: GpsTime) -> SatState {
        let a = self.sqrt_a_sqrtm * self.sqrt_a_sqrtm;
        let n0 = (GM_GPS_M3PS2 / (a * a * a)).sqrt();
        let tk = t.diff_s(self.toe);
        let n = n0 + self.delta_n_radps;
        let m = self.m0_rad + n * tk;
        let ek = eccentric_anomaly(m, self.e);
        let (se, ce) = ek.sin_cos();
        let e = self.e;
        let sq = (1.0 - e * e).sqrt();
        let nu = (sq * se).atan2(ce - e);
        let phi = nu + self.omega_rad;
        let (s2, c2) = (2.0 * phi).sin_cos();
        let du = self.cus_rad * s2 + self.cuc_rad * c2;
        let dr = self.crs_m * s2 + self.crc_m * c2;
        let di = self.cis_rad * s2 + self.cic_rad * c2;
        let u = phi + du;
        let r = a * (1.0 - e * ce) + dr;
        let inc = self.i0_rad + di + self.idot_radps * tk;
        let (su, cu) = u.sin_cos();
        let xp = r * cu;
        let yp = r * su;
        let omega_k_dot = self.omega_dot_radps - OMEGA_E_GPS_RADPS;
        let om = self.omega0_rad + omega_k_dot * tk - OMEGA_E_GPS_RADPS * self.toe.tow_s();
        let (so, co) = om.sin_cos();
        let (si, ci) = inc.sin_cos();
        let pos = Vector3::new(xp * co - yp * ci * so, xp * so + yp * ci * co, yp * si);

        // Rates.
        let one_m_ecos = 1.0 - e * ce;
        let e_dot = n / one_m_ecos;
        let nu_dot = e_dot * sq / one_m_ecos;
        let u_dot = nu_dot * (1.0 + 2.0 * (self.cus_rad * c2 - self.cuc_rad * s2));
        let r_dot = a * e * se * e_dot + 2.0 * nu_dot * (self.crs_m * c2 - self.crc_m * s2);
        let i_dot = self.idot_radps + 2.0 * nu_dot * (self.cis_rad * c2 - self.cic_rad * s2);
        let xp_dot = r_dot * cu - r * u_dot * su;
        let yp_dot = r_dot * su + r * u_dot * cu;
        let vel = Vector3::new(
            xp_dot * co - yp_dot * ci * so + yp * si * so * i_dot - pos.y * omega_k_dot,
            xp_dot * so + yp_dot * ci * co - yp * si * co * i_dot + pos.x * omega_k_dot,
            yp_dot * si + yp * ci * i_dot,
        );

        let dtc = t.diff_s(self.toc);
        let rel = F_REL_S_PER_SQRTM * e * self.sqrt_a_sqrtm * se;
        let rel_dot = F_REL_S_PER_SQRTM * e * self.sqrt_a_sqrtm * ce * e_dot;
        SatState {
            pos_ecef_m: pos,
            vel_ecef_mps: vel,
            clock_bias_s: self.af0_s + self.af1_s_s * dtc + self.af2_s_s2 * dtc * dtc + rel,
            clock_drift_s_s: self.af1_s_s + 2.0 * self.af2_s_s2 * dtc + rel_dot,
            group_delay_l1_s: self.tgd_s,
            sisre_sigma_m: self.sv_accuracy_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gnss::rinex_nav::read_nav;
    use std::path::Path;

    fn nav_12n() -> crate::gnss::NavData {
        read_nav(&Path::new(env!("CARGO_MANIFEST_DIR")).join("data/rinex/brdc3050.12n")).unwrap()
    }

    /// Two-body + J2 acceleration in ECEF (rotating frame), GPS constants; an independent
    /// dynamic model used to propagate the broadcast state.
    fn accel_ecef(r: &Vector3<f64>, v: &Vector3<f64>) -> Vector3<f64> {
        const J2: f64 = 1.082_626_68e-3;
        const AE: f64 = 6_378_137.0;
        let w = OMEGA_E_GPS_RADPS;
        let r2 = r.norm_squared();
        let rn = r2.sqrt();
        let k = 1.5 * J2 * AE * AE / r2;
        let z2 = r.z * r.z / r2;
        let c = -GM_GPS_M3PS2 / (r2 * rn);
        Vector3::new(
            c * r.x * (1.0 + k * (1.0 - 5.0 * z2)) + w * w * r.x + 2.0 * w * v.y,
            c * r.y * (1.0 + k * (1.0 - 5.0 * z2)) + w * w * r.y - 2.0 * w * v.x,
            c * r.z * (1.0 + k * (3.0 - 5.0 * z2)),
        )
    }

    fn rk4(mut r: Vector3<f64>, mut v: Vector3<f64>, dt: f64, steps: usize) -> Vector3<f64> {
        let h = dt / steps as f64;
        for _ in 0..steps {
            let (k1r, k1v) = (v, accel_ecef(&r, &v));
            let (k2r, k2v) = (
                v + k1v * h / 2.0,
                accel_ecef(&(r + k1r * h / 2.0), &(v + k1v * h / 2.0)),
            );
            let (k3r, k3v) = (
                v + k2v * h / 2.0,
                accel_ecef(&(r + k2r * h / 2.0), &(v + k2v * h / 2.0)),
            );
            let (k4r, k4v) = (v + k3v * h, accel_ecef(&(r + k3r * h), &(v + k3v * h)));
            r += (k1r + 2.0 * k2r + 2.0 * k3r + k4r) * h / 6.0;
            v += (k1v + 2.0 * k2v + 2.0 * k3v + k4v) * h / 6.0;
        }
        r
    }

    /// (a) With the perturbation terms zeroed, the model is a pure Kepler orbit in an
    /// inertial frame: energy and angular momentum match a and e to 1e-12 relative, and the
    /// ECEF velocity + omega x r is that inertial velocity.
    #[test]
    fn pure_kepler_orbit_satisfies_vis_viva_and_angular_momentum() {
        let nav = nav_12n();
        let mut e = nav.gps[&1][0].clone();
        e.crs_m = 0.0;
        e.crc_m = 0.0;
        e.cus_rad = 0.0;
        e.cuc_rad = 0.0;
        e.cis_rad = 0.0;
        e.cic_rad = 0.0;
        e.idot_radps = 0.0;
        e.delta_n_radps = 0.0;
        e.omega_dot_radps = 0.0;
        e.e = 0.02; // a more eccentric orbit stresses the anomaly terms
        let a = e.sqrt_a_sqrtm.powi(2);
        let w = Vector3::new(0.0, 0.0, OMEGA_E_GPS_RADPS);
        for k in -8..=8 {
            let t = e.toe.add_s(900.0 * f64::from(k));
            let s = e.state_at(t);
            let r = s.pos_ecef_m;
            let vi = s.vel_ecef_mps + w.cross(&r);
            let energy = vi.norm_squared() / 2.0 - GM_GPS_M3PS2 / r.norm();
            let expect = -GM_GPS_M3PS2 / (2.0 * a);
            assert!(((energy - expect) / expect).abs() < 1e-12, "energy k={k}");
            let h = r.cross(&vi).norm();
            let h_expect = (GM_GPS_M3PS2 * a * (1.0 - e.e * e.e)).sqrt();
            assert!(((h - h_expect) / h_expect).abs() < 1e-12, "h k={k}");
        }
    }

    /// The analytic velocity and clock drift are the derivatives of position and clock
    /// (central differences, +-0.5 s) on every record of the day.
    #[test]
    fn velocity_and_drift_are_derivatives_of_position_and_clock() {
        let nav = nav_12n();
        let mut worst = (0.0f64, 0.0f64);
        for e in nav.gps.values().flatten() {
            let t = e.toe.add_s(1234.5);
            let s = e.state_at(t);
            let sp = e.state_at(t.add_s(0.5));
            let sm = e.state_at(t.add_s(-0.5));
            let vnum = sp.pos_ecef_m - sm.pos_ecef_m;
            let dnum = sp.clock_bias_s - sm.clock_bias_s;
            worst.0 = worst.0.max((vnum - s.vel_ecef_mps).norm());
            worst.1 = worst.1.max((dnum - s.clock_drift_s_s).abs());
        }
        assert!(worst.0 < 1e-3, "velocity error {} m/s", worst.0);
        assert!(worst.1 < 1e-15, "drift error {} s/s", worst.1);
    }

    /// (b) Numerical integration of two-body + J2 motion from the broadcast state at toe
    /// reproduces the broadcast positions 15 min either side to a few metres (the remainder
    /// is luni-solar and higher harmonics, ~2e-6 m/s^2 -> ~1 m over 15 min, and the
    /// broadcast fit error).
    #[test]
    fn broadcast_orbit_matches_j2_integration_over_15_min() {
        let nav = nav_12n();
        let mut worst = 0.0f64;
        let mut n = 0;
        for e in nav.gps.values().flatten().filter(|e| e.health == 0) {
            let s0 = e.state_at(e.toe);
            for dt in [-900.0, 900.0] {
                let r_int = rk4(s0.pos_ecef_m, s0.vel_ecef_mps, dt, 90);
                let r_bc = e.state_at(e.toe.add_s(dt)).pos_ecef_m;
                worst = worst.max((r_int - r_bc).norm());
                n += 1;
            }
        }
        eprintln!("GPS broadcast vs J2 integration over 15 min: worst {worst:.2} m over {n} arcs");
        assert!(n > 300);
        assert!(worst < 5.0, "worst {worst} m");
    }

    /// (c) Consecutive broadcast records of a satellite are independent fits of the same
    /// orbit and clock by the control segment: half-way between their toe they agree to
    /// the broadcast accuracy (~1 m, ~1-2 ns).
    #[test]
    fn consecutive_ephemerides_agree_at_their_midpoint() {
        let nav = nav_12n();
        let (mut dpos, mut dclk) = (Vec::new(), Vec::new());
        for recs in nav.gps.values() {
            for w in recs.windows(2) {
                let gap = w[1].toe.diff_s(w[0].toe);
                if w[0].health != 0 || w[1].health != 0 || !(3600.0..=7200.0).contains(&gap) {
                    continue;
                }
                let t = w[0].toe.add_s(gap / 2.0);
                let (a, b) = (w[0].state_at(t), w[1].state_at(t));
                dpos.push((a.pos_ecef_m - b.pos_ecef_m).norm());
                dclk.push((a.clock_bias_s - b.clock_bias_s).abs());
            }
        }
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        let (rp, rc) = (rms(&dpos), rms(&dclk));
        eprintln!(
            "GPS consecutive-ephemeris midpoint agreement: {} pairs, position RMS {rp:.2} m max {:.2} m, clock RMS {:.2} ns max {:.2} ns",
            dpos.len(),
            dpos.iter().fold(0.0f64, |m, x| m.max(*x)),
            rc * 1e9,
            dclk.iter().fold(0.0f64, |m, x| m.max(*x)) * 1e9
        );
        let mut sorted = dclk.clone();
        sorted.sort_by(f64::total_cmp);
        let med = sorted[sorted.len() / 2];
        eprintln!("  clock median {:.2} ns", med * 1e9);
        assert!(dpos.len() > 200);
        // Clock: a few satellites' clocks wander by tens of ns between uploads, so the
        // median carries the test and the RMS bound is loose.
        assert!(
            rp < 1.5 && med < 2e-9 && rc < 6e-9,
            "rms {rp} m, clock rms {rc} s median {med} s"
        );
    }
}
