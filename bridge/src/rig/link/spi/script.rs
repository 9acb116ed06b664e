//! A scripted panel for tests, in the manner of embedded-hal-mock: the exchanges the
//! host is expected to clock, in order (the MOSI it must send, the answer, how long the
//! transaction takes), on a clock that moves only when the host sleeps or a transaction
//! takes time. [`Script::done`] checks at the end that every exchange happened as
//! scripted and nothing else did.
//!
//! ```
//! use aero_bridge::rig::link::spi::config::PortConfig;
//! use aero_bridge::rig::link::spi::driver::PanelDriver;
//! use aero_bridge::rig::link::spi::script::{Exchange, Script};
//! use aero_bridge::rig::quanser::{Leds, Miso, Mosi};
//!
//! let panel = Miso { base_id: 772, core_id: 775, ..Miso::default() };
//! let script = Script::new();
//! script.expect(Exchange::answer(Mosi::off(Leds::BLUE), panel)); // the first
//! script.expect(Exchange::answer(Mosi::off(Leds::BLUE), panel)); // the last, on drop
//! let mut driver = PanelDriver::new(script.bus(), PortConfig::default(), script.clock());
//! driver.start().unwrap();
//! drop(driver);
//! script.done();
//! ```

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use super::{BusError, BusResult, Frame, SpiBus};
use crate::rig::link::clock::Clock;
use crate::rig::quanser::{Miso, Mosi};

/// What the scripted panel does with one transaction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    /// Answers these bytes.
    Bytes(Frame),
    /// No answer: the transaction waits its whole timeout, then times out.
    Silent,
    /// The peer went away.
    Closed,
}

/// One expected transaction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    /// The MOSI the host must send (`None`: any).
    pub mosi: Option<Mosi>,
    /// What comes back.
    pub reply: Reply,
    /// How long the transaction takes (ns of the scripted clock) when answered.
    pub takes_ns: i64,
}

/// How long an answered transaction takes unless scripted otherwise: 51 bytes at 1 MHz.
pub const DEFAULT_TAKES_NS: i64 = 410_000;

impl Exchange {
    /// `mosi` expected, `miso` answered.
    pub fn answer(mosi: Mosi, miso: Miso) -> Exchange {
        Exchange {
            mosi: Some(mosi),
            reply: Reply::Bytes(miso.encode()),
            takes_ns: DEFAULT_TAKES_NS,
        }
    }

    /// Any MOSI, `miso` answered.
    pub fn any(miso: Miso) -> Exchange {
        Exchange {
            mosi: None,
            ..Exchange::answer(Mosi::off(Default::default()), miso)
        }
    }

    /// `mosi` expected, these bytes answered (e.g. a floating bus's 0xFF).
    pub fn bytes(mosi: Mosi, bytes: Frame) -> Exchange {
        Exchange {
            mosi: Some(mosi),
            reply: Reply::Bytes(bytes),
            takes_ns: DEFAULT_TAKES_NS,
        }
    }

    /// `mosi` expected, no answer.
    pub fn silent(mosi: Mosi) -> Exchange {
        Exchange {
            reply: Reply::Silent,
            ..Exchange::bytes(mosi, [0; super::TRANSACTION_LEN])
        }
    }

    /// `mosi` expected, then the peer is gone.
    pub fn closed(mosi: Mosi) -> Exchange {
        Exchange {
            reply: Reply::Closed,
            ..Exchange::bytes(mosi, [0; super::TRANSACTION_LEN])
        }
    }

    /// The same, taking `d` of the scripted clock (a slow answer, a host stopped in
    /// mid-transaction).
    pub fn taking(self, d: Duration) -> Exchange {
        Exchange {
            takes_ns: i64::try_from(d.as_nanos()).unwrap_or(i64::MAX),
            ..self
        }
    }
}

#[derive(Debug, Default)]
struct State {
    now_ns: i64,
    expected: VecDeque<Exchange>,
    /// Transactions clocked so far.
    clocked: usize,
    /// Every MOSI sent, in order.
    sent: Vec<Mosi>,
    failures: Vec<String>,
}

