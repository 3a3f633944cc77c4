//! # navbox-experiments: runs turned into reports
//!
//! What the system's runs are measured against and what is made of them. Metrics return
//! data (`Summary`, `GridReport`, `PaperReport`, `SoakReport`, `ChaosReport`, ...); renderers
//! write files (JSON, CSV, Markdown, HTML, SVG) and print tables.
//!
//! - a run against truth: [`errors`] (the error kernels), [`evaluate`] (`summary.json`,
//!   `nav.csv`, the summary text), [`nav_nmea`], [`plots`], and [`run`] (`navbox run`'s work:
//!   a run of the system, then its evaluation);
//! - campaigns: [`mc`] (Monte Carlo), [`jssweep`] (J/S tolerance), [`merge`] (the shards of
//!   either), [`paper`] with [`paper_model`] and [`paper_report`] (the paper reproduced);
//! - the three processes under test: [`soak`], [`faults`] (`navbox chaos`: fault injection
//!   and its analysis), [`latency`];
//! - data: [`export`] (recordings to CSV or MCAP), [`data`] (`navbox pvt` on RINEX files,
//!   `navbox import-imu`); [`progress`] (the progress bars).
//!
//! May depend on: `navbox-system` (scenarios, the in-process system, running and supervising
//! the three processes), the runtime, common, the protocol, the trajectory and the service
//! libraries. Not on the launcher (`navbox`), which depends on it.

pub mod data;
pub mod errors;
pub mod evaluate;
pub mod export;
pub mod faults;
pub mod jssweep;
pub mod latency;
pub mod mc;
pub mod merge;
pub mod nav_nmea;
pub mod paper;
pub mod paper_model;
pub mod paper_report;
pub mod plots;
pub mod progress;
pub mod run;
pub mod soak;
