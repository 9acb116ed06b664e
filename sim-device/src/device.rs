//! The simulated rig on the wire: it speaks `rig::proto` like the rig's firmware would
//! (see `docs/protocol.md`, "Session, timing and timeouts").
//!
//! ```no_run
//! # async fn run() -> Result<(), aero_sim_device::device::DeviceError> {
//! use aero_bridge::rig::link::mem_pair;
//! use aero_sim_device::device::{DeviceConfig, serve};
//! let (host, device) = mem_pair();
//! let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
//! let rig = tokio::spawn(serve(DeviceConfig::default(), device, async {
//!     let _ = stopped.await;
//! }));
//! // … drive `host` …
//! # drop(host);
//! let _ = stop.send(());
//! let summary = rig.await.expect("device task")?;
//! println!("{summary}");
//! # Ok(()) }
//! ```
//!
//! # Clock
//! Free-running, the device's clock is a tokio interval of one period whose missed
//! ticks are made up in a burst: every period gets its physics step and its sample, so
//! the sample timestamps are exactly `seq · period` (per boot) and device time keeps up
//! with wall-clock time on average, as a crystal would. A command is applied from the
//! next period boundary (the physics advances in whole periods), so over the wire the
//! loop has at least one period of transport delay, as with real hardware.
//!
//! In lockstep the device has no clock: after the handshake it sends one sample, and
//! each command that answers the latest sample applies its voltages, advances the
//! physics by exactly one period and sends the next sample. Commands answering an older
//! sample are stale and ignored, so a duplicated answer cannot advance time twice. The
//! stream is a pure function of the commands and the seed: bit-identical between runs.
//!
//! # Watchdog
//! Free-running: once a session has had its first command, if no valid command has
//! taken effect for `watchdog_ms` of device time, the outputs go to 0 V, WATCHDOG is set,
//! a trip is counted and `Fault WATCHDOG` is sent once; the next command with `enable`
//! clears it. The trip is measured from the period boundary at which the last command
//! took effect: the first sample with WATCHDOG is `watchdog_ms` (rounded up to whole
//! periods) after the first sample that reflected the last command.
//!
//! Lockstep: the watchdog runs in simulated time, which stands still while the host is
//! silent, so it never trips (nothing moves while nobody commands: the rig is safe by
//! construction). Instead, when no command arrives for `watchdog_ms` of wall-clock time,
//! the device sends its latest sample again (same `seq`), so that a lost frame (or an
//! injected fault) does not deadlock the loop.

use std::collections::VecDeque;
use std::future::Future;
use std::time::Duration;

use aero_bridge::rig::link::{Link, LinkError};
use aero_bridge::rig::proto::{
    DeviceInfo, Fault, FaultCode, Heartbeat, Hello, Message, PROTOCOL_VERSION, SensorSample,
    Status, VoltageCommand, decode_frame, encode_frame_into, serial::MAX_WIRE_LEN,
};
use rand::SeedableRng;
use rand::rngs::StdRng;
use tokio::time::{Instant, MissedTickBehavior};
use tracing::{debug, info, warn};

use crate::effects::{Effects, Plant};
use crate::faults::{FaultConfig, FaultInjector, RxFate, TxFate, flip_bit_in_frame, frame_body};
use crate::physics::RigParams;
use crate::sensors::Sensors;
use crate::wire::{Sent, Wire, WireCounters};

/// Highest sample rate accepted (Hz). The timer has 1 ms resolution; above 1 kHz the
/// device still keeps its rate on average, in bursts.
pub const MAX_RATE_HZ: f64 = 10_000.0;
/// The longest command watchdog accepted (ms): a minute without commands is a dead host.
pub const MAX_WATCHDOG_MS: u64 = 60_000;

/// Heartbeats per second (docs/protocol.md).
pub const HEARTBEAT_HZ: f64 = 10.0;

