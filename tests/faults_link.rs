//! Fault test: the robot's link to the base station is cut for 30 s of
//! simulated time in the middle of a mission, then restored.
//!
//! The base station runs in this process; the robot (the real agent runtime
//! on the simulator, at a speedup of 10, so the 30 s are 3 s of wall time)
//! reaches the base station's router through a loopback TCP forwarder that
//! the test cuts. 30 s of batches is 300 batches, three times the detector
//! publisher's cache: what the base station missed comes back from the
//! robot's spool, re-sent until acknowledged.
//!
//! Checked: every detector sample the robot numbered is in the store exactly
//! once (sequence numbers 0..n, no gap, no double); the robot held still while
//! the base station was gone (it paused on `base_station_lost_s` and resumed
//! on its own); no wheel came within 0.3 m of an unresolved alarm.

mod common;

use std::time::{Duration, Instant};

use common::base::{Harness, test_config};
use common::faults::{self, Link};
use demine_common::protocol::Decision;

const ROBOT: &str = "link-1";
const SPEEDUP: f64 = 10.0;
const CUT_AT_S: f64 = 20.0;
const OUTAGE_S: f64 = 30.0;
const AFTER_S: f64 = 15.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_30_s_link_outage_loses_no_sample_and_the_robot_holds() {
    let wall = Instant::now();
    let mut cfg = test_config("faults-link");
    cfg.auto_decision = Some(Decision::Avoid);
    let db = cfg.db_path();
    let h = Harness::start(cfg).await;
    let link = Link::start(h.zenoh_port).await;
    let spool = common::temp_dir("faults-link-spool");

    let (stop_tx, robot) = faults::spawn_robot(ROBOT, link.port, &spool, SPEEDUP);

    // Mid-mission: cut the link once the robot has swept for a while.
    let cut_at = faults::wait_spooled(&spool, "the robot's first 20 s", CUT_AT_S).await;
    let before = h.metric("demine_samples_stored_total").await;
    assert!(before > 0, "nothing stored before the cut");
    // What the base station would store in the outage were the link up.
    let expected_in_outage = before as f64 / cut_at * OUTAGE_S;
    link.cut();
    faults::wait_spooled(&spool, "30 s of outage", cut_at + OUTAGE_S).await;
    let during = h.metric("demine_samples_stored_total").await;
    link.restore();
    let restored_at = faults::spooled_time_s(&spool).unwrap_or(cut_at + OUTAGE_S);

    // Let it run on for AFTER_S and until the store is taking samples again
    // (the robot's client reconnects on its own), then stop the robot.
    faults::wait_spooled(&spool, "15 s after the restore", restored_at + AFTER_S).await;
    let resume_deadline = Instant::now() + Duration::from_secs(30);
    while h.metric("demine_samples_stored_total").await <= during
        && Instant::now() < resume_deadline
    {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let outcome = faults::stop_robot(stop_tx, robot).await;
    eprintln!(
        "cut at {cut_at:.1} s, restored at {restored_at:.1} s; stored {before} before, {during} at the end of the outage; \
         {} published, {} batches re-sent, {} unacked at exit, stopped {:.1} s, alarms {}",
        outcome.samples_published,
        outcome.batches_resent,
        outcome.batches_unacked,
        outcome.stopped_s,
        outcome.alarms.len()
    );
    // Batches already in flight at the cut may still land; a live link would
    // have brought about `expected_in_outage` more.
    assert!(
        ((during - before) as f64) < 0.5 * expected_in_outage,
        "the link was not cut: {during} stored by the end of the outage vs {before} at its start \
         (about {expected_in_outage:.0} more had it been up)"
    );
    faults::assert_exactly_once(
        &db,
        ROBOT,
        outcome.samples_published,
        Duration::from_secs(20),
    )
    .await;
    assert!(
        outcome.batches_resent > 0,
        "nothing was re-sent: the outage did not test recovery"
    );
    assert!(
        outcome.stopped_s >= OUTAGE_S / 2.0,
        "the robot held only {:.1} s of the {OUTAGE_S} s without its base station",
        outcome.stopped_s
    );
    assert_eq!(outcome.wheel_incursions, 0, "a wheel came near an alarm");
    assert!(
        outcome.sim_time_s >= restored_at + AFTER_S - 1.0,
        "the mission did not go on after the outage"
    );
    h.stop().await;
    let _ = std::fs::remove_dir_all(&spool);
    eprintln!("wall time {:.1} s", wall.elapsed().as_secs_f64());
}
