//! Quanser's HIL library, loaded at run time (never linked): the C types of the public
//! `hil.h` (checked against an installed header by the ignored `hil_header` test), the
//! calls the port makes, and what a negative `t_error` means.
//!
//! The library is found from `AERO_HIL_LIBRARY`, else `link.hil.library`, else the SDK's
//! `/opt/quanser/lib/libhil.so`, else `libhil.so` through the loader's search path.
//! `msg_get_error_messageA` (the SDK's text for an error code) lives in
//! `libquanser_runtime.so` beside it; it is optional.

use std::ffi::{CStr, CString, c_char, c_void};
use std::fmt;
use std::path::{Path, PathBuf};

use super::config::{LIBRARY_ENV, SDK_LIBRARY};
use super::session::{Board, CallError, HilCall, QERR_HIL_WATCHDOG_CLEAR, TaskStopper};

/// `t_error`: 0 or positive on success, a negative error code on failure.
pub type TError = i32;
/// `t_boolean`: one byte (digital buffers are byte arrays).
pub type TBoolean = c_char;
/// `t_clock`: an `int`-sized enum.
pub type TClock = i32;
/// `t_digital_state`: an `int`-sized enum (not a `t_boolean`).
pub type TDigitalState = i32;
/// `t_buffer_overflow_mode`: an `int`-sized enum.
pub type TBufferOverflowMode = i32;
/// `t_card`, `t_task`: opaque pointers.
pub type TCard = *mut c_void;
/// See [`TCard`].
pub type TTask = *mut c_void;

/// `HARDWARE_CLOCK_0`.
pub const HARDWARE_CLOCK_0: TClock = 0;
/// `DIGITAL_STATE_LOW`.
pub const DIGITAL_STATE_LOW: TDigitalState = 0;
/// `PROPERTY_STRING_MANUFACTURER` … `PROPERTY_STRING_FIRMWARE_VERSION`: product name,
/// model name, serial number and firmware version are 1, 2, 3 and 4.
pub const PROPERTY_STRING_PRODUCT_NAME: i32 = 1;
/// See [`PROPERTY_STRING_PRODUCT_NAME`].
pub const PROPERTY_STRING_SERIAL_NUMBER: i32 = 3;
/// See [`PROPERTY_STRING_PRODUCT_NAME`].
pub const PROPERTY_STRING_FIRMWARE_VERSION: i32 = 4;
/// `ENCODER_QUADRATURE_4X` (`t_encoder_quadrature_mode`, an `int`-sized enum).
pub const ENCODER_QUADRATURE_4X: i32 = 4;
/// `hil_task_start`'s sample count for "until stopped" (`t_uint32`).
pub const INFINITE_SAMPLES: u32 = u32::MAX;

type OpenFn = unsafe extern "C" fn(*const c_char, *const c_char, *mut TCard) -> TError;
type CardFn = unsafe extern "C" fn(TCard) -> TError;
type ReadFn = unsafe extern "C" fn(
    TCard,
    *const u32,
    u32,
    *const u32,
    u32,
    *const u32,
    u32,
    *const u32,
    u32,
    *mut f64,
    *mut i32,
    *mut TBoolean,
    *mut f64,
) -> TError;
type WriteFn = unsafe extern "C" fn(
    TCard,
    *const u32,
    u32,
    *const u32,
    u32,
    *const u32,
    u32,
    *const u32,
    u32,
    *const f64,
    *const f64,
    *const TBoolean,
    *const f64,
) -> TError;
type SetCountsFn = unsafe extern "C" fn(TCard, *const u32, u32, *const i32) -> TError;
type CreateReaderFn = unsafe extern "C" fn(
    TCard,
    u32,
    *const u32,
    u32,
    *const u32,
    u32,
    *const u32,
    u32,
    *const u32,
    u32,
    *mut TTask,
) -> TError;
type OverflowModeFn = unsafe extern "C" fn(TTask, TBufferOverflowMode) -> TError;
type TaskFn = unsafe extern "C" fn(TTask) -> TError;
type TaskStartFn = unsafe extern "C" fn(TTask, TClock, f64, u32) -> TError;
type TaskReadFn =
    unsafe extern "C" fn(TTask, u32, *mut f64, *mut i32, *mut TBoolean, *mut f64) -> TError;
