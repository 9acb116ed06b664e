//! Every failing invocation the newcomer's report lists (a port in use, the two
//! serial grammars, `udp:` for MAVLink, signing files, config errors, `--duration
//! 0`, a range, a missing serial device) fails with one error line: what failed,
//! its cause once, the key or flag to change, and no Rust debug form or colour.

use std::net::UdpSocket;
use std::path::Path;
use std::time::Duration;

use aero_tests::mav::{Output, run_with_timeout};
use aero_tests::procs::{command, scratch};

/// Text a user must never see in an error: Rust's debug forms and colours.
const DEBUG_FORMS: &[&str] = &[
    "Os {",
    "Custom {",
    "kind:",
    "UdpIn(",
    "UdpOut(",
    "TcpIn(",
    "Some(",
    "None",
    "\x1b[",
    "panicked",
    "1.600000023841858",
];

fn aero(args: &[&str]) -> Output {
    run_with_timeout(
        command("aero")
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(std::process::Stdio::null()),
        Duration::from_secs(60),
    )
}

/// The error line (`aero: …`), checked against the house style; `wants` are
/// what it must say (the cause, the key or flag, the right form).
fn check(what: &str, out: &Output, wants: &[&str]) {
    assert!(!out.status.success(), "{what}: should have failed: {out}");
    let err = out.stderr.trim_end();
    let line = err
        .lines()
        .find(|l| l.starts_with("aero: "))
        .unwrap_or_else(|| panic!("{what}: no `aero: ` error line:\n{err}"));
    for bad in DEBUG_FORMS {
        assert!(!err.contains(bad), "{what}: {bad:?} in:\n{err}");
    }
    assert!(
        !out.stderr.contains("\n\n"),
        "{what}: a blank line in:\n{err}"
    );
    // The cause once: no part of the `a: b: c` chain is said twice.
    let parts: Vec<&str> = line.split(": ").map(str::trim).collect();
    for (i, p) in parts.iter().enumerate() {
        assert!(
            p.len() < 8 || !parts[i + 1..].contains(p),
            "{what}: `{p}` said twice in:\n{line}"
        );
    }
    assert!(
        line.matches("(os error").count() <= 1,
        "{what}: the OS error twice:\n{line}"
    );
    for w in wants {
        assert!(line.contains(w), "{what}: {w:?} not in:\n{line}");
    }
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

#[test]
fn every_listed_failure_says_its_cause_once_without_debug_forms() {
    let dir = scratch("error-messages");
    let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let busy = format!("udpin:127.0.0.1:{port}");

    // Item 2: a second listener on a ground station's port.
    check(
        "ground on a port in use",
        &aero(&["ground", "params", "--connect", &busy, "--timeout", "2"]),
        &["port is in use", "tcpout:127.0.0.1:5760"],
    );
    // Item 6: the two serial grammars, and MAVLink's `udp:`.
    check(
        "MAVLink's serial form for the rig link",
        &aero(&["run", "--link", "serial:/dev/pts/3:921600"]),
        &["serial:/dev/pts/3?baud=921600", "link.uri"],
    );
    check(
        "the rig link's serial form for MAVLink",
        &aero(&["run", "--mavlink", "serial:/dev/ttyUSB0?baud=57600"]),
        &["serial:/dev/ttyUSB0:57600"],
    );
    check(
        "udp: for MAVLink",
        &aero(&["run", "--mavlink", "udp:127.0.0.1:14550"]),
        &[
            "udpin:127.0.0.1:14550",
            "udpout:127.0.0.1:14550",
            "listens",
            "sends",
        ],
    );
    check(
        "udp: for the ground",
        &aero(&["ground", "params", "--connect", "udp:127.0.0.1:14550"]),
        &["udpin:127.0.0.1:14550", "udpout:127.0.0.1:14550"],
    );
    // Item 8: the port in use, signing files, config errors, flags, ranges.
    check(
        "MAVLink endpoint in use",
        &aero(&["run", "--mavlink", &busy, "--shared", "off"]),
        &[&busy, "Address already in use"],
    );
    let short_key = write(&dir, "short.key", "abcde");
    check(
        "a short signing key",
        &aero(&["run", "--signing-key", &short_key]),
        &["signing key file", "64 hex digits", "5 characters"],
    );
    let missing = dir.join("missing.pass").display().to_string();
    check(
        "a missing passphrase file",
        &aero(&["run", "--signing-passphrase-file", &missing]),
        &["passphrase file", "No such file"],
    );
    let bad = write(&dir, "bad.toml", "[controller]\nk9 = 1.0\n");
    check(
        "aero run, unknown key",
        &aero(&["run", "--config", &bad]),
        &["k9", "controller"],
    );
    check(
        "aero sim, unknown key",
        &aero(&["sim", "--case", "1", "--config", &bad]),
        &["k9", "controller"],
    );
    check(
        "aero sim --duration 0",
        &aero(&["sim", "--case", "1", "--duration", "0"]),
        &["--duration"],
    );
    check(
        "aero run --duration 0",
        &aero(&["run", "--duration", "0"]),
        &["--duration"],
    );
    check(
        "a range",
        &aero(&[
            "run",
            "--reference",
            "pitch = { shape = \"sine\", amplitude = 0.1, offset = 5.0, frequency_hz = 0.2 }",
        ]),
        &["[-1.6, 1.6]"],
    );
    check(
        "a serial device that is not there",
        &aero(&[
            "run",
            "--link",
            &format!("serial:{}?baud=921600", dir.join("ttyNONE").display()),
            "--link-timeout",
            "1",
            "--no-mavlink",
        ]),
        &["No such file or directory", "--link-timeout"],
    );
    check(
        "a reference axis that is not a shape table",
        &aero(&["run", "--reference", "pitch = 3"]),
        &["shape table", "constant", "sine"],
    );
    let tlog = dir.join("no-such-dir").join("t.tlog").display().to_string();
    check(
        "--tlog in a directory that is not there",
        &aero(&["run", "--tlog", &tlog, "--duration", "1", "--no-save"]),
        &[&tlog, "No such file or directory"],
    );
    let out = aero(&["run", "--tlog", &tlog, "--no-mavlink"]);
    assert!(
        !out.status.success() && out.stderr.contains("--no-mavlink"),
        "--tlog with --no-mavlink writes nothing: {out}"
    );
    // aero-sim-device names the table the wrong key is in.
    let nested = write(&dir, "effects.toml", "[rig.effects]\nmotor_lag = 0.01\n");
    let out = run_with_timeout(
        command("aero-sim-device").args(["--config", &nested]),
        Duration::from_secs(30),
    );
    assert!(!out.status.success(), "{out}");
    assert!(
        out.stderr
            .contains("in [rig.effects]: unknown field `motor_lag`"),
        "{out}"
    );
    assert!(!out.stderr.contains("\x1b["), "{out}");
    drop(taken);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A file named by mistake that never ends (`/dev/zero`), or a FIFO whose open
/// would wait for a writer, is refused at once by every flag that reads a file,
/// not read until memory runs out or waited on for ever.
#[test]
fn a_device_or_a_fifo_is_refused_by_every_file_flag() {
    let dir = std::env::temp_dir().join(format!("aero-fifo-flags-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let fifo = dir.join("fifo");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    let mut files = vec![("a device", "/dev/zero".to_owned())];
    if made.is_ok_and(|s| s.success()) {
        files.push(("a FIFO", fifo.display().to_string()));
    }
    let record = dir.join("r.csv");
    std::fs::write(&record, "t,theta,psi,vp,vy\n0,0,0,0,0\n").unwrap();
    let r = record.to_str().unwrap();
    for (kind, f) in &files {
        let f = f.as_str();
        for (what, args) in [
            ("run --config", vec!["run", "--config", f]),
            ("sim --config", vec!["sim", "--case", "1", "--config", f]),
            (
                "sweep --spread",
                vec!["sweep", "--runs", "2", "--spread", f],
            ),
            (
                "run --signing-key",
                vec!["run", "--signing-key", f, "--no-save"],
            ),
            (
                "run --signing-passphrase-file",
                vec!["run", "--signing-passphrase-file", f, "--no-save"],
            ),
            ("identify --config", vec!["identify", r, "--config", f]),
            // `replay` wants the sidecar first; tests/tests/replay.rs gives a FIFO one.
            ("identify RECORD", vec!["identify", f]),
        ] {
            check(what, &aero(&args), &[kind, "not a regular file", f]);
        }
        let out = run_with_timeout(
            command("aero-sim-device").args(["--config", f]),
            Duration::from_secs(30),
        );
        assert!(
            !out.status.success() && out.stderr.contains("not a regular file"),
            "{out}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--shared` with MAVLink off is said, not dropped.
#[test]
fn an_explicit_shared_endpoint_with_mavlink_off_is_refused() {
    let dir = std::env::temp_dir().join(format!("aero-shared-off-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = write(&dir, "off.toml", "[mavlink]\nendpoints = []\n");
    let out = aero(&[
        "run",
        "--config",
        &cfg,
        "--no-save",
        "--shared",
        "127.0.0.1:5999",
    ]);
    check(
        "--shared with endpoints = []",
        &out,
        &["--shared", "mavlink.endpoints = []"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}
