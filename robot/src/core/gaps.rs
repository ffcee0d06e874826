//! Filling the holes the coverage plan left: after the last lane, short extra
//! search lanes over the uncovered patches of the field.
//!
//! Holes come from detours around avoided alarms, from shape scans that turned
//! the robot, and from corners the lanes cannot reach. For each patch of
//! uncovered 5 cm cells (nearest first) a straight lane is placed so that the
//! head, reaching ahead of the body, sweeps across the patch: on a line through
//! it, or, where no such line fits (a long patch along the field's edge), along
//! the patch from a line beside it that the sweep still spans it from. A lane is only
//! used when its connector runs on ground the head has already swept, the body
//! stays inside the field, every wheel keeps clear of every hazard, and the
//! robot can turn in place at both ends; otherwise the next of eight headings
//! is tried, and a patch no heading reaches is left (and stays visible as
//! uncovered in the metrics).

use std::f64::consts::PI;

use demine_common::geometry::{Pose2, RobotGeometry};

use super::metrics::CoverageGrid;
use super::planner::{Leg, LegKind, SWEPT_BAND_MARGIN_M, clip_line, contains};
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
    /// How far to either side of the body's line the search sweep reaches (m).
    pub swept_half_m: f64,
    /// Heading tried first (rad): the lanes' direction.
    pub heading_rad: f64,
    /// Patches smaller than this many cells are left.
    pub min_cells: usize,
    /// Most patches visited.
    pub max_patches: usize,
}

/// Extra legs (connector, lane, connector, lane, ...) from `start` over the holes.
pub fn plan_gap_legs(cov: &CoverageGrid, start: [f64; 2], p: &GapParams) -> Vec<Leg> {
    let patches_of = cov;
    // The wheels may cross specks too small to be patches.
    let mut filled = cov.with_specks_filled(p.min_cells);
    let mut patches: Vec<Patch> = patches_of
        .uncovered_clusters(p.min_cells)
        .into_iter()
        .map(Patch::of)
        .collect();
    let mut legs = vec![];
    let mut here = start;
    let mut visited = 0;
    let mut ground = StandMap::new(&filled, p);
    while !patches.is_empty() && visited < p.max_patches {
        // Nearest patch next.
        let k = (0..patches.len())
            .min_by(|&i, &j| {
                let di = (patches[i].c[0] - here[0]).hypot(patches[i].c[1] - here[1]);
                let dj = (patches[j].c[0] - here[0]).hypot(patches[j].c[1] - here[1]);
                di.total_cmp(&dj)
            })
            .unwrap_or(0);
        let patch = patches.swap_remove(k);
        visited += 1;
        let reach = ground.distances_from(here);
        if let Some((b0, b1, via)) = lane_for_patch(&filled, here, &patch, p, &ground, &reach) {
            let mut from = here;
            for q in via.into_iter().chain(std::iter::once(b0)) {
                if (q[0] - from[0]).hypot(q[1] - from[1]) > 0.05 {
                    legs.push(Leg::new(LegKind::Connector, from, q, 1.0));
                    from = q;
                }
            }
            let plain = Leg::new(LegKind::Lane, b0, b1, 1.0);
            let (lo, hi) = band_for(&plain, &patch, p);
            let lane = plain.with_sweep_band(lo, hi);
            // Later connectors may cross what this lane will have swept by then.
            mark_swept_by(&mut filled, &lane, p);
            ground = StandMap::new(&filled, p);
            legs.push(lane);
            here = b1;
            // What the lane leaves of the patch is a patch of its own.
            let left: Vec<[f64; 2]> = patch
                .cells
                .iter()
                .copied()
                .filter(|q| filled.is_covered(q[0], q[1]) == Some(false))
                .collect();
            // Only where the lane swept a good part of it: a lane that barely
            // touched the patch would be planned again the same way.
            if left.len() >= p.min_cells && 4 * left.len() <= 3 * patch.cells.len() {
                patches.push(Patch::of(left));
            }
        }
    }
    legs
}

