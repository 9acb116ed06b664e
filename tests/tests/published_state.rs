//! What the ground sees is what the rig does: however samples stop — the device
//! killed (the link lost), a stalled rig, a silent SPI panel — the HEARTBEAT says
//! FAILSAFE at once (not armed, `system_status` CRITICAL), and while no sample comes
//! no ATTITUDE is sent again, `STALE` is, and `time_boot_ms` (the daemon's clock)
//! goes on. A ground DISARM after it shows as STANDBY.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use aero_bridge::mav::mavlink::MavlinkReader;
use aero_bridge::mav::mavlink::dialects::common::{MavMessage, MavModeFlag, MavState};
use aero_tests::procs::{Proc, scratch};

/// The ground end: the daemon sends to it (`udpout:`).
struct Ground {
    sock: UdpSocket,
}

impl Ground {
    fn bind() -> (Ground, String) {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
        let uri = format!("udpout:{}", sock.local_addr().unwrap());
        (Ground { sock }, uri)
    }

    /// The messages of the next datagram (none on a timeout).
    fn next(&self) -> Vec<MavMessage> {
        let mut buf = [0u8; 2048];
        let Ok(n) = self.sock.recv(&mut buf) else {
            return Vec::new();
        };
        let mut r = MavlinkReader::new(&buf[..n]);
        let mut out = Vec::new();
        while let Ok((_, m)) = r.read_any_message::<MavMessage>() {
            out.push(m);
        }
        out
    }

    /// Drops what is queued (sent before what the test waits for).
    fn drain(&self) {
        self.sock.set_nonblocking(true).unwrap();
        let mut buf = [0u8; 2048];
        while self.sock.recv(&mut buf).is_ok() {}
        self.sock.set_nonblocking(false).unwrap();
    }

    /// Reads until `done` says so (given each message), failing after `limit`.
    fn until(&self, what: &str, limit: Duration, mut done: impl FnMut(&MavMessage) -> bool) {
        let start = Instant::now();
        while start.elapsed() < limit {
            if self.next().iter().any(&mut done) {
                return;
            }
        }
        panic!("no {what} within {limit:?}");
    }

    /// What the ground reads while no sample comes: the next `heartbeats` HEARTBEATs
    /// say `status` (none armed), and between them no ATTITUDE, some STALE and a
    /// `time_boot_ms` that goes on.
    fn assert_stale(&self, status: MavState, heartbeats: usize) {
        let (mut beats, mut stale, mut times) = (0, 0, Vec::new());
        let start = Instant::now();
        while beats < heartbeats {
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "too few heartbeats"
            );
            for m in self.next() {
                match m {
                    MavMessage::HEARTBEAT(h) => {
                        assert!(
                            !h.base_mode
                                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                            "armed while no sample comes: {h:?}"
                        );
                        assert_eq!(h.system_status, status, "{h:?}");
                        beats += 1;
                    }
                    MavMessage::ATTITUDE(a) => {
                        panic!("ATTITUDE re-sent while no sample comes: {a:?}")
                    }
                    MavMessage::NAMED_VALUE_FLOAT(v) if v.name.to_str() == Ok("STALE") => {
                        stale += 1;
                        times.push(v.time_boot_ms);
                    }
                    MavMessage::SYSTEM_TIME(t) => times.push(t.time_boot_ms),
                    _ => {}
                }
            }
        }
        assert!(stale > 0, "no STALE in {heartbeats} heartbeats");
        let (first, last) = (times.iter().min(), times.iter().max());
        assert!(
            first < last,
            "time_boot_ms stood still while no sample came: {times:?}"
        );
    }
}

/// The device's own clock, so a daemon late by a hiccup is not a failsafe; the
/// failsafe tested is the one the silence causes.
const RUN_TOML: &str = "[link]\nsample_timeout_ms = 200.0\nlink_lost_ms = 1000\n";

