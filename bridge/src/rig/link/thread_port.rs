//! What the two ports that run a thread of their own (the SPI panel's and the HIL
//! board's) share: the command held for the thread's next exchange, the daemon's side
//! of the hand-over, and the process-wide panic hook that switches every live port's
//! amplifiers off.
//!
//! On a panic anywhere, every live port is asked to stop, and the hook waits for each
//! one's last write (0 V, amplifiers off) before the panic goes on; a panic in a port's
//! own thread is not waited for (its unwinding does that write).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Once, OnceLock, Weak};
use std::thread::{self, ThreadId};
use std::time::Duration;

use tokio::sync::mpsc;

use super::LinkError;
use super::counters::Counter;
use super::port::{Accounting, Received};
use crate::rig::proto::Message;

/// How long the hook waits for each port's last write (a HIL write over USB included).
const WAIT: Duration = Duration::from_millis(500);

/// The daemon's latest command, as the port holds it for the next exchange.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HeldCommand {
    /// Commands received so far (a generation number: a fault is cleared only by a
    /// disabled command newer than it).
    pub count: u64,
    /// Pitch axis voltage (mV).
    pub pitch_mv: i16,
    /// Yaw axis voltage (mV).
    pub yaw_mv: i16,
    /// Amplifiers enabled.
    pub enable: bool,
}

/// What the daemon hands the port's thread: the latest command and a pending hello.
#[derive(Debug, Default)]
pub(crate) struct Mailbox {
    held: Mutex<HeldCommand>,
    hello: AtomicBool,
}

impl Mailbox {
    /// `Hello` asks for a session; a command is held (latest wins); anything else is
    /// not for a device.
    fn post(&self, msg: &Message) {
        match msg {
            Message::Hello(_) => self.hello.store(true, Ordering::Release),
            Message::Command(c) => {
                let mut held = lock(&self.held);
                *held = HeldCommand {
                    count: held.count + 1,
                    pitch_mv: c.pitch_mv,
                    yaw_mv: c.yaw_mv,
                    enable: c.enable,
                };
            }
            _ => {}
        }
    }

    /// Whether a hello came since the last call.
    pub(crate) fn take_hello(&self) -> bool {
        self.hello.swap(false, Ordering::AcqRel)
    }

    /// The latest command.
    pub(crate) fn held(&self) -> HeldCommand {
        *lock(&self.held)
    }
}

/// What the panic hook and a port's thread share.
#[derive(Debug, Default)]
pub(crate) struct StopFlags {
    /// Asked to stop.
    pub stop: AtomicBool,
    /// Stopped: the last write is done.
    pub stopped: AtomicBool,
    /// The port's thread (the hook does not wait for a panicking thread itself).
    pub thread: OnceLock<ThreadId>,
}

/// The daemon's side of a port thread: its counters and the thread's messages coming
/// back.
#[derive(Debug)]
pub(crate) struct PortEnd {
    pub(crate) acct: Accounting,
    rx: mpsc::Receiver<Result<Received, LinkError>>,
}

/// Where the port's thread sends its messages.
pub(crate) type Sender = mpsc::Sender<Result<Received, LinkError>>;

/// Messages to the daemon in flight before samples are dropped (and counted).
const QUEUE: usize = 256;

impl PortEnd {
    /// A new end, and where its thread sends.
    pub(crate) fn new() -> (PortEnd, Sender) {
        let (tx, rx) = mpsc::channel(QUEUE);
        let end = PortEnd {
            acct: Accounting::default(),
            rx,
        };
        (end, tx)
    }

    /// Hands a message to the thread (see [`Mailbox`]); a stopped port is closed.
    pub(crate) fn send(
        &self,
        flags: &StopFlags,
        mailbox: &Mailbox,
        msg: &Message,
    ) -> Result<(), LinkError> {
        self.acct.stats.bump(Counter::messages_out);
        if flags.stopped.load(Ordering::Acquire) {
            return Err(LinkError::Closed);
        }
        mailbox.post(msg);
        Ok(())
    }

    /// A message the thread has sent, if any, without waiting (for tests).
    #[cfg(test)]
    pub(crate) fn try_recv(&mut self) -> Option<Result<Received, LinkError>> {
        self.rx.try_recv().ok()
    }

    /// The thread's next message. Cancel-safe.
    pub(crate) async fn recv(&mut self) -> Result<Received, LinkError> {
        let r = self.rx.recv().await.unwrap_or(Err(LinkError::Closed))?;
        // Counted here, as every port counts: a sample the thread skipped (a missed
        // deadline, an unanswered exchange) is a gap in the samples' numbers.
        self.acct.delivered(&r.msg);
        Ok(r)
    }
}

/// Marks a port stopped when dropped: after the thread's last write, however the
/// thread ends.
pub(crate) struct MarkStopped(pub(crate) Arc<StopFlags>);

impl Drop for MarkStopped {
    fn drop(&mut self) {
        self.0.stopped.store(true, Ordering::Release);
    }
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic elsewhere must not stop the motors from being switched off.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn live_ports() -> MutexGuard<'static, Vec<Weak<StopFlags>>> {
    static PORTS: Mutex<Vec<Weak<StopFlags>>> = Mutex::new(Vec::new());
    let mut ports = lock(&PORTS);
    ports.retain(|p| p.strong_count() > 0);
    ports
}

/// Puts a port under the hook (installing it the first time).
pub(crate) fn register(port: &Arc<StopFlags>) {
    install();
    live_ports().push(Arc::downgrade(port));
}

fn install() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let me = thread::current().id();
            let ports: Vec<Arc<StopFlags>> =
                live_ports().iter().filter_map(Weak::upgrade).collect();
            for p in &ports {
                p.stop.store(true, Ordering::Release);
            }
            let waits = WAIT.as_millis();
            for p in ports.iter().filter(|p| p.thread.get() != Some(&me)) {
                for _ in 0..waits {
                    if p.stopped.load(Ordering::Acquire) {
                        break;
                    }
                    thread::sleep(Duration::from_millis(1));
                }
            }
            previous(info);
        }));
    });
}
