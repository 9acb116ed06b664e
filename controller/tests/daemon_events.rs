//! The daemon in-process on memory links, on tokio's paused clock: each test plays
//! the device by hand and checks what the daemon does and when, in virtual time
//! (exact, whatever the machine's load).

use std::time::Duration;

use aero_bridge::rig::link::{Link, mem_pair};
use aero_bridge::rig::proto::{DeviceInfo, Message, SensorSample, Status};
use aero_controller::daemon::config::DaemonConfig;
use aero_controller::daemon::run::{RigSource, RunOptions, RunSummary, run_on};
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use tokio::time::Instant;

fn config() -> DaemonConfig {
    let mut cfg = DaemonConfig::default();
    cfg.mavlink.endpoints.clear();
    cfg.link.handshake_timeout_ms = 250;
    cfg.link.reconnect_backoff_ms = [50, 400];
    cfg.link.sample_timeout_ms = 20.0;
    cfg.link.link_lost_ms = 500;
    cfg
}

struct Daemon {
    links: mpsc::UnboundedSender<Link>,
    stop: oneshot::Sender<()>,
    task: JoinHandle<anyhow::Result<RunSummary>>,
}

/// Starts the daemon; it gets its links from `Daemon::links`.
fn start(arm: bool) -> Daemon {
    start_recording(arm, None)
}

/// [`start`], recording to `record`.
fn start_recording(arm: bool, record: Option<std::path::PathBuf>) -> Daemon {
    let (links, rx) = mpsc::unbounded_channel();
    let (stop, stopped) = oneshot::channel::<()>();
    let opts = RunOptions {
        config: config(),
        params_file: None,
        arm: arm.then_some("--arm"),
        duration_s: None,
        record,
        status_line: false,
        aux: tokio::runtime::Handle::current(),
        realtime: Default::default(),
        json_events: false,
        foxglove: None,
    };
    let source = RigSource::Links {
        links: rx,
        fatal_on_loss: false,
    };
    let task = tokio::spawn(run_on(opts, source, async {
        let _ = stopped.await;
    }));
    Daemon { links, stop, task }
}

impl Daemon {
    /// A new link to the daemon; the device's end is returned.
    fn plug(&self) -> Link {
        let (host, device) = mem_pair();
        self.links.send(host).expect("daemon gone");
        device
    }

    /// A new link on which the device has answered the daemon's Hello.
    async fn plug_and_greet(&self) -> Link {
        let mut dev = self.plug();
        next(&mut dev, is_hello).await;
        dev.send(&Message::Info(DeviceInfo::default()))
            .await
            .unwrap();
        dev
    }

    async fn stop(self) -> RunSummary {
        let _ = self.stop.send(());
        self.task.await.expect("daemon task").expect("daemon run")
    }
}

/// The next message of `kind` on the device's end; others are skipped.
async fn next(dev: &mut Link, want: fn(&Message) -> bool) -> Message {
    loop {
        let m = dev.recv().await.expect("link");
        if want(&m) {
            return m;
        }
    }
}

fn is_hello(m: &Message) -> bool {
    matches!(m, Message::Hello(_))
}

fn sample(seq: u32) -> Message {
    Message::Sample(SensorSample {
        seq,
        timestamp_us: seq * 1000,
        pitch_counts: 0,
        yaw_counts: 0,
        gyro: None,
        status: Status::MOTORS_ENABLED,
    })
}

#[tokio::test(start_paused = true)]
async fn an_unanswered_hello_is_repeated_with_a_doubling_capped_back_off() {
    let daemon = start(false);
    let mut dev = daemon.plug();
    let mut at = Vec::new();
    for _ in 0..7 {
        next(&mut dev, is_hello).await;
        at.push(Instant::now());
    }
    let gaps: Vec<u128> = at.windows(2).map(|w| (w[1] - w[0]).as_millis()).collect();
    // The handshake timeout, then the back-off: doubling, capped at 400 ms.
    assert_eq!(gaps, [250, 50, 100, 200, 400, 400]);
    let summary = daemon.stop().await;
    assert_eq!(summary.state, "DISARMED");
    assert_eq!(summary.samples, 0);
}

