//! The integrated system against the paper's Table 2 and the gaps the paper admits (delay,
//! lever arm), plus integrity against injected GNSS faults. In process (the service
//! libraries without shared memory, same numbers as the three-process lockstep run).

mod common;

use navbox_experiments::evaluate::nav_figures;
use navbox_system::inproc::{InProcRun, run_in_process};
use navbox_system::scenario::load;
use serde_json::Value;

fn run(scenario: &str, set: &[&str]) -> (InProcRun, Value) {
    let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    let sc = load(scenario, &set).expect("scenario");
    let r = run_in_process(&sc).expect("run");
    let traj = navbox_trajectory::build(&sc.trajectory).unwrap();
    let f = nav_figures(traj.as_ref(), &r.solutions, &sc, r.true_errors().as_ref());
    (r, serde_json::to_value(f).unwrap())
}

fn at(v: &Value, p: &str) -> f64 {
    v.pointer(p)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("no {p} in {v}"))
}

/// A shorter Table 2 run: 300 s integrated, then a 200 s outage.
const SHORT: &[&str] = &["duration_s=500", "gnss.outages_s=[[300.0, 500.0]]"];

fn with<'a>(base: &[&'a str], more: &[&'a str]) -> Vec<&'a str> {
    base.iter().chain(more).copied().collect()
}

/// The paper's Table 2 experiment over seeds (not one golden seed): the median over 6 seeds
/// meets the paper's integrated and outage figures that are reachable (velocity, position,
/// the pivot-axis attitude; see docs/figures.md for the whole attitude and the gyro-bias tail), every
/// seed converges within 300 s and estimates its gyro bias to a quarter of its initial
/// error, and the filter is consistent (mean NIS of the velocity updates near 3).
#[test]
fn paper_table2_over_seeds_meets_the_papers_figures() {
    let sc = load("paper-table2", &[]).expect("scenario");
    let runs = navbox_experiments::mc::monte_carlo(&sc, 6, 1, 2, false, &Default::default())
        .expect("Monte Carlo");
    let col = |p: &str| -> Vec<f64> {
        let mut v: Vec<f64> = runs.iter().map(|r| at(&r.figures, p)).collect();
        v.sort_by(f64::total_cmp);
        v
    };
    let median = |p: &str| {
        let v = col(p);
        0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
    };
    for (p, bound) in [
        ("/errors/integrated/vel_mps/p95", 0.004),
        ("/errors/integrated/pos_m/p95", 0.15),
        ("/errors/integrated/att_pivot_axis_arcmin/p95", 0.4),
        ("/errors/outage/pos_m/final", 25.0),
        ("/errors/outage/vel_mps/final", 0.15),
    ] {
        assert!(
            median(p) < bound,
            "{p}: median over seeds of {:?} >= {bound}",
            col(p)
        );
    }
    for r in &runs {
        let f = &r.figures;
        assert!(at(f, "/convergence_s") <= 300.0, "seed {}: {f}", r.seed);
        let g0 = at(f, "/sensor_errors/gyro_bias_radps/initial");
        let g1 = at(f, "/sensor_errors/gyro_bias_radps/final");
        assert!(
            g1 < g0 / 4.0,
            "seed {}: gyro bias error {g0} -> {g1}",
            r.seed
        );
    }
    let nis = col("/ekf_vel_nis_mean");
    let mean = nis.iter().sum::<f64>() / nis.len() as f64;
    assert!((mean - 3.0).abs() < 0.3, "mean NIS over seeds {nis:?}");
    // Every PVT of the integrated phase fused at its time of validity.
    let (r, _) = run("paper-table2", &["duration_s=400"]);
    let st = r.integration().unwrap();
    assert_eq!(st.fused_late, 0);
    assert!(st.fused_at_validity >= 2990, "{st:?}");
}

/// Processing delay: with fusion at the time of validity a 100 ms receiver delay costs
/// < 10 %; fusing at arrival as if valid then (the naive scheme) costs far more at 50 g.
#[test]
fn a_100_ms_receiver_delay_is_compensated() {
    let (_, base) = run("paper-table2", SHORT);
    let (_, late) = run("paper-table2", &with(SHORT, &["gnss.output_delay_s=0.1"]));
    let (naive_r, naive) = run(
        "paper-table2",
        &with(
            SHORT,
            &[
                "gnss.output_delay_s=0.1",
                "nav.integration.delay_compensation=false",
            ],
        ),
    );
    for p in [
        "/errors/integrated/vel_mps/rms",
        "/errors/outage/pos_m/final",
        "/errors/outage/vel_mps/final",
    ] {
        let (a, b) = (at(&base, p), at(&late, p));
        assert!((b - a).abs() <= 0.1 * a, "{p}: 20 ms {a} vs 100 ms {b}");
    }
    let naive_vel = at(&naive, "/errors/all/vel_mps/rms");
    let comp_vel = at(&late, "/errors/all/vel_mps/rms");
    let st = naive_r.integration().unwrap();
    assert!(
        naive_vel > 3.0 * comp_vel || st.vel_rejected_chi2 > st.vel_updates,
        "naive {naive_vel} vs compensated {comp_vel}, {st:?}"
    );
}

/// Lever arm: a 1.5 m antenna offset, compensated, matches the zero-lever-arm run within
/// 10 %; not compensated, it does not.
#[test]
fn a_1_5_m_lever_arm_is_compensated() {
    let arm = "[1.0, 1.0, -0.5]";
    let true_arm = format!("gnss.antenna_lever_arm_body_m={arm}");
    let nav_arm = format!("nav.integration.lever_arm_body_m={arm}");
    let (_, base) = run("paper-table2", SHORT);
    let (_, comp) = run("paper-table2", &with(SHORT, &[&true_arm, &nav_arm]));
    let (_, uncomp) = run("paper-table2", &with(SHORT, &[&true_arm]));
    for p in [
        "/errors/integrated/vel_mps/rms",
        "/errors/integrated/pos_m/rms",
        "/errors/outage/pos_m/final",
    ] {
        let (a, b) = (at(&base, p), at(&comp, p));
        assert!(
            (b - a).abs() <= 0.1 * a,
            "{p}: no lever arm {a} vs compensated {b}"
        );
    }
    let (a, u) = (
        at(&base, "/errors/integrated/pos_m/rms"),
        at(&uncomp, "/errors/integrated/pos_m/rms"),
    );
    assert!(u > 3.0 * a, "uncompensated {u} vs {a}");
}

/// Integrity: a velocity jump and a position jump are rejected and do not corrupt the
/// filter; a slow, consistent spoofing ramp (position and velocity moved together) is not
/// detected by the innovation tests: a documented limitation.
#[test]
fn gnss_jumps_are_rejected_and_a_slow_consistent_ramp_is_not() {
    let (clean_r, clean) = run("paper-table2", SHORT);
    let cst = clean_r.integration().unwrap();

    let vel_jump =
        "gnss.faults=[{start_s = 200.0, end_s = 202.0, vel_step_ned_mps = [0.5, 0.0, 0.0]}]";
    let (r, f) = run("paper-table2", &with(SHORT, &[vel_jump]));
    let st = r.integration().unwrap();
    assert!(
        st.vel_rejected_chi2 >= cst.vel_rejected_chi2 + 20,
        "{st:?} vs {cst:?}"
    );
    let p = "/errors/outage/pos_m/final";
    assert!(
        (at(&f, p) - at(&clean, p)).abs() <= 0.1 * at(&clean, p),
        "{f}"
    );

    let pos_jump =
        "gnss.faults=[{start_s = 200.0, end_s = 201.0, pos_step_ned_m = [20.0, 0.0, 0.0]}]";
    let (r, f) = run("paper-table2", &with(SHORT, &[pos_jump]));
    let st = r.integration().unwrap();
    assert!(st.pos_rejected_chi2 >= cst.pos_rejected_chi2 + 10, "{st:?}");
    assert!(at(&f, "/errors/integrated/pos_m/max") < 1.0, "{f}");

    let ramp =
        "gnss.faults=[{start_s = 150.0, end_s = 300.0, pos_ramp_ned_mps = [0.01, 0.0, 0.0]}]";
    let (r, f) = run("paper-table2", &with(SHORT, &[ramp]));
    let st = r.integration().unwrap();
    assert!(
        st.vel_rejected_chi2 <= cst.vel_rejected_chi2 + 5,
        "a consistent ramp passes the tests: {st:?}"
    );
    assert!(
        at(&f, "/errors/integrated/pos_m/max") > 0.5,
        "the ramp drags the solution: {f}"
    );
}

/// Static coarse alignment: from a 3/3/5 deg initial attitude error, 60 s of levelling and
/// gyrocompassing at rest bring tilt to ~b/g and heading to ~eps_E/(omega_ie cos lat) (tens of
/// arcmin for Table 1's gyro bias at 55.75 deg), where the scenario's attitude would stay off.
#[test]
fn static_coarse_alignment_meets_its_expected_accuracy() {
    let set = [
        "duration_s=80",
        "nav.filter=\"ekf\"",
        "nav.initial_error.att_ned_arcmin=[180.0, -180.0, 300.0]",
        "gnss.vel_sigma_ned_mps=[0.01, 0.01, 0.01]",
    ];
    let sc_aligned = load(
        "static",
        &with(&set, &["nav.integration.alignment_s=60"])
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>(),
    )
    .unwrap();
    // Without alignment, without the divergence recovery (which re-initialises a filter
    // whose 3-5 deg error makes the gate reject every velocity) and without zero-velocity
    // updates (which, ungated, level the filter at rest: 17' of tilt left at 70 s), the
    // initial error stays.
    let sc_given = load(
        "static",
        &with(
            &set,
            &[
                "nav.integration.recovery=false",
                "nav.integration.zupt=false",
            ],
        )
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>(),
    )
    .unwrap();
    let att_at_70s = |sc: &navbox_system::scenario::Scenario| {
        let r = run_in_process(sc).unwrap();
        let traj = navbox_trajectory::build(&sc.trajectory).unwrap();
        let e = navbox_experiments::evaluate::evaluate(traj.as_ref(), &r.solutions);
        let x = e
            .iter()
            .find(|x| (x.t_s - 70.0).abs() < 1e-6)
            .expect("epoch at 70 s");
        x.att_err_ned_rad
            .expect("a trajectory gives attitude truth")
            * navbox_common::units::RAD_TO_ARCMIN
    };
    let a = att_at_70s(&sc_aligned);
    eprintln!("attitude error after alignment (N, E, D arcmin): {a}");
    let tilt = a.x.hypot(a.y);
    // Table-1 accel errors (bias 1e-4 g, misalignment 5' sensing gravity) and the pivot-axis
    // ambiguity give a few arcmin of tilt; the heading is gyrocompass-limited.
    assert!(tilt < 3.0, "tilt after alignment {tilt}' ({a})");
    assert!(a.z.abs() < 120.0, "heading after alignment {}' ({a})", a.z);
    let g = att_at_70s(&sc_given);
    assert!(
        g.x.hypot(g.y) > 100.0,
        "without alignment the initial error stays: {g}"
    );
}

/// Jamming, unaided loops (the aiding never becomes valid): the 42 Hz loops lose lock as
/// J/S passes ~51 dB, the fix is lost, the nav computer coasts (its own GNSS_OUTAGE report
/// becomes `errors.outage`), and the receiver reacquires as the jammer fades; the filter is
/// back on GNSS at the end.
#[test]
fn jamming_unaided_loses_the_fix_the_ekf_coasts_and_the_receiver_reacquires() {
    let (r, f) = run("gnss-jamming", &["nav.integration.aiding_settle_s=3600"]);
    // J/S above ~51 dB from ~235 s to ~310 s: about 75 s without a fix, coasting.
    let coasting_s = r
        .solutions
        .iter()
        .filter(|s| s.mode == navbox_protocol::nav_mode::GNSS_OUTAGE)
        .count() as f64
        / 100.0;
    assert!(
        (50.0..100.0).contains(&coasting_s),
        "coasted {coasting_s} s"
    );
    assert!(at(&f, "/errors/outage/pos_m/final") < 10.0, "{f}");
    assert!(at(&f, "/errors/outage/vel_mps/max") < 0.2, "{f}");
    // The position loop's covariance grew with the coasting (X-V cross-covariance), so the
    // fixes after reacquisition pass its chi-square test: no divergence, no restart needed.
    let st = r.integration().unwrap();
    assert!(st.pos_rejected_chi2 < 20, "{st:?}");
    assert_eq!(st.pos_resets, 0, "{st:?}");
    // Every channel lost lock and most came back by search (the others set meanwhile).
    let t = tracking(&r);
    assert!(
        t.loss_of_lock_events() >= 10 && t.reacquisitions >= 8,
        "{t:?}"
    );
    assert_eq!(t.aided_intervals, 0);
    // Reacquired: integrated again at the end, with its steady accuracy.
    let last = r.solutions.last().unwrap();
    assert_eq!(last.mode, navbox_protocol::nav_mode::INTEGRATED);
    assert!(at(&f, "/errors/all/pos_m/final") < 0.5, "{f}");
    assert!(at(&f, "/errors/all/vel_mps/final") < 0.05, "{f}");
}

/// The same jammer with the loops aided by the EKF (the default): the paper's anti-jam
/// gain. At J/S 60 dB the L3OC channels ((C/N0)_eff ~13 dB-Hz) hold lock in the 1 Hz aided
/// loops; only the GPS L1 C/A ones (10 dB less spreading gain, Costas: ~3 dB-Hz) are lost,
/// and they are reacquired as the jammer fades. The fix is never lost, so the nav computer
/// never coasts.
#[test]
fn jamming_aided_loops_keep_the_fix_at_60_db() {
    let (r, f) = run("gnss-jamming", &[]);
    let coasting = r
        .solutions
        .iter()
        .filter(|s| s.mode == navbox_protocol::nav_mode::GNSS_OUTAGE)
        .count();
    assert_eq!(coasting, 0, "coasted {} s", coasting as f64 / 100.0);
    let fixes = r
        .pvts
        .iter()
        .filter(|p| p.flags & navbox_protocol::pvt_flags::VALID != 0)
        .count();
    assert!(
        fixes as f64 > 0.99 * r.pvts.len() as f64,
        "{fixes} fixes of {}",
        r.pvts.len()
    );
    let t = tracking(&r);
    assert!(
        t.aided_intervals as f64 > 0.6 * t.channel_intervals as f64,
        "{t:?}"
    );
    assert!(
        t.loss_of_lock_events() >= 1 && t.reacquisitions >= 1,
        "{t:?}"
    );
    assert!(at(&f, "/errors/all/pos_m/max") < 5.0, "{f}");
    assert!(at(&f, "/errors/all/vel_mps/final") < 0.05, "{f}");
}

fn tracking(r: &InProcRun) -> gnss_receiver::tracking::bank::TrackingStats {
    let fig: gnss_receiver::service::ReceiverFigures =
        r.report("gnss-receiver").unwrap().figures_as().unwrap();
    fig.tracking.expect("the tracking receiver's counters")
}

/// A position fault that persists beyond `nav.integration.pos_loop_reset_after_s` (5 s):
/// rejected for 5 s, then the loop restarts from the (faulty) fix and counts the restart:
/// after that long, a loop that every fix contradicts is assumed to be the one in error.
/// When the fault ends, the restarted loop is 20 m off the clean fixes: rejected for 5 s
/// again, then restarted back. This is the limit of innovation testing against a single
/// source, stated, not hidden: the restarts are counted (`nav.pos_loop_resets`).
#[test]
fn a_persistent_position_fault_is_rejected_for_5_s_then_the_loop_restarts() {
    let fault = "gnss.faults=[{start_s = 230.0, end_s = 240.0, pos_step_ned_m = [20.0, 0.0, 0.0]}]";
    let (r, f) = run("gnss-jump", &["duration_s=260", fault]);
    let st = r.integration().unwrap();
    assert_eq!(st.pos_resets, 2, "{st:?}");
    // 2 x 5 s of rejections at 10 Hz (plus the few of clean data).
    assert!((100..112).contains(&st.pos_rejected_chi2), "{st:?}");
    assert!(at(&f, "/errors/all/pos_m/final") < 0.5, "{f}");
}

/// The covariance grid need not align with the GNSS epochs. 4 Hz GNSS (250 ms) with a
/// 100 Hz IMU: every 10 samples the grid is 100 ms, so every other PVT epoch lies between
/// two snapshots (it used to be fused late, silently). Each PVT is now fused at its time of
/// validity from the snapshot before it, with the same result as on a grid that does align
/// (every 5 samples, 50 ms).
#[test]
fn pvts_off_the_covariance_grid_are_fused_at_their_time_of_validity() {
    let base = [
        "imu.rate_hz=100",
        "gnss.rate_hz=4",
        "duration_s=400",
        "gnss.outages_s=[[300.0, 400.0]]",
    ];
    let (off_r, off) = run("paper-table2", &base);
    let (on_r, on) = run(
        "paper-table2",
        &with(&base, &["nav.integration.ekf.covariance_every_n=5"]),
    );
    for st in [off_r.integration().unwrap(), on_r.integration().unwrap()] {
        assert_eq!(st.fused_late, 0, "{st:?}");
        // 4 Hz for 300 s, minus the PVT that started the filter.
        assert!(st.fused_at_validity >= 1195, "{st:?}");
    }
    for p in [
        "/errors/integrated/vel_mps/rms",
        "/errors/integrated/att_arcmin/rms",
        "/errors/outage/pos_m/final",
    ] {
        let (a, b) = (at(&off, p), at(&on, p));
        eprintln!("{p}: grid 100 ms {a}, grid 50 ms {b}");
        assert!(
            (a - b).abs() <= 1e-3 * b,
            "{p}: off the grid {a} vs on it {b}"
        );
    }
}

/// The filter runs at `imu.rate_hz`: a 200 Hz recording replayed with `imu.rate_hz = 200`
/// gives the nav computer a 200 Hz filter (resolved once, at validation) that fuses every
/// PVT at its time of validity and outputs at the configured rates. The same file at the
/// default 1000 Hz is refused, naming `imu.rate_hz`.
#[test]
fn a_200_hz_replay_runs_the_filter_at_200_hz() {
    let dir = common::test_dir("it-200hz");
    let csv = dir.join("imu-200hz.csv");
    let sc = load("static", &[]).unwrap();
    let traj = navbox_trajectory::build(&sc.trajectory).unwrap();
    let mut text = String::from(
        "t_s,dtheta_x_rad,dtheta_y_rad,dtheta_z_rad,dv_x_mps,dv_y_mps,dv_z_mps\n0.000,0,0,0,0,0,0\n",
    );
    let dt = 1.0 / 200.0;
    for k in 1..=(30 * 200) {
        let (t0, t1) = ((k - 1) as f64 * dt, k as f64 * dt);
        let (dth, dv) = navbox_trajectory::true_increments(traj.as_ref(), t0, t1);
        text.push_str(&format!(
            "{t1:.3},{:e},{:e},{:e},{:e},{:e},{:e}\n",
            dth.x, dth.y, dth.z, dv.x, dv.y, dv.z
        ));
    }
    std::fs::write(&csv, text).unwrap();
    let set = [
        format!("replay.imu_csv=\"{}\"", csv.display()),
        "imu.rate_hz=200".into(),
        "duration_s=30".into(),
        "nav.filter=\"ekf\"".into(),
        "gnss.mode=\"pvt-noise\"".into(),
        "gnss.vel_sigma_ned_mps=[0.01, 0.01, 0.01]".into(),
        // A replay at rest: the in-motion alignment (a replay's default) would wait for
        // motion; the attitude is the scenario's.
        "nav.integration.alignment=\"given\"".into(),
    ];
    let at_default_rate: Vec<String> = set
        .iter()
        .filter(|s| !s.starts_with("imu."))
        .cloned()
        .collect();
    // At the default imu.rate_hz (1000 Hz) the 200-Hz file now runs (each sample over its
    // own interval; a warning in the summary names the measured rate), no refusal.
    assert!(load("static", &at_default_rate).is_ok());
    let sc = load("static", &set).unwrap();
    let nav = sc.resolve_nav().unwrap();
    assert_eq!(nav.imu_rate_hz, 200.0);
    let r = run_in_process(&sc).unwrap();
    assert_eq!(r.imu_figures().unwrap().samples, 6000);
    // 100 Hz solutions: every second 200 Hz sample.
    assert_eq!(r.solutions.len(), 3000);
    let st = r.integration().unwrap();
    assert_eq!(st.fused_late, 0, "{st:?}");
    assert!(st.fused_at_validity >= 295, "{st:?}");
    let f = serde_json::to_value(nav_figures(
        traj.as_ref(),
        &r.solutions,
        &sc,
        r.true_errors().as_ref(),
    ))
    .unwrap();
    assert!(at(&f, "/errors/all/vel_mps/max") < 0.05, "{f}");
}

/// `imu.grade = "mems"` tunes the filter for the MEMS IMU it simulates: on paper-hd it
/// converges and its velocity updates are consistent (mean NIS ~3 with the filter's own
/// model; below 3 by the grade's INS model error added to R, never above: conservative,
/// not overconfident), where the same data through the tactical tuning (the filter's only
/// tuning before it followed the grade) rejects many updates and diverges again and again.
#[test]
fn the_mems_grade_gives_a_filter_that_works_on_mems_data() {
    let mems = ["imu.grade=mems", "duration_s=300", "gnss.outages_s=[]"];
    let (r, f) = run("paper-table2", &mems);
    let st = r.integration().unwrap();
    let nis = st.vel_nis_sum / st.vel_updates as f64;
    assert!(st.vel_rejected_chi2 < 20, "{st:?}");
    assert!(
        nis > 0.2 && nis < 3.5,
        "mean NIS {nis} with the grade's model error on R"
    );
    assert!(at(&f, "/errors/integrated/vel_mps/p95") < 0.05, "{f}");
    // Without the model-error term the filter's own process model is consistent.
    let (r0, f0) = run(
        "paper-table2",
        &with(&mems, &["nav.integration.gnss_vel_model_sigma_mps=0.0"]),
    );
    let st0 = r0.integration().unwrap();
    let nis0 = st0.vel_nis_sum / st0.vel_updates as f64;
    assert!(
        (nis0 - 3.0).abs() < 0.5,
        "mean NIS {nis0} without the model error"
    );
    assert!(
        nis0 > nis,
        "the model error on R lowers the NIS ({nis0} vs {nis})"
    );
    assert!(at(&f0, "/errors/integrated/vel_mps/p95") < 0.05, "{f0}");
    // The tactical tuning on the same MEMS data.
    let t = navbox_system::scenario::load("paper-table2", &[])
        .unwrap()
        .resolve_nav()
        .unwrap()
        .integration;
    let (e, s) = (t.ekf, t.initial_sigmas);
    let tactical_tuning = [
        format!(
            "nav.integration.ekf.gyro_noise_sigma_radps={:e}",
            (e.gyro_noise_psd_rad2ps * 1000.0).sqrt()
        ),
        format!(
            "nav.integration.ekf.accel_noise_sigma_mps2={:e}",
            (e.accel_noise_psd_m2ps3 * 1000.0).sqrt()
        ),
        format!(
            "nav.integration.ekf.gyro_bias_walk_radps_per_sqrt_s={:e}",
            e.gyro_bias_walk_radps_per_sqrt_s
        ),
        format!(
            "nav.integration.ekf.accel_bias_walk_mps2_per_sqrt_s={:e}",
            e.accel_bias_walk_mps2_per_sqrt_s
        ),
        format!(
            "nav.integration.ekf.gyro_scale_walk_per_sqrt_s={:e}",
            e.gyro_scale_walk_per_sqrt_s
        ),
        format!(
            "nav.integration.ekf.accel_scale_walk_per_sqrt_s={:e}",
            e.accel_scale_walk_per_sqrt_s
        ),
        format!(
            "nav.integration.ekf.gyro_misalign_walk_rad_per_sqrt_s={:e}",
            e.gyro_misalign_walk_rad_per_sqrt_s
        ),
        format!(
            "nav.integration.ekf.accel_misalign_walk_rad_per_sqrt_s={:e}",
            e.accel_misalign_walk_rad_per_sqrt_s
        ),
        format!(
            "nav.integration.initial_sigmas.gyro_bias_radps={:e}",
            s.gyro_bias_radps
        ),
        format!(
            "nav.integration.initial_sigmas.accel_bias_mps2={:e}",
            s.accel_bias_mps2
        ),
        format!(
            "nav.integration.initial_sigmas.gyro_scale={:e}",
            s.gyro_scale
        ),
        format!(
            "nav.integration.initial_sigmas.accel_scale={:e}",
            s.accel_scale
        ),
        format!(
            "nav.integration.initial_sigmas.gyro_misalign_rad={:e}",
            s.gyro_misalign_rad
        ),
        format!(
            "nav.integration.initial_sigmas.accel_misalign_rad={:e}",
            s.accel_misalign_rad
        ),
    ];
    let set: Vec<&str> = mems
        .iter()
        .copied()
        .chain(tactical_tuning.iter().map(String::as_str))
        .collect();
    let (r, f2) = run("paper-table2", &set);
    let st = r.integration().unwrap();
    eprintln!(
        "MEMS data, integrated velocity p95: MEMS tuning {} m/s, tactical tuning {} m/s ({st:?})",
        at(&f, "/errors/integrated/vel_mps/p95"),
        at(&f2, "/errors/integrated/vel_mps/p95")
    );
    // Mistuned, it rejects a large share of its updates and diverges again and again: the
    // divergence detector recovers it each time, which does not make the tuning right.
    assert!(st.vel_rejected_chi2 * 3 > st.vel_updates, "{st:?}");
    assert!(st.divergences >= 10, "{st:?}");
    // Recovered again and again, it is still an order of magnitude worse than the grade's
    // tuning.
    let (mems_p95, tactical_p95) = (
        at(&f, "/errors/integrated/vel_mps/p95"),
        at(&f2, "/errors/integrated/vel_mps/p95"),
    );
    assert!(
        tactical_p95 > 10.0 * mems_p95,
        "tactical tuning {tactical_p95} m/s vs MEMS tuning {mems_p95} m/s: {f2}"
    );
}
