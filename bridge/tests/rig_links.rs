//! Every message over every transport that runs here: a real pty pair, UDP on loopback,
//! and in memory; bad input on the wire is skipped and counted; `recv` is cancel-safe.
//! (SocketCAN needs a `vcan0`: see `rig_socketcan.rs`.)

use std::time::Duration;

use aero_bridge::rig::link::{Link, LinkError, LinkOptions, LinkUri, TransportKind, mem_pair};
use aero_bridge::rig::proto::{
    DeviceInfo, Fault, FaultCode, Gyro, Heartbeat, Hello, Message, SensorSample, Status,
    VoltageCommand, encode_frame,
};
use tokio::io::AsyncWriteExt;
use tokio::net::UdpSocket;
use tokio::time::timeout;
use tokio_serial::SerialStream;

/// Only to turn a hang into a failure; nothing asserts on time.
const PATIENCE: Duration = Duration::from_secs(20);

fn all_messages() -> Vec<Message> {
    vec![
        Message::Hello(Hello::default()),
        Message::Info(DeviceInfo {
            device_id: 42,
            ..DeviceInfo::default()
        }),
        Message::Sample(SensorSample {
            seq: 7,
            timestamp_us: 14_000,
            pitch_counts: -360,
            yaw_counts: 1 << 20,
            gyro: Some(Gyro { x: 0, y: -77, z: 3 }),
            status: Status::MOTORS_ENABLED,
        }),
        Message::Sample(SensorSample {
            seq: 8,
            timestamp_us: 16_000,
            pitch_counts: 0,
            yaw_counts: 0,
            gyro: None,
            status: Status::WATCHDOG_TRIPPED | Status::FAULT,
        }),
        Message::Command(VoltageCommand::from_volts(1, 8, 17.9, -0.25, true)),
        Message::Heartbeat(Heartbeat {
            uptime_ms: 123_456,
            status: Status::PITCH_STOP,
            watchdog_trips: 1,
            rx_errors: 0,
        }),
        Message::Fault(Fault {
            code: FaultCode::VERSION_MISMATCH,
            detail: 9,
        }),
    ]
}

async fn recv(link: &mut Link) -> Message {
    timeout(PATIENCE, link.recv())
        .await
        .expect("no message within the patience limit")
        .expect("link failed")
}

/// Each message from `a` to `b` and back, and the counters on both ends agree.
async fn round_trip_all(a: &mut Link, b: &mut Link) {
    let msgs = all_messages();
    for m in &msgs {
        a.send(m).await.unwrap();
        assert_eq!(recv(b).await, *m);
        b.send(m).await.unwrap();
        assert_eq!(recv(a).await, *m);
    }
    let (ca, cb) = (a.counters(), b.counters());
    let n = msgs.len() as u64;
    for c in [ca, cb] {
        assert_eq!((c.messages_out, c.messages_in), (n, n), "{c:?}");
        assert_eq!(c.crc_errors + c.framing_errors + c.malformed, 0, "{c:?}");
        assert_eq!((c.seq_gaps, c.out_of_order), (0, 0), "{c:?}");
    }
    assert_eq!(ca.bytes_out, cb.bytes_in);
    assert_eq!(cb.bytes_out, ca.bytes_in);
}

#[tokio::test]
async fn every_message_over_a_pty_pair() {
    let (a, b) = SerialStream::pair().expect("pty pair");
    let (mut a, mut b) = (Link::from_serial(a), Link::from_serial(b));
    assert_eq!(a.transport(), TransportKind::Serial);
    round_trip_all(&mut a, &mut b).await;
}

#[tokio::test]
async fn every_message_over_a_pty_opened_by_path() {
    // One end by its tty path through the URI, as a user would name a real port.
    let (host_end, device_end) = SerialStream::pair().expect("pty pair");
    let path = tokio_serial::SerialPort::name(&device_end).expect("pty has a name");
    // `pair` holds an exclusive lock on the pty's device end; close it so the link can
    // open the device by its path (the pty lives on while the host end is open).
    drop(device_end);
    let uri: LinkUri = format!("serial:{path}?baud=115200").parse().unwrap();
    let mut device = Link::serve(&uri).await.expect("open pty by path");
    let mut host = Link::from_serial(host_end);
    round_trip_all(&mut host, &mut device).await;
}

