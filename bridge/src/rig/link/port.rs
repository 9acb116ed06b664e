//! The upper layer: a [`RigPort`] is what the daemon (or the simulated device) sees of
//! the rig: device info, samples in, commands out, faults — as [`Message`]s. There is
//! one implementation per protocol: our messages over any [`Transport`] ([`FramedPort`],
//! with a [`Framing`] per medium: COBS frames over a byte stream, multi-frame messages
//! over CAN) and the Quanser panel's host-clocked SPI port.

use std::fmt;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;

use crate::rig::proto::{EncodeError, Message};

use super::LinkError;
use super::counters::{Counter, LinkStats, SeqTracker};
use super::faults::{Fate, FaultPlan, FaultUnit, Faulty};
use super::hil::HilReport;
use super::spi::port::SpiReport;
use super::transport::{Transport, TransportKind};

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
    /// What a HIL port has counted (`None` on every other port).
    fn hil_report(&self) -> Option<HilReport> {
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
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SampleExtras {
    /// Motor currents in the panel's raw units, `[pitch motor, yaw motor]` (the Quanser
    /// panel; `None` on our protocol, which has no field for them).
    pub motor_current_raw: Option<[u16; 2]>,
    /// What a HIL board reads beyond the angles (the Aero 2).
    pub board: Option<BoardReadings>,
}

/// What a HIL board reads beyond the angles, with a sample.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct BoardReadings {
    /// Motor currents `[pitch motor, yaw motor]` (A).
    pub motor_current_a: [f64; 2],
    /// Axis rates from the encoders' velocity counters `[pitch, yaw]` (rad/s, signed as
    /// the samples' counts).
    pub axis_rate_rad_s: [f64; 2],
    /// The board's gyro `[x, y, z]` (rad/s, the board's own axes: not verified against
    /// the beam's, so not the sample's `gyro`).
    pub gyro_rad_s: [f64; 3],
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

/// What differs between the ports of our protocol ([`StreamPort`](super::stream_port),
/// [`CanPort`](super::can_port)): how a message becomes units of the medium, and units
/// become messages. Everything else is [`FramedPort`].
pub(crate) trait Framing<U>: Send + fmt::Debug {
    /// Replaces `out` with the units that carry `msg` (reusing what it holds).
    fn encode(&mut self, msg: &Message, out: &mut Vec<U>) -> Result<(), EncodeError>;
    /// The bytes one unit carries (counted in `bytes_out`).
    fn unit_len(unit: &U) -> usize;
    /// Where the next received unit goes.
    fn rx_unit(&mut self) -> &mut U;
    /// Takes in the unit just received into [`Framing::rx_unit`].
    fn received(&mut self, stats: &LinkStats);
    /// The next good message in what has been taken in, counting what it skips.
    fn next_message(&mut self, stats: &LinkStats) -> Option<Message>;
}

/// Our messages over any transport: a [`Framing`], fault injection and the counters.
#[derive(Debug)]
pub(crate) struct FramedPort<T: Transport, F> {
    transport: Faulty<T>,
    framing: F,
    /// The units of the message being sent, kept to reuse their buffers.
    tx: Vec<T::Unit>,
    acct: Accounting,
}

impl<T, F> FramedPort<T, F>
where
    T: Transport + fmt::Debug,
    T::Unit: FaultUnit + fmt::Debug,
    F: Framing<T::Unit>,
{
    pub(crate) fn new(transport: T, framing: F) -> Self {
        let acct = Accounting::default();
        FramedPort {
            transport: Faulty::new(transport, acct.stats.clone()),
            framing,
            tx: Vec::new(),
            acct,
        }
    }

    async fn send_msg(&mut self, msg: Message) -> Result<(), LinkError> {
        self.framing.encode(&msg, &mut self.tx)?;
        for unit in &mut self.tx {
            let n = F::unit_len(unit) as u64;
            self.transport.send(unit).await?;
            self.acct.stats.bump(Counter::frames_out);
            self.acct.stats.add(Counter::bytes_out, n);
        }
        self.acct.stats.bump(Counter::messages_out);
        Ok(())
    }

    async fn recv_msg(&mut self) -> Result<Message, LinkError> {
        loop {
            if let Some(msg) = self.framing.next_message(&self.acct.stats) {
                self.transport.accept_peer();
                self.acct.delivered(&msg);
                return Ok(msg);
            }
            // The only await: the transport's `recv` is cancel-safe, and what it takes
            // lands in the framing's unit, whole or not at all.
            self.transport.recv(self.framing.rx_unit()).await?;
            self.framing.received(&self.acct.stats);
        }
    }
}

impl<T, F> RigPort for FramedPort<T, F>
where
    T: Transport + fmt::Debug,
    T::Unit: FaultUnit + fmt::Debug,
    F: Framing<T::Unit>,
{
    fn send(&mut self, msg: Message) -> PortFuture<'_, ()> {
        Box::pin(self.send_msg(msg))
    }

    fn recv(&mut self) -> PortFuture<'_, Received> {
        Box::pin(async { self.recv_msg().await.map(Received::from) })
    }

    fn stats(&self) -> &LinkStats {
        &self.acct.stats
    }

    fn transport(&self) -> TransportKind {
        self.transport.kind()
    }

    fn local_addr(&self) -> Option<SocketAddr> {
        self.transport.local_addr()
    }

    fn peer_addr(&self) -> Option<SocketAddr> {
        self.transport.peer_addr()
    }

    fn set_faults(&mut self, plan: Option<Box<dyn FaultPlan>>) {
        self.transport.set_plan(plan);
    }

    fn set_next_send(&mut self, fate: Fate) {
        self.transport.set_next_send(fate);
    }
}
