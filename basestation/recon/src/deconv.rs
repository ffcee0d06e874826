//! Deconvolution of a gridded scan by the coil kernel: the paper's Wiener filter and a
//! non-negative sparse (FISTA) solver, both on zero-padded FFTs whose plans and kernel
//! spectra are cached in a [`Deconvolver`] that lives as long as the caller wants.
//!
//! The sparse solver works only on the part of the window that holds a response (the
//! *active box*) plus the kernel's reach around it, so its FFTs stay small whatever the
//! window; with the metal confined to the box and the data domain as large as the FFT,
//! the normal operator K^T K is one multiplication by |H|^2, two FFTs per iteration.

use std::collections::HashMap;
use std::sync::Arc;

use realfft::RealFftPlanner;
use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

use crate::fft::{Fft2, RealFft2};
use crate::grid::Grid;
use crate::kernel::KernelModel;

type C = Complex<f64>;
type C32 = Complex<f32>;

/// The paper's coil kernel h(x, y, z) = 1 / (x^2 + y^2 + z^2)^3 (unnormalised).
pub fn coil_kernel(dx_m: f64, dy_m: f64, z_m: f64) -> f64 {
    crate::kernel::dipole_kernel(dx_m, dy_m, z_m)
}

/// Smallest size >= n whose only prime factors are 2, 3 and 5 (fast FFT lengths).
pub fn fast_len(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut k = m;
        for p in [2, 3, 5] {
            while k % p == 0 {
                k /= p;
            }
        }
        if k == 1 {
            return m;
        }
        m += 1;
    }
}

/// Padding (cells) needed so the kernel's tail does not wrap around: about 3 z.
pub fn kernel_margin(cell_m: f64, z_m: f64) -> usize {
    ((3.0 * z_m) / cell_m).ceil() as usize
}

#[derive(Clone, Copy, PartialEq, Eq, Hash)]
struct KernelKey {
    w: usize,
    h: usize,
    cell_bits: u64,
    z_bits: u64,
    model_bits: u64,
    /// Truncation half-width in cells (usize::MAX: none).
    reach: usize,
}

/// Settings of the non-negative sparse solver.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SparseConfig {
    /// L1 weight as a share of the largest back-projected data value.
    pub lambda_rel: f64,
    /// FISTA iterations.
    pub iterations: usize,
    /// Cells above this share of the largest response span the active box.
    pub active_fraction: f64,
    /// The active box grows by this much on each side (m).
    pub active_margin_m: f64,
    /// The kernel is cut where it falls below this share of its peak.
    pub kernel_floor: f64,
    /// Measure the fit only where the grid's cells are backed by samples: a gap in the
    /// coverage says nothing. False: unsupported cells count as no response.
    pub trust_support: bool,
    /// Measure the fit only inside the scan window. False (the default): the ground around
    /// the window counts as no response, which the robot's window around an alarm, with
    /// its margin, makes true, and which keeps the metal from spreading to the border.
    pub trust_window: bool,
    /// Fit a constant offset of the data with the metal (a baseline taken where the
    /// target's wide skirt still reaches is too high by that much).
    pub fit_offset: bool,
    /// Upper bound of the estimate as a multiple of the largest back-projected data value
    /// (0: none). A uniform sheet answers the same per unit area everywhere: bounded, the
    /// metal spreads into a plateau at the bound instead of collapsing into spikes.
    pub upper_rel: f64,
    /// Give up early: after this many iterations, stop if the relative misfit is still
    /// above this (the fit is returned as it stands, its misfit measured then). A caller
    /// that rejects any fit above a misfit learns it sooner; None runs every iteration.
    pub give_up: Option<(usize, f64)>,
}

impl Default for SparseConfig {
    fn default() -> Self {
        Self {
            lambda_rel: 0.05,
            iterations: 120,
            active_fraction: 0.1,
            active_margin_m: 0.04,
            kernel_floor: 0.03,
            trust_support: true,
            trust_window: false,
            fit_offset: false,
            upper_rel: 0.0,
            give_up: None,
        }
    }
}

/// Result of the sparse solver: the estimate on the active box and how well it explains
/// the data.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseFit {
    /// Metal estimate on the active box (cell size of the input grid).
    pub estimate: Grid,
    /// Sum of squared residuals over the data domain, relative to the data's own energy.
    pub misfit_rel: f64,
}

/// Distance (m) at which the kernel at depth `z_m` falls below `floor` of its peak.
pub fn kernel_reach_m(model: KernelModel, z_m: f64, floor: f64) -> f64 {
    let peak = model.value(0.0, 0.0, z_m);
    let step = 0.002;
    let mut r = step;
    while r < 20.0 * z_m.max(0.01) && model.value(r, 0.0, z_m) >= floor * peak {
        r += step;
    }
    r
}

/// Cell ranges `[i0, i1) x [j0, j1)` of the active box: the cells above `fraction` of the
/// largest supported value, grown by `margin` cells, inside the grid. None without signal.
fn active_box(grid: &Grid, fraction: f64, margin: usize) -> Option<(usize, usize, usize, usize)> {
    let peak = grid.max_supported();
    if peak.is_nan() || peak <= 0.0 {
        return None;
    }
    let cut = fraction * peak;
    let (mut i0, mut i1, mut j0, mut j1) = (usize::MAX, 0, usize::MAX, 0);
    for j in 0..grid.ny {
        for i in 0..grid.nx {
            let k = grid.index(i, j);
            if grid.support[k] && grid.values[k] > cut {
                (i0, i1, j0, j1) = (i0.min(i), i1.max(i), j0.min(j), j1.max(j));
            }
        }
    }
    if i0 == usize::MAX {
        return None;
    }
    Some((
        i0.saturating_sub(margin),
        (i1 + margin + 1).min(grid.nx),
        j0.saturating_sub(margin),
        (j1 + margin + 1).min(grid.ny),
    ))
}

/// Cached FFT planner, 2-D transforms and kernel spectra. Reuse one across reconstructions.
pub struct Deconvolver {
    planner: FftPlanner<f64>,
    ffts: HashMap<(usize, usize), Fft2>,
    spectra: HashMap<KernelKey, Arc<Vec<C>>>,
    real_planner: RealFftPlanner<f32>,
    planner32: FftPlanner<f32>,
    real_ffts: HashMap<(usize, usize), RealFft2>,
    half_spectra: HashMap<KernelKey, Arc<Vec<C32>>>,
    /// Coil heights of the scan being solved, when the kernel is to follow them.
    heights: Option<HeightField>,
}

