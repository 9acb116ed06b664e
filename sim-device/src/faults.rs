//! Fault injection: lost, corrupted and late frames, a stalled device, a reboot. All
//! random choices come from one seeded generator, drawn in frame order, so a lockstep
//! run with the same seed makes the same choices.

use std::time::Duration;

use rand::Rng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::config::{RigConfigError, check_range};

/// `[rig.faults]`: which faults to inject. `FaultConfig::default()` injects none.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultConfig {
    /// Fraction of received frames thrown away unread.
    pub drop_rx: f64,
    /// Fraction of frames to send that are never sent.
    pub drop_tx: f64,
    /// Fraction of frames, each way, with one bit flipped (the CRC rejects them).
    pub corrupt: f64,
    /// Every sent frame leaves this much (wall-clock) time late (ms).
    pub delay_ms: f64,
    /// Device time (s since start) at which the device stops sending anything.
    pub stall_at_s: Option<f64>,
    /// How long the stall lasts (s): device time when free-running, wall-clock time in
    /// lockstep (where device time stands still while nothing is sent).
    pub stall_for_s: f64,
    /// Device time (s since start) at which the device reboots once.
    pub reboot_at_s: Option<f64>,
}

impl Default for FaultConfig {
    fn default() -> Self {
        FaultConfig {
            drop_rx: 0.0,
            drop_tx: 0.0,
            corrupt: 0.0,
            delay_ms: 0.0,
            stall_at_s: None,
            stall_for_s: 1.0,
            reboot_at_s: None,
        }
    }
}

/// Longest transmit delay accepted (ms).
pub const MAX_DELAY_MS: f64 = 10_000.0;

/// Longest time accepted for a stall, a stall's start or a reboot (s): a year.
pub const MAX_FAULT_TIME_S: f64 = 365.0 * 86_400.0;

impl FaultConfig {
    /// Checks fractions and times.
    pub fn validate(&self) -> Result<(), RigConfigError> {
        check_range("faults.drop_rx", self.drop_rx, 0.0, 1.0, "")?;
        check_range("faults.drop_tx", self.drop_tx, 0.0, 1.0, "")?;
        check_range("faults.corrupt", self.corrupt, 0.0, 1.0, "")?;
        check_range("faults.delay_ms", self.delay_ms, 0.0, MAX_DELAY_MS, " ms")?;
        check_range(
            "faults.stall_for_s",
            self.stall_for_s,
            0.0,
            MAX_FAULT_TIME_S,
            " s",
        )?;
        for (key, t) in [
            ("faults.stall_at_s", self.stall_at_s),
            ("faults.reboot_at_s", self.reboot_at_s),
        ] {
            if let Some(t) = t {
                check_range(key, t, 0.0, MAX_FAULT_TIME_S, " s")?;
            }
        }
        Ok(())
    }

    /// The transmit delay (valid once [`FaultConfig::validate`] passed).
    pub fn delay(&self) -> Duration {
        Duration::from_secs_f64(self.delay_ms.clamp(0.0, MAX_DELAY_MS) / 1e3)
    }
}

/// What happens to one frame on its way out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TxFate {
    /// Sent as encoded.
    Send,
    /// Not sent.
    Drop,
    /// Sent with a bit flipped: `pick` chooses the byte and the bit.
    Corrupt { pick: u32 },
}

/// What happens to one received frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RxFate {
    /// Decoded as received.
    Keep,
    /// Thrown away.
    Drop,
    /// Bit-flipped before decoding.
    Corrupt { pick: u32 },
}

/// The seeded decisions.
#[derive(Debug, Clone)]
pub struct FaultInjector {
    cfg: FaultConfig,
    rng: StdRng,
}

impl FaultInjector {
    /// An injector drawing from `rng`.
    pub fn new(cfg: FaultConfig, rng: StdRng) -> Self {
        FaultInjector { cfg, rng }
    }

    /// The configuration.
    pub fn config(&self) -> &FaultConfig {
        &self.cfg
    }

