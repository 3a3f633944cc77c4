//! The scenario keys `navbox js-sweep` and `navbox paper` set, and the values they give
//! them, in one table.
//!
//! The sweeps and the paper's experiments are scenarios with a few keys overridden
//! (`--set key=value` strings through the scenario loader, so a wrong key or value is the
//! loader's error, naming the key). Keys that other branches are adding or renaming live
//! here only: when they land, this file is the one to change (its tests say which constant
//! no longer loads).
//!
//! Every key is also read back from the loaded scenario ([`resolved`]), so a sweep's
//! output says what ran, not what was asked for.

use crate::scenario::Scenario;
use serde_json::Value;

/// The receiver's oscillator model (`tcxo` | `ocxo` | `rubidium` | `ideal` | `paper` |
/// `custom`).
pub const OSCILLATOR: &str = "gnss.signals.clock.oscillator";
/// The receiver clock section (read back whole: it describes the oscillator that ran
/// whatever its model's fields are).
pub const CLOCK_SECTION: &str = "gnss.signals.clock";
/// The pilot PLL discriminator (`normalised-coherent` | `normalised-atan2` | `atan2` | ...).
pub const PLL_DISCRIMINATOR_PILOT: &str = "gnss.tracking.pll.discriminator_pilot";
/// How the receiver clock enters the aided loops: estimated once for all channels, or not
/// at all (each aided channel then runs at [`PLL_AIDED_WITHOUT_CLOCK_BW_HZ`]).
pub const CLOCK_AIDING: &str = "gnss.tracking.clock_aiding";
/// [`CLOCK_AIDING`]'s value for "the clock estimated once, common to all channels" (a
/// Kalman filter of the oscillator on every aided channel's discriminator).
pub const CLOCK_AIDING_COMMON: &str = "common";
/// [`CLOCK_AIDING`]'s value for the previous common design, a fixed 5 Hz 3rd-order loop
/// (for comparison).
pub const CLOCK_AIDING_LOOP: &str = "loop";
/// [`CLOCK_AIDING`]'s value for "no clock estimate".
pub const CLOCK_AIDING_NONE: &str = "none";
/// PLL noise bandwidths, Hz: unaided, aided (clock estimated), aided without a clock
/// estimate.
pub const PLL_UNAIDED_BW_HZ: &str = "gnss.tracking.pll.unaided_bw_hz";
pub const PLL_AIDED_BW_HZ: &str = "gnss.tracking.pll.aided_bw_hz";
pub const PLL_AIDED_WITHOUT_CLOCK_BW_HZ: &str = "gnss.tracking.pll.aided_without_clock_bw_hz";
/// What aids the loops: `nav` (the EKF) or `truth`.
pub const AIDING_SOURCE: &str = "gnss.tracking.aiding_source";
/// The receiver extrapolates each aiding message to its interval (timestamp latency
/// compensation); `false`: used as if current.
pub const AIDING_EXTRAPOLATION: &str = "gnss.tracking.aiding_extrapolation";
/// Aiding older than this at the interval's middle is not used, s.
pub const AIDING_MAX_AGE_S: &str = "gnss.tracking.aiding_max_age_s";
/// The aiding is flagged valid after this long integrated, s (3600: never in a sweep).
pub const AIDING_SETTLE_S: &str = "nav.integration.aiding_settle_s";
/// The declared aiding-link latency, s.
pub const AIDING_DELAY_S: &str = "nav.aiding_delay_s";
/// The jammers (an array of tables: `js_profile_db`, `q`, ...).
pub const JAMMERS: &str = "gnss.jammers";
pub const GNSS_MODE: &str = "gnss.mode";
pub const SIGNAL_GPS: &str = "gnss.signals.signal_gps";
pub const SIGNAL_GLONASS: &str = "gnss.signals.signal_glonass";
pub const ANTENNA_GAIN_DB: &str = "gnss.signals.antenna_gain_db";
pub const NAV_FILTER: &str = "nav.filter";
pub const OUTAGES_S: &str = "gnss.outages_s";
pub const DURATION_S: &str = "duration_s";
pub const SEED: &str = "seed";
/// Initial attitude error of the nav computer, arcmin (NED).
pub const INITIAL_ATT_ERROR_ARCMIN: &str = "nav.initial_error.att_ned_arcmin";
/// The receiver's epoch -> PVT published delay, s.
pub const GNSS_OUTPUT_DELAY_S: &str = "gnss.output_delay_s";
/// Fuse each PVT at its time of validity (`false`: at arrival).
pub const DELAY_COMPENSATION: &str = "nav.integration.delay_compensation";
/// The true antenna offset from the IMU, body axes, m.
pub const ANTENNA_LEVER_ARM_TRUE_M: &str = "gnss.antenna_lever_arm_body_m";
/// The antenna offset the nav computer assumes (compensates), body axes, m.
pub const ANTENNA_LEVER_ARM_NAV_M: &str = "nav.integration.lever_arm_body_m";
/// The attitude oscillations of the `paper-hd` trajectory (the paper gives none), deg.
pub const ROLL_AMPLITUDE_DEG: &str = "trajectory.roll_amplitude_deg";
pub const PITCH_AMPLITUDE_DEG: &str = "trajectory.pitch_amplitude_deg";
pub const YAW_AMPLITUDE_DEG: &str = "trajectory.yaw_amplitude_deg";

/// `key=value`, the value in TOML syntax (as `--set` takes it).
pub fn set(key: &str, toml_value: impl std::fmt::Display) -> String {
    format!("{key}={toml_value}")
}

