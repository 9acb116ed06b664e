//! The maths of aero, free of I/O: nothing here reads a clock, a file or a socket,
//! and nothing allocates per sample.
//!
//! - [`params`]: the rig's physical parameters (Table 1), one struct for the design
//!   model and the simulated truth.
//! - [`model`]: the design model (eqs. 7–14), Jacobians, RK4.
//! - [`control`]: feedback linearization (eqs. 18–20) with its guards.
//! - [`ekf`]: the augmented EKF that identifies `k_pp`, `k_yy` (Section 3.4).
//! - [`reference`]: smooth trajectories with analytic derivatives.
//! - [`monitor`]: the identification monitor (learning / identified / lost).
//! - [`fl_ekf`]: the filter and the law together, one sample at a time.
//! - [`identify`]: the design model fitted to a record (offline, least squares).
//! - [`show`]: numbers in messages, short.

pub mod control;
pub mod ekf;
pub mod fl_ekf;
pub mod identify;
pub mod model;
pub mod monitor;
pub mod params;
pub mod reference;
pub mod show;

pub use params::{ParamError, Params};
