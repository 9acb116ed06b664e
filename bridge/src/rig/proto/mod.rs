//! The rig wire protocol, version [`PROTOCOL_VERSION`].
//!
//! Pure functions over byte slices: no allocation, no I/O, `no_std`, so rig firmware
//! written in Rust can share this code. `docs/protocol.md` is the specification (every
//! byte, the CRC, the CAN identifiers, the timing, test vectors); this module follows it.
//!
//! - [`messages`]: the messages and their payload layout (type byte + little-endian body).
//! - [`serial`]: framing for byte streams (serial, UDP, in-memory): CRC-16 + COBS + `0x00`.
//! - [`can`]: mapping onto classic CAN 2.0 frames and a reassembler for multi-frame messages.
//!
//! Counts and millivolts exist only here; everything outside speaks SI units through the
//! helpers ([`VoltageCommand::from_volts`], [`DeviceInfo::pitch_rad`], [`Gyro::rad_per_s`]).

pub mod can;
pub mod messages;
pub mod serial;

pub use can::{CanConfig, CanConfigError, CanError, CanFrame, CanFrames, CanReassembler};
pub use messages::{
    DeviceInfo, Fault, FaultCode, Gyro, Heartbeat, Hello, Message, MessageKind, SensorSample,
    Status, VoltageCommand,
};
pub use serial::{
    FrameDecoder, FrameError, WireFrame, decode_frame, encode_frame, encode_frame_into,
};

/// The protocol version this code speaks. Carried by [`Hello`] and [`DeviceInfo`].
pub const PROTOCOL_VERSION: u8 = 1;

/// Why a payload could not be turned into a [`Message`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// A frame with no bytes at all where a message type was expected.
    #[error("empty payload: no message type byte")]
    Empty,
    /// The type byte names no message of this protocol version.
    #[error("unknown message type 0x{0:02x}")]
    UnknownType(u8),
    /// The body has the wrong number of bytes for its type.
    #[error("{kind} body is {got} bytes, expected {expected}")]
    BadLength {
        /// The message the type byte named.
        kind: MessageKind,
        /// The length the protocol requires (the minimum, for `Hello` and `DeviceInfo`).
        expected: usize,
        /// The length received.
        got: usize,
    },
    /// A field holds a value the protocol forbids (e.g. zero counts per revolution).
    #[error("{kind} field `{field}` is out of range")]
    InvalidField {
        /// The message the field belongs to.
        kind: MessageKind,
        /// The field's name as in `docs/protocol.md`.
        field: &'static str,
    },
}

/// Why a message could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The output buffer cannot hold the encoding.
    #[error("output buffer of {got} bytes is too small, {needed} needed")]
    BufferTooSmall {
        /// Bytes the encoding needs.
        needed: usize,
        /// Bytes the buffer has.
        got: usize,
    },
    /// A field holds a value the receiver would reject (so it is never sent).
    #[error("{kind} field `{field}` is out of range")]
    InvalidField {
        /// The message the field belongs to.
        kind: MessageKind,
        /// The field's name as in `docs/protocol.md`.
        field: &'static str,
    },
}
