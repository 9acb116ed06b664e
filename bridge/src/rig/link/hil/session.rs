//! The HIL port's logic without I/O: what the board's readings mean, what to write next,
//! and what the daemon hears. The port's thread ([`super::port`]) makes the calls on a
//! [`Board`] and hands the answers here, with the time they came in; tests do the same
//! with scripted answers and their own clock.
//!
//! - The encoders are zeroed once, before the reader task exists (the thread does it,
//!   with the beam still: [`Session::axis_rates`], [`STILL_RAD_S`]); a `Hello` (the
//!   first or a later one) is answered with a [`DeviceInfo`] from the settings and
//!   keeps the counts; samples follow, one per board sample.
//! - A [`Message::Command`] is held (latest wins) and written after the next reading.
//! - Faults (an encoder step no rig can make, a reading that is not a number, a motor
//!   current above `link.max_current_a`, `link.max_missed_deadlines` late or lost samples in a row,
//!   the board's watchdog expired) switch both amplifiers off until the daemon sends a
//!   command with `enable` clear, and are reported once each.
//! - The LED shows the safety state: green amplifiers enabled, amber disarmed, red after
//!   a fault (until enabled again) and at exit.

use std::collections::BTreeMap;
use std::fmt;

use super::config::{Channels, HilSettings};
use crate::rig::link::fault_log::Logged;
use crate::rig::link::{Received, SampleExtras};
use crate::rig::proto::{
    DeviceInfo, Fault, FaultCode, Message, PROTOCOL_VERSION, SensorSample, Status,
};

/// Too many late or lost board samples in a row; `detail` = how many.
pub const FAULT_DEADLINES: FaultCode = FaultCode(0x8103);
/// The board's watchdog had expired when the port reloaded it.
pub const FAULT_WATCHDOG: FaultCode = FaultCode::WATCHDOG;
/// A current, tachometer or gyro reading that is not a finite number; `detail` says
/// which (0 currents, 1 tachometers, 2 gyro).
pub const FAULT_NOT_A_NUMBER: FaultCode = FaultCode(0x8104);
/// The beam counts as still for the zeroing when both axes' tachometer rates are
/// within this (rad/s).
pub const STILL_RAD_S: f64 = 0.02;

/// The LED colours `[red, green, blue]`.
pub mod led {
    /// Amplifiers enabled.
    pub const GREEN: [f64; 3] = [0.0, 1.0, 0.0];
    /// Disarmed.
    pub const AMBER: [f64; 3] = [1.0, 0.5, 0.0];
    /// A fault, and the state at exit and on the watchdog's expiry.
    pub const RED: [f64; 3] = [1.0, 0.0, 0.0];
}

/// A HIL call, for errors and their counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[allow(missing_docs)]
pub enum HilCall {
    Open,
    GetStringProperty,
    SetEncoderCounts,
    Read,
    Write,
    TaskCreateReader,
    TaskSetBufferOverflowMode,
    TaskStart,
    TaskRead,
    TaskGetBufferOverflows,
    TaskStop,
    TaskDelete,
    WatchdogSetAnalogExpirationState,
    WatchdogSetDigitalExpirationState,
    WatchdogSetOtherExpirationState,
    WatchdogStart,
    WatchdogReload,
    WatchdogStop,
    WatchdogClear,
    WatchdogIsExpired,
    SetDigitalDirections,
    SetEncoderQuadratureMode,
}

impl HilCall {
    /// The C function's name.
    pub fn name(self) -> &'static str {
        match self {
            HilCall::Open => "hil_open",
            HilCall::GetStringProperty => "hil_get_string_property",
            HilCall::SetEncoderCounts => "hil_set_encoder_counts",
            HilCall::Read => "hil_read",
            HilCall::Write => "hil_write",
            HilCall::TaskCreateReader => "hil_task_create_reader",
            HilCall::TaskSetBufferOverflowMode => "hil_task_set_buffer_overflow_mode",
            HilCall::TaskStart => "hil_task_start",
            HilCall::TaskRead => "hil_task_read",
            HilCall::TaskGetBufferOverflows => "hil_task_get_buffer_overflows",
            HilCall::TaskStop => "hil_task_stop",
            HilCall::TaskDelete => "hil_task_delete",
            HilCall::WatchdogSetAnalogExpirationState => "hil_watchdog_set_analog_expiration_state",
            HilCall::WatchdogSetDigitalExpirationState => {
                "hil_watchdog_set_digital_expiration_state"
            }
            HilCall::WatchdogSetOtherExpirationState => "hil_watchdog_set_other_expiration_state",
            HilCall::WatchdogStart => "hil_watchdog_start",
            HilCall::WatchdogReload => "hil_watchdog_reload",
            HilCall::WatchdogStop => "hil_watchdog_stop",
            HilCall::WatchdogClear => "hil_watchdog_clear",
            HilCall::WatchdogIsExpired => "hil_watchdog_is_expired",
            HilCall::SetDigitalDirections => "hil_set_digital_directions",
            HilCall::SetEncoderQuadratureMode => "hil_set_encoder_quadrature_mode",
        }
    }
}

