//! The mission report from what the base station stored, for a real mission as
//! much as a simulated one: coverage from the stored detector samples, time per
//! mode and wheel passes near alarms from the robots' tracks, the targets with
//! their shapes, classes and decisions. [`summarise`] is pure; [`load`] reads
//! the store for it.
//!
//! What the store cannot say is scored elsewhere: truth (found, missed, false
//! alarms, IoU) needs a scenario, which `demine report --scenario` adds.

use std::collections::HashMap;

use demine_common::coverage::CoverageGrid;
use demine_common::geometry::{Pose2, RobotGeometry, wheel_points};
use serde::Serialize;
use serde_json::Value;

pub use crate::service::SENSING_MAX_H_M;
use crate::service::{COIL_FOOTPRINT_M, COVERAGE_CELL_M};
use crate::store::{AcceptedDecision, AlarmRow, Store, StoreError, TargetRow, TrackRow};

/// HRATC explosion radius around an alarm, to a wheel's contact point (m).
pub const WHEEL_RADIUS_M: f64 = 0.3;
/// Track points further apart than this (s) are a gap (telemetry lost, a restart):
/// its time counts toward no mode and its path is not guessed.
pub const TRACK_GAP_S: f64 = 5.0;
/// Between two track points the pose is interpolated in steps of at most this (m)...
const STEP_M: f64 = 0.02;
/// ...and this (rad).
const STEP_RAD: f64 = 0.02;

/// One robot as the store knows it.
#[derive(Debug, Clone, Default)]
pub struct RobotRecord {
    pub robot_id: String,
    pub track: Vec<TrackRow>,
    /// Its last mission's field.
    pub field: Option<Vec<[f64; 2]>>,
    /// Its last telemetry, as stored.
    pub last_telemetry: Option<Value>,
    /// Its alarms.
    pub alarms: Vec<AlarmRow>,
    /// Decisions it accepted.
    pub decisions: Vec<AcceptedDecision>,
}

/// What one robot did.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RobotSummary {
    pub robot_id: String,
    /// From its first track point to its last (its own clock, s).
    pub time_s: f64,
    /// Its mode at the last telemetry.
    pub mode: Option<String>,
    pub mission_complete: bool,
    /// The share of its field it says it covered (its own 5 cm grid).
    pub reported_coverage_fraction: Option<f64>,
    /// Search includes the turns between lanes.
    pub time_search_s: f64,
    pub time_shape_scan_s: f64,
    pub time_hold_s: f64,
    /// Entries of a wheel into the 0.3 m radius of one of its own alarms while that
    /// alarm was not decided "ignore".
    pub wheel_incursions: u64,
    pub head_contacts: u64,
    pub alarms: usize,
}

/// A target as the base station holds it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TargetSummary {
    pub target_id: i64,
    pub x_m: f64,
    pub y_m: f64,
    pub state: String,
    pub class: Option<String>,
    pub decision: Option<String>,
    pub confidence: Option<f64>,
    /// The latest reconstruction's outline (GeoJSON), if any.
    pub shape: Option<Value>,
    pub alarms: usize,
}

/// The mission as the store saw it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    /// The longest robot track (s).
    pub sim_time_s: f64,
    pub mission_complete: bool,
    /// The robots' fields together (cells counted once, m^2).
    pub field_area_m2: f64,
    /// Share of those 5 cm cells a stored sample's coil footprint passed over.
    pub coverage_fraction: f64,
    pub wheel_incursions: u64,
    pub head_contacts: u64,
    /// The middle coil above the ground in the stored samples taken with the head
    /// down (at most [`SENSING_MAX_H_M`]), m.
    pub head_height_mean_m: f64,
    pub head_height_max_m: f64,
    pub time_search_s: f64,
    pub time_shape_scan_s: f64,
    pub time_hold_s: f64,
    pub robots: Vec<RobotSummary>,
    pub targets: Vec<TargetSummary>,
}

/// An alarm as the wheel check sees it: a hazard from when it was raised until an
/// accepted "ignore" (or for good).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hazard {
    pub x_m: f64,
    pub y_m: f64,
    pub from_t_s: f64,
    pub until_t_s: f64,
}

