//! Recordings: every message a process publishes, in a postcard file per topic.
//!
//! Format (`<topic key>.nbrec`): the line `NAVBOX-RECORDING 1\n`, the line `<type name>\n`,
//! then postcard-encoded messages back to back (fixed structs, so each is self-delimiting).
//! A recording is written to `<name>.nbrec.tmp` and renamed on [`Recorder::finish`], so a
//! file with the final name is always complete; a crashed run leaves only a `.tmp`.

use navbox_common::fsutil::{AtomicFile, FileError, read_input};
use navbox_protocol::{Message, Msg};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

const MAGIC: &[u8] = b"NAVBOX-RECORDING 1\n";

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    File(#[from] FileError),
    #[error("{path}: not a navbox recording (bad magic line)")]
    BadMagic { path: PathBuf },
    #[error("{path}: holds `{found}`, expected `{expected}`")]
    WrongType {
        path: PathBuf,
        found: String,
        expected: String,
    },
    #[error("{path}: record {index}: {detail}")]
    Corrupt {
        path: PathBuf,
        index: usize,
        detail: String,
    },
}

/// File name of the recording of a topic.
pub fn recording_path(dir: &Path, topic_key: &str) -> PathBuf {
    dir.join(format!("{topic_key}.nbrec"))
}

/// Writes one stream of messages of one type (written under a temporary name, see
/// `navbox_common::fsutil::AtomicFile`).
pub struct Recorder {
    file: AtomicFile,
    type_name: &'static str,
    count: u64,
    buf: Vec<u8>,
}

impl Recorder {
    /// Start `<dir>/<key>.nbrec` for messages of type `type_name`.
    pub fn create(dir: &Path, key: &str, type_name: &'static str) -> Result<Self, RecordError> {
        let mut file = AtomicFile::create(&recording_path(dir, key))?;
        file.write_all(MAGIC)?;
        file.write_all(type_name.as_bytes())?;
        file.write_all(b"\n")?;
        Ok(Recorder {
            file,
            type_name,
            count: 0,
            buf: vec![0u8; 4096],
        })
    }

    /// Start a recording of `T`s.
    pub fn for_type<T: Message>(dir: &Path, key: &str) -> Result<Self, RecordError> {
        Self::create(dir, key, T::TYPE_NAME)
    }

    /// Append one message (no allocation: encodes into a reused buffer).
    pub fn write<T: Message>(&mut self, msg: &T) -> Result<(), RecordError> {
        if T::TYPE_NAME != self.type_name {
            return Err(RecordError::WrongType {
                path: self.file.path().to_path_buf(),
                found: T::TYPE_NAME.to_string(),
                expected: self.type_name.to_string(),
            });
        }
        let used = postcard::to_slice(msg, &mut self.buf)
            .map_err(|e| RecordError::Corrupt {
                path: self.file.path().to_path_buf(),
                index: self.count as usize,
                detail: e.to_string(),
            })?
            .len();
        self.file.write_all(&self.buf[..used])?;
        self.count += 1;
        Ok(())
    }

    /// Append any wire message.
    pub fn write_msg(&mut self, msg: &Msg) -> Result<(), RecordError> {
        match msg {
            Msg::Imu(m) => self.write(m),
            Msg::GnssPvt(m) => self.write(m),
            Msg::Aiding(m) => self.write(m),
            Msg::NavSolution(m) => self.write(m),
            Msg::Health(m) => self.write(m),
            Msg::GnssTracking(m) => self.write(m),
            Msg::GnssEvents(m) => self.write(m),
            Msg::GnssObservables(m) => self.write(m),
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Flush, sync and give the file its final name.
    pub fn finish(self) -> Result<PathBuf, RecordError> {
        Ok(self.file.commit()?)
    }
}

/// The type name of a wire message.
pub fn type_name_of(msg: &Msg) -> &'static str {
    msg.type_name()
}

/// Split a recording's bytes into its type name and its records, checking the magic line.
fn split_head<'a>(path: &Path, bytes: &'a [u8]) -> Result<(String, &'a [u8]), RecordError> {
    let bad = || RecordError::BadMagic {
        path: path.to_path_buf(),
    };
    let rest = bytes.strip_prefix(MAGIC).ok_or_else(bad)?;
    let nl = rest.iter().position(|b| *b == b'\n').ok_or_else(bad)?;
    Ok((
        String::from_utf8_lossy(&rest[..nl]).to_string(),
        &rest[nl + 1..],
    ))
}

