//! Counters of what the vehicle side saw and refused, readable at any time.

use std::sync::atomic::{AtomicU64, Ordering};

macro_rules! counters {
    ($($(#[$doc:meta])* $name:ident),* $(,)?) => {
        /// Live counters, shared with the daemon through an `Arc`. Relaxed atomics:
        /// they are statistics, not synchronisation.
        #[derive(Debug, Default)]
        pub struct VehicleCounters {
            $($(#[$doc])* pub $name: AtomicU64,)*
        }

        /// A copy of [`VehicleCounters`] at one moment.
        #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
        #[cfg_attr(feature = "serde", derive(serde::Serialize))]
        pub struct CountersSnapshot {
            $($(#[$doc])* pub $name: u64,)*
        }

        impl VehicleCounters {
            pub fn snapshot(&self) -> CountersSnapshot {
                CountersSnapshot { $($name: self.$name.load(Ordering::Relaxed),)* }
            }
        }
    };
}

counters! {
    /// Valid MAVLink frames received (CRC good), any endpoint.
    rx_frames,
    /// Valid frames whose message could not be decoded (unknown enum value…).
    rx_unparsed,
    /// Received datagrams that held no valid MAVLink frame at all.
    rx_garbage_datagrams,
    /// Bytes received that were not part of a valid frame (UDP only: stream
    /// transports skip them inside the decoder).
    rx_garbage_bytes,
    /// Frames dropped because the vehicle task's inbound queue was full (flooding).
    rx_overflow,
    /// With signing on: unsigned state-changing requests refused.
    rx_unsigned_rejected,
    /// With signing on: signed frames whose signature or timestamp did not verify (dropped).
    rx_bad_signature,
    /// Of those: our key's signature, but stamped more than the signing window
    /// ahead of the vehicle's clock (a ground station with a wrong clock).
    rx_signing_ahead,
    /// Frames carrying the vehicle's own system and component id (our frames
    /// reflected back): dropped, and their sender never made a peer.
    rx_own_id,
    /// `udpin`: senders not made peers because the list was full of live ones.
    udpin_peers_refused,
    /// `udpin`: idle peers replaced by a new sender when the list was full.
    udpin_peers_replaced,
    /// Frames sent (counted once, however many endpoints they go to).
    tx_frames,
    /// Frames not sent to an endpoint whose queue was full (slow link).
    tx_dropped,
    /// Stream frames not sent on a radio endpoint, to keep within its byte budget.
    tx_thinned,
    /// Telemetry snapshots the loop published that were superseded before one was sent.
    snapshots_superseded,
    /// PARAM_SET, COMMAND_LONG… refused (range, unknown, denied by the daemon, busy).
    requests_rejected,
    /// PARAM_REQUEST_LIST ignored: the same requester asked again within a second.
    param_lists_limited,
    /// Commands answered `MAV_RESULT_UNSUPPORTED` (probes; no text is sent for them).
    commands_unsupported,
    /// Requests the daemon did not answer in time.
    requests_timed_out,
    /// Status texts sent.
    status_texts,
    /// tlog records lost because the writer thread fell behind, or to write errors.
    tlog_dropped,
    /// tlog flushes that failed (a full disk, `/dev/full`); the first is logged at once.
    tlog_write_errors,
    /// TCP clients refused because `tcpin` already served its cap of clients, or
    /// accepts that failed (no free descriptor).
    tcp_refused,
}

pub(crate) fn inc(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

pub(crate) fn add(c: &AtomicU64, n: u64) {
    c.fetch_add(n, Ordering::Relaxed);
}
