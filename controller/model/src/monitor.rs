//! The identification monitor: a per-sample verdict on whether the gain
//! estimates can be trusted yet — *learning*, *identified* or *lost*.
//!
//! With the paper's `Q`, `R` the filter's own uncertainty is not calibrated: the
//! gain block of `P` stays thousands of times the gains themselves (√P₄₄/k̂ ≈ 3000
//! on Case 2, converged or not) and the NIS is ~1e-11 (R = 4·10⁶ is a tuning knob,
//! not the sensor's noise). Neither can say "within 2 %". What does tell is the
//! estimate's own history and the excitation that drives it:
//!
//! - *identified*: every identified gain has moved less than [`CONVERGED_CHANGE`]
//!   (relative) over the last [`WINDOW_S`], continuously for [`HOLD_S`], while
//!   both voltages vary (excitation, below) — an estimate that has stopped moving
//!   under excitation has converged;
//! - *lost*: the excitation (the standard deviation of each applied voltage over
//!   an exponential window of [`EXCITATION_TAU_S`]) has been under
//!   [`MIN_EXCITATION_V`] for [`LOW_EXCITATION_S`] (a constant reference: the gains
//!   are unobservable and only hold), or an identified estimate drifts by more than
//!   [`DRIFT_CHANGE`] over the window;
//! - *consistent*: a still estimate can still be wrong (a stable bias: unmodelled
//!   friction, cross gains or damping off the model). The FL law built on exact
//!   gains tracks its reference to round-off, and a gain error ε shows as a
//!   tracking error of about a third of ε times the reference's swing. So
//!   *identified* also needs the measured tracking error (`y − ref`, both low-passed
//!   with [`TRACKING_LP_S`] so that sensor noise averages out), RMS over an
//!   exponential window of [`TRACKING_TAU_S`], to be under
//!   [`MAX_TRACKING_RATIO`] of the reference's own standard deviation on both axes;
//!   an *identified* verdict whose ratio rises past [`LOST_TRACKING_RATIO`] is *lost*;
//! - *learning* otherwise, and again after *lost* once the voltages vary and the
//!   estimates move less than [`DRIFT_CHANGE`] over the window.
//!
//! The monitor advances only while the filter learns (armed): a held estimate is
//! not evidence. With `ekf.identify = "none"` nothing is identified and the verdict
//! stays *learning*. Thresholds are calibrated in docs/tuning.md.

use serde::{Deserialize, Serialize};

/// Spacing of the gain snapshots the window is made of (s).
pub const SNAPSHOT_S: f64 = 0.25;
/// Length of the window over which the estimates' change is measured (s).
pub const WINDOW_S: f64 = 3.0;
/// Largest relative change (max − min over the window, over the current value)
/// of every identified gain for it to count as converged.
pub const CONVERGED_CHANGE: f64 = 0.005;
/// How long the converged condition must hold before saying *identified* (s).
pub const HOLD_S: f64 = 2.0;
/// An identified gain changing more than this over the window is drifting: *lost*.
pub const DRIFT_CHANGE: f64 = 0.03;
/// Time constant of the excitation estimate (s).
pub const EXCITATION_TAU_S: f64 = 1.5;
/// Standard deviation of each voltage below which the gains are not excited (V).
pub const MIN_EXCITATION_V: f64 = 1e-3;
/// How long the excitation must be low before saying *lost* (s).
pub const LOW_EXCITATION_S: f64 = 5.0;

/// Time constant of the low-pass applied to the measured angle and the reference
/// before they are compared (s): noise averages down by `√(dt / 2τ)`.
pub const TRACKING_LP_S: f64 = 0.5;
/// Largest RMS tracking error, as a fraction of the reference's standard deviation,
/// with which a still estimate counts as *identified* (each axis).
pub const MAX_TRACKING_RATIO: f64 = 0.006;
/// An *identified* verdict whose tracking ratio exceeds this is *lost*.
pub const LOST_TRACKING_RATIO: f64 = 0.01;
/// Time constant of the window the RMS tracking error is taken over (s): short,
/// because the law's slow closed-loop pole (≈ 4 s with the paper's k₁, k₂) keeps
/// an old transient in any long window after the gains are right.
pub const TRACKING_TAU_S: f64 = 0.5;

