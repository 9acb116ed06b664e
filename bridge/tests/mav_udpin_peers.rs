//! Who a `udpin` endpoint serves when signing is on: only senders of a frame that
//! passes the signature *and* the replay check.

mod mav_support;

use std::net::UdpSocket;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use mav_support::*;
use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, SigningConfig, SigningData};

const KEY: [u8; 32] = [0x5a; 32];

fn signed_heartbeat(signing: &SigningData, sequence: u8) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence,
    };
    raw.serialize_message_for_signing(h, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    signing.sign_message(&mut raw);
    raw.raw_bytes().to_vec()
}

fn socket() -> UdpSocket {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    s
}

/// Reads `n` datagrams (the vehicle's streams run at 50 Hz and more).
fn hears(s: &UdpSocket, n: usize) -> bool {
    let mut buf = [0u8; 512];
    (0..n).all(|_| s.recv(&mut buf).is_ok())
}

fn nothing_waiting(s: &UdpSocket) -> bool {
    s.set_nonblocking(true).unwrap();
    let mut buf = [0u8; 512];
    let none = s.recv(&mut buf).is_err();
    s.set_nonblocking(false).unwrap();
    none
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replayed_signed_frame_from_elsewhere_does_not_redirect_telemetry() {
    let port = free_udp_port();
    let v = TestVehicle::start(|c| {
        c.endpoints = vec![format!("udpin:127.0.0.1:{port}").into()];
        c.signing_key = Some(KEY);
    })
    .await;
    let vehicle = format!("127.0.0.1:{port}");
    let ground = SigningData::from_config(SigningConfig::new(KEY, 1, true, false));

    // The ground station: its signed frame makes it a peer.
    let gcs = socket();
    let frame = signed_heartbeat(&ground, 0);
    gcs.send_to(&frame, &vehicle).unwrap();
    assert!(hears(&gcs, 5), "a validly signed sender is served");

    // An attacker replays that very frame (good signature, old timestamp) and
    // sends an unsigned one.
    let attacker = socket();
    let bad_before = v.counters.rx_bad_signature.load(Ordering::Relaxed);
    attacker.send_to(&frame, &vehicle).unwrap();
    let t0 = Instant::now();
    while v.counters.rx_bad_signature.load(Ordering::Relaxed) == bad_before {
        assert!(t0.elapsed() < Duration::from_secs(5), "replay never seen");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let mut unsigned = MAVLinkV2MessageRaw::new();
    unsigned.serialize_message(
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 1,
        },
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    );
    attacker.send_to(unsigned.raw_bytes(), &vehicle).unwrap();
    // Telemetry keeps going to the ground station; what it got after the replay
    // was sent to every peer in the same turn, so the attacker would have it too.
    assert!(hears(&gcs, 20));
    assert!(
        nothing_waiting(&attacker),
        "a replayed signed frame made its sender a peer"
    );

    // The same attacker socket with a fresh, validly signed frame is served: the
    // refusal above was the replay check, not the address.
    attacker
        .send_to(&signed_heartbeat(&ground, 2), &vehicle)
        .unwrap();
    assert!(hears(&attacker, 5));
    v.stop().await;
}

fn unsigned_heartbeat(sysid: u8, compid: u8) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let h = MavHeader {
        system_id: u32::from(sysid),
        component_id: compid,
        sequence: 0,
    };
    raw.serialize_message(h, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    raw.raw_bytes().to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_peer_list_makes_room_once_a_peer_is_idle() {
    let port = free_udp_port();
    let v = TestVehicle::start(|c| {
        c.endpoints = vec![format!("udpin:127.0.0.1:{port}").into()];
    })
    .await;
    let vehicle = format!("127.0.0.1:{port}");
    // Eight ground stations say one word each and fall silent.
    let quiet: Vec<UdpSocket> = (0..8).map(|_| socket()).collect();
    for s in &quiet {
        s.send_to(&unsigned_heartbeat(255, 190), &vehicle).unwrap();
        assert!(hears(s, 3));
    }
    // A ninth, while they are fresh, is not taken...
    let late = socket();
    let refused = v.counters.udpin_peers_refused.load(Ordering::Relaxed);
    late.send_to(&unsigned_heartbeat(250, 190), &vehicle)
        .unwrap();
    let t0 = Instant::now();
    while v.counters.udpin_peers_refused.load(Ordering::Relaxed) == refused {
        assert!(t0.elapsed() < Duration::from_secs(5), "never refused");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    // ...but once one has been idle for PEER_IDLE it is, without waiting for
    // the 30 s expiry.
    tokio::time::sleep(aero_bridge::mav::PEER_IDLE + Duration::from_millis(300)).await;
    while late.set_nonblocking(true).is_ok() && late.recv(&mut [0u8; 512]).is_ok() {}
    late.set_nonblocking(false).unwrap();
    late.send_to(&unsigned_heartbeat(250, 190), &vehicle)
        .unwrap();
    assert!(hears(&late, 5), "the new ground station is still shut out");
    assert!(v.counters.udpin_peers_replaced.load(Ordering::Relaxed) >= 1);
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_vehicles_own_frames_reflected_never_make_a_peer() {
    for signed in [false, true] {
        let port = free_udp_port();
        let v = TestVehicle::start(|c| {
            c.endpoints = vec![format!("udpin:127.0.0.1:{port}").into()];
            if signed {
                c.signing_key = Some(KEY);
            }
        })
        .await;
        let vehicle = format!("127.0.0.1:{port}");
        let ground = SigningData::from_config(SigningConfig::new(KEY, 1, true, false));
        let gcs = socket();
        let hello = if signed {
            signed_heartbeat(&ground, 0)
        } else {
            unsigned_heartbeat(255, 190)
        };
        gcs.send_to(&hello, &vehicle).unwrap();
        // One of the vehicle's own frames (signed with its key when it signs).
        let mut own = [0u8; 512];
        let n = gcs.recv(&mut own).expect("the ground station is served");
        // Reflected from elsewhere, and a forged unsigned one with its ids.
        let attacker = socket();
        attacker.send_to(&own[..n], &vehicle).unwrap();
        attacker
            .send_to(&unsigned_heartbeat(1, 1), &vehicle)
            .unwrap();
        let t0 = Instant::now();
        while v.counters.rx_own_id.load(Ordering::Relaxed) < 2 {
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "own frames never seen"
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert!(hears(&gcs, 20));
        assert!(
            nothing_waiting(&attacker),
            "a reflected own frame made its sender a peer (signed: {signed})"
        );
        v.stop().await;
    }
}
