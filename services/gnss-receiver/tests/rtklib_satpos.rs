//! Satellite positions and clocks from broadcast ephemerides against RTKLIB (issue
//! requirement: "unit tests against values computed independently, to < 0.1 m and < 1 ns").
//!
//! RTKLIB's `rnx2rtkp` at trace level 4 prints, for every observed satellite of every epoch,
//! the position and clock it computed in `satposs()` (src/ephemeris.c):
//!
//! ```text
//! 3 satposs : teph=2005/04/02 00:00:00.000 n=9 ephopt=0
//! 4 2005/04/01 23:59:59.917173 sat= 3 rs=-24595184.340 -10320589.537   1244219.024 dts=   96721.355 var=  5.760 svh=00
//! ```
//!
//! - `teph`: the receiver epoch; RTKLIB selects the ephemeris by it (`seleph`/`selgeph`: the
//!   record with the reference epoch nearest to `teph`, within MAXDTOE+1 = 7201 s for GPS,
//!   MAXDTOE_GLO = 1800 s for GLONASS, unhealthy records included, ties to the later one);
//! - the time: signal transmission, GPS time, `t_rx - P/c - dt_clk` with `dt_clk` the
//!   polynomial clock (`eph2clk`/`geph2clk`, two fixed-point iterations, no relativity);
//!   printed to 1 us, so the test rebuilds it exactly from the observation file and checks it
//!   against the print;
//! - `sat`: RTKLIB's satellite number, GPS PRN 1-32 = 1-32, GLONASS slot n = 32 + n;
//! - `rs`: ECEF at transmission time, in the ECEF frame of transmission time (no
//!   Earth-rotation correction), m;
//! - `dts`: satellite clock bias, ns. GPS: af0 + af1 dt + af2 dt^2 - 2 sqrt(mu A) e sin E / c^2
//!   (relativistic term included, TGD not: "satellite clock does not include code bias
//!   correction (tgd or bgd)"); GLONASS: -tau_n + gamma_n (t - tb). Our
//!   `SatState::clock_bias_s` has the same convention (relativity in, TGD out, in
//!   `group_delay_l1_s`), so the clocks compare without any conversion.
//!
//! GPS: the real GSI station file 30400920.05o/.05n (2005-04-02, 1 h, 120 epochs).
//! GLONASS (and more GPS): a synthetic RINEX 2.11 observation file written here with
//! plausible C1 pseudoranges (2.05e7..2.45e7 m) for every satellite of brdc3050.12n/.12g
//! at 32 epochs over 2012-10-31 00:00-01:00, processed with `-sys G,R`. `satposs()` runs
//! for every observed satellite before any elevation mask or residual test, so the values
//! need not be consistent with a receiver position. Two epochs sit on selection boundaries
//! on purpose: 00:30:16 GPS (half-way between GLONASS tb 00:15:16 and 00:45:16) and
//! 01:00:00 (half-way between GPS toe 00:00 and 02:00).
//!
//! Every printed satellite is compared twice over:
//! - position and clock: our `state_at` of the record RTKLIB used, at RTKLIB's transmission
//!   time: 3-D difference < 0.1 m, clock difference < 1 ns, on every line;
//! - selection: our `NavData::{gps,glonass}_ephemeris` at the transmission time must return
//!   that same record, except where the difference is by design and explained: (a) we refuse
//!   an unhealthy record (RTKLIB computes it and flags `svh`); (b) RTKLIB's nearest record
//!   lies outside our validity window but inside its own; (c) the half-way point between the
//!   two records lies between the transmission time (we select by it, as the signal was
//!   sent under that ephemeris) and the receiver epoch (RTKLIB selects by that). Any other
//!   difference fails the test.
//!
//! Measured with Debian's rtklib 2.4.3 b34: GPS max 0.8 mm and 0.5 ps, the print resolution
//! (mm per axis, ps); GLONASS max 1.8 mm at 916 s from tb, mostly RTKLIB's older
//! GM = 398600.44 km^3/s^2 against our ICD 5.1 value 398600.4418 (1.2 mm at 916 s; RTKLIB's
//! J2 1.0826257e-3 against our 1.08262575e-3 is negligible); the step schemes differ by
//! 0.15 mm.
//!
//! Packages (Debian): `rtklib`. Without `rnx2rtkp` the tests print "skipped" and pass,
//! unless `NAVBOX_REQUIRE_EXTERNAL=1`, when they fail.

