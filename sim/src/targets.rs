//! Targets as the detector sees them: each `TargetSpec` is cut once into small
//! surface or volume elements in the field frame, each with an orientation axis
//! and raw physical weights; plus each target's footprint outline (ground truth).
//!
//! Element physics (see `detector`): an element at which the coil's primary
//! field is B responds with `w_ax (B.u)^2 + w_tr (|B|^2 - (B.u)^2)` for its
//! eddy currents and for its magnetisation (ferrous only). Thin sheets have u
//! along their normal: eddy currents follow the normal field, magnetisation
//! stays in-plane. Wires and rods have u along their axis.

use std::f64::consts::{PI, TAU};

use crate::scenario::{Material, Shape, TargetKind, TargetSpec};
use crate::terrain::Terrain;

/// Raw quadratic-form weights of one element (m^3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawWeights {
    pub eddy_ax: f64,
    pub eddy_tr: f64,
    pub mag_ax: f64,
    pub mag_tr: f64,
}

/// A discretised piece of a target, in the field frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Element {
    pub p: [f64; 3],
    pub u: [f64; 3],
    pub w: RawWeights,
}

/// A polygon: outer ring then holes, each ring a list of corners (not closed).
pub type Polygon = Vec<Vec<[f64; 2]>>;

/// A target ready for the detector.
#[derive(Debug, Clone)]
pub struct TargetBody {
    pub id: String,
    pub kind: TargetKind,
    pub material: Material,
    pub elements: Vec<Element>,
    /// Bounding sphere of the elements.
    pub centre: [f64; 3],
    pub radius: f64,
}

/// Element size used for flat shapes (m).
const SHEET_CELL_M: f64 = 0.01;
/// Eddy currents in sheets thicker than this no longer grow with thickness (m).
const SHEET_EDDY_SATURATION_M: f64 = 0.003;

fn sheet_weights(area: f64, thickness: f64) -> RawWeights {
    let v_eddy = area * thickness.min(SHEET_EDDY_SATURATION_M);
    let v = area * thickness;
    RawWeights {
        eddy_ax: v_eddy,
        eddy_tr: 0.02 * v_eddy,
        mag_ax: 0.05 * v,
        mag_tr: v,
    }
}

/// Rods thinner than this carry proportionally weaker eddy currents (m).
const ROD_EDDY_FULL_DIAMETER_M: f64 = 0.01;

fn rod_weights(volume: f64, slender: bool, diameter_m: f64) -> RawWeights {
    // Transverse eddy currents circulate inside the cross-section: thin rods
    // and wires respond less per unit volume.
    let thin = (diameter_m / ROD_EDDY_FULL_DIAMETER_M).min(1.0);
    if slender {
        RawWeights {
            eddy_ax: 0.1 * thin * volume,
            eddy_tr: thin * volume,
            mag_ax: volume,
            mag_tr: 0.3 * volume,
        }
    } else {
        RawWeights {
            eddy_ax: volume,
            eddy_tr: volume,
            mag_ax: volume,
            mag_tr: 0.5 * volume,
        }
    }
}

fn sphere_weights(volume: f64) -> RawWeights {
    RawWeights {
        eddy_ax: volume,
        eddy_tr: volume,
        mag_ax: volume,
        mag_tr: volume,
    }
}

/// Even-odd point-in-polygon test over all rings.
fn inside(rings: &[Vec<[f64; 2]>], p: [f64; 2]) -> bool {
    demine_common::geometry::inside_rings(rings, p[0], p[1])
}

/// Signed area of a ring (positive when counter-clockwise).
pub fn ring_area(ring: &[[f64; 2]]) -> f64 {
    let n = ring.len();
    (0..n)
        .map(|i| ring[i][0] * ring[(i + 1) % n][1] - ring[(i + 1) % n][0] * ring[i][1])
        .sum::<f64>()
        / 2.0
}

