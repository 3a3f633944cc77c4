//! GLONASS broadcast ephemeris: state vector at tb integrated with 4th-order Runge-Kutta
//! through the simplified equations of motion of the GLONASS ICD edition 5.1, appendix
//! A.3.1.2 (central field + J2 in the rotating PZ-90 frame, luni-solar accelerations taken
//! constant at their broadcast values), step <= 60 s; clock -tau_n + gamma_n (t - tb).
//!
//! Lookups are cheap: each record carries a [`GloStateGrid`], built on its first lookup,
//! holding the states integrated from tb in single 60 s RK4 steps to every node tb + k*60 s,
//! |k| <= [`GRID_HALF_NODES`]. A lookup at t starts from the nearest node and integrates the
//! remainder (|t - node| <= 30 s inside the grid: one RK4 step). The grid is a pure function
//! of the record's state vector and is checked against it at every lookup (a record whose
//! fields were changed after its grid was built steps from tb to the node with the very same
//! arithmetic), so `state_at` is a pure function of (record, t), bit for bit, whatever the
//! call history. Against the equal-step integration from tb (the former lookup) the
//! difference is RK4 truncation only, about 1e-4 m.
//!
//! PZ-90.11 is treated as WGS-84 (agreement at the few-cm level, far below broadcast error).
//! Time: `tb` is held in GPS time (the RINEX epoch is UTC; the parser adds the leap seconds).
//! The GLONASS system-time offset to GPS time (tau_GPS, tens of ns) is not applied here: the
//! PVT absorbs it in its GLONASS clock term.

use super::SatState;
use super::time::GpsTime;
use nalgebra::Vector3;
use std::fmt;
use std::sync::{Arc, OnceLock};

/// PZ-90 Earth gravitational constant, m^3/s^2.
pub const GM_PZ90_M3PS2: f64 = 398_600.441_8e9;
/// PZ-90 second zonal harmonic J2^0.
pub const J2_PZ90: f64 = 1_082_625.75e-9;
/// PZ-90 semi-major axis, m.
pub const AE_PZ90_M: f64 = 6_378_136.0;
/// PZ-90 Earth rotation rate, rad/s.
pub const OMEGA_PZ90_RADPS: f64 = 7.292_115e-5;
/// Maximum integration step, s (ICD recommends <= 60 s... RK4 local error ~1e-5 m here).
pub const MAX_STEP_S: f64 = 60.0;
/// Node spacing of the precomputed [`GloStateGrid`], s (one [`MAX_STEP_S`] step per node).
pub const GRID_STEP_S: f64 = MAX_STEP_S;
/// Grid nodes each side of tb: |t - tb| <= 31 * 60 s = 1860 s is reached from a node in one
/// step of at most 30 s (covers the 1200 s selection window and a 30-minute propagation to
/// the next record); beyond, the remainder is integrated in equal steps <= 60 s from the
/// outermost node.
pub const GRID_HALF_NODES: usize = 31;

/// One GLONASS broadcast ephemeris record, SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct GloEphemeris {
    /// Orbital slot number.
    pub slot: u8,
    /// Reference epoch tb, converted to GPS time.
    pub tb: GpsTime,
    /// tau_n: satellite clock offset to GLONASS time in the ICD sign (the file holds -tau_n), s.
    pub tau_n_s: f64,
    /// gamma_n: relative frequency offset.
    pub gamma_n: f64,
    /// Message frame time tk as given in the file (s of the UTC day or week), informative.
    pub tk_s: f64,
    /// Position at tb, PZ-90 ~ WGS-84 ECEF, m.
    pub pos_ecef_m: Vector3<f64>,
    /// Velocity at tb relative to ECEF, m/s.
    pub vel_ecef_mps: Vector3<f64>,
    /// Luni-solar acceleration at tb, m/s^2.
    pub acc_lunisolar_ecef_mps2: Vector3<f64>,
    /// Health flag Bn (0 = OK).
    pub health: u32,
    /// Frequency channel number k (-7..=+6; older files up to +13).
    pub freq_num: i8,
    /// Age of operational information, days.
    pub age_days: u32,
    /// First line of the record in its file.
    pub source_line: usize,
    /// Lazily built integrated states on the node grid (a cache: a pure function of the
    /// fields above, ignored by `==` and `Debug`). New records take `GloStateGrid::default()`.
    pub grid: GloStateGrid,
}

