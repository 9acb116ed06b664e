//! A minimal host for the tests: the bridge's host-side link, the handshake, and the
//! real binary as a child process.

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

use aero_bridge::rig::link::{Link, LinkOptions, LinkUri};
use aero_bridge::rig::proto::{
    DeviceInfo, Fault, Heartbeat, Hello, Message, SensorSample, VoltageCommand,
};

/// Only to keep a broken device from hanging the test run; nothing is timed.
pub const HANG: Duration = Duration::from_secs(20);

pub struct Host {
    pub link: Link,
    pub seq: u32,
    pub heartbeats: Vec<Heartbeat>,
    pub faults: Vec<Fault>,
}

impl Host {
    pub fn new(link: Link) -> Self {
        Host {
            link,
            seq: 0,
            heartbeats: Vec::new(),
            faults: Vec::new(),
        }
    }

    pub async fn connect(uri: &str) -> Self {
        let uri: LinkUri = uri.parse().expect("uri");
        Host::new(
            Link::connect(&uri, &LinkOptions::default())
                .await
                .expect("connect"),
        )
    }

    async fn recv_any(&mut self) -> Message {
        tokio::time::timeout(HANG, self.link.recv())
            .await
            .expect("device went silent")
            .expect("link failed")
    }

    /// Hello every 100 ms until a DeviceInfo comes back (docs/protocol.md).
    pub async fn hello(&mut self) -> DeviceInfo {
        let deadline = tokio::time::Instant::now() + HANG;
        loop {
            assert!(tokio::time::Instant::now() < deadline, "no DeviceInfo");
            self.link
                .send(&Message::Hello(Hello::default()))
                .await
                .expect("send hello");
            let wait = tokio::time::sleep(Duration::from_millis(100));
            tokio::pin!(wait);
            loop {
                tokio::select! {
                    () = &mut wait => break,
                    m = self.link.recv() => match m.expect("link failed") {
                        Message::Info(info) => return info,
                        other => self.note(other),
                    },
                }
            }
        }
    }

    fn note(&mut self, m: Message) {
        match m {
            Message::Heartbeat(h) => self.heartbeats.push(h),
            Message::Fault(f) => self.faults.push(f),
            _ => {}
        }
    }

    /// The next sample; heartbeats and faults on the way are kept.
    pub async fn sample(&mut self) -> SensorSample {
        loop {
            match self.recv_any().await {
                Message::Sample(s) => return s,
                other => self.note(other),
            }
        }
    }

    pub async fn command(&mut self, answers: u32, volts: [f64; 2], enable: bool) {
        let cmd = VoltageCommand::from_volts(self.seq, answers, volts[0], volts[1], enable);
        self.seq = self.seq.wrapping_add(1);
        self.link
            .send(&Message::Command(cmd))
            .await
            .expect("send command");
    }

    /// Waits for the next heartbeat (kept in `heartbeats`); samples on the way are dropped.
    pub async fn next_heartbeat(&mut self) {
        loop {
            match self.recv_any().await {
                Message::Heartbeat(h) => {
                    self.heartbeats.push(h);
                    return;
                }
                other => self.note(other),
            }
        }
    }

    /// Everything still arriving until the link has been quiet for `quiet`.
    pub async fn drain(&mut self, quiet: Duration) {
        while let Ok(Ok(m)) = tokio::time::timeout(quiet, self.link.recv()).await {
            self.note(m);
        }
    }
}

/// The real `aero-sim-device` with `args`; the first line it prints is where to connect.
pub struct Device {
    pub child: Child,
    pub stdout: BufReader<ChildStdout>,
    pub connect_to: String,
}

impl Device {
    pub fn spawn(args: &[&str]) -> Device {
        let mut child = Command::new(env!("CARGO_BIN_EXE_aero-sim-device"))
            .args(args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn aero-sim-device");
        let mut stdout = BufReader::new(child.stdout.take().expect("stdout"));
        let mut first = String::new();
        stdout.read_line(&mut first).expect("first line");
        let connect_to = first.trim().to_owned();
        assert!(!connect_to.is_empty(), "the device printed no address");
        Device {
            child,
            stdout,
            connect_to,
        }
    }

    /// `udp:127.0.0.1:PORT` printed by a device spawned with `--link udp:127.0.0.1:0`.
    pub fn uri(&self) -> String {
        if self.connect_to.starts_with('/') {
            format!("serial:{}", self.connect_to)
        } else {
            self.connect_to.clone()
        }
    }

    /// SIGTERM, then the summary line parsed into `key → value`.
    pub fn stop(&mut self) -> Summary {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .expect("kill");
        assert!(status.success());
        let mut rest = String::new();
        self.stdout.read_to_string(&mut rest).expect("stdout");
        let exit = self.child.wait().expect("wait");
        assert!(exit.success(), "exit status {exit}");
        let line = rest
            .lines()
            .find(|l| l.starts_with("aero-sim-device: "))
            .unwrap_or_else(|| panic!("no summary line in {rest:?}"));
        Summary(
            line.trim_start_matches("aero-sim-device: ")
                .split_whitespace()
                .filter_map(|kv| kv.split_once('='))
                .map(|(k, v)| (k.to_owned(), v.to_owned()))
                .collect(),
        )
    }
}

pub struct Summary(pub Vec<(String, String)>);

impl Summary {
    pub fn get(&self, key: &str) -> u64 {
        self.0
            .iter()
            .find(|(k, _)| k == key)
            .unwrap_or_else(|| panic!("no {key} in summary"))
            .1
            .parse()
            .expect("number")
    }
}

impl Drop for Device {
    /// A failed test must not leave the device running.
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
