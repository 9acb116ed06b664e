//! In-memory transport: two ends over channels, for a rig simulated in the same
//! process. Units are chunks of bytes, each like a datagram; the port on top frames
//! them exactly as on a wire, so the same bytes (and damage) go through.

use tokio::sync::mpsc;

use super::LinkError;
use super::transport::{Transport, TransportKind};

/// Chunks in flight per direction before `send` waits for the reader, like a full
/// serial buffer would.
pub const MEM_CAPACITY: usize = 1024;

#[derive(Debug)]
pub(crate) struct Mem {
    tx: mpsc::Sender<Vec<u8>>,
    rx: mpsc::Receiver<Vec<u8>>,
}

impl Mem {
    pub(crate) fn pair() -> (Mem, Mem) {
        let (a_tx, b_rx) = mpsc::channel(MEM_CAPACITY);
        let (b_tx, a_rx) = mpsc::channel(MEM_CAPACITY);
        (Mem { tx: a_tx, rx: a_rx }, Mem { tx: b_tx, rx: b_rx })
    }
}

impl Transport for Mem {
    type Unit = Vec<u8>;

    async fn recv(&mut self, unit: &mut Vec<u8>) -> Result<(), LinkError> {
        // `mpsc::Receiver::recv` is cancel-safe.
        *unit = self.rx.recv().await.ok_or(LinkError::Closed)?;
        Ok(())
    }

    async fn send(&mut self, unit: &mut Vec<u8>) -> Result<(), LinkError> {
        self.tx
            .send(std::mem::take(unit))
            .await
            .map_err(|_| LinkError::Closed)
    }

    fn kind(&self) -> TransportKind {
        TransportKind::Mem
    }
}
