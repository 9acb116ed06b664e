//! A record `aero replay` can run again: what `aero run --record FILE.csv` writes
//! besides the rows, and how it is read back.
//!
//! Three things make a run's every estimate and command reproducible:
//! - per row (the CSV), what the pipeline read and did: its sample number, the
//!   device's sequence number, timestamp, raw counts and status, and the command
//!   it sent (millivolts, as on the wire), beside the estimates;
//! - the sidecar `FILE.csv.meta.toml`: the software that wrote it, the resolved
//!   configuration (`[config]`, a whole `aero run` config; or `[scenario]`, a whole
//!   `aero sim` one, for `aero sim --out DIR`'s `caseN.csv`) and how the run was
//!   started (`[record]`);
//! - in the same sidecar, every event that changed the pipeline between two
//!   samples (`[[event]]`, with `after_sample`, the number of samples the
//!   pipeline had processed when it took effect): a device handshake, a fault
//!   message, a lost link or a silence, an arm or disarm, a parameter edit. The
//!   sidecar is appended to as they happen, so it is valid TOML at every point;
//!   `[end]` is added at a clean finish with what the record came to.
//!
//! The estimator's own resets (a reconnect, a device reboot, a gap too long to
//! predict across) follow from the samples and are not events. The sidecar's name
//! ends in `.meta.toml`, and its `[record]` table is one no config has: it cannot
//! be taken for a config (`aero run --config` refuses an unknown table).

use std::io::Read;
use std::path::{Path, PathBuf};

use aero_bridge::rig::proto::{DeviceInfo, Fault, FaultCode, SensorSample, Status, VoltageCommand};
use serde::{Deserialize, Serialize};

use crate::pipeline::core::LoopRow;

/// The version of this layout; a record of another is refused by name.
pub const FORMAT: u32 = 1;

/// Where the sidecar of the record `csv` is.
pub fn meta_path(csv: &Path) -> PathBuf {
    let mut p = csv.as_os_str().to_owned();
    p.push(".meta.toml");
    PathBuf::from(p)
}

/// This program's version and an identity of its build: the first 16 hex
/// digits of the SHA-256 of the running executable ("unknown" if it cannot be
/// read), so a record from another build is told apart even at one version.
pub fn build_id() -> String {
    use sha2::{Digest, Sha256};
    let hash = std::env::current_exe().ok().and_then(|p| {
        let mut f = std::fs::File::open(p).ok()?;
        let mut h = Sha256::new();
        let mut buf = vec![0u8; 1 << 16];
        loop {
            let n = f.read(&mut buf).ok()?;
            if n == 0 {
                break;
            }
            h.update(&buf[..n]);
        }
        Some(h.finalize())
    });
    match hash {
        Some(h) => h[..8].iter().map(|b| format!("{b:02x}")).collect(),
        None => "unknown".to_owned(),
    }
}

/// The `state` column's text of a safety state ("-" before the first).
pub fn state_text(state: Option<crate::pipeline::safety::SafetyState>) -> String {
    state.map_or("-".to_string(), |s| s.to_string())
}

/// `[record]`: who wrote the record and how the run was started.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    pub format: u32,
    pub aero_version: String,
    pub build: String,
    /// The reason the run armed by itself (`--arm`, the built-in rig), if it did.
    pub arm: Option<String>,
    /// `--duration`, if given.
    pub duration_s: Option<f64>,
}

impl Header {
    /// This program's header for a run started so.
    pub fn new(arm: Option<&str>, duration_s: Option<f64>) -> Self {
        Self {
            format: FORMAT,
            aero_version: env!("CARGO_PKG_VERSION").to_owned(),
            build: build_id(),
            arm: arm.map(str::to_owned),
            duration_s,
        }
    }
}

/// One event between samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Samples processed when it took effect: it acts before sample
    /// `after_sample + 1` (the `sample` column).
    pub after_sample: u64,
    #[serde(flatten)]
    pub what: What,
}

/// What changed the pipeline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum What {
    /// The device's handshake answer (every one, repeated or not).
    DeviceInfo {
        version: u8,
        pitch_counts_per_rev: u32,
        yaw_counts_per_rev: u32,
        sample_rate_hz: u16,
        device_id: u32,
        has_gyro: bool,
    },
    /// A fault message from the device.
    Fault {
        code: u16,
        detail: u32,
    },
    /// The link failed (the daemon failed safe).
    LinkLost {
        why: String,
    },
    /// No sample for this long.
    SampleTimeout {
        ms: f64,
    },
    /// An arm request from the ground (granted or not, as the pipeline decides
    /// again on replay); `link_healthy` is what the daemon knew of the link.
    Arm {
        link_healthy: bool,
    },
    Disarm,
    /// A parameter set from the ground (accepted or not: replay applies it the
    /// same way).
    Param {
        name: String,
        value: f64,
    },
    /// The estimator went bad at this sample and was reset (the first reset of an
    /// occurrence). Informational: the reset follows from the samples, and replay
    /// repeats it by itself.
    EstimatorReset {
        why: String,
    },
}

