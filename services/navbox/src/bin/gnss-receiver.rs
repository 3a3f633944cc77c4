//! `gnss-receiver --config FILE.json`: the GNSS receiver process (started by `navbox run`,
//! or by its systemd unit). All of it is the [`Receiver`] service and the shared runner; it
//! writes its RINEX and NMEA outputs into the run directory (unless the run records
//! nothing: `run.recording = "none"`, a soak).

use gnss_receiver::service::{Receiver, ReceiverConfig};
use navbox_protocol::SourceId;
use navbox_runtime::process::service_main;

fn main() -> std::process::ExitCode {
    service_main::<ReceiverConfig>(SourceId::GnssReceiver, |cfg, run| {
        Ok(Box::new(Receiver::new(
            cfg,
            run.duration_s,
            run.seed,
            run.side_output_dir(),
        )?))
    })
}
