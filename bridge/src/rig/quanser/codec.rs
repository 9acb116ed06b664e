//! The 51-byte transaction, both directions, every field (see `docs/quanser.md`).
//!
//! [`Mosi`] and [`Miso`] hold the raw values; encoding and decoding are exact inverses
//! (apart from the always-zero padding, and counts wrapping to 24 bits). What the
//! values mean for the rig (signs, resolutions, which motor is which) is
//! [`QuanserConfig`](super::QuanserConfig)'s, applied by the host's port.

use core::fmt;

use super::i24;
use crate::rig::proto::messages::MAX_MILLIVOLTS;

/// Bytes of the Base Node segment.
pub const BASE_LEN: usize = 15;
/// Bytes of the Core Node segment.
pub const CORE_LEN: usize = 36;
/// Bytes of one transaction (chip select held low throughout).
pub const TRANSACTION_LEN: usize = BASE_LEN + CORE_LEN;

/// The mode byte of a normal transaction.
pub const MODE_NORMAL: u8 = 1;
/// Base write mask: apply the three LED values.
pub const BASE_WRITE_LEDS: u8 = 0b0000_0111;
/// Base write mask: write the presets of encoder 2 (pitch) and encoder 3 (yaw).
pub const BASE_WRITE_PRESETS: u8 = 0b0001_1000;
/// Core write mask: apply the motor commands.
pub const CORE_WRITE_MOTORS: u8 = 0b0000_1111;
/// Core write mask: write the presets of encoders 0 and 1 (the motor shafts).
pub const CORE_WRITE_PRESETS: u8 = 0b0011_0000;

/// Bit 15 of a motor word: that motor's amplifier is enabled.
pub const MOTOR_ENABLE: u16 = 0x8000;
/// A motor word that switches the amplifier off (and clears a stall).
pub const MOTOR_OFF: u16 = 0x0000;
/// The largest duty a motor word's 15 bits hold, either sign.
const MAX_DUTY: i32 = (1 << 14) - 1;
/// Highest value of one LED.
pub const LED_MAX: u16 = 999;

// Absolute offsets in the transaction (Core Node offsets + BASE_LEN).
mod at {
    pub const BASE_MODE: usize = 0;
    pub const BASE_MASK: usize = 2;
    pub const LED_RED: usize = 3;
    pub const LED_GREEN: usize = 5;
    pub const LED_BLUE: usize = 7;
    pub const PRESET_2: usize = 9;
    pub const PRESET_3: usize = 12;
    pub const CORE_MODE: usize = 15;
    pub const CORE_MASK: usize = 17;
    pub const MOTOR_0: usize = 18;
    pub const MOTOR_1: usize = 20;
    pub const PRESET_0: usize = 22;
    pub const PRESET_1: usize = 25;

    pub const BASE_ID: usize = 0;
    pub const ENC_2: usize = 2;
    pub const ENC_3: usize = 5;
    pub const TACH_2: usize = 8;
    pub const TACH_3: usize = 11;
    pub const BASE_UNUSED: usize = 14;
    pub const CORE_ID: usize = 15;
    pub const CURRENT_0: usize = 17;
    pub const CURRENT_1: usize = 19;
    pub const TACH_0: usize = 21;
    pub const TACH_1: usize = 24;
    pub const STATUS: usize = 27;
    pub const ENC_0: usize = 28;
    pub const ENC_1: usize = 31;
    pub const ACCEL: usize = 34;
    pub const GYRO: usize = 40;
    pub const RESERVED: usize = 46;
}

/// The panel's RGB LED, each 0–[`LED_MAX`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Leds {
    /// Red, 0–999.
    pub red: u16,
    /// Green, 0–999.
    pub green: u16,
    /// Blue, 0–999.
    pub blue: u16,
}

impl Leds {
    /// All off.
    pub const OFF: Leds = Leds::rgb(0, 0, 0);
    /// Disarmed.
    pub const BLUE: Leds = Leds::rgb(0, 0, LED_MAX);
    /// Armed, amplifiers enabled.
    pub const GREEN: Leds = Leds::rgb(0, LED_MAX, 0);
    /// A fault: failsafe or a link fault.
    pub const RED: Leds = Leds::rgb(LED_MAX, 0, 0);

    /// From components, each clamped to [`LED_MAX`].
    pub const fn rgb(red: u16, green: u16, blue: u16) -> Leds {
        const fn clamp(v: u16) -> u16 {
            if v > LED_MAX { LED_MAX } else { v }
        }
        Leds {
            red: clamp(red),
            green: clamp(green),
            blue: clamp(blue),
        }
    }
}

