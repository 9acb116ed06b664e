//! No flag value makes a binary panic: every flag that takes a value, of every
//! (sub)command of `aero` and `aero-sim-device`, gets NaN, ±inf, 1e300, −1 and 0.
//!
//! The flags are read from each command's `--help`, so a new flag is covered
//! without touching this file. Each run is bounded: a short `--duration` beside
//! it where the command has one, and a kill after a second and a half. A run passes
//! when it did not exit with Rust's panic code (101) and its stderr has no
//! "panicked". Runs go in parallel, in a scratch directory (a value taken as a
//! file name lands there).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use aero_tests::procs::{bin, free_udp_port, scratch};

const VALUES: [&str; 6] = ["NaN", "inf", "-inf", "1e300", "-1", "0"];
/// A run still going after this is killed (it got past parsing and start-up).
const KILL_AFTER: Duration = Duration::from_millis(1500);
/// Runs at once: most exit at once with an error; the others sleep until killed.
const PARALLEL: usize = 16;

/// What one `--help` says.
#[derive(Default, Debug)]
struct Help {
    subcommands: Vec<String>,
    /// Flags that take a value (`--name <V>` or `--name [<V>]`).
    valued: Vec<String>,
    /// Flags required by the usage line, with whether they take a value.
    required: Vec<(String, bool)>,
    /// Required positional arguments.
    positionals: usize,
}

fn help(binary: &Path, path: &[String]) -> Help {
    let out = Command::new(binary)
        .args(path)
        .arg("--help")
        .output()
        .expect("run --help");
    assert!(
        out.status.success(),
        "{} {path:?} --help failed",
        binary.display()
    );
    parse_help(&String::from_utf8_lossy(&out.stdout))
}

fn parse_help(text: &str) -> Help {
    let mut h = Help::default();
    let mut section = "";
    for line in text.lines() {
        if let Some(usage) = line.strip_prefix("Usage: ") {
            h.required = required_flags(usage);
            continue;
        }
        if !line.starts_with(' ') && line.ends_with(':') {
            section = line;
            continue;
        }
        let t = line.trim_start();
        match section {
            "Commands:" => {
                if let Some(name) = t.split_whitespace().next()
                    && name != "help"
                {
                    h.subcommands.push(name.to_string());
                }
            }
            "Arguments:" if t.starts_with('<') => h.positionals += 1,
            "Options:" => {
                let mut words = t.split_whitespace();
                let Some(flag) = words.find(|w| w.starts_with("--")) else {
                    continue;
                };
                let flag = flag.trim_end_matches(',');
                let takes_value = words
                    .next()
                    .is_some_and(|w| w.starts_with('<') || w.starts_with("[<"));
                if takes_value && flag != "--help" {
                    h.valued.push(flag.to_string());
                }
            }
            _ => {}
        }
    }
    h
}

/// `--x <V>` / `--y` named outside `[...]` in a usage (or clap's "required" error) line.
fn required_flags(usage: &str) -> Vec<(String, bool)> {
    let words: Vec<&str> = usage.split_whitespace().collect();
    let mut out = Vec::new();
    for (i, w) in words.iter().enumerate() {
        if w.starts_with("--") {
            let takes = words.get(i + 1).is_some_and(|n| n.starts_with('<'));
            out.push((w.to_string(), takes));
        }
    }
    out
}

/// Every leaf command: its path of subcommand names and its help.
fn leaves(binary: &Path, path: Vec<String>, out: &mut Vec<(Vec<String>, Help)>) {
    let h = help(binary, &path);
    if h.subcommands.is_empty() {
        out.push((path, h));
    } else {
        for sub in &h.subcommands {
            let mut p = path.clone();
            p.push(sub.clone());
            leaves(binary, p, out);
        }
    }
}

struct Job {
    binary: PathBuf,
    args: Vec<String>,
}

struct Outcome {
    args: Vec<String>,
    code: Option<i32>,
    stderr: String,
}

