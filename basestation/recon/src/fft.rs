//! Two-dimensional FFTs on row-major grids: a complex f64 transform for the paper's
//! Wiener filter, and a real-to-complex f32 transform for the sparse solver, whose
//! hundred-odd transforms per window are most of a reconstruction's time.
//!
//! Both keep the spectrum transposed (frequency along y fastest), so a forward/inverse
//! pair needs one transpose each and the column transforms run on contiguous memory.

use std::sync::Arc;

use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

type C64 = Complex<f64>;
type C32 = Complex<f32>;

/// Complex 2-D FFT on a `w` x `h` row-major f64 buffer.
pub(crate) struct Fft2 {
    w: usize,
    h: usize,
    row_f: Arc<dyn Fft<f64>>,
    row_i: Arc<dyn Fft<f64>>,
    col_f: Arc<dyn Fft<f64>>,
    col_i: Arc<dyn Fft<f64>>,
    tmp: Vec<C64>,
    scratch: Vec<C64>,
}

impl Fft2 {
    pub(crate) fn new(planner: &mut FftPlanner<f64>, w: usize, h: usize) -> Self {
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
            tmp: vec![C64::default(); w * h],
            scratch: vec![C64::default(); scratch_len],
        }
    }

    /// Spatial (row-major w x h) -> transposed spectrum, in `data`.
    pub(crate) fn forward(&mut self, data: &mut [C64]) {
        self.row_f.process_with_scratch(data, &mut self.scratch);
        transpose(data, &mut self.tmp, self.w, self.h);
        self.col_f
            .process_with_scratch(&mut self.tmp, &mut self.scratch);
        data.copy_from_slice(&self.tmp);
    }

    /// Transposed spectrum -> spatial (unnormalised: multiply by 1 / (w h)).
    pub(crate) fn inverse(&mut self, data: &mut [C64]) {
        self.col_i.process_with_scratch(data, &mut self.scratch);
        transpose(data, &mut self.tmp, self.h, self.w);
        self.row_i
            .process_with_scratch(&mut self.tmp, &mut self.scratch);
        data.copy_from_slice(&self.tmp);
    }
}

