//! `[link.hil]`: how a board driven through Quanser's HIL library is wired and clocked,
//! with defaults that depend on the card type and the identifier.
//!
//! The channel map's defaults are the vendor's Aero 2 map (Quanser's `aero2.py`); the
//! first Aero over USB uses the same channel numbers. Nothing here has been checked on
//! a real board (docs/quanser.md).

use serde::{Deserialize, Serialize};

use crate::rig::quanser::Axes;

/// The Aero 2's card type.
pub const AERO2_CARD: &str = "quanser_aero2_usb";
/// The first Aero's card type over USB.
pub const AERO1_CARD: &str = "quanser_aero_usb";
/// Default of `link.rate_hz` on `hil:` links: the vendor's example rate.
pub const DEFAULT_RATE_HZ: f64 = 500.0;
/// Default of `link.hil.watchdog_ms`.
pub const DEFAULT_WATCHDOG_MS: f64 = 250.0;
/// Default of `link.hil.samples_in_buffer`: a host that falls behind finds at most this
/// many samples waiting (the vendor buffers a whole second).
pub const DEFAULT_SAMPLES_IN_BUFFER: u32 = 4;
/// The range of `link.hil.watchdog_ms`: above the period, at most half a second.
pub const WATCHDOG_MS_RANGE: (f64, f64) = (10.0, 500.0);
/// The library tried when neither `AERO_HIL_LIBRARY` nor `link.hil.library` names one.
pub const SDK_LIBRARY: &str = "/opt/quanser/lib/libhil.so";
/// The environment variable that names the library.
pub const LIBRARY_ENV: &str = "AERO_HIL_LIBRARY";

/// Where a board's samples get their clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockSource {
    /// Task-based reads paced by the board's own clock (`HARDWARE_CLOCK_0`).
    #[default]
    Board,
    /// Immediate reads and writes on the host's clock, like the SPI port.
    Host,
}

/// What the board does when the host has not taken the samples in its buffer
/// (`t_buffer_overflow_mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OverflowMode {
    /// `BUFFER_MODE_ERROR_ON_OVERFLOW`: the next read fails.
    Error,
    /// `BUFFER_MODE_OVERWRITE_ON_OVERFLOW`: the oldest samples go (hardware default here).
    Overwrite,
    /// `BUFFER_MODE_DISCARD_ON_OVERFLOW`: the newest samples go.
    Discard,
    /// `BUFFER_MODE_WAIT_ON_OVERFLOW`: the board waits (simulated cards only).
    Wait,
    /// `BUFFER_MODE_SYNCHRONIZE`: full synchronization (simulated cards only).
    Synchronize,
}

impl OverflowMode {
    /// The `t_buffer_overflow_mode` value.
    pub fn code(self) -> i32 {
        match self {
            OverflowMode::Error => 0,
            OverflowMode::Overwrite => 1,
            OverflowMode::Discard => 2,
            OverflowMode::Wait => 3,
            OverflowMode::Synchronize => 4,
        }
    }
}

/// `[link.hil.channels]`: the channel numbers, the vendor's Aero 2 map by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Channels {
    /// Analog outputs of the motor voltages `[motor 0, motor 1]`.
    pub motor_volts: [u32; 2],
    /// Digital outputs of the amplifier enables `[motor 0, motor 1]`.
    pub amplifier_enable: [u32; 2],
    /// Encoder inputs `[pitch, yaw]`.
    pub encoders: [u32; 2],
    /// Analog inputs of the motor currents `[motor 0, motor 1]` (A).
    pub motor_currents: [u32; 2],
    /// Other inputs of the encoder velocities `[pitch, yaw]` (counts/s).
    pub tachometers: [u32; 2],
    /// Other inputs of the gyro `[x, y, z]` (rad/s).
    pub gyro: [u32; 3],
    /// Other outputs of the LED `[red, green, blue]` (0..1).
    pub led: [u32; 3],
}