type ExpiryDoubleFn = unsafe extern "C" fn(TCard, *const u32, u32, *const f64) -> TError;
type ExpiryDigitalFn = unsafe extern "C" fn(TCard, *const u32, u32, *const TDigitalState) -> TError;
type WatchdogStartFn = unsafe extern "C" fn(TCard, f64) -> TError;
type DirectionsFn = unsafe extern "C" fn(TCard, *const u32, u32, *const u32, u32) -> TError;
type QuadratureFn = unsafe extern "C" fn(TCard, *const u32, u32, *const i32) -> TError;
type StringPropertyFn = unsafe extern "C" fn(TCard, i32, *mut c_char, usize) -> TError;
type ErrorMessageFn = unsafe extern "C" fn(*const c_char, TError, *mut c_char, usize) -> TError;

macro_rules! hil_table {
    ($($name:ident: $ty:ty),* $(,)?) => {
        /// Every HIL call the port makes, resolved when the library is opened.
        struct Calls { $($name: $ty,)* }

        /// The names of every symbol the port resolves from the HIL library (a library
        /// without one of them is refused at start).
        pub const REQUIRED_SYMBOLS: &[&str] = &[$(stringify!($name)),*];

        impl Calls {
            fn resolve(lib: &libloading::Library) -> Result<Calls, String> {
                // SAFETY: each symbol is declared with the C signature of the public
                // hil.h; a library exporting the name with another signature is not
                // the HIL library.
                unsafe {
                    Ok(Calls { $($name: *lib
                        .get::<$ty>(concat!(stringify!($name), "\0").as_bytes())
                        .map_err(|_| stringify!($name).to_owned())?,)* })
                }
            }
        }
    };
}

hil_table! {
    hil_open: OpenFn,
    hil_close: CardFn,
    hil_read: ReadFn,
    hil_write: WriteFn,
    hil_set_encoder_counts: SetCountsFn,
    hil_task_create_reader: CreateReaderFn,
    hil_task_set_buffer_overflow_mode: OverflowModeFn,
    hil_task_get_buffer_overflows: TaskFn,
    hil_task_start: TaskStartFn,
    hil_task_read: TaskReadFn,
    hil_task_stop: TaskFn,
    hil_task_delete: TaskFn,
    hil_watchdog_set_analog_expiration_state: ExpiryDoubleFn,
    hil_watchdog_set_digital_expiration_state: ExpiryDigitalFn,
    hil_watchdog_set_other_expiration_state: ExpiryDoubleFn,
    hil_watchdog_start: WatchdogStartFn,
    hil_watchdog_reload: CardFn,
    hil_watchdog_stop: CardFn,
    hil_watchdog_clear: CardFn,
    hil_watchdog_is_expired: CardFn,
    hil_set_digital_directions: DirectionsFn,
    hil_set_encoder_quadrature_mode: QuadratureFn,
    hil_get_string_property: StringPropertyFn,
}

/// The optional symbol that gives the SDK's text for an error code.
pub const ERROR_MESSAGE_SYMBOL: &str = "msg_get_error_messageA";

/// Why the library could not be used.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// No library at the path tried.
    #[error(
        "cannot load the Quanser HIL library {tried}: {why} (install Quanser's `quanser-sdk` \
         package, or name the library with {LIBRARY_ENV} or link.hil.library)"
    )]
    Missing {
        /// What was tried, and where it came from.
        tried: String,
        /// What the loader said.
        why: String,
    },
    /// The file is not a whole shared object (truncated, or not an ELF one): loading
    /// it could crash the process (a SIGBUS on the missing pages).
    #[error(
        "the HIL library {path} is not a whole shared object: {why} (reinstall Quanser's \
         `quanser-sdk` package, or name another with {LIBRARY_ENV} or link.hil.library)"
    )]
    NotASharedObject {
        /// The library.
        path: String,
        /// What is wrong with it.
        why: String,
    },
    /// The library lacks a call the port needs.
    #[error(
        "the HIL library {path} has no `{symbol}` (is it Quanser's libhil.so from the \
         `quanser-sdk` package? {LIBRARY_ENV} and link.hil.library name another)"
    )]
    Symbol {
        /// The library.
        path: String,
        /// The missing symbol.
        symbol: String,
    },
}

