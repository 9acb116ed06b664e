//! A small Monte Carlo of the identification monitor's precision over random
//! plants (issue 13's default spread: truth and device effects). Not a CI test:
//! run it by hand,
//! `cargo test -p aero-controller --test monitor_spread -- --ignored --nocapture`.

use aero_controller::monitor::IdState;
use aero_controller::scenario::{self, Case};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

#[test]
#[ignore = "a measurement, not a check: about 20 s"]
fn monitor_precision_over_a_spread_of_plants() {
    let runs = 200;
    let mut rng = StdRng::seed_from_u64(13);
    let (mut identified, mut precise, mut rejected, mut failed) = (0, 0, 0, 0);
    let mut worst_identified: f64 = 0.0;
    let mut at = Vec::new();
    let mut all_err = Vec::new();
    for i in 0..runs {
        let mut cfg = Case::Identified.preset();
        cfg.duration_s = 60.0;
        cfg.rig.device.seed = i;
        // The design model's gains (Table 1) as the initial guess, as `aero run`
        // starts: from the paper's 0.099 a 30 s run ends before identification.
        cfg.model.k_pp = cfg.rig.truth.k_pp;
        cfg.model.k_yy = cfg.rig.truth.k_yy;
        let t = &mut cfg.rig.truth;
        loop {
            let base = Case::Identified.preset().rig.truth;
            *t = base;
            t.k_pp *= rng.random_range(0.5..2.0);
            t.k_yy *= rng.random_range(0.5..2.0);
            t.k_py *= rng.random_range(0.8..1.2);
            t.k_yp *= rng.random_range(0.8..1.2);
            t.i_p *= rng.random_range(0.8..1.2);
            t.i_y *= rng.random_range(0.8..1.2);
            t.d_vp *= rng.random_range(0.5..2.0);
            t.d_vy *= rng.random_range(0.5..2.0);
            if t.k_pp * t.k_yy - t.k_py * t.k_yp >= 0.2 * t.k_pp * t.k_yy {
                break;
            }
            rejected += 1;
        }
        cfg.rig.effects.angle_noise_std = rng.random_range(0.0..0.002);
        cfg.rig.effects.friction_nm = rng.random_range(0.0..0.003);
        cfg.rig.effects.motor_lag_s = rng.random_range(0.0..0.03);
        cfg.rig.effects.quantize = rng.random_bool(0.5);
        let m = scenario::run(&cfg, None, |_| {}, |_| {}).unwrap();
        if !m.all_finite {
            failed += 1;
            continue;
        }
        let err = (m.kpp_final / m.kpp_true - 1.0)
            .abs()
            .max((m.kyy_final / m.kyy_true - 1.0).abs());
        all_err.push(err);
        if m.id_state == IdState::Identified {
            identified += 1;
            at.push(m.identified_at_s.unwrap_or(f64::NAN));
            precise += usize::from(err <= 0.02);
            worst_identified = worst_identified.max(err);
        }
    }
    eprintln!(
        "runs {runs}, rejected plants {rejected}, non-finite {failed}, ending identified {identified}, \
         of which within 2 %: {precise} ({:.1} %), worst {:.2} %",
        100.0 * precise as f64 / identified.max(1) as f64,
        100.0 * worst_identified
    );
    at.sort_by(f64::total_cmp);
    all_err.sort_by(f64::total_cmp);
    let q = |v: &[f64], p: f64| v.get(((v.len() as f64 - 1.0) * p) as usize).copied();
    eprintln!(
        "identified_at_s p50 {:?} p95 {:?}; final worst gain error (all runs) p50 {:?} p95 {:?} max {:?}",
        q(&at, 0.5),
        q(&at, 0.95),
        q(&all_err, 0.5),
        q(&all_err, 0.95),
        all_err.last()
    );
}
