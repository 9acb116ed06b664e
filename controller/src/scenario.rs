//! Closed-loop runs in one process: the paper's three Section 4 cases as presets, and
//! any other setting from TOML. Thin: the loop is the daemon's own [`Core`] (sequence
//! handling, millivolt commands, the safety state machine) against `aero-sim-device`'s
//! synchronous [`DeviceModel`] in lockstep, message structs handed over by value, on no
//! wall clock. Only the wire is skipped.

use std::io::Write;

use aero_bridge::rig::proto::{Hello, Message, SensorSample, VoltageCommand};
use aero_sim_device::overlay::toml_error;
use aero_sim_device::{DeviceModel, RigConfig};
use serde::{Deserialize, Serialize};

use crate::pipeline::core::{Core, Handled, LoopRow};
use crate::pipeline::safety::SafetyConfig;
use crate::record::{Event, ReplayColumns, SignalColumns, What};
use aero_model::control::ControlConfig;
use aero_model::ekf::{EkfConfig, Identify};
use aero_model::model::Params;
use aero_model::monitor::IdState;
use aero_model::reference::ReferencePair;

/// Everything a closed-loop run depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Simulated time (s).
    pub duration_s: f64,
    /// The simulated rig (`[rig.truth]`, `[rig.effects]`, `[rig.faults]`,
    /// `[rig.device]`): the plant's truth, what a real rig adds, the rate and the seed.
    /// `aero sim` always runs it in lockstep.
    pub rig: RigConfig,
    /// The controller's design model; its `k_pp`, `k_yy` are the initial guesses.
    pub model: Params,
    pub controller: ControlConfig,
    pub ekf: EkfConfig,
    pub reference: ReferencePair,
    pub safety: SafetyConfig,
    /// The plant's initial `[θ, θ̇, ψ, ψ̇]`.
    pub initial_state: [f64; 4],
}

impl crate::pipeline::spec::LoopConfig for ScenarioConfig {
    fn loop_spec(&self) -> crate::pipeline::spec::LoopSpec<'_> {
        crate::pipeline::spec::LoopSpec {
            model: &self.model,
            control: &self.controller,
            ekf: &self.ekf,
            reference: &self.reference,
            safety: &self.safety,
        }
    }
}

impl Default for ScenarioConfig {
    /// Case 2 of the paper: wrong initial gains, identified online, no noise.
    fn default() -> Self {
        let mut rig = RigConfig {
            // The paper's truth is Table 1 itself.
            truth: Params::default(),
            ..RigConfig::default()
        };
        rig.device.lockstep = true;
        Self {
            duration_s: 60.0,
            rig,
            model: Params {
                k_pp: PAPER_WRONG_GAIN,
                k_yy: PAPER_WRONG_GAIN,
                ..Params::default()
            },
            controller: ControlConfig::default(),
            ekf: EkfConfig::default(),
            reference: ReferencePair::default(),
            safety: SafetyConfig::default(),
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
            Case::FixedWrongGains => cfg.ekf.identify = Identify::None,
            Case::Identified => {}
            Case::IdentifiedNoisy => cfg.rig.effects.angle_noise_std = 0.01,
        }
        cfg
    }
}

/// A configuration that cannot be run.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    // Not `#[from]` (which would make it the source as well): a chain printed
    // with `{:#}` would repeat the TOML error's message.
    #[error("{}", toml_error(.0))]
    Toml(toml::de::Error),
    #[error("{0}")]
    Range(String),
}

impl From<toml::de::Error> for ConfigError {
    fn from(e: toml::de::Error) -> Self {
        ConfigError::Toml(e)
    }
}

/// Keys of older versions of `aero sim`'s config and where they went.
const MOVED: &[(&str, &str)] = &[
    ("truth", "[truth] moved to [rig.truth]"),
    (
        "noise",
        "[noise] moved: angle_std_rad is rig.effects.angle_noise_std; \
         quantize_counts_per_rev is rig.effects.quantize with rig.effects.pitch_cpr and \
         yaw_cpr; voltage_resolution_v is gone (commands carry millivolts, as on the wire)",
    ),
    ("rate_hz", "rate_hz moved to rig.device.rate_hz"),
    ("seed", "seed moved to rig.device.seed"),
];

