//! A board behind Quanser's HIL library, simulated: what the stand-in library
//! (`aero-hil-standin`, loaded by `aero run` as `AERO_HIL_LIBRARY`) talks to over a
//! Unix stream socket. It holds what a real board holds: the outputs, the sample clock
//! of a reader task (paced on the wall clock, or one period per read in lockstep), the
//! task's small buffer and its overflows, and the watchdog, which runs on its own
//! thread and so stops the motors after a `kill -9` of the host. As `hil.h` says of a
//! real card, an expired watchdog protects the card (reads, writes and the encoders'
//! settings refused) until `hil_watchdog_clear`, which returns `-599` when there is
//! nothing to clear; the expiry outlives the host's process, so the next open finds the
//! card protected. It counts `hil_set_encoder_counts` on channels a running task reads,
//! and serves calls from several connections of one card at once (a `hil_task_stop`
//! while a read waits).
//!
//! Wiring (the vendor's Aero 2 map): analog out 0/1 motor voltages, digital out 0/1
//! amplifier enables, other out 11000–11002 the LED; encoders 2/3 pitch and yaw, analog
//! in 0/1 motor currents, other in 14002/14003 encoder velocities and 3000–3002 the gyro.
//! Motor 0 drives pitch unless `swap_motors`. Every output change and the watchdog's
//! expiry is printed as one JSON line on stdout (`{"hil":"outputs",…}`).

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use aero_hil_standin::wire::{Request, Response, code};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::Serialize;

use crate::effects::{Effects, Plant};
use crate::physics::Params;
use crate::sensors::Sensors;

/// The stand-in's motor resistance (Ω): currents are the effective voltage over it.
/// Not the Aero 2's figure (unknown here).
pub const STANDIN_OHMS: f64 = 8.0;
/// The LED's other-output channels.
const LED: [u32; 3] = [11000, 11001, 11002];

/// The simulated board's settings.
#[derive(Debug, Clone)]
pub struct BoardConfig {
    /// The true rig.
    pub truth: Params,
    /// Its effects (quantization always on, at the encoders' resolution).
    pub effects: Effects,
    /// Encoder resolutions `[pitch, yaw]`.
    pub counts_per_rev: [u32; 2],
    /// The card types `hil_open` accepts.
    pub card_types: Vec<String>,
    /// Motor 1 drives pitch (a board wired the other way round).
    pub swap_motors: bool,
    /// One period per task read instead of the wall clock.
    pub lockstep: bool,
    /// The sensor noise seed.
    pub seed: u64,
}

/// What the board saw, printed as one JSON line when it stops.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BoardSummary {
    /// Successful opens.
    pub opens: u64,
    /// Opens refused (another holder, an unknown card type).
    pub refused: u64,
    /// Samples the reader task produced.
    pub samples: u64,
    /// Samples lost to overflows.
    pub overflows: u64,
    /// Times the watchdog expired.
    pub watchdog_expired: u64,
    /// Times `hil_watchdog_clear` cleared an expired watchdog.
    pub watchdog_cleared: u64,
    /// Calls refused because the expired watchdog protected the card.
    pub protected_refusals: u64,
    /// `hil_set_encoder_counts` on channels a running task reads (a sample taken
    /// before it may still sit in the task's buffer).
    pub encoder_sets_while_task_runs: u64,
    /// `hil_set_encoder_counts` calls.
    pub encoder_sets: u64,
    /// The digital lines last made outputs (`hil_set_digital_directions`).
    pub digital_outputs: Vec<u32>,
    /// The encoders' quadrature modes last set `(channel, mode)`.
    pub quadrature: Vec<(u32, i32)>,
    /// The outputs at the end.
    pub last_volts: [f64; 2],
    /// See `last_volts`.
    pub last_enable: [bool; 2],
    /// See `last_volts`.
    pub last_led: [f64; 3],
    /// Rig time simulated (s).
    pub rig_time_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct Outputs {
    volts: [f64; 2],
    enable: [bool; 2],
    led: [f64; 3],
}

struct Task {
    cap: usize,
    mode: i32,
    analog: Vec<u32>,
    encoder: Vec<u32>,
    other: Vec<u32>,
    buffer: VecDeque<Response>,
    running: bool,
    period_s: f64,
    /// Board time at the task's start (s).
    start_s: f64,
    produced: u64,
    overflows: u64,
    overflow_error: bool,
}

#[derive(Default)]
struct Watchdog {
    timeout: Option<Duration>,
    last_reload: Option<Instant>,
    expired: bool,
    analog: Vec<(u32, f64)>,
    digital: Vec<(u32, i32)>,
    other: Vec<(u32, f64)>,
}

