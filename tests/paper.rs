//! `navbox paper --quick` end to end (the real binaries: Table 2's columns on three
//! processes over iceoryx2, the sweeps and the beyond-the-paper cases in process, a short
//! real-time latency run). No wall-clock figure is asserted. What is asserted: the command
//! passes its own documented bounds; `paper.json` has every column and row with the paper's
//! value beside it; the first seed's three-process and in-process digests agree; the
//! percentiles are what the per-run records give again; the report shows the JSON's numbers
//! and is a function of the JSON alone (`--render` writes the same report again).

mod support;
use navbox_experiments::paper::{PaperReport, recompute};
use navbox_experiments::paper_report::num;
use std::process::Command;
use support::*;

#[test]
fn paper_quick_reproduces_table2_and_its_report_reads_back_from_the_json() {
    let d = out_dir("paper-quick");
    let o = Command::new(bin("navbox"))
        .args(["paper", "--quick", "--out"])
        .arg(&d)
        .output()
        .expect("spawn navbox");
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        stderr_of(&o)
    );
    let text = std::fs::read_to_string(d.join("paper.json")).unwrap();
    let raw: serde_json::Value = serde_json::from_str(&text).unwrap();
    let r: PaperReport = serde_json::from_str(&text).unwrap();
    assert!(r.quick);
    assert!(r.bounds_pass(), "{:?}", r.bounds);
    assert!(r.bounds.len() >= 10);

    // Every column and row, with the paper's value beside each (where the paper has one).
    for col in ["integrated", "gnss_only", "ins_only", "autonomous"] {
        for row in ["pos_m", "vel_mps", "att_arcmin", "js_db"] {
            let cell = get(&raw, &format!("/table2/{col}/{row}"));
            assert!(
                cell.get("value").is_some() && cell.get("paper").is_some(),
                "{col}.{row}"
            );
        }
    }
    let t = &r.table2;
    for c in [
        &t.integrated.pos_m,
        &t.integrated.vel_mps,
        &t.integrated.att_arcmin,
        &t.integrated.js_db,
        &t.gnss_only.pos_m,
        &t.gnss_only.vel_mps,
        &t.gnss_only.js_db,
        &t.ins_only.pos_m,
        &t.ins_only.vel_mps,
        &t.ins_only.att_arcmin,
        &t.autonomous.pos_m,
        &t.autonomous.vel_mps,
        &t.autonomous.att_arcmin,
    ] {
        assert!(c.value.is_some_and(f64::is_finite), "{c:?}");
        assert!(c.paper.is_some(), "{c:?}");
    }
    assert!(t.gnss_only.att_arcmin.value.is_none() && t.ins_only.js_db.value.is_none());
    assert_eq!(r.runs, 2);

    // The deployed system: every Table 2 seed on three processes, the first one checked
    // against the same seed in process.
    let dc = &r.processes.digest_check;
    assert!(dc.equal, "{dc:?}");
    assert_eq!(dc.three_process_digest, dc.in_process_digest);
    for case in ["table2", "gnss_only", "ins_only"] {
        let recs: Vec<_> = r.records.iter().filter(|x| x.case == case).collect();
        assert_eq!(recs.len(), 2, "{case}");
        assert!(
            recs.iter().all(|x| x.processes == "three-processes"),
            "{case}"
        );
    }
    let seed1 = r
        .records
        .iter()
        .find(|x| x.case == "table2" && x.seed == dc.seed)
        .unwrap();
    assert_eq!(seed1.digest, dc.three_process_digest);

    // The percentiles are the records' (what a merge of sharded campaigns recomputes).
    let mut again = r.clone();
    recompute(&mut again);
    assert_eq!(again.table2, r.table2);
    assert_eq!(again.bounds, r.bounds);

    // The report shows the JSON's numbers, and is made from the JSON alone.
    let md = std::fs::read_to_string(d.join("report.md")).unwrap();
    for c in [
        &t.integrated.vel_mps,
        &t.autonomous.pos_m,
        &t.gnss_only.js_db,
    ] {
        let v = num(c.value.unwrap());
        assert!(md.contains(&format!("**{v}**")), "{v} not in report.md");
    }
    let html = std::fs::read_to_string(d.join("report.html")).unwrap();
    assert_eq!(html.matches("<figure>").count(), r.figures.len());
    assert!(r.figures.len() >= 5);
    assert!(!html.contains("src=") && !html.contains("href="));
    for f in &r.figures {
        let svg = std::fs::read_to_string(d.join(&f.file)).unwrap();
        assert!(svg.starts_with("<svg"), "{}", f.file);
    }
    let o = Command::new(bin("navbox"))
        .args(["paper", "--render"])
        .arg(&d)
        .output()
        .expect("spawn navbox");
    assert!(o.status.success(), "{}", stderr_of(&o));
    assert_eq!(std::fs::read_to_string(d.join("report.md")).unwrap(), md);
    assert!(d.join("js-sweep").join("js-sweep.json").is_file());
    assert!(d.join("latency").join("latency.json").is_file());
    // The three-process runs' recordings are gone once read (unless --keep-runs).
    assert!(!d.join("runs").join("table2-s1").join("rec").exists());
    assert!(
        d.join("runs")
            .join("table2-s1")
            .join("summary.json")
            .is_file()
    );
}

/// A bad option names itself and nothing runs.
#[test]
fn paper_refuses_a_bad_option_by_name() {
    let d = out_dir("paper-bad");
    for (args, needle) in [
        (vec!["--runs", "0"], "--runs"),
        (vec!["--quick", "--beyond-runs", "5"], "--beyond-runs"),
        (vec!["--quick", "--set", "nav.no_such_key=1"], "no_such_key"),
        (vec!["--quick", "--oscillators", "quartz"], "quartz"),
    ] {
        let o = Command::new(bin("navbox"))
            .arg("paper")
            .args(&args)
            .arg("--out")
            .arg(&d)
            .output()
            .expect("spawn navbox");
        assert!(!o.status.success(), "{args:?}");
        assert!(
            stderr_of(&o).contains(needle),
            "{args:?}: {}",
            stderr_of(&o)
        );
        assert!(!d.join("paper.json").exists());
    }
}