/// Each cell's mean coil height over a scan (`heights`, in the gridding's geometry) and
/// the height the solver's kernel height stands for (`reference_m`, the scan's median):
/// with it the sparse solver's kernel follows the coil, at `z + h(cell) - reference` for
/// the data of each cell. Over rough ground or grass the head rides a few centimetres
/// higher or lower, and the response's peak falls as the sixth power of the height.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightField {
    pub heights: Grid,
    pub reference_m: f64,
}

impl HeightField {
    /// The coil height at (x, y) (the nearest supported cell's; None off the grid or
    /// where no sample was).
    fn at(&self, x: f64, y: f64) -> Option<f64> {
        let k = self.heights.cell_of(x, y)?;
        self.heights.support[k].then(|| self.heights.values[k])
    }
}

/// Kernel heights narrower than this across a scan's cells are solved with one kernel (m).
pub const MIN_HEIGHT_SPAN_M: f64 = 0.01;
/// The kernel heights a coil-following solve blends: these quantiles of its cells'
/// heights (2 or 5 levels measured the same within 0.02 of IoU on rough ground).
const HEIGHT_LEVEL_QUANTILES: [f64; 3] = [0.05, 0.5, 0.95];
/// Kernel heights are rounded to this (m), which bounds the cached kernel spectra.
const HEIGHT_STEP_M: f64 = 0.002;
/// Most kernel spectra kept between scans.
const MAX_CACHED_SPECTRA: usize = 256;

impl Default for Deconvolver {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for Deconvolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Deconvolver")
            .field("cached_transforms", &self.ffts.len())
            .field(
                "cached_kernels",
                &(self.spectra.len() + self.half_spectra.len()),
            )
            .finish()
    }
}

/// A grid embedded in a padded FFT domain.
struct Padded {
    w: usize,
    h: usize,
    ox: usize,
    oy: usize,
}

impl Deconvolver {
    pub fn new() -> Self {
        Self {
            planner: FftPlanner::new(),
            ffts: HashMap::new(),
            spectra: HashMap::new(),
            real_planner: RealFftPlanner::new(),
            planner32: FftPlanner::new(),
            real_ffts: HashMap::new(),
            half_spectra: HashMap::new(),
            heights: None,
        }
    }

    /// Sets (or clears) the coil heights the sparse solver's kernel follows; see
    /// [`HeightField`].
    pub fn set_heights(&mut self, heights: Option<HeightField>) {
        self.heights = heights;
    }

    fn real_fft(&mut self, w: usize, h: usize) -> &mut RealFft2 {
        let (real, complex) = (&mut self.real_planner, &mut self.planner32);
        self.real_ffts
            .entry((w, h))
            .or_insert_with(|| RealFft2::new(real, complex, w, h))
    }

    /// Half spectrum (f32, transposed) of the kernel at height `z_m`, unit sum, cut to
    /// offsets of at most `reach` cells.
    fn kernel_half_spectrum(
        &mut self,
        (w, h): (usize, usize),
        cell_m: f64,
        z_m: f64,
        model: KernelModel,
        reach: usize,
    ) -> Arc<Vec<C32>> {
        let key = KernelKey {
            w,
            h,
            cell_bits: cell_m.to_bits(),
            z_bits: z_m.to_bits(),
            model_bits: model.key_bits(),
            reach,
        };
        if let Some(s) = self.half_spectra.get(&key) {
            return Arc::clone(s);
        }
        if self.half_spectra.len() >= MAX_CACHED_SPECTRA {
            self.half_spectra.clear();
        }
        let k = kernel_image(w, h, cell_m, z_m, model, reach);
        let mut image: Vec<f32> = k.iter().map(|v| *v as f32).collect();
        let fft = self.real_fft(w, h);
        let mut spectrum = vec![C32::default(); fft.spectrum_len()];
        fft.forward(&mut image, &mut spectrum);
        let s = Arc::new(spectrum);
        self.half_spectra.insert(key, Arc::clone(&s));
        s
    }

    fn layout(grid: &Grid, z_m: f64) -> Padded {
        let m = kernel_margin(grid.cell_m, z_m);
        let w = fast_len(grid.nx + 2 * m);
        let h = fast_len(grid.ny + 2 * m);
        Padded {
            w,
            h,
            ox: (w - grid.nx) / 2,
            oy: (h - grid.ny) / 2,
        }
    }

    fn fft(&mut self, w: usize, h: usize) -> &mut Fft2 {
        let planner = &mut self.planner;
        self.ffts
            .entry((w, h))
            .or_insert_with(|| Fft2::new(planner, w, h))
    }

    /// Transposed spectrum of the kernel at height `z_m`, normalised to unit sum, cut to
    /// offsets of at most `reach` cells (usize::MAX: the whole domain).
    fn kernel_spectrum(
        &mut self,
        (w, h): (usize, usize),
        cell_m: f64,
        z_m: f64,
        model: KernelModel,
        reach: usize,
    ) -> Arc<Vec<C>> {
        let key = KernelKey {
            w,
            h,
            cell_bits: cell_m.to_bits(),
            z_bits: z_m.to_bits(),
            model_bits: model.key_bits(),
            reach,
        };
        if let Some(s) = self.spectra.get(&key) {
            return Arc::clone(s);
        }
        let mut k: Vec<C> = kernel_image(w, h, cell_m, z_m, model, reach)
            .into_iter()
            .map(|v| C::new(v, 0.0))
            .collect();
        self.fft(w, h).forward(&mut k);
        let s = Arc::new(k);
        self.spectra.insert(key, Arc::clone(&s));
        s
    }

