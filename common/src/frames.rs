//! The paper's laser-to-arm-base transform (eqs. 1-3) and the arm's polar coordinates.
//!
//! # Frames and conventions (the contract between the simulator and the robot agent)
//!
//! **Paper arm-base frame ("A").** Dogru & Marques express laser points in the frame
//! of the arm's second (pitch) joint, with axes fixed to the robot body (the frame
//! does not turn with the sweep). Reading eqs. 2-3: the tilt unit turns about `x`,
//! and the arm's yaw is `theta_A = atan(-x / y)`, zero along `+y`. So in the paper
//! `x` points to the robot's **right**, `y` **forward** and `z` **up** (right-handed).
//!
//! **Mapping onto [`crate::geometry`].** The body frame there is `x` forward, `y`
//! left, `z` up, and its arm base frame is the body frame translated to the sweep
//! pivot (`arm_base_x_m` ahead of the body origin, `arm_base_z_m` above the body's
//! ground plane). The pitch joint sits on the sweep pivot (the paper's `z3` is part
//! of [`LaserMount`] and is 0 by default), so the two origins coincide and
//!
//! ```text
//! x_arm_base(geometry) =  y_paper      (forward)
//! y_arm_base(geometry) = -x_paper      (left)
//! z_arm_base(geometry) =  z_paper      (up)
//! ```
//!
//! With this mapping the paper's `theta_A` equals geometry's `sweep_rad` (0 ahead,
//! positive to the left) and `phi_A` has the sign of `lift_rad` (positive up).
//!
//! **Laser beam angle.** Scans (the robot's and the simulator's `LaserScan`) carry
//! the paper's in-plane angle `t_L`, measured from the laser's `x` axis, which is
//! the tilt axis pointing to the robot's right: `t_L = 0` points right, `pi/2`
//! ahead (at zero tilt), `pi` left. The simulator's 270 degree scanner (811 beams,
//! 1/3 degree apart) covers `t_L` from -45 to 225 degrees, blind sector behind.
//! A ROS `LaserScan` (0 = the laser's forward axis, positive to the left) maps
//! by [`paper_angle_from_ros`]: `t_L = a + pi/2`.
//!
//! **Tilt.** `tilt_rad` is the paper's `phi_L`, a right-handed rotation about the
//! right-pointing `x` axis: positive turns the forward beam **up** (like the lift),
//! so the ground ahead is seen with a negative tilt (about -0.6 rad puts the
//! centre beam of the default mount 1 m ahead of the pivot).
//!
//! **Heights.** Heights in the body and arm base frames are above the body's
//! ground plane, the plane the wheels stand on. [`crate::geometry::Pose2`] carries
//! no height, so the field frame's `z` is taken equal to the body's `z`: a height
//! map in field `x, y` stores heights above the robot's local ground plane.
//!
//! The simulator (`sim/src/laser.rs`) implements the same transform and mapping
//! and casts its beams along them; the robot maps ranges back with
//! [`laser_point_in_body`]. [`laser_ray_in_body`] gives a beam's origin and
//! direction for ray casting in tests.

use nalgebra::Vector3;

use crate::geometry::{LaserMount, RobotGeometry};

/// The paper's `t_L` for a ROS-convention beam angle (0 = laser forward, positive left).
pub fn paper_angle_from_ros(ros_angle_rad: f64) -> f64 {
    ros_angle_rad + std::f64::consts::FRAC_PI_2
}

/// Eq. 2: a laser return at `range_m`, in-plane angle `t_rad` (the paper's `t_L`)
/// and tilt `tilt_rad` (`phi_L`), expressed in the paper's arm-base frame (x right,
/// y forward, z up).
pub fn laser_to_arm_base(
    mount: &LaserMount,
    range_m: f64,
    t_rad: f64,
    tilt_rad: f64,
) -> Vector3<f64> {
    let (st, ct) = t_rad.sin_cos();
    let (sp, cp) = tilt_rad.sin_cos();
    let x = range_m * ct + mount.x1_m + mount.x2_m;
    let y = range_m * cp * st + mount.y1_m * cp - mount.z1_m * sp + mount.y2_m;
    let z = range_m * sp * st + mount.y1_m * sp + mount.z1_m * cp + mount.z2_m + mount.z3_m;
    Vector3::new(x, y, z)
}

/// Eq. 2 for one scan: the tilt's trigonometry and the fixed offsets computed
/// once, so each beam costs one `sin_cos`. Same numbers as [`laser_to_arm_base`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanTransform {
    sin_tilt: f64,
    cos_tilt: f64,
    offset: Vector3<f64>,
}

impl ScanTransform {
    pub fn new(mount: &LaserMount, tilt_rad: f64) -> Self {
        let offset = laser_to_arm_base(mount, 0.0, 0.0, tilt_rad);
        let (sin_tilt, cos_tilt) = tilt_rad.sin_cos();
        Self {
            sin_tilt,
            cos_tilt,
            offset,
        }
    }