/// Offsets a polyline by `hw` on both sides with mitred joints. An open line
/// gives one polygon; a closed one gives an outer ring and a hole.
pub fn offset_polyline(points: &[[f64; 2]], hw: f64, closed: bool) -> Polygon {
    let n = points.len();
    let seg = |i: usize| {
        let a = points[i % n];
        let b = points[(i + 1) % n];
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l = dx.hypot(dy).max(1e-12);
        [-dy / l, dx / l]
    };
    let nseg = if closed { n } else { n - 1 };
    let normals: Vec<[f64; 2]> = (0..nseg).map(seg).collect();
    let side = |sign: f64| -> Vec<[f64; 2]> {
        (0..n)
            .map(|i| {
                let (n1, n2) = if closed {
                    (normals[(i + nseg - 1) % nseg], normals[i % nseg])
                } else if i == 0 {
                    (normals[0], normals[0])
                } else if i == n - 1 {
                    (normals[nseg - 1], normals[nseg - 1])
                } else {
                    (normals[i - 1], normals[i])
                };
                let m = [n1[0] + n2[0], n1[1] + n2[1]];
                let ml = m[0].hypot(m[1]).max(1e-9);
                let m = [m[0] / ml, m[1] / ml];
                let scale = hw / (m[0] * n1[0] + m[1] * n1[1]).max(0.25);
                [
                    points[i][0] + sign * m[0] * scale,
                    points[i][1] + sign * m[1] * scale,
                ]
            })
            .collect()
    };
    let left = side(1.0);
    let right = side(-1.0);
    let mut rings = if closed {
        vec![left, right]
    } else {
        let mut ring = left;
        ring.extend(right.into_iter().rev());
        vec![ring]
    };
    // Outer ring first and counter-clockwise, holes clockwise.
    rings.sort_by(|a, b| ring_area(b).abs().total_cmp(&ring_area(a).abs()));
    for (k, ring) in rings.iter_mut().enumerate() {
        let ccw = ring_area(ring) > 0.0;
        if (k == 0) != ccw {
            ring.reverse();
        }
    }
    rings
}

fn circle(c: [f64; 2], r: f64, n: usize) -> Vec<[f64; 2]> {
    (0..n)
        .map(|i| {
            let t = TAU * i as f64 / n as f64;
            [c[0] + r * t.cos(), c[1] + r * t.sin()]
        })
        .collect()
}

fn rect(l: f64, w: f64) -> Vec<[f64; 2]> {
    vec![
        [-l / 2.0, -w / 2.0],
        [l / 2.0, -w / 2.0],
        [l / 2.0, w / 2.0],
        [-l / 2.0, w / 2.0],
    ]
}

/// Outline polygons of a flat shape in its own frame (before dip and yaw).
fn flat_outline(shape: &Shape) -> Option<Vec<Polygon>> {
    match shape {
        Shape::Strips {
            width_m, polylines, ..
        } => Some(
            polylines
                .iter()
                .map(|line| offset_polyline(line, width_m / 2.0, false))
                .collect(),
        ),
        Shape::Wire {
            diameter_m,
            closed,
            points,
        } => Some(vec![offset_polyline(points, diameter_m / 2.0, *closed)]),
        Shape::Plate {
            length_m, width_m, ..
        } => Some(vec![vec![rect(*length_m, *width_m)]]),
        Shape::Disc { diameter_m, .. } => {
            Some(vec![vec![circle([0.0, 0.0], diameter_m / 2.0, 48)]])
        }
        _ => None,
    }
}