/// Read a complete recording.
pub fn read_recording<T: Message>(path: &Path) -> Result<Vec<T>, RecordError> {
    let bytes = read_input(path)?;
    let (found, mut data) = split_head(path, &bytes)?;
    if found != T::TYPE_NAME {
        return Err(RecordError::WrongType {
            path: path.to_path_buf(),
            found,
            expected: T::TYPE_NAME.to_string(),
        });
    }
    let mut out = Vec::new();
    while !data.is_empty() {
        let (msg, tail) =
            postcard::take_from_bytes::<T>(data).map_err(|e| RecordError::Corrupt {
                path: path.to_path_buf(),
                index: out.len(),
                detail: e.to_string(),
            })?;
        out.push(msg);
        data = tail;
    }
    Ok(out)
}

/// Type name stored in a recording file (to dispatch on it), without reading the records.
pub fn recording_type(path: &Path) -> Result<String, RecordError> {
    use std::io::Read;
    let mut f = navbox_common::fsutil::open_input(path)?;
    let mut head = vec![0u8; 256];
    let n = f
        .read(&mut head)
        .map_err(|e| FileError::new(path, "reading", e))?;
    Ok(split_head(path, &head[..n])?.0)
}

/// Determinism digest of a message stream: SHA-256 over the postcard encoding of every
/// message with the machine-dependent header fields (publish time, publisher epoch) zeroed.
pub fn stream_digest<T: Message>(msgs: &[T]) -> String {
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1024];
    for m in msgs {
        let mut m = *m;
        let hd = m.header_mut();
        hd.t_pub_mono_ns = 0;
        hd.seq_epoch = 0;
        if let Ok(b) = postcard::to_slice(&m, &mut buf) {
            h.update(&*b);
        }
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_protocol::{ImuSample, NavSolution};

    /// A fresh temporary directory (removed when the guard drops) and, inside it, the
    /// not yet existing directory `name` for the test.
    fn tmpdir(name: &str) -> (tempfile::TempDir, PathBuf) {
        let t = tempfile::Builder::new()
            .prefix("navbox-rec-test-")
            .tempdir()
            .unwrap();
        let d = t.path().join(name);
        (t, d)
    }

    #[test]
    fn round_trip_is_exact_and_file_appears_only_when_finished() {
        let (_tmp, dir) = tmpdir("rt");
        let mut r = Recorder::for_type::<ImuSample>(&dir, "imu").unwrap();
        let mut msgs = Vec::new();
        for k in 0..100u64 {
            let mut s = ImuSample::default();
            s.header.seq = k;
            s.header.t_valid_ns = k * 1_000_000;
            s.delta_angle_body_rad = [k as f64 * 1e-7, -1e-9, f64::MIN_POSITIVE];
            s.delta_velocity_body_mps = [0.1, 0.2, -9.81e-3];
            msgs.push(s);
            r.write(&s).unwrap();
        }
        assert!(
            !recording_path(&dir, "imu").exists(),
            "final name must appear only at finish"
        );
        let path = r.finish().unwrap();
        assert_eq!(read_recording::<ImuSample>(&path).unwrap(), msgs);
        assert_eq!(recording_type(&path).unwrap(), "navbox.ImuSample.v1");
        assert!(matches!(
            read_recording::<NavSolution>(&path),
            Err(RecordError::WrongType { .. })
        ));
        // Truncation is detected, not silently accepted.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        assert!(matches!(
            read_recording::<ImuSample>(&path),
            Err(RecordError::Corrupt { index: 99, .. })
        ));
    }

    #[test]
    fn digest_ignores_publish_time_but_not_content() {
        let a = NavSolution {
            pos_ecef_m: [1.0, 2.0, 3.0],
            ..Default::default()
        };
        let mut b = a;
        b.header.t_pub_mono_ns = 12345;
        b.header.seq_epoch = 9;
        assert_eq!(stream_digest(&[a]), stream_digest(&[b]));
        b.pos_ecef_m[2] = 3.0 + 1e-12;
        assert_ne!(stream_digest(&[a]), stream_digest(&[b]));
    }
}
