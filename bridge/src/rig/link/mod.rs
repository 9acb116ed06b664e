//! One async link to the rig, in two layers: a [`Transport`] moves units (byte chunks
//! over serial, a pty, UDP or in-memory channels; frames over SocketCAN), and a
//! [`RigPort`] speaks the rig protocol over it. A [`Link`] holds one port, chosen by
//! URI; fault injection ([`FaultPlan`]) can sit between the two layers of any link of
//! our protocol.
//! A Quanser Aero's SPI panel is a port of its own ([`spi`]): a host-clocked thread
//! that owns the bus and speaks our messages to the daemon.
//!
//! ```no_run
//! # async fn run() -> Result<(), aero_bridge::rig::link::LinkError> {
//! use aero_bridge::rig::link::{Link, LinkOptions, LinkUri};
//! use aero_bridge::rig::proto::{Hello, Message};
//! let uri: LinkUri = "serial:/dev/ttyUSB0?baud=921600".parse().unwrap();
//! let mut link = Link::connect(&uri, &LinkOptions::default()).await?;
//! link.send(&Message::Hello(Hello::default())).await?;
//! let info = link.recv().await?;
//! # Ok(()) }
//! ```
//!
//! `recv` is cancel-safe (use it in `tokio::select!` with a timer); `send` is not (a
//! cancelled send may leave half a frame on a stream, which the peer drops and counts).

mod can;
mod can_port;
pub mod clock;
mod counters;
mod fault_log;
pub mod fault_names;
mod faults;
pub mod hil;
pub mod last_word;
mod mem;
mod options;
pub mod paced;
mod port;
mod serial;
pub mod spi;
mod stream_port;
mod thread_port;
mod transport;
mod udp;
mod uri;

use std::io;
use std::net::SocketAddr;

pub use counters::{LinkCounters, LinkStats, RESTART_WINDOW, SeqTracker, SeqVerdict};
pub use faults::{Fate, FaultPlan, flip_bit_in_frame};
pub use mem::MEM_CAPACITY;
pub use options::LinkOptions;
pub use paced::{LockstepDevice, PacedPort, PacedReport};
pub use port::{BoardReadings, FramedReport, Received, RigPort, SampleExtras};
pub use transport::{Damage, Transport, TransportKind};
pub use uri::{DEFAULT_BAUD, DEFAULT_HIL_ID, LinkUri, UriError};

use crate::rig::proto::{EncodeError, Message};
use can_port::{CanPort, can_port};
use stream_port::{StreamPort, stream_port};

/// Why a link could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The transport could not be opened.
    #[error("cannot open {uri}: {source}")]
    Open {
        /// The link, as a URI.
        uri: String,
        /// What the OS said.
        #[source]
        source: io::Error,
    },
    /// `sim` names a rig inside this process; there is nothing to connect to.
    #[error(
        "the `sim` link is a rig simulated inside this process: create it with `mem_pair()` \
         and hand the device end to the simulator"
    )]
    SimIsInProcess,
    /// An SPI panel is a slave: there is no device side to serve.
    #[error(
        "spi: and spi-sim: are host links (the panel is the SPI slave); serve a simulated \
         panel with `aero-sim-device --spi-sim PATH`"
    )]
    SpiIsHostOnly,
    /// A board behind Quanser's HIL library could not be opened or driven: the library,
    /// the call that failed, its code and the SDK's text.
    #[error("{0}")]
    Hil(String),
    /// A `[link.hil]` key that cannot be used for this card.
    #[error("{0}")]
    HilConfig(#[from] hil::HilConfigError),
    /// A HIL board is driven by the host; there is no device side to serve.
    #[error(
        "hil: is a host link (the board is driven through Quanser's HIL library); serve a \
         simulated board with `aero-sim-device --hil-board PATH`"
    )]
    HilIsHostOnly,
    /// Reading or writing failed.
    #[error("link I/O failed: {0}")]
    Io(#[from] io::Error),
    /// The other end went away (end of file on a tty, dropped in-memory end).
    #[error("the other end closed the link")]
    Closed,
    /// A UDP device has not heard from any host yet, so it has nobody to send to. Not
    /// fatal: sending works once a host has spoken.
    #[error("no host has sent anything to this UDP device yet")]
    NoPeer,
    /// The message holds a value the protocol forbids.
    #[error("cannot encode message: {0}")]
    Encode(#[from] EncodeError),
}

/// What a port has counted beyond the [`LinkCounters`], one variant per kind of port
/// (each serialised under its own key: `spi`, `hil`, `paced`, `framed`).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize),
    serde(rename_all = "snake_case")
)]
pub enum PortReport {
    /// Our protocol over a transport.
    Framed(FramedReport),
    /// The host-clocked SPI port: transactions, missed deadlines, ID faults, encoder
    /// jumps, currents, and its thread's scheduling.
    Spi(spi::port::SpiReport),
    /// The HIL port: the board, its counters and its thread's scheduling.
    Hil(hil::HilReport),
    /// The paced in-process device: how far it fell behind the wall clock.
    Paced(PacedReport),
}