/// A robot's hazards: its alarms, each until its "ignore" was accepted. An "ignore"
/// whose time the store did not keep (stores from before it did) leaves the alarm a
/// hazard for good: the check errs on the side of counting.
pub fn hazards_of(robot: &RobotRecord) -> Vec<Hazard> {
    robot
        .alarms
        .iter()
        .map(|a| {
            let until_t_s = robot
                .decisions
                .iter()
                .filter(|d| d.alarm_id == a.alarm_id as u64 && d.decision == "ignore")
                .filter_map(|d| d.acked_t_s)
                .fold(f64::INFINITY, f64::min);
            Hazard {
                x_m: a.x_m,
                y_m: a.y_m,
                from_t_s: a.t_s,
                until_t_s,
            }
        })
        .collect()
}

fn pose_of(p: &TrackRow) -> Pose2 {
    Pose2 {
        x_m: p.x_m,
        y_m: p.y_m,
        yaw_rad: p.yaw_rad,
    }
}

/// How often a wheel entered a hazard's radius while the hazard stood, along the
/// track interpolated between its points (gaps longer than [`TRACK_GAP_S`] are not
/// interpolated: only the points either side are checked).
pub fn wheel_incursions(
    track: &[TrackRow],
    hazards: &[Hazard],
    geometry: &RobotGeometry,
    radius_m: f64,
) -> u64 {
    let mut inside = vec![false; hazards.len()];
    let mut count = 0;
    let mut check = |pose: &Pose2, t_s: f64, inside: &mut [bool]| {
        let wheels = wheel_points(geometry, pose);
        for (k, h) in hazards.iter().enumerate() {
            let near = t_s >= h.from_t_s
                && t_s < h.until_t_s
                && wheels
                    .iter()
                    .any(|w| (w[0] - h.x_m).hypot(w[1] - h.y_m) < radius_m);
            if near && !inside[k] {
                count += 1;
            }
            inside[k] = near;
        }
    };
    for (i, p) in track.iter().enumerate() {
        let Some(next) = track.get(i + 1) else {
            check(&pose_of(p), p.t_s, &mut inside);
            break;
        };
        let dt = next.t_s - p.t_s;
        if !(0.0..=TRACK_GAP_S).contains(&dt) {
            check(&pose_of(p), p.t_s, &mut inside);
            continue;
        }
        let turn = (next.yaw_rad - p.yaw_rad + std::f64::consts::PI)
            .rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        let dist = (next.x_m - p.x_m).hypot(next.y_m - p.y_m);
        let steps = ((dist / STEP_M).max(turn.abs() / STEP_RAD).ceil() as usize).clamp(1, 10_000);
        for k in 0..steps {
            let f = k as f64 / steps as f64;
            let pose = Pose2 {
                x_m: p.x_m + f * (next.x_m - p.x_m),
                y_m: p.y_m + f * (next.y_m - p.y_m),
                yaw_rad: p.yaw_rad + f * turn,
            };
            check(&pose, p.t_s + f * dt, &mut inside);
        }
    }
    count
}

/// Time per mode along a track: each interval counts toward the mode of the point
/// that opens it; gaps longer than [`TRACK_GAP_S`] count toward none.
/// Returns (search, shape scan, hold) in seconds.
pub fn time_per_mode(track: &[TrackRow]) -> (f64, f64, f64) {
    let (mut search, mut scan, mut hold) = (0.0, 0.0, 0.0);
    for w in track.windows(2) {
        let dt = w[1].t_s - w[0].t_s;
        if !(0.0..=TRACK_GAP_S).contains(&dt) {
            continue;
        }
        match w[0].mode.as_str() {
            "search" => search += dt,
            "shape_scan" => scan += dt,
            "await_decision" => hold += dt,
            _ => {}
        }
    }
    (search, scan, hold)
}

/// What the stored samples say: the coverage grid their coil footprints marked and
/// the middle coil's height while the head was down.
#[derive(Debug, Clone)]
pub struct SampleView {
    pub coverage: CoverageGrid,
    pub head_height_sum_m: f64,
    pub head_height_n: u64,
    pub head_height_max_m: f64,
}

