//! The augmented Extended Kalman Filter of Section 3.4: it estimates
//! `X_e = [θ, θ̇, ψ, ψ̇, k_pp, k_yy]` from the measured angles (eq. 22), or, with
//! `identify = "all"`, the eight states `[θ, θ̇, ψ, ψ̇, k_pp, k_yy, k_py, k_yp]`
//! (the paper's "X_e ∈ ℝ⁸" read literally), optionally followed by the per-axis
//! Coulomb friction torques `[f_p, f_y]` (`friction = true`).
//!
//! The paper writes the continuous Riccati equation (eq. 24) with `Q = I₆`,
//! `R = 4·10⁶ I₂`. Taken as continuous intensities these leave the gains frozen
//! for a minute; taken as per-sample covariances of a discrete EKF at 1 kHz they
//! reproduce Section 4. So the configured values are read as per-sample values
//! *at 1 kHz* and turned into the intensities `Q_c = Q·1000 /s`, `R_c = R/1000 s`;
//! a step of `dt` uses `Q_k = Q_c·dt`, `R_k = R_c/dt` — exactly the paper's values
//! at 1 kHz, and the same filter at any other rate or after a late sample (see
//! docs/tuning.md).
//!
//! Every parameter state enters the dynamics through one row only (pitch or yaw
//! acceleration), and `H` picks two states: the covariance steps below use that
//! structure instead of dense products (see `predict_cov` and `update_cov`).

mod config;
mod filter;
mod friction;
mod kernels;

pub use config::{EkfConfig, Identify, MAX_STATES, PAPER_RATE_HZ};
pub use filter::{Ekf, EkfFault, Gains, Innovation, ParamKind};
pub use friction::{Friction, smooth_sign};
