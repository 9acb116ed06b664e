//! The port's thread over a scripted board: bring-up order, the way out, errors.

use std::sync::atomic::AtomicI64;
use std::time::Duration;

use super::*;
use crate::rig::link::hil::config::{AERO2_CARD, HilConfig};
use crate::rig::link::hil::session::HilCall;
use crate::rig::proto::{FaultCode, Hello, VoltageCommand};

/// Every call the board saw, in order.
#[derive(Debug, Clone, PartialEq)]
enum Call {
    Write(Outputs),
    SetCounts(Vec<u32>),
    CreateReader {
        samples: u32,
        mode: i32,
    },
    Start(f64),
    Arm {
        timeout_s: f64,
        other_values: Vec<f64>,
    },
    Reload,
    StopWatchdog,
    StopTask,
    Read,
}

#[derive(Default)]
struct Script {
    calls: Vec<Call>,
    counts: [i32; 2],
    /// The read that fails (its number), and how.
    fail_read: Option<(usize, i32)>,
    panic_read: Option<usize>,
    /// `hil_watchdog_start` refused with this code.
    refuse_watchdog: Option<i32>,
    /// Reloads that find the watchdog expired (their numbers).
    expired_at: Vec<usize>,
    reads: usize,
    reloads: usize,
}

#[derive(Clone, Default)]
struct FakeBoard(Arc<Mutex<Script>>);

fn err(call: HilCall, code: i32) -> CallError {
    CallError {
        call,
        code,
        text: None,
    }
}

const OUT_ANALOG: [u32; 2] = [0, 1];
const OUT_DIGITAL: [u32; 2] = [0, 1];
const OUT_LED: [u32; 3] = [11000, 11001, 11002];

impl FakeBoard {
    fn push(&self, c: Call) {
        lock(&self.0).calls.push(c);
    }

    fn calls(&self) -> Vec<Call> {
        lock(&self.0).calls.clone()
    }

    fn writes(&self) -> Vec<Outputs> {
        self.calls()
            .into_iter()
            .filter_map(|c| match c {
                Call::Write(o) => Some(o),
                _ => None,
            })
            .collect()
    }
}

impl Board for FakeBoard {
    fn string_property(&mut self, property: i32) -> Result<String, CallError> {
        Ok(format!("property {property}"))
    }

    fn set_encoder_counts(&mut self, channels: &[u32], counts: &[i32]) -> Result<(), CallError> {
        assert_eq!(counts, [0, 0]);
        lock(&self.0).counts = [0, 0];
        self.push(Call::SetCounts(channels.to_vec()));
        Ok(())
    }

    fn read(
        &mut self,
        _: &[u32],
        _: &[u32],
        _: &[u32],
        a: &mut [f64],
        e: &mut [i32],
        o: &mut [f64],
    ) -> Result<(), CallError> {
        self.task_read(a, e, o)
    }

    fn write(
        &mut self,
        analog: &[u32],
        digital: &[u32],
        other: &[u32],
        volts: &[f64],
        enable: &[bool],
        led: &[f64],
    ) -> Result<(), CallError> {
        assert_eq!(
            (analog, digital, other),
            (&OUT_ANALOG[..], &OUT_DIGITAL[..], &OUT_LED[..])
        );
        self.push(Call::Write(Outputs {
            volts: volts.try_into().unwrap(),
            enable: enable.try_into().unwrap(),
            led: led.try_into().unwrap(),
        }));
        Ok(())
    }

    fn create_reader(
        &mut self,
        samples: u32,
        analog: &[u32],
        encoder: &[u32],
        other: &[u32],
        mode: i32,
    ) -> Result<(), CallError> {
        assert_eq!((analog, encoder), (&[0, 1][..], &[2, 3][..]));
        assert_eq!(other, [14002, 14003, 3000, 3001, 3002]);
        self.push(Call::CreateReader { samples, mode });
        Ok(())
    }

    fn start_task(&mut self, hz: f64) -> Result<(), CallError> {
        self.push(Call::Start(hz));
        Ok(())
    }

    fn task_read(&mut self, a: &mut [f64], e: &mut [i32], _: &mut [f64]) -> Result<(), CallError> {
        // A board sample takes a moment (no assertion depends on how long).
        thread::sleep(Duration::from_millis(1));
        let mut s = lock(&self.0);
        s.reads += 1;
        s.calls.push(Call::Read);
        if s.panic_read == Some(s.reads) {
            drop(s);
            panic!("the scripted board panics in a read");
        }
        if let Some((n, code)) = s.fail_read
            && n == s.reads
        {
            return Err(err(HilCall::TaskRead, code));
        }
        s.counts[0] += 1;
        e.copy_from_slice(&s.counts);
        a.copy_from_slice(&[0.25, -0.5]);
        Ok(())
    }