/// Quanser's `QERR_BOARD_ALREADY_OPEN`, which a call returns negated.
pub const QERR_BOARD_ALREADY_OPEN: i32 = 1073;
/// Quanser's `QERR_HIL_WATCHDOG_CLEAR`: `hil_watchdog_clear` returns it negated when
/// there is nothing to clear, which QUARC's generated code treats as harmless.
pub const QERR_HIL_WATCHDOG_CLEAR: i32 = 599;

/// A HIL call that returned a negative `t_error`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CallError {
    /// The call.
    pub call: HilCall,
    /// The `t_error` it returned (negative).
    pub code: i32,
    /// The SDK's text for it, where the runtime library gives one.
    pub text: Option<String>,
}

impl CallError {
    /// Whether the board is held by another process (`QERR_BOARD_ALREADY_OPEN`).
    pub fn already_open(&self) -> bool {
        self.code == -QERR_BOARD_ALREADY_OPEN
    }

    /// Whether the call is not supported by this card (a `..._NOT_SUPPORTED` code, as
    /// far as the SDK's text says so).
    pub fn not_supported(&self) -> bool {
        self.text
            .as_deref()
            .is_some_and(|t| t.to_ascii_lowercase().contains("not supported"))
    }
}

impl fmt::Display for CallError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} returned {}", self.call.name(), self.code)?;
        if let Some(t) = &self.text {
            write!(f, " ({t})")?;
        }
        if self.already_open() {
            write!(
                f,
                ": QERR_BOARD_ALREADY_OPEN, another process has this board open (another \
                 `aero run` or `aero rig`, QUARC, the vendor's Python): stop it first. If \
                 none does, a process that crashed left the board's lock behind: unplug \
                 and replug the board, or remove its stale semaphore under /dev/shm \
                 (`ls /dev/shm/sem.*`)"
            )?;
        }
        Ok(())
    }
}

impl std::error::Error for CallError {}

/// `hil_task_stop` on the reader task, callable from another thread while the port's
/// thread waits in `hil_task_read` (QUARC's Ctrl-C handler does this to unblock a read
/// that waits on the board).
pub type TaskStopper = Box<dyn FnMut() + Send>;

/// The HIL calls the port makes, in Rust terms: the library ([`super::ffi::Card`]) and
/// the tests' scripted boards implement it. Channel lists and buffers are as long as
/// each other.
pub trait Board {
    /// `hil_get_string_property`.
    fn string_property(&mut self, property: i32) -> Result<String, CallError>;
    /// `hil_watchdog_clear`: `true` when it cleared an expired watchdog, `false` when
    /// there was nothing to clear (`-QERR_HIL_WATCHDOG_CLEAR`, [`QERR_HIL_WATCHDOG_CLEAR`]).
    fn watchdog_clear(&mut self) -> Result<bool, CallError>;
    /// `hil_watchdog_is_expired`.
    fn watchdog_is_expired(&mut self) -> Result<bool, CallError>;
    /// `hil_set_digital_directions`: `outputs` made outputs, no inputs.
    fn set_digital_directions(&mut self, outputs: &[u32]) -> Result<(), CallError>;
    /// `hil_set_encoder_quadrature_mode` to `ENCODER_QUADRATURE_4X` on `encoders`.
    fn set_quadrature_4x(&mut self, encoders: &[u32]) -> Result<(), CallError>;
    /// `hil_set_encoder_counts`.
    fn set_encoder_counts(&mut self, channels: &[u32], counts: &[i32]) -> Result<(), CallError>;
    /// `hil_read` of analog, encoder and other channels (immediate).
    fn read(
        &mut self,
        analog: &[u32],
        encoder: &[u32],
        other: &[u32],
        analog_out: &mut [f64],
        encoder_out: &mut [i32],
        other_out: &mut [f64],
    ) -> Result<(), CallError>;
    /// `hil_write` of analog, digital and other channels (immediate).
    fn write(
        &mut self,
        analog: &[u32],
        digital: &[u32],
        other: &[u32],
        analog_in: &[f64],
        digital_in: &[bool],
        other_in: &[f64],
    ) -> Result<(), CallError>;
    /// `hil_task_create_reader`, then `hil_task_set_buffer_overflow_mode`.
    fn create_reader(
        &mut self,
        samples_in_buffer: u32,
        analog: &[u32],
        encoder: &[u32],
        other: &[u32],
        overflow_mode: i32,
    ) -> Result<(), CallError>;
    /// `hil_task_start` on the board's clock, until stopped.
    fn start_task(&mut self, frequency_hz: f64) -> Result<(), CallError>;
    /// `hil_task_stop` for another thread, once the task exists.
    fn task_stopper(&mut self) -> Option<TaskStopper>;
    /// `hil_task_read` of one sample (blocks until it is there).
    fn task_read(
        &mut self,
        analog_out: &mut [f64],
        encoder_out: &mut [i32],
        other_out: &mut [f64],
    ) -> Result<(), CallError>;
    /// `hil_task_get_buffer_overflows`.
    fn buffer_overflows(&mut self) -> Result<u64, CallError>;
    /// `hil_watchdog_set_analog_expiration_state`: 0 V on `channels`.
    fn expire_analog_at_zero(&mut self, channels: &[u32]) -> Result<(), CallError>;
    /// `hil_watchdog_set_digital_expiration_state`: `DIGITAL_STATE_LOW` on `channels`.
    fn expire_digital_low(&mut self, channels: &[u32]) -> Result<(), CallError>;
    /// `hil_watchdog_set_other_expiration_state`.
    fn expire_other(&mut self, channels: &[u32], values: &[f64]) -> Result<(), CallError>;
    /// `hil_watchdog_start`.
    fn start_watchdog(&mut self, timeout_s: f64) -> Result<(), CallError>;
    /// `hil_watchdog_reload`: whether it was reloaded (false: it had expired).
    fn reload_watchdog(&mut self) -> Result<bool, CallError>;
    /// `hil_watchdog_stop` (which does not clear an expiry).
    fn stop_watchdog(&mut self) -> Result<(), CallError>;
    /// `hil_task_stop` (nothing without a task).
    fn stop_task(&mut self) -> Result<(), CallError>;
    /// `hil_task_delete` (nothing without a task).
    fn delete_task(&mut self) -> Result<(), CallError>;
}

