//! The temporary directory of a test, shared by the workspace's tests (`tests/support`) and
//! the launcher package's own (`services/navbox/tests/common`, through `#[path]`).

use std::path::Path;

/// A test's own directory under the system's temporary directory (`tempfile`): removed when
/// it goes out of scope in a passing test, kept and named on stderr when the test panics,
/// for the post-mortem. (A plain path left every run's outputs behind: 1591 directories,
/// 8 GB of installed binaries among them, had piled up in /tmp.)
pub struct TestDir(Option<tempfile::TempDir>);

impl TestDir {
    pub fn path(&self) -> &Path {
        self.0.as_ref().expect("held until drop").path()
    }
}

impl std::ops::Deref for TestDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        self.path()
    }
}

impl AsRef<Path> for TestDir {
    fn as_ref(&self) -> &Path {
        self.path()
    }
}

impl AsRef<std::ffi::OsStr> for TestDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.path().as_os_str()
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        if std::thread::panicking()
            && let Some(d) = self.0.take()
        {
            eprintln!("test directory kept: {}", d.keep().display());
        }
    }
}

/// A fresh, empty directory `navbox-<name>-XXXXXX` under the system's temporary directory.
pub fn test_dir(name: &str) -> TestDir {
    TestDir(Some(
        tempfile::Builder::new()
            .prefix(&format!("navbox-{name}-"))
            .tempdir()
            .expect("create test dir"),
    ))
}
