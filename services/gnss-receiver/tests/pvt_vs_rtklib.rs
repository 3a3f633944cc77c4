//! `navbox pvt`'s solver against RTKLIB's single-frequency single point (rnx2rtkp with the
//! settings of `common::RNX2RTKP_SPP_CONF`, the workspace's `rnx2rtkp_spp`) on the shared
//! real RINEX, both measured against the surveyed station position: issue 10 asks for at
//! least 20 % closer, and for a navigation file without its ionosphere lines to warn and
//! stay within 0.5 m RMS. rnx2rtkp's `.pos` is read with navbox's own reference reader.

mod common;

use common::{have, out_dir, rnx2rtkp_pos};
use gnss_receiver::gnss::{Frequencies, PvtOptions, solve_file};
use gnss_receiver::replay::{GnssFileFormat, read_reference};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/rinex")
        .join(name)
}

fn station() -> Vector3<f64> {
    Vector3::new(-3978242.4348, 3382841.1715, 3649902.7667)
}

fn rms(points: impl Iterator<Item = Vector3<f64>>) -> f64 {
    let e: Vec<f64> = points.map(|p| (p - station()).norm_squared()).collect();
    (e.iter().sum::<f64>() / e.len() as f64).sqrt()
}

/// Required improvement over rnx2rtkp's 3-D RMS (issue 10: "at least 20 % closer").
const MIN_IMPROVEMENT: f64 = 0.20;

#[test]
fn navbox_pvt_is_at_least_20_percent_closer_than_rnx2rtkp() {
    if !have("rnx2rtkp", "-?") {
        return;
    }
    let dir = out_dir("pvt-vs-rtklib");
    let (obs, nav) = (data("30400920.05o"), data("30400920.05n"));
    // A copy of the navigation file without its ionosphere lines.
    let text = std::fs::read_to_string(&nav).unwrap();
    let noion = dir.join("noion.05n");
    std::fs::write(
        &noion,
        text.lines()
            .filter(|l| !l.contains("ION ALPHA") && !l.contains("ION BETA"))
            .map(|l| format!("{l}\n"))
            .collect::<String>(),
    )
    .unwrap();
    let theirs = |nav: &Path, name: &str| {
        let pos = rnx2rtkp_pos(
            &obs,
            nav,
            &dir,
            name,
            "out-solformat=xyz\nout-timeform=tow\n",
        );
        let r = read_reference(&pos, GnssFileFormat::RtklibPos, 1316, 518_400.0).unwrap();
        assert_eq!(r.points.len(), 120);
        rms(r.points.iter().map(|p| p.pos_ecef_m))
    };
    let ours = |nav: &Path, f: Frequencies, hatch: bool| {
        let o = PvtOptions {
            frequencies: f,
            hatch: hatch.then(Default::default),
            ..Default::default()
        };
        let run = solve_file(&obs, nav, &o).unwrap();
        assert_eq!(run.solutions.iter().filter(|s| s.has_fix()).count(), 120);
        (
            rms(run.solutions.iter().map(|s| s.pos_ecef_m)),
            run.warnings,
        )
    };
    let rtk = theirs(&nav, "rtk.pos");
    let rtk_noion = theirs(&noion, "rtk-noion.pos");
    let (nb, w) = ours(&nav, Frequencies::Auto, true);
    assert!(w.is_empty(), "{w:?}");
    let (nb_noion, w) = ours(&noion, Frequencies::Auto, true);
    assert_eq!(w.len(), 1, "the missing ionosphere model is a warning");
    let (l1_raw, _) = ours(&nav, Frequencies::L1, false);
    let (l1_smoothed, _) = ours(&nav, Frequencies::L1, true);
    let (iono_free, _) = ours(&nav, Frequencies::IonoFree, true);
    eprintln!(
        "3-D RMS against the station, 30400920.05o: rnx2rtkp L1 {rtk:.3} m (without ION lines \
         {rtk_noion:.3} m); navbox pvt {nb:.3} m (without ION lines {nb_noion:.3} m), \
         {:.0} % closer; L1 raw {l1_raw:.3} m, L1 smoothed {l1_smoothed:.3} m, \
         ionosphere-free C1+P2 smoothed {iono_free:.3} m",
        100.0 * (1.0 - nb / rtk)
    );
    assert!(
        nb <= (1.0 - MIN_IMPROVEMENT) * rtk,
        "navbox pvt {nb} m is not {MIN_IMPROVEMENT} closer than rnx2rtkp {rtk} m"
    );
    assert!((nb_noion - nb).abs() <= 0.5, "{nb_noion} vs {nb}");
    // Our raw L1 solution and rnx2rtkp's agree (same models): within 0.3 m RMS of each
    // other's figure.
    assert!((l1_raw - rtk).abs() < 0.3, "{l1_raw} vs {rtk}");
}
