//! Helpers for driving `aero run` with real MAVLink clients.
//!
//! The binaries are found, not built: `cargo test --workspace` builds `aero` into
//! the same `target/<profile>/` directory as the test executables (its own crate's
//! integration tests need it), and a test that spawned `cargo build` would fight the
//! build lock of the run that started it.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant, SystemTime};

/// `target/<profile>/aero` (see [`crate::procs::bin`]).
pub fn aero_bin() -> PathBuf {
    crate::procs::bin("aero")
}

pub use crate::procs::free_udp_port;
pub use crate::py::{
    assert_parm, require_pymavlink, said, script, temp_path, texts, wrong_key_args,
};

/// A config for test daemons: the defaults are tuned for a quiet real-time host
/// (20 ms without a sample = failsafe); a loaded 2-core CI machine that compiles in
/// parallel stalls processes for longer than that, and a spurious failsafe would
/// disarm the vehicle under the test's feet. These tests are about MAVLink, not
/// about the timeout.
pub const RELAXED_CONFIG: &str = "\
[link]
sample_timeout_ms = 2000.0
link_lost_ms = 5000
[rig.device]
watchdog_ms = 2000
";

/// The config a daemon started with `more_config` runs with, as the daemon's own
/// code builds it (to compare the parameters it publishes against).
pub fn daemon_config(more_config: &str) -> aero_controller::daemon::config::DaemonConfig {
    aero_controller::daemon::config::DaemonConfig::default()
        .overlay_toml(&format!("{RELAXED_CONFIG}{more_config}"))
        .expect("the test config is valid")
}

/// What a finished child process said.
#[derive(Debug)]
pub struct Output {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
}

impl Output {
    /// The last line of stdout as JSON, with the whole output in the panic message.
    pub fn json(&self) -> serde_json::Value {
        crate::py::json_line(&self.status.to_string(), &self.stdout, &self.stderr)
    }
}

impl std::fmt::Display for Output {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}\n--- stdout\n{}\n--- stderr\n{}",
            self.status, self.stdout, self.stderr
        )
    }
}

fn reader(stream: Option<impl Read + Send + 'static>) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut s = String::new();
        if let Some(mut r) = stream {
            let mut buf = Vec::new();
            let _ = r.read_to_end(&mut buf);
            s = String::from_utf8_lossy(&buf).into_owned();
        }
        s
    })
}

/// Runs `cmd` to completion with piped output, killing it after `timeout`.
pub fn run_with_timeout(cmd: &mut Command, timeout: Duration) -> Output {
    let what = format!("{cmd:?}");
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
    let out = reader(child.stdout.take());
    let err = reader(child.stderr.take());
    let status = wait_or_kill(&mut child, timeout)
        .unwrap_or_else(|| panic!("{what} did not finish in {timeout:?}"));
    Output {
        status,
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
    }
}