/// Where the library comes from: `AERO_HIL_LIBRARY`, else `link.hil.library`, else the
/// SDK's path if it exists, else the loader's `libhil.so`. With a description for errors.
pub fn library_path(env: Option<&str>, configured: Option<&str>) -> (PathBuf, String) {
    if let Some(p) = env.filter(|p| !p.is_empty()) {
        return (p.into(), format!("`{p}` (from {LIBRARY_ENV})"));
    }
    if let Some(p) = configured {
        return (p.into(), format!("`{p}` (from link.hil.library)"));
    }
    if Path::new(SDK_LIBRARY).exists() {
        return (
            SDK_LIBRARY.into(),
            format!("`{SDK_LIBRARY}` (the SDK's path)"),
        );
    }
    (
        "libhil.so".into(),
        format!(
            "`libhil.so` through the loader's search path ({SDK_LIBRARY} does not exist, \
             {LIBRARY_ENV} and link.hil.library are not set)"
        ),
    )
}

/// Whether `bytes` is a whole ELF shared object: the magic, a shared-object type, and
/// every segment and the section table inside the file (a truncated library passes
/// `dlopen` and then crashes the process on the pages that are not there).
pub fn whole_shared_object(bytes: &[u8]) -> Result<(), String> {
    if bytes.len() < 64 || bytes[..4] != *b"\x7fELF" {
        return Err(format!("{} bytes without an ELF header", bytes.len()));
    }
    let wide = match bytes[4] {
        1 => false,
        2 => true,
        c => return Err(format!("ELF class {c} is neither 32- nor 64-bit")),
    };
    let little = match bytes[5] {
        1 => true,
        2 => false,
        d => return Err(format!("ELF data encoding {d} is unknown")),
    };
    let int = |at: usize, n: usize| -> Result<u64, String> {
        let b = bytes
            .get(at..at + n)
            .ok_or_else(|| format!("the header ends at {} bytes", bytes.len()))?;
        Ok(b.iter().enumerate().fold(0u64, |v, (i, &x)| {
            let shift = if little { i } else { n - 1 - i } * 8;
            v | (u64::from(x) << shift)
        }))
    };
    let word = if wide { 8 } else { 4 };
    let e_type = int(16, 2)?;
    if e_type != 3 {
        return Err(format!("ELF type {e_type} is not a shared object (3)"));
    }
    let (phoff, shoff) = (int(24 + word, word)?, int(24 + 2 * word, word)?);
    let at = 24 + 3 * word + 4 + 2;
    let (phentsize, phnum) = (int(at, 2)?, int(at + 2, 2)?);
    let (shentsize, shnum) = (int(at + 4, 2)?, int(at + 6, 2)?);
    let len = bytes.len() as u64;
    let need = |what: &str, end: u64| {
        if end > len {
            Err(format!("{len} bytes, but its {what} end at byte {end}"))
        } else {
            Ok(())
        }
    };
    need("program headers", phoff + phentsize * phnum)?;
    need("section headers", shoff + shentsize * shnum)?;
    for i in 0..phnum {
        let h = (phoff + i * phentsize) as usize;
        let (offset, filesz) = if wide {
            (int(h + 8, 8)?, int(h + 32, 8)?)
        } else {
            (int(h + 4, 4)?, int(h + 16, 4)?)
        };
        need("segments", offset + filesz)?;
    }
    Ok(())
}

/// The HIL library, opened, with every call resolved.
pub struct HilLibrary {
    calls: Calls,
    error_message: Option<ErrorMessageFn>,
    path: String,
    // Kept open for the resolved pointers; dropped last.
    _runtime: Option<libloading::Library>,
    _lib: libloading::Library,
}

impl fmt::Debug for HilLibrary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HilLibrary")
            .field("path", &self.path)
            .finish()
    }
}

impl HilLibrary {
    /// Opens the library named by the environment and `configured` (see [`library_path`]).
    pub fn open(configured: Option<&str>) -> Result<HilLibrary, LoadError> {
        let env = std::env::var(LIBRARY_ENV).ok();
        let (path, tried) = library_path(env.as_deref(), configured);
        // A path the loader searches for is not ours to read; a file we name is checked.
        if path.components().count() > 1 || path.exists() {
            match std::fs::read(&path) {
                Ok(bytes) => {
                    if let Err(why) = whole_shared_object(&bytes) {
                        return Err(LoadError::NotASharedObject {
                            path: path.display().to_string(),
                            why,
                        });
                    }
                }
                Err(e) => {
                    return Err(LoadError::Missing {
                        tried,
                        why: e.to_string(),
                    });
                }
            }
        }
        // SAFETY: loading a shared library runs its initialisers; the HIL library is
        // the user's choice of Quanser's SDK (or the project's stand-in).
        let lib = unsafe { libloading::Library::new(&path) }.map_err(|e| LoadError::Missing {
            tried,
            why: e.to_string(),
        })?;
        let shown = path.display().to_string();
        let calls = Calls::resolve(&lib).map_err(|symbol| LoadError::Symbol {
            path: shown.clone(),
            symbol,
        })?;
        let (runtime, error_message) = error_message(&path, &lib);
        Ok(HilLibrary {
            calls,
            error_message,
            path: shown,
            _runtime: runtime,
            _lib: lib,
        })
    }

