//! The whole bridge loop between two iceoryx2 domains over the in-memory link: no Zenoh,
//! so these run in CI (`cargo test --workspace`).

mod support;

use navbox_bridge::link::MemHub;
use navbox_protocol::{Header, IMU, ImuSample, PROGRESS_IMU, PROGRESS_NAV, Progress, SourceId};
use navbox_runtime::transport::{Endpoint, PeerState};
use std::sync::Arc;
use std::time::{Duration, Instant};
use support::{End, clean, config, link_name};

const MEMBERS: [&str; 2] = ["imu-frontend", "nav-computer"];
const SEC: Duration = Duration::from_secs(1);

fn imu(t_ms: u64) -> ImuSample {
    ImuSample {
        header: Header {
            t_valid_ns: t_ms * 1_000_000,
            ..Default::default()
        },
        delta_angle_body_rad: [t_ms as f64 * 1e-6, -1e-7, 3e-9],
        ..Default::default()
    }
}

fn progress(t_ns: u64, done: bool) -> Progress {
    Progress {
        completed_through_ns: t_ns,
        outputs_complete: done as u32,
        inputs_drained: done as u32,
        ..Default::default()
    }
}

/// A frame stream through the bridge is the stream beside the producer: same messages,
/// same headers, in order, the watermark after the data it covers, the consumer woken;
/// the members behind the bridge look alive to the local processes; both ends finish
/// once everybody has drained, with nothing lost and nothing left in /dev/shm.
#[test]
fn messages_cross_unchanged_in_order_and_both_ends_finish_on_the_drain() {
    let doms = support::Domains::new();
    let (da, db) = (&doms.0, &doms.1);
    let link = link_name("mem");
    let hub = MemHub::default();
    let (ta, ra) = hub.end();
    let (tb, rb) = hub.end();
    let a = End::start(
        config("host-a", &link, da, &["imu-frontend"], &MEMBERS),
        Arc::new(ta),
        Box::new(ra),
    );
    let b = End::start(
        config("host-b", &link, db, &["nav-computer"], &MEMBERS),
        Arc::new(tb),
        Box::new(rb),
    );
    a.wait_ready(10 * SEC);
    b.wait_ready(10 * SEC);

    // The IMU front-end in domain A, the nav computer in domain B.
    let ep_imu = Endpoint::new(da, SourceId::ImuFrontend).unwrap();
    let mut imu_pub = ep_imu.publisher(&IMU, &[SourceId::NavComputer]).unwrap();
    let mut imu_prog = ep_imu
        .publisher(&PROGRESS_IMU, &[SourceId::NavComputer])
        .unwrap();
    let mut nav_prog_in = ep_imu.subscriber(&PROGRESS_NAV).unwrap();
    let ep_nav = Endpoint::new(db, SourceId::NavComputer).unwrap();
    let mut imu_sub = ep_nav.subscriber(&IMU).unwrap();
    let mut imu_prog_in = ep_nav.subscriber(&PROGRESS_IMU).unwrap();
    let mut nav_prog = ep_nav
        .publisher(&PROGRESS_NAV, &[SourceId::ImuFrontend])
        .unwrap();
    // Each side sees the other's process alive: the bridge's nodes stand for it.
    assert_eq!(
        ep_nav.peer_state(SourceId::ImuFrontend).unwrap().0,
        PeerState::Alive
    );
    assert_eq!(
        ep_imu.peer_state(SourceId::NavComputer).unwrap().0,
        PeerState::Alive
    );

    let mut sent = Vec::new();
    for k in 1..=300u64 {
        sent.push(imu_pub.publish(&imu(k)).unwrap());
        if k.is_multiple_of(100) {
            imu_prog.publish(&progress(k * 1_000_000, false)).unwrap();
            imu_prog.notify().unwrap();
        }
    }
    imu_pub.notify().unwrap();

    // The nav computer is woken, and whenever it sees a watermark the data it covers is
    // already there.
    let mut got: Vec<ImuSample> = Vec::new();
    let mut woken = false;
    let by = Instant::now() + 10 * SEC;
    while got.len() < sent.len() && Instant::now() < by {
        woken |= ep_nav.wait(Duration::from_millis(50)).unwrap();
        while let Some(p) = imu_prog_in.try_recv().unwrap() {
            let covered = p.msg.completed_through_ns;
            while let Some(r) = imu_sub.try_recv().unwrap() {
                got.push(r.msg);
            }
            let have = got.last().map_or(0, |m| m.header.t_valid_ns);
            assert!(
                have >= covered,
                "watermark {covered} before its data ({have})"
            );
        }
        while let Some(r) = imu_sub.try_recv().unwrap() {
            got.push(r.msg);
        }
    }
    assert!(woken, "the nav computer was never woken");
    assert_eq!(got, sent, "the stream differs from what was published");
    assert_eq!(imu_sub.stats().seq_gaps, 0);
    assert_eq!(imu_sub.stats().rejected, 0);

    // The drain: both announce it, each end sees both, both finish.
    imu_prog
        .publish(&progress(Progress::FINISHED, true))
        .unwrap();
    imu_prog.notify().unwrap();
    nav_prog
        .publish(&progress(Progress::FINISHED, true))
        .unwrap();
    nav_prog.notify().unwrap();
    let (ra, rb) = (a.finish(10 * SEC), b.finish(10 * SEC));
    for r in [&ra, &rb] {
        assert_eq!(r.outcome, "completed", "{r:#?}");
        assert!(r.error.is_none());
    }
    let imu_in = &rb.inbound["imu"];
    assert_eq!(
        (
            imu_in.counts.frames,
            imu_in.counts.seq_gaps,
            imu_in.counts.late
        ),
        (300, 0, 0)
    );
    assert_eq!(imu_in.republished, 300);
    assert_eq!(imu_in.counts.decode_failures, 0);
    assert_eq!(ra.outbound["imu"].frames_sent, 300);
    assert_eq!(ra.outbound["imu"].local.seq_gaps, 0);
    assert!(ra.outbound["imu"].local_hop_us.count == 300);
    assert_eq!(rb.inbound["progress_imu"].counts.frames, 4);
    assert_eq!(ra.inbound["progress_nav"].counts.frames, 1);
    // The nav computer's watermark reached domain A.
    assert!(nav_prog_in.try_recv().unwrap().is_some());
    // One machine: one clock, said so; the ping exchange ran both ways.
    let peer = &rb.peers["host-a"];
    assert!(peer.same_boot_id, "{peer:#?}");
    assert!(peer.alignment.starts_with("same clock"));
    assert!(peer.offset.samples > 0 && peer.pings_answered > 0);
    assert!(peer.offset.best.unwrap().offset_ns.unsigned_abs() < 1_000_000);
    assert_eq!((peer.link.gaps, peer.link.reordered), (0, 0));
    assert!(rb.latency_alignment.contains("host-a: same clock"));
    assert_eq!(imu_in.bridge_hop_us.count, 300);
    drop((imu_pub, imu_prog, nav_prog_in, ep_imu));
    drop((imu_sub, imu_prog_in, nav_prog, ep_nav));
    clean(da);
    clean(db);
}

