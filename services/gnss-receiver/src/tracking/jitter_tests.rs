//! The oscillator jitter through the 3rd-order loop against the oracle's closed forms.

use super::*;
use crate::sim::clock::{OscillatorKind, h_minus2_from_phase_psd};
use nalgebra::Complex;

const L3_HZ: f64 = 1_202.025e6;
const L1_HZ: f64 = 1_575.42e6;

/// The oracle's closed forms, Kaplan 3rd order: random-walk FM `S / (2 (a3 b3 - 1) w0^3)`
/// (= 0.3049 S / w0^3) and, from the same integral table (James, Nichols & Phillips I_3),
/// white FM `f_c^2 h0 (2 pi / w0) pi b3 / (2 (a3 b3 - 1))`; the flicker integral
/// `1/2 int_0^inf w / P(w) dw` by residues (`-sum r / P'(r) Log(-r)` over the roots of P):
/// the numerical integration agrees to 1e-12.
#[test]
fn loop_jitter_matches_the_closed_forms() {
    let (a, b) = (THIRD_ORDER_A3, THIRD_ORDER_B3);
    for bn in [0.7, 1.0, 3.0, 5.0, 42.0] {
        let w0 = bn / THIRD_ORDER_BN_PER_OMEGA0;
        let h2 = h_minus2_from_phase_psd(11.0, L3_HZ);
        let rw = PowerLaw {
            h_minus2_per_s: h2,
            ..Default::default()
        };
        let got = pll_oscillator_phase_variance_rad2(&rw, L3_HZ, bn);
        let closed = 11.0 / (2.0 * (a * b - 1.0) * w0.powi(3));
        assert!((got / closed - 1.0).abs() < 1e-12, "{bn}: {got} {closed}");
        assert!((closed * w0.powi(3) / 11.0 - 0.3049).abs() < 1e-4);
        // The same at L1 is (f_L1 / f_L3)^2 more (the old S_f = S (f / f_ref)^2).
        let l1 = pll_oscillator_phase_variance_rad2(&rw, L1_HZ, bn);
        assert!((l1 / got / (L1_HZ / L3_HZ).powi(2) - 1.0).abs() < 1e-12);
        let white = PowerLaw {
            h0_s: 1e-21,
            ..Default::default()
        };
        let got = pll_oscillator_phase_variance_rad2(&white, L3_HZ, bn);
        let closed = L3_HZ * L3_HZ * 1e-21 * (2.0 * PI / w0) * PI * b / (2.0 * (a * b - 1.0));
        assert!((got / closed - 1.0).abs() < 1e-12, "{bn}: {got} {closed}");
    }
    // Flicker: the roots of P(w) = w^3 + c2 w^2 + c1 w + 1 (one negative real, a complex
    // pair), then the residue sum.
    let (c2, c1) = (a * a - 2.0 * b, b * b - 2.0 * a);
    let p = |w: f64| ((w + c2) * w + c1) * w + 1.0;
    let (mut lo, mut hi) = (-10.0, 0.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if p(mid) < 0.0 { lo = mid } else { hi = mid }
    }
    let r0 = 0.5 * (lo + hi);
    // P(w) = (w - r0)(w^2 + bq w + cq).
    let (bq, cq) = (c2 + r0, -1.0 / r0);
    let disc = Complex::new(bq * bq - 4.0 * cq, 0.0).sqrt();
    let roots = [
        Complex::new(r0, 0.0),
        (Complex::new(-bq, 0.0) + disc) / 2.0,
        (Complex::new(-bq, 0.0) - disc) / 2.0,
    ];
    let dp = |w: Complex<f64>| w * w * 3.0 + w * (2.0 * c2) + c1;
    let integral: Complex<f64> = roots.iter().map(|&r| -(r / dp(r)) * (-r).ln()).sum();
    let flicker_closed = 0.5 * integral.re;
    assert!(integral.im.abs() < 1e-12, "{integral}");
    let i = kaplan_third_order_integrals();
    assert!(
        (i[1] / flicker_closed - 1.0).abs() < 1e-12,
        "{} {flicker_closed}",
        i[1]
    );
    // Bn scaling: white Bn^-1, flicker Bn^-2, random walk Bn^-3.
    let h = OscillatorKind::Tcxo.preset().unwrap();
    let (t1, t2) = (
        pll_oscillator_phase_variance_terms_rad2(&h, L3_HZ, 1.0),
        pll_oscillator_phase_variance_terms_rad2(&h, L3_HZ, 2.0),
    );
    for (n, (x, y)) in t1.iter().zip(t2).enumerate() {
        assert!((x / y / 2f64.powi(n as i32 + 1) - 1.0).abs() < 1e-12);
    }
}

/// The oscillator jitter per preset and bandwidth at L3 and L1 (printed: the figures of the
/// report), against the oracle: S = 11 gives 124 deg at 0.7 Hz, 73 at 1, 26 at 2, 6.5 at 5,
/// 0.27 at 42; a TCXO loses lock at 1 Hz (3 sigma > 90 deg) and costs ~1 deg at 42 Hz; an
/// OCXO holds at 1 Hz.
#[test]
fn loop_jitter_per_preset() {
    let deg = |kind: OscillatorKind, f: f64, bn: f64| {
        pll_oscillator_phase_variance_rad2(&kind.preset().unwrap(), f, bn)
            .sqrt()
            .to_degrees()
    };
    for (bn, want) in [
        (0.7, 124.0),
        (1.0, 73.0),
        (2.0, 26.0),
        (5.0, 6.5),
        (42.0, 0.27),
    ] {
        let s = deg(OscillatorKind::Paper, L3_HZ, bn);
        assert!((s / want - 1.0).abs() < 0.02, "{bn}: {s} vs {want}");
    }
    for (name, f) in [("L3", L3_HZ), ("L1", L1_HZ)] {
        for kind in [
            OscillatorKind::Tcxo,
            OscillatorKind::Ocxo,
            OscillatorKind::Rubidium,
            OscillatorKind::Paper,
        ] {
            let row: Vec<String> = [0.7, 1.0, 3.0, 5.0, 42.0]
                .iter()
                .map(|&bn| format!("{:8.2}", deg(kind, f, bn)))
                .collect();
            eprintln!(
                "{name} {kind:>10?} sigma_osc deg @ 0.7/1/3/5/42 Hz: {}",
                row.join("")
            );
        }
    }
    assert!(3.0 * deg(OscillatorKind::Tcxo, L3_HZ, 1.0) > 90.0);
    let t42 = deg(OscillatorKind::Tcxo, L3_HZ, 42.0);
    assert!((0.5..2.0).contains(&t42), "{t42}");
    assert!(3.0 * deg(OscillatorKind::Ocxo, L3_HZ, 1.0) < 45.0);
}
