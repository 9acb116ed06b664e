//! `aero run --link hil:…` with the stand-in HIL library (`libaero_hil_standin.so` as
//! `AERO_HIL_LIBRARY`) against `aero-sim-device --hil-board PATH` in its own process:
//! the HIL port identifies the gains on the board's clock, leaves 0 V and the
//! amplifiers off, lets the board's watchdog stop the motors after a `kill -9`, passes
//! the identifier through verbatim, and stops with the errors the issue names (a card
//! type refused, a library missing, a board held by another process).
//!
//! Real time on a loaded machine: 500 Hz, 500 late samples in a row (1 s) before a
//! failsafe, a 1 s sample timeout, and a 250 ms watchdog.

use std::path::{Path, PathBuf};
use std::time::Duration;

use aero_bridge::rig::link::hil::ffi::{HilLibrary, LoadError, REQUIRED_SYMBOLS};
use aero_hil_standin::wire::FAULTS_ENV;
use aero_tests::procs::{Exited, Proc, bin, json_f64, scratch};

/// The daemon's design model is Table 1 (0.01144 N m/V); the board's truth is 20 % above.
const MODEL_K: f64 = 0.01144;
const TRUE_K: f64 = MODEL_K * 1.2;

const SLACK: &str = "[link]\nmax_missed_deadlines = 500\nsample_timeout_ms = 1000.0\n[link.hil]\nwatchdog_ms = 250\n";

/// [`SLACK`] with more `[link]` keys (`link`: lines of that table).
fn slack_with(link: &str) -> String {
    SLACK.replacen("[link.hil]", &format!("{link}[link.hil]"), 1)
}

/// The stand-in library, built beside the test executables: the newer of the
/// `cargo build` copy and the one `cargo test` builds in `deps/` (an old build's copy
/// left beside the binaries must not shadow this build's).
fn standin() -> PathBuf {
    let dir = bin("aero").parent().unwrap().to_path_buf();
    let name = format!("libaero_hil_standin{}", std::env::consts::DLL_SUFFIX);
    [dir.join(&name), dir.join("deps").join(&name)]
        .into_iter()
        .filter_map(|p| Some((std::fs::metadata(&p).ok()?.modified().ok()?, p)))
        .max()
        .map(|(_, p)| p)
        .unwrap_or_else(|| {
            panic!("{name} is not built: run the tests with `cargo test --workspace`")
        })
}

/// The board at `dir/hil`, with `extra` flags.
fn board(dir: &Path, extra: &[&str]) -> (Proc, PathBuf) {
    let sock = dir.join("hil");
    let k = TRUE_K.to_string();
    let mut args = vec![
        "--hil-board",
        sock.to_str().unwrap(),
        "--k-pp",
        &k,
        "--k-yy",
        &k,
        "--seed",
        "3",
    ];
    args.extend_from_slice(extra);
    let p = Proc::spawn("aero-sim-device", &args);
    let first = p.first_line(Duration::from_secs(20));
    assert!(first.starts_with("hil-board:"), "{first}");
    (p, sock)
}

/// `aero run --link URI --arm --json` with the stand-in and the board at `sock`.
fn daemon(dir: &Path, uri: &str, sock: &Path, extra: &[&str]) -> Proc {
    daemon_with(
        dir,
        uri,
        &[("AERO_HIL_LIBRARY", &standin()), ("AERO_HIL_BOARD", sock)],
        extra,
    )
}