/// `key="text"`: a TOML string value.
pub fn set_str(key: &str, text: &str) -> String {
    format!("{key}=\"{text}\"")
}

/// The JSON pointer of a dotted scenario key (`gnss.tracking.pll` -> `/gnss/tracking/pll`).
pub fn pointer(key: &str) -> String {
    format!("/{}", key.replace('.', "/"))
}

/// The value of `key` in the loaded scenario (its serialised form), `null` if it has none.
pub fn resolved(sc: &Scenario, key: &str) -> Value {
    serde_json::to_value(sc)
        .ok()
        .and_then(|v| v.pointer(&pointer(key)).cloned())
        .unwrap_or(Value::Null)
}

/// The keys a sweep combination reads back from the scenario it ran ([`resolved`]).
pub const RESOLVED_KEYS: &[&str] = &[
    CLOCK_SECTION,
    PLL_DISCRIMINATOR_PILOT,
    CLOCK_AIDING,
    PLL_UNAIDED_BW_HZ,
    PLL_AIDED_BW_HZ,
    PLL_AIDED_WITHOUT_CLOCK_BW_HZ,
    AIDING_SOURCE,
    AIDING_EXTRAPOLATION,
    SIGNAL_GLONASS,
];

/// A short name of the oscillator a scenario runs: its `oscillator` value when the clock
/// section has one, else the Wiener-frequency model's PSD (`wiener-s11`).
pub fn oscillator_name(sc: &Scenario) -> String {
    let clock = resolved(sc, CLOCK_SECTION);
    if let Some(s) = clock.get("oscillator").and_then(Value::as_str) {
        return s.to_string();
    }
    match clock.get("oscillator_psd_rad2ps3").and_then(Value::as_f64) {
        Some(s) => format!("wiener-s{s}"),
        None => "scenario".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::load;

    /// Every key this table sets exists in today's scenarios, with the values it gives
    /// (a renamed key or value fails here, naming the constant to change).
    #[test]
    fn every_key_loads_with_the_values_the_sweeps_give_it() {
        let cases = [
            set_str(PLL_DISCRIMINATOR_PILOT, "normalised-coherent"),
            set_str(PLL_DISCRIMINATOR_PILOT, "normalised-atan2"),
            set_str(PLL_DISCRIMINATOR_PILOT, "atan2"),
            set_str(CLOCK_AIDING, CLOCK_AIDING_COMMON),
            set_str(CLOCK_AIDING, CLOCK_AIDING_NONE),
            set(PLL_UNAIDED_BW_HZ, 30.0),
            set(PLL_AIDED_BW_HZ, 0.7),
            set(PLL_AIDED_WITHOUT_CLOCK_BW_HZ, 3.0),
            set_str(AIDING_SOURCE, "truth"),
            set(AIDING_EXTRAPOLATION, false),
            set(AIDING_MAX_AGE_S, 0.06),
            set(AIDING_SETTLE_S, 3600.0),
            set(AIDING_DELAY_S, 0.01),
            set(
                JAMMERS,
                "[{js_profile_db = [[0.0, -200.0], [10.0, 50.0]], q = 1.0}]",
            ),
            set_str(GNSS_MODE, "tracking"),
            set_str(SIGNAL_GPS, "glo-l3oc"),
            set_str(SIGNAL_GLONASS, "glo-l3oc"),
            set(ANTENNA_GAIN_DB, "[[0.0, 0.0], [90.0, 0.0]]"),
            set_str(NAV_FILTER, "free-inertial"),
            set(OUTAGES_S, "[]"),
            set(DURATION_S, 60.0),
            set(SEED, 3),
            set(INITIAL_ATT_ERROR_ARCMIN, "[0.0, 0.0, 0.0]"),
            set(GNSS_OUTPUT_DELAY_S, 0.1),
            set(DELAY_COMPENSATION, false),
            set(ANTENNA_LEVER_ARM_TRUE_M, "[1.0, 0.5, -1.0]"),
            set(ANTENNA_LEVER_ARM_NAV_M, "[1.0, 0.5, -1.0]"),
            set(ROLL_AMPLITUDE_DEG, 0.0),
            set(PITCH_AMPLITUDE_DEG, 0.0),
            set(YAW_AMPLITUDE_DEG, 0.0),
        ];
        for c in &cases {
            let sc = load("paper-table2-tracking", std::slice::from_ref(c))
                .unwrap_or_else(|e| panic!("{c}: {e}"));
            let (key, _) = c.split_once('=').unwrap();
            assert!(!resolved(&sc, key).is_null(), "{key} not read back");
        }
        let sc = load(
            "paper-table2-tracking",
            &[set_str(PLL_DISCRIMINATOR_PILOT, "atan2")],
        )
        .unwrap();
        assert_eq!(resolved(&sc, PLL_DISCRIMINATOR_PILOT), "atan2");
    }

    /// The oscillator key either loads (once the oscillator models land) or is refused by
    /// the loader with its name in the error.
    #[test]
    fn the_oscillator_key_loads_or_is_refused_by_name() {
        match load("paper-hd", &[set_str(OSCILLATOR, "tcxo")]) {
            Ok(sc) => assert_eq!(oscillator_name(&sc), "tcxo"),
            Err(e) => assert!(e.to_string().contains("oscillator"), "{e}"),
        }
        let sc = load("paper-hd", &[]).unwrap();
        assert!(!oscillator_name(&sc).is_empty());
    }
}
