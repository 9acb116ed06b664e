//! `aero sim` as a user runs it.

use std::path::PathBuf;
use std::process::Output;

use aero_test_support::cli::{ok, run, tmp_dir};

fn aero(args: &[&str]) -> Output {
    run(env!("CARGO_BIN_EXE_aero"), args)
}

fn tmp(name: &str) -> PathBuf {
    tmp_dir("sim-cli", name)
}

#[test]
fn json_has_the_documented_keys() {
    let out = aero(&["sim", "--case", "2", "--duration", "30", "--json"]);
    ok(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    for key in [
        "case",
        "duration_s",
        "rms_pitch_rad",
        "rms_yaw_rad",
        "kpp_final",
        "kyy_final",
        "kpp_true",
        "kyy_true",
        "max_abs_vp",
        "max_abs_vy",
        "gain_settle_s",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    assert_eq!(v["case"], 2);
    assert_eq!(v["duration_s"], 30.0);
    assert_eq!(v["kpp_true"], 0.01144);
}

#[test]
fn out_writes_csv_with_the_header_and_a_png() {
    let dir = tmp("out");
    let out = aero(&[
        "sim",
        "--case",
        "3",
        "--duration",
        "2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    ok(&out);
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.contains("RMS error"), "{table}");
    let csv = std::fs::read_to_string(dir.join("case3.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        header[..17].join(","),
        "t,theta,psi,theta_hat,theta_dot_hat,psi_hat,psi_dot_hat,kpp_hat,kyy_hat,vp,vy,\
         theta_ref,psi_ref,theta_true,theta_dot_true,psi_true,psi_dot_true",
        "the paper's signals and the truth first; what replay reads after"
    );
    let at = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let num = |r: &[&str], name: &str| -> f64 { r[at(name)].parse().unwrap() };
    // t = 0 to 2 s inclusive.
    assert_eq!(rows.len(), 2001);
    assert!(rows.iter().all(|r| r.len() == header.len()));
    // 2 s is far too short to identify: the monitor says so on every row.
    assert!(
        rows.iter().all(|r| r[at("id_state")] == "learning"),
        "{:?}",
        &rows[..3]
    );
    // Times from the sample index: exactly n ms, however long the run.
    for (n, r) in rows.iter().enumerate() {
        assert_eq!(num(r, "t"), n as f64 / 1000.0, "t of sample {n}");
        assert_eq!(num(r, "sample"), (n + 1) as f64, "sample of row {n}");
    }
    // `theta` is what the loop measured (case 3: noise of 0.01 rad), `theta_true`
    // the plant's: they differ by the noise.
    let rms = (rows
        .iter()
        .map(|r| (num(r, "theta") - num(r, "theta_true")).powi(2))
        .sum::<f64>()
        / rows.len() as f64)
        .sqrt();
    assert!((rms / 0.01 - 1.0).abs() < 0.1, "measured vs true RMS {rms}");
    // The sidecar that makes it a record (`aero replay` takes it: tests/replay.rs).
    let meta = std::fs::read_to_string(dir.join("case3.csv.meta.toml")).unwrap();
    assert!(
        meta.contains("[scenario.rig.effects]") && meta.contains("[end]"),
        "{meta}"
    );
    // The metrics as `--json` prints them.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("case3.json")).unwrap()).unwrap();
    assert_eq!(json["case"], 3);
    let png = std::fs::read(dir.join("case3.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(
        png.len() > 50_000,
        "a figure with eight panels, not an empty image"
    );
}

#[test]
fn config_overrides_preset_and_unknown_keys_are_named() {
    let dir = tmp("cfg");
    let good = dir.join("good.toml");
    std::fs::write(
        &good,
        "duration_s = 1.5\n[rig.truth]\nk_pp = 0.02\n[reference.pitch]\nshape = \"constant\"\nvalue = 0.1\n",
    )
    .unwrap();
    let out = aero(&[
        "sim",
        "--case",
        "1",
        "--config",
        good.to_str().unwrap(),
        "--json",
    ]);
    ok(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["duration_s"], 1.5);
    assert_eq!(v["kpp_true"], 0.02);

    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[ekf]\nidentfy = true\n").unwrap();
    let out = aero(&["sim", "--case", "2", "--config", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("identfy"), "{err}");

    let range = dir.join("range.toml");
    std::fs::write(&range, "[controller]\nv_max = 100.0\n").unwrap();
    let out = aero(&["sim", "--case", "2", "--config", range.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("v_max") && err.contains("(0, 24]"), "{err}");
}

#[test]
fn bad_flags_are_refused_with_a_reason() {
    let out = aero(&["sim", "--case", "4"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("4"));
    let out = aero(&["sim", "--case", "2", "--duration", "-3"]);
    assert!(!out.status.success());
    // The flag, not the config key it sets.
    assert!(String::from_utf8_lossy(&out.stderr).contains("--duration -3"));
    let out = aero(&["sim", "--case", "2", "--config", "/nonexistent/aero.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read config file"));
}

#[test]
fn a_config_error_is_printed_once() {
    let dir = tmp("config-once");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[link]\nuri = 3\n").unwrap();
    for sub in ["run", "sim"] {
        let mut args = vec![sub, "--config", bad.to_str().unwrap()];
        if sub == "sim" {
            args.extend(["--case", "1"]);
        }
        let out = aero(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{sub}: {err}");
        // The TOML error names the key; a chain that repeats its source says it twice.
        let key = if sub == "run" {
            "link.uri"
        } else {
            "unknown field `link`"
        };
        assert_eq!(err.matches(key).count(), 1, "aero {sub}: {err}");
    }
}
