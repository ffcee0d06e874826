//! The robot agent's async shell: moves data between a [`Hardware`] backend,
//! the pure [`Agent`] core and zenoh. It publishes telemetry, detector batches,
//! alarms and shape-scan status on the key space, holds the liveliness token,
//! and applies (and acknowledges) the base station's commands.
//!
//! Time is the hardware's: the simulator advances on the loop's ticks, and
//! `speedup` paces simulated time against wall time (or not at all); a
//! real-time backend (the Husky) is polled once per tick of wall time.
//!
//! Stops: when the hardware names a stop reason (its watchdog: stale sensor,
//! e-stop, lost RTK fix) or the base station has been gone longer than
//! [`RunOptions::base_station_lost_s`], the agent is paused, the base held
//! still and the reason published in telemetry; once the reason clears, a
//! mission paused that way resumes (an operator's pause stays).
//!
//! Faults: every detector batch goes through the [`Spool`] (in `spool_dir`, or
//! in memory without one) before it is published, and stays there until the
//! base station acknowledges it (`SamplesStored`); unacknowledged batches are
//! re-sent while a base station is alive, so a link outage or a base-station
//! restart loses no sample. The mission's progress is saved in the spool on
//! every alarm, decision and mode change and every few seconds; started on a
//! spool with an unfinished mission, the agent resumes it (same alarms, ids,
//! coverage and plan; sample sequence numbers continue).

use std::future::Future;
use std::time::Duration;

