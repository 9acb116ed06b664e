//! The messages and their payload layout.
//!
//! A payload is one type byte followed by the message body; every multi-byte field is
//! little-endian (the byte order of the microcontrollers that will run the firmware).
//! Framing (serial CRC + COBS, or CAN frames) wraps a payload; this file knows nothing of it.

use core::fmt;

use super::{DecodeError, EncodeError, PROTOCOL_VERSION};

/// Largest payload (type byte + body) of this protocol version: a [`SensorSample`].
pub const MAX_PAYLOAD_LEN: usize = 1 + SensorSample::BODY_LEN;

/// The amplifier's limit. Commands beyond it are rejected on both ends, so a corrupted
/// frame that slipped past the CRC still cannot ask for more.
pub const MAX_MILLIVOLTS: i16 = 24_000;

/// One LSB of a gyro axis: 1 mrad/s, so an `i16` spans ±32.767 rad/s (±1877 °/s).
pub const GYRO_RAD_PER_S_PER_LSB: f64 = 1e-3;

/// The kind of a message, with its type byte on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    /// [`Hello`], type `0x01`.
    Hello = 0x01,
    /// [`DeviceInfo`], type `0x02`.
    Info = 0x02,
    /// [`SensorSample`], type `0x10`.
    Sample = 0x10,
    /// [`VoltageCommand`], type `0x11`.
    Command = 0x11,
    /// [`Heartbeat`], type `0x20`.
    Heartbeat = 0x20,
    /// [`Fault`], type `0x21`.
    Fault = 0x21,
}

impl MessageKind {
    /// The kind a type byte names, if any.
    pub const fn from_type_byte(byte: u8) -> Option<Self> {
        Some(match byte {
            0x01 => Self::Hello,
            0x02 => Self::Info,
            0x10 => Self::Sample,
            0x11 => Self::Command,
            0x20 => Self::Heartbeat,
            0x21 => Self::Fault,
            _ => return None,
        })
    }

    /// The type byte on the wire.
    pub const fn type_byte(self) -> u8 {
        self as u8
    }

    /// The body length in version 1 (for `Hello` and `DeviceInfo`, the minimum).
    pub const fn body_len(self) -> usize {
        match self {
            Self::Hello => Hello::BODY_LEN,
            Self::Info => DeviceInfo::BODY_LEN,
            Self::Sample => SensorSample::BODY_LEN,
            Self::Command => VoltageCommand::BODY_LEN,
            Self::Heartbeat => Heartbeat::BODY_LEN,
            Self::Fault => Fault::BODY_LEN,
        }
    }

    /// `Hello` and `DeviceInfo` may only grow in later versions (so that a host and a
    /// device of different versions can still tell each other their version); a receiver
    /// ignores bytes past the version-1 body. Every other body has an exact length.
    const fn is_extensible(self) -> bool {
        matches!(self, Self::Hello | Self::Info)
    }
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Hello => "Hello",
            Self::Info => "DeviceInfo",
            Self::Sample => "SensorSample",
            Self::Command => "VoltageCommand",
            Self::Heartbeat => "Heartbeat",
            Self::Fault => "Fault",
        })
    }
}

bitflags::bitflags! {
    /// Status bits shared by [`SensorSample`] and [`Heartbeat`].
    ///
    /// Bit 7 of the status byte is not part of it: in a sample it says whether the gyro
    /// fields are valid (see [`SensorSample::gyro`]), in a heartbeat it is reserved (0).
    /// Reserved bits 4–6 are kept as received so that a newer device's bits survive a
    /// relay.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub struct Status: u8 {
        /// The amplifier is enabled and applies the commanded voltages.
        const MOTORS_ENABLED = 1 << 0;
        /// No valid command for longer than the watchdog period: outputs are at 0 V
        /// until a command with `enable` set arrives.
        const WATCHDOG_TRIPPED = 1 << 1;
        /// A fault is latched (see [`Fault`]); outputs are at 0 V.
        const FAULT = 1 << 2;
        /// The pitch axis is at (or within a few counts of) one of its mechanical stops.
        const PITCH_STOP = 1 << 3;
        // Reserved bits 4–6: known to the type, so operations keep them.
        const _ = 0x70;
    }
}

