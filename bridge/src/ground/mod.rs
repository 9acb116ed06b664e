//! The ground-station side used by `aero ground …`: one function per subcommand,
//! each taking a [`GroundConfig`] (connection string, timeout, optional signing key)
//! and returning the vehicle's answer or a [`GroundError`]. Nothing here prints except
//! [`watch`], which writes to the `impl Write` it is given.

pub mod fields;
pub mod fit;
mod session;
mod view;

use std::io::Write;
use std::path::Path;
use std::time::Duration;

use mavlink::dialects::common::*;
use mavlink::types::CharArray;
use tokio::time::Instant;

pub use view::VehicleView;

use crate::mav::tlog::{TlogWriter, now_us};
use session::Session;

/// How to reach the vehicle.
#[derive(Debug, Clone)]
pub struct GroundConfig {
    /// Connection string as for the vehicle (`udpin:0.0.0.0:14550` by default: hear a
    /// vehicle that publishes to QGC's port).
    pub connect: String,
    /// Deadline for the whole operation (first heartbeat included).
    pub timeout: Duration,
    /// Our MAVLink identity (255/190 is the usual GCS pair).
    pub sysid: u8,
    pub compid: u8,
    /// The vehicle to talk to; `None` takes the first one heard.
    pub target_system: Option<u8>,
    /// Sign outgoing frames (and accept only correctly signed ones) with this key.
    pub signing_key: Option<[u8; 32]>,
    /// Where the signing timestamps are kept across runs (`KEYFILE.timestamp`, the
    /// vehicle's format and code: [`crate::mav::signing`]); `None` keeps them in
    /// memory, so a later run on a host whose clock is behind replays.
    pub signing_store: Option<std::path::PathBuf>,
    /// Bring stored stamps more than the signing window ahead of the clock back to
    /// it (`aero ground --signing-resync`, see [`crate::mav::signing::SignerOptions`]).
    pub signing_resync: bool,
}

impl Default for GroundConfig {
    fn default() -> Self {
        Self {
            connect: "udpin:0.0.0.0:14550".to_owned(),
            timeout: Duration::from_secs(10),
            sysid: 255,
            compid: 190,
            target_system: None,
            signing_key: None,
            signing_store: None,
            signing_resync: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum GroundError {
    /// The cause is the source (said once, after this, by whoever prints the chain).
    #[error("cannot open {connect}")]
    Connect {
        connect: String,
        #[source]
        source: std::io::Error,
    },
    #[error("timed out after {:.1} s waiting for the vehicle", .0.as_secs_f64())]
    Timeout(Duration),
    #[error("{0}")]
    Rejected(String),
    #[error("the vehicle has no parameter '{0}'")]
    UnknownParam(String),
    #[error("parameter name '{0}' is longer than 16 characters")]
    BadParamName(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("link error: {0}")]
    Link(String),
    /// The vehicle ended the connection (over TCP, when `aero run` stops).
    #[error("the vehicle closed the connection")]
    Closed,
}

/// One parameter as the vehicle reported it.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamEntry {
    pub index: u16,
    pub name: String,
    pub value: f32,
}

fn name_of(id: &CharArray<16>) -> String {
    let b: &[u8; 16] = id;
    let end = b.iter().position(|&c| c == 0).unwrap_or(16);
    String::from_utf8_lossy(&b[..end]).into_owned()
}

fn text_of(t: &CharArray<50>) -> String {
    let b: &[u8; 50] = t;
    let end = b.iter().position(|&c| c == 0).unwrap_or(50);
    String::from_utf8_lossy(&b[..end]).into_owned()
}

/// Joins a STATUSTEXT sent in 50-byte chunks (MAVLink 2: chunks of one text share a
/// non-zero `id`; a chunk shorter than 50 bytes ends it).
#[derive(Default)]
struct TextJoiner {
    id: u16,
    text: String,
}

impl TextJoiner {
    /// The whole text once its last chunk is in.
    fn push(&mut self, t: &mavlink::dialects::common::STATUSTEXT_DATA) -> Option<String> {
        let part = text_of(&t.text);
        if t.id == 0 {
            return Some(part);
        }
        if t.id != self.id || t.chunk_seq == 0 {
            self.id = t.id;
            self.text.clear();
        }
        let last = part.len() < 50;
        self.text.push_str(&part);
        last.then(|| std::mem::take(&mut self.text))
    }
}

/// The whole parameter list, by index. Missing entries are re-asked by index until
/// the list is complete or the timeout passes.
pub async fn list_params(cfg: &GroundConfig) -> Result<Vec<ParamEntry>, GroundError> {
    let s = Session::open(cfg).await?;
    let (ts, tc) = s.target();
    s.send(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: ts,
        target_component: tc,
    }))
    .await?;
    let mut got: Vec<Option<ParamEntry>> = Vec::new();
    let mut last_progress = Instant::now();
    loop {
        let quiet = Duration::from_millis(500);
        match s.recv_until(Instant::now() + quiet).await? {
            Some(MavMessage::PARAM_VALUE(p)) => {
                let n = usize::from(p.param_count);
                if got.len() != n {
                    got.resize(n, None);
                }
                if let Some(slot) = got.get_mut(usize::from(p.param_index)) {
                    *slot = Some(ParamEntry {
                        index: p.param_index,
                        name: name_of(&p.param_id),
                        value: p.param_value,
                    });
                    last_progress = Instant::now();
                }
                if !got.is_empty() && got.iter().all(Option::is_some) {
                    return Ok(got.into_iter().flatten().collect());
                }
            }
            Some(_) => {}
            None => {}
        }
        if last_progress.elapsed() >= quiet {
            if got.is_empty() {
                s.send(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                    target_system: ts,
                    target_component: tc,
                }))
                .await?;
            } else {
                for (i, _) in got.iter().enumerate().filter(|(_, e)| e.is_none()) {
                    s.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                        param_index: i as i16,
                        target_system: ts,
                        target_component: tc,
                        param_id: CharArray::from(""),
                    }))
                    .await?;
                }
            }
            last_progress = Instant::now();
        }
    }
}