impl PortReport {
    /// Over two ports of one link (a reconnect): the counters of both where they are of
    /// one kind, else the later port's.
    pub fn then(self, later: PortReport) -> PortReport {
        match (self, later) {
            (PortReport::Spi(a), PortReport::Spi(b)) => PortReport::Spi(a + b),
            (PortReport::Hil(a), PortReport::Hil(b)) => PortReport::Hil(a + b),
            (PortReport::Paced(a), PortReport::Paced(b)) => PortReport::Paced(a + b),
            (_, later) => later,
        }
    }
}

/// A link to the rig (host side) or to the host (device side): one port, chosen by
/// URI.
#[derive(Debug)]
pub struct Link {
    port: Port,
}

/// The ports a link can hold. The set is closed (a URI names one of them, or the CLI
/// hands over a paced device), so a call is one `match`, with no boxed future.
#[derive(Debug)]
enum Port {
    Mem(StreamPort<mem::Mem>),
    Udp(StreamPort<udp::Udp>),
    Serial(StreamPort<serial::Serial>),
    Can(CanPort<can::Can>),
    Spi(spi::port::QuanserPort),
    Hil(hil::HilPort),
    Paced(PacedPort<Box<dyn LockstepDevice>>),
}

/// `$body` with `$p` bound to whichever port `$port` holds.
macro_rules! each_port {
    ($port:expr, $p:ident => $body:expr) => {
        match $port {
            Port::Mem($p) => $body,
            Port::Udp($p) => $body,
            Port::Serial($p) => $body,
            Port::Can($p) => $body,
            Port::Spi($p) => $body,
            Port::Hil($p) => $body,
            Port::Paced($p) => $body,
        }
    };
}

/// `$body` with `$p` bound to the port if it is one of our framed ports, else `$other`.
macro_rules! framed_port {
    ($port:expr, $p:ident => $body:expr, else $other:expr) => {
        match $port {
            Port::Mem($p) => $body,
            Port::Udp($p) => $body,
            Port::Serial($p) => $body,
            Port::Can($p) => $body,
            Port::Spi(_) | Port::Hil(_) | Port::Paced(_) => $other,
        }
    };
}

/// A connected host end and device end in memory, for a rig simulated in this process:
/// `let (host, device) = mem_pair();`.
pub fn mem_pair() -> (Link, Link) {
    let (host, device) = mem::Mem::pair();
    (
        Link::from(Port::Mem(stream_port(host))),
        Link::from(Port::Mem(stream_port(device))),
    )
}

impl From<Port> for Link {
    fn from(port: Port) -> Link {
        Link { port }
    }
}

impl Link {
    /// Host side: a device model in this process, stepped in lockstep and paced to the
    /// wall clock ([`PacedPort`]).
    pub fn paced(device: impl LockstepDevice + 'static) -> Link {
        Link::from(Port::Paced(PacedPort::new(Box::new(device))))
    }

    /// Host side: opens the link to the device at `uri`, every kind through this one
    /// call: our protocol over serial, UDP or CAN; a Quanser Aero's SPI panel (its
    /// real-time port, [`spi::port`]); a board behind Quanser's HIL library (the library
    /// loaded, the card opened and brought up in the port's thread, [`hil::port`]).
    /// `opts` carries what the SPI and HIL ports need; the framed links ignore it.
    /// `sim` is refused with [`LinkError::SimIsInProcess`]: use [`mem_pair`] or
    /// [`Link::paced`].
    pub async fn connect(uri: &LinkUri, opts: &LinkOptions) -> Result<Link, LinkError> {
        if let Some(bus) = spi::open_bus(uri, &opts.quanser)? {
            let port =
                spi::port::QuanserPort::start(bus, opts.spi_port(uri)).map_err(LinkError::Io)?;
            return Ok(Link::from(Port::Spi(port)));
        }
        match uri {
            LinkUri::Hil { card_type, .. } => {
                let cfg = opts.hil_port(uri, card_type)?;
                Ok(Link::from(Port::Hil(hil::HilPort::start(cfg).await?)))
            }
            LinkUri::Serial { .. }
            | LinkUri::Udp { .. }
            | LinkUri::Can { .. }
            | LinkUri::Sim
            | LinkUri::Spi { .. }
            | LinkUri::SpiSim { .. } => Link::open(uri, Side::Host).await,
        }
    }

    /// Device side: opens the link on which to answer a host. For `udp:` this binds the
    /// address (port 0 picks a free one, see [`Link::local_addr`]) and answers the last
    /// host heard from; serial and CAN are the same on both sides.
    pub async fn serve(uri: &LinkUri) -> Result<Link, LinkError> {
        Link::open(uri, Side::Device).await
    }

