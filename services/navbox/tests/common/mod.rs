//! The temporary directory of a test (`mod common;` in each test file that needs one): the
//! workspace tests' own, one file for both.

#![allow(dead_code, unused_imports)] // each test file uses its own part

#[path = "../../../../tests/support/test_dir.rs"]
mod test_dir;
pub use test_dir::{TestDir, test_dir};
