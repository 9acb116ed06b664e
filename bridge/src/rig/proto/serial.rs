//! Framing for byte streams: serial ports, and the same bytes in UDP datagrams and
//! in-memory channels.
//!
//! A frame on the wire is `0x00 ‖ COBS(payload ‖ crc16_le(payload)) ‖ 0x00`: COBS removes
//! every zero from the frame, so `0x00` marks frame boundaries, and a receiver that starts
//! mid-stream or meets garbage loses at most the frame it is in. The leading delimiter
//! ends any garbage or cut-off frame before this one, so that it cannot take this frame
//! down with it; receivers treat a run of delimiters as one.

use crc::{CRC_16_IBM_3740, Crc};

use super::messages::MAX_PAYLOAD_LEN;
use super::{DecodeError, EncodeError, Message};

/// CRC-16/IBM-3740, also known as CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no
/// reflection, no final XOR, check value 0x29B1. Sent little-endian after the payload.
pub const CRC16: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);

/// Bytes of CRC after each payload.
pub const CRC_LEN: usize = 2;

/// The frame delimiter.
pub const DELIMITER: u8 = 0x00;

/// Longest frame this version sends, both delimiters included (a sample: 29 bytes).
pub const MAX_WIRE_LEN: usize = cobs::max_encoding_length(MAX_PAYLOAD_LEN + CRC_LEN) + 2;

/// Encoded bytes the decoder keeps between two delimiters. Larger than any frame of this
/// version so that a newer peer's longer `Hello`/`DeviceInfo` still gets through; a longer
/// run of non-zero bytes is garbage and is dropped as [`FrameError::TooLong`].
pub const DECODER_CAPACITY: usize = 64;

/// Why a frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// More than [`DECODER_CAPACITY`] bytes without a delimiter.
    #[error("frame longer than {max} bytes before the delimiter")]
    TooLong {
        /// The decoder's capacity.
        max: usize,
    },
    /// The bytes between two delimiters are not valid COBS.
    #[error("invalid COBS encoding")]
    Cobs,
    /// Too few bytes for a type byte and a CRC.
    #[error("frame of {len} bytes is too short for a type byte and a CRC")]
    TooShort {
        /// Decoded length.
        len: usize,
    },
    /// The CRC does not match the payload.
    #[error("CRC mismatch: frame says 0x{received:04x}, payload gives 0x{computed:04x}")]
    Crc {
        /// The CRC carried by the frame.
        received: u16,
        /// The CRC of the payload as received.
        computed: u16,
    },
    /// The frame is intact but its payload is not a valid message.
    #[error("malformed message: {0}")]
    Message(#[from] DecodeError),
}

/// One encoded frame, delimiters included.
#[derive(Clone, Copy)]
pub struct WireFrame {
    bytes: [u8; MAX_WIRE_LEN],
    len: usize,
}

impl WireFrame {
    /// The bytes to send.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

impl core::fmt::Debug for WireFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "WireFrame({:02x?})", self.as_bytes())
    }
}

/// Encodes `msg` as one frame.
pub fn encode_frame(msg: &Message) -> Result<WireFrame, EncodeError> {
    let mut bytes = [0u8; MAX_WIRE_LEN];
    let len = encode_frame_into(msg, &mut bytes)?;
    Ok(WireFrame { bytes, len })
}