struct Board {
    cfg: BoardConfig,
    owner: Option<u64>,
    plant: Plant,
    sensors: Sensors,
    noise: StdRng,
    offset: [i32; 2],
    /// Board time (s), and the wall time it was last brought up to.
    time_s: f64,
    epoch: Instant,
    outputs: Outputs,
    task: Option<Task>,
    watchdog: Watchdog,
    summary: BoardSummary,
}

fn event(value: serde_json::Value) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{value}");
    let _ = out.flush();
}

impl Board {
    fn new(cfg: BoardConfig) -> Board {
        let effects = Effects {
            quantize: true,
            ..cfg.effects
        };
        Board {
            plant: Plant::new(cfg.truth, cfg.effects),
            sensors: Sensors::new(&effects, cfg.counts_per_rev),
            noise: StdRng::seed_from_u64(cfg.seed),
            offset: [0; 2],
            time_s: 0.0,
            epoch: Instant::now(),
            owner: None,
            outputs: Outputs {
                volts: [0.0; 2],
                enable: [false; 2],
                led: [0.0; 3],
            },
            task: None,
            watchdog: Watchdog::default(),
            summary: BoardSummary::default(),
            cfg,
        }
    }

    /// Brings the rig to board time `t` (s) with the outputs held, in steps ≤ 1 ms.
    fn advance_to(&mut self, t: f64) {
        while self.time_s < t {
            let h = (t - self.time_s).min(1e-3);
            self.plant.step(h);
            self.time_s += h;
        }
    }

    fn wall_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// The axis motor `m` drives (`[pitch, yaw]` index).
    fn axis_of(&self, m: usize) -> usize {
        if self.cfg.swap_motors { 1 - m } else { m }
    }

    fn apply_outputs(&mut self, new: Outputs) {
        if new != self.outputs {
            self.outputs = new;
            event(serde_json::json!({
                "hil": "outputs", "t_s": self.time_s, "volts": new.volts,
                "enable": new.enable, "led": new.led,
            }));
        }
        let v = [0, 1].map(|m| if new.enable[m] { new.volts[m] } else { 0.0 });
        // The motor of an axis is the axis of that motor: the map is its own inverse.
        self.plant
            .set_voltage([v[self.axis_of(0)], v[self.axis_of(1)]]);
    }

    fn value(&mut self, kind: char, ch: u32) -> f64 {
        let s = self.plant.rig.state;
        let v = self.plant.effective_voltage();
        let per_rad = self
            .cfg
            .counts_per_rev
            .map(|c| f64::from(c) / std::f64::consts::TAU);
        match (kind, ch) {
            ('a', m @ 0..=1) => v[self.axis_of(m as usize)] / STANDIN_OHMS,
            ('o', 14002) => s.q_dot[0] * per_rad[0],
            ('o', 14003) => s.q_dot[1] * per_rad[1],
            ('o', 3000) => -s.q_dot[1] * s.q[0].sin(),
            ('o', 3001) => s.q_dot[0],
            ('o', 3002) => s.q_dot[1] * s.q[0].cos(),
            _ => 0.0,
        }
    }

    fn read(&mut self, analog: &[u32], encoder: &[u32], other: &[u32]) -> Response {
        let r = self.sensors.read(&self.plant.rig.state, &mut self.noise);
        let counts = [
            r.pitch_counts + self.offset[0],
            r.yaw_counts + self.offset[1],
        ];
        Response {
            r: 0,
            text: None,
            analog: analog.iter().map(|&c| self.value('a', c)).collect(),
            encoder: encoder
                .iter()
                .map(|&c| match c {
                    2 => counts[0],
                    3 => counts[1],
                    _ => 0,
                })
                .collect(),
            other: other.iter().map(|&c| self.value('o', c)).collect(),
        }
    }

    /// Produces the task's samples due by board time `now_s` into its buffer.
    fn produce(&mut self, now_s: f64) {
        loop {
            let Some(t) = self.task.as_ref() else { return };
            if !t.running {
                return;
            }
            let due_at = t.start_s + t.produced as f64 * t.period_s;
            if due_at > now_s {
                return;
            }
            let (a, e, o) = (t.analog.clone(), t.encoder.clone(), t.other.clone());
            self.advance_to(due_at);
            let sample = self.read(&a, &e, &o);
            self.summary.samples += 1;
            let t = self.task.as_mut().expect("checked above");
            t.produced += 1;
            if t.buffer.len() < t.cap {
                t.buffer.push_back(sample);
                continue;
            }
            t.overflows += 1;
            self.summary.overflows += 1;
            match t.mode {
                // Overwrite: the oldest goes.
                1 => {
                    t.buffer.pop_front();
                    t.buffer.push_back(sample);
                }
                // Discard, wait, synchronize: the newest goes (a simulated board that
                // waits would stop its clock; this one counts instead).
                2..=4 => {}
                _ => t.overflow_error = true,
            }
        }
    }

