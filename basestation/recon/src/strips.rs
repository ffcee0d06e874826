//! Strip primitives: a scan explained as one metal sheet drawn as a few straight strips
//! of one width (their union, one amplitude), found one at a time (the strip that explains
//! most of what is left) or started from a free estimate's skeleton, their ends then moved
//! until the fit stops improving. Where the free estimate blurs two close bars into one
//! body, uniform strips cannot: each strip answers alike along its length, so the response
//! between the outer bars of an E is only explained by a bar there. Fits are also started
//! squared up (strips turned onto their main direction or across it) and then kept
//! square; a square fit wins where it explains the data nearly as well as the free one
//! (`StripConfig::square_allowance`). The fit kept has its strips tried a few centimetres
//! sideways. Drawn, ends are joined across small gaps and stubs past a joint cut back.
//! The default method runs it on every shape but a bar (`ReconConfig::strips`): it costs
//! 0.2-4 s per scan; `docs/reconstruction.md` has its figures.

use serde::Serialize;

use crate::deconv::{HeightField, kernel_reach_m};
use crate::grid::Grid;
use crate::kernel::KernelModel;

/// Settings of the strip fit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StripConfig {
    /// Width of every strip (m).
    pub width_m: f64,
    /// Directions tried when a strip is added (spread over 180 degrees).
    pub angles: usize,
    /// Centre-line lengths tried when a strip is added (m).
    pub lengths_m: Vec<f64>,
    /// Spacing of the centres tried when a strip is added (m).
    pub centre_step_m: f64,
    /// Most strips in a fit.
    pub max_strips: usize,
    /// A strip is added only while it explains at least this share of the data's energy.
    pub min_gain: f64,
    /// Steps by which the ends are moved while the fit improves (m), coarse to fine.
    pub refine_steps_m: Vec<f64>,
    /// The kernel is cut where it falls below this share of its peak (as the solver's).
    pub kernel_floor: f64,
    /// Cells above this share of the largest response span the region strips may lie in,
    /// grown by `region_margin_m`.
    pub region_fraction: f64,
    pub region_margin_m: f64,
    /// Baseline terms fitted with the strips: 0 none, 1 a constant, 3 a plane. The
    /// gridding's baseline comes from samples the response's skirt may still reach.
    pub baseline_terms: usize,
    /// Fits started from this many different first strips; the best is kept.
    pub starts: usize,
    /// The strips answer as one sheet: their union, one amplitude (corners where strips
    /// meet are not counted twice, so the fit lets them meet).
    pub union: bool,
    /// Also start from the fit and the seeds squared up (strips turned onto the main
    /// direction or across it); the squared fit is kept only where it fits better.
    pub square_up: bool,
    /// A squared fit is kept over the free one while its misfit (plus strip penalty) is
    /// within this share of the data's energy of the free fit's.
    pub square_allowance: f64,
    /// Refining and growing keep each strip's direction (set for the squared fits).
    pub keep_directions: bool,
    /// Sideways moves tried on the squared fit kept, each way (m).
    pub jumps_m: Vec<f64>,
}

impl Default for StripConfig {
    fn default() -> Self {
        Self {
            width_m: 0.03,
            angles: 12,
            lengths_m: (0..10).map(|k| 0.06 + 0.04 * f64::from(k)).collect(),
            centre_step_m: 0.02,
            max_strips: 8,
            min_gain: 0.0005,
            refine_steps_m: vec![0.02, 0.01, 0.005],
            kernel_floor: 0.03,
            region_fraction: 0.1,
            region_margin_m: 0.06,
            baseline_terms: 0,
            starts: 1,
            union: true,
            square_up: true,
            square_allowance: 0.005,
            keep_directions: false,
            jumps_m: vec![0.03, 0.05],
        }
    }
}

/// One strip: its centre line from `a` to `b` (m, the grid's frame) and its response
/// per unit of covered cell (counts).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Strip {
    pub a: [f64; 2],
    pub b: [f64; 2],
    pub amplitude: f64,
}

impl Strip {
    pub fn length_m(&self) -> f64 {
        (self.b[0] - self.a[0]).hypot(self.b[1] - self.a[1])
    }
}

/// The strips found and how well they explain the scan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StripFit {
    pub strips: Vec<Strip>,
    pub width_m: f64,
    /// Sum of squared residuals over the trusted data domain, relative to the data's energy.
    pub misfit_rel: f64,
}

impl StripFit {
    /// Whether two of the strips run side by side: within `max_angle_deg` of parallel,
    /// their centre lines at most `max_gap_m` apart, the shorter at least half as long
    /// as the other and overlapping it along its length by at least half its own. A
    /// kernel too shallow for a buried strip draws it so, twice at half the amplitude.
    pub fn doubled(&self, max_gap_m: f64, max_angle_deg: f64) -> bool {
        let n = self.strips.len();
        (0..n).any(|i| {
            (i + 1..n).any(|j| {
                let (p, q) = (&self.strips[i], &self.strips[j]);
                let (lp, lq) = (p.length_m(), q.length_m());
                let ((long, l), (short, sl)) = if lp >= lq {
                    ((p, lp), (q, lq))
                } else {
                    ((q, lq), (p, lp))
                };
                if sl < 1e-6 || sl < 0.5 * l {
                    return false;
                }
                let u = [(long.b[0] - long.a[0]) / l, (long.b[1] - long.a[1]) / l];
                let v = [
                    (short.b[0] - short.a[0]) / sl,
                    (short.b[1] - short.a[1]) / sl,
                ];
                let cos = (u[0] * v[0] + u[1] * v[1]).abs().min(1.0);
                if cos.acos().to_degrees() > max_angle_deg {
                    return false;
                }
                let mid = [
                    (short.a[0] + short.b[0]) / 2.0,
                    (short.a[1] + short.b[1]) / 2.0,
                ];
                let r = [mid[0] - long.a[0], mid[1] - long.a[1]];
                if (r[0] * u[1] - r[1] * u[0]).abs() > max_gap_m {
                    return false;
                }
                let t = |pt: [f64; 2]| (pt[0] - long.a[0]) * u[0] + (pt[1] - long.a[1]) * u[1];
                let (s0, s1) = {
                    let (x, y) = (t(short.a), t(short.b));
                    (x.min(y), x.max(y))
                };
                let overlap = s1.min(l) - s0.max(0.0);
                overlap >= 0.5 * sl
            })
        })
    }
}

/// Distance from `p` to the segment `a`-`b`.
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    segment_distance2(p, a, b).sqrt()
}

/// Squared distance from `p` to the segment `a`-`b`.
fn segment_distance2(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (ex, ey) = (p[0] - a[0] - t * dx, p[1] - a[1] - t * dy);
    ex * ex + ey * ey
}

/// A grid's cells: `dims` (columns, rows) of side `cell` m, the first centred on `origin`.
#[derive(Debug, Clone, Copy)]
struct Lattice {
    dims: (usize, usize),
    origin: [f64; 2],
    cell: f64,
}

impl Lattice {
    /// Inclusive cell ranges (i0, i1, j0, j1) that may hold part of the strip `a`-`b` of
    /// half width `half_width`: its bounding box and one cell more.
    fn range(&self, a: [f64; 2], b: [f64; 2], half_width: f64) -> (usize, usize, usize, usize) {
        let ((nx, ny), origin, cell) = (self.dims, self.origin, self.cell);
        let lo = |u: f64, o: f64| (((u - half_width - o) / cell).floor() - 1.0).max(0.0) as usize;
        let hi = |u: f64, o: f64, n: usize| {
            ((((u + half_width - o) / cell).ceil() + 1.0).max(0.0) as usize)
                .min(n.saturating_sub(1))
        };
        (
            lo(a[0].min(b[0]), origin[0]),
            hi(a[0].max(b[0]), origin[0], nx),
            lo(a[1].min(b[1]), origin[1]),
            hi(a[1].max(b[1]), origin[1], ny),
        )
    }

    /// Share of each cell the strip covers, by 4 x 4 points per cell: (cell index,
    /// share) for the cells it touches.
    fn coverage(&self, a: [f64; 2], b: [f64; 2], half_width: f64) -> Vec<(usize, f64)> {
        let ((nx, ny), origin, cell) = (self.dims, self.origin, self.cell);
        let (i0, i1, j0, j1) = self.range(a, b, half_width);
        let mut out = Vec::new();
        for j in j0..=j1.min(ny.saturating_sub(1)) {
            for i in i0..=i1.min(nx.saturating_sub(1)) {
                let c = [origin[0] + i as f64 * cell, origin[1] + j as f64 * cell];
                let share = cell_share(c, cell, a, b, half_width, SUB_POINTS);
                if share > 0.0 {
                    out.push((j * nx + i, share));
                }
            }
        }
        out
    }
}

/// Points per cell side a cell's covered share is counted on.
const SUB_POINTS: usize = 4;

/// Share of the cell centred on `c` (side `cell`) the strip `a`-`b` covers, counted on
/// `sub` x `sub` points; a cell wholly inside or outside is known from its centre.
fn cell_share(
    c: [f64; 2],
    cell: f64,
    a: [f64; 2],
    b: [f64; 2],
    half_width: f64,
    sub: usize,
) -> f64 {
    // The points lie within this distance of the centre.
    let spread = std::f64::consts::FRAC_1_SQRT_2 * cell * (1.0 - 1.0 / sub as f64);
    let d2 = segment_distance2(c, a, b);
    let (near, far) = (half_width - spread, half_width + spread);
    if d2 > far * far {
        return 0.0;
    }
    if near > 0.0 && d2 < near * near {
        return 1.0;
    }
    let h2 = half_width * half_width;
    let mut n = 0usize;
    for sj in 0..sub {
        for si in 0..sub {
            let p = [
                c[0] + ((si as f64 + 0.5) / sub as f64 - 0.5) * cell,
                c[1] + ((sj as f64 + 0.5) / sub as f64 - 0.5) * cell,
            ];
            n += usize::from(segment_distance2(p, a, b) <= h2);
        }
    }
    n as f64 / (sub * sub) as f64
}

/// The data domain: the grid padded by the kernel's reach; only cells backed by samples
/// are trusted (the padding and coverage gaps say nothing).
struct Domain {
    w: usize,
    h: usize,
    reach: usize,
    origin: [f64; 2],
    cell: f64,
    data: Vec<f64>,
    trusted: Vec<f64>,
    energy: f64,
    /// Kernel taps, (2 reach + 1)^2, unit sum.
    kernel: Vec<f64>,
    /// Where the coil's height over the scan varies: the kernels of the heights met and
    /// which one each domain cell's data answers through (None: `kernel` everywhere).
    levels: Option<Levels>,
    /// Baseline terms fitted with the strips (on trusted cells): a constant, then x and y.
    baseline: Vec<Vec<f64>>,
    /// Half width of the strips when they answer as one sheet (their union).
    union_half: Option<f64>,
}

