//! `aero ground` against `aero run`: Rust on both ends of the link.

use std::time::Instant;

use aero_controller::daemon::params::param_defs;
use aero_tests::mav::*;

fn conn(d: &Daemon) -> String {
    d.gcs()
}

/// `aero ground ARGS… --connect <daemon> --json`, expected to succeed.
fn ok(d: &Daemon, args: &[&str]) -> serde_json::Value {
    let c = conn(d);
    let mut a = args.to_vec();
    a.extend_from_slice(&["--connect", &c, "--json"]);
    let out = ground(&a);
    assert!(out.status.success(), "aero ground {args:?}: {out}");
    out.json()
}

/// Same, expected to fail; returns stderr.
fn refused(d: &Daemon, args: &[&str]) -> String {
    let c = conn(d);
    let mut a = args.to_vec();
    a.extend_from_slice(&["--connect", &c]);
    let out = ground(&a);
    assert!(
        !out.status.success(),
        "aero ground {args:?} should have failed: {out}"
    );
    assert_eq!(out.status.code(), Some(1), "{out}");
    out.stderr
}

/// The file's text once it contains `needle` (the saver writes within a second
/// of the last change; 10 s is the give-up point, not a speed target).
fn wait_for_file(path: &std::path::Path, needle: &str) -> String {
    let end = Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        if text.contains(needle) || Instant::now() >= end {
            assert!(text.contains(needle), "{needle:?} never saved:\n{text}");
            return text;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// `aero ground --connect udpout:` to a vehicle on `udpin:`: the vehicle learns
/// where the ground is only from the ground's own HEARTBEAT.
#[test]
fn ground_on_udpout_reaches_a_vehicle_on_udpin() {
    let port = free_udp_port();
    let listen = format!("udpin:127.0.0.1:{port}");
    let d = Daemon::start(&["--mavlink", &listen]);
    let out = ground(&[
        "params",
        "--connect",
        &format!("udpout:127.0.0.1:{port}"),
        "--json",
    ]);
    assert!(out.status.success(), "{out}");
    let p = out.json();
    assert_eq!(p["count"], param_defs(&daemon_config("")).len(), "{p}");
    d.stop();
}

fn value(v: &serde_json::Value) -> f64 {
    v["value"]
        .as_f64()
        .unwrap_or_else(|| panic!("no value: {v}"))
}

#[test]
fn params_get_set_arm_disarm_and_refusals() {
    let d = Daemon::start(&[]);

    let want = param_defs(&daemon_config(""));
    let p = ok(&d, &["params"]);
    assert_eq!(p["count"], want.len(), "{p}");
    let names: Vec<&str> = want.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(p["names_by_index"], serde_json::json!(names), "{p}");
    assert_eq!(p["params"]["CTL_K2"], 7.0, "{p}");

    assert_eq!(value(&ok(&d, &["get", "CTL_K2"])), 7.0);
    assert_eq!(value(&ok(&d, &["set", "CTL_K2", "9.5"])), 9.5);
    assert_eq!(value(&ok(&d, &["get", "CTL_K2"])), 9.5, "the set stuck");
    // The f32 with its own digits, not those of the f64 it widens to.
    assert_eq!(value(&ok(&d, &["set", "REF_Y_OFS", "-0.2"])), -0.2);

    let why = refused(&d, &["set", "CTL_K2", "5000"]);
    assert!(why.contains("refused") && why.contains("CTL_K2"), "{why}");
    assert_eq!(
        value(&ok(&d, &["get", "CTL_K2"])),
        9.5,
        "a refused set changed it"
    );
    // An accepted set is saved to --config by itself (debounced, off the loop),
    // editing the file rather than rewriting it: the keys already there stay.
    let saved = wait_for_file(d.config_path(), "k2 = 9.5");
    assert!(saved.starts_with(RELAXED_CONFIG), "layout kept: {saved}");
    assert!(saved.contains("offset = -0.2"), "{saved}");
    // MAV_CMD_PREFLIGHT_STORAGE writes the parameters in force back to --config,
    // as a file the daemon loads again.
    ok(&d, &["save"]);
    let saved = std::fs::read_to_string(d.config_path()).expect("saved config");
    let reloaded = aero_controller::daemon::config::DaemonConfig::default()
        .overlay_toml(&saved)
        .unwrap_or_else(|e| panic!("saved config does not load: {e}\n{saved}"));
    assert_eq!(reloaded.controller.k2, 9.5, "{saved}");

    let why = refused(&d, &["set", "NOPE", "1"]);
    assert!(why.contains("no parameter 'NOPE'"), "{why}");
    let why = refused(&d, &["get", "NOPE"]);
    assert!(why.contains("no parameter 'NOPE'"), "{why}");
    // The vehicle's refusal for a long name spans two STATUSTEXT chunks.
    let why = refused(&d, &["get", "NO_SUCH_PARAM_XY"]);
    assert!(why.contains("no parameter 'NO_SUCH_PARAM_XY'"), "{why}");
    let why = refused(&d, &["set", "SAFE_PITCH_DEG", "30"]);
    assert!(
        why.contains("SAFE_PITCH_DEG") && why.contains("rejected"),
        "armed: {why}"
    );

    ok(&d, &["disarm"]);
    let w = ok(&d, &["watch", "--duration", "2.5"]);
    assert_eq!(w["armed"], false, "{w}");
    assert_eq!(value(&ok(&d, &["set", "SAFE_PITCH_DEG", "30"])), 30.0);
    ok(&d, &["arm"]);
    let w = ok(&d, &["watch", "--duration", "2.5"]);
    assert_eq!(w["armed"], true, "{w}");
    assert!(w["heartbeats"].as_u64().unwrap() >= 1, "{w}");
    assert!(w["named"]["KPP_HAT"].as_f64().is_some(), "{w}");
    // The verdict from NAV_CONTROLLER_OUTPUT, named by the one table.
    assert!(
        ["learning", "identified", "lost"].contains(&w["id_state"].as_str().unwrap_or("")),
        "{w}"
    );

    let s = d.stop();
    assert_eq!(s["state"], "ARMED", "{s}");
    assert_loop_kept_its_rate(&s, 3.0);
}

#[test]
fn silence_is_a_timeout_with_a_clear_message() {
    let port = free_udp_port();
    let t = Instant::now();
    let out = ground(&[
        "get",
        "CTL_K1",
        "--connect",
        &format!("udpin:127.0.0.1:{port}"),
        "--timeout",
        "1",
    ]);
    assert_eq!(out.status.code(), Some(1), "{out}");
    assert!(out.stderr.contains("no answer from the vehicle"), "{out}");
    assert!(
        t.elapsed().as_secs_f64() < 20.0,
        "the timeout was not honoured"
    );
}

fn assert_png(path: &std::path::Path) {
    let png = std::fs::read(path).expect("the PNG was written");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    // A blank 1600x900 canvas compresses to a few kB; four drawn panels with axes,
    // labels and lines do not.
    assert!(png.len() > 40_000, "{} bytes: nothing drawn?", png.len());
}

/// `aero ground plot TLOG -o PNG --json`, which must succeed; its summary.
fn plot_ok(tlog: &std::path::Path, png: &std::path::Path) -> serde_json::Value {
    let out = ground(&[
        "plot",
        tlog.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{out}");
    out.json()
}

#[test]
fn record_then_plot_and_plot_the_daemons_own_tlog() {
    let own = temp_path("daemon").with_extension("tlog");
    let d = Daemon::start(&["--tlog", own.to_str().unwrap()]);
    let tlog = temp_path("ground-record").with_extension("tlog");
    let png = temp_path("ground-plot").with_extension("png");
    let r = ok(&d, &["record", tlog.to_str().unwrap(), "--duration", "3"]);
    // ~50 ATTITUDE + 80 named values + heartbeats and SYS_STATUS a second.
    assert!(r["frames"].as_u64().unwrap() > 200, "{r}");
    let s = d.stop();
    assert_eq!(s["state"], "ARMED", "{s}");

    let p = plot_ok(&tlog, &png);
    assert!(p["attitude_samples"].as_u64().unwrap() > 60, "{p}");
    assert!((2.0..=4.0).contains(&p["seconds"].as_f64().unwrap()), "{p}");
    assert_png(&png);

    let png2 = temp_path("daemon-plot").with_extension("png");
    plot_ok(&own, &png2);
    assert_png(&png2);

    // Not a tlog: an error, not a blank figure.
    let junk = temp_path("junk").with_extension("tlog");
    std::fs::write(&junk, b"definitely not MAVLink").unwrap();
    let out = ground(&["plot", junk.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{out}");
    assert!(out.stderr.contains("no vehicle heartbeat"), "{out}");

    if std::env::var_os("AERO_KEEP_PLOTS").is_none() {
        for f in [&own, &tlog, &png, &png2, &junk] {
            let _ = std::fs::remove_file(f);
        }
    } else {
        eprintln!("plots kept: {} {}", png.display(), png2.display());
    }
}

/// `--connect tcp:` (MAVProxy's spelling) reaches a vehicle's TCP server, and a
/// watch over TCP ends in words when the vehicle stops, with no debug dump.
#[test]
fn tcp_connect_and_a_vehicle_that_closes_the_connection() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free TCP port")
        .port();
    let d = Daemon::start(&["--mavlink", &format!("tcpin:127.0.0.1:{port}")]);
    let tcp = format!("tcp:127.0.0.1:{port}");
    // Until the vehicle's server is up (a refused connect answers at once).
    let end = Instant::now() + std::time::Duration::from_secs(60);
    let out = loop {
        let out = ground(&["get", "CTL_K2", "--connect", &tcp, "--json"]);
        if out.status.success() || Instant::now() > end {
            break out;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert!(out.status.success(), "{out}");
    assert_eq!(value(&out.json()), 7.0);
    let watch = aero_tests::procs::Proc::spawn(
        "aero",
        &["ground", "watch", "--every", "0.2", "--connect", &tcp],
    );
    let patience = std::time::Duration::from_secs(60);
    watch.wait_for("a status line with gains", patience, |out, _| {
        out.contains("k̂pp 0.")
    });
    d.stop();
    let out = watch.wait_ok(patience);
    assert!(
        out.stderr.contains("the vehicle closed the connection"),
        "{}",
        out.stderr
    );
    for bad in ["Kind(", "UnexpectedEof", "link error"] {
        assert!(
            !out.stderr.contains(bad) && !out.stdout.contains(bad),
            "{bad}: {}\n{}",
            out.stdout,
            out.stderr
        );
    }
}
