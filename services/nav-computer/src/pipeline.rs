//! The nav computer's per-sample logic, shared by the process ([`crate::node`]) and by
//! in-process runs (Monte Carlo), so both produce the same numbers for the same inputs.
//!
//! Rule for GNSS PVTs: a PVT "arrives" `gnss_output_delay` after its epoch. In lockstep
//! it is applied before the first IMU sample with `t >= epoch + delay`; in real time it is
//! applied before the next IMU sample after it was received.

use crate::engine::{InitialState, NavEngine, Rejection, ResolvedNavConfig};
use navbox_protocol::{Aiding, GnssPvt, ImuSample, NavSolution, SourceId};
use std::collections::{BTreeMap, VecDeque};

/// What one IMU sample produced.
#[derive(Debug, Clone, Copy, Default)]
pub struct NavOutputs {
    pub aiding: Option<Aiding>,
    pub solution: Option<NavSolution>,
}

/// Configuration of the pipeline (from the process configuration).
#[derive(Debug, Clone)]
pub struct PipelineConfig {
    /// Resolved configuration (its `imu_rate_hz` sets the output decimation).
    pub nav: ResolvedNavConfig,
    pub initial_state: InitialState,
    pub gnss_output_delay_ns: u64,
    /// Lockstep (apply PVTs by the arrival rule) or real time (apply what was received).
    pub lockstep: bool,
}

pub struct NavPipeline {
    engine: NavEngine,
    pending: VecDeque<GnssPvt>,
    imu_period_ns: u64,
    aid_every: u64,
    sol_every: u64,
    d_pvt: u64,
    lockstep: bool,
    /// Rejected inputs by reason.
    pub rejections: BTreeMap<&'static str, u64>,
    /// PVTs applied more than 50 ms after their arrival time (real time).
    pub pvt_late: u64,
    /// PVTs without a fix (receiver outage).
    pub gnss_no_fix: u64,
    pub last_t_ns: u64,
}

impl NavPipeline {
    pub fn new(cfg: &PipelineConfig) -> Self {
        NavPipeline {
            engine: NavEngine::new(&cfg.nav, &cfg.initial_state),
            pending: VecDeque::with_capacity(256),
            imu_period_ns: (1e9 / cfg.nav.imu_rate_hz).round() as u64,
            aid_every: (cfg.nav.imu_rate_hz / cfg.nav.aiding_rate_hz).round() as u64,
            sol_every: (cfg.nav.imu_rate_hz / cfg.nav.solution_rate_hz).round() as u64,
            d_pvt: cfg.gnss_output_delay_ns,
            lockstep: cfg.lockstep,
            rejections: BTreeMap::new(),
            pvt_late: 0,
            gnss_no_fix: 0,
            last_t_ns: 0,
        }
    }

    pub fn engine(&self) -> &NavEngine {
        &self.engine
    }

    /// A PVT was received (it is applied by the arrival rule).
    pub fn push_pvt(&mut self, p: GnssPvt) {
        self.pending.push_back(p);
    }

    pub fn pending_pvts(&self) -> usize {
        self.pending.len()
    }

    /// Apply due PVTs, then the IMU sample. `Err` if the sample was rejected (nothing
    /// changed; the reason is counted). PVT rejections are counted in `rejections` and
    /// returned in the second element so the caller can account them to its topic.
    pub fn on_imu(&mut self, s: &ImuSample) -> (Result<NavOutputs, Rejection>, u64) {
        let t = s.header.t_valid_ns;
        let mut pvt_rejected = 0;
        while let Some(p) = self.pending.front() {
            if self.lockstep && p.header.t_valid_ns + self.d_pvt > t {
                break;
            }
            let p = self.pending.pop_front().unwrap_or_default();
            if !self.lockstep && p.header.t_valid_ns + self.d_pvt + 50_000_000 < t {
                self.pvt_late += 1;
            }
            match self.engine.on_gnss(&p) {
                Ok(()) => {}
                // A receiver reporting "no fix" is not a bad input: counted apart.
                Err(Rejection::NoFix) => self.gnss_no_fix += 1,
                Err(why) => {
                    pvt_rejected += 1;
                    *self.rejections.entry(gnss_reason(why)).or_default() += 1;
                }
            }
        }
        if let Err(why) = self.engine.on_imu(s) {
            *self.rejections.entry(imu_reason(why)).or_default() += 1;
            return (Err(why), pvt_rejected);
        }
        self.last_t_ns = t;
        let k = t / self.imu_period_ns;
        let mut out = NavOutputs::default();
        if k.is_multiple_of(self.aid_every) {
            out.aiding = Some(self.engine.aiding(s.header.seq, s.header.t_pub_mono_ns));
        }
        if k.is_multiple_of(self.sol_every) {
            out.solution = Some(self.engine.solution(s.header.seq));
        }
        (Ok(out), pvt_rejected)
    }
}

/// Header fields an in-process run fills the way the transport would (`Pub::publish`):
/// per-topic sequence number and the source id. Publish time and publisher epoch stay 0
/// (they are excluded from the digest).
pub fn stamp_in_process<T: navbox_protocol::Message>(msg: &mut T, seq: &mut u64, source: SourceId) {
    let h = msg.header_mut();
    h.seq = *seq;
    h.source_id = source as u32;
    *seq += 1;
}

fn imu_reason(r: Rejection) -> &'static str {
    match r {
        Rejection::NonFinite => "imu_non_finite",
        Rejection::NotMonotonic => "imu_not_monotonic",
        Rejection::BadInterval => "imu_bad_interval",
        Rejection::NoFix => "imu_no_fix",
    }
}

fn gnss_reason(r: Rejection) -> &'static str {
    match r {
        Rejection::NonFinite => "gnss_non_finite",
        Rejection::NotMonotonic => "gnss_not_monotonic",
        Rejection::BadInterval => "gnss_bad_interval",
        Rejection::NoFix => "gnss_no_fix",
    }
}
