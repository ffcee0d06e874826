//! Coverage planning over the field polygon and path following.
//!
//! The plan is a list of straight [`Leg`]s: an approach from the start pose, a
//! perimeter lap inset from the field edge (it covers the headlands, where a lane
//! start cannot reach because the head is ahead of the body), then boustrophedon
//! lanes along the field's longest edge with connectors between their ends.
//! Lanes are spaced by the swept width minus an overlap and never wider than
//! `max_lane_spacing_m`, so the hole a detour leaves beside a keep-out zone is
//! covered by the neighbouring lane.
//!
//! A leg is a base line plus a lateral offset profile `o(a)` along it: each
//! keep-out zone near the line adds a trapezoidal detour that shifts the base
//! just far enough that the wheels clear the zone, on the side away from it.
//! [`follow_leg`] is pure pursuit on that profile; progress is the along-track
//! coordinate `a`, so re-planning a leg never loses the robot's place.
//!
//! The field polygon is taken as convex (its inset and the lane clipping assume
//! it); corners may be given in either orientation.

use std::f64::consts::PI;

use demine_common::geometry::{Pose2, RobotGeometry};
use serde::{Deserialize, Serialize};

/// Planner parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerConfig {
    /// Coil footprint radius used for the swept width (m).
    pub coil_footprint_radius_m: f64,
    /// Overlap between neighbouring lanes' swept bands (m).
    pub lane_overlap_m: f64,
    /// Upper bound of the lane spacing (m).
    pub max_lane_spacing_m: f64,
    /// Perimeter lap: body origin inset from the field edge (m).
    pub perimeter_inset_m: f64,
    /// Lane ends: body origin inset from the field edge (m).
    pub lane_end_inset_m: f64,
    /// Keep-out radius around an avoided alarm, measured to wheel contact points (m).
    pub keep_out_radius_m: f64,
    /// Planning margin added to the keep-out radius (m).
    pub keep_out_margin_m: f64,
    /// Length of a detour's ramps (m).
    pub detour_ramp_m: f64,
    /// Pure pursuit lookahead (m).
    pub lookahead_m: f64,
    /// Heading error beyond which the base turns in place (rad).
    pub turn_in_place_rad: f64,
    /// Turn-in-place rate (rad/s).
    pub turn_rate_rad_s: f64,
    /// Connector speed (m/s): they run over ground already covered.
    pub connector_speed_mps: f64,
    /// Lanes run along this field-frame heading (degrees counter-clockwise from
    /// +x) instead of along the field's longest edge: a fleet sharing a field cut
    /// into cells keeps one lane direction in all of them.
    pub lane_heading_deg: Option<f64>,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            coil_footprint_radius_m: 0.1,
            lane_overlap_m: 0.3,
            max_lane_spacing_m: 1.0,
            perimeter_inset_m: 0.75,
            lane_end_inset_m: 0.62,
            keep_out_radius_m: 0.3,
            keep_out_margin_m: 0.12,
            detour_ramp_m: 1.0,
            lookahead_m: 0.35,
            turn_in_place_rad: 0.2,
            turn_rate_rad_s: 0.4,
            connector_speed_mps: 0.15,
            lane_heading_deg: None,
        }
    }
}

/// What a leg is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LegKind {
    /// From the start pose to the perimeter (swept, at search speed).
    Approach,
    /// The perimeter lap (swept, at search speed).
    Perimeter,
    /// A boustrophedon lane (swept, at search speed).
    Lane,
    /// Between lane ends, over covered ground.
    Connector,
}

/// A keep-out zone around an alarm that must not be driven over.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KeepOut {
    pub alarm_id: u64,
    pub x_m: f64,
    pub y_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Detour {
    along_m: f64,
    offset_m: f64,
    half_m: f64,
    ramp_m: f64,
}

impl Detour {
    fn envelope(&self, a: f64) -> f64 {
        let d = (a - self.along_m).abs();
        if d <= self.half_m {
            self.offset_m
        } else if d < self.half_m + self.ramp_m {
            self.offset_m * (1.0 - (d - self.half_m) / self.ramp_m)
        } else {
            0.0
        }
    }
}

/// One straight leg of the plan with its detours.
#[derive(Debug, Clone, PartialEq)]
pub struct Leg {
    pub kind: LegKind,
    pub start: [f64; 2],
    pub end: [f64; 2],
    /// Sign of the side of the next lane in the leg's frame (+1 left of travel).
    pub next_side: f64,
    detours: Vec<Detour>,
    /// The band across the leg (m, left of travel positive) its head must sweep,
    /// where that is less than the full search arc: a gap lane over a small patch.
    sweep_band_m: Option<(f64, f64)>,
}

impl Leg {
    pub fn new(kind: LegKind, start: [f64; 2], end: [f64; 2], next_side: f64) -> Self {
        Self {
            kind,
            start,
            end,
            next_side,
            detours: vec![],
            sweep_band_m: None,
        }
    }

    /// The leg with its head's sweep held to the band from `lo` to `hi` across it
    /// (m, left of travel positive; `lo` < 0 < `hi`).
    pub fn with_sweep_band(mut self, lo: f64, hi: f64) -> Self {
        self.sweep_band_m = Some((lo.min(0.0), hi.max(0.0)));
        self
    }

    /// The band across the leg its head must sweep, if held to less than the arc.
    pub fn sweep_band_m(&self) -> Option<(f64, f64)> {
        self.sweep_band_m
    }

    pub fn length_m(&self) -> f64 {
        (self.end[0] - self.start[0]).hypot(self.end[1] - self.start[1])
    }

    /// Unit direction and left normal.
    pub fn axes(&self) -> ([f64; 2], [f64; 2]) {
        let l = self.length_m().max(1e-9);
        let u = [
            (self.end[0] - self.start[0]) / l,
            (self.end[1] - self.start[1]) / l,
        ];
        (u, [-u[1], u[0]])
    }

    pub fn heading_rad(&self) -> f64 {
        let (u, _) = self.axes();
        u[1].atan2(u[0])
    }

