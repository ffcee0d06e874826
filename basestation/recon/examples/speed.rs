//! Speed of the pipeline on the benchmark window (`benches/support/window.rs`), against the
//! scikit-image script on the same CSV: prints both times and their ratio.
//!
//! Run: `cargo run --release -p demine-recon --example speed [-- --runs N] [--no-skimage]`.
//! Our figure is the median over N runs (default 200) of CSV text in memory -> features,
//! per stage and in total; the script's figure (`tools/run_skimage.sh time CSV`) is the
//! median of 20 runs of CSV file -> grid -> Wiener -> mask, and of its `wiener` call alone.

use std::time::Instant;

use demine_recon::{
    Deconvolver, GridScratch, GriddingConfig, Method, ReconConfig, Reconstructor, grid,
    parse_samples_csv, shape,
};

#[path = "../benches/support/window.rs"]
mod window;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Median milliseconds of `f` over `runs` calls.
fn time_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let runs: usize = args
        .iter()
        .position(|a| a == "--runs")
        .and_then(|i| args.get(i + 1))
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(200);
    let csv = window::window_csv();
    let samples = parse_samples_csv(&csv)?;
    let mut totals = Vec::new();
    for method in [Method::Best, Method::PaperWiener] {
        let mut recon = Reconstructor::new(ReconConfig::with_method(method));
        let mut failed = None;
        let ms = time_ms(runs, || {
            let r = parse_samples_csv(&csv).and_then(|s| recon.reconstruct(&s));
            if let Err(e) = r {
                failed = Some(e);
            }
        });
        if let Some(e) = failed {
            return Err(e.into());
        }
        println!("{method:?}: {ms:.2} ms per window (CSV text -> features, median of {runs})");
        totals.push(ms);
    }
    // The sheet prior's share: Best without it.
    let mut plain = Reconstructor::new(ReconConfig {
        sheet: None,
        ..ReconConfig::default()
    });
    let unbounded = time_ms(runs, || {
        let _ = parse_samples_csv(&csv).and_then(|s| plain.reconstruct(&s));
    });
    println!("Best without the sheet prior: {unbounded:.2} ms per window");
    // The depth search's share: Best with the kernel at the coil's height only.
    let mut surface = Reconstructor::new(ReconConfig {
        z_offsets_m: vec![0.0],
        ..ReconConfig::default()
    });
    let no_search = time_ms(runs, || {
        let _ = parse_samples_csv(&csv).and_then(|s| surface.reconstruct(&s));
    });
    println!("Best without the depth search: {no_search:.2} ms per window");
    // The full fits at the deeper depths near the coarse best: Best on the coarse choice.
    let mut coarse_only = Reconstructor::new(ReconConfig {
        z_full_factor: 0.0,
        ..ReconConfig::default()
    });
    let coarse = time_ms(runs, || {
        let _ = parse_samples_csv(&csv).and_then(|s| coarse_only.reconstruct(&s));
    });
    println!("Best on the coarse depth choice alone: {coarse:.2} ms per window");
    // Stages of the best method, as it runs them.
    let cfg = ReconConfig::default();
    let gridding = GriddingConfig {
        cell_m: cfg.work_cell_m,
        ..cfg.gridding.clone()
    };
    let gridded = grid::grid_coils(&[&samples], &gridding)?;
    let z = gridded.median_h_m + cfg.z_offsets_m.first().copied().unwrap_or(0.0);
    let mut deconvolver = Deconvolver::new();
    let fit = deconvolver.sparse(&gridded.grid, z, cfg.kernel, &cfg.sparse);
    let estimate = fit.estimate.upsampled(2);
    let parse = time_ms(runs, || {
        let _ = parse_samples_csv(&csv);
    });
    // With its buffers kept, as the reconstructor keeps them.
    let mut scratch = GridScratch::default();
    let gridding_ms = time_ms(runs, || {
        let _ = grid::grid_coils_with(&[&samples], &gridding, &mut scratch);
    });
    let solve = time_ms(runs, || {
        let _ = deconvolver.sparse(&gridded.grid, z, cfg.kernel, &cfg.sparse);
    });
    let segment = time_ms(runs, || {
        let _ = shape::segment(&estimate, &cfg.shape);
    });
    println!(
        "Best stages: parse {parse:.2} ms, grid {gridding_ms:.2} ms, solve {solve:.2} ms ({}x{} box), segment {segment:.2} ms",
        fit.estimate.nx, fit.estimate.ny
    );
    if args.iter().any(|a| a == "--no-skimage") {
        return Ok(());
    }
    let dir = std::env::temp_dir().join(format!("demine-speed-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("window.csv");
    std::fs::write(&path, &csv)?;
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/run_skimage.sh");
    let out = std::process::Command::new("bash")
        .arg(script)
        .arg("time")
        .arg(&path)
        .output()?;
    let _ = std::fs::remove_dir_all(&dir);
    let text = String::from_utf8_lossy(&out.stdout);
    let Some(line) = text.lines().rev().find(|l| l.starts_with('{')) else {
        println!(
            "scikit-image: unavailable ({})",
            String::from_utf8_lossy(&out.stderr).trim()
        );
        return Ok(());
    };
    let v: serde_json::Value = serde_json::from_str(line)?;
    let script_ms = v["script_s"].as_f64().unwrap_or(f64::NAN) * 1e3;
    let wiener_ms = v["wiener_s"].as_f64().unwrap_or(f64::NAN) * 1e3;
    println!(
        "scikit-image script on the same CSV: {script_ms:.2} ms (CSV file -> mask), its wiener call alone {wiener_ms:.2} ms"
    );
    println!(
        "ratio scikit-image script / ours: Best {:.2}x, PaperWiener {:.2}x; skimage wiener call alone / Best {:.2}x",
        script_ms / totals[0],
        script_ms / totals[1],
        wiener_ms / totals[0]
    );
    Ok(())
}
