//! Fault injection as a transport around a transport: a [`FaultPlan`] decides the fate
//! of each unit (pass, drop, damage), and [`Faulty`] carries it out on the real units,
//! so a flipped bit reaches the receiver's CRC on every medium that has one.
//!
//! On a byte stream, faults act on whole frames: what was read is cut at frame
//! delimiters first, so that the decisions (and a seeded plan's draws) do not depend
//! on how the reads happened to chunk the stream.

use std::fmt;

use crate::rig::proto::serial::DELIMITER;

use super::LinkError;
use super::counters::{Counter, LinkStats};
use super::transport::{Damage, Transport, TransportKind};

/// What happens to one unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    /// Goes through as it is.
    Pass,
    /// Never arrives.
    Drop,
    /// Arrives with one bit flipped; `pick` chooses which (see [`flip_bit_in_frame`]).
    Damage(u32),
}

/// Decides the fate of each unit, in the order the units pass. A plan that draws from a
/// seeded generator makes the same decisions for the same traffic.
pub trait FaultPlan: Send + fmt::Debug {
    /// The fate of the next unit to send.
    fn on_send(&mut self) -> Fate;
    /// The fate of the next unit received.
    fn on_recv(&mut self) -> Fate;
}

/// A transport that applies a [`FaultPlan`] (none: it only passes units on).
pub(crate) struct Faulty<T: Transport> {
    inner: T,
    plan: Option<Box<dyn FaultPlan>>,
    /// The fate of the next unit sent, chosen by the caller (over the plan's).
    next_send: Option<Fate>,
    stats: LinkStats,
    /// Received but not yet handed up (a stream's bytes up to a frame's end).
    pending: Option<T::Unit>,
    scratch: T::Unit,
}

impl<T: Transport> fmt::Debug for Faulty<T>
where
    T: fmt::Debug,
{
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Faulty")
            .field("inner", &self.inner)
            .field("plan", &self.plan)
            .finish_non_exhaustive()
    }
}

/// A unit that [`Faulty`] can take apart into frames.
pub(crate) trait FaultUnit: Damage + Default + Send {
    /// Moves the next whole frame of `pending` into `out` (on a datagram medium, a
    /// frame cut off at the datagram's end goes too); false if there is none yet.
    fn next_frame(pending: &mut Option<Self>, out: &mut Self, stream: bool) -> bool;
    /// Adds what `more` holds to `pending`.
    fn append(pending: &mut Option<Self>, more: &mut Self);
}

impl<T: Transport> Faulty<T> {
    pub(crate) fn new(inner: T, stats: LinkStats) -> Self {
        Faulty {
            inner,
            plan: None,
            next_send: None,
            stats,
            pending: None,
            scratch: T::Unit::default(),
        }
    }

    pub(crate) fn set_plan(&mut self, plan: Option<Box<dyn FaultPlan>>) {
        self.plan = plan;
    }

    /// Decides the fate of the next unit sent (a message of several units: its first).
    pub(crate) fn set_next_send(&mut self, fate: Fate) {
        self.next_send = Some(fate);
    }
}

impl<T> Transport for Faulty<T>
where
    T: Transport,
    T::Unit: FaultUnit,
{
    type Unit = T::Unit;

    async fn recv(&mut self, unit: &mut T::Unit) -> Result<(), LinkError> {
        if self.plan.is_none() && self.pending.is_none() {
            return self.inner.recv(unit).await;
        }
        let stream = self.inner.kind().is_stream();
        loop {
            while FaultUnit::next_frame(&mut self.pending, unit, stream) {
                let fate = self.plan.as_mut().map_or(Fate::Pass, |p| p.on_recv());
                match fate {
                    Fate::Pass => return Ok(()),
                    Fate::Drop => self.stats.bump(Counter::fault_rx_dropped),
                    Fate::Damage(pick) => {
                        self.stats.bump(Counter::fault_rx_damaged);
                        if unit.damage(pick) {
                            return Ok(());
                        }
                        self.stats.bump(Counter::fault_rx_dropped);
                    }
                }
            }
            // The only await; what it takes lands in `scratch`, then `pending`.
            self.inner.recv(&mut self.scratch).await?;
            FaultUnit::append(&mut self.pending, &mut self.scratch);
        }
    }

    async fn send(&mut self, unit: &mut T::Unit) -> Result<(), LinkError> {
        let fate = match self.next_send.take() {
            Some(fate) => fate,
            None => self.plan.as_mut().map_or(Fate::Pass, |p| p.on_send()),
        };
        match fate {
            Fate::Pass => self.inner.send(unit).await,
            Fate::Drop => {
                self.stats.bump(Counter::fault_tx_dropped);
                Ok(())
            }
            Fate::Damage(pick) => {
                self.stats.bump(Counter::fault_tx_damaged);
                if unit.damage(pick) {
                    self.inner.send(unit).await
                } else {
                    self.stats.bump(Counter::fault_tx_dropped);
                    Ok(())
                }
            }
        }
    }

    fn kind(&self) -> TransportKind {
        self.inner.kind()
    }

    fn local_addr(&self) -> Option<std::net::SocketAddr> {
        self.inner.local_addr()
    }

    fn peer_addr(&self) -> Option<std::net::SocketAddr> {
        self.inner.peer_addr()
    }

    fn raw_fd(&self) -> Option<std::os::fd::RawFd> {
        self.inner.raw_fd()
    }

    fn accept_peer(&mut self) {
        self.inner.accept_peer();
    }
}