/// Host → panel: one transaction's MOSI bytes, raw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Mosi {
    /// Base Node mode byte ([`MODE_NORMAL`]).
    pub base_mode: u8,
    /// Base Node write mask ([`BASE_WRITE_LEDS`], [`BASE_WRITE_PRESETS`]).
    pub base_mask: u8,
    /// LED values.
    pub leds: Leds,
    /// Encoder presets, by encoder number: 0 and 1 the motor shafts, 2 pitch, 3 yaw.
    /// Applied only where the write mask says so.
    pub presets: [i32; 4],
    /// Core Node mode byte.
    pub core_mode: u8,
    /// Core Node write mask ([`CORE_WRITE_MOTORS`], [`CORE_WRITE_PRESETS`]).
    pub core_mask: u8,
    /// Motor words, motor 0 and motor 1 (see [`motor_word`]).
    pub motors: [u16; 2],
}

impl Mosi {
    /// A normal transaction: LEDs and motor words applied, no preset written.
    pub const fn normal(leds: Leds, motors: [u16; 2]) -> Mosi {
        Mosi {
            base_mode: MODE_NORMAL,
            base_mask: BASE_WRITE_LEDS,
            leds,
            presets: [0; 4],
            core_mode: MODE_NORMAL,
            core_mask: CORE_WRITE_MOTORS,
            motors,
        }
    }

    /// The reset transaction of Quanser's examples: every encoder preset to 0 (the
    /// encoders read 0 where the rig rests now), LEDs off, both amplifiers off (which
    /// also clears a stall).
    pub const fn reset() -> Mosi {
        Mosi {
            base_mask: BASE_WRITE_LEDS | BASE_WRITE_PRESETS,
            core_mask: CORE_WRITE_MOTORS | CORE_WRITE_PRESETS,
            ..Mosi::normal(Leds::OFF, [MOTOR_OFF; 2])
        }
    }

    /// Both amplifiers off, LEDs as given.
    pub const fn off(leds: Leds) -> Mosi {
        Mosi::normal(leds, [MOTOR_OFF; 2])
    }

    /// Whether this transaction switches both amplifiers off.
    pub const fn amplifiers_off(&self) -> bool {
        self.core_mask & CORE_WRITE_MOTORS == CORE_WRITE_MOTORS
            && self.motors[0] & MOTOR_ENABLE == 0
            && self.motors[1] & MOTOR_ENABLE == 0
    }

    /// The 51 MOSI bytes. Presets are written as their low 24 bits.
    pub fn encode(&self) -> [u8; TRANSACTION_LEN] {
        let mut b = [0u8; TRANSACTION_LEN];
        b[at::BASE_MODE] = self.base_mode;
        b[at::BASE_MASK] = self.base_mask;
        put(&mut b, at::LED_RED, &self.leds.red.to_be_bytes());
        put(&mut b, at::LED_GREEN, &self.leds.green.to_be_bytes());
        put(&mut b, at::LED_BLUE, &self.leds.blue.to_be_bytes());
        put(&mut b, at::PRESET_2, &i24::write(self.presets[2]));
        put(&mut b, at::PRESET_3, &i24::write(self.presets[3]));
        b[at::CORE_MODE] = self.core_mode;
        b[at::CORE_MASK] = self.core_mask;
        put(&mut b, at::MOTOR_0, &self.motors[0].to_be_bytes());
        put(&mut b, at::MOTOR_1, &self.motors[1].to_be_bytes());
        put(&mut b, at::PRESET_0, &i24::write(self.presets[0]));
        put(&mut b, at::PRESET_1, &i24::write(self.presets[1]));
        b
    }

    /// The fields of 51 MOSI bytes (what a panel reads). The padding bytes are ignored,
    /// LED values are taken as sent (a panel would clamp them).
    pub fn decode(b: &[u8; TRANSACTION_LEN]) -> Mosi {
        Mosi {
            base_mode: b[at::BASE_MODE],
            base_mask: b[at::BASE_MASK],
            leds: Leds {
                red: be16(b, at::LED_RED),
                green: be16(b, at::LED_GREEN),
                blue: be16(b, at::LED_BLUE),
            },
            presets: [
                i24_at(b, at::PRESET_0),
                i24_at(b, at::PRESET_1),
                i24_at(b, at::PRESET_2),
                i24_at(b, at::PRESET_3),
            ],
            core_mode: b[at::CORE_MODE],
            core_mask: b[at::CORE_MASK],
            motors: [be16(b, at::MOTOR_0), be16(b, at::MOTOR_1)],
        }
    }
}

