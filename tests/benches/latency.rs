//! Loop latency at 1 kHz against a free-running `aero-sim-device`: idle and with two
//! CPU-burning processes beside it, with and without `--realtime`, over UDP and a
//! pty, for three hosts in the same run:
//!
//! - `aero run` (its `--record` CSV gives each sample's arrival and turnaround);
//! - a bare echo host: the rig link's async `Link` on a current-thread Tokio
//!   runtime, answering each sample with 0 V;
//! - the kernel's floor: a blocking read / decode / encode / write loop on its own
//!   thread with `std` sockets (or the pty opened blocking), nothing else.
//!
//! ```sh
//! cargo build --release --bins && cargo bench -p aero-tests --bench latency
//! LATENCY_SECS=10 cargo bench -p aero-tests --bench latency   # a quick look
//! ```
//!
//! Per sample: *turnaround* is sample in → command out on the host; *late* is the
//! command's time after the device latched the sample, less the best case of the
//! second before (so transport, clock offset and a device slowly falling behind
//! cancel): a stall of the host shows there even when the samples, queued
//! meanwhile, are then answered quickly. A *deadline miss*
//! is a command more than one period (1 ms) late. The first second (handshake,
//! arming) is left out. `--realtime` applies to both the device and the host.

use std::io::{Read, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use aero_bridge::realtime::{self, RealtimeConfig};
use aero_bridge::rig::link::{Link, LinkOptions, LinkUri};
use aero_bridge::rig::proto::{FrameDecoder, Hello, Message, VoltageCommand, encode_frame};
use aero_tests::procs::{Csv, Proc, scratch};

const PERIOD_US: f64 = 1000.0;
const WARM_UP_US: f64 = 1e6;
/// Samples over which the best arrival is taken (one second).
const WINDOW: usize = 1000;

/// One sample as a host saw it (µs).
#[derive(Clone, Copy)]
struct Seen {
    /// Device clock at latch, since the first sample.
    device_us: f64,
    /// Host clock at arrival, since the host started.
    received_us: f64,
    turnaround_us: f64,
}

struct Row {
    host: &'static str,
    link: &'static str,
    load: bool,
    rt: bool,
    seen: Vec<Seen>,
    note: String,
}

fn pct(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 * q).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

impl Row {
    fn line(&self) -> String {
        let seen: Vec<Seen> = self
            .seen
            .iter()
            .copied()
            .filter(|s| s.device_us >= WARM_UP_US)
            .collect();
        let mut turn: Vec<f64> = seen.iter().map(|s| s.turnaround_us).collect();
        turn.sort_by(f64::total_cmp);
        // Arrival less device time, against its best over the last second: a host
        // stall is a jump; a device that slowly falls behind real time is not.
        let offset: Vec<f64> = seen.iter().map(|s| s.received_us - s.device_us).collect();
        let mut late: Vec<f64> = (0..seen.len())
            .map(|i| {
                let from = i.saturating_sub(WINDOW);
                let best = offset[from..=i]
                    .iter()
                    .copied()
                    .fold(f64::INFINITY, f64::min);
                offset[i] - best + seen[i].turnaround_us
            })
            .collect();
        late.sort_by(f64::total_cmp);
        let misses = late.iter().filter(|l| **l > PERIOD_US).count();
        format!(
            "| {} | {} | {} | {} | {:.0} / {:.0} / {:.0} / {:.0} | {:.0} / {:.0} | {} | {}{} |",
            self.host,
            self.link,
            if self.load { "2 burners" } else { "idle" },
            if self.rt { "yes" } else { "no" },
            pct(&turn, 0.5),
            pct(&turn, 0.99),
            pct(&turn, 0.999),
            turn.last().copied().unwrap_or(f64::NAN),
            pct(&late, 0.999),
            late.last().copied().unwrap_or(f64::NAN),
            misses,
            seen.len(),
            self.note,
        )
    }
}

fn device(link: &str, rt: bool) -> (Proc, String) {
    let mut args = match link {
        "udp" => vec!["--link", "udp:127.0.0.1:0"],
        _ => vec!["--pty"],
    };
    if rt {
        args.push("--realtime");
    }
    let dev = Proc::spawn("aero-sim-device", &args);
    let first = dev.first_line(Duration::from_secs(20));
    let uri = if link == "udp" {
        first
    } else {
        format!("serial:{first}")
    };
    (dev, uri)
}

fn aero(uri: &str, rt: bool, secs: f64, dir: &Path) -> (Vec<Seen>, String) {
    let record = dir.join("aero.csv");
    let duration = secs.to_string();
    let mut extra = vec![
        "--duration",
        &duration,
        "--record",
        record.to_str().unwrap(),
    ];
    if rt {
        extra.push("--realtime");
    }
    let run = Proc::aero_run(uri, &extra).wait(Duration::from_secs_f64(secs * 3.0 + 30.0));
    let summary = run.json();
    let csv = Csv::read(&record);
    let (t, rx, turn) = (
        csv.col("t"),
        csv.col("received_us"),
        csv.col("turnaround_us"),
    );
    let seen = csv
        .rows
        .iter()
        .map(|r| Seen {
            device_us: r[t] * 1e6,
            received_us: r[rx],
            turnaround_us: r[turn],
        })
        .collect();
    let note = match summary["state"].as_str() {
        Some("ARMED") => String::new(),
        other => format!(
            " (ended {}: {})",
            other.unwrap_or("?"),
            summary["last_fault"].as_str().unwrap_or("-")
        ),
    };
    (seen, note)
}

/// Sample → Seen bookkeeping shared by the two echo hosts.
struct Clock {
    start: Instant,
    ts0: Option<u32>,
    seen: Vec<Seen>,
}

impl Clock {
    fn new(secs: f64) -> Self {
        Clock {
            start: Instant::now(),
            ts0: None,
            seen: Vec::with_capacity((secs * 1000.0) as usize + 100),
        }
    }
    fn record(&mut self, ts: u32, received: Instant, sent: Instant) {
        let ts0 = *self.ts0.get_or_insert(ts);
        self.seen.push(Seen {
            device_us: f64::from(ts.wrapping_sub(ts0)),
            received_us: (received - self.start).as_secs_f64() * 1e6,
            turnaround_us: (sent - received).as_secs_f64() * 1e6,
        });
    }
    fn done(&self, secs: f64) -> bool {
        self.seen.last().is_some_and(|s| s.device_us >= secs * 1e6)
    }
}

fn zero_volts(seq: u32) -> Message {
    Message::Command(VoltageCommand::from_volts(seq, seq, 0.0, 0.0, false))
}

fn echo(uri: &str, rt: bool, secs: f64) -> Vec<Seen> {
    let uri: LinkUri = uri.parse().unwrap();
    std::thread::spawn(move || {
        if rt {
            realtime::apply(&rt_config()).unwrap().log();
        }
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async {
            let mut link = Link::connect(&uri, &LinkOptions::default()).await.unwrap();
            link.send(&Message::Hello(Hello::default())).await.unwrap();
            let mut clock = Clock::new(secs);
            while !clock.done(secs) {
                if let Message::Sample(s) = link.recv().await.unwrap() {
                    let received = Instant::now();
                    link.send(&zero_volts(s.seq)).await.unwrap();
                    clock.record(s.timestamp_us, received, Instant::now());
                }
            }
            clock.seen
        })
    })
    .join()
    .unwrap()
}