    /// The next due sample's board time, if a task runs.
    fn next_due_s(&self) -> Option<f64> {
        let t = self.task.as_ref().filter(|t| t.running)?;
        Some(t.start_s + t.produced as f64 * t.period_s)
    }

    fn expire_watchdog(&mut self) {
        let w = &mut self.watchdog;
        w.expired = true;
        let mut out = self.outputs;
        for &(ch, v) in &w.analog {
            if ch < 2 {
                out.volts[ch as usize] = v;
            }
        }
        for &(ch, state) in &w.digital {
            // DIGITAL_STATE_LOW 0, HIGH 1; tristate and no-change leave it.
            if ch < 2 && state <= 1 {
                out.enable[ch as usize] = state == 1;
            }
        }
        for &(ch, v) in &w.other {
            if let Some(i) = LED.iter().position(|&l| l == ch) {
                out.led[i] = v;
            }
        }
        let since = w
            .last_reload
            .map_or(0.0, |t| t.elapsed().as_secs_f64() * 1e3);
        self.summary.watchdog_expired += 1;
        event(serde_json::json!({
            "hil": "watchdog_expired", "since_reload_ms": since,
            "timeout_ms": w.timeout.map_or(0.0, |t| t.as_secs_f64() * 1e3),
        }));
        self.apply_outputs(out);
    }

    /// Whether the expired watchdog keeps `req` from the hardware (`hil.h`: the card
    /// "prevents further access to the hardware" until `hil_watchdog_clear`).
    fn protects(&self, req: &Request) -> bool {
        self.watchdog.expired
            && matches!(
                req,
                Request::Read { .. }
                    | Request::Write { .. }
                    | Request::SetEncoderCounts { .. }
                    | Request::SetDigitalDirections { .. }
                    | Request::SetQuadrature { .. }
                    | Request::TaskStart { .. }
                    | Request::TaskRead
            )
    }

    fn refuse_protected(&mut self) -> Response {
        self.summary.protected_refusals += 1;
        Response::error(
            code::WATCHDOG_PROTECTED,
            "the board's watchdog expired: access to the hardware is refused until \
             hil_watchdog_clear",
        )
    }

