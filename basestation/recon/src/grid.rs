//! Regular grids and the gridding of scattered coil samples onto them: baseline and drift
//! removal, inverse-distance interpolation limited to where samples exist, border taper.

use serde::Serialize;

use crate::ReconError;
use crate::sample::{Sample, bounds};

/// Largest grid the reconstruction builds (cells).
pub const MAX_GRID_CELLS: usize = 1 << 20;

/// A regular grid of values at cell centres; cell `(i, j)` sits at
/// `(x0_m + i * cell_m, y0_m + j * cell_m)`. `support` marks cells backed by samples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Grid {
    pub nx: usize,
    pub ny: usize,
    pub x0_m: f64,
    pub y0_m: f64,
    pub cell_m: f64,
    pub values: Vec<f64>,
    pub support: Vec<bool>,
}

impl Grid {
    /// A grid of zeros, all cells supported.
    pub fn zeros(nx: usize, ny: usize, x0_m: f64, y0_m: f64, cell_m: f64) -> Self {
        Self {
            nx,
            ny,
            x0_m,
            y0_m,
            cell_m,
            values: vec![0.0; nx * ny],
            support: vec![true; nx * ny],
        }
    }

    pub fn index(&self, i: usize, j: usize) -> usize {
        j * self.nx + i
    }

    pub fn x_m(&self, i: usize) -> f64 {
        self.x0_m + i as f64 * self.cell_m
    }

    pub fn y_m(&self, j: usize) -> f64 {
        self.y0_m + j as f64 * self.cell_m
    }

    /// Index of the cell whose centre is nearest to (x, y); None outside the grid.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<usize> {
        let i = ((x - self.x0_m) / self.cell_m).round();
        let j = ((y - self.y0_m) / self.cell_m).round();
        let inside = i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny;
        inside.then(|| self.index(i as usize, j as usize))
    }

    /// Same geometry, other values.
    pub fn with_values(&self, values: Vec<f64>) -> Self {
        Self {
            values,
            ..self.clone()
        }
    }

    /// The grid refined `factor` times by bilinear interpolation between cell centres
    /// (same corner cell, `(n - 1) factor + 1` cells a side). A fine cell is supported
    /// when the nearest coarse cell is.
    pub fn upsampled(&self, factor: usize) -> Grid {
        if factor <= 1 || self.nx == 0 || self.ny == 0 {
            return self.clone();
        }
        let (nx, ny) = ((self.nx - 1) * factor + 1, (self.ny - 1) * factor + 1);
        let mut out = Grid::zeros(nx, ny, self.x0_m, self.y0_m, self.cell_m / factor as f64);
        let f = factor as f64;
        for j in 0..ny {
            let (cj, fy) = ((j / factor).min(self.ny - 1), (j % factor) as f64 / f);
            let cj1 = (cj + 1).min(self.ny - 1);
            for i in 0..nx {
                let (ci, fx) = ((i / factor).min(self.nx - 1), (i % factor) as f64 / f);
                let ci1 = (ci + 1).min(self.nx - 1);
                let v = |a: usize, b: usize| self.values[self.index(a, b)];
                let top = v(ci, cj) * (1.0 - fx) + v(ci1, cj) * fx;
                let bottom = v(ci, cj1) * (1.0 - fx) + v(ci1, cj1) * fx;
                let k = out.index(i, j);
                out.values[k] = top * (1.0 - fy) + bottom * fy;
                let near = |c: usize, c1: usize, t: f64| if t > 0.5 { c1 } else { c };
                out.support[k] = self.support[self.index(near(ci, ci1, fx), near(cj, cj1, fy))];
            }
        }
        out
    }

    /// The grid coarsened `factor` times: each coarse cell is the mean of the supported
    /// fine cells it covers (unsupported when it covers none).
    pub fn downsampled(&self, factor: usize) -> Grid {
        if factor <= 1 {
            return self.clone();
        }
        let (nx, ny) = (self.nx.div_ceil(factor), self.ny.div_ceil(factor));
        let shift = 0.5 * (factor as f64 - 1.0) * self.cell_m;
        let mut out = Grid::zeros(
            nx,
            ny,
            self.x0_m + shift,
            self.y0_m + shift,
            self.cell_m * factor as f64,
        );
        let mut count = vec![0usize; nx * ny];
        for j in 0..self.ny {
            for i in 0..self.nx {
                let k = self.index(i, j);
                if self.support[k] {
                    let c = (j / factor) * nx + i / factor;
                    out.values[c] += self.values[k];
                    count[c] += 1;
                }
            }
        }
        for ((v, s), n) in out
            .values
            .iter_mut()
            .zip(out.support.iter_mut())
            .zip(&count)
        {
            *s = *n > 0;
            if *n > 0 {
                *v /= *n as f64;
            }
        }
        out
    }

    /// Largest value over supported cells (0 if none).
    pub fn max_supported(&self) -> f64 {
        self.values
            .iter()
            .zip(&self.support)
            .filter(|(_, s)| **s)
            .map(|(v, _)| *v)
            .fold(0.0, f64::max)
    }
}