/// The band across `lane` (m, left positive) its head must sweep for `patch`: the
/// patch's cells to their edges, with a margin, and the wheels' tracks, which the head
/// sweeps ahead of them (held to what the search arc sweeps surely where it is
/// used, [`band_of`]). A narrower arc lets the base go faster (`search_speeds`).
fn band_for(lane: &Leg, patch: &Patch, p: &GapParams) -> (f64, f64) {
    let wheels = wheel_band_m(p);
    patch.cells.iter().fold((-wheels, wheels), |(lo, hi), q| {
        let (_, c) = lane.to_leg(q[0], q[1]);
        (lo.min(c - 0.05), hi.max(c + 0.05))
    })
}

/// Half the least band a gap lane sweeps (m): the wheels' tracks, with room to
/// spare. (Where the robot turns at the lane's end, the wheels' circle reaches
/// wider; that ground must have been swept before.)
fn wheel_band_m(p: &GapParams) -> f64 {
    p.geometry.track_width_m / 2.0 + 0.05
}

/// The band across `lane` the head surely sweeps: its own, or the full arc's.
fn band_of(lane: &Leg, p: &GapParams) -> (f64, f64) {
    let full = p.swept_half_m - SWEPT_BAND_MARGIN_M;
    lane.sweep_band_m()
        .map_or((-full, full), |(lo, hi)| (lo.max(-full), hi.min(full)))
}

/// Whether the head, sweeping as it searches, passes over `w` on `lane`: its band
/// across the body's line, from where the head begins to where, at any sweep
/// angle, it still reaches ahead of the body at the lane's end.
fn swept_by(lane: &Leg, p: &GapParams, w: [f64; 2]) -> bool {
    let (a, c) = lane.to_leg(w[0], w[1]);
    let (lo, hi) = band_of(lane, p);
    c >= lo && c <= hi && a >= p.reach_m && a <= lane.length_m() + 0.6 * p.reach_m
}

/// Marks in `cov` the ground `lane` sweeps (see [`swept_by`]).
fn mark_swept_by(cov: &mut CoverageGrid, lane: &Leg, p: &GapParams) {
    let (u, n) = lane.axes();
    let (a0, a1) = (p.reach_m, lane.length_m() + 0.6 * p.reach_m);
    let (lo, hi) = band_of(lane, p);
    let (na, nlo, nhi) = (
        ((a1 - a0) / 0.025).ceil() as i32,
        (lo / 0.025).ceil() as i32,
        (hi / 0.025).floor() as i32,
    );
    for i in 0..=na.max(0) {
        let a = (a0 + 0.025 * f64::from(i)).min(a1);
        for j in nlo..=nhi {
            let c = 0.025 * f64::from(j);
            let q = [
                lane.start[0] + a * u[0] + c * n[0],
                lane.start[1] + a * u[1] + c * n[1],
            ];
            cov.mark_disk(q[0], q[1], 0.03);
        }
    }
}

/// A gap lane: its start, its end, and the connector's waypoints before it.
type GapLane = ([f64; 2], [f64; 2], Vec<[f64; 2]>);

/// An uncovered patch: its centroid, its radius from there, its cells' centres.
struct Patch {
    c: [f64; 2],
    e: f64,
    cells: Vec<[f64; 2]>,
}

impl Patch {
    fn of(cells: Vec<[f64; 2]>) -> Self {
        let n = cells.len() as f64;
        let c = cells
            .iter()
            .fold([0.0, 0.0], |a, q| [a[0] + q[0] / n, a[1] + q[1] / n]);
        let e = cells
            .iter()
            .map(|q| (q[0] - c[0]).hypot(q[1] - c[1]))
            .fold(0.0, f64::max);
        Patch { c, e, cells }
    }
}

/// The eight headings a gap lane may take, relative to the plan's lanes.
const GAP_HEADINGS: [f64; 8] = [
    0.0,
    PI,
    0.5 * PI,
    -0.5 * PI,
    0.25 * PI,
    0.75 * PI,
    -0.25 * PI,
    -0.75 * PI,
];

