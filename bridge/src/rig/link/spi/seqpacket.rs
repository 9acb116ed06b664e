//! `spi-sim:PATH`: the SPI bus as a Unix-domain `SOCK_SEQPACKET` connection. Per
//! transaction the host sends one packet of the MOSI bytes and the peer answers one
//! packet of exactly as many MISO bytes; the peer never speaks first.
//!
//! std has no seqpacket sockets; `nix` gives them without hand-written `unsafe`.

use std::io;
use std::os::fd::{AsFd, AsRawFd, FromRawFd, OwnedFd};
use std::path::Path;
use std::time::Duration;

use nix::errno::Errno;
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::sys::socket::{
    AddressFamily, Backlog, MsgFlags, SockFlag, SockType, UnixAddr, accept, bind, connect, listen,
    recv, send, socket,
};

use super::{BusError, BusResult, Frame, SpiBus, TRANSACTION_LEN};

fn seqpacket_socket() -> io::Result<OwnedFd> {
    Ok(socket(
        AddressFamily::Unix,
        SockType::SeqPacket,
        SockFlag::SOCK_CLOEXEC,
        None,
    )?)
}

/// Waits until `fd` is readable or `timeout` passes; `Ok(false)` on timeout.
fn wait_readable(fd: &OwnedFd, timeout: Duration) -> io::Result<bool> {
    let ms = u16::try_from(timeout.as_millis().max(1)).unwrap_or(u16::MAX);
    let mut fds = [PollFd::new(fd.as_fd(), PollFlags::POLLIN)];
    loop {
        match poll(&mut fds, PollTimeout::from(ms)) {
            Ok(0) => return Ok(false),
            Ok(_) => return Ok(true),
            Err(Errno::EINTR) => continue,
            Err(e) => return Err(e.into()),
        }
    }
}

/// One packet into `buf`: its length, 0 meaning the peer closed. A packet longer than
/// `buf` is cut (and reported by its full length, thanks to `MSG_TRUNC`).
fn recv_packet(fd: &OwnedFd, buf: &mut [u8], flags: MsgFlags) -> io::Result<usize> {
    loop {
        match recv(fd.as_raw_fd(), buf, flags | MsgFlags::MSG_TRUNC) {
            Err(Errno::EINTR) => continue,
            r => return Ok(r?),
        }
    }
}

fn send_packet(fd: &OwnedFd, bytes: &[u8]) -> io::Result<()> {
    loop {
        match send(fd.as_raw_fd(), bytes, MsgFlags::MSG_NOSIGNAL) {
            Err(Errno::EINTR) => continue,
            Err(e) => return Err(e.into()),
            Ok(_) => return Ok(()),
        }
    }
}

/// The host's end of a simulated SPI bus.
#[derive(Debug)]
pub struct SeqpacketBus {
    fd: OwnedFd,
    /// A transaction went out and its answer has not come back yet: send nothing new
    /// until it has, so the peer never has a queue of stale commands to work through.
    outstanding: bool,
    late_replies: u64,
}

impl SeqpacketBus {
    /// Connects to the peer listening at `path`.
    pub fn connect(path: &Path) -> io::Result<SeqpacketBus> {
        let fd = seqpacket_socket()?;
        let addr = UnixAddr::new(path)?;
        connect(fd.as_raw_fd(), &addr)?;
        Ok(SeqpacketBus {
            fd,
            outstanding: false,
            late_replies: 0,
        })
    }

    /// Answers that came back after their transaction had timed out (and were dropped).
    pub fn late_replies(&self) -> u64 {
        self.late_replies
    }

    fn read_answer(&mut self, miso: &mut Frame) -> Result<(), BusError> {
        let n = recv_packet(&self.fd, miso, MsgFlags::empty())?;
        self.outstanding = false;
        match n {
            0 => Err(BusError::Closed),
            TRANSACTION_LEN => Ok(()),
            got => Err(BusError::Short { got }),
        }
    }
}

fn closed_or(e: io::Error) -> BusError {
    match e.raw_os_error() {
        Some(code) if code == Errno::EPIPE as i32 || code == Errno::ECONNRESET as i32 => {
            BusError::Closed
        }
        _ => BusError::Io(e),
    }
}

impl SpiBus for SeqpacketBus {
    fn transfer(&mut self, mosi: &Frame, miso: &mut Frame, timeout: Duration) -> BusResult {
        if self.outstanding {
            // The last answer is late: take it if it has come, else stay silent.
            if !wait_readable(&self.fd, Duration::ZERO)? {
                return Err(BusError::Timeout(timeout));
            }
            let mut stale = [0u8; TRANSACTION_LEN];
            self.read_answer(&mut stale)?;
            self.late_replies += 1;
        }
        send_packet(&self.fd, mosi).map_err(closed_or)?;
        self.outstanding = true;
        if !wait_readable(&self.fd, timeout)? {
            return Err(BusError::Timeout(timeout));
        }
        self.read_answer(miso).map_err(|e| match e {
            BusError::Io(io) => closed_or(io),
            e => e,
        })
    }

