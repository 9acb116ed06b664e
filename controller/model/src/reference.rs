//! Smooth reference trajectories with analytic first and second derivatives,
//! which the FL law needs (eqs. 19–20 use `ÿ_d`).

use std::f64::consts::TAU;

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Desired `[θ_d, ψ_d]` and their first two derivatives at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Setpoint {
    pub pos: Vector2<f64>,
    pub vel: Vector2<f64>,
    pub acc: Vector2<f64>,
}

/// One axis' reference. In TOML: `shape = "sine"` plus the shape's fields.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum Reference {
    /// A fixed value (rad).
    Constant { value: f64 },
    /// `offset + amplitude · sin(2π f t + phase)`.
    Sine {
        amplitude: f64,
        frequency_hz: f64,
        #[serde(default)]
        offset: f64,
        #[serde(default)]
        phase_rad: f64,
    },
    /// `offset + Σ aᵢ sin(2π fᵢ t + φᵢ)`: richer excitation for identification.
    SumOfSines {
        terms: Vec<SineTerm>,
        #[serde(default)]
        offset: f64,
    },
    /// From `from` to `to`, starting at `start_s`, over `rise_s` with a quintic
    /// blend (continuous position, velocity and acceleration).
    SmoothStep {
        from: f64,
        to: f64,
        start_s: f64,
        rise_s: f64,
    },
    /// A square wave between `offset ± amplitude` whose edges are quintic blends of
    /// `rise_s`; it starts at `offset − amplitude` and rises at t = 0.
    SmoothSquare {
        amplitude: f64,
        period_s: f64,
        rise_s: f64,
        #[serde(default)]
        offset: f64,
    },
}

/// One term of [`Reference::SumOfSines`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SineTerm {
    pub amplitude: f64,
    pub frequency_hz: f64,
    #[serde(default)]
    pub phase_rad: f64,
}

/// Position, velocity, acceleration of one axis.
pub type Derivs = (f64, f64, f64);

fn sine(amplitude: f64, frequency_hz: f64, phase: f64, t: f64) -> Derivs {
    let w = TAU * frequency_hz;
    let (s, c) = (w * t + phase).sin_cos();
    (amplitude * s, amplitude * w * c, -amplitude * w * w * s)
}

/// Quintic blend 0 → 1 over `rise` starting at 0: `10τ³ − 15τ⁴ + 6τ⁵`.
fn blend(t: f64, rise: f64) -> Derivs {
    if t <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    if t >= rise {
        return (1.0, 0.0, 0.0);
    }
    let s = t / rise;
    let s2 = s * s;
    (
        s2 * s * (10.0 - 15.0 * s + 6.0 * s2),
        30.0 * s2 * (1.0 - 2.0 * s + s2) / rise,
        60.0 * s * (1.0 - 3.0 * s + 2.0 * s2) / (rise * rise),
    )
}

impl Reference {
    /// Position, velocity and acceleration at time `t` (s).
    pub fn eval(&self, t: f64) -> Derivs {
        match *self {
            Reference::Constant { value } => (value, 0.0, 0.0),
            Reference::Sine {
                amplitude,
                frequency_hz,
                offset,
                phase_rad,
            } => {
                let (p, v, a) = sine(amplitude, frequency_hz, phase_rad, t);
                (offset + p, v, a)
            }
            Reference::SumOfSines { ref terms, offset } => {
                terms.iter().fold((offset, 0.0, 0.0), |(p, v, a), term| {
                    let (dp, dv, da) = sine(term.amplitude, term.frequency_hz, term.phase_rad, t);
                    (p + dp, v + dv, a + da)
                })
            }
            Reference::SmoothStep {
                from,
                to,
                start_s,
                rise_s,
            } => {
                let (s, ds, dds) = blend(t - start_s, rise_s);
                let h = to - from;
                (from + h * s, h * ds, h * dds)
            }
            Reference::SmoothSquare {
                amplitude,
                period_s,
                rise_s,
                offset,
            } => {
                let phase = t.rem_euclid(period_s);
                let half = 0.5 * period_s;
                let (s, ds, dds) = if phase < half {
                    blend(phase, rise_s)
                } else {
                    let (s, ds, dds) = blend(phase - half, rise_s);
                    (1.0 - s, -ds, -dds)
                };
                let h = 2.0 * amplitude;
                (offset - amplitude + h * s, h * ds, h * dds)
            }
        }
    }

