//! The filter itself: state, covariance, the update and the prediction.

// The covariance kernels index rows and columns of fixed arrays by design: the
// indices are the structure (which rows of F change), iterators would hide it.
#![allow(clippy::needless_range_loop, clippy::manual_memcpy)]

use nalgebra::Vector2;
use serde::Serialize;

use super::config::{EkfConfig, MAX_SPLIT_STEPS, MAX_STATES, Mat, PAPER_RATE_HZ, Vect};
use super::friction::{Friction, FrictionAt};
use super::kernels::{predict_cov, update_cov};
use crate::model::{Input, Linearized, Params, SinCosNear, State};

/// Why the filter can no longer be trusted.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum EkfFault {
    #[error("EKF state is not finite")]
    NonFiniteState,
    #[error("EKF covariance is not finite or lost positive variance")]
    BadCovariance,
    #[error("EKF covariance trace {0:.3e} exceeds the divergence limit")]
    Diverged(f64),
}

/// What one measurement update did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Innovation {
    /// `ỹ = y − h(x̂)`, eq. 21.
    pub residual: Vector2<f64>,
    /// Normalised innovation squared `ỹᵀ S⁻¹ ỹ`: χ² with 2 degrees of freedom when
    /// the filter is consistent.
    pub nis: f64,
    /// The diagonal of the innovation covariance `S = H P Hᵀ + R` the update
    /// used: `residual[i]² / variance[i]` is axis `i`'s own NIS (χ² with 1 degree
    /// of freedom), the per-axis check of the filter's tuning.
    pub variance: Vector2<f64>,
}

/// A parameter the filter can estimate; each enters one acceleration row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamKind {
    KPp,
    KYy,
    KPy,
    KYp,
    /// Coulomb friction torque on pitch.
    FrictionP,
    /// Coulomb friction torque on yaw.
    FrictionY,
}

impl ParamKind {
    const ALL: [ParamKind; 6] = [
        ParamKind::KPp,
        ParamKind::KYy,
        ParamKind::KPy,
        ParamKind::KYp,
        ParamKind::FrictionP,
        ParamKind::FrictionY,
    ];

    fn slot(self) -> usize {
        self as usize
    }

    /// Enters the pitch acceleration (row 1) or else the yaw one (row 3).
    fn is_pitch(self) -> bool {
        matches!(self, ParamKind::KPp | ParamKind::KPy | ParamKind::FrictionP)
    }
}

/// All four gains.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Gains {
    pub k_pp: f64,
    pub k_yy: f64,
    pub k_py: f64,
    pub k_yp: f64,
}

#[derive(Clone, Debug)]
pub struct Ekf {
    /// The known part of the model; its gains are replaced by the estimates.
    model: Params,
    /// `[θ, θ̇, ψ, ψ̇, params…]`; only the first `n` entries are used.
    x: Vect,
    p: Mat,
    n: usize,
    /// What `x[4..n]` are.
    kinds: [ParamKind; MAX_STATES - 4],
    /// Per parameter slot, its state index, or 0 when it is not a state.
    index: [u8; 6],
    /// `1/J_p` of the model (the gains, which change, do not enter it).
    inv_jp: f64,
    /// Every parameter's current value (`k_pp, k_yy, k_py, k_yp, f_p, f_y`): the
    /// estimate for those that are states, the held value for the others.
    values: [f64; 6],
    /// Continuous process noise intensity `Q_c` per state (per second).
    q_c: Vect,
    /// Continuous measurement noise intensity `R_c` (θ, ψ) (times seconds).
    r_c: [f64; 2],
    /// `R_k` for an update after `r_k_dt` of prediction (NaN: none yet).
    r_k: [f64; 2],
    r_k_dt: f64,
    /// Nominal sample period: the longest prediction step, and `R_k`'s period
    /// before the first prediction.
    nominal_dt: f64,
    /// Time predicted since the last measurement update.
    since_update: f64,
    cfg: EkfConfig,
    /// Parameters are learnt only while this is set (see [`Ekf::set_learning`]).
    learning: bool,
    /// `sin θ̂`, `cos θ̂`, shared by the law and the prediction of a sample and
    /// carried from one sample to the next.
    trig: SinCosNear,
}

