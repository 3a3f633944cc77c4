//! `navbox-bridge`: one end of a bridge between iceoryx2 domains over Zenoh; the same
//! command as `navbox bridge` (flags, configuration and run: [`navbox_bridge::cli`]).

use clap::Parser;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "navbox-bridge",
    about = "Carry navbox topics between iceoryx2 domains over Zenoh"
)]
struct Cli {
    #[command(flatten)]
    args: navbox_bridge::cli::Args,
}

fn main() -> ExitCode {
    navbox_bridge::cli::main(Cli::parse().args)
}
