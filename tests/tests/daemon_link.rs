//! `aero run` against `aero-sim-device` in its own process, over a real pty and
//! real UDP loopback: identification, failsafe on a lost, stalled or rebooted
//! device, the pitch envelope, and a lossy, corrupting link.

use std::time::Duration;

use aero_tests::procs::{Csv, Exited, Proc, events, free_udp_port, json_f64, scratch};

const TRUE_KPP: f64 = 0.0137;
const TRUE_KYY: f64 = 0.0125;
const SECONDS: f64 = 40.0;

/// The case both sides run: the device's truth differs from the daemon's design
/// model (Table 1, 0.01144); the device quantizes like the real rig and has the
/// AERO 2's motor lag. One `[rig]` table for `aero-sim-device` and `aero sim`.
fn case_settings(motor_lag_s: f64) -> String {
    format!(
        "[model]\nk_pp = 0.01144\nk_yy = 0.01144\n\
         [rig.truth]\nk_pp = {TRUE_KPP}\nk_yy = {TRUE_KYY}\n\
         [rig.effects]\nquantize = true\nmotor_lag_s = {motor_lag_s}\n\
         [rig.device]\nseed = 3\nlockstep = true\n"
    )
}

/// `aero run --link LINK` against `aero-sim-device --lockstep` with the case's
/// settings, and `aero sim` with the same file in one process: the same loop, so the
/// same gain estimates to round-off.
fn identify_and_compare(test: &str, link_args: &[&str], link_uri: impl Fn(&str) -> String) {
    let dir = scratch(test);
    let case = dir.join("case.toml");
    std::fs::write(&case, case_settings(0.019)).unwrap();
    let mut args = link_args.to_vec();
    args.extend(["--lockstep", "--config", case.to_str().unwrap()]);
    let device = Proc::spawn("aero-sim-device", &args);
    let first = device.first_line(Duration::from_secs(20));
    let record = dir.join("run.csv");
    let duration = SECONDS.to_string();
    // Lockstep has no clock to keep: a generous timeout keeps a loaded machine's
    // scheduling hiccups from ending the run (timeouts have their own tests). A
    // lockstep device applies each command at once: no command delay to model.
    let run_cfg = dir.join("run.toml");
    std::fs::write(
        &run_cfg,
        format!(
            "{}[link]\nsample_timeout_ms = 2000.0\nlink_lost_ms = 5000\ncommand_delay_samples = 0\n",
            case_settings(0.019)
        ),
    )
    .unwrap();
    let daemon = Proc::aero_run(
        &link_uri(&first),
        &[
            "--config",
            run_cfg.to_str().unwrap(),
            "--duration",
            &duration,
            "--record",
            record.to_str().unwrap(),
        ],
    );
    let run = daemon.wait_ok(Duration::from_secs(300));
    let summary = run.json();
    assert_eq!(summary["state"], "ARMED", "{summary}");
    let (kpp, kyy) = (json_f64(&summary, "kpp_hat"), json_f64(&summary, "kyy_hat"));
    assert!(
        (kpp / TRUE_KPP - 1.0).abs() < 0.02,
        "k_pp {kpp} vs {TRUE_KPP}"
    );
    assert!(
        (kyy / TRUE_KYY - 1.0).abs() < 0.02,
        "k_yy {kyy} vs {TRUE_KYY}"
    );
    assert!(json_f64(&summary, "samples") >= SECONDS * 1000.0);
    let device_out = device.terminate(Duration::from_secs(20));
    assert!(device_out.success, "{}", device_out.stderr);

    let sim = |settings: &str| {
        let file = dir.join("sim.toml");
        std::fs::write(&file, settings).unwrap();
        let out = Proc::spawn(
            "aero",
            &[
                "sim",
                "--case",
                "2",
                "--config",
                file.to_str().unwrap(),
                "--duration",
                &duration,
                "--json",
            ],
        )
        .wait_ok(Duration::from_secs(120));
        out.json()
    };
    let same = sim(&case_settings(0.019));
    for (over_wire, in_process) in [(kpp, "kpp_final"), (kyy, "kyy_final")] {
        let v = json_f64(&same, in_process);
        assert!(
            (over_wire / v - 1.0).abs() <= 1e-9,
            "{in_process}: {v} in process, {over_wire} over the wire"
        );
    }
    // And the lag is really in that loop: without it the estimates differ.
    let no_lag = sim(&case_settings(0.0));
    let lagless = json_f64(&no_lag, "kpp_final");
    assert!(
        (lagless / kpp - 1.0).abs() > 1e-6,
        "k_pp {lagless} without motor lag, {kpp} with"
    );
}

