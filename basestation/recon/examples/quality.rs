//! Quality table of the reconstruction on the paper's eleven seed scenarios, scanned by the
//! simulator: IoU against the true footprint, orientation and length errors, widths,
//! skeleton ends, branches and arm tips found, and class, for the best method, the paper's
//! Wiener filter and scikit-image's Wiener tuned on the truth; then one PASS / FAIL line per
//! acceptance target of issue 5.
//!
//! Run: `cargo run --release -p demine-recon --example quality [-- --seed N] [--png DIR]`;
//! `--inputs DIR` reads the robot agent's own scans (`DIR/{scenario}.csv` and `.json`, as
//! `demine simulate` writes them) instead of the scripted scan.
//! `--misfit F`, `--lambda L`, `--threshold T`, `--dz D[,D..]` (kernel depth offsets),
//! `--iterations N`, `--z-coarsening N`, `--z-iterations N` (the depth search's grid and
//! iterations), `--floor F` (kernel cut), `--wire W` (band half-width, 0: off),
//! `--loop W` (closed loops' band, -1: as wires), `--lag N`, `--taper N`, `--ridge`,
//! `--ridge-floor F`, `--ridge-arm M`, `--offset`, `--trust-window`, `--no-trust`,
//! `--lag-shift`, `--work-cell M` (the sparse path's cell), `--upper C`, `--no-sheet`, `--sheet-caps C,C..`, `--sheet-factor F`,
//! `--sheet-lambda L`, `--sheet-iterations N`, `--sheet-steps N`, `--sheet-trust M`,
//! `--sheet-threshold T`, `--quiet-distance M`, `--quiet-fraction F`, `--no-detrend`, `--no-follow-heights`, `--no-ground` (leave out a scan's ground column),
//! `--strips` (the strip-primitive fit on bars too; the default skips bars), `--no-strips`
//! (the sheet estimate alone, the default before 2026-12-21), with `--strip-gate G`,
//! `--strip-gain G`, `--strip-width M`, `--strip-base N`, `--strip-starts N`, `--strip-no-union`,
//! `--strip-no-square`, `--strip-no-seed`, `--strip-join M`, `--strip-stub M`,
//! `--strip-square-allowance A`, `--strip-jumps M,M..`, `--strip-one-kernel`,
//! `--strip-max N`, `--strip-min-ends N`, `--strip-skip-bars`, `--strip-doubled-gap M` (0:
//! off), `--strip-doubled-misfit F` override the best method's settings,
//! `--no-skimage` skips the Python comparison, `--only NAME` runs one scenario.

use std::path::{Path, PathBuf};
use std::time::Instant;

use demine_recon::deconv::{coil_kernel, kernel_margin};
use demine_recon::metrics::{Raster, bbox, iou, orientation_error_deg, tolerant_iou};
use demine_recon::shape::{outline_geojson, segment, skeleton_tips};
use demine_recon::{
    Features, Grid, Method, ReconConfig, Reconstruction, Reconstructor, Sample, ShapeClass,
    ShapeConfig, render_png,
};
use serde_json::Value;

const SCENARIOS: [&str; 11] = [
    "seed-I-0",
    "seed-I-45",
    "seed-I-90",
    "seed-L-0",
    "seed-L-45",
    "seed-L-90",
    "seed-C-0",
    "seed-C-90",
    "seed-E-0",
    "seed-E-90",
    "seed-copper-loop",
];
/// Raster of the scores (m): fine enough for the 5 mm copper wire.
const SCORE_CELL_M: f64 = 0.0025;
/// Boundary tolerance of the tolerant IoU (m).
const TOLERANCE_M: f64 = 0.02;

#[derive(Debug, Clone, Default)]
struct Score {
    iou: f64,
    tolerant: f64,
    dilated: f64,
    orientation_err_deg: f64,
    length_err_m: f64,
    width_m: f64,
    /// Area over skeleton length (m): the strip width the shape implies.
    mean_width_m: f64,
    ends: usize,
    branches: usize,
    /// Truth arm tips (skeleton ends) with an estimated tip within `TIP_MATCH_M`.
    tips_found: usize,
    tips_truth: usize,
    class: String,
    ms: f64,
}

