//! `aero identify` as a user runs it: a simulated rig far from Table 1 recorded
//! with the identification excitation, identified, and the fitted model used.

use std::path::{Path, PathBuf};
use std::process::Output;

use aero_model::model::Params;
use aero_test_support::cli::{ok, run, tmp_dir};

fn aero(args: &[&str]) -> Output {
    run(env!("CARGO_BIN_EXE_aero"), args)
}

fn tmp(name: &str) -> PathBuf {
    tmp_dir("identify-cli", name)
}

const FRICTION_NM: f64 = 0.0015;
const MOTOR_LAG_S: f64 = 0.017;
const SEED: &str = "7";

/// A rig far from the design model: gains ×1.2, damping ×1.3, gravity term ×0.9 (through l_cm),
/// cross gains ×0.8, Coulomb friction and a motor lag.
fn truth() -> Params {
    let t = Params::default();
    Params {
        k_pp: t.k_pp * 1.2,
        k_yy: t.k_yy * 1.2,
        k_py: t.k_py * 0.8,
        k_yp: t.k_yp * 0.8,
        d_vp: t.d_vp * 1.3,
        d_vy: t.d_vy * 1.3,
        l_cm: t.l_cm * 0.9,
        ..t
    }
}

fn rig_tables() -> toml::Table {
    let mut rig = toml::Table::new();
    rig.insert("truth".into(), toml::Value::try_from(truth()).unwrap());
    let effects: toml::Table = toml::from_str(&format!(
        "friction_nm = {FRICTION_NM}\nmotor_lag_s = {MOTOR_LAG_S}"
    ))
    .unwrap();
    rig.insert("effects".into(), effects.into());
    let mut doc = toml::Table::new();
    doc.insert("rig".into(), rig.into());
    doc
}

fn write(path: &Path, doc: &toml::Table) -> String {
    std::fs::write(path, toml::to_string(doc).unwrap()).unwrap();
    path.to_str().unwrap().to_string()
}

/// The identification excitation as a user writes it (docs/tuning.md).
const EXCITATION: &str = include_str!("../../../contrib/identify.toml");

/// Records 60 s of the far rig, Table 1's model in the loop (Case 1: no online
/// identification), under the excitation; returns the record's path.
fn record(dir: &Path) -> PathBuf {
    let mut doc = rig_tables();
    let excitation: toml::Table = toml::from_str(EXCITATION).unwrap();
    doc.extend(excitation);
    let model: toml::Table = toml::from_str("[model]\nk_pp = 0.01144\nk_yy = 0.01144").unwrap();
    doc.extend(model);
    let cfg = write(&dir.join("record.toml"), &doc);
    let out_dir = dir.join("rec");
    ok(aero(&[
        "sim",
        "--case",
        "1",
        "--config",
        &cfg,
        "--duration",
        "60",
        "--seed",
        SEED,
        "--out",
        out_dir.to_str().unwrap(),
        "--json",
    ]));
    out_dir.join("case1.csv")
}

/// A parameter over its axis' inertia, as `aero identify` reports it.
fn truth_ratio(name: &str) -> f64 {
    let t = truth();
    let jp = t.i_p + t.m * t.l_cm * t.l_cm;
    match name {
        "k_pp" => t.k_pp / jp,
        "k_py" => t.k_py / jp,
        "d_vp" => t.d_vp / jp,
        "l_cm" => t.m * t.g * t.l_cm / jp,
        "f_p" => FRICTION_NM / jp,
        "k_yy" => t.k_yy / t.i_y,
        "k_yp" => t.k_yp / t.i_y,
        "d_vy" => t.d_vy / t.i_y,
        "f_y" => FRICTION_NM / t.i_y,
        "motor_lag_s" => MOTOR_LAG_S,
        other => panic!("unknown parameter {other}"),
    }
}