mod common;

use common::{have, out_dir};
use gnss_receiver::gnss::glonass_eph::{GloEphemeris, integrate};
use gnss_receiver::gnss::gps_eph::GpsEphemeris;
use gnss_receiver::gnss::rinex_nav::{EphemerisError, GLO_VALIDITY_S, GPS_VALIDITY_S};
use gnss_receiver::gnss::{
    C_MPS, GnssSystem, GpsTime, NavData, ObsData, SatId, SatState, read_nav, read_obs,
};
use nalgebra::Vector3;
use navbox_common::earth::{Geodetic, geodetic_to_ecef};
use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Issue requirement: satellite position agreement, m.
const MAX_POS_DIFF_M: f64 = 0.1;
/// Issue requirement: satellite clock agreement, s.
const MAX_CLK_DIFF_S: f64 = 1e-9;
/// The trace prints the transmission time to 1 us (rounded); our reconstruction of it must
/// agree within that rounding.
const MAX_TX_TIME_PRINT_S: f64 = 0.5e-6 + 1e-9;

/// RTKLIB 2.4.3 selection windows: `MAXDTOE + 1` (GPS) and `MAXDTOE_GLO` (GLONASS), s.
const RTKLIB_MAXDTOE_GPS_S: f64 = 7201.0;
const RTKLIB_MAXDTOE_GLO_S: f64 = 1800.0;
/// RTKLIB's GLONASS integration step `TSTEP`, s.
const RTKLIB_TSTEP_S: f64 = 60.0;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/rinex")
        .join(name)
}

/// One `rs=` line of the trace with the receiver epoch of its `satposs` block.
#[derive(Debug, Clone)]
struct TraceSat {
    line: usize,
    /// Receiver epoch `teph`, printed to 1 ms.
    teph: GpsTime,
    /// Transmission time, printed to 1 us.
    t_tx: GpsTime,
    sat: SatId,
    rs: Vector3<f64>,
    dts_ns: f64,
    svh: u32,
}

/// "2005/04/01" "23:59:59.917173" (GPS time) to a `GpsTime`.
fn parse_time(date: &str, time: &str) -> GpsTime {
    let d: Vec<u32> = date.split('/').map(|x| x.parse().unwrap()).collect();
    let t: Vec<&str> = time.split(':').collect();
    GpsTime::from_gps_calendar(
        d[0] as i32,
        d[1],
        d[2],
        t[0].parse().unwrap(),
        t[1].parse().unwrap(),
        t[2].parse().unwrap(),
    )
}

/// RTKLIB 2.4.3 satellite number to system and PRN/slot (`satno`: GPS 1-32, then GLONASS).
fn rtklib_sat(n: u32) -> SatId {
    match n {
        1..=32 => SatId::gps(n as u8),
        33..=59 => SatId::glonass((n - 32) as u8),
        _ => panic!("RTKLIB satellite number {n} is neither GPS nor GLONASS"),
    }
}

/// Text between `key` and the next of `end` (or the line end).
fn field<'a>(l: &'a str, key: &str, end: &str) -> &'a str {
    let i = l.find(key).unwrap_or_else(|| panic!("no {key} in {l}")) + key.len();
    let rest = &l[i..];
    &rest[..rest.find(end).unwrap_or(rest.len())]
}

fn parse_trace(text: &str) -> Vec<TraceSat> {
    let mut out = Vec::new();
    let mut teph = None;
    for (k, l) in text.lines().enumerate() {
        if l.contains("satposs : teph=") {
            let f: Vec<&str> = field(l, "teph=", " n=").split_whitespace().collect();
            teph = Some(parse_time(f[0], f[1]));
        } else if l.contains(" rs=") && l.contains(" dts=") {
            let tok: Vec<&str> = l.split_whitespace().collect();
            let rs: Vec<f64> = field(l, "rs=", "dts=")
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            out.push(TraceSat {
                line: k + 1,
                teph: teph.expect("rs= line before any satposs line"),
                t_tx: parse_time(tok[1], tok[2]),
                sat: rtklib_sat(field(l, "sat=", "rs=").trim().parse().unwrap()),
                rs: Vector3::new(rs[0], rs[1], rs[2]),
                dts_ns: field(l, "dts=", "var=").trim().parse().unwrap(),
                svh: u32::from_str_radix(field(l, "svh=", " ").trim(), 16).unwrap(),
            });
        }
    }
    out
}

