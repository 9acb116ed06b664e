//! Shared by the MAVLink integration tests: a small real daemon stand-in around
//! `run_vehicle`, and a runner for the pymavlink client script.
#![allow(dead_code)]

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aero_bridge::mav::*;
use tokio::sync::oneshot;

pub use aero_test_support::py::*;

pub const KP_DEFAULT: f32 = 2.0;
pub const KPP_HAT: f32 = 0.0125;
/// What the stand-in daemon's board reads beyond the angles (a HIL link).
pub const BOARD: aero_bridge::rig::link::BoardReadings = aero_bridge::rig::link::BoardReadings {
    motor_current_a: [0.5, -0.25],
    axis_rate_rad_s: [1.5, -2.5],
    gyro_rad_s: [0.125, -0.5, 2.0],
};

pub fn test_params() -> Vec<ParamDef> {
    vec![
        ParamDef::new("KP_THETA", KP_DEFAULT, 0.0, 50.0, "pitch proportional gain"),
        ParamDef::new("KD_THETA", 0.8, 0.0, 20.0, "pitch derivative gain"),
        ParamDef::new("KP_PSI", 1.5, 0.0, 50.0, "yaw proportional gain"),
        ParamDef::new("KD_PSI", 0.6, 0.0, 20.0, "yaw derivative gain"),
        ParamDef::new("EKF_Q_THETA", 1e-4, 0.0, 1.0, "process noise"),
        ParamDef::new("VMAX", 12.0, 0.0, 24.0, "voltage limit"),
        ParamDef::new("REF_AMPLITUDE_16", 0.3, 0.0, 1.0, "a 16-char name"),
    ]
}

/// A UDP port nobody listens on right now (race-free enough for tests: the kernel
/// does not hand the same ephemeral port out again immediately).
pub fn free_udp_port() -> u16 {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind ephemeral");
    s.local_addr().unwrap().port()
}

pub struct TestVehicle {
    pub port: u16,
    pub counters: Arc<VehicleCounters>,
    pub arm_allowed: Arc<AtomicBool>,
    pub arms_seen: Arc<AtomicU32>,
    pub sets_seen: Arc<Mutex<Vec<(String, f32)>>>,
    pub state: Arc<Mutex<VehicleState>>,
    stop: Option<oneshot::Sender<()>>,
    vehicle: Option<tokio::task::JoinHandle<Result<(), MavError>>>,
    daemon: tokio::task::JoinHandle<()>,
}

