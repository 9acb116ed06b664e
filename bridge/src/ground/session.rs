//! One ground-station connection to one vehicle, with a deadline.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::dialects::common::{
    HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
};
use mavlink::{AsyncConnection, AsyncMavConnection, MAVLinkMessageRaw, MavHeader, SigningConfig};
use tokio::task::JoinHandle;
use tokio::time::Instant;

use super::{GroundConfig, GroundError};
use crate::mav::frame::Encoder;
use crate::mav::signing::Signer;

/// What we send goes through the vehicle's encoder and signer: one signing
/// implementation, with its stored timestamp (the `mavlink` crate's signer starts
/// from the clock every run and keeps nothing).
struct Outgoing {
    enc: Encoder,
    signer: Option<Signer>,
}

impl Outgoing {
    fn encode(&mut self, msg: &MavMessage) -> MAVLinkMessageRaw {
        let raw = self.enc.encode_raw(msg, self.signer.as_mut());
        if let Some(s) = self.signer.as_mut()
            && let Err(e) = s.save_if_due(Instant::now())
        {
            tracing::warn!("cannot store the MAVLink signing timestamp: {e}");
        }
        MAVLinkMessageRaw::V2(raw)
    }
}

async fn send_with(
    conn: &AsyncConnection<MavMessage>,
    out: &Mutex<Outgoing>,
    msg: &MavMessage,
) -> Result<usize, mavlink::error::MessageWriteError> {
    let raw = out.lock().unwrap_or_else(|e| e.into_inner()).encode(msg);
    conn.send_raw(&raw).await
}

/// How often the ground station says it is there. A vehicle on `udpin:` learns
/// where to send only from frames it receives, so a silent ground station on
/// `udpout:` would never hear it; vehicles also time out ground stations (MAVLink's
/// heartbeat rule is 1 Hz).
const GCS_HEARTBEAT: Duration = Duration::from_secs(1);

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        // Spelled out: the generated bitflags' Default is their first flag.
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A connection the vehicle ended (TCP: `aero run` stopped) apart from other
/// failures, each in words rather than the crate's debug form.
fn io_error(e: std::io::Error) -> GroundError {
    use std::io::ErrorKind::*;
    match e.kind() {
        UnexpectedEof | ConnectionReset | ConnectionAborted | BrokenPipe => GroundError::Closed,
        _ => GroundError::Io(e),
    }
}

fn read_error(e: mavlink::error::MessageReadError) -> GroundError {
    match e {
        mavlink::error::MessageReadError::Io(io) => io_error(io),
        mavlink::error::MessageReadError::Parse(p) => GroundError::Link(p.to_string()),
    }
}

pub(super) struct Session {
    conn: Arc<AsyncConnection<MavMessage>>,
    out: Arc<Mutex<Outgoing>>,
    heartbeat: JoinHandle<()>,
    target: (u8, u8),
    deadline: Instant,
    timeout: Duration,
    last_heard: Mutex<Instant>,
    first_heartbeat: HEARTBEAT_DATA,
    sequence: Mutex<SequenceWatch>,
}

/// Two vehicles on one system id, told from their frames' sequence numbers: one
/// sender's only go forward (by one, or a few over a lossy link); two senders'
/// interleave, so they often go back.
#[derive(Debug, Default)]
pub(super) struct SequenceWatch {
    last: Option<u8>,
    backwards: u32,
    warned: bool,
}

/// Steps back before the warning (a reordered datagram now and then is not two vehicles).
const BACKWARDS_TO_WARN: u32 = 8;

impl SequenceWatch {
    /// Takes the next frame's sequence number; `true` once, when it is clear that
    /// two senders share the id.
    pub(super) fn push(&mut self, seq: u8) -> bool {
        if let Some(last) = self.last.replace(seq) {
            let step = seq.wrapping_sub(last);
            if step == 0 || step >= 128 {
                self.backwards += 1;
            }
        }
        if self.backwards >= BACKWARDS_TO_WARN && !self.warned {
            self.warned = true;
            return true;
        }
        false
    }

    pub(super) fn mixed(&self) -> bool {
        self.warned
    }
}

