//! The augmented Extended Kalman Filter of Section 3.4: it estimates
//! `X_e = [θ, θ̇, ψ, ψ̇, k_pp, k_yy]` from the measured angles (eq. 22).
//!
//! The paper writes the continuous Riccati equation (eq. 24) with `Q = I₆`,
//! `R = 4·10⁶ I₂`. Taken as continuous intensities these leave the gains frozen
//! for a minute; taken as per-sample covariances of a discrete EKF at 1 kHz they
//! reproduce Section 4. This is the discrete form, with those values per sample
//! (see docs/tuning.md).

use std::ops::AddAssign;

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

use crate::model::{Input, Params, State};

/// `[θ, θ̇, ψ, ψ̇, k_pp, k_yy]`.
pub type AugState = SVector<f64, 6>;
pub type Covariance = SMatrix<f64, 6, 6>;
type Gain = SMatrix<f64, 6, 2>;

/// Filter settings; every field can come from TOML.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EkfConfig {
    /// Identify `k_pp`, `k_yy` online (Cases 2–3); `false` freezes them at the
    /// model's values and filters the four states only (Case 1).
    pub identify: bool,
    /// Diagonal of the per-sample process noise covariance `Q`.
    pub q_diag: [f64; 6],
    /// Diagonal of the per-sample measurement noise covariance `R` (θ, ψ).
    pub r_diag: [f64; 2],
    /// Diagonal of the initial covariance `P₀` (not given by the paper).
    pub p0_diag: [f64; 6],
    /// Initial state estimate `[θ, θ̇, ψ, ψ̇]`; the initial gains are the model's.
    pub x0: [f64; 4],
    /// Physical range the `k_pp` estimate is kept in (N m/V).
    pub k_pp_range: [f64; 2],
    /// Physical range the `k_yy` estimate is kept in (N m/V).
    pub k_yy_range: [f64; 2],
    /// Above this trace of `P` the filter is declared diverged.
    pub max_trace: f64,
}

impl Default for EkfConfig {
    fn default() -> Self {
        Self {
            identify: true,
            q_diag: [1.0; 6],
            r_diag: [4.0e6; 2],
            p0_diag: [1.0; 6],
            x0: [0.0; 4],
            k_pp_range: [0.001, 0.5],
            k_yy_range: [0.001, 0.5],
            max_trace: 1.0e9,
        }
    }
}

impl EkfConfig {
    /// Checks every field's range; the message names the key and the range.
    pub fn validate(&self) -> Result<(), String> {
        for (i, q) in self.q_diag.iter().enumerate() {
            if !(q.is_finite() && *q >= 0.0) {
                return Err(format!("ekf.q_diag[{i}] = {q} is out of range [0, inf)"));
            }
        }
        for (i, r) in self.r_diag.iter().enumerate() {
            if !(r.is_finite() && *r > 0.0) {
                return Err(format!("ekf.r_diag[{i}] = {r} is out of range (0, inf)"));
            }
        }
        for (i, p) in self.p0_diag.iter().enumerate() {
            if !(p.is_finite() && *p >= 0.0) {
                return Err(format!("ekf.p0_diag[{i}] = {p} is out of range [0, inf)"));
            }
        }
        if let Some(v) = self.x0.iter().find(|v| !v.is_finite()) {
            return Err(format!("ekf.x0 has {v}: every entry must be finite"));
        }
        for (name, [lo, hi]) in [
            ("k_pp_range", self.k_pp_range),
            ("k_yy_range", self.k_yy_range),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!(
                    "ekf.{name} = [{lo}, {hi}] must be finite with min < max"
                ));
            }
        }
        if !(self.max_trace.is_finite() && self.max_trace > 0.0) {
            return Err(format!(
                "ekf.max_trace = {} is out of range (0, inf)",
                self.max_trace
            ));
        }
        Ok(())
    }
}

/// Why the filter can no longer be trusted.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum EkfFault {
    #[error("EKF state is not finite")]
    NonFiniteState,
    #[error("EKF covariance is not finite or lost positive variance")]
    BadCovariance,
    #[error("EKF covariance trace {0:.3e} exceeds the divergence limit")]
    Diverged(f64),
}

