//! Smooth reference trajectories with analytic first and second derivatives,
//! which the FL law needs (eqs. 19–20 use `ÿ_d`).

use std::f64::consts::TAU;

use nalgebra::Vector2;

use crate::params::Params;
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
#[serde(
    tag = "shape",
    rename_all = "snake_case",
    deny_unknown_fields,
    expecting = "a shape table, e.g. { shape = \"constant\", value = 0.05 } (rad; shapes: \
                 constant, sine, sum_of_sines, smooth_step, smooth_square, multisine)"
)]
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
    /// A multisine for identification: see [`Multisine`].
    Multisine(Multisine),
}

/// `offset + b(t) Σₖ aₖ sin(2π k t / period_s + φₖ)` over the harmonics `k` of
/// `1/period_s` in `[f_min_hz, f_max_hz]` (only the odd or the even ones with
/// `harmonics`). The amplitudes are flat, or with `corner_hz` fall as
/// `1/(1 + (f/corner_hz)²)` — a flat *acceleration* above the corner, which is what
/// the torques and so the voltages follow — scaled so that the whole has the RMS
/// `rms`. Schroeder's phases `φₖ = −2π Σ_{l<k} (k − l) p_l` (`p_l` the l-th term's
/// share of the power) keep the crest factor (peak/RMS) near √2 instead of the
/// √(2K) of aligned phases: the most excitation a given envelope allows. `b(t)` is a
/// quintic fade-in over `fade_s` (the sum does not start at 0). Deterministic; the
/// same every `period_s` once faded in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Multisine {
    pub rms: f64,
    pub f_min_hz: f64,
    pub f_max_hz: f64,
    pub period_s: f64,
    #[serde(default)]
    pub harmonics: Harmonics,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corner_hz: Option<f64>,
    /// `[odd, even]`: the odd and the even harmonics as two multisines of their
    /// own, summed with RMS in these proportions (with `harmonics = "all"`). Two axes
    /// given the columns of the design model's `B` as their weights ask the law for
    /// voltages of one parity each: uncorrelated inputs, even through a `B` with
    /// nearly parallel rows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<[f64; 2]>,
    #[serde(default)]
    pub fade_s: f64,
    #[serde(default)]
    pub offset: f64,
}

impl Multisine {
    /// The harmonics of `which` parity in the band, in order.
    fn harmonics(&self, which: Harmonics) -> impl Iterator<Item = u64> + Clone + use<> {
        let f0 = 1.0 / self.period_s;
        let first = (self.f_min_hz / f0 - 1e-9).ceil().max(1.0) as u64;
        let last = (self.f_max_hz / f0 + 1e-9).floor().max(0.0) as u64;
        (first..=last.min(first + 100 * MAX_MULTISINE_TERMS as u64)).filter(move |k| match which {
            Harmonics::All => true,
            Harmonics::Odd => k % 2 == 1,
            Harmonics::Even => k % 2 == 0,
        })
    }

    fn count(&self) -> usize {
        self.harmonics(self.harmonics).count()
    }

    /// The relative amplitude of harmonic `k` before scaling.
    fn shape(&self, k: u64) -> f64 {
        match self.corner_hz {
            Some(fc) => {
                let r = k as f64 / (self.period_s * fc);
                1.0 / (1.0 + r * r)
            }
            None => 1.0,
        }
    }

    /// Calls `term(amplitude, frequency_hz, phase)` for every term, allocating
    /// nothing. With `weights`, the odd and the even harmonics are two multisines
    /// of their own (each with its own phases), of RMS in those proportions.
    fn for_each_term(&self, mut term: impl FnMut(f64, f64, f64)) {
        match self.weights {
            None => self.for_each_of(self.harmonics, self.rms, &mut term),
            Some([odd, even]) => {
                let norm = odd.hypot(even);
                if norm > 0.0 {
                    // The even set's phases mirrored: the two sets' peaks then do
                    // not line up (crest factor 1.68 against 2.14 on the preset's pitch).
                    self.for_each_of(Harmonics::Odd, self.rms * odd / norm, &mut term);
                    let mut mirrored = |a, f, phase: f64| term(a, f, -phase);
                    self.for_each_of(Harmonics::Even, self.rms * even / norm, &mut mirrored);
                }
            }
        }
    }