    fn embed(grid: &Grid, p: &Padded) -> Vec<C> {
        let mut buf = vec![C::default(); p.w * p.h];
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                buf[(j + p.oy) * p.w + i + p.ox] = C::new(grid.values[grid.index(i, j)], 0.0);
            }
        }
        buf
    }

    fn crop(grid: &Grid, p: &Padded, buf: &[C], scale: f64) -> Grid {
        let mut out = Grid::zeros(grid.nx, grid.ny, grid.x0_m, grid.y0_m, grid.cell_m);
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                out.values[j * grid.nx + i] = buf[(j + p.oy) * p.w + i + p.ox].re * scale;
            }
        }
        out
    }

    /// Forward model: the grid convolved with the normalised kernel at `z_m`.
    pub fn convolve(&mut self, grid: &Grid, z_m: f64, model: KernelModel) -> Grid {
        let p = Self::layout(grid, z_m);
        let hs = self.kernel_spectrum((p.w, p.h), grid.cell_m, z_m, model, usize::MAX);
        let mut buf = Self::embed(grid, &p);
        let fft = self.fft(p.w, p.h);
        fft.forward(&mut buf);
        for (b, k) in buf.iter_mut().zip(hs.iter()) {
            *b *= k;
        }
        fft.inverse(&mut buf);
        Self::crop(grid, &p, &buf, 1.0 / (p.w * p.h) as f64)
    }

    /// The paper's Wiener deconvolution F = G H* / (|H|^2 + K) with the scalar
    /// noise-to-signal ratio K estimated from the data's own spectrum. Returns the
    /// estimate and the K used.
    pub fn wiener(&mut self, grid: &Grid, z_m: f64) -> (Grid, f64) {
        let p = Self::layout(grid, z_m);
        let hs = self.kernel_spectrum(
            (p.w, p.h),
            grid.cell_m,
            z_m,
            KernelModel::Dipole,
            usize::MAX,
        );
        let mut buf = Self::embed(grid, &p);
        let fft = self.fft(p.w, p.h);
        fft.forward(&mut buf);
        let k = noise_to_signal(&buf, &hs);
        for (b, hk) in buf.iter_mut().zip(hs.iter()) {
            *b = *b * hk.conj() / (hk.norm_sqr() + k);
        }
        fft.inverse(&mut buf);
        (Self::crop(grid, &p, &buf, 1.0 / (p.w * p.h) as f64), k)
    }

    /// Non-negative sparse deconvolution: minimises 1/2 |k * f - g|^2 + lambda |f|_1
    /// subject to f >= 0 and f = 0 outside the active box, by FISTA, over the data domain
    /// (the box grown by the kernel's reach; cells outside the grid count as no response).
    /// lambda = `lambda_rel` x max(k * g), so the weight follows the data's own scale.
    /// The iterations run in f32 on real-to-complex transforms.
    pub fn sparse(
        &mut self,
        grid: &Grid,
        z_m: f64,
        model: KernelModel,
        cfg: &SparseConfig,
    ) -> SparseFit {
        self.sparse_from(grid, z_m, model, cfg, None)
    }

    /// As [`Deconvolver::sparse`], starting from an earlier estimate of the same grid and
    /// settings but another bound (`start`, the earlier fit's estimate values; clamped to
    /// this bound), so a search over bounds needs few iterations per step.
    pub fn sparse_from(
        &mut self,
        grid: &Grid,
        z_m: f64,
        model: KernelModel,
        cfg: &SparseConfig,
        start: Option<&[f64]>,
    ) -> SparseFit {
        let cell = grid.cell_m;
        let margin = (cfg.active_margin_m / cell).round() as usize;
        let Some((i0, i1, j0, j1)) = active_box(grid, cfg.active_fraction, margin) else {
            return SparseFit {
                estimate: Grid::zeros(grid.nx, grid.ny, grid.x0_m, grid.y0_m, cell),
                misfit_rel: 0.0,
            };
        };
        let (bw, bh) = (i1 - i0, j1 - j0);
        let levels = self.height_levels(grid, (i0, i1, j0, j1), z_m);
        let z_reach = levels
            .as_ref()
            .and_then(|l| l.last().copied())
            .unwrap_or(z_m);
        let reach =
            (kernel_reach_m(model, z_reach.max(z_m), cfg.kernel_floor) / cell).ceil() as usize;
        // The real transform runs along rows: an even width takes its fast path.
        let w = 2 * fast_len((bw + 2 * reach).div_ceil(2));
        let h = fast_len(bh + 2 * reach);
        let inv_n = 1.0 / (w * h) as f32;
        let hs = self.kernel_half_spectrum((w, h), cell, z_m, model, reach);
        // Data domain: box cell (0, 0) sits at (reach, reach) of the FFT domain.
        let at = |i: usize, j: usize| (j + reach) * w + i + reach;
        let mut g = vec![0.0f32; w * h];
        // Cells of the data domain (the box and the kernel's reach around it) backed by
        // samples: only there is the fit measured.
        let (dw, dh) = (bw + 2 * reach, bh + 2 * reach);
        let mut trusted = vec![0.0f32; w * h];
        let mut energy = 0.0f64;
        for jd in 0..dh {
            let Some(j) = (jd + j0).checked_sub(reach).filter(|j| *j < grid.ny) else {
                // Beyond the scan window: no response, trusted or not.
                if !cfg.trust_window {
                    trusted[jd * w..jd * w + dw].fill(1.0);
                }
                continue;
            };
            for id in 0..dw {
                let Some(i) = (id + i0).checked_sub(reach).filter(|i| *i < grid.nx) else {
                    trusted[jd * w + id] = if cfg.trust_window { 0.0 } else { 1.0 };
                    continue;
                };
                let k = grid.index(i, j);
                if cfg.trust_support && !grid.support[k] {
                    continue;
                }
                let v = grid.values[k];
                g[jd * w + id] = v as f32;
                trusted[jd * w + id] = 1.0;
                energy += v * v;
            }
        }
        // Is every cell of the data domain trusted? Then K^T M K = K^T K is one
        // multiplication by |H|^2; otherwise the residual is masked in between.
        let masked = (0..dh).any(|jd| trusted[jd * w..jd * w + dw].contains(&0.0));
        let n_trusted: f32 = trusted.iter().sum();
        let g_sum: f32 = g.iter().sum();
        if let Some(levels) = levels {
            let domain = MixDomain {
                box_cells: (i0, j0, bw, bh),
                reach,
                size: (w, h),
                g: &g,
                trusted: &trusted,
                energy,
                n_trusted,
            };
            return self.sparse_mixed(grid, &domain, &levels, z_m, model, cfg, start);
        }
        let fft = self.real_fft(w, h);
        let mut spectrum = vec![C32::default(); fft.spectrum_len()];
        // The data fill the domain's first `dh` rows, the estimate its rows `box_rows`:
        // the transforms skip the rest.
        let box_rows = reach..reach + bh;
        let mut image = g.clone();
        fft.forward_rows(&mut image, &mut spectrum, 0..dh);
        // Back-projection k^T g on the box: the constant part of the gradient.
        for (a, k) in spectrum.iter_mut().zip(hs.iter()) {
            *a *= k.conj() * inv_n;
        }
        fft.inverse_rows(&mut spectrum, &mut image, box_rows.clone());
        let mut back = vec![0.0f32; bw * bh];
        for j in 0..bh {
            for i in 0..bw {
                back[j * bw + i] = image[at(i, j)];
            }
        }
        let bp_max = back.iter().copied().fold(0.0, f32::max);
        // Squared misfit of an estimate over the trusted data domain (the best constant
        // offset removed when it is fitted).
        let misfit_of = |x: &[f32], image: &mut [f32], spectrum: &mut [C32], fft: &mut RealFft2| {
            image.fill(0.0);
            for (j, row) in x.chunks_exact(bw).enumerate() {
                image[at(0, j)..at(0, j) + bw].copy_from_slice(row);
            }
            fft.forward_rows(image, spectrum, box_rows.clone());
            for (b, k) in spectrum.iter_mut().zip(hs.iter()) {
                *b *= k * inv_n;
            }
            fft.inverse(spectrum, image);
            let mut residual: Vec<f64> = image
                .iter()
                .zip(&g)
                .zip(&trusted)
                .map(|((m, gv), t)| f64::from((m - gv) * t))
                .collect();
            if cfg.fit_offset {
                let mean = residual.iter().sum::<f64>() / f64::from(n_trusted.max(1.0));
                for (r, t) in residual.iter_mut().zip(&trusted) {
                    *r -= mean * f64::from(*t);
                }
            }
            residual.iter().map(|r| r * r).sum::<f64>()
        };
        let mut x = vec![0.0f32; bw * bh];
        if bp_max > 0.0 {
            let lambda = cfg.lambda_rel as f32 * bp_max;
            let upper = if cfg.upper_rel > 0.0 {
                cfg.upper_rel as f32 * bp_max
            } else {
                f32::INFINITY
            };
            let normal: Vec<f32> = hs.iter().map(|c| c.norm_sqr() * inv_n).collect();
            let forward: Vec<C32> = hs.iter().map(|c| c * inv_n).collect();
            let adjoint: Vec<C32> = hs.iter().map(|c| c.conj() * inv_n).collect();
            if let Some(start) = start.filter(|v| v.len() == x.len()) {
                for (xv, sv) in x.iter_mut().zip(start) {
                    *xv = (*sv as f32).clamp(0.0, upper);
                }
            }
            // FISTA with step 1 (the unit-sum kernel's |H|^2 peaks at 1).
            let mut y = x.clone();
            let mut t = 1.0f32;
            for iteration in 0..cfg.iterations {
                if let Some((at_iteration, limit)) = cfg.give_up
                    && iteration == at_iteration
                    && misfit_of(&x, &mut image, &mut spectrum, fft) / energy.max(f64::MIN_POSITIVE)
                        > limit
                {
                    break;
                }
                image.fill(0.0);
                for (j, row) in y.chunks_exact(bw).enumerate() {
                    image[at(0, j)..at(0, j) + bw].copy_from_slice(row);
                }
                // The gradient K^T M (I - P) (K y - g), P the mean over the trusted
                // cells: the best constant offset is fitted away in closed form.
                let shift = if masked {
                    fft.forward_rows(&mut image, &mut spectrum, box_rows.clone());
                    for (b, a) in spectrum.iter_mut().zip(&forward) {
                        *b *= *a;
                    }
                    fft.inverse_rows(&mut spectrum, &mut image, 0..dh);
                    // Rows past the data domain are untrusted: zero, not stale.
                    image[dh * w..].fill(0.0);
                    let mut sum = 0.0f32;
                    for ((v, m), gv) in image.iter_mut().zip(&trusted).zip(&g) {
                        *v = (*v - gv) * m;
                        sum += *v;
                    }
                    let mean = if cfg.fit_offset { sum / n_trusted } else { 0.0 };
                    for (v, m) in image.iter_mut().zip(&trusted) {
                        *v -= mean * m;
                    }
                    fft.forward_rows(&mut image, &mut spectrum, 0..dh);
                    for (b, a) in spectrum.iter_mut().zip(&adjoint) {
                        *b *= *a;
                    }
                    0.0
                } else {
                    let y_sum: f32 = y.iter().sum();
                    fft.forward_rows(&mut image, &mut spectrum, box_rows.clone());
                    for (b, a) in spectrum.iter_mut().zip(&normal) {
                        *b *= *a;
                    }
                    if cfg.fit_offset {
                        (y_sum - g_sum) / n_trusted
                    } else {
                        0.0
                    }
                };
                fft.inverse_rows(&mut spectrum, &mut image, box_rows.clone());
                let t_next = 0.5 * (1.0 + (1.0 + 4.0 * t * t).sqrt());
                let momentum = (t - 1.0) / t_next;
                for j in 0..bh {
                    let normal_y = &image[at(0, j)..at(0, j) + bw];
                    let k0 = j * bw;
                    for (i, ny) in normal_y.iter().enumerate() {
                        let k = k0 + i;
                        let grad = if masked { *ny } else { ny - back[k] - shift };
                        let next = (y[k] - grad - lambda).clamp(0.0, upper);
                        y[k] = next + momentum * (next - x[k]);
                        x[k] = next;
                    }
                }
                t = t_next;
            }
        }
        let misfit = misfit_of(&x, &mut image, &mut spectrum, fft);
        box_fit(
            grid,
            (i0, j0, bw, bh),
            &x,
            misfit / energy.max(f64::MIN_POSITIVE),
        )
    }
}