/// What one measurement update did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Innovation {
    /// `ỹ = y − h(x̂)`, eq. 21.
    pub residual: Vector2<f64>,
    /// Normalised innovation squared `ỹᵀ S⁻¹ ỹ`: χ² with 2 degrees of freedom when
    /// the filter is consistent.
    pub nis: f64,
}

#[derive(Clone, Debug)]
pub struct Ekf {
    /// The known part of the model; its `k_pp`, `k_yy` are replaced by the estimates.
    model: Params,
    x: AugState,
    p: Covariance,
    q: Covariance,
    r: Matrix2<f64>,
    cfg: EkfConfig,
    /// Gains are learnt only while this is set (see [`Ekf::set_learning`]).
    learning: bool,
}

impl Ekf {
    /// A filter starting at `cfg.x0` with the model's gains as the initial guess.
    pub fn new(model: Params, cfg: EkfConfig) -> Self {
        let x0 = cfg.x0;
        let x = AugState::from([x0[0], x0[1], x0[2], x0[3], model.k_pp, model.k_yy]);
        let mut ekf = Self {
            model,
            x,
            p: Covariance::from_diagonal(&AugState::from(cfg.p0_diag)),
            q: Covariance::zeros(),
            r: Matrix2::zeros(),
            cfg,
            learning: true,
        };
        ekf.retune(cfg);
        ekf
    }

    pub fn config(&self) -> &EkfConfig {
        &self.cfg
    }

    /// `[θ̂, θ̂̇, ψ̂, ψ̂̇]`.
    pub fn state(&self) -> State {
        self.x.fixed_rows::<4>(0).into_owned()
    }

    pub fn augmented_state(&self) -> &AugState {
        &self.x
    }

    /// `(k̂_pp, k̂_yy)`.
    pub fn gains(&self) -> (f64, f64) {
        (self.x[4], self.x[5])
    }

    pub fn covariance(&self) -> &Covariance {
        &self.p
    }

    /// The model with the current gain estimates: what the FL law should use.
    pub fn params(&self) -> Params {
        Params {
            k_pp: self.x[4],
            k_yy: self.x[5],
            ..self.model
        }
    }

    /// Restart from `x0` with the initial gain guess and `P₀` (after a device reboot).
    pub fn reset(&mut self) {
        *self = Self::new(self.model, self.cfg);
    }

    /// Retunes the filter between two samples: `Q`, `R`, identification and the
    /// gain ranges take effect from the next step; the estimate and `P` carry on
    /// (`x0` and `P₀` only matter at the next reset).
    pub fn retune(&mut self, cfg: EkfConfig) {
        self.cfg = cfg;
        self.q = Covariance::from_diagonal(&AugState::from(cfg.q_diag));
        self.r = Matrix2::from_diagonal(&Vector2::from(cfg.r_diag));
        if !cfg.identify {
            self.freeze_gain_covariance();
            for i in 4..6 {
                self.q[(i, i)] = 0.0;
            }
        }
        self.clamp_gains();
    }

    /// Pauses (`false`) or resumes gain identification. With the motors off the
    /// gains are unobservable (they multiply a zero voltage): learning then would
    /// only let `Q` inflate their variance and the noise walk them off. Paused, the
    /// gains and their variance hold while the four states are still filtered.
    pub fn set_learning(&mut self, on: bool) {
        self.learning = on;
    }

    /// Forgets the state estimate (a new encoder zero after a device reboot) but
    /// keeps what was learnt of the gains.
    pub fn reset_state(&mut self) {
        let x0 = self.cfg.x0;
        self.x.fixed_rows_mut::<4>(0).copy_from_slice(&x0);
        let gains = self.p.fixed_view::<2, 2>(4, 4).into_owned();
        self.p = Covariance::from_diagonal(&AugState::from(self.cfg.p0_diag));
        self.p.fixed_view_mut::<2, 2>(4, 4).copy_from(&gains);
    }

