//! Coverage of a field on a square grid: which cells a coil's footprint has passed
//! over (the HRATC judge's 5 cm measure). The robot keeps one to plan its gap lanes;
//! the base station builds one from the stored samples for the mission report.

use serde::{Deserialize, Serialize};

use crate::geometry::inside_rings;

/// Coverage of the field polygon on a square grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoverageGrid {
    origin: [f64; 2],
    cell_m: f64,
    nx: usize,
    ny: usize,
    inside: Vec<bool>,
    covered: Vec<bool>,
    n_inside: usize,
    n_covered: usize,
}

impl CoverageGrid {
    /// A grid over the polygon's bounding box; cells count when their centre is inside.
    pub fn new(field: &[[f64; 2]], cell_m: f64) -> Self {
        Self::over(&[field], cell_m)
    }

    /// A grid over several fields (each robot's, say): a cell counts when its centre
    /// lies inside any of them, so where they overlap it counts once.
    pub fn over<F: AsRef<[[f64; 2]]>>(fields: &[F], cell_m: f64) -> Self {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in fields.iter().flat_map(|f| f.as_ref()) {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let cell_m = cell_m.max(1e-3);
        let (nx, ny) = if lo[0].is_finite() {
            (
                ((hi[0] - lo[0]) / cell_m).ceil() as usize,
                ((hi[1] - lo[1]) / cell_m).ceil() as usize,
            )
        } else {
            (0, 0)
        };
        let mut inside = vec![false; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (
                    lo[0] + (i as f64 + 0.5) * cell_m,
                    lo[1] + (j as f64 + 0.5) * cell_m,
                );
                inside[j * nx + i] = fields.iter().any(|f| inside_rings(&[f.as_ref()], x, y));
            }
        }
        let n_inside = inside.iter().filter(|v| **v).count();
        Self {
            origin: lo,
            cell_m,
            nx,
            ny,
            inside,
            covered: vec![false; nx * ny],
            n_inside,
            n_covered: 0,
        }
    }

    /// Marks the cells whose centres lie within `radius_m` of a point.
    pub fn mark_disk(&mut self, x_m: f64, y_m: f64, radius_m: f64) {
        if self.nx == 0 || !(x_m.is_finite() && y_m.is_finite()) {
            return;
        }
        let c = self.cell_m;
        let fx = (x_m - self.origin[0]) / c - 0.5;
        let fy = (y_m - self.origin[1]) / c - 0.5;
        let r = radius_m / c;
        let (i0, i1) = (
            (fx - r).ceil().max(0.0) as i64,
            (fx + r).floor().min(self.nx as f64 - 1.0) as i64,
        );
        let (j0, j1) = (
            (fy - r).ceil().max(0.0) as i64,
            (fy + r).floor().min(self.ny as f64 - 1.0) as i64,
        );
        let r2 = r * r;
        for j in j0..=j1 {
            let dy = j as f64 - fy;
            for i in i0..=i1 {
                let dx = i as f64 - fx;
                if dx * dx + dy * dy <= r2 {
                    let k = j as usize * self.nx + i as usize;
                    if self.inside[k] && !self.covered[k] {
                        self.covered[k] = true;
                        self.n_covered += 1;
                    }
                }
            }
        }
    }

    /// Share of the field's cells covered.
    pub fn fraction(&self) -> f64 {
        if self.n_inside == 0 {
            0.0
        } else {
            self.n_covered as f64 / self.n_inside as f64
        }
    }

    pub fn field_area_m2(&self) -> f64 {
        self.n_inside as f64 * self.cell_m * self.cell_m
    }

    pub fn covered_area_m2(&self) -> f64 {
        self.n_covered as f64 * self.cell_m * self.cell_m
    }

    /// Whether the cell holding a point is covered; `None` outside the field.
    pub fn is_covered(&self, x_m: f64, y_m: f64) -> Option<bool> {
        let fx = ((x_m - self.origin[0]) / self.cell_m).floor();
        let fy = ((y_m - self.origin[1]) / self.cell_m).floor();
        if !(fx >= 0.0 && fy >= 0.0 && fx < self.nx as f64 && fy < self.ny as f64) {
            return None;
        }
        let k = fy as usize * self.nx + fx as usize;
        self.inside[k].then_some(self.covered[k])
    }

