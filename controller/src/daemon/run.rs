//! The daemon's async shell around [`Core`]: the rig link (handshake, timeouts,
//! reconnection with back-off), requests from the ground applied between two
//! samples, and the hand-offs to MAVLink, the recorder and the status line —
//! none of which can make the loop wait.

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use aero_bridge::mav::{
    self, MavVehicle, Request, RigLinkHealth, Severity, StatusText, Telemetry, VehicleConfig,
    VehicleState,
};
use aero_bridge::rig::link::{Link, LinkCounters, LinkStats, LinkUri, mem_pair};
use aero_bridge::rig::proto::{FaultCode, Hello, Message};
use anyhow::Context;
use tokio::sync::mpsc;
use tokio::time::{Instant, sleep_until};

use super::config::DaemonConfig;
use super::core::{Core, LoopRow, Skip};
use super::latency::{LatencyStats, Percentiles};
use super::params;
use super::recorder::{Record, Recorder};
use super::safety::{SafetyState, Transition};

/// What `aero run` was asked to do.
pub struct RunOptions {
    pub config: DaemonConfig,
    /// Where `MAV_CMD_PREFLIGHT_STORAGE` saves the parameters.
    pub config_path: Option<PathBuf>,
    /// Arm once the link is up (always true for the built-in simulated rig).
    pub arm: bool,
    /// Stop after this much device time (s).
    pub duration_s: Option<f64>,
    pub record: Option<PathBuf>,
    /// Print a live status line on stderr.
    pub status_line: bool,
    /// Where everything but the control loop runs (MAVLink, the built-in rig,
    /// logging). The loop keeps the runtime that awaits [`run`] to itself: a
    /// current-thread runtime there keeps its wake-ups on one thread (see
    /// README, "Speed").
    pub aux: tokio::runtime::Handle,
}

/// What the run did, printed on exit.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunSummary {
    pub state: String,
    pub samples: u64,
    pub device_time_s: f64,
    pub kpp_hat: f64,
    pub kyy_hat: f64,
    pub transitions: u32,
    pub reconnects: u32,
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
    pub last_fault: Option<String>,
}

impl std::fmt::Display for RunSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "aero run: {} after {} samples ({:.2} s of device time), {} transitions, {} reconnects",
            self.state, self.samples, self.device_time_s, self.transitions, self.reconnects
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
        write!(
            f,
            "  link: {} frames in, {} out, {} CRC errors, {} framing errors, {} gaps, {} out of order",
            self.link_frames_in,
            self.link_frames_out,
            self.link_crc_errors,
            self.link_framing_errors,
            self.link_seq_gaps,
            self.link_out_of_order
        )?;
        if self.records_written + self.records_dropped > 0 {
            write!(
                f,
                "\n  recorded {} rows, dropped {}",
                self.records_written, self.records_dropped
            )?;
        }
        if let Some(fault) = &self.last_fault {
            write!(f, "\n  last fault: {fault}")?;
        }
        Ok(())
    }
}

/// Publish a MAVLink snapshot every this many samples (200 Hz at 1 kHz: more
/// than any stream needs).
const SNAPSHOT_EVERY: u64 = 5;
/// Samples after the handshake before arming by itself: the filter has seen the rig.
const AUTO_ARM_AFTER: u64 = 20;

fn vehicle_state(s: SafetyState) -> VehicleState {
    match s {
        SafetyState::Disarmed => VehicleState::Disarmed,
        SafetyState::Armed => VehicleState::Armed,
        SafetyState::Failsafe => VehicleState::Failsafe,
    }
}

/// A line for the log, written by the logger task (never by the loop).
enum Event {
    Info(String),
    Warn(String),
}

enum Phase {
    /// No link open.
    Closed,
    /// Hello sent at this instant; waiting for DeviceInfo.
    Handshake(Instant),
    /// Samples flowing; the last arrived at this instant.
    Streaming { last: Instant, timed_out: bool },
}

