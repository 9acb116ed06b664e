//! The HIL port: a thread that owns the card and speaks our rig messages to the daemon.
//!
//! It starts the board as QUARC's generated code does: `hil_open`, `hil_watchdog_clear`
//! (an expired watchdog protects the card until cleared; `-599` is nothing to clear),
//! 0 V with the amplifiers off, the amplifier enables made digital outputs, 4X
//! quadrature, the encoders zeroed once with the beam still (before the reader task
//! exists, so no sample from before the zeroing can wait in its buffer), the
//! watchdog's expiration states (0 V, amplifiers off, a red LED), the task and its
//! start on the board's clock, then the watchdog's start. Each sample: read (the task,
//! or an immediate read at the host's deadline), [`Session::on_sample`], reload the
//! watchdog, write. An expired watchdog is a watchdog fault, never a link error: the
//! port clears it (the board's own expiration state already holds the motors off) and
//! arms it again before the amplifiers go on again.
//!
//! Every way out of the thread (the port dropped, a link error, a panic anywhere: see
//! the panic hook) is QUARC's: the task stopped, 0 V, amplifiers off and a red LED
//! (one write per kind of channel if the combined write is refused), the watchdog
//! stopped, the task deleted, the card closed. Dropping the port stops a read that
//! waits on the board (`hil_task_stop` from the dropping thread) and waits at most
//! [`STOP_BOUND`] for the thread: a HIL call that never returns leaves the thread
//! behind, and the board's watchdog switches the motors off.

use std::future::Future;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use tokio::sync::oneshot;

use super::config::{ClockSource, HilSettings};
use super::ffi::{self, HilLibrary};
use super::session::{
    Board, BoardPacer, CallError, HilCounters, Outputs, ReadChannels, Reading, Session,
    TaskStopper, Timing, led,
};
use crate::realtime::{self, RealtimeReport};
use crate::rig::link::counters::LinkStats;
use crate::rig::link::thread_port::{self, Mailbox, MarkStopped, PortEnd, Sender, StopFlags, lock};
use crate::rig::link::{LinkError, Received};
use crate::rig::proto::Message;

/// Samples between two publications of the counters to the daemon's side.
const PUBLISH_EVERY: u64 = 25;
/// How long dropping the port waits for its thread's way out (the last write, the
/// card closed) before leaving a thread stuck in a HIL call behind.
pub const STOP_BOUND: Duration = Duration::from_millis(1500);
/// How long the bring-up waits for the beam to be still before it zeroes the
/// encoders anyway (and says so).
pub const STILL_WAIT: Duration = Duration::from_secs(10);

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
    /// Whether the board took the LED's expiration state (red on expiry).
    pub led_expiry: bool,
    /// Whether the card was found protected by an expired watchdog at open (a run
    /// before this one did not stop cleanly) and cleared.
    pub cleared_at_open: bool,
    /// Whether the beam was still (both tachometers near 0) when the encoders were
    /// zeroed.
    pub zeroed_still: bool,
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
    stopper: StopperSlot,
}

/// The reader task's `hil_task_stop`, while the task exists.
#[derive(Default)]
struct StopperSlot(Mutex<Option<TaskStopper>>);

impl std::fmt::Debug for StopperSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("StopperSlot")
    }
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
        let Some(t) = self.thread.take() else {
            return;
        };
        // QUARC's Ctrl-C handler: `hil_task_stop` from another thread ends a read that
        // waits on the board. On a thread of its own, so that a stop call that hangs
        // too cannot hold this one.
        let s = self.shared.clone();
        let _ = thread::Builder::new()
            .name("aero-hil-stop".into())
            .spawn(move || {
                if let Some(stop) = lock(&s.stopper.0).as_mut() {
                    stop();
                }
            });
        let give_up = Instant::now() + STOP_BOUND;
        while !t.is_finished() {
            if Instant::now() >= give_up {
                tracing::error!(
                    "HIL: the port's thread did not finish within {STOP_BOUND:?} (a HIL call \
                     that does not return: a hung USB link or library); left behind: the \
                     board's watchdog sets 0 V and the amplifiers off. Unplug and replug the \
                     board before the next run if it is refused"
                );
                return;
            }
            thread::sleep(Duration::from_millis(2));
        }
        let _ = t.join();
    }
}

