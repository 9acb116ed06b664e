//! The paper's three cases against a fixed earlier build, with a tolerance: the
//! stored outputs (golden.rs) are retaken when a faster form of the maths moves the
//! last digits, so they cannot say how far the numbers have moved in all. This test
//! can: `golden/tolerance-6fca9c1.json` keeps the RMS errors, final gains and settle
//! times that `aero sim --case N --json` gave at revision 6fca9c1, and is never
//! regenerated. Every RMS and final gain must stay within 0.5 % of it; Case 2's gains
//! must still settle within 2 % of the truth, and no more than 2 % later.

use std::path::Path;

use aero_tests::procs;
use serde_json::Value;

/// Relative tolerance on the RMS errors and the final gains.
const TOLERANCE: f64 = 0.005;
/// Relative tolerance on Case 2's settle time.
const SETTLE_TOLERANCE: f64 = 0.02;

fn reference() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/tolerance-6fca9c1.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("the reference is JSON")
}

fn sim(case: &str) -> Value {
    let out = procs::command("aero")
        .args(["sim", "--case", case, "--json"])
        .output()
        .expect("aero runs");
    assert!(
        out.status.success(),
        "aero sim --case {case}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("aero sim --json prints JSON")
}

fn number(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

/// Where `now` is off `then` by more than `tolerance` (relative), or `None`.
fn off(then: f64, now: f64, tolerance: f64) -> Option<f64> {
    let rel = (now / then - 1.0).abs();
    // A NaN is off too.
    (rel.is_nan() || rel > tolerance).then_some(rel)
}

#[test]
fn the_cases_stay_within_tolerance_of_6fca9c1() {
    let reference = reference();
    let mut failures = Vec::new();
    for case in ["1", "2", "3"] {
        let then = &reference["cases"][case];
        let now = sim(case);
        for key in ["rms_pitch_rad", "rms_yaw_rad", "kpp_final", "kyy_final"] {
            let (a, b) = (number(then, key), number(&now, key));
            if let Some(rel) = off(a, b, TOLERANCE) {
                failures.push(format!(
                    "case {case} {key}: {b:e} against {a:e} ({:.3} % off, at most {} %)",
                    rel * 100.0,
                    TOLERANCE * 100.0
                ));
            }
        }
        if case == "2" {
            let a = number(then, "gain_settle_s");
            match now["gain_settle_s"].as_f64() {
                None => failures.push("case 2: the gains never settle within 2 %".into()),
                Some(b) => {
                    if let Some(rel) = off(a, b, SETTLE_TOLERANCE) {
                        failures.push(format!(
                            "case 2 gain_settle_s: {b} s against {a} s ({:.2} % off, at most {} %)",
                            rel * 100.0,
                            SETTLE_TOLERANCE * 100.0
                        ));
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