    /// Along-track and cross-track coordinates of a field point.
    pub fn to_leg(&self, x: f64, y: f64) -> (f64, f64) {
        let (u, n) = self.axes();
        let (dx, dy) = (x - self.start[0], y - self.start[1]);
        (dx * u[0] + dy * u[1], dx * n[0] + dy * n[1])
    }

    /// Field point at along `a` and cross `c`.
    pub fn to_field(&self, a: f64, c: f64) -> [f64; 2] {
        let (u, n) = self.axes();
        [
            self.start[0] + a * u[0] + c * n[0],
            self.start[1] + a * u[1] + c * n[1],
        ]
    }

    /// Lateral offset of the path at along `a`: the largest detour there.
    pub fn offset_at(&self, a: f64) -> f64 {
        // The widest shift to each side; where detours to opposite sides meet
        // (only ever on their ramps, see `set_keep_outs`) the two add, so the path
        // crosses the line smoothly instead of jumping from one side to the other.
        let (left, right) = self
            .detours
            .iter()
            .map(|d| d.envelope(a))
            .fold((0.0f64, 0.0f64), |(l, r), e| (l.max(e), r.min(e)));
        left + right
    }

    /// True where a detour shifts the path.
    pub fn in_detour(&self, a: f64) -> bool {
        self.offset_at(a).abs() > 0.02
    }

    /// Rebuilds the detours for these keep-out zones.
    pub fn set_keep_outs(
        &mut self,
        keep_outs: &[KeepOut],
        geometry: &RobotGeometry,
        cfg: &PlannerConfig,
    ) {
        self.detours.clear();
        let need = geometry.track_width_m / 2.0 + cfg.keep_out_radius_m + cfg.keep_out_margin_m;
        let half = cfg.keep_out_radius_m + cfg.keep_out_margin_m + geometry.wheelbase_m / 2.0 + 0.1;
        let len = self.length_m();
        let reach = half + cfg.detour_ramp_m;
        // Every keep-out in leg coordinates; those the plain line passes too
        // close to need a detour.
        let all: Vec<(f64, f64)> = keep_outs
            .iter()
            .map(|k| self.to_leg(k.x_m, k.y_m))
            .collect();
        let mut near: Vec<usize> = (0..all.len())
            .filter(|&i| {
                let (a, c) = all[i];
                a >= -reach && a <= len + reach && c.abs() < need
            })
            .collect();
        near.sort_by(|&p, &q| all[p].0.total_cmp(&all[q].0));
        // Keep-outs whose detours would overlap form one cluster: one side for all
        // of them, far enough from every one (two detours to opposite sides would
        // cross between them). A keep-out off the line that the shifted path (or
        // its ramps) would pass too close to joins the cluster's side choice, so
        // a detour never swerves onto an alarm found from a neighbouring lane.
        let wheel_reach = geometry.wheelbase_m / 2.0 + 0.1;
        let mut assigned = vec![false; all.len()];
        let mut i = 0;
        while i < near.len() {
            if assigned[near[i]] {
                i += 1;
                continue;
            }
            // Keep-outs whose detours overlap share a side. A cluster whose shift
            // grows wider than any of its keep-outs needs alone (keep-outs on both
            // sides of the line push it out and out) is cut where two of them
            // lie so far apart that their detours' flat parts are a ramp apart:
            // each part then takes its own side, and where two to opposite sides
            // meet, the path ramps from one across the line to the other (a
            // flat part never overlaps the other's ramp, so every keep-out keeps
            // its full clearance). Without the cut one such cluster shifted a
            // whole 8.5 m leg 1.7 m, into the next robot's strip.
            let split_gap = 2.0 * half + cfg.detour_ramp_m;
            let gap = |k: usize| all[near[k]].0 - all[near[k - 1]].0;
            let mut end = near.len();
            let (shifted, offset_m, j) = loop {
                let mut shifted: Vec<usize> = vec![near[i]];
                let mut j = i + 1;
                while j < end && gap(j) < 2.0 * reach {
                    if !assigned[near[j]] {
                        shifted.push(near[j]);
                    }
                    j += 1;
                }
                let mut sides: Vec<usize> = shifted.clone();
                let mut offset_m = 0.0;
                for _round in 0..8 {
                    let (cmin, cmax) = sides
                        .iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &k| {
                            (lo.min(all[k].1), hi.max(all[k].1))
                        });
                    let left = cmax + need;
                    let right = cmin - need;
                    offset_m = if (left.abs() - right.abs()).abs() < 1e-6 {
                        if self.next_side > 0.0 { right } else { left }
                    } else if left.abs() < right.abs() {
                        left
                    } else {
                        right
                    };
                    // A keep-out between the line and the shifted path is shifted around
                    // as well: the ramp back to the line would cross it, so the path
                    // keeps its offset past it.
                    for &k in &sides {
                        let c = all[k].1;
                        if c * offset_m > 0.0
                            && c.abs() < offset_m.abs()
                            && !assigned[k]
                            && !shifted.contains(&k)
                        {
                            shifted.push(k);
                        }
                    }
                    let trial: Vec<Detour> = shifted
                        .iter()
                        .map(|&k| Detour {
                            along_m: all[k].0,
                            offset_m,
                            half_m: half,
                            ramp_m: cfg.detour_ramp_m,
                        })
                        .collect();
                    let path_at = |a: f64| {
                        trial
                            .iter()
                            .map(|d| d.envelope(a))
                            .fold(0.0, |m: f64, e| if e.abs() > m.abs() { e } else { m })
                    };
                    let blocking: Vec<usize> = (0..all.len())
                        .filter(|k| !sides.contains(k))
                        .filter(|&k| {
                            let (a, c) = all[k];
                            // Only where the robot drives: not past the leg's ends.
                            (-4..=4).any(|s| {
                                let x = a + wheel_reach * f64::from(s) / 4.0;
                                let o = path_at(x);
                                (0.0..=len).contains(&x) && o.abs() > 0.02 && (c - o).abs() < need
                            })
                        })
                        .collect();
                    if blocking.is_empty() {
                        break;
                    }
                    for k in blocking {
                        sides.push(k);
                        // One on the line itself (a later, overlapping detour)
                        // is shifted around too.
                        if near.contains(&k) && !assigned[k] && !shifted.contains(&k) {
                            shifted.push(k);
                        }
                    }
                }
                // Pushed out: wider than any of its keep-outs would need alone
                // (each shifted away from it, `need` minus its distance).
                let alone = shifted
                    .iter()
                    .map(|&k| need - all[k].1.abs())
                    .fold(0.0, f64::max);
                let cut = (i + 1..j).find(|&k| gap(k) >= split_gap);
                match cut {
                    Some(k) if offset_m.abs() > alone + 0.05 => end = k,
                    _ => break (shifted, offset_m, j),
                }
            };
            for &k in &shifted {
                assigned[k] = true;
                self.detours.push(Detour {
                    along_m: all[k].0,
                    offset_m,
                    half_m: half,
                    ramp_m: cfg.detour_ramp_m,
                });
            }
            i = j;
        }
    }
}

