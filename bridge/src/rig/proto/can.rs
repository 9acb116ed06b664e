//! Mapping of the messages onto classic CAN 2.0 data frames (11-bit identifiers, at most
//! 8 data bytes), and a reassembler for the messages that take more than one frame.
//!
//! A device owns 16 consecutive identifiers from a configurable base (a multiple of 0x10,
//! so one acceptance filter `id & 0x7F0 == base` selects them). Lower identifiers win
//! arbitration, so faults come first, then commands (the host must not be starved by the
//! sample stream), then samples. CAN has its own CRC-15 per frame: no CRC is added here.
//!
//! Multi-frame messages are sent back to back in ascending identifier order. Their first
//! frame carries the full sequence number; the last frame repeats its low byte, so that a
//! receiver never merges frames of two different messages (see [`CanReassembler`]).

use super::messages::{DeviceInfo, MessageKind, SensorSample, VoltageCommand};
use super::{DecodeError, EncodeError, Message};

/// The default base identifier.
pub const DEFAULT_BASE_ID: u16 = 0x100;

/// Identifiers a device owns from its base.
pub const ID_SPAN: u16 = 0x10;

/// Identifier offsets from the base.
pub mod offset {
    /// `Fault`, device → host, 6 bytes.
    pub const FAULT: u16 = 0x0;
    /// `VoltageCommand` part A, host → device, 8 bytes.
    pub const COMMAND_A: u16 = 0x1;
    /// `VoltageCommand` part B, host → device, 6 bytes.
    pub const COMMAND_B: u16 = 0x2;
    /// `SensorSample` part A, device → host, 8 bytes.
    pub const SAMPLE_A: u16 = 0x3;
    /// `SensorSample` part B, device → host, 8 bytes.
    pub const SAMPLE_B: u16 = 0x4;
    /// `SensorSample` part C, device → host, 8 bytes.
    pub const SAMPLE_C: u16 = 0x5;
    /// `Heartbeat`, device → host, 8 bytes.
    pub const HEARTBEAT: u16 = 0x6;
    /// `Hello`, host → device, 1 byte (or more from a later version).
    pub const HELLO: u16 = 0x7;
    /// `DeviceInfo` part A, device → host, 8 bytes.
    pub const INFO_A: u16 = 0x8;
    /// `DeviceInfo` part B, device → host, 8 bytes.
    pub const INFO_B: u16 = 0x9;
}

/// A base identifier that cannot hold the device's 16 identifiers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "CAN base id 0x{0:x} is invalid: it must be a multiple of 0x10 and at most 0x7f0 (11-bit identifiers)"
)]
pub struct CanConfigError(pub u32);

/// Where a device's identifiers start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanConfig {
    base_id: u16,
}

impl Default for CanConfig {
    fn default() -> Self {
        CanConfig {
            base_id: DEFAULT_BASE_ID,
        }
    }
}

impl CanConfig {
    /// The mask that, with [`CanConfig::base_id`], selects exactly the device's identifiers.
    pub const FILTER_MASK: u16 = 0x7f0;

    /// A configuration with the given base identifier.
    pub const fn new(base_id: u32) -> Result<Self, CanConfigError> {
        if !base_id.is_multiple_of(ID_SPAN as u32) || base_id > 0x7f0 {
            return Err(CanConfigError(base_id));
        }
        Ok(CanConfig {
            base_id: base_id as u16,
        })
    }

    /// The base identifier.
    pub const fn base_id(&self) -> u16 {
        self.base_id
    }

    /// The identifier at `offset` (see [`offset`]).
    pub const fn id(&self, offset: u16) -> u16 {
        self.base_id + offset
    }

    /// The frames that carry `msg`, in the order to send them.
    pub fn encode(&self, msg: &Message) -> Result<CanFrames, EncodeError> {
        let kind = msg.kind();
        let mut body = [0u8; SensorSample::BODY_LEN];
        let body = &mut body[..kind.body_len()];
        msg.encode_body(body)?;
        let mut frames = CanFrames::default();
        for part in parts(kind) {
            let mut data = [0u8; 8];
            let mut len = 0;
            if part.tagged {
                // The sequence number is the first field of every tagged message.
                data[0] = body[0];
                len = 1;
            }
            data[len..len + part.len].copy_from_slice(&body[part.at..part.at + part.len]);
            len += part.len;
            frames.push(CanFrame {
                id: self.id(part.offset),
                len: len as u8,
                data,
            });
        }
        Ok(frames)
    }
}

