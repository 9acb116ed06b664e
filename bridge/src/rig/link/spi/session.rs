//! The Quanser panel session, sans I/O: what to send next from the command held, and
//! what an answer (with its timing) gives — a sample, a fault, the device info, or
//! nothing. No bus, no clock, no thread: [`PanelDriver`](super::driver::PanelDriver)
//! feeds it from a bus and a clock, and tests feed it scripted answers and times.
//!
//! - [`Session::hello`] → the next transaction is the reset (first time only: it zeroes
//!   the encoders), its answer's module IDs checked, then [`Event::Info`] built from
//!   [`QuanserConfig`] and the host's rate. A wrong or floating ID never gives one.
//! - one [`Event::Sample`] per answered tick: `seq` = tick, `timestamp_us` = tick ·
//!   period, the counts unwrapped from 24 bits with the configured signs.
//! - [`Event::Fault`] on a wrong or floating module ID, a non-zero module status (its
//!   bits named), an encoder step no rig can make in the time since the last counts,
//!   `max_missed_deadlines` missed deadlines in a row, or a motor current (A, decoded as
//!   `current_encoding` says) beyond `link.max_current_a` either way. A fault holds both
//!   amplifiers off until a command with `enable` clear newer than the fault.
//!
//! LEDs: blue disarmed, green amplifiers enabled, red after a fault (until enabled again).

use std::collections::VecDeque;

use super::config::PortConfig;
use super::counters::{Count, Max, PortStats};
use super::schedule::TickOutcome;
use crate::rig::link::counters::{Counter, LinkStats};
use crate::rig::link::fault_log::Logged;
use crate::rig::proto::{DeviceInfo, Fault, FaultCode, PROTOCOL_VERSION, SensorSample, Status};
use crate::rig::quanser::{
    Leds, Miso, MisoError, ModuleStatus, Mosi, Node, TRANSACTION_LEN, current, i24,
};

/// A module ID that is not the configured one; `detail` = node (0 Base, 1 Core) << 16 |
/// the ID read.
pub const FAULT_MODULE_ID: FaultCode = FaultCode(0x8001);
/// The Core Node's module status is not 0; `detail` = the status byte (its bits:
/// [`STATUS_BITS`](crate::rig::quanser::codec::STATUS_BITS)).
pub const FAULT_MODULE_STATUS: FaultCode = FaultCode(0x8002);
/// Too many missed deadlines in a row; `detail` = how many.
pub const FAULT_DEADLINES: FaultCode = FaultCode(0x8003);

pub use crate::rig::link::thread_port::HeldCommand;

/// When a transaction began and when its answer was in, host clock (ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TransactionTimes {
    /// Chip select down.
    pub started_ns: i64,
    /// The answer in (or given up on).
    pub ended_ns: i64,
}

/// What the session has for the daemon.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The handshake's answer: the rig as `[link.quanser]` describes it.
    Info(DeviceInfo),
    /// One tick's sample, with the motor currents `[pitch motor, yaw motor]` (A).
    Sample(SensorSample, [f64; 2]),
    /// A new fault (one per episode), and why, for the log: `None` for a fault of a kind
    /// already logged (and noted as repeating) since the amplifiers were last enabled,
    /// so a rig held off by a failsafe does not log the same cause over and over.
    Fault(Fault, Option<String>),
    /// A handshake whose answer had the wrong module IDs (no `Info`): why.
    HandshakeRefused(String),
}

/// The kinds of fault, each reported once per episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FaultKind {
    ModuleId = 0,
    Status = 1,
    Encoder = 2,
    Deadlines = 3,
    Current = 4,
}

/// What the transaction in flight was sent as.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    hello: bool,
    reset: bool,
    enabled: bool,
}

/// The panel session's state between transactions.
#[derive(Debug)]
pub struct Session {
    cfg: PortConfig,
    period_ns: i64,
    counters: PortStats,
    link: LinkStats,
    held: HeldCommand,
    hello: bool,
    in_flight: Option<InFlight>,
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
    /// Per kind: logged, and logged as repeating, since the amplifiers were last enabled.
    logged: [Logged; 5],
    missed_in_row: u32,
    last: Miso,
    events: VecDeque<Event>,
}