use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{
    self, Alarm as WireAlarm, CommandAck, CommandAction, Decision as WireDecision, DetectorBatch,
    DetectorSample, Message, MissionProgress, RobotMode, ScanState, ShapeScanStatus, Telemetry,
};
use serde::Serialize;
use zenoh::qos::CongestionControl;
use zenoh_ext::{AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

use crate::config::RobotConfig;
use crate::core::{Agent, AgentEvent, Decision, MissionMetrics, Mode, ScanArea};
use crate::hardware::Hardware;
use crate::spool::{MISSION_FORMAT, SavedMission, Spool, SpoolError};

/// Appended batches are synced and published in groups at most this far apart
/// (wall time); a real-time backend syncs every batch.
const SYNC_EVERY: Duration = Duration::from_millis(100);
/// An unacknowledged batch is published again after this long (wall time).
const RESEND_AFTER: Duration = Duration::from_secs(2);
/// How long an exiting agent keeps re-sending unacknowledged batches.
const FLUSH_FOR: Duration = Duration::from_secs(10);
/// While flushing at exit, an unacknowledged batch is re-sent this often.
const FLUSH_RESEND_AFTER: Duration = Duration::from_millis(500);
/// At most this many batches are re-sent per control chunk.
const MAX_RESEND: usize = 50;
/// Detector batches the advanced publisher keeps for late joiners and misses.
const PUBLISHER_CACHE_BATCHES: usize = 100;
/// The mission is saved at least this often (hardware time, s).
const SAVE_EVERY_S: f64 = 2.0;

/// Errors that end the agent.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error(transparent)]
    Link(#[from] demine_link::LinkError),
    #[error("zenoh {what}: {reason}")]
    Zenoh { what: &'static str, reason: String },
    #[error("mission: {0}")]
    Mission(String),
    #[error("spool: {0}")]
    Spool(#[from] SpoolError),
}

fn zerr(what: &'static str) -> impl FnOnce(zenoh::Error) -> RuntimeError {
    move |e| RuntimeError::Zenoh {
        what,
        reason: e.to_string(),
    }
}

/// How a run is driven.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Simulated seconds per wall second; `None` runs as fast as possible.
    pub speedup: Option<f64>,
    /// Stop after this much hardware time (s).
    pub max_time_s: Option<f64>,
    /// Start a mission over this field at once, without a base station command.
    pub autostart_field: Option<Vec<[f64; 2]>>,
    /// End the run when the mission completes.
    pub exit_on_complete: bool,
    /// Once a base station's liveliness token has been seen, stop when none
    /// has been alive for this long (s).
    pub base_station_lost_s: Option<f64>,
}

/// What a run leaves behind: the agent's metrics plus safety audits.
#[derive(Debug, Clone, Serialize)]
pub struct RunOutcome {
    pub robot_id: String,
    pub sim_time_s: f64,
    pub mission_complete: bool,
    pub metrics: MissionMetrics,
    /// Wheel entries within 0.3 m of an alarm that had no `ignore` decision.
    pub wheel_incursions: u64,
    /// Alarms raised: (id, x, y, decision).
    pub alarms: Vec<AlarmOutcome>,
    /// Sequence numbers handed out so far (across restarts on one spool).
    pub samples_published: u64,
    /// Detector batches published again because the base station had not
    /// acknowledged them.
    pub batches_resent: u64,
    /// Batches still unacknowledged at exit (kept in the spool).
    pub batches_unacked: u64,
    /// Hardware time spent held by a stop reason (lost base station, watchdog) (s).
    pub stopped_s: f64,
    /// Middle-coil true height statistics (simulator only).
    pub true_head_height_mean_m: Option<f64>,
    pub true_head_height_max_m: Option<f64>,
    /// The backend's link counters (received, malformed, ...), if it keeps any.
    pub hardware_counters: std::collections::BTreeMap<String, u64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct AlarmOutcome {
    pub alarm_id: u64,
    pub x_m: f64,
    pub y_m: f64,
    pub decision: Option<String>,
}

/// The explosion radius of the HRATC rules (m).
pub const WHEEL_SAFETY_RADIUS_M: f64 = 0.3;

fn wire_mode(m: Mode) -> RobotMode {
    match m {
        Mode::Idle => RobotMode::Idle,
        Mode::Search => RobotMode::Search,
        Mode::ShapeScan => RobotMode::ShapeScan,
        Mode::AwaitDecision => RobotMode::AwaitDecision,
        Mode::Paused => RobotMode::Paused,
        Mode::Aborted => RobotMode::Aborted,
        Mode::Complete => RobotMode::Complete,
        Mode::SafeStop(_) => RobotMode::SafeStop,
    }
}

struct ScanWindow {
    first_seq: u64,
    x_m: f64,
    y_m: f64,
}

/// Runs the agent until `shutdown` resolves, the time limit passes, or (with
/// `exit_on_complete`) the mission completes.
pub async fn run<H: Hardware>(
    cfg: RobotConfig,
    mut hw: H,
    opts: RunOptions,
    shutdown: impl Future<Output = ()>,
) -> Result<RunOutcome, RuntimeError> {
    cfg.validate()
        .map_err(|e| RuntimeError::Mission(e.to_string()))?;
    let id = cfg.robot_id.clone();
    let session = demine_link::open(&cfg.zenoh).await?;
    let _token = session
        .liveliness()
        .declare_token(keys::robot_key(&id, RobotTopic::Alive))
        .await
        .map_err(zerr("declaring the liveliness token"))?;
    let detector_pub = session
        .declare_publisher(keys::robot_key(&id, RobotTopic::Detector))
        .encoding(demine_link::cbor())
        .congestion_control(CongestionControl::Block)
        // The cache bridges short gaps (a few seconds of batches); the spool
        // re-sends whatever the base station has not acknowledged.
        .cache(CacheConfig::default().max_samples(PUBLISHER_CACHE_BATCHES))
        .sample_miss_detection(MissDetectionConfig::default().heartbeat(Duration::from_millis(500)))
        .publisher_detection()
        .await
        .map_err(zerr("declaring the detector publisher"))?;
    let (cmd_tx, mut cmd_rx) = tokio::sync::mpsc::unbounded_channel();
    let _cmd_sub = session
        .declare_subscriber(keys::robot_key(&id, RobotTopic::Cmd))
        .callback(move |s| {
            let _ = cmd_tx.send(demine_link::decode_sample(&s));
        })
        .await
        .map_err(zerr("declaring the command subscriber"))?;

    let bases = BaseWatch::declare(&session, opts.base_station_lost_s).await?;
    let acked = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let acked_cb = acked.clone();
    let ack_robot = id.clone();
    let _stored_sub = session
        .declare_subscriber(keys::robot_key(&id, RobotTopic::Stored))
        .callback(move |s| {
            if let Ok(Message::SamplesStored(a)) = demine_link::decode_sample(&s)
                && a.robot_id == ack_robot
            {
                acked_cb.fetch_max(a.next_seq, std::sync::atomic::Ordering::Relaxed);
            }
        })
        .await
        .map_err(zerr("declaring the stored-samples subscriber"))?;

    let mut spool = match &cfg.spool_dir {
        Some(dir) => Spool::open(dir)?,
        None => Spool::memory(),
    };
    let saved = spool
        .load_mission()?
        .filter(|m| m.robot_id == id && m.agent.unfinished());
    let mut telemetry_seq = 0u64;
    // The mission last accepted (telemetry reports it; unknown after a restart).
    let mut mission_id: Option<u64> = None;
    let mut paused_by_stop = false;
    let mut agent = match saved {
        Some(m) => {
            tracing::info!(
                robot = %id,
                mode = ?m.agent.mode,
                leg = m.agent.leg,
                alarms = m.agent.book.all().len(),
                next_seq = spool.next_seq(),
                unacked_batches = spool.unacked_batches(),
                "resuming the mission saved in the spool"
            );
            telemetry_seq = m.telemetry_seq;
            paused_by_stop = m.paused_by_stop;
            Agent::restore(cfg.agent.clone(), cfg.geometry, m.agent)
        }
        None => Agent::new(cfg.agent.clone(), cfg.geometry),
    };
    if paused_by_stop && agent.mode() == Mode::Paused {
        // Paused by a stop reason of the last life: it goes on unless one holds now.
        agent.resume();
        paused_by_stop = false;
    }
    if agent.mode() != Mode::Idle {
        if opts.autostart_field.is_some() {
            tracing::warn!(robot = %id, "--autostart-field ignored: resuming the saved mission");
        }
    } else if let Some(field) = &opts.autostart_field {
        tracing::warn!(robot = %id, "starting a mission from --autostart-field without a base station: bench use only");
        agent
            .start_mission(field.clone(), hw.now_s())
            .map_err(|e| RuntimeError::Mission(e.to_string()))?;
    }

    let dt = 1.0 / cfg.control_hz;
    let ticks_per_chunk = (cfg.batch_period_s / dt).round().max(1.0) as usize;
    let telemetry_every = (1.0 / cfg.telemetry_hz).max(dt);
    let mut next_telemetry = 0.0;
    let mut seq = spool.next_seq();
    let mut last_sync = tokio::time::Instant::now();
    let mut next_save = hw.now_s() + SAVE_EVERY_S;
    let mut pending: Vec<DetectorSample> = Vec::new();
    let mut scans: std::collections::HashMap<u64, ScanWindow> = std::collections::HashMap::new();
    let mut inside: std::collections::HashSet<u64> = std::collections::HashSet::new();
    let mut incursions = 0u64;
    let (mut true_h_sum, mut true_h_n, mut true_h_max) = (0.0, 0u64, f64::MIN);
    let mut last_frame = hw.poll();
    let wall_start = tokio::time::Instant::now();
    let t0 = hw.now_s();
    let mut stop_reason: Option<String> = None;
    // Whether the agent's own safe stop has been reported (once per stop).
    let mut safe_stop_logged = false;
    let mut escapes_logged = agent.escapes();
    let mut skips_logged = agent.metrics().legs_skipped;
    let mut stopped_s = 0.0;
    let real_time = hw.real_time();
    let mut ticker = tokio::time::interval(Duration::from_secs_f64(dt));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);

    'run: loop {
        for _ in 0..ticks_per_chunk {
            if real_time {
                tokio::select! {
                    _ = &mut shutdown => break 'run,
                    _ = ticker.tick() => {}
                }
            }
            hw.advance(dt);
            let mut frame = hw.poll();
            if let Some(lost) = bases.lost() {
                frame.stop_reason = Some(match frame.stop_reason.take() {
                    Some(r) => format!("{lost}; {r}"),
                    None => lost,
                });
            }
            for scan in &frame.laser {
                agent.on_laser(scan, &frame.joints, &frame.pose);
            }
            for r in &frame.detector {
                let located = agent.on_detector(r, &frame.joints, &frame.pose);
                let h_m = located.h_m.unwrap_or_else(|| {
                    cfg.geometry
                        .coil_in_body(frame.joints.sweep_rad, frame.joints.lift_rad, r.coil)
                        .2
                });
                pending.push(DetectorSample {
                    t_s: r.t_s,
                    seq,
                    coil: r.coil,
                    x_m: located.x_m,
                    y_m: located.y_m,
                    h_m,
                    ch: r.counts,
                    ground_m: located.ground_m,
                });
                seq += 1;
            }
            let act = if let Some(reason) = &frame.stop_reason {
                if stop_reason.as_deref() != Some(reason) {
                    tracing::warn!(robot = %id, reason, "stopping: the robot may not run");
                }
                match agent.mode() {
                    Mode::Search | Mode::ShapeScan | Mode::AwaitDecision => {
                        agent.pause();
                        paused_by_stop = true;
                    }
                    // The agent's own safe stop waits for the operator.
                    Mode::SafeStop(_) => agent.pause(),
                    _ => {}
                }
                stop_reason = Some(reason.clone());
                stopped_s += dt;
                let mut a = agent.tick(frame.t_s, &frame.pose, &frame.joints);
                a.v_mps = 0.0;
                a.omega_rad_s = 0.0;
                a
            } else {
                if let Some(r) = stop_reason.take() {
                    tracing::info!(robot = %id, cleared = r, "stop cleared");
                    if paused_by_stop && agent.mode() == Mode::Paused {
                        agent.resume();
                    }
                    paused_by_stop = false;
                }
                agent.tick(frame.t_s, &frame.pose, &frame.joints)
            };
            hw.actuate(&act);
            if agent.escapes() > escapes_logged {
                escapes_logged = agent.escapes();
                tracing::info!(
                    robot = %id,
                    t = frame.t_s,
                    state = agent.describe(),
                    "every move of the plan refused beside an alarm: escaping the corner"
                );
            }
            if agent.metrics().legs_skipped > skips_logged {
                skips_logged = agent.metrics().legs_skipped;
                tracing::warn!(
                    robot = %id,
                    t = frame.t_s,
                    state = agent.describe(),
                    "a leg of the plan cannot be driven beside an alarm: given up, its ground left to the gap lanes"
                );
            }
            match agent.mode() {
                Mode::SafeStop(reason) if !safe_stop_logged => {
                    safe_stop_logged = true;
                    tracing::warn!(
                        robot = %id,
                        t = frame.t_s,
                        reason = ?reason,
                        state = agent.describe(),
                        "safe stop: the agent stopped itself and waits for the operator"
                    );
                }
                Mode::SafeStop(_) => {}
                _ => safe_stop_logged = false,
            }
            agent.set_head_contacts(hw.head_contacts());
            if let Some(truth) = hw.truth() {
                let wheels = demine_common::geometry::wheel_points(&cfg.geometry, &truth.pose);
                // This robot's unresolved and avoided alarms, and other robots' hazards
                // it was given (keyed from the top of the id range).
                let foreign = agent.foreign_hazards();
                let hazards = agent
                    .alarms()
                    .iter()
                    .filter(|a| a.is_hazard())
                    .map(|a| (a.id, a.x_m, a.y_m))
                    .chain(
                        foreign
                            .iter()
                            .enumerate()
                            .map(|(i, h)| (u64::MAX - i as u64, h[0], h[1])),
                    );
                for (key, hx, hy) in hazards {
                    let near = wheels
                        .iter()
                        .any(|w| (w[0] - hx).hypot(w[1] - hy) < WHEEL_SAFETY_RADIUS_M);
                    if near && inside.insert(key) {
                        incursions += 1;
                        tracing::error!(robot = %id, x = hx, y = hy, "a wheel entered the 0.3 m radius of an unresolved alarm");
                    } else if !near {
                        inside.remove(&key);
                    }
                }
                if matches!(agent.mode(), Mode::Search | Mode::ShapeScan) {
                    let h = truth.coils[1].2;
                    true_h_sum += h;
                    true_h_n += 1;
                    true_h_max = true_h_max.max(h);
                }
            }
            last_frame = frame;
        }
        let now = hw.now_s();

        // Events before samples' batch closes, so scan windows bracket their samples.
        let events = agent.drain_events();
        // Write-ahead: the spool knows an alarm or a mode change before anyone else.
        if now >= next_save || events.iter().any(mission_changed) {
            next_save = now + SAVE_EVERY_S;
            save_mission(
                &spool,
                &agent,
                &hw,
                &last_frame,
                &id,
                paused_by_stop,
                telemetry_seq,
            )?;
        }
        for ev in events {
            match ev {
                AgentEvent::AlarmRaised {
                    id: alarm_id,
                    x_m,
                    y_m,
                    strength,
                    t_s,
                    part_of,
                } => {
                    let msg = Message::Alarm(WireAlarm {
                        robot_id: id.clone(),
                        alarm_id,
                        x_m,
                        y_m,
                        strength,
                        t_s,
                        part_of,
                    });
                    demine_link::put(&session, &keys::robot_key(&id, RobotTopic::Alarm), &msg)
                        .await?;
                    tracing::info!(robot = %id, alarm = alarm_id, x = x_m, y = y_m, strength, "alarm raised");
                }
                AgentEvent::ShapeScanStarted { alarm_id } => {
                    let (x_m, y_m) = agent
                        .alarms()
                        .iter()
                        .find(|a| a.id == alarm_id)
                        .map_or((0.0, 0.0), |a| (a.x_m, a.y_m));
                    scans.insert(
                        alarm_id,
                        ScanWindow {
                            first_seq: seq,
                            x_m,
                            y_m,
                        },
                    );
                    publish_scan(
                        &session,
                        &id,
                        alarm_id,
                        ScanState::Started,
                        0.0,
                        seq,
                        seq,
                        alarm_area(&cfg, x_m, y_m),
                        now,
                    )
                    .await?;
                }
                AgentEvent::ShapeScanProgress { alarm_id, fraction } => {
                    if let Some(w) = scans.get(&alarm_id) {
                        publish_scan(
                            &session,
                            &id,
                            alarm_id,
                            ScanState::InProgress,
                            fraction,
                            w.first_seq,
                            seq.max(1) - 1,
                            alarm_area(&cfg, w.x_m, w.y_m),
                            now,
                        )
                        .await?;
                    }
                }
                AgentEvent::ShapeScanDone { alarm_id, area } => {
                    if let Some(w) = scans.remove(&alarm_id) {
                        // Flush the scan's samples before announcing it done.
                        spool_batch(&mut spool, &id, &mut pending)?;
                        publish_due(&detector_pub, &mut spool, &bases, &mut last_sync, true)
                            .await?;
                        publish_scan(
                            &session,
                            &id,
                            alarm_id,
                            ScanState::Done,
                            1.0,
                            w.first_seq,
                            seq.max(1) - 1,
                            area,
                            now,
                        )
                        .await?;
                    }
                }
                AgentEvent::ShapeScanCancelled { alarm_id } => {
                    if let Some(w) = scans.remove(&alarm_id) {
                        publish_scan(
                            &session,
                            &id,
                            alarm_id,
                            ScanState::Aborted,
                            0.0,
                            w.first_seq,
                            seq.max(1) - 1,
                            alarm_area(&cfg, w.x_m, w.y_m),
                            now,
                        )
                        .await?;
                    }
                }
                AgentEvent::MissionComplete => {
                    tracing::info!(robot = %id, t = now, "mission complete")
                }
                other => tracing::debug!(robot = %id, event = ?other, "agent event"),
            }
        }
        spool_batch(&mut spool, &id, &mut pending)?;
        spool.ack(acked.load(std::sync::atomic::Ordering::Relaxed))?;
        publish_due(&detector_pub, &mut spool, &bases, &mut last_sync, real_time).await?;

        if now >= next_telemetry {
            next_telemetry = now + telemetry_every;
            let m = agent.metrics();
            let pose = last_frame.pose.pose;
            let (lat_deg, lon_deg) = cfg.origin.to_wgs84(pose.x_m, pose.y_m);
            let (_, _, head_z) = cfg.geometry.coil_in_body(
                last_frame.joints.sweep_rad,
                last_frame.joints.lift_rad,
                1,
            );
            let t = Telemetry {
                robot_id: id.clone(),
                t_s: now,
                seq: telemetry_seq,
                pose,
                lat_deg,
                lon_deg,
                speed_mps: last_frame.speed_mps,
                mode: wire_mode(agent.mode()),
                mission: MissionProgress {
                    mission_id,
                    progress: agent.progress(),
                    coverage_fraction: m.coverage_fraction,
                    area_covered_m2: m.area_covered_m2,
                },
                sweep_rad: last_frame.joints.sweep_rad,
                lift_rad: last_frame.joints.lift_rad,
                head_height_m: head_z,
                head_contacts: m.head_contacts,
                alarms_raised: m.alarms_raised,
                stop_reason: stop_reason.clone().or_else(|| match agent.mode() {
                    Mode::SafeStop(r) => Some(format!("{r:?}")),
                    _ => None,
                }),
            };
            telemetry_seq += 1;
            demine_link::put(
                &session,
                &keys::robot_key(&id, RobotTopic::Telemetry),
                &Message::Telemetry(t),
            )
            .await?;
        }

        while let Ok(decoded) = cmd_rx.try_recv() {
            match decoded {
                Ok(Message::Command(c)) => {
                    // The operator's word replaces an automatic pause.
                    paused_by_stop = false;
                    let (accepted, detail) = apply(&mut agent, &c.action, now);
                    tracing::info!(robot = %id, cmd = c.cmd_id, accepted, detail, "command");
                    if let (true, CommandAction::StartMission { mission_id: m, .. }) =
                        (accepted, &c.action)
                    {
                        mission_id = Some(*m);
                    }
                    if accepted {
                        // Saved before it is acknowledged: an accepted decision survives a restart.
                        save_mission(
                            &spool,
                            &agent,
                            &hw,
                            &last_frame,
                            &id,
                            paused_by_stop,
                            telemetry_seq,
                        )?;
                    }
                    let ack = Message::CommandAck(CommandAck {
                        robot_id: id.clone(),
                        cmd_id: c.cmd_id,
                        accepted,
                        detail,
                        t_s: now,
                    });
                    demine_link::put(&session, &keys::robot_key(&id, RobotTopic::Ack), &ack)
                        .await?;
                }
                Ok(other) => {
                    tracing::warn!(robot = %id, kind = other.kind(), "ignored a non-command message on the command key")
                }
                Err(e) => tracing::warn!(robot = %id, error = %e, "ignored a bad command payload"),
            }
        }

        if opts.exit_on_complete && agent.mode() == Mode::Complete {
            break;
        }
        if opts.max_time_s.is_some_and(|m| now - t0 >= m) {
            break;
        }
        // Pace simulated time against the wall clock, and let shutdown in.
        let wait = match opts.speedup {
            _ if real_time => Duration::ZERO,
            Some(x) if x > 0.0 => {
                let target = wall_start + Duration::from_secs_f64((now - t0) / x);
                target.saturating_duration_since(tokio::time::Instant::now())
            }
            _ => Duration::ZERO,
        };
        tokio::select! {
            _ = &mut shutdown => break,
            _ = tokio::time::sleep(wait) => {}
        }
    }

    hw.halt().await;
    spool_batch(&mut spool, &id, &mut pending)?;
    publish_due(&detector_pub, &mut spool, &bases, &mut last_sync, true).await?;
    flush_spool(&detector_pub, &mut spool, &bases, &acked).await?;
    save_mission(
        &spool,
        &agent,
        &hw,
        &last_frame,
        &id,
        paused_by_stop,
        telemetry_seq,
    )?;
    let metrics = agent.metrics();
    let outcome = RunOutcome {
        robot_id: id.clone(),
        sim_time_s: hw.now_s() - t0,
        mission_complete: agent.mode() == Mode::Complete,
        metrics,
        wheel_incursions: incursions,
        alarms: agent
            .alarms()
            .iter()
            .map(|a| AlarmOutcome {
                alarm_id: a.id,
                x_m: a.x_m,
                y_m: a.y_m,
                decision: a.decision.map(|d| match d {
                    Decision::Avoid => "avoid".to_string(),
                    Decision::Ignore => "ignore".to_string(),
                }),
            })
            .collect(),
        samples_published: seq,
        batches_resent: spool.resent(),
        batches_unacked: spool.unacked_batches() as u64,
        stopped_s,
        true_head_height_mean_m: (true_h_n > 0).then(|| true_h_sum / true_h_n as f64),
        true_head_height_max_m: (true_h_n > 0).then_some(true_h_max),
        hardware_counters: hw.counters(),
    };
    let _ = session.close().await;
    Ok(outcome)
}

/// Presence of base stations: their liveliness tokens, and since when none is up.
struct BaseWatch {
    state: std::sync::Arc<std::sync::Mutex<BaseSeen>>,
    limit_s: Option<f64>,
    _sub: Option<zenoh::pubsub::Subscriber<()>>,
}

#[derive(Default)]
struct BaseSeen {
    alive: std::collections::HashSet<String>,
    ever: bool,
    /// Wall time when the last token went away.
    gone_since: Option<tokio::time::Instant>,
}

impl BaseWatch {
    async fn declare(session: &zenoh::Session, limit_s: Option<f64>) -> Result<Self, RuntimeError> {
        let state = std::sync::Arc::new(std::sync::Mutex::new(BaseSeen::default()));
        let seen = state.clone();
        let sub = session
            .liveliness()
            .declare_subscriber(keys::all_bases_alive())
            .history(true)
            .callback(move |s| {
                let mut st = seen.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                let key = s.key_expr().as_str().to_string();
                match s.kind() {
                    zenoh::sample::SampleKind::Put => {
                        if !st.ever {
                            tracing::info!(base = %key, "base station seen: its link is watched from now on");
                        }
                        st.alive.insert(key);
                        st.ever = true;
                        st.gone_since = None;
                    }
                    zenoh::sample::SampleKind::Delete => {
                        st.alive.remove(&key);
                        if st.alive.is_empty() {
                            st.gone_since = Some(tokio::time::Instant::now());
                        }
                    }
                }
            })
            .await
            .map_err(zerr("declaring the base-station liveliness subscriber"))?;
        if let Some(limit) = limit_s {
            tracing::info!(
                limit_s = limit,
                "base-station link watchdog armed once a base station is seen"
            );
        }
        Ok(Self {
            state,
            limit_s,
            _sub: Some(sub),
        })
    }

    /// True while some base station's token is alive.
    fn present(&self) -> bool {
        let st = self
            .state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        !st.alive.is_empty()
    }

    /// The stop reason when the base station is lost, else `None`.
    fn lost(&self) -> Option<String> {
        let limit = self.limit_s?;
        let st = self
            .state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let since = st.gone_since.filter(|_| st.ever && st.alive.is_empty())?;
        (since.elapsed().as_secs_f64() > limit)
            .then(|| format!("base station link lost (none for {limit} s)"))
    }
}

fn apply(agent: &mut Agent, action: &CommandAction, now: f64) -> (bool, String) {
    match action {
        CommandAction::StartMission {
            mission_id,
            field,
            hazards,
        } => match agent.start_mission(field.clone(), now) {
            Ok(()) => {
                agent.set_foreign_hazards(hazards);
                (true, format!("mission {mission_id} started"))
            }
            Err(e) => (false, e.to_string()),
        },
        CommandAction::Pause => {
            agent.pause();
            (true, "paused".into())
        }
        CommandAction::Resume => {
            agent.resume();
            (true, "resumed".into())
        }
        CommandAction::Abort => {
            agent.abort();
            (true, "aborted".into())
        }
        CommandAction::Decision { alarm_id, decision } => {
            let d = match decision {
                WireDecision::Avoid => Decision::Avoid,
                WireDecision::Ignore => Decision::Ignore,
            };
            match agent.decide(*alarm_id, d) {
                Ok(()) => (true, format!("alarm {alarm_id}: {}", decision.as_str())),
                Err(e) => (false, e.to_string()),
            }
        }
    }
}

/// Whether an event changes what a restarted agent must know.
fn mission_changed(ev: &AgentEvent) -> bool {
    matches!(
        ev,
        AgentEvent::AlarmRaised { .. }
            | AgentEvent::ShapeScanStarted { .. }
            | AgentEvent::ShapeScanDone { .. }
            | AgentEvent::ShapeScanCancelled { .. }
            | AgentEvent::DecisionApplied { .. }
            | AgentEvent::ModeChanged { .. }
            | AgentEvent::MissionComplete
    )
}

/// Saves the mission in the spool (nothing before a mission starts).
fn save_mission<H: Hardware>(
    spool: &Spool,
    agent: &Agent,
    hw: &H,
    last_frame: &crate::hardware::SensorFrame,
    id: &str,
    paused_by_stop: bool,
    telemetry_seq: u64,
) -> Result<(), RuntimeError> {
    if agent.mode() == Mode::Idle {
        return Ok(());
    }
    let m = SavedMission {
        format: MISSION_FORMAT,
        robot_id: id.to_string(),
        hw_t_s: hw.now_s(),
        pose: hw.truth().map_or(last_frame.pose.pose, |t| t.pose),
        paused_by_stop,
        telemetry_seq,
        agent: agent.snapshot(),
    };
    Ok(spool.save_mission(&m)?)
}

/// Closes the pending samples into a batch and appends it to the spool.
fn spool_batch(
    spool: &mut Spool,
    id: &str,
    pending: &mut Vec<DetectorSample>,
) -> Result<(), RuntimeError> {
    let (Some(first), Some(last)) = (pending.first(), pending.last()) else {
        return Ok(());
    };
    let (first_seq, last_seq) = (first.seq, last.seq);
    let batch = Message::DetectorBatch(DetectorBatch {
        robot_id: id.to_string(),
        samples: std::mem::take(pending),
    });
    Ok(spool.append(first_seq, last_seq, protocol::encode(&batch))?)
}

/// Syncs the spool when due (or `force`d) and publishes what is due: new
/// batches, and unacknowledged ones again while a base station is alive.
async fn publish_due(
    publisher: &zenoh_ext::AdvancedPublisher<'_>,
    spool: &mut Spool,
    bases: &BaseWatch,
    last_sync: &mut tokio::time::Instant,
    force: bool,
) -> Result<(), RuntimeError> {
    let now = tokio::time::Instant::now();
    if spool.needs_sync() && (force || now.duration_since(*last_sync) >= SYNC_EVERY) {
        spool.sync()?;
        *last_sync = now;
    }
    let due = spool.take_due(now.into_std(), bases.present(), RESEND_AFTER, MAX_RESEND);
    for payload in due {
        publisher
            .put(payload)
            .await
            .map_err(zerr("publishing a detector batch"))?;
    }
    Ok(())
}

/// At exit, while a base station is alive, re-sends what it has not
/// acknowledged until it has everything or [`FLUSH_FOR`] has passed. What is
/// still unacknowledged stays in the spool for the next start.
async fn flush_spool(
    publisher: &zenoh_ext::AdvancedPublisher<'_>,
    spool: &mut Spool,
    bases: &BaseWatch,
    acked: &std::sync::atomic::AtomicU64,
) -> Result<(), RuntimeError> {
    let deadline = tokio::time::Instant::now() + FLUSH_FOR;
    loop {
        spool.ack(acked.load(std::sync::atomic::Ordering::Relaxed))?;
        if spool.unacked_batches() == 0
            || !bases.present()
            || tokio::time::Instant::now() >= deadline
        {
            break;
        }
        let now = tokio::time::Instant::now().into_std();
        for payload in spool.take_due(now, true, FLUSH_RESEND_AFTER, MAX_RESEND) {
            publisher
                .put(payload)
                .await
                .map_err(zerr("publishing a detector batch"))?;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    if spool.unacked_batches() > 0 {
        tracing::warn!(
            unacked_batches = spool.unacked_batches(),
            "exiting with batches the base station has not acknowledged; they stay in the spool"
        );
    }
    Ok(())
}

/// The area around an alarm while its scan is under way; the scan's own area
/// comes with its end.
fn alarm_area(cfg: &RobotConfig, x_m: f64, y_m: f64) -> ScanArea {
    ScanArea {
        x_m,
        y_m,
        half_size_m: cfg.agent.shape_window_m / 2.0 + 0.1,
    }
}

#[allow(clippy::too_many_arguments)]
async fn publish_scan(
    session: &zenoh::Session,
    id: &str,
    alarm_id: u64,
    state: ScanState,
    fraction: f64,
    first_seq: u64,
    last_seq: u64,
    area: ScanArea,
    t_s: f64,
) -> Result<(), RuntimeError> {
    let msg = Message::ShapeScanStatus(ShapeScanStatus {
        robot_id: id.to_string(),
        alarm_id,
        state,
        fraction,
        first_seq,
        last_seq: last_seq.max(first_seq),
        x_m: area.x_m,
        y_m: area.y_m,
        half_size_m: area.half_size_m,
        t_s,
    });
    Ok(demine_link::put(session, &keys::robot_key(id, RobotTopic::Scan), &msg).await?)
}