impl Ekf {
    /// A filter starting at `cfg.x0` with the model's gains as the initial guess,
    /// at the paper's 1 kHz nominal rate (see [`Ekf::set_nominal_period`]).
    pub fn new(model: Params, cfg: EkfConfig) -> Self {
        let mut ekf = Self {
            model,
            x: [0.0; MAX_STATES],
            p: [[0.0; MAX_STATES]; MAX_STATES],
            n: 4,
            kinds: [ParamKind::KPp; MAX_STATES - 4],
            index: [0; 6],
            inv_jp: 1.0 / model.pitch_inertia(),
            values: [
                model.k_pp,
                model.k_yy,
                model.k_py,
                model.k_yp,
                cfg.friction_torque[0],
                cfg.friction_torque[1],
            ],
            q_c: [0.0; MAX_STATES],
            r_c: [0.0; 2],
            r_k: [0.0; 2],
            r_k_dt: f64::NAN,
            nominal_dt: 1.0 / PAPER_RATE_HZ,
            since_update: 0.0,
            cfg,
            learning: true,
            trig: SinCosNear::default(),
        };
        ekf.x[..4].copy_from_slice(&cfg.x0);
        for i in 0..4 {
            ekf.p[i][i] = cfg.p0_diag[i];
        }
        ekf.relayout(cfg);
        ekf.retune(cfg);
        ekf
    }

    pub fn config(&self) -> &EkfConfig {
        &self.cfg
    }

    /// Sets the nominal sample period (s): predictions are split into steps no
    /// longer than it.
    pub fn set_nominal_period(&mut self, dt: f64) {
        if dt.is_finite() && dt > 0.0 {
            self.nominal_dt = dt;
        }
    }

    pub fn nominal_period(&self) -> f64 {
        self.nominal_dt
    }

    /// `(sin θ̂, cos θ̂)` (within a few ulps of `sin_cos`, see [`SinCosNear`]).
    pub fn sin_cos_theta(&mut self) -> (f64, f64) {
        self.trig.at(self.x[0])
    }

    /// Number of states (4, plus the identified parameters).
    pub fn dim(&self) -> usize {
        self.n
    }

    /// `[θ̂, θ̂̇, ψ̂, ψ̂̇]`.
    pub fn state(&self) -> State {
        State::new(self.x[0], self.x[1], self.x[2], self.x[3])
    }

    /// The whole state vector, `dim()` entries.
    pub fn augmented_state(&self) -> &[f64] {
        &self.x[..self.n]
    }

    /// What each state after the first four is.
    pub fn param_kinds(&self) -> &[ParamKind] {
        &self.kinds[..self.n - 4]
    }

    /// `(k̂_pp, k̂_yy)`.
    pub fn gains(&self) -> (f64, f64) {
        (self.values[0], self.values[1])
    }

    /// All four gains (estimated or held).
    pub fn all_gains(&self) -> Gains {
        Gains {
            k_pp: self.values[0],
            k_yy: self.values[1],
            k_py: self.values[2],
            k_yp: self.values[3],
        }
    }

    /// The Coulomb friction torques `[f_p, f_y]` of the model: the estimates with
    /// `friction`, else the configured `friction_torque`.
    pub fn friction(&self) -> [f64; 2] {
        if self.cfg.friction {
            [self.values[4], self.values[5]]
        } else {
            self.cfg.friction_torque
        }
    }

    /// `P[i][j]`, `i, j < dim()`.
    pub fn covariance_entry(&self, i: usize, j: usize) -> f64 {
        self.p[i][j]
    }

    /// The variance of a parameter, if it is a state.
    pub fn param_variance(&self, kind: ParamKind) -> Option<f64> {
        self.index_of(kind).map(|i| self.p[i][i])
    }

    pub fn trace_p(&self) -> f64 {
        (0..self.n).map(|i| self.p[i][i]).sum()
    }

    /// The model with the current gain estimates: what the FL law should use.
    pub fn params(&self) -> Params {
        Params {
            k_pp: self.values[0],
            k_yy: self.values[1],
            k_py: self.values[2],
            k_yp: self.values[3],
            ..self.model
        }
    }

