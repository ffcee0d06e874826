//! A way out of a corner beside a keep-out: when the wheel check has refused every
//! move of the plan and every way back, a short fixed motion after which the plan's
//! own moves pass the check again.
//!
//! Beside an avoided alarm a robot can end up where turning in place swings a wheel
//! toward the keep-out, the way back along its trail starts with such a turn, and
//! the leg ahead bends past the keep-out too (demo run 37: husky-2 at a strip's
//! south corner beside C8). Each of those moves is refused on its own, so the agent
//! used to stop itself and wait for the operator.
//!
//! The search is small and exact about the one rule that matters: a few straight,
//! arced and turning motions of a few lengths are driven in simulation, every step
//! under the same wheel check the agent applies to every command; every wheel must
//! stay on ground the head has swept or a wheel has crossed; and from where the motion
//! ends, following the leg must go on for a while without a refusal. The shortest
//! motion that passes is chosen. Pure: poses and hazards in, a motion out.

use demine_common::geometry::{Pose2, RobotGeometry};

use super::planner::{Leg, PlannerConfig, follow_leg};
use super::safety::{check_motion, wheel_points};

/// Simulation step (s).
const STEP_S: f64 = 0.1;
/// Lengths of the escape motions tried (s), shortest first.
const DURATIONS_S: [f64; 4] = [1.5, 3.0, 5.0, 8.0];
/// Turn rates tried, as shares of the escape's turn rate.
const TURN_SHARES: [f64; 5] = [0.0, 0.5, -0.5, 1.0, -1.0];
/// How long following the leg is simulated after the motion (s) ...
const FOLLOW_CHECK_S: f64 = 25.0;
/// ... and how far along the leg it must get without a refusal (m), unless the leg
/// ends first.
const FOLLOW_PROGRESS_M: f64 = 0.3;

/// What the search needs to know.
#[derive(Debug, Clone, Copy)]
pub struct EscapeParams<'a> {
    pub geometry: &'a RobotGeometry,
    /// Hazards the wheels keep clear of (the agent's wheel hazards).
    pub hazards: &'a [[f64; 2]],
    /// The wheel check's radius (m) and look-ahead (s), as the agent applies them.
    pub radius_m: f64,
    pub horizon_s: f64,
    /// Speed (m/s) and turn rate (rad/s) of the escape motions.
    pub speed_mps: f64,
    pub turn_rate_rad_s: f64,
    /// The leg the robot is to go on with, and how the agent follows it.
    pub leg: &'a Leg,
    pub cruise_mps: f64,
    pub planner: &'a PlannerConfig,
}

/// A motion to drive for `duration_s`; `end` is where the simulation put the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EscapeMove {
    pub v_mps: f64,
    pub omega_rad_s: f64,
    pub duration_s: f64,
    pub end: Pose2,
}

/// Advances `p` by one step of (`v`, `w`), the midpoint rule of the wheel check.
fn step(p: &mut Pose2, v: f64, w: f64, dt: f64) {
    p.yaw_rad += w * dt / 2.0;
    p.x_m += v * p.yaw_rad.cos() * dt;
    p.y_m += v * p.yaw_rad.sin() * dt;
    p.yaw_rad += w * dt / 2.0;
}

/// Drives (`v`, `w`) for `duration_s` from `pose` under the wheel check, every wheel
/// on ground `on_swept` accepts; where it ends, or None.
fn drive(
    p: &EscapeParams,
    pose: &Pose2,
    v: f64,
    w: f64,
    duration_s: f64,
    on_swept: &impl Fn(&[f64; 2]) -> bool,
) -> Option<Pose2> {
    let mut q = *pose;
    let steps = (duration_s / STEP_S).round() as usize;
    for _ in 0..steps {
        check_motion(p.geometry, &q, v, w, p.horizon_s, p.hazards, p.radius_m).ok()?;
        step(&mut q, v, w, STEP_S);
        if !wheel_points(p.geometry, &q).iter().all(on_swept) {
            return None;
        }
    }
    Some(q)
}

/// True when following the leg from `pose` gets `FOLLOW_PROGRESS_M` along it (or to
/// its end) with no command refused.
pub fn follow_goes_on(p: &EscapeParams, pose: &Pose2) -> bool {
    let mut q = *pose;
    let (start, _) = p.leg.to_leg(q.x_m, q.y_m);
    let steps = (FOLLOW_CHECK_S / STEP_S).round() as usize;
    for _ in 0..steps {
        let cmd = follow_leg(p.leg, &q, p.cruise_mps, p.geometry, p.planner);
        if cmd.done || cmd.along_m - start >= FOLLOW_PROGRESS_M {
            return true;
        }
        if check_motion(
            p.geometry,
            &q,
            cmd.v_mps,
            cmd.omega_rad_s,
            p.horizon_s,
            p.hazards,
            p.radius_m,
        )
        .is_err()
        {
            return false;
        }
        step(&mut q, cmd.v_mps, cmd.omega_rad_s, STEP_S);
    }
    false
}

