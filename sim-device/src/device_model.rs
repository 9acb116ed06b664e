//! The simulated device's state machine, synchronous and free of I/O: physics,
//! sensors, the session and lockstep rules, the watchdog and the seeded faults. The
//! async shell in [`crate::device`] puts it on a wire; `aero sim` drives it by value in
//! the host's own thread ([`DeviceModel::exchange`]). See [`crate::device`]'s module
//! docs for the clock, lockstep and watchdog rules it implements.

use std::collections::VecDeque;
use std::time::Duration;

use aero_bridge::rig::link::{Fate, FaultPlan, LockstepDevice};
use aero_bridge::rig::proto::{
    DeviceInfo, Fault, FaultCode, Heartbeat, Hello, Message, PROTOCOL_VERSION, SensorSample,
    Status, VoltageCommand,
};
use rand::SeedableRng;
use rand::rngs::StdRng;
use tracing::{debug, info, warn};

use crate::config::{RigConfig, RigConfigError};
use crate::effects::{DEFAULT_PITCH_CPR, DEFAULT_YAW_CPR, Plant};
use crate::faults::FaultInjector;
use crate::sensors::Sensors;

/// [`DeviceModel::exchange`]: how often a lost sample is sent again before the host
/// is left without one (what a wire's sample timeout would then see).
pub const MAX_SYNC_RESENDS: usize = 64;

/// Heartbeats per second (docs/protocol.md).
pub const HEARTBEAT_HZ: f64 = 10.0;

/// What the device did, for the log and for tests. Counters are totals over the run
/// (reboots included).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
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
    /// Free-running: periods run late while catching up after the process was
    /// descheduled; the watchdog does not count them against the host.
    pub catch_up_ticks: u64,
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
             corrupted_tx={} tx_overflows={} reboots={} resends={} send_errors={} catch_up_ticks={} \
             device_time_s={:.3}",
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
            self.catch_up_ticks,
            self.device_time_s,
        )
    }
}

/// A frame waiting to leave.
#[derive(Debug, Clone, Copy)]
pub struct Outgoing {
    /// Host time at which it leaves.
    pub due: Duration,
    pub msg: Message,
    /// Flip a bit of the encoded frame (`flip_bit_in_frame`'s `pick`).
    pub corrupt: Option<u32>,
}

/// The device's state, apart from its wire: everything here is synchronous, and
/// time is host time (a `Duration` since the device started) handed in by the caller.
pub struct DeviceModel {
    cfg: RigConfig,
    plant: Plant,
    sensors: Sensors,
    noise: StdRng,
    faults: FaultInjector,
    /// Received frames' faults are the wire's ([`DeviceModel::rx_faults_for_link`]).
    rx_faults_on_link: bool,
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
    last_sent_at: Duration,
    stall: Stall,
    rebooted: bool,
    out: VecDeque<Outgoing>,
    pub(crate) summary: DeviceSummary,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Stall {
    Before,
    /// Lockstep: since this wall-clock instant.
    Since(Duration),
    Over,
}

impl DeviceModel {
    /// A device at rest, before any host said hello.
    pub fn new(cfg: RigConfig) -> Result<Self, RigConfigError> {
        cfg.validate()?;
        Ok(Self::new_unchecked(cfg))
    }

    /// The device in lockstep in the host's own thread (`aero sim`, `aero run`'s
    /// built-in rig): no wire and no clock, so a transmit delay would mean nothing
    /// and is refused rather than silently ignored.
    pub fn in_process(mut cfg: RigConfig) -> Result<Self, RigConfigError> {
        cfg.device.lockstep = true;
        if cfg.faults.delay_ms != 0.0 {
            return Err(RigConfigError::new(
                "faults.delay_ms",
                cfg.faults.delay_ms,
                "means nothing in process (aero sim, aero run's built-in rig): the device \
                 answers each command at once; serve it with aero-sim-device to delay frames",
            ));
        }
        Self::new(cfg)
    }

