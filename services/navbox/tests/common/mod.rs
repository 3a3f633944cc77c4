//! The temporary directory of a test (`mod common;` in each test file that needs one).

use std::path::Path;

/// A test's own directory under the system's temporary directory (`tempfile`): removed when
/// it goes out of scope in a passing test, kept and named on stderr when the test panics,
/// for the post-mortem. (Plain paths under `std::env::temp_dir()` left every run's files
/// behind in /tmp.) The same as the workspace's `tests/support/mod.rs::TestDir`.
pub struct TestDir(Option<tempfile::TempDir>);

impl std::ops::Deref for TestDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        self.0.as_ref().expect("held until drop").path()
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

/// A fresh, empty directory `navbox-<name>-XXXXXX`.
pub fn test_dir(name: &str) -> TestDir {
    TestDir(Some(
        tempfile::Builder::new()
            .prefix(&format!("navbox-{name}-"))
            .tempdir()
            .expect("create test dir"),
    ))
}
