//! Our messages over a byte stream (serial, UDP, in memory): CRC-16 + COBS frames,
//! as `docs/protocol.md` specifies.

use crate::rig::proto::{
    EncodeError, FrameDecoder, Message, VoltageCommand, WireFrame, encode_frame,
};

use super::counters::{Counter, LinkStats};
use super::port::{FramedPort, Framing};

/// Our messages over any transport of byte chunks.
pub(crate) type StreamPort<T> = FramedPort<T, StreamFraming>;

/// A port over `transport`: a datagram medium (UDP, in memory) drops a frame cut off
/// at a unit's end, a stream (serial) waits for its rest.
pub(crate) fn stream_port<T>(transport: T) -> StreamPort<T>
where
    T: super::Transport<Unit = Vec<u8>> + std::fmt::Debug,
{
    let datagrams = !transport.kind().is_stream();
    FramedPort::new(transport, StreamFraming::new(datagrams))
}

/// Received bytes not yet decoded, kept in the port so that `recv` can be cancelled at
/// its only await point without losing anything.
#[derive(Debug)]
pub(crate) struct StreamFraming {
    decoder: FrameDecoder,
    buf: Vec<u8>,
    start: usize,
    /// Each unit is a datagram (UDP, in-memory): a frame cut off at its end is an error,
    /// not the first half of a frame in the next one.
    datagrams: bool,
}

impl StreamFraming {
    fn new(datagrams: bool) -> Self {
        StreamFraming {
            decoder: FrameDecoder::new(),
            buf: Vec::new(),
            start: 0,
            datagrams,
        }
    }
}

impl Framing<Vec<u8>> for StreamFraming {
    fn encode(&mut self, msg: &Message, out: &mut Vec<Vec<u8>>) -> Result<(), EncodeError> {
        let frame = encode_frame(msg)?;
        // One unit; its buffer is reused from message to message.
        out.truncate(1);
        if out.is_empty() {
            out.push(Vec::new());
        }
        out[0].clear();
        out[0].extend_from_slice(frame.as_bytes());
        Ok(())
    }

    fn last_word(&self, sent: &VoltageCommand) -> Option<WireFrame> {
        let stop =
            VoltageCommand::from_volts(sent.seq.wrapping_add(1), sent.answers, 0.0, 0.0, false);
        encode_frame(&Message::Command(stop)).ok()
    }

    fn unit_len(unit: &Vec<u8>) -> usize {
        unit.len()
    }

    fn rx_unit(&mut self) -> &mut Vec<u8> {
        &mut self.buf
    }

    fn received(&mut self, stats: &LinkStats) {
        self.start = 0;
        stats.add(Counter::bytes_in, self.buf.len() as u64);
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