const RING: usize = (WINDOW_S / SNAPSHOT_S) as usize + 1;

/// The verdict.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IdState {
    #[default]
    Learning,
    Identified,
    Lost,
}

impl IdState {
    /// The name in the CSV, the JSON and the status lines (the serde name; the
    /// MAVLink side's table carries the same names, `daemon::telemetry` binds them).
    pub fn name(self) -> &'static str {
        match self {
            IdState::Learning => "learning",
            IdState::Identified => "identified",
            IdState::Lost => "lost",
        }
    }
}

impl std::fmt::Display for IdState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Clone, Debug)]
pub struct IdMonitor {
    state: IdState,
    /// Learning time the monitor has seen (s).
    t: f64,
    /// Gain snapshots, every [`SNAPSHOT_S`]; `filled` of them valid.
    ring: [[f64; 4]; RING],
    /// Per gain, the smallest and largest value in `ring` (kept when a snapshot is
    /// taken, so a sample does not scan the ring).
    ring_lo: [f64; 4],
    ring_hi: [f64; 4],
    next: usize,
    filled: usize,
    since_snapshot: f64,
    mean_u: [f64; 2],
    var_u: [f64; 2],
    converged_for: f64,
    low_excitation_for: f64,
    identified_at: Option<f64>,
    /// The latest measured angles and reference, `[θ, ψ]` (see [`IdMonitor::observe`]).
    y: [f64; 2],
    r: [f64; 2],
    tracking: Tracking,
}

/// The tracking-consistency measure: RMS of the low-passed `y − ref` over the
/// reference's standard deviation, per axis (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct Tracking {
    started: bool,
    /// Low-passed `y` and `r`.
    y_lp: [f64; 2],
    r_lp: [f64; 2],
    /// Windowed mean square of `y_lp − r_lp`; windowed mean and variance of `r`.
    track_sq: [f64; 2],
    mean_r: [f64; 2],
    var_r: [f64; 2],
}

impl Tracking {
    /// One sample `dt` after the last: measured angles `y`, reference `r`.
    pub fn step(&mut self, dt: f64, y: [f64; 2], r: [f64; 2]) {
        if !std::mem::replace(&mut self.started, true) {
            self.y_lp = y;
            self.r_lp = r;
            self.mean_r = r;
        }
        let lp = (dt / TRACKING_LP_S).min(1.0);
        let at = (dt / TRACKING_TAU_S).min(1.0);
        let a = (dt / EXCITATION_TAU_S).min(1.0);
        for i in 0..2 {
            self.y_lp[i] += lp * (y[i] - self.y_lp[i]);
            self.r_lp[i] += lp * (r[i] - self.r_lp[i]);
            let e = self.y_lp[i] - self.r_lp[i];
            self.track_sq[i] += at * (e * e - self.track_sq[i]);
            let d = r[i] - self.mean_r[i];
            self.mean_r[i] += a * d;
            self.var_r[i] = (1.0 - a) * (self.var_r[i] + a * d * d);
        }
    }

    /// Per axis; infinite for a reference that does not move.
    pub fn ratio(&self) -> [f64; 2] {
        std::array::from_fn(|i| {
            let sd = self.var_r[i].sqrt();
            if sd > 0.0 {
                self.track_sq[i].sqrt() / sd
            } else {
                f64::INFINITY
            }
        })
    }
}

impl Default for IdMonitor {
    fn default() -> Self {
        Self {
            state: IdState::Learning,
            t: 0.0,
            ring: [[0.0; 4]; RING],
            ring_lo: [0.0; 4],
            ring_hi: [0.0; 4],
            next: 0,
            filled: 0,
            since_snapshot: 0.0,
            mean_u: [0.0; 2],
            var_u: [0.0; 2],
            converged_for: 0.0,
            low_excitation_for: 0.0,
            identified_at: None,
            y: [0.0; 2],
            r: [0.0; 2],
            tracking: Tracking::default(),
        }
    }
}