impl FaultUnit for Vec<u8> {
    fn next_frame(pending: &mut Option<Self>, out: &mut Self, stream: bool) -> bool {
        let Some(buf) = pending.as_mut() else {
            return false;
        };
        // A frame ends at the first delimiter after a byte of its own; delimiters before
        // it belong to it (a frame may be led by one).
        let end = buf.iter().position(|&b| b != DELIMITER).and_then(|start| {
            buf[start..]
                .iter()
                .position(|&b| b == DELIMITER)
                .map(|e| start + e + 1)
        });
        match end {
            Some(end) => {
                out.clear();
                out.extend_from_slice(&buf[..end]);
                buf.drain(..end);
                if buf.is_empty() {
                    *pending = None;
                }
                true
            }
            None if stream => false,
            None => {
                if let Some(rest) = pending.take() {
                    *out = rest;
                }
                true
            }
        }
    }

    fn append(pending: &mut Option<Self>, more: &mut Self) {
        match pending {
            Some(buf) => buf.extend_from_slice(more),
            None => *pending = Some(std::mem::take(more)),
        }
    }
}

impl FaultUnit for crate::rig::proto::CanFrame {
    fn next_frame(pending: &mut Option<Self>, out: &mut Self, _stream: bool) -> bool {
        pending.take().map(|f| *out = f).is_some()
    }

    fn append(pending: &mut Option<Self>, more: &mut Self) {
        *pending = Some(*more);
    }
}

impl Damage for Vec<u8> {
    fn damage(&mut self, pick: u32) -> bool {
        flip_bit_in_frame(self, pick)
    }
}

/// Flips one bit of one COBS *data* byte of an encoded frame (delimiters included), so
/// the frame still parses as COBS and it is the CRC that must catch the damage. A flip
/// that would make the byte 0 (a delimiter in the middle of the frame) takes another bit.
/// Returns false (frame untouched) if the frame has no data byte.
pub fn flip_bit_in_frame(frame: &mut [u8], pick: u32) -> bool {
    let mut i = frame
        .iter()
        .position(|&b| b != DELIMITER)
        .unwrap_or(frame.len());
    let body = frame
        .iter()
        .rposition(|&b| b != DELIMITER)
        .map_or(0, |last| last + 1);
    // COBS: each code byte `c` is followed by `c - 1` data bytes; code bytes are the
    // structure, so they are left alone. Two passes (count, then find) keep this free
    // of allocation.
    // Returns the count of data bytes, and the position of the `want`th.
    let data_bytes = |want: usize| -> (usize, Option<usize>) {
        let mut n = 0;
        let mut i = i;
        while i < body {
            let code = usize::from(frame[i]);
            for j in i + 1..(i + code).min(body) {
                if n == want {
                    return (n, Some(j));
                }
                n += 1;
            }
            i += code.max(1);
        }
        (n, None)
    };
    let (n, _) = data_bytes(usize::MAX);
    if n == 0 {
        return false;
    }
    let Some(at) = data_bytes(pick as usize % n).1 else {
        return false;
    };
    i = at;
    let mut bit = (pick >> 16) % 8;
    if frame[i] ^ (1 << bit) == 0 {
        bit = (bit + 1) % 8;
    }
    frame[i] ^= 1 << bit;
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::proto::{FrameDecoder, FrameError, Heartbeat, Message, Status, encode_frame};

    fn heartbeat(uptime_ms: u32) -> Message {
        Message::Heartbeat(Heartbeat {
            uptime_ms,
            status: Status::MOTORS_ENABLED,
            watchdog_trips: 0,
            rx_errors: 1,
        })
    }

    #[test]
    fn every_flip_is_caught_by_the_crc() {
        let frame = encode_frame(&heartbeat(0x0100_0001)).unwrap();
        for pick in (0..2000u32).map(|k| k.wrapping_mul(0x9e37_79b9)) {
            let mut bytes = frame.as_bytes().to_vec();
            assert!(bytes.damage(pick), "{:02x?}", frame.as_bytes());
            assert_ne!(bytes, frame.as_bytes());
            let mut decoder = FrameDecoder::new();
            let mut input = &bytes[..];
            let outcome = decoder.feed(&mut input);
            assert!(input.is_empty(), "one frame in, one outcome out");
            assert!(
                matches!(outcome, Some(Err(FrameError::Crc { .. }))),
                "pick {pick}: {outcome:?}"
            );
        }
        assert!(!vec![0u8, 0].damage(7), "nothing to flip");
    }

    /// A stream cut anywhere is handed up one whole frame at a time.
    #[test]
    fn a_stream_is_cut_at_frame_ends() {
        let frames: Vec<Vec<u8>> = (0..3)
            .map(|k| encode_frame(&heartbeat(k)).unwrap().as_bytes().to_vec())
            .collect();
        let stream = frames.concat();
        for cut in 1..stream.len() {
            let mut pending = None;
            let mut out = Vec::new();
            let mut got = Vec::new();
            for piece in [&stream[..cut], &stream[cut..]] {
                FaultUnit::append(&mut pending, &mut piece.to_vec());
                while FaultUnit::next_frame(&mut pending, &mut out, true) {
                    got.push(out.clone());
                }
            }
            assert_eq!(got, frames, "cut at {cut}");
            assert!(pending.is_none());
        }
    }

    /// On a datagram medium the tail of a datagram goes up as it is, to be counted.
    #[test]
    fn a_datagram_tail_is_not_held_back() {
        let frame = encode_frame(&heartbeat(9)).unwrap().as_bytes().to_vec();
        let mut pending = None;
        let mut datagram = [&frame[..], &frame[..5]].concat();
        FaultUnit::append(&mut pending, &mut datagram);
        let mut out = Vec::new();
        assert!(FaultUnit::next_frame(&mut pending, &mut out, false));
        assert_eq!(out, frame);
        assert!(FaultUnit::next_frame(&mut pending, &mut out, false));
        assert_eq!(out, frame[..5]);
        assert!(!FaultUnit::next_frame(&mut pending, &mut out, false));
    }
}
