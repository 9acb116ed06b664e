//! What the device measures: encoder counts and, optionally, a body gyro.

use std::f64::consts::TAU;

use aero_bridge::rig::proto::Gyro;
use rand::Rng;
use rand_distr::StandardNormal;

use crate::effects::{Effects, GYRO_BIAS};
use crate::physics::RigState;

/// Counts per revolution the device reports when quantization is off: fine enough
/// (6 µrad) that the host sees the true angle, coarse enough that an `i32` still spans
/// ±2048 turns of yaw.
pub const FINE_COUNTS_PER_REV: u32 = 1 << 20;

/// One reading of the sensors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reading {
    /// Pitch encoder count.
    pub pitch_counts: i32,
    /// Yaw encoder count.
    pub yaw_counts: i32,
    /// Gyro, when the device has one.
    pub gyro: Option<Gyro>,
}

/// The encoders and the gyro.
#[derive(Clone, Debug)]
pub struct Sensors {
    counts_per_rev: [u32; 2],
    angle_noise_std: f64,
    /// Gyro noise standard deviation (rad/s), when there is a gyro.
    gyro: Option<f64>,
    /// Angles at which the incremental encoders read 0: where the device booted.
    zero: [f64; 2],
}

/// `round(angle / 2π · cpr)`, saturating at the `i32` range (NaN → 0).
pub fn angle_to_counts(angle: f64, counts_per_rev: u32) -> i32 {
    (angle / TAU * f64::from(counts_per_rev)).round() as i32
}

impl Sensors {
    /// Sensors with the given effects; `counts_per_rev` = `[pitch, yaw]` of the real
    /// encoders, used when `effects.quantize` is on.
    pub fn new(effects: &Effects, counts_per_rev: [u32; 2]) -> Self {
        Sensors {
            counts_per_rev: if effects.quantize {
                counts_per_rev
            } else {
                [FINE_COUNTS_PER_REV; 2]
            },
            angle_noise_std: effects.angle_noise_std,
            gyro: effects.gyro.then_some(effects.gyro_noise_std),
            zero: [0.0; 2],
        }
    }

    /// `[pitch, yaw]` counts per revolution as reported in `DeviceInfo`.
    pub fn counts_per_rev(&self) -> [u32; 2] {
        self.counts_per_rev
    }

    /// Whether samples carry a gyro reading.
    pub fn has_gyro(&self) -> bool {
        self.gyro.is_some()
    }

    /// Incremental encoders lose their position on a reboot: they read 0 wherever the
    /// beam is then.
    pub fn rezero(&mut self, state: &RigState) {
        self.zero = state.q;
    }

    /// Reads the sensors at `state`. `rng` is drawn from only for the noise that is on,
    /// so a run without noise does not depend on it.
    pub fn read(&self, state: &RigState, rng: &mut impl Rng) -> Reading {
        let mut angle = [state.q[0] - self.zero[0], state.q[1] - self.zero[1]];
        if self.angle_noise_std > 0.0 {
            for a in &mut angle {
                *a += self.angle_noise_std * rng.sample::<f64, _>(StandardNormal);
            }
        }
        let gyro = self.gyro.map(|noise_std| {
            let (theta, [theta_dot, psi_dot]) = (state.q[0], state.q_dot);
            // Body rates in the beam frame of `proto::Gyro`: pitching tilts the yaw rate
            // from z into x.
            let true_rates = [-psi_dot * theta.sin(), theta_dot, psi_dot * theta.cos()];
            let mut rates = [0.0; 3];
            for i in 0..3 {
                let noise = if noise_std > 0.0 {
                    noise_std * rng.sample::<f64, _>(StandardNormal)
                } else {
                    0.0
                };
                rates[i] = true_rates[i] + GYRO_BIAS[i] + noise;
            }
            Gyro::from_rad_per_s(rates)
        });
        Reading {
            pitch_counts: angle_to_counts(angle[0], self.counts_per_rev[0]),
            yaw_counts: angle_to_counts(angle[1], self.counts_per_rev[1]),
            gyro,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn counts_round_to_nearest() {
        let half_count = TAU / 2880.0 / 2.0;
        assert_eq!(angle_to_counts(TAU / 4.0, 2880), 720);
        assert_eq!(angle_to_counts(-TAU, 4096), -4096);
        assert_eq!(angle_to_counts(half_count * 0.99, 2880), 0);
        assert_eq!(angle_to_counts(half_count * 1.01, 2880), 1);
        assert_eq!(angle_to_counts(f64::NAN, 2880), 0);
        assert_eq!(angle_to_counts(1e12, 4096), i32::MAX);
    }

    #[test]
    fn quantize_uses_the_real_encoders() {
        let mut rng = StdRng::seed_from_u64(1);
        let state = RigState {
            q: [0.001, 0.3],
            q_dot: [0.0; 2],
        };
        let coarse = Sensors::new(
            &Effects {
                quantize: true,
                ..Effects::default()
            },
            [2880, 4096],
        );
        let r = coarse.read(&state, &mut rng);
        assert_eq!((r.pitch_counts, r.yaw_counts), (0, 196));
        assert_eq!(r.gyro, None);
        let fine = Sensors::new(&Effects::default(), [2880, 4096]);
        assert_eq!(fine.counts_per_rev(), [FINE_COUNTS_PER_REV; 2]);
        assert_eq!(fine.read(&state, &mut rng).pitch_counts, 167);
    }

    #[test]
    fn gyro_reads_rates_plus_bias() {
        let mut rng = StdRng::seed_from_u64(1);
        let s = Sensors::new(
            &Effects {
                gyro: true,
                gyro_noise_std: 0.0,
                ..Effects::default()
            },
            [2880, 4096],
        );
        let state = RigState {
            q: [0.0, 0.0],
            q_dot: [0.5, -1.0],
        };
        let g = s.read(&state, &mut rng).gyro.unwrap();
        // GYRO_BIAS is [0.004, -0.006, 0.005] rad/s; the wire carries mrad/s.
        assert_eq!((g.x, g.y, g.z), (4, 494, -995));
    }

    #[test]
    fn rezero_reads_zero_where_it_is() {
        let mut rng = StdRng::seed_from_u64(1);
        let mut s = Sensors::new(&Effects::default(), [2880, 4096]);
        let state = RigState {
            q: [0.4, -2.0],
            q_dot: [0.0; 2],
        };
        s.rezero(&state);
        let r = s.read(&state, &mut rng);
        assert_eq!((r.pitch_counts, r.yaw_counts), (0, 0));
    }
}
