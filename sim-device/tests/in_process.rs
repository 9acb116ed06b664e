//! The device in the host's process, as `aero run` uses it: `serve` on the device end of
//! the bridge's `mem_pair()`.

mod common;

use aero_bridge::rig::link::mem_pair;
use aero_bridge::rig::proto::Status;
use aero_sim_device::RigConfig;
use aero_sim_device::device::serve;
use common::Host;
use tokio::sync::oneshot;

fn start(
    cfg: RigConfig,
) -> (
    Host,
    oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<aero_sim_device::DeviceSummary, aero_sim_device::DeviceError>>,
) {
    let (host, device) = mem_pair();
    let (stop, stopped) = oneshot::channel::<()>();
    let task = tokio::spawn(serve(cfg, device, async {
        let _ = stopped.await;
    }));
    (Host::new(host), stop, task)
}

#[tokio::test]
async fn serves_until_told_to_stop() {
    let (mut host, stop, task) = start(RigConfig::default());
    host.hello().await;
    for _ in 0..50 {
        let s = host.sample().await;
        host.command(s.seq, [1.0, 0.0], true).await;
    }
    stop.send(()).unwrap();
    let summary = task.await.unwrap().unwrap();
    // Commands still in flight when the stop arrives are not counted.
    assert!((1..=50).contains(&summary.commands), "{summary}");
    assert!(summary.samples >= 50, "{summary}");
    assert_eq!(summary.errors, 0);
}

#[tokio::test]
async fn ends_when_the_host_closes_the_link() {
    let (mut host, _stop, task) = start(RigConfig::default());
    host.hello().await;
    host.sample().await;
    drop(host);
    let summary = task.await.unwrap().unwrap();
    assert!(summary.samples >= 1);
}

#[tokio::test]
async fn bad_config_is_refused_before_serving() {
    let mut cfg = RigConfig::default();
    cfg.device.rate_hz = f64::NAN;
    let (_host, _stop, task) = start(cfg);
    let err = task.await.unwrap().unwrap_err();
    assert!(err.to_string().contains("rate"), "{err}");
}

#[tokio::test]
async fn lockstep_survives_lost_frames_by_sending_again() {
    let mut cfg = RigConfig::default();
    cfg.device.lockstep = true;
    cfg.device.watchdog_ms = 5;
    cfg.faults.drop_rx = 0.1;
    cfg.faults.drop_tx = 0.1;
    let (mut host, stop, task) = start(cfg);
    host.hello().await;
    let mut s = host.sample().await;
    let mut newest = s.seq;
    while newest < 300 {
        host.command(s.seq, [1.0, 0.0], true).await;
        s = host.sample().await;
        // A lost sample is sent again, a lost command answered again: no number is skipped.
        if s.seq > newest {
            assert_eq!(s.seq, newest + 1);
            newest = s.seq;
        }
    }
    stop.send(()).unwrap();
    let summary = task.await.unwrap().unwrap();
    assert!(
        summary.dropped_rx > 0 && summary.dropped_tx > 0,
        "{summary}"
    );
    assert!(summary.resends > 0, "{summary}");
    assert_eq!(summary.watchdog_trips, 0, "lockstep's watchdog cannot trip");
}

#[tokio::test]
async fn reboot_restarts_numbering_and_needs_a_new_hello() {
    let mut cfg = RigConfig::default();
    cfg.faults.reboot_at_s = Some(0.2);
    let (mut host, stop, task) = start(cfg);
    host.hello().await;
    let mut last = host.sample().await;
    loop {
        host.command(last.seq, [3.0, 0.0], true).await;
        let s = host.sample().await;
        if s.timestamp_us >= 150_000 {
            last = s;
            break;
        }
        last = s;
    }
    assert!(last.status.contains(Status::MOTORS_ENABLED) && last.pitch_counts > 0);
    // The reboot ends the session: heartbeats only, their uptime from 0 again.
    let reboot = loop {
        if let Some(at) = host
            .heartbeats
            .windows(2)
            .position(|w| w[1].uptime_ms < w[0].uptime_ms)
        {
            break at;
        }
        assert!(host.heartbeats.len() < 100, "uptime never restarted");
        host.next_heartbeat().await;
    };
    assert!(
        !host.heartbeats[reboot + 1]
            .status
            .contains(Status::MOTORS_ENABLED)
    );
    host.hello().await;
    let s = host.sample().await;
    assert!(s.seq < 50, "numbering restarted: {s:?}");
    assert!(!s.status.contains(Status::MOTORS_ENABLED));
    stop.send(()).unwrap();
    let summary = task.await.unwrap().unwrap();
    assert_eq!(summary.reboots, 1);
}
