//! `navbox js-sweep`: the receiver's jamming tolerance, measured on the closed loop.
//!
//! Each point of the curve is a set of in-process runs (the same runner and services as the
//! deployed system, [`crate::inproc::run_in_process`]) of the paper's 50 g trajectory
//! (`paper-hd`, tactical IMU, the EKF) with the tracking receiver, every channel on one signal (L3OC unless told), an isotropic
//! antenna (every satellite at the nominal 45 dB-Hz, so the J/S axis means what the oracle's
//! does), and a broadband jammer (Q = 2) that steps, over one second, from nothing to the
//! point's J/S at `t_on` and stays there. `t_on` comes after the loops have settled in the
//! mode under test: aided by the EKF only once the aiding is valid
//! (`nav.integration.aiding_settle_s` = 30 s, plus the engage time), aided by the truth or
//! unaided after 10 s.
//!
//! ## Criterion (stated, as the issue asks)
//! The first loss of lock of each channel that was tracking at `t_on`, after the jammer's
//! ramp: its rate per channel-minute is estimated over all seeds as (first losses) /
//! (channel-minutes exposed until the first loss or the end), the exponential-hazard
//! maximum-likelihood estimate with censoring. The threshold is the J/S at which that rate
//! crosses 1 per minute (the oracle's correlator Monte Carlo used "first-slip rate 1/min"),
//! interpolated in log rate between the points that bracket it. The lock fraction (status
//! samples with valid observables) is reported beside it.

use crate::inproc::run_in_process;
use crate::scenario::{Scenario, load};
use gnss_receiver::sim::jamming::cn0_eff_hz;
use gnss_receiver::sim::signals::Signal;
use navbox_protocol::{
    ChannelStatus, TrackingEvent, channel_flags, loss_reason, tracking_event_kind,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// What aids the loops.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SweepAiding {
    /// Unaided: the nav computer's aiding never becomes valid; the swept bandwidth is the
    /// unaided PLL's.
    None,
    /// The EKF's aiding (the real closed loop); the swept bandwidth is the aided PLL's.
    Ins,
    /// Truth aiding with the same timing (the loops' limit); aided bandwidth.
    Truth,
}

/// One sweep's settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepConfig {
    pub aiding: SweepAiding,
    /// PLL noise bandwidth in the mode under test, Hz.
    pub pll_bw_hz: f64,
    pub signal: Signal,
    /// Seeds per J/S point (first seed `seed0`).
    pub seeds: u64,
    pub seed0: u64,
    /// The J/S points, dB.
    pub js_db: Vec<f64>,
    /// How long each point is jammed, s.
    pub jam_s: f64,
    /// Declared aiding-link latency (`nav.aiding_delay_s`), ms: the injected aiding delay.
    pub aiding_delay_ms: f64,
    /// The receiver extrapolates the aiding to each interval (`false`: naive).
    pub extrapolation: bool,
    /// Worker threads.
    pub threads: usize,
    /// Further scenario overrides (`KEY=VALUE`, applied last: e.g. the clock loop's
    /// bandwidth).
    pub extra: Vec<String>,
}

/// The jammer's spectral separation (broadband noise).
const JAMMER_Q: f64 = 2.0;
/// The nominal C/N0 of every satellite (isotropic antenna), dB-Hz.
const CN0_DBHZ: f64 = 45.0;
/// The jammer's ramp from nothing to the point's J/S, s.
const RAMP_S: f64 = 1.0;
/// The threshold's loss rate, per channel-minute.
const CRITERION_PER_MIN: f64 = 1.0;

impl SweepConfig {
    /// When the jammer starts, s.
    pub fn t_on_s(&self) -> f64 {
        match self.aiding {
            SweepAiding::Ins => 40.0,
            SweepAiding::None | SweepAiding::Truth => 10.0,
        }
    }