/// Kernels at the coil heights a scan met, each scaled to its height's strength against
/// the kernel at the scan's reference height (which has unit sum), and each domain cell's
/// kernel.
struct Levels {
    kernels: Vec<Vec<f64>>,
    level: Vec<u16>,
}

/// Coil heights are read to this step when the strips follow them (m).
const LEVEL_STEP_M: f64 = 0.005;

impl Domain {
    /// The kernel follows the coil: the data of each cell answer through the kernel at
    /// `z_m + h(cell) - reference`, scaled to that height's strength, where the heights
    /// spread over at least [`crate::deconv::MIN_HEIGHT_SPAN_M`] (5th to 95th percentile)
    /// over the cells holding a tenth of the peak response or more. Measured over the
    /// whole window, the spread also counts the head's turn-arounds at the window's edges
    /// on flat ground, and following them there made the strips fit worse.
    fn follow(&mut self, grid: &Grid, field: &HeightField, z_m: f64, model: KernelModel) {
        let r = self.reach;
        let mut zs = vec![z_m; self.w * self.h];
        let mut seen = Vec::new();
        // The spread that counts is where the response is (as the sparse solver's box).
        let peak = self.data.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let floor = 0.1;
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                if !grid.support[grid.index(i, j)] {
                    continue;
                }
                let Some(k) = field.heights.cell_of(grid.x_m(i), grid.y_m(j)) else {
                    continue;
                };
                if field.heights.support[k] {
                    let z = (z_m + field.heights.values[k] - field.reference_m).max(0.01);
                    let d = (j + r) * self.w + i + r;
                    zs[d] = z;
                    if self.data[d].abs() >= floor * peak {
                        seen.push(z);
                    }
                }
            }
        }
        if seen.len() < 8 {
            return;
        }
        let lo = crate::grid::percentile(&mut seen, 0.05);
        let hi = crate::grid::percentile(&mut seen, 0.95);
        if hi - lo < crate::deconv::MIN_HEIGHT_SPAN_M {
            return;
        }
        let side = 2 * r + 1;
        let taps = |z: f64| -> Vec<f64> {
            (0..side * side)
                .map(|t| {
                    let (di, dj) = ((t % side) as f64 - r as f64, (t / side) as f64 - r as f64);
                    model.value(di * self.cell, dj * self.cell, z)
                })
                .collect()
        };
        let reference: f64 = taps(z_m).iter().sum::<f64>().max(f64::MIN_POSITIVE);
        let steps: Vec<i64> = zs
            .iter()
            .map(|z| (z / LEVEL_STEP_M).round() as i64)
            .collect();
        let mut distinct = steps.clone();
        distinct.sort_unstable();
        distinct.dedup();
        if distinct.len() > usize::from(u16::MAX) {
            return;
        }
        let kernels = distinct
            .iter()
            .map(|&n| {
                taps(n as f64 * LEVEL_STEP_M)
                    .into_iter()
                    .map(|v| v / reference)
                    .collect()
            })
            .collect();
        let level = steps
            .iter()
            .map(|n| distinct.partition_point(|d| d < n) as u16)
            .collect();
        self.levels = Some(Levels { kernels, level });
    }

    fn new(grid: &Grid, z_m: f64, model: KernelModel, floor: f64, baseline_terms: usize) -> Self {
        let cell = grid.cell_m;
        let reach = (kernel_reach_m(model, z_m, floor) / cell).ceil() as usize;
        let (w, h) = (grid.nx + 2 * reach, grid.ny + 2 * reach);
        let mut data = vec![0.0; w * h];
        // Beyond the scan window nothing is known: the window may end where the
        // response's skirt still reaches, and zeros there would pull the strips in.
        let mut trusted = vec![0.0; w * h];
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                let k = grid.index(i, j);
                let d = (j + reach) * w + i + reach;
                if grid.support[k] {
                    trusted[d] = 1.0;
                    data[d] = grid.values[k];
                }
            }
        }
        let energy = data.iter().zip(&trusted).map(|(v, t)| v * v * t).sum();
        let side = 2 * reach + 1;
        let mut kernel = vec![0.0; side * side];
        for dj in 0..side {
            for di in 0..side {
                let (x, y) = (
                    (di as f64 - reach as f64) * cell,
                    (dj as f64 - reach as f64) * cell,
                );
                kernel[dj * side + di] = model.value(x, y, z_m);
            }
        }
        let sum: f64 = kernel.iter().sum();
        if sum > 0.0 {
            kernel.iter_mut().for_each(|v| *v /= sum);
        }
        let baseline = (0..baseline_terms.min(3))
            .map(|term| {
                (0..w * h)
                    .map(|k| {
                        let (i, j) = ((k % w) as f64, (k / w) as f64);
                        let v = match term {
                            0 => 1.0,
                            1 => (i - w as f64 / 2.0) / w as f64,
                            _ => (j - h as f64 / 2.0) / h as f64,
                        };
                        v * trusted[k]
                    })
                    .collect()
            })
            .collect();
        Self {
            baseline,
            union_half: None,
            w,
            h,
            reach,
            origin: [
                grid.x0_m - reach as f64 * cell,
                grid.y0_m - reach as f64 * cell,
            ],
            cell,
            data,
            trusted,
            energy,
            kernel,
            levels: None,
        }
    }

    /// The domain's cells.
    fn lattice(&self) -> Lattice {
        Lattice {
            dims: (self.w, self.h),
            origin: self.origin,
            cell: self.cell,
        }
    }

    /// The strip's coverage of the domain's cells.
    fn cover(&self, s: &Strip, half_width: f64) -> Vec<(usize, f64)> {
        self.lattice().coverage(s.a, s.b, half_width)
    }

    /// A strip's own response, or nothing when the strips answer as one sheet (only
    /// their union's response is used then).
    fn own_response(&self, s: &Strip, half_width: f64) -> Vec<f64> {
        if self.union_half.is_some() {
            Vec::new()
        } else {
            self.response(&self.cover(s, half_width))
        }
    }

    /// The share of each domain cell the strips cover together (a cell covered twice is
    /// covered once).
    fn union_share(&self, strips: &[Strip], half_width: f64) -> Vec<f64> {
        let mut share = vec![0.0f64; self.w * self.h];
        for s in strips {
            for (k, v) in self.cover(s, half_width) {
                share[k] = (share[k] + v).min(1.0);
            }
        }
        share
    }

    /// [`Self::union_share`] as (cell, share) for the cells covered.
    fn union_cover(&self, strips: &[Strip], half_width: f64) -> Vec<(usize, f64)> {
        self.union_share(strips, half_width)
            .iter()
            .enumerate()
            .filter(|(_, v)| **v > 0.0)
            .map(|(k, v)| (k, *v))
            .collect()
    }

    /// Adds `share` times the kernel centred on cell (`ci`, `cj`) of an image `pw` x `ph`
    /// cells, clipped at the image's border.
    /// The image's cell (0, 0) is the domain's cell `(ox, oy)`.
    fn splat(
        &self,
        out: &mut [f64],
        (pw, ph): (usize, usize),
        (ox, oy): (usize, usize),
        (ci, cj): (isize, isize),
        share: f64,
    ) {
        let r = self.reach as isize;
        let side = 2 * self.reach + 1;
        let (di0, di1) = ((-r).max(-ci), r.min(pw as isize - 1 - ci));
        if di0 > di1 {
            return;
        }
        for dj in (-r).max(-cj)..=r.min(ph as isize - 1 - cj) {
            let row = (cj + dj) as usize * pw;
            let cells = &mut out[row + (ci + di0) as usize..=row + (ci + di1) as usize];
            let tap0 = (dj + r) as usize * side + (di0 + r) as usize;
            match &self.levels {
                None => {
                    let taps = &self.kernel[tap0..=tap0 + (di1 - di0) as usize];
                    for (o, k) in cells.iter_mut().zip(taps) {
                        *o += share * k;
                    }
                }
                Some(lv) => {
                    let first = (oy + (cj + dj) as usize) * self.w + ox + (ci + di0) as usize;
                    for (n, o) in cells.iter_mut().enumerate() {
                        *o += share * lv.kernels[usize::from(lv.level[first + n])][tap0 + n];
                    }
                }
            }
        }
    }

    /// The response of a unit strip with this coverage, on trusted cells.
    fn response(&self, cover: &[(usize, f64)]) -> Vec<f64> {
        let mut out = vec![0.0; self.w * self.h];
        for &(c, share) in cover {
            let at = ((c % self.w) as isize, (c / self.w) as isize);
            self.splat(&mut out, (self.w, self.h), (0, 0), at, share);
        }
        for (v, t) in out.iter_mut().zip(&self.trusted) {
            *v *= t;
        }
        out
    }

    /// What replacing strip `i` of `sheet`'s strips by `s` does to the union: the cells
    /// whose share changes and the response's change around them, with the new u.u and
    /// u.data. Only the cells either strip may touch are looked at, so a small move costs
    /// a small part of a whole response.
    fn change(&self, sheet: &Sheet, strips: &[Strip], i: usize, s: Strip) -> Change {
        let half = sheet.half;
        let lattice = self.lattice();
        let range = |t: &Strip| lattice.range(t.a, t.b, half);
        let (r0, r1) = (range(&strips[i]), range(&s));
        let (i0, i1, j0, j1) = (
            r0.0.min(r1.0),
            r0.1.max(r1.1),
            r0.2.min(r1.2),
            r0.3.max(r1.3),
        );
        let others: Vec<(Strip, (usize, usize, usize, usize))> = strips
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != i)
            .map(|(_, t)| (*t, range(t)))
            .collect();
        let mut cells = Vec::new();
        let (mut c0, mut c1, mut d0, mut d1) = (usize::MAX, 0, usize::MAX, 0);
        for j in j0..=j1 {
            for ii in i0..=i1 {
                let c = [
                    self.origin[0] + ii as f64 * self.cell,
                    self.origin[1] + j as f64 * self.cell,
                ];
                let share_of = |t: &Strip| cell_share(c, self.cell, t.a, t.b, half, SUB_POINTS);
                let new_share = share_of(&s);
                // The union changes only where the moved strip's own share does.
                if new_share == share_of(&strips[i]) {
                    continue;
                }
                // The shares add in the strips' order, as in `union_share`.
                let mut v = 0.0f64;
                for (k, t) in strips.iter().enumerate() {
                    let add = if k == i {
                        new_share
                    } else {
                        let (_, (a0, a1, b0, b1)) = others[k - usize::from(k > i)];
                        if (a0..=a1).contains(&ii) && (b0..=b1).contains(&j) {
                            share_of(t)
                        } else {
                            0.0
                        }
                    };
                    v = (v + add).min(1.0);
                }
                let k = j * self.w + ii;
                if v != sheet.share[k] {
                    cells.push((k, v));
                    (c0, c1, d0, d1) = (c0.min(ii), c1.max(ii), d0.min(j), d1.max(j));
                }
            }
        }
        if cells.is_empty() {
            return Change {
                cells,
                patch: (0, 0, 0, 0),
                du: Vec::new(),
                uu: sheet.uu,
                ud: sheet.ud,
            };
        }
        let r = self.reach;
        let (pi0, pj0) = (c0.saturating_sub(r), d0.saturating_sub(r));
        let (pw, ph) = (
            (c1 + r).min(self.w - 1) - pi0 + 1,
            (d1 + r).min(self.h - 1) - pj0 + 1,
        );
        let mut du = vec![0.0; pw * ph];
        for &(k, v) in &cells {
            let at = (
                (k % self.w) as isize - pi0 as isize,
                (k / self.w) as isize - pj0 as isize,
            );
            self.splat(&mut du, (pw, ph), (pi0, pj0), at, v - sheet.share[k]);
        }
        let (mut uu, mut ud) = (sheet.uu, sheet.ud);
        for pj in 0..ph {
            for pi in 0..pw {
                let k = (pj0 + pj) * self.w + pi0 + pi;
                let d = &mut du[pj * pw + pi];
                *d *= self.trusted[k];
                uu += (2.0 * sheet.u[k] + *d) * *d;
                ud += *d * self.data[k];
            }
        }
        Change {
            cells,
            patch: (pi0, pj0, pw, ph),
            du,
            uu,
            ud,
        }
    }

    /// K^T of a domain image, on the domain.
    fn back_project(&self, image: &[f64], region: (usize, usize, usize, usize)) -> Vec<f64> {
        let (i0, i1, j0, j1) = region;
        let side = 2 * self.reach + 1;
        let r = self.reach as isize;
        let mut out = vec![0.0; self.w * self.h];
        for j in j0..j1 {
            for i in i0..i1 {
                let (ci, cj) = (i as isize, j as isize);
                let (di0, di1) = ((-r).max(-ci), r.min(self.w as isize - 1 - ci));
                let mut acc = 0.0;
                for dj in (-r).max(-cj)..=r.min(self.h as isize - 1 - cj) {
                    let row = (cj + dj) as usize * self.w;
                    let tap0 = (dj + r) as usize * side + (di0 + r) as usize;
                    let first = row + (ci + di0) as usize;
                    let cells = &image[first..=row + (ci + di1) as usize];
                    acc += match &self.levels {
                        None => {
                            let taps = &self.kernel[tap0..=tap0 + (di1 - di0) as usize];
                            cells.iter().zip(taps).map(|(v, k)| v * k).sum::<f64>()
                        }
                        Some(lv) => cells
                            .iter()
                            .enumerate()
                            .map(|(n, v)| {
                                v * lv.kernels[usize::from(lv.level[first + n])][tap0 + n]
                            })
                            .sum::<f64>(),
                    };
                }
                out[j * self.w + i] = acc;
            }
        }
        out
    }

    /// Bilinear value of a domain image at (x, y) (0 outside).
    fn sample(&self, image: &[f64], x: f64, y: f64) -> f64 {
        let u = (x - self.origin[0]) / self.cell;
        let v = (y - self.origin[1]) / self.cell;
        if u < 0.0 || v < 0.0 {
            return 0.0;
        }
        let (i, j) = (u.floor() as usize, v.floor() as usize);
        if i + 1 >= self.w || j + 1 >= self.h {
            return 0.0;
        }
        let (fu, fv) = (u - i as f64, v - j as f64);
        let at = |i: usize, j: usize| image[j * self.w + i];
        (1.0 - fv) * ((1.0 - fu) * at(i, j) + fu * at(i + 1, j))
            + fv * ((1.0 - fu) * at(i, j + 1) + fu * at(i + 1, j + 1))
    }
}