/// One classic CAN data frame with an 11-bit identifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A frame, if `id` fits 11 bits and `data` 8 bytes.
    pub fn new(id: u16, data: &[u8]) -> Option<Self> {
        if id > 0x7ff || data.len() > 8 {
            return None;
        }
        let mut frame = CanFrame {
            id,
            len: data.len() as u8,
            data: [0; 8],
        };
        frame.data[..data.len()].copy_from_slice(data);
        Some(frame)
    }

    /// The 11-bit identifier.
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The data bytes (DLC of them).
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }
}

/// The one to three frames of one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CanFrames {
    frames: [CanFrame; 3],
    len: usize,
}

impl CanFrames {
    fn push(&mut self, frame: CanFrame) {
        self.frames[self.len] = frame;
        self.len += 1;
    }

    /// The frames, in sending order.
    pub fn as_slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }
}

impl<'a> IntoIterator for &'a CanFrames {
    type Item = &'a CanFrame;
    type IntoIter = core::slice::Iter<'a, CanFrame>;
    fn into_iter(self) -> Self::IntoIter {
        self.as_slice().iter()
    }
}

/// Why a CAN frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CanError {
    /// An identifier in the device's range that no message uses.
    #[error("CAN id 0x{0:03x} is in the device's range but unassigned")]
    UnknownId(u16),
    /// A frame with the wrong number of data bytes for its identifier.
    #[error("CAN id 0x{id:03x} carries {got} data bytes, expected {expected}")]
    BadLength {
        /// The frame's identifier.
        id: u16,
        /// The data length the layout requires.
        expected: usize,
        /// The data length received.
        got: usize,
    },
    /// The reassembled body is not a valid message.
    #[error("malformed message: {0}")]
    Message(#[from] DecodeError),
}

/// One frame's share of a message body.
struct Part {
    offset: u16,
    /// Where in the body the part's bytes start.
    at: usize,
    len: usize,
    /// Prefixed by the low byte of the sequence number (the last part of a sequenced
    /// multi-frame message).
    tagged: bool,
}

const fn part(offset: u16, at: usize, len: usize, tagged: bool) -> Part {
    Part {
        offset,
        at,
        len,
        tagged,
    }
}

const HELLO_PARTS: [Part; 1] = [part(offset::HELLO, 0, 1, false)];
const INFO_PARTS: [Part; 2] = [
    part(offset::INFO_A, 0, 8, false),
    part(offset::INFO_B, 8, 8, false),
];
const SAMPLE_PARTS: [Part; 3] = [
    part(offset::SAMPLE_A, 0, 8, false),
    part(offset::SAMPLE_B, 8, 8, false),
    part(offset::SAMPLE_C, 16, 7, true),
];
const COMMAND_PARTS: [Part; 2] = [
    part(offset::COMMAND_A, 0, 8, false),
    part(offset::COMMAND_B, 8, 5, true),
];
const HEARTBEAT_PARTS: [Part; 1] = [part(offset::HEARTBEAT, 0, 8, false)];
const FAULT_PARTS: [Part; 1] = [part(offset::FAULT, 0, 6, false)];

const fn parts(kind: MessageKind) -> &'static [Part] {
    match kind {
        MessageKind::Hello => &HELLO_PARTS,
        MessageKind::Info => &INFO_PARTS,
        MessageKind::Sample => &SAMPLE_PARTS,
        MessageKind::Command => &COMMAND_PARTS,
        MessageKind::Heartbeat => &HEARTBEAT_PARTS,
        MessageKind::Fault => &FAULT_PARTS,
    }
}

/// Which message and which of its parts an identifier offset carries.
fn lookup(offset: u16) -> Option<(MessageKind, usize)> {
    [
        MessageKind::Hello,
        MessageKind::Info,
        MessageKind::Sample,
        MessageKind::Command,
        MessageKind::Heartbeat,
        MessageKind::Fault,
    ]
    .into_iter()
    .find_map(|kind| {
        parts(kind)
            .iter()
            .position(|p| p.offset == offset)
            .map(|i| (kind, i))
    })
}

/// A message body being collected, part by part.
#[derive(Clone, Copy)]
struct Pending<const N: usize> {
    body: [u8; N],
    /// The index of the part expected next; 0 = nothing collected.
    next: usize,
}

impl<const N: usize> Default for Pending<N> {
    fn default() -> Self {
        Pending {
            body: [0; N],
            next: 0,
        }
    }
}