/// A blocking byte pipe: a connected UDP socket or the pty opened raw.
enum Pipe {
    Udp(std::net::UdpSocket),
    Tty(Box<dyn tokio_serial::SerialPort>),
}

impl Pipe {
    fn open(uri: &str) -> Pipe {
        if let Some(addr) = uri.strip_prefix("udp:") {
            let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            s.connect(addr).unwrap();
            Pipe::Udp(s)
        } else {
            let path = uri.strip_prefix("serial:").unwrap();
            let port = tokio_serial::new(path, 921_600)
                .timeout(Duration::from_secs(5))
                .open()
                .unwrap();
            Pipe::Tty(port)
        }
    }
    fn read(&mut self, buf: &mut [u8]) -> usize {
        match self {
            Pipe::Udp(s) => s.recv(buf).unwrap(),
            Pipe::Tty(p) => p.read(buf).unwrap(),
        }
    }
    fn write(&mut self, bytes: &[u8]) {
        match self {
            Pipe::Udp(s) => {
                s.send(bytes).unwrap();
            }
            Pipe::Tty(p) => p.write_all(bytes).unwrap(),
        }
    }
}

fn floor(uri: &str, rt: bool, secs: f64) -> Vec<Seen> {
    let uri = uri.to_string();
    std::thread::spawn(move || {
        if rt {
            realtime::apply(&rt_config()).unwrap().log();
        }
        let mut pipe = Pipe::open(&uri);
        pipe.write(
            encode_frame(&Message::Hello(Hello::default()))
                .unwrap()
                .as_bytes(),
        );
        let mut decoder = FrameDecoder::new();
        let mut buf = [0u8; 4096];
        let mut clock = Clock::new(secs);
        while !clock.done(secs) {
            let n = pipe.read(&mut buf);
            let received = Instant::now();
            let samples: Vec<_> = decoder
                .decode(&buf[..n])
                .filter_map(|m| match m {
                    Ok(Message::Sample(s)) => Some(s),
                    _ => None,
                })
                .collect();
            for s in samples {
                pipe.write(encode_frame(&zero_volts(s.seq)).unwrap().as_bytes());
                clock.record(s.timestamp_us, received, Instant::now());
            }
        }
        clock.seen
    })
    .join()
    .unwrap()
}

fn rt_config() -> RealtimeConfig {
    RealtimeConfig {
        enabled: true,
        ..RealtimeConfig::default()
    }
}

/// Two processes spinning on the CPU until dropped.
struct Burners(Vec<Child>);

impl Burners {
    fn start() -> Self {
        Burners(
            (0..2)
                .map(|_| {
                    Command::new("sh")
                        .args(["-c", "while :; do :; done"])
                        .stdout(Stdio::null())
                        .spawn()
                        .expect("sh")
                })
                .collect(),
        )
    }
}

impl Drop for Burners {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

fn main() {
    let secs: f64 = std::env::var("LATENCY_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let dir = scratch("latency");
    println!(
        "1 kHz, {secs} s per row (first second left out); turnaround and lateness in µs; \
         load average at start {}",
        load_average()
    );
    println!(
        "| host | link | load | realtime | turnaround p50 / p99 / p99.9 / max | late p99.9 / max | deadline misses | samples |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for load in [false, true] {
        let _burners = load.then(Burners::start);
        for link in ["udp", "pty"] {
            for rt in [false, true] {
                for host in ["aero run", "echo (tokio)", "floor (std)"] {
                    let (dev, uri) = device(link, rt);
                    let (seen, note) = match host {
                        "aero run" => aero(&uri, rt, secs, &dir),
                        "echo (tokio)" => (echo(&uri, rt, secs), String::new()),
                        _ => (floor(&uri, rt, secs), String::new()),
                    };
                    drop(dev);
                    let row = Row {
                        host,
                        link,
                        load,
                        rt,
                        seen,
                        note,
                    };
                    println!("{}", row.line());
                }
            }
        }
    }
    println!("load average at end {}", load_average());
    let _ = std::fs::remove_dir_all(&dir);
}
