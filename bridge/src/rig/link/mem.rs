//! In-memory transport: a host end and a device end over channels, for a rig simulated
//! in the same process. It carries encoded frames, so it exercises (and counts) exactly
//! what the wire transports do.

use tokio::sync::mpsc;

use crate::rig::proto::Message;

use super::counters::{Counter, LinkStats};
use super::rx::Rx;
use super::{LinkError, write_frame};

/// Frames in flight per direction before `send` waits for the reader, like a full
/// serial buffer would.
pub const MEM_CAPACITY: usize = 1024;

#[derive(Debug)]
pub(crate) struct Mem {
    tx: mpsc::Sender<Vec<u8>>,
    rx_chan: mpsc::Receiver<Vec<u8>>,
    rx: Rx,
}

impl Mem {
    pub(crate) fn pair() -> (Mem, Mem) {
        let (a_tx, b_rx) = mpsc::channel(MEM_CAPACITY);
        let (b_tx, a_rx) = mpsc::channel(MEM_CAPACITY);
        let end = |tx, rx_chan| Mem {
            tx,
            rx_chan,
            rx: Rx::new(true),
        };
        (end(a_tx, a_rx), end(b_tx, b_rx))
    }

    /// Sends raw bytes as one chunk, good frames or not (tests inject garbage this way).
    pub(crate) async fn send_bytes(
        &mut self,
        bytes: Vec<u8>,
        stats: &LinkStats,
    ) -> Result<(), LinkError> {
        let n = bytes.len() as u64;
        self.tx.send(bytes).await.map_err(|_| LinkError::Closed)?;
        stats.add(Counter::bytes_out, n);
        Ok(())
    }

    pub(crate) async fn send(&mut self, msg: &Message, stats: &LinkStats) -> Result<(), LinkError> {
        let frame = write_frame(msg)?;
        self.send_bytes(frame.as_bytes().to_vec(), stats).await?;
        stats.bump(Counter::frames_out);
        Ok(())
    }

    pub(crate) async fn recv(&mut self, stats: &LinkStats) -> Result<Message, LinkError> {
        loop {
            if let Some(msg) = self.rx.next_message(stats) {
                return Ok(msg);
            }
            // `mpsc::Receiver::recv` is cancel-safe.
            let chunk = self.rx_chan.recv().await.ok_or(LinkError::Closed)?;
            self.rx.replace(chunk, stats);
        }
    }
}
