//! The vehicle side against a real pymavlink ground station (tests/python/mav_client.py).

mod mav_support;

use std::sync::atomic::Ordering;

use aero_bridge::mav::{BOARD_VALUES, NAMED_VALUES, VehicleState};
use mav_support::*;

fn rate(v: &serde_json::Value, msg: &str) -> f64 {
    v["counts"][msg].as_f64().unwrap_or(0.0) / v["seconds"].as_f64().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeat_streams_and_named_values() {
    let v = TestVehicle::start(|_| {}).await;
    let r = client(&v.gcs(), &["observe", "--seconds", "2.5"]).await;
    let hb = &r["heartbeat"];
    assert_eq!(hb["type"], 0, "MAV_TYPE_GENERIC: {r}");
    assert_eq!(hb["autopilot"], 0, "MAV_AUTOPILOT_GENERIC");
    assert_eq!(hb["base_mode"].as_u64().unwrap() & 128, 0, "disarmed");
    assert_eq!(hb["system_status"], 3, "MAV_STATE_STANDBY");
    assert_eq!(
        (hb["sysid"].as_u64(), hb["compid"].as_u64()),
        (Some(1), Some(1))
    );
    assert_eq!(hb["mavlink_version"], 3);

    let att = rate(&r, "ATTITUDE");
    assert!(
        (25.0..=75.0).contains(&att),
        "ATTITUDE {att} Hz, configured 50: {r}"
    );
    let hb_rate = rate(&r, "HEARTBEAT");
    assert!((0.3..=3.0).contains(&hb_rate), "HEARTBEAT {hb_rate} Hz");
    // The stand-in is a HIL board: its currents and rates come beside the values.
    let nv = rate(&r, "NAMED_VALUE_FLOAT") / (NAMED_VALUES.len() + BOARD_VALUES.len()) as f64;
    assert!(
        (4.0..=16.0).contains(&nv),
        "named values {nv} Hz, configured 10"
    );

    for n in NAMED_VALUES {
        assert!(r["named"].get(n).is_some(), "named value {n} missing: {r}");
    }
    let kpp = r["named"]["KPP_HAT"].as_f64().unwrap();
    assert!((kpp - f64::from(KPP_HAT)).abs() < 1e-6);
    assert_eq!(r["named"]["THETA_REF"].as_f64().unwrap(), 0.25);
    assert_eq!(r["named"]["V_YAW"].as_f64().unwrap(), -1.5);
    let board = [
        BOARD.motor_current_a[0],
        BOARD.motor_current_a[1],
        BOARD.axis_rate_rad_s[0],
        BOARD.axis_rate_rad_s[1],
    ];
    for (n, want) in BOARD_VALUES.iter().zip(board) {
        assert_eq!(r["named"][*n].as_f64(), Some(want), "{n}: {r}");
    }
    let imu = &r["last"]["SCALED_IMU"];
    let gyro: Vec<i64> = ["xgyro", "ygyro", "zgyro"]
        .iter()
        .map(|k| {
            imu[*k]
                .as_i64()
                .unwrap_or_else(|| panic!("SCALED_IMU {k}: {r}"))
        })
        .collect();
    assert_eq!(gyro, [125, -500, 2000], "mrad/s");

    let att = &r["last"]["ATTITUDE"];
    assert_eq!(att["roll"].as_f64().unwrap(), 0.0);
    assert!(att["pitch"].as_f64().unwrap().abs() <= 0.2 + 1e-6);
    assert!(att["yaw"].as_f64().unwrap().abs() <= std::f64::consts::PI + 1e-6);

    // The stand-in loses 1 % of rig frames: drop_rate_comm is in centi-percent.
    let ss = &r["last"]["SYS_STATUS"];
    let drop = ss["drop_rate_comm"].as_u64().unwrap();
    assert!((80..=120).contains(&drop), "drop_rate_comm {drop}: {ss}");
    assert!(ss["errors_comm"].as_u64().unwrap() > 0);
    assert_eq!(
        ss["load"].as_u64().unwrap(),
        150,
        "p99 150 us of a 1000 us period"
    );
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn set_message_interval_changes_the_attitude_rate() {
    let v = TestVehicle::start(|_| {}).await;
    // 511 SET_MESSAGE_INTERVAL: ATTITUDE (30) every 100 ms.
    let r = client(&v.gcs(), &["command", "511", "30", "100000"]).await;
    assert_eq!(r["result"], 0, "{r}");
    let r = client(&v.gcs(), &["observe", "--seconds", "2.5"]).await;
    let att = rate(&r, "ATTITUDE");
    assert!(
        (4.0..=20.0).contains(&att),
        "ATTITUDE {att} Hz after asking for 10: {r}"
    );
    // -1 disables.
    let r = client(&v.gcs(), &["command", "511", "30", "-1"]).await;
    assert_eq!(r["result"], 0);
    let r = client(&v.gcs(), &["observe", "--seconds", "1.5"]).await;
    assert!(
        rate(&r, "ATTITUDE") < 2.0,
        "disabled ATTITUDE still flowing: {r}"
    );
    // Disabling HEARTBEAT is refused.
    let r = client(&v.gcs(), &["command", "511", "0", "-1"]).await;
    assert_eq!(r["result"], 2, "DENIED: {r}");
    assert!(said(&r, &["HEARTBEAT"]), "{r}");
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_parameter_fetch_is_consistent() {
    let v = TestVehicle::start(|_| {}).await;
    let r = client(&v.gcs(), &["params"]).await;
    let n = test_params().len();
    assert_eq!(
        r["counts"],
        serde_json::json!([n]),
        "one param_count for all: {r}"
    );
    let idx: Vec<u64> = (0..n as u64).collect();
    assert_eq!(r["indices"], serde_json::json!(idx));
    assert_eq!(r["types"], serde_json::json!([9]), "MAV_PARAM_TYPE_REAL32");
    let names: Vec<String> = test_params().into_iter().map(|p| p.name).collect();
    assert_eq!(r["names_by_index"], serde_json::json!(names));
    assert_eq!(
        r["params"]["KP_THETA"].as_f64().unwrap(),
        f64::from(KP_DEFAULT)
    );
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn param_read_by_name_and_by_index() {
    let v = TestVehicle::start(|_| {}).await;
    let r = client(&v.gcs(), &["get", "--name", "KP_PSI"]).await;
    assert_eq!(r["name"], "KP_PSI");
    assert_eq!(r["index"], 2);
    assert_eq!(r["value"].as_f64().unwrap(), 1.5);
    let r = client(&v.gcs(), &["get", "--index", "6"]).await;
    assert_eq!(r["name"], "REF_AMPLITUDE_16", "16-char name intact: {r}");
    let r = client(&v.gcs(), &["get", "--name", "NO_SUCH"]).await;
    assert!(r["value"].is_null());
    // MAV_PARAM_ERROR_DOES_NOT_EXIST, not a text to parse.
    assert_eq!(
        r["param_errors"],
        serde_json::json!([["NO_SUCH", 1]]),
        "{r}"
    );
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn param_set_accepted_and_reflected() {
    let v = TestVehicle::start(|_| {}).await;
    let r = client(&v.gcs(), &["set", "KP_THETA", "3.5"]).await;
    assert_eq!(r["value"].as_f64().unwrap(), 3.5, "{r}");
    assert_eq!(
        v.sets_seen.lock().unwrap().as_slice(),
        &[("KP_THETA".to_owned(), 3.5)]
    );
    let r = client(&v.gcs(), &["get", "--name", "KP_THETA"]).await;
    assert_eq!(r["value"].as_f64().unwrap(), 3.5);
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn param_set_out_of_range_or_unsafe_is_rejected_unchanged() {
    let v = TestVehicle::start(|_| {}).await;
    let r = client(&v.gcs(), &["set", "KP_THETA", "1000"]).await;
    assert_eq!(
        r["value"].as_f64().unwrap(),
        f64::from(KP_DEFAULT),
        "unchanged: {r}"
    );
    assert!(said(&r, &["KP_THETA", "outside"]), "{r}");
    assert!(
        v.sets_seen.lock().unwrap().is_empty(),
        "range is checked before the daemon"
    );

    // The daemon's own refusal (VMAX while armed) comes back the same way.
    *v.state.lock().unwrap() = VehicleState::Armed;
    let r = client(&v.gcs(), &["set", "VMAX", "20"]).await;
    assert_eq!(r["value"].as_f64().unwrap(), 12.0, "{r}");
    assert!(said(&r, &["unsafe while armed"]), "{r}");

    let r = client(&v.gcs(), &["set", "NO_SUCH", "1"]).await;
    assert!(r["value"].is_null());
    assert_eq!(
        r["param_errors"],
        serde_json::json!([["NO_SUCH", 1]]),
        "{r}"
    );
    assert!(v.counters.snapshot().requests_rejected >= 3);
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arm_disarm_acked_and_shown_in_heartbeat() {
    let v = TestVehicle::start(|_| {}).await;
    let r = client(&v.gcs(), &["command", "400", "1", "--heartbeat-after"]).await;
    assert_eq!(r["result"], 0, "ACCEPTED: {r}");
    let hb = &r["heartbeat_after"];
    assert_eq!(hb["base_mode"].as_u64().unwrap() & 128, 128, "{r}");
    assert_eq!(hb["system_status"], 4, "MAV_STATE_ACTIVE");
    assert!(said(&r, &["ARMED"]), "transition text: {r}");

    let r = client(&v.gcs(), &["command", "400", "0", "--heartbeat-after"]).await;
    assert_eq!(r["result"], 0);
    assert_eq!(r["heartbeat_after"]["base_mode"].as_u64().unwrap() & 128, 0);

    v.arm_allowed.store(false, Ordering::SeqCst);
    let r = client(&v.gcs(), &["command", "400", "1", "--heartbeat-after"]).await;
    assert_eq!(r["result"], 2, "DENIED: {r}");
    assert!(said(&r, &["rig link not healthy"]), "{r}");
    assert_eq!(r["heartbeat_after"]["base_mode"].as_u64().unwrap() & 128, 0);

    let r = client(&v.gcs(), &["command", "400", "7"]).await;
    assert_eq!(r["result"], 2, "param1 neither 0 nor 1: {r}");
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn request_message_and_unsupported_commands() {
    let v = TestVehicle::start(|_| {}).await;
    // 512 REQUEST_MESSAGE for AUTOPILOT_VERSION (148), addressed to component 1.
    let r = client(
        &v.gcs(),
        &[
            "command",
            "512",
            "148",
            "--target-component",
            "1",
            "--expect",
            "AUTOPILOT_VERSION",
        ],
    )
    .await;
    assert_eq!(r["result"], 0, "{r}");
    let caps = r["expected"]["capabilities"]
        .as_u64()
        .expect("AUTOPILOT_VERSION sent");
    assert_ne!(caps & 8192, 0, "MAV_PROTOCOL_CAPABILITY_MAVLINK2");

    let r = client(&v.gcs(), &["command", "512", "1", "--expect", "SYS_STATUS"]).await;
    assert_eq!(r["result"], 0);
    assert!(r["expected"].is_object(), "SYS_STATUS on request: {r}");

    // 176 MAV_CMD_DO_SET_MODE: a real command we do not implement.
    let r = client(&v.gcs(), &["command", "176", "1", "0"]).await;
    assert_eq!(r["result"], 3, "UNSUPPORTED: {r}");
    // A command for another system is not ours to answer.
    let r = client(
        &v.gcs(),
        &[
            "--reply-timeout",
            "1",
            "command",
            "176",
            "--target-component",
            "9",
        ],
    )
    .await;
    assert!(
        r["result"].is_null(),
        "answered a command for component 9: {r}"
    );
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn signing_right_key_accepted_wrong_key_and_unsigned_rejected() {
    let key = [0x5Au8; 32];
    let hex = "5a".repeat(32);
    let wrong = "a5".repeat(32);
    let v = TestVehicle::start(|c| c.signing_key = Some(key)).await;

    let r = client(
        &v.gcs(),
        &["--key", &hex, "command", "400", "1", "--heartbeat-after"],
    )
    .await;
    assert_eq!(r["result"], 0, "right key: {r}");
    assert_eq!(
        r["heartbeat_after"]["base_mode"].as_u64().unwrap() & 128,
        128
    );
    assert_eq!(v.arms_seen.load(Ordering::SeqCst), 1);
    let r = client(&v.gcs(), &["--key", &hex, "set", "KP_THETA", "4"]).await;
    assert_eq!(r["value"].as_f64().unwrap(), 4.0, "{r}");

    // A wrong key cannot even read us; its requests are dropped and counted.
    let before = v.counters.snapshot();
    let r = client(&v.gcs(), &wrong_key_args(&wrong, &["command", "400", "0"])).await;
    assert!(r["result"].is_null(), "wrong key got an answer: {r}");
    let after = v.counters.snapshot();
    assert!(
        after.rx_bad_signature > before.rx_bad_signature,
        "{after:?}"
    );
    assert_eq!(
        *v.state.lock().unwrap(),
        VehicleState::Armed,
        "wrong key disarmed us"
    );

    // Unsigned: told no, counted, nothing reaches the daemon.
    let r = client(&v.gcs(), &["command", "400", "0"]).await;
    assert_eq!(r["result"], 2, "unsigned DENIED: {r}");
    assert!(said(&r, &["unsigned"]), "{r}");
    let r = client(&v.gcs(), &["set", "KP_THETA", "9"]).await;
    assert_eq!(
        r["value"].as_f64().unwrap(),
        4.0,
        "unsigned set left it unchanged: {r}"
    );
    let c = v.counters.snapshot();
    assert!(c.rx_unsigned_rejected >= 2, "{c:?}");
    assert_eq!(*v.state.lock().unwrap(), VehicleState::Armed);
    assert_eq!(v.sets_seen.lock().unwrap().len(), 1);
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_datagrams_are_ignored_while_telemetry_flows() {
    let v = TestVehicle::start(|_| {}).await;
    let r = client(&v.gcs(), &["observe", "--seconds", "3", "--garbage", "60"]).await;
    let sent = r["garbage_sent"].as_u64().unwrap();
    assert!(sent >= 50, "{r}");
    let att = rate(&r, "ATTITUDE");
    assert!(
        (25.0..=75.0).contains(&att),
        "ATTITUDE {att} Hz under garbage: {r}"
    );
    let c = v.counters.snapshot();
    assert!(
        c.rx_garbage_datagrams >= sent * 9 / 10,
        "{c:?} vs {sent} sent"
    );
    assert!(c.rx_garbage_bytes >= c.rx_garbage_datagrams);
    // Still answering afterwards.
    let r = client(&v.gcs(), &["get", "--name", "KD_PSI"]).await;
    assert!((r["value"].as_f64().unwrap() - 0.6).abs() < 1e-6, "{r}");
    v.stop().await;
}

/// An endpoint given the `radio` profile streams at its rates, and says so when
/// asked (MESSAGE_INTERVAL through REQUEST_MESSAGE, as QGC's inspector asks).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_radio_profile_endpoint_reports_the_radio_rates() {
    const MAV_CMD_REQUEST_MESSAGE: &str = "512";
    let interval = |r: &serde_json::Value| r["expected"]["interval_us"].as_i64();
    let ask = ["command", MAV_CMD_REQUEST_MESSAGE, "244", "30"];
    let ask: Vec<&str> = ask
        .into_iter()
        .chain(["--expect", "MESSAGE_INTERVAL"])
        .collect();

    let full = TestVehicle::start(|_| {}).await;
    let r = client(&full.gcs(), &ask).await;
    assert_eq!(interval(&r), Some(20_000), "ATTITUDE at 50 Hz: {r}");
    full.stop().await;

    let radio =
        TestVehicle::start(|c| c.endpoints[0].profile = Some(aero_bridge::mav::Profile::Radio))
            .await;
    let r = client(&radio.gcs(), &ask).await;
    let want = (1e6 / aero_bridge::mav::RADIO_RATES.attitude_hz) as i64;
    assert_eq!(interval(&r), Some(want), "ATTITUDE at the radio rate: {r}");
    radio.stop().await;
}
