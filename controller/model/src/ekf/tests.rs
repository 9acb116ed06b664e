use super::*;
use crate::ekf::Identify;
use nalgebra::DMatrix;
use serde::Deserialize;

fn cov(ekf: &Ekf) -> DMatrix<f64> {
    let n = ekf.dim();
    DMatrix::from_fn(n, n, |i, j| ekf.covariance_entry(i, j))
}

fn identify(mode: Identify) -> EkfConfig {
    EkfConfig {
        identify: mode,
        ..EkfConfig::default()
    }
}

#[test]
fn frozen_gains_do_not_move() {
    let model = Params {
        k_pp: 0.099,
        k_yy: 0.099,
        ..Params::default()
    };
    let mut ekf = Ekf::new(model, identify(Identify::None));
    assert_eq!(ekf.dim(), 4);
    for _ in 0..500 {
        ekf.update(&Vector2::new(0.1, -0.2));
        ekf.predict(&Input::new(3.0, 2.0), 1e-3);
    }
    assert_eq!(ekf.gains(), (0.099, 0.099));
    assert!(ekf.health().is_ok());
}

#[test]
fn identify_reads_names_and_the_old_booleans() {
    #[derive(Deserialize)]
    struct T {
        identify: Identify,
    }
    let read = |s: &str| toml::from_str::<T>(s).map(|t| t.identify);
    assert_eq!(read("identify = false").unwrap(), Identify::None);
    assert_eq!(read("identify = true").unwrap(), Identify::Direct);
    assert_eq!(read("identify = \"all\"").unwrap(), Identify::All);
    assert_eq!(read("identify = \"none\"").unwrap(), Identify::None);
    let err = read("identify = \"most\"").unwrap_err().to_string();
    assert!(err.contains("most") && err.contains("\"all\""), "{err}");
    let cfg: EkfConfig =
        toml::from_str(&toml::to_string(&identify(Identify::All)).unwrap()).unwrap();
    assert_eq!(cfg.identify, Identify::All);
}

#[test]
fn covariance_stays_symmetric_positive_definite() {
    for mode in [Identify::Direct, Identify::All] {
        for friction in [false, true] {
            let cfg = EkfConfig {
                friction,
                ..identify(mode)
            };
            let mut ekf = Ekf::new(Params::default(), cfg);
            for i in 0..5000 {
                let t = i as f64 * 1e-3;
                ekf.update(&Vector2::new(0.05 * t.sin(), 0.1 * (0.5 * t).cos()));
                ekf.predict(&Input::new(2.0 * t.cos(), -1.5), 1e-3);
            }
            let p = cov(&ekf);
            assert_eq!((&p - p.transpose()).amax(), 0.0);
            let eig = p.symmetric_eigenvalues();
            assert!(
                eig.min() > 0.0,
                "{mode:?} friction {friction}: eigenvalues {eig}"
            );
        }
    }
}

#[test]
fn gain_estimates_are_kept_in_range() {
    let cfg = EkfConfig {
        k_pp_range: [0.005, 0.05],
        ..EkfConfig::default()
    };
    let mut ekf = Ekf::new(
        Params {
            k_pp: 0.2,
            ..Params::default()
        },
        cfg,
    );
    assert_eq!(ekf.gains().0, 0.05);
    // A wildly wrong measurement must not push the gain out of its range.
    ekf.predict(&Input::new(24.0, 0.0), 1e-3);
    ekf.update(&Vector2::new(-50.0, 0.0));
    let (k_pp, _) = ekf.gains();
    assert!((0.005..=0.05).contains(&k_pp), "{k_pp}");
}

/// Open-loop excitation of `truth`, the filter starting from the design model.
fn identify_open_loop(truth: Params, cfg: EkfConfig, seconds: f64) -> Ekf {
    let mut ekf = Ekf::new(Params::default(), cfg);
    let mut x = State::zeros();
    let dt = 1e-3;
    for i in 0..(seconds / dt) as usize {
        let t = i as f64 * dt;
        let u = Input::new(2.0 * (2.0 * t).sin(), 1.5 * (1.3 * t).cos());
        ekf.update(&Vector2::new(x[0], x[2]));
        ekf.predict(&u, dt);
        x = truth.rk4_step(&x, &u, dt);
    }
    ekf
}

