//! Offline identification of the design model from a record: the parameters of
//! eqs. 7–10 (and the filter's Coulomb friction and motor lag) fitted to sampled
//! angles and the voltages that were applied, by nonlinear least squares.
//!
//! **What is fitted.** The motion determines each axis' torques only up to that
//! axis' inertia (every term of eqs. 7–8 can be divided by it), so `i_p` and `i_y`
//! are held as given and the fit finds, in the same units as `[model]`, the direct
//! and cross gains `k_pp, k_yy, k_py, k_yp`, the damping `d_vp, d_vy`, the gravity
//! term `m g l_cm` — through `l_cm`, with `m` and `g` held (the scale weighs the
//! beam, `l_cm` is the hard one to measure; `l_cm` also enters `m l_cm²`, four orders
//! below `I_p`) — and optionally the Coulomb friction torques `f_p, f_y` of the
//! filter's model (`−f tanh(ω/ε)`, [`crate::ekf::Friction`]) and the motors'
//! first-order lag τ (as `[controller] motor_lag_s` models it: the body gets each
//! step's mean of the delivered voltage), and the width ε of the friction's smooth
//! sign (a rig's friction turns over at standstill more or less sharply, and the
//! filter's default ε = 0.01 rad/s against a sharper rig biases `f` by several
//! percent). Only the ratios to the inertias are
//! physical: a wrong `i_p` scales every fitted pitch parameter by the same factor.
//!
//! **Why segments.** The rig ran in closed loop and yaw has no restoring force: one
//! simulation over the whole record from one initial state drifts away from the data
//! after seconds, whatever the parameters, and the fit goes wrong. Here the record
//! is cut into segments of [`Options::segment_s`] and each segment is simulated from
//! its own initial state `[θ, θ̇, ψ, ψ̇]`, a free unknown — multiple shooting with the
//! continuity conditions between segments dropped (each segment's start is fitted
//! to its own data instead, which costs 4 of its hundreds of residuals). The
//! segment states enter only their own segment's residuals, so they are eliminated
//! exactly (variable projection, Golub & Pereyra; Kaufman's Jacobian): for given
//! model parameters each segment's state is solved by a small Gauss–Newton, and
//! the solver sees only the model parameters, with each segment's Jacobian
//! projected off its state's columns. The outer problem is then 10 columns wide
//! however long the record, the normal equations of a 60 s record cost nothing, and
//! the standard errors come from the same projected Jacobian (the Schur complement:
//! the model parameters' covariance with the states marginalised).
//!
//! **Solver.** `levenberg-marquardt` (rust-cv; MINPACK's algorithm) on nalgebra. Its
//! 0.15 is built on nalgebra 0.34, so the workspace moved from 0.35 to 0.34: one
//! nalgebra in the tree, nothing of 0.35 used here was missing from 0.34, and the
//! golden outputs stayed byte for byte (`cargo test -p aero-tests --test golden`).
//! `argmin` would have brought its own math abstraction layer for a 10-parameter
//! problem.
//!
//! **What it cannot tell.** Residuals are the angles' errors at every
//! [`Options::residual_period_s`]; the standard errors treat them as independent,
//! which they are not quite (closed loop, coloured model error), so read them as a
//! lower bound. In closed loop the measurement noise reaches the voltages through
//! the law; output-error fitting of the simulated angles (not of accelerations
//! computed from the measured ones) keeps that bias small but not zero.

use nalgebra::{DMatrix, DVector, Dyn, Matrix4, Owned, Vector4};
use serde::Serialize;

use crate::ekf::EkfConfig;
use crate::model::{Input, Params, State};

/// A fitted quantity, by its key (`--fit`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Parameter {
    KPp,
    KYy,
    KPy,
    KYp,
    DVp,
    DVy,
    LCm,
    /// Coulomb friction torque on pitch, `ekf.friction_torque[0]`.
    #[serde(rename = "f_p")]
    FrictionP,
    /// Coulomb friction torque on yaw, `ekf.friction_torque[1]`.
    #[serde(rename = "f_y")]
    FrictionY,
    /// `controller.motor_lag_s`.
    #[serde(rename = "motor_lag_s")]
    MotorLag,
    /// ε of the friction's smooth sign, `ekf.friction_epsilon`: the sharper the
    /// rig's friction turns at standstill, the smaller.
    #[serde(rename = "friction_epsilon")]
    FrictionEpsilon,
}