impl Session {
    /// Connects and waits for the vehicle's first HEARTBEAT.
    pub(super) async fn open(cfg: &GroundConfig) -> Result<Self, GroundError> {
        let deadline = Instant::now() + cfg.timeout;
        // A port just freed can be held for a moment by someone else (another
        // program probing for a free port picks the one we let go between two
        // commands): a bind that finds it in use is tried again until a second
        // has passed, then refused with the cause.
        let retry_until = Instant::now() + Duration::from_secs(1);
        let mut conn = loop {
            match mavlink::connect_async::<MavMessage>(&cfg.connect).await {
                Ok(c) => break c,
                Err(e)
                    if e.kind() == std::io::ErrorKind::AddrInUse
                        && Instant::now() < retry_until.min(deadline) =>
                {
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                Err(e) => {
                    return Err(GroundError::Connect {
                        connect: cfg.connect.clone(),
                        source: e,
                    });
                }
            }
        };
        conn.set_allow_recv_any_version(true);
        let signer = match cfg.signing_key {
            Some(key) => {
                // The crate checks what comes in (signature, replay); we sign.
                conn.setup_signing(Some(SigningConfig::new(key, 1, false, false)));
                let opts = crate::mav::signing::SignerOptions {
                    link_id: 1,
                    resync: cfg.signing_resync,
                    ..Default::default()
                };
                let s = Signer::open(key, cfg.signing_store.clone(), opts)
                    .map_err(|e| GroundError::Link(e.to_string()))?;
                Some(s)
            }
            None => None,
        };
        let out = Arc::new(Mutex::new(Outgoing {
            enc: Encoder::new(cfg.sysid, cfg.compid),
            signer,
        }));
        let conn = Arc::new(conn);
        // The first tick is immediate: the vehicle hears us as the session opens.
        // Weak: closing the session must close its socket at once (the next
        // session may bind the same port), not when the aborted task is reaped.
        let heartbeat = tokio::spawn({
            let conn = Arc::downgrade(&conn);
            let out = out.clone();
            async move {
                let mut tick = tokio::time::interval(GCS_HEARTBEAT);
                loop {
                    tick.tick().await;
                    let Some(conn) = conn.upgrade() else { return };
                    // A link error here shows up on the receive side as well.
                    let _ = send_with(&conn, &out, &gcs_heartbeat()).await;
                }
            }
        });
        let mut s = Self {
            conn,
            out,
            heartbeat,
            target: (0, 0),
            deadline,
            timeout: cfg.timeout,
            last_heard: Mutex::new(Instant::now()),
            first_heartbeat: HEARTBEAT_DATA::default(),
            sequence: Mutex::new(SequenceWatch::default()),
        };
        loop {
            let (h, m) = s
                .recv_raw_deadline(deadline)
                .await?
                .ok_or(GroundError::Timeout(cfg.timeout))?;
            let MavMessage::HEARTBEAT(hb) = m else {
                continue;
            };
            let sysid = h.system_id.min(255) as u8;
            if hb.mavtype == MavType::MAV_TYPE_GCS || sysid == cfg.sysid {
                continue;
            }
            if cfg.target_system.is_some_and(|t| t != sysid) {
                continue;
            }
            s.target = (sysid, h.component_id);
            s.first_heartbeat = hb;
            *s.last_heard.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
            return Ok(s);
        }
    }

    /// The heartbeat that opened the session (a view starts from it).
    pub(super) fn first_heartbeat(&self) -> &HEARTBEAT_DATA {
        &self.first_heartbeat
    }

    pub(super) fn target(&self) -> (u8, u8) {
        self.target
    }

    pub(super) fn last_heard(&self) -> Instant {
        *self.last_heard.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub(super) async fn send(&self, msg: &MavMessage) -> Result<(), GroundError> {
        send_with(&self.conn, &self.out, msg)
            .await
            .map(|_| ())
            .map_err(|e| match e {
                mavlink::error::MessageWriteError::Io(io) => io_error(io),
                other => GroundError::Link(other.to_string()),
            })
    }

    async fn recv_raw_deadline(
        &self,
        until: Instant,
    ) -> Result<Option<(MavHeader, MavMessage)>, GroundError> {
        match tokio::time::timeout_at(until, self.conn.recv()).await {
            Err(_) => Ok(None),
            Ok(Ok((h, m))) => {
                if self.target != (0, 0)
                    && h.system_id == u32::from(self.target.0)
                    && h.component_id == self.target.1
                    && self
                        .sequence
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push(h.sequence)
                {
                    tracing::warn!(
                        "two vehicles are sending as system {} (their frames' sequence numbers \
                         interleave): what is shown mixes them; give one another id \
                         (`aero run --sysid N`)",
                        self.target.0
                    );
                }
                Ok(Some((h, m)))
            }
            Ok(Err(e)) => Err(read_error(e)),
        }
    }

    /// Whether two vehicles were heard on the target's system id.
    pub(super) fn mixed(&self) -> bool {
        self.sequence
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .mixed()
    }

    /// The next message from the vehicle before `until`; `Err(Timeout)` once the
    /// operation's deadline has passed.
    pub(super) async fn recv_until(
        &self,
        until: Instant,
    ) -> Result<Option<MavMessage>, GroundError> {
        if Instant::now() >= self.deadline {
            return Err(GroundError::Timeout(self.timeout));
        }
        match self.recv_any_until(until.min(self.deadline)).await? {
            None if Instant::now() >= self.deadline => Err(GroundError::Timeout(self.timeout)),
            got => Ok(got),
        }
    }

    /// Sends `ask()` now and again every `every` (a lost frame is asked again, as
    /// QGC does) until `answer` makes an outcome of a message from the vehicle;
    /// `Err(Timeout)` once the operation's deadline has passed.
    pub(super) async fn ask_until<T>(
        &self,
        every: Duration,
        mut ask: impl FnMut() -> MavMessage,
        mut answer: impl FnMut(MavMessage) -> Option<Result<T, GroundError>>,
    ) -> Result<T, GroundError> {
        let mut next_try = Instant::now();
        loop {
            if Instant::now() >= next_try {
                self.send(&ask()).await?;
                next_try = Instant::now() + every;
            }
            if let Some(outcome) = self.recv_until(next_try).await?.and_then(&mut answer) {
                return outcome;
            }
        }
    }

    /// Like [`Self::recv_until`] without the operation deadline (for `watch`).
    pub(super) async fn recv_any_until(
        &self,
        until: Instant,
    ) -> Result<Option<MavMessage>, GroundError> {
        loop {
            match self.recv_raw_deadline(until).await? {
                None => return Ok(None),
                Some((h, m)) if h.system_id == u32::from(self.target.0) => {
                    *self.last_heard.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
                    return Ok(Some(m));
                }
                Some(_) => {}
            }
        }
    }

    /// Raw frames (as they came off the wire) until `until`, for `record`.
    pub(super) async fn recv_raw_until(
        &self,
        until: Instant,
    ) -> Result<Option<Vec<u8>>, GroundError> {
        match tokio::time::timeout_at(until, self.conn.recv_raw()).await {
            Err(_) => Ok(None),
            Ok(Ok(raw)) => Ok(Some(match &raw {
                MAVLinkMessageRaw::V1(m) => m.raw_bytes().to_vec(),
                MAVLinkMessageRaw::V2(m) => m.raw_bytes().to_vec(),
            })),
            Ok(Err(e)) => Err(read_error(e)),
        }
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        self.heartbeat.abort();
        // At exit: the next run starts after every timestamp this one used.
        let mut out = self.out.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(s) = out.signer.as_mut()
            && let Err(e) = s.save(true)
        {
            tracing::warn!("cannot store the MAVLink signing timestamp: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaved_sequences_are_two_vehicles_and_loss_is_not() {
        let mut one = SequenceWatch::default();
        // One sender over a lossy link, wrapping at 255.
        for s in (0..2000u32).filter(|i| i % 7 != 3).map(|i| (i % 256) as u8) {
            assert!(!one.push(s));
        }
        assert!(!one.mixed());
        let mut two = SequenceWatch::default();
        let said: u32 = (0..40u8)
            .flat_map(|i| [i, 200u8.wrapping_add(i)])
            .map(|s| u32::from(two.push(s)))
            .sum();
        assert_eq!(said, 1, "said once");
        assert!(two.mixed());
    }
}
