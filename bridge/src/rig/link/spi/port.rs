//! The host-clocked port: a real-time thread that runs a [`PanelDriver`] on the bus and
//! speaks our rig messages to the daemon.
//!
//! On SPI the host owns the sample clock. The port's thread ticks at `rate_hz` on
//! absolute deadlines, one transaction per tick: the command computed from sample k
//! goes out in transaction k + 1, whose MISO bytes are sample k + 1. To the daemon it
//! looks like any device: [`Message::Hello`] starts the session (see
//! [`session`](super::session) for what follows), [`Message::Command`] is held (latest
//! wins) for the next transaction, and the session's events come back as messages.
//!
//! Every way out of the thread (the port dropped, a link error, a panic anywhere: see
//! [`thread_port`](crate::rig::link::thread_port)) ends with a transaction that switches
//! both amplifiers off.

use std::future::Future;
use std::sync::atomic::Ordering;
use std::sync::{Arc, OnceLock};
use std::thread::{self, JoinHandle};

use super::SpiBus;
use super::driver::PanelDriver;
use super::session::Event;
use crate::realtime::{self, RealtimeConfig, RealtimeReport};
use crate::rig::link::clock::Monotonic;
use crate::rig::link::counters::LinkStats;
use crate::rig::link::thread_port::{self, Mailbox, MarkStopped, PortEnd, Sender, StopFlags};
use crate::rig::link::{LinkError, Received, SampleExtras};
use crate::rig::proto::Message;

pub use super::config::{
    DEFAULT_MAX_MISSED_DEADLINES, DEFAULT_RATE_HZ, DEFAULT_REALTIME_PRIORITY, PortConfig,
};
pub use super::counters::{PortCounters, PortStats, SpiReport};
pub use super::session::{FAULT_DEADLINES, FAULT_MODULE_ID, FAULT_MODULE_STATUS};

#[derive(Debug, Default)]
struct Shared {
    mailbox: Mailbox,
    flags: Arc<StopFlags>,
    counters: PortStats,
    /// What the thread's real-time request got.
    realtime: OnceLock<RealtimeReport>,
}

/// The host's end of an SPI link: the daemon's side of the port thread.
#[derive(Debug)]
pub struct QuanserPort {
    end: PortEnd,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl QuanserPort {
    /// Starts the port's thread on `bus`. Its first transaction switches both
    /// amplifiers off (whatever a previous run left them at); samples start after a
    /// `Hello`.
    pub fn start(bus: Box<dyn SpiBus>, cfg: PortConfig) -> std::io::Result<QuanserPort> {
        let shared = Arc::new(Shared::default());
        thread_port::register(&shared.flags);
        let (end, tx) = PortEnd::new();
        let driver = PanelDriver::with_stats(
            bus,
            cfg,
            Monotonic,
            shared.counters.clone(),
            end.acct.stats.clone(),
        );
        let thread_shared = shared.clone();
        let thread = thread::Builder::new()
            .name("aero-spi".into())
            .spawn(move || run(driver, &thread_shared, &tx))?;
        let _ = shared.flags.thread.set(thread.thread().id());
        Ok(QuanserPort {
            end,
            shared,
            thread: Some(thread),
        })
    }

    /// Hands a message to the port: `Hello` starts a session, a `VoltageCommand` is
    /// held for the next transaction; anything else is not for a device and ignored.
    pub fn send(&self, msg: &Message) -> Result<(), LinkError> {
        self.end.send(&self.shared.flags, &self.shared.mailbox, msg)
    }

    /// The next message from the rig, with the motor currents beside a sample.
    /// Cancel-safe.
    pub async fn recv_message(&mut self) -> Result<Received, LinkError> {
        self.end.recv().await
    }

    /// The port's counters.
    pub fn counters(&self) -> PortCounters {
        self.shared.counters.snapshot()
    }

    /// The counters and the port thread's scheduling.
    pub fn report(&self) -> SpiReport {
        SpiReport {
            counters: self.counters(),
            realtime: self.shared.realtime.get().cloned(),
        }
    }
}

impl crate::rig::link::RigPort for QuanserPort {
    async fn send(&mut self, msg: Message) -> Result<(), LinkError> {
        QuanserPort::send(self, &msg)
    }

