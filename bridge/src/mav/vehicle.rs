//! The vehicle task: one event loop that owns the parameter table, the stream
//! schedule and the encoder, and never waits on the daemon or the network.

use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::*;
use mavlink::types::CharArray;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;

use super::counters::{VehicleCounters, add, inc};
use super::frame::{self, Encoder, Signature};
use super::lanes::{Lane, LaneTx};
use super::params::{ParamTable, SetCheck, param_name};
use super::refusals::Refusals;
use super::requests::Requester;
use super::signing::{Refusal, Signer};
use super::streams::{self, LinkRate, Scheduler, Stream};
use super::telemetry::{Identification, Severity, StatusText, Telemetry};
use super::tlog::TlogSink;
use super::transport::{Admission, Inbound};
use super::{MavError, Request};
use super::{ftp, mission};

mod catch_up;
mod commands;

/// The endpoints that share one stream profile, and its schedule.
pub(super) struct Group {
    pub(super) sched: Scheduler,
    pub(super) members: Vec<usize>,
}

#[derive(Debug)]
pub(super) enum Pending {
    Param {
        index: usize,
        requested: f32,
    },
    Command {
        to: Requester,
        command: MavCmd,
        what: &'static str,
    },
}

pub(super) struct Done {
    pending: Pending,
    result: Result<Option<f32>, String>,
}

pub(super) struct Vehicle {
    pub(super) sysid: u8,
    pub(super) compid: u8,
    pub(super) uid: u64,
    pub(super) refusals: Refusals,
    pub(super) enc: Encoder,
    pub(super) outs: Vec<LaneTx>,
    /// Per endpoint: where to admit a `udpin` peer whose signed frame verified.
    pub(super) admits: Vec<Option<mpsc::Sender<Admission>>>,
    pub(super) tlog: Option<TlogSink>,
    pub(super) counters: Arc<VehicleCounters>,
    pub(super) signer: Option<Signer>,
    pub(super) params: ParamTable,
    pub(super) groups: Vec<Group>,
    /// Per endpoint: its index in `groups`.
    pub(super) group_of: Vec<usize>,
    /// What was last announced: CURRENT_MODE on a mode change, a STATUSTEXT on a
    /// change of the identification verdict.
    pub(super) last_mode: Option<u32>,
    pub(super) last_identification: Option<Identification>,
    pub(super) link_rate: LinkRate,
    pub(super) telemetry: watch::Receiver<Telemetry>,
    pub(super) last_seq: Option<u64>,
    pub(super) requests: mpsc::Sender<Request>,
    pub(super) done_tx: mpsc::Sender<Done>,
    pub(super) request_timeout: Duration,
    pub(super) statustext_id: u16,
    pub(super) lists_served: std::collections::HashMap<(u8, u8), Instant>,
}

/// The shortest interval between two full parameter lists for one requester.
const LIST_EVERY: Duration = Duration::from_secs(1);

/// A request the daemon must answer, and how its answer maps to our bookkeeping.
pub(super) type MakeRequest<T> =
    Box<dyn FnOnce(oneshot::Sender<Result<T, String>>) -> Request + Send>;

impl Vehicle {
    pub(super) async fn run(
        mut self,
        mut inbound: mpsc::Receiver<Inbound>,
        mut done_rx: mpsc::Receiver<Done>,
        mut status: mpsc::Receiver<StatusText>,
        shutdown: impl std::future::Future<Output = ()>,
    ) -> Result<(), MavError> {
        tokio::pin!(shutdown);
        let mut status_open = true;
        // At once: the store says "open" while we run, so a kill is known.
        self.store_signing(false);
        let r = loop {
            let due = self
                .groups
                .iter()
                .filter_map(|g| g.sched.next_due())
                .min()
                .unwrap_or_else(|| Instant::now() + Duration::from_secs(1));
            tokio::select! {
                biased;
                _ = &mut shutdown => break Ok(()),
                Some(d) = done_rx.recv() => self.on_done(d),
                s = status.recv(), if status_open => match s {
                    Some(s) => self.statustext(s.severity, &s.text),
                    None => status_open = false,
                },
                _ = tokio::time::sleep_until(due) => {
                    if !self.emit_due() {
                        // The daemon dropped its telemetry sender: it is gone.
                        break Ok(());
                    }
                    self.store_signing(false);
                }
                f = inbound.recv() => match f {
                    Some(f) => self.on_frame(f),
                    None => break Ok(()),
                },
            }
        };
        self.store_signing(true);
        r
    }

