//! A ground station that is absent, or one that floods, costs the control loop
//! nothing: the daemon keeps its 1000 samples per second of device time, drops no
//! record, and still answers a well-behaved client afterwards.

use std::net::UdpSocket;
use std::time::Duration;

use aero_bridge::mav::mavlink::dialects::common::*;
use aero_bridge::mav::mavlink::types::CharArray;
use aero_bridge::mav::mavlink::{MAVLinkV2MessageRaw, MavHeader};
use aero_tests::mav::*;

/// From one of 200 invented ground stations (sysid 2..=201), so that the vehicle's
/// one-list-per-requester-per-second limit does not make the flood cheap.
fn frame(i: u32, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let h = MavHeader {
        system_id: 2 + i % 200,
        component_id: 190,
        sequence: i as u8,
    };
    raw.serialize_message(h, msg);
    raw.raw_bytes().to_vec()
}

#[test]
fn absent_and_flooding_ground_stations_cost_the_loop_nothing() {
    let absent = free_udp_port();
    let flood_port = free_udp_port();
    let csv = temp_path("flood").with_extension("csv");
    let d = Daemon::start(&[
        "--mavlink",
        &format!("udpout:127.0.0.1:{absent}"),
        "--mavlink",
        &format!("udpin:127.0.0.1:{flood_port}"),
        "--record",
        csv.to_str().unwrap(),
    ]);
    // Let the daemon bind its endpoints before we aim at one.
    std::thread::sleep(Duration::from_millis(500));

    // Each PARAM_REQUEST_LIST asks for every parameter; a tenth are sets (which go
    // through the daemon's request queue). Never read: our receive buffer fills and
    // the daemon's answers to us are dropped by the kernel or its own queues.
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
    });
    let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 1.7,
        target_system: 1,
        target_component: 1,
        param_id: CharArray::from("CTL_K1"),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    });
    let mut sent = 0u32;
    // ~3 s of flood: bursts as fast as the socket takes them, with pauses so that
    // the flood overlaps the whole run rather than one instant of it.
    for i in 0..30_000u32 {
        let f = frame(i, if i % 10 == 0 { &set } else { &list });
        if sock.send_to(&f, ("127.0.0.1", flood_port)).is_ok() {
            sent += 1;
        }
        if i % 1000 == 999 {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    assert!(sent >= 27_000, "only {sent} of 30000 flood datagrams left");
    // The vehicle did serve the flood (so the load was real): answers are waiting.
    sock.set_nonblocking(true).unwrap();
    let mut buf = [0u8; 300];
    let mut answers = 0;
    while let Ok(n) = sock.recv(&mut buf) {
        // PARAM_VALUE (22) in a MAVLink 2 frame: message id in bytes 7..10.
        if n > 10 && buf[0] == 0xFD && buf[7..10] == [22, 0, 0] {
            answers += 1;
        }
    }
    assert!(answers > 0, "the vehicle never answered the flood");

    // A well-behaved client on the other endpoint is still served.
    let out = ground(&["get", "CTL_K2", "--connect", &d.gcs(), "--json"]);
    assert!(out.status.success(), "{out}");
    assert_eq!(out.json()["value"], 7.0, "{out}");

    let s = d.stop();
    assert_loop_kept_its_rate(&s, 2.0);
    assert_eq!(s["state"], "ARMED", "{s}");
    assert_eq!(s["transitions"], 1, "{s}");
    assert_eq!(s["records_dropped"], 0, "{s}");
    assert_eq!(s["records_written"], s["samples"], "{s}");
    eprintln!(
        "under the flood ({answers} PARAM_VALUE answers left unread): {} samples in {:.2} s device time, turnaround p99 {} µs, compute p99 {} µs",
        s["samples"], s["device_time_s"], s["turnaround"]["p99_us"], s["compute"]["p99_us"]
    );
    let _ = std::fs::remove_file(&csv);
}
