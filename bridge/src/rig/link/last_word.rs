//! The last word to the rig when the process dies where no clean stop can run: an
//! abort (SIGABRT), SIGSYS, SIGTRAP, or a fault in the process (SIGSEGV, SIGBUS,
//! SIGILL, SIGFPE). A port that can be spoken to from a signal handler keeps a 0 V
//! word ready ([`prepare`]): on our framed links a 0 V, motors-disabled command frame
//! with the next sequence number, written with write(2) on the link's fd; on an SPI
//! panel its 0 V transaction (spi-sim: a send on the seqpacket fd, which write(2) is;
//! spidev: the `SPI_IOC_MESSAGE` ioctl). The handler ([`install`]) writes it, puts
//! the signal's previous disposition back and raises it again, so the process ends as
//! it would have (core dump, Rust's stack-overflow message, the exit status). No
//! allocation, lock or library call happens in the handler: only write(2) or ioctl(2),
//! sigaction(2) and raise(3).
//!
//! A HIL board gets no word here (its vendor library may not be called from a
//! handler): the board's watchdog stops the motors. Nor does CAN (a message spans
//! several frames), nor the built-in rig (in the process itself).
//!
//! The word is kept in two buffers: the loop writes the one not in use, then makes it
//! the one in use, so a handler on any thread reads a whole word.

use std::cell::UnsafeCell;
use std::os::fd::RawFd;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU8, AtomicUsize, Ordering};

/// The longest word a port keeps (a frame of ours is at most 40 bytes; an SPI
/// transaction of the panel 32).
pub const MAX_WORD: usize = 64;

/// How the word goes out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Medium {
    /// write(2) on the fd: a serial port, a connected UDP socket, a seqpacket socket.
    Write,
    /// One full-duplex transfer on a spidev fd at this clock (Hz) and word size.
    SpiDev { speed_hz: u32, bits_per_word: u8 },
}

const NONE: u8 = 0;
const WRITE: u8 = 1;
const SPIDEV: u8 = 2;

struct Word {
    len: AtomicUsize,
    bytes: UnsafeCell<[u8; MAX_WORD]>,
}

// SAFETY: `bytes` is written only by `prepare` into the buffer not in use (see the
// module docs) and read only by the handler from the buffer in use.
unsafe impl Sync for Word {}

static WORDS: [Word; 2] = [
    Word {
        len: AtomicUsize::new(0),
        bytes: UnsafeCell::new([0; MAX_WORD]),
    },
    Word {
        len: AtomicUsize::new(0),
        bytes: UnsafeCell::new([0; MAX_WORD]),
    },
];
/// Which of [`WORDS`] is in use.
static IN_USE: AtomicUsize = AtomicUsize::new(0);
/// The fd the word goes to (-1: none), how, and the spidev clock.
static FD: AtomicI32 = AtomicI32::new(-1);
static MEDIUM: AtomicU8 = AtomicU8::new(NONE);
static SPI_SPEED_HZ: AtomicI32 = AtomicI32::new(0);
static SPI_BITS: AtomicU8 = AtomicU8::new(8);
/// Set by [`install`]: until then ports keep no word (nothing would say it).
static ENABLED: AtomicBool = AtomicBool::new(false);
/// The previous dispositions, restored before the signal is raised again.
static PREVIOUS: [AtomicUsize; SIGNALS.len()] = [const { AtomicUsize::new(0) }; SIGNALS.len()];
static mut PREVIOUS_ACTIONS: [std::mem::MaybeUninit<libc::sigaction>; SIGNALS.len()] =
    [const { std::mem::MaybeUninit::uninit() }; SIGNALS.len()];

/// The signals that end the process with no clean stop possible.
pub const SIGNALS: [libc::c_int; 7] = [
    libc::SIGABRT,
    libc::SIGSYS,
    libc::SIGTRAP,
    libc::SIGSEGV,
    libc::SIGBUS,
    libc::SIGILL,
    libc::SIGFPE,
];

/// Whether a port should keep its word ready: [`install`] was called.
pub fn enabled() -> bool {
    ENABLED.load(Ordering::Relaxed)
}

/// Keeps `word` ready for `fd`, once [`install`]ed: what the handler sends if the
/// process dies now. A word longer than [`MAX_WORD`] is not kept (the previous one
/// is forgotten).
pub fn prepare(fd: RawFd, medium: Medium, word: &[u8]) {
    if enabled() {
        keep(fd, medium, word);
    }
}

fn keep(fd: RawFd, medium: Medium, word: &[u8]) {
    if word.len() > MAX_WORD {
        forget();
        return;
    }
    let next = 1 - IN_USE.load(Ordering::Relaxed);
    // SAFETY: the buffer not in use; only this function writes, from the loop.
    unsafe {
        let buf = &mut *WORDS[next].bytes.get();
        buf[..word.len()].copy_from_slice(word);
    }
    WORDS[next].len.store(word.len(), Ordering::Relaxed);
    let kind = match medium {
        Medium::Write => WRITE,
        Medium::SpiDev {
            speed_hz,
            bits_per_word,
        } => {
            SPI_SPEED_HZ.store(speed_hz as i32, Ordering::Relaxed);
            SPI_BITS.store(bits_per_word, Ordering::Relaxed);
            SPIDEV
        }
    };
    FD.store(fd, Ordering::Relaxed);
    MEDIUM.store(kind, Ordering::Relaxed);
    IN_USE.store(next, Ordering::Release);
}

/// No word any more (the link that kept one closed: its fd may be reused).
pub fn forget() {
    MEDIUM.store(NONE, Ordering::Release);
    FD.store(-1, Ordering::Release);
}