/// Runs the daemon until `shutdown`, the duration, or a fatal error.
pub async fn run(
    opts: RunOptions,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<RunSummary> {
    let mut cfg = opts.config.clone();
    cfg.validate()?;
    let uri: LinkUri = cfg.link.uri.parse().context("link.uri")?;

    // The built-in simulated rig runs in this process on the device end of a
    // channel pair; a real link is opened (and reopened) by the loop.
    let (sim_stop_tx, sim_stop_rx) = tokio::sync::oneshot::channel::<()>();
    let (mut link, sim_task) = if matches!(uri, LinkUri::Sim) {
        let (host, device) = mem_pair();
        let device_cfg = aero_sim_device::device::DeviceConfig {
            rate_hz: cfg.sim.rate_hz,
            watchdog_ms: cfg.sim.watchdog_ms,
            seed: cfg.sim.seed,
            truth: cfg.sim.truth,
            ..aero_sim_device::device::DeviceConfig::default()
        };
        let task = opts
            .aux
            .spawn(aero_sim_device::device::serve(device_cfg, device, async {
                let _ = sim_stop_rx.await;
            }));
        (Some(host), Some(task))
    } else {
        (None, None)
    };

    // MAVLink on the side: the loop only ever publishes and drains without waiting.
    // Until the first sample, the ground sees the initial guesses rather than zeros.
    let (mut mav_end, mav_links) = mav::channels(Telemetry {
        kpp_hat: cfg.model.k_pp as f32,
        kyy_hat: cfg.model.k_yy as f32,
        ..Telemetry::default()
    });
    let (mav_stop_tx, mav_stop_rx) = tokio::sync::oneshot::channel::<()>();
    let mav_task = if cfg.mavlink.endpoints.is_empty() {
        None
    } else {
        let signing_key = match &cfg.mavlink.signing_key_file {
            Some(p) => Some(mav::load_signing_key(p.as_ref()).context("mavlink.signing_key_file")?),
            None => None,
        };
        let vcfg = VehicleConfig {
            sysid: cfg.mavlink.sysid,
            compid: cfg.mavlink.compid,
            endpoints: cfg.mavlink.endpoints.clone(),
            signing_key,
            tlog: cfg.mavlink.tlog.as_ref().map(PathBuf::from),
            rates: mav::StreamRates {
                attitude_hz: cfg.mavlink.attitude_hz as f32,
                named_values_hz: cfg.mavlink.named_values_hz as f32,
                ..mav::StreamRates::default()
            },
            ..VehicleConfig::default()
        };
        // Bound on the aux runtime so that its sockets and endpoint tasks live there.
        let defs = params::param_defs(&cfg);
        let vehicle = opts
            .aux
            .spawn(MavVehicle::bind(vcfg, defs))
            .await
            .context("MAVLink start-up task")?
            .context("cannot start MAVLink")?;
        Some(opts.aux.spawn(vehicle.run(mav_links, async {
            let _ = mav_stop_rx.await;
        })))
    };

    let mut recorder = match &opts.record {
        Some(p) => Some(
            Recorder::create(p)
                .with_context(|| format!("cannot create record file {}", p.display()))?,
        ),
        None => None,
    };

    // Transitions are logged by their own task: the loop never writes to a terminal.
    let (events_tx, mut events_rx) = mpsc::channel::<Event>(64);
    let logger = opts.aux.spawn(async move {
        while let Some(e) = events_rx.recv().await {
            match e {
                Event::Info(line) => tracing::info!("{line}"),
                Event::Warn(line) => tracing::warn!("{line}"),
            }
        }
    });
    let status_task = opts.status_line.then(|| {
        let rx = mav_end.telemetry.subscribe();
        opts.aux.spawn(super::status::status_line(rx))
    });

    let mut core = Core::new(
        cfg.model,
        cfg.controller,
        cfg.ekf,
        cfg.reference.clone(),
        cfg.safety.pitch_envelope_deg,
    );
    let mut compute = LatencyStats::default();
    let mut turnaround = LatencyStats::default();
    let mut phase = if link.is_some() {
        Phase::Handshake(Instant::now())
    } else {
        Phase::Closed
    };
    let mut stats: Option<LinkStats> = link.as_ref().map(Link::stats);
    let mut totals = LinkCounters::default();
    let mut backoff = Duration::from_millis(cfg.link.reconnect_backoff_ms[0]);
    let mut retry_at = Instant::now();
    let mut transitions = 0u32;
    let mut reconnects = 0u32;
    let mut ever_connected = false;
    let mut session_samples = 0u64;
    let mut auto_arm = opts.arm;
    let mut snapshot = Telemetry::default();
    let started = Instant::now();
    let is_mem = link.is_some();
    if let Some(l) = link.as_mut() {
        l.send(&Message::Hello(Hello::default())).await?;
    }

    let mut note =
        |t: Option<Transition>, events: &mpsc::Sender<Event>, status: &mpsc::Sender<StatusText>| {
            if let Some(t) = t {
                transitions += 1;
                let severity = match t.to {
                    SafetyState::Failsafe => Severity::Critical,
                    SafetyState::Armed => Severity::Notice,
                    SafetyState::Disarmed => Severity::Info,
                };
                let line = t.to_string();
                let _ = status.try_send(StatusText::new(severity, line.clone()));
                let _ = events.try_send(if t.to == SafetyState::Failsafe {
                    Event::Warn(line)
                } else {
                    Event::Info(line)
                });
            }
        };

    tokio::pin!(shutdown);
    loop {
        let sample_timeout = Duration::from_secs_f64(cfg.link.sample_timeout_ms / 1000.0);
        let deadline = match phase {
            Phase::Closed => retry_at,
            Phase::Handshake(at) => at + Duration::from_millis(cfg.link.handshake_timeout_ms),
            Phase::Streaming {
                last,
                timed_out: false,
            } => last + sample_timeout,
            Phase::Streaming {
                last,
                timed_out: true,
            } => last + Duration::from_millis(cfg.link.link_lost_ms),
        };
        let recv = async {
            match link.as_mut() {
                Some(l) => l.recv().await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            biased;
            _ = &mut shutdown => break,
            msg = recv => {
                let now = Instant::now();
                match msg {
                    Ok(Message::Sample(s)) => {
                        if !matches!(phase, Phase::Streaming { .. }) && core.device_info().is_none() {
                            continue;
                        }
                        let out = match core.on_sample(&s) {
                            Ok(out) => out,
                            Err(Skip::Duplicate) => {
                                // Our answer was lost and the device asks again.
                                if let (Some(l), Some(c)) = (link.as_mut(), core.last_command()) {
                                    let _ = l.send(&Message::Command(c)).await;
                                }
                                phase = Phase::Streaming { last: now, timed_out: false };
                                continue;
                            }
                            Err(_) => continue,
                        };
                        let computed = Instant::now();
                        let sent = match link.as_mut() {
                            Some(l) => l.send(&Message::Command(out.command)).await,
                            None => continue,
                        };
                        let done = Instant::now();
                        core.after_send();
                        compute.record(computed - now);
                        turnaround.record(done - now);
                        phase = Phase::Streaming { last: now, timed_out: false };
                        session_samples += 1;
                        note(out.transition, &events_tx, &mav_end.status);
                        if let Err(e) = sent {
                            note(core.on_link_lost(e.to_string()), &events_tx, &mav_end.status);
                        }
                        if auto_arm && session_samples >= AUTO_ARM_AFTER {
                            auto_arm = false;
                            match core.arm(true, "--arm") {
                                Ok(t) => note(t, &events_tx, &mav_end.status),
                                Err(why) => { let _ = events_tx.try_send(Event::Warn(why)); }
                            }
                        }
                        if let Some(r) = recorder.as_mut() {
                            r.push(Record {
                                row: out.row,
                                compute_ns: (computed - now).as_nanos() as u64,
                                turnaround_ns: (done - now).as_nanos() as u64,
                            });
                        }
                        if core.samples().is_multiple_of(SNAPSHOT_EVERY) {
                            publish(&mut snapshot, &out.row, &core, stats.as_ref(), totals, &compute, started, &mav_end.telemetry);
                        }
                        if opts.duration_s.is_some_and(|d| core.device_time_s() >= d) {
                            break;
                        }
                    }
                    Ok(Message::Info(info)) => {
                        let _ = events_tx.try_send(Event::Info(format!(
                            "rig: device {} speaks protocol v{}, {}/{} counts/rev, {} Hz",
                            info.device_id, info.version, info.pitch_counts_per_rev,
                            info.yaw_counts_per_rev, info.sample_rate_hz
                        )));
                        note(core.on_device_info(info), &events_tx, &mav_end.status);
                        phase = Phase::Streaming { last: now, timed_out: false };
                        session_samples = 0;
                        backoff = Duration::from_millis(cfg.link.reconnect_backoff_ms[0]);
                    }
                    Ok(Message::Fault(f)) => {
                        let what = format!("code 0x{:04x}, detail {}", f.code.0, f.detail);
                        // The device cutting motors we were not driving is no fault of ours.
                        if f.code == FaultCode::WATCHDOG && core.state() != SafetyState::Armed {
                            let _ = events_tx.try_send(Event::Info(format!("device watchdog while not armed ({what})")));
                        } else {
                            note(core.on_device_fault(what), &events_tx, &mav_end.status);
                        }
                    }
                    Ok(_) => {}
                    Err(e) => {
                        if core.device_info().is_some() {
                            note(core.on_link_lost(e.to_string()), &events_tx, &mav_end.status);
                        } else {
                            // Never reached the device yet: nothing to fail safe from.
                            let _ = events_tx.try_send(Event::Warn(format!("cannot reach the rig yet: {e}; retrying")));
                        }
                        if is_mem {
                            anyhow::bail!("the built-in simulated rig stopped: {e}");
                        }
                        if let Some(s) = stats.take() {
                            totals = add_counters(totals, s.snapshot());
                        }
                        link = None;
                        phase = Phase::Closed;
                        retry_at = Instant::now() + backoff;
                    }
                }
            }
            _ = sleep_until(deadline) => {
                match phase {
                    Phase::Closed => {
                        match Link::connect_with(&uri, &cfg.link.port_config()).await {
                            Ok(mut l) => {
                                if ever_connected {
                                    reconnects += 1;
                                }
                                ever_connected = true;
                                let _ = l.send(&Message::Hello(Hello::default())).await;
                                stats = Some(l.stats());
                                link = Some(l);
                                phase = Phase::Handshake(Instant::now());
                            }
                            Err(e) => {
                                let _ = events_tx.try_send(Event::Warn(format!("cannot open {}: {e}; retrying in {} ms", cfg.link.uri, backoff.as_millis())));
                                retry_at = Instant::now() + backoff;
                                backoff = (backoff * 2).min(Duration::from_millis(cfg.link.reconnect_backoff_ms[1]));
                            }
                        }
                    }
                    Phase::Handshake(_) => {
                        // No answer: ask again, backing off so a dead device is not flooded.
                        if let Some(l) = link.as_mut() {
                            let _ = l.send(&Message::Hello(Hello::default())).await;
                        }
                        let max = Duration::from_millis(cfg.link.reconnect_backoff_ms[1]);
                        if backoff * 2 >= max && backoff < max {
                            let _ = events_tx.try_send(Event::Warn(format!(
                                "no answer from the rig on {}; still asking every {} ms",
                                cfg.link.uri,
                                max.as_millis()
                            )));
                        }
                        phase = Phase::Handshake(Instant::now() + backoff.saturating_sub(Duration::from_millis(cfg.link.handshake_timeout_ms)));
                        backoff = (backoff * 2).min(Duration::from_millis(cfg.link.reconnect_backoff_ms[1]));
                    }
                    Phase::Streaming { last, timed_out: false } => {
                        let ms = (Instant::now() - last).as_secs_f64() * 1000.0;
                        note(core.on_sample_timeout(ms), &events_tx, &mav_end.status);
                        phase = Phase::Streaming { last, timed_out: true };
                    }
                    Phase::Streaming { timed_out: true, .. } => {
                        // Silent for long: redo the handshake (the device may have restarted).
                        if let Some(l) = link.as_mut() {
                            let _ = l.send(&Message::Hello(Hello::default())).await;
                        }
                        phase = Phase::Handshake(Instant::now());
                    }
                }
            }
            Some(req) = mav_end.requests.recv() => {
                let link_ok = matches!(phase, Phase::Streaming { timed_out: false, .. });
                handle_request(req, &mut core, &mut cfg, link_ok, opts.config_path.as_ref(), &mut note, &events_tx, &mav_end.status);
            }
        }
    }

    // Whatever ended the run: 0 V and motors disabled.
    if let Some(l) = link.as_mut() {
        let stop = core.stop_command();
        let _ = l.send(&Message::Command(stop)).await;
    }
    if let Some(s) = stats.take() {
        totals = add_counters(totals, s.snapshot());
    }
    let _ = mav_stop_tx.send(());
    if let Some(t) = mav_task {
        let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
    }
    if let Some(t) = status_task {
        t.abort();
    }
    drop(link);
    let _ = sim_stop_tx.send(());
    if let Some(t) = sim_task {
        let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
    }
    drop(events_tx);
    let _ = logger.await;
    let (records_written, records_dropped) = match recorder {
        Some(r) => {
            let dropped = r.dropped();
            (r.finish().context("writing the record file")?, dropped)
        }
        None => (0, 0),
    };
    let (kpp_hat, kyy_hat) = core.fl().ekf.gains();
    Ok(RunSummary {
        state: core.state().to_string(),
        samples: core.samples(),
        device_time_s: core.device_time_s(),
        kpp_hat,
        kyy_hat,
        transitions,
        reconnects,
        compute: compute.percentiles(),
        turnaround: turnaround.percentiles(),
        link_frames_in: totals.frames_in,
        link_frames_out: totals.frames_out,
        link_crc_errors: totals.crc_errors,
        link_framing_errors: totals.framing_errors,
        link_seq_gaps: totals.seq_gaps,
        link_out_of_order: totals.out_of_order,
        records_written,
        records_dropped,
        last_fault: core.safety().last_fault().map(|f| f.to_string()),
    })
}

fn add_counters(a: LinkCounters, b: LinkCounters) -> LinkCounters {
    LinkCounters {
        frames_in: a.frames_in + b.frames_in,
        frames_out: a.frames_out + b.frames_out,
        messages_in: a.messages_in + b.messages_in,
        messages_out: a.messages_out + b.messages_out,
        bytes_in: a.bytes_in + b.bytes_in,
        bytes_out: a.bytes_out + b.bytes_out,
        crc_errors: a.crc_errors + b.crc_errors,
        framing_errors: a.framing_errors + b.framing_errors,
        malformed: a.malformed + b.malformed,
        seq_gaps: a.seq_gaps + b.seq_gaps,
        out_of_order: a.out_of_order + b.out_of_order,
        can_incomplete: a.can_incomplete + b.can_incomplete,
    }
}

#[allow(clippy::too_many_arguments)]
fn publish(
    snap: &mut Telemetry,
    row: &LoopRow,
    core: &Core,
    stats: Option<&LinkStats>,
    totals: LinkCounters,
    compute: &LatencyStats,
    started: Instant,
    tx: &tokio::sync::watch::Sender<Telemetry>,
) {
    let c = add_counters(totals, stats.map(LinkStats::snapshot).unwrap_or_default());
    let period_us = core
        .device_info()
        .map_or(1000.0, |i| i.sample_period_s() * 1e6);
    *snap = Telemetry {
        seq: snap.seq + 1,
        t_s: (Instant::now() - started).as_secs_f64(),
        state: vehicle_state(core.state()),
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
    };
    tx.send_replace(*snap);
}

#[allow(clippy::too_many_arguments)]
fn handle_request(
    req: Request,
    core: &mut Core,
    cfg: &mut DaemonConfig,
    link_ok: bool,
    config_path: Option<&PathBuf>,
    note: &mut impl FnMut(Option<Transition>, &mpsc::Sender<Event>, &mpsc::Sender<StatusText>),
    events: &mpsc::Sender<Event>,
    status: &mpsc::Sender<StatusText>,
) {
    match req {
        Request::Arm { reply } => {
            let r = core.arm(link_ok, "ground station");
            let answer = match r {
                Ok(t) => {
                    note(t, events, status);
                    Ok(())
                }
                Err(why) => Err(why),
            };
            let _ = reply.send(answer);
        }
        Request::Disarm { reply } => {
            note(core.disarm("ground station"), events, status);
            let _ = reply.send(Ok(()));
        }
        Request::SetParam { name, value, reply } => {
            let armed = core.state() == SafetyState::Armed;
            let answer = params::apply(cfg, &name, value, armed).map(|(next, applied)| {
                core.retune(next.controller, next.ekf);
                core.set_envelope_deg(next.safety.pitch_envelope_deg);
                if next.reference != cfg.reference {
                    core.set_reference(next.reference.clone());
                }
                *cfg = next;
                let _ = events.try_send(Event::Info(format!("parameter {name} = {applied}")));
                applied
            });
            let _ = reply.send(answer);
        }
        Request::SaveParams { reply } => {
            let answer = match config_path {
                None => Err("no --config file to save to".to_string()),
                Some(p) => toml::to_string_pretty(cfg)
                    .map_err(|e| e.to_string())
                    .and_then(|text| {
                        std::fs::write(p, text)
                            .map_err(|e| format!("cannot write {}: {e}", p.display()))
                    }),
            };
            let _ = reply.send(answer);
        }
    }
}