#[test]
fn identifies_gains_on_an_open_loop_excitation() {
    // Truth = the design model with other gains; the filter must find them.
    let truth = Params {
        k_pp: 0.02,
        k_yy: 0.015,
        ..Params::default()
    };
    let ekf = identify_open_loop(truth, EkfConfig::default(), 30.0);
    let (k_pp, k_yy) = ekf.gains();
    assert!((k_pp / 0.02 - 1.0).abs() < 0.02, "k_pp {k_pp}");
    assert!((k_yy / 0.015 - 1.0).abs() < 0.02, "k_yy {k_yy}");
}

#[test]
fn all_identifies_the_cross_gains_too() {
    let d = Params::default();
    let truth = Params {
        k_py: d.k_py * 1.2,
        k_yp: d.k_yp * 0.8,
        ..d
    };
    let all = identify_open_loop(truth, identify(Identify::All), 30.0).all_gains();
    for (name, est, tru) in [
        ("k_pp", all.k_pp, truth.k_pp),
        ("k_yy", all.k_yy, truth.k_yy),
        ("k_py", all.k_py, truth.k_py),
        ("k_yp", all.k_yp, truth.k_yp),
    ] {
        assert!((est / tru - 1.0).abs() < 0.02, "{name}: {est} vs {tru}");
    }
    // "direct" cannot: the cross gains stay at the model's and bias the others.
    let direct = identify_open_loop(truth, EkfConfig::default(), 30.0).all_gains();
    assert_eq!(direct.k_py, d.k_py);
    assert!((direct.k_pp / truth.k_pp - 1.0).abs() > 0.02, "{direct:?}");
}

#[test]
fn paused_learning_holds_the_gains_and_their_variance() {
    let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
    for i in 0..2000 {
        let t = i as f64 * 1e-3;
        ekf.update(&Vector2::new(0.02 * t.sin(), 0.0));
        ekf.predict(&Input::new(1.0, 0.5), 1e-3);
    }
    let gains = ekf.gains();
    let var = |e: &Ekf| {
        (
            e.param_variance(ParamKind::KPp).unwrap(),
            e.param_variance(ParamKind::KYy).unwrap(),
        )
    };
    let before = var(&ekf);
    ekf.set_learning(false);
    for i in 0..2000 {
        ekf.update(&Vector2::new(0.01 * (i % 7) as f64, -0.003));
        ekf.predict(&Input::zeros(), 1e-3);
    }
    assert_eq!(ekf.gains(), gains);
    let held = var(&ekf);
    assert!((held.0 - before.0).abs() < 1e-9 * before.0);
    assert!((held.1 - before.1).abs() < 1e-9 * before.1);
    assert!(cov(&ekf).symmetric_eigenvalues().min() > 0.0);
    ekf.set_learning(true);
    ekf.predict(&Input::zeros(), 1e-3);
    assert!(var(&ekf).0 > held.0, "Q again once learning resumes");
}

#[test]
fn reset_state_keeps_the_gains() {
    let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
    for _ in 0..100 {
        ekf.update(&Vector2::new(0.3, 0.1));
        ekf.predict(&Input::new(1.0, 1.0), 1e-3);
    }
    let gains = ekf.gains();
    let p_gains = ekf.covariance_entry(4, 4);
    ekf.reset_state();
    assert_eq!(ekf.state(), State::zeros());
    assert_eq!(ekf.gains(), gains);
    assert_eq!(ekf.covariance_entry(4, 4), p_gains);
    assert_eq!(ekf.covariance_entry(0, 4), 0.0);
}

#[test]
fn health_reports_non_finite_state() {
    let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
    ekf.update(&Vector2::new(f64::NAN, 0.0));
    assert_eq!(ekf.health(), Err(EkfFault::NonFiniteState));
}

// --- Time: Q and R per second, predictions split into nominal steps. ---

#[test]
fn q_is_per_second_a_late_sample_gets_its_share_not_a_second_q() {
    let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
    let before = ekf.covariance_entry(4, 4);
    ekf.predict(&Input::zeros(), 1e-3);
    let one = ekf.covariance_entry(4, 4) - before;
    // At 1 kHz exactly the paper's per-sample Q.
    assert!((one - 1.0).abs() < 1e-12, "{one}");
    // 1 µs late: one step of 1.001 ms, Q·1.001 — not two.
    let before = ekf.covariance_entry(4, 4);
    ekf.predict(&Input::zeros(), 1.001e-3);
    let late = ekf.covariance_entry(4, 4) - before;
    assert!((late - 1.001).abs() < 1e-9, "{late}");
}

