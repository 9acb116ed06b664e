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
