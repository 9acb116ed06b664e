//! `aero replay`: a record run through the pipeline again (see [`crate::record`]).
//!
//! The pipeline is rebuilt from the record's configuration and fed, in order,
//! every recorded sample and every recorded event. Two ways:
//! - **as recorded** (the record's own configuration): closed loop, the pipeline's
//!   own commands drive its prediction, exactly as on the rig. Every estimate and
//!   command must then equal the recorded one bit for bit; the first that does
//!   not is named (sample and column).
//! - **open loop** (another configuration): the rig's motion is the record's, so
//!   the filter predicts with the commands the rig was really sent, and the new
//!   estimates are set beside the recorded ones.
//!
//! Either way the innovations are checked per axis: their RMS, and the mean
//! normalised innovation squared against its χ² bounds.

use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use aero_bridge::rig::proto::{Message, VoltageCommand};
use serde::{Deserialize, Serialize};

use crate::daemon::config::DaemonConfig;
use crate::pipeline::core::{Core, Handled, LoopRow};
use crate::record::{
    self, COMMAND_COLUMNS, End, Event, Header, OUTPUT_COLUMNS, RowIn, STATE_COLUMNS, What,
};
use crate::scenario::ScenarioConfig;

/// Where the arm and disarm of the ground come from (as the daemon names them).
const GROUND: &str = "ground station";

/// How the pipeline is driven.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Its own commands drive it, and every output is compared with the record.
    AsRecorded,
    /// The recorded commands drive it.
    OpenLoop,
}

/// One replayed row: what the pipeline computed for a recorded sample.
#[derive(Clone, Debug)]
pub struct Replayed {
    pub row: LoopRow,
    pub command: VoltageCommand,
}

impl Replayed {
    /// The values of [`OUTPUT_COLUMNS`], computed.
    pub fn values(&self) -> [f64; 17] {
        let r = &self.row;
        [
            r.y[0],
            r.y[1],
            r.x_hat[0],
            r.x_hat[1],
            r.x_hat[2],
            r.x_hat[3],
            r.kpp_hat,
            r.kyy_hat,
            r.kpy_hat,
            r.kyp_hat,
            r.vp,
            r.vy,
            r.theta_ref,
            r.psi_ref,
            r.trace_p,
            r.nis,
            r.t,
        ]
    }
}

/// The first place a replay as recorded differs from the record.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Difference {
    pub sample: u64,
    pub column: String,
    pub recorded: String,
    pub replayed: String,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The measured angles come straight from an input column: name it.
        let from = match self.column.as_str() {
            "theta" => " (from pitch_counts)",
            "psi" => " (from yaw_counts)",
            _ => "",
        };
        write!(
            f,
            "sample {}, column {}{from}: recorded {}, replayed {}",
            self.sample, self.column, self.recorded, self.replayed
        )
    }
}

/// One axis' innovations over the replay.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct AxisCheck {
    /// Innovation RMS (rad).
    pub rms: f64,
    /// Mean of `ν²/S` (each χ² with one degree of freedom when the filter is
    /// consistent).
    pub mean_nis: f64,
    /// The 95 % interval of that mean for a consistent filter.
    pub bounds: [f64; 2],
    pub samples: u64,
}

impl AxisCheck {
    /// Where the mean NIS lies: "below" (the filter thinks itself worse than it
    /// is: R or Q too large), "within", or "above" (too confident).
    pub fn verdict(&self) -> &'static str {
        if self.mean_nis < self.bounds[0] {
            "below"
        } else if self.mean_nis > self.bounds[1] {
            "above"
        } else {
            "within"
        }
    }
}

#[derive(Default)]
struct AxisSums {
    sq: f64,
    nis: f64,
    n: u64,
}

impl AxisSums {
    fn add(&mut self, nu: f64, var: f64) {
        if nu.is_finite() && var.is_finite() && var > 0.0 {
            self.sq += nu * nu;
            self.nis += nu * nu / var;
            self.n += 1;
        }
    }

