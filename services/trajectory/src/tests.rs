use super::*;
use navbox_common::units::G0_MPS2;

fn all() -> Vec<Box<dyn Trajectory>> {
    [
        TrajectoryKind::Static,
        TrajectoryKind::PaperHd,
        TrajectoryKind::Aircraft,
        TrajectoryKind::Car,
    ]
    .into_iter()
    .map(|k| {
        let mut c = TrajectoryConfig::new(k);
        if k == TrajectoryKind::Static {
            c.heading_deg = 33.0;
        }
        build(&c).unwrap()
    })
    .collect()
}

/// Deterministic pseudo-random times in [0, 600) s (LCG; no rand dependency here).
fn times(n: usize) -> Vec<f64> {
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (s >> 11) as f64 / (1u64 << 53) as f64 * 600.0
        })
        .collect()
}

/// 4th-order central difference of a vector function.
fn d4(f: impl Fn(f64) -> Vector3<f64>, t: f64, h: f64) -> Vector3<f64> {
    (-f(t + 2.0 * h) + 8.0 * f(t + h) - 8.0 * f(t - h) + f(t - 2.0 * h)) / (12.0 * h)
}

/// Finite differences of pos/vel/acc match vel/acc/jerk. Truncation error of the 4th-order
/// stencil is ~h^4/30 x^(5); position differences are limited by the ~1e-9 m resolution of
/// ECEF coordinates near 6.4e6 m (hence the larger step and tolerance there); vel/acc
/// differences by the rounding of `t` near 600 s (ulp 1.1e-13 s): tolerance 1e-10 relative
/// to the size of the differentiated quantity.
#[test]
fn derivatives_are_consistent() {
    for tr in all() {
        let (mut ev, mut ea, mut ej) = (0.0f64, 0.0f64, 0.0f64);
        let (mut vmax, mut amax) = (0.0f64, 0.0f64);
        for t in times(50) {
            let s = tr.truth(t);
            vmax = vmax.max(s.vel_ecef_mps.norm());
            amax = amax.max(s.acc_ecef_mps2.norm());
            let v = d4(|x| tr.truth(x).pos_ecef_m - s.pos_ecef_m, t, 1e-2);
            let a = d4(|x| tr.truth(x).vel_ecef_mps, t, 1e-3);
            let j = d4(|x| tr.truth(x).acc_ecef_mps2, t, 1e-3);
            ev = ev.max((v - s.vel_ecef_mps).norm());
            ea = ea.max((a - s.acc_ecef_mps2).norm());
            ej = ej.max((j - s.jerk_ecef_mps3).norm());
        }
        println!(
            "{}: max FD error vel {ev:.2e} m/s, acc {ea:.2e} m/s^2, jerk {ej:.2e} m/s^3",
            tr.name()
        );
        assert!(ev < 2e-6, "{} vel {ev}", tr.name());
        assert!(ea < 1e-10 * (1.0 + vmax), "{} acc {ea}", tr.name());
        assert!(ej < 1e-10 * (1.0 + amax), "{} jerk {ej}", tr.name());
    }
}

/// Integrating omega_eb_body = omega_ib_body - C_e^b w_ie over 1 s (1e-4 s steps, midpoint
/// quaternion exponential, body-side multiplication) reproduces q(t + 1).
#[test]
fn attitude_integrates_to_the_quaternion() {
    let w_ie = earth::omega_ie_ecef();
    for tr in all() {
        let mut worst = 0.0f64;
        for t0 in times(4) {
            let mut q = tr.truth(t0).q_body_to_ecef;
            let n = 10_000;
            let dt = 1.0 / n as f64;
            for k in 0..n {
                let s = tr.truth(t0 + (k as f64 + 0.5) * dt);
                let w_eb = s.omega_ib_body_radps - s.q_body_to_ecef.inverse_transform_vector(&w_ie);
                q *= UnitQuaternion::from_scaled_axis(w_eb * dt);
            }
            let err = q.angle_to(&tr.truth(t0 + 1.0).q_body_to_ecef);
            worst = worst.max(err);
        }
        println!("{}: attitude integration error {worst:.2e} rad", tr.name());
        assert!(worst < 1e-9, "{}: {worst}", tr.name());
    }
}

#[test]
fn static_specific_force_is_minus_gravity() {
    let mut c = TrajectoryConfig::new(TrajectoryKind::Static);
    c.height_m = 0.0;
    c.heading_deg = 33.0;
    let tr = build(&c).unwrap();
    let s = tr.truth(123.0);
    let g = earth::gravity_ecef(&s.pos_ecef_m);
    let expect = -s.q_body_to_ecef.inverse_transform_vector(&g);
    assert!((s.specific_force_body_mps2 - expect).norm() < 1e-14);
    let f = s.specific_force_body_mps2.norm();
    println!("static |f| at 55.75 deg, h = 0: {f:.6} m/s^2");
    assert!((f - 9.815).abs() < 1e-3, "{f}");
    // Level: f points up (-Z body), horizontal components only from the J2 deflection.
    assert!(s.specific_force_body_mps2.xy().norm() < 1e-4 && s.specific_force_body_mps2.z < 0.0);
    // Rate = Earth rate in body axes.
    assert!((s.omega_ib_body_radps.norm() - earth::OMEGA_IE_RADPS).abs() < 1e-18);
    assert_eq!(s.vel_ecef_mps, Vector3::zeros());
    // Heading 33 deg: body X in NED is (cos 33, sin 33, 0).
    let cn = earth::c_ned_to_ecef(c.lat_deg.to_radians(), c.lon_deg.to_radians());
    let x_ned = cn.transpose() * (s.q_body_to_ecef * Vector3::x());
    let h = 33f64.to_radians();
    assert!((x_ned - Vector3::new(h.cos(), h.sin(), 0.0)).norm() < 1e-15);
}

