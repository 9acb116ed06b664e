//! One run's plant: the base config with its truth and effects drawn from the
//! spread, by a generator seeded from the sweep's seed and the run's index alone
//! (so the thread count can't change it).

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::spread::{Range, Spread, SpreadError};
use crate::scenario::{Case, ScenarioConfig};
use aero_model::ekf::Identify;
use aero_model::model::Params;
use aero_model::reference::Reference;

/// A plant whose true `k_pp k_yy − k_py k_yp` is under this fraction of
/// `k_pp k_yy` can't be run by the FL law (nearly singular `B`): drawn again.
pub const MIN_TRUE_DET_FRACTION: f64 = 0.2;

/// Draws per run before the spread is declared unable to give a runnable plant.
pub const MAX_DRAWS: u32 = 10_000;

/// Simulated time of a sweep run unless `--duration` says otherwise (s).
pub const DEFAULT_DURATION_S: f64 = 30.0;

/// Amplitude (rad) and frequency (Hz) of the sweep's default pitch and yaw sines.
/// The paper's 0.0316 rad at 0.2 / 0.1 Hz asks for about 0.3 V, the default spread's
/// Coulomb friction's worth: the beam sticks. And 0.2 Hz is pitch's own gravity
/// resonance (√(m g l / J) ≈ 0.18 Hz), where the voltage is a small difference of
/// inertia and gravity torques, so that the model's wrong inertia (±20 %) becomes a
/// large gain error; at yaw's 0.1 Hz the viscous damping (×[0.5, 2]) is as large as
/// the inertia torque. At 1 and 0.8 Hz the inertia torque is ~15× the friction
/// and dominates gravity and damping (docs/tuning.md has the measurements); two
/// different frequencies keep the cross gains identifiable.
pub const DEFAULT_PITCH_SINE: (f64, f64) = (0.05, 1.0);
pub const DEFAULT_YAW_SINE: (f64, f64) = (0.05, 0.8);

/// The motor time constant the sweep's default base assumes (s), for the default
/// spread's `motor_lag_s` range [0, 30] ms: a little above its middle, because a
/// plant slower than the model hides its lag in the gains and friction states while
/// one faster than the model shows as tracking error, which the monitor sees
/// (docs/tuning.md has the measurements for 15, 16 and 17 ms).
pub const DEFAULT_MOTOR_LAG_S: f64 = 0.017;

/// The base run of a sweep without `--config`: Case 2's loop with the design
/// model's Table 1 gains as the initial guess (a lab starts from its model, not
/// from the paper's deliberately wrong 0.099, which takes longer to identify than
/// a 30 s run), set up as a lab would for an identification run: all four gains and
/// the friction identified (`ekf.identify = "all"`, `ekf.friction`), the friction
/// torques free to go negative so that they also take the velocity-correlated torque
/// the model misses (damping off the model, a motor lag not quite known), a
/// modelled motor lag ([`DEFAULT_MOTOR_LAG_S`]), and a reference that excites above
/// the friction ([`DEFAULT_PITCH_SINE`]). `aero sim`'s paper cases keep the paper's.
pub fn default_base() -> ScenarioConfig {
    let mut cfg = Case::Identified.preset();
    let table1 = Params::default();
    cfg.model.k_pp = table1.k_pp;
    cfg.model.k_yy = table1.k_yy;
    cfg.duration_s = DEFAULT_DURATION_S;
    cfg.ekf.identify = Identify::All;
    cfg.ekf.friction = true;
    let [_, hi] = cfg.ekf.friction_range;
    cfg.ekf.friction_range = [-hi, hi];
    cfg.controller.motor_lag_s = DEFAULT_MOTOR_LAG_S;
    let sine = |(amplitude, frequency_hz): (f64, f64)| Reference::Sine {
        amplitude,
        frequency_hz,
        offset: 0.0,
        phase_rad: 0.0,
    };
    cfg.reference.pitch = sine(DEFAULT_PITCH_SINE);
    cfg.reference.yaw = sine(DEFAULT_YAW_SINE);
    cfg
}