/// The channels read each sample, in the order [`Reading::from_buffers`] takes them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadChannels {
    /// Analog inputs: the motor currents.
    pub analog: [u32; 2],
    /// Encoders: pitch, yaw.
    pub encoder: [u32; 2],
    /// Other inputs: tachometers pitch, yaw, then the gyro x, y, z.
    pub other: [u32; 5],
}

impl ReadChannels {
    /// From the channel map.
    pub fn new(c: &Channels) -> ReadChannels {
        ReadChannels {
            analog: c.motor_currents,
            encoder: c.encoders,
            other: [
                c.tachometers[0],
                c.tachometers[1],
                c.gyro[0],
                c.gyro[1],
                c.gyro[2],
            ],
        }
    }
}

/// One board sample, as read.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reading {
    /// Encoder counts `[pitch, yaw]`, as the board counts them.
    pub encoders: [i32; 2],
    /// Motor currents `[motor 0, motor 1]` (A).
    pub currents: [f64; 2],
    /// Encoder velocities `[pitch, yaw]` (counts/s).
    pub tachometers: [f64; 2],
    /// The gyro `[x, y, z]` (rad/s).
    pub gyro: [f64; 3],
}

impl Reading {
    /// From the buffers of one read of [`ReadChannels`].
    pub fn from_buffers(analog: &[f64; 2], encoder: &[i32; 2], other: &[f64; 5]) -> Reading {
        Reading {
            encoders: *encoder,
            currents: *analog,
            tachometers: [other[0], other[1]],
            gyro: [other[2], other[3], other[4]],
        }
    }
}

/// What to write after a reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outputs {
    /// Motor voltages `[motor 0, motor 1]` (V).
    pub volts: [f64; 2],
    /// Amplifier enables `[motor 0, motor 1]`.
    pub enable: [bool; 2],
    /// The LED `[red, green, blue]`.
    pub led: [f64; 3],
}

impl Outputs {
    /// 0 V, amplifiers off, the LED given.
    pub fn off(led: [f64; 3]) -> Outputs {
        Outputs {
            volts: [0.0; 2],
            enable: [false; 2],
            led,
        }
    }

    /// Whether both amplifiers are off at 0 V.
    pub fn is_off(&self) -> bool {
        self.volts == [0.0; 2] && self.enable == [false; 2]
    }
}

/// What a HIL board reads beyond the angles, for the last sample delivered.
pub type HilExtras = crate::rig::link::BoardReadings;

/// The largest motor voltage written (V): the vendor's limit for the Aero 2's amplifiers.
pub const MAX_VOLTS: f64 = 15.0;

pub use crate::rig::link::thread_port::HeldCommand;

/// What the port has counted.
#[derive(Debug, Clone, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct HilCounters {
    /// Board samples read.
    pub samples: u64,
    /// Samples read too late to act on (stale in the buffer, or past the host's
    /// deadline); not delivered.
    pub late_samples: u64,
    /// Board buffer overflows (`hil_task_get_buffer_overflows`): samples the board lost.
    pub overflows: u64,
    /// Encoder steps too large for the time since the last sample.
    pub encoder_jumps: u64,
    /// Samples with a motor current above `link.max_current_a`.
    pub overcurrent: u64,
    /// Times the board's watchdog was found expired.
    pub watchdog_expired: u64,
    /// Faults raised (each reported once as a `Fault`).
    pub faults: u64,
    /// Samples dropped because the daemon did not take them.
    pub samples_dropped: u64,
    /// Failed calls by `call code` (e.g. `hil_task_read -1073`).
    pub errors: BTreeMap<String, u64>,
    /// The largest motor currents seen `[pitch motor, yaw motor]` (A, absolute).
    pub max_current_a: [f64; 2],
}