/// A sparse fit's result: the estimate `x` on the active box (first column and row,
/// width, height) of `grid`, with the grid's support there, and its relative misfit.
fn box_fit(
    grid: &Grid,
    (i0, j0, bw, bh): (usize, usize, usize, usize),
    x: &[f32],
    misfit_rel: f64,
) -> SparseFit {
    let mut estimate = Grid::zeros(bw, bh, grid.x_m(i0), grid.y_m(j0), grid.cell_m);
    estimate.values = x.iter().map(|v| f64::from(*v)).collect();
    for j in 0..bh {
        for i in 0..bw {
            estimate.support[j * bw + i] = grid.support[grid.index(i + i0, j + j0)];
        }
    }
    SparseFit {
        estimate,
        misfit_rel,
    }
}

/// The data domain of a sparse solve, as [`Deconvolver::sparse_mixed`] takes it: the
/// active box (first column and row, width, height), the kernel's reach around it in
/// cells, the FFT domain's size, the data and trust on it, the data's energy and the
/// number of trusted cells.
struct MixDomain<'a> {
    box_cells: (usize, usize, usize, usize),
    reach: usize,
    size: (usize, usize),
    g: &'a [f32],
    trusted: &'a [f32],
    energy: f64,
    n_trusted: f32,
}

impl Deconvolver {
    /// Kernel heights for the box's cells when the coil heights are set and spread over
    /// at least [`MIN_HEIGHT_SPAN_M`] (5th to 95th percentile): the
    /// [`HEIGHT_LEVEL_QUANTILES`] of z + h(cell) - reference, rounded; None otherwise (one
    /// kernel at `z_m`).
    fn height_levels(
        &self,
        grid: &Grid,
        (i0, i1, j0, j1): (usize, usize, usize, usize),
        z_m: f64,
    ) -> Option<Vec<f64>> {
        let field = self.heights.as_ref()?;
        let mut zs: Vec<f64> = (j0..j1)
            .flat_map(|j| (i0..i1).map(move |i| (i, j)))
            .filter(|&(i, j)| grid.support[grid.index(i, j)])
            .filter_map(|(i, j)| field.at(grid.x_m(i), grid.y_m(j)))
            .map(|h| z_m + h - field.reference_m)
            .collect();
        if zs.len() < 8 {
            return None;
        }
        let lo = crate::grid::percentile(&mut zs, 0.05);
        let hi = crate::grid::percentile(&mut zs, 0.95);
        if hi - lo < MIN_HEIGHT_SPAN_M {
            return None;
        }
        let round = |z: f64| ((z / HEIGHT_STEP_M).round() * HEIGHT_STEP_M).max(0.01);
        let mut levels: Vec<f64> = HEIGHT_LEVEL_QUANTILES
            .iter()
            .map(|q| round(crate::grid::percentile(&mut zs, *q)))
            .collect();
        levels.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        (levels.len() >= 2).then_some(levels)
    }