    fn handle(&mut self, conn: u64, req: Request) -> Response {
        if !matches!(req, Request::Open { .. }) && self.owner != Some(conn) {
            return Response::error(code::INVALID, "the card is not open on this connection");
        }
        if self.protects(&req) {
            return self.refuse_protected();
        }
        let now_s = self.wall_s();
        match req {
            Request::Open {
                card_type,
                identifier,
            } => {
                event(serde_json::json!({
                    "hil": "open", "card_type": card_type, "identifier": identifier,
                }));
                if !self.cfg.card_types.contains(&card_type) {
                    self.summary.refused += 1;
                    return Response::error(
                        code::UNKNOWN_CARD_TYPE,
                        format!(
                            "the simulated board is a {}, not a `{card_type}`",
                            self.cfg.card_types.join(" or ")
                        ),
                    );
                }
                if self.owner.is_some() {
                    self.summary.refused += 1;
                    return Response::error(
                        code::BOARD_ALREADY_OPEN,
                        "The board is already open by another process",
                    );
                }
                self.owner = Some(conn);
                self.summary.opens += 1;
                // The token other connections of this card join with.
                Response::r(conn as i32)
            }
            Request::Join { .. } => unreachable!("served by serve_conn"),
            Request::SetDigitalDirections { outputs, .. } => {
                self.summary.digital_outputs = outputs;
                Response::r(0)
            }
            Request::SetQuadrature { channels, modes } => {
                self.summary.quadrature = channels.into_iter().zip(modes).collect();
                Response::r(0)
            }
            Request::Close => {
                self.close();
                Response::r(0)
            }
            Request::StringProperty { property } => Response {
                r: 0,
                text: Some(
                    match property {
                        0 => "Quanser (simulated)",
                        1 => "Aero 2 (aero-sim-device stand-in)",
                        2 => "aero-sim-device",
                        3 => "SIM-0001",
                        4 => "0.0",
                        _ => "",
                    }
                    .into(),
                ),
                ..Response::default()
            },
            Request::SetEncoderCounts { channels, counts } => {
                self.summary.encoder_sets += 1;
                if self
                    .task
                    .as_ref()
                    .is_some_and(|t| t.running && channels.iter().any(|c| t.encoder.contains(c)))
                {
                    self.summary.encoder_sets_while_task_runs += 1;
                    event(serde_json::json!({
                        "hil": "encoder_set_while_task_runs", "channels": channels,
                    }));
                }
                self.advance_to(now_s.max(self.time_s));
                self.sensors.rezero(&self.plant.rig.state);
                for (ch, c) in channels.iter().zip(counts) {
                    match ch {
                        2 => self.offset[0] = c,
                        3 => self.offset[1] = c,
                        _ => {}
                    }
                }
                Response::r(0)
            }
            Request::Read {
                analog,
                encoder,
                other,
            } => {
                if !self.cfg.lockstep {
                    self.advance_to(now_s);
                }
                self.read(&analog, &encoder, &other)
            }
            Request::Write {
                analog,
                digital,
                other,
            } => {
                if !self.cfg.lockstep {
                    self.advance_to(now_s);
                }
                let mut out = self.outputs;
                for (ch, v) in analog {
                    if ch < 2 {
                        out.volts[ch as usize] = v.clamp(-24.0, 24.0);
                    }
                }
                for (ch, on) in digital {
                    if ch < 2 {
                        out.enable[ch as usize] = on;
                    }
                }
                for (ch, v) in other {
                    if let Some(i) = LED.iter().position(|&l| l == ch) {
                        out.led[i] = v;
                    }
                }
                self.apply_outputs(out);
                Response::r(0)
            }
            Request::CreateReader {
                samples_in_buffer,
                analog,
                encoder,
                other,
            } => {
                self.task = Some(Task {
                    cap: samples_in_buffer.max(1) as usize,
                    mode: 0,
                    analog,
                    encoder,
                    other,
                    buffer: VecDeque::new(),
                    running: false,
                    period_s: 0.0,
                    start_s: 0.0,
                    produced: 0,
                    overflows: 0,
                    overflow_error: false,
                });
                Response::r(0)
            }
            Request::OverflowMode { mode } => match self.task.as_mut() {
                Some(t) => {
                    t.mode = mode;
                    Response::r(0)
                }
                None => Response::error(code::INVALID, "no task"),
            },
            Request::TaskStart { frequency, .. } => {
                let start = if self.cfg.lockstep {
                    self.time_s
                } else {
                    now_s
                };
                match self.task.as_mut() {
                    Some(t) if frequency > 0.0 => {
                        t.running = true;
                        t.period_s = 1.0 / frequency;
                        t.start_s = start;
                        Response::r(0)
                    }
                    _ => Response::error(code::INVALID, "no task, or a frequency ≤ 0"),
                }
            }
            Request::TaskRead => unreachable!("served by serve_read"),
            Request::Overflows => Response::r(self.task.as_ref().map_or(0, |t| t.overflows as i32)),
            Request::TaskStop => {
                if let Some(t) = self.task.as_mut() {
                    t.running = false;
                }
                Response::r(0)
            }
            Request::TaskDelete => {
                self.task = None;
                Response::r(0)
            }
            Request::WatchdogExpiration {
                analog,
                digital,
                other,
            } => {
                let w = &mut self.watchdog;
                w.analog.extend(analog);
                w.digital.extend(digital);
                w.other.extend(other);
                Response::r(0)
            }
            Request::WatchdogStart { timeout } => {
                if !(timeout.is_finite() && timeout > 0.0) {
                    return Response::error(code::INVALID, "a watchdog timeout ≤ 0");
                }
                self.watchdog.timeout = Some(Duration::from_secs_f64(timeout));
                self.watchdog.last_reload = Some(Instant::now());
                Response::r(0)
            }
            Request::WatchdogReload => {
                if self.watchdog.expired {
                    return Response::r(0);
                }
                self.watchdog.last_reload = Some(Instant::now());
                Response::r(1)
            }
            Request::WatchdogIsExpired => Response::r(i32::from(self.watchdog.expired)),
            Request::WatchdogStop => {
                self.watchdog.timeout = None;
                Response::r(0)
            }
            Request::WatchdogClear => {
                if !self.watchdog.expired {
                    return Response::error(
                        code::WATCHDOG_NOTHING_TO_CLEAR,
                        "the watchdog has not expired: nothing to clear",
                    );
                }
                // Accessible again, the watchdog stopped and its states forgotten: the
                // host sets them and starts it again.
                self.watchdog = Watchdog::default();
                self.summary.watchdog_cleared += 1;
                event(serde_json::json!({"hil": "watchdog_cleared"}));
                Response::r(0)
            }
        }
    }

