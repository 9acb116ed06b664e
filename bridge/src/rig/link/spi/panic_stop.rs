//! The process-wide panic hook: on a panic anywhere, every live SPI port switches its
//! amplifiers off before the panic goes on (its thread does, within a period; a panic in
//! a port's own thread does it while unwinding).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Once, OnceLock, Weak};
use std::thread::{self, ThreadId};
use std::time::Duration;

/// How long the hook waits for each port's last transaction.
const WAIT: Duration = Duration::from_millis(200);

/// What the hook and a port's thread share.
#[derive(Debug, Default)]
pub(crate) struct StopFlags {
    /// Asked to stop.
    pub stop: AtomicBool,
    /// Stopped: the last transaction is done.
    pub stopped: AtomicBool,
    /// The port's thread (the hook does not wait for a panicking thread itself).
    pub thread: OnceLock<ThreadId>,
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
