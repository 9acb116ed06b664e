//! How a Quanser Aero's two motors and two encoders map onto pitch and yaw: the settings
//! `[link.quanser]` (SPI) and `[link.hil]` (Quanser's HIL library) share.

/// The axis facts of an Aero: encoder resolutions, which motor drives pitch, and one sign
/// per axis.
///
/// One sign per axis flips that axis's encoder and motor together: what the controller
/// needs is that a positive voltage turns its axis the positive way, and a sign that
/// flipped only one of them would make a rig the controller drives away from its
/// reference. A motor wired backwards against its encoder is a wiring fault that
/// `aero rig check --pulse` reports (`moves against the voltage`), not a setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Axes {
    /// Pitch encoder counts per revolution.
    pub pitch_cpr: u32,
    /// Yaw encoder counts per revolution.
    pub yaw_cpr: u32,
    /// Which motor (0 or 1) drives pitch (the paper's V_p); the other drives yaw.
    pub pitch_motor: u8,
    /// +1 or −1: flips the pitch encoder and the pitch motor together.
    pub pitch_sign: i8,
    /// +1 or −1: flips the yaw encoder and the yaw motor together.
    pub yaw_sign: i8,
}

/// An axis setting that cannot be used: its key (without the table), the value given,
/// and what it must be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisError {
    /// The key, e.g. `pitch_motor`.
    pub key: &'static str,
    /// The value given.
    pub value: f64,
    /// What it must be.
    pub reason: &'static str,
}

/// The largest encoder resolution accepted (counts per revolution).
pub const MAX_CPR: u32 = 1 << 22;

impl Axes {
    /// Checks every axis key; the error names the first bad one.
    pub fn validate(&self) -> Result<(), AxisError> {
        let bad = |key, value: f64, reason| Err(AxisError { key, value, reason });
        for (key, cpr) in [("pitch_cpr", self.pitch_cpr), ("yaw_cpr", self.yaw_cpr)] {
            if !(1..=MAX_CPR).contains(&cpr) {
                return bad(
                    key,
                    f64::from(cpr),
                    "must be in [1, 4194304] counts per revolution",
                );
            }
        }
        if self.pitch_motor > 1 {
            return bad("pitch_motor", f64::from(self.pitch_motor), "must be 0 or 1");
        }
        for (key, sign) in [("pitch_sign", self.pitch_sign), ("yaw_sign", self.yaw_sign)] {
            if sign != 1 && sign != -1 {
                return bad(key, f64::from(sign), "must be 1 or -1");
            }
        }
        Ok(())
    }

    /// The motor index of `[pitch, yaw]`.
    pub fn motor_of_axis(&self) -> [usize; 2] {
        let p = usize::from(self.pitch_motor);
        [p, 1 - p]
    }

    /// The signs `[pitch, yaw]`.
    pub fn signs(&self) -> [i8; 2] {
        [self.pitch_sign, self.yaw_sign]
    }

    /// The motor voltages `[motor 0, motor 1]` for axis voltages `[pitch, yaw]`: each on
    /// its motor, with its axis's sign.
    pub fn motor_volts(&self, volts: [f64; 2]) -> [f64; 2] {
        let mut out = [0.0; 2];
        for (axis, motor) in self.motor_of_axis().into_iter().enumerate() {
            out[motor] = volts[axis] * f64::from(self.signs()[axis]);
        }
        out
    }

    /// The largest encoder step `[pitch, yaw]` the rig can make in `period_s`, counts.
    pub fn max_step_counts(&self, period_s: f64) -> [i32; 2] {
        [self.pitch_cpr, self.yaw_cpr].map(|cpr| {
            let per_rad = f64::from(cpr) / core::f64::consts::TAU;
            // Two counts of slack for quadrature jitter at standstill.
            (super::config::MAX_AXIS_SPEED_RAD_S * per_rad * period_s) as i32 + 2
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const AERO: Axes = Axes {
        pitch_cpr: 2048,
        yaw_cpr: 4096,
        pitch_motor: 0,
        pitch_sign: 1,
        yaw_sign: 1,
    };

    #[test]
    fn motors_and_signs_map_axis_volts() {
        assert_eq!(AERO.motor_volts([2.0, -1.0]), [2.0, -1.0]);
        let swapped = Axes {
            pitch_motor: 1,
            yaw_sign: -1,
            ..AERO
        };
        assert_eq!(swapped.motor_of_axis(), [1, 0]);
        assert_eq!(swapped.motor_volts([2.0, -1.0]), [1.0, 2.0]);
        assert_eq!(AERO.max_step_counts(1e-3), [18, 34]);
    }

    #[test]
    fn errors_name_the_key() {
        let cases = [
            (
                Axes {
                    pitch_cpr: 0,
                    ..AERO
                },
                "pitch_cpr",
            ),
            (
                Axes {
                    yaw_cpr: MAX_CPR + 1,
                    ..AERO
                },
                "yaw_cpr",
            ),
            (
                Axes {
                    pitch_motor: 2,
                    ..AERO
                },
                "pitch_motor",
            ),
            (
                Axes {
                    pitch_sign: 0,
                    ..AERO
                },
                "pitch_sign",
            ),
            (
                Axes {
                    yaw_sign: 2,
                    ..AERO
                },
                "yaw_sign",
            ),
        ];
        for (axes, key) in cases {
            assert_eq!(axes.validate().map_err(|e| e.key), Err(key));
        }
        assert_eq!(AERO.validate(), Ok(()));
    }
}
