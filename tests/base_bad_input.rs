//! Acceptance (issue item 8): bad input from the network is rejected, counted
//! in `/metrics` and logged once per kind, and never stops the base station.
//! Garbage of every kind goes to every robot key the base station reads; then
//! a well-formed robot is still served. Its own test binary, because it
//! installs a global log capture.

mod common;

use std::io::Write;
use std::sync::{Arc, Mutex};

use common::base::{Harness, alarm, line_samples, telemetry_body, test_config};
use demine_common::geometry::Pose2;
use demine_common::keys::RobotTopic;
use demine_common::protocol::{
    CommandAck, DetectorBatch, DetectorSample, MAX_BATCH_SAMPLES, MAX_PAYLOAD_BYTES, Message,
    ScanState, ShapeScanStatus, Telemetry, encode,
};

/// Log lines at WARN and above, captured for the whole test binary.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Ok(mut v) = self.0.lock() {
            v.extend_from_slice(buf);
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Captured {
    fn lines_containing(&self, needle: &str) -> usize {
        let text = self
            .0
            .lock()
            .map(|v| String::from_utf8_lossy(&v).to_string())
            .unwrap_or_default();
        text.lines().filter(|l| l.contains(needle)).count()
    }
}

const TOPICS: [RobotTopic; 5] = [
    RobotTopic::Telemetry,
    RobotTopic::Detector,
    RobotTopic::Alarm,
    RobotTopic::Scan,
    RobotTopic::Ack,
];

fn telemetry(robot_id: &str, x_m: f64) -> Message {
    Message::Telemetry(Telemetry {
        pose: Pose2 {
            x_m,
            y_m: 1.0,
            yaw_rad: 0.0,
        },
        ..telemetry_body(robot_id)
    })
}

fn sample(x_m: f64) -> DetectorSample {
    DetectorSample {
        t_s: 0.0,
        seq: 0,
        coil: 1,
        x_m,
        y_m: 0.0,
        h_m: 0.1,
        ch: [1, 2, 3],
        ground_m: None,
    }
}

fn scan(robot_id: &str, fraction: f64) -> Message {
    Message::ShapeScanStatus(ShapeScanStatus {
        robot_id: robot_id.into(),
        alarm_id: 1,
        state: ScanState::InProgress,
        fraction,
        first_seq: 0,
        last_seq: 1,
        x_m: 0.0,
        y_m: 0.0,
        half_size_m: 0.3,
        t_s: 0.0,
    })
}

fn ack(robot_id: &str) -> Message {
    Message::CommandAck(CommandAck {
        robot_id: robot_id.into(),
        cmd_id: 1,
        accepted: true,
        detail: String::new(),
        t_s: 0.0,
    })
}

/// A well-formed message of the kind a topic carries, from `robot_id`.
fn valid(topic: RobotTopic, robot_id: &str) -> Message {
    match topic {
        RobotTopic::Telemetry => telemetry(robot_id, 1.0),
        RobotTopic::Detector => Message::DetectorBatch(DetectorBatch {
            robot_id: robot_id.into(),
            samples: vec![sample(1.0)],
        }),
        RobotTopic::Alarm => alarm(robot_id, 1, 1.0, 1.0),
        RobotTopic::Scan => scan(robot_id, 0.5),
        _ => ack(robot_id),
    }
}

/// A message of the right kind with an impossible value (NaN, empty id).
fn invalid(topic: RobotTopic, robot_id: &str) -> Message {
    match topic {
        RobotTopic::Telemetry => telemetry(robot_id, f64::NAN),
        RobotTopic::Detector => Message::DetectorBatch(DetectorBatch {
            robot_id: robot_id.into(),
            samples: vec![sample(f64::INFINITY)],
        }),
        RobotTopic::Alarm => alarm(robot_id, 1, f64::NAN, 1.0),
        RobotTopic::Scan => scan(robot_id, f64::NAN),
        _ => ack(""),
    }
}

/// A message of another kind than the topic carries.
fn wrong_kind(topic: RobotTopic, robot_id: &str) -> Message {
    match topic {
        RobotTopic::Alarm => telemetry(robot_id, 1.0),
        _ => alarm(robot_id, 1, 1.0, 1.0),
    }
}

