//! The data of `navbox paper`: the paper's own figures, the records of each run, the
//! report's tables, figures and bounds (`paper.json`, `series.json`). Its own module so that
//! the runs (`paper`) and the renderers (`paper_report`) both read it without importing each
//! other.

use crate::evaluate::{ErrStats, ErrorBlock};
use crate::jssweep::GridReport;
use navbox_common::report::LatencySummary;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The paper's figures (Table 2 and the text), each beside ours in `paper.json`.
pub mod paper_figures {
    /// Table 2, `[position m, velocity m/s, attitude arcmin]` (+-2 sigma; `None`: "-").
    pub const INTEGRATED: [Option<f64>; 3] = [Some(0.15), Some(0.004), Some(0.4)];
    pub const GNSS_ONLY: [Option<f64>; 3] = [Some(0.7), Some(0.8), None];
    pub const INS_ONLY: [Option<f64>; 3] = [Some(800.0), Some(5.0), Some(4.0)];
    pub const AUTONOMOUS: [Option<f64>; 3] = [Some(25.0), Some(0.15), Some(0.5)];
    /// Table 2, J/S, dB: integrated 67..70, receiver alone 50..52.
    pub const JS_INTEGRATED_DB: [f64; 2] = [67.0, 70.0];
    pub const JS_GNSS_ONLY_DB: [f64; 2] = [50.0, 52.0];
    /// The text: +17 dB over the receiver alone.
    pub const GAIN_DB: f64 = 17.0;
    /// Convergence 250..300 s.
    pub const CONVERGENCE_S: [f64; 2] = [250.0, 300.0];
    /// Fig. 5: the gyro-bias estimation error falls from 0.4e-6 to +-0.05e-6 rad/s.
    pub const GYRO_BIAS_INITIAL_RADPS: f64 = 0.4e-6;
    pub const GYRO_BIAS_FINAL_RADPS: f64 = 0.05e-6;
}

/// The paper's figure beside one of ours: a value or a range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PaperValue {
    Value(f64),
    Range([f64; 2]),
}

/// A distribution over runs (nearest-rank percentiles).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dist {
    pub n: usize,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
    pub mean: f64,
}

/// Nearest-rank percentile of sorted values.
pub fn pct(sorted: &[f64], p: f64) -> f64 {
    let idx = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[idx]
}

impl Dist {
    pub fn of(values: &[f64]) -> Option<Dist> {
        if values.is_empty() {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(|a, b| a.total_cmp(b));
        Some(Dist {
            n: v.len(),
            p50: pct(&v, 0.5),
            p95: pct(&v, 0.95),
            max: v[v.len() - 1],
            mean: v.iter().sum::<f64>() / v.len() as f64,
        })
    }
}

/// One figure of ours: its value, the paper's, and how it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cell {
    /// `null` where the figure has no meaning or was not measured (`statistic` says why).
    pub value: Option<f64>,
    pub paper: Option<PaperValue>,
    pub statistic: String,
    /// The distribution over runs the value is its p95 of (absent for sweep thresholds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub over_seeds: Option<Dist>,
    /// Where it comes from: `records[case = ...]` or `js_sweep.combinations[id = ...]`.
    pub source: String,
    /// Related figures (a threshold's other criterion, its (C/N0)_eff, the oracle's rule).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub also: BTreeMap<String, Option<f64>>,
}

impl Cell {
    pub(crate) fn none(statistic: &str) -> Cell {
        Cell {
            value: None,
            paper: None,
            statistic: statistic.into(),
            over_seeds: None,
            source: String::new(),
            also: BTreeMap::new(),
        }
    }
}

/// One Table 2 column.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Column {
    pub pos_m: Cell,
    pub vel_mps: Cell,
    pub att_arcmin: Cell,
    pub js_db: Cell,
}

/// Table 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table2 {
    pub integrated: Column,
    pub gnss_only: Column,
    pub ins_only: Column,
    pub autonomous: Column,
}

/// The attitude error split as eq. (2) makes it (see docs/figures.md, the Table 2 sections): the
/// direction of the pivot axis (observable) and the rotation about it (not).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeSplit {
    pub att_arcmin: Cell,
    pub att_pivot_axis_arcmin: Cell,
    pub att_about_pivot_arcmin: Cell,
}

