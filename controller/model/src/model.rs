//! The controller's design model of the pitch/yaw rig: Table 1 parameters, the
//! dynamics of eqs. 7–12, their analytic Jacobians, and an RK4 step.
//!
//! State `x = [θ, θ̇, ψ, ψ̇]`, input `u = [V_p, V_y]`, SI units throughout.

pub use crate::params::{ParamError, Params};
use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

/// `x = [θ, θ̇, ψ, ψ̇]` (rad, rad/s).
pub type State = SVector<f64, 4>;
/// `u = [V_p, V_y]` (V).
pub type Input = Vector2<f64>;
/// ∂ẋ/∂x.
pub type StateJacobian = SMatrix<f64, 4, 4>;
/// ∂ẋ/∂[k_pp, k_yy]: the two direct gains the EKF identifies.
pub type GainJacobian = SMatrix<f64, 4, 2>;

impl Params {
    /// `m l_cm²`, the pendulum's own inertia about the pivot.
    fn ml2(&self) -> f64 {
        self.m * self.l_cm * self.l_cm
    }

    /// Pitch inertia about the pivot, `I_p + m l_cm²`.
    pub fn pitch_inertia(&self) -> f64 {
        self.i_p + self.ml2()
    }

    /// Yaw inertia at pitch θ, `I_y + m l_cm² sin²θ`.
    pub fn yaw_inertia(&self, theta: f64) -> f64 {
        let s = theta.sin();
        self.i_y + self.ml2() * s * s
    }

    /// Drift terms `A(x) = [A_1, A_2]` of eqs. 11–12.
    pub fn drift(&self, x: &State) -> Vector2<f64> {
        let (s, c) = x[0].sin_cos();
        let ml2 = self.ml2();
        let a1 = (-self.d_vp * x[1] + ml2 * x[3] * x[3] * s * c - self.m * self.g * self.l_cm * s)
            / self.pitch_inertia();
        let a2 = (-self.d_vy * x[3] - 2.0 * ml2 * x[3] * x[1] * s * c) / (self.i_y + ml2 * s * s);
        Vector2::new(a1, a2)
    }

    /// Decoupling matrix `B(x) = [B_1; B_2]` of eqs. 13–14.
    pub fn decoupling_matrix(&self, theta: f64) -> Matrix2<f64> {
        let jp = self.pitch_inertia();
        let jy = self.yaw_inertia(theta);
        Matrix2::new(
            self.k_pp / jp,
            self.k_py / jp,
            self.k_yp / jy,
            self.k_yy / jy,
        )
    }

    /// The drift `A(x)` (eqs. 11–12), the decoupling matrix `B(θ)` (eqs. 13–14)
    /// and `[J_p, J_y(θ)]` from one `sin_cos`: what the FL law needs per sample,
    /// the same numbers as [`Params::drift`] and [`Params::decoupling_matrix`].
    pub fn drift_and_decoupling(&self, x: &State) -> (Vector2<f64>, Matrix2<f64>, [f64; 2]) {
        let (s, c) = x[0].sin_cos();
        self.drift_and_decoupling_at(x, s, c)
    }

    /// [`Params::drift_and_decoupling`] with `sin θ`, `cos θ` given.
    pub fn drift_and_decoupling_at(
        &self,
        x: &State,
        s: f64,
        c: f64,
    ) -> (Vector2<f64>, Matrix2<f64>, [f64; 2]) {
        let ml2 = self.ml2();
        let jp = self.pitch_inertia();
        let jy = self.i_y + ml2 * s * s;
        let a1 =
            (-self.d_vp * x[1] + ml2 * x[3] * x[3] * s * c - self.m * self.g * self.l_cm * s) / jp;
        let a2 = (-self.d_vy * x[3] - 2.0 * ml2 * x[3] * x[1] * s * c) / jy;
        let b = Matrix2::new(
            self.k_pp / jp,
            self.k_py / jp,
            self.k_yp / jy,
            self.k_yy / jy,
        );
        (Vector2::new(a1, a2), b, [jp, jy])
    }