/// The seed of run `index` of a sweep seeded with `seed` (SplitMix64 of both):
/// the plant's draws and `rig.device.seed` (its noise) come from it. 63 bits, so
/// that it fits a TOML integer (a run's printed config must read back).
pub fn run_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed
        ^ index
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(0xA076_1D64_78BD_642F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) >> 1
}

/// A drawn run.
#[derive(Clone, Debug, PartialEq)]
pub struct Draw {
    pub cfg: ScenarioConfig,
    /// Plants drawn and rejected before this one (true `det B` too small).
    pub rejected: u32,
}

fn uniform(rng: &mut StdRng, [lo, hi]: Range) -> f64 {
    if lo == hi {
        lo
    } else {
        rng.random_range(lo..=hi)
    }
}

/// `true` when the FL law can run this plant (see [`MIN_TRUE_DET_FRACTION`]).
pub fn runnable(t: &Params) -> bool {
    let direct = t.k_pp * t.k_yy;
    direct - t.k_py * t.k_yp >= MIN_TRUE_DET_FRACTION * direct.abs()
}

/// Run `index` of a sweep over `spread` around `base`, seeded with `seed`.
pub fn draw(
    base: &ScenarioConfig,
    spread: &Spread,
    seed: u64,
    index: u64,
) -> Result<Draw, SpreadError> {
    let run_seed = run_seed(seed, index);
    let mut rng = StdRng::seed_from_u64(run_seed);
    let mut cfg = base.clone();
    let s = &spread.truth;
    let mut rejected = 0;
    loop {
        let b = &base.rig.truth;
        let t = &mut cfg.rig.truth;
        t.i_p = b.i_p * uniform(&mut rng, s.i_p);
        t.i_y = b.i_y * uniform(&mut rng, s.i_y);
        t.l_cm = b.l_cm * uniform(&mut rng, s.l_cm);
        t.m = b.m * uniform(&mut rng, s.m);
        t.g = b.g * uniform(&mut rng, s.g);
        t.k_pp = b.k_pp * uniform(&mut rng, s.k_pp);
        t.k_yy = b.k_yy * uniform(&mut rng, s.k_yy);
        t.k_yp = b.k_yp * uniform(&mut rng, s.k_yp);
        t.k_py = b.k_py * uniform(&mut rng, s.k_py);
        t.d_vp = b.d_vp * uniform(&mut rng, s.d_vp);
        t.d_vy = b.d_vy * uniform(&mut rng, s.d_vy);
        if runnable(t) {
            break;
        }
        rejected += 1;
        if rejected >= MAX_DRAWS {
            return Err(SpreadError(format!(
                "[spread.truth] gave no plant with true det B ≥ {} % of k_pp·k_yy in \
                 {MAX_DRAWS} draws: narrow the cross gains or widen the direct ones",
                100.0 * MIN_TRUE_DET_FRACTION
            )));
        }
    }
    let e = &spread.effects;
    let fx = &mut cfg.rig.effects;
    for (range, field) in [
        (e.motor_lag_s, &mut fx.motor_lag_s),
        (e.friction_nm, &mut fx.friction_nm),
        (e.angle_noise_std, &mut fx.angle_noise_std),
        (e.restitution, &mut fx.restitution),
        (e.gyro_noise_std, &mut fx.gyro_noise_std),
    ] {
        if let Some(r) = range {
            *field = uniform(&mut rng, r);
        }
    }
    for (p, field) in [
        (e.quantize, &mut fx.quantize),
        (e.pitch_stops, &mut fx.pitch_stops),
        (e.gyro, &mut fx.gyro),
    ] {
        if let Some(p) = p {
            *field = rng.random_bool(p);
        }
    }
    let mut truth = cfg.rig.truth;
    for name in &spread.model.known {
        let value = *truth.field_mut(name).ok_or_else(|| {
            SpreadError(format!(
                "spread.model.known has `{name}`, which is not a [rig.truth] field"
            ))
        })?;
        *cfg.model
            .field_mut(name)
            .expect("the model has the truth's fields") = value;
    }
    cfg.rig.device.seed = run_seed;
    Ok(Draw { cfg, rejected })
}

