//! `controller.motor_lag_s`: a motor lag the loop knows is no longer folded into
//! the gains, and the law that leads it tracks as if there were none.

use aero_controller::scenario::{self, Metrics};
use aero_controller::sweep;
use aero_model::monitor::IdState;

/// The sweep's default base on a plant with direct gains off the model and a
/// 25 ms motor lag; the loop assumes `model_lag_s`.
fn lagged_plant(model_lag_s: f64) -> Metrics {
    let mut cfg = sweep::default_base();
    cfg.rig.truth.k_pp *= 1.4;
    cfg.rig.truth.k_yy *= 0.7;
    cfg.rig.effects.motor_lag_s = 0.025;
    cfg.controller.motor_lag_s = model_lag_s;
    scenario::run(&cfg, None, |_| {}, |_| {}).unwrap()
}

fn worst_error(m: &Metrics) -> f64 {
    [
        (m.kpp_final, m.kpp_true),
        (m.kyy_final, m.kyy_true),
        (m.kpy_final, m.kpy_true),
        (m.kyp_final, m.kyp_true),
    ]
    .iter()
    .map(|(e, t)| (e / t - 1.0).abs())
    .fold(0.0, f64::max)
}

#[test]
fn a_known_motor_lag_is_not_folded_into_the_gains() {
    let known = lagged_plant(0.025);
    let unknown = lagged_plant(0.0);
    let (e_known, e_unknown) = (worst_error(&known), worst_error(&unknown));
    eprintln!(
        "known lag: worst {:.3} %, {}, rms pitch {:.2e}; unknown: worst {:.3} %, {}",
        100.0 * e_known,
        known.id_state,
        known.rms_pitch_rad,
        100.0 * e_unknown,
        unknown.id_state
    );
    assert!(e_known < 0.002, "known lag: {:.2} % off", 100.0 * e_known);
    assert!(
        e_unknown > 0.005,
        "unknown lag: {:.2} % off",
        100.0 * e_unknown
    );
    // The law leads the lag: it tracks well enough for the monitor to trust it.
    assert_eq!(known.id_state, IdState::Identified, "{known:?}");
}
