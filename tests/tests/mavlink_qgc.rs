//! `aero run` as QGroundControl connects to it: its order, its timeouts
//! (tests/python/qgc_connect.py), and nothing read aloud that needs no one.

use aero_controller::daemon::params::param_defs;
use aero_tests::mav::*;
use std::time::Duration;

const MAV_RESULT_ACCEPTED: u64 = 0;
const MAV_RESULT_UNSUPPORTED: u64 = 3;

/// Runs the QGC-order script on `conn` and checks what every connect must give,
/// signed or not (`extra` goes before the script's own flags).
fn qgc_connects(conn: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["--connect".to_owned(), conn.to_owned()];
    args.extend(extra.iter().map(|s| s.to_string()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let r = run_py("qgc_connect.py", &args, Duration::from_secs(60));
    assert_eq!(
        r["stalls"],
        serde_json::json!([]),
        "a step hit QGC's timeout: {r}"
    );
    assert_eq!(r["ok"], true, "{r}");
    r
}

#[test]
fn qgc_connect_sequence_without_stalls_or_spoken_storm() {
    let d = Daemon::start(&[]);
    let r = qgc_connects(&d.gcs(), &[]);
    assert_eq!(r["heartbeat_compid"], 1, "{r}");
    assert_eq!(r["protocol_version"], 200, "MAVLink 2 announced: {r}");
    assert_eq!(r["uid"], 0, "no made-up uid: {r}");
    assert_eq!(
        r["component_information_result"], MAV_RESULT_UNSUPPORTED,
        "{r}"
    );
    assert_eq!(r["mode_name"], "Track", "{r}");
    let n = param_defs(&daemon_config("")).len() as u64;
    assert_eq!(r["param_count"], n, "{r}");
    assert_eq!(r["params_received"], n, "{r}");
    for list in ["mission_list", "fence_list", "rally_list"] {
        assert_eq!(r[list], 0, "{list}: no mission of any kind: {r}");
    }
    // EKF_IDENT = 0.3 is not one of 0, 1, 2: the value stays 1 (direct) every time,
    // and the reason is given once, not once per resend.
    assert_eq!(
        r["refused_echoes"],
        serde_json::json!([1.0, 1.0, 1.0]),
        "{r}"
    );
    let refusals = r["refusal_texts"].as_array().map_or(0, Vec::len);
    assert_eq!(refusals, 1, "one explanation for three resends: {r}");
    assert_eq!(r["attitude_interval_us"], 20_000, "ATTITUDE at 50 Hz: {r}");
    assert_eq!(r["arm_result"], MAV_RESULT_ACCEPTED, "{r}");
    // A healthy connect leaves nothing for QGC to read aloud.
    assert_eq!(r["spoken"], serde_json::json!([]), "spoken: {r}");
    d.stop();
}

/// A 57600-baud radio: `tests/python/radio_relay.py` between a pty and UDP,
/// killed on drop.
struct Radio {
    child: std::process::Child,
    /// The pty the vehicle opens as `serial:PATH:57600`.
    path: String,
    /// Where the ground station listens (`udpin:`).
    gcs: String,
}

impl Radio {
    fn start() -> Self {
        use std::io::BufRead;
        require_pymavlink();
        let port = free_udp_port();
        let mut child = std::process::Command::new("python3")
            .arg(script("radio_relay.py"))
            .args(["--to", &format!("127.0.0.1:{port}"), "--seconds", "90"])
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("start radio_relay.py");
        let mut line = String::new();
        let out = child.stdout.take().expect("relay stdout");
        std::io::BufReader::new(out)
            .read_line(&mut line)
            .expect("the relay prints its pty");
        Self {
            child,
            path: line.trim().to_owned(),
            gcs: format!("udpin:127.0.0.1:{port}"),
        }
    }
}

impl Drop for Radio {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The whole QGC connect, parameter list and arm/ack round trip included, over
/// the radio within QGC's timeouts; `signed` with a passphrase on both ends.
fn qgc_over_a_radio(signed: bool) {
    let radio = Radio::start();
    let serial = format!("serial:{}:57600", radio.path);
    let phrase = temp_path("radio-passphrase");
    std::fs::write(&phrase, "over the air\n").unwrap();
    let key: String = aero_bridge::mav::signing::key_from_passphrase("over the air")
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let mut args = vec!["--mavlink", &serial];
    let p = phrase.to_str().unwrap();
    if signed {
        args.extend(["--signing-passphrase-file", p]);
    }
    let d = Daemon::start(&args);
    let extra: Vec<&str> = if signed { vec!["--key", &key] } else { vec![] };
    let r = qgc_connects(&radio.gcs, &extra);
    assert_eq!(r["params_received"], r["param_count"], "{r}");
    assert_eq!(r["arm_result"], MAV_RESULT_ACCEPTED, "{r}");
    d.stop();
    let _ = std::fs::remove_file(&phrase);
    let _ = std::fs::remove_file(aero_bridge::mav::signing::store_path(&phrase));
}

#[test]
fn qgc_over_a_57600_baud_radio_unsigned() {
    qgc_over_a_radio(false);
}

#[test]
fn qgc_over_a_57600_baud_radio_signed() {
    qgc_over_a_radio(true);
}
