//! Two queues per endpoint: replies ahead of streams.
//!
//! On a slow link (a 57600-baud radio carries ≈ 5.7 KB/s) the streams alone can
//! fill the link, and one FIFO would put a COMMAND_ACK or PARAM_VALUE seconds
//! behind telemetry — past QGC's 1 s / 3 s timeouts, so it resends and loops.
//! Every endpoint task takes the reply lane first; streams get what is left.

use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::counters::{VehicleCounters, inc};

/// Serial endpoints at or below this baud rate are radios: their streams are held
/// to [`Budget::radio`].
pub const RADIO_MAX_BAUD: u32 = 115_200;
/// The share of a radio's bytes streams may take; the rest is for replies (a full
/// parameter list, acks) and signing's 13 bytes a frame.
const RADIO_STREAM_SHARE: f64 = 0.5;

/// Replies queued per endpoint before new ones are dropped (they are few).
const REPLY_QUEUE: usize = 64;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Lane {
    /// Answers, texts, heartbeats: what a client waits for.
    Reply,
    /// Periodic telemetry: superseded by the next one anyway.
    Stream,
}

impl Lane {
    pub(crate) fn of(msg: &MavMessage) -> Self {
        match msg {
            MavMessage::ATTITUDE(_)
            | MavMessage::NAMED_VALUE_FLOAT(_)
            | MavMessage::NAV_CONTROLLER_OUTPUT(_)
            | MavMessage::SYS_STATUS(_)
            | MavMessage::SYSTEM_TIME(_) => Self::Stream,
            _ => Self::Reply,
        }
    }
}

#[derive(Clone)]
pub(crate) struct LaneTx {
    reply: mpsc::Sender<Arc<[u8]>>,
    stream: mpsc::Sender<Arc<[u8]>>,
}

pub(crate) struct LaneRx {
    reply: mpsc::Receiver<Arc<[u8]>>,
    stream: mpsc::Receiver<Arc<[u8]>>,
    budget: Option<(Budget, Arc<VehicleCounters>)>,
}

/// A byte budget for streams (a token bucket): frames beyond it are not sent —
/// they would only be superseded by the next one after queueing behind it.
#[derive(Debug, Clone)]
pub(crate) struct Budget {
    bytes_per_s: f64,
    burst: f64,
    tokens: f64,
    last: Option<Instant>,
}

impl Budget {
    pub(crate) fn new(bytes_per_s: f64, burst: Duration) -> Self {
        let burst = bytes_per_s * burst.as_secs_f64();
        Self {
            bytes_per_s,
            burst,
            tokens: burst,
            last: None,
        }
    }

    /// The `radio` profile of a serial link at `baud` (8N1: 10 bits a byte).
    pub(crate) fn radio(baud: u32) -> Self {
        Self::new(
            f64::from(baud) / 10.0 * RADIO_STREAM_SHARE,
            Duration::from_millis(250),
        )
    }

    pub(crate) fn admit(&mut self, len: usize, now: Instant) -> bool {
        if let Some(last) = self.last {
            let dt = now.saturating_duration_since(last).as_secs_f64();
            self.tokens = (self.tokens + dt * self.bytes_per_s).min(self.burst);
        }
        self.last = Some(now);
        if self.tokens >= len as f64 {
            self.tokens -= len as f64;
            true
        } else {
            false
        }
    }
}

/// The two lanes of one endpoint (or TCP client); `stream_queue` frames of streams.
pub(crate) fn lanes(stream_queue: usize) -> (LaneTx, LaneRx) {
    let (rt, rr) = mpsc::channel(REPLY_QUEUE);
    let (st, sr) = mpsc::channel(stream_queue);
    (
        LaneTx {
            reply: rt,
            stream: st,
        },
        LaneRx {
            reply: rr,
            stream: sr,
            budget: None,
        },
    )
}

