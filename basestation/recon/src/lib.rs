//! Shape reconstruction of buried metal from sparse metal-detector sweeps.
//!
//! The robot stops over an alarm, steps and sweeps, and hands over scattered coil samples
//! `(x, y, h, value)`. This crate grids them ([`grid`]), removes the coil's blur by
//! deconvolving with the kernel h = 1 / (x^2 + y^2 + z^2)^3 of Dogru & Marques
//! ([`deconv`]: their Wiener filter, and a non-negative sparse solver that does better),
//! cuts the estimate into a shape with an outline, holes, parts and skeleton ([`shape`]),
//! and names it elongated, compact, loop or wire, or clutter ([`classify`]).
//!
//! It is pure: text or slices in, values and PNG bytes out; no files, clock or network.
//!
//! ```
//! use demine_recon::{parse_samples_csv, result_json, ReconConfig, Reconstructor};
//! let mut csv = String::from("x,y,h,value\n");
//! for j in 0..40 {
//!     for i in 0..40 {
//!         let (x, y) = (i as f64 * 0.01, j as f64 * 0.01);
//!         let r2 = (x - 0.2f64).powi(2) + (y - 0.2f64).powi(2) + 0.01;
//!         csv.push_str(&format!("{x},{y},0.1,{}\n", -98000.0 + 1e-3 / (r2 * r2 * r2)));
//!     }
//! }
//! let samples = parse_samples_csv(&csv)?;
//! let mut recon = Reconstructor::new(ReconConfig::default());
//! let r = recon.reconstruct(&samples)?;
//! assert_eq!(result_json(&r)["class"], "compact");
//! # Ok::<(), demine_recon::ReconError>(())
//! ```

pub mod classify;
pub mod deconv;
mod error;
pub mod grid;
pub mod metrics;
mod render;
pub mod sample;
pub mod shape;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

pub use classify::ShapeClass;
pub use deconv::{Deconvolver, SparseConfig};
pub use error::ReconError;
pub use grid::{Grid, GriddingConfig};
pub use render::render_png;
pub use sample::{
    Sample, parse_coil_samples_csv, parse_grid_csv, parse_samples_csv, validate_samples,
};
pub use shape::{Features, ShapeConfig, Threshold};

/// Which deconvolution turns the gridded scan into a metal estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The paper: Wiener filter with the kernel at the median coil height, K from the data.
    PaperWiener,
    /// Non-negative L1-regularised deconvolution (FISTA) on the supported cells.
    SparseNonNeg,
    /// Whichever won the quality table (currently [`Method::SparseNonNeg`]).
    Best,
}

impl Method {
    /// The named method `Best` stands for.
    pub fn resolved(self) -> Method {
        match self {
            Method::Best => Method::SparseNonNeg,
            m => m,
        }
    }
}

/// Everything that steers a reconstruction; defaults are the measured best.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReconConfig {
    pub method: Method,
    pub gridding: GriddingConfig,
    pub sparse: SparseConfig,
    /// Segmentation of the sparse estimate.
    pub shape: ShapeConfig,
    /// Segmentation of the Wiener estimate.
    pub wiener_shape: ShapeConfig,
    /// Kernel heights tried above the median coil height by the sparse method (m); the
    /// deepest one that still explains the data is kept (coil size and burial both widen
    /// the response). Empty: the median coil height only.
    pub z_offsets_m: Vec<f64>,
    /// A kernel height explains the data while its misfit stays within this factor of the best.
    pub z_misfit_factor: f64,
}

impl Default for ReconConfig {
    fn default() -> Self {
        Self {
            method: Method::Best,
            gridding: GriddingConfig::default(),
            sparse: SparseConfig::default(),
            shape: ShapeConfig::default(),
            wiener_shape: ShapeConfig {
                threshold: Threshold::Fraction(0.3),
                ..ShapeConfig::default()
            },
            z_offsets_m: vec![0.0, 0.015, 0.03, 0.045, 0.06, 0.08, 0.10],
            z_misfit_factor: 1.45,
        }
    }
}

impl ReconConfig {
    /// The default configuration with another method.
    pub fn with_method(method: Method) -> Self {
        Self {
            method,
            ..Self::default()
        }
    }
}

/// The outcome of one reconstruction.
#[derive(Debug, Clone, PartialEq)]
pub struct Reconstruction {
    /// GeoJSON Polygon or MultiPolygon of the metal, in the samples' x/y frame (metres).
    pub shape: Value,
    pub class: ShapeClass,
    pub confidence: f64,
    pub reason: String,
    pub features: Features,
    /// Estimated burial depth below ground (m), when the method fits one.
    pub depth_m: Option<f64>,
    /// Gridded scan, baseline removed.
    pub raw_grid: Grid,
    /// Deconvolved metal estimate on the same grid.
    pub estimate: Grid,
    /// Metal cells of the estimate (same indexing as the grids).
    pub mask: Vec<bool>,
    /// Threshold applied to the estimate.
    pub threshold: f64,
    /// The named method that ran.
    pub method: Method,
    /// Coil height used for the kernel (m).
    pub kernel_z_m: f64,
    /// Noise level of the baseline samples (counts).
    pub noise_sigma: f64,
}

