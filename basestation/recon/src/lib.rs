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
mod fft;
pub mod grid;
pub mod kernel;
pub mod metrics;
mod render;
pub mod ridge;
pub mod sample;
pub mod shape;
pub mod strips;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

pub use classify::ShapeClass;
pub use deconv::{Deconvolver, HeightField, SparseConfig, SparseFit};
pub use error::ReconError;
pub use grid::{Grid, GridScratch, GriddingConfig};
pub use kernel::KernelModel;
pub use render::render_png;
pub use ridge::RidgeConfig;
pub use sample::{
    Sample, parse_coil_samples_csv, parse_grid_csv, parse_samples_csv, validate_coils,
    validate_samples,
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
    /// Gridding of the paper's Wiener path (and the cell rules of the sparse path).
    pub gridding: GriddingConfig,
    /// Working cell of the sparse path (m): the kernel passes nothing finer than a few
    /// centimetres, so the solver runs on this coarser grid.
    pub work_cell_m: f64,
    /// Cell of the upsampled estimate that is segmented into the shape (m).
    pub shape_cell_m: f64,
    /// Point-spread function of the sparse path (the Wiener path keeps the paper's).
    pub kernel: KernelModel,
    pub sparse: SparseConfig,
    /// Border taper of the sparse path's grid (cells; 0, the default: none, the solver
    /// fits only where samples are, and a taper would fade the skirt of an object near
    /// the border: the agent's windows end 6-10 cm past the object on the side it
    /// advances to).
    pub sparse_taper_cells: usize,
    /// Segmentation of the sparse estimate.
    pub shape: ShapeConfig,
    /// Segmentation of the Wiener estimate.
    pub wiener_shape: ShapeConfig,
    /// A loop or wire found by the sparse path is drawn as its skeleton widened by this
    /// much each side (m); None keeps the thresholded blob.
    pub wire_half_width_m: Option<f64>,
    /// A closed loop (a hole and no skeleton ends) is drawn as its centre line widened by
    /// this much each side (m; 0: the one-cell line): a wire loop thin enough for its hole
    /// to show is thinner than any width the estimate resolves. None: as an open wire.
    pub loop_half_width_m: Option<f64>,
    /// Kernel depths tried below the median coil height by the sparse method (m), the
    /// first being the surface calibration (default 0: with the detector's lag undone in
    /// time, the kernel at the measured coil height explains a simulated scan of the true
    /// shape to within its noise; a 2 cm shallower kernel once made up for a lag undone
    /// only by moving samples back along their track). With more than one, the
    /// shallowest whose misfit stays within `z_misfit_factor` of the best is kept: burial
    /// widens the response, and a kernel too shallow for it spreads the metal into a
    /// shape too fat (the demo's L 2 cm down came out 7-8 cm wide for its 3 cm strips).
    /// One entry: no search.
    pub z_offsets_m: Vec<f64>,
    /// A deeper kernel is chosen only where no shallower one's misfit is within this
    /// factor of the best: burial is claimed where it explains the scan clearly better.
    pub z_misfit_factor: f64,
    /// The depth search runs on the working grid coarsened this many times...
    pub z_search_coarsening: usize,
    /// ...with this many iterations per candidate depth.
    pub z_search_iterations: usize,
    /// Depths deeper than the coarse choice whose coarse misfit is within this factor of
    /// the coarse best are fitted in full beside it (the sheet prior's fit where it is
    /// on), and the depth is chosen again on the full misfits (`z_full_misfit_factor`).
    /// 0: the coarse choice stands.
    /// The coarse grid tells a kernel far too deep, but over rough ground it no longer
    /// tells a strip L 2 cm down from one at the surface (misfits within 0-1.5 % of each
    /// other), and the kernel at the surface draws each of its strips twice.
    pub z_full_factor: f64,
    /// Among the depths fitted in full, the shallowest whose misfit is within this factor
    /// of the lowest is kept (1.0: the lowest). On the demo's rough ground the L 2 cm down
    /// fits 1-10 % better in full at 2 cm than at the surface; 1.02 kept the surface on
    /// one of seven such scans.
    pub z_full_misfit_factor: f64,
    /// The uniform-sheet prior of the sparse path (None: unbounded only).
    pub sheet: Option<SheetPrior>,
    /// Strip primitives tried where the sheet prior is trusted (None: not tried).
    pub strips: Option<StripPrior>,
    /// The sparse path's kernel follows each cell's coil height (where the heights over
    /// the active box spread over at least 1 cm) instead of one kernel at the median.
    pub follow_heights: bool,
}

