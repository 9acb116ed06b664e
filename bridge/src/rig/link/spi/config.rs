//! What the SPI port needs besides the bus: the `[link]` keys of an SPI link, with their
//! defaults (the one place they live).

use crate::rig::quanser::QuanserConfig;

/// Defaults of `link.rate_hz` and `link.max_missed_deadlines`.
pub const DEFAULT_RATE_HZ: f64 = 1000.0;
/// See [`DEFAULT_RATE_HZ`].
pub const DEFAULT_MAX_MISSED_DEADLINES: u32 = 5;
/// Default of `link.realtime_priority`: above ordinary work, below the kernel's own
/// real-time threads (which run at 50 and up on PREEMPT_RT kernels).
pub const DEFAULT_REALTIME_PRIORITY: u8 = 40;
/// A transaction not answered within this many periods is lost (simulated panel only).
pub const ANSWER_TIMEOUT_PERIODS: u32 = 4;

/// What the port needs besides the bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PortConfig {
    /// The rig facts.
    pub quanser: QuanserConfig,
    /// Transactions per second.
    pub rate_hz: f64,
    /// Missed deadlines in a row that make a fault.
    pub max_missed_deadlines: u32,
    /// `SCHED_FIFO` priority of the port's thread (1–99); 0 keeps normal scheduling.
    pub realtime_priority: u8,
}

impl Default for PortConfig {
    fn default() -> Self {
        PortConfig {
            quanser: QuanserConfig::default(),
            rate_hz: DEFAULT_RATE_HZ,
            max_missed_deadlines: DEFAULT_MAX_MISSED_DEADLINES,
            realtime_priority: DEFAULT_REALTIME_PRIORITY,
        }
    }
}

impl PortConfig {
    /// One tick (ns).
    pub fn period_ns(&self) -> i64 {
        (1e9 / self.rate_hz).round() as i64
    }

    /// How long a transaction waits for its answer (a simulated panel only).
    pub fn answer_timeout(&self) -> std::time::Duration {
        std::time::Duration::from_nanos(self.period_ns() as u64 * u64::from(ANSWER_TIMEOUT_PERIODS))
    }
}
