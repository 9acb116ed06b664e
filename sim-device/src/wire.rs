//! The device's end of the wire.
//!
//! A [`Link`] from `aero_bridge` works (in-memory for a rig in the daemon's process, or
//! CAN), but it only sends whole, correct frames. The device also has its own byte-level
//! transports for serial ports (a pty included) and UDP, built like a firmware would be:
//! on `rig::proto` alone. They can put a damaged frame on the wire, which is what
//! corruption injection needs, and they check the bridge's host side against an
//! independent device side.

use std::io;
use std::net::SocketAddr;
use std::time::Duration;

use aero_bridge::rig::link::{Link, LinkError};
use aero_bridge::rig::proto::serial::MAX_WIRE_LEN;
use aero_bridge::rig::proto::{FrameDecoder, FrameError, Message, encode_frame_into};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::UdpSocket;
use tokio_serial::{SerialPort, SerialStream};

use crate::faults::flip_bit_in_frame;

/// A write that cannot finish in this time is given up: nobody is reading the port
/// (no host has opened the pty yet, or it went away), and a real UART would drop bytes
/// rather than stop the device's clock. Long enough that a host merely descheduled on
/// a busy machine loses nothing.
const WRITE_TIMEOUT: Duration = Duration::from_millis(500);

/// Once a write has timed out, writes get only this long until the host is heard from
/// again, so that a port nobody reads costs the device's loop next to nothing.
const WRITE_TIMEOUT_NO_READER: Duration = Duration::from_millis(1);

/// Largest datagram / read chunk taken at once.
const RX_CHUNK: usize = 2048;

/// Frame counts of a wire.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WireCounters {
    /// Frames received, good or bad.
    pub frames_in: u64,
    /// Frames sent (damaged ones included).
    pub frames_out: u64,
    /// Received frames thrown away: CRC, framing, malformed content.
    pub rx_errors: u64,
    /// Writes given up because nobody read the port.
    pub tx_overflows: u64,
}

/// How a send went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sent {
    /// On the wire (possibly damaged, as asked).
    Yes,
    /// Not sent: no UDP host has spoken yet, or the port is not being read.
    NoPeer,
    /// Asked to damage the frame, but the transport only sends good frames (a bridge
    /// [`Link`]): not sent, so that the host still sees a lost frame.
    CannotCorrupt,
}

/// The device's end of the wire: see the module docs.
#[derive(Debug)]
pub struct Wire {
    kind: Kind,
    counters: WireCounters,
}

#[derive(Debug)]
enum Kind {
    Link(Link),
    Stream {
        port: SerialStream,
        /// A pty's other end, held open so that the port stays usable (and reads do not
        /// fail) while no host has it open.
        _slave: Option<SerialStream>,
        rx: ByteRx,
        /// A write timed out and nothing has been read since.
        unread: bool,
    },
    Udp {
        socket: UdpSocket,
        /// The host to answer: the sender of the last good frame.
        peer: Option<SocketAddr>,
        from: Option<SocketAddr>,
        rx: ByteRx,
    },
}

/// Received bytes not yet decoded, kept here so that `recv` can be cancelled at its
/// await without losing anything.
struct ByteRx {
    buf: Box<[u8; RX_CHUNK]>,
    start: usize,
    end: usize,
    decoder: FrameDecoder,
}

impl std::fmt::Debug for ByteRx {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ByteRx")
            .field("pending", &(self.end - self.start))
            .finish_non_exhaustive()
    }
}

impl ByteRx {
    fn new() -> Self {
        ByteRx {
            buf: Box::new([0; RX_CHUNK]),
            start: 0,
            end: 0,
            decoder: FrameDecoder::new(),
        }
    }

    fn next(&mut self) -> Option<Result<Message, FrameError>> {
        while self.start < self.end {
            let byte = self.buf[self.start];
            self.start += 1;
            if let Some(outcome) = self.decoder.push_byte(byte) {
                return Some(outcome);
            }
        }
        None
    }
}

impl From<Link> for Wire {
    fn from(link: Link) -> Self {
        Wire::new(Kind::Link(link))
    }
}

impl Wire {
    fn new(kind: Kind) -> Self {
        Wire {
            kind,
            counters: WireCounters::default(),
        }
    }

    /// A serial port the caller opened.
    pub fn serial(port: SerialStream) -> Self {
        Wire::new(Kind::Stream {
            port,
            _slave: None,
            rx: ByteRx::new(),
            unread: false,
        })
    }

    /// Opens the serial port at `path`, raw 8N1.
    pub fn open_serial(path: &str, baud: u32) -> Result<Self, LinkError> {
        use tokio_serial::SerialPortBuilderExt;
        let port = tokio_serial::new(path, baud)
            .data_bits(tokio_serial::DataBits::Eight)
            .parity(tokio_serial::Parity::None)
            .stop_bits(tokio_serial::StopBits::One)
            .flow_control(tokio_serial::FlowControl::None)
            .open_native_async()
            .map_err(|e| LinkError::Open {
                uri: format!("serial:{path}?baud={baud}"),
                source: e.into(),
            })?;
        Ok(Wire::serial(port))
    }

