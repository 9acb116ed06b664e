//! The controller's design model and the simulated rig's physics are written
//! apart; with the rig's extra effects off they must agree to round-off.

use aero_controller::model::{Input, Params, State};
use aero_sim_device::{Rig, RigParams};

#[test]
fn open_loop_trajectories_agree_to_1e_9() {
    // Exaggerated l_cm makes the centripetal and Coriolis terms matter.
    for l_cm in [0.00242, 0.05] {
        let truth = RigParams {
            l_cm,
            ..RigParams::default()
        };
        let model = Params {
            l_cm,
            ..Params::default()
        };
        let mut rig = Rig::new(truth);
        rig.state.q = [0.2, -0.5];
        rig.state.q_dot = [0.3, 1.5];
        let mut x = State::new(0.2, 0.3, -0.5, 1.5);
        let dt = 1e-3;
        let mut max_err: f64 = 0.0;
        for k in 0..20_000 {
            let t = k as f64 * dt;
            let u = [3.0 * (1.7 * t).sin(), -2.0 + 4.0 * (0.6 * t).cos()];
            rig.set_voltage(u);
            rig.step(dt);
            x = model.rk4_step(&x, &Input::new(u[0], u[1]), dt);
            let s = rig.state;
            let truth = State::new(s.q[0], s.q_dot[0], s.q[1], s.q_dot[1]);
            max_err = max_err.max((truth - x).amax());
        }
        assert!(max_err < 1e-9, "l_cm {l_cm}: max difference {max_err:e}");
        // Sanity: the trajectory went somewhere, so agreement is not trivial.
        assert!(x.amax() > 1.0, "{x}");
    }
}

/// One rule for physical sense on both sides: every field of the design model and of
/// the simulated truth accepts and refuses the same values.
#[test]
fn model_and_truth_accept_the_same_values() {
    type Field = (
        &'static str,
        fn(&mut Params) -> &mut f64,
        fn(&mut RigParams) -> &mut f64,
    );
    let fields: [Field; 11] = [
        ("i_p", |p| &mut p.i_p, |p| &mut p.i_p),
        ("i_y", |p| &mut p.i_y, |p| &mut p.i_y),
        ("l_cm", |p| &mut p.l_cm, |p| &mut p.l_cm),
        ("m", |p| &mut p.m, |p| &mut p.m),
        ("g", |p| &mut p.g, |p| &mut p.g),
        ("k_pp", |p| &mut p.k_pp, |p| &mut p.k_pp),
        ("k_yy", |p| &mut p.k_yy, |p| &mut p.k_yy),
        ("k_yp", |p| &mut p.k_yp, |p| &mut p.k_yp),
        ("k_py", |p| &mut p.k_py, |p| &mut p.k_py),
        ("d_vp", |p| &mut p.d_vp, |p| &mut p.d_vp),
        ("d_vy", |p| &mut p.d_vy, |p| &mut p.d_vy),
    ];
    let mut refused = 0;
    for (name, model_field, truth_field) in fields {
        for v in [
            -1.0,
            -1e-12,
            0.0,
            1e-12,
            1.0,
            1e300,
            f64::NAN,
            f64::INFINITY,
        ] {
            let mut model = Params::default();
            *model_field(&mut model) = v;
            let mut truth = RigParams::default();
            *truth_field(&mut truth) = v;
            let (m, t) = (model.validate().is_ok(), truth.validate().is_ok());
            assert_eq!(m, t, "{name} = {v}: model accepts {m}, truth accepts {t}");
            refused += usize::from(!m);
        }
    }
    // NaN and ∞ for every field, negatives for seven, zero for the inertias.
    assert_eq!(
        refused,
        11 * 2 + 7 * 2 + 2,
        "the rule changed: update this count"
    );
}