/// The first of eight headings whose lane over `patch` is safe to reach from
/// `here`: (lane start, lane end, connector waypoints).
///
/// First the body's line runs through the patch's centre and the head across the
/// disc that holds it. Where no heading allows that (a long patch along the
/// field's edge, where the body may not go and the run-up does not fit), the
/// lane runs along the patch's own extent instead, from a line beside it as far
/// as the sweep still spans the patch.
fn lane_for_patch(
    cov: &CoverageGrid,
    here: [f64; 2],
    patch: &Patch,
    p: &GapParams,
    ground: &StandMap,
    reach: &[u32],
) -> Option<GapLane> {
    let (c, e) = (patch.c, patch.e);
    for rel in GAP_HEADINGS {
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
        if let Some(lane) = safe_lane(cov, here, b0, b1, p, ground, reach) {
            return Some(lane);
        }
    }
    for rel in GAP_HEADINGS {
        let h = p.heading_rad + rel;
        let (d, n) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
        let (mut a_lo, mut a_hi, mut x_lo, mut x_hi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for q in &patch.cells {
            let (dx, dy) = (q[0] - c[0], q[1] - c[1]);
            let (a, x) = (dx * d[0] + dy * d[1], dx * n[0] + dy * n[1]);
            (a_lo, a_hi, x_lo, x_hi) = (a_lo.min(a), a_hi.max(a), x_lo.min(x), x_hi.max(x));
        }
        let mid = (x_lo + x_hi) / 2.0;
        // Half the patch's width across the lane, to the cells' outer edges.
        let half = (x_hi - x_lo) / 2.0 + 0.025;
        // Lines 5 cm apart, nearest the patch's middle first.
        let room = p.swept_half_m - 0.05 - half;
        let steps = (room.max(0.0) / 0.05).floor() as i32;
        // The whole patch first; then, where something is in the way of that, a
        // metre of it at a time (what is left is planned again after the lane).
        let mut spans = vec![(a_lo, a_hi)];
        let mut lo = a_lo;
        while a_hi - a_lo > 1.0 && lo < a_hi - 0.2 {
            spans.push((lo, (lo + 1.0).min(a_hi)));
            lo += 0.5;
        }
        for (lo, hi) in spans {
            for k in (0..=2 * steps).map(|k| if k % 2 == 0 { k / 2 } else { -(k + 1) / 2 }) {
                let side = 0.05 * f64::from(k);
                let m = [c[0] + n[0] * (mid + side), c[1] + n[1] * (mid + side)];
                // Along the line, the body from where the head is 0.3 m short of the
                // span to 0.1 m past it, cut to the body area.
                let Some((t0, t1)) = clip_line(p.body_area, m, d) else {
                    continue;
                };
                let s0 = (lo - p.reach_m - 0.3).max(t0 + 0.01);
                let s1 = (hi + 0.1 - p.reach_m).min(t1 - 0.01);
                // The head must pass over at least 0.2 m of the patch.
                if s1.min(hi - p.reach_m) - s0.max(lo - p.reach_m) < 0.2 {
                    continue;
                }
                let b0 = [m[0] + d[0] * s0, m[1] + d[1] * s0];
                let b1 = [m[0] + d[0] * s1, m[1] + d[1] * s1];
                if let Some(lane) = safe_lane(cov, here, b0, b1, p, ground, reach) {
                    return Some(lane);
                }
            }
        }
    }
    None
}

/// The lane from `b0` to `b1` with its connector from `here`, if the body stays in
/// the field, it can turn at both ends, and its wheels keep to swept ground.
/// The connector is straight when its wheels stay on swept ground, else the
/// waypoints of a path over ground where the robot can stand and turn.
fn safe_lane(
    cov: &CoverageGrid,
    here: [f64; 2],
    b0: [f64; 2],
    b1: [f64; 2],
    p: &GapParams,
    ground: &StandMap,
    reach: &[u32],
) -> Option<GapLane> {
    if !(contains(p.body_area, b0[0], b0[1]) && contains(p.body_area, b1[0], b1[1])) {
        return None;
    }
    // At the lane's end, the ground its head swept on the way counts as swept: the
    // band either side of the line, from where the head began to where, at any
    // sweep angle, it still reaches ahead of the body at the end.
    let w = wheel_band_m(p);
    let lane = Leg::new(LegKind::Lane, b0, b1, 1.0).with_sweep_band(-w, w);
    if !(can_turn_at(cov, b0, p) && can_turn_at_or(cov, b1, p, |w| swept_by(&lane, p, w))) {
        return None;
    }
    // The connector only on swept ground; the lane's own wheel tracks are
    // swept by the head ahead of the body as it goes.
    if !body_path_ok(cov, b0, b1, p, true) {
        return None;
    }
    if body_path_ok(cov, here, b0, p, false) {
        return Some((b0, b1, vec![]));
    }
    // Every run of the path is held to the straight connector's own test.
    let via = ground.path(reach, here, b0)?;
    let mut stops = vec![here];
    stops.extend(via.iter().copied());
    stops.push(b0);
    stops
        .windows(2)
        .all(|w| body_path_ok(cov, w[0], w[1], p, false))
        .then_some((b0, b1, via))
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
    let mut entered = false;
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let pose = Pose2 {
            x_m: a[0] + (b[0] - a[0]) * t,
            y_m: a[1] + (b[1] - a[1]) * t,
            yaw_rad: yaw,
        };
        // A path may start outside the body area (the robot stands at a lane's
        // end) but, once in, stays in.
        if contains(p.body_area, pose.x_m, pose.y_m) {
            entered = true;
        } else if entered || s == steps {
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
            if !(swept || (head_leads && s > 0)) {
                return false;
            }
        }
    }
    true
}