fn case2(cfg: &str) -> serde_json::Value {
    let out = ok(aero(&[
        "sim",
        "--case",
        "2",
        "--config",
        cfg,
        "--duration",
        "60",
        "--seed",
        SEED,
        "--json",
    ]));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn a_far_rig_is_identified_within_3_percent_and_its_model_helps_case_2() {
    let dir = tmp("far");
    let rec = record(&dir);
    let model = dir.join("model.toml");
    let out = ok(aero(&[
        "identify",
        rec.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let ratios = v["ratios"].as_array().unwrap();
    assert_eq!(ratios.len(), 11, "{v}");
    let mut worst = 0.0f64;
    for r in ratios {
        let name = r[0].as_str().unwrap();
        let got = r[1].as_f64().unwrap();
        if name == "friction_epsilon" {
            // The device's friction is a linear ramp through ±5 mrad/s, not a
            // tanh: its ε has no true value, only a best one.
            eprintln!("{name}: {got:.4} rad/s");
            continue;
        }
        let err = got / truth_ratio(name) - 1.0;
        eprintln!("{name}: {:+.2} %", 100.0 * err);
        worst = worst.max(err.abs());
    }
    assert!(
        worst < 0.03,
        "worst ratio error {:.2} %: {v}",
        100.0 * worst
    );

    // The fitted model, Case 2's initial gain guesses kept, on the same rig.
    let mut fitted: toml::Table = toml::from_str(&std::fs::read_to_string(&model).unwrap())
        .expect("aero identify writes TOML");
    let m = fitted["model"].as_table_mut().unwrap();
    m.insert("k_pp".into(), 0.099.into());
    m.insert("k_yy".into(), 0.099.into());
    let mut doc = rig_tables();
    doc.extend(fitted);
    let with_fit = case2(&write(&dir.join("case2-fitted.toml"), &doc));
    let with_table1 = case2(&write(&dir.join("case2-table1.toml"), &rig_tables()));
    let t = truth();
    let gain_error = |v: &serde_json::Value| {
        let p = v["kpp_final"].as_f64().unwrap() / t.k_pp - 1.0;
        let y = v["kyy_final"].as_f64().unwrap() / t.k_yy - 1.0;
        (p, y)
    };
    let rms = |v: &serde_json::Value| {
        v["rms_pitch_rad"].as_f64().unwrap() + v["rms_yaw_rad"].as_f64().unwrap()
    };
    let (fp, fy) = gain_error(&with_fit);
    let (tp, ty) = gain_error(&with_table1);
    eprintln!(
        "Case 2, fitted model: k_pp {:+.2} %, k_yy {:+.2} %, RMS {:.3e} + {:.3e} rad",
        100.0 * fp,
        100.0 * fy,
        with_fit["rms_pitch_rad"].as_f64().unwrap(),
        with_fit["rms_yaw_rad"].as_f64().unwrap()
    );
    eprintln!(
        "Case 2, Table 1 model: k_pp {:+.2} %, k_yy {:+.2} %, RMS {:.3e} + {:.3e} rad",
        100.0 * tp,
        100.0 * ty,
        with_table1["rms_pitch_rad"].as_f64().unwrap(),
        with_table1["rms_yaw_rad"].as_f64().unwrap()
    );
    assert!(
        fp.abs() < 0.02 && fy.abs() < 0.02,
        "fitted model: final gains {:+.2} %, {:+.2} %",
        100.0 * fp,
        100.0 * fy
    );
    assert!(
        rms(&with_fit) < rms(&with_table1),
        "tracking RMS with the fitted model {} is not below Table 1's {}",
        rms(&with_fit),
        rms(&with_table1)
    );
}

#[test]
fn bad_records_name_the_line_and_column() {
    let dir = tmp("bad");
    let cases = [
        (
            "t,theta,psi,vy\n0,0,0,0\n",
            "line 1: no column `vp` in the header",
        ),
        (
            "t,theta,psi,vp,vy\n0,0,0,0,0\n0.001,0,x,0,0\n",
            "line 3, column `psi` (field 3): `x` is not a number",
        ),
        (
            "t,theta,psi,vp,vy\n0,0,0,0,0\n0.001,0,0\n",
            "line 3: 3 fields where the header has 5",
        ),
        ("t,theta,psi,vp,vy\n", "the record has no samples"),
        (
            "t,theta,psi,vp,vy\n0,0,0,0,0\n0,0,0,0,0\n",
            "line 3: t = 0 does not come after",
        ),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        let path = dir.join(format!("bad{i}.csv"));
        std::fs::write(&path, text).unwrap();
        let out = aero(&["identify", path.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{text:?} was accepted");
        assert!(err.contains(want), "{text:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let out = aero(&["identify", "nowhere.csv", "--fit", "k_pp,kyy"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("`kyy` is not one of"), "{err}");
}

#[test]
fn the_contrib_excitation_is_the_preset_and_inside_the_envelope() {
    use aero_controller::scenario::ScenarioConfig;
    let cfg = ScenarioConfig::default().overlay_toml(EXCITATION).unwrap();
    let preset = aero_model::reference::ReferencePair::identification();
    assert_eq!(cfg.reference, preset);
    let envelope = cfg.safety.pitch_envelope_deg.to_radians();
    // A third of the envelope: the tracking error and the overshoot have the rest.
    assert!(
        preset.pitch.peak() < envelope / 3.0,
        "pitch peak {} rad, envelope {envelope} rad",
        preset.pitch.peak()
    );
}