/// A simulated rig on UDP with the faults `device_faults`, and `aero run` armed on
/// it with a 250 ms sample timeout (its config in the scratch dir `test`), so that
/// only the device's fault trips it: both, and the daemon's FAILSAFE event.
fn tripped_by(test: &str, device_faults: &[&str]) -> (Proc, Proc, serde_json::Value) {
    let mut args = vec!["--link", "udp:127.0.0.1:0", "--json"];
    args.extend_from_slice(device_faults);
    let device = Proc::spawn("aero-sim-device", &args);
    let uri = device.first_line(Duration::from_secs(20));
    let cfg = scratch(test).join("run.toml");
    std::fs::write(&cfg, "[link]\nsample_timeout_ms = 250.0\n").unwrap();
    let daemon = Proc::aero_run(&uri, &["--config", cfg.to_str().unwrap()]);
    wait_armed(&daemon);
    let failsafe = daemon.wait_transition("FAILSAFE", Duration::from_secs(20));
    (device, daemon, failsafe)
}

#[test]
fn lockstep_over_a_pty_identifies_the_device_gains() {
    identify_and_compare("pty", &["--pty"], |path| format!("serial:{path}"));
}

#[test]
fn lockstep_over_udp_identifies_the_device_gains() {
    identify_and_compare("udp", &["--link", "udp:127.0.0.1:0"], str::to_string);
}

fn wait_armed(daemon: &Proc) {
    daemon.wait_transition("ARMED", Duration::from_secs(30));
}

/// How many times the run's JSON events went into `state`.
fn entered(stdout: &str, state: &str) -> usize {
    events(stdout, "transition")
        .iter()
        .filter(|e| e["to"] == state)
        .count()
}

#[test]
fn a_killed_device_means_failsafe_and_a_restarted_one_is_rejoined_disarmed() {
    let port = free_udp_port();
    let uri = format!("udp:127.0.0.1:{port}");
    let device = Proc::spawn("aero-sim-device", &["--link", &uri]);
    device.first_line(Duration::from_secs(20));
    let daemon = Proc::aero_run(&uri, &[]);
    wait_armed(&daemon);
    assert_eq!(daemon.events("device").len(), 1);

    device.signal("-KILL");
    drop(device);
    let failsafe = daemon.wait_transition("FAILSAFE", Duration::from_secs(10));
    let line = failsafe["reason"].as_str().unwrap_or_default();
    // One of two reasons, and a timeout must say how long it waited: a reason that
    // does not parse fails the test rather than skipping the check.
    match line.split_once("no sensor sample for ") {
        Some((_, rest)) => {
            let ms: f64 = rest
                .split(' ')
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("no duration in {line}"));
            assert!(ms >= 20.0, "tripped before the 20 ms timeout: {ms}");
        }
        None => assert!(
            line.contains("rig link lost: "),
            "failsafe for the wrong reason: {line}"
        ),
    }

    // The same address again: the daemon must find it and redo the handshake.
    let device = Proc::spawn("aero-sim-device", &["--link", &uri]);
    device.first_line(Duration::from_secs(20));
    daemon.wait_for("second handshake", Duration::from_secs(20), |out, _| {
        events(out, "device").len() >= 2
    });
    std::thread::sleep(Duration::from_millis(500));
    let run: Exited = daemon.terminate(Duration::from_secs(20));
    // Ended in FAILSAFE: exit 3 (docs/daemon.md, "Exit status").
    assert_eq!(run.code, Some(3), "{}", run.stderr);
    let summary = run.json();
    assert_eq!(
        summary["state"], "FAILSAFE",
        "re-armed by itself? {summary}"
    );
    assert_eq!(entered(&run.stdout, "ARMED"), 1, "{}", run.stdout);
    drop(device);
}

