//! `demine-robot`: the robot agent binary. Parses flags, sets up logging, builds
//! the configured hardware backend and runs the agent until Ctrl-C or SIGTERM.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use demine_link::ZenohArgs;
use demine_robot::config::RobotConfig;
use demine_robot::hardware::SimBackend;
use demine_robot::runtime::{RunOptions, run};

#[derive(Parser)]
#[command(
    name = "demine-robot",
    about = "demine robot agent (simulator backend by default)"
)]
struct Cli {
    /// TOML configuration (see deploy/robot.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Robot id in the key space.
    #[arg(long)]
    robot_id: Option<String>,
    /// Simulated seconds per wall second (simulator backend).
    #[arg(long, default_value_t = 1.0)]
    speedup: f64,
    /// Start a mission over this GeoJSON Polygon (local metric frame) without a
    /// base station: for bench tests only.
    #[arg(long)]
    autostart_field: Option<PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .init();
    match real_main(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("demine-robot: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main(cli: Cli) -> anyhow::Result<()> {
    let mut cfg = match &cli.config {
        Some(p) => RobotConfig::load(p)?,
        None => RobotConfig::default(),
    };
    cfg.zenoh = cfg.zenoh.clone().with_args(&cli.zenoh);
    if let Some(id) = cli.robot_id {
        cfg.robot_id = id;
    }
    let autostart_field = match &cli.autostart_field {
        Some(p) => Some(read_polygon(p)?),
        None => None,
    };
    let scenario = demine_sim::load_scenario(&cfg.sim.scenario)
        .with_context(|| format!("loading scenario {}", cfg.sim.scenario))?;
    let sim =
        demine_sim::Simulator::new(&scenario, cfg.sim.seed).context("starting the simulator")?;
    let opts = RunOptions {
        speedup: Some(cli.speedup),
        autostart_field,
        ..RunOptions::default()
    };
    let rt = tokio::runtime::Runtime::new()?;
    let outcome = rt.block_on(run(cfg, SimBackend::new(sim), opts, async {
        let _ = tokio::signal::ctrl_c().await;
    }))?;
    println!("{}", serde_json::to_string_pretty(&outcome)?);
    Ok(())
}

/// Reads a GeoJSON Polygon (or a Feature holding one) as its outer ring.
fn read_polygon(path: &std::path::Path) -> anyhow::Result<Vec<[f64; 2]>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("parsing {} as JSON", path.display()))?;
    let geom = if v.get("type").and_then(|t| t.as_str()) == Some("Feature") {
        &v["geometry"]
    } else {
        &v
    };
    anyhow::ensure!(
        geom.get("type").and_then(|t| t.as_str()) == Some("Polygon"),
        "{} is not a GeoJSON Polygon",
        path.display()
    );
    let ring = geom["coordinates"][0]
        .as_array()
        .context("polygon has no outer ring")?;
    let pts: Vec<[f64; 2]> = ring
        .iter()
        .filter_map(|p| Some([p.get(0)?.as_f64()?, p.get(1)?.as_f64()?]))
        .collect();
    anyhow::ensure!(
        pts.len() >= 3,
        "polygon in {} has fewer than 3 vertices",
        path.display()
    );
    Ok(pts)
}
