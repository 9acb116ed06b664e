//! A shard's part: what identifies its sweep, which runs it holds, and the check
//! that a set of parts is one sweep holding every run exactly once. Pure: the CLI
//! reads and writes the files (`part.json` beside the part's `runs.csv`).

use std::fmt::Write as _;
use std::ops::Range;

use serde::{Deserialize, Serialize};

use super::draw::default_base;
use super::driver::Plan;
use super::shard::Shard;
use super::spread::Spread;

/// `format` of a `part.json` this version writes and reads.
pub const PART_FORMAT: &str = "aero-sweep-part 1";
/// A part's header, beside its rows.
pub const PART_FILE: &str = "part.json";
/// A part's rows (global run indices), as the whole sweep's `runs.csv` has them.
pub const RUNS_FILE: &str = "runs.csv";

/// What makes two sweeps the same sweep: parts merge only when all of it is equal.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SweepId {
    /// The software's version: another may draw or run the same plan differently.
    pub version: String,
    pub runs: u64,
    pub seed: u64,
    /// The base run, every key, as TOML.
    pub base: String,
    /// The spread, as a spread file.
    pub spread: String,
}

#[derive(Serialize)]
struct SpreadFile<'a> {
    spread: &'a Spread,
}

impl SweepId {
    pub fn of(plan: &Plan) -> SweepId {
        SweepId {
            version: env!("CARGO_PKG_VERSION").into(),
            runs: plan.runs,
            seed: plan.seed,
            base: toml::to_string(&plan.base).expect("a config always serialises"),
            spread: toml::to_string(&SpreadFile {
                spread: &plan.spread,
            })
            .expect("a spread always serialises"),
        }
    }

    /// A short name of the sweep (FNV-1a, 64 bits, of all of the above): an
    /// identifier to print and compare, not a defence against forgery.
    pub fn fingerprint(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let runs = self.runs.to_string();
        let seed = self.seed.to_string();
        for field in [&self.version, &runs, &seed, &self.base, &self.spread] {
            for b in field.bytes().chain([0]) {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
        format!("{h:016x}")
    }

    /// The plan back from its description.
    pub fn plan(&self) -> Result<Plan, String> {
        let base = default_base()
            .overlay_toml(&self.base)
            .map_err(|e| format!("its base config: {e}"))?;
        let spread = Spread::from_toml(&self.spread).map_err(|e| format!("its spread: {e}"))?;
        Ok(Plan {
            base,
            spread,
            runs: self.runs,
            seed: self.seed,
        })
    }

    /// What differs from `other`, in words (`None` if nothing does).
    pub fn difference(&self, other: &SweepId) -> Option<String> {
        let mut d = Vec::new();
        if self.version != other.version {
            d.push(format!(
                "version {} against {}",
                self.version, other.version
            ));
        }
        if self.runs != other.runs {
            d.push(format!("--runs {} against {}", self.runs, other.runs));
        }
        if self.seed != other.seed {
            d.push(format!("--seed {} against {}", self.seed, other.seed));
        }
        for (what, a, b) in [
            ("base config", &self.base, &other.base),
            ("spread", &self.spread, &other.spread),
        ] {
            if a != b {
                let line = a
                    .lines()
                    .zip(b.lines())
                    .find(|(x, y)| x != y)
                    .map_or(String::new(), |(x, y)| format!(" (`{x}` against `{y}`)"));
                d.push(format!("{what}{line}"));
            }
        }
        (!d.is_empty()).then(|| d.join(", "))
    }
}

/// `part.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartHeader {
    pub format: String,
    /// [`SweepId::fingerprint`] of `sweep`.
    pub fingerprint: String,
    pub shard: Shard,
    /// The shard's runs: `first..end`.
    pub first: u64,
    pub end: u64,
    /// Runs in the part's `runs.csv`: `first..first + finished` (fewer than the
    /// shard's after a Ctrl-C).
    pub finished: u64,
    pub wall_s: f64,
    pub sweep: SweepId,
}

impl PartHeader {
    pub fn new(plan: &Plan, shard: Shard, finished: u64, wall_s: f64) -> PartHeader {
        let sweep = SweepId::of(plan);
        let runs = shard.range(plan.runs);
        PartHeader {
            format: PART_FORMAT.into(),
            fingerprint: sweep.fingerprint(),
            shard,
            first: runs.start,
            end: runs.end,
            finished,
            wall_s,
            sweep,
        }
    }

