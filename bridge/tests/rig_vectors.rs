//! The hex test vectors of `docs/protocol.md`, checked byte for byte: the messages are
//! here, the bytes only in the document (so the spec and the code cannot drift apart).

mod doc_vectors;

use aero_bridge::rig::proto::{
    CanConfig, CanFrame, CanReassembler, DeviceInfo, Fault, FaultCode, FrameDecoder, Gyro,
    Heartbeat, Hello, Message, SensorSample, Status, VoltageCommand, encode_frame,
};

use doc_vectors::doc_vectors;

const SPEC: &str = include_str!("../../docs/protocol.md");

/// The messages the document's vectors encode, by vector name.
fn vectors() -> Vec<(&'static str, Message)> {
    vec![
        ("hello", Message::Hello(Hello { version: 1 })),
        (
            "info",
            Message::Info(DeviceInfo {
                version: 1,
                pitch_counts_per_rev: 2880,
                yaw_counts_per_rev: 4096,
                sample_rate_hz: 500,
                device_id: 0xa3e0_0001,
                has_gyro: true,
            }),
        ),
        (
            "sample",
            Message::Sample(SensorSample {
                seq: 258,
                timestamp_us: 1_000_000,
                pitch_counts: -123,
                yaw_counts: 4097,
                gyro: Some(Gyro {
                    x: -5,
                    y: 1234,
                    z: -300,
                }),
                status: Status::MOTORS_ENABLED | Status::PITCH_STOP,
            }),
        ),
        (
            "sample-no-gyro",
            Message::Sample(SensorSample {
                seq: 1,
                timestamp_us: 2000,
                pitch_counts: 0,
                yaw_counts: -1,
                gyro: None,
                status: Status::WATCHDOG_TRIPPED,
            }),
        ),
        (
            "command",
            Message::Command(VoltageCommand::from_volts(257, 258, 12.5, -3.2, true)),
        ),
        (
            "heartbeat",
            Message::Heartbeat(Heartbeat {
                uptime_ms: 60_000,
                status: Status::MOTORS_ENABLED,
                watchdog_trips: 2,
                rx_errors: 7,
            }),
        ),
        (
            "fault",
            Message::Fault(Fault {
                code: FaultCode::OVERCURRENT,
                detail: 2150,
            }),
        ),
    ]
}

fn hex(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn candump(frame: &CanFrame) -> String {
    let data: String = frame.data().iter().map(|b| format!("{b:02X}")).collect();
    format!("{:03X}#{data}", frame.id())
}

fn parse_hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap_or_else(|_| panic!("bad hex byte {b:?}")))
        .collect()
}

/// Each of our messages with the spec's `transport` vector of it; fails unless the
/// spec has exactly one such vector per message.
fn spec_pairs(transport: &str) -> Vec<(&'static str, Message, String)> {
    // `vector NAME TRANSPORT: VALUE` lines of the document.
    let spec = doc_vectors(SPEC, "vector", transport);
    let ours = vectors();
    assert_eq!(
        spec.len(),
        ours.len(),
        "one {transport} vector per message in the spec"
    );
    ours.into_iter()
        .map(|(name, msg)| {
            let (_, text) = spec
                .iter()
                .find(|(n, _)| n == name)
                .unwrap_or_else(|| panic!("docs/protocol.md has no {transport} vector `{name}`"));
            (name, msg, text.clone())
        })
        .collect()
}

#[test]
fn serial_frames_match_the_spec_byte_for_byte() {
    for (name, msg, text) in spec_pairs("serial") {
        let expected = parse_hex(&text);
        let frame = encode_frame(&msg).unwrap();
        assert_eq!(hex(frame.as_bytes()), hex(&expected), "vector {name}");
        // And the documented bytes decode back to the message.
        let decoded: Vec<_> = FrameDecoder::new().decode(&expected).collect();
        assert_eq!(decoded, vec![Ok(msg)], "vector {name}");
    }
}

#[test]
fn can_frames_match_the_spec_byte_for_byte() {
    let can = CanConfig::default();
    for (name, msg, text) in spec_pairs("can") {
        let frames = can.encode(&msg).unwrap();
        let dump: Vec<_> = frames.as_slice().iter().map(candump).collect();
        assert_eq!(dump.join(" "), text, "vector {name}");
        let mut reassembler = CanReassembler::new(can);
        let mut out = Vec::new();
        for f in text.split_whitespace() {
            let (id, data) = f.split_once('#').expect("ID#DATA");
            let id = u16::from_str_radix(id, 16).unwrap();
            let data: Vec<u8> = (0..data.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&data[i..i + 2], 16).unwrap())
                .collect();
            out.extend(reassembler.push(id, &data).unwrap());
        }
        assert_eq!(out, vec![msg], "vector {name}");
    }
}

#[test]
fn spec_crc_check_value_is_the_one_used() {
    assert!(SPEC.contains("| 16    | 0x1021 | 0xFFFF | false | false  | 0x0000 | 0x29B1"));
    assert_eq!(
        aero_bridge::rig::proto::serial::CRC16.checksum(b"123456789"),
        0x29b1
    );
}
