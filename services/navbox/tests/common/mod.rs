//! The temporary directory of a test (`mod common;` in each test file that needs one): the
//! workspace tests' own, one file for both.

#![allow(dead_code, unused_imports)] // each test file uses its own part

#[path = "../../../../tests/support/test_dir.rs"]
mod test_dir;
pub use test_dir::{TestDir, test_dir};

/// A replay's errors against its reference file (errors of the point
/// `nav.integration.lever_arm_body_m`, the antenna), and the reference itself.
pub fn errors_against_reference(
    sc: &navbox_system::scenario::Scenario,
    run: &navbox_system::inproc::InProcRun,
    reference_file: &std::path::Path,
) -> (
    Vec<navbox_experiments::evaluate::EpochError>,
    gnss_receiver::replay::ReferenceTrajectory,
) {
    let reference = gnss_receiver::replay::read_reference(
        reference_file,
        gnss_receiver::replay::GnssFileFormat::Auto,
        sc.start.gps_week,
        sc.start.gps_tow_s,
    )
    .unwrap();
    let truth = navbox_experiments::evaluate::Truth::Reference {
        reference: &reference,
        point_body_m: nalgebra::Vector3::from(sc.nav.integration.lever_arm_body_m),
    };
    let epochs = navbox_experiments::evaluate::evaluate_against(&truth, &run.solutions);
    (epochs, reference)
}

/// The horizontal part of an epoch's position error, m.
pub fn horizontal(e: &navbox_experiments::evaluate::EpochError) -> f64 {
    e.pos_err_ned_m.x.hypot(e.pos_err_ned_m.y)
}

/// Root mean square (0 for none).
pub fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}
