//! `aero replay`: a record of `aero run` against `aero-sim-device` over a real pty,
//! with a parameter edit and a disarm and arm from the ground during the run,
//! replays to every recorded estimate and command bit for bit; replay computes
//! (a copy with its outputs corrupted still replays to the originals, a changed
//! input is named); and the per-axis NIS check tells a mistuned `R`.

use std::path::Path;
use std::time::Duration;

use aero_tests::mav::ground;
use aero_tests::procs::{Proc, free_udp_port, json_f64, scratch};

/// Every column replay compares (aero_controller::record).
fn outputs() -> impl Iterator<Item = &'static str> {
    use aero_controller::record::{COMMAND_COLUMNS, OUTPUT_COLUMNS, STATE_COLUMNS};
    OUTPUT_COLUMNS
        .into_iter()
        .chain(COMMAND_COLUMNS)
        .chain(STATE_COLUMNS)
}

/// The record's lines as cells (the recorder never quotes: no cell has a comma).
fn cells(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect()
}

fn write_cells(path: &Path, lines: &[Vec<String>]) {
    let text: String = lines.iter().map(|l| l.join(",") + "\n").collect();
    std::fs::write(path, text).unwrap();
}

/// A copy of `record` (and its sidecar) at `to`, its lines changed by `edit`.
fn copy_with(record: &Path, to: &Path, edit: impl Fn(&[String], &mut Vec<Vec<String>>)) {
    let mut lines = cells(record);
    let header = lines[0].clone();
    edit(&header, &mut lines);
    write_cells(to, &lines);
    let meta = |p: &Path| {
        p.with_file_name(format!(
            "{}.meta.toml",
            p.file_name().unwrap().to_str().unwrap()
        ))
    };
    std::fs::copy(meta(record), meta(to)).unwrap();
}

fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

fn replay(args: &[&str]) -> (bool, serde_json::Value, String) {
    let mut all = vec!["replay", "--json"];
    all.extend_from_slice(args);
    let out = Proc::spawn("aero", &all).wait(Duration::from_secs(120));
    let v = serde_json::from_str(out.stdout.lines().last().unwrap_or("")).unwrap_or_else(|e| {
        panic!(
            "no JSON from aero replay ({e}): {}\n{}",
            out.stdout, out.stderr
        )
    });
    (out.success, v, out.stderr)
}

