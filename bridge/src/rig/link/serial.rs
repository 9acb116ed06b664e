//! Serial transport: any tty, a USB-serial adapter or a pty alike.

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_serial::{SerialPortBuilderExt, SerialStream};

use crate::rig::proto::Message;

use super::counters::{Counter, LinkStats};
use super::rx::Rx;
use super::{LinkError, write_frame};

#[derive(Debug)]
pub(crate) struct Serial {
    port: SerialStream,
    rx: Rx,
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
            rx: Rx::new(false),
        }
    }

    pub(crate) async fn send(&mut self, msg: &Message, stats: &LinkStats) -> Result<(), LinkError> {
        let frame = write_frame(msg)?;
        self.port.write_all(frame.as_bytes()).await?;
        stats.bump(Counter::frames_out);
        stats.add(Counter::bytes_out, frame.as_bytes().len() as u64);
        Ok(())
    }

    pub(crate) async fn recv(&mut self, stats: &LinkStats) -> Result<Message, LinkError> {
        loop {
            if let Some(msg) = self.rx.next_message(stats) {
                return Ok(msg);
            }
            // The only await: `read` is cancel-safe, and everything else lives in `self`.
            let n = self.port.read(self.rx.space()).await?;
            if n == 0 {
                return Err(LinkError::Closed);
            }
            self.rx.filled(n, stats);
        }
    }
}