impl Session {
    /// A session on a panel described by `cfg`, counting on `counters` and `link`.
    pub fn new(cfg: PortConfig, counters: PortStats, link: LinkStats) -> Session {
        Session {
            period_ns: cfg.period_ns(),
            cfg,
            counters,
            link,
            held: HeldCommand::default(),
            hello: false,
            in_flight: None,
            reset_done: false,
            streaming: false,
            tick: 0,
            raw: [0; 2],
            unwrapped: [0; 2],
            raw_at_ns: None,
            active: [false; 5],
            latched_at: None,
            red: false,
            logged: [Logged::Nothing; 5],
            missed_in_row: 0,
            last: Miso::default(),
            // Room for every event one transaction can give: no allocation per tick.
            events: VecDeque::with_capacity(8),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PortConfig {
        &self.cfg
    }

    /// The daemon asked for a session: the next transaction answers it (and is the
    /// reset, the first time). Asked again after an unanswered one.
    pub fn hello(&mut self) {
        self.hello = true;
    }

    /// The daemon's latest command.
    pub fn command(&mut self, held: HeldCommand) {
        self.held = held;
    }

    /// The tick the next sample will carry.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Whether samples flow (a handshake was answered).
    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// The last answer with both module IDs right, raw (for a bring-up print).
    pub fn last_answer(&self) -> &Miso {
        &self.last
    }

    /// The next event for the daemon.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// This tick's MOSI: the reset after a first hello, else the held command (unless a
    /// fault holds the amplifiers off).
    pub fn transmit(&mut self) -> Mosi {
        let hello = self.hello;
        let reset = hello && !self.reset_done;
        let (mosi, enabled) = if reset {
            (Mosi::reset(), false)
        } else {
            self.command_mosi()
        };
        self.in_flight = Some(InFlight {
            hello,
            reset,
            enabled,
        });
        mosi
    }

    fn command_mosi(&mut self) -> (Mosi, bool) {
        let held = self.held;
        if let Some(at) = self.latched_at
            && held.count > at
            && !held.enable
        {
            self.latched_at = None;
        }
        let enabled = self.streaming && held.enable && self.latched_at.is_none();
        if enabled {
            self.red = false;
            self.logged = [Logged::Nothing; 5];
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
        (
            Mosi::normal(leds, self.cfg.quanser.motor_words(volts)),
            true,
        )
    }

    /// The answer to the last [`Session::transmit`], `None` if it did not come in time,
    /// and when the transaction began and ended.
    pub fn receive(&mut self, answer: Option<&[u8; TRANSACTION_LEN]>, at: TransactionTimes) {
        let Some(sent) = self.in_flight.take() else {
            return;
        };
        match answer {
            Some(bytes) => self.on_answer(bytes, at, sent),
            None => {
                self.counters.bump(Count::no_answer);
                // A hello unanswered stays pending: asked again next tick.
            }
        }
    }

    /// What the transaction did to the schedule: the sample clock moves on, and a
    /// missed deadline counts towards a fault.
    pub fn ticked(&mut self, outcome: TickOutcome) {
        self.tick += outcome.ticks;
        if outcome.missed == 0 {
            self.missed_in_row = 0;
            self.clear(FaultKind::Deadlines);
            return;
        }
        self.counters
            .add(Count::missed_deadlines, u64::from(outcome.missed));
        self.missed_in_row = self.missed_in_row.saturating_add(outcome.missed);
        let max = self.cfg.max_missed_deadlines;
        if self.streaming && self.missed_in_row >= max {
            let n = self.missed_in_row;
            let why = format!(
                "{n} deadlines missed in a row at {} Hz, late or unanswered \
                 (link.max_missed_deadlines = {max}): the host did not keep the panel's \
                 clock; on a busy or virtual machine raise link.max_missed_deadlines or \
                 lower link.rate_hz, and give both ends real time (docs/quanser.md, \
                 \"Deadlines\")",
                self.cfg.rate_hz
            );
            self.raise(FaultKind::Deadlines, FAULT_DEADLINES, n, why);
        }
    }

    /// Raises a fault of `kind` unless one is already active: tells the daemon, holds
    /// the amplifiers off.
    fn raise(&mut self, kind: FaultKind, code: FaultCode, detail: u32, why: String) {
        self.latched_at = Some(self.held.count);
        self.red = true;
        if std::mem::replace(&mut self.active[kind as usize], true) {
            return;
        }
        self.counters.bump(Count::faults);
        let log = self.logged[kind as usize].line(why, "SPI");
        self.events
            .push_back(Event::Fault(Fault { code, detail }, log));
    }

    fn clear(&mut self, kind: FaultKind) {
        self.active[kind as usize] = false;
    }

    fn on_answer(&mut self, bytes: &[u8; TRANSACTION_LEN], at: TransactionTimes, sent: InFlight) {
        let q = self.cfg.quanser;
        let miso = Miso::decode(bytes);
        if let Err(e) = miso.check_ids(q.base_id, q.core_id) {
            self.link.bump(Counter::malformed);
            self.counters.bump(match e {
                MisoError::Floating { .. } => Count::floating,
                _ => Count::wrong_ids,
            });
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
            if sent.hello {
                // No DeviceInfo for the wrong device; the daemon asks again.
                self.hello = false;
                self.raise(FaultKind::ModuleId, FAULT_MODULE_ID, detail, why.clone());
                self.events.push_back(Event::HandshakeRefused(why));
            } else {
                self.raise(FaultKind::ModuleId, FAULT_MODULE_ID, detail, why);
            }
            return;
        }
        self.last = miso;
        self.counters.bump(Count::good);
        self.clear(FaultKind::ModuleId);
        if sent.hello {
            self.hello = false;
            if sent.reset {
                self.reset_done = true;
                // The reset's own answer still shows the old counts; from the next
                // transaction on, the encoders count from 0 where the rig rests.
                self.raw = [0; 2];
                self.unwrapped = [0; 2];
                self.raw_at_ns = Some(at.started_ns);
            }
            self.streaming = true;
            self.tick = 0;
            self.events.push_back(Event::Info(DeviceInfo {
                version: PROTOCOL_VERSION,
                pitch_counts_per_rev: q.pitch_cpr,
                yaw_counts_per_rev: q.yaw_cpr,
                sample_rate_hz: self.cfg.rate_hz.round().clamp(1.0, f64::from(u16::MAX)) as u16,
                device_id: (u32::from(q.base_id) << 16) | u32::from(q.core_id),
                has_gyro: false,
            }));
            if sent.reset {
                return;
            }
        }
        if !self.streaming {
            return;
        }
        self.sample(&miso, at, sent.enabled);
    }

    fn sample(&mut self, miso: &Miso, at: TransactionTimes, enabled: bool) {
        let q = self.cfg.quanser;
        // Counts: unwrapped across 24-bit wrap-around, steps checked against what the
        // rig can turn in the time since the last counts were read. That time is the
        // host's, late ticks and a stopped host included: the encoders keep counting
        // while nobody asks. From the start of that transaction to the end of this one
        // bounds the interval between the two latches, wherever in each they fell.
        let since_ns = at.ended_ns - self.raw_at_ns.unwrap_or(at.started_ns);
        let max_step = q.max_step_counts(since_ns.max(self.period_ns) as f64 * 1e-9);
        self.raw_at_ns = Some(at.started_ns);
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
                self.counters.bump(Count::encoder_jumps);
                let name = ["pitch", "yaw"][axis];
                let why = format!(
                    "{name} encoder stepped {step} counts in {:.1} ms (at most {max} possible)",
                    since_ns as f64 * 1e-6
                );
                self.raise(FaultKind::Encoder, FaultCode::ENCODER, axis as u32, why);
            }
            None => self.clear(FaultKind::Encoder),
        }
        if miso.status != 0 {
            self.counters.bump(Count::status_errors);
            let why = format!("Core Node module status {}", ModuleStatus(miso.status));
            self.raise(
                FaultKind::Status,
                FAULT_MODULE_STATUS,
                u32::from(miso.status),
                why,
            );
        } else {
            self.clear(FaultKind::Status);
        }
        let motors = q.motor_of_axis();
        let currents = motors.map(|m| q.current_encoding.amperes(miso.currents[m]));
        for (max, i) in [Max::max_pitch_current_ua, Max::max_yaw_current_ua]
            .into_iter()
            .zip(currents)
        {
            self.counters.raise(max, (i.abs() * 1e6).round() as u64);
        }
        match current::check_currents(currents, motors, self.cfg.max_current_a) {
            Err(fault) => {
                self.counters.bump(Count::overcurrent);
                self.raise(
                    FaultKind::Current,
                    FaultCode::OVERCURRENT,
                    fault.milliamps(),
                    fault.to_string(),
                );
            }
            Ok(()) => self.clear(FaultKind::Current),
        }
        let signed = |axis: usize, sign: i8| {
            (self.unwrapped[axis] * i64::from(sign)).clamp(i64::from(i32::MIN), i64::from(i32::MAX))
                as i32
        };
        let period_us = self.period_ns as u64 / 1000;
        let sample = SensorSample {
            seq: self.tick as u32,
            timestamp_us: (self.tick.wrapping_mul(period_us)) as u32,
            pitch_counts: signed(0, q.pitch_sign),
            yaw_counts: signed(1, q.yaw_sign),
            gyro: None,
            status: Status::empty()
                .with(Status::MOTORS_ENABLED, enabled)
                .with(Status::FAULT, self.latched_at.is_some()),
        };
        self.events.push_back(Event::Sample(sample, currents));
    }
}
