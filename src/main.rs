//! `demine`: the all-in-one CLI. Parses flags, sets up logging, calls the
//! library and maps every error to a one-line message and a non-zero exit.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use demine::demo::{self, DemoOptions};
use demine::replay::{self, ReplayOptions};
use demine_basestation::config::ReconMethod;

#[derive(Parser)]
#[command(
    name = "demine",
    version,
    about = "demine: find buried metal with a robot and judge it by its shape"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// Where `demine simulate` places its samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Positions {
    Truth,
    Agent,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a base station and simulated robots on the demo minefield.
    Demo {
        /// Number of simulated robots.
        #[arg(long, default_value_t = 1)]
        robots: usize,
        /// No browser: run for --duration-s of wall time (or until the mission
        /// completes) with an auto-policy deciding each target, then exit.
        #[arg(long)]
        headless: bool,
        /// Wall-time limit (s); headless default 600.
        #[arg(long)]
        duration_s: Option<f64>,
        /// Simulated time runs this many times faster than wall time.
        #[arg(long, default_value_t = 5.0)]
        speedup: f64,
        /// Dashboard and API address.
        #[arg(long, default_value = "127.0.0.1:8080")]
        http: SocketAddr,
        /// Zenoh endpoint the base station's router listens on.
        #[arg(long, default_value = "tcp/127.0.0.1:7447")]
        zenoh_listen: String,
        /// Data folder (default: a fresh folder under the system temp dir).
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// Password of the demo account `operator`.
        #[arg(long, default_value = "demine")]
        operator_password: String,
        /// Write the mission report as JSON here.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Always-slow sweeping without shape scans (the paper's baseline).
        #[arg(long)]
        slow_only: bool,
        /// Scenario: built-in name or TOML file.
        #[arg(long, default_value = "demo-minefield")]
        scenario: String,
        /// Simulator seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Cut each robot's strip into this many cells across y; a robot that
        /// completes its cells is given the free cell next to it. Every cell adds
        /// a perimeter lap and its own gap lanes.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=20))]
        cells_per_strip: u16,
    },
    /// Print the built-in scenario names.
    Scenarios,
    /// Run the paper's shape scan over a scenario's target; write samples and truth.
    Simulate {
        #[arg(long)]
        scenario: String,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        truth: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Robot config (TOML) whose `[agent]` settings the shape scan uses
        /// (default: the built-in defaults, as in `deploy/robot.toml`).
        #[arg(long)]
        robot_config: Option<PathBuf>,
        /// Where the samples are placed: `truth` (where the coils were) or
        /// `agent` (where the robot located them, as a live mission sends them).
        #[arg(long, value_enum, default_value_t = Positions::Truth)]
        positions: Positions,
    },
    /// Feed a base station's MCAP recording back through a fresh base station
    /// (a new store), e.g. to re-reconstruct a past day with another method.
    Replay {
        /// The recording (`{data_dir}/recordings/*.mcap`).
        file: PathBuf,
        /// Store to create (default: FILE.replay.sqlite beside the recording).
        #[arg(long)]
        db: Option<PathBuf>,
        /// Reconstruction method: best, strips or wiener.
        #[arg(long, default_value = "best")]
        method: ReconMethod,
    },
    /// The mission report from a base station's store (`{data_dir}/base.sqlite`): coverage,
    /// time per mode, wheel passes near alarms, targets; with --scenario, scored against
    /// its truth (found, missed, false alarms, IoU).
    Report {
        /// The store file.
        #[arg(long)]
        db: PathBuf,
        /// Score against this scenario's truth (built-in name or TOML file); its field
        /// is the one coverage is measured over.
        #[arg(long)]
        scenario: Option<String>,
        /// Also write the report as JSON here.
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Reconstruct a shape from a CSV of samples (x,y,h,value; optional ground: the
    /// ground's elevation under the coil, empty where not known).
    Reconstruct {
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        png: Option<PathBuf>,
        /// Fit strip primitives on bars too. The default method fits them on every
        /// other shape where the sheet estimate is trusted and keeps them where they fit
        /// better (an E's middle bar; a tenth of a second to seconds per scan).
        #[arg(long)]
        strips: bool,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,demine=info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match real_main(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("demine: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Demo {
            robots,
            headless,
            duration_s,
            speedup,
            http,
            zenoh_listen,
            data_dir,
            operator_password,
            report,
            slow_only,
            scenario,
            seed,
            cells_per_strip,
        } => {
            let opts = DemoOptions {
                robots,
                headless,
                duration_s: duration_s.or(headless.then_some(600.0)),
                speedup,
                http,
                zenoh_listen,
                data_dir,
                operator_password,
                report,
                slow_only,
                scenario,
                seed,
                cells_per_strip: usize::from(cells_per_strip),
            };
            let rt = tokio::runtime::Runtime::new()?;
            rt.block_on(demo::run(opts, async {
                let _ = tokio::signal::ctrl_c().await;
            }))?;
            Ok(())
        }
        Cmd::Scenarios => {
            print!("{}", demine::files::scenarios());
            Ok(())
        }
        Cmd::Simulate {
            scenario,
            out,
            truth,
            seed,
            robot_config,
            positions,
        } => {
            let agent = match &robot_config {
                Some(path) => demine_robot::config::Deployment::load(path)?.robot.agent,
                None => demine_robot::core::AgentConfig::default(),
            };
            let placement = match positions {
                Positions::Truth => demine_robot::shape_scan::Placement::Truth,
                Positions::Agent => demine_robot::shape_scan::Placement::Agent,
            };
            let r = demine::files::simulate(&scenario, &out, &truth, seed, agent, placement)?;
            eprintln!(
                "demine: alarm over {} at ({:.3}, {:.3}); shape scan took {:.0} simulated s over the square at ({:.3}, {:.3}), half size {:.3} m",
                r.target_id,
                r.alarm_xy[0],
                r.alarm_xy[1],
                r.scan_duration_s,
                r.area.x_m,
                r.area.y_m,
                r.area.half_size_m
            );
            let e = r.placement_error;
            eprintln!(
                "demine: the agent placed the samples {:.1} cm (rms) from where the coils were, heights {:+.1} cm off on average ({:.1} cm rms)",
                e.rms_xy_m * 100.0,
                e.mean_dh_m * 100.0,
                e.rms_dh_m * 100.0
            );
            eprintln!(
                "demine: wrote {} samples to {} and the truth to {}",
                r.samples,
                out.display(),
                truth.display()
            );
            Ok(())
        }
        Cmd::Report {
            db,
            scenario,
            report,
        } => {
            let scenario = match &scenario {
                Some(name) => Some(
                    demine_sim::load_scenario(name)
                        .map_err(|e| anyhow::anyhow!("loading scenario {name}: {e}"))?,
                ),
                None => None,
            };
            let r = demine::report::from_store(&db, scenario.as_ref())?;
            print!("{}", r.table());
            print!("{}", demine::report::robots_table(&r));
            if let Some(path) = &report {
                std::fs::write(path, serde_json::to_string_pretty(&r)?)
                    .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
                eprintln!("demine report: written to {}", path.display());
            }
            Ok(())
        }
        Cmd::Replay { file, db, method } => {
            let rt = tokio::runtime::Runtime::new()?;
            let summary = rt.block_on(replay::run(
                ReplayOptions { file, db, method },
                |p| match p.total {
                    Some(t) if t > 0 => eprintln!(
                        "replay: {}/{t} messages ({:.0}%), {} fed",
                        p.read,
                        100.0 * p.read as f64 / t as f64,
                        p.fed
                    ),
                    _ => eprintln!("replay: {} messages, {} fed", p.read, p.fed),
                },
            ))?;
            print!("{}", summary.table());
            Ok(())
        }
        Cmd::Reconstruct {
            input,
            out,
            png,
            strips,
        } => {
            let json = demine::files::reconstruct(&input, &out, png.as_deref(), strips)?;
            eprintln!(
                "demine: {} (confidence {}) written to {}",
                json["class"],
                json["confidence"],
                out.display()
            );
            Ok(())
        }
    }
}
