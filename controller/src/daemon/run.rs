//! The daemon's async shell around [`Core`]: a [`Daemon`] with one handler per
//! event — a message from the rig, a deadline of the [`LinkSupervisor`] (handshake,
//! timeouts, reconnection with back-off), a request from the ground applied between
//! two samples — and the hand-offs to MAVLink, the recorder and the status line, none
//! of which can make the loop wait.

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use aero_bridge::mav::{
    self, DaemonEnd, MavVehicle, Request, RigLinkHealth, Severity, StatusText, Telemetry,
    VehicleState,
};
use aero_bridge::rig::link::{
    Link, LinkCounters, LinkError, LinkUri, PortReport, Received, SampleExtras,
};
use aero_bridge::rig::proto::{DeviceInfo, Hello, Message, SensorSample};
use anyhow::Context;
use tokio::sync::mpsc;
use tokio::time::{Instant, sleep_until};

use super::config::DaemonConfig;
use super::latency::{LatencyStats, Percentiles};
use super::params;
use super::record_file::RecordFile;
use super::recorder::Record;
use super::saver::{self, Saver};
use super::supervisor::{Due, LinkSupervisor};
use crate::pipeline::core::{Anomaly, Core, Handled, LoopRow, SampleOutput};
use crate::pipeline::safety::{SafetyState, Transition};
use crate::record::What;

/// What `aero run` was asked to do.
pub struct RunOptions {
    pub config: DaemonConfig,
    /// Where accepted parameter changes (and `MAV_CMD_PREFLIGHT_STORAGE`) are
    /// saved: the config file, or the default parameter file; `None` with `--no-save`.
    pub params_file: Option<PathBuf>,
    /// Arm once the link is up, giving this as the reason (`--arm`; the built-in
    /// simulated rig always arms); `None` waits for the ground.
    pub arm: Option<&'static str>,
    /// Stop after this much device time (s), or once this much wall time since the
    /// rig was first reached has passed while no sample comes in time (a rig that
    /// is gone cannot hold the run open): [`Ending`] says which.
    pub duration_s: Option<f64>,
    pub record: Option<PathBuf>,
    /// Print a live status line on stderr.
    pub status_line: bool,
    /// Where everything but the control loop runs (MAVLink, the built-in rig,
    /// logging). The loop keeps the runtime that awaits [`run`] to itself: a
    /// current-thread runtime there keeps its wake-ups on one thread (see
    /// README, "Speed").
    pub aux: tokio::runtime::Handle,
    /// What real-time scheduling the caller got for this thread (shown and summarised).
    pub realtime: super::realtime::RealtimeReport,
    /// Also print each transition as a JSON line on stdout (`--json`), so that a
    /// script can follow the run without reading its log.
    pub json_events: bool,
    /// Serve the live topics over the Foxglove WebSocket protocol here
    /// (`--foxglove`; port 0: any free port, said in the log and the `--json` events).
    pub foxglove: Option<std::net::SocketAddr>,
}

/// What ended a run that ended as asked.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// A stop signal, a closed stdout, or the caller's shutdown.
    #[default]
    Stopped,
    /// `--duration` of device time was covered.
    DeviceTime,
    /// `--duration` of wall time since the rig was first reached passed with no
    /// sample coming in time (the rig stopped, or was lost).
    WallTime,
}

impl std::fmt::Display for Ending {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Ending::Stopped => "stopped",
            Ending::DeviceTime => "--duration of device time covered",
            Ending::WallTime => "--duration of wall time passed with no samples",
        })
    }
}

/// What the run did, printed on exit.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RunSummary {
    pub state: String,
    /// What ended the run.
    pub ended_by: Ending,
    pub samples: u64,
    pub device_time_s: f64,
    pub kpp_hat: f64,
    pub kyy_hat: f64,
    pub kpy_hat: f64,
    pub kyp_hat: f64,
    /// The identification monitor's last verdict, and when it said identified.
    pub id_state: aero_model::monitor::IdState,
    pub identified_at_s: Option<f64>,
    pub transitions: u32,
    pub reconnects: u32,
    /// The rig link as configured (`link.uri`; `sim`, the built-in rig, carries
    /// no frames).
    pub link: String,
    /// The MAVLink side's counters (frames, refusals, signing), when it ran.
    pub mavlink: Option<aero_bridge::mav::CountersSnapshot>,
    /// The Foxglove server's address and snapshots published and skipped, when it ran.
    pub foxglove: Option<super::foxglove::FoxgloveReport>,
    /// Times the estimator went bad (non-finite or diverged) and was reset, each said
    /// once in the log and the record; resets within
    /// [`RESET_OCCURRENCE_SAMPLES`](crate::pipeline::core::RESET_OCCURRENCE_SAMPLES)
    /// samples of the last are one time. `estimator_reset_samples`: every reset.
    pub estimator_resets: u64,
    pub estimator_reset_samples: u64,
    /// Log lines dropped because the logger fell behind (the loop never waits on it).
    pub log_lines_dropped: u64,
    /// Samples whose sequence number jumped or whose timestamp stalled, went back
    /// or leapt (each kind said in the log at its first, and at every power of 10).
    pub rig_anomalies: u64,
    pub compute: Percentiles,
    pub turnaround: Percentiles,
    pub link_frames_in: u64,
    pub link_frames_out: u64,
    pub link_crc_errors: u64,
    pub link_framing_errors: u64,
    pub link_seq_gaps: u64,
    pub link_out_of_order: u64,
    pub records_written: u64,
    pub records_dropped: u64,
    /// Why the record file lacks rows (a full disk…): the run exits non-zero.
    pub record_error: Option<String>,
    /// Failed parameter saves (each said to the ground; see `saver`).
    pub params_save_failures: u64,
    /// tlog records lost (writer behind, or failed writes), and failed writes.
    pub tlog_dropped: u64,
    pub tlog_write_errors: u64,
    pub last_fault: Option<String>,
    pub realtime: super::realtime::RealtimeReport,
    /// What the kind of port counted beyond the link counters, under its own key:
    /// `spi` (transactions, missed deadlines, ID faults, encoder jumps, the largest
    /// motor currents, its thread's scheduling), `hil` (the board, samples late and
    /// lost, errors by call and code, the largest currents, its thread's scheduling),
    /// `paced` (the built-in rig: ms it fell behind the wall clock) or `framed` (the
    /// medium). Absent when no link opened.
    #[serde(flatten)]
    pub port: Option<PortReport>,
}