impl Default for Channels {
    fn default() -> Self {
        Channels {
            motor_volts: [0, 1],
            amplifier_enable: [0, 1],
            encoders: [2, 3],
            motor_currents: [0, 1],
            tachometers: [14002, 14003],
            gyro: [3000, 3001, 3002],
            led: [11000, 11001, 11002],
        }
    }
}

/// `[link.hil]` as written: unset keys take the card type's defaults.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HilConfig {
    /// The HIL library (after `AERO_HIL_LIBRARY`; before the SDK's path and the loader).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub library: Option<String>,
    /// Pitch encoder counts per revolution (Aero 2: 2880; first Aero: 2048).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pitch_cpr: Option<u32>,
    /// Yaw encoder counts per revolution (4096).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub yaw_cpr: Option<u32>,
    /// Which motor (0 or 1) drives pitch (0: the vendor's voltage 0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pitch_motor: Option<u8>,
    /// +1 or −1: flips the pitch encoder and motor together.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pitch_sign: Option<i8>,
    /// +1 or −1: flips the yaw encoder and motor together.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub yaw_sign: Option<i8>,
    /// Board clock (task-based reads, the default) or host clock (immediate I/O).
    pub clock: ClockSource,
    /// The task's buffer-overflow mode (overwrite on hardware, wait on a `tcpip`
    /// identifier: the virtual twin).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub overflow: Option<OverflowMode>,
    /// The task's buffer, in samples.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples_in_buffer: Option<u32>,
    /// The board watchdog's timeout (ms).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub watchdog_ms: Option<f64>,
    /// The channel numbers.
    pub channels: Channels,
}

/// `[link.hil]` resolved for one card: every value known and checked.
#[derive(Debug, Clone, PartialEq)]
pub struct HilSettings {
    /// The axis mapping.
    pub axes: Axes,
    /// `link.hil.library`, if set.
    pub library: Option<String>,
    /// The clock.
    pub clock: ClockSource,
    /// The overflow mode.
    pub overflow: OverflowMode,
    /// The task buffer (samples).
    pub samples_in_buffer: u32,
    /// The watchdog's timeout (s).
    pub watchdog_s: f64,
    /// The overcurrent limit (A): `link.max_current_a`, which the daemon's config
    /// checks and sets here (one limit for SPI and HIL).
    pub max_current_a: Option<f64>,
    /// The channels.
    pub channels: Channels,
}

/// A `[link.hil]` value that cannot be used; the message names the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("link.hil.{key} = {value} {reason}")]
pub struct HilConfigError {
    /// The key in `[link.hil]`.
    pub key: &'static str,
    /// The value given, as written.
    pub value: String,
    /// What it must be.
    pub reason: &'static str,
}

/// Whether a card identifier names a HIL proxy (the virtual twin of Quanser Interactive
/// Labs: `0@tcpip://localhost:18950`).
pub fn is_remote(identifier: &str) -> bool {
    identifier.contains("@tcpip://")
}