#[test]
fn a_stalled_device_trips_its_watchdog_and_the_daemon_failsafe() {
    // Only the 500 ms stall may trip the daemon, not a loaded machine's hiccup (on
    // either side: the device's watchdog is 250 ms, still inside the stall).
    let (device, daemon, failsafe) = tripped_by(
        "stall",
        &[
            "--stall-at",
            "2.0",
            "--stall-for",
            "0.5",
            "--watchdog-ms",
            "250",
        ],
    );
    // Let the stall end and samples (with the watchdog bit) flow again.
    std::thread::sleep(Duration::from_millis(1000));
    let run = daemon.terminate(Duration::from_secs(20));
    let dev = device.terminate(Duration::from_secs(20));
    // Ended in FAILSAFE: exit 3.
    assert!(
        run.code == Some(3) && dev.success,
        "{}\n{}",
        run.stderr,
        dev.stderr
    );
    // The daemon's sample timeout: the device's watchdog fault is dropped by the
    // stall with everything else it sends.
    assert!(
        failsafe["reason"]
            .as_str()
            .unwrap_or_default()
            .contains("no sensor sample"),
        "{failsafe}"
    );
    // Not long before the stall began at 2 s of the device's time (the daemon's
    // clock starts at its first sample, a little later).
    assert!(json_f64(&failsafe, "device_time_s") >= 1.5, "{failsafe}");
    let trips = json_f64(&dev.json(), "watchdog_trips");
    assert!(trips >= 1.0, "device watchdog did not trip: {}", dev.stdout);
    assert_eq!(run.json()["state"], "FAILSAFE");
}

#[test]
fn a_rig_driven_out_of_the_pitch_envelope_goes_failsafe() {
    let dir = scratch("envelope");
    // A reference beyond the envelope is refused before the run (config tests);
    // what must still fail safe is a rig that leaves it by itself: here the pitch
    // rotor is wired backwards (the truth's k_pp has the other sign), so the law
    // drives it the wrong way. Only the envelope may end this run, not a loaded
    // machine's hiccup.
    let cfg = dir.join("run.toml");
    std::fs::write(
        &cfg,
        "[link]\nsample_timeout_ms = 500.0\n[rig.device]\nwatchdog_ms = 1000\n\
         [rig.truth]\nk_pp = -0.0137\n",
    )
    .unwrap();
    let run = Proc::spawn(
        "aero",
        &[
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--no-mavlink",
            "--quiet",
            "--json",
            "--duration",
            "3",
            "--reference",
            "pitch = { shape = \"smooth_step\", from = 0.0, to = 0.5, start_s = 0.2, rise_s = 0.8 }",
        ],
    )
    .wait(Duration::from_secs(60));
    // --duration ended a run in FAILSAFE: exit 3.
    assert_eq!(run.code, Some(3), "{}", run.stderr);
    let summary = run.json();
    assert_eq!(summary["state"], "FAILSAFE", "{summary}");
    assert_eq!(summary["ended_by"], "device_time", "{summary}");
    let fault = summary["last_fault"].as_str().unwrap_or_default();
    assert!(fault.contains("envelope"), "{fault}");
}

