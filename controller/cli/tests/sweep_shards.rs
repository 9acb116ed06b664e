//! `aero sweep` in shards, as a cluster runs it: shards as separate processes merged
//! into the whole sweep's files, the merge's refusals, the schedulers' variables,
//! and the scheduler examples of docs/sweep.md run as written (small sizes).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

use aero_test_support::cli::{failed, ok, tmp_dir};

/// Every variable a scheduler's task may carry: cleared, so that a test run inside
/// a scheduler's task is not taken for a shard.
const SCHEDULER_VARS: [&str; 7] = [
    "SLURM_ARRAY_TASK_ID",
    "SLURM_ARRAY_TASK_MIN",
    "SLURM_ARRAY_TASK_MAX",
    "SLURM_ARRAY_TASK_COUNT",
    "SLURM_ARRAY_TASK_STEP",
    "JOB_COMPLETION_INDEX",
    "HQ_TASK_ID",
];

fn command(program: impl AsRef<std::ffi::OsStr>, env: &[(&str, String)]) -> Command {
    let mut c = Command::new(program);
    for v in SCHEDULER_VARS {
        c.env_remove(v);
    }
    for (k, v) in env {
        c.env(k, v);
    }
    c
}

fn aero_in(dir: &Path, args: &[&str], env: &[(&str, String)]) -> Output {
    command(env!("CARGO_BIN_EXE_aero"), env)
        .args(args)
        .current_dir(dir)
        .output()
        .expect("aero runs")
}

fn tmp(name: &str) -> PathBuf {
    tmp_dir("sweep-shards", name)
}

/// `program args` started in `dir` with `env`, its output kept for [`wait`].
fn spawn_in(
    dir: &Path,
    program: impl AsRef<std::ffi::OsStr>,
    env: &[(&str, String)],
    args: &[impl AsRef<std::ffi::OsStr>],
) -> Child {
    command(program, env)
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// `aero argv[1..]` in `dir` once per task id of `ids`, given in `var`, all at
/// once; then their parts merged as docs/sweep.md says.
fn run_tasks(dir: &Path, var: &str, ids: impl Iterator<Item = u64>, argv: &[String]) {
    let children = ids
        .map(|id| {
            spawn_in(
                dir,
                env!("CARGO_BIN_EXE_aero"),
                &[(var, id.to_string())],
                &argv[1..],
            )
        })
        .collect();
    wait(children);
    merge_as_documented(dir);
}

fn wait(children: Vec<Child>) {
    for child in children {
        ok(child.wait_with_output().unwrap());
    }
}

/// summary.json without its `wall_s` line (the one number a merge sums).
fn summary_but_wall(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    assert!(text.contains("\"wall_s\""), "{text}");
    text.lines()
        .filter(|l| !l.trim_start().starts_with("\"wall_s\""))
        .collect::<Vec<_>>()
        .join("\n")
}

fn assert_same_sweep(whole: &Path, merged: &Path) {
    let a = std::fs::read(whole.join("runs.csv")).unwrap();
    let b = std::fs::read(merged.join("runs.csv")).unwrap();
    assert!(a.len() > 100, "runs.csv is empty");
    assert!(
        a == b,
        "runs.csv differs between the whole sweep and the merge"
    );
    assert_eq!(summary_but_wall(whole), summary_but_wall(merged));
    assert!(
        std::fs::read(whole.join("sweep.png")).unwrap()
            == std::fs::read(merged.join("sweep.png")).unwrap(),
        "sweep.png differs"
    );
}

const SMALL: [&str; 7] = ["sweep", "--runs", "40", "--duration", "2", "--seed", "3"];

/// Shards `which` of 4 of the small sweep (with `seed`), as concurrent processes.
fn shards(dir: &Path, out: &str, seed: &str, which: &[u64]) {
    let children = which
        .iter()
        .map(|i| {
            let shard = format!("{i}/4");
            let mut args = SMALL.to_vec();
            args[6] = seed;
            args.extend(["--jobs", "1", "--json", "--shard", &shard, "--out", out]);
            spawn_in(dir, env!("CARGO_BIN_EXE_aero"), &[], &args)
        })
        .collect();
    wait(children);
}

#[test]
fn four_shards_as_processes_merge_into_the_whole_sweep() {
    let dir = tmp("four");
    let mut args = SMALL.to_vec();
    args.extend(["--json", "--out", "whole"]);
    ok(aero_in(&dir, &args, &[]));
    shards(&dir, "parts", "3", &[0, 1, 2, 3]);
    let part: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("parts/part-2-of-4/part.json")).unwrap())
            .unwrap();
    assert_eq!(
        (&part["first"], &part["end"], &part["finished"]),
        (&20.into(), &30.into(), &10.into())
    );
    assert_eq!(part["sweep"]["seed"], 3);
    let out = ok(aero_in(
        &dir,
        &["sweep", "merge", "parts", "--out", "merged", "--json"],
        &[],
    ));
    assert_same_sweep(&dir.join("whole"), &dir.join("merged"));
    // wall_s is the parts' sum.
    let merged: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let sum: f64 = (0..4)
        .map(|i| {
            let p = dir.join(format!("parts/part-{i}-of-4/part.json"));
            let v: serde_json::Value = serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap();
            v["wall_s"].as_f64().unwrap()
        })
        .sum();
    let wall = merged["wall_s"].as_f64().unwrap();
    assert!((wall - sum).abs() <= 1e-9 * sum.max(1.0), "{wall} vs {sum}");
    assert_eq!(merged["runs"], 40);
    // The parts named one by one merge the same, in any order.
    ok(aero_in(
        &dir,
        &[
            "sweep",
            "merge",
            "parts/part-3-of-4",
            "parts/part-0-of-4",
            "parts/part-2-of-4/part.json",
            "parts/part-1-of-4",
            "--out",
            "again",
        ],
        &[],
    ));
    assert_same_sweep(&dir.join("whole"), &dir.join("again"));
}

