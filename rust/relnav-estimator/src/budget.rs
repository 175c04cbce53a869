//! Rate budgets: at most so many warnings logged (or refusals answered) a second, the rest
//! counted and summarised once the second is over, so that a flood of bad payloads can grow
//! neither the log nor the estimator's own traffic without bound.

use std::time::{Duration, Instant};

use tracing::warn;

/// At most `per_s` warnings a second; the others are counted, and the count is logged once
/// the second is over (so a flood of bad payloads cannot grow the log without bound).
#[derive(Debug, Clone)]
pub struct LogBudget {
    per_s: u32,
    /// What is held back, for the summary line.
    what: &'static str,
    window_start: Option<Instant>,
    used: u32,
    suppressed: u64,
}

impl LogBudget {
    /// At most `per_s` warnings a second (0: no limit).
    pub fn new(per_s: u32) -> Self {
        Self { per_s, what: "log budget: {n} similar warnings not logged", window_start: None, used: 0, suppressed: 0 }
    }

    /// At most `per_s` refusals answered a second (0: no limit).
    pub fn answers(per_s: u32) -> Self {
        Self { what: "answer budget: {n} refusals not answered", ..Self::new(per_s) }
    }

    /// May a warning be logged now? (`per_s == 0`: no limit.)
    pub fn allow(&mut self, now: Instant) -> bool {
        if self.per_s == 0 {
            return true;
        }
        self.roll(now);
        if self.used < self.per_s {
            self.used += 1;
            true
        } else {
            self.suppressed += 1;
            false
        }
    }

    /// Start a new one-second window if the current one is over, reporting what it held
    /// back; returns how many warnings that was.
    pub fn roll(&mut self, now: Instant) -> u64 {
        let start = *self.window_start.get_or_insert(now);
        if now.duration_since(start) < Duration::from_secs(1) {
            return 0;
        }
        let n = std::mem::take(&mut self.suppressed);
        if n > 0 {
            let what = self.what.replace("{n}", &n.to_string());
            warn!(suppressed = n, per_s = self.per_s, "{what} in the last second");
        }
        self.window_start = Some(now);
        self.used = 0;
        n
    }
}
