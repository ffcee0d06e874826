//! Filling the holes the coverage plan left: after the last lane, short extra
//! search lanes over the uncovered patches of the field.
//!
//! Holes come from detours around avoided alarms, from shape scans that turned
//! the robot, and from corners the lanes cannot reach. For each patch of
//! uncovered 5 cm cells (nearest first) a straight lane is placed so that the
//! head, reaching ahead of the body, sweeps across the patch. A lane is only
//! used when its connector runs on ground the head has already swept, the body
//! stays inside the field, every wheel keeps clear of every hazard, and the
//! robot can turn in place at both ends; otherwise the next of eight headings
//! is tried, and a patch no heading reaches is left (and stays visible as
//! uncovered in the metrics).

use std::f64::consts::PI;

use demine_common::geometry::{Pose2, RobotGeometry};

use super::metrics::CoverageGrid;
use super::planner::{Leg, LegKind, contains};
use super::safety::wheel_points;

/// Inputs of the gap planner.
#[derive(Debug, Clone, Copy)]
pub struct GapParams<'a> {
    pub geometry: &'a RobotGeometry,
    /// Where the body centre may go (the field inset by the footprint).
    pub body_area: &'a [[f64; 2]],
    /// Hazards the wheels must keep clear of.
    pub hazards: &'a [[f64; 2]],
    /// Least wheel-to-hazard distance (m).
    pub clearance_m: f64,
    /// Horizontal distance from the body centre to the middle coil (m).
    pub reach_m: f64,
    /// Heading tried first (rad): the lanes' direction.
    pub heading_rad: f64,
    /// Patches smaller than this many cells are left.
    pub min_cells: usize,
    /// Most patches visited.
    pub max_patches: usize,
}

/// Extra legs (connector, lane, connector, lane, ...) from `start` over the holes.
pub fn plan_gap_legs(cov: &CoverageGrid, start: [f64; 2], p: &GapParams) -> Vec<Leg> {
    let mut patches: Vec<([f64; 2], f64)> = cov
        .uncovered_clusters(p.min_cells)
        .into_iter()
        .map(|cells| {
            let n = cells.len() as f64;
            let c = cells
                .iter()
                .fold([0.0, 0.0], |a, q| [a[0] + q[0] / n, a[1] + q[1] / n]);
            let e = cells
                .iter()
                .map(|q| (q[0] - c[0]).hypot(q[1] - c[1]))
                .fold(0.0, f64::max);
            (c, e)
        })
        .collect();
    let mut legs = vec![];
    let mut here = start;
    let mut visited = 0;
    while !patches.is_empty() && visited < p.max_patches {
        // Nearest patch next.
        let k = (0..patches.len())
            .min_by(|&i, &j| {
                let di = (patches[i].0[0] - here[0]).hypot(patches[i].0[1] - here[1]);
                let dj = (patches[j].0[0] - here[0]).hypot(patches[j].0[1] - here[1]);
                di.total_cmp(&dj)
            })
            .unwrap_or(0);
        let (c, e) = patches.swap_remove(k);
        visited += 1;
        if let Some((b0, b1)) = lane_for_patch(cov, here, c, e, p) {
            if (b0[0] - here[0]).hypot(b0[1] - here[1]) > 0.05 {
                legs.push(Leg::new(LegKind::Connector, here, b0, 1.0));
            }
            legs.push(Leg::new(LegKind::Lane, b0, b1, 1.0));
            here = b1;
        }
    }
    legs
}

/// The first of eight headings whose lane over the patch at `c` (radius `e`)
/// is safe to reach from `here`: (lane start, lane end).
fn lane_for_patch(
    cov: &CoverageGrid,
    here: [f64; 2],
    c: [f64; 2],
    e: f64,
    p: &GapParams,
) -> Option<([f64; 2], [f64; 2])> {
    let order = [
        0.0,
        PI,
        0.5 * PI,
        -0.5 * PI,
        0.25 * PI,
        0.75 * PI,
        -0.25 * PI,
        -0.75 * PI,
    ];
    for rel in order {
        let h = p.heading_rad + rel;
        let d = [h.cos(), h.sin()];
        // The head starts 0.3 m short of the patch and ends 0.1 m past it.
        let b0 = [
            c[0] - d[0] * (p.reach_m + e + 0.3),
            c[1] - d[1] * (p.reach_m + e + 0.3),
        ];
        let b1 = [
            c[0] + d[0] * (e + 0.1 - p.reach_m),
            c[1] + d[1] * (e + 0.1 - p.reach_m),
        ];
        if !(contains(p.body_area, b0[0], b0[1]) && contains(p.body_area, b1[0], b1[1])) {
            continue;
        }
        let turn_ok = |q: [f64; 2]| can_turn_at(cov, q, p);
        if !(turn_ok(b0) && turn_ok(b1)) {
            continue;
        }
        // The connector only on swept ground; the lane's own wheel tracks are
        // swept by the head ahead of the body as it goes.
        if body_path_ok(cov, here, b0, p, false) && body_path_ok(cov, b0, b1, p, true) {
            return Some((b0, b1));
        }
    }
    None
}