#[test]
fn a_missing_a_doubled_and_a_foreign_part_are_refused_by_name() {
    let dir = tmp("refused");
    shards(&dir, "parts", "3", &[0, 1, 2, 3]);
    shards(&dir, "other", "4", &[2]);
    let merge = |parts: &[&str]| {
        let mut args = vec!["sweep", "merge"];
        args.extend(parts);
        args.extend(["--out", "merged"]);
        failed(aero_in(&dir, &args, &[]))
    };
    let e = merge(&[
        "parts/part-0-of-4",
        "parts/part-1-of-4",
        "parts/part-3-of-4",
    ]);
    assert!(
        e.contains("runs 20 to 29 are in no part (shard 2/4)"),
        "{e}"
    );
    std::fs::create_dir_all(dir.join("copy")).unwrap();
    for f in ["part.json", "runs.csv"] {
        std::fs::copy(
            dir.join("parts/part-1-of-4").join(f),
            dir.join("copy").join(f),
        )
        .unwrap();
    }
    let e = merge(&["parts", "copy"]);
    assert!(
        e.contains("runs 10 to 19 are in two parts") && e.contains("copy"),
        "{e}"
    );
    let e = merge(&[
        "parts/part-0-of-4",
        "parts/part-1-of-4",
        "other/part-2-of-4",
        "parts/part-3-of-4",
    ]);
    assert!(
        e.contains("other/part-2-of-4 is a part of another sweep")
            && e.contains("--seed 4 against 3"),
        "{e}"
    );
    let e = merge(&["nowhere"]);
    assert!(e.contains("nowhere"), "{e}");
    assert!(
        !dir.join("merged/runs.csv").exists(),
        "a refused merge wrote"
    );
}

/// Runs 8 runs of 1 s with `env` and no `--shard`; returns stderr and the part.
fn from_env(
    name: &str,
    env: &[(&str, &str)],
    extra: &[&str],
) -> (String, Option<serde_json::Value>) {
    let dir = tmp(name);
    let env: Vec<(&str, String)> = env.iter().map(|(k, v)| (*k, v.to_string())).collect();
    let mut args = vec![
        "sweep",
        "--runs",
        "8",
        "--duration",
        "1",
        "--json",
        "--out",
        "parts",
    ];
    args.extend(extra);
    let out = aero_in(&dir, &args, &env);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    if !out.status.success() {
        assert!(!err.contains("panicked"), "{err}");
        return (err, None);
    }
    let part = std::fs::read_dir(dir.join("parts"))
        .unwrap()
        .map(|e| e.unwrap().path().join("part.json"))
        .next()
        .unwrap();
    let part = serde_json::from_slice(&std::fs::read(part).unwrap()).unwrap();
    (err, Some(part))
}