/// Two strips drawn within this angle of parallel may be one strip drawn twice (degrees).
const DOUBLED_MAX_ANGLE_DEG: f64 = 15.0;

/// Strip primitives in place of the sheet estimate: tried where the sheet prior is
/// trusted, kept when their misfit stays within `gate` times the sheet fit's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StripPrior {
    pub fit: strips::StripConfig,
    pub gate: f64,
    /// Strips weaker than this share of the strongest are not drawn.
    pub min_share: f64,
    /// One fit starts from the straight pieces of the sheet estimate's skeleton.
    pub seed_from_sheet: bool,
    /// Drawn, a strip end at most this far short of another strip is carried on to it (m).
    pub join_gap_m: f64,
    /// Drawn, a strip end running on at most this far past a strip across it is cut back
    /// to that strip's edge (m): a stub sticking out of a corner or a T reads as an arm.
    pub stub_m: f64,
    /// The strips' kernel follows the coil's height over the scan, as the sheet fit's
    /// does (with `ReconConfig::follow_heights`): over grass the head rides higher and
    /// the metal answers weaker there, which one kernel cannot fit.
    pub follow_heights: bool,
    /// Tried only where the sheet estimate's skeleton has at least this many ends (a
    /// branched shape such as an E; 0: everywhere). A plain bar or a bend gains little
    /// from the strips and costs a tenth of a second to seconds.
    pub min_sheet_ends: usize,
    /// Not tried where the sheet estimate reads as elongated (a bar: one strip, which
    /// the sheet already draws).
    pub skip_elongated: bool,
    /// Where the strips drawn at the depth chosen run side by side in pairs (centre
    /// lines at most this far apart, see [`strips::StripFit::doubled`]; 0: not
    /// checked), the kernel is too shallow for them: the deeper depths fitted in full
    /// are tried, shallowest first, and the first whose strips are not doubled and fit
    /// within `doubled_misfit_factor` of the doubled ones is kept. Over rough ground the
    /// L 2 cm down fits as well at the surface, as each strip drawn twice 4-6 cm apart.
    pub doubled_gap_m: f64,
    /// Two strips fit a little better than one where the kernel is too shallow: on the
    /// scripted L 2 cm down over the demo's ground the strips at 2 cm fit within
    /// 1.06-1.24x of the doubled ones' misfit at the surface.
    pub doubled_misfit_factor: f64,
}

impl StripPrior {
    /// The default method's strips: tried on every shape but a bar.
    pub fn skipping_bars() -> Self {
        Self {
            skip_elongated: true,
            ..Self::default()
        }
    }
}

impl Default for StripPrior {
    fn default() -> Self {
        Self {
            fit: strips::StripConfig::default(),
            gate: 1.0,
            min_share: 0.25,
            seed_from_sheet: true,
            join_gap_m: 0.06,
            stub_m: 0.06,
            follow_heights: true,
            min_sheet_ends: 0,
            skip_elongated: false,
            doubled_gap_m: 0.07,
            doubled_misfit_factor: 1.3,
        }
    }
}

/// A uniform metal sheet answers the same per unit area everywhere: with the estimate
/// bounded, the metal spreads into a plateau at the bound instead of collapsing into
/// spikes. The bound is searched per scan, from the loosest down, each tighter fit
/// started from the last; the tightest whose misfit stays within `misfit_factor` of the
/// loosest is kept (the most spread-out metal that still explains the data). The prior
/// is trusted only where the kernel explains the scan: when the loosest fit leaves more
/// than `trust_misfit` of the data's energy unexplained (a real detector whose kernel
/// differs, a buried or odd target), the unbounded estimate is used instead.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SheetPrior {
    /// Bounds tried, as multiples of the largest back-projected value.
    pub caps: Vec<f64>,
    pub misfit_factor: f64,
    /// L1 weight and iterations of the loosest fit; later fits run `step_iterations`.
    pub lambda_rel: f64,
    pub iterations: usize,
    pub step_iterations: usize,
    /// Relative misfit of the loosest fit above which the prior is not trusted.
    pub trust_misfit: f64,
    /// The loosest fit gives up after this many iterations if its misfit is still above
    /// `give_up_factor` times `trust_misfit`: on the seed scans the misfit after 50 of
    /// 200 iterations was at most 1.45 times the final one, so such a fit would not have
    /// been trusted, and the unbounded fit starts sooner (0: never give up).
    pub give_up_after: usize,
    pub give_up_factor: f64,
    /// Segmentation of a bounded estimate (its plateau is the bound: half of it).
    pub threshold: f64,
}

