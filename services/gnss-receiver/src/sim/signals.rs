//! Signal parameters: carrier, chip rate, code length, pilot or data channel, RINEX 3 code.
//!
//! Sources: IS-GPS-200 (L1 C/A), IS-GPS-705 (L5), GLONASS ICD CDMA L3 edition 1.0 (L3OC),
//! RINEX 3.04 table 4 (GPS: C1C, C5Q) and table 5 (GLONASS: band 3, attribute Q = L3OCp).
//!
//! A scenario may fly one system's orbits with another system's signal (e.g. GPS orbits with
//! the paper's L3OC): the signal is chosen per system in the receiver configuration, and the
//! satellite keeps its own orbit, clock and RINEX system letter.

use crate::gnss::C_MPS;
use serde::{Deserialize, Serialize};

/// A ranging signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Signal {
    /// GPS L1 C/A: data-modulated BPSK(1), Costas tracking.
    GpsL1Ca,
    /// GPS L5 quadrature (pilot) component: BPSK(10), coherent PLL.
    #[serde(rename = "gps-l5q", alias = "gps-l5-q")]
    GpsL5Q,
    /// GLONASS L3OC pilot component: BPSK(10), coherent PLL (the paper's signal).
    #[serde(rename = "glo-l3oc", alias = "glo-l3-oc")]
    GloL3Oc,
}

/// Constant parameters of a [`Signal`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalParams {
    pub carrier_hz: f64,
    pub chip_rate_cps: f64,
    /// Primary code length, chips.
    pub code_length_chips: u32,
    /// Dataless (pilot) component: coherent PLL (atan2, 90 deg rule) and coherent DLL.
    pub pilot: bool,
    /// RINEX 3 band digit and attribute letter, e.g. ('1', 'C') -> C1C L1C D1C S1C.
    pub rinex_band: char,
    pub rinex_attribute: char,
}

impl SignalParams {
    /// Carrier wavelength, m.
    pub fn wavelength_m(&self) -> f64 {
        C_MPS / self.carrier_hz
    }
    /// Length of one chip, m.
    pub fn chip_m(&self) -> f64 {
        C_MPS / self.chip_rate_cps
    }
    /// Primary code period, s.
    pub fn code_period_s(&self) -> f64 {
        f64::from(self.code_length_chips) / self.chip_rate_cps
    }
    /// The four RINEX 3 observation codes: pseudorange, phase, Doppler, signal strength.
    pub fn rinex_codes(&self) -> [String; 4] {
        let (b, a) = (self.rinex_band, self.rinex_attribute);
        [
            format!("C{b}{a}"),
            format!("L{b}{a}"),
            format!("D{b}{a}"),
            format!("S{b}{a}"),
        ]
    }
}

impl Signal {
    pub fn params(self) -> SignalParams {
        match self {
            Signal::GpsL1Ca => SignalParams {
                carrier_hz: 1_575.42e6,
                chip_rate_cps: 1.023e6,
                code_length_chips: 1023,
                pilot: false,
                rinex_band: '1',
                rinex_attribute: 'C',
            },
            Signal::GpsL5Q => SignalParams {
                carrier_hz: 1_176.45e6,
                chip_rate_cps: 10.23e6,
                code_length_chips: 10_230,
                pilot: true,
                rinex_band: '5',
                rinex_attribute: 'Q',
            },
            Signal::GloL3Oc => SignalParams {
                carrier_hz: 1_202.025e6,
                chip_rate_cps: 10.23e6,
                code_length_chips: 10_230,
                pilot: true,
                rinex_band: '3',
                rinex_attribute: 'Q',
            },
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Signal::GpsL1Ca => "gps-l1-ca",
            Signal::GpsL5Q => "gps-l5q",
            Signal::GloL3Oc => "glo-l3oc",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wavelengths_chips_and_codes() {
        let l3 = Signal::GloL3Oc.params();
        assert!((l3.wavelength_m() - 0.24941).abs() < 1e-5);
        assert!((l3.chip_m() - 29.305).abs() < 1e-3);
        assert!((l3.code_period_s() - 1e-3).abs() < 1e-15);
        let l1 = Signal::GpsL1Ca.params();
        assert!((l1.wavelength_m() - 0.190_294).abs() < 1e-6);
        assert!((l1.code_period_s() - 1e-3).abs() < 1e-15);
        assert_eq!(
            l1.rinex_codes(),
            ["C1C", "L1C", "D1C", "S1C"].map(String::from)
        );
        assert_eq!(Signal::GpsL5Q.params().rinex_codes()[0], "C5Q");
        assert_eq!(l3.rinex_codes()[1], "L3Q");
    }
}
