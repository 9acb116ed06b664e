//! `aero run`'s built-in rig (`--link sim`, the default): `aero sim`'s loop on the
//! wall clock, and a simulation that a stalled machine slows but does not fail safe.

use std::time::Duration;

use aero_tests::procs::{Proc, json_f64, scratch};

/// The device's truth differs from the design model; quantized, with motor lag.
const CASE: &str = "[model]\nk_pp = 0.01144\nk_yy = 0.01144\n\
    [rig.truth]\nk_pp = 0.0137\nk_yy = 0.0125\n\
    [rig.effects]\nquantize = true\nmotor_lag_s = 0.019\n\
    [rig.device]\nseed = 3\n";

#[test]
fn the_built_in_rig_runs_aero_sims_loop_on_the_wall_clock() {
    let dir = scratch("builtin-same-loop");
    let case = dir.join("case.toml");
    std::fs::write(&case, CASE).unwrap();
    let case = case.to_str().unwrap();
    let run = Proc::aero_run("sim", &["--config", case, "--duration", "4"])
        .wait_ok(Duration::from_secs(120));
    let run = run.json();
    let sim = Proc::spawn(
        "aero",
        &[
            "sim",
            "--case",
            "2",
            "--config",
            case,
            "--duration",
            "4",
            "--json",
        ],
    )
    .wait_ok(Duration::from_secs(120));
    let sim = sim.json();
    for (daemon, offline) in [("kpp_hat", "kpp_final"), ("kyy_hat", "kyy_final")] {
        let (a, b) = (json_f64(&run, daemon), json_f64(&sim, offline));
        assert!(
            (a / b - 1.0).abs() <= 1e-12,
            "{daemon} {a} vs {offline} {b}"
        );
    }
    // It did learn something: the same numbers are not merely the initial guess.
    assert!(json_f64(&run, "kpp_hat") > 0.01144 * 1.05, "{run}");
    assert_eq!(run["state"], "ARMED", "{run}");
}

#[test]
fn a_stalled_machine_slows_the_built_in_rig_without_failing_it_safe() {
    let daemon = Proc::aero_run("sim", &["--duration", "3"]);
    daemon.wait_transition("ARMED", Duration::from_secs(30));
    // The whole process stops for far longer than the 20 ms sample timeout, as on a
    // machine too busy to run it.
    daemon.signal("-STOP");
    std::thread::sleep(Duration::from_millis(400));
    daemon.signal("-CONT");
    let run = daemon.wait_ok(Duration::from_secs(60));
    let summary = run.json();
    assert_eq!(summary["state"], "ARMED", "{summary}\n{}", run.stderr);
    assert_eq!(summary["transitions"], 1, "{summary}");
    // The stall is accounted for, not hidden.
    let behind = json_f64(&summary["paced"], "behind_ms");
    assert!(behind >= 250.0, "behind by {behind} ms: {summary}");
}
