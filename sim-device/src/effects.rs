//! What a real rig adds to the rigid body of eqs. 7–8 and the paper leaves out: motor
//! lag, Coulomb friction and the pitch stops. Each is optional and off by default, and
//! with all of them off [`Plant::step`] is exactly [`Rig::step`], so the controller's
//! model and the truth still agree to round-off.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::physics::{Rig, RigParams};

/// Motor time constant from the AERO 2 manual's motor data: `J·Rm/(kt·km)` with
/// J = 4e-6 kg m², Rm = 8.4 Ω, kt = km = 0.042 (≈ 19 ms).
pub const DEFAULT_MOTOR_TAU_S: f64 = 4e-6 * 8.4 / (0.042 * 0.042);

/// Coulomb friction torque on each axis when none is given (N m): about 0.13 V worth
/// of the paper's `k_pp`, small enough that the paper's manoeuvres still work.
pub const DEFAULT_COULOMB_NM: f64 = 0.0015;

/// Below this speed (rad/s) Coulomb friction ramps linearly through zero instead of
/// switching sign, so that RK4 does not chatter around standstill.
pub const FRICTION_SMOOTHING_RAD_S: f64 = 0.005;

/// The AERO's pitch stops.
pub const DEFAULT_PITCH_LIMIT_RAD: f64 = 60.0 * PI / 180.0;

/// The optional physics and sensor effects. `Effects::default()` has all of them off.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Effects {
    /// First-order lag from commanded voltage to thrust.
    pub motor_lag: Option<MotorLag>,
    /// Coulomb friction on both axes.
    pub friction: Option<CoulombFriction>,
    /// Mechanical stops on the pitch axis.
    pub stops: Option<PitchStops>,
    /// Report angles at the encoders' real resolution (`DeviceConfig::*_counts_per_rev`).
    /// Off, the device advertises and reports [`crate::sensors::FINE_COUNTS_PER_REV`], so
    /// the host sees the angle to a few µrad.
    pub quantize: bool,
    /// A body gyro; off, samples carry no gyro readings.
    pub gyro: Option<GyroModel>,
    /// Standard deviation of white Gaussian noise added to both angles (rad); 0 = none.
    pub angle_noise_std: f64,
}

/// First-order motor/thrust lag.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotorLag {
    /// Time constant (s).
    pub tau_s: f64,
}

impl Default for MotorLag {
    fn default() -> Self {
        MotorLag {
            tau_s: DEFAULT_MOTOR_TAU_S,
        }
    }
}

/// Coulomb (dry) friction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoulombFriction {
    /// Friction torque magnitude `[pitch, yaw]` (N m).
    pub torque_nm: [f64; 2],
}

impl Default for CoulombFriction {
    fn default() -> Self {
        CoulombFriction {
            torque_nm: [DEFAULT_COULOMB_NM; 2],
        }
    }
}

/// Pitch stops at ±`limit_rad`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PitchStops {
    /// Stop angle (rad), symmetric.
    pub limit_rad: f64,
    /// Fraction of the impact speed the beam bounces back with: 0 inelastic, 1 elastic.
    pub restitution: f64,
}

impl Default for PitchStops {
    fn default() -> Self {
        PitchStops {
            limit_rad: DEFAULT_PITCH_LIMIT_RAD,
            restitution: 0.0,
        }
    }
}

/// Body gyro: each axis reads the true rate plus a constant bias plus white noise.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GyroModel {
    /// Noise standard deviation per axis (rad/s).
    pub noise_std: f64,
    /// Bias `[x, y, z]` (rad/s).
    pub bias: [f64; 3],
}

impl Default for GyroModel {
    fn default() -> Self {
        // Of the order of a MEMS gyro's turn-on bias and noise at 1 kHz.
        GyroModel {
            noise_std: 0.003,
            bias: [0.004, -0.006, 0.005],
        }
    }
}

/// What is wrong with an [`Effects`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("effect `{field}` {reason}")]
pub struct EffectsError {
    /// The field, as in the TOML / the flag.
    pub field: &'static str,
    /// What it must be.
    pub reason: &'static str,
}

