//! Tests of the receiver clock: the paper's oscillator against the Wiener clock it replaces,
//! determinism and stream separation, the Allan deviation of every preset and of each term
//! alone, the flicker ladder, the g-sensitivity, the configuration's errors, and the loop
//! jitter against closed forms.

use super::*;
use navbox_common::config::{from_table, parse_toml};

const L3_HZ: f64 = 1_202.025e6;

fn clock(cfg: &ClockConfig, seed: u64) -> ReceiverClock {
    ReceiverClock::new(cfg, seed).unwrap()
}

fn quiet(oscillator: OscillatorKind) -> ClockConfig {
    ClockConfig {
        oscillator,
        bias_init_s: 0.0,
        drift_init_s_per_s: 0.0,
        ..Default::default()
    }
}

fn custom(h0: f64, h_minus1: f64, h_minus2: f64) -> ClockConfig {
    ClockConfig {
        h0: Some(h0),
        h_minus1: Some(h_minus1),
        h_minus2: Some(h_minus2),
        ..quiet(OscillatorKind::Custom)
    }
}

/// The Wiener-frequency clock as it was before the power-law model (copied verbatim from
/// the old `ReceiverClock`: `q = S / (2 pi f_ref)^2`, stream `gnss.clock` instance 0).
struct OldWienerClock {
    q_s2ps3: f64,
    bias_s: f64,
    drift_s_per_s: f64,
    rng: NavRng,
}

impl OldWienerClock {
    fn new(psd: f64, ref_hz: f64, bias_init_s: f64, drift_init_s_per_s: f64, seed: u64) -> Self {
        let w = 2.0 * PI * ref_hz;
        OldWienerClock {
            q_s2ps3: psd / (w * w),
            bias_s: bias_init_s,
            drift_s_per_s: drift_init_s_per_s,
            rng: rng::stream(seed, "gnss.clock", 0),
        }
    }
    fn step(&mut self, dt_s: f64) {
        if dt_s <= 0.0 {
            return;
        }
        let q = self.q_s2ps3;
        let l11 = (q * dt_s.powi(3) / 3.0).sqrt();
        let l21 = q * dt_s * dt_s / 2.0 / l11.max(f64::MIN_POSITIVE);
        let l22 = (q * dt_s - l21 * l21).max(0.0).sqrt();
        let z1: f64 = StandardNormal.sample(&mut self.rng);
        let z2: f64 = StandardNormal.sample(&mut self.rng);
        self.bias_s += self.drift_s_per_s * dt_s + l11 * z1;
        self.drift_s_per_s += l21 * z1 + l22 * z2;
    }
}

/// `paper` is the old Wiener clock bit for bit (default bias and drift, 1 ms steps and
/// odd ones, through both step functions), so runs that keep it keep their digests.
#[test]
fn paper_is_the_old_wiener_clock_bit_for_bit() {
    let cfg = ClockConfig {
        oscillator: OscillatorKind::Paper,
        ..Default::default()
    };
    for seed in [1, 7, 12345] {
        let mut new = clock(&cfg, seed);
        let mut old = OldWienerClock::new(11.0, 1_202.025e6, 1e-4, 1e-8, seed);
        let f = Vector3::new(3.0, -200.0, -9.8);
        new.set_specific_force(&f);
        for k in 0..20_000 {
            let dt = match k % 7 {
                0 => 0.1,
                3 => 0.0137,
                5 => 0.0,
                _ => 1e-3,
            };
            if k % 2 == 0 {
                new.step(dt);
            } else {
                new.step_with_specific_force(dt, &(f * k as f64));
            }
            old.step(dt);
            assert_eq!(new.bias_s().to_bits(), old.bias_s.to_bits(), "step {k}");
            assert_eq!(
                new.drift_s_per_s().to_bits(),
                old.drift_s_per_s.to_bits(),
                "step {k}"
            );
        }
    }
    // And its h_-2 is the documented conversion (9.77e-21).
    let h = OscillatorKind::Paper.preset().unwrap();
    assert!((h.h_minus2_per_s / 9.77e-21 - 1.0).abs() < 1e-3, "{h:?}");
    let q = 2.0 * PI * PI * h.h_minus2_per_s;
    let w = 2.0 * PI * L3_HZ;
    assert!((q / (11.0 / (w * w)) - 1.0).abs() < 1e-14);
}