impl std::fmt::Display for RunSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "aero run: {} at the end ({}); {} samples ({:.2} s of device time), {} transitions, {} reconnects",
            self.state,
            self.ended_by,
            self.samples,
            self.device_time_s,
            self.transitions,
            self.reconnects
        )?;
        writeln!(
            f,
            "  gains: k_pp {:.6}, k_yy {:.6} N m/V",
            self.kpp_hat, self.kyy_hat
        )?;
        writeln!(
            f,
            "  compute    p50 {:.1} µs  p99 {:.1} µs  max {:.1} µs",
            self.compute.p50_us, self.compute.p99_us, self.compute.max_us
        )?;
        writeln!(
            f,
            "  turnaround p50 {:.1} µs  p99 {:.1} µs  max {:.1} µs",
            self.turnaround.p50_us, self.turnaround.p99_us, self.turnaround.max_us
        )?;
        if matches!(self.link.parse(), Ok(LinkUri::Sim)) {
            write!(f, "  link sim: the built-in rig, in process (no frames)")?;
        } else {
            write!(
                f,
                "  link {}: {} frames in, {} out, {} CRC errors, {} framing errors, {} gaps, {} out of order",
                self.link,
                self.link_frames_in,
                self.link_frames_out,
                self.link_crc_errors,
                self.link_framing_errors,
                self.link_seq_gaps,
                self.link_out_of_order
            )?;
        }
        if let Some(m) = &self.mavlink {
            write!(
                f,
                "\n  MAVLink: {} frames in, {} out, {} requests refused, {} bad signatures, \
                 {} frames dropped on slow endpoints",
                m.rx_frames, m.tx_frames, m.requests_rejected, m.rx_bad_signature, m.tx_dropped
            )?;
        }
        if let Some(fx) = &self.foxglove {
            write!(
                f,
                "\n  Foxglove ws://{}: {} snapshots published, {} skipped (it fell behind)",
                fx.address, fx.published, fx.skipped
            )?;
        }
        if let Some(PortReport::Paced(p)) = &self.port
            && p.behind_ms > 0.0
        {
            write!(
                f,
                "\n  built-in rig: {:.1} ms behind the wall clock (the machine was busy)",
                p.behind_ms
            )?;
        }
        if self.estimator_resets > 0 {
            write!(
                f,
                "\n  estimator resets: {} (at {} samples in all): it went non-finite or \
                 diverged (see the log)",
                self.estimator_resets, self.estimator_reset_samples
            )?;
        }
        if self.rig_anomalies > 0 {
            write!(
                f,
                "\n  rig anomalies: {} samples with a sequence jump or a timestamp that \
                 stalled, went back or leapt (see the log)",
                self.rig_anomalies
            )?;
        }
        if self.records_written + self.records_dropped > 0 {
            write!(
                f,
                "\n  recorded {} rows, dropped {}",
                self.records_written, self.records_dropped
            )?;
        }
        if let Some(e) = &self.record_error {
            write!(f, "\n  record incomplete: {e}")?;
        }
        if self.tlog_dropped > 0 || self.tlog_write_errors > 0 {
            write!(
                f,
                "\n  tlog: {} records dropped, {} failed writes",
                self.tlog_dropped, self.tlog_write_errors
            )?;
        }
        if self.params_save_failures > 0 {
            write!(
                f,
                "\n  parameter saves failed: {}",
                self.params_save_failures
            )?;
        }
        if let Some(fault) = &self.last_fault {
            write!(f, "\n  last fault: {fault}")?;
        }
        if self.realtime.requested || self.realtime.cpu.is_some() {
            write!(f, "\n  real-time: {}", self.realtime)?;
        }
        match &self.port {
            Some(PortReport::Spi(spi)) => write!(f, "\n  SPI: {spi}")?,
            Some(PortReport::Hil(hil)) => write!(f, "\n  HIL: {hil}")?,
            _ => {}
        }
        // Last: what the log above lacks.
        if self.log_lines_dropped > 0 {
            write!(
                f,
                "\n  {} log lines were dropped (the logger fell behind)",
                self.log_lines_dropped
            )?;
        }
        Ok(())
    }
}

/// Publish a MAVLink snapshot every this many samples (200 Hz at 1 kHz: more
/// than any stream needs).
const SNAPSHOT_EVERY: u64 = 5;
/// While no sample comes, the published state is refreshed this often (with the
/// daemon's time and [`Telemetry::stale`]), so the ground never reads an old one.
const STALE_EVERY: Duration = Duration::from_millis(100);
/// At most one "cannot open" line per this long while the rig is missing.
const OPEN_WARN_EVERY: Duration = Duration::from_secs(5);

fn vehicle_state(s: SafetyState) -> VehicleState {
    match s {
        SafetyState::Disarmed => VehicleState::Disarmed,
        SafetyState::Armed => VehicleState::Armed,
        SafetyState::Failsafe => VehicleState::Failsafe,
    }
}

/// Lines the loop may have waiting for the logger task.
const LOG_QUEUE: usize = 64;

/// The loop's end of the logger's queue. The loop never waits on a terminal: a line
/// that finds the queue full (or the logger gone) is dropped, and counted for the
/// summary.
struct LogQueue {
    tx: mpsc::Sender<Event>,
    dropped: u64,
}

impl LogQueue {
    fn new(tx: mpsc::Sender<Event>) -> Self {
        Self { tx, dropped: 0 }
    }

    fn send(&mut self, e: Event) {
        if self.tx.try_send(e).is_err() {
            self.dropped += 1;
        }
    }

    /// Lines dropped so far.
    fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// A line for the log, written by the logger task (never by the loop).
enum Event {
    Info(String),
    Warn(String),
    /// A change of safety state, at this device time (s).
    Transition(Transition, f64),
    /// A handshake: the device described itself.
    Device(DeviceInfo),
}

/// `aero run --json`: a handshake as one line on stdout.
#[derive(serde::Serialize)]
struct DeviceEvent {
    event: &'static str,
    device_id: u32,
    protocol: u8,
    counts_per_rev: [u32; 2],
    rate_hz: u32,
}

/// For the tests of what cannot end cleanly: after this many samples the loop calls
/// the function (an abort, a fault), mid-run. Set only by `aero run`'s hidden
/// `--test-die` flag.
#[doc(hidden)]
pub static DIE_AFTER_SAMPLES: std::sync::OnceLock<(u64, fn())> = std::sync::OnceLock::new();

/// Told when a `--json` line could not be written: stdout is closed.
static STDOUT_CLOSED: tokio::sync::Notify = tokio::sync::Notify::const_new();

/// One `--json` event line on stdout. A closed stdout is not a panic: the run is
/// told to stop ([`stdout_closed`]), as by SIGTERM.
fn print_event(line: &str) {
    use std::io::Write;
    if writeln!(std::io::stdout().lock(), "{line}").is_err() {
        STDOUT_CLOSED.notify_one();
    }
}

/// Resolves once an event line found stdout closed (`aero run --json | head -c 10`):
/// a reason to stop as for SIGTERM.
pub async fn stdout_closed() {
    STDOUT_CLOSED.notified().await;
}

/// `aero run --json`: a transition as one line on stdout, before the exit summary.
#[derive(serde::Serialize)]
struct TransitionEvent<'a> {
    event: &'static str,
    from: String,
    to: String,
    reason: &'a str,
    device_time_s: f64,
}