    /// A new pseudo-terminal: the device serves on one end; the other end's path (to give
    /// to the host as `serial:PATH`) is returned.
    pub fn pty() -> Result<(Self, String), LinkError> {
        let open_err = |source| LinkError::Open {
            uri: "a new pty".into(),
            source,
        };
        // Neither end is locked (no TIOCEXCL, no flock), so the host can open the path
        // exclusively itself, and again after it closed it (its close clears TIOCEXCL).
        let (master, slave) = SerialStream::pair().map_err(|e| open_err(e.into()))?;
        let path = slave
            .name()
            .ok_or_else(|| open_err(io::Error::other("the pty has no path")))?;
        let wire = Wire::new(Kind::Stream {
            port: master,
            _slave: Some(slave),
            rx: ByteRx::new(),
            unread: false,
        });
        Ok((wire, path))
    }

    /// Binds a UDP socket at `addr` (port 0 picks a free one) and answers whoever last
    /// sent it a good frame.
    pub async fn bind_udp(addr: &str) -> Result<Self, LinkError> {
        let socket = UdpSocket::bind(addr)
            .await
            .map_err(|source| LinkError::Open {
                uri: format!("udp:{addr}"),
                source,
            })?;
        Ok(Wire::new(Kind::Udp {
            socket,
            peer: None,
            from: None,
            rx: ByteRx::new(),
        }))
    }

    /// The bound address of a UDP wire.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        match &self.kind {
            Kind::Udp { socket, .. } => socket.local_addr().ok(),
            Kind::Link(link) => link.local_addr(),
            Kind::Stream { .. } => None,
        }
    }

    /// Frame counts so far.
    pub fn counters(&self) -> WireCounters {
        match &self.kind {
            Kind::Link(link) => {
                let c = link.counters();
                WireCounters {
                    frames_in: c.frames_in,
                    frames_out: c.frames_out,
                    rx_errors: c.crc_errors + c.framing_errors + c.malformed,
                    tx_overflows: 0,
                }
            }
            _ => self.counters,
        }
    }

    /// The next good message; bad frames are counted and skipped. Cancel-safe.
    pub async fn recv(&mut self) -> Result<Message, LinkError> {
        let counters = &mut self.counters;
        match &mut self.kind {
            Kind::Link(link) => link.recv().await,
            Kind::Stream {
                port, rx, unread, ..
            } => loop {
                if let Some(outcome) = rx.next() {
                    counters.frames_in += 1;
                    match outcome {
                        Ok(msg) => return Ok(msg),
                        Err(_) => counters.rx_errors += 1,
                    }
                    continue;
                }
                let n = port.read(&mut rx.buf[..]).await?;
                if n == 0 {
                    return Err(LinkError::Closed);
                }
                *unread = false;
                (rx.start, rx.end) = (0, n);
            },
            Kind::Udp {
                socket,
                peer,
                from,
                rx,
            } => loop {
                if let Some(outcome) = rx.next() {
                    counters.frames_in += 1;
                    match outcome {
                        Ok(msg) => {
                            *peer = *from;
                            return Ok(msg);
                        }
                        Err(_) => counters.rx_errors += 1,
                    }
                    continue;
                }
                // A datagram holds whole frames: a frame cut off at its end is damage.
                if rx.decoder.has_partial() {
                    rx.decoder.reset();
                    counters.frames_in += 1;
                    counters.rx_errors += 1;
                }
                match socket.recv_from(&mut rx.buf[..]).await {
                    Ok((n, addr)) => {
                        (rx.start, rx.end) = (0, n);
                        *from = Some(addr);
                    }
                    // ICMP from a host that went away: keep serving whoever comes next.
                    Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
                    Err(e) => return Err(e.into()),
                }
            },
        }
    }

    /// Sends `msg`; with `corrupt = Some(pick)` one bit of the encoded frame is flipped
    /// first (see [`flip_bit_in_frame`]). Not cancel-safe.
    pub async fn send(&mut self, msg: &Message, corrupt: Option<u32>) -> Result<Sent, LinkError> {
        let mut frame = [0u8; MAX_WIRE_LEN];
        let len = match &self.kind {
            Kind::Link(_) => 0,
            _ => encode_frame_into(msg, &mut frame)?,
        };
        let frame = &mut frame[..len];
        if let Some(pick) = corrupt {
            flip_bit_in_frame(frame, pick);
        }
        match &mut self.kind {
            Kind::Link(link) => {
                if corrupt.is_some() {
                    return Ok(Sent::CannotCorrupt);
                }
                match link.send(msg).await {
                    Ok(()) => Ok(Sent::Yes),
                    Err(LinkError::NoPeer) => Ok(Sent::NoPeer),
                    Err(e) => Err(e),
                }
            }
            Kind::Stream { port, unread, .. } => {
                let limit = if *unread {
                    WRITE_TIMEOUT_NO_READER
                } else {
                    WRITE_TIMEOUT
                };
                match tokio::time::timeout(limit, port.write_all(frame)).await {
                    Ok(result) => {
                        result?;
                        self.counters.frames_out += 1;
                        Ok(Sent::Yes)
                    }
                    Err(_) => {
                        if !*unread {
                            tracing::warn!("nobody reads the serial port: dropping frames");
                        }
                        *unread = true;
                        self.counters.tx_overflows += 1;
                        Ok(Sent::NoPeer)
                    }
                }
            }
            Kind::Udp { socket, peer, .. } => {
                let Some(to) = *peer else {
                    return Ok(Sent::NoPeer);
                };
                match socket.send_to(frame, to).await {
                    Ok(_) => {
                        self.counters.frames_out += 1;
                        Ok(Sent::Yes)
                    }
                    // The host went away; UDP promises nothing, the frame is lost.
                    Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(Sent::NoPeer),
                    Err(e) => Err(e.into()),
                }
            }
        }
    }
}
