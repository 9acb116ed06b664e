//! The host's clock as a host-clocked port sees it: monotonic nanoseconds and a sleep to
//! an absolute deadline. A trait, so that the port's logic runs on a scripted clock in
//! tests and on `CLOCK_MONOTONIC` for real.

use nix::errno::Errno;
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};

/// Monotonic time (ns) and sleeping until a point of it.
pub trait Clock {
    /// Now (ns, from an arbitrary origin; never goes back).
    fn now_ns(&mut self) -> i64;
    /// Returns at `at_ns` or later (at once when it has passed).
    fn sleep_until_ns(&mut self, at_ns: i64);
}

/// `CLOCK_MONOTONIC`, with `clock_nanosleep(TIMER_ABSTIME)`: a sleep to an absolute
/// deadline does not drift by the time spent between ticks.
#[derive(Debug, Clone, Copy, Default)]
pub struct Monotonic;

impl Clock for Monotonic {
    fn now_ns(&mut self) -> i64 {
        let t = clock_gettime(ClockId::CLOCK_MONOTONIC).unwrap_or(TimeSpec::new(0, 0));
        t.tv_sec() * 1_000_000_000 + t.tv_nsec()
    }

    fn sleep_until_ns(&mut self, at_ns: i64) {
        let t = TimeSpec::new(
            at_ns.div_euclid(1_000_000_000),
            at_ns.rem_euclid(1_000_000_000),
        );
        loop {
            match clock_nanosleep(
                ClockId::CLOCK_MONOTONIC,
                ClockNanosleepFlags::TIMER_ABSTIME,
                &t,
            ) {
                Err(Errno::EINTR) => continue,
                _ => return,
            }
        }
    }
}