/// A broadcast record of either system.
#[derive(Clone, Copy)]
enum Rec<'a> {
    Gps(&'a GpsEphemeris),
    Glo(&'a GloEphemeris),
}

impl Rec<'_> {
    /// toe (GPS) or tb (GLONASS).
    fn ref_time(&self) -> GpsTime {
        match self {
            Rec::Gps(e) => e.toe,
            Rec::Glo(e) => e.tb,
        }
    }
    fn health(&self) -> u32 {
        match self {
            Rec::Gps(e) => e.health,
            Rec::Glo(e) => e.health,
        }
    }
    fn source_line(&self) -> usize {
        match self {
            Rec::Gps(e) => e.source_line,
            Rec::Glo(e) => e.source_line,
        }
    }
    fn state_at(&self, t: GpsTime) -> SatState {
        match self {
            Rec::Gps(e) => e.state_at(t),
            Rec::Glo(e) => e.state_at(t),
        }
    }
    /// RTKLIB's `eph2clk` / `geph2clk`: the polynomial clock at the time by the satellite
    /// clock `t_sv`, by two fixed-point iterations (no relativistic term), s.
    fn rtklib_clk(&self, t_sv: GpsTime) -> f64 {
        match self {
            Rec::Gps(e) => {
                let mut t = t_sv.diff_s(e.toc);
                for _ in 0..2 {
                    t -= e.af0_s + e.af1_s_s * t + e.af2_s_s2 * t * t;
                }
                e.af0_s + e.af1_s_s * t + e.af2_s_s2 * t * t
            }
            Rec::Glo(e) => {
                let mut t = t_sv.diff_s(e.tb);
                for _ in 0..2 {
                    t -= -e.tau_n_s + e.gamma_n * t;
                }
                -e.tau_n_s + e.gamma_n * t
            }
        }
    }
}

fn records(nav: &NavData, sat: SatId) -> Vec<Rec<'_>> {
    match sat.system {
        GnssSystem::Gps => nav
            .gps
            .get(&sat.prn)
            .map(|v| v.iter().map(Rec::Gps).collect())
            .unwrap_or_default(),
        GnssSystem::Glonass => nav
            .glonass
            .get(&sat.prn)
            .map(|v| v.iter().map(Rec::Glo).collect())
            .unwrap_or_default(),
    }
}

/// RTKLIB's selection (`seleph`, `selgeph`): reference epoch nearest to `teph` within its
/// window, health ignored, `t <= tmin` so a tie goes to the later record.
fn rtklib_select(nav: &NavData, sat: SatId, teph: GpsTime) -> Option<Rec<'_>> {
    let tmax = match sat.system {
        GnssSystem::Gps => RTKLIB_MAXDTOE_GPS_S,
        GnssSystem::Glonass => RTKLIB_MAXDTOE_GLO_S,
    };
    let mut best = None;
    let mut tmin = tmax + 1.0;
    for r in records(nav, sat) {
        let t = r.ref_time().diff_s(teph).abs();
        if t <= tmax && t <= tmin {
            best = Some(r);
            tmin = t;
        }
    }
    best
}

/// Our selection, as the PVT uses it: by transmission time, our validity windows.
fn our_select(nav: &NavData, sat: SatId, t_tx: GpsTime) -> Result<Rec<'_>, EphemerisError> {
    match sat.system {
        GnssSystem::Gps => nav
            .gps_ephemeris(sat.prn, t_tx, GPS_VALIDITY_S)
            .map(Rec::Gps),
        GnssSystem::Glonass => nav
            .glonass_ephemeris(sat.prn, t_tx, GLO_VALIDITY_S)
            .map(Rec::Glo),
    }
}