/// The gains the data can determine, `[k_pp, k_yy, k_py, k_yp]`: each true gain
/// scaled by the model's over the true inertia of the axis it drives. The filter
/// sees only accelerations, `k/J`; with the model's `J` the estimate that fits
/// them exactly is `k_true · J_model / J_true` (and the FL law, which uses the same
/// `k̂/J_model`, is then exact). Yaw inertia at θ = 0.
pub fn identifiable_gains(cfg: &ScenarioConfig) -> [f64; 4] {
    let t = &cfg.rig.truth;
    let m = &cfg.model;
    let jp = (m.i_p + m.m * m.l_cm * m.l_cm) / (t.i_p + t.m * t.l_cm * t.l_cm);
    let jy = m.i_y / t.i_y;
    [t.k_pp * jp, t.k_yy * jy, t.k_py * jp, t.k_yp * jy]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_depends_only_on_the_seed_and_its_index() {
        let base = default_base();
        let spread = Spread::default();
        let a = draw(&base, &spread, 7, 3).unwrap();
        assert_eq!(a, draw(&base, &spread, 7, 3).unwrap());
        assert_ne!(a.cfg, draw(&base, &spread, 7, 4).unwrap().cfg);
        assert_ne!(a.cfg, draw(&base, &spread, 8, 3).unwrap().cfg);
        assert_eq!(a.cfg.rig.device.seed, run_seed(7, 3));
    }

    #[test]
    fn draws_stay_in_their_ranges_and_unrunnable_plants_are_redrawn() {
        let base = default_base();
        let spread = Spread::default();
        let b = base.rig.truth;
        let mut rejected = 0;
        for i in 0..300 {
            let d = draw(&base, &spread, 1, i).unwrap();
            let t = d.cfg.rig.truth;
            assert!(runnable(&t), "run {i}");
            assert!((0.5..=2.0).contains(&(t.k_pp / b.k_pp)));
            assert!((0.8..=1.2).contains(&(t.k_py / b.k_py)));
            assert_eq!(t.m, b.m);
            let fx = d.cfg.rig.effects;
            assert!((0.0..=0.003).contains(&fx.friction_nm));
            assert!((0.0..=0.03).contains(&fx.motor_lag_s));
            rejected += d.rejected;
        }
        // Table 1's det B is 30 % of k_pp·k_yy: many draws fall under 20 %.
        assert!(rejected > 10, "{rejected}");
    }

    #[test]
    fn a_spread_with_no_runnable_plant_is_an_error() {
        let mut spread = Spread::default();
        spread.truth.k_pp = [0.5, 0.5];
        spread.truth.k_yy = [0.5, 0.5];
        let err = draw(&default_base(), &spread, 1, 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("det B"), "{err}");
    }

    #[test]
    fn a_drawn_config_reads_back_from_its_toml_exactly() {
        for i in 0..20 {
            let d = draw(&default_base(), &Spread::default(), 9, i).unwrap();
            let text = toml::to_string(&d.cfg).unwrap();
            let back = Case::Identified.preset().overlay_toml(&text).unwrap();
            assert_eq!(back, d.cfg, "run {i}:\n{text}");
        }
    }

    #[test]
    fn identifiable_gains_scale_by_the_inertia_ratio() {
        let mut cfg = default_base();
        let g = identifiable_gains(&cfg);
        assert!((g[0] / cfg.rig.truth.k_pp - 1.0).abs() < 1e-12);
        cfg.rig.truth.i_y *= 1.25;
        let g = identifiable_gains(&cfg);
        assert!((g[1] / cfg.rig.truth.k_yy - 0.8).abs() < 1e-12);
    }
}
