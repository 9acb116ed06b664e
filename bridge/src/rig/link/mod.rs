//! One async link to the rig, in two layers: a [`Transport`] moves units (byte chunks
//! over serial, a pty, UDP or in-memory channels; frames over SocketCAN), and a
//! [`RigPort`] speaks the rig protocol over it. A [`Link`] holds one port, chosen by
//! URI; fault injection ([`FaultPlan`]) can sit between the two layers of any link.
//! A Quanser Aero's SPI panel is a port of its own ([`spi`]): a host-clocked thread
//! that owns the bus and speaks our messages to the daemon.
//!
//! ```no_run
//! # async fn run() -> Result<(), aero_bridge::rig::link::LinkError> {
//! use aero_bridge::rig::link::{Link, LinkUri};
//! use aero_bridge::rig::proto::{Hello, Message};
//! let uri: LinkUri = "serial:/dev/ttyUSB0?baud=921600".parse().unwrap();
//! let mut link = Link::connect(&uri).await?;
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
mod faults;
pub mod hil;
mod mem;
pub mod paced;
mod port;
mod serial;
pub mod spi;
mod stream_port;
mod transport;
mod udp;
mod uri;

use std::io;
use std::net::SocketAddr;

pub use counters::{LinkCounters, LinkStats, RESTART_WINDOW, SeqTracker, SeqVerdict};
pub use faults::{Fate, FaultPlan, flip_bit_in_frame};
pub use mem::MEM_CAPACITY;
pub use paced::{LockstepDevice, PacedPort};
pub use port::{BoardReadings, PortFuture, Received, RigPort, SampleExtras};
pub use transport::{Damage, Transport, TransportKind};
pub use uri::{DEFAULT_BAUD, DEFAULT_HIL_ID, LinkUri, UriError};

use crate::rig::proto::{EncodeError, Message};
use can_port::can_port;
use stream_port::stream_port;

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

/// A link to the rig (host side) or to the host (device side): one [`RigPort`].
#[derive(Debug)]
pub struct Link {
    port: Box<dyn RigPort>,
}

/// A connected host end and device end in memory, for a rig simulated in this process:
/// `let (host, device) = mem_pair();`.
pub fn mem_pair() -> (Link, Link) {
    let (host, device) = mem::Mem::pair();
    (
        Link::from_port(stream_port(host)),
        Link::from_port(stream_port(device)),
    )
}

impl Link {
    /// A link over any port (another protocol, another transport).
    pub fn from_port(port: impl RigPort + 'static) -> Link {
        Link {
            port: Box::new(port),
        }
    }

    /// Host side: opens the link to the device at `uri`. `sim` is refused with
    /// [`LinkError::SimIsInProcess`]: use [`mem_pair`].
    ///
    /// SPI links get the default [`PortConfig`](spi::port::PortConfig) (see
    /// [`Link::connect_with`]).
    pub async fn connect(uri: &LinkUri) -> Result<Link, LinkError> {
        Link::connect_with(uri, &spi::port::PortConfig::default()).await
    }

    /// [`Link::connect`], with what an SPI link needs to know about the rig and its clock
    /// (other transports ignore it).
    pub async fn connect_with(
        uri: &LinkUri,
        spi_cfg: &spi::port::PortConfig,
    ) -> Result<Link, LinkError> {
        if let Some(bus) = spi::open_bus(uri, spi_cfg)? {
            let port = spi::port::QuanserPort::start(bus, *spi_cfg).map_err(LinkError::Io)?;
            return Ok(Link::from_port(port));
        }
        Link::open(uri, Side::Host).await
    }

    /// Host side: a board behind Quanser's HIL library (`hil:` URIs): loads the library,
    /// opens the card and brings it up in the port's thread (see [`hil::port`]).
    pub async fn connect_hil(cfg: hil::HilPortConfig) -> Result<Link, LinkError> {
        Ok(Link::from_port(hil::HilPort::start(cfg).await?))
    }

    /// Device side: opens the link on which to answer a host. For `udp:` this binds the
    /// address (port 0 picks a free one, see [`Link::local_addr`]) and answers the last
    /// host heard from; serial and CAN are the same on both sides.
    pub async fn serve(uri: &LinkUri) -> Result<Link, LinkError> {
        Link::open(uri, Side::Device).await
    }

