//! Closed-loop runs in one process: the truth is `aero-sim-device`'s rig physics,
//! the controller is [`FlEkf`]. The paper's three Section 4 cases are presets;
//! every setting can be overridden from TOML.

use std::io::Write;

use aero_sim_device::{Rig, RigParams};
use nalgebra::Vector2;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::control::ControlConfig;
use crate::ekf::EkfConfig;
use crate::fl_ekf::FlEkf;
use crate::model::{Input, Params};
use crate::reference::ReferencePair;

/// Everything a closed-loop run depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Simulated time (s).
    pub duration_s: f64,
    /// Control and sampling rate (Hz); the paper's figures are at 1 kHz.
    pub rate_hz: f64,
    /// Seed of the measurement noise.
    pub seed: u64,
    /// The plant's true parameters.
    pub truth: RigParams,
    /// The controller's design model; its `k_pp`, `k_yy` are the initial guesses.
    pub model: Params,
    pub controller: ControlConfig,
    pub ekf: EkfConfig,
    pub reference: ReferencePair,
    pub noise: NoiseConfig,
    /// The plant's initial `[θ, θ̇, ψ, ψ̇]`.
    pub initial_state: [f64; 4],
}

/// What corrupts the measured angles.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Standard deviation of Gaussian noise on both measured angles (rad).
    pub angle_std_rad: f64,
    /// Resolution of the voltage command on the wire (V; the rig protocol carries
    /// millivolts, so 0.001 mirrors it); 0 = exact.
    pub voltage_resolution_v: f64,
    /// Encoder counts per revolution `[pitch, yaw]` to quantize the measured
    /// angles to, as a real rig does (AERO 2: `[2880, 4096]`); absent = exact.
    pub quantize_counts_per_rev: Option<[u32; 2]>,
}

impl NoiseConfig {
    fn measure(&self, angle: f64, axis: usize, noise: f64) -> f64 {
        let y = angle + noise;
        match self.quantize_counts_per_rev {
            Some(cpr) => {
                let per_count = std::f64::consts::TAU / f64::from(cpr[axis]);
                (y / per_count).round() * per_count
            }
            None => y,
        }
    }
}

impl Default for ScenarioConfig {
    /// Case 2 of the paper: wrong initial gains, identified online, no noise.
    fn default() -> Self {
        Self {
            duration_s: 60.0,
            rate_hz: 1000.0,
            seed: 1,
            truth: RigParams::default(),
            model: Params {
                k_pp: PAPER_WRONG_GAIN,
                k_yy: PAPER_WRONG_GAIN,
                ..Params::default()
            },
            controller: ControlConfig::default(),
            ekf: EkfConfig::default(),
            reference: ReferencePair::default(),
            noise: NoiseConfig::default(),
            initial_state: [0.0; 4],
        }
    }
}

/// The gain the paper's controller assumes in all three cases (Fig. 3 caption).
pub const PAPER_WRONG_GAIN: f64 = 0.099;

/// The paper's Section 4 cases.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Case {
    /// Wrong gains, no identification.
    FixedWrongGains = 1,
    /// Wrong initial gains, identified by the EKF.
    Identified = 2,
    /// Case 2 with 0.01 rad Gaussian noise on both angles.
    IdentifiedNoisy = 3,
}

impl Case {
    pub fn from_number(n: u8) -> Option<Case> {
        match n {
            1 => Some(Case::FixedWrongGains),
            2 => Some(Case::Identified),
            3 => Some(Case::IdentifiedNoisy),
            _ => None,
        }
    }

    pub fn number(self) -> u8 {
        self as u8
    }

    /// The preset exactly as Section 4 describes it.
    pub fn preset(self) -> ScenarioConfig {
        let mut cfg = ScenarioConfig::default();
        match self {
            Case::FixedWrongGains => cfg.ekf.identify = false,
            Case::Identified => {}
            Case::IdentifiedNoisy => cfg.noise.angle_std_rad = 0.01,
        }
        cfg
    }
}

/// A configuration that cannot be run.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    // Not `#[from]` (which would make it the source as well): a chain printed
    // with `{:#}` would repeat the TOML error's message.
    #[error("config is not valid TOML or has a wrong key: {0}")]
    Toml(toml::de::Error),
    #[error("{0}")]
    Range(String),
}

