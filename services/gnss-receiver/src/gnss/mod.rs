//! Real-constellation GNSS kernels: RINEX navigation/observation parsing, GPS and GLONASS
//! satellite position and clock from broadcast ephemerides, atmosphere models, and a
//! weighted-least-squares single-point PVT with RAIM.
//!
//! Pure library: no I/O except the `read_*` / [`solve_file`] / [`write_pvt_csv`] helpers,
//! no iceoryx2. Frames: ECEF is WGS-84; GLONASS PZ-90.11 is treated as identical to WGS-84
//! (the two realisations agree to a few centimetres since 2014, which is far below the
//! broadcast-orbit error; the GLONASS ICD edition 5.1 allows this for navigation).
//! Units: SI everywhere inside (m, s, rad, m/s); the kilometre values of GLONASS navigation
//! files are converted at the parser boundary only ([`rinex_nav`]).
//!
//! Sources: IS-GPS-200 (GPS orbit, clock, Klobuchar), GLONASS ICD edition 5.1 (orbit
//! integration, clock), RINEX 2.11 and 3.04 format descriptions, Saastamoinen (1972) in the
//! standard-atmosphere form used by RTKLIB.

pub mod atmosphere;
pub mod geometry;
pub mod glonass_eph;
pub mod gps_eph;
pub mod hatch;
pub mod pvt_file;
pub mod rinex;
pub mod rinex_nav;
pub mod rinex_obs;
pub mod signals;
pub mod spp;
pub mod stats;
pub mod time;

pub use pvt_file::{
    Error, Frequencies, KlobucharSource, PvtOptions, PvtRun, solve_file, solve_obs, write_pvt_csv,
};
pub use rinex_nav::{NavData, read_nav};
pub use rinex_obs::{ObsData, read_obs};
pub use spp::{
    EpochMeasurements, EpochSolution, FixStatus, MeasModel, MeasSignal, SppOptions, solve_epoch,
    solve_epoch_models, solve_epoch_signals,
};
pub use time::GpsTime;

use std::fmt;

/// Speed of light in vacuum, m/s (IS-GPS-200 and GLONASS ICD value).
pub const C_MPS: f64 = 299_792_458.0;
/// GPS L1 carrier frequency, Hz.
pub const GPS_L1_HZ: f64 = 1_575.42e6;
/// GLONASS G1 FDMA centre frequency (channel 0), Hz, and channel spacing, Hz.
pub const GLO_G1_BASE_HZ: f64 = 1_602.0e6;
pub const GLO_G1_STEP_HZ: f64 = 0.5625e6;

/// GLONASS G1 carrier frequency of frequency channel `k` (-7..=+6), Hz.
pub fn glonass_g1_hz(k: i8) -> f64 {
    GLO_G1_BASE_HZ + f64::from(k) * GLO_G1_STEP_HZ
}

/// A satellite navigation system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum GnssSystem {
    Gps,
    Glonass,
}

impl GnssSystem {
    /// RINEX system letter.
    pub fn letter(self) -> char {
        match self {
            GnssSystem::Gps => 'G',
            GnssSystem::Glonass => 'R',
        }
    }

    /// The system's code on the wire ([`navbox_protocol::sat_system`]).
    pub fn wire(self) -> u8 {
        match self {
            GnssSystem::Gps => navbox_protocol::sat_system::GPS,
            GnssSystem::Glonass => navbox_protocol::sat_system::GLONASS,
        }
    }

    /// From its code on the wire ([`navbox_protocol::sat_system`]).
    pub fn from_wire(code: u8) -> Option<Self> {
        match code {
            navbox_protocol::sat_system::GPS => Some(GnssSystem::Gps),
            navbox_protocol::sat_system::GLONASS => Some(GnssSystem::Glonass),
            _ => None,
        }
    }

    /// From a RINEX system letter; a blank means GPS (RINEX 2).
    pub fn from_letter(c: char) -> Option<Self> {
        match c {
            'G' | ' ' => Some(GnssSystem::Gps),
            'R' => Some(GnssSystem::Glonass),
            _ => None,
        }
    }
}

/// A satellite: system and PRN (GPS) or slot number (GLONASS).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SatId {
    pub system: GnssSystem,
    pub prn: u8,
}

impl SatId {
    pub fn gps(prn: u8) -> Self {
        SatId {
            system: GnssSystem::Gps,
            prn,
        }
    }
    pub fn glonass(slot: u8) -> Self {
        SatId {
            system: GnssSystem::Glonass,
            prn: slot,
        }
    }
    /// The satellite of a wire message's `system` and `prn` (`None`: a system this version
    /// does not know).
    pub fn from_wire(system: u8, prn: u8) -> Option<Self> {
        GnssSystem::from_wire(system).map(|system| SatId { system, prn })
    }
}

impl fmt::Display for SatId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{:02}", self.system.letter(), self.prn)
    }
}

impl std::str::FromStr for SatId {
    type Err = String;
    /// `G05`, `R12` (RINEX notation; `G` GPS PRN 1..=63, `R` GLONASS slot 1..=63).
    fn from_str(s: &str) -> Result<Self, String> {
        let mut ch = s.chars();
        let sys = ch
            .next()
            .and_then(|c| {
                if c == ' ' {
                    None
                } else {
                    GnssSystem::from_letter(c)
                }
            })
            .ok_or_else(|| "not G (GPS) or R (GLONASS)".to_string())?;
        let prn: u8 = ch
            .as_str()
            .trim()
            .parse()
            .map_err(|_| "no number after the system letter".to_string())?;
        if !(1..=63).contains(&prn) {
            return Err(format!("number {prn} outside 1..=63"));
        }
        Ok(SatId { system: sys, prn })
    }
}

/// Satellite state at a transmit time, as used by the PVT.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SatState {
    /// Antenna phase-centre position (broadcast = APC for GPS, centre of mass for GLONASS;
    /// the difference is absorbed by the broadcast clock at the metre level) in ECEF at the
    /// transmit time, m.
    pub pos_ecef_m: nalgebra::Vector3<f64>,
    /// Velocity relative to ECEF at the transmit time, m/s.
    pub vel_ecef_mps: nalgebra::Vector3<f64>,
    /// Satellite clock offset from system time including the relativistic correction, but
    /// without any group delay, s (GPS: IS-GPS-200 20.3.3.3.3.1; GLONASS: -tau_n + gamma_n dt).
    pub clock_bias_s: f64,
    /// Satellite clock drift, s/s.
    pub clock_drift_s_s: f64,
    /// L1 group delay to subtract from `clock_bias_s` for a single-frequency L1 user, s
    /// (GPS TGD; 0 for GLONASS, whose broadcast tau_n applies to L1 as is, GLONASS ICD 5.1
    /// section 4.4: only L2 users apply delta-tau_n).
    pub group_delay_l1_s: f64,
    /// 1-sigma signal-in-space range error from the broadcast accuracy, m.
    pub sisre_sigma_m: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A system's wire code is its RINEX letter, and decodes back; an unknown one is none.
    #[test]
    fn wire_codes_round_trip() {
        for s in [GnssSystem::Gps, GnssSystem::Glonass] {
            assert_eq!(s.wire(), s.letter() as u8);
            assert_eq!(GnssSystem::from_wire(s.wire()), Some(s));
            let sat = SatId { system: s, prn: 7 };
            assert_eq!(SatId::from_wire(s.wire(), 7), Some(sat));
            assert_eq!(navbox_protocol::sat_label(s.wire(), 7), sat.to_string());
        }
        assert_eq!(SatId::from_wire(b'E', 1), None);
    }
}