/// How samples become a grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GriddingConfig {
    /// Cell size (m).
    pub cell_m: f64,
    /// Samples farther than this from a cell do not inform it (m).
    pub support_radius_m: f64,
    /// Samples within this share of the window span from its edge form the baseline set.
    pub border_fraction: f64,
    /// Fit and remove a linear drift of the baseline over sample order (time).
    pub detrend: bool,
    /// Width of the cosine taper at the grid border (cells).
    pub taper_cells: usize,
    /// Detector response lag in samples (VMP3: about 0.08 s at 30 Hz); each sample is
    /// moved back along its coil's track by this many sample steps. 0 disables.
    pub lag_samples: f64,
    /// Undo the lag exactly, as the first-order response it is (time constant
    /// `lag_samples` sample steps), instead of moving each sample back along its track.
    pub lag_inversion: bool,
    /// Baselines come from the samples farther than this from where a first grid shows
    /// the response (m; 0: from the window border only).
    pub quiet_distance_m: f64,
    /// The response spans the cells above this share of the first grid's peak.
    pub quiet_fraction: f64,
}

impl Default for GriddingConfig {
    fn default() -> Self {
        Self {
            cell_m: 0.01,
            support_radius_m: 0.03,
            border_fraction: 0.1,
            detrend: true,
            taper_cells: 4,
            lag_samples: 2.4,
            lag_inversion: true,
            quiet_distance_m: 0.08,
            quiet_fraction: 0.05,
        }
    }
}

/// A gridded scan with what was removed from it and what was learnt about it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Gridded {
    /// Values with baseline and drift removed, tapered at the border, zero outside support.
    pub grid: Grid,
    /// Baseline removed (counts, at the first sample).
    pub baseline: f64,
    /// Drift removed per sample (counts per sample in input order).
    pub drift_per_sample: f64,
    /// Median coil height above ground (m).
    pub median_h_m: f64,
    /// Each cell's mean coil height above ground (m; the grid's geometry and support),
    /// for a kernel that follows the coil.
    pub heights: Grid,
    /// Each cell's mean ground elevation under the coil (m), where every sample gave one.
    pub ground: Option<Grid>,
    /// Robust noise level of the baseline samples (counts).
    pub noise_sigma: f64,
}

/// Grids scattered samples of one coil (validated beforehand with [`crate::validate_samples`]).
pub fn grid_samples(samples: &[Sample], cfg: &GriddingConfig) -> Result<Gridded, ReconError> {
    grid_coils(&[samples], cfg)
}

/// Grids samples of several coils, each in time order: baseline, drift and response lag
/// are removed per coil (their baselines differ), then all samples are interpolated together.
pub fn grid_coils(coils: &[&[Sample]], cfg: &GriddingConfig) -> Result<Gridded, ReconError> {
    grid_coils_with(coils, cfg, &mut GridScratch::default())
}

/// The working buffers of [`grid_coils_with`], kept between scans: a window's samples
/// fill a few megabytes of them, and memory fresh from the system costs a page fault per
/// 4 KiB, as much again as the arithmetic.
#[derive(Debug, Default)]
pub struct GridScratch {
    corrected: Vec<Vec<Sample>>,
    splat: Splat,
    heights: Vec<f64>,
}