fn run(job: &Job, dir: &Path, n: usize) -> Outcome {
    let err_path = dir.join(format!("stderr-{n}.txt"));
    let err = std::fs::File::create(&err_path).expect("stderr file");
    let mut child = Command::new(&job.binary)
        .args(&job.args)
        .current_dir(dir)
        // Never the user's ~/.config (an `aero run` may save parameters there).
        .env("XDG_CONFIG_HOME", dir.join("config"))
        .env_remove("RUST_BACKTRACE")
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .expect("spawn");
    let start = Instant::now();
    let code = loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            break status.code();
        }
        if start.elapsed() > KILL_AFTER {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    Outcome {
        args: job.args.clone(),
        code,
        stderr: std::fs::read_to_string(&err_path).unwrap_or_default(),
    }
}

/// Runs `job`; when clap says a flag requires others, once more with them.
fn run_with_requirements(job: &Job, dir: &Path, n: usize) -> Outcome {
    let first = run(job, dir, n);
    if first.code != Some(2)
        || !first
            .stderr
            .contains("required arguments were not provided")
    {
        return first;
    }
    let mut args = job.args.clone();
    for line in first.stderr.lines() {
        let t = line.trim();
        if t.starts_with("--") {
            for (flag, takes) in required_flags(t) {
                if !args.contains(&flag) {
                    args.push(flag);
                    if takes {
                        args.push("1".into());
                    }
                }
            }
        }
    }
    run(
        &Job {
            binary: job.binary.clone(),
            args,
        },
        dir,
        n,
    )
}

fn jobs_for(binary: &Path) -> Vec<Job> {
    let mut list = Vec::new();
    leaves(binary, Vec::new(), &mut list);
    // The ground commands listen on a port of their own, never on the default
    // (a daemon running beside the tests would hear them).
    let connect = format!("udpin:127.0.0.1:{}", free_udp_port());
    let mut jobs = Vec::new();
    for (path, h) in &list {
        for flag in &h.valued {
            for value in VALUES {
                let mut args = path.clone();
                for _ in 0..h.positionals {
                    args.push(value.into());
                }
                args.push(flag.clone());
                args.push(value.into());
                for (req, takes) in &h.required {
                    if req != flag {
                        args.push(req.clone());
                        if *takes {
                            args.push("1".into());
                        }
                    }
                }
                let has = |f: &str| h.valued.iter().any(|v| v == f);
                if has("--duration") && flag != "--duration" {
                    args.extend(["--duration".into(), "0.2".into()]);
                }
                if has("--mavlink") && flag != "--mavlink" {
                    args.push("--no-mavlink".into());
                }
                if has("--connect") && flag != "--connect" {
                    args.extend(["--connect".into(), connect.clone()]);
                }
                jobs.push(Job {
                    binary: binary.to_path_buf(),
                    args,
                });
            }
        }
    }
    jobs
}

#[test]
fn no_flag_value_panics_either_binary() {
    let dir = scratch("no_panic_flags");
    let mut jobs = Vec::new();
    let mut flags = 0;
    for name in ["aero", "aero-sim-device"] {
        let j = jobs_for(&bin(name));
        assert!(!j.is_empty(), "no flags found in {name} --help");
        flags += j.len() / VALUES.len();
        jobs.extend(j);
    }
    // The flags the issue names must be among those found.
    for must in [
        "--delay-ms",
        "--duration",
        "--rate",
        "--realtime-priority",
        "--link-timeout",
    ] {
        assert!(
            jobs.iter().any(|j| j.args.iter().any(|a| a == must)),
            "{must} not found in any --help"
        );
    }
    let queue = Mutex::new(jobs.into_iter().enumerate().collect::<Vec<_>>());
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..PARALLEL {
            s.spawn(|| {
                loop {
                    let Some((n, job)) = queue.lock().unwrap().pop() else {
                        return;
                    };
                    let o = run_with_requirements(&job, &dir, n);
                    if o.code == Some(101) || o.stderr.contains("panicked") {
                        failures.lock().unwrap().push(format!(
                            "{} {}: exit {:?}\n{}",
                            job.binary.file_name().unwrap().to_string_lossy(),
                            o.args.join(" "),
                            o.code,
                            o.stderr
                        ));
                    }
                }
            });
        }
    });
    let failures = failures.into_inner().unwrap();
    assert!(
        failures.is_empty(),
        "{} of {flags} flags × {} values panicked:\n{}",
        failures.len(),
        VALUES.len(),
        failures.join("\n")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
