//! The HIL port: a thread that owns the card and speaks our rig messages to the daemon.
//!
//! The thread opens the library and the card, and before anything else writes 0 V with
//! the amplifiers off (whatever a previous run left), arms the board's watchdog (0 V,
//! amplifiers off and a red LED on expiry; reloaded after every sample) and, on the
//! board's clock, starts a reader task with a small buffer. Each sample: read (the task,
//! or an immediate read at the host's deadline), [`Session::on_sample`], write, reload.
//! Every way out of the thread (the port dropped, a link error, a panic anywhere: see
//! the panic hook) writes 0 V, amplifiers off and a red LED, stops the watchdog, stops
//! and deletes the task and closes the card.

use std::future::Future;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};

use tokio::sync::oneshot;

use super::config::{ClockSource, HilSettings};
use super::ffi::{self, HilLibrary};
use super::session::{
    Board, BoardPacer, CallError, HilCounters, Outputs, ReadChannels, Reading, Session, Timing, led,
};
use crate::realtime::{self, RealtimeReport};
use crate::rig::link::counters::LinkStats;
use crate::rig::link::thread_port::{self, Mailbox, MarkStopped, PortEnd, Sender, StopFlags, lock};
use crate::rig::link::{LinkError, Received};
use crate::rig::proto::Message;

/// Samples between two publications of the counters to the daemon's side.
const PUBLISH_EVERY: u64 = 25;

/// What the port needs: the card, its settings and the clock.
#[derive(Debug, Clone, PartialEq)]
pub struct HilPortConfig {
    /// The HIL card type, e.g. `quanser_aero2_usb`.
    pub card_type: String,
    /// The card identifier, verbatim.
    pub identifier: String,
    /// `[link.hil]`, resolved.
    pub settings: HilSettings,
    /// Samples per second.
    pub rate_hz: f64,
    /// Late or lost samples in a row that make a fault.
    pub max_missed_deadlines: u32,
    /// `SCHED_FIFO` priority of the port's thread (1–99); 0 keeps normal scheduling.
    pub realtime_priority: u8,
}

/// What the board says about itself (its string properties; empty where it gave none).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct BoardInfo {
    /// The library loaded.
    pub library: String,
    /// `PROPERTY_STRING_PRODUCT_NAME`.
    pub product: String,
    /// `PROPERTY_STRING_SERIAL_NUMBER`.
    pub serial: String,
    /// `PROPERTY_STRING_FIRMWARE_VERSION`.
    pub firmware: String,
    /// Whether the board's watchdog is armed (false: the board refused it).
    pub watchdog: bool,
}

/// What a HIL port reports: the board, its counters, and the real-time scheduling its
/// thread got.
#[derive(Debug, Clone, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct HilReport {
    /// The board.
    pub board: BoardInfo,
    /// The counters.
    pub counters: HilCounters,
    /// The port thread's scheduling and memory locking.
    pub realtime: Option<RealtimeReport>,
}

impl std::ops::Add for HilReport {
    type Output = HilReport;
    /// Over two ports: counters combined, the later port's board and scheduling.
    fn add(self, later: HilReport) -> HilReport {
        HilReport {
            counters: self.counters.combine(&later.counters),
            board: later.board,
            realtime: later.realtime.or(self.realtime),
        }
    }
}

impl std::fmt::Display for HilReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.counters;
        write!(
            f,
            "{} samples ({} late, {} lost to overflows), {} encoder jumps, {} overcurrent, \
             watchdog {} ({} expired), {} faults, {} samples dropped; max current pitch \
             {:.2} A yaw {:.2} A",
            c.samples,
            c.late_samples,
            c.overflows,
            c.encoder_jumps,
            c.overcurrent,
            if self.board.watchdog {
                "armed"
            } else {
                "not supported"
            },
            c.watchdog_expired,
            c.faults,
            c.samples_dropped,
            c.max_current_a[0],
            c.max_current_a[1],
        )?;
        if !c.errors.is_empty() {
            f.write_str("; errors")?;
            for (k, v) in &c.errors {
                write!(f, " {k} ×{v}")?;
            }
        }
        match &self.realtime {
            Some(rt) => write!(f, "; port thread {rt}"),
            None => Ok(()),
        }
    }
}

#[derive(Debug, Default)]
struct Shared {
    mailbox: Mailbox,
    flags: Arc<StopFlags>,
    report: Mutex<HilReport>,
}

