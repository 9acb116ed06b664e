//! The verdict of `aero rig check --pulse`: did an axis move when one was driven,
//! which way, and is that the axis and the sign the controller expects? Pure maths
//! over the recorded angles; the driving is `rig_cli`'s.
//!
//! Per axis: a quadratic fitted over the still window before the pulse is the
//! baseline (it takes out a beam still moving, or swinging back under gravity, from
//! the pulse before), its residual spread the noise. Over the pulse, the angle beyond
//! the baseline is fitted as `½ a τ²` (a constant torque from rest): `½ a T²` is what
//! the pulse moved the axis, in counts. An axis moved when that clears the noise floor
//! ([`NOISE_SIGMAS`] standard deviations, at least [`MIN_COUNTS`]), the way its sign
//! says. Whether the motors are swapped is judged from both pulses together
//! ([`mapping`]): on the Aero a motor turns the other axis nearly as hard as its own,
//! so which axis moved most says little.

use std::fmt;

/// Standard deviations of the still window's residuals that an excursion must clear.
pub const NOISE_SIGMAS: f64 = 6.0;
/// A quantized, still encoder has no spread: an excursion must be at least this many
/// counts (one count is quadrature jitter).
pub const MIN_COUNTS: f64 = 2.0;

pub const AXES: [&str; 2] = ["pitch", "yaw"];

/// One reading: time (s) and `[pitch, yaw]` in encoder counts.
pub type Reading = (f64, [f64; 2]);

/// What one axis did during a pulse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Above the noise: the sign (+1/−1) and the largest excursion (counts, signed).
    Moved { sign: f64, counts: f64 },
    /// Within the noise floor (counts).
    Still { floor: f64 },
}

impl fmt::Display for Motion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Motion::Moved { sign, counts } => write!(
                f,
                "moved {}, {:.0} counts",
                if sign > 0.0 { "+" } else { "−" },
                counts.abs()
            ),
            Motion::Still { floor } => {
                write!(f, "did not move (below noise, {floor:.1} counts)")
            }
        }
    }
}

impl Motion {
    /// The motion in counts and degrees, at `counts_per_rev`.
    pub fn describe(&self, counts_per_rev: u32) -> String {
        match *self {
            Motion::Moved { counts, .. } => format!(
                "{self} ({:.1}°)",
                counts.abs() * 360.0 / f64::from(counts_per_rev)
            ),
            Motion::Still { .. } => self.to_string(),
        }
    }
}

/// The outcome of a pulse on one axis, by itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// The driven axis moved, the way the volts say.
    Ok,
    /// The driven axis moved against the volts.
    Reversed,
    /// The driven axis did not move, the other did.
    OtherAxis,
    /// Nothing moved above the noise.
    NoMotion,
}

/// The motor→axis mapping, judged from both pulses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mapping {
    /// Direct responses stronger than the cross ones, as the model says.
    AsConfigured,
    /// The other way round: each command drives the other motor.
    Swapped,
    /// Too alike to tell, or an axis did not move.
    Unknown,
}

/// Below this relative difference between the direct and the cross products the
/// mapping is [`Mapping::Unknown`].
pub const MAPPING_MARGIN: f64 = 0.1;

/// Judges the mapping from the pulse on pitch and the pulse on yaw.
///
/// With `M` the measured response (column j: the pulse on axis j, per volt), the
/// model's `B = [[k_pp, k_py], [k_yp, k_yy]]` (rows scaled by positive inertias)
/// predicts `M ∝ B` as configured, and `B` with its columns swapped otherwise, which
/// flips the sign of the determinant. So the sign of `m_pp·m_yy − m_py·m_yp` against
/// that of `det B` decides. Scaling a row (an encoder's resolution, an inertia) or a
/// column (a motor's gain) changes neither sign: this holds however far the true
/// gains are from the model's, as long as `det B` keeps its sign. On a strongly
/// coupled rig (the simulated truth's cross gains are 83 % of the direct ones) it is
/// far more telling than which axis moved most.
pub fn mapping(pulses: [&PulseResult; 2], model_det: f64) -> Mapping {
    let m = |pulse: usize, axis: usize| match pulses[pulse].motion[axis] {
        Motion::Moved { counts, .. } => counts / pulses[pulse].volts,
        Motion::Still { .. } => 0.0,
    };
    let direct = m(0, 0) * m(1, 1);
    let cross = m(0, 1) * m(1, 0);
    let det = direct - cross;
    let scale = direct.abs().max(cross.abs());
    if scale == 0.0 || det.abs() < MAPPING_MARGIN * scale || model_det == 0.0 {
        Mapping::Unknown
    } else if det.signum() == model_det.signum() {
        Mapping::AsConfigured
    } else {
        Mapping::Swapped
    }
}