    /// Restart from `x0` with the initial gain guess and `P₀` (after a device reboot).
    pub fn reset(&mut self) {
        let dt = self.nominal_dt;
        *self = Self::new(self.model, self.cfg);
        self.nominal_dt = dt;
    }

    /// Retunes the filter between two samples: `Q`, `R`, identification, friction
    /// and the ranges take effect from the next step; the estimate and `P` carry on
    /// (`x0` and `P₀` only matter at the next reset, or for a parameter that
    /// becomes a state now).
    pub fn retune(&mut self, cfg: EkfConfig) {
        if cfg.identify != self.cfg.identify || cfg.friction != self.cfg.friction {
            self.relayout(cfg);
        }
        self.cfg = cfg;
        let per_s = PAPER_RATE_HZ;
        for i in 0..4 {
            self.q_c[i] = cfg.q_diag[i] * per_s;
        }
        for i in 4..self.n {
            let q = match self.kinds[i - 4] {
                ParamKind::KPp => cfg.q_diag[4],
                ParamKind::KYy => cfg.q_diag[5],
                ParamKind::KPy => cfg.q_cross[0],
                ParamKind::KYp => cfg.q_cross[1],
                ParamKind::FrictionP => cfg.q_friction[0],
                ParamKind::FrictionY => cfg.q_friction[1],
            };
            self.q_c[i] = q * per_s;
        }
        self.r_c = [cfg.r_diag[0] / per_s, cfg.r_diag[1] / per_s];
        self.r_k_dt = f64::NAN;
        self.constrain();
        self.store_values();
    }

    /// Which parameters are states under `cfg`.
    fn layout(cfg: &EkfConfig) -> Vec<ParamKind> {
        let mut kinds = Vec::with_capacity(6);
        kinds.extend_from_slice(&ParamKind::ALL[..cfg.identify.gain_count()]);
        if cfg.friction {
            kinds.extend([ParamKind::FrictionP, ParamKind::FrictionY]);
        }
        kinds
    }

    /// Rebuilds the state vector for `cfg`'s parameters: states and parameters
    /// kept keep their values and covariance; a new parameter state starts from
    /// its current (held) value with its `P₀`, uncorrelated.
    fn relayout(&mut self, cfg: EkfConfig) {
        let kinds = Self::layout(&cfg);
        let old_index: Vec<Option<usize>> = (0..4)
            .map(Some)
            .chain(kinds.iter().map(|k| self.index_of(*k)))
            .collect();
        let n = 4 + kinds.len();
        let mut x = [0.0; MAX_STATES];
        let mut p = [[0.0; MAX_STATES]; MAX_STATES];
        for (i, oi) in old_index.iter().enumerate() {
            x[i] = match oi {
                Some(o) => self.x[*o],
                None => self.values[kinds[i - 4].slot()],
            };
            for (j, oj) in old_index.iter().enumerate() {
                p[i][j] = match (oi, oj) {
                    (Some(a), Some(b)) => self.p[*a][*b],
                    _ if i == j => p0_of(&cfg, kinds[i - 4]),
                    _ => 0.0,
                };
            }
        }
        self.x = x;
        self.p = p;
        self.n = n;
        self.index = [0; 6];
        for (i, k) in kinds.iter().enumerate() {
            self.kinds[i] = *k;
            self.index[k.slot()] = (i + 4) as u8;
            // The covariance kernels rely on it: pitch parameters sit at even
            // indices, yaw ones at odd (`ParamKind::ALL` alternates, two at a time).
            debug_assert_eq!(k.is_pitch(), (i + 4) % 2 == 0);
        }
    }

    fn index_of(&self, kind: ParamKind) -> Option<usize> {
        match self.index[kind.slot()] {
            0 => None,
            i => Some(usize::from(i)),
        }
    }

    /// Pauses (`false`) or resumes parameter identification. With the motors off the
    /// gains are unobservable (they multiply a zero voltage): learning then would
    /// only let `Q` inflate their variance and the noise walk them off. Paused, the
    /// parameters and their variance hold while the four states are still filtered.
    pub fn set_learning(&mut self, on: bool) {
        self.learning = on;
    }

    pub fn learning(&self) -> bool {
        self.learning
    }