fn transpose<T: Copy>(src: &[T], dst: &mut [T], w: usize, h: usize) {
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

/// Real-to-complex 2-D FFT of a `w` x `h` row-major f32 image: rows by a real transform
/// (w / 2 + 1 bins each), then complex transforms down those columns. The spectrum holds
/// `spectrum_len()` values, column after column (`h` values per column).
pub(crate) struct RealFft2 {
    w: usize,
    h: usize,
    row_f: Arc<dyn RealToComplex<f32>>,
    row_i: Arc<dyn ComplexToReal<f32>>,
    col_f: Arc<dyn Fft<f32>>,
    col_i: Arc<dyn Fft<f32>>,
    row: Vec<C32>,
    scratch: Vec<C32>,
}

impl RealFft2 {
    pub(crate) fn new(
        real: &mut RealFftPlanner<f32>,
        complex: &mut FftPlanner<f32>,
        w: usize,
        h: usize,
    ) -> Self {
        let row_f = real.plan_fft_forward(w);
        let row_i = real.plan_fft_inverse(w);
        let col_f = complex.plan_fft_forward(h);
        let col_i = complex.plan_fft_inverse(h);
        let scratch_len = [
            row_f.get_scratch_len(),
            row_i.get_scratch_len(),
            col_f.get_inplace_scratch_len(),
            col_i.get_inplace_scratch_len(),
        ]
        .into_iter()
        .max()
        .unwrap_or(0);
        Self {
            w,
            h,
            row_f,
            row_i,
            col_f,
            col_i,
            row: vec![C32::default(); w / 2 + 1],
            scratch: vec![C32::default(); scratch_len],
        }
    }

    /// Bins per row of the half spectrum.
    pub(crate) fn half_w(&self) -> usize {
        self.w / 2 + 1
    }

    pub(crate) fn spectrum_len(&self) -> usize {
        self.half_w() * self.h
    }

    /// Image (row-major, used as scratch: its contents are lost) -> transposed half spectrum.
    pub(crate) fn forward(&mut self, image: &mut [f32], spectrum: &mut [C32]) {
        self.forward_rows(image, spectrum, 0..self.h);
    }

    /// As [`RealFft2::forward`] for an image that is zero outside `rows`: the zero rows'
    /// transforms are skipped (their spectra are zero), which halves the row work of the
    /// sparse solver, whose estimate fills only the middle rows of its padded domain.
    pub(crate) fn forward_rows(
        &mut self,
        image: &mut [f32],
        spectrum: &mut [C32],
        rows: std::ops::Range<usize>,
    ) {
        let (w, h, hw) = (self.w, self.h, self.half_w());
        let rows = rows.start.min(h)..rows.end.min(h);
        if rows.len() < h {
            spectrum[..hw * h].fill(C32::default());
        }
        for (j, row) in image
            .chunks_exact_mut(w)
            .enumerate()
            .skip(rows.start)
            .take(rows.len())
        {
            let done = self
                .row_f
                .process_with_scratch(row, &mut self.row, &mut self.scratch);
            debug_assert!(done.is_ok(), "row buffers are sized by the plan");
            for (k, v) in self.row.iter().enumerate() {
                spectrum[k * h + j] = *v;
            }
        }
        self.col_f
            .process_with_scratch(&mut spectrum[..hw * h], &mut self.scratch);
    }

    /// Transposed half spectrum (used as scratch) -> image, unnormalised (multiply by
    /// 1 / (w h)).
    pub(crate) fn inverse(&mut self, spectrum: &mut [C32], image: &mut [f32]) {
        self.inverse_rows(spectrum, image, 0..self.h);
    }

    /// As [`RealFft2::inverse`], producing only the image's `rows` (the others are left
    /// as they were): the caller reads no more of it.
    pub(crate) fn inverse_rows(
        &mut self,
        spectrum: &mut [C32],
        image: &mut [f32],
        rows: std::ops::Range<usize>,
    ) {
        let (w, h, hw) = (self.w, self.h, self.half_w());
        let rows = rows.start.min(h)..rows.end.min(h);
        self.col_i
            .process_with_scratch(&mut spectrum[..hw * h], &mut self.scratch);
        for (j, row) in image
            .chunks_exact_mut(w)
            .enumerate()
            .skip(rows.start)
            .take(rows.len())
        {
            for (k, v) in self.row.iter_mut().enumerate() {
                *v = spectrum[k * h + j];
            }
            // A real image's spectrum has real DC and Nyquist bins; rounding aside.
            self.row[0].im = 0.0;
            if w % 2 == 0 {
                self.row[hw - 1].im = 0.0;
            }
            let done = self
                .row_i
                .process_with_scratch(&mut self.row, row, &mut self.scratch);
            debug_assert!(done.is_ok(), "row buffers are sized by the plan");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn real_transform_round_trips_and_matches_the_complex_one() {
        for (w, h) in [(12, 10), (15, 8), (9, 9)] {
            let image: Vec<f32> = (0..w * h)
                .map(|k| ((k * 7919) % 97) as f32 / 97.0 - 0.3)
                .collect();
            let mut real = RealFftPlanner::new();
            let mut complex = FftPlanner::new();
            let mut fft = RealFft2::new(&mut real, &mut complex, w, h);
            let mut spectrum = vec![C32::default(); fft.spectrum_len()];
            let mut work = image.clone();
            fft.forward(&mut work, &mut spectrum);
            let mut full: Vec<C64> = image.iter().map(|v| C64::new(f64::from(*v), 0.0)).collect();
            let mut planner = FftPlanner::new();
            Fft2::new(&mut planner, w, h).forward(&mut full);
            for k in 0..fft.half_w() {
                for j in 0..h {
                    let (a, b) = (spectrum[k * h + j], full[k * h + j]);
                    assert!(
                        (f64::from(a.re) - b.re).abs() < 1e-4
                            && (f64::from(a.im) - b.im).abs() < 1e-4,
                        "{w}x{h} bin ({k}, {j}): {a} vs {b}"
                    );
                }
            }
            let mut back = vec![0.0f32; w * h];
            fft.inverse(&mut spectrum, &mut back);
            let scale = 1.0 / (w * h) as f32;
            for (a, b) in back.iter().zip(&image) {
                assert!((a * scale - b).abs() < 1e-5, "{w}x{h}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn row_ranged_transforms_agree_with_the_full_ones() {
        let (w, h) = (16, 12);
        // Nonzero only in rows 3..8.
        let image: Vec<f32> = (0..w * h)
            .map(|k| {
                if (3..8).contains(&(k / w)) {
                    ((k * 31) % 17) as f32 / 17.0 - 0.4
                } else {
                    0.0
                }
            })
            .collect();
        let mut real = RealFftPlanner::new();
        let mut complex = FftPlanner::new();
        let mut fft = RealFft2::new(&mut real, &mut complex, w, h);
        let mut full = vec![C32::default(); fft.spectrum_len()];
        let mut part = vec![C32::new(9.0, 9.0); fft.spectrum_len()];
        fft.forward(&mut image.clone(), &mut full);
        fft.forward_rows(&mut image.clone(), &mut part, 3..8);
        for (a, b) in full.iter().zip(&part) {
            assert!((a - b).norm() < 1e-4, "{a} vs {b}");
        }
        let mut back_full = vec![0.0f32; w * h];
        let mut back_part = vec![f32::NAN; w * h];
        fft.inverse(&mut full.clone(), &mut back_full);
        fft.inverse_rows(&mut full, &mut back_part, 2..6);
        for j in 0..h {
            for i in 0..w {
                let (a, b) = (back_full[j * w + i], back_part[j * w + i]);
                if (2..6).contains(&j) {
                    assert!((a - b).abs() < 1e-4, "row {j}: {a} vs {b}");
                } else {
                    assert!(b.is_nan(), "row {j} outside the range was written");
                }
            }
        }
    }
}
