//! The vehicle's `--tlog`, read back by pymavlink and by our own reader.

mod mav_support;

use std::time::Duration;

use aero_bridge::mav::tlog::{TlogReader, now_us};
use mav_support::*;
use mavlink::dialects::common::MavMessage;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vehicle_tlog_has_both_directions_and_real_timestamps() {
    let path = temp_path("vehicle").with_extension("tlog");
    let t0 = now_us();
    let p = path.clone();
    let v = TestVehicle::start(move |c| c.tlog = Some(p)).await;
    let r = client(&v.gcs(), &["set", "KD_THETA", "1.25"]).await;
    assert_eq!(r["value"].as_f64().unwrap(), 1.25, "{r}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    v.stop().await;
    let t1 = now_us();

    let py = tlog_read(&path).await;
    assert_eq!(py["bad"], 0, "pymavlink found bad data: {py}");
    assert_eq!(py["monotonic"], true);
    let first = py["first"].as_f64().unwrap();
    let last = py["last"].as_f64().unwrap();
    let (lo, hi) = (t0 as f64 / 1e6 - 1.0, t1 as f64 / 1e6 + 1.0);
    assert!(
        first >= lo && last <= hi && first <= last,
        "timestamps {first}..{last} outside {lo}..{hi}"
    );
    assert!(py["counts"]["ATTITUDE"].as_u64().unwrap() > 5, "{py}");
    assert!(
        py["by_src"]["255"].as_u64().unwrap() >= 1,
        "ground's frames recorded: {py}"
    );
    assert_eq!(py["param_sets"], serde_json::json!([["KD_THETA", 1.25]]));

    // Our reader sees the same records with the same timestamps.
    let recs: Vec<_> = TlogReader::open(&path)
        .unwrap()
        .collect::<Result<_, _>>()
        .expect("clean tlog");
    let ours = recs
        .iter()
        .filter(|r| matches!(r.message, MavMessage::ATTITUDE(_)))
        .count() as u64;
    assert_eq!(ours, py["counts"]["ATTITUDE"].as_u64().unwrap());
    let (f, l) = (
        recs[0].timestamp_us as f64 / 1e6,
        recs.last().unwrap().timestamp_us as f64 / 1e6,
    );
    assert!(
        (f - first).abs() < 1e-5 && (l - last).abs() < 1e-5,
        "{f} vs {first}, {l} vs {last}"
    );
    let _ = std::fs::remove_file(&path);
}

/// Rates that keep the tlog busy (a frame every 200 ms or less, so never half a
/// second idle) but small: 8 KiB, a buffered writer's fill, takes tens of seconds.
fn steady(c: &mut aero_bridge::mav::VehicleConfig) {
    c.rates = aero_bridge::mav::StreamRates {
        heartbeat_hz: 1.0,
        attitude_hz: 5.0,
        named_values_hz: 0.0,
        sys_status_hz: 0.0,
        system_time_hz: 0.0,
        current_mode_hz: 0.0,
    };
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_tlog_reaches_the_file_under_steady_telemetry() {
    let path = temp_path("steady").with_extension("tlog");
    let p = path.clone();
    let v = TestVehicle::start(move |c| {
        c.tlog = Some(p);
        steady(c);
    })
    .await;
    // While the vehicle runs (a kill would keep what is in the file).
    let t0 = std::time::Instant::now();
    while std::fs::metadata(&path).map_or(0, |m| m.len()) == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "nothing in the tlog after 10 s of steady telemetry"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    v.stop().await;
    let _ = std::fs::remove_file(&path);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tlog_that_cannot_be_written_is_counted_at_once() {
    if !std::path::Path::new("/dev/full").exists() {
        return;
    }
    let v = TestVehicle::start(|c| {
        c.tlog = Some("/dev/full".into());
        steady(c);
    })
    .await;
    let t0 = std::time::Instant::now();
    while v.counters.snapshot().tlog_write_errors == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "writes to /dev/full never counted"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(v.counters.snapshot().tlog_dropped > 0);
    v.stop().await;
}
