//! The host-clocked port: a thread that owns the SPI bus and speaks our rig messages.
//!
//! On SPI the host owns the sample clock. The port's thread ticks at `rate_hz` on
//! absolute deadlines (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), one
//! transaction per tick: the command computed from sample k goes out in transaction
//! k + 1, whose MISO bytes are sample k + 1. To the daemon it looks like any device:
//!
//! - [`Message::Hello`] → the reset transaction (first time only: it zeroes the
//!   encoders), both module IDs checked, then a [`DeviceInfo`] built from
//!   [`QuanserConfig`] and the host's rate. A wrong or floating ID never gives one.
//! - one [`SensorSample`] per tick: `seq` = tick, `timestamp_us` = tick · period, the
//!   counts unwrapped from 24 bits with the configured signs.
//! - [`Message::Command`] → held (latest wins) and sent in the next transaction.
//! - [`Message::Fault`] on a wrong or floating module ID, a non-zero module status, an
//!   encoder step no rig can make in one period, `max_missed_deadlines` missed deadlines
//!   in a row (a transaction that ends late or gets no answer), or a motor current
//!   above `max_current_raw`. A fault switches both
//!   amplifiers off until the daemon sends a command with `enable` clear.
//!
//! LEDs: blue disarmed, green amplifiers enabled, red after a fault (until enabled again).
//! Every way out of the thread (the port dropped, a link error, a panic anywhere: see
//! the panic hook) ends with a transaction that switches both amplifiers off.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Once, Weak};
use std::thread::{self, JoinHandle, ThreadId};
use std::time::Duration;

use nix::errno::Errno;
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use tokio::sync::mpsc;

use super::{BusError, Frame, SpiBus};
use crate::realtime::{self, RealtimeConfig, RealtimeReport};
use crate::rig::link::counters::{Counter, LinkStats};
use crate::rig::link::port::Accounting;
use crate::rig::link::{LinkError, Received, SampleExtras};
use crate::rig::proto::{
    DeviceInfo, Fault, FaultCode, Message, PROTOCOL_VERSION, SensorSample, Status,
};
use crate::rig::quanser::{Leds, Miso, MisoError, Mosi, Node, QuanserConfig, i24};

/// A module ID that is not the configured one; `detail` = node (0 Base, 1 Core) << 16 |
/// the ID read.
pub const FAULT_MODULE_ID: FaultCode = FaultCode(0x8001);
/// The Core Node's module status is not 0; `detail` = the status byte.
pub const FAULT_MODULE_STATUS: FaultCode = FaultCode(0x8002);
/// Too many missed deadlines in a row; `detail` = how many.
pub const FAULT_DEADLINES: FaultCode = FaultCode(0x8003);

/// Defaults of `link.rate_hz` and `link.max_missed_deadlines`.
pub const DEFAULT_RATE_HZ: f64 = 1000.0;
/// See [`DEFAULT_RATE_HZ`].
pub const DEFAULT_MAX_MISSED_DEADLINES: u32 = 5;
/// Default of `link.realtime_priority`: above ordinary work, below the kernel's own
/// real-time threads (which run at 50 and up on PREEMPT_RT kernels).
pub const DEFAULT_REALTIME_PRIORITY: u8 = 40;
/// A transaction not answered within this many periods is lost (simulated panel only).
const ANSWER_TIMEOUT_PERIODS: u32 = 4;
/// Messages to the daemon in flight before samples are dropped (and counted).
const QUEUE: usize = 256;

/// What the port needs besides the bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PortConfig {
    /// The rig facts.
    pub quanser: QuanserConfig,
    /// Transactions per second.
    pub rate_hz: f64,
    /// Missed deadlines in a row that make a fault.
    pub max_missed_deadlines: u32,
    /// `SCHED_FIFO` priority of the port's thread (1–99); 0 keeps normal scheduling.
    pub realtime_priority: u8,
}

impl Default for PortConfig {
    fn default() -> Self {
        PortConfig {
            quanser: QuanserConfig::default(),
            rate_hz: DEFAULT_RATE_HZ,
            max_missed_deadlines: DEFAULT_MAX_MISSED_DEADLINES,
            realtime_priority: DEFAULT_REALTIME_PRIORITY,
        }
    }
}