/// The receiver epoch of the observation file at the trace's `teph` (printed to 1 ms) and
/// RTKLIB's pseudorange choice for `satposs`: the first non-zero of P[0] (C1 or P1) and
/// P[1] (P2 or C2).
fn observation(obs: &ObsData, sat: SatId, teph: GpsTime) -> (GpsTime, f64) {
    let ep = obs
        .epochs
        .iter()
        .find(|e| e.t.diff_s(teph).abs() < 0.6e-3)
        .unwrap_or_else(|| panic!("no observation epoch at teph {}", cal(teph)));
    let so = ep
        .sats
        .iter()
        .find(|s| s.sat == sat)
        .unwrap_or_else(|| panic!("{sat} not observed at {}", cal(teph)));
    let h = &obs.header;
    let p = so
        .value(h.obs_index(sat.system, &["C1", "P1"]))
        .filter(|p| *p != 0.0)
        .or_else(|| so.value(h.obs_index(sat.system, &["P2", "C2"])))
        .unwrap_or_else(|| panic!("{sat}: no pseudorange at {}", cal(teph)));
    (ep.t, p)
}

/// GPS time as "YYYY-MM-DD hh:mm:ss.ssssss".
fn cal(t: GpsTime) -> String {
    let (y, mo, d, h, mi, s) = t.to_gps_calendar();
    format!("{y}-{mo:02}-{d:02} {h:02}:{mi:02}:{s:09.6}")
}

/// RTKLIB's GLONASS stepping (`geph2pos`): 60 s steps from tb, then the remainder.
fn glo_rtklib_steps(e: &GloEphemeris, t: GpsTime) -> Vector3<f64> {
    let (mut r, mut v) = (e.pos_ecef_m, e.vel_ecef_mps);
    let mut left = t.diff_s(e.tb);
    while left.abs() > 1e-9 {
        let h = if left.abs() < RTKLIB_TSTEP_S {
            left
        } else {
            RTKLIB_TSTEP_S.copysign(left)
        };
        (r, v) = integrate(r, v, &e.acc_lunisolar_ecef_mps2, h, RTKLIB_TSTEP_S);
        left -= h;
    }
    r
}

/// A selection difference of kind (c): (satellite, receiver epoch, our record's reference
/// epoch, RTKLIB's).
type Straddle = (SatId, GpsTime, GpsTime, GpsTime);

#[derive(Default)]
struct Stats {
    lines: usize,
    sats: BTreeSet<SatId>,
    epochs: BTreeSet<i64>,
    max_pos_m: f64,
    max_pos_at: String,
    max_clk_s: f64,
    max_clk_at: String,
    /// Over the lines where our own selection returned RTKLIB's record.
    max_pos_same_m: f64,
    max_clk_same_s: f64,
    max_tx_print_s: f64,
    same: usize,
    unhealthy: usize,
    window: usize,
    straddle: Vec<Straddle>,
    unexplained: Vec<String>,
    /// Lines where RTKLIB had no ephemeris (zeros printed) and neither have we.
    no_eph: usize,
    /// GLONASS: our RK4 vs the same RK4 with RTKLIB's step scheme, m.
    max_step_scheme_m: f64,
    max_tgd_s: f64,
}

impl Stats {
    fn report(&self, name: &str, system: GnssSystem) -> String {
        let mut r = format!(
            "{name}: {} positions of {} satellites at {} epochs\n  \
             max |dr| {:.4} m ({})\n  max |dclk| {:.4} ns ({})\n  \
             with our own selection ({} lines): max |dr| {:.4} m, max |dclk| {:.4} ns\n  \
             selection: {} same, {} unhealthy (refused by us, computed and flagged by RTKLIB), \
             {} outside our window, {} transmit/receive-time straddles, {} without ephemeris",
            self.lines,
            self.sats.len(),
            self.epochs.len(),
            self.max_pos_m,
            self.max_pos_at,
            self.max_clk_s * 1e9,
            self.max_clk_at,
            self.same,
            self.max_pos_same_m,
            self.max_clk_same_s * 1e9,
            self.same,
            self.unhealthy,
            self.window,
            self.straddle.len(),
            self.no_eph,
        );
        let kinds: BTreeSet<(String, String, String)> = self
            .straddle
            .iter()
            .map(|(_, teph, a, b)| (cal(*teph), cal(*a), cal(*b)))
            .collect();
        for (teph, a, b) in kinds {
            let n = self
                .straddle
                .iter()
                .filter(|(_, e, x, y)| {
                    (cal(*e), cal(*x), cal(*y)) == (teph.clone(), a.clone(), b.clone())
                })
                .count();
            let _ = write!(
                r,
                "\n    {n} at receiver epoch {teph}: ours (by transmission time) ref {a}, \
                 RTKLIB's (by receiver epoch, tie to the later) ref {b}"
            );
        }
        let _ = write!(
            r,
            "\n  rebuilt vs printed transmission time: max {:.3} us (print resolution 1 us)",
            self.max_tx_print_s * 1e6
        );
        match system {
            GnssSystem::Gps => {
                let _ = write!(
                    r,
                    "\n  max |TGD| {:.2} ns (in neither clock; a convention mismatch would show)",
                    self.max_tgd_s * 1e9
                );
            }
            GnssSystem::Glonass => {
                let _ = write!(
                    r,
                    "\n  integration step: ours (60 s grid from tb + one remainder step) vs RTKLIB's (60 s + remainder) max {:.2e} m",
                    self.max_step_scheme_m
                );
            }
        }
        r
    }
}

