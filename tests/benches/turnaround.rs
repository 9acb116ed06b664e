//! Sensor-to-command turnaround over UDP loopback: `aero run` against a bare echo
//! host, both driving the same lockstep `aero-sim-device`, in one go.
//!
//! ```sh
//! cargo build --release --bins && cargo bench -p aero-tests --bench turnaround
//! ```
//!
//! In lockstep the device sends its next sample only when the command for the last
//! one arrives, so samples per second = 1 / (round trip). The echo host does the
//! least a host can — decode the sample, answer with a fixed 0 V command naming its
//! sequence number — so the ratio of the two round trips is what the controller
//! (EKF + FL + safety + bookkeeping) adds to the wire. Also prints the daemon's own
//! per-sample compute and turnaround percentiles.

use std::time::{Duration, Instant};

use aero_bridge::rig::link::{Link, LinkOptions, LinkUri};
use aero_bridge::rig::proto::{Hello, Message, VoltageCommand};
use aero_tests::procs::Proc;

const SAMPLES: u64 = 20_000;
const ROUNDS: usize = 3;

fn device() -> (Proc, String) {
    let dev = Proc::spawn(
        "aero-sim-device",
        &["--link", "udp:127.0.0.1:0", "--lockstep"],
    );
    let uri = dev.first_line(Duration::from_secs(20));
    (dev, uri)
}

/// Seconds per round trip with the bare echo host.
fn echo_round_trip() -> f64 {
    let (dev, uri) = device();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let per = rt.block_on(async {
        let uri: LinkUri = uri.parse().unwrap();
        let mut link = Link::connect(&uri, &LinkOptions::default()).await.unwrap();
        link.send(&Message::Hello(Hello::default())).await.unwrap();
        let mut n = 0u64;
        let mut start = None;
        while n < SAMPLES {
            match link.recv().await.unwrap() {
                Message::Sample(s) => {
                    let cmd = VoltageCommand::from_volts(s.seq, s.seq, 0.0, 0.0, false);
                    link.send(&Message::Command(cmd)).await.unwrap();
                    start.get_or_insert_with(Instant::now);
                    n += 1;
                }
                _ => continue,
            }
        }
        start.unwrap().elapsed().as_secs_f64() / (SAMPLES - 1) as f64
    });
    drop(dev);
    per
}

/// Seconds per round trip with `aero run`, and its exit summary.
fn aero_round_trip() -> (f64, serde_json::Value) {
    let (dev, uri) = device();
    let duration = (SAMPLES as f64 / 1000.0).to_string();
    let start = Instant::now();
    let run = Proc::aero_run(&uri, &["--duration", &duration]).wait(Duration::from_secs(600));
    let wall = start.elapsed().as_secs_f64();
    assert!(run.success, "{}", run.stderr);
    let summary = run.json();
    let samples = summary["samples"].as_f64().unwrap();
    drop(dev);
    // Process start-up and the handshake are in `wall`; over 20 000 samples they
    // are a few percent, and make the ratio pessimistic, not flattering.
    (wall / samples, summary)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    // Criterion-style filters (`cargo bench -- NAME`) are not used here.
    let mut echo = Vec::new();
    let mut aero = Vec::new();
    let mut last = serde_json::Value::Null;
    for _ in 0..ROUNDS {
        echo.push(echo_round_trip());
        let (t, s) = aero_round_trip();
        aero.push(t);
        last = s;
    }
    let (e, a) = (median(echo), median(aero));
    println!("round trip over UDP loopback, median of {ROUNDS} runs of {SAMPLES} samples:");
    println!("  bare echo host   {:8.1} µs", e * 1e6);
    println!("  aero run         {:8.1} µs", a * 1e6);
    println!("  ratio            {:8.2}x   (target ≤ 1.5x)", a / e);
    println!(
        "aero run per sample (last run): compute p50 {} µs, p99 {} µs, max {} µs; turnaround p50 {} µs, p99 {} µs",
        last["compute"]["p50_us"],
        last["compute"]["p99_us"],
        last["compute"]["max_us"],
        last["turnaround"]["p50_us"],
        last["turnaround"]["p99_us"]
    );
}