    /// The scenario of one point and seed.
    pub fn scenario(&self, js_db: f64, seed: u64) -> Result<Scenario, String> {
        let t_on = self.t_on_s();
        let sig = serde_json::to_value(self.signal)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default();
        let delay_s = (self.aiding_delay_ms * 1e-3).max(1e-6);
        let mut set = vec![
            format!("duration_s={}", t_on + self.jam_s),
            format!("seed={seed}"),
            "nav.filter=\"ekf\"".to_string(),
            "gnss.mode=\"tracking\"".to_string(),
            format!("gnss.signals.signal_gps=\"{sig}\""),
            format!("gnss.signals.signal_glonass=\"{sig}\""),
            "gnss.signals.antenna_gain_db=[[0.0, 0.0], [90.0, 0.0]]".to_string(),
            format!(
                "gnss.jammers=[{{js_profile_db = [[0.0, -200.0], [{t_on}, -200.0], [{}, {js_db}]], q = {JAMMER_Q}}}]",
                t_on + RAMP_S
            ),
            format!("nav.aiding_delay_s={delay_s}"),
            // The aiding must not go stale because of the injected delay itself.
            format!(
                "gnss.tracking.aiding_max_age_s={}",
                (delay_s + 0.05).min(1.0)
            ),
            format!("gnss.tracking.aiding_extrapolation={}", self.extrapolation),
        ];
        set.extend(self.extra.iter().cloned());
        match self.aiding {
            SweepAiding::None => {
                set.push("nav.integration.aiding_settle_s=3600".into());
                set.push(format!(
                    "gnss.tracking.pll.unaided_bw_hz={}",
                    self.pll_bw_hz
                ));
            }
            SweepAiding::Ins => {
                set.push(format!("gnss.tracking.pll.aided_bw_hz={}", self.pll_bw_hz));
            }
            SweepAiding::Truth => {
                set.push("gnss.tracking.aiding_source=\"truth\"".into());
                set.push(format!("gnss.tracking.pll.aided_bw_hz={}", self.pll_bw_hz));
            }
        }
        load("paper-hd", &set).map_err(|e| e.to_string())
    }

    /// Effective C/N0 of the swept signal at J/S `js_db`, dB-Hz.
    pub fn cn0_eff_dbhz(&self, js_db: f64) -> f64 {
        let rc = self.signal.params().chip_rate_cps;
        let c = cn0_eff_hz(
            10f64.powf(CN0_DBHZ / 10.0),
            10f64.powf(js_db / 10.0) / JAMMER_Q,
            rc,
        );
        10.0 * c.log10()
    }
}

/// What one run measured in its jammed window.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct WindowStats {
    /// Channels tracking at the jammer's onset.
    pub channels: u64,
    /// Of them, those that lost lock after the ramp.
    pub first_losses: u64,
    /// Channel-minutes exposed (to the first loss, or the end).
    pub exposure_min: f64,
    /// Status samples of those channels in the window, and of them tracking / aided.
    pub samples: u64,
    pub tracking_samples: u64,
    pub aided_samples: u64,
    /// Every loss of lock in the window (a channel can lose, reacquire and lose again).
    pub losses: u64,
    /// The first losses by reason: the C/N0 estimate below the mode's floor, the
    /// phase-lock indicator, anything else (code lock, pull-in, overlay).
    pub first_loss_low_cn0: u64,
    pub first_loss_phase_lock: u64,
    pub first_loss_other: u64,
}

impl WindowStats {
    fn add(&mut self, o: &WindowStats) {
        self.channels += o.channels;
        self.first_losses += o.first_losses;
        self.exposure_min += o.exposure_min;
        self.samples += o.samples;
        self.tracking_samples += o.tracking_samples;
        self.aided_samples += o.aided_samples;
        self.losses += o.losses;
        self.first_loss_low_cn0 += o.first_loss_low_cn0;
        self.first_loss_phase_lock += o.first_loss_phase_lock;
        self.first_loss_other += o.first_loss_other;
    }
}