/// The writes of one set of outputs.
struct OutChannels {
    analog: [u32; 2],
    digital: [u32; 2],
    other: [u32; 3],
}

/// What the thread knows of the board's watchdog.
#[derive(Debug, Clone, Copy, Default)]
struct Watchdog {
    /// The board took the analog and digital expiration states and the start.
    supported: bool,
    /// Started and not expired since.
    running: bool,
    /// The board took the LED's expiration state.
    led: bool,
    /// The LED's refusal has been said.
    led_said: bool,
}

/// The thread's hold on the board while it drives it: its `Drop` is the way out.
struct Driver<'b, B: Board> {
    board: &'b mut B,
    session: Session,
    read: ReadChannels,
    write: OutChannels,
    watchdog: Watchdog,
    shared: Arc<Shared>,
    info: BoardInfo,
}

impl<B: Board> Driver<'_, B> {
    fn write(&mut self, o: &Outputs) -> Result<(), CallError> {
        let w = &self.write;
        self.board
            .write(&w.analog, &w.digital, &w.other, &o.volts, &o.enable, &o.led)
    }

    /// The last write: combined, else one per kind of channel (QUARC's fallback when
    /// the combined write is refused), the amplifiers first.
    fn write_final(&mut self, o: &Outputs) {
        let Err(e) = self.write(o) else {
            return;
        };
        self.session.on_error(&e);
        tracing::warn!("HIL: the last write failed ({e}); writing each kind of channel alone");
        let w = &self.write;
        let (analog, digital, other) = (w.analog, w.digital, w.other);
        for r in [
            self.board.write(&[], &digital, &[], &[], &o.enable, &[]),
            self.board.write(&analog, &[], &[], &o.volts, &[], &[]),
            self.board.write(&[], &[], &other, &[], &[], &o.led),
        ] {
            if let Err(e) = r {
                self.session.on_error(&e);
                tracing::error!("HIL: the last write (0 V, amplifiers off) failed: {e}");
            }
        }
    }

    fn publish(&self) {
        let mut r = lock(&self.shared.report);
        r.counters = self.session.counters().clone();
        r.board = self.info.clone();
        r.board.watchdog = self.watchdog.supported;
        r.board.led_expiry = self.watchdog.led;
    }

    /// The expiration states: 0 V, amplifiers off (the watchdog is supported when the
    /// board takes these two) and a red LED (said once when refused: it costs only the
    /// LED's colour on an expiry).
    fn set_expiration_states(&mut self) -> Result<(), CallError> {
        let c = self.session.settings().channels;
        self.board.expire_analog_at_zero(&c.motor_volts)?;
        self.board.expire_digital_low(&c.amplifier_enable)?;
        match self.board.expire_other(&c.led, &led::RED) {
            Ok(()) => self.watchdog.led = true,
            Err(e) => {
                self.session.on_error(&e);
                self.watchdog.led = false;
                if !std::mem::replace(&mut self.watchdog.led_said, true) {
                    tracing::warn!(
                        "HIL: the board refused the LED's expiration state ({e}): on an \
                         expiry the LED keeps its colour; the watchdog still sets 0 V and \
                         the amplifiers off"
                    );
                }
            }
        }
        Ok(())
    }

    fn start_watchdog(&mut self) -> Result<(), CallError> {
        self.board
            .start_watchdog(self.session.settings().watchdog_s)?;
        self.watchdog.running = true;
        Ok(())
    }

    /// Arms the watchdog again after an expiry, before the amplifiers go on.
    fn rearm_watchdog(&mut self) {
        let armed = self
            .set_expiration_states()
            .and_then(|()| self.start_watchdog());
        if let Err(e) = armed {
            self.session.on_error(&e);
            self.watchdog.supported = false;
            tracing::error!(
                "HIL: the watchdog could not be armed again ({e}): driving without it; a \
                 kill -9 or a hung process leaves the motors at their last voltage"
            );
        }
    }

    /// The watchdog expired: a watchdog fault (the board's expiration state holds the
    /// motors off), then cleared so that the card answers again; it is armed again at
    /// the next arm.
    fn on_expired(&mut self) {
        self.session.on_watchdog(false);
        self.watchdog.running = false;
        if let Err(e) = self.board.stop_watchdog() {
            self.session.on_error(&e);
        }
        if let Err(e) = self.board.watchdog_clear() {
            self.session.on_error(&e);
            tracing::error!("HIL: the expired watchdog could not be cleared: {e}");
        }
    }

    /// A refused call: a watchdog fault when the card is protected by an expired
    /// watchdog, else the error.
    fn expired_or(&mut self, e: CallError) -> Result<(), CallError> {
        if self.watchdog.running && matches!(self.board.watchdog_is_expired(), Ok(true)) {
            self.session.on_error(&e);
            self.on_expired();
            return Ok(());
        }
        Err(e)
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

    /// Zeroes the encoders once, before the task exists: when both tachometers say the
    /// beam is still, or after [`STILL_WAIT`] anyway (and says so).
    fn zero_encoders(&mut self, clock: &dyn HostClock) -> Result<(), CallError> {
        let give_up = clock.now_ns() + STILL_WAIT.as_nanos() as i64;
        let rates = loop {
            let r = self.read(ClockSource::Host)?;
            if self.session.still(&r) {
                break None;
            }
            let now = clock.now_ns();
            if now >= give_up {
                break Some(self.session.axis_rates(r.tachometers));
            }
            clock.sleep_until_ns(now + 20_000_000);
        };
        let c = self.session.settings().channels;
        self.board.set_encoder_counts(&c.encoders, &[0, 0])?;
        self.info.zeroed_still = rates.is_none();
        if let Some([p, y]) = rates {
            tracing::warn!(
                "HIL: the beam was still moving after {STILL_WAIT:?} (pitch {p:+.3} rad/s, yaw \
                 {y:+.3} rad/s) when the encoders were zeroed: θ = 0 and ψ = 0 are where it \
                 was then; let it come to rest level and start again"
            );
        }
        Ok(())
    }
}

