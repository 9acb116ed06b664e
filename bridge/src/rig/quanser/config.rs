//! The host's truth about the rig behind the panel: the `[link.quanser]` table. On SPI
//! nothing tells the host the resolution, the IDs or the wiring, so they live here, once.

use core::fmt;

/// A named byte layout of the transaction. An AERO 2 panel that turns out to differ
/// becomes a second layout, not scattered offsets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(
    feature = "std",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "lowercase")
)]
pub enum Layout {
    /// The first-generation Quanser Aero, as in Quanser's published Arduino examples.
    #[default]
    Aero1,
}

/// `[link.quanser]`: the rig facts of a Quanser Aero panel, first-Aero defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "std",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct QuanserConfig {
    /// The transaction's byte layout.
    pub layout: Layout,
    /// The Base Node's module ID.
    pub base_id: u16,
    /// The Core Node's module ID.
    pub core_id: u16,
    /// Pitch encoder counts per revolution (first Aero 2048; AERO 2 manual: 2880).
    pub pitch_cpr: u32,
    /// Yaw encoder counts per revolution.
    pub yaw_cpr: u32,
    /// Volts per count of a motor word's duty (15/625: ±1000 is ±24 V).
    pub volts_per_count: f64,
    /// Which motor (0 or 1) drives pitch (the paper's V_p); the other drives yaw.
    pub pitch_motor: u8,
    /// +1 or −1: flips the pitch encoder and the pitch motor together.
    pub pitch_sign: i8,
    /// +1 or −1: flips the yaw encoder and the yaw motor together.
    pub yaw_sign: i8,
    /// SPI clock (Hz), unless the `spi:` URI gives `?hz=`.
    pub spi_hz: u32,
    /// A pause after each byte of a transaction but the last (µs), chip select held
    /// low throughout: Quanser's examples clock byte by byte with gaps. 0 clocks the
    /// 51 bytes back to back.
    pub byte_gap_us: u16,
    /// How the motor current sense encodes amperes (offset binary, Quanser's formula).
    pub current_encoding: super::CurrentEncoding,
}

impl Default for QuanserConfig {
    fn default() -> Self {
        QuanserConfig {
            layout: Layout::Aero1,
            base_id: 772,
            core_id: 775,
            pitch_cpr: 2048,
            yaw_cpr: 4096,
            volts_per_count: 15.0 / 625.0,
            pitch_motor: 0,
            pitch_sign: 1,
            yaw_sign: 1,
            spi_hz: 1_000_000,
            byte_gap_us: 0,
            current_encoding: super::CurrentEncoding::Offset,
        }
    }
}

/// The fastest an axis of any Aero could turn (rad/s, ~8 rev/s): an encoder step larger
/// than this allows in one period is a fault, not motion.
pub const MAX_AXIS_SPEED_RAD_S: f64 = 50.0;

/// The SPI clock range accepted (Hz).
pub const SPI_HZ_RANGE: (u32, u32) = (10_000, 10_000_000);

/// The longest `byte_gap_us` accepted (µs): 50 gaps of it still fit a 100 Hz period.
pub const MAX_BYTE_GAP_US: u16 = 100;

/// A `[link.quanser]` value that cannot be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuanserConfigError {
    /// The key in `[link.quanser]`.
    pub key: &'static str,
    /// The value given.
    pub value: f64,
    /// What it must be.
    pub reason: &'static str,
}

impl fmt::Display for QuanserConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "link.quanser.{} = {} {}",
            self.key, self.value, self.reason
        )
    }
}

impl core::error::Error for QuanserConfigError {}

impl QuanserConfig {
    /// Checks every key; the error names the first bad one.
    pub fn validate(&self) -> Result<(), QuanserConfigError> {
        let bad = |key, value: f64, reason| Err(QuanserConfigError { key, value, reason });
        for (key, id) in [("base_id", self.base_id), ("core_id", self.core_id)] {
            if id == 0 || id == 0xFFFF {
                return bad(
                    key,
                    f64::from(id),
                    "is what a floating MISO line reads; use the panel's ID",
                );
            }
        }
        if self.base_id == self.core_id {
            return bad(
                "core_id",
                f64::from(self.core_id),
                "must differ from base_id",
            );
        }
        if let Err(e) = self.axes().validate() {
            return bad(e.key, e.value, e.reason);
        }
        if !(self.volts_per_count.is_finite()
            && self.volts_per_count > 0.0
            && self.volts_per_count <= 1.0)
        {
            return bad(
                "volts_per_count",
                self.volts_per_count,
                "must be in (0, 1] V",
            );
        }
        let (lo, hi) = SPI_HZ_RANGE;
        if !(lo..=hi).contains(&self.spi_hz) {
            return bad(
                "spi_hz",
                f64::from(self.spi_hz),
                "must be in [10000, 10000000] Hz",
            );
        }
        if self.byte_gap_us > MAX_BYTE_GAP_US {
            return bad(
                "byte_gap_us",
                f64::from(self.byte_gap_us),
                "must be in [0, 100] µs",
            );
        }
        Ok(())
    }