/// Panel → host: one transaction's MISO bytes, raw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Miso {
    /// Base Node module ID (772 on the first Aero).
    pub base_id: u16,
    /// Encoder 2, the pitch axis, counts (24-bit, sign-extended).
    pub pitch: i32,
    /// Encoder 3, the yaw axis, counts.
    pub yaw: i32,
    /// Tachometer 2 (pitch), raw, 24-bit sign-extended.
    pub tach_pitch: i32,
    /// Tachometer 3 (yaw), raw.
    pub tach_yaw: i32,
    /// Base Node byte 14, unused.
    pub base_unused: u8,
    /// Core Node module ID (775 on the first Aero).
    pub core_id: u16,
    /// Motor 0 and motor 1 current sense, raw.
    pub currents: [u16; 2],
    /// Tachometers 0 and 1 (the motor shafts), raw.
    pub tach_motors: [i32; 2],
    /// Core Node module status: 0 = no error.
    pub status: u8,
    /// Encoders 0 and 1 (the motor shafts), counts.
    pub motor_encoders: [i32; 2],
    /// Accelerometer x, y, z, raw (sent LSB first).
    pub accel: [i16; 3],
    /// Gyroscope x, y, z, raw (sent LSB first).
    pub gyro: [i16; 3],
    /// Core Node bytes 31–35, reserved.
    pub reserved: [u8; 5],
}

/// The Core Node's module status bits, as Quanser's Aero Core Library names them (0 is
/// good).
pub const STATUS_BITS: [(u8, &str); 6] = [
    (0x01, "amplifier fault, motor 0"),
    (0x02, "amplifier fault, motor 1"),
    (0x04, "stall detected, motor 0"),
    (0x08, "stall error, motor 0"),
    (0x10, "stall detected, motor 1"),
    (0x20, "stall error, motor 1"),
];

/// A Core Node module status byte, shown with the names of its bits:
/// `0x05 (amplifier fault, motor 0; stall detected, motor 0)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModuleStatus(pub u8);

impl fmt::Display for ModuleStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:02x}", self.0)?;
        if self.0 == 0 {
            return Ok(());
        }
        let mut sep = " (";
        for bit in 0..8u8 {
            let mask = 1u8 << bit;
            if self.0 & mask == 0 {
                continue;
            }
            f.write_str(sep)?;
            sep = "; ";
            match STATUS_BITS.iter().find(|(m, _)| *m == mask) {
                Some((_, name)) => f.write_str(name)?,
                None => write!(f, "bit {bit}, not in Quanser's library")?,
            }
        }
        f.write_str(")")
    }
}

/// Which segment of the transaction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Node {
    /// The Base Node (bytes 0–14): pitch and yaw encoders, LEDs.
    Base,
    /// The Core Node (bytes 15–50): motors, currents, IMU.
    Core,
}

impl fmt::Display for Node {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Node::Base => "Base Node",
            Node::Core => "Core Node",
        })
    }
}

/// Why a MISO transaction cannot be used as a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MisoError {
    /// Not a whole transaction.
    #[error("SPI transaction is {got} bytes, expected {TRANSACTION_LEN}")]
    Length {
        /// Bytes received.
        got: usize,
    },
    /// The module ID reads all zeros or all ones: nothing drives MISO.
    #[error(
        "{node} module ID reads 0x{read:04x}, expected {expected}: nothing drives MISO \
         (panel unpowered, not wired, or wrong chip select)"
    )]
    Floating {
        /// The segment.
        node: Node,
        /// What was expected (from `[link.quanser]`).
        expected: u16,
        /// What was read (0x0000 or 0xFFFF).
        read: u16,
    },
    /// Some other module ID: another device or an unsupported panel.
    #[error(
        "{node} module ID is {read}, expected {expected}: not the panel `[link.quanser]` \
         describes (another device, a wiring fault or an unsupported panel)"
    )]
    WrongId {
        /// The segment.
        node: Node,
        /// What was expected (from `[link.quanser]`).
        expected: u16,
        /// What was read.
        read: u16,
    },
}

