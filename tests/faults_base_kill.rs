//! Fault test: the base station is SIGKILLed in the middle of a mission and
//! restarted on the same store; the robot reconnects and carries on.
//!
//! The base station is a child process (this test binary again, running the
//! library's `demine_basestation::start`, as `demine-base` does), on fixed
//! loopback ports and a data folder chosen at run time. The robot is the real
//! agent runtime on the simulator in this process, at a speedup of 10, a
//! client of the base station's router, spooling to a folder.
//!
//! Checked: the store opens after the kill; after the restart every sample the
//! robot numbered, before, during and after the kill, is stored exactly once
//! (sequence numbers 0..n); the robot held while its base station was gone,
//! then went on sweeping; no wheel came within 0.3 m of an unresolved alarm.

mod common;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use common::faults::{self, CHILD_ROLE};
use demine_basestation::config::BaseConfig;
use demine_common::protocol::Decision;
use demine_link::ZenohSettings;

const ROBOT: &str = "kill-1";
const SPEEDUP: f64 = 10.0;
const KILL_AT_S: f64 = 20.0;
const DOWN_S: f64 = 20.0;
const AFTER_S: f64 = 15.0;

fn base_config(dir: PathBuf, http: SocketAddr, zenoh_port: u16) -> BaseConfig {
    BaseConfig {
        http,
        data_dir: dir,
        auto_decision: Some(Decision::Avoid),
        zenoh: ZenohSettings {
            mode: Some("router".into()),
            listen: vec![format!("tcp/127.0.0.1:{zenoh_port}")],
            ..ZenohSettings::default()
        },
        ..BaseConfig::default()
    }
}

/// The base-station child process: runs until killed.
#[test]
fn child_base_station() {
    if std::env::var(CHILD_ROLE).as_deref() != Ok("base") {
        return;
    }
    faults::child_logging();
    let var = |k: &str| std::env::var(k).expect("child environment");
    let cfg = base_config(
        PathBuf::from(var("BASE_DIR")),
        var("BASE_HTTP").parse().expect("http address"),
        var("BASE_ZENOH").parse().expect("zenoh port"),
    );
    let rt = tokio::runtime::Runtime::new().expect("tokio");
    rt.block_on(async {
        let _running = demine_basestation::start(cfg, common::base::test_accounts())
            .await
            .expect("base station starts");
        std::future::pending::<()>().await;
    });
}

fn spawn_base(dir: &std::path::Path, http: SocketAddr, zenoh_port: u16) -> std::process::Child {
    faults::spawn_child(
        "child_base_station",
        "base",
        &[
            ("BASE_DIR", dir.join("data").display().to_string()),
            ("BASE_HTTP", http.to_string()),
            ("BASE_ZENOH", zenoh_port.to_string()),
        ],
        &dir.join("base.log"),
    )
}

async fn wait_healthy(http: SocketAddr) {
    common::wait_for(
        "the base station's /healthz",
        Duration::from_secs(30),
        || async {
            let ok = tokio::time::timeout(Duration::from_secs(2), async {
                tokio::net::TcpStream::connect(http).await.is_ok()
            })
            .await
            .unwrap_or(false);
            if !ok {
                return None;
            }
            (common::http_get(http, "/healthz").await.0 == 200).then_some(())
        },
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_base_station_killed_mid_mission_loses_nothing_and_the_robot_resumes() {
    if std::env::var(CHILD_ROLE).is_ok() {
        return;
    }
    let wall = Instant::now();
    let dir = common::temp_dir("faults-base-kill");
    let http = common::free_addr();
    let zenoh_port = common::free_port();
    let db = dir.join("data").join("base.sqlite");
    let mut base = spawn_base(&dir, http, zenoh_port);
    wait_healthy(http).await;

    let spool = dir.join("spool");
    let (stop_tx, robot) = faults::spawn_robot(ROBOT, zenoh_port, &spool, SPEEDUP);

    let killed_at = faults::wait_spooled(&spool, "the robot's first 20 s", KILL_AT_S).await;
    faults::kill9(&mut base);
    let committed = faults::stored_seqs(&db, ROBOT);
    assert!(!committed.is_empty(), "nothing committed before the kill");

    faults::wait_spooled(&spool, "20 s without a base station", killed_at + DOWN_S).await;
    let mut base = spawn_base(&dir, http, zenoh_port);
    wait_healthy(http).await;
    let restarted_at = faults::spooled_time_s(&spool).unwrap_or(killed_at + DOWN_S);
    faults::wait_spooled(&spool, "15 s after the restart", restarted_at + AFTER_S).await;
    let outcome = faults::stop_robot(stop_tx, robot).await;
    eprintln!(
        "killed at {killed_at:.1} s with {} committed, restarted at {restarted_at:.1} s; \
         {} published, {} batches re-sent, {} unacked at exit, stopped {:.1} s",
        committed.len(),
        outcome.samples_published,
        outcome.batches_resent,
        outcome.batches_unacked,
        outcome.stopped_s
    );
    faults::assert_exactly_once(
        &db,
        ROBOT,
        outcome.samples_published,
        Duration::from_secs(20),
    )
    .await;
    assert!(
        outcome.stopped_s >= DOWN_S / 2.0,
        "the robot held only {:.1} s of the {DOWN_S} s without its base station",
        outcome.stopped_s
    );
    assert!(
        outcome.sim_time_s >= restarted_at + AFTER_S - 1.0,
        "the mission did not go on after the restart"
    );
    assert_eq!(outcome.wheel_incursions, 0, "a wheel came near an alarm");
    faults::kill9(&mut base);
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!("wall time {:.1} s", wall.elapsed().as_secs_f64());
}