/// An estimated skeleton end this close to a true one finds that arm (m).
const TIP_MATCH_M: f64 = 0.05;

/// Skeleton ends of the true footprint, rasterised at 1 cm like the estimates.
fn truth_tips(truth: &Value, window: [[f64; 2]; 2]) -> Vec<[f64; 2]> {
    let cell = 0.01;
    let mut r = Raster::empty(
        window[0][0] - 0.05,
        window[0][1] - 0.05,
        window[1][0] + 0.05,
        window[1][1] + 0.05,
        cell,
    );
    r.fill_geojson(truth);
    let grid = Grid::zeros(r.nx, r.ny, r.x0_m + 0.5 * cell, r.y0_m + 0.5 * cell, cell);
    skeleton_tips(&r.cells, &grid, &ShapeConfig::default())
}

/// How many of `truth` tips have their own estimated tip within `TIP_MATCH_M` (greedy).
fn tips_found(estimated: &[[f64; 2]], truth: &[[f64; 2]]) -> usize {
    let mut free: Vec<[f64; 2]> = estimated.to_vec();
    let mut found = 0;
    for t in truth {
        let nearest = free
            .iter()
            .enumerate()
            .map(|(k, e)| (k, (e[0] - t[0]).hypot(e[1] - t[1])))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((k, d)) = nearest
            && d <= TIP_MATCH_M
        {
            free.swap_remove(k);
            found += 1;
        }
    }
    found
}

fn score(shape: &Value, truth: &Value, window: [[f64; 2]; 2]) -> (f64, f64, f64, f64, f64) {
    let (x0, y0, x1, y1) =
        bbox(&[shape, truth]).unwrap_or((window[0][0], window[0][1], window[1][0], window[1][1]));
    let pad = 0.05;
    let mut est = Raster::empty(x0 - pad, y0 - pad, x1 + pad, y1 + pad, SCORE_CELL_M);
    let mut tru = est.clone();
    est.fill_geojson(shape);
    tru.fill_geojson(truth);
    let (ea, ta) = (est.axes(), tru.axes());
    let orientation = orientation_error_deg(ea.orientation_deg, ta.orientation_deg);
    let length = if est.count() == 0 {
        ta.length
    } else {
        (ea.length - ta.length).abs()
    };
    let dilated = iou(&est, &tru.dilated(TOLERANCE_M));
    (
        iou(&est, &tru),
        tolerant_iou(&est, &tru, TOLERANCE_M),
        dilated,
        orientation,
        length,
    )
}

#[allow(clippy::too_many_arguments)]
fn scored(
    shape: &Value,
    features: &Features,
    class: String,
    tips: &[[f64; 2]],
    truth: &Value,
    window: [[f64; 2]; 2],
    true_tips: &[[f64; 2]],
    ms: f64,
) -> Score {
    let (iou, tolerant, dilated, orientation_err_deg, length_err_m) = score(shape, truth, window);
    Score {
        iou,
        tolerant,
        dilated,
        orientation_err_deg,
        length_err_m,
        width_m: features.width_m,
        mean_width_m: features.mean_width_m,
        ends: features.skeleton_ends,
        branches: features.skeleton_branches,
        tips_found: tips_found(tips, true_tips),
        tips_truth: true_tips.len(),
        class,
        ms,
    }
}

fn scored_recon(
    r: &Reconstruction,
    shape_cfg: &ShapeConfig,
    truth: &Value,
    window: [[f64; 2]; 2],
    true_tips: &[[f64; 2]],
    ms: f64,
) -> Score {
    let tips = skeleton_tips(&r.mask, &r.estimate, shape_cfg);
    scored(
        &r.shape,
        &r.features,
        r.class.to_string(),
        &tips,
        truth,
        window,
        true_tips,
        ms,
    )
}

struct Case {
    name: &'static str,
    true_tips: Vec<[f64; 2]>,
    truth_elongation: f64,
    truth: Value,
    window: [[f64; 2]; 2],
    best: Score,
    paper: Score,
    paper_recon: Reconstruction,
    skimage: Option<Score>,
    skimage_ms: Option<f64>,
}

