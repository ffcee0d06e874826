//! The robot agent's pure cores: plain structs and functions over plain data,
//! with no I/O, threads or clocks (time comes in as `t_s` / `dt_s`).
//!
//! - [`sensors`]: the input types (laser scans, detector readings, joints, pose fixes);
//! - [`heightmap`]: the rolling field-frame elevation map (Kalman + Mahalanobis gate);
//! - [`profile`]: the paper's eqs. 4-6, from laser points to the lift per sweep angle;
//! - [`arm`]: trapezoidal sweep and PI lift control laws;
//! - [`planner`]: perimeter + boustrophedon coverage, detours, pure pursuit;
//! - [`gaps`]: extra lanes over the holes left after the last lane;
//! - [`safety`]: the hard wheel-to-alarm check on every commanded motion;
//! - [`escape`]: a short motion out of a corner where the check refuses every move;
//! - [`alarm`]: baselines, the channel-3 statistic, hysteresis, merging;
//! - [`metrics`]: coverage on a 5 cm grid, head height, time per mode;
//! - [`mission`]: the [`Agent`] state machine that ties them together.
//!
//! ```
//! use demine_common::geometry::{Pose2, RobotGeometry};
//! use demine_robot::core::{Agent, AgentConfig, JointReadings, Mode, PoseFix};
//!
//! let mut agent = Agent::new(AgentConfig::default(), RobotGeometry::default());
//! agent.start_mission(vec![[0.0, 0.0], [8.0, 0.0], [8.0, 5.0], [0.0, 5.0]], 0.0).expect("valid field");
//! let fix = PoseFix { t_s: 0.0, pose: Pose2 { x_m: 0.7, y_m: 0.7, yaw_rad: 0.0 }, rtk_fixed: true };
//! let act = agent.tick(0.01, &fix, &JointReadings::default());
//! assert_eq!(agent.mode(), Mode::Search);
//! assert!(act.v_mps.abs() <= 1.0);
//! ```

pub mod alarm;
pub mod arm;
pub mod escape;
pub mod gaps;
pub mod heightmap;
pub mod metrics;
pub mod mission;
pub mod planner;
pub mod profile;
pub mod safety;
pub mod sensors;

pub use alarm::{Alarm, Decision};
pub use metrics::MissionMetrics;
pub use mission::{
    Actuation, Agent, AgentConfig, AgentEvent, LocatedSample, MissionError, Mode, SafeStopReason,
    ScanArea,
};
pub use sensors::{DetectorReading, JointReadings, LaserScan, PoseFix};