    /// The library's path as loaded.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The SDK's text for `code`, where the runtime library gives one.
    pub fn message(&self, code: TError) -> Option<String> {
        let f = self.error_message?;
        let mut buf = [0 as c_char; 512];
        // SAFETY: the buffer and its length are ours; the SDK writes a NUL-terminated
        // string of at most that many characters.
        let r = unsafe { f(std::ptr::null(), code, buf.as_mut_ptr(), buf.len()) };
        buf[buf.len() - 1] = 0;
        // SAFETY: NUL-terminated above.
        let text = unsafe { CStr::from_ptr(buf.as_ptr()) }
            .to_string_lossy()
            .trim()
            .to_owned();
        (r >= 0 && !text.is_empty()).then_some(text)
    }

    /// Opens the card: `hil_open(card_type, identifier)`.
    pub fn open_card(&self, card_type: &str, identifier: &str) -> Result<Card<'_>, CallError> {
        let fail = |code| self.error(HilCall::Open, code);
        let ct = CString::new(card_type).map_err(|_| fail(-1))?;
        let id = CString::new(identifier).map_err(|_| fail(-1))?;
        let mut card: TCard = std::ptr::null_mut();
        // SAFETY: two NUL-terminated strings and a place for the handle.
        let r = unsafe { (self.calls.hil_open)(ct.as_ptr(), id.as_ptr(), &mut card) };
        if r < 0 {
            return Err(fail(r));
        }
        Ok(Card {
            lib: self,
            card,
            task: None,
        })
    }

    fn error(&self, call: HilCall, code: TError) -> CallError {
        CallError {
            call,
            code,
            text: self.message(code),
        }
    }
}

/// `msg_get_error_messageA`: from `libquanser_runtime.so` beside the HIL library, else
/// through the loader, else from the HIL library itself.
fn error_message(
    hil: &Path,
    lib: &libloading::Library,
) -> (Option<libloading::Library>, Option<ErrorMessageFn>) {
    const RUNTIME: &str = "libquanser_runtime.so";
    let sym = format!("{ERROR_MESSAGE_SYMBOL}\0");
    let beside = hil.parent().map(|d| d.join(RUNTIME));
    for candidate in beside.into_iter().chain([PathBuf::from(RUNTIME)]) {
        // SAFETY: as for the HIL library.
        if let Ok(rt) = unsafe { libloading::Library::new(&candidate) } {
            // SAFETY: the SDK's declaration of msg_get_error_messageA.
            let f = unsafe { rt.get::<ErrorMessageFn>(sym.as_bytes()) }.map(|s| *s);
            if let Ok(f) = f {
                return (Some(rt), Some(f));
            }
        }
    }
    // SAFETY: as above.
    let f = unsafe { lib.get::<ErrorMessageFn>(sym.as_bytes()) }
        .map(|s| *s)
        .ok();
    (None, f)
}

/// An open card (and its reader task, once created): closed on drop.
pub struct Card<'l> {
    lib: &'l HilLibrary,
    card: TCard,
    task: Option<TTask>,
}

// The handles are used from the one thread that owns the card.
unsafe impl Send for Card<'_> {}

impl Card<'_> {
    fn check(&self, call: HilCall, r: TError) -> Result<i32, CallError> {
        if r < 0 {
            Err(self.lib.error(call, r))
        } else {
            Ok(r)
        }
    }

    fn task(&self, call: HilCall) -> Result<TTask, CallError> {
        self.task.ok_or(CallError {
            call,
            code: -1,
            text: Some("no task was created".into()),
        })
    }
}

fn ptr<T>(s: &[T]) -> *const T {
    if s.is_empty() {
        std::ptr::null()
    } else {
        s.as_ptr()
    }
}

fn len<T>(s: &[T]) -> u32 {
    s.len() as u32
}

