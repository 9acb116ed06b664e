//! A board driven through Quanser's HIL library (`hil:CARD_TYPE[?id=IDENTIFIER]`): the
//! Aero 2 and the first Aero over USB, and the virtual Aero 2 of Quanser Interactive
//! Labs (identifier `0@tcpip://localhost:18950`).
//!
//! - [`config`]: `[link.hil]`, with the card type's defaults.
//! - [`ffi`]: the library, loaded at run time (never linked), and its C types.
//! - [`session`]: the port's logic without I/O, over the [`session::Board`] calls.
//! - [`port`]: the real-time thread that makes the calls, and the daemon's side of it.
//! - [`stop`]: `aero rig stop`'s outputs off, without a thread.
//!
//! docs/quanser.md says what is unverified: no real Aero 2 has run this yet.

pub mod config;
pub mod ffi;
pub mod port;
pub mod session;
pub mod stop;

pub use config::{ClockSource, HilConfig, HilConfigError, HilSettings, OverflowMode};
pub use port::{HilPort, HilPortConfig, HilReport};
pub use session::{CallError, HilCall, HilCounters};
