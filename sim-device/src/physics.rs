//! The rig's rigid-body physics: the truth the controller is tested against.
//!
//! Written from the Lagrangian of the paper's eqs. 5–6 in mass-matrix form,
//! `M(θ) q̈ = τ(V) − c(q, q̇) − G(θ) − D q̇` with `q = [θ, ψ]`, and deliberately
//! apart from the controller's `model` (different code, same physics), so that
//! each checks the other. Plain arrays: this crate does not share the
//! controller's linear-algebra types.

use serde::{Deserialize, Serialize};

/// The amplifier's output limit (V).
pub const MAX_VOLTAGE: f64 = 24.0;

/// The rig's true physical parameters. Defaults are the paper's Table 1.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigParams {
    /// Pitch inertia `I_p` (kg m²).
    pub i_p: f64,
    /// Yaw inertia `I_y` (kg m²).
    pub i_y: f64,
    /// Pivot to centre of mass (m).
    pub l_cm: f64,
    /// Body mass (kg).
    pub m: f64,
    /// Gravity (m/s²).
    pub g: f64,
    /// Actuator torque per volt: pitch from pitch voltage (N m/V).
    pub k_pp: f64,
    /// Yaw from yaw voltage (N m/V).
    pub k_yy: f64,
    /// Yaw from pitch voltage (N m/V).
    pub k_yp: f64,
    /// Pitch from yaw voltage (N m/V).
    pub k_py: f64,
    /// Pitch viscous friction (N m s/rad).
    pub d_vp: f64,
    /// Yaw viscous friction (N m s/rad).
    pub d_vy: f64,
}

impl Default for RigParams {
    fn default() -> Self {
        Self {
            i_p: 0.0219,
            i_y: 0.0219,
            l_cm: 0.00242,
            m: 1.15,
            g: 9.81,
            k_pp: 0.01144,
            k_yy: 0.01144,
            k_yp: 0.00950,
            k_py: 0.00980,
            d_vp: 0.0072,
            d_vy: 0.0085,
        }
    }
}

/// Generalised coordinates and velocities.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RigState {
    /// `[θ, ψ]` (rad).
    pub q: [f64; 2],
    /// `[θ̇, ψ̇]` (rad/s).
    pub q_dot: [f64; 2],
}

impl RigState {
    fn axpy(&self, h: f64, d: &Deriv) -> RigState {
        RigState {
            q: [self.q[0] + h * d.q_dot[0], self.q[1] + h * d.q_dot[1]],
            q_dot: [
                self.q_dot[0] + h * d.q_ddot[0],
                self.q_dot[1] + h * d.q_ddot[1],
            ],
        }
    }
}

struct Deriv {
    q_dot: [f64; 2],
    q_ddot: [f64; 2],
}

impl RigParams {
    /// Torques from the two rotor voltages: the 2×2 actuator matrix.
    fn torque(&self, v: [f64; 2]) -> [f64; 2] {
        [
            self.k_pp * v[0] + self.k_py * v[1],
            self.k_yp * v[0] + self.k_yy * v[1],
        ]
    }

    fn accelerations(&self, s: &RigState, tau: [f64; 2]) -> [f64; 2] {
        let theta = s.q[0];
        let [theta_dot, psi_dot] = s.q_dot;
        let body = self.m * self.l_cm * self.l_cm;
        let sin2 = (2.0 * theta).sin();
        // Diagonal mass matrix of K = ½ I_p θ̇² + ½ I_y ψ̇² + ½ m l² (θ̇² + ψ̇² sin²θ).
        let m_pitch = self.i_p + body;
        let m_yaw = self.i_y + body * theta.sin().powi(2);
        // Velocity-product terms: ∂K/∂θ in pitch, d/dt of the θ-dependent yaw inertia in yaw.
        let c_pitch = -0.5 * body * sin2 * psi_dot * psi_dot;
        let c_yaw = body * sin2 * theta_dot * psi_dot;
        let gravity = self.m * self.g * self.l_cm * theta.sin();
        [
            (tau[0] - c_pitch - gravity - self.d_vp * theta_dot) / m_pitch,
            (tau[1] - c_yaw - self.d_vy * psi_dot) / m_yaw,
        ]
    }

    fn deriv(&self, s: &RigState, tau: [f64; 2]) -> Deriv {
        Deriv {
            q_dot: s.q_dot,
            q_ddot: self.accelerations(s, tau),
        }
    }

    /// Advances `s` by `dt` with the voltages held, by classical Runge–Kutta.
    pub fn integrate(&self, s: &RigState, v: [f64; 2], dt: f64) -> RigState {
        let tau = self.torque(v);
        self.rk4(s, dt, |_| tau)
    }