/// The host's end of a HIL link: the daemon's side of the port thread.
#[derive(Debug)]
pub struct HilPort {
    end: PortEnd,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

/// The host's clock, as the thread sees it (tests inject their own).
pub trait HostClock: Send {
    /// Now (ns, monotonic).
    fn now_ns(&self) -> i64;
    /// Sleeps until `at_ns`.
    fn sleep_until_ns(&self, at_ns: i64);
}

/// `CLOCK_MONOTONIC`.
#[derive(Debug, Clone, Copy, Default)]
pub struct Monotonic;

impl HostClock for Monotonic {
    fn now_ns(&self) -> i64 {
        realtime::monotonic_ns()
    }
    fn sleep_until_ns(&self, at_ns: i64) {
        realtime::sleep_until_ns(at_ns)
    }
}

impl HilPort {
    /// Loads the library, opens the card and brings it up (0 V, amplifiers off, the
    /// watchdog armed, the reader task started) in the port's thread; returns once that
    /// is done, or with the error that stopped it. Samples start after a `Hello`.
    pub async fn start(cfg: HilPortConfig) -> Result<HilPort, LinkError> {
        Self::start_with(cfg, |cfg, shared, tx, ready| {
            let lib = match HilLibrary::open(cfg.settings.library.as_deref()) {
                Ok(lib) => lib,
                Err(e) => {
                    let _ = ready.send(Err(LinkError::Hil(e.to_string())));
                    return;
                }
            };
            let mut card = match lib.open_card(&cfg.card_type, &cfg.identifier) {
                Ok(card) => card,
                Err(e) => {
                    let _ = ready.send(Err(LinkError::Hil(format!(
                        "cannot open HIL card `{}` `{}` with {}: {e}",
                        cfg.card_type,
                        cfg.identifier,
                        lib.path()
                    ))));
                    return;
                }
            };
            drive(&mut card, lib.path(), &cfg, &Monotonic, &shared, &tx, ready);
        })
        .await
    }

    /// [`HilPort::start`] over any board: `body` runs in the port's thread.
    async fn start_with(
        cfg: HilPortConfig,
        body: impl FnOnce(HilPortConfig, Arc<Shared>, Sender, oneshot::Sender<Result<(), LinkError>>)
        + Send
        + 'static,
    ) -> Result<HilPort, LinkError> {
        let shared = Arc::new(Shared::default());
        thread_port::register(&shared.flags);
        let (end, tx) = PortEnd::new();
        let (ready_tx, ready_rx) = oneshot::channel();
        let s = shared.clone();
        let thread = thread::Builder::new()
            .name("aero-hil".into())
            .spawn(move || {
                // Set however the thread ends, a panic included.
                let _stopped = MarkStopped(s.flags.clone());
                body(cfg, s, tx, ready_tx);
            })
            .map_err(LinkError::Io)?;
        let _ = shared.flags.thread.set(thread.thread().id());
        let port = HilPort {
            end,
            shared,
            thread: Some(thread),
        };
        match ready_rx.await {
            Ok(Ok(())) => Ok(port),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(LinkError::Hil(
                "the HIL port's thread ended while starting".into(),
            )),
        }
    }

    /// Hands a message to the port: `Hello` starts a session, a `VoltageCommand` is
    /// held for the next write; anything else is not for a device and ignored.
    pub fn send(&self, msg: &Message) -> Result<(), LinkError> {
        self.end.send(&self.shared.flags, &self.shared.mailbox, msg)
    }

    /// The next message from the board, with the currents, rates and gyro beside a
    /// sample. Cancel-safe.
    pub async fn recv_message(&mut self) -> Result<Received, LinkError> {
        self.end.recv().await
    }

    /// The board, the counters and the port thread's scheduling.
    pub fn report(&self) -> HilReport {
        lock(&self.shared.report).clone()
    }
}

impl crate::rig::link::RigPort for HilPort {
    async fn send(&mut self, msg: Message) -> Result<(), LinkError> {
        HilPort::send(self, &msg)
    }

    fn recv(&mut self) -> impl Future<Output = Result<Received, LinkError>> + Send {
        self.recv_message()
    }

    fn stats(&self) -> &LinkStats {
        &self.end.acct.stats
    }

