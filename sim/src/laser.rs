//! The tilting 2-D laser range finder (SICK TiM55x-like): beam geometry and the
//! paper's eqs. 1-3.
//!
//! **Beam geometry.** A beam at scan angle `t` and range `r` is the point
//! `(r cos t, r sin t, 0)` in the laser frame. The tilt unit rotates the laser
//! about the paper's x axis by `phi_L` (the tilt angle), then the fixed offsets
//! of `LaserMount` apply, exactly as in the paper:
//!
//! ```text
//! x = r cos t + x1 + x2
//! y = r cos(phi_L) sin t + y1 cos(phi_L) - z1 sin(phi_L) + y2
//! z = r sin(phi_L) sin t + y1 sin(phi_L) + z1 cos(phi_L) + z2 + z3
//! ```
//!
//! So the scan plane always contains the paper's x axis (the tilt axis) and the
//! beam at `t = 0` lies along it. **Axis mapping** from the paper's arm-base
//! frame to common's body-parallel arm-base frame (origin at the sweep pivot):
//! paper x = body -y (to the right), paper y = body +x (forward), paper z =
//! body +z (up). The tilt axis is thus horizontal and across the robot; the
//! beam at `t = 90 deg` points forward, tilted down by a negative `phi_L`, and
//! the scan line lies across the path, ahead of the robot, where the head will
//! sweep. With this mapping the paper's `theta_A = atan(-x / y)` equals the
//! sweep angle of `demine_common::geometry` (0 ahead, positive to the left).
//!
//! Scans cover `t` from -45 deg to 225 deg (270 deg, 811 beams, 1/3 deg apart):
//! the blind sector faces backwards and up. Ranges are NaN where no echo came
//! back (sky, beyond 10 m, closer than 5 cm, or a random dropout).

use demine_common::geometry::RobotGeometry;
use serde::{Deserialize, Serialize};

/// Number of beams per scan.
pub const BEAMS: usize = 811;
/// Angle of the first beam (rad), in the paper's t_L convention.
pub const ANGLE_MIN_RAD: f64 = -std::f64::consts::FRAC_PI_4;
/// Angle between neighbouring beams (rad): 270 deg / 810.
pub const ANGLE_INCREMENT_RAD: f64 = 1.5 * std::f64::consts::PI / 810.0;
/// Scan rate (Hz).
pub const SCAN_RATE_HZ: f64 = 15.0;
/// Range limits (m).
pub const RANGE_MIN_M: f64 = 0.05;
pub const RANGE_MAX_M: f64 = 10.0;
/// Tilt unit limits (rad), rate limit (rad/s) and encoder counts per revolution.
pub const TILT_MIN_RAD: f64 = -1.3;
pub const TILT_MAX_RAD: f64 = 0.5;
pub const TILT_MAX_RATE_RAD_S: f64 = 1.0;
pub const TILT_ENCODER_COUNTS: u32 = 4096;

/// One laser scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    pub t_s: f64,
    /// Tilt angle phi_L during the scan (rad), as commanded and reached.
    pub tilt_rad: f64,
    pub angle_min_rad: f64,
    pub angle_increment_rad: f64,
    /// Ranges (m); NaN = no echo.
    pub ranges_m: Vec<f32>,
}

/// The paper's eqs. 1-3: laser point in the paper's arm-base frame.
pub fn paper_arm_point(g: &RobotGeometry, r_m: f64, t_rad: f64, tilt_rad: f64) -> [f64; 3] {
    let m = &g.laser;
    let (st, ct) = t_rad.sin_cos();
    let (sp, cp) = tilt_rad.sin_cos();
    [
        r_m * ct + m.x1_m + m.x2_m,
        r_m * cp * st + m.y1_m * cp - m.z1_m * sp + m.y2_m,
        r_m * sp * st + m.y1_m * sp + m.z1_m * cp + m.z2_m + m.z3_m,
    ]
}

/// Maps a point of the paper's arm-base frame into the body frame.
pub fn paper_to_body(g: &RobotGeometry, p: [f64; 3]) -> [f64; 3] {
    [g.arm_base_x_m + p[1], -p[0], g.arm_base_z_m + p[2]]
}

/// Laser point in the body frame (x forward, y left, z up from the ground plane).
pub fn laser_point_in_body(g: &RobotGeometry, r_m: f64, t_rad: f64, tilt_rad: f64) -> [f64; 3] {
    paper_to_body(g, paper_arm_point(g, r_m, t_rad, tilt_rad))
}

/// Scan angle of beam `i`.
pub fn beam_angle(i: usize) -> f64 {
    ANGLE_MIN_RAD + i as f64 * ANGLE_INCREMENT_RAD
}

/// (sin, cos) of every beam angle, computed once.
pub fn beam_sin_cos() -> &'static [(f64, f64)] {
    static TABLE: std::sync::OnceLock<Vec<(f64, f64)>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| (0..BEAMS).map(|i| beam_angle(i).sin_cos()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_beam_points_forward_and_down() {
        let g = RobotGeometry::default();
        let o = laser_point_in_body(&g, 0.0, 0.0, -0.5);
        let p = laser_point_in_body(&g, 1.0, std::f64::consts::FRAC_PI_2, -0.5);
        let d = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
        assert!(
            d[0] > 0.8 && d[1].abs() < 1e-12 && d[2] < -0.4,
            "direction {d:?}"
        );
        // t = 0 lies along the tilt axis: to the right, level.
        let q = laser_point_in_body(&g, 1.0, 0.0, -0.5);
        assert!((q[1] - o[1] + 1.0).abs() < 1e-12 && (q[2] - o[2]).abs() < 1e-12);
        let last = beam_angle(BEAMS - 1);
        assert!((last - 1.25 * std::f64::consts::PI).abs() < 1e-12);
    }

    #[test]
    fn sweep_angle_from_paper_frame_matches_common() {
        let g = RobotGeometry::default();
        // theta_A = atan(-x / y) in the paper's frame is the sweep angle in the body frame.
        let p = paper_arm_point(&g, 2.0, 1.2, -0.6);
        let b = paper_to_body(&g, p);
        let theta_paper = (-p[0]).atan2(p[1]);
        let theta_body = b[1].atan2(b[0] - g.arm_base_x_m);
        assert!((theta_paper - theta_body).abs() < 1e-12);
    }
}
