//! Which observation codes of a RINEX file the PVT uses, per system: the single-frequency
//! code (and its carrier phase and Doppler), and, where the file carries a second frequency,
//! the pair for the ionosphere-free combination.
//!
//! Choice rule: among the candidate codes of a band (RINEX 2 and RINEX 3 names, in the
//! priority order below), the one with the most values in the file wins; a tie goes to the
//! earlier candidate. Counting values instead of trusting the header matters for RINEX 2
//! files that list `P1` but fill it only for some satellites.
//!
//! | system | band | codes (priority) | phases | Dopplers |
//! |---|---|---|---|---|
//! | GPS | L1 single | C1C, C1, C1W, C1P, P1 | L1C, L1W, L1P, L1 | D1C, D1W, D1P, D1 |
//! | GPS | L1 in a pair | C1W, C1P, P1, C1C, C1 | (same) | (same) |
//! | GPS | L2 | C2W, C2P, P2, C2L, C2X, C2S, C2C, C2 | L2W, L2P, L2L, L2X, L2S, L2C, L2 | D2W, D2P, D2L, D2X, D2S, D2C, D2 |
//! | GPS | L5 | C5Q, C5X, C5I, C5 | L5Q, L5X, L5I, L5 | D5Q, D5X, D5I, D5 |
//! | GLONASS | G1 single | C1C, C1, C1P, P1 | L1C, L1P, L1 | D1C, D1P, D1 |
//! | GLONASS | G1 in a pair | C1P, P1, C1C, C1 | (same) | (same) |
//! | GLONASS | G2 | C2P, P2, C2C, C2 | L2P, L2C, L2 | D2P, D2C, D2 |
//!
//! A pair prefers L2 over L5 when both are present with values (the GPS broadcast clock
//! refers to L1/L2 P(Y)); in the pair, P(Y) on L1 is preferred to C/A for the same reason.
//!
//! Inter-signal biases (this module's documented simplification): the broadcast GPS clock is
//! that of the P1/P2 ionosphere-free combination, so P1/P2 needs no correction. A file with
//! C/A on L1 (`C1`, e.g. the shipped `30400920.05o`: `L1 C1 L2 P2`) has the satellite's
//! P1-C1 code bias in the combination, times 2.55; without a DCB product it is not
//! corrected (CODE's monthly P1-C1 values are mostly below 1 ns, i.e. below 0.3 m before the
//! factor; its mean over the satellites goes into the receiver clock). L2C/L5 pairs would
//! need the CNAV inter-signal corrections, which RINEX 2/3 LNAV navigation files lack:
//! likewise not applied. GLONASS G1/G2 uses tau_n (G1) without delta-tau_n.

use super::rinex_obs::{ObsData, ObsHeader};
use super::{GPS_L1_HZ, GnssSystem, glonass_g1_hz};

/// GPS L2 carrier, Hz.
pub const GPS_L2_HZ: f64 = 1_227.60e6;
/// GPS L5 carrier, Hz.
pub const GPS_L5_HZ: f64 = 1_176.45e6;
/// GLONASS G2 FDMA centre (channel 0) and channel spacing, Hz.
pub const GLO_G2_BASE_HZ: f64 = 1_246.0e6;
pub const GLO_G2_STEP_HZ: f64 = 0.4375e6;

/// GLONASS G2 carrier of frequency channel `k`, Hz.
pub fn glonass_g2_hz(k: i8) -> f64 {
    GLO_G2_BASE_HZ + f64::from(k) * GLO_G2_STEP_HZ
}

/// The second frequency of a pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SecondBand {
    /// GPS L2 / GLONASS G2.
    L2,
    /// GPS L5.
    L5,
}

impl SecondBand {
    /// Carrier frequency for a system (GLONASS: of channel `k`), Hz.
    pub fn carrier_hz(self, system: GnssSystem, k: i8) -> f64 {
        match (system, self) {
            (GnssSystem::Gps, SecondBand::L2) => GPS_L2_HZ,
            (GnssSystem::Gps, SecondBand::L5) => GPS_L5_HZ,
            (GnssSystem::Glonass, _) => glonass_g2_hz(k),
        }
    }
}

/// L1 carrier of a system (GLONASS: of channel `k`), Hz.
pub fn l1_carrier_hz(system: GnssSystem, k: i8) -> f64 {
    match system {
        GnssSystem::Gps => GPS_L1_HZ,
        GnssSystem::Glonass => glonass_g1_hz(k),
    }
}

/// One observable chosen from the header: its index in the system's code list and name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Observable {
    pub index: usize,
    pub code: String,
}

