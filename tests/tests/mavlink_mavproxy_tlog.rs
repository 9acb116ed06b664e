//! MAVProxy (headless) and pymavlink's tlog reader against the real daemon.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, SystemTime};

use aero_bridge::mav::tlog::TlogReader;
use aero_controller::daemon::params::param_defs;
use aero_tests::mav::*;

/// MAVProxy's own protocol patience: with its default modules it tries MAVLink FTP
/// for parameters first, and a vehicle that does not NAK FTP costs seconds of
/// retries before the fallback. Measured from its "Detected vehicle" line.
const PARAMS_WITHIN: Duration = Duration::from_secs(5);

#[test]
fn mavproxy_with_default_modules_fetches_the_whole_parameter_list() {
    require_pymavlink();
    let d = Daemon::start(&[]);
    let dir = temp_path("mavproxy");
    std::fs::create_dir_all(&dir).unwrap();
    let mut child = Command::new("mavproxy.py")
        .arg(format!("--master={}", d.gcs()))
        .arg("--non-interactive")
        .arg(format!("--state-basedir={}", dir.display()))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("mavproxy.py not found: python3 -m pip install -r tests/requirements.txt");
    let want = param_defs(&daemon_config(""));
    let needle = format!("Received {} parameters", want.len());
    let (tx, rx) = mpsc::channel();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut seen = Vec::new();
    let end = std::time::Instant::now() + Duration::from_secs(60);
    let mut found = false;
    let mut detected = None;
    let mut took = None;
    while let Some(left) = end.checked_duration_since(std::time::Instant::now()) {
        match rx.recv_timeout(left) {
            Ok(l) => {
                if detected.is_none() && l.contains("Detected vehicle") {
                    detected = Some(std::time::Instant::now());
                }
                found = l.contains(&needle);
                seen.push(l);
                if found {
                    took = detected.map(|t| t.elapsed());
                    break;
                }
            }
            Err(_) => break,
        }
    }
    let seen = seen.join("\n");
    assert!(found, "MAVProxy never said '{needle}':\n{seen}");
    let took = took.unwrap_or_else(|| panic!("no 'Detected vehicle' line:\n{seen}"));
    assert!(
        took <= PARAMS_WITHIN,
        "parameters took {took:?} after the vehicle was detected (FTP not NAKed?):\n{seen}"
    );
    // What its default modules announce on a vehicle without a fence or a home.
    for bad in ["fence breach", "unsupported"] {
        assert!(!seen.contains(bad), "MAVProxy said '{bad}':\n{seen}");
    }

    // It writes what it fetched to mav.parm right after: every name with its value.
    let mut text = String::new();
    for _ in 0..100 {
        text = find(&dir, "mav.parm")
            .and_then(|p| std::fs::read_to_string(p).ok())
            .unwrap_or_default();
        if text.lines().count() >= want.len() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = child.kill();
    let _ = child.wait();
    for p in &want {
        assert_parm(&text, &p.name, p.value);
    }
    let s = d.stop();
    assert_eq!(s["state"], "ARMED", "{s}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn find(dir: &std::path::Path, name: &str) -> Option<std::path::PathBuf> {
    aero_tests::procs::files_under(dir)
        .into_iter()
        .find(|p| p.file_name().is_some_and(|f| f == name))
}

#[test]
fn daemon_tlog_is_read_by_pymavlink_with_timestamps_intact() {
    let tlog = temp_path("run").with_extension("tlog");
    let d = Daemon::start(&["--tlog", tlog.to_str().unwrap()]);
    let started = d.started_us as f64 * 1e-6;
    // Inbound traffic too: the tlog holds both directions.
    let r = client(&d.gcs(), &["set", "REF_P_AMP", "0.05"]);
    assert!((r["value"].as_f64().unwrap() - 0.05).abs() < 1e-6, "{r}");
    let r = client(&d.gcs(), &["observe", "--seconds", "1"]);
    assert!(r["counts"]["ATTITUDE"].as_u64().unwrap() > 20, "{r}");
    let s = d.stop();
    let stopped = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    assert_eq!(s["state"], "ARMED", "{s}");

    let t = run_py(
        "tlog_read.py",
        &[tlog.to_str().unwrap()],
        Duration::from_secs(60),
    );
    assert_eq!(t["bad"], 0, "{t}");
    assert_eq!(t["monotonic"], true, "{t}");
    let (first, last) = (t["first"].as_f64().unwrap(), t["last"].as_f64().unwrap());
    assert!(
        started <= first && first <= last && last <= stopped,
        "timestamps {first}..{last} outside the run {started}..{stopped}: {t}"
    );
    let device = s["device_time_s"].as_f64().unwrap();
    assert!(
        last - first >= 0.5 * device,
        "tlog spans {} s of a {device} s run",
        last - first
    );
    assert!(t["counts"]["HEARTBEAT"].as_u64().unwrap() >= 2, "{t}");
    // What the vehicle sent, independent of how fast any client reads: the default
    // 50 Hz ATTITUDE stream.
    let att = t["counts"]["ATTITUDE"].as_f64().unwrap() / (last - first);
    assert!(
        (35.0..=65.0).contains(&att),
        "ATTITUDE at {att:.1} Hz in the tlog: {t}"
    );
    eprintln!("ATTITUDE in the daemon's tlog: {att:.1} Hz");
    assert!(t["by_src"]["1"].as_u64().unwrap() > 0, "{t}");
    assert!(
        t["by_src"]["255"].as_u64().unwrap() > 0,
        "the client's frames: {t}"
    );
    assert_eq!(t["param_sets"][0][0], "REF_P_AMP", "{t}");

    // Our own reader agrees record for record.
    let ours: Vec<_> = TlogReader::open(&tlog)
        .unwrap()
        .collect::<Result<_, _>>()
        .expect("the daemon's tlog reads back");
    let total: u64 = t["counts"]
        .as_object()
        .unwrap()
        .values()
        .filter_map(|v| v.as_u64())
        .sum();
    assert_eq!(ours.len() as u64, total, "{t}");
    let _ = std::fs::remove_file(&tlog);
}
