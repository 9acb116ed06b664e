//! Running a command-line program from a test, as a user would.

use std::borrow::Borrow;
use std::ffi::OsStr;
use std::path::PathBuf;
use std::process::{Command, Output};

/// `program args` run to its end, its output kept.
pub fn run(program: impl AsRef<OsStr>, args: &[&str]) -> Output {
    let program = program.as_ref();
    Command::new(program)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{} runs: {e}", program.to_string_lossy()))
}

/// `out`, asserted to be a success (its stderr shown if not).
pub fn ok<O: Borrow<Output>>(out: O) -> O {
    let o = out.borrow();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

/// The stderr of `out`, asserted to be a refusal rather than a success or a panic.
pub fn failed(out: Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "accepted:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// A fresh, empty directory for the test `name` of the suite `suite`, in the
/// system's temporary directory and named after this process (tests that run at
/// once do not share one).
pub fn tmp_dir(suite: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("aero-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
