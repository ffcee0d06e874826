//! Acceptance tests of the base station through its public interfaces only:
//! fake robots publish on zenoh (loopback, ports chosen at run time), the
//! test reads back over HTTP and zenoh. Covers ingest, merging two robots'
//! alarms into one target, the reconstruction published on
//! `demine/base/{base_id}/target`, a decision reaching the robot and its ack
//! being recorded, "avoid" passed at once to a robot alarming on another robot's
//! target, to a later alarm on an avoided target, to one raised inside that
//! target's scan and to one near its reconstructed outline (however far from its
//! alarms), a strip fit under way not holding back the next scan's decision,
//! login and roles, the GeoJSON export, and JSON errors.

mod common;

use std::time::Duration;

use common::base::{
    Harness, OPERATOR, VIEWER, alarm, l_scan, line_samples, scripted_scan, test_config,
};
use demine_basestation::store::Store;
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{
    CommandAck, CommandAction, Decision, DetectorBatch, Message, TargetReport,
};
use serde_json::Value;

/// Matches a decision command for the robot's alarm `robot_alarm`, for
/// [`next_matching`]: its command id, decision and who issued it.
fn decision_of(robot_alarm: u64) -> impl FnMut(Message) -> Option<(u64, Decision, String)> {
    move |m: Message| match m {
        Message::Command(c) => match c.action {
            CommandAction::Decision { alarm_id, decision } if alarm_id == robot_alarm => {
                Some((c.cmd_id, decision, c.issued_by))
            }
            _ => None,
        },
        _ => None,
    }
}

/// Waits for the next message on a subscriber that satisfies `want`.
async fn next_matching<T>(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    what: &str,
    mut want: impl FnMut(Message) -> Option<T>,
) -> T {
    let fut = async {
        loop {
            let sample = sub.recv_async().await.expect("subscriber open");
            if let Ok(msg) = demine_link::decode_sample(&sample) {
                if let Some(v) = want(msg) {
                    return v;
                }
            }
        }
    };
    tokio::time::timeout(Duration::from_secs(60), fut)
        .await
        .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
}

