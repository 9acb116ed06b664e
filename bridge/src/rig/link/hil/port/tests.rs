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
    /// One kind of channel alone (the others empty).
    WriteKind {
        analog: Vec<f64>,
        digital: Vec<bool>,
        other: Vec<f64>,
    },
    SetCounts(Vec<u32>),
    CreateReader {
        samples: u32,
        mode: i32,
    },
    Start(f64),
    Clear,
    Directions(Vec<u32>),
    Quadrature(Vec<u32>),
    /// The expiration states (the LED's values, if it took them).
    States(Option<Vec<f64>>),
    StartWatchdog(f64),
    Reload,
    StopWatchdog,
    StopTask,
    DeleteTask,
    Read,
    ImmediateRead,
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
    /// The LED's expiration state refused.
    refuse_led: bool,
    /// Reloads that find the watchdog expired (their numbers).
    expired_at: Vec<usize>,
    /// Expired (and so refusing reads and writes) until cleared.
    expired: bool,
    /// The combined write refused (each kind alone works).
    refuse_combined_write: bool,
    /// Immediate reads that see the beam moving (tachometers at 100 counts/s).
    moving_reads: usize,
    /// The task read that blocks until `hil_task_stop` (its number).
    block_read: Option<usize>,
    /// A read that never returns (its number).
    hang_read: Option<usize>,
    task_stopped: bool,
    task: bool,
    reads: usize,
    immediate_reads: usize,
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

fn protected(s: &Script, call: HilCall) -> Result<(), CallError> {
    if s.expired {
        Err(err(call, -2000))
    } else {
        Ok(())
    }
}

impl Board for FakeBoard {
    fn string_property(&mut self, property: i32) -> Result<String, CallError> {
        Ok(format!("property {property}"))
    }

    fn watchdog_clear(&mut self) -> Result<bool, CallError> {
        let mut s = lock(&self.0);
        s.calls.push(Call::Clear);
        Ok(std::mem::replace(&mut s.expired, false))
    }

    fn watchdog_is_expired(&mut self) -> Result<bool, CallError> {
        Ok(lock(&self.0).expired)
    }

    fn set_digital_directions(&mut self, outputs: &[u32]) -> Result<(), CallError> {
        self.push(Call::Directions(outputs.to_vec()));
        Ok(())
    }

    fn set_quadrature_4x(&mut self, encoders: &[u32]) -> Result<(), CallError> {
        self.push(Call::Quadrature(encoders.to_vec()));
        Ok(())
    }

    fn set_encoder_counts(&mut self, channels: &[u32], counts: &[i32]) -> Result<(), CallError> {
        assert_eq!(counts, [0, 0]);
        let mut s = lock(&self.0);
        protected(&s, HilCall::SetEncoderCounts)?;
        s.counts = [0, 0];
        s.calls.push(Call::SetCounts(channels.to_vec()));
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
        let mut s = lock(&self.0);
        protected(&s, HilCall::Read)?;
        s.immediate_reads += 1;
        s.calls.push(Call::ImmediateRead);
        e.copy_from_slice(&s.counts);
        a.copy_from_slice(&[0.0, 0.0]);
        let moving = s.immediate_reads <= s.moving_reads;
        o.copy_from_slice(&[if moving { 100.0 } else { 0.0 }, 0.0, 0.0, 0.0, 0.0]);
        Ok(())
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
        let mut s = lock(&self.0);
        protected(&s, HilCall::Write)?;
        let combined = !analog.is_empty() && !digital.is_empty() && !other.is_empty();
        if combined {
            assert_eq!(
                (analog, digital, other),
                (&OUT_ANALOG[..], &OUT_DIGITAL[..], &OUT_LED[..])
            );
            if s.refuse_combined_write {
                return Err(err(HilCall::Write, -504));
            }
            s.calls.push(Call::Write(Outputs {
                volts: volts.try_into().unwrap(),
                enable: enable.try_into().unwrap(),
                led: led.try_into().unwrap(),
            }));
        } else {
            s.calls.push(Call::WriteKind {
                analog: volts.to_vec(),
                digital: enable.to_vec(),
                other: led.to_vec(),
            });
        }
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
        let mut s = lock(&self.0);
        s.task = true;
        s.calls.push(Call::CreateReader { samples, mode });
        Ok(())
    }

    fn start_task(&mut self, hz: f64) -> Result<(), CallError> {
        self.push(Call::Start(hz));
        Ok(())
    }

    fn task_stopper(&mut self) -> Option<TaskStopper> {
        let b = self.clone();
        Some(Box::new(move || lock(&b.0).task_stopped = true))
    }

