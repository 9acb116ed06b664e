//! Fault injection: lost, corrupted and late frames, a stalled device, a reboot. The
//! random choices come from seeded generators drawn in frame order (on a wire, the
//! received frames' from one of their own, run by the link), so a lockstep run with the
//! same seed makes the same choices.

use std::time::Duration;

use aero_bridge::rig::link::{Fate, FaultPlan};
use rand::Rng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::check::{RigConfigError, check_range};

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

    /// Decides the fate of the next frame to send (`Damage`: sent with a bit flipped).
    pub fn tx(&mut self) -> Fate {
        self.fate(self.cfg.drop_tx)
    }

    /// Decides the fate of the next received frame (`Damage`: bit-flipped before
    /// decoding).
    pub fn rx(&mut self) -> Fate {
        self.fate(self.cfg.drop_rx)
    }

    /// Dropped with probability `drop`, else corrupted with `corrupt`'s, else passed.
    fn fate(&mut self, drop: f64) -> Fate {
        if self.chance(drop) {
            Fate::Drop
        } else if self.chance(self.cfg.corrupt) {
            Fate::Damage(self.rng.random())
        } else {
            Fate::Pass
        }
    }
}

/// Received frames on a wire: the link's fault injection damages the real bytes and
/// the receiver's CRC judges them ([`crate::DeviceModel::rx_faults_for_link`]). What
/// the device sends is decided per message by the model, so sends pass.
impl FaultPlan for FaultInjector {
    fn on_send(&mut self) -> Fate {
        Fate::Pass
    }

    fn on_recv(&mut self) -> Fate {
        self.rx()
    }
}