impl What {
    pub fn device_info(i: &DeviceInfo) -> Self {
        What::DeviceInfo {
            version: i.version,
            pitch_counts_per_rev: i.pitch_counts_per_rev,
            yaw_counts_per_rev: i.yaw_counts_per_rev,
            sample_rate_hz: i.sample_rate_hz,
            device_id: i.device_id,
            has_gyro: i.has_gyro,
        }
    }

    pub fn fault(f: &Fault) -> Self {
        What::Fault {
            code: f.code.0,
            detail: f.detail,
        }
    }

    /// The message this event was, for those that were one.
    pub fn message(&self) -> Option<aero_bridge::rig::proto::Message> {
        use aero_bridge::rig::proto::Message;
        match *self {
            What::DeviceInfo {
                version,
                pitch_counts_per_rev,
                yaw_counts_per_rev,
                sample_rate_hz,
                device_id,
                has_gyro,
            } => Some(Message::Info(DeviceInfo {
                version,
                pitch_counts_per_rev,
                yaw_counts_per_rev,
                sample_rate_hz,
                device_id,
                has_gyro,
            })),
            What::Fault { code, detail } => Some(Message::Fault(Fault {
                code: FaultCode(code),
                detail,
            })),
            _ => None,
        }
    }
}

/// `[end]`: what the record came to, written at a clean finish.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct End {
    pub rows: u64,
    pub rows_dropped: u64,
    /// The first write failure, if any.
    pub error: Option<String>,
}

/// Which command made a record, and so which table of the sidecar holds its
/// configuration (read back by `aero replay`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MadeBy {
    /// `aero run --record`: `[config]`, a whole `aero run` config.
    Run,
    /// `aero sim --out`: `[scenario]`, a whole `aero sim` config.
    Sim,
}

/// The sidecar's opening: `[record]` and `[config]` or `[scenario]`.
#[derive(Serialize)]
struct Opening<'a, C: Serialize> {
    record: &'a Header,
    #[serde(skip_serializing_if = "Option::is_none")]
    config: Option<&'a C>,
    #[serde(skip_serializing_if = "Option::is_none")]
    scenario: Option<&'a C>,
}

/// The sidecar's first text: `header`, and `config` under the table `by` names.
pub fn opening_text<C: Serialize>(
    header: &Header,
    by: MadeBy,
    config: &C,
) -> Result<String, toml::ser::Error> {
    let mut text = String::from(
        "# aero record sidecar: what the rows of the CSV beside it depend on.\n\
         # Read by `aero replay`; not a config (`aero run --config` refuses it).\n",
    );
    let (config, scenario) = match by {
        MadeBy::Run => (Some(config), None),
        MadeBy::Sim => (None, Some(config)),
    };
    text.push_str(&toml::to_string(&Opening {
        record: header,
        config,
        scenario,
    })?);
    Ok(text)
}

/// An `[[event]]` block to append.
pub fn event_text(e: &Event) -> Result<String, toml::ser::Error> {
    #[derive(Serialize)]
    struct One<'a> {
        event: [&'a Event; 1],
    }
    toml::to_string(&One { event: [e] }).map(|t| format!("\n{t}"))
}

/// The `[end]` table to append.
pub fn end_text(end: &End) -> Result<String, toml::ser::Error> {
    #[derive(Serialize)]
    struct Closing<'a> {
        end: &'a End,
    }
    toml::to_string(&Closing { end }).map(|t| format!("\n{t}"))
}

/// The paper's signals, the first columns of every per-sample CSV (`aero sim`'s
/// `caseN.csv` and `aero run --record`): its field names are the header. A
/// writer serializes it in a tuple with its own further columns (the csv crate
/// writes a tuple of structs as one row, headers in order).
#[derive(Serialize, schemars::JsonSchema)]
pub(crate) struct SignalColumns {
    /// Device time (s), from the samples' integer timestamps.
    t: f64,
    /// What the pipeline measured (rad); a simulated run's truth is `theta_true`.
    theta: f64,
    psi: f64,
    /// The EKF's estimates of θ, θ̇ (rad, rad/s), ψ, ψ̇.
    theta_hat: f64,
    theta_dot_hat: f64,
    psi_hat: f64,
    psi_dot_hat: f64,
    /// The identified direct gains (N m/V).
    kpp_hat: f64,
    kyy_hat: f64,
    /// The voltages sent (V).
    vp: f64,
    vy: f64,
    /// The references (rad).
    theta_ref: f64,
    psi_ref: f64,
}

impl SignalColumns {
    pub(crate) fn new(r: &LoopRow) -> Self {
        let [theta_hat, theta_dot_hat, psi_hat, psi_dot_hat] = r.x_hat;
        let [theta, psi] = r.y;
        SignalColumns {
            t: r.t,
            theta,
            psi,
            theta_hat,
            theta_dot_hat,
            psi_hat,
            psi_dot_hat,
            kpp_hat: r.kpp_hat,
            kyy_hat: r.kyy_hat,
            vp: r.vp,
            vy: r.vy,
            theta_ref: r.theta_ref,
            psi_ref: r.psi_ref,
        }
    }
}

