//! The upper layer: a [`RigPort`] is what the daemon (or the simulated device) sees of
//! the rig: device info, samples in, commands out, faults — as [`Message`]s. There is
//! one implementation per protocol over a [`Transport`](super::Transport): our messages
//! over a byte stream ([`StreamPort`]) and over CAN ([`CanPort`]).

use std::fmt;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;

use crate::rig::proto::Message;

use super::LinkError;
use super::counters::{Counter, LinkStats, SeqTracker};
use super::faults::{Fate, FaultPlan};
use super::spi::port::SpiReport;
use super::transport::TransportKind;

/// The future of one [`RigPort`] call.
pub type PortFuture<'a, T> = Pin<Box<dyn Future<Output = Result<T, LinkError>> + Send + 'a>>;

/// One protocol spoken over one transport. Object-safe, so that one
/// [`Link`](super::Link) holds any of them.
pub trait RigPort: Send + fmt::Debug {
    /// Sends one message. Not cancel-safe (a cancelled send may leave part of a frame
    /// on a stream, which the peer drops and counts).
    fn send(&mut self, msg: Message) -> PortFuture<'_, ()>;
    /// The next good message, with what the protocol carries beside it. Bad frames are
    /// skipped and counted; `Err` means the link failed or closed. Cancel-safe:
    /// dropping the future loses nothing.
    fn recv(&mut self) -> PortFuture<'_, Received>;
    /// This port's counters.
    fn stats(&self) -> &LinkStats;
    /// What a host-clocked SPI port has counted (`None` on every other port).
    fn spi_report(&self) -> Option<SpiReport> {
        None
    }
    /// The medium underneath.
    fn transport(&self) -> TransportKind;
    /// The local address, where the medium has one (UDP).
    fn local_addr(&self) -> Option<SocketAddr>;
    /// The other end's address, where the medium has one (UDP).
    fn peer_addr(&self) -> Option<SocketAddr>;
    /// Puts a fault plan between this protocol and its transport (`None`: no faults).
    fn set_faults(&mut self, plan: Option<Box<dyn FaultPlan>>);
    /// Decides the fate of the next unit sent, over any plan (a simulated device that
    /// draws its own faults).
    fn set_next_send(&mut self, fate: Fate);
}

/// What a port delivers: one message, and the readings its protocol carries beside
/// our messages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received {
    /// The message.
    pub msg: Message,
    /// Beside it (with a sample); empty on our own protocol.
    pub extras: SampleExtras,
}

impl From<Message> for Received {
    /// A message with nothing beside it (our own protocol).
    fn from(msg: Message) -> Self {
        Received {
            msg,
            extras: SampleExtras::default(),
        }
    }
}

/// Readings that come with a sample on some links but are not in our messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SampleExtras {
    /// Motor currents in the panel's raw units, `[pitch motor, yaw motor]` (the Quanser
    /// panel; `None` on our protocol, which has no field for them).
    pub motor_current_raw: Option<[u16; 2]>,
}

/// What every port counts about the messages it delivers: the counters, and the
/// sequence numbers of samples and commands.
#[derive(Debug, Default)]
pub(crate) struct Accounting {
    pub(crate) stats: LinkStats,
    samples: SeqTracker,
    commands: SeqTracker,
}

impl Accounting {
    pub(crate) fn delivered(&mut self, msg: &Message) {
        self.stats.bump(Counter::messages_in);
        match msg {
            Message::Sample(s) => self.samples.observe(s.seq, &self.stats),
            Message::Command(c) => self.commands.observe(c.seq, &self.stats),
            // A handshake starts a new session: its numbers need not follow the old ones.
            Message::Info(_) => self.samples.reset(),
            Message::Hello(_) => self.commands.reset(),
            Message::Heartbeat(_) | Message::Fault(_) => {}
        }
    }
}
