//! The per-sample maths and a whole offline run.
//!
//! `cargo bench -p aero-controller`. Targets on a 2-core machine: one EKF step
//! (update + predict) of the default 6-state filter ≤ 100 ns; a 60 s Case 2
//! run (the daemon's `Core` against the simulated device, lockstep) under 40 ms.
//! The 8-state ("all") and friction filters report their own. The Case 2 run's
//! throughput is per sample: device + `Core` + filter + law.

use std::hint::black_box;

use aero_controller::scenario::{self, Case};
use aero_model::control::{ControlConfig, feedback_linearization};
use aero_model::ekf::{Ekf, EkfConfig, Identify};
use aero_model::model::{Input, Params, State};
use aero_model::reference::ReferencePair;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Vector2;

fn ekf_step(c: &mut Criterion) {
    let variants = [
        ("ekf_step (update + predict)", Identify::Direct, false),
        ("ekf_step all (8 states)", Identify::All, false),
        (
            "ekf_step direct + friction (8 states)",
            Identify::Direct,
            true,
        ),
    ];
    for (name, identify, friction) in variants {
        let cfg = EkfConfig {
            identify,
            friction,
            ..EkfConfig::default()
        };
        let mut ekf = Ekf::new(Params::default(), cfg);
        let u = Input::new(0.3, -0.2);
        let mut k = 0u32;
        c.bench_function(name, |b| {
            b.iter(|| {
                k = k.wrapping_add(1);
                let y = Vector2::new(0.01 * f64::from(k % 7), -0.02);
                ekf.update(black_box(&y));
                ekf.predict(black_box(&u), 1e-3);
            })
        });
    }
}

fn fl_step(c: &mut Criterion) {
    let p = Params::default();
    let cfg = ControlConfig::default();
    let refs = ReferencePair::default();
    let x = State::new(0.01, 0.02, -0.01, 0.03);
    c.bench_function("fl_step (reference + law)", |b| {
        let mut t = 0.0;
        b.iter(|| {
            t += 1e-3;
            let r = refs.eval(black_box(t));
            feedback_linearization(&p, &cfg, black_box(&x), &r)
        })
    });
}

fn case2_run(c: &mut Criterion) {
    let cfg = Case::Identified.preset();
    let mut group = c.benchmark_group("scenario");
    group.sample_size(20);
    group.throughput(Throughput::Elements(cfg.samples() as u64));
    group.bench_function("case2_60s_1kHz", |b| {
        b.iter(|| scenario::run(black_box(&cfg), None, |_| {}, |_| {}).unwrap())
    });
    group.finish();
}

criterion_group!(benches, ekf_step, fl_step, case2_run);
criterion_main!(benches);