    /// Forgets the state estimate (a new encoder zero after a device reboot) but
    /// keeps what was learnt of the parameters.
    pub fn reset_state(&mut self) {
        let x0 = self.cfg.x0;
        self.restart_state(x0);
    }

    /// Restarts the four states at `[θ, θ̇, ψ, ψ̇] = x` with `P₀` (after a gap too
    /// long to predict across), keeping the parameters and their covariance.
    pub fn restart_state(&mut self, x: [f64; 4]) {
        self.x[..4].copy_from_slice(&x);
        for i in 0..self.n {
            for j in 0..self.n {
                if i < 4 || j < 4 {
                    self.p[i][j] = if i == j { self.cfg.p0_diag[i] } else { 0.0 };
                }
            }
        }
        self.since_update = 0.0;
    }

    /// Time update over `dt` with the voltage actually applied (held constant),
    /// in steps no longer than the nominal period.
    pub fn predict(&mut self, u: &Input, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        if dt <= self.nominal_dt {
            // One step (what the split below gives too, without its divisions).
            self.predict_step(u, dt);
        } else {
            // A sample a hair late must not cost a second step.
            let steps = ((dt / self.nominal_dt) * (1.0 - 1e-9)).ceil().max(1.0);
            let steps = (steps as usize).min(MAX_SPLIT_STEPS);
            let h = dt / steps as f64;
            for _ in 0..steps {
                self.predict_step(u, h);
            }
        }
        self.since_update += dt;
    }

    fn predict_step(&mut self, u: &Input, h: f64) {
        match self.n {
            4 => self.predict_n::<4>(u, h),
            6 => self.predict_n::<6>(u, h),
            8 => self.predict_n::<8>(u, h),
            _ => self.predict_n::<10>(u, h),
        }
    }

    fn predict_n<const N: usize>(&mut self, u: &Input, h: f64) {
        let params = self.params();
        let x = self.state();
        let (s, c) = self.sin_cos_theta();
        let (lin, friction) = match self.friction_model() {
            None => (
                params.rk4_linearized(&x, u, h, s, c, self.inv_jp, [0.0; 2], |_| [0.0; 2]),
                None,
            ),
            Some(f) => {
                let at_x = f.at(&x);
                let lin = params
                    .rk4_linearized(&x, u, h, s, c, self.inv_jp, at_x.torque, |xs| f.torques(xs));
                (lin, Some(at_x))
            }
        };
        let (a1, a3) = self.augmented_rows::<N>(&lin, friction.as_ref(), u);
        self.x[..4].copy_from_slice(lin.x_next.as_slice());
        predict_cov::<N>(&mut self.p, &a1, &a3, h);
        let q_rows = if self.learning { N } else { 4 };
        for i in 0..q_rows {
            self.p[i][i] += self.q_c[i] * h;
        }
    }

    /// Rows 1 and 3 of the continuous Jacobian `A = ∂ẋ_e/∂x_e` (rows 0 and 2 are
    /// the unit rows `θ̇`, `ψ̇`; the parameter rows are zero). Every parameter
    /// column has one entry: in row 1 for a pitch parameter, in row 3 for yaw.
    #[cfg(test)]
    fn jacobian_rows<const N: usize>(
        &self,
        params: &Params,
        friction: Option<&Friction>,
        x: &State,
        u: &Input,
        (s, c): (f64, f64),
    ) -> (Vect, Vect) {
        let at_x = friction.map(|f| f.at(x));
        let extra = at_x.map_or([0.0; 2], |f| f.torque);
        let lin = params.rk4_linearized(x, u, 1e-3, s, c, self.inv_jp, extra, |_| extra);
        self.augmented_rows::<N>(&lin, at_x.as_ref(), u)
    }

