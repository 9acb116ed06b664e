//! `aero rig check --pulse` on every link: against `aero-sim-device` over a pty (our
//! protocol) and over `spi-sim:` (the Quanser panel), the verdict says which way each
//! axis moved and whether the motor→axis mapping is right — and names the fix when
//! the host's `[link.quanser] pitch_motor` has the motors the wrong way round.
//!
//! The panel and the device run on their host's elapsed time, so the motion does not
//! depend on how fast the check steps; a loaded machine only gives it fewer readings.

use std::path::Path;
use std::time::Duration;

use aero_tests::procs::{Exited, Proc, scratch};

/// `aero rig check --pulse --yes` on `link`, with `extra` flags, started.
fn start_check(link: &str, extra: &[&str]) -> Proc {
    let mut args = vec![
        "rig",
        "check",
        "--link",
        link,
        "--duration",
        "0.3",
        "--pulse",
        "--yes",
    ];
    args.extend_from_slice(extra);
    Proc::spawn("aero", &args)
}

/// [`start_check`], run to an exit that must be a success.
fn check(link: &str, extra: &[&str]) -> Exited {
    start_check(link, extra).wait_ok(Duration::from_secs(60))
}

/// The verdict line of the pulse on `axis` (`pitch`, `yaw`), or the `mapping:` line.
fn verdict<'a>(out: &'a Exited, axis: &str) -> &'a str {
    let prefix = if axis.ends_with(':') {
        axis.to_string()
    } else {
        format!("{axis} at ")
    };
    out.stdout
        .lines()
        .find(|l| l.starts_with(&prefix))
        .unwrap_or_else(|| panic!("no {axis} verdict\n{}", out.stdout))
}

/// Both pulses OK and the mapping as configured.
fn assert_as_configured(out: &Exited) {
    for axis in ["pitch", "yaw"] {
        let line = verdict(out, axis);
        assert!(
            line.ends_with(&format!("→ OK: {axis} moves the way the volts say")),
            "{line}"
        );
    }
    assert!(
        verdict(out, "mapping:").starts_with("mapping: as configured"),
        "{}",
        out.stdout
    );
}

/// The panel stops cleanly, its last transaction amplifiers off.
fn assert_left_off(panel: Proc) {
    let p = panel.terminate(Duration::from_secs(20));
    assert!(p.success, "{}", p.stderr);
    assert!(
        p.stdout.contains("\"last_amplifiers_off\":true"),
        "{}",
        p.stdout
    );
}

fn spi_panel(dir: &Path) -> (Proc, String) {
    let sock = dir.join("spi");
    let p = Proc::spawn(
        "aero-sim-device",
        &[
            "--spi-sim",
            sock.to_str().unwrap(),
            "--seed",
            "3",
            "--spi-realtime",
            "30",
        ],
    );
    let uri = p.first_line(Duration::from_secs(20));
    assert!(uri.starts_with("spi-sim:"), "{uri}");
    (p, uri)
}

#[test]
fn over_a_pty_each_axis_moves_its_own_way_both_signs() {
    for volts in ["2", "-2"] {
        // A fresh rig for each, at rest as the docs ask (not still swinging).
        // A watchdog longer than this machine's stalls: a pulse it cut is not judged
        // (the next test), and this one is about the verdicts.
        let device = Proc::spawn(
            "aero-sim-device",
            &["--pty", "--seed", "3", "--watchdog-ms", "2000"],
        );
        let pty = device.first_line(Duration::from_secs(20));
        let out = check(&format!("serial:{pty}"), &["--volts", volts]);
        drop(device.terminate(Duration::from_secs(20)));
        assert!(out.stdout.contains("device "), "{}", out.stdout);
        let sign = if volts.starts_with('-') { "−" } else { "+" };
        assert_as_configured(&out);
        for axis in ["pitch", "yaw"] {
            let line = verdict(&out, axis);
            assert!(line.contains(&format!("{axis} moved {sign}, ")), "{line}");
        }
        assert!(
            out.stdout
                .contains("mapping and signs as the controller expects"),
            "{}",
            out.stdout
        );
    }
}

#[test]
fn a_pulse_the_device_cut_is_not_judged() {
    // A device that loses 98 % of the commands it is sent: 20 lost in a row trip
    // its 20 ms watchdog many times a second.
    let device = Proc::spawn(
        "aero-sim-device",
        &[
            "--pty",
            "--seed",
            "3",
            "--watchdog-ms",
            "20",
            "--drop-rx",
            "0.98",
        ],
    );
    let pty = device.first_line(Duration::from_secs(20));
    let out =
        start_check(&format!("serial:{pty}"), &["--seconds", "1"]).wait(Duration::from_secs(60));
    drop(device.terminate(Duration::from_secs(20)));
    assert!(!out.success, "{}", out.stdout);
    assert!(
        out.stderr.contains("the device stopped the pulse")
            && out.stderr.contains("watchdog tripped")
            && out.stderr.contains("--watchdog-ms"),
        "{}",
        out.stderr
    );
    assert!(!out.stdout.contains("mapping:"), "{}", out.stdout);
}

#[test]
fn over_spi_swapped_motors_are_named_with_the_fix() {
    // Each command moves both axes (the Aero's cross-coupling is strong: in the
    // simulated truth the cross gains are 83 % of the direct ones), so the swap shows
    // in the two pulses together, and on a loaded machine the two products can come
    // out too close to call. "cannot tell" is then an honest answer; "as configured"
    // never is. Up to three fresh panels, one of which must say "swapped".
    let mut said = Vec::new();
    let mut last = None;
    for attempt in 0..3 {
        let dir = scratch(&format!("rig-check-swapped-{attempt}"));
        let (panel, uri) = spi_panel(&dir);
        // The panel drives pitch with motor 0 (the first Aero); the host says motor 1.
        let host = dir.join("host.toml");
        std::fs::write(&host, "[link.quanser]\npitch_motor = 1\n").unwrap();
        let out = check(&uri, &["--config", host.to_str().unwrap(), "--volts", "3"]);
        let mapping = verdict(&out, "mapping:").to_string();
        assert!(
            !mapping.starts_with("mapping: as configured"),
            "swapped motors passed as configured\n{}",
            out.stdout
        );
        assert!(
            out.stdout.contains("fix the mapping before arming"),
            "{}",
            out.stdout
        );
        said.push(mapping.clone());
        last = Some(panel);
        if mapping.starts_with("mapping: the motor→axis mapping is swapped") {
            assert!(
                mapping.ends_with("set link.quanser.pitch_motor = 0"),
                "{mapping}"
            );
            break;
        }
    }
    assert!(
        said.last()
            .is_some_and(|m| m.contains("mapping is swapped")),
        "{said:#?}"
    );
    let panel = last.unwrap();
    assert_left_off(panel);
    // As configured, a panel at rest is right.
    let dir = scratch("rig-check-as-configured");
    let (panel, uri) = spi_panel(&dir);
    let out = check(&uri, &["--volts", "3"]);
    assert_as_configured(&out);
    assert_left_off(panel);
}