impl Status {
    /// The bits a status can hold; bit 7 belongs to the sample's gyro flag.
    pub const MASK: u8 = 0x7f;

    /// From a status byte; bit 7 is dropped, reserved bits kept.
    pub const fn from_byte(bits: u8) -> Self {
        Status::from_bits_retain(bits & Self::MASK)
    }

    /// `self` with the bits of `other` set or cleared.
    #[must_use]
    pub const fn with(self, other: Status, on: bool) -> Self {
        if on {
            self.union(other)
        } else {
            self.difference(other)
        }
    }
}

/// Host → device: opens (or re-opens) a session; the device answers with [`DeviceInfo`]
/// and starts streaming samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Hello {
    /// The protocol version the host speaks.
    pub version: u8,
}

impl Hello {
    /// Body bytes: `version` u8.
    pub const BODY_LEN: usize = 1;
}

impl Default for Hello {
    fn default() -> Self {
        Hello {
            version: PROTOCOL_VERSION,
        }
    }
}

/// Device → host, the answer to [`Hello`]: what the host needs to turn counts into radians
/// and to know the sample period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DeviceInfo {
    /// The protocol version the device speaks.
    pub version: u8,
    /// Pitch encoder counts per revolution (quadrature counts; AERO 2: 2880). Never 0.
    pub pitch_counts_per_rev: u32,
    /// Yaw encoder counts per revolution (AERO 2: 4096). Never 0.
    pub yaw_counts_per_rev: u32,
    /// Nominal rate at which the device sends samples, Hz. Never 0.
    pub sample_rate_hz: u16,
    /// A number that identifies this device (serial number or firmware-chosen).
    pub device_id: u32,
    /// Whether samples carry gyro readings.
    pub has_gyro: bool,
}

impl DeviceInfo {
    /// Body bytes: version u8, flags u8, rate u16, device id u32, pitch cpr u32, yaw cpr u32.
    pub const BODY_LEN: usize = 16;
    const FLAG_HAS_GYRO: u8 = 1 << 0;

    /// Pitch encoder counts → radians.
    pub fn pitch_rad(&self, counts: i32) -> f64 {
        counts_to_rad(counts, self.pitch_counts_per_rev)
    }

    /// Yaw encoder counts → radians.
    pub fn yaw_rad(&self, counts: i32) -> f64 {
        counts_to_rad(counts, self.yaw_counts_per_rev)
    }

    /// The nominal sample period, seconds.
    pub fn sample_period_s(&self) -> f64 {
        1.0 / f64::from(self.sample_rate_hz.max(1))
    }
}

fn counts_to_rad(counts: i32, per_rev: u32) -> f64 {
    f64::from(counts) * core::f64::consts::TAU / f64::from(per_rev.max(1))
}

impl Default for DeviceInfo {
    /// A Quanser AERO 2 at 500 Hz with a gyro.
    fn default() -> Self {
        DeviceInfo {
            version: PROTOCOL_VERSION,
            pitch_counts_per_rev: 2880,
            yaw_counts_per_rev: 4096,
            sample_rate_hz: 500,
            device_id: 0,
            has_gyro: true,
        }
    }
}

/// Body angular rate, one [`GYRO_RAD_PER_S_PER_LSB`] (1 mrad/s) per unit.
///
/// Axes of the beam-fixed frame: with the beam level, `y` reads θ̇ (same sign as the pitch
/// encoder) and `z` reads ψ̇ (same sign as the yaw encoder); `x = y × z`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Gyro {
    /// Rate about the beam's x axis, mrad/s.
    pub x: i16,
    /// Rate about the pitch axis, mrad/s.
    pub y: i16,
    /// Rate about the beam's z axis (the yaw axis when level), mrad/s.
    pub z: i16,
}