fn write_npy(path: &Path, ny: usize, nx: usize, data: &[f64]) -> std::io::Result<()> {
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({ny}, {nx}), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, out)
}

fn read_npy(path: &Path) -> Option<Vec<f64>> {
    let bytes = std::fs::read(path).ok()?;
    let len = u16::from_le_bytes([*bytes.get(8)?, *bytes.get(9)?]) as usize;
    let body = bytes.get(10 + len..)?;
    Some(
        body.chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect(),
    )
}

fn export(dir: &Path, grid: &Grid, z_m: f64, truth: &Value) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    write_npy(&dir.join("grid.npy"), grid.ny, grid.nx, &grid.values)?;
    let support: Vec<f64> = grid
        .support
        .iter()
        .map(|s| f64::from(u8::from(*s)))
        .collect();
    write_npy(&dir.join("support.npy"), grid.ny, grid.nx, &support)?;
    let m = kernel_margin(grid.cell_m, z_m) as isize;
    let n = (2 * m + 1) as usize;
    let mut k: Vec<f64> = (-m..=m)
        .flat_map(|j| (-m..=m).map(move |i| (i, j)))
        .map(|(i, j)| coil_kernel(i as f64 * grid.cell_m, j as f64 * grid.cell_m, z_m))
        .collect();
    let sum: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    write_npy(&dir.join("kernel.npy"), n, n, &k)?;
    let mut cells = Raster::empty(
        grid.x0_m - 0.5 * grid.cell_m,
        grid.y0_m - 0.5 * grid.cell_m,
        grid.x0_m + (grid.nx as f64 - 0.5) * grid.cell_m,
        grid.y0_m + (grid.ny as f64 - 0.5) * grid.cell_m,
        grid.cell_m,
    );
    cells.fill_geojson(truth);
    let t: Vec<f64> = cells
        .cells
        .iter()
        .map(|c| f64::from(u8::from(*c)))
        .collect();
    write_npy(&dir.join("truth.npy"), grid.ny, grid.nx, &t)
}

fn run_skimage(root: &Path) -> bool {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/run_skimage.sh");
    match std::process::Command::new("bash")
        .arg(script)
        .arg(root)
        .status()
    {
        Ok(s) if s.success() => true,
        Ok(s) => {
            eprintln!("skimage script failed: {s}");
            false
        }
        Err(e) => {
            eprintln!("skimage script did not start: {e}");
            false
        }
    }
}

/// A scan as `demine simulate` wrote it: CSV `x,y,h,value,coil` and the truth GeoJSON.
/// The scan in `DIR/{name}.csv` (`x,y,h,value,coil[,ground]`) with its truth, and each
/// sample's ground elevation where the file gives it.
type ReadScan = (demine_sim::ShapeScan, Vec<Option<f64>>);

