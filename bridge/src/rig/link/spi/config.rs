//! What the SPI port needs besides the bus: the `[link]` keys of an SPI link, with their
//! defaults (the one place they live).

use crate::rig::quanser::{QuanserConfig, current};

/// Defaults of `link.rate_hz` and `link.max_missed_deadlines`. Every one of Quanser's
/// examples polls the panel every 2 ms; none shows it kept up at 1 kHz.
pub const DEFAULT_RATE_HZ: f64 = 500.0;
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
    /// `link.max_current_a`: |I| of either motor above this (A) fails safe; none by
    /// default.
    pub max_current_a: Option<f64>,
}

impl Default for PortConfig {
    fn default() -> Self {
        PortConfig {
            quanser: QuanserConfig::default(),
            rate_hz: DEFAULT_RATE_HZ,
            max_missed_deadlines: DEFAULT_MAX_MISSED_DEADLINES,
            realtime_priority: DEFAULT_REALTIME_PRIORITY,
            max_current_a: None,
        }
    }
}

impl PortConfig {
    /// One tick (ns).
    pub fn period_ns(&self) -> i64 {
        (1e9 / self.rate_hz).round() as i64
    }

    /// What only the whole of an SPI link's settings can tell: a current limit the
    /// panel's sense can see in both directions, and a transaction (with its byte gaps,
    /// at `spi_hz`) that fits a period. The message names the keys.
    pub fn validate(&self, spi_hz: u32) -> Result<(), String> {
        if let Some(limit) = self.max_current_a {
            current::check_limit_for(limit, self.quanser.current_encoding)
                .map_err(|e| e.to_string())?;
        }
        let period_s = 1.0 / self.rate_hz;
        let busy_s = self.quanser.transaction_s(spi_hz);
        if busy_s >= period_s * 0.5 {
            return Err(format!(
                "a transaction takes {:.2} ms at {spi_hz} Hz with link.quanser.byte_gap_us = \
                 {}, more than half a period at link.rate_hz = {} ({:.2} ms), which the \
                 host needs for the rest of its tick: lower byte_gap_us or link.rate_hz",
                busy_s * 1e3,
                self.quanser.byte_gap_us,
                self.rate_hz,
                period_s * 1e3
            ));
        }
        Ok(())
    }

    /// How long a transaction waits for its answer (a simulated panel only).
    pub fn answer_timeout(&self) -> std::time::Duration {
        std::time::Duration::from_nanos(self.period_ns() as u64 * u64::from(ANSWER_TIMEOUT_PERIODS))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_limit_and_the_byte_gaps_are_checked_against_the_panel() {
        let ok = PortConfig {
            max_current_a: Some(0.8),
            ..PortConfig::default()
        };
        assert_eq!(ok.validate(1_000_000), Ok(()));
        let beyond = PortConfig {
            max_current_a: Some(2.0),
            ..ok
        };
        let e = beyond.validate(1_000_000).unwrap_err();
        assert!(e.starts_with("link.max_current_a = 2 A is beyond"), "{e}");
        // 50 gaps of 100 µs: 5.4 ms, more than half of 2 ms.
        let slow = PortConfig {
            quanser: QuanserConfig {
                byte_gap_us: 100,
                ..QuanserConfig::default()
            },
            ..ok
        };
        let e = slow.validate(1_000_000).unwrap_err();
        assert!(e.contains("byte_gap_us = 100"), "{e}");
        let slower_rate = PortConfig {
            rate_hz: 50.0,
            ..slow
        };
        assert_eq!(slower_rate.validate(1_000_000), Ok(()));
    }
}
