//! Scoring a reconstruction against a known footprint: GeoJSON polygons rasterised on a
//! common fine raster, IoU, a boundary-tolerant IoU, and principal-axis comparisons.

use serde_json::Value;

use crate::shape::{Axes, principal_axes};

/// A boolean raster: cell `(i, j)` covers `[x0 + i c, x0 + (i + 1) c) x [y0 + j c, ...)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    pub nx: usize,
    pub ny: usize,
    pub x0_m: f64,
    pub y0_m: f64,
    pub cell_m: f64,
    pub cells: Vec<bool>,
}

impl Raster {
    pub fn empty(x0_m: f64, y0_m: f64, x1_m: f64, y1_m: f64, cell_m: f64) -> Self {
        let nx = ((x1_m - x0_m) / cell_m).ceil().max(1.0) as usize;
        let ny = ((y1_m - y0_m) / cell_m).ceil().max(1.0) as usize;
        Self {
            nx,
            ny,
            x0_m,
            y0_m,
            cell_m,
            cells: vec![false; nx * ny],
        }
    }

    pub fn count(&self) -> usize {
        self.cells.iter().filter(|c| **c).count()
    }

    /// Cells whose centre lies inside the GeoJSON Polygon / MultiPolygon (holes respected).
    pub fn fill_geojson(&mut self, shape: &Value) {
        for poly in polygons(shape) {
            self.fill_polygon(&poly);
        }
    }

    fn fill_polygon(&mut self, rings: &[Vec<[f64; 2]>]) {
        let mut xs = Vec::new();
        for j in 0..self.ny {
            let y = self.y0_m + (j as f64 + 0.5) * self.cell_m;
            xs.clear();
            for ring in rings {
                for p in ring.windows(2) {
                    let ([x0, y0], [x1, y1]) = (p[0], p[1]);
                    if (y0 > y) != (y1 > y) {
                        xs.push(x0 + (y - y0) * (x1 - x0) / (y1 - y0));
                    }
                }
            }
            xs.sort_by(f64::total_cmp);
            for pair in xs.chunks_exact(2) {
                let a = ((pair[0] - self.x0_m) / self.cell_m - 0.5).ceil().max(0.0) as usize;
                let b = ((pair[1] - self.x0_m) / self.cell_m - 0.5).floor();
                if b < 0.0 {
                    continue;
                }
                let b = (b as usize).min(self.nx.saturating_sub(1));
                for i in a..=b.min(self.nx - 1) {
                    if i <= b {
                        self.cells[j * self.nx + i] = true;
                    }
                }
            }
        }
    }

    /// The raster grown by a disc of `radius_m`.
    pub fn dilated(&self, radius_m: f64) -> Self {
        let r = (radius_m / self.cell_m).round() as isize;
        let offsets: Vec<(isize, isize)> = (-r..=r)
            .flat_map(|dj| (-r..=r).map(move |di| (di, dj)))
            .filter(|(di, dj)| di * di + dj * dj <= r * r)
            .collect();
        let mut out = self.clone();
        let (nx, ny) = (self.nx as isize, self.ny as isize);
        for j in 0..ny {
            for i in 0..nx {
                if !self.cells[(j * nx + i) as usize] {
                    continue;
                }
                let interior = [(1, 0), (-1, 0), (0, 1), (0, -1)].iter().all(|(di, dj)| {
                    let (a, b) = (i + di, j + dj);
                    a >= 0 && b >= 0 && a < nx && b < ny && self.cells[(b * nx + a) as usize]
                });
                if interior {
                    continue;
                }
                for (di, dj) in &offsets {
                    let (a, b) = (i + di, j + dj);
                    if a >= 0 && b >= 0 && a < nx && b < ny {
                        out.cells[(b * nx + a) as usize] = true;
                    }
                }
            }
        }
        out
    }

    /// Principal axes of the set cells.
    pub fn axes(&self) -> Axes {
        let pts: Vec<(f64, f64)> = self
            .cells
            .iter()
            .enumerate()
            .filter(|(_, c)| **c)
            .map(|(k, _)| {
                (
                    (k % self.nx) as f64 * self.cell_m,
                    (k / self.nx) as f64 * self.cell_m,
                )
            })
            .collect();
        principal_axes(&pts, self.cell_m)
    }
}

/// Rings of each polygon of a GeoJSON Polygon or MultiPolygon (anything else: none).
pub fn polygons(shape: &Value) -> Vec<Vec<Vec<[f64; 2]>>> {
    let ring = |r: &Value| -> Vec<[f64; 2]> {
        r.as_array()
            .map(|pts| {
                pts.iter()
                    .filter_map(|p| Some([p.get(0)?.as_f64()?, p.get(1)?.as_f64()?]))
                    .collect()
            })
            .unwrap_or_default()
    };
    let poly = |p: &Value| -> Vec<Vec<[f64; 2]>> {
        p.as_array()
            .map(|rs| rs.iter().map(ring).collect())
            .unwrap_or_default()
    };
    let coords = &shape["coordinates"];
    match shape["type"].as_str() {
        Some("Polygon") => vec![poly(coords)],
        Some("MultiPolygon") => coords
            .as_array()
            .map(|ps| ps.iter().map(poly).collect())
            .unwrap_or_default(),
        _ => Vec::new(),
    }
}