impl From<toml::de::Error> for ConfigError {
    fn from(e: toml::de::Error) -> Self {
        ConfigError::Toml(e)
    }
}

impl ScenarioConfig {
    /// Applies the TOML document `text` on top of `self`: keys it names replace
    /// this config's, tables merge key by key (a reference table that names a
    /// `shape` replaces the old shape whole). Unknown keys are errors naming them.
    pub fn overlay_toml(&self, text: &str) -> Result<ScenarioConfig, ConfigError> {
        let overlay: toml::Table = toml::from_str(text)?;
        let mut base = toml::Table::try_from(self).expect("a config always serialises");
        merge_tables(&mut base, overlay);
        let cfg: ScenarioConfig = toml::Value::Table(base).try_into()?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let range = |msg: String| Err(ConfigError::Range(msg));
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= 86_400.0) {
            return range(format!(
                "duration_s = {} is out of range (0, 86400] s",
                self.duration_s
            ));
        }
        if !(self.rate_hz.is_finite() && (10.0..=100_000.0).contains(&self.rate_hz)) {
            return range(format!(
                "rate_hz = {} is out of range [10, 100000] Hz",
                self.rate_hz
            ));
        }
        if !(self.noise.voltage_resolution_v.is_finite()
            && (0.0..=1.0).contains(&self.noise.voltage_resolution_v))
        {
            return range(format!(
                "noise.voltage_resolution_v = {} is out of range [0, 1] V",
                self.noise.voltage_resolution_v
            ));
        }
        if !(self.noise.angle_std_rad.is_finite() && self.noise.angle_std_rad >= 0.0) {
            return range(format!(
                "noise.angle_std_rad = {} is out of range [0, inf)",
                self.noise.angle_std_rad
            ));
        }
        if self
            .noise
            .quantize_counts_per_rev
            .is_some_and(|c| c.contains(&0))
        {
            return range("noise.quantize_counts_per_rev must be > 0 on both axes".into());
        }
        if let Some(v) = self.initial_state.iter().find(|v| !v.is_finite()) {
            return range(format!("initial_state has {v}: every entry must be finite"));
        }
        self.model
            .validate()
            .map_err(|e| ConfigError::Range(format!("model.{e}")))?;
        let truth = Params::from(&self.truth);
        truth
            .validate()
            .map_err(|e| ConfigError::Range(format!("truth.{e}")))?;
        self.controller.validate().map_err(ConfigError::Range)?;
        self.ekf.validate().map_err(ConfigError::Range)?;
        self.reference.validate().map_err(ConfigError::Range)?;
        Ok(())
    }

    pub fn samples(&self) -> usize {
        (self.duration_s * self.rate_hz).round() as usize
    }
}

impl From<&RigParams> for Params {
    fn from(t: &RigParams) -> Params {
        Params {
            i_p: t.i_p,
            i_y: t.i_y,
            l_cm: t.l_cm,
            m: t.m,
            g: t.g,
            k_pp: t.k_pp,
            k_yy: t.k_yy,
            k_yp: t.k_yp,
            k_py: t.k_py,
            d_vp: t.d_vp,
            d_vy: t.d_vy,
        }
    }
}

pub(crate) fn merge_tables(base: &mut toml::Table, overlay: toml::Table) {
    for (key, value) in overlay {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) if !o.contains_key("shape") => {
                merge_tables(b, o)
            }
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

/// One sample of a run: what the CSV and the figures show.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Row {
    pub t: f64,
    /// True `[θ, θ̇, ψ, ψ̇]`.
    pub x: [f64; 4],
    /// Estimated `[θ, θ̇, ψ, ψ̇]`.
    pub x_hat: [f64; 4],
    pub kpp_hat: f64,
    pub kyy_hat: f64,
    pub vp: f64,
    pub vy: f64,
    pub theta_ref: f64,
    pub psi_ref: f64,
    /// The measured (possibly noisy) `[θ, ψ]`.
    pub y: [f64; 2],
}

pub const CSV_HEADER: &str = "t,theta,theta_dot,psi,psi_dot,theta_hat,theta_dot_hat,psi_hat,psi_dot_hat,kpp_hat,kyy_hat,vp,vy,theta_ref,psi_ref";