impl Parameter {
    pub const ALL: [Parameter; 11] = [
        Parameter::KPp,
        Parameter::KYy,
        Parameter::KPy,
        Parameter::KYp,
        Parameter::DVp,
        Parameter::DVy,
        Parameter::LCm,
        Parameter::FrictionP,
        Parameter::FrictionY,
        Parameter::MotorLag,
        Parameter::FrictionEpsilon,
    ];

    /// Its name in `--fit` and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Parameter::KPp => "k_pp",
            Parameter::KYy => "k_yy",
            Parameter::KPy => "k_py",
            Parameter::KYp => "k_yp",
            Parameter::DVp => "d_vp",
            Parameter::DVy => "d_vy",
            Parameter::LCm => "l_cm",
            Parameter::FrictionP => "f_p",
            Parameter::FrictionY => "f_y",
            Parameter::MotorLag => "motor_lag_s",
            Parameter::FrictionEpsilon => "friction_epsilon",
        }
    }

    /// The config key its value goes to.
    pub fn key(self) -> &'static str {
        match self {
            Parameter::KPp => "model.k_pp",
            Parameter::KYy => "model.k_yy",
            Parameter::KPy => "model.k_py",
            Parameter::KYp => "model.k_yp",
            Parameter::DVp => "model.d_vp",
            Parameter::DVy => "model.d_vy",
            Parameter::LCm => "model.l_cm",
            Parameter::FrictionP => "ekf.friction_torque[0]",
            Parameter::FrictionY => "ekf.friction_torque[1]",
            Parameter::MotorLag => "controller.motor_lag_s",
            Parameter::FrictionEpsilon => "ekf.friction_epsilon",
        }
    }

    pub fn unit(self) -> &'static str {
        match self {
            Parameter::KPp | Parameter::KYy | Parameter::KPy | Parameter::KYp => "N m/V",
            Parameter::DVp | Parameter::DVy => "N m s/rad",
            Parameter::LCm => "m",
            Parameter::FrictionP | Parameter::FrictionY => "N m",
            Parameter::MotorLag => "s",
            Parameter::FrictionEpsilon => "rad/s",
        }
    }

    /// The axis whose inertia it is a ratio to: 0 pitch, 1 yaw, `None` for the lag
    /// and ε.
    pub fn axis(self) -> Option<usize> {
        match self {
            Parameter::KPp | Parameter::KPy | Parameter::DVp | Parameter::LCm => Some(0),
            Parameter::FrictionP => Some(0),
            Parameter::KYy | Parameter::KYp | Parameter::DVy | Parameter::FrictionY => Some(1),
            Parameter::MotorLag | Parameter::FrictionEpsilon => None,
        }
    }

    /// Parses a comma-separated list of names (`k_pp,d_vp,…`); `all` is every one.
    pub fn parse_list(list: &str) -> Result<Vec<Parameter>, String> {
        let mut out = Vec::new();
        for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            if name == "all" {
                out.extend(Parameter::ALL);
                continue;
            }
            let p = Parameter::ALL
                .into_iter()
                .find(|p| p.name() == name)
                .ok_or_else(|| {
                    let names: Vec<_> = Parameter::ALL.iter().map(|p| p.name()).collect();
                    format!("--fit: `{name}` is not one of all, {}", names.join(", "))
                })?;
            out.push(p);
        }
        let mut unique = Vec::new();
        for p in Parameter::ALL {
            if out.contains(&p) {
                unique.push(p);
            }
        }
        if unique.is_empty() {
            return Err("--fit: the list names no parameter".into());
        }
        Ok(unique)
    }

    /// The unit the solver works in: the parameter divided by this is of order 1.
    fn scale(self) -> f64 {
        let t = Params::default();
        match self {
            Parameter::KPp => t.k_pp,
            Parameter::KYy => t.k_yy,
            Parameter::KPy => t.k_py,
            Parameter::KYp => t.k_yp,
            Parameter::DVp => t.d_vp,
            Parameter::DVy => t.d_vy,
            Parameter::LCm => t.l_cm,
            Parameter::FrictionP | Parameter::FrictionY => 1e-3,
            Parameter::MotorLag | Parameter::FrictionEpsilon => 1e-2,
        }
    }
}

