//! `aero run --link spi-sim:PATH` against `aero-sim-device --spi-sim PATH` in its own
//! process: the host-clocked SPI port identifies the gains within the documented
//! current limit (the panel's currents offset binary), switches the amplifiers off on
//! the way out, refuses a wrong panel and the retired raw limit, and fails safe on a
//! current beyond the limit, a floating bus, a silent panel and missed deadlines;
//! `aero rig check` tells the current sense's encoding from its reading at rest.
//!
//! These run in real time on a loaded 2-core machine, so they get slack: 500 Hz (2 ms
//! per transaction), both ends at SCHED_FIFO (the port by default, the panel with
//! --spi-realtime), 500 missed deadlines in a row (1 s) before a failsafe (the
//! missed-deadline test lowers it to 10 and makes every answer three periods late),
//! and a 1 s sample timeout (the silent panel stays silent for 2 s). The panel runs
//! on the host's elapsed time, as a real one does. The simulated panel has no watchdog, so a test that
//! finds both amplifiers off in its last transaction proves the host switched them off.

use std::path::Path;
use std::time::Duration;

use aero_tests::procs::{Csv, Exited, Proc, json_f64, scratch};

/// `link.max_current_a` as docs/quanser.md suggests it in its `[link]` example.
fn documented_limit_a() -> f64 {
    const DOC: &str = include_str!("../../docs/quanser.md");
    DOC.lines()
        .find_map(|l| l.trim().strip_prefix("max_current_a = "))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .expect("docs/quanser.md suggests a max_current_a")
}

/// The daemon's design model is Table 1 (0.01144 N m/V); the panel's truth is 20 % above.
const MODEL_K: f64 = 0.01144;
const TRUE_K: f64 = MODEL_K * 1.2;

const SLACK: &str =
    "[link]\nrate_hz = 500\nmax_missed_deadlines = 500\nsample_timeout_ms = 1000.0\n";

/// The panel at `dir/spi`, with `extra` flags; returns it and its `spi-sim:` URI.
fn panel(dir: &Path, extra: &[&str]) -> (Proc, String) {
    let sock = dir.join("spi");
    let kpp = TRUE_K.to_string();
    let mut args = vec![
        "--spi-sim",
        sock.to_str().unwrap(),
        "--k-pp",
        &kpp,
        "--k-yy",
        &kpp,
        "--seed",
        "3",
        "--spi-realtime",
        "30",
    ];
    args.extend_from_slice(extra);
    let p = Proc::spawn("aero-sim-device", &args);
    let uri = p.first_line(Duration::from_secs(20));
    assert!(uri.starts_with("spi-sim:"), "{uri}");
    (p, uri)
}

fn daemon(dir: &Path, uri: &str, toml: &str, extra: &[&str]) -> Proc {
    let cfg = dir.join("run.toml");
    std::fs::write(&cfg, toml).unwrap();
    let mut args = vec!["--config", cfg.to_str().unwrap()];
    args.extend_from_slice(extra);
    Proc::aero_run(uri, &args)
}

/// The panel's exit summary (`aero-sim-device: spi panel {...}`).
fn panel_summary(out: &Exited) -> serde_json::Value {
    assert!(out.success, "{}", out.stderr);
    let line = out
        .stdout
        .lines()
        .find_map(|l| l.strip_prefix("aero-sim-device: spi panel "))
        .unwrap_or_else(|| panic!("no panel summary\n{}", out.stdout));
    serde_json::from_str(line).unwrap()
}

fn assert_amplifiers_off(panel: &serde_json::Value) {
    assert_eq!(panel["last_amplifiers_off"], true, "{panel}");
    assert_eq!(
        panel["last_motor_words"],
        serde_json::json!([0, 0]),
        "{panel}"
    );
}

