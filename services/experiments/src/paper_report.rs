//! `navbox paper`'s report and figures, rendered from `paper.json` ([`PaperReport`]) and
//! `series.json` ([`SeriesFile`]) alone: every number in `report.md` and `report.html` is
//! formatted from a field of the report (none is typed here; the test perturbs the JSON and
//! finds the new numbers), and every figure is drawn from the series and the sweep in the
//! report. `report.html` opens offline: the SVGs are inlined.
//!
//! The report is built once as a list of [`Block`]s and written twice, as Markdown and as
//! HTML.

use crate::jssweep::{self, SweepAiding};
use crate::paper_model::{Bound, Cell, FigureMeta, PaperReport, PaperValue, Row, SeriesFile, pct};
use anyhow::Context;
use navbox_common::fsutil::write_atomic;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// A piece of the report.
#[derive(Debug, Clone, PartialEq)]
pub enum Block {
    Heading(u8, String),
    /// A paragraph; `code` spans in backticks, **bold** in double stars.
    Para(String),
    List(Vec<String>),
    Table {
        head: Vec<String>,
        rows: Vec<Vec<String>>,
    },
    /// An SVG figure: its file (beside the report) and its caption.
    Figure {
        file: String,
        svg: String,
        caption: String,
    },
}

/// A number as the report prints it: three significant digits (trailing zeros dropped),
/// exponent form below 1e-3 and from 1e5.
pub fn num(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if !(1e-3..1e5).contains(&a) {
        return format!("{x:.2e}");
    }
    let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn opt(x: Option<f64>) -> String {
    x.map_or("-".into(), num)
}

fn paper_text(p: &Option<PaperValue>) -> String {
    match p {
        None => "-".into(),
        Some(PaperValue::Value(v)) => num(*v),
        Some(PaperValue::Range([a, b])) => format!("{}..{}", num(*a), num(*b)),
    }
}

/// A cell as `p95 (p50 x)` when it is over several seeds, else its value.
fn cell_text(c: &Cell) -> String {
    match (c.value, c.over_seeds) {
        (Some(v), Some(d)) if d.n > 1 => format!("{} (p50 {})", num(v), num(d.p50)),
        (Some(v), _) => num(v),
        (None, _) => "-".into(),
    }
}

/// The list of figures of a report (the files `write_all` draws).
pub fn figure_list(r: &PaperReport) -> Vec<FigureMeta> {
    let seeds = |case: &str| -> String {
        let s: Vec<u64> = r
            .records
            .iter()
            .filter(|x| x.case == case)
            .map(|x| x.seed)
            .collect();
        seed_text(&s)
    };
    let t2 = seeds("table2");
    let mut v = vec![
        FigureMeta {
            id: "fig4".into(),
            file: "fig4-velocity-convergence.svg".into(),
            title: "Fig. 4: velocity error during convergence, with the filter's 2-sigma envelope"
                .into(),
            made_by: format!("scenario {}, seeds {t2}", r.scenario),
        },
        FigureMeta {
            id: "fig5".into(),
            file: "fig5-gyro-bias.svg".into(),
            title: "Fig. 5: gyro-bias estimation error".into(),
            made_by: format!("scenario {}, seeds {t2}", r.scenario),
        },
        FigureMeta {
            id: "outage".into(),
            file: "fig-outage.svg".into(),
            title: "Errors through the GNSS outage".into(),
            made_by: format!("scenario {}, seeds {t2}", r.scenario),
        },
        FigureMeta {
            id: "js".into(),
            file: "fig-js-curves.svg".into(),
            title: "J/S curves, aided vs unaided, per oscillator".into(),
            made_by: format!(
                "scenario {} (the sweep's base), {} seeds per point ({}), {} s jammed",
                r.js_sweep.base_scenario,
                r.js_sweep.settings.seeds,
                seed_text(
                    &(0..r.js_sweep.settings.seeds)
                        .map(|k| r.js_sweep.settings.seed0 + k)
                        .collect::<Vec<_>>()
                ),
                r.js_sweep.settings.jam_s
            ),
        },
    ];
    if let Some(l) = &r.latency {
        v.push(FigureMeta {
            id: "latency".into(),
            file: "fig-latency.svg".into(),
            title: "Aiding latency (real time, three processes)".into(),
            made_by: format!(
                "scenario {} in real time for {} s, receive {}, seed 1",
                l.scenario,
                num(l.duration_s),
                l.receive
            ),
        });
    }
    v
}

/// `1..30` for a contiguous list, else the list.
fn seed_text(s: &[u64]) -> String {
    let mut v = s.to_vec();
    v.sort_unstable();
    v.dedup();
    match v.as_slice() {
        [] => "none".into(),
        [a] => a.to_string(),
        [a, .., b] if (b - a) as usize + 1 == v.len() => format!("{a}..{b}"),
        _ => v
            .iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(", "),
    }
}

fn metric_head(k: &str) -> &str {
    match k {
        "js_db" => "J/S threshold, declared loss, dB",
        "truth_slip_js_db" => "J/S threshold, true slip, dB",
        "oracle_rule_js_db" => "oracle rule, dB",
        "integrated_vel_mps" => "integrated velocity, m/s",
        "integrated_pos_m" => "integrated position, m",
        "outage_pos_m" => "position after the outage, m",
        "outage_vel_mps" => "velocity after the outage, m/s",
        "losses_of_lock" => "losses of lock before the outage",
        "aided_fraction" => "aided fraction",
        "vel_rejected_chi2" => "GNSS velocities rejected",
        other => other,
    }
}

const METRIC_ORDER: &[&str] = &[
    "js_db",
    "truth_slip_js_db",
    "oracle_rule_js_db",
    "integrated_vel_mps",
    "integrated_pos_m",
    "outage_pos_m",
    "outage_vel_mps",
    "losses_of_lock",
    "aided_fraction",
    "vel_rejected_chi2",
];

fn rows_table(rows: &[Row]) -> Block {
    let keys: Vec<&str> = METRIC_ORDER
        .iter()
        .copied()
        .filter(|k| rows.iter().any(|r| r.metrics.contains_key(*k)))
        .collect();
    let mut head = vec!["case".to_string()];
    head.extend(keys.iter().map(|k| metric_head(k).to_string()));
    head.push("command".into());
    Block::Table {
        head,
        rows: rows
            .iter()
            .map(|r| {
                let mut v = vec![r.title.clone()];
                v.extend(
                    keys.iter()
                        .map(|k| r.metrics.get(*k).map_or("".into(), cell_text)),
                );
                v.push(format!("`{}`", r.command));
                v
            })
            .collect(),
    }
}

/// The report as blocks; `svgs`: the figures by id.
pub fn blocks(r: &PaperReport, svgs: &BTreeMap<String, String>) -> Vec<Block> {
    use Block::*;
    let mut b = Vec::new();
    b.push(Heading(
        1,
        "navbox paper: Shatilov & Nagin (2012) on the full system".into(),
    ));
    b.push(Para(format!(
        "`{}` (navbox {}, commit `{}`{}); scenario `{}`{}, {} seeds per Table 2 column ({}); \
         {} s wall on {} cores.",
        r.command,
        r.navbox_version,
        r.git_commit,
        if r.quick { ", --quick" } else { "" },
        r.scenario,
        if r.scenario_overrides.is_empty() {
            String::new()
        } else {
            format!(" with `{}`", r.scenario_overrides.join("`, `"))
        },
        r.runs,
        seed_text(&r.seeds),
        num(r.wall.total_s),
        r.cpus
    )));
    b.push(Para(r.processes.summary.clone() + "."));

    // Table 2.
    b.push(Heading(2, "Table 2".into()));
    let t = &r.table2;
    let cols = [
        ("integrated", &t.integrated),
        ("GNSS only", &t.gnss_only),
        ("INS only", &t.ins_only),
        ("autonomous", &t.autonomous),
    ];
    let mut head = vec!["".to_string()];
    for (n, _) in &cols {
        head.push(format!("{n}: navbox"));
        head.push(format!("{n}: paper"));
    }
    let rows: Vec<Vec<String>> = [
        ("position, m", 0),
        ("velocity, m/s", 1),
        ("attitude, arcmin", 2),
        ("J/S, dB", 3),
    ]
    .iter()
    .map(|(name, k)| {
        let mut v = vec![name.to_string()];
        for (_, c) in &cols {
            let cell = [&c.pos_m, &c.vel_mps, &c.att_arcmin, &c.js_db][*k];
            v.push(cell.value.map_or("-".into(), |x| format!("**{}**", num(x))));
            v.push(paper_text(&cell.paper));
        }
        v
    })
    .collect();
    b.push(Table { head, rows });
    let mut stats = Vec::new();
    for (n, c) in &cols {
        for (row, cell) in [
            ("position", &c.pos_m),
            ("velocity", &c.vel_mps),
            ("attitude", &c.att_arcmin),
            ("J/S", &c.js_db),
        ] {
            let d = cell
                .over_seeds
                .map(|d| {
                    format!(
                        " (over seeds: p50 {}, p95 {}, max {}, n {})",
                        num(d.p50),
                        num(d.p95),
                        num(d.max),
                        d.n
                    )
                })
                .unwrap_or_default();
            let also = if cell.also.is_empty() {
                String::new()
            } else {
                format!(
                    "; {}",
                    cell.also
                        .iter()
                        .map(|(k, v)| format!("{k} {}", opt(*v)))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            stats.push(format!(
                "{n}, {row}: {}{d}{also}{}",
                cell.statistic,
                if cell.source.is_empty() {
                    String::new()
                } else {
                    format!("; from `{}`", cell.source)
                }
            ));
        }
    }
    b.push(Para(
        "How each cell is made (p95 over seeds stands for the paper's +-2 sigma):".into(),
    ));
    b.push(List(stats));
    b.push(Heading(
        3,
        "Attitude: the pivot-axis direction and the rotation about it".into(),
    ));
    b.push(Para(
        "Eq. (2)'s pivot-axis misalignment model fixes only the X axis of both triads, so a \
         common rotation of the sensor axes about X is indistinguishable from an attitude \
         error about body X: the direction of the pivot axis is observable, the rotation about \
         it is not. Both parts, p95 over seeds (p50):"
            .into(),
    ));
    b.push(Table {
        head: vec![
            "column".into(),
            "whole attitude, arcmin".into(),
            "pivot-axis direction, arcmin".into(),
            "about the pivot axis, arcmin".into(),
        ],
        rows: r
            .attitude_split
            .iter()
            .map(|(k, s)| {
                vec![
                    k.clone(),
                    cell_text(&s.att_arcmin),
                    cell_text(&s.att_pivot_axis_arcmin),
                    cell_text(&s.att_about_pivot_arcmin),
                ]
            })
            .collect(),
    });
    b.push(Heading(3, "The text's figures".into()));
    b.push(Table {
        head: vec![
            "".into(),
            "navbox".into(),
            "paper".into(),
            "statistic".into(),
        ],
        rows: [
            ("convergence, s", &r.convergence_s),
            (
                "gyro-bias estimation error at t = 0, rad/s",
                &r.gyro_bias_initial_radps,
            ),
            (
                "gyro-bias estimation error after convergence, rad/s",
                &r.gyro_bias_final_radps,
            ),
            ("anti-jam gain, dB", &r.gain_db),
            (
                "velocity inside the filter's 2 sigma, fraction",
                &r.consistency_vel_inside_2sigma,
            ),
        ]
        .iter()
        .map(|(n, c)| {
            vec![
                n.to_string(),
                cell_text(c),
                paper_text(&c.paper),
                c.statistic.clone(),
            ]
        })
        .collect(),
    });

    // How it ran.
    b.push(Heading(2, "How it ran".into()));
    let d = &r.processes.digest_check;
    b.push(Para(format!(
        "Digest check ({}): case `{}`, seed {}, {} s: three processes `{}` in {} s, in process \
         `{}` in {} s: **{}**.",
        if d.alone {
            "one after the other, nothing else running"
        } else {
            "side by side: the wall times are not comparable"
        },
        d.case,
        d.seed,
        num(d.duration_s),
        d.three_process_digest,
        num(d.three_process_wall_s),
        d.in_process_digest,
        num(d.in_process_wall_s),
        if d.equal { "equal" } else { "DIFFERENT" }
    )));
    b.push(Table {
        head: vec![
            "case".into(),
            "what".into(),
            "seeds".into(),
            "of them three processes".into(),
            "command (first seed)".into(),
        ],
        rows: r
            .cases
            .iter()
            .map(|c| {
                vec![
                    c.id.clone(),
                    c.title.clone(),
                    seed_text(&c.seeds),
                    c.three_processes.len().to_string(),
                    format!("`{}`", c.command),
                ]
            })
            .collect(),
    });
    let w = &r.wall;
    b.push(Table {
        head: vec!["stage".into(), "wall, s".into()],
        rows: vec![
            vec!["latency run (real time)".into(), num(w.latency_s)],
            vec![
                "digest check (two runs, alone)".into(),
                num(w.digest_check_s),
            ],
            vec![
                format!(
                    "the other runs ({} three-process, {} in process)",
                    r.processes.three_process_runs, r.processes.in_process_runs
                ),
                num(w.runs_s),
            ],
            vec![
                format!(
                    "J/S sweeps ({} runs, {} combinations)",
                    r.js_sweep.runs,
                    r.js_sweep.combinations.len()
                ),
                num(w.js_sweep_s),
            ],
            vec!["total".into(), num(w.total_s)],
        ],
    });
    let mut per_case: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for x in &r.records {
        per_case
            .entry((x.case.clone(), x.processes.clone()))
            .or_default()
            .push(x.wall_s);
    }
    b.push(Para(format!(
        "Wall time of one run, by case (the runs ran {} at a time, so these include the \
         others' load; the digest check above ran alone):",
        r.jobs
    )));
    b.push(Table {
        head: vec![
            "case".into(),
            "processes".into(),
            "runs".into(),
            "mean wall, s".into(),
            "max wall, s".into(),
        ],
        rows: per_case
            .iter()
            .map(|((c, p), v)| {
                vec![
                    c.clone(),
                    p.clone(),
                    v.len().to_string(),
                    num(v.iter().sum::<f64>() / v.len() as f64),
                    num(v.iter().copied().fold(0.0, f64::max)),
                ]
            })
            .collect(),
    });
    if let Some(l) = r.load_average_start {
        b.push(Para(format!(
            "Load average when the run started (1, 5, 15 min): {}, {}, {} on {} cores.",
            num(l[0]),
            num(l[1]),
            num(l[2]),
            r.cpus
        )));
    }

    // Figures.
    b.push(Heading(2, "Figures".into()));
    for f in &r.figures {
        if let Some(svg) = svgs.get(&f.id) {
            b.push(Figure {
                file: f.file.clone(),
                svg: svg.clone(),
                caption: format!("{} ({}).", f.title, f.made_by),
            });
        }
    }

    // The sweeps.
    b.push(Heading(2, "J/S sweeps".into()));
    b.push(Para(format!(
        "`{}` on `{}`: {} combinations, {} runs, {} seeds x {} s jammed per point.",
        r.js_sweep.command,
        r.js_sweep.base_scenario,
        r.js_sweep.combinations.len(),
        r.js_sweep.runs,
        r.js_sweep.settings.seeds,
        num(r.js_sweep.settings.jam_s)
    )));
    b.push(List(vec![
        format!("declared loss: {}", r.js_sweep.criteria.declared_loss),
        format!("true slip: {}", r.js_sweep.criteria.truth_slip),
    ]));
    b.push(Table {
        head: vec![
            "combination".into(),
            "declared loss, dB".into(),
            "(C/N0)eff, dB-Hz".into(),
            "true slip, dB".into(),
            "oracle rule, dB".into(),
            "oracle MC, dB".into(),
            "paper, dB".into(),
            "runs".into(),
            "command".into(),
        ],
        rows: r
            .js_sweep
            .combinations
            .iter()
            .map(|c| {
                vec![
                    c.id.clone(),
                    c.declared_loss
                        .js_db
                        .map_or(c.declared_loss.note.clone(), num),
                    opt(c.declared_loss.cn0_eff_dbhz),
                    c.truth_slip.js_db.map_or("-".into(), num),
                    opt(c.oracle.rule_js_db),
                    opt(c.oracle.mc_js_db),
                    c.oracle
                        .paper_js_db
                        .map_or("-".into(), |p| format!("{}..{}", num(p[0]), num(p[1]))),
                    c.runs.to_string(),
                    format!("`{}`", c.command),
                ]
            })
            .collect(),
    });
    if !r.js_sweep.notes.is_empty() {
        b.push(List(r.js_sweep.notes.clone()));
    }

    for (title, sections) in [
        ("Deviations from the paper", &r.deviations),
        ("Beyond the paper", &r.beyond),
    ] {
        b.push(Heading(2, title.into()));
        for s in sections {
            b.push(Heading(3, s.title.clone()));
            b.push(List(vec![
                format!("paper: {}", s.paper),
                format!("navbox: {}", s.navbox),
            ]));
            if !s.rows.is_empty() {
                b.push(Para("Measured (p95 over seeds, p50 in brackets):".into()));
                b.push(rows_table(&s.rows));
            }
            if !s.notes.is_empty() {
                b.push(List(s.notes.clone()));
            }
        }
    }

    b.push(Heading(2, "Bounds".into()));
    b.push(Para(
        "Loose bounds a correct system always meets and a broken one does not; `navbox paper` \
         fails (exit status 1, after writing everything) when one is missed."
            .into(),
    ));
    b.push(bounds_table(&r.bounds));
    if !r.notes.is_empty() {
        b.push(Heading(2, "Notes".into()));
        b.push(List(r.notes.clone()));
    }
    b
}

fn bounds_table(bounds: &[Bound]) -> Block {
    Block::Table {
        head: vec!["what".into(), "value".into(), "bound".into(), "".into()],
        rows: bounds
            .iter()
            .map(|x| {
                vec![
                    x.what.clone(),
                    opt(x.value),
                    format!("{} {}", x.op, num(x.bound)),
                    if x.pass {
                        "pass".into()
                    } else {
                        "**FAIL**".into()
                    },
                ]
            })
            .collect(),
    }
}

fn md_cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The blocks as Markdown (figures as image links to the SVG files beside it).
pub fn markdown(blocks: &[Block]) -> String {
    let mut t = String::new();
    for b in blocks {
        match b {
            Block::Heading(l, s) => t.push_str(&format!("{} {s}\n\n", "#".repeat(*l as usize))),
            Block::Para(s) => t.push_str(&format!("{s}\n\n")),
            Block::List(v) => {
                for x in v {
                    t.push_str(&format!("- {x}\n"));
                }
                t.push('\n');
            }
            Block::Table { head, rows } => {
                t.push_str(&format!(
                    "| {} |\n",
                    head.iter()
                        .map(|h| md_cell(h))
                        .collect::<Vec<_>>()
                        .join(" | ")
                ));
                t.push_str(&format!("|{}\n", "---|".repeat(head.len())));
                for r in rows {
                    t.push_str(&format!(
                        "| {} |\n",
                        r.iter().map(|c| md_cell(c)).collect::<Vec<_>>().join(" | ")
                    ));
                }
                t.push('\n');
            }
            Block::Figure { file, caption, .. } => {
                t.push_str(&format!("![{caption}]({file})\n\n*{caption}*\n\n"));
            }
        }
    }
    t
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Inline markup: `code` and **bold**.
fn inline(s: &str) -> String {
    let mut out = String::new();
    let mut code = false;
    let mut bold = false;
    let mut rest = s;
    while !rest.is_empty() {
        if let Some(r) = rest.strip_prefix('`') {
            out.push_str(if code { "</code>" } else { "<code>" });
            code = !code;
            rest = r;
        } else if !code && let Some(r) = rest.strip_prefix("**") {
            out.push_str(if bold { "</b>" } else { "<b>" });
            bold = !bold;
            rest = r;
        } else {
            let c = rest.chars().next().unwrap_or(' ');
            out.push_str(&esc(&c.to_string()));
            rest = &rest[c.len_utf8()..];
        }
    }
    if code {
        out.push_str("</code>");
    }
    if bold {
        out.push_str("</b>");
    }
    out
}

/// The blocks as one self-contained HTML page (the SVGs inlined; no external reference).
pub fn html(blocks: &[Block], title: &str) -> String {
    let mut t = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title>\n\
         <style>body{{font-family:sans-serif;max-width:1250px;margin:2em auto;padding:0 1em;\
         line-height:1.4}}table{{border-collapse:collapse;margin:1em 0;font-size:90%}}\
         td,th{{border:1px solid #bbb;padding:3px 6px;vertical-align:top}}th{{background:#eee}}\
         code{{background:#f4f4f4;font-size:90%}}figure{{margin:1.5em 0}}\
         figcaption{{font-style:italic}}svg{{max-width:100%;height:auto}}</style></head><body>\n",
        esc(title)
    );
    for b in blocks {
        match b {
            Block::Heading(l, s) => t.push_str(&format!("<h{l}>{}</h{l}>\n", inline(s))),
            Block::Para(s) => t.push_str(&format!("<p>{}</p>\n", inline(s))),
            Block::List(v) => {
                t.push_str("<ul>\n");
                for x in v {
                    t.push_str(&format!("<li>{}</li>\n", inline(x)));
                }
                t.push_str("</ul>\n");
            }
            Block::Table { head, rows } => {
                t.push_str("<table>\n<tr>");
                for h in head {
                    t.push_str(&format!("<th>{}</th>", inline(h)));
                }
                t.push_str("</tr>\n");
                for r in rows {
                    t.push_str("<tr>");
                    for c in r {
                        t.push_str(&format!("<td>{}</td>", inline(c)));
                    }
                    t.push_str("</tr>\n");
                }
                t.push_str("</table>\n");
            }
            Block::Figure { svg, caption, .. } => {
                let body = svg.find("<svg").map_or(svg.as_str(), |i| &svg[i..]);
                t.push_str(&format!(
                    "<figure>\n{body}\n<figcaption>{}</figcaption></figure>\n",
                    inline(caption)
                ));
            }
        }
    }
    t.push_str("</body></html>\n");
    t
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

/// The time of the first outage's start in the report's scenario, s (else the last
/// series time).
fn outage_start_s(r: &PaperReport) -> Option<f64> {
    r.scenario_resolved
        .get("gnss")
        .and_then(|g| g.pointer("/outages_s/0/0"))
        .and_then(|v| v.as_f64())
}

/// Per-second percentile over runs of `f(run, k)`.
fn over_runs(
    s: &SeriesFile,
    case: &str,
    t_max: f64,
    f: &dyn Fn(&crate::paper_model::RunSeries, usize) -> Option<f64>,
    p: f64,
) -> Vec<(f64, f64)> {
    let runs: Vec<&crate::paper_model::RunSeries> =
        s.runs.iter().filter(|r| r.case == case).collect();
    let Some(first) = runs.first() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for (k, &t) in first.t_s.iter().enumerate() {
        if t > t_max {
            break;
        }
        let mut v: Vec<f64> = runs
            .iter()
            .filter(|r| r.t_s.get(k).is_some_and(|x| (x - t).abs() < 1e-6))
            .filter_map(|r| f(r, k))
            .filter(|x| x.is_finite())
            .collect();
        if v.is_empty() {
            continue;
        }
        v.sort_by(|a, b| a.total_cmp(b));
        out.push((t, pct(&v, p)));
    }
    out
}

fn log_range(v: impl Iterator<Item = f64>, floor: f64) -> (f64, f64) {
    let (lo, hi) = v
        .filter(|x| x.is_finite() && *x > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if lo < hi {
        (
            10f64.powf(lo.max(floor).log10().floor()),
            10f64.powf(hi.log10().ceil()),
        )
    } else {
        (floor, floor * 10.0)
    }
}

/// Fig. 4: the first seed's velocity error per ECEF axis with its +-2 sigma; below, over
/// seeds, the p95 of |velocity error| beside the p50 of the filter's 2-sigma norm.
fn fig4(r: &PaperReport, s: &SeriesFile, title: &str) -> anyhow::Result<String> {
    let t_end = outage_start_s(r).unwrap_or(f64::INFINITY);
    let runs: Vec<&crate::paper_model::RunSeries> =
        s.runs.iter().filter(|x| x.case == "table2").collect();
    let Some(first) = runs.iter().min_by_key(|x| x.seed) else {
        anyhow::bail!("no Table 2 series");
    };
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (1200, 1000)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let (title_area, rest) = root.split_vertically(40);
        title_area
            .titled(title, ("sans-serif", 18))
            .map_err(plot_err)?;
        let (top, bottom) = rest.split_vertically(480);
        let n = first.t_s.iter().take_while(|t| **t <= t_end).count();
        let t1 = first.t_s.get(n.saturating_sub(1)).copied().unwrap_or(1.0);
        let ymax = first.vel_sigma_ecef_mps[..n]
            .iter()
            .skip(n / 10)
            .flat_map(|s| s.iter().map(|x| 2.0 * x))
            .chain(
                first.vel_err_ecef_mps[..n]
                    .iter()
                    .skip(n / 10)
                    .flat_map(|e| e.iter().map(|x| x.abs())),
            )
            .fold(1e-4, f64::max)
            * 1.2;
        let mut ch = ChartBuilder::on(&top)
            .caption(
                format!(
                    "seed {}: velocity error per ECEF axis and the filter's +-2 sigma (axis scale from 10 % of the span)",
                    first.seed
                ),
                ("sans-serif", 15),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(75)
            .build_cartesian_2d(0.0..t1, -ymax..ymax)
            .map_err(plot_err)?;
        ch.configure_mesh()
            .x_desc("scenario time, s")
            .y_desc("m/s")
            .draw()
            .map_err(plot_err)?;
        for (i, name) in ["x", "y", "z"].iter().enumerate() {
            let col = jssweep::PALETTE[i];
            let e: Vec<(f64, f64)> = (0..n)
                .map(|k| {
                    (
                        first.t_s[k],
                        first.vel_err_ecef_mps[k][i].clamp(-ymax, ymax),
                    )
                })
                .collect();
            ch.draw_series(LineSeries::new(e, col.stroke_width(1)))
                .map_err(plot_err)?
                .label(format!("error {name}"))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], col));
            for sign in [1.0, -1.0] {
                let env: Vec<(f64, f64)> = (0..n)
                    .map(|k| {
                        (
                            first.t_s[k],
                            (sign * 2.0 * first.vel_sigma_ecef_mps[k][i]).clamp(-ymax, ymax),
                        )
                    })
                    .collect();
                let a = ch
                    .draw_series(DashedLineSeries::new(env, 6, 4, col.stroke_width(2)))
                    .map_err(plot_err)?;
                if sign > 0.0 {
                    a.label(format!("+-2 sigma {name}")).legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 20, y)], col.stroke_width(2))
                    });
                }
            }
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err)?;
        let p95 = over_runs(
            s,
            "table2",
            t_end,
            &|x, k| x.vel_err_mps.get(k).copied(),
            0.95,
        );
        let sig = over_runs(
            s,
            "table2",
            t_end,
            &|x, k| {
                x.vel_sigma_ecef_mps
                    .get(k)
                    .map(|v| 2.0 * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
            },
            0.5,
        );
        let (lo, hi) = log_range(p95.iter().chain(&sig).map(|p| p.1), 1e-4);
        let mut ch = ChartBuilder::on(&bottom)
            .caption(
                format!(
                    "over {} seeds: p95 of |velocity error| and p50 of the filter's 2-sigma (norm of the three axes)",
                    runs.len()
                ),
                ("sans-serif", 15),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(75)
            .build_cartesian_2d(0.0..t1, (lo..hi).log_scale())
            .map_err(plot_err)?;
        ch.configure_mesh()
            .x_desc("scenario time, s")
            .y_desc("m/s")
            .y_label_formatter(&|v| num(*v))
            .draw()
            .map_err(plot_err)?;
        let c0 = jssweep::PALETTE[1];
        let c1 = jssweep::PALETTE[0];
        ch.draw_series(LineSeries::new(
            p95.iter().map(|&(t, v)| (t, v.max(lo))),
            c0.stroke_width(2),
        ))
        .map_err(plot_err)?
        .label("p95 |velocity error|")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c0.stroke_width(2)));
        ch.draw_series(DashedLineSeries::new(
            sig.iter().map(|&(t, v)| (t, v.max(lo))),
            6,
            4,
            c1.stroke_width(2),
        ))
        .map_err(plot_err)?
        .label("p50 of 2 sigma")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c1.stroke_width(2)));
        if let Some(PaperValue::Value(v)) = r.table2.integrated.vel_mps.paper {
            ch.draw_series(LineSeries::new([(0.0, v), (t1, v)], BLACK.mix(0.5)))
                .map_err(plot_err)?
                .label(format!("paper, integrated: {} m/s", num(v)))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.mix(0.5)));
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