impl Effects {
    /// Checks that every number is usable; the simulator never runs on NaN or a
    /// negative time constant.
    pub fn validate(&self) -> Result<(), EffectsError> {
        let err = |field, reason| Err(EffectsError { field, reason });
        if let Some(lag) = self.motor_lag
            && !(lag.tau_s.is_finite() && lag.tau_s > 0.0)
        {
            return err("motor_lag.tau_s", "must be a positive number of seconds");
        }
        if let Some(f) = self.friction
            && !f.torque_nm.iter().all(|t| t.is_finite() && *t >= 0.0)
        {
            return err("friction.torque_nm", "must be finite and ≥ 0");
        }
        if let Some(s) = self.stops {
            if !(s.limit_rad.is_finite() && s.limit_rad > 0.0 && s.limit_rad < PI) {
                return err("stops.limit_rad", "must be between 0 and π");
            }
            if !(0.0..=1.0).contains(&s.restitution) {
                return err("stops.restitution", "must be between 0 and 1");
            }
        }
        if let Some(g) = self.gyro
            && !(g.noise_std.is_finite()
                && g.noise_std >= 0.0
                && g.bias.iter().all(|b| b.is_finite()))
        {
            return err("gyro", "noise and bias must be finite, noise ≥ 0");
        }
        if !(self.angle_noise_std.is_finite() && self.angle_noise_std >= 0.0) {
            return err("angle_noise_std", "must be finite and ≥ 0");
        }
        Ok(())
    }
}

/// The rig with its effects: what the simulated device actually moves.
#[derive(Clone, Debug)]
pub struct Plant {
    /// The rigid body; its `voltage()` is the commanded (held) voltage.
    pub rig: Rig,
    effects: Effects,
    /// Voltage the motors effectively deliver (the lag's state).
    effective: [f64; 2],
}

impl Plant {
    /// A plant at rest, motors off.
    pub fn new(params: RigParams, effects: Effects) -> Self {
        Plant {
            rig: Rig::new(params),
            effects,
            effective: [0.0; 2],
        }
    }

    /// Holds `[V_p, V_y]` (zero-order hold, clamped to ±24 V, NaN → 0).
    pub fn set_voltage(&mut self, v: [f64; 2]) {
        self.rig.set_voltage(v);
    }

    /// The voltage the motors deliver now (equals the held voltage without motor lag).
    pub fn effective_voltage(&self) -> [f64; 2] {
        match self.effects.motor_lag {
            Some(_) => self.effective,
            None => self.rig.voltage(),
        }
    }

    /// Advances by `dt` (s).
    pub fn step(&mut self, dt: f64) {
        if self.effects.motor_lag.is_none() && self.effects.friction.is_none() {
            self.rig.step(dt);
        } else {
            let held = self.rig.voltage();
            let applied = match self.effects.motor_lag {
                Some(lag) => {
                    // Exact over the step for a held input: the lag's state decays
                    // towards `held`; the rigid body gets the step's mean voltage.
                    let decay = (-dt / lag.tau_s).exp();
                    let mean_weight = lag.tau_s / dt * (1.0 - decay);
                    let start = self.effective;
                    self.effective =
                        std::array::from_fn(|i| held[i] + (start[i] - held[i]) * decay);
                    std::array::from_fn(|i| held[i] + (start[i] - held[i]) * mean_weight)
                }
                None => held,
            };
            let friction = self.effects.friction.map(|f| f.torque_nm);
            let params = self.rig.params;
            self.rig.state = params.integrate_with(&self.rig.state, applied, dt, |s| {
                friction.map_or([0.0; 2], |f| {
                    std::array::from_fn(|i| {
                        -f[i] * (s.q_dot[i] / FRICTION_SMOOTHING_RAD_S).clamp(-1.0, 1.0)
                    })
                })
            });
        }
        if let Some(stops) = self.effects.stops {
            let s = &mut self.rig.state;
            let limit = stops.limit_rad;
            if s.q[0].abs() > limit {
                s.q[0] = limit.copysign(s.q[0]);
                // Only an outward velocity is reversed: the stop pushes, it never pulls.
                if s.q_dot[0] * s.q[0] > 0.0 {
                    s.q_dot[0] *= -stops.restitution;
                }
            }
        }
    }