/// How far inside the band the coils sweep at a sweep limit ([`swept_half_width_m`])
/// the ground counts as surely swept (m): the sweep slows into its ends, and the
/// outer coils' footprints only graze the band's edge.
pub const SWEPT_BAND_MARGIN_M: f64 = 0.15;

/// Half width of the band the coils sweep at sweep limit `sweep_half_rad` (m).
pub fn swept_half_width_m(geometry: &RobotGeometry, sweep_half_rad: f64, footprint_m: f64) -> f64 {
    let t = sweep_half_rad.abs().min(PI / 2.0);
    geometry.arm_length_m * t.sin() + geometry.coil_spacing_m * t.cos() + footprint_m
}

/// The least sweep limit (rad, 0 to pi/2) whose swept band reaches `half_m` to one
/// side: the inverse of [`swept_half_width_m`] (which grows with the angle up to
/// well past any search arc).
pub fn sweep_for_half_width_rad(geometry: &RobotGeometry, half_m: f64, footprint_m: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 1.2f64);
    if swept_half_width_m(geometry, lo, footprint_m) >= half_m {
        return 0.0;
    }
    if swept_half_width_m(geometry, hi, footprint_m) < half_m {
        return hi;
    }
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if swept_half_width_m(geometry, mid, footprint_m) < half_m {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// Lane spacing for a sweep limit (m).
pub fn lane_spacing_m(geometry: &RobotGeometry, cfg: &PlannerConfig, sweep_half_rad: f64) -> f64 {
    let w = 2.0 * swept_half_width_m(geometry, sweep_half_rad, cfg.coil_footprint_radius_m)
        - cfg.lane_overlap_m;
    w.min(cfg.max_lane_spacing_m).max(0.2)
}

/// Why a field polygon was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("field polygon needs at least 3 corners, has {0}")]
    TooFewCorners(usize),
    #[error("field polygon has a non-finite coordinate")]
    NonFinite,
    #[error("field polygon has no area")]
    Degenerate,
    #[error("field is too small for the robot: its inset polygon vanishes at {inset_m} m")]
    TooSmall { inset_m: f64 },
}

/// Polygon area (positive when counter-clockwise).
pub fn signed_area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0
}

/// Point-in-polygon (even-odd).
pub fn contains(poly: &[[f64; 2]], x: f64, y: f64) -> bool {
    demine_common::geometry::inside_rings(&[poly], x, y)
}

/// Checks a field polygon and returns it counter-clockwise.
pub fn normalise_field(field: &[[f64; 2]]) -> Result<Vec<[f64; 2]>, PlanError> {
    if field.len() < 3 {
        return Err(PlanError::TooFewCorners(field.len()));
    }
    if field.iter().flatten().any(|v| !v.is_finite()) {
        return Err(PlanError::NonFinite);
    }
    let area = signed_area(field);
    if area.abs() < 1e-6 {
        return Err(PlanError::Degenerate);
    }
    let mut poly = field.to_vec();
    if area < 0.0 {
        poly.reverse();
    }
    Ok(poly)
}

/// Insets a convex counter-clockwise polygon by `d` metres.
pub fn inset_convex(poly: &[[f64; 2]], d: f64) -> Option<Vec<[f64; 2]>> {
    let n = poly.len();
    // Offset line of edge i: points p with (p - a_i) . n_i = d, n_i the inward (left) normal.
    let line = |i: usize| {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        let l = (b[0] - a[0]).hypot(b[1] - a[1]).max(1e-12);
        let nn = [-(b[1] - a[1]) / l, (b[0] - a[0]) / l];
        (nn, a[0] * nn[0] + a[1] * nn[1] + d)
    };
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let (n1, c1) = line((i + n - 1) % n);
        let (n2, c2) = line(i);
        let det = n1[0] * n2[1] - n1[1] * n2[0];
        if det.abs() < 1e-12 {
            continue;
        }
        out.push([
            (c1 * n2[1] - c2 * n1[1]) / det,
            (n1[0] * c2 - n2[0] * c1) / det,
        ]);
    }
    if out.len() < 3 || signed_area(&out) <= 1e-6 {
        return None;
    }
    // An inset that turned inside out has its edges reversed against the original.
    for i in 0..out.len().min(n) {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        let (p, q) = (out[i], out[(i + 1) % out.len()]);
        if (b[0] - a[0]) * (q[0] - p[0]) + (b[1] - a[1]) * (q[1] - p[1]) <= 0.0 {
            return None;
        }
    }
    Some(out)
}

/// Clips the line `o + t u` to a convex counter-clockwise polygon: the `t` range inside.
pub fn clip_line(poly: &[[f64; 2]], o: [f64; 2], u: [f64; 2]) -> Option<(f64, f64)> {
    let n = poly.len();
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        let nn = [-(b[1] - a[1]), b[0] - a[0]];
        // inside: (o + t u - a) . nn >= 0
        let c0 = (o[0] - a[0]) * nn[0] + (o[1] - a[1]) * nn[1];
        let c1 = u[0] * nn[0] + u[1] * nn[1];
        if c1.abs() < 1e-12 {
            if c0 < 0.0 {
                return None;
            }
        } else if c1 > 0.0 {
            t0 = t0.max(-c0 / c1);
        } else {
            t1 = t1.min(-c0 / c1);
        }
    }
    (t1 > t0).then_some((t0, t1))
}