/// The same seed gives the same clock, bit for bit (every term and the g-sensitivity on);
/// another seed another clock.
#[test]
fn the_same_seed_gives_the_same_clock() {
    let cfg = ClockConfig {
        g_sensitivity_per_g: [1e-9, -2e-9, 5e-10],
        ..Default::default()
    };
    let run = |seed: u64| {
        let mut c = clock(&cfg, seed);
        let mut out = Vec::new();
        for k in 0..5000 {
            let f = Vector3::new((k as f64 * 0.01).sin() * 400.0, 0.0, -9.8);
            c.step_with_specific_force(1e-3, &f);
            out.push((c.bias_s().to_bits(), c.drift_s_per_s().to_bits()));
        }
        out
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}

/// Each term draws from its own stream: switching one on or off leaves the others' noise
/// exactly as it was.
#[test]
fn each_term_has_its_own_stream() {
    let (h0, h1, h2) = (1e-21, 1e-20, 2e-20);
    let mut all = clock(&custom(h0, h1, h2), 9);
    let mut no_white = clock(&custom(0.0, h1, h2), 9);
    let mut rw_only = clock(&custom(0.0, 0.0, h2), 9);
    let mut flicker_only = clock(&custom(0.0, h1, 0.0), 9);
    let mut white_only = clock(&custom(h0, 0.0, 0.0), 9);
    let mut white_rw = clock(&custom(h0, 0.0, h2), 9);
    for _ in 0..3000 {
        for c in [
            &mut all,
            &mut no_white,
            &mut rw_only,
            &mut flicker_only,
            &mut white_only,
            &mut white_rw,
        ] {
            c.step(1e-3);
        }
        let a = all.drift_components();
        assert_eq!(a.random_walk_s_per_s, rw_only.drift_s_per_s());
        assert_eq!(a.flicker_s_per_s, flicker_only.drift_s_per_s());
        assert_eq!(a.white_fm_s_per_s, white_only.drift_s_per_s());
        assert_eq!(
            no_white.drift_components().flicker_s_per_s,
            a.flicker_s_per_s
        );
        let sum = a.random_walk_s_per_s + a.white_fm_s_per_s + a.flicker_s_per_s;
        assert_eq!(all.drift_s_per_s(), sum);
    }
    // White + RW minus RW alone is the white part alone (to rounding of the sums).
    let white = white_rw.bias_s() - rw_only.bias_s();
    assert!((white - white_only.bias_s()).abs() < 1e-18, "{white}");
    assert!(white_only.bias_s() != 0.0);
}

/// The drift is what phase differences see: over each step the bias increment / dt is the
/// drift, exactly for the white and flicker parts and to `sqrt(q dt / 3)` rms for the
/// random walk sampled at the step's end (a TCXO at 1 ms: 1.1e-11).
#[test]
fn the_drift_is_the_mean_frequency_over_the_step() {
    let mut c = clock(&quiet(OscillatorKind::Tcxo), 2);
    let q = c.model().random_walk_intensity_per_s;
    let dt = 1e-3;
    let (mut e2, mut n) = (0.0, 0.0);
    for _ in 0..20_000 {
        let b0 = c.bias_s();
        c.step(dt);
        let mean = (c.bias_s() - b0) / dt;
        e2 += (mean - c.drift_s_per_s()).powi(2);
        n += 1.0;
    }
    // E (mean - end)^2 of a random walk over dt: q dt / 3; 20000 independent steps give it
    // to 1 % (1 sigma), 5 % is 5 sigma. A white or flicker part off its mean would add
    // ~(7e-10)^2, 4000 times more.
    let ratio = (e2 / n) / (q * dt / 3.0);
    assert!((ratio - 1.0).abs() < 0.05, "{ratio}");
}

/// `ideal` has no noise at all: the bias is the initial drift's integral.
#[test]
fn ideal_has_no_clock_noise() {
    let mut c = clock(
        &ClockConfig {
            oscillator: OscillatorKind::Ideal,
            ..Default::default()
        },
        1,
    );
    for _ in 0..1000 {
        c.step(0.01);
    }
    assert_eq!(c.drift_s_per_s(), 1e-8);
    // 1000 additions to 1e-4 s round to ~7e-21 each.
    assert!((c.bias_s() - (1e-4 + 1e-7)).abs() < 1e-17);
}

/// Overlapping Allan variance of phase samples `x` (spacing `dt_s`) at `m` samples
/// (NIST SP 1065, the overlapping estimator from phase data).
fn overlapping_avar(x: &[f64], m: usize, dt_s: f64) -> f64 {
    let tau = m as f64 * dt_s;
    let n = x.len() - 2 * m;
    let s: f64 = (0..n)
        .map(|i| (x[i + 2 * m] - 2.0 * x[i + m] + x[i]).powi(2))
        .sum();
    s / (2.0 * tau * tau * n as f64)
}

/// Ensemble of `seeds` clocks of `cfg`: per tau, the mean of the seeds' overlapping Allan
/// variances and its standard error (from the seeds' spread). Two grids, on their own seeds
/// (the random-walk and white terms are scale-free: the same seeds on both would repeat the
/// same normalised figures): 1 ms steps over 10 s for tau = 0.01 and 0.1 s, 1 s steps over
/// 10^4 s for tau = 1, 10 and 100 s.
fn allan_ensemble(cfg: &ClockConfig, seeds: u64) -> Vec<(f64, f64, f64)> {
    let grids: [(f64, u64, &[usize]); 2] = [(1e-3, 0, &[10, 100]), (1.0, 1000, &[1, 10, 100])];
    let steps = 10_000;
    let mut out = Vec::new();
    for (dt, seed0, ms) in grids {
        let mut per_seed = vec![Vec::new(); ms.len()];
        for seed in seed0..seed0 + seeds {
            let mut c = clock(cfg, seed);
            let mut x = Vec::with_capacity(steps + 1);
            x.push(c.bias_s());
            for _ in 0..steps {
                c.step(dt);
                x.push(c.bias_s());
            }
            for (j, &m) in ms.iter().enumerate() {
                per_seed[j].push(overlapping_avar(&x, m, dt));
            }
        }
        for (j, &m) in ms.iter().enumerate() {
            let v = &per_seed[j];
            let n = v.len() as f64;
            let mean = v.iter().sum::<f64>() / n;
            let var = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1.0);
            out.push((m as f64 * dt, mean, (var / n).sqrt()));
        }
    }
    out
}