    fn check(&self) -> AxisCheck {
        if self.n == 0 {
            return AxisCheck::default();
        }
        let n = self.n as f64;
        AxisCheck {
            rms: (self.sq / n).sqrt(),
            mean_nis: self.nis / n,
            bounds: [chi2_quantile(0.025, n) / n, chi2_quantile(0.975, n) / n],
            samples: self.n,
        }
    }
}

/// The `p` quantile of χ² with `k` degrees of freedom, by the Wilson–Hilferty
/// cube-root normal approximation (within 0.1 % for k ≥ 30; a replay has
/// thousands). Only the two 95 % tails are needed.
fn chi2_quantile(p: f64, k: f64) -> f64 {
    // Standard normal quantiles of 0.025 and 0.975.
    let z = if p < 0.5 {
        -1.959_963_985
    } else {
        1.959_963_985
    };
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// The configuration a record was made with, which replay rebuilds the pipeline
/// from.
#[derive(Clone, Debug, PartialEq)]
pub enum Recorded {
    /// `aero run --record`'s (`[config]`).
    Run(Box<DaemonConfig>),
    /// `aero sim --out`'s (`[scenario]`): the simulated rig ran in process.
    Sim(Box<ScenarioConfig>),
}

impl Recorded {
    /// The config file `text` laid over this one, as the command that made the
    /// record would have read it.
    pub fn overlay_toml(&self, text: &str) -> Result<Recorded, OverlayError> {
        Ok(match self {
            Recorded::Run(c) => Recorded::Run(Box::new(
                c.overlay_toml(text)
                    .map_err(|e| OverlayError(e.to_string()))?,
            )),
            Recorded::Sim(c) => Recorded::Sim(Box::new(
                c.overlay_toml(text)
                    .map_err(|e| OverlayError(e.to_string()))?,
            )),
        })
    }
}

/// A config file that does not lay over a record's configuration.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct OverlayError(String);

/// A whole sidecar, read back.
#[derive(Clone, Debug)]
pub struct Meta {
    pub record: Header,
    pub config: Recorded,
    pub event: Vec<Event>,
    pub end: Option<End>,
}

/// A sidecar as written: one of `[config]` and `[scenario]`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MetaFile {
    record: Header,
    config: Option<DaemonConfig>,
    scenario: Option<ScenarioConfig>,
    #[serde(default)]
    event: Vec<Event>,
    end: Option<End>,
}

/// The most a sidecar may hold (a day of events is far less).
const MAX_META_BYTES: u64 = 64 << 20;

impl Meta {
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = aero_bridge::small_file::read_text(path, MAX_META_BYTES)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Self::parse(&text, path)
    }

    /// A sidecar's text (`path` names where it came from in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, String> {
        let meta: MetaFile = toml::from_str(text).map_err(|e| {
            format!("{}: {}", path.display(), e.message())
                + &e.span()
                    .map(|s| format!(" (line {})", text[..s.start].lines().count().max(1)))
                    .unwrap_or_default()
        })?;
        // Again through a TOML value, as `--config` is read: that reading also
        // refuses an array of the wrong length (a `q_diag` of 7).
        toml::from_str::<toml::Table>(text)
            .and_then(|t| toml::Value::Table(t).try_into::<MetaFile>())
            .map_err(|e| format!("{}: {}", path.display(), e.message()))?;
        if meta.record.format != record::FORMAT {
            return Err(format!(
                "{}: record format {}, this aero reads format {}",
                path.display(),
                meta.record.format,
                record::FORMAT
            ));
        }
        let config = match (meta.config, meta.scenario) {
            (Some(c), None) => Recorded::Run(Box::new(c)),
            (None, Some(c)) => Recorded::Sim(Box::new(c)),
            (c, _) => {
                return Err(format!(
                    "{}: {}: a sidecar holds exactly one of [config] (aero run's) and \
                     [scenario] (aero sim's)",
                    path.display(),
                    if c.is_some() { "both" } else { "neither" }
                ));
            }
        };
        let invalid = |what: String| format!("{}: {what}", path.display());
        match &config {
            Recorded::Run(c) => c
                .validate()
                .map_err(|e| invalid(format!("[config]: {e}")))?,
            Recorded::Sim(c) => c
                .validate()
                .map_err(|e| invalid(format!("[scenario]: {e}")))?,
        }
        for (i, e) in meta.event.iter().enumerate() {
            check_event(&e.what, &config).map_err(|why| {
                invalid(format!(
                    "event {} (after sample {}): {why}",
                    i + 1,
                    e.after_sample
                ))
            })?;
        }
        Ok(Meta {
            record: meta.record,
            config,
            event: meta.event,
            end: meta.end,
        })
    }
}