macro_rules! port_counters {
    (
        counts { $($(#[doc = $doc:literal])* $name:ident),* $(,)? }
        maxima { $($(#[doc = $mdoc:literal])* $max:ident),* $(,)? }
    ) => {
        /// What the port has done, a snapshot: counts, which only grow, and the largest
        /// values seen.
        #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
        #[cfg_attr(feature = "serde", derive(serde::Serialize))]
        pub struct PortCounters {
            $($(#[doc = $doc])* pub $name: u64,)*
            $($(#[doc = $mdoc])* pub $max: u64,)*
        }

        #[derive(Debug, Default)]
        struct Atomics { $($name: AtomicU64,)* $($max: AtomicU64,)* }

        impl Atomics {
            fn snapshot(&self) -> PortCounters {
                PortCounters {
                    $($name: self.$name.load(Ordering::Relaxed),)*
                    $($max: self.$max.load(Ordering::Relaxed),)*
                }
            }
        }

        impl std::ops::Add for PortCounters {
            type Output = PortCounters;
            /// Over two ports (before and after a reconnection): counts add up, maxima
            /// are the larger.
            fn add(self, o: PortCounters) -> PortCounters {
                PortCounters {
                    $($name: self.$name + o.$name,)*
                    $($max: self.$max.max(o.$max),)*
                }
            }
        }
    };
}

port_counters! {
    counts {
    /// Transactions clocked.
    transactions,
    /// Transactions answered with both module IDs right.
    good,
    /// Transactions without an answer in time (simulated panel).
    no_answer,
    /// Transactions with a wrong module ID.
    wrong_ids,
    /// Transactions with a floating bus (ID 0x0000 or 0xFFFF).
    floating,
    /// Deadlines missed (a transaction ended after the next tick was due).
    missed_deadlines,
    /// Transactions with a non-zero module status.
    status_errors,
    /// Encoder steps too large for one period.
    encoder_jumps,
    /// Transactions with a motor current above `max_current_raw`.
    overcurrent,
    /// Faults raised (each reported once as a `Fault`).
    faults,
    /// Samples dropped because the daemon did not take them.
    samples_dropped,
    }
    maxima {
    /// The largest pitch motor current (raw) seen.
    max_pitch_current_raw,
    /// The largest yaw motor current (raw) seen.
    max_yaw_current_raw,
    }
}

/// What an SPI port reports about itself: its counters, and the real-time scheduling
/// its thread got (`None` until the thread has tried, or with
/// `link.realtime_priority = 0`).
#[derive(Debug, Clone, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct SpiReport {
    /// The counters.
    pub counters: PortCounters,
    /// The port thread's scheduling and memory locking.
    pub realtime: Option<RealtimeReport>,
}

impl std::ops::Add for SpiReport {
    type Output = SpiReport;
    /// Over two ports: counters combined, the later port's scheduling.
    fn add(self, later: SpiReport) -> SpiReport {
        SpiReport {
            counters: self.counters + later.counters,
            realtime: later.realtime.or(self.realtime),
        }
    }
}

impl std::fmt::Display for SpiReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.counters;
        write!(
            f,
            "{} transactions ({} good, {} unanswered), {} missed deadlines, {} wrong IDs, \
             {} floating, {} status errors, {} encoder jumps, {} overcurrent, {} faults, \
             {} samples dropped; max current (raw) pitch {} yaw {}",
            c.transactions,
            c.good,
            c.no_answer,
            c.missed_deadlines,
            c.wrong_ids,
            c.floating,
            c.status_errors,
            c.encoder_jumps,
            c.overcurrent,
            c.faults,
            c.samples_dropped,
            c.max_pitch_current_raw,
            c.max_yaw_current_raw
        )?;
        match &self.realtime {
            Some(rt) => write!(f, "; port thread {rt}"),
            None => Ok(()),
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Held {
    /// Commands received so far (a generation number).
    count: u64,
    pitch_mv: i16,
    yaw_mv: i16,
    enable: bool,
}

#[derive(Debug, Default)]
struct Shared {
    held: Mutex<Held>,
    hello: AtomicBool,
    stop: AtomicBool,
    stopped: AtomicBool,
    thread: std::sync::OnceLock<ThreadId>,
    counters: Atomics,
    /// What the thread's real-time request got.
    realtime: std::sync::OnceLock<RealtimeReport>,
}

/// The host's end of an SPI link: the daemon's side of the port thread.
#[derive(Debug)]
pub struct QuanserPort {
    acct: Accounting,
    shared: Arc<Shared>,
    rx: mpsc::Receiver<Result<Received, LinkError>>,
    thread: Option<JoinHandle<()>>,
}

impl QuanserPort {
    /// Starts the port's thread on `bus`. Its first transaction switches both
    /// amplifiers off (whatever a previous run left them at); samples start after a
    /// `Hello`.
    pub fn start(bus: Box<dyn SpiBus>, cfg: PortConfig) -> std::io::Result<QuanserPort> {
        install_panic_hook();
        let shared = Arc::new(Shared::default());
        let (tx, rx) = mpsc::channel(QUEUE);
        let acct = Accounting::default();
        let driver = Driver::new(bus, cfg, shared.clone(), tx, acct.stats.clone());
        let thread = thread::Builder::new()
            .name("aero-spi".into())
            .spawn(move || driver.run())?;
        let _ = shared.thread.set(thread.thread().id());
        live_ports().push(Arc::downgrade(&shared));
        Ok(QuanserPort {
            acct,
            shared,
            rx,
            thread: Some(thread),
        })
    }

    /// Hands a message to the port: `Hello` starts a session, a `VoltageCommand` is
    /// held for the next transaction; anything else is not for a device and ignored.
    pub fn send(&self, msg: &Message) -> Result<(), LinkError> {
        self.acct.stats.bump(Counter::messages_out);
        if self.shared.stopped.load(Ordering::Acquire) {
            return Err(LinkError::Closed);
        }
        match msg {
            Message::Hello(_) => self.shared.hello.store(true, Ordering::Release),
            Message::Command(c) => {
                let mut held = lock(&self.shared.held);
                *held = Held {
                    count: held.count + 1,
                    pitch_mv: c.pitch_mv,
                    yaw_mv: c.yaw_mv,
                    enable: c.enable,
                };
            }
            _ => {}
        }
        Ok(())
    }

    /// The next message from the rig, with the motor currents beside a sample.
    /// Cancel-safe.
    pub async fn recv_message(&mut self) -> Result<Received, LinkError> {
        let r = self.rx.recv().await.unwrap_or(Err(LinkError::Closed))?;
        // Counted here, as every port counts: a tick skipped (a missed deadline, an
        // unanswered transaction) is a gap in the samples' numbers.
        self.acct.delivered(&r.msg);
        Ok(r)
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
    fn send(&mut self, msg: Message) -> crate::rig::link::PortFuture<'_, ()> {
        let r = QuanserPort::send(self, &msg);
        Box::pin(async move { r })
    }

    fn recv(&mut self) -> crate::rig::link::PortFuture<'_, Received> {
        Box::pin(self.recv_message())
    }

    fn stats(&self) -> &LinkStats {
        &self.acct.stats
    }

    fn spi_report(&self) -> Option<SpiReport> {
        Some(self.report())
    }

    fn transport(&self) -> crate::rig::link::TransportKind {
        crate::rig::link::TransportKind::Spi
    }

    fn local_addr(&self) -> Option<std::net::SocketAddr> {
        None
    }

    fn peer_addr(&self) -> Option<std::net::SocketAddr> {
        None
    }

    /// The SPI port has no frames to damage: its faults come from the simulated panel.
    fn set_faults(&mut self, _plan: Option<Box<dyn crate::rig::link::FaultPlan>>) {}

    fn set_next_send(&mut self, _fate: crate::rig::link::Fate) {}
}

impl Drop for QuanserPort {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic elsewhere must not stop the motors from being switched off.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn live_ports() -> std::sync::MutexGuard<'static, Vec<Weak<Shared>>> {
    static PORTS: Mutex<Vec<Weak<Shared>>> = Mutex::new(Vec::new());
    let mut ports = lock(&PORTS);
    ports.retain(|p| p.strong_count() > 0);
    ports
}

/// On a panic anywhere, every live port switches its amplifiers off before the panic
/// goes on (its thread does, within a period; a panic in the port's own thread does it
/// while unwinding).
fn install_panic_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let me = thread::current().id();
            let ports: Vec<Arc<Shared>> = live_ports().iter().filter_map(Weak::upgrade).collect();
            for p in &ports {
                p.stop.store(true, Ordering::Release);
            }
            for p in ports.iter().filter(|p| p.thread.get() != Some(&me)) {
                for _ in 0..200 {
                    if p.stopped.load(Ordering::Acquire) {
                        break;
                    }
                    thread::sleep(Duration::from_millis(1));
                }
            }
            previous(info);
        }));
    });
}

/// When a transaction began and when its answer was in, host clock (ns).
#[derive(Clone, Copy)]
struct Span {
    started: i64,
    ended: i64,
}

fn now_ns() -> i64 {
    let t = clock_gettime(ClockId::CLOCK_MONOTONIC).unwrap_or(TimeSpec::new(0, 0));
    t.tv_sec() * 1_000_000_000 + t.tv_nsec()
}

fn sleep_until_ns(at: i64) {
    let t = TimeSpec::new(at.div_euclid(1_000_000_000), at.rem_euclid(1_000_000_000));
    loop {
        match clock_nanosleep(
            ClockId::CLOCK_MONOTONIC,
            ClockNanosleepFlags::TIMER_ABSTIME,
            &t,
        ) {
            Err(Errno::EINTR) => continue,
            _ => return,
        }
    }
}

/// Kinds of fault, each reported once per episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    ModuleId = 0,
    Status = 1,
    Encoder = 2,
    Deadlines = 3,
    Current = 4,
}

/// The port's thread: owns the bus; its `Drop` is the last transaction, amplifiers off.
struct Driver {
    bus: Box<dyn SpiBus>,
    cfg: PortConfig,
    shared: Arc<Shared>,
    tx: mpsc::Sender<Result<Received, LinkError>>,
    stats: LinkStats,
    period_ns: i64,
    /// Reset done: the encoders count from where the rig rested.
    reset_done: bool,
    streaming: bool,
    tick: u64,
    /// Last raw 24-bit counts `[pitch, yaw]` and the unwrapped counts.
    raw: [i32; 2],
    unwrapped: [i64; 2],
    /// When the transaction that read `raw` began (host clock, ns).
    raw_at_ns: Option<i64>,
    active: [bool; 5],
    /// Amplifiers held off since a fault, until a disabled command newer than this
    /// generation arrives.
    latched_at: Option<u64>,
    red: bool,
    missed_in_row: u32,
}

impl Driver {
    fn new(
        bus: Box<dyn SpiBus>,
        cfg: PortConfig,
        shared: Arc<Shared>,
        tx: mpsc::Sender<Result<Received, LinkError>>,
        stats: LinkStats,
    ) -> Driver {
        let period_ns = (1e9 / cfg.rate_hz).round() as i64;
        Driver {
            bus,
            cfg,
            shared,
            tx,
            stats,
            period_ns,
            reset_done: false,
            streaming: false,
            tick: 0,
            raw: [0; 2],
            unwrapped: [0; 2],
            raw_at_ns: None,
            active: [false; 5],
            latched_at: None,
            red: false,
            missed_in_row: 0,
        }
    }

    fn counters(&self) -> &Atomics {
        &self.shared.counters
    }

    fn exchange(&mut self, mosi: &Mosi) -> Result<Frame, BusError> {
        let out = mosi.encode();
        let mut miso = [0u8; super::TRANSACTION_LEN];
        self.counters().transactions.fetch_add(1, Ordering::Relaxed);
        self.stats.bump(Counter::frames_out);
        self.stats.add(Counter::bytes_out, out.len() as u64);
        let timeout =
            Duration::from_nanos(self.period_ns as u64 * u64::from(ANSWER_TIMEOUT_PERIODS));
        self.bus.transfer(&out, &mut miso, timeout)?;
        self.stats.bump(Counter::frames_in);
        self.stats.add(Counter::bytes_in, miso.len() as u64);
        Ok(miso)
    }

    fn emit(&self, msg: Message) {
        self.emit_with(msg, SampleExtras::default());
    }

    fn emit_with(&self, msg: Message, extras: SampleExtras) {
        if self.tx.try_send(Ok(Received { msg, extras })).is_err() {
            self.counters()
                .samples_dropped
                .fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Raises a fault of `kind` unless one is already active: logs `why`, tells the
    /// daemon, holds the amplifiers off.
    fn raise(&mut self, kind: Kind, code: FaultCode, detail: u32, why: &str) {
        let generation = lock(&self.shared.held).count;
        self.latched_at = Some(generation);
        self.red = true;
        if std::mem::replace(&mut self.active[kind as usize], true) {
            return;
        }
        self.counters().faults.fetch_add(1, Ordering::Relaxed);
        tracing::error!("SPI rig fault: {why}; amplifiers off");
        self.emit(Message::Fault(Fault { code, detail }));
    }

    fn clear(&mut self, kind: Kind) {
        self.active[kind as usize] = false;
    }

    /// This tick's MOSI: the held command (unless a fault holds the amplifiers off).
    fn next_mosi(&mut self) -> (Mosi, bool) {
        let held = *lock(&self.shared.held);
        if let Some(at) = self.latched_at
            && held.count > at
            && !held.enable
        {
            self.latched_at = None;
        }
        let q = &self.cfg.quanser;
        let enabled = self.streaming && held.enable && self.latched_at.is_none();
        if enabled {
            self.red = false;
        }
        let leds = match (enabled, self.red) {
            (true, _) => Leds::GREEN,
            (false, true) => Leds::RED,
            (false, false) => Leds::BLUE,
        };
        if !enabled {
            return (Mosi::off(leds), false);
        }
        let volts = [held.pitch_mv, held.yaw_mv].map(|mv| f64::from(mv) / 1000.0);
        (Mosi::normal(leds, q.motor_words(volts)), true)
    }

    fn run(mut self) {
        let prio = self.cfg.realtime_priority;
        if prio > 0 {
            // SCHED_FIFO for this thread, and mlockall for the process: a page fault on
            // the bus thread is a missed deadline.
            match realtime::apply(&RealtimeConfig {
                enabled: true,
                priority: i32::from(prio),
                ..RealtimeConfig::default()
            }) {
                Ok(report) => {
                    if let Some(w) = &report.warning {
                        tracing::warn!(
                            "SPI port thread: {w} (deadlines may be missed on a busy machine; \
                             link.realtime_priority = 0 silences this)"
                        );
                    }
                    let _ = self.shared.realtime.set(report);
                }
                Err(e) => tracing::warn!("SPI port thread: {e}"),
            }
        }
        // Whatever a previous run left the amplifiers at, they go off now.
        match self.exchange(&Mosi::off(Leds::BLUE)) {
            Ok(_) => {}
            // A slow first answer is not the end of the link; the ticks will tell.
            Err(BusError::Timeout(_)) => {
                self.counters().no_answer.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                if self.fatal(e) {
                    return;
                }
            }
        }
        let mut next = now_ns();
        while !self.shared.stop.load(Ordering::Acquire) {
            sleep_until_ns(next);
            if self.shared.stop.load(Ordering::Acquire) {
                break;
            }
            let hello = self.shared.hello.swap(false, Ordering::AcqRel);
            let reset = hello && !self.reset_done;
            let (mosi, enabled) = if reset {
                (Mosi::reset(), false)
            } else {
                self.next_mosi()
            };
            let mut answered = true;
            let started = now_ns();
            let result = self.exchange(&mosi);
            let at = Span {
                started,
                ended: now_ns(),
            };
            match result {
                Ok(miso) => self.on_answer(&miso, at, hello, reset, enabled),
                Err(BusError::Timeout(_)) => {
                    answered = false;
                    self.counters().no_answer.fetch_add(1, Ordering::Relaxed);
                    if hello {
                        // Ask again next tick.
                        self.shared.hello.store(true, Ordering::Release);
                    }
                }
                Err(e) => {
                    if self.fatal(e) {
                        return;
                    }
                }
            }
            next += self.period_ns;
            self.tick += 1;
            // Judged where the transaction ended; one without an answer did not make
            // its deadline either.
            let end = at.ended;
            if end > next || !answered {
                let late = if end > next {
                    (end - next) / self.period_ns + 1
                } else {
                    0
                };
                next += late * self.period_ns;
                self.tick += late as u64;
                let missed = late.max(1) as u32;
                self.counters()
                    .missed_deadlines
                    .fetch_add(u64::from(missed), Ordering::Relaxed);
                self.missed_in_row = self.missed_in_row.saturating_add(missed);
                if self.streaming && self.missed_in_row >= self.cfg.max_missed_deadlines {
                    let n = self.missed_in_row;
                    let why = format!(
                        "{n} deadlines missed in a row at {} Hz, late or unanswered \
                         (link.max_missed_deadlines = {})",
                        self.cfg.rate_hz, self.cfg.max_missed_deadlines
                    );
                    self.raise(Kind::Deadlines, FAULT_DEADLINES, n, &why);
                }
            } else {
                self.missed_in_row = 0;
                self.clear(Kind::Deadlines);
            }
        }
    }

    /// A bus error: reported to the daemon. Returns whether the thread must end.
    fn fatal(&mut self, e: BusError) -> bool {
        let err = match e {
            BusError::Closed => LinkError::Closed,
            BusError::Io(io) => LinkError::Io(io),
            other => LinkError::Io(std::io::Error::other(other.to_string())),
        };
        let _ = self.tx.try_send(Err(err));
        true
    }

    fn on_answer(&mut self, bytes: &Frame, at: Span, hello: bool, reset: bool, enabled: bool) {
        let q = self.cfg.quanser;
        let miso = Miso::decode(bytes);
        if let Err(e) = miso.check_ids(q.base_id, q.core_id) {
            self.stats.bump(Counter::malformed);
            let counter = match e {
                MisoError::Floating { .. } => &self.counters().floating,
                _ => &self.counters().wrong_ids,
            };
            counter.fetch_add(1, Ordering::Relaxed);
            let (node, read) = match e {
                MisoError::Floating { node, read, .. } | MisoError::WrongId { node, read, .. } => {
                    (node, read)
                }
                MisoError::Length { .. } => (Node::Base, 0),
            };
            let why = format!(
                "expected module IDs {} (Base Node) and {} (Core Node), read {} and {}: {e}",
                q.base_id, q.core_id, miso.base_id, miso.core_id
            );
            let detail = (u32::from(node == Node::Core) << 16) | u32::from(read);
            self.raise(Kind::ModuleId, FAULT_MODULE_ID, detail, &why);
            if hello {
                // No DeviceInfo for the wrong device; the daemon asks again.
                tracing::error!("SPI handshake refused: {why}");
            }
            return;
        }
        self.counters().good.fetch_add(1, Ordering::Relaxed);
        self.clear(Kind::ModuleId);
        if hello {
            if reset {
                self.reset_done = true;
                // The reset's own answer still shows the old counts; from the next
                // transaction on, the encoders count from 0 where the rig rests.
                self.raw = [0; 2];
                self.unwrapped = [0; 2];
                self.raw_at_ns = Some(at.started);
            }
            self.streaming = true;
            self.tick = 0;
            self.emit(Message::Info(DeviceInfo {
                version: PROTOCOL_VERSION,
                pitch_counts_per_rev: q.pitch_cpr,
                yaw_counts_per_rev: q.yaw_cpr,
                sample_rate_hz: self.cfg.rate_hz.round().clamp(1.0, f64::from(u16::MAX)) as u16,
                device_id: (u32::from(q.base_id) << 16) | u32::from(q.core_id),
                has_gyro: false,
            }));
            if reset {
                return;
            }
        }
        if !self.streaming {
            return;
        }
        // Counts: unwrapped across 24-bit wrap-around, steps checked against what the
        // rig can turn in the time since the last counts were read. That time is the
        // host's, late ticks and a stopped host included: the encoders keep counting
        // while nobody asks. From the start of that transaction to the end of this one
        // bounds the interval between the two latches, wherever in each they fell.
        let since_ns = at.ended - self.raw_at_ns.unwrap_or(at.started);
        let max_step = q.max_step_counts(since_ns.max(self.period_ns) as f64 * 1e-9);
        self.raw_at_ns = Some(at.started);
        let mut jump = None;
        for (axis, now) in [miso.pitch, miso.yaw].into_iter().enumerate() {
            let step = i24::delta(self.raw[axis], now);
            self.raw[axis] = now;
            self.unwrapped[axis] += i64::from(step);
            if step.abs() > max_step[axis] {
                jump = Some((axis, step, max_step[axis]));
            }
        }
        match jump {
            Some((axis, step, max)) => {
                self.counters()
                    .encoder_jumps
                    .fetch_add(1, Ordering::Relaxed);
                let name = ["pitch", "yaw"][axis];
                let why = format!(
                    "{name} encoder stepped {step} counts in {:.1} ms (at most {max} possible)",
                    since_ns as f64 * 1e-6
                );
                self.raise(Kind::Encoder, FaultCode::ENCODER, axis as u32, &why);
            }
            None => self.clear(Kind::Encoder),
        }
        if miso.status != 0 {
            self.counters()
                .status_errors
                .fetch_add(1, Ordering::Relaxed);
            let why = format!(
                "Core Node module status 0x{:02x} (e.g. an amplifier stall)",
                miso.status
            );
            self.raise(
                Kind::Status,
                FAULT_MODULE_STATUS,
                u32::from(miso.status),
                &why,
            );
        } else {
            self.clear(Kind::Status);
        }
        let [pm, ym] = q.motor_of_axis();
        let currents = [miso.currents[pm], miso.currents[ym]];
        self.counters()
            .max_pitch_current_raw
            .fetch_max(u64::from(currents[0]), Ordering::Relaxed);
        self.counters()
            .max_yaw_current_raw
            .fetch_max(u64::from(currents[1]), Ordering::Relaxed);
        let current = currents[0].max(currents[1]);
        match q.max_current_raw {
            Some(max) if current > max => {
                self.counters().overcurrent.fetch_add(1, Ordering::Relaxed);
                let why = format!(
                    "motor current {current} (raw) above link.quanser.max_current_raw = {max}"
                );
                self.raise(
                    Kind::Current,
                    FaultCode::OVERCURRENT,
                    u32::from(current),
                    &why,
                );
            }
            _ => self.clear(Kind::Current),
        }
        let signed = |axis: usize, sign: i8| {
            (self.unwrapped[axis] * i64::from(sign)).clamp(i64::from(i32::MIN), i64::from(i32::MAX))
                as i32
        };
        let period_us = self.period_ns as u64 / 1000;
        let extras = SampleExtras {
            motor_current_raw: Some(currents),
        };
        self.emit_with(
            Message::Sample(SensorSample {
                seq: self.tick as u32,
                timestamp_us: (self.tick.wrapping_mul(period_us)) as u32,
                pitch_counts: signed(0, q.pitch_sign),
                yaw_counts: signed(1, q.yaw_sign),
                gyro: None,
                status: Status::empty()
                    .with(Status::MOTORS_ENABLED, enabled)
                    .with(Status::FAULT, self.latched_at.is_some()),
            }),
            extras,
        );
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        // The last transaction, whatever ended the thread (including a panic in it).
        let out = Mosi::off(Leds::BLUE).encode();
        let mut miso = [0u8; super::TRANSACTION_LEN];
        self.counters().transactions.fetch_add(1, Ordering::Relaxed);
        self.stats.bump(Counter::frames_out);
        let timeout =
            Duration::from_nanos(self.period_ns as u64 * u64::from(ANSWER_TIMEOUT_PERIODS));
        let _ = self.bus.final_transfer(&out, &mut miso, timeout);
        self.shared.stopped.store(true, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::proto::{Hello, VoltageCommand};
    use crate::rig::quanser::motor_volts;
    use std::time::Instant;

    /// Every MOSI the fake panel saw.
    type Log = Arc<Mutex<Vec<Mosi>>>;

    /// A panel in memory: answers every transaction from `answer`, records the MOSI.
    struct FakeBus {
        log: Arc<Mutex<Vec<Mosi>>>,
        answer: Arc<Mutex<Miso>>,
    }

    impl SpiBus for FakeBus {
        fn transfer(
            &mut self,
            mosi: &Frame,
            miso: &mut Frame,
            _: Duration,
        ) -> super::super::BusResult {
            lock(&self.log).push(Mosi::decode(mosi));
            *miso = lock(&self.answer).encode();
            Ok(())
        }
    }

    fn panel() -> Miso {
        Miso {
            base_id: 772,
            core_id: 775,
            ..Miso::default()
        }
    }

    fn start(answer: Miso, cfg: PortConfig) -> (QuanserPort, Log, Arc<Mutex<Miso>>) {
        let log = Arc::new(Mutex::new(Vec::new()));
        let answer = Arc::new(Mutex::new(answer));
        let bus = FakeBus {
            log: log.clone(),
            answer: answer.clone(),
        };
        let port = QuanserPort::start(Box::new(bus), cfg).unwrap();
        (port, log, answer)
    }

    fn cfg() -> PortConfig {
        // Slow, with a generous limit: a loaded test machine must not miss deadlines.
        PortConfig {
            rate_hz: 200.0,
            max_missed_deadlines: 1000,
            ..PortConfig::default()
        }
    }

    async fn next(port: &mut QuanserPort) -> Message {
        tokio::time::timeout(Duration::from_secs(5), port.recv_message())
            .await
            .unwrap()
            .unwrap()
            .msg
    }

    async fn sample(port: &mut QuanserPort) -> SensorSample {
        loop {
            if let Message::Sample(s) = next(port).await {
                return s;
            }
        }
    }

    #[tokio::test]
    async fn handshake_samples_commands_and_shutdown() {
        let (mut port, log, answer) = start(
            panel(),
            PortConfig {
                quanser: QuanserConfig {
                    pitch_motor: 1,
                    yaw_sign: -1,
                    ..QuanserConfig::default()
                },
                ..cfg()
            },
        );
        port.send(&Message::Hello(Hello::default())).unwrap();
        let Message::Info(info) = next(&mut port).await else {
            panic!("no DeviceInfo")
        };
        assert_eq!(
            (
                info.pitch_counts_per_rev,
                info.yaw_counts_per_rev,
                info.sample_rate_hz
            ),
            (2048, 4096, 200)
        );
        // Counts wrap through 2^23 on yaw; the sample keeps counting (and flips its sign).
        *lock(&answer) = Miso {
            pitch: 5,
            yaw: i24::MAX,
            ..panel()
        };
        let mut last_seq = None;
        loop {
            let s = sample(&mut port).await;
            assert!(last_seq.is_none_or(|q| s.seq > q), "seq goes up");
            last_seq = Some(s.seq);
            if s.yaw_counts == -i24::MAX {
                break;
            }
        }
        *lock(&answer) = Miso {
            pitch: 5,
            yaw: i24::MIN + 2,
            ..panel()
        };
        let s = loop {
            let s = sample(&mut port).await;
            if s.yaw_counts != -i24::MAX {
                break s;
            }
        };
        // MAX → MIN + 2 is three counts on, across the wrap.
        assert_eq!((s.pitch_counts, s.yaw_counts), (5, -(i24::MAX + 3)));
        // The jump from 0 to 2^23 - 1 was a fault: amplifiers held off, reported.
        assert!(s.status.contains(Status::FAULT));
        assert!(port.counters().encoder_jumps >= 1);
        // A command goes out on the right motors once the fault is acknowledged.
        port.send(&Message::Command(VoltageCommand::from_volts(
            1, 0, 0.0, 0.0, false,
        )))
        .unwrap();
        // (the port must see the disabled command before the next one replaces it)
        for _ in 0..3 {
            sample(&mut port).await;
        }
        port.send(&Message::Command(VoltageCommand::from_volts(
            2, 0, 2.4, 1.2, true,
        )))
        .unwrap();
        let vpc = QuanserConfig::default().volts_per_count;
        for _ in 0..100 {
            let _ = next(&mut port).await;
            if lock(&log).last().is_some_and(|m| !m.amplifiers_off()) {
                break;
            }
        }
        let m = *lock(&log).last().unwrap();
        assert_eq!(m.leds, Leds::GREEN);
        assert_eq!(motor_volts(m.motors[1], vpc), Some(2.4));
        assert_eq!(motor_volts(m.motors[0], vpc), Some(-1.2));
        drop(port);
        let log = lock(&log);
        assert!(
            log.last().unwrap().amplifiers_off(),
            "last transaction drives the motors"
        );
        assert_eq!(log.iter().filter(|m| **m == Mosi::reset()).count(), 1);
    }

    #[tokio::test]
    async fn samples_carry_the_currents_by_axis_and_the_report_counts_them() {
        // Motor 1 drives pitch: its current is the pitch current.
        let (mut port, _, _) = start(
            Miso {
                currents: [30, 700],
                ..panel()
            },
            PortConfig {
                quanser: QuanserConfig {
                    pitch_motor: 1,
                    ..QuanserConfig::default()
                },
                ..cfg()
            },
        );
        port.send(&Message::Hello(Hello::default())).unwrap();
        let r = loop {
            let r = tokio::time::timeout(Duration::from_secs(5), port.recv_message())
                .await
                .unwrap()
                .unwrap();
            if matches!(r.msg, Message::Sample(_)) {
                break r;
            }
            assert_eq!(r.extras, SampleExtras::default(), "nothing beside {r:?}");
        };
        assert_eq!(r.extras.motor_current_raw, Some([700, 30]));
        let report = port.report();
        assert_eq!(
            (
                report.counters.max_pitch_current_raw,
                report.counters.max_yaw_current_raw
            ),
            (700, 30)
        );
        assert!(report.counters.transactions >= 2, "{report}");
        // The default priority asks for real time; the outcome (granted or not) is kept.
        assert!(
            report.realtime.as_ref().is_some_and(|rt| rt.requested),
            "{report}"
        );
        let text = report.to_string();
        assert!(
            text.contains(" missed deadlines, ") && text.contains("pitch 700 yaw 30"),
            "{text}"
        );
        let twice = report.clone() + report.clone();
        assert_eq!(
            twice.counters.transactions,
            2 * report.counters.transactions
        );
        assert_eq!(twice.counters.max_pitch_current_raw, 700);
    }

    #[tokio::test]
    async fn a_wrong_panel_gets_no_device_info() {
        let (mut port, log, _) = start(
            Miso {
                core_id: 1234,
                ..panel()
            },
            cfg(),
        );
        port.send(&Message::Hello(Hello::default())).unwrap();
        let msg = next(&mut port).await;
        assert_eq!(
            msg,
            Message::Fault(Fault {
                code: FAULT_MODULE_ID,
                detail: (1 << 16) | 1234
            })
        );
        port.send(&Message::Command(VoltageCommand::from_volts(
            1, 0, 5.0, 5.0, true,
        )))
        .unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert!(port.rx.try_recv().is_err(), "nothing after the fault");
        assert!(port.counters().wrong_ids >= 1);
        drop(port);
        assert!(lock(&log).iter().all(Mosi::amplifiers_off));
    }

    /// A rig whose yaw turns at a steady speed on the real clock, counts latched when
    /// a transaction arrives; one transaction, after `stall_after` of them, is held for
    /// `stall` first (a host the VM stopped). The reset zeroes the count.
    struct TurningBus {
        counts_per_s: f64,
        zero: Instant,
        seen: u32,
        stall_after: u32,
        stall: Duration,
    }

    impl SpiBus for TurningBus {
        fn transfer(
            &mut self,
            mosi: &Frame,
            miso: &mut Frame,
            _: Duration,
        ) -> super::super::BusResult {
            self.seen += 1;
            if self.seen == self.stall_after {
                std::thread::sleep(self.stall);
            }
            if Mosi::decode(mosi) == Mosi::reset() {
                self.zero = Instant::now();
            }
            let yaw = (self.zero.elapsed().as_secs_f64() * self.counts_per_s) as i32;
            *miso = Miso { yaw, ..panel() }.encode();
            Ok(())
        }
    }

    #[tokio::test]
    async fn a_stopped_host_is_not_an_encoder_jump() {
        let cfg = cfg();
        let q = cfg.quanser;
        let period_s = 1.0 / cfg.rate_hz;
        // 10 rad/s: a fifth of the 50 rad/s bound, and a 200 ms stop turns it five
        // times further than one period allows.
        let counts_per_s = 10.0 * f64::from(q.yaw_cpr) / std::f64::consts::TAU;
        let stall = Duration::from_millis(200);
        assert!(
            counts_per_s * stall.as_secs_f64() > 2.0 * f64::from(q.max_step_counts(period_s)[1])
        );
        let bus = TurningBus {
            counts_per_s,
            zero: Instant::now(),
            seen: 0,
            stall_after: 40,
            stall,
        };
        let mut port = QuanserPort::start(Box::new(bus), cfg).unwrap();
        port.send(&Message::Hello(Hello::default())).unwrap();
        let mut biggest = 0;
        let mut last = None;
        let mut samples = 0;
        while samples < 60 {
            match next(&mut port).await {
                Message::Sample(s) => {
                    if let Some(l) = last {
                        biggest = biggest.max(s.yaw_counts - l);
                    }
                    last = Some(s.yaw_counts);
                    samples += 1;
                    assert!(
                        !s.status.contains(Status::FAULT),
                        "sample {samples} faulted"
                    );
                }
                Message::Fault(f) => panic!("fault {f:?} on a rig within its speed"),
                _ => {}
            }
        }
        assert!(
            biggest > q.max_step_counts(period_s)[1],
            "the stop made a step of {biggest}"
        );
        assert_eq!(port.counters().encoder_jumps, 0);
    }
}