#[test]
fn paper_hd_peaks_and_start() {
    let tr = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).unwrap();
    let n = 100_000;
    let period = 2.0 * core::f64::consts::PI;
    let (mut pa, mut pj) = (0.0f64, 0.0f64);
    for k in 0..=n {
        let s = tr.truth(period * k as f64 / n as f64);
        pa = pa.max(s.acc_ecef_mps2.norm());
        pj = pj.max(s.jerk_ecef_mps3.norm());
    }
    let (ra, rj) = (pa / (50.0 * G0_MPS2), pj / (50.0 * G0_MPS2));
    println!(
        "paper-hd: peak |acc| = {:.6} g, peak |jerk| = {:.6} g/s",
        pa / G0_MPS2,
        pj / G0_MPS2
    );
    assert!((ra - 1.0).abs() < 1e-3 && (rj - 1.0).abs() < 1e-3);
    // t = 0: at the start point, velocity A w u, u at az 45 / el 30 deg.
    let s0 = tr.truth(0.0);
    let c = TrajectoryConfig::new(TrajectoryKind::PaperHd);
    let r0 = earth::geodetic_to_ecef(&Geodetic::from_degrees(c.lat_deg, c.lon_deg, c.height_m));
    assert!((s0.pos_ecef_m - r0).norm() < 1e-9);
    let cn = earth::c_ned_to_ecef(c.lat_deg.to_radians(), c.lon_deg.to_radians());
    let v_ned = cn.transpose() * s0.vel_ecef_mps;
    let (az, el) = (45f64.to_radians(), 30f64.to_radians());
    let a_m = 50.0 * G0_MPS2;
    let expect = a_m * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), -el.sin());
    assert!((v_ned - expect).norm() < 1e-9, "{v_ned}");
    assert!((v_ned.norm() - 490.3325).abs() < 1e-9);
}

#[test]
fn aircraft_is_moderate() {
    let tr = build(&TrajectoryConfig::new(TrajectoryKind::Aircraft)).unwrap();
    let c = TrajectoryConfig::new(TrajectoryKind::Aircraft);
    let cn = earth::c_ned_to_ecef(c.lat_deg.to_radians(), c.lon_deg.to_radians());
    let q_ne = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(cn));
    let (mut pa, mut roll_max, mut yaw_max, mut vmin, mut vmax) =
        (0.0f64, 0.0f64, 0.0f64, 1e9f64, 0.0f64);
    for k in 0..=4000 {
        let s = tr.truth(k as f64 * 0.1);
        pa = pa.max(s.acc_ecef_mps2.norm());
        let v = s.vel_ecef_mps.norm();
        vmin = vmin.min(v);
        vmax = vmax.max(v);
        let (r, _p, y) = (q_ne.inverse() * s.q_body_to_ecef).euler_angles();
        roll_max = roll_max.max(r.abs());
        yaw_max = yaw_max.max(y.abs());
        // Body X along the velocity.
        let x = s.q_body_to_ecef * Vector3::x();
        assert!((x - s.vel_ecef_mps / v).norm() < 1e-12);
    }
    println!(
        "aircraft: peak |acc| {pa:.3} m/s^2, |roll| <= {:.2} deg, |yaw| <= {:.2} deg, speed {vmin:.2}..{vmax:.2} m/s",
        roll_max.to_degrees(),
        yaw_max.to_degrees()
    );
    assert!(pa > 1.0 && pa < 5.0);
    assert!(roll_max.to_degrees() > 10.0 && roll_max.to_degrees() < 20.0);
    assert!(yaw_max.to_degrees() > 20.0 && yaw_max.to_degrees() < 35.0);
}

/// Gauss-Legendre increments against a fine midpoint sum (1e5 cells; its error is
/// ~h^2/24 |f''| per unit time, < 1e-12 relative here).
#[test]
fn true_increments_match_fine_sum() {
    for tr in all() {
        for (t0, t1) in [(3.0, 3.001), (10.0, 10.7), (100.0, 101.3)] {
            let (dth, dv) = true_increments(tr.as_ref(), t0, t1);
            let n = 100_000;
            let h = (t1 - t0) / n as f64;
            let (mut sth, mut sv) = (Vector3::zeros(), Vector3::zeros());
            for k in 0..n {
                let s = tr.truth(t0 + (k as f64 + 0.5) * h);
                sth += s.omega_ib_body_radps * h;
                sv += s.specific_force_body_mps2 * h;
            }
            let eth = (dth - sth).norm() / sth.norm();
            let ev = (dv - sv).norm() / sv.norm();
            println!(
                "{} ({t0},{t1}]: rel diff dtheta {eth:.1e}, dv {ev:.1e}",
                tr.name()
            );
            assert!(eth < 1e-9 && ev < 1e-9, "{}: {eth} {ev}", tr.name());
        }
        assert_eq!(true_increments(tr.as_ref(), 5.0, 5.0).0, Vector3::zeros());
    }
}

