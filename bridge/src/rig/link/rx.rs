//! Received bytes not yet decoded, kept in the link so that `recv` can be cancelled at
//! its only await point without losing anything.

use crate::rig::proto::{FrameDecoder, Message};

use super::counters::{Counter, LinkStats};

/// Bytes read per syscall; also the largest UDP datagram taken whole.
pub(crate) const READ_CHUNK: usize = 2048;

#[derive(Debug)]
pub(crate) struct Rx {
    decoder: FrameDecoder,
    buf: Vec<u8>,
    start: usize,
    /// Each fill is a datagram (UDP, in-memory): a frame cut off at its end is an error,
    /// not the first half of a frame in the next one.
    datagrams: bool,
}

impl Rx {
    pub(crate) fn new(datagrams: bool) -> Self {
        Rx {
            decoder: FrameDecoder::new(),
            buf: Vec::with_capacity(READ_CHUNK),
            start: 0,
            datagrams,
        }
    }

    /// The next message in the bytes held, counting every bad frame on the way.
    pub(crate) fn next_message(&mut self, stats: &LinkStats) -> Option<Message> {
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

    /// A buffer to read into; call [`Rx::filled`] with the count read.
    pub(crate) fn space(&mut self) -> &mut [u8] {
        self.buf.resize(READ_CHUNK, 0);
        // Until `filled`, nothing is pending: a read cancelled here leaves no stale bytes.
        self.start = self.buf.len();
        &mut self.buf
    }

    pub(crate) fn filled(&mut self, n: usize, stats: &LinkStats) {
        self.buf.truncate(n);
        self.start = 0;
        stats.add(Counter::bytes_in, n as u64);
    }

    /// Takes a received chunk as it is (in-memory transport).
    pub(crate) fn replace(&mut self, chunk: Vec<u8>, stats: &LinkStats) {
        stats.add(Counter::bytes_in, chunk.len() as u64);
        self.buf = chunk;
        self.start = 0;
    }
}
