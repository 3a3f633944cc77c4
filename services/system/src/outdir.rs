//! The run output directory: one run at a time, and nothing left of an earlier run.
//!
//! `--out DIR` must be a new or empty directory, or one navbox made before (it holds the
//! marker file `.navbox-out`): navbox never empties a directory it did not create. A run
//! takes an exclusive lock on `DIR/.navbox-lock` (`flock`), so a second run on the same
//! directory is refused while the first is alive (the lock dies with its process); then
//! everything in the directory but the marker and the lock is removed, so no file of an
//! earlier run (say `receiver.obs` of an `spp` run under a `pvt-noise` run) survives.

use anyhow::{Context, bail};
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::Path;

const MARKER: &str = ".navbox-out";
const LOCK: &str = ".navbox-lock";

/// Holds the lock on an output directory while alive.
#[derive(Debug)]
pub struct OutDirLock {
    _file: File,
}

/// Create or take over `out` for a run (see the module docs).
pub fn prepare(out: &Path) -> anyhow::Result<OutDirLock> {
    match std::fs::metadata(out) {
        Ok(md) if !md.is_dir() => bail!("--out {}: exists and is not a directory", out.display()),
        Ok(_) => {
            let mut entries = std::fs::read_dir(out)
                .with_context(|| format!("--out {}: cannot list it", out.display()))?;
            let empty = entries.next().is_none();
            if !empty && !out.join(MARKER).is_file() {
                bail!(
                    "--out {}: is not empty and is not a navbox output directory (no {MARKER}); \
                     give a new or empty directory",
                    out.display()
                );
            }
        }
        Err(_) => std::fs::create_dir_all(out)
            .with_context(|| format!("--out {}: cannot create it", out.display()))?,
    }
    let lock_path = out.join(LOCK);
    let mut file = OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(&lock_path)
        .with_context(|| format!("{}: cannot open", lock_path.display()))?;
    // SAFETY: flock on a file descriptor we own.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc != 0 {
        let mut holder = String::new();
        let _ = file.read_to_string(&mut holder);
        bail!(
            "--out {}: another navbox run is using this directory{}; wait for it or give another --out",
            out.display(),
            holder
                .trim()
                .parse::<u32>()
                .map(|p| format!(" (pid {p})"))
                .unwrap_or_default()
        );
    }
    file.set_len(0)?;
    file.rewind()?;
    write!(file, "{}", std::process::id())?;
    file.flush()?;
    for e in std::fs::read_dir(out)? {
        let e = e?;
        let name = e.file_name();
        if name == MARKER || name == LOCK {
            continue;
        }
        let p = e.path();
        let r = if e.file_type()?.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        r.with_context(|| format!("removing {} of an earlier run", p.display()))?;
    }
    std::fs::write(out.join(MARKER), "navbox output directory\n")
        .with_context(|| format!("{}: cannot write", out.join(MARKER).display()))?;
    Ok(OutDirLock { _file: file })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh temporary directory (removed when the guard drops) and, inside it, the not
    /// yet existing output directory `name`.
    fn dir(name: &str) -> (tempfile::TempDir, std::path::PathBuf) {
        let t = tempfile::Builder::new()
            .prefix("navbox-outdir-")
            .tempdir()
            .unwrap();
        let d = t.path().join(name);
        (t, d)
    }

    #[test]
    fn a_second_run_is_refused_and_an_earlier_runs_files_are_removed() {
        let (_tmp, d) = dir("lock");
        let lock = prepare(&d).unwrap();
        std::fs::write(d.join("receiver.obs"), "old").unwrap();
        let e = prepare(&d).unwrap_err().to_string();
        assert!(e.contains("another navbox run"), "{e}");
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
        drop(lock);
        let _again = prepare(&d).unwrap();
        assert!(!d.join("receiver.obs").exists());
    }

    #[test]
    fn a_foreign_directory_or_a_file_is_refused() {
        let (_tmp, d) = dir("foreign");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("thesis.tex"), "precious").unwrap();
        let e = prepare(&d).unwrap_err().to_string();
        assert!(e.contains("not a navbox output directory"), "{e}");
        assert!(d.join("thesis.tex").exists());
        let f = d.join("thesis.tex");
        assert!(
            prepare(&f)
                .unwrap_err()
                .to_string()
                .contains("not a directory")
        );
    }
}
