//! The simulator: the robot base, arm, laser tilt unit and sensors moving over a
//! scenario's world, advanced only by `step(dt)`. Deterministic for a seed
//! (ChaCha8); no wall clock.
//!
//! Simplifications: the body stays level (its height is the mean ground height
//! under the four wheels; pitch and roll are ignored); the GNSS antenna sits at
//! the body origin; a scan of the laser is taken at one instant.

use demine_common::geometry::{Pose2, RobotGeometry};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::detector::{DetectorElectronics, DetectorPhysics, DetectorReading, SAMPLE_RATE_HZ};
use crate::error::SimError;
use crate::laser::{self, LaserScan};
use crate::noise::gauss;
use crate::scenario::{Scenario, Surface};
use crate::targets::TargetBody;
use crate::terrain::Terrain;

/// Longest internal physics substep (s).
pub const MAX_SUBSTEP_S: f64 = 0.01;
/// Husky controller: a base command older than this is treated as zero (s).
pub const DEFAULT_CMD_TIMEOUT_S: f64 = 0.25;
/// Angular acceleration limit of the base (rad/s^2).
pub const BASE_MAX_YAW_ACCEL_RAD_S2: f64 = 2.0;
/// Height of the coil plane above the bottom of the head housing (m).
pub const COIL_ABOVE_HEAD_BOTTOM_M: f64 = 0.015;
/// Proportional gain of the lift actuator's position loop (1/s).
pub const LIFT_GAIN_PER_S: f64 = 8.0;
/// Proportional gain of the tilt servo (1/s).
pub const TILT_GAIN_PER_S: f64 = 12.0;
/// Readings kept when nobody drains them.
pub const DETECTOR_BUFFER: usize = 9_000;
pub const LASER_BUFFER: usize = 64;

/// Latest GNSS fix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GnssFix {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    pub rtk_fixed: bool,
}

/// Joint encoder readings, quantised.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointReadings {
    pub sweep_rad: f64,
    pub lift_rad: f64,
    pub tilt_rad: f64,
}

/// Wheel odometry (does not see slip).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Odom {
    pub v_mps: f64,
    pub omega_rad_s: f64,
}

/// Ground truth for tests and scoring.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    pub pose: Pose2,
    /// Coil centres (x, y in the field frame, height of the coil plane above the hard ground below it).
    pub coils: [(f64, f64, f64); 3],
    /// Number of times the head came into contact with the ground or a stone.
    pub head_contacts: u64,
    /// Whether the head touches now.
    pub head_in_contact: bool,
    /// True joint angles.
    pub sweep_rad: f64,
    pub lift_rad: f64,
    pub tilt_rad: f64,
}

#[derive(Debug, Clone, Copy)]
struct Base {
    pose: Pose2,
    z_m: f64,
    v_wheel: f64,
    w_wheel: f64,
    cmd_v: f64,
    cmd_w: f64,
    cmd_age_s: f64,
    slip_long: f64,
    slip_yaw: f64,
    lateral: f64,
}

#[derive(Debug, Clone, Copy)]
struct Arm {
    sweep: f64,
    sweep_rate: f64,
    sweep_cmd: f64,
    actuator: f64,
    lift: f64,
    lift_target: f64,
    tilt: f64,
    tilt_target: f64,
    in_contact: bool,
    contacts: u64,
}

/// The simulated robot in its world.
#[derive(Debug, Clone)]
pub struct Simulator {
    scenario: Scenario,
    geometry: RobotGeometry,
    terrain: Terrain,
    physics: DetectorPhysics,
    electronics: DetectorElectronics,
    rng: ChaCha8Rng,
    time_s: f64,
    base: Base,
    arm: Arm,
    cmd_timeout_s: Option<f64>,
    laser_enabled: bool,
    detector_enabled: bool,
    det_k: u64,
    laser_k: u64,
    gnss_k: u64,
    gnss: GnssFix,
    rtk_outage_until_s: f64,
    detector_out: Vec<DetectorReading>,
    laser_out: Vec<LaserScan>,
    odom_noise: (f64, f64),
}

