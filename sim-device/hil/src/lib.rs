//! A stand-in for Quanser's `libhil.so`, for tests: it exports the HIL calls aero's
//! `hil:` port makes, with the C signatures of the public `hil.h`, and forwards each to
//! a simulated board in another process (`aero-sim-device --hil-board SOCK`, the socket
//! named by `AERO_HIL_BOARD`). The board holds the outputs, the clock and the watchdog,
//! so a `kill -9` of the host and a second open from another process behave as on a
//! real board. Each call in flight has a connection of its own (a call from a second
//! thread, such as `hil_task_stop`, is served while a read waits), and
//! [`wire::FAULTS_ENV`] injects the faults tests need.
//!
//! Nothing here is Quanser's: the declarations are written from the public header's
//! signatures, and the error codes other than `QERR_BOARD_ALREADY_OPEN` and `-QERR_HIL_WATCHDOG_CLEAR` are the
//! stand-in's own ([`wire::code`]).

pub mod wire;

use std::collections::HashMap;
use std::ffi::{CStr, c_char, c_int, c_uint, c_void};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};

use wire::{BOARD_ENV, FAULTS_ENV, Request, Response, code};

/// An open card: its connections to the board (one per call in flight: a call from a
/// second thread is served while a read waits), and the faults to inject.
struct Card {
    path: std::ffi::OsString,
    token: i32,
    idle: Mutex<Vec<Conn>>,
    faults: Faults,
    reads: AtomicU64,
    /// Set by `hil_task_stop`: a `block_read` read returns.
    stopped: (Mutex<bool>, Condvar),
}

struct Conn {
    writer: UnixStream,
    reader: BufReader<UnixStream>,
    line: String,
}

/// What [`FAULTS_ENV`] asks for.
#[derive(Debug, Default, Clone, PartialEq)]
struct Faults {
    refuse_led_expiry: bool,
    nan_currents: bool,
    stall_read: Option<(u64, u64)>,
    hang_read: Option<u64>,
    block_read: Option<u64>,
}

impl Faults {
    fn parse(text: &str) -> Faults {
        let mut f = Faults::default();
        let num = |v: &str| v.trim().parse::<u64>().ok();
        for item in text.split(',').map(str::trim).filter(|i| !i.is_empty()) {
            let (key, value) = item.split_once('=').unwrap_or((item, ""));
            match key {
                "refuse_led_expiry" => f.refuse_led_expiry = true,
                "nan_currents" => f.nan_currents = true,
                "stall_read" => {
                    f.stall_read = value
                        .split_once(':')
                        .and_then(|(n, ms)| Some((num(n)?, num(ms)?)))
                }
                "hang_read" => f.hang_read = num(value),
                "block_read" => f.block_read = num(value),
                _ => {}
            }
        }
        f
    }
}

/// A reader task: its card and how many channels of each kind one sample has.
struct Task {
    card: *const Card,
    analog: usize,
    encoder: usize,
    other: usize,
}

/// Texts of the codes seen, for `msg_get_error_messageA`.
static TEXTS: Mutex<Option<HashMap<i32, String>>> = Mutex::new(None);

fn remember(code: i32, text: &str) {
    let mut t = TEXTS.lock().unwrap_or_else(|e| e.into_inner());
    t.get_or_insert_with(HashMap::new)
        .insert(code, text.to_owned());
}

impl Conn {
    fn connect(path: &std::ffi::OsStr) -> std::io::Result<Conn> {
        let writer = UnixStream::connect(path)?;
        let reader = BufReader::new(writer.try_clone()?);
        Ok(Conn {
            writer,
            reader,
            line: String::new(),
        })
    }

    fn call(&mut self, req: &Request) -> Response {
        let mut line = match serde_json::to_string(req) {
            Ok(l) => l,
            Err(e) => return Response::error(code::INVALID, e.to_string()),
        };
        line.push('\n');
        if let Err(e) = self.writer.write_all(line.as_bytes()) {
            return lost(e);
        }
        self.line.clear();
        match self.reader.read_line(&mut self.line) {
            Ok(0) => lost(std::io::Error::other("the board closed the connection")),
            Ok(_) => serde_json::from_str(&self.line)
                .unwrap_or_else(|e| Response::error(code::BOARD_LOST, format!("bad answer: {e}"))),
            Err(e) => lost(e),
        }
    }
}

