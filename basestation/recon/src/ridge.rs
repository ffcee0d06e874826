//! Ridge lines of a metal estimate, and the arms they add to a thresholded mask.
//!
//! A strip narrower than the coil resolves comes out of the deconvolution as a ridge. When
//! it runs between two stronger strips (the E's middle bar between its outer arms) its
//! height can fall well under the global threshold, so the threshold keeps only a blob of
//! it or nothing, but the ridge, where the estimate is highest across its sharpest
//! downward curvature, still says where it runs. Ridge pieces that leave the thresholded
//! mask, touch it and run for a few centimetres are drawn in as arms.

use serde::Serialize;

use crate::grid::Grid;
use crate::shape::label;

/// Settings of the ridge arms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RidgeConfig {
    /// Ridge cells must stand above this share of the estimate's robust maximum.
    pub floor_fraction: f64,
    /// Curvature is measured between cells this far apart (m): about the kernel's
    /// resolution, so the bilinear upsampling's kinks do not read as ridges.
    pub step_m: f64,
    /// A ridge piece outside the mask must run at least this far to become an arm (m).
    pub min_arm_m: f64,
    /// An arm is drawn as its ridge widened by this much on each side (m).
    pub half_width_m: f64,
}

impl Default for RidgeConfig {
    fn default() -> Self {
        Self {
            floor_fraction: 0.1,
            step_m: 0.02,
            min_arm_m: 0.05,
            half_width_m: 0.015,
        }
    }
}

/// Cells on a ridge of `est`: above `floor`, curving down across the ridge (the Hessian's
/// smaller eigenvalue negative) and not below their neighbours one cell either way along
/// that eigenvalue's direction (non-maximum suppression, bilinear).
pub fn ridge_cells(est: &Grid, floor: f64, step: usize) -> Vec<bool> {
    let (nx, ny) = (est.nx as isize, est.ny as isize);
    let s = step.max(1) as isize;
    let v = |i: isize, j: isize| -> f64 {
        if i < 0 || j < 0 || i >= nx || j >= ny {
            0.0
        } else {
            est.values[(j * nx + i) as usize]
        }
    };
    let bilinear = |x: f64, y: f64| -> f64 {
        let (i, j) = (x.floor(), y.floor());
        let (fx, fy) = (x - i, y - j);
        let (i, j) = (i as isize, j as isize);
        (v(i, j) * (1.0 - fx) + v(i + 1, j) * fx) * (1.0 - fy)
            + (v(i, j + 1) * (1.0 - fx) + v(i + 1, j + 1) * fx) * fy
    };
    let mut out = vec![false; est.values.len()];
    for j in 0..ny {
        for i in 0..nx {
            let k = (j * nx + i) as usize;
            let f = est.values[k];
            if !est.support[k] || f <= floor {
                continue;
            }
            let a = v(i + s, j) - 2.0 * f + v(i - s, j);
            let c = v(i, j + s) - 2.0 * f + v(i, j - s);
            let b = 0.25 * (v(i + s, j + s) - v(i + s, j - s) - v(i - s, j + s) + v(i - s, j - s));
            let mid = 0.5 * (a + c);
            let lambda = mid - (0.25 * (a - c).powi(2) + b * b).sqrt();
            if lambda >= -1e-9 * f.abs().max(1e-300) {
                continue;
            }
            // Eigenvector of the smaller eigenvalue: the across-ridge direction.
            let (u1, u2) = ((b, lambda - a), (lambda - c, b));
            let (dx, dy) = if u1.0.hypot(u1.1) >= u2.0.hypot(u2.1) {
                u1
            } else {
                u2
            };
            let n = dx.hypot(dy);
            if n == 0.0 {
                continue;
            }
            let (dx, dy) = (dx / n, dy / n);
            let (x, y) = (i as f64, j as f64);
            if f >= bilinear(x + dx, y + dy) && f >= bilinear(x - dx, y - dy) {
                out[k] = true;
            }
        }
    }
    out
}

