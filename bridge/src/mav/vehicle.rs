//! The vehicle task: one event loop that owns the parameter table, the stream
//! schedule and the encoder, and never waits on the daemon or the network.

use std::sync::Arc;
use std::time::Duration;

use mavlink::SigningData;
use mavlink::dialects::common::*;
use mavlink::types::CharArray;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;

use super::counters::{VehicleCounters, add, inc};
use super::frame::{self, Encoder, Signature};
use super::params::{ParamTable, SetCheck, param_name};
use super::streams::{self, LinkRate, Scheduler, Stream};
use super::telemetry::{Severity, StatusText, Telemetry};
use super::tlog::TlogSink;
use super::transport::Inbound;
use super::{MavError, Request};

/// Who asked, so the answer can be addressed.
#[derive(Debug, Clone, Copy)]
pub(super) struct Requester {
    pub(super) sysid: u8,
    pub(super) compid: u8,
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
    pub(super) enc: Encoder,
    pub(super) outs: Vec<mpsc::Sender<Arc<[u8]>>>,
    pub(super) tlog: Option<TlogSink>,
    pub(super) counters: Arc<VehicleCounters>,
    pub(super) signing: Option<Arc<SigningData>>,
    pub(super) params: ParamTable,
    pub(super) sched: Scheduler,
    pub(super) link_rate: LinkRate,
    pub(super) telemetry: watch::Receiver<Telemetry>,
    pub(super) last_seq: Option<u64>,
    pub(super) requests: mpsc::Sender<Request>,
    pub(super) done_tx: mpsc::Sender<Done>,
    pub(super) request_timeout: Duration,
    pub(super) statustext_id: u16,
    pub(super) last_unsigned_notice: Option<Instant>,
}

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
        loop {
            let due = self
                .sched
                .next_due()
                .unwrap_or_else(|| Instant::now() + Duration::from_secs(1));
            tokio::select! {
                biased;
                _ = &mut shutdown => return Ok(()),
                Some(d) = done_rx.recv() => self.on_done(d),
                s = status.recv(), if status_open => match s {
                    Some(s) => self.statustext(s.severity, &s.text),
                    None => status_open = false,
                },
                _ = tokio::time::sleep_until(due) => {
                    if !self.emit_due() {
                        // The daemon dropped its telemetry sender: it is gone.
                        return Ok(());
                    }
                }
                f = inbound.recv() => match f {
                    Some(f) => self.on_frame(f),
                    None => return Ok(()),
                },
            }
        }
    }

    pub(super) fn send(&mut self, msg: &MavMessage) {
        let bytes = self.enc.encode(msg);
        inc(&self.counters.tx_frames);
        if let Some(t) = &self.tlog {
            t.record(bytes.clone());
        }
        for out in &self.outs {
            if out.try_send(bytes.clone()).is_err() {
                inc(&self.counters.tx_dropped);
            }
        }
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

    pub(super) fn reject(&mut self, text: &str) {
        inc(&self.counters.requests_rejected);
        self.statustext(Severity::Warning, text);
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
        for s in self.sched.take_due(Instant::now()) {
            self.send_stream(s, &t);
        }
        true
    }

    pub(super) fn send_stream(&mut self, s: Stream, t: &Telemetry) {
        match s {
            Stream::Heartbeat => self.send(&streams::heartbeat(t)),
            Stream::Attitude => self.send(&streams::attitude(t)),
            Stream::NamedValues => {
                for m in streams::named_values(t) {
                    self.send(&m);
                }
            }
            Stream::SysStatus => {
                let garbage = self
                    .counters
                    .rx_garbage_datagrams
                    .load(std::sync::atomic::Ordering::Relaxed);
                let m = self.link_rate.sys_status(t, garbage);
                self.send(&m);
            }
        }
    }

    fn on_frame(&mut self, inbound: Inbound) {
        let raw = inbound.frame;
        if let Some(t) = &self.tlog {
            t.record(Arc::from(frame::raw_bytes(&raw)));
        }
        let sig = frame::signature(&raw, self.signing.as_deref());
        if sig == Signature::Invalid {
            // Could be a replay or a wrong key: drop silently, answering would only
            // help an attacker probe.
            inc(&self.counters.rx_bad_signature);
            return;
        }
        let Some((header, msg)) = frame::decode(&raw) else {
            inc(&self.counters.rx_unparsed);
            return;
        };
        let from = Requester {
            sysid: header.system_id.min(255) as u8,
            compid: header.component_id,
        };
        let must_be_signed = self.signing.is_some() && sig == Signature::Unsigned;
        match msg {
            MavMessage::PARAM_REQUEST_LIST(d)
                if self.for_me(d.target_system, d.target_component) =>
            {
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
                    None if d.param_index >= 0 => self.reject(&format!(
                        "PARAM_REQUEST_READ: no parameter index {}",
                        d.param_index
                    )),
                    None => self.reject(&format!("PARAM_REQUEST_READ: unknown parameter '{name}'")),
                }
            }
            MavMessage::PARAM_SET(d) if self.for_me(d.target_system, d.target_component) => {
                let name = param_name(&d.param_id);
                if must_be_signed {
                    inc(&self.counters.rx_unsigned_rejected);
                    self.unsigned_notice("PARAM_SET");
                    if let Some(i) = self.params.index_of(&name) {
                        self.send_param(i);
                    }
                    return;
                }
                self.on_param_set(name, d.param_value);
            }
            MavMessage::COMMAND_LONG(d) if self.for_me(d.target_system, d.target_component) => {
                if must_be_signed {
                    inc(&self.counters.rx_unsigned_rejected);
                    self.unsigned_notice("COMMAND_LONG");
                    self.ack(from, d.command, MavResult::MAV_RESULT_DENIED);
                    return;
                }
                self.on_command(from, &d);
            }
            MavMessage::COMMAND_INT(d) if self.for_me(d.target_system, d.target_component) => {
                if must_be_signed {
                    inc(&self.counters.rx_unsigned_rejected);
                    self.unsigned_notice("COMMAND_INT");
                    self.ack(from, d.command, MavResult::MAV_RESULT_DENIED);
                    return;
                }
                // Everything we do is a COMMAND_LONG; say so, so the GCS retries as one.
                self.ack(from, d.command, MavResult::MAV_RESULT_COMMAND_LONG_ONLY);
            }
            _ => {}
        }
    }

    /// STATUSTEXT for refused unsigned traffic, at most once a second so that an
    /// unsigned flood cannot turn us into an amplifier.
    fn unsigned_notice(&mut self, what: &str) {
        inc(&self.counters.requests_rejected);
        let now = Instant::now();
        if self
            .last_unsigned_notice
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(1))
        {
            return;
        }
        self.last_unsigned_notice = Some(now);
        self.statustext(
            Severity::Warning,
            &format!("{what} rejected: unsigned, signing required"),
        );
    }

    pub(super) fn send_param(&mut self, index: usize) {
        if let Some(m) = self.params.value_msg(index) {
            self.send(&MavMessage::PARAM_VALUE(m));
        }
    }

    fn on_param_set(&mut self, name: String, value: f32) {
        match self.params.check_set(&name, value) {
            Err(SetCheck::Unknown) => {
                self.reject(&format!("PARAM_SET rejected: unknown parameter '{name}'"));
            }
            Err(SetCheck::NotFinite) => {
                self.reject(&format!("PARAM_SET {name} rejected: value is not finite"));
                self.resend_by_name(&name);
            }
            Err(SetCheck::OutOfRange { min, max }) => {
                self.reject(&format!(
                    "PARAM_SET {name}={value} rejected: outside [{min}, {max}]"
                ));
                self.resend_by_name(&name);
            }
            Ok(index) => {
                let n = name.clone();
                let make: MakeRequest<f32> = Box::new(move |reply| Request::SetParam {
                    name: n,
                    value,
                    reply,
                });
                if let Err(why) = self.forward(
                    make,
                    Pending::Param {
                        index,
                        requested: value,
                    },
                    Some,
                ) {
                    self.reject(&format!("PARAM_SET {name} rejected: {why}"));
                    self.send_param(index);
                }
            }
        }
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
                    let name = self
                        .params
                        .get(index)
                        .map(|p| p.name.clone())
                        .unwrap_or_default();
                    self.statustext(
                        Severity::Info,
                        &format!("{name} set to {applied} (requested {requested})"),
                    );
                }
                self.send_param(index);
            }
            (Pending::Param { index, requested }, Err(why)) => {
                let name = self
                    .params
                    .get(index)
                    .map(|p| p.name.clone())
                    .unwrap_or_default();
                self.reject(&format!("PARAM_SET {name}={requested} rejected: {why}"));
                self.send_param(index);
            }
            (Pending::Command { to, command, .. }, Ok(_)) => {
                self.ack(to, command, MavResult::MAV_RESULT_ACCEPTED);
            }
            (Pending::Command { to, command, what }, Err(why)) => {
                self.reject(&format!("{what} denied: {why}"));
                self.ack(to, command, MavResult::MAV_RESULT_DENIED);
            }
        }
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