    /// One multisine of RMS `rms` over the harmonics of `which` parity (two
    /// passes: the power first, then the phases' running sums).
    fn for_each_of(&self, which: Harmonics, rms: f64, term: &mut impl FnMut(f64, f64, f64)) {
        let power: f64 = self.harmonics(which).map(|k| self.shape(k).powi(2)).sum();
        if power <= 0.0 {
            return;
        }
        let scale = rms * (2.0 / power).sqrt();
        // φ_j = −2π (j S₁ − S₂) with S₁ = Σ_{l<j} p_l, S₂ = Σ_{l<j} l p_l.
        let (mut s1, mut s2) = (0.0, 0.0);
        for (j, k) in self.harmonics(which).enumerate() {
            let j = j as f64;
            let w = self.shape(k);
            term(scale * w, k as f64 / self.period_s, -TAU * (j * s1 - s2));
            let p = w * w / power;
            s1 += p;
            s2 += j * p;
        }
    }

    fn eval(&self, t: f64) -> Derivs {
        let (mut p, mut v, mut a) = (0.0, 0.0, 0.0);
        self.for_each_term(|amplitude, f, phase| {
            let (dp, dv, da) = sine(amplitude, f, phase, t);
            p += dp;
            v += dv;
            a += da;
        });
        if self.fade_s > 0.0 && t < self.fade_s {
            let (b, db, ddb) = blend(t, self.fade_s);
            (p, v, a) = (b * p, db * p + b * v, ddb * p + 2.0 * db * v + b * a);
        }
        (self.offset + p, v, a)
    }

    /// A bound on |position|: the sum sampled over one period, plus what it can
    /// move between two grid points (its largest rate times half the spacing). The
    /// fade only scales it down.
    fn peak(&self) -> f64 {
        let mut terms = Vec::with_capacity(self.count());
        self.for_each_term(|a, f, phase| terms.push((a, f, phase)));
        let max_rate: f64 = terms.iter().map(|(a, f, _)| (a * TAU * f).abs()).sum();
        let (sampled, h) = self.sampled_peak(&terms, f64::sin);
        self.offset.abs() + sampled + 0.5 * h * max_rate
    }

    /// The largest |velocity| over a period, sampled as [`Self::peak`] is (with
    /// the same bound on what falls between samples).
    fn peak_rate(&self) -> f64 {
        let mut terms = Vec::with_capacity(self.count());
        self.for_each_term(|a, f, phase| terms.push((a * TAU * f, f, phase)));
        let max_acc: f64 = terms.iter().map(|(v, f, _)| (v * TAU * f).abs()).sum();
        let (sampled, h) = self.sampled_peak(&terms, f64::cos);
        sampled + 0.5 * h * max_acc
    }

    /// The largest |Σ a·wave(2π f t + phase)| over `terms` `(a, f, phase)` on a grid
    /// of one period, 256 points per period of `f_max_hz`, and the grid's spacing.
    fn sampled_peak(&self, terms: &[(f64, f64, f64)], wave: fn(f64) -> f64) -> (f64, f64) {
        let n = (self.period_s * self.f_max_hz * 256.0)
            .ceil()
            .clamp(1.0, 1e6) as usize;
        let h = self.period_s / n as f64;
        let sampled = (0..n)
            .map(|i| {
                let t = i as f64 * h;
                terms
                    .iter()
                    .map(|(a, f, phase)| a * wave(TAU * f * t + phase))
                    .sum::<f64>()
                    .abs()
            })
            .fold(0.0, f64::max);
        (sampled, h)
    }

