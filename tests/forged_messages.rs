//! Fault test (issue 9, item 4): garbage and forged messages on every key of
//! the key space reach a running base station; what it reads is rejected and
//! counted in `/metrics`, what it does not read changes nothing, and it keeps
//! serving a well-formed robot. `tests/base_bad_input.rs` goes deep on the
//! kinds of bad payload per data key; this test goes wide: every robot topic
//! (including `cmd` and the `alive` liveliness token) and both base keys, each
//! with garbage and with a forged message claiming another sender.

mod common;

use std::time::Duration;

use common::base::{Harness, alarm, line_samples, telemetry_body, test_config};
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{DetectorBatch, Message, encode};

/// The robot the forged messages pretend to be, and the one whose keys they use.
const VICTIM: &str = "r2";
const KEY_OWNER: &str = "r1";

/// A well-formed message of the kind a robot topic carries, signed `robot_id`.
fn forged(topic: RobotTopic, robot_id: &str) -> Message {
    use demine_common::protocol::{CommandAck, ScanState, ShapeScanStatus};
    match topic {
        RobotTopic::Detector => Message::DetectorBatch(DetectorBatch {
            robot_id: robot_id.into(),
            samples: line_samples(0, 3),
        }),
        RobotTopic::Scan => Message::ShapeScanStatus(ShapeScanStatus {
            robot_id: robot_id.into(),
            alarm_id: 1,
            state: ScanState::Done,
            fraction: 1.0,
            first_seq: 0,
            last_seq: 2,
            x_m: 0.0,
            y_m: 1.0,
            half_size_m: 0.3,
            t_s: 1.0,
        }),
        RobotTopic::Ack => Message::CommandAck(CommandAck {
            robot_id: robot_id.into(),
            cmd_id: 1,
            accepted: true,
            detail: String::new(),
            t_s: 1.0,
        }),
        RobotTopic::Telemetry => Message::Telemetry(telemetry_body(robot_id)),
        // On alarm, and on the keys the base station does not read (cmd,
        // alive): an alarm, the forgery that would do harm (a target no robot saw).
        _ => alarm(robot_id, 1, 1.0, 1.0),
    }
}

/// Bytes that are not demine CBOR.
fn garbage(seed: u8) -> Vec<u8> {
    (0..64u8)
        .map(|i| i.wrapping_mul(37).wrapping_add(seed))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_and_forgeries_on_every_key_are_rejected_or_ignored() {
    let mut cfg = test_config("forged");
    cfg.robots = vec![KEY_OWNER.into(), VICTIM.into()];
    let base_id = cfg.base_id.clone();
    let h = Harness::start(cfg).await;

    // Robot keys the base station reads: each gets garbage and a message that
    // claims to come from VICTIM on KEY_OWNER's key.
    let read = [
        RobotTopic::Telemetry,
        RobotTopic::Detector,
        RobotTopic::Alarm,
        RobotTopic::Scan,
        RobotTopic::Ack,
    ];
    for (i, topic) in RobotTopic::ALL.into_iter().enumerate() {
        h.send_raw(KEY_OWNER, topic, garbage(i as u8)).await;
        h.send(KEY_OWNER, topic, &forged(topic, VICTIM)).await;
    }
    // Keys of another base station: a forged target report and garbage.
    let other_base = "rogue";
    for key in [keys::target_key(other_base), keys::target_key(&base_id)] {
        h.robot
            .put(&key, encode(&alarm(KEY_OWNER, 9, 0.0, 0.0)))
            .encoding(demine_link::cbor())
            .await
            .expect("put on a base key");
        h.robot
            .put(&key, garbage(99))
            .await
            .expect("garbage on a base key");
    }
    for key in [
        keys::base_alive_key(other_base),
        keys::base_alive_key(&base_id),
    ] {
        h.robot.put(&key, garbage(7)).await.expect("put on alive");
    }
    // Forged presence: liveliness tokens of a robot the config does not list
    // and of an id that cannot be a robot's.
    let liveliness = h.robot.liveliness();
    let unknown = liveliness
        .declare_token(keys::robot_key("r9", RobotTopic::Alive))
        .await
        .expect("token r9");
    let bad_id = liveliness
        .declare_token(keys::robot_key("bad.id", RobotTopic::Alive))
        .await
        .expect("token bad.id");

    let messages = 2 * read.len() as u64;
    h.wait_metric("demine_messages_received_total", messages)
        .await;
    h.wait_metric("demine_bad_unknown_robot_total", 1).await;
    // Give any wrongly routed message time to arrive before counting.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let counts = [
        // Only the keys the base station reads count as received.
        ("demine_messages_received_total", messages),
        // Garbage on each read key.
        ("demine_bad_payload_total", read.len() as u64),
        // VICTIM's messages on KEY_OWNER's keys, plus the token "bad.id".
        ("demine_bad_key_total", read.len() as u64 + 1),
        // The token of r9.
        ("demine_bad_unknown_robot_total", 1),
        ("demine_robots_online", 0),
        ("demine_samples_stored_total", 0),
        ("demine_alarms_received_total", 0),
        ("demine_targets_created_total", 0),
        ("demine_acks_received_total", 0),
    ];
    for (name, want) in counts {
        assert_eq!(h.metric(name).await, want, "{name}");
    }
    let (status, robots) = common::http_get(h.http, "/api/robots").await;
    assert_eq!(status, 200);
    assert!(
        !robots.contains("r9") && !robots.contains("bad.id") && !robots.contains(VICTIM),
        "forged robots listed: {robots}"
    );
    let (status, targets) = common::http_get(h.http, "/api/targets").await;
    assert_eq!(status, 200);
    assert!(!targets.contains("\"target_id\""), "{targets}");
    drop((unknown, bad_id));

    // Still serving: KEY_OWNER's own presence, samples and alarm are taken.
    let _token = liveliness
        .declare_token(keys::robot_key(KEY_OWNER, RobotTopic::Alive))
        .await
        .expect("token r1");
    h.send(
        KEY_OWNER,
        RobotTopic::Detector,
        &Message::DetectorBatch(DetectorBatch {
            robot_id: KEY_OWNER.into(),
            samples: line_samples(0, 10),
        }),
    )
    .await;
    h.send(KEY_OWNER, RobotTopic::Alarm, &alarm(KEY_OWNER, 1, 1.0, 1.0))
        .await;
    h.wait_metric("demine_samples_stored_total", 10).await;
    h.wait_metric("demine_alarms_received_total", 1).await;
    h.wait_metric("demine_robots_online", 1).await;
    let (status, _) = common::http_get(h.http, "/healthz").await;
    assert_eq!(status, 200);
    h.stop().await;
}
