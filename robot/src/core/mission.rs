//! The robot agent's mission core: the state machine that ties terrain profiling,
//! arm control, coverage planning, alarm detection and the wheel safety check
//! together. [`Agent`] is pure: the async shell feeds it sensor data and the time,
//! calls [`Agent::tick`] at 100 Hz and sends the returned [`Actuation`].
//!
//! Two speed modes as in the paper. **Search**: the base drives the plan's legs
//! continuously, at the highest speed for which the forward advance during one
//! half sweep stays within the coil's along-track coverage, while the arm sweeps
//! fast. **Shape scan** (after an alarm): stop, raise the head, back up until the
//! middle coil's arc lies before the target window, lower, then advance in 2 cm
//! steps with one slow 80 degree sweep between steps until the window has been
//! covered; then hold clear, head raised, until the base station decides.
//! `ignore` resumes the lane; `avoid` makes a keep-out zone the plan detours
//! around. `slow_only` is the paper's baseline: no shape scans, the whole field
//! stepped and swept slowly.

use std::collections::VecDeque;

use demine_common::geometry::{Pose2, RobotGeometry};
use serde::{Deserialize, Serialize};

use super::alarm::{AlarmBook, AlarmConfig, AlarmDetector, BookEntry, Decision};
use super::arm::{LiftPi, LiftPiConfig, SweepController, terrain_speed_limit};
use super::gaps::{GapParams, plan_gap_legs};
use super::heightmap::{HeightMap, HeightMapConfig};
use super::metrics::{CoverageGrid, MissionMetrics, Stats};
use super::planner::{
    CoveragePlan, KeepOut, Leg, LegKind, PlanError, PlannerConfig, follow_leg, inset_convex,
    normalise_field, plan_coverage, sweep_for_half_width_rad, swept_half_width_m, wrap_angle,
};
use super::profile::{ProfileConfig, ProfileRequest, SweepProfile, fuse_scan, map_profile};
use super::safety::check_motion;
use super::sensors::{DetectorReading, JointReadings, LaserScan, PoseFix};

mod snapshot;
pub use snapshot::{MissionSnapshot, SavedActivity, SavedLeg};

/// Agent parameters. Every field has a default; a TOML file may set any subset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Coil height above the ground to keep (m).
    pub set_height_m: f64,
    /// Least gap between the head and the highest ground under it (m).
    pub clearance_m: f64,
    /// Search sweep limits: +- this (rad).
    pub search_sweep_half_rad: f64,
    /// Search sweep speed (rad/s), capped by the joint and the detector response.
    pub search_sweep_speed_rad_s: f64,
    /// Sweep ramp (rad/s^2); gentle ramps keep the arm from shaking.
    pub sweep_accel_rad_s2: f64,
    /// Sweep limit on the hole side while a detour shifts the base (rad).
    pub detour_sweep_half_rad: f64,
    /// Shape scan (and slow mode) sweep arc (rad): the paper's 80 degrees.
    pub shape_sweep_arc_rad: f64,
    /// Shape scan sweep speed (rad/s).
    pub shape_sweep_speed_rad_s: f64,
    /// At the start of a searched leg (its first 0.5 m), the base waits up to this
    /// long (s) while the sweep's arc still meets ground the map does not know: after
    /// a turn in place the laser has only just looked along the new heading, and the
    /// head, rising over unknown ground while the base drives on, would leave a hole
    /// where the leg begins. 0: never wait.
    pub leg_start_hold_s: f64,
    /// Shape scan step (m).
    pub shape_step_m: f64,
    /// Take each shape-scan step while the sweep turns round at the arc's end,
    /// instead of stopping the sweep for it: the head is then at the window's
    /// edge, and a scan's steps no longer each cost a stop and a fresh ramp.
    pub shape_step_in_turn: bool,
    /// How much of the window lies behind the alarm along the heading (m).
    pub shape_window_behind_m: f64,
    /// Most steps a scan adds past its window while the object still responds.
    pub shape_max_extra_steps: u32,
    /// A scan goes on past its window while a sweep sees this share of the scan's peak
    /// (and at least the alarm's release level).
    pub shape_extend_share: f64,
    /// A scan ends before its window's far end once this many sweeps in a row,
    /// past the alarm, saw less than `shape_quiet_share` of the scan's peak (and
    /// less than the alarm's release level): a small object's response has died
    /// away and the rest of the window would be empty ground. 0: every scan
    /// covers its whole window.
    pub shape_quiet_steps: u32,
    /// Share of the scan's peak below which a sweep counts as quiet.
    pub shape_quiet_share: f64,
    /// Side of the square window around an alarm the middle coil must cover (m).
    pub shape_window_m: f64,
    /// Farthest to the side of the robot's line the window's centre goes (m):
    /// an alarm raised at the end of a wide search sweep is scanned with the
    /// window shifted back toward the line, where the 80-degree arc reaches.
    pub shape_cross_max_m: f64,
    /// Turn to face an alarm off to one side before its shape scan, where the wheels
    /// may (fewer steps: the window then lies square across the sweep's arc).
    pub shape_face_alarm: bool,
    /// A scan turned toward its alarm whose way back to its start is refused may
    /// start up to this much nearer its window (m), in three tries: the window's
    /// near edge is then met later in its sweeps, far better than a scan from
    /// beside (an alarm 0.75 m off the line leaves the far third of its object
    /// past the arm's reach). 0: the whole way back or no turn.
    pub shape_start_cut_max_m: f64,
    /// An alarm raised inside the window of a shape scan already made waits this long
    /// (s) for its decision before it gets a scan of its own: the window's samples
    /// already show it, and the base station passes a standing "avoid" of the target
    /// on at once. 0: every alarm gets its own scan.
    pub shape_reuse_wait_s: f64,
    /// Detector response time (s): the coil must not cross more than its footprint in it.
    pub detector_response_s: f64,
    /// Along-track coverage of one pass of the head (m): the coil footprint diameter.
    pub coil_coverage_m: f64,
    /// Overlap kept between successive half sweeps (m).
    pub sweep_overlap_m: f64,
    /// Cap of the search speed (m/s).
    pub search_speed_max_mps: f64,
    /// A reading in the search that reaches this share of the alarm threshold
    /// without reaching the threshold, away from any object the robot knows, slows
    /// the base to `suspect_speed_share` of its search speed for the next
    /// `suspect_slow_m`. The sweeps then pass the spot at half their spacing: a
    /// small object met only by the edge of a pass (a thin wire, a coil passing
    /// 8 cm to its side) is met again nearer and raises its alarm. 0: never.
    pub suspect_share: f64,
    pub suspect_speed_share: f64,
    pub suspect_slow_m: f64,
    /// Speed of repositioning moves with the head raised (m/s).
    pub reposition_speed_mps: f64,
    /// Speed of the 2 cm steps (m/s).
    pub step_speed_mps: f64,
    /// Profile older than this, or no laser scan for this long, means stale (s).
    pub profile_timeout_s: f64,
    /// The base stops when the pose fix is older than this (s).
    pub pose_timeout_s: f64,
    /// The base stops while the fix is not RTK-fixed.
    pub require_rtk: bool,
    /// Lift held when the profile is lost or the head is raised (rad); default: joint max.
    pub safe_lift_rad: Option<f64>,
    /// The lift reference looks this far ahead along the sweep (s).
    pub lift_lookahead_s: f64,
    /// Share of the lift's rate limit the sweep speed limit may plan with.
    pub lift_follow_fraction: f64,
    /// Laser tilt nodding: limits (rad) and period (s).
    pub tilt_min_rad: f64,
    pub tilt_max_rad: f64,
    pub tilt_period_s: f64,
    /// Laser nod (limits in rad, period in s) during a shape scan; by default the
    /// search's. The base then creeps 2 cm at a time while the arc swings wide
    /// beside it, and cells there not seen again within `profile.max_cell_age_s`
    /// read as unknown, which sends the head to its safe height at the arc's ends.
    /// A lower nod sees them again, but on grass the result hangs on the far limit
    /// by hundredths of a radian (`docs/field-guide.md`, "2026-12-20, later: why
    /// the demo's shapes fall short"), so it is not the default.
    pub scan_tilt_min_rad: f64,
    pub scan_tilt_max_rad: f64,
    pub scan_tilt_period_s: f64,
    /// During a shape scan, aim the nod's shallow end so the laser's centre line lands
    /// this far ahead of the arm's pivot (m) on the mapped ground there, instead of
    /// at `scan_tilt_max_rad`: as steep as it can be while still seeing the far edge
    /// of the band the head sweeps. None (the default): the fixed limit. With 0.96 m
    /// and `scan_tilt_min_rad = -1.3` the seed scans on the demo's rough ground score
    /// 0.49-0.51 instead of 0.30-0.35, but scans take about a quarter longer
    /// (`docs/field-guide.md`, "2026-12-21: an aimed nod"), so it is opt-in.
    pub scan_tilt_aim_m: Option<f64>,
    /// HRATC explosion radius around hazards, to wheel contact points (m).
    pub wheel_safety_radius_m: f64,
    /// Look-ahead of the wheel safety check (s).
    pub safety_horizon_s: f64,
    /// Coverage grid cell (m) and coil footprint radius (m).
    pub coverage_cell_m: f64,
    pub coverage_footprint_m: f64,
    /// The paper's baseline: no shape scans, slow stepped sweeping everywhere.
    pub slow_only: bool,
    /// After the last lane, drive extra lanes over the holes left uncovered.
    pub fill_gaps: bool,
    /// Holes smaller than this many coverage cells are left.
    pub gap_min_cells: usize,
    /// Most holes visited.
    pub gap_max_patches: usize,
    /// Rounds of gap lanes: each round plans over what the last one left.
    pub gap_rounds: u32,
    /// Speed of the connectors between gap lanes (m/s). They run on swept ground
    /// only, so the head rides raised and the detector's readings are not used:
    /// the ground under them has been searched already.
    pub gap_connector_speed_mps: f64,
    /// Turn rate on those connectors, head raised (rad/s).
    pub gap_turn_rate_rad_s: f64,
    /// How far around the field's bounding box the agent keeps track of the ground
    /// its wheels have rolled over and its head has swept (m). The robot drives
    /// outside its field too (the approach, a perimeter leg shifted past a keep-out
    /// at the field's edge), and the checks on turns and escapes accept a wheel only
    /// on ground known to be safe: with that known only inside the field (0), a
    /// robot whose wheels stood just outside it could find no way on.
    pub safe_ground_margin_m: f64,
    /// Ground within this distance of where the robot stands when its first mission
    /// is started is clear (m): the staging area the team set the robot down on,
    /// taken only where it lies wholly outside the field (the field is the ground
    /// suspected of holding metal) and never for a robot restored mid-mission. With
    /// it the robot may turn where its wheels have not rolled yet (a shape scan
    /// turned toward an alarm raised on the approach, before anything is swept).
    /// 0 (the default): none.
    pub staging_clear_m: f64,
    /// Detector samples taken while the base is commanded still are placed
    /// with the GNSS fixes averaged, up to this many (then a running average
    /// of that length): a 1 cm fix noise falls to a few millimetres over a
    /// shape-scan sweep. 1 places each sample with the fix as it is.
    pub pose_average_fixes: u32,
    pub alarm: AlarmConfig,
    pub map: HeightMapConfig,
    pub profile: ProfileConfig,
    pub planner: PlannerConfig,
    pub lift_pi: LiftPiConfig,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            set_height_m: 0.10,
            clearance_m: 0.035,
            search_sweep_half_rad: 0.8,
            search_sweep_speed_rad_s: 0.5,
            sweep_accel_rad_s2: 1.0,
            detour_sweep_half_rad: 1.3,
            shape_sweep_arc_rad: 80f64.to_radians(),
            shape_sweep_speed_rad_s: 0.5,
            leg_start_hold_s: 5.0,
            safe_ground_margin_m: 2.0,
            staging_clear_m: 0.0,
            shape_step_m: 0.02,
            shape_step_in_turn: true,
            shape_window_behind_m: 0.15,
            shape_max_extra_steps: 30,
            shape_extend_share: 0.2,
            shape_quiet_steps: 5,
            shape_quiet_share: 0.1,
            shape_window_m: 0.6,
            shape_cross_max_m: 1.0,
            shape_face_alarm: true,
            shape_start_cut_max_m: 0.3,
            shape_reuse_wait_s: 20.0,
            detector_response_s: 0.1,
            coil_coverage_m: 0.2,
            sweep_overlap_m: 0.03,
            search_speed_max_mps: 0.3,
            suspect_share: 0.4,
            suspect_speed_share: 0.5,
            suspect_slow_m: 0.4,
            reposition_speed_mps: 0.1,
            step_speed_mps: 0.05,
            profile_timeout_s: 0.5,
            pose_timeout_s: 0.5,
            require_rtk: true,
            safe_lift_rad: None,
            lift_lookahead_s: 0.2,
            lift_follow_fraction: 0.7,
            tilt_min_rad: -0.9,
            tilt_max_rad: -0.5,
            tilt_period_s: 3.0,
            scan_tilt_min_rad: -0.9,
            scan_tilt_max_rad: -0.5,
            scan_tilt_period_s: 3.0,
            scan_tilt_aim_m: None,
            wheel_safety_radius_m: 0.3,
            safety_horizon_s: 0.5,
            coverage_cell_m: 0.05,
            coverage_footprint_m: 0.1,
            slow_only: false,
            fill_gaps: true,
            gap_min_cells: 6,
            gap_max_patches: 60,
            gap_rounds: 3,
            gap_connector_speed_mps: 0.3,
            gap_turn_rate_rad_s: 0.8,
            pose_average_fixes: 50,
            alarm: AlarmConfig::default(),
            map: HeightMapConfig::default(),
            profile: ProfileConfig::default(),
            planner: PlannerConfig::default(),
            lift_pi: LiftPiConfig::default(),
        }
    }
}

/// Keep-out zones with this alarm id are hazards another robot found.
pub const FOREIGN_ALARM_ID: u64 = 0;
/// How far from an alarm's place a coil still hears that object (m): a 30 cm
/// cylinder 10 cm down still reads a third of the threshold 0.5 m away.
const KNOWN_OBJECT_REACH_M: f64 = 0.75;
/// How far into a searched leg the base may still wait for the map (m).
const LEG_START_HOLD_M: f64 = 0.5;
/// Spacing of the trail of body positions kept for backtracking (m).
const TRAIL_STEP_M: f64 = 0.05;
/// Trail length kept (points): 10 m at `TRAIL_STEP_M`.
const TRAIL_MAX_POINTS: usize = 200;
/// Extra reverse run past the point where the trail rejoins a changed path (m).
const BACKTRACK_RUN_UP_M: f64 = 0.3;
/// Forward path kept across legs for backing out of a refused move: points at
/// `TRAIL_STEP_M`, 1 m in all.
const RETREAT_MAX_POINTS: usize = 20;
/// How far the robot reverses along its own path when a move is refused (m).
const RETREAT_RUN_M: f64 = 0.3;
/// Refused moves on one leg that are answered by backing out before the robot
/// stops itself.
const RETREATS_PER_LEG: u32 = 3;
/// Escapes (see [`super::escape`]) tried on one leg once backing out no longer helps,
/// before the robot stops itself.
const ESCAPES_PER_LEG: u32 = 3;
/// Legs ahead the robot may give up at once where no escape lets the current leg go
/// on (see `Agent::skip_route`).
const SKIP_LEGS_MAX: usize = 2;
/// Margin over the wheel check's radius that an escape's simulated motions keep
/// (m): they are driven open-loop, and the body drifts a few centimetres off the
/// simulated path over a route of them.
const ESCAPE_MARGIN_M: f64 = 0.05;
/// The rectangle `margin_m` around the bounding box of `poly`.
fn grown_box(poly: &[[f64; 2]], margin_m: f64) -> Vec<[f64; 2]> {
    let (lo, hi) = poly.iter().fold(
        ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
        |(lo, hi), p| {
            (
                [lo[0].min(p[0]), lo[1].min(p[1])],
                [hi[0].max(p[0]), hi[1].max(p[1])],
            )
        },
    );
    if !(lo[0].is_finite() && hi[0].is_finite()) {
        return poly.to_vec();
    }
    let (x0, y0, x1, y1) = (
        lo[0] - margin_m,
        lo[1] - margin_m,
        hi[0] + margin_m,
        hi[1] + margin_m,
    );
    vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
}

pub use demine_common::geometry::ScanArea;

/// Ground kept around the scan window (m): the object's signal reaches about
/// 15 cm past it, and the gridding's baseline wants clean ground beyond that.
/// Measured on the 11 seed scans placed where the agent located them: the
/// strips' mean IoU is 0.561 with every sample, 0.601 (lowest 0.307) with 0.15 m,
/// 0.575 (lowest 0.386) with 0.3 m; a square of 0.4 m around the alarm, as
/// before, gave 0.383. `demine simulate` writes the same square's samples.
const SCAN_AREA_MARGIN_M: f64 = 0.3;

/// A shape scan turns to face its alarm when the alarm lies at least this far off the
/// robot's heading (rad, about 6 degrees) ...
const SCAN_TURN_MIN_RAD: f64 = 0.1;
/// ... and at most this far (rad, 50 degrees).
const SCAN_TURN_MAX_RAD: f64 = 0.87;
/// A gap connector ends once the robot faces the next lane within this (rad).
const LANE_FACING_RAD: f64 = 0.05;

/// Where a shape scan may not turn toward its alarm, it tries again this much
/// further along the lane (m), up to `SCAN_ADVANCE_TRIES` times.
const SCAN_ADVANCE_STEP_M: f64 = 0.1;
const SCAN_ADVANCE_TRIES: u32 = 6;

/// Appends `p` to a path of body positions once it is `TRAIL_STEP_M` from the
/// last, keeping at most `max` points.
fn push_spaced(path: &mut VecDeque<[f64; 2]>, p: [f64; 2], max: usize) {
    if path
        .back()
        .is_none_or(|q| (q[0] - p[0]).hypot(q[1] - p[1]) >= TRAIL_STEP_M)
    {
        path.push_back(p);
        if path.len() > max {
            path.pop_front();
        }
    }
}

/// Why the agent stopped itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafeStopReason {
    /// A commanded motion would have brought a wheel within the explosion radius.
    WheelNearAlarm,
}

/// The agent's externally visible mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "mode", content = "reason")]
pub enum Mode {
    Idle,
    Search,
    ShapeScan,
    AwaitDecision,
    Paused,
    Aborted,
    Complete,
    SafeStop(SafeStopReason),
}

/// What the agent tells the outside world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "event")]
pub enum AgentEvent {
    AlarmRaised {
        id: u64,
        x_m: f64,
        y_m: f64,
        strength: f64,
        t_s: f64,
        /// The alarm whose shape scan swept (or is sweeping) the ground here: most
        /// often the same object met again, so the base station files both as one.
        part_of: Option<u64>,
    },
    ShapeScanStarted {
        alarm_id: u64,
    },
    ShapeScanProgress {
        alarm_id: u64,
        fraction: f64,
    },
    ShapeScanDone {
        alarm_id: u64,
        /// The ground the scan swept, for picking its samples.
        area: ScanArea,
    },
    /// A scan given up before its first sweep: its alarm was decided "avoid" first.
    ShapeScanCancelled {
        alarm_id: u64,
    },
    AwaitingDecision {
        alarm_id: u64,
    },
    DecisionApplied {
        alarm_id: u64,
        decision: Decision,
    },
    MissionComplete,
    ModeChanged {
        mode: Mode,
    },
}

/// Commands for one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Actuation {
    pub v_mps: f64,
    pub omega_rad_s: f64,
    pub sweep_vel_rad_s: f64,
    /// Lift position target (rad); the actuator is rate limited.
    pub lift_target_rad: f64,
    pub tilt_target_rad: f64,
}

/// A detector sample placed in the field.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocatedSample {
    pub t_s: f64,
    pub coil: u8,
    pub x_m: f64,
    pub y_m: f64,
    /// Coil height above the mapped ground (m), if the map knows the ground there.
    pub h_m: Option<f64>,
    /// Elevation of the mapped ground under the coil (m, the map's frame), if known.
    pub ground_m: Option<f64>,
    pub counts: [i32; 3],
}

