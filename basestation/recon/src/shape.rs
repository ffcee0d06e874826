//! From an estimate grid to a shape: automatic threshold, parts and holes, outline rings by
//! marching squares (GeoJSON), skeleton by thinning, and the geometric features.

use serde::Serialize;
use serde_json::{Value, json};

use crate::grid::{Grid, percentile};
use crate::ridge::{RidgeConfig, add_ridge_arms};

/// How the estimate is cut into metal / no metal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Threshold {
    /// Otsu's threshold over the positive values.
    Otsu,
    /// This share of the robust maximum (99.5th percentile of positive values).
    Fraction(f64),
}

/// Settings of segmentation and shape analysis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ShapeConfig {
    pub threshold: Threshold,
    /// A part smaller than this share of the largest one is noise, not a part.
    pub min_part_share: f64,
    /// Holes smaller than this are filled (m^2).
    pub min_hole_m2: f64,
    /// Skeleton spurs shorter than this are pruned (m).
    pub min_branch_m: f64,
    /// Ridge arms drawn into the thresholded mask (None: the threshold alone).
    pub ridge: Option<RidgeConfig>,
}

impl Default for ShapeConfig {
    fn default() -> Self {
        Self {
            threshold: Threshold::Fraction(0.4),
            min_part_share: 0.15,
            min_hole_m2: 6e-4,
            min_branch_m: 0.04,
            ridge: None,
        }
    }
}

/// Geometry of the segmented shape.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Features {
    /// Metal area (m^2).
    pub area_m2: f64,
    /// Extent along the principal axis (m).
    pub length_m: f64,
    /// Extent across the principal axis (m).
    pub width_m: f64,
    /// Principal axis, degrees counter-clockwise from +x, in [0, 180).
    pub orientation_deg: f64,
    /// length / width.
    pub elongation: f64,
    /// Enclosed holes (larger than the noise floor).
    pub holes: usize,
    /// Total hole area (m^2).
    pub hole_area_m2: f64,
    /// Connected parts.
    pub parts: usize,
    /// Skeleton branches after spur pruning (a closed loop counts as one).
    pub skeleton_branches: usize,
    /// Skeleton end points (arm tips).
    pub skeleton_ends: usize,
    /// Total length of the thinned skeleton (m): each arm stops about half its width
    /// short of the metal's end, which the class rules' thresholds allow for.
    pub skeleton_length_m: f64,
    /// Area over the skeleton's length with its arms followed on to the outline, or over
    /// the principal length where that is longer (a compact body's skeleton is a point):
    /// the mean strip width (m). (Over the thinned length alone a 3 cm bar with a blunt
    /// end read 6 cm.)
    pub mean_width_m: f64,
    /// Area over the area of the oriented bounding box (0..1).
    pub fill: f64,
}

/// A segmented shape: kept cells, threshold used, features and outline.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmented {
    pub mask: Vec<bool>,
    pub threshold: f64,
    pub features: Features,
    pub geojson: Value,
}

/// Cuts `estimate` (only its supported cells) and describes what remains.
pub fn segment(estimate: &Grid, cfg: &ShapeConfig) -> Segmented {
    let (nx, ny) = (estimate.nx, estimate.ny);
    let positive: Vec<f64> = estimate
        .values
        .iter()
        .zip(&estimate.support)
        .filter(|(v, s)| **s && **v > 0.0)
        .map(|(v, _)| *v)
        .collect();
    let robust_max = if positive.is_empty() {
        f64::INFINITY
    } else {
        let mut p = positive.clone();
        percentile(&mut p, 0.995)
    };
    let threshold = match cfg.threshold {
        _ if positive.is_empty() => f64::INFINITY,
        Threshold::Otsu => otsu(&positive),
        Threshold::Fraction(f) => f * robust_max,
    };
    let mut raw: Vec<bool> = estimate
        .values
        .iter()
        .zip(&estimate.support)
        .map(|(v, s)| *s && *v > threshold)
        .collect();
    if let Some(ridge) = &cfg.ridge
        && robust_max.is_finite()
    {
        raw = add_ridge_arms(&raw, estimate, robust_max, ridge);
    }
    let mask = keep_parts(&raw, nx, ny, cfg.min_part_share);
    let mask = fill_small_holes(&mask, nx, ny, cfg.min_hole_m2 / estimate.cell_m.powi(2));
    let features = describe(&mask, estimate, cfg);
    let geojson = outline_geojson(&mask, estimate);
    Segmented {
        mask,
        threshold,
        features,
        geojson,
    }
}

