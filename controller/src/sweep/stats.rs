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
    pub runs: usize,
    /// Runs not started because of Ctrl-C.
    pub cancelled: usize,
    /// Failsafe, divergence or non-finite.
    pub failed: usize,
    pub failed_failsafe: usize,
    pub failed_non_finite: usize,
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
    pub identified: usize,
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

fn sorted(v: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = v.collect();
    v.sort_by(f64::total_cmp);
    v
}

fn fraction(num: usize, den: usize) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

/// The summary of `results` (the runs that finished); failed runs count in
/// `failed` and nowhere else.
pub fn summarise(results: &[RunResult], cancelled: usize, wall_s: f64) -> Summary {
    let ok: Vec<&RunResult> = results.iter().filter(|r| !r.failed()).collect();
    let errors = sorted(ok.iter().map(|r| r.gain_error));
    let settle = sorted(ok.iter().map(|r| r.settle_s.unwrap_or(f64::INFINITY)));
    let rms_p = sorted(ok.iter().map(|r| r.rms_pitch_rad));
    let rms_y = sorted(ok.iter().map(|r| r.rms_yaw_rad));
    let precise = |r: &RunResult| r.gain_error <= PRECISION_TOLERANCE;
    let identified: Vec<&&RunResult> = ok
        .iter()
        .filter(|r| r.id_state == IdState::Identified)
        .collect();
    let within: Vec<&&RunResult> = ok.iter().filter(|r| precise(r)).collect();
    Summary {
        runs: results.len(),
        cancelled,
        failed: results.len() - ok.len(),
        failed_failsafe: results.iter().filter(|r| r.failure == "failsafe").count(),
        failed_non_finite: results.iter().filter(|r| r.failure == "non-finite").count(),
        rejected_plants: results.iter().map(|r| u64::from(r.rejected)).sum(),
        gain_error_p50: quantile(&errors, 0.5),
        gain_error_p95: quantile(&errors, 0.95),
        gain_error_max: quantile(&errors, 1.0),
        settle_s_p50: quantile(&settle, 0.5),
        settle_s_p95: quantile(&settle, 0.95),
        settle_s_max: quantile(&settle, 1.0),
        settled_fraction: fraction(ok.iter().filter(|r| r.settle_s.is_some()).count(), ok.len()),
        rms_pitch_p95: quantile(&rms_p, 0.95),
        rms_yaw_p95: quantile(&rms_y, 0.95),
        identified: identified.len(),
        monitor_precision: fraction(
            identified.iter().filter(|r| precise(r)).count(),
            identified.len(),
        ),
        monitor_recall: fraction(
            within
                .iter()
                .filter(|r| r.id_state == IdState::Identified)
                .count(),
            within.len(),
        ),
        wall_s,
    }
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
