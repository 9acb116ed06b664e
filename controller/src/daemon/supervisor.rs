//! The rig link's life, as a state machine without I/O: closed → handshake →
//! streaming, and back-off between attempts. The daemon asks it when to wake up next
//! ([`LinkSupervisor::deadline`]) and what to do then ([`LinkSupervisor::on_deadline`]),
//! and tells it what happened (a link opened or failed, device info, a sample).

use std::time::Duration;

use tokio::time::Instant;

use super::config::LinkConfig;

/// Where the link is, for logs and tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// No link open; opening one is due.
    Closed,
    /// Hello sent; waiting for device info.
    Handshake,
    /// Samples flowing (or late: see [`LinkSupervisor::sample_late`]).
    Streaming,
    /// No link open; waiting before the next attempt.
    BackOff,
}

/// What the daemon must do when the deadline passes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Due {
    /// Open the link (then report [`LinkSupervisor::opened`] or
    /// [`LinkSupervisor::open_failed`]).
    Open,
    /// Send Hello again; `still_asking_every` is set once, when the resends reach their
    /// slowest pace (worth a warning).
    Hello {
        still_asking_every: Option<Duration>,
    },
    /// No sample for this long: the controller's sample timeout.
    SampleTimeout { silent: Duration },
    /// Silent for so long that the device may have restarted: send Hello again.
    Rehandshake,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Closed,
    Handshake { resend_at: Instant },
    Streaming { last: Instant, late: bool },
    BackOff { until: Instant },
}

/// The timeouts and back-off a [`LinkSupervisor`] runs on, from `[link]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisorTiming {
    pub backoff_min: Duration,
    pub backoff_max: Duration,
    pub handshake_timeout: Duration,
    pub sample_timeout: Duration,
    pub link_lost: Duration,
}

impl SupervisorTiming {
    /// The one reading of `[link]`'s timing for the supervisor.
    pub fn of(cfg: &LinkConfig) -> Self {
        let [min, max] = cfg.reconnect_backoff_ms.map(Duration::from_millis);
        SupervisorTiming {
            backoff_min: min,
            backoff_max: max,
            handshake_timeout: Duration::from_millis(cfg.handshake_timeout_ms),
            sample_timeout: Duration::from_secs_f64(cfg.sample_timeout_ms / 1000.0),
            link_lost: Duration::from_millis(cfg.link_lost_ms),
        }
    }
}

/// See the module docs.
#[derive(Debug, Clone)]
pub struct LinkSupervisor {
    state: State,
    /// The next wait between attempts; doubles up to `backoff_max`, reset by device info.
    backoff: Duration,
    backoff_min: Duration,
    backoff_max: Duration,
    handshake_timeout: Duration,
    sample_timeout: Duration,
    link_lost: Duration,
    /// A link has been open before (the next open is a reconnection).
    ever_opened: bool,
}

impl LinkSupervisor {
    /// Starts closed (the first deadline is now).
    pub fn new(cfg: &LinkConfig) -> Self {
        let timing = SupervisorTiming::of(cfg);
        LinkSupervisor {
            state: State::Closed,
            backoff: timing.backoff_min,
            backoff_min: timing.backoff_min,
            backoff_max: timing.backoff_max,
            handshake_timeout: timing.handshake_timeout,
            sample_timeout: timing.sample_timeout,
            link_lost: timing.link_lost,
            ever_opened: false,
        }
    }

    /// Takes a new config's timing from now on, wherever the link is: the next
    /// deadline follows the new timeouts (the back-off stays within the new bounds).
    pub fn retime(&mut self, cfg: &LinkConfig) {
        let t = SupervisorTiming::of(cfg);
        self.backoff_min = t.backoff_min;
        self.backoff_max = t.backoff_max;
        self.backoff = self
            .backoff
            .clamp(t.backoff_min, t.backoff_max.max(t.backoff_min));
        self.handshake_timeout = t.handshake_timeout;
        self.sample_timeout = t.sample_timeout;
        self.link_lost = t.link_lost;
    }