/// Bounding box (x0, y0, x1, y1) of every vertex of the shapes; None without vertices.
pub fn bbox(shapes: &[&Value]) -> Option<(f64, f64, f64, f64)> {
    let mut b = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    let mut any = false;
    for s in shapes {
        for poly in polygons(s) {
            for ring in poly {
                for [x, y] in ring {
                    any = true;
                    b = (b.0.min(x), b.1.min(y), b.2.max(x), b.3.max(y));
                }
            }
        }
    }
    any.then_some(b)
}

/// Intersection over union of two rasters of the same geometry (1 when both are empty).
pub fn iou(a: &Raster, b: &Raster) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (x, y) in a.cells.iter().zip(&b.cells) {
        inter += usize::from(*x && *y);
        union += usize::from(*x || *y);
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// IoU that forgives boundary placement up to `tol_m`: truth cells within `tol_m` of the
/// estimate count as found, estimate cells within `tol_m` of the truth are not false
/// alarms: found / (truth + false alarms). Equals [`iou`] at zero tolerance.
pub fn tolerant_iou(estimate: &Raster, truth: &Raster, tol_m: f64) -> f64 {
    let grown_est = estimate.dilated(tol_m);
    let grown_truth = truth.dilated(tol_m);
    let (mut found, mut truth_n, mut false_alarm) = (0usize, 0usize, 0usize);
    for k in 0..truth.cells.len() {
        truth_n += usize::from(truth.cells[k]);
        found += usize::from(truth.cells[k] && grown_est.cells[k]);
        false_alarm += usize::from(estimate.cells[k] && !grown_truth.cells[k]);
    }
    let denom = truth_n + false_alarm;
    if denom == 0 {
        1.0
    } else {
        found as f64 / denom as f64
    }
}

/// Smallest difference between two axis orientations in degrees (0..=90).
pub fn orientation_error_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(180.0);
    d.min(180.0 - d)
}

/// IoU of two GeoJSON areas on a 5 mm raster over their joint bounding box, plain and
/// forgiving the estimate's outline by 2 cm ([`tolerant_iou`]); 0 without vertices.
pub fn footprint_scores(estimate: &Value, truth: &Value) -> (f64, f64) {
    let Some((x0, y0, x1, y1)) = bbox(&[estimate, truth]) else {
        return (0.0, 0.0);
    };
    let mut a = Raster::empty(x0 - 0.05, y0 - 0.05, x1 + 0.05, y1 + 0.05, 0.005);
    let mut b = a.clone();
    a.fill_geojson(estimate);
    b.fill_geojson(truth);
    (iou(&a, &b), tolerant_iou(&a, &b, 0.02))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Value {
        json!({"type": "Polygon", "coordinates": [[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]]})
    }

    fn raster(shape: &Value) -> Raster {
        let mut r = Raster::empty(0.0, 0.0, 1.0, 1.0, 0.005);
        r.fill_geojson(shape);
        r
    }

    fn check(a: &Value, b: &Value, want_iou: f64, want_tolerant: f64) {
        let (ra, rb) = (raster(a), raster(b));
        let got = iou(&ra, &rb);
        let tol = tolerant_iou(&ra, &rb, 0.02);
        assert!((got - want_iou).abs() < 0.02, "iou {got} want {want_iou}");
        assert!(
            (tol - want_tolerant).abs() < 0.03,
            "tolerant {tol} want {want_tolerant}"
        );
    }

    #[test]
    fn scores_of_strips() {
        let strip = rect(0.2, 0.5, 0.52, 0.53);
        check(&strip, &strip, 1.0, 1.0);
        check(&rect(0.2, 0.51, 0.52, 0.54), &strip, 0.5, 1.0);
        check(&rect(0.2, 0.49, 0.52, 0.54), &strip, 0.6, 1.0);
        check(&rect(0.2, 0.46, 0.52, 0.57), &strip, 3.0 / 11.0, 3.0 / 7.0);
        check(
            &json!({"type": "MultiPolygon", "coordinates": []}),
            &strip,
            0.0,
            0.0,
        );
    }

    #[test]
    fn holes_are_not_filled() {
        let ring = json!({"type": "Polygon", "coordinates": [
            [[0.1, 0.1], [0.5, 0.1], [0.5, 0.5], [0.1, 0.5], [0.1, 0.1]],
            [[0.2, 0.2], [0.2, 0.4], [0.4, 0.4], [0.4, 0.2], [0.2, 0.2]]]});
        let r = raster(&ring);
        let area = r.count() as f64 * 0.005 * 0.005;
        assert!((area - 0.12).abs() < 1e-3, "{area}");
    }

    #[test]
    fn orientation_wraps() {
        for (a, b, want) in [(1.0, 179.0, 2.0), (45.0, 135.0, 90.0), (10.0, 20.0, 10.0)] {
            assert!((orientation_error_deg(a, b) - want).abs() < 1e-9);
        }
    }
}
