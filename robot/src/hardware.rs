//! The hardware boundary of the robot agent: one trait every backend
//! implements, and the simulator backend (the default).
//!
//! The agent's loop only talks to [`Hardware`]: it advances the backend's
//! clock by a tick, reads what the sensors produced, and sends actuation. The
//! simulator steps its physics on that injected clock, so a mission runs as
//! fast as the CPU allows; a real backend ([`Hardware::real_time`]) lives on
//! wall time instead, and the runtime waits for each tick's wall time before
//! polling it. The real Husky backend is `crate::husky`.

use std::collections::BTreeMap;
use std::future::Future;

use demine_common::geometry::Pose2;

use crate::core::Actuation;
use crate::core::sensors::{DetectorReading, JointReadings, LaserScan, PoseFix};

/// Everything the sensors produced since the last poll.
#[derive(Debug, Default, Clone)]
pub struct SensorFrame {
    pub t_s: f64,
    pub laser: Vec<LaserScan>,
    pub detector: Vec<DetectorReading>,
    pub pose: PoseFix,
    pub joints: JointReadings,
    /// Base forward speed from odometry (m/s).
    pub speed_mps: f64,
    /// Reason the hardware wants the robot stopped (stale sensor, e-stop, lost fix).
    pub stop_reason: Option<String>,
}

/// What only a simulator knows: used for reports and safety audits, never by
/// the agent's decisions.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    pub pose: Pose2,
    /// Coil centres (x, y, height above ground).
    pub coils: [(f64, f64, f64); 3],
    pub head_contacts: u64,
}

/// A robot: base, arm, laser on its tilt unit, detector and GNSS.
pub trait Hardware: Send {
    /// Current hardware time (s).
    fn now_s(&self) -> f64;
    /// Lets `dt_s` of hardware time pass (the simulator steps its physics).
    fn advance(&mut self, dt_s: f64);
    /// Sensor data since the last poll.
    fn poll(&mut self) -> SensorFrame;
    /// Applies the agent's commands.
    fn actuate(&mut self, a: &Actuation);
    /// Head-ground contacts the hardware detected (a real head: from current spikes).
    fn head_contacts(&self) -> u64;
    /// Ground truth, when the backend is a simulator.
    fn truth(&self) -> Option<GroundTruth> {
        None
    }
    /// True when time passes by itself (real hardware): the runtime then waits
    /// for wall time between ticks and `advance` only marks the tick.
    fn real_time(&self) -> bool {
        false
    }
    /// Link health counters (messages received, malformed and skipped, ...),
    /// reported in the run's outcome.
    fn counters(&self) -> BTreeMap<String, u64> {
        BTreeMap::new()
    }
    /// The agent is stopping: command the robot still (base stopped, sweep
    /// stopped, head raised) and resolve once those commands have left.
    fn halt(&mut self) -> impl Future<Output = ()> + Send {
        async {}
    }
}

/// Why the simulator backend could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimSetupError {
    #[error("simulator: {0}")]
    Sim(#[from] demine_sim::SimError),
    #[error(transparent)]
    Spool(#[from] crate::spool::SpoolError),
}

/// The simulator as a [`Hardware`] backend.
pub struct SimBackend {
    sim: demine_sim::Simulator,
    /// Added to the simulator's clock: a resumed run goes on from its saved time.
    t_offset_s: f64,
}

impl SimBackend {
    pub fn new(sim: demine_sim::Simulator) -> Self {
        Self {
            sim,
            t_offset_s: 0.0,
        }
    }

    /// A simulator that continues a run from hardware time `t_s` (a robot
    /// restarted on its spool: its world's clock does not go back).
    pub fn resumed(sim: demine_sim::Simulator, t_s: f64) -> Self {
        Self {
            sim,
            t_offset_s: if t_s.is_finite() { t_s.max(0.0) } else { 0.0 },
        }
    }

    /// The simulator of a config's `[sim]` scenario. When `spool_dir` holds an
    /// unfinished mission of this robot, the simulated robot starts where that
    /// mission left it, at its hardware time (the world does not reset with
    /// the agent's process).
    pub fn from_config(cfg: &crate::config::RobotConfig) -> Result<Self, SimSetupError> {
        let mut scenario = demine_sim::load_scenario(&cfg.sim.scenario)?;
        let saved = match &cfg.spool_dir {
            Some(dir) => crate::spool::read_mission(dir)?
                .filter(|m| m.robot_id == cfg.robot_id && m.agent.unfinished()),
            None => None,
        };
        if let Some(m) = &saved {
            scenario.robot_start = m.pose;
        }
        let sim = demine_sim::Simulator::new(&scenario, cfg.sim.seed)?;
        Ok(match saved {
            Some(m) => Self::resumed(sim, m.hw_t_s),
            None => Self::new(sim),
        })
    }

    pub fn sim(&self) -> &demine_sim::Simulator {
        &self.sim
    }
}

impl Hardware for SimBackend {
    fn now_s(&self) -> f64 {
        self.sim.time_s() + self.t_offset_s
    }

    fn advance(&mut self, dt_s: f64) {
        self.sim.step(dt_s);
    }

    fn poll(&mut self) -> SensorFrame {
        let off = self.t_offset_s;
        let t_s = self.sim.time_s() + off;
        let laser = self
            .sim
            .drain_laser()
            .into_iter()
            .map(|s| LaserScan {
                t_s: s.t_s + off,
                tilt_rad: s.tilt_rad,
                angle_min_rad: s.angle_min_rad,
                angle_increment_rad: s.angle_increment_rad,
                ranges_m: s.ranges_m,
            })
            .collect();
        let detector = self
            .sim
            .drain_detector()
            .into_iter()
            .map(|r| DetectorReading {
                t_s: r.t_s + off,
                coil: r.coil,
                counts: r.counts,
            })
            .collect();
        let g = self.sim.gnss();
        let j = self.sim.joints();
        SensorFrame {
            t_s,
            laser,
            detector,
            pose: PoseFix {
                t_s: g.t_s + off,
                pose: Pose2 {
                    x_m: g.x_m,
                    y_m: g.y_m,
                    yaw_rad: g.heading_rad,
                },
                rtk_fixed: g.rtk_fixed,
            },
            joints: JointReadings {
                sweep_rad: j.sweep_rad,
                lift_rad: j.lift_rad,
                tilt_rad: j.tilt_rad,
            },
            speed_mps: self.sim.odom().v_mps,
            stop_reason: None,
        }
    }

    fn actuate(&mut self, a: &Actuation) {
        self.sim.set_base_command(a.v_mps, a.omega_rad_s);
        self.sim.set_sweep_velocity(a.sweep_vel_rad_s);
        self.sim.set_lift_target(a.lift_target_rad);
        self.sim.set_tilt_target(a.tilt_target_rad);
    }

    fn head_contacts(&self) -> u64 {
        self.sim.truth().head_contacts
    }

    fn truth(&self) -> Option<GroundTruth> {
        let t = self.sim.truth();
        Some(GroundTruth {
            pose: t.pose,
            coils: t.coils,
            head_contacts: t.head_contacts,
        })
    }
}