/// Bits of the fields the integrated states depend on (state vector at tb and luni-solar
/// acceleration; tb itself only shifts the time axis).
type GridKey = [u64; 9];

/// The integrated states of one record on the nodes tb + k * [`GRID_STEP_S`],
/// |k| <= [`GRID_HALF_NODES`], built at most once per record (and shared by its clones).
#[derive(Clone, Default)]
pub struct GloStateGrid(OnceLock<Arc<GridNodes>>);

struct GridNodes {
    /// The fields the nodes were integrated from.
    key: GridKey,
    /// `nodes[GRID_HALF_NODES + k]`: position and velocity at tb + k h.
    nodes: Vec<(Vector3<f64>, Vector3<f64>)>,
}

impl fmt::Debug for GloStateGrid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Constant: whether the cache is filled depends on the call history.
        f.write_str("GloStateGrid")
    }
}

impl PartialEq for GloStateGrid {
    /// Always equal: the grid is derived from the record's other fields.
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Right-hand side of the ICD equations of motion in the rotating frame.
fn deriv(r: &Vector3<f64>, v: &Vector3<f64>, acc_ls: &Vector3<f64>) -> Vector3<f64> {
    let r2 = r.norm_squared();
    let rn = r2.sqrt();
    let mu = GM_PZ90_M3PS2 / (r2 * rn);
    let j = 1.5 * J2_PZ90 * GM_PZ90_M3PS2 * AE_PZ90_M * AE_PZ90_M / (r2 * r2 * rn);
    let z2 = 5.0 * r.z * r.z / r2;
    let w2 = OMEGA_PZ90_RADPS * OMEGA_PZ90_RADPS;
    Vector3::new(
        -mu * r.x - j * r.x * (1.0 - z2) + w2 * r.x + 2.0 * OMEGA_PZ90_RADPS * v.y + acc_ls.x,
        -mu * r.y - j * r.y * (1.0 - z2) + w2 * r.y - 2.0 * OMEGA_PZ90_RADPS * v.x + acc_ls.y,
        -mu * r.z - j * r.z * (3.0 - z2) + acc_ls.z,
    )
}

/// Integrates position and velocity over `dt_s` (either sign) with RK4, step <= `max_step_s`.
pub fn integrate(
    mut r: Vector3<f64>,
    mut v: Vector3<f64>,
    acc_ls: &Vector3<f64>,
    dt_s: f64,
    max_step_s: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    if dt_s == 0.0 {
        return (r, v);
    }
    let steps = (dt_s.abs() / max_step_s).ceil().max(1.0);
    let h = dt_s / steps;
    for _ in 0..steps as usize {
        (r, v) = rk4_step(r, v, acc_ls, h);
    }
    (r, v)
}

/// One classical RK4 step of length `h` (either sign).
fn rk4_step(
    r: Vector3<f64>,
    v: Vector3<f64>,
    acc_ls: &Vector3<f64>,
    h: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let k1v = deriv(&r, &v, acc_ls);
    let k1r = v;
    let k2v = deriv(&(r + k1r * (h / 2.0)), &(v + k1v * (h / 2.0)), acc_ls);
    let k2r = v + k1v * (h / 2.0);
    let k3v = deriv(&(r + k2r * (h / 2.0)), &(v + k2v * (h / 2.0)), acc_ls);
    let k3r = v + k2v * (h / 2.0);
    let k4v = deriv(&(r + k3r * h), &(v + k3v * h), acc_ls);
    let k4r = v + k3v * h;
    (
        r + (k1r + k2r * 2.0 + k3r * 2.0 + k4r) * (h / 6.0),
        v + (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (h / 6.0),
    )
}

impl GloEphemeris {
    /// Satellite state at GPS time `t` (transmit time). The clock offset is to GLONASS
    /// system time (relativistic effects are inside the broadcast tau_n, gamma_n).
    pub fn state_at(&self, t: GpsTime) -> SatState {
        let dt = t.diff_s(self.tb);
        let (r, v) = self.propagate(dt);
        SatState {
            pos_ecef_m: r,
            vel_ecef_mps: v,
            clock_bias_s: -self.tau_n_s + self.gamma_n * dt,
            clock_drift_s_s: self.gamma_n,
            group_delay_l1_s: 0.0,
            // No URA in RINEX 2 GLONASS records: a typical broadcast SISRE.
            sisre_sigma_m: 3.0,
        }
    }

    /// Position and velocity at tb + `dt_s`: from the nearest grid node, then the remainder
    /// (<= 30 s inside the grid) by [`integrate`].
    fn propagate(&self, dt_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let n = GRID_HALF_NODES as f64;
        let kf = (dt_s / GRID_STEP_S).round().clamp(-n, n);
        let k = if kf.is_nan() { 0 } else { kf as i64 };
        let rem = dt_s - k as f64 * GRID_STEP_S;
        let (r, v) = self.node(k);
        if rem == 0.0 {
            (r, v)
        } else {
            integrate(r, v, &self.acc_lunisolar_ecef_mps2, rem, MAX_STEP_S)
        }
    }

    fn grid_key(&self) -> GridKey {
        let (p, v, a) = (
            &self.pos_ecef_m,
            &self.vel_ecef_mps,
            &self.acc_lunisolar_ecef_mps2,
        );
        [p.x, p.y, p.z, v.x, v.y, v.z, a.x, a.y, a.z].map(f64::to_bits)
    }

    /// State at node tb + k h, |k| <= [`GRID_HALF_NODES`]: from the grid, or, if the fields
    /// changed since it was built, by the same single steps from tb.
    fn node(&self, k: i64) -> (Vector3<f64>, Vector3<f64>) {
        let key = self.grid_key();
        let g = self.grid.0.get_or_init(|| Arc::new(self.build_grid(key)));
        if g.key == key {
            return g.nodes[(GRID_HALF_NODES as i64 + k) as usize];
        }
        let h = GRID_STEP_S.copysign(k as f64);
        let (mut r, mut v) = (self.pos_ecef_m, self.vel_ecef_mps);
        for _ in 0..k.unsigned_abs() {
            (r, v) = rk4_step(r, v, &self.acc_lunisolar_ecef_mps2, h);
        }
        (r, v)
    }

    fn build_grid(&self, key: GridKey) -> GridNodes {
        let m = GRID_HALF_NODES;
        let acc = &self.acc_lunisolar_ecef_mps2;
        let mut nodes = vec![(self.pos_ecef_m, self.vel_ecef_mps); 2 * m + 1];
        for j in 1..=m {
            let (r, v) = nodes[m + j - 1];
            nodes[m + j] = rk4_step(r, v, acc, GRID_STEP_S);
            let (r, v) = nodes[m - j + 1];
            nodes[m - j] = rk4_step(r, v, acc, -GRID_STEP_S);
        }
        GridNodes { key, nodes }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gnss::rinex_nav::{GLO_VALIDITY_S, NavData, read_nav};
    use std::path::Path;

    fn nav_2012() -> NavData {
        read_nav(&Path::new(env!("CARGO_MANIFEST_DIR")).join("data/rinex/brdc3050.12g")).unwrap()
    }

    /// The former lookup, kept as the reference: equal steps <= 60 s all the way from tb.
    fn direct(e: &GloEphemeris, dt: f64) -> (Vector3<f64>, Vector3<f64>) {
        integrate(
            e.pos_ecef_m,
            e.vel_ecef_mps,
            &e.acc_lunisolar_ecef_mps2,
            dt,
            MAX_STEP_S,
        )
    }

    /// Bits of a state, for exact comparisons.
    fn bits(s: &SatState) -> [u64; 8] {
        let (p, v) = (&s.pos_ecef_m, &s.vel_ecef_mps);
        [
            p.x,
            p.y,
            p.z,
            v.x,
            v.y,
            v.z,
            s.clock_bias_s,
            s.clock_drift_s_s,
        ]
        .map(f64::to_bits)
    }

    /// The grid lookup equals the direct RK4 integration from tb to within 1e-3 m (in fact
    /// ~1e-4 m) for every record of the day file, across the validity window and on to the
    /// 30-minute propagation to the next record; the clock is unchanged bit for bit.
    #[test]
    fn grid_lookup_matches_direct_integration_over_the_day() {
        let nav = nav_2012();
        // Every record and a dense sweep in optimised builds (every 8th record, sparser, in
        // debug builds); the fractional step varies the phase to the node.
        let (step, every) = if cfg!(debug_assertions) {
            (29.9, 8)
        } else {
            (2.97, 1)
        };
        let span = 1800.0 + 0.5 * GRID_STEP_S;
        let (mut n, mut recs) = (0usize, 0usize);
        let (mut max_win_m, mut max_all_m, mut max_v_mps) = (0.0f64, 0.0f64, 0.0f64);
        for e in nav.glonass.values().flatten().step_by(every) {
            recs += 1;
            let nodes = (-(GRID_HALF_NODES as i32)..=GRID_HALF_NODES as i32)
                .map(|k| f64::from(k) * GRID_STEP_S);
            let sweep = (0..)
                .map(|j| -span + step * f64::from(j))
                .take_while(|dt| *dt <= span);
            for dt in nodes.chain(sweep).chain([-GLO_VALIDITY_S, GLO_VALIDITY_S]) {
                let s = e.state_at(e.tb.add_s(dt));
                let dt = e.tb.add_s(dt).diff_s(e.tb);
                let (r, v) = direct(e, dt);
                let d = (s.pos_ecef_m - r).norm();
                max_all_m = max_all_m.max(d);
                if dt.abs() <= GLO_VALIDITY_S {
                    max_win_m = max_win_m.max(d);
                }
                max_v_mps = max_v_mps.max((s.vel_ecef_mps - v).norm());
                assert_eq!(s.clock_bias_s, -e.tau_n_s + e.gamma_n * dt);
                n += 1;
            }
        }
        eprintln!(
            "GLONASS grid vs direct RK4 from tb: {recs} records, {n} lookups (|dt| <= {span} s, \
             step {step} s): max |dr| {max_win_m:.2e} m within +-{GLO_VALIDITY_S} s, \
             {max_all_m:.2e} m overall, max |dv| {max_v_mps:.2e} m/s"
        );
        assert!(recs * every > 1000, "{recs}");
        assert!(max_all_m < 1e-3, "{max_all_m}");
        assert!(max_v_mps < 1e-6, "{max_v_mps}");
    }

    /// `state_at` is a pure function of (record, t), bit for bit: lookup order, a grid built
    /// or not, a clone sharing a grid, fields changed after the grid was built (the stale grid
    /// is not used) and concurrent first lookups all give the same bits.
    #[test]
    fn lookup_is_a_pure_function_of_the_record() {
        fn send_sync<T: Send + Sync>() {}
        send_sync::<NavData>();
        let nav = nav_2012();
        let e = &nav.glonass.values().next().unwrap()[5];
        let fresh = |e: &GloEphemeris| GloEphemeris {
            grid: GloStateGrid::default(),
            ..e.clone()
        };
        let dts = [
            -4000.0, -1890.3, -1860.0, -1200.0, -30.0, -29.99, -1e-7, 0.0, 0.25, 30.0, 59.999,
            60.0, 1199.9, 1800.0, 1860.1, 4321.0,
        ];
        let at = |e: &GloEphemeris, dt: f64| bits(&e.state_at(e.tb.add_s(dt)));
        let (a, b) = (fresh(e), fresh(e));
        let fwd: Vec<_> = dts.iter().map(|&dt| at(&a, dt)).collect();
        let mut rev: Vec<_> = dts.iter().rev().map(|&dt| at(&b, dt)).collect();
        rev.reverse();
        assert_eq!(fwd, rev);
        // Concurrent first lookups on one fresh record.
        let c = fresh(e);
        let par: Vec<Vec<_>> = std::thread::scope(|sc| {
            let hs: Vec<_> = (0..4)
                .map(|i| {
                    let c = &c;
                    sc.spawn(move || {
                        let mut d = dts.to_vec();
                        d.rotate_left(i);
                        let mut out: Vec<_> = d.iter().map(|&x| (x.to_bits(), at(c, x))).collect();
                        out.sort();
                        out.into_iter().map(|(_, s)| s).collect()
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let mut sorted: Vec<_> = dts.iter().map(|&x| (x.to_bits(), at(&a, x))).collect();
        sorted.sort();
        let sorted: Vec<_> = sorted.into_iter().map(|(_, s)| s).collect();
        assert!(par.iter().all(|p| *p == sorted));
        // A clone shares the built grid; a changed clone does not use it.
        let mut m = a.clone();
        assert_eq!(m, *e);
        assert_eq!(dts.map(|dt| at(&m, dt)).to_vec(), fwd);
        m.pos_ecef_m.x += 1.0;
        m.acc_lunisolar_ecef_mps2.z = -m.acc_lunisolar_ecef_mps2.z;
        let mf = fresh(&m);
        for &dt in &dts {
            assert_eq!(at(&m, dt), at(&mf, dt), "dt {dt}");
            let (r, _) = direct(&m, m.tb.add_s(dt).diff_s(m.tb));
            let d = (m.state_at(m.tb.add_s(dt)).pos_ecef_m - r).norm();
            assert!(d < 1e-3, "dt {dt}: {d}");
        }
    }

    /// Integrating each record to the next record's tb (30 min later) lands near that
    /// record's broadcast position: the difference is the model error of constant
    /// luni-solar terms plus the two fits' errors (typically metres to tens of metres).
    #[test]
    fn integration_reaches_the_next_record() {
        let nav = nav_2012();
        let mut d = Vec::new();
        for recs in nav.glonass.values() {
            for w in recs.windows(2) {
                let gap = w[1].tb.diff_s(w[0].tb);
                if gap != 1800.0 || w[0].health != 0 || w[1].health != 0 {
                    continue;
                }
                let s = w[0].state_at(w[1].tb);
                d.push((s.pos_ecef_m - w[1].pos_ecef_m).norm());
            }
        }
        d.sort_by(f64::total_cmp);
        let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
        let med = d[d.len() / 2];
        let max = d[d.len() - 1];
        eprintln!(
            "GLONASS 30-min propagation vs next record: {} pairs, median {med:.1} m, RMS {rms:.1} m, max {max:.1} m",
            d.len()
        );
        assert!(d.len() > 300);
        assert!(med < 20.0 && rms < 40.0, "median {med} rms {rms}");
    }

    /// Step size: halving the step changes the 15-min result by far less than a millimetre.
    #[test]
    fn rk4_step_converged() {
        let r = Vector3::new(-2.380982128906e7, -8.908935546875e6, 2.209434082031e6);
        let v = Vector3::new(228.9457321167, 253.6134719849, 3556.049346924);
        let a = Vector3::new(-3.7e-6, 9.3e-7, -1.9e-6);
        let (r60, _) = integrate(r, v, &a, 900.0, 60.0);
        let (r30, _) = integrate(r, v, &a, 900.0, 30.0);
        assert!((r60 - r30).norm() < 1e-3, "{}", (r60 - r30).norm());
        // Back and forth returns to the start.
        let (rb, vb) = integrate(r60, integrate(r, v, &a, 900.0, 60.0).1, &a, -900.0, 60.0);
        assert!((rb - r).norm() < 1e-4 && (vb - v).norm() < 1e-7);
    }
}
