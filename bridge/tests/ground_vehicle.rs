//! `bridge::ground` against the in-test vehicle over loopback UDP, and its tlog
//! against pymavlink.

mod mav_support;

use std::sync::atomic::Ordering;
use std::time::Duration;

use aero_bridge::ground::{self, GroundConfig, GroundError};
use aero_bridge::mav::tlog::TlogReader;
use mav_support::*;
use mavlink::dialects::common::MavMessage;

fn cfg(v: &TestVehicle) -> GroundConfig {
    GroundConfig {
        connect: v.gcs(),
        timeout: Duration::from_secs(8),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn params_list_get_set() {
    let v = TestVehicle::start(|_| {}).await;
    let c = cfg(&v);
    let list = ground::list_params(&c).await.unwrap();
    let want: Vec<(String, f32)> = test_params()
        .into_iter()
        .map(|p| (p.name, p.value))
        .collect();
    let got: Vec<(String, f32)> = list.iter().map(|p| (p.name.clone(), p.value)).collect();
    assert_eq!(got, want);
    assert!(
        list.iter()
            .enumerate()
            .all(|(i, p)| usize::from(p.index) == i)
    );

    assert_eq!(ground::get_param(&c, "KD_THETA").await.unwrap(), 0.8);
    assert_eq!(ground::set_param(&c, "KD_THETA", 1.5).await.unwrap(), 1.5);
    assert_eq!(ground::get_param(&c, "KD_THETA").await.unwrap(), 1.5);

    let e = ground::set_param(&c, "KD_THETA", 99.0).await.unwrap_err();
    assert!(
        matches!(&e, GroundError::Rejected(r) if r.contains("outside")),
        "{e}"
    );
    assert_eq!(
        ground::get_param(&c, "KD_THETA").await.unwrap(),
        1.5,
        "unchanged"
    );

    let e = ground::get_param(&c, "NO_SUCH").await.unwrap_err();
    assert!(matches!(e, GroundError::UnknownParam(_)), "{e}");
    let e = ground::set_param(&c, "NO_SUCH", 1.0).await.unwrap_err();
    assert!(matches!(e, GroundError::UnknownParam(_)), "{e}");
    // Long enough that the vehicle's refusal comes in two STATUSTEXT chunks.
    let e = ground::get_param(&c, "NO_SUCH_PARAM_XY").await.unwrap_err();
    assert!(matches!(e, GroundError::UnknownParam(_)), "{e}");
    let e = ground::set_param(&c, "A_NAME_OF_SEVENTEEN", 1.0)
        .await
        .unwrap_err();
    assert!(matches!(e, GroundError::BadParamName(_)), "{e}");
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arm_disarm_and_denial() {
    let v = TestVehicle::start(|_| {}).await;
    let c = cfg(&v);
    ground::arm(&c).await.unwrap();
    assert_eq!(
        *v.state.lock().unwrap(),
        aero_bridge::mav::VehicleState::Armed
    );
    ground::disarm(&c).await.unwrap();
    assert_eq!(
        *v.state.lock().unwrap(),
        aero_bridge::mav::VehicleState::Disarmed
    );
    v.arm_allowed.store(false, Ordering::SeqCst);
    let e = ground::arm(&c).await.unwrap_err();
    assert!(
        matches!(&e, GroundError::Rejected(r) if r.contains("DENIED") && r.contains("rig link not healthy")),
        "{e}"
    );
    ground::save_params(&c).await.unwrap();
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn signed_ground_talks_to_signed_vehicle() {
    let key = [0x11u8; 32];
    let v = TestVehicle::start(|c| c.signing_key = Some(key)).await;
    let good = GroundConfig {
        signing_key: Some(key),
        ..cfg(&v)
    };
    ground::arm(&good).await.unwrap();
    let unsigned = cfg(&v);
    let e = ground::disarm(&unsigned).await.unwrap_err();
    assert!(
        matches!(&e, GroundError::Rejected(r) if r.contains("DENIED")),
        "{e}"
    );
    let wrong = GroundConfig {
        signing_key: Some([0x22; 32]),
        timeout: Duration::from_secs(2),
        ..cfg(&v)
    };
    // It cannot verify the vehicle's heartbeat, so it never even finds it.
    assert!(matches!(
        ground::disarm(&wrong).await,
        Err(GroundError::Timeout(_))
    ));
    assert_eq!(
        *v.state.lock().unwrap(),
        aero_bridge::mav::VehicleState::Armed
    );
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_vehicle_is_a_timeout() {
    let c = GroundConfig {
        connect: format!("udpin:127.0.0.1:{}", free_udp_port()),
        timeout: Duration::from_millis(600),
        ..Default::default()
    };
    assert!(matches!(
        ground::list_params(&c).await,
        Err(GroundError::Timeout(_))
    ));
    assert!(matches!(
        ground::arm(&c).await,
        Err(GroundError::Timeout(_))
    ));
    let bad = GroundConfig {
        connect: "nonsense".into(),
        ..c
    };
    assert!(matches!(
        ground::arm(&bad).await,
        Err(GroundError::Connect { .. })
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_prints_state_and_texts() {
    let v = TestVehicle::start(|_| {}).await;
    let c = cfg(&v);
    let mut out = Vec::new();
    let view = ground::watch(
        &c,
        &mut out,
        Duration::from_millis(250),
        Some(Duration::from_millis(1500)),
        ground::Lines::Plain,
    )
    .await
    .unwrap();
    let text = String::from_utf8(out).unwrap();
    assert!(text.lines().count() >= 4, "{text}");
    assert!(text.contains("DISARMED"), "{text}");
    // The heartbeat that opened the session counts: no blind first line.
    assert!(
        !text.lines().next().unwrap().contains("NO HEARTBEAT"),
        "{text}"
    );
    assert!(text.contains("k̂pp 0.01250"), "{text}");
    assert_eq!(view.named.get("PSI_REF"), Some(&-0.5));
    assert!(view.heartbeats >= 1);
    assert!((view.drop_rate_pct - 1.0).abs() < 0.2, "{view:?}");
    v.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn record_writes_a_tlog_pymavlink_reads() {
    let v = TestVehicle::start(|_| {}).await;
    let path = temp_path("record").with_extension("tlog");
    let s = ground::record(&cfg(&v), &path, Duration::from_millis(1500))
        .await
        .unwrap();
    assert!(s.frames > 30, "{s:?}");
    let recs: Vec<_> = TlogReader::open(&path)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(recs.len() as u64, s.frames);
    let att = recs
        .iter()
        .filter(|r| matches!(r.message, MavMessage::ATTITUDE(_)))
        .count();
    assert!(att > 20, "{att} ATTITUDE in 1.5 s");

    let py = tlog_read(&path).await;
    assert_eq!(py["bad"], 0, "{py}");
    assert_eq!(py["counts"]["ATTITUDE"].as_u64().unwrap(), att as u64);
    let first = py["first"].as_f64().unwrap();
    assert!((first - recs[0].timestamp_us as f64 / 1e6).abs() < 1e-5);
    v.stop().await;
    let _ = std::fs::remove_file(&path);
}

/// Signing time as MAVLink counts it: 10 µs units since 2015-01-01.
fn signing_now() -> u64 {
    let us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros();
    ((us - 1_420_070_400_000_000) / 10) as u64
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ground_signs_from_its_stored_timestamp() {
    use aero_bridge::mav::signing;
    let dir = std::env::temp_dir().join(format!("aero-ground-ts-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let pass = dir.join("passphrase");
    std::fs::write(&pass, "aero\n").unwrap();
    let key = signing::load_passphrase(&pass).unwrap();
    let store = signing::store_path(&pass);
    // An earlier ground run (link 1, 255/190) signed an hour ahead of this clock:
    // the vehicle, sharing the file, remembers that stream's last timestamp.
    let ahead = signing_now() + 3_600 * 100_000;
    std::fs::write(
        &store,
        format!("timestamp {ahead}\nstream 1 255 190 {ahead}\n"),
    )
    .unwrap();
    let v = TestVehicle::start(|c| {
        c.signing_key = Some(key);
        c.signing_store = Some(store.clone());
    })
    .await;
    let forgetful = GroundConfig {
        signing_key: Some(key),
        timeout: Duration::from_secs(3),
        ..cfg(&v)
    };
    // Signing from the clock, every frame is a replay: dropped, no answer.
    assert!(
        matches!(ground::arm(&forgetful).await, Err(GroundError::Timeout(_))),
        "a ground station that forgets its timestamp must not be heard"
    );
    let stored = GroundConfig {
        signing_key: Some(key),
        signing_store: Some(store.clone()),
        ..cfg(&v)
    };
    // The same ground port again: wait until the first session has let it go (its
    // socket is closed by a task that may still be finishing).
    for _ in 0..200 {
        if std::net::UdpSocket::bind(("127.0.0.1", v.port)).is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    ground::arm(&stored).await.unwrap();
    v.stop().await;
    // Stored at exit, past what it started from.
    let text = std::fs::read_to_string(&store).unwrap();
    let ts: u64 = text
        .lines()
        .find_map(|l| l.strip_prefix("timestamp "))
        .and_then(|t| t.parse().ok())
        .unwrap();
    assert!(ts > ahead, "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
