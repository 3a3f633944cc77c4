//! The receiver's file and stream outputs of a run: `nmea.log` (and its TCP stream) in every
//! mode, and RINEX observations plus the navigation files used in the modes with observables.

use navbox_common::fsutil::{AtomicFile, FileError};
use navbox_protocol::GnssPvt;

/// Why an output could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error(transparent)]
    File(#[from] FileError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("{0}")]
    Other(String),
}

impl From<OutputError> for navbox_common::service::ServiceError {
    fn from(e: OutputError) -> Self {
        match e {
            OutputError::File(f) => navbox_common::service::ServiceError::File(f),
            other => navbox_common::service::ServiceError::Other(other.to_string()),
        }
    }
}

/// The receiver's standard outputs in the run directory, written by every run:
/// `nmea.log` (NMEA 0183, also served on `gnss.nmea_tcp_port` when set) and, in the modes
/// with observables (`spp`), `receiver.obs` (RINEX 3 observations), `receiver.nav` (the GPS
/// navigation file used, verbatim) and `receiver.gnav` (the GLONASS one, when GLONASS orbits
/// are flown; RINEX 2 cannot mix systems in one file). Files are written to temporary names and
/// renamed only when the run completes.
pub struct ReceiverOutputs {
    rinex: Option<RinexOutputs>,
    nmea: AtomicFile,
    server: Option<crate::output::NmeaServer>,
}

struct RinexOutputs {
    obs: crate::output::rinex_obs_writer::RinexObsWriter,
    /// (path, text) of each navigation file used.
    nav: Vec<(std::path::PathBuf, std::sync::Arc<str>)>,
}

impl ReceiverOutputs {
    /// `rx`: the measurement receiver, when the mode has one; `nmea_tcp_port`: serve NMEA.
    pub fn create(
        dir: &std::path::Path,
        rx: Option<crate::receiver::ReceiverView<'_>>,
        approx_pos_ecef_m: &nalgebra::Vector3<f64>,
        nmea_tcp_port: Option<u16>,
    ) -> Result<Self, OutputError> {
        use crate::output::rinex_obs_writer::{ObsHeaderInfo, RinexObsWriter};
        let rinex = match rx {
            Some(rx) => Some(RinexOutputs {
                obs: RinexObsWriter::create(
                    &dir.join("receiver.obs"),
                    ObsHeaderInfo {
                        marker_name: "NAVBOX".into(),
                        approx_pos_ecef_m: *approx_pos_ecef_m,
                        systems: rx.observed_systems(),
                        glonass_slots: rx.glonass_slots(),
                    },
                )?,
                nav: rx
                    .nav_sources()
                    .iter()
                    .map(|s| {
                        let name = match s.system {
                            crate::gnss::GnssSystem::Gps => "receiver.nav",
                            crate::gnss::GnssSystem::Glonass => "receiver.gnav",
                        };
                        (dir.join(name), s.text.clone())
                    })
                    .collect(),
            }),
            None => None,
        };
        let nmea = AtomicFile::create(&dir.join("nmea.log"))?;
        let server = match nmea_tcp_port {
            Some(port) => {
                let srv = crate::output::NmeaServer::bind(port).map_err(|e| {
                    OutputError::Other(format!(
                        "gnss.nmea_tcp_port: {port}: cannot listen on 127.0.0.1:{port} (a TCP \
                         socket): {}",
                        navbox_common::fsutil::io_error_text(&e)
                    ))
                })?;
                tracing::info!(port = srv.port(), "serving NMEA on 127.0.0.1");
                Some(srv)
            }
            None => None,
        };
        Ok(ReceiverOutputs {
            rinex,
            nmea,
            server,
        })
    }

    /// The NMEA server's port (the ephemeral one when 0 was asked for).
    pub fn nmea_port(&self) -> Option<u16> {
        self.server.as_ref().map(|s| s.port())
    }

    pub fn write_epoch(
        &mut self,
        rx: Option<crate::receiver::ReceiverView<'_>>,
        pvt: &GnssPvt,
    ) -> Result<(), OutputError> {
        use crate::output::nmea::nmea_epoch;
        let sats = match rx {
            Some(rx) => {
                if let Some(r) = self.rinex.as_mut()
                    && !rx.last_obs().channels.is_empty()
                {
                    r.obs.write_epoch(rx.last_obs())?;
                }
                rx.sats_in_view()
            }
            None => Vec::new(),
        };
        let text: String = nmea_epoch(pvt, &sats).concat();
        self.nmea.write_all(text.as_bytes())?;
        if let Some(srv) = &self.server {
            srv.send(&text);
        }
        Ok(())
    }

    pub fn finish(self) -> Result<(), OutputError> {
        if let Some(r) = self.rinex {
            r.obs.finish()?;
            for (path, text) in &r.nav {
                navbox_common::fsutil::write_atomic(path, text.as_bytes())?;
            }
        }
        self.nmea.commit()?;
        Ok(())
    }
}
