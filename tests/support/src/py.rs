//! The pymavlink side of the MAVLink tests, shared by `aero-tests` and
//! aero-bridge's own tests.

use std::path::PathBuf;

/// `tests/python/<name>`.
pub fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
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

/// `mav_client.py` arguments for a client that signs with `key`, one the vehicle
/// does not hold: it cannot verify the vehicle, so it waits for no heartbeat and
/// gives up on a reply after 2 s; then it does `then`.
pub fn wrong_key_args<'a>(key: &'a str, then: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["--key", key, "--no-wait-heartbeat", "--reply-timeout", "2"];
    args.extend_from_slice(then);
    args
}

/// Asserts that a MAVProxy `mav.parm` file (`NAME VALUE` lines) holds `name` with
/// `want` (to REAL32 precision).
pub fn assert_parm(text: &str, name: &str, want: f32) {
    let line = text
        .lines()
        .find(|l| l.split_whitespace().next() == Some(name))
        .unwrap_or_else(|| panic!("{name} missing from mav.parm:\n{text}"));
    let value: f32 = line
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no number after {name}: {line}"));
    assert!(
        (value - want).abs() <= 1e-6 * want.abs().max(1.0),
        "{line}: want {want}"
    );
}

/// Whether one of the STATUSTEXTs a client saw contains every one of `words`.
pub fn said(v: &serde_json::Value, words: &[&str]) -> bool {
    texts(v).iter().any(|t| words.iter().all(|w| t.contains(w)))
}