fn read_scan(dir: &std::path::Path, name: &str) -> Result<ReadScan, Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(dir.join(format!("{name}.csv")))?;
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(format!("{name}.json")))?)?;
    let mut samples = Vec::new();
    let mut grounds = Vec::new();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 5 {
            return Err(format!("{name}.csv: short row {line:?}").into());
        }
        let (x, y): (f64, f64) = (f[0].parse()?, f[1].parse()?);
        lo = [lo[0].min(x), lo[1].min(y)];
        hi = [hi[0].max(x), hi[1].max(y)];
        samples.push(demine_sim::ScanSample {
            x,
            y,
            h: f[2].parse()?,
            value: f[3].parse()?,
            coil: f[4].parse()?,
            t_s: 0.0,
        });
        grounds.push(
            f.get(5)
                .filter(|g| !g.trim().is_empty())
                .map(|g| g.trim().parse())
                .transpose()?,
        );
    }
    Ok((
        demine_sim::ShapeScan {
            samples,
            truth,
            window: [lo, hi],
            target_id: name.to_string(),
            duration_s: 0.0,
        },
        grounds,
    ))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let seed: u64 = arg("--seed").map(|s| s.parse()).transpose()?.unwrap_or(1);
    let png_dir = arg("--png").map(PathBuf::from);
    let no_skimage = args.iter().any(|a| a == "--no-skimage");
    let only = arg("--only");
    // Files written by `demine simulate` (the agent's own shape scans) instead of
    // the simulator's scripted scan: DIR/{scenario}.csv and DIR/{scenario}.json.
    let inputs = arg("--inputs").map(PathBuf::from);
    let root = std::env::temp_dir().join(format!("demine-quality-{}", std::process::id()));
    let mut best_cfg = ReconConfig::with_method(Method::Best);
    if let Some(v) = arg("--misfit") {
        best_cfg.z_misfit_factor = v.parse()?;
    }
    if let Some(v) = arg("--lambda") {
        best_cfg.sparse.lambda_rel = v.parse()?;
    }
    if let Some(v) = arg("--dz") {
        best_cfg.z_offsets_m = v.split(',').map(str::parse).collect::<Result<_, _>>()?;
    }
    if let Some(v) = arg("--iterations") {
        best_cfg.sparse.iterations = v.parse()?;
    }
    if let Some(v) = arg("--z-coarsening") {
        best_cfg.z_search_coarsening = v.parse()?;
    }
    if let Some(v) = arg("--z-full-misfit") {
        best_cfg.z_full_misfit_factor = v.parse()?;
    }
    if let Some(v) = arg("--z-full") {
        best_cfg.z_full_factor = v.parse()?;
    }
    if let Some(v) = arg("--z-iterations") {
        best_cfg.z_search_iterations = v.parse()?;
    }
    if let Some(v) = arg("--floor") {
        best_cfg.sparse.kernel_floor = v.parse()?;
    }
    if let Some(v) = arg("--wire") {
        best_cfg.wire_half_width_m = v.parse().ok().filter(|w: &f64| *w > 0.0);
    }
    if let Some(v) = arg("--loop") {
        best_cfg.loop_half_width_m = v.parse().ok().filter(|w: &f64| *w >= 0.0);
    }
    if args.iter().any(|a| a == "--no-trust") {
        best_cfg.sparse.trust_support = false;
    }
    if args.iter().any(|a| a == "--offset") {
        best_cfg.sparse.fit_offset = true;
    }
    if args.iter().any(|a| a == "--trust-window") {
        best_cfg.sparse.trust_window = true;
    }
    if args.iter().any(|a| a == "--no-ridge") {
        best_cfg.shape.ridge = None;
    }
    if let Some(v) = arg("--ridge-floor") {
        if let Some(r) = best_cfg.shape.ridge.as_mut() {
            r.floor_fraction = v.parse()?;
        }
    }
    if let Some(v) = arg("--ridge-arm") {
        if let Some(r) = best_cfg.shape.ridge.as_mut() {
            r.min_arm_m = v.parse()?;
        }
    }
    if let Some(v) = arg("--lag") {
        best_cfg.gridding.lag_samples = v.parse()?;
    }
    if args.iter().any(|a| a == "--ridge") {
        best_cfg.shape.ridge = Some(demine_recon::RidgeConfig::default());
    }
    if let Some(v) = arg("--taper") {
        best_cfg.sparse_taper_cells = v.parse()?;
    }
    if args.iter().any(|a| a == "--lag-shift") {
        best_cfg.gridding.lag_inversion = false;
    }
    if let Some(v) = arg("--work-cell") {
        best_cfg.work_cell_m = v.parse()?;
    }
    if args.iter().any(|a| a == "--no-sheet") {
        best_cfg.sheet = None;
    }
    if let Some(sheet) = best_cfg.sheet.as_mut() {
        if let Some(v) = arg("--sheet-caps") {
            sheet.caps = v.split(',').map(str::parse).collect::<Result<_, _>>()?;
        }
        if let Some(v) = arg("--sheet-factor") {
            sheet.misfit_factor = v.parse()?;
        }
        if let Some(v) = arg("--sheet-lambda") {
            sheet.lambda_rel = v.parse()?;
        }
        if let Some(v) = arg("--sheet-iterations") {
            sheet.iterations = v.parse()?;
        }
        if let Some(v) = arg("--sheet-steps") {
            sheet.step_iterations = v.parse()?;
        }
        if let Some(v) = arg("--sheet-trust") {
            sheet.trust_misfit = v.parse()?;
        }
        if let Some(v) = arg("--sheet-threshold") {
            sheet.threshold = v.parse()?;
        }
    }
    if let Some(v) = arg("--quiet-distance") {
        best_cfg.gridding.quiet_distance_m = v.parse()?;
    }
    if let Some(v) = arg("--quiet-fraction") {
        best_cfg.gridding.quiet_fraction = v.parse()?;
    }
    if args.iter().any(|a| a == "--no-detrend") {
        best_cfg.gridding.detrend = false;
    }
    if args.iter().any(|a| a == "--no-follow-heights") {
        best_cfg.follow_heights = false;
    }
    if args.iter().any(|a| a == "--strips") {
        best_cfg.strips = Some(demine_recon::StripPrior::default());
    }
    if args.iter().any(|a| a == "--no-strips") {
        best_cfg.strips = None;
    }
    if let Some(prior) = best_cfg.strips.as_mut() {
        if let Some(v) = arg("--strip-gate") {
            prior.gate = v.parse()?;
        }
        if let Some(v) = arg("--strip-gain") {
            prior.fit.min_gain = v.parse()?;
        }
        if let Some(v) = arg("--strip-width") {
            prior.fit.width_m = v.parse()?;
        }
        if let Some(v) = arg("--strip-base") {
            prior.fit.baseline_terms = v.parse()?;
        }
        if args.iter().any(|a| a == "--strip-no-union") {
            prior.fit.union = false;
        }
        if args.iter().any(|a| a == "--strip-no-square") {
            prior.fit.square_up = false;
        }
        if let Some(v) = arg("--strip-join") {
            prior.join_gap_m = v.parse()?;
        }
        if args.iter().any(|a| a == "--strip-one-kernel") {
            prior.follow_heights = false;
        }
        if let Some(v) = arg("--strip-stub") {
            prior.stub_m = v.parse()?;
        }
        if let Some(v) = arg("--strip-square-allowance") {
            prior.fit.square_allowance = v.parse()?;
        }
        if let Some(v) = arg("--strip-jumps") {
            prior.fit.jumps_m = v.split(',').map(str::parse).collect::<Result<_, _>>()?;
        }
        if args.iter().any(|a| a == "--strip-no-seed") {
            prior.seed_from_sheet = false;
        }
        if let Some(v) = arg("--strip-starts") {
            prior.fit.starts = v.parse()?;
        }
        if let Some(v) = arg("--strip-max") {
            prior.fit.max_strips = v.parse()?;
        }
        if let Some(v) = arg("--strip-min-ends") {
            prior.min_sheet_ends = v.parse()?;
        }
        if args.iter().any(|a| a == "--strip-skip-bars") {
            prior.skip_elongated = true;
        }
        if let Some(v) = arg("--strip-doubled-gap") {
            prior.doubled_gap_m = v.parse()?;
        }
        if let Some(v) = arg("--strip-doubled-misfit") {
            prior.doubled_misfit_factor = v.parse()?;
        }
    }
    if let Some(v) = arg("--upper") {
        best_cfg.sparse.upper_rel = v.parse()?;
    }
    if let Some(v) = arg("--threshold") {
        best_cfg.shape.threshold = demine_recon::Threshold::Fraction(v.parse()?);
    }
    let best_shape = best_cfg.shape;
    let paper_shape = ReconConfig::default().wiener_shape;
    let mut best_r = Reconstructor::new(best_cfg);
    let mut paper_r = Reconstructor::new(ReconConfig::with_method(Method::PaperWiener));
    let mut cases = Vec::new();
    for name in SCENARIOS {
        if only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        let t_scan = Instant::now();
        let scenario = demine_sim::load_scenario(name)?;
        let (scan, grounds) = match &inputs {
            Some(dir) => read_scan(dir, name)?,
            None => (
                demine_sim::scripted_shape_scan(&scenario, seed)?,
                Vec::new(),
            ),
        };
        let use_ground = !args.iter().any(|a| a == "--no-ground");
        eprintln!(
            "{name}: {} samples scanned in {:.1} s",
            scan.samples.len(),
            t_scan.elapsed().as_secs_f64()
        );
        let mut coils: Vec<Vec<Sample>> = vec![Vec::new(); 3];
        for (k, s) in scan.samples.iter().enumerate() {
            coils[usize::from(s.coil.min(2))].push(Sample {
                x: s.x,
                y: s.y,
                h: s.h,
                value: s.value,
                ground: grounds.get(k).copied().flatten().filter(|_| use_ground),
            });
        }
        let refs: Vec<&[Sample]> = coils.iter().map(Vec::as_slice).collect();
        let t = Instant::now();
        let best = best_r.reconstruct_coils(&refs)?;
        let best_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let paper = paper_r.reconstruct_coils(&refs)?;
        let paper_ms = t.elapsed().as_secs_f64() * 1e3;
        eprintln!("{name}: best {best_ms:.1} ms, paper {paper_ms:.1} ms");
        eprintln!(
            "{name}: best depth {:.1} cm, kernel z {:.1} cm, misfit {:.5}, threshold {:.3}",
            best.depth_m.unwrap_or(f64::NAN) * 100.0,
            best.kernel_z_m * 100.0,
            best.misfit_rel.unwrap_or(f64::NAN),
            best.threshold
        );
        if let Some((sf, kept)) = &best.strip_fit {
            eprintln!(
                "{name}: strips misfit {:.5} vs sheet {:.5} ({}): {}",
                sf.misfit_rel,
                best.misfit_rel.unwrap_or(f64::NAN),
                if *kept { "kept" } else { "not kept" },
                sf.strips
                    .iter()
                    .map(|s| format!(
                        "({:.3},{:.3})-({:.3},{:.3}) a{:.0}",
                        s.a[0], s.a[1], s.b[0], s.b[1], s.amplitude
                    ))
                    .collect::<Vec<_>>()
                    .join(" ")
            );
        }
        if let Some(dir) = &png_dir {
            std::fs::create_dir_all(dir)?;
            std::fs::write(dir.join(format!("recon-{name}.png")), render_png(&best))?;
            std::fs::write(
                dir.join(format!("recon-{name}-paper.png")),
                render_png(&paper),
            )?;
        }
        if !no_skimage {
            export(
                &root.join(name),
                &paper.raw_grid,
                paper.kernel_z_m,
                &scan.truth,
            )?;
        }
        let true_tips = truth_tips(&scan.truth, scan.window);
        cases.push(Case {
            name,
            best: scored_recon(
                &best,
                &best_shape,
                &scan.truth,
                scan.window,
                &true_tips,
                best_ms,
            ),
            paper: scored_recon(
                &paper,
                &paper_shape,
                &scan.truth,
                scan.window,
                &true_tips,
                paper_ms,
            ),
            true_tips,
            truth_elongation: truth_elongation(&scan.truth, scan.window),
            truth: scan.truth,
            window: scan.window,
            paper_recon: paper,
            skimage: None,
            skimage_ms: None,
        });
    }
    let skimage_ok = !no_skimage && run_skimage(&root);
    if skimage_ok {
        let shape_cfg = ReconConfig::default().wiener_shape;
        for c in &mut cases {
            let dir = root.join(c.name);
            let (Some(values), Ok(text)) = (
                read_npy(&dir.join("estimate.npy")),
                std::fs::read_to_string(dir.join("result.json")),
            ) else {
                continue;
            };
            let result: Value = serde_json::from_str(&text)?;
            let mut est = c.paper_recon.raw_grid.with_values(values);
            est.support = c.paper_recon.raw_grid.support.clone();
            let seg = segment(&est, &shape_cfg);
            let gj = outline_geojson(&seg.mask, &est);
            let (class, _, _) = demine_recon::classify::classify(&seg.features);
            let ms = result["wiener_s"].as_f64().unwrap_or(f64::NAN) * 1e3;
            let tips = skeleton_tips(&seg.mask, &est, &shape_cfg);
            c.skimage_ms = Some(ms);
            c.skimage = Some(scored(
                &gj,
                &seg.features,
                class.to_string(),
                &tips,
                &c.truth,
                c.window,
                &c.true_tips,
                ms,
            ));
        }
    }
    let _ = std::fs::remove_dir_all(&root);
    print_table(&cases, skimage_ok);
    Ok(())
}