impl Simulator {
    /// Builds the world of `scenario`; `seed` drives noise, slip and dropouts.
    pub fn new(scenario: &Scenario, seed: u64) -> Result<Self, SimError> {
        Self::with_geometry(scenario, seed, RobotGeometry::default())
    }

    /// As `new`, with a non-default robot geometry.
    pub fn with_geometry(
        scenario: &Scenario,
        seed: u64,
        geometry: RobotGeometry,
    ) -> Result<Self, SimError> {
        scenario.validate()?;
        let terrain = Terrain::generate(&scenario.terrain, &scenario.field);
        let bodies: Vec<TargetBody> = scenario
            .targets
            .iter()
            .map(|t| TargetBody::build(t, &terrain))
            .collect();
        let physics = DetectorPhysics::new(&bodies, &scenario.soil);
        let s = &scenario.sensors;
        let electronics = DetectorElectronics::new(s.detector_noise_scale, s.detector_drift_scale);
        let (slip_long, slip_yaw) = slip_means(scenario.terrain.surface);
        let lift0 = geometry
            .lift_for_height(0.10)
            .clamp(geometry.lift_min_rad, geometry.lift_max_rad);
        let pose = scenario.robot_start;
        let mut sim = Self {
            scenario: scenario.clone(),
            geometry,
            terrain,
            physics,
            electronics,
            rng: ChaCha8Rng::seed_from_u64(seed),
            time_s: 0.0,
            base: Base {
                pose,
                z_m: 0.0,
                v_wheel: 0.0,
                w_wheel: 0.0,
                cmd_v: 0.0,
                cmd_w: 0.0,
                cmd_age_s: 0.0,
                slip_long,
                slip_yaw,
                lateral: 0.0,
            },
            arm: Arm {
                sweep: 0.0,
                sweep_rate: 0.0,
                sweep_cmd: 0.0,
                actuator: lift0,
                lift: lift0,
                lift_target: lift0,
                tilt: -0.6,
                tilt_target: -0.6,
                in_contact: false,
                contacts: 0,
            },
            cmd_timeout_s: Some(DEFAULT_CMD_TIMEOUT_S),
            laser_enabled: true,
            detector_enabled: true,
            det_k: 0,
            laser_k: 0,
            gnss_k: 0,
            gnss: GnssFix {
                t_s: 0.0,
                x_m: pose.x_m,
                y_m: pose.y_m,
                heading_rad: pose.yaw_rad,
                rtk_fixed: true,
            },
            rtk_outage_until_s: 0.0,
            detector_out: Vec::new(),
            laser_out: Vec::new(),
            odom_noise: (0.0, 0.0),
        };
        sim.base.z_m = sim.base_height(&pose);
        sim.update_contact();
        sim.sample_gnss();
        sim.gnss_k = 1;
        Ok(sim)
    }

    /// The scenario this world was built from.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The robot geometry in use.
    pub fn geometry(&self) -> &RobotGeometry {
        &self.geometry
    }

    /// The generated terrain.
    pub fn terrain(&self) -> &Terrain {
        &self.terrain
    }

    /// Simulated time since start (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Sets the base command (clamped to the Husky's limits). Like the Husky's
    /// controller, the command lapses after `DEFAULT_CMD_TIMEOUT_S` unless repeated.
    pub fn set_base_command(&mut self, v_mps: f64, omega_rad_s: f64) {
        let g = &self.geometry;
        let mut v = finite_or_zero(v_mps).clamp(-g.max_speed_mps, g.max_speed_mps);
        let mut w = finite_or_zero(omega_rad_s).clamp(-g.max_yaw_rate_rad_s, g.max_yaw_rate_rad_s);
        // Skid steer: no wheel may exceed the top speed.
        let wheel = v.abs() + w.abs() * g.track_width_m / 2.0;
        if wheel > g.max_speed_mps {
            let k = g.max_speed_mps / wheel;
            v *= k;
            w *= k;
        }
        self.base.cmd_v = v;
        self.base.cmd_w = w;
        self.base.cmd_age_s = 0.0;
    }