    /// The one place where a URI picks a transport and a protocol.
    async fn open(uri: &LinkUri, side: Side) -> Result<Link, LinkError> {
        Ok(Link::from(match uri {
            LinkUri::Udp { host, port } => Port::Udp(stream_port(match side {
                Side::Host => udp::Udp::connect(host, *port).await?,
                Side::Device => udp::Udp::bind(host, *port).await?,
            })),
            LinkUri::Serial { path, baud } => return Link::open_serial(path, *baud),
            LinkUri::Can { interface, config } => {
                Port::Can(can_port(can::Can::open(interface, *config)?, *config))
            }
            LinkUri::Sim => return Err(LinkError::SimIsInProcess),
            LinkUri::Spi { .. } | LinkUri::SpiSim { .. } => return Err(LinkError::SpiIsHostOnly),
            LinkUri::Hil { .. } => return Err(LinkError::HilIsHostOnly),
        }))
    }

    /// Opens the serial port at `path`, raw 8N1 (the same from both ends).
    pub fn open_serial(path: &str, baud: u32) -> Result<Link, LinkError> {
        Ok(Link::from(Port::Serial(stream_port(serial::Serial::open(
            path, baud,
        )?))))
    }

    /// A link over an already open serial port, e.g. one end of
    /// `tokio_serial::SerialStream::pair()`.
    pub fn from_serial(port: tokio_serial::SerialStream) -> Link {
        Link::from(Port::Serial(stream_port(serial::Serial::new(port))))
    }

    /// Device side: a link on a new pseudo-terminal, and the path the host opens
    /// (as `serial:PATH`). The other end is held open, so the host may come and go.
    pub fn pty() -> Result<(Link, String), LinkError> {
        let (port, path) = serial::Serial::pty()?;
        Ok((Link::from(Port::Serial(stream_port(port))), path))
    }

    /// Sends one message. Not cancel-safe (see the module docs).
    pub async fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        each_port!(&mut self.port, p => RigPort::send(p, *msg).await)
    }

    /// The next good message. Bad frames are skipped and counted; `Err` means the link
    /// itself failed or closed. Cancel-safe: dropping the future loses nothing.
    pub async fn recv(&mut self) -> Result<Message, LinkError> {
        Ok(self.recv_with_extras().await?.msg)
    }

    /// [`Link::recv`], with the readings the protocol carries beside the message (the
    /// SPI panel's motor currents). Cancel-safe.
    pub async fn recv_with_extras(&mut self) -> Result<Received, LinkError> {
        each_port!(&mut self.port, p => RigPort::recv(p).await)
    }

    /// What this kind of port has counted beyond [`Link::counters`].
    pub fn report(&self) -> PortReport {
        each_port!(&self.port, p => RigPort::report(p))
    }

    /// Sends one message with the fate given (its first unit, for a message of several:
    /// on CAN a damaged frame is a lost one). Not cancel-safe. A port with no units of
    /// ours to damage (SPI, HIL, paced) sends it as it is.
    pub async fn send_with(&mut self, msg: &Message, fate: Fate) -> Result<(), LinkError> {
        framed_port!(&mut self.port, p => p.medium_mut().set_next_send(fate), else ());
        self.send(msg).await
    }

    /// Injects faults from now on (`None`: stops). Only our framed ports carry units to
    /// damage: on an SPI, HIL or paced port (whose faults come from the panel, the
    /// board or the device model) the plan is not taken, and this says `false`.
    #[must_use = "a port with no units to damage does not take the plan"]
    pub fn set_faults(&mut self, plan: Option<Box<dyn FaultPlan>>) -> bool {
        framed_port!(&mut self.port, p => { p.medium_mut().set_plan(plan); true }, else false)
    }

    /// A snapshot of this link's counters.
    pub fn counters(&self) -> LinkCounters {
        self.stats_ref().snapshot()
    }

    /// A handle on this link's counters for another task (e.g. telemetry).
    pub fn stats(&self) -> LinkStats {
        self.stats_ref().clone()
    }

    fn stats_ref(&self) -> &LinkStats {
        each_port!(&self.port, p => RigPort::stats(p))
    }

    /// The transport in use.
    pub fn transport(&self) -> TransportKind {
        match &self.port {
            Port::Mem(_) => TransportKind::Mem,
            Port::Udp(_) => TransportKind::Udp,
            Port::Serial(_) => TransportKind::Serial,
            Port::Can(_) => TransportKind::Can,
            Port::Spi(_) => TransportKind::Spi,
            Port::Hil(_) => TransportKind::Hil,
            Port::Paced(_) => TransportKind::InProcess,
        }
    }

    /// The local address of a UDP link (to learn the port `serve` picked for port 0).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        framed_port!(&self.port, p => p.medium().local_addr(), else None)
    }

    /// The remote address of a UDP link: the device (host side) or the last host heard
    /// (device side).
    pub fn peer_addr(&self) -> Option<SocketAddr> {
        framed_port!(&self.port, p => p.medium().peer_addr(), else None)
    }
}

/// Which end of the link this process is.
#[derive(Debug, Clone, Copy)]
enum Side {
    Host,
    Device,
}
