//! Starting and stopping the real binaries (`aero`, `aero-sim-device`).
//!
//! The binaries are the ones `cargo test --workspace` builds next to the test
//! executables; a missing one is a failure that says how to build it.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

/// `target/<profile>/<name>`, checked to exist. A binary older than its sources is
/// reported on stderr rather than failed: `cargo test -p aero-tests` alone does not
/// rebuild it, but a source touched while the tests run must not fail them.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> → target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    let path = dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    let built = std::fs::metadata(&path)
        .and_then(|m| m.modified())
        .unwrap_or_else(|_| {
            panic!(
                "{} is not built: run the tests with `cargo test --workspace`",
                path.display()
            )
        });
    static WARNED: std::sync::Once = std::sync::Once::new();
    WARNED.call_once(|| warn_if_stale(built));
    path
}

/// A fresh `XDG_CONFIG_HOME` for one spawned binary (not created: whatever the
/// binary writes there stays in the temp dir). `aero run` without `--config`
/// saves accepted parameters under it, and no test may write the user's
/// `~/.config`.
pub fn config_home() -> PathBuf {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    std::env::temp_dir().join(format!("aero-tests-{}-xdg-{n}", std::process::id()))
}

/// `Command::new(bin(name))` with its own [`config_home`]: how every test starts
/// `aero` and the other binaries.
pub fn command(name: &str) -> Command {
    let mut c = Command::new(bin(name));
    c.env("XDG_CONFIG_HOME", config_home());
    c
}

fn warn_if_stale(built: SystemTime) {
    let workspace = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf();
    for src in [
        "controller/src",
        "controller/model/src",
        "controller/cli/src",
        "bridge/src",
        "sim-device/src",
    ] {
        if let Some((path, t)) = newest(&workspace.join(src))
            && t > built
        {
            eprintln!(
                "warning: the binaries are older than {}; `cargo test --workspace` rebuilds them",
                path.display()
            );
            break;
        }
    }
}

fn newest(dir: &Path) -> Option<(PathBuf, SystemTime)> {
    files_under(dir)
        .into_iter()
        .filter(|p| p.extension().is_some_and(|x| x == "rs"))
        .filter_map(|p| Some((p.metadata().and_then(|m| m.modified()).ok()?, p)))
        .max()
        .map(|(t, p)| (p, t))
}

/// Every file below `dir`, at any depth (none if it cannot be read).
pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                files.push(p);
            }
        }
    }
    files
}

/// A fresh scratch directory for one test.
pub fn scratch(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("aero-tests-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// A running binary whose stdout and stderr are collected as they come.
pub struct Proc {
    pub child: Child,
    pub name: String,
    stdout: Arc<Mutex<String>>,
    stderr: Arc<Mutex<String>>,
    readers: Vec<std::thread::JoinHandle<()>>,
}

fn collect(r: impl Read + Send + 'static, into: Arc<Mutex<String>>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut lines = BufReader::new(r);
        let mut line = String::new();
        while lines.read_line(&mut line).map(|n| n > 0).unwrap_or(false) {
            into.lock().unwrap().push_str(&line);
            line.clear();
        }
    })
}

impl Proc {
    pub fn spawn(name: &str, args: &[&str]) -> Proc {
        Proc::spawn_with_env(name, args, &[])
    }

    /// [`Proc::spawn`] with these environment variables set.
    pub fn spawn_with_env(name: &str, args: &[&str], env: &[(&str, &Path)]) -> Proc {
        let mut cmd = command(name);
        cmd.args(args).envs(env.iter().map(|(k, v)| (*k, *v)));
        Proc::spawn_command(name, cmd)
    }

    /// `cmd` (made with [`command`], its own settings given) run as [`Proc::spawn`] runs.
    pub fn spawn_command(name: &str, mut cmd: Command) -> Proc {
        let mut child = cmd
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        let stdout = Arc::new(Mutex::new(String::new()));
        let stderr = Arc::new(Mutex::new(String::new()));
        let readers = vec![
            collect(child.stdout.take().unwrap(), stdout.clone()),
            collect(child.stderr.take().unwrap(), stderr.clone()),
        ];
        Proc {
            child,
            name: name.into(),
            stdout,
            stderr,
            readers,
        }
    }

