//! Serial transport: any tty, a USB-serial adapter or a pty alike. Units are whatever
//! each read returns: chunks of one byte stream.

use std::io;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_serial::{SerialPort, SerialPortBuilderExt, SerialStream};

use super::LinkError;
use super::transport::{Transport, TransportKind};

/// Bytes asked for per read; also the largest UDP datagram taken whole.
pub(crate) const READ_CHUNK: usize = 2048;

#[derive(Debug)]
pub(crate) struct Serial {
    port: SerialStream,
    /// A pty's other end, held open so that the port stays usable (reads do not fail)
    /// while no peer has it open.
    _other_end: Option<SerialStream>,
}

impl Serial {
    pub(crate) fn open(path: &str, baud: u32) -> Result<Self, LinkError> {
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
        Ok(Self::new(port))
    }

    pub(crate) fn new(port: SerialStream) -> Self {
        Serial {
            port,
            _other_end: None,
        }
    }

    /// A new pseudo-terminal: this end, and the path of the other (for the peer to open
    /// as `serial:PATH`).
    pub(crate) fn pty() -> Result<(Self, String), LinkError> {
        let open_err = |source| LinkError::Open {
            uri: "a new pty".into(),
            source,
        };
        // Neither end is locked (no TIOCEXCL, no flock), so the peer can open the path
        // exclusively itself, and again after it closed it (its close clears TIOCEXCL).
        let (master, slave) = SerialStream::pair().map_err(|e| open_err(e.into()))?;
        let path = slave
            .name()
            .ok_or_else(|| open_err(io::Error::other("the pty has no path")))?;
        Ok((
            Serial {
                port: master,
                _other_end: Some(slave),
            },
            path,
        ))
    }
}

impl Transport for Serial {
    type Unit = Vec<u8>;

    async fn recv(&mut self, unit: &mut Vec<u8>) -> Result<(), LinkError> {
        unit.clear();
        unit.reserve(READ_CHUNK);
        // `read_buf` is cancel-safe and appends only what it read.
        let n = self.port.read_buf(unit).await?;
        if n == 0 {
            return Err(LinkError::Closed);
        }
        Ok(())
    }

    async fn send(&mut self, unit: &mut Vec<u8>) -> Result<(), LinkError> {
        Ok(self.port.write_all(unit).await?)
    }

    fn kind(&self) -> TransportKind {
        TransportKind::Serial
    }

    fn raw_fd(&self) -> Option<std::os::fd::RawFd> {
        use std::os::fd::AsRawFd;
        Some(self.port.as_raw_fd())
    }
}

impl Drop for Serial {
    /// The fd may be reused once closed: no last word goes to it.
    fn drop(&mut self) {
        use std::os::fd::AsRawFd;
        super::last_word::forget_fd(self.port.as_raw_fd());
    }
}