/// Turning in place at `q`: the wheels' circle on swept ground, clear of hazards.
fn can_turn_at(cov: &CoverageGrid, q: [f64; 2], p: &GapParams) -> bool {
    can_turn_at_or(cov, q, p, |_| false)
}

/// [`can_turn_at`], counting as swept also the ground `swept_by_then` says is.
fn can_turn_at_or(
    cov: &CoverageGrid,
    q: [f64; 2],
    p: &GapParams,
    swept_by_then: impl Fn([f64; 2]) -> bool,
) -> bool {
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
        let w = [q[0] + r * a.cos(), q[1] + r * a.sin()];
        cov.is_covered(w[0], w[1]) == Some(true) || swept_by_then(w)
    })
}

/// Where the body may stand with any heading: a lattice over the body area
/// (and a margin round it) whose nodes have every point of the wheels' turning circle on swept ground
/// and clear of every hazard. Connectors run from node to node on it.
struct StandMap {
    lo: [f64; 2],
    step: f64,
    nx: usize,
    ny: usize,
    free: Vec<bool>,
}

impl StandMap {
    const STEP_M: f64 = 0.05;

    fn new(cov: &CoverageGrid, p: &GapParams) -> Self {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for q in p.body_area {
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let step = Self::STEP_M;
        // Room round the body area for where the robot stands at lane ends.
        for k in 0..2 {
            lo[k] -= 0.5;
            hi[k] += 0.5;
        }
        if !(lo[0].is_finite() && hi[0].is_finite() && lo[1].is_finite() && hi[1].is_finite()) {
            return Self {
                lo: [0.0; 2],
                step,
                nx: 0,
                ny: 0,
                free: vec![],
            };
        }
        let nx = (((hi[0] - lo[0]) / step).ceil() as usize + 1).min(4000);
        let ny = (((hi[1] - lo[1]) / step).ceil() as usize + 1).min(4000);
        let mut free = vec![false; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let q = [lo[0] + step * i as f64, lo[1] + step * j as f64];
                // Swept ground lies inside the field, so the wheels do too.
                free[j * nx + i] = can_turn_at(cov, q, p);
            }
        }
        Self {
            lo,
            step,
            nx,
            ny,
            free,
        }
    }

