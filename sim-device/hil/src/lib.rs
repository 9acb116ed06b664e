//! A stand-in for Quanser's `libhil.so`, for tests: it exports the HIL calls aero's
//! `hil:` port makes, with the C signatures of the public `hil.h`, and forwards each to
//! a simulated board in another process (`aero-sim-device --hil-board SOCK`, the socket
//! named by `AERO_HIL_BOARD`). The board holds the outputs, the clock and the watchdog,
//! so a `kill -9` of the host and a second open from another process behave as on a
//! real board.
//!
//! Nothing here is Quanser's: the declarations are written from the public header's
//! signatures, and the error codes other than `QERR_BOARD_ALREADY_OPEN` are the
//! stand-in's own ([`wire::code`]).

pub mod wire;

use std::collections::HashMap;
use std::ffi::{CStr, c_char, c_int, c_uint, c_void};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::sync::Mutex;

use wire::{BOARD_ENV, Request, Response, code};

/// An open card: the connection to the board.
struct Card {
    conn: Mutex<Conn>,
}

struct Conn {
    writer: UnixStream,
    reader: BufReader<UnixStream>,
    line: String,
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
    if card.is_null() {
        return Response::error(code::INVALID, "no card (a null t_card)");
    }
    // SAFETY: per the contract, a live `Card`.
    let card = unsafe { &*(card as *const Card) };
    let resp = card
        .conn
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .call(req);
    if resp.r < 0
        && let Some(t) = &resp.text
    {
        remember(resp.r, t);
    }
    resp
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
    let stream = match UnixStream::connect(&path) {
        Ok(s) => s,
        Err(e) => {
            let text = format!(
                "no simulated board at {} ({e}); start `aero-sim-device --hil-board PATH`",
                std::path::Path::new(&path).display()
            );
            remember(code::NO_BOARD, &text);
            return code::NO_BOARD;
        }
    };
    let reader = match stream.try_clone() {
        Ok(r) => BufReader::new(r),
        Err(_) => return code::NO_BOARD,
    };
    let boxed = Box::new(Card {
        conn: Mutex::new(Conn {
            writer: stream,
            reader,
            line: String::new(),
        }),
    });
    let ptr = Box::into_raw(boxed) as *mut c_void;
    // SAFETY: the card just made.
    let resp = unsafe {
        call(
            ptr,
            &Request::Open {
                card_type,
                identifier,
            },
        )
    };
    if resp.r < 0 {
        // SAFETY: made above, not handed out.
        drop(unsafe { Box::from_raw(ptr as *mut Card) });
        return resp.r;
    }
    // SAFETY: the caller's place for the handle.
    unsafe { *card = ptr };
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
    let resp = unsafe { call(card, &req) };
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
    // SAFETY: per the contract.
    let resp = unsafe { task_call(task, &Request::TaskRead) };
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