impl Card {
    /// One call on an idle connection, or on a new one joined to the card.
    fn call(&self, req: &Request) -> Response {
        let idle = self.idle.lock().unwrap_or_else(|e| e.into_inner()).pop();
        let mut conn = match idle {
            Some(c) => c,
            None => {
                let joined = Conn::connect(&self.path).map_err(lost).and_then(|mut c| {
                    let r = c.call(&Request::Join { token: self.token });
                    if r.r < 0 { Err(r) } else { Ok(c) }
                });
                match joined {
                    Ok(c) => c,
                    Err(r) => return r,
                }
            }
        };
        let resp = conn.call(req);
        self.idle
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(conn);
        resp
    }

    /// The next read's number, and what the faults make of it before it goes out.
    fn before_read(&self) {
        let n = self.reads.fetch_add(1, Ordering::Relaxed) + 1;
        let f = &self.faults;
        if let Some((at, ms)) = f.stall_read
            && at == n
        {
            std::thread::sleep(std::time::Duration::from_millis(ms));
        }
        if f.hang_read == Some(n) {
            loop {
                std::thread::park();
            }
        }
        if f.block_read == Some(n) {
            let (m, cv) = &self.stopped;
            let mut stopped = m.lock().unwrap_or_else(|e| e.into_inner());
            while !*stopped {
                stopped = cv.wait(stopped).unwrap_or_else(|e| e.into_inner());
            }
        }
    }

    /// A reading as the faults make it.
    fn after_read(&self, resp: &mut Response) {
        if self.faults.nan_currents {
            resp.analog.iter_mut().for_each(|a| *a = f64::NAN);
        }
    }
}

fn lost(e: std::io::Error) -> Response {
    Response::error(
        code::BOARD_LOST,
        format!("the simulated board is gone ({e})"),
    )
}

/// Sends `req` on `card`'s connection; a negative result's text is remembered.
///
/// # Safety
/// `card` is null or a pointer `hil_open` gave and `hil_close` has not freed.
unsafe fn call(card: *mut c_void, req: &Request) -> Response {
    // SAFETY: per the contract.
    match unsafe { card_ref(card) } {
        Some(card) => said(card.call(req)),
        None => Response::error(code::INVALID, "no card (a null t_card)"),
    }
}

/// A negative result's text, remembered for `msg_get_error_messageA`.
fn said(resp: Response) -> Response {
    if resp.r < 0
        && let Some(t) = &resp.text
    {
        remember(resp.r, t);
    }
    resp
}

/// The card behind a handle.
///
/// # Safety
/// As [`call`].
unsafe fn card_ref<'a>(card: *mut c_void) -> Option<&'a Card> {
    // SAFETY: per the contract, a live `Card`.
    (!card.is_null()).then(|| unsafe { &*(card as *const Card) })
}

/// `n` values from a C array (empty for a null pointer or `n` = 0).
///
/// # Safety
/// `p` points to at least `n` values, or `n` is 0.
unsafe fn slice<'a, T>(p: *const T, n: c_uint) -> &'a [T] {
    if p.is_null() || n == 0 {
        &[]
    } else {
        // SAFETY: per the contract.
        unsafe { std::slice::from_raw_parts(p, n as usize) }
    }
}

/// Copies `from` into the C array `to` (nothing for a null pointer).
///
/// # Safety
/// `to` has room for `from.len()` values, or is null.
unsafe fn fill<T: Copy>(to: *mut T, from: &[T]) {
    if !to.is_null() {
        // SAFETY: per the contract.
        unsafe { std::ptr::copy_nonoverlapping(from.as_ptr(), to, from.len()) };
    }
}

