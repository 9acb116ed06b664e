//! The lower layer: a [`Transport`] moves *units* and knows nothing of messages.
//!
//! A unit is what the medium carries in one piece: a chunk of bytes for a serial line,
//! a UDP datagram or an in-memory channel; one frame for CAN. The protocol on top (a [`RigPort`](super::RigPort)) turns units into
//! messages, and [`Faulty`](super::Faulty) can sit in between and damage units.

use std::future::Future;
use std::net::SocketAddr;

use super::LinkError;

/// Which kind of medium a link uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize),
    serde(rename_all = "snake_case")
)]
pub enum TransportKind {
    /// A tty or pty: a byte stream with no boundaries.
    Serial,
    /// SocketCAN: frames of up to 8 bytes.
    Can,
    /// UDP: datagrams holding whole frames.
    Udp,
    /// In-memory channels: datagrams, like UDP.
    Mem,
    /// A device model in the host's own process, in lockstep on the host's clock
    /// ([`PacedPort`](super::paced::PacedPort)): no units at all.
    InProcess,
    /// A Quanser Aero's SPI panel (spidev or simulated) behind the host-clocked port:
    /// one transaction per tick, not a carrier of our frames.
    Spi,
    /// A board behind Quanser's HIL library (its own thread, one sample per board
    /// sample): not a carrier of our frames.
    Hil,
}

impl TransportKind {
    /// True when units are chunks of one byte stream: a frame may span two of them.
    pub fn is_stream(self) -> bool {
        self == TransportKind::Serial
    }
}

/// Moves units between two ends. Implemented once per medium; chosen by URI in
/// [`Link::connect`](super::Link::connect) and [`Link::serve`](super::Link::serve).
///
/// `recv` must be cancel-safe: if its future is dropped, nothing was taken from the
/// medium, or what was taken is in `unit`.
pub trait Transport: Send {
    /// What one `recv` or `send` moves.
    type Unit: Default + Send;

    /// Waits for the next unit and puts it in `unit` (replacing what it held).
    fn recv(&mut self, unit: &mut Self::Unit)
    -> impl Future<Output = Result<(), LinkError>> + Send;

    /// Puts `unit` on the medium. Not cancel-safe on a stream (a cancelled write may
    /// leave part of it on the line).
    fn send(&mut self, unit: &mut Self::Unit)
    -> impl Future<Output = Result<(), LinkError>> + Send;

    /// The medium.
    fn kind(&self) -> TransportKind;

    /// The fd a signal handler may write a whole unit to (a serial port, a connected
    /// UDP socket): where [`last_word`](super::last_word) can say 0 V.
    fn raw_fd(&self) -> Option<std::os::fd::RawFd> {
        None
    }

    /// The local address, where the medium has one (UDP).
    fn local_addr(&self) -> Option<SocketAddr> {
        None
    }

    /// The other end's address, where the medium has one (UDP: the device, or the last
    /// host heard from).
    fn peer_addr(&self) -> Option<SocketAddr> {
        None
    }

    /// Called by the protocol once the unit last received held a good message: a
    /// transport that answers whoever speaks (a UDP device) takes its sender as the
    /// peer, so that garbage from elsewhere cannot steal the link.
    fn accept_peer(&mut self) {}
}

/// A unit that fault injection can damage.
pub trait Damage {
    /// Flips one bit chosen by `pick` so that the receiver's check must catch it.
    /// False if this unit cannot carry damage to the receiver (a CAN controller drops a
    /// frame whose CRC fails): the unit is then lost instead.
    fn damage(&mut self, pick: u32) -> bool;
}