/// The model being fitted: the design parameters, the friction, the lag.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Model {
    pub params: Params,
    /// `[f_p, f_y]` (N m).
    pub friction: [f64; 2],
    /// ε of the friction's smooth sign (rad/s).
    pub friction_epsilon: f64,
    /// τ (s).
    pub motor_lag_s: f64,
}

impl Default for Model {
    /// Table 1, no friction (the filter's ε), no lag.
    fn default() -> Self {
        Model {
            params: Params::default(),
            friction: [0.0; 2],
            friction_epsilon: EkfConfig::default().friction_epsilon,
            motor_lag_s: 0.0,
        }
    }
}

impl Model {
    pub fn get(&self, p: Parameter) -> f64 {
        let m = &self.params;
        match p {
            Parameter::KPp => m.k_pp,
            Parameter::KYy => m.k_yy,
            Parameter::KPy => m.k_py,
            Parameter::KYp => m.k_yp,
            Parameter::DVp => m.d_vp,
            Parameter::DVy => m.d_vy,
            Parameter::LCm => m.l_cm,
            Parameter::FrictionP => self.friction[0],
            Parameter::FrictionY => self.friction[1],
            Parameter::MotorLag => self.motor_lag_s,
            Parameter::FrictionEpsilon => self.friction_epsilon,
        }
    }

    pub fn set(&mut self, p: Parameter, v: f64) {
        let m = &mut self.params;
        match p {
            Parameter::KPp => m.k_pp = v,
            Parameter::KYy => m.k_yy = v,
            Parameter::KPy => m.k_py = v,
            Parameter::KYp => m.k_yp = v,
            Parameter::DVp => m.d_vp = v,
            Parameter::DVy => m.d_vy = v,
            Parameter::LCm => m.l_cm = v,
            Parameter::FrictionP => self.friction[0] = v,
            Parameter::FrictionY => self.friction[1] = v,
            Parameter::MotorLag => self.motor_lag_s = v,
            Parameter::FrictionEpsilon => self.friction_epsilon = v,
        }
    }

    /// A parameter over its axis' inertia (`I_p + m l_cm²` for pitch, `I_y` for yaw;
    /// for `l_cm`, the gravity term `m g l_cm` over `I_p + m l_cm²`): what the data
    /// determines. The lag and ε are themselves.
    pub fn ratio(&self, p: Parameter) -> f64 {
        let m = &self.params;
        let v = match p {
            Parameter::LCm => m.m * m.g * m.l_cm,
            _ => self.get(p),
        };
        match p.axis() {
            Some(0) => v / m.pitch_inertia(),
            Some(_) => v / m.i_y,
            None => v,
        }
    }
}

/// A record's signals, one entry per sample: `u[k]` is the voltage applied from
/// `t[k]` to `t[k+1]` (the command answering sample `k`).
#[derive(Clone, Copy, Debug)]
pub struct Record<'a> {
    pub t: &'a [f64],
    pub theta: &'a [f64],
    pub psi: &'a [f64],
    pub vp: &'a [f64],
    pub vy: &'a [f64],
}

/// How the fit runs.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// What is fitted; the rest is held at the initial model's value.
    pub fit: Vec<Parameter>,
    /// Length of a shooting segment (s): long enough for the damping and the
    /// gravity term to show (the pendulum's period is ≈5 s), short enough that a
    /// simulation from a fitted start does not leave the data.
    pub segment_s: f64,
    /// Spacing of the residuals (s): the simulation runs at every sample, the
    /// angles are compared this often (the fit's cost scales with it, its
    /// information hardly: neighbouring samples at 1 kHz say nearly the same).
    pub residual_period_s: f64,
    /// Outer iterations at most (each costs a few simulations of the record).
    pub max_evaluations: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            fit: Parameter::ALL.to_vec(),
            segment_s: 2.0,
            residual_period_s: 0.005,
            max_evaluations: 60,
        }
    }
}

/// One fitted parameter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Estimate {
    pub parameter: Parameter,
    pub value: f64,
    /// One standard deviation (same unit).
    pub std_error: f64,
    /// The initial model's value.
    pub initial: f64,
}