impl Default for SheetPrior {
    fn default() -> Self {
        Self {
            caps: vec![16.0, 8.0, 6.0, 4.0, 3.0],
            misfit_factor: 1.1,
            lambda_rel: 0.02,
            iterations: 200,
            step_iterations: 30,
            trust_misfit: 0.01,
            give_up_after: 50,
            give_up_factor: 2.0,
            threshold: 0.5,
        }
    }
}

impl Default for ReconConfig {
    fn default() -> Self {
        Self {
            method: Method::Best,
            gridding: GriddingConfig::default(),
            work_cell_m: 0.02,
            shape_cell_m: 0.01,
            kernel: KernelModel::CoilLoop {
                radius_m: kernel::VMP3_COIL_RADIUS_M,
            },
            sparse: SparseConfig::default(),
            sparse_taper_cells: 0,
            shape: ShapeConfig {
                threshold: Threshold::Fraction(0.35),
                ..ShapeConfig::default()
            },
            wiener_shape: ShapeConfig {
                threshold: Threshold::Fraction(0.3),
                ridge: None,
                ..ShapeConfig::default()
            },
            wire_half_width_m: Some(0.01),
            loop_half_width_m: Some(0.0),
            // Measured on the demo's recorded scans and the seed tables (docs/
            // reconstruction.md, "a depth search that prefers the surface"): 0-6 cm,
            // deeper only where it fits 5 % better.
            z_offsets_m: vec![0.0, 0.02, 0.04, 0.06],
            z_misfit_factor: 1.05,
            z_search_coarsening: 2,
            z_search_iterations: 40,
            z_full_factor: 1.2,
            z_full_misfit_factor: 1.0,
            sheet: Some(SheetPrior::default()),
            // Measured on the seed tables (docs/reconstruction.md, 2026-12-21): the
            // strips lift every input's strips mean (scripted 0.634 -> 0.721, the agent's
            // seeds 1-3 0.627 / 0.626 / 0.623 -> 0.694 / 0.749 / 0.734) and resolve the
            // E's bar; tried on bars too they cost the 5 ms budget and widen the I-45.
            strips: Some(StripPrior::skipping_bars()),
            follow_heights: true,
        }
    }
}

impl ReconConfig {
    /// The default configuration for a map already on a grid (as the real VMP3
    /// signatures are, read by [`parse_grid_csv`]): its samples have no time order, so
    /// there is no detector lag to undo along it.
    pub fn for_map() -> Self {
        let mut cfg = Self::default();
        cfg.gridding.lag_samples = 0.0;
        cfg
    }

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
    /// Gridded scan, baseline removed (1 cm for the Wiener path, the working cell for
    /// the sparse path).
    pub raw_grid: Grid,
    /// Deconvolved metal estimate: the raw grid's geometry for the Wiener path, the active
    /// box upsampled to `shape_cell_m` for the sparse path.
    pub estimate: Grid,
    /// Metal cells of the estimate (indexing of `estimate`).
    pub mask: Vec<bool>,
    /// Threshold applied to the estimate.
    pub threshold: f64,
    /// The named method that ran.
    pub method: Method,
    /// Coil height used for the kernel (m).
    pub kernel_z_m: f64,
    /// Noise level of the baseline samples (counts).
    pub noise_sigma: f64,
    /// Misfit of the sparse (or sheet) fit, relative to the data's energy.
    pub misfit_rel: Option<f64>,
    /// The strip fit, when tried, and whether it was kept.
    pub strip_fit: Option<(strips::StripFit, bool)>,
}

/// Runs reconstructions; keeps FFT plans, kernel spectra and working buffers between calls.
#[derive(Debug)]
pub struct Reconstructor {
    cfg: ReconConfig,
    deconvolver: Deconvolver,
    scratch: GridScratch,
}

