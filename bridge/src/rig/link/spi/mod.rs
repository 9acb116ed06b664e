//! The Quanser Aero's SPI panel as a link: a synchronous bus ([`SpiBus`]: one
//! full-duplex transaction of [`TRANSACTION_LEN`] bytes) and the host-clocked port that
//! drives it ([`port`]) and speaks our rig messages to the daemon.
//!
//! - [`session`]: the panel logic, sans I/O (what to send, what an answer gives);
//! - [`schedule`]: the tick deadlines; [`driver`]: a session on a bus and a clock;
//! - [`port`]: the real-time thread around a driver, the daemon's side of it;
//! - [`config`], [`counters`]: the `[link]` keys and what the port counts;
//! - [`script`]: a scripted bus and clock that tests drive the driver with.
//!
//! Two buses: `spi:/dev/spidevB.C` (Linux spidev, [`spidev_bus`]) and `spi-sim:PATH`
//! (a Unix-domain `SOCK_SEQPACKET` peer, [`seqpacket`]), used by the tests and
//! `aero-sim-device --spi-sim`.

pub mod config;
pub mod counters;
pub mod driver;
pub mod port;
pub mod schedule;
pub mod script;
pub mod seqpacket;
pub mod session;
pub mod spidev_bus;

use std::io;
use std::time::Duration;

pub use crate::rig::quanser::TRANSACTION_LEN;

/// The bus an `spi:` or `spi-sim:` URI names, opened (at `quanser.spi_hz` unless the
/// URI sets the clock, with its byte gaps); `None` for the links that are not an SPI
/// panel.
pub fn open_bus(
    uri: &super::LinkUri,
    quanser: &crate::rig::quanser::QuanserConfig,
) -> Result<Option<Box<dyn SpiBus>>, super::LinkError> {
    use super::LinkUri;
    let open_err = |source| super::LinkError::Open {
        uri: uri.to_string(),
        source,
    };
    Ok(Some(match uri {
        LinkUri::Spi { path, hz } => Box::new(
            spidev_bus::SpidevBus::open(
                path.as_ref(),
                hz.unwrap_or(quanser.spi_hz),
                quanser.byte_gap_us,
            )
            .map_err(open_err)?,
        ),
        LinkUri::SpiSim { path } => {
            Box::new(seqpacket::SeqpacketBus::connect(path.as_ref()).map_err(open_err)?)
        }
        LinkUri::Serial { .. }
        | LinkUri::Udp { .. }
        | LinkUri::Can { .. }
        | LinkUri::Hil { .. }
        | LinkUri::Sim => return Ok(None),
    }))
}

/// One transaction's bytes.
pub type Frame = [u8; TRANSACTION_LEN];

/// Why a transaction did not complete.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The peer did not answer in time (a simulated panel only; spidev always answers).
    #[error("no answer within {0:?}")]
    Timeout(Duration),
    /// The peer went away.
    #[error("the SPI peer closed the connection")]
    Closed,
    /// The peer answered with the wrong number of bytes.
    #[error("the SPI peer answered {got} bytes, expected {TRANSACTION_LEN}")]
    Short {
        /// Bytes received.
        got: usize,
    },
    /// The OS refused the transfer.
    #[error("SPI transfer failed: {0}")]
    Io(#[from] io::Error),
}

/// What a transaction gives.
pub type BusResult = Result<(), BusError>;

/// A synchronous SPI bus with the panel on it: the host clocks, the panel answers.
pub trait SpiBus: Send {
    /// One full-duplex transaction: `mosi` out while `miso` comes in, chip select held
    /// throughout. Waits at most `timeout` for an answer.
    fn transfer(&mut self, mosi: &Frame, miso: &mut Frame, timeout: Duration) -> BusResult;

    /// The last transaction before the host lets go (amplifiers off): sent even when
    /// an earlier one is still unanswered, since nothing may come after it.
    fn final_transfer(&mut self, mosi: &Frame, miso: &mut Frame, timeout: Duration) -> BusResult {
        self.transfer(mosi, miso, timeout)
    }
}