fn shard_of(part: &serde_json::Value) -> (u64, u64) {
    (
        part["shard"]["index"].as_u64().unwrap(),
        part["shard"]["count"].as_u64().unwrap(),
    )
}

#[test]
fn a_slurm_array_task_takes_its_shard_and_says_so() {
    let slurm = [
        ("SLURM_ARRAY_TASK_ID", "3"),
        ("SLURM_ARRAY_TASK_MIN", "1"),
        ("SLURM_ARRAY_TASK_COUNT", "4"),
    ];
    let (err, part) = from_env("slurm", &slurm, &[]);
    let part = part.unwrap_or_else(|| panic!("{err}"));
    assert_eq!(shard_of(&part), (2, 4));
    assert_eq!(
        (part["first"].as_u64(), part["end"].as_u64()),
        (Some(4), Some(6))
    );
    assert!(
        err.contains("shard 2/4") && err.contains("Slurm") && err.contains("SLURM_ARRAY_TASK_ID=3"),
        "{err}"
    );
    let mut stepped = slurm.to_vec();
    stepped.push(("SLURM_ARRAY_TASK_STEP", "2"));
    let (err, part) = from_env("slurm-step", &stepped, &[]);
    assert!(part.is_none());
    assert!(
        err.contains("SLURM_ARRAY_TASK_STEP=2") && err.contains("--array=0-3"),
        "{err}"
    );
}

#[test]
fn kubernetes_and_hyperqueue_tasks_take_their_shard_and_say_so() {
    let (err, part) = from_env("k8s", &[("JOB_COMPLETION_INDEX", "1")], &["--shards", "4"]);
    assert_eq!(shard_of(&part.unwrap_or_else(|| panic!("{err}"))), (1, 4));
    assert!(
        err.contains("shard 1/4") && err.contains("Kubernetes"),
        "{err}"
    );
    let (err, part) = from_env("k8s-n", &[("JOB_COMPLETION_INDEX", "1")], &[]);
    assert!(part.is_none() && err.contains("--shards N"), "{err}");
    let (err, part) = from_env("hq", &[("HQ_TASK_ID", "3")], &["--shards", "4"]);
    assert_eq!(shard_of(&part.unwrap_or_else(|| panic!("{err}"))), (3, 4));
    assert!(
        err.contains("shard 3/4") && err.contains("HyperQueue"),
        "{err}"
    );
}

/// docs/sweep.md's fenced blocks: (info string, text).
fn doc_blocks() -> Vec<(String, String)> {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/sweep.md"))
            .unwrap();
    let mut blocks = Vec::new();
    let mut open: Option<(String, String)> = None;
    for line in doc.lines() {
        match (&mut open, line.strip_prefix("```")) {
            (None, Some(info)) => open = Some((info.trim().to_string(), String::new())),
            (Some(_), Some(_)) => blocks.push(open.take().unwrap()),
            (Some((_, text)), None) => {
                text.push_str(line);
                text.push('\n');
            }
            (None, None) => {}
        }
    }
    blocks
}

fn doc_block(info: &str, needle: &str) -> String {
    doc_blocks()
        .into_iter()
        .find(|(i, t)| i == info && t.contains(needle))
        .unwrap_or_else(|| panic!("docs/sweep.md has no ```{info} block with `{needle}`"))
        .1
}

/// The doc's sizes: what the test replaces by small ones.
const DOC_SIZE: [&str; 2] = ["100000", "30"];
const TEST_SIZE: [&str; 2] = ["40", "2"];

/// `argv` with the values of `--runs` and `--duration` made small (they must be
/// the doc's).
fn small(argv: &[String]) -> Vec<String> {
    let mut v = argv.to_vec();
    for (flag, (doc, test)) in ["--runs", "--duration"]
        .iter()
        .zip(DOC_SIZE.iter().zip(TEST_SIZE))
    {
        let at = v
            .iter()
            .position(|a| a == flag)
            .unwrap_or_else(|| panic!("no {flag} in {argv:?}"));
        assert_eq!(v[at + 1], *doc, "{argv:?}");
        v[at + 1] = test.to_string();
    }
    v
}

/// `A-B` of an array option, as the indices it gives.
fn array(spec: &str) -> std::ops::RangeInclusive<u64> {
    let (a, b) = spec
        .split_once('-')
        .unwrap_or_else(|| panic!("array {spec}"));
    a.parse().unwrap()..=b.parse().unwrap()
}