impl Row {
    fn values(&self) -> [f64; 15] {
        let [a, b, c, d] = self.x;
        let [e, f, g, h] = self.x_hat;
        [
            self.t,
            a,
            b,
            c,
            d,
            e,
            f,
            g,
            h,
            self.kpp_hat,
            self.kyy_hat,
            self.vp,
            self.vy,
            self.theta_ref,
            self.psi_ref,
        ]
    }

    pub fn is_finite(&self) -> bool {
        self.values().iter().all(|v| v.is_finite()) && self.y.iter().all(|v| v.is_finite())
    }

    /// One CSV line in [`CSV_HEADER`]'s order, without the newline.
    pub fn write_csv(&self, out: &mut impl Write) -> std::io::Result<()> {
        let v = self.values();
        write!(out, "{}", v[0])?;
        for x in &v[1..] {
            write!(out, ",{x}")?;
        }
        Ok(())
    }
}

/// Summary numbers of a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Metrics {
    pub case: Option<u8>,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub seed: u64,
    /// RMS of `θ − θ_d` (true θ) over the second half of the run.
    pub rms_pitch_rad: f64,
    pub rms_yaw_rad: f64,
    pub kpp_final: f64,
    pub kyy_final: f64,
    pub kpp_true: f64,
    pub kyy_true: f64,
    pub max_abs_vp: f64,
    pub max_abs_vy: f64,
    /// First time after which both gain estimates stay within 2 % of the truth.
    pub gain_settle_s: Option<f64>,
    /// Samples at which a voltage hit its limit.
    pub saturated_samples: usize,
    /// Samples at which the decoupling matrix had to be regularised.
    pub regularised_samples: usize,
    /// Every recorded number was finite.
    pub all_finite: bool,
}

/// The tolerance of [`Metrics::gain_settle_s`].
pub const GAIN_SETTLE_TOLERANCE: f64 = 0.02;

struct MetricsAccumulator {
    half: f64,
    sq_pitch: f64,
    sq_yaw: f64,
    n_half: usize,
    max_vp: f64,
    max_vy: f64,
    last_outside: Option<f64>,
    saturated: usize,
    regularised: usize,
    all_finite: bool,
    truth: (f64, f64),
}

impl MetricsAccumulator {
    fn add(&mut self, row: &Row, dt: f64, saturated: bool, regularised: bool) {
        if row.t >= self.half {
            self.sq_pitch += (row.x[0] - row.theta_ref).powi(2);
            self.sq_yaw += (row.x[2] - row.psi_ref).powi(2);
            self.n_half += 1;
        }
        self.max_vp = self.max_vp.max(row.vp.abs());
        self.max_vy = self.max_vy.max(row.vy.abs());
        let within =
            |est: f64, truth: f64| (est - truth).abs() <= GAIN_SETTLE_TOLERANCE * truth.abs();
        if !(within(row.kpp_hat, self.truth.0) && within(row.kyy_hat, self.truth.1)) {
            self.last_outside = Some(row.t + dt);
        }
        self.saturated += saturated as usize;
        self.regularised += regularised as usize;
        self.all_finite &= row.is_finite();
    }
}