/// Refused commands.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MissionError {
    #[error("invalid field: {0}")]
    Field(#[from] PlanError),
    #[error("a mission is already running (mode {0:?})")]
    AlreadyRunning(Mode),
    #[error("no alarm with id {0}")]
    UnknownAlarm(u64),
    #[error("alarm {id} already has the decision {decision:?}")]
    AlreadyDecided { id: u64, decision: Decision },
}

/// Search speeds derived from the geometry and the detector (the paper's fast mode).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SearchSpeeds {
    pub sweep_rad_s: f64,
    /// Duration of one half sweep including its ramps (s).
    pub half_sweep_s: f64,
    /// Base speed: forward advance per half sweep equals the allowed coverage (m/s).
    pub base_mps: f64,
}

/// Speeds for sweeping between `limits` with the configured detector and coil.
pub fn search_speeds(
    geometry: &RobotGeometry,
    cfg: &AgentConfig,
    half_rad: f64,
    sweep_rad_s: f64,
) -> SearchSpeeds {
    // The coil may cross at most its footprint during the detector's response time.
    let response_cap =
        cfg.coil_coverage_m / cfg.detector_response_s.max(1e-3) / geometry.arm_length_m;
    let w = sweep_rad_s
        .min(geometry.sweep_max_speed_rad_s)
        .min(response_cap)
        .max(1e-3);
    let a = cfg
        .sweep_accel_rad_s2
        .min(geometry.sweep_max_accel_rad_s2)
        .max(1e-3);
    let half_sweep_s = 2.0 * half_rad / w + w / a;
    let advance = (cfg.coil_coverage_m - cfg.sweep_overlap_m).max(0.01);
    let base_mps = (advance / half_sweep_s)
        .min(cfg.search_speed_max_mps)
        .min(geometry.max_speed_mps);
    SearchSpeeds {
        sweep_rad_s: w,
        half_sweep_s,
        base_mps,
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum SweepIntent {
    Stop,
    Sweep {
        limits: (f64, f64),
        speed_rad_s: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Intent {
    v_mps: f64,
    omega_rad_s: f64,
    sweep: SweepIntent,
    raise_head: bool,
    /// Scale the base speed with the terrain-limited sweep speed.
    scale_with_sweep: bool,
    sensing: bool,
    turning: bool,
}

impl Intent {
    fn still(raise_head: bool) -> Self {
        Self {
            v_mps: 0.0,
            omega_rad_s: 0.0,
            sweep: SweepIntent::Stop,
            raise_head,
            scale_with_sweep: false,
            sensing: false,
            turning: false,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum ScanPhase {
    Settle {
        until_s: f64,
    },
    /// Driving on along the lane, head raised, to the scan's origin, where the
    /// turn toward the alarm is allowed (turned scans that could not turn where
    /// the alarm came: a wheel would have crossed ground not yet swept).
    Advancing,
    /// Turning in place to face the alarm (scans turned toward it only).
    Turning,
    Backing,
    Lowering {
        until_s: f64,
    },
    Sweeping {
        lo_seen: f64,
        hi_seen: f64,
    },
    /// Stepping 2 cm; with `shape_step_in_turn` the sweep goes on meanwhile and
    /// the arc it has covered since the step began is tracked.
    Stepping {
        target_along_m: f64,
        lo_seen: f64,
        hi_seen: f64,
    },
    /// Back along the scan's own line to where it began, head raised (turned scans).
    Returning,
    /// Turning back to the heading the robot had when the alarm came (turned scans).
    TurningBack,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct ShapeScan {
    alarm_id: u64,
    origin: [f64; 2],
    heading_rad: f64,
    /// Alarm in the scan frame (along, cross).
    alarm_along_m: f64,
    alarm_cross_m: f64,
    pivot_start_m: f64,
    pivot_end_m: f64,
    steps_total: u32,
    steps_done: u32,
    /// Steps added past the planned window because the far edge still responded.
    steps_extra: u32,
    /// Steps of the planned window left out because the object's response had died away.
    steps_cut: u32,
    /// Sweeps in a row, past the alarm, that saw next to nothing.
    quiet_run: u32,
    /// Largest channel residual in the current sweep and in the whole scan (counts).
    sweep_peak: f64,
    scan_peak: f64,
    /// Per-coil baseline when the scan began (the tracked baseline creeps
    /// toward a long-lasting response, so the scan measures against this one).
    base0: [f64; 3],
    phase: ScanPhase,
    /// Where the scan is turned toward its alarm: the heading to turn back to.
    turned_from_rad: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum SlowPhase {
    Sweeping { lo_seen: f64, hi_seen: f64 },
    Stepping { target_along_m: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Activity {
    Follow,
    Scan(ShapeScan),
    Hold {
        alarm_id: u64,
    },
    Reposition {
        target: [f64; 2],
        heading_rad: f64,
    },
    /// Reversing along the wheels' own trail (`Agent::backtrack`) to rejoin a changed path.
    Backtrack,
    /// A short fixed motion out of a corner where every other move was refused
    /// (see [`super::escape`]), until `until_s`; then on with the leg.
    Escape {
        v_mps: f64,
        omega_rad_s: f64,
        until_s: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct ResumePoint {
    leg: usize,
    pose: Pose2,
}

/// The robot agent's pure core.
#[derive(Debug, Clone)]
pub struct Agent {
    cfg: AgentConfig,
    geometry: RobotGeometry,
    mode: Mode,
    paused_from: Option<Mode>,
    field: Vec<[f64; 2]>,
    plan: Option<CoveragePlan>,
    leg: usize,
    done_length_m: f64,
    activity: Activity,
    slow_phase: SlowPhase,
    resume: Option<ResumePoint>,
    pending: VecDeque<u64>,
    map: HeightMap,
    profile: Option<SweepProfile>,
    last_scan_s: f64,
    sweep: SweepController,
    lift_pi: LiftPi,
    detector: AlarmDetector,
    book: AlarmBook,
    keep_outs: Vec<KeepOut>,
    events: Vec<AgentEvent>,
    coverage: Option<CoverageGrid>,
    /// Cells the wheels have rolled over or the head has swept, on this field and up
    /// to `safe_ground_margin_m` around it: ground as safe to drive on as the
    /// field's swept ground (the coverage grid has pinholes where the head was
    /// raised, and ends at the field's edge).
    driven: Option<CoverageGrid>,
    head_height: Stats,
    metrics: MissionMetrics,
    last_tick_s: Option<f64>,
    last_pose: Pose2,
    last_limits: (f64, f64),
    sensing: bool,
    head_raised: bool,
    /// Height of the body's ground plane in the map's datum (m).
    base_z_m: f64,
    /// Last commanded base motion, for predicting the pose between fixes.
    last_cmd: (f64, f64),
    /// Where the body went on the current leg while following it forward, every
    /// `TRAIL_STEP_M`: ground the wheels have already crossed safely.
    trail: VecDeque<[f64; 2]>,
    /// Trail points still to reverse through, nearest first.
    backtrack: VecDeque<[f64; 2]>,
    /// The last metre the body drove forward while following, across legs: the
    /// way back when the wheel check refuses a move (a turn at a leg's start
    /// beside an alarm).
    retreat: VecDeque<[f64; 2]>,
    /// Refused moves on the current leg answered by backing out.
    retreats: u32,
    /// True while `backtrack` is such a way back (not a rejoin of a changed path).
    retreating: bool,
    /// Escapes from a corner tried on the current leg.
    escapes: u32,
    /// Rounds of gap lanes planned so far in this mission.
    gap_rounds: u32,
    /// Index of the first gap leg in the plan, once any were added.
    gap_from: Option<usize>,
    /// The gap connector at whose end the robot is turning to face the next lane
    /// (head up).
    facing_lane: Option<usize>,
    /// The windows the coils swept densely in this mission's finished shape scans,
    /// with the alarm each scan was for.
    scanned: Vec<(u64, ScanArea)>,
    /// Field and covered area (m^2) of the missions before this one.
    earlier_m2: [f64; 2],
    /// An alarm held inside one of those windows, and when it gets its own scan if
    /// still undecided (s).
    reuse_until: Option<(u64, f64)>,
    /// The last base command the wheel check refused, for diagnostics.
    refused_cmd: Option<(f64, f64)>,
    /// GNSS fixes averaged while the base stands still.
    fix_average: FixAverage,
    /// The leg whose start the base waited at for the map, and since when (s).
    leg_hold: Option<(usize, f64)>,
    /// The motions of an escape route still to drive after the current one.
    escape_route: VecDeque<super::escape::EscapeMove>,
    /// A mission was just started: the next tick marks the staging area around the
    /// robot as clear (`staging_clear_m`).
    staging_pending: bool,
    /// No mission started yet by this agent and none restored into it: only then
    /// does the robot stand where the team set it down.
    fresh: bool,
    /// The search runs slower until the base has driven this far (m, on the
    /// mission's distance count): a reading came near the alarm threshold.
    slow_until_m: f64,
}

/// A running average of the GNSS fixes taken while the base is still.
#[derive(Debug, Clone, Copy, Default)]
struct FixAverage {
    /// Time of the last fix folded in (s); none before the first.
    t_s: Option<f64>,
    /// Fixes in the average.
    n: u32,
    x_m: f64,
    y_m: f64,
    cos: f64,
    sin: f64,
    /// A motion was commanded since the last fix.
    moved: bool,
    /// Every motion commanded since the last fix was a shape-scan step, and
    /// `carried` holds it (field-frame dx, dy in m, and dyaw in rad, from the
    /// commands): the average is moved with it instead of starting afresh.
    carry: bool,
    carried: [f64; 3],
    /// Consecutive fix intervals with no motion commanded (or only carried steps).
    still_intervals: u32,
}

impl FixAverage {
    /// Folds in `fix` if it is new; returns the fix to use.
    fn update(&mut self, fix: &PoseFix, max_n: u32) -> PoseFix {
        if self.t_s != Some(fix.t_s) {
            // A small step dead-reckoned from its commands keeps the average: it is
            // moved along with the base, and the new fix folded in as usual.
            let carried = self.moved && self.carry && self.still_intervals >= 2;
            if carried {
                let [dx, dy, dyaw] = self.carried;
                self.x_m += dx;
                self.y_m += dy;
                let (s, c) = dyaw.sin_cos();
                (self.sin, self.cos) = (self.sin * c + self.cos * s, self.cos * c - self.sin * s);
            }
            let still = (!self.moved || carried) && self.t_s.is_some() && fix.rtk_fixed;
            self.still_intervals = if still { self.still_intervals + 1 } else { 0 };
            self.moved = false;
            self.carry = true;
            self.carried = [0.0; 3];
            self.t_s = Some(fix.t_s);
            // The first still interval may hold the end of a deceleration.
            if self.still_intervals < 2 || max_n <= 1 {
                self.n = 1;
                self.x_m = fix.pose.x_m;
                self.y_m = fix.pose.y_m;
                (self.sin, self.cos) = fix.pose.yaw_rad.sin_cos();
            } else {
                self.n = (self.n + 1).min(max_n);
                let w = 1.0 / f64::from(self.n);
                let (s, c) = fix.pose.yaw_rad.sin_cos();
                self.x_m += w * (fix.pose.x_m - self.x_m);
                self.y_m += w * (fix.pose.y_m - self.y_m);
                self.sin += w * (s - self.sin);
                self.cos += w * (c - self.cos);
            }
        }
        PoseFix {
            pose: Pose2 {
                x_m: self.x_m,
                y_m: self.y_m,
                yaw_rad: self.sin.atan2(self.cos),
            },
            ..*fix
        }
    }

    /// Notes a motion of `v_mps`, `omega_rad_s` for `dt_s` at heading `yaw_rad`;
    /// `carry`: it is a shape-scan step the average may follow.
    fn note_motion(&mut self, v_mps: f64, omega_rad_s: f64, dt_s: f64, yaw_rad: f64, carry: bool) {
        self.moved = true;
        self.carry &= carry;
        if self.carry {
            let yaw = yaw_rad + 0.5 * omega_rad_s * dt_s;
            self.carried[0] += v_mps * yaw.cos() * dt_s;
            self.carried[1] += v_mps * yaw.sin() * dt_s;
            self.carried[2] += omega_rad_s * dt_s;
        }
    }
}

impl Agent {
    pub fn new(cfg: AgentConfig, geometry: RobotGeometry) -> Self {
        let map = HeightMap::new(cfg.map);
        let detector = AlarmDetector::new(cfg.alarm);
        let lift_pi = LiftPi::new(cfg.lift_pi);
        let h = cfg.search_sweep_half_rad;
        Self {
            cfg,
            geometry,
            mode: Mode::Idle,
            paused_from: None,
            field: vec![],
            plan: None,
            leg: 0,
            done_length_m: 0.0,
            activity: Activity::Follow,
            slow_phase: SlowPhase::Sweeping {
                lo_seen: f64::INFINITY,
                hi_seen: f64::NEG_INFINITY,
            },
            resume: None,
            pending: VecDeque::new(),
            map,
            profile: None,
            last_scan_s: f64::NEG_INFINITY,
            sweep: SweepController::default(),
            lift_pi,
            detector,
            book: AlarmBook::default(),
            keep_outs: vec![],
            events: vec![],
            coverage: None,
            driven: None,
            head_height: Stats::default(),
            metrics: MissionMetrics::default(),
            last_tick_s: None,
            last_pose: Pose2::default(),
            last_limits: (-h, h),
            sensing: false,
            head_raised: true,
            base_z_m: 0.0,
            last_cmd: (0.0, 0.0),
            refused_cmd: None,
            gap_rounds: 0,
            gap_from: None,
            facing_lane: None,
            scanned: Vec::new(),
            earlier_m2: [0.0; 2],
            reuse_until: None,
            trail: VecDeque::new(),
            retreat: VecDeque::new(),
            retreats: 0,
            retreating: false,
            escapes: 0,
            backtrack: VecDeque::new(),
            fix_average: FixAverage::default(),
            leg_hold: None,
            escape_route: VecDeque::new(),
            slow_until_m: 0.0,
            staging_pending: false,
            fresh: true,
        }
    }

    pub fn config(&self) -> &AgentConfig {
        &self.cfg
    }

    pub fn geometry(&self) -> &RobotGeometry {
        &self.geometry
    }

    /// Starts covering `field` (field-frame corners); the plan is made at the next
    /// tick from the pose then.
    pub fn start_mission(&mut self, field: Vec<[f64; 2]>, t_s: f64) -> Result<(), MissionError> {
        if matches!(
            self.mode,
            Mode::Search | Mode::ShapeScan | Mode::AwaitDecision | Mode::Paused | Mode::SafeStop(_)
        ) {
            return Err(MissionError::AlreadyRunning(self.mode));
        }
        let poly = normalise_field(&field)?;
        let inset = self
            .cfg
            .planner
            .perimeter_inset_m
            .max(self.cfg.planner.lane_end_inset_m);
        if inset_convex(&poly, inset).is_none() {
            return Err(PlanError::TooSmall { inset_m: inset }.into());
        }
        self.begin(poly, None, t_s);
        self.staging_pending = std::mem::take(&mut self.fresh);
        Ok(())
    }

    /// Starts a single straight search lane from `from` to `to` (field frame): the
    /// robot drives it in search mode, shape-scans what it finds, and completes at
    /// its end. For bench tests and for scanning one known spot; `start_mission`
    /// covers a field.
    pub fn start_transect(
        &mut self,
        from: [f64; 2],
        to: [f64; 2],
        t_s: f64,
    ) -> Result<(), MissionError> {
        if matches!(
            self.mode,
            Mode::Search | Mode::ShapeScan | Mode::AwaitDecision | Mode::Paused | Mode::SafeStop(_)
        ) {
            return Err(MissionError::AlreadyRunning(self.mode));
        }
        let leg = Leg::new(LegKind::Lane, from, to, 1.0);
        if !(leg.length_m() >= 0.1 && leg.length_m().is_finite()) {
            return Err(PlanError::TooSmall { inset_m: 0.0 }.into());
        }
        let (u, n) = leg.axes();
        let w = swept_half_width_m(
            &self.geometry,
            self.cfg.search_sweep_half_rad,
            self.cfg.planner.coil_footprint_radius_m,
        );
        let reach = self.geometry.arm_base_x_m + self.geometry.arm_length_m;
        let corner =
            |a: f64, c: f64| [from[0] + a * u[0] + c * n[0], from[1] + a * u[1] + c * n[1]];
        let len = leg.length_m();
        let poly = vec![
            corner(reach, -w),
            corner(len + reach, -w),
            corner(len + reach, w),
            corner(reach, w),
        ];
        let plan = CoveragePlan {
            field: poly.clone(),
            legs: vec![leg],
            lane_spacing_m: 2.0 * w,
        };
        self.begin(poly, Some(plan), t_s);
        Ok(())
    }

    /// Hazards another robot found, from the base station: kept clear of by the
    /// wheels and detoured round like this robot's own avoided alarms (as keep-out
    /// zones with alarm id 0). Replaces the last set given; call it after
    /// [`Agent::start_mission`] and before the next tick, when the plan is made.
    pub fn set_foreign_hazards(&mut self, hazards: &[[f64; 2]]) {
        self.keep_outs.retain(|k| k.alarm_id != FOREIGN_ALARM_ID);
        for h in hazards {
            if h.iter().all(|v| v.is_finite())
                && !self
                    .book
                    .hazards()
                    .any(|a| (a.x_m - h[0]).hypot(a.y_m - h[1]) < 0.05)
            {
                self.keep_outs.push(KeepOut {
                    alarm_id: FOREIGN_ALARM_ID,
                    x_m: h[0],
                    y_m: h[1],
                });
            }
        }
        self.replan_detours();
    }

    /// The hazards other robots found that this robot was given.
    pub fn foreign_hazards(&self) -> Vec<[f64; 2]> {
        self.keep_outs
            .iter()
            .filter(|k| k.alarm_id == FOREIGN_ALARM_ID)
            .map(|k| [k.x_m, k.y_m])
            .collect()
    }

    /// Every point the wheels must keep clear of: this robot's unresolved and
    /// avoided alarms and the hazards other robots found.
    fn wheel_hazards(&self) -> Vec<[f64; 2]> {
        self.book
            .hazards()
            .map(|a| [a.x_m, a.y_m])
            .chain(self.foreign_hazards())
            .collect()
    }

    /// Starts a mission. A robot that has run one before keeps what it learnt
    /// there: its alarms with their decisions (its wheels keep clear of them on
    /// the new field and on the way to it), its keep-out zones, the windows it
    /// has scanned, and the mission totals (time per mode, head height, area
    /// covered), which go on adding up over the fields it is given.
    fn begin(&mut self, poly: Vec<[f64; 2]>, plan: Option<CoveragePlan>, t_s: f64) {
        if let Some(c) = &self.coverage {
            self.earlier_m2[0] += c.field_area_m2();
            self.earlier_m2[1] += c.covered_area_m2();
        }
        self.coverage = Some(CoverageGrid::new(&poly, self.cfg.coverage_cell_m));
        self.driven = Some(CoverageGrid::new(
            &grown_box(&poly, self.cfg.safe_ground_margin_m.max(0.0)),
            self.cfg.coverage_cell_m,
        ));
        self.field = poly;
        self.plan = plan;
        self.leg = 0;
        self.done_length_m = 0.0;
        self.activity = Activity::Follow;
        self.resume = None;
        self.pending.clear();
        self.last_tick_s = Some(t_s);
        self.trail.clear();
        self.backtrack.clear();
        self.retreat.clear();
        self.retreats = 0;
        self.retreating = false;
        self.escapes = 0;
        self.gap_rounds = 0;
        self.gap_from = None;
        // Scanned windows stay: an alarm on the new field inside one reuses its scan.
        self.reuse_until = None;
        self.staging_pending = false;
        self.set_mode(Mode::Search);
    }

    pub fn pause(&mut self) {
        if matches!(
            self.mode,
            Mode::Search | Mode::ShapeScan | Mode::AwaitDecision | Mode::SafeStop(_)
        ) {
            self.paused_from = Some(self.mode);
            self.set_mode(Mode::Paused);
        }
    }

    /// Resumes after a pause, or retries after a safe stop.
    pub fn resume(&mut self) {
        match self.mode {
            Mode::Paused => {
                let m = self.paused_from.take().unwrap_or(Mode::Search);
                let m = if matches!(m, Mode::SafeStop(_)) {
                    self.activity_mode()
                } else {
                    m
                };
                self.set_mode(m);
            }
            Mode::SafeStop(_) => {
                let m = self.activity_mode();
                self.set_mode(m);
            }
            _ => {}
        }
    }

    pub fn abort(&mut self) {
        if !matches!(self.mode, Mode::Idle | Mode::Complete | Mode::Aborted) {
            self.set_mode(Mode::Aborted);
        }
    }

    /// Applies the base station's decision on an alarm.
    pub fn decide(&mut self, alarm_id: u64, decision: Decision) -> Result<(), MissionError> {
        let alarm = self
            .book
            .get_mut(alarm_id)
            .ok_or(MissionError::UnknownAlarm(alarm_id))?;
        if let Some(d) = alarm.decision {
            return Err(MissionError::AlreadyDecided {
                id: alarm_id,
                decision: d,
            });
        }
        alarm.decision = Some(decision);
        let (x_m, y_m) = (alarm.x_m, alarm.y_m);
        match decision {
            Decision::Avoid => {
                self.metrics.alarms_avoided += 1;
                self.keep_outs.push(KeepOut { alarm_id, x_m, y_m });
                self.replan_detours();
            }
            Decision::Ignore => self.metrics.alarms_ignored += 1,
        }
        self.pending.retain(|id| *id != alarm_id);
        self.events
            .push(AgentEvent::DecisionApplied { alarm_id, decision });
        if let Activity::Hold { alarm_id: held } = self.activity
            && held == alarm_id
        {
            self.after_decision();
        }
        // Avoided before the scan's first sweep (another robot's scan of the same
        // object decided it, or the operator did): no scan. A scan turned toward the
        // alarm goes back and turns back first.
        if let Activity::Scan(mut scan) = self.activity
            && scan.alarm_id == alarm_id
            && decision == Decision::Avoid
            && matches!(
                scan.phase,
                ScanPhase::Advancing
                    | ScanPhase::Settle { .. }
                    | ScanPhase::Turning
                    | ScanPhase::Backing
                    | ScanPhase::Lowering { .. }
            )
        {
            self.events
                .push(AgentEvent::ShapeScanCancelled { alarm_id });
            // Still driving on along the lane: nothing to undo.
            if scan.turned_from_rad.is_some() && scan.phase != ScanPhase::Advancing {
                scan.phase = ScanPhase::Returning;
                self.set_activity(Activity::Scan(scan));
            } else {
                self.after_decision();
            }
        }
        Ok(())
    }

    /// Fuses a laser scan into the height map and refreshes the sweep profile.
    pub fn on_laser(&mut self, scan: &LaserScan, _joints: &JointReadings, pose: &PoseFix) {
        let p = self.predict(pose, scan.t_s);
        self.update_datum(&p);
        fuse_scan(
            &mut self.map,
            &self.geometry,
            &self.cfg.profile,
            scan,
            &p,
            self.base_z_m,
        );
        self.last_scan_s = self.last_scan_s.max(scan.t_s);
        self.refresh_profile(scan.t_s, &p);
    }

    /// Places a detector reading, runs the alarm detector, and returns the sample.
    ///
    /// The alarm detector and the control loop use each GNSS fix as it comes;
    /// the returned sample, what the base station reconstructs from, is placed
    /// with the fixes averaged while the base stands still (a shape scan's
    /// sweeps), which is several times closer to where the coil was.
    pub fn on_detector(
        &mut self,
        r: &DetectorReading,
        joints: &JointReadings,
        pose: &PoseFix,
    ) -> LocatedSample {
        let p = self.predict(pose, r.t_s);
        let (x, y, _) = self
            .geometry
            .coil_in_field(&p, joints.sweep_rad, joints.lift_rad, r.coil);
        let fix = self.fix_average.update(pose, self.cfg.pose_average_fixes);
        let (sx, sy, sz) = self.geometry.coil_in_field(
            &self.predict(&fix, r.t_s),
            joints.sweep_rad,
            joints.lift_rad,
            r.coil,
        );
        let ground_m = self.map.height_at(sx, sy);
        let h_m = ground_m.map(|g| sz + self.base_z_m - g);
        let ch = self.cfg.alarm.channel;
        let base_before = self.detector.baseline(r.coil, ch);
        // Beside an object already alarmed on, its response is no drift.
        let near = |ax: f64, ay: f64| (ax - x).hypot(ay - y) < KNOWN_OBJECT_REACH_M;
        let near_known = self.book.all().iter().any(|a| near(a.x_m, a.y_m))
            || self.keep_outs.iter().any(|k| near(k.x_m, k.y_m));
        self.detector.hold_freeze(near_known);
        let update = self.detector.update(r, x, y);
        let suspect = self.cfg.suspect_share * self.cfg.alarm.threshold;
        if suspect > 0.0
            && self.activity == Activity::Follow
            && self.sensing
            && !near_known
            && update.statistic >= suspect
            && update.statistic < self.cfg.alarm.threshold
        {
            if self.metrics.distance_m >= self.slow_until_m {
                self.metrics.suspect_slowdowns += 1;
            }
            self.slow_until_m = self.metrics.distance_m + self.cfg.suspect_slow_m.max(0.0);
        }
        if let Activity::Scan(scan) = &mut self.activity
            && let Some(b0) = scan.base0.get_mut(usize::from(r.coil))
        {
            if b0.is_nan()
                && let Some(b) = base_before
            {
                *b0 = b;
            }
            if matches!(
                scan.phase,
                ScanPhase::Sweeping { .. } | ScanPhase::Stepping { .. }
            ) && let Some(&v) = r.counts.get(ch)
                && b0.is_finite()
            {
                let residual = f64::from(v) - *b0;
                scan.sweep_peak = scan.sweep_peak.max(residual);
                scan.scan_peak = scan.scan_peak.max(residual);
            }
        }
        if let Some(d) = update.detection {
            // During a shape scan, anything inside its window belongs to its alarm.
            let in_scan_window = match self.activity {
                Activity::Scan(scan) => self.book.get(scan.alarm_id).is_some_and(|a| {
                    let half = self.cfg.shape_window_m / 2.0 + 0.3;
                    (a.x_m - d.x_m).abs() <= half && (a.y_m - d.y_m).abs() <= half
                }),
                _ => false,
            };
            if self.is_running()
                && !in_scan_window
                && let BookEntry::Raised(a) = self.book.add(&d, self.cfg.alarm.merge_radius_m)
            {
                self.metrics.alarms_raised += 1;
                let part_of = self.scan_holding(a.x_m, a.y_m);
                self.events.push(AgentEvent::AlarmRaised {
                    id: a.id,
                    x_m: a.x_m,
                    y_m: a.y_m,
                    strength: a.strength,
                    t_s: a.t_s,
                    part_of,
                });
                // Queued; the next tick in Follow stops and starts its shape scan.
                self.pending.push_back(a.id);
            }
        }
        LocatedSample {
            t_s: r.t_s,
            coil: r.coil,
            x_m: sx,
            y_m: sy,
            h_m,
            ground_m,
            counts: r.counts,
        }
    }

    /// One control step (call at 100 Hz).
    pub fn tick(&mut self, t_s: f64, pose: &PoseFix, joints: &JointReadings) -> Actuation {
        let dt = self
            .last_tick_s
            .map(|t0| (t_s - t0).clamp(0.0, 0.1))
            .unwrap_or(0.01);
        self.last_tick_s = Some(t_s);
        let p = self.predict(pose, t_s);
        self.update_datum(&p);
        // The staging area is taken for clear only where it lies wholly outside
        // the field: the field is the ground suspected of holding metal.
        let r = self.cfg.staging_clear_m;
        if std::mem::take(&mut self.staging_pending)
            && r > 0.0
            && !super::planner::contains(&self.field, p.x_m, p.y_m)
            && demine_common::geometry::distance_to_ring(&self.field, p.x_m, p.y_m) >= r
            && let Some(driven) = self.driven.as_mut()
        {
            driven.mark_disk(p.x_m, p.y_m, r);
        }
        if self.is_running() && self.plan.is_none() {
            self.make_plan(&p);
        }
        let mut intent = match self.mode {
            Mode::Search | Mode::ShapeScan | Mode::AwaitDecision => {
                self.run_activity(t_s, &p, joints)
            }
            _ => Intent::still(true),
        };
        // Base motion needs a fresh, precise pose.
        let pose_ok =
            t_s - pose.t_s <= self.cfg.pose_timeout_s && (pose.rtk_fixed || !self.cfg.require_rtk);
        if !pose_ok {
            intent.v_mps = 0.0;
            intent.omega_rad_s = 0.0;
        }
        // Sweep.
        let accel = self
            .cfg
            .sweep_accel_rad_s2
            .min(self.geometry.sweep_max_accel_rad_s2);
        let profile_ok = self.profile_fresh(t_s, &p);
        let sweep_vel = match intent.sweep {
            SweepIntent::Stop => {
                let v = self.sweep.velocity_rad_s();
                let step = accel * dt;
                let nv = v - v.clamp(-step, step);
                if nv == 0.0 {
                    self.sweep.stop();
                }
                nv
            }
            SweepIntent::Sweep {
                limits,
                speed_rad_s,
            } => {
                let mut speed = speed_rad_s;
                if let (true, Some(prof)) = (profile_ok, self.profile.as_ref()) {
                    let rate = self.geometry.lift_max_rate_rad_s * self.cfg.lift_follow_fraction;
                    speed = terrain_speed_limit(
                        prof,
                        joints.sweep_rad,
                        joints.lift_rad,
                        self.sweep.direction(),
                        0.3,
                        rate,
                        speed,
                    );
                    speed = speed.max(0.05 * speed_rad_s);
                }
                if intent.scale_with_sweep && speed_rad_s > 0.0 {
                    intent.v_mps *= (speed / speed_rad_s).clamp(0.0, 1.0);
                }
                self.last_limits = limits;
                self.sweep
                    .update(joints.sweep_rad, limits, speed, accel, dt)
            }
        };
        // Lift: follow the profile, or rise to the safe height (never sink) when it is lost.
        let safe = self.safe_lift();
        let reference = if intent.raise_head || !profile_ok {
            safe
        } else {
            let ahead = joints.sweep_rad
                + sweep_vel * self.cfg.lift_lookahead_s
                + sweep_vel.signum() * self.cfg.profile.bin_rad;
            let (lo, hi) = (self.geometry.sweep_min_rad, self.geometry.sweep_max_rad);
            self.profile
                .as_ref()
                .and_then(|pr| {
                    pr.lift_max_over(joints.sweep_rad.clamp(lo, hi), ahead.clamp(lo, hi))
                })
                .unwrap_or(safe)
        };
        let limits = (self.geometry.lift_min_rad, self.geometry.lift_max_rad);
        let lift_target = self.lift_pi.update(reference, joints.lift_rad, limits, dt);
        self.head_raised = reference >= safe - 1e-9;
        // Hard wheel safety check on the commanded base motion.
        let (mut v, mut w) = (intent.v_mps, intent.omega_rad_s);
        let hazards = self.wheel_hazards();
        if check_motion(
            &self.geometry,
            &p,
            v,
            w,
            self.cfg.safety_horizon_s,
            &hazards,
            self.cfg.wheel_safety_radius_m + 0.02,
        )
        .is_err()
        {
            self.refused_cmd = Some((v, w));
            v = 0.0;
            w = 0.0;
            self.metrics.safety_refusals += 1;
            self.on_refused(&p, t_s);
        }
        self.sensing = intent.sensing && !self.head_raised;
        self.account(dt, &p, joints, &intent, v);
        self.last_pose = p;
        self.last_cmd = (v, w);
        if v != 0.0 || w != 0.0 {
            let step = self.cfg.shape_step_in_turn
                && matches!(
                    self.activity,
                    Activity::Scan(ShapeScan {
                        phase: ScanPhase::Stepping { .. },
                        ..
                    })
                );
            self.fix_average.note_motion(v, w, dt, p.yaw_rad, step);
        }
        Actuation {
            v_mps: v,
            omega_rad_s: w,
            sweep_vel_rad_s: sweep_vel,
            lift_target_rad: lift_target,
            tilt_target_rad: self.tilt_target(t_s, &p),
        }
    }

    pub fn drain_events(&mut self) -> Vec<AgentEvent> {
        std::mem::take(&mut self.events)
    }

    /// One line on what the agent is doing and where: for logs and reports.
    pub fn describe(&self) -> String {
        let p = self.last_pose;
        let leg = self
            .plan
            .as_ref()
            .and_then(|pl| pl.legs.get(self.leg))
            .map(|l| {
                let (a, c) = l.to_leg(p.x_m, p.y_m);
                format!(
                    "leg {} {:?} ({:.2},{:.2})->({:.2},{:.2}) at along {a:.2} cross {c:.2}",
                    self.leg, l.kind, l.start[0], l.start[1], l.end[0], l.end[1]
                )
            })
            .unwrap_or_else(|| "no leg".into());
        format!(
            "mode {:?}, activity {:?}, pose ({:.2}, {:.2}, {:.0} deg), {leg}, last command {:?}, last refused {:?}",
            self.mode,
            self.activity,
            p.x_m,
            p.y_m,
            p.yaw_rad.to_degrees(),
            self.last_cmd,
            self.refused_cmd
        )
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Whether the last tick sensed: head down and its readings fed to the alarm
    /// detector (false while the head is raised).
    pub fn sensing(&self) -> bool {
        self.sensing
    }

    pub fn metrics(&self) -> MissionMetrics {
        let mut m = self.metrics.clone();
        if let Some(c) = &self.coverage {
            m.field_area_m2 = self.earlier_m2[0] + c.field_area_m2();
            m.area_covered_m2 = self.earlier_m2[1] + c.covered_area_m2();
            m.coverage_fraction = if self.earlier_m2[0] > 0.0 {
                m.area_covered_m2 / m.field_area_m2.max(1e-9)
            } else {
                c.fraction()
            };
        }
        m.head_height_mean_m = self.head_height.mean();
        m.head_height_min_m = self.head_height.min;
        m.head_height_max_m = self.head_height.max;
        m.head_height_samples = self.head_height.n;
        m
    }

    /// Share of the plan's length done (0..1).
    pub fn progress(&self) -> f64 {
        if self.mode == Mode::Complete {
            return 1.0;
        }
        let Some(plan) = &self.plan else { return 0.0 };
        let total = plan.total_length_m();
        if total <= 0.0 {
            return 0.0;
        }
        let cur = plan
            .legs
            .get(self.leg)
            .map(|l| {
                l.to_leg(self.last_pose.x_m, self.last_pose.y_m)
                    .0
                    .clamp(0.0, l.length_m())
            })
            .unwrap_or(0.0);
        ((self.done_length_m + cur) / total).clamp(0.0, 1.0)
    }

    /// Escapes from a corner (see [`super::escape`]) so far in this mission.
    pub fn escapes(&self) -> u64 {
        self.metrics.escapes
    }

    pub fn set_head_contacts(&mut self, n: u64) {
        self.metrics.head_contacts = n;
    }

    /// Alarms so far, with their decisions.
    pub fn alarms(&self) -> &[super::alarm::Alarm] {
        self.book.all()
    }

    /// The coverage plan, once made.
    pub fn plan(&self) -> Option<&CoveragePlan> {
        self.plan.as_ref()
    }

    /// The field-frame height map.
    pub fn height_map(&self) -> &HeightMap {
        &self.map
    }

    /// Field cells not yet covered (coverage grid centres).
    pub fn uncovered_cells(&self) -> Vec<[f64; 2]> {
        self.coverage
            .as_ref()
            .map(CoverageGrid::uncovered)
            .unwrap_or_default()
    }

    // ----- internals -----

    fn is_running(&self) -> bool {
        matches!(
            self.mode,
            Mode::Search | Mode::ShapeScan | Mode::AwaitDecision
        )
    }

    fn set_mode(&mut self, mode: Mode) {
        if self.mode != mode {
            self.mode = mode;
            self.events.push(AgentEvent::ModeChanged { mode });
        }
    }

    fn activity_mode(&self) -> Mode {
        match self.activity {
            Activity::Follow
            | Activity::Reposition { .. }
            | Activity::Backtrack
            | Activity::Escape { .. } => Mode::Search,
            Activity::Scan(_) => Mode::ShapeScan,
            Activity::Hold { .. } => Mode::AwaitDecision,
        }
    }

    fn set_activity(&mut self, a: Activity) {
        if !matches!(a, Activity::Escape { .. }) {
            self.escape_route.clear();
        }
        self.activity = a;
        if self.is_running() {
            let m = self.activity_mode();
            self.set_mode(m);
        }
    }

    fn safe_lift(&self) -> f64 {
        let top = self.geometry.lift_max_rad;
        self.cfg
            .safe_lift_rad
            .unwrap_or(top)
            .clamp(self.geometry.lift_min_rad, top)
    }

    fn sweep_half(&self) -> f64 {
        if self.cfg.slow_only {
            self.cfg.shape_sweep_arc_rad / 2.0
        } else {
            self.cfg.search_sweep_half_rad
        }
    }

    fn make_plan(&mut self, pose: &Pose2) {
        let half = self.sweep_half();
        match plan_coverage(&self.field, pose, &self.geometry, &self.cfg.planner, half) {
            Ok(plan) => {
                self.plan = Some(plan);
                self.leg = 0;
                self.replan_detours();
            }
            Err(_) => self.set_mode(Mode::Aborted),
        }
    }

    fn replan_detours(&mut self) {
        let (g, c) = (self.geometry, self.cfg.planner);
        let keep = self.keep_outs.clone();
        if let Some(plan) = self.plan.as_mut() {
            for leg in plan.legs.iter_mut() {
                leg.set_keep_outs(&keep, &g, &c);
            }
        }
    }

    fn clamp_limits(&self, lo: f64, hi: f64) -> (f64, f64) {
        (
            lo.max(self.geometry.sweep_min_rad),
            hi.min(self.geometry.sweep_max_rad),
        )
    }

    fn refresh_profile(&mut self, t_s: f64, pose: &Pose2) {
        let (lo, hi) = self.last_limits;
        let margin = 0.1;
        let req = ProfileRequest {
            yaw_min_rad: (lo - margin).max(self.geometry.sweep_min_rad),
            yaw_max_rad: (hi + margin).min(self.geometry.sweep_max_rad),
            set_height_m: self.cfg.set_height_m,
            clearance_m: self.cfg.clearance_m,
        };
        self.profile = Some(map_profile(
            &self.map,
            &self.geometry,
            &self.cfg.profile,
            pose,
            t_s,
            &req,
            self.base_z_m,
        ));
    }

    fn profile_fresh(&mut self, t_s: f64, pose: &Pose2) -> bool {
        if t_s - self.last_scan_s > self.cfg.profile_timeout_s {
            return false;
        }
        let stale = match &self.profile {
            None => true,
            Some(p) => {
                let moved = (p.pose.x_m - pose.x_m).hypot(p.pose.y_m - pose.y_m);
                let turned = wrap_angle(p.pose.yaw_rad - pose.yaw_rad).abs();
                let (lo, hi) = self.last_limits;
                let covers =
                    p.yaw_min_rad <= lo && p.yaw_of(p.lift_rad.len().saturating_sub(1)) >= hi;
                moved > 0.02 || turned > 0.02 || !covers || t_s - p.t_s > self.cfg.profile_timeout_s
            }
        };
        if stale {
            self.refresh_profile(t_s, pose);
        }
        true
    }

    /// The pose at `t_s`: the fix carried forward with the last commanded motion.
    fn predict(&self, fix: &PoseFix, t_s: f64) -> Pose2 {
        let dt = (t_s - fix.t_s).clamp(0.0, 0.5);
        let (v, w) = self.last_cmd;
        let mut p = fix.pose;
        let yaw_mid = p.yaw_rad + 0.5 * w * dt;
        p.x_m += v * yaw_mid.cos() * dt;
        p.y_m += v * yaw_mid.sin() * dt;
        p.yaw_rad = wrap_angle(p.yaw_rad + w * dt);
        p
    }

    /// The base rides level at the mean ground height of its wheels: read them from
    /// the map (where known) to place the body's ground plane in the map's datum.
    fn update_datum(&mut self, pose: &Pose2) {
        let wheels = super::safety::wheel_points(&self.geometry, pose);
        let known: Vec<f64> = wheels
            .iter()
            .filter_map(|w| self.map.height_at(w[0], w[1]))
            .collect();
        if known.len() >= 3 {
            let mean = known.iter().sum::<f64>() / known.len() as f64;
            self.base_z_m += 0.2 * (mean - self.base_z_m);
        }
    }

    /// The tilt at which the laser's centre line lands `aim_m` ahead of the arm's
    /// pivot on the mapped ground there (flat ground where the map has no height):
    /// None where no tilt between `lo` and nearly level reaches that far.
    fn tilt_landing_at(&self, pose: &Pose2, aim_m: f64, lo: f64) -> Option<f64> {
        let g = &self.geometry;
        let (s, c) = pose.yaw_rad.sin_cos();
        let ahead = g.arm_base_x_m + aim_m;
        let ground = self
            .map
            .height_at(pose.x_m + ahead * c, pose.y_m + ahead * s)
            .map_or(0.0, |h| h - self.base_z_m);
        // Where the centre beam meets that ground, ahead of the pivot; it goes
        // farther as the tilt rises toward level.
        let landing = |tilt: f64| -> Option<f64> {
            let (o, d) =
                demine_common::frames::laser_ray_in_body(g, std::f64::consts::FRAC_PI_2, tilt);
            (d.z < -1e-6).then(|| o.x + (ground - o.z) / d.z * d.x - g.arm_base_x_m)
        };
        let (mut steep, mut level) = (lo, -0.05);
        if landing(steep).is_some_and(|x| x >= aim_m) {
            return Some(steep);
        }
        if !landing(level).is_some_and(|x| x > aim_m) {
            return None;
        }
        for _ in 0..30 {
            let mid = 0.5 * (steep + level);
            if landing(mid).is_some_and(|x| x < aim_m) {
                steep = mid;
            } else {
                level = mid;
            }
        }
        Some(level)
    }

    fn tilt_target(&self, t_s: f64, pose: &Pose2) -> f64 {
        let (lo, hi, period) = if self.mode == Mode::ShapeScan {
            let lo = self.cfg.scan_tilt_min_rad;
            let hi = self
                .cfg
                .scan_tilt_aim_m
                .and_then(|aim| self.tilt_landing_at(pose, aim, lo))
                .unwrap_or(self.cfg.scan_tilt_max_rad);
            (lo, hi.max(lo), self.cfg.scan_tilt_period_s)
        } else {
            (
                self.cfg.tilt_min_rad,
                self.cfg.tilt_max_rad,
                self.cfg.tilt_period_s,
            )
        };
        let phase = (t_s / period.max(0.1)).rem_euclid(1.0);
        let tri = if phase < 0.5 {
            2.0 * phase
        } else {
            2.0 - 2.0 * phase
        };
        lo + (hi - lo) * tri
    }

    fn start_next_pending(&mut self, pose: &Pose2, t_s: f64) {
        while let Some(id) = self.pending.pop_front() {
            let Some(alarm) = self.book.get(id).copied() else {
                continue;
            };
            if alarm.decision.is_some() {
                continue;
            }
            if self.cfg.slow_only {
                self.set_activity(Activity::Hold { alarm_id: id });
                self.events
                    .push(AgentEvent::AwaitingDecision { alarm_id: id });
                return;
            }
            let wait = self.cfg.shape_reuse_wait_s;
            if wait > 0.0 && self.scanned_window_holding(alarm.x_m, alarm.y_m).is_some() {
                self.reuse_until = Some((id, t_s + wait));
                self.set_activity(Activity::Hold { alarm_id: id });
                self.events
                    .push(AgentEvent::AwaitingDecision { alarm_id: id });
                return;
            }
            let scan = self.plan_shape_scan(id, alarm.x_m, alarm.y_m, pose, t_s);
            self.events
                .push(AgentEvent::ShapeScanStarted { alarm_id: id });
            self.set_activity(Activity::Scan(scan));
            return;
        }
        self.resume_after_alarms();
    }

    fn plan_shape_scan(
        &self,
        alarm_id: u64,
        ax: f64,
        ay: f64,
        pose: &Pose2,
        t_s: f64,
    ) -> ShapeScan {
        let plain = self.shape_scan_toward(alarm_id, ax, ay, pose, pose.yaw_rad, t_s);
        // An alarm off to one side takes many more steps: the sweep's arc meets the
        // window's near side early and its far corner late. Facing the alarm, the
        // window lies square across the arc; turn where the wheels may.
        let bearing = (ay - pose.y_m).atan2(ax - pose.x_m);
        let turn = wrap_angle(bearing - pose.yaw_rad);
        if !self.cfg.shape_face_alarm
            || !(SCAN_TURN_MIN_RAD..=SCAN_TURN_MAX_RAD).contains(&turn.abs())
        {
            return plain;
        }
        if let Some(mut turned) = self.turned_scan_from(alarm_id, ax, ay, pose, &plain, t_s) {
            turned.turned_from_rad = Some(pose.yaw_rad);
            return turned;
        }
        // Refused here (often a wheel would swing over the unswept corner a lane
        // begins with): drive on along the lane, over ground the head has swept, to
        // the first point from which the turn is allowed.
        let (s, c) = pose.yaw_rad.sin_cos();
        for k in 1..=SCAN_ADVANCE_TRIES {
            let d = SCAN_ADVANCE_STEP_M * f64::from(k);
            let ahead = Pose2 {
                x_m: pose.x_m + d * c,
                y_m: pose.y_m + d * s,
                yaw_rad: pose.yaw_rad,
            };
            if !self.may_drive_straight(pose, d) {
                break;
            }
            if let Some(mut turned) = self.turned_scan_from(alarm_id, ax, ay, &ahead, &plain, t_s) {
                turned.turned_from_rad = Some(pose.yaw_rad);
                turned.phase = ScanPhase::Advancing;
                return turned;
            }
        }
        plain
    }

    /// The scan of the alarm at (`ax`, `ay`) facing it from `from`, if the turn there
    /// is in range, the scan takes fewer steps than `plain` and the wheels may turn
    /// and move to its start.
    fn turned_scan_from(
        &self,
        alarm_id: u64,
        ax: f64,
        ay: f64,
        from: &Pose2,
        plain: &ShapeScan,
        t_s: f64,
    ) -> Option<ShapeScan> {
        let bearing = (ay - from.y_m).atan2(ax - from.x_m);
        let turn = wrap_angle(bearing - from.yaw_rad);
        if !(SCAN_TURN_MIN_RAD..=SCAN_TURN_MAX_RAD).contains(&turn.abs()) {
            return None;
        }
        let turned = self.shape_scan_toward(alarm_id, ax, ay, from, bearing, t_s);
        let robot_start = turned.pivot_start_m - self.geometry.arm_base_x_m;
        if turned.steps_total >= plain.steps_total {
            return None;
        }
        // Where the way back to the scan's start is refused, start up to
        // `shape_start_cut_max_m` nearer.
        let cut_max = self.cfg.shape_start_cut_max_m.max(0.0);
        let tries = if cut_max > 0.0 { 3 } else { 0 };
        (0..=tries).find_map(|k| {
            let cut = cut_max * f64::from(k) / 3.0;
            if k > 0 && robot_start + cut > 0.0 {
                return None;
            }
            self.may_turn_and_back(from, bearing, robot_start + cut)
                .then(|| {
                    let mut t = turned;
                    t.pivot_start_m += cut;
                    t.steps_total = self.scan_steps(t.pivot_start_m, t.pivot_end_m);
                    t
                })
        })
    }

    /// Sweeps a scan takes with its pivot going from `start_m` to `end_m`, one
    /// `shape_step_m` apart, both ends swept.
    fn scan_steps(&self, start_m: f64, end_m: f64) -> u32 {
        (((end_m - start_m) / self.cfg.shape_step_m.max(0.005))
            .ceil()
            .max(0.0) as u32)
            + 1
    }

    /// The shape scan of the alarm at (`ax`, `ay`) with its steps along `heading_rad`.
    fn shape_scan_toward(
        &self,
        alarm_id: u64,
        ax: f64,
        ay: f64,
        pose: &Pose2,
        heading_rad: f64,
        t_s: f64,
    ) -> ShapeScan {
        let (s, c) = heading_rad.sin_cos();
        let (dx, dy) = (ax - pose.x_m, ay - pose.y_m);
        let along = dx * c + dy * s;
        let reach = self.cfg.shape_cross_max_m.abs();
        let cross = (-dx * s + dy * c).clamp(-reach, reach);
        let half = self.cfg.shape_window_m / 2.0;
        // The alarm marks where the coil first met the object, so most of the
        // window lies ahead of it.
        let behind = self.cfg.shape_window_behind_m.clamp(0.0, 2.0 * half);
        let r = self.geometry.arm_length_m;
        let (c_lo, c_hi) = (cross - half, cross + half);
        let min_abs = if c_lo <= 0.0 && c_hi >= 0.0 {
            0.0
        } else {
            c_lo.abs().min(c_hi.abs())
        };
        let max_abs = c_lo.abs().max(c_hi.abs()).min(r - 0.01);
        let pivot_start_m = (along - behind) - (r * r - min_abs * min_abs).sqrt();
        let pivot_end_m = (along - behind + 2.0 * half) - (r * r - max_abs * max_abs).sqrt();
        let steps_total = self.scan_steps(pivot_start_m, pivot_end_m);
        ShapeScan {
            alarm_id,
            origin: [pose.x_m, pose.y_m],
            heading_rad,
            alarm_along_m: along,
            alarm_cross_m: cross,
            pivot_start_m,
            pivot_end_m,
            steps_total,
            steps_done: 0,
            steps_extra: 0,
            steps_cut: 0,
            quiet_run: 0,
            sweep_peak: 0.0,
            scan_peak: 0.0,
            base0: [f64::NAN; 3],
            phase: ScanPhase::Settle { until_s: t_s + 0.3 },
            turned_from_rad: None,
        }
    }

    /// Whether the robot at `pose` may turn in place to `heading` and then drive
    /// straight along it to `along_m` (either way): every wheel, through the turn and
    /// the move, on ground the head has swept and clear of every hazard.
    fn may_turn_and_back(&self, pose: &Pose2, heading: f64, along_m: f64) -> bool {
        // The turn checked 0.2 rad past its end: the wheel check looks ahead of
        // every command.
        let turn = wrap_angle(heading - pose.yaw_rad);
        let past = turn + 0.2 * turn.signum();
        let hazards = self.wheel_hazards();
        let turning = (0..=10).all(|k| {
            self.wheels_on_swept_ground(
                &Pose2 {
                    yaw_rad: pose.yaw_rad + past * f64::from(k) / 10.0,
                    ..*pose
                },
                &hazards,
            )
        });
        turning
            && self.may_drive_straight(
                &Pose2 {
                    yaw_rad: heading,
                    ..*pose
                },
                along_m,
            )
    }

    /// Whether the robot at `pose` may drive straight along its heading to `along_m`
    /// (either way), checked 0.05 m past the end, every wheel on swept ground clear
    /// of every hazard.
    fn may_drive_straight(&self, pose: &Pose2, along_m: f64) -> bool {
        let to = along_m + 0.05 * along_m.signum();
        let n = (to.abs() / 0.05).ceil() as i32;
        let (s, c) = pose.yaw_rad.sin_cos();
        let hazards = self.wheel_hazards();
        (0..=n).all(|k| {
            let a = to * f64::from(k) / f64::from(n.max(1));
            self.wheels_on_swept_ground(
                &Pose2 {
                    x_m: pose.x_m + a * c,
                    y_m: pose.y_m + a * s,
                    yaw_rad: pose.yaw_rad,
                },
                &hazards,
            )
        })
    }

    /// Every wheel of the robot at `p` on ground the head has swept (or a wheel has
    /// rolled over), with room beyond the wheel check's own margin (0.02 m) from
    /// every hazard, for the pose estimate's wander while it looks ahead.
    fn wheels_on_swept_ground(&self, p: &Pose2, hazards: &[[f64; 2]]) -> bool {
        let clear = self.cfg.wheel_safety_radius_m + 0.08;
        super::safety::wheel_points(&self.geometry, p)
            .iter()
            .all(|w| {
                self.on_swept_ground(w)
                    && hazards
                        .iter()
                        .all(|h| (w[0] - h[0]).hypot(w[1] - h[1]) >= clear)
            })
    }

    /// `w` lies on ground the head has swept or a wheel has rolled over.
    fn on_swept_ground(&self, w: &[f64; 2]) -> bool {
        let swept = |g: &Option<CoverageGrid>| {
            g.as_ref()
                .is_some_and(|c| c.is_covered(w[0], w[1]) == Some(true))
        };
        swept(&self.coverage) || swept(&self.driven)
    }

    /// After the last pending alarm is settled: back to the resume point, then follow.
    fn resume_after_alarms(&mut self) {
        // The alarms' scans left the robot somewhere new: the leg's tries at a
        // refused move count again from here. (Run 28's husky-2 had spent its
        // three beside C8 and M4 at its strip's first corner, and stopped itself
        // when the turn back after U3's scan, 1.7 m on, was refused.)
        self.retreats = 0;
        self.escapes = 0;
        let Some(rp) = self.resume.take() else {
            self.set_activity(Activity::Follow);
            return;
        };
        self.leg = rp.leg;
        // If a keep-out decided meanwhile moved the path where the robot stood, reverse
        // along the trail until back on the new path, plus a run-up: the wheels only
        // cross ground they have crossed before.
        self.backtrack.clear();
        self.retreating = false;
        if let Some(leg) = self.plan.as_ref().and_then(|p| p.legs.get(rp.leg)) {
            let off_path = |q: &[f64; 2]| {
                let (a, c) = leg.to_leg(q[0], q[1]);
                (c - leg.offset_at(a)).abs() > 0.05
            };
            // Newest first: the first point is where the robot stood at the alarm.
            let points: Vec<[f64; 2]> = self.trail.iter().rev().copied().collect();
            if points.first().is_some_and(off_path) {
                let back_on = points.iter().position(|q| !off_path(q));
                let mut keep = back_on.unwrap_or(points.len() - 1);
                let mut run = 0.0;
                while back_on.is_some() && keep + 1 < points.len() && run < BACKTRACK_RUN_UP_M {
                    run += (points[keep + 1][0] - points[keep][0])
                        .hypot(points[keep + 1][1] - points[keep][1]);
                    keep += 1;
                }
                self.backtrack = points[..=keep].iter().copied().collect();
                // The trail beyond the point reversed to is re-driven afresh.
                self.trail.truncate(points.len() - keep);
            }
        }
        self.set_activity(Activity::Reposition {
            target: [rp.pose.x_m, rp.pose.y_m],
            heading_rad: rp.pose.yaw_rad,
        });
    }

    /// Extra lanes over the holes the plan left (see [`super::gaps`]).
    fn plan_gaps(&mut self, pose: &Pose2) -> Vec<Leg> {
        let Some(cov) = self.coverage.as_ref() else {
            return vec![];
        };
        let Some(body) = inset_convex(&self.field, self.cfg.planner.perimeter_inset_m) else {
            return vec![];
        };
        let hazards = self.wheel_hazards();
        let lift = self.geometry.lift_for_height(self.cfg.set_height_m);
        let reach = self.geometry.arm_base_x_m + self.geometry.arm_length_m * lift.cos();
        let heading = self
            .plan
            .as_ref()
            .and_then(|p| p.legs.iter().find(|l| l.kind == LegKind::Lane))
            .map(Leg::heading_rad)
            .unwrap_or(pose.yaw_rad);
        let params = GapParams {
            geometry: &self.geometry,
            body_area: &body,
            hazards: &hazards,
            clearance_m: self.cfg.wheel_safety_radius_m + 0.05,
            reach_m: reach,
            swept_half_m: swept_half_width_m(
                &self.geometry,
                self.cfg.search_sweep_half_rad,
                self.cfg.planner.coil_footprint_radius_m,
            ),
            heading_rad: heading,
            min_cells: self.cfg.gap_min_cells,
            max_patches: self.cfg.gap_max_patches,
        };
        let mut legs = plan_gap_legs(cov, [pose.x_m, pose.y_m], &params);
        let (g, c) = (self.geometry, self.cfg.planner);
        for leg in legs.iter_mut() {
            leg.set_keep_outs(&self.keep_outs, &g, &c);
        }
        legs
    }

    /// A new leg: backtracking never reverses past its start.
    fn restart_trail(&mut self) {
        self.retreats = 0;
        self.escapes = 0;
        let last = self.trail.back().copied();
        self.trail.clear();
        self.trail.extend(last);
    }

    /// Reverses through the backtrack waypoints (pure pursuit with the rear as front).
    fn run_backtrack(&mut self, pose: &Pose2) -> Intent {
        while let Some(q) = self.backtrack.front() {
            if (q[0] - pose.x_m).hypot(q[1] - pose.y_m) < 0.04 {
                self.backtrack.pop_front();
            } else {
                break;
            }
        }
        let Some(&q) = self.backtrack.front() else {
            self.retreating = false;
            self.set_activity(Activity::Follow);
            return Intent::still(true);
        };
        let speed = self.cfg.reposition_speed_mps;
        let d = (q[0] - pose.x_m).hypot(q[1] - pose.y_m).max(1e-6);
        let rear = pose.yaw_rad + std::f64::consts::PI;
        let alpha = wrap_angle((q[1] - pose.y_m).atan2(q[0] - pose.x_m) - rear);
        let (v, w) = if alpha.abs() > 0.6 {
            (0.0, (2.0 * alpha).clamp(-0.3, 0.3))
        } else {
            let w = speed * 2.0 * alpha.sin() / d;
            (-speed, w.clamp(-0.4, 0.4))
        };
        Intent {
            v_mps: v,
            omega_rad_s: w,
            ..Intent::still(true)
        }
    }

    fn after_decision(&mut self) {
        let pose = self.last_pose;
        let t = self.last_tick_s.unwrap_or(0.0);
        self.start_next_pending(&pose, t);
    }

    fn on_refused(&mut self, pose: &Pose2, t_s: f64) {
        match self.activity {
            // A refused shape-scan step ends the scan where it is; a scan turned
            // toward its alarm goes back along its own line and turns back first.
            Activity::Scan(mut scan) => match (scan.turned_from_rad, scan.phase) {
                (Some(_), ScanPhase::Returning | ScanPhase::TurningBack) => self.settle_scan(&scan),
                // Refused before a single sweep: scan along the old heading instead
                // (the turn back is away from whatever refused the move), from where
                // the robot stands if the drive on along the lane was refused.
                (
                    Some(from),
                    ScanPhase::Advancing
                    | ScanPhase::Settle { .. }
                    | ScanPhase::Turning
                    | ScanPhase::Backing
                    | ScanPhase::Lowering { .. },
                ) => match self.book.get(scan.alarm_id).copied() {
                    Some(alarm) => {
                        let at = if scan.phase == ScanPhase::Advancing {
                            [pose.x_m, pose.y_m]
                        } else {
                            scan.origin
                        };
                        let start = Pose2 {
                            x_m: at[0],
                            y_m: at[1],
                            yaw_rad: from,
                        };
                        let plain = self.shape_scan_toward(
                            scan.alarm_id,
                            alarm.x_m,
                            alarm.y_m,
                            &start,
                            from,
                            t_s,
                        );
                        self.set_activity(Activity::Scan(plain));
                    }
                    None => self.finish_scan(&scan),
                },
                (Some(_), _) => {
                    self.report_scan(&scan);
                    scan.phase = ScanPhase::Returning;
                    self.set_activity(Activity::Scan(scan));
                }
                (None, _) => self.finish_scan(&scan),
            },
            // A refused move on the plan: back out along the way the body came, then
            // try again from there; stop only when that does not help.
            Activity::Follow => {
                if !self.start_retreat(pose) && !self.drop_gap_legs() {
                    self.escape_or_stop(pose, t_s)
                }
            }
            // The way back is refused too (the body had turned on past the
            // closest point, and turning back brings the wheel nearer): go on
            // with the plan instead, while this leg has tries left.
            Activity::Backtrack if self.retreating && self.retreats < RETREATS_PER_LEG => {
                self.retreats += 1;
                self.retreating = false;
                self.backtrack.clear();
                self.set_activity(Activity::Follow);
            }
            Activity::Backtrack if self.retreating => {
                if !self.drop_gap_legs() {
                    self.escape_or_stop(pose, t_s)
                }
            }
            // The way back to the plan after an alarm is refused (a wheel would pass
            // the alarm just found): go on with the plan from here instead, while
            // this leg has tries left. Every move stays under the wheel check.
            Activity::Backtrack if self.retreats < RETREATS_PER_LEG => {
                self.retreats += 1;
                self.backtrack.clear();
                self.set_activity(Activity::Follow);
            }
            Activity::Reposition { .. } | Activity::Backtrack | Activity::Escape { .. } => {
                self.escape_or_stop(pose, t_s)
            }
            Activity::Hold { .. } => {}
        }
    }

    /// Out of other moves: a short motion out of the corner after which the leg can be
    /// followed again (see [`super::escape`]), while this leg has escapes left; where
    /// no such motion lets this leg go on, the leg is given up for one of the next
    /// `SKIP_LEGS_MAX` that can be reached (its ground is left to the gap lanes); else
    /// the robot stops itself and waits for the operator.
    fn escape_or_stop(&mut self, pose: &Pose2, t_s: f64) {
        let found = (self.escapes < ESCAPES_PER_LEG)
            .then(|| self.find_escape(pose, self.leg))
            .flatten()
            .filter(|r| !r.is_empty())
            .map(|r| (0, r));
        let Some((skip, mut route)) = found.or_else(|| self.skip_route(pose)) else {
            self.set_mode(Mode::SafeStop(SafeStopReason::WheelNearAlarm));
            return;
        };
        self.retreats = 0;
        self.retreating = false;
        self.backtrack.clear();
        if skip > 0 {
            self.skip_legs(skip);
        }
        if route.is_empty() {
            self.set_activity(Activity::Follow);
            return;
        }
        let m = route.remove(0);
        self.escapes += 1;
        self.metrics.escapes += 1;
        self.set_activity(Activity::Escape {
            v_mps: m.v_mps,
            omega_rad_s: m.omega_rad_s,
            until_s: t_s + m.duration_s,
        });
        self.escape_route = route.into();
    }

    /// The fewest motions out of the corner (often one) after which leg `leg` of the
    /// plan goes on.
    fn find_escape(&self, pose: &Pose2, leg: usize) -> Option<Vec<super::escape::EscapeMove>> {
        self.with_escape_params(pose, leg, |params| {
            super::escape::find_escape_route(params, pose, |w| self.on_swept_ground(w))
        })
        .flatten()
    }

    /// Runs `f` with the escape search's parameters for leg `leg` of the plan, the
    /// robot at `pose`; None when there is no such leg.
    fn with_escape_params<R>(
        &self,
        pose: &Pose2,
        leg: usize,
        f: impl FnOnce(&super::escape::EscapeParams) -> R,
    ) -> Option<R> {
        let leg = self.plan.as_ref()?.legs.get(leg)?;
        let hazards = self.wheel_hazards();
        let (cruise_mps, planner) = self.follow_settings(leg, &self.fast_speeds(pose));
        let params = super::escape::EscapeParams {
            geometry: &self.geometry,
            hazards: &hazards,
            radius_m: self.cfg.wheel_safety_radius_m + ESCAPE_MARGIN_M,
            horizon_s: self.cfg.safety_horizon_s,
            speed_mps: self.cfg.reposition_speed_mps,
            turn_rate_rad_s: self.cfg.planner.turn_rate_rad_s,
            leg,
            cruise_mps,
            planner: &planner,
        };
        Some(f(&params))
    }

    /// Where the current leg cannot be driven from here by any escape (its detour
    /// past a keep-out runs within a wheel's width of another): the nearest of the
    /// next `SKIP_LEGS_MAX` legs that following goes on with, from here or after an
    /// escape route, as (legs to give up, route). Past the plan's last leg the gap
    /// lanes are planned from here, so that needs no route. None when no later leg
    /// can be reached either.
    fn skip_route(&self, pose: &Pose2) -> Option<(usize, Vec<super::escape::EscapeMove>)> {
        let legs = self.plan.as_ref()?.legs.len();
        for k in 1..=SKIP_LEGS_MAX {
            let target = self.leg + k;
            if target >= legs {
                return (target == legs).then(|| (k, Vec::new()));
            }
            let here = self
                .with_escape_params(pose, target, |params| {
                    super::escape::follow_goes_on(params, pose)
                })
                .unwrap_or(false);
            if here {
                return Some((k, Vec::new()));
            }
            if let Some(route) = self.find_escape(pose, target).filter(|r| !r.is_empty()) {
                return Some((k, route));
            }
        }
        None
    }

    /// Gives up the current leg and the `n - 1` after it: counted as done for the
    /// progress shown, and in the metrics; their ground is left unswept for the gap
    /// lanes to find.
    fn skip_legs(&mut self, n: usize) {
        let Some(plan) = self.plan.as_ref() else {
            return;
        };
        let end = (self.leg + n).min(plan.legs.len());
        self.done_length_m += plan.legs[self.leg.min(end)..end]
            .iter()
            .map(|l| l.length_m())
            .sum::<f64>();
        self.metrics.legs_skipped += (end - self.leg.min(end)) as u64;
        self.leg = end;
        self.restart_trail();
    }

    /// Reverses up to `RETREAT_RUN_M` along the recent forward path; false when
    /// there is no such path or this leg has backed out too often.
    /// On a gap leg that cannot be driven (an alarm found since it was planned lies
    /// where its wheels must turn): drop it and the gap legs after it, and plan the
    /// next round from here. Gap legs only refill holes; the plan's own legs are never
    /// dropped. False when not on a gap leg.
    fn drop_gap_legs(&mut self) -> bool {
        let Some(from) = self.gap_from.filter(|&g| self.leg >= g) else {
            return false;
        };
        if let Some(plan) = self.plan.as_mut() {
            plan.legs.truncate(self.leg.max(from));
        }
        self.backtrack.clear();
        self.retreating = false;
        self.retreats = 0;
        self.set_activity(Activity::Follow);
        true
    }

    fn start_retreat(&mut self, pose: &Pose2) -> bool {
        if self.retreats >= RETREATS_PER_LEG {
            return false;
        }
        let mut way: VecDeque<[f64; 2]> = VecDeque::new();
        let mut run = 0.0;
        let mut from = [pose.x_m, pose.y_m];
        while let Some(q) = self.retreat.pop_back() {
            let d = (q[0] - from[0]).hypot(q[1] - from[1]);
            if d < 0.04 {
                continue;
            }
            way.push_back(q);
            run += d;
            from = q;
            if run >= RETREAT_RUN_M {
                break;
            }
        }
        if run < 0.5 * RETREAT_RUN_M {
            return false;
        }
        self.retreats += 1;
        self.retreating = true;
        self.backtrack = way;
        // The leg's trail starts again where the robot backs out to.
        self.trail.clear();
        self.set_activity(Activity::Backtrack);
        true
    }

    /// Counts a finished sweep toward ending `scan` early: once the coil is past the
    /// alarm and `shape_quiet_steps` sweeps in a row saw less than
    /// `shape_quiet_share` of the scan's peak (and less than the alarm's release),
    /// the steps still planned are dropped. A scan that never saw the object
    /// clearly (peak under the alarm threshold) keeps its whole window.
    fn note_quiet_sweep(&self, scan: &mut ShapeScan) {
        let need = self.cfg.shape_quiet_steps;
        let step = self.cfg.shape_step_m.max(0.005);
        // Pivot travel until the arc's centre is a coil footprint past the alarm.
        let behind = self.cfg.shape_window_behind_m.max(0.0);
        let past_alarm = ((behind + self.cfg.coil_coverage_m / 2.0) / step).ceil() as u32;
        let quiet = scan.sweep_peak
            < (self.cfg.alarm.release).max(self.cfg.shape_quiet_share * scan.scan_peak);
        if quiet && scan.steps_done > past_alarm {
            scan.quiet_run += 1;
        } else {
            scan.quiet_run = 0;
        }
        if need > 0
            && scan.quiet_run >= need
            && scan.scan_peak >= self.cfg.alarm.threshold
            && scan.steps_done < scan.steps_total
        {
            scan.steps_cut += scan.steps_total - scan.steps_done;
            scan.steps_total = scan.steps_done;
        }
    }

    /// The field square that holds `scan`'s window: from `shape_window_behind_m`
    /// behind the alarm to the window's far end plus the steps added past it,
    /// `shape_window_m` across, turned to the scan's heading.
    fn scan_area(&self, scan: &ShapeScan) -> ScanArea {
        let half = self.cfg.shape_window_m / 2.0;
        let behind = self.cfg.shape_window_behind_m.clamp(0.0, 2.0 * half);
        let extra = (f64::from(scan.steps_extra) - f64::from(scan.steps_cut))
            * self.cfg.shape_step_m.max(0.005);
        let half_along = half + extra / 2.0;
        let along = scan.alarm_along_m - behind + half_along;
        let (s, c) = scan.heading_rad.sin_cos();
        let (u, v) = (along, scan.alarm_cross_m);
        // A rectangle of half sides (half_along, half) turned by the heading fits
        // in an axis-aligned square of this half size.
        let reach =
            (half_along * c.abs() + half * s.abs()).max(half_along * s.abs() + half * c.abs());
        ScanArea {
            x_m: scan.origin[0] + u * c - v * s,
            y_m: scan.origin[1] + u * s + v * c,
            half_size_m: reach + SCAN_AREA_MARGIN_M,
        }
    }

    fn finish_scan(&mut self, scan: &ShapeScan) {
        self.report_scan(scan);
        self.settle_scan(scan);
    }

    /// The alarm of the finished scan whose densely swept window holds the field
    /// point (5 cm inside its edge), if any.
    fn scanned_window_holding(&self, x_m: f64, y_m: f64) -> Option<u64> {
        self.scanned
            .iter()
            .find(|(_, w)| (x_m - w.x_m).abs().max((y_m - w.y_m).abs()) <= w.half_size_m - 0.05)
            .map(|(id, _)| *id)
    }

    /// The alarm whose shape scan covers the field point, if any: the scan under
    /// way, where the point lies in the square whose samples the base station will
    /// reconstruct for it (the detection came from the scan's own sweeps), or a
    /// finished scan's densely swept window. A detection there is most often the
    /// same object again (a wire loop's far side).
    fn scan_holding(&self, x_m: f64, y_m: f64) -> Option<u64> {
        if let Activity::Scan(scan) = &self.activity
            && matches!(
                scan.phase,
                ScanPhase::Sweeping { .. } | ScanPhase::Stepping { .. }
            )
        {
            let w = self.scan_area(scan);
            if (x_m - w.x_m).abs().max((y_m - w.y_m).abs()) <= w.half_size_m - 0.05 {
                return Some(scan.alarm_id);
            }
        }
        self.scanned_window_holding(x_m, y_m)
    }

    /// The scan's samples are all taken: say so, with the square they lie in.
    fn report_scan(&mut self, scan: &ShapeScan) {
        // The alarm detector's baselines go back to where they were before the
        // scan (`AlarmDetector::reseat`).
        let ch = self.cfg.alarm.channel;
        for (coil, b0) in (0u8..).zip(scan.base0) {
            self.detector.reseat(coil, ch, b0);
        }
        let alarm_id = scan.alarm_id;
        let area = self.scan_area(scan);
        self.scanned.push((
            alarm_id,
            ScanArea {
                half_size_m: area.half_size_m - SCAN_AREA_MARGIN_M,
                ..area
            },
        ));
        self.events
            .push(AgentEvent::ShapeScanDone { alarm_id, area });
    }

    /// The scan is over: go on if its alarm is decided, else wait for the decision.
    fn settle_scan(&mut self, scan: &ShapeScan) {
        let alarm_id = scan.alarm_id;
        let decided = self.book.get(alarm_id).and_then(|a| a.decision).is_some();
        if decided {
            self.after_decision();
        } else {
            self.set_activity(Activity::Hold { alarm_id });
            self.events.push(AgentEvent::AwaitingDecision { alarm_id });
        }
    }

    /// Drives along `scan`'s line, head raised, toward `along_m` from its origin; `None`
    /// once within `tol_m` of it.
    fn along_scan_line(
        &self,
        pose: &Pose2,
        scan: &ShapeScan,
        along_m: f64,
        tol_m: f64,
    ) -> Option<Intent> {
        let (v, w, err) = self.straight_to(
            pose,
            scan.origin,
            scan.heading_rad,
            along_m,
            self.cfg.reposition_speed_mps,
        );
        (err.abs() >= tol_m).then(|| Intent {
            v_mps: v,
            omega_rad_s: w,
            ..Intent::still(true)
        })
    }

    /// Drives along `heading` until the along-distance to `target` is zero.
    fn straight_to(
        &self,
        pose: &Pose2,
        origin: [f64; 2],
        heading: f64,
        target_along: f64,
        speed: f64,
    ) -> (f64, f64, f64) {
        let (s, c) = heading.sin_cos();
        let along = (pose.x_m - origin[0]) * c + (pose.y_m - origin[1]) * s;
        let err = target_along - along;
        let v = (1.5 * err).clamp(-speed, speed);
        let w = (2.0 * wrap_angle(heading - pose.yaw_rad)).clamp(-0.3, 0.3);
        (v, w, err)
    }

    fn run_activity(&mut self, t_s: f64, pose: &Pose2, joints: &JointReadings) -> Intent {
        match self.activity {
            Activity::Follow => self.run_follow(pose, joints),
            Activity::Scan(scan) => self.run_scan(scan, t_s, pose, joints),
            Activity::Hold { alarm_id } => {
                // Held inside an earlier scan's window and still undecided: scan it.
                if let Some((held, until)) = self.reuse_until
                    && held == alarm_id
                    && t_s >= until
                {
                    self.reuse_until = None;
                    let alarm = self.book.get(alarm_id).copied();
                    if let Some(a) = alarm.filter(|a| a.decision.is_none()) {
                        let scan = self.plan_shape_scan(alarm_id, a.x_m, a.y_m, pose, t_s);
                        self.events.push(AgentEvent::ShapeScanStarted { alarm_id });
                        self.set_activity(Activity::Scan(scan));
                    }
                }
                Intent::still(true)
            }
            Activity::Backtrack => self.run_backtrack(pose),
            Activity::Escape {
                v_mps,
                omega_rad_s,
                until_s,
            } => {
                if t_s >= until_s {
                    match self.escape_route.pop_front() {
                        Some(m) => self.set_activity(Activity::Escape {
                            v_mps: m.v_mps,
                            omega_rad_s: m.omega_rad_s,
                            until_s: t_s + m.duration_s,
                        }),
                        None => self.set_activity(Activity::Follow),
                    }
                    return Intent::still(true);
                }
                Intent {
                    v_mps,
                    omega_rad_s,
                    ..Intent::still(true)
                }
            }
            Activity::Reposition {
                target,
                heading_rad,
            } => {
                let (v, w, err) = self.straight_to(
                    pose,
                    target,
                    heading_rad,
                    0.0,
                    self.cfg.reposition_speed_mps,
                );
                if err.abs() < 0.01 {
                    let next = if self.backtrack.is_empty() {
                        Activity::Follow
                    } else {
                        Activity::Backtrack
                    };
                    self.set_activity(next);
                    return Intent::still(true);
                }
                Intent {
                    v_mps: v,
                    omega_rad_s: w,
                    ..Intent::still(true)
                }
            }
        }
    }

    fn search_limits(&self, leg_idx: usize, pose: &Pose2) -> (f64, f64) {
        let h = self.sweep_half();
        let Some(leg) = self.plan.as_ref().and_then(|p| p.legs.get(leg_idx)) else {
            return self.clamp_limits(-h, h);
        };
        // In a detour, widen the sweep toward the base line (the side of the hole).
        let (a, _) = leg.to_leg(pose.x_m, pose.y_m);
        let probe = a + self.geometry.arm_base_x_m + self.geometry.arm_length_m;
        let o = leg.offset_at(a).abs().max(leg.offset_at(probe).abs());
        if o > 0.02 && !self.cfg.slow_only {
            let side = -leg.offset_at(a).signum() - leg.offset_at(probe).signum();
            let wide = self.cfg.detour_sweep_half_rad;
            let heading_err = wrap_angle(pose.yaw_rad - leg.heading_rad());
            if side > 0.0 {
                return self.clamp_limits(-h, wide - heading_err);
            } else if side < 0.0 {
                return self.clamp_limits(-wide - heading_err, h);
            }
        }
        // A gap lane over a small patch sweeps only the band it needs, and goes faster.
        if let Some((lo, hi)) = leg.sweep_band_m() {
            let f = self.cfg.planner.coil_footprint_radius_m;
            let m = super::planner::SWEPT_BAND_MARGIN_M;
            let g = &self.geometry;
            let (a_lo, a_hi) = (
                sweep_for_half_width_rad(g, -lo + m, f).min(h),
                sweep_for_half_width_rad(g, hi + m, f).min(h),
            );
            return self.clamp_limits(-a_lo, a_hi);
        }
        self.clamp_limits(-h, h)
    }

    fn run_follow(&mut self, pose: &Pose2, joints: &JointReadings) -> Intent {
        if !self.pending.is_empty() {
            self.resume = Some(ResumePoint {
                leg: self.leg,
                pose: *pose,
            });
            let t = self.last_tick_s.unwrap_or(0.0);
            self.start_next_pending(pose, t);
            if self.activity != Activity::Follow {
                return Intent::still(true);
            }
        }
        let Some(plan) = self.plan.as_ref() else {
            return Intent::still(true);
        };
        let Some(leg) = plan.legs.get(self.leg).cloned() else {
            if self.gap_rounds < self.cfg.gap_rounds && !self.cfg.slow_only && self.cfg.fill_gaps {
                self.gap_rounds += 1;
                let legs = self.plan_gaps(pose);
                if !legs.is_empty() {
                    if let Some(plan) = self.plan.as_mut() {
                        self.gap_from.get_or_insert(plan.legs.len());
                        plan.legs.extend(legs);
                    }
                    return Intent::still(true);
                }
            }
            self.set_mode(Mode::Complete);
            self.events.push(AgentEvent::MissionComplete);
            return Intent::still(true);
        };
        let fast = self.fast_speeds(pose);
        let gap_connector = self.on_gap_connector(&leg);
        let (cruise, planner) = self.follow_settings(&leg, &fast);
        let limits = self.search_limits(self.leg, pose);
        if self.cfg.slow_only {
            return self.run_slow(&leg, pose, joints, limits);
        }
        let cmd = follow_leg(&leg, pose, cruise, &self.geometry, &planner);
        let mut aligned = false;
        if (cmd.done || self.facing_lane == Some(self.leg)) && gap_connector {
            // Face the next lane before it begins, while the head is still up: the
            // planner checked that the robot may turn where the lane starts.
            let next = plan.legs.get(self.leg + 1).map(Leg::heading_rad);
            let alpha = next.map_or(0.0, |h| wrap_angle(h - pose.yaw_rad));
            aligned = alpha.abs() <= LANE_FACING_RAD;
            self.facing_lane = (!aligned).then_some(self.leg);
            if !aligned {
                let w = (2.0 * alpha).clamp(-planner.turn_rate_rad_s, planner.turn_rate_rad_s);
                return Intent {
                    omega_rad_s: w,
                    sweep: SweepIntent::Sweep {
                        limits,
                        speed_rad_s: fast.sweep_rad_s,
                    },
                    turning: true,
                    ..Intent::still(true)
                };
            }
        }
        // Standing, sweeping and sensing: between legs, or waiting at a leg's start.
        let sweep_in_place = Intent {
            sweep: SweepIntent::Sweep {
                limits,
                speed_rad_s: fast.sweep_rad_s,
            },
            sensing: true,
            ..Intent::still(false)
        };
        if cmd.done || aligned {
            self.done_length_m += leg.length_m();
            self.leg += 1;
            self.restart_trail();
            return sweep_in_place;
        }
        if self.holds_at_leg_start(&leg, pose, limits, gap_connector || cmd.turning) {
            return sweep_in_place;
        }
        Intent {
            v_mps: cmd.v_mps,
            omega_rad_s: cmd.omega_rad_s,
            sweep: SweepIntent::Sweep {
                limits,
                speed_rad_s: fast.sweep_rad_s,
            },
            raise_head: gap_connector,
            scale_with_sweep: !cmd.turning && leg.kind != LegKind::Connector,
            sensing: !gap_connector,
            turning: cmd.turning,
        }
    }

    /// Whether the base waits at the start of `leg` for the map to know the ground
    /// under the sweep's arc (`leg_start_hold_s`); `exempt`: a leg or a moment that
    /// never waits (head-up connectors, turns).
    fn holds_at_leg_start(
        &mut self,
        leg: &Leg,
        pose: &Pose2,
        limits: (f64, f64),
        exempt: bool,
    ) -> bool {
        let now = self.last_tick_s.unwrap_or(0.0);
        // Only on the leg's own line where it begins: off it the base is on its way
        // to the leg or round a keep-out.
        let (along, cross) = leg.to_leg(pose.x_m, pose.y_m);
        if exempt
            || self.cfg.leg_start_hold_s <= 0.0
            || leg.kind == LegKind::Connector
            || !(-0.1..=LEG_START_HOLD_M).contains(&along)
            || cross.abs() > 0.1
        {
            return false;
        }
        let since = match self.leg_hold {
            Some((l, t0)) if l == self.leg => t0,
            _ => {
                self.leg_hold = Some((self.leg, now));
                now
            }
        };
        let unknown = self
            .profile
            .as_ref()
            .is_none_or(|p| p.lift_max_over(limits.0, limits.1).is_none());
        unknown && now - since < self.cfg.leg_start_hold_s
    }

    fn fast_speeds(&self, pose: &Pose2) -> SearchSpeeds {
        let mut speeds = search_speeds(
            &self.geometry,
            &self.cfg,
            self.search_limits_width(pose) / 2.0,
            self.cfg.search_sweep_speed_rad_s,
        );
        if self.metrics.distance_m < self.slow_until_m {
            speeds.base_mps *= self.cfg.suspect_speed_share.clamp(0.05, 1.0);
        }
        speeds
    }

    /// Between gap lanes the robot drives over searched ground only: head up, faster.
    fn on_gap_connector(&self, leg: &Leg) -> bool {
        leg.kind == LegKind::Connector && self.gap_from.is_some_and(|g| self.leg >= g)
    }

    /// The speed and planner settings the current leg is followed with, given the
    /// search speeds here (`fast_speeds`).
    fn follow_settings(&self, leg: &Leg, fast: &SearchSpeeds) -> (f64, PlannerConfig) {
        let gap_connector = self.on_gap_connector(leg);
        let cruise = match leg.kind {
            LegKind::Connector if gap_connector => self.cfg.gap_connector_speed_mps,
            LegKind::Connector => self.cfg.planner.connector_speed_mps,
            _ => fast.base_mps,
        };
        let mut planner = self.cfg.planner;
        if gap_connector {
            planner.turn_rate_rad_s = self.cfg.gap_turn_rate_rad_s;
        }
        (cruise, planner)
    }

    fn search_limits_width(&self, pose: &Pose2) -> f64 {
        let (lo, hi) = self.search_limits(self.leg, pose);
        hi - lo
    }

    /// The paper's slow baseline on a leg: a slow sweep, a 2 cm step, again.
    fn run_slow(
        &mut self,
        leg: &super::planner::Leg,
        pose: &Pose2,
        joints: &JointReadings,
        limits: (f64, f64),
    ) -> Intent {
        let speed = self.cfg.shape_sweep_speed_rad_s;
        let sweep = SweepIntent::Sweep {
            limits,
            speed_rad_s: speed,
        };
        let cmd = follow_leg(
            leg,
            pose,
            self.cfg.step_speed_mps,
            &self.geometry,
            &self.cfg.planner,
        );
        if cmd.done {
            self.done_length_m += leg.length_m();
            self.leg += 1;
            self.restart_trail();
            self.slow_phase = SlowPhase::Sweeping {
                lo_seen: f64::INFINITY,
                hi_seen: f64::NEG_INFINITY,
            };
            return Intent {
                sweep,
                sensing: true,
                ..Intent::still(false)
            };
        }
        if cmd.turning || leg.kind == LegKind::Connector {
            // Turns and connectors run continuously (over covered ground).
            let v = if leg.kind == LegKind::Connector {
                cmd.v_mps.min(self.cfg.planner.connector_speed_mps)
            } else {
                cmd.v_mps
            };
            return Intent {
                v_mps: v,
                omega_rad_s: cmd.omega_rad_s,
                sweep,
                sensing: true,
                turning: cmd.turning,
                ..Intent::still(false)
            };
        }
        match self.slow_phase {
            SlowPhase::Sweeping { lo_seen, hi_seen } => {
                let (lo, hi) = (lo_seen.min(joints.sweep_rad), hi_seen.max(joints.sweep_rad));
                if self.sweep.reversed() && hi - lo >= 0.9 * (limits.1 - limits.0) {
                    self.slow_phase = SlowPhase::Stepping {
                        target_along_m: cmd.along_m + self.cfg.shape_step_m,
                    };
                } else {
                    self.slow_phase = SlowPhase::Sweeping {
                        lo_seen: lo,
                        hi_seen: hi,
                    };
                }
                Intent {
                    sweep,
                    sensing: true,
                    ..Intent::still(false)
                }
            }
            SlowPhase::Stepping { target_along_m } => {
                let err = target_along_m - cmd.along_m;
                if err < 0.003 {
                    self.slow_phase = SlowPhase::Sweeping {
                        lo_seen: joints.sweep_rad,
                        hi_seen: joints.sweep_rad,
                    };
                    return Intent {
                        sweep,
                        sensing: true,
                        ..Intent::still(false)
                    };
                }
                let v = (1.5 * err)
                    .clamp(0.005, self.cfg.step_speed_mps)
                    .min(cmd.v_mps.max(0.005));
                let w = if cmd.v_mps > 1e-6 {
                    cmd.omega_rad_s * v / cmd.v_mps
                } else {
                    0.0
                };
                Intent {
                    v_mps: v,
                    omega_rad_s: w,
                    sweep: SweepIntent::Stop,
                    sensing: true,
                    ..Intent::still(false)
                }
            }
        }
    }

    fn scan_limits(&self, scan: &ShapeScan, pose: &Pose2) -> (f64, f64) {
        let (s, c) = scan.heading_rad.sin_cos();
        let along = (pose.x_m - scan.origin[0]) * c + (pose.y_m - scan.origin[1]) * s;
        let pivot = along + self.geometry.arm_base_x_m;
        let bearing = scan.alarm_cross_m.atan2(scan.alarm_along_m - pivot)
            - wrap_angle(pose.yaw_rad - scan.heading_rad);
        let half = self.cfg.shape_sweep_arc_rad / 2.0;
        self.clamp_limits(bearing - half, bearing + half)
    }

    fn run_scan(
        &mut self,
        mut scan: ShapeScan,
        t_s: f64,
        pose: &Pose2,
        joints: &JointReadings,
    ) -> Intent {
        let speed = self.cfg.shape_sweep_speed_rad_s;
        let limits = self.scan_limits(&scan, pose);
        let sweep = SweepIntent::Sweep {
            limits,
            speed_rad_s: speed,
        };
        let robot_start = scan.pivot_start_m - self.geometry.arm_base_x_m;
        let intent = match scan.phase {
            ScanPhase::Settle { until_s } => {
                if t_s >= until_s {
                    scan.phase = if scan.turned_from_rad.is_some() {
                        ScanPhase::Turning
                    } else {
                        ScanPhase::Backing
                    };
                }
                Intent::still(true)
            }
            ScanPhase::Advancing => {
                let from = scan.turned_from_rad.unwrap_or(pose.yaw_rad);
                let (v, w, err) =
                    self.straight_to(pose, scan.origin, from, 0.0, self.cfg.reposition_speed_mps);
                if err.abs() < 0.01 {
                    scan.phase = ScanPhase::Settle { until_s: t_s + 0.3 };
                    Intent::still(true)
                } else {
                    Intent {
                        v_mps: v,
                        omega_rad_s: w,
                        ..Intent::still(true)
                    }
                }
            }
            ScanPhase::Turning | ScanPhase::TurningBack => {
                let to = match scan.phase {
                    ScanPhase::TurningBack => scan.turned_from_rad.unwrap_or(scan.heading_rad),
                    _ => scan.heading_rad,
                };
                let err = wrap_angle(to - pose.yaw_rad);
                if err.abs() < 0.02 {
                    if scan.phase == ScanPhase::TurningBack {
                        self.settle_scan(&scan);
                        return Intent::still(true);
                    }
                    scan.phase = ScanPhase::Backing;
                    Intent::still(true)
                } else {
                    Intent {
                        omega_rad_s: (2.0 * err).clamp(-0.3, 0.3),
                        ..Intent::still(true)
                    }
                }
            }
            ScanPhase::Returning => {
                self.along_scan_line(pose, &scan, 0.0, 0.01)
                    .unwrap_or_else(|| {
                        scan.phase = ScanPhase::TurningBack;
                        Intent::still(true)
                    })
            }
            ScanPhase::Backing => self
                .along_scan_line(pose, &scan, robot_start, 0.005)
                .unwrap_or_else(|| {
                    scan.phase = ScanPhase::Lowering { until_s: t_s + 1.0 };
                    Intent::still(true)
                }),
            ScanPhase::Lowering { until_s } => {
                if t_s >= until_s {
                    scan.phase = ScanPhase::Sweeping {
                        lo_seen: joints.sweep_rad,
                        hi_seen: joints.sweep_rad,
                    };
                }
                // Bring the sweep into the window while the head comes down.
                Intent {
                    sweep,
                    ..Intent::still(false)
                }
            }
            ScanPhase::Sweeping { lo_seen, hi_seen } => {
                let (lo, hi) = (lo_seen.min(joints.sweep_rad), hi_seen.max(joints.sweep_rad));
                if self.sweep.reversed() && hi - lo >= 0.9 * (limits.1 - limits.0) {
                    scan.steps_done += 1;
                    // Past the planned window the object may go on: keep stepping
                    // while the last sweep still saw a good share of the peak.
                    let still = scan.sweep_peak
                        >= (self.cfg.alarm.release)
                            .max(self.cfg.shape_extend_share * scan.scan_peak);
                    if scan.steps_done >= scan.steps_total
                        && still
                        && scan.steps_extra < self.cfg.shape_max_extra_steps
                    {
                        scan.steps_total += 1;
                        scan.steps_extra += 1;
                    }
                    self.note_quiet_sweep(&mut scan);
                    scan.sweep_peak = 0.0;
                    let fraction = (scan.steps_done as f64 / scan.steps_total as f64).min(1.0);
                    self.events.push(AgentEvent::ShapeScanProgress {
                        alarm_id: scan.alarm_id,
                        fraction,
                    });
                    if scan.steps_done >= scan.steps_total {
                        if scan.turned_from_rad.is_some() {
                            // Reported now; the base station reconstructs while the
                            // robot goes back to where it turned.
                            self.report_scan(&scan);
                            scan.phase = ScanPhase::Returning;
                        } else {
                            self.finish_scan(&scan);
                            return Intent {
                                sweep: SweepIntent::Stop,
                                ..Intent::still(true)
                            };
                        }
                    }
                    if scan.phase != ScanPhase::Returning {
                        let (s, c) = scan.heading_rad.sin_cos();
                        let along =
                            (pose.x_m - scan.origin[0]) * c + (pose.y_m - scan.origin[1]) * s;
                        scan.phase = ScanPhase::Stepping {
                            target_along_m: along + self.cfg.shape_step_m,
                            lo_seen: joints.sweep_rad,
                            hi_seen: joints.sweep_rad,
                        };
                    }
                } else {
                    scan.phase = ScanPhase::Sweeping {
                        lo_seen: lo,
                        hi_seen: hi,
                    };
                }
                Intent {
                    sweep,
                    sensing: true,
                    ..Intent::still(false)
                }
            }
            ScanPhase::Stepping {
                target_along_m,
                lo_seen,
                hi_seen,
            } => {
                let (v, w, err) = self.straight_to(
                    pose,
                    scan.origin,
                    scan.heading_rad,
                    target_along_m,
                    self.cfg.step_speed_mps,
                );
                // With the step taken in the sweep's turn, the arc swept meanwhile
                // counts toward the next sweep; otherwise the sweep waits.
                let in_turn = self.cfg.shape_step_in_turn;
                let (lo, hi) = if in_turn {
                    (lo_seen.min(joints.sweep_rad), hi_seen.max(joints.sweep_rad))
                } else {
                    (joints.sweep_rad, joints.sweep_rad)
                };
                if err.abs() < 0.003 {
                    scan.phase = ScanPhase::Sweeping {
                        lo_seen: lo,
                        hi_seen: hi,
                    };
                    Intent {
                        sweep,
                        sensing: true,
                        ..Intent::still(false)
                    }
                } else {
                    scan.phase = ScanPhase::Stepping {
                        target_along_m,
                        lo_seen: lo,
                        hi_seen: hi,
                    };
                    Intent {
                        v_mps: v,
                        omega_rad_s: w,
                        sweep: if in_turn { sweep } else { SweepIntent::Stop },
                        sensing: true,
                        ..Intent::still(false)
                    }
                }
            }
        };
        if let Activity::Scan(s) = &mut self.activity
            && s.alarm_id == scan.alarm_id
        {
            *s = scan;
        }
        intent
    }

    fn account(&mut self, dt: f64, pose: &Pose2, joints: &JointReadings, intent: &Intent, v: f64) {
        let running = self.is_running() || self.mode == Mode::Paused;
        let m = &mut self.metrics;
        match self.mode {
            Mode::Search if intent.turning => m.time_turning_s += dt,
            Mode::Search => m.time_search_s += dt,
            Mode::ShapeScan => m.time_shape_scan_s += dt,
            Mode::AwaitDecision => m.time_hold_s += dt,
            Mode::Paused => m.time_paused_s += dt,
            _ => {}
        }
        if running {
            m.time_total_s += dt;
        }
        m.distance_m += v.abs() * dt;
        if self.activity == Activity::Follow && v > 0.0 {
            let here = [pose.x_m, pose.y_m];
            push_spaced(&mut self.trail, here, TRAIL_MAX_POINTS);
            push_spaced(&mut self.retreat, here, RETREAT_MAX_POINTS);
        }
        if let Some(driven) = self.driven.as_mut()
            && v != 0.0
        {
            for w in super::safety::wheel_points(&self.geometry, pose) {
                driven.mark_disk(w[0], w[1], self.cfg.coverage_cell_m);
            }
        }
        if !self.sensing {
            return;
        }
        for coil in 0..3u8 {
            let (x, y, _) =
                self.geometry
                    .coil_in_field(pose, joints.sweep_rad, joints.lift_rad, coil);
            for grid in [self.coverage.as_mut(), self.driven.as_mut()]
                .into_iter()
                .flatten()
            {
                grid.mark_disk(x, y, self.cfg.coverage_footprint_m);
            }
        }
        let (x, y, z) = self
            .geometry
            .coil_in_field(pose, joints.sweep_rad, joints.lift_rad, 1);
        if let Some(g) = self.map.height_at(x, y) {
            self.head_height.add(z + self.base_z_m - g);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn still_fixes_are_averaged_and_motion_starts_afresh() {
        let fix = |t_s: f64, x_m: f64, yaw_rad: f64| PoseFix {
            t_s,
            pose: Pose2 {
                x_m,
                y_m: 2.0,
                yaw_rad,
            },
            rtk_fixed: true,
        };
        let mut a = FixAverage::default();
        // Fixes alternating 1 cm either side of x = 1 while standing still.
        let mut last = fix(0.0, 1.0, 0.0);
        for k in 0..20 {
            let off = if k % 2 == 0 { 0.01 } else { -0.01 };
            last = a.update(&fix(0.2 * f64::from(k), 1.0 + off, off), 50);
        }
        // The first two intervals pass raw (a stop may still be braking);
        // then the errors cancel.
        assert!((last.pose.x_m - 1.0).abs() < 0.002, "{last:?}");
        assert!(last.pose.yaw_rad.abs() < 0.002, "{last:?}");
        assert_eq!(last.t_s, 0.2 * 19.0);
        // The same fix again (several readings per fix): unchanged.
        assert_eq!(a.update(&fix(0.2 * 19.0, 1.0 - 0.01, -0.01), 50), last);
        // A motion is commanded: the next fix is used as it is.
        a.note_motion(0.1, 0.0, 0.1, 0.0, false);
        let moving = a.update(&fix(4.0, 1.3, 0.1), 50);
        assert_eq!(moving.pose.x_m, 1.3);
        assert!((moving.pose.yaw_rad - 0.1).abs() < 1e-12, "{moving:?}");
        // Averaging off: every fix as it is.
        let mut off = FixAverage::default();
        for k in 0..5 {
            let f = fix(0.2 * f64::from(k), 1.0 + 0.01 * f64::from(k), 0.0);
            assert_eq!(off.update(&f, 1).pose.x_m, f.pose.x_m);
        }
        // Without RTK the fix is not trusted to average.
        let mut float = FixAverage::default();
        for k in 0..5 {
            let mut f = fix(0.2 * f64::from(k), 1.0 + 0.1 * f64::from(k), 0.0);
            f.rtk_fixed = false;
            assert_eq!(float.update(&f, 50).pose.x_m, f.pose.x_m);
        }
    }

    #[test]
    fn a_shape_scan_step_carries_the_fix_average_along() {
        let fix = |t_s: f64, x_m: f64| PoseFix {
            t_s,
            pose: Pose2 {
                x_m,
                y_m: 2.0,
                yaw_rad: 0.0,
            },
            rtk_fixed: true,
        };
        let (mut carried, mut reset) = (FixAverage::default(), FixAverage::default());
        let (mut worst_carried, mut worst_reset) = (0.0f64, 0.0f64);
        // The base stands 0.8 s, then steps 2 cm along +x in 0.4 s, again and
        // again; the fixes (every 0.2 s) scatter 1 cm either side of the truth.
        let mut x_true = 1.0;
        for k in 0..200 {
            let t = 0.2 * f64::from(k);
            let stepping = k % 6 >= 4;
            if stepping {
                // Two command ticks of 0.1 s at 0.05 m/s between these fixes.
                for _ in 0..2 {
                    carried.note_motion(0.05, 0.0, 0.1, 0.0, true);
                    reset.note_motion(0.05, 0.0, 0.1, 0.0, false);
                }
                x_true += 0.01;
            }
            let off = if k % 2 == 0 { 0.01 } else { -0.01 };
            let f = fix(t, x_true + off);
            let (c, r) = (carried.update(&f, 50), reset.update(&f, 50));
            if k > 20 && !stepping {
                worst_carried = worst_carried.max((c.pose.x_m - x_true).abs());
                worst_reset = worst_reset.max((r.pose.x_m - x_true).abs());
            }
        }
        // Carried, the scatter averages out across the steps; restarted at each
        // step, the first fixes after it pass raw.
        assert!(worst_carried < 0.003, "{worst_carried}");
        assert!(worst_reset > 0.009, "{worst_reset}");
    }

    #[test]
    fn search_speed_from_the_detector_and_sweep_gap() {
        let g = RobotGeometry::default();
        let cfg = AgentConfig::default();
        let check = |half: f64, w: f64, want_half_s: f64, want_v: f64| {
            let s = search_speeds(&g, &cfg, half, w);
            assert!((s.half_sweep_s - want_half_s).abs() < 1e-9, "{s:?}");
            assert!((s.base_mps - want_v).abs() < 1e-9, "{s:?}");
        };
        // +-0.8 rad at 0.5 rad/s with 1 rad/s^2 ramps: 3.2 + 0.5 s; 0.17 m per half sweep.
        check(0.8, 0.5, 3.7, 0.17 / 3.7);
        // 80 degrees at 0.3 rad/s: 4.654 + 0.3 s.
        let arc = 80f64.to_radians();
        check(arc / 2.0, 0.3, arc / 0.3 + 0.3, 0.17 / (arc / 0.3 + 0.3));
        // The joint limit caps a request of 2 rad/s at 0.5.
        check(0.8, 2.0, 3.7, 0.17 / 3.7);
    }

    fn agent() -> Agent {
        Agent::new(AgentConfig::default(), RobotGeometry::default())
    }

    /// An agent on a 6 m by 4 m field, and a pose on its first lane.
    fn agent_on_a_field() -> (Agent, Pose2) {
        let mut a = agent();
        let field = vec![[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]];
        a.start_mission(field, 0.0).expect("start");
        let pose = Pose2 {
            x_m: 1.0,
            y_m: 1.0,
            yaw_rad: 0.0,
        };
        (a, pose)
    }

    /// An agent on `agent_on_a_field`'s field with its plan made, and the arm at rest.
    fn planned_agent() -> (Agent, JointReadings) {
        let (mut a, start) = agent_on_a_field();
        a.make_plan(&start);
        let joints = JointReadings {
            sweep_rad: 0.0,
            lift_rad: 0.0,
            tilt_rad: -0.7,
        };
        (a, joints)
    }

    /// Books an alarm at (`x_m`, `y_m`) without queueing it.
    fn booked_alarm(a: &mut Agent, x_m: f64, y_m: f64) -> crate::core::alarm::Alarm {
        let d = crate::core::alarm::Detection {
            x_m,
            y_m,
            strength: 900.0,
            t_s: 0.0,
            coil: 1,
        };
        let BookEntry::Raised(alarm) = a.book.add(&d, 0.2) else {
            panic!("not raised");
        };
        alarm
    }

    /// Raises an alarm at (`x_m`, 1.0) and queues it for its scan.
    fn raise_alarm(a: &mut Agent, x_m: f64) -> u64 {
        let d = crate::core::alarm::Detection {
            x_m,
            y_m: 1.0,
            strength: 900.0,
            t_s: 0.0,
            coil: 1,
        };
        let BookEntry::Raised(alarm) = a.book.add(&d, 0.2) else {
            panic!("not raised");
        };
        a.pending.push_back(alarm.id);
        alarm.id
    }

    #[test]
    fn a_reading_near_the_threshold_slows_the_search_for_a_while_but_not_beside_a_known_object() {
        let (mut a, joints) = planned_agent();
        let pose = Pose2 {
            x_m: 1.0,
            y_m: 1.0,
            yaw_rad: 0.0,
        };
        a.sensing = true;
        let fix = PoseFix {
            t_s: 0.0,
            pose,
            rtk_fixed: true,
        };
        let threshold = a.cfg.alarm.threshold;
        let mut t = 0.0;
        let mut read = |a: &mut Agent, residual: f64| {
            for coil in 0..3u8 {
                t += 0.01;
                let r = DetectorReading {
                    t_s: t,
                    coil,
                    counts: [0, 0, -50_000 + residual as i32],
                };
                a.on_detector(&r, &joints, &PoseFix { t_s: t, ..fix });
            }
        };
        // Bare ground: the baselines settle.
        for _ in 0..60 {
            read(&mut a, 0.0);
        }
        let full = a.fast_speeds(&pose).base_mps;
        assert_eq!(a.metrics.suspect_slowdowns, 0);
        // A reading at 0.7 of the threshold: half speed for the next 0.4 m.
        read(&mut a, 0.7 * threshold);
        assert_eq!(a.metrics.suspect_slowdowns, 1);
        let slow = a.fast_speeds(&pose).base_mps;
        assert!(
            (slow - a.cfg.suspect_speed_share * full).abs() < 1e-9,
            "{slow} vs {full}"
        );
        a.metrics.distance_m += 0.3;
        assert!(a.fast_speeds(&pose).base_mps < full);
        a.metrics.distance_m += 0.2;
        assert_eq!(a.fast_speeds(&pose).base_mps, full);
        // Noise well under it changes nothing.
        read(&mut a, 0.2 * threshold);
        assert_eq!(a.fast_speeds(&pose).base_mps, full);
        // Beside an object the robot knows, its response is no cause to slow.
        let coil = a.geometry.coil_in_field(&pose, 0.0, 0.0, 1);
        let d = crate::core::alarm::Detection {
            x_m: coil.0 + 0.3,
            y_m: coil.1,
            strength: 900.0,
            t_s: 0.0,
            coil: 1,
        };
        assert!(matches!(a.book.add(&d, 0.2), BookEntry::Raised(_)));
        read(&mut a, 0.7 * threshold);
        assert_eq!(a.metrics.suspect_slowdowns, 1);
        assert_eq!(a.fast_speeds(&pose).base_mps, full);
        // Off: never.
        let (mut off, _) = planned_agent();
        off.cfg.suspect_share = 0.0;
        off.sensing = true;
        for _ in 0..60 {
            read(&mut off, 0.0);
        }
        read(&mut off, 0.7 * threshold);
        assert_eq!(off.metrics.suspect_slowdowns, 0);
    }

    #[test]
    fn an_alarm_inside_a_scanned_window_waits_for_its_decision_before_a_scan_of_its_own() {
        let (mut a, pose) = agent_on_a_field();
        // A scan already swept the 0.6 m square round (2.5, 1.0).
        a.scanned.push((
            99,
            ScanArea {
                x_m: 2.5,
                y_m: 1.0,
                half_size_m: 0.3,
            },
        ));
        let inside = raise_alarm(&mut a, 2.6);
        a.drain_events();
        a.start_next_pending(&pose, 10.0);
        assert_eq!(a.activity, Activity::Hold { alarm_id: inside });
        let events = a.drain_events();
        assert!(
            events.contains(&AgentEvent::AwaitingDecision { alarm_id: inside }),
            "{events:?}"
        );
        assert!(
            !events
                .iter()
                .any(|e| matches!(e, AgentEvent::ShapeScanStarted { .. })),
            "{events:?}"
        );
        // Decided in time: no scan; the robot goes on.
        a.decide(inside, Decision::Avoid).expect("decide");
        assert!(!matches!(a.activity, Activity::Scan(_)), "{:?}", a.activity);
        // Undecided past the wait: it gets its own scan.
        let late = raise_alarm(&mut a, 2.4);
        a.start_next_pending(&pose, 20.0);
        assert_eq!(a.activity, Activity::Hold { alarm_id: late });
        let joints = JointReadings::default();
        a.run_activity(20.0 + a.cfg.shape_reuse_wait_s - 1.0, &pose, &joints);
        assert_eq!(a.activity, Activity::Hold { alarm_id: late });
        a.run_activity(20.0 + a.cfg.shape_reuse_wait_s, &pose, &joints);
        assert!(
            matches!(a.activity, Activity::Scan(s) if s.alarm_id == late),
            "{:?}",
            a.activity
        );
        // Outside every scanned window: scanned straight away.
        let outside = raise_alarm(&mut a, 4.5);
        a.activity = Activity::Follow;
        a.start_next_pending(&pose, 60.0);
        assert!(
            matches!(a.activity, Activity::Scan(s) if s.alarm_id == outside),
            "{:?}",
            a.activity
        );
    }

    #[test]
    fn an_alarm_raised_inside_a_scan_names_that_scan_so_the_base_files_it_with_the_scanned_object()
    {
        let (mut a, pose) = agent_on_a_field();
        let first = raise_alarm(&mut a, 2.5);
        // Facing the alarm from 1.5 m: the square the base station reconstructs for
        // the scan runs from 2.05 to 3.25 m along x (0.3 m margin), 0.4-1.6 m in y.
        let mut scan = a.shape_scan_toward(first, 2.5, 1.0, &pose, 0.0, 5.0);
        a.set_activity(Activity::Scan(scan));
        assert_eq!(
            a.scan_holding(3.1, 1.0),
            None,
            "before its first sweep a scan has covered nothing"
        );
        scan.phase = ScanPhase::Sweeping {
            lo_seen: 0.0,
            hi_seen: 0.0,
        };
        a.set_activity(Activity::Scan(scan));
        // 0.6 m from the alarm, beyond the square round it whose detections are
        // dropped outright, but inside the scan's square: it names the scan.
        assert_eq!(a.scan_holding(3.1, 1.0), Some(first));
        assert_eq!(a.scan_holding(2.5, 0.5), Some(first));
        assert_eq!(a.scan_holding(3.4, 1.0), None);
        assert_eq!(a.scan_holding(2.5, 1.7), None);
        // Finished, only its densely swept window (2.35-2.95 m) still names it.
        a.report_scan(&scan);
        a.set_activity(Activity::Follow);
        assert_eq!(a.scan_holding(2.85, 1.1), Some(first));
        assert_eq!(a.scan_holding(3.1, 1.0), None);
        let events = a.drain_events();
        assert!(
            events.iter().any(
                |e| matches!(e, AgentEvent::ShapeScanDone { alarm_id, .. } if *alarm_id == first)
            ),
            "{events:?}"
        );
    }

    #[test]
    fn a_turn_toward_an_alarm_refused_before_any_sweep_falls_back_to_a_scan_along_the_heading() {
        let (mut a, pose) = agent_on_a_field();
        // An alarm 1.2 m ahead and 0.5 m to the left.
        let pose = Pose2 { y_m: 0.5, ..pose };
        let id = raise_alarm(&mut a, 2.2);
        let bearing = (0.5f64).atan2(1.2);
        let mut turned = a.shape_scan_toward(id, 2.2, 1.0, &pose, bearing, 5.0);
        turned.turned_from_rad = Some(0.0);
        turned.phase = ScanPhase::Turning;
        a.set_activity(Activity::Scan(turned));
        a.drain_events();
        a.on_refused(&pose, 6.0);
        let Activity::Scan(plain) = a.activity else {
            panic!("{:?}", a.activity);
        };
        assert_eq!(plain.turned_from_rad, None);
        assert!(plain.heading_rad.abs() < 1e-12, "{plain:?}");
        assert!(matches!(plain.phase, ScanPhase::Settle { .. }), "{plain:?}");
        // Nothing reported: there were no samples yet.
        assert!(
            !a.drain_events()
                .iter()
                .any(|e| matches!(e, AgentEvent::ShapeScanDone { .. })),
        );
    }

    #[test]
    fn an_avoid_before_the_first_sweep_cancels_the_scan() {
        let (mut a, pose) = agent_on_a_field();
        let early = raise_alarm(&mut a, 2.3);
        a.start_next_pending(&pose, 10.0);
        assert!(matches!(a.activity, Activity::Scan(s) if s.alarm_id == early));
        a.drain_events();
        a.decide(early, Decision::Avoid).expect("decide");
        assert!(!matches!(a.activity, Activity::Scan(_)), "{:?}", a.activity);
        assert!(
            a.drain_events()
                .contains(&AgentEvent::ShapeScanCancelled { alarm_id: early })
        );
        // Once sweeping, a decision lets the scan finish.
        let late = raise_alarm(&mut a, 4.3);
        a.activity = Activity::Follow;
        a.start_next_pending(&pose, 20.0);
        if let Activity::Scan(s) = &mut a.activity {
            s.phase = ScanPhase::Sweeping {
                lo_seen: 0.0,
                hi_seen: 0.0,
            };
        }
        a.decide(late, Decision::Avoid).expect("decide");
        assert!(matches!(a.activity, Activity::Scan(s) if s.alarm_id == late));
    }

    #[test]
    fn a_refused_move_backs_out_then_goes_on_and_stops_only_when_out_of_tries() {
        let (mut a, pose) = agent_on_a_field();
        // The body came 0.5 m along +x to where a move is refused.
        for k in 0..=10 {
            let p = [0.5 + 0.05 * f64::from(k), 1.0];
            push_spaced(&mut a.retreat, p, RETREAT_MAX_POINTS);
        }
        a.on_refused(&pose, 0.0);
        assert_eq!(a.activity, Activity::Backtrack);
        assert_eq!(a.mode(), Mode::Search);
        // It reverses at most `RETREAT_RUN_M` along the way it came, nearest first.
        let way: Vec<[f64; 2]> = a.backtrack.iter().copied().collect();
        assert!(
            !way.is_empty() && way.windows(2).all(|w| w[1][0] < w[0][0]),
            "{way:?}"
        );
        let last = way.last().copied().unwrap_or([f64::NAN; 2]);
        assert!(
            (pose.x_m - last[0] - RETREAT_RUN_M).abs() < 0.051,
            "{way:?}"
        );
        // The way back refused too: back to the plan, not a stop.
        a.on_refused(&pose, 0.0);
        assert_eq!(a.activity, Activity::Follow);
        assert_eq!(a.mode(), Mode::Search);
        // Out of tries on this leg (or with no way back left), and with no plan yet
        // no escape either (see the escape test below): it stops itself.
        a.retreats = RETREATS_PER_LEG;
        a.on_refused(&pose, 0.0);
        assert_eq!(a.mode(), Mode::SafeStop(SafeStopReason::WheelNearAlarm));
    }

    #[test]
    fn going_on_after_an_alarm_gives_the_leg_its_tries_again() {
        let (mut a, pose) = agent_on_a_field();
        let way = [[pose.x_m - 0.2, pose.y_m], [pose.x_m - 0.4, pose.y_m]];
        // Out of tries beside an earlier alarm; then another alarm's scan ends.
        a.retreats = RETREATS_PER_LEG;
        a.resume_after_alarms();
        a.backtrack = way.into_iter().collect();
        a.activity = Activity::Backtrack;
        a.on_refused(&pose, 0.0);
        assert_eq!(a.activity, Activity::Follow);
        assert_eq!(a.mode(), Mode::Search);
    }

    #[test]
    fn gap_lanes_sweep_only_their_band_and_their_connectors_run_head_up_facing_the_next_lane() {
        let (mut a, joints) = planned_agent();
        // After the plan's legs: a gap connector east from (1, 1) to (2, 1), then a
        // gap lane north from there whose head need only sweep 0.33 m to either side.
        let first_gap = {
            let plan = a.plan.as_mut().expect("plan");
            plan.legs
                .push(Leg::new(LegKind::Connector, [1.0, 1.0], [2.0, 1.0], 1.0));
            plan.legs.push(
                Leg::new(LegKind::Lane, [2.0, 1.0], [2.0, 2.0], 1.0).with_sweep_band(-0.33, 0.33),
            );
            plan.legs.len() - 2
        };
        a.gap_from = Some(first_gap);
        a.leg = first_gap;
        let at = |x_m: f64, y_m: f64, yaw_rad: f64| Pose2 { x_m, y_m, yaw_rad };
        // On the connector: head up, readings unused, faster than a plan's connector.
        let go = a.run_follow(&at(1.0, 1.0, 0.0), &joints);
        assert!(go.raise_head && !go.sensing, "{go:?}");
        assert!(go.v_mps > a.cfg.planner.connector_speed_mps + 0.1, "{go:?}");
        // At its end, facing east: it turns north in place, head still up, before
        // the lane begins.
        let turn = a.run_follow(&at(2.0, 1.0, 0.0), &joints);
        assert!(
            turn.v_mps == 0.0 && turn.omega_rad_s > 0.0 && turn.raise_head,
            "{turn:?}"
        );
        assert!(turn.turning && a.leg == first_gap);
        // Still turning a little short of the end (the turn moved the body): no
        // going back to driving the connector.
        let still = a.run_follow(&at(1.98, 1.0, 0.8), &joints);
        assert!(still.v_mps == 0.0 && still.omega_rad_s > 0.0, "{still:?}");
        // Facing the lane: the lane begins.
        a.run_follow(&at(1.99, 1.0, std::f64::consts::FRAC_PI_2), &joints);
        assert_eq!(a.leg, first_gap + 1);
        // On the lane (past where its start waits for the map): head down and
        // sensing, the sweep held to the band, and the base faster than with the
        // full arc.
        let lane = a.run_follow(&at(2.0, 1.6, std::f64::consts::FRAC_PI_2), &joints);
        let SweepIntent::Sweep { limits, .. } = lane.sweep else {
            panic!("{lane:?}")
        };
        let full = a.cfg.search_sweep_half_rad;
        assert!(
            limits.0 > -full + 0.3 && limits.1 < full - 0.3,
            "{limits:?}"
        );
        let g = a.geometry;
        let f = a.cfg.planner.coil_footprint_radius_m;
        for edge in [limits.0, limits.1] {
            let reach =
                swept_half_width_m(&g, edge, f) - super::super::planner::SWEPT_BAND_MARGIN_M;
            assert!(reach >= 0.33 - 1e-6, "{edge} reaches {reach}");
        }
        assert!(!lane.raise_head && lane.sensing, "{lane:?}");
        let plain = search_speeds(&g, &a.cfg, full, a.cfg.search_sweep_speed_rad_s).base_mps;
        assert!(lane.v_mps > 1.5 * plain, "{} vs {plain}", lane.v_mps);
    }

    #[test]
    fn a_leg_waits_at_its_start_while_the_sweep_meets_unmapped_ground_but_not_for_long() {
        let (mut a, joints) = planned_agent();
        let lane = {
            let plan = a.plan.as_mut().expect("plan");
            plan.legs
                .push(Leg::new(LegKind::Lane, [2.0, 1.0], [2.0, 3.0], 1.0));
            plan.legs.len() - 1
        };
        a.leg = lane;
        let north = std::f64::consts::FRAC_PI_2;
        let at = |y_m: f64| Pose2 {
            x_m: 2.0,
            y_m,
            yaw_rad: north,
        };
        // Nothing mapped yet: at the lane's start the base waits, sweeping and sensing.
        a.last_tick_s = Some(100.0);
        let wait = a.run_follow(&at(1.02), &joints);
        assert!(wait.v_mps == 0.0 && wait.sensing, "{wait:?}");
        assert!(matches!(wait.sweep, SweepIntent::Sweep { .. }), "{wait:?}");
        // Not for longer than `leg_start_hold_s`: then it goes on regardless.
        a.last_tick_s = Some(100.0 + a.cfg.leg_start_hold_s - 0.1);
        assert_eq!(a.run_follow(&at(1.02), &joints).v_mps, 0.0);
        a.last_tick_s = Some(100.0 + a.cfg.leg_start_hold_s + 0.1);
        let go = a.run_follow(&at(1.02), &joints);
        assert!(go.v_mps > 0.0, "{go:?}");
        // Further into a leg, or off its line, it never waits.
        let mut fresh = a.clone();
        fresh.leg_hold = None;
        assert!(fresh.run_follow(&at(1.7), &joints).v_mps > 0.0);
        let mut beside = a.clone();
        beside.leg_hold = None;
        let off = Pose2 {
            x_m: 2.15,
            ..at(1.02)
        };
        let b = beside.run_follow(&off, &joints);
        assert!(
            beside.leg_hold.is_none() && (b.v_mps > 0.0 || b.turning),
            "{b:?}"
        );
        // Nor with the wait turned off.
        let mut off_cfg = a.clone();
        off_cfg.leg_hold = None;
        off_cfg.cfg.leg_start_hold_s = 0.0;
        assert!(off_cfg.run_follow(&at(1.02), &joints).v_mps > 0.0);
    }

    #[test]
    fn the_laser_nods_over_its_own_range_during_a_shape_scan() {
        let (mut a, _) = agent_on_a_field();
        a.cfg.scan_tilt_min_rad = -1.3;
        a.cfg.scan_tilt_max_rad = -0.6;
        a.cfg.scan_tilt_period_s = 8.0;
        let pose = Pose2::default();
        let range = |a: &Agent, period: f64| {
            (0..=400).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), k| {
                let t = a.tilt_target(period * f64::from(k) / 400.0, &pose);
                (lo.min(t), hi.max(t))
            })
        };
        let (lo, hi) = range(&a, 3.0);
        assert!(
            (lo + 0.9).abs() < 1e-9 && (hi + 0.5).abs() < 1e-9,
            "search {lo} {hi}"
        );
        a.mode = Mode::ShapeScan;
        let (lo, hi) = range(&a, 8.0);
        assert!(
            (lo + 1.3).abs() < 1e-9 && (hi + 0.6).abs() < 1e-9,
            "scan {lo} {hi}"
        );
        // 1.5 s into its 8 s period the scan's nod has come 3/8 of the way up.
        assert!((a.tilt_target(1.5, &pose) - (-1.3 + 0.7 * 1.5 / 4.0)).abs() < 1e-9);
    }

    #[test]
    fn an_aimed_nod_lands_its_shallow_end_where_asked_on_the_mapped_ground() {
        let (mut a, _) = agent_on_a_field();
        a.mode = Mode::ShapeScan;
        a.cfg.scan_tilt_min_rad = -1.3;
        let pose = Pose2::default();
        let g = a.geometry;
        // Where the centre beam at `tilt` meets ground `z` above the body's plane.
        let lands = |tilt: f64, z: f64| {
            let (o, d) =
                demine_common::frames::laser_ray_in_body(&g, std::f64::consts::FRAC_PI_2, tilt);
            o.x + (z - o.z) / d.z * d.x - g.arm_base_x_m
        };
        a.cfg.scan_tilt_aim_m = Some(1.0);
        let flat = a.tilt_landing_at(&pose, 1.0, -1.3).expect("reachable");
        assert!((lands(flat, 0.0) - 1.0).abs() < 1e-6, "{flat}");
        assert!((-0.7..-0.5).contains(&flat), "{flat}");
        // Ground mapped 6 cm higher there: the nod rises to still reach 1 m.
        let ahead = g.arm_base_x_m + 1.0;
        a.map.fuse(ahead, 0.0, 0.06, 0.0001, 0.0);
        let raised = a.tilt_landing_at(&pose, 1.0, -1.3).expect("reachable");
        assert!(raised > flat + 0.02, "{raised} vs {flat}");
        assert!((lands(raised, 0.06) - 1.0).abs() < 1e-6);
        // The scan's nod tops out there; the search's is unchanged.
        let top = (0..=100)
            .map(|k| a.tilt_target(3.0 * f64::from(k) / 100.0, &pose))
            .fold(f64::NEG_INFINITY, f64::max);
        assert!((top - raised).abs() < 1e-9, "{top} vs {raised}");
        // Farther than any tilt can look: the fixed limit.
        assert_eq!(a.tilt_landing_at(&pose, 50.0, -1.3), None);
    }

    #[test]
    fn a_scan_that_may_not_turn_where_its_alarm_came_drives_on_and_turns_there() {
        let (mut a, pose) = agent_on_a_field();
        let (ax, ay) = (2.3, 1.7);
        let alarm = booked_alarm(&mut a, ax, ay);
        // Swept everywhere but a patch the right rear wheel would swing over as the
        // robot turns left toward the alarm where it stands.
        let hole = [pose.x_m - 0.14, pose.y_m - 0.35];
        let cov = a.coverage.as_mut().expect("coverage");
        for i in 0..120 {
            for j in 0..80 {
                let (x, y) = (0.025 + 0.05 * f64::from(i), 0.025 + 0.05 * f64::from(j));
                if (x - hole[0]).hypot(y - hole[1]) > 0.06 {
                    cov.mark_disk(x, y, 0.01);
                }
            }
        }
        let plain = a.shape_scan_toward(alarm.id, ax, ay, &pose, pose.yaw_rad, 0.0);
        let scan = a.plan_shape_scan(alarm.id, ax, ay, &pose, 0.0);
        assert_eq!(scan.phase, ScanPhase::Advancing, "{scan:?}");
        assert_eq!(scan.turned_from_rad, Some(pose.yaw_rad));
        let ahead = scan.origin[0] - pose.x_m;
        assert!(ahead > 0.05 && ahead < 0.65, "{ahead}");
        assert!((scan.origin[1] - pose.y_m).abs() < 1e-9);
        assert!(scan.steps_total < plain.steps_total);
        // It drives on along the lane with the head raised, then settles to turn.
        let joints = JointReadings::default();
        a.set_activity(Activity::Scan(scan));
        let go = a.run_scan(scan, 1.0, &pose, &joints);
        assert!(go.v_mps > 0.0 && go.raise_head, "{go:?}");
        let there = Pose2 {
            x_m: scan.origin[0],
            ..pose
        };
        let stop = a.run_scan(scan, 2.0, &there, &joints);
        assert_eq!(stop.v_mps, 0.0);
        assert!(
            matches!(a.activity, Activity::Scan(s) if matches!(s.phase, ScanPhase::Settle { .. })),
            "{:?}",
            a.activity
        );
        // The drive on refused halfway: a scan along the lane from where it stands.
        let halfway = Pose2 {
            x_m: pose.x_m + ahead / 2.0,
            ..pose
        };
        a.set_activity(Activity::Scan(scan));
        a.on_refused(&halfway, 3.0);
        match a.activity {
            Activity::Scan(s) => {
                assert_eq!(s.turned_from_rad, None);
                assert_eq!(s.origin, [halfway.x_m, halfway.y_m]);
            }
            other => panic!("{other:?}"),
        }
        // Once a wheel has rolled over the patch, the robot turns where it stands.
        if let Some(driven) = a.driven.as_mut() {
            driven.mark_disk(hole[0], hole[1], 0.1);
        }
        let scan = a.plan_shape_scan(alarm.id, ax, ay, &pose, 0.0);
        assert!(matches!(scan.phase, ScanPhase::Settle { .. }), "{scan:?}");
        assert_eq!(scan.origin, [pose.x_m, pose.y_m]);
        assert_eq!(scan.turned_from_rad, Some(pose.yaw_rad));
    }

    #[test]
    fn the_staging_area_round_the_start_is_clear_ground_but_not_after_a_restore() {
        // The demo's robots start 1.5 m outside their strips; C8's alarm came on the
        // approach, where no turn toward it was allowed: no wheel had rolled and no
        // head had swept behind the robot.
        let field = vec![[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]];
        let fix = |x_m: f64| PoseFix {
            t_s: 0.0,
            pose: Pose2 {
                x_m,
                y_m: -1.2,
                yaw_rad: std::f64::consts::FRAC_PI_2,
            },
            rtk_fixed: true,
        };
        let joints = JointReadings::default();
        let behind = [1.0, -1.9];
        let started = |clear_m: f64| {
            let mut a = Agent::new(
                AgentConfig {
                    staging_clear_m: clear_m,
                    ..AgentConfig::default()
                },
                RobotGeometry::default(),
            );
            a.start_mission(field.clone(), 0.0).expect("start");
            let _ = a.tick(0.0, &fix(1.0), &joints);
            a
        };
        assert!(!started(0.0).on_swept_ground(&behind));
        let a = started(1.2);
        assert!(a.on_swept_ground(&behind));
        assert!(!a.on_swept_ground(&[2.6, -1.2]), "1.6 m from the start");
        // A robot restored mid-mission has not just been set down, nor has one given
        // its next mission: where it stands is not taken for a staging area.
        let mut b = Agent::restore(a.cfg.clone(), a.geometry, a.snapshot());
        let _ = b.tick(0.1, &fix(4.0), &joints);
        assert!(!b.on_swept_ground(&[4.0, -1.9]));
        let mut c = started(1.2);
        c.abort();
        c.start_mission(field.clone(), 1.0)
            .expect("the next mission");
        let _ = c.tick(1.0, &fix(4.0), &joints);
        assert!(!c.on_swept_ground(&[4.0, -1.9]));
        // Nor where the staging area would reach into the field.
        let mut d = Agent::new(
            AgentConfig {
                staging_clear_m: 1.5,
                ..AgentConfig::default()
            },
            RobotGeometry::default(),
        );
        d.start_mission(field.clone(), 0.0).expect("start");
        let _ = d.tick(0.0, &fix(1.0), &joints);
        assert!(!d.on_swept_ground(&behind));
    }

    #[test]
    fn a_turned_scan_whose_way_back_is_refused_starts_nearer_its_window() {
        // Run 56's C6: the turn toward an alarm 0.75 m off the line was allowed, but
        // backing to the turned scan's start would put a wheel on ground no head had
        // swept, so the scan ran from beside and its far third lay past the arm.
        let (mut a, pose) = agent_on_a_field();
        let (ax, ay) = (1.9, 1.6);
        let alarm = booked_alarm(&mut a, ax, ay);
        let bearing = (ay - pose.y_m).atan2(ax - pose.x_m);
        let full = a.shape_scan_toward(alarm.id, ax, ay, &pose, bearing, 0.0);
        let back = full.pivot_start_m - a.geometry.arm_base_x_m;
        assert!(back < -0.1, "the full scan backs {back} m");
        // Swept everywhere but behind the line the rear wheels reach 2 cm short of
        // the full way back (in the turned heading's frame).
        let (s, c) = bearing.sin_cos();
        let along = |x: f64, y: f64| (x - pose.x_m) * c + (y - pose.y_m) * s;
        let at_start = Pose2 {
            x_m: pose.x_m + back * c,
            y_m: pose.y_m + back * s,
            yaw_rad: bearing,
        };
        let rear = crate::core::safety::wheel_points(&a.geometry, &at_start)
            .iter()
            .map(|w| along(w[0], w[1]))
            .fold(f64::INFINITY, f64::min);
        let edge = rear + 0.02;
        let cov = a.coverage.as_mut().expect("coverage");
        for i in 0..120 {
            for j in 0..80 {
                let (x, y) = (0.025 + 0.05 * f64::from(i), 0.025 + 0.05 * f64::from(j));
                if along(x, y) > edge + 0.03 {
                    cov.mark_disk(x, y, 0.01);
                }
            }
        }
        assert!(!a.may_turn_and_back(&pose, bearing, back));
        let plain = a.shape_scan_toward(alarm.id, ax, ay, &pose, pose.yaw_rad, 0.0);
        let scan = a.plan_shape_scan(alarm.id, ax, ay, &pose, 0.0);
        assert_eq!(scan.turned_from_rad, Some(pose.yaw_rad), "{scan:?}");
        assert_eq!(scan.origin, [pose.x_m, pose.y_m]);
        let cut = scan.pivot_start_m - full.pivot_start_m;
        assert!(cut > 0.05 && cut <= 0.3 + 1e-9, "{cut}");
        assert!(scan.steps_total < full.steps_total && scan.steps_total < plain.steps_total);
        assert!(a.may_turn_and_back(&pose, bearing, scan.pivot_start_m - a.geometry.arm_base_x_m));
        // Not allowed to start nearer: no turn from here.
        a.cfg.shape_start_cut_max_m = 0.0;
        let scan = a.plan_shape_scan(alarm.id, ax, ay, &pose, 0.0);
        assert!(
            scan.turned_from_rad.is_none() || scan.origin != [pose.x_m, pose.y_m],
            "{scan:?}"
        );
    }

    #[test]
    fn a_refused_way_back_after_an_alarm_goes_on_with_the_plan_until_out_of_tries() {
        let (mut a, pose) = agent_on_a_field();
        let way = [[pose.x_m - 0.2, pose.y_m], [pose.x_m - 0.4, pose.y_m]];
        a.backtrack = way.into_iter().collect();
        a.activity = Activity::Backtrack;
        a.on_refused(&pose, 0.0);
        assert_eq!(a.activity, Activity::Follow);
        assert_eq!(a.mode(), Mode::Search);
        assert!(a.backtrack.is_empty());
        // Refused on every try of this leg, and no plan to escape onto: it stops
        // itself and waits.
        a.backtrack = way.into_iter().collect();
        a.activity = Activity::Backtrack;
        a.retreats = RETREATS_PER_LEG;
        a.on_refused(&pose, 0.0);
        assert_eq!(a.mode(), Mode::SafeStop(SafeStopReason::WheelNearAlarm));
    }

    #[test]
    fn out_of_ways_back_it_escapes_gives_up_an_undrivable_leg_or_stops_hemmed_in() {
        let (mut a, pose) = agent_on_a_field();
        // The first tick plans; the ground round the robot has been swept.
        let fix = PoseFix {
            t_s: 0.0,
            pose,
            rtk_fixed: true,
        };
        a.tick(0.0, &fix, &JointReadings::default());
        if let Some(cov) = a.coverage.as_mut() {
            cov.mark_disk(pose.x_m, pose.y_m, 1.0);
        }
        a.activity = Activity::Follow;
        a.retreats = RETREATS_PER_LEG;
        a.on_refused(&pose, 10.0);
        let Activity::Escape { until_s, .. } = a.activity else {
            panic!("no escape: {}", a.describe());
        };
        assert!(until_s > 10.0, "{until_s}");
        assert_eq!(a.mode(), Mode::Search);
        assert_eq!(a.metrics().escapes, 1);
        // An escape runs its time, then the leg is followed again.
        a.tick(until_s + 0.01, &fix, &JointReadings::default());
        assert_eq!(a.activity, Activity::Follow);
        // Escapes on this leg used up, but a later leg goes on from here: this leg
        // is given up for it (its ground left to the gap lanes), and the robot goes
        // on with a new leg's escapes.
        a.retreats = RETREATS_PER_LEG;
        a.escapes = ESCAPES_PER_LEG;
        let (leg, legs) = (a.leg, a.plan.as_ref().map_or(0, |p| p.legs.len()));
        assert!(legs > leg + SKIP_LEGS_MAX + 1, "{legs} legs");
        a.on_refused(&pose, 20.0);
        assert_eq!(a.mode(), Mode::Search);
        assert!(a.leg > leg && a.leg <= leg + SKIP_LEGS_MAX, "leg {}", a.leg);
        assert_eq!(a.metrics().legs_skipped, (a.leg - leg) as u64);
        assert!(a.escapes <= 1, "{}", a.escapes);
        // Hemmed in on every side, no later leg within reach either: the robot stops
        // itself and waits.
        let ring: Vec<[f64; 2]> = (0..72)
            .map(|k| {
                let b = f64::from(k) * 5f64.to_radians();
                [pose.x_m + 0.62 * b.cos(), pose.y_m + 0.62 * b.sin()]
            })
            .collect();
        a.set_foreign_hazards(&ring);
        a.retreats = RETREATS_PER_LEG;
        a.escapes = ESCAPES_PER_LEG;
        let leg = a.leg;
        a.on_refused(&pose, 30.0);
        assert_eq!(a.mode(), Mode::SafeStop(SafeStopReason::WheelNearAlarm));
        assert_eq!(a.leg, leg);
        // A new leg has its escapes again.
        a.restart_trail();
        assert_eq!(a.escapes, 0);
    }

    #[test]
    fn a_second_field_keeps_the_first_fields_hazards_and_adds_up_its_totals() {
        let (mut a, _) = agent_on_a_field();
        let avoided = raise_alarm(&mut a, 2.5);
        a.decide(avoided, Decision::Avoid).expect("decide");
        let open = raise_alarm(&mut a, 4.5);
        a.pending.clear();
        a.metrics.time_search_s = 100.0;
        a.set_mode(Mode::Complete);
        // The next field, east of the first, with a hazard another robot found.
        let next = vec![[6.0, 0.0], [12.0, 0.0], [12.0, 4.0], [6.0, 4.0]];
        a.start_mission(next, 500.0).expect("second field");
        a.set_foreign_hazards(&[[8.0, 2.0], [2.5, 1.0]]);
        assert_eq!(a.mode(), Mode::Search);
        let hazards = a.wheel_hazards();
        for h in [[2.5, 1.0], [4.5, 1.0], [8.0, 2.0]] {
            assert!(hazards.contains(&h), "{h:?} missing from {hazards:?}");
        }
        // The other robot's report of this robot's own alarm is not a second hazard.
        assert_eq!(hazards.len(), 3, "{hazards:?}");
        assert!(a.alarms().iter().any(|x| x.id == avoided));
        assert!(a.alarms().iter().any(|x| x.id == open));
        let zones: Vec<(u64, f64)> = a.keep_outs.iter().map(|k| (k.alarm_id, k.x_m)).collect();
        assert!(zones.contains(&(avoided, 2.5)), "{zones:?}");
        assert!(zones.contains(&(FOREIGN_ALARM_ID, 8.0)), "{zones:?}");
        // A new set of hazards replaces the last.
        a.set_foreign_hazards(&[[9.0, 3.0]]);
        assert_eq!(a.foreign_hazards(), vec![[9.0, 3.0]]);
        let m = a.metrics();
        assert_eq!(m.time_search_s, 100.0);
        assert!((m.field_area_m2 - 48.0).abs() < 1e-6, "{}", m.field_area_m2);
        assert!(m.coverage_fraction <= 0.5 + 1e-9, "{}", m.coverage_fraction);
    }

    #[test]
    fn mission_commands_and_errors() {
        let mut a = agent();
        assert_eq!(a.mode(), Mode::Idle);
        assert!(matches!(
            a.start_mission(vec![[0.0, 0.0], [1.0, 0.0]], 0.0),
            Err(MissionError::Field(PlanError::TooFewCorners(2)))
        ));
        assert!(matches!(
            a.start_mission(vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], 0.0),
            Err(MissionError::Field(PlanError::TooSmall { .. }))
        ));
        let field = vec![[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]];
        a.start_mission(field.clone(), 0.0).expect("start");
        assert_eq!(a.mode(), Mode::Search);
        assert!(matches!(
            a.start_mission(field, 0.0),
            Err(MissionError::AlreadyRunning(Mode::Search))
        ));
        a.pause();
        assert_eq!(a.mode(), Mode::Paused);
        a.resume();
        assert_eq!(a.mode(), Mode::Search);
        assert_eq!(
            a.decide(7, Decision::Avoid),
            Err(MissionError::UnknownAlarm(7))
        );
        a.abort();
        assert_eq!(a.mode(), Mode::Aborted);
        let events = a.drain_events();
        assert!(events.contains(&AgentEvent::ModeChanged { mode: Mode::Paused }));
        assert!(events.contains(&AgentEvent::ModeChanged {
            mode: Mode::Aborted
        }));
    }

    #[test]
    fn a_scans_area_lies_ahead_of_its_alarm_in_the_scans_heading() {
        let a = agent();
        let cfg = AgentConfig::default();
        // Heading north from (1, 2); the alarm 1.0 m ahead and 0.5 m to the left (west).
        let mut scan = ShapeScan {
            alarm_id: 1,
            origin: [1.0, 2.0],
            heading_rad: std::f64::consts::FRAC_PI_2,
            alarm_along_m: 1.0,
            alarm_cross_m: 0.5,
            pivot_start_m: 0.0,
            pivot_end_m: 1.0,
            steps_total: 10,
            steps_done: 10,
            steps_extra: 0,
            steps_cut: 0,
            quiet_run: 0,
            sweep_peak: 0.0,
            scan_peak: 0.0,
            base0: [f64::NAN; 3],
            phase: ScanPhase::Settle { until_s: 0.0 },
            turned_from_rad: None,
        };
        let half = cfg.shape_window_m / 2.0;
        let ahead = half - cfg.shape_window_behind_m;
        let area = a.scan_area(&scan);
        // The alarm at (0.5, 3.0); the window's centre `ahead` past it, northward.
        assert!((area.x_m - 0.5).abs() < 1e-9, "{area:?}");
        assert!((area.y_m - (3.0 + ahead)).abs() < 1e-9, "{area:?}");
        assert!((area.half_size_m - (half + SCAN_AREA_MARGIN_M)).abs() < 1e-9);
        assert!(area.contains(0.5, 3.0) && !area.contains(0.5, 3.0 - half - 1.0));
        // Ten steps past the window stretch the square along the heading.
        scan.steps_extra = 10;
        let longer = a.scan_area(&scan);
        let extra = 10.0 * cfg.shape_step_m;
        assert!(
            (longer.y_m - area.y_m - extra / 2.0).abs() < 1e-9,
            "{longer:?}"
        );
        assert!((longer.half_size_m - area.half_size_m - extra / 2.0).abs() < 1e-9);
        // At 45 degrees the square holds the turned window's corners.
        scan.steps_extra = 0;
        scan.heading_rad = std::f64::consts::FRAC_PI_4;
        let turned = a.scan_area(&scan);
        assert!(turned.half_size_m > area.half_size_m + 0.1, "{turned:?}");
    }

    #[test]
    fn lost_profile_raises_the_head_and_never_sinks() {
        let mut a = agent();
        let field = vec![[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]];
        a.start_mission(field, 0.0).expect("start");
        let fix = PoseFix {
            t_s: 0.0,
            pose: Pose2 {
                x_m: 0.8,
                y_m: 0.8,
                yaw_rad: 0.0,
            },
            rtk_fixed: true,
        };
        let joints = JointReadings {
            sweep_rad: 0.0,
            lift_rad: 0.0,
            tilt_rad: -0.7,
        };
        // No laser at all: the lift target goes to the safe (top) position.
        let act = a.tick(0.01, &fix, &joints);
        assert!(
            act.lift_target_rad >= joints.lift_rad,
            "sank without a profile"
        );
        assert!((act.lift_target_rad - RobotGeometry::default().lift_max_rad).abs() < 1e-9);
    }
}
