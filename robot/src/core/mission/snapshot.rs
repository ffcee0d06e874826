//! A mission's progress as plain serde data, so a restarted agent carries on
//! where the last one stopped: the field and its plan, which leg and how far,
//! the coverage grid, every alarm with its decision, the keep-out zones and the
//! alarms still queued for a shape scan.
//!
//! What is not kept is what the agent re-learns within seconds: the height map
//! and sweep profile (the head stays raised until the laser has mapped the
//! ground again), the detector's baselines and the control loops' state. A
//! shape scan cut short is made again from the start; a leg is resumed from
//! the robot's pose. Time is not kept either: the first tick after
//! [`Agent::restore`] starts the clock afresh.

use demine_common::geometry::{Pose2, RobotGeometry};
use serde::{Deserialize, Serialize};

use super::{Activity, Agent, AgentConfig, Mode, ResumePoint};
use crate::core::alarm::AlarmBook;
use crate::core::metrics::{CoverageGrid, MissionMetrics, Stats};
use crate::core::planner::{CoveragePlan, KeepOut, Leg, LegKind};

/// A leg of the plan without its detours (they follow from the keep-outs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedLeg {
    pub kind: LegKind,
    pub start: [f64; 2],
    pub end: [f64; 2],
    pub next_side: f64,
}

/// What the agent was doing, in terms a new agent can pick up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SavedActivity {
    /// Driving the current leg.
    Follow,
    /// In the shape scan of this alarm: it is made again.
    Rescan { alarm_id: u64 },
    /// Holding clear of this alarm until the base station decides.
    Hold { alarm_id: u64 },
    /// Driving straight back to a point of the plan.
    Reposition { target: [f64; 2], heading_rad: f64 },
    /// Reversing along the wheels' own trail.
    Backtrack,
}

/// Everything [`Agent::restore`] needs to continue a mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionSnapshot {
    pub mode: Mode,
    pub paused_from: Option<Mode>,
    pub field: Vec<[f64; 2]>,
    /// The plan's legs, once planned (its field is `field`).
    pub legs: Option<Vec<SavedLeg>>,
    pub lane_spacing_m: f64,
    pub leg: usize,
    pub done_length_m: f64,
    pub activity: SavedActivity,
    /// Where to rejoin the plan after the queued alarms: (leg, pose).
    pub resume: Option<(usize, Pose2)>,
    /// Alarms raised but not yet shape-scanned, in order.
    pub pending: Vec<u64>,
    pub book: AlarmBook,
    pub keep_outs: Vec<KeepOut>,
    pub coverage: Option<CoverageGrid>,
    pub head_height: Stats,
    pub metrics: MissionMetrics,
    pub trail: Vec<[f64; 2]>,
    pub backtrack: Vec<[f64; 2]>,
    pub gap_rounds: u32,
    /// Index of the first gap leg (absent in snapshots from before gap legs could be
    /// dropped).
    #[serde(default)]
    pub gap_from: Option<usize>,
    /// Field and covered area (m^2) of the missions the robot ran before this one.
    #[serde(default)]
    pub earlier_m2: [f64; 2],
}

impl MissionSnapshot {
    /// True while the mission still has work to do (a restart resumes it).
    pub fn unfinished(&self) -> bool {
        !matches!(self.mode, Mode::Idle | Mode::Complete | Mode::Aborted)
    }
}

impl Agent {
    /// The mission's progress, for the spool.
    pub fn snapshot(&self) -> MissionSnapshot {
        let activity = match self.activity {
            // A restart in the middle of an escape follows the leg, and escapes
            // again if the wheel check refuses that.
            Activity::Follow | Activity::Escape { .. } => SavedActivity::Follow,
            Activity::Scan(scan) => SavedActivity::Rescan {
                alarm_id: scan.alarm_id,
            },
            Activity::Hold { alarm_id } => SavedActivity::Hold { alarm_id },
            Activity::Reposition {
                target,
                heading_rad,
            } => SavedActivity::Reposition {
                target,
                heading_rad,
            },
            Activity::Backtrack => SavedActivity::Backtrack,
        };
        MissionSnapshot {
            mode: self.mode,
            paused_from: self.paused_from,
            field: self.field.clone(),
            legs: self.plan.as_ref().map(|p| {
                p.legs
                    .iter()
                    .map(|l| SavedLeg {
                        kind: l.kind,
                        start: l.start,
                        end: l.end,
                        next_side: l.next_side,
                    })
                    .collect()
            }),
            lane_spacing_m: self.plan.as_ref().map_or(0.0, |p| p.lane_spacing_m),
            leg: self.leg,
            done_length_m: self.done_length_m,
            activity,
            resume: self.resume.map(|r| (r.leg, r.pose)),
            pending: self.pending.iter().copied().collect(),
            book: self.book.clone(),
            keep_outs: self.keep_outs.clone(),
            coverage: self.coverage.clone(),
            head_height: self.head_height,
            metrics: self.metrics.clone(),
            trail: self.trail.iter().copied().collect(),
            backtrack: self.backtrack.iter().copied().collect(),
            gap_rounds: self.gap_rounds,
            gap_from: self.gap_from,
            earlier_m2: self.earlier_m2,
        }
    }

