//! The one loop: what happens to each sample, free of I/O. `aero run` drives it from
//! a rig link in real time; `aero sim` and `aero sweep` drive it in one process, on
//! no wall clock.
//!
//! - [`core`]: [`Core`](core::Core), one message in, what to send out, and
//!   [`Core::on_sent`](core::Core::on_sent) once it is on the wire.
//! - [`session`]: the device session a sample belongs to: its handshake,
//!   numbering and clock, and the angle frame carried over a reboot.
//! - [`safety`]: Disarmed / Armed / Failsafe, and `[safety]`.
//! - [`spec`]: the parts of a config the loop is built from.

pub mod core;
pub mod safety;
pub mod session;
pub mod spec;