    fn new_unchecked(cfg: RigConfig) -> Self {
        let dt = cfg.period_s();
        let sensors = Sensors::new(
            &cfg.effects,
            cfg.effects
                .counts_per_rev([DEFAULT_PITCH_CPR, DEFAULT_YAW_CPR]),
        );
        // Separate streams: turning a fault on must not change the sensor noise.
        let noise = StdRng::seed_from_u64(cfg.device.seed);
        let faults = FaultInjector::new(
            cfg.faults,
            StdRng::seed_from_u64(cfg.device.seed ^ 0x5eed_fa17_0000_0001),
        );
        DeviceModel {
            plant: Plant::new(cfg.truth, cfg.effects),
            sensors,
            noise,
            faults,
            rx_faults_on_link: false,
            dt,
            tick: 0,
            boot_tick: 0,
            heartbeat_every: ((cfg.device.rate_hz / HEARTBEAT_HZ).round() as u64).max(1),
            watchdog_ticks: ((cfg.device.watchdog_ms as f64 * 1e-3 * cfg.device.rate_hz) - 1e-9)
                .ceil() as u64,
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
            last_sent_at: Duration::ZERO,
            stall: Stall::Before,
            rebooted: false,
            out: VecDeque::with_capacity(64),
            summary: DeviceSummary::default(),
            cfg,
        }
    }