    /// A fresh agent that continues the mission `snap` describes. A shape scan
    /// that was under way is queued again, first.
    pub fn restore(cfg: AgentConfig, geometry: RobotGeometry, snap: MissionSnapshot) -> Self {
        let mut agent = Agent::new(cfg, geometry);
        // Restored mid-mission: not where the team set the robot down.
        agent.fresh = false;
        agent.field = snap.field.clone();
        agent.plan = snap.legs.map(|legs| CoveragePlan {
            field: snap.field,
            legs: legs
                .into_iter()
                .map(|l| Leg::new(l.kind, l.start, l.end, l.next_side))
                .collect(),
            lane_spacing_m: snap.lane_spacing_m,
        });
        agent.leg = snap.leg;
        agent.done_length_m = snap.done_length_m;
        agent.pending = snap.pending.into_iter().collect();
        agent.activity = match snap.activity {
            SavedActivity::Follow => Activity::Follow,
            SavedActivity::Rescan { alarm_id } => {
                if !agent.pending.contains(&alarm_id) {
                    agent.pending.push_front(alarm_id);
                }
                Activity::Follow
            }
            SavedActivity::Hold { alarm_id } => Activity::Hold { alarm_id },
            SavedActivity::Reposition {
                target,
                heading_rad,
            } => Activity::Reposition {
                target,
                heading_rad,
            },
            SavedActivity::Backtrack => Activity::Backtrack,
        };
        agent.resume = snap.resume.map(|(leg, pose)| ResumePoint { leg, pose });
        agent.book = snap.book;
        agent.keep_outs = snap.keep_outs;
        agent.coverage = snap.coverage;
        agent.head_height = snap.head_height;
        agent.metrics = snap.metrics;
        agent.trail = snap.trail.into_iter().collect();
        agent.backtrack = snap.backtrack.into_iter().collect();
        agent.gap_rounds = snap.gap_rounds;
        agent.gap_from = snap.gap_from;
        agent.earlier_m2 = snap.earlier_m2;
        agent.paused_from = snap.paused_from;
        // Set directly: a restore is not a mode change to report.
        agent.mode = snap.mode;
        agent.replan_detours();
        agent
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::sensors::{JointReadings, PoseFix};

    #[test]
    fn a_restored_agent_continues_the_mission() {
        let field = vec![[0.0, 0.0], [8.0, 0.0], [8.0, 5.0], [0.0, 5.0]];
        let mut agent = Agent::new(AgentConfig::default(), RobotGeometry::default());
        agent.start_mission(field, 0.0).expect("valid field");
        let fix = PoseFix {
            t_s: 0.0,
            pose: Pose2 {
                x_m: 0.7,
                y_m: 0.7,
                yaw_rad: 0.0,
            },
            rtk_fixed: true,
        };
        agent.tick(0.01, &fix, &JointReadings::default());
        let snap = agent.snapshot();
        assert!(snap.unfinished());
        assert!(snap.legs.as_ref().is_some_and(|l| !l.is_empty()));
        let back = Agent::restore(
            AgentConfig::default(),
            RobotGeometry::default(),
            snap.clone(),
        );
        assert_eq!(back.mode(), Mode::Search);
        assert_eq!(
            back.plan().map(|p| p.legs.len()),
            agent.plan().map(|p| p.legs.len())
        );
        assert_eq!(back.snapshot(), snap);
    }
}