/// The vehicle's machine-readable "no such parameter".
fn does_not_exist(e: &PARAM_ERROR_DATA, name: &str) -> bool {
    e.error == MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST && name_of(&e.param_id) == name
}

fn check_name(name: &str) -> Result<(), GroundError> {
    if name.is_empty() || name.len() > 16 {
        return Err(GroundError::BadParamName(name.to_owned()));
    }
    Ok(())
}

/// One parameter by name.
pub async fn get_param(cfg: &GroundConfig, name: &str) -> Result<f32, GroundError> {
    check_name(name)?;
    let s = Session::open(cfg).await?;
    let (ts, tc) = s.target();
    let ask = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: ts,
        target_component: tc,
        param_id: CharArray::from(name),
    });
    s.ask_until(
        Duration::from_secs(1),
        || ask.clone(),
        |m| match m {
            MavMessage::PARAM_VALUE(p) if name_of(&p.param_id) == name => Some(Ok(p.param_value)),
            MavMessage::PARAM_ERROR(e) if does_not_exist(&e, name) => {
                Some(Err(GroundError::UnknownParam(name.to_owned())))
            }
            _ => None,
        },
    )
    .await
}

/// Sets a parameter; `Ok` is the value the vehicle applied. `Err(Rejected)` when the
/// vehicle answers with a different value or a STATUSTEXT refusal.
pub async fn set_param(cfg: &GroundConfig, name: &str, value: f32) -> Result<f32, GroundError> {
    check_name(name)?;
    let s = Session::open(cfg).await?;
    let (ts, tc) = s.target();
    let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: ts,
        target_component: tc,
        param_id: CharArray::from(name),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    });
    let mut reason: Option<String> = None;
    let mut texts = TextJoiner::default();
    // A refusal's text names the parameter, or (unsigned, to a vehicle that
    // requires signing) says so without naming it.
    let explains =
        |t: &str| t.contains(name) || (cfg.signing_key.is_none() && t.contains("unsigned"));
    // Repeating a set is harmless, and it is how QGC copes with a lost frame.
    let applied = s
        .ask_until(
            Duration::from_secs(1),
            || set.clone(),
            |m| match m {
                MavMessage::PARAM_VALUE(p) if name_of(&p.param_id) == name => {
                    Some(Ok(p.param_value))
                }
                MavMessage::PARAM_ERROR(e) if does_not_exist(&e, name) => {
                    Some(Err(GroundError::UnknownParam(name.to_owned())))
                }
                // The outcome is the echoed value; a text naming the parameter only
                // explains it to the person.
                MavMessage::STATUSTEXT(t) => {
                    if let Some(t) = texts.push(&t)
                        && explains(&t)
                    {
                        reason = Some(t);
                    }
                    None
                }
                _ => None,
            },
        )
        .await?;
    if applied == value || (applied - value).abs() <= 1e-6 * value.abs().max(1.0) {
        return Ok(applied);
    }
    // The text may come just after the echo (in two chunks, or behind other texts).
    let grace = Instant::now() + REASON_GRACE;
    while reason.is_none() {
        match s.recv_until(grace).await {
            Ok(Some(MavMessage::STATUSTEXT(t))) => {
                if let Some(t) = texts.push(&t)
                    && explains(&t)
                {
                    reason = Some(t);
                }
            }
            Ok(Some(_)) => {}
            Ok(None) | Err(_) => break,
        }
    }
    Err(GroundError::Rejected(reason.unwrap_or_else(|| {
        format!(
            "{name}: vehicle kept {applied} instead of {value} (it did not say why: \
             it explains one refusal of a parameter in a while)"
        )
    })))
}