/// How the simulated rig behaves. `DeviceConfig::default()` is an AERO 2 at 1 kHz with
/// the paper's parameters, no extra effects and no faults.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceConfig {
    /// Samples per second (Hz). Default 1000.
    pub rate_hz: f64,
    /// Command watchdog (ms). Default 50.
    pub watchdog_ms: u64,
    /// One period per command instead of a clock (see the module docs).
    pub lockstep: bool,
    /// Seeds the sensor noise and the fault injection.
    pub seed: u64,
    /// The true physical parameters.
    pub truth: RigParams,
    /// Extra physics and sensor effects (all off by default).
    pub effects: Effects,
    /// Faults to inject (none by default).
    pub faults: FaultConfig,
    /// Reported in `DeviceInfo`.
    pub device_id: u32,
    /// Pitch encoder resolution, used when `effects.quantize` is on. Default 2880.
    pub pitch_counts_per_rev: u32,
    /// Yaw encoder resolution, used when `effects.quantize` is on. Default 4096.
    pub yaw_counts_per_rev: u32,
}

impl Default for DeviceConfig {
    fn default() -> Self {
        DeviceConfig {
            rate_hz: 1000.0,
            watchdog_ms: 50,
            lockstep: false,
            seed: 0,
            truth: RigParams::default(),
            effects: Effects::default(),
            faults: FaultConfig::default(),
            device_id: 0xAE50_0001,
            pitch_counts_per_rev: 2880,
            yaw_counts_per_rev: 4096,
        }
    }
}

/// Why the device could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// A setting is unusable; names the setting.
    #[error("invalid device configuration: {0}")]
    Config(String),
    /// The link failed (not merely closed: a closed link ends `serve` normally).
    #[error(transparent)]
    Link(#[from] LinkError),
}

impl DeviceConfig {
    /// Checks every setting; `serve` refuses to start on a bad one.
    pub fn validate(&self) -> Result<(), DeviceError> {
        let bad = |msg: String| Err(DeviceError::Config(msg));
        if !(self.rate_hz.is_finite() && (1.0..=MAX_RATE_HZ).contains(&self.rate_hz)) {
            return bad(format!(
                "rate {} Hz must be between 1 and {MAX_RATE_HZ} Hz",
                self.rate_hz
            ));
        }
        if !(1..=MAX_WATCHDOG_MS).contains(&self.watchdog_ms) {
            return bad(format!(
                "watchdog {} ms must be between 1 and {MAX_WATCHDOG_MS} ms",
                self.watchdog_ms
            ));
        }
        if self.pitch_counts_per_rev == 0 || self.yaw_counts_per_rev == 0 {
            return bad("encoder counts per revolution must not be 0".into());
        }
        let p = &self.truth;
        let all = [
            ("i_p", p.i_p),
            ("i_y", p.i_y),
            ("l_cm", p.l_cm),
            ("m", p.m),
            ("g", p.g),
            ("k_pp", p.k_pp),
            ("k_yy", p.k_yy),
            ("k_yp", p.k_yp),
            ("k_py", p.k_py),
            ("d_vp", p.d_vp),
            ("d_vy", p.d_vy),
        ];
        if let Some((name, v)) = all.iter().find(|(_, v)| !v.is_finite()) {
            return bad(format!("truth parameter {name} = {v} is not a number"));
        }
        for (name, v) in [("i_p", p.i_p), ("i_y", p.i_y)] {
            if v <= 0.0 {
                return bad(format!("truth parameter {name} = {v} must be positive"));
            }
        }
        for (name, v) in [
            ("m", p.m),
            ("l_cm", p.l_cm),
            ("d_vp", p.d_vp),
            ("d_vy", p.d_vy),
        ] {
            if v < 0.0 {
                return bad(format!("truth parameter {name} = {v} must not be negative"));
            }
        }
        self.effects
            .validate()
            .map_err(|e| DeviceError::Config(e.to_string()))?;
        self.faults
            .validate()
            .map_err(|e| DeviceError::Config(e.to_string()))?;
        Ok(())
    }

    fn info(&self, sensors: &Sensors) -> DeviceInfo {
        let [pitch, yaw] = sensors.counts_per_rev();
        DeviceInfo {
            version: PROTOCOL_VERSION,
            pitch_counts_per_rev: pitch,
            yaw_counts_per_rev: yaw,
            sample_rate_hz: self.rate_hz.round() as u16,
            device_id: self.device_id,
            has_gyro: sensors.has_gyro(),
        }
    }
}

