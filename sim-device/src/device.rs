//! The simulated rig on the wire: it speaks `rig::proto` like the rig's firmware would
//! (see `docs/protocol.md`, "Session, timing and timeouts").
//!
//! ```no_run
//! # async fn run() -> Result<(), aero_sim_device::device::DeviceError> {
//! use aero_bridge::rig::link::mem_pair;
//! use aero_sim_device::{RigConfig, device::serve};
//! let (host, device) = mem_pair();
//! let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
//! let rig = tokio::spawn(serve(RigConfig::default(), device, async {
//!     let _ = stopped.await;
//! }));
//! // … drive `host` …
//! # drop(host);
//! let _ = stop.send(());
//! let summary = rig.await.expect("device task")?;
//! println!("{summary}");
//! # Ok(()) }
//! ```
//!
//! # Clock
//! Free-running, the device's clock is a tokio interval of one period whose missed
//! ticks are made up in a burst: every period gets its physics step and its sample, so
//! the sample timestamps are exactly `seq · period` (per boot) and device time keeps up
//! with wall-clock time on average, as a crystal would. A command is applied from the
//! next period boundary (the physics advances in whole periods), so over the wire the
//! loop has at least one period of transport delay, as with real hardware.
//!
//! In lockstep the device has no clock: after the handshake it sends one sample, and
//! each command that answers the latest sample applies its voltages, advances the
//! physics by exactly one period and sends the next sample. Commands answering an older
//! sample are stale and ignored, so a duplicated answer cannot advance time twice. The
//! stream is a pure function of the commands and the seed: bit-identical between runs.
//!
//! # Watchdog
//! Free-running: once a session has had its first command, if no valid command has
//! taken effect for `watchdog_ms` of device time, the outputs go to 0 V, WATCHDOG is set,
//! a trip is counted and `Fault WATCHDOG` is sent once; the next command with `enable`
//! clears it. The trip is measured from the period boundary at which the last command
//! took effect: the first sample with WATCHDOG is `watchdog_ms` (rounded up to whole
//! periods) after the first sample that reflected the last command.
//!
//! Lockstep: the watchdog runs in simulated time, which stands still while the host is
//! silent, so it never trips (nothing moves while nobody commands: the rig is safe by
//! construction). Instead, when no command arrives for `watchdog_ms` of wall-clock time,
//! the device sends its latest sample again (same `seq`), so that a lost frame (or an
//! injected fault) does not deadlock the loop.

use std::future::Future;
use std::time::Duration;

use aero_bridge::rig::link::{Fate, Link, LinkError};
use aero_bridge::rig::proto::Message;
use tokio::time::{Instant, MissedTickBehavior};
use tracing::{info, warn};

pub use crate::config::MAX_RATE_HZ;
use crate::config::{RigConfig, RigConfigError};
pub use crate::device_model::{DeviceModel, DeviceSummary, HEARTBEAT_HZ};

/// Why the device could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// A setting is unusable; names the setting.
    #[error("invalid rig configuration: {0}")]
    Config(#[from] RigConfigError),
    /// The link failed (not merely closed: a closed link ends `serve` normally).
    #[error(transparent)]
    Link(#[from] LinkError),
    /// `rig.faults` asks for received frames to be dropped or damaged on a link that
    /// carries none of our frames (a host's SPI, HIL or paced port).
    #[error(
        "rig.faults.drop_rx and rig.faults.corrupt need a link of our protocol: a {0:?} \
         link carries no frames to drop or damage"
    )]
    NoFramesToDamage(aero_bridge::rig::link::TransportKind),
}

/// A write that cannot finish in this time is given up: nobody is reading the port
/// (no host has opened the pty yet, or it went away), and a real UART would drop bytes
/// rather than stop the device's clock. Long enough that a host merely descheduled on
/// a busy machine loses nothing.
const WRITE_TIMEOUT: Duration = Duration::from_millis(500);

/// Once a write has timed out, writes get only this long until the host is heard from
/// again, so that a port nobody reads costs the device's loop next to nothing.
const WRITE_TIMEOUT_NO_READER: Duration = Duration::from_millis(1);