    /// `ẋ = f(x) + g(x) u`, eqs. 7–10.
    pub fn dynamics(&self, x: &State, u: &Input) -> State {
        let (s, c) = x[0].sin_cos();
        self.dynamics_at(x, u, s, c)
    }

    /// [`Params::dynamics`] with `sin θ`, `cos θ` given: eqs. 7–10 written out
    /// so that one evaluation costs no transcendental function.
    fn dynamics_at(&self, x: &State, u: &Input, s: f64, c: f64) -> State {
        self.derivative(x, u, s, c, 1.0 / self.pitch_inertia(), [0.0; 2])
            .x_dot
    }

    /// `1/J_y(θ)` from `sin θ`.
    fn inv_yaw_inertia_at(&self, s: f64) -> f64 {
        1.0 / (self.i_y + self.ml2() * s * s)
    }

    /// `ẋ` with `sin θ`, `cos θ` and `1/J_p` given (RK4 reuses them over its
    /// stages) and `extra = [τ_p, τ_y]` added to the model's torques (the EKF's
    /// friction estimate; zeros otherwise). Also returns what the Jacobian at the
    /// same point reuses.
    #[inline]
    fn derivative(
        &self,
        x: &State,
        u: &Input,
        s: f64,
        c: f64,
        inv_jp: f64,
        extra: [f64; 2],
    ) -> Derivative {
        let (theta_dot, psi_dot) = (x[1], x[3]);
        let msc = self.ml2() * s * c;
        // The rates arrive last (they come from the previous RK4 stage): the
        // terms without them are summed first to keep them off the critical path.
        let pitch = (self.k_pp * u[0] + self.k_py * u[1] + extra[0]
            - self.m * self.g * self.l_cm * s)
            - self.d_vp * theta_dot
            + msc * (psi_dot * psi_dot);
        let yaw = (self.k_yp * u[0] + self.k_yy * u[1] + extra[1])
            - self.d_vy * psi_dot
            - (2.0 * msc) * (theta_dot * psi_dot);
        let inv_jy = self.inv_yaw_inertia_at(s);
        Derivative {
            x_dot: State::new(theta_dot, pitch * inv_jp, psi_dot, yaw * inv_jy),
            inv_jy,
            yaw_torque: yaw,
        }
    }

    /// `∂ẋ/∂x` at `(x, u)`.
    pub fn state_jacobian(&self, x: &State, u: &Input) -> StateJacobian {
        let (s, c) = x[0].sin_cos();
        let n = self.k_yy * u[1] + self.k_yp * u[0]
            - self.d_vy * x[3]
            - 2.0 * self.ml2() * x[3] * x[1] * s * c;
        let [a1, a3] = self.accel_rows(
            x,
            s,
            c,
            1.0 / self.pitch_inertia(),
            self.inv_yaw_inertia_at(s),
            n,
        );
        #[rustfmt::skip]
        let j = StateJacobian::new(
            0.0,   1.0,   0.0,   0.0,
            a1[0], a1[1], a1[2], a1[3],
            0.0,   0.0,   0.0,   1.0,
            a3[0], a3[1], a3[2], a3[3],
        );
        j
    }

    /// Rows 1 (θ̈) and 3 (ψ̈) of `∂ẋ/∂x` (rows 0 and 2 are the unit rows θ̇, ψ̇;
    /// column 2 is zero: ψ does not enter the dynamics), given `1/J_p`,
    /// `1/J_y(θ)` and the yaw torque `N` (ψ̈ = N / J_y(θ)).
    pub(crate) fn accel_rows(
        &self,
        x: &State,
        s: f64,
        c: f64,
        inv_jp: f64,
        inv_jy: f64,
        n: f64,
    ) -> [[f64; 4]; 2] {
        let (theta_dot, psi_dot) = (x[1], x[3]);
        let ml2 = self.ml2();
        let cos2 = c * c - s * s;
        let sc = s * c;

        let dth_dtheta =
            (ml2 * psi_dot * psi_dot * cos2 - self.m * self.g * self.l_cm * c) * inv_jp;
        let dth_dthetadot = -self.d_vp * inv_jp;
        let dth_dpsidot = 2.0 * ml2 * psi_dot * sc * inv_jp;

        // The quotient rule brings in dJ_y/dθ = 2 m l² sinθ cosθ.
        let dn_dtheta = -2.0 * ml2 * psi_dot * theta_dot * cos2;
        let djy_dtheta = 2.0 * ml2 * sc;
        let dps_dtheta = (dn_dtheta - n * djy_dtheta * inv_jy) * inv_jy;
        let dps_dthetadot = -2.0 * ml2 * psi_dot * sc * inv_jy;
        let dps_dpsidot = (-self.d_vy - 2.0 * ml2 * theta_dot * sc) * inv_jy;
        [
            [dth_dtheta, dth_dthetadot, 0.0, dth_dpsidot],
            [dps_dtheta, dps_dthetadot, 0.0, dps_dpsidot],
        ]
    }