/// What the device did, for the log and for tests. Counters are totals over the run
/// (reboots included).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DeviceSummary {
    /// Frames received, good or bad.
    pub frames_in: u64,
    /// Frames put on the wire (damaged ones included).
    pub frames_out: u64,
    /// Received frames thrown away as bad (CRC, framing, malformed; injected
    /// corruption included).
    pub errors: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Samples sent (re-sends included).
    pub samples: u64,
    /// Voltage commands accepted.
    pub commands: u64,
    /// Lockstep: commands that did not answer the latest sample, ignored.
    pub stale_commands: u64,
    /// Messages ignored: commands outside a session, device-to-host messages.
    pub ignored: u64,
    /// Received frames dropped by injection.
    pub dropped_rx: u64,
    /// Frames not sent by injection (drops and stalls).
    pub dropped_tx: u64,
    /// Received frames corrupted by injection.
    pub corrupted_rx: u64,
    /// Frames corrupted by injection and put on the wire (on a bridge link, which can
    /// only send good frames, they are dropped instead and also counted in `dropped_tx`).
    pub corrupted_tx: u64,
    /// Frames not sent because nobody read the port in time (serial, pty).
    pub tx_overflows: u64,
    /// Reboots.
    pub reboots: u64,
    /// Lockstep: samples sent again because no command came.
    pub resends: u64,
    /// Sends that failed (logged; the device keeps running).
    pub send_errors: u64,
    /// Device time at the end (s).
    pub device_time_s: f64,
}

impl std::fmt::Display for DeviceSummary {
    /// One line of `key=value` pairs.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "frames_in={} frames_out={} errors={} watchdog_trips={} samples={} commands={} \
             stale_commands={} ignored={} dropped_rx={} dropped_tx={} corrupted_rx={} \
             corrupted_tx={} tx_overflows={} reboots={} resends={} send_errors={} device_time_s={:.3}",
            self.frames_in,
            self.frames_out,
            self.errors,
            self.watchdog_trips,
            self.samples,
            self.commands,
            self.stale_commands,
            self.ignored,
            self.dropped_rx,
            self.dropped_tx,
            self.corrupted_rx,
            self.corrupted_tx,
            self.tx_overflows,
            self.reboots,
            self.resends,
            self.send_errors,
            self.device_time_s,
        )
    }
}

/// Serves the simulated rig on the device end of a bridge [`Link`] (e.g. the second
/// half of `mem_pair()`) until the link closes (`Ok`) or `shutdown` completes (`Ok`).
///
/// A bridge link only sends good frames: injected transmit corruption becomes a lost
/// frame on it (counted in `corrupted_tx` all the same). Use [`serve_wire`] with a
/// [`Wire`] of this crate for real bit flips.
pub async fn serve(
    cfg: DeviceConfig,
    link: Link,
    shutdown: impl Future<Output = ()>,
) -> Result<DeviceSummary, DeviceError> {
    serve_wire(cfg, Wire::from(link), shutdown).await
}

