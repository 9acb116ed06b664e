//! Signing as QGroundControl and MAVProxy do it: a passphrase, whose SHA-256 is
//! the key; and replay protection that survives a restart of `aero run`.

use aero_bridge::mav::signing::{key_from_passphrase, store_path};
use aero_tests::mav::*;

const MAV_RESULT_ACCEPTED: u64 = 0;

fn hex(key: &[u8; 32]) -> String {
    key.iter().map(|b| format!("{b:02x}")).collect()
}

fn num(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn passphrase_signing_accepts_the_key_refuses_unsigned_and_replays_after_restart() {
    let phrase = temp_path("passphrase");
    // With the newline an editor leaves: it is not part of the passphrase.
    std::fs::write(&phrase, "correct horse battery staple\n").unwrap();
    let key = hex(&key_from_passphrase("correct horse battery staple"));
    let p = phrase.to_str().unwrap();
    let frame = temp_path("signed-frame");
    let f = frame.to_str().unwrap();

    let d = Daemon::start(&["--signing-passphrase-file", p]);
    let g = d.gcs();
    // pymavlink with SHA-256(passphrase), as QGC and MAVProxy derive it.
    let r = client(&g, &["--key", &key, "set", "CTL_K1", "2.5"]);
    assert!((num(&r["value"]) - 2.5).abs() < 1e-6, "signed set: {r}");
    let r = client(&g, &["set", "CTL_K1", "9"]);
    assert!(
        (num(&r["value"]) - 2.5).abs() < 1e-6,
        "unsigned set applied: {r}"
    );
    // A signed disarm, kept to be replayed later.
    let r = client(
        &g,
        &["--key", &key, "command", "400", "0", "--save-frame", f],
    );
    assert_eq!(r["result"], MAV_RESULT_ACCEPTED, "{r}");
    let s = d.stop();
    assert_eq!(s["state"], "DISARMED", "{s}");
    assert!(store_path(&phrase).exists(), "timestamps stored at exit");

    // The same vehicle restarted (auto-armed again on its simulated rig): the
    // recorded frame is seconds old, inside the one-minute window a fresh stream
    // gets, and only the stored per-stream timestamp tells it is a replay.
    let d = Daemon::start(&["--signing-passphrase-file", p]);
    let g = d.gcs();
    let r = client(
        &g,
        &[
            "--reply-timeout",
            "2",
            "command",
            "400",
            "0",
            "--replay-frame",
            f,
        ],
    );
    assert!(
        r["result"].is_null(),
        "the replayed disarm was answered: {r}"
    );
    let s = d.stop();
    assert_eq!(s["state"], "ARMED", "the replay disarmed the vehicle: {s}");

    for path in [phrase.clone(), store_path(&phrase), frame] {
        let _ = std::fs::remove_file(path);
    }
}
