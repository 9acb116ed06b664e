//! `ekf.identify = "all"` in closed loop: the cross gains too.

use aero_controller::scenario::{self, Case, Metrics};
use aero_model::ekf::Identify;

fn cross_off_plant(identify: Identify) -> Metrics {
    let mut cfg = Case::Identified.preset();
    cfg.rig.truth.k_py *= 1.2;
    cfg.rig.truth.k_yp *= 0.8;
    cfg.ekf.identify = identify;
    scenario::run(&cfg, None, |_| {}, |_| {}).unwrap()
}

fn worst_error(m: &Metrics, all: bool) -> f64 {
    let mut pairs = vec![(m.kpp_final, m.kpp_true), (m.kyy_final, m.kyy_true)];
    if all {
        pairs.extend([(m.kpy_final, m.kpy_true), (m.kyp_final, m.kyp_true)]);
    }
    pairs
        .iter()
        .map(|(e, t)| (e / t - 1.0).abs())
        .fold(0.0, f64::max)
}

#[test]
fn all_identifies_four_gains_with_cross_gains_20_percent_off() {
    let all = cross_off_plant(Identify::All);
    assert!(all.all_finite, "{all:?}");
    let e = worst_error(&all, true);
    assert!(e < 0.02, "worst gain error {:.2} %: {all:?}", 100.0 * e);
    // The direct-only filter folds the cross gains' error into k_pp, k_yy (18 % in
    // docs/tuning.md): identifying all four must do better on the gains and on
    // tracking, or "all" buys nothing.
    let direct = cross_off_plant(Identify::Direct);
    let direct_error = worst_error(&direct, false);
    assert!(
        direct_error > 5.0 * e,
        "direct {direct_error:.4} vs all {e:.4}"
    );
    assert!(
        direct.rms_pitch_rad > all.rms_pitch_rad,
        "direct {:.2e} vs all {:.2e}",
        direct.rms_pitch_rad,
        all.rms_pitch_rad
    );
    eprintln!(
        "all: worst {:.3} %, rms pitch {:.2e}; direct: worst direct gain {:.3} %, rms pitch {:.2e}",
        100.0 * e,
        all.rms_pitch_rad,
        100.0 * direct_error,
        direct.rms_pitch_rad
    );
}
