//! Terrain: height maps generated from a `TerrainSpec`, bilinear height queries
//! and ray casting for the laser.
//!
//! Three layers share one grid: the soil surface (where targets are buried
//! from), the hard surface (soil plus loose stones: what the head touches and
//! the wheels roll on) and the laser surface (hard surface or vegetation top,
//! whichever is higher: what the laser can see). Vegetation does not stop the
//! robot or the head.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scenario::{TerrainSpec, bbox};

/// Cells per side of a coarse ray-casting tile and of a fine sub-tile.
const TILE: usize = 16;
const SUB: usize = 4;

/// Block maxima of a height grid at one block size.
#[derive(Debug, Clone)]
struct Blocks {
    size: usize,
    nbx: usize,
    nby: usize,
    max: Vec<f32>,
}

impl Blocks {
    fn new(h: &[f32], nx: usize, ny: usize, size: usize) -> Self {
        let nbx = (nx - 1).div_ceil(size).max(1);
        let nby = (ny - 1).div_ceil(size).max(1);
        let mut max = vec![f32::NEG_INFINITY; nbx * nby];
        for by in 0..nby {
            for bx in 0..nbx {
                let mut m = f32::NEG_INFINITY;
                for j in by * size..=((by + 1) * size).min(ny - 1) {
                    for i in bx * size..=((bx + 1) * size).min(nx - 1) {
                        m = m.max(h[j * nx + i]);
                    }
                }
                max[by * nbx + bx] = m;
            }
        }
        Self {
            size,
            nbx,
            nby,
            max,
        }
    }

    fn get(&self, bx: usize, by: usize) -> f64 {
        f64::from(self.max[by * self.nbx + bx])
    }
}

/// A regular height grid with block maxima for fast ray casting.
#[derive(Debug, Clone)]
pub struct HeightGrid {
    x0: f64,
    y0: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    h: Vec<f32>,
    tiles: Blocks,
    subs: Blocks,
    max_height: f64,
    inv_cell: f64,
    fx_max: f64,
    fy_max: f64,
}

impl HeightGrid {
    fn new(x0: f64, y0: f64, cell: f64, nx: usize, ny: usize, h: Vec<f32>) -> Self {
        let tiles = Blocks::new(&h, nx, ny, TILE);
        let subs = Blocks::new(&h, nx, ny, SUB);
        let max_height = tiles
            .max
            .iter()
            .fold(f64::NEG_INFINITY, |m, &v| m.max(f64::from(v)));
        Self {
            x0,
            y0,
            cell,
            nx,
            ny,
            h,
            tiles,
            subs,
            max_height,
            inv_cell: 1.0 / cell,
            fx_max: (nx - 1) as f64,
            fy_max: (ny - 1) as f64,
        }
    }

    /// Bilinear height at (x, y); outside the grid the edge value continues.
    #[inline]
    pub fn height(&self, x: f64, y: f64) -> f64 {
        let fx = ((x - self.x0) * self.inv_cell).clamp(0.0, self.fx_max);
        let fy = ((y - self.y0) * self.inv_cell).clamp(0.0, self.fy_max);
        let i = (fx as usize).min(self.nx - 2);
        let j = (fy as usize).min(self.ny - 2);
        let tx = fx - i as f64;
        let ty = fy - j as f64;
        let k = j * self.nx + i;
        let h00 = f64::from(self.h[k]);
        let h10 = f64::from(self.h[k + 1]);
        let h01 = f64::from(self.h[k + self.nx]);
        let h11 = f64::from(self.h[k + self.nx + 1]);
        (h00 * (1.0 - tx) + h10 * tx) * (1.0 - ty) + (h01 * (1.0 - tx) + h11 * tx) * ty
    }

    /// Highest grid value.
    pub fn max_height(&self) -> f64 {
        self.max_height
    }

