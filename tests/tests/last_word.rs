//! What cannot end cleanly still ends with 0 V on the wire: `aero run`, armed over a
//! UDP link to a device this test plays, dies mid-run by an abort, a segfault,
//! SIGTRAP or SIGSYS (the hidden `--test-die KIND@N`), and the last command the
//! device hears is 0 V with the motors disabled and the next sequence number — the
//! frame `rig::link::last_word` kept ready — while the process still dies of its
//! signal.

use std::time::Duration;

use aero_bridge::rig::link::{Link, LinkUri};
use aero_bridge::rig::proto::{DeviceInfo, Message, SensorSample, Status, VoltageCommand};
use aero_tests::procs::Proc;

/// What the device heard.
struct Heard {
    commands: Vec<VoltageCommand>,
}

/// Plays a device in lockstep (a sample after each command) on `link` until the host
/// has gone quiet for good: its process exited, so what it sent is all queued here.
async fn serve(mut link: Link, done: tokio::sync::oneshot::Receiver<()>) -> Heard {
    let mut commands = Vec::new();
    let mut seq = 0u32;
    let sample = |seq: u32| {
        Message::Sample(SensorSample {
            seq,
            timestamp_us: seq.wrapping_mul(1000),
            pitch_counts: 0,
            yaw_counts: 0,
            gyro: None,
            status: Status::MOTORS_ENABLED,
        })
    };
    tokio::pin!(done);
    let mut exited = false;
    loop {
        // Once the host has exited, what it sent is queued: read until none is left.
        let wait = if exited {
            Duration::from_millis(200)
        } else {
            Duration::from_secs(120)
        };
        let msg = tokio::select! {
            m = tokio::time::timeout(wait, link.recv()) => match m {
                Ok(Ok(m)) => m,
                _ if exited => break,
                Ok(Err(e)) => panic!("device link: {e}"),
                Err(_) => panic!("the host went quiet while running"),
            },
            _ = &mut done, if !exited => {
                exited = true;
                continue;
            }
        };
        match msg {
            Message::Hello(_) => {
                let info = DeviceInfo {
                    device_id: 0xAE50_0700,
                    ..DeviceInfo::default()
                };
                let _ = link.send(&Message::Info(info)).await;
                let _ = link.send(&sample(seq)).await;
            }
            Message::Command(c) => {
                commands.push(c);
                if !exited {
                    seq += 1;
                    let _ = link.send(&sample(seq)).await;
                }
            }
            _ => {}
        }
    }
    Heard { commands }
}

fn dies_with_zero_volts_last(kind: &str) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let uri: LinkUri = "udp:127.0.0.1:0".parse().unwrap();
        let link = Link::serve(&uri).await.unwrap();
        let port = link.local_addr().unwrap().port();
        let (tx, done) = tokio::sync::oneshot::channel();
        let device = tokio::spawn(serve(link, done));
        let die = format!("{kind}@3000");
        let d = Proc::aero_run(
            &format!("udp:127.0.0.1:{port}"),
            &["--test-die", &die, "--no-save"],
        );
        let out = tokio::task::spawn_blocking(move || d.wait(Duration::from_secs(120)))
            .await
            .unwrap();
        let _ = tx.send(());
        let heard = device.await.unwrap();
        assert!(
            !out.success && out.code.is_none(),
            "{kind}: the process should die of its signal, exited {:?}\n{}",
            out.code,
            out.stderr
        );
        assert!(
            out.stdout.contains("\"to\":\"ARMED\""),
            "{kind}: never armed\n{}",
            out.stderr
        );
        let c = &heard.commands;
        assert!(
            c.iter()
                .any(|c| c.enable && (c.pitch_mv != 0 || c.yaw_mv != 0)),
            "{kind}: no volts were ever commanded"
        );
        let (last, before) = (c[c.len() - 1], c[c.len() - 2]);
        assert!(
            !last.enable && last.pitch_mv == 0 && last.yaw_mv == 0,
            "{kind}: the last command drives the motors: {last:?}"
        );
        assert_eq!(
            last.seq,
            before.seq.wrapping_add(1),
            "{kind}: {before:?} {last:?}"
        );
        assert!(
            before.enable,
            "{kind}: the last word should follow an armed command"
        );
    });
}

#[test]
fn an_abort_says_zero_volts_last() {
    dies_with_zero_volts_last("abort");
}

#[test]
fn a_segfault_says_zero_volts_last() {
    dies_with_zero_volts_last("segv");
}

#[test]
fn sigtrap_says_zero_volts_last() {
    dies_with_zero_volts_last("trap");
}

#[test]
fn sigsys_says_zero_volts_last() {
    dies_with_zero_volts_last("sys");
}
