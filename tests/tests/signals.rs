//! Every way a shell or a pipe ends `aero run` is a clean stop, as SIGTERM is: 0 V
//! sent last, the summary, the record complete (a closed ssh session sends SIGHUP,
//! systemd's `LimitCPU` SIGXCPU, a UPS daemon SIGPWR). A file over `ulimit -f` is a
//! failed write, not a SIGXFSZ death.

use std::process::Stdio;
use std::time::Duration;

use aero_tests::procs::{Csv, Proc, command, json_f64, scratch};

/// Every terminating signal that can be caught (`kill -l` names; the real-time ones
/// at both ends, SIGRTMIN+30 being SIGRTMAX on Linux, and between).
const CATCHABLE: [&str; 14] = [
    "-HUP",
    "-QUIT",
    "-USR1",
    "-USR2",
    "-ALRM",
    "-XCPU",
    "-PWR",
    "-VTALRM",
    "-PROF",
    "-IO",
    "-STKFLT",
    "-RTMIN",
    "-RTMIN+5",
    "-RTMIN+30",
];

#[test]
fn every_catchable_terminating_signal_stops_cleanly_with_the_summary_and_the_whole_record() {
    for sig in CATCHABLE {
        let dir = scratch(&format!("signals{sig}"));
        let record = dir.join("run.csv");
        let d = Proc::aero_run("sim", &["--record", record.to_str().unwrap()]);
        d.wait_transition("ARMED", Duration::from_secs(30));
        // Some rows on disk first, so a cut record would show.
        d.wait_for("rows recorded", Duration::from_secs(30), |_, _| {
            std::fs::metadata(&record).is_ok_and(|m| m.len() > 20_000)
        });
        d.signal(sig);
        let out = d.wait(Duration::from_secs(30));
        assert!(
            out.success,
            "{sig}: exit {:?}\n{}\n{}",
            out.code, out.stdout, out.stderr
        );
        let summary = out.json();
        let csv = Csv::read(&record);
        let whole = csv.rows.iter().all(|r| r.len() == csv.header.len());
        assert!(whole, "{sig}: a cut line in the record");
        let rows = csv.rows.len() as f64;
        assert_eq!(
            rows,
            json_f64(&summary, "records_written"),
            "{sig}: {summary}"
        );
        assert_eq!(
            json_f64(&summary, "records_dropped"),
            0.0,
            "{sig}: {summary}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn a_closed_stdout_stops_the_run_and_the_summary_goes_to_stderr() {
    let mut child = command("aero")
        .args([
            "run",
            "--no-mavlink",
            "--quiet",
            "--json",
            "--duration",
            "60",
        ])
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("aero runs");
    // `aero run --json | head -c 0`: the reader is gone before the first line.
    drop(child.stdout.take());
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "aero run went on with its stdout closed"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert_ne!(status.code(), Some(101), "it panicked: {stderr}");
    assert!(status.success(), "{status}: {stderr}");
    assert!(stderr.contains("stdout closed: stopping"), "{stderr}");
    assert!(
        stderr.contains("stdout is closed; the summary:") && stderr.contains("\"samples\""),
        "{stderr}"
    );
}

#[test]
fn a_record_over_the_file_size_limit_is_a_storage_fault_not_a_death() {
    let dir = scratch("signals-xfsz");
    let record = dir.join("run.csv");
    let mut cmd = command("aero");
    cmd.args([
        "run",
        "--link",
        "sim",
        "--arm",
        "--no-mavlink",
        "--quiet",
        "--json",
        "--no-save",
        "--record",
    ])
    .arg(&record);
    // `ulimit -f`, as systemd's LimitFSIZE: 100 KiB of record.
    // SAFETY: setrlimit only, between fork and exec.
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(&mut cmd, || {
            let lim = libc::rlimit {
                rlim_cur: 100 << 10,
                rlim_max: 100 << 10,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let d = Proc::spawn_command("aero", cmd);
    d.wait_transition("ARMED", Duration::from_secs(30));
    d.wait_for(
        "the record's write error",
        Duration::from_secs(60),
        |_, err| err.contains("too large"),
    );
    d.signal("-TERM");
    let out = d.wait(Duration::from_secs(30));
    // Not killed by SIGXFSZ (rc 153): the summary, then exit 1 for the missing rows.
    assert_eq!(out.code, Some(1), "{}\n{}", out.stdout, out.stderr);
    let summary = out.json();
    assert!(summary["record_error"].is_string(), "{summary}");
    let csv = Csv::read(&record);
    assert!(
        csv.rows.iter().all(|r| r.len() == csv.header.len()),
        "a cut line in the record"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