    /// Visits the blocks of `blocks` that the ray crosses between `s_a` and
    /// `s_b`, in order, until `visit` reports a hit.
    fn walk(
        &self,
        blocks: &Blocks,
        o: [f64; 3],
        d: [f64; 3],
        s_a: f64,
        s_b: f64,
        mut visit: impl FnMut(usize, usize, f64, f64) -> Option<f64>,
    ) -> Option<f64> {
        let size = self.cell * blocks.size as f64;
        let gx = (o[0] + d[0] * s_a - self.x0) / size;
        let gy = (o[1] + d[1] * s_a - self.y0) / size;
        let mut bx = (gx.floor() as i64).clamp(0, blocks.nbx as i64 - 1);
        let mut by = (gy.floor() as i64).clamp(0, blocks.nby as i64 - 1);
        let boundary = |g: f64, b: i64, dir: f64| -> f64 {
            if dir.abs() < 1e-12 {
                f64::INFINITY
            } else {
                let edge = if dir > 0.0 { (b + 1) as f64 } else { b as f64 };
                s_a + (edge - g) * size / dir
            }
        };
        let mut next_x = boundary(gx, bx, d[0]);
        let mut next_y = boundary(gy, by, d[1]);
        let ds_x = if d[0].abs() < 1e-12 {
            f64::INFINITY
        } else {
            size / d[0].abs()
        };
        let ds_y = if d[1].abs() < 1e-12 {
            f64::INFINITY
        } else {
            size / d[1].abs()
        };
        let (step_x, step_y) = (
            if d[0] > 0.0 { 1 } else { -1 },
            if d[1] > 0.0 { 1 } else { -1 },
        );
        let mut s = s_a;
        loop {
            let s1 = next_x.min(next_y).min(s_b);
            if s1 > s {
                if let Some(hit) = visit(bx as usize, by as usize, s, s1) {
                    return Some(hit);
                }
            }
            if s1 >= s_b {
                return None;
            }
            s = s1;
            if next_x < next_y {
                bx += step_x;
                next_x += ds_x;
            } else {
                by += step_y;
                next_y += ds_y;
            }
            if bx < 0 || by < 0 || bx >= blocks.nbx as i64 || by >= blocks.nby as i64 {
                return None;
            }
        }
    }

    /// Distance along the unit ray `o + s d` to the first point at or below the
    /// surface, searching `s` in `[0, max_s]`; `None` if the ray leaves the grid
    /// or the range first.
    pub fn cast(&self, o: [f64; 3], d: [f64; 3], max_s: f64) -> Option<f64> {
        let f = |s: f64| o[2] + d[2] * s - self.height(o[0] + d[0] * s, o[1] + d[1] * s);
        let dh = (d[0] * d[0] + d[1] * d[1]).sqrt();
        if dh < 1e-9 {
            if d[2] >= 0.0 {
                return None;
            }
            let s = (o[2] - self.height(o[0], o[1])) / -d[2];
            return (s >= 0.0 && s <= max_s).then_some(s);
        }
        let (gx, gy) = ((o[0] - self.x0) / self.cell, (o[1] - self.y0) / self.cell);
        if gx < 0.0 || gy < 0.0 || gx > (self.nx - 1) as f64 || gy > (self.ny - 1) as f64 {
            return None;
        }
        if f(0.0) <= 0.0 {
            return Some(0.0);
        }
        // Nothing to hit above the highest point.
        let s_start = if o[2] > self.max_height {
            if d[2] >= 0.0 {
                return None;
            }
            (o[2] - self.max_height) / -d[2]
        } else {
            0.0
        };
        if s_start >= max_s {
            return None;
        }
        let zmin = |s0: f64, s1: f64| (o[2] + d[2] * s0).min(o[2] + d[2] * s1);
        // Two cells per step; bisection then pins the crossing.
        let fine = 2.0 * self.cell / dh;
        self.walk(&self.tiles, o, d, s_start, max_s, |tx, ty, s0, s1| {
            if zmin(s0, s1) > self.tiles.get(tx, ty) {
                return None;
            }
            self.walk(&self.subs, o, d, s0, s1, |sx, sy, u0, u1| {
                if zmin(u0, u1) > self.subs.get(sx, sy) {
                    return None;
                }
                let mut s = u0;
                let mut fs = f(s);
                while s < u1 {
                    let s2 = (s + fine).min(u1);
                    let f2 = f(s2);
                    if f2 <= 0.0 {
                        // Two regula-falsi steps: the surface is smooth within a step.
                        let (mut lo, mut hi, mut flo, mut fhi) = (s, s2, fs, f2);
                        let mut mid = hi;
                        for _ in 0..2 {
                            mid = lo + (hi - lo) * flo / (flo - fhi).max(1e-12);
                            let fm = f(mid);
                            if fm <= 0.0 {
                                (hi, fhi) = (mid, fm);
                            } else {
                                (lo, flo) = (mid, fm);
                            }
                        }
                        return Some(mid.clamp(lo, hi));
                    }
                    (s, fs) = (s2, f2);
                }
                None
            })
        })
    }
}

