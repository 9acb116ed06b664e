use super::*;
use crate::ekf::Friction;
use crate::reference::{IDENTIFY_PERIOD_S, Multisine, Reference, ReferencePair};

/// A closed loop around `truth` (a PD law on the true state with gravity
/// compensation and Table 1's decoupling, not the FL law: the fit must not depend
/// on which law ran), sampled
/// at `rate_hz`, driven by the identification excitation; `noise` adds a
/// deterministic pseudo-random error to the recorded angles (and so, through the
/// law, to the voltages). With `tied`, the yaw voltage is the pitch one.
fn closed_loop(truth: &Model, seconds: f64, rate_hz: f64, noise: f64, tied: bool) -> Vec<[f64; 5]> {
    let reference = ReferencePair::identification();
    let p = truth.params;
    let friction = Friction {
        torque: truth.friction,
        epsilon: truth.friction_epsilon,
    };
    let dt = 1.0 / rate_hz;
    let n = (seconds * rate_hz) as usize;
    let mut x = State::zeros();
    let mut lag = [0.0; 2];
    let mut seed = 0x2545_f491_4f6c_dd1d_u64;
    let mut rand = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * dt;
        let r = reference.eval(t);
        let y = [x[0] + noise * rand(), x[2] + noise * rand()];
        let acc = [
            r.acc[0] - 1.7 * (x[1] - r.vel[0]) - 7.0 * (y[0] - r.pos[0]),
            r.acc[1] - 1.7 * (x[3] - r.vel[1]) - 7.0 * (y[1] - r.pos[1]),
        ];
        // Torques to voltages through Table 1's B, as a lab's first model would.
        let d = Params::default();
        let tau = [
            d.pitch_inertia() * acc[0] + d.m * d.g * d.l_cm * y[0].sin(),
            d.i_y * acc[1],
        ];
        let det = d.k_pp * d.k_yy - d.k_py * d.k_yp;
        let vp = ((d.k_yy * tau[0] - d.k_py * tau[1]) / det).clamp(-24.0, 24.0);
        let vy = if tied {
            vp
        } else {
            ((d.k_pp * tau[1] - d.k_yp * tau[0]) / det).clamp(-24.0, 24.0)
        };
        out.push([t, y[0], y[1], vp, vy]);
        let u = [vp, vy];
        let applied = if truth.motor_lag_s > 0.0 {
            let decay = (-dt / truth.motor_lag_s).exp();
            let mean = truth.motor_lag_s / dt * (1.0 - decay);
            let a = Input::new(u[0] + (lag[0] - u[0]) * mean, u[1] + (lag[1] - u[1]) * mean);
            lag = std::array::from_fn(|i| u[i] + (lag[i] - u[i]) * decay);
            a
        } else {
            Input::new(u[0], u[1])
        };
        let (s, c) = x[0].sin_cos();
        x = p
            .rk4_linearized(
                &x,
                &applied,
                dt,
                s,
                c,
                1.0 / p.pitch_inertia(),
                friction.torques(&x),
                |xs| friction.torques(xs),
            )
            .x_next;
    }
    out
}

fn far_truth() -> Model {
    let t = Params::default();
    Model {
        params: Params {
            k_pp: t.k_pp * 1.2,
            k_yy: t.k_yy * 1.2,
            k_py: t.k_py * 0.8,
            k_yp: t.k_yp * 0.8,
            d_vp: t.d_vp * 1.3,
            d_vy: t.d_vy * 1.3,
            l_cm: t.l_cm * 0.9,
            ..t
        },
        friction: [0.0015, 0.0015],
        motor_lag_s: 0.017,
        ..Model::default()
    }
}

fn fit(rows: &[[f64; 5]], opts: &Options) -> Fit {
    let [t, theta, psi, vp, vy]: [Vec<f64>; 5] =
        std::array::from_fn(|c| rows.iter().map(|r| r[c]).collect());
    let rec = Record {
        t: &t,
        theta: &theta,
        psi: &psi,
        vp: &vp,
        vy: &vy,
    };
    identify(&rec, &Model::default(), opts).unwrap()
}

#[test]
fn recovers_a_far_model_with_friction_and_lag() {
    let truth = far_truth();
    let rows = closed_loop(&truth, 40.0, 500.0, 0.0, false);
    let fit = fit(&rows, &Options::default());
    assert!(fit.converged, "{}", fit.termination);
    assert_eq!(fit.estimates.len(), Parameter::ALL.len());
    for e in &fit.estimates {
        eprintln!(
            "{} {:+.5} % ± {:.5} %",
            e.parameter.name(),
            100.0 * (fit.model.ratio(e.parameter) / truth.ratio(e.parameter) - 1.0),
            100.0 * e.std_error / e.value.abs()
        );
    }
    eprintln!("{} {} {:?}", fit.termination, fit.evaluations, fit.nrmse);
    for e in &fit.estimates {
        let (got, want) = (fit.model.ratio(e.parameter), truth.ratio(e.parameter));
        assert!(
            (got / want - 1.0).abs() < 1e-6,
            "{}: fitted {} true {} ({:+.4} %)",
            e.parameter.name(),
            e.value,
            truth.get(e.parameter),
            100.0 * (got / want - 1.0)
        );
    }
    assert!(fit.nrmse.iter().all(|n| *n < 1e-9), "{:?}", fit.nrmse);
    // The excitation's two parities reach the voltages apart: no pair is
    // correlated (with one parity per axis, each row's gains were, at ≈ 0.99).
    assert!(fit.correlated.is_empty(), "{:?}", fit.correlated);
}