/// An event the daemon could have recorded: what the rig protocol and the
/// parameter table let through, and nothing an edit could add.
fn check_event(what: &What, cfg: &Recorded) -> Result<(), String> {
    match what {
        What::DeviceInfo { .. } => {
            if let Some(Message::Info(info)) = what.message()
                && let Some(field) = info.invalid_field()
            {
                return Err(format!(
                    "device_info with {field} = 0, which the rig protocol refuses"
                ));
            }
        }
        What::Param { name, value } => {
            if crate::daemon::config::params::static_name(name).is_none() {
                return Err(format!("param {name:?} is not a parameter of aero run"));
            }
            if !value.is_finite() {
                return Err(format!(
                    "param {name} = {value} is not a number a ground station can set"
                ));
            }
            if matches!(cfg, Recorded::Sim(_)) {
                return Err(format!(
                    "a parameter edit ({name}) in the record of an `aero sim` run, which takes none"
                ));
            }
        }
        What::SampleTimeout { ms } if !(ms.is_finite() && *ms >= 0.0) => {
            return Err(format!(
                "sample_timeout ms = {} is not a duration",
                aero_model::show::num(*ms)
            ));
        }
        _ => {}
    }
    Ok(())
}

/// What a replay came to.
#[derive(Clone, Debug, Serialize)]
pub struct Outcome {
    pub samples: u64,
    pub events: usize,
    /// As recorded: the first difference, `None` when every value matched.
    pub first_difference: Option<Difference>,
    pub pitch: AxisCheck,
    pub yaw: AxisCheck,
}

/// A record that cannot be replayed, and why.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ReplayError(pub String);

/// What the rows are read from: the file, no line longer than
/// [`aero_bridge::small_file::LINE_MAX_BYTES`].
type RowSource = aero_bridge::small_file::BoundedLines<std::io::BufReader<std::fs::File>>;

/// A record's rows, read as they are replayed (a long record is never held whole).
pub struct Rows {
    reader: RowsOf,
    path: String,
}

/// Where the rows are read from.
enum RowsOf {
    Csv(csv::DeserializeRecordsIntoIter<RowSource, RowIn>),
    /// An MCAP record's `/aero/record` (see `crate::daemon::mcap_record`).
    Mcap(crate::daemon::mcap_record::McapRows),
}

impl Iterator for Rows {
    type Item = Result<RowIn, ReplayError>;
    fn next(&mut self) -> Option<Self::Item> {
        let reader = match &mut self.reader {
            RowsOf::Csv(r) => r,
            RowsOf::Mcap(m) => return m.next().map(|r| r.map_err(ReplayError)),
        };
        reader.next().map(|r| {
            r.map_err(|e| {
                let line = e
                    .position()
                    .map_or(String::new(), |p| format!(" line {}", p.line()));
                ReplayError(format!("{}{line}: {e}", self.path))
            })
        })
    }
}