impl Reconstructor {
    pub fn new(cfg: ReconConfig) -> Self {
        Self {
            cfg,
            deconvolver: Deconvolver::new(),
            scratch: GridScratch::default(),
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
        validate_coils(coils)?;
        let method = self.cfg.method.resolved();
        let gridding = match method {
            Method::PaperWiener => self.cfg.gridding.clone(),
            // The sparse solver zero-pads and measures its fit where samples are: a taper
            // would only bend the data it trusts.
            _ => GriddingConfig {
                cell_m: self.cfg.work_cell_m,
                taper_cells: self.cfg.sparse_taper_cells,
                ..self.cfg.gridding.clone()
            },
        };
        let gridded = grid::grid_coils_with(coils, &gridding, &mut self.scratch)?;
        let raw = gridded.grid;
        let h = gridded.median_h_m.max(0.02);
        let heights = match &gridded.ground {
            Some(ground) => above_object(&raw, &gridded.heights, ground),
            None => gridded.heights,
        };
        let field = self.cfg.follow_heights.then_some(HeightField {
            heights,
            reference_m: h,
        });
        self.deconvolver.set_heights(field.clone());
        let mut misfit_rel = None;
        let mut strip_fit = None;
        let (mut estimate, shape_cfg, z, depth_m) = match method {
            Method::PaperWiener => (
                self.deconvolver.wiener(&raw, h).0,
                self.cfg.wiener_shape,
                h,
                None,
            ),
            _ => {
                let ((mut z, mut fit, bounded), deeper) = self.fit_kernel_depth(&raw, h);
                let factor = (raw.cell_m / self.cfg.shape_cell_m).round().max(1.0) as usize;
                let mut estimate = fit.estimate.upsampled(factor);
                let mut kept = false;
                if bounded
                    && let Some((mut sf, mut drawn)) =
                        self.try_strips(&raw, z, &estimate, fit.misfit_rel, field.as_ref())
                {
                    if drawn.is_some()
                        && let Some((dz, dfit, dsf, ddrawn)) =
                            self.undoubled(&raw, &sf, deeper, factor, field.as_ref())
                    {
                        (z, fit, sf, drawn) = (dz, dfit, dsf, Some(ddrawn));
                    }
                    if let Some(drawn) = drawn {
                        estimate = drawn;
                        kept = true;
                    }
                    strip_fit = Some((sf, kept));
                }
                // The first offset is the surface calibration of the kernel; only deeper
                // fits read as burial.
                let surface = h + self.cfg.z_offsets_m.first().copied().unwrap_or(0.0);
                let depth = (z - surface).max(0.0);
                misfit_rel = Some(fit.misfit_rel);
                (
                    estimate,
                    match (&self.cfg.sheet, bounded) {
                        _ if kept => ShapeConfig {
                            threshold: Threshold::Fraction(0.5),
                            ..self.cfg.shape
                        },
                        (Some(sheet), true) => ShapeConfig {
                            threshold: Threshold::Fraction(sheet.threshold),
                            ..self.cfg.shape
                        },
                        _ => self.cfg.shape,
                    },
                    z,
                    Some(depth),
                )
            }
        };
        if method == Method::PaperWiener {
            estimate.support = raw.support.clone();
        }
        let mut seg = shape::segment(&estimate, &shape_cfg);
        let (class, confidence, reason) = classify::classify(&seg.features);
        if method != Method::PaperWiener && class == ShapeClass::LoopOrWire {
            let closed = seg.features.holes >= 1 && seg.features.skeleton_ends == 0;
            let half = match self.cfg.loop_half_width_m {
                Some(h) if closed => Some(h),
                _ => self.cfg.wire_half_width_m,
            };
            if let Some(half) = half {
                seg = shape::centreline_band(&seg, &estimate, &shape_cfg, half);
            }
        }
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
            misfit_rel,
            strip_fit,
        })
    }
}

/// A kernel height, the full fit there, and whether it is the sheet prior's bounded fit.
type DepthFit = (f64, SparseFit, bool);

impl Reconstructor {
    /// Where the strips kept at the depth chosen are doubled (`StripPrior::doubled_gap_m`),
    /// the first deeper full fit (bounded) whose strips are kept, not doubled, and fit
    /// within `doubled_misfit_factor` of `doubled`'s: its height, fit, strips and drawing.
    fn undoubled(
        &self,
        raw: &Grid,
        doubled: &strips::StripFit,
        deeper: Vec<DepthFit>,
        factor: usize,
        heights: Option<&HeightField>,
    ) -> Option<(f64, SparseFit, strips::StripFit, Grid)> {
        let prior = self.cfg.strips.as_ref()?;
        let is_doubled =
            |f: &strips::StripFit| f.doubled(prior.doubled_gap_m, DOUBLED_MAX_ANGLE_DEG);
        if prior.doubled_gap_m <= 0.0 || !is_doubled(doubled) {
            return None;
        }
        let limit = doubled.misfit_rel * prior.doubled_misfit_factor;
        deeper.into_iter().filter(|d| d.2).find_map(|(z, fit, _)| {
            let estimate = fit.estimate.upsampled(factor);
            let (sf, drawn) = self.try_strips(raw, z, &estimate, fit.misfit_rel, heights)?;
            let drawn = drawn.filter(|_| sf.misfit_rel <= limit && !is_doubled(&sf))?;
            Some((z, fit, sf, drawn))
        })
    }