    fn validate(&self, axis: &str) -> Result<(), String> {
        let bad = |key: &str, v: f64, range: &str| {
            Err(format!(
                "reference.{axis}.{key} = {v} is out of range {range}"
            ))
        };
        if !self.offset.is_finite() {
            return bad("offset", self.offset, "(finite)");
        }
        if !(self.rms.is_finite() && self.rms >= 0.0) {
            return bad("rms", self.rms, "[0, inf) rad");
        }
        if !(self.period_s.is_finite() && (0.1..=3600.0).contains(&self.period_s)) {
            return bad("period_s", self.period_s, "[0.1, 3600] s");
        }
        if !(self.f_max_hz.is_finite() && self.f_max_hz > 0.0 && self.f_max_hz <= 50.0) {
            return bad("f_max_hz", self.f_max_hz, "(0, 50] Hz");
        }
        if !(self.f_min_hz.is_finite() && self.f_min_hz >= 0.0 && self.f_min_hz <= self.f_max_hz) {
            return bad("f_min_hz", self.f_min_hz, "[0, f_max_hz] Hz");
        }
        if let Some(fc) = self.corner_hz
            && !(fc.is_finite() && fc > 0.0)
        {
            return bad("corner_hz", fc, "(0, inf) Hz");
        }
        if let Some(w) = self.weights {
            if self.harmonics != Harmonics::All {
                return Err(format!(
                    "reference.{axis}.weights splits the odd and even harmonics: it needs \
                     harmonics = \"all\""
                ));
            }
            if !w.iter().all(|v| v.is_finite() && *v >= 0.0) || w == [0.0; 2] {
                return Err(format!(
                    "reference.{axis}.weights = {w:?} must be finite, >= 0 and not both 0"
                ));
            }
        }
        if !(self.fade_s.is_finite() && self.fade_s >= 0.0) {
            return bad("fade_s", self.fade_s, "[0, inf) s");
        }
        let count = self.count();
        if !(1..=MAX_MULTISINE_TERMS).contains(&count) {
            return Err(format!(
                "reference.{axis}: the multisine has {count} harmonics of 1/period_s in \
                 [f_min_hz, f_max_hz]; it needs 1 to {MAX_MULTISINE_TERMS}"
            ));
        }
        Ok(())
    }
}

/// Which harmonics a [`Reference::Multisine`] uses: two axes given `odd` and
/// `even` are excited at disjoint frequencies, so their inputs are uncorrelated and
/// the cross gains separate from the direct ones.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Harmonics {
    #[default]
    All,
    Odd,
    Even,
}

/// The most terms a multisine may have (each costs a `sin_cos` per sample).
pub const MAX_MULTISINE_TERMS: usize = 200;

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
            Reference::Multisine(ref m) => m.eval(t),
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
            Reference::Multisine(ref m) => m.peak(),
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
            Reference::Multisine(ref m) => m.peak_rate(),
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
            Reference::Multisine(ref m) => m.validate(axis),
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

/// The identification excitation's period (s): three periods in a 60 s run.
pub const IDENTIFY_PERIOD_S: f64 = 20.0;

/// Each axis' part of [`ReferencePair::identification`] (the weights differ).
const IDENTIFY_MULTISINE: Multisine = Multisine {
    rms: 0.15,
    f_min_hz: 0.05,
    f_max_hz: 1.0,
    period_s: IDENTIFY_PERIOD_S,
    harmonics: Harmonics::All,
    corner_hz: Some(0.1),
    weights: None,
    fade_s: 2.0,
    offset: 0.0,
};

impl ReferencePair {
    /// The excitation `aero identify` is made for (docs/tuning.md): Schroeder
    /// multisines of 0.15 rad RMS over 0.05–1 Hz — the damping's corner (`d/I` ≈
    /// 0.05 Hz), the pitch pendulum (≈0.18 Hz), the closed loop's bandwidth (≈0.4
    /// Hz) and above it, where the motor lag shows in the phase — with a flat
    /// acceleration above 0.1 Hz (the voltages follow the acceleration). One
    /// multisine on the odd harmonics of 1/20 s, one on the even ones, mixed into
    /// both axes by the columns of Table 1's `B` (rounded to 0.01), so that the law's
    /// voltages come out one parity each: uncorrelated, and the cross gains part from
    /// the direct ones. With one parity per axis instead, `B`'s nearly parallel rows
    /// make the voltages anticorrelated at ≈ −0.99, and so the gains of each row, and
    /// multiply them by ≈3.5. Pitch peaks below a third of the default ±60° envelope
    /// (a test holds it to the envelope's one source). Faded in over 2 s.
    pub fn identification() -> Self {
        let b = Params::default();
        let round = |x: f64| (x * 100.0).round() / 100.0;
        Self {
            pitch: Reference::Multisine(Multisine {
                weights: Some([1.0, round(b.k_py / b.k_pp)]),
                ..IDENTIFY_MULTISINE
            }),
            yaw: Reference::Multisine(Multisine {
                weights: Some([round(b.k_yp / b.k_yy), 1.0]),
                ..IDENTIFY_MULTISINE
            }),
        }
    }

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