/// Fig. 5: every seed's gyro-bias estimation error (thin), its p50 and p95 over seeds, the
/// paper's start and end values.
fn fig5(r: &PaperReport, s: &SeriesFile, title: &str) -> anyhow::Result<String> {
    let runs: Vec<&crate::paper_model::RunSeries> =
        s.runs.iter().filter(|x| x.case == "table2").collect();
    let t1 = runs
        .iter()
        .map(|x| x.gyro_bias_err_radps.len() as f64)
        .fold(1.0, f64::max);
    let p50 = over_runs(
        s,
        "table2",
        t1,
        &|x, k| x.gyro_bias_err_radps.get(k).copied(),
        0.5,
    );
    let p95 = over_runs(
        s,
        "table2",
        t1,
        &|x, k| x.gyro_bias_err_radps.get(k).copied(),
        0.95,
    );
    let (lo, hi) = log_range(
        runs.iter()
            .flat_map(|x| x.gyro_bias_err_radps.iter().copied())
            .chain([
                crate::paper_model::paper_figures::GYRO_BIAS_INITIAL_RADPS,
                crate::paper_model::paper_figures::GYRO_BIAS_FINAL_RADPS,
            ]),
        1e-10,
    );
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (1200, 600)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut ch = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..t1, (lo..hi).log_scale())
            .map_err(plot_err)?;
        ch.configure_mesh()
            .x_desc("scenario time, s")
            .y_desc("|estimate - truth|, rad/s")
            .y_label_formatter(&|v| num(*v))
            .draw()
            .map_err(plot_err)?;
        for x in &runs {
            ch.draw_series(LineSeries::new(
                x.gyro_bias_err_radps
                    .iter()
                    .enumerate()
                    .map(|(k, v)| (x.t_s.get(k).copied().unwrap_or(k as f64), v.max(lo))),
                RGBColor(190, 190, 190),
            ))
            .map_err(plot_err)?;
        }
        let (c50, c95) = (jssweep::PALETTE[0], jssweep::PALETTE[1]);
        ch.draw_series(LineSeries::new(
            p50.iter().map(|&(t, v)| (t, v.max(lo))),
            c50.stroke_width(3),
        ))
        .map_err(plot_err)?
        .label(format!("p50 over {} seeds", runs.len()))
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c50.stroke_width(3)));
        ch.draw_series(LineSeries::new(
            p95.iter().map(|&(t, v)| (t, v.max(lo))),
            c95.stroke_width(3),
        ))
        .map_err(plot_err)?
        .label("p95 (thin grey: each seed)")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c95.stroke_width(3)));
        for (c, name) in [
            (&r.gyro_bias_initial_radps, "paper, initial"),
            (&r.gyro_bias_final_radps, "paper, after convergence"),
        ] {
            if let Some(PaperValue::Value(v)) = c.paper {
                ch.draw_series(DashedLineSeries::new(
                    [(0.0, v), (t1, v)],
                    8,
                    6,
                    BLACK.stroke_width(1),
                ))
                .map_err(plot_err)?
                .label(format!("{name}: {} rad/s", num(v)))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
            }
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

/// The outage: position and velocity error from its start to the end, p50 and p95 over
/// seeds and the first seed, the paper's figures at 10 min marked.
fn fig_outage(r: &PaperReport, s: &SeriesFile, title: &str) -> anyhow::Result<String> {
    let t0 = outage_start_s(r).unwrap_or(0.0);
    let runs: Vec<&crate::paper_model::RunSeries> =
        s.runs.iter().filter(|x| x.case == "table2").collect();
    let Some(first) = runs.iter().min_by_key(|x| x.seed) else {
        anyhow::bail!("no Table 2 series");
    };
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (1200, 900)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let (title_area, rest) = root.split_vertically(40);
        title_area
            .titled(title, ("sans-serif", 18))
            .map_err(plot_err)?;
        let panels = rest.split_evenly((2, 1));
        type Get = fn(&crate::paper_model::RunSeries, usize) -> Option<f64>;
        let specs: [(&str, &str, Get, &Cell); 2] = [
            (
                "position error",
                "m",
                |x, k| x.pos_err_m.get(k).copied(),
                &r.table2.autonomous.pos_m,
            ),
            (
                "velocity error",
                "m/s",
                |x, k| x.vel_err_mps.get(k).copied(),
                &r.table2.autonomous.vel_mps,
            ),
        ];
        for (area, (name, unit, get, cell)) in panels.iter().zip(specs) {
            let t_last = first.t_s.last().copied().unwrap_or(t0 + 1.0);
            let p50: Vec<(f64, f64)> = over_runs(s, "table2", t_last, &get, 0.5)
                .into_iter()
                .filter(|p| p.0 >= t0)
                .collect();
            let p95: Vec<(f64, f64)> = over_runs(s, "table2", t_last, &get, 0.95)
                .into_iter()
                .filter(|p| p.0 >= t0)
                .collect();
            let one: Vec<(f64, f64)> = first
                .t_s
                .iter()
                .enumerate()
                .filter(|(_, t)| **t >= t0)
                .filter_map(|(k, t)| get(first, k).map(|v| (*t, v)))
                .collect();
            let paper = match cell.paper {
                Some(PaperValue::Value(v)) => Some(v),
                _ => None,
            };
            let ymax = p95
                .iter()
                .chain(&one)
                .map(|p| p.1)
                .chain(paper)
                .fold(1e-6, f64::max)
                * 1.1;
            let mut ch = ChartBuilder::on(area)
                .caption(
                    format!("{name} through the outage ({} seeds)", runs.len()),
                    ("sans-serif", 15),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(75)
                .build_cartesian_2d(t0..t_last.max(t0 + 1.0), 0.0..ymax)
                .map_err(plot_err)?;
            ch.configure_mesh()
                .x_desc("scenario time, s")
                .y_desc(unit)
                .draw()
                .map_err(plot_err)?;
            let cols = [
                jssweep::PALETTE[0],
                jssweep::PALETTE[1],
                jssweep::PALETTE[7],
            ];
            for (pts, label, col) in [
                (&p50, "p50 over seeds".to_string(), cols[0]),
                (&p95, "p95 over seeds".to_string(), cols[1]),
                (&one, format!("seed {}", first.seed), cols[2]),
            ] {
                ch.draw_series(LineSeries::new(pts.iter().copied(), col.stroke_width(2)))
                    .map_err(plot_err)?
                    .label(label)
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 20, y)], col.stroke_width(2))
                    });
            }
            if let Some(v) = paper {
                ch.draw_series(std::iter::once(Cross::new(
                    (t_last, v),
                    8,
                    BLACK.stroke_width(2),
                )))
                .map_err(plot_err)?
                .label(format!("paper, after 10 min: {} {unit}", num(v)))
                .legend(|(x, y)| Cross::new((x + 10, y), 5, BLACK));
            }
            ch.configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .position(SeriesLabelPosition::UpperLeft)
                .draw()
                .map_err(plot_err)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

