//! What crosses the link: one postcard-encoded [`Envelope`] per Zenoh sample.
//!
//! The message itself is carried whole, header included (`seq`, `t_valid_ns`,
//! `t_pub_mono_ns`, `source_id`, `seq_epoch` unchanged: the receiving end republishes it
//! as it was published). The envelope adds what the bridge needs for itself: the sending
//! end's host id, a per-sender link sequence number over all its frames (a lost or
//! reordered frame on the link is counted, whatever its topic), and the sending end's
//! `CLOCK_MONOTONIC` when it handed the frame to the link (latency across the bridge).
//!
//! Key expressions: `navbox/<link>/<topic key>` for messages (`navbox/run1/imu`,
//! `navbox/run1/progress_nav`) and `navbox/<link>/_bridge` for the ends' ping exchange.
//! Every end subscribes `navbox/<link>/**` (one subscriber, so frames are taken in the order
//! they arrived across topics: a watermark never overtakes the data it covers).

use crate::topics::Bridged;
use navbox_protocol::{Msg, Progress, SourceId};
use serde::{Deserialize, Serialize};

/// Bumped on any change of [`Envelope`] or of a message layout; an end refuses other
/// versions (counted as decode failures, named in the log).
pub const WIRE_VERSION: u16 = 1;

/// A message as carried.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[allow(clippy::large_enum_variant)]
pub enum Payload {
    Data(Msg),
    Progress { of: SourceId, p: Progress },
}

impl Payload {
    pub fn bridged(&self) -> Bridged {
        match self {
            Payload::Data(m) => Bridged::Data(m.topic()),
            Payload::Progress { of, .. } => Bridged::Progress(*of),
        }
    }
    pub fn header(&self) -> &navbox_protocol::Header {
        match self {
            Payload::Data(m) => m.header(),
            Payload::Progress { p, .. } => &p.header,
        }
    }
}

/// The ends' own traffic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Control {
    /// Sent every 100 ms (the bridge loop's `PING_PERIOD`): the sender's name, its boot id
    /// (equal boot ids: one machine, one `CLOCK_MONOTONIC`), the members it has local, and
    /// `t1`.
    Ping {
        name: String,
        boot_id: String,
        local: Vec<SourceId>,
        id: u64,
        t1_mono_ns: u64,
    },
    /// The answer to `to`'s ping `id`: `t2` when it was received, `t3` when answered.
    Pong {
        to: u64,
        id: u64,
        t1_mono_ns: u64,
        t2_mono_ns: u64,
        t3_mono_ns: u64,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(clippy::large_enum_variant)]
pub enum Body {
    Msg(Payload),
    Control(Control),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Envelope {
    pub version: u16,
    pub host_id: u64,
    pub link_seq: u64,
    pub t_send_mono_ns: u64,
    pub body: Body,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("undecodable frame ({len} bytes): {detail}")]
    Decode { len: usize, detail: String },
    #[error(
        "frame of wire version {got}, this end speaks {WIRE_VERSION}: build both ends from one tree"
    )]
    Version { got: u16 },
    #[error("cannot encode a frame: {0}")]
    Encode(String),
    #[error("invalid link name `{0}`: use 1-64 characters of [a-z0-9_-]")]
    BadLink(String),
}

pub fn encode(e: &Envelope) -> Result<Vec<u8>, WireError> {
    postcard::to_allocvec(e).map_err(|x| WireError::Encode(x.to_string()))
}

pub fn decode(bytes: &[u8]) -> Result<Envelope, WireError> {
    // The version comes first (a varint): read it alone, so a frame of another version is
    // named as such rather than as garbage.
    let (version, _) = postcard::take_from_bytes::<u16>(bytes).map_err(|x| WireError::Decode {
        len: bytes.len(),
        detail: x.to_string(),
    })?;
    if version != WIRE_VERSION {
        return Err(WireError::Version { got: version });
    }
    postcard::from_bytes(bytes).map_err(|x| WireError::Decode {
        len: bytes.len(),
        detail: x.to_string(),
    })
}