impl SampleView {
    pub fn new(coverage: CoverageGrid) -> Self {
        Self {
            coverage,
            head_height_sum_m: 0.0,
            head_height_n: 0,
            head_height_max_m: 0.0,
        }
    }

    /// Counts one sample: only with the coil at most [`SENSING_MAX_H_M`] up.
    pub fn add(&mut self, coil: u8, x_m: f64, y_m: f64, h_m: f64) {
        // NaN heights fail this too.
        if h_m.is_nan() || h_m > SENSING_MAX_H_M {
            return;
        }
        self.coverage.mark_disk(x_m, y_m, COIL_FOOTPRINT_M);
        if coil == 1 {
            self.head_height_sum_m += h_m;
            self.head_height_n += 1;
            self.head_height_max_m = self.head_height_max_m.max(h_m);
        }
    }
}

/// Puts the robots, the targets and what the samples said together.
pub fn summarise(
    robots: &[RobotRecord],
    targets: &[TargetSummary],
    samples: &SampleView,
    geometry: &RobotGeometry,
) -> Summary {
    let mut out = Vec::new();
    for r in robots {
        let (search, scan, hold) = time_per_mode(&r.track);
        let tel = r.last_telemetry.as_ref();
        let mode = tel
            .and_then(|t| t.get("mode"))
            .and_then(Value::as_str)
            .map(str::to_string);
        let time_s = match (r.track.first(), r.track.last()) {
            (Some(a), Some(b)) => (b.t_s - a.t_s).max(0.0),
            _ => 0.0,
        };
        out.push(RobotSummary {
            robot_id: r.robot_id.clone(),
            time_s,
            mission_complete: mode.as_deref() == Some("complete"),
            mode,
            reported_coverage_fraction: tel
                .and_then(|t| t.get("coverage_fraction"))
                .and_then(Value::as_f64),
            time_search_s: search,
            time_shape_scan_s: scan,
            time_hold_s: hold,
            wheel_incursions: wheel_incursions(&r.track, &hazards_of(r), geometry, WHEEL_RADIUS_M),
            head_contacts: tel
                .and_then(|t| t.get("head_contacts"))
                .and_then(Value::as_u64)
                .unwrap_or(0),
            alarms: r.alarms.len(),
        });
    }
    Summary {
        sim_time_s: out.iter().map(|r| r.time_s).fold(0.0, f64::max),
        mission_complete: !out.is_empty() && out.iter().all(|r| r.mission_complete),
        field_area_m2: samples.coverage.field_area_m2(),
        coverage_fraction: samples.coverage.fraction(),
        wheel_incursions: out.iter().map(|r| r.wheel_incursions).sum(),
        head_contacts: out.iter().map(|r| r.head_contacts).sum(),
        head_height_mean_m: if samples.head_height_n > 0 {
            samples.head_height_sum_m / samples.head_height_n as f64
        } else {
            0.0
        },
        head_height_max_m: samples.head_height_max_m,
        time_search_s: out.iter().map(|r| r.time_search_s).sum(),
        time_shape_scan_s: out.iter().map(|r| r.time_shape_scan_s).sum(),
        time_hold_s: out.iter().map(|r| r.time_hold_s).sum(),
        robots: out,
        targets: targets.to_vec(),
    }
}

/// Reads everything the report needs from the store and summarises it. `field`
/// overrides the robots' own mission fields (a scenario's, say). Reads every stored
/// sample once: about a second per million samples.
pub fn load(
    store: &Store,
    field: Option<&[[f64; 2]]>,
    geometry: &RobotGeometry,
) -> Result<Summary, StoreError> {
    let mut alarms: HashMap<String, Vec<AlarmRow>> = HashMap::new();
    for a in store.alarms()? {
        alarms.entry(a.robot_id.clone()).or_default().push(a);
    }
    let mut decisions: HashMap<String, Vec<AcceptedDecision>> = HashMap::new();
    for d in store.accepted_decisions()? {
        decisions.entry(d.robot_id.clone()).or_default().push(d);
    }
    let mut robots = Vec::new();
    for row in store.robots()? {
        let id = row.robot_id.clone();
        robots.push(RobotRecord {
            track: store.track_rows(&id)?,
            field: store.latest_mission_field(&id)?,
            last_telemetry: row.last_telemetry.clone(),
            alarms: alarms.remove(&id).unwrap_or_default(),
            decisions: decisions.remove(&id).unwrap_or_default(),
            robot_id: id,
        });
    }
    let fields: Vec<Vec<[f64; 2]>> = match field {
        Some(f) => vec![f.to_vec()],
        None => robots.iter().filter_map(|r| r.field.clone()).collect(),
    };
    let mut samples = SampleView::new(CoverageGrid::over(&fields, COVERAGE_CELL_M));
    store.for_each_sample(|_, s| samples.add(s.coil, s.x_m, s.y_m, s.h_m))?;
    Ok(summarise(&robots, &targets(store)?, &samples, geometry))
}