/// The coverage plan for a field from a start pose.
#[derive(Debug, Clone, PartialEq)]
pub struct CoveragePlan {
    pub field: Vec<[f64; 2]>,
    pub legs: Vec<Leg>,
    pub lane_spacing_m: f64,
}

impl CoveragePlan {
    pub fn total_length_m(&self) -> f64 {
        self.legs.iter().map(Leg::length_m).sum()
    }
}

/// Plans the perimeter lap and the boustrophedon lanes.
pub fn plan_coverage(
    field: &[[f64; 2]],
    start: &Pose2,
    geometry: &RobotGeometry,
    cfg: &PlannerConfig,
    sweep_half_rad: f64,
) -> Result<CoveragePlan, PlanError> {
    let poly = normalise_field(field)?;
    let perim = inset_convex(&poly, cfg.perimeter_inset_m).ok_or(PlanError::TooSmall {
        inset_m: cfg.perimeter_inset_m,
    })?;
    let lane_poly = inset_convex(&poly, cfg.lane_end_inset_m).ok_or(PlanError::TooSmall {
        inset_m: cfg.lane_end_inset_m,
    })?;
    let spacing = lane_spacing_m(geometry, cfg, sweep_half_rad);
    let half_w = swept_half_width_m(geometry, sweep_half_rad, cfg.coil_footprint_radius_m);
    let mut legs = vec![];

    // Perimeter lap, counter-clockwise, from the inset corner nearest the start.
    let n = perim.len();
    let first = (0..n)
        .min_by(|&i, &j| {
            let di = (perim[i][0] - start.x_m).hypot(perim[i][1] - start.y_m);
            let dj = (perim[j][0] - start.x_m).hypot(perim[j][1] - start.y_m);
            di.total_cmp(&dj)
        })
        .unwrap_or(0);
    let p0 = perim[first];
    if (p0[0] - start.x_m).hypot(p0[1] - start.y_m) > 0.05 {
        legs.push(Leg::new(LegKind::Approach, [start.x_m, start.y_m], p0, 1.0));
    }
    for k in 0..n {
        let a = perim[(first + k) % n];
        let b = perim[(first + k + 1) % n];
        // Interior on the left: a detour of a tie goes outward (-1 = right = toward the edge).
        legs.push(Leg::new(LegKind::Perimeter, a, b, 1.0));
    }
    // Close the lap with an overlap along the first edge, so the start corner's headland is swept.
    let (a, b) = (perim[first], perim[(first + 1) % n]);
    let l = (b[0] - a[0]).hypot(b[1] - a[1]);
    let over = (1.0f64).min(l);
    if over > 0.05 {
        legs.push(Leg::new(
            LegKind::Perimeter,
            a,
            [
                a[0] + (b[0] - a[0]) * over / l,
                a[1] + (b[1] - a[1]) * over / l,
            ],
            1.0,
        ));
    }

    // Lanes along the longest edge.
    let m = poly.len();
    let e = (0..m)
        .max_by(|&i, &j| {
            let li = (poly[(i + 1) % m][0] - poly[i][0]).hypot(poly[(i + 1) % m][1] - poly[i][1]);
            let lj = (poly[(j + 1) % m][0] - poly[j][0]).hypot(poly[(j + 1) % m][1] - poly[j][1]);
            li.total_cmp(&lj)
        })
        .unwrap_or(0);
    let (ea, eb) = (poly[e], poly[(e + 1) % m]);
    let el = (eb[0] - ea[0]).hypot(eb[1] - ea[1]);
    let u = match cfg.lane_heading_deg.filter(|h| h.is_finite()) {
        Some(h) => {
            let (s, c) = h.to_radians().sin_cos();
            [c, s]
        }
        None => [(eb[0] - ea[0]) / el, (eb[1] - ea[1]) / el],
    };
    let nrm = [-u[1], u[0]];
    let cross: Vec<f64> = poly.iter().map(|p| p[0] * nrm[0] + p[1] * nrm[1]).collect();
    let (cmin, cmax) = cross
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &c| {
            (lo.min(c), hi.max(c))
        });
    // The perimeter lap covers up to perimeter_inset + half width from each edge.
    let covered = cfg.perimeter_inset_m + half_w - 0.05;
    let (lo, hi) = (cmin + covered, cmax - covered);
    let mut lanes: Vec<([f64; 2], [f64; 2])> = vec![];
    if hi > lo {
        let count = ((hi - lo) / spacing).ceil().max(1.0) as usize;
        let step = (hi - lo) / count as f64;
        for i in 0..count {
            let c = lo + (i as f64 + 0.5) * step;
            let o = [c * nrm[0], c * nrm[1]];
            if let Some((t0, t1)) = clip_line(&lane_poly, o, u)
                && t1 - t0 > 0.1
            {
                lanes.push((
                    [o[0] + t0 * u[0], o[1] + t0 * u[1]],
                    [o[0] + t1 * u[0], o[1] + t1 * u[1]],
                ));
            }
        }
    }
    // Serpentine from the lane end nearest the end of the lap.
    let here = legs.last().map(|l| l.end).unwrap_or([start.x_m, start.y_m]);
    let dist = |p: [f64; 2]| (p[0] - here[0]).hypot(p[1] - here[1]);
    if let (Some(f), Some(l)) = (lanes.first(), lanes.last()) {
        let best = [dist(f.0), dist(f.1), dist(l.0), dist(l.1)];
        let k = (0..4)
            .min_by(|&i, &j| best[i].total_cmp(&best[j]))
            .unwrap_or(0);
        if k >= 2 {
            lanes.reverse();
        }
        let mut forward = k % 2 == 0;
        // The next lane's side in field terms: +nrm if lanes go up in cross, else -nrm.
        let up = lanes.len() < 2 || {
            let c0 = lanes[0].0[0] * nrm[0] + lanes[0].0[1] * nrm[1];
            let c1 = lanes[1].0[0] * nrm[0] + lanes[1].0[1] * nrm[1];
            c1 > c0
        };
        let mut pos = here;
        for (a, b) in lanes {
            let (s, t) = if forward { (a, b) } else { (b, a) };
            if (s[0] - pos[0]).hypot(s[1] - pos[1]) > 0.05 {
                legs.push(Leg::new(LegKind::Connector, pos, s, 1.0));
            }
            // Leg left normal is +nrm when travelling along +u.
            let left_is_up = forward;
            let next_side = if left_is_up == up { 1.0 } else { -1.0 };
            legs.push(Leg::new(LegKind::Lane, s, t, next_side));
            pos = t;
            forward = !forward;
        }
    }
    Ok(CoveragePlan {
        field: poly,
        legs,
        lane_spacing_m: spacing,
    })
}