    /// `∂ẋ/∂[k_pp, k_yy]` at `(x, u)`.
    pub fn gain_jacobian(&self, x: &State, u: &Input) -> GainJacobian {
        let mut j = GainJacobian::zeros();
        j[(1, 0)] = u[0] / self.pitch_inertia();
        j[(3, 1)] = u[1] / self.yaw_inertia(x[0]);
        j
    }

    /// One classical RK4 step of length `dt` with `u` held constant (zero-order hold).
    ///
    /// The stages differ from `θ` by `δ = O(θ̇ dt)`: their sines and cosines come
    /// from `sin θ`, `cos θ` by the angle-addition formulas with a short Taylor
    /// series of `sin δ`, `cos δ` (exact to round-off for |δ| ≤ 1e-3), so a step
    /// costs one `sin_cos` instead of four.
    pub fn rk4_step(&self, x: &State, u: &Input, dt: f64) -> State {
        let (s, c) = x[0].sin_cos();
        self.rk4_step_at(x, u, dt, s, c)
    }

    /// [`Params::rk4_step`] with `sin θ`, `cos θ` of the initial state given.
    pub(crate) fn rk4_step_at(&self, x: &State, u: &Input, dt: f64, s: f64, c: f64) -> State {
        let inv_jp = 1.0 / self.pitch_inertia();
        self.rk4_linearized(x, u, dt, s, c, inv_jp, [0.0; 2], |_| [0.0; 2])
            .x_next
    }

    /// One RK4 step with extra torques (`extra0` at `x`, `extra(x)` at the later
    /// stages), and rows 1 and 3 of `∂ẋ/∂x` at `x` (without the extra torques'
    /// rate derivatives), sharing `sin θ`, `1/J_y(θ)` and the torques with the
    /// first stage: what one EKF prediction needs.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub(crate) fn rk4_linearized(
        &self,
        x: &State,
        u: &Input,
        dt: f64,
        s: f64,
        c: f64,
        inv_jp: f64,
        extra0: [f64; 2],
        extra: impl Fn(&State) -> [f64; 2],
    ) -> Linearized {
        let at = |xs: &State| {
            let d = xs[0] - x[0];
            let (sd, cd) = if d.abs() <= 1e-3 {
                let d2 = d * d;
                (
                    d * (1.0 - d2 * (1.0 / 6.0)),
                    1.0 - d2 * (0.5 - d2 * (1.0 / 24.0)),
                )
            } else {
                d.sin_cos()
            };
            self.derivative(xs, u, s * cd + c * sd, c * cd - s * sd, inv_jp, extra(xs))
                .x_dot
        };
        let first = self.derivative(x, u, s, c, inv_jp, extra0);
        let k1 = first.x_dot;
        let k2 = at(&(x + k1 * (0.5 * dt)));
        let k3 = at(&(x + k2 * (0.5 * dt)));
        let k4 = at(&(x + k3 * dt));
        let x_next = x + (k1 + (k2 + k3) * 2.0 + k4) * (dt * (1.0 / 6.0));
        let [a1, a3] = self.accel_rows(x, s, c, inv_jp, first.inv_jy, first.yaw_torque);
        Linearized {
            x_next,
            a1,
            a3,
            inv_jy: first.inv_jy,
        }
    }
}

