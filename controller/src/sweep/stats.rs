//! One run's result row and the sweep's summary statistics over them.

use serde::{Deserialize, Serialize};

use aero_model::monitor::IdState;

/// The tolerance of `monitor_precision` and of the settle time: every identified
/// gain within 2 %.
pub const PRECISION_TOLERANCE: f64 = crate::scenario::GAIN_SETTLE_TOLERANCE;

/// One run: its parameters and its results (one `runs.csv` row).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub index: u64,
    /// `rig.device.seed` of the run (also the seed of its draws).
    pub seed: u64,
    /// Plants drawn and rejected before this one.
    pub rejected: u32,
    pub k_pp: f64,
    pub k_yy: f64,
    pub k_py: f64,
    pub k_yp: f64,
    pub i_p: f64,
    pub i_y: f64,
    pub d_vp: f64,
    pub d_vy: f64,
    pub motor_lag_s: f64,
    pub friction_nm: f64,
    pub angle_noise_std: f64,
    pub quantize: bool,
    /// The identifiable direct gains `k·J_model/J_true` the estimates are judged by.
    pub kpp_ident: f64,
    pub kyy_ident: f64,
    /// Identifiable truth over the model's initial guess, per direct gain.
    pub kpp_ratio: f64,
    pub kyy_ratio: f64,
    pub kpp_final: f64,
    pub kyy_final: f64,
    pub kpy_final: f64,
    pub kyp_final: f64,
    /// Worst relative error of the identified gains at the end, against the
    /// identifiable value `k·J_model/J_true` (docs/tuning.md says why).
    pub gain_error: f64,
    /// The same against the raw truth `k`.
    pub gain_error_truth: f64,
    /// First time after which every identified gain stays within 2 % of its
    /// identifiable value; empty if never.
    pub settle_s: Option<f64>,
    /// The monitor's tracking ratio at the end, worse axis (see `monitor`).
    pub tracking_ratio: f64,
    pub rms_pitch_rad: f64,
    pub rms_yaw_rad: f64,
    pub id_state: IdState,
    pub identified_at_s: Option<f64>,
    pub final_state: String,
    /// Empty when the run did not fail; else `failsafe`, `non-finite` or the error.
    pub failure: String,
}

impl RunResult {
    pub fn failed(&self) -> bool {
        !self.failure.is_empty()
    }
}

/// What a sweep measured (`--json`, `summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Runs finished.
    pub runs: u64,
    /// Runs not started because of Ctrl-C.
    pub cancelled: u64,
    /// Failsafe, divergence or non-finite.
    pub failed: u64,
    pub failed_failsafe: u64,
    pub failed_non_finite: u64,
    pub rejected_plants: u64,
    pub gain_error_p50: Option<f64>,
    pub gain_error_p95: Option<f64>,
    pub gain_error_max: Option<f64>,
    /// Quantiles of the settle time, a run that never settles counting as infinite
    /// (so `null` when more than that fraction never settles).
    pub settle_s_p50: Option<f64>,
    pub settle_s_p95: Option<f64>,
    pub settle_s_max: Option<f64>,
    /// Fraction of the runs that did not fail whose gains settled within 2 %.
    pub settled_fraction: Option<f64>,
    pub rms_pitch_p95: Option<f64>,
    pub rms_yaw_p95: Option<f64>,
    /// Runs that ended *identified*.
    pub identified: u64,
    /// Of the runs ending *identified*, the fraction whose every identified gain is
    /// within 2 % (of its identifiable value); `null` if none ended identified.
    pub monitor_precision: Option<f64>,
    /// Of the runs whose gains ended within 2 %, the fraction the monitor called
    /// *identified* (how much it holds back).
    pub monitor_recall: Option<f64>,
    pub wall_s: f64,
}

/// The `p` quantile (nearest rank) of `v`, which must be sorted; `None` if empty or
/// if it lands on a non-finite value.
pub fn quantile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[rank - 1]).filter(|v| v.is_finite())
}

