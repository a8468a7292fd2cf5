//! The harness of the tests that run a real binary (`crates/starcal-cli/tests/cli.rs`,
//! `crates/starcal-repro/tests/cli.rs`): each includes this file as a module
//! (`#[path = "../../../tests/support/harness.rs"] mod harness;`) beside its `const BIN: &str`,
//! the path of the binary under test (`env!("CARGO_BIN_EXE_...")`).

use std::path::{Path, PathBuf};
use std::process::Command;

/// The binary under test.
pub fn bin() -> Command {
    Command::new(super::BIN)
}

/// The repository's root (both crates sit in `crates/NAME`).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Runs the binary with `args`: its exit code (-1 when killed by a signal), stdout and stderr.
pub fn run(args: &[&str]) -> (i32, String, String) {
    let out = bin().args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Asserts a clean error: exit 2, no panic, one line of stderr that mentions every needle.
pub fn expect_error(args: &[&str], needles: &[&str]) {
    let (code, _, err) = run(args);
    assert_eq!(code, 2, "args {args:?}: stderr {err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "expected '{n}' in: {err}");
    }
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
}