    /// The `DeviceInfo` this device answers a hello with.
    pub fn info(&self) -> DeviceInfo {
        let [pitch, yaw] = self.sensors.counts_per_rev();
        DeviceInfo {
            version: PROTOCOL_VERSION,
            pitch_counts_per_rev: pitch,
            yaw_counts_per_rev: yaw,
            sample_rate_hz: self.cfg.device.rate_hz.round() as u16,
            device_id: self.cfg.device.device_id,
            has_gyro: self.sensors.has_gyro(),
        }
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &RigConfig {
        &self.cfg
    }

    /// The physics, with the true state: what the host can only estimate.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Starts the beam at `q = [θ, ψ]`, `q̇` (before the first hello; the encoders read
    /// the angles from 0, as if zeroed at rest level).
    pub fn set_initial_state(&mut self, q: [f64; 2], q_dot: [f64; 2]) {
        self.plant.rig.state.q = q;
        self.plant.rig.state.q_dot = q_dot;
    }

    /// A host has said hello and samples are streaming to it.
    pub fn in_session(&self) -> bool {
        self.session
    }

    /// Host time at which the first queued message is due.
    pub fn next_due(&self) -> Option<Duration> {
        self.out.front().map(|o| o.due)
    }

    /// The first queued message if it is due at `now`.
    pub fn pop_due(&mut self, now: Duration) -> Option<Outgoing> {
        if self.out.front().is_some_and(|o| o.due <= now) {
            self.out.pop_front()
        } else {
            None
        }
    }

    /// What the device has done so far (the wire's own counts are the caller's).
    pub fn summary(&self) -> DeviceSummary {
        DeviceSummary {
            device_time_s: self.time_s(),
            ..self.summary
        }
    }

    /// Lockstep without a wire or a clock, for a host in the same thread: hands `msg`
    /// to the device and appends what it answers to `out`. Delays and wall-clock
    /// stalls mean nothing here; a frame the fault injection corrupts is lost, as the
    /// host's CRC would make it. When a lost frame leaves the host without a sample,
    /// the device sends its latest one again at once (where over a wire it would after
    /// its watchdog), so the host answers it as a duplicate.
    pub fn exchange(&mut self, msg: Message, out: &mut Vec<Message>) {
        self.exchange_at(msg, Duration::ZERO, out);
    }

    /// [`DeviceModel::exchange`] at host time `now` (the wall-clock length of a lockstep
    /// stall counts from it).
    pub fn exchange_at(&mut self, msg: Message, now: Duration, out: &mut Vec<Message>) {
        self.on_received(msg, now, 0);
        let before = out.len();
        self.drain_into(out);
        if !matches!(msg, Message::Command(_)) {
            return;
        }
        // The re-sent sample may be lost too: send again, as the watchdog would, but
        // not for ever (a device that drops everything never answers).
        for _ in 0..MAX_SYNC_RESENDS {
            if !self.session
                || out[before..]
                    .iter()
                    .any(|m| matches!(m, Message::Sample(_)))
            {
                break;
            }
            self.resend(now);
            self.drain_into(out);
        }
    }

    fn drain_into(&mut self, out: &mut Vec<Message>) {
        while let Some(o) = self.out.pop_front() {
            if o.corrupt.is_some() {
                self.summary.corrupted_tx += 1;
                continue;
            }
            if let Message::Sample(_) = o.msg {
                self.summary.samples += 1;
            }
            out.push(o.msg);
        }
    }

    /// Device time (s).
    pub fn time_s(&self) -> f64 {
        self.tick as f64 * self.dt
    }

    fn since_boot(&self) -> u64 {
        self.tick - self.boot_tick
    }

    /// Free-running: one period has passed; it was due `late` ago. `rx_errors` is the
    /// wire's count of bad frames received so far.
    pub fn on_tick(&mut self, now: Duration, late: Duration, rx_errors: u64) {
        self.wire_rx_errors = rx_errors;
        self.advance(now);
        self.latch();
        // A tick more than half a watchdog late is the process catching up after
        // being descheduled: it sends those samples faster than any host can
        // answer, so they must not count against the host (hardware is never
        // descheduled). Shorter lateness keeps the watchdog exact in device time.
        let catching_up = late.as_secs_f64() > 0.5e-3 * self.cfg.device.watchdog_ms as f64;
        if catching_up {
            self.summary.catch_up_ticks += 1;
        }
        if catching_up && self.armed && !self.tripped {
            self.last_command_tick = (self.last_command_tick + 1).min(self.tick);
        }
        self.check_watchdog(now);
        self.after_step(now);
    }

    fn advance(&mut self, now: Duration) {
        self.plant.step(self.dt);
        self.tick += 1;
        if let Some(at) = self.cfg.faults.reboot_at_s
            && !self.rebooted
            && self.time_s() >= at
        {
            self.reboot(now);
        }
    }

    fn after_step(&mut self, now: Duration) {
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

    fn check_watchdog(&mut self, now: Duration) {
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
        let [pitch_cpr, _] = self
            .cfg
            .effects
            .counts_per_rev([DEFAULT_PITCH_CPR, DEFAULT_YAW_CPR]);
        let tolerance = 2.0 * std::f64::consts::TAU / f64::from(pitch_cpr);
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

    fn reboot(&mut self, now: Duration) {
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

    fn stalled(&mut self, now: Duration) -> bool {
        let Some(at) = self.cfg.faults.stall_at_s else {
            return false;
        };
        let length = self.cfg.faults.stall_for_s;
        if self.cfg.device.lockstep {
            match self.stall {
                Stall::Before if self.time_s() >= at => {
                    warn!(at_s = self.time_s(), "injected stall");
                    self.stall = Stall::Since(now);
                    true
                }
                Stall::Since(t) if now.saturating_sub(t).as_secs_f64() < length => true,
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
    fn emit(&mut self, msg: Message, now: Duration) {
        if self.stalled(now) {
            self.summary.dropped_tx += 1;
            return;
        }
        if let Message::Sample(_) = msg {
            self.last_sent_at = now;
        }
        let corrupt = match self.faults.tx() {
            Fate::Pass => None,
            Fate::Drop => {
                self.summary.dropped_tx += 1;
                return;
            }
            // Counted once on the wire (see the flush in `serve_wire`).
            Fate::Damage(pick) => Some(pick),
        };
        self.out.push_back(Outgoing {
            due: now + self.cfg.faults.delay(),
            msg,
            corrupt,
        });
    }

    /// Lockstep: when to send the latest sample again if no command comes.
    pub fn resend_deadline(&self) -> Option<Duration> {
        (self.cfg.device.lockstep && self.session && self.latest.is_some())
            .then(|| self.last_sent_at + Duration::from_millis(self.cfg.device.watchdog_ms))
    }

    /// Lockstep: no command came in time; sends the latest sample again.
    pub fn resend(&mut self, now: Duration) {
        // Wait again from now whether or not the stall lets the sample out.
        self.last_sent_at = now;
        if let Some(sample) = self.latest {
            debug!(seq = sample.seq, "no command: sending the sample again");
            self.summary.resends += 1;
            self.emit(Message::Sample(sample), now);
        }
    }

    /// Hands the received frames' fault injection to the wire this device serves on:
    /// the link then drops and bit-flips real frames and its CRC check judges them
    /// (counted by the link, see [`crate::device::serve`]). `None` when no receive
    /// fault is configured. Drawn from a stream of its own, seeded by the device's seed.
    pub fn rx_faults_for_link(&mut self) -> Option<Box<dyn FaultPlan>> {
        let f = self.cfg.faults;
        if f.drop_rx <= 0.0 && f.corrupt <= 0.0 {
            return None;
        }
        self.rx_faults_on_link = true;
        Some(Box::new(FaultInjector::new(
            f,
            StdRng::seed_from_u64(self.cfg.device.seed ^ 0x5eed_fa17_0000_0002),
        )))
    }

    /// A message from the host arrived; `rx_errors` as for [`DeviceModel::on_tick`].
    pub fn on_received(&mut self, msg: Message, now: Duration, rx_errors: u64) {
        self.wire_rx_errors = rx_errors;
        if !self.rx_faults_on_link {
            match self.faults.rx() {
                Fate::Pass => {}
                Fate::Drop => {
                    self.summary.dropped_rx += 1;
                    return;
                }
                Fate::Damage(_) => {
                    // In process there are no bytes to flip. On a wire one flipped bit
                    // never passes the frame's CRC-16 (it detects every single-bit
                    // error), so the frame would be lost: it is.
                    self.summary.corrupted_rx += 1;
                    return;
                }
            }
        }
        match msg {
            Message::Hello(hello) => self.on_hello(hello, now),
            Message::Command(cmd) if self.session => {
                self.summary.commands += 1;
                if self.cfg.device.lockstep {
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

    fn on_hello(&mut self, hello: Hello, now: Duration) {
        let info = self.info();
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
            debug!("host said hello: streaming");
            self.session = true;
            self.armed = false;
            self.enabled = false;
            self.pending = None;
        }
        if self.cfg.device.lockstep {
            // The host needs a sample to answer: the latest one again, or the first.
            let sample = match self.latest {
                Some(s) => s,
                None => self.read_sample(),
            };
            self.emit(Message::Sample(sample), now);
        }
    }
}

/// `aero run`'s built-in rig: this model in lockstep behind a
/// [`PacedPort`](aero_bridge::rig::link::PacedPort) on the host's clock.
impl LockstepDevice for DeviceModel {
    fn exchange(&mut self, msg: Message, now: Duration, out: &mut Vec<Message>) {
        self.exchange_at(msg, now, out);
    }

    fn resend_deadline(&self) -> Option<Duration> {
        DeviceModel::resend_deadline(self)
    }

    fn resend(&mut self, now: Duration, out: &mut Vec<Message>) {
        DeviceModel::resend(self, now);
        self.drain_into(out);
    }

    fn period(&self) -> Duration {
        self.cfg.period()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aero_bridge::rig::proto::Hello;

    #[test]
    fn watchdog_length_in_periods() {
        let d = DeviceModel::new(RigConfig::default()).unwrap();
        assert_eq!(d.watchdog_ticks, 50);
        let mut cfg = RigConfig::default();
        cfg.device.rate_hz = 300.0;
        let d = DeviceModel::new(cfg).unwrap();
        assert_eq!(d.watchdog_ticks, 15);
        assert_eq!(d.heartbeat_every, 30);
    }

    #[test]
    fn summary_is_one_line() {
        let s = DeviceSummary::default().to_string();
        assert!(!s.contains('\n') && s.contains("watchdog_trips=0"));
    }

    #[test]
    fn exchange_steps_one_period_per_command_and_resends_after_a_loss() {
        let mut cfg = RigConfig::default();
        cfg.device.lockstep = true;
        cfg.faults.drop_rx = 0.5;
        cfg.device.seed = 3;
        let mut dev = DeviceModel::new(cfg).unwrap();
        let mut out = Vec::new();
        dev.exchange(Message::Hello(Hello::default()), &mut out);
        let sample = |m: &[Message]| {
            m.iter()
                .rev()
                .find_map(|m| match m {
                    Message::Sample(s) => Some(*s),
                    _ => None,
                })
                .expect("a sample")
        };
        assert!(matches!(out[0], Message::Info(_)));
        let mut last = sample(&out);
        let (mut advanced, mut repeated) = (0, 0);
        for k in 0..200 {
            out.clear();
            let cmd = VoltageCommand::from_volts(k, last.seq, 1.0, 0.0, true);
            dev.exchange(Message::Command(cmd), &mut out);
            let s = sample(&out);
            if s.seq == last.seq {
                repeated += 1;
            } else {
                assert_eq!(s.seq, last.seq + 1);
                advanced += 1;
            }
            last = s;
        }
        assert!(advanced > 50 && repeated > 50, "{advanced} {repeated}");
        assert!((dev.time_s() - f64::from(advanced) * 1e-3).abs() < 1e-9);
        assert_eq!(dev.summary().dropped_rx, repeated);
    }
}
