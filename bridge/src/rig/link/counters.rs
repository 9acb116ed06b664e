//! Per-link counters, shared with other tasks through an `Arc` of atomics.

use crate::rig::proto::{DecodeError, FrameError, MessageKind};

/// A set of counters shared through an `Arc` of atomics: a snapshot struct (`Copy`,
/// `Add` over two links: counts add up, maxima are the larger), the handle that owns the
/// atomics (`snapshot`, `add`, and `raise` for maxima) and an enum naming each cell.
/// The rig links' [`LinkCounters`] and the SPI port's counters are both made by it.
macro_rules! counters {
    (@maxima $handle:ident $maximum:ident;) => {};
    (@maxima $handle:ident $maximum:ident; $($max:ident)+) => {
        impl $handle {
            /// Keeps the larger of the maximum and `v`.
            pub(crate) fn raise(&self, maximum: $maximum, v: u64) {
                let cell = match maximum {
                    $($maximum::$max => &self.0.$max,)*
                };
                cell.fetch_max(v, std::sync::atomic::Ordering::Relaxed);
            }
        }

        /// Which maximum to raise.
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[allow(non_camel_case_types)]
        pub(crate) enum $maximum {
            $($max,)*
        }
    };
    (
        $(#[$meta:meta])*
        snapshot $snap:ident, handle $handle:ident, atomics $atomics:ident,
        counter $counter:ident, maximum $maximum:ident;
        counts { $($(#[doc = $doc:literal])* $name:ident),* $(,)? }
        maxima { $($(#[$mmeta:meta])* $max:ident),* $(,)? }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
        pub struct $snap {
            $($(#[doc = $doc])* pub $name: u64,)*
            $($(#[$mmeta])* pub $max: u64,)*
        }

        #[derive(Debug, Default)]
        struct $atomics {
            $($name: std::sync::atomic::AtomicU64,)*
            $($max: std::sync::atomic::AtomicU64,)*
        }

        impl std::ops::Add for $snap {
            type Output = $snap;
            /// Over two links (e.g. before and after a reconnection): counts add up,
            /// maxima are the larger.
            fn add(self, other: $snap) -> $snap {
                $snap {
                    $($name: self.$name + other.$name,)*
                    $($max: self.$max.max(other.$max),)*
                }
            }
        }

        /// A handle on the counters that another task can keep and read (cheap to
        /// clone).
        #[derive(Debug, Clone, Default)]
        pub struct $handle(std::sync::Arc<$atomics>);

        impl $handle {
            /// The counters now. Each is read atomically; the set is not one instant.
            pub fn snapshot(&self) -> $snap {
                $snap {
                    $($name: self.0.$name.load(std::sync::atomic::Ordering::Relaxed),)*
                    $($max: self.0.$max.load(std::sync::atomic::Ordering::Relaxed),)*
                }
            }

            pub(crate) fn add(&self, counter: $counter, n: u64) {
                let cell = match counter {
                    $($counter::$name => &self.0.$name,)*
                };
                cell.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
            }

            pub(crate) fn bump(&self, counter: $counter) {
                self.add(counter, 1);
            }
        }

        /// Which count to bump.
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[allow(non_camel_case_types)]
        pub(crate) enum $counter {
            $($name,)*
        }

        counters!(@maxima $handle $maximum; $($max)*);
    };
}

pub(crate) use counters;

counters! {
    /// A snapshot of a link's counters, from [`LinkStats::snapshot`] or
    /// [`Link::counters`](super::Link::counters). Every counter only grows.
    snapshot LinkCounters, handle LinkStats, atomics Atomics, counter Counter,
    maximum Maximum;
    counts {
    /// Wire frames received that were ours: serial/UDP/in-memory frames, good or bad,
    /// and CAN frames in the device's identifier range.
    frames_in,
    /// Wire frames sent (a CAN message of three frames counts three).
    frames_out,
    /// Messages delivered by `recv`.
    messages_in,
    /// Messages sent.
    messages_out,
    /// Bytes received (CAN: data bytes).
    bytes_in,
    /// Bytes sent (CAN: data bytes).
    bytes_out,
    /// Frames dropped because their CRC did not match.
    crc_errors,
    /// Frames dropped for bad framing: invalid COBS, too short, too long, or cut off at
    /// the end of a datagram.
    framing_errors,
    /// Intact frames whose content was not a valid message (unknown type, wrong length,
    /// a field out of range; CAN: unassigned identifier, wrong data length).
    malformed,
    /// Of those, DeviceInfo answers with a zero field (counts per revolution, sample
    /// rate): a device that answers but cannot be run, said in the log at the first.
    unusable_info,
    /// Sequence numbers skipped in received samples and commands (lost messages).
    seq_gaps,
    /// Received samples or commands whose sequence number was not after the last one
    /// (duplicates, reordering, a restarted sender).
    out_of_order,
    /// CAN multi-frame messages dropped because a part was missing or out of place.
    can_incomplete,
    /// Units to send that fault injection threw away (drops, and damage the medium
    /// cannot carry: a CAN controller drops a frame whose CRC fails).
    fault_tx_dropped,
    /// Units to send that fault injection chose to damage.
    fault_tx_damaged,
    /// Received units that fault injection threw away unread.
    fault_rx_dropped,
    /// Received units that fault injection damaged before decoding.
    fault_rx_damaged,
    }
    maxima {}
}

impl LinkStats {
    pub(crate) fn frame_error(&self, e: &FrameError) {
        if let FrameError::Message(DecodeError::InvalidField {
            kind: MessageKind::Info,
            field,
        }) = e
        {
            if self.snapshot().unusable_info == 0 {
                tracing::error!(
                    "the rig answers, but its DeviceInfo has {field} = 0: it cannot be run \
                     (a device must report its encoders' counts per revolution and its sample \
                     rate, docs/protocol.md); its answers are not taken"
                );
            }
            self.bump(Counter::unusable_info);
        }
        self.bump(match e {
            FrameError::Crc { .. } => Counter::crc_errors,
            FrameError::Message(_) => Counter::malformed,
            FrameError::TooLong { .. } | FrameError::Cobs | FrameError::TooShort { .. } => {
                Counter::framing_errors
            }
        });
    }
}

/// Follows the sequence numbers of one message stream: the one definition of a gap,
/// a late or repeated message, and a restarted sender.
#[derive(Debug, Default, Clone)]
pub struct SeqTracker {
    last: Option<u32>,
}

/// What one sequence number means after the ones before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqVerdict {
    /// The first of a session.
    First,
    /// The one after the last.
    Next,
    /// Ahead of the last, with this many missing in between.
    Gap(u32),
    /// The last one again.
    Repeat,
    /// Behind the last: reordered or late. The last stays the reference.
    Late,
    /// The sender restarted (see [`RESTART_WINDOW`]); numbering follows it from here.
    Restart,
}

/// A sender that restarts counts from 0 again: a number below this, after one at
/// least twice as large, is a restart rather than a late message.
pub const RESTART_WINDOW: u32 = 64;

impl SeqTracker {
    /// Classifies `seq` and moves on (unless it is late).
    pub fn next(&mut self, seq: u32) -> SeqVerdict {
        let Some(last) = self.last else {
            self.last = Some(seq);
            return SeqVerdict::First;
        };
        let ahead = seq.wrapping_sub(last);
        let verdict = if ahead == 1 {
            SeqVerdict::Next
        } else if ahead == 0 {
            SeqVerdict::Repeat
        } else if ahead < 1 << 31 {
            SeqVerdict::Gap(ahead - 1)
        } else if seq < RESTART_WINDOW && last >= 2 * RESTART_WINDOW {
            SeqVerdict::Restart
        } else {
            SeqVerdict::Late
        };
        if !matches!(verdict, SeqVerdict::Late | SeqVerdict::Repeat) {
            self.last = Some(seq);
        }
        verdict
    }

    /// Counts `seq` on a link's counters.
    pub(crate) fn observe(&mut self, seq: u32, stats: &LinkStats) {
        match self.next(seq) {
            SeqVerdict::First | SeqVerdict::Next => {}
            SeqVerdict::Gap(n) => stats.add(Counter::seq_gaps, u64::from(n)),
            SeqVerdict::Repeat | SeqVerdict::Late | SeqVerdict::Restart => {
                stats.bump(Counter::out_of_order)
            }
        }
    }

    /// Forgets the numbering: the next number starts a session.
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The latest number taken.
    pub fn last(&self) -> Option<u32> {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_and_reordering_are_counted() {
        let stats = LinkStats::default();
        let mut t = SeqTracker::default();
        for seq in [u32::MAX - 1, u32::MAX, 0, 1, 4, 3, 4, 5] {
            t.observe(seq, &stats);
        }
        let c = stats.snapshot();
        assert_eq!((c.seq_gaps, c.out_of_order), (2, 2));
    }

    #[test]
    fn a_device_info_with_a_zero_field_is_counted_as_unusable() {
        let stats = LinkStats::default();
        let e = FrameError::Message(DecodeError::InvalidField {
            kind: MessageKind::Info,
            field: "sample_rate_hz",
        });
        stats.frame_error(&e);
        stats.frame_error(&e);
        let c = stats.snapshot();
        assert_eq!((c.malformed, c.unusable_info), (2, 2));
    }

    #[test]
    fn verdicts() {
        let mut t = SeqTracker::default();
        let got: Vec<SeqVerdict> = [500, 501, 504, 504, 502, 505, 3, 4]
            .into_iter()
            .map(|s| t.next(s))
            .collect();
        use SeqVerdict::*;
        assert_eq!(
            got,
            [First, Next, Gap(2), Repeat, Late, Next, Restart, Next]
        );
        // Behind, but not near 0: late, not a restart.
        let mut t = SeqTracker::default();
        assert_eq!((t.next(1000), t.next(100)), (First, Late));
        assert_eq!(t.last(), Some(1000));
    }

    #[test]
    fn a_restarted_sender_is_counted_once() {
        let stats = LinkStats::default();
        let mut t = SeqTracker::default();
        for seq in [5000, 5001, 0, 1, 2] {
            t.observe(seq, &stats);
        }
        let c = stats.snapshot();
        assert_eq!((c.seq_gaps, c.out_of_order), (0, 1));
    }
}