/// The shortest motion out of `pose` after which following the leg goes on: forward
/// and reverse, straight and arced, and turning in place, each of
/// `DURATIONS_S`. None when no such motion exists.
pub fn find_escape(
    p: &EscapeParams,
    pose: &Pose2,
    on_swept: impl Fn(&[f64; 2]) -> bool,
) -> Option<EscapeMove> {
    let motions = motions(p);
    for duration_s in DURATIONS_S {
        for &(v, w) in &motions {
            let Some(end) = drive(p, pose, v, w, duration_s, &on_swept) else {
                continue;
            };
            if follow_goes_on(p, &end) {
                return Some(EscapeMove {
                    v_mps: v,
                    omega_rad_s: w,
                    duration_s,
                    end,
                });
            }
        }
    }
    None
}

/// Most motions in a row the route search chains (see [`find_escape_route`]).
const ROUTE_DEPTH: usize = 3;
/// Poses kept to extend at each depth of the route search, nearest the leg first.
const ROUTE_FRONTIER: usize = 60;
/// Poses closer than this (m, rad) count as one in the route search.
const ROUTE_CELL_M: f64 = 0.05;
const ROUTE_CELL_RAD: f64 = 0.15;

/// Where no single motion gets the robot out (a corner between two keep-outs, every
/// turn swinging a wheel toward one of them), a short route of such motions: up to
/// `ROUTE_DEPTH` in a row, each under the same wheel check on swept ground, after the
/// last of which following the leg goes on. Breadth first, so the route with the
/// fewest motions is chosen, and among those the shortest in time. Poses reached
/// twice are extended once; at each depth only the `ROUTE_FRONTIER` poses nearest
/// the leg's path are extended, which bounds the work to a few thousand short
/// simulated motions. None when no such route exists.
pub fn find_escape_route(
    p: &EscapeParams,
    pose: &Pose2,
    on_swept: impl Fn(&[f64; 2]) -> bool,
) -> Option<Vec<EscapeMove>> {
    let motions = motions(p);
    let key = |q: &Pose2| {
        (
            (q.x_m / ROUTE_CELL_M).round() as i64,
            (q.y_m / ROUTE_CELL_M).round() as i64,
            (q.yaw_rad.sin().atan2(q.yaw_rad.cos()) / ROUTE_CELL_RAD).round() as i64,
        )
    };
    let mut seen = std::collections::HashSet::new();
    seen.insert(key(pose));
    let mut frontier: Vec<(Pose2, Vec<EscapeMove>, f64)> = vec![(*pose, Vec::new(), 0.0)];
    for _ in 0..ROUTE_DEPTH {
        let mut next: Vec<(Pose2, Vec<EscapeMove>, f64)> = Vec::new();
        let mut best: Option<(Vec<EscapeMove>, f64)> = None;
        for (from, route, spent) in &frontier {
            for duration_s in DURATIONS_S {
                for &(v, w) in &motions {
                    let Some(end) = drive(p, from, v, w, duration_s, &on_swept) else {
                        continue;
                    };
                    if !seen.insert(key(&end)) {
                        continue;
                    }
                    let mut longer = route.clone();
                    longer.push(EscapeMove {
                        v_mps: v,
                        omega_rad_s: w,
                        duration_s,
                        end,
                    });
                    let total = spent + duration_s;
                    if best.as_ref().is_some_and(|b| b.1 <= total) {
                        continue;
                    }
                    if follow_goes_on(p, &end) {
                        best = Some((longer, total));
                    } else {
                        next.push((end, longer, total));
                    }
                }
            }
        }
        if let Some((route, _)) = best {
            return Some(route);
        }
        let off_path = |q: &Pose2| {
            let (a, c) = p.leg.to_leg(q.x_m, q.y_m);
            (c - p.leg.offset_at(a)).abs()
        };
        next.sort_by(|a, b| off_path(&a.0).total_cmp(&off_path(&b.0)));
        next.truncate(ROUTE_FRONTIER);
        if next.is_empty() {
            return None;
        }
        frontier = next;
    }
    None
}

