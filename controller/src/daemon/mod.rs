//! The real-time daemon behind `aero run`: rig link → EKF → FL → rig link, a
//! safety state machine, and MAVLink on the side.
//!
//! - [`core`]: the per-sample work, no I/O.
//! - [`safety`]: Disarmed / Armed / Failsafe.
//! - [`run`]: the async shell: a `Daemon` with one handler per event (rig message,
//!   link deadline, ground request) and the hand-offs.
//! - [`supervisor`]: the rig link's states (closed, handshake, streaming, back-off).
//! - [`config`], [`params`]: the tunables, from TOML and as MAVLink parameters.
//! - [`recorder`], [`status`], [`latency`]: what the loop hands off without waiting.

pub mod config;
pub mod core;
pub mod latency;
pub mod params;
pub mod recorder;
pub mod run;
pub mod safety;
pub mod status;
pub mod supervisor;
