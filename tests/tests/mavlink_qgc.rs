//! `aero run` as QGroundControl connects to it: its order, its timeouts
//! (tests/python/qgc_connect.py), and nothing read aloud that needs no one.

use aero_controller::daemon::params::param_defs;
use aero_tests::mav::*;
use std::time::Duration;

const MAV_RESULT_ACCEPTED: u64 = 0;
const MAV_RESULT_UNSUPPORTED: u64 = 3;

/// Runs the QGC-order script and checks what every connect must give, signed
/// or not (`extra` goes before the script's own flags).
pub fn qgc_connects(d: &Daemon, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["--connect".to_owned(), d.gcs()];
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
    let r = qgc_connects(&d, &[]);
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