/// As [`serve`], on any [`Wire`] (a bridge link, a serial port, a pty, UDP).
pub async fn serve_wire(
    cfg: DeviceConfig,
    mut wire: Wire,
    shutdown: impl Future<Output = ()>,
) -> Result<DeviceSummary, DeviceError> {
    cfg.validate()?;
    let mut dev = Device::new(cfg);
    let period = Duration::from_secs_f64(dev.dt);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(MissedTickBehavior::Burst);
    tokio::pin!(shutdown);
    info!(
        lockstep = dev.cfg.lockstep,
        rate_hz = dev.cfg.rate_hz,
        watchdog_ms = dev.cfg.watchdog_ms,
        "simulated rig up"
    );
    let far = Instant::now() + Duration::from_secs(86_400 * 365);
    let outcome = loop {
        let next_out = dev.out.front().map(|o| o.due);
        let resend_at = dev.resend_deadline();
        let event = tokio::select! {
            biased;
            () = &mut shutdown => Event::Stop,
            due = ticker.tick(), if !dev.cfg.lockstep => Event::Tick(due),
            () = tokio::time::sleep_until(next_out.unwrap_or(far)), if next_out.is_some() => Event::Flush,
            () = tokio::time::sleep_until(resend_at.unwrap_or(far)), if resend_at.is_some() => Event::Resend,
            r = wire.recv() => Event::Rx(r),
        };
        let now = Instant::now();
        match event {
            Event::Stop => break Ok(()),
            Event::Tick(due) => dev.on_tick(now, due, wire.counters()),
            Event::Flush => {}
            Event::Resend => dev.resend(now),
            Event::Rx(Ok(msg)) => dev.on_received(msg, now, wire.counters()),
            Event::Rx(Err(LinkError::Closed)) => {
                info!("the host closed the link");
                break Ok(());
            }
            Event::Rx(Err(e)) => break Err(e),
        }
        while dev.out.front().is_some_and(|o| o.due <= now) {
            let Some(o) = dev.out.pop_front() else { break };
            match wire.send(&o.msg, o.corrupt).await {
                Ok(Sent::Yes) => {
                    if let Message::Sample(_) = o.msg {
                        dev.summary.samples += 1;
                    }
                    if o.corrupt.is_some() {
                        dev.summary.corrupted_tx += 1;
                    }
                }
                Ok(Sent::CannotCorrupt) => {
                    dev.summary.corrupted_tx += 1;
                    dev.summary.dropped_tx += 1;
                }
                Ok(Sent::NoPeer) => {}
                Err(LinkError::Closed) => {
                    info!("the host closed the link");
                    break;
                }
                Err(e) => {
                    dev.summary.send_errors += 1;
                    warn!("send failed: {e}");
                }
            }
        }
    };
    let mut summary = dev.summary;
    let c = wire.counters();
    summary.frames_in = c.frames_in;
    summary.frames_out = c.frames_out;
    summary.errors = c.rx_errors + summary.corrupted_rx;
    summary.tx_overflows = c.tx_overflows;
    summary.device_time_s = dev.tick as f64 * dev.dt;
    info!("simulated rig down: {summary}");
    outcome.map(|()| summary).map_err(DeviceError::from)
}

enum Event {
    Stop,
    /// A period boundary, with the instant it was due.
    Tick(Instant),
    Flush,
    Resend,
    Rx(Result<Message, LinkError>),
}

struct Outgoing {
    due: Instant,
    msg: Message,
    corrupt: Option<u32>,
}

/// The device's state, apart from its wire: everything here is synchronous.
struct Device {
    cfg: DeviceConfig,
    plant: Plant,
    sensors: Sensors,
    noise: StdRng,
    faults: FaultInjector,
    dt: f64,
    /// Periods since start (device time; a reboot does not reset it).
    tick: u64,
    /// `tick` at the last boot: sequence numbers and timestamps count from here.
    boot_tick: u64,
    heartbeat_every: u64,
    watchdog_ticks: u64,
    session: bool,
    seq: u32,
    pending: Option<VoltageCommand>,
    /// Voltages of the last enabling command.
    held: [f64; 2],
    /// A command has taken effect in this session: the watchdog is armed.
    armed: bool,
    last_command_tick: u64,
    enabled: bool,
    tripped: bool,
    trips_since_boot: u8,
    rx_errors_at_boot: u64,
    /// The wire's receive errors as last seen.
    wire_rx_errors: u64,
    latest: Option<SensorSample>,
    last_sent_at: Instant,
    stall: Stall,
    rebooted: bool,
    out: VecDeque<Outgoing>,
    summary: DeviceSummary,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Stall {
    Before,
    /// Lockstep: since this wall-clock instant.
    Since(Instant),
    Over,
}

impl Device {
    fn new(cfg: DeviceConfig) -> Self {
        let dt = 1.0 / cfg.rate_hz;
        let sensors = Sensors::new(
            &cfg.effects,
            [cfg.pitch_counts_per_rev, cfg.yaw_counts_per_rev],
        );
        // Separate streams: turning a fault on must not change the sensor noise.
        let noise = StdRng::seed_from_u64(cfg.seed);
        let faults = FaultInjector::new(
            cfg.faults,
            StdRng::seed_from_u64(cfg.seed ^ 0x5eed_fa17_0000_0001),
        );
        Device {
            plant: Plant::new(cfg.truth, cfg.effects),
            sensors,
            noise,
            faults,
            dt,
            tick: 0,
            boot_tick: 0,
            heartbeat_every: ((cfg.rate_hz / HEARTBEAT_HZ).round() as u64).max(1),
            watchdog_ticks: ((cfg.watchdog_ms as f64 * 1e-3 * cfg.rate_hz) - 1e-9).ceil() as u64,
            session: false,
            seq: 0,
            pending: None,
            held: [0.0; 2],
            armed: false,
            last_command_tick: 0,
            enabled: false,
            tripped: false,
            trips_since_boot: 0,
            rx_errors_at_boot: 0,
            wire_rx_errors: 0,
            latest: None,
            last_sent_at: Instant::now(),
            stall: Stall::Before,
            rebooted: false,
            out: VecDeque::with_capacity(64),
            summary: DeviceSummary::default(),
            cfg,
        }
    }