    /// Whether the beam is at (within `tolerance_rad` of) a pitch stop. Always false
    /// without stops.
    pub fn at_pitch_stop(&self, tolerance_rad: f64) -> bool {
        self.effects
            .stops
            .is_some_and(|s| self.rig.state.q[0].abs() >= s.limit_rad - tolerance_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(effects: Effects, v: [f64; 2], steps: usize) -> Plant {
        let mut p = Plant::new(RigParams::default(), effects);
        p.set_voltage(v);
        for _ in 0..steps {
            p.step(1e-3);
        }
        p
    }

    #[test]
    fn no_effects_is_exactly_the_rig() {
        let mut rig = Rig::new(RigParams::default());
        rig.set_voltage([3.0, -2.0]);
        for _ in 0..500 {
            rig.step(1e-3);
        }
        let p = run(Effects::default(), [3.0, -2.0], 500);
        assert_eq!(p.rig.state, rig.state);
    }

    #[test]
    fn default_motor_time_constant_is_about_19_ms() {
        assert!((DEFAULT_MOTOR_TAU_S - 0.019).abs() < 0.001);
    }

    #[test]
    fn motor_lag_reaches_63_percent_after_one_time_constant() {
        let effects = Effects {
            motor_lag: Some(MotorLag { tau_s: 0.02 }),
            ..Effects::default()
        };
        let p = run(effects, [10.0, 0.0], 20);
        let frac = p.effective_voltage()[0] / 10.0;
        assert!((frac - (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{frac}");
        // And the body lags the lag-free one.
        let free = run(Effects::default(), [10.0, 0.0], 20);
        assert!(p.rig.state.q_dot[0] < 0.7 * free.rig.state.q_dot[0]);
    }

    #[test]
    fn coulomb_friction_holds_the_yaw_against_a_small_torque() {
        // 0.1 V of yaw gives ~1.1e-3 N m, below the 1.5e-3 N m of friction: the beam
        // barely creeps (the smoothing band allows a tiny speed), without friction it spins.
        let effects = Effects {
            friction: Some(CoulombFriction::default()),
            ..Effects::default()
        };
        let stuck = run(effects, [0.0, 0.1], 2000);
        let free = run(Effects::default(), [0.0, 0.1], 2000);
        assert!(stuck.rig.state.q_dot[1].abs() < FRICTION_SMOOTHING_RAD_S);
        assert!(free.rig.state.q_dot[1] > 10.0 * FRICTION_SMOOTHING_RAD_S);
    }

    #[test]
    fn pitch_stops_hold_the_beam_inelastically() {
        let effects = Effects {
            stops: Some(PitchStops::default()),
            ..Effects::default()
        };
        let p = run(effects, [24.0, 0.0], 3000);
        assert_eq!(p.rig.state.q[0], DEFAULT_PITCH_LIMIT_RAD);
        assert_eq!(p.rig.state.q_dot[0], 0.0);
        assert!(p.at_pitch_stop(1e-3));
        let free = run(Effects::default(), [24.0, 0.0], 3000);
        assert!(free.rig.state.q[0] > 2.0 * DEFAULT_PITCH_LIMIT_RAD);
        assert!(!free.at_pitch_stop(1e-3));
    }

    #[test]
    fn restitution_bounces_back() {
        let effects = Effects {
            stops: Some(PitchStops {
                restitution: 0.5,
                ..PitchStops::default()
            }),
            ..Effects::default()
        };
        let mut p = Plant::new(RigParams::default(), effects);
        p.rig.state.q = [1.046, 0.0];
        p.rig.state.q_dot = [2.0, 0.0];
        p.step(1e-3);
        assert_eq!(p.rig.state.q[0], DEFAULT_PITCH_LIMIT_RAD);
        assert!(p.rig.state.q_dot[0] < -0.9 && p.rig.state.q_dot[0] > -1.1);
    }

    #[test]
    fn bad_numbers_are_refused() {
        let bad = Effects {
            motor_lag: Some(MotorLag { tau_s: f64::NAN }),
            ..Effects::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "motor_lag.tau_s");
        let bad = Effects {
            angle_noise_std: -1.0,
            ..Effects::default()
        };
        assert!(bad.validate().is_err());
        assert!(Effects::default().validate().is_ok());
    }
}