/// A pair of fitted parameters the data cannot tell apart well.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Correlated {
    pub a: Parameter,
    pub b: Parameter,
    pub correlation: f64,
}

/// The outcome of [`identify`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Fit {
    /// The initial model with the fitted values in.
    pub model: Model,
    pub estimates: Vec<Estimate>,
    /// RMS of the angle residuals over the standard deviation of the measured angle
    /// `[θ, ψ]` (within segments: each segment's mean is its own).
    pub nrmse: [f64; 2],
    /// RMS of the angle residuals (rad).
    pub rms_residual_rad: [f64; 2],
    /// Every pair with |correlation| above [`CORRELATION_WARNING`].
    pub correlated: Vec<Correlated>,
    pub segments: usize,
    pub residuals: usize,
    /// Residual evaluations the solver made.
    pub evaluations: usize,
    /// Why the solver stopped.
    pub termination: String,
    /// The solver reports convergence.
    pub converged: bool,
}

/// The |correlation| beyond which a pair is reported.
pub const CORRELATION_WARNING: f64 = 0.95;

/// Why a record cannot be identified.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error("the record's columns have different lengths ({0})")]
    Lengths(String),
    #[error("sample {index}: {what}")]
    Sample { index: usize, what: String },
    #[error("{0}")]
    TooShort(String),
    #[error("{0}")]
    Options(String),
    #[error("the fit failed: {0}")]
    Failed(String),
}

/// Fits `opts.fit` of `initial` to `record`; see the module's doc.
pub fn identify(record: &Record, initial: &Model, opts: &Options) -> Result<Fit, IdentifyError> {
    check(record, initial, opts)?;
    let mut problem = Problem::new(record, initial, opts)?;
    let start = problem.z.clone();
    problem.set_z(&start);
    let (problem, report) = levenberg_marquardt::LevenbergMarquardt::new()
        .with_patience(opts.max_evaluations.max(1))
        .minimize(problem);
    problem.finish(report)
}

fn check(record: &Record, initial: &Model, opts: &Options) -> Result<(), IdentifyError> {
    let n = record.t.len();
    let lens = [
        record.theta.len(),
        record.psi.len(),
        record.vp.len(),
        record.vy.len(),
    ];
    if lens.iter().any(|&l| l != n) {
        return Err(IdentifyError::Lengths(format!(
            "t {n}, theta {}, psi {}, vp {}, vy {}",
            lens[0], lens[1], lens[2], lens[3]
        )));
    }
    for i in 0..n {
        let values = [
            ("t", record.t[i]),
            ("theta", record.theta[i]),
            ("psi", record.psi[i]),
            ("vp", record.vp[i]),
            ("vy", record.vy[i]),
        ];
        if let Some((name, v)) = values.iter().find(|(_, v)| !v.is_finite()) {
            return Err(IdentifyError::Sample {
                index: i,
                what: format!("{name} = {v} is not finite"),
            });
        }
        if i > 0 && record.t[i] <= record.t[i - 1] {
            return Err(IdentifyError::Sample {
                index: i,
                what: format!(
                    "t = {} does not come after the previous sample's {}",
                    record.t[i],
                    record.t[i - 1]
                ),
            });
        }
    }
    if !(opts.segment_s.is_finite() && opts.segment_s > 0.0) {
        return Err(IdentifyError::Options(format!(
            "segment length {} s must be > 0",
            opts.segment_s
        )));
    }
    if !(opts.residual_period_s.is_finite() && opts.residual_period_s >= 0.0) {
        return Err(IdentifyError::Options(format!(
            "residual period {} s must be >= 0",
            opts.residual_period_s
        )));
    }
    if opts.fit.is_empty() {
        return Err(IdentifyError::Options("nothing to fit".into()));
    }
    initial
        .params
        .validate()
        .map_err(|e| IdentifyError::Options(format!("initial model: {e}")))?;
    if !(initial.friction_epsilon.is_finite() && initial.friction_epsilon > 0.0) {
        return Err(IdentifyError::Options(format!(
            "friction epsilon {} must be > 0",
            initial.friction_epsilon
        )));
    }
    Ok(())
}

