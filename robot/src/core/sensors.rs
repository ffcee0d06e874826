//! Sensor inputs of the robot agent's pure cores, as plain data.
//!
//! The async shell (and the simulator bridge) converts transport messages into
//! these; the cores never see zenoh, serial ports or clocks. Times are seconds on
//! the caller's clock, passed in as `t_s`.

use demine_common::geometry::Pose2;
use serde::{Deserialize, Serialize};

/// One sweep of the tilting laser range finder.
///
/// Beam angles are the paper's `t_L` (see `demine_common::frames`): 0 = along the
/// tilt axis to the right, pi/2 = ahead; beam `i` is at
/// `angle_min_rad + i * angle_increment_rad`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LaserScan {
    pub t_s: f64,
    /// Tilt joint angle when the scan was taken (the paper's phi_L, positive up).
    pub tilt_rad: f64,
    pub angle_min_rad: f64,
    pub angle_increment_rad: f64,
    /// Ranges (m); NaN, infinite or non-positive = dropout.
    pub ranges_m: Vec<f32>,
}

/// One detector sample of one coil: the VMP3's three channels in counts.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DetectorReading {
    pub t_s: f64,
    /// Coil: 0 left, 1 middle, 2 right.
    pub coil: u8,
    /// Channels 1-3; only channel 3 (index 2) is monotonic with distance.
    pub counts: [i32; 3],
}

/// Joint angles as measured by the encoders.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct JointReadings {
    pub sweep_rad: f64,
    pub lift_rad: f64,
    pub tilt_rad: f64,
}

/// A pose fix of the base in the field frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseFix {
    pub t_s: f64,
    pub pose: Pose2,
    /// True when the GNSS solution is RTK-fixed (centimetre level).
    pub rtk_fixed: bool,
}