#[tokio::test(start_paused = true)]
async fn a_lost_link_is_replaced_and_the_handshake_redone() {
    let daemon = start(false);
    let mut dev = daemon.plug_and_greet().await;
    for seq in 0..5 {
        dev.send(&sample(seq)).await.unwrap();
        next(&mut dev, |m| matches!(m, Message::Command(_))).await;
    }
    drop(dev);
    let lost = Instant::now();
    // The daemon notices, waits its back-off, and takes the next link.
    let mut dev = daemon.plug();
    next(&mut dev, is_hello).await;
    assert_eq!((Instant::now() - lost).as_millis(), 50, "one back-off");
    let summary = daemon.stop().await;
    assert_eq!(summary.reconnects, 1);
    assert_eq!(summary.samples, 5);
}

#[tokio::test(start_paused = true)]
async fn a_silent_armed_rig_means_failsafe_after_the_sample_timeout() {
    let daemon = start(true);
    let mut dev = daemon.plug_and_greet().await;
    let mut armed = false;
    for seq in 0..40 {
        dev.send(&sample(seq)).await.unwrap();
        let Message::Command(c) = next(&mut dev, |m| matches!(m, Message::Command(_))).await else {
            unreachable!()
        };
        armed |= c.enable;
        tokio::time::advance(Duration::from_millis(1)).await;
    }
    assert!(armed, "auto-armed after its first samples");
    // Silence: the sample timeout (20 ms) passes, the link-lost time (500 ms) does not.
    tokio::time::sleep(Duration::from_millis(100)).await;
    let summary = daemon.stop().await;
    assert_eq!(summary.state, "FAILSAFE");
    let fault = summary.last_fault.unwrap_or_default();
    assert!(fault.contains("no sensor sample for 20.0 ms"), "{fault}");
}

#[tokio::test(start_paused = true)]
async fn a_device_of_another_protocol_version_stops_the_run_naming_both() {
    let daemon = start(true);
    let mut dev = daemon.plug();
    next(&mut dev, is_hello).await;
    dev.send(&Message::Info(DeviceInfo {
        version: 2,
        ..DeviceInfo::default()
    }))
    .await
    .unwrap();
    // Samples after it are never acted on: no command answers them.
    let _ = dev.send(&sample(0)).await;
    let err = tokio::time::timeout(Duration::from_secs(5), daemon.task)
        .await
        .expect("the daemon ran on with a v2 rig")
        .expect("daemon task")
        .expect_err("a v2 rig was driven");
    let err = format!("{err:#}");
    assert!(err.contains("protocol v2, this host v1"), "{err}");
}

#[tokio::test(start_paused = true)]
async fn an_estimator_spoilt_by_absurd_counts_is_reset_once_recorded_and_replayed() {
    use aero_controller::record::What;
    use aero_controller::replay::{self, Mode};
    let dir = std::env::temp_dir().join(format!("aero-reset-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("reset.csv");
    let daemon = start_recording(false, Some(csv.clone()));
    let mut dev = daemon.plug_and_greet().await;
    // 0.3 s of counts at the ends of their range, then sane ones.
    for seq in 0..1500u32 {
        let counts = match seq {
            0..300 if seq % 2 == 0 => i32::MIN,
            0..300 => i32::MAX,
            _ => 0,
        };
        let Message::Sample(s) = sample(seq) else {
            unreachable!()
        };
        let s = SensorSample {
            pitch_counts: counts,
            yaw_counts: counts,
            ..s
        };
        dev.send(&Message::Sample(s)).await.unwrap();
        next(&mut dev, |m| matches!(m, Message::Command(_))).await;
        tokio::time::advance(Duration::from_millis(1)).await;
    }
    let summary = daemon.stop().await;
    assert!(
        summary.estimator_resets >= 1
            && summary.estimator_reset_samples >= summary.estimator_resets,
        "{summary}"
    );
    let (meta, rows) = replay::open(&csv).unwrap();
    let said = meta
        .event
        .iter()
        .filter(|e| matches!(e.what, What::EstimatorReset { .. }))
        .count() as u64;
    assert_eq!(said, summary.estimator_resets, "{:?}", meta.event);
    let outcome =
        replay::replay(&meta, &meta.config, rows, Mode::AsRecorded, |_, _| Ok(())).unwrap();
    assert_eq!(outcome.samples, 1500);
    assert_eq!(outcome.first_difference, None);
    let _ = std::fs::remove_dir_all(&dir);
}