    /// Time update over `dt` with the voltage actually applied (held constant).
    pub fn predict(&mut self, u: &Input, dt: f64) {
        let params = self.params();
        let x = self.state();
        let a_x = params.state_jacobian(&x, u);
        let a_k = params.gain_jacobian(&x, u);

        // F = I + A dt: first order is ample at 1 kHz, and the state itself is
        // propagated by RK4 below.
        let mut f = Covariance::identity();
        f.fixed_view_mut::<4, 4>(0, 0).add_assign(a_x * dt);
        f.fixed_view_mut::<4, 2>(0, 4).add_assign(a_k * dt);

        let x_next = params.rk4_step(&x, u, dt);
        self.x.fixed_rows_mut::<4>(0).copy_from(&x_next);
        self.p = f * self.p * f.transpose() + self.q;
        if !self.learning {
            self.p[(4, 4)] -= self.q[(4, 4)];
            self.p[(5, 5)] -= self.q[(5, 5)];
        }
        self.p = (self.p + self.p.transpose()) * 0.5;
        if !self.cfg.identify {
            self.freeze_gain_covariance();
        }
    }

    /// Measurement update with `y = [θ, ψ]` (eq. 22: `h(x) = [x₁, x₃]`).
    pub fn update(&mut self, y: &Vector2<f64>) -> Innovation {
        let residual = y - Vector2::new(self.x[0], self.x[2]);
        // H picks rows 0 and 2, so P Hᵀ is two columns of P and H P Hᵀ a 2×2 minor.
        let mut pht = Gain::zeros();
        pht.set_column(0, &self.p.column(0));
        pht.set_column(1, &self.p.column(2));
        let s = Matrix2::new(pht[(0, 0)], pht[(0, 1)], pht[(2, 0)], pht[(2, 1)]) + self.r;
        let Some(s_inv) = s.try_inverse() else {
            return Innovation {
                residual,
                nis: f64::INFINITY,
            };
        };
        let mut k = pht * s_inv;
        if !self.learning {
            // A suboptimal gain is fine: the Joseph form below holds for any K.
            k.fixed_rows_mut::<2>(4).fill(0.0);
        }
        self.x += k * residual;
        // Joseph form (I−KH) P (I−KH)ᵀ + K R Kᵀ, expanded using H's structure:
        // P − K (PHᵀ)ᵀ − PHᵀ Kᵀ + K S Kᵀ. It keeps P symmetric positive
        // semi-definite even when K is not exactly optimal (after gain clamping).
        let k_pht_t = k * pht.transpose();
        self.p += k * s * k.transpose() - k_pht_t - k_pht_t.transpose();
        self.p = (self.p + self.p.transpose()) * 0.5;
        self.clamp_gains();
        Innovation {
            residual,
            nis: (residual.transpose() * s_inv * residual)[0],
        }
    }

    /// Checks that the estimate can still be trusted.
    pub fn health(&self) -> Result<(), EkfFault> {
        if !self.x.iter().all(|v| v.is_finite()) {
            return Err(EkfFault::NonFiniteState);
        }
        let trace = self.p.trace();
        if !trace.is_finite() || (0..6).any(|i| self.p[(i, i)] < 0.0) {
            return Err(EkfFault::BadCovariance);
        }
        if trace > self.cfg.max_trace {
            return Err(EkfFault::Diverged(trace));
        }
        Ok(())
    }

    fn clamp_gains(&mut self) {
        let [lo, hi] = self.cfg.k_pp_range;
        self.x[4] = self.x[4].clamp(lo, hi);
        let [lo, hi] = self.cfg.k_yy_range;
        self.x[5] = self.x[5].clamp(lo, hi);
    }