/// `hil_task_stop` on a task, for another thread.
struct Stopper {
    stop: TaskFn,
    task: TTask,
}

// `hil_task_stop` is the one call made on the task from another thread, as QUARC's
// Ctrl-C handler makes it; the port deletes the task only after taking the stopper
// back.
unsafe impl Send for Stopper {}

impl Stopper {
    fn stop(&self) {
        // SAFETY: the task lives until the port has taken this back.
        unsafe { (self.stop)(self.task) };
    }
}

impl Board for Card<'_> {
    fn watchdog_clear(&mut self) -> Result<bool, CallError> {
        // SAFETY: an open card.
        let r = unsafe { (self.lib.calls.hil_watchdog_clear)(self.card) };
        if r == -QERR_HIL_WATCHDOG_CLEAR {
            return Ok(false);
        }
        self.check(HilCall::WatchdogClear, r).map(|_| true)
    }

    fn watchdog_is_expired(&mut self) -> Result<bool, CallError> {
        // SAFETY: an open card.
        let r = unsafe { (self.lib.calls.hil_watchdog_is_expired)(self.card) };
        self.check(HilCall::WatchdogIsExpired, r).map(|n| n != 0)
    }

    fn set_digital_directions(&mut self, outputs: &[u32]) -> Result<(), CallError> {
        // SAFETY: no inputs; an output list with its length.
        let r = unsafe {
            (self.lib.calls.hil_set_digital_directions)(
                self.card,
                std::ptr::null(),
                0,
                ptr(outputs),
                len(outputs),
            )
        };
        self.check(HilCall::SetDigitalDirections, r).map(drop)
    }

    fn set_quadrature_4x(&mut self, encoders: &[u32]) -> Result<(), CallError> {
        let modes = vec![ENCODER_QUADRATURE_4X; encoders.len()];
        // SAFETY: a channel list and modes of the same length.
        let r = unsafe {
            (self.lib.calls.hil_set_encoder_quadrature_mode)(
                self.card,
                ptr(encoders),
                len(encoders),
                ptr(&modes),
            )
        };
        self.check(HilCall::SetEncoderQuadratureMode, r).map(drop)
    }

    fn task_stopper(&mut self) -> Option<TaskStopper> {
        let s = Stopper {
            stop: self.lib.calls.hil_task_stop,
            task: self.task?,
        };
        Some(Box::new(move || s.stop()))
    }

    fn string_property(&mut self, property: i32) -> Result<String, CallError> {
        let mut buf = [0 as c_char; 256];
        // SAFETY: our buffer and its size.
        let r = unsafe {
            (self.lib.calls.hil_get_string_property)(
                self.card,
                property,
                buf.as_mut_ptr(),
                buf.len(),
            )
        };
        self.check(HilCall::GetStringProperty, r)?;
        buf[buf.len() - 1] = 0;
        // SAFETY: NUL-terminated above.
        Ok(unsafe { CStr::from_ptr(buf.as_ptr()) }
            .to_string_lossy()
            .into_owned())
    }

    fn set_encoder_counts(&mut self, channels: &[u32], counts: &[i32]) -> Result<(), CallError> {
        // SAFETY: channel and count arrays of the same length.
        let r = unsafe {
            (self.lib.calls.hil_set_encoder_counts)(
                self.card,
                ptr(channels),
                len(channels),
                ptr(counts),
            )
        };
        self.check(HilCall::SetEncoderCounts, r).map(drop)
    }

    fn read(
        &mut self,
        analog: &[u32],
        encoder: &[u32],
        other: &[u32],
        analog_out: &mut [f64],
        encoder_out: &mut [i32],
        other_out: &mut [f64],
    ) -> Result<(), CallError> {
        // SAFETY: every buffer is as long as its channel list.
        let r = unsafe {
            (self.lib.calls.hil_read)(
                self.card,
                ptr(analog),
                len(analog),
                ptr(encoder),
                len(encoder),
                std::ptr::null(),
                0,
                ptr(other),
                len(other),
                analog_out.as_mut_ptr(),
                encoder_out.as_mut_ptr(),
                std::ptr::null_mut(),
                other_out.as_mut_ptr(),
            )
        };
        self.check(HilCall::Read, r).map(drop)
    }

    fn write(
        &mut self,
        analog: &[u32],
        digital: &[u32],
        other: &[u32],
        analog_in: &[f64],
        digital_in: &[bool],
        other_in: &[f64],
    ) -> Result<(), CallError> {
        let bits: Vec<TBoolean> = digital_in.iter().map(|&b| TBoolean::from(b)).collect();
        // SAFETY: every buffer is as long as its channel list.
        let r = unsafe {
            (self.lib.calls.hil_write)(
                self.card,
                ptr(analog),
                len(analog),
                std::ptr::null(),
                0,
                ptr(digital),
                len(digital),
                ptr(other),
                len(other),
                ptr(analog_in),
                std::ptr::null(),
                ptr(&bits),
                ptr(other_in),
            )
        };
        self.check(HilCall::Write, r).map(drop)
    }

    fn create_reader(
        &mut self,
        samples_in_buffer: u32,
        analog: &[u32],
        encoder: &[u32],
        other: &[u32],
        overflow_mode: i32,
    ) -> Result<(), CallError> {
        let mut task: TTask = std::ptr::null_mut();
        // SAFETY: channel lists with their lengths, a place for the handle.
        let r = unsafe {
            (self.lib.calls.hil_task_create_reader)(
                self.card,
                samples_in_buffer,
                ptr(analog),
                len(analog),
                ptr(encoder),
                len(encoder),
                std::ptr::null(),
                0,
                ptr(other),
                len(other),
                &mut task,
            )
        };
        self.check(HilCall::TaskCreateReader, r)?;
        self.task = Some(task);
        // SAFETY: the task just created.
        let r = unsafe { (self.lib.calls.hil_task_set_buffer_overflow_mode)(task, overflow_mode) };
        self.check(HilCall::TaskSetBufferOverflowMode, r).map(drop)
    }

    fn start_task(&mut self, frequency_hz: f64) -> Result<(), CallError> {
        let task = self.task(HilCall::TaskStart)?;
        // SAFETY: a live task.
        let r = unsafe {
            (self.lib.calls.hil_task_start)(task, HARDWARE_CLOCK_0, frequency_hz, INFINITE_SAMPLES)
        };
        self.check(HilCall::TaskStart, r).map(drop)
    }

    fn task_read(
        &mut self,
        analog_out: &mut [f64],
        encoder_out: &mut [i32],
        other_out: &mut [f64],
    ) -> Result<(), CallError> {
        let task = self.task(HilCall::TaskRead)?;
        // SAFETY: buffers for one sample of the task's channels.
        let r = unsafe {
            (self.lib.calls.hil_task_read)(
                task,
                1,
                analog_out.as_mut_ptr(),
                encoder_out.as_mut_ptr(),
                std::ptr::null_mut(),
                other_out.as_mut_ptr(),
            )
        };
        self.check(HilCall::TaskRead, r).map(drop)
    }

    fn buffer_overflows(&mut self) -> Result<u64, CallError> {
        let task = self.task(HilCall::TaskGetBufferOverflows)?;
        // SAFETY: a live task.
        let r = unsafe { (self.lib.calls.hil_task_get_buffer_overflows)(task) };
        self.check(HilCall::TaskGetBufferOverflows, r)
            .map(|n| n as u64)
    }

    fn expire_analog_at_zero(&mut self, channels: &[u32]) -> Result<(), CallError> {
        let zero_volts = vec![0.0; channels.len()];
        // SAFETY: a channel list with states of the same length.
        let r = unsafe {
            (self.lib.calls.hil_watchdog_set_analog_expiration_state)(
                self.card,
                ptr(channels),
                len(channels),
                ptr(&zero_volts),
            )
        };
        self.check(HilCall::WatchdogSetAnalogExpirationState, r)
            .map(drop)
    }

    fn expire_digital_low(&mut self, channels: &[u32]) -> Result<(), CallError> {
        let low = vec![DIGITAL_STATE_LOW; channels.len()];
        // SAFETY: a channel list with states of the same length.
        let r = unsafe {
            (self.lib.calls.hil_watchdog_set_digital_expiration_state)(
                self.card,
                ptr(channels),
                len(channels),
                ptr(&low),
            )
        };
        self.check(HilCall::WatchdogSetDigitalExpirationState, r)
            .map(drop)
    }

    fn expire_other(&mut self, channels: &[u32], values: &[f64]) -> Result<(), CallError> {
        // SAFETY: a channel list with values of the same length.
        let r = unsafe {
            (self.lib.calls.hil_watchdog_set_other_expiration_state)(
                self.card,
                ptr(channels),
                len(channels),
                ptr(values),
            )
        };
        self.check(HilCall::WatchdogSetOtherExpirationState, r)
            .map(drop)
    }

    fn start_watchdog(&mut self, timeout_s: f64) -> Result<(), CallError> {
        // SAFETY: an open card.
        let r = unsafe { (self.lib.calls.hil_watchdog_start)(self.card, timeout_s) };
        self.check(HilCall::WatchdogStart, r).map(drop)
    }

    fn reload_watchdog(&mut self) -> Result<bool, CallError> {
        // SAFETY: an open card.
        let r = unsafe { (self.lib.calls.hil_watchdog_reload)(self.card) };
        self.check(HilCall::WatchdogReload, r).map(|n| n == 1)
    }

    fn stop_watchdog(&mut self) -> Result<(), CallError> {
        // SAFETY: an open card.
        let r = unsafe { (self.lib.calls.hil_watchdog_stop)(self.card) };
        self.check(HilCall::WatchdogStop, r).map(drop)
    }

    fn stop_task(&mut self) -> Result<(), CallError> {
        let Some(task) = self.task else {
            return Ok(());
        };
        // SAFETY: a live task.
        let r = unsafe { (self.lib.calls.hil_task_stop)(task) };
        self.check(HilCall::TaskStop, r).map(drop)
    }

    fn delete_task(&mut self) -> Result<(), CallError> {
        let Some(task) = self.task.take() else {
            return Ok(());
        };
        // SAFETY: a live task, deleted once.
        let r = unsafe { (self.lib.calls.hil_task_delete)(task) };
        self.check(HilCall::TaskDelete, r).map(drop)
    }
}