/// An end that goes silent (its process killed, the link cut) fails the other one within
/// the peer timeout, named with the processes it stood for; a frame that does not decode
/// is counted on its topic, not taken for a message.
#[test]
fn a_silent_end_is_named_and_garbage_is_counted() {
    let doms = support::Domains::new();
    let (da, db) = (&doms.0, &doms.1);
    let link = link_name("cut");
    let hub = MemHub::default();
    let (ta, ra) = hub.end();
    let (tb, rb) = hub.end();
    let (tx_garbage, _rx_unused) = hub.end();
    let quick = |mut r: navbox_bridge::config::Resolved| {
        r.peer_timeout = SEC;
        r
    };
    let a = End::start(
        quick(config("host-a", &link, da, &["imu-frontend"], &MEMBERS)),
        Arc::new(ta),
        Box::new(ra),
    );
    let b = End::start(
        quick(config("host-b", &link, db, &["nav-computer"], &MEMBERS)),
        Arc::new(tb),
        Box::new(rb),
    );
    a.wait_ready(10 * SEC);
    b.wait_ready(10 * SEC);
    use navbox_bridge::link::LinkTx;
    tx_garbage
        .put(&format!("navbox/{link}/imu"), vec![1, 0xff, 0xff, 0xff])
        .unwrap();
    std::thread::sleep(Duration::from_millis(200));
    hub.cut(1);
    let t0 = Instant::now();
    let ra = a.finish(5 * SEC);
    let waited = t0.elapsed();
    assert_eq!(ra.outcome, "failed");
    let e = ra.error.clone().unwrap();
    assert!(
        e.contains("bridge end `host-b` (the side of nav-computer) not heard"),
        "{e}"
    );
    assert!(waited < Duration::from_secs(3), "{waited:?}");
    let rb = b.finish(5 * SEC);
    assert_eq!(rb.outcome, "failed");
    assert!(
        rb.error
            .unwrap()
            .contains("`host-a` (the side of imu-frontend)")
    );
    assert_eq!(rb.inbound["imu"].counts.decode_failures, 1);
    assert_eq!(rb.inbound["imu"].counts.frames, 0);
    clean(da);
    clean(db);
}
