//! File-level commands: `scenarios`, `simulate` and `reconstruct`.

use std::path::Path;

use anyhow::{Context, bail};

/// Built-in scenario names, one per line.
pub fn scenarios() -> String {
    let mut out = String::new();
    for name in demine_sim::builtin_scenario_names() {
        out.push_str(name);
        out.push('\n');
    }
    out
}

/// What `simulate` did.
#[derive(Debug, Clone)]
pub struct SimulateSummary {
    pub samples: usize,
    pub target_id: String,
    /// Where the agent raised its alarm.
    pub alarm_xy: [f64; 2],
    /// Simulated time from the alarm to the end of the shape scan (s).
    pub scan_duration_s: f64,
    /// The square the agent reports as the scan's area.
    pub area: demine_robot::core::ScanArea,
    /// How far the agent's own placement of the samples is from the truth.
    pub placement_error: demine_robot::shape_scan::PlacementError,
}

/// Runs the robot agent over a scenario's target (search lane, alarm, its own
/// shape scan) and writes the coil samples as CSV (`x,y,h,value,coil[,ground]`) and the
/// truth footprint as GeoJSON. `agent` holds the agent's settings (shape
/// window, sweep speed, ...); `placement` says whether the samples sit where
/// the coils truly were or where the agent located them.
pub fn simulate(
    scenario: &str,
    out: &Path,
    truth: &Path,
    seed: u64,
    agent: demine_robot::core::AgentConfig,
    placement: demine_robot::shape_scan::Placement,
) -> anyhow::Result<SimulateSummary> {
    let sc = demine_sim::load_scenario(scenario)
        .with_context(|| format!("loading scenario {scenario}"))?;
    let scan = demine_robot::shape_scan::agent_shape_scan_placed(&sc, seed, agent, placement)
        .with_context(|| format!("scanning scenario {scenario}"))?;
    let mut csv = String::with_capacity(scan.samples.len() * 48 + 24);
    // Only the samples in the scan's area taken with the head down, as the base
    // station takes them.
    let in_area = |s: &&demine_sim::ScanSample| scan.area.contains(s.x, s.y);
    let ceiling = demine_common::geometry::head_down_ceiling(
        scan.samples.iter().filter(in_area).map(|s| s.h),
    )
    .unwrap_or(f64::INFINITY);
    let kept: Vec<_> = scan
        .samples
        .iter()
        .zip(&scan.grounds)
        .filter(|(s, _)| in_area(s) && s.h <= ceiling)
        .collect();
    // `coil` is an extra column: each coil has its own baseline. `ground`: the ground's
    // elevation under the coil, empty where it is not known.
    let with_ground = kept.iter().any(|(_, g)| g.is_some());
    csv.push_str(if with_ground {
        "x,y,h,value,coil,ground\n"
    } else {
        "x,y,h,value,coil\n"
    });
    for (s, g) in &kept {
        csv.push_str(&format!(
            "{:.5},{:.5},{:.5},{},{}",
            s.x, s.y, s.h, s.value, s.coil
        ));
        match g {
            Some(g) if with_ground => csv.push_str(&format!(",{g:.5}\n")),
            _ if with_ground => csv.push_str(",\n"),
            _ => csv.push('\n'),
        }
    }
    std::fs::write(out, csv).with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(truth, serde_json::to_string_pretty(&scan.truth)?)
        .with_context(|| format!("writing {}", truth.display()))?;
    Ok(SimulateSummary {
        samples: kept.len(),
        target_id: scan.target_id,
        alarm_xy: scan.alarm_xy,
        area: scan.area,
        scan_duration_s: scan.scan_duration_s,
        placement_error: scan.placement_error,
    })
}

/// Reconstructs a shape from a CSV of samples; writes the result JSON and
/// optionally a PNG of raw grid, estimate and outline. `strips` tries the strip
/// primitive fit on bars too (the default method skips bars).
pub fn reconstruct(
    input: &Path,
    out: &Path,
    png: Option<&Path>,
    strips: bool,
) -> anyhow::Result<serde_json::Value> {
    let meta = std::fs::metadata(input).with_context(|| format!("reading {}", input.display()))?;
    if meta.len() > 256 * 1024 * 1024 {
        bail!(
            "{} is {} bytes: larger than the 256 MiB a shape scan can be",
            input.display(),
            meta.len()
        );
    }
    let text =
        std::fs::read_to_string(input).with_context(|| format!("reading {}", input.display()))?;
    // An optional `coil` column separates coils with different baselines.
    let coils = demine_recon::parse_coil_samples_csv(&text)
        .with_context(|| format!("{}", input.display()))?;
    let groups: Vec<&[demine_recon::Sample]> = coils.iter().map(Vec::as_slice).collect();
    let cfg = demine_recon::ReconConfig {
        strips: if strips {
            Some(demine_recon::StripPrior::default())
        } else {
            demine_recon::ReconConfig::default().strips
        },
        ..demine_recon::ReconConfig::default()
    };
    let mut rec = demine_recon::Reconstructor::new(cfg);
    let result = rec.reconstruct_coils(&groups).context("reconstructing")?;
    let json = demine_recon::result_json(&result);
    std::fs::write(out, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", out.display()))?;
    if let Some(p) = png {
        std::fs::write(p, demine_recon::render_png(&result))
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(json)
}