/// The longest simulated run (s): a day.
pub const MAX_DURATION_S: f64 = 86_400.0;

impl ScenarioConfig {
    /// Applies the TOML document `text` on top of `self`: keys it names replace
    /// this config's, tables merge key by key (a reference table that names a
    /// `shape` replaces the old shape whole). Unknown keys are errors naming them.
    pub fn overlay_toml(&self, text: &str) -> Result<ScenarioConfig, ConfigError> {
        let cfg = aero_sim_device::overlay::overlay(self, text, MOVED, ConfigError::Range)?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let range = |msg: String| Err(ConfigError::Range(msg));
        if !(self.duration_s.is_finite()
            && self.duration_s > 0.0
            && self.duration_s <= MAX_DURATION_S)
        {
            return range(format!(
                "duration_s = {} is out of range (0, {MAX_DURATION_S}] s",
                self.duration_s
            ));
        }
        if let Some(v) = self.initial_state.iter().find(|v| !v.is_finite()) {
            return range(format!("initial_state has {v}: every entry must be finite"));
        }
        self.rig
            .validate()
            .map_err(|e| ConfigError::Range(e.to_string()))?;
        self.model
            .validate()
            .map_err(|e| ConfigError::Range(format!("model.{e}")))?;
        self.controller.validate().map_err(ConfigError::Range)?;
        self.ekf.validate().map_err(ConfigError::Range)?;
        self.reference.validate().map_err(ConfigError::Range)?;
        self.safety
            .validate()
            .map_err(|e| ConfigError::Range(e.to_string()))?;
        self.safety
            .check_reference(&self.reference)
            .map_err(ConfigError::Range)?;
        Ok(())
    }

    /// Samples after the first one: the run ends at the first sample at or past
    /// `duration_s`, as `aero run --duration` does.
    pub fn samples(&self) -> usize {
        (self.duration_s * self.rig.device.rate_hz).round() as usize
    }
}

/// One sample of a run: what the CSV and the figures show.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Row {
    /// What the loop made of the sample.
    pub out: LoopRow,
    /// True `[θ, θ̇, ψ, ψ̇]`.
    pub x: [f64; 4],
}

/// The middle of a line of `caseN.csv`: the simulated plant's true state.
#[derive(Serialize)]
struct CaseColumns {
    theta_true: f64,
    theta_dot_true: f64,
    psi_true: f64,
    psi_dot_true: f64,
}

/// A line of `caseN.csv`: the signals, the truth, then what replay reads.
fn csv_line(s: &Step) -> (SignalColumns, CaseColumns, ReplayColumns) {
    let [theta_true, theta_dot_true, psi_true, psi_dot_true] = s.row.x;
    let truth = CaseColumns {
        theta_true,
        theta_dot_true,
        psi_true,
        psi_dot_true,
    };
    (
        SignalColumns::new(&s.row.out),
        truth,
        ReplayColumns::new(s.index, &s.row.out, s.sample, s.command),
    )
}

/// One answered sample of a run, with what the loop read and sent.
pub struct Step<'a> {
    pub row: &'a Row,
    /// Samples answered so far, this one included (a record's `sample`).
    pub index: u64,
    pub sample: &'a SensorSample,
    pub command: &'a VoltageCommand,
}

/// What a run shows as it goes: every answered sample, and every event that
/// changed the pipeline between two (as `aero run --record` records them).
pub trait Observer {
    fn step(&mut self, step: &Step);
    fn event(&mut self, _event: Event) {}
}

/// The rows alone.
struct Rows<F>(F);

impl<F: FnMut(&Row)> Observer for Rows<F> {
    fn step(&mut self, step: &Step) {
        (self.0)(step.row)
    }
}