    /// The sparse solve with a kernel that follows the coil: the response at a data cell
    /// is the estimate seen through the kernels at `levels`, blended by where the cell's
    /// kernel height lies between them, each kernel scaled to its height's strength
    /// (the kernel at `z_m` has unit sum). Otherwise as [`Deconvolver::sparse_from`].
    #[allow(clippy::too_many_arguments)]
    fn sparse_mixed(
        &mut self,
        grid: &Grid,
        d: &MixDomain<'_>,
        levels: &[f64],
        z_m: f64,
        model: KernelModel,
        cfg: &SparseConfig,
        start: Option<&[f64]>,
    ) -> SparseFit {
        let (i0, j0, bw, bh) = d.box_cells;
        let (w, h) = d.size;
        let reach = d.reach;
        let cell = grid.cell_m;
        let (dw, dh) = (bw + 2 * reach, bh + 2 * reach);
        let inv_n = 1.0 / (w * h) as f32;
        // Each level's kernel, scaled by its strength against the kernel at `z_m`.
        let strength = |z: f64| -> f64 {
            let r = reach as isize;
            (-r..=r)
                .flat_map(|j| (-r..=r).map(move |i| (i, j)))
                .map(|(i, j)| model.value(i as f64 * cell, j as f64 * cell, z))
                .sum()
        };
        let reference = strength(z_m).max(f64::MIN_POSITIVE);
        let mut forward = Vec::with_capacity(levels.len());
        let mut adjoint = Vec::with_capacity(levels.len());
        for &z in levels {
            let scale = (strength(z) / reference) as f32 * inv_n;
            let hs = self.kernel_half_spectrum((w, h), cell, z, model, reach);
            forward.push(hs.iter().map(|c| c * scale).collect::<Vec<C32>>());
            adjoint.push(hs.iter().map(|c| c.conj() * scale).collect::<Vec<C32>>());
        }
        // Blend weights per data cell: piecewise linear in the cell's kernel height.
        let field = self.heights.clone();
        let mut weights = vec![vec![0.0f32; w * dh]; levels.len()];
        for jd in 0..dh {
            let j = (jd + j0).checked_sub(reach).filter(|j| *j < grid.ny);
            for id in 0..dw {
                let i = (id + i0).checked_sub(reach).filter(|i| *i < grid.nx);
                let z = match (i, j, &field) {
                    (Some(i), Some(j), Some(f)) => f
                        .at(grid.x_m(i), grid.y_m(j))
                        .map_or(z_m, |hc| z_m + hc - f.reference_m),
                    _ => z_m,
                };
                let k = levels.partition_point(|l| *l <= z);
                let p = jd * w + id;
                if k == 0 {
                    weights[0][p] = 1.0;
                } else if k == levels.len() {
                    weights[k - 1][p] = 1.0;
                } else {
                    let t = ((z - levels[k - 1]) / (levels[k] - levels[k - 1])) as f32;
                    weights[k - 1][p] = 1.0 - t;
                    weights[k][p] = t;
                }
            }
        }
        let fft = self.real_fft(w, h);
        let n_spec = fft.spectrum_len();
        let mut ops = MixOps {
            forward,
            adjoint,
            weights,
            w,
            h,
            dh,
            bw,
            bh,
            reach,
            spectrum: vec![C32::default(); n_spec],
            part: vec![C32::default(); n_spec],
            sum: vec![C32::default(); n_spec],
            image: vec![0.0f32; w * h],
            tmp: vec![0.0f32; w * h],
        };
        let mut model_img = vec![0.0f32; w * dh];
        let (g, trusted) = (&d.g[..w * dh], &d.trusted[..w * dh]);
        // The residual (K x - g) on trusted cells, the best constant offset removed when
        // it is fitted.
        let residual_of = |m: &mut [f32]| {
            let mut total = 0.0f32;
            for ((v, gv), t) in m.iter_mut().zip(g).zip(trusted) {
                *v = (*v - gv) * t;
                total += *v;
            }
            if cfg.fit_offset {
                let mean = total / d.n_trusted.max(1.0);
                for (v, t) in m.iter_mut().zip(trusted) {
                    *v -= mean * t;
                }
            }
        };
        let mut back = Vec::new();
        let data: Vec<f32> = g.iter().zip(trusted).map(|(v, t)| v * t).collect();
        ops.project(&data, fft, &mut back);
        let bp_max = back.iter().copied().fold(0.0, f32::max);
        let mut x = vec![0.0f32; bw * bh];
        if bp_max > 0.0 {
            // The step: 1 / the largest eigenvalue of K^T M K, by a few power iterations
            // (blended kernels of different strengths have no closed form).
            let mut v: Vec<f32> = back.iter().map(|b| b.max(0.0)).collect();
            let mut l = 1.0f32;
            for _ in 0..8 {
                let norm = v
                    .iter()
                    .map(|a| a * a)
                    .sum::<f32>()
                    .sqrt()
                    .max(f32::MIN_POSITIVE);
                v.iter_mut().for_each(|a| *a /= norm);
                ops.respond(&v, &mut model_img, fft);
                for (m, t) in model_img.iter_mut().zip(trusted) {
                    *m *= t;
                }
                let mut next = Vec::new();
                ops.project(&model_img, fft, &mut next);
                l = next
                    .iter()
                    .zip(&v)
                    .map(|(a, b)| a * b)
                    .sum::<f32>()
                    .max(1e-6);
                v = next;
            }
            let step = 1.0 / (1.1 * l);
            let lambda = cfg.lambda_rel as f32 * bp_max;
            let upper = if cfg.upper_rel > 0.0 {
                cfg.upper_rel as f32 * bp_max
            } else {
                f32::INFINITY
            };
            if let Some(start) = start.filter(|v| v.len() == x.len()) {
                for (xv, sv) in x.iter_mut().zip(start) {
                    *xv = (*sv as f32).clamp(0.0, upper);
                }
            }
            let mut y = x.clone();
            let mut t = 1.0f32;
            let mut grad = Vec::new();
            for iteration in 0..cfg.iterations {
                if let Some((at_iteration, limit)) = cfg.give_up
                    && iteration == at_iteration
                {
                    ops.respond(&x, &mut model_img, fft);
                    residual_of(&mut model_img);
                    let misfit: f64 = model_img.iter().map(|r| f64::from(*r).powi(2)).sum();
                    if misfit / d.energy.max(f64::MIN_POSITIVE) > limit {
                        break;
                    }
                }
                ops.respond(&y, &mut model_img, fft);
                residual_of(&mut model_img);
                ops.project(&model_img, fft, &mut grad);
                let t_next = 0.5 * (1.0 + (1.0 + 4.0 * t * t).sqrt());
                let momentum = (t - 1.0) / t_next;
                for ((xv, yv), gv) in x.iter_mut().zip(y.iter_mut()).zip(&grad) {
                    let next = (*yv - step * (gv + lambda)).clamp(0.0, upper);
                    *yv = next + momentum * (next - *xv);
                    *xv = next;
                }
                t = t_next;
            }
        }
        ops.respond(&x, &mut model_img, fft);
        residual_of(&mut model_img);
        let misfit: f64 = model_img.iter().map(|r| f64::from(*r).powi(2)).sum();
        box_fit(
            grid,
            d.box_cells,
            &x,
            misfit / d.energy.max(f64::MIN_POSITIVE),
        )
    }
}