#[test]
fn dropped_and_corrupted_frames_are_counted_and_survived() {
    let dir = scratch("lossy");
    let device = Proc::spawn(
        "aero-sim-device",
        &[
            "--pty",
            "--drop-rx",
            "0.05",
            "--drop-tx",
            "0.05",
            "--corrupt",
            "0.01",
            "--seed",
            "5",
            // A stalled process catches up in a burst of samples faster than any
            // host can answer; on a loaded test machine that trips a 50 ms
            // watchdog. This test is about lost frames, not the watchdog.
            "--watchdog-ms",
            "5000",
        ],
    );
    let path = device.first_line(Duration::from_secs(20));
    // A generous sample timeout: this test is about lost frames, not about a
    // loaded machine's scheduling hiccups.
    let cfg = dir.join("run.toml");
    std::fs::write(&cfg, "[link]\nsample_timeout_ms = 2000.0\n").unwrap();
    let record = dir.join("run.csv");
    let run = Proc::aero_run(
        &format!("serial:{path}"),
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--duration",
            "6",
            "--record",
            record.to_str().unwrap(),
        ],
    )
    .wait_ok(Duration::from_secs(120));
    let s = run.json();
    assert_eq!(s["state"], "ARMED", "{s}");
    assert!(
        json_f64(&s, "link_crc_errors") > 0.0,
        "corruption not counted: {s}"
    );
    assert!(
        json_f64(&s, "link_seq_gaps") > 0.0,
        "drops not counted: {s}"
    );
    let csv = Csv::read(&record);
    let (t, th, r) = (csv.col("t"), csv.col("theta_hat"), csv.col("theta_ref"));
    let tail: Vec<&Vec<f64>> = csv.rows.iter().filter(|row| row[t] > 4.0).collect();
    assert!(!tail.is_empty());
    let worst = tail
        .iter()
        .map(|row| (row[th] - row[r]).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.02, "tracking error {worst} rad on a lossy link");
    // Our protocol carries no motor currents: the columns are there, empty.
    let current = csv.col("pitch_current_a");
    assert!(csv.rows.iter().all(|row| row[current].is_nan()));
    assert!(s["spi"].is_null(), "no SPI counters off SPI: {s}");
    let dev = device.terminate(Duration::from_secs(20));
    assert!(dev.success, "{}", dev.stderr);
}

#[test]
fn a_rebooted_device_means_failsafe_and_a_new_handshake() {
    // Only the reboot may trip the daemon, not a loaded machine's hiccup (on either
    // side: the device's watchdog is long too).
    let (device, daemon, failsafe) =
        tripped_by("reboot", &["--reboot-at", "2.0", "--watchdog-ms", "1000"]);
    // Not long before the reboot at 2 s of the device's time.
    assert!(json_f64(&failsafe, "device_time_s") >= 1.5, "{failsafe}");
    // (A rebooted device is silent until it is greeted again: the daemon sees the
    // silence first, then the reboot in the new handshake.)
    // The rebooted device streams again only after a new Hello: the daemon's.
    daemon.wait_for("second handshake", Duration::from_secs(20), |out, _| {
        events(out, "device").len() >= 2
    });
    let run = daemon.terminate(Duration::from_secs(20));
    let dev = device.terminate(Duration::from_secs(20));
    // Ended in FAILSAFE: exit 3.
    assert!(
        run.code == Some(3) && dev.success,
        "{}\n{}",
        run.stderr,
        dev.stderr
    );
    assert_eq!(dev.json()["reboots"], 1, "{}", dev.stdout);
    let summary = run.json();
    assert_eq!(
        summary["state"], "FAILSAFE",
        "re-armed after a reboot? {summary}"
    );
    assert_eq!(entered(&run.stdout, "ARMED"), 1, "{}", run.stdout);
}

#[test]
fn a_device_that_comes_up_after_the_daemon_is_found_and_armed() {
    let port = free_udp_port();
    let uri = format!("udp:127.0.0.1:{port}");
    // Patient timeouts on both sides: a virtual machine's stop must not be what
    // fails this run safe (docs/daemon.md, "Known limits").
    let cfg = scratch("late-device").join("run.toml");
    std::fs::write(&cfg, "[link]\nsample_timeout_ms = 250.0\n").unwrap();
    let daemon = Proc::aero_run(&uri, &["--config", cfg.to_str().unwrap()]);
    // Nobody there yet: the daemon keeps asking, and has nothing to fail safe from.
    std::thread::sleep(Duration::from_millis(700));
    let device = Proc::spawn(
        "aero-sim-device",
        &["--link", &uri, "--watchdog-ms", "1000"],
    );
    device.first_line(Duration::from_secs(20));
    wait_armed(&daemon);
    let run = daemon.terminate(Duration::from_secs(20));
    assert!(run.success, "{}", run.stderr);
    assert_eq!(events(&run.stdout, "device").len(), 1, "{}", run.stdout);
    assert_eq!(entered(&run.stdout, "FAILSAFE"), 0, "{}", run.stdout);
    drop(device);
}
