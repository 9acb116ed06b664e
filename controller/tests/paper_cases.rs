//! The paper's Section 4 claims, on the default presets.

use aero_controller::scenario::{self, Case, Metrics};

fn run(case: Case) -> Metrics {
    scenario::run(&case.preset(), Some(case), |_| {}, |_| {}).expect("preset is valid")
}

fn within(est: f64, truth: f64, tol: f64) -> bool {
    (est / truth - 1.0).abs() <= tol
}

fn sane(m: &Metrics) {
    assert!(m.all_finite, "a NaN or infinity in case {:?}", m.case);
    assert!(m.max_abs_vp <= 24.0 && m.max_abs_vy <= 24.0, "{m:?}");
}

#[test]
fn case2_identifies_the_gains_and_case1_tracks_pitch_worse() {
    let c1 = run(Case::FixedWrongGains);
    let c2 = run(Case::Identified);
    sane(&c1);
    sane(&c2);
    // Case 1 never moves its gains; Case 2 ends within 2 % of Table 1.
    assert_eq!((c1.kpp_final, c1.kyy_final), (0.099, 0.099));
    assert!(within(c2.kpp_final, 0.01144, 0.02), "k_pp {}", c2.kpp_final);
    assert!(within(c2.kyy_final, 0.01144, 0.02), "k_yy {}", c2.kyy_final);
    assert!(c2.gain_settle_s.is_some_and(|t| t < 60.0), "{c2:?}");
    assert!(
        c1.rms_pitch_rad > 10.0 * c2.rms_pitch_rad,
        "case 1 pitch RMS {} vs case 2 {}",
        c1.rms_pitch_rad,
        c2.rms_pitch_rad
    );
    // Restored tracking: a small fraction of the 0.0316 rad amplitude.
    assert!(c2.rms_pitch_rad < 1e-3 && c2.rms_yaw_rad < 1e-3, "{c2:?}");
}

#[test]
fn case3_identifies_the_gains_under_noise() {
    let c3 = run(Case::IdentifiedNoisy);
    sane(&c3);
    assert!(within(c3.kpp_final, 0.01144, 0.02), "k_pp {}", c3.kpp_final);
    assert!(within(c3.kyy_final, 0.01144, 0.02), "k_yy {}", c3.kyy_final);
    // The filter must attenuate the 0.01 rad measurement noise, not pass it on.
    assert!(c3.rms_pitch_rad < 0.005 && c3.rms_yaw_rad < 0.005, "{c3:?}");
}

#[test]
fn identification_does_not_depend_on_a_lucky_seed() {
    for seed in [7, 42] {
        let mut cfg = Case::IdentifiedNoisy.preset();
        cfg.rig.device.seed = seed;
        let m = scenario::run(&cfg, None, |_| {}, |_| {}).unwrap();
        assert!(within(m.kpp_final, 0.01144, 0.02), "seed {seed}: {m:?}");
        assert!(within(m.kyy_final, 0.01144, 0.02), "seed {seed}: {m:?}");
    }
}

#[test]
fn identifies_gains_the_controller_was_not_told() {
    // Truth differs from Table 1 in both direct gains; the guess is still 0.099.
    let mut cfg = Case::Identified.preset();
    cfg.rig.truth.k_pp = 0.016;
    cfg.rig.truth.k_yy = 0.013;
    let m = scenario::run(&cfg, None, |_| {}, |_| {}).unwrap();
    assert!(within(m.kpp_final, 0.016, 0.02), "{m:?}");
    assert!(within(m.kyy_final, 0.013, 0.02), "{m:?}");
}