/// The window statistics of one run's status and event streams; jammer on at `t_on_s`
/// (ramp `RAMP_S`), run end `t_end_s`.
pub fn window_stats(
    status: &[ChannelStatus],
    events: &[TrackingEvent],
    t_on_s: f64,
    t_end_s: f64,
) -> WindowStats {
    let ns = |s: f64| (s * 1e9).round() as u64;
    let (on, from, end) = (ns(t_on_s), ns(t_on_s + RAMP_S), ns(t_end_s));
    // The channels tracking at the onset: the last status at or before it.
    let mut at_onset: BTreeMap<(u8, u8), bool> = BTreeMap::new();
    for s in status.iter().filter(|s| s.header.t_valid_ns <= on) {
        at_onset.insert(
            (s.system, s.prn),
            s.flags & channel_flags::OBSERVABLES_VALID != 0,
        );
    }
    let tracked: Vec<(u8, u8)> = at_onset
        .iter()
        .filter(|(_, ok)| **ok)
        .map(|(k, _)| *k)
        .collect();
    let mut w = WindowStats {
        channels: tracked.len() as u64,
        ..Default::default()
    };
    for sat in &tracked {
        let losses: Vec<&TrackingEvent> = events
            .iter()
            .filter(|e| {
                (e.system, e.prn) == *sat
                    && e.kind == tracking_event_kind::LOSS_OF_LOCK
                    && e.header.t_valid_ns > from
                    && e.header.t_valid_ns <= end
            })
            .collect();
        w.losses += losses.len() as u64;
        let until = match losses.first() {
            Some(e) => {
                w.first_losses += 1;
                match e.reason {
                    loss_reason::LOW_CN0 => w.first_loss_low_cn0 += 1,
                    loss_reason::PHASE_LOCK => w.first_loss_phase_lock += 1,
                    _ => w.first_loss_other += 1,
                }
                e.header.t_valid_ns
            }
            None => end,
        };
        w.exposure_min += (until.saturating_sub(from)) as f64 * 1e-9 / 60.0;
        for s in status.iter().filter(|s| {
            (s.system, s.prn) == *sat && s.header.t_valid_ns > from && s.header.t_valid_ns <= end
        }) {
            w.samples += 1;
            w.tracking_samples += u64::from(s.flags & channel_flags::OBSERVABLES_VALID != 0);
            w.aided_samples += u64::from(s.flags & channel_flags::AIDED != 0);
        }
    }
    w
}

/// One point of the curve.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CurvePoint {
    pub js_db: f64,
    /// (C/N0)_eff of the swept signal at 45 dB-Hz nominal, dB-Hz.
    pub cn0_eff_dbhz: f64,
    /// First losses of lock per channel-minute (the criterion's statistic).
    pub first_loss_rate_per_min: f64,
    /// Fraction of status samples tracking, and tracking aided.
    pub lock_fraction: f64,
    pub aided_fraction: f64,
    /// Totals over seeds.
    pub window: WindowStats,
    pub runs: u64,
}

/// `js-sweep.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepReport {
    pub config: SweepConfig,
    pub criterion: String,
    /// The J/S at which the criterion is crossed, dB; None if not inside the swept range
    /// (`threshold_note` says which side).
    pub threshold_db: Option<f64>,
    pub threshold_note: String,
    /// (C/N0)_eff at the threshold, dB-Hz.
    pub threshold_cn0_eff_dbhz: Option<f64>,
    pub curve: Vec<CurvePoint>,
    /// The oracle's figures for this setting (rule of thumb and correlator Monte Carlo).
    pub oracle: String,
    pub wall_s: f64,
}

