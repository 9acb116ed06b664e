//! pymavlink against the real daemon: `aero run` on its built-in simulated rig.

use aero_bridge::mav::mavlink::dialects::common::{
    MavAutopilot, MavModeFlag, MavParamType, MavProtocolCapability, MavResult, MavState, MavType,
};
use aero_controller::daemon::params::param_defs;
use aero_tests::mav::*;

// The common dialect's numbers (the mavlink crate's, not ours), as pymavlink's
// JSON carries them.
const MAV_TYPE_GENERIC: u64 = MavType::MAV_TYPE_GENERIC as u64;
const MAV_AUTOPILOT_GENERIC: u64 = MavAutopilot::MAV_AUTOPILOT_GENERIC as u64;
const MAV_STATE_STANDBY: u64 = MavState::MAV_STATE_STANDBY as u64;
const MAV_STATE_ACTIVE: u64 = MavState::MAV_STATE_ACTIVE as u64;
const ARMED: u64 = MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED.bits() as u64;
const MAV_RESULT_ACCEPTED: u64 = MavResult::MAV_RESULT_ACCEPTED as u64;
const MAV_PARAM_TYPE_REAL32: u64 = MavParamType::MAV_PARAM_TYPE_REAL32 as u64;
const MAV_PROTOCOL_CAPABILITY_MAVLINK2: u64 =
    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2.bits();