/// Opens the record `csv` and its sidecar for replay: the sidecar must be there
/// and the last line whole.
pub fn open(csv: &Path) -> Result<(Meta, Rows), ReplayError> {
    if crate::daemon::mcap_record::is_mcap(csv) {
        return open_mcap(csv);
    }
    let meta_path = record::meta_path(csv);
    if !meta_path.exists() {
        return Err(ReplayError(format!(
            "{}: no sidecar {} beside it: only a record written by `aero run --record` \
             or `aero sim --out` can be replayed",
            csv.display(),
            meta_path.display()
        )));
    }
    let meta = Meta::load(&meta_path).map_err(ReplayError)?;
    no_dropped_rows(&meta, csv)?;
    let mut file = aero_bridge::small_file::open(csv)
        .map_err(|e| ReplayError(format!("{}: {e}", csv.display())))?;
    let len = file
        .metadata()
        .map_err(|e| ReplayError(format!("{}: {e}", csv.display())))?
        .len();
    let mut last = [0u8; 1];
    if len > 0 {
        file.seek(SeekFrom::End(-1))
            .and_then(|_| file.read_exact(&mut last))
            .and_then(|()| file.seek(SeekFrom::Start(0)).map(|_| ()))
            .map_err(|e| ReplayError(format!("{}: {e}", csv.display())))?;
    }
    if len == 0 || last[0] != b'\n' {
        return Err(ReplayError(format!(
            "{}: the last line is cut (the run was killed while writing it): delete it \
             to replay the rows before",
            csv.display()
        )));
    }
    let reader = csv::Reader::from_reader(aero_bridge::small_file::BoundedLines::new(
        std::io::BufReader::new(file),
        aero_bridge::small_file::LINE_MAX_BYTES,
    ))
    .into_deserialize();
    Ok((
        meta,
        Rows {
            reader: RowsOf::Csv(reader),
            path: csv.display().to_string(),
        },
    ))
}

/// A record whose `[end]` counts dropped rows has gaps: refused.
fn no_dropped_rows(meta: &Meta, path: &Path) -> Result<(), ReplayError> {
    match &meta.end {
        Some(end) if end.rows_dropped > 0 => Err(ReplayError(format!(
            "{}: the recorder dropped {} rows (its [end] says so): a record with gaps \
             cannot be replayed",
            path.display(),
            end.rows_dropped
        ))),
        _ => Ok(()),
    }
}

/// An MCAP record: its sidecar from its metadata, its rows from `/aero/record`,
/// read as a CSV line is. A file cut by a kill is read up to its last whole
/// message, and said so.
fn open_mcap(path: &Path) -> Result<(Meta, Rows), ReplayError> {
    let opened = crate::daemon::mcap_record::open(path).map_err(ReplayError)?;
    let meta = Meta::parse(&opened.sidecar, path).map_err(ReplayError)?;
    no_dropped_rows(&meta, path)?;
    if opened.cut {
        tracing::warn!(
            "{}: no footer (the run was killed): replaying up to its last whole message",
            path.display()
        );
    }
    Ok((
        meta,
        Rows {
            reader: RowsOf::Mcap(opened.rows),
            path: path.display().to_string(),
        },
    ))
}