/// Runs the closed loop, handing every sample to `sink`, and returns the metrics.
/// `progress` is told the fraction done now and then.
pub fn run(
    cfg: &ScenarioConfig,
    case: Option<Case>,
    mut sink: impl FnMut(&Row),
    mut progress: impl FnMut(f64),
) -> Result<Metrics, ConfigError> {
    cfg.validate()?;
    let dt = 1.0 / cfg.rate_hz;
    let n = cfg.samples();
    let mut rig = Rig::new(cfg.truth);
    let [t0, td0, p0, pd0] = cfg.initial_state;
    rig.state.q = [t0, p0];
    rig.state.q_dot = [td0, pd0];
    let mut loop_ = FlEkf::new(cfg.model, cfg.controller, cfg.ekf);
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let noise = Normal::new(0.0, cfg.noise.angle_std_rad)
        .map_err(|e| ConfigError::Range(format!("noise.angle_std_rad: {e}")))?;

    let mut acc = MetricsAccumulator {
        half: 0.5 * cfg.duration_s,
        sq_pitch: 0.0,
        sq_yaw: 0.0,
        n_half: 0,
        max_vp: 0.0,
        max_vy: 0.0,
        last_outside: None,
        saturated: 0,
        regularised: 0,
        all_finite: true,
        truth: (cfg.truth.k_pp, cfg.truth.k_yy),
    };
    let progress_every = (n / 100).max(1);
    for k in 0..n {
        let t = k as f64 * dt;
        let s = rig.state;
        let (n0, n1) = if cfg.noise.angle_std_rad > 0.0 {
            (noise.sample(&mut rng), noise.sample(&mut rng))
        } else {
            (0.0, 0.0)
        };
        let y = Vector2::new(
            cfg.noise.measure(s.q[0], 0, n0),
            cfg.noise.measure(s.q[1], 1, n1),
        );
        let r = cfg.reference.eval(t);
        let out = loop_.correct_and_control(&y, &r);
        let u = match cfg.noise.voltage_resolution_v {
            q if q > 0.0 => out.control.u.map(|v| (v / q).round() * q),
            _ => out.control.u,
        };
        let x_hat = loop_.ekf.state();
        let (kpp_hat, kyy_hat) = loop_.ekf.gains();
        let row = Row {
            t,
            x: [s.q[0], s.q_dot[0], s.q[1], s.q_dot[1]],
            x_hat: [x_hat[0], x_hat[1], x_hat[2], x_hat[3]],
            kpp_hat,
            kyy_hat,
            vp: u[0],
            vy: u[1],
            theta_ref: r.pos[0],
            psi_ref: r.pos[1],
            y: [y[0], y[1]],
        };
        acc.add(&row, dt, out.control.saturated, out.control.regularised);
        sink(&row);

        rig.set_voltage([u[0], u[1]]);
        rig.step(dt);
        let applied = rig.voltage();
        loop_.predict(&Input::new(applied[0], applied[1]), dt);
        if k % progress_every == 0 {
            progress(k as f64 / n as f64);
        }
    }
    progress(1.0);

    let rms = |sq: f64| (sq / acc.n_half.max(1) as f64).sqrt();
    let (kpp_final, kyy_final) = loop_.ekf.gains();
    Ok(Metrics {
        case: case.map(Case::number),
        duration_s: cfg.duration_s,
        rate_hz: cfg.rate_hz,
        seed: cfg.seed,
        rms_pitch_rad: rms(acc.sq_pitch),
        rms_yaw_rad: rms(acc.sq_yaw),
        kpp_final,
        kyy_final,
        kpp_true: cfg.truth.k_pp,
        kyy_true: cfg.truth.k_yy,
        max_abs_vp: acc.max_vp,
        max_abs_vy: acc.max_vy,
        gain_settle_s: match acc.last_outside {
            None => Some(0.0),
            Some(t) if t < cfg.duration_s => Some(t),
            Some(_) => None,
        },
        saturated_samples: acc.saturated,
        regularised_samples: acc.regularised,
        all_finite: acc.all_finite,
    })
}

/// Runs and keeps every row (for CSV and figures).
pub fn run_recorded(
    cfg: &ScenarioConfig,
    case: Option<Case>,
    progress: impl FnMut(f64),
) -> Result<(Metrics, Vec<Row>), ConfigError> {
    let mut rows = Vec::with_capacity(cfg.samples());
    let metrics = run(cfg, case, |r| rows.push(*r), progress)?;
    Ok((metrics, rows))
}