#[test]
fn identifies_the_gains_within_the_documented_current_limit_and_leaves_the_amplifiers_off() {
    let dir = scratch("spi-identify");
    // The panel's currents offset binary (its default, as Quanser's library reads them).
    let (panel, uri) = panel(&dir, &[]);
    let record = dir.join("run.csv");
    let limit = documented_limit_a();
    let toml = format!("{SLACK}max_current_a = {limit}\n");
    let run = daemon(
        &dir,
        &uri,
        &toml,
        &["--duration", "30", "--record", record.to_str().unwrap()],
    )
    .wait_ok(Duration::from_secs(120));
    let summary = run.json();
    assert_eq!(summary["state"], "ARMED", "{summary}\n{}", run.stderr);
    // The port's own counters, in the summary: a transaction a tick (but those a
    // missed deadline skipped), the largest |I| the panel reported (A: driven, so
    // above 0; armed throughout, so within the limit).
    let spi = &summary["spi"];
    let c = &spi["counters"];
    assert!(json_f64(c, "transactions") >= 30.0 * 500.0 * 0.5, "{spi}");
    assert_eq!(c["wrong_ids"], 0, "{spi}");
    assert_eq!(c["encoder_jumps"], 0, "{spi}");
    assert_eq!(c["overcurrent"], 0, "{spi}");
    let max_current = [
        json_f64(c, "max_pitch_current_a"),
        json_f64(c, "max_yaw_current_a"),
    ];
    assert!(
        max_current.iter().all(|&m| m > 0.0 && m <= limit),
        "{max_current:?} vs {limit} A\n{spi}"
    );
    eprintln!("largest currents {max_current:?} A, limit {limit} A");
    // Root in the tests: SCHED_FIFO and mlockall both took on the port thread.
    assert_eq!(spi["realtime"]["applied"], true, "{spi}");
    assert_eq!(spi["realtime"]["memory_locked"], true, "{spi}");
    // The currents are in the record in amperes, signed, sample by sample, up to the
    // maxima (within the resolution of a µA).
    let csv = Csv::read(&record);
    let col = [csv.col("pitch_current_a"), csv.col("yaw_current_a")];
    for (axis, &i) in col.iter().enumerate() {
        let seen = csv.rows.iter().map(|r| r[i].abs()).fold(f64::NAN, f64::max);
        assert!(
            seen > 0.0 && (seen - max_current[axis]).abs() < 1e-5,
            "{axis}: {seen} vs {max_current:?}"
        );
        assert!(
            csv.rows.iter().any(|r| r[i] < 0.0) && csv.rows.iter().any(|r| r[i] > 0.0),
            "{axis}: currents both ways"
        );
    }
    for key in ["kpp_hat", "kyy_hat"] {
        let k = json_f64(&summary, key);
        assert!(
            (k / TRUE_K - 1.0).abs() < 0.02,
            "{key} {k} vs truth {TRUE_K} (model {MODEL_K})\n{summary}"
        );
    }
    let p = panel_summary(&panel.terminate(Duration::from_secs(20)));
    assert_eq!(p["resets"], 1, "{p}");
    assert_amplifiers_off(&p);
}

#[test]
fn rig_check_says_a_magnitude_sense_is_not_the_offset_configured() {
    let dir = scratch("spi-magnitude");
    let facts = dir.join("panel.toml");
    std::fs::write(&facts, "current_encoding = \"magnitude\"\n").unwrap();
    let (panel, uri) = panel(&dir, &["--spi-config", facts.to_str().unwrap()]);
    let check = Proc::spawn(
        "aero",
        &["rig", "check", "--link", &uri, "--duration", "0.3"],
    )
    .wait_ok(Duration::from_secs(30));
    assert!(
        check.stdout.contains(
            "raw 0/0 (motor 0/1) → ≈ 0: a magnitude from 0: set \
             link.quanser.current_encoding = \"magnitude\" (configured: \"offset\""
        ),
        "{}",
        check.stdout
    );
    assert_amplifiers_off(&panel_summary(&panel.terminate(Duration::from_secs(20))));
}

#[test]
fn a_wrong_panel_is_never_armed_and_the_log_names_both_ids() {
    let dir = scratch("spi-wrong-ids");
    let facts = dir.join("panel.toml");
    std::fs::write(&facts, "base_id = 1234\n").unwrap();
    let (panel, uri) = panel(&dir, &["--spi-config", facts.to_str().unwrap()]);
    let run = daemon(&dir, &uri, SLACK, &[]);
    run.wait_for("the module ID error", Duration::from_secs(30), |_, err| {
        err.contains("read 1234")
    });
    std::thread::sleep(Duration::from_millis(500));
    let run = run.terminate(Duration::from_secs(20));
    assert!(
        run.stderr
            .contains("expected module IDs 772 (Base Node) and 775 (Core Node)"),
        "{}",
        run.stderr
    );
    let summary = run.json();
    assert_ne!(summary["state"], "ARMED", "{summary}");
    assert_eq!(summary["samples"], 0, "{summary}");
    assert_amplifiers_off(&panel_summary(&panel.terminate(Duration::from_secs(20))));
}

/// Runs until the daemon logs a failsafe, then `after` more, then stops it; returns
/// both summaries.
fn until_failsafe(
    test: &str,
    panel_args: &[&str],
    toml: &str,
    after: Duration,
) -> (serde_json::Value, Exited, serde_json::Value) {
    let dir = scratch(test);
    let (panel, uri) = panel(&dir, panel_args);
    let run = daemon(&dir, &uri, toml, &[]);
    run.wait_for("a failsafe", Duration::from_secs(60), |_, err| {
        err.contains("FAILSAFE")
    });
    std::thread::sleep(after);
    let run = run.terminate(Duration::from_secs(20));
    let summary = run.json();
    let p = panel_summary(&panel.terminate(Duration::from_secs(20)));
    (summary, run, p)
}

#[test]
fn a_floating_bus_mid_run_fails_safe() {
    let (summary, run, p) = until_failsafe(
        "spi-float",
        &["--spi-float-at", "2"],
        SLACK,
        Duration::from_millis(500),
    );
    assert!(run.stderr.contains("nothing drives MISO"), "{}", run.stderr);
    assert_eq!(summary["state"], "FAILSAFE", "{summary}");
    assert_amplifiers_off(&p);
}