    /// The strip fit, where the strip prior is on, and its drawing when it is kept (its
    /// misfit within the gate of the sheet fit's). Not tried on a closed loop: a wire is
    /// drawn by its centre line, and 3 cm strips would only approximate it.
    fn try_strips(
        &self,
        raw: &Grid,
        z: f64,
        sheet_estimate: &Grid,
        sheet_misfit: f64,
        heights: Option<&HeightField>,
    ) -> Option<(strips::StripFit, Option<Grid>)> {
        let (prior, sheet) = (self.cfg.strips.as_ref()?, self.cfg.sheet.as_ref()?);
        let sheet_cfg = ShapeConfig {
            threshold: Threshold::Fraction(sheet.threshold),
            ..self.cfg.shape
        };
        let seg = shape::segment(sheet_estimate, &sheet_cfg);
        let (class, _, _) = classify::classify(&seg.features);
        if class == ShapeClass::LoopOrWire
            && seg.features.holes >= 1
            && seg.features.skeleton_ends == 0
        {
            return None;
        }
        if seg.features.skeleton_ends < prior.min_sheet_ends
            || (prior.skip_elongated && class == ShapeClass::Elongated)
        {
            return None;
        }
        // The sheet estimate's skeleton seeds one of the fits.
        let seeds = if prior.seed_from_sheet {
            strips::skeleton_strips(&seg.mask, sheet_estimate, 0.012, 0.05)
        } else {
            Vec::new()
        };
        let heights = heights.filter(|_| prior.follow_heights);
        let fit =
            strips::fit_strips_following(raw, z, self.cfg.kernel, &prior.fit, &seeds, heights)?;
        let drawn = (fit.misfit_rel <= prior.gate * sheet_misfit).then(|| {
            let joints = strips::Joints {
                gap_m: prior.join_gap_m,
                stub_m: prior.stub_m,
            };
            strips::rasterise(&fit, sheet_estimate, prior.min_share, joints)
        });
        Some((fit, drawn))
    }
}

impl Reconstructor {
    /// Sparse fit at the shallowest kernel depth whose misfit stays within
    /// `z_misfit_factor` of the best: a kernel too shallow for a buried object still fits
    /// by spreading the metal, so a deeper one that fits clearly better is taken; where
    /// the depths fit about equally (a shape at the surface, whose coarse search may
    /// favour a deeper kernel by a few per cent) the surface stands. The deeper depths
    /// near the coarse best (`z_full_factor`) are then fitted in full beside that choice,
    /// and the shallowest within `z_full_misfit_factor` of the lowest full misfit is kept:
    /// over rough ground only the full fit tells a shallow burial. The fit returned is
    /// [`Reconstructor::fit_at`]'s at the depth kept, with the other full fits deeper
    /// than it, shallowest first (for the strips' check of a doubled drawing).
    fn fit_kernel_depth(&mut self, raw: &Grid, h_m: f64) -> (DepthFit, Vec<DepthFit>) {
        let (model, cfg) = (self.cfg.kernel, self.cfg.sparse);
        let offsets = self.cfg.z_offsets_m.clone();
        if offsets.len() < 2 {
            let z = h_m + offsets.first().copied().unwrap_or(0.0);
            let (fit, bounded) = self.fit_at(raw, z);
            return ((z, fit, bounded), Vec::new());
        }
        // The search runs on a coarser grid with fewer iterations: the misfit's rise
        // for a too-deep kernel shows there already.
        let coarse = raw.downsampled(self.cfg.z_search_coarsening.max(1));
        let quick = SparseConfig {
            iterations: self.cfg.z_search_iterations,
            ..cfg
        };
        let fits: Vec<(f64, f64)> = offsets
            .iter()
            .map(|dz| {
                let z = (h_m + dz).max(0.01);
                (
                    z,
                    self.deconvolver
                        .sparse(&coarse, z, model, &quick)
                        .misfit_rel,
                )
            })
            .collect();
        // The shallowest of (depth, misfit) pairs whose misfit is within `factor` of the lowest.
        let shallowest_within = |fits: &[(f64, f64)], factor: f64| -> usize {
            let best = fits.iter().map(|f| f.1).fold(f64::INFINITY, f64::min);
            (0..fits.len())
                .filter(|&k| fits[k].1 <= best * factor)
                .min_by(|&a, &b| fits[a].0.total_cmp(&fits[b].0))
                .unwrap_or(0)
        };
        let coarse_pick = shallowest_within(&fits, self.cfg.z_misfit_factor);
        if self.cfg.z_full_factor <= 0.0 {
            let z = fits[coarse_pick].0;
            let (fit, bounded) = self.fit_at(raw, z);
            return ((z, fit, bounded), Vec::new());
        }
        // The coarse choice and the deeper depths near the coarse best, fitted in full:
        // a deeper one is taken where its full misfit is the lower.
        let best = fits.iter().map(|f| f.1).fold(f64::INFINITY, f64::min);
        let mut full: Vec<DepthFit> = Vec::new();
        for (k, &(z, m)) in fits.iter().enumerate() {
            if k == coarse_pick || (z > fits[coarse_pick].0 && m <= best * self.cfg.z_full_factor) {
                let (fit, bounded) = self.fit_at(raw, z);
                full.push((z, fit, bounded));
            }
        }
        let misfits: Vec<(f64, f64)> = full.iter().map(|f| (f.0, f.1.misfit_rel)).collect();
        let kept = full.swap_remove(shallowest_within(&misfits, self.cfg.z_full_misfit_factor));
        full.retain(|f| f.0 > kept.0);
        full.sort_by(|a, b| a.0.total_cmp(&b.0));
        (kept, full)
    }