/// Both axes' motion during a pulse on `driven` at `volts`, and the verdict.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PulseResult {
    pub driven: usize,
    pub volts: f64,
    pub motion: [Motion; 2],
    pub verdict: Verdict,
}

/// Least-squares fit of `y ≈ Σ c_k t^k` (k < N) through `pts`; the coefficients and
/// the residuals' standard deviation. Normal equations: N ≤ 3 is well conditioned
/// over the short, centred windows used here.
fn fit_poly<const N: usize>(pts: &[(f64, f64)]) -> ([f64; N], f64) {
    let mut a = [[0.0; N]; N];
    let mut r = [0.0; N];
    for &(t, y) in pts {
        let basis: [f64; N] = std::array::from_fn(|k| t.powi(k as i32));
        for i in 0..N {
            r[i] += basis[i] * y;
            for j in 0..N {
                a[i][j] += basis[i] * basis[j];
            }
        }
    }
    // Gaussian elimination with partial pivoting; a singular system gives zeros.
    for col in 0..N {
        let piv = (col..N)
            .max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))
            .unwrap_or(col);
        a.swap(col, piv);
        r.swap(col, piv);
        if a[col][col].abs() < 1e-300 {
            return ([0.0; N], 0.0);
        }
        let pivot = a[col];
        for row in col + 1..N {
            let f = a[row][col] / pivot[col];
            for (x, p) in a[row].iter_mut().zip(pivot).skip(col) {
                *x -= f * p;
            }
            r[row] -= f * r[col];
        }
    }
    let mut c = [0.0; N];
    for i in (0..N).rev() {
        let tail: f64 = (i + 1..N).map(|k| a[i][k] * c[k]).sum();
        c[i] = (r[i] - tail) / a[i][i];
    }
    let eval = |t: f64| (0..N).map(|k| c[k] * t.powi(k as i32)).sum::<f64>();
    let var = pts.iter().map(|&(t, y)| (y - eval(t)).powi(2)).sum::<f64>()
        / (pts.len() as f64 - N as f64).max(1.0);
    (c, var.sqrt())
}

/// What `axis` did: `still` before the pulse, `during` it; times from the pulse's
/// start. The still window's quadratic is the baseline (a pendulum swinging back
/// from the pulse before is curved, not straight); the pulse's own acceleration is
/// fitted to what the angle does beyond it, `½ a τ²` from rest.
fn motion(still: &[Reading], during: &[Reading], t_on: f64, axis: usize) -> Motion {
    let pts: Vec<(f64, f64)> = still.iter().map(|(t, q)| (t - t_on, q[axis])).collect();
    let (c, sigma) = fit_poly::<3>(&pts);
    let floor = (NOISE_SIGMAS * sigma).max(MIN_COUNTS);
    let (mut num, mut den, mut end) = (0.0, 0.0, 0.0f64);
    for (t, q) in during {
        let tau = t - t_on;
        let e = q[axis] - (c[0] + c[1] * tau + c[2] * tau * tau);
        let b = 0.5 * tau * tau;
        num += e * b;
        den += b * b;
        end = end.max(tau);
    }
    let accel = if den > 0.0 { num / den } else { 0.0 };
    // What the pulse added by its end, counts.
    let counts = 0.5 * accel * end * end;
    if counts.abs() <= floor {
        Motion::Still { floor }
    } else {
        Motion::Moved {
            sign: counts.signum(),
            counts,
        }
    }
}

