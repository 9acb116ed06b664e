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
    let direct = cross_off_plant(Identify::Direct);
    eprintln!(
        "all: worst {:.3} %, rms pitch {:.2e}; direct: worst direct gain {:.3} %, rms pitch {:.2e}",
        100.0 * e,
        all.rms_pitch_rad,
        100.0 * worst_error(&direct, false),
        direct.rms_pitch_rad
    );
}