#[test]
fn config_parses_and_names_bad_keys() {
    let c: TrajectoryConfig = toml::from_str("kind = \"paper-hd\"\npeak_accel_g = 20.0\n").unwrap();
    assert_eq!(c.kind, TrajectoryKind::PaperHd);
    assert_eq!(c.lat_deg, 55.75);
    assert!(build(&c).is_ok());
    let e = toml::from_str::<TrajectoryConfig>("kind = \"static\"\nspeed = 3.0\n").unwrap_err();
    assert!(e.to_string().contains("unknown field `speed`"), "{e}");
    assert!(toml::from_str::<TrajectoryConfig>("kind = \"boat\"\n").is_err());

    let mut c = TrajectoryConfig::new(TrajectoryKind::PaperHd);
    c.peak_accel_g = Some(0.0);
    assert_eq!(
        build(&c).err().unwrap().to_string(),
        "scenario: trajectory.peak_accel_g: must be > 0"
    );
    let mut c = TrajectoryConfig::new(TrajectoryKind::Static);
    c.speed_mps = Some(100.0);
    assert_eq!(
        c.validate().unwrap_err().to_string(),
        "scenario: trajectory.speed_mps: is a parameter of kind `aircraft`, not of `static`"
    );
    let mut c = TrajectoryConfig::new(TrajectoryKind::Aircraft);
    c.lat_deg = 91.0;
    assert_eq!(c.validate().unwrap_err().key, "trajectory.lat_deg");
    let mut c = TrajectoryConfig::new(TrajectoryKind::PaperHd);
    c.pitch_amplitude_deg = Some(85.0);
    assert_eq!(
        c.validate().unwrap_err().key,
        "trajectory.pitch_amplitude_deg"
    );
    let mut c = TrajectoryConfig::new(TrajectoryKind::Aircraft);
    c.weave_omega_radps = Some(f64::NAN);
    assert_eq!(
        c.validate().unwrap_err().key,
        "trajectory.weave_omega_radps"
    );

    let names: Vec<&str> = list().iter().map(|(n, _)| *n).collect();
    let built: Vec<&str> = all().iter().map(|t| t.name()).collect();
    assert_eq!(names, built);
}

/// The car: at rest at the start and in its stops, cruise and turn speeds, accelerations of
/// a car (peak longitudinal 2 m/s^2, lateral ~3.9 m/s^2 in the 45 deg/s turns), continuous
/// across the cycle boundary, and back at the start heading after a cycle.
#[test]
fn car_drives_blocks_with_stops_and_sharp_turns() {
    let c = TrajectoryConfig::new(TrajectoryKind::Car);
    let tr = build(&c).unwrap();
    let s0 = tr.truth(0.0);
    assert!(s0.vel_ecef_mps.norm() < 1e-12);
    assert_eq!(tr.truth(-5.0).pos_ecef_m, s0.pos_ecef_m);
    let (mut vmax, mut along, mut lat, mut rate, mut stopped_s) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0);
    let dt = 0.01;
    let n = 40_000;
    for k in 0..n {
        let s = tr.truth(k as f64 * dt);
        let v = s.vel_ecef_mps.norm();
        vmax = vmax.max(v);
        if v < 1e-6 {
            stopped_s += dt;
        }
        if v > 1e-3 {
            let u = s.vel_ecef_mps / v;
            along = along.max(s.acc_ecef_mps2.dot(&u).abs());
            lat = lat.max((s.acc_ecef_mps2 - u * s.acc_ecef_mps2.dot(&u)).norm());
        }
        rate = rate.max(s.omega_ib_body_radps.z.abs());
    }
    assert!((vmax - 12.0).abs() < 1e-6, "{vmax}");
    assert!((along - 2.0).abs() < 0.05, "longitudinal {along}");
    assert!(lat > 3.0 && lat < 4.5, "lateral {lat}");
    assert!(
        (rate.to_degrees() - 45.0).abs() < 0.5,
        "yaw rate {}",
        rate.to_degrees()
    );
    assert!(stopped_s > 20.0, "stopped {stopped_s} s in 400 s");
    // Continuity and periodic heading: find the cycle from the config's plan by its stops.
    let car = profiles::Car::from_config(&c).unwrap().cycle_s;
    assert!((car - 182.4).abs() < 1e-9, "{car}");
    let a = tr.truth(car - 1e-6);
    let b = tr.truth(car + 1e-6);
    assert!((a.pos_ecef_m - b.pos_ecef_m).norm() < 1e-4);
    assert!(a.q_body_to_ecef.angle_to(&s0.q_body_to_ecef) < 1e-6);
}
