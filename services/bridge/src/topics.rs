//! Which topics a bridge end carries, and which way.
//!
//! A run has members (the three processes). One bridge end sits in one iceoryx2 domain with
//! the members that run there (`local`); it stands in, in that domain, for the others
//! (`stood_for`, the members behind the bridge). It carries out of its domain what a local
//! member produces and a member behind the bridge consumes, and into its domain the reverse,
//! plus the progress watermark of every member both ways (cheap, and it lets every end see
//! every member's drain, which is when a bridge end may exit) and any topic chosen on top
//! (`--topics`, e.g. `nav_solution` or `health` for a monitor on the other host).

use navbox_protocol::{SourceId, TopicId, progress_topic};
use serde::{Deserialize, Serialize};

/// A topic the bridge can carry: a data topic, or a process's progress watermark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Bridged {
    Data(TopicId),
    Progress(SourceId),
}

/// The processes with a progress watermark (every member kind but the launcher).
pub const PROCESSES: [SourceId; 3] = [
    SourceId::ImuFrontend,
    SourceId::GnssReceiver,
    SourceId::NavComputer,
];

/// A topic or process name that is not one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SelectError {
    #[error("unknown topic `{0}`: use one of {known}", known = Bridged::all_keys().join(", "))]
    UnknownTopic(String),
    #[error("unknown process `{0}`: use imu-frontend, gnss-receiver or nav-computer")]
    UnknownProcess(String),
    #[error("`{0}` is local and behind the bridge at once: a process runs in one domain")]
    Both(String),
    #[error("no process is local to this bridge end: it would bridge nothing of its own")]
    NoLocal,
    #[error("no process is behind this bridge end: every member is local")]
    NoneBehind,
}

impl Bridged {
    /// Every topic: the data topics, then the progress watermarks.
    pub fn all() -> Vec<Bridged> {
        let mut v: Vec<Bridged> = TopicId::ALL.iter().map(|t| Bridged::Data(*t)).collect();
        v.extend(PROCESSES.iter().map(|p| Bridged::Progress(*p)));
        v
    }

    fn all_keys() -> Vec<&'static str> {
        Self::all().into_iter().map(Bridged::key).collect()
    }

    /// The short name: the recordings' key (`imu`, `progress_nav`), the last segment of the
    /// Zenoh key expression.
    pub fn key(self) -> &'static str {
        match self {
            Bridged::Data(t) => t.key(),
            Bridged::Progress(p) => progress_topic(p).map_or("progress_launcher", |t| t.key),
        }
    }

    pub fn parse(key: &str) -> Result<Bridged, SelectError> {
        Self::all()
            .into_iter()
            .find(|b| b.key() == key)
            .ok_or_else(|| SelectError::UnknownTopic(key.to_string()))
    }

    /// The one producer (`None`: every process publishes it, the health topic).
    pub fn producer(self) -> Option<SourceId> {
        match self {
            Bridged::Data(t) => t.producer(),
            Bridged::Progress(p) => Some(p),
        }
    }

    /// The members that read it: a data topic's consumers; a watermark's readers, the
    /// producer's neighbours (see [`neighbours`]).
    pub fn consumers(self) -> Vec<SourceId> {
        match self {
            Bridged::Data(t) => t.consumers().to_vec(),
            Bridged::Progress(p) => neighbours(p),
        }
    }
}

/// The processes that read `p`'s watermark: the producers of what `p` reads (flow control)
/// and the consumers of what `p` writes (lockstep gating), as the runtime's carrier
/// subscribes them.
pub fn neighbours(p: SourceId) -> Vec<SourceId> {
    let mut v = Vec::new();
    for t in TopicId::ALL {
        if t.consumers().contains(&p)
            && let Some(q) = t.producer()
            && q != p
            && !v.contains(&q)
        {
            v.push(q);
        }
        if t.producer() == Some(p) {
            for c in t.consumers() {
                if *c != p && !v.contains(c) {
                    v.push(*c);
                }
            }
        }
    }
    v.sort();
    v
}

pub fn parse_process(name: &str) -> Result<SourceId, SelectError> {
    PROCESSES
        .into_iter()
        .find(|p| p.process_name() == name)
        .ok_or_else(|| SelectError::UnknownProcess(name.to_string()))
}

/// What one bridge end carries: out of its domain onto the link, and in from the link.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Plan {
    pub local: Vec<SourceId>,
    pub stood_for: Vec<SourceId>,
    pub outbound: Vec<Bridged>,
    pub inbound: Vec<Bridged>,
}