    /// The timing it runs on.
    pub fn timing(&self) -> SupervisorTiming {
        SupervisorTiming {
            backoff_min: self.backoff_min,
            backoff_max: self.backoff_max,
            handshake_timeout: self.handshake_timeout,
            sample_timeout: self.sample_timeout,
            link_lost: self.link_lost,
        }
    }

    /// Where the link is.
    pub fn state(&self) -> LinkState {
        match self.state {
            State::Closed => LinkState::Closed,
            State::Handshake { .. } => LinkState::Handshake,
            State::Streaming { .. } => LinkState::Streaming,
            State::BackOff { .. } => LinkState::BackOff,
        }
    }

    /// Samples are flowing and none is late: the rig may be armed.
    pub fn healthy(&self) -> bool {
        matches!(self.state, State::Streaming { late: false, .. })
    }

    /// The wait between attempts now.
    pub fn backoff(&self) -> Duration {
        self.backoff
    }

    /// When [`on_deadline`](Self::on_deadline) is due; `now` for a closed link.
    pub fn deadline(&self, now: Instant) -> Instant {
        match self.state {
            State::Closed => now,
            State::Handshake { resend_at } => resend_at,
            State::Streaming { last, late: false } => last + self.sample_timeout,
            State::Streaming { last, late: true } => last + self.link_lost,
            State::BackOff { until } => until,
        }
    }

    /// The deadline passed: what to do.
    pub fn on_deadline(&mut self, now: Instant) -> Due {
        match self.state {
            State::Closed | State::BackOff { .. } => Due::Open,
            State::Handshake { .. } => {
                // No answer: ask again, slower each time, so a dead device is not flooded.
                let reached_max =
                    self.backoff < self.backoff_max && self.backoff * 2 >= self.backoff_max;
                self.state = State::Handshake {
                    resend_at: now + self.backoff,
                };
                self.grow_backoff();
                Due::Hello {
                    still_asking_every: reached_max.then_some(self.backoff_max),
                }
            }
            State::Streaming { last, late: false } => {
                self.state = State::Streaming { last, late: true };
                Due::SampleTimeout { silent: now - last }
            }
            State::Streaming { late: true, .. } => {
                self.state = State::Handshake {
                    resend_at: now + self.handshake_timeout,
                };
                Due::Rehandshake
            }
        }
    }

    /// A link was opened (and Hello sent on it). True if it is a reconnection.
    pub fn opened(&mut self, now: Instant) -> bool {
        self.state = State::Handshake {
            resend_at: now + self.handshake_timeout,
        };
        std::mem::replace(&mut self.ever_opened, true)
    }

    /// Opening failed, or the open link failed: wait, then try again.
    pub fn open_failed(&mut self, now: Instant) {
        self.state = State::BackOff {
            until: now + self.backoff,
        };
        self.grow_backoff();
    }

    /// The open link failed: close it and wait before reopening. Unlike a failed open,
    /// the wait does not grow (the link worked).
    pub fn lost(&mut self, now: Instant) {
        self.state = State::BackOff {
            until: now + self.backoff,
        };
    }

    /// Device info arrived: streaming, and the back-off starts over.
    pub fn on_info(&mut self, now: Instant) {
        self.state = State::Streaming {
            last: now,
            late: false,
        };
        self.backoff = self.backoff_min;
    }

    /// A sample was taken.
    pub fn on_sample(&mut self, now: Instant) {
        self.state = State::Streaming {
            last: now,
            late: false,
        };
    }

    /// In the handshake (a sample there is from before it, unless the device is known).
    pub fn in_handshake(&self) -> bool {
        matches!(self.state, State::Handshake { .. })
    }