/// The segmented shape redrawn as its skeleton widened by `half_width_m` on each side:
/// for wires and loops thinner than the kernel resolves, whose thresholded blob is mostly
/// blur, the centre line is the part of the estimate that can be trusted.
pub fn centreline_band(
    seg: &Segmented,
    estimate: &Grid,
    cfg: &ShapeConfig,
    half_width_m: f64,
) -> Segmented {
    let (nx, ny) = (estimate.nx, estimate.ny);
    let line = skeleton(&seg.mask, nx, ny);
    let r = (half_width_m / estimate.cell_m).round() as isize;
    let mut band = vec![false; nx * ny];
    for j in 0..ny as isize {
        for i in 0..nx as isize {
            if !line[j as usize * nx + i as usize] {
                continue;
            }
            for dj in -r..=r {
                for di in -r..=r {
                    let (a, b) = (i + di, j + dj);
                    if di * di + dj * dj <= r * r
                        && a >= 0
                        && b >= 0
                        && a < nx as isize
                        && b < ny as isize
                    {
                        band[b as usize * nx + a as usize] = true;
                    }
                }
            }
        }
    }
    Segmented {
        features: describe(&band, estimate, cfg),
        geojson: outline_geojson(&band, estimate),
        mask: band,
        threshold: seg.threshold,
    }
}

/// Otsu's threshold over a histogram of 128 bins.
pub fn otsu(values: &[f64]) -> f64 {
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return lo;
    }
    const BINS: usize = 128;
    let mut hist = [0usize; BINS];
    for v in values {
        let b = (((v - lo) / (hi - lo)) * BINS as f64) as usize;
        hist[b.min(BINS - 1)] += 1;
    }
    let total = values.len() as f64;
    let sum_all: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, c)| i as f64 * *c as f64)
        .sum();
    let (mut w0, mut sum0, mut best, mut best_k) = (0.0, 0.0, -1.0, 0);
    for (k, c) in hist.iter().enumerate() {
        w0 += *c as f64;
        sum0 += k as f64 * *c as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let m0 = sum0 / w0;
        let m1 = (sum_all - sum0) / w1;
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_k = k;
        }
    }
    lo + (best_k as f64 + 1.0) / BINS as f64 * (hi - lo)
}

/// Labels connected components (8- or 4-connected); returns labels (0 = none) and sizes.
pub fn label(mask: &[bool], nx: usize, ny: usize, eight: bool) -> (Vec<usize>, Vec<usize>) {
    let mut labels = vec![0usize; mask.len()];
    let mut sizes = vec![0usize];
    let mut stack = Vec::new();
    for start in 0..mask.len() {
        if !mask[start] || labels[start] != 0 {
            continue;
        }
        let id = sizes.len();
        sizes.push(0);
        labels[start] = id;
        stack.push(start);
        while let Some(p) = stack.pop() {
            sizes[id] += 1;
            let (i, j) = ((p % nx) as isize, (p / nx) as isize);
            for (di, dj) in NEIGHBOURS {
                if !eight && di != 0 && dj != 0 {
                    continue;
                }
                let (a, b) = (i + di, j + dj);
                if a < 0 || b < 0 || a >= nx as isize || b >= ny as isize {
                    continue;
                }
                let q = b as usize * nx + a as usize;
                if mask[q] && labels[q] == 0 {
                    labels[q] = id;
                    stack.push(q);
                }
            }
        }
    }
    (labels, sizes)
}

const NEIGHBOURS: [(isize, isize); 8] = [
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
];

fn keep_parts(mask: &[bool], nx: usize, ny: usize, min_share: f64) -> Vec<bool> {
    let (labels, sizes) = label(mask, nx, ny, true);
    let largest = sizes.iter().copied().max().unwrap_or(0);
    let floor = ((largest as f64 * min_share).ceil() as usize).max(3);
    labels
        .iter()
        .map(|l| *l != 0 && sizes[*l] >= floor)
        .collect()
}

/// Background components (4-connected) that do not touch the border are holes.
fn holes(mask: &[bool], nx: usize, ny: usize) -> Vec<usize> {
    let bg: Vec<bool> = mask.iter().map(|m| !m).collect();
    let (labels, sizes) = label(&bg, nx, ny, false);
    let mut touches = vec![false; sizes.len()];
    for j in 0..ny {
        for i in 0..nx {
            if i == 0 || j == 0 || i == nx - 1 || j == ny - 1 {
                touches[labels[j * nx + i]] = true;
            }
        }
    }
    (1..sizes.len())
        .filter(|l| !touches[*l])
        .map(|l| sizes[l])
        .collect::<Vec<_>>()
        .into_iter()
        .collect()
}