/// As [`grid_coils`], reusing `scratch`'s buffers.
pub fn grid_coils_with(
    coils: &[&[Sample]],
    cfg: &GriddingConfig,
    scratch: &mut GridScratch,
) -> Result<Gridded, ReconError> {
    if !(cfg.cell_m.is_finite() && cfg.cell_m > 0.0) {
        return Err(ReconError::BadConfig(format!(
            "cell size {} m is not positive",
            cfg.cell_m
        )));
    }
    if !(cfg.support_radius_m.is_finite() && cfg.support_radius_m > 0.0) {
        return Err(ReconError::BadConfig(format!(
            "support radius {} m is not positive",
            cfg.support_radius_m
        )));
    }
    if coils.iter().all(|c| c.is_empty()) {
        return Err(ReconError::Empty);
    }
    let window = coils_bounds(coils);
    let (x0, x1, y0, y1) = window;
    let cell = cfg.cell_m;
    let nx = ((x1 - x0) / cell).round() as usize + 1;
    let ny = ((y1 - y0) / cell).round() as usize + 1;
    if nx.saturating_mul(ny) > MAX_GRID_CELLS {
        return Err(ReconError::GridTooLarge {
            nx,
            ny,
            max_cells: MAX_GRID_CELLS,
        });
    }
    // The detector's lag undone per coil, then a first baseline per coil from the
    // window border.
    let GridScratch {
        corrected,
        splat,
        heights,
    } = scratch;
    corrected.resize_with(coils.len(), Vec::new);
    corrected.truncate(coils.len());
    for (out, coil) in corrected.iter_mut().zip(coils) {
        undo_lag(coil, cfg, out);
    }
    let corrected = &corrected[..];
    let mut fits: Vec<(f64, f64, f64)> = corrected
        .iter()
        .map(|c| {
            if c.is_empty() {
                (0.0, 0.0, 0.0)
            } else {
                baseline_and_drift(c, window, cfg.border_fraction, cfg.detrend)
            }
        })
        .collect();
    // A coil that reaches the border only near the metal (the middle coil of a scan
    // centred on it) reads the response as its baseline there, too high, so its samples
    // sink below zero and never look like metal. Samples far from where this first grid
    // shows the response know better: every sweep reaches them.
    let mut grid = Grid::zeros(nx, ny, x0, y0, cell);
    splat.prepare(corrected.iter().flatten(), cfg.support_radius_m, &grid);
    if cfg.quiet_distance_m > 0.0 {
        let mut rough = grid.clone();
        splat.apply(cleaned_values(corrected, &fits), &mut rough);
        let quiet = quiet_cells(&rough, cfg.quiet_fraction, cfg.quiet_distance_m);
        for (coil, fit) in corrected.iter().zip(fits.iter_mut()) {
            let points: Vec<(f64, f64)> = coil
                .iter()
                .enumerate()
                .filter(|(_, s)| rough.cell_of(s.x, s.y).is_some_and(|k| quiet[k]))
                .map(|(k, s)| (k as f64, s.value))
                .collect();
            if points.len() >= MIN_QUIET_SAMPLES {
                *fit = line_baseline(&points, coil.len(), cfg.detrend);
            }
        }
    }
    let (baseline, drift) = fits.first().map(|f| (f.0, f.1)).unwrap_or_default();
    let mut sigmas: Vec<f64> = corrected
        .iter()
        .zip(&fits)
        .filter(|(c, _)| !c.is_empty())
        .map(|(_, f)| f.2)
        .collect();
    let mut heights_grid = Grid::zeros(nx, ny, x0, y0, cell);
    splat.apply(corrected.iter().flatten().map(|s| s.h), &mut heights_grid);
    let known = corrected
        .iter()
        .flatten()
        .filter(|s| s.ground.is_some())
        .count();
    let ground = (known > 0
        && known as f64 >= MIN_GROUND_SHARE * corrected.iter().map(Vec::len).sum::<usize>() as f64)
        .then(|| {
            let mut g = Grid::zeros(nx, ny, x0, y0, cell);
            splat.apply_known(corrected.iter().flatten().map(|s| s.ground), &mut g);
            g
        });
    splat.apply(cleaned_values(corrected, &fits), &mut grid);
    taper(&mut grid, cfg.taper_cells);
    heights.clear();
    heights.extend(coils.iter().flat_map(|c| c.iter().map(|s| s.h)));
    let median_h_m = median(heights);
    Ok(Gridded {
        grid,
        baseline,
        drift_per_sample: drift,
        median_h_m,
        heights: heights_grid,
        ground,
        noise_sigma: median(&mut sigmas),
    })
}