/// Compares every trace line of `system` against our code.
fn compare(trace: &[TraceSat], obs: &ObsData, nav: &NavData, system: GnssSystem) -> Stats {
    let mut st = Stats::default();
    for l in trace.iter().filter(|l| l.sat.system == system) {
        let what = format!("{} at {} (trace line {})", l.sat, cal(l.t_tx), l.line);
        let rtk = rtklib_select(nav, l.sat, l.teph);
        if l.rs == Vector3::zeros() {
            assert!(
                rtk.is_none() && our_select(nav, l.sat, l.t_tx).is_err(),
                "{what}: RTKLIB found no ephemeris, but there is one"
            );
            st.no_eph += 1;
            continue;
        }
        let rtk = rtk.unwrap_or_else(|| {
            panic!("{what}: RTKLIB has a position but no record is within its window")
        });
        assert_eq!(
            l.svh,
            rtk.health(),
            "{what}: RTKLIB's svh is not the health of the record we think it used"
        );
        // The transmission time as RTKLIB computed it, exactly.
        let (t_rx, p) = observation(obs, l.sat, l.teph);
        let t0 = t_rx.add_s(-p / C_MPS);
        let t_tx = t0.add_s(-rtk.rtklib_clk(t0));
        let dprint = t_tx.diff_s(l.t_tx).abs();
        assert!(
            dprint <= MAX_TX_TIME_PRINT_S,
            "{what}: rebuilt transmission time differs from the print by {dprint} s"
        );
        st.max_tx_print_s = st.max_tx_print_s.max(dprint);

        let s = rtk.state_at(t_tx);
        let dr = (s.pos_ecef_m - l.rs).norm();
        let dc = (s.clock_bias_s - l.dts_ns * 1e-9).abs();
        st.lines += 1;
        st.sats.insert(l.sat);
        st.epochs
            .insert((l.teph.as_seconds_f64() * 1e3).round() as i64);
        st.max_tgd_s = st.max_tgd_s.max(s.group_delay_l1_s.abs());
        if dr > st.max_pos_m {
            st.max_pos_m = dr;
            st.max_pos_at = what.clone();
        }
        if dc > st.max_clk_s {
            st.max_clk_s = dc;
            st.max_clk_at = what.clone();
        }
        if let Rec::Glo(e) = rtk {
            let d = (glo_rtklib_steps(e, t_tx) - s.pos_ecef_m).norm();
            st.max_step_scheme_m = st.max_step_scheme_m.max(d);
        }

        match our_select(nav, l.sat, t_tx) {
            Ok(ours) if ours.source_line() == rtk.source_line() => {
                st.same += 1;
                st.max_pos_same_m = st.max_pos_same_m.max(dr);
                st.max_clk_same_s = st.max_clk_same_s.max(dc);
            }
            Ok(ours) => {
                // (c): the boundary between the two records lies between t_tx and teph.
                let (a, b) = (ours.ref_time(), rtk.ref_time());
                let mid = a.add_s(b.diff_s(a) / 2.0);
                let straddles = mid.diff_s(t_tx) >= 0.0 && l.teph.diff_s(mid) >= 0.0;
                let closer = t_tx.diff_s(a).abs() <= t_tx.diff_s(b).abs();
                if straddles && closer {
                    st.straddle.push((l.sat, l.teph, a, b));
                } else {
                    st.unexplained.push(format!(
                        "{what}: ours ref {}, RTKLIB's ref {} (teph {})",
                        cal(a),
                        cal(b),
                        cal(l.teph)
                    ));
                }
            }
            Err(EphemerisError::Unhealthy { .. }) if rtk.health() != 0 => st.unhealthy += 1,
            Err(EphemerisError::Stale {
                nearest_dt_s,
                window_s,
                ..
            }) if nearest_dt_s.abs() > window_s => st.window += 1,
            Err(e) => st.unexplained.push(format!("{what}: {e}")),
        }
    }
    st
}