/// The blended kernels of [`Deconvolver::sparse_mixed`] and their work buffers.
struct MixOps {
    forward: Vec<Vec<C32>>,
    adjoint: Vec<Vec<C32>>,
    /// Per level, its weight at each cell of the data domain's rows.
    weights: Vec<Vec<f32>>,
    w: usize,
    h: usize,
    dh: usize,
    bw: usize,
    bh: usize,
    reach: usize,
    spectrum: Vec<C32>,
    part: Vec<C32>,
    sum: Vec<C32>,
    image: Vec<f32>,
    tmp: Vec<f32>,
}

impl MixOps {
    fn box_rows(&self) -> std::ops::Range<usize> {
        self.reach..self.reach + self.bh
    }

    fn at(&self, i: usize, j: usize) -> usize {
        (j + self.reach) * self.w + i + self.reach
    }

    /// The blended response of a box estimate `x` on the data domain's rows (`out`).
    fn respond(&mut self, x: &[f32], out: &mut [f32], fft: &mut RealFft2) {
        let (w, dh, bw) = (self.w, self.dh, self.bw);
        self.image.fill(0.0);
        for (j, row) in x.chunks_exact(bw).enumerate() {
            let k = self.at(0, j);
            self.image[k..k + bw].copy_from_slice(row);
        }
        let rows = self.box_rows();
        fft.forward_rows(&mut self.image, &mut self.spectrum, rows);
        out.fill(0.0);
        for (fw, wt) in self.forward.iter().zip(&self.weights) {
            for ((p, s), f) in self.part.iter_mut().zip(&self.spectrum).zip(fw) {
                *p = s * f;
            }
            fft.inverse_rows(&mut self.part, &mut self.tmp, 0..dh);
            for ((o, t), wv) in out.iter_mut().zip(&self.tmp[..w * dh]).zip(wt) {
                *o += t * wv;
            }
        }
    }

    /// K^T of a data-domain image `r` (its first `dh` rows), on the box (`out`).
    fn project(&mut self, r: &[f32], fft: &mut RealFft2, out: &mut Vec<f32>) {
        let (w, h, dh, bw, bh) = (self.w, self.h, self.dh, self.bw, self.bh);
        self.sum.fill(C32::default());
        for (ad, wt) in self.adjoint.iter().zip(&self.weights) {
            for ((t, rv), wv) in self.tmp[..w * dh].iter_mut().zip(r).zip(wt) {
                *t = rv * wv;
            }
            fft.forward_rows(&mut self.tmp, &mut self.part, 0..dh);
            for ((s, p), a) in self.sum.iter_mut().zip(&self.part).zip(ad) {
                *s += p * a;
            }
        }
        self.image.resize(w * h, 0.0);
        let rows = self.box_rows();
        fft.inverse_rows(&mut self.sum, &mut self.image, rows);
        out.clear();
        for j in 0..bh {
            let k = self.at(0, j);
            out.extend_from_slice(&self.image[k..k + bw]);
        }
    }
}