    /// The largest |position| the reference can reach: lets the daemon refuse a
    /// reference that leaves the pitch envelope before arming.
    pub fn peak(&self) -> f64 {
        match *self {
            Reference::Constant { value } => value.abs(),
            Reference::Sine {
                amplitude, offset, ..
            } => offset.abs() + amplitude.abs(),
            Reference::SumOfSines { ref terms, offset } => {
                offset.abs() + terms.iter().map(|t| t.amplitude.abs()).sum::<f64>()
            }
            Reference::SmoothStep { from, to, .. } => from.abs().max(to.abs()),
            Reference::SmoothSquare {
                amplitude, offset, ..
            } => offset.abs() + amplitude.abs(),
        }
    }

    /// The largest |velocity| the reference can reach (rad/s): what a shape asks
    /// of the rig's speed.
    pub fn peak_rate(&self) -> f64 {
        // The quintic blend's speed peaks at mid-rise: 30/16 of the mean.
        const BLEND_PEAK: f64 = 30.0 / 16.0;
        match *self {
            Reference::Constant { .. } => 0.0,
            Reference::Sine {
                amplitude,
                frequency_hz,
                ..
            } => amplitude.abs() * TAU * frequency_hz,
            Reference::SumOfSines { ref terms, .. } => terms
                .iter()
                .map(|t| t.amplitude.abs() * TAU * t.frequency_hz)
                .sum(),
            Reference::SmoothStep {
                from, to, rise_s, ..
            } => BLEND_PEAK * (to - from).abs() / rise_s,
            Reference::SmoothSquare {
                amplitude, rise_s, ..
            } => BLEND_PEAK * 2.0 * amplitude.abs() / rise_s,
        }
    }

    /// Checks that the shape is well formed; `axis` names it in the message.
    pub fn validate(&self, axis: &str) -> Result<(), String> {
        let bad = |key: &str, v: f64, range: &str| {
            Err(format!(
                "reference.{axis}.{key} = {v} is out of range {range}"
            ))
        };
        let finite = |key: &str, v: f64| -> Result<(), String> {
            if v.is_finite() {
                Ok(())
            } else {
                bad(key, v, "(finite)")
            }
        };
        // One sine, alone or as a term of a sum; `prefix` names where it sits.
        let sine_term = |prefix: &str, amplitude: f64, frequency_hz: f64, phase_rad: f64| {
            finite(&format!("{prefix}amplitude"), amplitude)?;
            finite(&format!("{prefix}phase_rad"), phase_rad)?;
            if !(frequency_hz.is_finite() && (0.0..=50.0).contains(&frequency_hz)) {
                return bad(&format!("{prefix}frequency_hz"), frequency_hz, "[0, 50] Hz");
            }
            Ok(())
        };
        match *self {
            Reference::Constant { value } => finite("value", value),
            Reference::Sine {
                amplitude,
                frequency_hz,
                offset,
                phase_rad,
            } => {
                finite("offset", offset)?;
                sine_term("", amplitude, frequency_hz, phase_rad)
            }
            Reference::SumOfSines { ref terms, offset } => {
                finite("offset", offset)?;
                terms
                    .iter()
                    .try_for_each(|t| sine_term("terms.", t.amplitude, t.frequency_hz, t.phase_rad))
            }
            Reference::SmoothStep {
                from,
                to,
                start_s,
                rise_s,
            } => {
                finite("from", from)?;
                finite("to", to)?;
                finite("start_s", start_s)?;
                if !(rise_s.is_finite() && rise_s > 0.0) {
                    return bad("rise_s", rise_s, "(0, inf) s");
                }
                Ok(())
            }
            Reference::SmoothSquare {
                amplitude,
                period_s,
                rise_s,
                offset,
            } => {
                finite("amplitude", amplitude)?;
                finite("offset", offset)?;
                if !(period_s.is_finite() && period_s > 0.0) {
                    return bad("period_s", period_s, "(0, inf) s");
                }
                if !(rise_s.is_finite() && rise_s > 0.0 && rise_s <= 0.5 * period_s) {
                    return bad("rise_s", rise_s, "(0, period_s/2] s");
                }
                Ok(())
            }
        }
    }
}

/// References for both axes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferencePair {
    pub pitch: Reference,
    pub yaw: Reference,
}

