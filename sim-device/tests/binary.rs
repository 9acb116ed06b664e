//! The real `aero-sim-device` binary over a real pty and real UDP on 127.0.0.1, driven by
//! the bridge's host-side link. Assertions are on device timestamps and status bits,
//! never on wall-clock time.

mod common;

use aero_bridge::rig::proto::{FaultCode, SensorSample, Status};
use aero_sim_device::Rig;
use aero_sim_device::sensors::{FINE_COUNTS_PER_REV, angle_to_counts};
use common::{Device, Host};

const UDP: &str = "udp:127.0.0.1:0";

impl Host {
    /// The next sample newer than `seq` (a lockstep device re-sends its latest sample
    /// when an answer is slow; the copy is skipped).
    async fn sample_after(&mut self, seq: Option<u32>) -> SensorSample {
        loop {
            let s = self.sample().await;
            if seq.is_none_or(|last| s.seq > last) {
                return s;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pty_handshake_streams_samples_on_the_device_clock() {
    let mut dev = Device::spawn(&["--pty", "--quantize"]);
    assert!(dev.connect_to.starts_with('/'), "{}", dev.connect_to);
    let mut host = Host::connect(&dev.uri()).await;
    let info = host.hello().await;
    assert_eq!(info.pitch_counts_per_rev, 2880);
    assert_eq!(info.yaw_counts_per_rev, 4096);
    assert_eq!(info.sample_rate_hz, 1000);
    assert!(!info.has_gyro);
    let mut prev = host.sample().await;
    for _ in 0..300 {
        let s = host.sample().await;
        assert!(s.seq > prev.seq);
        assert_eq!(
            s.timestamp_us.wrapping_sub(prev.timestamp_us),
            1000 * (s.seq - prev.seq),
            "timestamps are seq · period"
        );
        // No command yet: outputs off, the watchdog not armed, the beam at rest.
        assert_eq!(s.status, Status::empty());
        assert_eq!((s.pitch_counts, s.yaw_counts), (0, 0));
        prev = s;
    }
    assert!(!host.heartbeats.is_empty(), "10 Hz heartbeats");

    // A restarted host picks up the running device on the same pty.
    drop(host);
    let mut host = Host::connect(&dev.uri()).await;
    assert_eq!(host.hello().await, info);
    let s = host.sample().await;
    assert!(s.seq > prev.seq);

    let summary = dev.stop();
    assert!(summary.get("samples") > 300);
    assert_eq!(summary.get("errors"), 0);
    assert_eq!(summary.get("watchdog_trips"), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_voltage_step_matches_the_rig_in_process() {
    for quantize in [false, true] {
        let mut args = vec!["--link", UDP, "--lockstep"];
        if quantize {
            args.push("--quantize");
        }
        let mut dev = Device::spawn(&args);
        let mut host = Host::connect(&dev.uri()).await;
        let info = host.hello().await;
        let cpr = if quantize {
            [2880, 4096]
        } else {
            [FINE_COUNTS_PER_REV; 2]
        };
        assert_eq!([info.pitch_counts_per_rev, info.yaw_counts_per_rev], cpr);
        let mut s = host.sample_after(None).await;
        assert_eq!((s.seq, s.timestamp_us, s.pitch_counts), (0, 0, 0));
        let volts = [4.0, -3.0];
        // The device's truth is the default rig's (gains above Table 1).
        let mut rig = Rig::new(aero_sim_device::RigConfig::default().truth);
        for k in 1..=600u32 {
            host.command(s.seq, volts, true).await;
            s = host.sample_after(Some(s.seq)).await;
            rig.set_voltage(volts);
            rig.step(1e-3);
            assert_eq!(s.seq, k);
            assert_eq!(s.timestamp_us, k * 1000);
            assert!(s.status.contains(Status::MOTORS_ENABLED));
            assert_eq!(
                (s.pitch_counts, s.yaw_counts),
                (
                    angle_to_counts(rig.state.q[0], cpr[0]),
                    angle_to_counts(rig.state.q[1], cpr[1])
                ),
                "sample {k}, quantize {quantize}"
            );
        }
        // The step really moved the beam: pitched up, and yawed.
        assert!(
            rig.state.q[0] > 0.1 && rig.state.q[1].abs() > 0.01,
            "{:?}",
            rig.state
        );
        let summary = dev.stop();
        assert_eq!(summary.get("commands"), 600);
        assert_eq!(summary.get("watchdog_trips"), 0);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_watchdog_trips_after_50_ms_and_recovers() {
    let mut dev = Device::spawn(&["--link", UDP]);
    let mut host = Host::connect(&dev.uri()).await;
    host.hello().await;
    let mut s = host.sample().await;
    let mut enabled_seen = false;
    for _ in 0..200 {
        host.command(s.seq, [2.0, 0.0], true).await;
        s = host.sample().await;
        enabled_seen |= s.status.contains(Status::MOTORS_ENABLED);
    }
    assert!(enabled_seen);
    // The last command disables the motors, so the first sample without MOTORS_ENABLED
    // (and without WATCHDOG) marks, in device time, when it took effect.
    host.command(s.seq, [0.0, 0.0], false).await;
    let sent_after = s.seq;
    let mut off = None;
    let trip = loop {
        let x = host.sample().await;
        assert!(x.seq < sent_after + 5000, "the watchdog never tripped");
        if x.seq <= sent_after {
            continue;
        }
        if x.status.contains(Status::WATCHDOG_TRIPPED) {
            break x;
        }
        if off.is_none() && !x.status.contains(Status::MOTORS_ENABLED) {
            off = Some(x);
        }
    };
    let off = off.expect("the disabling command took effect before the trip");
    let after_us = trip.timestamp_us.wrapping_sub(off.timestamp_us);
    assert!(!trip.status.contains(Status::MOTORS_ENABLED));
    // Still tripped while the host stays silent.
    for _ in 0..20 {
        let x = host.sample().await;
        assert!(x.status.contains(Status::WATCHDOG_TRIPPED));
    }
    assert!(
        host.faults
            .iter()
            .any(|f| f.code == FaultCode::WATCHDOG && f.detail == 50),
        "{:?}",
        host.faults
    );
    // An enabling command recovers.
    let x = host.sample().await;
    host.command(x.seq, [1.0, 0.0], true).await;
    let recovered = loop {
        let y = host.sample().await;
        assert!(y.seq < x.seq + 1000, "no recovery");
        if !y.status.contains(Status::WATCHDOG_TRIPPED) {
            break y;
        }
    };
    assert!(recovered.status.contains(Status::MOTORS_ENABLED));
    let summary = dev.stop();
    assert!(summary.get("watchdog_trips") >= 1);
    // Exact in device time, except that periods the device ran late catching up after
    // being descheduled (a loaded machine) do not count against the host.
    let late_us = 1000 * u32::try_from(summary.get("catch_up_ticks")).unwrap();
    assert!(
        (49_000..=51_000 + late_us).contains(&after_us),
        "tripped {after_us} µs after the last command took effect ({late_us} µs caught up)"
    );
}

/// A closed loop over a lockstep device with every effect and noise on.
async fn lockstep_run(seed: &str) -> Vec<SensorSample> {
    let mut dev = Device::spawn(&[
        "--pty",
        "--lockstep",
        "--seed",
        seed,
        "--quantize",
        "--gyro",
        "--angle-noise",
        "0.002",
        "--motor-lag",
        "--friction",
        "--stops",
    ]);
    let mut host = Host::connect(&dev.uri()).await;
    let info = host.hello().await;
    assert!(info.has_gyro);
    let mut s = host.sample_after(None).await;
    let mut samples = vec![s];
    for _ in 0..400 {
        // Feedback from what was measured: any difference would snowball.
        let pitch = info.pitch_rad(s.pitch_counts);
        let rate = s.gyro.expect("gyro").rad_per_s()[1];
        let vp = 8.0 * (0.4 - pitch) - 1.0 * rate;
        host.command(s.seq, [vp, 2.0], true).await;
        s = host.sample_after(Some(s.seq)).await;
        samples.push(s);
    }
    dev.stop();
    samples
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_runs_are_bit_identical_for_a_seed() {
    let a = lockstep_run("42").await;
    let b = lockstep_run("42").await;
    assert_eq!(a.len(), 401);
    assert_eq!(a, b);
    let c = lockstep_run("43").await;
    assert_ne!(a, c, "the seed drives the noise");
    // And the loop did something: the pitch moved towards 0.4 rad (229 counts).
    let last = a.last().unwrap();
    assert!(last.pitch_counts > 50, "{last:?}");
}

/// Corruption both ways; the device stalls at 1.5 s of device time so that every frame
/// it sent can be accounted for at the host.
async fn corruption_is_counted_and_survived(link: &[&str]) {
    let mut args = link.to_vec();
    args.extend([
        "--corrupt",
        "0.05",
        "--seed",
        "5",
        "--stall-at",
        "1.5",
        "--stall-for",
        "1000",
    ]);
    let mut dev = Device::spawn(&args);
    let mut host = Host::connect(&dev.uri()).await;
    host.hello().await;
    let mut received = 0u32;
    loop {
        let s = host.sample().await;
        received += 1;
        host.command(s.seq, [1.0, 0.5], true).await;
        // The last sample before the stall is at 1.499 s; it may be the one damaged.
        if s.timestamp_us >= 1_490_000 {
            break;
        }
    }
    host.drain(std::time::Duration::from_millis(500)).await;
    let summary = dev.stop();
    // A loaded machine can run the device later than the drain: over UDP what it sent
    // before it exited still waits in the socket.
    host.drain(std::time::Duration::from_millis(200)).await;
    let c = host.link.counters();
    let corrupted = summary.get("corrupted_tx");
    assert!(corrupted > 10, "5 % of ~1500 frames");
    assert_eq!(c.crc_errors, corrupted, "{c:?}");
    assert_eq!(c.framing_errors + c.malformed, 0, "{c:?}");
    assert!(summary.get("corrupted_rx") > 10);
    assert_eq!(summary.get("errors"), summary.get("corrupted_rx"));
    // Survived: samples kept coming and commands kept being taken — all that were
    // sent (one per sample) but the 5 % damaged. How many samples come before the
    // stall depends on the machine: the device's clock starts with its process and
    // streams from the host's hello, which a loaded machine makes late (1 033 of
    // ~1 425 seen), so the commands are judged against the samples, not a count.
    // (A link that did not survive its first damaged frame would see about 20.)
    assert!(received > 500, "{received}");
    let commands = summary.get("commands");
    assert!(
        commands as f64 > 0.85 * f64::from(received),
        "{commands} commands for {received} samples"
    );
    // The device reports the damage it saw in its heartbeats.
    assert!(host.heartbeats.iter().any(|h| h.rx_errors > 0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corruption_over_udp() {
    corruption_is_counted_and_survived(&["--link", UDP]).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corruption_over_a_pty() {
    corruption_is_counted_and_survived(&["--pty"]).await;
}

#[test]
fn bad_flags_fail_with_a_reason() {
    for (args, needle) in [
        (
            &["--rate", "0"][..],
            "rig.device.rate_hz = 0 is out of range",
        ),
        (
            &["--corrupt", "1.5"][..],
            "rig.faults.corrupt = 1.5 is out of range [0, 1] (--corrupt)",
        ),
        (&["--drop-tx=-0.1"][..], "(--drop-tx)"),
        (&["--link", "tcp:1.2.3.4:5"][..], "unknown scheme"),
        (&["--link", "sim"][..], "sim"),
        (
            &["--config", "/nonexistent/rig.toml"][..],
            "cannot read config file",
        ),
        (&["--k-pp", "abc"][..], "k-pp"),
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_aero-sim-device"))
            .args(args)
            .output()
            .expect("run");
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// A device process that is descheduled (here: stopped by SIGSTOP) catches up in a
/// burst of samples on waking; a host that answers every sample must not be
/// blamed for the burst by the watchdog.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_descheduled_device_does_not_trip_its_watchdog_on_catching_up() {
    // A watchdog long enough that the host's own hiccups on a loaded machine cannot
    // trip it, and a stop much longer still.
    let mut dev = Device::spawn(&["--link", UDP, "--watchdog-ms", "400"]);
    let mut host = Host::connect(&dev.uri()).await;
    host.hello().await;
    let pid = dev.child.id().to_string();
    let mut s = host.sample().await;
    for k in 0..1500 {
        if k == 300 {
            let stop = std::process::Command::new("kill")
                .args(["-STOP", &pid])
                .status();
            assert!(stop.unwrap().success());
            tokio::time::sleep(std::time::Duration::from_millis(1200)).await;
            let cont = std::process::Command::new("kill")
                .args(["-CONT", &pid])
                .status();
            assert!(cont.unwrap().success());
        }
        host.command(s.seq, [1.0, 0.0], true).await;
        s = host.sample().await;
    }
    let summary = dev.stop();
    assert_eq!(summary.get("watchdog_trips"), 0, "{:?}", summary.0);
}