impl IdMonitor {
    pub fn state(&self) -> IdState {
        self.state
    }

    /// Learning time at which the verdict last became *identified* (s).
    pub fn identified_at_s(&self) -> Option<f64> {
        self.identified_at
    }

    /// The excitation estimate: the standard deviation of each voltage (V).
    pub fn excitation_v(&self) -> [f64; 2] {
        [self.var_u[0].sqrt(), self.var_u[1].sqrt()]
    }

    /// The measured angles `y` and the reference `r` of this sample, `[θ, ψ]`; used
    /// by the next [`IdMonitor::step`].
    pub fn observe(&mut self, y: [f64; 2], r: [f64; 2]) {
        self.y = y;
        self.r = r;
    }

    /// RMS tracking error over the reference's standard deviation, per axis
    /// (infinite for a reference that does not move).
    pub fn tracking_ratio(&self) -> [f64; 2] {
        self.tracking.ratio()
    }

    /// One prediction step of `dt` with the applied voltage `u`; `gains` are the
    /// current `[k_pp, k_yy, k_py, k_yp]`, of which the first `identified` are
    /// estimated (2 for "direct", 4 for "all").
    pub fn step(&mut self, dt: f64, u: [f64; 2], gains: [f64; 4], identified: usize) {
        if !(dt.is_finite() && dt > 0.0) || identified == 0 {
            return;
        }
        self.t += dt;
        let a = (dt / EXCITATION_TAU_S).min(1.0);
        for ((u, mean), var) in u.iter().zip(&mut self.mean_u).zip(&mut self.var_u) {
            let d = u - *mean;
            *mean += a * d;
            *var = (1.0 - a) * (*var + a * d * d);
        }
        let excited = self.var_u.iter().all(|v| *v >= MIN_EXCITATION_V.powi(2));
        self.tracking.step(dt, self.y, self.r);
        let ratio = self.tracking_ratio();
        let consistent = ratio.iter().all(|r| *r <= MAX_TRACKING_RATIO);
        let inconsistent = ratio.iter().any(|r| r.is_nan() || *r > LOST_TRACKING_RATIO);
        self.low_excitation_for = if excited {
            0.0
        } else {
            self.low_excitation_for + dt
        };

        self.since_snapshot += dt;
        if self.since_snapshot + 1e-12 >= SNAPSHOT_S {
            self.since_snapshot = 0.0;
            self.ring[self.next] = gains;
            self.next = (self.next + 1) % RING;
            self.filled = (self.filled + 1).min(RING);
            for i in 0..4 {
                let (lo, hi) = self.ring[..self.filled]
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
                        (lo.min(s[i]), hi.max(s[i]))
                    });
                self.ring_lo[i] = lo;
                self.ring_hi[i] = hi;
            }
        }
        let change = self.change(&gains[..identified]);
        self.converged_for = if excited && consistent && change <= CONVERGED_CHANGE {
            self.converged_for + dt
        } else {
            0.0
        };

        self.state = match self.state {
            _ if self.low_excitation_for >= LOW_EXCITATION_S => IdState::Lost,
            IdState::Identified if change > DRIFT_CHANGE || inconsistent => IdState::Lost,
            IdState::Identified => IdState::Identified,
            IdState::Lost if !excited || change > DRIFT_CHANGE => IdState::Lost,
            _ if self.converged_for >= HOLD_S => {
                self.identified_at = Some(self.t);
                IdState::Identified
            }
            _ => IdState::Learning,
        };
    }

    /// The largest relative spread of the identified gains over the window
    /// (infinite until the window is full).
    fn change(&self, gains: &[f64]) -> f64 {
        if self.filled < RING {
            return f64::INFINITY;
        }
        let mut worst: f64 = 0.0;
        for (i, g) in gains.iter().enumerate() {
            let (lo, hi) = (self.ring_lo[i].min(*g), self.ring_hi[i].max(*g));
            worst = worst.max((hi - lo) / g.abs().max(f64::MIN_POSITIVE));
        }
        worst
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(
        m: &mut IdMonitor,
        seconds: f64,
        u: impl Fn(f64) -> [f64; 2],
        g: impl Fn(f64) -> [f64; 4],
    ) {
        let dt = 1e-3;
        let t0 = m.t;
        for k in 0..(seconds / dt) as usize {
            let t = t0 + k as f64 * dt;
            // Perfect tracking of a moving reference.
            let r = [0.03 * (1.3 * t).sin(), 0.03 * (0.6 * t).sin()];
            m.observe(r, r);
            m.step(dt, u(t), g(t), 2);
        }
    }

    fn sine(t: f64) -> [f64; 2] {
        [0.2 * (1.3 * t).sin(), 0.2 * (0.6 * t).cos()]
    }

    #[test]
    fn a_still_estimate_under_excitation_is_identified_after_the_hold() {
        let mut m = IdMonitor::default();
        run(&mut m, 20.0, sine, |_| [0.02, 0.015, 0.0098, 0.0095]);
        assert_eq!(m.state(), IdState::Identified);
        let at = m.identified_at_s().unwrap();
        assert!(
            (WINDOW_S + HOLD_S - 0.01..WINDOW_S + HOLD_S + 0.3).contains(&at),
            "{at}"
        );
    }

    #[test]
    fn a_moving_estimate_is_still_learning_and_a_drift_is_lost() {
        let mut m = IdMonitor::default();
        run(&mut m, 20.0, sine, |t| {
            [0.02 * (1.0 + 0.01 * t), 0.015, 0.0, 0.0]
        });
        assert_eq!(m.state(), IdState::Learning);
        run(&mut m, 10.0, sine, |_| [0.02, 0.015, 0.0, 0.0]);
        assert_eq!(m.state(), IdState::Identified);
        let t1 = m.t;
        run(&mut m, 5.0, sine, |t| {
            [0.02 * (1.0 + 0.05 * (t - t1)), 0.015, 0.0, 0.0]
        });
        assert_eq!(m.state(), IdState::Lost);
    }

    #[test]
    fn a_still_estimate_that_does_not_track_is_not_identified() {
        let mut m = IdMonitor::default();
        let dt = 1e-3;
        for k in 0..20_000 {
            let t = k as f64 * dt;
            let r = [0.03 * (1.3 * t).sin(), 0.03 * (0.6 * t).sin()];
            // 2 % of the swing off on pitch: a biased estimate.
            let y = [r[0] * 1.02 + 0.0006 * (1.3 * t).cos(), r[1]];
            m.observe(y, r);
            m.step(dt, sine(t), [0.02, 0.015, 0.0, 0.0], 2);
        }
        assert_eq!(m.state(), IdState::Learning);
        assert!(m.tracking_ratio()[0] > MAX_TRACKING_RATIO);
        assert!(m.tracking_ratio()[1] < 1e-9);
    }

    #[test]
    fn no_excitation_is_lost_and_excitation_brings_learning_back() {
        let mut m = IdMonitor::default();
        run(&mut m, 20.0, sine, |_| [0.02, 0.015, 0.0, 0.0]);
        assert_eq!(m.state(), IdState::Identified);
        run(&mut m, 30.0, |_| [0.1, 0.0], |_| [0.02, 0.015, 0.0, 0.0]);
        assert_eq!(m.state(), IdState::Lost);
        run(&mut m, 1.0, sine, |_| [0.02, 0.015, 0.0, 0.0]);
        assert_eq!(m.state(), IdState::Learning);
        run(&mut m, 5.0, sine, |_| [0.02, 0.015, 0.0, 0.0]);
        assert_eq!(m.state(), IdState::Identified);
    }
}