    fn recv(&mut self) -> impl Future<Output = Result<Received, LinkError>> + Send {
        self.recv_message()
    }

    fn stats(&self) -> &LinkStats {
        &self.end.acct.stats
    }

    fn report(&self) -> crate::rig::link::PortReport {
        crate::rig::link::PortReport::Spi(QuanserPort::report(self))
    }
}

impl Drop for QuanserPort {
    fn drop(&mut self) {
        self.shared.flags.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The port's thread. The driver is dropped (its last transaction, amplifiers off)
/// before the port is marked stopped.
fn run(driver: PanelDriver<Monotonic>, shared: &Shared, tx: &Sender) {
    let _stopped = MarkStopped(shared.flags.clone());
    let mut driver = driver;
    request_realtime(driver.session().config().realtime_priority, shared);
    if let Err(e) = driver.start() {
        fatal(e, tx);
        return;
    }
    let stop = &shared.flags.stop;
    while !stop.load(Ordering::Acquire) {
        driver.wait();
        if stop.load(Ordering::Acquire) {
            break;
        }
        if shared.mailbox.take_hello() {
            driver.session().hello();
        }
        let result = driver.exchange(|| shared.mailbox.held());
        while let Some(event) = driver.poll_event() {
            deliver(event, shared, tx);
        }
        if let Err(e) = result {
            fatal(e, tx);
            return;
        }
    }
}

/// `SCHED_FIFO` for this thread, and mlockall for the process: a page fault on the
/// bus thread is a missed deadline.
fn request_realtime(priority: u8, shared: &Shared) {
    if priority == 0 {
        return;
    }
    match realtime::apply(&RealtimeConfig {
        enabled: true,
        priority: i32::from(priority),
        ..RealtimeConfig::default()
    }) {
        Ok(report) => {
            if let Some(w) = &report.warning {
                tracing::warn!(
                    "SPI port thread: {w} (deadlines may be missed on a busy machine; \
                     link.realtime_priority = 0 silences this)"
                );
            }
            let _ = shared.realtime.set(report);
        }
        Err(e) => tracing::warn!("SPI port thread: {e}"),
    }
}

fn deliver(event: Event, shared: &Shared, tx: &Sender) {
    let (msg, extras) = match event {
        Event::Info(info) => (Message::Info(info), SampleExtras::default()),
        Event::Sample(s, currents) => (
            Message::Sample(s),
            SampleExtras {
                motor_current_a: Some(currents),
                board: None,
            },
        ),
        Event::Fault(f, log) => {
            if let Some(why) = log {
                tracing::error!("SPI rig fault: {why}; amplifiers off");
            }
            (Message::Fault(f), SampleExtras::default())
        }
        Event::HandshakeRefused(why) => {
            tracing::error!("SPI handshake refused: {why}");
            return;
        }
    };
    if tx.try_send(Ok(Received { msg, extras })).is_err() {
        shared
            .counters
            .bump(super::counters::Count::samples_dropped);
    }
}

/// A bus error: reported to the daemon; the thread ends.
fn fatal(e: super::BusError, tx: &Sender) {
    use super::BusError;
    let err = match e {
        BusError::Closed => LinkError::Closed,
        BusError::Io(io) => LinkError::Io(io),
        other => LinkError::Io(std::io::Error::other(other.to_string())),
    };
    let _ = tx.try_send(Err(err));
}

/// The thread around the driver, on real time: what the scripted session tests
/// (`bridge/tests/quanser_session.rs`) cannot show — messages in and out of the thread,
/// its real-time request, its last transaction on drop. Each wait has a patient limit
/// (10 s) that only turns a hang into a failure.
#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::link::spi::{BusResult, Frame};
    use crate::rig::link::thread_port::lock;
    use crate::rig::proto::{Fault, Hello, VoltageCommand};
    use crate::rig::quanser::{Miso, Mosi};
    use std::sync::Mutex;
    use std::time::{Duration, Instant};

    const PATIENCE: Duration = Duration::from_secs(10);

    /// A panel in memory: answers every transaction with `answer`, records the MOSI.
    struct FakeBus {
        log: Arc<Mutex<Vec<Mosi>>>,
        answer: Miso,
    }

    impl SpiBus for FakeBus {
        fn transfer(&mut self, mosi: &Frame, miso: &mut Frame, _: Duration) -> BusResult {
            lock(&self.log).push(Mosi::decode(mosi));
            *miso = self.answer.encode();
            Ok(())
        }
    }

    /// A panel at rest: its currents read 0 A (offset binary).
    fn panel() -> Miso {
        Miso {
            base_id: 772,
            core_id: 775,
            currents: [8190; 2],
            ..Miso::default()
        }
    }

    fn start(answer: Miso) -> (QuanserPort, Arc<Mutex<Vec<Mosi>>>) {
        let log = Arc::new(Mutex::new(Vec::new()));
        let bus = FakeBus {
            log: log.clone(),
            answer,
        };
        // Slow, with a limit no loaded machine reaches: deadlines are the scripted
        // tests' business.
        let cfg = PortConfig {
            rate_hz: 200.0,
            max_missed_deadlines: u32::MAX,
            ..PortConfig::default()
        };
        (QuanserPort::start(Box::new(bus), cfg).unwrap(), log)
    }

    async fn next(port: &mut QuanserPort) -> Received {
        tokio::time::timeout(PATIENCE, port.recv_message())
            .await
            .expect("a message within the patient limit")
            .unwrap()
    }

    /// Waits (at most [`PATIENCE`]) until `done`.
    fn until(what: &str, mut done: impl FnMut() -> bool) {
        let start = Instant::now();
        while !done() {
            assert!(
                start.elapsed() < PATIENCE,
                "{what}: not within {PATIENCE:?}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[tokio::test]
    async fn the_thread_carries_hello_samples_and_commands_and_ends_off() {
        let (mut port, log) = start(Miso {
            currents: [8190 + 2, 8190 - 2000],
            ..panel()
        });
        port.send(&Message::Hello(Hello::default())).unwrap();
        let first = next(&mut port).await;
        let Message::Info(info) = first.msg else {
            panic!("no DeviceInfo: {first:?}")
        };
        assert_eq!(info.sample_rate_hz, 200);
        assert_eq!(first.extras, SampleExtras::default());
        let r = next(&mut port).await;
        assert!(matches!(r.msg, Message::Sample(_)), "{r:?}");
        let amps = r.extras.motor_current_a.expect("currents beside a sample");
        assert!(
            (amps[0] - 2.015e-4).abs() < 1e-6 && (amps[1] + 0.2015).abs() < 1e-4,
            "{amps:?}"
        );
        port.send(&Message::Command(VoltageCommand::from_volts(
            1, 0, 2.4, 1.2, true,
        )))
        .unwrap();
        until("the command on the bus", || {
            lock(&log).last().is_some_and(|m| !m.amplifiers_off())
        });
        // The default priority asks for real time; the outcome (granted or not) is kept.
        let report = port.report();
        assert!(
            report.realtime.as_ref().is_some_and(|rt| rt.requested),
            "{report}"
        );
        drop(port);
        let log = lock(&log);
        assert!(
            log.first().unwrap().amplifiers_off(),
            "first transaction off"
        );
        assert!(log.last().unwrap().amplifiers_off(), "last transaction off");
        assert_eq!(log.iter().filter(|m| **m == Mosi::reset()).count(), 1);
    }

    #[tokio::test]
    async fn a_wrong_panel_gets_no_device_info_and_nothing_after_the_fault() {
        let (mut port, log) = start(Miso {
            core_id: 1234,
            ..panel()
        });
        port.send(&Message::Hello(Hello::default())).unwrap();
        assert_eq!(
            next(&mut port).await.msg,
            Message::Fault(Fault {
                code: FAULT_MODULE_ID,
                detail: (1 << 16) | 1234
            })
        );
        port.send(&Message::Command(VoltageCommand::from_volts(
            1, 0, 5.0, 5.0, true,
        )))
        .unwrap();
        // Proof that the thread ran on, not that it was starved: twenty more
        // transactions clocked, and none of them gave a message.
        let after = port.counters().transactions;
        until("twenty more transactions", || {
            port.counters().transactions >= after + 20
        });
        assert!(port.end.try_recv().is_none(), "nothing after the fault");
        assert!(port.counters().wrong_ids >= 20);
        drop(port);
        assert!(lock(&log).iter().all(Mosi::amplifiers_off));
    }
}
