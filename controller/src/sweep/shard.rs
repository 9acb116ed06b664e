//! A shard of a sweep: which of its runs one process runs, and how a cluster
//! scheduler's task says which shard it is (Slurm array, Kubernetes Indexed Job,
//! HyperQueue). Pure: the environment comes in as a lookup function.

use std::fmt;
use std::ops::Range;

use serde::{Deserialize, Serialize};

/// Shard `index` of `count` (from 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

/// A shard that cannot be taken; the message names the flag or variable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ShardError(pub String);

impl Shard {
    /// Checks `index < count`, `count > 0`.
    pub fn new(index: u64, count: u64) -> Result<Shard, ShardError> {
        if count == 0 {
            return Err(ShardError("a sweep has at least one shard".into()));
        }
        if index >= count {
            return Err(ShardError(format!(
                "shard {index} of {count} does not exist: shards are numbered 0 to {}",
                count - 1
            )));
        }
        Ok(Shard { index, count })
    }

    /// `I/N`, as `--shard` takes it.
    pub fn parse(text: &str) -> Result<Shard, ShardError> {
        let bad = || {
            ShardError(format!(
                "`{text}` is not I/N (shard I of N, from 0: e.g. 2/4)"
            ))
        };
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (i, n) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        Shard::new(i, n)
    }

    /// The runs of this shard in a sweep of `runs`: contiguous blocks whose sizes
    /// differ by at most one, in shard order, together every run once.
    pub fn range(&self, runs: u64) -> Range<u64> {
        let at = |i: u64| (u128::from(i) * u128::from(runs) / u128::from(self.count)) as u64;
        at(self.index)..at(self.index + 1)
    }

    /// The index of the shard of `count` holding run `run` of a sweep of `runs`
    /// (`run < runs`, `count <= runs`).
    pub fn holding(run: u64, runs: u64, count: u64) -> u64 {
        let mut i = (u128::from(run) * u128::from(count) / u128::from(runs.max(1))) as u64;
        let at = |i: u64| Shard { index: i, count }.range(runs);
        while i + 1 < count && at(i).end <= run {
            i += 1;
        }
        while i > 0 && at(i).start > run {
            i -= 1;
        }
        i
    }

