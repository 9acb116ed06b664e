//! Live plots and MCAP records: `aero run --foxglove` against a real WebSocket
//! client (`tests/python/foxglove_client.py`), the shipped Foxglove layout against
//! what the server advertises, and `aero run --record x.mcap` read by the Python
//! `mcap` package and replayed by `aero replay`.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use aero_controller::daemon::live;
use aero_controller::daemon::mcap_record;
use aero_tests::procs::{Proc, scratch};

/// Runs `tests/python/NAME` and parses the one JSON object it prints.
fn python(name: &str, args: &[&str]) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("python")
        .join(name);
    let out = Command::new("python3")
        .arg(&script)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 {}: {e}", script.display()));
    assert!(
        out.status.success(),
        "{name} {args:?} failed (pip install -r tests/requirements.txt?)\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{name}: not one JSON object ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// The shipped layout.
fn layout() -> serde_json::Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../contrib/foxglove/aero.json");
    let text = std::fs::read_to_string(&path).expect("contrib/foxglove/aero.json");
    serde_json::from_str(&text).expect("the layout is JSON")
}

/// Every message path the layout's panels use (`/topic.field.field`).
fn layout_paths() -> Vec<String> {
    let mut paths = Vec::new();
    for panel in layout()["configById"].as_object().unwrap().values() {
        if let Some(p) = panel["topicPath"].as_str() {
            paths.push(p.to_owned());
        }
        for p in panel["paths"].as_array().into_iter().flatten() {
            paths.push(p["value"].as_str().unwrap().to_owned());
        }
    }
    assert!(paths.len() > 10, "{paths:?}");
    paths
}

/// Whether `fields` (`a.b`) name a property of the JSON Schema `schema`.
fn in_schema(schema: &serde_json::Value, fields: &str) -> bool {
    fields
        .split('.')
        .filter(|f| !f.is_empty())
        .try_fold(schema, |s, f| s["properties"].get(f))
        .is_some()
}

/// Checks every path of the layout against advertised `(topic, schema)`s.
fn check_layout(advertised: &BTreeMap<String, serde_json::Value>) {
    for path in layout_paths() {
        let (topic, fields) = path.split_once('.').unwrap_or((&path, ""));
        let schema = advertised.get(topic).unwrap_or_else(|| {
            panic!(
                "the layout uses {topic} ({path}), which is not advertised: {:?}",
                advertised.keys()
            )
        });
        assert!(
            in_schema(schema, fields),
            "{path}: no field {fields} in {topic}'s schema {schema}"
        );
    }
}

#[test]
fn every_path_of_the_layout_is_a_field_of_a_live_topic() {
    let advertised: BTreeMap<String, serde_json::Value> = live::TOPICS
        .iter()
        .zip(live::schemas())
        .map(|(t, s)| (t.name.to_owned(), serde_json::from_slice(&s).unwrap()))
        .collect();
    check_layout(&advertised);
    // A field no topic has is told apart.
    assert!(!in_schema(&advertised["/aero/loop"], "kpp_sigma"));
    assert!(in_schema(&advertised["/aero/identification"], "k_pp.sigma"));
}

#[test]
fn a_websocket_client_sees_the_topics_and_the_gains_converge_to_the_rigs_truth() {
    let run = Proc::aero_run("sim", &["--foxglove", "127.0.0.1:0"]);
    run.wait_for("the foxglove event", Duration::from_secs(60), |out, _| {
        out.contains("\"event\":\"foxglove\"")
    });
    let address = run.events("foxglove")[0]["address"]
        .as_str()
        .unwrap()
        .to_owned();
    assert!(
        address.starts_with("127.0.0.1:") && !address.ends_with(":0"),
        "{address}"
    );
    let r = python(
        "foxglove_client.py",
        &["--url", &format!("ws://{address}"), "--seconds", "150"],
    );
    let exited = run.terminate(Duration::from_secs(30));
    assert_eq!(r["subprotocol"], "foxglove.sdk.v1", "{r}");
    // Read-only: no capability, and what a client tried was refused.
    assert_eq!(
        r["server_info"]["capabilities"],
        serde_json::json!([]),
        "{r}"
    );
    let refused = r["statuses"].as_array().unwrap();
    assert!(
        refused.iter().filter(|s| s["level"] == 2).count() >= 2,
        "publishing and parameters were not refused: {r}"
    );
    // Every live topic, with its schema; the layout's paths among them.
    let mut advertised = BTreeMap::new();
    for c in r["channels"].as_array().unwrap() {
        assert_eq!(c["encoding"], "json", "{c}");
        assert_eq!(c["schemaEncoding"], "jsonschema", "{c}");
        advertised.insert(c["topic"].as_str().unwrap().to_owned(), c["schema"].clone());
    }
    for (topic, schema) in live::TOPICS.iter().zip(live::schemas()) {
        let want: serde_json::Value = serde_json::from_slice(&schema).unwrap();
        assert_eq!(advertised.get(topic.name), Some(&want), "{}", topic.name);
    }
    check_layout(&advertised);
    for topic in live::TOPICS {
        assert!(
            r["counts"][topic.name].as_u64().unwrap_or(0) > 0,
            "no {} message: {r}",
            topic.name
        );
    }
    // The gains converge to the built-in rig's truth while the client watches.
    let truth = aero_sim_device::config::RigConfig::default().truth;
    let id = r["identification"].as_array().unwrap();
    let (first, last) = (&id[0], id.last().unwrap());
    assert_eq!(last["verdict"], "identified", "{r}");
    for (key, truth) in [("k_pp", truth.k_pp), ("k_yy", truth.k_yy)] {
        let at = |m: &serde_json::Value| m[key]["value"].as_f64().unwrap();
        let err = |m: &serde_json::Value| (at(m) - truth).abs() / truth;
        assert!(
            err(last) < 0.03,
            "{key} {} against the truth {truth}: {r}",
            at(last)
        );
        assert!(
            err(first) > 2.0 * err(last),
            "{key} did not converge: {} then {}: {r}",
            at(first),
            at(last)
        );
        // The filter's σ of an identified gain is published beside it (it does not
        // shrink over a run: the gains' process noise holds it up).
        let sigma = m_sigma(last, key);
        assert!(sigma.is_finite() && sigma > 0.0, "{key}'s σ {sigma}: {r}");
    }
    assert!(r["loop_last"]["theta_ref"].is_number(), "{r}");
    // The summary counts what the server published.
    let summary = exited.json();
    assert!(
        summary["foxglove"]["published"].as_u64().unwrap() > 0,
        "{summary}"
    );
}

