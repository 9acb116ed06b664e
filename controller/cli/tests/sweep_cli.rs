//! `aero sweep` as a user runs it: deterministic for a seed whatever `--jobs`, a run
//! replayed alone gives its numbers, bad spread files are named, Ctrl-C reports.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

use aero_test_support::cli::{ok, tmp_dir};

/// A scheduler's task variables would make a sweep a shard: cleared.
const SCHEDULER_VARS: [&str; 3] = ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX", "HQ_TASK_ID"];

fn aero_command() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_aero"));
    for v in SCHEDULER_VARS {
        c.env_remove(v);
    }
    c
}

fn aero(args: &[&str]) -> Output {
    aero_command().args(args).output().expect("aero runs")
}

/// `aero args` started, its stdout and stderr piped to this test.
fn spawn_aero(args: &[&str]) -> Child {
    aero_command()
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn tmp(name: &str) -> PathBuf {
    tmp_dir("sweep-cli", name)
}

/// Six 4 s runs with `seed` on `jobs` threads into `dir`; returns its runs.csv.
fn sweep_to(dir: &Path, seed: &str, jobs: &str) -> Vec<u8> {
    let d = dir.to_str().unwrap();
    ok(&aero(&[
        "sweep",
        "--runs",
        "6",
        "--duration",
        "4",
        "--seed",
        seed,
        "--jobs",
        jobs,
        "--json",
        "--out",
        d,
    ]));
    std::fs::read(dir.join("runs.csv")).unwrap()
}

#[test]
fn the_same_seed_gives_the_same_runs_whatever_the_jobs() {
    let base = tmp("det");
    let one = sweep_to(&base.join("a"), "5", "1");
    let two = sweep_to(&base.join("b"), "5", "2");
    let again = sweep_to(&base.join("c"), "5", "2");
    assert_eq!(String::from_utf8_lossy(&one).lines().count(), 7);
    assert_eq!(one, two, "--jobs 1 and --jobs 2 differ");
    assert_eq!(two, again, "two sweeps with one seed differ");
    assert!(base.join("a/sweep.png").exists());
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(base.join("a/summary.json")).unwrap()).unwrap();
    for key in [
        "runs",
        "failed",
        "rejected_plants",
        "gain_error_p50",
        "gain_error_p95",
        "gain_error_max",
        "settle_s_p50",
        "settle_s_p95",
        "settle_s_max",
        "rms_pitch_p95",
        "rms_yaw_p95",
        "wall_s",
        "monitor_precision",
    ] {
        assert!(summary.get(key).is_some(), "summary.json lacks {key}");
    }
    assert_eq!(summary["runs"], 6);
    // Another seed is another sweep.
    assert_ne!(one, sweep_to(&base.join("d"), "6", "2"));
}

#[test]
fn a_run_replayed_alone_from_its_toml_gives_its_numbers() {
    let dir = tmp("replay");
    let d = dir.to_str().unwrap();
    let common = ["--runs", "4", "--duration", "5", "--seed", "9"];
    let mut args = vec!["sweep"];
    args.extend(common);
    args.extend(["--json", "--out", d]);
    ok(&aero(&args));
    let mut args = vec!["sweep"];
    args.extend(common);
    args.extend(["--print-run", "2"]);
    let toml = ok(&aero(&args)).stdout.clone();
    let file = dir.join("run2.toml");
    std::fs::write(&file, &toml).unwrap();
    let sim = ok(&aero(&[
        "sim",
        "--case",
        "2",
        "--config",
        file.to_str().unwrap(),
        "--json",
    ]))
    .stdout
    .clone();
    let sim = String::from_utf8(sim).unwrap();
    // serde_json's default float parser may be an ulp off: read the numbers as
    // printed, with Rust's exact parser.
    let json_number = |key: &str| -> f64 {
        let at = sim.find(&format!("\"{key}\":")).unwrap() + key.len() + 3;
        let end = sim[at..].find([',', '}']).unwrap();
        sim[at..at + end].parse().unwrap()
    };

    let mut csv = csv::Reader::from_path(dir.join("runs.csv")).unwrap();
    let headers = csv.headers().unwrap().clone();
    let row = csv
        .records()
        .map(Result::unwrap)
        .find(|r| &r[0] == "2")
        .unwrap();
    let col = |name: &str| -> f64 {
        let i = headers.iter().position(|h| h == name).unwrap();
        row[i].parse().unwrap()
    };
    for (csv_name, sim_name) in [
        ("kpp_final", "kpp_final"),
        ("kyy_final", "kyy_final"),
        ("rms_pitch_rad", "rms_pitch_rad"),
        ("rms_yaw_rad", "rms_yaw_rad"),
        ("k_pp", "kpp_true"),
        ("k_yy", "kyy_true"),
    ] {
        assert_eq!(
            col(csv_name),
            json_number(sim_name),
            "{csv_name} differs between the sweep and its replay"
        );
    }
    let seed = sim.find("\"seed\":").unwrap() + 7;
    assert!(
        sim[seed..].starts_with(&row[1]),
        "the replay's seed differs"
    );
}