#[test]
fn a_gap_is_predicted_in_nominal_steps() {
    let u = Input::new(3.0, -2.0);
    let mut a = Ekf::new(Params::default(), EkfConfig::default());
    let mut b = a.clone();
    a.update(&Vector2::new(0.01, 0.02));
    b.update(&Vector2::new(0.01, 0.02));
    a.predict(&u, 10e-3);
    for _ in 0..10 {
        b.predict(&u, 1e-3);
    }
    for i in 0..6 {
        assert!((a.augmented_state()[i] - b.augmented_state()[i]).abs() < 1e-12);
        for j in 0..6 {
            let (pa, pb) = (a.covariance_entry(i, j), b.covariance_entry(i, j));
            assert!(
                (pa - pb).abs() <= 1e-9 * (1.0 + pb.abs()),
                "P[{i}][{j}] {pa} vs {pb}"
            );
        }
    }
}

#[test]
fn the_filter_is_the_same_at_another_rate() {
    // The same open-loop identification at 1 kHz and 4 kHz must end at the
    // same gains: Q_k = Q_c dt and R_k = R_c / dt make the rate irrelevant.
    let truth = Params {
        k_pp: 0.02,
        k_yy: 0.015,
        ..Params::default()
    };
    let run = |rate: f64| {
        let dt = 1.0 / rate;
        let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
        ekf.set_nominal_period(dt);
        let mut x = State::zeros();
        for i in 0..(10.0 * rate) as usize {
            let t = i as f64 * dt;
            let u = Input::new(2.0 * (2.0 * t).sin(), 1.5 * (1.3 * t).cos());
            ekf.update(&Vector2::new(x[0], x[2]));
            ekf.predict(&u, dt);
            x = truth.rk4_step(&x, &u, dt);
        }
        ekf.gains()
    };
    let (a, b) = (run(1000.0), run(4000.0));
    assert!((a.0 / b.0 - 1.0).abs() < 0.01, "{a:?} vs {b:?}");
    assert!((a.1 / b.1 - 1.0).abs() < 0.01, "{a:?} vs {b:?}");
}

#[test]
fn r_is_per_second_at_1khz_it_is_the_papers() {
    let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
    ekf.predict(&Input::zeros(), 1e-3);
    let p00 = ekf.covariance_entry(0, 0);
    let (p02, p22) = (ekf.covariance_entry(0, 2), ekf.covariance_entry(2, 2));
    assert_eq!(p02, 0.0);
    let _ = p22;
    ekf.update(&Vector2::new(1.0, 0.0));
    let gain = ekf.state()[0];
    assert!((gain - p00 / (p00 + 4e6)).abs() < 1e-15, "{gain}");
    // Over 2 ms the measurement stands for twice the time: R_k halves.
    let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
    ekf.predict(&Input::zeros(), 2e-3);
    let p00 = ekf.covariance_entry(0, 0);
    ekf.update(&Vector2::new(1.0, 0.0));
    let gain = ekf.state()[0];
    assert!((gain - p00 / (p00 + 2e6)).abs() < 1e-15, "{gain}");
}

// --- det B can't flip sign. ---

fn det_fraction(g: Gains) -> f64 {
    (g.k_pp * g.k_yy - g.k_py * g.k_yp) / (g.k_pp * g.k_yy)
}

#[test]
fn det_b_guard_keeps_the_estimates_away_from_singular() {
    // Direct gains at sqrt(k_py k_yp): det B = 0 would follow.
    let k = (0.0098f64 * 0.0095).sqrt();
    let model = Params {
        k_pp: k,
        k_yy: k,
        ..Params::default()
    };
    for mode in [Identify::Direct, Identify::All] {
        let ekf = Ekf::new(model, identify(mode));
        let f = det_fraction(ekf.all_gains());
        assert!((f - 0.1).abs() < 1e-12, "{mode:?}: {f}");
    }
    // Measurements that pull the gains down hard never cross it.
    let mut ekf = Ekf::new(Params::default(), EkfConfig::default());
    for i in 0..3000 {
        ekf.update(&Vector2::new(if i > 10 { 5.0 } else { 0.0 }, 5.0));
        ekf.predict(&Input::new(-24.0, -24.0), 1e-3);
        assert!(
            det_fraction(ekf.all_gains()) >= 0.1 - 1e-12,
            "step {i}: {:?}",
            ekf.all_gains()
        );
    }
}

