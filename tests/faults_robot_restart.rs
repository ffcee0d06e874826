//! Fault test: the robot agent's process is SIGKILLed in the middle of a
//! mission and started again on the same spool folder; it carries on with the
//! same mission instead of starting over.
//!
//! The robot is a child process (this test binary again, running what
//! `demine-robot` runs: `SimBackend::from_config` and the agent runtime, at a
//! speedup of 10); the base station runs in this process and decides every
//! reconstructed target `avoid`. The test watches the robot's alarms and
//! telemetry on the key space.
//!
//! Checked after the restart: no alarm is raised again for a target found
//! before the kill, and alarm ids continue; coverage and plan progress go on
//! from where they were; the alarms known before the kill are in the restarted
//! agent's book; sample sequence numbers continue, every one stored exactly
//! once with no gap; no wheel came within 0.3 m of an unresolved alarm.

mod common;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::base::{Harness, test_config};
use common::faults::{self, CHILD_ROLE};
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{Alarm, Decision, Message, Telemetry};
use demine_robot::hardware::SimBackend;
use demine_robot::runtime::{RunOptions, run};

const ROBOT: &str = "restart-1";
const SPEEDUP: f64 = 10.0;
/// Simulated seconds the restarted robot runs.
const SECOND_RUN_S: f64 = 40.0;

/// The robot child process: the agent on the simulator, until killed or done.
#[test]
fn child_robot() {
    if std::env::var(CHILD_ROLE).as_deref() != Ok("robot") {
        return;
    }
    faults::child_logging();
    let var = |k: &str| std::env::var(k).expect("child environment");
    let cfg = faults::robot_config(
        ROBOT,
        var("ROBOT_ZENOH").parse().expect("port"),
        Some(PathBuf::from(var("ROBOT_SPOOL"))),
    );
    let max_time_s = std::env::var("ROBOT_MAX_S")
        .ok()
        .and_then(|v| v.parse().ok());
    let out = PathBuf::from(var("ROBOT_OUTCOME"));
    let backend = SimBackend::from_config(&cfg).expect("simulator");
    let opts = RunOptions {
        speedup: Some(SPEEDUP),
        max_time_s,
        autostart_field: Some(faults::field()),
        base_station_lost_s: Some(0.5),
        ..RunOptions::default()
    };
    let rt = tokio::runtime::Runtime::new().expect("tokio");
    let outcome = rt
        .block_on(run(cfg, backend, opts, std::future::pending::<()>()))
        .expect("robot run");
    std::fs::write(
        out,
        serde_json::to_string(&outcome).expect("outcome as JSON"),
    )
    .expect("write the outcome");
}

fn spawn_robot(dir: &Path, port: u16, max_s: Option<f64>) -> std::process::Child {
    let mut env = vec![
        ("ROBOT_ZENOH", port.to_string()),
        ("ROBOT_SPOOL", dir.join("spool").display().to_string()),
        (
            "ROBOT_OUTCOME",
            dir.join("outcome.json").display().to_string(),
        ),
    ];
    if let Some(s) = max_s {
        env.push(("ROBOT_MAX_S", s.to_string()));
    }
    faults::spawn_child("child_robot", "robot", &env, &dir.join("robot.log"))
}