impl Default for ReferencePair {
    /// The paper gives no trajectory, only that noise of 0.01 rad is "about 31.6 %
    /// of the reference amplitude", i.e. an amplitude of about 0.0316 rad. Pitch and
    /// yaw get different frequencies so that the two gains are excited
    /// independently (docs/tuning.md discusses the choice).
    fn default() -> Self {
        Self {
            pitch: Reference::Sine {
                amplitude: 0.0316,
                frequency_hz: 0.2,
                offset: 0.0,
                phase_rad: 0.0,
            },
            yaw: Reference::Sine {
                amplitude: 0.0316,
                frequency_hz: 0.1,
                offset: 0.0,
                phase_rad: 0.0,
            },
        }
    }
}

impl ReferencePair {
    pub fn eval(&self, t: f64) -> Setpoint {
        let (p, pv, pa) = self.pitch.eval(t);
        let (y, yv, ya) = self.yaw.eval(t);
        Setpoint {
            pos: Vector2::new(p, y),
            vel: Vector2::new(pv, yv),
            acc: Vector2::new(pa, ya),
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        self.pitch.validate("pitch")?;
        self.yaw.validate("yaw")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shapes() -> Vec<Reference> {
        vec![
            Reference::Constant { value: 0.2 },
            Reference::Sine {
                amplitude: 0.3,
                frequency_hz: 0.7,
                offset: 0.1,
                phase_rad: 0.4,
            },
            Reference::SumOfSines {
                terms: vec![
                    SineTerm {
                        amplitude: 0.1,
                        frequency_hz: 0.3,
                        phase_rad: 0.0,
                    },
                    SineTerm {
                        amplitude: 0.05,
                        frequency_hz: 1.1,
                        phase_rad: 1.0,
                    },
                ],
                offset: -0.2,
            },
            Reference::SmoothStep {
                from: -0.1,
                to: 0.4,
                start_s: 0.5,
                rise_s: 1.5,
            },
            Reference::SmoothSquare {
                amplitude: 0.2,
                period_s: 4.0,
                rise_s: 1.0,
                offset: 0.05,
            },
        ]
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let h = 1e-5;
        for r in shapes() {
            for i in 0..400 {
                let t = i as f64 * 0.0173;
                let (_, v, a) = r.eval(t);
                let (pp, vp, _) = r.eval(t + h);
                let (pm, vm, _) = r.eval(t - h);
                assert!((v - (pp - pm) / (2.0 * h)).abs() < 1e-6, "{r:?} v at {t}");
                // The blends' jerk jumps at their ends, which costs the central
                // difference about jerk·h/4 there.
                assert!((a - (vp - vm) / (2.0 * h)).abs() < 2e-4, "{r:?} a at {t}");
            }
        }
    }

    #[test]
    fn step_and_square_reach_their_levels() {
        let step = Reference::SmoothStep {
            from: -0.1,
            to: 0.4,
            start_s: 0.5,
            rise_s: 1.5,
        };
        assert_eq!(step.eval(0.0), (-0.1, 0.0, 0.0));
        assert_eq!(step.eval(2.0), (0.4, 0.0, 0.0));
        assert!((step.eval(1.25).0 - 0.15).abs() < 1e-12);
        let sq = Reference::SmoothSquare {
            amplitude: 0.2,
            period_s: 4.0,
            rise_s: 1.0,
            offset: 0.05,
        };
        assert!((sq.eval(1.5).0 - 0.25).abs() < 1e-12);
        assert!((sq.eval(3.5).0 + 0.15).abs() < 1e-12);
        assert!((sq.peak() - 0.25).abs() < 1e-15);
    }

    #[test]
    fn toml_shapes_parse_and_unknown_keys_are_named() {
        let pair: ReferencePair = toml::from_str(
            "pitch = { shape = \"sine\", amplitude = 0.1, frequency_hz = 0.5 }\n\
             yaw = { shape = \"smooth_step\", from = 0.0, to = 1.0, start_s = 1.0, rise_s = 2.0 }",
        )
        .unwrap();
        assert_eq!(pair.pitch.eval(0.5).0, 0.1 * (TAU * 0.25).sin());
        let err = toml::from_str::<ReferencePair>(
            "pitch = { shape = \"sine\", amplitude = 0.1, frequency_hz = 0.5, amplitud = 2 }\n\
             yaw = { shape = \"constant\", value = 0.0 }",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("amplitud"), "{err}");
    }

    #[test]
    fn validate_rejects_nonsense() {
        let r = Reference::SmoothSquare {
            amplitude: 0.2,
            period_s: 1.0,
            rise_s: 0.8,
            offset: 0.0,
        };
        let err = r.validate("pitch").unwrap_err();
        assert!(err.contains("reference.pitch.rise_s"), "{err}");
        assert!(ReferencePair::default().validate().is_ok());
    }
}
