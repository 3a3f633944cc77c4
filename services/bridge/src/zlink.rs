//! The link over Zenoh (feature `zenoh`): one peer-mode session per end, TCP only, no
//! multicast or gossip scouting (an end reaches exactly the endpoints it is given: in the
//! tests `tcp/127.0.0.1:<port>` and nothing else).
//!
//! Every put is reliable with `CongestionControl::Block` (Zenoh's default drops under
//! congestion; lockstep must never lose a message) at one priority (`Data`), so the frames
//! of one end travel one queue in the order they were put whatever their key. One
//! subscriber on `navbox/<link>/**` (remote publications only) takes them in arrival order
//! into a bounded FIFO: a full FIFO holds Zenoh's receiving task, which holds the sender's
//! puts (back-pressure, not loss).

use crate::config::Resolved;
use crate::link::{Frame, LinkError, LinkPair, LinkRx, LinkTx};
use crate::wire::{all_keys, control_key, topic_key};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;
use zenoh::Wait;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Locality, Sample};

/// Frames held between Zenoh and the inbound loop.
const FIFO: usize = 4096;

pub struct ZTx {
    // Kept for the publishers' lifetime; closed when the last half is dropped.
    _session: zenoh::Session,
    publishers: BTreeMap<String, Publisher<'static>>,
}

pub struct ZRx {
    _session: zenoh::Session,
    sub: Subscriber<FifoChannelHandler<Sample>>,
}

fn open_err(what: &str) -> impl Fn(zenoh::Error) -> LinkError + '_ {
    move |e| LinkError::Open(format!("{what}: {e}"))
}

/// The Zenoh configuration of an end: peer mode, its endpoints, no scouting.
pub fn config(res: &Resolved) -> Result<zenoh::Config, LinkError> {
    let mut c = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| LinkError::Open(format!("zenoh config {k} = {v}: {e}")))
    };
    set(&mut c, "mode", r#""peer""#)?;
    set(&mut c, "listen/endpoints", &json(&res.cfg.listen))?;
    set(&mut c, "connect/endpoints", &json(&res.cfg.connect))?;
    // A peer that is not up yet is retried in the background, quickly (the ready timeout
    // bounds the whole wait). Not `connect/timeout_ms = 0`: that tries once and gives up.
    set(&mut c, "connect/exit_on_failure", "false")?;
    set(
        &mut c,
        "connect/retry",
        "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}",
    )?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    Ok(c)
}

/// Open the session, declare a publisher per outbound key and the control key, and the one
/// subscriber.
pub fn open(res: &Resolved) -> Result<LinkPair, LinkError> {
    let session = zenoh::open(config(res)?)
        .wait()
        .map_err(open_err("zenoh session"))?;
    let link = &res.cfg.link;
    let mut keys: Vec<String> = res
        .plan
        .outbound
        .iter()
        .map(|b| topic_key(link, *b))
        .collect();
    keys.push(control_key(link));
    let mut publishers = BTreeMap::new();
    for k in keys {
        let p = session
            .declare_publisher(k.clone())
            .congestion_control(CongestionControl::Block)
            .priority(Priority::Data)
            .wait()
            .map_err(open_err(&k))?;
        publishers.insert(k, p);
    }
    let sub = session
        .declare_subscriber(all_keys(link))
        .allowed_origin(Locality::Remote)
        .with(FifoChannel::new(FIFO))
        .wait()
        .map_err(open_err("subscriber"))?;
    Ok((
        Arc::new(ZTx {
            _session: session.clone(),
            publishers,
        }),
        Box::new(ZRx {
            _session: session,
            sub,
        }),
    ))
}

impl LinkTx for ZTx {
    fn put(&self, key: &str, bytes: Vec<u8>) -> Result<(), LinkError> {
        let p = self.publishers.get(key).ok_or_else(|| LinkError::Put {
            key: key.to_string(),
            detail: "no publisher declared for this key".into(),
        })?;
        p.put(bytes).wait().map_err(|e| LinkError::Put {
            key: key.to_string(),
            detail: e.to_string(),
        })
    }
}

impl LinkRx for ZRx {
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Frame>, LinkError> {
        let got = if timeout.is_zero() {
            self.sub.try_recv()
        } else {
            self.sub.recv_timeout(timeout)
        };
        match got {
            Ok(Some(s)) => Ok(Some((
                s.key_expr().as_str().to_string(),
                s.payload().to_bytes().into_owned(),
            ))),
            Ok(None) => Ok(None),
            Err(e) => Err(LinkError::Recv(e.to_string())),
        }
    }
}