#[derive(Default)]
struct Seen {
    alarms: Vec<Alarm>,
    telemetry: Vec<Telemetry>,
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_robot_resumes_its_mission() {
    if std::env::var(CHILD_ROLE).is_ok() {
        return;
    }
    let wall = Instant::now();
    let mut cfg = test_config("faults-restart");
    cfg.auto_decision = Some(Decision::Avoid);
    let db = cfg.db_path();
    let h = Harness::start(cfg).await;
    let dir = common::temp_dir("faults-restart-robot");
    let spool = dir.join("spool");

    let seen = Arc::new(Mutex::new(Seen::default()));
    let mut subs = Vec::new();
    for topic in [RobotTopic::Alarm, RobotTopic::Telemetry] {
        let seen = seen.clone();
        let sub = h
            .robot
            .declare_subscriber(keys::robot_key(ROBOT, topic))
            .callback(move |s| {
                let Ok(mut seen) = seen.lock() else { return };
                match demine_link::decode_sample(&s) {
                    Ok(Message::Alarm(a)) => seen.alarms.push(a),
                    Ok(Message::Telemetry(t)) => seen.telemetry.push(t),
                    _ => {}
                }
            })
            .await
            .expect("subscriber");
        subs.push(sub);
    }

    // First life: until an alarm is raised and a few seconds more.
    let mut child = spawn_robot(&dir, h.zenoh_port, None);
    let sp = spool.clone();
    let first_alarm_t = faults::wait_until("a first alarm", Duration::from_secs(40), move || {
        let m = faults::spooled_mission(&sp)?;
        m.agent.book.all().first().map(|a| a.t_s)
    })
    .await;
    let sp = spool.clone();
    faults::wait_until(
        "a few seconds after it",
        Duration::from_secs(20),
        move || faults::spooled_time_s(&sp).filter(|t| *t >= first_alarm_t + 8.0),
    )
    .await;
    faults::kill9(&mut child);
    let killed = faults::spooled_mission(&spool).expect("a mission in the spool");
    let (alarms_before, telemetry_before) = {
        let s = seen.lock().expect("seen");
        (s.alarms.clone(), s.telemetry.clone())
    };
    let last_before = telemetry_before
        .last()
        .cloned()
        .expect("telemetry before the kill");
    let n_telemetry_before = telemetry_before.len();

    // Second life on the same spool.
    let mut child = spawn_robot(&dir, h.zenoh_port, Some(SECOND_RUN_S));
    let outcome_path = dir.join("outcome.json");
    let op = outcome_path.clone();
    // The outcome as the child wrote it (`RunOutcome` as JSON).
    let outcome: serde_json::Value = faults::wait_until(
        "the restarted robot's run",
        Duration::from_secs(60),
        move || serde_json::from_str(&std::fs::read_to_string(&op).ok()?).ok(),
    )
    .await;
    let _ = child.wait();
    let published = outcome["samples_published"]
        .as_u64()
        .expect("samples_published");
    let outcome_alarms: Vec<u64> = outcome["alarms"]
        .as_array()
        .expect("alarms")
        .iter()
        .filter_map(|a| a["alarm_id"].as_u64())
        .collect();

    let (alarms, telemetry) = {
        let s = seen.lock().expect("seen");
        (s.alarms.clone(), s.telemetry.clone())
    };
    let first_after = telemetry[n_telemetry_before..]
        .first()
        .cloned()
        .expect("telemetry after the restart");
    eprintln!(
        "killed at {:.1} s (leg {}, {} alarms, coverage {:.3}); restarted: first telemetry at {:.1} s, \
         coverage {:.3} -> {:.3}, progress {:.3} -> {:.3}; alarms on the wire {:?}; {} published",
        killed.hw_t_s,
        killed.agent.leg,
        killed.agent.book.all().len(),
        last_before.mission.coverage_fraction,
        first_after.t_s,
        last_before.mission.coverage_fraction,
        first_after.mission.coverage_fraction,
        last_before.mission.progress,
        first_after.mission.progress,
        alarms.iter().map(|a| a.alarm_id).collect::<Vec<_>>(),
        published
    );

    // The world and the mission went on: time, coverage, progress.
    assert!(first_after.t_s >= killed.hw_t_s, "the clock went back");
    assert!(
        first_after.mission.coverage_fraction >= 0.9 * last_before.mission.coverage_fraction
            && first_after.mission.coverage_fraction > 0.0,
        "coverage was reset"
    );
    assert!(
        first_after.mission.progress >= 0.9 * last_before.mission.progress,
        "plan progress was reset"
    );
    // Alarms: each raised once, ids continuing, none again near an earlier one.
    let ids: Vec<u64> = alarms.iter().map(|a| a.alarm_id).collect();
    let mut sorted = ids.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(
        sorted.len(),
        ids.len(),
        "an alarm id was raised twice: {ids:?}"
    );
    assert!(
        sorted.windows(2).all(|w| w[1] == w[0] + 1),
        "alarm ids have a gap: {sorted:?}"
    );
    for a in &alarms[alarms_before.len()..] {
        for b in &alarms_before {
            let d = (a.x_m - b.x_m).hypot(a.y_m - b.y_m);
            assert!(
                d > 0.5,
                "alarm {} at ({:.2}, {:.2}) re-raises alarm {} ({d:.2} m away)",
                a.alarm_id,
                a.x_m,
                a.y_m,
                b.alarm_id
            );
        }
    }
    for b in &alarms_before {
        assert!(
            outcome_alarms.contains(&b.alarm_id),
            "alarm {} was forgotten by the restarted agent",
            b.alarm_id
        );
    }
    // Samples: one sequence across both lives, each stored once.
    faults::assert_exactly_once(&db, ROBOT, published, Duration::from_secs(20)).await;
    assert_eq!(
        outcome["wheel_incursions"].as_u64(),
        Some(0),
        "a wheel came near an alarm"
    );

    drop(subs);
    h.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!("wall time {:.1} s", wall.elapsed().as_secs_f64());
}
