//! Strip primitives: a scan explained as one metal sheet drawn as a few straight strips
//! of one width (their union, one amplitude), found one at a time (the strip that explains
//! most of what is left) or started from a free estimate's skeleton, their ends then moved
//! until the fit stops improving. Where the free estimate blurs two close bars into one
//! body, uniform strips cannot: each strip answers alike along its length, so the response
//! between the outer bars of an E is only explained by a bar there. Opt-in
//! (`ReconConfig::strips`): it costs seconds per scan; `docs/reconstruction.md` has its
//! figures.

use serde::Serialize;

use crate::deconv::kernel_reach_m;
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

/// Distance from `p` to the segment `a`-`b`.
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

/// Share of each cell of a grid (`nx` x `ny` cells of `cell` m from `origin`) the strip
/// covers, by `sub` x `sub` points per cell: (cell index, share) for the cells it touches.
fn coverage(
    (nx, ny): (usize, usize),
    origin: [f64; 2],
    cell: f64,
    a: [f64; 2],
    b: [f64; 2],
    half_width: f64,
    sub: usize,
) -> Vec<(usize, f64)> {
    let lo = |u: f64, o: f64| (((u - half_width - o) / cell).floor() - 1.0).max(0.0) as usize;
    let hi = |u: f64, o: f64, n: usize| {
        ((((u + half_width - o) / cell).ceil() + 1.0).max(0.0) as usize).min(n.saturating_sub(1))
    };
    let (i0, i1) = (
        lo(a[0].min(b[0]), origin[0]),
        hi(a[0].max(b[0]), origin[0], nx),
    );
    let (j0, j1) = (
        lo(a[1].min(b[1]), origin[1]),
        hi(a[1].max(b[1]), origin[1], ny),
    );
    let mut out = Vec::new();
    let per = 1.0 / (sub * sub) as f64;
    for j in j0..=j1.min(ny.saturating_sub(1)) {
        for i in i0..=i1.min(nx.saturating_sub(1)) {
            let (cx, cy) = (origin[0] + i as f64 * cell, origin[1] + j as f64 * cell);
            let mut n = 0usize;
            for sj in 0..sub {
                for si in 0..sub {
                    let p = [
                        cx + ((si as f64 + 0.5) / sub as f64 - 0.5) * cell,
                        cy + ((sj as f64 + 0.5) / sub as f64 - 0.5) * cell,
                    ];
                    n += usize::from(segment_distance(p, a, b) <= half_width);
                }
            }
            if n > 0 {
                out.push((j * nx + i, n as f64 * per));
            }
        }
    }
    out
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
    /// Baseline terms fitted with the strips (on trusted cells): a constant, then x and y.
    baseline: Vec<Vec<f64>>,
    /// Half width of the strips when they answer as one sheet (their union).
    union_half: Option<f64>,
}

