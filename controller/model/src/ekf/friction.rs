//! Coulomb friction with a smooth sign, as the filter models it (`ekf.friction`).

use crate::model::State;

/// Coulomb friction with a smooth sign: torque `−f tanh(ω/ε)` on each axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Friction {
    /// `[f_p, f_y]` (N m).
    pub torque: [f64; 2],
    /// ε (rad/s).
    pub epsilon: f64,
}

impl Friction {
    /// `[pitch, yaw]` friction torques at `x`.
    pub fn torques(&self, x: &State) -> [f64; 2] {
        [
            -self.torque[0] * (x[1] / self.epsilon).tanh(),
            -self.torque[1] * (x[3] / self.epsilon).tanh(),
        ]
    }

    /// The torques at `x` with their smooth signs and rate derivatives, from
    /// one `tanh` per axis.
    pub(super) fn at(&self, x: &State) -> FrictionAt {
        let inv_eps = 1.0 / self.epsilon;
        let sign = [(x[1] * inv_eps).tanh(), (x[3] * inv_eps).tanh()];
        FrictionAt {
            torque: [-self.torque[0] * sign[0], -self.torque[1] * sign[1]],
            sign,
            d_rate: [
                -self.torque[0] * (1.0 - sign[0] * sign[0]) * inv_eps,
                -self.torque[1] * (1.0 - sign[1] * sign[1]) * inv_eps,
            ],
        }
    }
}

/// Friction at one state.
#[derive(Clone, Copy, Debug)]
pub(super) struct FrictionAt {
    /// `[τ_p, τ_y]`.
    pub(super) torque: [f64; 2],
    /// `tanh(θ̇/ε)`, `tanh(ψ̇/ε)`.
    pub(super) sign: [f64; 2],
    /// `∂τ_p/∂θ̇`, `∂τ_y/∂ψ̇`.
    pub(super) d_rate: [f64; 2],
}
