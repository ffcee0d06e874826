//! The hard safety check on every commanded base motion: no wheel contact point
//! may come within the explosion radius (HRATC: 0.3 m) of an alarm that has no
//! `ignore` decision. Independent of the planner: whatever asked for the motion,
//! a command that would bring a wheel closer than the radius is refused.

use demine_common::geometry::{Pose2, RobotGeometry};

pub use demine_common::geometry::wheel_points;

/// Smallest distance from any wheel contact point to any hazard (m); infinite without hazards.
pub fn wheel_clearance_m(geometry: &RobotGeometry, pose: &Pose2, hazards: &[[f64; 2]]) -> f64 {
    let wheels = wheel_points(geometry, pose);
    let mut m = f64::INFINITY;
    for h in hazards {
        for w in &wheels {
            m = m.min((w[0] - h[0]).hypot(w[1] - h[1]));
        }
    }
    m
}

/// A refused motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Violation {
    /// Clearance the motion would reach (m).
    pub clearance_m: f64,
}

/// Checks a (v, omega) command over `horizon_s`: refused when a wheel would come
/// within `radius_m` of a hazard and closer than it is now. Moving away from a
/// hazard that is already too close stays allowed, so the robot can back out.
pub fn check_motion(
    geometry: &RobotGeometry,
    pose: &Pose2,
    v_mps: f64,
    omega_rad_s: f64,
    horizon_s: f64,
    hazards: &[[f64; 2]],
    radius_m: f64,
) -> Result<(), Violation> {
    if hazards.is_empty() || (v_mps == 0.0 && omega_rad_s == 0.0) {
        return Ok(());
    }
    let now = wheel_clearance_m(geometry, pose, hazards);
    let steps = 10;
    let dt = horizon_s / steps as f64;
    let mut p = *pose;
    for _ in 0..steps {
        p.yaw_rad += omega_rad_s * dt / 2.0;
        p.x_m += v_mps * p.yaw_rad.cos() * dt;
        p.y_m += v_mps * p.yaw_rad.sin() * dt;
        p.yaw_rad += omega_rad_s * dt / 2.0;
        let c = wheel_clearance_m(geometry, &p, hazards);
        if c < radius_m && c < now - 1e-9 {
            return Err(Violation { clearance_m: c });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wheel_points_by_hand() {
        let g = RobotGeometry::default();
        let w = wheel_points(
            &g,
            &Pose2 {
                x_m: 1.0,
                y_m: 0.0,
                yaw_rad: std::f64::consts::FRAC_PI_2,
            },
        );
        // Facing +y: front-left wheel at (1 - track/2, +wheelbase/2).
        assert!(
            (w[0][0] - (1.0 - 0.2775)).abs() < 1e-9 && (w[0][1] - 0.256).abs() < 1e-9,
            "{w:?}"
        );
    }

    #[test]
    fn motion_toward_a_hazard_is_refused_and_away_allowed() {
        let g = RobotGeometry::default();
        let pose = Pose2::default();
        // Hazard 0.2 m ahead of the front-left wheel... at (0.256 + 0.45, 0.2775).
        let hz = [[0.256 + 0.45, 0.2775]];
        let check = |v: f64, w: f64, horizon: f64, ok: bool| {
            assert_eq!(
                check_motion(&g, &pose, v, w, horizon, &hz, 0.3).is_ok(),
                ok,
                "v {v} w {w} horizon {horizon}"
            );
        };
        check(0.0, 0.0, 1.0, true);
        check(0.1, 0.0, 1.0, true); // 0.1 m closer: 0.35 > 0.3
        check(0.2, 0.0, 1.0, false); // 0.25 < 0.3
        check(-0.2, 0.0, 1.0, true); // backing away
        // Already too close: moving away allowed, closer refused.
        let close = Pose2 { x_m: 0.2, ..pose };
        assert!(check_motion(&g, &close, -0.1, 0.0, 1.0, &hz, 0.3).is_ok());
        assert!(check_motion(&g, &close, 0.1, 0.0, 1.0, &hz, 0.3).is_err());
        assert!(check_motion(&g, &pose, 0.2, 0.0, 1.0, &[], 0.3).is_ok());
    }
}
