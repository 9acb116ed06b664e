//! The pymavlink side of the MAVLink tests, shared by `aero-tests` and
//! aero-bridge's own tests (which include this file by path: they cannot depend
//! on aero-tests, and this needs nothing but std and serde_json).

use std::path::PathBuf;

/// `tests/python/<name>` (from either crate: both sit beside `tests/`).
pub fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("tests")
        .join("python")
        .join(name)
}

/// Fails loudly when pymavlink is missing: CI installs it, and a silent skip would
/// hide that the real-client tests did not run.
pub fn require_pymavlink() {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import pymavlink"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "pymavlink is not importable by python3: run \
         `python3 -m pip install -r tests/requirements.txt`"
    );
}

/// The one JSON object a script printed (its last stdout line); the panic shows
/// everything it said.
pub fn json_line(what: &str, stdout: &str, stderr: &str) -> serde_json::Value {
    let line = stdout.lines().last().unwrap_or("");
    serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("no JSON from {what} ({e}):\n{stdout}\n--- stderr\n{stderr}"))
}

/// The STATUSTEXTs a client saw.
pub fn texts(v: &serde_json::Value) -> Vec<String> {
    v["statustexts"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|t| t.as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default()
}

/// A fresh path in the temp dir (not created).
pub fn temp_path(tag: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos();
    std::env::temp_dir().join(format!("aero-{tag}-{}-{nanos}", std::process::id()))
}
