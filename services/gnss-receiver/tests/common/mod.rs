//! Helpers shared by the tests that run third-party tools (`external_tools.rs`,
//! `rtklib_satpos.rs`): skip-or-fail when a tool is missing, per-run output directories.
//!
//! Policy: without a tool the test prints "skipped: <tool> not installed" and passes, unless
//! `NAVBOX_REQUIRE_EXTERNAL=1`, when it fails. Outputs go to a directory under
//! `std::env::temp_dir()` that is removed at the end of a passing test unless
//! `NAVBOX_KEEP_EXTERNAL_OUT=1`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

pub fn require() -> bool {
    std::env::var("NAVBOX_REQUIRE_EXTERNAL").is_ok_and(|v| v == "1")
}

/// True if `cmd` can be spawned; otherwise skip (or fail when required).
pub fn have(cmd: &str, arg: &str) -> bool {
    let ok = Command::new(cmd)
        .arg(arg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok();
    if !ok {
        assert!(
            !require(),
            "{cmd} not installed but NAVBOX_REQUIRE_EXTERNAL=1 (apt-get install rtklib gpsd gpsd-clients)"
        );
        println!("skipped: {cmd} not installed");
    }
    ok
}

/// Removes the output directory unless `NAVBOX_KEEP_EXTERNAL_OUT=1` (then prints it).
pub fn cleanup(dir: &Path) {
    if std::env::var("NAVBOX_KEEP_EXTERNAL_OUT").is_ok_and(|v| v == "1") {
        println!("outputs kept in {}", dir.display());
    } else {
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// A fresh output directory `navbox-ext-<name>-<pid>` under the system temp dir.
pub fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("navbox-ext-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}