fn fill_small_holes(mask: &[bool], nx: usize, ny: usize, min_cells: f64) -> Vec<bool> {
    let bg: Vec<bool> = mask.iter().map(|m| !m).collect();
    let (labels, sizes) = label(&bg, nx, ny, false);
    let mut touches = vec![false; sizes.len()];
    for j in 0..ny {
        for i in 0..nx {
            if i == 0 || j == 0 || i == nx - 1 || j == ny - 1 {
                touches[labels[j * nx + i]] = true;
            }
        }
    }
    mask.iter()
        .zip(&labels)
        .map(|(m, l)| *m || (*l != 0 && !touches[*l] && (sizes[*l] as f64) < min_cells))
        .collect()
}

fn describe(mask: &[bool], grid: &Grid, cfg: &ShapeConfig) -> Features {
    let (nx, ny) = (grid.nx, grid.ny);
    let c = grid.cell_m;
    let cells: Vec<(f64, f64)> = mask
        .iter()
        .enumerate()
        .filter(|(_, m)| **m)
        .map(|(k, _)| ((k % nx) as f64 * c, (k / nx) as f64 * c))
        .collect();
    if cells.is_empty() {
        return Features::default();
    }
    let area_m2 = cells.len() as f64 * c * c;
    let pca = principal_axes(&cells, c);
    let (_, sizes) = label(mask, nx, ny, true);
    let hole_sizes = holes(mask, nx, ny);
    let skel = skeleton(mask, nx, ny);
    let prune_cells = (cfg.min_branch_m / c).max(2.0);
    let (skel, branches, ends) = prune_and_count(skel, nx, ny, prune_cells);
    let skeleton_cells = polyline_cells(&skel, nx, ny) + 1.0;
    let skeleton_length_m = (skeleton_cells * c).max(c);
    let reach: f64 = end_reaches(mask, &skel, nx, ny).iter().map(|r| r.2).sum();
    Features {
        area_m2,
        length_m: pca.length,
        width_m: pca.width,
        orientation_deg: pca.orientation_deg,
        elongation: pca.length / pca.width.max(c),
        holes: hole_sizes.len(),
        hole_area_m2: hole_sizes.iter().sum::<usize>() as f64 * c * c,
        parts: sizes.len() - 1,
        skeleton_branches: branches,
        skeleton_ends: ends,
        skeleton_length_m,
        mean_width_m: area_m2 / ((skeleton_cells + reach) * c).max(pca.length).max(c),
        fill: area_m2 / (pca.length * pca.width).max(c * c),
    }
}

/// Where the pruned skeleton of `mask` ends (arm tips), in the grid's x/y frame (m): the
/// points [`Features::skeleton_ends`] counts.
pub fn skeleton_tips(mask: &[bool], grid: &Grid, cfg: &ShapeConfig) -> Vec<[f64; 2]> {
    let (nx, ny) = (grid.nx, grid.ny);
    let prune_cells = (cfg.min_branch_m / grid.cell_m).max(2.0);
    let (skel, _, _) = prune_and_count(skeleton(mask, nx, ny), nx, ny, prune_cells);
    end_reaches(mask, &skel, nx, ny)
        .into_iter()
        .map(|(i, j, _)| {
            let at = |v: f64| v * grid.cell_m;
            [grid.x_m(0) + at(i), grid.y_m(0) + at(j)]
        })
        .collect()
}