/// The latency histograms, one panel per stage.
fn fig_latency(r: &PaperReport, title: &str) -> anyhow::Result<String> {
    let Some(l) = &r.latency else {
        anyhow::bail!("no latency run");
    };
    let mut buf = String::new();
    {
        let h = 60 + 300 * l.stages.len().max(1) as u32;
        let root = SVGBackend::with_string(&mut buf, (1200, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let (title_area, rest) = root.split_vertically(40);
        title_area
            .titled(title, ("sans-serif", 18))
            .map_err(plot_err)?;
        let panels = rest.split_evenly((l.stages.len().max(1), 1));
        for (k, (area, st)) in panels.iter().zip(&l.stages).enumerate() {
            let lo = st.histogram.first().map_or(1.0, |b| b[0]);
            let hi = st.histogram.last().map_or(10.0, |b| b[1]);
            let fmax = st.histogram.iter().map(|b| b[2]).fold(0.01, f64::max) * 1.1;
            let s = &st.summary_us;
            let mut ch = ChartBuilder::on(area)
                .caption(
                    format!(
                        "{} ({}): p50 {} us, p99 {} us, max {} us, {} samples",
                        st.stage,
                        st.what,
                        num(s.p50),
                        num(s.p99),
                        num(s.max),
                        s.count
                    ),
                    ("sans-serif", 14),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(70)
                .build_cartesian_2d((lo..hi).log_scale(), 0.0..fmax)
                .map_err(plot_err)?;
            ch.configure_mesh()
                .x_desc("us (log)")
                .y_desc("fraction of the samples")
                .x_label_formatter(&|v| num(*v))
                .draw()
                .map_err(plot_err)?;
            let col = jssweep::PALETTE[k % jssweep::PALETTE.len()];
            ch.draw_series(
                st.histogram
                    .iter()
                    .map(|b| Rectangle::new([(b[0], 0.0), (b[1], b[2])], col.mix(0.7).filled())),
            )
            .map_err(plot_err)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

/// The J/S curves of the paper's main roles: unaided and EKF-aided per oscillator.
fn fig_js(r: &PaperReport, title: &str) -> anyhow::Result<String> {
    let ids: Vec<&String> = r
        .js_roles
        .iter()
        .filter(|(role, _)| {
            let base = role.split(':').next().unwrap_or("");
            base == "unaided" || base == "aided"
        })
        .map(|(_, id)| id)
        .collect();
    jssweep::plot_svg(
        &r.js_sweep,
        &|c| ids.contains(&&c.id) && (c.combo.aiding != SweepAiding::Truth),
        title,
    )
}

/// Draw every figure of the report: id -> SVG.
pub fn figures(r: &PaperReport, s: &SeriesFile) -> anyhow::Result<BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    for f in &r.figures {
        let title = format!("{} ({})", f.title, f.made_by);
        let svg = match f.id.as_str() {
            "fig4" => fig4(r, s, &title),
            "fig5" => fig5(r, s, &title),
            "outage" => fig_outage(r, s, &title),
            "js" => fig_js(r, &title),
            "latency" => fig_latency(r, &title),
            other => Err(anyhow::anyhow!("unknown figure {other}")),
        }
        .with_context(|| format!("figure {}", f.file))?;
        out.insert(f.id.clone(), svg);
    }
    Ok(out)
}

/// Write `paper.json`, `series.json`, the figures, `report.md` and `report.html` into
/// `dir` (each atomically).
pub fn write_all(r: &PaperReport, s: &SeriesFile, dir: &Path) -> anyhow::Result<()> {
    write_atomic(
        &dir.join("paper.json"),
        serde_json::to_string_pretty(r)?.as_bytes(),
    )?;
    write_atomic(
        &dir.join("series.json"),
        serde_json::to_string(s)?.as_bytes(),
    )?;
    render(r, s, dir)
}

/// Draw the figures and write the two reports from a report and its series.
pub fn render(r: &PaperReport, s: &SeriesFile, dir: &Path) -> anyhow::Result<()> {
    let svgs = figures(r, s)?;
    for f in &r.figures {
        if let Some(svg) = svgs.get(&f.id) {
            write_atomic(&dir.join(&f.file), svg.as_bytes())?;
        }
    }
    let b = blocks(r, &svgs);
    write_atomic(&dir.join("report.md"), markdown(&b).as_bytes())?;
    write_atomic(
        &dir.join("report.html"),
        html(
            &b,
            "navbox paper: Shatilov & Nagin (2012) on the full system",
        )
        .as_bytes(),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `a/*/b` matches `a/x/b`.
    fn matches(path: &[String], pattern: &str) -> bool {
        let p: Vec<&str> = pattern.split('/').collect();
        p.len() == path.len() && p.iter().zip(path).all(|(a, b)| *a == "*" || a == b)
    }

    fn leaves(v: &serde_json::Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    path.push(k.clone());
                    leaves(x, path, out);
                    path.pop();
                }
            }
            serde_json::Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    path.push(i.to_string());
                    leaves(x, path, out);
                    path.pop();
                }
            }
            serde_json::Value::Number(_) => out.push(path.clone()),
            _ => {}
        }
    }

    /// Every number the report shows is read from `paper.json`: each of these leaves, set
    /// to a value found nowhere in the report, appears in the report rendered again from
    /// the changed JSON (and the old report did not have it).
    #[test]
    fn every_reported_number_is_read_from_the_json() {
        let (r, _) = crate::paper::synthetic();
        let json = serde_json::to_value(&r).unwrap();
        let svgs = BTreeMap::new();
        let base = markdown(&blocks(&r, &svgs));
        let patterns = [
            "table2/*/*/value",
            "table2/*/*/paper",
            "table2/*/*/paper/*",
            "table2/*/*/over_seeds/p50",
            "table2/*/*/over_seeds/max",
            "table2/*/*/also/*",
            "attitude_split/*/*/value",
            "attitude_split/*/*/over_seeds/p50",
            "convergence_s/value",
            "convergence_s/paper/*",
            "gyro_bias_initial_radps/value",
            "gyro_bias_initial_radps/paper",
            "gyro_bias_final_radps/value",
            "gyro_bias_final_radps/paper",
            "gain_db/value",
            "gain_db/paper",
            "consistency_vel_inside_2sigma/value",
            "processes/digest_check/three_process_wall_s",
            "processes/digest_check/in_process_wall_s",
            "wall/*",
            "deviations/*/rows/*/metrics/*/value",
            "beyond/*/rows/*/metrics/*/value",
            "bounds/*/value",
            "bounds/*/bound",
            "js_sweep/combinations/*/declared_loss/js_db",
            "js_sweep/combinations/*/truth_slip/js_db",
            "js_sweep/combinations/*/oracle/rule_js_db",
            "js_sweep/combinations/*/oracle/mc_js_db",
        ];
        let mut all = Vec::new();
        leaves(&json, &mut Vec::new(), &mut all);
        let chosen: Vec<&Vec<String>> = all
            .iter()
            .filter(|p| patterns.iter().any(|pat| matches(p, pat)))
            .collect();
        assert!(chosen.len() > 150, "{} leaves", chosen.len());
        let sentinel = 0.000_987_654;
        let shown = num(sentinel);
        assert!(!base.contains(&shown));
        for p in chosen {
            let mut j = json.clone();
            let ptr = format!("/{}", p.join("/"));
            *j.pointer_mut(&ptr).unwrap() = serde_json::json!(sentinel);
            let back: PaperReport = serde_json::from_value(j).unwrap();
            let md = markdown(&blocks(&back, &svgs));
            assert!(md.contains(&shown), "{ptr} is not shown in the report");
        }
    }

    /// The figures draw from the report and its series, and the HTML inlines every one
    /// (nothing it needs is outside the file).
    #[test]
    fn the_figures_render_and_the_html_is_self_contained() {
        let (r, s) = crate::paper::synthetic();
        let svgs = figures(&r, &s).unwrap();
        assert_eq!(svgs.len(), r.figures.len());
        for (id, svg) in &svgs {
            assert!(svg.starts_with("<svg"), "{id}");
        }
        let h = html(&blocks(&r, &svgs), "t");
        assert_eq!(h.matches("<figure>").count(), r.figures.len());
        assert!(
            !h.contains("src=") && !h.contains("href="),
            "external references"
        );
        for f in &r.figures {
            assert!(
                h.contains(&inline(&f.made_by)),
                "{} names what made it",
                f.id
            );
        }
    }

    #[test]
    fn numbers_print_with_three_significant_digits() {
        assert_eq!(num(0.0032), "0.0032");
        assert_eq!(num(19.14), "19.1");
        assert_eq!(num(873.2), "873");
        assert_eq!(num(2843.0), "2843");
        assert_eq!(num(61.64), "61.6");
        assert_eq!(num(6.2e-8), "6.20e-8");
        assert_eq!(num(0.0), "0");
        assert_eq!(num(-1.25), "-1.25");
    }

    #[test]
    fn html_escapes_text_and_keeps_inline_code() {
        let b = vec![
            Block::Para("a < b & `x <y>` **bold**".into()),
            Block::Figure {
                file: "f.svg".into(),
                svg: "<?xml version=\"1.0\"?><svg width=\"1\"></svg>".into(),
                caption: "c".into(),
            },
        ];
        let h = html(&b, "t");
        assert!(
            h.contains("a &lt; b &amp; <code>x &lt;y&gt;</code> <b>bold</b>"),
            "{h}"
        );
        assert!(h.contains("<figure>\n<svg width=\"1\"></svg>"), "{h}");
        assert!(!h.contains("<?xml"));
    }
}