/// Encodes `msg` as one frame at the start of `out`; returns the frame's length
/// (delimiters included). `out` of [`MAX_WIRE_LEN`] bytes always suffices.
pub fn encode_frame_into(msg: &Message, out: &mut [u8]) -> Result<usize, EncodeError> {
    let mut raw = [0u8; MAX_PAYLOAD_LEN + CRC_LEN];
    let n = msg.encode_payload(&mut raw)?;
    let crc = CRC16.checksum(&raw[..n]);
    raw[n..n + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    let raw = &raw[..n + CRC_LEN];
    let needed = cobs::max_encoding_length(raw.len()) + 2;
    let got = out.len();
    let out = out
        .get_mut(..needed)
        .ok_or(EncodeError::BufferTooSmall { needed, got })?;
    out[0] = DELIMITER;
    let k = cobs::try_encode(raw, &mut out[1..])
        .map_err(|_| EncodeError::BufferTooSmall { needed, got })?;
    out[1 + k] = DELIMITER;
    Ok(k + 2)
}

/// Decodes one frame given without its delimiter. `encoded` is overwritten (COBS is
/// undone in place).
pub fn decode_frame(encoded: &mut [u8]) -> Result<Message, FrameError> {
    if encoded.contains(&DELIMITER) {
        return Err(FrameError::Cobs);
    }
    let len = cobs::decode_in_place(encoded).map_err(|_| FrameError::Cobs)?;
    let raw = encoded.get(..len).ok_or(FrameError::Cobs)?;
    if len < 1 + CRC_LEN {
        return Err(FrameError::TooShort { len });
    }
    let (payload, crc) = raw.split_at(len - CRC_LEN);
    let received = u16::from_le_bytes([crc[0], crc[1]]);
    let computed = CRC16.checksum(payload);
    if received != computed {
        return Err(FrameError::Crc { received, computed });
    }
    Ok(Message::decode_payload(payload)?)
}

/// Incremental frame decoder with a fixed buffer: feed it bytes in chunks of any size,
/// get messages and typed errors out. It never allocates, never grows and never panics.
///
/// ```
/// use aero_bridge::rig::proto::{FrameDecoder, Hello, Message, encode_frame};
/// let frame = encode_frame(&Message::Hello(Hello::default())).unwrap();
/// let mut decoder = FrameDecoder::new();
/// let mut input = frame.as_bytes();
/// assert_eq!(decoder.feed(&mut input), Some(Ok(Message::Hello(Hello::default()))));
/// assert!(input.is_empty());
/// ```
#[derive(Clone)]
pub struct FrameDecoder {
    buf: [u8; DECODER_CAPACITY],
    len: usize,
    overflowed: bool,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl core::fmt::Debug for FrameDecoder {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FrameDecoder")
            .field("pending", &self.len)
            .field("overflowed", &self.overflowed)
            .finish()
    }
}

impl FrameDecoder {
    /// An idle decoder.
    pub const fn new() -> Self {
        FrameDecoder {
            buf: [0; DECODER_CAPACITY],
            len: 0,
            overflowed: false,
        }
    }

    /// Consumes bytes from the front of `input` up to and including the next delimiter
    /// and returns that frame's outcome; returns `None` once `input` is used up with no
    /// frame completed (the partial frame is kept for the next call).
    ///
    /// Runs of delimiters (empty frames) are idle fill, not errors.
    pub fn feed(&mut self, input: &mut &[u8]) -> Option<Result<Message, FrameError>> {
        while let Some((&byte, rest)) = input.split_first() {
            *input = rest;
            if let Some(outcome) = self.push_byte(byte) {
                return Some(outcome);
            }
        }
        None
    }

    /// Feeds one byte; returns the outcome when it completed a frame.
    pub fn push_byte(&mut self, byte: u8) -> Option<Result<Message, FrameError>> {
        if byte != DELIMITER {
            match self.buf.get_mut(self.len) {
                Some(slot) => {
                    *slot = byte;
                    self.len += 1;
                }
                None => self.overflowed = true,
            }
            return None;
        }
        let len = core::mem::take(&mut self.len);
        if core::mem::take(&mut self.overflowed) {
            return Some(Err(FrameError::TooLong {
                max: DECODER_CAPACITY,
            }));
        }
        if len == 0 {
            return None;
        }
        Some(decode_frame(&mut self.buf[..len]))
    }

    /// An iterator over the outcomes of the frames that `bytes` completes.
    pub fn decode<'d, 'b>(&'d mut self, bytes: &'b [u8]) -> Frames<'d, 'b> {
        Frames {
            decoder: self,
            input: bytes,
        }
    }

    /// Whether bytes of an unfinished frame are held.
    pub fn has_partial(&self) -> bool {
        self.len > 0 || self.overflowed
    }

    /// Drops any unfinished frame (e.g. at the end of a datagram, which ends its frames).
    pub fn reset(&mut self) {
        self.len = 0;
        self.overflowed = false;
    }
}

/// Iterator returned by [`FrameDecoder::decode`].
pub struct Frames<'d, 'b> {
    decoder: &'d mut FrameDecoder,
    input: &'b [u8],
}

impl Iterator for Frames<'_, '_> {
    type Item = Result<Message, FrameError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.decoder.feed(&mut self.input)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec::Vec;

    use super::super::{Fault, FaultCode, Heartbeat, SensorSample, Status};
    use super::*;

    fn sample(seq: u32) -> Message {
        Message::Sample(SensorSample {
            seq,
            timestamp_us: 1000 * seq,
            pitch_counts: -5,
            yaw_counts: 0,
            gyro: None,
            status: Status::MOTORS_ENABLED,
        })
    }

    #[test]
    fn crc_is_ccitt_false() {
        assert_eq!(CRC16.checksum(b"123456789"), 0x29b1);
    }

    #[test]
    fn max_wire_len_fits_the_longest_message() {
        assert_eq!(MAX_WIRE_LEN, 29);
        assert_eq!(encode_frame(&sample(7)).unwrap().as_bytes().len(), 29);
    }

    #[test]
    fn chunks_of_any_size_decode_the_same() {
        let mut stream = [0u8; 3 * MAX_WIRE_LEN];
        let mut n = 0;
        for seq in 0..3 {
            n += encode_frame_into(&sample(seq), &mut stream[n..]).unwrap();
        }
        for chunk in 1..=n {
            let mut d = FrameDecoder::new();
            let mut got = 0u32;
            for part in stream[..n].chunks(chunk) {
                for outcome in d.decode(part) {
                    assert_eq!(outcome, Ok(sample(got)), "chunk size {chunk}");
                    got += 1;
                }
            }
            assert_eq!(got, 3, "chunk size {chunk}");
            assert!(!d.has_partial());
        }
    }

    #[test]
    fn mid_stream_start_loses_only_the_cut_frame() {
        let mut stream = Vec::new();
        stream.extend_from_slice(&encode_frame(&sample(1)).unwrap().as_bytes()[5..]);
        stream.extend_from_slice(encode_frame(&sample(2)).unwrap().as_bytes());
        let mut d = FrameDecoder::new();
        let outcomes: Vec<_> = d.decode(&stream).collect();
        assert_eq!(outcomes.len(), 2);
        assert!(outcomes[0].is_err());
        assert_eq!(outcomes[1], Ok(sample(2)));
    }

    #[test]
    fn errors_are_typed() {
        let mut d = FrameDecoder::new();
        // A flipped payload bit is a CRC error (no zero bytes, so byte 3 is data, not a
        // COBS code).
        let f = encode_frame(&Message::Heartbeat(Heartbeat {
            uptime_ms: 0x0403_0201,
            status: Status::MOTORS_ENABLED,
            watchdog_trips: 5,
            rx_errors: 0x0706,
        }))
        .unwrap();
        let mut bad = [0u8; MAX_WIRE_LEN];
        let bad = &mut bad[..f.as_bytes().len()];
        bad.copy_from_slice(f.as_bytes());
        bad[4] ^= 0x10;
        assert!(matches!(
            d.decode(bad).next(),
            Some(Err(FrameError::Crc { .. }))
        ));
        // Two bytes can carry no CRC.
        assert_eq!(
            d.decode(&[0x02, 0x05, 0x00]).next(),
            Some(Err(FrameError::TooShort { len: 1 }))
        );
        // A COBS code pointing past the end of the frame.
        assert_eq!(
            d.decode(&[0x09, 0x01, 0x00]).next(),
            Some(Err(FrameError::Cobs))
        );
        // An endless run of non-zero bytes is dropped at the next delimiter.
        for _ in 0..1000 {
            assert_eq!(d.push_byte(0x55), None);
        }
        assert_eq!(
            d.push_byte(0),
            Some(Err(FrameError::TooLong {
                max: DECODER_CAPACITY
            }))
        );
        // And the decoder works again at once.
        let f = encode_frame(&Message::Fault(Fault {
            code: FaultCode::ENCODER,
            detail: 1,
        }))
        .unwrap();
        assert!(matches!(
            d.decode(f.as_bytes()).next(),
            Some(Ok(Message::Fault(_)))
        ));
    }

    #[test]
    fn idle_delimiters_are_not_frames() {
        let mut d = FrameDecoder::new();
        assert_eq!(d.decode(&[0, 0, 0, 0]).count(), 0);
    }
}