/// Elements of a target in its own frame, with the padding between the top
/// element centre and the object's top surface.
fn local_elements(shape: &Shape) -> (Vec<Element>, f64) {
    let mut out = Vec::new();
    let push = |out: &mut Vec<Element>, p: [f64; 3], u: [f64; 3], w: RawWeights| {
        out.push(Element { p, u, w })
    };
    match shape {
        Shape::Strips { thickness_m, .. }
        | Shape::Plate { thickness_m, .. }
        | Shape::Disc { thickness_m, .. } => {
            let polys = flat_outline(shape).unwrap_or_default();
            let cell = SHEET_CELL_M;
            let all: Vec<[f64; 2]> = polys.iter().flat_map(|p| p[0].iter().copied()).collect();
            let (lo, hi) = crate::scenario::bbox(&all);
            let nx = ((hi[0] - lo[0]) / cell).round().max(1.0) as usize + 1;
            let ny = ((hi[1] - lo[1]) / cell).round().max(1.0) as usize + 1;
            let w = sheet_weights(cell * cell, *thickness_m);
            for j in 0..ny {
                for i in 0..nx {
                    // A tiny offset keeps grid points off edges that fall on half cells.
                    let p = [
                        lo[0] + (i as f64 + 0.5) * cell + 1e-7,
                        lo[1] + (j as f64 + 0.5) * cell + 1e-7,
                    ];
                    if polys.iter().any(|poly| inside(poly, p)) {
                        push(&mut out, [p[0], p[1], 0.0], [0.0, 0.0, 1.0], w);
                    }
                }
            }
            (out, thickness_m / 2.0)
        }
        Shape::Wire {
            diameter_m,
            closed,
            points,
        } => {
            let n = points.len();
            let nseg = if *closed { n } else { n - 1 };
            let area = PI * diameter_m * diameter_m / 4.0;
            for i in 0..nseg {
                let a = points[i];
                let b = points[(i + 1) % n];
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                let l = dx.hypot(dy);
                if l < 1e-9 {
                    continue;
                }
                let k = (l / SHEET_CELL_M).ceil() as usize;
                let u = [dx / l, dy / l, 0.0];
                for s in 0..k {
                    let t = (s as f64 + 0.5) / k as f64;
                    push(
                        &mut out,
                        [a[0] + t * dx, a[1] + t * dy, 0.0],
                        u,
                        rod_weights(area * l / k as f64, true, *diameter_m),
                    );
                }
            }
            (out, diameter_m / 2.0)
        }
        Shape::Sphere {
            diameter_m,
            shell_m,
        } => {
            let r = diameter_m / 2.0;
            if *shell_m > 0.0 && *shell_m < r {
                let area = 4.0 * PI * r * r;
                let count = ((area / (SHEET_CELL_M * SHEET_CELL_M)).ceil() as usize).max(16);
                let golden = PI * (3.0 - 5f64.sqrt());
                for i in 0..count {
                    let z = 1.0 - 2.0 * (i as f64 + 0.5) / count as f64;
                    let rr = (1.0 - z * z).sqrt();
                    let t = golden * i as f64;
                    let n = [rr * t.cos(), rr * t.sin(), z];
                    push(
                        &mut out,
                        [r * n[0], r * n[1], r * n[2]],
                        n,
                        sheet_weights(area / count as f64, *shell_m),
                    );
                }
                (out, shell_m / 2.0)
            } else {
                let cell = (diameter_m / 4.0).min(SHEET_CELL_M);
                let k = (diameter_m / cell).ceil() as i64;
                let mut pts = Vec::new();
                for i in 0..k {
                    for j in 0..k {
                        for l in 0..k {
                            let p = [
                                (i as f64 + 0.5) * cell - r,
                                (j as f64 + 0.5) * cell - r,
                                (l as f64 + 0.5) * cell - r,
                            ];
                            if p[0] * p[0] + p[1] * p[1] + p[2] * p[2] <= r * r {
                                pts.push(p);
                            }
                        }
                    }
                }
                let v = 4.0 / 3.0 * PI * r * r * r / pts.len().max(1) as f64;
                for p in pts {
                    push(&mut out, p, [0.0, 0.0, 1.0], sphere_weights(v));
                }
                (out, cell / 2.0)
            }
        }
        Shape::Cylinder {
            diameter_m,
            length_m,
            wall_m,
        } => {
            let r = diameter_m / 2.0;
            let cell = (diameter_m.max(*length_m) / 20.0).clamp(0.008, 0.02);
            let nl = ((length_m / cell).ceil() as usize).max(1);
            let axis = [1.0, 0.0, 0.0];
            if *wall_m > 0.0 && *wall_m < r {
                let nt = ((TAU * r / cell).ceil() as usize).max(8);
                let da = TAU * r * length_m / (nl * nt) as f64;
                for i in 0..nl {
                    let x = (i as f64 + 0.5) / nl as f64 * length_m - length_m / 2.0;
                    for j in 0..nt {
                        let t = TAU * j as f64 / nt as f64;
                        let n = [0.0, t.cos(), t.sin()];
                        push(
                            &mut out,
                            [x, r * n[1], r * n[2]],
                            n,
                            sheet_weights(da, *wall_m),
                        );
                    }
                }
                // End caps.
                let k = ((diameter_m / cell).ceil() as usize).max(1);
                let c = diameter_m / k as f64;
                for x in [-length_m / 2.0, length_m / 2.0] {
                    for i in 0..k {
                        for j in 0..k {
                            let (y, z) = ((i as f64 + 0.5) * c - r, (j as f64 + 0.5) * c - r);
                            if y * y + z * z <= r * r {
                                push(&mut out, [x, y, z], axis, sheet_weights(c * c, *wall_m));
                            }
                        }
                    }
                }
                (out, wall_m / 2.0)
            } else {
                let k = ((diameter_m / cell).ceil() as usize).max(1);
                let c = diameter_m / k as f64;
                let mut cross = Vec::new();
                for i in 0..k {
                    for j in 0..k {
                        let (y, z) = ((i as f64 + 0.5) * c - r, (j as f64 + 0.5) * c - r);
                        if k == 1 || y * y + z * z <= r * r {
                            cross.push((y, z));
                        }
                    }
                }
                let v = PI * r * r * length_m / (nl * cross.len().max(1)) as f64;
                let slender = *length_m > 4.0 * diameter_m;
                for i in 0..nl {
                    let x = (i as f64 + 0.5) / nl as f64 * length_m - length_m / 2.0;
                    for &(y, z) in &cross {
                        push(
                            &mut out,
                            [x, y, z],
                            axis,
                            rod_weights(v, slender, *diameter_m),
                        );
                    }
                }
                (out, (c / 2.0).min(r))
            }
        }
        Shape::Cluster { parts } => {
            for part in parts {
                let (els, _) = local_elements(&Shape::Sphere {
                    diameter_m: part.diameter_m,
                    shell_m: 0.0,
                });
                for e in els {
                    // Parts sit with their tops at the cluster's top, minus their extra depth.
                    let p = [
                        e.p[0] + part.dx_m,
                        e.p[1] + part.dy_m,
                        e.p[2] - part.diameter_m / 2.0 - part.dz_m,
                    ];
                    push(&mut out, p, e.u, e.w);
                }
            }
            (out, 0.0)
        }
    }
}