    fn grow_backoff(&mut self) {
        self.backoff = (self.backoff * 2).min(self.backoff_max);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A supervisor whose link opened and did its handshake at `t0`.
    fn greeted(t0: Instant) -> LinkSupervisor {
        let mut s = LinkSupervisor::new(&cfg());
        s.opened(t0);
        s.on_info(t0);
        s
    }

    fn cfg() -> LinkConfig {
        LinkConfig {
            sample_timeout_ms: 20.0,
            handshake_timeout_ms: 250,
            link_lost_ms: 500,
            reconnect_backoff_ms: [50, 400],
            ..LinkConfig::default()
        }
    }

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_failing_open_backs_off_doubling_up_to_the_cap() {
        let t0 = Instant::now();
        let mut s = LinkSupervisor::new(&cfg());
        assert_eq!(s.state(), LinkState::Closed);
        assert_eq!(s.deadline(t0), t0);
        let mut now = t0;
        let mut waits = Vec::new();
        for _ in 0..6 {
            assert_eq!(s.on_deadline(now), Due::Open);
            s.open_failed(now);
            assert_eq!(s.state(), LinkState::BackOff);
            let next = s.deadline(now);
            waits.push((next - now).as_millis());
            now = next;
        }
        assert_eq!(waits, [50, 100, 200, 400, 400, 400]);
    }

    #[test]
    fn an_unanswered_hello_is_repeated_ever_slower_and_warned_about_once() {
        let t0 = Instant::now();
        let mut s = LinkSupervisor::new(&cfg());
        assert!(!s.opened(t0), "the first open is no reconnection");
        assert_eq!(s.state(), LinkState::Handshake);
        let mut now = s.deadline(t0);
        assert_eq!(now - t0, 250 * MS, "the handshake timeout");
        let mut gaps = Vec::new();
        let mut warnings = 0;
        for _ in 0..5 {
            let Due::Hello { still_asking_every } = s.on_deadline(now) else {
                panic!("expected a Hello");
            };
            warnings += usize::from(still_asking_every.is_some());
            let next = s.deadline(now);
            gaps.push((next - now).as_millis());
            now = next;
        }
        assert_eq!(gaps, [50, 100, 200, 400, 400]);
        assert_eq!(warnings, 1);
        s.on_info(now);
        assert!(s.healthy());
        assert_eq!(s.backoff(), 50 * MS, "device info resets the back-off");
    }

    #[test]
    fn silence_times_out_then_redoes_the_handshake() {
        let t0 = Instant::now();
        let mut s = greeted(t0);
        s.on_sample(t0 + MS);
        assert_eq!(s.deadline(t0), t0 + 21 * MS);
        assert_eq!(
            s.on_deadline(t0 + 21 * MS),
            Due::SampleTimeout { silent: 20 * MS }
        );
        assert!(!s.healthy() && s.state() == LinkState::Streaming);
        assert_eq!(
            s.deadline(t0),
            t0 + 501 * MS,
            "link_lost after the last sample"
        );
        assert_eq!(s.on_deadline(t0 + 501 * MS), Due::Rehandshake);
        assert!(s.in_handshake());
        // A sample ends the silence.
        s.on_sample(t0 + 600 * MS);
        assert!(s.healthy());
    }

    #[test]
    fn a_new_sample_timeout_sets_the_next_deadline() {
        let t0 = Instant::now();
        let mut s = greeted(t0);
        s.on_sample(t0);
        assert_eq!(s.deadline(t0), t0 + 20 * MS);
        s.retime(&LinkConfig {
            sample_timeout_ms: 150.0,
            ..cfg()
        });
        assert_eq!(s.deadline(t0), t0 + 150 * MS);
        assert_eq!(s.timing().sample_timeout, 150 * MS);
    }

    #[test]
    fn a_lost_link_waits_then_reopens_as_a_reconnection() {
        let t0 = Instant::now();
        let mut s = greeted(t0);
        s.lost(t0 + MS);
        assert_eq!(s.state(), LinkState::BackOff);
        let at = s.deadline(t0);
        assert_eq!(at, t0 + 51 * MS);
        assert_eq!(s.on_deadline(at), Due::Open);
        assert!(s.opened(at), "a reconnection");
        assert_eq!(s.state(), LinkState::Handshake);
    }
}
