//! Jammers: the interference a scenario puts on the receiver, as J/S (jammer-to-signal power
//! ratio at the correlator input) versus time, broadband or on chosen satellites, each with
//! its spectral separation coefficient Q.
//!
//! Effective carrier-to-noise density (Kaplan & Hegarty 2nd ed. eq. 9.12; tracking oracle):
//! `(C/N0)_eff = 1 / (1/(C/N0) + sum_j (J/S)_j / (Q_j Rc))`, with `Rc` the chip rate. Q is
//! about 1 for a narrowband jammer, 1.5 for a matched-spectrum one, 2 for wideband noise.
//!
//! A jammer's J/S is a piecewise-linear profile in scenario time (a step is two points at the
//! same time; held beyond the ends), optionally gated on and off: `on_s` of every `period_s`
//! between `start_s` and `end_s` (bursts, duty cycles). Off, it contributes nothing. With
//! `repeat_s` the whole jammer (profile and gating) is periodic: it is evaluated at
//! `t mod repeat_s`, so one cycle of ramps and bursts repeats over hours (a soak).

use crate::gnss::SatId;
use navbox_common::config::ConfigError;
use serde::{Deserialize, Serialize};

/// On/off gating of a jammer: on for `on_s` at the start of every `period_s`, from `start_s`
/// to `end_s` (off outside).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnOff {
    pub period_s: f64,
    pub on_s: f64,
    #[serde(default)]
    pub start_s: f64,
    /// Default: never ends.
    #[serde(default = "forever")]
    pub end_s: f64,
}

fn forever() -> f64 {
    f64::MAX
}

/// One jammer (`[[gnss.jammers]]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JammerConfig {
    /// J/S profile `[[t_s, js_db], ...]`, piecewise linear in scenario time, ascending t.
    pub js_profile_db: Vec<[f64; 2]>,
    /// Spectral separation coefficient Q (1 narrowband, ~1.5 matched, ~2 wideband noise).
    #[serde(default = "default_q")]
    pub q: f64,
    /// Bursts and on/off cycles (absent: always on).
    #[serde(default)]
    pub on_off: Option<OnOff>,
    /// Only these satellites, e.g. `["G05", "R12"]` (empty: broadband, every satellite).
    #[serde(default)]
    pub sats: Vec<String>,
    /// Repeat the jammer (profile and on/off gating) with this period, s: it is evaluated
    /// at `t mod repeat_s` (absent: once, held beyond the profile's ends). The profile's
    /// times must lie in `[0, repeat_s]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub repeat_s: Option<f64>,
}

impl JammerConfig {
    /// The time at which the jammer's profile and gating are evaluated for scenario time
    /// `t_s` (`t mod repeat_s` for a periodic jammer).
    fn local_time_s(&self, t_s: f64) -> f64 {
        match self.repeat_s {
            Some(p) => t_s.rem_euclid(p),
            None => t_s,
        }
    }
}

fn default_q() -> f64 {
    2.0
}

/// Piecewise-linear interpolation in a table of [x, y], held beyond the ends.
pub fn interp(table: &[[f64; 2]], x: f64) -> f64 {
    match table {
        [] => 0.0,
        [only] => only[1],
        _ => {
            if x <= table[0][0] {
                return table[0][1];
            }
            for w in table.windows(2) {
                if x <= w[1][0] {
                    let span = w[1][0] - w[0][0];
                    if span <= 0.0 {
                        return w[1][1];
                    }
                    return w[0][1] + (w[1][1] - w[0][1]) * (x - w[0][0]) / span;
                }
            }
            table[table.len() - 1][1]
        }
    }
}

/// (C/N0)_eff under jamming, all linear: C/N0 in Hz, `js_over_q` = sum of (J/S)/Q, Rc in
/// chips/s.
pub fn cn0_eff_hz(cn0_hz: f64, js_over_q: f64, chip_rate_cps: f64) -> f64 {
    1.0 / (1.0 / cn0_hz + js_over_q / chip_rate_cps)
}

/// The scenario's jammers, resolved (satellite names parsed).
#[derive(Debug, Clone, Default)]
pub struct Jamming {
    jammers: Vec<(JammerConfig, Vec<SatId>)>,
}