/// Bounding box of all coils' sample positions: (min x, max x, min y, max y).
fn coils_bounds(coils: &[&[Sample]]) -> (f64, f64, f64, f64) {
    coils.iter().map(|c| bounds(c)).fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |(a, b, c, d), (e, f, g, h)| (a.min(e), b.max(f), c.min(g), d.max(h)),
    )
}

/// Share of a scan's samples that must know the ground under them for the ground's
/// elevation to be gridded.
const MIN_GROUND_SHARE: f64 = 0.9;

/// Fewest quiet samples that replace a coil's border baseline.
const MIN_QUIET_SAMPLES: usize = 32;

/// The samples of one coil with the detector's first-order lag undone: their values
/// deconvolved in time (or, without `lag_inversion`, their positions moved back along
/// the track). A jump (new sweep, gap in the record) is not motion to undo.
fn undo_lag(coil: &[Sample], cfg: &GriddingConfig, out: &mut Vec<Sample>) {
    let a = (-1.0 / cfg.lag_samples).exp();
    let jump2 = (2.0 * cfg.support_radius_m).powi(2);
    out.clear();
    out.extend_from_slice(coil);
    if cfg.lag_samples <= 0.0 {
        return;
    }
    for k in 1..coil.len() {
        let (s, prev) = (coil[k], coil[k - 1]);
        let (dx, dy) = (s.x - prev.x, s.y - prev.y);
        if dx * dx + dy * dy >= jump2 {
            continue;
        }
        if cfg.lag_inversion {
            out[k].value = (s.value - a * prev.value) / (1.0 - a);
        } else {
            out[k].x -= cfg.lag_samples * dx;
            out[k].y -= cfg.lag_samples * dy;
        }
    }
}

/// All coils' sample values, coil after coil, with each coil's (baseline at sample 0,
/// drift per sample) removed.
fn cleaned_values<'a>(
    coils: &'a [Vec<Sample>],
    fits: &'a [(f64, f64, f64)],
) -> impl Iterator<Item = f64> + 'a {
    coils.iter().zip(fits).flat_map(|(coil, (b, d, _))| {
        coil.iter()
            .enumerate()
            .map(move |(k, s)| s.value - b - d * k as f64)
    })
}

/// Cells farther than `distance_m` from every cell above `fraction` of the grid's largest
/// supported value: where the response does not reach. All false without a response.
fn quiet_cells(grid: &Grid, fraction: f64, distance_m: f64) -> Vec<bool> {
    let peak = grid.max_supported();
    let n = grid.values.len();
    if peak.is_nan() || peak <= 0.0 {
        return vec![false; n];
    }
    let r = (distance_m / grid.cell_m).ceil() as isize;
    let reach2 = (distance_m / grid.cell_m).powi(2);
    let mut quiet = grid.support.clone();
    for j in 0..grid.ny {
        for i in 0..grid.nx {
            let k = grid.index(i, j);
            if !(grid.support[k] && grid.values[k] > fraction * peak) {
                continue;
            }
            for dj in -r..=r {
                for di in -r..=r {
                    let (ii, jj) = (i as isize + di, j as isize + dj);
                    if ii < 0 || jj < 0 || ii >= grid.nx as isize || jj >= grid.ny as isize {
                        continue;
                    }
                    if (di * di + dj * dj) as f64 <= reach2 {
                        quiet[grid.index(ii as usize, jj as usize)] = false;
                    }
                }
            }
        }
    }
    quiet
}

/// Robust baseline from the samples near the window border: a least-squares line over
/// sample order through the border samples (when `detrend`), then their median residual.
/// Share of the record (in sample order) the baseline samples must span to fit a drift.
const MIN_DRIFT_SPAN: f64 = 0.5;