/// Waits up to `timeout`; on expiry kills the child and returns `None`.
fn wait_or_kill(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let end = Instant::now() + timeout;
    loop {
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        if Instant::now() >= end {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs a script of `tests/python` and parses the one JSON object it prints.
pub fn run_py(name: &str, args: &[&str], timeout: Duration) -> serde_json::Value {
    require_pymavlink();
    let out = run_with_timeout(
        Command::new("python3").arg(script(name)).args(args),
        timeout,
    );
    assert!(out.status.success(), "{name} {args:?} failed: {out}");
    out.json()
}

/// The pymavlink ground station `tests/python/mav_client.py` against `conn`.
pub fn client(conn: &str, args: &[&str]) -> serde_json::Value {
    let mut a = vec!["--connect", conn];
    a.extend_from_slice(args);
    run_py("mav_client.py", &a, Duration::from_secs(40))
}

/// Messages of type `msg` a second in an `observe` result.
pub fn rate(v: &serde_json::Value, msg: &str) -> f64 {
    let n = v["counts"][msg].as_f64().unwrap_or(0.0);
    n / v["seconds"].as_f64().expect("observe reports its seconds")
}

/// `aero ground ARGS…` to completion.
pub fn ground(args: &[&str]) -> Output {
    run_with_timeout(
        crate::procs::command("aero").arg("ground").args(args),
        Duration::from_secs(40),
    )
}

/// A running `aero run` on the built-in simulated rig, killed on drop.
pub struct Daemon {
    child: Option<Child>,
    stdout: Option<std::thread::JoinHandle<String>>,
    stderr: Option<std::thread::JoinHandle<String>>,
    config: PathBuf,
    /// Wall-clock window of the run, µs since the epoch (for tlog timestamps).
    pub started_us: u64,
    /// A UDP port the daemon publishes to (`udpout`), for clients to listen on.
    pub port: u16,
}

fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap_or_default()
        .as_micros() as u64
}

impl Daemon {
    /// `aero run --quiet --json --mavlink udpout:127.0.0.1:<fresh port> --shared off EXTRA…`
    /// with [`RELAXED_CONFIG`].
    pub fn start(extra: &[&str]) -> Self {
        Self::start_with(extra, "")
    }

    /// Like [`Self::start`], with more TOML appended to the config file.
    pub fn start_with(extra: &[&str], more_config: &str) -> Self {
        let port = free_udp_port();
        let config = temp_path("daemon-config").with_extension("toml");
        std::fs::write(&config, format!("{RELAXED_CONFIG}{more_config}"))
            .expect("write the daemon's config");
        let mut cmd = crate::procs::command("aero");
        cmd.arg("run")
            .arg("--quiet")
            .arg("--json")
            .arg("--config")
            .arg(&config)
            .arg("--mavlink")
            .arg(format!("udpout:127.0.0.1:{port}"))
            // Tests run side by side: none takes the machine's shared endpoint.
            .arg("--shared")
            .arg("off")
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let started_us = now_us();
        let mut child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}"));
        let stdout = Some(reader(child.stdout.take()));
        let stderr = Some(reader(child.stderr.take()));
        Self {
            child: Some(child),
            stdout,
            stderr,
            config,
            started_us,
            port,
        }
    }

    /// The connection string a ground station listens on to hear this daemon.
    pub fn gcs(&self) -> String {
        format!("udpin:127.0.0.1:{}", self.port)
    }

    /// The config file the daemon saves parameters to.
    pub fn config_path(&self) -> &Path {
        &self.config
    }

    /// SIGTERM, then the exit summary (`--json`), asserting a clean exit.
    pub fn stop(mut self) -> serde_json::Value {
        let out = self.terminate();
        assert!(out.status.success(), "aero run did not exit cleanly: {out}");
        out.json()
    }

    /// SIGKILL (`kill -9`): no exit code of its own, nothing saved at exit.
    pub fn kill(mut self) {
        let mut child = self.child.take().expect("daemon already stopped");
        let _ = child.kill();
        let _ = child.wait();
    }

    fn terminate(&mut self) -> Output {
        let mut child = self.child.take().expect("daemon already stopped");
        // `kill` rather than a libc binding: one dependency fewer, same signal.
        let sent = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .is_ok_and(|s| s.success());
        assert!(sent, "could not send SIGTERM to aero run");
        let status = wait_or_kill(&mut child, Duration::from_secs(15))
            .unwrap_or_else(|| panic!("aero run ignored SIGTERM for 15 s"));
        Output {
            status,
            stdout: self
                .stdout
                .take()
                .map(|h| h.join().unwrap_or_default())
                .unwrap_or_default(),
            stderr: self
                .stderr
                .take()
                .map(|h| h.join().unwrap_or_default())
                .unwrap_or_default(),
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = std::fs::remove_file(&self.config);
    }
}

/// Checks the exit summary: the loop ran about 1000 samples per second of device
/// time (none lost to whatever the ground side did) and reported its latencies.
pub fn assert_loop_kept_its_rate(summary: &serde_json::Value, min_device_s: f64) {
    let samples = summary["samples"].as_f64().expect("samples in summary");
    let device = summary["device_time_s"].as_f64().expect("device_time_s");
    assert!(
        device >= min_device_s,
        "ran only {device} s of device time: {summary}"
    );
    let per_s = samples / device;
    assert!(
        (950.0..=1010.0).contains(&per_s),
        "{per_s:.1} samples per second of device time, expected ≈1000: {summary}"
    );
    assert!(
        summary["compute"]["p99_us"]
            .as_f64()
            .is_some_and(|p| p > 0.0),
        "no compute.p99_us: {summary}"
    );
    assert_eq!(summary["link_seq_gaps"], 0, "rig samples lost: {summary}");
}