/// The single-frequency L1 observables of a system.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SinglePlan {
    pub code: Observable,
    pub phase: Option<Observable>,
    pub doppler: Option<Observable>,
}

/// The dual-frequency observables of a system.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PairPlan {
    pub band2: SecondBand,
    pub code1: Observable,
    pub code2: Observable,
    pub phase1: Option<Observable>,
    pub phase2: Option<Observable>,
    pub doppler1: Option<Observable>,
    pub doppler2: Option<Observable>,
}

impl PairPlan {
    /// "L1/L2" or "L1/L5".
    pub fn divergence_free_carrier_name(&self) -> &'static str {
        match self.band2 {
            SecondBand::L2 => "L1/L2 divergence-free",
            SecondBand::L5 => "L1/L5 divergence-free",
        }
    }

    /// Both codes are P(Y) (GPS `P1`/`C1W`/`C1P` with `P2`/`C2W`/`C2P`) or GLONASS P: the
    /// signals the broadcast clock refers to, so the ionosphere-free combination carries no
    /// uncorrected inter-signal bias.
    pub fn is_p_code_pair(&self) -> bool {
        const P1: [&str; 3] = ["P1", "C1W", "C1P"];
        const P2: [&str; 3] = ["P2", "C2W", "C2P"];
        P1.contains(&self.code1.code.as_str()) && P2.contains(&self.code2.code.as_str())
    }
}

/// What the PVT uses of one system's observations.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SystemPlan {
    pub system: GnssSystem,
    /// `None`: the file has no L1 code for this system.
    pub single: Option<SinglePlan>,
    /// `None`: no second-frequency code with values.
    pub pair: Option<PairPlan>,
}

impl SystemPlan {
    /// "C1+P2" style name of the pair, or of the single code.
    pub fn describe(&self) -> String {
        match (&self.pair, &self.single) {
            (Some(p), _) => format!("{}+{}", p.code1.code, p.code2.code),
            (None, Some(s)) => s.code.code.clone(),
            (None, None) => "none".into(),
        }
    }
}

/// A second band and its candidate codes, phases and Dopplers, in priority order.
type BandCandidates = (
    SecondBand,
    &'static [&'static str],
    &'static [&'static str],
    &'static [&'static str],
);

/// Values per observation index for one system over the whole file.
fn value_counts(obs: &ObsData, system: GnssSystem) -> Vec<usize> {
    let n = obs
        .header
        .obs_types
        .get(&system.letter())
        .map_or(0, Vec::len);
    let mut counts = vec![0usize; n];
    for e in &obs.epochs {
        for s in e.sats.iter().filter(|s| s.sat.system == system) {
            for (k, v) in s.obs.iter().enumerate() {
                if v.is_some()
                    && let Some(c) = counts.get_mut(k)
                {
                    *c += 1;
                }
            }
        }
    }
    counts
}

/// The candidate with the most values (ties: the earlier candidate); none without values.
fn pick(
    h: &ObsHeader,
    system: GnssSystem,
    counts: &[usize],
    candidates: &[&str],
) -> Option<Observable> {
    let list = h.obs_types.get(&system.letter())?;
    let mut best: Option<(usize, Observable)> = None;
    for c in candidates {
        if let Some(i) = list.iter().position(|x| x == c) {
            let n = counts.get(i).copied().unwrap_or(0);
            if n > 0 && best.as_ref().is_none_or(|(m, _)| n > *m) {
                best = Some((
                    n,
                    Observable {
                        index: i,
                        code: (*c).to_string(),
                    },
                ));
            }
        }
    }
    best.map(|(_, o)| o)
}