    fn buffer_overflows(&mut self) -> Result<u64, CallError> {
        Ok(0)
    }

    fn arm_watchdog(
        &mut self,
        timeout_s: f64,
        analog: &[u32],
        digital: &[u32],
        other: &[u32],
        other_values: &[f64],
    ) -> Result<(), CallError> {
        assert_eq!(
            (analog, digital, other),
            (&OUT_ANALOG[..], &OUT_DIGITAL[..], &OUT_LED[..])
        );
        if let Some(code) = lock(&self.0).refuse_watchdog {
            return Err(err(HilCall::WatchdogStart, code));
        }
        self.push(Call::Arm {
            timeout_s,
            other_values: other_values.to_vec(),
        });
        Ok(())
    }

    fn reload_watchdog(&mut self) -> Result<bool, CallError> {
        let mut s = lock(&self.0);
        s.reloads += 1;
        s.calls.push(Call::Reload);
        Ok(!s.expired_at.contains(&s.reloads))
    }

    fn stop_watchdog(&mut self) -> Result<(), CallError> {
        self.push(Call::StopWatchdog);
        Ok(())
    }

    fn stop_task(&mut self) -> Result<(), CallError> {
        self.push(Call::StopTask);
        Ok(())
    }
}

/// A host clock that moves one period per look: no sample is ever stale.
struct Stepping {
    now: AtomicI64,
    step: i64,
}

impl HostClock for Stepping {
    fn now_ns(&self) -> i64 {
        self.now.fetch_add(self.step, Ordering::Relaxed)
    }

    fn sleep_until_ns(&self, _: i64) {}
}

fn cfg() -> HilPortConfig {
    HilPortConfig {
        card_type: AERO2_CARD.into(),
        identifier: "0".into(),
        settings: HilConfig::default().settings(AERO2_CARD, "0").unwrap(),
        rate_hz: 500.0,
        max_missed_deadlines: 5,
        realtime_priority: 0,
    }
}

async fn start(board: &FakeBoard, cfg: HilPortConfig) -> Result<HilPort, LinkError> {
    let mut b = board.clone();
    HilPort::start_with(cfg, move |cfg, shared, tx, ready| {
        let clock = Stepping {
            now: AtomicI64::new(0),
            step: 2_000_000,
        };
        drive(&mut b, "scripted", &cfg, &clock, &shared, &tx, ready);
    })
    .await
}

async fn next(port: &mut HilPort) -> Result<Received, LinkError> {
    tokio::time::timeout(Duration::from_secs(10), port.recv_message())
        .await
        .expect("the port said nothing for 10 s")
}

