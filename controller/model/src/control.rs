//! Exact input–output feedback linearization, eqs. 18–20, with the two guards a
//! real rig needs: a bounded inverse of a near-singular decoupling matrix, and
//! voltage saturation.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::model::{Input, Params, State};
use crate::reference::Setpoint;

/// The linear tracking gains of eqs. 19–20: `k1`, `k3` on the rate errors and
/// `k2`, `k4` on the position errors. Defaults are the paper's Section 4 values.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
    pub k4: f64,
    /// Each voltage is clamped to ±`v_max` (V); the AERO amplifier's limit is 24 V.
    pub v_max: f64,
    /// Below this conditioning of `B` (|det B| over the product of its row norms,
    /// i.e. the sine of the angle between the rows) the inverse is regularised.
    pub min_conditioning: f64,
    /// The motors' first-order time constant from commanded voltage to thrust as
    /// the loop assumes it (s; 0 = none, the paper's): the filter predicts with the
    /// voltage the motors deliver through this lag, not with the command.
    pub motor_lag_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            k1: 1.7,
            k2: 7.0,
            k3: 1.7,
            k4: 7.0,
            v_max: 24.0,
            min_conditioning: 0.02,
            motor_lag_s: 0.0,
        }
    }
}

impl ControlConfig {
    /// Checks the ranges that keep the loop meaningful; names the offending key.
    pub fn validate(&self) -> Result<(), String> {
        // k1–k4 are MAVLink parameters: their ranges live in the parameter table
        // (daemon::params), which checks them first; here only what the maths needs.
        for (name, v) in [
            ("k1", self.k1),
            ("k2", self.k2),
            ("k3", self.k3),
            ("k4", self.k4),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("controller.{name} = {v} must be finite and >= 0"));
            }
        }
        if !(self.v_max.is_finite() && self.v_max > 0.0 && self.v_max <= 24.0) {
            return Err(format!(
                "controller.v_max = {} is out of range (0, 24] V",
                self.v_max
            ));
        }
        if !(self.min_conditioning.is_finite() && (0.0..1.0).contains(&self.min_conditioning)) {
            return Err(format!(
                "controller.min_conditioning = {} is out of range [0, 1)",
                self.min_conditioning
            ));
        }
        if !(self.motor_lag_s.is_finite() && (0.0..=MAX_MOTOR_LAG_S).contains(&self.motor_lag_s)) {
            return Err(format!(
                "controller.motor_lag_s = {} is out of range [0, {MAX_MOTOR_LAG_S}] s",
                self.motor_lag_s
            ));
        }
        Ok(())
    }
}

/// The longest motor time constant `controller.motor_lag_s` accepts (s).
pub const MAX_MOTOR_LAG_S: f64 = 1.0;

/// What the law produced for one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlOutput {
    /// The voltages to apply, saturated.
    pub u: Input,
    /// The virtual input `v` of eqs. 19–20.
    pub v: Vector2<f64>,
    /// At least one voltage hit ±`v_max`.
    pub saturated: bool,
    /// The decoupling matrix was near-singular and its inverse was regularised.
    pub regularised: bool,
}

/// The virtual input of eqs. 19–20: `v = ÿ_d − k_rate ė − k_pos e`.
pub fn virtual_input(cfg: &ControlConfig, x: &State, r: &Setpoint) -> Vector2<f64> {
    let e = Vector2::new(x[0] - r.pos[0], x[2] - r.pos[1]);
    let e_dot = Vector2::new(x[1] - r.vel[0], x[3] - r.vel[1]);
    Vector2::new(
        r.acc[0] - cfg.k1 * e_dot[0] - cfg.k2 * e[0],
        r.acc[1] - cfg.k3 * e_dot[1] - cfg.k4 * e[1],
    )
}

