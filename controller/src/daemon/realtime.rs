//! Real-time scheduling for the daemon's control thread (and, on SPI, the bus
//! clock thread): `SCHED_FIFO`, locked memory, optional pinning, when the OS
//! allows it. The mechanism lives in [`aero_bridge::realtime`], shared with
//! `aero-sim-device`; this adds the daemon's logging.

pub use aero_bridge::realtime::{DEFAULT_PRIORITY, RealtimeConfig, RealtimeError, RealtimeReport};

/// Makes the calling thread real-time as far as `cfg` asks and the OS allows, and
/// logs the outcome once: a warning naming the fix when something did not take.
/// An error only for a bad value or an unmet `require`.
pub fn apply(cfg: &RealtimeConfig) -> Result<RealtimeReport, RealtimeError> {
    let report = aero_bridge::realtime::apply(cfg)?;
    report.log();
    Ok(report)
}