/// How long a refused set waits after the echo for the vehicle's reason.
const REASON_GRACE: Duration = Duration::from_millis(300);

/// Sends `cmd` with `param1` (every command we send uses only that one) until
/// the vehicle acknowledges it.
async fn command(cfg: &GroundConfig, cmd: MavCmd, param1: f32) -> Result<(), GroundError> {
    let s = Session::open(cfg).await?;
    let (ts, tc) = s.target();
    let mut reason: Option<String> = None;
    let mut confirmation = 0u8;
    let mut texts = TextJoiner::default();
    s.ask_until(
        Duration::from_millis(1500),
        || {
            let ask = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1,
                param2: 0.0,
                param3: 0.0,
                param4: 0.0,
                param5: 0.0,
                param6: 0.0,
                param7: 0.0,
                command: cmd,
                target_system: ts,
                target_component: tc,
                confirmation,
            });
            confirmation = confirmation.saturating_add(1);
            ask
        },
        |m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == cmd => Some(match a.result {
                MavResult::MAV_RESULT_ACCEPTED => Ok(()),
                other => Err(GroundError::Rejected(match reason.take() {
                    Some(r) => format!("{other:?}: {r}"),
                    None => format!("{other:?}"),
                })),
            }),
            MavMessage::STATUSTEXT(t) => {
                if let Some(t) = texts.push(&t) {
                    reason = Some(t);
                }
                None
            }
            _ => None,
        },
    )
    .await
}

/// Arms; `Err(Rejected)` carries the vehicle's reason when it says no.
pub async fn arm(cfg: &GroundConfig) -> Result<(), GroundError> {
    command(cfg, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0).await
}

pub async fn disarm(cfg: &GroundConfig) -> Result<(), GroundError> {
    command(cfg, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0).await
}

/// Asks the vehicle to save its parameters to its config file.
pub async fn save_params(cfg: &GroundConfig) -> Result<(), GroundError> {
    command(cfg, MavCmd::MAV_CMD_PREFLIGHT_STORAGE, 1.0).await
}

/// What [`record`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordSummary {
    pub frames: u64,
    /// The vehicle ended the connection before the duration was over.
    pub closed: bool,
}

/// Records everything heard for `duration` into a tlog at `path`, or until the
/// vehicle closes the connection. The timeout covers hearing the vehicle at all.
pub async fn record(
    cfg: &GroundConfig,
    path: &Path,
    duration: Duration,
) -> Result<RecordSummary, GroundError> {
    let s = Session::open(cfg).await?;
    let mut w = TlogWriter::create(path)?;
    let end = Instant::now() + duration;
    let closed = loop {
        match s.recv_raw_until(end).await {
            Ok(Some(frame)) => w.write(now_us(), &frame)?,
            Ok(None) => break false,
            Err(GroundError::Closed) => break true,
            Err(e) => {
                w.flush()?;
                return Err(e);
            }
        }
    };
    w.flush()?;
    Ok(RecordSummary {
        frames: w.records(),
        closed,
    })
}

/// How [`watch`] writes its status line.
#[derive(Debug, Clone, Copy)]
pub enum Lines {
    /// One line per update, every field (a file, a pipe: nothing wraps there).
    Plain,
    /// Redrawn in place on a terminal whose width `columns` reads at each update
    /// (so a resize is followed); texts go above it.
    InPlace { columns: fn() -> usize },
}