/// Returns (baseline at sample 0, drift per sample, robust sigma of the border residuals).
fn baseline_and_drift(
    samples: &[Sample],
    window: (f64, f64, f64, f64),
    border_fraction: f64,
    detrend: bool,
) -> (f64, f64, f64) {
    let (x0, x1, y0, y1) = window;
    let bx = (x1 - x0) * border_fraction;
    let by = (y1 - y0) * border_fraction;
    let mut border: Vec<(f64, f64)> = samples
        .iter()
        .enumerate()
        .filter(|(_, s)| s.x < x0 + bx || s.x > x1 - bx || s.y < y0 + by || s.y > y1 - by)
        .map(|(k, s)| (k as f64, s.value))
        .collect();
    if border.len() < 8 {
        border = samples
            .iter()
            .enumerate()
            .map(|(k, s)| (k as f64, s.value))
            .collect();
    }
    // Metal near the border lifts some values: keep the lower 80 % for the fit.
    let mut vals: Vec<f64> = border.iter().map(|b| b.1).collect();
    let cut = percentile(&mut vals, 0.8);
    let low: Vec<(f64, f64)> = border.iter().copied().filter(|b| b.1 <= cut).collect();
    line_baseline(&low, samples.len(), detrend)
}

/// Baseline at sample 0, drift per sample and robust sigma of (sample index, value)
/// points of a record of `n` samples: a least-squares line over sample order (when
/// `detrend`) and the median residual.
fn line_baseline(points: &[(f64, f64)], n: usize, detrend: bool) -> (f64, f64, f64) {
    // A drift line needs points from much of the record: a coil that reaches the border
    // only in a short stretch (the middle coil of a wide window) would extrapolate its
    // slope over the whole record.
    let span = match (points.first(), points.last()) {
        (Some(a), Some(b)) if n > 1 => (b.0 - a.0) / (n - 1) as f64,
        _ => 0.0,
    };
    let drift = if detrend && span >= MIN_DRIFT_SPAN {
        slope(points)
    } else {
        0.0
    };
    let mut resid: Vec<f64> = points.iter().map(|(t, v)| v - drift * t).collect();
    let base = median(&mut resid);
    let mut dev: Vec<f64> = resid.iter().map(|r| (r - base).abs()).collect();
    let sigma = 1.4826 * median(&mut dev);
    (base, drift, sigma)
}

fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    if n < 2.0 {
        return 0.0;
    }
    let mt = points.iter().map(|p| p.0).sum::<f64>() / n;
    let mv = points.iter().map(|p| p.1).sum::<f64>() / n;
    let (num, den) = points.iter().fold((0.0, 0.0), |(a, b), (t, v)| {
        (a + (t - mt) * (v - mv), b + (t - mt) * (t - mt))
    });
    if den > 0.0 { num / den } else { 0.0 }
}

/// Median of `v` (reorders it); 0 for an empty slice.
pub fn median(v: &mut [f64]) -> f64 {
    percentile(v, 0.5)
}

/// The `q`-quantile (0..=1) of `v` by selection (reorders it); 0 for an empty slice.
pub fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    let (_, m, _) = v.select_nth_unstable_by(k, f64::total_cmp);
    *m
}

/// Modified Shepard interpolation weights of scattered samples onto one grid: weight
/// ((R - d) / (R d))^2 within radius R. Each sample is splatted onto the cells within R of
/// it (a few per sample), so the cost follows the sample count. Worked out once per scan,
/// they serve both the first grid (which finds where the response is) and the final one:
/// only the values differ.
#[derive(Debug, Default)]
struct Splat {
    /// Per sample, its run of (cell, weight) pairs: `starts[k]..starts[k + 1]`.
    starts: Vec<usize>,
    /// Weights in single precision: a weight needs no more, and the square root and
    /// division that make it are most of the gridding's time.
    pairs: Vec<(u32, f32)>,
    /// Sum of the weights per cell (0: no sample within R, unsupported).
    wsum: Vec<f64>,
    vsum: Vec<f64>,
}