/// Where the daemon's links come from.
pub enum RigSource {
    /// Opened from this URI, and again after each loss.
    Uri(LinkUri),
    /// Handed over one by one (the built-in rig's one link; tests' memory links). A
    /// lost link is replaced by the next one; `fatal_on_loss` ends the run instead.
    Links {
        links: mpsc::UnboundedReceiver<Link>,
        fatal_on_loss: bool,
    },
}

/// Runs the daemon until `shutdown`, the duration, or a fatal error, on the link
/// `link.uri` names. The built-in simulated rig (`sim`) is not opened here: its
/// port is the caller's to make ([`RigSource::Links`] with a
/// [`PacedPort`](aero_bridge::rig::link::PacedPort) around the device model), so the
/// daemon carries no simulated rig.
pub async fn run(
    opts: RunOptions,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<RunSummary> {
    opts.config.validate()?;
    let uri: LinkUri = opts.config.link.uri.parse().context("link.uri")?;
    anyhow::ensure!(
        !matches!(uri, LinkUri::Sim),
        "link.uri = \"sim\": the built-in rig is handed over as a port (RigSource::Links)"
    );
    run_on(opts, RigSource::Uri(uri), shutdown).await
}

/// The one link a source of a single port hands over: lost, the run ends.
pub fn single_link(link: Link) -> RigSource {
    let (tx, links) = mpsc::unbounded_channel();
    let _ = tx.send(link);
    RigSource::Links {
        links,
        fatal_on_loss: true,
    }
}

/// Runs the daemon on links from `source` (see [`run`]).
pub async fn run_on(
    opts: RunOptions,
    source: RigSource,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<RunSummary> {
    let cfg = opts.config.clone();
    cfg.validate()?;

    // MAVLink on the side: the loop only ever publishes and drains without waiting.
    // Until the first sample, the ground sees the initial guesses rather than zeros.
    let (mav_end, mav_links) = mav::channels(initial_telemetry(&cfg));
    let (mav_stop_tx, mav_stop_rx) = tokio::sync::oneshot::channel::<()>();
    let mut mav_counters = None;
    let mav_task = if cfg.mavlink.endpoints.is_empty() {
        None
    } else {
        let vehicle = start_mavlink(&cfg, &opts.aux).await?;
        mav_counters = Some(vehicle.counters());
        Some(opts.aux.spawn(vehicle.run(mav_links, async {
            let _ = mav_stop_rx.await;
        })))
    };

    let (live_tx, live_rx) = tokio::sync::watch::channel(crate::daemon::live::Snapshot::default());
    let foxglove = match opts.foxglove {
        Some(addr) => {
            let server = super::foxglove::FoxgloveServer::start(addr, &opts.aux, live_rx).await?;
            let address = server.address();
            tracing::info!("Foxglove: ws://{address} (read-only; contrib/foxglove/aero.json)");
            if opts.json_events {
                print_event(
                    &serde_json::json!({"event": "foxglove", "address": address.to_string()})
                        .to_string(),
                );
            }
            Some(server)
        }
        None => None,
    };

    let recorder = match &opts.record {
        Some(p) => Some(
            RecordFile::create(
                p,
                &crate::record::opening_text(
                    &crate::record::Header::new(opts.arm, opts.duration_s),
                    crate::record::MadeBy::Run,
                    &cfg,
                )?,
            )
            .with_context(|| format!("cannot create record file {}", p.display()))?,
        ),
        None => None,
    };

    // Transitions are logged by their own task: the loop never writes to a terminal.
    let (events, mut events_rx) = mpsc::channel::<Event>(LOG_QUEUE);
    let json_events = opts.json_events;
    let logger = opts.aux.spawn(async move {
        while let Some(e) = events_rx.recv().await {
            match e {
                Event::Info(line) => tracing::info!("{line}"),
                Event::Warn(line) => tracing::warn!("{line}"),
                Event::Device(info) => {
                    tracing::info!(
                        "rig: device {} speaks protocol v{}, {}/{} counts/rev, {} Hz",
                        info.device_id,
                        info.version,
                        info.pitch_counts_per_rev,
                        info.yaw_counts_per_rev,
                        info.sample_rate_hz
                    );
                    if json_events {
                        let e = DeviceEvent {
                            event: "device",
                            device_id: info.device_id,
                            protocol: info.version,
                            counts_per_rev: [info.pitch_counts_per_rev, info.yaw_counts_per_rev],
                            rate_hz: info.sample_rate_hz.into(),
                        };
                        if let Ok(line) = serde_json::to_string(&e) {
                            print_event(&line);
                        }
                    }
                }
                Event::Transition(t, device_time_s) => {
                    if t.to == SafetyState::Failsafe {
                        tracing::warn!("{t}");
                    } else {
                        tracing::info!("{t}");
                    }
                    if json_events {
                        let e = TransitionEvent {
                            event: "transition",
                            from: t.from.to_string(),
                            to: t.to.to_string(),
                            reason: &t.reason,
                            device_time_s,
                        };
                        if let Ok(line) = serde_json::to_string(&e) {
                            print_event(&line);
                        }
                    }
                }
            }
        }
    });
    let status_task = opts.status_line.then(|| {
        let rx = mav_end.telemetry.subscribe();
        opts.aux
            .spawn(super::status::status_line(rx, opts.realtime.tag()))
    });

    let mut daemon = Daemon::new(cfg, &opts, source, mav_end, LogQueue::new(events), recorder)?;
    daemon.live = Some(live_tx);
    let outcome = daemon.serve(shutdown).await;
    daemon.stop().await;

    let _ = mav_stop_tx.send(());
    if let Some(t) = mav_task {
        let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
    }
    if let Some(t) = status_task {
        t.abort();
    }
    let foxglove = match foxglove {
        Some(server) => Some(server.stop().await),
        None => None,
    };
    outcome?;
    let mut summary = daemon.finish()?;
    summary.foxglove = foxglove;
    if let Some(c) = mav_counters.map(|c| c.snapshot()) {
        summary.tlog_dropped = c.tlog_dropped;
        summary.tlog_write_errors = c.tlog_write_errors;
        summary.mavlink = Some(c);
    }
    let _ = logger.await;
    Ok(summary)
}

async fn start_mavlink(
    cfg: &DaemonConfig,
    aux: &tokio::runtime::Handle,
) -> anyhow::Result<MavVehicle> {
    // The error names the file and says "MAVLink signing" itself.
    let signing = cfg.mavlink.signing()?;
    let vcfg = cfg.mavlink.vehicle_config(signing);
    // Bound on the aux runtime so that its sockets and endpoint tasks live there.
    let defs = params::param_defs(cfg);
    aux.spawn(MavVehicle::bind(vcfg, defs))
        .await
        .context("MAVLink start-up task")?
        .context("cannot start MAVLink")
}

/// Whether the run goes on after an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Flow {
    Go,
    Stop,
}

/// The daemon's state between events; one handler per event.
struct Daemon {
    cfg: DaemonConfig,
    /// Writes accepted parameter changes off the loop; dropped (pending writes
    /// flushed) with the daemon.
    saver: Option<Saver>,
    core: Core,
    source: RigSource,
    link: Option<Link>,
    supervisor: LinkSupervisor,
    /// Counters of links closed so far.
    closed_totals: LinkCounters,
    /// What the ports of links closed so far reported beyond the counters.
    closed_report: Option<PortReport>,
    /// What came beside the last sample (the SPI panel's motor currents).
    extras: SampleExtras,
    compute: LatencyStats,
    turnaround: LatencyStats,
    transitions: u32,
    reconnects: u32,
    /// [`Anomaly`] counts by kind (sequence jump, stalled, leap).
    anomalies: [u64; 3],
    snapshot: Telemetry,
    /// The live topics' hand-off (Foxglove), beside MAVLink's.
    live: Option<tokio::sync::watch::Sender<crate::daemon::live::Snapshot>>,
    live_seq: u64,
    started: Instant,
    /// When the last sample was taken (none yet: the telemetry is stale).
    last_sample: Option<Instant>,
    /// When the published state is next refreshed if no sample comes.
    refresh_at: Instant,
    /// `--duration` (s), and the wall time it ends at once the rig is reached.
    duration: Option<Duration>,
    wall_end: Option<Instant>,
    ended_by: Ending,
    /// DeviceInfos since the last sample: a rig that answers Hello but never
    /// streams is described once, then said again at every power of 10.
    infos_unstreamed: u64,
    recorder: Option<RecordFile>,
    events: LogQueue,
    mav: DaemonEnd,
    realtime: super::realtime::RealtimeReport,
    /// Why the run stopped as a failure (`link.connect_timeout_s`).
    gave_up: Option<String>,
    /// When the last "cannot open" line was logged.
    open_warned: Option<Instant>,
    /// Why the rig link last failed to open (the give-up message repeats it).
    open_error: Option<String>,
}

impl Daemon {
    fn new(
        cfg: DaemonConfig,
        opts: &RunOptions,
        source: RigSource,
        mav: DaemonEnd,
        events: LogQueue,
        recorder: Option<RecordFile>,
    ) -> anyhow::Result<Self> {
        let saver = match &opts.params_file {
            Some(p) => Some(
                Saver::start(p.clone(), saver::DEBOUNCE, Some(mav.status.clone()))
                    .context("cannot start the parameter saver")?,
            ),
            None => None,
        };
        let mut core = Core::from_config(&cfg);
        core.set_link_timing(cfg.link.timing());
        if let Some(source) = opts.arm {
            core.arm_when_streaming(source);
        }
        core.stop_after(opts.duration_s);
        Ok(Daemon {
            supervisor: LinkSupervisor::new(&cfg.link),
            saver,
            core,
            source,
            link: None,
            closed_totals: LinkCounters::default(),
            closed_report: None,
            extras: SampleExtras::default(),
            compute: LatencyStats::default(),
            turnaround: LatencyStats::default(),
            transitions: 0,
            reconnects: 0,
            anomalies: [0; 3],
            snapshot: initial_telemetry(&cfg),
            live: None,
            live_seq: 0,
            started: Instant::now(),
            last_sample: None,
            refresh_at: Instant::now(),
            duration: opts
                .duration_s
                .and_then(|d| Duration::try_from_secs_f64(d).ok()),
            wall_end: None,
            ended_by: Ending::Stopped,
            infos_unstreamed: 0,
            recorder,
            events,
            mav,
            realtime: opts.realtime.clone(),
            gave_up: None,
            open_warned: None,
            open_error: None,
            cfg,
        })
    }

    /// The event loop: a message from the rig, a deadline of the link supervisor, or a
    /// request from the ground.
    async fn serve(&mut self, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
        tokio::pin!(shutdown);
        loop {
            let deadline = self.supervisor.deadline(Instant::now());
            let recv = async {
                match self.link.as_mut() {
                    Some(l) => l.recv_with_extras().await,
                    None => std::future::pending().await,
                }
            };
            let flow = tokio::select! {
                biased;
                _ = &mut shutdown => Flow::Stop,
                msg = recv => match msg {
                    Ok(msg) => self.on_message(msg).await,
                    Err(e) => self.on_link_error(e)?,
                },
                _ = sleep_until(deadline) => self.on_deadline().await,
                _ = sleep_until(self.refresh_at) => self.refresh(),
                Some(req) = self.mav.requests.recv() => {
                    self.on_request(req);
                    Flow::Go
                }
            };
            if flow == Flow::Stop {
                if let Some(why) = self.gave_up.take() {
                    anyhow::bail!(why);
                }
                return Ok(());
            }
        }
    }

    async fn on_message(&mut self, r: Received) -> Flow {
        let now = Instant::now();
        if matches!(r.msg, Message::Sample(_)) {
            self.extras = r.extras;
        }
        match &r.msg {
            Message::Info(i) => self.journal(What::device_info(i)),
            Message::Fault(f) => self.journal(What::fault(f)),
            _ => {}
        }
        match self.core.on_message(&r.msg) {
            Handled::Sample(out) => {
                if let Message::Sample(s) = r.msg {
                    return self.on_sample(out, s, now).await;
                }
            }
            Handled::Resend(c) => {
                // Our answer was lost and the device asks again.
                if let Some(link) = self.link.as_mut() {
                    let _ = link.send(&Message::Command(c)).await;
                }
                self.supervisor.on_sample(now);
            }
            Handled::Info { info, transition } => self.on_info(info, transition, now),
            Handled::Incompatible { why, transition } => {
                // 0 V first: the shell's stop path sends it before the summary.
                self.note(transition);
                self.gave_up = Some(why);
                return Flow::Stop;
            }
            Handled::Fault(Ok(t)) => self.note(t),
            Handled::Fault(Err(benign)) => self.event(Event::Info(benign)),
            Handled::Skipped(_) | Handled::Ignored => {}
        }
        Flow::Go
    }

    /// The per-sample path: answer, then the hand-offs.
    async fn on_sample(&mut self, out: SampleOutput, sample: SensorSample, now: Instant) -> Flow {
        let Some(link) = self.link.as_mut() else {
            return Flow::Go;
        };
        let computed = Instant::now();
        let sent = link.send(&Message::Command(out.command)).await;
        let done = Instant::now();
        let after = self.core.on_sent(true);
        self.compute.record(computed - now);
        self.turnaround.record(done - now);
        self.supervisor.on_sample(now);
        self.last_sample = Some(now);
        self.infos_unstreamed = 0;
        self.note(out.transition);
        if let Some(a) = out.anomaly {
            self.anomaly(a);
        }
        if out.estimator_reset
            && let Some(reset) = self.core.last_estimator_reset()
        {
            self.journal(What::EstimatorReset {
                why: reset.fault.to_string(),
            });
            self.event(Event::Warn(format!(
                "{reset} (at {:.3} s of device time)",
                self.core.device_time_s()
            )));
        }
        if let Some(r) = self.recorder.as_mut() {
            r.push(Record {
                row: out.row,
                index: self.core.samples(),
                sample,
                command: out.command,
                compute_ns: (computed - now).as_nanos() as u64,
                turnaround_ns: (done - now).as_nanos() as u64,
                received_ns: (now - self.started).as_nanos() as u64,
                extras: self.extras,
            });
        }
        if let Err(e) = sent {
            self.link_lost(e.to_string());
        }
        self.note(after.armed);
        if let Some(why) = after.refused {
            self.event(Event::Warn(why));
        }
        if self.core.samples().is_multiple_of(SNAPSHOT_EVERY) {
            self.publish(&out.row);
        }
        if let Some(&(n, die)) = DIE_AFTER_SAMPLES.get()
            && self.core.samples() >= n
        {
            die();
        }
        if after.done {
            self.ended_by = Ending::DeviceTime;
            return Flow::Stop;
        }
        Flow::Go
    }

    fn on_info(&mut self, info: DeviceInfo, transition: Option<Transition>, now: Instant) {
        // A rig with a clock of its own can stop while the daemon runs; the built-in
        // rig (handed over, in lockstep) stops only with the process, and a late
        // process must not cut its run short of what `aero sim` computes.
        if self.wall_end.is_none() && matches!(self.source, RigSource::Uri(_)) {
            self.wall_end = self.duration.map(|d| now + d);
        }
        self.infos_unstreamed += 1;
        let n = self.infos_unstreamed;
        if n == 1 {
            self.event(Event::Device(info));
        } else if is_power_of_ten(n) {
            self.event(Event::Warn(format!(
                "the rig on {} has answered Hello {n} times without streaming a sample",
                self.cfg.link.uri
            )));
        }
        self.note(transition);
        self.supervisor.on_info(now);
    }

    /// The open link failed: fail safe (if there was a rig to fail safe from), close
    /// it, and let the supervisor reopen it.
    fn on_link_error(&mut self, e: LinkError) -> anyhow::Result<Flow> {
        if self.core.device_info().is_some() {
            self.link_lost(e.to_string());
        } else {
            // Never reached the device yet: nothing to fail safe from.
            self.event(Event::Warn(format!(
                "cannot reach the rig yet: {e}; retrying"
            )));
        }
        if let RigSource::Links {
            fatal_on_loss: true,
            ..
        } = self.source
        {
            anyhow::bail!("the built-in simulated rig stopped: {e}");
        }
        self.close_link();
        self.supervisor.lost(Instant::now());
        Ok(Flow::Go)
    }

    async fn on_deadline(&mut self) -> Flow {
        let now = Instant::now();
        let limit = Duration::try_from_secs_f64(self.cfg.link.connect_timeout_s)
            .ok()
            .filter(|t| !t.is_zero());
        if self.core.device_info().is_none() && limit.is_some_and(|t| now - self.started >= t) {
            let last = self
                .open_error
                .as_ref()
                .map_or(String::new(), |e| format!(": {e}"));
            self.gave_up = Some(format!(
                "no rig answered on {} within {} s (link.connect_timeout_s, --link-timeout){last}",
                self.cfg.link.uri, self.cfg.link.connect_timeout_s
            ));
            return Flow::Stop;
        }
        match self.supervisor.on_deadline(now) {
            Due::Open => {
                self.open_link().await;
                if self.gave_up.is_some() {
                    return Flow::Stop;
                }
            }
            Due::Hello { still_asking_every } => {
                self.hello().await;
                if let Some(every) = still_asking_every {
                    let unusable = self.link.as_ref().map_or(0, |l| l.counters().unusable_info);
                    let what = if unusable > 0 {
                        format!(
                            "the rig on {} answers only with a DeviceInfo it cannot be run with \
                             ({unusable} so far: a zero counts-per-rev or sample rate)",
                            self.cfg.link.uri
                        )
                    } else {
                        format!("no answer from the rig on {}", self.cfg.link.uri)
                    };
                    self.event(Event::Warn(format!(
                        "{what}; still asking every {} ms",
                        every.as_millis()
                    )));
                }
            }
            Due::SampleTimeout { silent } => {
                let ms = silent.as_secs_f64() * 1000.0;
                self.journal(What::SampleTimeout { ms });
                let t = self.core.on_sample_timeout(ms);
                self.note(t);
            }
            // Silent for long: redo the handshake (the device may have restarted).
            Due::Rehandshake => self.hello().await,
        }
        Flow::Go
    }

    async fn open_link(&mut self) {
        let opened = match &mut self.source {
            RigSource::Uri(uri) => Link::connect(uri, &self.cfg.link.options())
                .await
                .map_err(|e| e.to_string()),
            RigSource::Links { links, .. } => links
                .try_recv()
                .map_err(|_| "no link to the rig is left".to_string()),
        };
        let now = Instant::now();
        match opened {
            Ok(link) => {
                self.link = Some(link);
                if self.supervisor.opened(now) {
                    self.reconnects += 1;
                }
                self.hello().await;
            }
            Err(e) if self.hil_first_open() => {
                // A missing library, a refused card type, a board held by another
                // process: nothing that trying again fixes; stop with the reason.
                self.gave_up = Some(e);
                self.supervisor.open_failed(now);
            }
            Err(e) => {
                // A USB adapter may appear late: say so every few seconds, not at every try.
                if self
                    .open_warned
                    .is_none_or(|t: Instant| now - t >= OPEN_WARN_EVERY)
                {
                    self.open_warned = Some(now);
                    let until = if self.cfg.link.connect_timeout_s > 0.0 {
                        format!("for {} s (--link-timeout)", self.cfg.link.connect_timeout_s)
                    } else {
                        "until it appears (--link-timeout S gives up after S seconds)".to_owned()
                    };
                    self.event(Event::Warn(format!("{e}; retrying {until}")));
                }
                self.open_error = Some(e);
                self.supervisor.open_failed(now);
            }
        }
    }

    /// Whether the link is `hil:` and no board has answered yet.
    fn hil_first_open(&self) -> bool {
        matches!(&self.source, RigSource::Uri(LinkUri::Hil { .. }))
            && self.core.device_info().is_none()
    }

    async fn hello(&mut self) {
        if let Some(l) = self.link.as_mut() {
            let _ = l.send(&Message::Hello(Hello::default())).await;
        }
    }

    fn close_link(&mut self) {
        if let Some(l) = self.link.take() {
            self.closed_totals = self.closed_totals + l.counters();
            let report = l.report();
            self.closed_report = Some(match self.closed_report.take() {
                Some(before) => before.then(report),
                None => report,
            });
        }
    }

    fn on_request(&mut self, req: Request) {
        let healthy = self.supervisor.healthy();
        match &req {
            Request::Arm { .. } => self.journal(What::Arm {
                link_healthy: healthy,
            }),
            Request::Disarm { .. } => self.journal(What::Disarm),
            Request::SetParam { name, value, .. } => self.journal(What::Param {
                name: name.clone(),
                value: f64::from(*value),
            }),
            Request::SaveParams { .. } => {}
        }
        let Daemon {
            core,
            cfg,
            saver,
            supervisor,
            ..
        } = self;
        let mut transitions = Vec::new();
        let mut lines = Vec::new();
        handle_request(
            req,
            core,
            supervisor,
            cfg,
            healthy,
            saver.as_ref(),
            &mut transitions,
            &mut lines,
        );
        for t in transitions {
            self.note(Some(t));
        }
        for line in lines {
            self.event(Event::Info(line));
        }
    }

    /// An event for the record's sidecar (see [`crate::record`]), before it acts.
    fn journal(&mut self, what: What) {
        if let Some(r) = self.recorder.as_mut() {
            r.event(crate::record::Event {
                after_sample: self.core.samples(),
                what,
            });
        }
    }

    /// Counts an odd sample and says so at the first of its kind and at every
    /// power of 10 after: a rig whose clock misbehaves every sample cannot flood
    /// the log, nor go unsaid.
    fn anomaly(&mut self, a: Anomaly) {
        let kind = match a {
            Anomaly::SeqJump(_) => 0,
            Anomaly::TimestampStalled { .. } => 1,
            Anomaly::TimestampLeap { .. } => 2,
        };
        self.anomalies[kind] += 1;
        let n = self.anomalies[kind];
        if is_power_of_ten(n) {
            let armed = if self.core.state() == SafetyState::Armed {
                " while armed"
            } else {
                ""
            };
            self.event(Event::Warn(format!(
                "{a}{armed} (at {:.3} s of device time; {n} such so far)",
                self.core.device_time_s()
            )));
        }
    }

    /// The link failed: fail safe, and say so in the record.
    fn link_lost(&mut self, why: String) {
        self.journal(What::LinkLost { why: why.clone() });
        let t = self.core.on_link_lost(why);
        self.note(t);
    }

    /// Counts a transition and tells the log and the ground.
    fn note(&mut self, t: Option<Transition>) {
        let Some(t) = t else { return };
        self.transitions += 1;
        // Spoken (NOTICE and above) only when a person must act: a failsafe.
        // Arming was asked for and shows in the HEARTBEAT.
        let severity = match t.to {
            SafetyState::Failsafe => Severity::Critical,
            SafetyState::Armed | SafetyState::Disarmed => Severity::Info,
        };
        let _ = self
            .mav
            .status
            .try_send(StatusText::new(severity, t.to_string()));
        // At once, sample or not, and before the log and `--json` say it.
        self.publish_state(Instant::now());
        self.event(Event::Transition(t, self.core.device_time_s()));
    }

    /// No sample for longer than the sample timeout, or none yet.
    fn stale(&self, now: Instant) -> bool {
        let timeout = Duration::from_secs_f64(self.cfg.link.sample_timeout_ms / 1000.0);
        self.last_sample.is_none_or(|t| now - t >= timeout)
    }

    /// Publishes the safety state and the daemon's time in the last snapshot.
    fn publish_state(&mut self, now: Instant) {
        let stale = self.stale(now);
        let s = &mut self.snapshot;
        s.seq += 1;
        s.t_s = (now - self.started).as_secs_f64();
        s.state = vehicle_state(self.core.state());
        s.stale = stale;
        self.mav.telemetry.send_replace(*s);
    }

    /// The refresh is due: while samples have stopped, the state goes out again
    /// (samples publish it themselves, every [`SNAPSHOT_EVERY`]th), and a run whose
    /// `--duration` of wall time has passed ends.
    fn refresh(&mut self) -> Flow {
        let now = Instant::now();
        self.refresh_at = now + STALE_EVERY;
        if !self.stale(now) {
            return Flow::Go;
        }
        self.publish_state(now);
        if self.wall_end.is_some_and(|end| now >= end) {
            self.ended_by = Ending::WallTime;
            self.event(Event::Warn(format!(
                "--duration {} s of wall time since the rig was first reached has passed \
                 with no samples: stopping",
                self.duration.unwrap_or_default().as_secs_f64()
            )));
            return Flow::Stop;
        }
        Flow::Go
    }

    fn event(&mut self, e: Event) {
        self.events.send(e);
    }

    fn counters(&self) -> LinkCounters {
        self.closed_totals + self.link.as_ref().map(Link::counters).unwrap_or_default()
    }

    fn publish(&mut self, row: &LoopRow) {
        let c = self.counters();
        publish(
            &mut self.snapshot,
            row,
            &self.core,
            c,
            self.extras,
            &self.compute,
            self.started,
            &self.mav.telemetry,
        );
        self.live_seq += 1;
        let (params, variances) = crate::daemon::live::Snapshot::params_of(&self.core.fl().ekf);
        let snap = crate::daemon::live::Snapshot {
            seq: self.live_seq,
            row: *row,
            params,
            variances,
            identified_at_s: self.core.fl().monitor.identified_at_s(),
            state: row.state,
            estimator_resets: self.core.estimator_resets().0,
            link: c,
            loop_p99_us: f64::from(self.snapshot.loop_p99_us),
        };
        if let Some(tx) = &self.live {
            tx.send_replace(snap);
        }
        if let Some(r) = self.recorder.as_mut() {
            r.live(&snap);
        }
    }

    /// Whatever ended the run: 0 V and motors disabled.
    async fn stop(&mut self) {
        if let Some(l) = self.link.as_mut() {
            let stop = self.core.stop_command();
            let _ = l.send(&Message::Command(stop)).await;
        }
        self.close_link();
    }

    fn finish(mut self) -> anyhow::Result<RunSummary> {
        let params_save_failures = self.saver.take().map_or(0, Saver::close);
        let record = self.recorder.map(RecordFile::finish).unwrap_or_default();
        let (records_written, records_dropped) = (record.written, record.dropped);
        let totals = self.closed_totals;
        let core = &self.core;
        let gains = core.fl().ekf.all_gains();
        let (estimator_resets, estimator_reset_samples) = core.estimator_resets();
        Ok(RunSummary {
            state: core.state().to_string(),
            ended_by: self.ended_by,
            samples: core.samples(),
            device_time_s: core.device_time_s(),
            kpp_hat: gains.k_pp,
            kyy_hat: gains.k_yy,
            kpy_hat: gains.k_py,
            kyp_hat: gains.k_yp,
            id_state: core.fl().id_state(),
            identified_at_s: core.fl().monitor.identified_at_s(),
            transitions: self.transitions,
            reconnects: self.reconnects,
            link: self.cfg.link.uri.clone(),
            mavlink: None,
            foxglove: None,
            estimator_resets,
            estimator_reset_samples,
            log_lines_dropped: self.events.dropped(),
            rig_anomalies: self.anomalies.iter().sum(),
            compute: self.compute.percentiles(),
            turnaround: self.turnaround.percentiles(),
            link_frames_in: totals.frames_in,
            link_frames_out: totals.frames_out,
            link_crc_errors: totals.crc_errors,
            link_framing_errors: totals.framing_errors,
            link_seq_gaps: totals.seq_gaps,
            link_out_of_order: totals.out_of_order,
            records_written,
            records_dropped,
            record_error: record.error,
            params_save_failures,
            tlog_dropped: 0,
            tlog_write_errors: 0,
            last_fault: core.safety().last_fault().map(|f| f.to_string()),
            realtime: self.realtime,
            port: self.closed_report,
        })
    }
}

#[allow(clippy::too_many_arguments)]
fn publish(
    snap: &mut Telemetry,
    row: &LoopRow,
    core: &Core,
    c: LinkCounters,
    extras: SampleExtras,
    compute: &LatencyStats,
    started: Instant,
    tx: &tokio::sync::watch::Sender<Telemetry>,
) {
    let period_us = core
        .device_info()
        .map_or(1000.0, |i| i.sample_period_s() * 1e6);
    *snap = Telemetry {
        seq: snap.seq + 1,
        t_s: (Instant::now() - started).as_secs_f64(),
        state: vehicle_state(core.state()),
        stale: false,
        theta: row.x_hat[0] as f32,
        theta_dot: row.x_hat[1] as f32,
        psi: row.x_hat[2] as f32,
        psi_dot: row.x_hat[3] as f32,
        theta_ref: row.theta_ref as f32,
        psi_ref: row.psi_ref as f32,
        kpp_hat: row.kpp_hat as f32,
        kyy_hat: row.kyy_hat as f32,
        vp: row.vp as f32,
        vy: row.vy as f32,
        ekf_trace_p: row.trace_p as f32,
        link: RigLinkHealth {
            frames_in: c.frames_in,
            frames_out: c.frames_out,
            crc_errors: c.crc_errors,
            framing_errors: c.framing_errors + c.malformed,
            drops: c.seq_gaps,
        },
        // The histogram walk is a few thousand adds, at most 200 times a second.
        loop_p99_us: compute.percentiles().p99_us as f32,
        loop_period_us: period_us as f32,
        identification: Some(super::telemetry::identification(row.id_state)),
        motor_current_a: extras.motor_current_a,
        board: extras.board,
    };
    tx.send_replace(*snap);
}

/// What the ground sees before the first sample: the initial guesses rather than
/// zeros, stale (no rig has spoken yet).
fn initial_telemetry(cfg: &DaemonConfig) -> Telemetry {
    Telemetry {
        kpp_hat: cfg.model.k_pp as f32,
        kyy_hat: cfg.model.k_yy as f32,
        stale: true,
        ..Telemetry::default()
    }
}

/// 1, 10, 100, …: when a repeated warning is said again.
fn is_power_of_ten(mut n: u64) -> bool {
    while n >= 10 && n.is_multiple_of(10) {
        n /= 10;
    }
    n == 1
}

/// A parameter set from the ground, applied to the loop and the config: the one
/// way `aero run` and `aero replay` apply it. `Ok` with the value applied.
pub(crate) fn set_param(
    core: &mut Core,
    cfg: &mut DaemonConfig,
    name: &str,
    value: f32,
) -> Result<f32, String> {
    set_param_live(core, None, cfg, name, value)
}

/// [`set_param`] with the link supervisor of a live run.
fn set_param_live(
    core: &mut Core,
    supervisor: Option<&mut LinkSupervisor>,
    cfg: &mut DaemonConfig,
    name: &str,
    value: f32,
) -> Result<f32, String> {
    let armed = core.state() == SafetyState::Armed;
    let (next, applied) = params::apply(cfg, name, value, armed)?;
    apply_config(core, supervisor, cfg, next);
    Ok(applied)
}

/// The one place a new config takes effect: every running part is derived from
/// `next` again — the loop's controller, filter, envelope, reference and link
/// timing, and the link supervisor's timeouts. A part that could not follow would
/// make a parameter ACKed and ignored; [`running_parts`] is what the test compares.
pub(crate) fn apply_config(
    core: &mut Core,
    supervisor: Option<&mut LinkSupervisor>,
    cfg: &mut DaemonConfig,
    next: DaemonConfig,
) {
    core.retune(next.controller, next.ekf);
    core.set_envelope_deg(next.safety.pitch_envelope_deg);
    // The reference restarts when set: only a changed one is set.
    if next.reference != cfg.reference {
        core.set_reference(next.reference.clone());
    }
    core.set_link_timing(next.link.timing());
    if let Some(s) = supervisor {
        s.retime(&next.link);
    }
    *cfg = next;
}

/// A request from the ground, applied between two samples. Transitions and log lines
/// are handed back for the caller to report.
#[allow(clippy::too_many_arguments)]
fn handle_request(
    req: Request,
    core: &mut Core,
    supervisor: &mut LinkSupervisor,
    cfg: &mut DaemonConfig,
    link_healthy: bool,
    saver: Option<&Saver>,
    transitions: &mut Vec<Transition>,
    lines: &mut Vec<String>,
) {
    match req {
        Request::Arm { reply } => {
            let answer = core
                .arm(link_healthy, "ground station")
                .map(|t| transitions.extend(t));
            let _ = reply.send(answer);
        }
        Request::Disarm { reply } => {
            transitions.extend(core.disarm("ground station"));
            let _ = reply.send(Ok(()));
        }
        Request::SetParam { name, value, reply } => {
            let answer =
                set_param_live(core, Some(supervisor), cfg, &name, value).inspect(|applied| {
                    if let Some(s) = saver {
                        s.changed(cfg, &name);
                    }
                    lines.push(format!("parameter {name} = {applied}"));
                });
            let _ = reply.send(answer);
        }
        Request::SaveParams { reply } => match saver {
            None => {
                let _ = reply.send(Err("parameters are not saved (--no-save)".to_string()));
            }
            Some(s) => s.save_all(cfg, reply),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What every running part runs on, as text (one comparison for all).
    fn running_parts(core: &Core, supervisor: &LinkSupervisor) -> String {
        format!(
            "{:?}\n{:?}\n{:.9}\n{:?}\n{:?}\n{:?}",
            core.fl().control,
            core.fl().ekf.config(),
            core.envelope_deg(),
            core.reference(),
            core.link_timing(),
            supervisor.timing()
        )
    }

    /// Values to try for a parameter: from its ends inwards, whole ones for a choice.
    fn candidates(min: f32, max: f32, integer: bool) -> Vec<f32> {
        let mut v: Vec<f32> = [0.5, 0.25, 0.75, 0.1, 0.9, 0.01, 0.99]
            .iter()
            .map(|f| min + (max - min) * f)
            .collect();
        v.extend([min, max]);
        if integer {
            v = (min as i64..=max as i64).map(|n| n as f32).collect();
        }
        v
    }

    #[test]
    fn every_parameter_in_the_table_reaches_the_running_parts_at_once() {
        let base = DaemonConfig::default();
        for def in params::param_defs(&base) {
            let name = def.name.as_str();
            let fresh = || {
                let cfg = base.clone();
                let mut core = Core::from_config(&cfg);
                core.set_link_timing(cfg.link.timing());
                let sup = LinkSupervisor::new(&cfg.link);
                (cfg, core, sup)
            };
            let (cfg, _, _) = fresh();
            // A value the table takes and that changes the config.
            let value = candidates(def.min, def.max, def.integer)
                .into_iter()
                .find(|&v| params::apply(&cfg, name, v, false).is_ok_and(|(n, _)| n != cfg))
                .unwrap_or_else(|| panic!("{name}: no value in its range changes the config"));
            let (mut cfg, mut core, mut sup) = fresh();
            let before = running_parts(&core, &sup);
            set_param_live(&mut core, Some(&mut sup), &mut cfg, name, value)
                .unwrap_or_else(|e| panic!("{name} = {value}: {e}"));
            let after = running_parts(&core, &sup);
            assert_ne!(
                before, after,
                "{name} = {value}: ACKed, and nothing running changed"
            );
            // What runs is what a fresh start on the new config would run.
            let mut started = Core::from_config(&cfg);
            started.set_link_timing(cfg.link.timing());
            let started = running_parts(&started, &LinkSupervisor::new(&cfg.link));
            assert_eq!(after, started, "{name} = {value}");
        }
    }

    #[test]
    fn log_lines_that_find_the_queue_full_are_counted() {
        // Nobody reads: the logger is behind by the whole queue.
        let (tx, _rx) = mpsc::channel::<Event>(2);
        let mut q = LogQueue::new(tx);
        for i in 0..5 {
            q.send(Event::Info(format!("parameter K1 = {i}")));
        }
        assert_eq!(q.dropped(), 3);
        // A logger that is gone loses every line.
        let (tx, rx) = mpsc::channel::<Event>(2);
        drop(rx);
        let mut q = LogQueue::new(tx);
        q.send(Event::Warn("lost".into()));
        assert_eq!(q.dropped(), 1);
    }

    #[test]
    fn the_summary_ends_saying_how_many_log_lines_were_dropped() {
        let s = RunSummary {
            log_lines_dropped: 5900,
            estimator_resets: 1,
            estimator_reset_samples: 3,
            last_fault: Some("estimator fault: EKF state is not finite".into()),
            ..RunSummary::default()
        };
        let text = s.to_string();
        assert!(
            text.ends_with("\n  5900 log lines were dropped (the logger fell behind)"),
            "{text}"
        );
        assert!(
            text.contains("estimator resets: 1 (at 3 samples in all)"),
            "{text}"
        );
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["log_lines_dropped"], 5900);
        assert_eq!(json["estimator_resets"], 1);
        // Nothing dropped, nothing said.
        assert!(!RunSummary::default().to_string().contains("log lines"));
    }

    #[test]
    fn the_summary_names_the_link_says_the_built_in_rig_has_no_frames_and_counts_mavlink() {
        let sim = RunSummary {
            state: "ARMED".into(),
            link: "sim".into(),
            ..RunSummary::default()
        };
        let text = sim.to_string();
        assert!(
            text.starts_with("aero run: ARMED at the end (stopped); 0 samples"),
            "{text}"
        );
        assert!(
            text.contains("link sim: the built-in rig, in process (no frames)"),
            "{text}"
        );
        assert!(
            !text.contains("frames in") && !text.contains("MAVLink"),
            "{text}"
        );
        let serial = RunSummary {
            link: "serial:/dev/ttyUSB0?baud=921600".into(),
            link_frames_in: 12,
            mavlink: Some(aero_bridge::mav::CountersSnapshot {
                rx_frames: 7,
                tx_frames: 900,
                requests_rejected: 2,
                ..Default::default()
            }),
            ..RunSummary::default()
        };
        let text = serial.to_string();
        assert!(
            text.contains("link serial:/dev/ttyUSB0?baud=921600: 12 frames in"),
            "{text}"
        );
        assert!(
            text.contains("MAVLink: 7 frames in, 900 out, 2 requests refused"),
            "{text}"
        );
        let json = serde_json::to_value(&serial).unwrap();
        assert_eq!(json["mavlink"]["tx_frames"], 900, "{json}");
        assert_eq!(json["link"], "serial:/dev/ttyUSB0?baud=921600");
    }
}