/// The kernel at height `z_m` sampled on a `w` x `h` periodic domain (offset 0 at cell
/// (0, 0), negative offsets wrapped), unit sum, cut to offsets of at most `reach` cells.
fn kernel_image(
    w: usize,
    h: usize,
    cell_m: f64,
    z_m: f64,
    model: KernelModel,
    reach: usize,
) -> Vec<f64> {
    let signed = |k: usize, n: usize| {
        if k <= n / 2 {
            k as isize
        } else {
            k as isize - n as isize
        }
    };
    let mut k = vec![0.0; w * h];
    let mut sum = 0.0;
    for j in 0..h {
        let dj = signed(j, h);
        if dj.unsigned_abs() > reach {
            continue;
        }
        for i in 0..w {
            let di = signed(i, w);
            if di.unsigned_abs() > reach {
                continue;
            }
            let v = model.value(di as f64 * cell_m, dj as f64 * cell_m, z_m);
            k[j * w + i] = v;
            sum += v;
        }
    }
    if sum > 0.0 {
        k.iter_mut().for_each(|v| *v /= sum);
    }
    k
}

/// Scalar K = S_noise / S_f: noise power from frequencies where the kernel passes
/// almost nothing, target power from the rest of the data spectrum.
fn noise_to_signal(g: &[C], hs: &[C]) -> f64 {
    let (mut noise, mut nn, mut total, mut h2) = (0.0, 0usize, 0.0, 0.0);
    for (gv, hk) in g.iter().zip(hs) {
        let p = gv.norm_sqr();
        let a = hk.norm_sqr();
        total += p;
        h2 += a;
        if a < 1e-8 {
            noise += p;
            nn += 1;
        }
    }
    let n = g.len() as f64;
    let pn = if nn > 0 {
        noise / nn as f64
    } else {
        total / n * 1e-4
    };
    let sf = ((total - pn * n) / h2.max(1e-300))
        .max(pn * 1e-6)
        .max(1e-300);
    (pn / sf).max(1e-12)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_fast_len(n: usize, want: usize) {
        assert_eq!(fast_len(n), want, "fast_len({n})");
    }

    #[test]
    fn fast_lengths() {
        for (n, want) in [(1, 1), (7, 8), (11, 12), (97, 100), (121, 125), (251, 256)] {
            check_fast_len(n, want);
        }
    }

    fn spot_grid() -> Grid {
        let mut g = Grid::zeros(41, 37, 0.0, 0.0, 0.01);
        let i = g.index(20, 18);
        g.values[i] = 1.0;
        g
    }

    /// Value of `grid` at the cell nearest to (x, y).
    fn at(grid: &Grid, x: f64, y: f64) -> f64 {
        let i = ((x - grid.x0_m) / grid.cell_m).round() as usize;
        let j = ((y - grid.y0_m) / grid.cell_m).round() as usize;
        grid.values[grid.index(i, j)]
    }

    #[test]
    fn convolution_keeps_mass_and_peak_place() {
        let mut d = Deconvolver::new();
        let g = spot_grid();
        for model in [
            KernelModel::Dipole,
            KernelModel::CoilLoop { radius_m: 0.085 },
        ] {
            // Under a loop wider than its height the kernel peaks off-centre: test at 0.1 m.
            let blurred = d.convolve(&g, 0.1, model);
            let sum: f64 = blurred.values.iter().sum();
            assert!((sum - 1.0).abs() < 0.05, "{model:?}: sum {sum}");
            let (imax, _) = blurred
                .values
                .iter()
                .enumerate()
                .fold(
                    (0, f64::MIN),
                    |a, (i, v)| if *v > a.1 { (i, *v) } else { a },
                );
            assert_eq!(imax, g.index(20, 18), "{model:?}");
        }
    }

    #[test]
    fn wiener_and_sparse_sharpen_a_blurred_spot() {
        let mut d = Deconvolver::new();
        let g = spot_grid();
        let (x, y) = (g.x_m(20), g.y_m(18));
        for model in [
            KernelModel::Dipole,
            KernelModel::CoilLoop { radius_m: 0.085 },
        ] {
            let blurred = d.convolve(&g, 0.05, model);
            let fit = d.sparse(&blurred, 0.05, model, &SparseConfig::default());
            let s = &fit.estimate;
            assert!(
                s.nx < g.nx && s.ny < g.ny,
                "the solver crops to the response"
            );
            let (peak, near) = (at(s, x, y), at(s, x + 0.04, y));
            assert!(
                peak > 3.0 * near.abs(),
                "{model:?}: peak {peak} near {near}"
            );
            assert!(s.values.iter().all(|v| *v >= 0.0));
            assert!(
                fit.misfit_rel < 0.05,
                "{model:?}: misfit {}",
                fit.misfit_rel
            );
        }
        let blurred = d.convolve(&g, 0.05, KernelModel::Dipole);
        let (w, k) = d.wiener(&blurred, 0.05);
        assert!(k > 0.0);
        assert!(at(&w, x, y) > 3.0 * at(&w, x + 0.04, y).abs());
    }

    #[test]
    fn a_coverage_gap_is_not_read_as_no_response() {
        // A spot whose response is cut by an unscanned band (values 0, unsupported): fitted
        // only where samples are, the spot stays where it is and the fit stays close.
        let mut d = Deconvolver::new();
        let model = KernelModel::CoilLoop { radius_m: 0.085 };
        let mut g = Grid::zeros(30, 30, 0.0, 0.0, 0.02);
        let spot = g.index(15, 15);
        g.values[spot] = 1.0;
        let mut blurred = d.convolve(&g, 0.1, model);
        for j in 0..30 {
            for i in 19..23 {
                let k = blurred.index(i, j);
                blurred.values[k] = 0.0;
                blurred.support[k] = false;
            }
        }
        let trusted = d.sparse(&blurred, 0.1, model, &SparseConfig::default());
        let blind = d.sparse(
            &blurred,
            0.1,
            model,
            &SparseConfig {
                trust_support: false,
                ..SparseConfig::default()
            },
        );
        assert!(
            trusted.misfit_rel < 0.5 * blind.misfit_rel,
            "trusted {} blind {}",
            trusted.misfit_rel,
            blind.misfit_rel
        );
        let e = &trusted.estimate;
        let (x, y) = (g.x_m(15), g.y_m(15));
        assert!(at(e, x, y) > 3.0 * at(e, x + 0.08, y).abs());
    }

    #[test]
    fn a_bound_spreads_the_metal_into_a_plateau() {
        // A blurred spot: unbounded, the solver rebuilds a spike; capped, the same mass
        // spreads over more cells, none above the cap, and a warm start from the
        // unbounded fit lands on the same capped estimate.
        let mut d = Deconvolver::new();
        let model = KernelModel::CoilLoop { radius_m: 0.085 };
        let blurred = d.convolve(&spot_grid(), 0.1, model);
        let free = SparseConfig {
            iterations: 300,
            ..SparseConfig::default()
        };
        let capped = SparseConfig {
            upper_rel: 4.0,
            ..free
        };
        let a = d.sparse(&blurred, 0.1, model, &free);
        let b = d.sparse(&blurred, 0.1, model, &capped);
        let max = |g: &Grid| g.values.iter().copied().fold(0.0, f64::max);
        let above = |g: &Grid, t: f64| g.values.iter().filter(|v| **v > t).count();
        let (ma, mb) = (max(&a.estimate), max(&b.estimate));
        assert!(mb < 0.6 * ma, "capped peak {mb}, free {ma}");
        let (na, nb) = (above(&a.estimate, 0.5 * ma), above(&b.estimate, 0.5 * mb));
        assert!(
            nb > 2 * na,
            "cells above half the peak: capped {nb}, free {na}"
        );
        let c = d.sparse_from(&blurred, 0.1, model, &capped, Some(&a.estimate.values));
        assert!((max(&c.estimate) - mb).abs() < 0.05 * mb);
    }

    #[test]
    fn a_fit_that_gives_up_stops_where_it_checked() {
        // A noisy spot the kernel explains only in part: with a misfit limit it cannot
        // meet, the fit returns its estimate as it stood at the check; with a limit it
        // meets, it runs to the end as if no check were made.
        let mut d = Deconvolver::new();
        let model = KernelModel::CoilLoop { radius_m: 0.085 };
        let mut blurred = d.convolve(&spot_grid(), 0.1, model);
        let peak = blurred.max_supported();
        for (k, v) in blurred.values.iter_mut().enumerate() {
            *v += 0.2 * peak * (((k * 7919) % 101) as f64 / 101.0 - 0.5);
        }
        let full = SparseConfig {
            iterations: 120,
            ..SparseConfig::default()
        };
        let short = SparseConfig {
            iterations: 20,
            ..full
        };
        let a = d.sparse(&blurred, 0.1, model, &full);
        let b = d.sparse(&blurred, 0.1, model, &short);
        assert!(
            a.misfit_rel < b.misfit_rel,
            "{} vs {}",
            a.misfit_rel,
            b.misfit_rel
        );
        let impossible = SparseConfig {
            give_up: Some((20, 1e-9)),
            ..full
        };
        let gave_up = d.sparse(&blurred, 0.1, model, &impossible);
        assert_eq!(gave_up.estimate.values, b.estimate.values);
        assert!((gave_up.misfit_rel - b.misfit_rel).abs() < 1e-12);
        let easy = SparseConfig {
            give_up: Some((20, 10.0)),
            ..full
        };
        let ran = d.sparse(&blurred, 0.1, model, &easy);
        assert_eq!(ran.estimate.values, a.estimate.values);
    }

    #[test]
    fn flat_grid_gives_an_empty_estimate() {
        let mut d = Deconvolver::new();
        let g = Grid::zeros(30, 30, 0.0, 0.0, 0.02);
        let fit = d.sparse(&g, 0.1, KernelModel::Dipole, &SparseConfig::default());
        assert!(fit.estimate.values.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn a_kernel_that_follows_the_coil_keeps_a_bar_seen_from_higher_up() {
        // A 30 cm bar whose east half the coil passed 3 cm higher (grass): its response
        // there peaks about half as high. With one kernel at the median height the
        // solver reads that as less metal; with the coil's heights it keeps the bar whole.
        let model = KernelModel::CoilLoop { radius_m: 0.085 };
        let (nx, ny, cell) = (70, 50, 0.01);
        let (x0, y0) = (-0.35, -0.25);
        let coil_h = |x: f64| 0.10 + 0.03 / (1.0 + (-x / 0.02).exp());
        let reach = 30isize;
        let unit: f64 = (-reach..=reach)
            .flat_map(|j| (-reach..=reach).map(move |i| (i, j)))
            .map(|(i, j)| model.value(i as f64 * cell, j as f64 * cell, 0.115))
            .sum();
        let mut data = Grid::zeros(nx, ny, x0, y0, cell);
        let mut heights = Grid::zeros(nx, ny, x0, y0, cell);
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (data.x_m(i), data.y_m(j));
                let z = coil_h(x);
                let mut v = 0.0;
                for bj in -1..=1 {
                    for bi in -15..=15 {
                        let (bx, by) = (f64::from(bi) * cell, f64::from(bj) * cell);
                        v += model.value(x - bx, y - by, z);
                    }
                }
                let k = data.index(i, j);
                data.values[k] = 1000.0 * v / unit;
                heights.values[k] = z;
            }
        }
        let cfg = SparseConfig {
            iterations: 300,
            ..SparseConfig::default()
        };
        let halves = |fit: &SparseFit| {
            let e = &fit.estimate;
            let (mut west, mut east) = (0.0, 0.0);
            for j in 0..e.ny {
                for i in 0..e.nx {
                    let v = e.values[e.index(i, j)];
                    if e.x_m(i) < 0.0 { west += v } else { east += v }
                }
            }
            east / west.max(f64::MIN_POSITIVE)
        };
        let mut d = Deconvolver::new();
        let one = halves(&d.sparse(&data, 0.115, model, &cfg));
        d.set_heights(Some(HeightField {
            heights,
            reference_m: 0.115,
        }));
        let follow = d.sparse(&data, 0.115, model, &cfg);
        let followed = halves(&follow);
        assert!(one < 0.6, "one kernel: east / west metal {one:.2}");
        assert!(
            (0.7..1.4).contains(&followed),
            "following the coil: east / west metal {followed:.2}"
        );
        assert!(follow.misfit_rel < 0.05, "misfit {}", follow.misfit_rel);
    }
}
