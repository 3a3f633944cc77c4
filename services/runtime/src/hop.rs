//! The raw iceoryx2 one-hop latency: the baseline a pipeline's latency is compared with.
//!
//! Two threads, each with its own node in a private [`Domain`], 1 kHz [`ImuSample`]s (the
//! payload of the first hop of the aiding path) published + notified exactly as the
//! services publish; the receiver either blocks on its wake listener (the event-driven path
//! of the services) or spins on its subscriber (busy poll). Nothing else: no runner, no
//! service. Used by the pipeline benchmark and by `navbox latency`, which runs it beside
//! the system, in the same run, so both see the same machine.

use crate::clock::{mono_now, sleep_until_mono};
use crate::runner::ReceiveMode;
use crate::transport::{Domain, Endpoint, TransportError};
use navbox_common::report::LatencyHist;
use navbox_protocol::{IMU, ImuSample, SourceId};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// What a raw-hop measurement gives.
#[derive(Debug, Clone)]
pub struct HopMeasurement {
    /// Publish -> receipt, per message.
    pub hist: LatencyHist,
    pub published: u64,
    pub received: u64,
}

/// Publish `samples` messages every `period_ns` and measure publish -> receipt with a
/// receiver in `mode`. Stops early (with what was measured) when `stop` is set.
pub fn raw_hop(
    samples: u64,
    period_ns: u64,
    mode: ReceiveMode,
    stop: &AtomicBool,
) -> Result<HopMeasurement, TransportError> {
    let domain = Domain::unique();
    let result = measure(&domain, samples, period_ns, mode, stop);
    domain.remove_leftovers();
    result
}

fn measure(
    domain: &Domain,
    samples: u64,
    period_ns: u64,
    mode: ReceiveMode,
    stop: &AtomicBool,
) -> Result<HopMeasurement, TransportError> {
    let d2 = domain.clone();
    let done = Arc::new(AtomicBool::new(false));
    let done_rx = Arc::clone(&done);
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
    let receiver = std::thread::spawn(move || -> Result<(LatencyHist, u64), TransportError> {
        let ep = Endpoint::new(&d2, SourceId::NavComputer)?;
        let mut sub = ep.subscriber(&IMU)?;
        let _ = ready_tx.send(());
        let mut hist = LatencyHist::new();
        let mut got = 0;
        loop {
            while let Some(r) = sub.try_recv()? {
                hist.record_ns(r.rx_mono_ns as i64 - r.msg.header.t_pub_mono_ns as i64);
                got += 1;
            }
            if got >= samples || done_rx.load(Ordering::Acquire) {
                return Ok((hist, got));
            }
            match mode {
                ReceiveMode::Event => {
                    ep.wait(Duration::from_millis(20))?;
                }
                ReceiveMode::Poll => {
                    let until = mono_now().plus_ns(20_000_000);
                    // As the runner's carrier spins (see `IpcCarrier::spin_until`).
                    while !sub.has_samples()? && mono_now() < until {
                        std::thread::yield_now();
                    }
                    ep.drain_wakeups()?;
                }
            }
        }
    });
    let ep = Endpoint::new(domain, SourceId::ImuFrontend)?;
    let mut publ = ep.publisher(&IMU, &[SourceId::NavComputer])?;
    // The receiver's subscriber exists before the first message.
    if ready_rx.recv_timeout(Duration::from_secs(10)).is_err() {
        done.store(true, Ordering::Release);
        return match receiver.join() {
            Ok(Err(e)) => Err(e),
            _ => Err(TransportError::Iceoryx {
                what: "raw hop".into(),
                detail: "the receiver thread did not start".into(),
            }),
        };
    }
    std::thread::sleep(Duration::from_millis(20));
    let t0 = mono_now().plus_ns(10_000_000);
    let mut published = 0;
    for k in 0..samples {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        sleep_until_mono(t0.plus_ns(k * period_ns));
        let mut s = ImuSample::default();
        s.header.t_valid_ns = k * period_ns;
        publ.publish(&s)?;
        publ.notify()?;
        published += 1;
    }
    // Whatever is still in flight arrives well within this.
    std::thread::sleep(Duration::from_millis(50));
    done.store(true, Ordering::Release);
    publ.notify()?;
    let (hist, received) = match receiver.join() {
        Ok(r) => r?,
        Err(_) => {
            return Err(TransportError::Iceoryx {
                what: "raw hop".into(),
                detail: "the receiver thread panicked".into(),
            });
        }
    };
    Ok(HopMeasurement {
        hist,
        published,
        received,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_receive_modes_receive_every_message() {
        let stop = AtomicBool::new(false);
        for mode in [ReceiveMode::Event, ReceiveMode::Poll] {
            let m = raw_hop(200, 1_000_000, mode, &stop).unwrap();
            assert_eq!(m.published, 200, "{mode:?}");
            assert_eq!(m.received, 200, "{mode:?}");
            let s = m.hist.summary();
            assert_eq!(s.count, 200);
            assert!(s.p50 > 0.0 && s.p50 <= s.p99 && s.p99 <= s.max, "{s:?}");
        }
    }
}