    /// The runs this part holds.
    pub fn held(&self) -> Range<u64> {
        self.first..self.first.saturating_add(self.finished)
    }
}

/// Parts that do not make one whole sweep; the message names them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct MergeError(pub String);

fn runs_text(r: &Range<u64>) -> String {
    if r.end - r.start == 1 {
        format!("run {}", r.start)
    } else {
        format!("runs {} to {}", r.start, r.end - 1)
    }
}

/// Checks that `parts` (each with a name to report it by) are of one sweep and
/// hold each of its runs exactly once; returns the order to read them in.
pub fn check(parts: &[(String, PartHeader)]) -> Result<Vec<usize>, MergeError> {
    let Some((first_name, first)) = parts.first() else {
        return Err(MergeError("no parts to merge".into()));
    };
    for (name, p) in parts {
        if p.format != PART_FORMAT {
            return Err(MergeError(format!(
                "{name}: a part of format `{}`; this aero reads `{PART_FORMAT}`",
                p.format
            )));
        }
        if p.fingerprint != p.sweep.fingerprint() {
            return Err(MergeError(format!(
                "{name}: its fingerprint {} is not that of the sweep it describes ({}): \
                 the file was edited",
                p.fingerprint,
                p.sweep.fingerprint()
            )));
        }
        if let Err(e) = Shard::new(p.shard.index, p.shard.count) {
            return Err(MergeError(format!("{name}: {e}")));
        }
        if p.shard.range(p.sweep.runs) != (p.first..p.end) {
            return Err(MergeError(format!(
                "{name}: shard {} of a sweep of {} runs holds {}, not runs {}..{}: the file \
                 was edited",
                p.shard,
                p.sweep.runs,
                runs_text(&p.shard.range(p.sweep.runs)),
                p.first,
                p.end
            )));
        }
        if !(p.wall_s.is_finite() && p.wall_s >= 0.0) {
            return Err(MergeError(format!(
                "{name}: wall_s = {} is not a duration (finite, at least 0 s)",
                aero_model::show::num(p.wall_s)
            )));
        }
        if p.first > p.end || p.end > p.sweep.runs || p.finished > p.end - p.first {
            return Err(MergeError(format!(
                "{name}: runs {}..{} with {} finished do not fit a sweep of {} runs",
                p.first, p.end, p.finished, p.sweep.runs
            )));
        }
        if let Some(diff) = p.sweep.difference(&first.sweep) {
            return Err(MergeError(format!(
                "{name} is a part of another sweep (fingerprint {}) than {first_name} \
                 (fingerprint {}): {diff}",
                p.fingerprint, first.fingerprint
            )));
        }
    }
    let mut order: Vec<usize> = (0..parts.len()).collect();
    order.sort_by_key(|&i| (parts[i].1.first, parts[i].1.end));
    let runs = first.sweep.runs;
    // The shard count all parts share, to name the shards of missing runs.
    let count = first.shard.count;
    let same_count = parts.iter().all(|(_, p)| p.shard.count == count);
    let mut problems = Vec::new();
    let mut covered = 0u64;
    let mut last: Option<usize> = None;
    for &i in &order {
        let (name, p) = &parts[i];
        let held = p.held();
        if held.start > covered {
            problems.push(missing(
                &(covered..held.start),
                runs,
                same_count.then_some(count),
            ));
        } else if held.start < covered && !held.is_empty() {
            let twice = held.start..held.end.min(covered);
            let other = last.map_or("?", |j| parts[j].0.as_str());
            problems.push(format!(
                "{} are in two parts: {other} and {name}",
                runs_text(&twice)
            ));
        }
        if p.finished < p.end - p.first {
            problems.push(format!(
                "{name} (shard {}) was interrupted after {} of its {} runs",
                p.shard,
                p.finished,
                p.end - p.first
            ));
        }
        if held.end > covered {
            covered = held.end;
            last = Some(i);
        }
    }
    if covered < runs {
        problems.push(missing(&(covered..runs), runs, same_count.then_some(count)));
    }
    if problems.is_empty() {
        Ok(order)
    } else {
        Err(MergeError(format!(
            "the parts do not hold every run of the sweep ({runs} runs) once: {}",
            problems.join("; ")
        )))
    }
}

/// "runs a to b are in no part (shards 1/4, 2/4)".
fn missing(gap: &Range<u64>, runs: u64, count: Option<u64>) -> String {
    let mut text = format!("{} are in no part", runs_text(gap));
    if let Some(count) = count {
        let (a, b) = (
            Shard::holding(gap.start, runs, count),
            Shard::holding(gap.end - 1, runs, count),
        );
        let mut shards: Vec<String> = (a..=b.min(a + 7))
            .map(|index| Shard { index, count }.to_string())
            .collect();
        if b > a + 7 {
            shards.push(format!("… {b}/{count}"));
        }
        let _ = write!(
            text,
            " (shard{} {})",
            if a == b { "" } else { "s" },
            shards.join(", ")
        );
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(seed: u64) -> Plan {
        Plan {
            base: default_base(),
            spread: Spread::default(),
            runs: 40,
            seed,
        }
    }

    fn parts(seed: u64, shards: &[u64]) -> Vec<(String, PartHeader)> {
        shards
            .iter()
            .map(|&i| {
                let s = Shard { index: i, count: 4 };
                let n = s.range(40).end - s.range(40).start;
                (s.dir_name(), PartHeader::new(&plan(seed), s, n, 1.0))
            })
            .collect()
    }

    #[test]
    fn a_part_header_that_no_shard_could_write_is_named() {
        for (edit, want) in [
            (
                (|p: &mut PartHeader| p.shard.index = 9) as fn(&mut PartHeader),
                "shard 9 of 4 does not exist",
            ),
            (|p| p.shard.count = 0, "at least one shard"),
            (|p| p.wall_s = -1e308, "wall_s = -1e308 is not a duration"),
            (|p| p.wall_s = f64::NAN, "wall_s = NaN"),
            (|p| p.first += 1, "the file was edited"),
        ] {
            let mut p = parts(1, &[0, 1, 2, 3]);
            edit(&mut p[1].1);
            let err = check(&p).unwrap_err().0;
            assert!(err.contains(want), "{want:?} not in: {err}");
            assert!(err.len() < 300, "{err}");
        }
    }

    #[test]
    fn four_shards_in_any_order_make_the_sweep() {
        let p = parts(1, &[2, 0, 3, 1]);
        assert_eq!(check(&p), Ok(vec![1, 3, 0, 2]));
        let back = p[0].1.sweep.plan().unwrap();
        assert_eq!(back.base, plan(1).base);
        assert_eq!(back.spread, plan(1).spread);
    }

    #[test]
    fn a_missing_or_doubled_shard_is_named() {
        let e = check(&parts(1, &[0, 1, 3])).unwrap_err().0;
        assert!(
            e.contains("runs 20 to 29 are in no part (shard 2/4)"),
            "{e}"
        );
        let e = check(&parts(1, &[0, 1, 2])).unwrap_err().0;
        assert!(
            e.contains("runs 30 to 39") && e.contains("shard 3/4"),
            "{e}"
        );
        let e = check(&parts(1, &[0, 1, 1, 2, 3])).unwrap_err().0;
        assert!(
            e.contains("runs 10 to 19 are in two parts: part-1-of-4 and part-1-of-4"),
            "{e}"
        );
        let mut p = parts(1, &[0, 1, 2, 3]);
        p[2].1.finished = 4;
        let e = check(&p).unwrap_err().0;
        assert!(
            e.contains("runs 24 to 29 are in no part")
                && e.contains("part-2-of-4 (shard 2/4) was interrupted after 4 of its 10"),
            "{e}"
        );
    }

    #[test]
    fn a_part_of_another_sweep_is_named_with_what_differs() {
        let mut p = parts(1, &[0, 1, 2]);
        let mut other = parts(2, &[3]);
        other[0].0 = "elsewhere".into();
        p.append(&mut other);
        let e = check(&p).unwrap_err().0;
        assert!(
            e.contains("elsewhere is a part of another sweep") && e.contains("--seed 2 against 1"),
            "{e}"
        );
        let mut p = parts(1, &[0, 1, 2, 3]);
        let mut longer = plan(1);
        longer.base.duration_s = 2.0;
        p[3].1 = PartHeader::new(&longer, Shard { index: 3, count: 4 }, 10, 1.0);
        let e = check(&p).unwrap_err().0;
        assert!(e.contains("base config (`duration_s = 2"), "{e}");
        let mut p = parts(1, &[0, 1, 2, 3]);
        p[1].1.sweep.seed = 5;
        assert!(check(&p).unwrap_err().0.contains("edited"));
    }
}