/// `mask` with the estimate's ridge arms drawn in: ridge lines (thinned) outside the
/// mask, in pieces that touch the mask and run at least `min_arm_m`, widened by
/// `half_width_m` on each side.
pub fn add_ridge_arms(mask: &[bool], est: &Grid, robust_max: f64, cfg: &RidgeConfig) -> Vec<bool> {
    let (nx, ny) = (est.nx, est.ny);
    let cell = est.cell_m;
    let step = (cfg.step_m / cell).round().max(1.0) as usize;
    let ridges = ridge_cells(est, cfg.floor_fraction * robust_max, step);
    let outside: Vec<bool> = ridges.iter().zip(mask).map(|(l, m)| *l && !m).collect();
    let (labels, sizes) = label(&outside, nx, ny, true);
    let near_mask = dilate(mask, nx, ny, 2);
    let mut touches = vec![false; sizes.len()];
    for (k, l) in labels.iter().enumerate() {
        if *l != 0 && near_mask[k] {
            touches[*l] = true;
        }
    }
    let min_cells = (cfg.min_arm_m / cell).ceil() as usize;
    let arms: Vec<bool> = labels
        .iter()
        .map(|l| *l != 0 && touches[*l] && sizes[*l] >= min_cells)
        .collect();
    if !arms.iter().any(|a| *a) {
        return mask.to_vec();
    }
    let r = (cfg.half_width_m / cell).round() as usize;
    let band = dilate(&arms, nx, ny, r);
    mask.iter().zip(&band).map(|(m, b)| *m || *b).collect()
}

/// Cells within `r` cells (Euclidean) of a set cell.
fn dilate(mask: &[bool], nx: usize, ny: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return mask.to_vec();
    }
    let r = r as isize;
    let mut out = vec![false; mask.len()];
    for j in 0..ny as isize {
        for i in 0..nx as isize {
            if !mask[j as usize * nx + i as usize] {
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
                        out[b as usize * nx + a as usize] = true;
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A horizontal ridge of height `peak` along row `row`, falling off across it.
    fn bar(grid: &mut Grid, row: usize, i0: usize, i1: usize, peak: f64) {
        for j in 0..grid.ny {
            for i in i0..i1 {
                let d = j as f64 - row as f64;
                let k = grid.index(i, j);
                grid.values[k] += peak * (-d * d / 8.0).exp();
            }
        }
    }

    #[test]
    fn ridge_cells_follow_the_crest_of_a_bar() {
        let mut g = Grid::zeros(40, 30, 0.0, 0.0, 0.01);
        bar(&mut g, 15, 5, 35, 1.0);
        let r = ridge_cells(&g, 0.1, 2);
        for i in 8..32 {
            assert!(r[g.index(i, 15)], "crest cell ({i}, 15)");
            assert!(
                !r[g.index(i, 11)] && !r[g.index(i, 19)],
                "flank at column {i}"
            );
        }
    }

    #[test]
    fn a_weak_arm_that_leaves_the_mask_is_drawn_in() {
        // A strong vertical spine and a weak bar from it: the threshold keeps the spine.
        let mut g = Grid::zeros(40, 30, 0.0, 0.0, 0.01);
        for j in 2..28 {
            for i in 0..40 {
                let d = i as f64 - 5.0;
                let k = g.index(i, j);
                g.values[k] += (-d * d / 8.0).exp();
            }
        }
        bar(&mut g, 15, 8, 30, 0.3);
        let mask: Vec<bool> = g.values.iter().map(|v| *v > 0.5).collect();
        assert!(!mask[g.index(20, 15)]);
        let with_arm = add_ridge_arms(&mask, &g, 1.0, &RidgeConfig::default());
        assert!(with_arm[g.index(20, 15)], "the arm's crest");
        assert!(!with_arm[g.index(20, 5)], "nothing beside the arm");
        // Without a ridge that leaves the mask nothing changes.
        let mut plain = Grid::zeros(40, 30, 0.0, 0.0, 0.01);
        bar(&mut plain, 15, 5, 35, 1.0);
        let m: Vec<bool> = plain.values.iter().map(|v| *v > 0.05).collect();
        assert_eq!(add_ridge_arms(&m, &plain, 1.0, &RidgeConfig::default()), m);
    }
}
