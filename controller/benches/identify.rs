//! `aero identify`'s maths on a 60 s record at 1 kHz: a rig far from the design model (gains
//! ×1.2, damping ×1.3, gravity term ×0.9, cross gains ×0.8, friction 0.0015 N m,
//! motor lag 17 ms) under the identification excitation, Table 1's model in the
//! loop, every parameter fitted from Table 1. Target: under 10 s in release.
//!
//! `cargo bench -p aero-controller --bench identify`.

use std::hint::black_box;
use std::time::Duration;

use aero_controller::scenario::{self, Case};
use aero_model::identify::{Model, Options, Record, identify};
use aero_model::model::Params;
use aero_model::reference::ReferencePair;
use criterion::{Criterion, criterion_group, criterion_main};

fn record() -> [Vec<f64>; 5] {
    let mut cfg = Case::FixedWrongGains.preset();
    let t = Params::default();
    cfg.rig.truth = Params {
        k_pp: t.k_pp * 1.2,
        k_yy: t.k_yy * 1.2,
        k_py: t.k_py * 0.8,
        k_yp: t.k_yp * 0.8,
        d_vp: t.d_vp * 1.3,
        d_vy: t.d_vy * 1.3,
        l_cm: t.l_cm * 0.9,
        ..t
    };
    cfg.rig.effects.friction_nm = 0.0015;
    cfg.rig.effects.motor_lag_s = 0.017;
    cfg.model = t;
    cfg.reference = ReferencePair::identification();
    cfg.duration_s = 60.0;
    let (_, rows) = scenario::run_recorded(&cfg, None, |_| {}).expect("the run runs");
    [
        rows.iter().map(|r| r.out.t).collect(),
        rows.iter().map(|r| r.out.y[0]).collect(),
        rows.iter().map(|r| r.out.y[1]).collect(),
        rows.iter().map(|r| r.out.vp).collect(),
        rows.iter().map(|r| r.out.vy).collect(),
    ]
}

fn bench(c: &mut Criterion) {
    let [t, theta, psi, vp, vy] = record();
    let rec = Record {
        t: &t,
        theta: &theta,
        psi: &psi,
        vp: &vp,
        vy: &vy,
    };
    let mut group = c.benchmark_group("identify");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(30));
    group.bench_function("60 s record at 1 kHz, all 11 parameters", |b| {
        b.iter(|| {
            let fit =
                identify(black_box(&rec), &Model::default(), &Options::default()).expect("it fits");
            black_box(fit.estimates.len())
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
