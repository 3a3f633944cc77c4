//! # navbox: the launcher
//!
//! The `navbox` command line (`main.rs`: the subcommands and their options, each handed to
//! the library that does the work) and the three service binaries (`src/bin/`, each a
//! ~15-line `main` over its service library). What is the launcher's own: [`install`] (a
//! systemd deployment under a prefix), [`top`] (a live, read-only view of a running
//! system) and `navbox epoch`.
//!
//! May depend on everything below it: `navbox-experiments` (runs turned into reports),
//! `navbox-system` (the system assembled and run), the runtime, common, the protocol and the
//! service libraries. Nothing depends on it.

pub mod install;
pub mod top;