// --- The Jacobian of the augmented model against finite differences. ---

/// ẋ_e of the augmented state (parameter rows zero) for `ekf`'s layout.
fn augmented_dynamics(ekf: &Ekf, xe: &[f64], u: &Input) -> Vec<f64> {
    let mut e = ekf.clone();
    e.x[..xe.len()].copy_from_slice(xe);
    e.store_values();
    let x = e.state();
    let dx = dynamics(&e.params(), e.friction_model().as_ref(), &x, u);
    let mut out = vec![0.0; xe.len()];
    out[..4].copy_from_slice(dx.as_slice());
    out
}

#[test]
fn augmented_jacobian_matches_central_differences() {
    let points = [
        ([0.3, -0.7, 1.2, 2.1], Input::new(5.0, -3.0)),
        ([-0.9, 1.5, -0.4, -3.3], Input::new(-12.0, 20.0)),
        ([0.5, 0.004, 0.0, -0.006], Input::new(2.0, 1.0)),
    ];
    // Exaggerated l_cm so the θ-dependence of J_y is not lost in round-off.
    let model = Params {
        l_cm: 0.05,
        ..Params::default()
    };
    for friction in [false, true] {
        let cfg = EkfConfig {
            friction,
            ..identify(Identify::All)
        };
        let mut ekf = Ekf::new(model, cfg);
        let n = ekf.dim();
        assert_eq!(n, if friction { 10 } else { 8 });
        for (x, u) in points {
            ekf.x[..4].copy_from_slice(&x);
            if friction {
                ekf.x[8] = 0.002;
                ekf.x[9] = 0.003;
            }
            ekf.store_values();
            let xs = ekf.state();
            let (a1, a3) = ekf.jacobian_rows::<10>(
                &ekf.params(),
                ekf.friction_model().as_ref(),
                &xs,
                &u,
                xs[0].sin_cos(),
            );
            let base: Vec<f64> = ekf.augmented_state().to_vec();
            for col in 0..n {
                let h = 1e-6 * (1.0 + base[col].abs()) * if col >= 4 { 1e-2 } else { 1.0 };
                let (mut xp, mut xm) = (base.clone(), base.clone());
                xp[col] += h;
                xm[col] -= h;
                let fp = augmented_dynamics(&ekf, &xp, &u);
                let fm = augmented_dynamics(&ekf, &xm, &u);
                for row in 0..n {
                    let fd = (fp[row] - fm[row]) / (2.0 * h);
                    let analytic = match row {
                        0 => f64::from(u8::from(col == 1)),
                        2 => f64::from(u8::from(col == 3)),
                        1 => a1[col],
                        3 => a3[col],
                        _ => 0.0,
                    };
                    assert!(
                        (analytic - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                        "friction {friction} x {x:?}: d f{row}/d x{col}: analytic {analytic} vs fd {fd}"
                    );
                }
            }
        }
    }
}

#[test]
fn sparse_covariance_step_equals_the_dense_product() {
    let mut ekf = Ekf::new(Params::default(), identify(Identify::All));
    for i in 0..50 {
        ekf.update(&Vector2::new(0.01 * i as f64, -0.02));
        ekf.predict(&Input::new(3.0, -1.0), 1e-3);
    }
    let n = ekf.dim();
    let x = ekf.state();
    let u = Input::new(3.0, -1.0);
    let (a1, a3) = ekf.jacobian_rows::<8>(&ekf.params(), None, &x, &u, x[0].sin_cos());
    let h = 1e-3;
    let mut f = DMatrix::<f64>::identity(n, n);
    f[(0, 1)] += h;
    f[(2, 3)] += h;
    for j in 0..n {
        f[(1, j)] += h * a1[j];
        f[(3, j)] += h * a3[j];
    }
    let dense = &f * cov(&ekf) * f.transpose();
    let mut p = ekf.p;
    predict_cov::<8>(&mut p, &a1, &a3, h);
    for i in 0..n {
        for j in 0..n {
            let d = dense[(i, j)];
            assert!(
                (p[i][j] - d).abs() <= 1e-12 * (1.0 + d.abs()),
                "[{i}][{j}] {} vs {d}",
                p[i][j]
            );
        }
    }
}

#[test]
fn switching_identification_keeps_what_was_learnt() {
    let truth = Params {
        k_pp: 0.02,
        k_yy: 0.015,
        ..Params::default()
    };
    let mut ekf = identify_open_loop(truth, EkfConfig::default(), 10.0);
    let (k_pp, k_yy) = ekf.gains();
    let p_yy = ekf.param_variance(ParamKind::KYy).unwrap();
    ekf.retune(identify(Identify::All));
    assert_eq!(ekf.dim(), 8);
    assert_eq!(ekf.gains(), (k_pp, k_yy));
    assert_eq!(ekf.param_variance(ParamKind::KYy), Some(p_yy));
    assert_eq!(ekf.param_variance(ParamKind::KPy), Some(1.0));
    ekf.retune(identify(Identify::None));
    assert_eq!(ekf.dim(), 4);
    assert_eq!(ekf.gains(), (k_pp, k_yy), "none holds the learnt gains");
}

// --- The structured kernels against a dense reference. ---

/// One prediction step written densely: `x` by classical RK4 on [`dynamics`]
/// (four `sin_cos`, no shortcuts), `P ← F P Fᵀ + Q_k` with `F = I + A h` and
/// `A` filled entry by entry.
fn dense_predict(ekf: &Ekf, u: &Input, h: f64) -> (Vec<f64>, DMatrix<f64>) {
    let n = ekf.dim();
    let params = ekf.params();
    let friction = ekf.friction_model();
    let x = ekf.state();
    let f = |x: &State| dynamics(&params, friction.as_ref(), x, u);
    let k1 = f(&x);
    let k2 = f(&(x + k1 * (0.5 * h)));
    let k3 = f(&(x + k2 * (0.5 * h)));
    let k4 = f(&(x + k3 * h));
    let x_next = x + (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);

    let mut a = DMatrix::<f64>::zeros(n, n);
    let js = params.state_jacobian(&x, u);
    for r in 0..4 {
        for c in 0..4 {
            a[(r, c)] = js[(r, c)];
        }
    }
    let jp = params.pitch_inertia();
    let jy = params.yaw_inertia(x[0]);
    let (mut sign_p, mut sign_y) = (0.0, 0.0);
    if let Some(fr) = friction {
        let eps = fr.epsilon;
        let (slope_p, slope_y);
        (sign_p, slope_p) = crate::ekf::friction::smooth_sign_and_slope(x[1] / eps);
        (sign_y, slope_y) = crate::ekf::friction::smooth_sign_and_slope(x[3] / eps);
        a[(1, 1)] += -fr.torque[0] * slope_p / eps / jp;
        a[(3, 3)] += -fr.torque[1] * slope_y / eps / jy;
        // τ_y / J_y(θ): the quotient rule.
        let djy = 2.0 * params.m * params.l_cm * params.l_cm * x[0].sin() * x[0].cos();
        a[(3, 0)] -= -fr.torque[1] * sign_y * djy / (jy * jy);
    }
    for (i, kind) in ekf.param_kinds().iter().enumerate() {
        let col = i + 4;
        match kind {
            ParamKind::KPp => a[(1, col)] = u[0] / jp,
            ParamKind::KPy => a[(1, col)] = u[1] / jp,
            ParamKind::KYy => a[(3, col)] = u[1] / jy,
            ParamKind::KYp => a[(3, col)] = u[0] / jy,
            ParamKind::FrictionP => a[(1, col)] = -sign_p / jp,
            ParamKind::FrictionY => a[(3, col)] = -sign_y / jy,
        }
    }
    let f = DMatrix::<f64>::identity(n, n) + a * h;
    let mut p = &f * cov(ekf) * f.transpose();
    let q_rows = if ekf.learning() { n } else { 4 };
    for i in 0..q_rows {
        p[(i, i)] += ekf.q_c[i] * h;
    }
    let mut xe = ekf.augmented_state().to_vec();
    xe[..4].copy_from_slice(x_next.as_slice());
    (xe, p)
}

/// One measurement update written densely: `K = P Hᵀ S⁻¹` (parameter rows zero
/// while learning is paused) and the Joseph form as matrix products.
fn dense_update(ekf: &Ekf, y: &Vector2<f64>) -> (Vec<f64>, DMatrix<f64>) {
    let n = ekf.dim();
    let p = cov(ekf);
    let mut hm = DMatrix::<f64>::zeros(2, n);
    hm[(0, 0)] = 1.0;
    hm[(1, 2)] = 1.0;
    let dt = if ekf.since_update > 0.0 {
        ekf.since_update
    } else {
        ekf.nominal_dt
    };
    let r = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
        ekf.r_c[0] / dt,
        ekf.r_c[1] / dt,
    ]));
    let s = &hm * &p * hm.transpose() + &r;
    let mut k = &p * hm.transpose() * s.try_inverse().unwrap();
    if !ekf.learning() {
        for i in 4..n {
            k[(i, 0)] = 0.0;
            k[(i, 1)] = 0.0;
        }
    }
    let xe = nalgebra::DVector::from_column_slice(ekf.augmented_state());
    let e = nalgebra::DVector::from_vec(vec![y[0] - xe[0], y[1] - xe[2]]);
    let x_new = &xe + &k * e;
    let ikh = DMatrix::<f64>::identity(n, n) - &k * &hm;
    let p_new = &ikh * p * ikh.transpose() + &k * r * k.transpose();
    (x_new.as_slice().to_vec(), p_new)
}