/// Runs `rnx2rtkp -x 4` single-point in `dir` and returns the parsed trace.
fn run_rnx2rtkp(dir: &Path, args: &[&str], files: &[PathBuf]) -> Vec<TraceSat> {
    let pos = dir.join("out.pos");
    let out = Command::new("rnx2rtkp")
        .args(["-x", "4", "-p", "0"])
        .args(args)
        .arg("-o")
        .arg(&pos)
        .args(files)
        .current_dir(dir)
        .output()
        .expect("run rnx2rtkp");
    assert!(
        out.status.success(),
        "rnx2rtkp failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let trace = dir.join("out.pos.trace");
    let text = std::fs::read_to_string(&trace)
        .unwrap_or_else(|e| panic!("no trace {}: {e}", trace.display()));
    parse_trace(&text)
}

fn check(st: &Stats, name: &str, system: GnssSystem, dir: &Path) {
    eprintln!("{}", st.report(name, system));
    assert!(
        st.unexplained.is_empty(),
        "{name}: unexplained selection differences (outputs in {}):\n{}",
        dir.display(),
        st.unexplained.join("\n")
    );
    assert!(
        st.max_pos_m < MAX_POS_DIFF_M,
        "{name}: position difference {} m at {} (outputs in {})",
        st.max_pos_m,
        st.max_pos_at,
        dir.display()
    );
    assert!(
        st.max_clk_s < MAX_CLK_DIFF_S,
        "{name}: clock difference {} ns at {} (outputs in {})",
        st.max_clk_s * 1e9,
        st.max_clk_at,
        dir.display()
    );
}

#[test]
fn gps_positions_and_clocks_match_rtklib_on_the_real_file() {
    if !have("rnx2rtkp", "-?") {
        return;
    }
    let dir = out_dir("rtklib-satpos-gps");
    let files = [data("30400920.05o"), data("30400920.05n")];
    let trace = run_rnx2rtkp(&dir, &["-sys", "G"], &files);
    let obs = read_obs(&files[0]).unwrap();
    let nav = read_nav(&files[1]).unwrap();
    let n_obs: usize = obs.epochs.iter().map(|e| e.sats.len()).sum();
    assert_eq!(
        trace.len(),
        n_obs,
        "one rs= line per observed satellite and epoch"
    );
    let st = compare(&trace, &obs, &nav, GnssSystem::Gps);
    check(&st, "GPS 30400920.05o/.05n", GnssSystem::Gps, &dir);
    assert_eq!(st.lines, n_obs);
    assert_eq!(st.epochs.len(), 120);
    assert_eq!(st.same, n_obs, "selection differs on the real file");
}

/// A RINEX 2.11 observation file with one C1 pseudorange per satellite and epoch.
fn write_synthetic_obs(path: &Path, epochs: &[GpsTime], sats: &[SatId], rx: Vector3<f64>) {
    let hl = |s: &str, label: &str| format!("{s:<60}{label}\n");
    let mut o = String::new();
    o += &hl(
        "     2.11           OBSERVATION DATA    M (MIXED)",
        "RINEX VERSION / TYPE",
    );
    o += &hl("navbox rtklib_satpos test", "PGM / RUN BY / DATE");
    o += &hl("SYNTH", "MARKER NAME");
    o += &hl("navbox              navbox", "OBSERVER / AGENCY");
    o += &hl(
        "0                   NONE                0",
        "REC # / TYPE / VERS",
    );
    o += &hl("0                   NONE", "ANT # / TYPE");
    o += &hl(
        &format!("{:14.4}{:14.4}{:14.4}", rx.x, rx.y, rx.z),
        "APPROX POSITION XYZ",
    );
    o += &hl(
        "        0.0000        0.0000        0.0000",
        "ANTENNA: DELTA H/E/N",
    );
    o += &hl("     1     1", "WAVELENGTH FACT L1/2");
    o += &hl("     1    C1", "# / TYPES OF OBSERV");
    let (y, mo, d, h, mi, s) = epochs[0].to_gps_calendar();
    o += &hl(
        &format!("{y:6}{mo:6}{d:6}{h:6}{mi:6}{s:13.7}     GPS"),
        "TIME OF FIRST OBS",
    );
    o += &hl("", "END OF HEADER");
    for (k, t) in epochs.iter().enumerate() {
        let (y, mo, d, h, mi, s) = t.to_gps_calendar();
        let _ = write!(
            o,
            " {:02} {mo:2} {d:2} {h:2} {mi:2}{s:11.7}  0{:3}",
            y % 100,
            sats.len()
        );
        for (i, sat) in sats.iter().enumerate() {
            if i > 0 && i % 12 == 0 {
                o += &format!("\n{:32}", "");
            }
            o += &sat.to_string();
        }
        o.push('\n');
        for i in 0..sats.len() {
            let p = 2.05e7 + 1.0e5 * (i % 40) as f64 + 1.0e3 * k as f64;
            let _ = writeln!(o, "{p:14.3}  ");
        }
    }
    std::fs::write(path, o).unwrap();
}

#[test]
fn glonass_and_gps_positions_and_clocks_match_rtklib_on_2012_ephemerides() {
    if !have("rnx2rtkp", "-?") {
        return;
    }
    let dir = out_dir("rtklib-satpos-glo");
    let gps_nav = read_nav(&data("brdc3050.12n")).unwrap();
    let glo_nav = read_nav(&data("brdc3050.12g")).unwrap();
    let sats: Vec<SatId> = gps_nav
        .gps
        .keys()
        .map(|p| SatId::gps(*p))
        .chain(glo_nav.glonass.keys().map(|s| SatId::glonass(*s)))
        .collect();
    // Every 2 min over 00:00-01:00 GPS time, plus the GLONASS half-way epoch 00:30:16.
    let t0 = GpsTime::from_gps_calendar(2012, 10, 31, 0, 0, 0.0);
    let mut epochs: Vec<GpsTime> = (0..=30).map(|k| t0.add_s(120.0 * f64::from(k))).collect();
    epochs.push(t0.add_s(1816.0));
    epochs.sort_by(|a, b| a.diff_s(*b).total_cmp(&0.0));
    let obs_path = dir.join("synth.obs");
    // Moscow; the position only has to be plausible (satposs ignores it).
    let rx = geodetic_to_ecef(&Geodetic::from_degrees(55.75, 37.62, 200.0));
    write_synthetic_obs(&obs_path, &epochs, &sats, rx);
    let files = [obs_path.clone(), data("brdc3050.12n"), data("brdc3050.12g")];
    let trace = run_rnx2rtkp(&dir, &["-sys", "G,R"], &files);
    let obs = read_obs(&obs_path).unwrap();
    assert_eq!(obs.epochs.len(), epochs.len());
    assert_eq!(
        trace.len(),
        epochs.len() * sats.len(),
        "one rs= line per observed satellite and epoch"
    );
    let glo = compare(&trace, &obs, &glo_nav, GnssSystem::Glonass);
    check(&glo, "GLONASS brdc3050.12g", GnssSystem::Glonass, &dir);
    let gps = compare(&trace, &obs, &gps_nav, GnssSystem::Gps);
    check(&gps, "GPS brdc3050.12n", GnssSystem::Gps, &dir);
    assert_eq!(glo.lines, epochs.len() * glo_nav.glonass.len());
    assert_eq!(gps.lines, epochs.len() * gps_nav.gps.len());
    // The integration-step scheme alone is far below the tolerance.
    assert!(glo.max_step_scheme_m < 1e-3, "{}", glo.max_step_scheme_m);
    // The transmit/receive-time selection difference occurs at the two half-way epochs, and
    // only there: for GLONASS on every slot (tb 00:15:16 / 00:45:16 GPS for all), for GPS on
    // the healthy satellites whose toe are 00:00 and 02:00.
    let half_glo = t0.add_s(1816.0);
    let half_gps = t0.add_s(3600.0);
    assert_eq!(glo.straddle.len(), glo_nav.glonass.len());
    assert!(glo.straddle.iter().all(|s| s.1 == half_glo));
    assert!(!gps.straddle.is_empty());
    assert!(gps.straddle.iter().all(|s| s.1 == half_gps));
}