impl Jamming {
    /// Validate and resolve `jammers` (errors name `<prefix>[i].<key>`).
    pub fn new(jammers: &[JammerConfig], prefix: &str) -> Result<Self, ConfigError> {
        let mut out = Vec::with_capacity(jammers.len());
        for (i, j) in jammers.iter().enumerate() {
            let key = |k: &str| format!("{prefix}[{i}].{k}");
            let p = &j.js_profile_db;
            if p.is_empty()
                || p.iter().flatten().any(|x| !x.is_finite())
                || p.windows(2).any(|w| w[1][0] < w[0][0])
                || p.iter().any(|e| e[1].abs() > 200.0)
            {
                return Err(ConfigError::key(
                    key("js_profile_db"),
                    "needs [[t_s, js_db], ...]: finite, ascending t_s, |js_db| <= 200",
                ));
            }
            if !(j.q.is_finite() && j.q > 0.0 && j.q <= 100.0) {
                return Err(ConfigError::key(
                    key("q"),
                    format!("must be in (0, 100], got {}", j.q),
                ));
            }
            if let Some(g) = &j.on_off {
                let ok = g.period_s.is_finite()
                    && g.period_s > 0.0
                    && g.on_s.is_finite()
                    && g.on_s >= 0.0
                    && g.on_s <= g.period_s
                    && g.start_s.is_finite()
                    && !g.end_s.is_nan()
                    && g.end_s > g.start_s;
                if !ok {
                    return Err(ConfigError::key(
                        key("on_off"),
                        "needs 0 <= on_s <= period_s, period_s > 0, start_s < end_s (finite)",
                    ));
                }
            }
            if let Some(r) = j.repeat_s {
                let last_t = p.last().map_or(0.0, |e| e[0]);
                if !(r.is_finite() && r > 0.0 && p[0][0] >= 0.0 && last_t <= r) {
                    return Err(ConfigError::key(
                        key("repeat_s"),
                        format!(
                            "must be finite and > 0 with every js_profile_db time in [0, \
                             repeat_s], got {r} (profile times {} .. {last_t} s)",
                            p[0][0]
                        ),
                    ));
                }
            }
            let mut sats = Vec::with_capacity(j.sats.len());
            for s in &j.sats {
                sats.push(s.parse::<SatId>().map_err(|e| {
                    ConfigError::key(key("sats"), format!("{s:?}: {e} (e.g. \"G05\", \"R12\")"))
                })?);
            }
            out.push((j.clone(), sats));
        }
        Ok(Jamming { jammers: out })
    }

    pub fn is_empty(&self) -> bool {
        self.jammers.is_empty()
    }

    /// `sum (J/S)/Q` (linear) on satellite `sat` at scenario time `t_s`.
    pub fn js_over_q(&self, t_s: f64, sat: SatId) -> f64 {
        let mut sum = 0.0;
        for (j, sats) in &self.jammers {
            if !sats.is_empty() && !sats.contains(&sat) {
                continue;
            }
            let t_s = j.local_time_s(t_s);
            if let Some(g) = &j.on_off {
                if t_s < g.start_s || t_s >= g.end_s {
                    continue;
                }
                if (t_s - g.start_s).rem_euclid(g.period_s) >= g.on_s {
                    continue;
                }
            }
            sum += 10f64.powf(interp(&j.js_profile_db, t_s) / 10.0) / j.q;
        }
        sum
    }