/// `sin θ`, `cos θ` of a slowly moving angle (the filter's θ̂ from one sample to
/// the next): from those of the last angle a `sin_cos` was taken at, by the
/// angle-addition formulas with Taylor series of `sin δ`, `cos δ` whose truncation
/// (δ⁷/5040, δ⁸/40320) is below 2e-18 for |δ| ≤ 1e-2, so the result is within a
/// few ulps of `sin_cos`; a `sin_cos` is taken afresh when θ has moved further (or
/// is not finite).
#[derive(Clone, Copy, Debug)]
pub struct SinCosNear {
    /// `[θ₀, sin θ₀, cos θ₀]`, θ₀ NaN before the first.
    anchor: [f64; 3],
}

impl Default for SinCosNear {
    fn default() -> Self {
        Self {
            anchor: [f64::NAN; 3],
        }
    }
}

impl SinCosNear {
    /// Farthest from the anchor the series is used (rad).
    const REACH: f64 = 1e-2;

    /// `(sin θ, cos θ)`.
    #[inline]
    pub fn at(&mut self, theta: f64) -> (f64, f64) {
        let [t0, s0, c0] = self.anchor;
        let d = theta - t0;
        if d.abs() <= Self::REACH {
            let d2 = d * d;
            let sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0)));
            let cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0)));
            (s0 * cd + c0 * sd, c0 * cd - s0 * sd)
        } else {
            let (s, c) = theta.sin_cos();
            self.anchor = [theta, s, c];
            (s, c)
        }
    }
}

/// `ẋ` at one point and what the Jacobian there reuses.
struct Derivative {
    x_dot: State,
    inv_jy: f64,
    /// The yaw torque `N`, `ψ̈ = N / J_y(θ)`.
    yaw_torque: f64,
}

/// One RK4 step and the linearisation at its start.
pub(crate) struct Linearized {
    pub x_next: State,
    /// Row 1 (θ̈) of `∂ẋ/∂x`.
    pub a1: [f64; 4],
    /// Row 3 (ψ̈) of `∂ẋ/∂x`.
    pub a3: [f64; 4],
    /// `1/J_y(θ)` at the start.
    pub inv_jy: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn states() -> Vec<(State, Input)> {
        vec![
            (State::new(0.3, -0.7, 1.2, 2.1), Input::new(5.0, -3.0)),
            (State::new(-0.9, 1.5, -0.4, -3.3), Input::new(-12.0, 20.0)),
            (State::new(0.0, 0.0, 0.0, 0.0), Input::new(0.0, 0.0)),
            (State::new(1.04, 0.2, 3.0, 0.5), Input::new(24.0, 24.0)),
        ]
    }

    // Exaggerated l_cm so the centripetal and Coriolis terms are not lost in round-off.
    fn heavy() -> Params {
        Params {
            l_cm: 0.05,
            ..Params::default()
        }
    }

