//! A `tcpin` endpoint serves at most `max_tcp_clients` clients: one more is closed at
//! once (counted), the ones served keep their telemetry, and a slot freed by a
//! client that leaves is taken by the next.

use std::time::Duration;

use aero_bridge::mav::*;
use tokio::io::AsyncReadExt;
use tokio::net::TcpStream;

const PATIENCE: Duration = Duration::from_secs(20);

/// What the next read gives: `Some(n)` bytes of telemetry, `None` for the end of
/// the connection (closed or reset).
async fn next_read(s: &mut TcpStream) -> Option<usize> {
    let mut buf = [0u8; 512];
    match tokio::time::timeout(PATIENCE, s.read(&mut buf)).await {
        Err(_) => panic!("neither telemetry nor a close within {PATIENCE:?}"),
        Ok(Ok(0)) | Ok(Err(_)) => None,
        Ok(Ok(n)) => Some(n),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_client_over_the_cap_is_closed_and_a_freed_slot_is_reused() {
    let cfg = VehicleConfig {
        endpoints: vec!["tcpin:127.0.0.1:0".into()],
        max_tcp_clients: 2,
        ..Default::default()
    };
    let vehicle = MavVehicle::bind(cfg, vec![ParamDef::new("KP", 1.0, 0.0, 2.0, "a gain")])
        .await
        .expect("bind");
    let addr = vehicle.local_addrs()[0].expect("tcpin has an address");
    let counters = vehicle.counters();
    let (daemon, links) = channels(Telemetry::default());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(vehicle.run(links, async {
        let _ = stopped.await;
    }));

    let mut a = TcpStream::connect(addr).await.unwrap();
    assert!(
        next_read(&mut a).await.is_some(),
        "the first client is served"
    );
    let mut b = TcpStream::connect(addr).await.unwrap();
    assert!(
        next_read(&mut b).await.is_some(),
        "the second client is served"
    );
    let mut c = TcpStream::connect(addr).await.unwrap();
    assert_eq!(next_read(&mut c).await, None, "the third is over the cap");
    assert_eq!(counters.snapshot().tcp_refused, 1);
    assert!(
        next_read(&mut a).await.is_some(),
        "the served keep their telemetry"
    );

    // The first leaves; the server notices when its connection ends, after which
    // a new client is served (tried until then: a refusal before is the cap).
    drop(a);
    let end = tokio::time::Instant::now() + PATIENCE;
    loop {
        let mut d = TcpStream::connect(addr).await.unwrap();
        if next_read(&mut d).await.is_some() {
            break;
        }
        assert!(
            tokio::time::Instant::now() < end,
            "the freed slot was never reused"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(next_read(&mut b).await.is_some());
    let _ = stop.send(());
    let _ = task.await;
    drop(daemon);
}