/// The generated clock's overlapping Allan deviation matches
/// `sqrt(h0 / (2 tau) + 2 ln2 h_-1 + (2 pi^2 / 3) h_-2 tau)` within 10 % at tau = 0.01,
/// 0.1, 1, 10 and 100 s, stepping at 1 ms for the short taus and 1 s for the long ones (one
/// step per tau at 1 s: only an exact discretization gets that right), as an ensemble over
/// 64 seeds. Tolerance: the standard error of the ensemble mean Allan variance, from the
/// seeds' spread, is asserted below 3 % (1.5 % in deviation; 64 seeds of 100 to 10^4
/// overlapping tau-intervals each), so 10 % in deviation (21 % in variance) is at least 7
/// standard errors; the flicker ladder's own bias is under 1 % there
/// (`flicker_ladder_is_flat`).
fn check_allan(name: &str, cfg: &ClockConfig) {
    let h = cfg.resolve("clock").unwrap().power_law;
    for (tau, avar, se) in allan_ensemble(cfg, 64) {
        let expect = h.allan_variance(tau);
        let ratio = (avar / expect).sqrt();
        eprintln!(
            "{name:>9} tau {tau:>6} s: adev {:.3e} expected {:.3e} ratio {ratio:.3} (se {:.1} %)",
            avar.sqrt(),
            expect.sqrt(),
            100.0 * se / avar
        );
        assert!(se / avar < 0.03, "{name} tau {tau}: se {se} of {avar}");
        assert!(
            (ratio - 1.0).abs() < 0.10,
            "{name} tau {tau}: adev ratio {ratio}"
        );
    }
}

#[test]
fn allan_deviation_tcxo() {
    check_allan("tcxo", &quiet(OscillatorKind::Tcxo));
}

#[test]
fn allan_deviation_ocxo() {
    check_allan("ocxo", &quiet(OscillatorKind::Ocxo));
}

#[test]
fn allan_deviation_rubidium() {
    check_allan("rubidium", &quiet(OscillatorKind::Rubidium));
}

#[test]
fn allan_deviation_of_each_term_alone() {
    check_allan("white", &custom(1e-21, 0.0, 0.0));
    check_allan("flicker", &custom(0.0, 1e-20, 0.0));
    check_allan("rw", &custom(0.0, 0.0, 2e-20));
}

