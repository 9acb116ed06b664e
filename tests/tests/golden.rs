//! Stored outputs: what the project printed before a change, compared byte for byte.
//!
//! `aero sim --case 1|2|3 --json`, `case2.csv` (its SHA-256, and every 1000th line so
//! that a difference can be located), `aero sweep --runs 40 --duration 5 --seed 3`'s
//! `runs.csv`, and the header of `aero run --record`. A change that alters a schema or
//! a number on purpose regenerates them in the same commit
//! (`AERO_GOLDEN_UPDATE=1 cargo test -p aero-tests --test golden`) and says why.

use std::path::{Path, PathBuf};
use std::process::Output;

use aero_tests::procs;
use sha2::{Digest, Sha256};

fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("golden")
        .join(name)
}

fn updating() -> bool {
    std::env::var_os("AERO_GOLDEN_UPDATE").is_some()
}

/// `actual` against the stored file `name` (or stored as it, when updating).
fn compare(name: &str, actual: &[u8]) {
    let path = golden(name);
    if updating() {
        std::fs::write(&path, actual).unwrap();
        return;
    }
    let expected = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    if expected != actual {
        let (e, a) = (
            String::from_utf8_lossy(&expected),
            String::from_utf8_lossy(actual),
        );
        let line = e
            .lines()
            .zip(a.lines())
            .position(|(x, y)| x != y)
            .unwrap_or_else(|| e.lines().count().min(a.lines().count()));
        panic!(
            "{name} differs from the stored output at line {}:\n  stored: {}\n  now:    {}",
            line + 1,
            e.lines().nth(line).unwrap_or("(end)"),
            a.lines().nth(line).unwrap_or("(end)"),
        );
    }
}

fn aero(args: &[&str]) -> Output {
    let out = procs::command("aero")
        .args(args)
        .output()
        .expect("aero runs");
    assert!(
        out.status.success(),
        "aero {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("aero-golden-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn paper_cases_json() {
    for case in ["1", "2", "3"] {
        let out = aero(&["sim", "--case", case, "--json"]);
        compare(&format!("case{case}.json"), &out.stdout);
    }
}

#[test]
fn case2_csv() {
    let dir = tmp("case2");
    aero(&["sim", "--case", "2", "--out", dir.to_str().unwrap()]);
    let csv = std::fs::read(dir.join("case2.csv")).unwrap();
    // The header and every 1000th row locate a difference; the hash covers the rest.
    let sampled: String = String::from_utf8_lossy(&csv)
        .lines()
        .enumerate()
        .filter(|(i, _)| *i == 0 || (i - 1) % 1000 == 0)
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    compare("case2.every1000.csv", sampled.as_bytes());
    let hash: String = Sha256::digest(&csv)
        .iter()
        .map(|b| format!("{b:02x}"))
        .chain(["\n".to_string()])
        .collect();
    compare("case2.csv.sha256", hash.as_bytes());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sweep_runs_csv() {
    let dir = tmp("sweep");
    let d = dir.to_str().unwrap();
    aero(&[
        "sweep",
        "--runs",
        "40",
        "--duration",
        "5",
        "--seed",
        "3",
        "--out",
        d,
    ]);
    compare(
        "sweep-runs40-dur5-seed3.csv",
        &std::fs::read(dir.join("runs.csv")).unwrap(),
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn record_header() {
    let dir = tmp("record");
    let rec = dir.join("rec.csv");
    aero(&[
        "run",
        "--duration",
        "0.05",
        "--record",
        rec.to_str().unwrap(),
        "--no-save",
        "--quiet",
        "--mavlink",
        "udpout:127.0.0.1:9",
    ]);
    let text = std::fs::read_to_string(&rec).unwrap();
    let header = format!("{}\n", text.lines().next().expect("a header line"));
    compare("record-header.csv", header.as_bytes());
    let _ = std::fs::remove_dir_all(&dir);
}
