//! The augmented Extended Kalman Filter of Section 3.4: it estimates
//! `X_e = [θ, θ̇, ψ, ψ̇, k_pp, k_yy]` from the measured angles (eq. 22), or, with
//! `identify = "all"`, the eight states `[θ, θ̇, ψ, ψ̇, k_pp, k_yy, k_py, k_yp]`
//! (the paper's "X_e ∈ ℝ⁸" read literally), optionally followed by the per-axis
//! Coulomb friction torques `[f_p, f_y]` (`friction = true`).
//!
//! The paper writes the continuous Riccati equation (eq. 24) with `Q = I₆`,
//! `R = 4·10⁶ I₂`. Taken as continuous intensities these leave the gains frozen
//! for a minute; taken as per-sample covariances of a discrete EKF at 1 kHz they
//! reproduce Section 4. So the configured values are read as per-sample values
//! *at 1 kHz* and turned into the intensities `Q_c = Q·1000 /s`, `R_c = R/1000 s`;
//! a step of `dt` uses `Q_k = Q_c·dt`, `R_k = R_c/dt` — exactly the paper's values
//! at 1 kHz, and the same filter at any other rate or after a late sample (see
//! docs/tuning.md).
//!
//! Every parameter state enters the dynamics through one row only (pitch or yaw
//! acceleration), and `H` picks two states: the covariance steps below use that
//! structure instead of dense products (see `predict_cov` and `update_cov`).

// The covariance kernels index rows and columns of fixed arrays by design: the
// indices are the structure (which rows of F change), iterators would hide it.
#![allow(clippy::needless_range_loop, clippy::manual_memcpy)]

use nalgebra::Vector2;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::model::{Input, Linearized, Params, State};

/// The rate at which the configured `Q` and `R` are per-sample values (Hz).
pub const PAPER_RATE_HZ: f64 = 1000.0;

/// A prediction over a longer interval is split into steps of at most the
/// nominal period; this caps the number of steps (a gap that long is a failsafe
/// anyway, see `daemon::core`).
const MAX_SPLIT_STEPS: usize = 10_000;

/// The most states the filter can have: 4 + 4 gains + 2 friction torques.
pub const MAX_STATES: usize = 10;

/// Which thrust gains the filter identifies online.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Identify {
    /// None: the model's gains are used as they are (the paper's Case 1).
    None,
    /// The direct gains `k_pp`, `k_yy` (the paper's Cases 2–3).
    #[default]
    Direct,
    /// All four: `k_pp`, `k_yy`, `k_py`, `k_yp`.
    All,
}

impl Identify {
    pub const NAMES: [&'static str; 3] = ["none", "direct", "all"];

    pub fn name(self) -> &'static str {
        Self::NAMES[self.index() as usize]
    }

    /// 0, 1, 2 for none, direct, all (the MAVLink parameter's values).
    pub fn index(self) -> u8 {
        match self {
            Identify::None => 0,
            Identify::Direct => 1,
            Identify::All => 2,
        }
    }

    pub fn from_index(i: u8) -> Option<Identify> {
        match i {
            0 => Some(Identify::None),
            1 => Some(Identify::Direct),
            2 => Some(Identify::All),
            _ => None,
        }
    }

    /// How many gains are states of the filter.
    pub fn gain_count(self) -> usize {
        match self {
            Identify::None => 0,
            Identify::Direct => 2,
            Identify::All => 4,
        }
    }
}

impl std::str::FromStr for Identify {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Identify::None),
            "direct" => Ok(Identify::Direct),
            "all" => Ok(Identify::All),
            other => Err(format!(
                "ekf.identify = {other:?} is not one of \"none\", \"direct\", \"all\""
            )),
        }
    }
}

impl Serialize for Identify {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Identify {
    /// `"none" | "direct" | "all"`; the old booleans still read as none/direct.
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Bool(bool),
            Name(String),
        }
        match Repr::deserialize(d)? {
            Repr::Bool(false) => Ok(Identify::None),
            Repr::Bool(true) => Ok(Identify::Direct),
            Repr::Name(s) => s.parse().map_err(serde::de::Error::custom),
        }
    }
}