/// Rotation of a target-frame vector by dip (about y, +x going down) then yaw (about z).
fn rotate(v: [f64; 3], dip: f64, yaw: f64) -> [f64; 3] {
    let (sd, cd) = dip.sin_cos();
    let x = v[0] * cd + v[2] * sd;
    let z = -v[0] * sd + v[2] * cd;
    let (sy, cy) = yaw.sin_cos();
    [x * cy - v[1] * sy, x * sy + v[1] * cy, z]
}

impl TargetBody {
    /// Cuts a target into elements placed on the terrain's soil surface.
    pub fn build(spec: &TargetSpec, terrain: &Terrain) -> Self {
        let (local, pad) = local_elements(&spec.shape);
        let dip = spec.dip_deg.to_radians();
        let yaw = spec.yaw_deg.to_radians();
        let mut elements: Vec<Element> = local
            .iter()
            .map(|e| Element {
                p: rotate(e.p, dip, yaw),
                u: rotate(e.u, dip, yaw),
                w: e.w,
            })
            .collect();
        let top = elements
            .iter()
            .map(|e| e.p[2])
            .fold(f64::NEG_INFINITY, f64::max);
        let ground = terrain.soil.height(spec.x_m, spec.y_m);
        let dz = ground - spec.depth_m - pad - top;
        for e in &mut elements {
            e.p = [e.p[0] + spec.x_m, e.p[1] + spec.y_m, e.p[2] + dz];
        }
        let n = elements.len().max(1) as f64;
        let mut centre = [0.0; 3];
        for e in &elements {
            for k in 0..3 {
                centre[k] += e.p[k] / n;
            }
        }
        let radius = elements
            .iter()
            .map(|e| {
                ((e.p[0] - centre[0]).powi(2)
                    + (e.p[1] - centre[1]).powi(2)
                    + (e.p[2] - centre[2]).powi(2))
                .sqrt()
            })
            .fold(0.0, f64::max)
            + 0.02;
        Self {
            id: spec.id.clone(),
            kind: spec.kind,
            material: spec.material,
            elements,
            centre,
            radius,
        }
    }
}