/// Forgets the word if it was for `fd` (a link closing).
pub fn forget_fd(fd: RawFd) {
    if FD.load(Ordering::Acquire) == fd {
        forget();
    }
}

/// Whether a word is kept (for tests and the summary).
pub fn ready() -> bool {
    MEDIUM.load(Ordering::Acquire) != NONE
}

/// Sends the word kept, if any. Async-signal-safe.
fn say() {
    let medium = MEDIUM.load(Ordering::Acquire);
    let fd = FD.load(Ordering::Acquire);
    if medium == NONE || fd < 0 {
        return;
    }
    let w = &WORDS[IN_USE.load(Ordering::Acquire)];
    let len = w.len.load(Ordering::Acquire);
    let bytes = w.bytes.get() as *const u8;
    // SAFETY: fd and a buffer of `len` bytes; write(2) and ioctl(2) are
    // async-signal-safe. A failure changes nothing: the process is ending anyway.
    unsafe {
        match medium {
            WRITE => {
                let _ = libc::write(fd, bytes.cast(), len);
            }
            SPIDEV => {
                let mut rx = [0u8; MAX_WORD];
                let xfer = SpiIocTransfer {
                    tx_buf: bytes as u64,
                    rx_buf: rx.as_mut_ptr() as u64,
                    len: len as u32,
                    speed_hz: SPI_SPEED_HZ.load(Ordering::Relaxed) as u32,
                    delay_usecs: 0,
                    bits_per_word: SPI_BITS.load(Ordering::Relaxed),
                    cs_change: 0,
                    tx_nbits: 0,
                    rx_nbits: 0,
                    word_delay_usecs: 0,
                    pad: 0,
                };
                let _ = libc::ioctl(fd, SPI_IOC_MESSAGE_1, &xfer);
            }
            _ => {}
        }
    }
}

/// `struct spi_ioc_transfer` of `linux/spi/spidev.h`.
#[repr(C)]
struct SpiIocTransfer {
    tx_buf: u64,
    rx_buf: u64,
    len: u32,
    speed_hz: u32,
    delay_usecs: u16,
    bits_per_word: u8,
    cs_change: u8,
    tx_nbits: u8,
    rx_nbits: u8,
    word_delay_usecs: u8,
    pad: u8,
}

/// `SPI_IOC_MESSAGE(1)`: `_IOW('k', 0, char[32])`.
const SPI_IOC_MESSAGE_1: libc::c_ulong = (1 << 30) | (32 << 16) | ((b'k' as libc::c_ulong) << 8);

extern "C" fn on_fatal(sig: libc::c_int) {
    say();
    // The disposition before ours, then the signal again: it is blocked while this
    // runs, so it is delivered (and ends the process as it would have) on return.
    if let Some(i) = SIGNALS.iter().position(|&s| s == sig)
        && PREVIOUS[i].load(Ordering::Acquire) == 1
    {
        // SAFETY: written once by `install` before PREVIOUS[i] was set.
        unsafe {
            let old = (*std::ptr::addr_of!(PREVIOUS_ACTIONS))[i].as_ptr();
            libc::sigaction(sig, old, std::ptr::null_mut());
        }
    } else {
        // SAFETY: SIG_DFL for a signal: always valid.
        unsafe {
            libc::signal(sig, libc::SIG_DFL);
        }
    }
    // SAFETY: raise is async-signal-safe.
    unsafe {
        libc::raise(sig);
    }
}

/// Puts the handler on [`SIGNALS`] (once per process; later calls do nothing). On
/// the alternate stack where the thread has one (Rust gives every thread one for
/// its stack-overflow message), so a stack overflow still gets its last word.
pub fn install() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        for (i, &sig) in SIGNALS.iter().enumerate() {
            // SAFETY: a zeroed sigaction with our handler; the old one is kept in
            // PREVIOUS_ACTIONS[i] before PREVIOUS[i] says so.
            unsafe {
                let mut new: libc::sigaction = std::mem::zeroed();
                new.sa_sigaction = on_fatal as extern "C" fn(libc::c_int) as usize;
                new.sa_flags = libc::SA_ONSTACK;
                libc::sigemptyset(&mut new.sa_mask);
                let old = (*std::ptr::addr_of_mut!(PREVIOUS_ACTIONS))[i].as_mut_ptr();
                if libc::sigaction(sig, &new, old) == 0 {
                    PREVIOUS[i].store(1, Ordering::Release);
                }
            }
        }
        ENABLED.store(true, Ordering::Relaxed);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_word_kept_is_the_last_prepared_whole() {
        let (a, b) = std::os::unix::net::UnixDatagram::pair().unwrap();
        use std::os::fd::AsRawFd;
        keep(a.as_raw_fd(), Medium::Write, b"first word");
        keep(a.as_raw_fd(), Medium::Write, b"0 V");
        assert!(ready());
        say();
        let mut buf = [0u8; 64];
        let n = b.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"0 V");
        // Too long to keep: nothing is said rather than a stale word.
        keep(a.as_raw_fd(), Medium::Write, &[1; MAX_WORD + 1]);
        assert!(!ready());
        keep(a.as_raw_fd(), Medium::Write, b"again");
        forget_fd(a.as_raw_fd() + 1000);
        assert!(ready(), "another fd closing keeps the word");
        forget_fd(a.as_raw_fd());
        assert!(!ready());
        b.set_nonblocking(true).unwrap();
        say();
        assert!(b.recv(&mut buf).is_err(), "a forgotten word is not said");
    }
}
