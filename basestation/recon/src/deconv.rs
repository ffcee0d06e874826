//! Deconvolution of a gridded scan by the coil kernel: the paper's Wiener filter and a
//! non-negative sparse (FISTA) solver, both on zero-padded FFTs whose plans and kernel
//! spectra are cached in a [`Deconvolver`] that lives as long as the caller wants.

use std::collections::HashMap;
use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::grid::Grid;

type C = Complex<f64>;

/// The paper's coil kernel h(x, y, z) = 1 / (x^2 + y^2 + z^2)^3 (unnormalised).
pub fn coil_kernel(dx_m: f64, dy_m: f64, z_m: f64) -> f64 {
    let r2 = dx_m * dx_m + dy_m * dy_m + z_m * z_m;
    1.0 / (r2 * r2 * r2)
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
}

/// 2-D FFT on a `w` x `h` row-major buffer; the spectrum is kept transposed (h fastest)
/// so a forward/inverse pair needs one transpose each.
struct Fft2 {
    w: usize,
    h: usize,
    row_f: Arc<dyn Fft<f64>>,
    row_i: Arc<dyn Fft<f64>>,
    col_f: Arc<dyn Fft<f64>>,
    col_i: Arc<dyn Fft<f64>>,
    tmp: Vec<C>,
    scratch: Vec<C>,
}

impl Fft2 {
    fn new(planner: &mut FftPlanner<f64>, w: usize, h: usize) -> Self {
        let row_f = planner.plan_fft_forward(w);
        let row_i = planner.plan_fft_inverse(w);
        let col_f = planner.plan_fft_forward(h);
        let col_i = planner.plan_fft_inverse(h);
        let scratch_len = [&row_f, &row_i, &col_f, &col_i]
            .iter()
            .map(|p| p.get_inplace_scratch_len())
            .max()
            .unwrap_or(0);
        Self {
            w,
            h,
            row_f,
            row_i,
            col_f,
            col_i,
            tmp: vec![C::default(); w * h],
            scratch: vec![C::default(); scratch_len],
        }
    }

    /// Spatial (row-major w x h) -> transposed spectrum, in `data`.
    fn forward(&mut self, data: &mut [C]) {
        self.row_f.process_with_scratch(data, &mut self.scratch);
        transpose(data, &mut self.tmp, self.w, self.h);
        self.col_f
            .process_with_scratch(&mut self.tmp, &mut self.scratch);
        data.copy_from_slice(&self.tmp);
    }

    /// Transposed spectrum -> spatial (unnormalised: multiply by 1 / (w h)).
    fn inverse(&mut self, data: &mut [C]) {
        self.col_i.process_with_scratch(data, &mut self.scratch);
        transpose(data, &mut self.tmp, self.h, self.w);
        self.row_i
            .process_with_scratch(&mut self.tmp, &mut self.scratch);
        data.copy_from_slice(&self.tmp);
    }
}

fn transpose(src: &[C], dst: &mut [C], w: usize, h: usize) {
    const B: usize = 16;
    for jb in (0..h).step_by(B) {
        for ib in (0..w).step_by(B) {
            for j in jb..(jb + B).min(h) {
                for i in ib..(ib + B).min(w) {
                    dst[i * h + j] = src[j * w + i];
                }
            }
        }
    }
}

/// Settings of the non-negative sparse solver.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SparseConfig {
    /// L1 weight as a share of the largest back-projected data value.
    pub lambda_rel: f64,
    /// FISTA iterations.
    pub iterations: usize,
    /// Fit only supported cells (else unsupported cells count as zero signal).
    pub masked: bool,
}

impl Default for SparseConfig {
    fn default() -> Self {
        Self {
            lambda_rel: 0.05,
            iterations: 120,
            masked: true,
        }
    }
}

/// Cached FFT planner, 2-D transforms and kernel spectra. Reuse one across reconstructions.
pub struct Deconvolver {
    planner: FftPlanner<f64>,
    ffts: HashMap<(usize, usize), Fft2>,
    spectra: HashMap<KernelKey, Arc<Vec<C>>>,
}

