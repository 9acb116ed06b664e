//! Two queues per endpoint: replies ahead of streams.
//!
//! On a slow link (a 57600-baud radio carries ≈ 5.7 KB/s) the streams alone can
//! fill the link, and one FIFO would put a COMMAND_ACK or PARAM_VALUE seconds
//! behind telemetry — past QGC's 1 s / 3 s timeouts, so it resends and loops.
//! Every endpoint task takes the reply lane first; streams get what is left.

use std::sync::Arc;

use mavlink::dialects::common::MavMessage;
use tokio::sync::mpsc;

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
}

impl LaneRx {
    /// The next frame, replies first; `None` once both lanes are closed.
    /// Cancel-safe (both receives are).
    pub(crate) async fn recv(&mut self) -> Option<(Lane, Arc<[u8]>)> {
        tokio::select! {
            biased;
            Some(f) = self.reply.recv() => Some((Lane::Reply, f)),
            Some(f) = self.stream.recv() => Some((Lane::Stream, f)),
            else => None,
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