    /// Groups of touching (8-connected) uncovered field cells with at least
    /// `min_cells` cells, as lists of cell centres.
    pub fn uncovered_clusters(&self, min_cells: usize) -> Vec<Vec<[f64; 2]>> {
        let open = |k: usize| self.inside[k] && !self.covered[k];
        let mut seen = vec![false; self.nx * self.ny];
        let mut out = vec![];
        for start in 0..self.nx * self.ny {
            if seen[start] || !open(start) {
                continue;
            }
            seen[start] = true;
            let mut stack = vec![start];
            let mut cells = vec![];
            while let Some(k) = stack.pop() {
                let (i, j) = ((k % self.nx) as i64, (k / self.nx) as i64);
                cells.push([
                    self.origin[0] + (i as f64 + 0.5) * self.cell_m,
                    self.origin[1] + (j as f64 + 0.5) * self.cell_m,
                ]);
                for dj in -1..=1i64 {
                    for di in -1..=1i64 {
                        let (ni, nj) = (i + di, j + dj);
                        if ni < 0 || nj < 0 || ni >= self.nx as i64 || nj >= self.ny as i64 {
                            continue;
                        }
                        let nk = nj as usize * self.nx + ni as usize;
                        if !seen[nk] && open(nk) {
                            seen[nk] = true;
                            stack.push(nk);
                        }
                    }
                }
            }
            if cells.len() >= min_cells {
                out.push(cells);
            }
        }
        out
    }

    /// A copy with every uncovered patch smaller than `min_cells` counted as
    /// covered: specks between sweeps, far smaller than the detector's reach,
    /// that must not forbid the wheels a path (the patches at least that big
    /// stay open).
    pub fn with_specks_filled(&self, min_cells: usize) -> CoverageGrid {
        let mut g = self.clone();
        for cells in self.uncovered_clusters(1) {
            if cells.len() < min_cells {
                for c in cells {
                    g.mark_disk(c[0], c[1], self.cell_m / 4.0);
                }
            }
        }
        g
    }

    /// Centres of the field cells not yet covered.
    pub fn uncovered(&self) -> Vec<[f64; 2]> {
        let mut out = vec![];
        for j in 0..self.ny {
            for i in 0..self.nx {
                let k = j * self.nx + i;
                if self.inside[k] && !self.covered[k] {
                    out.push([
                        self.origin[0] + (i as f64 + 0.5) * self.cell_m,
                        self.origin[1] + (j as f64 + 0.5) * self.cell_m,
                    ]);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_by_hand() {
        let field = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let mut g = CoverageGrid::new(&field, 0.05);
        assert!((g.field_area_m2() - 1.0).abs() < 1e-9);
        // A disk of 0.1 m radius at a cell centre covers the centres within 2 cells: 13 cells.
        g.mark_disk(0.525, 0.525, 0.1);
        assert_eq!(g.covered_area_m2() / 0.0025, 13.0);
        // Marking again adds nothing; outside the field adds nothing.
        g.mark_disk(0.525, 0.525, 0.1);
        g.mark_disk(5.0, 5.0, 0.1);
        assert!((g.fraction() - 13.0 / 400.0).abs() < 1e-12);
        // Sweeping a row of disks over the whole square covers it.
        for i in 0..=20 {
            for j in 0..=20 {
                g.mark_disk(i as f64 * 0.05, j as f64 * 0.05, 0.1);
            }
        }
        assert_eq!(g.fraction(), 1.0);
        assert!(g.uncovered().is_empty());
    }

    #[test]
    fn overlapping_fields_count_their_shared_cells_once() {
        let a = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let b = vec![[0.5, 0.0], [1.5, 0.0], [1.5, 1.0], [0.5, 1.0]];
        let g = CoverageGrid::over(&[a, b], 0.05);
        assert!(
            (g.field_area_m2() - 1.5).abs() < 1e-9,
            "{}",
            g.field_area_m2()
        );
        assert_eq!(g.is_covered(1.2, 0.5), Some(false));
        assert_eq!(g.is_covered(1.7, 0.5), None);
    }
}