/// [`daemon`] with the stand-in's injected faults ([`FAULTS_ENV`]) and more `[link]`
/// keys (`config`).
fn daemon_faulty(dir: &Path, sock: &Path, faults: &str, config: &str, extra: &[&str]) -> Proc {
    let cfg = dir.join("faulty.toml");
    std::fs::write(&cfg, slack_with(config)).unwrap();
    let mut args = vec![
        "run",
        "--link",
        "hil:quanser_aero2_usb",
        "--arm",
        "--no-mavlink",
        "--json",
        "--config",
        cfg.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let lib = standin();
    Proc::spawn_with_env(
        "aero",
        &args,
        &[
            ("AERO_HIL_LIBRARY", &lib),
            ("AERO_HIL_BOARD", sock),
            (FAULTS_ENV, Path::new(faults)),
        ],
    )
}

/// The board's summary line (after it stopped).
fn board_summary(stdout: &str) -> serde_json::Value {
    board_events(stdout, "summary")
        .pop()
        .unwrap_or_else(|| panic!("no board summary\n{stdout}"))["summary"]
        .clone()
}

fn daemon_with(dir: &Path, uri: &str, env: &[(&str, &Path)], extra: &[&str]) -> Proc {
    let cfg = dir.join("run.toml");
    std::fs::write(&cfg, SLACK).unwrap();
    let mut args = vec![
        "run",
        "--link",
        uri,
        "--arm",
        "--no-mavlink",
        "--quiet",
        "--json",
        "--config",
        cfg.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    Proc::spawn_with_env("aero", &args, env)
}

/// The board's JSON lines of `kind` (`open`, `outputs`, `watchdog_expired`, `summary`).
fn board_events(stdout: &str, kind: &str) -> Vec<serde_json::Value> {
    stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["hil"] == kind)
        .collect()
}

fn last_outputs(stdout: &str) -> serde_json::Value {
    board_events(stdout, "outputs")
        .pop()
        .unwrap_or_else(|| panic!("no outputs\n{stdout}"))
}

fn assert_off(o: &serde_json::Value) {
    assert_eq!(o["volts"], serde_json::json!([0.0, 0.0]), "{o}");
    assert_eq!(o["enable"], serde_json::json!([false, false]), "{o}");
}

#[test]
fn the_stand_in_exports_every_symbol_the_port_resolves() {
    let lib = HilLibrary::open(Some(standin().to_str().unwrap()))
        .unwrap_or_else(|e| panic!("{e} (the port resolves {REQUIRED_SYMBOLS:?})"));
    // And the optional error texts, which the stand-in has itself.
    assert_eq!(
        lib.message(-1073).as_deref(),
        Some("The board is already open by another process")
    );
    // Any other library lacks them: the error names the symbol.
    match HilLibrary::open(Some("libc.so.6")) {
        Err(LoadError::Symbol { symbol, .. }) => assert_eq!(symbol, REQUIRED_SYMBOLS[0]),
        other => panic!("{other:?}"),
    }
}

#[test]
fn identifies_the_gains_and_leaves_0_volts_and_the_amplifiers_off() {
    let dir = scratch("hil-identify");
    let (board, sock) = board(&dir, &[]);
    let record = dir.join("r.csv");
    let run = daemon(
        &dir,
        "hil:quanser_aero2_usb",
        &sock,
        &["--duration", "30", "--record", record.to_str().unwrap()],
    )
    .wait_ok(Duration::from_secs(120));
    let summary = run.json();
    assert_eq!(summary["state"], "ARMED", "{summary}\n{}", run.stderr);
    for key in ["kpp_hat", "kyy_hat"] {
        let k = json_f64(&summary, key);
        assert!(
            (k / TRUE_K - 1.0).abs() < 0.02,
            "{key} {k} vs truth {TRUE_K} (model {MODEL_K})\n{summary}"
        );
    }
    let hil = &summary["hil"];
    let c = &hil["counters"];
    assert!(json_f64(c, "samples") >= 30.0 * 500.0 * 0.5, "{hil}");
    assert_eq!(c["encoder_jumps"], 0, "{hil}");
    assert_eq!(hil["board"]["watchdog"], true, "{hil}");
    let max_current = c["max_current_a"].as_array().expect("two currents");
    assert!(max_current.iter().all(|i| i.as_f64() > Some(0.0)), "{hil}");
    // What the board reads beyond the angles reaches the record: currents in A
    // while the motors run, and tachometer rates that follow the estimated rates.
    let text = std::fs::read_to_string(&record).unwrap();
    let mut lines = text.lines().map(|l| l.split(',').collect::<Vec<_>>());
    let header = lines.next().unwrap();
    let at = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.collect();
    let num = |r: &[&str], c: &str| r[at(c)].parse::<f64>().unwrap_or(f64::NAN);
    assert!(
        rows.iter().all(|r| !r[at("gyro_z")].is_empty()),
        "every row has the board's readings"
    );
    let current_rms = (rows
        .iter()
        .map(|r| num(r, "pitch_current_a").powi(2))
        .sum::<f64>()
        / rows.len() as f64)
        .sqrt();
    assert!(current_rms > 1e-3, "pitch current RMS {current_rms} A");
    let (tach, est): (Vec<f64>, Vec<f64>) = rows
        .iter()
        .skip(rows.len() / 2)
        .map(|r| (num(r, "pitch_rate_tach"), num(r, "theta_dot_hat")))
        .unzip();
    let corr = correlation(&tach, &est);
    assert!(
        corr > 0.9,
        "tachometer vs estimated pitch rate: correlation {corr}"
    );
    let b = board.terminate(Duration::from_secs(20));
    assert!(b.success, "{}", b.stderr);
    let opens = board_events(&b.stdout, "open");
    assert_eq!(opens[0]["identifier"], "0", "{}", b.stdout);
    let last = last_outputs(&b.stdout);
    assert_off(&last);
    assert_eq!(
        last["led"],
        serde_json::json!([1.0, 0.0, 0.0]),
        "red at exit: {last}"
    );
    // A clean exit stops the watchdog: it never expired.
    assert!(
        board_events(&b.stdout, "watchdog_expired").is_empty(),
        "{}",
        b.stdout
    );
    // Zeroed once, before the task existed; set up as QUARC does.
    let bs = board_summary(&b.stdout);
    assert_eq!(bs["encoder_sets"], 1, "{bs}");
    assert_eq!(bs["encoder_sets_while_task_runs"], 0, "{bs}");
    assert_eq!(bs["digital_outputs"], serde_json::json!([0, 1]), "{bs}");
    assert_eq!(
        bs["quadrature"],
        serde_json::json!([[2, 4], [3, 4]]),
        "{bs}"
    );
}

#[test]
fn a_killed_host_leaves_the_motors_to_the_watchdog_and_the_next_run_clears_it() {
    let dir = scratch("hil-kill9");
    let (board, sock) = board(&dir, &[]);
    let run = daemon(&dir, "hil:quanser_aero2_usb", &sock, &[]);
    run.wait_transition("ARMED", Duration::from_secs(60));
    // Driven: the amplifiers are on before the kill.
    board.wait_for("the amplifiers on", Duration::from_secs(30), |out, _| {
        board_events(out, "outputs")
            .iter()
            .any(|o| o["enable"] == serde_json::json!([true, true]))
    });
    // Driven for a while: long past the watchdog's timeout, so a port that did not
    // reload it would have let it expire by now.
    std::thread::sleep(Duration::from_secs(1));
    // Expiries before the kill (a host the machine stalled) were the port's to clear.
    let before = board_events(&board.stdout(), "watchdog_expired").len();
    run.signal("-KILL");
    let run = run.wait(Duration::from_secs(20));
    assert!(!run.success);
    board.wait_for(
        "the watchdog's expiry",
        Duration::from_secs(20),
        |out, _| board_events(out, "watchdog_expired").len() > before,
    );
    // The card is protected now (hil.h): the next run clears it, says so, and runs.
    let record = dir.join("second.csv");
    let second = daemon_with(
        &dir,
        "hil:quanser_aero2_usb",
        &[("AERO_HIL_LIBRARY", &standin()), ("AERO_HIL_BOARD", &sock)],
        &["--duration", "30", "--record", record.to_str().unwrap()],
    );
    let second = second.wait_ok(Duration::from_secs(120));
    assert!(
        second.stderr.contains(
            "the board's watchdog had expired — the last run did not stop cleanly; cleared"
        ),
        "{}",
        second.stderr
    );
    let summary = second.json();
    assert_eq!(summary["state"], "ARMED", "{summary}");
    assert_eq!(
        summary["hil"]["board"]["cleared_at_open"], true,
        "{summary}"
    );
    // Yaw has no rest angle of its own: identified as in a fresh run. Pitch is
    // zeroed where the beam came to rest after the kill (off level), so its gain is
    // not compared here.
    let k = json_f64(&summary, "kyy_hat");
    assert!((k / TRUE_K - 1.0).abs() < 0.02, "kyy_hat {k}\n{summary}");
    let b = board.terminate(Duration::from_secs(20));
    let bs = board_summary(&b.stdout);
    assert!(json_f64(&bs, "protected_refusals") >= 0.0, "{bs}");
    assert_eq!(bs["watchdog_cleared"], 1, "{bs}");
    assert_eq!(bs["encoder_sets_while_task_runs"], 0, "{bs}");
    let expired = &board_events(&b.stdout, "watchdog_expired")[before];
    // It expired on its timeout (250 ms without a reload), not before.
    assert_eq!(json_f64(expired, "timeout_ms"), 250.0, "{expired}");
    assert!(json_f64(expired, "since_reload_ms") >= 250.0, "{expired}");
    let last = last_outputs(&b.stdout);
    assert_off(&last);
    assert_eq!(last["led"], serde_json::json!([1.0, 0.0, 0.0]), "{last}");
}

/// `aero run` that must stop at once with an error: its stderr.
fn fails(run: Proc) -> String {
    let out: Exited = run.wait(Duration::from_secs(60));
    assert!(!out.success, "it ran\n{}\n{}", out.stdout, out.stderr);
    out.stderr
}

#[test]
fn the_identifier_reaches_hil_open_verbatim() {
    let dir = scratch("hil-identifier");
    let (board, sock) = board(&dir, &[]);
    let id = "0@tcpip://localhost:18950?nagle='off'";
    let uri = format!("hil:quanser_aero2_usb?id={id}");
    let run = daemon(&dir, &uri, &sock, &["--duration", "1"]).wait_ok(Duration::from_secs(60));
    assert!(run.json()["hil"].is_object(), "{}", run.stdout);
    let b = board.terminate(Duration::from_secs(20));
    assert_eq!(
        board_events(&b.stdout, "open")[0]["identifier"],
        id,
        "{}",
        b.stdout
    );
}

#[test]
fn a_refused_card_a_missing_library_and_a_board_held_elsewhere_are_errors_at_start() {
    let dir = scratch("hil-errors");
    let (board, sock) = board(&dir, &[]);
    // A card type the library refuses: the call, the code, the library's text.
    let err = fails(daemon(&dir, "hil:quanser_q8_usb", &sock, &[]));
    assert!(
        err.contains("hil_open returned -9001 (the simulated board is a quanser_aero2_usb or quanser_aero_usb, not a `quanser_q8_usb`)"),
        "{err}"
    );
    // No library where the variable says.
    let missing = dir.join("no-such-libhil.so");
    let err = fails(daemon_with(
        &dir,
        "hil:quanser_aero2_usb",
        &[("AERO_HIL_LIBRARY", &missing), ("AERO_HIL_BOARD", &sock)],
        &[],
    ));
    assert!(
        err.contains(&format!("`{}` (from AERO_HIL_LIBRARY)", missing.display()))
            && err.contains("quanser-sdk"),
        "{err}"
    );
    // A board another process holds.
    let holder = daemon(&dir, "hil:quanser_aero2_usb", &sock, &[]);
    holder.wait_transition("ARMED", Duration::from_secs(60));
    let err = fails(daemon(&dir, "hil:quanser_aero2_usb", &sock, &[]));
    assert!(
        err.contains("hil_open returned -1073") && err.contains("QERR_BOARD_ALREADY_OPEN"),
        "{err}"
    );
    let held = holder.terminate(Duration::from_secs(20));
    assert!(held.success, "{}", held.stderr);
    drop(board);
}

#[test]
fn rig_check_pulse_finds_a_board_with_its_motors_swapped() {
    // As over SPI, the strong cross-coupling can make the two products too close to
    // call on a loaded machine ("cannot tell" is honest, "as configured" never is): up
    // to three fresh boards, one of which must say "swapped".
    let mut said = Vec::new();
    for attempt in 0..3 {
        let dir = scratch(&format!("hil-rig-check-{attempt}"));
        let (board, sock) = board(&dir, &["--hil-swap-motors"]);
        let cfg = dir.join("check.toml");
        std::fs::write(&cfg, SLACK).unwrap();
        let args = [
            "rig",
            "check",
            "--link",
            "hil:quanser_aero2_usb",
            "--duration",
            "0.3",
            "--pulse",
            "--yes",
            "--volts",
            "3",
            "--config",
            cfg.to_str().unwrap(),
        ];
        let env = [("AERO_HIL_LIBRARY", standin()), ("AERO_HIL_BOARD", sock)];
        let env: Vec<(&str, &Path)> = env.iter().map(|(k, v)| (*k, v.as_path())).collect();
        let out = Proc::spawn_with_env("aero", &args, &env).wait_ok(Duration::from_secs(60));
        assert!(
            out.stdout
                .contains("board Aero 2 (aero-sim-device stand-in)"),
            "{}",
            out.stdout
        );
        let mapping = out
            .stdout
            .lines()
            .find(|l| l.starts_with("mapping:"))
            .unwrap_or_else(|| panic!("no mapping verdict\n{}", out.stdout))
            .to_string();
        assert!(
            !mapping.starts_with("mapping: as configured"),
            "{}",
            out.stdout
        );
        let b = board.terminate(Duration::from_secs(20));
        assert_off(&last_outputs(&b.stdout));
        said.push(mapping.clone());
        if mapping.contains("mapping is swapped") {
            assert!(
                mapping.ends_with("set link.hil.pitch_motor = 1"),
                "{mapping}"
            );
            return;
        }
    }
    panic!("never said swapped: {said:#?}");
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

#[test]
fn a_stalled_port_thread_is_a_watchdog_fault_never_a_link_error() {
    let dir = scratch("hil-stall");
    let (board, sock) = board(&dir, &[]);
    // The 1500th read takes 600 ms: the 250 ms watchdog expires meanwhile.
    let run = daemon_faulty(&dir, &sock, "stall_read=1500:600", "", &["--duration", "8"])
        .wait(Duration::from_secs(120));
    // A run that ends in FAILSAFE exits 3 (docs/daemon.md, "Exit status").
    assert_eq!(run.code, Some(3), "{}", run.stderr);
    assert!(
        run.stderr.contains("the board's watchdog expired"),
        "{}",
        run.stderr
    );
    let failsafe: Vec<serde_json::Value> = aero_tests::procs::events(&run.stdout, "transition")
        .into_iter()
        .filter(|e| e["to"] == "FAILSAFE")
        .collect();
    assert!(!failsafe.is_empty(), "{}", run.stdout);
    let summary = run.json();
    let c = &summary["hil"]["counters"];
    assert!(json_f64(c, "watchdog_expired") >= 1.0, "{summary}");
    assert_eq!(summary["reconnects"], 0, "no link error: {summary}");
    let b = board.terminate(Duration::from_secs(20));
    let bs = board_summary(&b.stdout);
    assert!(json_f64(&bs, "watchdog_cleared") >= 1.0, "{bs}");
    assert_off(&last_outputs(&b.stdout));
}

#[test]
fn sigterm_ends_a_run_whose_read_never_returns_with_its_summary() {
    let dir = scratch("hil-hang");
    let (board, sock) = board(&dir, &[]);
    let record = dir.join("hang.csv");
    let run = daemon_faulty(
        &dir,
        &sock,
        "hang_read=1000",
        "",
        &["--record", record.to_str().unwrap()],
    );
    run.wait_transition("ARMED", Duration::from_secs(60));
    // The read hangs: no samples, a failsafe, and the board's watchdog expires.
    run.wait_transition("FAILSAFE", Duration::from_secs(60));
    board.wait_for(
        "the watchdog's expiry",
        Duration::from_secs(20),
        |out, _| !board_events(out, "watchdog_expired").is_empty(),
    );
    let run = run.terminate(Duration::from_secs(20));
    // Stopped in FAILSAFE: exit 3 (docs/daemon.md, "Exit status"), with the summary.
    assert_eq!(run.code, Some(3), "{}", run.stderr);
    assert!(run.json().is_object(), "the summary\n{}", run.stdout);
    assert!(
        run.stderr.contains("left behind"),
        "the thread left in its call is said\n{}",
        run.stderr
    );
    let b = board.terminate(Duration::from_secs(20));
    assert_off(&last_outputs(&b.stdout));
}

#[test]
fn nan_currents_fail_safe_with_the_current_limit_set() {
    let dir = scratch("hil-nan");
    let (board, sock) = board(&dir, &[]);
    let run = daemon_faulty(
        &dir,
        &sock,
        "nan_currents",
        "max_current_a = 3.0\n",
        &["--duration", "3"],
    )
    .wait(Duration::from_secs(60));
    assert!(
        run.stderr.contains("motor current that is not a number"),
        "{}",
        run.stderr
    );
    let summary = run.json();
    assert_ne!(summary["state"], "ARMED", "{summary}");
    assert!(
        json_f64(&summary["hil"]["counters"], "faults") >= 1.0,
        "{summary}"
    );
    let b = board.terminate(Duration::from_secs(20));
    assert!(
        !board_events(&b.stdout, "outputs")
            .iter()
            .any(|o| o["enable"] == serde_json::json!([true, true])),
        "the amplifiers never went on\n{}",
        b.stdout
    );
}

#[test]
fn the_watchdog_is_armed_when_the_board_refuses_the_led_state() {
    let dir = scratch("hil-led");
    let (board, sock) = board(&dir, &[]);
    let run = daemon_faulty(&dir, &sock, "refuse_led_expiry", "", &["--duration", "2"])
        .wait_ok(Duration::from_secs(60));
    let summary = run.json();
    let b = &summary["hil"]["board"];
    assert_eq!(
        (&b["watchdog"], &b["led_expiry"]),
        (&serde_json::json!(true), &serde_json::json!(false)),
        "{summary}"
    );
    assert!(
        run.stderr.contains("refused the LED's expiration state"),
        "{}",
        run.stderr
    );
    drop(board);
}

/// `aero rig stop --link hil:quanser_aero2_usb` with the stand-in and the board.
fn rig_stop(sock: &Path) -> Exited {
    let lib = standin();
    Proc::spawn_with_env(
        "aero",
        &["rig", "stop", "--link", "hil:quanser_aero2_usb"],
        &[("AERO_HIL_LIBRARY", &lib), ("AERO_HIL_BOARD", sock)],
    )
    .wait(Duration::from_secs(60))
}

#[test]
fn rig_stop_switches_a_board_off_clears_it_and_names_another_holder() {
    let dir = scratch("hil-rig-stop");
    let (board, sock) = board(&dir, &[]);
    let out = rig_stop(&sock);
    assert!(out.success, "{}\n{}", out.stdout, out.stderr);
    assert!(
        out.stdout.contains("0 V, amplifiers off, LED red"),
        "{}",
        out.stdout
    );
    // Held by a run: said, with how to free it.
    let run = daemon(&dir, "hil:quanser_aero2_usb", &sock, &[]);
    run.wait_transition("ARMED", Duration::from_secs(60));
    let held = rig_stop(&sock);
    assert!(!held.success);
    assert!(
        held.stderr.contains("-1073") && held.stderr.contains("/dev/shm"),
        "{}",
        held.stderr
    );
    // Killed: the watchdog expires, the stop clears the card and switches it off.
    let before = board_events(&board.stdout(), "watchdog_expired").len();
    run.signal("-KILL");
    let _ = run.wait(Duration::from_secs(20));
    board.wait_for(
        "the watchdog's expiry",
        Duration::from_secs(20),
        |out, _| board_events(out, "watchdog_expired").len() > before,
    );
    let out = rig_stop(&sock);
    assert!(out.success, "{}\n{}", out.stdout, out.stderr);
    assert!(out.stdout.contains("cleared"), "{}", out.stdout);
    let b = board.terminate(Duration::from_secs(20));
    let last = last_outputs(&b.stdout);
    assert_off(&last);
    assert_eq!(last["led"], serde_json::json!([1.0, 0.0, 0.0]), "{last}");
}

#[test]
fn a_truncated_library_is_refused_with_a_message() {
    let dir = scratch("hil-truncated");
    let (_board, sock) = board(&dir, &[]);
    let cut = dir.join("libhil-cut.so");
    let bytes = std::fs::read(standin()).unwrap();
    std::fs::write(&cut, &bytes[..20_000]).unwrap();
    let err = fails(daemon_with(
        &dir,
        "hil:quanser_aero2_usb",
        &[("AERO_HIL_LIBRARY", &cut), ("AERO_HIL_BOARD", &sock)],
        &[],
    ));
    assert!(err.contains("is not a whole shared object"), "{err}");
}