/// The motions an escape tries: forward and reverse, straight and arced both ways,
/// and turning in place both ways.
fn motions(p: &EscapeParams) -> Vec<(f64, f64)> {
    let mut motions: Vec<(f64, f64)> = Vec::new();
    for v in [-p.speed_mps, p.speed_mps] {
        for s in TURN_SHARES {
            motions.push((v, s * p.turn_rate_rad_s));
        }
    }
    motions.push((0.0, p.turn_rate_rad_s));
    motions.push((0.0, -p.turn_rate_rad_s));
    motions
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::planner::LegKind;

    fn leg(start: [f64; 2], end: [f64; 2]) -> Leg {
        Leg::new(LegKind::Connector, start, end, 1.0)
    }

    /// The agent's settings: the wheel check at 0.32 m and 0.5 s, 0.1 m/s, 0.3 rad/s.
    fn params<'a>(
        g: &'a RobotGeometry,
        hazards: &'a [[f64; 2]],
        leg: &'a Leg,
        planner: &'a PlannerConfig,
    ) -> EscapeParams<'a> {
        EscapeParams {
            geometry: g,
            hazards,
            radius_m: 0.32,
            horizon_s: 0.5,
            speed_mps: 0.1,
            turn_rate_rad_s: 0.3,
            leg,
            cruise_mps: 0.1,
            planner,
        }
    }

    #[test]
    fn a_robot_whose_turn_onto_its_leg_is_refused_backs_off_first_then_goes_on() {
        // Facing south, a leg heading east from under the robot, a keep-out to the
        // west: turning left in place swings the rear-right wheel toward it.
        let g = RobotGeometry::default();
        let pose = Pose2 {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: -std::f64::consts::FRAC_PI_2,
        };
        let hazards = [[-0.68, 0.0]];
        let leg = leg([-0.2, 0.0], [2.0, 0.0]);
        let planner = PlannerConfig::default();
        let p = params(&g, &hazards, &leg, &planner);
        assert!(
            !follow_goes_on(&p, &pose),
            "the plan's own move should be refused here"
        );
        let m = find_escape(&p, &pose, |_| true).expect("a way out");
        assert!(follow_goes_on(&p, &m.end), "{m:?}");
        // Every step of the motion kept the wheels clear or moving away.
        let end = drive(&p, &pose, m.v_mps, m.omega_rad_s, m.duration_s, &|_| true);
        assert_eq!(end, Some(m.end));
        // Nothing to go on with if the ground around it is not swept.
        assert_eq!(find_escape(&p, &pose, |_| false), None);
    }

    #[test]
    fn a_corridor_between_keep_outs_longer_than_one_motion_is_left_by_a_route() {
        // Facing north in a corridor between two pairs of keep-outs, 0.62 m each side:
        // every turn in place swings a wheel toward one of them, and the leg begins
        // past the corridor's far end, heading east. No single motion gets far enough
        // up the corridor for the turn onto the leg; two in a row do.
        let g = RobotGeometry::default();
        let pose = Pose2 {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        let hazards = [[-0.62, 0.0], [0.62, 0.0], [-0.62, 0.8], [0.62, 0.8]];
        let leg = leg([0.0, 1.8], [2.0, 1.8]);
        let planner = PlannerConfig::default();
        let p = params(&g, &hazards, &leg, &planner);
        assert!(
            !follow_goes_on(&p, &pose),
            "the plan's own move should be refused here"
        );
        assert_eq!(
            find_escape(&p, &pose, |_| true),
            None,
            "one motion should not do"
        );
        let route = find_escape_route(&p, &pose, |_| true).expect("a route out");
        assert!(route.len() >= 2, "{route:?}");
        // Each motion, driven from where the last one ended, passes the wheel check
        // and ends where the route says; the leg goes on from the last.
        let mut at = pose;
        for m in &route {
            let end = drive(&p, &at, m.v_mps, m.omega_rad_s, m.duration_s, &|_| true);
            assert_eq!(end, Some(m.end), "{route:?}");
            at = m.end;
        }
        assert!(follow_goes_on(&p, &at), "{route:?}");
        // A route where one motion does is that motion.
        let open = params(&g, &[], &leg, &planner);
        let short = find_escape_route(&open, &pose, |_| true).expect("a move");
        assert_eq!(short.len(), 1);
        // No ground swept, no route.
        assert_eq!(find_escape_route(&p, &pose, |_| false), None);
    }

    #[test]
    fn with_the_way_clear_the_shortest_motion_is_chosen() {
        let g = RobotGeometry::default();
        let pose = Pose2::default();
        let leg = leg([0.0, 0.0], [2.0, 0.0]);
        let planner = PlannerConfig::default();
        let p = params(&g, &[], &leg, &planner);
        let m = find_escape(&p, &pose, |_| true).expect("a move");
        assert_eq!(m.duration_s, DURATIONS_S[0]);
    }
}