impl Row {
    pub fn is_finite(&self) -> bool {
        let r = &self.out;
        let scalars = [
            r.t,
            r.kpp_hat,
            r.kyy_hat,
            r.vp,
            r.vy,
            r.theta_ref,
            r.psi_ref,
        ];
        scalars
            .iter()
            .chain(&self.x)
            .chain(&r.x_hat)
            .chain(&r.y)
            .all(|v| v.is_finite())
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
    pub kpy_final: f64,
    pub kyp_final: f64,
    pub kpy_true: f64,
    pub kyp_true: f64,
    /// The identification monitor's last verdict.
    pub id_state: IdState,
    /// When the monitor last said *identified* (s of learning), if it did.
    pub identified_at_s: Option<f64>,
    pub max_abs_vp: f64,
    pub max_abs_vy: f64,
    /// First time after which both gain estimates stay within 2 % of the truth.
    pub gain_settle_s: Option<f64>,
    /// Samples at which a voltage hit its limit.
    pub saturated_samples: usize,
    /// Samples at which the decoupling matrix had to be regularised.
    pub regularised_samples: usize,
    /// The safety state at the end (`ARMED` unless something failed safe).
    pub final_state: String,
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
    fn new(cfg: &ScenarioConfig) -> Self {
        MetricsAccumulator {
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
            truth: (cfg.rig.truth.k_pp, cfg.rig.truth.k_yy),
        }
    }

    fn add(&mut self, row: &Row, dt: f64) {
        let r = &row.out;
        if r.t >= self.half {
            self.sq_pitch += (row.x[0] - r.theta_ref).powi(2);
            self.sq_yaw += (row.x[2] - r.psi_ref).powi(2);
            self.n_half += 1;
        }
        self.max_vp = self.max_vp.max(r.vp.abs());
        self.max_vy = self.max_vy.max(r.vy.abs());
        let within =
            |est: f64, truth: f64| (est - truth).abs() <= GAIN_SETTLE_TOLERANCE * truth.abs();
        if !(within(r.kpp_hat, self.truth.0) && within(r.kyy_hat, self.truth.1)) {
            self.last_outside = Some(r.t + dt);
        }
        self.saturated += r.saturated as usize;
        self.regularised += r.regularised as usize;
        self.all_finite &= row.is_finite();
    }
}

/// Why a run arms (from its first sample), as the transition and a record say.
pub const ARMS: &str = "aero sim";

/// Runs the closed loop, handing every sample to `sink`, and returns the metrics.
/// `progress` is told the fraction done now and then.
pub fn run(
    cfg: &ScenarioConfig,
    case: Option<Case>,
    sink: impl FnMut(&Row),
    progress: impl FnMut(f64),
) -> Result<Metrics, ConfigError> {
    observe(cfg, case, &mut Rows(sink), progress)
}

/// [`run`], showing `observer` each sample with its inputs and each event.
pub fn observe(
    cfg: &ScenarioConfig,
    case: Option<Case>,
    observer: &mut impl Observer,
    mut progress: impl FnMut(f64),
) -> Result<Metrics, ConfigError> {
    cfg.validate()?;
    let mut dev =
        DeviceModel::in_process(cfg.rig).map_err(|e| ConfigError::Range(e.to_string()))?;
    let [t0, td0, p0, pd0] = cfg.initial_state;
    dev.set_initial_state([t0, p0], [td0, pd0]);
    let mut core = Core::from_config(cfg);
    let dt = cfg.rig.period_s();
    let n = cfg.samples();
    let mut acc = MetricsAccumulator::new(cfg);
    let progress_every = (n / 100).max(1);
    let mut inbox = Vec::with_capacity(8);
    dev.exchange(Message::Hello(Hello::default()), &mut inbox);
    // Armed from the first sample, exactly when `aero run --arm` arms.
    core.arm_when_streaming(ARMS);
    core.stop_after(Some(cfg.duration_s));
    let mut rows = 0usize;
    let mut silent = 0;
    loop {
        let mut answer: Option<(VoltageCommand, bool)> = None;
        for msg in inbox.drain(..) {
            match &msg {
                Message::Info(i) => observer.event(Event {
                    after_sample: rows as u64,
                    what: What::device_info(i),
                }),
                Message::Fault(f) => observer.event(Event {
                    after_sample: rows as u64,
                    what: What::fault(f),
                }),
                _ => {}
            }
            match core.on_message(&msg) {
                Handled::Sample(out) => {
                    answer = Some((out.command, true));
                    let q = dev.plant().rig.state;
                    let row = Row {
                        out: out.row,
                        x: [q.q[0], q.q_dot[0], q.q[1], q.q_dot[1]],
                    };
                    acc.add(&row, dt);
                    // Said as `aero run --record` says it (replay takes it as
                    // information: the reset follows from the samples).
                    if out.estimator_reset
                        && let Some(reset) = core.last_estimator_reset()
                    {
                        observer.event(Event {
                            after_sample: rows as u64 + 1,
                            what: What::EstimatorReset {
                                why: reset.fault.to_string(),
                            },
                        });
                    }
                    if let Message::Sample(sample) = &msg {
                        observer.step(&Step {
                            row: &row,
                            index: rows as u64 + 1,
                            sample,
                            command: &out.command,
                        });
                    }
                    if rows.is_multiple_of(progress_every) {
                        progress(rows as f64 / n.max(1) as f64);
                    }
                    rows += 1;
                }
                Handled::Resend(c) => answer = Some((c, false)),
                Handled::Skipped(_)
                | Handled::Info { .. }
                | Handled::Incompatible { .. }
                | Handled::Fault(_)
                | Handled::Ignored => {}
            }
        }
        let Some((command, fresh)) = answer else {
            silent += 1;
            if dev.in_session() || silent > 2 {
                // Nothing comes any more: on a wire the sample timeout would fire.
                let ms = cfg.rig.device.watchdog_ms as f64;
                observer.event(Event {
                    after_sample: rows as u64,
                    what: What::SampleTimeout { ms },
                });
                core.on_sample_timeout(ms);
                break;
            }
            // A rebooted device streams again only after a new handshake, as on a wire.
            dev.exchange(Message::Hello(Hello::default()), &mut inbox);
            continue;
        };
        silent = 0;
        dev.exchange(Message::Command(command), &mut inbox);
        if !fresh {
            continue;
        }
        if core.on_sent(true).done {
            break;
        }
    }
    progress(1.0);

    let rms = |sq: f64| (sq / acc.n_half.max(1) as f64).sqrt();
    let (kpp_final, kyy_final) = core.fl().ekf.gains();
    let gains = core.fl().ekf.all_gains();
    Ok(Metrics {
        case: case.map(Case::number),
        duration_s: cfg.duration_s,
        rate_hz: cfg.rig.device.rate_hz,
        seed: cfg.rig.device.seed,
        rms_pitch_rad: rms(acc.sq_pitch),
        rms_yaw_rad: rms(acc.sq_yaw),
        kpp_final,
        kyy_final,
        kpp_true: cfg.rig.truth.k_pp,
        kyy_true: cfg.rig.truth.k_yy,
        kpy_final: gains.k_py,
        kyp_final: gains.k_yp,
        kpy_true: cfg.rig.truth.k_py,
        kyp_true: cfg.rig.truth.k_yp,
        id_state: core.fl().id_state(),
        identified_at_s: core.fl().monitor.identified_at_s(),
        max_abs_vp: acc.max_vp,
        max_abs_vy: acc.max_vy,
        gain_settle_s: match acc.last_outside {
            None => Some(0.0),
            Some(t) if t < cfg.duration_s => Some(t),
            Some(_) => None,
        },
        saturated_samples: acc.saturated,
        regularised_samples: acc.regularised,
        final_state: format!("{:?}", core.state()).to_uppercase(),
        all_finite: acc.all_finite,
    })
}

/// Runs and keeps every row (for CSV and figures).
pub fn run_recorded(
    cfg: &ScenarioConfig,
    case: Option<Case>,
    progress: impl FnMut(f64),
) -> Result<(Metrics, Vec<Row>), ConfigError> {
    let mut rows = Vec::with_capacity(cfg.samples() + 1);
    let metrics = run(cfg, case, |r| rows.push(*r), progress)?;
    Ok((metrics, rows))
}

/// The CSV of a run (`caseN.csv`), written one row at a time so that a long run
/// streams to disk instead of being held.
pub struct CsvRows<W: Write>(csv::Writer<W>);

impl<W: Write> CsvRows<W> {
    pub fn new(out: W) -> Self {
        CsvRows(csv::Writer::from_writer(out))
    }

