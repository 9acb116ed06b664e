//! Answers as the common dialect asks for them, on a real UDP socket, for what
//! the `mavlink` crate's types cannot hold: commands outside MAV_CMD get one
//! COMMAND_ACK `UNSUPPORTED` naming them; a message id that is not one gets
//! `DENIED`; a PARAM_SET with a `param_type` outside MAV_PARAM_TYPE a PARAM_ERROR;
//! and a bytewise INT32 PARAM_SET is taken as the integer it carries.

mod mav_support;

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use mav_support::*;
use mavlink::dialects::common::*;
use mavlink::types::CharArray;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, Message};

const UNSUPPORTED: u8 = 3;
const DENIED: u8 = 2;

/// A ground socket on the vehicle's `udpout` port, and where the vehicle sends from.
fn ground(port: u16) -> (UdpSocket, SocketAddr) {
    let s = UdpSocket::bind(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut buf = [0u8; 2048];
    let t0 = Instant::now();
    loop {
        if let Ok((_, from)) = s.recv_from(&mut buf) {
            return (s, from);
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "vehicle silent");
    }
}

/// A frame from 255/190, its payload changed by `patch` (CRC made again).
fn frame(msg: &MavMessage, patch: impl FnOnce(&mut [u8])) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let header = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    raw.serialize_message(header, msg);
    let len = usize::from(raw.payload_length());
    // Patch the full-length payload: put back what MAVLink 2 cut.
    let full = MavMessage::default_message_from_id(msg.message_id())
        .map(|_| 64)
        .unwrap_or(len);
    let mut payload = vec![0u8; full];
    payload[..len].copy_from_slice(raw.payload());
    patch(&mut payload);
    while payload.len() > 1 && payload.last() == Some(&0) {
        payload.pop();
    }
    let mut out = vec![
        0xFD,
        payload.len() as u8,
        0,
        0,
        0,
        255,
        190,
        (msg.message_id() & 0xFF) as u8,
        ((msg.message_id() >> 8) & 0xFF) as u8,
        (msg.message_id() >> 16) as u8,
    ];
    out.extend_from_slice(&payload);
    let crc = mavlink::calculate_crc(&out[1..], MavMessage::extra_crc(msg.message_id()));
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

fn command_long(command: u16, param1: f32, param2: f32) -> Vec<u8> {
    let m = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1,
        param2,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    frame(&m, |p| p[28..30].copy_from_slice(&command.to_le_bytes()))
}

fn command_int(command: u16) -> Vec<u8> {
    let m = MavMessage::COMMAND_INT(COMMAND_INT_DATA {
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    frame(&m, |p| p[28..30].copy_from_slice(&command.to_le_bytes()))
}

fn param_set(name: &str, value_bits: [u8; 4], param_type: u8) -> Vec<u8> {
    let m = MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 1.0,
        target_system: 1,
        target_component: 1,
        param_id: CharArray::from(name),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    });
    frame(&m, |p| {
        p[..4].copy_from_slice(&value_bits);
        p[22] = param_type;
    })
}

/// Reads until `want` picks something out of a frame (message id, payload with
/// its cut zeros back), or 10 s pass.
fn wait_for<T>(s: &UdpSocket, mut want: impl FnMut(u32, &[u8]) -> Option<T>) -> Option<T> {
    let mut buf = [0u8; 2048];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(10) {
        let Ok(n) = s.recv(&mut buf) else { continue };
        let mut found = None;
        let mut rest = &buf[..n];
        while rest.len() >= 12 && rest[0] == 0xFD {
            let len = usize::from(rest[1]);
            let signed = rest[2] & 1 != 0;
            let total = 12 + len + if signed { 13 } else { 0 };
            if rest.len() < total {
                break;
            }
            let id = u32::from_le_bytes([rest[7], rest[8], rest[9], 0]);
            let mut p = [0u8; 255];
            p[..len].copy_from_slice(&rest[10..10 + len]);
            if found.is_none() {
                found = want(id, &p);
            }
            rest = &rest[total..];
        }
        if found.is_some() {
            return found;
        }
    }
    None
}

/// The COMMAND_ACK result for `command`.
fn ack_for(s: &UdpSocket, command: u16) -> Option<u8> {
    wait_for(s, |id, p| {
        (id == 77 && u16::from_le_bytes([p[0], p[1]]) == command).then_some(p[2])
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_outside_the_dialect_get_unsupported_and_bad_message_ids_denied() {
    let v = TestVehicle::start(|_| {}).await;
    let (s, vehicle) = ground(v.port);
    for command in [42428u16, 31337, 65535, 0] {
        s.send_to(&command_long(command, 0.0, 0.0), vehicle)
            .unwrap();
        assert_eq!(
            ack_for(&s, command),
            Some(UNSUPPORTED),
            "COMMAND_LONG {command}"
        );
        s.send_to(&command_int(command), vehicle).unwrap();
        assert_eq!(
            ack_for(&s, command),
            Some(UNSUPPORTED),
            "COMMAND_INT {command}"
        );
    }
    // SET_MESSAGE_INTERVAL (511) and REQUEST_MESSAGE (512) with ids that are no
    // message: not taken as HEARTBEAT (0).
    for (command, id) in [
        (511u16, f32::NAN),
        (511, -1.0),
        (511, 0.5),
        (512, f32::NAN),
        (512, -1.0),
        (512, 99_999.0),
    ] {
        s.send_to(&command_long(command, id, 1000.0), vehicle)
            .unwrap();
        assert_eq!(
            ack_for(&s, command),
            Some(DENIED),
            "command {command} id {id}"
        );
    }
    // A stream id is still accepted.
    s.send_to(&command_long(511, 30.0, 100_000.0), vehicle)
        .unwrap();
    assert_eq!(ack_for(&s, 511), Some(0));
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn param_sets_with_a_foreign_type_get_an_error_and_bytewise_ints_their_value() {
    let v = TestVehicle::start(|_| {}).await;
    let (s, vehicle) = ground(v.port);
    // PARAM_ERROR (345) on the wire: param_index i16, target_system,
    // target_component, param_id[16], error.
    let param_error = |s: &UdpSocket| {
        wait_for(s, |id, p| {
            let name = String::from_utf8_lossy(&p[4..20])
                .trim_end_matches('\0')
                .to_owned();
            (id == 345).then_some((name, p[20]))
        })
    };
    let real = 2.5f32.to_le_bytes();
    s.send_to(&param_set("KP_THETA", real, 200), vehicle)
        .unwrap();
    assert_eq!(
        param_error(&s),
        Some(("KP_THETA".to_owned(), 6)),
        "TYPE_UNSUPPORTED"
    );
    s.send_to(&param_set("NO_SUCH", real, 200), vehicle)
        .unwrap();
    assert_eq!(
        param_error(&s),
        Some(("NO_SUCH".to_owned(), 1)),
        "DOES_NOT_EXIST"
    );
    assert!(
        v.sets_seen.lock().unwrap().is_empty(),
        "a set of a foreign type reached the daemon"
    );

    // Bytewise INT32 9 (MAV_PARAM_TYPE_INT32 = 6): the bits of a denormal as a float.
    s.send_to(&param_set("KP_THETA", 9i32.to_le_bytes(), 6), vehicle)
        .unwrap();
    let echo = wait_for(&s, |id, p| {
        let name = String::from_utf8_lossy(&p[8..24])
            .trim_end_matches('\0')
            .to_owned();
        (id == 22 && name == "KP_THETA").then(|| f32::from_le_bytes([p[0], p[1], p[2], p[3]]))
    });
    assert_eq!(echo, Some(9.0));
    assert_eq!(
        *v.sets_seen.lock().unwrap(),
        vec![("KP_THETA".to_owned(), 9.0)]
    );
    v.stop().await;
}