/// The columns replay reads besides the signals (the safety state, the sample as
/// it arrived, the command as sent, the estimates the signals leave out): one
/// schema for `aero run --record` and `aero sim --out`, whose writers put it
/// last in a line (a tuple of structs is one CSV row).
#[derive(Serialize, schemars::JsonSchema)]
pub(crate) struct ReplayColumns {
    state: String,
    seq: u32,
    status: u8,
    trace_p: f64,
    id_state: &'static str,
    /// Samples the pipeline has processed, this one included: a gap is a
    /// dropped row.
    sample: u64,
    timestamp_us: u32,
    pitch_counts: i32,
    yaw_counts: i32,
    cmd_seq: u32,
    cmd_pitch_mv: i16,
    cmd_yaw_mv: i16,
    cmd_enable: u8,
    kpy_hat: f64,
    kyp_hat: f64,
    nis: f64,
    innovation_theta: f64,
    innovation_psi: f64,
    innovation_var_theta: f64,
    innovation_var_psi: f64,
}

impl ReplayColumns {
    pub(crate) fn new(
        index: u64,
        row: &LoopRow,
        sample: &SensorSample,
        command: &VoltageCommand,
    ) -> Self {
        ReplayColumns {
            state: state_text(row.state),
            seq: row.seq,
            status: row.status_bits,
            trace_p: row.trace_p,
            id_state: row.id_state.name(),
            sample: index,
            timestamp_us: sample.timestamp_us,
            pitch_counts: sample.pitch_counts,
            yaw_counts: sample.yaw_counts,
            cmd_seq: command.seq,
            cmd_pitch_mv: command.pitch_mv,
            cmd_yaw_mv: command.yaw_mv,
            cmd_enable: u8::from(command.enable),
            kpy_hat: row.kpy_hat,
            kyp_hat: row.kyp_hat,
            nis: row.nis,
            innovation_theta: row.innovation[0],
            innovation_psi: row.innovation[1],
            innovation_var_theta: row.innovation_var[0],
            innovation_var_psi: row.innovation_var[1],
        }
    }
}

/// What replay reads of a row: the pipeline's inputs and what it did. Written
/// by the recorder under these column names.
#[derive(Clone, Debug, Deserialize)]
pub struct RowIn {
    pub sample: u64,
    pub seq: u32,
    pub timestamp_us: u32,
    pub pitch_counts: i32,
    pub yaw_counts: i32,
    pub status: u8,
    pub cmd_pitch_mv: i16,
    pub cmd_yaw_mv: i16,
    pub cmd_enable: u8,
    pub cmd_seq: u32,
    #[serde(flatten)]
    pub out: Outputs,
}

impl RowIn {
    /// The sample as the pipeline received it (no gyro: the pipeline reads none).
    pub fn sensor_sample(&self) -> SensorSample {
        SensorSample {
            seq: self.seq,
            timestamp_us: self.timestamp_us,
            pitch_counts: self.pitch_counts,
            yaw_counts: self.yaw_counts,
            gyro: None,
            status: Status::from_bits_retain(self.status),
        }
    }
}

/// The columns replay recomputes, in the order it compares them.
pub const OUTPUT_COLUMNS: [&str; 17] = [
    "theta",
    "psi",
    "theta_hat",
    "theta_dot_hat",
    "psi_hat",
    "psi_dot_hat",
    "kpp_hat",
    "kyy_hat",
    "kpy_hat",
    "kyp_hat",
    "vp",
    "vy",
    "theta_ref",
    "psi_ref",
    "trace_p",
    "nis",
    "t",
];

/// The command columns replay compares after [`OUTPUT_COLUMNS`].
pub const COMMAND_COLUMNS: [&str; 4] = ["cmd_seq", "cmd_pitch_mv", "cmd_yaw_mv", "cmd_enable"];

/// The state columns replay compares last.
pub const STATE_COLUMNS: [&str; 2] = ["state", "id_state"];

/// A row's recomputable values (see [`OUTPUT_COLUMNS`]), plus the states.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
pub struct Outputs {
    pub t: f64,
    pub theta: f64,
    pub psi: f64,
    pub theta_hat: f64,
    pub theta_dot_hat: f64,
    pub psi_hat: f64,
    pub psi_dot_hat: f64,
    pub kpp_hat: f64,
    pub kyy_hat: f64,
    pub kpy_hat: f64,
    pub kyp_hat: f64,
    pub vp: f64,
    pub vy: f64,
    pub theta_ref: f64,
    pub psi_ref: f64,
    pub trace_p: f64,
    pub nis: f64,
    pub state: String,
    pub id_state: String,
}

impl Outputs {
    /// The values in [`OUTPUT_COLUMNS`] order.
    pub fn values(&self) -> [f64; 17] {
        [
            self.theta,
            self.psi,
            self.theta_hat,
            self.theta_dot_hat,
            self.psi_hat,
            self.psi_dot_hat,
            self.kpp_hat,
            self.kyy_hat,
            self.kpy_hat,
            self.kyp_hat,
            self.vp,
            self.vy,
            self.theta_ref,
            self.psi_ref,
            self.trace_p,
            self.nis,
            self.t,
        ]
    }
}