#[test]
fn an_mcap_record_has_every_topic_and_schema_and_replays_bit_for_bit() {
    let dir = scratch("mcap-record");
    let file = dir.join("x.mcap");
    let f = file.to_str().unwrap();
    let exited = Proc::aero_run("sim", &["--record", f, "--duration", "4"])
        .wait_ok(Duration::from_secs(120));
    let summary = exited.json();
    let rows = summary["records_written"].as_u64().unwrap();
    assert!(rows >= 3900, "{summary}");
    assert_eq!(summary["records_dropped"], 0, "{summary}");

    let r = python("mcap_read.py", &[f]);
    assert_eq!(r["has_summary"], true, "{r}");
    let mut want: Vec<(&str, &str)> = live::TOPICS
        .iter()
        .map(|t| (t.name, t.schema_name))
        .collect();
    want.push((mcap_record::RECORD.name, mcap_record::RECORD.schema_name));
    for (topic, schema) in want {
        let t = &r["topics"][topic];
        assert_eq!(t["schema_name"], schema, "{topic}: {r}");
        assert_eq!(t["schema_encoding"], "jsonschema", "{topic}: {r}");
        assert_eq!(t["message_encoding"], "json", "{topic}: {r}");
        assert!(t["count"].as_u64().unwrap() > 0, "{topic}: {r}");
        let mut fields: Vec<String> = t["first"].as_object().unwrap().keys().cloned().collect();
        fields.sort();
        let declared: Vec<String> = serde_json::from_value(t["schema_fields"].clone()).unwrap();
        assert!(
            fields.iter().all(|f| declared.contains(f)),
            "{topic}: {fields:?} not in {declared:?}"
        );
    }
    assert_eq!(r["topics"][mcap_record::RECORD.name]["count"], rows, "{r}");
    let meta = r["metadata"].as_array().unwrap();
    assert!(
        meta.len() >= 3 && meta.iter().all(|m| m == mcap_record::SIDECAR),
        "{r}"
    );

    let replay = Proc::spawn("aero", &["replay", f, "--json"]).wait_ok(Duration::from_secs(120));
    let v = replay.json();
    assert_eq!(v["first_difference"], serde_json::Value::Null, "{v}");
    assert_eq!(v["samples"], rows, "{v}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_mcap_record_cut_by_kill_9_is_read_up_to_its_last_whole_message() {
    let dir = scratch("mcap-kill");
    let file = dir.join("k.mcap");
    let f = file.to_str().unwrap();
    let run = Proc::aero_run("sim", &["--record", f]);
    // Some batches in the file, then the hardest stop.
    run.wait_for("a record of some size", Duration::from_secs(120), |_, _| {
        std::fs::metadata(&file).is_ok_and(|m| m.len() > 400_000)
    });
    run.signal("-KILL");
    let _ = run.wait(Duration::from_secs(30));
    let opened = mcap_record::open(&file).expect("a cut record opens");
    assert!(opened.cut, "a file without its footer is said cut");
    let rows: Vec<_> = opened.rows.map(Result::unwrap).collect();
    assert!(rows.len() > 100, "{}", rows.len());
    assert!(
        rows.windows(2).all(|w| w[1].sample == w[0].sample + 1),
        "a gap in the rows"
    );
    let replay = Proc::spawn("aero", &["replay", f, "--json"]).wait_ok(Duration::from_secs(120));
    let v = replay.json();
    assert_eq!(v["first_difference"], serde_json::Value::Null, "{v}");
    assert_eq!(v["samples"], rows.len() as u64, "{v}");
    assert!(replay.stderr.contains("no footer"), "{}", replay.stderr);
    std::fs::remove_dir_all(&dir).ok();
}

/// The σ a message of the identification topic gives `key`.
fn m_sigma(m: &serde_json::Value, key: &str) -> f64 {
    m[key]["sigma"].as_f64().unwrap_or(f64::NAN)
}