/// Replays `rows` (with the sidecar's events) through a pipeline built from
/// `cfg`, handing each recorded row and its replay to `sink`.
pub fn replay(
    meta: &Meta,
    cfg: &Recorded,
    rows: impl Iterator<Item = Result<RowIn, ReplayError>>,
    mode: Mode,
    mut sink: impl FnMut(&RowIn, &Replayed) -> Result<(), ReplayError>,
) -> Result<Outcome, ReplayError> {
    let mut cfg = cfg.clone();
    let mut core = match &cfg {
        Recorded::Run(c) => {
            c.validate().map_err(|e| ReplayError(e.to_string()))?;
            let mut core = Core::from_config(&**c);
            core.set_link_timing(c.link.timing());
            core
        }
        // `aero sim` runs on no link: nothing to time.
        Recorded::Sim(c) => {
            c.validate().map_err(|e| ReplayError(e.to_string()))?;
            Core::from_config(&**c)
        }
    };
    if let Some(source) = &meta.record.arm {
        // The reason only labels the transition; a record names few.
        core.arm_when_streaming(Box::leak(source.clone().into_boxed_str()));
    }
    core.stop_after(meta.record.duration_s);
    let mut events = meta.event.iter().peekable();
    let mut expected = 1u64;
    let mut first_difference = None;
    let (mut pitch, mut yaw) = (AxisSums::default(), AxisSums::default());
    for row in rows {
        let row = row?;
        if row.sample != expected {
            return Err(ReplayError(if row.sample > expected {
                format!(
                    "rows for samples {expected}–{} are missing (dropped by the recorder): \
                     a record with gaps cannot be replayed",
                    row.sample - 1
                )
            } else {
                format!(
                    "sample {} comes after sample {}: not a record",
                    row.sample,
                    expected - 1
                )
            }));
        }
        while let Some(e) = events.next_if(|e| e.after_sample < row.sample) {
            apply(&mut core, &mut cfg, &e.what)?;
        }
        let out = match core.on_message(&Message::Sample(row.sensor_sample())) {
            Handled::Sample(out) => out,
            other => {
                return Err(ReplayError(format!(
                    "sample {}: the pipeline does not take it on replay ({other:?}): the \
                     record and its sidecar do not belong together",
                    row.sample
                )));
            }
        };
        let replayed = Replayed {
            row: out.row,
            command: out.command,
        };
        if mode == Mode::AsRecorded && first_difference.is_none() {
            first_difference = compare(&row, &replayed);
        }
        if mode == Mode::OpenLoop {
            core.use_command(recorded_command(&row));
        }
        pitch.add(out.row.innovation[0], out.row.innovation_var[0]);
        yaw.add(out.row.innovation[1], out.row.innovation_var[1]);
        sink(&row, &replayed)?;
        core.on_sent(true);
        expected += 1;
    }
    // Events after the last sample change nothing replay shows; they are applied
    // so that one naming an unknown kind would still be noticed by its parse.
    for e in events {
        apply(&mut core, &mut cfg, &e.what)?;
    }
    let samples = expected - 1;
    if samples == 0 {
        return Err(ReplayError(
            "the record has its header and no rows: nothing to replay (the run ended \
             before its first sample)"
                .into(),
        ));
    }
    if let Some(end) = &meta.end
        && end.rows != samples
    {
        return Err(ReplayError(format!(
            "the record holds {samples} rows where its sidecar's [end] says {}: {}",
            end.rows,
            if samples < end.rows {
                "the file was cut after the run (a copy that stopped short?)"
            } else {
                "rows were added after the run, or the sidecar is another record's"
            }
        )));
    }
    Ok(Outcome {
        samples,
        events: meta.event.len(),
        first_difference,
        pitch: pitch.check(),
        yaw: yaw.check(),
    })
}

fn recorded_command(row: &RowIn) -> VoltageCommand {
    VoltageCommand {
        seq: row.cmd_seq,
        answers: row.seq,
        pitch_mv: row.cmd_pitch_mv,
        yaw_mv: row.cmd_yaw_mv,
        enable: row.cmd_enable != 0,
    }
}

/// One event, as the daemon applied it.
fn apply(core: &mut Core, cfg: &mut Recorded, what: &What) -> Result<(), ReplayError> {
    match what {
        What::DeviceInfo { .. } | What::Fault { .. } => {
            if let Some(msg) = what.message() {
                core.on_message(&msg);
            }
        }
        What::LinkLost { why } => {
            core.on_link_lost(why.clone());
        }
        What::SampleTimeout { ms } => {
            core.on_sample_timeout(*ms);
        }
        What::Arm { link_healthy } => {
            let _ = core.arm(*link_healthy, GROUND);
        }
        What::Disarm => {
            core.disarm(GROUND);
        }
        What::Param { name, value } => match cfg {
            // Refused edits were refused on the rig too: the same rule decides.
            Recorded::Run(cfg) => {
                let _ = crate::daemon::run::set_param(core, cfg, name, *value as f32);
            }
            Recorded::Sim(_) => {
                return Err(ReplayError(format!(
                    "a parameter edit ({name} = {value}) in the record of an `aero sim` run, \
                     which takes none: the sidecar was edited"
                )));
            }
        },
        // The pipeline resets its estimator from the samples alone; the rows that
        // follow are compared as any others.
        What::EstimatorReset { .. } => {}
    }
    Ok(())
}