    /// The one place where a URI picks a transport and a protocol.
    async fn open(uri: &LinkUri, side: Side) -> Result<Link, LinkError> {
        Ok(match uri {
            LinkUri::Udp { host, port } => Link::from_port(stream_port(match side {
                Side::Host => udp::Udp::connect(host, *port).await?,
                Side::Device => udp::Udp::bind(host, *port).await?,
            })),
            LinkUri::Serial { path, baud } => Link::open_serial(path, *baud)?,
            LinkUri::Can { interface, config } => {
                Link::from_port(can_port(can::Can::open(interface, *config)?, *config))
            }
            LinkUri::Sim => return Err(LinkError::SimIsInProcess),
            LinkUri::Spi { .. } | LinkUri::SpiSim { .. } => return Err(LinkError::SpiIsHostOnly),
            LinkUri::Hil { .. } => return Err(LinkError::HilIsHostOnly),
        })
    }

    /// Opens the serial port at `path`, raw 8N1 (the same from both ends).
    pub fn open_serial(path: &str, baud: u32) -> Result<Link, LinkError> {
        Ok(Link::from_port(stream_port(serial::Serial::open(
            path, baud,
        )?)))
    }

    /// A link over an already open serial port, e.g. one end of
    /// `tokio_serial::SerialStream::pair()`.
    pub fn from_serial(port: tokio_serial::SerialStream) -> Link {
        Link::from_port(stream_port(serial::Serial::new(port)))
    }

    /// Device side: a link on a new pseudo-terminal, and the path the host opens
    /// (as `serial:PATH`). The other end is held open, so the host may come and go.
    pub fn pty() -> Result<(Link, String), LinkError> {
        let (port, path) = serial::Serial::pty()?;
        Ok((Link::from_port(stream_port(port)), path))
    }

    /// Sends one message. Not cancel-safe (see the module docs).
    pub async fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        self.port.send(*msg).await
    }

    /// The next good message. Bad frames are skipped and counted; `Err` means the link
    /// itself failed or closed. Cancel-safe: dropping the future loses nothing.
    pub async fn recv(&mut self) -> Result<Message, LinkError> {
        Ok(self.port.recv().await?.msg)
    }

    /// [`Link::recv`], with the readings the protocol carries beside the message (the
    /// SPI panel's motor currents). Cancel-safe.
    pub async fn recv_with_extras(&mut self) -> Result<Received, LinkError> {
        self.port.recv().await
    }

    /// What a host-clocked SPI port has counted; `None` on other links.
    pub fn spi_report(&self) -> Option<spi::port::SpiReport> {
        self.port.spi_report()
    }

    /// What a HIL port has counted; `None` on other links.
    pub fn hil_report(&self) -> Option<hil::HilReport> {
        self.port.hil_report()
    }

    /// Sends one message with the fate given (its first unit, for a message of several:
    /// on CAN a damaged frame is a lost one). Not cancel-safe.
    pub async fn send_with(&mut self, msg: &Message, fate: Fate) -> Result<(), LinkError> {
        self.port.set_next_send(fate);
        self.port.send(*msg).await
    }

    /// Injects faults from now on (`None`: stops).
    pub fn set_faults(&mut self, plan: Option<Box<dyn FaultPlan>>) {
        self.port.set_faults(plan);
    }

    /// A snapshot of this link's counters.
    pub fn counters(&self) -> LinkCounters {
        self.port.stats().snapshot()
    }

    /// A handle on this link's counters for another task (e.g. telemetry).
    pub fn stats(&self) -> LinkStats {
        self.port.stats().clone()
    }

    /// The transport in use.
    pub fn transport(&self) -> TransportKind {
        self.port.transport()
    }

    /// The local address of a UDP link (to learn the port `serve` picked for port 0).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.port.local_addr()
    }

    /// The remote address of a UDP link: the device (host side) or the last host heard
    /// (device side).
    pub fn peer_addr(&self) -> Option<SocketAddr> {
        self.port.peer_addr()
    }
}

/// Which end of the link this process is.
#[derive(Debug, Clone, Copy)]
enum Side {
    Host,
    Device,
}
