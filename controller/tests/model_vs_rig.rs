//! The controller's design model and the simulated rig's physics are written
//! apart; with the rig's extra effects off they must agree to round-off.

use aero_model::model::{Input, Params, State};
use aero_sim_device::Rig;

#[test]
fn open_loop_trajectories_agree_to_1e_9() {
    // Exaggerated l_cm makes the centripetal and Coriolis terms matter.
    for l_cm in [0.00242, 0.05] {
        let model = Params {
            l_cm,
            ..Params::default()
        };
        let mut rig = Rig::new(model);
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

/// One struct for the design model and the simulated truth, and one rule for physical
/// sense; an error still names the table the value came from.
#[test]
fn errors_name_the_table() {
    use aero_controller::scenario::ScenarioConfig;
    let base = ScenarioConfig::default();
    let err = base
        .overlay_toml("[model]\ni_y = -1.0\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("model.i_y = -1 must be > 0"), "{err}");
    let err = base
        .overlay_toml("[rig.truth]\ni_y = -1.0\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("rig.truth.i_y = -1 must be > 0"), "{err}");
    let err = base
        .overlay_toml("[rig.truth]\nk_pp = nan\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("rig.truth.k_pp = NaN must be finite"), "{err}");
}