    /// As [`RigParams::integrate`], plus a state-dependent torque `extra(state)` (N m,
    /// `[pitch, yaw]`) such as Coulomb friction, evaluated at every Runge–Kutta stage.
    pub fn integrate_with(
        &self,
        s: &RigState,
        v: [f64; 2],
        dt: f64,
        extra: impl Fn(&RigState) -> [f64; 2],
    ) -> RigState {
        let tau = self.torque(v);
        self.rk4(s, dt, |x| {
            let e = extra(x);
            [tau[0] + e[0], tau[1] + e[1]]
        })
    }

    fn rk4(&self, s: &RigState, dt: f64, tau: impl Fn(&RigState) -> [f64; 2]) -> RigState {
        let d1 = self.deriv(s, tau(s));
        let s2 = s.axpy(0.5 * dt, &d1);
        let d2 = self.deriv(&s2, tau(&s2));
        let s3 = s.axpy(0.5 * dt, &d2);
        let d3 = self.deriv(&s3, tau(&s3));
        let s4 = s.axpy(dt, &d3);
        let d4 = self.deriv(&s4, tau(&s4));
        let w = dt / 6.0;
        RigState {
            q: std::array::from_fn(|i| {
                s.q[i] + w * (d1.q_dot[i] + 2.0 * d2.q_dot[i] + 2.0 * d3.q_dot[i] + d4.q_dot[i])
            }),
            q_dot: std::array::from_fn(|i| {
                s.q_dot[i]
                    + w * (d1.q_ddot[i] + 2.0 * d2.q_ddot[i] + 2.0 * d3.q_ddot[i] + d4.q_ddot[i])
            }),
        }
    }
}

/// The rig: its parameters, its state and the voltages currently held.
#[derive(Clone, Debug)]
pub struct Rig {
    pub params: RigParams,
    pub state: RigState,
    voltage: [f64; 2],
}

impl Rig {
    pub fn new(params: RigParams) -> Self {
        Self {
            params,
            state: RigState::default(),
            voltage: [0.0; 2],
        }
    }

    /// Holds `[V_p, V_y]` until the next call, clamped to the amplifier's ±24 V
    /// (a non-finite request is treated as 0 V).
    pub fn set_voltage(&mut self, v: [f64; 2]) {
        self.voltage = v.map(|c| {
            if c.is_finite() {
                c.clamp(-MAX_VOLTAGE, MAX_VOLTAGE)
            } else {
                0.0
            }
        });
    }

    pub fn voltage(&self) -> [f64; 2] {
        self.voltage
    }

    /// Advances the physics by `dt` (s).
    pub fn step(&mut self, dt: f64) {
        self.state = self.params.integrate(&self.state, self.voltage, dt);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hangs_still_at_rest() {
        let mut rig = Rig::new(RigParams::default());
        for _ in 0..1000 {
            rig.step(1e-3);
        }
        assert_eq!(rig.state, RigState::default());
    }

    #[test]
    fn voltage_is_clamped_and_sanitised() {
        let mut rig = Rig::new(RigParams::default());
        rig.set_voltage([30.0, f64::NAN]);
        assert_eq!(rig.voltage(), [24.0, 0.0]);
    }

    #[test]
    fn pitch_swings_back_under_gravity_and_decays() {
        let mut rig = Rig::new(RigParams::default());
        rig.state.q[0] = 0.3;
        let mut min = f64::MAX;
        for _ in 0..5000 {
            rig.step(1e-3);
            min = min.min(rig.state.q[0]);
        }
        // Gravity brings it through zero, damping keeps it from reaching −0.3.
        assert!(min < 0.0 && min > -0.3, "min {min}");
    }

    #[test]
    fn energy_is_conserved_without_damping_or_input() {
        let p = RigParams {
            d_vp: 0.0,
            d_vy: 0.0,
            l_cm: 0.05,
            ..RigParams::default()
        };
        let energy = |s: &RigState| {
            let body = p.m * p.l_cm * p.l_cm;
            let [td, pd] = s.q_dot;
            0.5 * (p.i_p + body) * td * td + 0.5 * (p.i_y + body * s.q[0].sin().powi(2)) * pd * pd
                - p.m * p.g * p.l_cm * s.q[0].cos()
        };
        let mut s = RigState {
            q: [0.4, 0.0],
            q_dot: [0.5, 3.0],
        };
        let e0 = energy(&s);
        for _ in 0..10_000 {
            s = p.integrate(&s, [0.0, 0.0], 1e-3);
        }
        assert!(
            (energy(&s) - e0).abs() < 1e-9 * e0.abs().max(1.0),
            "drift {}",
            energy(&s) - e0
        );
    }
}
