//! Files: the one atomic-write path of navbox and the checks every input path goes through.
//!
//! * Outputs are written to `<name>.tmp` beside their final name, flushed, synced and renamed
//!   only when complete ([`write_atomic`], [`AtomicFile`]): a file with its final name is always
//!   whole, and a failed or interrupted write leaves no half-valid file under that name.
//! * Inputs are opened only if they are regular files ([`open_input`], [`read_input`]): a
//!   directory, a FIFO, a device or a socket is refused with its path, never opened, so
//!   nothing ever blocks on one. Every error names the path.

use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// The text of an I/O error, with what the operating system's words leave out: for
/// running out of file descriptors (`EMFILE`, `ENFILE`), the limit that was hit (from
/// `getrlimit`, or `fs.file-max`) and how many are open, so "Too many open files" says
/// which limit to raise. Every error path that opens, creates, pipes or listens goes
/// through it (via [`FileError`], or directly where the error names no file).
pub fn io_error_text(e: &io::Error) -> String {
    match e.raw_os_error() {
        Some(libc::EMFILE) => {
            let mut rl = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            // SAFETY: getrlimit writes the struct we own.
            let limit = if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut rl) } == 0 {
                format!("{} (hard {})", rl.rlim_cur, rl.rlim_max)
            } else {
                "unknown".into()
            };
            let open = std::fs::read_dir("/proc/self/fd")
                .map(|d| format!("{} open", d.count()))
                .unwrap_or_else(|_| "none left to count them".into());
            format!(
                "too many open files (limit {limit}: RLIMIT_NOFILE of this process, {open}; \
                 raise it with ulimit -n or LimitNOFILE=): {e}"
            )
        }
        Some(libc::ENFILE) => {
            let max = std::fs::read_to_string("/proc/sys/fs/file-max")
                .map(|s| s.trim().to_string())
                .unwrap_or_else(|_| "unknown".into());
            format!(
                "too many open files in the system (limit {max}: fs.file-max, shared by every \
                 process): {e}"
            )
        }
        _ => e.to_string(),
    }
}

/// For errors that carry no OS error code (a library's "internal failure"): if this
/// process has (nearly) run out of file descriptors, the words [`io_error_text`] would use,
/// with the limit; `None` while descriptors are left.
pub fn descriptor_exhaustion() -> Option<String> {
    let mut rl = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct we own.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut rl) } != 0 {
        return None;
    }
    let open = match std::fs::read_dir("/proc/self/fd") {
        Ok(d) => d.count() as u64,
        Err(e) if e.raw_os_error() == Some(libc::EMFILE) => rl.rlim_cur,
        Err(_) => return None,
    };
    // A library that failed for want of descriptors may have closed what it had opened
    // for the attempt: a few below the limit still counts.
    (open + 8 >= rl.rlim_cur).then(|| {
        format!(
            "too many open files (limit {} (hard {}): RLIMIT_NOFILE of this process, {open} \
             open; raise it with ulimit -n or LimitNOFILE=)",
            rl.rlim_cur, rl.rlim_max
        )
    })
}

/// An I/O error with the path it happened on (and what was being done), so messages name
/// the file and the operating system's cause ("No space left on device", "too many open
/// files (limit 64 ...)", see [`io_error_text`]).
#[derive(Debug, thiserror::Error)]
#[error("{path}: {what}: {}", io_error_text(source), path = .path.display())]
pub struct FileError {
    pub path: PathBuf,
    pub what: &'static str,
    #[source]
    pub source: io::Error,
}

impl FileError {
    pub fn new(path: impl Into<PathBuf>, what: &'static str, source: io::Error) -> Self {
        FileError {
            path: path.into(),
            what,
            source,
        }
    }
    /// The underlying OS error kind.
    pub fn kind(&self) -> io::ErrorKind {
        self.source.kind()
    }
}

/// The temporary name a file is written under before it is complete: `<name>.tmp`.
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".tmp");
    PathBuf::from(s)
}

/// The temporary files this process is writing ([`AtomicFile`]s not yet committed or
/// dropped), so that a process that must stop at once (a signal during the launcher's
/// post-processing, whose worker may be anywhere) can remove them: [`abandon_writes`].
static PENDING: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());