    /// Changes (or with `None` disables) the base command timeout.
    pub fn set_cmd_timeout(&mut self, timeout_s: Option<f64>) {
        self.cmd_timeout_s = timeout_s;
    }

    /// Sweep joint velocity command (rad/s), clamped to the joint's speed limit.
    pub fn set_sweep_velocity(&mut self, rad_s: f64) {
        let m = self.geometry.sweep_max_speed_rad_s;
        self.arm.sweep_cmd = finite_or_zero(rad_s).clamp(-m, m);
    }

    /// Lift joint position target (rad), clamped to the joint limits.
    pub fn set_lift_target(&mut self, rad: f64) {
        let g = &self.geometry;
        self.arm.lift_target =
            finite_or(rad, self.arm.lift_target).clamp(g.lift_min_rad, g.lift_max_rad);
    }

    /// Laser tilt target (rad), clamped to the tilt unit's limits.
    pub fn set_tilt_target(&mut self, rad: f64) {
        self.arm.tilt_target =
            finite_or(rad, self.arm.tilt_target).clamp(laser::TILT_MIN_RAD, laser::TILT_MAX_RAD);
    }

    /// Turns laser scanning on or off (off saves time when nobody needs it).
    pub fn set_laser_enabled(&mut self, on: bool) {
        self.laser_enabled = on;
    }

    /// Turns detector sampling on or off.
    pub fn set_detector_enabled(&mut self, on: bool) {
        self.detector_enabled = on;
    }

