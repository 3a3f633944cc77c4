//! The bridge loop over real Zenoh on loopback (feature `zenoh`):
//! `cargo test --release -p navbox-bridge --features zenoh`. Every session listens and
//! connects on 127.0.0.1 only, multicast and gossip scouting off.
#![cfg(feature = "zenoh")]

mod support;

use navbox_protocol::{Header, IMU, ImuSample, PROGRESS_IMU, PROGRESS_NAV, Progress, SourceId};
use navbox_runtime::transport::{Domain, Endpoint};
use std::time::{Duration, Instant};
use support::{End, clean, link_name};

const SEC: Duration = Duration::from_secs(1);

/// A free port on 127.0.0.1 (bound and released; the listener takes it right after).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}

fn end(
    name: &str,
    link: &str,
    d: &Domain,
    local: &str,
    listen: Option<u16>,
    connect: Option<u16>,
) -> End {
    let mut cfg = support::config(name, link, d, &[local], &["imu-frontend", "nav-computer"]);
    cfg.cfg.listen = listen
        .map(|p| format!("tcp/127.0.0.1:{p}"))
        .into_iter()
        .collect();
    cfg.cfg.connect = connect
        .map(|p| format!("tcp/127.0.0.1:{p}"))
        .into_iter()
        .collect();
    let res = cfg.cfg.clone().resolve().unwrap();
    let (tx, rx) = navbox_bridge::zlink::open(&res).unwrap();
    End::start(res, tx, rx)
}

/// 2000 IMU samples and their watermarks through a Zenoh bridge pair on loopback: the same
/// stream on the other side, nothing lost, the watermark never before its data, latency
/// figures aligned on the one clock of this machine.
#[test]
fn a_stream_crosses_zenoh_on_loopback_unchanged() {
    let doms = support::Domains::new();
    let (da, db) = (&doms.0, &doms.1);
    let link = link_name("zl");
    let port = free_port();
    let a = end("host-a", &link, da, "imu-frontend", Some(port), None);
    let b = end("host-b", &link, db, "nav-computer", None, Some(port));
    a.wait_ready(20 * SEC);
    b.wait_ready(20 * SEC);
    let ep_imu = Endpoint::new(da, SourceId::ImuFrontend).unwrap();
    let mut imu_pub = ep_imu.publisher(&IMU, &[SourceId::NavComputer]).unwrap();
    let mut imu_prog = ep_imu
        .publisher(&PROGRESS_IMU, &[SourceId::NavComputer])
        .unwrap();
    let ep_nav = Endpoint::new(db, SourceId::NavComputer).unwrap();
    let mut imu_sub = ep_nav.subscriber(&IMU).unwrap();
    let mut prog_sub = ep_nav.subscriber(&PROGRESS_IMU).unwrap();
    let mut nav_prog = ep_nav
        .publisher(&PROGRESS_NAV, &[SourceId::ImuFrontend])
        .unwrap();
    let mut sent = Vec::new();
    let mut got = Vec::new();
    let n = 2000u64;
    let by = Instant::now() + 30 * SEC;
    let mut k = 1u64;
    // Never more than 500 in flight (the subscriber holds 1024): lockstep's flow control.
    while (got.len() as u64) < n && Instant::now() < by {
        while k <= n && k - 1 < got.len() as u64 + 500 {
            let mut m = ImuSample {
                header: Header {
                    t_valid_ns: k * 1_000_000,
                    ..Default::default()
                },
                ..Default::default()
            };
            m.delta_velocity_body_mps = [k as f64, 0.5, -0.25];
            sent.push(imu_pub.publish(&m).unwrap());
            if k.is_multiple_of(100) {
                imu_prog
                    .publish(&Progress {
                        completed_through_ns: k * 1_000_000,
                        ..Default::default()
                    })
                    .unwrap();
                imu_prog.notify().unwrap();
            }
            k += 1;
        }
        imu_pub.notify().unwrap();
        ep_nav.wait(Duration::from_millis(20)).unwrap();
        while let Some(p) = prog_sub.try_recv().unwrap() {
            while let Some(r) = imu_sub.try_recv().unwrap() {
                got.push(r.msg);
            }
            let have = got.last().map_or(0, |m: &ImuSample| m.header.t_valid_ns);
            assert!(have >= p.msg.completed_through_ns);
        }
        while let Some(r) = imu_sub.try_recv().unwrap() {
            got.push(r.msg);
        }
    }
    assert_eq!(got.len(), sent.len());
    assert!(got == sent, "the stream differs from what was published");
    let done = Progress {
        completed_through_ns: Progress::FINISHED,
        outputs_complete: 1,
        inputs_drained: 1,
        ..Default::default()
    };
    imu_prog.publish(&done).unwrap();
    imu_prog.notify().unwrap();
    nav_prog.publish(&done).unwrap();
    nav_prog.notify().unwrap();
    let (ra, rb) = (a.finish(10 * SEC), b.finish(10 * SEC));
    assert_eq!(
        (ra.outcome.as_str(), rb.outcome.as_str()),
        ("completed", "completed")
    );
    let i = &rb.inbound["imu"];
    assert_eq!(
        (i.counts.frames, i.counts.seq_gaps, i.counts.late),
        (n, 0, 0)
    );
    let peer = &rb.peers["host-a"];
    assert!(peer.same_boot_id && peer.offset.samples > 0);
    assert_eq!((peer.link.gaps, peer.link.reordered), (0, 0));
    eprintln!(
        "loopback zenoh: bridge hop p50 {:.0} us p99 {:.0} us; end to end p50 {:.0} us p99 {:.0} us; \
         ping rtt min {} ns",
        i.bridge_hop_us.p50_us,
        i.bridge_hop_us.p99_us,
        i.end_to_end_us.p50_us,
        i.end_to_end_us.p99_us,
        peer.offset.best.map_or(0, |b| b.rtt_ns)
    );
    drop((
        imu_pub, imu_prog, imu_sub, prog_sub, nav_prog, ep_imu, ep_nav,
    ));
    clean(da);
    clean(db);
}

/// An end that never finds its peer fails after the ready timeout, naming what it waited
/// for (no hang).
#[test]
fn an_end_without_a_peer_fails_naming_what_it_waited_for() {
    let doms = support::Domains::new();
    let d = &doms.0;
    let link = link_name("alone");
    let mut cfg = support::config(
        "host-a",
        &link,
        d,
        &["imu-frontend"],
        &["imu-frontend", "nav-computer"],
    );
    cfg.cfg.listen = vec![format!("tcp/127.0.0.1:{}", free_port())];
    cfg.cfg.ready_timeout_s = 1.0;
    let res = cfg.cfg.clone().resolve().unwrap();
    let (tx, rx) = navbox_bridge::zlink::open(&res).unwrap();
    let t0 = Instant::now();
    let r = End::start(res, tx, rx).finish(10 * SEC);
    assert!(t0.elapsed() < 5 * SEC);
    assert_eq!(r.outcome, "failed");
    assert!(
        r.error
            .unwrap()
            .contains("no bridge end for nav-computer within 1 s")
    );
    clean(d);
}