/// Every target with its latest reconstruction's outline and confidence.
pub fn targets(store: &Store) -> Result<Vec<TargetSummary>, StoreError> {
    store
        .targets()?
        .into_iter()
        .map(|t| target_summary(store, t))
        .collect()
}

fn target_summary(store: &Store, t: TargetRow) -> Result<TargetSummary, StoreError> {
    let recon = store.latest_reconstruction(t.target_id)?.map(|(j, _)| j);
    Ok(TargetSummary {
        alarms: store.alarms_of_target(t.target_id)?.len(),
        confidence: recon
            .as_ref()
            .and_then(|r| r.get("confidence"))
            .and_then(Value::as_f64),
        shape: recon.and_then(|r| r.get("shape").cloned()),
        target_id: t.target_id,
        x_m: t.x_m,
        y_m: t.y_m,
        state: t.state,
        class: t.class,
        decision: t.decision,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(t_s: f64, x_m: f64, y_m: f64, mode: &str) -> TrackRow {
        TrackRow {
            t_s,
            x_m,
            y_m,
            yaw_rad: 0.0,
            mode: mode.into(),
            head_height_m: 0.1,
        }
    }

    /// Driving east along y = 0 from x = 0 to x = 4 in 1 s steps of 0.25 m.
    fn drive_east() -> Vec<TrackRow> {
        (0..=16)
            .map(|k| point(f64::from(k), 0.25 * f64::from(k), 0.0, "search"))
            .collect()
    }

    #[test]
    fn a_wheel_passing_an_alarm_counts_once_and_only_while_it_stands() {
        let g = RobotGeometry::default();
        // The left wheels run at y = +0.28: an alarm at (2, 0.4) is 0.12 m from them.
        let raised_before = Hazard {
            x_m: 2.0,
            y_m: 0.4,
            from_t_s: 0.0,
            until_t_s: f64::INFINITY,
        };
        assert_eq!(
            wheel_incursions(&drive_east(), &[raised_before], &g, 0.3),
            1
        );
        // Raised after the robot had passed, or ignored before it came: none.
        let raised_after = Hazard {
            from_t_s: 15.0,
            ..raised_before
        };
        let ignored = Hazard {
            until_t_s: 2.0,
            ..raised_before
        };
        assert_eq!(
            wheel_incursions(&drive_east(), &[raised_after, ignored], &g, 0.3),
            0
        );
        // 0.8 m to the side of the lane: no wheel comes within 0.3 m.
        let beside = Hazard {
            y_m: 0.8,
            ..raised_before
        };
        assert_eq!(wheel_incursions(&drive_east(), &[beside], &g, 0.3), 0);
    }

    #[test]
    fn between_track_points_the_path_is_interpolated_but_not_across_a_gap() {
        let g = RobotGeometry::default();
        // Two points 1 s apart either side of an alarm: the wheels pass it in between.
        let h = Hazard {
            x_m: 1.0,
            y_m: 0.28,
            from_t_s: 0.0,
            until_t_s: f64::INFINITY,
        };
        let hop = vec![
            point(0.0, 0.0, 0.0, "search"),
            point(1.0, 2.0, 0.0, "search"),
        ];
        assert_eq!(wheel_incursions(&hop, &[h], &g, 0.3), 1);
        // The same two points 60 s apart: where it went meanwhile is not known.
        let gap = vec![
            point(0.0, 0.0, 0.0, "search"),
            point(60.0, 2.0, 0.0, "search"),
        ];
        assert_eq!(wheel_incursions(&gap, &[h], &g, 0.3), 0);
    }

    #[test]
    fn an_ignore_ends_the_hazard_at_the_robots_acknowledgement() {
        let robot = RobotRecord {
            robot_id: "husky-1".into(),
            alarms: vec![AlarmRow {
                robot_id: "husky-1".into(),
                alarm_id: 3,
                x_m: 1.0,
                y_m: 2.0,
                strength: 900.0,
                t_s: 40.0,
                target_id: 1,
            }],
            decisions: vec![
                AcceptedDecision {
                    robot_id: "husky-1".into(),
                    alarm_id: 3,
                    decision: "ignore".into(),
                    acked_t_s: Some(95.0),
                },
                AcceptedDecision {
                    robot_id: "husky-1".into(),
                    alarm_id: 4,
                    decision: "ignore".into(),
                    acked_t_s: Some(50.0),
                },
            ],
            ..RobotRecord::default()
        };
        let h = hazards_of(&robot);
        assert_eq!(h.len(), 1);
        assert_eq!((h[0].from_t_s, h[0].until_t_s), (40.0, 95.0));
        // Without the acknowledgement's time the alarm stays a hazard.
        let mut old = robot.clone();
        old.decisions[0].acked_t_s = None;
        assert_eq!(hazards_of(&old)[0].until_t_s, f64::INFINITY);
    }

    #[test]
    fn time_per_mode_skips_gaps() {
        let track = vec![
            point(0.0, 0.0, 0.0, "search"),
            point(1.0, 0.0, 0.0, "search"),
            point(2.0, 0.0, 0.0, "shape_scan"),
            point(4.0, 0.0, 0.0, "await_decision"),
            point(5.0, 0.0, 0.0, "search"),
            point(100.0, 0.0, 0.0, "search"),
            point(101.0, 0.0, 0.0, "complete"),
        ];
        assert_eq!(time_per_mode(&track), (3.0, 2.0, 1.0));
    }

    #[test]
    fn the_summary_adds_the_robots_up() {
        let field = vec![[0.0, -1.0], [4.0, -1.0], [4.0, 1.0], [0.0, 1.0]];
        let mut view = SampleView::new(CoverageGrid::over(
            std::slice::from_ref(&field),
            COVERAGE_CELL_M,
        ));
        for k in 0..=80 {
            view.add(1, 0.05 * f64::from(k), 0.0, 0.1);
        }
        // A sample with the head raised neither covers nor counts toward its height.
        view.add(1, 2.0, 0.8, 0.4);
        let one = RobotRecord {
            robot_id: "a".into(),
            track: drive_east(),
            field: Some(field),
            last_telemetry: Some(
                serde_json::json!({"mode": "complete", "head_contacts": 2, "coverage_fraction": 0.5}),
            ),
            ..RobotRecord::default()
        };
        let two = RobotRecord {
            robot_id: "b".into(),
            track: drive_east()[..5].to_vec(),
            last_telemetry: Some(serde_json::json!({"mode": "search"})),
            ..RobotRecord::default()
        };
        let s = summarise(&[one, two], &[], &view, &RobotGeometry::default());
        assert_eq!(s.robots.len(), 2);
        assert_eq!(s.sim_time_s, 16.0);
        assert!(!s.mission_complete, "one robot is still searching");
        assert_eq!(s.time_search_s, 20.0);
        assert_eq!(s.head_contacts, 2);
        assert!((s.field_area_m2 - 8.0).abs() < 1e-9);
        // A 0.2 m wide band along the 4 m lane of a 4 m x 2 m field: about a tenth.
        assert!(
            (0.08..0.14).contains(&s.coverage_fraction),
            "{}",
            s.coverage_fraction
        );
        assert_eq!(s.robots[0].reported_coverage_fraction, Some(0.5));
        assert!((s.head_height_mean_m - 0.1).abs() < 1e-12);
        assert!((s.head_height_max_m - 0.1).abs() < 1e-12);
        assert_eq!(view.coverage.is_covered(2.0, 0.8), Some(false));
    }
}