impl HilCounters {
    /// Over two ports (before and after a reconnection): counts add up, maxima are the
    /// larger.
    pub fn combine(mut self, o: &HilCounters) -> HilCounters {
        self.samples += o.samples;
        self.late_samples += o.late_samples;
        self.overflows += o.overflows;
        self.encoder_jumps += o.encoder_jumps;
        self.overcurrent += o.overcurrent;
        self.watchdog_expired += o.watchdog_expired;
        self.faults += o.faults;
        self.samples_dropped += o.samples_dropped;
        for (k, v) in &o.errors {
            *self.errors.entry(k.clone()).or_default() += v;
        }
        for i in 0..2 {
            self.max_current_a[i] = self.max_current_a[i].max(o.max_current_a[i]);
        }
        self
    }
}

/// Kinds of fault, each reported once per episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Encoder = 0,
    Current = 1,
    Deadlines = 2,
    Watchdog = 3,
    NotANumber = 4,
}

/// Kinds of fault.
const KINDS: usize = 5;

/// How a sample arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// The board sample's number since the task started (board clock), or the host
    /// tick (host clock): lost samples are gaps.
    pub index: u64,
    /// Too late to act on: counted, not delivered, the outputs held.
    pub stale: bool,
}

/// Judges on the board's clock whether a sample waited in the buffer: its arrival on the
/// host clock against the board's schedule. The schedule's origin is the earliest
/// arrival seen, let rise by a hundredth of a period per sample so that a board clock
/// slower than the host's (by up to 1 %) is followed rather than judged late.
#[derive(Debug, Clone, Copy)]
pub struct BoardPacer {
    period_ns: i64,
    origin: Option<i64>,
}

impl BoardPacer {
    /// For samples every `period_ns`.
    pub fn new(period_ns: i64) -> BoardPacer {
        BoardPacer {
            period_ns,
            origin: None,
        }
    }

    /// Whether sample `index`, read at `at_ns` (host clock), had waited more than a
    /// period in the buffer.
    pub fn stale(&mut self, index: u64, at_ns: i64) -> bool {
        let offset = at_ns - index as i64 * self.period_ns;
        let origin = match self.origin {
            Some(o) => (o + self.period_ns / 100).min(offset),
            None => offset,
        };
        self.origin = Some(origin);
        offset - origin > self.period_ns
    }
}

/// The port's state between board calls.
#[derive(Debug)]
pub struct Session {
    settings: HilSettings,
    rate_hz: f64,
    period_ns: i64,
    max_missed: u32,
    held: HeldCommand,
    hello: bool,
    streaming: bool,
    /// The last delivered sample's index and counts `[pitch, yaw]`.
    last: Option<(u64, [i32; 2])>,
    active: [bool; KINDS],
    /// Per kind: how much the log has been told since the amplifiers were last enabled.
    logged: [Logged; KINDS],
    /// Amplifiers held off since a fault, until a disabled command newer than this
    /// generation arrives.
    latched_at: Option<u64>,
    red: bool,
    missed_in_row: u32,
    outputs: Outputs,
    counters: HilCounters,
    extras: HilExtras,
    out: Vec<Received>,
    /// Faults to log (the thread logs; the session has no I/O).
    log: Vec<String>,
}

impl Session {
    /// A session at `rate_hz`, failing safe after `max_missed` late samples in a row.
    pub fn new(settings: HilSettings, rate_hz: f64, max_missed: u32) -> Session {
        Session {
            settings,
            rate_hz,
            period_ns: (1e9 / rate_hz).round() as i64,
            max_missed,
            held: HeldCommand::default(),
            hello: false,
            streaming: false,
            last: None,
            active: [false; KINDS],
            logged: [Logged::Nothing; KINDS],
            latched_at: None,
            red: false,
            missed_in_row: 0,
            outputs: Outputs::off(led::AMBER),
            counters: HilCounters::default(),
            extras: HilExtras::default(),
            out: Vec::with_capacity(8),
            log: Vec::new(),
        }
    }