    /// Writes `step` (the header line before the first).
    pub fn write(&mut self, step: &Step) -> csv::Result<()> {
        self.0.serialize(csv_line(step))
    }

    pub fn finish(mut self) -> csv::Result<()> {
        self.0.flush()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aero_model::reference::Reference;

    #[test]
    fn presets_differ_only_where_the_paper_says() {
        let c1 = Case::FixedWrongGains.preset();
        let c2 = Case::Identified.preset();
        let c3 = Case::IdentifiedNoisy.preset();
        assert_eq!(c1.ekf.identify, Identify::None);
        assert_eq!(
            (c2.ekf.identify, c3.ekf.identify),
            (Identify::Direct, Identify::Direct)
        );
        assert_eq!(c3.rig.effects.angle_noise_std, 0.01);
        assert_eq!(c2.rig.effects.angle_noise_std, 0.0);
        for c in [&c1, &c2, &c3] {
            assert_eq!((c.model.k_pp, c.model.k_yy), (0.099, 0.099));
            assert_eq!((c.rig.truth.k_pp, c.rig.truth.k_yy), (0.01144, 0.01144));
            assert_eq!((c.controller.k1, c.controller.k2), (1.7, 7.0));
            assert_eq!(c.ekf.q_diag, [1.0; 6]);
            assert_eq!(c.ekf.r_diag, [4e6; 2]);
            assert_eq!(c.rig.device.rate_hz, 1000.0);
            let effects = aero_sim_device::Effects {
                angle_noise_std: 0.0,
                ..c.rig.effects
            };
            assert_eq!(effects, aero_sim_device::Effects::default());
        }
    }

    #[test]
    fn overlay_merges_tables_and_replaces_shapes() {
        let cfg = Case::Identified
            .preset()
            .overlay_toml(
                "[rig.device]\nseed = 9\n[rig.truth]\nk_yy = 0.02\n[ekf]\nr_diag = [1.0, 2.0]\n\
                 [reference.yaw]\nshape = \"smooth_step\"\nfrom = 0.0\nto = 0.2\nstart_s = 1.0\nrise_s = 2.0\n",
            )
            .unwrap();
        assert_eq!(cfg.rig.device.seed, 9);
        assert_eq!(cfg.rig.truth.k_yy, 0.02);
        assert_eq!(
            cfg.rig.truth.k_pp, 0.01144,
            "untouched keys keep the preset"
        );
        assert_eq!(cfg.ekf.r_diag, [1.0, 2.0]);
        assert_eq!(cfg.ekf.identify, Identify::Direct);
        assert!(matches!(
            cfg.reference.yaw,
            Reference::SmoothStep { to: 0.2, .. }
        ));
        assert!(matches!(cfg.reference.pitch, Reference::Sine { .. }));
    }

    #[test]
    fn a_transmit_delay_is_refused_in_process() {
        let cfg = Case::Identified
            .preset()
            .overlay_toml("duration_s = 0.1\n[rig.faults]\ndelay_ms = 2.0\n")
            .unwrap();
        let err = run(&cfg, None, |_| {}, |_| {}).unwrap_err().to_string();
        assert!(
            err.contains("rig.faults.delay_ms = 2") && err.contains("means nothing"),
            "{err}"
        );
    }

    #[test]
    fn overlay_errors_name_the_key() {
        let base = Case::Identified.preset();
        let error = |toml: &str| base.overlay_toml(toml).unwrap_err().to_string();
        let err = error("[rig.truth]\nkpp = 1.0\n");
        assert!(err.contains("kpp"), "{err}");
        let err = error("[rig.device]\nrate_hz = 0.5\n");
        assert!(
            err.contains("rig.device.rate_hz = 0.5") && err.contains("[1, 10000]"),
            "{err}"
        );
        let err = error("[ekf]\nq_diag = [1.0]\n");
        assert!(err.contains("q_diag"), "{err}");
        let err = error("[rig.truth]\ni_p = -1.0\n");
        assert!(err.contains("rig.truth.i_p = -1"), "{err}");
    }

    #[test]
    fn old_keys_say_where_they_moved() {
        let base = Case::Identified.preset();
        for (doc, moved_to) in [
            ("[truth]\nk_pp = 0.02\n", "rig.truth"),
            (
                "[noise]\nangle_std_rad = 0.01\n",
                "rig.effects.angle_noise_std",
            ),
            ("rate_hz = 500.0\n", "rig.device.rate_hz"),
            ("seed = 3\n", "rig.device.seed"),
        ] {
            let err = base.overlay_toml(doc).unwrap_err().to_string();
            assert!(err.contains(moved_to), "{doc}: {err}");
        }
    }

    #[test]
    fn quantization_and_millivolts_reach_the_loop() {
        let mut cfg = Case::Identified.preset();
        cfg.duration_s = 2.0;
        cfg.rig.effects.quantize = true;
        let (m, rows) = run_recorded(&cfg, None, |_| {}).unwrap();
        let per = std::f64::consts::TAU / 2880.0;
        assert!(rows.iter().any(|r| r.out.y[0] != 0.0));
        for r in &rows {
            let counts = r.out.y[0] / per;
            assert!((counts - counts.round()).abs() < 1e-6, "{}", r.out.y[0]);
            assert!((r.x[0] - r.out.y[0]).abs() <= 0.5 * per + 1e-12);
            assert!(
                (r.out.vp * 1000.0 - (r.out.vp * 1000.0).round()).abs() < 1e-6,
                "{}",
                r.out.vp
            );
        }
        assert_eq!(m.final_state, "ARMED");
    }

    #[test]
    fn the_loop_is_the_daemons_core_armed_after_the_first_sample() {
        let mut cfg = Case::Identified.preset();
        cfg.duration_s = 0.5;
        let (_, rows) = run_recorded(&cfg, None, |_| {}).unwrap();
        // Disarmed at the first sample (0 V), armed from the second: the safety state
        // machine is in the loop.
        assert_eq!((rows[0].out.vp, rows[0].out.vy), (0.0, 0.0));
        assert!(rows[1..].iter().any(|r| r.out.vp != 0.0));
        // A beam that starts beyond the envelope fails safe and stays at 0 V.
        cfg.initial_state = [70f64.to_radians(), 0.0, 0.0, 0.0];
        let (m, rows) = run_recorded(&cfg, None, |_| {}).unwrap();
        assert_eq!(m.final_state, "FAILSAFE");
        assert!(rows.iter().all(|r| r.out.vp == 0.0 && r.out.vy == 0.0));
    }

    #[test]
    fn settle_time_and_rms_are_computed_from_the_rows() {
        let mut cfg = Case::Identified.preset();
        cfg.duration_s = 4.0;
        let (m, rows) = run_recorded(&cfg, None, |_| {}).unwrap();
        // t = 0 to t = 4 s inclusive, as `aero run --duration 4` stops.
        assert_eq!(rows.len(), 4001);
        assert!((rows[4000].out.t - 4.0).abs() < 1e-9);
        let half: Vec<&Row> = rows.iter().filter(|r| r.out.t >= 2.0).collect();
        let rms = (half
            .iter()
            .map(|r| (r.x[0] - r.out.theta_ref).powi(2))
            .sum::<f64>()
            / half.len() as f64)
            .sqrt();
        assert!((m.rms_pitch_rad - rms).abs() < 1e-15);
        // 4 s is far too short to identify from 0.099: never settled.
        assert_eq!(m.gain_settle_s, None);
        let max_vp = rows.iter().map(|r| r.out.vp.abs()).fold(0.0, f64::max);
        assert_eq!(m.max_abs_vp, max_vp);
    }
}