    fn time_s(&self) -> f64 {
        self.tick as f64 * self.dt
    }

    fn since_boot(&self) -> u64 {
        self.tick - self.boot_tick
    }

    /// Free-running: one period has passed.
    fn on_tick(&mut self, now: Instant, due: Instant, wire: WireCounters) {
        self.wire_rx_errors = wire.rx_errors;
        self.advance(now);
        self.latch();
        // A tick more than half a watchdog late is the process catching up after
        // being descheduled: it sends those samples faster than any host can
        // answer, so they must not count against the host (hardware is never
        // descheduled). Shorter lateness keeps the watchdog exact in device time.
        let late = now.saturating_duration_since(due).as_secs_f64();
        let catching_up = late > 0.5e-3 * self.cfg.watchdog_ms as f64;
        if catching_up && self.armed && !self.tripped {
            self.last_command_tick = (self.last_command_tick + 1).min(self.tick);
        }
        self.check_watchdog(now);
        self.after_step(now);
    }

    fn advance(&mut self, now: Instant) {
        self.plant.step(self.dt);
        self.tick += 1;
        if let Some(at) = self.cfg.faults.reboot_at
            && !self.rebooted
            && self.time_s() >= at
        {
            self.reboot(now);
        }
    }

    fn after_step(&mut self, now: Instant) {
        if self.session {
            let sample = self.read_sample();
            self.emit(Message::Sample(sample), now);
        }
        if self.since_boot().is_multiple_of(self.heartbeat_every) {
            let hb = self.heartbeat();
            self.emit(Message::Heartbeat(hb), now);
        }
    }

    /// Takes the latest command into the outputs, from this period boundary on.
    fn latch(&mut self) {
        if let Some(cmd) = self.pending.take() {
            self.armed = true;
            self.last_command_tick = self.tick;
            if cmd.enable {
                if self.tripped {
                    info!("enabling command: watchdog cleared, motors on");
                }
                self.tripped = false;
                let (p, y) = cmd.volts();
                self.held = [p, y];
                self.enabled = true;
            } else {
                self.enabled = false;
            }
        }
        let v = if self.enabled && !self.tripped {
            self.held
        } else {
            [0.0; 2]
        };
        self.plant.set_voltage(v);
    }

    fn check_watchdog(&mut self, now: Instant) {
        if self.armed && !self.tripped && self.tick - self.last_command_tick >= self.watchdog_ticks
        {
            self.tripped = true;
            self.enabled = false;
            self.plant.set_voltage([0.0; 2]);
            self.summary.watchdog_trips += 1;
            self.trips_since_boot = self.trips_since_boot.wrapping_add(1);
            let ms = ((self.tick - self.last_command_tick) as f64 * self.dt * 1e3).round() as u32;
            warn!("watchdog: no command for {ms} ms, motors at 0 V");
            self.emit(
                Message::Fault(Fault {
                    code: FaultCode::WATCHDOG,
                    detail: ms,
                }),
                now,
            );
        }
    }

    fn status(&self) -> Status {
        // "Within a few counts" of the stop, at the real encoder's resolution.
        let tolerance = 2.0 * std::f64::consts::TAU / f64::from(self.cfg.pitch_counts_per_rev);
        Status::empty()
            .with(Status::MOTORS_ENABLED, self.enabled && !self.tripped)
            .with(Status::WATCHDOG_TRIPPED, self.tripped)
            .with(Status::PITCH_STOP, self.plant.at_pitch_stop(tolerance))
    }