/// Deterministic pseudo-random bytes (a linear congruential generator).
fn noise(seed: u64, n: usize) -> Vec<u8> {
    let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
    (0..n)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 56) as u8
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_every_robot_key_is_counted_and_survived() {
    let logs = Captured::default();
    let writer = logs.clone();
    tracing_subscriber::fmt()
        .with_env_filter("warn")
        .with_ansi(false)
        .with_writer(move || writer.clone())
        .init();

    let mut cfg = test_config("bad-input");
    cfg.robots = vec!["r1".into(), "r2".into()];
    let h = Harness::start(cfg).await;

    let mut sent = 0u64;
    for (i, topic) in TOPICS.into_iter().enumerate() {
        // Not CBOR; nothing at all; CBOR of another message kind.
        h.send_raw("r1", topic, noise(i as u64, 200)).await;
        h.send_raw("r1", topic, Vec::new()).await;
        h.send("r1", topic, &wrong_kind(topic, "r1")).await;
        // A future protocol version: the map starts {"v": 1, ...}.
        let mut v2 = encode(&valid(topic, "r1"));
        assert_eq!(&v2[..4], &[0xa3, 0x61, 0x76, 0x01]);
        v2[3] = 0x02;
        h.send_raw("r1", topic, v2).await;
        // NaN fields / empty ids; a robot id that cannot be a key chunk.
        h.send("r1", topic, &invalid(topic, "r1")).await;
        h.send("bad.id", topic, &valid(topic, "bad.id")).await;
        // r2's message on r1's key; a robot the config does not accept.
        h.send("r1", topic, &valid(topic, "r2")).await;
        h.send("r9", topic, &valid(topic, "r9")).await;
        sent += 8;
    }
    // Absurd sizes: a payload over the limit, a batch over the limit, and a
    // coordinate far outside any field (once a coverage overflow).
    h.send_raw(
        "r1",
        RobotTopic::Telemetry,
        vec![0xa3; MAX_PAYLOAD_BYTES + 1],
    )
    .await;
    let too_many = vec![sample(1.0); MAX_BATCH_SAMPLES + 1];
    h.send(
        "r1",
        RobotTopic::Detector,
        &Message::DetectorBatch(DetectorBatch {
            robot_id: "r1".into(),
            samples: too_many,
        }),
    )
    .await;
    h.send(
        "r1",
        RobotTopic::Detector,
        &Message::DetectorBatch(DetectorBatch {
            robot_id: "r1".into(),
            samples: vec![sample(1.0e300)],
        }),
    )
    .await;
    sent += 3;
    h.wait_metric("demine_messages_received_total", sent).await;

    let counts = [
        ("demine_bad_payload_total", 5 * 3 + 1),
        ("demine_bad_version_total", 5),
        ("demine_bad_invalid_total", 5 * 2 + 2),
        ("demine_bad_key_total", 5),
        ("demine_bad_unknown_robot_total", 5),
    ];
    for (name, want) in counts {
        assert_eq!(h.metric(name).await, want, "{name}");
    }
    assert_eq!(h.metric("demine_samples_stored_total").await, 0);
    assert_eq!(h.metric("demine_targets_created_total").await, 0);

    // Still serving: a well-formed robot is stored and shown.
    let good = Message::DetectorBatch(DetectorBatch {
        robot_id: "r1".into(),
        samples: line_samples(0, 10),
    });
    h.send("r1", RobotTopic::Detector, &good).await;
    h.send("r1", RobotTopic::Telemetry, &telemetry("r1", 2.0))
        .await;
    h.wait_metric("demine_samples_stored_total", 10).await;
    let robots = common::wait_for(
        "r1 in /api/robots",
        std::time::Duration::from_secs(20),
        || async {
            let (s, body) = common::http_get(h.http, "/api/robots").await;
            (s == 200 && body.contains("\"r1\"")).then_some(body)
        },
    )
    .await;
    assert!(
        !robots.contains("r9") && !robots.contains("bad.id"),
        "{robots}"
    );
    let (status, _) = common::http_get(h.http, "/healthz").await;
    assert_eq!(status, 200);

    // Logged once per kind, not once per message.
    for (needle, want) in [
        ("rejected a payload", 3),
        ("does not match its key", 1),
        ("not in the config", 1),
    ] {
        assert_eq!(
            logs.lines_containing(needle),
            want,
            "log lines with {needle:?}"
        );
    }
    h.stop().await;
}