/// The full law, eq. 18: `u = B(x)⁻¹ (v − A(x))`, evaluated with the model
/// `params` (whose `k_pp`, `k_yy` are the current estimates).
///
/// Never returns a non-finite voltage: a non-finite state or setpoint gives 0 V.
pub fn feedback_linearization(
    params: &Params,
    cfg: &ControlConfig,
    x: &State,
    r: &Setpoint,
) -> ControlOutput {
    feedback_linearization_with(params, [0.0; 2], cfg, x, r)
}

/// [`feedback_linearization`] with known extra torques `extra_torque` (N m,
/// `[pitch, yaw]`) added to the drift `A(x)` over their axis' inertia: the
/// identified Coulomb friction, which the law then cancels like the rest of the
/// drift.
pub fn feedback_linearization_with(
    params: &Params,
    extra_torque: [f64; 2],
    cfg: &ControlConfig,
    x: &State,
    r: &Setpoint,
) -> ControlOutput {
    let (s, c) = x[0].sin_cos();
    feedback_linearization_at(params, extra_torque, cfg, x, (s, c), r)
}

/// [`feedback_linearization_with`] with `(sin θ, cos θ)` of the state given.
pub fn feedback_linearization_at(
    params: &Params,
    extra_torque: [f64; 2],
    cfg: &ControlConfig,
    x: &State,
    (s, c): (f64, f64),
    r: &Setpoint,
) -> ControlOutput {
    let v = virtual_input(cfg, x, r);
    let (drift, b, [jp, jy]) = params.drift_and_decoupling_at(x, s, c);
    let extra = Vector2::new(extra_torque[0] / jp, extra_torque[1] / jy);
    let w = v - drift - extra;
    let (raw, regularised) = bounded_inverse_apply(&b, &w, cfg.min_conditioning);
    if !raw.iter().all(|c| c.is_finite()) {
        return ControlOutput {
            u: Input::zeros(),
            v,
            saturated: false,
            regularised: true,
        };
    }
    let u = raw.map(|c| c.clamp(-cfg.v_max, cfg.v_max));
    ControlOutput {
        u,
        v,
        saturated: u != raw,
        regularised,
    }
}

