//! `--realtime` without the privilege: one warning naming the fix, the run goes on,
//! and the JSON summary says it did not take; `--realtime-require` makes it an
//! error. The privilege is taken away with `setpriv` (util-linux, in every Debian
//! base system) and an rtprio limit of 0; without setpriv the tests fail saying so:
//! a test that checked nothing must not pass.

use std::process::{Command, Output};

use aero_tests::procs::{bin, command, config_home};

/// `bin args…` with CAP_SYS_NICE and CAP_IPC_LOCK dropped and no rtprio allowance.
fn unprivileged(name: &str, args: &[&str]) -> Output {
    assert!(
        Command::new("setpriv").arg("--version").output().is_ok(),
        "setpriv (util-linux) is not installed: it takes the privilege away"
    );
    let caps = "-sys_nice,-ipc_lock";
    Command::new("bash")
        .arg("-c")
        .arg(r#"ulimit -r 0 && ulimit -l 64 && exec setpriv --inh-caps "$0" --bounding-set "$0" "$@""#)
        .arg(caps)
        .arg(bin(name))
        .args(args)
        .env("XDG_CONFIG_HOME", config_home())
        .env("NO_COLOR", "1")
        .output()
        .expect("bash")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn best_effort_warns_once_and_runs_on() {
    let args = [
        "run",
        "--realtime",
        "--duration",
        "0.3",
        "--no-mavlink",
        "--quiet",
        "--json",
    ];
    let out = unprivileged("aero", &args);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    assert_eq!(stderr.matches("real-time:").count(), 1, "{stderr}");
    assert!(
        stderr.contains("CAP_SYS_NICE") && stderr.contains("rtprio"),
        "{stderr}"
    );
    let summary: serde_json::Value = stdout
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no JSON summary\n{stdout}\n{stderr}"));
    let rt = &summary["realtime"];
    assert_eq!(rt["requested"], true, "{summary}");
    assert_eq!(rt["applied"], false, "{summary}");
    assert_eq!(rt["memory_locked"], false, "{summary}");
    assert!(rt["priority"].is_null(), "{summary}");
    assert!(summary["samples"].as_u64().unwrap() > 0, "{summary}");
}

#[test]
fn require_is_an_error_on_both_binaries() {
    for (name, args) in [
        (
            "aero",
            &[
                "run",
                "--realtime-require",
                "--duration",
                "0.3",
                "--no-mavlink",
            ][..],
        ),
        ("aero-sim-device", &["--pty", "--realtime-require"][..]),
    ] {
        let out = unprivileged(name, args);
        let stderr = text(&out.stderr);
        assert!(
            !out.status.success(),
            "{name} ran without real-time: {stderr}"
        );
        assert_ne!(out.status.code(), Some(101), "{name} panicked: {stderr}");
        assert!(
            stderr.contains("--realtime-require") && stderr.contains("CAP_SYS_NICE"),
            "{name}: {stderr}"
        );
    }
}

#[test]
fn a_bad_priority_is_refused_by_name() {
    let out = command("aero")
        .args([
            "run",
            "--realtime",
            "--realtime-priority",
            "100",
            "--duration",
            "0.1",
        ])
        .output()
        .expect("aero");
    let stderr = text(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("--realtime-priority"), "{stderr}");
}
