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

/// `tanh(a)`, the friction's smooth sign, without evaluating `tanh` where it is ±1
/// to the last bit (|a| ≥ 22, the libm's own cut-off): bit for bit the same
/// numbers. It pays where the rig moves fast (`aero identify`'s excitation); a
/// sweep's runs sit mostly inside ±22 ε, where `tanh` is still evaluated
/// (docs/benchmarks.md, "Where a sample's time goes").
#[inline]
pub fn smooth_sign(a: f64) -> f64 {
    if a.abs() >= 22.0 {
        a.signum()
    } else {
        a.tanh()
    }
}

impl Friction {
    /// `[pitch, yaw]` friction torques at `x`.
    pub fn torques(&self, x: &State) -> [f64; 2] {
        [
            -self.torque[0] * smooth_sign(x[1] / self.epsilon),
            -self.torque[1] * smooth_sign(x[3] / self.epsilon),
        ]
    }

    /// The torques at `x` with their smooth signs and rate derivatives, from
    /// one smooth sign per axis.
    pub(super) fn at(&self, x: &State) -> FrictionAt {
        let inv_eps = 1.0 / self.epsilon;
        let sign = [smooth_sign(x[1] * inv_eps), smooth_sign(x[3] * inv_eps)];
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

#[cfg(test)]
mod tests {
    use super::smooth_sign;

    #[test]
    fn the_smooth_sign_is_tanh_bit_for_bit() {
        let mut a = -40.0;
        while a <= 40.0 {
            assert_eq!(smooth_sign(a).to_bits(), a.tanh().to_bits(), "at {a}");
            a += 1.0 / 64.0;
        }
        for a in [22.0, -22.0, 21.999_999_999, 1e300, f64::INFINITY, -0.0] {
            assert_eq!(smooth_sign(a).to_bits(), a.tanh().to_bits(), "at {a}");
        }
        assert!(smooth_sign(f64::NAN).is_nan());
    }
}
