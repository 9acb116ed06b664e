//! The real-time daemon behind `aero run`: rig link → EKF → FL → rig link, a
//! safety state machine, and MAVLink on the side.
//!
//! The per-sample work and the safety state machine are in [`crate::pipeline`].
//!
//! - [`run`]: the async shell: a `Daemon` with one handler per event (rig message,
//!   link deadline, ground request) and the hand-offs.
//! - [`supervisor`]: the rig link's states (closed, handshake, streaming, back-off).
//! - [`config`] (and its [`params`]): the tunables, from TOML and as MAVLink parameters;
//!   [`endpoint`]: one `mavlink.endpoints` entry.
//! - [`saver`]: accepted parameter changes written back to the file, off the loop.
//! - [`recorder`] (and [`mcap_recorder`]), [`status`], [`latency`]: what the loop
//!   hands off without waiting.
//! - [`telemetry`]: the loop's verdicts in MAVLink's terms.
//! - [`foxglove`]: the live topics over the Foxglove WebSocket protocol.
//! - [`realtime`]: `SCHED_FIFO`, locked memory and pinning for the control thread.

pub mod config;
pub mod endpoint;
pub mod foxglove;
pub mod latency;
pub mod live;
pub mod mcap_record;
pub mod mcap_recorder;
pub use config::params;
pub mod realtime;
pub mod record_file;
pub mod recorder;
pub mod run;
pub mod saver;
pub mod status;
pub mod supervisor;
pub mod telemetry;