    /// Stores the signing timestamps once a minute, and at exit (`now`).
    fn store_signing(&mut self, now: bool) {
        let Some(s) = self.signer.as_mut() else {
            return;
        };
        let r = if now {
            s.save(true)
        } else {
            s.save_if_due(Instant::now())
        };
        if let Err(e) = r {
            tracing::warn!("cannot store the MAVLink signing timestamp: {e}");
        }
    }

    /// Sends `msg` to every endpoint.
    pub(super) fn send(&mut self, msg: &MavMessage) {
        self.send_to(msg, None);
    }

    /// Sends `msg` to the endpoints of group `only`, or to all.
    fn send_to(&mut self, msg: &MavMessage, only: Option<usize>) {
        let bytes = self.enc.encode(msg, self.signer.as_mut());
        self.send_bytes(bytes, Lane::of(msg), only);
    }

    fn send_bytes(&mut self, bytes: Arc<[u8]>, lane: Lane, only: Option<usize>) {
        inc(&self.counters.tx_frames);
        if let Some(t) = &self.tlog {
            t.record(bytes.clone());
        }
        let push = |out: &LaneTx| {
            if out.try_send(lane, bytes.clone()).is_err() {
                inc(&self.counters.tx_dropped);
            }
        };
        match only {
            Some(g) => self.groups[g]
                .members
                .iter()
                .for_each(|&i| push(&self.outs[i])),
            None => self.outs.iter().for_each(push),
        }
    }

    /// The schedule of the endpoint a request came in on.
    pub(super) fn sched_of(&mut self, from: Requester) -> &mut Scheduler {
        let g = self.group_of.get(from.endpoint).copied().unwrap_or(0);
        &mut self.groups[g].sched
    }