impl Splat {
    /// The weights of `samples` on `grid`'s cells (its geometry; values untouched).
    fn prepare<'a>(&mut self, samples: impl Iterator<Item = &'a Sample>, radius: f64, grid: &Grid) {
        let (nx, ny, cell) = (grid.nx, grid.ny, grid.cell_m);
        self.starts.clear();
        self.pairs.clear();
        self.wsum.clear();
        self.wsum.resize(nx * ny, 0.0);
        self.starts.push(0);
        let r2 = radius * radius;
        let eps = (0.1 * cell).powi(2) as f32;
        let inv_r = (1.0 / radius) as f32;
        let inv_cell = 1.0 / cell;
        // Cell index range [lo, hi] whose centres lie within `radius` of coordinate `u`
        // (with casts: the float rounding functions are library calls on this target).
        let span = |u: f64, n: usize| -> Option<(usize, usize)> {
            let a = (u - radius) * inv_cell;
            let b = (u + radius) * inv_cell;
            if !(b >= 0.0 && a <= (n - 1) as f64) {
                return None;
            }
            let lo = if a <= 0.0 {
                0
            } else {
                let t = a as usize;
                if (t as f64) < a { t + 1 } else { t }
            };
            let hi = (b as usize).min(n - 1);
            (lo <= hi).then_some((lo, hi))
        };
        for s in samples {
            let (u, w) = (s.x - grid.x0_m, s.y - grid.y0_m);
            if let (Some((i0, i1)), Some((j0, j1))) = (span(u, nx), span(w, ny)) {
                for j in j0..=j1 {
                    let dy = j as f64 * cell - w;
                    let row = j * nx;
                    for i in i0..=i1 {
                        let dx = i as f64 * cell - u;
                        let d2 = dx * dx + dy * dy;
                        if d2 < r2 {
                            let d2 = d2 as f32;
                            let q = 1.0 - d2.sqrt() * inv_r;
                            let weight = q * q / (d2 + eps);
                            self.wsum[row + i] += f64::from(weight);
                            self.pairs.push(((row + i) as u32, weight));
                        }
                    }
                }
            }
            self.starts.push(self.pairs.len());
        }
    }

    /// The weighted mean of `values` (one per prepared sample, in order) in each cell of
    /// `grid`; cells no sample reaches are marked unsupported.
    fn apply(&mut self, values: impl Iterator<Item = f64>, grid: &mut Grid) {
        self.vsum.clear();
        self.vsum.resize(self.wsum.len(), 0.0);
        for (k, v) in values.enumerate().take(self.starts.len().saturating_sub(1)) {
            let run = self.starts[k]..self.starts[k + 1];
            for (c, w) in &self.pairs[run] {
                self.vsum[*c as usize] += f64::from(*w) * v;
            }
        }
        for (k, (ws, vs)) in self.wsum.iter().zip(&self.vsum).enumerate() {
            if *ws > 0.0 {
                grid.values[k] = vs / ws;
            } else {
                grid.support[k] = false;
            }
        }
    }
}

impl Splat {
    /// As [`Splat::apply`] for values some samples lack (None): a cell's mean is over the
    /// samples that have one; cells none of those reach are marked unsupported.
    fn apply_known(&mut self, values: impl Iterator<Item = Option<f64>>, grid: &mut Grid) {
        self.vsum.clear();
        self.vsum.resize(self.wsum.len(), 0.0);
        let mut wsum = vec![0.0f64; self.wsum.len()];
        for (k, v) in values.enumerate().take(self.starts.len().saturating_sub(1)) {
            let Some(v) = v else { continue };
            let run = self.starts[k]..self.starts[k + 1];
            for (c, w) in &self.pairs[run] {
                self.vsum[*c as usize] += f64::from(*w) * v;
                wsum[*c as usize] += f64::from(*w);
            }
        }
        for (k, (ws, vs)) in wsum.iter().zip(&self.vsum).enumerate() {
            if *ws > 0.0 {
                grid.values[k] = vs / ws;
            } else {
                grid.support[k] = false;
            }
        }
    }
}

/// Interpolates samples onto `grid` by [`Splat`] (a single use of its weights).
#[cfg(test)]
fn interpolate(samples: &[Sample], values: &[f64], radius: f64, grid: &mut Grid) {
    let mut splat = Splat::default();
    splat.prepare(samples.iter(), radius, grid);
    splat.apply(values.iter().copied(), grid);
}