fn fraction(num: u64, den: u64) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

/// The summary's statistics gathered one run at a time, in any order: counts, and
/// the four numbers per run that did not fail which its exact (nearest-rank)
/// quantiles need (32 bytes a run); nothing else of a run is kept.
#[derive(Clone, Debug, Default)]
pub struct Tally {
    runs: u64,
    failed: u64,
    failed_failsafe: u64,
    failed_non_finite: u64,
    rejected: u64,
    settled: u64,
    identified: u64,
    /// Ended *identified* with every gain within 2 %.
    identified_precise: u64,
    precise: u64,
    errors: Vec<f64>,
    settle: Vec<f64>,
    rms_p: Vec<f64>,
    rms_y: Vec<f64>,
}

impl Tally {
    /// Counts `r`; failed runs count in `failed` and nowhere else.
    pub fn add(&mut self, r: &RunResult) {
        self.runs += 1;
        self.rejected += u64::from(r.rejected);
        if r.failed() {
            self.failed += 1;
            self.failed_failsafe += u64::from(r.failure == "failsafe");
            self.failed_non_finite += u64::from(r.failure == "non-finite");
            return;
        }
        self.errors.push(r.gain_error);
        self.settle.push(r.settle_s.unwrap_or(f64::INFINITY));
        self.rms_p.push(r.rms_pitch_rad);
        self.rms_y.push(r.rms_yaw_rad);
        self.settled += u64::from(r.settle_s.is_some());
        let precise = r.gain_error <= PRECISION_TOLERANCE;
        let identified = r.id_state == IdState::Identified;
        self.identified += u64::from(identified);
        self.identified_precise += u64::from(identified && precise);
        self.precise += u64::from(precise);
    }

    /// Runs counted so far.
    pub fn runs(&self) -> u64 {
        self.runs
    }

    /// The summary of the runs counted.
    pub fn summary(&mut self, cancelled: u64, wall_s: f64) -> Summary {
        for v in [
            &mut self.errors,
            &mut self.settle,
            &mut self.rms_p,
            &mut self.rms_y,
        ] {
            v.sort_by(f64::total_cmp);
        }
        let ok = self.runs - self.failed;
        Summary {
            runs: self.runs,
            cancelled,
            failed: self.failed,
            failed_failsafe: self.failed_failsafe,
            failed_non_finite: self.failed_non_finite,
            rejected_plants: self.rejected,
            gain_error_p50: quantile(&self.errors, 0.5),
            gain_error_p95: quantile(&self.errors, 0.95),
            gain_error_max: quantile(&self.errors, 1.0),
            settle_s_p50: quantile(&self.settle, 0.5),
            settle_s_p95: quantile(&self.settle, 0.95),
            settle_s_max: quantile(&self.settle, 1.0),
            settled_fraction: fraction(self.settled, ok),
            rms_pitch_p95: quantile(&self.rms_p, 0.95),
            rms_yaw_p95: quantile(&self.rms_y, 0.95),
            identified: self.identified,
            monitor_precision: fraction(self.identified_precise, self.identified),
            monitor_recall: fraction(self.identified_precise, self.precise),
            wall_s,
        }
    }
}

/// The summary of `results` (the runs that finished).
pub fn summarise(results: &[RunResult], cancelled: u64, wall_s: f64) -> Summary {
    let mut tally = Tally::default();
    for r in results {
        tally.add(r);
    }
    tally.summary(cancelled, wall_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_nearest_rank_and_infinite_is_none() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.5), Some(2.0));
        assert_eq!(quantile(&v, 0.95), Some(4.0));
        assert_eq!(quantile(&v, 0.0), Some(1.0));
        assert_eq!(quantile(&[], 0.5), None);
        assert_eq!(quantile(&[1.0, f64::INFINITY], 1.0), None);
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.95), Some(95.0));
    }
}