impl Gyro {
    /// The rates in rad/s, `[x, y, z]`.
    pub fn rad_per_s(&self) -> [f64; 3] {
        [self.x, self.y, self.z].map(|v| f64::from(v) * GYRO_RAD_PER_S_PER_LSB)
    }

    /// From rad/s, rounded to the nearest LSB and saturated at ±32.767 rad/s (NaN → 0).
    pub fn from_rad_per_s(rates: [f64; 3]) -> Self {
        let [x, y, z] = rates.map(|r| round_to_i16(r / GYRO_RAD_PER_S_PER_LSB));
        Gyro { x, y, z }
    }
}

/// Device → host, once per sample period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SensorSample {
    /// Increments by one per sample, wrapping; starts at 0 when the device boots.
    pub seq: u32,
    /// Device clock when the encoders were latched, µs, wrapping (every ~71.6 min).
    pub timestamp_us: u32,
    /// Pitch encoder count; 0 at the position where the device was powered or zeroed.
    pub pitch_counts: i32,
    /// Yaw encoder count, multi-turn.
    pub yaw_counts: i32,
    /// The gyro reading, if the device has one and it was valid for this sample.
    pub gyro: Option<Gyro>,
    /// Device status at the time of the sample.
    pub status: Status,
}

impl SensorSample {
    /// Body bytes: seq u32, timestamp u32, pitch i32, yaw i32, status u8, gyro 3 × i16.
    pub const BODY_LEN: usize = 23;
    pub(crate) const GYRO_VALID: u8 = 1 << 7;
}

/// Host → device, answering one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct VoltageCommand {
    /// Increments by one per command, wrapping.
    pub seq: u32,
    /// The `seq` of the [`SensorSample`] this command was computed from.
    pub answers: u32,
    /// Pitch motor voltage, mV, within ±[`MAX_MILLIVOLTS`].
    pub pitch_mv: i16,
    /// Yaw motor voltage, mV, within ±[`MAX_MILLIVOLTS`].
    pub yaw_mv: i16,
    /// Whether the motors may be driven; `false` holds 0 V whatever the voltages say.
    pub enable: bool,
}

impl VoltageCommand {
    /// Body bytes: seq u32, answers u32, flags u8, pitch mV i16, yaw mV i16.
    pub const BODY_LEN: usize = 13;
    const FLAG_ENABLE: u8 = 1 << 0;

    /// A command from volts, rounded to the nearest millivolt and clamped to ±24 V
    /// (NaN becomes 0 V: a broken controller must not drive the motors).
    pub fn from_volts(seq: u32, answers: u32, pitch_v: f64, yaw_v: f64, enable: bool) -> Self {
        let to_mv = |v: f64| round_to_i16(v * 1000.0).clamp(-MAX_MILLIVOLTS, MAX_MILLIVOLTS);
        VoltageCommand {
            seq,
            answers,
            pitch_mv: to_mv(pitch_v),
            yaw_mv: to_mv(yaw_v),
            enable,
        }
    }

    /// `(pitch, yaw)` in volts.
    pub fn volts(&self) -> (f64, f64) {
        (
            f64::from(self.pitch_mv) / 1000.0,
            f64::from(self.yaw_mv) / 1000.0,
        )
    }

    fn voltages_in_range(&self) -> Result<(), &'static str> {
        let ok = |mv: i16| (-MAX_MILLIVOLTS..=MAX_MILLIVOLTS).contains(&mv);
        if !ok(self.pitch_mv) {
            Err("pitch_mv")
        } else if !ok(self.yaw_mv) {
            Err("yaw_mv")
        } else {
            Ok(())
        }
    }
}