    fn report(&self) -> crate::rig::link::PortReport {
        crate::rig::link::PortReport::Hil(HilPort::report(self))
    }
}

impl Drop for HilPort {
    fn drop(&mut self) {
        self.shared.flags.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The writes of one set of outputs.
struct OutChannels {
    analog: [u32; 2],
    digital: [u32; 2],
    other: [u32; 3],
}

/// The thread's hold on the board while it drives it: its `Drop` is the way out.
struct Driver<'b, B: Board> {
    board: &'b mut B,
    session: Session,
    read: ReadChannels,
    write: OutChannels,
    watchdog: bool,
    shared: Arc<Shared>,
}

impl<B: Board> Driver<'_, B> {
    fn write(&mut self, o: &Outputs) -> Result<(), CallError> {
        let w = &self.write;
        self.board
            .write(&w.analog, &w.digital, &w.other, &o.volts, &o.enable, &o.led)
    }

    fn publish(&self, board: &BoardInfo) {
        let mut r = lock(&self.shared.report);
        r.counters = self.session.counters().clone();
        r.board = board.clone();
    }

    fn arm_watchdog(&mut self) -> Result<(), CallError> {
        let s = self.session.settings();
        let c = s.channels;
        self.board.arm_watchdog(
            s.watchdog_s,
            &c.motor_volts,
            &c.amplifier_enable,
            &c.led,
            &led::RED,
        )
    }

    fn read(&mut self, clock: ClockSource) -> Result<Reading, CallError> {
        let mut analog = [0.0; 2];
        let mut encoder = [0; 2];
        let mut other = [0.0; 5];
        match clock {
            ClockSource::Board => self
                .board
                .task_read(&mut analog, &mut encoder, &mut other)?,
            ClockSource::Host => self.board.read(
                &self.read.analog,
                &self.read.encoder,
                &self.read.other,
                &mut analog,
                &mut encoder,
                &mut other,
            )?,
        }
        Ok(Reading::from_buffers(&analog, &encoder, &other))
    }
}

impl<B: Board> Drop for Driver<'_, B> {
    fn drop(&mut self) {
        // The last write, whatever ended the thread (including a panic in it).
        let off = Session::final_outputs();
        if let Err(e) = self.write(&off) {
            tracing::error!("HIL: the last write (0 V, amplifiers off) failed: {e}");
        }
        if self.watchdog
            && let Err(e) = self.board.stop_watchdog()
        {
            tracing::warn!("HIL: {e}");
        }
        if let Err(e) = self.board.stop_task() {
            tracing::warn!("HIL: {e}");
        }
        let mut r = lock(&self.shared.report);
        r.counters = self.session.counters().clone();
    }
}