pub fn check_link(link: &str) -> Result<(), WireError> {
    let ok = !link.is_empty()
        && link.len() <= 64
        && link
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(WireError::BadLink(link.to_string()))
    }
}

/// `navbox/<link>/<key>` of a topic.
pub fn topic_key(link: &str, b: Bridged) -> String {
    format!("navbox/{link}/{}", b.key())
}

/// `navbox/<link>/_bridge`: the ping exchange.
pub fn control_key(link: &str) -> String {
    format!("navbox/{link}/_bridge")
}

/// What every end subscribes.
pub fn all_keys(link: &str) -> String {
    format!("navbox/{link}/**")
}

/// The topic a key expression of `link` names (`None`: the control key or another link's).
pub fn key_topic(link: &str, key: &str) -> Option<Bridged> {
    let rest = key
        .strip_prefix("navbox/")?
        .strip_prefix(link)?
        .strip_prefix('/')?;
    Bridged::parse(rest).ok()
}

/// A stable id for a host name (FNV-1a, 64 bit): in every frame, cheaper than the name.
pub fn host_id(name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_protocol::{Header, ImuSample, TopicId};

    fn imu(seq: u64) -> Envelope {
        let m = ImuSample {
            header: Header {
                seq,
                t_valid_ns: 1_000_000 * seq,
                t_pub_mono_ns: 42 + seq,
                source_id: SourceId::ImuFrontend as u32,
                seq_epoch: 7,
            },
            delta_angle_body_rad: [1e-6, -2e-6, f64::MIN_POSITIVE],
            ..Default::default()
        };
        Envelope {
            version: WIRE_VERSION,
            host_id: host_id("a"),
            link_seq: seq,
            t_send_mono_ns: 99,
            body: Body::Msg(Payload::Data(Msg::Imu(m))),
        }
    }

    #[test]
    fn a_frame_round_trips_bit_for_bit_header_included() {
        let e = imu(5);
        let back = decode(&encode(&e).unwrap()).unwrap();
        assert_eq!(back, e);
        let Body::Msg(p) = back.body else { panic!() };
        assert_eq!(p.bridged(), Bridged::Data(TopicId::Imu));
        assert_eq!(p.header().t_pub_mono_ns, 47);
        let ping = Envelope {
            body: Body::Control(Control::Ping {
                name: "host-a".into(),
                boot_id: "b".into(),
                local: vec![SourceId::NavComputer],
                id: 3,
                t1_mono_ns: 10,
            }),
            ..imu(0)
        };
        assert_eq!(decode(&encode(&ping).unwrap()).unwrap(), ping);
    }

    #[test]
    fn garbage_truncation_and_other_versions_are_errors_not_panics() {
        let bytes = encode(&imu(1)).unwrap();
        for n in 0..bytes.len() {
            assert!(decode(&bytes[..n]).is_err(), "truncated to {n}");
        }
        assert!(matches!(decode(&[0xff; 3]), Err(WireError::Decode { .. })));
        let mut other = imu(1);
        other.version = WIRE_VERSION + 1;
        let e = decode(&encode(&other).unwrap()).unwrap_err();
        assert_eq!(
            e,
            WireError::Version {
                got: WIRE_VERSION + 1
            }
        );
        assert!(e.to_string().contains("one tree"));
    }

    #[test]
    fn key_expressions_name_the_link_and_the_topic() {
        let b = Bridged::Progress(SourceId::NavComputer);
        assert_eq!(topic_key("run1", b), "navbox/run1/progress_nav");
        assert_eq!(key_topic("run1", "navbox/run1/progress_nav"), Some(b));
        assert_eq!(key_topic("run1", "navbox/run2/progress_nav"), None);
        assert_eq!(key_topic("run1", &control_key("run1")), None);
        assert_eq!(all_keys("run1"), "navbox/run1/**");
        assert!(check_link("run-1_a").is_ok());
        for bad in ["", "Run", "a/b", "a*", &"x".repeat(65)] {
            assert!(check_link(bad).is_err(), "{bad:?}");
        }
        assert_ne!(host_id("a"), host_id("b"));
    }
}