/// Turns received CAN frames back into messages.
///
/// Grouping rule (the spec's, `docs/protocol.md`): part A opens a group keyed by the
/// sequence number it carries, replacing (and dropping) any open group of the same
/// message; each further part must be the next one in order; the tagged last part must
/// repeat the low byte of the group's sequence number. Anything else (a missing part, a
/// part out of order, a part with no open group, a wrong tag) drops what was collected
/// and counts one incomplete group. State is a fixed few bytes: nothing grows.
#[derive(Clone)]
pub struct CanReassembler {
    config: CanConfig,
    info: Pending<{ DeviceInfo::BODY_LEN }>,
    sample: Pending<{ SensorSample::BODY_LEN }>,
    command: Pending<{ VoltageCommand::BODY_LEN }>,
    incomplete: u32,
}

impl core::fmt::Debug for CanReassembler {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CanReassembler")
            .field("config", &self.config)
            .field("incomplete", &self.incomplete)
            .finish_non_exhaustive()
    }
}

impl CanReassembler {
    /// A reassembler for the identifiers of `config`.
    pub fn new(config: CanConfig) -> Self {
        CanReassembler {
            config,
            info: Pending::default(),
            sample: Pending::default(),
            command: Pending::default(),
            incomplete: 0,
        }
    }

    /// The configuration it was made with.
    pub fn config(&self) -> &CanConfig {
        &self.config
    }

    /// Groups dropped as incomplete so far (wrapping).
    pub fn incomplete_groups(&self) -> u32 {
        self.incomplete
    }

    /// Feeds one received frame. Returns the message it completed, if any. Frames whose
    /// identifier is outside the device's 16 are not ours and are ignored (`Ok(None)`).
    pub fn push(&mut self, id: u16, data: &[u8]) -> Result<Option<Message>, CanError> {
        let base = self.config.base_id;
        if !(base..base + ID_SPAN).contains(&id) {
            return Ok(None);
        }
        let (kind, index) = lookup(id - base).ok_or(CanError::UnknownId(id))?;
        let all = parts(kind);
        let part = &all[index];
        let expected = part.len + usize::from(part.tagged);
        // Hello may grow in later versions; a v1 receiver reads its first byte.
        let length_ok = if kind == MessageKind::Hello {
            data.len() >= expected
        } else {
            data.len() == expected
        };
        if !length_ok {
            return Err(CanError::BadLength {
                id,
                expected,
                got: data.len(),
            });
        }
        let body = match kind {
            MessageKind::Info => self.collect_info(index, data),
            MessageKind::Sample => self.collect_sample(index, data),
            MessageKind::Command => self.collect_command(index, data),
            // Single-frame messages decode straight from the frame.
            _ => return Ok(Some(Message::decode_body(kind, data)?)),
        };
        match body {
            Some(body) => Ok(Some(Message::decode_body(kind, &body.0[..body.1])?)),
            None => Ok(None),
        }
    }

    /// Feeds one received frame (see [`CanReassembler::push`]).
    pub fn push_frame(&mut self, frame: &CanFrame) -> Result<Option<Message>, CanError> {
        self.push(frame.id(), frame.data())
    }

    fn collect_info(&mut self, index: usize, data: &[u8]) -> Option<Body> {
        collect(
            &mut self.info,
            &mut self.incomplete,
            &INFO_PARTS,
            index,
            data,
        )
    }

    fn collect_sample(&mut self, index: usize, data: &[u8]) -> Option<Body> {
        collect(
            &mut self.sample,
            &mut self.incomplete,
            &SAMPLE_PARTS,
            index,
            data,
        )
    }

    fn collect_command(&mut self, index: usize, data: &[u8]) -> Option<Body> {
        collect(
            &mut self.command,
            &mut self.incomplete,
            &COMMAND_PARTS,
            index,
            data,
        )
    }
}

/// A completed body and its length.
struct Body([u8; SensorSample::BODY_LEN], usize);

fn collect<const N: usize>(
    pending: &mut Pending<N>,
    incomplete: &mut u32,
    parts: &[Part],
    index: usize,
    data: &[u8],
) -> Option<Body> {
    let mut drop_group = |pending: &mut Pending<N>| {
        *incomplete = incomplete.wrapping_add(1);
        pending.next = 0;
    };
    if index == 0 {
        if pending.next != 0 {
            drop_group(pending);
        }
    } else if pending.next != index {
        // Out of order, a repeat, or no open group: this frame and anything collected go.
        drop_group(pending);
        return None;
    }
    let part = &parts[index];
    let bytes = if part.tagged {
        if data[0] != pending.body[0] {
            drop_group(pending);
            return None;
        }
        &data[1..]
    } else {
        data
    };
    pending.body[part.at..part.at + part.len].copy_from_slice(bytes);
    pending.next = index + 1;
    if pending.next < parts.len() {
        return None;
    }
    pending.next = 0;
    let mut body = Body([0; SensorSample::BODY_LEN], N);
    body.0[..N].copy_from_slice(&pending.body);
    Some(body)
}