    /// [`Ekf::jacobian_rows`] from the model's rows at `x` (which include the
    /// friction torque's θ-dependence through `J_y(θ)`) and the friction there.
    fn augmented_rows<const N: usize>(
        &self,
        lin: &Linearized,
        friction: Option<&FrictionAt>,
        u: &Input,
    ) -> (Vect, Vect) {
        let (mut a1, mut a3) = ([0.0; MAX_STATES], [0.0; MAX_STATES]);
        a1[..4].copy_from_slice(&lin.a1);
        a3[..4].copy_from_slice(&lin.a3);
        let (inv_jp, inv_jy) = (self.inv_jp, lin.inv_jy);
        if let Some(fr) = friction {
            a1[1] += fr.d_rate[0] * inv_jp;
            a3[3] += fr.d_rate[1] * inv_jy;
        }
        for i in 4..N {
            let g = match self.kinds[i - 4] {
                ParamKind::KPp | ParamKind::KYp => u[0],
                ParamKind::KYy | ParamKind::KPy => u[1],
                ParamKind::FrictionP => friction.map_or(0.0, |f| -f.sign[0]),
                ParamKind::FrictionY => friction.map_or(0.0, |f| -f.sign[1]),
            };
            // Pitch parameters sit at even indices (see `relayout`).
            if i % 2 == 0 {
                a1[i] = g * inv_jp;
            } else {
                a3[i] = g * inv_jy;
            }
        }
        (a1, a3)
    }

    /// Measurement update with `y = [θ, ψ]` (eq. 22: `h(x) = [x₁, x₃]`), with
    /// `R_k = R_c / Δt`, `Δt` the time predicted since the last update.
    pub fn update(&mut self, y: &Vector2<f64>) -> Innovation {
        let dt = if self.since_update > 0.0 {
            self.since_update
        } else {
            self.nominal_dt
        };
        self.since_update = 0.0;
        if dt != self.r_k_dt {
            // Almost always the nominal period: the division is cached.
            let inv_dt = 1.0 / dt;
            self.r_k = [self.r_c[0] * inv_dt, self.r_c[1] * inv_dt];
            self.r_k_dt = dt;
        }
        let r = self.r_k;
        let residual = [y[0] - self.x[0], y[1] - self.x[2]];
        let variance = Vector2::new(self.p[0][0] + r[0], self.p[2][2] + r[1]);
        let (nis, ok) = match self.n {
            4 => self.update_n::<4>(residual, r),
            6 => self.update_n::<6>(residual, r),
            8 => self.update_n::<8>(residual, r),
            _ => self.update_n::<10>(residual, r),
        };
        if ok {
            self.constrain();
            self.store_values();
        }
        Innovation {
            residual: Vector2::new(residual[0], residual[1]),
            nis,
            variance,
        }
    }

    fn update_n<const N: usize>(&mut self, e: [f64; 2], r: [f64; 2]) -> (f64, bool) {
        // H picks states 0 and 2: P Hᵀ is two columns of P, H P Hᵀ a 2×2 minor.
        let p = &mut self.p;
        let (s00, s01, s11) = (p[0][0] + r[0], p[0][2], p[2][2] + r[1]);
        let det = s00 * s11 - s01 * s01;
        if !(det.is_finite() && det > 0.0) {
            return (f64::INFINITY, false);
        }
        let inv_det = 1.0 / det;
        let (i00, i01, i11) = (s11 * inv_det, -s01 * inv_det, s00 * inv_det);
        // The two columns of P Hᵀ are rows 0 and 2 of P (P is symmetric); kept
        // as separate arrays (not pairs) so that the loops below vectorise.
        let pht = [p[0], p[2]];
        let mut k = [[0.0; MAX_STATES]; 2];
        let gain_rows = if self.learning { N } else { 4 };
        for i in 0..gain_rows {
            k[0][i] = pht[0][i] * i00 + pht[1][i] * i01;
            k[1][i] = pht[0][i] * i01 + pht[1][i] * i11;
        }
        for i in 0..N {
            self.x[i] += k[0][i] * e[0] + k[1][i] * e[1];
        }
        update_cov::<N>(p, &pht, &k, [s00, s01, s11]);
        let nis = e[0] * (i00 * e[0] + i01 * e[1]) + e[1] * (i01 * e[0] + i11 * e[1]);
        (nis, true)
    }

    /// Checks that the estimate can still be trusted.
    pub fn health(&self) -> Result<(), EkfFault> {
        if !self.x[..self.n].iter().all(|v| v.is_finite()) {
            return Err(EkfFault::NonFiniteState);
        }
        let trace = self.trace_p();
        if !trace.is_finite() || (0..self.n).any(|i| self.p[i][i] < 0.0) {
            return Err(EkfFault::BadCovariance);
        }
        if trace > self.cfg.max_trace {
            return Err(EkfFault::Diverged(trace));
        }
        Ok(())
    }