/// Writes the rows as CSV with [`CSV_HEADER`].
pub fn write_csv(rows: &[Row], out: &mut impl Write) -> std::io::Result<()> {
    writeln!(out, "{CSV_HEADER}")?;
    for row in rows {
        row.write_csv(out)?;
        writeln!(out)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::Reference;

    #[test]
    fn presets_differ_only_where_the_paper_says() {
        let c1 = Case::FixedWrongGains.preset();
        let c2 = Case::Identified.preset();
        let c3 = Case::IdentifiedNoisy.preset();
        assert!(!c1.ekf.identify && c2.ekf.identify && c3.ekf.identify);
        assert_eq!(c3.noise.angle_std_rad, 0.01);
        assert_eq!(c2.noise.angle_std_rad, 0.0);
        for c in [&c1, &c2, &c3] {
            assert_eq!((c.model.k_pp, c.model.k_yy), (0.099, 0.099));
            assert_eq!((c.truth.k_pp, c.truth.k_yy), (0.01144, 0.01144));
            assert_eq!((c.controller.k1, c.controller.k2), (1.7, 7.0));
            assert_eq!(c.ekf.q_diag, [1.0; 6]);
            assert_eq!(c.ekf.r_diag, [4e6; 2]);
            assert_eq!(c.rate_hz, 1000.0);
        }
    }

    #[test]
    fn overlay_merges_tables_and_replaces_shapes() {
        let cfg = Case::Identified
            .preset()
            .overlay_toml(
                "seed = 9\n[truth]\nk_yy = 0.02\n[ekf]\nr_diag = [1.0, 2.0]\n\
                 [reference.yaw]\nshape = \"smooth_step\"\nfrom = 0.0\nto = 0.2\nstart_s = 1.0\nrise_s = 2.0\n",
            )
            .unwrap();
        assert_eq!(cfg.seed, 9);
        assert_eq!(cfg.truth.k_yy, 0.02);
        assert_eq!(cfg.truth.k_pp, 0.01144, "untouched keys keep the preset");
        assert_eq!(cfg.ekf.r_diag, [1.0, 2.0]);
        assert!(cfg.ekf.identify);
        assert!(matches!(
            cfg.reference.yaw,
            Reference::SmoothStep { to: 0.2, .. }
        ));
        assert!(matches!(cfg.reference.pitch, Reference::Sine { .. }));
    }

    #[test]
    fn overlay_errors_name_the_key() {
        let base = Case::Identified.preset();
        let err = base
            .overlay_toml("[truth]\nkpp = 1.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("kpp"), "{err}");
        let err = base
            .overlay_toml("rate_hz = 5.0\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("rate_hz") && err.contains("[10, 100000]"),
            "{err}"
        );
        let err = base
            .overlay_toml("[ekf]\nq_diag = [1.0]\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("q_diag"), "{err}");
        let err = base
            .overlay_toml("[truth]\ni_p = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("truth.") && err.contains("i_p"), "{err}");
    }

    #[test]
    fn quantization_rounds_measurements_and_voltages() {
        let mut cfg = Case::Identified.preset();
        cfg.duration_s = 2.0;
        cfg.noise.quantize_counts_per_rev = Some([2880, 4096]);
        cfg.noise.voltage_resolution_v = 0.001;
        let (_, rows) = run_recorded(&cfg, None, |_| {}).unwrap();
        let per = std::f64::consts::TAU / 2880.0;
        assert!(rows.iter().any(|r| r.y[0] != 0.0));
        for r in &rows {
            let counts = r.y[0] / per;
            assert!((counts - counts.round()).abs() < 1e-6, "{}", r.y[0]);
            assert!((r.x[0] - r.y[0]).abs() <= 0.5 * per + 1e-12);
            assert!(
                (r.vp * 1000.0 - (r.vp * 1000.0).round()).abs() < 1e-6,
                "{}",
                r.vp
            );
        }
    }

    #[test]
    fn settle_time_and_rms_are_computed_from_the_rows() {
        let mut cfg = Case::Identified.preset();
        cfg.duration_s = 4.0;
        let (m, rows) = run_recorded(&cfg, None, |_| {}).unwrap();
        assert_eq!(rows.len(), 4000);
        let half: Vec<&Row> = rows.iter().filter(|r| r.t >= 2.0).collect();
        let rms = (half
            .iter()
            .map(|r| (r.x[0] - r.theta_ref).powi(2))
            .sum::<f64>()
            / half.len() as f64)
            .sqrt();
        assert!((m.rms_pitch_rad - rms).abs() < 1e-15);
        // 4 s is far too short to identify from 0.099: never settled.
        assert_eq!(m.gain_settle_s, None);
        let max_vp = rows.iter().map(|r| r.vp.abs()).fold(0.0, f64::max);
        assert_eq!(m.max_abs_vp, max_vp);
    }
}