/// How far each end of a pruned skeleton reaches on to the outline: thinning stops an
/// arm about half its width short of the metal's end, which shortens the skeleton (and
/// so inflates area / length) and pulls the arm tips inward. From each end the arm's
/// direction over its last cells is followed while it stays on `mask`; the result is
/// the tip where that leaves the mask (cell coordinates, fractional) and the distance
/// added (cells), per end in scan order.
fn end_reaches(mask: &[bool], skel: &[bool], nx: usize, ny: usize) -> Vec<(f64, f64, f64)> {
    const BACK_STEPS: usize = 5;
    let (_, _, ends) = branch_pieces(skel, nx, ny);
    let on = |m: &[bool], a: isize, b: isize| -> bool {
        a >= 0 && b >= 0 && a < nx as isize && b < ny as isize && m[b as usize * nx + a as usize]
    };
    let mut out = Vec::new();
    for (k, _) in ends.iter().enumerate().filter(|(_, e)| **e) {
        let (ei, ej) = ((k % nx) as isize, (k / nx) as isize);
        // Walk back along the arm, never revisiting a cell, stopping at a junction.
        let (mut ci, mut cj) = (ei, ej);
        let mut seen = vec![(ei, ej)];
        for _ in 0..BACK_STEPS {
            let next: Vec<(isize, isize)> = NEIGHBOURS
                .iter()
                .map(|(di, dj)| (ci + di, cj + dj))
                .filter(|(a, b)| on(skel, *a, *b) && !seen.contains(&(*a, *b)))
                .collect();
            // Prefer a side neighbour: on a stair-step arm both kinds touch the cell.
            let Some(&step) = next
                .iter()
                .find(|(a, b)| *a == ci || *b == cj)
                .or_else(|| next.first())
            else {
                break;
            };
            if next.len() > 2 {
                break;
            }
            seen.push(step);
            (ci, cj) = step;
        }
        let (dx, dy) = ((ei - ci) as f64, (ej - cj) as f64);
        let norm = dx.hypot(dy);
        if seen.len() < 3 || norm < 1.5 {
            out.push((ei as f64, ej as f64, 0.0));
            continue;
        }
        let (ux, uy) = (dx / norm, dy / norm);
        let mut reach = 0.0;
        let mut t = 0.5;
        while t <= (nx + ny) as f64 {
            let (x, y) = (ei as f64 + ux * t, ej as f64 + uy * t);
            if !on(mask, x.round() as isize, y.round() as isize) {
                break;
            }
            reach = t;
            t += 0.5;
        }
        out.push((ei as f64 + ux * reach, ej as f64 + uy * reach, reach));
    }
    out
}

/// Length of a one-cell-wide skeleton in cells: its steps between neighbours, a diagonal
/// step counting sqrt 2 unless the two cells also meet through a common side neighbour.
fn polyline_cells(s: &[bool], nx: usize, ny: usize) -> f64 {
    let at = |i: usize, j: isize| -> bool {
        j >= 0 && (j as usize) < ny && i < nx && s[j as usize * nx + i]
    };
    let mut len = 0.0;
    for j in 0..ny {
        for i in 0..nx {
            if !s[j * nx + i] {
                continue;
            }
            let j = j as isize;
            let (east, north) = (at(i + 1, j), at(i, j + 1));
            len += f64::from(u8::from(east)) + f64::from(u8::from(north));
            if at(i + 1, j + 1) && !east && !north {
                len += std::f64::consts::SQRT_2;
            }
            if i > 0 && at(i - 1, j + 1) && !at(i - 1, j) && !north {
                len += std::f64::consts::SQRT_2;
            }
        }
    }
    len
}

/// Principal axes of a point set of cells of size `cell`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axes {
    pub orientation_deg: f64,
    pub length: f64,
    pub width: f64,
}