    fn close(&mut self) {
        self.owner = None;
        self.task = None;
        event(serde_json::json!({"hil": "close"}));
    }
}

fn lock(b: &Mutex<Board>) -> MutexGuard<'_, Board> {
    b.lock().unwrap_or_else(|e| e.into_inner())
}

/// `hil_task_read`: the oldest buffered sample, waiting (without the lock) for the
/// board's clock to produce one.
fn serve_read(board: &Mutex<Board>, conn: u64) -> Response {
    loop {
        let mut b = lock(board);
        if b.owner != Some(conn) {
            return Response::error(code::INVALID, "the card is not open on this connection");
        }
        if b.protects(&Request::TaskRead) {
            return b.refuse_protected();
        }
        if b.cfg.lockstep {
            let due = b.next_due_s().unwrap_or(b.time_s);
            b.produce(due);
        } else {
            let now = b.wall_s();
            b.produce(now);
        }
        let Some(t) = b.task.as_mut() else {
            return Response::error(code::INVALID, "no task");
        };
        if std::mem::take(&mut t.overflow_error) {
            return Response::error(code::OVERFLOW, "the task's buffer overflowed");
        }
        if let Some(s) = t.buffer.pop_front() {
            return s;
        }
        if !t.running {
            return Response::error(code::INVALID, "the task is not running");
        }
        let wait = b
            .next_due_s()
            .map_or(0.001, |due| (due - b.wall_s()).max(0.0));
        drop(b);
        std::thread::sleep(Duration::from_secs_f64(wait.min(0.05)));
    }
}

fn serve_conn(board: &Mutex<Board>, conn: u64, stream: UnixStream) -> std::io::Result<()> {
    let mut writer = stream.try_clone()?;
    let reader = BufReader::new(stream);
    // The card this connection serves: its own, or the one it joined.
    let mut card = conn;
    for line in reader.lines() {
        let line = line?;
        let resp = match serde_json::from_str::<Request>(&line) {
            Ok(Request::TaskRead) => serve_read(board, card),
            Ok(Request::Join { token }) => {
                if lock(board).owner == Some(token as u64) {
                    card = token as u64;
                    Response::r(0)
                } else {
                    Response::error(code::INVALID, "no such open card to join")
                }
            }
            Ok(req) => lock(board).handle(card, req),
            Err(e) => Response::error(code::INVALID, format!("bad request: {e}")),
        };
        let mut out = serde_json::to_string(&resp).map_err(std::io::Error::other)?;
        out.push('\n');
        writer.write_all(out.as_bytes())?;
    }
    Ok(())
}

/// Serves the board at `path` until `stop`; `ready` is called once the socket listens.
/// Returns what it saw.
pub fn serve(
    path: &Path,
    cfg: BoardConfig,
    stop: Arc<AtomicBool>,
    ready: impl FnOnce(),
) -> std::io::Result<BoardSummary> {
    let listener = UnixListener::bind(path)?;
    listener.set_nonblocking(true)?;
    ready();
    let board = Arc::new(Mutex::new(Board::new(cfg)));
    let next_conn = AtomicU64::new(1);
    // The watchdog runs on the board's own time, whoever is (not) talking.
    let watchdog = {
        let b = board.clone();
        let s = stop.clone();
        std::thread::spawn(move || {
            while !s.load(Ordering::Acquire) {
                {
                    let mut b = lock(&b);
                    let w = &b.watchdog;
                    if let (Some(timeout), Some(at), false) = (w.timeout, w.last_reload, w.expired)
                        && at.elapsed() > timeout
                    {
                        b.expire_watchdog();
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        })
    };
    let accepted = (|| {
        while !stop.load(Ordering::Acquire) {
            match listener.accept() {
                Ok((stream, _)) => {
                    stream.set_nonblocking(false)?;
                    let conn = next_conn.fetch_add(1, Ordering::Relaxed);
                    let b = board.clone();
                    // Detached: a client still connected at exit does not hold it up.
                    std::thread::spawn(move || {
                        if let Err(e) = serve_conn(&b, conn, stream) {
                            tracing::warn!("HIL client {conn} lost: {e}");
                        }
                        // A client gone without hil_close (killed): the board is free
                        // again; its watchdog, if armed, has the last word.
                        let mut b = lock(&b);
                        if b.owner == Some(conn) {
                            b.close();
                        }
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    })();
    let _ = watchdog.join();
    accepted?;
    let b = lock(&board);
    let mut summary = b.summary.clone();
    summary.last_volts = b.outputs.volts;
    summary.last_enable = b.outputs.enable;
    summary.last_led = b.outputs.led;
    summary.rig_time_s = b.time_s;
    Ok(summary)
}