    fn read_sample(&mut self) -> SensorSample {
        let r = self.sensors.read(&self.plant.rig.state, &mut self.noise);
        let sample = SensorSample {
            seq: self.seq,
            timestamp_us: ((self.since_boot() as f64 * self.dt * 1e6).round() as u64) as u32,
            pitch_counts: r.pitch_counts,
            yaw_counts: r.yaw_counts,
            gyro: r.gyro,
            status: self.status(),
        };
        self.seq = self.seq.wrapping_add(1);
        self.latest = Some(sample);
        sample
    }

    fn heartbeat(&self) -> Heartbeat {
        let rx_errors = self
            .rx_errors_total()
            .saturating_sub(self.rx_errors_at_boot);
        Heartbeat {
            uptime_ms: ((self.since_boot() as f64 * self.dt * 1e3).round() as u64) as u32,
            status: self.status(),
            watchdog_trips: self.trips_since_boot,
            rx_errors: rx_errors as u16,
        }
    }

    fn reboot(&mut self, now: Instant) {
        warn!(at_s = self.time_s(), "injected reboot");
        self.rebooted = true;
        self.summary.reboots += 1;
        self.boot_tick = self.tick;
        self.seq = 0;
        self.session = false;
        self.pending = None;
        self.armed = false;
        self.enabled = false;
        self.tripped = false;
        self.held = [0.0; 2];
        self.trips_since_boot = 0;
        self.latest = None;
        self.plant.set_voltage([0.0; 2]);
        self.sensors.rezero(&self.plant.rig.state);
        // Frames queued before the reboot die with it.
        self.out.clear();
        self.last_sent_at = now;
        self.rx_errors_at_boot = self.rx_errors_total();
    }

    fn rx_errors_total(&self) -> u64 {
        self.wire_rx_errors + self.summary.corrupted_rx
    }

    fn stalled(&mut self, now: Instant) -> bool {
        let Some(at) = self.cfg.faults.stall_at else {
            return false;
        };
        let length = self.cfg.faults.stall_for;
        if self.cfg.lockstep {
            match self.stall {
                Stall::Before if self.time_s() >= at => {
                    warn!(at_s = self.time_s(), "injected stall");
                    self.stall = Stall::Since(now);
                    true
                }
                Stall::Since(t) if now.duration_since(t).as_secs_f64() < length => true,
                Stall::Since(_) => {
                    info!("stall over");
                    self.stall = Stall::Over;
                    false
                }
                _ => false,
            }
        } else {
            let t = self.time_s();
            t >= at && t < at + length
        }
    }

    /// Queues `msg` for sending, through the fault injection.
    fn emit(&mut self, msg: Message, now: Instant) {
        if self.stalled(now) {
            self.summary.dropped_tx += 1;
            return;
        }
        if let Message::Sample(_) = msg {
            self.last_sent_at = now;
        }
        let corrupt = match self.faults.tx() {
            TxFate::Send => None,
            TxFate::Drop => {
                self.summary.dropped_tx += 1;
                return;
            }
            // Counted once on the wire (see the flush in `serve_wire`).
            TxFate::Corrupt { pick } => Some(pick),
        };
        self.out.push_back(Outgoing {
            due: now + self.cfg.faults.delay,
            msg,
            corrupt,
        });
    }

    fn resend_deadline(&self) -> Option<Instant> {
        (self.cfg.lockstep && self.session && self.latest.is_some())
            .then(|| self.last_sent_at + Duration::from_millis(self.cfg.watchdog_ms))
    }

    fn resend(&mut self, now: Instant) {
        // Wait again from now whether or not the stall lets the sample out.
        self.last_sent_at = now;
        if let Some(sample) = self.latest {
            debug!(seq = sample.seq, "no command: sending the sample again");
            self.summary.resends += 1;
            self.emit(Message::Sample(sample), now);
        }
    }