/// `|a − b| ≤ tol` in the covariance's own scale `√(P_ii P_jj)` (before or after).
fn assert_close(what: &str, got: &DMatrix<f64>, want: &DMatrix<f64>, before: &DMatrix<f64>) {
    let n = want.nrows();
    for i in 0..n {
        for j in 0..n {
            let scale = (want[(i, i)] * want[(j, j)])
                .sqrt()
                .max((before[(i, i)] * before[(j, j)]).sqrt());
            let err = (got[(i, j)] - want[(i, j)]).abs();
            assert!(
                err <= 1e-12 * scale,
                "{what}: P[{i}][{j}] = {} vs dense {} (error {:.2e} of scale {scale:.2e})",
                got[(i, j)],
                want[(i, j)],
                err / scale
            );
        }
    }
}

fn assert_state_close(what: &str, got: &[f64], want: &[f64]) {
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-12 * w.abs().max(1e-9),
            "{what}: x[{i}] = {g} vs dense {w}"
        );
    }
}

#[test]
fn structured_predict_and_update_equal_the_dense_reference() {
    use rand::{Rng, SeedableRng, rngs::StdRng};
    let mut rng = StdRng::seed_from_u64(13);
    // Exaggerated l_cm so the θ-dependence of J_y and the Coriolis terms count.
    let model = Params {
        l_cm: 0.05,
        ..Params::default()
    };
    let layouts = [
        (Identify::None, false),
        (Identify::Direct, false),
        (Identify::All, false),
        (Identify::Direct, true),
        (Identify::All, true),
    ];
    for (mode, friction) in layouts {
        for learning in [true, false] {
            for trial in 0..40 {
                let cfg = EkfConfig {
                    friction,
                    r_diag: [
                        10f64.powf(rng.random_range(-2.0..7.0)),
                        10f64.powf(rng.random_range(-2.0..7.0)),
                    ],
                    ..identify(mode)
                };
                let mut ekf = Ekf::new(model, cfg);
                ekf.set_learning(learning);
                let n = ekf.dim();
                let what = format!("{mode:?} friction {friction} learning {learning} #{trial}");
                for i in 0..4 {
                    let span = if i % 2 == 0 { 1.0 } else { 3.0 };
                    ekf.x[i] = rng.random_range(-span..span);
                }
                for (i, kind) in ekf.param_kinds().to_vec().iter().enumerate() {
                    let [lo, hi] = match kind {
                        ParamKind::FrictionP | ParamKind::FrictionY => [0.0, 0.01],
                        _ => [0.005, 0.05],
                    };
                    ekf.x[i + 4] = rng.random_range(lo..hi);
                }
                ekf.store_values();
                // A random symmetric positive definite P with scales 1e-4 … 10.
                let d: Vec<f64> = (0..n)
                    .map(|_| 10f64.powf(rng.random_range(-2.0..0.5)))
                    .collect();
                let l = DMatrix::<f64>::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
                let core = &l * l.transpose() + DMatrix::<f64>::identity(n, n) * 0.1;
                for i in 0..n {
                    for j in 0..n {
                        ekf.p[i][j] = d[i] * core[(i, j)] * d[j];
                    }
                }
                let u = Input::new(rng.random_range(-24.0..24.0), rng.random_range(-24.0..24.0));

                let before = cov(&ekf);
                let (x_dense, p_dense) = dense_predict(&ekf, &u, 1e-3);
                ekf.predict(&u, 1e-3);
                assert_state_close(&format!("predict {what}"), ekf.augmented_state(), &x_dense);
                assert_close(&format!("predict {what}"), &cov(&ekf), &p_dense, &before);

                let y = Vector2::new(
                    ekf.x[0] + rng.random_range(-0.05..0.05),
                    ekf.x[2] + rng.random_range(-0.05..0.05),
                );
                let before = cov(&ekf);
                let (x_dense, p_dense) = dense_update(&ekf, &y);
                // The bounds and the det-B guard act after both alike.
                let mut reference = ekf.clone();
                reference.x[..n].copy_from_slice(&x_dense);
                reference.constrain();
                ekf.update(&y);
                assert_state_close(
                    &format!("update {what}"),
                    ekf.augmented_state(),
                    reference.augmented_state(),
                );
                assert_close(&format!("update {what}"), &cov(&ekf), &p_dense, &before);
            }
        }
    }
}