/// PATH with the aero under test first, for the doc's shell lines.
fn path_env() -> (&'static str, String) {
    let bin = Path::new(env!("CARGO_BIN_EXE_aero")).parent().unwrap();
    let path = std::env::var("PATH").unwrap_or_default();
    ("PATH", format!("{}:{path}", bin.display()))
}

fn merge_as_documented(dir: &Path) {
    // The merge of the `parts` the examples write (not the synopsis).
    let line = doc_block("sh", "aero sweep merge parts")
        .lines()
        .find(|l| l.starts_with("aero sweep merge parts"))
        .unwrap()
        .to_string();
    ok(command("sh", &[path_env()])
        .args(["-c", &line])
        .current_dir(dir)
        .output()
        .unwrap());
    let out = line
        .split_whitespace()
        .skip_while(|w| *w != "--out")
        .nth(1)
        .unwrap()
        .to_string();
    assert_same_sweep(&dir.join("../whole"), &dir.join(out));
}

#[test]
fn the_docs_scheduler_examples_run_as_written_and_merge_into_the_whole_sweep() {
    let base = tmp("docs");
    // Kubernetes: the container's command, once per completion index.
    let k8s = doc_block("yaml", "completionMode: Indexed");
    let completions: u64 = k8s
        .lines()
        .find_map(|l| l.trim().strip_prefix("completions:"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    let argv: Vec<String> = serde_json::from_str(
        k8s.lines()
            .find_map(|l| l.trim().strip_prefix("command:"))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(&argv[..2], ["aero", "sweep"]);
    let argv = small(&argv);
    // The whole sweep: the same flags without the shard count, into ../whole.
    let mut whole: Vec<String> = argv[1..].to_vec();
    let at = whole.iter().position(|a| a == "--shards").unwrap();
    whole.drain(at..at + 2);
    let at = whole.iter().position(|a| a == "--out").unwrap();
    whole[at + 1] = "whole".into();
    let whole: Vec<&str> = whole.iter().map(String::as_str).collect();
    ok(aero_in(&base, &whole, &[]));

    let dir = base.join("k8s");
    std::fs::create_dir_all(&dir).unwrap();
    run_tasks(&dir, "JOB_COMPLETION_INDEX", 0..completions, &argv);

    // Slurm: the batch script run by bash, once per array index.
    let script = doc_block("bash", "#SBATCH --array=");
    let spec = script
        .lines()
        .find_map(|l| l.strip_prefix("#SBATCH --array="))
        .unwrap();
    let tasks = array(spec);
    let line = script
        .lines()
        .find(|l| l.starts_with("aero sweep"))
        .unwrap();
    let argv: Vec<String> = line.split_whitespace().map(String::from).collect();
    let script = script.replace(line, &small(&argv).join(" "));
    let dir = base.join("slurm");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("sweep.sbatch"), &script).unwrap();
    let count = tasks.clone().count();
    let children = tasks
        .clone()
        .map(|id| {
            let env = [
                path_env(),
                ("SLURM_ARRAY_TASK_ID", id.to_string()),
                ("SLURM_ARRAY_TASK_MIN", tasks.start().to_string()),
                ("SLURM_ARRAY_TASK_MAX", tasks.end().to_string()),
                ("SLURM_ARRAY_TASK_COUNT", count.to_string()),
                ("SLURM_ARRAY_TASK_STEP", "1".to_string()),
            ];
            spawn_in(&dir, "bash", &env, &["sweep.sbatch"])
        })
        .collect();
    wait(children);
    merge_as_documented(&dir);

    // HyperQueue: the command after `--`, once per task id of the array.
    let hq = doc_block("sh", "hq submit");
    let line = hq.lines().find(|l| l.starts_with("hq submit")).unwrap();
    let words: Vec<&str> = line.split_whitespace().collect();
    let spec = words[words.iter().position(|w| *w == "--array").unwrap() + 1];
    let argv: Vec<String> = words[words.iter().position(|w| *w == "--").unwrap() + 1..]
        .iter()
        .map(|w| w.to_string())
        .collect();
    assert_eq!(&argv[..2], ["aero", "sweep"]);
    let argv = small(&argv);
    let dir = base.join("hq");
    std::fs::create_dir_all(&dir).unwrap();
    run_tasks(&dir, "HQ_TASK_ID", array(spec), &argv);
}