    /// Queued behind an unanswered transaction if need be: a silent peer that wakes
    /// up works through the stale one and then this one, so this one has the last word.
    fn final_transfer(&mut self, mosi: &Frame, miso: &mut Frame, timeout: Duration) -> BusResult {
        let owed = std::mem::replace(&mut self.outstanding, false);
        send_packet(&self.fd, mosi).map_err(closed_or)?;
        for _ in 0..=u8::from(owed) {
            if !wait_readable(&self.fd, timeout)? {
                return Err(BusError::Timeout(timeout));
            }
            self.read_answer(miso)?;
        }
        Ok(())
    }
}

/// The peer's end: listens at a path and accepts hosts one at a time.
#[derive(Debug)]
pub struct SeqpacketListener {
    fd: OwnedFd,
}

impl SeqpacketListener {
    /// Listens at `path` (which must not exist).
    pub fn bind(path: &Path) -> io::Result<SeqpacketListener> {
        let fd = seqpacket_socket()?;
        bind(fd.as_raw_fd(), &UnixAddr::new(path)?)?;
        listen(&fd, Backlog::new(4).map_err(io::Error::from)?)?;
        Ok(SeqpacketListener { fd })
    }

    /// Waits at most `timeout` for a host; `Ok(None)` on timeout.
    pub fn accept(&self, timeout: Duration) -> io::Result<Option<SeqpacketPeer>> {
        if !wait_readable(&self.fd, timeout)? {
            return Ok(None);
        }
        let raw = accept(self.fd.as_raw_fd())?;
        // SAFETY: `accept` just returned this descriptor and nothing else owns it.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
        Ok(Some(SeqpacketPeer { fd }))
    }
}

/// What the peer's [`SeqpacketPeer::next`] got.
#[derive(Debug, PartialEq, Eq)]
pub enum PeerEvent {
    /// A whole MOSI transaction.
    Transaction(Box<Frame>),
    /// A packet of the wrong size (dropped; the peer must still answer something).
    Malformed(usize),
    /// Nothing within the timeout.
    Idle,
    /// The host went away.
    Closed,
}

/// One host connected to the peer.
#[derive(Debug)]
pub struct SeqpacketPeer {
    fd: OwnedFd,
}

impl SeqpacketPeer {
    /// The next packet from the host, waiting at most `timeout`.
    pub fn next(&mut self, timeout: Duration) -> io::Result<PeerEvent> {
        if !wait_readable(&self.fd, timeout)? {
            return Ok(PeerEvent::Idle);
        }
        let mut buf = [0u8; TRANSACTION_LEN];
        match recv_packet(&self.fd, &mut buf, MsgFlags::empty()) {
            Ok(0) => Ok(PeerEvent::Closed),
            Ok(TRANSACTION_LEN) => Ok(PeerEvent::Transaction(Box::new(buf))),
            Ok(n) => Ok(PeerEvent::Malformed(n)),
            Err(e) if e.raw_os_error() == Some(Errno::ECONNRESET as i32) => Ok(PeerEvent::Closed),
            Err(e) => Err(e),
        }
    }

    /// Answers the host's last transaction.
    pub fn answer(&mut self, miso: &Frame) -> io::Result<()> {
        send_packet(&self.fd, miso)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_answer_per_transaction_and_silence_times_out() {
        let dir = std::env::temp_dir().join(format!("aero-seqpacket-{}", std::process::id()));
        let _ = std::fs::remove_file(&dir);
        let listener = SeqpacketListener::bind(&dir).unwrap();
        let mut host = SeqpacketBus::connect(&dir).unwrap();
        let mut peer = listener.accept(Duration::from_secs(1)).unwrap().unwrap();
        let mosi = [7u8; TRANSACTION_LEN];
        let mut miso = [0u8; TRANSACTION_LEN];
        // Silent peer: the host times out, then sends nothing new while it is owed one.
        let t = Duration::from_millis(5);
        assert!(matches!(
            host.transfer(&mosi, &mut miso, t),
            Err(BusError::Timeout(_))
        ));
        assert!(matches!(
            host.transfer(&mosi, &mut miso, t),
            Err(BusError::Timeout(_))
        ));
        assert_eq!(
            peer.next(t).unwrap(),
            PeerEvent::Transaction(Box::new(mosi))
        );
        assert_eq!(peer.next(t).unwrap(), PeerEvent::Idle);
        // The late answer is dropped; the next transaction gets its own.
        peer.answer(&[1; TRANSACTION_LEN]).unwrap();
        let peer_thread = std::thread::spawn(move || {
            let got = peer.next(Duration::from_secs(2)).unwrap();
            peer.answer(&[2; TRANSACTION_LEN]).unwrap();
            (got, peer)
        });
        host.transfer(&[9; TRANSACTION_LEN], &mut miso, Duration::from_secs(2))
            .unwrap();
        assert_eq!(miso, [2; TRANSACTION_LEN]);
        assert_eq!(host.late_replies(), 1);
        let (got, mut peer) = peer_thread.join().unwrap();
        assert_eq!(got, PeerEvent::Transaction(Box::new([9; TRANSACTION_LEN])));
        drop(host);
        assert_eq!(peer.next(t).unwrap(), PeerEvent::Closed);
        let _ = std::fs::remove_file(&dir);
    }
}
