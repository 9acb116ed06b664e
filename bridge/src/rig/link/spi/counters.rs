//! What an SPI port counts, and its report (the `spi` key of a run's summary).

use crate::realtime::RealtimeReport;
use crate::rig::link::counters::counters;

counters! {
    /// What the port has done, a snapshot: counts, which only grow, and the largest
    /// values seen.
    #[cfg_attr(feature = "serde", derive(serde::Serialize))]
    snapshot PortCounters, handle PortStats, atomics Atomics, counter Count,
    maximum Max;
    counts {
    /// Transactions clocked.
    transactions,
    /// Transactions answered with both module IDs right.
    good,
    /// Transactions without an answer in time (simulated panel).
    no_answer,
    /// Transactions with a wrong module ID.
    wrong_ids,
    /// Transactions with a floating bus (ID 0x0000 or 0xFFFF).
    floating,
    /// Deadlines missed (a transaction ended after the next tick was due).
    missed_deadlines,
    /// Transactions with a non-zero module status.
    status_errors,
    /// Encoder steps too large for one period.
    encoder_jumps,
    /// Transactions with a motor current beyond `link.max_current_a` (or not a number).
    overcurrent,
    /// Faults raised (each reported once as a `Fault`).
    faults,
    /// Samples dropped because the daemon did not take them.
    samples_dropped,
    }
    maxima {
    /// The largest |I| of the pitch motor seen, µA (in amperes as
    /// `max_pitch_current_a` in a summary).
    #[cfg_attr(feature = "serde", serde(rename = "max_pitch_current_a", serialize_with = "as_amperes"))]
    max_pitch_current_ua,
    /// The same for the yaw motor.
    #[cfg_attr(feature = "serde", serde(rename = "max_yaw_current_a", serialize_with = "as_amperes"))]
    max_yaw_current_ua,
    }
}

/// µA as amperes.
#[cfg(feature = "serde")]
fn as_amperes<S: serde::Serializer>(ua: &u64, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(amperes(*ua))
}

fn amperes(ua: u64) -> f64 {
    ua as f64 * 1e-6
}

/// What an SPI port reports about itself: its counters, and the real-time scheduling
/// its thread got (`None` until the thread has tried, or with
/// `link.realtime_priority = 0`).
#[derive(Debug, Clone, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct SpiReport {
    /// The counters.
    pub counters: PortCounters,
    /// The port thread's scheduling and memory locking.
    pub realtime: Option<RealtimeReport>,
}

impl std::ops::Add for SpiReport {
    type Output = SpiReport;
    /// Over two ports: counters combined, the later port's scheduling.
    fn add(self, later: SpiReport) -> SpiReport {
        SpiReport {
            counters: self.counters + later.counters,
            realtime: later.realtime.or(self.realtime),
        }
    }
}

impl std::fmt::Display for SpiReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.counters;
        write!(
            f,
            "{} transactions ({} good, {} unanswered), {} missed deadlines, {} wrong IDs, \
             {} floating, {} status errors, {} encoder jumps, {} overcurrent, {} faults, \
             {} samples dropped; largest current pitch {:.3} A yaw {:.3} A",
            c.transactions,
            c.good,
            c.no_answer,
            c.missed_deadlines,
            c.wrong_ids,
            c.floating,
            c.status_errors,
            c.encoder_jumps,
            c.overcurrent,
            c.faults,
            c.samples_dropped,
            amperes(c.max_pitch_current_ua),
            amperes(c.max_yaw_current_ua)
        )?;
        match &self.realtime {
            Some(rt) => write!(f, "; port thread {rt}"),
            None => Ok(()),
        }
    }
}