/// Cosine (Tukey) taper over `cells` at each grid border, so the FFT sees no step at the edges.
fn taper(grid: &mut Grid, cells: usize) {
    if cells == 0 {
        return;
    }
    let ramp = |k: usize, n: usize| {
        let d = k.min(n - 1 - k);
        if d >= cells {
            1.0
        } else {
            0.5 - 0.5 * (std::f64::consts::PI * (d as f64 + 0.5) / cells as f64).cos()
        }
    };
    for j in 0..grid.ny {
        let wy = ramp(j, grid.ny);
        for i in 0..grid.nx {
            let idx = grid.index(i, j);
            grid.values[idx] *= wy * ramp(i, grid.nx);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn plane(n: usize, f: impl Fn(f64, f64, usize) -> f64) -> Vec<Sample> {
        let mut out = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (i as f64 * 0.01, j as f64 * 0.01);
                out.push(Sample {
                    x,
                    y,
                    h: 0.1,
                    value: f(x, y, out.len()),
                    ground: None,
                });
            }
        }
        out
    }

    /// Samples every 1 cm over [x0, x1] x [y0, y1], rows along x (the sweep direction).
    fn raster(x: (f64, f64), y: (f64, f64), f: impl Fn(f64, f64) -> f64) -> Vec<Sample> {
        let mut out = Vec::new();
        let (nx, ny) = (
            ((x.1 - x.0) / 0.01).round() as usize,
            ((y.1 - y.0) / 0.01).round() as usize,
        );
        for j in 0..=ny {
            for i in 0..=nx {
                let (px, py) = (x.0 + i as f64 * 0.01, y.0 + j as f64 * 0.01);
                out.push(Sample {
                    x: px,
                    y: py,
                    h: 0.1,
                    value: f(px, py),
                    ground: None,
                });
            }
        }
        out
    }

    #[test]
    fn a_coil_that_meets_the_border_only_over_metal_keeps_its_own_baseline() {
        // Coil 0 covers the window; coil 1 (another baseline) only a band that reaches the
        // window's +x border right over the metal, as the middle coil of a shape scan does.
        let metal = |x: f64, y: f64| {
            if x > 0.31 && (y - 0.2).abs() < 0.04 {
                500.0
            } else {
                0.0
            }
        };
        let outer = raster((0.0, 0.4), (0.0, 0.4), |x, y| -98_000.0 + metal(x, y));
        let middle = raster((0.12, 0.4), (0.15, 0.25), |x, y| -96_000.0 + metal(x, y));
        let cfg = GriddingConfig {
            lag_samples: 0.0,
            ..GriddingConfig::default()
        };
        let g = grid_coils(&[&outer, &middle], &cfg).expect("grids");
        let at = |x: f64, y: f64| g.grid.values[g.grid.cell_of(x, y).expect("inside")];
        assert!(
            at(0.18, 0.2).abs() < 20.0,
            "off the metal: {}",
            at(0.18, 0.2)
        );
        assert!(
            (at(0.36, 0.2) - 500.0).abs() < 25.0,
            "on it: {}",
            at(0.36, 0.2)
        );
        // From the border alone the middle coil would take the metal for its baseline.
        let border_only = GriddingConfig {
            quiet_distance_m: 0.0,
            ..cfg
        };
        let b = grid_coils(&[&outer, &middle], &border_only).expect("grids");
        let v = b.grid.values[b.grid.cell_of(0.18, 0.2).expect("inside")];
        assert!(v < -200.0, "border baseline off the metal: {v}");
    }

    #[test]
    fn the_detectors_lag_is_undone_in_time() {
        // A 1000-count step at x = 0.2 read through the first-order lag (2.4 samples)
        // while sweeping along x: the gridded edge is sharp again.
        let a = (-1.0f64 / 2.4).exp();
        let mut s = raster((0.0, 0.4), (0.0, 0.1), |_, _| 0.0);
        let mut state = 0.0;
        for p in s.iter_mut() {
            if p.x < 1e-9 {
                state = 0.0;
            }
            let truth = if p.x >= 0.2 - 1e-9 { 1000.0 } else { 0.0 };
            state = a * state + (1.0 - a) * truth;
            p.value = -98_000.0 + state;
        }
        let cfg = GriddingConfig {
            support_radius_m: 0.006,
            detrend: false,
            taper_cells: 0,
            quiet_distance_m: 0.0,
            ..GriddingConfig::default()
        };
        let g = grid_samples(&s, &cfg).expect("grids");
        let at = |x: f64| g.grid.values[g.grid.cell_of(x, 0.05).expect("inside")];
        assert!((at(0.2) - 1000.0).abs() < 1.0, "at the edge: {}", at(0.2));
        assert!(at(0.19).abs() < 1.0, "before it: {}", at(0.19));
        let shifted = grid_samples(
            &s,
            &GriddingConfig {
                lag_inversion: false,
                ..cfg
            },
        )
        .expect("grids");
        let v = shifted.grid.values[shifted.grid.cell_of(0.2, 0.05).expect("inside")];
        assert!(v < 900.0, "moving samples back leaves the edge soft: {v}");
    }

    #[test]
    fn removes_baseline_and_drift() {
        let s = plane(40, |x, y, k| {
            let bump = if (x - 0.2).abs() < 0.03 && (y - 0.2).abs() < 0.03 {
                500.0
            } else {
                0.0
            };
            -98000.0 + 0.5 * k as f64 + bump
        });
        let cfg = GriddingConfig {
            lag_samples: 0.0,
            ..GriddingConfig::default()
        };
        let g = grid_samples(&s, &cfg).expect("grids");
        assert!(
            (g.baseline + 98000.0).abs() < 1.0,
            "baseline {}",
            g.baseline
        );
        assert!(
            (g.drift_per_sample - 0.5).abs() < 1e-3,
            "drift {}",
            g.drift_per_sample
        );
        let centre = g.grid.values[g.grid.index(20, 20)];
        assert!((centre - 500.0).abs() < 5.0, "centre {centre}");
        assert!(g.grid.values[g.grid.index(8, 30)].abs() < 1.0);
    }

    #[test]
    fn no_drift_from_a_short_stretch_of_border_samples() {
        // The coil meets the border only in its first 50 samples, which happen to rise;
        // a line through them would be extrapolated over the 1000-sample record.
        let s: Vec<Sample> = (0..1000)
            .map(|k| {
                let (x, value) = if k < 50 {
                    (0.05, -98000.0 + 5.0 * k as f64)
                } else {
                    (0.5, -98000.0)
                };
                Sample {
                    x,
                    y: 0.2 + (k % 60) as f64 * 0.01,
                    h: 0.1,
                    value,
                    ground: None,
                }
            })
            .collect();
        let (base, drift, _) = baseline_and_drift(&s, (0.0, 1.0, 0.0, 1.0), 0.1, true);
        assert_eq!(drift, 0.0);
        assert!((base + 98000.0).abs() < 200.0, "baseline {base}");
    }

    #[test]
    fn marks_gaps_unsupported() {
        let s: Vec<Sample> = plane(40, |_, _, _| 1.0)
            .into_iter()
            .filter(|s| s.x < 0.1 || s.x > 0.3)
            .collect();
        let g = grid_samples(&s, &GriddingConfig::default()).expect("grids");
        assert!(!g.grid.support[g.grid.index(20, 20)]);
        assert!(g.grid.support[g.grid.index(5, 20)]);
    }

    #[test]
    fn rejects_huge_grid() {
        let s = vec![
            Sample {
                x: 0.0,
                y: 0.0,
                h: 0.1,
                value: 0.0,
                ground: None,
            },
            Sample {
                x: 15.0,
                y: 15.0,
                h: 0.1,
                value: 0.0,
                ground: None,
            },
        ];
        assert!(matches!(
            grid_samples(&s, &GriddingConfig::default()),
            Err(ReconError::GridTooLarge { .. })
        ));
    }

    proptest! {
        #[test]
        fn interpolation_stays_within_sample_range(vals in proptest::collection::vec(-1e4f64..1e4, 64)) {
            let samples: Vec<Sample> = vals.iter().enumerate().map(|(k, v)| Sample {
                x: (k % 8) as f64 * 0.02, y: (k / 8) as f64 * 0.02, h: 0.1, value: *v, ground: None }).collect();
            let mut grid = Grid::zeros(15, 15, 0.0, 0.0, 0.01);
            let values: Vec<f64> = samples.iter().map(|s| s.value).collect();
            interpolate(&samples, &values, 0.03, &mut grid);
            let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            for v in &grid.values {
                prop_assert!(*v >= lo - 1e-9 && *v <= hi + 1e-9);
            }
        }

        #[test]
        fn percentile_is_an_element(mut v in proptest::collection::vec(-1e6f64..1e6, 1..50), q in 0.0f64..1.0) {
            let copy = v.clone();
            let p = percentile(&mut v, q);
            prop_assert!(copy.contains(&p));
        }
    }
}