    fn freeze_gain_covariance(&mut self) {
        self.p.fixed_view_mut::<2, 6>(4, 0).fill(0.0);
        self.p.fixed_view_mut::<6, 2>(0, 4).fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frozen_gains_do_not_move() {
        let model = Params {
            k_pp: 0.099,
            k_yy: 0.099,
            ..Params::default()
        };
        let mut ekf = Ekf::new(
            model,
            EkfConfig {
                identify: false,
                ..EkfConfig::default()
            },
        );
        for _ in 0..500 {
            ekf.update(&Vector2::new(0.1, -0.2));
            ekf.predict(&Input::new(3.0, 2.0), 1e-3);
        }
        assert_eq!(ekf.gains(), (0.099, 0.099));
        assert!(ekf.health().is_ok());
    }

    #[test]
    fn covariance_stays_symmetric_positive_definite() {
        let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
        for i in 0..5000 {
            let t = i as f64 * 1e-3;
            ekf.update(&Vector2::new(0.05 * t.sin(), 0.1 * (0.5 * t).cos()));
            ekf.predict(&Input::new(2.0 * t.cos(), -1.5), 1e-3);
        }
        let p = ekf.covariance();
        assert!((p - p.transpose()).amax() == 0.0);
        let eig = p.symmetric_eigenvalues();
        assert!(eig.min() > 0.0, "eigenvalues {eig}");
    }

    #[test]
    fn gain_estimates_are_kept_in_range() {
        let cfg = EkfConfig {
            k_pp_range: [0.005, 0.05],
            ..EkfConfig::default()
        };
        let mut ekf = Ekf::new(
            Params {
                k_pp: 0.2,
                ..Params::default()
            },
            cfg,
        );
        assert_eq!(ekf.gains().0, 0.05);
        // A wildly wrong measurement must not push the gain out of its range.
        ekf.predict(&Input::new(24.0, 0.0), 1e-3);
        ekf.update(&Vector2::new(-50.0, 0.0));
        let (k_pp, _) = ekf.gains();
        assert!((0.005..=0.05).contains(&k_pp), "{k_pp}");
    }

    #[test]
    fn identifies_gains_on_an_open_loop_excitation() {
        // Truth = the design model with other gains; the filter must find them.
        let truth = Params {
            k_pp: 0.02,
            k_yy: 0.015,
            ..Params::default()
        };
        let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
        let mut x = State::zeros();
        let dt = 1e-3;
        for i in 0..30_000 {
            let t = i as f64 * dt;
            let u = Input::new(2.0 * (2.0 * t).sin(), 1.5 * (1.3 * t).cos());
            ekf.update(&Vector2::new(x[0], x[2]));
            ekf.predict(&u, dt);
            x = truth.rk4_step(&x, &u, dt);
        }
        let (k_pp, k_yy) = ekf.gains();
        assert!((k_pp / 0.02 - 1.0).abs() < 0.02, "k_pp {k_pp}");
        assert!((k_yy / 0.015 - 1.0).abs() < 0.02, "k_yy {k_yy}");
    }

    #[test]
    fn paused_learning_holds_the_gains_and_their_variance() {
        let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
        for i in 0..2000 {
            let t = i as f64 * 1e-3;
            ekf.update(&Vector2::new(0.02 * t.sin(), 0.0));
            ekf.predict(&Input::new(1.0, 0.5), 1e-3);
        }
        let gains = ekf.gains();
        let var = (ekf.covariance()[(4, 4)], ekf.covariance()[(5, 5)]);
        ekf.set_learning(false);
        for i in 0..2000 {
            ekf.update(&Vector2::new(0.01 * (i % 7) as f64, -0.003));
            ekf.predict(&Input::zeros(), 1e-3);
        }
        assert_eq!(ekf.gains(), gains);
        let held = (ekf.covariance()[(4, 4)], ekf.covariance()[(5, 5)]);
        assert!((held.0 - var.0).abs() < 1e-9 * var.0 && (held.1 - var.1).abs() < 1e-9 * var.1);
        assert!(ekf.covariance().symmetric_eigenvalues().min() > 0.0);
        ekf.set_learning(true);
        ekf.predict(&Input::zeros(), 1e-3);
        assert!(
            ekf.covariance()[(4, 4)] > held.0,
            "Q again once learning resumes"
        );
    }

    #[test]
    fn reset_state_keeps_the_gains() {
        let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
        for _ in 0..100 {
            ekf.update(&Vector2::new(0.3, 0.1));
            ekf.predict(&Input::new(1.0, 1.0), 1e-3);
        }
        let gains = ekf.gains();
        let p_gains = ekf.covariance()[(4, 4)];
        ekf.reset_state();
        assert_eq!(ekf.state(), State::zeros());
        assert_eq!(ekf.gains(), gains);
        assert_eq!(ekf.covariance()[(4, 4)], p_gains);
        assert_eq!(ekf.covariance()[(0, 4)], 0.0);
    }

    #[test]
    fn health_reports_non_finite_state() {
        let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
        ekf.update(&Vector2::new(f64::NAN, 0.0));
        assert_eq!(ekf.health(), Err(EkfFault::NonFiniteState));
    }
}