    fn node(&self, q: [f64; 2]) -> Option<usize> {
        let i = ((q[0] - self.lo[0]) / self.step).round();
        let j = ((q[1] - self.lo[1]) / self.step).round();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny)
            .then(|| j as usize * self.nx + i as usize)
    }

    fn at(&self, k: usize) -> [f64; 2] {
        [
            self.lo[0] + self.step * (k % self.nx) as f64,
            self.lo[1] + self.step * (k / self.nx) as f64,
        ]
    }

    fn is_free(&self, q: [f64; 2]) -> bool {
        self.node(q).is_some_and(|k| self.free[k])
    }

    /// Steps (8-connected) from `from` to every node; `u32::MAX` where unreachable.
    /// The start node itself need not be free: the robot stands there already.
    fn distances_from(&self, from: [f64; 2]) -> Vec<u32> {
        let mut dist = vec![u32::MAX; self.free.len()];
        let Some(s) = self.node(from) else {
            return dist;
        };
        dist[s] = 0;
        let mut queue = std::collections::VecDeque::from([s]);
        while let Some(k) = queue.pop_front() {
            let (i, j) = ((k % self.nx) as i64, (k / self.nx) as i64);
            for (di, dj) in NEIGHBOURS {
                let (a, b) = (i + di, j + dj);
                if a < 0 || b < 0 || a >= self.nx as i64 || b >= self.ny as i64 {
                    continue;
                }
                let n = b as usize * self.nx + a as usize;
                if self.free[n] && dist[n] == u32::MAX {
                    dist[n] = dist[k] + 1;
                    queue.push_back(n);
                }
            }
        }
        dist
    }

    /// Waypoints (without `from` and `to`) of a path to `to`, cut into the
    /// fewest straight runs that stay on free ground.
    fn path(&self, dist: &[u32], from: [f64; 2], to: [f64; 2]) -> Option<Vec<[f64; 2]>> {
        let mut k = self.node(to)?;
        if dist.get(k).is_none_or(|d| *d == u32::MAX) {
            return None;
        }
        // Walk downhill from the goal back to the start.
        let mut nodes = vec![k];
        while dist[k] > 0 {
            let (i, j) = ((k % self.nx) as i64, (k / self.nx) as i64);
            let next = NEIGHBOURS.iter().find_map(|(di, dj)| {
                let (a, b) = (i + di, j + dj);
                if a < 0 || b < 0 || a >= self.nx as i64 || b >= self.ny as i64 {
                    return None;
                }
                let n = b as usize * self.nx + a as usize;
                (dist[n] == dist[k] - 1).then_some(n)
            })?;
            k = next;
            nodes.push(k);
        }
        nodes.reverse();
        let points: Vec<[f64; 2]> = std::iter::once(from)
            .chain(nodes.iter().skip(1).map(|&n| self.at(n)))
            .chain(std::iter::once(to))
            .collect();
        let mut via = vec![];
        let mut anchor = 0;
        while anchor + 1 < points.len() {
            let mut far = anchor + 1;
            while far + 1 < points.len() && self.straight_free(points[anchor], points[far + 1]) {
                far += 1;
            }
            if far + 1 < points.len() {
                via.push(points[far]);
            }
            anchor = far;
        }
        Some(via)
    }

    fn straight_free(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let n = ((b[0] - a[0]).hypot(b[1] - a[1]) / (self.step / 2.0)).ceil() as usize;
        (1..=n.max(1)).all(|s| {
            let t = s as f64 / n.max(1) as f64;
            self.is_free([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t])
        })
    }
}