/// The receiver's PVT errors against the antenna truth over `[from_s, to_s]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PvtErrors {
    pub from_s: f64,
    pub to_s: f64,
    pub fixes: u64,
    /// Valid 3-D fixes over PVT epochs in the span.
    pub fix_rate: f64,
    pub pos_m: ErrStats,
    pub vel_mps: ErrStats,
}

/// The gyro-bias estimation error, |estimate - truth| with the truth at the same instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroBiasError {
    /// At t = 0 (the estimate is 0), rad/s.
    pub initial_radps: f64,
    /// At the end of the integrated phase, rad/s.
    pub final_radps: f64,
    pub final_t_s: f64,
}

/// The tracking receiver's channels over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingCounts {
    pub losses_of_lock: u64,
    /// Status samples tracking, and tracking aided, before the first outage.
    pub locked_fraction: f64,
    pub aided_fraction: f64,
}

/// The nav computer's counters of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavCounts {
    pub vel_updates: u64,
    pub vel_rejected_chi2: u64,
    pub recoveries: u64,
    pub vel_nis_mean: Option<f64>,
}

/// One run's record: everything the Table and the rows are computed from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecord {
    /// The case id ([`CaseDef::id`]).
    pub case: String,
    pub seed: u64,
    /// `three-processes` or `in-process`.
    pub processes: String,
    /// SHA-256 of the nav-solution stream (as `summary.json`'s).
    pub digest: String,
    pub wall_s: f64,
    pub duration_s: f64,
    /// EKF runs: from convergence to the outage (`final`: at the outage's start).
    pub integrated: Option<ErrorBlock>,
    /// EKF runs with an outage: during it (`final`: at its end).
    pub outage: Option<ErrorBlock>,
    /// Free-inertial runs: the whole run (`final`: at its end).
    pub free_inertial: Option<ErrorBlock>,
    /// The receiver's own PVT errors (from `GNSS_SETTLE_S` to the outage or the end).
    pub gnss_pvt: Option<PvtErrors>,
    pub convergence_s: Option<f64>,
    pub gyro_bias_error: Option<GyroBiasError>,
    /// Fraction of 1-Hz epochs from 30 s to the outage with every ECEF velocity error
    /// inside the filter's own +-2 sigma.
    pub vel_inside_2sigma_fraction: Option<f64>,
    pub tracking: TrackingCounts,
    pub nav: NavCounts,
}

/// A run's 1-Hz time series (`series.json`), for the figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSeries {
    pub case: String,
    pub seed: u64,
    pub t_s: Vec<f64>,
    pub vel_err_ecef_mps: Vec<[f64; 3]>,
    /// The filter's own 1-sigma per ECEF axis.
    pub vel_sigma_ecef_mps: Vec<[f64; 3]>,
    pub vel_err_mps: Vec<f64>,
    pub pos_err_m: Vec<f64>,
    pub att_err_arcmin: Vec<f64>,
    /// Gyro-bias estimation error, rad/s, at `t_s[k]` for k < its length (the integrated
    /// phase: during an outage the estimate is held).
    pub gyro_bias_err_radps: Vec<f64>,
}

/// `series.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeriesFile {
    pub scenario: String,
    pub runs: Vec<RunSeries>,
}

/// What kind of runs a case is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CaseKind {
    /// Integrated, then the outage: Table 2's `integrated` and `autonomous`.
    Table2,
    GnssOnly,
    InsOnly,
    /// A variant of the Table 2 runs (beyond the paper, or a deviation's measurement).
    Variant,
}

/// A set of runs of one variant of [`SCENARIO`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseDef {
    pub id: String,
    pub title: String,
    pub kind: CaseKind,
    /// The paper's own keys of this case (the request's `--set` comes after them).
    pub overrides: Vec<String>,
    pub seeds: Vec<u64>,
    /// Of them, the seeds run as three processes.
    pub three_processes: Vec<u64>,
    /// `navbox run` of its first seed.
    pub command: String,
}

/// The first seed run both ways.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DigestCheck {
    /// The two runs ran one after the other with nothing else running (`false`: side by
    /// side, `--quick`: their wall times are then not comparable).
    pub alone: bool,
    pub case: String,
    pub seed: u64,
    pub duration_s: f64,
    pub three_process_digest: String,
    pub in_process_digest: String,
    pub equal: bool,
    /// Wall time of each, run alone, s.
    pub three_process_wall_s: f64,
    pub in_process_wall_s: f64,
}