/// Brings the board up and drives it until told to stop or a call fails. `ready` hears
/// whether the bring-up worked. The card is closed by its owner after this returns.
fn drive<B: Board>(
    board: &mut B,
    library: &str,
    cfg: &HilPortConfig,
    clock: &dyn HostClock,
    shared: &Arc<Shared>,
    tx: &Sender,
    ready: oneshot::Sender<Result<(), LinkError>>,
) {
    let realtime = realtime::apply_for_port("HIL", cfg.realtime_priority);
    lock(&shared.report).realtime = realtime;
    let s = &cfg.settings;
    let c = s.channels;
    let mut d = Driver {
        board,
        session: Session::new(s.clone(), cfg.rate_hz, cfg.max_missed_deadlines),
        read: ReadChannels::new(&c),
        write: OutChannels {
            analog: c.motor_volts,
            digital: c.amplifier_enable,
            other: c.led,
        },
        watchdog: false,
        shared: shared.clone(),
    };
    let fail = |d: &mut Driver<'_, B>, e: CallError| {
        d.session.on_error(&e);
        LinkError::Hil(format!(
            "HIL card `{}` `{}`: {e}",
            cfg.card_type, cfg.identifier
        ))
    };
    // Whatever a previous run left the amplifiers at, they go off now.
    if let Err(e) = d.write(&Outputs::off(led::AMBER)) {
        let _ = ready.send(Err(fail(&mut d, e)));
        return;
    }
    let mut info = BoardInfo {
        library: library.to_owned(),
        ..BoardInfo::default()
    };
    for (property, field) in [
        (ffi::PROPERTY_STRING_PRODUCT_NAME, &mut info.product),
        (ffi::PROPERTY_STRING_SERIAL_NUMBER, &mut info.serial),
        (ffi::PROPERTY_STRING_FIRMWARE_VERSION, &mut info.firmware),
    ] {
        match d.board.string_property(property) {
            Ok(v) => *field = v,
            Err(e) => d.session.on_error(&e),
        }
    }
    match d.arm_watchdog() {
        Ok(()) => d.watchdog = true,
        Err(e) => {
            d.session.on_error(&e);
            tracing::warn!(
                "HIL: the board's watchdog is not armed ({e}): a kill -9 or a hung process \
                 leaves the motors at their last voltage; keep the amplifier switch in reach"
            );
        }
    }
    info.watchdog = d.watchdog;
    if s.clock == ClockSource::Board {
        let r = &d.read;
        let (analog, encoder, other) = (r.analog, r.encoder, r.other);
        let started = d
            .board
            .create_reader(
                s.samples_in_buffer,
                &analog,
                &encoder,
                &other,
                s.overflow.code(),
            )
            .and_then(|()| d.board.start_task(cfg.rate_hz));
        if let Err(e) = started {
            let _ = ready.send(Err(fail(&mut d, e)));
            return;
        }
    }
    d.publish(&info);
    let _ = ready.send(Ok(()));
    tracing::info!(
        "HIL: {} {} (serial {}, firmware {}) via {library}, {} clock at {} Hz, watchdog {}",
        cfg.card_type,
        if info.product.is_empty() {
            "board"
        } else {
            &info.product
        },
        info.serial,
        info.firmware,
        match s.clock {
            ClockSource::Board => "board",
            ClockSource::Host => "host",
        },
        cfg.rate_hz,
        if d.watchdog { "armed" } else { "not supported" },
    );

    let period = d.session.period_ns();
    let mut pacer = BoardPacer::new(period);
    let mut index: u64 = 0;
    let mut overflows = 0;
    let mut held_count = 0;
    let mut next = clock.now_ns();
    while !shared.flags.stop.load(Ordering::Acquire) {
        if shared.mailbox.take_hello() {
            d.session.on_hello();
        }
        let held = shared.mailbox.held();
        if held.count != held_count {
            held_count = held.count;
            d.session.on_command(held);
        }
        if d.session.wants_zero() {
            match d.board.set_encoder_counts(&c.encoders, &[0, 0]) {
                Ok(()) => d.session.zeroed(),
                Err(e) => {
                    let _ = tx.try_send(Err(fail(&mut d, e)));
                    break;
                }
            }
        }
        if s.clock == ClockSource::Host {
            clock.sleep_until_ns(next);
        }
        let reading = match d.read(s.clock) {
            Ok(r) => r,
            Err(e) => {
                let _ = tx.try_send(Err(fail(&mut d, e)));
                break;
            }
        };
        let at = clock.now_ns();
        let timing = match s.clock {
            ClockSource::Board => {
                match d.board.buffer_overflows() {
                    Ok(n) => {
                        let n = n.max(overflows);
                        d.session.on_overflows(n - overflows);
                        index += n - overflows;
                        overflows = n;
                    }
                    Err(e) => d.session.on_error(&e),
                }
                let t = Timing {
                    index,
                    stale: pacer.stale(index, at),
                };
                index += 1;
                t
            }
            ClockSource::Host => {
                next += period;
                let late = if at > next {
                    (at - next) / period + 1
                } else {
                    0
                };
                let t = Timing {
                    index,
                    stale: late > 0,
                };
                next += late * period;
                index += 1 + late as u64;
                t
            }
        };
        let out = d.session.on_sample(&reading, timing);
        if let Err(e) = d.write(&out) {
            let _ = tx.try_send(Err(fail(&mut d, e)));
            break;
        }
        if d.watchdog {
            match d.board.reload_watchdog() {
                Ok(true) => d.session.on_watchdog(true),
                Ok(false) => {
                    d.session.on_watchdog(false);
                    // Expired: the board holds its expiration state until cleared; arm it
                    // again (the fault holds the amplifiers off meanwhile).
                    let rearm = d.board.stop_watchdog().and_then(|()| d.arm_watchdog());
                    if let Err(e) = rearm {
                        d.session.on_error(&e);
                        d.watchdog = false;
                        tracing::error!("HIL: the watchdog could not be armed again: {e}");
                    }
                }
                Err(e) => d.session.on_error(&e),
            }
        }
        let mut dropped = 0;
        for m in d.session.drain() {
            if tx.try_send(Ok(m)).is_err() {
                dropped += 1;
            }
        }
        for _ in 0..dropped {
            d.session.dropped();
        }
        for why in d.session.drain_log() {
            tracing::error!("HIL rig fault: {why}; amplifiers off");
        }
        if d.session.counters().samples.is_multiple_of(PUBLISH_EVERY) {
            d.publish(&info);
        }
    }
    d.publish(&info);
}

#[cfg(test)]
mod tests;