/// The body driven straight from `a` to `b`: inside the field, every wheel on
/// swept ground (unless `head_leads`) and clear of every hazard.
fn body_path_ok(
    cov: &CoverageGrid,
    a: [f64; 2],
    b: [f64; 2],
    p: &GapParams,
    head_leads: bool,
) -> bool {
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
    let steps = (len / 0.05).ceil().max(1.0) as usize;
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let pose = Pose2 {
            x_m: a[0] + (b[0] - a[0]) * t,
            y_m: a[1] + (b[1] - a[1]) * t,
            yaw_rad: yaw,
        };
        if !contains(p.body_area, pose.x_m, pose.y_m) {
            return false;
        }
        for w in wheel_points(p.geometry, &pose) {
            if p.hazards
                .iter()
                .any(|h| (w[0] - h[0]).hypot(w[1] - h[1]) < p.clearance_m)
            {
                return false;
            }
            let swept = cov.is_covered(w[0], w[1]) == Some(true);
            if !swept && !(head_leads && s > 0) {
                return false;
            }
        }
    }
    true
}

/// Turning in place at `q`: the wheels' circle on swept ground, clear of hazards.
fn can_turn_at(cov: &CoverageGrid, q: [f64; 2], p: &GapParams) -> bool {
    let g = p.geometry;
    let r = (g.wheelbase_m / 2.0).hypot(g.track_width_m / 2.0);
    if p.hazards
        .iter()
        .any(|h| (q[0] - h[0]).hypot(q[1] - h[1]) < r + p.clearance_m)
    {
        return false;
    }
    (0..16).all(|k| {
        let a = k as f64 * PI / 8.0;
        cov.is_covered(q[0] + r * a.cos(), q[1] + r * a.sin()) == Some(true)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(h: f64) -> Vec<[f64; 2]> {
        vec![[-h, -h], [h, -h], [h, h], [-h, h]]
    }

    #[test]
    fn a_hole_in_swept_ground_gets_a_lane_whose_head_crosses_it() {
        let g = RobotGeometry::default();
        let field = square(3.0);
        let mut cov = CoverageGrid::new(&field, 0.05);
        // Everything swept but a 30 cm hole at (1, 1).
        for i in 0..120 {
            for j in 0..120 {
                let (x, y) = (
                    -3.0 + 0.05 * i as f64 + 0.025,
                    -3.0 + 0.05 * j as f64 + 0.025,
                );
                if (x - 1.0).hypot(y - 1.0) > 0.15 {
                    cov.mark_disk(x, y, 0.01);
                }
            }
        }
        let body = square(2.5);
        let p = GapParams {
            geometry: &g,
            body_area: &body,
            hazards: &[],
            clearance_m: 0.32,
            reach_m: 1.1,
            heading_rad: 0.0,
            min_cells: 4,
            max_patches: 10,
        };
        let legs = plan_gap_legs(&cov, [-2.0, -2.0], &p);
        let lane = legs
            .iter()
            .find(|l| l.kind == LegKind::Lane)
            .expect("a lane over the hole");
        // The head (reach ahead of the body) passes over the hole's centre.
        let (u, _) = lane.axes();
        let head_end = [lane.end[0] + 1.1 * u[0], lane.end[1] + 1.1 * u[1]];
        let head_start = [lane.start[0] + 1.1 * u[0], lane.start[1] + 1.1 * u[1]];
        let (a0, c0) = {
            let l = Leg::new(LegKind::Lane, head_start, head_end, 1.0);
            l.to_leg(1.0, 1.0)
        };
        assert!(c0.abs() < 0.05, "hole {c0:.2} m off the head's line");
        assert!(
            a0 > 0.0 && a0 < lane.length_m(),
            "hole not between the head's ends"
        );
    }

    #[test]
    fn no_lane_drives_the_wheels_near_a_hazard_or_onto_unswept_ground() {
        let g = RobotGeometry::default();
        let field = square(3.0);
        let mut cov = CoverageGrid::new(&field, 0.05);
        // Only a strip around y = 0 is swept; the hole sits in it at x = 1.
        for i in 0..120 {
            for j in 0..120 {
                let (x, y) = (
                    -3.0 + 0.05 * i as f64 + 0.025,
                    -3.0 + 0.05 * j as f64 + 0.025,
                );
                if y.abs() < 0.8 && (x - 1.0).hypot(y) > 0.15 {
                    cov.mark_disk(x, y, 0.01);
                }
            }
        }
        let body = square(2.5);
        // A hazard right where the eastward lane's body would stop.
        let hazards = [[-0.2, 0.0]];
        let p = GapParams {
            geometry: &g,
            body_area: &body,
            hazards: &hazards,
            clearance_m: 0.32,
            reach_m: 1.1,
            heading_rad: 0.0,
            min_cells: 4,
            max_patches: 10,
        };
        for leg in plan_gap_legs(&cov, [-2.0, 0.0], &p) {
            assert!(body_path_ok(
                &cov,
                leg.start,
                leg.end,
                &p,
                leg.kind == LegKind::Lane
            ));
            let yaw = leg.heading_rad();
            for t in [0.0, 0.5, 1.0] {
                let pose = Pose2 {
                    x_m: leg.start[0] + (leg.end[0] - leg.start[0]) * t,
                    y_m: leg.start[1] + (leg.end[1] - leg.start[1]) * t,
                    yaw_rad: yaw,
                };
                for w in wheel_points(&g, &pose) {
                    assert!((w[0] + 0.2).hypot(w[1]) >= 0.32, "wheel at {w:?}");
                }
            }
        }
    }
}