/// Waits (patiently) until the thread has gone its way out.
async fn stopped(board: &FakeBoard) {
    for _ in 0..2000 {
        if board.calls().last() == Some(&Call::StopTask) {
            return;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    panic!(
        "the thread did not stop the task: {:?}",
        board.calls().last()
    );
}

#[tokio::test]
async fn brings_up_zeroes_drives_and_switches_off_on_the_way_out() {
    let board = FakeBoard::default();
    let mut port = start(&board, cfg()).await.unwrap();
    // Bring-up: amplifiers off first, then the watchdog (red on expiry), then the task.
    let calls = board.calls();
    assert_eq!(calls[0], Call::Write(Outputs::off(led::AMBER)));
    assert_eq!(
        calls[1],
        Call::Arm {
            timeout_s: 0.25,
            other_values: led::RED.to_vec()
        }
    );
    assert_eq!(
        calls[2],
        Call::CreateReader {
            samples: 4,
            mode: 1
        }
    );
    assert_eq!(calls[3], Call::Start(500.0));
    assert!(port.report().board.watchdog);
    assert_eq!(port.report().board.product, "property 1");

    port.send(&Message::Hello(Hello::default())).unwrap();
    let info = loop {
        if let Message::Info(i) = next(&mut port).await.unwrap().msg {
            break i;
        }
    };
    assert_eq!(
        (info.pitch_counts_per_rev, info.sample_rate_hz),
        (2880, 500)
    );
    assert!(
        board
            .calls()
            .iter()
            .any(|c| matches!(c, Call::SetCounts(ch) if ch == &[2, 3]))
    );
    let r = next(&mut port).await.unwrap();
    let Message::Sample(s) = r.msg else {
        panic!("{r:?}")
    };
    assert!(s.pitch_counts < 10, "counted from 0: {s:?}");
    assert_eq!(
        r.extras.board.map(|b| b.motor_current_a),
        Some([0.25, -0.5]),
        "the board's readings beside the sample"
    );

    port.send(&Message::Command(VoltageCommand::from_volts(
        1, 0, 3.0, -2.0, true,
    )))
    .unwrap();
    loop {
        next(&mut port).await.unwrap();
        if board.writes().last().is_some_and(|o| o.enable == [true; 2]) {
            break;
        }
    }
    let on = *board.writes().last().unwrap();
    assert_eq!((on.volts, on.led), ([3.0, -2.0], led::GREEN));
    // Reloaded after every sample.
    let calls = board.calls();
    let reads = calls.iter().filter(|c| **c == Call::Read).count();
    let reloads = calls.iter().filter(|c| **c == Call::Reload).count();
    assert!(
        reloads + 1 >= reads && reloads > 0,
        "{reads} reads, {reloads} reloads"
    );

    drop(port);
    let calls = board.calls();
    let n = calls.len();
    assert_eq!(
        calls[n - 3..],
        [
            Call::Write(Outputs::off(led::RED)),
            Call::StopWatchdog,
            Call::StopTask
        ]
    );
}

#[tokio::test]
async fn a_failed_read_ends_the_link_with_the_call_and_switches_off() {
    let board = FakeBoard::default();
    lock(&board.0).fail_read = Some((5, -1234));
    let mut port = start(&board, cfg()).await.unwrap();
    port.send(&Message::Hello(Hello::default())).unwrap();
    let e = loop {
        if let Err(e) = next(&mut port).await {
            break e;
        }
    };
    assert_eq!(
        e.to_string(),
        "HIL card `quanser_aero2_usb` `0`: hil_task_read returned -1234"
    );
    stopped(&board).await;
    assert_eq!(board.writes().last(), Some(&Outputs::off(led::RED)));
    assert_eq!(
        port.report().counters.errors.get("hil_task_read -1234"),
        Some(&1)
    );
}

#[tokio::test]
async fn a_panic_in_the_thread_still_switches_off() {
    // In a process of its own: the ports' panic hook stops every
    // port of the process, and other tests run theirs beside this one.
    const CHILD: &str = "AERO_HIL_PANIC_TEST_CHILD";
    if std::env::var_os(CHILD).is_none() {
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "rig::link::hil::port::tests::a_panic_in_the_thread_still_switches_off",
                "--test-threads=1",
            ])
            .env(CHILD, "1")
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && text.contains("1 passed"),
            "{text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        return;
    }
    let board = FakeBoard::default();
    lock(&board.0).panic_read = Some(3);
    let mut port = start(&board, cfg()).await.unwrap();
    let e = next(&mut port).await.unwrap_err();
    assert!(matches!(e, LinkError::Closed), "{e}");
    stopped(&board).await;
    assert_eq!(board.writes().last(), Some(&Outputs::off(led::RED)));
}

#[tokio::test]
async fn a_board_without_a_watchdog_runs_and_says_so() {
    let board = FakeBoard::default();
    lock(&board.0).refuse_watchdog = Some(-85);
    let mut port = start(&board, cfg()).await.unwrap();
    port.send(&Message::Hello(Hello::default())).unwrap();
    while !matches!(next(&mut port).await.unwrap().msg, Message::Sample(_)) {}
    let report = port.report();
    assert!(!report.board.watchdog);
    assert!(
        report.to_string().contains("watchdog not supported"),
        "{report}"
    );
    assert_eq!(
        report.counters.errors.get("hil_watchdog_start -85"),
        Some(&1)
    );
    assert!(!board.calls().contains(&Call::Reload));
    drop(port);
    assert!(!board.calls().contains(&Call::StopWatchdog));
}

#[tokio::test]
async fn an_expired_watchdog_is_reported_and_armed_again() {
    let board = FakeBoard::default();
    lock(&board.0).expired_at = vec![8];
    let mut port = start(&board, cfg()).await.unwrap();
    port.send(&Message::Hello(Hello::default())).unwrap();
    let fault = loop {
        if let Message::Fault(f) = next(&mut port).await.unwrap().msg {
            break f;
        }
    };
    assert_eq!(fault.code, FaultCode::WATCHDOG);
    let arms = board
        .calls()
        .iter()
        .filter(|c| matches!(c, Call::Arm { .. }))
        .count();
    assert_eq!(arms, 2);
}
