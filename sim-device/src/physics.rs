//! The rig's rigid-body physics: the truth the controller is tested against.
//!
//! Written from the Lagrangian of the paper's eqs. 5–6 in mass-matrix form,
//! `M(θ) q̈ = τ(V) − c(q, q̇) − G(θ) − D q̇` with `q = [θ, ψ]`, and deliberately
//! apart from the controller's `model` (different code, same physics), so that
//! each checks the other. The parameters are the one [`Params`] struct of
//! `aero-model` (the simulated truth, `[rig.truth]`); the physics is written here,
//! on plain arrays, not with the design model's linear-algebra types.

pub use aero_model::Params;

/// The amplifier's output limit (V).
pub const MAX_VOLTAGE: f64 = 24.0;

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

/// Torques from the two rotor voltages: the 2×2 actuator matrix.
fn torque(p: &Params, v: [f64; 2]) -> [f64; 2] {
    [p.k_pp * v[0] + p.k_py * v[1], p.k_yp * v[0] + p.k_yy * v[1]]
}

fn accelerations(p: &Params, s: &RigState, tau: [f64; 2]) -> [f64; 2] {
    let theta = s.q[0];
    let [theta_dot, psi_dot] = s.q_dot;
    let body = p.m * p.l_cm * p.l_cm;
    // One sin/cos of θ per stage: sin 2θ = 2 sin θ cos θ.
    let (sin, cos) = theta.sin_cos();
    let sin2 = 2.0 * sin * cos;
    // Diagonal mass matrix of K = ½ I_p θ̇² + ½ I_y ψ̇² + ½ m l² (θ̇² + ψ̇² sin²θ).
    let m_pitch = p.i_p + body;
    let m_yaw = p.i_y + body * (sin * sin);
    // Velocity-product terms: ∂K/∂θ in pitch, d/dt of the θ-dependent yaw inertia in yaw.
    let c_pitch = -0.5 * body * sin2 * psi_dot * psi_dot;
    let c_yaw = body * sin2 * theta_dot * psi_dot;
    let gravity = p.m * p.g * p.l_cm * sin;
    [
        (tau[0] - c_pitch - gravity - p.d_vp * theta_dot) / m_pitch,
        (tau[1] - c_yaw - p.d_vy * psi_dot) / m_yaw,
    ]
}

fn deriv(p: &Params, s: &RigState, tau: [f64; 2]) -> Deriv {
    Deriv {
        q_dot: s.q_dot,
        q_ddot: accelerations(p, s, tau),
    }
}

/// Advances `s` by `dt` with the voltages held, by classical Runge–Kutta.
pub fn integrate(p: &Params, s: &RigState, v: [f64; 2], dt: f64) -> RigState {
    let tau = torque(p, v);
    rk4(p, s, dt, |_| tau)
}

/// As [`Params::integrate`], plus a state-dependent torque `extra(state)` (N m,
/// `[pitch, yaw]`) such as Coulomb friction, evaluated at every Runge–Kutta stage.
pub fn integrate_with(
    p: &Params,
    s: &RigState,
    v: [f64; 2],
    dt: f64,
    extra: impl Fn(&RigState) -> [f64; 2],
) -> RigState {
    let tau = torque(p, v);
    rk4(p, s, dt, |x| {
        let e = extra(x);
        [tau[0] + e[0], tau[1] + e[1]]
    })
}

fn rk4(p: &Params, s: &RigState, dt: f64, tau: impl Fn(&RigState) -> [f64; 2]) -> RigState {
    let d1 = deriv(p, s, tau(s));
    let s2 = s.axpy(0.5 * dt, &d1);
    let d2 = deriv(p, &s2, tau(&s2));
    let s3 = s.axpy(0.5 * dt, &d2);
    let d3 = deriv(p, &s3, tau(&s3));
    let s4 = s.axpy(dt, &d3);
    let d4 = deriv(p, &s4, tau(&s4));
    let w = dt / 6.0;
    RigState {
        q: std::array::from_fn(|i| {
            s.q[i] + w * (d1.q_dot[i] + 2.0 * d2.q_dot[i] + 2.0 * d3.q_dot[i] + d4.q_dot[i])
        }),
        q_dot: std::array::from_fn(|i| {
            s.q_dot[i] + w * (d1.q_ddot[i] + 2.0 * d2.q_ddot[i] + 2.0 * d3.q_ddot[i] + d4.q_ddot[i])
        }),
    }
}

/// The rig: its parameters, its state and the voltages currently held.
#[derive(Clone, Debug)]
pub struct Rig {
    pub params: Params,
    pub state: RigState,
    voltage: [f64; 2],
}

impl Rig {
    pub fn new(params: Params) -> Self {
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
        self.state = integrate(&self.params, &self.state, self.voltage, dt);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hangs_still_at_rest() {
        let mut rig = Rig::new(Params::default());
        for _ in 0..1000 {
            rig.step(1e-3);
        }
        assert_eq!(rig.state, RigState::default());
    }

    #[test]
    fn voltage_is_clamped_and_sanitised() {
        let mut rig = Rig::new(Params::default());
        rig.set_voltage([30.0, f64::NAN]);
        assert_eq!(rig.voltage(), [24.0, 0.0]);
    }

    #[test]
    fn pitch_swings_back_under_gravity_and_decays() {
        let mut rig = Rig::new(Params::default());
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
        let p = Params {
            d_vp: 0.0,
            d_vy: 0.0,
            l_cm: 0.05,
            ..Params::default()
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
            s = integrate(&p, &s, [0.0, 0.0], 1e-3);
        }
        assert!(
            (energy(&s) - e0).abs() < 1e-9 * e0.abs().max(1.0),
            "drift {}",
            energy(&s) - e0
        );
    }
}