impl<B: Board> Drop for Driver<'_, B> {
    fn drop(&mut self) {
        // QUARC's termination: the task stopped, the final outputs, the task deleted
        // (the card is closed by its owner). Whatever ended the thread, a panic included.
        let stopper = lock(&self.shared.stopper.0).take();
        drop(stopper);
        if let Err(e) = self.board.stop_task() {
            tracing::warn!("HIL: {e}");
        }
        self.write_final(&Session::final_outputs());
        if self.watchdog.running
            && let Err(e) = self.board.stop_watchdog()
        {
            tracing::warn!("HIL: {e}");
        }
        if let Err(e) = self.board.delete_task() {
            tracing::warn!("HIL: {e}");
        }
        self.publish();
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
        watchdog: Watchdog::default(),
        shared: shared.clone(),
        info: BoardInfo {
            library: library.to_owned(),
            ..BoardInfo::default()
        },
    };
    let fail = |d: &mut Driver<'_, B>, e: CallError| {
        d.session.on_error(&e);
        LinkError::Hil(format!(
            "HIL card `{}` `{}`: {e}",
            cfg.card_type, cfg.identifier
        ))
    };
    // First, as every QUARC model does: an expired watchdog protects the card (it
    // refuses every read and write) until cleared, and stopping it does not clear it.
    match d.board.watchdog_clear() {
        Ok(true) => {
            d.info.cleared_at_open = true;
            tracing::warn!(
                "HIL: the board's watchdog had expired — the last run did not stop cleanly; \
                 cleared"
            );
        }
        Ok(false) => {}
        Err(e) => {
            d.session.on_error(&e);
            tracing::warn!("HIL: at open, {e}; going on");
        }
    }
    // Whatever a previous run left the amplifiers at, they go off now.
    if let Err(e) = d.write(&Outputs::off(led::AMBER)) {
        let _ = ready.send(Err(fail(&mut d, e)));
        return;
    }
    let [product, serial, firmware] = [
        ffi::PROPERTY_STRING_PRODUCT_NAME,
        ffi::PROPERTY_STRING_SERIAL_NUMBER,
        ffi::PROPERTY_STRING_FIRMWARE_VERSION,
    ]
    .map(|p| d.board.string_property(p));
    for (got, field) in [
        (product, &mut d.info.product),
        (serial, &mut d.info.serial),
        (firmware, &mut d.info.firmware),
    ] {
        match got {
            Ok(v) => *field = v,
            Err(e) => d.session.on_error(&e),
        }
    }
    // QUARC's configuration; `aero2.py` does without, so a refusal is only said.
    if let Err(e) = d.board.set_digital_directions(&c.amplifier_enable) {
        d.session.on_error(&e);
        tracing::warn!("HIL: {e}: the amplifier enables keep the board's own directions");
    }
    if let Err(e) = d.board.set_quadrature_4x(&c.encoders) {
        d.session.on_error(&e);
        tracing::warn!("HIL: {e}: the encoders keep the board's own quadrature mode");
    }
    if let Err(e) = d.zero_encoders(clock) {
        let _ = ready.send(Err(fail(&mut d, e)));
        return;
    }
    match d.set_expiration_states() {
        Ok(()) => d.watchdog.supported = true,
        Err(e) => {
            d.session.on_error(&e);
            tracing::warn!(
                "HIL: the board's watchdog is not armed ({e}): a kill -9 or a hung process \
                 leaves the motors at their last voltage; keep the amplifier switch in reach"
            );
        }
    }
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
            .and_then(|()| {
                *lock(&shared.stopper.0) = d.board.task_stopper();
                d.board.start_task(cfg.rate_hz)
            });
        if let Err(e) = started {
            let _ = ready.send(Err(fail(&mut d, e)));
            return;
        }
    }
    if d.watchdog.supported
        && let Err(e) = d.start_watchdog()
    {
        d.session.on_error(&e);
        d.watchdog.supported = false;
        tracing::warn!(
            "HIL: the board's watchdog is not armed ({e}): a kill -9 or a hung process \
             leaves the motors at their last voltage; keep the amplifier switch in reach"
        );
    }
    d.publish();
    let _ = ready.send(Ok(()));
    let info = &d.info;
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
        match (d.watchdog.supported, d.watchdog.led) {
            (true, true) => "armed",
            (true, false) => "armed (without the LED)",
            _ => "not supported",
        },
    );

    let period = d.session.period_ns();
    let mut pacer = BoardPacer::new(period);
    let mut index: u64 = 0;
    let mut overflows = 0;
    let mut held_count = 0;
    let mut next = clock.now_ns();
    let stopping = || shared.flags.stop.load(Ordering::Acquire);
    while !stopping() {
        if shared.mailbox.take_hello() {
            d.session.on_hello();
        }
        let held = shared.mailbox.held();
        if held.count != held_count {
            held_count = held.count;
            d.session.on_command(held);
        }
        if s.clock == ClockSource::Host {
            clock.sleep_until_ns(next);
        }
        let reading = match d.read(s.clock) {
            Ok(r) => Some(r),
            // A read the dropping side stopped (`hil_task_stop`).
            Err(_) if stopping() => break,
            Err(e) => match d.expired_or(e) {
                Ok(()) => None,
                Err(e) => {
                    let _ = tx.try_send(Err(fail(&mut d, e)));
                    break;
                }
            },
        };
        if let Some(reading) = reading {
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
            let mut out = d.session.on_sample(&reading, timing);
            // Reloaded before the write: an expired watchdog has protected the card,
            // so the write would be refused, and the expiry is a watchdog fault.
            if d.watchdog.running {
                match d.board.reload_watchdog() {
                    Ok(true) => d.session.on_watchdog(true),
                    Ok(false) => {
                        d.on_expired();
                        out = Session::final_outputs();
                    }
                    Err(e) => d.session.on_error(&e),
                }
            }
            // The amplifiers go on only with the watchdog running again.
            if out.enable.iter().any(|&e| e) && d.watchdog.supported && !d.watchdog.running {
                d.rearm_watchdog();
            }
            match d.write(&out) {
                Ok(()) => {}
                Err(_) if stopping() => break,
                Err(e) => {
                    if let Err(e) = d.expired_or(e) {
                        let _ = tx.try_send(Err(fail(&mut d, e)));
                        break;
                    }
                }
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
            d.publish();
        }
    }
    d.publish();
}

#[cfg(test)]
mod tests;