/// Serves the simulated rig on the device's end of a bridge [`Link`] (a serial port, a
/// pty, UDP, CAN, or the second half of `mem_pair()`) until the link closes (`Ok`) or
/// `shutdown` completes (`Ok`). Faults go through the link's own fault injection: a
/// corrupted frame is a real bit flip that the receiver's CRC must catch.
pub async fn serve(
    cfg: RigConfig,
    mut link: Link,
    shutdown: impl Future<Output = ()>,
) -> Result<DeviceSummary, DeviceError> {
    let mut dev = DeviceModel::new(cfg)?;
    if let Some(plan) = dev.rx_faults_for_link()
        && !link.set_faults(Some(plan))
    {
        return Err(DeviceError::NoFramesToDamage(link.transport()));
    }
    let period = cfg.period();
    let lockstep = cfg.device.lockstep;
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(MissedTickBehavior::Burst);
    tokio::pin!(shutdown);
    info!(
        lockstep,
        rate_hz = cfg.device.rate_hz,
        watchdog_ms = cfg.device.watchdog_ms,
        "simulated rig up"
    );
    let start = Instant::now();
    let far = start + Duration::from_secs(86_400 * 365);
    let at = |d: Option<Duration>| d.map_or(far, |d| start + d);
    // A write timed out and nothing has been read since.
    let mut unread = false;
    let mut tx_overflows = 0;
    let rx_errors = |link: &Link| {
        let c = link.counters();
        c.crc_errors + c.framing_errors + c.malformed
    };
    let outcome = loop {
        let next_out = dev.next_due();
        let resend_at = dev.resend_deadline();
        let event = tokio::select! {
            biased;
            () = &mut shutdown => Event::Stop,
            due = ticker.tick(), if !lockstep => Event::Tick(due),
            () = tokio::time::sleep_until(at(next_out)), if next_out.is_some() => Event::Flush,
            () = tokio::time::sleep_until(at(resend_at)), if resend_at.is_some() => Event::Resend,
            r = link.recv() => Event::Rx(r),
        };
        let wall = Instant::now();
        let now = wall.duration_since(start);
        let rx_errors = rx_errors(&link);
        match event {
            Event::Stop => break Ok(()),
            Event::Tick(due) => dev.on_tick(now, wall.saturating_duration_since(due), rx_errors),
            Event::Flush => {}
            Event::Resend => dev.resend(now),
            Event::Rx(Ok(msg)) => {
                unread = false;
                let was = dev.in_session();
                dev.on_received(msg, now, rx_errors);
                if dev.in_session() && !was {
                    info!("host said hello: streaming");
                }
            }
            Event::Rx(Err(LinkError::Closed)) => {
                info!("the host closed the link");
                break Ok(());
            }
            Event::Rx(Err(e)) => break Err(e),
        }
        while let Some(o) = dev.pop_due(now) {
            let fate = o.corrupt.map_or(Fate::Pass, Fate::Damage);
            let limit = if unread {
                WRITE_TIMEOUT_NO_READER
            } else {
                WRITE_TIMEOUT
            };
            match tokio::time::timeout(limit, link.send_with(&o.msg, fate)).await {
                Ok(Ok(())) => {
                    if let Message::Sample(_) = o.msg {
                        dev.summary.samples += 1;
                    }
                    if o.corrupt.is_some() {
                        dev.summary.corrupted_tx += 1;
                    }
                }
                Ok(Err(LinkError::NoPeer)) => {}
                Ok(Err(LinkError::Closed)) => {
                    info!("the host closed the link");
                    break;
                }
                Ok(Err(e)) => {
                    dev.summary.send_errors += 1;
                    warn!("send failed: {e}");
                }
                Err(_) => {
                    if !unread {
                        warn!("nobody reads the link: dropping frames");
                    }
                    unread = true;
                    tx_overflows += 1;
                }
            }
        }
    };
    let mut summary = dev.summary();
    let c = link.counters();
    summary.frames_in = c.frames_in;
    summary.frames_out = c.frames_out - c.fault_tx_dropped;
    // Received frames' faults were the link's: its damaged frames are in its CRC errors.
    summary.dropped_rx += c.fault_rx_dropped;
    summary.corrupted_rx += c.fault_rx_damaged;
    summary.errors = rx_errors(&link);
    summary.tx_overflows = tx_overflows;
    info!("simulated rig down: {summary}");
    outcome.map(|()| summary).map_err(DeviceError::from)
}

enum Event {
    Stop,
    /// A period boundary, with the instant it was due.
    Tick(Instant),
    Flush,
    Resend,
    Rx(Result<Message, LinkError>),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_settings_are_named_before_serving() {
        let mut cfg = RigConfig::default();
        cfg.device.rate_hz = 0.0;
        let (_host, device) = aero_bridge::rig::link::mem_pair();
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let err = rt
            .block_on(serve(cfg, device, std::future::pending()))
            .unwrap_err()
            .to_string();
        assert!(err.contains("rig.device.rate_hz"), "{err}");
    }
}