    /// Advances the world by `dt_s` (ignored unless positive and finite), in
    /// substeps of at most `MAX_SUBSTEP_S` that end exactly on sensor instants.
    pub fn step(&mut self, dt_s: f64) {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return;
        }
        let t_end = self.time_s + dt_s;
        let gnss_rate = self.scenario.sensors.gnss_rate_hz;
        while self.time_s < t_end - 1e-12 {
            let next_det = self.det_k as f64 / SAMPLE_RATE_HZ;
            let next_laser = self.laser_k as f64 / laser::SCAN_RATE_HZ;
            let next_gnss = self.gnss_k as f64 / gnss_rate;
            let t_next = t_end
                .min(self.time_s + MAX_SUBSTEP_S)
                .min(next_det.max(self.time_s))
                .min(next_laser.max(self.time_s))
                .min(next_gnss.max(self.time_s));
            let h = t_next - self.time_s;
            if h > 0.0 {
                self.physics_step(h);
            }
            self.time_s = t_next;
            if self.time_s >= next_det - 1e-9 {
                if self.detector_enabled {
                    self.sample_detector();
                }
                self.det_k += 1;
            }
            if self.time_s >= next_laser - 1e-9 {
                if self.laser_enabled {
                    self.sample_laser();
                }
                self.laser_k += 1;
            }
            if self.time_s >= next_gnss - 1e-9 {
                self.sample_gnss();
                self.gnss_k += 1;
            }
        }
    }

    /// Detector readings since the last drain, oldest first.
    pub fn drain_detector(&mut self) -> Vec<DetectorReading> {
        std::mem::take(&mut self.detector_out)
    }

    /// Laser scans since the last drain, oldest first.
    pub fn drain_laser(&mut self) -> Vec<LaserScan> {
        std::mem::take(&mut self.laser_out)
    }

    /// Latest GNSS fix (sample-and-hold at the GNSS rate).
    pub fn gnss(&self) -> GnssFix {
        self.gnss
    }

    /// Joint encoder readings.
    pub fn joints(&self) -> JointReadings {
        let g = &self.geometry;
        JointReadings {
            sweep_rad: quantise(self.arm.sweep, g.sweep_encoder_counts),
            lift_rad: quantise(self.arm.lift, g.lift_encoder_counts),
            tilt_rad: quantise(self.arm.tilt, laser::TILT_ENCODER_COUNTS),
        }
    }

    /// Wheel odometry.
    pub fn odom(&self) -> Odom {
        Odom {
            v_mps: self.base.v_wheel * (1.0 + self.odom_noise.0),
            omega_rad_s: self.base.w_wheel * (1.0 + self.odom_noise.1),
        }
    }

    /// Ground truth.
    pub fn truth(&self) -> Truth {
        let mut coils = [(0.0, 0.0, 0.0); 3];
        for (k, c) in coils.iter_mut().enumerate() {
            let p = self.coil_position(k as u8);
            *c = (p[0], p[1], p[2] - self.terrain.ground_height(p[0], p[1]));
        }
        Truth {
            pose: self.base.pose,
            coils,
            head_contacts: self.arm.contacts,
            head_in_contact: self.arm.in_contact,
            sweep_rad: self.arm.sweep,
            lift_rad: self.arm.lift,
            tilt_rad: self.arm.tilt,
        }
    }

    /// Hard ground height (soil plus stones) at a field point.
    pub fn ground_height(&self, x: f64, y: f64) -> f64 {
        self.terrain.ground_height(x, y)
    }

    /// Coil centre in the field frame (x, y, absolute z).
    pub fn coil_position(&self, coil: u8) -> [f64; 3] {
        let (x, y, z) =
            self.geometry
                .coil_in_field(&self.base.pose, self.arm.sweep, self.arm.lift, coil);
        [x, y, z + self.base.z_m]
    }

    /// Noiseless detector response (deviation from baseline, channels 0..2) of a
    /// coil centred at a field point; for tests and calibration.
    pub fn detector_response_at(&self, x: f64, y: f64, z: f64) -> [f64; 3] {
        let gap = z - self.terrain.soil.height(x, y);
        self.physics.response([x, y, z], gap)
    }

    fn base_height(&self, pose: &Pose2) -> f64 {
        let g = &self.geometry;
        let mut sum = 0.0;
        for (bx, by) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
            let (x, y) = pose.to_field(bx * g.wheelbase_m / 2.0, by * g.track_width_m / 2.0);
            sum += self.terrain.ground_height(x, y);
        }
        sum / 4.0
    }

    fn physics_step(&mut self, h: f64) {
        let g = self.geometry;
        // Base: command timeout, acceleration limits, slip.
        self.base.cmd_age_s += h;
        let lapsed = self.cmd_timeout_s.is_some_and(|t| self.base.cmd_age_s > t);
        let (cv, cw) = if lapsed {
            (0.0, 0.0)
        } else {
            (self.base.cmd_v, self.base.cmd_w)
        };
        self.base.v_wheel = approach(self.base.v_wheel, cv, g.max_accel_mps2 * h);
        self.base.w_wheel = approach(self.base.w_wheel, cw, BASE_MAX_YAW_ACCEL_RAD_S2 * h);
        let (mean_long, mean_yaw) = slip_means(self.scenario.terrain.surface);
        let moving = self.base.v_wheel.abs() > 1e-6 || self.base.w_wheel.abs() > 1e-6;
        if moving {
            let a = h / 2.0;
            let noise = if self.scenario.terrain.surface == Surface::Natural {
                0.03
            } else {
                0.005
            };
            self.base.slip_long += a * (mean_long - self.base.slip_long)
                + noise * (2.0 * a).sqrt() * gauss(&mut self.rng);
            self.base.slip_yaw += a * (mean_yaw - self.base.slip_yaw)
                + 2.0 * noise * (2.0 * a).sqrt() * gauss(&mut self.rng);
            self.base.lateral +=
                a * (-self.base.lateral) + noise * 0.2 * (2.0 * a).sqrt() * gauss(&mut self.rng);
            self.odom_noise = (0.002 * gauss(&mut self.rng), 0.004 * gauss(&mut self.rng));
        }
        let v = self.base.v_wheel * (1.0 - self.base.slip_long.clamp(0.0, 0.5));
        let w = self.base.w_wheel * (1.0 - self.base.slip_yaw.clamp(0.0, 0.6));
        let lat = if moving {
            self.base.lateral * self.base.v_wheel.abs()
        } else {
            0.0
        };
        let p = &mut self.base.pose;
        let yaw_mid = p.yaw_rad + 0.5 * w * h;
        let (s, c) = yaw_mid.sin_cos();
        p.x_m += (v * c - lat * s) * h;
        p.y_m += (v * s + lat * c) * h;
        p.yaw_rad = wrap_angle(p.yaw_rad + w * h);
        let pose = *p;
        self.base.z_m = self.base_height(&pose);
        // Sweep: velocity control with acceleration limit and hard stops.
        let a = &mut self.arm;
        let old_rate = a.sweep_rate;
        a.sweep_rate = approach(a.sweep_rate, a.sweep_cmd, g.sweep_max_accel_rad_s2 * h);
        a.sweep += 0.5 * (old_rate + a.sweep_rate) * h;
        if a.sweep <= g.sweep_min_rad || a.sweep >= g.sweep_max_rad {
            a.sweep = a.sweep.clamp(g.sweep_min_rad, g.sweep_max_rad);
            a.sweep_rate = 0.0;
        }
        // Lift: linear actuator with a rate limit.
        let rate = (LIFT_GAIN_PER_S * (a.lift_target - a.actuator))
            .clamp(-g.lift_max_rate_rad_s, g.lift_max_rate_rad_s);
        a.actuator = (a.actuator + rate * h).clamp(g.lift_min_rad, g.lift_max_rad);
        // Tilt servo.
        let rate = (TILT_GAIN_PER_S * (a.tilt_target - a.tilt))
            .clamp(-laser::TILT_MAX_RATE_RAD_S, laser::TILT_MAX_RATE_RAD_S);
        a.tilt = (a.tilt + rate * h).clamp(laser::TILT_MIN_RAD, laser::TILT_MAX_RAD);
        self.update_contact();
    }

    /// Lifts the head onto the ground where the actuator would push it below,
    /// and counts new contacts.
    fn update_contact(&mut self) {
        // Lifting moves the head inwards: settle the lift in two passes.
        let first = self.contact_lift(self.arm.actuator);
        let lift = first.map_or(self.arm.actuator, |l| {
            self.contact_lift(l).map_or(l, |l2| l2.max(l))
        });
        let touching = first.is_some();
        self.arm.lift = lift.max(self.arm.actuator);
        if touching && !self.arm.in_contact {
            self.arm.contacts += 1;
        }
        self.arm.in_contact = touching;
    }

    /// The lift that puts the head bottom on the ground, if the head at `lift`
    /// would be below it.
    fn contact_lift(&self, lift: f64) -> Option<f64> {
        let g = self.geometry;
        let head = g.coil_in_field(&self.base.pose, self.arm.sweep, lift, 1);
        let dir = self.base.pose.yaw_rad + self.arm.sweep;
        let (s, c) = dir.sin_cos();
        let mut surface = f64::NEG_INFINITY;
        for dr in [-0.5, 0.0, 0.5] {
            for dt in [-0.5, -0.25, 0.0, 0.25, 0.5] {
                let (r, t) = (dr * g.head_length_m, dt * g.head_width_m);
                let x = head.0 + r * c - t * s;
                let y = head.1 + r * s + t * c;
                surface = surface.max(self.terrain.ground_height(x, y));
            }
        }
        let coil_z = self.base.z_m + head.2;
        let needed = surface + COIL_ABOVE_HEAD_BOTTOM_M;
        if coil_z >= needed {
            return None;
        }
        let sin = ((needed - self.base.z_m - g.arm_base_z_m + g.head_drop_m) / g.arm_length_m)
            .clamp(-1.0, 1.0);
        Some(sin.asin())
    }

    fn sample_detector(&mut self) {
        let mut responses = [[0.0; 3]; 3];
        for (k, r) in responses.iter_mut().enumerate() {
            let p = self.coil_position(k as u8);
            let gap = p[2] - self.terrain.soil.height(p[0], p[1]);
            *r = self.physics.response(p, gap);
        }
        let readings = self
            .electronics
            .sample(self.time_s, responses, &mut self.rng);
        self.detector_out.extend_from_slice(&readings);
        if self.detector_out.len() > DETECTOR_BUFFER {
            let extra = self.detector_out.len() - DETECTOR_BUFFER;
            self.detector_out.drain(..extra);
        }
    }

    fn sample_laser(&mut self) {
        let g = self.geometry;
        let tilt = self.arm.tilt;
        let o_body = laser::laser_point_in_body(&g, 0.0, 0.0, tilt);
        let pose = self.base.pose;
        let (sy, cy) = pose.yaw_rad.sin_cos();
        let (ox, oy) = pose.to_field(o_body[0], o_body[1]);
        let o = [ox, oy, o_body[2] + self.base.z_m];
        let sigma = self.scenario.sensors.laser_sigma_m;
        let dropout = self.scenario.sensors.laser_dropout;
        let mut ranges = Vec::with_capacity(laser::BEAMS);
        let (sp, cp) = tilt.sin_cos();
        for &(st, ct) in laser::beam_sin_cos() {
            // Eqs. 1-3 for a unit range, minus the origin, mapped to the body frame.
            let d_body = [cp * st, -ct, sp * st];
            let d = [
                cy * d_body[0] - sy * d_body[1],
                sy * d_body[0] + cy * d_body[1],
                d_body[2],
            ];
            let r = if d[2] >= 0.0 {
                None
            } else {
                self.terrain
                    .cast_laser(o, d, laser::RANGE_MAX_M, &mut self.rng)
            };
            let r = match r {
                Some(r) if r >= laser::RANGE_MIN_M && self.rng.r#gen::<f64>() >= dropout => {
                    (r + sigma * gauss(&mut self.rng)) as f32
                }
                _ => f32::NAN,
            };
            ranges.push(r);
        }
        self.laser_out.push(LaserScan {
            t_s: self.time_s,
            tilt_rad: tilt,
            angle_min_rad: laser::ANGLE_MIN_RAD,
            angle_increment_rad: laser::ANGLE_INCREMENT_RAD,
            ranges_m: ranges,
        });
        if self.laser_out.len() > LASER_BUFFER {
            self.laser_out.remove(0);
        }
    }

    fn sample_gnss(&mut self) {
        let s = self.scenario.sensors.clone();
        let t = self.time_s;
        if s.rtk_outages_per_hour > 0.0 && t >= self.rtk_outage_until_s {
            let p = s.rtk_outages_per_hour / 3600.0 / s.gnss_rate_hz;
            if self.rng.r#gen::<f64>() < p {
                self.rtk_outage_until_s = t + self.rng.gen_range(5.0..30.0);
            }
        }
        let fixed = t >= self.rtk_outage_until_s;
        let sigma = if fixed {
            s.gnss_sigma_m
        } else {
            s.gnss_float_sigma_m
        };
        let p = self.base.pose;
        self.gnss = GnssFix {
            t_s: t,
            x_m: p.x_m + sigma * gauss(&mut self.rng),
            y_m: p.y_m + sigma * gauss(&mut self.rng),
            heading_rad: wrap_angle(p.yaw_rad + s.gnss_heading_sigma_rad * gauss(&mut self.rng)),
            rtk_fixed: fixed,
        };
    }
}