    /// Sends `text`, split into 50-byte STATUSTEXT chunks sharing an id when longer.
    pub(super) fn statustext(&mut self, severity: Severity, text: &str) {
        let severity = match severity {
            Severity::Emergency => MavSeverity::MAV_SEVERITY_EMERGENCY,
            Severity::Alert => MavSeverity::MAV_SEVERITY_ALERT,
            Severity::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
            Severity::Error => MavSeverity::MAV_SEVERITY_ERROR,
            Severity::Warning => MavSeverity::MAV_SEVERITY_WARNING,
            Severity::Notice => MavSeverity::MAV_SEVERITY_NOTICE,
            Severity::Info => MavSeverity::MAV_SEVERITY_INFO,
            Severity::Debug => MavSeverity::MAV_SEVERITY_DEBUG,
        };
        inc(&self.counters.status_texts);
        let chunks = statustext_chunks(text);
        let id = if chunks.len() == 1 {
            0
        } else {
            self.statustext_id = self.statustext_id.wrapping_add(1).max(1);
            self.statustext_id
        };
        for (seq, c) in chunks.iter().enumerate() {
            self.send(&MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: CharArray::from(*c),
                id,
                chunk_seq: seq.min(255) as u8,
            }));
        }
    }

    /// Counts a refusal and explains it, once per `subject` per quiet period. INFO:
    /// shown, not spoken — the outcome is in the PARAM_VALUE / COMMAND_ACK.
    pub(super) fn reject(&mut self, subject: &str, text: &str) {
        self.reject_at(Severity::Info, subject, text);
    }

    pub(super) fn reject_at(&mut self, severity: Severity, subject: &str, text: &str) {
        inc(&self.counters.requests_rejected);
        if self.refusals.should_explain(subject, Instant::now()) {
            self.statustext(severity, text);
        }
    }

    /// PARAM_ERROR for a name or index we do not have: the machine-readable answer
    /// (QGC ignores it; `aero ground` relies on it rather than on texts).
    fn param_error(&mut self, to: Requester, name: &str, index: i16, error: MavParamError) {
        self.send(&MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
            param_index: index,
            target_system: to.sysid,
            target_component: to.compid,
            param_id: CharArray::from(name),
            error,
        }));
    }

    fn for_me(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == self.sysid || target_system == 0)
            && (target_component == self.compid || target_component == 0)
    }

    /// Sends the latest snapshot on every stream that is due. `false` once the daemon
    /// has gone away.
    fn emit_due(&mut self) -> bool {
        if self.telemetry.has_changed().is_err() {
            return false;
        }
        let t = *self.telemetry.borrow_and_update();
        if let Some(last) = self.last_seq
            && t.seq > last
        {
            add(&self.counters.snapshots_superseded, t.seq - last - 1);
        }
        self.last_seq = Some(t.seq);
        self.announce_changes(&t);
        let now = Instant::now();
        for g in 0..self.groups.len() {
            for s in self.groups[g].sched.take_due(now) {
                self.send_stream(s, &t, Some(g));
            }
        }
        true
    }

    /// CURRENT_MODE as soon as the mode changes (the dialect asks for it), and
    /// an INFO text (shown, not spoken) when the identification verdict changes.
    fn announce_changes(&mut self, t: &Telemetry) {
        let mode = streams::custom_mode(t);
        if self.last_mode != Some(mode) {
            self.last_mode = Some(mode);
            self.send(&streams::current_mode());
        }
        if let Some(id) = t.identification
            && self.last_identification.replace(id) != Some(id)
        {
            self.statustext(Severity::Info, &format!("Identification: {}", id.name()));
        }
    }

    /// Sends stream `s` to group `only` (its schedule said so) or to everyone
    /// (a REQUEST_MESSAGE).
    /// While no sample comes ([`Telemetry::stale`]) nothing the samples carry is sent
    /// again as if new: no ATTITUDE, and `STALE` in place of the named values.
    pub(super) fn send_stream(&mut self, s: Stream, t: &Telemetry, only: Option<usize>) {
        match s {
            Stream::Heartbeat => self.send_to(&streams::heartbeat(t), only),
            Stream::Attitude if t.stale => {}
            Stream::Attitude => self.send_to(&streams::attitude(t), only),
            Stream::NamedValues if t.stale => self.send_to(&streams::stale_value(t), only),
            Stream::NamedValues => {
                self.send_to(&streams::tracking(t), only);
                for m in streams::named_values(t) {
                    self.send_to(&m, only);
                }
                for m in streams::motor_currents(t).into_iter().flatten() {
                    self.send_to(&m, only);
                }
                for m in streams::board_values(t).into_iter().flatten() {
                    self.send_to(&m, only);
                }
                if let Some(m) = streams::scaled_imu(t) {
                    self.send_to(&m, only);
                }
            }
            Stream::SystemTime => self.send_to(&streams::system_time(t), only),
            Stream::CurrentMode => self.send_to(&streams::current_mode(), only),
            Stream::SysStatus => {
                let garbage = self
                    .counters
                    .rx_garbage_datagrams
                    .load(std::sync::atomic::Ordering::Relaxed);
                let m = self.link_rate.sys_status(t, garbage);
                self.send_to(&m, only);
            }
        }
    }

    fn on_frame(&mut self, inbound: Inbound) {
        let Inbound {
            frame: raw,
            endpoint,
            from: sender,
        } = inbound;
        if let Some(t) = &self.tlog {
            t.record(Arc::from(frame::raw_bytes(&raw)));
        }
        if (raw.system_id(), raw.component_id()) == (u32::from(self.sysid), self.compid) {
            // Our own frame come back (a loop, or someone reflecting it): it is
            // not a ground station's, and must not admit its sender or enter the
            // signing streams.
            inc(&self.counters.rx_own_id);
            return;
        }
        let sig = frame::signature(&raw, self.signer.as_mut());
        if let Signature::Invalid(why) = sig {
            // A replay or a wrong key: dropped silently, answering would only help
            // an attacker probe.
            inc(&self.counters.rx_bad_signature);
            if why == Refusal::BeforeFloor
                && let Some(addr) = sender
            {
                self.catch_up(endpoint, addr);
            }
            if let Refusal::Ahead(by) = why {
                // Our key, so a ground station of ours whose clock is wrong: its
                // operator needs to know why nothing it sends is taken.
                inc(&self.counters.rx_signing_ahead);
                let s = by / super::signing::TICKS_PER_S;
                self.reject_at(
                    Severity::Warning,
                    "signing-ahead",
                    &format!(
                        "Signed frame refused: stamped {s} s ahead of the vehicle's clock (window {} s)",
                        super::signing::FUTURE_WINDOW.as_secs()
                    ),
                );
            }
            return;
        }
        // With a key, a `udpin` sender is served only once one of its frames has
        // passed both the signature and the replay check (`verify`, just now).
        if sig == Signature::Valid {
            // A frame that moved our now past what is stored: stored before it is
            // acted on, so a kill cannot make it acceptable again.
            self.store_signing(false);
            if let Some(addr) = sender
                && let Some(Some(admit)) = self.admits.get(endpoint)
            {
                let _ = admit.try_send(Admission::Peer(addr));
            }
        }
        let from = Requester {
            sysid: raw.system_id().min(255) as u8,
            compid: raw.component_id(),
            endpoint,
        };
        let must_be_signed = self.signer.is_some() && sig == Signature::Unsigned;
        let Some((_, msg)) = frame::decode(&raw) else {
            inc(&self.counters.rx_unparsed);
            if let Some(u) = frame::unparsed(&raw) {
                self.on_unparsed(from, u, must_be_signed);
            }
            return;
        };
        match msg {
            MavMessage::PARAM_REQUEST_LIST(d)
                if self.for_me(d.target_system, d.target_component) =>
            {
                // One full list per requester per LIST_EVERY: each request costs the
                // whole table in replies, so a repeating client would be an amplifier.
                let now = Instant::now();
                let key = (from.sysid, from.compid);
                if self
                    .lists_served
                    .get(&key)
                    .is_some_and(|t| now.duration_since(*t) < LIST_EVERY)
                {
                    inc(&self.counters.param_lists_limited);
                    return;
                }
                if self.lists_served.len() >= 64 {
                    self.lists_served
                        .retain(|_, t| now.duration_since(*t) < LIST_EVERY);
                }
                self.lists_served.insert(key, now);
                for i in 0..self.params.len() {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_REQUEST_READ(d)
                if self.for_me(d.target_system, d.target_component) =>
            {
                let name = param_name(&d.param_id);
                let index = if d.param_index >= 0 {
                    Some(d.param_index as usize).filter(|&i| i < self.params.len())
                } else {
                    self.params.index_of(&name)
                };
                match index {
                    Some(i) => self.send_param(i),
                    None => {
                        inc(&self.counters.requests_rejected);
                        self.param_error(
                            from,
                            &name,
                            d.param_index,
                            MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
                        );
                    }
                }
            }
            MavMessage::PARAM_SET(d) if self.for_me(d.target_system, d.target_component) => {
                let name = param_name(&d.param_id);
                if must_be_signed {
                    self.unsigned_refused("PARAM_SET");
                    if let Some(i) = self.params.index_of(&name) {
                        self.send_param(i);
                    }
                    return;
                }
                let value = commands::param_value(d.param_value, d.param_type);
                self.on_param_set(from, name, value);
            }
            MavMessage::COMMAND_LONG(d) if self.for_me(d.target_system, d.target_component) => {
                let cmd = commands::Command::from(&d);
                self.on_command_message(from, "COMMAND_LONG", &cmd, must_be_signed);
            }
            MavMessage::COMMAND_INT(d) if self.for_me(d.target_system, d.target_component) => {
                let cmd = commands::Command::from(&d);
                self.on_command_message(from, "COMMAND_INT", &cmd, must_be_signed);
            }
            MavMessage::FILE_TRANSFER_PROTOCOL(d)
                if (d.target_network == 0) && self.for_me(d.target_system, d.target_component) =>
            {
                if let Some(m) = ftp::nak(&d, from) {
                    self.send(&m);
                }
            }
            m => {
                if let Some((ts, tc)) = mission::target(&m)
                    && self.for_me(ts, tc)
                    && let Some(answer) = mission::answer(&m, from)
                {
                    self.send(&answer);
                }
            }
        }
    }

    /// Refused unsigned traffic: counted always, explained once per quiet period
    /// (WARNING: a person has to set up signing on the ground station).
    /// A COMMAND_LONG or COMMAND_INT (`what`) for us: denied unsigned where signing
    /// is required, else obeyed.
    fn on_command_message(
        &mut self,
        from: Requester,
        what: &str,
        cmd: &commands::Command,
        must_be_signed: bool,
    ) {
        if must_be_signed {
            self.unsigned_refused(what);
            self.ack(from, cmd.command, MavResult::MAV_RESULT_DENIED);
        } else {
            self.on_command(from, cmd);
        }
    }

    /// A command or parameter set whose message did not parse (a value outside
    /// the dialect's enums) still gets its one answer, as the dialect asks.
    fn on_unparsed(&mut self, from: Requester, u: frame::Unparsed, must_be_signed: bool) {
        match u {
            frame::Unparsed::Command {
                int,
                command,
                known,
                target_system,
                target_component,
            } => {
                if !self.for_me(target_system, target_component) {
                    return;
                }
                let result = if must_be_signed {
                    self.unsigned_refused(if int { "COMMAND_INT" } else { "COMMAND_LONG" });
                    MavResult::MAV_RESULT_DENIED
                } else if known {
                    // COMMAND_INT with a frame outside MAV_FRAME.
                    self.reject(
                        "COMMAND_INT",
                        &format!("COMMAND_INT {command} refused: frame not in the dialect"),
                    );
                    MavResult::MAV_RESULT_DENIED
                } else {
                    inc(&self.counters.commands_unsupported);
                    MavResult::MAV_RESULT_UNSUPPORTED
                };
                self.ack_raw(from, command, result);
            }
            frame::Unparsed::ParamSet {
                name,
                param_type,
                target_system,
                target_component,
            } => {
                if !self.for_me(target_system, target_component) {
                    return;
                }
                let name = param_name(&CharArray::new(name));
                if must_be_signed {
                    self.unsigned_refused("PARAM_SET");
                    return self.resend_by_name(&name);
                }
                let error = if self.params.index_of(&name).is_some() {
                    MavParamError::MAV_PARAM_ERROR_TYPE_UNSUPPORTED
                } else {
                    MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST
                };
                self.reject(
                    &name,
                    &format!(
                        "PARAM_SET {name} rejected: param_type {param_type} is not a MAV_PARAM_TYPE"
                    ),
                );
                self.param_error(from, &name, -1, error);
            }
        }
    }

    fn unsigned_refused(&mut self, what: &str) {
        inc(&self.counters.rx_unsigned_rejected);
        self.reject_at(
            Severity::Warning,
            "unsigned",
            &format!("{what} rejected: unsigned, signing required"),
        );
    }

    pub(super) fn send_param(&mut self, index: usize) {
        if let Some(m) = self.params.value_msg(index) {
            self.send(&MavMessage::PARAM_VALUE(m));
        }
    }

    fn on_param_set(&mut self, from: Requester, name: String, value: f32) {
        let refused = match self.params.check_set(&name, value) {
            Err(SetCheck::Unknown) => {
                inc(&self.counters.requests_rejected);
                return self.param_error(
                    from,
                    &name,
                    -1,
                    MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
                );
            }
            Err(SetCheck::NotFinite) => format!("PARAM_SET {name} rejected: value is not finite"),
            Err(SetCheck::OutOfRange { min, max }) => {
                format!("PARAM_SET {name}={value} rejected: outside [{min}, {max}]")
            }
            Err(SetCheck::NotInteger) => {
                format!("PARAM_SET {name}={value} rejected: takes whole numbers only")
            }
            Ok(index) => {
                let n = name.clone();
                let make: MakeRequest<f32> = Box::new(move |reply| Request::SetParam {
                    name: n,
                    value,
                    reply,
                });
                match self.forward(
                    make,
                    Pending::Param {
                        index,
                        requested: value,
                    },
                    Some,
                ) {
                    Ok(()) => return,
                    Err(why) => format!("PARAM_SET {name} rejected: {why}"),
                }
            }
        };
        // The outcome is the unchanged value; the text is for the person.
        self.reject(&name, &refused);
        self.resend_by_name(&name);
    }

    fn resend_by_name(&mut self, name: &str) {
        if let Some(i) = self.params.index_of(name) {
            self.send_param(i);
        }
    }

    /// Hands a request to the daemon without waiting; its answer comes back as a
    /// [`Done`] through the event loop.
    pub(super) fn forward<T: Send + 'static>(
        &mut self,
        make: MakeRequest<T>,
        pending: Pending,
        map: fn(T) -> Option<f32>,
    ) -> Result<(), String> {
        let (tx, rx) = oneshot::channel();
        match self.requests.try_send(make(tx)) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => return Err("daemon busy, try again".into()),
            Err(mpsc::error::TrySendError::Closed(_)) => return Err("daemon not running".into()),
        }
        let done = self.done_tx.clone();
        let timeout = self.request_timeout;
        let counters = self.counters.clone();
        tokio::spawn(async move {
            let result = match tokio::time::timeout(timeout, rx).await {
                Ok(Ok(r)) => r.map(map),
                Ok(Err(_)) => Err("daemon dropped the request".to_owned()),
                Err(_) => {
                    inc(&counters.requests_timed_out);
                    Err(format!("daemon did not answer within {timeout:?}"))
                }
            };
            let _ = done.send(Done { pending, result }).await;
        });
        Ok(())
    }

    fn on_done(&mut self, d: Done) {
        match (d.pending, d.result) {
            (Pending::Param { index, requested }, Ok(applied)) => {
                let applied = applied.unwrap_or(requested);
                self.params.set(index, applied);
                if applied != requested {
                    let name = self.params.name(index);
                    self.statustext(
                        Severity::Info,
                        &format!("{name} set to {applied} (requested {requested})"),
                    );
                }
                self.send_param(index);
            }
            (Pending::Param { index, requested }, Err(why)) => {
                let name = self.params.name(index);
                self.reject(
                    &name,
                    &format!("PARAM_SET {name}={requested} rejected: {why}"),
                );
                self.send_param(index);
            }
            (Pending::Command { to, command, .. }, Ok(_)) => {
                self.ack(to, command, MavResult::MAV_RESULT_ACCEPTED);
            }
            (Pending::Command { to, command, what }, Err(why)) => {
                let text = format!("{what}: {why}");
                // Arm refusals are for a person to act on; QGC groups "PreArm: ".
                if what == commands::PREARM {
                    self.reject_at(Severity::Warning, what, &text);
                } else {
                    self.reject(what, &text);
                }
                self.ack(to, command, MavResult::MAV_RESULT_DENIED);
            }
        }
    }

    /// COMMAND_ACK for a command number the dialect's enum lacks.
    fn ack_raw(&mut self, to: Requester, command: u16, result: MavResult) {
        let placeholder = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            result,
            progress: 0,
            result_param2: 0,
            target_system: to.sysid,
            target_component: to.compid,
        });
        // `command` is the payload's first field (u16); `result`, never 0 here,
        // keeps the payload from being cut before it.
        let bytes = self.enc.encode_patched(
            &placeholder,
            |p| p[..2].copy_from_slice(&command.to_le_bytes()),
            self.signer.as_mut(),
        );
        self.send_bytes(bytes, Lane::of(&placeholder), None);
    }

    pub(super) fn ack(&mut self, to: Requester, command: MavCmd, result: MavResult) {
        self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: to.sysid,
            target_component: to.compid,
        }));
    }
}