const NEIGHBOURS: [(i64, i64); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

#[cfg(test)]
mod tests {
    use super::*;

    /// The gap planner's inputs for the tests: 0.32 m clearance, the head 1.1 m ahead
    /// of the body, a sweep reaching 0.83 m to either side.
    fn test_params<'a>(
        g: &'a RobotGeometry,
        body: &'a [[f64; 2]],
        hazards: &'a [[f64; 2]],
        heading_rad: f64,
    ) -> GapParams<'a> {
        GapParams {
            geometry: g,
            body_area: body,
            hazards,
            clearance_m: 0.32,
            reach_m: 1.1,
            swept_half_m: 0.83,
            heading_rad,
            min_cells: 4,
            max_patches: 10,
        }
    }

    fn square(h: f64) -> Vec<[f64; 2]> {
        vec![[-h, -h], [h, -h], [h, h], [-h, h]]
    }

    /// A coverage grid over `field` (a square of half-side `h`) with the cells
    /// whose centres pass `swept` marked covered.
    fn swept_where(h: f64, swept: impl Fn(f64, f64) -> bool) -> CoverageGrid {
        let mut cov = CoverageGrid::new(&square(h), 0.05);
        let n = (2.0 * h / 0.05).round() as usize;
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (-h + 0.05 * i as f64 + 0.025, -h + 0.05 * j as f64 + 0.025);
                if swept(x, y) {
                    cov.mark_disk(x, y, 0.01);
                }
            }
        }
        cov
    }

    /// Everything swept but a 30 cm hole at (1, 1): the gap lane planned over it.
    fn lane_over_a_small_hole(p: &GapParams) -> Leg {
        let cov = swept_where(3.0, |x, y| (x - 1.0).hypot(y - 1.0) > 0.15);
        plan_gap_legs(&cov, [-2.0, -2.0], p)
            .into_iter()
            .find(|l| l.kind == LegKind::Lane)
            .expect("a lane over the hole")
    }

    #[test]
    fn a_hole_in_swept_ground_gets_a_lane_whose_head_crosses_it() {
        let g = RobotGeometry::default();
        let body = square(2.5);
        let lane = lane_over_a_small_hole(&test_params(&g, &body, &[], 0.0));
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
    fn a_small_holes_lane_sweeps_the_hole_and_its_wheel_tracks_and_no_more() {
        let g = RobotGeometry::default();
        let body = square(2.5);
        let p = test_params(&g, &body, &[], 0.0);
        let lane = &lane_over_a_small_hole(&p);
        let (lo, hi) = lane.sweep_band_m().expect("a band");
        // The band holds the hole and the wheels' tracks, and is narrower than the
        // full arc's 0.68 m to either side.
        let (_, c) = lane.to_leg(1.0, 1.0);
        assert!(
            lo <= c - 0.15 && hi >= c + 0.15,
            "hole at {c:.2}, band {lo:.2}..{hi:.2}"
        );
        let wheels = g.track_width_m / 2.0;
        assert!(lo <= -wheels && hi >= wheels, "band {lo:.2}..{hi:.2}");
        assert!(hi - lo < 2.0 * 0.68 - 0.4, "band {lo:.2}..{hi:.2}");
        // What later connectors may count as swept by it is its band, no wider.
        let mut by_then = CoverageGrid::new(&square(3.0), 0.05);
        mark_swept_by(&mut by_then, lane, &p);
        let a = 0.5 * (p.reach_m + lane.length_m() + 0.6 * p.reach_m);
        for (cross, swept) in [
            (0.0, true),
            (0.5 * (lo + hi), true),
            (hi + 0.1, false),
            (lo - 0.1, false),
        ] {
            let q = lane.to_field(a, cross);
            assert_eq!(
                by_then.is_covered(q[0], q[1]),
                Some(swept),
                "at {cross:.2} across"
            );
        }
    }

    #[test]
    fn no_lane_drives_the_wheels_near_a_hazard_or_onto_unswept_ground() {
        let g = RobotGeometry::default();
        // Only a strip around y = 0 is swept; the hole sits in it at x = 1.
        let cov = swept_where(3.0, |x, y| y.abs() < 0.8 && (x - 1.0).hypot(y) > 0.15);
        let body = square(2.5);
        // A hazard right where the eastward lane's body would stop.
        let hazards = [[-0.2, 0.0]];
        let p = test_params(&g, &body, &hazards, 0.0);
        // Connectors on ground swept before or by the lanes driven before them.
        let mut by_then = cov.clone();
        for leg in plan_gap_legs(&cov, [-2.0, 0.0], &p) {
            let lane = leg.kind == LegKind::Lane;
            assert!(
                body_path_ok(&by_then, leg.start, leg.end, &p, lane),
                "{leg:?}"
            );
            if lane {
                mark_swept_by(&mut by_then, &leg, &p);
            }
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

    #[test]
    fn a_hole_behind_unswept_ground_is_reached_round_it_on_swept_ground() {
        let g = RobotGeometry::default();
        // Swept: a band along y = -2 and a band along x = 2 (an L); the hole
        // sits in the x = 2 band at y = 1.5. A straight run from (-2.5, -2) to
        // the hole crosses the unswept middle.
        let cov = swept_where(4.0, |x, y| {
            let band = (y + 2.0).abs() < 1.2 || (x - 2.0).abs() < 1.2;
            band && (x - 2.0).hypot(y - 1.5) > 0.15
        });
        let body = square(3.5);
        let p = test_params(&g, &body, &[], 0.5 * PI);
        let start = [-2.5, -2.0];
        let legs = plan_gap_legs(&cov, start, &p);
        assert!(
            legs.iter().any(|l| l.kind == LegKind::Lane),
            "no lane: {legs:?}"
        );
        assert!(
            legs.iter().filter(|l| l.kind == LegKind::Connector).count() >= 2,
            "expected a bent connector: {legs:?}"
        );
        assert!((legs[0].start[0] - start[0]).hypot(legs[0].start[1] - start[1]) < 1e-9);
        for w in legs.windows(2) {
            assert!((w[0].end[0] - w[1].start[0]).hypot(w[0].end[1] - w[1].start[1]) < 1e-9);
        }
        // Every connector on ground swept before or by the lanes driven before it.
        let mut by_then = cov.clone();
        for leg in &legs {
            let lane = leg.kind == LegKind::Lane;
            assert!(
                body_path_ok(&by_then, leg.start, leg.end, &p, lane),
                "{leg:?}"
            );
            if lane {
                mark_swept_by(&mut by_then, leg, &p);
            }
        }
    }

    #[test]
    fn a_long_hole_along_the_fields_edge_is_swept_from_a_line_beside_it() {
        let g = RobotGeometry::default();
        // A field 5 m by 2.5 m whose body area keeps 0.75 m from its edges (1 m
        // across): a hole 1.6 m long and 0.25 m deep runs along the north edge, 0.2 m
        // inside it. No body line through it fits and a lane heading north would
        // need more run-up than the field has; a lane along it, further in, sweeps it.
        let hole = |x: f64, y: f64| (-0.5..1.1).contains(&x) && (0.8..1.05).contains(&y);
        let mut cov = CoverageGrid::new(
            &[[-2.5, -1.25], [2.5, -1.25], [2.5, 1.25], [-2.5, 1.25]],
            0.05,
        );
        for i in 0..100 {
            for j in 0..50 {
                let (x, y) = (
                    -2.5 + 0.05 * i as f64 + 0.025,
                    -1.25 + 0.05 * j as f64 + 0.025,
                );
                if !hole(x, y) {
                    cov.mark_disk(x, y, 0.01);
                }
            }
        }
        let body = vec![[-1.75, -0.5], [1.75, -0.5], [1.75, 0.5], [-1.75, 0.5]];
        let p = test_params(&g, &body, &[], 0.0);
        let legs = plan_gap_legs(&cov, [-1.7, 0.45], &p);
        let lane = legs
            .iter()
            .find(|l| l.kind == LegKind::Lane)
            .expect("a lane beside the hole");
        for q in [lane.start, lane.end] {
            assert!(contains(&body, q[0], q[1]), "{q:?} outside the body area");
        }
        // Every cell of the hole is within the sweep's reach of the body's line and
        // passed by the head (reaching 1.1 m ahead) between the lane's ends.
        for (x, y) in [(-0.48, 0.82), (-0.48, 1.03), (1.08, 0.82), (1.08, 1.03)] {
            let (a, c) = lane.to_leg(x, y);
            assert!(c.abs() <= 0.83, "({x}, {y}) {c:.2} m off the body's line");
            assert!(
                a >= 1.1 - 0.05 && a <= lane.length_m() + 1.1 + 0.05,
                "({x}, {y}) at {a:.2} m along, the lane is {:.2} m",
                lane.length_m()
            );
        }
    }
}