/// The first column where the replay differs from the record, bit for bit.
fn compare(row: &RowIn, r: &Replayed) -> Option<Difference> {
    let diff = |column: &str, recorded: String, replayed: String| {
        Some(Difference {
            sample: row.sample,
            column: column.to_owned(),
            recorded,
            replayed,
        })
    };
    for ((name, rec), rep) in OUTPUT_COLUMNS.iter().zip(row.out.values()).zip(r.values()) {
        if rec.to_bits() != rep.to_bits() && !(rec.is_nan() && rep.is_nan()) {
            return diff(name, rec.to_string(), rep.to_string());
        }
    }
    let c = &r.command;
    let recorded = [
        i64::from(row.cmd_seq),
        row.cmd_pitch_mv.into(),
        row.cmd_yaw_mv.into(),
        row.cmd_enable.into(),
    ];
    let replayed = [
        i64::from(c.seq),
        c.pitch_mv.into(),
        c.yaw_mv.into(),
        i64::from(c.enable),
    ];
    for ((name, rec), rep) in COMMAND_COLUMNS.iter().zip(recorded).zip(replayed) {
        if rec != rep {
            return diff(name, rec.to_string(), rep.to_string());
        }
    }
    let [state_col, id_state_col] = STATE_COLUMNS;
    let state = record::state_text(r.row.state);
    if row.out.state != state {
        return diff(state_col, row.out.state.clone(), state);
    }
    if row.out.id_state != r.row.id_state.name() {
        return diff(
            id_state_col,
            row.out.id_state.clone(),
            r.row.id_state.name().to_owned(),
        );
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sidecar_is_valid_toml_after_every_append_and_reads_back() {
        let header = Header::new(Some("--arm"), Some(2.5));
        let cfg = DaemonConfig::default();
        let mut text = record::opening_text(&header, record::MadeBy::Run, &cfg).unwrap();
        let events = vec![
            Event {
                after_sample: 0,
                what: What::DeviceInfo {
                    version: 1,
                    pitch_counts_per_rev: 2880,
                    yaw_counts_per_rev: 4096,
                    sample_rate_hz: 1000,
                    device_id: 7,
                    has_gyro: false,
                },
            },
            Event {
                after_sample: 250,
                what: What::Param {
                    name: "EKF_R_TH".into(),
                    value: 1.5e-7,
                },
            },
            Event {
                after_sample: 300,
                what: What::Disarm,
            },
            Event {
                after_sample: 301,
                what: What::Arm { link_healthy: true },
            },
        ];
        for e in &events {
            text.push_str(&record::event_text(e).unwrap());
            toml::from_str::<toml::Table>(&text).expect("valid TOML after an append");
        }
        text.push_str(
            &record::end_text(&End {
                rows: 900,
                rows_dropped: 0,
                error: None,
            })
            .unwrap(),
        );
        let path = std::env::temp_dir().join(format!("aero-meta-{}.toml", std::process::id()));
        std::fs::write(&path, &text).unwrap();
        let meta = Meta::load(&path).unwrap();
        std::fs::remove_file(&path).ok();
        assert_eq!(meta.record, header);
        assert_eq!(
            meta.config,
            Recorded::Run(Box::new(cfg)),
            "the config round-trips exactly"
        );
        assert_eq!(meta.event, events);
        assert_eq!(meta.end.unwrap().rows, 900);
    }

    #[test]
    fn a_config_is_not_a_sidecar_and_another_format_is_named() {
        let dir = std::env::temp_dir();
        let path = dir.join(format!("aero-meta-bad-{}.toml", std::process::id()));
        std::fs::write(&path, "[model]\nk_pp = 0.01\n").unwrap();
        let err = Meta::load(&path).unwrap_err();
        assert!(err.contains("record"), "{err}");
        let mut text = record::opening_text(
            &Header::new(None, None),
            record::MadeBy::Run,
            &DaemonConfig::default(),
        )
        .unwrap();
        text = text.replace("format = 1", "format = 99");
        std::fs::write(&path, &text).unwrap();
        let err = Meta::load(&path).unwrap_err();
        assert!(err.contains("record format 99"), "{err}");
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn a_sim_sidecar_round_trips_its_scenario_and_holds_one_config() {
        let scenario = crate::scenario::Case::IdentifiedNoisy.preset();
        let header = Header::new(Some("aero sim"), Some(scenario.duration_s));
        let text = record::opening_text(&header, record::MadeBy::Sim, &scenario).unwrap();
        let path = std::env::temp_dir().join(format!("aero-meta-sim-{}.toml", std::process::id()));
        std::fs::write(&path, &text).unwrap();
        let meta = Meta::load(&path).unwrap();
        assert_eq!(
            meta.config,
            Recorded::Sim(Box::new(scenario)),
            "the scenario round-trips exactly"
        );
        std::fs::write(&path, text + "\n[config]\n").unwrap();
        let err = Meta::load(&path).unwrap_err();
        assert!(err.contains("both"), "{err}");
        let bare = format!("[record]\n{}", toml::to_string(&header).unwrap());
        std::fs::write(&path, bare).unwrap();
        let err = Meta::load(&path).unwrap_err();
        assert!(err.contains("neither"), "{err}");
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn a_sidecar_is_checked_as_strictly_as_a_config() {
        let path =
            std::env::temp_dir().join(format!("aero-meta-strict-{}.toml", std::process::id()));
        let good = record::opening_text(
            &Header::new(None, None),
            record::MadeBy::Run,
            &DaemonConfig::default(),
        )
        .unwrap();
        let load = |text: &str| {
            std::fs::write(&path, text).unwrap();
            Meta::load(&path)
        };
        assert!(load(&good).is_ok());
        // q_diag of 7 and of 100 000 entries (the filter has 6 states).
        let q = |n: usize| {
            let list = vec!["1.0"; n].join(", ");
            let at = good.find("q_diag = ").expect("the config writes q_diag");
            let end = at + good[at..].find('\n').unwrap();
            format!("{}q_diag = [{list}]{}", &good[..at], &good[end..])
        };
        for n in [7, 100_000] {
            let err = load(&q(n)).unwrap_err();
            assert!(err.contains("length"), "q_diag of {n}: {err}");
        }
        let event = |what: What| {
            good.clone()
                + &record::event_text(&Event {
                    after_sample: 3,
                    what,
                })
                .unwrap()
        };
        let evil = What::Param {
            name: "EVIL".into(),
            value: 1.0,
        };
        let err = load(&event(evil)).unwrap_err();
        assert!(err.contains("\"EVIL\" is not a parameter"), "{err}");
        let nan = What::Param {
            name: "CTL_K1".into(),
            value: f64::NAN,
        };
        let err = load(&event(nan)).unwrap_err();
        assert!(err.contains("CTL_K1 = NaN"), "{err}");
        let zero_counts = What::DeviceInfo {
            version: 1,
            pitch_counts_per_rev: 0,
            yaw_counts_per_rev: 4096,
            sample_rate_hz: 1000,
            device_id: 7,
            has_gyro: false,
        };
        let err = load(&event(zero_counts)).unwrap_err();
        assert!(err.contains("pitch_counts_per_rev = 0"), "{err}");
        assert!(err.contains("event 1 (after sample 3)"), "{err}");
        // A config value out of its range, as --config would say it.
        let err =
            load(&good.replace("sample_timeout_ms = ", "sample_timeout_ms = 1e308 #")).unwrap_err();
        assert!(err.contains("[config]: link.sample_timeout_ms"), "{err}");
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn chi2_bounds_hold_the_mean_of_one_degree_of_freedom() {
        // χ²(1000) 2.5 % and 97.5 % are 914.3 and 1089.5 (tables).
        assert!((chi2_quantile(0.025, 1000.0) - 914.3).abs() < 0.5);
        assert!((chi2_quantile(0.975, 1000.0) - 1089.5).abs() < 0.5);
        let mut s = AxisSums::default();
        for _ in 0..1000 {
            s.add(1.0, 1.0);
        }
        let c = s.check();
        assert_eq!((c.mean_nis, c.verdict()), (1.0, "within"));
        s.add(f64::NAN, 1.0);
        assert_eq!(s.check().samples, 1000, "a NaN innovation is not counted");
    }
}
