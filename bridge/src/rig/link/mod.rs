//! One async link to the rig over any transport: serial (a tty or a pty), SocketCAN,
//! UDP, in-memory channels (for a rig simulated in the same process), or a Quanser
//! Aero's SPI panel driven by a host-clocked port ([`spi`]).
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
mod counters;
mod mem;
mod rx;
mod serial;
pub mod spi;
mod udp;
mod uri;

use std::io;
use std::net::SocketAddr;

pub use counters::{LinkCounters, LinkStats};
pub use mem::MEM_CAPACITY;
pub use uri::{DEFAULT_BAUD, LinkUri, UriError};

use crate::rig::proto::{EncodeError, Message, WireFrame, encode_frame};
use counters::{Counter, SeqTracker};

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

/// Which transport a link uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// A tty or pty.
    Serial,
    /// SocketCAN.
    Can,
    /// UDP.
    Udp,
    /// In-memory channels.
    Mem,
    /// A Quanser Aero's SPI panel (spidev or simulated), through the host-clocked port.
    Spi,
}

#[derive(Debug)]
enum Inner {
    Serial(serial::Serial),
    Can(can::Can),
    Udp(udp::Udp),
    Mem(mem::Mem),
    Spi(spi::port::QuanserPort),
}

/// A link to the rig (host side) or to the host (device side).
#[derive(Debug)]
pub struct Link {
    inner: Inner,
    stats: LinkStats,
    samples: SeqTracker,
    commands: SeqTracker,
}

/// A connected host end and device end in memory, for a rig simulated in this process:
/// `let (host, device) = mem_pair();`.
pub fn mem_pair() -> (Link, Link) {
    let (host, device) = mem::Mem::pair();
    (Link::new(Inner::Mem(host)), Link::new(Inner::Mem(device)))
}

impl Link {
    fn new(inner: Inner) -> Self {
        Link {
            inner,
            stats: LinkStats::default(),
            samples: SeqTracker::default(),
            commands: SeqTracker::default(),
        }
    }

    /// Host side: opens the link to the device at `uri`. `sim` is refused with
    /// [`LinkError::SimIsInProcess`]: use [`mem_pair`]. SPI links get the default
    /// [`PortConfig`](spi::port::PortConfig) (see [`Link::connect_with`]).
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
            let stats = LinkStats::default();
            let port = spi::port::QuanserPort::start(bus, *spi_cfg, stats.clone())
                .map_err(LinkError::Io)?;
            let mut link = Link::new(Inner::Spi(port));
            link.stats = stats;
            return Ok(link);
        }
        let inner = match uri {
            LinkUri::Udp { host, port } => Inner::Udp(udp::Udp::connect(host, *port).await?),
            LinkUri::Serial { path, baud } => Inner::Serial(open_serial(path, *baud).await?),
            LinkUri::Can { interface, config } => Inner::Can(can::Can::open(interface, *config)?),
            LinkUri::Sim => return Err(LinkError::SimIsInProcess),
            LinkUri::Spi { .. } | LinkUri::SpiSim { .. } => unreachable!("opened above"),
        };
        Ok(Link::new(inner))
    }

    /// Device side: opens the link on which to answer a host. For `udp:` this binds the
    /// address (port 0 picks a free one, see [`Link::local_addr`]) and answers the last
    /// host heard from; serial and CAN are the same on both sides.
    pub async fn serve(uri: &LinkUri) -> Result<Link, LinkError> {
        let inner = match uri {
            LinkUri::Udp { host, port } => Inner::Udp(udp::Udp::bind(host, *port).await?),
            LinkUri::Serial { path, baud } => Inner::Serial(open_serial(path, *baud).await?),
            LinkUri::Can { interface, config } => Inner::Can(can::Can::open(interface, *config)?),
            LinkUri::Sim => return Err(LinkError::SimIsInProcess),
            LinkUri::Spi { .. } | LinkUri::SpiSim { .. } => return Err(LinkError::SpiIsHostOnly),
        };
        Ok(Link::new(inner))
    }

    /// A link over an already open serial port, e.g. one end of
    /// `tokio_serial::SerialStream::pair()`.
    pub fn from_serial(port: tokio_serial::SerialStream) -> Link {
        Link::new(Inner::Serial(serial::Serial::new(port)))
    }

    /// Sends one message. Not cancel-safe (see the module docs).
    pub async fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        let stats = &self.stats;
        match &mut self.inner {
            Inner::Serial(t) => t.send(msg, stats).await?,
            Inner::Can(t) => t.send(msg, stats).await?,
            Inner::Udp(t) => t.send(msg, stats).await?,
            Inner::Mem(t) => t.send(msg, stats).await?,
            Inner::Spi(t) => t.send(msg)?,
        }
        stats.bump(Counter::messages_out);
        Ok(())
    }

    /// The next good message. Bad frames are skipped and counted; `Err` means the link
    /// itself failed or closed. Cancel-safe: dropping the future loses nothing.
    pub async fn recv(&mut self) -> Result<Message, LinkError> {
        let stats = &self.stats;
        let msg = match &mut self.inner {
            Inner::Serial(t) => t.recv(stats).await?,
            Inner::Can(t) => t.recv(stats).await?,
            Inner::Udp(t) => t.recv(stats).await?,
            Inner::Mem(t) => t.recv(stats).await?,
            // The port counts what it delivers.
            Inner::Spi(t) => return t.recv().await,
        };
        stats.bump(Counter::messages_in);
        match &msg {
            Message::Sample(s) => self.samples.observe(s.seq, stats),
            Message::Command(c) => self.commands.observe(c.seq, stats),
            // A handshake starts a new session: its numbers need not follow the old ones.
            Message::Info(_) => self.samples.reset(),
            Message::Hello(_) => self.commands.reset(),
            Message::Heartbeat(_) | Message::Fault(_) => {}
        }
        Ok(msg)
    }

    /// A snapshot of this link's counters.
    pub fn counters(&self) -> LinkCounters {
        self.stats.snapshot()
    }

    /// A handle on this link's counters for another task (e.g. telemetry).
    pub fn stats(&self) -> LinkStats {
        self.stats.clone()
    }

    /// The transport in use.
    pub fn transport(&self) -> Transport {
        match self.inner {
            Inner::Serial(_) => Transport::Serial,
            Inner::Can(_) => Transport::Can,
            Inner::Udp(_) => Transport::Udp,
            Inner::Mem(_) => Transport::Mem,
            Inner::Spi(_) => Transport::Spi,
        }
    }

    /// The SPI port's counters, on an SPI link.
    pub fn spi_counters(&self) -> Option<spi::port::PortCounters> {
        match &self.inner {
            Inner::Spi(p) => Some(p.counters()),
            _ => None,
        }
    }

    /// The local address of a UDP link (to learn the port `serve` picked for port 0).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        match &self.inner {
            Inner::Udp(t) => t.local_addr(),
            _ => None,
        }
    }

    /// The remote address of a UDP link: the device (host side) or the last host heard
    /// (device side).
    pub fn peer_addr(&self) -> Option<SocketAddr> {
        match &self.inner {
            Inner::Udp(t) => t.peer(),
            _ => None,
        }
    }
}

async fn open_serial(path: &str, baud: u32) -> Result<serial::Serial, LinkError> {
    serial::Serial::open(path, baud)
}

fn write_frame(msg: &Message) -> Result<WireFrame, LinkError> {
    Ok(encode_frame(msg)?)
}