/// A follower command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowCommand {
    pub v_mps: f64,
    pub omega_rad_s: f64,
    /// Along-track progress of the robot on the leg (m).
    pub along_m: f64,
    /// True while turning in place to the leg's heading.
    pub turning: bool,
    /// True once the leg's end is reached.
    pub done: bool,
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

/// Cross-track distance from a leg's path beyond which a robot short of the leg's start
/// crosses over to the path before following it (m).
const ENTRY_CROSS_M: f64 = 0.15;

/// A crossing whose bearing lies further than this off the robot's heading is driven
/// in reverse (rad; 120 degrees).
const REVERSE_CROSS_RAD: f64 = 2.0 * PI / 3.0;

/// Pure pursuit on a leg at cruise speed `v_mps`.
pub fn follow_leg(
    leg: &Leg,
    pose: &Pose2,
    v_mps: f64,
    geometry: &RobotGeometry,
    cfg: &PlannerConfig,
) -> FollowCommand {
    let (a, _) = leg.to_leg(pose.x_m, pose.y_m);
    let len = leg.length_m();
    if a >= len - 0.01 {
        return FollowCommand {
            v_mps: 0.0,
            omega_rad_s: 0.0,
            along_m: a,
            turning: false,
            done: true,
        };
    }
    let la = cfg.lookahead_m.max(0.05);
    // Short of the leg's start, far off its (shifted) path: cross over to the path
    // first, square to the leg, as the previous leg's line runs on. Pursuing a point
    // ahead would cut the corner, and a detour already at its full offset where the leg
    // begins bends around a keep-out there.
    let (_, c) = leg.to_leg(pose.x_m, pose.y_m);
    let crossing = a < 0.0 && (c - leg.offset_at(a)).abs() > ENTRY_CROSS_M;
    let target = if crossing {
        leg.to_field(a, leg.offset_at(a))
    } else {
        let ta = a + la;
        leg.to_field(ta, leg.offset_at(ta.min(len)))
    };
    let bearing = (target[1] - pose.y_m).atan2(target[0] - pose.x_m);
    let alpha = wrap_angle(bearing - pose.yaw_rad);
    let max_w = geometry.max_yaw_rate_rad_s;
    let d = (target[0] - pose.x_m).hypot(target[1] - pose.y_m).max(1e-6);
    // A crossing that lies behind the robot is made in reverse, back along the line it
    // came in on: turning round where a leg begins swings the wheels through a circle,
    // and a keep-out beside the corner may lie within it.
    if crossing && alpha.abs() > REVERSE_CROSS_RAD {
        let back = wrap_angle(alpha - PI);
        if back.abs() > cfg.turn_in_place_rad {
            let w = (2.0 * back).clamp(-cfg.turn_rate_rad_s, cfg.turn_rate_rad_s);
            return FollowCommand {
                v_mps: 0.0,
                omega_rad_s: w,
                along_m: a,
                turning: true,
                done: false,
            };
        }
        let speed = v_mps.min(geometry.max_speed_mps).min(0.5 * d + 0.02) * back.cos().max(0.2);
        let w = (speed * 2.0 * back.sin() / d).clamp(-max_w, max_w);
        return FollowCommand {
            v_mps: -speed,
            omega_rad_s: w,
            along_m: a,
            turning: false,
            done: false,
        };
    }
    // Turn in place rather than swing wide: a swing drives the wheels over ground
    // beside the path that the head has not swept.
    if alpha.abs() > cfg.turn_in_place_rad {
        let w = (2.0 * alpha).clamp(-cfg.turn_rate_rad_s, cfg.turn_rate_rad_s);
        return FollowCommand {
            v_mps: 0.0,
            omega_rad_s: w,
            along_m: a,
            turning: true,
            done: false,
        };
    }
    // Slow down near the end so the leg ends on its mark.
    let v = v_mps
        .min(geometry.max_speed_mps)
        .min(0.5 * (len - a) + 0.02)
        * alpha.cos().max(0.2);
    let curvature = 2.0 * alpha.sin() / d;
    let w = (v * curvature).clamp(-max_w, max_w);
    FollowCommand {
        v_mps: v,
        omega_rad_s: w,
        along_m: a,
        turning: false,
        done: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(w: f64, h: f64) -> Vec<[f64; 2]> {
        vec![[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]
    }

    #[test]
    fn swept_width_and_spacing_by_hand() {
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let check = |t: f64, want: f64| {
            let got = swept_half_width_m(&g, t, 0.1);
            assert!((got - want).abs() < 1e-9, "sweep {t}: {got} != {want}");
        };
        check(0.0, 0.18 + 0.1);
        check(0.8, 0.8475 * 0.8f64.sin() + 0.18 * 0.8f64.cos() + 0.1);
        check(PI / 2.0, 0.8475 + 0.18 * (PI / 2.0).cos() + 0.1);
        // +-0.8 rad: 2 * 0.835 - 0.3 = 1.37, capped at 1.0.
        assert!((lane_spacing_m(&g, &cfg, 0.8) - 1.0).abs() < 1e-12);
        // +-0.3 rad: 2 * (0.250 + 0.172 + 0.1) - 0.3 = 0.744.
        let want = 2.0 * (0.8475 * 0.3f64.sin() + 0.18 * 0.3f64.cos() + 0.1) - 0.3;
        assert!((lane_spacing_m(&g, &cfg, 0.3) - want).abs() < 1e-12);
    }

    #[test]
    fn polygon_helpers() {
        let r = rect(4.0, 2.0);
        assert!((signed_area(&r) - 8.0).abs() < 1e-12);
        let mut cw = r.clone();
        cw.reverse();
        assert!((signed_area(&normalise_field(&cw).expect("valid")) - 8.0).abs() < 1e-12);
        let inset = inset_convex(&r, 0.5).expect("inset");
        assert!((signed_area(&inset) - 3.0 * 1.0).abs() < 1e-9, "{inset:?}");
        assert!(inset_convex(&r, 1.1).is_none());
        assert_eq!(clip_line(&r, [0.0, 1.0], [1.0, 0.0]), Some((0.0, 4.0)));
        assert!(clip_line(&r, [0.0, 3.0], [1.0, 0.0]).is_none());
        assert!(contains(&r, 1.0, 1.0) && !contains(&r, 5.0, 1.0));
        assert_eq!(normalise_field(&r[..2]), Err(PlanError::TooFewCorners(2)));
        assert_eq!(
            normalise_field(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]),
            Err(PlanError::Degenerate)
        );
    }

    #[test]
    fn lanes_follow_a_set_heading_instead_of_the_longest_edge() {
        let g = RobotGeometry::default();
        let cfg = PlannerConfig {
            lane_heading_deg: Some(90.0),
            ..PlannerConfig::default()
        };
        let start = Pose2 {
            x_m: 0.5,
            y_m: -1.0,
            yaw_rad: 0.0,
        };
        // 15 m along x: by default the lanes would run east-west.
        let plan = plan_coverage(&rect(15.0, 10.0), &start, &g, &cfg, 0.8).expect("plan");
        let lanes: Vec<&Leg> = plan
            .legs
            .iter()
            .filter(|l| l.kind == LegKind::Lane)
            .collect();
        assert!(lanes.len() >= 10, "{}", lanes.len());
        for l in &lanes {
            let (u, _) = l.axes();
            assert!(
                u[0].abs() < 1e-9 && (u[1].abs() - 1.0).abs() < 1e-9,
                "{u:?}"
            );
            assert!(l.length_m() > 8.0, "{}", l.length_m());
        }
    }

    #[test]
    fn plan_laps_the_perimeter_then_serpentines() {
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let field = rect(15.0, 10.0);
        let start = Pose2 {
            x_m: 0.5,
            y_m: 1.0,
            yaw_rad: 0.0,
        };
        let plan = plan_coverage(&field, &start, &g, &cfg, 0.8).expect("plan");
        let kinds: Vec<LegKind> = plan.legs.iter().map(|l| l.kind).collect();
        assert_eq!(kinds[0], LegKind::Approach);
        assert_eq!(
            kinds.iter().filter(|k| **k == LegKind::Perimeter).count(),
            5
        );
        // Interior band: 10 - 2 * (0.75 + 0.835 - 0.05) = 6.93 m -> 7 lanes of 0.99 m.
        let lanes: Vec<&Leg> = plan
            .legs
            .iter()
            .filter(|l| l.kind == LegKind::Lane)
            .collect();
        assert_eq!(lanes.len(), 7);
        for w in lanes.windows(2) {
            // Alternating directions, along the 15 m edge, 0.99 m apart.
            let (u0, _) = w[0].axes();
            let (u1, _) = w[1].axes();
            assert!((u0[0] + u1[0]).abs() < 1e-9 && u0[1].abs() < 1e-9);
            assert!(((w[1].start[1] - w[0].start[1]).abs() - 6.93 / 7.0).abs() < 1e-3);
        }
        // Lane ends 0.62 m inside the short edges.
        assert!(
            (lanes[0].start[0] - 0.62).abs() < 1e-9 || (lanes[0].start[0] - 14.38).abs() < 1e-9
        );
        // The body stays inside the field along every leg (ends inset at least 0.62 m).
        for l in &plan.legs[1..] {
            for p in [l.start, l.end] {
                assert!(
                    p[0] >= 0.6 && p[0] <= 14.4 && p[1] >= 0.6 && p[1] <= 9.4,
                    "{p:?}"
                );
            }
        }
    }

    #[test]
    fn detour_clears_the_wheels_on_the_side_away_from_the_alarm() {
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let need = g.track_width_m / 2.0 + cfg.keep_out_radius_m + cfg.keep_out_margin_m;
        let check = |alarm_cross: f64, next_side: f64, want_offset: f64| {
            let mut leg = Leg::new(LegKind::Lane, [0.0, 0.0], [10.0, 0.0], next_side);
            leg.set_keep_outs(
                &[KeepOut {
                    alarm_id: 1,
                    x_m: 5.0,
                    y_m: alarm_cross,
                }],
                &g,
                &cfg,
            );
            let o = leg.offset_at(5.0);
            assert!(
                (o - want_offset).abs() < 1e-9,
                "alarm at {alarm_cross}: offset {o} != {want_offset}"
            );
            assert_eq!(leg.offset_at(0.5), 0.0);
        };
        // Mine left of the line: shift right just enough; right: shift left.
        check(0.3, 1.0, 0.3 - need);
        check(-0.2, 1.0, -0.2 + need);
        // Dead centre: away from the next lane, so its band fills the hole.
        check(0.0, 1.0, -need);
        check(0.0, -1.0, need);
        // Far enough already: no detour.
        check(need + 0.01, 1.0, 0.0);
    }

    /// Keep-out zones at these points, numbered from 0.
    fn keep_outs(points: &[(f64, f64)]) -> Vec<KeepOut> {
        points
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| KeepOut {
                alarm_id: i as u64,
                x_m: x,
                y_m: y,
            })
            .collect()
    }

    #[test]
    fn keep_outs_far_apart_along_a_leg_get_detours_of_their_own() {
        // The middle strip's west perimeter leg in demo run 27 (heading south along
        // x = -1.75), with the keep-outs of husky-2's alarms by then: U2, U1 twice
        // and M4 twice a little west of it, C8 twice east of it at its south end.
        // One detour for all of them put the whole leg 1.7 m west, in the next
        // robot's strip; the U's only need a nudge east.
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let need = g.track_width_m / 2.0 + cfg.keep_out_radius_m + cfg.keep_out_margin_m;
        let mut leg = Leg::new(LegKind::Perimeter, [-1.75, 4.25], [-1.75, -4.25], -1.0);
        let alarms = [
            (-2.43, 3.10),
            (-2.25, 0.36),
            (-2.72, 0.42),
            (-2.35, -3.18),
            (-2.73, -3.00),
            (-1.25, -4.21),
            (-0.85, -4.00),
        ];
        leg.set_keep_outs(&keep_outs(&alarms), &g, &cfg);
        // Every keep-out cleared where the body passes it.
        for &(x, y) in &alarms {
            let (a, c) = leg.to_leg(x, y);
            let o = leg.offset_at(a);
            assert!(
                (o - c).abs() >= need - 1e-9,
                "path offset {o:.3} at {a:.2} m passes {:.3} from the alarm at ({x}, {y})",
                (o - c).abs()
            );
        }
        // The U's: a small shift, not the south end's.
        for y in [3.10, 0.39] {
            let (a, _) = leg.to_leg(-1.75, y);
            let o = leg.offset_at(a);
            assert!(o.abs() < 0.4, "offset {o:.2} m beside the U at y = {y}");
        }
        // The path moves continuously along the leg.
        let len = leg.length_m();
        let mut prev = leg.offset_at(0.0);
        for k in 1..=850 {
            let o = leg.offset_at(len * f64::from(k) / 850.0);
            assert!(
                (o - prev).abs() < 0.05,
                "a jump of {:.2} m at {k}",
                o - prev
            );
            prev = o;
        }
    }

    #[test]
    fn close_keep_outs_get_one_detour_clear_of_all() {
        // Two alarms either side of the line, 27 cm apart along it: one shift
        // left of the centre one would pass over the right one and vice versa.
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let need = g.track_width_m / 2.0 + cfg.keep_out_radius_m + cfg.keep_out_margin_m;
        let mut leg = Leg::new(LegKind::Lane, [0.0, 0.0], [10.0, 0.0], 1.0);
        let alarms = [(5.0, 0.07), (5.27, -0.26)];
        let ko = keep_outs(&alarms);
        leg.set_keep_outs(&ko, &g, &cfg);
        for &(x, y) in &alarms {
            let o = leg.offset_at(x);
            assert!(
                (o - y).abs() >= need - 1e-9,
                "path offset {o:.3} at x={x} passes {:.3} from the alarm at y={y}",
                (o - y).abs()
            );
        }
        // The cheaper side: left of the higher one (0.07 + need) beats right of the lower.
        assert!((leg.offset_at(5.1) - (0.07 + need)).abs() < 1e-9);
    }

    #[test]
    fn a_detour_does_not_swerve_onto_an_alarm_beside_the_lane() {
        // An alarm on the line, and one found from the neighbouring lane 0.9 m
        // to the right, 1.5 m further on: the cheaper side (right) would bring
        // the right wheels over the second one, so the path goes left.
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let need = g.track_width_m / 2.0 + cfg.keep_out_radius_m + cfg.keep_out_margin_m;
        let alarms = [(5.0, 0.02), (6.5, -0.9)];
        let ko = keep_outs(&alarms);
        let mut leg = Leg::new(LegKind::Lane, [0.0, 0.0], [10.0, 0.0], 1.0);
        leg.set_keep_outs(&ko, &g, &cfg);
        assert!(
            leg.offset_at(5.0) > 0.0,
            "went right: {}",
            leg.offset_at(5.0)
        );
        let mut a = 0.0;
        while a <= 10.0 {
            let o = leg.offset_at(a);
            for &(x, y) in &alarms {
                let d = (a - x).hypot(o - y);
                let lateral = (o - y).abs();
                assert!(
                    (a - x).abs() > g.wheelbase_m / 2.0 || lateral >= need - 1e-9,
                    "at along {a:.2} the path (offset {o:.3}) passes {d:.3} m from ({x}, {y})"
                );
            }
            a += 0.05;
        }
        // Alone, the on-line alarm is passed on the cheaper side, to the right.
        let mut alone = Leg::new(LegKind::Lane, [0.0, 0.0], [10.0, 0.0], 1.0);
        alone.set_keep_outs(&ko[..1], &g, &cfg);
        assert!(alone.offset_at(5.0) < 0.0);
    }

    /// Drives `pose` along `leg` by pure pursuit at 0.2 m/s in 0.05 s steps until the leg
    /// is done or `steps` run out, calling `each` with every new pose.
    fn drive(leg: &Leg, pose: &mut Pose2, steps: usize, mut each: impl FnMut(&Pose2)) {
        let (g, cfg) = (RobotGeometry::default(), PlannerConfig::default());
        let dt = 0.05;
        for _ in 0..steps {
            let cmd = follow_leg(leg, pose, 0.2, &g, &cfg);
            if cmd.done {
                break;
            }
            pose.yaw_rad += cmd.omega_rad_s * dt;
            pose.x_m += cmd.v_mps * pose.yaw_rad.cos() * dt;
            pose.y_m += cmd.v_mps * pose.yaw_rad.sin() * dt;
            each(pose);
        }
    }

    #[test]
    fn pure_pursuit_converges_onto_the_leg() {
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let leg = Leg::new(LegKind::Lane, [0.0, 0.0], [5.0, 0.0], 1.0);
        let mut pose = Pose2 {
            x_m: 0.0,
            y_m: 0.2,
            yaw_rad: 0.0,
        };
        drive(&leg, &mut pose, 4000, |_| {});
        assert!(pose.x_m >= 4.98 && pose.y_m.abs() < 0.02, "{pose:?}");
        // Facing backwards: turns in place first.
        let back = Pose2 {
            x_m: 1.0,
            y_m: 0.0,
            yaw_rad: PI,
        };
        let cmd = follow_leg(&leg, &back, 0.2, &g, &cfg);
        assert!(cmd.turning && cmd.v_mps == 0.0);
    }

    #[test]
    fn short_of_a_shifted_leg_the_robot_crosses_over_before_following() {
        // A leg whose detour is at full offset where it begins: a keep-out just
        // before its start off to the right, two more along it to the left, one
        // side for all (the right, the shorter way round). The robot, 0.8 m short
        // of the start on the unshifted line, must not cut the corner toward the
        // first keep-out (the demo's west perimeter leg beside M4).
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let mut leg = Leg::new(LegKind::Perimeter, [0.0, 0.0], [0.0, -1.0], 1.0);
        let keep_out = KeepOut {
            alarm_id: 1,
            x_m: -0.57,
            y_m: 0.12,
        };
        let along = |id: u64, x_m: f64, y_m: f64| KeepOut {
            alarm_id: id,
            x_m,
            y_m,
        };
        leg.set_keep_outs(
            &[keep_out, along(2, 0.53, -0.94), along(3, 0.92, -0.77)],
            &g,
            &cfg,
        );
        let shift = leg.offset_at(-0.8);
        assert!(shift < -1.0, "offset {shift}");
        let mut pose = Pose2 {
            x_m: 0.0,
            y_m: 0.8,
            yaw_rad: -PI / 2.0,
        };
        let mut closest = f64::INFINITY;
        drive(&leg, &mut pose, 6000, |pose| {
            for w in crate::core::safety::wheel_points(&g, pose) {
                closest = closest.min((w[0] - keep_out.x_m).hypot(w[1] - keep_out.y_m));
            }
        });
        let (a, c) = leg.to_leg(pose.x_m, pose.y_m);
        assert!(a >= 0.98 && (c - leg.offset_at(a)).abs() < 0.05, "{pose:?}");
        // No wheel comes within the HRATC radius of the alarm (0.3 m) on the way
        // (cutting the corner, one came within 0.13 m).
        assert!(
            closest >= 0.3,
            "a wheel came within {closest:.3} m of the alarm"
        );
    }

    #[test]
    fn a_crossing_behind_the_robot_is_made_in_reverse_not_by_turning_round() {
        // The demo's strip 2: the robot stands at the corner where the perimeter leg
        // begins, facing away from the leg's shifted path, after scanning an alarm
        // ahead of it; a keep-out lies on the leg 0.7 m from it. Turning round there
        // brought a wheel to 0.32 m of the alarm, the wheel check refused it, and the
        // robot stopped itself. Backing over to the path keeps the wheels clear.
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let mut leg = Leg::new(LegKind::Perimeter, [0.0, 0.0], [3.5, 0.0], 1.0);
        let keep_out = KeepOut {
            alarm_id: 1,
            x_m: 0.53,
            y_m: 0.03,
        };
        leg.set_keep_outs(&[keep_out], &g, &cfg);
        let shift = leg.offset_at(-0.17);
        assert!(shift.abs() > 0.5, "offset {shift}");
        let away = if shift < 0.0 { PI / 2.0 } else { -PI / 2.0 };
        let mut pose = Pose2 {
            x_m: -0.17,
            y_m: 0.0,
            yaw_rad: away,
        };
        let mut closest = f64::INFINITY;
        let mut reversed = false;
        let mut last = pose;
        drive(&leg, &mut pose, 8000, |p| {
            for w in crate::core::safety::wheel_points(&g, p) {
                closest = closest.min((w[0] - keep_out.x_m).hypot(w[1] - keep_out.y_m));
            }
            let moved = [p.x_m - last.x_m, p.y_m - last.y_m];
            reversed |= moved[0] * last.yaw_rad.cos() + moved[1] * last.yaw_rad.sin() < -1e-4;
            last = *p;
        });
        let (a, c) = leg.to_leg(pose.x_m, pose.y_m);
        assert!(a >= 3.48 && (c - leg.offset_at(a)).abs() < 0.05, "{pose:?}");
        assert!(reversed, "the crossing was not made in reverse");
        assert!(
            closest >= 0.4,
            "a wheel came within {closest:.3} m of the alarm"
        );
    }

    #[test]
    fn a_keep_out_beside_a_detours_ramp_keeps_the_path_out_past_it() {
        // The demo minefield's second lane with the alarms of a full mission: M1 and
        // M4 on the line, two clutter alarms 1 m south of it just past M4, one north.
        // The detour goes south round M1 and M4; its ramp back to the line used to
        // pass 0.35 m from the first clutter alarm (a wheel 0.07 m from it), and the
        // robot stopped itself there.
        let g = RobotGeometry::default();
        let cfg = PlannerConfig::default();
        let mut leg = Leg::new(LegKind::Lane, [-6.88, -2.97], [6.88, -2.97], -1.0);
        let alarms = [
            (-1.32, -4.01),
            (-0.76, -4.00),
            (6.17, -1.59),
            (-5.44, -2.95),
            (-2.70, -3.01),
            (-6.09, -1.73),
        ];
        let keep_outs: Vec<KeepOut> = alarms
            .iter()
            .zip(1..)
            .map(|(&(x_m, y_m), alarm_id)| KeepOut { alarm_id, x_m, y_m })
            .collect();
        leg.set_keep_outs(&keep_outs, &g, &cfg);
        let clear = g.track_width_m / 2.0 + cfg.keep_out_radius_m;
        let reach = g.wheelbase_m / 2.0;
        for k in &keep_outs {
            let (a, c) = leg.to_leg(k.x_m, k.y_m);
            for s in -10..=10 {
                let x = a + reach * f64::from(s) / 10.0;
                if !(0.0..=leg.length_m()).contains(&x) {
                    continue;
                }
                let gap = (c - leg.offset_at(x)).abs();
                assert!(
                    gap >= clear,
                    "alarm {} at {a:.2} m along: the path passes {gap:.2} m from it at {x:.2} m",
                    k.alarm_id
                );
            }
        }
    }
}