#[test]
fn a_silent_panel_fails_safe_then_gets_zero_volts() {
    let (summary, _, p) = until_failsafe(
        "spi-silent",
        &["--stall-at", "2", "--stall-for", "2"],
        SLACK,
        // The failsafe comes 1 s into the 2 s silence: wait until the panel answers.
        Duration::from_millis(2500),
    );
    assert_eq!(summary["state"], "FAILSAFE", "{summary}");
    // The first transaction after the silence is the one the host sent as it began
    // (still driving); the host's next one has both amplifiers off: a second of
    // unanswered transactions was a fault that switched them off.
    let after = p["after_stall_off"].as_array().expect("after_stall_off");
    assert!(after.len() >= 2, "{p}");
    assert_eq!(after[1], true, "{p}");
    assert_amplifiers_off(&p);
}

#[test]
fn missed_deadlines_fail_safe() {
    // From 2 s on every answer takes 6 ms: three periods at 500 Hz.
    let toml = "[link]\nrate_hz = 500\nmax_missed_deadlines = 10\nsample_timeout_ms = 1000.0\n";
    let (summary, run, p) = until_failsafe(
        "spi-deadlines",
        &["--delay-ms", "6", "--spi-slow-at", "2"],
        toml,
        Duration::from_millis(500),
    );
    assert!(
        run.stderr.contains("deadlines missed in a row"),
        "{}",
        run.stderr
    );
    assert_eq!(summary["state"], "FAILSAFE", "{summary}");
    assert!(
        summary["last_fault"]
            .as_str()
            .is_some_and(|f| f.contains("SPI deadlines missed in a row")),
        "{summary}"
    );
    assert_amplifiers_off(&p);
}

/// A limit the run's currents pass one way: pitch holds 0.15 rad against gravity and
/// the yaw sine swings both ways, so the failsafe names a motor and its amperes.
#[test]
fn a_current_beyond_the_limit_fails_safe_naming_the_motor_and_the_amperes() {
    let toml = format!("{SLACK}max_current_a = 0.05\n");
    let (summary, run, p) = until_failsafe("spi-overcurrent", &[], &toml, Duration::ZERO);
    assert_eq!(summary["state"], "FAILSAFE", "{summary}");
    let line = run
        .stderr
        .lines()
        .find(|l| l.contains("SPI rig fault: motor "))
        .unwrap_or_else(|| panic!("no overcurrent fault\n{}", run.stderr));
    assert!(
        line.contains(" A, beyond link.max_current_a = 0.05 A"),
        "{line}"
    );
    assert!(
        json_f64(&summary["spi"]["counters"], "overcurrent") >= 1.0,
        "{summary}"
    );
    assert_amplifiers_off(&p);
}

#[test]
fn the_retired_raw_limit_is_refused_naming_its_replacement() {
    let dir = scratch("spi-raw-limit");
    let cfg = dir.join("run.toml");
    std::fs::write(&cfg, "[link.quanser]\nmax_current_raw = 900\n").unwrap();
    let out = Proc::aero_run("spi-sim:/nonexistent", &["--config", cfg.to_str().unwrap()])
        .wait(Duration::from_secs(30));
    assert!(!out.success, "{}", out.stderr);
    assert!(
        out.stderr
            .contains("link.quanser.max_current_raw is no longer read")
            && out.stderr.contains("set link.max_current_a"),
        "{}",
        out.stderr
    );
}

#[test]
fn rig_check_reads_the_panel_pulses_each_motor_and_rig_stop_answers() {
    let dir = scratch("spi-rig-cli");
    let (panel, uri) = panel(&dir, &[]);
    let check = Proc::spawn(
        "aero",
        &[
            "rig",
            "check",
            "--link",
            &uri,
            "--duration",
            "0.5",
            "--pulse",
            "--yes",
        ],
    )
    .wait_ok(Duration::from_secs(30));
    assert!(
        check
            .stdout
            .contains("module IDs 772 (Base Node) and 775 (Core Node)"),
        "{}",
        check.stdout
    );
    // The simulated panel reads 0 A as 8190, as Quanser's library says the real one does.
    assert!(
        check.stdout.contains(
            "current sense at rest (amplifiers off): raw 8190/8190 (motor 0/1) → ≈ 8190: \
             offset binary"
        ) && check
            .stdout
            .contains("as link.quanser.current_encoding = \"offset\" says"),
        "{}",
        check.stdout
    );
    for axis in ["pitch", "yaw"] {
        assert!(
            check
                .stdout
                .contains(&format!("→ OK: {axis} moves the way the volts say")),
            "{}",
            check.stdout
        );
    }
    let stop =
        Proc::spawn("aero", &["rig", "stop", "--link", &uri]).wait_ok(Duration::from_secs(30));
    assert!(
        stop.stdout
            .contains("amplifiers off (module IDs read 772 and 775)"),
        "{}",
        stop.stdout
    );
    let p = panel_summary(&panel.terminate(Duration::from_secs(20)));
    assert_eq!(p["hosts"], 2, "{p}");
    assert_amplifiers_off(&p);
}
