//! Standard outputs of the receiver: RINEX 3.04 observations, the navigation file used, and
//! NMEA 0183 (file and TCP stream).
//!
//! Files are written to `<path>.tmp` and renamed to `<path>` when complete, so a reader
//! never sees a partial file under the final name.

pub mod nmea;
pub mod rinex_obs_writer;

pub use nmea::{NmeaServer, SatInView, nmea_checksum, nmea_epoch};
pub use rinex_obs_writer::{ObsHeaderInfo, RinexObsWriter};

use std::io::Write;
use std::path::{Path, PathBuf};

/// `<path>.tmp`.
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".tmp");
    PathBuf::from(s)
}

/// Writes `text` to `path` through `<path>.tmp` and a rename.
pub fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = tmp_path(path);
    let mut f = std::fs::File::create(&tmp)?;
    f.write_all(text.as_bytes())?;
    f.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// Writes the navigation source used by the receiver, verbatim (the GPS RINEX 2 file for
/// `receiver.nav`; a GLONASS RINEX 2 file goes to a sibling `receiver.gnav`, since RINEX 2
/// cannot mix systems and RTKLIB reads both).
pub fn write_nav_copy(path: &Path, text: &str) -> std::io::Result<()> {
    write_atomic(path, text)
}