/// The flicker ladder, in closed form: its PSD is `h_-1 / f` within 0.2 % from 1e-3 to
/// 1 Hz (the weights `s = h_-1 ln r`; the ladder's ripple and its ends), 1 % at 1e-4 Hz,
/// 0.5 % at 10 Hz and 3 % at 100 Hz (the top corner is at 1.6 kHz), and its Allan variance (per component
/// `(4 D(tau) - D(2 tau)) / (2 tau^2)`, `D(t) = 2 s T^2 (t/T - 1 + e^(-t/T))`) is within 1 %
/// of `2 ln2 h_-1` over tau = 0.01 .. 1000 s and 3 % at 1e4 s.
#[test]
fn flicker_ladder_is_flat() {
    let h1 = 1e-20;
    let c = clock(&custom(0.0, h1, 0.0), 1);
    assert_eq!(c.flicker.len(), FLICKER_COMPONENTS);
    let r = c.flicker[1].tau_s / c.flicker[0].tau_s;
    assert!((r - 10f64.sqrt()).abs() < 1e-12);
    assert!((c.flicker[0].var / (h1 * r.ln()) - 1.0).abs() < 1e-12);
    for (f, tol) in [
        (1e-4, 0.01),
        (1e-3, 0.002),
        (0.0137, 0.002),
        (0.1, 0.002),
        (1.0, 0.002),
        (10.0, 0.005),
        (100.0, 0.03),
    ] {
        let psd: f64 = c
            .flicker
            .iter()
            .map(|k| 4.0 * k.var * k.tau_s / (1.0 + (2.0 * PI * f * k.tau_s).powi(2)))
            .sum();
        assert!((psd * f / h1 - 1.0).abs() < tol, "f {f}: {}", psd * f / h1);
    }
    let d = |s: f64, t: f64, x: f64| {
        let a = x / t;
        if a < 1e-4 {
            2.0 * s * t * t * (a * a / 2.0 - a.powi(3) / 6.0 + a.powi(4) / 24.0)
        } else {
            2.0 * s * t * t * (a - 1.0 + (-a).exp())
        }
    };
    for (tau, tol) in [
        (0.01, 0.01),
        (0.1, 0.01),
        (1.0, 0.01),
        (10.0, 0.01),
        (100.0, 0.01),
        (1000.0, 0.01),
        (1e4, 0.03),
    ] {
        let avar: f64 = c
            .flicker
            .iter()
            .map(|k| {
                (4.0 * d(k.var, k.tau_s, tau) - d(k.var, k.tau_s, 2.0 * tau)) / (2.0 * tau * tau)
            })
            .sum();
        let ratio = avar / (2.0 * LN_2 * h1);
        assert!((ratio - 1.0).abs() < tol, "tau {tau}: {ratio}");
    }
}

/// A component's discretization: the series branch and the closed form agree where they
/// meet, and the covariance is the continuous one's for dt much shorter than T (Wiener
/// limit: Var x = 2 s dt^3 / (3 T)) and much longer (Var y = s, Var x = 2 s T dt).
#[test]
fn flicker_component_discretization() {
    let c = FlickerComponent {
        tau_s: 2.0,
        var: 3.0,
        y: 0.0,
        step: None,
    };
    let var_x = |k: [f64; 6]| k[4] * k[4] + k[5] * k[5];
    let (lo, hi) = (c.coefficients(0.999_999_9), c.coefficients(1.000_000_1));
    for i in 1..6 {
        assert!((lo[i] / hi[i] - 1.0).abs() < 1e-6, "{i}: {lo:?} {hi:?}");
    }
    let short = c.coefficients(1e-6);
    let wiener = 2.0 * 3.0 * 1e-18 / (3.0 * 2.0);
    assert!((var_x(short) / wiener - 1.0).abs() < 1e-5, "{short:?}");
    assert!((short[3] * short[3] / (2.0 * 3.0 * 1e-6 / 2.0) - 1.0).abs() < 1e-5);
    let long = c.coefficients(1e4);
    assert!((long[3] * long[3] / 3.0 - 1.0).abs() < 1e-12);
    assert!((var_x(long) / (2.0 * 3.0 * 2.0 * 1e4) - 1.0).abs() < 1e-3);
}