#[test]
fn noise_shows_in_the_standard_errors_and_the_truth_is_within_them() {
    let truth = far_truth();
    let rows = closed_loop(&truth, 40.0, 500.0, 2e-3, false);
    let fit = fit(&rows, &Options::default());
    for e in &fit.estimates {
        let true_value = truth.get(e.parameter);
        assert!(
            e.std_error > 0.0,
            "{}: no standard error",
            e.parameter.name()
        );
        assert!(
            (e.value - true_value).abs() < 5.0 * e.std_error + 0.01 * true_value.abs(),
            "{}: fitted {} ± {} true {}",
            e.parameter.name(),
            e.value,
            e.std_error,
            true_value
        );
    }
    assert!(
        fit.nrmse.iter().all(|n| *n > 1e-4 && *n < 0.2),
        "{:?}",
        fit.nrmse
    );
}

#[test]
fn held_parameters_stay_and_a_subset_fits() {
    let truth = Model {
        params: Params {
            k_pp: 0.0137,
            d_vy: 0.011,
            ..Params::default()
        },
        ..Model::default()
    };
    let rows = closed_loop(&truth, 20.0, 500.0, 0.0, false);
    let opts = Options {
        fit: vec![Parameter::KPp, Parameter::DVy],
        ..Options::default()
    };
    let fit = fit(&rows, &opts);
    assert_eq!(fit.estimates.len(), 2);
    assert!(
        (fit.model.params.k_pp / 0.0137 - 1.0).abs() < 1e-4,
        "{:?}",
        fit.model
    );
    assert!(
        (fit.model.params.d_vy / 0.011 - 1.0).abs() < 1e-4,
        "{:?}",
        fit.model
    );
    assert_eq!(fit.model.params.k_yy, Params::default().k_yy);
    assert_eq!(fit.model.motor_lag_s, 0.0);
}

#[test]
fn gains_the_data_cannot_tell_apart_are_flagged() {
    // The same voltage on both motors: the pitch torque is (k_pp + k_py) V_p, and
    // only the sum is determined.
    let rows = closed_loop(&Model::default(), 20.0, 500.0, 1e-3, true);
    let opts = Options {
        fit: vec![Parameter::KPp, Parameter::KPy, Parameter::DVp],
        ..Options::default()
    };
    let fit = fit(&rows, &opts);
    let pair = fit
        .correlated
        .iter()
        .find(|c| c.a == Parameter::KPp && c.b == Parameter::KPy);
    assert!(
        pair.is_some_and(|c| c.correlation < -0.95),
        "{:?}",
        fit.correlated
    );
    assert!(
        !fit.correlated
            .iter()
            .any(|c| c.a == Parameter::DVp || c.b == Parameter::DVp),
        "{:?}",
        fit.correlated
    );
}

#[test]
fn bad_records_are_named() {
    let t = [0.0, 0.001, 0.001];
    let z = [0.0; 3];
    let rec = Record {
        t: &t,
        theta: &z,
        psi: &z,
        vp: &z,
        vy: &z,
    };
    let err = identify(&rec, &Model::default(), &Options::default()).unwrap_err();
    assert_eq!(
        err.to_string(),
        "sample 2: t = 0.001 does not come after the previous sample's 0.001"
    );
    let short = [0.0, 0.1];
    let rec = Record {
        theta: &short,
        ..rec
    };
    let err = identify(&rec, &Model::default(), &Options::default()).unwrap_err();
    assert!(err.to_string().contains("theta 2"), "{err}");
    assert_eq!(
        Parameter::parse_list("k_pp, motor_lag_s,k_pp").unwrap(),
        [Parameter::KPp, Parameter::MotorLag]
    );
    let err = Parameter::parse_list("k_pp,kyy").unwrap_err();
    assert!(err.contains("`kyy`") && err.contains("d_vy"), "{err}");
}

#[test]
fn the_excitation_is_low_crest_and_its_peak_a_tight_bound() {
    let r = ReferencePair::identification();
    for (axis, shape) in [("pitch", &r.pitch), ("yaw", &r.yaw)] {
        let Reference::Multisine(Multisine { rms, .. }) = *shape else {
            panic!("{axis} is not a multisine");
        };
        let n = 200_000;
        let (mut sq, mut peak) = (0.0f64, 0.0f64);
        // The second period: the fade is over.
        for i in 0..n {
            let p = shape
                .eval((1.0 + i as f64 / n as f64) * IDENTIFY_PERIOD_S)
                .0;
            sq += p * p;
            peak = peak.max(p.abs());
        }
        let measured_rms = (sq / n as f64).sqrt();
        assert!(
            (measured_rms / rms - 1.0).abs() < 1e-3,
            "{axis} rms {measured_rms}"
        );
        eprintln!(
            "{axis}: crest factor {:.3}, peak {:.4} rad",
            peak / rms,
            peak
        );
        assert!(peak / rms < 2.0, "{axis}: crest factor {}", peak / rms);
        assert!(
            shape.peak() >= peak && shape.peak() < 1.1 * peak,
            "{axis}: peak {} sampled {peak}",
            shape.peak()
        );
    }
}