impl Miso {
    /// The fields of 51 MISO bytes, unchecked (see [`Miso::check_ids`]).
    pub fn decode(b: &[u8; TRANSACTION_LEN]) -> Miso {
        let le16 = |i: usize| i16::from_le_bytes([b[i], b[i + 1]]);
        let mut reserved = [0u8; 5];
        reserved.copy_from_slice(&b[at::RESERVED..at::RESERVED + 5]);
        Miso {
            base_id: be16(b, at::BASE_ID),
            pitch: i24_at(b, at::ENC_2),
            yaw: i24_at(b, at::ENC_3),
            tach_pitch: i24_at(b, at::TACH_2),
            tach_yaw: i24_at(b, at::TACH_3),
            base_unused: b[at::BASE_UNUSED],
            core_id: be16(b, at::CORE_ID),
            currents: [be16(b, at::CURRENT_0), be16(b, at::CURRENT_1)],
            tach_motors: [i24_at(b, at::TACH_0), i24_at(b, at::TACH_1)],
            status: b[at::STATUS],
            motor_encoders: [i24_at(b, at::ENC_0), i24_at(b, at::ENC_1)],
            accel: [le16(at::ACCEL), le16(at::ACCEL + 2), le16(at::ACCEL + 4)],
            gyro: [le16(at::GYRO), le16(at::GYRO + 2), le16(at::GYRO + 4)],
            reserved,
        }
    }

    /// A transaction from a slice, with both module IDs checked.
    pub fn parse(bytes: &[u8], base_id: u16, core_id: u16) -> Result<Miso, MisoError> {
        let b: &[u8; TRANSACTION_LEN] = bytes
            .try_into()
            .map_err(|_| MisoError::Length { got: bytes.len() })?;
        let miso = Miso::decode(b);
        miso.check_ids(base_id, core_id)?;
        Ok(miso)
    }

    /// Both module IDs are the expected ones (Base Node first).
    pub fn check_ids(&self, base_id: u16, core_id: u16) -> Result<(), MisoError> {
        check_id(Node::Base, base_id, self.base_id)?;
        check_id(Node::Core, core_id, self.core_id)
    }

    /// The 51 MISO bytes (what a panel sends). Counts are written as their low 24 bits.
    pub fn encode(&self) -> [u8; TRANSACTION_LEN] {
        let mut b = [0u8; TRANSACTION_LEN];
        put(&mut b, at::BASE_ID, &self.base_id.to_be_bytes());
        put(&mut b, at::ENC_2, &i24::write(self.pitch));
        put(&mut b, at::ENC_3, &i24::write(self.yaw));
        put(&mut b, at::TACH_2, &i24::write(self.tach_pitch));
        put(&mut b, at::TACH_3, &i24::write(self.tach_yaw));
        b[at::BASE_UNUSED] = self.base_unused;
        put(&mut b, at::CORE_ID, &self.core_id.to_be_bytes());
        put(&mut b, at::CURRENT_0, &self.currents[0].to_be_bytes());
        put(&mut b, at::CURRENT_1, &self.currents[1].to_be_bytes());
        put(&mut b, at::TACH_0, &i24::write(self.tach_motors[0]));
        put(&mut b, at::TACH_1, &i24::write(self.tach_motors[1]));
        b[at::STATUS] = self.status;
        put(&mut b, at::ENC_0, &i24::write(self.motor_encoders[0]));
        put(&mut b, at::ENC_1, &i24::write(self.motor_encoders[1]));
        for i in 0..3 {
            put(&mut b, at::ACCEL + 2 * i, &self.accel[i].to_le_bytes());
            put(&mut b, at::GYRO + 2 * i, &self.gyro[i].to_le_bytes());
        }
        put(&mut b, at::RESERVED, &self.reserved);
        b
    }
}

fn check_id(node: Node, expected: u16, read: u16) -> Result<(), MisoError> {
    match read {
        r if r == expected => Ok(()),
        0x0000 | 0xFFFF => Err(MisoError::Floating {
            node,
            expected,
            read,
        }),
        _ => Err(MisoError::WrongId {
            node,
            expected,
            read,
        }),
    }
}

/// The motor word for `volts`: clamped to ±24 V, rounded to the nearest count of
/// `volts_per_count`, enable bit set. NaN (a broken controller) gives [`MOTOR_OFF`].
///
/// Quanser's examples truncate; rounding halves the worst error and removes the bias
/// towards 0 V that truncation would put into the gain estimates.
pub fn motor_word(volts: f64, volts_per_count: f64) -> u16 {
    if volts.is_nan() || volts_per_count.is_nan() || volts_per_count <= 0.0 {
        return MOTOR_OFF;
    }
    let max = f64::from(MAX_MILLIVOLTS) / 1000.0;
    let counts = volts.clamp(-max, max) / volts_per_count;
    // `core` has no `f64::round`; `as` saturates.
    let rounded = if counts >= 0.0 {
        counts + 0.5
    } else {
        counts - 0.5
    } as i32;
    let duty = rounded.clamp(-MAX_DUTY, MAX_DUTY);
    (duty as u16 & 0x7FFF) | MOTOR_ENABLE
}