/// Mean longitudinal and yaw slip of a surface.
fn slip_means(surface: Surface) -> (f64, f64) {
    match surface {
        Surface::Asphalt => (0.01, 0.05),
        Surface::Natural => (0.04, 0.15),
    }
}

fn approach(v: f64, target: f64, max_delta: f64) -> f64 {
    v + (target - v).clamp(-max_delta, max_delta)
}

fn finite_or_zero(v: f64) -> f64 {
    finite_or(v, 0.0)
}

fn finite_or(v: f64, fallback: f64) -> f64 {
    if v.is_finite() { v } else { fallback }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut a = a % t;
    if a > std::f64::consts::PI {
        a -= t;
    } else if a <= -std::f64::consts::PI {
        a += t;
    }
    a
}

/// Quantises an angle to an encoder of `counts` per revolution.
fn quantise(rad: f64, counts: u32) -> f64 {
    let step = std::f64::consts::TAU / f64::from(counts.max(1));
    (rad / step).round() * step
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::load_scenario;

    fn sim(name: &str, seed: u64) -> Simulator {
        Simulator::new(&load_scenario(name).expect("built-in scenario"), seed)
            .expect("simulator builds")
    }

    /// Drives a fixed script and records everything the sensors produced.
    fn run_script(s: &mut Simulator) -> (Vec<DetectorReading>, Vec<Vec<u32>>, Vec<GnssFix>, Truth) {
        let mut det = Vec::new();
        let mut scans = Vec::new();
        let mut fixes = Vec::new();
        for k in 0..100 {
            s.set_base_command(0.4, if k < 50 { 0.2 } else { -0.1 });
            s.set_sweep_velocity(if (k / 20) % 2 == 0 { 0.5 } else { -0.5 });
            s.set_lift_target(0.05 * ((k as f64) * 0.1).sin());
            s.step(0.05);
            det.extend(s.drain_detector());
            scans.extend(
                s.drain_laser()
                    .into_iter()
                    .map(|l| l.ranges_m.iter().map(|r| r.to_bits()).collect()),
            );
            fixes.push(s.gnss());
        }
        (det, scans, fixes, s.truth())
    }

    #[test]
    fn same_seed_same_run_other_seed_other_noise() {
        let a = run_script(&mut sim("demo-minefield", 5));
        let b = run_script(&mut sim("demo-minefield", 5));
        assert_eq!(a, b);
        let c = run_script(&mut sim("demo-minefield", 6));
        assert_ne!(a.0, c.0, "detector noise must depend on the seed");
        assert_eq!(
            a.0.len(),
            3 * 151,
            "30 Hz x 3 coils over 5 s, t = 0 included"
        );
        assert_eq!(a.1.len(), 76, "15 Hz laser over 5 s, t = 0 included");
    }

    #[test]
    fn base_and_arm_respect_their_limits() {
        let mut s = sim("seed-I-0", 1);
        let g = *s.geometry();
        s.set_base_command(5.0, 0.0);
        s.set_sweep_velocity(10.0);
        s.set_lift_target(3.0);
        s.step(0.1);
        assert!(
            s.odom().v_mps <= g.max_accel_mps2 * 0.1 + 1e-9,
            "base acceleration limit"
        );
        assert!(
            s.truth().sweep_rad <= 0.5 * g.sweep_max_accel_rad_s2 * 0.01 + 1e-9,
            "sweep acceleration limit"
        );
        let mut last = s.truth();
        for _ in 0..400 {
            s.set_base_command(5.0, 5.0);
            s.step(0.05);
            let t = s.truth();
            let o = s.odom();
            assert!(
                o.v_mps.abs() + o.omega_rad_s.abs() * g.track_width_m / 2.0
                    <= g.max_speed_mps * 1.01,
                "wheel speed"
            );
            assert!(
                ((t.sweep_rad - last.sweep_rad) / 0.05).abs() <= g.sweep_max_speed_rad_s + 1e-9
            );
            assert!(((t.lift_rad - last.lift_rad) / 0.05).abs() <= g.lift_max_rate_rad_s + 1e-9);
            assert!(t.sweep_rad <= g.sweep_max_rad && t.lift_rad <= g.lift_max_rad + 1e-12);
            last = t;
        }
        assert!(
            (last.sweep_rad - g.sweep_max_rad).abs() < 1e-9,
            "sweep stops at its limit"
        );
        assert!(
            (last.lift_rad - g.lift_max_rad).abs() < 1e-9,
            "lift reaches its limit"
        );
        // The command lapses after the Husky's timeout.
        s.step(1.5);
        assert_eq!(s.odom().v_mps, 0.0);
        // Encoders quantise.
        let step = std::f64::consts::TAU / f64::from(g.sweep_encoder_counts);
        let q = s.joints().sweep_rad / step;
        assert!((q - q.round()).abs() < 1e-9);
    }

    #[test]
    fn head_rides_on_the_ground_instead_of_entering_it() {
        let mut s = sim("demo-minefield", 2);
        s.set_lift_target(-0.5);
        let mut worst = f64::INFINITY;
        for k in 0..200 {
            s.set_base_command(0.3, 0.0);
            s.set_sweep_velocity(if (k / 40) % 2 == 0 { 0.5 } else { -0.5 });
            s.step(0.05);
            worst = worst.min(s.truth().coils[1].2);
        }
        let t = s.truth();
        assert!(
            t.head_contacts >= 1,
            "pressing the head down must touch the ground"
        );
        assert!(
            worst >= COIL_ABOVE_HEAD_BOTTOM_M - 1e-3,
            "coil came {worst} m above the ground"
        );
    }

    /// Expected range to the plane z = base + slope * x of the beam `i`.
    fn plane_range(s: &Simulator, tilt: f64, i: usize, base: f64, slope: f64) -> f64 {
        let g = s.geometry();
        let pose = s.truth().pose;
        let o = laser::laser_point_in_body(g, 0.0, 0.0, tilt);
        let p = laser::laser_point_in_body(g, 1.0, laser::beam_angle(i), tilt);
        let d = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
        // Robot at yaw 0: body x offsets add to the pose; body height from the wheels.
        let z_body = base + slope * pose.x_m;
        let (ox, oz) = (pose.x_m + o[0], z_body + o[2]);
        (base + slope * ox - oz) / (d[2] - slope * d[0])
    }

    #[test]
    fn laser_ranges_match_flat_and_sloped_planes() {
        // (slope dz/dx, base height)
        for (slope, base) in [(0.0, 0.0), (0.1, 0.3), (-0.15, -0.2)] {
            let mut scenario = load_scenario("seed-I-0").expect("built-in");
            scenario.targets.clear();
            scenario.terrain.slope = [slope, 0.0];
            scenario.terrain.base_height_m = base;
            scenario.robot_start = Pose2 {
                x_m: 0.0,
                y_m: 0.0,
                yaw_rad: 0.0,
            };
            let mut s = Simulator::new(&scenario, 3).expect("builds");
            s.set_tilt_target(-0.7);
            s.step(2.0);
            let scan = s.drain_laser().pop().expect("a scan");
            assert_eq!(scan.ranges_m.len(), laser::BEAMS);
            let mut errors = Vec::new();
            for (i, r) in scan.ranges_m.iter().enumerate() {
                let expected = plane_range(&s, scan.tilt_rad, i, base, slope);
                let expected_hit = expected.is_finite()
                    && expected > laser::RANGE_MIN_M
                    && expected < laser::RANGE_MAX_M - 0.2;
                if r.is_nan() {
                    continue;
                }
                assert!(
                    expected_hit,
                    "beam {i} returned {r} but the plane is at {expected}"
                );
                errors.push((f64::from(*r) - expected).abs());
            }
            assert!(errors.len() > 300, "too few echoes: {}", errors.len());
            let worst = errors.iter().cloned().fold(0.0, f64::max);
            let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
            assert!(
                worst < 0.09 && (0.008..0.025).contains(&rms),
                "slope {slope}: rms {rms} worst {worst}"
            );
        }
    }

    #[test]
    fn gnss_updates_at_its_rate_with_centimetre_noise() {
        let mut s = sim("seed-I-0", 4);
        let mut fixes = Vec::new();
        for _ in 0..500 {
            s.step(0.02);
            let f = s.gnss();
            if fixes.last().is_none_or(|l: &GnssFix| l.t_s != f.t_s) {
                fixes.push(f);
            }
        }
        assert!(
            (49..=52).contains(&fixes.len()),
            "{} fixes in 10 s",
            fixes.len()
        );
        let p = s.truth().pose;
        let rms = (fixes
            .iter()
            .map(|f| (f.x_m - p.x_m).powi(2) + (f.y_m - p.y_m).powi(2))
            .sum::<f64>()
            / fixes.len() as f64)
            .sqrt();
        assert!(
            rms > 0.003 && rms < 0.03 && fixes.iter().all(|f| f.rtk_fixed),
            "rms {rms}"
        );
    }
}