/// Run the sweep; `progress` is called after each run with (done, total).
pub fn run_sweep(
    cfg: &SweepConfig,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> anyhow::Result<SweepReport> {
    let t0 = std::time::Instant::now();
    let jobs: Vec<(usize, u64)> = (0..cfg.js_db.len())
        .flat_map(|i| (0..cfg.seeds).map(move |k| (i, k)))
        .collect();
    // Fail fast on a bad setting, before any thread starts.
    cfg.scenario(cfg.js_db[0], cfg.seed0)
        .map_err(|e| anyhow::anyhow!("js-sweep: {e}"))?;
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<anyhow::Result<(usize, WindowStats)>>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..cfg.threads.max(1) {
            s.spawn(|| {
                loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(i, k)) = jobs.get(j) else {
                        break;
                    };
                    let r = (|| {
                        let sc = cfg
                            .scenario(cfg.js_db[i], cfg.seed0 + k)
                            .map_err(|e| anyhow::anyhow!("js-sweep: {e}"))?;
                        let run = run_in_process(&sc)?;
                        let w = window_stats(
                            &run.tracking_status,
                            &run.tracking_events,
                            cfg.t_on_s(),
                            sc.duration_s,
                        );
                        Ok((i, w))
                    })();
                    results.lock().unwrap_or_else(|p| p.into_inner()).push(r);
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, jobs.len());
                }
            });
        }
    });
    let mut per_point = vec![(WindowStats::default(), 0u64); cfg.js_db.len()];
    for r in results.into_inner().unwrap_or_else(|p| p.into_inner()) {
        let (i, w) = r?;
        per_point[i].0.add(&w);
        per_point[i].1 += 1;
    }
    let mut curve: Vec<CurvePoint> = cfg
        .js_db
        .iter()
        .zip(per_point)
        .map(|(&js, (w, runs))| CurvePoint {
            js_db: js,
            cn0_eff_dbhz: cfg.cn0_eff_dbhz(js),
            first_loss_rate_per_min: if w.exposure_min > 0.0 {
                w.first_losses as f64 / w.exposure_min
            } else {
                f64::INFINITY
            },
            lock_fraction: w.tracking_samples as f64 / w.samples.max(1) as f64,
            aided_fraction: w.aided_samples as f64 / w.samples.max(1) as f64,
            window: w,
            runs,
        })
        .collect();
    curve.sort_by(|a, b| a.js_db.total_cmp(&b.js_db));
    let (threshold_db, threshold_note) = threshold(&curve);
    Ok(SweepReport {
        threshold_cn0_eff_dbhz: threshold_db.map(|t| cfg.cn0_eff_dbhz(t)),
        config: cfg.clone(),
        criterion: format!(
            "first loss of lock per channel-minute crosses {CRITERION_PER_MIN} (exponential-hazard \
             MLE over seeds: first losses / exposed channel-minutes; channels tracking at the \
             jammer's onset, counted from the end of its {RAMP_S} s ramp)"
        ),
        threshold_db,
        threshold_note,
        curve,
        oracle: oracle_note(cfg),
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// The J/S where the rate crosses the criterion: the first point at or above it and the
/// point before, interpolated in log rate (a zero rate below is taken as 1/100 of the
/// criterion: the interpolation then leans on the upper point).
fn threshold(curve: &[CurvePoint]) -> (Option<f64>, String) {
    let above = curve
        .iter()
        .position(|p| p.first_loss_rate_per_min >= CRITERION_PER_MIN);
    match above {
        None => (
            None,
            "not reached: the loops hold at every J/S swept (raise the range)".into(),
        ),
        Some(0) => (
            None,
            "already crossed at the lowest J/S swept (lower the range)".into(),
        ),
        Some(i) => {
            let (a, b) = (&curve[i - 1], &curve[i]);
            let floor = CRITERION_PER_MIN / 100.0;
            let la = a.first_loss_rate_per_min.max(floor).ln();
            let lb = b.first_loss_rate_per_min.max(floor).min(1e6).ln();
            let lc = CRITERION_PER_MIN.ln();
            let f = if lb > la {
                ((lc - la) / (lb - la)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            (
                Some(a.js_db + f * (b.js_db - a.js_db)),
                format!("between {} and {} dB", a.js_db, b.js_db),
            )
        }
    }
}

fn oracle_note(cfg: &SweepConfig) -> String {
    match cfg.aiding {
        SweepAiding::None => "oracle (L3OC, 45 dB-Hz, Q = 2): unaided 42 Hz rule 50.8 dB, correlator MC ~48.6 dB (linear Q/A discriminator); optimum ~30 Hz, within 1 dB over 22..48 Hz; paper 50..52 dB".into(),
        SweepAiding::Ins | SweepAiding::Truth => "oracle (L3OC, 45 dB-Hz, Q = 2): aided 1 Hz rule 67.5 dB, 0.7 Hz 69.0 dB; correlator MC ~65.1 / ~66.6 dB (atan2) to ~67.7 (linear Q/A, thermal only); paper 67..70 dB, +17 dB over unaided".into(),
    }
}

/// Write `js-sweep.json` and `js-sweep.svg` (lock fraction and first-loss rate vs J/S)
/// into `dir`, each atomically.
pub fn write_outputs(r: &SweepReport, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .map_err(|e| anyhow::anyhow!("--out {}: cannot create it: {e}", dir.display()))?;
    navbox_common::fsutil::write_atomic(
        &dir.join("js-sweep.json"),
        serde_json::to_string_pretty(r)?.as_bytes(),
    )?;
    let svg = plot_svg(r)?;
    navbox_common::fsutil::write_atomic(&dir.join("js-sweep.svg"), svg.as_bytes())?;
    Ok(())
}

/// The curve as an SVG: lock fraction (left axis) and first-loss rate per channel-minute
/// (right axis, log), the criterion and the threshold marked.
pub fn plot_svg(r: &SweepReport) -> anyhow::Result<String> {
    use plotters::prelude::*;
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (900, 560)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let (lo, hi) = r
            .curve
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.js_db), b.max(p.js_db))
            });
        let (lo, hi) = if lo < hi {
            (lo, hi)
        } else {
            (lo - 1.0, lo + 1.0)
        };
        let title = format!(
            "J/S sweep: {:?} aiding, PLL {} Hz, {} seeds/point; threshold {}",
            r.config.aiding,
            r.config.pll_bw_hz,
            r.config.seeds,
            r.threshold_db
                .map(|t| format!("{t:.1} dB"))
                .unwrap_or_else(|| "outside the range".into())
        );
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .right_y_label_area_size(60)
            .build_cartesian_2d(lo..hi, 0.0f64..1.05)
            .map_err(plot_err)?
            .set_secondary_coord(lo..hi, (1e-2f64..1e3).log_scale());
        chart
            .configure_mesh()
            .x_desc("J/S, dB")
            .y_desc("lock fraction")
            .draw()
            .map_err(plot_err)?;
        chart
            .configure_secondary_axes()
            .y_desc("first losses per channel-minute")
            .draw()
            .map_err(plot_err)?;
        chart
            .draw_series(LineSeries::new(
                r.curve.iter().map(|p| (p.js_db, p.lock_fraction)),
                BLUE.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label("lock fraction")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE));
        chart
            .draw_series(
                r.curve
                    .iter()
                    .map(|p| Circle::new((p.js_db, p.lock_fraction), 3, BLUE.filled())),
            )
            .map_err(plot_err)?;
        let rate = |p: &CurvePoint| p.first_loss_rate_per_min.clamp(1e-2, 1e3);
        chart
            .draw_secondary_series(LineSeries::new(
                r.curve.iter().map(|p| (p.js_db, rate(p))),
                RED.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label("first-loss rate (right, log; 0 drawn at 0.01)")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
        chart
            .draw_secondary_series(LineSeries::new(
                [(lo, CRITERION_PER_MIN), (hi, CRITERION_PER_MIN)],
                RED.mix(0.4),
            ))
            .map_err(plot_err)?
            .label("criterion: 1 per channel-minute")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.mix(0.4)));
        if let Some(t) = r.threshold_db {
            chart
                .draw_series(LineSeries::new([(t, 0.0), (t, 1.05)], BLACK.mix(0.6)))
                .map_err(plot_err)?
                .label(format!("threshold {t:.1} dB"))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.mix(0.6)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerLeft)
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_protocol::Header;

    fn status(t_s: f64, prn: u8, valid: bool) -> ChannelStatus {
        ChannelStatus {
            header: Header {
                t_valid_ns: (t_s * 1e9) as u64,
                ..Default::default()
            },
            system: b'R',
            prn,
            flags: if valid {
                channel_flags::OBSERVABLES_VALID
            } else {
                0
            },
            ..Default::default()
        }
    }

    /// Two channels tracking at the onset (10 s), a third not; one loses lock at 20 s and
    /// stays lost: one first loss over (10 + 30 s) / 60 of exposure after the 1 s ramp.
    #[test]
    fn window_statistics_count_first_losses_and_exposure() {
        let mut st = Vec::new();
        for k in 0..=400 {
            let t = k as f64 * 0.1;
            st.push(status(t, 1, true));
            st.push(status(t, 2, t < 20.0));
            st.push(status(t, 3, false));
        }
        let ev = [TrackingEvent {
            header: Header {
                t_valid_ns: 20_000_000_000,
                ..Default::default()
            },
            system: b'R',
            prn: 2,
            kind: tracking_event_kind::LOSS_OF_LOCK,
            reason: loss_reason::PHASE_LOCK,
            ..Default::default()
        }];
        let w = window_stats(&st, &ev, 10.0, 40.0);
        assert_eq!(w.channels, 2);
        assert_eq!(w.first_losses, 1);
        assert!((w.exposure_min - (9.0 + 29.0) / 60.0).abs() < 1e-9, "{w:?}");
        assert_eq!(w.losses, 1);
        assert_eq!(w.first_loss_phase_lock, 1);
        // 2 x 290 samples after the ramp; channel 2 tracking for 9 s of them.
        assert_eq!(w.samples, 580);
        assert_eq!(w.tracking_samples, 290 + 89);
    }

    fn point(js: f64, rate: f64) -> CurvePoint {
        CurvePoint {
            js_db: js,
            cn0_eff_dbhz: 0.0,
            first_loss_rate_per_min: rate,
            lock_fraction: 1.0,
            aided_fraction: 0.0,
            window: WindowStats::default(),
            runs: 1,
        }
    }

    /// The threshold interpolates in log rate between the bracketing points and says
    /// when the range does not bracket it.
    #[test]
    fn threshold_interpolates_in_log_rate() {
        let c = [point(40.0, 0.0), point(44.0, 0.1), point(48.0, 10.0)];
        let (t, _) = threshold(&c);
        assert!((t.unwrap() - 46.0).abs() < 1e-9, "{t:?}");
        assert!(threshold(&c[..2]).0.is_none());
        assert!(threshold(&c[2..]).0.is_none());
    }

    /// The plot renders (SVG, no font files needed) with the threshold line.
    #[test]
    fn the_plot_renders() {
        let cfg = SweepConfig {
            aiding: SweepAiding::None,
            pll_bw_hz: 42.0,
            signal: Signal::GloL3Oc,
            seeds: 1,
            seed0: 1,
            js_db: vec![40.0, 44.0, 48.0],
            jam_s: 30.0,
            aiding_delay_ms: 1.0,
            extrapolation: true,
            threads: 1,
            extra: Vec::new(),
        };
        let curve = vec![point(40.0, 0.0), point(44.0, 0.1), point(48.0, 10.0)];
        let (threshold_db, threshold_note) = threshold(&curve);
        let r = SweepReport {
            config: cfg,
            criterion: String::new(),
            threshold_db,
            threshold_note,
            threshold_cn0_eff_dbhz: None,
            curve,
            oracle: String::new(),
            wall_s: 0.0,
        };
        let svg = plot_svg(&r).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.contains("threshold 46.0 dB"),
            "{}",
            &svg[..200]
        );
    }
}