impl Plan {
    /// The plan for an end with `local` members in a run of `members`, with `extra` topics
    /// carried on top of what the members behind the bridge need.
    pub fn new(
        members: &[SourceId],
        local: &[SourceId],
        extra: &[Bridged],
    ) -> Result<Plan, SelectError> {
        let mut local_v: Vec<SourceId> = Vec::new();
        for p in local {
            if !members.contains(p) || *p == SourceId::Launcher {
                return Err(SelectError::UnknownProcess(p.process_name().to_string()));
            }
            if !local_v.contains(p) {
                local_v.push(*p);
            }
        }
        if local_v.is_empty() {
            return Err(SelectError::NoLocal);
        }
        let mut stood_for: Vec<SourceId> = members
            .iter()
            .copied()
            .filter(|m| !local_v.contains(m) && *m != SourceId::Launcher)
            .collect();
        stood_for.sort();
        stood_for.dedup();
        if stood_for.is_empty() {
            return Err(SelectError::NoneBehind);
        }
        local_v.sort();
        let side = |from: &[SourceId], to: &[SourceId]| -> Vec<Bridged> {
            Bridged::all()
                .into_iter()
                .filter(|b| {
                    let produced_here = match b.producer() {
                        Some(p) => from.contains(&p),
                        None => true,
                    };
                    let needed = match b {
                        Bridged::Progress(_) => true,
                        Bridged::Data(_) => b.consumers().iter().any(|c| to.contains(c)),
                    };
                    produced_here && (needed || extra.contains(b))
                })
                .collect()
        };
        Ok(Plan {
            outbound: side(&local_v, &stood_for),
            inbound: side(&stood_for, &local_v),
            local: local_v,
            stood_for,
        })
    }

    /// The local members a message of `b` coming in must wake (its readers in this domain).
    pub fn wake_for(&self, b: Bridged) -> Vec<SourceId> {
        b.consumers()
            .into_iter()
            .filter(|c| self.local.contains(c))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use SourceId::{GnssReceiver as Gnss, ImuFrontend as Imu, NavComputer as Nav};

    const ALL3: [SourceId; 3] = [Imu, Gnss, Nav];

    fn keys(v: &[Bridged]) -> Vec<&'static str> {
        v.iter().map(|b| b.key()).collect()
    }

    #[test]
    fn every_key_parses_back_and_unknown_ones_are_named() {
        for b in Bridged::all() {
            assert_eq!(Bridged::parse(b.key()), Ok(b));
        }
        let e = Bridged::parse("imu2").unwrap_err();
        assert!(e.to_string().contains("`imu2`") && e.to_string().contains("progress_nav"));
        assert_eq!(parse_process("nav-computer"), Ok(Nav));
        assert!(parse_process("navbox").is_err());
    }

    #[test]
    fn neighbours_are_what_the_carrier_subscribes() {
        assert_eq!(neighbours(Imu), vec![Nav]);
        assert_eq!(neighbours(Gnss), vec![Nav]);
        assert_eq!(neighbours(Nav), vec![Imu, Gnss]);
    }

    #[test]
    fn the_nav_computer_behind_a_bridge() {
        // The end beside the IMU front-end and the receiver.
        let a = Plan::new(&ALL3, &[Imu, Gnss], &[]).unwrap();
        assert_eq!(a.stood_for, vec![Nav]);
        assert_eq!(
            keys(&a.outbound),
            [
                "imu",
                "gnss_pvt",
                "gnss_observables",
                "progress_imu",
                "progress_gnss"
            ]
        );
        assert_eq!(keys(&a.inbound), ["aiding", "progress_nav"]);
        // The end beside the nav computer: the mirror image.
        let b = Plan::new(&ALL3, &[Nav], &[]).unwrap();
        assert_eq!(b.stood_for, vec![Imu, Gnss]);
        assert_eq!(keys(&b.outbound), keys(&a.inbound));
        assert_eq!(keys(&b.inbound), keys(&a.outbound));
        assert_eq!(b.wake_for(Bridged::Data(TopicId::Imu)), vec![Nav]);
        assert_eq!(a.wake_for(Bridged::Progress(Nav)), vec![Imu, Gnss]);
        assert_eq!(a.wake_for(Bridged::Data(TopicId::Aiding)), vec![Gnss]);
    }

    #[test]
    fn chosen_topics_go_the_way_of_their_producer_and_health_both_ways() {
        let extra = [
            Bridged::Data(TopicId::NavSolution),
            Bridged::Data(TopicId::Health),
        ];
        let b = Plan::new(&ALL3, &[Nav], &extra).unwrap();
        assert!(b.outbound.contains(&extra[0]) && !b.inbound.contains(&extra[0]));
        assert!(b.outbound.contains(&extra[1]) && b.inbound.contains(&extra[1]));
    }

    #[test]
    fn a_plan_needs_something_local_and_something_behind() {
        assert_eq!(Plan::new(&ALL3, &[], &[]), Err(SelectError::NoLocal));
        assert_eq!(Plan::new(&ALL3, &ALL3, &[]), Err(SelectError::NoneBehind));
        assert!(Plan::new(&[Imu, Nav], &[Gnss], &[]).is_err());
        // Two members only (no receiver): the IMU link alone.
        let p = Plan::new(&[Imu, Nav], &[Imu], &[]).unwrap();
        assert_eq!(keys(&p.outbound), ["imu", "progress_imu"]);
        assert_eq!(keys(&p.inbound), ["progress_nav"]);
    }
}
