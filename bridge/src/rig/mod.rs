//! The link to the rig: its wire protocol and its transports.
//!
//! [`proto`] is `no_std` and allocation-free (rig firmware can use it), as is [`quanser`],
//! the Quanser Aero's SPI transaction; `link` (with the
//! `std` feature) carries it over serial, SocketCAN, UDP or in-memory channels.

pub mod proto;
pub mod quanser;

#[cfg(feature = "std")]
pub mod link;