#[test]
fn a_run_with_ground_edits_replays_bit_for_bit_and_replay_computes() {
    let dir = scratch("replay");
    let device = Proc::spawn("aero-sim-device", &["--pty"]);
    let pty = device.first_line(Duration::from_secs(20));
    let port = free_udp_port();
    let record = dir.join("r.csv");
    let daemon = Proc::spawn(
        "aero",
        &[
            "run",
            "--link",
            &format!("serial:{pty}"),
            "--arm",
            "--quiet",
            "--json",
            "--shared",
            "off",
            "--no-save",
            "--mavlink",
            &format!("udpin:127.0.0.1:{port}"),
            "--duration",
            "14",
            "--record",
            record.to_str().unwrap(),
        ],
    );
    daemon.wait_transition("ARMED", Duration::from_secs(30));
    let gcs = format!("udpout:127.0.0.1:{port}");
    for args in [
        &["set", "EKF_Q_KPP", "2.5"][..],
        &["set", "REF_P_AMP", "0.15"],
        &["disarm"],
        &["arm"],
    ] {
        let mut all = vec!["--connect", gcs.as_str()];
        all.extend_from_slice(args);
        let out = ground(&all);
        assert!(out.status.success(), "aero ground {args:?}: {out}");
    }
    let run = daemon.wait_ok(Duration::from_secs(120));
    let summary = run.json();
    assert_eq!(summary["records_dropped"], 0, "{summary}");
    assert!(
        json_f64(&summary, "records_written") >= 14_000.0,
        "{summary}"
    );
    let _ = device.terminate(Duration::from_secs(10));

    // As recorded: every value, bit for bit.
    let (ok, v, stderr) = replay(&[record.to_str().unwrap()]);
    assert!(ok, "{v}\n{stderr}");
    assert_eq!(v["identical"], true, "{v}");
    assert_eq!(v["samples"], summary["records_written"], "{v}");
    let kinds: Vec<String> = std::fs::read_to_string(dir.join("r.csv.meta.toml"))
        .unwrap()
        .lines()
        .filter_map(|l| {
            l.strip_prefix("kind = ")
                .map(|k| k.trim_matches('"').to_owned())
        })
        .collect();
    for kind in ["device_info", "param", "disarm", "arm"] {
        assert!(
            kinds.iter().any(|k| k == kind),
            "no {kind} event in {kinds:?}"
        );
    }
    // The events are applied, not ignored: with the ground's gain-noise edit
    // made to the other gain's, the estimates differ.
    let unedited = dir.join("unedited.csv");
    copy_with(&record, &unedited, |_, _| {});
    let meta = dir.join("unedited.csv.meta.toml");
    let text = std::fs::read_to_string(&meta).unwrap();
    assert!(text.contains("name = \"EKF_Q_KPP\""), "{text}");
    std::fs::write(
        &meta,
        text.replace("name = \"EKF_Q_KPP\"", "name = \"EKF_Q_KYY\""),
    )
    .unwrap();
    let (ok, v, _) = replay(&[unedited.to_str().unwrap()]);
    assert!(!ok && v["identical"] == false, "{v}");
    // A name the daemon never records (no such parameter) is an edited sidecar.
    std::fs::write(
        &meta,
        text.replace("name = \"EKF_Q_KPP\"", "name = \"NO_SUCH\""),
    )
    .unwrap();
    let out =
        Proc::spawn("aero", &["replay", unedited.to_str().unwrap()]).wait(Duration::from_secs(60));
    assert!(
        !out.success && out.stderr.contains("\"NO_SUCH\" is not a parameter"),
        "{}",
        out.stderr
    );

    // Every output corrupted: the replay's outputs are still the original ones.
    let bad = dir.join("corrupt.csv");
    copy_with(&record, &bad, |h, lines| {
        let cols: Vec<usize> = outputs().map(|c| col(h, c)).collect();
        for l in lines.iter_mut().skip(1) {
            for &c in &cols {
                l[c] = if h[c] == "state" || h[c] == "id_state" {
                    "X".into()
                } else {
                    "7".into()
                };
            }
        }
    });
    let out_dir = dir.join("out");
    let (ok, v, _) = replay(&[bad.to_str().unwrap(), "--out", out_dir.to_str().unwrap()]);
    assert!(!ok, "a corrupted record must not pass as identical: {v}");
    assert_eq!(v["first_difference"]["sample"], 1, "{v}");
    let original = cells(&record);
    let replayed = cells(&out_dir.join("replay.csv"));
    assert_eq!(replayed.len(), original.len());
    let (oh, rh) = (&original[0], &replayed[0]);
    for name in [
        "theta_hat",
        "psi_dot_hat",
        "kpp_hat",
        "kyy_hat",
        "vp",
        "vy",
        "nis",
    ] {
        let (o, r) = (col(oh, name), col(rh, &format!("{name}_replay")));
        for (a, b) in original.iter().zip(&replayed).skip(1) {
            assert_eq!(
                a[o].parse::<f64>().unwrap().to_bits(),
                b[r].parse::<f64>().unwrap().to_bits(),
                "{name} at sample {}",
                b[0]
            );
        }
    }

    // One input changed: named at its sample and column.
    let changed = dir.join("changed.csv");
    copy_with(&record, &changed, |h, lines| {
        let c = col(h, "pitch_counts");
        let n: i64 = lines[5000][c].parse().unwrap();
        lines[5000][c] = (n + 40).to_string();
    });
    let (ok, v, _) = replay(&[changed.to_str().unwrap()]);
    assert!(!ok, "{v}");
    let sample: u64 = cells(&record)[5000][col(&cells(&record)[0], "sample")]
        .parse()
        .unwrap();
    assert_eq!(v["first_difference"]["sample"], sample, "{v}");
    assert_eq!(v["first_difference"]["column"], "theta", "{v}");

    // A gap (a dropped row) and a cut last line are refused by name.
    let gap = dir.join("gap.csv");
    copy_with(&record, &gap, |_, lines| {
        lines.remove(700);
    });
    let out = Proc::spawn("aero", &["replay", gap.to_str().unwrap()]).wait(Duration::from_secs(60));
    assert!(
        !out.success && out.stderr.contains("are missing"),
        "{}",
        out.stderr
    );
    let cut = dir.join("cut.csv");
    copy_with(&record, &cut, |_, _| {});
    let text = std::fs::read_to_string(&cut).unwrap();
    std::fs::write(&cut, &text[..text.len() - 9]).unwrap();
    let out = Proc::spawn("aero", &["replay", cut.to_str().unwrap()]).wait(Duration::from_secs(60));
    assert!(
        !out.success && out.stderr.contains("last line is cut"),
        "{}",
        out.stderr
    );
}