/// `core` has no `f64::round` without `std`; `as` saturates and maps NaN to 0.
fn round_to_i16(x: f64) -> i16 {
    (if x >= 0.0 { x + 0.5 } else { x - 0.5 }) as i16
}

/// Device → host, at 10 Hz whatever else happens, so the host can tell a silent device
/// from a dead link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Heartbeat {
    /// Milliseconds since the device booted, wrapping.
    pub uptime_ms: u32,
    /// Device status now.
    pub status: Status,
    /// How many times the command watchdog has tripped since boot, wrapping.
    pub watchdog_trips: u8,
    /// Frames the device received and threw away (CRC, framing, malformed), wrapping.
    pub rx_errors: u16,
}

impl Heartbeat {
    /// Body bytes: uptime u32, status u8, watchdog trips u8, rx errors u16.
    pub const BODY_LEN: usize = 8;
}

/// What a [`Fault`] is about. Values of `0x8000` and above are the firmware's own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FaultCode(pub u16);

impl FaultCode {
    /// The command watchdog tripped; `detail` = ms since the last valid command.
    pub const WATCHDOG: FaultCode = FaultCode(0x0001);
    /// The host's `Hello` named another protocol version; `detail` = that version.
    pub const VERSION_MISMATCH: FaultCode = FaultCode(0x0002);
    /// Motor current over the limit; `detail` = current, mA.
    pub const OVERCURRENT: FaultCode = FaultCode(0x0003);
    /// An encoder stopped answering or jumped; `detail` = 0 pitch, 1 yaw.
    pub const ENCODER: FaultCode = FaultCode(0x0004);
    /// Supply voltage out of range; `detail` = supply voltage, mV.
    pub const SUPPLY: FaultCode = FaultCode(0x0005);
    /// A device-internal error; `detail` is firmware-defined.
    pub const INTERNAL: FaultCode = FaultCode(0x0006);
}

/// Device → host, once when a fault is raised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Fault {
    /// What went wrong.
    pub code: FaultCode,
    /// A number whose meaning depends on `code`.
    pub detail: u32,
}

impl Fault {
    /// Body bytes: code u16, detail u32.
    pub const BODY_LEN: usize = 6;
}

/// Every message of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Message {
    /// Host → device handshake request.
    Hello(Hello),
    /// Device → host handshake answer.
    Info(DeviceInfo),
    /// Device → host sensor sample.
    Sample(SensorSample),
    /// Host → device voltage command.
    Command(VoltageCommand),
    /// Device → host periodic status.
    Heartbeat(Heartbeat),
    /// Device → host fault report.
    Fault(Fault),
}

macro_rules! message_from {
    ($($variant:ident($ty:ty)),*) => {$(
        impl From<$ty> for Message {
            fn from(m: $ty) -> Self {
                Message::$variant(m)
            }
        }
    )*};
}
message_from!(
    Hello(Hello),
    Info(DeviceInfo),
    Sample(SensorSample),
    Command(VoltageCommand),
    Heartbeat(Heartbeat),
    Fault(Fault)
);

impl Message {
    /// The message's kind (and type byte).
    pub const fn kind(&self) -> MessageKind {
        match self {
            Message::Hello(_) => MessageKind::Hello,
            Message::Info(_) => MessageKind::Info,
            Message::Sample(_) => MessageKind::Sample,
            Message::Command(_) => MessageKind::Command,
            Message::Heartbeat(_) => MessageKind::Heartbeat,
            Message::Fault(_) => MessageKind::Fault,
        }
    }

    /// Payload length: type byte + body.
    pub const fn payload_len(&self) -> usize {
        1 + self.kind().body_len()
    }

    /// Writes the payload (type byte + body) to the start of `out`; returns its length.
    pub fn encode_payload(&self, out: &mut [u8]) -> Result<usize, EncodeError> {
        let len = self.payload_len();
        let got = out.len();
        let out = out
            .get_mut(..len)
            .ok_or(EncodeError::BufferTooSmall { needed: len, got })?;
        out[0] = self.kind().type_byte();
        self.encode_body(&mut out[1..])?;
        Ok(len)
    }