    // A probability of 0 draws nothing: a run without faults leaves the generator alone.
    fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.rng.random_bool(p)
    }

    /// Decides the fate of the next frame to send.
    pub fn tx(&mut self) -> TxFate {
        if self.chance(self.cfg.drop_tx) {
            TxFate::Drop
        } else if self.chance(self.cfg.corrupt) {
            TxFate::Corrupt {
                pick: self.rng.random(),
            }
        } else {
            TxFate::Send
        }
    }

    /// Decides the fate of the next received frame.
    pub fn rx(&mut self) -> RxFate {
        if self.chance(self.cfg.drop_rx) {
            RxFate::Drop
        } else if self.chance(self.cfg.corrupt) {
            RxFate::Corrupt {
                pick: self.rng.random(),
            }
        } else {
            RxFate::Keep
        }
    }
}

/// Flipping one bit of an encoded frame is the link's (one definition for the wire
/// and the in-process exchange).
pub use aero_bridge::rig::link::flip_bit_in_frame;

/// The COBS bytes of an encoded frame, without its delimiters (what `decode_frame` takes).
pub fn frame_body(frame: &mut [u8]) -> &mut [u8] {
    let start = frame.iter().position(|&b| b != 0).unwrap_or(frame.len());
    let end = frame
        .iter()
        .rposition(|&b| b != 0)
        .map_or(start, |last| last + 1);
    &mut frame[start..end]
}

#[cfg(test)]
mod tests {
    use super::*;
    use aero_bridge::rig::proto::{FrameDecoder, serial::MAX_WIRE_LEN};
    use aero_bridge::rig::proto::{FrameError, Heartbeat, Message, Status, encode_frame};
    use rand::SeedableRng;

    #[test]
    fn every_flip_is_caught_by_the_crc() {
        let msg = Message::Heartbeat(Heartbeat {
            uptime_ms: 0x0100_0001,
            status: Status::MOTORS_ENABLED,
            watchdog_trips: 0,
            rx_errors: 1,
        });
        let frame = encode_frame(&msg).unwrap();
        for pick in (0..2000u32).map(|k| k.wrapping_mul(0x9e37_79b9)) {
            let mut bytes = [0u8; MAX_WIRE_LEN];
            let len = frame.as_bytes().len();
            bytes[..len].copy_from_slice(frame.as_bytes());
            assert!(
                flip_bit_in_frame(&mut bytes[..len], pick),
                "{:02x?}",
                frame.as_bytes()
            );
            assert_ne!(&bytes[..len], frame.as_bytes());
            let mut decoder = FrameDecoder::new();
            let mut input = &bytes[..len];
            let outcome = decoder.feed(&mut input);
            assert!(input.is_empty(), "one frame in, one outcome out");
            assert!(
                matches!(outcome, Some(Err(FrameError::Crc { .. }))),
                "pick {pick}: {outcome:?}"
            );
        }
    }

    #[test]
    fn fractions_are_respected_and_seeded() {
        let cfg = FaultConfig {
            drop_tx: 0.25,
            ..FaultConfig::default()
        };
        let fates = |seed| {
            let mut f = FaultInjector::new(cfg, StdRng::seed_from_u64(seed));
            (0..4000).map(|_| f.tx()).collect::<Vec<_>>()
        };
        let a = fates(3);
        assert_eq!(a, fates(3));
        assert_ne!(a, fates(4));
        let dropped = a.iter().filter(|f| **f == TxFate::Drop).count();
        assert!((850..1150).contains(&dropped), "{dropped}");
        let none = FaultInjector::new(FaultConfig::default(), StdRng::seed_from_u64(3)).rx();
        assert_eq!(none, RxFate::Keep);
    }

    #[test]
    fn bad_fractions_are_refused() {
        let bad = FaultConfig {
            corrupt: 1.5,
            ..FaultConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "faults.corrupt");
        let bad = FaultConfig {
            drop_rx: f64::NAN,
            ..FaultConfig::default()
        };
        assert!(bad.validate().is_err());
        let bad = FaultConfig {
            stall_at_s: Some(-1.0),
            ..FaultConfig::default()
        };
        assert!(bad.validate().is_err());
    }
}
