//! The parallel driver: every run is the one loop ([`scenario::run`]) on a drawn
//! plant, on a pool of workers that take the next index in turn and hand results
//! on in index order; a flag checked between runs stops it early.

use std::collections::BTreeMap;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};

use super::draw::{self, Draw};
use super::spread::{Spread, SpreadError};
use super::stats::{PRECISION_TOLERANCE, RunResult};
use crate::scenario::{self, ScenarioConfig};
use aero_model::ekf::Identify;
use aero_model::monitor::Tracking;

/// What a sweep runs.
#[derive(Clone, Debug)]
pub struct Plan {
    pub base: ScenarioConfig,
    pub spread: Spread,
    pub runs: u64,
    pub seed: u64,
}

impl Plan {
    /// The drawn config of run `index` (what `aero sim --config` replays).
    pub fn draw(&self, index: u64) -> Result<Draw, SpreadError> {
        draw::draw(&self.base, &self.spread, self.seed, index)
    }
}

/// How a sweep (or a shard of one) ended: runs finished, and runs never started
/// (Ctrl-C). The finished runs are always the first ones of the range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Outcome {
    pub finished: u64,
    pub cancelled: u64,
}

/// Why a sweep could not run.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error(transparent)]
    Spread(#[from] SpreadError),
    #[error("cannot start {0} worker threads: {1}")]
    Pool(usize, String),
    /// The sink refused a run (e.g. `runs.csv` could not be written).
    #[error("{0}")]
    Sink(String),
}

/// Runs a worker may be ahead of the oldest run not yet handed on, per worker:
/// bounds the runs held back for ordering, so memory does not grow with the count.
const AHEAD_PER_WORKER: u64 = 8;

struct Order<S> {
    /// The next index `sink` is to get.
    next: u64,
    /// Finished runs waiting for an earlier one.
    held: BTreeMap<u64, RunResult>,
    sink: S,
    error: Option<SweepError>,
}

/// Runs `range` of `plan` on `jobs` threads (at least one), handing each result to
/// `sink` in index order as soon as every earlier one is done (so a caller can
/// stream them to disk). `cancel` is checked before each run; runs in flight
/// finish, so the runs handed on are always `range.start..range.start + finished`.
pub fn run<S>(
    plan: &Plan,
    range: Range<u64>,
    jobs: usize,
    cancel: &AtomicBool,
    sink: S,
) -> Result<Outcome, SweepError>
where
    S: FnMut(RunResult) -> Result<(), String> + Send,
{
    // A spread that gives no plant is an error before anything runs.
    plan.draw(range.start)?;
    let jobs = jobs.max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .thread_name(|i| format!("aero-sweep-{i}"))
        .build()
        .map_err(|e| SweepError::Pool(jobs, e.to_string()))?;
    let ahead = AHEAD_PER_WORKER.saturating_mul(jobs as u64);
    let taken = AtomicU64::new(range.start);
    let order = Mutex::new(Order {
        next: range.start,
        held: BTreeMap::new(),
        sink,
        error: None,
    });
    let moved = Condvar::new();
    let failed = AtomicBool::new(false);
    pool.broadcast(|_| {
        loop {
            if cancel.load(Ordering::Relaxed) || failed.load(Ordering::Relaxed) {
                return;
            }
            // Taken indices are always run: the finished runs stay a prefix.
            let Ok(i) = taken.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| {
                (n < range.end).then_some(n + 1)
            }) else {
                return;
            };
            {
                let mut o = order.lock().expect("no worker panics holding it");
                while i.saturating_sub(o.next) >= ahead && o.error.is_none() {
                    o = moved.wait(o).expect("no worker panics holding it");
                }
                if o.error.is_some() {
                    return;
                }
            }
            let r = run_one(plan, i);
            let mut o = order.lock().expect("no worker panics holding it");
            match r {
                Ok(r) => {
                    o.held.insert(i, r);
                }
                Err(e) => {
                    o.error.get_or_insert(e.into());
                    failed.store(true, Ordering::Relaxed);
                }
            }
            while o.error.is_none() {
                let next = o.next;
                let Some(r) = o.held.remove(&next) else {
                    break;
                };
                if let Err(e) = (o.sink)(r) {
                    o.error = Some(SweepError::Sink(e));
                    failed.store(true, Ordering::Relaxed);
                }
                o.next += 1;
            }
            moved.notify_all();
        }
    });
    let o = order.into_inner().expect("no worker panicked holding it");
    if let Some(e) = o.error {
        return Err(e);
    }
    let finished = o.next - range.start;
    Ok(Outcome {
        finished,
        cancelled: range.end - range.start - finished,
    })
}