/// The bilinear samples of an image at fixed offsets from a point, summed, as weights on
/// whole cells: where the point moves by whole cells the weights stay, so the sum at each
/// of many points costs one pass over a few cells instead of a bilinear look-up per offset.
struct Stencil {
    /// (column, row, weight) relative to the point's cell; none when the point the
    /// weights were laid out from is not on a cell centre.
    taps: Vec<(isize, isize, f64)>,
    /// Reach of the taps around the point (cells): least and most column and row.
    span: (isize, isize, isize, isize),
}

impl Stencil {
    fn new(domain: &Domain, offsets: &[[f64; 2]], at: [f64; 2]) -> Self {
        let (u0, v0) = (
            (at[0] - domain.origin[0]) / domain.cell,
            (at[1] - domain.origin[1]) / domain.cell,
        );
        let base = [u0.round(), v0.round()];
        let on_centre = (u0 - base[0]).abs() < 1e-6 && (v0 - base[1]).abs() < 1e-6;
        let mut weights: std::collections::BTreeMap<(isize, isize), f64> = Default::default();
        for o in offsets.iter().filter(|_| on_centre) {
            let u = (at[0] + o[0] - domain.origin[0]) / domain.cell - base[0];
            let v = (at[1] + o[1] - domain.origin[1]) / domain.cell - base[1];
            let (i, j) = (u.floor(), v.floor());
            let (fu, fv) = (u - i, v - j);
            let (i, j) = (i as isize, j as isize);
            for (di, dj, w) in [
                (0, 0, (1.0 - fu) * (1.0 - fv)),
                (1, 0, fu * (1.0 - fv)),
                (0, 1, (1.0 - fu) * fv),
                (1, 1, fu * fv),
            ] {
                *weights.entry((i + di, j + dj)).or_default() += w;
            }
        }
        let taps: Vec<(isize, isize, f64)> =
            weights.into_iter().map(|((i, j), w)| (i, j, w)).collect();
        let span = taps.iter().fold(
            (isize::MAX, isize::MIN, isize::MAX, isize::MIN),
            |(a, b, c, d), &(i, j, _)| (a.min(i), b.max(i), c.min(j), d.max(j)),
        );
        Self { taps, span }
    }

