//! The nav computer's checkpoint: what a restarted nav computer starts from.
//!
//! GNSS gives a restarted nav computer its position and velocity back, not its attitude. So
//! the running nav computer keeps its latest navigation state in a small file, once per
//! second of scenario time, and a restart takes the attitude from it (the position and
//! velocity in it are only a first guess, replaced by the first fix; see
//! `NavEngine::reinitialise`). The attitude is then as old as the checkpoint plus the
//! downtime: right for a vehicle at rest or turning slowly, a guess for one turning fast.
//!
//! Format (fixed size, little endian): the magic `NBXCKPT1`, the time of validity (ns), the
//! position (m) and velocity (m/s) in ECEF, `q_body_to_ecef` `[w, x, y, z]`, then an FNV-1a
//! 64-bit checksum of everything before it. Written in place with one `pwrite` of one
//! buffer (no allocation, no file opened per write): a process killed mid-run leaves the
//! previous or the new record whole, and a torn record (power loss) fails the checksum and
//! is ignored.

use crate::engine::InitialState;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"NBXCKPT1";
/// Magic, time, 3 + 3 + 4 values, checksum.
pub const LEN: usize = 8 + 8 + 10 * 8 + 8;

/// One checkpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Checkpoint {
    /// Time of validity of the state, scenario ns.
    pub t_valid_ns: u64,
    pub state: InitialState,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

impl Checkpoint {
    pub fn to_bytes(&self) -> [u8; LEN] {
        let mut b = [0u8; LEN];
        b[..8].copy_from_slice(MAGIC);
        b[8..16].copy_from_slice(&self.t_valid_ns.to_le_bytes());
        let s = &self.state;
        let values = s
            .pos_ecef_m
            .iter()
            .chain(&s.vel_ecef_mps)
            .chain(&s.q_body_to_ecef);
        for (k, v) in values.enumerate() {
            b[16 + 8 * k..24 + 8 * k].copy_from_slice(&v.to_le_bytes());
        }
        let sum = fnv1a(&b[..LEN - 8]);
        b[LEN - 8..].copy_from_slice(&sum.to_le_bytes());
        b
    }

    /// The checkpoint in `b`, if whole (magic, checksum) and plausible (finite, unit
    /// quaternion).
    pub fn from_bytes(b: &[u8]) -> Option<Checkpoint> {
        if b.len() < LEN || &b[..8] != MAGIC {
            return None;
        }
        let word = |k: usize| -> [u8; 8] {
            let mut w = [0u8; 8];
            w.copy_from_slice(&b[k..k + 8]);
            w
        };
        if u64::from_le_bytes(word(LEN - 8)) != fnv1a(&b[..LEN - 8]) {
            return None;
        }
        let f = |i: usize| f64::from_le_bytes(word(16 + 8 * i));
        let state = InitialState {
            pos_ecef_m: [f(0), f(1), f(2)],
            vel_ecef_mps: [f(3), f(4), f(5)],
            q_body_to_ecef: [f(6), f(7), f(8), f(9)],
        };
        let values = state
            .pos_ecef_m
            .iter()
            .chain(&state.vel_ecef_mps)
            .chain(&state.q_body_to_ecef);
        let finite = values.clone().all(|v| v.is_finite());
        let qn: f64 = state.q_body_to_ecef.iter().map(|v| v * v).sum();
        (finite && (qn - 1.0).abs() < 1e-6).then_some(Checkpoint {
            t_valid_ns: u64::from_le_bytes(word(8)),
            state,
        })
    }

    /// Read `path`: `Ok(None)` if there is no file or no whole checkpoint in it.
    pub fn read(path: &Path) -> std::io::Result<Option<Checkpoint>> {
        match std::fs::read(path) {
            Ok(b) => Ok(Checkpoint::from_bytes(&b)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }
}

/// Writes checkpoints to one file, in place.
pub struct CheckpointWriter {
    path: PathBuf,
    file: Option<File>,
}

impl CheckpointWriter {
    /// A writer of `path` (created, with its directory, on the first write).
    pub fn new(path: &Path) -> Self {
        CheckpointWriter {
            path: path.to_path_buf(),
            file: None,
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Write `c` over the previous checkpoint.
    pub fn write(&mut self, c: &Checkpoint) -> std::io::Result<()> {
        if self.file.is_none() {
            if let Some(dir) = self.path.parent() {
                std::fs::create_dir_all(dir)?;
            }
            self.file = Some(
                std::fs::OpenOptions::new()
                    .create(true)
                    .truncate(false)
                    .write(true)
                    .open(&self.path)?,
            );
        }
        match &self.file {
            Some(f) => f.write_all_at(&c.to_bytes(), 0),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        let h = 0.5f64.sqrt();
        Checkpoint {
            t_valid_ns: 12_345_000_000,
            state: InitialState {
                pos_ecef_m: [2.8e6, 2.2e6, 5.2e6],
                vel_ecef_mps: [0.1, -0.2, 0.3],
                q_body_to_ecef: [h, 0.0, h, 0.0],
            },
        }
    }

    #[test]
    fn round_trip_and_a_torn_or_foreign_record_is_refused() {
        let c = sample();
        let b = c.to_bytes();
        assert_eq!(Checkpoint::from_bytes(&b), Some(c));
        for k in [0, 9, 40, LEN - 1] {
            let mut bad = b;
            bad[k] ^= 0x10;
            assert_eq!(Checkpoint::from_bytes(&bad), None, "byte {k} flipped");
        }
        assert_eq!(Checkpoint::from_bytes(&b[..LEN - 1]), None);
    }

    #[test]
    fn written_in_place_and_read_back() {
        let dir = tempfile::Builder::new()
            .prefix("navbox-ckpt-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("state").join("nav-computer.ckpt");
        assert_eq!(Checkpoint::read(&path).unwrap(), None);
        let mut w = CheckpointWriter::new(&path);
        let mut c = sample();
        w.write(&c).unwrap();
        c.t_valid_ns += 1_000_000_000;
        w.write(&c).unwrap();
        assert_eq!(Checkpoint::read(&path).unwrap(), Some(c));
        assert_eq!(std::fs::metadata(&path).unwrap().len(), LEN as u64);
    }
}