    fn store_values(&mut self) {
        for i in 4..self.n {
            self.values[self.kinds[i - 4].slot()] = self.x[i];
        }
    }

    /// Keeps the parameter states in their ranges and `det B` away from a sign change.
    fn constrain(&mut self) {
        for i in 4..self.n {
            let [lo, hi] = self.range(self.kinds[i - 4]);
            if self.x[i].is_finite() {
                self.x[i] = self.x[i].clamp(lo, hi);
            }
        }
        let g = |k: ParamKind, me: &Self| me.index_of(k).map_or(me.values[k.slot()], |i| me.x[i]);
        let direct = g(ParamKind::KPp, self) * g(ParamKind::KYy, self);
        let cross = g(ParamKind::KPy, self) * g(ParamKind::KYp, self);
        let limit = (1.0 - self.cfg.min_det_fraction) * direct;
        if !(cross > limit && direct > 0.0) {
            return;
        }
        // Too close to det B = 0: scale the estimated direct gains up and the
        // estimated cross gains down (geometrically, ratios kept) until the
        // cross product is exactly (1 − margin) of the direct one.
        let ratio = cross / limit;
        let estimated = |k: ParamKind| self.index_of(k).is_some();
        let n_direct = [ParamKind::KPp, ParamKind::KYy]
            .iter()
            .filter(|k| estimated(**k))
            .count();
        let n_cross = [ParamKind::KPy, ParamKind::KYp]
            .iter()
            .filter(|k| estimated(**k))
            .count();
        if n_direct + n_cross == 0 {
            return;
        }
        let per_factor = ratio.powf(1.0 / (n_direct + n_cross) as f64);
        for kind in [ParamKind::KPp, ParamKind::KYy] {
            if let Some(i) = self.index_of(kind) {
                self.x[i] *= per_factor;
            }
        }
        for kind in [ParamKind::KPy, ParamKind::KYp] {
            if let Some(i) = self.index_of(kind) {
                self.x[i] /= per_factor;
            }
        }
    }

    fn range(&self, kind: ParamKind) -> [f64; 2] {
        match kind {
            ParamKind::KPp => self.cfg.k_pp_range,
            ParamKind::KYy => self.cfg.k_yy_range,
            ParamKind::KPy => self.cfg.k_py_range,
            ParamKind::KYp => self.cfg.k_yp_range,
            ParamKind::FrictionP | ParamKind::FrictionY => self.cfg.friction_range,
        }
    }

    /// The Coulomb friction the filter's model includes, if any: the estimates
    /// with `friction`, else a known `friction_torque` that is not zero.
    pub fn friction_model(&self) -> Option<Friction> {
        let known = self.cfg.friction_torque;
        let torque = if self.cfg.friction {
            [self.values[4], self.values[5]]
        } else if known != [0.0; 2] {
            known
        } else {
            return None;
        };
        Some(Friction {
            torque,
            epsilon: self.cfg.friction_epsilon,
        })
    }
}

fn p0_of(cfg: &EkfConfig, kind: ParamKind) -> f64 {
    match kind {
        ParamKind::KPp => cfg.p0_diag[4],
        ParamKind::KYy => cfg.p0_diag[5],
        ParamKind::KPy => cfg.p0_cross[0],
        ParamKind::KYp => cfg.p0_cross[1],
        ParamKind::FrictionP => cfg.p0_friction[0],
        ParamKind::FrictionY => cfg.p0_friction[1],
    }
}

/// The model's `ẋ`, plus friction when the filter has it (the reference the
/// tests hold the fused kernels to).
#[cfg(test)]
pub(super) fn dynamics(
    params: &Params,
    friction: Option<&Friction>,
    x: &State,
    u: &Input,
) -> State {
    let mut dx = params.dynamics(x, u);
    if let Some(f) = friction {
        let [tp, ty] = f.torques(x);
        dx[1] += tp / params.pitch_inertia();
        dx[3] += ty / params.yaw_inertia(x[0]);
    }
    dx
}

// The filter's tests reach into its state (a state set by hand, the values stored).
#[cfg(test)]
#[path = "tests.rs"]
mod tests;