#[tokio::test]
async fn every_message_over_udp_loopback() {
    let mut device = Link::serve(&"udp:127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let port = device.local_addr().unwrap().port();
    // Before any host spoke, the device has nobody to answer.
    assert!(matches!(
        device.send(&Message::Hello(Hello::default())).await,
        Err(LinkError::NoPeer)
    ));
    let uri: LinkUri = format!("udp:127.0.0.1:{port}").parse().unwrap();
    let mut host = Link::connect(&uri, &LinkOptions::default()).await.unwrap();
    assert_eq!(host.transport(), TransportKind::Udp);
    round_trip_all(&mut host, &mut device).await;
    let port_of = |a: Option<std::net::SocketAddr>| a.map(|a| a.port());
    assert_eq!(port_of(device.peer_addr()), port_of(host.local_addr()));
}

#[tokio::test]
async fn every_message_in_memory() {
    let (mut host, mut device) = mem_pair();
    assert_eq!(host.transport(), TransportKind::Mem);
    round_trip_all(&mut host, &mut device).await;
}

#[tokio::test]
async fn sim_is_refused_with_a_pointer_to_mem_pair() {
    let err = Link::connect(&LinkUri::Sim, &LinkOptions::default())
        .await
        .unwrap_err();
    assert!(matches!(err, LinkError::SimIsInProcess));
    assert!(err.to_string().contains("mem_pair()"), "{err}");
}

#[tokio::test]
async fn opening_a_missing_port_names_it() {
    let uri: LinkUri = "serial:/nonexistent/tty-for-aero-test".parse().unwrap();
    let err = Link::connect(&uri, &LinkOptions::default())
        .await
        .unwrap_err();
    assert!(matches!(err, LinkError::Open { .. }));
    assert!(
        err.to_string().contains("/nonexistent/tty-for-aero-test"),
        "{err}"
    );
}

fn sample(seq: u32) -> Message {
    Message::Sample(SensorSample {
        seq,
        timestamp_us: seq * 2000,
        pitch_counts: seq as i32,
        yaw_counts: -(seq as i32),
        gyro: None,
        status: Status::empty(),
    })
}

#[tokio::test]
async fn garbage_on_a_serial_line_is_skipped_and_counted() {
    let (mut raw, port) = SerialStream::pair().expect("pty pair");
    let mut host = Link::from_serial(port);
    let mut bytes = vec![0x13, 0x37, 0x00]; // noise before a delimiter: a framing error
    bytes.extend(encode_frame(&sample(1)).unwrap().as_bytes());
    let mut flipped = encode_frame(&sample(2)).unwrap().as_bytes().to_vec();
    flipped[6] ^= 0x04; // a CRC error
    bytes.extend(flipped);
    bytes.extend(encode_frame(&sample(3)).unwrap().as_bytes());
    bytes.extend(&encode_frame(&sample(4)).unwrap().as_bytes()[..9]); // cut off
    bytes.extend(encode_frame(&sample(6)).unwrap().as_bytes());
    raw.write_all(&bytes).await.unwrap();

    assert_eq!(recv(&mut host).await, sample(1));
    assert_eq!(recv(&mut host).await, sample(3));
    assert_eq!(recv(&mut host).await, sample(6));
    let c = host.counters();
    assert_eq!(c.messages_in, 3);
    // The flipped frame, and the cut-off one: its first 8 bytes happen to be valid COBS.
    assert_eq!(c.crc_errors, 2, "{c:?}");
    assert_eq!(c.framing_errors, 1, "{c:?}"); // the noise is not valid COBS
    assert_eq!(c.seq_gaps, 3, "{c:?}"); // 2, 4 and 5 never arrived
    assert_eq!(c.bytes_in, bytes.len() as u64);
}

/// A correctly framed and checksummed frame around any payload.
fn raw_frame(payload: &[u8]) -> Vec<u8> {
    let mut raw = payload.to_vec();
    let crc = aero_bridge::rig::proto::serial::CRC16.checksum(payload);
    raw.extend(crc.to_le_bytes());
    let mut out = vec![0u8; cobs::max_encoding_length(raw.len()) + 2];
    let n = cobs::encode(&raw, &mut out[1..]);
    out.truncate(n + 2);
    out
}

#[tokio::test]
async fn bad_datagrams_are_skipped_and_counted() {
    let mut device = Link::serve(&"udp:127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = device.local_addr().unwrap();
    let sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let good = encode_frame(&sample(10)).unwrap();
    // Garbage, a frame cut off at the end of its datagram, an intact frame of an
    // unknown type, a CRC error, a duplicate and then a good one.
    sock.send_to(&[0xff; 300], addr).await.unwrap();
    sock.send_to(&good.as_bytes()[..good.as_bytes().len() - 1], addr)
        .await
        .unwrap();
    sock.send_to(&raw_frame(&[0x7e, 1, 2, 3]), addr)
        .await
        .unwrap();
    let mut flipped = good.as_bytes().to_vec();
    flipped[8] ^= 0x40;
    sock.send_to(&flipped, addr).await.unwrap();
    sock.send_to(good.as_bytes(), addr).await.unwrap();
    sock.send_to(good.as_bytes(), addr).await.unwrap();
    sock.send_to(encode_frame(&sample(11)).unwrap().as_bytes(), addr)
        .await
        .unwrap();

    assert_eq!(recv(&mut device).await, sample(10));
    assert_eq!(recv(&mut device).await, sample(10));
    assert_eq!(recv(&mut device).await, sample(11));
    let c = device.counters();
    assert_eq!(c.framing_errors, 2, "{c:?}"); // 300 bytes without a delimiter; the cut frame
    assert_eq!(c.malformed, 1, "{c:?}");
    assert_eq!(c.crc_errors, 1, "{c:?}");
    assert_eq!(c.out_of_order, 1, "{c:?}"); // the duplicate
    assert_eq!(c.seq_gaps, 0, "{c:?}");
    // The device now answers the address it heard good frames from.
    assert_eq!(device.peer_addr(), Some(sock.local_addr().unwrap()));
}

#[tokio::test]
async fn recv_is_cancel_safe_under_select() {
    let (mut host, mut device) = mem_pair();
    let stats = host.stats();
    let sender = tokio::spawn(async move {
        for seq in 0..200 {
            device.send(&sample(seq)).await.unwrap();
            if seq % 10 == 0 {
                tokio::task::yield_now().await;
            }
        }
        device
    });
    // A timer that fires constantly cancels `recv` over and over; no sample may be lost.
    let mut got = Vec::new();
    let mut ticks = tokio::time::interval(Duration::from_micros(50));
    while got.len() < 200 {
        tokio::select! {
            m = timeout(PATIENCE, host.recv()) => got.push(m.expect("hang").unwrap()),
            _ = ticks.tick() => {}
        }
    }
    let _device = sender.await.unwrap();
    assert_eq!(got, (0..200).map(sample).collect::<Vec<_>>());
    let c = stats.snapshot();
    assert_eq!((c.seq_gaps, c.out_of_order, c.messages_in), (0, 0, 200));
}

#[tokio::test]
async fn serial_recv_is_cancel_safe_mid_frame() {
    let (mut raw, port) = SerialStream::pair().expect("pty pair");
    let mut host = Link::from_serial(port);
    let frame = encode_frame(&sample(5)).unwrap();
    let (first, second) = frame.as_bytes().split_at(10);
    raw.write_all(first).await.unwrap();
    // Half a frame arrives, then recv is cancelled (it cannot complete yet).
    let r = timeout(Duration::from_millis(200), host.recv()).await;
    assert!(r.is_err(), "recv returned without a whole frame: {r:?}");
    raw.write_all(second).await.unwrap();
    assert_eq!(recv(&mut host).await, sample(5));
    assert_eq!(host.counters().framing_errors, 0);
}

#[tokio::test]
async fn a_closed_peer_ends_recv_with_an_error() {
    let (mut host, device) = mem_pair();
    drop(device);
    assert!(matches!(host.recv().await, Err(LinkError::Closed)));
    assert!(matches!(
        host.send(&sample(0)).await,
        Err(LinkError::Closed)
    ));
}

#[tokio::test]
async fn counters_are_readable_from_another_task() {
    let (mut host, mut device) = mem_pair();
    let stats = device.stats();
    for seq in [0, 1, 2, 5, 4] {
        host.send(&sample(seq)).await.unwrap();
    }
    for _ in 0..5 {
        recv(&mut device).await;
    }
    let c = tokio::spawn(async move { stats.snapshot() }).await.unwrap();
    assert_eq!((c.messages_in, c.seq_gaps, c.out_of_order), (5, 2, 1));
    assert_eq!(c, device.counters());
}