fn json(body: &str) -> Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("not JSON ({e}): {body}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ingest_merge_reconstruct_decide_and_ack() {
    let mut cfg = test_config("accept-flow");
    // Smaller than the L is long, so an alarm can lie beyond it and near the outline.
    cfg.merge_radius_m = 0.4;
    let merge_radius_m = cfg.merge_radius_m;
    let base_id = cfg.base_id.clone();
    let origin = cfg.origin;
    let h = Harness::start(cfg).await;
    let targets_sub = h
        .robot
        .declare_subscriber(keys::target_key(&base_id))
        .await
        .expect("target subscriber");
    let cmd_r1 = h
        .robot
        .declare_subscriber(keys::robot_key("r1", RobotTopic::Cmd))
        .await
        .expect("cmd subscriber");
    let cmd_r2 = h
        .robot
        .declare_subscriber(keys::robot_key("r2", RobotTopic::Cmd))
        .await
        .expect("cmd subscriber");

    // Two robots alarm on the same object, 22 cm apart: one target.
    let scan = l_scan(0);
    h.send("r1", RobotTopic::Alarm, &alarm("r1", 1, scan.x_m, scan.y_m))
        .await;
    h.send(
        "r2",
        RobotTopic::Alarm,
        &alarm("r2", 4, scan.x_m + 0.2, scan.y_m + 0.1),
    )
    .await;
    h.wait_metric("demine_alarms_filed_total", 2).await;
    let (status, body) = common::http_get(h.http, "/api/targets").await;
    assert_eq!(status, 200, "{body}");
    let targets = json(&body)["targets"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert_eq!(targets.len(), 1, "two alarms 22 cm apart merge: {body}");
    let target_id = targets[0]["target_id"].as_i64().expect("target id");
    let (_, body) = common::http_get(h.http, &format!("/api/targets/{target_id}")).await;
    let robots: Vec<String> = json(&body)["alarms"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|x| x["robot_id"].as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default();
    assert_eq!(robots.len(), 2, "{body}");
    assert!(robots.contains(&"r1".into()) && robots.contains(&"r2".into()));
    // r2 alarmed on an object r1 alarmed on first: r2 keeps clear at once instead of
    // scanning it too.
    let (_, d, by) = next_matching(&cmd_r2, "r2's keep-clear", decision_of(4)).await;
    assert_eq!((d, by.as_str()), (Decision::Avoid, "another robot's alarm"));

    // Ingest: r1's shape scan arrives; every sample is stored once.
    scan.publish(&h, "r1", 1).await;
    let report: TargetReport = next_matching(&targets_sub, "a reconstruction", |m| match m {
        Message::Target(t) if t.shape.is_some() => Some(t),
        _ => None,
    })
    .await;
    assert_eq!(report.target_id as i64, target_id);
    assert_eq!(report.base_id, base_id);
    assert_eq!(report.alarms.len(), 2, "{report:?}");
    assert_eq!(
        h.metric("demine_samples_stored_total").await,
        scan.samples.len() as u64
    );
    // The sheet estimate is stored first; where the strip primitives fit better their
    // drawing follows it (see `an_e_is_decided_on_its_first_shape_and_redrawn_by_its_strips`).
    let recons = h.metric("demine_reconstructions_total").await;
    assert!((1..=2).contains(&recons), "{recons} reconstructions");
    let (status, _) =
        common::http_get(h.http, &format!("/api/targets/{target_id}/image.png")).await;
    assert_eq!(status, 200);
    let (_, cov) = common::http_get(h.http, "/api/coverage").await;
    assert!(
        !json(&cov)["cells"]
            .as_array()
            .map(Vec::is_empty)
            .unwrap_or(true)
    );

    // A decision reaches both robots that alarmed on the target.
    let path = format!("/api/targets/{target_id}/decision");
    let avoid = r#"{"decision":"avoid","note":"L shape"}"#;
    let op = h.login(OPERATOR).await;
    let (status, body) = common::http(h.http, "POST", &path, Some(avoid), Some(&op)).await;
    assert_eq!(status, 200, "{body}");
    let (cmd1, d1, by) = next_matching(&cmd_r1, "r1's decision", decision_of(1)).await;
    let (_, d2, _) = next_matching(&cmd_r2, "r2's decision", decision_of(4)).await;
    assert_eq!((d1, d2), (Decision::Avoid, Decision::Avoid));
    assert_eq!(by, OPERATOR.0);
    let decided: TargetReport = next_matching(&targets_sub, "the decided report", |m| match m {
        Message::Target(t) if t.decision.is_some() => Some(t),
        _ => None,
    })
    .await;
    assert_eq!(decided.decision, Some(Decision::Avoid));

    // The robot's ack is recorded against the command.
    h.send(
        "r1",
        RobotTopic::Ack,
        &Message::CommandAck(CommandAck {
            robot_id: "r1".into(),
            cmd_id: cmd1,
            accepted: true,
            detail: "holding clear".into(),
            t_s: 120.0,
        }),
    )
    .await;
    h.wait_metric("demine_acks_received_total", 1).await;
    let reader = Store::open(&h.data_dir.join("base.sqlite")).expect("open the store");
    assert_eq!(reader.command_ack("r1", cmd1).expect("ack"), Some(true));
    assert_eq!(reader.decisions(target_id).expect("decisions").len(), 1);

    // A later alarm on the avoided target (a repeat over the same object) is avoided
    // at once, without a scan or a second decision of its own.
    h.send(
        "r1",
        RobotTopic::Alarm,
        &alarm("r1", 7, scan.x_m + 0.1, scan.y_m - 0.1),
    )
    .await;
    let (_, d7, by7) = next_matching(&cmd_r1, "the standing decision", decision_of(7)).await;
    assert_eq!((d7, by7.as_str()), (Decision::Avoid, "standing decision"));
    assert_eq!(reader.decisions(target_id).expect("decisions").len(), 1);

    // r2 alarms 0.25 m out from the reconstructed L's corner farthest from the
    // target's position, more than the merge radius from it: within the outline's
    // reach, so the same target, and the standing "avoid" reaches r2 at once.
    // The target's position is the mean of its alarms (1, 4 and 7).
    let (tx, ty) = (scan.x_m + 0.1, scan.y_m);
    let outline = &report.shape.as_ref().expect("a shape").outline;
    let corner = outline
        .iter()
        .flatten()
        .flatten()
        .copied()
        .max_by(|a, b| {
            (a[0] - tx)
                .hypot(a[1] - ty)
                .total_cmp(&(b[0] - tx).hypot(b[1] - ty))
        })
        .expect("an outline point");
    let r = (corner[0] - tx).hypot(corner[1] - ty);
    let (x, y) = (
        corner[0] + 0.25 * (corner[0] - tx) / r,
        corner[1] + 0.25 * (corner[1] - ty) / r,
    );
    assert!(
        r + 0.25 > merge_radius_m,
        "{} m: inside the merge radius anyway",
        r + 0.25
    );
    h.send("r2", RobotTopic::Alarm, &alarm("r2", 11, x, y))
        .await;
    let (_, d11, by11) = next_matching(&cmd_r2, "the outline's reach", decision_of(11)).await;
    assert_eq!((d11, by11.as_str()), (Decision::Avoid, "standing decision"));
    let (_, body) = common::http_get(h.http, "/api/targets").await;
    assert_eq!(
        json(&body)["targets"].as_array().map(Vec::len),
        Some(1),
        "{body}"
    );

    // An alarm r1 raised inside its own scan of alarm 1 (a wire loop's far side),
    // 0.8 m away, beyond the merge radius: filed under the same target, and the
    // standing "avoid" reaches it at once. Without the scan's name it is a target
    // of its own.
    let far_side = Message::Alarm(demine_common::protocol::Alarm {
        part_of: Some(1),
        ..match alarm("r1", 8, scan.x_m + 0.8, scan.y_m) {
            Message::Alarm(a) => a,
            other => panic!("{other:?}"),
        }
    });
    h.send("r1", RobotTopic::Alarm, &far_side).await;
    let (_, d8, by8) = next_matching(&cmd_r1, "the loop's far side", decision_of(8)).await;
    assert_eq!((d8, by8.as_str()), (Decision::Avoid, "standing decision"));
    h.send(
        "r1",
        RobotTopic::Alarm,
        &alarm("r1", 9, scan.x_m - 0.8, scan.y_m),
    )
    .await;
    // "Received" counts an alarm as it arrives; "filed" once it is under a target.
    h.wait_metric("demine_alarms_filed_total", 6).await;
    let (_, body) = common::http_get(h.http, "/api/targets").await;
    let targets = json(&body)["targets"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert_eq!(targets.len(), 2, "{body}");
    let (_, body) = common::http_get(h.http, &format!("/api/targets/{target_id}")).await;
    let ids: Vec<i64> = json(&body)["alarms"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x["alarm_id"].as_i64()).collect())
        .unwrap_or_default();
    assert!(ids.contains(&8) && !ids.contains(&9), "{body}");

    // GeoJSON export (RFC 7946): lon/lat near the configured origin, closed rings.
    let reply = common::request(h.http, "GET", "/api/export.geojson", None, None, None).await;
    assert_eq!(reply.status, 200);
    assert!(
        reply.content_type.starts_with("application/geo+json"),
        "{}",
        reply.content_type
    );
    let geo = json(&reply.body);
    assert_eq!(geo["type"], "FeatureCollection");
    let features = geo["features"].as_array().expect("features");
    let mut kinds = Vec::new();
    for f in features {
        assert_eq!(f["type"], "Feature");
        assert!(f["properties"].is_object());
        let g = &f["geometry"];
        kinds.push(g["type"].as_str().unwrap_or("").to_string());
        check_geometry(g, origin.lon_deg, origin.lat_deg);
    }
    assert!(kinds.contains(&"Point".to_string()), "{kinds:?}");
    assert!(kinds.contains(&"MultiPolygon".to_string()), "{kinds:?}");

    h.stop().await;
}

/// Every position is [lon, lat] within 0.01 degree of the origin; every
/// polygon ring is closed with at least four positions.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_e_is_decided_on_its_first_shape_and_redrawn_by_its_strips() {
    // The strip fit takes up to seconds: the base station reconstructs a scan with
    // the sheet estimate first (milliseconds), decides on that (here the auto-policy),
    // and then stores the strips' drawing, which resolves the E's middle bar.
    let mut cfg = test_config("accept-strips");
    cfg.auto_decision = Some(Decision::Avoid);
    let h = Harness::start(cfg).await;
    let cmd = h
        .robot
        .declare_subscriber(keys::robot_key("r1", RobotTopic::Cmd))
        .await
        .expect("cmd subscriber");
    let scan = scripted_scan("seed-E-90", 1, 0);
    h.send("r1", RobotTopic::Alarm, &alarm("r1", 1, scan.x_m, scan.y_m))
        .await;
    h.wait_metric("demine_alarms_filed_total", 1).await;
    scan.publish(&h, "r1", 1).await;
    let (_, decided, _) = next_matching(&cmd, "the auto-policy's decision", decision_of(1)).await;
    assert_eq!(decided, Decision::Avoid);
    h.wait_metric("demine_reconstructions_total", 2).await;
    let reader = Store::open(&h.data_dir.join("base.sqlite")).expect("open the store");
    let targets = reader.targets().expect("targets");
    assert_eq!(targets.len(), 1);
    let (latest, _) = reader
        .latest_reconstruction(targets[0].target_id)
        .expect("read")
        .expect("a reconstruction");
    assert_eq!(latest["features"]["skeleton_ends"], 3, "{latest}");
    assert_eq!(
        reader
            .decisions(targets[0].target_id)
            .expect("decisions")
            .len(),
        1
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_strip_fit_under_way_does_not_hold_back_the_next_scans_decision() {
    // Two robots finish their scans at once: an E (whose strip fit, after its sheet
    // estimate and decision, takes a good part of a second) and then an I three
    // metres away. The I's sheet estimate and decision must not wait for the E's
    // strip fit: they used to, and in the field a robot then stood waiting for the
    // fit of another robot's scan (demo run 52: holds of 75 and 151 s at ten times
    // real time).
    let mut cfg = test_config("accept-strips-queue");
    cfg.auto_decision = Some(Decision::Avoid);
    let h = Harness::start(cfg).await;
    let cmd = h
        .robot
        .declare_subscriber(keys::robot_key("r2", RobotTopic::Cmd))
        .await
        .expect("cmd subscriber");
    let e = scripted_scan("seed-E-90", 1, 0);
    let mut i = scripted_scan("seed-I-0", 1, 0);
    for sample in i.samples.iter_mut() {
        sample.x_m += 3.0;
    }
    i.x_m += 3.0;
    h.send("r1", RobotTopic::Alarm, &alarm("r1", 1, e.x_m, e.y_m))
        .await;
    h.send("r2", RobotTopic::Alarm, &alarm("r2", 1, i.x_m, i.y_m))
        .await;
    h.wait_metric("demine_alarms_filed_total", 2).await;
    e.publish_samples(&h, "r1").await;
    i.publish_samples(&h, "r2").await;
    h.send("r1", RobotTopic::Scan, &e.status("r1", 1)).await;
    h.send("r2", RobotTopic::Scan, &i.status("r2", 1)).await;
    next_matching(&cmd, "the I's decision", decision_of(1)).await;
    // Decided on its sheet estimate while the E's strips were still being fitted:
    // two shapes stored so far, the E's and the I's first ones.
    assert_eq!(h.metric("demine_reconstructions_total").await, 2);
    // The E's drawing by its strips still comes.
    h.wait_metric("demine_reconstructions_total", 3).await;
}

fn check_geometry(g: &Value, lon0: f64, lat0: f64) {
    let pos = |p: &Value| {
        let a = p.as_array().expect("position array");
        assert_eq!(a.len(), 2, "{p}");
        let (lon, lat) = (a[0].as_f64().expect("lon"), a[1].as_f64().expect("lat"));
        assert!(
            (lon - lon0).abs() < 0.01 && (lat - lat0).abs() < 0.01,
            "position {p} is not [lon, lat] near ({lon0}, {lat0})"
        );
    };
    let ring = |r: &Value| {
        let pts = r.as_array().expect("ring");
        assert!(pts.len() >= 4, "a linear ring has >= 4 positions: {r}");
        assert_eq!(pts.first(), pts.last(), "ring not closed: {r}");
        pts.iter().for_each(pos);
    };
    let c = &g["coordinates"];
    match g["type"].as_str() {
        Some("Point") => pos(c),
        Some("Polygon") => c.as_array().expect("rings").iter().for_each(ring),
        Some("MultiPolygon") => c
            .as_array()
            .expect("polygons")
            .iter()
            .flat_map(|p| p.as_array().cloned().unwrap_or_default())
            .for_each(|r| ring(&r)),
        other => panic!("unexpected geometry {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plain_ingest_stores_every_sample_once() {
    let h = Harness::start(test_config("accept-ingest")).await;
    let samples = line_samples(0, 3000);
    for chunk in samples.chunks(300) {
        let batch = Message::DetectorBatch(DetectorBatch {
            robot_id: "r1".into(),
            samples: chunk.to_vec(),
        });
        h.send("r1", RobotTopic::Detector, &batch).await;
    }
    // The same batch again (a recovery repeat) is skipped, not stored twice.
    let again = Message::DetectorBatch(DetectorBatch {
        robot_id: "r1".into(),
        samples: samples[..300].to_vec(),
    });
    h.send("r1", RobotTopic::Detector, &again).await;
    h.wait_metric("demine_samples_received_total", 3300).await;
    h.wait_metric("demine_samples_duplicate_total", 300).await;
    assert_eq!(h.metric("demine_samples_stored_total").await, 3000);
    let reader = Store::open(&h.data_dir.join("base.sqlite")).expect("open the store");
    assert_eq!(reader.sample_count("r1").expect("count"), 3000);
    assert_eq!(reader.max_seq("r1").expect("max"), Some(2999));
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_coverage_map_survives_a_restart_and_leaves_out_a_raised_head() {
    let cfg = test_config("accept-coverage");
    let h = Harness::start(cfg.clone()).await;
    let mut samples = line_samples(0, 600);
    // The last 300 with the head raised for a move: stored, not coverage.
    for s in &mut samples[300..] {
        s.h_m = 0.4;
    }
    let batch = Message::DetectorBatch(DetectorBatch {
        robot_id: "r1".into(),
        samples,
    });
    h.send("r1", RobotTopic::Detector, &batch).await;
    h.wait_metric("demine_samples_stored_total", 600).await;
    let cells = |body: &str| json(body)["cells"].as_array().map_or(0, Vec::len);
    let (_, body) = common::http_get(h.http, "/api/coverage").await;
    let before = cells(&body);
    // 300 samples 1 cm apart along y = 1: a 3 m band about 20 cm wide of 5 cm cells.
    assert!((200..400).contains(&before), "{before} cells: {body}");
    let raised = json(&body)["cells"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|c| c[0].as_i64().is_some_and(|x| x > 62))
        .count();
    assert_eq!(raised, 0, "cells past x = 3.1 m come from raised samples");
    h.stop().await;

    let h = Harness::start(cfg).await;
    let after = common::wait_for(
        "the coverage map rebuilt",
        Duration::from_secs(30),
        || async {
            let (_, body) = common::http_get(h.http, "/api/coverage").await;
            let n = cells(&body);
            (n >= before).then_some(n)
        },
    )
    .await;
    assert_eq!(after, before);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn login_and_roles_guard_every_write() {
    let h = Harness::start(test_config("accept-roles")).await;
    h.send("r1", RobotTopic::Alarm, &alarm("r1", 1, 1.0, 1.0))
        .await;
    h.wait_metric("demine_targets_created_total", 1).await;
    let decide = r#"{"decision":"ignore"}"#;
    let mission = r#"{"robot_id":"r1","field":[[0,0],[4,0],[4,4],[0,4]]}"#;
    let writes = [
        ("/api/targets/1/decision", decide),
        ("/api/robots/r1/pause", ""),
        ("/api/missions", mission),
    ];

    // No session: 401 for every write and for /api/me.
    for (path, body) in writes {
        let (status, reply) = common::http(h.http, "POST", path, Some(body), None).await;
        assert_eq!(status, 401, "{path}: {reply}");
        assert!(json(&reply)["error"].is_string());
    }
    let (status, _) = common::http_get(h.http, "/api/me").await;
    assert_eq!(status, 401);
    let bad = r#"{"username":"operator","password":"wrong"}"#;
    let (status, reply) = common::http(h.http, "POST", "/api/login", Some(bad), None).await;
    assert_eq!(status, 401, "{reply}");

    // A viewer reads everything and changes nothing: 403.
    let viewer = h.login(VIEWER).await;
    for (path, body) in writes {
        let (status, reply) = common::http(h.http, "POST", path, Some(body), Some(&viewer)).await;
        assert_eq!(status, 403, "{path}: {reply}");
        assert!(json(&reply)["error"].is_string());
    }
    for path in [
        "/api/targets",
        "/api/robots",
        "/api/audit",
        "/api/targets/1",
    ] {
        let (status, reply) = common::http(h.http, "GET", path, None, Some(&viewer)).await;
        assert_eq!(status, 200, "{path}: {reply}");
    }
    let (_, me) = common::http(h.http, "GET", "/api/me", None, Some(&viewer)).await;
    assert_eq!(json(&me)["role"], "viewer");

    // An operator may; after logout the cookie is worthless.
    let op = h.login(OPERATOR).await;
    for (path, body) in writes {
        let (status, reply) = common::http(h.http, "POST", path, Some(body), Some(&op)).await;
        assert_eq!(status, 200, "{path}: {reply}");
    }
    let (status, _) = common::http(h.http, "POST", "/api/logout", None, Some(&op)).await;
    assert_eq!(status, 200);
    let (status, _) = common::http(h.http, "POST", writes[1].0, None, Some(&op)).await;
    assert_eq!(status, 401);
    h.stop().await;
}

/// (method, path, content type, body, logged in as operator, expected status).
type HttpCase<'a> = (
    &'a str,
    &'a str,
    Option<&'a str>,
    Option<&'a str>,
    bool,
    u16,
);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_http_requests_get_json_errors() {
    let h = Harness::start(test_config("accept-http")).await;
    let op = h.login(OPERATOR).await;
    let big = format!(
        r#"{{"username":"{}","password":"x"}}"#,
        "a".repeat(3 * 1024 * 1024)
    );
    let json_type = Some("application/json");
    let cases: Vec<HttpCase> = vec![
        (
            "POST",
            "/api/login",
            json_type,
            Some("{not json"),
            false,
            400,
        ),
        (
            "POST",
            "/api/login",
            json_type,
            Some(r#"{"username":"x"}"#),
            false,
            422,
        ),
        (
            "POST",
            "/api/login",
            Some("text/plain"),
            Some("hello"),
            false,
            415,
        ),
        ("POST", "/api/login", None, Some("{}"), false, 415),
        ("POST", "/api/login", json_type, Some(&big), false, 413),
        ("GET", "/api/nope", None, None, false, 404),
        ("GET", "/api/targets/abc", None, None, false, 400),
        ("GET", "/api/targets/999", None, None, false, 404),
        ("GET", "/api/targets/999/image.png", None, None, false, 404),
        ("DELETE", "/api/targets", None, None, false, 405),
        ("GET", "/api/login", None, None, false, 405),
        (
            "POST",
            "/api/targets/1/decision",
            json_type,
            Some(r#"{"decision":"maybe"}"#),
            true,
            422,
        ),
        (
            "POST",
            "/api/targets/999/decision",
            json_type,
            Some(r#"{"decision":"avoid"}"#),
            true,
            404,
        ),
        ("POST", "/api/robots/r1/dance", None, None, true, 400),
        ("POST", "/api/robots/bad.id/pause", None, None, true, 400),
        (
            "POST",
            "/api/missions",
            json_type,
            Some(r#"{"robot_id":"r1","field":[[0,0],[1,1]]}"#),
            true,
            422,
        ),
        (
            "POST",
            "/api/missions",
            json_type,
            Some(r#"{"robot_id":"r1","field":[[0,0],[1,1],[1e9,0]]}"#),
            true,
            422,
        ),
    ];
    for (method, path, ctype, body, auth, want) in cases {
        let cookie = auth.then_some(op.as_str());
        let r = common::request(h.http, method, path, ctype, body, cookie).await;
        assert_eq!(r.status, want, "{method} {path}: {}", r.body);
        assert!(
            r.content_type.starts_with("application/json"),
            "{method} {path}: content type {:?}",
            r.content_type
        );
        let v = json(&r.body);
        assert!(
            v["error"].as_str().is_some_and(|e| !e.is_empty()),
            "{method} {path}: {}",
            r.body
        );
    }
    // The base station still serves after all of that.
    let (status, _) = common::http_get(h.http, "/healthz").await;
    assert_eq!(status, 200);
    h.stop().await;
}