/// `text` in STATUSTEXT chunks of at most 50 bytes, cut on character boundaries.
/// A text split into chunks ends with one shorter than 50 bytes; when its length is
/// a multiple of 50 that is an empty one (QGC waits a second for it otherwise).
fn statustext_chunks(text: &str) -> Vec<&str> {
    let mut chunks: Vec<&str> = Vec::new();
    let mut rest = text;
    while rest.len() > 50 {
        let mut cut = 50;
        while !rest.is_char_boundary(cut) {
            cut -= 1;
        }
        chunks.push(&rest[..cut]);
        rest = &rest[cut..];
    }
    chunks.push(rest);
    if chunks.len() > 1 && rest.len() == 50 {
        chunks.push("");
    }
    chunks
}

#[cfg(test)]
mod tests {
    use super::statustext_chunks;

    #[test]
    fn chunked_texts_end_with_a_short_chunk() {
        assert_eq!(statustext_chunks("short"), ["short"]);
        let fifty = "x".repeat(50);
        assert_eq!(statustext_chunks(&fifty), [fifty.as_str()]);
        let hundred = "y".repeat(100);
        assert_eq!(
            statustext_chunks(&hundred),
            [&hundred[..50], &hundred[50..], ""]
        );
        let long = "z".repeat(120);
        let c = statustext_chunks(&long);
        assert_eq!(c.len(), 3);
        assert_eq!(c[2].len(), 20);
    }
}