    #[test]
    fn state_jacobian_matches_central_differences() {
        for p in [Params::default(), heavy()] {
            for (x, u) in states() {
                let j = p.state_jacobian(&x, &u);
                for col in 0..4 {
                    let h = 1e-6;
                    let mut xp = x;
                    let mut xm = x;
                    xp[col] += h;
                    xm[col] -= h;
                    let fd = (p.dynamics(&xp, &u) - p.dynamics(&xm, &u)) / (2.0 * h);
                    for row in 0..4 {
                        let err = (j[(row, col)] - fd[row]).abs();
                        assert!(
                            err < 1e-6 * (1.0 + fd[row].abs()),
                            "d f{row}/d x{col}: analytic {} vs fd {}",
                            j[(row, col)],
                            fd[row]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn gain_jacobian_matches_central_differences() {
        for p in [Params::default(), heavy()] {
            for (x, u) in states() {
                let j = p.gain_jacobian(&x, &u);
                let h = 1e-7;
                let bump = |dk_pp: f64, dk_yy: f64| {
                    Params {
                        k_pp: p.k_pp + dk_pp,
                        k_yy: p.k_yy + dk_yy,
                        ..p
                    }
                    .dynamics(&x, &u)
                };
                let fd_pp = (bump(h, 0.0) - bump(-h, 0.0)) / (2.0 * h);
                let fd_yy = (bump(0.0, h) - bump(0.0, -h)) / (2.0 * h);
                for row in 0..4 {
                    assert!((j[(row, 0)] - fd_pp[row]).abs() < 1e-6 * (1.0 + fd_pp[row].abs()));
                    assert!((j[(row, 1)] - fd_yy[row]).abs() < 1e-6 * (1.0 + fd_yy[row].abs()));
                }
            }
        }
    }

    #[test]
    fn gravity_pulls_pitch_back_and_damping_opposes_rate() {
        let p = Params::default();
        let a = p.drift(&State::new(0.2, 0.0, 0.0, 0.0));
        let expected = -p.m * p.g * p.l_cm * 0.2f64.sin() / p.pitch_inertia();
        assert!((a[0] - expected).abs() < 1e-15);
        let a = p.drift(&State::new(0.0, 0.0, 0.0, 1.0));
        assert!((a[1] + p.d_vy / p.i_y).abs() < 1e-12);
    }

    #[test]
    fn rk4_is_fourth_order() {
        // Halving dt must shrink the one-step error ~32× (local error O(dt⁵)).
        let p = heavy();
        let x0 = State::new(0.5, 1.0, 0.0, 2.0);
        let u = Input::new(3.0, -2.0);
        let reference = {
            let mut x = x0;
            for _ in 0..1000 {
                x = p.rk4_step(&x, &u, 0.1 / 1000.0);
            }
            x
        };
        let e1 = (p.rk4_step(&x0, &u, 0.1) - reference).norm();
        let half = p.rk4_step(&p.rk4_step(&x0, &u, 0.05), &u, 0.05);
        let e2 = (half - reference).norm();
        let ratio = e1 / e2;
        assert!(ratio > 12.0 && ratio < 40.0, "error ratio {ratio}");
    }

    #[test]
    fn validate_names_the_bad_field() {
        let err = Params {
            i_y: -1.0,
            ..Params::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(err.name, "i_y");
        let err = Params {
            k_pp: f64::NAN,
            ..Params::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(err.name, "k_pp");
        assert!(Params::default().validate().is_ok());
    }

    #[test]
    fn rk4_shortcut_agrees_with_direct_stage_evaluation() {
        let p = heavy();
        for (x, u) in states() {
            for dt in [1e-4, 1e-3, 0.05] {
                let k1 = p.dynamics(&x, &u);
                let k2 = p.dynamics(&(x + k1 * (0.5 * dt)), &u);
                let k3 = p.dynamics(&(x + k2 * (0.5 * dt)), &u);
                let k4 = p.dynamics(&(x + k3 * dt), &u);
                let direct = x + (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
                let fast = p.rk4_step(&x, &u, dt);
                assert!(
                    (fast - direct).amax() <= 1e-14 * (1.0 + direct.amax()),
                    "dt {dt}: {fast} vs {direct}"
                );
            }
        }
    }

    #[test]
    fn sin_cos_near_is_sin_cos_to_a_few_ulps() {
        let mut near = SinCosNear::default();
        let mut theta = 0.3;
        let mut fresh = 0;
        for k in 0..20_000 {
            // A slow walk with a jump now and then.
            theta += if k % 1000 == 999 {
                0.5
            } else {
                3e-4 * (k as f64 * 0.01).sin()
            };
            let before = near.anchor[0];
            let (s, c) = near.at(theta);
            fresh += usize::from(near.anchor[0] != before);
            let (s_ref, c_ref) = theta.sin_cos();
            assert!(
                (s - s_ref).abs() <= 4.0 * f64::EPSILON,
                "sin at {theta}: {s} vs {s_ref}"
            );
            assert!(
                (c - c_ref).abs() <= 4.0 * f64::EPSILON,
                "cos at {theta}: {c} vs {c_ref}"
            );
        }
        assert!(fresh < 2_000, "{fresh} fresh sin_cos of 20 000");
        assert!(near.at(f64::NAN).0.is_nan());
        assert_eq!(near.at(1.0), 1.0f64.sin_cos());
    }
}
