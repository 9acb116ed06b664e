//! What a real rig adds to the rigid body of eqs. 7–8 and the paper leaves out: motor
//! lag, Coulomb friction and the pitch stops. Each is optional and off by default, and
//! with all of them off [`Plant::step`] is exactly [`Rig::step`], so the controller's
//! model and the truth still agree to round-off.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::check::{RigConfigError, check_range};
use crate::physics::{self, Params, Rig};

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
pub const PITCH_LIMIT_RAD: f64 = 60.0 * PI / 180.0;

/// `[rig.effects]`: the optional physics and sensor effects, all off by default. A
/// zero time constant or torque means the effect is off.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Effects {
    /// First-order lag from commanded voltage to thrust: its time constant (s); 0 = off.
    /// [`DEFAULT_MOTOR_TAU_S`] is the AERO 2's.
    pub motor_lag_s: f64,
    /// Coulomb friction torque on both axes (N m); 0 = off. [`DEFAULT_COULOMB_NM`] is a
    /// plausible value.
    pub friction_nm: f64,
    /// Mechanical stops at ±60° pitch.
    pub pitch_stops: bool,
    /// Fraction of the impact speed the beam bounces back from a stop with (0–1).
    pub restitution: f64,
    /// Report angles at the encoders' real resolution ([`Effects::pitch_cpr`],
    /// [`Effects::yaw_cpr`]). Off, the device advertises and reports
    /// [`crate::sensors::FINE_COUNTS_PER_REV`], so the host sees the angle to a few µrad.
    pub quantize: bool,
    /// Pitch encoder counts per revolution when quantizing; absent = the rig's default
    /// for its link ([`DEFAULT_PITCH_CPR`] on the rig protocol).
    pub pitch_cpr: Option<u32>,
    /// Yaw encoder counts per revolution when quantizing; absent = [`DEFAULT_YAW_CPR`].
    pub yaw_cpr: Option<u32>,
    /// A body gyro (with a constant turn-on bias, [`GYRO_BIAS`]); off, samples carry no
    /// gyro readings.
    pub gyro: bool,
    /// Gyro white-noise standard deviation per axis (rad/s).
    pub gyro_noise_std: f64,
    /// Standard deviation of white Gaussian noise added to both angles (rad); 0 = none.
    pub angle_noise_std: f64,
}

/// The AERO 2's pitch encoder (counts per revolution).
pub const DEFAULT_PITCH_CPR: u32 = 2880;
/// The AERO's yaw encoder (counts per revolution).
pub const DEFAULT_YAW_CPR: u32 = 4096;
/// The gyro's turn-on bias `[x, y, z]` (rad/s): of the order of a MEMS gyro's.
pub const GYRO_BIAS: [f64; 3] = [0.004, -0.006, 0.005];
/// Gyro noise when none is given (rad/s): a MEMS gyro's at 1 kHz.
pub const DEFAULT_GYRO_NOISE_STD: f64 = 0.003;

impl Default for Effects {
    fn default() -> Self {
        Effects {
            motor_lag_s: 0.0,
            friction_nm: 0.0,
            pitch_stops: false,
            restitution: 0.0,
            quantize: false,
            pitch_cpr: None,
            yaw_cpr: None,
            gyro: false,
            gyro_noise_std: DEFAULT_GYRO_NOISE_STD,
            angle_noise_std: 0.0,
        }
    }
}

impl Effects {
    /// Checks that every number is usable; the simulator never runs on NaN or a
    /// negative time constant.
    pub fn validate(&self) -> Result<(), RigConfigError> {
        check_range("effects.motor_lag_s", self.motor_lag_s, 0.0, 10.0, " s")?;
        check_range("effects.friction_nm", self.friction_nm, 0.0, 10.0, " N m")?;
        check_range("effects.restitution", self.restitution, 0.0, 1.0, "")?;
        check_range(
            "effects.gyro_noise_std",
            self.gyro_noise_std,
            0.0,
            100.0,
            " rad/s",
        )?;
        check_range(
            "effects.angle_noise_std",
            self.angle_noise_std,
            0.0,
            1.0,
            " rad",
        )?;
        for (key, cpr) in [
            ("effects.pitch_cpr", self.pitch_cpr),
            ("effects.yaw_cpr", self.yaw_cpr),
        ] {
            if let Some(c) = cpr
                && !(4..=1 << 24).contains(&c)
            {
                return Err(RigConfigError::new(
                    key,
                    c,
                    "is out of range [4, 16777216] counts/rev",
                ));
            }
        }
        Ok(())
    }