#[cfg(test)]
mod tests {
    use super::super::{Fault, FaultCode, Gyro, Hello, Status};
    use super::*;

    fn sample(seq: u32) -> Message {
        Message::Sample(SensorSample {
            seq,
            timestamp_us: 7 * seq,
            pitch_counts: -100,
            yaw_counts: 9000,
            gyro: Some(Gyro { x: 1, y: -2, z: 3 }),
            status: Status::MOTORS_ENABLED,
        })
    }

    fn feed_all(r: &mut CanReassembler, frames: &[CanFrame]) -> Option<Message> {
        let mut out = None;
        for f in frames {
            if let Some(m) = r.push_frame(f).unwrap() {
                assert!(out.is_none(), "two messages from one group");
                out = Some(m);
            }
        }
        out
    }

    #[test]
    fn base_id_is_validated() {
        assert!(CanConfig::new(0x100).is_ok());
        assert!(CanConfig::new(0x7f0).is_ok());
        assert_eq!(CanConfig::new(0x101), Err(CanConfigError(0x101)));
        assert_eq!(CanConfig::new(0x800), Err(CanConfigError(0x800)));
    }

    #[test]
    fn frame_counts_and_ids() {
        let cfg = CanConfig::new(0x200).unwrap();
        let frames = cfg.encode(&sample(0x1234_5678)).unwrap();
        let ids: [u16; 3] = core::array::from_fn(|i| frames.as_slice()[i].id());
        assert_eq!(ids, [0x203, 0x204, 0x205]);
        assert_eq!(frames.as_slice()[2].data()[0], 0x78);
        let cmd = Message::Command(VoltageCommand::from_volts(9, 8, 1.0, -1.0, true));
        assert_eq!(cfg.encode(&cmd).unwrap().as_slice().len(), 2);
        let hello = cfg.encode(&Message::Hello(Hello::default())).unwrap();
        assert_eq!(hello.as_slice(), &[CanFrame::new(0x207, &[1]).unwrap()]);
    }

    #[test]
    fn missing_or_stale_parts_drop_the_group() {
        let cfg = CanConfig::default();
        let mut r = CanReassembler::new(cfg);
        let a = cfg.encode(&sample(1)).unwrap();
        let b = cfg.encode(&sample(2)).unwrap();
        let (a, b) = (a.as_slice(), b.as_slice());
        // Part C of sample 1 lost: sample 2's part A drops group 1, sample 2 completes.
        assert_eq!(
            feed_all(&mut r, &[a[0], a[1], b[0], b[1], b[2]]),
            Some(sample(2))
        );
        assert_eq!(r.incomplete_groups(), 1);
        // Part A of sample 2 lost: its B and C are orphans; nothing is merged with sample 1.
        assert_eq!(feed_all(&mut r, &[a[0], a[1], a[2]]), Some(sample(1)));
        assert_eq!(feed_all(&mut r, &[b[1], b[2]]), None);
        assert_eq!(r.incomplete_groups(), 3);
        // Sample 1's C after sample 2's A and B: the tag does not match.
        assert_eq!(feed_all(&mut r, &[a[0], a[1], b[0], b[1], a[2]]), None);
        assert_eq!(r.incomplete_groups(), 5);
        // And the next whole group is delivered.
        assert_eq!(feed_all(&mut r, a), Some(sample(1)));
    }

    #[test]
    fn bad_frames_are_typed_errors() {
        let mut r = CanReassembler::new(CanConfig::default());
        assert_eq!(r.push(0x10c, &[]), Err(CanError::UnknownId(0x10c)));
        assert_eq!(
            r.push(0x106, &[0; 7]),
            Err(CanError::BadLength {
                id: 0x106,
                expected: 8,
                got: 7
            })
        );
        assert_eq!(r.push(0x0ff, &[1, 2, 3]), Ok(None));
        // INFO with zero counts per revolution.
        assert!(
            r.push(0x108, &[1, 1, 0xf4, 1, 0, 0, 0, 0])
                .unwrap()
                .is_none()
        );
        assert!(matches!(r.push(0x109, &[0; 8]), Err(CanError::Message(_))));
        let fault = Message::Fault(Fault {
            code: FaultCode::SUPPLY,
            detail: 11_800,
        });
        let frames = CanConfig::default().encode(&fault).unwrap();
        assert_eq!(feed_all(&mut r, frames.as_slice()), Some(fault));
    }
}
