//! The pipeline, the daemon and the offline tools of aero. The maths is in
//! [`aero_model`]; the `aero` binary is the `aero-cli` crate.
//!
//! - [`pipeline`]: the one loop, free of I/O: `Core`, the safety state machine.
//! - [`scenario`]: offline closed-loop runs, the paper's three cases.
//! - [`sweep`]: Monte Carlo of closed-loop runs over randomised plants.
//! - [`daemon`]: the real-time shell behind `aero run`.
//! - [`daemon::live`]: the live topics (Foxglove, MCAP records) and their schemas.

pub mod daemon;
pub mod pipeline;
pub mod record;
pub mod replay;
pub mod scenario;
pub mod sweep;