fn pending() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    // A panic while the list was held leaves it valid (pushes and removals only).
    PENDING.lock().unwrap_or_else(|p| p.into_inner())
}

/// For a process about to exit without finishing its writes: remove every temporary file
/// of an [`AtomicFile`] in progress and hold the list for the rest of the process's life,
/// so no other thread creates, commits or renames a file from now on (any that tries
/// blocks until the process exits). Nothing is then left under a final name that is not
/// whole, and no `.tmp` is left behind. Returns the files removed. Call only on the way
/// out (`std::process::exit` next).
pub fn abandon_writes() -> Vec<PathBuf> {
    let mut list = pending();
    let removed: Vec<PathBuf> = list
        .drain(..)
        .filter(|p| std::fs::remove_file(p).is_ok())
        .collect();
    // Held until exit: every later create/commit/drop of an AtomicFile waits on it.
    std::mem::forget(list);
    removed
}

/// A file being written: bytes go to `<path>.tmp`; [`AtomicFile::commit`] flushes, syncs and
/// renames it to `path`. Dropped without a commit, the temporary file is removed.
pub struct AtomicFile {
    out: Option<BufWriter<File>>,
    tmp: PathBuf,
    path: PathBuf,
}

impl AtomicFile {
    /// Create `<path>.tmp` (and the parent directory).
    pub fn create(path: &Path) -> Result<Self, FileError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| FileError::new(dir, "creating the directory", e))?;
        }
        let tmp = tmp_path(path);
        // Listed before it is opened (an open can block: never with the list held).
        pending().push(tmp.clone());
        let f = File::create(&tmp).map_err(|e| {
            forget_pending(&tmp);
            FileError::new(&tmp, "creating", e)
        })?;
        Ok(AtomicFile {
            out: Some(BufWriter::with_capacity(1 << 16, f)),
            tmp,
            path: path.to_path_buf(),
        })
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Write bytes (to the temporary file).
    pub fn write_all(&mut self, bytes: &[u8]) -> Result<(), FileError> {
        match self.out.as_mut() {
            Some(w) => w
                .write_all(bytes)
                .map_err(|e| FileError::new(&self.tmp, "writing", e)),
            None => Err(FileError::new(
                &self.tmp,
                "writing",
                io::Error::other("already committed"),
            )),
        }
    }

    /// The writer, for formatters that want `io::Write` (errors then name no path: prefer
    /// [`AtomicFile::write_all`]).
    pub fn writer(&mut self) -> &mut BufWriter<File> {
        self.out
            .as_mut()
            .expect("AtomicFile::writer after commit is a programming error")
    }

    /// Flush, sync and rename to the final name. On any failure the temporary file is
    /// removed (nothing half-written stays behind, under either name).
    pub fn commit(mut self) -> Result<PathBuf, FileError> {
        let Some(mut w) = self.out.take() else {
            return Ok(self.path.clone());
        };
        let synced = w
            .flush()
            .map_err(|e| FileError::new(&self.tmp, "writing", e))
            .and_then(|()| {
                w.get_ref()
                    .sync_all()
                    .map_err(|e| FileError::new(&self.tmp, "syncing", e))
            });
        drop(w);
        // Renamed with the list held, so an abandoning thread sees either the temporary
        // file (and removes it) or the whole file under its final name.
        let mut list = pending();
        let res = synced.and_then(|()| {
            std::fs::rename(&self.tmp, &self.path)
                .map_err(|e| FileError::new(&self.path, "renaming into place", e))
        });
        if res.is_err() {
            let _ = std::fs::remove_file(&self.tmp);
        }
        if let Some(i) = list.iter().position(|p| *p == self.tmp) {
            list.swap_remove(i);
        }
        drop(list);
        res.map(|()| self.path.clone())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.out.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
            forget_pending(&self.tmp);
        }
    }
}

fn forget_pending(tmp: &Path) {
    let mut list = pending();
    if let Some(i) = list.iter().position(|p| p == tmp) {
        list.swap_remove(i);
    }
}

/// Write a whole file atomically (temporary name, sync, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(bytes)?;
    f.commit().map(|_| ())
}

