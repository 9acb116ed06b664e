//! The tick scheduler: absolute deadlines one period apart, and what a transaction's end
//! means for them. Pure arithmetic on the host clock's nanoseconds.

/// Where the next tick is due.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickSchedule {
    period_ns: i64,
    next_ns: i64,
}

/// What one transaction did to the schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickOutcome {
    /// Ticks the sample clock moves on: one, plus those a late transaction skipped.
    pub ticks: u64,
    /// Deadlines missed: 0 on time; at least 1 for a late or unanswered transaction.
    pub missed: u32,
}

impl TickSchedule {
    /// The first tick due at `now_ns`.
    pub fn start(period_ns: i64, now_ns: i64) -> TickSchedule {
        TickSchedule {
            period_ns,
            next_ns: now_ns,
        }
    }

    /// When the next transaction is due.
    pub fn due_ns(&self) -> i64 {
        self.next_ns
    }

    /// One period.
    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }

    /// The transaction of the tick due ended at `ended_ns`, answered or not. Judged
    /// where it ended: one that ends after the next tick was due skips the ticks it
    /// overran (the clock stays on its grid); one without an answer did not make its
    /// deadline either.
    pub fn after(&mut self, ended_ns: i64, answered: bool) -> TickOutcome {
        self.next_ns += self.period_ns;
        let late = if ended_ns > self.next_ns {
            (ended_ns - self.next_ns) / self.period_ns + 1
        } else {
            0
        };
        self.next_ns += late * self.period_ns;
        let missed = if late > 0 || !answered {
            u32::try_from(late.max(1)).unwrap_or(u32::MAX)
        } else {
            0
        };
        TickOutcome {
            ticks: 1 + late as u64,
            missed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_time_late_and_unanswered() {
        let mut s = TickSchedule::start(1_000, 10_000);
        assert_eq!(s.due_ns(), 10_000);
        // Ends within its period: on time, the next one a period on.
        assert_eq!(
            s.after(10_900, true),
            TickOutcome {
                ticks: 1,
                missed: 0
            }
        );
        assert_eq!(s.due_ns(), 11_000);
        // Ends exactly at the next deadline: still on time.
        assert_eq!(
            s.after(12_000, true),
            TickOutcome {
                ticks: 1,
                missed: 0
            }
        );
        // Ends 2.5 periods after the next deadline (due 12 000, next 13 000, ended
        // 15 500): three ticks skipped, the grid kept.
        assert_eq!(
            s.after(15_500, true),
            TickOutcome {
                ticks: 4,
                missed: 3
            }
        );
        assert_eq!(s.due_ns(), 16_000);
        // Unanswered within its period: one deadline missed, no tick skipped.
        assert_eq!(
            s.after(16_200, false),
            TickOutcome {
                ticks: 1,
                missed: 1
            }
        );
        assert_eq!(s.due_ns(), 17_000);
    }
}