impl TestVehicle {
    /// A vehicle publishing to `udpout:127.0.0.1:PORT`; `tweak` may change the config.
    pub async fn start(tweak: impl FnOnce(&mut VehicleConfig)) -> Self {
        let port = free_udp_port();
        let mut cfg = VehicleConfig {
            endpoints: vec![format!("udpout:127.0.0.1:{port}").into()],
            ..Default::default()
        };
        tweak(&mut cfg);
        let (mut daemon, links) = channels(Telemetry::default());
        let vehicle = MavVehicle::bind(cfg, test_params())
            .await
            .expect("bind vehicle");
        let counters = vehicle.counters();
        let (stop, stopped) = oneshot::channel::<()>();
        let vehicle = tokio::spawn(vehicle.run(links, async {
            let _ = stopped.await;
        }));
        let arm_allowed = Arc::new(AtomicBool::new(true));
        let arms_seen = Arc::new(AtomicU32::new(0));
        let sets_seen = Arc::new(Mutex::new(Vec::new()));
        let state = Arc::new(Mutex::new(VehicleState::Disarmed));
        let (aa, seen, sets, st) = (
            arm_allowed.clone(),
            arms_seen.clone(),
            sets_seen.clone(),
            state.clone(),
        );
        // The daemon stand-in: a 200 Hz loop that publishes and drains requests
        // between "samples", like the real one will.
        let daemon = tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(5));
            let t0 = tokio::time::Instant::now();
            let mut seq = 0u64;
            loop {
                tick.tick().await;
                while let Ok(req) = daemon.requests.try_recv() {
                    let mut s = st.lock().unwrap();
                    match req {
                        Request::SetParam { name, value, reply } => {
                            sets.lock().unwrap().push((name.clone(), value));
                            let r = if *s == VehicleState::Armed && name == "VMAX" {
                                Err("unsafe while armed".to_owned())
                            } else {
                                Ok(value)
                            };
                            let _ = reply.send(r);
                        }
                        Request::Arm { reply } => {
                            seen.fetch_add(1, Ordering::SeqCst);
                            if aa.load(Ordering::SeqCst) {
                                *s = VehicleState::Armed;
                                let _ = daemon
                                    .status
                                    .try_send(StatusText::new(Severity::Notice, "ARMED by ground"));
                                let _ = reply.send(Ok(()));
                            } else {
                                let _ = reply.send(Err("rig link not healthy".into()));
                            }
                        }
                        Request::Disarm { reply } => {
                            *s = VehicleState::Disarmed;
                            let _ = daemon
                                .status
                                .try_send(StatusText::new(Severity::Notice, "DISARMED by ground"));
                            let _ = reply.send(Ok(()));
                        }
                        Request::SaveParams { reply } => {
                            let _ = reply.send(Ok(()));
                        }
                    }
                }
                seq += 1;
                let t = t0.elapsed().as_secs_f64();
                let state = *st.lock().unwrap();
                daemon.telemetry.send_replace(Telemetry {
                    seq,
                    t_s: t,
                    state,
                    theta: 0.2 * (t as f32).sin(),
                    theta_dot: 0.2 * (t as f32).cos(),
                    psi: 0.1 * t as f32,
                    psi_dot: 0.1,
                    theta_ref: 0.25,
                    psi_ref: -0.5,
                    kpp_hat: KPP_HAT,
                    kyy_hat: 0.02,
                    vp: 3.0,
                    vy: -1.5,
                    ekf_trace_p: 0.001,
                    link: RigLinkHealth {
                        frames_in: seq * 99,
                        frames_out: seq * 100,
                        crc_errors: seq / 10,
                        framing_errors: 0,
                        drops: seq - seq / 10,
                    },
                    loop_p99_us: 150.0,
                    loop_period_us: 1000.0,
                    identification: None,
                    motor_current_a: None,
                    stale: false,
                    board: Some(BOARD),
                });
            }
        });
        Self {
            port,
            counters,
            arm_allowed,
            arms_seen,
            sets_seen,
            state,
            stop: Some(stop),
            vehicle: Some(vehicle),
            daemon,
        }
    }

    /// The connection string a ground station uses to hear this vehicle.
    pub fn gcs(&self) -> String {
        format!("udpin:127.0.0.1:{}", self.port)
    }

    pub async fn stop(mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(v) = self.vehicle.take() {
            v.await.expect("vehicle task").expect("vehicle run");
        }
        self.daemon.abort();
    }
}

impl Drop for TestVehicle {
    fn drop(&mut self) {
        self.daemon.abort();
        if let Some(v) = &self.vehicle {
            v.abort();
        }
    }
}

/// Runs `python3 tests/python/<script> ARGS…` with a timeout and parses its one JSON line.
pub async fn run_py(script_name: &str, args: &[String], timeout: Duration) -> serde_json::Value {
    require_pymavlink();
    let mut cmd = tokio::process::Command::new("python3");
    cmd.arg(script(script_name)).args(args).kill_on_drop(true);
    let out = tokio::time::timeout(timeout, cmd.output())
        .await
        .unwrap_or_else(|_| panic!("{script_name} {args:?} did not finish in {timeout:?}"))
        .expect("spawn python3");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{script_name} {args:?} failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    json_line(script_name, &stdout, &stderr)
}

/// Runs the pymavlink client against `conn`.
/// What pymavlink reads in the tlog at `path` (`tlog_read.py`).
pub async fn tlog_read(path: &std::path::Path) -> serde_json::Value {
    run_py(
        "tlog_read.py",
        &[path.display().to_string()],
        Duration::from_secs(30),
    )
    .await
}

pub async fn client(conn: &str, args: &[&str]) -> serde_json::Value {
    let mut a = vec!["--connect".to_owned(), conn.to_owned()];
    a.extend(args.iter().map(|s| s.to_string()));
    run_py("mav_client.py", &a, Duration::from_secs(40)).await
}
