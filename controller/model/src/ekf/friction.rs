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

/// Where [`smooth_sign`]'s rational form reaches 1: it is clamped from here on.
const SMOOTH_SIGN_CLAMP: f64 = 6.3;

/// `tanh(a)`, the friction's smooth sign, as the [9/8] Padé approximant of
/// `tanh` (Lambert's continued fraction cut after nine terms) clamped to ±1:
/// `a (P(a²) / Q(a²))`, one division and no transcendental function. Odd,
/// monotone, within **7e-6** of `tanh` everywhere (the largest error is where the
/// form reaches 1, at |a| ≈ 6.30; below |a| = 3 it is under 1e-9), exactly ±1 for
/// |a| ≥ 6.3, NaN for NaN. The filter, the FL law and `aero identify` all read it,
/// so they share one shape; the simulated rig's own friction is a clamped ramp.
#[inline]
pub fn smooth_sign(a: f64) -> f64 {
    smooth_sign_parts(a).0
}

/// [`smooth_sign`] and its derivative `d/da` (of the rational form itself, so that
/// the filter's Jacobian is that of the model it predicts with; 0 where clamped).
#[inline]
pub fn smooth_sign_and_slope(a: f64) -> (f64, f64) {
    let (s, p, dp, dq, y, inv_q) = smooth_sign_parts(a);
    if s.abs() >= 1.0 {
        return (s, 0.0);
    }
    // s = a P/Q with y = a²: ds/da = (P + 2y P')/Q − 2y P Q'/Q².
    let slope = ((p + 2.0 * y * dp) - 2.0 * y * p * dq * inv_q) * inv_q;
    (s, slope)
}

/// The [9/8] Padé form and what its derivative reuses:
/// `(s, P, P'(y), Q'(y), y, 1/Q)`.
#[inline(always)]
fn smooth_sign_parts(a: f64) -> (f64, f64, f64, f64, f64, f64) {
    // Coefficients of P and Q (in y = a²) over 34459425 = 1·3·5·…·17 / 1: exact
    // in binary to well under an ulp of the result.
    const P1: f64 = 4_729_725.0 / 34_459_425.0;
    const P2: f64 = 135_135.0 / 34_459_425.0;
    const P3: f64 = 990.0 / 34_459_425.0;
    const P4: f64 = 1.0 / 34_459_425.0;
    const Q1: f64 = 16_216_200.0 / 34_459_425.0;
    const Q2: f64 = 945_945.0 / 34_459_425.0;
    const Q3: f64 = 13_860.0 / 34_459_425.0;
    const Q4: f64 = 45.0 / 34_459_425.0;
    let x = a.clamp(-SMOOTH_SIGN_CLAMP, SMOOTH_SIGN_CLAMP);
    let y = x * x;
    let p = 1.0 + y * (P1 + y * (P2 + y * (P3 + y * P4)));
    let q = 1.0 + y * (Q1 + y * (Q2 + y * (Q3 + y * Q4)));
    let inv_q = 1.0 / q;
    let s = (x * p * inv_q).clamp(-1.0, 1.0);
    let dp = P1 + y * (2.0 * P2 + y * (3.0 * P3 + y * (4.0 * P4)));
    let dq = Q1 + y * (2.0 * Q2 + y * (3.0 * Q3 + y * (4.0 * Q4)));
    (s, p, dp, dq, y, inv_q)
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
        let (s0, d0) = smooth_sign_and_slope(x[1] * inv_eps);
        let (s1, d1) = smooth_sign_and_slope(x[3] * inv_eps);
        FrictionAt {
            torque: [-self.torque[0] * s0, -self.torque[1] * s1],
            sign: [s0, s1],
            d_rate: [
                -self.torque[0] * d0 * inv_eps,
                -self.torque[1] * d1 * inv_eps,
            ],
        }
    }
}

/// Friction at one state.
#[derive(Clone, Copy, Debug)]
pub(super) struct FrictionAt {
    /// `[τ_p, τ_y]`.
    pub(super) torque: [f64; 2],
    /// The smooth signs of `θ̇/ε`, `ψ̇/ε`.
    pub(super) sign: [f64; 2],
    /// `∂τ_p/∂θ̇`, `∂τ_y/∂ψ̇`.
    pub(super) d_rate: [f64; 2],
}

#[cfg(test)]
mod tests {
    use super::{smooth_sign, smooth_sign_and_slope};

    /// Every `step` from −`to` to `to`.
    fn grid(to: f64, step: f64) -> impl Iterator<Item = f64> {
        let n = (to / step) as i64;
        (-n..=n).map(move |i| i as f64 * step)
    }

    #[test]
    fn the_smooth_sign_is_within_its_bound_of_tanh() {
        let mut worst: f64 = 0.0;
        for a in grid(40.0, 1.0 / 4096.0) {
            let e = (smooth_sign(a) - a.tanh()).abs();
            worst = worst.max(e);
            if a.abs() <= 3.0 {
                assert!(e < 1e-9, "at {a}: {e:e}");
            }
        }
        assert!(worst < 7e-6, "worst error {worst:e}");
        // Not a looser bound than it needs: the rational form is what it says.
        assert!(worst > 6e-6, "worst error {worst:e}");
    }

    #[test]
    fn the_smooth_sign_is_odd_monotone_and_bounded() {
        let mut last = -1.0;
        for a in grid(10.0, 1.0 / 1024.0) {
            let s = smooth_sign(a);
            assert_eq!(s, -smooth_sign(-a), "odd at {a}");
            assert!(s >= last && s.abs() <= 1.0, "at {a}: {s} after {last}");
            last = s;
        }
        for a in [6.3, 7.0, 1e300, f64::INFINITY] {
            assert_eq!(smooth_sign(a), 1.0);
            assert_eq!(smooth_sign(-a), -1.0);
            assert_eq!(smooth_sign_and_slope(a).1, 0.0);
        }
        assert_eq!(smooth_sign(0.0), 0.0);
        assert!(smooth_sign(f64::NAN).is_nan());
    }

    #[test]
    fn the_slope_is_the_smooth_signs_own_derivative() {
        let h = 1e-6;
        for a in grid(6.2, 1.0 / 64.0) {
            let (_, slope) = smooth_sign_and_slope(a);
            let fd = (smooth_sign(a + h) - smooth_sign(a - h)) / (2.0 * h);
            assert!((slope - fd).abs() < 1e-8, "at {a}: {slope} against {fd}");
        }
    }
}
