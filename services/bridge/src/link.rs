//! The link between bridge ends, as the bridge loop sees it: put a frame on a key, take the
//! next frame that came in. Zenoh is one implementation (`zlink`, feature `zenoh`); an
//! in-memory hub is the other ([`MemHub`]), for tests of the whole bridge loop without Zenoh.

use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Duration;

#[derive(Debug, Clone, thiserror::Error)]
pub enum LinkError {
    #[error("link put on {key}: {detail}")]
    Put { key: String, detail: String },
    #[error("link receive: {0}")]
    Recv(String),
    #[error("opening the link: {0}")]
    Open(String),
}

/// The sending half: shared by the end's two loops (the outbound loop's frames and pings,
/// the inbound loop's pongs).
pub trait LinkTx: Send + Sync {
    /// Put `bytes` on key expression `key`, reliably and in order with every other put of
    /// this end (a put may block when the link is congested: nothing is dropped).
    fn put(&self, key: &str, bytes: Vec<u8>) -> Result<(), LinkError>;
}

/// A frame that came in: its key expression and its bytes.
pub type Frame = (String, Vec<u8>);

/// The receiving half: frames from the other ends in the order they arrived.
pub trait LinkRx: Send {
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Frame>, LinkError>;
}

/// Both halves of an end's link.
pub type LinkPair = (std::sync::Arc<dyn LinkTx>, Box<dyn LinkRx>);

/// One end of a [`MemHub`]: its number, its inbox, whether it is up.
type HubEnd = (usize, mpsc::Sender<Frame>, bool);

/// An in-memory link between any number of ends: what one end puts, every other end gets,
/// in order. [`MemHub::cut`] silences an end (both ways), as a killed peer or a cut cable.
#[derive(Clone, Default)]
pub struct MemHub {
    inner: Arc<Mutex<Vec<HubEnd>>>,
}

pub struct MemTx {
    hub: MemHub,
    me: usize,
}

pub struct MemRx(mpsc::Receiver<Frame>);

impl MemHub {
    pub fn end(&self) -> (MemTx, MemRx) {
        let (tx, rx) = mpsc::channel();
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let me = g.len();
        g.push((me, tx, true));
        (
            MemTx {
                hub: self.clone(),
                me,
            },
            MemRx(rx),
        )
    }

    /// End `k` (in the order of [`MemHub::end`]) neither sends nor receives from now on.
    pub fn cut(&self, k: usize) {
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(e) = g.get_mut(k) {
            e.2 = false;
        }
    }
}

impl LinkTx for MemTx {
    fn put(&self, key: &str, bytes: Vec<u8>) -> Result<(), LinkError> {
        let g = self.hub.inner.lock().unwrap_or_else(|e| e.into_inner());
        if !g.get(self.me).is_some_and(|e| e.2) {
            return Ok(());
        }
        for (k, tx, up) in g.iter() {
            if *k != self.me && *up {
                // A receiver that has gone (its end stopped) is no error of this end's.
                let _ = tx.send((key.to_string(), bytes.clone()));
            }
        }
        Ok(())
    }
}

impl LinkRx for MemRx {
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Frame>, LinkError> {
        match self.0.recv_timeout(timeout) {
            Ok(f) => Ok(Some(f)),
            Err(mpsc::RecvTimeoutError::Timeout) => Ok(None),
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                std::thread::sleep(timeout);
                Ok(None)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_reaches_every_other_end_in_order_and_a_cut_end_nothing() {
        let hub = MemHub::default();
        let (a, mut ra) = hub.end();
        let (b, mut rb) = hub.end();
        let (_c, mut rc) = hub.end();
        let z = Duration::ZERO;
        a.put("k", vec![1]).unwrap();
        a.put("k", vec![2]).unwrap();
        for r in [&mut rb, &mut rc] {
            assert_eq!(r.recv_timeout(z).unwrap(), Some(("k".into(), vec![1])));
            assert_eq!(r.recv_timeout(z).unwrap(), Some(("k".into(), vec![2])));
        }
        assert_eq!(ra.recv_timeout(z).unwrap(), None, "not to itself");
        hub.cut(1);
        b.put("k", vec![3]).unwrap();
        a.put("k", vec![4]).unwrap();
        assert_eq!(rb.recv_timeout(z).unwrap(), None);
        assert_eq!(rc.recv_timeout(z).unwrap(), Some(("k".into(), vec![4])));
    }
}