impl HilConfig {
    /// The settings for `card_type` with `identifier`; the error names the first bad key.
    pub fn settings(
        &self,
        card_type: &str,
        identifier: &str,
    ) -> Result<HilSettings, HilConfigError> {
        let pitch_cpr_default = if card_type == AERO1_CARD { 2048 } else { 2880 };
        let axes = Axes {
            pitch_cpr: self.pitch_cpr.unwrap_or(pitch_cpr_default),
            yaw_cpr: self.yaw_cpr.unwrap_or(4096),
            pitch_motor: self.pitch_motor.unwrap_or(0),
            pitch_sign: self.pitch_sign.unwrap_or(1),
            yaw_sign: self.yaw_sign.unwrap_or(1),
        };
        axes.validate().map_err(|e| HilConfigError {
            key: e.key,
            value: e.value.to_string(),
            reason: e.reason,
        })?;
        let bad = |key, value: String, reason| Err(HilConfigError { key, value, reason });
        let samples_in_buffer = self.samples_in_buffer.unwrap_or(DEFAULT_SAMPLES_IN_BUFFER);
        if !(1..=1000).contains(&samples_in_buffer) {
            return bad(
                "samples_in_buffer",
                samples_in_buffer.to_string(),
                "must be in [1, 1000] samples",
            );
        }
        let watchdog_ms = self.watchdog_ms.unwrap_or(DEFAULT_WATCHDOG_MS);
        let (lo, hi) = WATCHDOG_MS_RANGE;
        if !(lo..=hi).contains(&watchdog_ms) {
            return bad(
                "watchdog_ms",
                watchdog_ms.to_string(),
                "must be in [10, 500] ms",
            );
        }
        let overflow = self.overflow.unwrap_or(if is_remote(identifier) {
            OverflowMode::Wait
        } else {
            OverflowMode::Overwrite
        });
        if self.library.as_deref() == Some("") {
            return bad(
                "library",
                "\"\"".into(),
                "must name a file (leave it out for the SDK's)",
            );
        }
        Ok(HilSettings {
            axes,
            library: self.library.clone(),
            clock: self.clock,
            overflow,
            samples_in_buffer,
            watchdog_s: watchdog_ms / 1000.0,
            max_current_a: None,
            channels: self.channels,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_depend_on_the_card_and_the_identifier() {
        let c = HilConfig::default();
        let aero2 = c.settings(AERO2_CARD, "0").unwrap();
        assert_eq!((aero2.axes.pitch_cpr, aero2.axes.yaw_cpr), (2880, 4096));
        assert_eq!(aero2.overflow, OverflowMode::Overwrite);
        assert_eq!(aero2.clock, ClockSource::Board);
        assert_eq!(aero2.channels.encoders, [2, 3]);
        let aero1 = c.settings(AERO1_CARD, "0").unwrap();
        assert_eq!(aero1.axes.pitch_cpr, 2048);
        let twin = c
            .settings(AERO2_CARD, "0@tcpip://localhost:18950?nagle='off'")
            .unwrap();
        assert_eq!(twin.overflow, OverflowMode::Wait);
        let set = HilConfig {
            pitch_cpr: Some(1000),
            overflow: Some(OverflowMode::Discard),
            ..c
        }
        .settings(AERO1_CARD, "0")
        .unwrap();
        assert_eq!(
            (set.axes.pitch_cpr, set.overflow),
            (1000, OverflowMode::Discard)
        );
    }

    #[test]
    fn errors_name_the_key() {
        let c = HilConfig::default();
        let cases = [
            (
                HilConfig {
                    pitch_motor: Some(2),
                    ..c.clone()
                },
                "link.hil.pitch_motor = 2 must be 0 or 1",
            ),
            (
                HilConfig {
                    yaw_sign: Some(0),
                    ..c.clone()
                },
                "link.hil.yaw_sign = 0 must be 1 or -1",
            ),
            (
                HilConfig {
                    watchdog_ms: Some(900.0),
                    ..c.clone()
                },
                "link.hil.watchdog_ms = 900 must be in [10, 500] ms",
            ),
            (
                HilConfig {
                    samples_in_buffer: Some(0),
                    ..c.clone()
                },
                "link.hil.samples_in_buffer = 0",
            ),
        ];
        for (cfg, start) in cases {
            let msg = cfg.settings(AERO2_CARD, "0").unwrap_err().to_string();
            assert!(msg.starts_with(start), "{msg}");
        }
    }

    #[test]
    fn toml_keys_and_modes() {
        let c: HilConfig =
            toml_like(r#"{"clock":"host","overflow":"synchronize","channels":{"encoders":[3,2]}}"#);
        assert_eq!(c.clock, ClockSource::Host);
        assert_eq!(c.overflow, Some(OverflowMode::Synchronize));
        assert_eq!(c.channels.encoders, [3, 2]);
        assert_eq!(c.channels.led, Channels::default().led);
        assert_eq!(OverflowMode::Synchronize.code(), 4);
        assert_eq!(OverflowMode::Overwrite.code(), 1);
    }

    fn toml_like(json: &str) -> HilConfig {
        serde_json::from_str(json).unwrap()
    }
}