    /// `[pitch, yaw]` encoder resolution when quantizing, with `defaults` for the
    /// ones not given.
    pub fn counts_per_rev(&self, defaults: [u32; 2]) -> [u32; 2] {
        [
            self.pitch_cpr.unwrap_or(defaults[0]),
            self.yaw_cpr.unwrap_or(defaults[1]),
        ]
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
    pub fn new(params: Params, effects: Effects) -> Self {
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
        if self.effects.motor_lag_s > 0.0 {
            self.effective
        } else {
            self.rig.voltage()
        }
    }

    /// Advances by `dt` (s).
    pub fn step(&mut self, dt: f64) {
        let tau = self.effects.motor_lag_s;
        let friction = self.effects.friction_nm;
        if tau <= 0.0 && friction <= 0.0 {
            self.rig.step(dt);
        } else {
            let held = self.rig.voltage();
            let applied = if tau > 0.0 {
                // Exact over the step for a held input: the lag's state decays
                // towards `held`; the rigid body gets the step's mean voltage.
                let decay = (-dt / tau).exp();
                let mean_weight = tau / dt * (1.0 - decay);
                let start = self.effective;
                self.effective = std::array::from_fn(|i| held[i] + (start[i] - held[i]) * decay);
                std::array::from_fn(|i| held[i] + (start[i] - held[i]) * mean_weight)
            } else {
                held
            };
            let params = self.rig.params;
            self.rig.state = physics::integrate_with(&params, &self.rig.state, applied, dt, |s| {
                std::array::from_fn(|i| {
                    -friction * (s.q_dot[i] / FRICTION_SMOOTHING_RAD_S).clamp(-1.0, 1.0)
                })
            });
        }
        if self.effects.pitch_stops {
            let s = &mut self.rig.state;
            let limit = PITCH_LIMIT_RAD;
            if s.q[0].abs() > limit {
                s.q[0] = limit.copysign(s.q[0]);
                // Only an outward velocity is reversed: the stop pushes, it never pulls.
                if s.q_dot[0] * s.q[0] > 0.0 {
                    s.q_dot[0] *= -self.effects.restitution;
                }
            }
        }
    }

    /// Whether the beam is at (within `tolerance_rad` of) a pitch stop. Always false
    /// without stops.
    pub fn at_pitch_stop(&self, tolerance_rad: f64) -> bool {
        self.effects.pitch_stops && self.rig.state.q[0].abs() >= PITCH_LIMIT_RAD - tolerance_rad
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(effects: Effects, v: [f64; 2], steps: usize) -> Plant {
        let mut p = Plant::new(Params::default(), effects);
        p.set_voltage(v);
        for _ in 0..steps {
            p.step(1e-3);
        }
        p
    }

    #[test]
    fn no_effects_is_exactly_the_rig() {
        let mut rig = Rig::new(Params::default());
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
            motor_lag_s: 0.02,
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
            friction_nm: DEFAULT_COULOMB_NM,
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
            pitch_stops: true,
            ..Effects::default()
        };
        let p = run(effects, [24.0, 0.0], 3000);
        assert_eq!(p.rig.state.q[0], PITCH_LIMIT_RAD);
        assert_eq!(p.rig.state.q_dot[0], 0.0);
        assert!(p.at_pitch_stop(1e-3));
        let free = run(Effects::default(), [24.0, 0.0], 3000);
        assert!(free.rig.state.q[0] > 2.0 * PITCH_LIMIT_RAD);
        assert!(!free.at_pitch_stop(1e-3));
    }

    #[test]
    fn restitution_bounces_back() {
        let effects = Effects {
            pitch_stops: true,
            restitution: 0.5,
            ..Effects::default()
        };
        let mut p = Plant::new(Params::default(), effects);
        p.rig.state.q = [1.046, 0.0];
        p.rig.state.q_dot = [2.0, 0.0];
        p.step(1e-3);
        assert_eq!(p.rig.state.q[0], PITCH_LIMIT_RAD);
        assert!(p.rig.state.q_dot[0] < -0.9 && p.rig.state.q_dot[0] > -1.1);
    }

    #[test]
    fn bad_numbers_are_refused() {
        let bad = Effects {
            motor_lag_s: f64::NAN,
            ..Effects::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "effects.motor_lag_s");
        let bad = Effects {
            angle_noise_std: -1.0,
            ..Effects::default()
        };
        assert!(bad.validate().is_err());
        assert!(Effects::default().validate().is_ok());
    }
}