    /// The strongest J/S among the jammers on `sat` at `t_s`, dB (`None`: no jammer on).
    pub fn js_db(&self, t_s: f64, sat: SatId) -> Option<f64> {
        let mut best: Option<f64> = None;
        for (j, sats) in &self.jammers {
            if !sats.is_empty() && !sats.contains(&sat) {
                continue;
            }
            let t_s = j.local_time_s(t_s);
            if let Some(g) = &j.on_off
                && (t_s < g.start_s
                    || t_s >= g.end_s
                    || (t_s - g.start_s).rem_euclid(g.period_s) >= g.on_s)
            {
                continue;
            }
            let v = interp(&j.js_profile_db, t_s);
            best = Some(best.map_or(v, |b: f64| b.max(v)));
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jammer(profile: &[[f64; 2]]) -> JammerConfig {
        JammerConfig {
            js_profile_db: profile.to_vec(),
            q: 2.0,
            on_off: None,
            sats: Vec::new(),
            repeat_s: None,
        }
    }

    #[test]
    fn a_repeating_jammer_is_periodic_in_profile_and_gating() {
        let mut j = jammer(&[[0.0, 0.0], [50.0, 60.0], [100.0, 0.0]]);
        j.on_off = Some(OnOff {
            period_s: 10.0,
            on_s: 5.0,
            start_s: 40.0,
            end_s: 60.0,
        });
        j.repeat_s = Some(200.0);
        let jam = Jamming::new(&[j.clone()], "gnss.jammers").unwrap();
        let sat: SatId = "G05".parse().unwrap();
        for k in 0..5 {
            let base = 200.0 * k as f64;
            assert_eq!(jam.js_db(base + 50.0, sat), Some(60.0));
            assert_eq!(jam.js_db(base + 41.0, sat), Some(60.0 * 41.0 / 50.0));
            assert_eq!(jam.js_db(base + 46.0, sat), None, "gated off in the cycle");
            assert_eq!(
                jam.js_db(base + 150.0, sat),
                None,
                "outside the gate window"
            );
        }
        // Without gating the profile holds 0 dB after 100 s of each cycle, then ramps again.
        j.on_off = None;
        let jam = Jamming::new(&[j.clone()], "gnss.jammers").unwrap();
        assert_eq!(jam.js_db(3.0 * 200.0 + 150.0, sat), Some(0.0));
        assert_eq!(jam.js_db(3.0 * 200.0 + 25.0, sat), Some(30.0));
        // A profile longer than the period, or a bad period, is refused naming the key.
        for bad in [Some(80.0), Some(0.0), Some(f64::NAN)] {
            j.repeat_s = bad;
            let e = Jamming::new(&[j.clone()], "gnss.jammers").unwrap_err();
            assert_eq!(e.key, "gnss.jammers[0].repeat_s", "{bad:?}");
        }
    }

    /// The oracle's figures: at Rc = 10.23 Mcps and Q = 2, 10 log10(Q Rc) = 73.1 dB-Hz, so
    /// 45 dB-Hz nominal under J/S 50.8 dB is 22.3 dB-Hz effective.
    #[test]
    fn effective_cn0_matches_the_oracle() {
        let j = Jamming::new(&[jammer(&[[0.0, 50.8]])], "gnss.jammers").unwrap();
        let sat = "R01".parse().unwrap();
        let cn0 = 10f64.powf(4.5);
        let eff = cn0_eff_hz(cn0, j.js_over_q(0.0, sat), 10.23e6);
        assert!(
            (10.0 * eff.log10() - 22.3).abs() < 0.1,
            "{}",
            10.0 * eff.log10()
        );
        // No jammer: unchanged.
        let none = Jamming::default();
        assert_eq!(cn0_eff_hz(cn0, none.js_over_q(0.0, sat), 10.23e6), cn0);
    }

    #[test]
    fn profiles_steps_bursts_and_per_satellite_jammers() {
        let mut burst = jammer(&[[0.0, 60.0]]);
        burst.on_off = Some(OnOff {
            period_s: 10.0,
            on_s: 2.0,
            start_s: 100.0,
            end_s: 200.0,
        });
        let mut one = jammer(&[[0.0, 40.0], [10.0, 40.0], [10.0, 70.0]]);
        one.sats = vec!["G05".into()];
        let j = Jamming::new(&[burst, one], "gnss.jammers").unwrap();
        let (g05, g06): (SatId, SatId) = ("G05".parse().unwrap(), "G06".parse().unwrap());
        // Before the burst window: only the per-satellite jammer on G05.
        assert_eq!(j.js_db(50.0, g06), None);
        assert_eq!(j.js_db(5.0, g05), Some(40.0));
        // The step at 10 s.
        assert_eq!(j.js_db(50.0, g05), Some(70.0));
        // Bursts: on at 100..102, 110..112, off in between and after 200.
        assert_eq!(j.js_db(101.0, g06), Some(60.0));
        assert_eq!(j.js_db(105.0, g06), None);
        assert_eq!(j.js_db(111.9, g06), Some(60.0));
        assert_eq!(j.js_db(200.5, g06), None);
        // Two jammers on one satellite add in power.
        let both = j.js_over_q(101.0, g05);
        assert!((both - (1e6 / 2.0 + 1e7 / 2.0)).abs() < 1e-3, "{both}");
    }

    #[test]
    fn bad_jammers_are_refused_naming_the_key() {
        let mut j = jammer(&[[0.0, f64::NAN]]);
        let e = Jamming::new(&[j.clone()], "gnss.jammers").unwrap_err();
        assert_eq!(e.key, "gnss.jammers[0].js_profile_db");
        j.js_profile_db = vec![[0.0, 10.0]];
        j.sats = vec!["X99".into()];
        let e = Jamming::new(&[j.clone()], "gnss.jammers").unwrap_err();
        assert_eq!(e.key, "gnss.jammers[0].sats");
        j.sats.clear();
        j.q = 0.0;
        assert_eq!(
            Jamming::new(&[j], "gnss.jammers").unwrap_err().key,
            "gnss.jammers[0].q"
        );
    }
}