/// Check that `path` names a regular file (following symlinks), without opening it.
pub fn check_input(path: &Path) -> Result<(), FileError> {
    let md = std::fs::metadata(path).map_err(|e| FileError::new(path, "reading", e))?;
    if md.is_file() {
        return Ok(());
    }
    let what = if md.is_dir() {
        "a directory"
    } else {
        use std::os::unix::fs::FileTypeExt;
        let ft = md.file_type();
        if ft.is_fifo() {
            "a FIFO"
        } else if ft.is_char_device() || ft.is_block_device() {
            "a device"
        } else if ft.is_socket() {
            "a socket"
        } else {
            "not a regular file"
        }
    };
    Err(FileError::new(
        path,
        "reading",
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("is {what}, not a regular file"),
        ),
    ))
}

/// Open an input file, refusing anything but a regular file.
pub fn open_input(path: &Path) -> Result<File, FileError> {
    check_input(path)?;
    File::open(path).map_err(|e| FileError::new(path, "opening", e))
}

/// Read an input file whole (bytes), refusing anything but a regular file.
pub fn read_input(path: &Path) -> Result<Vec<u8>, FileError> {
    let mut f = open_input(path)?;
    let mut v = Vec::new();
    f.read_to_end(&mut v)
        .map_err(|e| FileError::new(path, "reading", e))?;
    Ok(v)
}

/// Read an input text file whole, refusing anything but a regular UTF-8 file.
pub fn read_input_text(path: &Path) -> Result<String, FileError> {
    let bytes = read_input(path)?;
    String::from_utf8(bytes).map_err(|e| {
        FileError::new(
            path,
            "reading",
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
            ),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> tempfile::TempDir {
        tempfile::Builder::new()
            .prefix(&format!("navbox-fsutil-{name}-"))
            .tempdir()
            .unwrap()
    }

    /// Out of descriptors, the error names the limit (and the file, through FileError).
    #[test]
    fn running_out_of_descriptors_names_the_limit() {
        let e = FileError::new(
            "/x/y.nbrec.tmp",
            "creating",
            io::Error::from_raw_os_error(libc::EMFILE),
        );
        let t = e.to_string();
        assert!(
            t.starts_with("/x/y.nbrec.tmp: creating: too many open files (limit "),
            "{t}"
        );
        assert!(
            t.contains("RLIMIT_NOFILE") && t.contains("(os error 24)"),
            "{t}"
        );
        let t = io_error_text(&io::Error::from_raw_os_error(libc::ENFILE));
        assert!(
            t.starts_with("too many open files in the system (limit "),
            "{t}"
        );
        assert_eq!(
            io_error_text(&io::Error::from_raw_os_error(libc::ENOSPC)),
            io::Error::from_raw_os_error(libc::ENOSPC).to_string()
        );
    }

    #[test]
    fn atomic_write_appears_only_when_committed() {
        let tmp = dir("atomic");
        let d = tmp.path();
        let p = d.join("a.json");
        let mut f = AtomicFile::create(&p).unwrap();
        f.write_all(b"{}").unwrap();
        assert!(!p.exists() && tmp_path(&p).exists());
        f.commit().unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"{}");
        assert!(!tmp_path(&p).exists());
        // Dropped without commit: nothing under either name.
        let q = d.join("b.json");
        let mut g = AtomicFile::create(&q).unwrap();
        g.write_all(b"half").unwrap();
        drop(g);
        assert!(!q.exists() && !tmp_path(&q).exists());
        write_atomic(&q, b"x").unwrap();
        assert_eq!(std::fs::read(&q).unwrap(), b"x");
    }

    #[test]
    fn inputs_that_are_not_regular_files_are_refused_with_their_path() {
        let tmp = dir("inputs");
        let d = tmp.path();
        let e = read_input(d).unwrap_err();
        assert!(e.to_string().contains("is a directory"), "{e}");
        assert!(e.to_string().contains(&d.display().to_string()), "{e}");
        let e = read_input(Path::new("/dev/null")).unwrap_err();
        assert!(e.to_string().contains("a device"), "{e}");
        let fifo = d.join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: mkfifo with a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read_input(&fifo).unwrap_err();
        assert!(e.to_string().contains("a FIFO"), "{e}");
        let missing = d.join("missing.csv");
        let e = read_input(&missing).unwrap_err();
        assert!(e.to_string().contains("missing.csv"), "{e}");
        assert_eq!(e.kind(), io::ErrorKind::NotFound);
    }
}