impl Default for Deconvolver {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for Deconvolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Deconvolver")
            .field("cached_transforms", &self.ffts.len())
            .field("cached_kernels", &self.spectra.len())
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
        }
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

    /// Transposed spectrum of the kernel at height `z_m`, normalised to unit sum.
    fn kernel_spectrum(&mut self, w: usize, h: usize, cell_m: f64, z_m: f64) -> Arc<Vec<C>> {
        let key = KernelKey {
            w,
            h,
            cell_bits: cell_m.to_bits(),
            z_bits: z_m.to_bits(),
        };
        if let Some(s) = self.spectra.get(&key) {
            return Arc::clone(s);
        }
        let mut k = vec![C::default(); w * h];
        let mut sum = 0.0;
        for j in 0..h {
            let dj = if j <= h / 2 {
                j as f64
            } else {
                j as f64 - h as f64
            };
            for i in 0..w {
                let di = if i <= w / 2 {
                    i as f64
                } else {
                    i as f64 - w as f64
                };
                let v = coil_kernel(di * cell_m, dj * cell_m, z_m);
                k[j * w + i] = C::new(v, 0.0);
                sum += v;
            }
        }
        for v in &mut k {
            *v /= sum;
        }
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
    pub fn convolve(&mut self, grid: &Grid, z_m: f64) -> Grid {
        let p = Self::layout(grid, z_m);
        let hs = self.kernel_spectrum(p.w, p.h, grid.cell_m, z_m);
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
        let hs = self.kernel_spectrum(p.w, p.h, grid.cell_m, z_m);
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

    /// Non-negative sparse deconvolution: minimises
    /// 1/2 |W (k * f - g)|^2 + lambda |f|_1 subject to f >= 0 by FISTA, W the support mask.
    /// lambda = `lambda_rel` x max(k * g), so the weight follows the data's own scale.
    pub fn sparse(&mut self, grid: &Grid, z_m: f64, cfg: &SparseConfig) -> Grid {
        let p = Self::layout(grid, z_m);
        let n = p.w * p.h;
        let hs = self.kernel_spectrum(p.w, p.h, grid.cell_m, z_m);
        let g = Self::embed(grid, &p);
        let mut mask = vec![0.0f64; n];
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                if !cfg.masked || grid.support[grid.index(i, j)] {
                    mask[(j + p.oy) * p.w + i + p.ox] = 1.0;
                }
            }
        }
        let inv_n = 1.0 / n as f64;
        let fft = self.fft(p.w, p.h);
        // Back-projection k * g sets the scale of lambda.
        let mut bp = g.clone();
        fft.forward(&mut bp);
        for (b, hk) in bp.iter_mut().zip(hs.iter()) {
            *b *= hk.conj();
        }
        fft.inverse(&mut bp);
        let bp_max = bp.iter().map(|c| c.re * inv_n).fold(0.0, f64::max);
        if bp_max <= 0.0 {
            return Self::crop(grid, &p, &vec![C::default(); n], 1.0);
        }
        let lambda = cfg.lambda_rel * bp_max;
        let mut x = vec![0.0f64; n];
        let mut y = vec![0.0f64; n];
        let mut buf = vec![C::default(); n];
        let mut t = 1.0f64;
        for _ in 0..cfg.iterations {
            for (b, v) in buf.iter_mut().zip(&y) {
                *b = C::new(*v, 0.0);
            }
            fft.forward(&mut buf);
            for (b, hk) in buf.iter_mut().zip(hs.iter()) {
                *b *= hk;
            }
            fft.inverse(&mut buf);
            for ((b, gv), m) in buf.iter_mut().zip(&g).zip(&mask) {
                *b = C::new((b.re * inv_n - gv.re) * m, 0.0);
            }
            fft.forward(&mut buf);
            for (b, hk) in buf.iter_mut().zip(hs.iter()) {
                *b *= hk.conj();
            }
            fft.inverse(&mut buf);
            let t_next = 0.5 * (1.0 + (1.0 + 4.0 * t * t).sqrt());
            let mom = (t - 1.0) / t_next;
            for ((xv, yv), b) in x.iter_mut().zip(y.iter_mut()).zip(&buf) {
                let nx = (*yv - b.re * inv_n - lambda).max(0.0);
                *yv = nx + mom * (nx - *xv);
                *xv = nx;
            }
            t = t_next;
        }
        let xs: Vec<C> = x.iter().map(|v| C::new(*v, 0.0)).collect();
        Self::crop(grid, &p, &xs, 1.0)
    }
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

    #[test]
    fn convolution_keeps_mass_and_peak_place() {
        let mut d = Deconvolver::new();
        let g = spot_grid();
        let blurred = d.convolve(&g, 0.05);
        let sum: f64 = blurred.values.iter().sum();
        assert!((sum - 1.0).abs() < 0.02, "sum {sum}");
        let (imax, _) = blurred
            .values
            .iter()
            .enumerate()
            .fold(
                (0, f64::MIN),
                |a, (i, v)| if *v > a.1 { (i, *v) } else { a },
            );
        assert_eq!(imax, g.index(20, 18));
    }

    #[test]
    fn wiener_and_sparse_sharpen_a_blurred_spot() {
        let mut d = Deconvolver::new();
        let g = spot_grid();
        let blurred = d.convolve(&g, 0.05);
        let (w, k) = d.wiener(&blurred, 0.05);
        assert!(k > 0.0);
        let s = d.sparse(&blurred, 0.05, &SparseConfig::default());
        for est in [&w, &s] {
            let peak = est.values[g.index(20, 18)];
            let near = est.values[g.index(24, 18)];
            assert!(peak > 3.0 * near.abs(), "peak {peak} near {near}");
        }
        assert!(s.values.iter().all(|v| *v >= 0.0));
    }
}