/// Filter settings; every field can come from TOML.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EkfConfig {
    /// Which gains to identify online: `"none"` (Case 1), `"direct"` (k_pp, k_yy;
    /// Cases 2–3) or `"all"` (also the cross gains k_py, k_yp).
    pub identify: Identify,
    /// Per-axis Coulomb friction torques `[f_p, f_y]` as identified parameters.
    pub friction: bool,
    /// Diagonal of the process noise covariance `Q` for `[θ, θ̇, ψ, ψ̇, k_pp, k_yy]`,
    /// per sample at 1 kHz.
    pub q_diag: [f64; 6],
    /// `Q` for the cross gains `[k_py, k_yp]` (identify = "all"), per sample at 1 kHz.
    pub q_cross: [f64; 2],
    /// `Q` for the friction torques `[f_p, f_y]`, per sample at 1 kHz.
    pub q_friction: [f64; 2],
    /// Diagonal of the measurement noise covariance `R` (θ, ψ), per sample at 1 kHz.
    pub r_diag: [f64; 2],
    /// Diagonal of the initial covariance `P₀` (not given by the paper).
    pub p0_diag: [f64; 6],
    /// `P₀` for the cross gains.
    pub p0_cross: [f64; 2],
    /// `P₀` for the friction torques.
    pub p0_friction: [f64; 2],
    /// Initial state estimate `[θ, θ̇, ψ, ψ̇]`; the initial gains are the model's.
    pub x0: [f64; 4],
    /// Physical range the `k_pp` estimate is kept in (N m/V).
    pub k_pp_range: [f64; 2],
    /// Physical range the `k_yy` estimate is kept in (N m/V).
    pub k_yy_range: [f64; 2],
    /// Range of the `k_py` estimate (N m/V).
    pub k_py_range: [f64; 2],
    /// Range of the `k_yp` estimate (N m/V).
    pub k_yp_range: [f64; 2],
    /// Range of each friction torque estimate (N m).
    pub friction_range: [f64; 2],
    /// Width of the smooth sign `tanh(ω/ε)` of the friction model (rad/s).
    pub friction_epsilon: f64,
    /// The estimates keep `k_pp k_yy − k_py k_yp ≥ min_det_fraction · k_pp k_yy`,
    /// so that `det B` can never change sign.
    pub min_det_fraction: f64,
    /// Above this trace of `P` the filter is declared diverged.
    pub max_trace: f64,
}

impl Default for EkfConfig {
    fn default() -> Self {
        Self {
            identify: Identify::Direct,
            friction: false,
            q_diag: [1.0; 6],
            q_cross: [1.0; 2],
            q_friction: [1.0; 2],
            r_diag: [4.0e6; 2],
            p0_diag: [1.0; 6],
            p0_cross: [1.0; 2],
            p0_friction: [1.0; 2],
            x0: [0.0; 4],
            k_pp_range: [0.001, 0.5],
            k_yy_range: [0.001, 0.5],
            k_py_range: [0.001, 0.5],
            k_yp_range: [0.001, 0.5],
            friction_range: [0.0, 0.05],
            friction_epsilon: 0.01,
            min_det_fraction: 0.1,
            max_trace: 1.0e9,
        }
    }
}

impl EkfConfig {
    /// Checks every field's range; the message names the key and the range.
    pub fn validate(&self) -> Result<(), String> {
        let non_negative = [
            ("q_diag", &self.q_diag[..]),
            ("q_cross", &self.q_cross[..]),
            ("q_friction", &self.q_friction[..]),
            ("p0_diag", &self.p0_diag[..]),
            ("p0_cross", &self.p0_cross[..]),
            ("p0_friction", &self.p0_friction[..]),
        ];
        for (name, values) in non_negative {
            for (i, q) in values.iter().enumerate() {
                if !(q.is_finite() && *q >= 0.0) {
                    return Err(format!("ekf.{name}[{i}] = {q} is out of range [0, inf)"));
                }
            }
        }
        for (i, r) in self.r_diag.iter().enumerate() {
            if !(r.is_finite() && *r > 0.0) {
                return Err(format!("ekf.r_diag[{i}] = {r} is out of range (0, inf)"));
            }
        }
        if let Some(v) = self.x0.iter().find(|v| !v.is_finite()) {
            return Err(format!("ekf.x0 has {v}: every entry must be finite"));
        }
        for (name, [lo, hi]) in [
            ("k_pp_range", self.k_pp_range),
            ("k_yy_range", self.k_yy_range),
            ("k_py_range", self.k_py_range),
            ("k_yp_range", self.k_yp_range),
            ("friction_range", self.friction_range),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!(
                    "ekf.{name} = [{lo}, {hi}] must be finite with min < max"
                ));
            }
        }
        if !(self.k_pp_range[0] > 0.0 && self.k_yy_range[0] > 0.0) {
            return Err(format!(
                "ekf.k_pp_range = {:?}, ekf.k_yy_range = {:?}: the direct gains must stay > 0 \
                 (a rotor wired backwards is fixed in the wiring or the model's sign, not here)",
                self.k_pp_range, self.k_yy_range
            ));
        }
        if !(self.friction_epsilon.is_finite() && self.friction_epsilon > 0.0) {
            return Err(format!(
                "ekf.friction_epsilon = {} is out of range (0, inf) rad/s",
                self.friction_epsilon
            ));
        }
        if !(self.min_det_fraction.is_finite() && (0.0..1.0).contains(&self.min_det_fraction)) {
            return Err(format!(
                "ekf.min_det_fraction = {} is out of range [0, 1)",
                self.min_det_fraction
            ));
        }
        if !(self.max_trace.is_finite() && self.max_trace > 0.0) {
            return Err(format!(
                "ekf.max_trace = {} is out of range (0, inf)",
                self.max_trace
            ));
        }
        Ok(())
    }
}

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