/// One shooting segment: samples `start..=end` simulated from the state at `start`.
#[derive(Clone, Debug)]
struct Segment {
    start: usize,
    /// The samples (after `start`) where residuals are taken.
    at: Vec<usize>,
    /// The fitted initial state.
    x0: State,
}

struct Problem<'a> {
    rec: Record<'a>,
    base: Model,
    fit: Vec<Parameter>,
    /// The fitted parameters in solver units.
    z: DVector<f64>,
    segments: Vec<Segment>,
    residual_rows: usize,
    /// Residuals at `z` (with each segment's state solved).
    r: DVector<f64>,
    /// The model at `z` is not one the simulation can run.
    invalid: bool,
}

/// The fewest residual samples a segment needs beyond its 4 states.
const MIN_SEGMENT_RESIDUALS: usize = 8;
/// Gauss–Newton iterations for a segment's state at most.
const STATE_ITERATIONS: usize = 8;
/// Forward-difference step in solver units (parameters and states are O(1) there).
const FD_STEP: f64 = 1e-6;

impl<'a> Problem<'a> {
    fn new(rec: &Record<'a>, initial: &Model, opts: &Options) -> Result<Self, IdentifyError> {
        let n = rec.t.len();
        let mut segments = Vec::new();
        let mut start = 0;
        while start + 1 < n {
            let mut end = start;
            while end + 1 < n && rec.t[end + 1] - rec.t[start] <= opts.segment_s + 1e-9 {
                end += 1;
            }
            let mut at = vec![start];
            let mut last = rec.t[start];
            for k in start + 1..=end {
                if rec.t[k] - last >= opts.residual_period_s - 1e-9 {
                    at.push(k);
                    last = rec.t[k];
                }
            }
            if at.len() >= MIN_SEGMENT_RESIDUALS {
                segments.push(Segment {
                    start,
                    at,
                    x0: State::zeros(),
                });
            }
            if end == start {
                break;
            }
            start = end;
        }
        let residual_rows: usize = segments.iter().map(|s| 2 * s.at.len()).sum();
        let states = 4 * segments.len();
        if segments.is_empty() || residual_rows <= states + opts.fit.len() {
            return Err(IdentifyError::TooShort(format!(
                "{n} samples over {:.3} s give {} segments of {} s: too few to fit {} parameters",
                rec.t.last().unwrap_or(&0.0) - rec.t.first().unwrap_or(&0.0),
                segments.len(),
                opts.segment_s,
                opts.fit.len()
            )));
        }
        // Each segment's state starts from its measured angles and rates from a
        // difference over its first residual spacing.
        for seg in &mut segments {
            let (a, b) = (seg.at[0], seg.at[1]);
            let dt = rec.t[b] - rec.t[a];
            seg.x0 = State::new(
                rec.theta[a],
                (rec.theta[b] - rec.theta[a]) / dt,
                rec.psi[a],
                (rec.psi[b] - rec.psi[a]) / dt,
            );
        }
        let z = DVector::from_iterator(
            opts.fit.len(),
            opts.fit.iter().map(|p| initial.get(*p) / p.scale()),
        );
        Ok(Problem {
            rec: *rec,
            base: *initial,
            fit: opts.fit.clone(),
            r: DVector::zeros(residual_rows),
            z,
            segments,
            residual_rows,
            invalid: false,
        })
    }

    fn model_at(&self, z: &DVector<f64>) -> Model {
        let mut m = self.base;
        for (i, p) in self.fit.iter().enumerate() {
            m.set(*p, z[i] * p.scale());
        }
        m
    }

    /// Solves every segment's state for `z` and stores the residuals.
    fn set_z(&mut self, z: &DVector<f64>) {
        self.z = z.clone();
        let model = self.model_at(z);
        self.invalid = model.params.validate().is_err()
            || !(model.motor_lag_s.is_finite() && model.motor_lag_s >= 0.0)
            || !(model.friction_epsilon.is_finite() && model.friction_epsilon > 0.0);
        if self.invalid {
            // Worse than any model that runs: the solver steps back.
            self.r.fill(1e3);
            return;
        }
        let delivered = delivered_voltages(&self.rec, model.motor_lag_s);
        let rec = self.rec;
        let solved = par_map(&self.segments, |seg| {
            let x0 = solve_state(&rec, &model, &delivered, seg);
            (x0, segment_residuals(&rec, &model, &delivered, seg, &x0))
        });
        let mut row = 0;
        for (seg, (x0, r)) in self.segments.iter_mut().zip(solved) {
            seg.x0 = x0;
            self.r.rows_mut(row, r.len()).copy_from(&r);
            row += r.len();
        }
    }