/// Orientation (CCW from +x, [0, 180)) and extents along / across it, cells counted whole.
pub fn principal_axes(points: &[(f64, f64)], cell: f64) -> Axes {
    let n = points.len().max(1) as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for (x, y) in points {
        let (dx, dy) = (x - mx, y - my);
        sxx += dx * dx;
        syy += dy * dy;
        sxy += dx * dy;
    }
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (ux, uy) = (theta.cos(), theta.sin());
    let (mut a0, mut a1, mut b0, mut b1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in points {
        let a = x * ux + y * uy;
        let b = -x * uy + y * ux;
        a0 = a0.min(a);
        a1 = a1.max(a);
        b0 = b0.min(b);
        b1 = b1.max(b);
    }
    let mut deg = theta.to_degrees().rem_euclid(180.0);
    if deg >= 180.0 - 1e-9 {
        deg = 0.0;
    }
    Axes {
        orientation_deg: deg,
        length: a1 - a0 + cell,
        width: b1 - b0 + cell,
    }
}

/// Zhang-Suen thinning to a one-cell-wide 8-connected skeleton.
pub fn skeleton(mask: &[bool], nx: usize, ny: usize) -> Vec<bool> {
    let mut s = mask.to_vec();
    let at = |s: &[bool], i: isize, j: isize| -> bool {
        i >= 0 && j >= 0 && i < nx as isize && j < ny as isize && s[j as usize * nx + i as usize]
    };
    let mut remove = Vec::new();
    loop {
        let mut changed = false;
        for pass in 0..2 {
            remove.clear();
            for j in 0..ny as isize {
                for i in 0..nx as isize {
                    if !at(&s, i, j) {
                        continue;
                    }
                    // p2..p9 clockwise from north (y grows "north").
                    let p = [
                        at(&s, i, j + 1),
                        at(&s, i + 1, j + 1),
                        at(&s, i + 1, j),
                        at(&s, i + 1, j - 1),
                        at(&s, i, j - 1),
                        at(&s, i - 1, j - 1),
                        at(&s, i - 1, j),
                        at(&s, i - 1, j + 1),
                    ];
                    let b = p.iter().filter(|v| **v).count();
                    if !(2..=6).contains(&b) {
                        continue;
                    }
                    let a = (0..8).filter(|k| !p[*k] && p[(k + 1) % 8]).count();
                    if a != 1 {
                        continue;
                    }
                    let (n, e, so, w) = (p[0], p[2], p[4], p[6]);
                    let ok = if pass == 0 {
                        !(e && so && (n || w))
                    } else {
                        !(n && w && (e || so))
                    };
                    if ok {
                        remove.push(j as usize * nx + i as usize);
                    }
                }
            }
            for k in &remove {
                s[*k] = false;
            }
            changed |= !remove.is_empty();
        }
        if !changed {
            return s;
        }
    }
}

/// Crossing number of a skeleton cell: 1 = end, 2 = line, 3+ = junction.
fn crossing(s: &[bool], nx: usize, ny: usize, k: usize) -> (usize, usize) {
    let (i, j) = ((k % nx) as isize, (k / nx) as isize);
    let ring: Vec<bool> = NEIGHBOURS
        .iter()
        .map(|(di, dj)| {
            let (a, b) = (i + di, j + dj);
            a >= 0
                && b >= 0
                && a < nx as isize
                && b < ny as isize
                && s[b as usize * nx + a as usize]
        })
        .collect();
    let count = ring.iter().filter(|v| **v).count();
    let cn = (0..8).filter(|q| !ring[*q] && ring[(q + 1) % 8]).count();
    (cn, count)
}

/// Branch pieces: skeleton minus the 3x3 neighbourhoods of junctions, labelled.
fn branch_pieces(s: &[bool], nx: usize, ny: usize) -> (Vec<usize>, Vec<usize>, Vec<bool>) {
    let mut cut = s.to_vec();
    let mut ends = vec![false; s.len()];
    for k in 0..s.len() {
        if !s[k] {
            continue;
        }
        let (cn, count) = crossing(s, nx, ny, k);
        if cn >= 3 {
            let (i, j) = ((k % nx) as isize, (k / nx) as isize);
            for dj in -1..=1 {
                for di in -1..=1 {
                    let (a, b) = (i + di, j + dj);
                    if a >= 0 && b >= 0 && a < nx as isize && b < ny as isize {
                        cut[b as usize * nx + a as usize] = false;
                    }
                }
            }
        } else if count <= 1 || cn == 1 && count <= 2 {
            ends[k] = true;
        }
    }
    let (labels, sizes) = label(&cut, nx, ny, true);
    (labels, sizes, ends)
}

/// Removes end spurs shorter than `min_cells`, then counts branches and ends.
fn prune_and_count(
    mut s: Vec<bool>,
    nx: usize,
    ny: usize,
    min_cells: f64,
) -> (Vec<bool>, usize, usize) {
    for _ in 0..3 {
        let (labels, sizes, ends) = branch_pieces(&s, nx, ny);
        let has_junction = sizes.len() > 1 && s.iter().zip(&labels).any(|(v, l)| *v && *l == 0);
        if !has_junction {
            break;
        }
        let mut spur = vec![false; sizes.len()];
        for k in 0..s.len() {
            if ends[k] && labels[k] != 0 && (sizes[labels[k]] as f64) < min_cells {
                spur[labels[k]] = true;
            }
        }
        if !spur.iter().any(|v| *v) {
            break;
        }
        for k in 0..s.len() {
            if labels[k] != 0 && spur[labels[k]] {
                s[k] = false;
            }
        }
        // Re-thin: removing a spur can leave a thick knot at the junction.
        s = skeleton(&s, nx, ny);
    }
    let (_, sizes, ends) = branch_pieces(&s, nx, ny);
    let branches = sizes.iter().skip(1).filter(|n| **n >= 2).count();
    let end_count = ends.iter().filter(|e| **e).count();
    let any = usize::from(s.iter().any(|v| *v));
    (s, branches.max(any), end_count)
}

/// Outline of `mask` as closed rings by marching squares on the 0/1 field (8-connected
/// metal); outer rings counter-clockwise, holes clockwise, in the grid's x/y frame.
pub fn outline_rings(mask: &[bool], grid: &Grid) -> Vec<Vec<[f64; 2]>> {
    let (nx, ny) = (grid.nx, grid.ny);
    let w = nx + 2;
    let inside = |a: usize, b: usize| -> bool {
        a >= 1 && b >= 1 && a <= nx && b <= ny && mask[(b - 1) * nx + (a - 1)]
    };
    // Edge keys: horizontal edge from padded (a, b) to (a + 1, b) is 2 (b w + a); vertical to (a, b + 1) is +1.
    let point = |key: usize| -> [f64; 2] {
        let v = key / 2;
        let (a, b) = ((v % w) as f64, (v / w) as f64);
        let (pa, pb) = if key % 2 == 0 {
            (a + 0.5, b)
        } else {
            (a, b + 0.5)
        };
        [
            grid.x0_m + (pa - 1.0) * grid.cell_m,
            grid.y0_m + (pb - 1.0) * grid.cell_m,
        ]
    };
    let mut next = std::collections::HashMap::new();
    for b in 0..=ny {
        for a in 0..=nx {
            let c = [
                inside(a, b),
                inside(a + 1, b),
                inside(a + 1, b + 1),
                inside(a, b + 1),
            ];
            let edges = [
                2 * (b * w + a),
                2 * (b * w + a + 1) + 1,
                2 * ((b + 1) * w + a),
                2 * (b * w + a) + 1,
            ];
            let crossings: Vec<usize> = (0..4).filter(|k| c[*k] != c[(k + 1) % 4]).collect();
            if crossings.is_empty() {
                continue;
            }
            let saddle = crossings.len() == 4;
            for &k in &crossings {
                if !c[k] || c[(k + 1) % 4] {
                    continue;
                }
                let partner = if saddle {
                    (k + 1) % 4
                } else {
                    (1..4)
                        .map(|d| (k + 4 - d) % 4)
                        .find(|q| crossings.contains(q))
                        .unwrap_or(k)
                };
                next.insert(edges[k], edges[partner]);
            }
        }
    }
    let mut keys: Vec<usize> = next.keys().copied().collect();
    keys.sort_unstable();
    let mut seen = std::collections::HashSet::new();
    let mut rings = Vec::new();
    for start in keys {
        if seen.contains(&start) {
            continue;
        }
        let mut ring = Vec::new();
        let mut k = start;
        while seen.insert(k) {
            ring.push(point(k));
            match next.get(&k) {
                Some(n) => k = *n,
                None => break,
            }
        }
        if ring.len() >= 3 {
            ring.push(ring[0]);
            rings.push(ring);
        }
    }
    rings
}

/// Signed area of a closed ring (positive = counter-clockwise).
pub fn ring_area(ring: &[[f64; 2]]) -> f64 {
    0.5 * ring
        .windows(2)
        .map(|p| p[0][0] * p[1][1] - p[1][0] * p[0][1])
        .sum::<f64>()
}

/// Even-odd point-in-ring test.
pub fn in_ring(ring: &[[f64; 2]], x: f64, y: f64) -> bool {
    let mut inside = false;
    for p in ring.windows(2) {
        let ([x0, y0], [x1, y1]) = (p[0], p[1]);
        if (y0 > y) != (y1 > y) && x < x0 + (y - y0) * (x1 - x0) / (y1 - y0) {
            inside = !inside;
        }
    }
    inside
}

/// GeoJSON Polygon (one part) or MultiPolygon (several or none) of the mask's outline.
pub fn outline_geojson(mask: &[bool], grid: &Grid) -> Value {
    let rings = outline_rings(mask, grid);
    let (outer, inner): (Vec<_>, Vec<_>) = rings.into_iter().partition(|r| ring_area(r) > 0.0);
    let mut polys: Vec<Vec<Vec<[f64; 2]>>> = outer.into_iter().map(|r| vec![r]).collect();
    for hole in inner {
        let [x, y] = hole[0];
        let host = polys
            .iter()
            .enumerate()
            .filter(|(_, p)| in_ring(&p[0], x, y))
            .min_by(|a, b| ring_area(&a.1[0]).total_cmp(&ring_area(&b.1[0])))
            .map(|(i, _)| i);
        if let Some(i) = host {
            polys[i].push(hole);
        }
    }
    let round = |v: f64| (v * 1e5).round() / 1e5;
    let coords = |p: &Vec<Vec<[f64; 2]>>| -> Value {
        Value::Array(
            p.iter()
                .map(|r| {
                    Value::Array(
                        r.iter()
                            .map(|q| json!([round(q[0]), round(q[1])]))
                            .collect(),
                    )
                })
                .collect(),
        )
    };
    if polys.len() == 1 {
        json!({"type": "Polygon", "coordinates": coords(&polys[0])})
    } else {
        json!({"type": "MultiPolygon", "coordinates": polys.iter().map(coords).collect::<Vec<_>>()})
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A mask from an ASCII picture; the first text row is the top (largest y).
    fn picture(rows: &[&str]) -> (Vec<bool>, Grid) {
        let ny = rows.len();
        let nx = rows[0].len();
        let mut mask = vec![false; nx * ny];
        for (r, row) in rows.iter().enumerate() {
            for (i, ch) in row.chars().enumerate() {
                mask[(ny - 1 - r) * nx + i] = ch == '#';
            }
        }
        (mask, Grid::zeros(nx, ny, 0.0, 0.0, 0.01))
    }

    fn blow_up(rows: &[&str], k: usize) -> Vec<String> {
        rows.iter()
            .flat_map(|r| {
                let wide: String = r.chars().flat_map(|c| std::iter::repeat_n(c, k)).collect();
                std::iter::repeat_n(wide, k)
            })
            .collect()
    }

    struct Want {
        parts: usize,
        holes: usize,
        branches: usize,
        ends: usize,
    }

    fn check(rows: &[&str], want: Want) {
        let big = blow_up(rows, 3);
        let refs: Vec<&str> = big.iter().map(String::as_str).collect();
        let (mask, mut grid) = picture(&refs);
        grid.values = mask.iter().map(|m| if *m { 1.0 } else { 0.0 }).collect();
        let seg = segment(
            &grid,
            &ShapeConfig {
                min_branch_m: 0.03,
                ..ShapeConfig::default()
            },
        );
        let f = seg.features;
        assert_eq!(
            (f.parts, f.holes, f.skeleton_branches, f.skeleton_ends),
            (want.parts, want.holes, want.branches, want.ends),
            "{rows:?}: {f:?}"
        );
    }

    #[test]
    fn topology_of_letters() {
        let e = [
            "..........",
            ".#######..",
            ".#######..",
            ".##.......",
            ".##.......",
            ".######...",
            ".######...",
            ".##.......",
            ".##.......",
            ".#######..",
            ".#######..",
            "..........",
        ];
        check(
            &e,
            Want {
                parts: 1,
                holes: 0,
                branches: 3,
                ends: 3,
            },
        );
        let o = [
            "..........",
            ".########.",
            ".########.",
            ".##....##.",
            ".##....##.",
            ".##....##.",
            ".########.",
            ".########.",
            "..........",
        ];
        check(
            &o,
            Want {
                parts: 1,
                holes: 1,
                branches: 1,
                ends: 0,
            },
        );
        let two = [
            "..............",
            ".#####..#####.",
            ".#####..#####.",
            "..............",
        ];
        check(
            &two,
            Want {
                parts: 2,
                holes: 0,
                branches: 2,
                ends: 4,
            },
        );
        let bar = [
            "............",
            ".##########.",
            ".##########.",
            "............",
        ];
        check(
            &bar,
            Want {
                parts: 1,
                holes: 0,
                branches: 1,
                ends: 2,
            },
        );
    }

    #[test]
    fn tips_of_an_e_are_its_three_arm_ends() {
        let e = [
            "..........",
            ".#######..",
            ".##.......",
            ".######...",
            ".##.......",
            ".#######..",
            "..........",
        ];
        let big = blow_up(&e, 3);
        let refs: Vec<&str> = big.iter().map(String::as_str).collect();
        let (mask, grid) = picture(&refs);
        let cfg = ShapeConfig {
            min_branch_m: 0.03,
            ..ShapeConfig::default()
        };
        let tips = skeleton_tips(&mask, &grid, &cfg);
        assert_eq!(tips.len(), 3, "{tips:?}");
        // All three on the right, open side of the E.
        assert!(tips.iter().all(|t| t[0] > 0.12), "{tips:?}");
    }

    #[test]
    fn a_bars_width_and_tips_reach_its_ends() {
        // A 3 cm bar 32 cm long at 45 degrees on a 1 cm grid, one end blunt and 5 cm wide:
        // over the thinned skeleton alone its width read 6 cm.
        let n = 40;
        let mut mask = vec![false; n * n];
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (i as f64 - 4.0, j as f64 - 4.0);
                let along = (x + y) / std::f64::consts::SQRT_2;
                let across = (x - y) / std::f64::consts::SQRT_2;
                let half = if along > 26.0 { 2.5 } else { 1.5 };
                mask[j * n + i] = (0.0..=32.0).contains(&along) && across.abs() <= half;
            }
        }
        let grid = Grid::zeros(n, n, 0.0, 0.0, 0.01);
        let f = describe(&mask, &grid, &ShapeConfig::default());
        assert!(
            (0.025..0.04).contains(&f.mean_width_m),
            "mean width {:.3} m",
            f.mean_width_m
        );
        let tips = skeleton_tips(&mask, &grid, &ShapeConfig::default());
        assert_eq!(tips.len(), 2, "{tips:?}");
        let end = |t: &[f64; 2]| {
            let along = (t[0] / 0.01 - 4.0 + t[1] / 0.01 - 4.0) / std::f64::consts::SQRT_2;
            along.min(32.0 - along)
        };
        assert!(tips.iter().all(|t| end(t) < 2.5), "{tips:?}");
        // A compact 6 x 5 cm body, whose skeleton is about a point, is no wider than it is.
        let mut blob = vec![false; n * n];
        for j in 10..15 {
            for i in 10..16 {
                blob[j * n + i] = true;
            }
        }
        let f = describe(&blob, &grid, &ShapeConfig::default());
        assert!(
            f.mean_width_m <= 0.061,
            "mean width {:.3} m",
            f.mean_width_m
        );
    }

    #[test]
    fn skeleton_length_counts_diagonal_steps() {
        let n = 20;
        let mut diagonal = vec![false; n * n];
        let mut straight = vec![false; n * n];
        for k in 0..n {
            diagonal[k * n + k] = true;
            straight[5 * n + k] = true;
        }
        assert!((polyline_cells(&straight, n, n) - 19.0).abs() < 1e-9);
        let d = polyline_cells(&diagonal, n, n);
        assert!((d - 19.0 * std::f64::consts::SQRT_2).abs() < 1e-9, "{d}");
    }

    #[test]
    fn outline_of_a_square_with_hole() {
        let (mask, grid) = picture(&["#####", "#####", "##.##", "#####", "#####"]);
        let rings = outline_rings(&mask, &grid);
        let mut areas: Vec<f64> = rings.iter().map(|r| ring_area(r) / 1e-4).collect();
        areas.sort_by(f64::total_cmp);
        assert_eq!(areas.len(), 2, "{areas:?}");
        assert!((areas[0] + 0.5).abs() < 1e-9, "hole {areas:?}");
        assert!((areas[1] - 24.5).abs() < 1e-9, "outer {areas:?}");
        let gj = outline_geojson(&mask, &grid);
        assert_eq!(gj["type"], "Polygon");
        assert_eq!(gj["coordinates"].as_array().map(Vec::len), Some(2));
    }

    #[test]
    fn axes_of_a_tilted_bar() {
        let pts: Vec<(f64, f64)> = (0..40)
            .flat_map(|k| {
                let t = k as f64 * 0.01;
                (0..3).map(move |w| (t * 0.6 - w as f64 * 0.008, t * 0.8 + w as f64 * 0.006))
            })
            .collect();
        let a = principal_axes(&pts, 0.01);
        let want = 0.8f64.atan2(0.6).to_degrees();
        assert!((a.orientation_deg - want).abs() < 1.0, "{a:?}");
        assert!(a.length > 0.38 && a.width < 0.04, "{a:?}");
    }

    #[test]
    fn otsu_splits_two_clusters() {
        let mut v: Vec<f64> = (0..100).map(|k| k as f64 * 0.01).collect();
        v.extend((0..100).map(|k| 10.0 + k as f64 * 0.01));
        let t = otsu(&v);
        assert!(t > 1.0 && t < 10.0, "{t}");
    }
}