    /// Writes the body (without the type byte); `body` is exactly `kind().body_len()` long.
    pub(crate) fn encode_body(&self, body: &mut [u8]) -> Result<(), EncodeError> {
        let mut w = Writer(body);
        match self {
            Message::Hello(m) => w.u8(0, m.version),
            Message::Info(m) => {
                w.u8(0, m.version);
                w.u8(
                    1,
                    if m.has_gyro {
                        DeviceInfo::FLAG_HAS_GYRO
                    } else {
                        0
                    },
                );
                w.u16(2, m.sample_rate_hz);
                w.u32(4, m.device_id);
                w.u32(8, m.pitch_counts_per_rev);
                w.u32(12, m.yaw_counts_per_rev);
                if let Err(field) = info_fields_valid(m) {
                    return Err(EncodeError::InvalidField {
                        kind: MessageKind::Info,
                        field,
                    });
                }
            }
            Message::Sample(m) => {
                w.u32(0, m.seq);
                w.u32(4, m.timestamp_us);
                w.u32(8, m.pitch_counts as u32);
                w.u32(12, m.yaw_counts as u32);
                let gyro_flag = if m.gyro.is_some() {
                    SensorSample::GYRO_VALID
                } else {
                    0
                };
                w.u8(16, m.status.bits() | gyro_flag);
                let g = m.gyro.unwrap_or_default();
                w.u16(17, g.x as u16);
                w.u16(19, g.y as u16);
                w.u16(21, g.z as u16);
            }
            Message::Command(m) => {
                if let Err(field) = m.voltages_in_range() {
                    return Err(EncodeError::InvalidField {
                        kind: MessageKind::Command,
                        field,
                    });
                }
                w.u32(0, m.seq);
                w.u32(4, m.answers);
                w.u8(
                    8,
                    if m.enable {
                        VoltageCommand::FLAG_ENABLE
                    } else {
                        0
                    },
                );
                w.u16(9, m.pitch_mv as u16);
                w.u16(11, m.yaw_mv as u16);
            }
            Message::Heartbeat(m) => {
                w.u32(0, m.uptime_ms);
                w.u8(4, m.status.bits());
                w.u8(5, m.watchdog_trips);
                w.u16(6, m.rx_errors);
            }
            Message::Fault(m) => {
                w.u16(0, m.code.0);
                w.u32(2, m.detail);
            }
        }
        Ok(())
    }

    /// Parses a payload (type byte + body).
    pub fn decode_payload(payload: &[u8]) -> Result<Message, DecodeError> {
        let (&type_byte, body) = payload.split_first().ok_or(DecodeError::Empty)?;
        let kind =
            MessageKind::from_type_byte(type_byte).ok_or(DecodeError::UnknownType(type_byte))?;
        Self::decode_body(kind, body)
    }