    /// The projected Jacobian (see the module's doc) at the current `z`.
    fn projected_jacobian(&self) -> Option<DMatrix<f64>> {
        if self.invalid {
            return None;
        }
        let model = self.model_at(&self.z);
        let delivered = delivered_voltages(&self.rec, model.motor_lag_s);
        // The lag changes every delivered voltage: its perturbed filter once, not
        // per segment.
        let perturbed: Vec<(Model, Option<Vec<Input>>)> = (0..self.fit.len())
            .map(|i| {
                let mut z = self.z.clone();
                z[i] += FD_STEP;
                let m = self.model_at(&z);
                let d = (self.fit[i] == Parameter::MotorLag)
                    .then(|| delivered_voltages(&self.rec, m.motor_lag_s.max(0.0)));
                (m, d)
            })
            .collect();
        let blocks = par_map(&self.segments, |seg| {
            let r0 = segment_residuals(&self.rec, &model, &delivered, seg, &seg.x0);
            let mut jg = DMatrix::zeros(r0.len(), self.fit.len());
            for (i, (m, d)) in perturbed.iter().enumerate() {
                let d = d.as_deref().unwrap_or(&delivered);
                let r = segment_residuals(&self.rec, m, d, seg, &seg.x0);
                jg.set_column(i, &((r - &r0) / FD_STEP));
            }
            let jx = state_jacobian(&self.rec, &model, &delivered, seg, &r0);
            // jg − jx (jxᵀ jx)⁻¹ jxᵀ jg: the state's best response removed.
            let gram: Matrix4<f64> = (jx.transpose() * &jx).fixed_view::<4, 4>(0, 0).into();
            match gram.try_inverse() {
                Some(inv) => {
                    let inv = DMatrix::from_column_slice(4, 4, inv.as_slice());
                    &jg - &jx * (inv * (jx.transpose() * &jg))
                }
                None => jg,
            }
        });
        let mut j = DMatrix::zeros(self.residual_rows, self.fit.len());
        let mut row = 0;
        for block in blocks {
            j.rows_mut(row, block.nrows()).copy_from(&block);
            row += block.nrows();
        }
        Some(j)
    }

    fn finish(
        self,
        report: levenberg_marquardt::MinimizationReport<f64>,
    ) -> Result<Fit, IdentifyError> {
        if self.invalid {
            return Err(IdentifyError::Failed(format!(
                "the solver stopped at a model that cannot describe a rig ({:?})",
                report.termination
            )));
        }
        let model = self.model_at(&self.z);
        let j = self
            .projected_jacobian()
            .ok_or_else(|| IdentifyError::Failed("no Jacobian at the solution".into()))?;
        let n = self.fit.len();
        let dof = self.residual_rows as f64 - (n + 4 * self.segments.len()) as f64;
        let sigma2 = self.r.norm_squared() / dof.max(1.0);
        let cov = covariance(&j) * sigma2;
        let estimates = self
            .fit
            .iter()
            .enumerate()
            .map(|(i, p)| Estimate {
                parameter: *p,
                value: model.get(*p),
                std_error: cov[(i, i)].max(0.0).sqrt() * p.scale(),
                initial: self.base.get(*p),
            })
            .collect();
        let mut correlated = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                let d = (cov[(a, a)] * cov[(b, b)]).sqrt();
                let c = if d > 0.0 { cov[(a, b)] / d } else { 0.0 };
                if c.abs() > CORRELATION_WARNING {
                    correlated.push(Correlated {
                        a: self.fit[a],
                        b: self.fit[b],
                        correlation: c,
                    });
                }
            }
        }
        let (nrmse, rms) = self.nrmse();
        let converged = report.termination.was_successful();
        Ok(Fit {
            model,
            estimates,
            nrmse,
            rms_residual_rad: rms,
            correlated,
            segments: self.segments.len(),
            residuals: self.residual_rows,
            evaluations: report.number_of_evaluations,
            termination: format!("{:?}", report.termination),
            converged,
        })
    }

    /// Per axis: RMS residual over the measured angle's spread about each segment's mean.
    fn nrmse(&self) -> ([f64; 2], [f64; 2]) {
        let (mut sq, mut spread, mut count) = ([0.0; 2], [0.0; 2], 0usize);
        let mut row = 0;
        for seg in &self.segments {
            let len = seg.at.len();
            for (axis, signal) in [self.rec.theta, self.rec.psi].iter().enumerate() {
                let mean = seg.at.iter().map(|&k| signal[k]).sum::<f64>() / len as f64;
                spread[axis] += seg
                    .at
                    .iter()
                    .map(|&k| (signal[k] - mean).powi(2))
                    .sum::<f64>();
            }
            for i in 0..len {
                sq[0] += self.r[row + 2 * i].powi(2);
                sq[1] += self.r[row + 2 * i + 1].powi(2);
            }
            row += 2 * len;
            count += len;
        }
        let rms = sq.map(|s| (s / count as f64).sqrt());
        let nrmse = std::array::from_fn(|a| {
            if spread[a] > 0.0 {
                (sq[a] / spread[a]).sqrt()
            } else {
                f64::INFINITY
            }
        });
        (nrmse, rms)
    }
}

