//! Acceptance: the base station records what it receives to MCAP; the file
//! opens with the Python `mcap` reader (another implementation than ours)
//! and lists the expected channels and Foxglove schemas; and
//! `demine replay FILE --method wiener` feeds it back through a fresh base
//! station that finds the same target and reconstructs it again.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::base::{Harness, alarm, l_scan, telemetry_body, test_config};
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{Message, TargetReport};
use serde_json::Value;

/// A venv with the Python `mcap` reader, created once under the target dir.
fn python_env() -> PathBuf {
    common::python_venv("py-mcap-venv", &["mcap==1.6.0"])
}

/// Lists channels with their encoding, schema and message count, and the
/// first JSON message of each JSON channel, as one JSON document.
const LIST_CHANNELS: &str = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    out = {}
    for schema, channel, message in reader.iter_messages():
        c = out.setdefault(channel.topic, {
            "encoding": channel.message_encoding,
            "schema": schema.name if schema else None,
            "schema_encoding": schema.encoding if schema else None,
            "count": 0,
        })
        c["count"] += 1
        if channel.message_encoding == "json" and "first" not in c:
            c["first"] = json.loads(message.data)
    print(json.dumps({"channels": out, "message_count": summary.statistics.message_count}))
"#;

fn recording_of(data_dir: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(data_dir.join("recordings"))
        .expect("a recordings folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    files[0].clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recordings_open_in_python_and_replay_with_another_method() {
    let py = tokio::task::spawn_blocking(python_env)
        .await
        .expect("python env");
    let cfg = test_config("mcap");
    let (origin, base_id) = (cfg.origin, cfg.base_id.clone());
    let h = Harness::start(cfg).await;
    let targets = h
        .robot
        .declare_subscriber(keys::target_key(&base_id))
        .await
        .expect("target subscriber");

    // A short day: telemetry, an alarm and its shape scan.
    let scan = l_scan(0);
    let (lat, lon) = origin.to_wgs84(scan.x_m, scan.y_m);
    let mut t = telemetry("r1", lat, lon);
    for i in 0..5 {
        if let Message::Telemetry(tm) = &mut t {
            tm.seq = i;
            tm.t_s = i as f64;
        }
        h.send("r1", RobotTopic::Telemetry, &t).await;
    }
    h.send("r1", RobotTopic::Alarm, &alarm("r1", 1, scan.x_m, scan.y_m))
        .await;
    scan.publish(&h, "r1", 1).await;
    let fut = async {
        loop {
            let s = targets.recv_async().await.expect("subscriber");
            if let Ok(Message::Target(TargetReport { shape: Some(_), .. })) =
                demine_link::decode_sample(&s)
            {
                return;
            }
        }
    };
    tokio::time::timeout(Duration::from_secs(60), fut)
        .await
        .expect("a reconstruction in time");
    // Every batch is recorded on arrival, before it is stored: once all are
    // stored, all are in the recording (the reconstruction may come earlier).
    h.wait_metric("demine_samples_stored_total", scan.samples.len() as u64)
        .await;
    let data_dir = h.stop().await;
    let file = recording_of(&data_dir);

    // The Python reader opens it and sees every stream.
    let out = Command::new(&py)
        .arg("-c")
        .arg(LIST_CHANNELS)
        .arg(&file)
        .output()
        .expect("run python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python mcap reader failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let listing: Value = serde_json::from_str(&stdout).expect("python printed JSON");
    let channels = &listing["channels"];
    let raw = |topic: RobotTopic| keys::robot_key("r1", topic);
    for (topic, encoding, schema) in [
        (raw(RobotTopic::Telemetry), "cbor", Value::Null),
        (raw(RobotTopic::Detector), "cbor", Value::Null),
        (raw(RobotTopic::Alarm), "cbor", Value::Null),
        (raw(RobotTopic::Scan), "cbor", Value::Null),
        (keys::target_key(&base_id), "cbor", Value::Null),
        (
            format!("{}/fix", raw(RobotTopic::Telemetry)),
            "json",
            "foxglove.LocationFix".into(),
        ),
        (
            format!("{}/fix", raw(RobotTopic::Alarm)),
            "json",
            "foxglove.LocationFix".into(),
        ),
        (
            format!("{}/geojson", keys::target_key(&base_id)),
            "json",
            "foxglove.GeoJSON".into(),
        ),
    ] {
        let c = &channels[&topic];
        assert_eq!(c["encoding"], encoding, "{topic}: {listing}");
        assert_eq!(c["schema"], schema, "{topic}: {listing}");
        assert!(c["count"].as_u64().unwrap_or(0) > 0, "{topic}");
    }
    let batches = scan.samples.len().div_ceil(100) as u64;
    assert_eq!(channels[&raw(RobotTopic::Detector)]["count"], batches);
    assert_eq!(channels[&raw(RobotTopic::Telemetry)]["count"], 5);
    let fix = &channels[&format!("{}/fix", raw(RobotTopic::Telemetry))]["first"];
    assert!((fix["latitude"].as_f64().unwrap_or(0.0) - lat).abs() < 1e-9);
    assert!((fix["longitude"].as_f64().unwrap_or(0.0) - lon).abs() < 1e-9);
    let geo = &channels[&format!("{}/geojson", keys::target_key(&base_id))]["first"];
    let doc: Value = serde_json::from_str(geo["geojson"].as_str().unwrap_or("")).expect("geojson");
    assert_eq!(doc["type"], "FeatureCollection");

    // Replay the day with the paper's method into a new store.
    let db = data_dir.join("replayed.sqlite");
    let out = Command::new(env!("CARGO_BIN_EXE_demine"))
        .arg("replay")
        .arg(&file)
        .arg("--db")
        .arg(&db)
        .args(["--method", "wiener"])
        .output()
        .expect("run demine replay");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "replay failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for line in [
        "wiener method",
        &format!("samples stored     {}", scan.samples.len()),
        "targets            1",
        "reconstructions    1 (0 failed)",
    ] {
        assert!(stdout.contains(line), "{line:?} missing from:\n{stdout}");
    }
    let store = demine_basestation::store::Store::open(&db).expect("replayed store");
    assert_eq!(
        store.sample_count("r1").expect("count"),
        scan.samples.len() as u64
    );
    assert!(store.latest_reconstruction(1).expect("recon").is_some());
    // A second replay into the same store is refused, not merged.
    let again = Command::new(env!("CARGO_BIN_EXE_demine"))
        .arg("replay")
        .arg(&file)
        .arg("--db")
        .arg(&db)
        .output()
        .expect("run demine replay");
    assert!(!again.status.success());
    let _ = std::fs::remove_dir_all(&data_dir);
}

fn telemetry(robot_id: &str, lat_deg: f64, lon_deg: f64) -> Message {
    use demine_common::geometry::Pose2;
    use demine_common::protocol::Telemetry;
    Message::Telemetry(Telemetry {
        t_s: 0.0,
        seq: 0,
        pose: Pose2 {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        },
        lat_deg,
        lon_deg,
        speed_mps: 0.3,
        ..telemetry_body(robot_id)
    })
}