/// How the runs were made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessesDone {
    pub plan: ProcessPlan,
    /// In words: which runs were three processes.
    pub summary: String,
    pub three_process_runs: usize,
    pub in_process_runs: usize,
    pub digest_check: DigestCheck,
}

/// One beyond-the-paper or deviation row: figures of a case (or of sweep combinations).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Row {
    pub id: String,
    pub title: String,
    /// The case or sweep combination(s) it comes from.
    pub source: String,
    /// `integrated_vel_mps`, `integrated_pos_m`, `outage_pos_m`, `outage_vel_mps`,
    /// `losses_of_lock`, `js_db`, `truth_slip_js_db`, ...
    pub metrics: BTreeMap<String, Cell>,
    pub command: String,
}

/// A group of rows with what they show.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Section {
    pub id: String,
    pub title: String,
    /// The paper's position, in words (no figure of ours).
    pub paper: String,
    /// Our choice, in words (values read from the scenario that ran).
    pub navbox: String,
    pub rows: Vec<Row>,
    pub notes: Vec<String>,
}

/// A stage of the aiding path's latency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatencyStage {
    pub stage: String,
    pub what: String,
    pub summary_us: LatencySummary,
    /// `[lo_us, hi_us, fraction]` bins (from the run's HDR percentile curve).
    pub histogram: Vec<[f64; 3]>,
}

/// The latency run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatencyFigure {
    pub scenario: String,
    pub duration_s: f64,
    pub receive: String,
    pub dir: String,
    pub stages: Vec<LatencyStage>,
    pub command: String,
}

/// A figure and what made it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FigureMeta {
    pub id: String,
    pub file: String,
    pub title: String,
    /// The scenario and seeds that made it (in words).
    pub made_by: String,
}

/// A bound `navbox paper` asserts (loose: a correct system always meets it, a broken one
/// does not).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bound {
    pub what: String,
    pub value: Option<f64>,
    /// `<` or `>`.
    pub op: String,
    pub bound: f64,
    pub pass: bool,
}

/// Wall times, s.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallTimes {
    pub total_s: f64,
    pub latency_s: f64,
    pub digest_check_s: f64,
    pub runs_s: f64,
    pub js_sweep_s: f64,
}

/// `paper.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperReport {
    pub navbox_version: String,
    pub git_commit: String,
    pub command: String,
    pub quick: bool,
    pub scenario: String,
    pub scenario_overrides: Vec<String>,
    /// The scenario's sections that define the experiment, as they ran (seed 1).
    pub scenario_resolved: BTreeMap<String, serde_json::Value>,
    /// Seeds of each Table 2 column, and their number.
    pub seeds: Vec<u64>,
    pub runs: usize,
    pub table2: Table2,
    /// `integrated`, `ins_only`, `autonomous`.
    pub attitude_split: BTreeMap<String, AttitudeSplit>,
    pub convergence_s: Cell,
    pub gyro_bias_initial_radps: Cell,
    pub gyro_bias_final_radps: Cell,
    /// Aided over unaided threshold, dB (the paper's +17 dB).
    pub gain_db: Cell,
    pub consistency_vel_inside_2sigma: Cell,
    pub cases: Vec<CaseDef>,
    pub processes: ProcessesDone,
    /// Sweep roles (`unaided`, `aided`, `aided:tcxo`, ...) -> combination ids.
    pub js_roles: BTreeMap<String, String>,
    pub js_sweep: GridReport,
    pub deviations: Vec<Section>,
    pub beyond: Vec<Section>,
    pub latency: Option<LatencyFigure>,
    pub figures: Vec<FigureMeta>,
    pub bounds: Vec<Bound>,
    pub records: Vec<RunRecord>,
    pub wall: WallTimes,
    pub cpus: usize,
    /// Runs at a time.
    pub jobs: usize,
    /// The machine's load average when the run started (other work on it slows every
    /// figure of `wall`).
    pub load_average_start: Option<[f64; 3]>,
    pub notes: Vec<String>,
}

impl PaperReport {
    pub fn bounds_pass(&self) -> bool {
        self.bounds.iter().all(|b| b.pass)
    }
}

/// Which Table 2 runs are three processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ProcessPlan {
    /// Every seed of every Table 2 column.
    All,
    /// The first seed of each column; the others in process.
    First,
}