fn row(name: &str, method: &str, s: &Score) {
    println!(
        "| {name:<16} | {method:<14} | {:>5.3} | {:>5.3} | {:>5.3} | {:>5.1} | {:>5.1} | {:>5.1} | {:>5.1} | {:>4} | {:>2} | {:>4} | {:<12} | {:>7.1} |",
        s.iou,
        s.tolerant,
        s.dilated,
        s.orientation_err_deg,
        s.length_err_m * 100.0,
        s.width_m * 100.0,
        s.mean_width_m * 100.0,
        s.ends,
        s.branches,
        format!("{}/{}", s.tips_found, s.tips_truth),
        s.class,
        s.ms
    );
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = v.collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn print_table(cases: &[Case], skimage_ok: bool) {
    println!(
        "| scenario         | method         |  IoU  | IoU±2 | IoU+2 | orErr | lenEr | width | mwid  | ends | br | arms | class        |    ms   |"
    );
    println!(
        "|------------------|----------------|-------|-------|-------|-------|-------|-------|-------|------|----|------|--------------|---------|"
    );
    for c in cases {
        row(c.name, "best", &c.best);
        row("", "paper_wiener", &c.paper);
        match &c.skimage {
            Some(s) => row("", "skimage_tuned", s),
            None => println!("| {:<16} | skimage: unavailable |", ""),
        }
    }
    println!();
    if cases.len() < SCENARIOS.len() {
        return;
    }
    let strips = &cases[..10];
    let summary = |label: &str, pick: &dyn Fn(&Case) -> Option<Score>| {
        let all: Vec<Score> = cases.iter().filter_map(pick).collect();
        let st: Vec<Score> = strips.iter().filter_map(pick).collect();
        if all.len() < cases.len() {
            println!("{label}: unavailable");
            return;
        }
        let min_strip = st.iter().map(|s| s.iou).fold(f64::INFINITY, f64::min);
        let elongated_err = st
            .iter()
            .zip(strips)
            .filter(|(_, c)| c.name.starts_with("seed-I"))
            .map(|(s, _)| s.orientation_err_deg)
            .fold(0.0, f64::max);
        println!(
            "{label}: strips mean IoU {:.3} (min {:.3}); all-11 mean IoU {:.3}, tolerant IoU±2cm {:.3}, dilated IoU+2cm {:.3}; copper loop IoU±2cm {:.3} class {}; I orientation error max {:.1} deg; E ends {:?}",
            mean(st.iter().map(|s| s.iou)),
            min_strip,
            mean(all.iter().map(|s| s.iou)),
            mean(all.iter().map(|s| s.tolerant)),
            mean(all.iter().map(|s| s.dilated)),
            all[10].tolerant,
            all[10].class,
            elongated_err,
            [all[8].ends, all[9].ends],
        );
    };
    summary("best", &|c: &Case| Some(c.best.clone()));
    summary("paper_wiener", &|c: &Case| Some(c.paper.clone()));
    summary("skimage_tuned", &|c: &Case| c.skimage.clone());
    if skimage_ok {
        let ours = mean(cases.iter().map(|c| c.best.ms));
        let paper = mean(cases.iter().map(|c| c.paper.ms));
        let theirs = mean(cases.iter().filter_map(|c| c.skimage_ms));
        println!(
            "time: best pipeline mean {ours:.2} ms, paper-Wiener pipeline {paper:.2} ms per case (samples to features); skimage wiener call alone {theirs:.2} ms; ratio skimage/best {:.4}, skimage/paper {:.3}",
            theirs / ours,
            theirs / paper
        );
    } else {
        println!("skimage: unavailable");
    }
    let loop_class = cases[10].best.class == ShapeClass::LoopOrWire.to_string();
    println!("copper loop classified loop_or_wire: {loop_class}");
    println!();
    print_checks(cases);
}

/// The acceptance targets, one PASS / FAIL line each, for the best method.
fn print_checks(cases: &[Case]) {
    let strips: Vec<&Case> = cases
        .iter()
        .filter(|c| c.name != "seed-copper-loop")
        .collect();
    let check = |ok: bool, what: &str, got: String| {
        println!("{} {what}: {got}", if ok { "PASS" } else { "FAIL" });
    };
    let strip_mean = mean(strips.iter().map(|c| c.best.iou));
    check(
        strip_mean >= 0.55,
        "strips mean IoU >= 0.55",
        format!("{strip_mean:.3}"),
    );
    let (low_name, low) = strips
        .iter()
        .map(|c| (c.name, c.best.iou))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or(("-", f64::NAN));
    check(
        low >= 0.35,
        "no strip case below IoU 0.35",
        format!("lowest {low_name} {low:.3}"),
    );
    if let Some(copper) = cases.iter().find(|c| c.name == "seed-copper-loop") {
        let ok =
            copper.best.tolerant >= 0.6 && copper.best.class == ShapeClass::LoopOrWire.to_string();
        check(
            ok,
            "copper loop IoU±2 >= 0.6 and loop/wire class",
            format!("{:.3} {}", copper.best.tolerant, copper.best.class),
        );
    }
    let all_tol = mean(cases.iter().map(|c| c.best.tolerant));
    check(
        all_tol >= 0.90,
        "mean IoU±2 over all cases >= 0.90",
        format!("{all_tol:.3} over {}", cases.len()),
    );
    let elongated: Vec<String> = cases
        .iter()
        .filter(|c| c.truth_elongation >= 2.5)
        .map(|c| format!("{} {:.1}", c.name, c.best.orientation_err_deg))
        .collect();
    let worst = cases
        .iter()
        .filter(|c| c.truth_elongation >= 2.5)
        .map(|c| c.best.orientation_err_deg)
        .fold(0.0, f64::max);
    check(
        worst <= 10.0,
        "orientation error <= 10 deg for elongated shapes (truth length/width >= 2.5)",
        elongated.join(", "),
    );
    let es: Vec<&Case> = cases
        .iter()
        .filter(|c| c.name.starts_with("seed-E"))
        .collect();
    let e_ok = !es.is_empty()
        && es
            .iter()
            .all(|c| c.best.ends == 3 && c.best.tips_truth == 3 && c.best.tips_found == 3);
    check(
        e_ok,
        "E's inner bar resolved: three skeleton ends, each within 5 cm of a true arm tip",
        es.iter()
            .map(|c| {
                format!(
                    "{} ends {} arms {}/{}",
                    c.name, c.best.ends, c.best.tips_found, c.best.tips_truth
                )
            })
            .collect::<Vec<_>>()
            .join(", "),
    );
    let is: Vec<&Case> = cases
        .iter()
        .filter(|c| c.name.starts_with("seed-I"))
        .collect();
    let i_ok = is
        .iter()
        .all(|c| (0.015..=0.06).contains(&c.best.mean_width_m));
    check(
        i_ok,
        "I's width (area / skeleton length) within 2x of 3 cm",
        is.iter()
            .map(|c| format!("{} {:.1} cm", c.name, c.best.mean_width_m * 100.0))
            .collect::<Vec<_>>()
            .join(", "),
    );
    let theirs: Vec<f64> = cases
        .iter()
        .filter_map(|c| c.skimage.as_ref().map(|s| s.iou))
        .collect();
    if theirs.len() == cases.len() {
        let (ours, theirs) = (
            mean(cases.iter().map(|c| c.best.iou)),
            mean(theirs.into_iter()),
        );
        check(
            ours > theirs,
            "beats scikit-image Wiener on mean IoU",
            format!("{ours:.3} vs {theirs:.3}"),
        );
    } else {
        println!("n/a  beats scikit-image Wiener on mean IoU: skimage unavailable");
    }
}

/// Length over width of the true footprint along its principal axis.
fn truth_elongation(truth: &Value, window: [[f64; 2]; 2]) -> f64 {
    let mut r = Raster::empty(
        window[0][0],
        window[0][1],
        window[1][0],
        window[1][1],
        SCORE_CELL_M,
    );
    r.fill_geojson(truth);
    let a = r.axes();
    a.length / a.width.max(SCORE_CELL_M)
}