/// The script: shared by its bus, its clock and the test.
#[derive(Debug, Clone, Default)]
pub struct Script(Arc<Mutex<State>>);

impl Script {
    /// An empty script at time 0.
    pub fn new() -> Script {
        Script::default()
    }

    fn state(&self) -> MutexGuard<'_, State> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Appends an expected exchange.
    pub fn expect(&self, e: Exchange) -> &Script {
        self.state().expected.push_back(e);
        self
    }

    /// Appends `n` copies of `e`.
    pub fn expect_n(&self, n: usize, e: Exchange) -> &Script {
        self.state().expected.extend(std::iter::repeat_n(e, n));
        self
    }

    /// The bus the host clocks.
    pub fn bus(&self) -> Box<dyn SpiBus> {
        Box::new(ScriptedBus(self.clone()))
    }

    /// The clock the host keeps time by.
    pub fn clock(&self) -> ScriptedClock {
        ScriptedClock(self.clone())
    }

    /// The scripted clock now (ns).
    pub fn now_ns(&self) -> i64 {
        self.state().now_ns
    }

    /// Moves the clock on by `d` (a host stopped between two calls).
    pub fn advance(&self, d: Duration) {
        self.state().now_ns += i64::try_from(d.as_nanos()).unwrap_or(i64::MAX);
    }

    /// Every MOSI sent so far.
    pub fn sent(&self) -> Vec<Mosi> {
        self.state().sent.clone()
    }

    /// Transactions clocked so far.
    pub fn clocked(&self) -> usize {
        self.state().clocked
    }

    /// Exchanges scripted and not yet clocked.
    pub fn pending(&self) -> usize {
        self.state().expected.len()
    }

    /// Panics unless every scripted exchange was clocked, as scripted, and nothing
    /// more.
    #[track_caller]
    pub fn done(&self) {
        let s = self.state();
        let mut problems = s.failures.clone();
        if !s.expected.is_empty() {
            problems.push(format!(
                "{} scripted exchange(s) not clocked, the next {:?}",
                s.expected.len(),
                s.expected.front()
            ));
        }
        assert!(problems.is_empty(), "script: {}", problems.join("; "));
    }
}

/// The script's bus.
#[derive(Debug)]
pub struct ScriptedBus(Script);

impl SpiBus for ScriptedBus {
    fn transfer(&mut self, mosi: &Frame, miso: &mut Frame, timeout: Duration) -> BusResult {
        let mut s = self.0.state();
        let sent = Mosi::decode(mosi);
        let n = s.clocked;
        s.clocked += 1;
        s.sent.push(sent);
        let Some(e) = s.expected.pop_front() else {
            s.failures
                .push(format!("transaction {n} not scripted: {sent:?}"));
            return Err(BusError::Closed);
        };
        if let Some(want) = e.mosi
            && want != sent
        {
            s.failures
                .push(format!("transaction {n}: sent {sent:?}, expected {want:?}"));
        }
        match e.reply {
            Reply::Bytes(b) => {
                s.now_ns += e.takes_ns;
                *miso = b;
                Ok(())
            }
            Reply::Silent => {
                s.now_ns += i64::try_from(timeout.as_nanos()).unwrap_or(i64::MAX);
                Err(BusError::Timeout(timeout))
            }
            Reply::Closed => Err(BusError::Closed),
        }
    }
}

/// The script's clock: it moves when the host sleeps to a deadline, and by the time
/// each transaction takes.
#[derive(Debug, Clone)]
pub struct ScriptedClock(Script);

impl Clock for ScriptedClock {
    fn now_ns(&mut self) -> i64 {
        self.0.state().now_ns
    }

    fn sleep_until_ns(&mut self, at_ns: i64) {
        let mut s = self.0.state();
        s.now_ns = s.now_ns.max(at_ns);
    }
}
