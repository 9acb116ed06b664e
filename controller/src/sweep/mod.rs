//! `aero sweep`'s library: N closed-loop runs of the one loop over randomised
//! plants, in parallel, in shards for a cluster's scheduler, and what they measure.
//!
//! - [`spread`]: the `[spread]` file (what is randomised and how), defaults built in.
//! - [`draw`]: one run's plant from the sweep's seed and the run's index.
//! - [`driver`]: the runs on a pool of workers, results in index order, stoppable
//!   between runs.
//! - [`stats`]: a run's result row and the summary, gathered one run at a time.
//! - [`shard`]: which runs a shard runs, and the shard a scheduler's task is.
//! - [`part`]: a shard's part (what identifies its sweep) and the merge's check.

pub mod draw;
pub mod driver;
pub mod part;
pub mod shard;
pub mod spread;
pub mod stats;

pub use draw::{default_base, identifiable_gains, run_seed};
pub use driver::{Outcome, Plan, SweepError};
pub use part::{MergeError, PartHeader, SweepId};
pub use shard::{FromScheduler, Shard, ShardError};
pub use spread::{Spread, SpreadError};
pub use stats::{RunResult, Summary, Tally, summarise};
