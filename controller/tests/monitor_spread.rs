//! A small Monte Carlo of the identification monitor's precision over random
//! plants (the truth spread of issue 13, without the device effects, which
//! `aero sim` does not model yet). Not a CI test: run it by hand,
//! `cargo test -p aero-controller --test monitor_spread -- --ignored --nocapture`.

use aero_controller::monitor::IdState;
use aero_controller::scenario::{self, Case};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

#[test]
#[ignore = "a measurement, not a check: about 20 s"]
fn monitor_precision_over_a_spread_of_plants() {
    let runs = 300;
    let mut rng = StdRng::seed_from_u64(13);
    let (mut identified, mut precise, mut rejected, mut failed) = (0, 0, 0, 0);
    let mut worst_identified: f64 = 0.0;
    for i in 0..runs {
        let mut cfg = Case::Identified.preset();
        cfg.duration_s = 30.0;
        cfg.seed = i;
        let t = &mut cfg.truth;
        loop {
            let base = Case::Identified.preset().truth;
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
        cfg.noise.angle_std_rad = rng.random_range(0.0..0.002);
        let m = scenario::run(&cfg, None, |_| {}, |_| {}).unwrap();
        if !m.all_finite {
            failed += 1;
            continue;
        }
        let err = (m.kpp_final / m.kpp_true - 1.0)
            .abs()
            .max((m.kyy_final / m.kyy_true - 1.0).abs());
        if m.id_state == IdState::Identified {
            identified += 1;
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
}
