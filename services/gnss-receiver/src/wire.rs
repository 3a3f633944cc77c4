//! The tracking receiver on the wire, at the service boundary: per-channel status
//! ([`ChannelStatus`], topic `gnss_tracking`) and typed events ([`TrackingEvent`], topic
//! `gnss_events`) from the bank's channels and events. The loops know nothing of the
//! protocol's codes; this module maps their states, events and reasons to them. Search passes, overlay and bit sync stay internal (counted
//! in the figures); what an operator acts on goes out: acquisitions, the start of tracking,
//! every loss of lock with its reason, aiding engaged and dropped with why.

use crate::gnss::SatId;
use crate::tracking::acquisition::SearchKind;
use crate::tracking::bank::{BankEvent, BankEventKind, TrackingObservables};
use crate::tracking::channel::{
    AidingStatus, ChannelEvent, ChannelOutput, ChannelState, LossReason,
};
use navbox_protocol::{
    ChannelStatus, Header, TrackingEvent, aiding_drop_reason, channel_flags, loss_reason,
    search_kind, tracking_event_kind,
};

/// The wire status of every channel of `bank` with an output, at scenario time `t_ns`.
pub fn status_messages(
    bank: &TrackingObservables,
    t_ns: u64,
) -> impl Iterator<Item = ChannelStatus> + '_ {
    let age = bank.aiding_age_s().unwrap_or(0.0);
    let clock_aided = bank.clock_aided();
    bank.channels()
        .enumerate()
        .filter_map(move |(i, (sat, o, _))| {
            o.map(|o| channel_status(t_ns, i as u32, sat, o, clock_aided, age))
        })
}

/// The bank's events since the last call, on the wire (scenario time `t_ns`), drained into
/// `out`.
pub fn drain_events(bank: &mut TrackingObservables, t_ns: u64, out: &mut Vec<TrackingEvent>) {
    for (e, cn0) in bank.drain_events() {
        if let Some(w) = tracking_event(t_ns, &e, cn0) {
            out.push(w);
        }
    }
}

/// The state a channel reports on the wire.
pub fn state_code(s: ChannelState) -> u8 {
    match s {
        ChannelState::Acquisition => 0,
        ChannelState::PullIn => 1,
        ChannelState::TrackingUnaided => 2,
        ChannelState::TrackingAided => 3,
        ChannelState::Lost => 4,
    }
}

/// The status of one channel at scenario time `t_ns`; `aiding_age_s` of the aiding it used
/// (0 when unaided).
pub fn channel_status(
    t_ns: u64,
    channel: u32,
    sat: SatId,
    o: &ChannelOutput,
    clock_aided: bool,
    aiding_age_s: f64,
) -> ChannelStatus {
    let mut flags = 0;
    if o.observables_valid {
        flags |= channel_flags::OBSERVABLES_VALID;
    }
    if o.aided {
        flags |= channel_flags::AIDED;
        if clock_aided {
            flags |= channel_flags::CLOCK_AIDED;
        }
    }
    if o.cycle_slip_possible {
        flags |= channel_flags::CYCLE_SLIP;
    }
    ChannelStatus {
        header: Header {
            t_valid_ns: t_ns,
            ..Default::default()
        },
        system: sat.system.wire(),
        prn: sat.prn,
        state: state_code(o.state),
        flags,
        channel,
        cn0_est_dbhz: o.cn0_est_dbhz(),
        pll_bw_hz: o.pll_bw_hz,
        dll_bw_hz: o.dll_bw_hz,
        phase_residual_cyc: o.phase_residual_cyc,
        phase_lock_indicator: o.phase_lock_indicator,
        doppler_hz: o.carrier_doppler_end_hz,
        aiding_age_s: if o.aided { aiding_age_s } else { 0.0 },
    }
}

/// The wire form of a bank event at scenario time `t_ns`, for the kinds that go out.
pub fn tracking_event(t_ns: u64, e: &BankEvent, cn0_est_dbhz: f64) -> Option<TrackingEvent> {
    let event = match e.event {
        BankEventKind::Channel(c) => c,
        BankEventKind::TruthSlip { cycles } => {
            return Some(TrackingEvent {
                header: Header {
                    t_valid_ns: t_ns,
                    ..Default::default()
                },
                system: e.sat.system.wire(),
                prn: e.sat.prn,
                kind: tracking_event_kind::TRUTH_SLIP,
                reason: 0,
                search: search_kind::NONE,
                reserved: [0; 3],
                cn0_est_dbhz: if cn0_est_dbhz.is_finite() {
                    cn0_est_dbhz
                } else {
                    0.0
                },
                duration_s: cycles,
            });
        }
    };
    let (kind, reason, search, duration_s) = match event {
        ChannelEvent::Acquired { kind, search_s, .. } => (
            tracking_event_kind::ACQUIRED,
            0,
            match kind {
                SearchKind::Cold => search_kind::COLD,
                SearchKind::Reacquisition => search_kind::REACQUISITION,
            },
            search_s,
        ),
        ChannelEvent::TrackingStarted { pull_in_s } => (
            tracking_event_kind::TRACKING_STARTED,
            0,
            search_kind::NONE,
            pull_in_s,
        ),
        ChannelEvent::LossOfLock { reason, .. } => (
            tracking_event_kind::LOSS_OF_LOCK,
            match reason {
                LossReason::LowCn0 => loss_reason::LOW_CN0,
                LossReason::PhaseLock => loss_reason::PHASE_LOCK,
                LossReason::CodeLock => loss_reason::CODE_LOCK,
                LossReason::PullInTimeout => loss_reason::PULL_IN_TIMEOUT,
                LossReason::OverlaySyncFailed => loss_reason::OVERLAY_SYNC_FAILED,
            },
            search_kind::NONE,
            0.0,
        ),
        ChannelEvent::AidingEngaged { .. } => (
            tracking_event_kind::AIDING_ENGAGED,
            0,
            search_kind::NONE,
            0.0,
        ),
        ChannelEvent::AidingDropped { status } => (
            tracking_event_kind::AIDING_DROPPED,
            match status {
                AidingStatus::Missing | AidingStatus::Valid => aiding_drop_reason::MISSING,
                AidingStatus::Stale => aiding_drop_reason::STALE,
                AidingStatus::Bad => aiding_drop_reason::FLAGGED_BAD,
            },
            search_kind::NONE,
            0.0,
        ),
        ChannelEvent::SearchPassCompleted { .. }
        | ChannelEvent::OverlaySynced { .. }
        | ChannelEvent::BitSynced { .. } => return None,
    };
    Some(TrackingEvent {
        header: Header {
            t_valid_ns: t_ns,
            ..Default::default()
        },
        system: e.sat.system.wire(),
        prn: e.sat.prn,
        kind,
        reason,
        search,
        reserved: [0; 3],
        cn0_est_dbhz: if cn0_est_dbhz.is_finite() {
            cn0_est_dbhz
        } else {
            0.0
        },
        duration_s: if duration_s.is_finite() {
            duration_s
        } else {
            0.0
        },
    })
}