/// The generated terrain of a scenario.
#[derive(Debug, Clone)]
pub struct Terrain {
    /// Soil surface (no stones, no vegetation).
    pub soil: HeightGrid,
    /// Soil plus stones.
    pub hard: HeightGrid,
    /// Hard surface or vegetation top.
    pub laser: HeightGrid,
    /// Probability that a beam returns from the vegetation top.
    pub vegetation_density: f64,
}

/// 64-bit mix (splitmix64 finaliser) for lattice noise.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Smooth value noise in [-1, 1] with lattice spacing `wavelength`.
fn value_noise(seed: u64, x: f64, y: f64, wavelength: f64) -> f64 {
    let fx = x / wavelength;
    let fy = y / wavelength;
    let (ix, iy) = (fx.floor(), fy.floor());
    let (tx, ty) = (fx - ix, fy - iy);
    let lattice = |i: i64, j: i64| {
        let h = mix(seed
            ^ mix((i as u64).wrapping_mul(0x1000_0000_01B3)
                ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)));
        (h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(tx), s(ty));
    let (i, j) = (ix as i64, iy as i64);
    let a = lattice(i, j) * (1.0 - sx) + lattice(i + 1, j) * sx;
    let b = lattice(i, j + 1) * (1.0 - sx) + lattice(i + 1, j + 1) * sx;
    a * (1.0 - sy) + b * sy
}

