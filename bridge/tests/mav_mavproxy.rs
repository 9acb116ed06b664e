//! MAVProxy, headless, fetches the whole parameter list from the vehicle.

mod mav_support;

use std::time::Duration;

use mav_support::*;
use tokio::io::AsyncBufReadExt;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mavproxy_fetches_every_parameter() {
    require_pymavlink();
    let v = TestVehicle::start(|_| {}).await;
    let dir = temp_path("mavproxy");
    std::fs::create_dir_all(&dir).unwrap();
    let mut child = tokio::process::Command::new("mavproxy.py")
        .arg(format!("--master={}", v.gcs()))
        .arg("--non-interactive")
        .arg(format!("--state-basedir={}", dir.display()))
        // Its default modules, as a user runs it: the param module fetches the
        // list on connect (after its FTP attempt, NAKed at once).
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .expect("mavproxy.py not found: python3 -m pip install -r tests/requirements.txt");
    let n = test_params().len();
    let want = format!("Received {n} parameters");
    let mut lines = tokio::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let mut seen = Vec::new();
    let found = tokio::time::timeout(Duration::from_secs(60), async {
        while let Ok(Some(l)) = lines.next_line().await {
            let hit = l.contains(&want);
            seen.push(l);
            if hit {
                return true;
            }
        }
        false
    })
    .await
    .unwrap_or(false);
    assert!(found, "MAVProxy never said '{want}':\n{}", seen.join("\n"));

    // It saves what it fetched right after saying so: every name with its value.
    let mut text = String::new();
    for _ in 0..100 {
        if let Some(parm) = walk(&dir)
            .into_iter()
            .find(|p| p.file_name().is_some_and(|f| f == "mav.parm"))
        {
            text = std::fs::read_to_string(parm).unwrap_or_default();
            if text.lines().count() >= n {
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let _ = child.kill().await;
    for p in test_params() {
        assert_parm(&text, &p.name, p.value);
    }
    v.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}