    /// The return at `range_m`, in-plane angle `t_rad`, in the paper's arm-base frame.
    pub fn point(&self, range_m: f64, t_rad: f64) -> Vector3<f64> {
        let (st, ct) = t_rad.sin_cos();
        self.offset
            + Vector3::new(
                range_m * ct,
                range_m * self.cos_tilt * st,
                range_m * self.sin_tilt * st,
            )
    }
}

/// Turns a point of the paper's arm-base frame into geometry's arm base frame
/// (x forward, y left, z up, origin at the sweep pivot).
pub fn paper_to_arm_base(p: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(p.y, -p.x, p.z)
}

/// Turns a point of geometry's arm base frame into the paper's arm-base frame.
pub fn arm_base_to_paper(p: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(-p.y, p.x, p.z)
}

/// A laser return in the body frame (x forward, y left, z above the body's ground plane).
pub fn laser_point_in_body(
    geometry: &RobotGeometry,
    range_m: f64,
    t_rad: f64,
    tilt_rad: f64,
) -> Vector3<f64> {
    let a = paper_to_arm_base(&laser_to_arm_base(
        &geometry.laser,
        range_m,
        t_rad,
        tilt_rad,
    ));
    Vector3::new(
        a.x + geometry.arm_base_x_m,
        a.y,
        a.z + geometry.arm_base_z_m,
    )
}

/// Origin and unit direction of a laser beam in the body frame: the return at range
/// `r` is `origin + r * direction`, exactly [`laser_point_in_body`].
pub fn laser_ray_in_body(
    geometry: &RobotGeometry,
    t_rad: f64,
    tilt_rad: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let origin = laser_point_in_body(geometry, 0.0, t_rad, tilt_rad);
    let one = laser_point_in_body(geometry, 1.0, t_rad, tilt_rad);
    (origin, one - origin)
}

/// Eq. 3: a point of the paper's arm-base frame in the arm's polar coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmPolar {
    /// Distance from the pitch joint, `r_A` (m).
    pub range_m: f64,
    /// Yaw `theta_A`, 0 ahead, positive to the left (same as geometry's `sweep_rad`).
    pub yaw_rad: f64,
    /// Elevation `phi_A`, positive up (rad).
    pub pitch_rad: f64,
}

impl ArmPolar {
    /// Horizontal distance from the pivot, `r_A cos(phi_A)`: the quantity eq. 4 bounds.
    pub fn horizontal_m(&self) -> f64 {
        self.range_m * self.pitch_rad.cos()
    }
}