/// Live view: a status line every `every` and each STATUSTEXT as it arrives, written
/// to `out`, for `duration` (or until the link fails if `None`). Returns the last
/// view; [`GroundError::Closed`] when the vehicle ended the connection.
pub async fn watch<W: Write>(
    cfg: &GroundConfig,
    out: &mut W,
    every: Duration,
    duration: Option<Duration>,
    lines: Lines,
) -> Result<VehicleView, GroundError> {
    let s = Session::open(cfg).await?;
    let mut view = VehicleView::default();
    view.apply(&MavMessage::HEARTBEAT(s.first_heartbeat().clone()));
    let mut texts = TextJoiner::default();
    let end = duration.map(|d| Instant::now() + d);
    let mut next_line = Instant::now();
    let mut resized = resize_signal();
    let draw = |out: &mut W, view: &mut VehicleView| -> std::io::Result<()> {
        let silent = s.last_heard().elapsed();
        view.two_vehicles = s.mixed();
        match lines {
            Lines::Plain => writeln!(out, "{}", view.line(silent, usize::MAX)),
            Lines::InPlace { columns } => {
                write!(out, "{}{}", fit::CLEAR_LINE, view.line(silent, columns()))?;
                out.flush()
            }
        }
    };
    // Errors end the loop rather than return from it: the status line is ended
    // before whoever prints the error writes it.
    let result: Result<(), GroundError> = async {
        loop {
            let now = Instant::now();
            if end.is_some_and(|e| now >= e) {
                return Ok(());
            }
            if now >= next_line {
                draw(out, &mut view)?;
                next_line = now + every;
            }
            let until = end.map_or(next_line, |e| e.min(next_line));
            let got = tokio::select! {
                r = s.recv_any_until(until) => r?,
                _ = recv_resize(&mut resized) => {
                    if matches!(lines, Lines::InPlace { .. }) {
                        draw(out, &mut view)?;
                    }
                    None
                }
            };
            if let Some(m) = got {
                if let MavMessage::STATUSTEXT(t) = &m
                    && let Some(text) = texts.push(t)
                {
                    let clear = if matches!(lines, Lines::InPlace { .. }) {
                        fit::CLEAR_LINE
                    } else {
                        ""
                    };
                    writeln!(out, "{clear}[{}] {text}", severity_name(t.severity))?;
                    if matches!(lines, Lines::InPlace { .. }) {
                        draw(out, &mut view)?;
                    }
                }
                view.apply(&m);
            }
        }
    }
    .await;
    if matches!(lines, Lines::InPlace { .. }) {
        // The shell's prompt goes below the last status line, not over it.
        writeln!(out)?;
    }
    result.map(|()| view)
}

/// SIGWINCH, where it can be had (the view is redrawn at once on a resize).
fn resize_signal() -> Option<tokio::signal::unix::Signal> {
    tokio::signal::unix::signal(tokio::signal::unix::SignalKind::window_change()).ok()
}

async fn recv_resize(s: &mut Option<tokio::signal::unix::Signal>) {
    match s {
        Some(s) => {
            s.recv().await;
        }
        None => std::future::pending().await,
    }
}

/// `MAV_SEVERITY_WARNING` as `WARNING`.
fn severity_name(s: MavSeverity) -> String {
    let debug = format!("{s:?}");
    debug
        .strip_prefix("MAV_SEVERITY_")
        .unwrap_or(&debug)
        .to_owned()
}

#[cfg(test)]
mod joiner_tests {
    use super::*;
    use mavlink::dialects::common::{MavSeverity, STATUSTEXT_DATA};

    fn chunk(id: u16, seq: u8, text: &str) -> STATUSTEXT_DATA {
        STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_WARNING,
            text: CharArray::from(text),
            id,
            chunk_seq: seq,
        }
    }

    #[test]
    fn joins_chunks_and_passes_single_texts() {
        let mut j = TextJoiner::default();
        assert_eq!(j.push(&chunk(0, 0, "short")), Some("short".into()));
        let a = "a".repeat(50);
        assert_eq!(j.push(&chunk(7, 0, &a)), None);
        assert_eq!(j.push(&chunk(7, 1, "tail")), Some(format!("{a}tail")));
        // A new text drops one whose end was lost.
        assert_eq!(j.push(&chunk(8, 0, &a)), None);
        assert_eq!(j.push(&chunk(9, 0, "x")), Some("x".into()));
    }
}
