//! Several ground clients at once: `aero run` started with its defaults serves the
//! shared endpoint (tcpin:127.0.0.1:5760), and `aero ground watch`, `aero ground
//! params` and MAVProxy use it together (`aero ground` finds it by itself). Two
//! vehicles on one system id are warned about on both sides.

use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use aero_bridge::mav::SHARED_PORT;
use aero_tests::mav::{daemon_config, require_pymavlink, temp_path};
use aero_tests::procs::{Proc, free_udp_port};

const PATIENCE: Duration = Duration::from_secs(60);

fn wait_until(what: &str, mut ok: impl FnMut() -> bool) {
    let end = Instant::now() + PATIENCE;
    while !ok() {
        assert!(Instant::now() < end, "no {what} within {PATIENCE:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `mavproxy.py --master=tcp:127.0.0.1:5760 --non-interactive --state-basedir=DIR`:
/// its lines, as they come.
fn mavproxy(dir: &std::path::Path) -> (std::process::Child, mpsc::Receiver<String>) {
    let mut child = Command::new("mavproxy.py")
        .arg(format!("--master=tcp:127.0.0.1:{SHARED_PORT}"))
        .arg("--non-interactive")
        .arg(format!("--state-basedir={}", dir.display()))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("mavproxy.py not found: python3 -m pip install -r tests/requirements.txt");
    let (tx, rx) = mpsc::channel();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

#[test]
fn watch_params_and_mavproxy_share_one_daemon_started_with_its_defaults() {
    require_pymavlink();
    // `aero run` and nothing else: the built-in rig, udpout to QGC's port and
    // the shared endpoint.
    let daemon = Proc::spawn("aero", &["run"]);
    wait_until("shared endpoint", || {
        TcpStream::connect(("127.0.0.1", SHARED_PORT)).is_ok()
    });

    // 1. A live view that stays open through everything below.
    let watch = Proc::spawn("aero", &["ground", "watch", "--every", "0.5"]);
    watch.wait_for("a status line", PATIENCE, |out, _| out.contains("θ"));

    // 2. MAVProxy fetches the whole parameter list over the same endpoint.
    let dir = temp_path("shared-mavproxy");
    std::fs::create_dir_all(&dir).unwrap();
    let (mut proxy, lines) = mavproxy(&dir);
    let want = aero_controller::daemon::params::param_defs(&daemon_config(""));
    let needle = format!("Received {} parameters", want.len());
    let mut seen = Vec::new();
    let end = Instant::now() + PATIENCE;
    while !seen.iter().any(|l: &String| l.contains(&needle)) {
        let left = end.saturating_duration_since(Instant::now());
        match lines.recv_timeout(left) {
            Ok(l) => seen.push(l),
            Err(_) => panic!("MAVProxy never said {needle:?}:\n{}", seen.join("\n")),
        }
    }

    // 3. While both are connected: `aero ground params` and `get`, no --connect.
    let params = Proc::spawn("aero", &["ground", "params", "--json"]).wait_ok(PATIENCE);
    let v: serde_json::Value = serde_json::from_str(params.stdout.trim()).expect("params JSON");
    assert_eq!(v["count"], want.len(), "{v}");
    let k2 = want.iter().find(|p| p.name == "CTL_K2").unwrap().value;
    assert_eq!(v["params"]["CTL_K2"].as_f64().unwrap() as f32, k2, "{v}");
    let got = Proc::spawn("aero", &["ground", "get", "CTL_K2"]).wait_ok(PATIENCE);
    assert_eq!(got.stdout.trim(), format!("CTL_K2 = {k2}"));

    assert!(
        proxy.try_wait().unwrap().is_none(),
        "MAVProxy left:\n{}",
        seen.join("\n")
    );
    let _ = proxy.kill();
    let _ = proxy.wait();
    let watched = watch.terminate(PATIENCE);
    let views = watched
        .stdout
        .lines()
        .filter(|l| l.contains("ARMED"))
        .count();
    assert!(views >= 2, "watch showed too little:\n{}", watched.stdout);
    assert!(
        !watched.stderr.contains("two vehicles"),
        "one vehicle, no warning:\n{}",
        watched.stderr
    );

    // 4. A second `aero run` with its defaults: the port is taken, and by a
    // vehicle with the same system id; it says so and runs on without it.
    let second = Proc::spawn("aero", &["run", "--no-save"]);
    second.wait_for("the second vehicle's warning", PATIENCE, |_, err| {
        err.contains("another vehicle with system id 1 already serves the shared endpoint")
    });
    let second = second.terminate(PATIENCE);
    assert!(second.success, "{}", second.stderr);
    let first = daemon.terminate(PATIENCE);
    assert!(first.success, "{}", first.stderr);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_ground_station_hearing_two_vehicles_on_one_id_says_so() {
    let port = free_udp_port();
    let to = format!("udpout:127.0.0.1:{port}");
    let run = |_: u8| {
        Proc::spawn(
            "aero",
            &[
                "run",
                "--quiet",
                "--no-save",
                "--shared",
                "off",
                "--mavlink",
                &to,
            ],
        )
    };
    let (a, b) = (run(1), run(2));
    let watch = Proc::spawn(
        "aero",
        &[
            "ground",
            "watch",
            "--connect",
            &format!("udpin:127.0.0.1:{port}"),
            "--duration",
            "30",
        ],
    );
    watch.wait_for("the two-vehicles warning", PATIENCE, |out, err| {
        err.contains("two vehicles are sending as system 1")
            && out.contains("TWO VEHICLES ON THIS ID")
    });
    drop(watch);
    let _ = (a.terminate(PATIENCE), b.terminate(PATIENCE));
}

/// The shared endpoint signs as every other endpoint does: a change from a ground
/// station with the passphrase is applied over it, an unsigned one refused.
#[test]
fn the_shared_endpoint_is_signed_like_the_others() {
    let dir = aero_tests::procs::scratch("shared-signing");
    let pass = dir.join("aero.pass");
    std::fs::write(&pass, "shared secret\n").unwrap();
    let pass = pass.display().to_string();
    // Its own port: the default one belongs to the test above.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .unwrap()
        .port();
    let shared = format!("127.0.0.1:{port}");
    let to = format!("udpout:127.0.0.1:{}", free_udp_port());
    let daemon = Proc::spawn(
        "aero",
        &[
            "run",
            "--quiet",
            "--no-save",
            "--shared",
            &shared,
            "--mavlink",
            &to,
            "--signing-passphrase-file",
            &pass,
        ],
    );
    wait_until("the shared endpoint", || {
        TcpStream::connect(&shared).is_ok()
    });
    let connect = format!("tcpout:{shared}");
    let set = |value: &str, signed: bool| {
        let mut args = vec!["ground", "set", "CTL_K2", value, "--connect", &connect];
        if signed {
            args.extend(["--signing-passphrase-file", pass.as_str()]);
        }
        Proc::spawn("aero", &args).wait(PATIENCE)
    };
    let unsigned = set("8", false);
    assert!(
        !unsigned.success,
        "an unsigned change was applied: {}",
        unsigned.stdout
    );
    assert!(
        unsigned.stderr.contains("the vehicle refused"),
        "{}",
        unsigned.stderr
    );
    let signed = set("7.5", true);
    assert!(signed.success, "{}", signed.stderr);
    assert_eq!(signed.stdout.trim(), "CTL_K2 = 7.5 (applied)");
    assert!(daemon.terminate(PATIENCE).success);
    let _ = std::fs::remove_dir_all(&dir);
}
