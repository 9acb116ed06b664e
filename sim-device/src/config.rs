//! The one `[rig]` schema of the simulated rig: `[rig.truth]`, `[rig.effects]`,
//! `[rig.faults]` and `[rig.device]`. Read by `aero-sim-device --config`, by `aero sim
//! --config` and by the built-in rig of `aero run --config`; one struct, one validator,
//! errors that name the key as it is written in the file.

use std::time::Duration;

use serde::{Deserialize, Serialize};

pub use crate::check::RigConfigError;
use crate::check::check_range;
use crate::effects::Effects;
use crate::faults::FaultConfig;
use crate::physics::Params;

/// Highest sample rate accepted (Hz). The device's timer has 1 ms resolution; above
/// 1 kHz it keeps its rate on average, in bursts.
pub const MAX_RATE_HZ: f64 = 10_000.0;

/// The default simulated rig's true direct gains over Table 1's.
pub const TRUTH_GAIN_FACTOR: f64 = 1.2;

/// The seed of the simulated rig's noise and faults unless one is given: one for
/// `aero-sim-device`, `aero run`'s built-in rig and `aero sim`.
pub const DEFAULT_SEED: u64 = 1;

impl Default for RigConfig {
    fn default() -> Self {
        let table1 = Params::default();
        Self {
            truth: Params {
                k_pp: table1.k_pp * TRUTH_GAIN_FACTOR,
                k_yy: table1.k_yy * TRUTH_GAIN_FACTOR,
                ..table1
            },
            effects: Effects::default(),
            faults: FaultConfig::default(),
            device: DeviceSettings::default(),
        }
    }
}

/// Longest command watchdog accepted (ms).
pub const MAX_WATCHDOG_MS: u64 = 60_000;

/// The whole simulated rig. `RigConfig::default()` is an AERO 2 at 1 kHz whose true
/// direct gains are [`TRUTH_GAIN_FACTOR`] × Table 1 (the rest is Table 1), with no
/// extra effects and no faults: `aero-sim-device` and `aero run`'s built-in rig
/// alike, so the EKF has gains to identify against the Table 1 design model. The
/// paper's cases (`aero sim`) set Table 1 as the truth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// The true physical parameters.
    pub truth: Params,
    /// What a real rig adds to the rigid body (all off by default).
    pub effects: Effects,
    /// What goes wrong on the wire (nothing by default).
    pub faults: FaultConfig,
    /// The device itself: its clock, watchdog, identity and seed.
    pub device: DeviceSettings,
}

/// `[rig.device]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeviceSettings {
    /// Samples per second (Hz).
    pub rate_hz: f64,
    /// Command watchdog (ms).
    pub watchdog_ms: u64,
    /// Reported in `DeviceInfo`.
    pub device_id: u32,
    /// Seeds the sensor noise and the fault injection.
    pub seed: u64,
    /// One period per command instead of a clock (see `device`'s module docs).
    pub lockstep: bool,
}

impl Default for DeviceSettings {
    fn default() -> Self {
        DeviceSettings {
            rate_hz: 1000.0,
            watchdog_ms: 50,
            device_id: 0xAE50_0001,
            seed: DEFAULT_SEED,
            lockstep: false,
        }
    }
}

impl RigConfig {
    /// Checks every setting; the device refuses to start on a bad one.
    pub fn validate(&self) -> Result<(), RigConfigError> {
        self.truth
            .validate()
            .map_err(|e| RigConfigError::new(format!("truth.{}", e.name), e.value, e.why))?;
        self.effects.validate()?;
        self.faults.validate()?;
        let d = &self.device;
        check_range("device.rate_hz", d.rate_hz, 1.0, MAX_RATE_HZ, " Hz")?;
        if !(1..=MAX_WATCHDOG_MS).contains(&d.watchdog_ms) {
            return Err(RigConfigError::new(
                "device.watchdog_ms",
                d.watchdog_ms,
                format!("is out of range [1, {MAX_WATCHDOG_MS}] ms"),
            ));
        }
        Ok(())
    }

    /// The sample period (s).
    pub fn period_s(&self) -> f64 {
        1.0 / self.device.rate_hz
    }

