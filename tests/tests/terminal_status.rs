//! `aero run`'s and `aero ground watch`'s status lines on a real terminal (a pty):
//! at 80 and at 60 columns, and after a resize from 120 to 80, every update fits
//! the width (never the last column, which would wrap) and is redrawn in place
//! (carriage return and erase-line, no newline per update), and from 60 columns
//! it carries the identified gains and the verdict.

use std::process::Command;
use std::time::Duration;

use aero_tests::procs::{command, free_udp_port};
use aero_tests::pty::{PtyChild, Screen, columns, screen};

/// Updates to see before judging (the status line redraws at 5 Hz, watch here at 5 Hz).
const UPDATES: usize = 8;
const PATIENCE: Duration = Duration::from_secs(60);

fn run_cmd(extra: &[&str]) -> Command {
    let mut c = command("aero");
    c.args(["run", "--no-mavlink"]).args(extra);
    c.env("RUST_LOG", "info");
    c
}

/// A vehicle for `watch` to hear (its own output is not on the pty).
fn vehicle(port: u16) -> std::process::Child {
    command("aero")
        .args([
            "run",
            "--quiet",
            "--shared",
            "off",
            "--mavlink",
            &format!("udpout:127.0.0.1:{port}"),
        ])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start aero run")
}

fn watch_cmd(port: u16) -> Command {
    let mut c = command("aero");
    c.args([
        "ground",
        "watch",
        "--every",
        "0.2",
        "--connect",
        &format!("udpin:127.0.0.1:{port}"),
    ]);
    c
}

fn updates_so_far(p: &PtyChild) -> usize {
    screen(&p.output()).updates.len()
}

fn wait_updates(p: &PtyChild, n: usize) {
    let end = std::time::Instant::now() + PATIENCE;
    while updates_so_far(p) < n {
        assert!(
            std::time::Instant::now() < end,
            "fewer than {n} status updates within {PATIENCE:?}:\n{}",
            String::from_utf8_lossy(&p.output())
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn assert_fits(what: &str, s: &Screen, cols: usize, from: usize) {
    let updates = &s.updates[from..];
    assert!(
        updates.len() >= UPDATES - 2,
        "{what}: too few updates: {s:?}"
    );
    for u in updates {
        assert!(
            !u.contains('\n'),
            "{what}: an update ran onto a new line: {u:?}"
        );
        assert!(
            columns(u) < cols,
            "{what}: {} columns on a {cols}-column terminal: {u:?}",
            columns(u)
        );
        assert!(
            u.starts_with("ARMED") || u.starts_with("DISARMED") || u.starts_with("FAILSAFE"),
            "{what}: an update without the state: {u:?}"
        );
    }
    // At 60 columns and wider the identified gains and the verdict are there
    // (by the last update, every stream has been heard).
    let last = updates.last().expect("updates");
    if cols >= 60 {
        assert!(
            last.contains("k̂ 0.") || last.contains("k̂pp 0."),
            "{what}: no identified gains in {last:?}"
        );
        assert!(
            ["learning", "identified", "lost"]
                .iter()
                .any(|v| last.contains(v)),
            "{what}: no identification verdict in {last:?}"
        );
    }
    // A newline per update would have made every update a line: none would be
    // left among the updates (the count above), and none may hold one.
    if std::env::var_os("AERO_SHOW_SCREEN").is_some() {
        eprintln!("{what}:\n{}\n{}", s.lines.join("\n"), s.updates.join("\n"));
    }
}

fn at_width(what: &str, cmd: Command, cols: u16) {
    let p = PtyChild::spawn(cmd, cols);
    wait_updates(&p, UPDATES);
    let s = screen(&p.stop());
    assert_fits(&format!("{what} at {cols}"), &s, usize::from(cols), 0);
}

fn resized(what: &str, cmd: Command) {
    let p = PtyChild::spawn(cmd, 120);
    wait_updates(&p, UPDATES);
    let before = screen(&p.output());
    assert!(
        before.updates.iter().any(|u| columns(u) >= 80),
        "{what}: at 120 columns the line should use more than 80: {before:?}"
    );
    p.resize(80);
    let seen = before.updates.len();
    // One update may have been on its way as the size changed.
    wait_updates(&p, seen + 1 + UPDATES);
    let s = screen(&p.stop());
    assert_fits(&format!("{what} after 120 → 80"), &s, 80, seen + 1);
}

#[test]
fn run_status_fits_80_and_60_columns() {
    at_width("aero run", run_cmd(&[]), 80);
    at_width("aero run", run_cmd(&[]), 60);
}

#[test]
fn run_status_follows_a_resize() {
    resized("aero run", run_cmd(&[]));
}

#[test]
fn run_starts_with_a_banner() {
    let p = PtyChild::spawn(run_cmd(&[]), 100);
    wait_updates(&p, 2);
    let s = screen(&p.stop());
    let text = s.lines.join("\n");
    for want in ["rig link   sim", "MAVLink    off", "parameters ", "Ctrl-C"] {
        assert!(text.contains(want), "{want:?} not in the banner:\n{text}");
    }
}

#[test]
fn watch_fits_80_and_60_columns_and_follows_a_resize() {
    let port = free_udp_port();
    let mut v = vehicle(port);
    at_width("aero ground watch", watch_cmd(port), 80);
    at_width("aero ground watch", watch_cmd(port), 60);
    resized("aero ground watch", watch_cmd(port));
    let _ = v.kill();
    let _ = v.wait();
}
