//! Signing as QGroundControl and MAVProxy do it: a passphrase, whose SHA-256 is
//! the key; and replay protection that survives a restart of `aero run`.

use std::net::UdpSocket;
use std::time::{Duration, Instant, SystemTime};

use aero_bridge::mav::mavlink::dialects::common::*;
use aero_bridge::mav::mavlink::types::CharArray;
use aero_bridge::mav::mavlink::{MAVLinkV2MessageRaw, MavHeader};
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

/// Signing ticks (10 µs since 2015-01-01) of the wall clock, plus `ahead_s`.
fn stamp(ahead_s: u64) -> u64 {
    let us = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64;
    (us - 1_420_070_400_000_000) / 10 + ahead_s * 100_000
}

/// A PARAM_SET signed with `key` by link 1, stamped `t` (any clock).
fn signed_set(key: &[u8; 32], name: &str, value: f32, t: u64) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let header = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let msg = MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 1,
        param_id: CharArray::from(name),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    });
    raw.serialize_message_for_signing(header, &msg);
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&t.to_le_bytes()[..6]);
    *raw.signature_link_id_mut() = 1;
    let mut sig = [0u8; 6];
    raw.calculate_signature(key, &mut sig);
    raw.signature_value_mut().copy_from_slice(&sig);
    raw.raw_bytes().to_vec()
}

/// Sends `frame` to the daemon from its `udpout` port (where it sends from).
fn send_to_daemon(d: &Daemon, frame: &[u8]) {
    let s = UdpSocket::bind(("127.0.0.1", d.port)).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut buf = [0u8; 2048];
    let t0 = Instant::now();
    let vehicle = loop {
        if let Ok((_, from)) = s.recv_from(&mut buf) {
            break from;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "daemon silent");
    };
    s.send_to(frame, vehicle).unwrap();
}

#[test]
fn a_frame_stamped_years_ahead_is_refused_and_locks_no_ground_station_out() {
    let phrase = temp_path("passphrase-ahead");
    std::fs::write(&phrase, "ten years ahead\n").unwrap();
    let key = key_from_passphrase("ten years ahead");
    let p = phrase.to_str().unwrap();
    let d = Daemon::start(&["--signing-passphrase-file", p]);
    // A signed PARAM_SET from a ground station whose clock is ten years fast.
    let ten_years = 10 * 365 * 86_400;
    send_to_daemon(&d, &signed_set(&key, "CTL_K1", 3.5, stamp(ten_years)));
    // A ground station with the true clock is still heard and obeyed.
    let g = d.gcs();
    let r = client(&g, &["--key", &hex(&key), "get", "--name", "CTL_K1"]);
    assert!(
        (num(&r["value"]) - 3.5).abs() > 1e-3,
        "the set stamped ten years ahead was applied: {r}"
    );
    let r = client(&g, &["--key", &hex(&key), "set", "CTL_K1", "2.5"]);
    assert!(
        (num(&r["value"]) - 2.5).abs() < 1e-6,
        "true clock refused: {r}"
    );
    let s = d.stop();
    assert_eq!(s["state"], "ARMED", "{s}");
    let stored = std::fs::read_to_string(store_path(&phrase)).unwrap();
    let newest = stored
        .split_whitespace()
        .filter_map(|w| w.parse::<u64>().ok())
        .max()
        .unwrap_or(0);
    assert!(newest < stamp(60), "a future stamp was stored: {stored}");

    // After a restart, a fresh signed ground station is heard and a signed
    // disarm is obeyed.
    let d = Daemon::start(&["--signing-passphrase-file", p]);
    let r = client(&d.gcs(), &["--key", &hex(&key), "command", "400", "0"]);
    assert_eq!(r["result"], MAV_RESULT_ACCEPTED, "{r}");
    let s = d.stop();
    assert_eq!(s["state"], "DISARMED", "{s}");
    for path in [phrase.clone(), store_path(&phrase)] {
        let _ = std::fs::remove_file(path);
    }
}

#[test]
fn a_captured_signed_arm_is_refused_after_a_kill() {
    let phrase = temp_path("passphrase-kill");
    std::fs::write(&phrase, "kill dash nine\n").unwrap();
    let key = hex(&key_from_passphrase("kill dash nine"));
    let p = phrase.to_str().unwrap();
    let frame = temp_path("signed-arm");
    let f = frame.to_str().unwrap();

    let d = Daemon::start(&["--signing-passphrase-file", p]);
    let g = d.gcs();
    let r = client(&g, &["--key", &key, "command", "400", "0"]);
    assert_eq!(r["result"], MAV_RESULT_ACCEPTED, "disarm: {r}");
    // The signed ARM an attacker records off the air.
    let r = client(
        &g,
        &["--key", &key, "command", "400", "1", "--save-frame", f],
    );
    assert_eq!(r["result"], MAV_RESULT_ACCEPTED, "arm: {r}");
    // kill -9: the store is not written at exit.
    d.kill();

    let d = Daemon::start(&["--signing-passphrase-file", p]);
    let g = d.gcs();
    let r = client(
        &g,
        &[
            "--reply-timeout",
            "2",
            "command",
            "400",
            "1",
            "--replay-frame",
            f,
        ],
    );
    assert!(
        r["result"].is_null(),
        "the replayed arm was answered after a kill: {r}"
    );
    d.stop();
    for path in [phrase.clone(), store_path(&phrase), frame] {
        let _ = std::fs::remove_file(path);
    }
}

