//! A flooding ground station, an absent one and a daemon that never answers cost the
//! control loop nothing: publishing stays a non-blocking `send_replace`, requests
//! queue boundedly, and the vehicle still answers afterwards.

mod mav_support;

use std::sync::Arc;
use std::time::Duration;

use aero_bridge::ground::{self, GroundConfig};
use aero_bridge::mav::*;
use mav_support::*;
use mavlink::dialects::common::*;
use mavlink::types::CharArray;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};

fn frame(msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    raw.serialize_message(h, msg);
    raw.raw_bytes().to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn flood_and_silent_daemon_cost_the_loop_nothing() {
    let gcs_port = free_udp_port();
    let cfg = VehicleConfig {
        endpoints: vec![
            format!("udpout:127.0.0.1:{gcs_port}").into(),
            "udpin:127.0.0.1:0".into(),
        ],
        request_timeout: Duration::from_millis(300),
        ..Default::default()
    };
    let vehicle = MavVehicle::bind(cfg, test_params()).await.unwrap();
    let flood_to = vehicle.local_addrs()[1].expect("udpin bound");
    let counters = vehicle.counters();
    let (daemon, links) = channels(Telemetry::default());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(vehicle.run(links, async {
        let _ = stopped.await;
    }));

    // The flooder: list requests (each answered by every parameter) and sets the
    // daemon will never answer, as fast as the socket takes them, never reading.
    let flooding = Arc::new(std::sync::atomic::AtomicBool::new(true));
    let still = flooding.clone();
    let flooder = tokio::spawn(async move {
        let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let list = frame(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }));
        let set = frame(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 3.0,
            target_system: 1,
            target_component: 1,
            param_id: CharArray::from("KP_THETA"),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        for i in 0..20_000u32 {
            let f = if i % 4 == 0 { &set } else { &list };
            let _ = sock.send_to(f, flood_to).await;
            if i % 500 == 0 {
                tokio::task::yield_now().await;
            }
        }
        still.store(false, std::sync::atomic::Ordering::SeqCst);
    });

    // The "control loop": a plain thread publishing as fast as it can.
    let tx = Arc::new(daemon.telemetry);
    let tx2 = tx.clone();
    // It publishes for as long as the flood lasts (and at least 200k times), and
    // counts how often it got to while the flood was on.
    let publisher = std::thread::spawn(move || {
        let (mut seq, mut during) = (0u64, 0u64);
        while seq < 200_000 || flooding.load(std::sync::atomic::Ordering::SeqCst) {
            seq += 1;
            tx2.send_replace(Telemetry {
                seq,
                t_s: seq as f64 * 1e-3,
                ..Default::default()
            });
            if flooding.load(std::sync::atomic::Ordering::Relaxed) {
                during += 1;
            }
        }
        during
    });
    let during = tokio::task::spawn_blocking(move || publisher.join().unwrap())
        .await
        .unwrap();
    flooder.await.unwrap();
    // A loop that waited on the vehicle side would have published a handful of
    // times while 20 000 requests poured in; one that never waits, thousands.
    assert!(during >= 1_000, "only {during} publishes during the flood");

    let c = counters.snapshot();
    assert!(c.rx_frames > 1_000, "{c:?}");
    assert!(
        c.requests_rejected > 0,
        "busy/timeout answers for the silent daemon: {c:?}"
    );
    // The silent daemon's queue holds exactly its capacity: the flood reached it
    // (more sets than that were sent) and it did not grow past it. Counted before
    // draining: the vehicle may still be reading the flood's last datagrams, and
    // each slot a drain frees it fills again (19 drained once, in a CI run).
    let mut requests = daemon.requests;
    assert_eq!(
        requests.len(),
        REQUEST_QUEUE,
        "request queue bounded and full"
    );
    while requests.try_recv().is_ok() {}
    assert!(c.snapshots_superseded > 0, "{c:?}");

    // Still a working vehicle once the flood is over.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let g = GroundConfig {
        connect: format!("udpin:127.0.0.1:{gcs_port}"),
        timeout: Duration::from_secs(8),
        ..Default::default()
    };
    assert_eq!(ground::get_param(&g, "KP_PSI").await.unwrap(), 1.5);
    let _ = stop.send(());
    task.await.unwrap().unwrap();
    drop(tx);
}