fn num(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn live_vehicle_heartbeat_attitude_parameters_and_version() {
    // A non-default ATTITUDE rate, so the rate seen is the one configured.
    let more = "[mavlink]\nattitude_hz = 20.0\n";
    let d = Daemon::start_with(&[], more);
    let r = client(&d.gcs(), &["observe", "--seconds", "3"]);
    let hb = &r["heartbeat"];
    assert_eq!(hb["type"], MAV_TYPE_GENERIC, "{r}");
    assert_eq!(hb["autopilot"], MAV_AUTOPILOT_GENERIC, "{r}");
    assert_eq!(
        (hb["sysid"].as_u64(), hb["compid"].as_u64()),
        (Some(1), Some(1))
    );
    assert_eq!(hb["mavlink_version"], 3, "{r}");
    // The first heartbeat may predate the auto-arm; the last one may not.
    let last = &r["last"]["HEARTBEAT"];
    assert_eq!(last["base_mode"].as_u64().unwrap() & ARMED, ARMED, "{r}");
    assert_eq!(last["system_status"], MAV_STATE_ACTIVE, "{r}");
    let att = rate(&r, "ATTITUDE");
    // Low bound loose: on a loaded machine the Python client itself falls behind
    // (the daemon's own tlog holds the exact rate, see mavlink_mavproxy_tlog.rs);
    // the high bound tells 20 Hz from the default 50.
    assert!(
        (8.0..=28.0).contains(&att),
        "ATTITUDE at {att:.1} Hz, configured 20: {r}"
    );
    let hb_rate = rate(&r, "HEARTBEAT");
    assert!(
        (0.5..=2.0).contains(&hb_rate),
        "HEARTBEAT at {hb_rate:.2} Hz: {r}"
    );
    for name in aero_bridge::mav::NAMED_VALUES {
        let v = &r["named"][name];
        assert!(v.as_f64().is_some_and(f64::is_finite), "{name} = {v}: {r}");
    }
    // The EKF's gain estimate is a physical gain, not a placeholder.
    let kpp = num(&r["named"]["KPP_HAT"]);
    assert!((0.001..0.1).contains(&kpp), "KPP_HAT {kpp}: {r}");

    let want = param_defs(&daemon_config(more));
    let p = client(&d.gcs(), &["params"]);
    assert_eq!(p["counts"], serde_json::json!([want.len()]), "{p}");
    let indices: Vec<u64> = (0..want.len() as u64).collect();
    assert_eq!(p["indices"], serde_json::json!(indices), "{p}");
    assert_eq!(
        p["types"],
        serde_json::json!([MAV_PARAM_TYPE_REAL32]),
        "{p}"
    );
    let names: Vec<&str> = want.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(p["names_by_index"], serde_json::json!(names), "{p}");
    for def in &want {
        let got = num(&p["params"][&def.name]);
        assert!(
            (got - f64::from(def.value)).abs() <= 1e-6 * f64::from(def.value).abs().max(1.0),
            "{} = {got}, daemon default {}",
            def.name,
            def.value
        );
    }

    let v = client(
        &d.gcs(),
        &["command", "512", "148", "--expect", "AUTOPILOT_VERSION"],
    );
    assert_eq!(v["result"], MAV_RESULT_ACCEPTED, "{v}");
    let caps = v["expected"]["capabilities"]
        .as_u64()
        .expect("AUTOPILOT_VERSION sent");
    assert_eq!(
        caps & MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        "{v}"
    );

    let s = d.stop();
    assert_loop_kept_its_rate(&s, 2.0);
    assert_eq!(s["state"], "ARMED", "{s}");
}

#[test]
fn a_set_changes_behaviour_bad_and_unsafe_sets_are_refused_arm_disarm_acked() {
    let d = Daemon::start(&[]);
    let g = d.gcs();

    // Move the pitch reference's centre to 0.3 rad: the reference jumps there and
    // the rig follows it.
    let before = client(&g, &["observe", "--seconds", "1"]);
    let theta_ref = num(&before["named"]["THETA_REF"]);
    assert!(
        theta_ref.abs() < 0.05,
        "default reference is a small sine: {before}"
    );
    let r = client(&g, &["set", "REF_P_OFS", "0.3"]);
    assert!((num(&r["value"]) - 0.3).abs() < 1e-6, "{r}");
    let after = client(&g, &["observe", "--seconds", "3"]);
    let theta_ref = num(&after["named"]["THETA_REF"]);
    assert!(
        (0.25..=0.35).contains(&theta_ref),
        "THETA_REF {theta_ref}: {after}"
    );
    let pitch = num(&after["last"]["ATTITUDE"]["pitch"]);
    assert!(
        pitch > 0.15,
        "pitch {pitch} rad did not follow the reference to 0.3: {after}"
    );

    // Out of range: unchanged value and a reason.
    let r = client(&g, &["set", "CTL_K1", "1000"]);
    assert!((num(&r["value"]) - 1.7).abs() < 1e-6, "{r}");
    assert!(said(&r, &["CTL_K1", "outside"]), "{r}");

    // A limit that guards the rig cannot be widened or narrowed while armed.
    let r = client(&g, &["set", "SAFE_PITCH_DEG", "45"]);
    assert!(
        (num(&r["value"]) - 60.0).abs() < 1e-6,
        "changed while armed: {r}"
    );
    assert!(said(&r, &["SAFE_PITCH_DEG", "rejected"]), "{r}");

    let r = client(&g, &["command", "400", "0", "--heartbeat-after"]);
    assert_eq!(r["result"], MAV_RESULT_ACCEPTED, "disarm: {r}");
    assert_eq!(
        r["heartbeat_after"]["base_mode"].as_u64().unwrap() & ARMED,
        0,
        "{r}"
    );
    assert_eq!(
        r["heartbeat_after"]["system_status"], MAV_STATE_STANDBY,
        "{r}"
    );
    let r = client(&g, &["set", "SAFE_PITCH_DEG", "45"]);
    assert!(
        (num(&r["value"]) - 45.0).abs() < 1e-6,
        "refused while disarmed: {r}"
    );
    let r = client(&g, &["command", "400", "1", "--heartbeat-after"]);
    assert_eq!(r["result"], MAV_RESULT_ACCEPTED, "arm: {r}");
    assert_eq!(
        r["heartbeat_after"]["base_mode"].as_u64().unwrap() & ARMED,
        ARMED,
        "{r}"
    );
    assert_eq!(
        r["heartbeat_after"]["system_status"], MAV_STATE_ACTIVE,
        "{r}"
    );

    let s = d.stop();
    assert_loop_kept_its_rate(&s, 3.0);
    assert_eq!(s["state"], "ARMED", "{s}");
    // disarm + arm on top of the auto-arm.
    assert_eq!(s["transitions"], 3, "{s}");
}

#[test]
fn signing_right_key_accepted_wrong_key_and_unsigned_rejected() {
    let key = temp_path("signing-key");
    let hex = "3c".repeat(32);
    let wrong = "c3".repeat(32);
    std::fs::write(&key, &hex).unwrap();
    let d = Daemon::start(&["--signing-key", key.to_str().unwrap()]);
    let g = d.gcs();

    let r = client(&g, &["--key", &hex, "observe", "--seconds", "1"]);
    assert_eq!(r["heartbeat"]["signed"], true, "{r}");
    let r = client(&g, &["--key", &hex, "set", "CTL_K1", "2.5"]);
    assert!((num(&r["value"]) - 2.5).abs() < 1e-6, "right key: {r}");

    // A wrong key cannot verify the vehicle (sees nothing) and is not obeyed.
    let r = client(&g, &wrong_key_args(&wrong, &["set", "CTL_K1", "9"]));
    assert!(r["value"].is_null(), "wrong key got an answer: {r}");
    let r = client(&g, &wrong_key_args(&wrong, &["command", "400", "0"]));
    assert!(r["result"].is_null(), "wrong key got an ack: {r}");

    // Unsigned: read-only traffic is served, a set is refused with a reason.
    let r = client(&g, &["set", "CTL_K1", "9"]);
    assert!(
        (num(&r["value"]) - 2.5).abs() < 1e-6,
        "unsigned set applied: {r}"
    );
    assert!(said(&r, &["unsigned"]), "{r}");

    let r = client(&g, &["--key", &hex, "get", "--name", "CTL_K1"]);
    assert!((num(&r["value"]) - 2.5).abs() < 1e-6, "{r}");
    let s = d.stop();
    assert_eq!(s["state"], "ARMED", "the wrong key disarmed us: {s}");
    assert_eq!(s["transitions"], 1, "{s}");
    let _ = std::fs::remove_file(&key);
}

#[test]
fn garbage_datagrams_are_ignored_while_the_loop_keeps_its_rate() {
    let d = Daemon::start(&[]);
    let r = client(&d.gcs(), &["observe", "--seconds", "3", "--garbage", "300"]);
    assert!(r["garbage_sent"].as_u64().unwrap() >= 250, "{r}");
    let att = rate(&r, "ATTITUDE");
    assert!(
        (15.0..=75.0).contains(&att),
        "ATTITUDE at {att:.1} Hz under garbage: {r}"
    );
    let r = client(&d.gcs(), &["get", "--name", "CTL_K2"]);
    assert!(
        (num(&r["value"]) - 7.0).abs() < 1e-6,
        "still answering: {r}"
    );
    let s = d.stop();
    assert_loop_kept_its_rate(&s, 3.0);
    assert_eq!(s["transitions"], 1, "garbage caused a transition: {s}");
}

/// The identification monitor over MAVLink: a constant reference excites nothing,
/// so the verdict goes from learning to lost within seconds; the change arrives as
/// an INFO text (shown, not spoken) and in NAV_CONTROLLER_OUTPUT.wp_dist.
#[test]
fn identification_changes_arrive_as_info_text_and_in_the_chartable_message() {
    const INFO: u64 = 6;
    let d = Daemon::start_with(
        &["--arm"],
        "[reference]\n\
         pitch = { shape = \"constant\", value = 0.0 }\n\
         yaw = { shape = \"constant\", value = 0.0 }\n",
    );
    let r = client(
        &d.gcs(),
        &[
            "observe",
            "--seconds",
            "30",
            "--until",
            "Identification: lost",
        ],
    );
    assert_eq!(r["until_seen"], true, "no 'lost' text: {r}");
    let lost = r["statustext_severities"]
        .as_array()
        .and_then(|a| {
            a.iter()
                .find(|t| t[1].as_str() == Some("Identification: lost"))
        })
        .cloned()
        .unwrap_or_default();
    assert_eq!(lost[0], INFO, "INFO: shown, not read aloud: {r}");
    // 2 = lost (docs/mavlink.md), charted beside the references and gains.
    assert_eq!(r["last"]["NAV_CONTROLLER_OUTPUT"]["wp_dist"], 2, "{r}");
    let summary = d.stop();
    assert_eq!(summary["id_state"], "lost", "{summary}");
}