/// # Safety
/// C strings and a place for the card, as `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_open(
    card_type: *const c_char,
    card_identifier: *const c_char,
    card: *mut *mut c_void,
) -> c_int {
    if card_type.is_null() || card_identifier.is_null() || card.is_null() {
        return code::INVALID;
    }
    // SAFETY: NUL-terminated strings, per the header.
    let (card_type, identifier) = unsafe {
        (
            CStr::from_ptr(card_type).to_string_lossy().into_owned(),
            CStr::from_ptr(card_identifier)
                .to_string_lossy()
                .into_owned(),
        )
    };
    let Some(path) = std::env::var_os(BOARD_ENV) else {
        let text = format!("no simulated board: {BOARD_ENV} is not set");
        remember(code::NO_BOARD, &text);
        return code::NO_BOARD;
    };
    let mut conn = match Conn::connect(&path) {
        Ok(c) => c,
        Err(e) => {
            let text = format!(
                "no simulated board at {} ({e}); start `aero-sim-device --hil-board PATH`",
                std::path::Path::new(&path).display()
            );
            remember(code::NO_BOARD, &text);
            return code::NO_BOARD;
        }
    };
    let resp = said(conn.call(&Request::Open {
        card_type,
        identifier,
    }));
    if resp.r < 0 {
        return resp.r;
    }
    let faults =
        std::env::var(FAULTS_ENV).map_or_else(|_| Faults::default(), |f| Faults::parse(&f));
    let boxed = Box::new(Card {
        path,
        token: resp.r,
        idle: Mutex::new(vec![conn]),
        faults,
        reads: AtomicU64::new(0),
        stopped: (Mutex::new(false), Condvar::new()),
    });
    // SAFETY: the caller's place for the handle.
    unsafe { *card = Box::into_raw(boxed) as *mut c_void };
    0
}

