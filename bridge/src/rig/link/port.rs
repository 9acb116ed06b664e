//! The upper layer: a [`RigPort`] is what the daemon (or the simulated device) sees of
//! the rig: device info, samples in, commands out, faults — as [`Message`]s. There is
//! one implementation per protocol: our messages over any [`Transport`] ([`FramedPort`],
//! with a [`Framing`] per medium: COBS frames over a byte stream, multi-frame messages
//! over CAN), the Quanser panel's host-clocked SPI port, the HIL port and the paced
//! in-process device. What only some ports have (fault injection and addresses on our
//! framed ports) is reached through the [`Link`](super::Link) that knows which it holds.

use std::fmt;
use std::future::Future;

use crate::rig::proto::{EncodeError, Message, VoltageCommand, WireFrame};

use super::counters::{Counter, LinkStats, SeqTracker};
use super::faults::{FaultUnit, Faulty};
use super::last_word;
use super::transport::{Transport, TransportKind};
use super::{LinkError, PortReport};

/// One protocol spoken over one medium: messages out and in, the counters every port
/// keeps, and what its kind of port counts beyond them.
pub trait RigPort: Send + fmt::Debug {
    /// Sends one message. Not cancel-safe (a cancelled send may leave part of a frame
    /// on a stream, which the peer drops and counts).
    fn send(&mut self, msg: Message) -> impl Future<Output = Result<(), LinkError>> + Send;
    /// The next good message, with what the protocol carries beside it. Bad frames are
    /// skipped and counted; `Err` means the link failed or closed. Cancel-safe:
    /// dropping the future loses nothing.
    fn recv(&mut self) -> impl Future<Output = Result<Received, LinkError>> + Send;
    /// This port's counters.
    fn stats(&self) -> &LinkStats;
    /// What this kind of port has counted beyond [`RigPort::stats`].
    fn report(&self) -> PortReport;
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
    /// The Quanser panel's motor currents `[pitch motor, yaw motor]` (A, decoded as
    /// `link.quanser.current_encoding` says; `None` on our protocol, which has no field
    /// for them).
    pub motor_current_a: Option<[f64; 2]>,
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
    /// The 0 V, motors-disabled command that would follow `sent`, as one unit of
    /// bytes a signal handler can write whole ([`last_word`](super::last_word));
    /// `None` where a message is more than one unit.
    fn last_word(&self, _sent: &VoltageCommand) -> Option<WireFrame> {
        None
    }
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

    /// The transport behind its fault injection, to set a plan or the next unit's fate.
    pub(crate) fn medium_mut(&mut self) -> &mut Faulty<T> {
        &mut self.transport
    }

    /// The transport, to read its addresses.
    pub(crate) fn medium(&self) -> &Faulty<T> {
        &self.transport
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
        if let Message::Command(c) = &msg
            && last_word::enabled()
            && let (Some(fd), Some(word)) = (self.transport.raw_fd(), self.framing.last_word(c))
        {
            last_word::prepare(fd, last_word::Medium::Write, word.as_bytes());
        }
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
    fn send(&mut self, msg: Message) -> impl Future<Output = Result<(), LinkError>> + Send {
        self.send_msg(msg)
    }

    async fn recv(&mut self) -> Result<Received, LinkError> {
        self.recv_msg().await.map(Received::from)
    }

    fn stats(&self) -> &LinkStats {
        &self.acct.stats
    }

    fn report(&self) -> PortReport {
        PortReport::Framed(FramedReport {
            transport: self.transport.kind(),
        })
    }
}

/// What a port of our protocol reports beyond the counters: the medium.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct FramedReport {
    /// The medium underneath.
    pub transport: TransportKind,
}