    fn on_received(&mut self, msg: Message, now: Instant, wire: WireCounters) {
        self.wire_rx_errors = wire.rx_errors;
        let msg = match self.faults.rx() {
            RxFate::Keep => msg,
            RxFate::Drop => {
                self.summary.dropped_rx += 1;
                return;
            }
            RxFate::Corrupt { pick } => {
                self.summary.corrupted_rx += 1;
                // Damage the frame as the wire would have and let the CRC judge it.
                let mut frame = [0u8; MAX_WIRE_LEN];
                let Ok(len) = encode_frame_into(&msg, &mut frame) else {
                    return;
                };
                flip_bit_in_frame(&mut frame[..len], pick);
                match decode_frame(frame_body(&mut frame[..len])) {
                    Ok(m) => m,
                    Err(e) => {
                        debug!("injected corruption caught: {e}");
                        debug_assert!(matches!(e, aero_bridge::rig::proto::FrameError::Crc { .. }));
                        return;
                    }
                }
            }
        };
        match msg {
            Message::Hello(hello) => self.on_hello(hello, now),
            Message::Command(cmd) if self.session => {
                self.summary.commands += 1;
                if self.cfg.lockstep {
                    if self.latest.is_none_or(|s| s.seq != cmd.answers) {
                        self.summary.stale_commands += 1;
                        return;
                    }
                    self.pending = Some(cmd);
                    self.latch();
                    self.advance(now);
                    self.after_step(now);
                } else {
                    self.pending = Some(cmd);
                }
            }
            Message::Command(_) => {
                debug!("command outside a session ignored");
                self.summary.ignored += 1;
            }
            other => {
                debug!(kind = %other.kind(), "device-to-host message ignored");
                self.summary.ignored += 1;
            }
        }
    }

    fn on_hello(&mut self, hello: Hello, now: Instant) {
        let info = self.cfg.info(&self.sensors);
        self.emit(Message::Info(info), now);
        if hello.version != PROTOCOL_VERSION {
            warn!(
                host = hello.version,
                device = PROTOCOL_VERSION,
                "protocol version mismatch: not streaming"
            );
            self.emit(
                Message::Fault(Fault {
                    code: FaultCode::VERSION_MISMATCH,
                    detail: u32::from(hello.version),
                }),
                now,
            );
            return;
        }
        if !self.session {
            info!("host said hello: streaming");
            self.session = true;
            self.armed = false;
            self.enabled = false;
            self.pending = None;
        }
        if self.cfg.lockstep {
            // The host needs a sample to answer: the latest one again, or the first.
            let sample = match self.latest {
                Some(s) => s,
                None => self.read_sample(),
            };
            self.emit(Message::Sample(sample), now);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_settings_are_named() {
        let cases = [
            (
                DeviceConfig {
                    rate_hz: 0.0,
                    ..DeviceConfig::default()
                },
                "rate",
            ),
            (
                DeviceConfig {
                    watchdog_ms: 0,
                    ..DeviceConfig::default()
                },
                "watchdog",
            ),
            (
                DeviceConfig {
                    truth: RigParams {
                        k_pp: f64::NAN,
                        ..RigParams::default()
                    },
                    ..DeviceConfig::default()
                },
                "k_pp",
            ),
            (
                DeviceConfig {
                    truth: RigParams {
                        i_y: -1.0,
                        ..RigParams::default()
                    },
                    ..DeviceConfig::default()
                },
                "i_y",
            ),
        ];
        for (cfg, word) in cases {
            let msg = cfg.validate().unwrap_err().to_string();
            assert!(msg.contains(word), "{msg}");
        }
        assert!(DeviceConfig::default().validate().is_ok());
    }

    #[test]
    fn watchdog_length_in_periods() {
        let d = Device::new(DeviceConfig::default());
        assert_eq!(d.watchdog_ticks, 50);
        let d = Device::new(DeviceConfig {
            rate_hz: 300.0,
            ..DeviceConfig::default()
        });
        assert_eq!(d.watchdog_ticks, 15);
        assert_eq!(d.heartbeat_every, 30);
    }

    #[test]
    fn summary_is_one_line() {
        let s = DeviceSummary::default().to_string();
        assert!(!s.contains('\n') && s.contains("watchdog_trips=0"));
    }
}