/// Footprint polygons of a target in the field frame (its outline seen from above).
pub fn footprint(spec: &TargetSpec) -> Vec<Polygon> {
    let dip = spec.dip_deg.to_radians();
    let yaw = spec.yaw_deg.to_radians();
    let local: Vec<Polygon> = match &spec.shape {
        Shape::Sphere { diameter_m, .. } => vec![vec![circle([0.0, 0.0], diameter_m / 2.0, 32)]],
        Shape::Cylinder {
            diameter_m,
            length_m,
            ..
        } => {
            // Projection of a dipped cylinder: a rectangle along its axis.
            let l = length_m * dip.cos().abs() + diameter_m * dip.sin().abs();
            if l <= *diameter_m * 1.0001 && dip.sin().abs() > 0.99 {
                vec![vec![circle([0.0, 0.0], diameter_m / 2.0, 32)]]
            } else {
                vec![vec![rect(l, *diameter_m)]]
            }
        }
        Shape::Cluster { parts } => parts
            .iter()
            .map(|p| vec![circle([p.dx_m, p.dy_m], p.diameter_m / 2.0, 16)])
            .collect(),
        flat => flat_outline(flat).unwrap_or_default(),
    };
    // Cylinders and spheres are already projected; flat shapes are dipped here.
    let flat = !matches!(
        spec.shape,
        Shape::Sphere { .. } | Shape::Cylinder { .. } | Shape::Cluster { .. }
    );
    local
        .into_iter()
        .map(|poly| {
            poly.into_iter()
                .map(|ring| {
                    ring.into_iter()
                        .map(|p| {
                            let q = rotate([p[0], p[1], 0.0], if flat { dip } else { 0.0 }, yaw);
                            [q[0] + spec.x_m, q[1] + spec.y_m]
                        })
                        .collect()
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builtin;
    use crate::scenario::TerrainSpec;

    fn flat() -> Terrain {
        Terrain::generate(
            &TerrainSpec {
                margin_m: 0.5,
                ..TerrainSpec::default()
            },
            &[[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0]],
        )
    }

    fn spec(shape: Shape, depth_m: f64) -> TargetSpec {
        TargetSpec {
            id: "t".into(),
            kind: TargetKind::Clutter,
            material: Material::Steel,
            x_m: 0.0,
            y_m: 0.0,
            depth_m,
            yaw_deg: 0.0,
            dip_deg: 0.0,
            shape,
        }
    }

    #[test]
    fn element_totals_match_the_shapes() {
        // (shape, expected total sheet area or volume, tolerance)
        let cases = [
            (builtin::strip_i(), 0.32 * 0.03, 0.02),
            (builtin::strip_l(), (0.33 + 0.22 - 0.03) * 0.03, 0.03),
            (builtin::strip_e(), (0.33 + 0.32 + 0.16 + 0.22) * 0.03, 0.03),
            (
                Shape::Disc {
                    diameter_m: 0.1,
                    thickness_m: 0.001,
                },
                PI * 0.05 * 0.05,
                0.03,
            ),
        ];
        for (shape, area, tol) in cases {
            let t = TargetBody::build(&spec(shape.clone(), 0.0), &flat());
            let total: f64 = t.elements.iter().map(|e| e.w.mag_tr).sum::<f64>();
            let thickness = match shape {
                Shape::Strips { thickness_m, .. } | Shape::Disc { thickness_m, .. } => thickness_m,
                _ => 1.0,
            };
            let got = total / thickness;
            assert!((got - area).abs() < tol * area, "area {got} vs {area}");
        }
        let sphere = TargetBody::build(
            &spec(
                Shape::Sphere {
                    diameter_m: 0.06,
                    shell_m: 0.0,
                },
                0.1,
            ),
            &flat(),
        );
        let v: f64 = sphere.elements.iter().map(|e| e.w.eddy_ax).sum();
        assert!((v - PI / 6.0 * 0.06f64.powi(3)).abs() < 1e-9);
    }

    #[test]
    fn depth_puts_the_top_below_ground() {
        for depth in [0.0, 0.05, 0.3] {
            let t = TargetBody::build(
                &spec(
                    Shape::Cylinder {
                        diameter_m: 0.08,
                        length_m: 0.3,
                        wall_m: 0.005,
                    },
                    depth,
                ),
                &flat(),
            );
            let top = t
                .elements
                .iter()
                .map(|e| e.p[2])
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(
                (top - (-depth - 0.0025)).abs() < 1e-9,
                "top {top} for depth {depth}"
            );
        }
    }

    #[test]
    fn footprints_are_oriented_rings() {
        let loop_fp = footprint(&spec(builtin::copper_loop(), 0.0));
        assert_eq!(loop_fp.len(), 1);
        assert_eq!(
            loop_fp[0].len(),
            2,
            "a closed wire has an outer ring and a hole"
        );
        assert!(ring_area(&loop_fp[0][0]) > 0.0 && ring_area(&loop_fp[0][1]) < 0.0);
        let l = footprint(&spec(builtin::strip_l(), 0.0));
        let area = ring_area(&l[0][0]);
        assert!(
            (area - (0.33 + 0.22 - 0.03) * 0.03).abs() < 1e-6,
            "L outline area {area}"
        );
    }
}