impl LaneTx {
    /// Never waits: a full lane drops the frame (`Err(false)`), a closed one is
    /// `Err(true)`.
    pub(crate) fn try_send(&self, lane: Lane, f: Arc<[u8]>) -> Result<(), bool> {
        let q = match lane {
            Lane::Reply => &self.reply,
            Lane::Stream => &self.stream,
        };
        q.try_send(f)
            .map_err(|e| matches!(e, mpsc::error::TrySendError::Closed(_)))
    }

    /// The receiving end (a TCP client's task) is gone.
    pub(crate) fn is_closed(&self) -> bool {
        self.reply.is_closed()
    }
}

impl LaneRx {
    /// Holds streams to `budget`; frames over it are counted in `tx_thinned`.
    pub(crate) fn with_budget(mut self, budget: Budget, counters: Arc<VehicleCounters>) -> Self {
        self.budget = Some((budget, counters));
        self
    }

    /// The next frame, replies first; `None` once both lanes are closed.
    /// Cancel-safe (both receives are, and a thinned frame is gone either way).
    pub(crate) async fn recv(&mut self) -> Option<(Lane, Arc<[u8]>)> {
        loop {
            let got = tokio::select! {
                biased;
                Some(f) = self.reply.recv() => (Lane::Reply, f),
                Some(f) = self.stream.recv() => (Lane::Stream, f),
                else => return None,
            };
            if got.0 == Lane::Stream
                && let Some((b, counters)) = &mut self.budget
                && !b.admit(got.1.len(), Instant::now())
            {
                inc(&counters.tx_thinned);
                continue;
            }
            return Some(got);
        }
    }

    pub(crate) fn is_closed(&self) -> bool {
        self.reply.is_closed() && self.stream.is_closed()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{ATTITUDE_DATA, COMMAND_ACK_DATA};

    #[tokio::test]
    async fn replies_overtake_queued_streams() {
        let (tx, mut rx) = lanes(8);
        for i in 0..5u8 {
            tx.try_send(Lane::Stream, Arc::from(vec![i])).unwrap();
        }
        tx.try_send(Lane::Reply, Arc::from(vec![99u8])).unwrap();
        assert_eq!(
            rx.recv().await.map(|(l, f)| (l, f[0])),
            Some((Lane::Reply, 99))
        );
        assert_eq!(
            rx.recv().await.map(|(l, f)| (l, f[0])),
            Some((Lane::Stream, 0))
        );
        // A full stream lane (4 left + 4 = 8) drops streams, never replies.
        for i in 0..4u8 {
            tx.try_send(Lane::Stream, Arc::from(vec![i])).unwrap();
        }
        assert_eq!(tx.try_send(Lane::Stream, Arc::from(vec![0u8])), Err(false));
        assert!(tx.try_send(Lane::Reply, Arc::from(vec![1u8])).is_ok());
        drop(tx);
        let mut n = 0;
        while rx.recv().await.is_some() {
            n += 1;
        }
        assert_eq!(n, 9, "everything queued is still delivered after close");
        assert!(rx.is_closed());
    }

    #[test]
    fn radio_budget_holds_the_byte_rate() {
        // 57600 baud: 2880 B/s for streams, 720 B of burst.
        let mut b = Budget::radio(57_600);
        let t0 = Instant::now();
        let mut sent = 0usize;
        // Ten seconds of 50 Hz × 40-byte ATTITUDE plus 80 Hz × 30-byte named values.
        for ms in 0..10_000u64 {
            let now = t0 + Duration::from_millis(ms);
            if ms % 20 == 0 && b.admit(40, now) {
                sent += 40;
            }
            if ms % 12 == 0 && b.admit(30, now) {
                sent += 30;
            }
        }
        // Offered ≈ 4.5 KB/s; admitted within the budget (plus the first burst).
        assert!(sent <= 2880 * 10 + 720, "{sent} B in 10 s");
        assert!(sent >= 2880 * 9, "{sent} B in 10 s: the budget is used");
    }

    #[test]
    fn answers_are_replies_telemetry_is_stream() {
        assert_eq!(
            Lane::of(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA::default())),
            Lane::Reply
        );
        assert_eq!(
            Lane::of(&MavMessage::ATTITUDE(ATTITUDE_DATA::default())),
            Lane::Stream
        );
    }
}