    /// The sum at `at`, or None where `at` is not on a cell centre or the taps reach past
    /// the image's border (the bilinear look-ups answer there).
    fn apply(&self, domain: &Domain, image: &[f64], at: [f64; 2]) -> Option<f64> {
        let u = (at[0] - domain.origin[0]) / domain.cell;
        let v = (at[1] - domain.origin[1]) / domain.cell;
        let (ci, cj) = (u.round(), v.round());
        if (u - ci).abs() > 1e-6 || (v - cj).abs() > 1e-6 {
            return None;
        }
        let (ci, cj) = (ci as isize, cj as isize);
        let (i0, i1, j0, j1) = self.span;
        // The bilinear look-up gives 0 from its last row and column on: stay inside them.
        let inside = ci + i0 >= 0
            && cj + j0 >= 0
            && ci + i1 < domain.w as isize - 1
            && cj + j1 < domain.h as isize - 1;
        if !inside || self.taps.is_empty() {
            return None;
        }
        Some(
            self.taps
                .iter()
                .map(|&(di, dj, w)| w * image[(cj + dj) as usize * domain.w + (ci + di) as usize])
                .sum(),
        )
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Least squares on a small normal system by coordinate descent, the first `bounded`
/// unknowns kept non-negative.
fn nnls(gram: &[Vec<f64>], rhs: &[f64], bounded: usize) -> Vec<f64> {
    let n = rhs.len();
    let mut x = vec![0.0; n];
    for _ in 0..200 {
        let mut change = 0.0f64;
        for i in 0..n {
            if gram[i][i] <= 0.0 {
                continue;
            }
            let rest: f64 = (0..n).filter(|&k| k != i).map(|k| gram[i][k] * x[k]).sum();
            let mut next = (rhs[i] - rest) / gram[i][i];
            if i < bounded {
                next = next.max(0.0);
            }
            change = change.max((next - x[i]).abs() / next.abs().max(1e-12));
            x[i] = next;
        }
        if change < 1e-6 {
            break;
        }
    }
    x
}

/// A set of strips with their responses, amplitudes fitted jointly.
struct Model {
    strips: Vec<Strip>,
    responses: Vec<Vec<f64>>,
    /// Coefficients of the domain's baseline terms.
    offsets: Vec<f64>,
    misfit: f64,
    /// The union's response when the strips answer as one sheet.
    union_response: Option<Vec<f64>>,
}

impl Model {
    fn solve(domain: &Domain, strips: Vec<Strip>, responses: Vec<Vec<f64>>) -> Model {
        if let Some(half) = domain.union_half {
            return Model::solve_union(domain, strips, responses, half);
        }
        let n_strips = strips.len();
        let columns: Vec<&Vec<f64>> = responses.iter().chain(&domain.baseline).collect();
        let n = columns.len();
        let gram: Vec<Vec<f64>> = (0..n)
            .map(|i| (0..n).map(|k| dot(columns[i], columns[k])).collect())
            .collect();
        let rhs: Vec<f64> = columns.iter().map(|r| dot(r, &domain.data)).collect();
        let amps = nnls(&gram, &rhs, n_strips);
        // |g - A a|^2 = g.g - 2 a.rhs + a G a over the trusted cells.
        let quad: f64 = (0..n)
            .map(|i| (0..n).map(|k| amps[i] * gram[i][k] * amps[k]).sum::<f64>())
            .sum();
        let misfit = (domain.energy - 2.0 * dot(&amps, &rhs) + quad).max(0.0);
        let strips = strips
            .into_iter()
            .zip(&amps)
            .map(|(s, &amplitude)| Strip { amplitude, ..s })
            .collect();
        Model {
            strips,
            responses,
            offsets: amps[n_strips..].to_vec(),
            misfit,
            union_response: None,
        }
    }

    /// One sheet: the strips' union (a cell covered twice is still covered once) answers
    /// with one amplitude, so strips meet at corners without counting the corner twice.
    fn solve_union(
        domain: &Domain,
        strips: Vec<Strip>,
        responses: Vec<Vec<f64>>,
        half: f64,
    ) -> Model {
        let union = domain.response(&domain.union_cover(&strips, half));
        let columns: Vec<&Vec<f64>> = std::iter::once(&union).chain(&domain.baseline).collect();
        let n = columns.len();
        let gram: Vec<Vec<f64>> = (0..n)
            .map(|i| (0..n).map(|k| dot(columns[i], columns[k])).collect())
            .collect();
        let rhs: Vec<f64> = columns.iter().map(|r| dot(r, &domain.data)).collect();
        let amps = nnls(&gram, &rhs, 1);
        let quad: f64 = (0..n)
            .map(|i| (0..n).map(|k| amps[i] * gram[i][k] * amps[k]).sum::<f64>())
            .sum();
        let misfit = (domain.energy - 2.0 * dot(&amps, &rhs) + quad).max(0.0);
        Model {
            strips: strips
                .into_iter()
                .map(|s| Strip {
                    amplitude: amps[0],
                    ..s
                })
                .collect(),
            responses,
            offsets: amps[1..].to_vec(),
            misfit,
            union_response: Some(union),
        }
    }

    fn residual(&self, domain: &Domain) -> Vec<f64> {
        let mut r: Vec<f64> = domain
            .data
            .iter()
            .zip(&domain.trusted)
            .map(|(g, t)| g * t)
            .collect();
        let union: Vec<(f64, &Vec<f64>)> = match &self.union_response {
            Some(u) => self
                .strips
                .first()
                .map(|s| (s.amplitude, u))
                .into_iter()
                .collect(),
            None => self
                .strips
                .iter()
                .map(|s| s.amplitude)
                .zip(&self.responses)
                .collect(),
        };
        for (amp, resp) in union
            .into_iter()
            .chain(self.offsets.iter().copied().zip(&domain.baseline))
        {
            for (rv, a) in r.iter_mut().zip(resp) {
                *rv -= amp * a;
            }
        }
        r
    }
}

/// Cell ranges of the domain where strips may lie: the cells above `fraction` of the
/// largest supported value, grown by `margin` cells. None without signal.
fn region(domain: &Domain, fraction: f64, margin: usize) -> Option<(usize, usize, usize, usize)> {
    let peak = domain
        .data
        .iter()
        .zip(&domain.trusted)
        .filter(|(_, t)| **t > 0.0)
        .map(|(v, _)| *v)
        .fold(0.0, f64::max);
    if peak <= 0.0 {
        return None;
    }
    let (mut i0, mut i1, mut j0, mut j1) = (usize::MAX, 0, usize::MAX, 0);
    for j in 0..domain.h {
        for i in 0..domain.w {
            let k = j * domain.w + i;
            if domain.trusted[k] > 0.0 && domain.data[k] >= fraction * peak {
                (i0, i1, j0, j1) = (i0.min(i), i1.max(i), j0.min(j), j1.max(j));
            }
        }
    }
    Some((
        i0.saturating_sub(margin),
        (i1 + margin + 1).min(domain.w),
        j0.saturating_sub(margin),
        (j1 + margin + 1).min(domain.h),
    ))
}

/// Fits strips to the gridded scan `grid` (baseline removed) with the kernel at `z_m`.
/// None when the grid holds no response. `seeds` (e.g. [`skeleton_strips`] of a free
/// estimate) start one more fit beside the greedy ones.
pub fn fit_strips(
    grid: &Grid,
    z_m: f64,
    model: KernelModel,
    cfg: &StripConfig,
    seeds: &[Strip],
) -> Option<StripFit> {
    fit_strips_following(grid, z_m, model, cfg, seeds, None)
}

/// As [`fit_strips`], the kernel following the coil's height over the scan where
/// `heights` are given (`z_m` stands for their `reference_m`), as the sparse solver's does.
pub fn fit_strips_following(
    grid: &Grid,
    z_m: f64,
    model: KernelModel,
    cfg: &StripConfig,
    seeds: &[Strip],
    heights: Option<&HeightField>,
) -> Option<StripFit> {
    let mut domain = Domain::new(grid, z_m, model, cfg.kernel_floor, cfg.baseline_terms);
    if let Some(field) = heights {
        domain.follow(grid, field, z_m, model);
    }
    if domain.energy <= 0.0 {
        return None;
    }
    domain.union_half = cfg.union.then_some(cfg.width_m / 2.0);
    let margin = (cfg.region_margin_m / domain.cell).round() as usize;
    let reg = region(&domain, cfg.region_fraction, margin)?;
    let half = cfg.width_m / 2.0;
    // Each candidate shape's response energy, translation-invariant away from the border.
    let mid = [
        domain.origin[0] + (domain.w / 2) as f64 * domain.cell,
        domain.origin[1] + (domain.h / 2) as f64 * domain.cell,
    ];
    let angles: Vec<f64> = (0..cfg.angles.max(1))
        .map(|k| std::f64::consts::PI * k as f64 / cfg.angles.max(1) as f64)
        .collect();
    let norms_of = |angles: &[f64]| -> Vec<Vec<f64>> {
        angles
            .iter()
            .map(|&th| {
                cfg.lengths_m
                    .iter()
                    .map(|&len| {
                        let (ux, uy) = (th.cos() * len / 2.0, th.sin() * len / 2.0);
                        let s = Strip {
                            a: [mid[0] - ux, mid[1] - uy],
                            b: [mid[0] + ux, mid[1] + uy],
                            amplitude: 1.0,
                        };
                        let resp = domain.response(&domain.cover(&s, half));
                        dot(&resp, &resp)
                    })
                    .collect()
            })
            .collect()
    };
    let norms = norms_of(&angles);
    // Points sampling a strip's area (1 cm apart), as offsets along and across it.
    let sample_step = 0.01f64;
    let across: Vec<f64> = {
        let n = (cfg.width_m / sample_step).round().max(1.0) as usize;
        (0..n)
            .map(|k| (k as f64 + 0.5) * cfg.width_m / n as f64 - half)
            .collect()
    };
    let point_area = sample_step * cfg.width_m / across.len() as f64;
    let cell_area = domain.cell * domain.cell;
    let (ri0, ri1, rj0, rj1) = reg;
    let x_lo = domain.origin[0] + ri0 as f64 * domain.cell;
    let x_hi = domain.origin[0] + (ri1 - 1) as f64 * domain.cell;
    let y_lo = domain.origin[1] + rj0 as f64 * domain.cell;
    let y_hi = domain.origin[1] + (rj1 - 1) as f64 * domain.cell;
    let candidates =
        |model_now: &Model, k: usize, angles: &[f64], norms: &[Vec<f64>]| -> Vec<(f64, Strip)> {
            let r = model_now.residual(&domain);
            let q = domain.back_project(&r, reg);
            let mut found: Vec<(f64, Strip)> = Vec::new();
            for (ai, &th) in angles.iter().enumerate() {
                let (c, s) = (th.cos(), th.sin());
                for (li, &len) in cfg.lengths_m.iter().enumerate() {
                    let norm = norms[ai][li];
                    if norm <= 0.0 {
                        continue;
                    }
                    let n_along = (len / sample_step).round().max(1.0) as usize;
                    let offsets: Vec<[f64; 2]> = (0..n_along)
                        .flat_map(|k| {
                            let t = (k as f64 + 0.5) * len / n_along as f64 - len / 2.0;
                            across.iter().map(move |&u| [t * c - u * s, t * s + u * c])
                        })
                        .collect();
                    let stencil = Stencil::new(&domain, &offsets, [x_lo, y_lo]);
                    let mut y = y_lo;
                    while y <= y_hi {
                        let mut x = x_lo;
                        while x <= x_hi {
                            let sum = stencil.apply(&domain, &q, [x, y]).unwrap_or_else(|| {
                                offsets
                                    .iter()
                                    .map(|o| domain.sample(&q, x + o[0], y + o[1]))
                                    .sum::<f64>()
                            });
                            let corr = sum * point_area / cell_area;
                            if corr > 0.0 {
                                let gain = corr * corr / norm;
                                let strip = Strip {
                                    a: [x - c * len / 2.0, y - s * len / 2.0],
                                    b: [x + c * len / 2.0, y + s * len / 2.0],
                                    amplitude: 0.0,
                                };
                                offer(&mut found, k, gain, strip);
                            }
                            x += cfg.centre_step_m;
                        }
                        y += cfg.centre_step_m;
                    }
                }
            }
            found
        };
    let grow =
        |mut model_now: Model, angles: &[f64], norms: &[Vec<f64>], cfg: &StripConfig| -> Model {
            while model_now.strips.len() < cfg.max_strips {
                let Some(&(_, strip)) = candidates(&model_now, 1, angles, norms).first() else {
                    break;
                };
                let mut strips = model_now.strips.clone();
                let mut responses = model_now.responses.clone();
                responses.push(domain.own_response(&strip, half));
                strips.push(strip);
                let next = refine(&domain, Model::solve(&domain, strips, responses), half, cfg);
                if (model_now.misfit - next.misfit) / domain.energy < cfg.min_gain {
                    break;
                }
                model_now = drop_empty(next);
            }
            improve(&domain, model_now, half, cfg)
        };
    let empty = Model::solve(&domain, Vec::new(), Vec::new());
    let penalty = cfg.min_gain * domain.energy;
    let score = |m: &Model| m.misfit + penalty * m.strips.len() as f64;
    // Greedy fits with these directions, one from each of the `starts` best first strips.
    let from_scratch =
        |angles: &[f64], norms: &[Vec<f64>], starts: usize, cfg: &StripConfig| -> Option<Model> {
            let mut best: Option<Model> = None;
            for (_, first) in candidates(&empty, starts, angles, norms) {
                let resp = domain.own_response(&first, half);
                let start = refine(
                    &domain,
                    Model::solve(&domain, vec![first], vec![resp]),
                    half,
                    cfg,
                );
                if (empty.misfit - start.misfit) / domain.energy < cfg.min_gain {
                    continue;
                }
                let m = grow(drop_empty(start), angles, norms, cfg);
                if best.as_ref().is_none_or(|b| score(&m) < score(b)) {
                    best = Some(m);
                }
            }
            best
        };
    let mut model_now = from_scratch(&angles, &norms, cfg.starts.max(1), cfg);
    let mut starts: Vec<Vec<Strip>> = Vec::new();
    if !seeds.is_empty() {
        starts.push(seeds.to_vec());
    }
    for start in starts {
        let responses = start.iter().map(|s| domain.own_response(s, half)).collect();
        let start = refine(&domain, Model::solve(&domain, start, responses), half, cfg);
        let m = grow(drop_empty(start), &angles, &norms, cfg);
        if model_now.as_ref().is_none_or(|b| score(&m) < score(b)) {
            model_now = Some(m);
        }
    }
    // The fit found, and the seeds, squared up: each strip turned about its middle onto
    // the strips' main direction or across it. Kept only where the data say so.
    let mut polished = false;
    if cfg.square_up {
        let mut found: Vec<Vec<Strip>> = Vec::new();
        if let Some(m) = &model_now {
            found.push(m.strips.clone());
        }
        if !seeds.is_empty() {
            found.push(seeds.to_vec());
        }
        let mut directions: Vec<f64> = Vec::new();
        for strips in &found {
            if let Some(d) = main_direction(strips) {
                let quarter = std::f64::consts::FRAC_PI_2;
                let alike = |e: &f64| {
                    let t = (d - e).rem_euclid(quarter);
                    t.min(quarter - t) < 3f64.to_radians()
                };
                if !directions.iter().any(alike) {
                    directions.push(d);
                }
            }
        }
        // Squared fits keep their strips square while they are refined and grown.
        let square_cfg = StripConfig {
            keep_directions: true,
            ..cfg.clone()
        };
        let mut square_best: Option<Model> = None;
        let keep = |m: Model, best: &mut Option<Model>| {
            if best.as_ref().is_none_or(|b| score(&m) < score(b)) {
                *best = Some(m);
            }
        };
        for (start, d) in found.iter().map(|f| (squared(f), main_direction(f))) {
            let square = d.map_or_else(
                || angles.clone(),
                |d| vec![d, d + std::f64::consts::FRAC_PI_2],
            );
            let responses = start.iter().map(|s| domain.own_response(s, half)).collect();
            let start = refine(
                &domain,
                Model::solve(&domain, start, responses),
                half,
                &square_cfg,
            );
            let m = grow(drop_empty(start), &square, &norms_of(&square), &square_cfg);
            keep(m, &mut square_best);
        }
        // A greedy fit that adds strips along the main direction and across it only.
        for d in directions {
            let square = [d, d + std::f64::consts::FRAC_PI_2];
            if let Some(m) = from_scratch(&square, &norms_of(&square), 1, &square_cfg) {
                keep(m, &mut square_best);
            }
        }
        // A square fit is kept where it fits better, or nearly as well: straight edges
        // meeting at right angles are what made metal looks like, and the free fit's
        // extra freedom mostly tilts strips into the blur.
        if let Some(sq) = square_best {
            let allowance = cfg.square_allowance * domain.energy;
            if model_now
                .as_ref()
                .is_none_or(|b| score(&sq) <= score(b) + allowance)
            {
                model_now = Some(polish(&domain, sq, half, &square_cfg));
                polished = true;
            }
        }
    }
    if !polished {
        model_now = model_now.map(|m| polish(&domain, m, half, cfg));
    }
    let model_now = model_now.unwrap_or(empty);
    Some(StripFit {
        strips: model_now.strips,
        width_m: cfg.width_m,
        misfit_rel: model_now.misfit / domain.energy,
    })
}

/// Tries moving each strip sideways by a few centimetres, further than refining's steps
/// reach, keeping a move (refined) while the misfit plus `min_gain` of the energy per
/// strip falls: an E's back is otherwise often left a few centimetres inside its arms'
/// ends, the arms running on past it.
fn polish(domain: &Domain, mut m: Model, half: f64, cfg: &StripConfig) -> Model {
    let penalty = cfg.min_gain * domain.energy;
    let score = |m: &Model| m.misfit + penalty * m.strips.len() as f64;
    for _ in 0..3 {
        let mut best: Option<Model> = None;
        for i in 0..m.strips.len() {
            let s = m.strips[i];
            let len = s.length_m().max(1e-6);
            let (nx, ny) = (-(s.b[1] - s.a[1]) / len, (s.b[0] - s.a[0]) / len);
            for d in cfg.jumps_m.iter().flat_map(|d| [-d, *d]) {
                let mut strips = m.strips.clone();
                let mut responses = m.responses.clone();
                strips[i] = Strip {
                    a: [s.a[0] + d * nx, s.a[1] + d * ny],
                    b: [s.b[0] + d * nx, s.b[1] + d * ny],
                    amplitude: 0.0,
                };
                responses[i] = domain.own_response(&strips[i], half);
                let t = drop_empty(refine(
                    domain,
                    Model::solve(domain, strips, responses),
                    half,
                    cfg,
                ));
                if score(&t) < best.as_ref().map_or(score(&m), &score) {
                    best = Some(t);
                }
            }
        }
        match best {
            Some(b) => m = b,
            None => break,
        }
    }
    m
}

/// Tries splitting each strip into two parallel ones and removing each strip, keeping a
/// change while the misfit plus `min_gain` of the energy per strip falls.
fn improve(domain: &Domain, mut m: Model, half: f64, cfg: &StripConfig) -> Model {
    let penalty = cfg.min_gain * domain.energy;
    let score = |m: &Model| m.misfit + penalty * m.strips.len() as f64;
    for _ in 0..6 {
        let mut best: Option<Model> = None;
        let consider = |t: Model, best: &mut Option<Model>| {
            let t = drop_empty(refine(domain, t, half, cfg));
            if score(&t) < best.as_ref().map_or(score(&m), &score) {
                *best = Some(t);
            }
        };
        for i in 0..m.strips.len() {
            let s = m.strips[i];
            let len = s.length_m().max(1e-6);
            let (nx, ny) = (-(s.b[1] - s.a[1]) / len, (s.b[0] - s.a[0]) / len);
            for d in [0.025, 0.035, 0.045] {
                let mut strips = m.strips.clone();
                let mut responses = m.responses.clone();
                let shifted = |k: f64| Strip {
                    a: [s.a[0] + k * d * nx, s.a[1] + k * d * ny],
                    b: [s.b[0] + k * d * nx, s.b[1] + k * d * ny],
                    amplitude: 0.0,
                };
                strips[i] = shifted(1.0);
                responses[i] = domain.own_response(&strips[i], half);
                let other = shifted(-1.0);
                responses.push(domain.own_response(&other, half));
                strips.push(other);
                consider(Model::solve(domain, strips, responses), &mut best);
            }
            if m.strips.len() > 1 {
                let mut strips = m.strips.clone();
                let mut responses = m.responses.clone();
                strips.remove(i);
                responses.remove(i);
                consider(Model::solve(domain, strips, responses), &mut best);
            }
        }
        match best {
            Some(b) => m = b,
            None => break,
        }
    }
    m
}

/// Straight pieces of a mask's skeleton, as strips: the segment between two skeleton
/// cells (at least `min_len_m` apart) with the most skeleton cells within `tol_m` of it,
/// provided they fill most of its length, then the next among the cells left, and so on.
pub fn skeleton_strips(mask: &[bool], grid: &Grid, tol_m: f64, min_len_m: f64) -> Vec<Strip> {
    let skel = crate::shape::skeleton(mask, grid.nx, grid.ny);
    let mut left: Vec<[f64; 2]> = (0..grid.nx * grid.ny)
        .filter(|&k| skel[k])
        .map(|k| [grid.x_m(k % grid.nx), grid.y_m(k / grid.nx)])
        .collect();
    let mut out = Vec::new();
    while left.len() >= 4 && out.len() < 12 {
        let mut best: Option<(usize, f64, [f64; 2], [f64; 2])> = None;
        for (i, &p) in left.iter().enumerate() {
            for &q in &left[i + 1..] {
                let len = (q[0] - p[0]).hypot(q[1] - p[1]);
                if len < min_len_m {
                    continue;
                }
                let n = left
                    .iter()
                    .filter(|&&c| segment_distance(c, p, q) <= tol_m)
                    .count();
                // Most of the segment's length must be skeleton: no bridging across gaps.
                if (n as f64) < 0.7 * len / grid.cell_m {
                    continue;
                }
                if best.is_none_or(|(bn, bl, _, _)| n > bn || (n == bn && len > bl)) {
                    best = Some((n, len, p, q));
                }
            }
        }
        let Some((_, _, p, q)) = best else { break };
        left.retain(|&c| segment_distance(c, p, q) > tol_m);
        out.push(Strip {
            a: p,
            b: q,
            amplitude: 0.0,
        });
    }
    out
}

/// The strips' length-weighted main direction, modulo 90 degrees (rad); None without
/// strips.
fn main_direction(strips: &[Strip]) -> Option<f64> {
    let (sx, sy) = strips.iter().fold((0.0, 0.0), |(x, y), s| {
        let (l, t) = (s.length_m(), 4.0 * (s.b[1] - s.a[1]).atan2(s.b[0] - s.a[0]));
        (x + l * t.cos(), y + l * t.sin())
    });
    (sx != 0.0 || sy != 0.0).then(|| sy.atan2(sx) / 4.0)
}

/// The strips turned about their middles onto the length-weighted main direction of
/// them all (taken modulo 90 degrees) or onto the direction across it.
fn squared(strips: &[Strip]) -> Vec<Strip> {
    let dir = |s: &Strip| (s.b[1] - s.a[1]).atan2(s.b[0] - s.a[0]);
    let Some(main) = main_direction(strips) else {
        return strips.to_vec();
    };
    let quarter = std::f64::consts::FRAC_PI_2;
    strips
        .iter()
        .map(|s| {
            let k = ((dir(s) - main) / quarter).round();
            let th = main + k * quarter;
            let (half_len, m) = (
                s.length_m() / 2.0,
                [(s.a[0] + s.b[0]) / 2.0, (s.a[1] + s.b[1]) / 2.0],
            );
            let u = [th.cos() * half_len, th.sin() * half_len];
            Strip {
                a: [m[0] - u[0], m[1] - u[1]],
                b: [m[0] + u[0], m[1] + u[1]],
                amplitude: s.amplitude,
            }
        })
        .collect()
}

/// Keeps the `k` best candidates, none two alike (centres within 4 cm and directions
/// within 20 degrees): the better of two alike stays.
fn offer(found: &mut Vec<(f64, Strip)>, k: usize, gain: f64, strip: Strip) {
    if found.len() == k && found.last().is_some_and(|(g, _)| gain <= *g) {
        return;
    }
    let centre = |s: &Strip| [(s.a[0] + s.b[0]) / 2.0, (s.a[1] + s.b[1]) / 2.0];
    let dir = |s: &Strip| (s.b[1] - s.a[1]).atan2(s.b[0] - s.a[0]);
    let alike = |o: &Strip| {
        let (c1, c2) = (centre(o), centre(&strip));
        let mut d = (dir(o) - dir(&strip)).abs() % std::f64::consts::PI;
        d = d.min(std::f64::consts::PI - d);
        (c1[0] - c2[0]).hypot(c1[1] - c2[1]) < 0.04 && d < 20f64.to_radians()
    };
    if let Some(pos) = found.iter().position(|(_, o)| alike(o)) {
        if found[pos].0 >= gain {
            return;
        }
        found.remove(pos);
    }
    let at = found.partition_point(|(g, _)| *g > gain);
    found.insert(at, (gain, strip));
    found.truncate(k);
}

/// Strips whose amplitude fell to zero are removed.
fn drop_empty(m: Model) -> Model {
    let (strips, responses) = m
        .strips
        .into_iter()
        .zip(m.responses)
        .filter(|(s, _)| s.amplitude > 0.0)
        .unzip();
    Model {
        strips,
        responses,
        offsets: m.offsets,
        misfit: m.misfit,
        union_response: m.union_response,
    }
}

/// The union's state while its strips are moved: each domain cell's share, the union's
/// response and its products with itself and with the data.
struct Sheet {
    half: f64,
    share: Vec<f64>,
    u: Vec<f64>,
    uu: f64,
    ud: f64,
}

/// A trial move's effect on a [`Sheet`] ([`Domain::change`]): the cells whose share
/// changes (with the new share), the response's change on a patch (first column, first
/// row, width, height) and the new products.
struct Change {
    cells: Vec<(usize, f64)>,
    patch: (usize, usize, usize, usize),
    du: Vec<f64>,
    uu: f64,
    ud: f64,
}

impl Sheet {
    fn new(domain: &Domain, strips: &[Strip], half: f64) -> Self {
        let share = domain.union_share(strips, half);
        let cover: Vec<(usize, f64)> = share
            .iter()
            .enumerate()
            .filter(|(_, v)| **v > 0.0)
            .map(|(k, v)| (k, *v))
            .collect();
        let u = domain.response(&cover);
        let (uu, ud) = (dot(&u, &u), dot(&u, &domain.data));
        Self {
            half,
            share,
            u,
            uu,
            ud,
        }
    }

    /// The non-negative amplitude that fits best with these products, and the misfit it
    /// leaves (as [`Model::solve_union`] without baseline terms).
    fn fit(energy: f64, uu: f64, ud: f64) -> (f64, f64) {
        if uu <= 0.0 {
            return (0.0, energy);
        }
        let a = (ud / uu).max(0.0);
        (a, (energy - 2.0 * a * ud + a * a * uu).max(0.0))
    }

    fn apply(&mut self, domain: &Domain, change: Change) {
        for (k, v) in change.cells {
            self.share[k] = v;
        }
        let (pi0, pj0, pw, ph) = change.patch;
        for pj in 0..ph {
            let row = (pj0 + pj) * domain.w + pi0;
            for (o, d) in self.u[row..row + pw]
                .iter_mut()
                .zip(&change.du[pj * pw..(pj + 1) * pw])
            {
                *o += d;
            }
        }
        // Exact products, so rounding does not build up over many moves.
        self.uu = dot(&self.u, &self.u);
        self.ud = dot(&self.u, &domain.data);
    }
}

/// [`refine`] for one sheet without baseline terms: each trial move is scored from the
/// change it makes to the union's response instead of a whole new response.
fn refine_sheet(domain: &Domain, m: Model, half: f64, cfg: &StripConfig) -> Model {
    let mut strips = m.strips;
    let mut sheet = Sheet::new(domain, &strips, half);
    let mut misfit = Sheet::fit(domain.energy, sheet.uu, sheet.ud).1;
    for &step in &cfg.refine_steps_m {
        for _round in 0..20 {
            let mut improved = false;
            for i in 0..strips.len() {
                for s in moved(&strips[i], step, cfg.keep_directions) {
                    let change = domain.change(&sheet, &strips, i, s);
                    if change.cells.is_empty() {
                        continue;
                    }
                    if Sheet::fit(domain.energy, change.uu, change.ud).1 < misfit * (1.0 - 1e-9) {
                        sheet.apply(domain, change);
                        strips[i] = s;
                        misfit = Sheet::fit(domain.energy, sheet.uu, sheet.ud).1;
                        improved = true;
                    }
                }
            }
            if !improved {
                break;
            }
        }
    }
    let (amplitude, misfit) = Sheet::fit(domain.energy, sheet.uu, sheet.ud);
    Model {
        strips: strips
            .into_iter()
            .map(|s| Strip { amplitude, ..s })
            .collect(),
        responses: m.responses,
        offsets: Vec::new(),
        misfit,
        union_response: Some(sheet.u),
    }
}

/// Moves each strip's ends by the configured steps while that lowers the misfit.
fn refine(domain: &Domain, mut m: Model, half: f64, cfg: &StripConfig) -> Model {
    if domain.union_half.is_some() && domain.baseline.is_empty() {
        return refine_sheet(domain, m, half, cfg);
    }
    for &step in &cfg.refine_steps_m {
        for _round in 0..20 {
            let mut improved = false;
            for i in 0..m.strips.len() {
                for s in moved(&m.strips[i], step, cfg.keep_directions) {
                    let mut strips = m.strips.clone();
                    let mut responses = m.responses.clone();
                    strips[i] = s;
                    if domain.union_half.is_none() {
                        responses[i] = domain.response(&domain.cover(&s, half));
                    }
                    let trial = Model::solve(domain, strips, responses);
                    if trial.misfit < m.misfit * (1.0 - 1e-9) {
                        m = trial;
                        improved = true;
                    }
                }
            }
            if !improved {
                break;
            }
        }
    }
    m
}

/// The strip with one end, or both, moved by `step` along x or y.
fn moved(s: &Strip, step: f64, keep_direction: bool) -> Vec<Strip> {
    let mut out = Vec::with_capacity(12);
    if keep_direction {
        let len = s.length_m().max(1e-9);
        let u = [
            (s.b[0] - s.a[0]) / len * step,
            (s.b[1] - s.a[1]) / len * step,
        ];
        let n = [-u[1], u[0]];
        for mv in [u, [-u[0], -u[1]]] {
            for end in 0..2 {
                let mut t = *s;
                let p = if end == 0 { &mut t.a } else { &mut t.b };
                p[0] += mv[0];
                p[1] += mv[1];
                out.push(t);
            }
        }
        for mv in [u, [-u[0], -u[1]], n, [-n[0], -n[1]]] {
            let mut t = *s;
            for p in [&mut t.a, &mut t.b] {
                p[0] += mv[0];
                p[1] += mv[1];
            }
            out.push(t);
        }
        return out;
    }
    for mv in [[step, 0.0], [-step, 0.0], [0.0, step], [0.0, -step]] {
        for end in 0..3 {
            let mut t = *s;
            if end != 1 {
                t.a[0] += mv[0];
                t.a[1] += mv[1];
            }
            if end != 0 {
                t.b[0] += mv[0];
                t.b[1] += mv[1];
            }
            out.push(t);
        }
    }
    out
}

/// Where the ray from `p` along `u` first meets the segment `a`-`b`, carried on by `ends`
/// (m) past each end, within `reach` (the distance along the ray), if it does.
fn ray_hit(
    p: [f64; 2],
    u: [f64; 2],
    (a, b): ([f64; 2], [f64; 2]),
    ends: f64,
    reach: f64,
) -> Option<f64> {
    let len = (b[0] - a[0]).hypot(b[1] - a[1]).max(1e-9);
    let d = [(b[0] - a[0]) / len * ends, (b[1] - a[1]) / len * ends];
    let (a, b) = ([a[0] - d[0], a[1] - d[1]], [b[0] + d[0], b[1] + d[1]]);
    let e = [b[0] - a[0], b[1] - a[1]];
    let den = u[0] * e[1] - u[1] * e[0];
    if den.abs() < 1e-9 {
        return None;
    }
    let w = [a[0] - p[0], a[1] - p[1]];
    let t = (w[0] * e[1] - w[1] * e[0]) / den;
    let v = (w[0] * u[1] - w[1] * u[0]) / den;
    ((0.0..=reach).contains(&t) && (0.0..=1.0).contains(&v)).then_some(t)
}

/// Strip ends that run on past another strip crossing them by at most `overshoot` (m,
/// from its centre line) are cut back to its outer edge: a corner or a T drawn as the
/// fit leaves it would stick a stub out of the joint, which reads as one more arm.
fn trimmed(strips: &[Strip], overshoot: f64, half: f64, gap: f64) -> Vec<Strip> {
    let mut out = strips.to_vec();
    if overshoot <= half {
        return out;
    }
    for i in 0..out.len() {
        let s = strips[i];
        let len = s.length_m().max(1e-9);
        let u = [(s.b[0] - s.a[0]) / len, (s.b[1] - s.a[1]) / len];
        for (end, back) in [(0, u), (1, [-u[0], -u[1]])] {
            let p = if end == 0 { s.a } else { s.b };
            // An end heading for another strip a little further on is a joint left
            // open, not a stub.
            let ahead = [-back[0], -back[1]];
            if strips.iter().enumerate().any(|(k, o)| {
                k != i && ray_hit(p, ahead, (o.a, o.b), half, gap + 2.0 * half).is_some()
            }) {
                continue;
            }
            let cross = strips
                .iter()
                .enumerate()
                .filter(|(k, o)| {
                    let ol = o.length_m().max(1e-9);
                    let ou = [(o.b[0] - o.a[0]) / ol, (o.b[1] - o.a[1]) / ol];
                    *k != i && (u[0] * ou[1] - u[1] * ou[0]).abs() > 0.5
                })
                .filter_map(|(_, o)| ray_hit(p, back, (o.a, o.b), half, overshoot))
                .fold(f64::INFINITY, f64::min);
            // Keep the end where the cut would leave less than the strip's width.
            if cross.is_finite() && cross > half && len - (cross - half) > 2.0 * half {
                let q = [
                    p[0] + back[0] * (cross - half),
                    p[1] + back[1] * (cross - half),
                ];
                if end == 0 {
                    out[i].a = q;
                } else {
                    out[i].b = q;
                }
            }
        }
    }
    out
}

/// Strip ends that stop short of another strip by at most `gap` (m, along the strip)
/// are carried on to its centre line: at 10 cm above a corner the fit cannot tell a
/// touching corner from a gap of a centimetre or two.
fn joined(strips: &[Strip], gap: f64, half: f64) -> Vec<Strip> {
    let mut out = strips.to_vec();
    if gap <= 0.0 {
        return out;
    }
    for i in 0..out.len() {
        let s = strips[i];
        let len = s.length_m().max(1e-9);
        let u = [(s.b[0] - s.a[0]) / len, (s.b[1] - s.a[1]) / len];
        for (end, dir) in [(0, [-u[0], -u[1]]), (1, u)] {
            let p = if end == 0 { s.a } else { s.b };
            let hit = strips
                .iter()
                .enumerate()
                .filter(|(k, _)| *k != i)
                .filter_map(|(_, o)| ray_hit(p, dir, (o.a, o.b), half, gap))
                .fold(f64::INFINITY, f64::min);
            if hit.is_finite() {
                let q = [p[0] + dir[0] * hit, p[1] + dir[1] * hit];
                if end == 0 {
                    out[i].a = q;
                } else {
                    out[i].b = q;
                }
            }
        }
    }
    out
}

/// How strips are joined where they are drawn (m).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Joints {
    /// An end at most this far short of another strip (or of its end) is carried on to it.
    pub gap_m: f64,
    /// An end running on at most this far past a strip across it (from that strip's
    /// centre line) is cut back to its outer edge, unless it heads for another strip
    /// within `gap_m`.
    pub stub_m: f64,
}

/// The strips drawn on `like`'s cells (share of each cell covered by any strip whose
/// amplitude reaches `min_share` of the largest), same geometry as `like`, their ends
/// first joined as `join` says.
pub fn rasterise(fit: &StripFit, like: &Grid, min_share: f64, join: Joints) -> Grid {
    let mut out = like.with_values(vec![0.0; like.nx * like.ny]);
    let top = fit.strips.iter().map(|s| s.amplitude).fold(0.0, f64::max);
    let half = fit.width_m / 2.0;
    for s in &trimmed(
        &joined(&fit.strips, join.gap_m, half),
        join.stub_m,
        half,
        join.gap_m,
    ) {
        if s.amplitude < min_share * top || top <= 0.0 {
            continue;
        }
        let lattice = Lattice {
            dims: (like.nx, like.ny),
            origin: [like.x0_m, like.y0_m],
            cell: like.cell_m,
        };
        for (k, share) in lattice.coverage(s.a, s.b, fit.width_m / 2.0) {
            out.values[k] = out.values[k].max(share);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::VMP3_COIL_RADIUS_M;

    const MODEL: KernelModel = KernelModel::CoilLoop {
        radius_m: VMP3_COIL_RADIUS_M,
    };

    fn strip(a: [f64; 2], b: [f64; 2]) -> Strip {
        Strip {
            a,
            b,
            amplitude: 0.0,
        }
    }

    /// A 2 cm grid of the response of the sheet `strips` draw (1000 counts per covered
    /// cell) seen 10 cm above it, with a little deterministic noise.
    fn scan_of(strips: &[Strip]) -> Grid {
        let mut grid = Grid::zeros(32, 28, -0.32, -0.28, 0.02);
        let cfg = StripConfig::default();
        let domain = Domain::new(&grid, 0.1, MODEL, cfg.kernel_floor, 0);
        let image = domain.response(&domain.union_cover(strips, cfg.width_m / 2.0));
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                let noise = 2.0 * (((i * 7 + j * 13) % 11) as f64 / 10.0 - 0.5);
                let k = grid.index(i, j);
                grid.values[k] =
                    1000.0 * image[(j + domain.reach) * domain.w + i + domain.reach] + noise;
            }
        }
        grid
    }

    /// IoU of the drawn fit with the drawn truth, on a 1 cm grid.
    fn drawn_iou(fit: &StripFit, truth: &[Strip]) -> f64 {
        let like = Grid::zeros(64, 56, -0.32, -0.28, 0.01);
        let t = StripFit {
            strips: truth
                .iter()
                .map(|s| Strip {
                    amplitude: 1.0,
                    ..*s
                })
                .collect(),
            width_m: 0.03,
            misfit_rel: 0.0,
        };
        let (a, b) = (
            rasterise(fit, &like, 0.25, Joints::default()),
            rasterise(&t, &like, 0.25, Joints::default()),
        );
        let (mut inter, mut union) = (0usize, 0usize);
        for (x, y) in a.values.iter().zip(&b.values) {
            let (x, y) = (*x >= 0.5, *y >= 0.5);
            inter += usize::from(x && y);
            union += usize::from(x || y);
        }
        inter as f64 / union.max(1) as f64
    }

    /// The fit of a sheet's scan draws the sheet back (IoU above 0.75).
    fn assert_found(truth: &[Strip]) {
        let fit = fit_strips(&scan_of(truth), 0.1, MODEL, &StripConfig::default(), &[])
            .expect("the scan holds a response");
        assert!(fit.misfit_rel < 0.01, "misfit {}", fit.misfit_rel);
        let iou = drawn_iou(&fit, truth);
        assert!(iou > 0.75, "IoU {iou:.3} of {fit:?}");
    }

    #[test]
    fn a_moved_strip_scores_as_a_whole_new_response_would() {
        let l = [
            strip([-0.1, -0.1], [0.12, -0.1]),
            strip([-0.1, -0.1], [-0.1, 0.1]),
        ];
        let grid = scan_of(&l);
        let mut domain = Domain::new(&grid, 0.1, MODEL, 0.03, 0);
        domain.union_half = Some(0.015);
        // Drawn a little off, so every move changes the misfit.
        let start = vec![
            strip([-0.09, -0.11], [0.1, -0.1]),
            strip([-0.1, -0.08], [-0.11, 0.08]),
        ];
        let sheet = Sheet::new(&domain, &start, 0.015);
        for i in 0..start.len() {
            for step in [0.02, 0.005] {
                for s in moved(&start[i], step, false) {
                    let change = domain.change(&sheet, &start, i, s);
                    let mut strips = start.clone();
                    strips[i] = s;
                    let whole = Model::solve(&domain, strips, vec![Vec::new(); 2]);
                    let (_, misfit) = Sheet::fit(domain.energy, change.uu, change.ud);
                    let scale = domain.energy.max(1e-12);
                    assert!(
                        (misfit - whole.misfit).abs() / scale < 1e-9,
                        "strip {i} moved to {s:?}: {misfit} against {}",
                        whole.misfit
                    );
                }
            }
        }
    }

    #[test]
    fn squaring_turns_strips_onto_the_main_direction_or_across_it() {
        let turned = squared(&[
            strip([0.0, 0.0], [0.3, 0.0]),
            strip([0.0, -0.05], [0.02, 0.2]),
            strip([0.1, 0.0], [0.3, 0.03]),
        ]);
        let dir = |s: &Strip| (s.b[1] - s.a[1]).atan2(s.b[0] - s.a[0]).to_degrees();
        let main = dir(&turned[0]);
        assert!(main.abs() < 3.0, "main direction {main}");
        assert!((dir(&turned[1]) - main - 90.0).abs() < 1e-9);
        assert!((dir(&turned[2]) - main).abs() < 1e-9);
        // Lengths and middles stay.
        assert!((turned[1].length_m() - (0.02f64).hypot(0.25)).abs() < 1e-12);
        assert!(((turned[1].a[1] + turned[1].b[1]) / 2.0 - 0.075).abs() < 1e-12);
    }

    #[test]
    fn a_tilted_start_comes_back_square() {
        // A U with its middle bar, the E's hard part, started from strips each turned
        // a different way about its middle, as a blurred estimate's skeleton gives them.
        let truth = [
            strip([-0.1, -0.15], [0.1, -0.15]),
            strip([-0.1, -0.15], [-0.1, 0.13]),
            strip([0.1, -0.15], [0.1, 0.13]),
            strip([0.0, -0.15], [0.0, 0.07]),
        ];
        let turned = |s: &Strip, deg: f64| {
            let (t, m) = (
                deg.to_radians(),
                [(s.a[0] + s.b[0]) / 2.0, (s.a[1] + s.b[1]) / 2.0],
            );
            let turn = |p: [f64; 2]| {
                let (x, y) = (p[0] - m[0], p[1] - m[1]);
                [
                    m[0] + x * t.cos() - y * t.sin(),
                    m[1] + x * t.sin() + y * t.cos(),
                ]
            };
            strip(turn(s.a), turn(s.b))
        };
        let seeds: Vec<Strip> = truth
            .iter()
            .zip([-15.0, 10.0, -6.0, 12.0])
            .map(|(s, deg)| turned(s, deg))
            .collect();
        let fit = fit_strips(
            &scan_of(&truth),
            0.1,
            MODEL,
            &StripConfig::default(),
            &seeds,
        )
        .expect("the scan holds a response");
        let iou = drawn_iou(&fit, &truth);
        // Without squaring up the fit stays turned (IoU 0.74).
        assert!(iou > 0.9, "IoU {iou:.3} of {fit:?}");
    }

    #[test]
    fn a_bar_comes_back_as_one_strip_at_its_place() {
        assert_found(&[strip([-0.12, -0.08], [0.1, 0.1])]);
    }

    #[test]
    fn an_l_comes_back_bar_by_bar() {
        assert_found(&[
            strip([-0.15, -0.095], [0.165, -0.095]),
            strip([-0.15, -0.08], [-0.15, 0.11]),
        ]);
    }

    #[test]
    fn an_arm_stopping_short_of_a_spine_is_drawn_to_it_and_no_farther() {
        let spine = strip([0.0, 0.0], [0.0, 0.2]);
        let short = strip([0.04, 0.1], [0.3, 0.1]);
        let far = strip([0.12, 0.05], [0.3, 0.05]);
        let out = joined(&[spine, short, far], 0.06, 0.015);
        assert!((out[1].a[0] - 0.0).abs() < 1e-9 && (out[1].a[1] - 0.1).abs() < 1e-9);
        assert_eq!(out[1].b, short.b);
        assert_eq!(out[2], far, "12 cm short: left as it is");
        assert_eq!(out[0], spine, "its ends point past the others");
    }

    #[test]
    fn a_stub_past_a_joint_is_cut_back_and_an_arm_or_an_open_joint_is_kept() {
        let half = 0.015;
        // An E's back running 3 cm past its top arm, its middle arm 2.5 cm past the back.
        let back = strip([0.0, -0.2], [0.0, 0.23]);
        let top = strip([0.0, 0.2], [0.25, 0.2]);
        let middle = strip([-0.025, 0.0], [0.2, 0.0]);
        // A cross: the bar runs 10 cm past the back, a real arm.
        let cross = strip([-0.1, -0.1], [0.2, -0.1]);
        let out = trimmed(&[back, top, middle, cross], 0.04, half, 0.06);
        assert!((out[0].b[1] - (0.2 + half)).abs() < 1e-9, "{:?}", out[0]);
        assert_eq!(out[0].a, back.a, "the back's lower end crosses nothing");
        assert!((out[2].a[0] + half).abs() < 1e-9, "{:?}", out[2]);
        assert_eq!(out[1], top);
        assert_eq!(out[3], cross, "10 cm past the back: an arm");
        // A back stopping 3 cm past the middle arm, 5 cm short of a bottom arm: heading
        // for a joint, not a stub.
        let short_back = strip([0.0, -0.03], [0.0, 0.2]);
        let bottom = strip([0.0, -0.08], [0.2, -0.08]);
        let out = trimmed(&[short_back, middle, bottom], 0.04, half, 0.06);
        assert_eq!(out[0], short_back);
    }

    #[test]
    fn strips_under_a_coil_riding_higher_are_fitted_by_a_kernel_that_follows_it() {
        // An L whose east half the head passed 4 cm higher (over grass): its response
        // there is weaker and wider than one kernel can draw.
        let truth = [
            strip([-0.15, -0.1], [0.15, -0.1]),
            strip([-0.15, -0.1], [-0.15, 0.12]),
        ];
        let mut grid = Grid::zeros(32, 28, -0.32, -0.28, 0.02);
        let mut heights = grid.clone();
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                let k = grid.index(i, j);
                heights.values[k] = if grid.x_m(i) > 0.0 { 0.14 } else { 0.10 };
            }
        }
        let field = HeightField {
            heights,
            reference_m: 0.12,
        };
        let cfg = StripConfig::default();
        let mut domain = Domain::new(&grid, 0.12, MODEL, cfg.kernel_floor, 0);
        domain.follow(&grid, &field, 0.12, MODEL);
        assert!(domain.levels.is_some());
        let image = domain.response(&domain.union_cover(&truth, cfg.width_m / 2.0));
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                let k = grid.index(i, j);
                grid.values[k] = 1000.0 * image[(j + domain.reach) * domain.w + i + domain.reach];
            }
        }
        let one = fit_strips(&grid, 0.12, MODEL, &cfg, &[]).expect("a response");
        let following =
            fit_strips_following(&grid, 0.12, MODEL, &cfg, &[], Some(&field)).expect("a response");
        assert!(
            following.misfit_rel < 0.01,
            "misfit {}",
            following.misfit_rel
        );
        assert!(
            following.misfit_rel < 0.5 * one.misfit_rel,
            "following {} against one kernel {}",
            following.misfit_rel,
            one.misfit_rel
        );
        let iou = drawn_iou(&following, &truth);
        assert!(iou > 0.75, "IoU {iou:.3} of {following:?}");
        // Flat heights: the same fit as with one kernel.
        let flat = HeightField {
            heights: Grid {
                values: vec![0.12; grid.nx * grid.ny],
                ..grid.clone()
            },
            reference_m: 0.12,
        };
        let same =
            fit_strips_following(&grid, 0.12, MODEL, &cfg, &[], Some(&flat)).expect("a response");
        assert_eq!(same, one);
    }

    #[test]
    fn moves_that_keep_directions_keep_them() {
        let s = strip([0.0, 0.0], [0.1, 0.05]);
        let dir = |t: &Strip| (t.b[1] - t.a[1]).atan2(t.b[0] - t.a[0]);
        let kept = moved(&s, 0.01, true);
        assert!(!kept.is_empty());
        assert!(
            kept.iter().all(|t| (dir(t) - dir(&s)).abs() < 1e-9),
            "{kept:?}"
        );
        assert!(
            moved(&s, 0.01, false)
                .iter()
                .any(|t| (dir(t) - dir(&s)).abs() > 1e-3)
        );
    }

    #[test]
    fn a_back_left_inside_the_arms_ends_is_moved_out_to_them() {
        // An E whose back a start puts 4 cm inside the arms' ends: refining's steps do
        // not carry it there, the sideways tries do.
        let truth = [
            strip([-0.15, -0.1], [-0.15, 0.1]),
            strip([-0.15, 0.1], [0.12, 0.1]),
            strip([-0.15, 0.0], [0.08, 0.0]),
            strip([-0.15, -0.1], [0.12, -0.1]),
        ];
        let grid = scan_of(&truth);
        let cfg = StripConfig {
            keep_directions: true,
            ..StripConfig::default()
        };
        let mut domain = Domain::new(&grid, 0.1, MODEL, cfg.kernel_floor, 0);
        domain.union_half = Some(0.015);
        let mut start = truth.to_vec();
        start[0] = strip([-0.11, -0.1], [-0.11, 0.1]);
        let responses = start
            .iter()
            .map(|s| domain.own_response(s, 0.015))
            .collect();
        let refined = refine(
            &domain,
            Model::solve(&domain, start, responses),
            0.015,
            &cfg,
        );
        let before = (refined.misfit, refined.strips.clone());
        let polished = polish(&domain, refined, 0.015, &cfg);
        let x = |m: &Model| (m.strips[0].a[0] + m.strips[0].b[0]) / 2.0;
        assert!(
            polished.misfit < before.0,
            "{:?} from {:?}",
            polished.strips,
            before.1
        );
        assert!(
            (x(&polished) + 0.15).abs() < 0.011,
            "back at x = {:.3}",
            x(&polished)
        );
    }

    #[test]
    fn strips_meeting_at_a_corner_answer_as_one_sheet() {
        // An L drawn as two strips that overlap at the corner: as one sheet the corner
        // counts once, and the fit of the L's own scan is exact with one amplitude.
        let l = [
            strip([-0.1, -0.1], [0.15, -0.1]),
            strip([-0.1, -0.1], [-0.1, 0.12]),
        ];
        let grid = Grid::zeros(32, 28, -0.32, -0.28, 0.02);
        let mut domain = Domain::new(&grid, 0.1, MODEL, 0.03, 0);
        domain.union_half = Some(0.015);
        let truth = domain.response(&domain.union_cover(&l, 0.015));
        domain.data = truth.iter().map(|v| 800.0 * v).collect();
        domain.energy = domain.data.iter().map(|v| v * v).sum();
        let one = Model::solve(&domain, l.to_vec(), vec![Vec::new(), Vec::new()]);
        assert!(
            one.misfit / domain.energy < 1e-9,
            "{}",
            one.misfit / domain.energy
        );
        assert!((one.strips[0].amplitude - 800.0).abs() < 1e-3);
        assert_eq!(one.strips[0].amplitude, one.strips[1].amplitude);
        // Summed strip by strip, the corner would count twice.
        domain.union_half = None;
        let responses = l
            .iter()
            .map(|s| domain.response(&domain.cover(s, 0.015)))
            .collect();
        let summed = Model::solve(&domain, l.to_vec(), responses);
        assert!(summed.misfit > one.misfit);
    }

    #[test]
    fn the_skeleton_of_an_l_gives_its_two_bars() {
        let mut grid = Grid::zeros(40, 40, 0.0, 0.0, 0.01);
        for j in 0..40 {
            for i in 0..40 {
                let (x, y) = (grid.x_m(i), grid.y_m(j));
                let bar = (0.05..=0.35).contains(&x) && (0.04..=0.07).contains(&y);
                let post = (0.04..=0.07).contains(&x) && (0.04..=0.35).contains(&y);
                let k = grid.index(i, j);
                grid.values[k] = f64::from(u8::from(bar || post));
            }
        }
        let mask: Vec<bool> = grid.values.iter().map(|v| *v > 0.5).collect();
        let found = skeleton_strips(&mask, &grid, 0.012, 0.05);
        assert_eq!(found.len(), 2, "{found:?}");
        let horizontal = found
            .iter()
            .filter(|s| (s.b[1] - s.a[1]).abs() < 0.02 && s.length_m() > 0.2)
            .count();
        let vertical = found
            .iter()
            .filter(|s| (s.b[0] - s.a[0]).abs() < 0.02 && s.length_m() > 0.2)
            .count();
        assert_eq!((horizontal, vertical), (1, 1), "{found:?}");
    }

    #[test]
    fn a_scan_with_no_response_fits_no_strips() {
        let grid = Grid::zeros(20, 20, 0.0, 0.0, 0.02);
        assert!(fit_strips(&grid, 0.1, MODEL, &StripConfig::default(), &[]).is_none());
    }

    #[test]
    fn drawn_strips_cover_their_footprint() {
        let fit = StripFit {
            strips: vec![Strip {
                amplitude: 1.0,
                ..strip([0.05, 0.1], [0.15, 0.1])
            }],
            width_m: 0.03,
            misfit_rel: 0.0,
        };
        let drawn = rasterise(
            &fit,
            &Grid::zeros(20, 20, 0.0, 0.0, 0.01),
            0.25,
            Joints::default(),
        );
        let at = |x: f64, y: f64| drawn.values[drawn.cell_of(x, y).expect("inside")];
        assert!(at(0.10, 0.10) > 0.99 && at(0.06, 0.11) > 0.99);
        assert!(at(0.10, 0.13) < 0.01 && at(0.18, 0.10) < 0.01);
        let covered: f64 = drawn.values.iter().sum::<f64>() * 1e-4;
        // 10 cm x 3 cm with round caps of 1.5 cm radius.
        let area = 0.1 * 0.03 + std::f64::consts::PI * 0.015 * 0.015;
        assert!((covered - area).abs() < 0.15 * area, "{covered} vs {area}");
    }

    #[test]
    fn strips_side_by_side_read_as_doubled_and_an_es_arms_do_not() {
        let fit = |pairs: &[([f64; 2], [f64; 2])]| StripFit {
            strips: pairs.iter().map(|&(a, b)| strip(a, b)).collect(),
            width_m: 0.03,
            misfit_rel: 0.0,
        };
        // One arm drawn twice, 5 cm apart and a few degrees askew.
        let twice = fit(&[([0.0, 0.0], [0.3, 0.0]), ([0.02, 0.05], [0.28, 0.06])]);
        assert!(twice.doubled(0.07, 15.0));
        // An E's arms, 9 cm apart; an L's arms, square to each other.
        let e = fit(&[
            ([0.0, 0.0], [0.3, 0.0]),
            ([0.0, 0.09], [0.2, 0.09]),
            ([0.0, 0.18], [0.3, 0.18]),
        ]);
        assert!(!e.doubled(0.07, 15.0));
        let l = fit(&[([0.0, 0.0], [0.3, 0.0]), ([0.0, 0.0], [0.0, 0.2])]);
        assert!(!l.doubled(0.07, 15.0));
        // A short stub beside an arm, and two strips in line end to end.
        let stub = fit(&[([0.0, 0.0], [0.3, 0.0]), ([0.05, 0.03], [0.12, 0.03])]);
        assert!(!stub.doubled(0.07, 15.0));
        let in_line = fit(&[([0.0, 0.0], [0.2, 0.0]), ([0.25, 0.01], [0.45, 0.01])]);
        assert!(!in_line.doubled(0.07, 15.0));
    }
}
