//! `demine-robot`: the robot agent binary. Parses flags, sets up logging, builds
//! the configured hardware backend (the simulator, or a Husky on ROS 2 with a
//! VMP3 when the config says `backend = "husky-ros2"`) and runs the agent until
//! Ctrl-C or SIGTERM.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use demine_hw::config::HuskyConfig;
use demine_link::ZenohArgs;
use demine_robot::config::{Deployment, RobotConfig};
use demine_robot::hardware::SimBackend;
use demine_robot::husky::HuskyBackend;
use demine_robot::runtime::{RunOptions, RunOutcome, run};

#[derive(Parser)]
#[command(
    name = "demine-robot",
    about = "demine robot agent (simulator backend by default)"
)]
struct Cli {
    /// TOML configuration: deploy/robot.toml (simulator) or
    /// deploy/husky-ros2.toml (a real Husky and VMP3).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Serial device of the VMP3 (Husky backend); overrides `vmp3.port`.
    #[arg(long)]
    vmp3_port: Option<String>,
    /// Robot id in the key space.
    #[arg(long)]
    robot_id: Option<String>,
    /// Simulated seconds per wall second (simulator backend; the Husky runs in real time).
    #[arg(long, default_value_t = 1.0)]
    speedup: f64,
    /// Start a mission over this GeoJSON Polygon (local metric frame) without a
    /// base station: for bench tests only.
    #[arg(long)]
    autostart_field: Option<PathBuf>,
    /// Folder of the durable spool (unacknowledged samples, the mission);
    /// overrides `spool_dir`. Started on a spool holding an unfinished
    /// mission, the agent resumes it.
    #[arg(long)]
    spool_dir: Option<PathBuf>,
    /// Pause the mission once no base station has been alive for this long
    /// (s, wall time), resuming when one is back (simulator backend; the
    /// Husky's comes from its watchdog config).
    #[arg(long)]
    base_station_lost_s: Option<f64>,
    /// Exit once the mission is complete.
    #[arg(long)]
    exit_on_complete: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        // Logs on stderr: stdout carries the run's outcome as JSON.
        .with_writer(std::io::stderr)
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
    let Deployment {
        robot: mut cfg,
        husky,
    } = match &cli.config {
        Some(p) => Deployment::load(p).with_context(|| format!("loading {}", p.display()))?,
        None => Deployment {
            robot: RobotConfig::default(),
            husky: None,
        },
    };
    cfg.zenoh = cfg.zenoh.clone().with_args(&cli.zenoh);
    if let Some(id) = cli.robot_id {
        cfg.robot_id = id;
    }
    if let Some(dir) = cli.spool_dir {
        cfg.spool_dir = Some(dir);
    }
    let autostart_field = match &cli.autostart_field {
        Some(p) => Some(read_polygon(p)?),
        None => None,
    };
    let rt = tokio::runtime::Runtime::new()?;
    let outcome = match husky {
        Some(mut husky) => {
            if let Some(port) = cli.vmp3_port {
                husky.vmp3.port = port;
            }
            if cli.speedup != 1.0 {
                tracing::warn!(
                    speedup = cli.speedup,
                    "--speedup ignored: the Husky runs in real time"
                );
            }
            rt.block_on(run_husky(cfg, husky, autostart_field, cli.exit_on_complete))?
        }
        None => {
            anyhow::ensure!(
                cli.vmp3_port.is_none(),
                "--vmp3-port needs a husky-ros2 config (backend = \"husky-ros2\")"
            );
            let backend = SimBackend::from_config(&cfg)
                .with_context(|| format!("starting the simulator on {}", cfg.sim.scenario))?;
            let opts = RunOptions {
                speedup: Some(cli.speedup),
                autostart_field,
                exit_on_complete: cli.exit_on_complete,
                base_station_lost_s: cli.base_station_lost_s,
                ..RunOptions::default()
            };
            rt.block_on(run(cfg, backend, opts, shutdown_signal()))?
        }
    };
    println!("{}", serde_json::to_string_pretty(&outcome)?);
    Ok(())
}

/// Runs the agent on the real Husky and VMP3 (wall clock from start-up).
async fn run_husky(
    cfg: RobotConfig,
    husky: HuskyConfig,
    autostart_field: Option<Vec<[f64; 2]>>,
    exit_on_complete: bool,
) -> anyhow::Result<RunOutcome> {
    let start = std::time::Instant::now();
    let clock: demine_hw::vmp3::Clock = std::sync::Arc::new(move || start.elapsed().as_secs_f64());
    let opts = RunOptions {
        speedup: None,
        autostart_field,
        exit_on_complete,
        base_station_lost_s: husky.watchdog.base_station_lost().map(|d| d.as_secs_f64()),
        ..RunOptions::default()
    };
    let backend = HuskyBackend::start(husky, &cfg.zenoh, clock)
        .await
        .context("starting the husky backend")?;
    Ok(run(cfg, backend, opts, shutdown_signal()).await?)
}

/// Resolves on Ctrl-C or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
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
    let mut pts: Vec<[f64; 2]> = ring
        .iter()
        .filter_map(|p| Some([p.get(0)?.as_f64()?, p.get(1)?.as_f64()?]))
        .collect();
    // RFC 7946 rings repeat their first position at the end.
    if pts.len() > 1 && pts.first() == pts.last() {
        pts.pop();
    }
    anyhow::ensure!(
        pts.len() >= 3,
        "polygon in {} has fewer than 3 vertices",
        path.display()
    );
    Ok(pts)
}