    pub fn stdout(&self) -> String {
        self.stdout.lock().unwrap().clone()
    }

    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    /// Waits until `pred(stdout, stderr)` holds; panics with both after `timeout`.
    pub fn wait_for(&self, what: &str, timeout: Duration, pred: impl Fn(&str, &str) -> bool) {
        let start = Instant::now();
        while start.elapsed() < timeout {
            if pred(&self.stdout(), &self.stderr()) {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!(
            "{}: no {what} within {timeout:?}\n--- stdout\n{}\n--- stderr\n{}",
            self.name,
            self.stdout(),
            self.stderr()
        );
    }

    /// `aero run --link LINK --arm --no-mavlink --quiet --json EXTRA…`: the daemon
    /// as the cross-process tests drive it (exit summary as JSON on stdout).
    pub fn aero_run(link: &str, extra: &[&str]) -> Proc {
        let mut args = vec![
            "run",
            "--link",
            link,
            "--arm",
            "--no-mavlink",
            "--quiet",
            "--json",
        ];
        args.extend_from_slice(extra);
        Proc::spawn("aero", &args)
    }

    /// `aero run --json`: the events of `kind` (`"transition"`, `"device"`) printed so
    /// far, in order.
    pub fn events(&self, kind: &str) -> Vec<serde_json::Value> {
        events(&self.stdout(), kind)
    }

    /// `aero run --json`: waits for the transition event into `state` (`"ARMED"`,
    /// `"FAILSAFE"`, …) on stdout and returns it (with `from`, `reason`,
    /// `device_time_s`); panics with both streams after `timeout`.
    pub fn wait_transition(&self, state: &str, timeout: Duration) -> serde_json::Value {
        let find = |out: &str| {
            events(out, "transition")
                .into_iter()
                .find(|e| e["to"] == state)
        };
        self.wait_for(&format!("transition to {state}"), timeout, |out, _| {
            find(out).is_some()
        });
        find(&self.stdout()).unwrap()
    }

    /// The first line of stdout (where a device says it listens).
    pub fn first_line(&self, timeout: Duration) -> String {
        self.wait_for("first stdout line", timeout, |out, _| out.contains('\n'));
        self.stdout().lines().next().unwrap().trim().to_string()
    }

    pub fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .args([sig, &self.child.id().to_string()])
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        assert!(ok, "kill {sig} {} failed", self.name);
    }

    /// Waits for the process to exit by itself; panics (after killing it) on timeout.
    pub fn wait(mut self, timeout: Duration) -> Exited {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                for r in self.readers.drain(..) {
                    let _ = r.join();
                }
                return Exited {
                    success: status.success(),
                    code: status.code(),
                    stdout: self.stdout(),
                    stderr: self.stderr(),
                };
            }
            if start.elapsed() > timeout {
                let _ = self.child.kill();
                panic!(
                    "{} did not exit within {timeout:?}\n--- stdout\n{}\n--- stderr\n{}",
                    self.name,
                    self.stdout(),
                    self.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for an exit that must be a success (the panic shows what it said).
    pub fn wait_ok(self, timeout: Duration) -> Exited {
        let name = self.name.clone();
        let exited = self.wait(timeout);
        assert!(
            exited.success,
            "{name} failed ({:?})\n--- stdout\n{}\n--- stderr\n{}",
            exited.code, exited.stdout, exited.stderr
        );
        exited
    }

    /// SIGTERM, then wait.
    pub fn terminate(self, timeout: Duration) -> Exited {
        self.signal("-TERM");
        self.wait(timeout)
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A process that has exited.
#[derive(Debug)]
pub struct Exited {
    pub success: bool,
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
}

impl Exited {
    /// The last stdout line that parses as a JSON object (the exit summary).
    pub fn json(&self) -> serde_json::Value {
        self.stdout
            .lines()
            .rev()
            .find_map(|l| {
                serde_json::from_str::<serde_json::Value>(l)
                    .ok()
                    .filter(|v| v.is_object())
            })
            .unwrap_or_else(|| {
                panic!(
                    "no JSON on stdout\n--- stdout\n{}\n--- stderr\n{}",
                    self.stdout, self.stderr
                )
            })
    }
}

/// The JSON event lines of `kind` in `stdout` (`aero run --json`).
pub fn events(stdout: &str, kind: &str) -> Vec<serde_json::Value> {
    stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|e| e["event"] == kind)
        .collect()
}

/// The number at `key` of a JSON object (a run's summary); panics naming it if absent.
pub fn json_f64(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number {key} in {v}"))
}

/// A CSV file as a header and rows of numbers (empty or non-numeric cells → NaN).
pub struct Csv {
    pub header: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl Csv {
    pub fn read(path: &Path) -> Csv {
        let text = std::fs::read_to_string(path)
            .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
        let mut lines = text.lines();
        let header = lines
            .next()
            .expect("a header")
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .map(|l| {
                l.split(',')
                    .map(|c| c.parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        Csv { header, rows }
    }

    pub fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {:?}", self.header))
    }

    /// RMS of `a − b` over rows with `t` in `[from, to]`.
    pub fn rms_diff(&self, a: &str, b: &str, from: f64, to: f64) -> f64 {
        let (t, a, b) = (self.col("t"), self.col(a), self.col(b));
        let sel: Vec<f64> = self
            .rows
            .iter()
            .filter(|r| r[t] >= from && r[t] <= to)
            .map(|r| r[a] - r[b])
            .collect();
        assert!(!sel.is_empty(), "no rows in [{from}, {to}]");
        (sel.iter().map(|d| d * d).sum::<f64>() / sel.len() as f64).sqrt()
    }
}

/// A UDP port on 127.0.0.1 that was free a moment ago.
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}
