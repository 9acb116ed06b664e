//! How often a refusal is explained in words.
//!
//! Ground stations resend what was refused (QGC resends a PARAM_SET every second,
//! up to five times) and read STATUSTEXTs aloud, so explaining every refusal turns
//! one mistake into a storm of speech. The outcome is always on the wire (the
//! unchanged PARAM_VALUE, the COMMAND_ACK result); the text that says why is sent
//! once per subject per [`Refusals::quiet`].

use std::collections::HashMap;
use std::time::Duration;

use tokio::time::Instant;

/// At most this many subjects are remembered, so a client inventing names cannot
/// grow the table; past it, the oldest entries are forgotten.
const MAX_SUBJECTS: usize = 64;

pub(crate) struct Refusals {
    quiet: Duration,
    last: HashMap<String, Instant>,
}

impl Refusals {
    pub(crate) fn new(quiet: Duration) -> Self {
        Self {
            quiet,
            last: HashMap::new(),
        }
    }

    /// Whether a refusal about `subject` at `now` should be explained.
    pub(crate) fn should_explain(&mut self, subject: &str, now: Instant) -> bool {
        if let Some(t) = self.last.get(subject)
            && now.duration_since(*t) < self.quiet
        {
            return false;
        }
        if self.last.len() >= MAX_SUBJECTS {
            let quiet = self.quiet;
            self.last.retain(|_, t| now.duration_since(*t) < quiet);
            if self.last.len() >= MAX_SUBJECTS
                && let Some(oldest) = self
                    .last
                    .iter()
                    .min_by_key(|(_, t)| **t)
                    .map(|(k, _)| k.clone())
            {
                self.last.remove(&oldest);
            }
        }
        self.last.insert(subject.to_owned(), now);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_explanation_per_subject_per_quiet_period() {
        let t0 = Instant::now();
        let mut r = Refusals::new(Duration::from_secs(5));
        assert!(r.should_explain("CTL_K2", t0));
        assert!(!r.should_explain("CTL_K2", t0 + Duration::from_secs(1)));
        assert!(!r.should_explain("CTL_K2", t0 + Duration::from_secs(3)));
        assert!(r.should_explain("EKF_IDENT", t0 + Duration::from_secs(3)));
        assert!(r.should_explain("CTL_K2", t0 + Duration::from_secs(5)));
    }

    #[test]
    fn invented_subjects_do_not_grow_the_table() {
        let t0 = Instant::now();
        let mut r = Refusals::new(Duration::from_secs(5));
        for i in 0..1000 {
            assert!(r.should_explain(&format!("N{i}"), t0));
        }
        assert!(r.last.len() <= MAX_SUBJECTS);
    }
}
