//! The maths of aero and the daemon that runs it.
//!
//! - [`model`]: the design model (eqs. 7–14), Jacobians, RK4.
//! - [`control`]: feedback linearization (eqs. 18–20) with its guards.
//! - [`ekf`]: the augmented EKF that identifies `k_pp`, `k_yy` (Section 3.4).
//! - [`reference`]: smooth trajectories with analytic derivatives.
//! - [`monitor`]: the identification monitor (learning / identified / lost).
//! - [`fl_ekf`]: the per-sample pipeline shared by scenarios and the daemon.
//! - [`scenario`]: offline closed-loop runs, the paper's three cases.
//! - [`sweep`]: Monte Carlo of closed-loop runs over randomised plants.

pub mod control;
pub mod daemon;
pub mod ekf;
pub mod fl_ekf;
pub mod model;
pub mod monitor;
pub mod reference;
pub mod scenario;
pub mod sweep;