    /// The part's directory name, zero-padded so that parts list in order.
    pub fn dir_name(&self) -> String {
        let w = (self.count - 1).to_string().len();
        format!("part-{:0w$}-of-{}", self.index, self.count)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// A shard taken from a scheduler's variables, and what it was taken from.
#[derive(Clone, Debug, PartialEq)]
pub struct FromScheduler {
    pub shard: Shard,
    /// e.g. `Slurm array (SLURM_ARRAY_TASK_ID=3 - SLURM_ARRAY_TASK_MIN=1 of
    /// SLURM_ARRAY_TASK_COUNT=4)`.
    pub source: String,
}

/// The variables read, in the order they are looked at: HyperQueue first, as its
/// workers often run inside a Slurm allocation and inherit its variables.
pub const HQ_TASK_ID: &str = "HQ_TASK_ID";
pub const JOB_COMPLETION_INDEX: &str = "JOB_COMPLETION_INDEX";
pub const SLURM_ARRAY_TASK_ID: &str = "SLURM_ARRAY_TASK_ID";
pub const SLURM_ARRAY_TASK_MIN: &str = "SLURM_ARRAY_TASK_MIN";
pub const SLURM_ARRAY_TASK_MAX: &str = "SLURM_ARRAY_TASK_MAX";
pub const SLURM_ARRAY_TASK_COUNT: &str = "SLURM_ARRAY_TASK_COUNT";
pub const SLURM_ARRAY_TASK_STEP: &str = "SLURM_ARRAY_TASK_STEP";

/// The shard a scheduler's task is, from its variables (`get`), `None` outside
/// one. `shards` is `--shards N`, needed where the scheduler does not say N
/// (Kubernetes, HyperQueue) and checked against it where it does (Slurm).
pub fn from_env(
    get: impl Fn(&str) -> Option<String>,
    shards: Option<u64>,
) -> Result<Option<FromScheduler>, ShardError> {
    let number =
        |name: &str| -> Result<Option<u64>, ShardError> {
            match get(name) {
                None => Ok(None),
                Some(v) => v.trim().parse().map(Some).map_err(|_| {
                    ShardError(format!("{name}={v} is not a non-negative whole number"))
                }),
            }
        };
    let need_count = |name: &str, id: u64, what: &str| -> Result<u64, ShardError> {
        shards.ok_or_else(|| {
            ShardError(format!(
                "{name}={id} is set but {what} does not say how many tasks there are: \
                 add --shards N"
            ))
        })
    };
    let taken = |index: u64, count: u64, source: String| match Shard::new(index, count) {
        Ok(shard) => Ok(Some(FromScheduler { shard, source })),
        Err(e) => Err(ShardError(format!("{source}: {e}"))),
    };
    if let Some(id) = number(HQ_TASK_ID)? {
        let n = need_count(HQ_TASK_ID, id, "HyperQueue")?;
        return taken(
            id,
            n,
            format!("HyperQueue ({HQ_TASK_ID}={id} of --shards {n})"),
        );
    }
    if let Some(id) = number(JOB_COMPLETION_INDEX)? {
        let n = need_count(JOB_COMPLETION_INDEX, id, "a Kubernetes Indexed Job")?;
        return taken(
            id,
            n,
            format!("Kubernetes Indexed Job ({JOB_COMPLETION_INDEX}={id} of --shards {n})"),
        );
    }
    let Some(id) = number(SLURM_ARRAY_TASK_ID)? else {
        return Ok(None);
    };
    if let Some(step) = number(SLURM_ARRAY_TASK_STEP)?
        && step != 1
    {
        return Err(ShardError(format!(
            "{SLURM_ARRAY_TASK_STEP}={step}: an array with a step numbers its tasks with \
             gaps; submit it without one (--array=0-{n_1} for {n} shards) or pass \
             --shard I/N",
            n = number(SLURM_ARRAY_TASK_COUNT)?.unwrap_or(4),
            n_1 = number(SLURM_ARRAY_TASK_COUNT)?
                .unwrap_or(4)
                .saturating_sub(1),
        )));
    }
    let min = number(SLURM_ARRAY_TASK_MIN)?.ok_or_else(|| {
        ShardError(format!(
            "{SLURM_ARRAY_TASK_ID}={id} is set but not {SLURM_ARRAY_TASK_MIN}: pass --shard I/N"
        ))
    })?;
    let count = match (number(SLURM_ARRAY_TASK_COUNT)?, shards) {
        (Some(c), Some(n)) if c != n => {
            return Err(ShardError(format!(
                "--shards {n} but the Slurm array has {SLURM_ARRAY_TASK_COUNT}={c} tasks"
            )));
        }
        (Some(c), _) => c,
        (None, Some(n)) => n,
        (None, None) => {
            return Err(ShardError(format!(
                "{SLURM_ARRAY_TASK_ID}={id} is set but not {SLURM_ARRAY_TASK_COUNT}: \
                 add --shards N"
            )));
        }
    };
    if let Some(max) = number(SLURM_ARRAY_TASK_MAX)?
        && max.checked_sub(min).and_then(|d| d.checked_add(1)) != Some(count)
    {
        return Err(ShardError(format!(
            "the Slurm array's tasks are not contiguous ({SLURM_ARRAY_TASK_MIN}={min}, \
             {SLURM_ARRAY_TASK_MAX}={max}, {SLURM_ARRAY_TASK_COUNT}={count}): submit \
             --array={min}-{} or pass --shard I/N",
            min.saturating_add(count).saturating_sub(1)
        )));
    }
    let index = id.checked_sub(min).ok_or_else(|| {
        ShardError(format!(
            "{SLURM_ARRAY_TASK_ID}={id} is below {SLURM_ARRAY_TASK_MIN}={min}"
        ))
    })?;
    taken(
        index,
        count,
        format!(
            "Slurm array ({SLURM_ARRAY_TASK_ID}={id} - {SLURM_ARRAY_TASK_MIN}={min} \
             of {SLURM_ARRAY_TASK_COUNT}={count})"
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(vars: &[(&str, &str)], shards: Option<u64>) -> Result<Option<Shard>, String> {
        let get = |name: &str| {
            vars.iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| v.to_string())
        };
        from_env(get, shards)
            .map(|s| s.map(|s| s.shard))
            .map_err(|e| e.to_string())
    }

    #[test]
    fn shards_cover_every_run_once_in_order() {
        for runs in [0u64, 1, 7, 40, 1001] {
            for count in 1..=9u64 {
                let mut next = 0;
                for index in 0..count {
                    let r = Shard { index, count }.range(runs);
                    assert_eq!(r.start, next, "{runs} runs, {index}/{count}");
                    assert!(r.end - r.start <= runs / count + 1);
                    next = r.end;
                }
                assert_eq!(next, runs);
            }
        }
        for (runs, count) in [(40, 4), (41, 4), (7, 7), (1001, 9)] {
            for run in 0..runs {
                let i = Shard::holding(run, runs, count);
                assert!(Shard { index: i, count }.range(runs).contains(&run));
            }
        }
        let big = Shard { index: 2, count: 3 }.range(u64::MAX);
        assert_eq!(big.end, u64::MAX);
    }

    #[test]
    fn parse_names_bad_input() {
        assert_eq!(Shard::parse("2/4"), Ok(Shard { index: 2, count: 4 }));
        for bad in ["4/4", "1/0", "x/4", "2", "-1/4", ""] {
            let e = Shard::parse(bad).unwrap_err().to_string();
            assert!(!e.is_empty(), "{bad}");
        }
        assert!(Shard::parse("4/4").unwrap_err().0.contains("0 to 3"));
        assert_eq!(
            Shard {
                index: 3,
                count: 12
            }
            .dir_name(),
            "part-03-of-12"
        );
        assert_eq!(Shard { index: 0, count: 1 }.dir_name(), "part-0-of-1");
    }

    #[test]
    fn slurm_arrays_may_start_at_one_and_steps_are_refused() {
        let slurm = [
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "4"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
            ("SLURM_ARRAY_TASK_STEP", "1"),
        ];
        assert_eq!(env(&slurm, None), Ok(Some(Shard { index: 2, count: 4 })));
        assert_eq!(env(&slurm, Some(4)), Ok(Some(Shard { index: 2, count: 4 })));
        assert!(env(&slurm, Some(5)).unwrap_err().contains("--shards 5"));
        let mut stepped = slurm;
        stepped[4].1 = "2";
        let e = env(&stepped, None).unwrap_err();
        assert!(
            e.contains("SLURM_ARRAY_TASK_STEP=2") && e.contains("--array=0-3"),
            "{e}"
        );
        let mut gappy = slurm;
        gappy[2].1 = "7";
        assert!(env(&gappy, None).unwrap_err().contains("not contiguous"));
        let mut no_min = slurm.to_vec();
        no_min.remove(1);
        assert!(
            env(&no_min, None)
                .unwrap_err()
                .contains("SLURM_ARRAY_TASK_MIN")
        );
        assert!(
            env(&[("SLURM_ARRAY_TASK_ID", "x")], None)
                .unwrap_err()
                .contains("SLURM_ARRAY_TASK_ID=x")
        );
    }

    #[test]
    fn kubernetes_and_hyperqueue_need_shards() {
        let k8s = [("JOB_COMPLETION_INDEX", "1")];
        assert_eq!(env(&k8s, Some(4)), Ok(Some(Shard { index: 1, count: 4 })));
        assert!(env(&k8s, None).unwrap_err().contains("--shards N"));
        let hq = [("HQ_TASK_ID", "3")];
        assert_eq!(env(&hq, Some(4)), Ok(Some(Shard { index: 3, count: 4 })));
        assert!(env(&hq, Some(3)).unwrap_err().contains("HQ_TASK_ID=3"));
        // HyperQueue inside a Slurm array task: HyperQueue's index counts.
        let both = [("HQ_TASK_ID", "0"), ("SLURM_ARRAY_TASK_ID", "3")];
        assert_eq!(env(&both, Some(2)), Ok(Some(Shard { index: 0, count: 2 })));
        assert_eq!(env(&[], Some(2)), Ok(None));
    }
}