/// g-sensitivity: a constant specific force gives the frequency offset Gamma . f / g0, its
/// integral in the bias; a force linear in time is integrated exactly (trapezoid).
#[test]
fn g_sensitivity_offsets_the_frequency_by_the_specific_force() {
    let cfg = ClockConfig {
        g_sensitivity_per_g: [1e-9, 2e-9, -3e-9],
        ..quiet(OscillatorKind::Ideal)
    };
    let mut c = clock(&cfg, 1);
    let f = Vector3::new(0.0, 0.0, -G0_MPS2);
    c.set_specific_force(&f);
    assert!((c.drift_s_per_s() - 3e-9).abs() < 1e-24);
    for _ in 0..1000 {
        c.step_with_specific_force(1e-3, &f);
    }
    assert!((c.bias_s() - 3e-9).abs() < 1e-20, "{}", c.bias_s());
    // A ramp of 50 g along x over 1 s: bias 1e-9 * 25 (mean 25 g) more.
    let mut c = clock(&cfg, 1);
    c.set_specific_force(&Vector3::zeros());
    for k in 1..=100 {
        let fx = 50.0 * G0_MPS2 * k as f64 / 100.0;
        c.step_with_specific_force(0.01, &Vector3::new(fx, 0.0, 0.0));
    }
    assert!((c.bias_s() - 25e-9).abs() < 1e-20, "{}", c.bias_s());
    assert!((c.drift_s_per_s() - 50e-9).abs() < 1e-22);
    assert_eq!(
        c.drift_components().g_sensitivity_s_per_s,
        c.drift_s_per_s()
    );
}

/// Bad values are refused naming their key; `custom` needs all three coefficients.
#[test]
fn bad_clock_settings_name_their_key() {
    let p = "gnss.signals.clock";
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1e-21, 1.0] {
        for (key, cfg) in [
            (
                "h0",
                ClockConfig {
                    h0: Some(bad),
                    ..Default::default()
                },
            ),
            (
                "h_minus1",
                ClockConfig {
                    h_minus1: Some(bad),
                    ..Default::default()
                },
            ),
            (
                "h_minus2",
                ClockConfig {
                    h_minus2: Some(bad),
                    ..Default::default()
                },
            ),
            (
                "g_sensitivity_per_g",
                ClockConfig {
                    g_sensitivity_per_g: [0.0, bad * 1e30, 0.0],
                    ..Default::default()
                },
            ),
            (
                "bias_init_s",
                ClockConfig {
                    bias_init_s: bad * 1e30,
                    ..Default::default()
                },
            ),
            (
                "drift_init_s_per_s",
                ClockConfig {
                    drift_init_s_per_s: bad * 1e30,
                    ..Default::default()
                },
            ),
        ] {
            let e = cfg.resolve(p).unwrap_err();
            assert_eq!(e.key, format!("{p}.{key}"), "{bad}: {e}");
        }
    }
    let mut cfg = custom(1e-21, 1e-20, 2e-20);
    assert!(cfg.resolve(p).is_ok());
    cfg.h_minus1 = None;
    let e = cfg.resolve(p).unwrap_err();
    assert_eq!(e.key, format!("{p}.h_minus1"));
    assert!(e.problem.contains("custom"), "{e}");
    assert!(ReceiverClock::new(&cfg, 1).is_err());
    // Overrides replace a preset's values, the others stay.
    let o = ClockConfig {
        h0: Some(0.0),
        ..Default::default()
    }
    .resolve(p)
    .unwrap();
    assert_eq!(
        o.power_law,
        PowerLaw {
            h0_s: 0.0,
            ..OscillatorKind::Tcxo.preset().unwrap()
        }
    );
}

/// A scenario with the removed keys is told what replaced them, by the key's path.
#[test]
fn the_removed_keys_say_what_replaced_them() {
    #[derive(Debug, Deserialize)]
    struct Doc {
        #[allow(dead_code)]
        clock: ClockConfig,
    }
    for (text, key) in [
        (
            "[clock]\noscillator_psd_rad2ps3 = 11.0\n",
            "clock.oscillator_psd_rad2ps3",
        ),
        (
            "[clock]\nref_carrier_hz = 1202025000.0\n",
            "clock.ref_carrier_hz",
        ),
    ] {
        let e = from_table::<Doc>("test", parse_toml("test", text).unwrap()).unwrap_err();
        assert_eq!(e.key, key, "{e}");
        assert!(
            e.problem.contains("h_minus2 = S / ((2 pi f)^2 2 pi^2)"),
            "{e}"
        );
    }
    let ok: Doc = from_table(
        "test",
        parse_toml("test", "[clock]\noscillator = \"ocxo\"\nh0 = 1e-25\n").unwrap(),
    )
    .unwrap();
    assert_eq!(ok.clock.oscillator, OscillatorKind::Ocxo);
    assert_eq!(ok.clock.h0, Some(1e-25));
    assert_eq!(ok.clock.bias_init_s, 1e-4);
    let e =
        from_table::<Doc>("test", parse_toml("test", "[clock]\nh3 = 1.0\n").unwrap()).unwrap_err();
    assert!(e.problem.contains("unknown field"), "{e}");
}