/// A filter whose `R` matches the rig's noise (0.01 rad) is within its χ²
/// bounds; `R` ×100 falls below them, ×0.01 above, on each axis.
#[test]
fn the_nis_check_tells_r_too_large_from_too_small() {
    let dir = scratch("replay-nis");
    let cfg = dir.join("tuned.toml");
    std::fs::write(
        &cfg,
        "[rig.effects]\nangle_noise_std = 0.01\n\
         [ekf]\nr_diag = [1.0e-4, 1.0e-4]\nq_diag = [0.0, 1.0e-5, 0.0, 1.0e-5, 1.0e-12, 1.0e-12]\n",
    )
    .unwrap();
    let record = dir.join("n.csv");
    let run = Proc::spawn(
        "aero",
        &[
            "run",
            "--quiet",
            "--json",
            "--shared",
            "off",
            "--no-mavlink",
            "--no-save",
            "--config",
            cfg.to_str().unwrap(),
            "--duration",
            "8",
            "--record",
            record.to_str().unwrap(),
        ],
    )
    .wait_ok(Duration::from_secs(120));
    assert_eq!(run.json()["records_dropped"], 0);
    let verdicts = |r: f64| {
        let over = dir.join(format!("r{r}.toml"));
        std::fs::write(&over, format!("[ekf]\nr_diag = [{r:e}, {r:e}]\n")).unwrap();
        let (ok, v, err) = replay(&[record.to_str().unwrap(), "--config", over.to_str().unwrap()]);
        assert!(ok, "{v}\n{err}");
        let axis = |a: &str| {
            let c = &v[a];
            let (m, lo, hi) = (
                json_f64(c, "mean_nis"),
                c["bounds"][0].as_f64().unwrap(),
                c["bounds"][1].as_f64().unwrap(),
            );
            if m < lo {
                "below"
            } else if m > hi {
                "above"
            } else {
                "within"
            }
        };
        (axis("pitch"), axis("yaw"))
    };
    assert_eq!(verdicts(1.0e-2), ("below", "below"));
    assert_eq!(verdicts(1.0e-6), ("above", "above"));
}

/// `aero sim --out`'s CSV is a record too: a run with dropped and corrupted
/// frames and a device reboot replays bit for bit (both handshakes are events),
/// a changed input is named, and another config runs open loop.
#[test]
fn a_sim_run_with_faults_and_a_reboot_replays_bit_for_bit() {
    let dir = scratch("replay-sim");
    let faults = dir.join("faults.toml");
    std::fs::write(
        &faults,
        "[rig.faults]\ndrop_rx = 0.05\ndrop_tx = 0.05\ncorrupt = 0.02\nreboot_at_s = 2.0\n",
    )
    .unwrap();
    let out = dir.join("out");
    Proc::spawn(
        "aero",
        &[
            "sim",
            "--case",
            "3",
            "--duration",
            "4",
            "--config",
            faults.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    )
    .wait_ok(Duration::from_secs(120));
    let record = out.join("case3.csv");
    let (ok, v, stderr) = replay(&[record.to_str().unwrap()]);
    assert!(ok, "{v}\n{stderr}");
    assert_eq!(v["identical"], true, "{v}");
    assert_eq!(
        v["events"], 2,
        "the handshake and the one after the reboot: {v}"
    );
    let lines = cells(&record);
    assert_eq!(v["samples"], lines.len() - 1, "{v}");

    let changed = dir.join("changed.csv");
    copy_with(&record, &changed, |h, lines| {
        let c = col(h, "yaw_counts");
        let n: i64 = lines[3000][c].parse().unwrap();
        lines[3000][c] = (n + 100).to_string();
    });
    let (ok, v, _) = replay(&[changed.to_str().unwrap()]);
    assert!(!ok, "{v}");
    let sample: u64 = lines[3000][col(&lines[0], "sample")].parse().unwrap();
    assert_eq!(v["first_difference"]["sample"], sample, "{v}");
    assert_eq!(v["first_difference"]["column"], "psi", "{v}");

    let over = dir.join("r.toml");
    std::fs::write(&over, "[ekf]\nr_diag = [1.0e-4, 1.0e-4]\n").unwrap();
    let (ok, v, stderr) = replay(&[record.to_str().unwrap(), "--config", over.to_str().unwrap()]);
    assert!(ok, "{v}\n{stderr}");
    assert_eq!(v["mode"], "open_loop", "{v}");

    // Cut at a line boundary: its rows are fewer than the sidecar's [end] says.
    let refused = |name: &str, edit: &dyn Fn(&mut Vec<Vec<String>>), want: &str| {
        let p = dir.join(name);
        copy_with(&record, &p, |_, lines| edit(lines));
        let out =
            Proc::spawn("aero", &["replay", p.to_str().unwrap()]).wait(Duration::from_secs(60));
        assert!(
            !out.success && out.stderr.contains(want),
            "{name}: {}",
            out.stderr
        );
    };
    let rows = lines.len() - 1;
    refused(
        "short.csv",
        &|l| l.truncate(1001),
        &format!("holds 1000 rows where its sidecar's [end] says {rows}"),
    );
    refused("header-only.csv", &|l| l.truncate(1), "nothing to replay");

    // A FIFO in the record's place is refused, not waited on.
    let fifo = dir.join("fifo.csv");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if made.is_ok_and(|s| s.success()) {
        std::fs::copy(
            out.join("case3.csv.meta.toml"),
            dir.join("fifo.csv.meta.toml"),
        )
        .unwrap();
        let o =
            Proc::spawn("aero", &["replay", fifo.to_str().unwrap()]).wait(Duration::from_secs(60));
        assert!(!o.success && o.stderr.contains("a FIFO"), "{}", o.stderr);
        let o = Proc::spawn("aero", &["identify", fifo.to_str().unwrap()])
            .wait(Duration::from_secs(60));
        assert!(!o.success && o.stderr.contains("a FIFO"), "{}", o.stderr);
    }
}
