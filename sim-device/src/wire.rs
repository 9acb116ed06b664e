//! The device's end of the wire: a bridge [`Link`] (the same transports and framing
//! as the host's), plus what only a simulated device needs — sending a frame damaged
//! on purpose, and giving up writes that nobody reads.

use std::net::SocketAddr;
use std::time::Duration;

use aero_bridge::rig::link::{Fate, Link, LinkError, LinkUri};
use aero_bridge::rig::proto::Message;

/// A write that cannot finish in this time is given up: nobody is reading the port
/// (no host has opened the pty yet, or it went away), and a real UART would drop bytes
/// rather than stop the device's clock. Long enough that a host merely descheduled on
/// a busy machine loses nothing.
const WRITE_TIMEOUT: Duration = Duration::from_millis(500);

/// Once a write has timed out, writes get only this long until the host is heard from
/// again, so that a port nobody reads costs the device's loop next to nothing.
const WRITE_TIMEOUT_NO_READER: Duration = Duration::from_millis(1);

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
    /// On the wire (possibly damaged, as asked: on CAN, whose controllers drop a
    /// damaged frame, that means lost).
    Yes,
    /// Not sent: no UDP host has spoken yet, or the port is not being read.
    NoPeer,
    /// Kept for callers that match on it; a bridge link now damages real units on every
    /// transport, so it is never returned.
    CannotCorrupt,
}

/// The device's end of the wire: see the module docs.
#[derive(Debug)]
pub struct Wire {
    link: Link,
    /// A write timed out and nothing has been read since.
    unread: bool,
    tx_overflows: u64,
}

impl From<Link> for Wire {
    fn from(link: Link) -> Self {
        Wire {
            link,
            unread: false,
            tx_overflows: 0,
        }
    }
}

impl Wire {
    /// Opens the serial port at `path`, raw 8N1.
    pub fn open_serial(path: &str, baud: u32) -> Result<Self, LinkError> {
        Link::open_serial(path, baud).map(Wire::from)
    }

    /// A new pseudo-terminal: the device serves on one end; the other end's path (to give
    /// to the host as `serial:PATH`) is returned.
    pub fn pty() -> Result<(Self, String), LinkError> {
        let (link, path) = Link::pty()?;
        Ok((Wire::from(link), path))
    }

    /// Binds a UDP socket at `addr` (port 0 picks a free one) and answers whoever last
    /// sent it a good frame.
    pub async fn bind_udp(addr: &str) -> Result<Self, LinkError> {
        let uri: LinkUri = format!("udp:{addr}").parse().map_err(|e| LinkError::Open {
            uri: format!("udp:{addr}"),
            source: std::io::Error::new(std::io::ErrorKind::InvalidInput, e),
        })?;
        Ok(Wire::from(Link::serve(&uri).await?))
    }

    /// The bound address of a UDP wire.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.link.local_addr()
    }

    /// Frame counts so far.
    pub fn counters(&self) -> WireCounters {
        let c = self.link.counters();
        WireCounters {
            frames_in: c.frames_in,
            frames_out: c.frames_out - c.fault_tx_dropped,
            rx_errors: c.crc_errors + c.framing_errors + c.malformed,
            tx_overflows: self.tx_overflows,
        }
    }

    /// The next good message; bad frames are counted and skipped. Cancel-safe.
    pub async fn recv(&mut self) -> Result<Message, LinkError> {
        let msg = self.link.recv().await?;
        self.unread = false;
        Ok(msg)
    }

    /// Sends `msg`; with `corrupt = Some(pick)` one bit of the encoded frame is flipped
    /// first (see [`aero_bridge::rig::link::flip_bit_in_frame`]). Not cancel-safe.
    pub async fn send(&mut self, msg: &Message, corrupt: Option<u32>) -> Result<Sent, LinkError> {
        let fate = corrupt.map_or(Fate::Pass, Fate::Damage);
        let limit = if self.unread {
            WRITE_TIMEOUT_NO_READER
        } else {
            WRITE_TIMEOUT
        };
        match tokio::time::timeout(limit, self.link.send_with(msg, fate)).await {
            Ok(Ok(())) => Ok(Sent::Yes),
            Ok(Err(LinkError::NoPeer)) => Ok(Sent::NoPeer),
            Ok(Err(e)) => Err(e),
            Err(_) => {
                if !self.unread {
                    tracing::warn!("nobody reads the link: dropping frames");
                }
                self.unread = true;
                self.tx_overflows += 1;
                Ok(Sent::NoPeer)
            }
        }
    }
}