/// `(JᵀJ)⁻¹` with `J`'s columns equilibrated first and a ridge of 1e-12 of the
/// (unit) diagonal: a direction the data does not determine gets a huge variance
/// and a correlation of ±1 — what it is — instead of a failed inverse, or a
/// pseudo-inverse's silence about it.
fn covariance(j: &DMatrix<f64>) -> DMatrix<f64> {
    let n = j.ncols();
    let norms: Vec<f64> = (0..n)
        .map(|c| j.column(c).norm().max(f64::MIN_POSITIVE))
        .collect();
    let mut info = DMatrix::zeros(n, n);
    for a in 0..n {
        for b in 0..n {
            info[(a, b)] = j.column(a).dot(&j.column(b)) / (norms[a] * norms[b]);
        }
        info[(a, a)] += 1e-12;
    }
    let inv = info
        .cholesky()
        .map(|c| c.inverse())
        .unwrap_or_else(|| DMatrix::from_element(n, n, f64::INFINITY));
    DMatrix::from_fn(n, n, |a, b| inv[(a, b)] / (norms[a] * norms[b]))
}

/// The voltage the body gets over each step `k` (the mean of the lag's output
/// over `[t_k, t_{k+1}]` for the held command `u_k`; the command itself without
/// lag). The lag starts at 0 V: the motors are off before a record's first
/// sample (`aero run` records from before arming, `aero sim` from rest).
fn delivered_voltages(rec: &Record, tau: f64) -> Vec<Input> {
    let n = rec.t.len();
    let mut out = Vec::with_capacity(n);
    let mut state = [0.0; 2];
    for k in 0..n {
        let u = [rec.vp[k], rec.vy[k]];
        if tau > 0.0 && k + 1 < n {
            let dt = rec.t[k + 1] - rec.t[k];
            let decay = (-dt / tau).exp();
            let mean = tau / dt * (1.0 - decay);
            out.push(Input::new(
                u[0] + (state[0] - u[0]) * mean,
                u[1] + (state[1] - u[1]) * mean,
            ));
            state = std::array::from_fn(|i| u[i] + (state[i] - u[i]) * decay);
        } else {
            out.push(Input::new(u[0], u[1]));
        }
    }
    out
}

