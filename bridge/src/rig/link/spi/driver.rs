//! The panel driver: one [`Session`] on one bus, clocked by one [`Clock`]. Each tick
//! sleeps to its deadline, clocks one transaction and judges its timing; the first
//! transaction and the last (on drop, whatever ends the driver) switch both amplifiers
//! off. The port's thread runs it on the real bus and `CLOCK_MONOTONIC`; `aero rig
//! check` runs it in its own loop; tests run it on a scripted bus and clock.

use super::config::PortConfig;
use super::counters::{Count, PortStats};
use super::schedule::TickSchedule;
use super::session::{Event, HeldCommand, Session, TransactionTimes};
use super::{BusError, Frame, SpiBus, TRANSACTION_LEN};
use crate::rig::link::clock::Clock;
use crate::rig::link::counters::{Counter, LinkStats};
use crate::rig::quanser::{Leds, Miso, Mosi};

/// A session driving a panel on a bus.
pub struct PanelDriver<C: Clock> {
    bus: Box<dyn SpiBus>,
    clock: C,
    session: Session,
    schedule: Option<TickSchedule>,
    counters: PortStats,
    link: LinkStats,
    last_times: Option<TransactionTimes>,
    answer_timeout: std::time::Duration,
}

impl<C: Clock> std::fmt::Debug for PanelDriver<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PanelDriver")
            .field("session", &self.session)
            .finish_non_exhaustive()
    }
}

impl<C: Clock> PanelDriver<C> {
    /// A driver for `bus`, counting on fresh counters.
    pub fn new(bus: Box<dyn SpiBus>, cfg: PortConfig, clock: C) -> Self {
        Self::with_stats(bus, cfg, clock, PortStats::default(), LinkStats::default())
    }

    /// A driver counting on the given handles (shared with a port's other side).
    pub fn with_stats(
        bus: Box<dyn SpiBus>,
        cfg: PortConfig,
        clock: C,
        counters: PortStats,
        link: LinkStats,
    ) -> Self {
        PanelDriver {
            bus,
            clock,
            answer_timeout: cfg.answer_timeout(),
            session: Session::new(cfg, counters.clone(), link.clone()),
            schedule: None,
            counters,
            link,
            last_times: None,
        }
    }

    /// The same, waiting `timeout` for each answer instead of
    /// [`ANSWER_TIMEOUT_PERIODS`](super::config::ANSWER_TIMEOUT_PERIODS) periods (a
    /// bring-up tool that is not closing a loop can afford to wait).
    pub fn with_answer_timeout(mut self, timeout: std::time::Duration) -> Self {
        self.answer_timeout = timeout;
        self
    }

    /// The session (to say hello, to hold a command, to take its events).
    pub fn session(&mut self) -> &mut Session {
        &mut self.session
    }

    /// The session's configuration.
    pub fn session_config(&self) -> &PortConfig {
        self.session.config()
    }

    /// The last answer with both module IDs right, raw.
    pub fn last_answer(&self) -> &Miso {
        self.session.last_answer()
    }

    /// The port's counters.
    pub fn counters(&self) -> &PortStats {
        &self.counters
    }

    /// The link counters (frames and bytes each way).
    pub fn link_stats(&self) -> &LinkStats {
        &self.link
    }

    /// The clock.
    pub fn clock(&mut self) -> &mut C {
        &mut self.clock
    }

    /// When the last transaction began and ended.
    pub fn last_times(&self) -> Option<TransactionTimes> {
        self.last_times
    }

    fn transfer(&mut self, mosi: &Mosi) -> Result<Frame, BusError> {
        let out = mosi.encode();
        let mut miso = [0u8; TRANSACTION_LEN];
        self.counters.bump(Count::transactions);
        self.link.bump(Counter::frames_out);
        self.link.add(Counter::bytes_out, out.len() as u64);
        let timeout = self.answer_timeout;
        self.bus.transfer(&out, &mut miso, timeout)?;
        self.link.bump(Counter::frames_in);
        self.link.add(Counter::bytes_in, miso.len() as u64);
        Ok(miso)
    }

    /// The first transaction: both amplifiers off, whatever a previous run left them
    /// at; its answer, unchecked (`None` if it came late: the ticks will tell). The
    /// schedule starts when it ends.
    pub fn start(&mut self) -> Result<Option<Miso>, BusError> {
        let answer = match self.transfer(&Mosi::off(Leds::BLUE)) {
            Ok(bytes) => Some(Miso::decode(&bytes)),
            Err(BusError::Timeout(_)) => {
                self.counters.bump(Count::no_answer);
                None
            }
            Err(e) => return Err(e),
        };
        let now = self.clock.now_ns();
        let period = self.session.config().period_ns();
        self.schedule = Some(TickSchedule::start(period, now));
        Ok(answer)
    }

    /// Sleeps until the next tick is due.
    pub fn wait(&mut self) {
        let due = self.schedule().due_ns();
        self.clock.sleep_until_ns(due);
    }

    fn schedule(&mut self) -> &mut TickSchedule {
        if self.schedule.is_none() {
            let now = self.clock.now_ns();
            self.schedule = Some(TickSchedule::start(self.session.config().period_ns(), now));
        }
        self.schedule.as_mut().expect("just set")
    }

    /// This tick's transaction with the command `held()` returns (read once before the
    /// transaction and once after, for a fault raised by its answer), and its timing
    /// judged. An error other than a late answer ends the link.
    pub fn exchange(&mut self, mut held: impl FnMut() -> HeldCommand) -> Result<(), BusError> {
        self.schedule();
        self.session.command(held());
        let mosi = self.session.transmit();
        let started_ns = self.clock.now_ns();
        let result = self.transfer(&mosi);
        let times = TransactionTimes {
            started_ns,
            ended_ns: self.clock.now_ns(),
        };
        self.last_times = Some(times);
        self.session.command(held());
        let answered = match result {
            Ok(miso) => {
                self.session.receive(Some(&miso), times);
                true
            }
            Err(BusError::Timeout(_)) => {
                self.session.receive(None, times);
                false
            }
            Err(e) => return Err(e),
        };
        let outcome = self.schedule().after(times.ended_ns, answered);
        self.session.ticked(outcome);
        Ok(())
    }

    /// [`PanelDriver::wait`], then [`PanelDriver::exchange`].
    pub fn tick(&mut self, held: impl FnMut() -> HeldCommand) -> Result<(), BusError> {
        self.wait();
        self.exchange(held)
    }

    /// The next event for the daemon.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.session.poll_event()
    }
}

impl<C: Clock> Drop for PanelDriver<C> {
    fn drop(&mut self) {
        // The last transaction, whatever ended the driver (including a panic).
        let out = Mosi::off(Leds::BLUE).encode();
        let mut miso = [0u8; TRANSACTION_LEN];
        self.counters.bump(Count::transactions);
        self.link.bump(Counter::frames_out);
        let timeout = self.answer_timeout;
        let _ = self.bus.final_transfer(&out, &mut miso, timeout);
    }
}