/// `aero run --link LINK --arm --json` sending MAVLink to a new ground end.
fn daemon(dir: &std::path::Path, link: &str, toml: &str, extra: &[&str]) -> (Proc, Ground) {
    let (ground, uri) = Ground::bind();
    let cfg = dir.join("run.toml");
    std::fs::write(&cfg, toml).unwrap();
    let mut args = vec![
        "run",
        "--link",
        link,
        "--arm",
        "--mavlink",
        &uri,
        "--no-save",
        "--quiet",
        "--json",
        "--config",
        cfg.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    (Proc::spawn("aero", &args), ground)
}

/// Armed over MAVLink too; then `stop` silences the rig, and the ground must read
/// FAILSAFE, stale.
fn samples_stop(
    test: &str,
    device_args: &[&str],
    link: impl Fn(&str) -> String,
    toml: &str,
    stop: &str,
) {
    let dir = scratch(test);
    let device = Proc::spawn("aero-sim-device", device_args);
    let first = device.first_line(Duration::from_secs(20));
    let (d, ground) = daemon(&dir, &link(&first), toml, &[]);
    d.wait_transition("ARMED", Duration::from_secs(60));
    ground.until("armed HEARTBEAT", Duration::from_secs(30), |m| {
        matches!(m, MavMessage::HEARTBEAT(h)
            if h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED))
    });
    device.signal(stop);
    d.wait_transition("FAILSAFE", Duration::from_secs(30));
    // What was sent before the failsafe is of no interest.
    ground.drain();
    // Within a heartbeat or two (samples or not), the HEARTBEAT says so.
    ground.until("CRITICAL HEARTBEAT", Duration::from_secs(10), |m| {
        matches!(m, MavMessage::HEARTBEAT(h) if h.system_status == MavState::MAV_STATE_CRITICAL)
    });
    // Stale from the sample timeout on (a lost link fails safe before it).
    ground.until(
        "STALE",
        Duration::from_secs(10),
        |m| matches!(m, MavMessage::NAMED_VALUE_FLOAT(v) if v.name.to_str() == Ok("STALE")),
    );
    ground.assert_stale(MavState::MAV_STATE_CRITICAL, 3);
    if stop == "-STOP" {
        device.signal("-CONT");
    }
    let out = d.terminate(Duration::from_secs(30));
    let summary = out.json();
    assert_eq!(summary["state"], "FAILSAFE", "{summary}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_device_is_failsafe_and_stale_on_mavlink() {
    samples_stop(
        "published-killed",
        &["--pty"],
        |path| format!("serial:{path}"),
        RUN_TOML,
        "-KILL",
    );
}

#[test]
fn a_stalled_rig_is_failsafe_and_stale_on_mavlink() {
    samples_stop(
        "published-stalled",
        &["--pty", "--stall-at", "3", "--stall-for", "30"],
        |path| format!("serial:{path}"),
        RUN_TOML,
        // The device stalls by itself; the signal only proves the test waited.
        "-CONT",
    );
}

#[test]
fn a_silent_spi_panel_is_failsafe_and_stale_on_mavlink() {
    let dir = scratch("published-spi-sock");
    let sock = dir.join("spi");
    samples_stop(
        "published-spi",
        &["--spi-sim", sock.to_str().unwrap(), "--seed", "3"],
        |uri| uri.to_owned(),
        "[link]\nrate_hz = 500\nmax_missed_deadlines = 500\nsample_timeout_ms = 200.0\n",
        "-STOP",
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn before_any_sample_the_ground_reads_stale_and_disarmed() {
    // A rig that never answers: nothing to fail safe from, and nothing to show.
    let dir = scratch("published-never");
    let (d, ground) = daemon(&dir, "udp:127.0.0.1:9", RUN_TOML, &[]);
    ground.assert_stale(MavState::MAV_STATE_STANDBY, 2);
    let out = d.terminate(Duration::from_secs(30));
    assert_eq!(out.json()["state"], "DISARMED");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn duration_ends_on_wall_time_once_the_rig_is_gone_and_exits_3() {
    let dir = scratch("published-duration");
    let device = Proc::spawn("aero-sim-device", &["--pty"]);
    let path = device.first_line(Duration::from_secs(20));
    let (d, _ground) = daemon(
        &dir,
        &format!("serial:{path}"),
        RUN_TOML,
        &["--duration", "20"],
    );
    d.wait_transition("ARMED", Duration::from_secs(60));
    device.signal("-KILL");
    // Device time stops with the device; the run still ends.
    let out = d.wait(Duration::from_secs(120));
    assert_eq!(out.code, Some(3), "ended in FAILSAFE\n{}", out.stderr);
    let s = out.json();
    assert_eq!(s["ended_by"], "wall_time", "{s}");
    assert!(s["device_time_s"].as_f64().unwrap() < 20.0, "{s}");
    let _ = std::fs::remove_dir_all(&dir);
}
