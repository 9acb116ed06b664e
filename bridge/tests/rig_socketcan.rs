//! Every message over a real SocketCAN interface. Needs a `vcan0` (see docs/testing.md),
//! which the development machine's kernel does not have, so it is ignored by default:
//!
//! ```sh
//! sudo modprobe vcan
//! sudo ip link add dev vcan0 type vcan
//! sudo ip link set up vcan0
//! cargo test -p aero-bridge --test rig_socketcan -- --ignored
//! ```

use std::time::Duration;

use aero_bridge::rig::link::{Link, LinkOptions, LinkUri, TransportKind};
use aero_bridge::rig::proto::{
    DeviceInfo, Fault, FaultCode, Gyro, Heartbeat, Hello, Message, SensorSample, Status,
    VoltageCommand,
};
use tokio::time::timeout;

const PATIENCE: Duration = Duration::from_secs(20);

#[tokio::test]
#[ignore = "needs a vcan0 interface (modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0)"]
async fn every_message_over_vcan0() {
    let uri: LinkUri = "can:vcan0?id=0x100".parse().unwrap();
    // Two sockets on one bus: SocketCAN does not loop a socket's own frames back to it,
    // but does deliver them to the other socket.
    let mut host = Link::connect(&uri, &LinkOptions::default())
        .await
        .expect("open vcan0 (see the module docs)");
    let mut device = Link::serve(&uri).await.expect("open vcan0");
    assert_eq!(host.transport(), TransportKind::Can);
    let msgs = [
        Message::Hello(Hello::default()),
        Message::Info(DeviceInfo::default()),
        Message::Sample(SensorSample {
            seq: 300,
            timestamp_us: 600_000,
            pitch_counts: -1,
            yaw_counts: 123_456,
            gyro: Some(Gyro { x: 1, y: 2, z: 3 }),
            status: Status::MOTORS_ENABLED,
        }),
        Message::Command(VoltageCommand::from_volts(5, 300, -12.0, 6.5, true)),
        Message::Heartbeat(Heartbeat {
            uptime_ms: 1,
            status: Status::FAULT,
            watchdog_trips: 0,
            rx_errors: 3,
        }),
        Message::Fault(Fault {
            code: FaultCode::ENCODER,
            detail: 1,
        }),
    ];
    for m in &msgs {
        host.send(m).await.unwrap();
        let got = timeout(PATIENCE, device.recv())
            .await
            .expect("hang")
            .unwrap();
        assert_eq!(got, *m);
        device.send(m).await.unwrap();
        let got = timeout(PATIENCE, host.recv()).await.expect("hang").unwrap();
        assert_eq!(got, *m);
    }
    let c = host.counters();
    // Hello 1 + Info 2 + Sample 3 + Command 2 + Heartbeat 1 + Fault 1 frames each way.
    assert_eq!((c.frames_out, c.frames_in), (10, 10), "{c:?}");
    assert_eq!((c.malformed, c.can_incomplete), (0, 0), "{c:?}");
}
