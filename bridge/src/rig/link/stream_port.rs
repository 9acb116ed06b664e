//! Our messages over a byte stream (serial, UDP, in memory): CRC-16 + COBS frames,
//! as `docs/protocol.md` specifies.

use std::net::SocketAddr;

use crate::rig::proto::{FrameDecoder, Message, encode_frame};

use super::LinkError;
use super::counters::{Counter, LinkStats};
use super::faults::{Fate, FaultPlan, Faulty};
use super::port::{Accounting, PortFuture, Received, RigPort};
use super::transport::{Transport, TransportKind};

/// Our messages over any transport of byte chunks.
#[derive(Debug)]
pub(crate) struct StreamPort<T: Transport<Unit = Vec<u8>>> {
    transport: Faulty<T>,
    rx: Rx,
    /// The frame being sent, kept to reuse its buffer.
    tx: Vec<u8>,
    acct: Accounting,
}

impl<T: Transport<Unit = Vec<u8>> + std::fmt::Debug> StreamPort<T> {
    pub(crate) fn new(transport: T) -> Self {
        let acct = Accounting::default();
        let datagrams = !transport.kind().is_stream();
        StreamPort {
            transport: Faulty::new(transport, acct.stats.clone()),
            rx: Rx::new(datagrams),
            tx: Vec::new(),
            acct,
        }
    }

    async fn send_msg(&mut self, msg: Message) -> Result<(), LinkError> {
        let frame = encode_frame(&msg)?;
        self.tx.clear();
        self.tx.extend_from_slice(frame.as_bytes());
        let n = self.tx.len() as u64;
        self.transport.send(&mut self.tx).await?;
        let stats = &self.acct.stats;
        stats.bump(Counter::frames_out);
        stats.add(Counter::bytes_out, n);
        stats.bump(Counter::messages_out);
        Ok(())
    }

    async fn recv_msg(&mut self) -> Result<Message, LinkError> {
        loop {
            if let Some(msg) = self.rx.next_message(&self.acct.stats) {
                self.transport.accept_peer();
                self.acct.delivered(&msg);
                return Ok(msg);
            }
            // The only await: the transport's `recv` is cancel-safe, and the decoder's
            // state lives in `self`.
            self.transport.recv(&mut self.rx.buf).await?;
            self.rx.start = 0;
            self.acct
                .stats
                .add(Counter::bytes_in, self.rx.buf.len() as u64);
        }
    }
}

impl<T: Transport<Unit = Vec<u8>> + std::fmt::Debug> RigPort for StreamPort<T> {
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

/// Received bytes not yet decoded, kept in the port so that `recv` can be cancelled at
/// its only await point without losing anything.
#[derive(Debug)]
struct Rx {
    decoder: FrameDecoder,
    buf: Vec<u8>,
    start: usize,
    /// Each unit is a datagram (UDP, in-memory): a frame cut off at its end is an error,
    /// not the first half of a frame in the next one.
    datagrams: bool,
}

impl Rx {
    fn new(datagrams: bool) -> Self {
        Rx {
            decoder: FrameDecoder::new(),
            buf: Vec::new(),
            start: 0,
            datagrams,
        }
    }

    /// The next message in the bytes held, counting every bad frame on the way.
    fn next_message(&mut self, stats: &LinkStats) -> Option<Message> {
        while self.start < self.buf.len() {
            let mut input = &self.buf[self.start..];
            let outcome = self.decoder.feed(&mut input);
            self.start = self.buf.len() - input.len();
            match outcome {
                Some(Ok(msg)) => {
                    stats.bump(Counter::frames_in);
                    return Some(msg);
                }
                Some(Err(e)) => {
                    stats.bump(Counter::frames_in);
                    stats.frame_error(&e);
                }
                None => {}
            }
        }
        if self.datagrams && self.decoder.has_partial() {
            self.decoder.reset();
            stats.bump(Counter::frames_in);
            stats.bump(Counter::framing_errors);
        }
        None
    }
}