/// Eq. 3 on a point of the paper's arm-base frame. `theta_A = atan(-x / y)` is taken
/// with `atan2`, so points behind the pivot get yaws beyond +-pi/2. The origin
/// itself maps to zero range, yaw and pitch.
pub fn arm_polar(p: &Vector3<f64>) -> ArmPolar {
    let range_m = p.norm();
    let yaw_rad = (-p.x).atan2(p.y);
    let pitch_rad = if range_m > 0.0 {
        (p.z / range_m).clamp(-1.0, 1.0).asin()
    } else {
        0.0
    };
    ArmPolar {
        range_m,
        yaw_rad,
        pitch_rad,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

    const EPS: f64 = 1e-9;

    fn mount(x1: f64, y1: f64, z1: f64, x2: f64, y2: f64, z2: f64, z3: f64) -> LaserMount {
        LaserMount {
            x1_m: x1,
            y1_m: y1,
            z1_m: z1,
            x2_m: x2,
            y2_m: y2,
            z2_m: z2,
            z3_m: z3,
        }
    }

    /// `a` in the ROS convention, converted, so the cases read as directions.
    fn check_point(m: LaserMount, r: f64, a: f64, tilt: f64, expected: [f64; 3]) {
        let p = laser_to_arm_base(&m, r, paper_angle_from_ros(a), tilt);
        for (got, want) in p.iter().zip(expected) {
            assert!(
                (got - want).abs() < EPS,
                "r={r} a={a} tilt={tilt}: got {p:?}, want {expected:?}"
            );
        }
    }

    #[test]
    fn eq2_matches_points_worked_by_hand() {
        let zero = mount(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let m = mount(0.01, 0.02, 0.05, 0.03, -0.05, 0.30, 0.04);
        // Forward beam (ROS a = 0 => t = pi/2), no tilt, no offsets: straight ahead (+y).
        check_point(zero, 2.0, 0.0, 0.0, [0.0, 2.0, 0.0]);
        // Beam to the left (a = +pi/2 => t = pi): x = -r (left is -x in the paper).
        check_point(zero, 1.5, FRAC_PI_2, 0.0, [-1.5, 0.0, 0.0]);
        // Beam to the right is unaffected by the tilt: tilt turns about x.
        check_point(zero, 1.0, -FRAC_PI_2, 0.7, [1.0, 0.0, 0.0]);
        // Forward beam tilted up 45 degrees: y = z = r / sqrt 2.
        let h = 2.0f64.sqrt();
        check_point(zero, h, 0.0, FRAC_PI_4, [0.0, 1.0, 1.0]);
        // Offsets at zero tilt, forward beam of 1 m:
        // x = 0 + 0.01 + 0.03; y = 1 + 0.02 - 0 - 0.05; z = 0 + 0 + 0.05 + 0.30 + 0.04.
        check_point(m, 1.0, 0.0, 0.0, [0.04, 0.97, 0.39]);
        // Offsets, forward beam, tilt -90 degrees (looking straight down), r = 0.2:
        // y = 0 + 0.02*0 - 0.05*(-1) - 0.05 = 0; z = -0.2 - 0.02 + 0 + 0.30 + 0.04 = 0.12.
        check_point(m, 0.2, 0.0, -FRAC_PI_2, [0.04, 0.0, 0.12]);
    }

    fn check_polar(p: [f64; 3], expected: (f64, f64, f64)) {
        let polar = arm_polar(&Vector3::new(p[0], p[1], p[2]));
        let got = (polar.range_m, polar.yaw_rad, polar.pitch_rad);
        assert!(
            (got.0 - expected.0).abs() < EPS
                && (got.1 - expected.1).abs() < EPS
                && (got.2 - expected.2).abs() < EPS,
            "{p:?}: got {got:?}, want {expected:?}"
        );
    }

    #[test]
    fn eq3_polar_coordinates() {
        // Ahead: yaw 0. Left (-x): yaw +pi/2. Right (+x): yaw -pi/2.
        check_polar([0.0, 1.0, 0.0], (1.0, 0.0, 0.0));
        check_polar([-1.0, 0.0, 0.0], (1.0, FRAC_PI_2, 0.0));
        check_polar([1.0, 0.0, 0.0], (1.0, -FRAC_PI_2, 0.0));
        // 45 degrees to the left: (x, y, z) = (-3, 3, 0) -> r = 3 sqrt 2.
        check_polar([-3.0, 3.0, 0.0], (18.0f64.sqrt(), FRAC_PI_4, 0.0));
        // Below the pivot: pitch = asin(-0.6) for (0, 0.8, -0.6).
        check_polar([0.0, 0.8, -0.6], (1.0, 0.0, (-0.6f64).asin()));
        check_polar([0.0, 0.0, 0.0], (0.0, 0.0, 0.0));
    }

    #[test]
    fn paper_frame_maps_onto_geometry_arm_base() {
        // A point ahead and to the left of the pivot.
        let paper = Vector3::new(-0.3, 0.8, -0.2);
        let arm = paper_to_arm_base(&paper);
        assert!((arm - Vector3::new(0.8, 0.3, -0.2)).norm() < EPS);
        assert!((arm_base_to_paper(&arm) - paper).norm() < EPS);
        // theta_A equals geometry's sweep angle of the head over that point.
        let g = RobotGeometry::default();
        let yaw = arm_polar(&paper).yaw_rad;
        let (hx, hy, _) = g.coil_in_body(yaw, 0.0, 1);
        let along = ((hx - g.arm_base_x_m) * arm.y - hy * arm.x).abs();
        assert!(along < EPS, "head direction and point direction differ");
    }

    #[test]
    fn scan_transform_matches_eq2() {
        let m = mount(0.01, 0.02, 0.05, 0.03, -0.05, 0.30, 0.04);
        let tf = ScanTransform::new(&m, -0.7);
        for &(r, t) in &[(1.0, 0.3), (2.5, 1.6), (0.4, 3.0)] {
            assert!((tf.point(r, t) - laser_to_arm_base(&m, r, t, -0.7)).norm() < EPS);
        }
    }

    #[test]
    fn ray_reproduces_the_transform() {
        let g = RobotGeometry::default();
        for &(r, a, tilt) in &[(1.2, 1.57, -0.6), (3.0, 2.5, -0.3), (0.5, -0.5, -1.0)] {
            let (o, d) = laser_ray_in_body(&g, a, tilt);
            let p = laser_point_in_body(&g, r, a, tilt);
            assert!((o + d * r - p).norm() < EPS);
            assert!(
                (d.norm() - 1.0).abs() < EPS,
                "direction must be a unit vector"
            );
        }
        // Default mount: laser origin 0.70 m above the ground, 0.05 m behind the pivot.
        let (o, d) = laser_ray_in_body(&g, FRAC_PI_2, 0.0);
        assert!((o - Vector3::new(0.50, 0.0, 0.70)).norm() < EPS, "{o:?}");
        // t = pi/2 at zero tilt is straight ahead; t = 0 points right (-y).
        assert!((d - Vector3::new(1.0, 0.0, 0.0)).norm() < EPS, "{d:?}");
        let (_, d) = laser_ray_in_body(&g, 0.0, 0.0);
        assert!((d - Vector3::new(0.0, -1.0, 0.0)).norm() < EPS, "{d:?}");
    }
}