/// The observables of `system` in `obs` (see the module table). `dual`: look for a pair.
pub fn plan(obs: &ObsData, system: GnssSystem, dual: bool) -> SystemPlan {
    let h = &obs.header;
    let counts = value_counts(obs, system);
    let p = |c: &[&str]| pick(h, system, &counts, c);
    let (single_codes, pair_l1, phase1, doppler1): (&[&str], &[&str], &[&str], &[&str]) =
        match system {
            GnssSystem::Gps => (
                &["C1C", "C1", "C1W", "C1P", "P1"],
                &["C1W", "C1P", "P1", "C1C", "C1"],
                &["L1C", "L1W", "L1P", "L1"],
                &["D1C", "D1W", "D1P", "D1"],
            ),
            GnssSystem::Glonass => (
                &["C1C", "C1", "C1P", "P1"],
                &["C1P", "P1", "C1C", "C1"],
                &["L1C", "L1P", "L1"],
                &["D1C", "D1P", "D1"],
            ),
        };
    let single = p(single_codes).map(|code| SinglePlan {
        code,
        phase: p(phase1),
        doppler: p(doppler1),
    });
    let mut pair = None;
    if dual && let Some(code1) = p(pair_l1) {
        let bands: &[BandCandidates] = match system {
            GnssSystem::Gps => &[
                (
                    SecondBand::L2,
                    &["C2W", "C2P", "P2", "C2L", "C2X", "C2S", "C2C", "C2"],
                    &["L2W", "L2P", "L2L", "L2X", "L2S", "L2C", "L2"],
                    &["D2W", "D2P", "D2L", "D2X", "D2S", "D2C", "D2"],
                ),
                (
                    SecondBand::L5,
                    &["C5Q", "C5X", "C5I", "C5"],
                    &["L5Q", "L5X", "L5I", "L5"],
                    &["D5Q", "D5X", "D5I", "D5"],
                ),
            ],
            GnssSystem::Glonass => &[(
                SecondBand::L2,
                &["C2P", "P2", "C2C", "C2"],
                &["L2P", "L2C", "L2"],
                &["D2P", "D2C", "D2"],
            )],
        };
        pair = bands.iter().find_map(|(band2, codes, phases, dopplers)| {
            p(codes).map(|code2| PairPlan {
                band2: *band2,
                code1: code1.clone(),
                code2,
                phase1: p(phase1),
                phase2: p(phases),
                doppler1: p(doppler1),
                doppler2: p(dopplers),
            })
        });
    }
    SystemPlan {
        system,
        single,
        pair,
    }
}

/// Ionosphere-free coefficients (a1, a2) of frequencies f1 > f2: `IF = a1 X1 - a2 X2` with
/// a1 = f1^2 / (f1^2 - f2^2), a2 = f2^2 / (f1^2 - f2^2) (a1 - a2 = 1, so geometry, clocks and
/// troposphere pass unchanged while the first-order ionosphere, proportional to 1/f^2,
/// cancels). GPS L1/L2: 2.546, 1.546.
pub fn iono_free_coefficients(f1_hz: f64, f2_hz: f64) -> (f64, f64) {
    let (q1, q2) = (f1_hz * f1_hz, f2_hz * f2_hz);
    (q1 / (q1 - q2), q2 / (q1 - q2))
}

/// Noise amplification of the combination for equal, independent noise on both signals:
/// sqrt(a1^2 + a2^2) (GPS L1/L2: 2.98).
pub fn iono_free_noise_factor(f1_hz: f64, f2_hz: f64) -> f64 {
    let (a1, a2) = iono_free_coefficients(f1_hz, f2_hz);
    a1.hypot(a2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gnss::read_obs;
    use std::path::Path;

    #[test]
    fn the_real_file_pairs_c1_with_p2() {
        let o = read_obs(&Path::new(env!("CARGO_MANIFEST_DIR")).join("data/rinex/30400920.05o"))
            .unwrap();
        let p = plan(&o, GnssSystem::Gps, true);
        let s = p.single.as_ref().unwrap();
        assert_eq!((s.code.code.as_str(), s.code.index), ("C1", 1));
        assert_eq!(s.phase.as_ref().unwrap().code, "L1");
        assert!(s.doppler.is_none());
        let pair = p.pair.as_ref().unwrap();
        assert_eq!(pair.band2, SecondBand::L2);
        assert_eq!(
            (pair.code1.code.as_str(), pair.code2.code.as_str()),
            ("C1", "P2")
        );
        assert_eq!(pair.phase2.as_ref().unwrap().code, "L2");
        assert_eq!(p.describe(), "C1+P2");
        assert!(!pair.is_p_code_pair(), "C/A on L1");
        assert!(plan(&o, GnssSystem::Gps, false).pair.is_none());
    }

    #[test]
    fn coefficients_cancel_a_first_order_ionosphere() {
        let (a1, a2) = iono_free_coefficients(GPS_L1_HZ, GPS_L2_HZ);
        assert!((a1 - a2 - 1.0).abs() < 1e-12);
        assert!((a1 - 2.5457).abs() < 1e-4 && (a2 - 1.5457).abs() < 1e-4);
        // I / f^2 on each frequency: the combination has none left.
        let i1 = 5.0;
        let i2 = i1 * (GPS_L1_HZ / GPS_L2_HZ).powi(2);
        assert!((a1 * i1 - a2 * i2).abs() < 1e-12);
        assert!((iono_free_noise_factor(GPS_L1_HZ, GPS_L2_HZ) - 2.978).abs() < 1e-3);
        // GLONASS channel +1: G1/G2 = 9/7 whatever the channel.
        let r = glonass_g1_hz(1) / glonass_g2_hz(1);
        assert!((r - 9.0 / 7.0).abs() < 1e-12);
    }
}