    /// The full fit at kernel height `z`: with a sheet prior, the bounded fit where the
    /// prior is trusted (the flag says which came back), else the free one.
    fn fit_at(&mut self, raw: &Grid, z: f64) -> (SparseFit, bool) {
        let (model, cfg) = (self.cfg.kernel, self.cfg.sparse);
        let Some(sheet) = self.cfg.sheet.clone() else {
            return (self.deconvolver.sparse(raw, z, model, &cfg), false);
        };
        let mut caps = sheet.caps.clone();
        caps.sort_by(|a, b| b.total_cmp(a));
        let bounded = |u: f64, iterations: usize| SparseConfig {
            upper_rel: u,
            lambda_rel: sheet.lambda_rel,
            iterations,
            ..cfg
        };
        let Some(&loosest) = caps.first() else {
            return (self.deconvolver.sparse(raw, z, model, &cfg), false);
        };
        let first = SparseConfig {
            give_up: (sheet.give_up_after > 0).then_some((
                sheet.give_up_after,
                sheet.trust_misfit * sheet.give_up_factor,
            )),
            ..bounded(loosest, sheet.iterations)
        };
        let mut chosen = self.deconvolver.sparse(raw, z, model, &first);
        if chosen.misfit_rel > sheet.trust_misfit {
            return (self.deconvolver.sparse(raw, z, model, &cfg), false);
        }
        let limit = chosen.misfit_rel * sheet.misfit_factor;
        for &u in &caps[1..] {
            let c = bounded(u, sheet.step_iterations);
            let fit =
                self.deconvolver
                    .sparse_from(raw, z, model, &c, Some(&chosen.estimate.values));
            if fit.misfit_rel > limit {
                break;
            }
            chosen = fit;
        }
        (chosen, true)
    }
}

/// The coil's height above the object per cell, where the ground's elevation under the
/// coil is known: its height above that ground plus the ground's rise above the object's
/// (the median ground over the cells where the response is at least a tenth of its peak,
/// where the object lies). Over bumps and stones the ground under the coil is not the
/// ground the object lies on.
fn above_object(raw: &Grid, heights: &Grid, ground: &Grid) -> Grid {
    let peak = raw.max_supported();
    let mut under: Vec<f64> = (0..raw.values.len())
        .filter(|&k| raw.support[k] && ground.support[k] && raw.values[k] >= 0.1 * peak)
        .map(|k| ground.values[k])
        .collect();
    if peak <= 0.0 || under.is_empty() {
        return heights.clone();
    }
    let object = grid::median(&mut under);
    let mut out = heights.clone();
    for (k, v) in out.values.iter_mut().enumerate() {
        if ground.support[k] {
            *v += ground.values[k] - object;
        }
    }
    out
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
