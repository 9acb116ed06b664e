//! The simulated rig: its physics (the truth the controller is checked against), the
//! effects a real rig adds, its sensors, and a device that speaks the rig protocol over
//! any link, with a command watchdog and fault injection.
//!
//! - [`check`]: a setting's error and range test.
//! - [`config`]: the one `[rig]` schema ([`RigConfig`]) and its validation.
//! - [`overlay`]: a TOML document merged over a config, key by key (every command's
//!   `--config` files and flags over its defaults; no I/O: text in, config out).
//! - [`physics`]: the rigid body of eqs. 7–8 ([`Rig`]).
//! - [`effects`]: motor lag, Coulomb friction, pitch stops ([`Plant`]); all off by default.
//! - [`sensors`]: encoders and gyro.
//! - [`faults`]: what can go wrong on the wire, seeded.
//! - [`device_model`]: the device's synchronous state machine ([`DeviceModel`]).
//! - [`device`]: the device on a wire: [`device::serve`].
//! - [`hil_board`]: a board behind Quanser's HIL library, for the stand-in library: [`hil_board::serve`].
//! - [`spi_panel`]: a Quanser Aero's SPI panel on a `spi-sim:` socket: [`spi_panel::serve`].

pub mod check;
pub mod config;
pub mod device;
pub mod device_model;
pub mod effects;
pub mod faults;
pub mod hil_board;
pub mod overlay;
pub mod physics;
pub mod sensors;
pub mod spi_panel;

pub use config::{DeviceSettings, RigConfig, RigConfigError};
pub use device::{DeviceError, serve};
pub use device_model::{DeviceModel, DeviceSummary};
pub use effects::{Effects, Plant};
pub use faults::FaultConfig;
pub use physics::{MAX_VOLTAGE, Params, Rig, RigState};
