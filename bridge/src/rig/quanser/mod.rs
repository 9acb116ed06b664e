//! The Quanser Aero's SPI interface panel: one 51-byte full-duplex transaction per
//! sample, a Base Node segment (15 bytes) followed by a Core Node segment (36 bytes).
//!
//! Pure functions over byte arrays: no allocation, no I/O, `no_std`. `docs/quanser.md`
//! gives the layout (from Quanser's published Arduino examples for the first Aero), the
//! hand-worked vectors and what is unverified for the AERO 2.
//!
//! - [`codec`]: the raw MOSI ([`Mosi`]) and MISO ([`Miso`]) transactions, every field.
//! - [`axes`]: [`Axes`], the motor→axis mapping and signs `[link.quanser]` and `[link.hil]` share.
//! - [`config`]: [`QuanserConfig`], the host-side rig facts (`[link.quanser]`).
//! - [`current`]: the motor current sense in amperes ([`CurrentEncoding`]) and the one
//!   current limit both rig ports check.
//! - [`i24`]: the panel's 24-bit two's-complement counts.

pub mod axes;
pub mod codec;
pub mod config;
pub mod current;
pub mod i24;

pub use axes::{Axes, AxisError};
pub use codec::{
    BASE_LEN, CORE_LEN, Leds, MOTOR_OFF, Miso, MisoError, ModuleStatus, Mosi, Node,
    TRANSACTION_LEN, motor_volts, motor_word,
};
pub use config::{Layout, QuanserConfig, QuanserConfigError};
pub use current::{CurrentEncoding, CurrentFault};