/// Runs reconstructions; keeps FFT plans and kernel spectra between calls.
#[derive(Debug)]
pub struct Reconstructor {
    cfg: ReconConfig,
    deconvolver: Deconvolver,
}

impl Reconstructor {
    pub fn new(cfg: ReconConfig) -> Self {
        Self {
            cfg,
            deconvolver: Deconvolver::new(),
        }
    }

    pub fn config(&self) -> &ReconConfig {
        &self.cfg
    }

    /// Grids, deconvolves, segments and classifies the samples of one coil, in time order.
    pub fn reconstruct(&mut self, samples: &[Sample]) -> Result<Reconstruction, ReconError> {
        self.reconstruct_coils(&[samples])
    }

    /// As [`Reconstructor::reconstruct`] for several coils, each in time order (baselines
    /// and lag are removed per coil).
    pub fn reconstruct_coils(&mut self, coils: &[&[Sample]]) -> Result<Reconstruction, ReconError> {
        let all: Vec<Sample> = coils.iter().flat_map(|c| c.iter().copied()).collect();
        validate_samples(&all)?;
        let gridded = grid::grid_coils(coils, &self.cfg.gridding)?;
        let raw = gridded.grid;
        let z = gridded.median_h_m.max(0.02);
        let method = self.cfg.method.resolved();
        let (mut estimate, shape_cfg, z, depth_m) = match method {
            Method::PaperWiener => (
                self.deconvolver.wiener(&raw, z).0,
                self.cfg.wiener_shape,
                z,
                None,
            ),
            _ => {
                let z_fit = self.fit_kernel_height(&raw, z);
                let est = self.deconvolver.sparse(&raw, z_fit, &self.cfg.sparse);
                (est, self.cfg.shape, z_fit, Some(z_fit - z))
            }
        };
        estimate.support = raw.support.clone();
        let seg = shape::segment(&estimate, &shape_cfg);
        let (class, confidence, reason) = classify::classify(&seg.features);
        Ok(Reconstruction {
            shape: seg.geojson,
            class,
            confidence,
            reason,
            features: seg.features,
            depth_m,
            raw_grid: raw,
            estimate,
            mask: seg.mask,
            threshold: seg.threshold,
            method,
            kernel_z_m: z,
            noise_sigma: gridded.noise_sigma,
        })
    }
}

impl Reconstructor {
    /// Deepest kernel height whose sparse fit leaves a misfit within `z_misfit_factor` of
    /// the best: a kernel that is too shallow still fits (by spreading the metal), one that
    /// is too deep cannot reproduce the response's sharpness.
    fn fit_kernel_height(&mut self, raw: &Grid, h_m: f64) -> f64 {
        if self.cfg.z_offsets_m.len() < 2 {
            return h_m + self.cfg.z_offsets_m.first().copied().unwrap_or(0.0);
        }
        let quick = SparseConfig {
            iterations: (self.cfg.sparse.iterations / 2).max(10),
            ..self.cfg.sparse
        };
        let mut fits = Vec::new();
        for dz in self.cfg.z_offsets_m.clone() {
            let z = h_m + dz;
            let est = self.deconvolver.sparse(raw, z, &quick);
            let model = self.deconvolver.convolve(&est, z);
            let misfit: f64 = model
                .values
                .iter()
                .zip(&raw.values)
                .zip(&raw.support)
                .filter(|(_, s)| **s)
                .map(|((m, g), _)| (m - g).powi(2))
                .sum();
            fits.push((z, misfit));
        }
        let best = fits.iter().map(|f| f.1).fold(f64::INFINITY, f64::min);
        fits.iter()
            .filter(|f| f.1 <= best * self.cfg.z_misfit_factor)
            .map(|f| f.0)
            .fold(h_m, f64::max)
    }
}

/// The result as the CLI and base station store it:
/// `{shape, class, confidence, reason, features{...}, depth_m, method}`.
pub fn result_json(r: &Reconstruction) -> Value {
    let round = |v: f64, k: f64| (v * k).round() / k;
    let f = &r.features;
    json!({
        "shape": r.shape,
        "class": r.class,
        "confidence": round(r.confidence, 1e3),
        "reason": r.reason,
        "features": {
            "area_m2": round(f.area_m2, 1e6),
            "length_m": round(f.length_m, 1e4),
            "width_m": round(f.width_m, 1e4),
            "orientation_deg": round(f.orientation_deg, 10.0),
            "holes": f.holes,
            "parts": f.parts,
            "elongation": round(f.elongation, 1e3),
            "skeleton_branches": f.skeleton_branches,
            "skeleton_ends": f.skeleton_ends,
            "skeleton_length_m": round(f.skeleton_length_m, 1e4),
            "mean_width_m": round(f.mean_width_m, 1e4),
            "fill": round(f.fill, 1e3),
        },
        "depth_m": r.depth_m.map(|d| round(d, 1e4)),
        "method": r.method,
    })
}

#[cfg(test)]
mod tests;