    /// The sample period (ns).
    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }

    /// The settings.
    pub fn settings(&self) -> &HilSettings {
        &self.settings
    }

    /// The counters.
    pub fn counters(&self) -> &HilCounters {
        &self.counters
    }

    /// The daemon said `Hello`.
    pub fn on_hello(&mut self) {
        self.hello = true;
    }

    /// The daemon's latest command.
    pub fn on_command(&mut self, held: HeldCommand) {
        self.held = held;
    }

    /// The axes' rates `[pitch, yaw]` (rad/s, signed as the angles) from the
    /// tachometers' counts/s.
    pub fn axis_rates(&self, tachometers: [f64; 2]) -> [f64; 2] {
        let axes = self.settings.axes;
        let cpr = [axes.pitch_cpr, axes.yaw_cpr];
        let signs = axes.signs();
        [0, 1].map(|a| {
            tachometers[a] * f64::from(signs[a]) * std::f64::consts::TAU / f64::from(cpr[a])
        })
    }

    /// Whether the beam is still enough to zero the encoders at ([`STILL_RAD_S`]).
    pub fn still(&self, r: &Reading) -> bool {
        self.axis_rates(r.tachometers)
            .iter()
            .all(|w| w.abs() <= STILL_RAD_S)
    }

    /// A failed call: counted by call and code.
    pub fn on_error(&mut self, e: &CallError) {
        *self
            .counters
            .errors
            .entry(format!("{} {}", e.call.name(), e.code))
            .or_default() += 1;
    }

    /// Board samples lost since the last look (the overflow counter's growth).
    pub fn on_overflows(&mut self, lost: u64) {
        if lost > 0 {
            self.counters.overflows += lost;
            self.missed(lost.min(u64::from(u32::MAX)) as u32);
        }
    }

    /// The watchdog's reload: `false` means it had expired (the board switched the
    /// motors off itself).
    pub fn on_watchdog(&mut self, reloaded: bool) {
        if reloaded {
            self.clear(Kind::Watchdog);
        } else {
            self.counters.watchdog_expired += 1;
            self.raise(
                Kind::Watchdog,
                FAULT_WATCHDOG,
                0,
                "the board's watchdog expired (the port did not reload it within \
                 link.hil.watchdog_ms): the board set 0 V and the amplifiers off itself; \
                 cleared, and armed again at the next arm"
                    .into(),
            );
        }
    }

    /// A sample read: what the daemon hears (see [`Session::drain`]) and what to write.
    pub fn on_sample(&mut self, r: &Reading, t: Timing) -> Outputs {
        self.counters.samples += 1;
        let axes = self.settings.axes;
        let [pm, ym] = axes.motor_of_axis();
        let currents = [r.currents[pm], r.currents[ym]];
        for (max, c) in self.counters.max_current_a.iter_mut().zip(currents) {
            *max = max.max(c.abs());
        }
        if self.hello {
            self.hello = false;
            self.streaming = true;
            self.emit(Message::Info(DeviceInfo {
                version: PROTOCOL_VERSION,
                pitch_counts_per_rev: axes.pitch_cpr,
                yaw_counts_per_rev: axes.yaw_cpr,
                sample_rate_hz: self.rate_hz.round().clamp(1.0, f64::from(u16::MAX)) as u16,
                device_id: 0x4849_4C00,
                has_gyro: false,
            }));
        }
        if t.stale {
            self.counters.late_samples += 1;
            self.missed(1);
            return self.outputs;
        }
        self.missed_in_row = 0;
        self.clear(Kind::Deadlines);
        if !self.streaming {
            self.outputs = self.next_outputs();
            return self.outputs;
        }
        self.check_encoders(r.encoders, t.index);
        self.check_numbers(r);
        self.check_current(currents);
        let signed = |axis: usize| {
            (i64::from(r.encoders[axis]) * i64::from(axes.signs()[axis]))
                .clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
        };
        self.outputs = self.next_outputs();
        let enabled = self.outputs.enable.iter().any(|&e| e);
        let period_us = self.period_ns as u64 / 1000;
        self.extras = HilExtras {
            motor_current_a: currents,
            axis_rate_rad_s: self.axis_rates(r.tachometers),
            gyro_rad_s: r.gyro,
        };
        self.emit_with(
            Message::Sample(SensorSample {
                seq: t.index as u32,
                timestamp_us: t.index.wrapping_mul(period_us) as u32,
                pitch_counts: signed(0),
                yaw_counts: signed(1),
                gyro: None,
                status: Status::empty()
                    .with(Status::MOTORS_ENABLED, enabled)
                    .with(Status::FAULT, self.latched_at.is_some()),
            }),
            SampleExtras {
                board: Some(self.extras),
                ..SampleExtras::default()
            },
        );
        self.outputs
    }

    /// The readings of the last sample delivered that our messages have no field for.
    pub fn extras(&self) -> HilExtras {
        self.extras
    }

    /// What the daemon hears, in order, since the last call.
    pub fn drain(&mut self) -> std::vec::Drain<'_, Received> {
        self.out.drain(..)
    }

    /// Fault reasons to log, since the last call.
    pub fn drain_log(&mut self) -> std::vec::Drain<'_, String> {
        self.log.drain(..)
    }

    /// What to write on the way out: 0 V, amplifiers off, red.
    pub fn final_outputs() -> Outputs {
        Outputs::off(led::RED)
    }

    fn missed(&mut self, n: u32) {
        self.missed_in_row = self.missed_in_row.saturating_add(n);
        if self.streaming && self.missed_in_row >= self.max_missed {
            let n = self.missed_in_row;
            let why = format!(
                "{n} board samples in a row late or lost at {} Hz (link.max_missed_deadlines = {})",
                self.rate_hz, self.max_missed
            );
            self.raise(Kind::Deadlines, FAULT_DEADLINES, n, why);
            self.outputs = self.next_outputs();
        }
    }

    fn check_encoders(&mut self, counts: [i32; 2], index: u64) {
        let last = self.last.replace((index, counts));
        let Some((at, before)) = last else {
            self.clear(Kind::Encoder);
            return;
        };
        let periods = index.saturating_sub(at).max(1) as f64;
        let max = self
            .settings
            .axes
            .max_step_counts(periods * self.period_ns as f64 * 1e-9);
        for axis in 0..2 {
            let step = i64::from(counts[axis]) - i64::from(before[axis]);
            if step.abs() > i64::from(max[axis]) {
                self.counters.encoder_jumps += 1;
                let name = ["pitch", "yaw"][axis];
                let why = format!(
                    "{name} encoder stepped {step} counts in {periods} samples (at most {} possible)",
                    max[axis]
                );
                self.raise(Kind::Encoder, FaultCode::ENCODER, axis as u32, why);
                return;
            }
        }
        self.clear(Kind::Encoder);
    }

    /// A reading that is not a number can hide anything (a NaN current passes every
    /// limit): a fault, whatever the limits.
    fn check_numbers(&mut self, r: &Reading) {
        let groups = [
            ("motor current", &r.currents[..]),
            ("tachometer", &r.tachometers[..]),
            ("gyro", &r.gyro[..]),
        ];
        let bad = groups
            .iter()
            .enumerate()
            .find(|(_, (_, v))| v.iter().any(|x| !x.is_finite()));
        match bad {
            Some((i, (what, values))) => {
                let why = format!("the board read a {what} that is not a number ({values:?})");
                self.raise(Kind::NotANumber, FAULT_NOT_A_NUMBER, i as u32, why);
            }
            None => self.clear(Kind::NotANumber),
        }
    }

    fn check_current(&mut self, currents: [f64; 2]) {
        let Some(max) = self.settings.max_current_a else {
            return;
        };
        let motor = usize::from(currents[1].abs() > currents[0].abs());
        let i = currents[motor].abs();
        if i > max {
            self.counters.overcurrent += 1;
            let why = format!(
                "motor {motor} current {:+.2} A, beyond link.max_current_a = {max} A",
                currents[motor]
            );
            self.raise(
                Kind::Current,
                FaultCode::OVERCURRENT,
                (i * 1000.0) as u32,
                why,
            );
        } else {
            self.clear(Kind::Current);
        }
    }

    fn next_outputs(&mut self) -> Outputs {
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
            self.logged = [Logged::Nothing; KINDS];
        }
        if !enabled {
            return Outputs::off(if self.red { led::RED } else { led::AMBER });
        }
        let volts = [held.pitch_mv, held.yaw_mv]
            .map(|mv| (f64::from(mv) / 1000.0).clamp(-MAX_VOLTS, MAX_VOLTS));
        Outputs {
            volts: self.settings.axes.motor_volts(volts),
            enable: [true; 2],
            led: led::GREEN,
        }
    }

    fn raise(&mut self, kind: Kind, code: FaultCode, detail: u32, why: String) {
        self.latched_at = Some(self.held.count);
        self.red = true;
        if std::mem::replace(&mut self.active[kind as usize], true) {
            return;
        }
        self.counters.faults += 1;
        if let Some(line) = self.logged[kind as usize].line(why, "HIL") {
            self.log.push(line);
        }
        self.emit(Message::Fault(Fault { code, detail }));
    }

    fn clear(&mut self, kind: Kind) {
        self.active[kind as usize] = false;
    }

    fn emit(&mut self, msg: Message) {
        self.emit_with(msg, SampleExtras::default());
    }

    fn emit_with(&mut self, msg: Message, extras: SampleExtras) {
        self.out.push(Received { msg, extras });
    }

    /// A message the daemon did not take (its queue full).
    pub fn dropped(&mut self) {
        self.counters.samples_dropped += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::link::hil::config::{AERO2_CARD, HilConfig};

    fn session(cfg: HilConfig) -> Session {
        session_limited(cfg, None)
    }

    /// With `link.max_current_a`, which the daemon's config sets in the settings.
    fn session_limited(cfg: HilConfig, max_current_a: Option<f64>) -> Session {
        let settings = HilSettings {
            max_current_a,
            ..cfg.settings(AERO2_CARD, "0").unwrap()
        };
        Session::new(settings, 500.0, 3)
    }

    fn at(index: u64) -> Timing {
        Timing {
            index,
            stale: false,
        }
    }

    fn msgs(s: &mut Session) -> Vec<Message> {
        s.drain().map(|r| r.msg).collect()
    }

    /// Hello → Info; then samples.
    fn streaming(cfg: HilConfig) -> Session {
        streaming_limited(cfg, None)
    }

    fn streaming_limited(cfg: HilConfig, max_current_a: Option<f64>) -> Session {
        let mut s = session_limited(cfg, max_current_a);
        s.on_hello();
        s.on_sample(&Reading::default(), at(0));
        let m = msgs(&mut s);
        assert!(
            matches!(m[0], Message::Info(i) if i.pitch_counts_per_rev == 2880 && i.sample_rate_hz == 500),
            "{m:?}"
        );
        s
    }

    fn command(s: &mut Session, count: u64, pitch_mv: i16, yaw_mv: i16, enable: bool) {
        s.on_command(HeldCommand {
            count,
            pitch_mv,
            yaw_mv,
            enable,
        });
    }

    #[test]
    fn commands_go_to_their_motors_with_signs_and_the_led_follows() {
        let mut s = streaming(HilConfig {
            pitch_motor: Some(1),
            yaw_sign: Some(-1),
            ..HilConfig::default()
        });
        let out = s.on_sample(&Reading::default(), at(1));
        assert_eq!(out, Outputs::off(led::AMBER));
        msgs(&mut s);
        command(&mut s, 1, 2000, 20_000, true);
        let r = Reading {
            encoders: [10, 20],
            currents: [0.5, -1.5],
            tachometers: [2880.0, 4096.0],
            gyro: [0.1, 0.2, 0.3],
        };
        let out = s.on_sample(&r, at(2));
        // Pitch on motor 1; yaw (clamped to 15 V) on motor 0, flipped.
        assert_eq!(out.volts, [-15.0, 2.0]);
        assert_eq!((out.enable, out.led), ([true; 2], led::GREEN));
        let got = s.drain().next().unwrap();
        let Message::Sample(sample) = got.msg else {
            panic!("{got:?}")
        };
        assert_eq!(
            (sample.seq, sample.pitch_counts, sample.yaw_counts),
            (2, 10, -20)
        );
        assert!(sample.status.contains(Status::MOTORS_ENABLED));
        // Currents by axis: pitch is motor 1's.
        let extras = s.extras();
        assert_eq!(extras.motor_current_a, [-1.5, 0.5]);
        let [p, y] = extras.axis_rate_rad_s;
        assert!(
            (p - std::f64::consts::TAU).abs() < 1e-9 && (y + std::f64::consts::TAU).abs() < 1e-9
        );
        assert_eq!(extras.gyro_rad_s, [0.1, 0.2, 0.3]);
        assert_eq!(s.counters().max_current_a, [1.5, 0.5]);
    }

    #[test]
    fn a_fault_holds_the_amplifiers_off_until_a_disabled_command() {
        let mut s = streaming_limited(HilConfig::default(), Some(2.0));
        command(&mut s, 1, 1000, 1000, true);
        assert!(s.on_sample(&Reading::default(), at(1)).enable[0]);
        let hot = Reading {
            currents: [2.5, 0.0],
            ..Reading::default()
        };
        s.on_sample(&hot, at(2));
        assert!(
            msgs(&mut s)
                .iter()
                .any(|m| matches!(m, Message::Fault(f) if f.code == FaultCode::OVERCURRENT))
        );
        assert_eq!(s.counters().overcurrent, 1);
        // Reported once, held off while the command stays enabled.
        let out = s.on_sample(&Reading::default(), at(3));
        assert_eq!(out, Outputs::off(led::RED));
        assert_eq!(s.counters().faults, 1);
        assert_eq!(s.drain_log().count(), 1);
        command(&mut s, 2, 0, 0, false);
        s.on_sample(&Reading::default(), at(4));
        command(&mut s, 3, 1000, 1000, true);
        assert_eq!(s.on_sample(&Reading::default(), at(5)).led, led::GREEN);
    }

    #[test]
    fn a_fault_that_repeats_while_held_off_is_logged_twice_then_only_counted() {
        let mut s = streaming_limited(HilConfig::default(), Some(2.0));
        let hot = Reading {
            currents: [2.5, 0.0],
            ..Reading::default()
        };
        command(&mut s, 1, 1000, 1000, true);
        s.on_sample(&Reading::default(), at(1));
        // A failsafe's disabled commands: the fault clears and comes back, four times.
        for i in 0..4 {
            s.on_sample(&hot, at(2 + 3 * i));
            command(&mut s, 2 + i, 0, 0, false);
            s.on_sample(&Reading::default(), at(3 + 3 * i));
            s.on_sample(&Reading::default(), at(4 + 3 * i));
        }
        assert_eq!(s.counters().faults, 4, "each one counted");
        let lines: Vec<String> = s.drain_log().collect();
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(
            lines[1].contains("again") && lines[1].contains("HIL summary"),
            "{lines:?}"
        );
        // Enabled again, the next one is said in full.
        command(&mut s, 10, 1000, 1000, true);
        s.on_sample(&Reading::default(), at(20));
        s.on_sample(&hot, at(21));
        let lines: Vec<String> = s.drain_log().collect();
        assert!(lines.len() == 1 && !lines[0].contains("again"), "{lines:?}");
    }

    #[test]
    fn encoder_steps_are_judged_over_the_samples_between() {
        let mut s = streaming(HilConfig::default());
        // 50 rad/s at 500 Hz: 45.8 pitch counts per sample (+2 slack).
        s.on_sample(&Reading::default(), at(1));
        s.on_sample(
            &Reading {
                encoders: [47, 0],
                ..Reading::default()
            },
            at(2),
        );
        assert_eq!(s.counters().encoder_jumps, 0);
        // Ten samples lost: ten times as far is fine.
        s.on_sample(
            &Reading {
                encoders: [47 + 400, 0],
                ..Reading::default()
            },
            at(12),
        );
        assert_eq!(s.counters().encoder_jumps, 0);
        s.on_sample(
            &Reading {
                encoders: [47 + 400 + 60, 0],
                ..Reading::default()
            },
            at(13),
        );
        assert_eq!(s.counters().encoder_jumps, 1);
    }

    #[test]
    fn late_samples_are_not_delivered_and_too_many_fail_safe() {
        let mut s = streaming(HilConfig::default());
        command(&mut s, 1, 1000, 0, true);
        let on = s.on_sample(&Reading::default(), at(1));
        msgs(&mut s);
        let stale = |index| Timing { index, stale: true };
        // Held outputs, nothing delivered.
        assert_eq!(s.on_sample(&Reading::default(), stale(2)), on);
        assert!(msgs(&mut s).is_empty());
        s.on_overflows(1);
        assert_eq!(s.counters().overflows, 1);
        // The third in a row (max 3) is a fault: amplifiers off now.
        let out = s.on_sample(&Reading::default(), stale(3));
        assert!(out.is_off(), "{out:?}");
        assert!(matches!(msgs(&mut s)[..], [Message::Fault(f)] if f.code == FAULT_DEADLINES));
        assert_eq!(s.counters().late_samples, 2);
    }

    #[test]
    fn an_expired_watchdog_is_a_fault() {
        let mut s = streaming(HilConfig::default());
        s.on_watchdog(true);
        s.on_watchdog(false);
        s.on_watchdog(false);
        assert_eq!(s.counters().watchdog_expired, 2);
        assert_eq!(s.counters().faults, 1);
        assert!(matches!(msgs(&mut s)[..], [Message::Fault(f)] if f.code == FaultCode::WATCHDOG));
    }

    #[test]
    fn the_pacer_flags_samples_that_waited_and_follows_a_slow_board() {
        let period = 2_000_000;
        let mut p = BoardPacer::new(period);
        // On time, a little jitter.
        assert!(!p.stale(0, 1_000_000));
        assert!(!p.stale(1, 3_100_000));
        // The host stalled 10 ms: samples 2..6 come out at once, the first ones waited.
        let flagged: Vec<bool> = (2..8).map(|k| p.stale(k, 17_000_000)).collect();
        assert_eq!(flagged, [true, true, true, true, true, false]);
        // A board 0.5 % slower than the host is followed, not judged late.
        let mut p = BoardPacer::new(period);
        let late = (0..10_000u64)
            .filter(|&k| p.stale(k, (k as f64 * period as f64 * 1.005) as i64))
            .count();
        assert_eq!(late, 0);
    }

    #[test]
    fn errors_name_the_call_and_explain_a_board_already_open() {
        let e = CallError {
            call: HilCall::Open,
            code: -1073,
            text: Some("The board is already open".into()),
        };
        let msg = e.to_string();
        assert!(
            msg.starts_with(
                "hil_open returned -1073 (The board is already open): QERR_BOARD_ALREADY_OPEN"
            ),
            "{msg}"
        );
        assert!(msg.contains("/dev/shm"), "{msg}");
        let mut s = session(HilConfig::default());
        s.on_error(&e);
        s.on_error(&e);
        assert_eq!(s.counters().errors.get("hil_open -1073"), Some(&2));
        let other = CallError {
            call: HilCall::TaskRead,
            code: -15,
            text: None,
        };
        assert_eq!(other.to_string(), "hil_task_read returned -15");
    }

    #[test]
    fn a_reading_that_is_not_a_number_fails_safe_whatever_the_limits() {
        for limit in [Some(2.0), None] {
            let mut s = streaming_limited(HilConfig::default(), limit);
            command(&mut s, 1, 1000, 1000, true);
            assert!(s.on_sample(&Reading::default(), at(1)).enable[0]);
            msgs(&mut s);
            let nan = Reading {
                currents: [f64::NAN, 0.0],
                ..Reading::default()
            };
            let out = s.on_sample(&nan, at(2));
            assert!(out.is_off(), "{out:?}");
            assert!(msgs(&mut s).iter().any(
                |m| matches!(m, Message::Fault(f) if f.code == FAULT_NOT_A_NUMBER && f.detail == 0)
            ));
            let line = s.drain_log().next().unwrap();
            assert!(
                line.contains("motor current that is not a number"),
                "{line}"
            );
            assert_eq!(s.counters().max_current_a, [0.0, 0.0]);
        }
        // A gyro too.
        let mut s = streaming(HilConfig::default());
        let r = Reading {
            gyro: [0.0, f64::INFINITY, 0.0],
            ..Reading::default()
        };
        s.on_sample(&r, at(1));
        assert!(msgs(&mut s).iter().any(
            |m| matches!(m, Message::Fault(f) if f.code == FAULT_NOT_A_NUMBER && f.detail == 2)
        ));
    }

    #[test]
    fn a_second_hello_is_answered_and_keeps_the_counts() {
        let mut s = streaming(HilConfig::default());
        let r = Reading {
            encoders: [123, -4567],
            ..Reading::default()
        };
        s.on_sample(&r, at(1));
        msgs(&mut s);
        s.on_hello();
        s.on_sample(&r, at(2));
        let m = msgs(&mut s);
        assert!(matches!(m[0], Message::Info(_)), "{m:?}");
        assert!(
            matches!(m[1], Message::Sample(x) if x.pitch_counts == 123 && x.yaw_counts == -4567),
            "{m:?}"
        );
    }

    #[test]
    fn the_beam_is_still_when_both_tachometers_are_near_zero() {
        let s = session(HilConfig::default());
        // 2880 counts/rev: 0.02 rad/s is 9.2 counts/s.
        let at_rest = Reading {
            tachometers: [9.0, -13.0],
            ..Reading::default()
        };
        assert!(s.still(&at_rest));
        let swinging = Reading {
            tachometers: [10.0, 0.0],
            ..Reading::default()
        };
        assert!(!s.still(&swinging));
    }
}