/// The timestamp a store holds (`timestamp T`).
fn stored_timestamp(text: &str) -> Option<u64> {
    text.lines()
        .find_map(|l| l.strip_prefix("timestamp ")?.trim().parse().ok())
}

/// Waits until the store says the daemon is running (`open 0`) and returns it.
fn wait_open_store(phrase: &std::path::Path) -> String {
    let t0 = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(store_path(phrase))
            && text.lines().any(|l| l == "open 0")
        {
            return text;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the daemon never wrote its open store"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// After `kill -9` the floor is above true time; a pymavlink ground station (so
/// MAVProxy) stamps from its own start and moves its stamp up only from frames
/// it verifies. On `udpin`, which serves only admitted peers, it hears our
/// signed HEARTBEAT in answer to its frames under the floor, catches up, and
/// its PARAM_SET is taken, well inside the documented 20 s.
#[test]
fn a_pymavlink_ground_station_under_the_floor_after_a_kill_catches_up_on_udpin() {
    let phrase = temp_path("passphrase-floor");
    std::fs::write(&phrase, "under the floor\n").unwrap();
    let key = hex(&key_from_passphrase("under the floor"));
    let p = phrase.to_str().unwrap();
    let port = free_udp_port();
    let udpin = format!("udpin:127.0.0.1:{port}");
    let args = ["--signing-passphrase-file", p, "--mavlink", udpin.as_str()];
    let d = Daemon::start(&args);
    let stored = wait_open_store(&phrase);
    d.kill();
    let floor = stored_timestamp(&stored).expect("a stored timestamp") + 20 * 100_000;

    let d = Daemon::start(&args);
    // The ground station's stamps start at its own start time: now.
    let started = stamp(0);
    let gcs = format!("udpout:127.0.0.1:{port}");
    let r = client(
        &gcs,
        &[
            "--key",
            &key,
            "--hello",
            "--timeout",
            "15",
            "set",
            "CTL_K1",
            "2.5",
        ],
    );
    assert!(
        started < floor,
        "the client started after the floor: the lockout was not exercised"
    );
    assert!(
        r["value"].as_f64().is_some_and(|v| (v - 2.5).abs() < 1e-6),
        "a signed set from a ground station under the floor never took effect: {r}"
    );
    let s = d.stop();
    assert_eq!(s["state"], "ARMED", "{s}");
    for path in [phrase.clone(), store_path(&phrase)] {
        let _ = std::fs::remove_file(path);
    }
}

/// A store that cannot be written is refused at start with the fix (tests run as
/// root, so a directory in the place of the store's temporary file stands in
/// for a read-only disk); `mavlink.signing_store` puts it somewhere writable.
#[test]
fn a_signing_store_that_cannot_be_written_is_refused_at_start() {
    let phrase = temp_path("passphrase-readonly");
    std::fs::write(&phrase, "read only\n").unwrap();
    let p = phrase.to_str().unwrap();
    let mut saving = store_path(&phrase).into_os_string();
    saving.push(".saving");
    let saving = std::path::PathBuf::from(saving);
    std::fs::create_dir_all(&saving).unwrap();
    let port = free_udp_port();
    let out = run_with_timeout(
        aero_tests::procs::command("aero").args([
            "run",
            "--quiet",
            "--shared",
            "off",
            "--no-save",
            "--mavlink",
            &format!("udpout:127.0.0.1:{port}"),
            "--signing-passphrase-file",
            p,
        ]),
        Duration::from_secs(60),
    );
    assert!(!out.status.success(), "{out}");
    for want in [
        "cannot write the signing store",
        "mavlink.signing_store",
        "Signing does not start without it",
    ] {
        assert!(out.stderr.contains(want), "{want:?} not said: {out}");
    }

    // The setting: a writable place, used and written.
    let elsewhere = temp_path("store-elsewhere");
    let d = Daemon::start_with(
        &["--signing-passphrase-file", p],
        &format!(
            "[mavlink]\nsigning_store = {:?}\n",
            elsewhere.to_str().unwrap()
        ),
    );
    let t0 = Instant::now();
    while !elsewhere.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no store at {elsewhere:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // Running (heard and obeyed), not only started, before it is stopped.
    let key = hex(&key_from_passphrase("read only"));
    let r = client(&d.gcs(), &["--key", &key, "set", "CTL_K1", "2.5"]);
    assert!((num(&r["value"]) - 2.5).abs() < 1e-6, "{r}");
    d.stop();
    let text = std::fs::read_to_string(&elsewhere).unwrap();
    assert!(stored_timestamp(&text).is_some(), "{text}");
    let _ = std::fs::remove_dir_all(&saving);
    for path in [phrase.clone(), elsewhere] {
        let _ = std::fs::remove_file(path);
    }
}