/// Run `index` of `plan`, alone.
pub fn run_one(plan: &Plan, index: u64) -> Result<RunResult, SpreadError> {
    let Draw { cfg, rejected } = plan.draw(index)?;
    Ok(evaluate(&cfg, index, rejected))
}

/// Runs `cfg` through the one loop and judges its gains against the identifiable
/// values ([`draw::identifiable_gains`]).
pub fn evaluate(cfg: &ScenarioConfig, index: u64, rejected: u32) -> RunResult {
    let ident = draw::identifiable_gains(cfg);
    let truth = {
        let t = &cfg.rig.truth;
        [t.k_pp, t.k_yy, t.k_py, t.k_yp]
    };
    // "none" identifies nothing: its error is that of the direct gains it holds.
    let judged = match cfg.ekf.identify {
        Identify::All => 4,
        Identify::Direct | Identify::None => 2,
    };
    let worst = |est: [f64; 4], reference: [f64; 4]| {
        est.iter()
            .zip(reference)
            .take(judged)
            .map(|(e, r)| (e / r - 1.0).abs())
            .fold(0.0, f64::max)
    };
    let dt = cfg.rig.period_s();
    let mut last_outside: Option<f64> = None;
    // The monitor's tracking measure, recomputed from the rows for runs.csv.
    let mut tracking = Tracking::default();
    let sink = |row: &scenario::Row| {
        let r = &row.out;
        tracking.step(dt, r.y, [r.theta_ref, r.psi_ref]);
        let est = [r.kpp_hat, r.kyy_hat, r.kpy_hat, r.kyp_hat];
        let w = worst(est, ident);
        if w.is_nan() || w > PRECISION_TOLERANCE {
            last_outside = Some(r.t + dt);
        }
    };
    let t = &cfg.rig.truth;
    let fx = &cfg.rig.effects;
    let mut result = RunResult {
        index,
        seed: cfg.rig.device.seed,
        rejected,
        k_pp: t.k_pp,
        k_yy: t.k_yy,
        k_py: t.k_py,
        k_yp: t.k_yp,
        i_p: t.i_p,
        i_y: t.i_y,
        d_vp: t.d_vp,
        d_vy: t.d_vy,
        motor_lag_s: fx.motor_lag_s,
        friction_nm: fx.friction_nm,
        angle_noise_std: fx.angle_noise_std,
        quantize: fx.quantize,
        kpp_ident: ident[0],
        kyy_ident: ident[1],
        kpp_ratio: ident[0] / cfg.model.k_pp,
        kyy_ratio: ident[1] / cfg.model.k_yy,
        kpp_final: f64::NAN,
        kyy_final: f64::NAN,
        kpy_final: f64::NAN,
        kyp_final: f64::NAN,
        gain_error: f64::NAN,
        gain_error_truth: f64::NAN,
        settle_s: None,
        tracking_ratio: f64::NAN,
        rms_pitch_rad: f64::NAN,
        rms_yaw_rad: f64::NAN,
        id_state: Default::default(),
        identified_at_s: None,
        final_state: String::new(),
        failure: String::new(),
    };
    let m = match scenario::run(cfg, None, sink, |_| {}) {
        Ok(m) => m,
        Err(e) => {
            result.failure = format!("error: {e}");
            return result;
        }
    };
    let est = [m.kpp_final, m.kyy_final, m.kpy_final, m.kyp_final];
    result.kpp_final = m.kpp_final;
    result.kyy_final = m.kyy_final;
    result.kpy_final = m.kpy_final;
    result.kyp_final = m.kyp_final;
    result.gain_error = worst(est, ident);
    result.gain_error_truth = worst(est, truth);
    result.settle_s = match last_outside {
        None => Some(0.0),
        Some(t) if t < cfg.duration_s => Some(t),
        Some(_) => None,
    };
    result.tracking_ratio = tracking.ratio().into_iter().fold(0.0, f64::max);
    result.rms_pitch_rad = m.rms_pitch_rad;
    result.rms_yaw_rad = m.rms_yaw_rad;
    result.id_state = m.id_state;
    result.identified_at_s = m.identified_at_s;
    result.final_state = m.final_state;
    result.failure = if !m.all_finite || !result.gain_error.is_finite() {
        "non-finite".into()
    } else if result.final_state != "ARMED" {
        // The filter's divergence guard and every other fault end here.
        "failsafe".into()
    } else {
        String::new()
    };
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(runs: u64) -> Plan {
        let mut base = draw::default_base();
        base.duration_s = 0.2;
        Plan {
            base,
            spread: Spread::default(),
            runs,
            seed: 11,
        }
    }

    fn rows(plan: &Plan, range: Range<u64>, jobs: usize) -> Vec<String> {
        let mut got = Vec::new();
        let out = run(plan, range.clone(), jobs, &AtomicBool::new(false), |r| {
            got.push(format!("{r:?}"));
            Ok(())
        })
        .unwrap();
        assert_eq!(out.finished, range.end - range.start);
        assert_eq!(out.cancelled, 0);
        got
    }

    #[test]
    fn results_come_in_index_order_whatever_the_workers() {
        let p = plan(30);
        let index = |rows: &[String]| -> Vec<u64> {
            rows.iter()
                .map(|r| {
                    r["RunResult { index: ".len()..]
                        .split(',')
                        .next()
                        .unwrap()
                        .parse()
                        .unwrap()
                })
                .collect()
        };
        let one = rows(&p, 0..30, 1);
        let three = rows(&p, 0..30, 3);
        assert_eq!(index(&one), (0..30).collect::<Vec<_>>());
        assert_eq!(index(&three), (0..30).collect::<Vec<_>>());
        assert!(one == three, "3 workers ran other runs than 1");
        // A range is the same runs as in the whole sweep.
        assert!(rows(&p, 10..20, 2) == one[10..20], "runs 10 to 19 differ");
    }

    #[test]
    fn a_cancel_keeps_a_prefix_of_the_runs() {
        let p = plan(1000);
        let cancel = AtomicBool::new(false);
        let mut got = Vec::new();
        let out = run(&p, 100..1100, 3, &cancel, |r| {
            got.push(r.index);
            if got.len() == 5 {
                cancel.store(true, Ordering::Relaxed);
            }
            Ok(())
        })
        .unwrap();
        assert!(out.finished >= 5 && out.finished < 1000, "{out:?}");
        assert_eq!(out.finished + out.cancelled, 1000);
        assert_eq!(got, (100..100 + out.finished).collect::<Vec<_>>());
    }

    #[test]
    fn a_sink_error_stops_the_sweep_and_is_returned() {
        let p = plan(40);
        let mut n = 0;
        let err = run(&p, 0..40, 2, &AtomicBool::new(false), |_| {
            n += 1;
            if n == 3 {
                Err("disk full".into())
            } else {
                Ok(())
            }
        })
        .unwrap_err();
        assert_eq!(err.to_string(), "disk full");
        assert_eq!(n, 3);
    }
}
