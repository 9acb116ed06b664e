//! The identification monitor on the paper's Case 2, in closed loop.

use aero_controller::scenario::{self, Case, GAIN_SETTLE_TOLERANCE};
use aero_model::monitor::IdState;
use aero_model::reference::{Reference, ReferencePair};

#[test]
fn case2_says_identified_late_enough_and_soon_enough() {
    let cfg = Case::Identified.preset();
    let truth = (cfg.rig.truth.k_pp, cfg.rig.truth.k_yy);
    let mut first_identified = None;
    let mut worst_error_when_identified: f64 = 0.0;
    let m = scenario::run(
        &cfg,
        None,
        |row| {
            let r = &row.out;
            if r.id_state == IdState::Identified {
                let err = (r.kpp_hat / truth.0 - 1.0)
                    .abs()
                    .max((r.kyy_hat / truth.1 - 1.0).abs());
                worst_error_when_identified = worst_error_when_identified.max(err);
                first_identified.get_or_insert(r.t);
            }
        },
        |_| {},
    )
    .unwrap();
    let settle = m.gain_settle_s.expect("case 2 settles");
    let at = first_identified.expect("case 2 is identified");
    assert!(
        worst_error_when_identified < 0.05,
        "identified with a gain {:.1} % off",
        100.0 * worst_error_when_identified
    );
    assert!(
        at <= 1.5 * settle,
        "identified at {at:.1} s, gains within {} % from {settle:.1} s",
        100.0 * GAIN_SETTLE_TOLERANCE
    );
    assert_eq!(m.id_state, IdState::Identified);
    assert!(m.identified_at_s.is_some());
    eprintln!("identified at {at:.2} s; gains within 2 % from {settle:.2} s");
}

#[test]
fn a_constant_reference_for_30_s_is_lost() {
    // Case 2's gains from a converged run, then 30 s of a constant reference.
    let mut cfg = Case::Identified.preset();
    let converged = scenario::run(&cfg, None, |_| {}, |_| {}).unwrap();
    assert_eq!(converged.id_state, IdState::Identified);
    cfg.model.k_pp = converged.kpp_final;
    cfg.model.k_yy = converged.kyy_final;
    cfg.duration_s = 30.0;
    cfg.reference = ReferencePair {
        pitch: Reference::Constant { value: 0.02 },
        yaw: Reference::Constant { value: 0.1 },
    };
    let m = scenario::run(&cfg, None, |_| {}, |_| {}).unwrap();
    assert_eq!(m.id_state, IdState::Lost, "{m:?}");
}
