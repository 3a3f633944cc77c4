//! Standard outputs of the receiver: RINEX 3.04 observations, the navigation file used, and
//! NMEA 0183 (file and TCP stream).
//!
//! Files are written through `navbox_common::fsutil::AtomicFile` (`<path>.tmp`, renamed to
//! `<path>` when complete), so a reader never sees a partial file under the final name.

pub mod nmea;
pub mod rinex_obs_writer;

pub use nmea::{NmeaServer, SatInView, nmea_checksum, nmea_epoch};
pub use rinex_obs_writer::{ObsHeaderInfo, RinexObsWriter};

pub mod files;

pub use files::{OutputError, ReceiverOutputs};