    /// The sample period as a `Duration` (valid once [`RigConfig::validate`] passed).
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.period_s())
    }

    /// The `[rig]` table of a whole configuration document (other tables belong to the
    /// host and are ignored). No `[rig]` gives the defaults; unknown keys inside it
    /// are errors that name them.
    pub fn from_document(text: &str) -> Result<RigConfig, RigDocumentError> {
        let mut doc: toml::Table = toml::from_str(text)?;
        let cfg: RigConfig = match doc.remove("rig") {
            Some(rig) => {
                // Laid over the defaults key by key, as `aero run --config` lays its
                // file: `[rig.truth] k_pp = …` alone keeps the default's other keys.
                let mut base = toml::Table::try_from(RigConfig::default())
                    .expect("the default rig always serialises");
                match rig {
                    toml::Value::Table(t) => crate::overlay::merge_tables(&mut base, t),
                    other => {
                        return Err(RigDocumentError::Key(format!(
                            "rig must be a table, not {}",
                            other.type_str()
                        )));
                    }
                }
                toml::Value::Table(base)
            }
            .try_into()
            .map_err(|e: toml::de::Error| {
                // The table the key is in, as the user writes it: `[rig.effects]`
                // (the error's own text ends with "in `effects`").
                let table = e
                    .to_string()
                    .lines()
                    .filter_map(|l| l.trim().strip_prefix("in `")?.strip_suffix('`'))
                    .map(|t| format!("rig.{t}"))
                    .next_back()
                    .unwrap_or_else(|| "rig".to_owned());
                let message = e
                    .message()
                    .lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with("in `"))
                    .collect::<Vec<_>>()
                    .join(" ");
                RigDocumentError::Key(format!("in [{table}]: {message}"))
            })?,
            None => RigConfig::default(),
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Why a configuration document gives no rig.
#[derive(Debug, thiserror::Error)]
pub enum RigDocumentError {
    #[error("not valid TOML: {0}")]
    Toml(#[from] toml::de::Error),
    #[error("{0}")]
    Key(String),
    #[error(transparent)]
    Range(#[from] RigConfigError),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_rig_has_gains_to_identify_and_a_partial_table_keeps_the_rest() {
        let table1 = Params::default();
        let truth = RigConfig::default().truth;
        assert_eq!(truth.k_pp, table1.k_pp * TRUTH_GAIN_FACTOR);
        assert_eq!(truth.k_yy, table1.k_yy * TRUTH_GAIN_FACTOR);
        assert_eq!((truth.d_vp, truth.k_py), (table1.d_vp, table1.k_py));
        assert_eq!(RigConfig::default().device.seed, DEFAULT_SEED);
        let cfg = RigConfig::from_document("[rig.truth]\nd_vp = 0.01\n").unwrap();
        assert_eq!((cfg.truth.d_vp, cfg.truth.k_pp), (0.01, truth.k_pp));
    }

    #[test]
    fn document_reads_only_the_rig_table_and_names_bad_keys() {
        let cfg = RigConfig::from_document(
            "duration_s = 3.0\n[model]\nk_pp = 1.0\n\
             [rig.truth]\nk_pp = 0.02\n[rig.effects]\nmotor_lag_s = 0.019\n\
             [rig.device]\nlockstep = true\nseed = 4\n",
        )
        .unwrap();
        assert_eq!(cfg.truth.k_pp, 0.02);
        assert_eq!(cfg.truth.k_yy, RigConfig::default().truth.k_yy);
        assert_eq!(cfg.effects.motor_lag_s, 0.019);
        assert!(cfg.device.lockstep);
        assert_eq!(cfg.device.seed, 4);
        assert_eq!(RigConfig::from_document("").unwrap(), RigConfig::default());

        let err = RigConfig::from_document("[rig.effects]\nmotor_lag = 1\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("motor_lag"), "{err}");
        let err = RigConfig::from_document("[rig.device]\nrate_hz = 0.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("rig.device.rate_hz = 0"), "{err}");
        let err = RigConfig::from_document("[rig.truth]\ni_y = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("rig.truth.i_y = -1"), "{err}");
    }

    #[test]
    fn every_part_is_validated() {
        let mut cfg = RigConfig::default();
        cfg.validate().unwrap();
        cfg.device.watchdog_ms = 0;
        assert_eq!(cfg.validate().unwrap_err().key, "device.watchdog_ms");
        let mut cfg = RigConfig::default();
        cfg.truth.k_pp = f64::NAN;
        assert_eq!(cfg.validate().unwrap_err().key, "truth.k_pp");
        let mut cfg = RigConfig::default();
        cfg.effects.motor_lag_s = -1.0;
        assert_eq!(cfg.validate().unwrap_err().key, "effects.motor_lag_s");
        let mut cfg = RigConfig::default();
        cfg.faults.drop_rx = 2.0;
        assert_eq!(cfg.validate().unwrap_err().key, "faults.drop_rx");
        let mut cfg = RigConfig::default();
        cfg.faults.delay_ms = 1e300;
        assert_eq!(cfg.validate().unwrap_err().key, "faults.delay_ms");
    }
}