#[test]
fn spread_file_errors_name_the_key_and_the_file() {
    let dir = tmp("spread");
    for (text, needle) in [
        ("[spread.truth]\nkpp = [0.5, 2.0]\n", "kpp"),
        ("[spread.truth]\nk_pp = [2.0, 0.5]\n", "spread.truth.k_pp"),
        (
            "[spread.effects]\nquantize = 2.0\n",
            "spread.effects.quantize",
        ),
        ("[spread.model]\nknown = [\"ip\"]\n", "ip"),
    ] {
        let file = dir.join("spread.toml");
        std::fs::write(&file, text).unwrap();
        let out = aero(&["sweep", "--runs", "2", "--spread", file.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{text} was accepted");
        assert!(err.contains(needle), "{text}: {err}");
        assert!(err.contains("spread.toml"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn ctrl_c_stops_between_runs_and_reports_what_finished() {
    let mut child = spawn_aero(&[
        "sweep",
        "--runs",
        "100000",
        "--duration",
        "2",
        "--jobs",
        "1",
        "--json",
    ]);
    // The start line is logged once the Ctrl-C handler is in place.
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    while stderr.read_line(&mut line).unwrap() > 0 && !line.contains("runs on") {
        line.clear();
    }
    assert!(line.contains("runs on"), "no start line");
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    assert!(!out.status.success(), "an interrupted sweep exits non-zero");
    assert!(rest.contains("interrupted"), "{rest}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the summary");
    let (runs, cancelled) = (
        v["runs"].as_u64().unwrap(),
        v["cancelled"].as_u64().unwrap(),
    );
    assert!(cancelled > 0, "{v}");
    assert_eq!(runs + cancelled, 100_000, "{v}");
}

#[test]
fn a_huge_run_count_and_job_count_start_without_allocating_for_them() {
    // Nothing is sized by --runs before a run finishes, and --jobs is clamped
    // (once a capacity-overflow panic and 100 000 threads).
    let mut child = spawn_aero(&[
        "sweep",
        "--runs",
        "18446744073709551615",
        "--duration",
        "1",
        "--jobs",
        "100000",
        "--json",
    ]);
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut seen = String::new();
    let mut line = String::new();
    while stderr.read_line(&mut line).unwrap() > 0 {
        seen.push_str(&line);
        if line.contains("runs on") {
            break;
        }
        line.clear();
    }
    assert!(line.contains("runs on"), "no start line: {seen}");
    assert!(
        seen.contains("--jobs 100000:") && seen.contains("cores this process may use"),
        "{seen}"
    );
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    assert!(!rest.contains("panicked"), "{rest}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the summary");
    let (runs, cancelled) = (
        v["runs"].as_u64().unwrap(),
        v["cancelled"].as_u64().unwrap(),
    );
    assert_eq!(runs.checked_add(cancelled), Some(u64::MAX), "{v}");
}
