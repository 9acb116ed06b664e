//! A new signed `udpin` peer whose very first frame is a command hears its
//! COMMAND_ACK: the admission its frame earned reaches the endpoint before the
//! answer queued just after it.

mod mav_support;

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use mav_support::*;
use mavlink::dialects::common::{COMMAND_LONG_DATA, MavCmd, MavMessage};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, SigningConfig, SigningData};

const KEY: [u8; 32] = [0x3c; 32];
/// COMMAND_ACK's message id.
const COMMAND_ACK: u32 = 77;

fn signed_command(signing: &SigningData) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 1,
        target_component: 1,
        // One the vehicle answers itself (UNSUPPORTED), at once.
        command: MavCmd::MAV_CMD_DO_SET_SERVO,
        ..Default::default()
    });
    raw.serialize_message_for_signing(h, &cmd);
    signing.sign_message(&mut raw);
    raw.raw_bytes().to_vec()
}

/// Whether a COMMAND_ACK comes to `s` within a patient deadline (telemetry
/// comes too: every datagram is one MAVLink 2 frame).
fn hears_ack(s: &UdpSocket) -> bool {
    let mut buf = [0u8; 512];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(5) {
        if let Ok(n) = s.recv(&mut buf)
            && n >= 10
            && buf[0] == 0xfd
            && u32::from_le_bytes([buf[7], buf[8], buf[9], 0]) == COMMAND_ACK
        {
            return true;
        }
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_new_signed_peer_whose_first_frame_is_a_command_gets_its_ack() {
    let port = free_udp_port();
    let _v = TestVehicle::start(|c| {
        c.endpoints = vec![format!("udpin:127.0.0.1:{port}").into()];
        c.signing_key = Some(KEY);
    })
    .await;
    let vehicle = format!("127.0.0.1:{port}");
    let ground = SigningData::from_config(SigningConfig::new(KEY, 1, true, false));
    // As many new senders as the peer list holds: each its first frame a command.
    let mut missed = 0;
    for _ in 0..8 {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        s.send_to(&signed_command(&ground), &vehicle).unwrap();
        missed += usize::from(!hears_ack(&s));
    }
    assert_eq!(missed, 0, "{missed} of 8 new peers got no COMMAND_ACK");
}