/// `B⁻¹ w`, or when `B`'s rows are nearly parallel the damped least-squares
/// solution `Bᵀ (B Bᵀ + μ I)⁻¹ w`, which stays bounded as `det B → 0`.
fn bounded_inverse_apply(
    b: &Matrix2<f64>,
    w: &Vector2<f64>,
    min_conditioning: f64,
) -> (Vector2<f64>, bool) {
    let det = b.determinant();
    let row_norms = b.row(0).norm() * b.row(1).norm();
    let conditioning = if row_norms > 0.0 {
        det.abs() / row_norms
    } else {
        0.0
    };
    if conditioning >= min_conditioning && det != 0.0 {
        // Closed-form 2×2 inverse: cheaper than a general solve on the hot path.
        let inv = Matrix2::new(b[(1, 1)], -b[(0, 1)], -b[(1, 0)], b[(0, 0)]) / det;
        return (inv * w, false);
    }
    let mu = (min_conditioning * b.norm_squared()).max(f64::MIN_POSITIVE.sqrt());
    let gram = b * b.transpose() + Matrix2::identity() * mu;
    match gram.try_inverse() {
        Some(g) => (b.transpose() * (g * w), true),
        None => (Vector2::zeros(), true),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setpoint() -> Setpoint {
        Setpoint {
            pos: Vector2::new(0.1, -0.3),
            vel: Vector2::new(0.05, 0.2),
            acc: Vector2::new(-0.4, 0.7),
        }
    }

    #[test]
    fn exact_model_makes_output_acceleration_equal_virtual_input() {
        let p = Params::default();
        // No saturation: the identity holds for the unclamped law.
        let cfg = ControlConfig {
            v_max: 1e9,
            ..ControlConfig::default()
        };
        for x in [
            State::new(0.02, 0.1, 0.5, -0.3),
            State::new(-0.5, -1.0, 2.0, 1.5),
            State::new(0.9, 0.4, -1.0, 0.0),
        ] {
            let out = feedback_linearization(&p, &cfg, &x, &setpoint());
            assert!(!out.saturated && !out.regularised, "{out:?}");
            let xdot = p.dynamics(&x, &out.u);
            assert!(
                (xdot[1] - out.v[0]).abs() < 1e-12,
                "θ̈ {} v1 {}",
                xdot[1],
                out.v[0]
            );
            assert!(
                (xdot[3] - out.v[1]).abs() < 1e-12,
                "ψ̈ {} v2 {}",
                xdot[3],
                out.v[1]
            );
        }
    }

    #[test]
    fn virtual_input_is_eq_19_20() {
        let cfg = ControlConfig::default();
        let x = State::new(0.2, 0.1, -0.1, 0.4);
        let r = setpoint();
        let v = virtual_input(&cfg, &x, &r);
        assert!((v[0] - (-0.4 - 1.7 * (0.1 - 0.05) - 7.0 * (0.2 - 0.1))).abs() < 1e-15);
        assert!((v[1] - (0.7 - 1.7 * (0.4 - 0.2) - 7.0 * (-0.1 + 0.3))).abs() < 1e-15);
    }

    #[test]
    fn near_singular_gains_stay_bounded() {
        let cfg = ControlConfig::default();
        // k_pp k_yy = k_py k_yp exactly: B is singular.
        let k = (0.0098f64 * 0.0095).sqrt();
        let p = Params {
            k_pp: k,
            k_yy: k,
            ..Params::default()
        };
        let x = State::new(0.3, 0.0, 0.0, 0.0);
        let out = feedback_linearization(&p, &cfg, &x, &setpoint());
        assert!(out.regularised);
        assert!(out.u.iter().all(|c| c.is_finite() && c.abs() <= cfg.v_max));
        // And just off singular, the naive inverse would ask for thousands of volts.
        let p = Params {
            k_pp: k * 1.0001,
            ..p
        };
        let naive = p.decoupling_matrix(x[0]).try_inverse().unwrap()
            * (virtual_input(&cfg, &x, &setpoint()) - p.drift(&x));
        assert!(naive.amax() > 100.0, "{naive}");
        let out = feedback_linearization(&p, &cfg, &x, &setpoint());
        assert!(out.regularised && out.u.amax() <= cfg.v_max);
    }

    #[test]
    fn saturates_and_survives_garbage() {
        let cfg = ControlConfig {
            v_max: 5.0,
            ..ControlConfig::default()
        };
        let p = Params::default();
        let far = Setpoint {
            pos: Vector2::new(1.0, 3.0),
            ..setpoint()
        };
        let out = feedback_linearization(&p, &cfg, &State::zeros(), &far);
        assert!(out.saturated);
        assert!(out.u.amax() <= 5.0);
        let out = feedback_linearization(&p, &cfg, &State::new(f64::NAN, 0.0, 0.0, 0.0), &far);
        assert_eq!(out.u, Input::zeros());
        let zero_gain = Params {
            k_pp: 0.0,
            k_yy: 0.0,
            k_py: 0.0,
            k_yp: 0.0,
            ..p
        };
        let out = feedback_linearization(&zero_gain, &cfg, &State::zeros(), &far);
        assert!(out.u.iter().all(|c| c.is_finite()));
    }

    #[test]
    fn validate_names_key_and_range() {
        let err = ControlConfig {
            v_max: 30.0,
            ..ControlConfig::default()
        }
        .validate()
        .unwrap_err();
        assert!(err.contains("v_max") && err.contains("(0, 24]"), "{err}");
        for lag in [-0.01, f64::NAN, 2.0] {
            let err = ControlConfig {
                motor_lag_s: lag,
                ..ControlConfig::default()
            }
            .validate()
            .unwrap_err();
            assert!(err.contains("controller.motor_lag_s"), "{err}");
        }
    }
}