/// # Safety
/// A card from `hil_open`, closed once.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_close(card: *mut c_void) -> c_int {
    if card.is_null() {
        return code::INVALID;
    }
    // SAFETY: a live card.
    let r = unsafe { call(card, &Request::Close) }.r;
    // SAFETY: closed once, per the contract.
    drop(unsafe { Box::from_raw(card as *mut Card) });
    r.min(0)
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_get_string_property(
    card: *mut c_void,
    property: c_int,
    buffer: *mut c_char,
    buffer_size: usize,
) -> c_int {
    // SAFETY: per the contract.
    let resp = unsafe { call(card, &Request::StringProperty { property }) };
    if resp.r < 0 {
        return resp.r;
    }
    if buffer.is_null() || buffer_size == 0 {
        return code::INVALID;
    }
    let text = resp.text.unwrap_or_default();
    let n = text.len().min(buffer_size - 1);
    // SAFETY: `buffer` has room for `buffer_size` bytes.
    unsafe {
        std::ptr::copy_nonoverlapping(text.as_ptr() as *const c_char, buffer, n);
        *buffer.add(n) = 0;
    }
    0
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_set_encoder_counts(
    card: *mut c_void,
    channels: *const c_uint,
    num_channels: c_uint,
    counts: *const i32,
) -> c_int {
    // SAFETY: arrays of `num_channels`, per the header.
    let (channels, counts) =
        unsafe { (slice(channels, num_channels), slice(counts, num_channels)) };
    let req = Request::SetEncoderCounts {
        channels: channels.to_vec(),
        counts: counts.to_vec(),
    };
    // SAFETY: per the contract.
    unsafe { call(card, &req) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_set_digital_directions(
    card: *mut c_void,
    input_channels: *const c_uint,
    num_input_channels: c_uint,
    output_channels: *const c_uint,
    num_output_channels: c_uint,
) -> c_int {
    // SAFETY: arrays as long as their counts, per the header.
    let req = unsafe {
        Request::SetDigitalDirections {
            inputs: slice(input_channels, num_input_channels).to_vec(),
            outputs: slice(output_channels, num_output_channels).to_vec(),
        }
    };
    // SAFETY: per the contract.
    unsafe { call(card, &req) }.r
}

/// # Safety
/// As `hil.h` declares (`t_encoder_quadrature_mode` is int-sized).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_set_encoder_quadrature_mode(
    card: *mut c_void,
    channels: *const c_uint,
    num_channels: c_uint,
    modes: *const c_int,
) -> c_int {
    // SAFETY: arrays of `num_channels`, per the header.
    let req = unsafe {
        Request::SetQuadrature {
            channels: slice(channels, num_channels).to_vec(),
            modes: slice(modes, num_channels).to_vec(),
        }
    };
    // SAFETY: per the contract.
    unsafe { call(card, &req) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_read(
    card: *mut c_void,
    analog_channels: *const c_uint,
    num_analog_channels: c_uint,
    encoder_channels: *const c_uint,
    num_encoder_channels: c_uint,
    _digital_lines: *const c_uint,
    num_digital_lines: c_uint,
    other_channels: *const c_uint,
    num_other_channels: c_uint,
    analog_buffer: *mut f64,
    encoder_buffer: *mut i32,
    _digital_buffer: *mut c_char,
    other_buffer: *mut f64,
) -> c_int {
    if num_digital_lines > 0 {
        remember(code::INVALID, "the stand-in reads no digital inputs");
        return code::INVALID;
    }
    // SAFETY: arrays as long as their counts, per the header.
    let req = unsafe {
        Request::Read {
            analog: slice(analog_channels, num_analog_channels).to_vec(),
            encoder: slice(encoder_channels, num_encoder_channels).to_vec(),
            other: slice(other_channels, num_other_channels).to_vec(),
        }
    };
    // SAFETY: per the contract.
    let Some(c) = (unsafe { card_ref(card) }) else {
        return code::INVALID;
    };
    c.before_read();
    let mut resp = said(c.call(&req));
    c.after_read(&mut resp);
    // SAFETY: the buffers have room for what the channels ask.
    unsafe { deliver(&resp, analog_buffer, encoder_buffer, other_buffer) }
}

/// Copies a reading into the caller's buffers; the result code.
///
/// # Safety
/// Each buffer has room for what the board returned of its kind (the channels asked).
unsafe fn deliver(resp: &Response, analog: *mut f64, encoder: *mut i32, other: *mut f64) -> c_int {
    if resp.r < 0 {
        return resp.r;
    }
    // SAFETY: per the contract.
    unsafe {
        fill(analog, &resp.analog);
        fill(encoder, &resp.encoder);
        fill(other, &resp.other);
    }
    resp.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_write(
    card: *mut c_void,
    analog_channels: *const c_uint,
    num_analog_channels: c_uint,
    _pwm_channels: *const c_uint,
    num_pwm_channels: c_uint,
    digital_lines: *const c_uint,
    num_digital_lines: c_uint,
    other_channels: *const c_uint,
    num_other_channels: c_uint,
    analog_buffer: *const f64,
    _pwm_buffer: *const f64,
    digital_buffer: *const c_char,
    other_buffer: *const f64,
) -> c_int {
    if num_pwm_channels > 0 {
        remember(code::INVALID, "the stand-in has no PWM outputs");
        return code::INVALID;
    }
    // SAFETY: arrays as long as their counts, per the header.
    let req = unsafe {
        let pair = |ch: &[u32], v: &[f64]| ch.iter().copied().zip(v.iter().copied()).collect();
        Request::Write {
            analog: pair(
                slice(analog_channels, num_analog_channels),
                slice(analog_buffer, num_analog_channels),
            ),
            digital: slice(digital_lines, num_digital_lines)
                .iter()
                .copied()
                .zip(
                    slice(digital_buffer, num_digital_lines)
                        .iter()
                        .map(|&b| b != 0),
                )
                .collect(),
            other: pair(
                slice(other_channels, num_other_channels),
                slice(other_buffer, num_other_channels),
            ),
        }
    };
    // SAFETY: per the contract.
    unsafe { call(card, &req) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_task_create_reader(
    card: *mut c_void,
    samples_in_buffer: c_uint,
    analog_channels: *const c_uint,
    num_analog_channels: c_uint,
    encoder_channels: *const c_uint,
    num_encoder_channels: c_uint,
    _digital_lines: *const c_uint,
    num_digital_lines: c_uint,
    other_channels: *const c_uint,
    num_other_channels: c_uint,
    task: *mut *mut c_void,
) -> c_int {
    if num_digital_lines > 0 || task.is_null() {
        return code::INVALID;
    }
    // SAFETY: arrays as long as their counts, per the header.
    let req = unsafe {
        Request::CreateReader {
            samples_in_buffer,
            analog: slice(analog_channels, num_analog_channels).to_vec(),
            encoder: slice(encoder_channels, num_encoder_channels).to_vec(),
            other: slice(other_channels, num_other_channels).to_vec(),
        }
    };
    // SAFETY: per the contract.
    let resp = unsafe { call(card, &req) };
    if resp.r < 0 {
        return resp.r;
    }
    let t = Box::new(Task {
        card: card as *const Card,
        analog: num_analog_channels as usize,
        encoder: num_encoder_channels as usize,
        other: num_other_channels as usize,
    });
    // SAFETY: the caller's place for the handle.
    unsafe { *task = Box::into_raw(t) as *mut c_void };
    0
}

/// The task behind a handle.
///
/// # Safety
/// `task` is null or from `hil_task_create_reader`, not yet deleted.
unsafe fn task<'a>(task: *mut c_void) -> Option<&'a Task> {
    // SAFETY: per the contract.
    (!task.is_null()).then(|| unsafe { &*(task as *const Task) })
}

/// # Safety
/// A task from `hil_task_create_reader`.
unsafe fn task_call(t: *mut c_void, req: &Request) -> Response {
    // SAFETY: per the contract.
    match unsafe { task(t) } {
        // SAFETY: the task's card outlives it.
        Some(t) => unsafe { call(t.card as *mut c_void, req) },
        None => Response::error(code::INVALID, "no task (a null t_task)"),
    }
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_task_set_buffer_overflow_mode(
    task: *mut c_void,
    mode: c_int,
) -> c_int {
    // SAFETY: per the contract.
    unsafe { task_call(task, &Request::OverflowMode { mode }) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_task_get_buffer_overflows(task: *mut c_void) -> c_int {
    // SAFETY: per the contract.
    unsafe { task_call(task, &Request::Overflows) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_task_start(
    task: *mut c_void,
    clock: c_int,
    frequency: f64,
    num_samples: c_uint,
) -> c_int {
    let req = Request::TaskStart {
        clock,
        frequency,
        num_samples,
    };
    // SAFETY: per the contract.
    unsafe { task_call(task, &req) }.r
}

/// # Safety
/// As `hil.h` declares; the stand-in reads one sample per call.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_task_read(
    task: *mut c_void,
    num_samples: c_uint,
    analog_buffer: *mut f64,
    encoder_buffer: *mut i32,
    _digital_buffer: *mut c_char,
    other_buffer: *mut f64,
) -> c_int {
    if num_samples != 1 {
        remember(
            code::INVALID,
            "the stand-in reads one sample per hil_task_read",
        );
        return code::INVALID;
    }
    // SAFETY: per the contract.
    let Some(t) = (unsafe { self::task(task) }) else {
        return code::INVALID;
    };
    // SAFETY: the task's card outlives it.
    let c = unsafe { &*t.card };
    c.before_read();
    let mut resp = said(c.call(&Request::TaskRead));
    c.after_read(&mut resp);
    if resp.r >= 0
        && (resp.analog.len(), resp.encoder.len(), resp.other.len())
            != (t.analog, t.encoder, t.other)
    {
        return code::BOARD_LOST;
    }
    // SAFETY: buffers for one sample of the task's channels.
    unsafe { deliver(&resp, analog_buffer, encoder_buffer, other_buffer) }
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_task_stop(task: *mut c_void) -> c_int {
    // SAFETY: per the contract.
    if let Some(t) = unsafe { self::task(task) } {
        // SAFETY: the task's card outlives it.
        let (m, cv) = unsafe { &(*t.card).stopped };
        *m.lock().unwrap_or_else(|e| e.into_inner()) = true;
        cv.notify_all();
    }
    // SAFETY: per the contract.
    unsafe { task_call(task, &Request::TaskStop) }.r
}

/// # Safety
/// As `hil.h` declares; the task is deleted once.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_task_delete(task: *mut c_void) -> c_int {
    // SAFETY: per the contract.
    let r = unsafe { task_call(task, &Request::TaskDelete) }.r;
    if !task.is_null() {
        // SAFETY: deleted once, per the contract.
        drop(unsafe { Box::from_raw(task as *mut Task) });
    }
    r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_watchdog_set_analog_expiration_state(
    card: *mut c_void,
    channels: *const c_uint,
    num_channels: c_uint,
    voltages: *const f64,
) -> c_int {
    // SAFETY: arrays of `num_channels`, per the header.
    let analog = unsafe {
        slice(channels, num_channels)
            .iter()
            .copied()
            .zip(slice(voltages, num_channels).iter().copied())
            .collect()
    };
    let req = Request::WatchdogExpiration {
        analog,
        digital: vec![],
        other: vec![],
    };
    // SAFETY: per the contract.
    unsafe { call(card, &req) }.r
}

/// # Safety
/// As `hil.h` declares (`states` are `t_digital_state`, int-sized).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_watchdog_set_digital_expiration_state(
    card: *mut c_void,
    channels: *const c_uint,
    num_channels: c_uint,
    states: *const c_int,
) -> c_int {
    // SAFETY: arrays of `num_channels`, per the header.
    let digital = unsafe {
        slice(channels, num_channels)
            .iter()
            .copied()
            .zip(slice(states, num_channels).iter().copied())
            .collect()
    };
    let req = Request::WatchdogExpiration {
        analog: vec![],
        digital,
        other: vec![],
    };
    // SAFETY: per the contract.
    unsafe { call(card, &req) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_watchdog_set_other_expiration_state(
    card: *mut c_void,
    channels: *const c_uint,
    num_channels: c_uint,
    values: *const f64,
) -> c_int {
    // SAFETY: arrays of `num_channels`, per the header.
    let other = unsafe {
        slice(channels, num_channels)
            .iter()
            .copied()
            .zip(slice(values, num_channels).iter().copied())
            .collect()
    };
    // SAFETY: per the contract.
    if unsafe { card_ref(card) }.is_some_and(|c| c.faults.refuse_led_expiry) {
        remember(
            code::REFUSED,
            "the stand-in refuses the other outputs' expiration state (AERO_HIL_STANDIN_FAULTS)",
        );
        return code::REFUSED;
    }
    let req = Request::WatchdogExpiration {
        analog: vec![],
        digital: vec![],
        other,
    };
    // SAFETY: per the contract.
    unsafe { call(card, &req) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_watchdog_start(card: *mut c_void, timeout: f64) -> c_int {
    // SAFETY: per the contract.
    unsafe { call(card, &Request::WatchdogStart { timeout }) }.r
}

/// # Safety
/// As `hil.h` declares: 1 reloaded, 0 it had expired.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_watchdog_reload(card: *mut c_void) -> c_int {
    // SAFETY: per the contract.
    unsafe { call(card, &Request::WatchdogReload) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_watchdog_is_expired(card: *mut c_void) -> c_int {
    // SAFETY: per the contract.
    unsafe { call(card, &Request::WatchdogIsExpired) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_watchdog_stop(card: *mut c_void) -> c_int {
    // SAFETY: per the contract.
    unsafe { call(card, &Request::WatchdogStop) }.r
}

/// # Safety
/// As `hil.h` declares.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hil_watchdog_clear(card: *mut c_void) -> c_int {
    // SAFETY: per the contract.
    unsafe { call(card, &Request::WatchdogClear) }.r
}

/// The text of an error code this library returned (what Quanser's runtime library
/// exports as `msg_get_error_messageA`; the stand-in has it itself).
///
/// # Safety
/// `buffer` has room for `length` bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msg_get_error_messageA(
    _locale: *const c_char,
    error_code: c_int,
    buffer: *mut c_char,
    length: usize,
) -> c_int {
    if buffer.is_null() || length == 0 {
        return code::INVALID;
    }
    let text = {
        let t = TEXTS.lock().unwrap_or_else(|e| e.into_inner());
        t.as_ref().and_then(|m| m.get(&error_code).cloned())
    };
    let text = text.unwrap_or_else(|| match error_code {
        code::BOARD_ALREADY_OPEN => "The board is already open by another process".into(),
        _ => String::new(),
    });
    let n = text.len().min(length - 1);
    // SAFETY: `buffer` has room for `length` bytes.
    unsafe {
        std::ptr::copy_nonoverlapping(text.as_ptr() as *const c_char, buffer, n);
        *buffer.add(n) = 0;
    }
    0
}