    /// Parses a body of the given kind.
    pub(crate) fn decode_body(kind: MessageKind, body: &[u8]) -> Result<Message, DecodeError> {
        let expected = kind.body_len();
        let length_ok = if kind.is_extensible() {
            body.len() >= expected
        } else {
            body.len() == expected
        };
        if !length_ok {
            return Err(DecodeError::BadLength {
                kind,
                expected,
                got: body.len(),
            });
        }
        let r = Reader(body);
        let invalid = |field| DecodeError::InvalidField { kind, field };
        Ok(match kind {
            MessageKind::Hello => Message::Hello(Hello { version: r.u8(0) }),
            MessageKind::Info => {
                let info = DeviceInfo {
                    version: r.u8(0),
                    has_gyro: r.u8(1) & DeviceInfo::FLAG_HAS_GYRO != 0,
                    sample_rate_hz: r.u16(2),
                    device_id: r.u32(4),
                    pitch_counts_per_rev: r.u32(8),
                    yaw_counts_per_rev: r.u32(12),
                };
                info_fields_valid(&info).map_err(invalid)?;
                Message::Info(info)
            }
            MessageKind::Sample => {
                let status_byte = r.u8(16);
                let gyro = (status_byte & SensorSample::GYRO_VALID != 0).then(|| Gyro {
                    x: r.u16(17) as i16,
                    y: r.u16(19) as i16,
                    z: r.u16(21) as i16,
                });
                Message::Sample(SensorSample {
                    seq: r.u32(0),
                    timestamp_us: r.u32(4),
                    pitch_counts: r.u32(8) as i32,
                    yaw_counts: r.u32(12) as i32,
                    gyro,
                    status: Status::from_byte(status_byte),
                })
            }
            MessageKind::Command => {
                let cmd = VoltageCommand {
                    seq: r.u32(0),
                    answers: r.u32(4),
                    enable: r.u8(8) & VoltageCommand::FLAG_ENABLE != 0,
                    pitch_mv: r.u16(9) as i16,
                    yaw_mv: r.u16(11) as i16,
                };
                cmd.voltages_in_range().map_err(invalid)?;
                Message::Command(cmd)
            }
            MessageKind::Heartbeat => Message::Heartbeat(Heartbeat {
                uptime_ms: r.u32(0),
                status: Status::from_byte(r.u8(4)),
                watchdog_trips: r.u8(5),
                rx_errors: r.u16(6),
            }),
            MessageKind::Fault => Message::Fault(Fault {
                code: FaultCode(r.u16(0)),
                detail: r.u32(2),
            }),
        })
    }
}

impl DeviceInfo {
    /// The first field the protocol refuses as 0 (counts per revolution, the
    /// sample rate), if any: what decoding checks, for a DeviceInfo read elsewhere
    /// (a record's sidecar).
    pub fn invalid_field(&self) -> Option<&'static str> {
        info_fields_valid(self).err()
    }
}

fn info_fields_valid(info: &DeviceInfo) -> Result<(), &'static str> {
    if info.pitch_counts_per_rev == 0 {
        Err("pitch_counts_per_rev")
    } else if info.yaw_counts_per_rev == 0 {
        Err("yaw_counts_per_rev")
    } else if info.sample_rate_hz == 0 {
        Err("sample_rate_hz")
    } else {
        Ok(())
    }
}

/// Little-endian writes at fixed offsets; callers pass a body of the exact length, so
/// the offsets (constants of the layout) are in bounds.
struct Writer<'a>(&'a mut [u8]);

impl Writer<'_> {
    fn u8(&mut self, at: usize, v: u8) {
        self.0[at] = v;
    }
    fn u16(&mut self, at: usize, v: u16) {
        self.0[at..at + 2].copy_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, at: usize, v: u32) {
        self.0[at..at + 4].copy_from_slice(&v.to_le_bytes());
    }
}

