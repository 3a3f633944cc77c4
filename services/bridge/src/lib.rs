//! `navbox-bridge`: chosen navbox topics carried between iceoryx2 domains (one per host)
//! over Zenoh, so the three processes can run on different hosts.
//!
//! What the consumer on the other host sees is the stream a subscriber beside the producer
//! sees: the same message types (postcard on the wire, [`wire`]), the same headers (sequence
//! number, time of validity, publish time, source, publisher epoch), woken as the producer
//! wakes its readers. Gaps and late messages are counted per topic ([`seq`]); the ends ping
//! each other for liveness and for the offset between their monotonic clocks ([`offset`]).
//!
//! Everything but the Zenoh link itself builds without the `zenoh` feature (off by
//! default: see this crate's Cargo.toml), including the whole bridge loop, tested between
//! two iceoryx2 domains over an in-memory link ([`link::MemHub`]).

pub mod bridge;
pub mod cli;
pub mod config;
pub mod latency;
pub mod link;
pub mod local;
pub mod offset;
pub mod seq;
pub mod topics;
pub mod wire;
#[cfg(feature = "zenoh")]
pub mod zlink;

/// Whether this build has the Zenoh transport (feature `zenoh`): the launcher refuses a
/// run behind a bridge up front without it.
pub const ZENOH: bool = cfg!(feature = "zenoh");

/// The message of a binary built without the Zenoh transport.
pub const NO_ZENOH: &str = "navbox-bridge was built without its Zenoh transport (cargo \
    feature `zenoh`, off by default to keep zenoh out of the workspace build): rebuild with \
    `cargo build --release -p navbox --bins --features zenoh` (navbox bridge, navbox run \
    --behind-bridge) or `cargo build --release -p navbox-bridge --features zenoh`";