impl Drop for Card<'_> {
    fn drop(&mut self) {
        let _ = self.stop_task();
        let _ = self.delete_task();
        // SAFETY: the card, closed once.
        unsafe { (self.lib.calls.hil_close)(self.card) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_library_comes_from_the_variable_then_the_config_then_the_sdk_then_the_loader() {
        let (p, why) = library_path(Some("/x/env.so"), Some("/x/cfg.so"));
        assert_eq!(
            (p.to_str(), why.as_str()),
            (Some("/x/env.so"), "`/x/env.so` (from AERO_HIL_LIBRARY)")
        );
        // An empty variable is no variable.
        let (p, why) = library_path(Some(""), Some("/x/cfg.so"));
        assert_eq!(
            (p.to_str(), why.as_str()),
            (Some("/x/cfg.so"), "`/x/cfg.so` (from link.hil.library)")
        );
        let (p, why) = library_path(None, None);
        if Path::new(SDK_LIBRARY).exists() {
            assert_eq!(p.to_str(), Some(SDK_LIBRARY));
        } else {
            assert_eq!(p.to_str(), Some("libhil.so"));
            assert!(why.contains("loader's search path"), "{why}");
        }
    }

    #[test]
    fn a_missing_library_names_the_path_the_variable_and_the_package() {
        let e = LoadError::Missing {
            tried: "`/nowhere/libhil.so` (from link.hil.library)".into(),
            why: "not found".into(),
        };
        let msg = e.to_string();
        for part in ["/nowhere/libhil.so", "AERO_HIL_LIBRARY", "quanser-sdk"] {
            assert!(msg.contains(part), "{msg}");
        }
    }

    #[test]
    fn a_truncated_library_is_not_a_whole_shared_object() {
        let exe = std::fs::read(std::env::current_exe().unwrap()).unwrap();
        // The test binary is an executable (ET_EXEC or, PIE, ET_DYN); a libc is a
        // shared object for sure.
        let libc = [
            "/lib/x86_64-linux-gnu/libc.so.6",
            "/lib/aarch64-linux-gnu/libc.so.6",
            "/usr/lib/libc.so.6",
        ]
        .into_iter()
        .find_map(|p| std::fs::read(p).ok());
        if let Some(libc) = libc {
            assert_eq!(whole_shared_object(&libc), Ok(()));
            let cut = whole_shared_object(&libc[..20_000]).unwrap_err();
            assert!(cut.contains("20000 bytes, but its"), "{cut}");
        }
        let e = whole_shared_object(&exe[..10]).unwrap_err();
        assert!(e.contains("without an ELF header"), "{e}");
        assert!(whole_shared_object(b"#!/bin/sh\n").is_err());
    }
}