/// The residuals `[θ̂ − θ, ψ̂ − ψ]` at the segment's samples, simulated from `x0`.
fn segment_residuals(
    rec: &Record,
    model: &Model,
    delivered: &[Input],
    seg: &Segment,
    x0: &State,
) -> DVector<f64> {
    let p = &model.params;
    let (f, inv_eps) = (model.friction, 1.0 / model.friction_epsilon);
    let friction = |x: &State| friction_torques(f, inv_eps, x);
    let with_friction = model.friction != [0.0; 2];
    let inv_jp = 1.0 / p.pitch_inertia();
    let mut r = DVector::zeros(2 * seg.at.len());
    let mut x = *x0;
    let mut k = seg.start;
    for (i, &at) in seg.at.iter().enumerate() {
        while k < at {
            let h = rec.t[k + 1] - rec.t[k];
            let (s, c) = x[0].sin_cos();
            x = if with_friction {
                p.rk4_linearized(&x, &delivered[k], h, s, c, inv_jp, friction(&x), friction)
                    .x_next
            } else {
                p.rk4_step_at(&x, &delivered[k], h, s, c)
            };
            k += 1;
        }
        // A diverging simulation must not poison the solver with infinities.
        let e = [x[0] - rec.theta[at], x[2] - rec.psi[at]];
        r[2 * i] = if e[0].is_finite() { e[0] } else { 1e3 };
        r[2 * i + 1] = if e[1].is_finite() { e[1] } else { 1e3 };
    }
    r
}

/// [`crate::ekf::Friction::torques`] (`−f tanh(ω/ε)`) with ε given as its inverse.
#[inline]
fn friction_torques(f: [f64; 2], inv_eps: f64, x: &State) -> [f64; 2] {
    let sign = |w: f64| crate::ekf::smooth_sign(w * inv_eps);
    [-f[0] * sign(x[1]), -f[1] * sign(x[3])]
}

/// `f` over the segments, on every core (the segments are independent), in order.
fn par_map<T: Send>(segments: &[Segment], f: impl Fn(&Segment) -> T + Sync) -> Vec<T> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let chunk = segments.len().div_ceil(threads.max(1)).max(1);
    if threads <= 1 || segments.len() <= 1 {
        return segments.iter().map(&f).collect();
    }
    std::thread::scope(|scope| {
        let handles: Vec<_> = segments
            .chunks(chunk)
            .map(|part| {
                let f = &f;
                scope.spawn(move || part.iter().map(f).collect::<Vec<T>>())
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a segment's simulation does not panic"))
            .collect()
    })
}

/// `∂r/∂x0` of a segment by forward differences (`r0` the residuals at `x0`).
fn state_jacobian(
    rec: &Record,
    model: &Model,
    delivered: &[Input],
    seg: &Segment,
    r0: &DVector<f64>,
) -> DMatrix<f64> {
    let mut j = DMatrix::zeros(r0.len(), 4);
    for c in 0..4 {
        let mut x = seg.x0;
        x[c] += FD_STEP;
        let r = segment_residuals(rec, model, delivered, seg, &x);
        j.set_column(c, &((r - r0) / FD_STEP));
    }
    j
}

/// The segment's best initial state for `model` (Gauss–Newton from its last one,
/// a step kept only if it lowers the cost, halved until it does).
fn solve_state(rec: &Record, model: &Model, delivered: &[Input], seg: &Segment) -> State {
    let mut x0 = seg.x0;
    let mut r0 = segment_residuals(rec, model, delivered, seg, &x0);
    let mut cost = r0.norm_squared();
    for _ in 0..STATE_ITERATIONS {
        let probe = Segment { x0, ..seg.clone() };
        let j = state_jacobian(rec, model, delivered, &probe, &r0);
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r0;
        let jtj = Matrix4::from_iterator(jtj.iter().copied());
        let g = Vector4::from_iterator(g.iter().copied());
        let Some(step) = jtj.cholesky().map(|c| c.solve(&g)) else {
            break;
        };
        let mut scale = 1.0;
        let mut improved = false;
        for _ in 0..6 {
            let trial = x0 - step * scale;
            let r = segment_residuals(rec, model, delivered, seg, &trial);
            let c = r.norm_squared();
            if c < cost {
                let gain = cost - c;
                x0 = trial;
                r0 = r;
                improved = gain > 1e-12 * cost.max(f64::MIN_POSITIVE);
                cost = c;
                break;
            }
            scale *= 0.5;
        }
        if !improved {
            break;
        }
    }
    x0
}

impl levenberg_marquardt::LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, z: &DVector<f64>) {
        self.set_z(z);
    }

    fn params(&self) -> DVector<f64> {
        self.z.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        Some(self.r.clone())
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        self.projected_jacobian()
    }
}

#[cfg(test)]
mod tests;