    /// How long one transaction takes on the bus at `spi_hz` (s): 8 clocks a byte and
    /// the gaps between bytes.
    pub fn transaction_s(&self, spi_hz: u32) -> f64 {
        let bytes = super::TRANSACTION_LEN as f64;
        bytes * 8.0 / f64::from(spi_hz) + (bytes - 1.0) * f64::from(self.byte_gap_us) * 1e-6
    }

    /// The axis settings, as `[link.hil]` shares them.
    pub fn axes(&self) -> super::Axes {
        super::Axes {
            pitch_cpr: self.pitch_cpr,
            yaw_cpr: self.yaw_cpr,
            pitch_motor: self.pitch_motor,
            pitch_sign: self.pitch_sign,
            yaw_sign: self.yaw_sign,
        }
    }

    /// The motor index of `[pitch, yaw]`.
    pub fn motor_of_axis(&self) -> [usize; 2] {
        self.axes().motor_of_axis()
    }

    /// The motor words `[motor 0, motor 1]` for axis voltages `[pitch, yaw]`: each on
    /// its motor (`pitch_motor`), with its sign, rounded to the nearest count.
    pub fn motor_words(&self, volts: [f64; 2]) -> [u16; 2] {
        self.axes()
            .motor_volts(volts)
            .map(|v| super::motor_word(v, self.volts_per_count))
    }

    /// The largest encoder step `[pitch, yaw]` the rig can make in `period_s`, counts.
    pub fn max_step_counts(&self, period_s: f64) -> [i32; 2] {
        self.axes().max_step_counts(period_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_first_aero_and_valid() {
        let c = QuanserConfig::default();
        assert_eq!(c.validate(), Ok(()));
        assert_eq!(
            (c.base_id, c.core_id, c.pitch_cpr, c.yaw_cpr),
            (772, 775, 2048, 4096)
        );
        assert_eq!(c.motor_of_axis(), [0, 1]);
        assert_eq!(
            QuanserConfig {
                pitch_motor: 1,
                ..c
            }
            .motor_of_axis(),
            [1, 0]
        );
        // 50 rad/s at 1 kHz: 16.3 pitch counts and 32.6 yaw counts per period.
        assert_eq!(c.max_step_counts(1e-3), [18, 34]);
        // 408 clocks at 1 MHz; 50 gaps of 10 µs more.
        assert!((c.transaction_s(1_000_000) - 408e-6).abs() < 1e-12);
        let gaps = QuanserConfig {
            byte_gap_us: 10,
            ..c
        };
        assert!((gaps.transaction_s(1_000_000) - 908e-6).abs() < 1e-12);
    }

    #[test]
    fn errors_name_the_key() {
        let c = QuanserConfig::default();
        let cases: [(QuanserConfig, &str); 8] = [
            (
                QuanserConfig {
                    base_id: 0xFFFF,
                    ..c
                },
                "link.quanser.base_id = 65535",
            ),
            (
                QuanserConfig { core_id: 772, ..c },
                "link.quanser.core_id = 772 must differ",
            ),
            (
                QuanserConfig { pitch_cpr: 0, ..c },
                "link.quanser.pitch_cpr = 0",
            ),
            (
                QuanserConfig {
                    volts_per_count: f64::NAN,
                    ..c
                },
                "link.quanser.volts_per_count",
            ),
            (
                QuanserConfig {
                    pitch_motor: 2,
                    ..c
                },
                "link.quanser.pitch_motor = 2 must be 0 or 1",
            ),
            (
                QuanserConfig { yaw_sign: 0, ..c },
                "link.quanser.yaw_sign = 0 must be 1 or -1",
            ),
            (QuanserConfig { spi_hz: 1, ..c }, "link.quanser.spi_hz = 1"),
            (
                QuanserConfig {
                    byte_gap_us: 101,
                    ..c
                },
                "link.quanser.byte_gap_us = 101 must be in [0, 100] µs",
            ),
        ];
        for (cfg, start) in cases {
            let msg = cfg.validate().unwrap_err().to_string();
            assert!(msg.starts_with(start), "{msg}");
        }
    }
}
