//! `nav-computer --config FILE.json`: the navigation computer process (started by
//! `navbox run`, or by its systemd unit). All of it is the [`NavComputer`] service and the
//! shared runner.

use nav_computer::service::{NavComputer, NavComputerConfig};
use navbox_protocol::SourceId;
use navbox_runtime::process::service_main;

fn main() -> std::process::ExitCode {
    service_main::<NavComputerConfig>(SourceId::NavComputer, |cfg, run| {
        Ok(Box::new(NavComputer::new(cfg)?.with_checkpoint(
            &run.out_dir.join("state").join("nav-computer.ckpt"),
        )))
    })
}