type Mat = [[f64; MAX_STATES]; MAX_STATES];
type Vect = [f64; MAX_STATES];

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
            values: [model.k_pp, model.k_yy, model.k_py, model.k_yp, 0.0, 0.0],
            q_c: [0.0; MAX_STATES],
            r_c: [0.0; 2],
            r_k: [0.0; 2],
            r_k_dt: f64::NAN,
            nominal_dt: 1.0 / PAPER_RATE_HZ,
            since_update: 0.0,
            cfg,
            learning: true,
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

    /// Estimated Coulomb friction torques `[f_p, f_y]` (0 unless `friction`).
    pub fn friction(&self) -> [f64; 2] {
        [self.values[4], self.values[5]]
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
        let (s, c) = x[0].sin_cos();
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

    /// The Coulomb friction the filter's model includes, if any.
    pub fn friction_model(&self) -> Option<Friction> {
        self.cfg.friction.then_some(Friction {
            torque: [self.values[4], self.values[5]],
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

/// Coulomb friction with a smooth sign: torque `−f tanh(ω/ε)` on each axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Friction {
    /// `[f_p, f_y]` (N m).
    pub torque: [f64; 2],
    /// ε (rad/s).
    pub epsilon: f64,
}

impl Friction {
    /// `[pitch, yaw]` friction torques at `x`.
    pub fn torques(&self, x: &State) -> [f64; 2] {
        [
            -self.torque[0] * (x[1] / self.epsilon).tanh(),
            -self.torque[1] * (x[3] / self.epsilon).tanh(),
        ]
    }

    /// The torques at `x` with their smooth signs and rate derivatives, from
    /// one `tanh` per axis.
    fn at(&self, x: &State) -> FrictionAt {
        let inv_eps = 1.0 / self.epsilon;
        let sign = [(x[1] * inv_eps).tanh(), (x[3] * inv_eps).tanh()];
        FrictionAt {
            torque: [-self.torque[0] * sign[0], -self.torque[1] * sign[1]],
            sign,
            d_rate: [
                -self.torque[0] * (1.0 - sign[0] * sign[0]) * inv_eps,
                -self.torque[1] * (1.0 - sign[1] * sign[1]) * inv_eps,
            ],
        }
    }
}

/// Friction at one state.
#[derive(Clone, Copy, Debug)]
struct FrictionAt {
    /// `[τ_p, τ_y]`.
    torque: [f64; 2],
    /// `tanh(θ̇/ε)`, `tanh(ψ̇/ε)`.
    sign: [f64; 2],
    /// `∂τ_p/∂θ̇`, `∂τ_y/∂ψ̇`.
    d_rate: [f64; 2],
}

/// The model's `ẋ`, plus friction when the filter has it (the reference the
/// tests hold the fused kernels to).
#[cfg(test)]
fn dynamics(params: &Params, friction: Option<&Friction>, x: &State, u: &Input) -> State {
    let mut dx = params.dynamics(x, u);
    if let Some(f) = friction {
        let [tp, ty] = f.torques(x);
        dx[1] += tp / params.pitch_inertia();
        dx[3] += ty / params.yaw_inertia(x[0]);
    }
    dx
}

/// `a · P[j]` over the entries `a` can have: `a`'s column 2 is zero (ψ does not
/// enter the dynamics) and a row has parameter entries at every other index
/// from `first` on (pitch parameters at even indices, yaw at odd).
#[inline(always)]
fn row_dot<const N: usize>(a: &Vect, row: &Vect, first: usize) -> f64 {
    let mut s = a[0] * row[0] + a[1] * row[1] + a[3] * row[3];
    let mut k = first;
    while k < N {
        s += a[k] * row[k];
        k += 2;
    }
    s
}

/// `P ← F P Fᵀ` with `F = I + A h`, where `A`'s rows 0 and 2 are the unit rows
/// `θ̇`, `ψ̇`, rows 1 and 3 are `a1`, `a3`, and the parameter rows are zero.
/// `F P` changes rows 0–3 only, `(F P) Fᵀ` columns 0–3 only, and the result is
/// symmetric: rows 0–3 of `F P` are computed (from a few scaled rows of `P`), then
/// the 4×4 block of `(F P) Fᵀ` on and above the diagonal, and the rest mirrored.
fn predict_cov<const N: usize>(p: &mut Mat, a1: &Vect, a3: &Vect, h: f64) {
    debug_assert!(a1[2] == 0.0 && a3[2] == 0.0);
    debug_assert!((4..N).all(|k| if k % 2 == 0 {
        a3[k] == 0.0
    } else {
        a1[k] == 0.0
    }));
    // M = F P, rows 0–3. (A P)[1] = Σ_k a1[k]·P[k] over a1's entries: whole
    // rows scaled and added (contiguous, so it vectorises), the same for row 3.
    let (mut ap1, mut ap3) = ([0.0; MAX_STATES], [0.0; MAX_STATES]);
    for k in [0, 1, 3] {
        for j in 0..N {
            ap1[j] += a1[k] * p[k][j];
            ap3[j] += a3[k] * p[k][j];
        }
    }
    for k in (4..N).step_by(2) {
        for j in 0..N {
            ap1[j] += a1[k] * p[k][j];
            ap3[j] += a3[k + 1] * p[k + 1][j];
        }
    }
    let mut m = [[0.0; MAX_STATES]; 4];
    for j in 0..N {
        m[0][j] = p[0][j] + h * p[1][j];
        m[1][j] = p[1][j] + h * ap1[j];
        m[2][j] = p[2][j] + h * p[3][j];
        m[3][j] = p[3][j] + h * ap3[j];
    }
    // Columns 4.. of M Fᵀ are M's: final for rows 0–3, mirrored into the rest.
    for i in 0..4 {
        for j in 4..N {
            p[i][j] = m[i][j];
            p[j][i] = m[i][j];
        }
    }
    // The 4×4 block of M Fᵀ: column 0 adds h·column 1, column 2 adds h·column 3,
    // columns 1 and 3 add h·(M a1), h·(M a3).
    for i in 0..4 {
        let mi = &m[i];
        for j in i..4 {
            let v = match j {
                0 => mi[0] + h * mi[1],
                1 => mi[1] + h * row_dot::<N>(a1, mi, 4),
                2 => mi[2] + h * mi[3],
                _ => mi[3] + h * row_dot::<N>(a3, mi, 5),
            };
            p[i][j] = v;
            p[j][i] = v;
        }
    }
}

/// Joseph form `(I−KH) P (I−KH)ᵀ + K R Kᵀ`, expanded with `H`'s structure:
/// `P + K S Kᵀ − K (PHᵀ)ᵀ − PHᵀ Kᵀ`, grouped per entry as
/// `P_ij + (K S − PHᵀ)_i · K_j − K_i · (PHᵀ)_j`. It keeps `P` symmetric positive
/// semi-definite for any `K` (the parameter rows of `K` are zero while learning
/// is paused). Computed on the upper triangle and mirrored.
fn update_cov<const N: usize>(p: &mut Mat, pht: &[Vect; 2], k: &[Vect; 2], s: [f64; 3]) {
    let [s00, s01, s11] = s;
    for i in 0..N {
        let (ki0, ki1) = (k[0][i], k[1][i]);
        let w0 = ki0 * s00 + ki1 * s01 - pht[0][i];
        let w1 = ki0 * s01 + ki1 * s11 - pht[1][i];
        for j in i..N {
            p[i][j] += (w0 * k[0][j] + w1 * k[1][j]) - (ki0 * pht[0][j] + ki1 * pht[1][j]);
        }
        for j in (i + 1)..N {
            p[j][i] = p[i][j];
        }
    }
}

#[cfg(test)]
mod tests;
