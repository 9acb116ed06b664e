//! The real-time daemon behind `aero run`: rig link → EKF → FL → rig link, a
//! safety state machine, and MAVLink on the side.
//!
//! - [`core`]: the per-sample work, no I/O.
//! - [`safety`]: Disarmed / Armed / Failsafe.
//! - [`run`]: the async shell: a `Daemon` with one handler per event (rig message,
//!   link deadline, ground request) and the hand-offs.
//! - [`supervisor`]: the rig link's states (closed, handshake, streaming, back-off).
//! - [`config`], [`params`]: the tunables, from TOML and as MAVLink parameters;
//!   [`endpoint`]: one `mavlink.endpoints` entry.
//! - [`saver`]: accepted parameter changes written back to the file, off the loop.
//! - [`recorder`], [`status`], [`latency`]: what the loop hands off without waiting.
//! - [`realtime`]: `SCHED_FIFO`, locked memory and pinning for the control thread.

pub mod config;
pub mod core;
pub mod endpoint;
pub mod latency;
pub mod params;
pub mod realtime;
pub mod recorder;
pub mod run;
pub mod safety;
pub mod saver;
pub mod status;
pub mod supervisor;