impl Domain {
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
        }
    }

    /// The strip's coverage of the domain's cells.
    fn cover(&self, s: &Strip, half_width: f64) -> Vec<(usize, f64)> {
        coverage(
            (self.w, self.h),
            self.origin,
            self.cell,
            s.a,
            s.b,
            half_width,
            4,
        )
    }

    /// The share of each cell the strips cover together (a cell covered twice is
    /// covered once).
    fn union_cover(&self, strips: &[Strip], half_width: f64) -> Vec<(usize, f64)> {
        let mut share = vec![0.0f64; self.w * self.h];
        for s in strips {
            for (k, v) in self.cover(s, half_width) {
                share[k] = (share[k] + v).min(1.0);
            }
        }
        share
            .iter()
            .enumerate()
            .filter(|(_, v)| **v > 0.0)
            .map(|(k, v)| (k, *v))
            .collect()
    }

    /// The response of a unit strip with this coverage, on trusted cells.
    fn response(&self, cover: &[(usize, f64)]) -> Vec<f64> {
        let side = 2 * self.reach + 1;
        let r = self.reach as isize;
        let mut out = vec![0.0; self.w * self.h];
        for &(c, share) in cover {
            let (ci, cj) = ((c % self.w) as isize, (c / self.w) as isize);
            for dj in -r..=r {
                let j = cj + dj;
                if j < 0 || j >= self.h as isize {
                    continue;
                }
                let row = (dj + r) as usize * side;
                for di in -r..=r {
                    let i = ci + di;
                    if i < 0 || i >= self.w as isize {
                        continue;
                    }
                    out[j as usize * self.w + i as usize] +=
                        share * self.kernel[row + (di + r) as usize];
                }
            }
        }
        for (v, t) in out.iter_mut().zip(&self.trusted) {
            *v *= t;
        }
        out
    }

    /// K^T of a domain image, on the domain.
    fn back_project(&self, image: &[f64], region: (usize, usize, usize, usize)) -> Vec<f64> {
        let (i0, i1, j0, j1) = region;
        let side = 2 * self.reach + 1;
        let r = self.reach as isize;
        let mut out = vec![0.0; self.w * self.h];
        for j in j0..j1 {
            for i in i0..i1 {
                let mut acc = 0.0;
                for dj in -r..=r {
                    let jj = j as isize + dj;
                    if jj < 0 || jj >= self.h as isize {
                        continue;
                    }
                    let row = (dj + r) as usize * side;
                    for di in -r..=r {
                        let ii = i as isize + di;
                        if ii < 0 || ii >= self.w as isize {
                            continue;
                        }
                        acc += image[jj as usize * self.w + ii as usize]
                            * self.kernel[row + (di + r) as usize];
                    }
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
    let mut domain = Domain::new(grid, z_m, model, cfg.kernel_floor, cfg.baseline_terms);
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
    let mut norms = vec![vec![0.0; cfg.lengths_m.len()]; angles.len()];
    for (ai, &th) in angles.iter().enumerate() {
        for (li, &len) in cfg.lengths_m.iter().enumerate() {
            let (ux, uy) = (th.cos() * len / 2.0, th.sin() * len / 2.0);
            let s = Strip {
                a: [mid[0] - ux, mid[1] - uy],
                b: [mid[0] + ux, mid[1] + uy],
                amplitude: 1.0,
            };
            let resp = domain.response(&domain.cover(&s, half));
            norms[ai][li] = dot(&resp, &resp);
        }
    }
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
    let candidates = |model_now: &Model, k: usize| -> Vec<(f64, Strip)> {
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
                let mut y = y_lo;
                while y <= y_hi {
                    let mut x = x_lo;
                    while x <= x_hi {
                        let corr: f64 = offsets
                            .iter()
                            .map(|o| domain.sample(&q, x + o[0], y + o[1]))
                            .sum::<f64>()
                            * point_area
                            / cell_area;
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
    let grow = |mut model_now: Model| -> Model {
        while model_now.strips.len() < cfg.max_strips {
            let Some(&(_, strip)) = candidates(&model_now, 1).first() else {
                break;
            };
            let mut strips = model_now.strips.clone();
            let mut responses = model_now.responses.clone();
            responses.push(domain.response(&domain.cover(&strip, half)));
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
    let mut model_now: Option<Model> = None;
    for (_, first) in candidates(&empty, cfg.starts.max(1)) {
        let resp = domain.response(&domain.cover(&first, half));
        let start = refine(
            &domain,
            Model::solve(&domain, vec![first], vec![resp]),
            half,
            cfg,
        );
        if (empty.misfit - start.misfit) / domain.energy < cfg.min_gain {
            continue;
        }
        let m = grow(drop_empty(start));
        let score = |m: &Model| m.misfit + penalty * m.strips.len() as f64;
        if model_now.as_ref().is_none_or(|b| score(&m) < score(b)) {
            model_now = Some(m);
        }
    }
    if !seeds.is_empty() {
        let responses = seeds
            .iter()
            .map(|s| domain.response(&domain.cover(s, half)))
            .collect();
        let start = refine(
            &domain,
            Model::solve(&domain, seeds.to_vec(), responses),
            half,
            cfg,
        );
        let m = grow(drop_empty(start));
        let score = |m: &Model| m.misfit + penalty * m.strips.len() as f64;
        if model_now.as_ref().is_none_or(|b| score(&m) < score(b)) {
            model_now = Some(m);
        }
    }
    let model_now = model_now.unwrap_or(empty);
    Some(StripFit {
        strips: model_now.strips,
        width_m: cfg.width_m,
        misfit_rel: model_now.misfit / domain.energy,
    })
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
                responses[i] = domain.response(&domain.cover(&strips[i], half));
                let other = shifted(-1.0);
                responses.push(domain.response(&domain.cover(&other, half)));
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

/// Moves each strip's ends by the configured steps while that lowers the misfit.
fn refine(domain: &Domain, mut m: Model, half: f64, cfg: &StripConfig) -> Model {
    for &step in &cfg.refine_steps_m {
        for _round in 0..20 {
            let mut improved = false;
            for i in 0..m.strips.len() {
                for s in moved(&m.strips[i], step) {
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
fn moved(s: &Strip, step: f64) -> Vec<Strip> {
    let mut out = Vec::with_capacity(12);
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

/// Where the ray from `p` along `u` first meets the segment `a`-`b` within `reach` (the
/// distance along the ray), if it does.
fn ray_hit(p: [f64; 2], u: [f64; 2], a: [f64; 2], b: [f64; 2], reach: f64) -> Option<f64> {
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

/// Strip ends that stop short of another strip by at most `gap` (m, along the strip)
/// are carried on to its centre line: at 10 cm above a corner the fit cannot tell a
/// touching corner from a gap of a centimetre or two.
fn joined(strips: &[Strip], gap: f64) -> Vec<Strip> {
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
                .filter_map(|(_, o)| ray_hit(p, dir, o.a, o.b, gap))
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

/// The strips drawn on `like`'s cells (share of each cell covered by any strip whose
/// amplitude reaches `min_share` of the largest), same geometry as `like`.
/// Ends that stop at most `join_gap_m` short of another strip are first carried on to it.
pub fn rasterise(fit: &StripFit, like: &Grid, min_share: f64, join_gap_m: f64) -> Grid {
    let mut out = like.with_values(vec![0.0; like.nx * like.ny]);
    let top = fit.strips.iter().map(|s| s.amplitude).fold(0.0, f64::max);
    for s in &joined(&fit.strips, join_gap_m) {
        if s.amplitude < min_share * top || top <= 0.0 {
            continue;
        }
        for (k, share) in coverage(
            (like.nx, like.ny),
            [like.x0_m, like.y0_m],
            like.cell_m,
            s.a,
            s.b,
            fit.width_m / 2.0,
            4,
        ) {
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
            rasterise(fit, &like, 0.25, 0.0),
            rasterise(&t, &like, 0.25, 0.0),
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
        let out = joined(&[spine, short, far], 0.06);
        assert!((out[1].a[0] - 0.0).abs() < 1e-9 && (out[1].a[1] - 0.1).abs() < 1e-9);
        assert_eq!(out[1].b, short.b);
        assert_eq!(out[2], far, "12 cm short: left as it is");
        assert_eq!(out[0], spine, "its ends point past the others");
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
        let drawn = rasterise(&fit, &Grid::zeros(20, 20, 0.0, 0.0, 0.01), 0.25, 0.0);
        let at = |x: f64, y: f64| drawn.values[drawn.cell_of(x, y).expect("inside")];
        assert!(at(0.10, 0.10) > 0.99 && at(0.06, 0.11) > 0.99);
        assert!(at(0.10, 0.13) < 0.01 && at(0.18, 0.10) < 0.01);
        let covered: f64 = drawn.values.iter().sum::<f64>() * 1e-4;
        // 10 cm x 3 cm with round caps of 1.5 cm radius.
        let area = 0.1 * 0.03 + std::f64::consts::PI * 0.015 * 0.015;
        assert!((covered - area).abs() < 0.15 * area, "{covered} vs {area}");
    }
}
