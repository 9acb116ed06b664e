//! A device model in the host's own process, stepped in lockstep and paced to the wall
//! clock: `aero run`'s built-in simulated rig.
//!
//! The device answers each command at once with the next period's sample (as in
//! `aero sim`), and this port hands that sample up when its period is due on the
//! host's clock, on absolute deadlines. The simulated rig keeps no clock of its own:
//! when the machine stalls the loop, the simulated physics stalls with it, as any
//! simulation's does, so a loaded desktop makes the run late rather than failing it
//! safe. (A real rig, or `aero-sim-device` in another process, keeps its own clock;
//! there a late loop is a sample timeout, and `--realtime` is the remedy.) A run that
//! falls more than [`MAX_CATCH_UP`] behind is re-anchored instead of bursting; how far
//! it fell behind in all is its report ([`PacedReport`]).

use std::collections::VecDeque;
use std::fmt;
use std::time::Duration;

use tokio::time::Instant;

use super::counters::{Counter, LinkStats};
use super::port::{Accounting, Received, RigPort};
use super::{LinkError, PortReport};
use crate::rig::proto::Message;

/// A run later than this behind its schedule starts a new one from now rather than
/// handing up the missed periods in a burst.
pub const MAX_CATCH_UP: Duration = Duration::from_millis(100);

/// A device that answers in lockstep, synchronously: what it says in reply to `msg` is
/// appended to `out`. `now` is the host's time since the port opened, for the
/// device's wall-clock rules (a lockstep stall lasts a wall-clock time).
pub trait LockstepDevice: Send {
    /// Hands `msg` to the device; its answers go to `out`.
    fn exchange(&mut self, msg: Message, now: Duration, out: &mut Vec<Message>);
    /// When the device would send its latest sample again if no command comes.
    fn resend_deadline(&self) -> Option<Duration>;
    /// Sends the latest sample again (into `out`).
    fn resend(&mut self, now: Duration, out: &mut Vec<Message>);
    /// The device's sample period.
    fn period(&self) -> Duration;
}

impl<D: LockstepDevice + ?Sized> LockstepDevice for Box<D> {
    fn exchange(&mut self, msg: Message, now: Duration, out: &mut Vec<Message>) {
        (**self).exchange(msg, now, out);
    }

    fn resend_deadline(&self) -> Option<Duration> {
        (**self).resend_deadline()
    }

    fn resend(&mut self, now: Duration, out: &mut Vec<Message>) {
        (**self).resend(now, out);
    }

    fn period(&self) -> Duration {
        (**self).period()
    }
}

/// What a paced port reports beyond the counters.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct PacedReport {
    /// How far, in all, the simulation fell behind the wall clock when the machine
    /// could not keep its pace (ms).
    pub behind_ms: f64,
}

impl std::ops::Add for PacedReport {
    type Output = PacedReport;
    fn add(self, later: PacedReport) -> PacedReport {
        PacedReport {
            behind_ms: self.behind_ms + later.behind_ms,
        }
    }
}

/// The [`RigPort`] of a [`LockstepDevice`]: see the module docs.
pub struct PacedPort<D: LockstepDevice> {
    device: D,
    opened: Instant,
    /// Messages the device said, with the instant each may be handed up.
    inbox: VecDeque<(Instant, Message)>,
    /// When the next sample is due.
    next_due: Instant,
    scratch: Vec<Message>,
    acct: Accounting,
    /// Microseconds behind the schedule at each re-anchoring, summed.
    behind_us: u64,
}

impl<D: LockstepDevice> fmt::Debug for PacedPort<D> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PacedPort")
            .field("queued", &self.inbox.len())
            .finish_non_exhaustive()
    }
}

impl<D: LockstepDevice> PacedPort<D> {
    pub fn new(device: D) -> Self {
        let now = Instant::now();
        PacedPort {
            device,
            opened: now,
            inbox: VecDeque::new(),
            next_due: now,
            scratch: Vec::with_capacity(8),
            acct: Accounting::default(),
            behind_us: 0,
        }
    }

    /// Queues what the device just said: a sample at the next period of the schedule,
    /// anything else with it.
    fn queue(&mut self, now: Instant) {
        for msg in self.scratch.drain(..) {
            let due = if let Message::Sample(_) = msg {
                let behind = now.saturating_duration_since(self.next_due);
                if behind > MAX_CATCH_UP {
                    self.behind_us += behind.as_micros() as u64;
                    self.next_due = now;
                }
                let due = self.next_due;
                self.next_due += self.device.period();
                due
            } else {
                now
            };
            self.inbox.push_back((due, msg));
        }
    }
}

impl<D: LockstepDevice> RigPort for PacedPort<D> {
    async fn send(&mut self, msg: Message) -> Result<(), LinkError> {
        self.acct.stats.bump(Counter::messages_out);
        let now = Instant::now();
        if let Message::Hello(_) = msg {
            // A new session starts its schedule now.
            self.next_due = now;
        }
        let since = now.duration_since(self.opened);
        self.device.exchange(msg, since, &mut self.scratch);
        self.queue(now);
        Ok(())
    }

    async fn recv(&mut self) -> Result<Received, LinkError> {
        loop {
            if let Some(&(due, _)) = self.inbox.front() {
                // A sample already due is handed up on this very poll, without a
                // timer: after a stall it must win against the sample timeout.
                if due > Instant::now() {
                    tokio::time::sleep_until(due).await;
                }
                let Some((_, msg)) = self.inbox.pop_front() else {
                    continue;
                };
                self.acct.delivered(&msg);
                return Ok(msg.into());
            }
            match self.device.resend_deadline() {
                Some(at) => {
                    tokio::time::sleep_until(self.opened + at).await;
                    let now = Instant::now();
                    self.device
                        .resend(now.duration_since(self.opened), &mut self.scratch);
                    self.queue(now);
                }
                // Silent until spoken to (before a hello, or stalled for good).
                None => std::future::pending::<()>().await,
            }
        }
    }

    fn stats(&self) -> &LinkStats {
        &self.acct.stats
    }

    /// There are no units to damage (the device model draws its own faults): what
    /// this port counts beyond the messages is how far it fell behind.
    fn report(&self) -> PortReport {
        PortReport::Paced(PacedReport {
            behind_ms: self.behind_us as f64 / 1000.0,
        })
    }
}
