//! `aero sweep`'s library: N closed-loop runs of the one loop over randomised
//! plants, in parallel, and what they measure.
//!
//! - [`spread`]: the `[spread]` file (what is randomised and how), defaults built in.
//! - [`draw`]: one run's plant from the sweep's seed and the run's index.
//! - [`driver`]: the runs on a rayon pool, stoppable between runs.
//! - [`stats`]: a run's result row and the summary over all of them.

pub mod draw;
pub mod driver;
pub mod spread;
pub mod stats;

pub use draw::{default_base, identifiable_gains, run_seed};
pub use driver::{Outcome, Plan, SweepError};
pub use spread::{Spread, SpreadError};
pub use stats::{RunResult, Summary, summarise};