    fn task_read(&mut self, a: &mut [f64], e: &mut [i32], _: &mut [f64]) -> Result<(), CallError> {
        // A board sample takes a moment (no assertion depends on how long).
        thread::sleep(Duration::from_millis(1));
        let mut s = lock(&self.0);
        protected(&s, HilCall::TaskRead)?;
        s.reads += 1;
        s.calls.push(Call::Read);
        if s.panic_read == Some(s.reads) {
            drop(s);
            panic!("the scripted board panics in a read");
        }
        if s.hang_read == Some(s.reads) {
            drop(s);
            loop {
                thread::park();
            }
        }
        if s.block_read == Some(s.reads) {
            while !s.task_stopped {
                drop(s);
                thread::sleep(Duration::from_millis(1));
                s = lock(&self.0);
            }
            return Err(err(HilCall::TaskRead, -9008));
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

    fn expire_analog_at_zero(&mut self, channels: &[u32]) -> Result<(), CallError> {
        assert_eq!(channels, OUT_ANALOG);
        Ok(())
    }

    fn expire_digital_low(&mut self, channels: &[u32]) -> Result<(), CallError> {
        assert_eq!(channels, OUT_DIGITAL);
        Ok(())
    }

    fn expire_other(&mut self, channels: &[u32], values: &[f64]) -> Result<(), CallError> {
        assert_eq!(channels, OUT_LED);
        let mut s = lock(&self.0);
        if s.refuse_led {
            s.calls.push(Call::States(None));
            return Err(err(HilCall::WatchdogSetOtherExpirationState, -9007));
        }
        s.calls.push(Call::States(Some(values.to_vec())));
        Ok(())
    }

    fn start_watchdog(&mut self, timeout_s: f64) -> Result<(), CallError> {
        if let Some(code) = lock(&self.0).refuse_watchdog {
            return Err(err(HilCall::WatchdogStart, code));
        }
        self.push(Call::StartWatchdog(timeout_s));
        Ok(())
    }

    fn reload_watchdog(&mut self) -> Result<bool, CallError> {
        let mut s = lock(&self.0);
        s.reloads += 1;
        s.calls.push(Call::Reload);
        if s.expired_at.contains(&s.reloads) {
            s.expired = true;
        }
        Ok(!s.expired)
    }

    fn stop_watchdog(&mut self) -> Result<(), CallError> {
        self.push(Call::StopWatchdog);
        Ok(())
    }

    fn stop_task(&mut self) -> Result<(), CallError> {
        let mut s = lock(&self.0);
        if s.task {
            s.task_stopped = true;
            s.calls.push(Call::StopTask);
        }
        Ok(())
    }

    fn delete_task(&mut self) -> Result<(), CallError> {
        let mut s = lock(&self.0);
        if std::mem::take(&mut s.task) {
            s.calls.push(Call::DeleteTask);
        }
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
        if board.calls().last() == Some(&Call::DeleteTask) {
            return;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    panic!(
        "the thread did not delete the task: {:?}",
        board.calls().last()
    );
}

/// Waits (patiently) until the board has seen `n` task reads.
async fn reads(board: &FakeBoard, n: usize) {
    for _ in 0..2000 {
        if lock(&board.0).reads >= n {
            return;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    panic!("fewer than {n} reads");
}

async fn hello(port: &mut HilPort) -> crate::rig::proto::DeviceInfo {
    port.send(&Message::Hello(Hello::default())).unwrap();
    loop {
        if let Message::Info(i) = next(port).await.unwrap().msg {
            break i;
        }
    }
}

fn count(board: &FakeBoard, f: impl Fn(&Call) -> bool) -> usize {
    board.calls().iter().filter(|c| f(c)).count()
}

fn enable(port: &HilPort, seq: u32, on: bool) {
    port.send(&Message::Command(VoltageCommand::from_volts(
        seq, 0, 3.0, -2.0, on,
    )))
    .unwrap();
}

/// Samples until the last write has the amplifiers `on`.
async fn until_enabled(port: &mut HilPort, board: &FakeBoard, on: bool) {
    loop {
        next(port).await.unwrap();
        if board.writes().last().is_some_and(|o| o.enable == [on; 2]) {
            break;
        }
    }
}

#[tokio::test]
async fn brings_up_as_quarc_does_zeroes_once_drives_and_goes_out_as_quarc_does() {
    let board = FakeBoard::default();
    let mut port = start(&board, cfg()).await.unwrap();
    // Clear first, amplifiers off, directions and 4X quadrature, the encoders zeroed
    // (the beam still) before the task exists, the expiration states (red), the
    // task, its start, then the watchdog's start.
    assert_eq!(
        board.calls()[..10],
        [
            Call::Clear,
            Call::Write(Outputs::off(led::AMBER)),
            Call::Directions(vec![0, 1]),
            Call::Quadrature(vec![2, 3]),
            Call::ImmediateRead,
            Call::SetCounts(vec![2, 3]),
            Call::States(Some(led::RED.to_vec())),
            Call::CreateReader {
                samples: 4,
                mode: 1
            },
            Call::Start(500.0),
            Call::StartWatchdog(0.25),
        ]
    );
    let r = port.report();
    assert!(r.board.watchdog && r.board.led_expiry && r.board.zeroed_still);
    assert!(!r.board.cleared_at_open);
    assert_eq!(r.board.product, "property 1");

    let info = hello(&mut port).await;
    assert_eq!(
        (info.pitch_counts_per_rev, info.sample_rate_hz),
        (2880, 500)
    );
    let m = next(&mut port).await.unwrap();
    let Message::Sample(s) = m.msg else {
        panic!("{m:?}")
    };
    assert!(s.pitch_counts < 10, "counted from 0: {s:?}");
    assert_eq!(
        m.extras.board.map(|b| b.motor_current_a),
        Some([0.25, -0.5]),
        "the board's readings beside the sample"
    );
    enable(&port, 1, true);
    until_enabled(&mut port, &board, true).await;
    let on = *board.writes().last().unwrap();
    assert_eq!((on.volts, on.led), ([3.0, -2.0], led::GREEN));
    // A second Hello keeps the counts: zeroed once, ever.
    let before = lock(&board.0).counts[0];
    hello(&mut port).await;
    assert!(lock(&board.0).counts[0] > before);
    assert_eq!(count(&board, |c| matches!(c, Call::SetCounts(_))), 1);
    // Each sample: read, reload, then write.
    let calls = board.calls();
    let start = calls.iter().position(|c| *c == Call::Read).unwrap();
    for w in calls[start..].windows(3).filter(|w| w[0] == Call::Read) {
        assert!(
            matches!(w, [Call::Read, Call::Reload, Call::Write(_)]),
            "{w:?}"
        );
    }

    drop(port);
    let calls = board.calls();
    let n = calls.len();
    assert_eq!(
        calls[n - 4..],
        [
            Call::StopTask,
            Call::Write(Outputs::off(led::RED)),
            Call::StopWatchdog,
            Call::DeleteTask,
        ]
    );
}

#[tokio::test]
async fn a_card_found_protected_at_open_is_cleared_and_the_run_goes_on() {
    let board = FakeBoard::default();
    lock(&board.0).expired = true;
    let mut port = start(&board, cfg()).await.unwrap();
    assert!(port.report().board.cleared_at_open);
    hello(&mut port).await;
    while !matches!(next(&mut port).await.unwrap().msg, Message::Sample(_)) {}
}

#[tokio::test]
async fn the_encoders_are_zeroed_when_the_beam_is_still_or_after_a_wait() {
    let board = FakeBoard::default();
    lock(&board.0).moving_reads = 3;
    let port = start(&board, cfg()).await.unwrap();
    assert_eq!(lock(&board.0).immediate_reads, 4);
    assert!(port.report().board.zeroed_still);
    drop(port);
    // Never still: zeroed after the wait (the stepping clock's), and said.
    let board = FakeBoard::default();
    lock(&board.0).moving_reads = usize::MAX;
    let port = start(&board, cfg()).await.unwrap();
    assert!(!port.report().board.zeroed_still);
    assert_eq!(count(&board, |c| matches!(c, Call::SetCounts(_))), 1);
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
async fn a_refused_led_state_costs_only_the_led() {
    let board = FakeBoard::default();
    lock(&board.0).refuse_led = true;
    let mut port = start(&board, cfg()).await.unwrap();
    let r = port.report();
    assert!(r.board.watchdog && !r.board.led_expiry, "{r:?}");
    assert_eq!(count(&board, |c| matches!(c, Call::StartWatchdog(_))), 1);
    hello(&mut port).await;
    while !matches!(next(&mut port).await.unwrap().msg, Message::Sample(_)) {}
    assert!(board.calls().contains(&Call::Reload));
}

#[tokio::test]
async fn an_expired_watchdog_is_a_watchdog_fault_and_the_next_arm_arms_it_again() {
    let board = FakeBoard::default();
    lock(&board.0).expired_at = vec![30];
    let mut port = start(&board, cfg()).await.unwrap();
    hello(&mut port).await;
    enable(&port, 1, true);
    let fault = loop {
        match next(&mut port).await {
            Ok(r) => {
                if let Message::Fault(f) = r.msg {
                    break f;
                }
            }
            Err(e) => panic!("a link error, not a watchdog fault: {e}"),
        }
    };
    assert_eq!(fault.code, FaultCode::WATCHDOG);
    // Cleared (the card answers again), held off, not armed again yet.
    let calls = board.calls();
    let expired = calls.iter().rposition(|c| *c == Call::Reload).unwrap();
    assert_eq!(
        calls[expired + 1..expired + 3],
        [Call::StopWatchdog, Call::Clear]
    );
    assert!(!lock(&board.0).expired);
    for _ in 0..5 {
        next(&mut port).await.unwrap();
    }
    assert!(board.writes().last().unwrap().is_off());
    assert_eq!(count(&board, |c| matches!(c, Call::StartWatchdog(_))), 1);
    // The explicit arm: disabled, then enabled.
    enable(&port, 2, false);
    for _ in 0..3 {
        next(&mut port).await.unwrap();
    }
    enable(&port, 3, true);
    until_enabled(&mut port, &board, true).await;
    assert_eq!(count(&board, |c| matches!(c, Call::StartWatchdog(_))), 2);
    let calls = board.calls();
    let armed = calls
        .iter()
        .rposition(|c| matches!(c, Call::StartWatchdog(_)))
        .unwrap();
    let on = calls
        .iter()
        .position(|c| matches!(c, Call::Write(o) if o.enable == [true; 2]))
        .unwrap();
    let on_again = calls[armed..]
        .iter()
        .position(|c| matches!(c, Call::Write(o) if o.enable == [true; 2]))
        .unwrap();
    assert!(
        on < armed && on_again > 0,
        "armed before the amplifiers go on again"
    );
    // Published with the counters (every few samples).
    for _ in 0..200 {
        if port.report().counters.watchdog_expired == 1 {
            return;
        }
        next(&mut port).await.unwrap();
    }
    panic!("{:?}", port.report().counters);
}

#[tokio::test]
async fn dropping_the_port_stops_a_read_that_waits_on_the_board() {
    let board = FakeBoard::default();
    lock(&board.0).block_read = Some(5);
    let mut port = start(&board, cfg()).await.unwrap();
    hello(&mut port).await;
    reads(&board, 5).await;
    drop(port);
    // The thread went its whole way out: hil_task_stop unblocked it.
    let calls = board.calls();
    assert_eq!(calls.last(), Some(&Call::DeleteTask));
    assert!(calls.contains(&Call::Write(Outputs::off(led::RED))));
}

#[tokio::test]
async fn a_call_that_never_returns_does_not_hold_the_drop() {
    let board = FakeBoard::default();
    lock(&board.0).hang_read = Some(5);
    let mut port = start(&board, cfg()).await.unwrap();
    hello(&mut port).await;
    reads(&board, 5).await;
    // Returns (after STOP_BOUND), the thread left behind in its read.
    drop(port);
    assert_eq!(board.calls().last(), Some(&Call::Read));
}

#[tokio::test]
async fn a_refused_combined_last_write_is_made_one_kind_at_a_time() {
    let board = FakeBoard::default();
    let mut port = start(&board, cfg()).await.unwrap();
    hello(&mut port).await;
    lock(&board.0).refuse_combined_write = true;
    drop(port);
    let kinds: Vec<Call> = board
        .calls()
        .into_iter()
        .filter(|c| matches!(c, Call::WriteKind { .. }))
        .collect();
    assert_eq!(
        kinds,
        [
            Call::WriteKind {
                analog: vec![],
                digital: vec![false, false],
                other: vec![]
            },
            Call::WriteKind {
                analog: vec![0.0, 0.0],
                digital: vec![],
                other: vec![]
            },
            Call::WriteKind {
                analog: vec![],
                digital: vec![],
                other: led::RED.to_vec()
            },
        ]
    );
}

#[test]
fn rig_stop_clears_a_protected_card_and_switches_off() {
    use crate::rig::link::hil::stop::{Stopped, stop_outputs};
    let mut board = FakeBoard::default();
    lock(&board.0).expired = true;
    let c = cfg().settings.channels;
    assert_eq!(
        stop_outputs(&mut board, &c),
        Ok(Stopped {
            cleared: true,
            per_kind: false
        })
    );
    assert_eq!(
        board.calls(),
        [Call::Clear, Call::Write(Outputs::off(led::RED))]
    );
    // Nothing to clear; the combined write refused.
    let mut board = FakeBoard::default();
    lock(&board.0).refuse_combined_write = true;
    assert_eq!(
        stop_outputs(&mut board, &c),
        Ok(Stopped {
            cleared: false,
            per_kind: true
        })
    );
}