/// The voltage a motor word applies, or `None` when its amplifier is off.
pub fn motor_volts(word: u16, volts_per_count: f64) -> Option<f64> {
    if word & MOTOR_ENABLE == 0 {
        return None;
    }
    // Sign-extend the 15-bit duty.
    let duty = ((word << 1) as i16) >> 1;
    Some(f64::from(duty) * volts_per_count)
}

fn put(b: &mut [u8; TRANSACTION_LEN], at: usize, bytes: &[u8]) {
    b[at..at + bytes.len()].copy_from_slice(bytes);
}

fn be16(b: &[u8; TRANSACTION_LEN], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}

fn i24_at(b: &[u8; TRANSACTION_LEN], at: usize) -> i32 {
    i24::read([b[at], b[at + 1], b[at + 2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    const VPC: f64 = 15.0 / 625.0;

    #[test]
    fn motor_words() {
        assert_eq!(motor_word(0.0, VPC), 0x8000);
        assert_eq!(motor_word(24.0, VPC), 0x8000 | 1000);
        assert_eq!(motor_word(99.0, VPC), 0x8000 | 1000);
        assert_eq!(motor_word(-24.0, VPC), 0x8000 | (0x8000 - 1000));
        assert_eq!(motor_word(-24.0, VPC), 0xFC18);
        assert_eq!(motor_word(12.0, VPC), 0x81F4);
        assert_eq!(motor_word(0.013, VPC), 0x8001);
        assert_eq!(motor_word(0.011, VPC), 0x8000);
        assert_eq!(motor_word(f64::NAN, VPC), MOTOR_OFF);
        assert_eq!(motor_volts(0xFC18, VPC), Some(-24.0));
        assert_eq!(motor_volts(0x81F4, VPC), Some(12.0));
        assert_eq!(motor_volts(0x7FFF, VPC), None);
        assert_eq!(motor_volts(MOTOR_OFF, VPC), None);
    }

    #[test]
    fn reset_and_off() {
        let b = Mosi::reset().encode();
        assert_eq!(&b[..3], &[1, 0, 0x1F]);
        assert_eq!(&b[15..18], &[1, 0, 0x3F]);
        assert!(b[3..15].iter().chain(&b[18..]).all(|&x| x == 0));
        assert!(Mosi::reset().amplifiers_off());
        assert!(Mosi::off(Leds::RED).amplifiers_off());
        assert!(!Mosi::normal(Leds::GREEN, [0x8000, 0]).amplifiers_off());
    }

    #[test]
    fn status_bits_are_named() {
        assert_eq!(ModuleStatus(0).to_string(), "0x00");
        assert_eq!(
            ModuleStatus(0x05).to_string(),
            "0x05 (amplifier fault, motor 0; stall detected, motor 0)"
        );
        assert_eq!(
            ModuleStatus(0x2A).to_string(),
            "0x2a (amplifier fault, motor 1; stall error, motor 0; stall error, motor 1)"
        );
        assert_eq!(
            ModuleStatus(0x90).to_string(),
            "0x90 (stall detected, motor 1; bit 7, not in Quanser's library)"
        );
    }

    #[test]
    fn ids_are_checked() {
        let ok = Miso {
            base_id: 772,
            core_id: 775,
            ..Miso::default()
        };
        assert_eq!(ok.check_ids(772, 775), Ok(()));
        let b = ok.encode();
        assert_eq!(
            Miso::parse(&b[..50], 772, 775),
            Err(MisoError::Length { got: 50 })
        );
        assert!(matches!(
            Miso::parse(&[0xFF; 51], 772, 775),
            Err(MisoError::Floating {
                node: Node::Base,
                read: 0xFFFF,
                ..
            })
        ));
        let e = Miso::parse(&[0; 51], 772, 775).unwrap_err();
        assert!(matches!(e, MisoError::Floating { read: 0, .. }));
        let wrong_core = Miso { core_id: 9, ..ok };
        let e = wrong_core.check_ids(772, 775).unwrap_err();
        assert_eq!(
            e,
            MisoError::WrongId {
                node: Node::Core,
                expected: 775,
                read: 9
            }
        );
    }
}