#[test]
fn a_known_friction_is_in_the_model_held_or_as_the_start() {
    let known = [0.002, 0.001];
    let held = Ekf::new(
        Params::default(),
        EkfConfig {
            friction_torque: known,
            ..EkfConfig::default()
        },
    );
    assert_eq!(held.dim(), 6, "a held friction is not a state");
    assert_eq!(held.friction(), known);
    let f = held
        .friction_model()
        .expect("the known friction is modelled");
    assert_eq!(f.torque, known);
    // It slows a spinning beam as the truth with that friction would.
    let mut a = held.clone();
    let mut truth = Ekf::new(
        Params::default(),
        EkfConfig {
            friction: true,
            friction_torque: known,
            ..EkfConfig::default()
        },
    );
    assert_eq!(truth.friction(), known, "the estimates start at it");
    a.restart_state([0.0, 0.5, 0.0, 0.5]);
    truth.restart_state([0.0, 0.5, 0.0, 0.5]);
    let mut none = Ekf::new(Params::default(), EkfConfig::default());
    none.restart_state([0.0, 0.5, 0.0, 0.5]);
    assert!(none.friction_model().is_none());
    for _ in 0..100 {
        a.predict(&Input::zeros(), 1e-3);
        truth.predict(&Input::zeros(), 1e-3);
        none.predict(&Input::zeros(), 1e-3);
    }
    assert_eq!(a.state(), truth.state());
    assert!(a.state()[1] < none.state()[1] && a.state()[3] < none.state()[3]);
    let err = EkfConfig {
        friction_torque: [0.0, 0.06],
        ..EkfConfig::default()
    }
    .validate()
    .unwrap_err();
    assert!(err.contains("ekf.friction_torque[1]"), "{err}");
}

/// A filter that would start diverged is refused by its config, naming both keys:
/// the pipeline would reset it at every sample.
#[test]
fn an_initial_covariance_above_the_divergence_limit_is_refused() {
    let cfg = EkfConfig {
        max_trace: 100.0,
        ..EkfConfig::default()
    };
    assert!(
        cfg.validate().is_ok(),
        "the default P0 (trace 6) is below 100"
    );
    let err = EkfConfig {
        p0_diag: [1.0, 1.0, 1.0, 1.0, 50.0, 50.0],
        ..cfg
    }
    .validate()
    .unwrap_err();
    assert!(
        err.contains("ekf.max_trace") && err.contains("p0_diag"),
        "{err}"
    );
    // Only the states the filter has count: cross-gain variances without `all`.
    let cross = EkfConfig {
        p0_cross: [60.0, 60.0],
        ..cfg
    };
    assert!(cross.validate().is_ok());
    assert!(
        EkfConfig {
            identify: crate::ekf::Identify::All,
            ..cross
        }
        .validate()
        .is_err()
    );
}