/// Judges a pulse of `volts` on axis `driven` from `t_on` to `t_off`, from readings
/// before it (at least a few) and during it. `counts_per_rev` compares the axes in
/// radians. `None` when there are too few readings on either side.
pub fn judge(
    readings: &[Reading],
    [t_on, t_off]: [f64; 2],
    driven: usize,
    volts: f64,
    counts_per_rev: [u32; 2],
) -> Option<PulseResult> {
    let on = readings.partition_point(|(t, _)| *t < t_on);
    let off = readings.partition_point(|(t, _)| *t <= t_off);
    let (still, during) = (&readings[..on], &readings[on..off.max(on)]);
    if still.len() < 5 || during.len() < 5 {
        return None;
    }
    let motion = [0, 1].map(|axis| motion(still, during, t_on, axis));
    let rad = |axis: usize| match motion[axis] {
        Motion::Moved { counts, .. } => {
            counts.abs() * std::f64::consts::TAU / f64::from(counts_per_rev[axis])
        }
        Motion::Still { .. } => 0.0,
    };
    let verdict = match motion[driven] {
        Motion::Moved { sign, .. } if sign * volts > 0.0 => Verdict::Ok,
        Motion::Moved { .. } => Verdict::Reversed,
        Motion::Still { .. } if rad(1 - driven) > 0.0 => Verdict::OtherAxis,
        Motion::Still { .. } => Verdict::NoMotion,
    };
    Some(PulseResult {
        driven,
        volts,
        motion,
        verdict,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const CPR: [u32; 2] = [2048, 4096];

    const WINDOW: [f64; 2] = [0.5, 0.999];

    /// 0.5 s still at 1 kHz with ±`noise` counts of alternating jitter, then a pulse
    /// whose response on each axis is `gain · t²` counts.
    fn readings(gain: [f64; 2], noise: f64, drift: [f64; 2]) -> Vec<Reading> {
        (0..1000)
            .map(|i| {
                let t = i as f64 * 1e-3;
                let jitter = if i % 2 == 0 { noise } else { -noise };
                let on = (t - 0.5).max(0.0);
                let q = |a: usize| (gain[a] * on * on + drift[a] * t + jitter).round();
                (t, [q(0), q(1)])
            })
            .collect()
    }

    #[test]
    fn the_driven_axis_moving_the_right_way_is_ok() {
        let r = judge(&readings([400.0, 20.0], 0.0, [0.0; 2]), WINDOW, 0, 2.0, CPR).unwrap();
        assert_eq!(r.verdict, Verdict::Ok, "{r:?}");
        let Motion::Moved { sign, counts } = r.motion[0] else {
            panic!("{r:?}")
        };
        assert!(sign > 0.0 && (counts - 99.6).abs() < 0.5, "{r:?}");
        assert_eq!(r.motion[0].to_string(), "moved +, 100 counts");
        // Reversed volts: the same motion is the wrong way.
        let r = judge(
            &readings([400.0, 20.0], 0.0, [0.0; 2]),
            WINDOW,
            0,
            -2.0,
            CPR,
        )
        .unwrap();
        assert_eq!(r.verdict, Verdict::Reversed);
    }

    /// The pulses on pitch and yaw for a response matrix (counts per volt).
    fn pair(m: [[f64; 2]; 2], volts: f64) -> [PulseResult; 2] {
        std::array::from_fn(|driven| PulseResult {
            driven,
            volts,
            motion: std::array::from_fn(|axis| {
                let counts = m[axis][driven] * volts;
                if counts == 0.0 {
                    Motion::Still { floor: 2.0 }
                } else {
                    Motion::Moved {
                        sign: counts.signum(),
                        counts,
                    }
                }
            }),
            verdict: Verdict::Ok,
        })
    }

    #[test]
    fn the_mapping_is_the_determinant_sign_not_the_largest_motion() {
        // The simulated truth: cross gains 83 % of the direct ones, as counts per volt
        // at 2048/4096 counts per revolution (yaw doubles).
        let b = [[11.4, 9.8], [2.0 * 9.5, 2.0 * 11.4]];
        let model_det = 0.01144 * 0.01144 - 0.0098 * 0.0095;
        let [p, y] = pair(b, 3.0);
        assert_eq!(mapping([&p, &y], model_det), Mapping::AsConfigured);
        // Yaw moves more counts than pitch in the pitch pulse, yet nothing is swapped.
        assert!(b[1][0] > b[0][0]);
        let swapped = [[b[0][1], b[0][0]], [b[1][1], b[1][0]]];
        let [p, y] = pair(swapped, 3.0);
        assert_eq!(mapping([&p, &y], model_det), Mapping::Swapped);
        // Negative volts, a scaled row: the same answer.
        let [p, y] = pair([[b[0][0] * 3.0, b[0][1] * 3.0], b[1]], -2.0);
        assert_eq!(mapping([&p, &y], model_det), Mapping::AsConfigured);
        // An axis that never moved: cannot tell.
        let [p, y] = pair([[11.4, 0.0], [0.0, 0.0]], 2.0);
        assert_eq!(mapping([&p, &y], model_det), Mapping::Unknown);
        // Direct and cross alike: cannot tell.
        let [p, y] = pair([[10.0, 10.0], [10.0, 10.2]], 2.0);
        assert_eq!(mapping([&p, &y], model_det), Mapping::Unknown);
    }

    #[test]
    fn only_the_other_axis_moving_is_said() {
        let r = judge(&readings([0.0, 1200.0], 0.0, [0.0; 2]), WINDOW, 0, 2.0, CPR).unwrap();
        assert_eq!(r.verdict, Verdict::OtherAxis, "{r:?}");
    }

    #[test]
    fn noise_and_drift_are_not_motion() {
        // ±3 counts of jitter and a steady drift of 40 counts/s on yaw, no pulse response.
        let r = judge(&readings([0.0, 0.0], 3.0, [0.0, 40.0]), WINDOW, 1, 2.0, CPR).unwrap();
        assert_eq!(r.verdict, Verdict::NoMotion, "{r:?}");
        assert!(
            r.motion[1]
                .to_string()
                .starts_with("did not move (below noise")
        );
        // The same jitter with a real response of 50 counts clears it.
        let r = judge(
            &readings([0.0, 200.0], 3.0, [0.0, 40.0]),
            WINDOW,
            1,
            2.0,
            CPR,
        )
        .unwrap();
        assert_eq!(r.verdict, Verdict::Ok, "{r:?}");
    }

    #[test]
    fn a_beam_swinging_back_is_not_mistaken_for_the_pulse() {
        // Pitch still falling back from an earlier pulse (curved: −150 counts/s²); the
        // yaw pulse moves yaw, and pushes pitch 12 counts (3 counts/s² … ) up.
        let r: Vec<Reading> = (0..1000)
            .map(|i| {
                let t = i as f64 * 1e-3;
                let on = (t - 0.5).max(0.0);
                (
                    [t, 0.0][0],
                    [
                        (-75.0 * t * t + 48.0 * on * on).round(),
                        (800.0 * on * on).round(),
                    ],
                )
            })
            .collect();
        let got = judge(&r, WINDOW, 1, 2.0, CPR).unwrap();
        assert_eq!(got.verdict, Verdict::Ok, "{got:?}");
        let Motion::Moved { counts, .. } = got.motion[0] else {
            panic!("{got:?}")
        };
        assert!((counts - 12.0).abs() < 1.5, "{got:?}");
    }

    #[test]
    fn too_few_readings_is_no_verdict() {
        let r = readings([400.0, 0.0], 0.0, [0.0; 2]);
        assert!(judge(&r, [0.002, 0.999], 0, 2.0, CPR).is_none());
        assert!(judge(&r, [0.998, 0.999], 0, 2.0, CPR).is_none());
    }
}