impl Terrain {
    /// Generates the terrain covering the field polygon plus the spec's margin.
    pub fn generate(spec: &TerrainSpec, field: &[[f64; 2]]) -> Self {
        let (lo, hi) = bbox(field);
        let x0 = lo[0] - spec.margin_m;
        let y0 = lo[1] - spec.margin_m;
        let cell = spec.cell_m;
        let nx = (((hi[0] + spec.margin_m - x0) / cell).ceil() as usize + 1).max(2);
        let ny = (((hi[1] + spec.margin_m - y0) / cell).ceil() as usize + 1).max(2);
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let seed_und = rng.r#gen::<u64>();
        let seed_rough = rng.r#gen::<u64>();
        let seed_veg = rng.r#gen::<u64>();
        let seed_veg_h = rng.r#gen::<u64>();
        let pos = |i: usize, j: usize| (x0 + i as f64 * cell, y0 + j as f64 * cell);
        let mut soil = vec![0.0f64; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = pos(i, j);
                let mut z = spec.base_height_m + spec.slope[0] * x + spec.slope[1] * y;
                if spec.undulation_m > 0.0 {
                    z += spec.undulation_m * value_noise(seed_und, x, y, 3.0);
                }
                if spec.roughness_m > 0.0 {
                    z += spec.roughness_m
                        * (0.7 * value_noise(seed_rough, x, y, 0.15)
                            + 0.3 * value_noise(seed_rough ^ 1, x, y, 0.05));
                }
                soil[j * nx + i] = z;
            }
        }
        let stamp = |grid: &mut Vec<f64>,
                     cx: f64,
                     cy: f64,
                     r: f64,
                     profile: &dyn Fn(f64) -> f64,
                     add: bool| {
            let i0 = (((cx - r - x0) / cell).floor().max(0.0)) as usize;
            let i1 = ((((cx + r - x0) / cell).ceil()) as usize).min(nx - 1);
            let j0 = (((cy - r - y0) / cell).floor().max(0.0)) as usize;
            let j1 = ((((cy + r - y0) / cell).ceil()) as usize).min(ny - 1);
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let (x, y) = pos(i, j);
                    let d = (x - cx).hypot(y - cy) / r;
                    if d < 1.0 {
                        let v = profile(d);
                        let g = &mut grid[j * nx + i];
                        if add {
                            *g += v;
                        } else {
                            *g = g.max(v);
                        }
                    }
                }
            }
        };
        let place = |rng: &mut ChaCha8Rng| {
            (
                rng.gen_range(x0..x0 + (nx - 1) as f64 * cell),
                rng.gen_range(y0..y0 + (ny - 1) as f64 * cell),
            )
        };
        for (count, amp, range) in [
            (spec.bumps, spec.bump_height_m, spec.bump_radius_m),
            (spec.holes, -spec.hole_depth_m, spec.hole_radius_m),
        ] {
            for _ in 0..count {
                let (cx, cy) = place(&mut rng);
                let r = rng.gen_range(range[0]..=range[1]);
                let a = amp * rng.gen_range(0.5..=1.0);
                stamp(
                    &mut soil,
                    cx,
                    cy,
                    r,
                    &|d| a * 0.5 * (1.0 + (std::f64::consts::PI * d).cos()),
                    true,
                );
            }
        }
        let mut hard = soil.clone();
        for _ in 0..spec.stones {
            let (cx, cy) = place(&mut rng);
            let size = rng.gen_range(spec.stone_size_m[0]..=spec.stone_size_m[1]);
            let r = size / 2.0;
            let top = 0.6 * size;
            // Stones rest on the soil at their centre.
            let k = (((cy - y0) / cell).round() as usize).min(ny - 1) * nx
                + (((cx - x0) / cell).round() as usize).min(nx - 1);
            let base = soil[k];
            let r_eff = r.max(cell * 0.75);
            stamp(
                &mut hard,
                cx,
                cy,
                r_eff,
                &|d| base + top * (1.0 - d * d).max(0.0).sqrt(),
                false,
            );
        }
        let mut laser = hard.clone();
        if spec.vegetation_cover > 0.0 && spec.vegetation_height_m > 0.0 {
            let noise: Vec<f64> = (0..nx * ny)
                .map(|k| {
                    let (x, y) = pos(k % nx, k / nx);
                    value_noise(seed_veg, x, y, 1.2) + 0.3 * value_noise(seed_veg ^ 7, x, y, 0.3)
                })
                .collect();
            let mut sorted: Vec<f64> = noise.iter().step_by(7).copied().collect();
            sorted.sort_by(f64::total_cmp);
            let q = ((1.0 - spec.vegetation_cover) * (sorted.len() - 1) as f64) as usize;
            let threshold = sorted.get(q).copied().unwrap_or(f64::INFINITY);
            for k in 0..nx * ny {
                if spec.vegetation_cover >= 1.0 || noise[k] > threshold {
                    let (x, y) = pos(k % nx, k / nx);
                    let hv =
                        spec.vegetation_height_m * (0.6 + 0.4 * value_noise(seed_veg_h, x, y, 0.1));
                    laser[k] = laser[k].max(soil[k] + hv);
                }
            }
        }
        let to_grid = |v: Vec<f64>| {
            HeightGrid::new(
                x0,
                y0,
                cell,
                nx,
                ny,
                v.into_iter().map(|z| z as f32).collect(),
            )
        };
        Self {
            soil: to_grid(soil),
            hard: to_grid(hard),
            laser: to_grid(laser),
            vegetation_density: spec.vegetation_density,
        }
    }

    /// Hard-surface height (soil plus stones) at (x, y).
    pub fn ground_height(&self, x: f64, y: f64) -> f64 {
        self.hard.height(x, y)
    }

    /// Casts a laser beam: returns the range to the laser surface, passing
    /// through vegetation with probability `1 - vegetation_density`.
    pub fn cast_laser(
        &self,
        o: [f64; 3],
        d: [f64; 3],
        max_s: f64,
        rng: &mut ChaCha8Rng,
    ) -> Option<f64> {
        let s = self.laser.cast(o, d, max_s)?;
        let p = [o[0] + d[0] * s, o[1] + d[1] * s];
        let in_vegetation = self.laser.height(p[0], p[1]) > self.hard.height(p[0], p[1]) + 0.005;
        if in_vegetation && rng.r#gen::<f64>() >= self.vegetation_density {
            let o2 = [o[0] + d[0] * s, o[1] + d[1] * s, o[2] + d[2] * s];
            return self.hard.cast(o2, d, max_s - s).map(|s2| s + s2);
        }
        Some(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat_spec() -> TerrainSpec {
        TerrainSpec {
            margin_m: 1.0,
            ..TerrainSpec::default()
        }
    }

    const FIELD: [[f64; 2]; 4] = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]];

    #[test]
    fn ray_hits_flat_and_sloped_ground_where_geometry_says() {
        let slope = TerrainSpec {
            slope: [0.1, 0.0],
            base_height_m: 0.2,
            ..flat_spec()
        };
        let cases: [(TerrainSpec, [f64; 3], [f64; 3]); 3] = [
            (flat_spec(), [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]),
            (flat_spec(), [0.0, 0.0, 0.7], [0.6, 0.0, -0.8]),
            (slope, [-1.0, 0.5, 1.0], [0.8, 0.0, -0.6]),
        ];
        for (spec, o, d) in cases {
            let t = Terrain::generate(&spec, &FIELD);
            let s = t.hard.cast(o, d, 10.0).expect("ray must hit the ground");
            // Analytic: o_z + d_z s = base + slope_x (o_x + d_x s).
            let expected =
                (o[2] - spec.base_height_m - spec.slope[0] * o[0]) / (spec.slope[0] * d[0] - d[2]);
            assert!((s - expected).abs() < 1e-4, "range {s} vs {expected}");
        }
    }

    #[test]
    fn rays_into_the_sky_or_off_the_map_miss() {
        let t = Terrain::generate(&flat_spec(), &FIELD);
        assert_eq!(t.hard.cast([0.0, 0.0, 0.5], [0.6, 0.0, 0.8], 10.0), None);
        assert_eq!(t.hard.cast([0.0, 0.0, 0.5], [1.0, 0.0, 0.0], 10.0), None);
    }

    #[test]
    fn laser_sees_vegetation_by_its_density_the_hard_layer_does_not() {
        let spec = TerrainSpec {
            vegetation_cover: 1.0,
            vegetation_height_m: 0.2,
            ..flat_spec()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // (density, expected range of a vertical beam from 1 m)
        for (density, lo, hi) in [(1.0, 0.8, 0.93), (0.0, 0.999, 1.001)] {
            let t = Terrain {
                vegetation_density: density,
                ..Terrain::generate(&spec, &FIELD)
            };
            let r = t
                .cast_laser([0.3, 0.2, 1.0], [0.0, 0.6, -0.8], 10.0, &mut rng)
                .expect("hit");
            let z = 1.0 - 0.8 * r;
            assert!(
                (1.0 - z) >= lo - 1e-9 && (1.0 - z) <= hi,
                "density {density}: hit height {z}"
            );
            assert!(
                t.ground_height(0.3, 0.2).abs() < 1e-9,
                "vegetation is not hard ground"
            );
        }
    }

    #[test]
    fn natural_terrain_is_deterministic_and_rough() {
        let spec = TerrainSpec {
            undulation_m: 0.05,
            roughness_m: 0.01,
            bumps: 10,
            bump_height_m: 0.05,
            holes: 5,
            hole_depth_m: 0.05,
            stones: 50,
            vegetation_cover: 0.3,
            vegetation_height_m: 0.1,
            ..flat_spec()
        };
        let a = Terrain::generate(&spec, &FIELD);
        let b = Terrain::generate(&spec, &FIELD);
        assert_eq!(a.hard.h, b.hard.h);
        let spread = a.soil.h.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(
            spread > 0.02,
            "terrain should not be flat, max |z| {spread}"
        );
        let veg = a
            .laser
            .h
            .iter()
            .zip(&a.hard.h)
            .filter(|(l, h)| **l > **h + 0.01)
            .count();
        let share = veg as f64 / a.laser.h.len() as f64;
        assert!((0.15..0.45).contains(&share), "vegetation share {share}");
        let stones = a
            .hard
            .h
            .iter()
            .zip(&a.soil.h)
            .filter(|(h, s)| **h > **s + 0.005)
            .count();
        assert!(stones > 50, "stones must raise the hard surface");
    }
}