/// Little-endian reads at fixed offsets of a body whose length was checked first.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn u8(&self, at: usize) -> u8 {
        self.0[at]
    }
    fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes([self.0[at], self.0[at + 1]])
    }
    fn u32(&self, at: usize) -> u32 {
        u32::from_le_bytes([self.0[at], self.0[at + 1], self.0[at + 2], self.0[at + 3]])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_volts_rounds_and_clamps() {
        let c = VoltageCommand::from_volts(1, 2, 3.2104, -30.0, true);
        assert_eq!((c.pitch_mv, c.yaw_mv), (3210, -24_000));
        let c = VoltageCommand::from_volts(1, 2, f64::NAN, 24.0004, true);
        assert_eq!((c.pitch_mv, c.yaw_mv), (0, 24_000));
        let c = VoltageCommand::from_volts(1, 2, -0.0015, f64::INFINITY, true);
        assert_eq!((c.pitch_mv, c.yaw_mv), (-2, 24_000));
        assert_eq!(c.volts(), (-0.002, 24.0));
    }

    #[test]
    fn out_of_range_voltage_is_neither_sent_nor_accepted() {
        let cmd = VoltageCommand {
            seq: 0,
            answers: 0,
            pitch_mv: 24_001,
            yaw_mv: 0,
            enable: true,
        };
        let mut buf = [0u8; 32];
        assert_eq!(
            Message::Command(cmd).encode_payload(&mut buf),
            Err(EncodeError::InvalidField {
                kind: MessageKind::Command,
                field: "pitch_mv"
            })
        );
        let ok = VoltageCommand { pitch_mv: 0, ..cmd };
        let n = Message::Command(ok).encode_payload(&mut buf).unwrap();
        // Yaw mV lives at payload bytes 12..14: put -24001 there.
        buf[12..14].copy_from_slice(&(-24_001i16).to_le_bytes());
        assert_eq!(
            Message::decode_payload(&buf[..n]),
            Err(DecodeError::InvalidField {
                kind: MessageKind::Command,
                field: "yaw_mv"
            })
        );
    }

    #[test]
    fn counts_convert_to_radians() {
        let info = DeviceInfo::default();
        assert!((info.pitch_rad(720) - core::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((info.yaw_rad(-4096) + core::f64::consts::TAU).abs() < 1e-12);
        assert!((info.sample_period_s() - 0.002).abs() < 1e-15);
    }

    #[test]
    fn gyro_scale_is_one_milliradian_per_second() {
        let g = Gyro::from_rad_per_s([1.0, -0.0004, 100.0]);
        assert_eq!(
            g,
            Gyro {
                x: 1000,
                y: 0,
                z: i16::MAX
            }
        );
        assert_eq!(
            Gyro {
                x: -1500,
                y: 1,
                z: 0
            }
            .rad_per_s(),
            [-1.5, 0.001, 0.0]
        );
    }

    #[test]
    fn lengths_and_types_are_checked() {
        assert_eq!(Message::decode_payload(&[]), Err(DecodeError::Empty));
        assert_eq!(
            Message::decode_payload(&[0x7e, 1]),
            Err(DecodeError::UnknownType(0x7e))
        );
        assert_eq!(
            Message::decode_payload(&[0x21, 1, 2, 3]),
            Err(DecodeError::BadLength {
                kind: MessageKind::Fault,
                expected: 6,
                got: 3
            })
        );
        // A later version's longer Hello still tells its version.
        assert_eq!(
            Message::decode_payload(&[0x01, 2, 0xaa, 0xbb]),
            Ok(Message::Hello(Hello { version: 2 }))
        );
        let mut buf = [0u8; 4];
        assert_eq!(
            Message::Heartbeat(Heartbeat::default()).encode_payload(&mut buf),
            Err(EncodeError::BufferTooSmall { needed: 9, got: 4 })
        );
    }

    #[test]
    fn zero_counts_per_rev_is_rejected() {
        let mut buf = [0u8; 32];
        let n = Message::Info(DeviceInfo::default())
            .encode_payload(&mut buf)
            .unwrap();
        buf[9..13].fill(0);
        assert_eq!(
            Message::decode_payload(&buf[..n]),
            Err(DecodeError::InvalidField {
                kind: MessageKind::Info,
                field: "pitch_counts_per_rev"
            })
        );
    }

    #[test]
    fn status_bits_keep_out_of_the_gyro_flag() {
        let s = Status::from_byte(0xff);
        assert_eq!(s.bits(), 0x7f);
        assert!(s.contains(Status::FAULT | Status::PITCH_STOP));
        let s = s.with(Status::FAULT, false);
        assert!(!s.contains(Status::FAULT) && s.contains(Status::MOTORS_ENABLED));
    }
}
