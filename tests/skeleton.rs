//! End to end: the demo's simulated robot reaches the base station through
//! zenoh over TCP loopback; a separate zenoh client sees telemetry, detector
//! batches and an alarm on the documented keys; the dashboard and API serve
//! what was stored.

mod common;

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use demine::demo::{self, DemoOptions};
use demine_common::keys::{self, RobotTopic};

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn demo_publishes_every_kind_on_the_key_space() {
    let zport = common::free_port();
    let http = common::free_addr();
    let data_dir = common::temp_dir("skeleton");
    let opts = DemoOptions {
        headless: true,
        duration_s: Some(240.0),
        speedup: 200.0,
        http,
        zenoh_listen: format!("tcp/127.0.0.1:{zport}"),
        data_dir: Some(data_dir.clone()),
        ..DemoOptions::default()
    };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let demo = tokio::spawn(demo::run(opts, async move {
        let _ = stop_rx.await;
    }));

    // Wait for the router, then listen like any other client would.
    let session = common::wait_for(
        "the demo's zenoh router",
        Duration::from_secs(60),
        || async {
            let s = demine_link::ZenohSettings {
                mode: Some("client".into()),
                connect: vec![format!("tcp/127.0.0.1:{zport}")],
                ..Default::default()
            };
            demine_link::open(&s).await.ok()
        },
    )
    .await;
    let seen: Arc<Mutex<HashSet<(String, String)>>> = Arc::default();
    let mut subs = Vec::new();
    for topic in [
        RobotTopic::Telemetry,
        RobotTopic::Detector,
        RobotTopic::Alarm,
    ] {
        let seen = seen.clone();
        subs.push(
            session
                .declare_subscriber(keys::all_robots(topic))
                .callback(move |sample| {
                    let encoding = sample.encoding().to_string();
                    if let Ok(msg) = demine_link::decode_sample(&sample) {
                        let key_ok = keys::parse_robot_key(sample.key_expr().as_str())
                            .is_some_and(|(_, t)| t == topic);
                        if key_ok && encoding == "application/cbor" {
                            if let Ok(mut s) = seen.lock() {
                                s.insert((topic.as_str().to_string(), msg.kind().to_string()));
                            }
                        }
                    }
                })
                .await
                .expect("subscriber"),
        );
    }
    let want: HashSet<(String, String)> = [
        ("telemetry", "telemetry"),
        ("detector", "detector_batch"),
        ("alarm", "alarm"),
    ]
    .iter()
    .map(|(a, b)| (a.to_string(), b.to_string()))
    .collect();
    common::wait_for(
        "telemetry, detector and alarm messages",
        Duration::from_secs(180),
        || {
            let seen = seen.clone();
            let want = want.clone();
            async move { seen.lock().ok().filter(|s| want.is_subset(s)).map(|_| ()) }
        },
    )
    .await;

    // The base station stored the robot and a target, and serves the page.
    let (status, page) = common::http_get(http, "/").await;
    assert_eq!(status, 200);
    assert!(
        page.contains("<html") || page.contains("<!doctype html"),
        "{page}"
    );
    let (status, robots) = common::http_get(http, "/api/robots").await;
    assert_eq!(status, 200);
    assert!(robots.contains("husky-1"), "{robots}");
    let targets = common::wait_for("a stored target", Duration::from_secs(30), || async {
        let (s, body) = common::http_get(http, "/api/targets").await;
        (s == 200 && body.contains("target_id")).then_some(body)
    })
    .await;
    assert!(targets.contains("\"x_m\""), "{targets}");

    // The base station's own mission report, from its store, while the mission runs.
    let (status, live) = common::http_get(http, "/api/report").await;
    assert_eq!(status, 200, "{live}");
    let live: serde_json::Value = serde_json::from_str(&live).expect("the report is JSON");
    assert_eq!(live["robots"][0]["robot_id"], "husky-1", "{live}");
    assert!(live["coverage_fraction"].as_f64().is_some(), "{live}");

    drop(subs);
    let _ = session.close().await;
    let _ = stop_tx.send(());
    let report = tokio::time::timeout(Duration::from_secs(60), demo)
        .await
        .expect("demo stops in time")
        .expect("demo task")
        .expect("demo ran");
    assert!(
        report.targets_found.is_some_and(|n| n >= 1),
        "{}",
        report.table()
    );

    // The report's JSON keeps the contract automated checks read.
    let json = serde_json::to_value(&report).expect("the report serialises");
    for key in [
        "sim_time_s",
        "mission_complete",
        "field_area_m2",
        "coverage_fraction",
        "targets_total",
        "targets_found",
        "false_alarms",
        "wheel_incursions",
        "head_contacts",
        "head_height_mean_m",
        "head_height_max_m",
        "time_search_s",
        "time_shape_scan_s",
        "targets",
    ] {
        assert!(json.get(key).is_some(), "the report lacks {key}: {json}");
    }
    assert!(json["mission_complete"].is_boolean());
    let fraction = json["coverage_fraction"].as_f64().expect("a number");
    assert!((0.0..=1.0).contains(&fraction), "coverage {fraction}");
    let first = &json["targets"][0];
    for key in [
        "id",
        "truth_kind",
        "found",
        "class",
        "decision",
        "iou",
        "iou_pm2",
    ] {
        assert!(
            first.get(key).is_some(),
            "a target line lacks {key}: {first}"
        );
    }

    // The same mission told from the store alone, as for a real mission, agrees
    // with what the robots and the truth said.
    let scenario = demine_sim::load_scenario("demo-minefield").expect("scenario");
    let stored = demine::report::from_store(&data_dir.join("base.sqlite"), Some(&scenario))
        .expect("a report from the store");
    assert_eq!(
        stored.targets_found,
        report.targets_found,
        "{}",
        stored.table()
    );
    assert_eq!(
        stored.false_alarms,
        report.false_alarms,
        "{}",
        stored.table()
    );
    assert_eq!(stored.wheel_incursions, report.wheel_incursions);
    assert!(
        (stored.coverage_fraction - report.coverage_fraction).abs() < 0.02,
        "coverage {} from the store, {} from the robot",
        stored.coverage_fraction,
        report.coverage_fraction
    );
    let robots = demine::report::robots_table(&stored);
    assert!(robots.contains("husky-1"), "{robots}");
    let busy = |r: &demine::report::Report| r.time_search_s + r.time_shape_scan_s;
    assert!(
        (busy(&stored) - busy(&report)).abs() <= 5.0_f64.max(0.1 * busy(&report)),
        "search + scans {} s from the store, {} s from the robot",
        busy(&stored),
        busy(&report)
    );
}
