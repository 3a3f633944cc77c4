//! Helpers shared by the tests that run third-party tools (`external_tools.rs`,
//! `rtklib_satpos.rs`): skip-or-fail when a tool is missing, per-run output directories.
//!
//! Policy: without a tool the test prints "skipped: <tool> not installed" and passes, unless
//! `NAVBOX_REQUIRE_EXTERNAL=1`, when it fails. Outputs go to a temporary directory
//! ([`out_dir`]) that is removed at the end of a passing test unless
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

/// A test's output directory (`tempfile`): removed when it goes out of scope, kept and
/// printed when the test panics or with `NAVBOX_KEEP_EXTERNAL_OUT=1`.
pub struct OutDir(Option<tempfile::TempDir>);

impl std::ops::Deref for OutDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        self.0.as_ref().expect("held until drop").path()
    }
}

impl Drop for OutDir {
    fn drop(&mut self) {
        let keep = std::thread::panicking()
            || std::env::var("NAVBOX_KEEP_EXTERNAL_OUT").is_ok_and(|v| v == "1");
        if keep && let Some(d) = self.0.take() {
            println!("outputs kept in {}", d.keep().display());
        }
    }
}

/// A fresh output directory `navbox-ext-<name>-XXXXXX` under the system temp dir.
pub fn out_dir(name: &str) -> OutDir {
    OutDir(Some(
        tempfile::Builder::new()
            .prefix(&format!("navbox-ext-{name}-"))
            .tempdir()
            .unwrap(),
    ))
}

/// RTKLIB's single-frequency settings comparable to navbox's solver (L1, broadcast
/// ionosphere, Saastamoinen, 10 deg mask, GPS, broadcast ephemerides): the same as the
/// workspace's `tests/support/mod.rs::rnx2rtkp_spp`.
#[allow(dead_code)]
pub const RNX2RTKP_SPP_CONF: &str = "pos1-posmode=single\npos1-frequency=l1\npos1-elmask=10\n\
pos1-ionoopt=brdc\npos1-tropopt=saas\npos1-navsys=1\npos1-sateph=brdc\n";

/// Runs `rnx2rtkp` on `obs` + `nav` with [`RNX2RTKP_SPP_CONF`] plus `extra` configuration
/// lines (e.g. `out-solformat=llh`), writing `<dir>/<name>`; returns the `.pos` path. The
/// caller checks [`have`] first.
#[allow(dead_code)]
pub fn rnx2rtkp_pos(obs: &Path, nav: &Path, dir: &Path, name: &str, extra: &str) -> PathBuf {
    let conf = dir.join(format!("{name}.conf"));
    std::fs::write(&conf, format!("{RNX2RTKP_SPP_CONF}{extra}")).unwrap();
    let pos = dir.join(name);
    let st = Command::new("rnx2rtkp")
        .arg("-k")
        .arg(&conf)
        .arg("-o")
        .arg(&pos)
        .arg(obs)
        .arg(nav)
        .output()
        .expect("run rnx2rtkp");
    assert!(
        st.status.success(),
        "rnx2rtkp failed: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    pos
}
