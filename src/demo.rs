//! `demine demo`: a base station and N simulated robots, each robot in its own
//! zenoh session connected over TCP loopback to the base station's router, on
//! a built-in minefield split between the robots. Nothing is shortcut: every
//! sample, alarm and decision crosses zenoh.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use demine_basestation::auth::{Account, Role, hash_password};
use demine_basestation::config::BaseConfig;
use demine_basestation::service::{self, with_store};
use demine_common::protocol::{CommandAction, Decision};
use demine_link::ZenohSettings;
use demine_robot::config::RobotConfig;
use demine_robot::hardware::SimBackend;
use demine_robot::runtime::{RunOptions, RunOutcome};
use tokio::sync::watch;

use crate::report::{self, Report};

/// Options of `demine demo` (the CLI contract).
#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub robots: usize,
    pub headless: bool,
    pub duration_s: Option<f64>,
    pub speedup: f64,
    pub http: SocketAddr,
    pub zenoh_listen: String,
    pub data_dir: Option<PathBuf>,
    pub operator_password: String,
    pub report: Option<PathBuf>,
    pub slow_only: bool,
    pub scenario: String,
    pub seed: u64,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            robots: 1,
            headless: false,
            duration_s: None,
            speedup: 5.0,
            http: SocketAddr::from(([127, 0, 0, 1], 8080)),
            zenoh_listen: "tcp/127.0.0.1:7447".into(),
            data_dir: None,
            operator_password: "demine".into(),
            report: None,
            slow_only: false,
            scenario: "demo-minefield".into(),
            seed: 1,
        }
    }
}

/// Turns a listen endpoint into one a client on this machine can connect to.
pub fn connect_endpoint(listen: &str) -> String {
    listen
        .replace("0.0.0.0", "127.0.0.1")
        .replace("[::]", "[::1]")
}

/// Runs the demo; returns the mission report.
pub async fn run(
    opts: DemoOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<Report> {
    if opts.robots == 0 || opts.robots > 50 {
        bail!("--robots must be between 1 and 50, not {}", opts.robots);
    }
    if !(opts.speedup > 0.0 && opts.speedup <= 10_000.0) {
        bail!("--speedup must be in (0, 10000], not {}", opts.speedup);
    }
    let scenario = demine_sim::load_scenario(&opts.scenario)
        .with_context(|| format!("loading scenario {}", opts.scenario))?;
    let data_dir = opts.data_dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!(
            "demine-demo-{}-{}",
            std::process::id(),
            service::now_ms()
        ))
    });
    let base_cfg = BaseConfig {
        http: opts.http,
        data_dir: data_dir.clone(),
        zenoh: ZenohSettings {
            mode: Some("router".into()),
            listen: vec![opts.zenoh_listen.clone()],
            ..ZenohSettings::default()
        },
        auto_decision: opts.headless.then_some(Decision::Avoid),
        ..BaseConfig::default()
    };
    let operator = Account {
        username: "operator".into(),
        role: Role::Operator,
        password_hash: hash_password(&opts.operator_password)?,
    };
    let viewer = Account {
        username: "viewer".into(),
        role: Role::Viewer,
        password_hash: hash_password("viewer")?,
    };
    let running = demine_basestation::start(base_cfg, vec![operator, viewer]).await?;
    let state = running.base.state.clone();
    println!(
        "demine demo: dashboard at http://{}/  (log in as operator / {})",
        running.http_addr, opts.operator_password
    );
    println!(
        "demine demo: zenoh router listening on {}; data in {}",
        opts.zenoh_listen,
        data_dir.display()
    );
    if let Some(path) = running.base.recording_path() {
        println!("demine demo: recording to {}", path.display());
    }

    let strips = demine_common::geometry::split_field(&scenario.field, opts.robots);
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut robots = Vec::new();
    for (i, strip) in strips.iter().enumerate() {
        let robot_id = format!("husky-{}", i + 1);
        let mut sc = scenario.clone();
        sc.robot_start = demine_common::geometry::strip_start(strip);
        if opts.robots == 1 {
            sc.robot_start = scenario.robot_start;
        }
        let sim = demine_sim::Simulator::new(&sc, opts.seed).context("starting a simulator")?;
        let mut cfg = RobotConfig {
            robot_id: robot_id.clone(),
            zenoh: ZenohSettings {
                mode: Some("client".into()),
                connect: vec![connect_endpoint(&opts.zenoh_listen)],
                ..ZenohSettings::default()
            },
            ..RobotConfig::default()
        };
        cfg.agent.slow_only = opts.slow_only;
        let run_opts = RunOptions {
            speedup: Some(opts.speedup),
            exit_on_complete: opts.headless,
            ..RunOptions::default()
        };
        let mut rx = stop_rx.clone();
        robots.push((
            robot_id.clone(),
            strip.clone(),
            tokio::spawn(async move {
                demine_robot::runtime::run(cfg, SimBackend::new(sim), run_opts, async move {
                    let _ = rx.wait_for(|v| *v).await;
                })
                .await
            }),
        ));
    }

    // Give each robot its mission once it is online; retry until acknowledged.
    for (robot_id, strip, _) in &robots {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
        while !state.is_online(robot_id) {
            if tokio::time::Instant::now() > deadline {
                bail!("robot {robot_id} did not come online within 20 s");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let mut acked = false;
        for _ in 0..10 {
            let cmd_id = service::send_command(
                &state,
                robot_id,
                CommandAction::StartMission {
                    mission_id: 1,
                    field: strip.clone(),
                },
                "demo",
            )
            .await?;
            for _ in 0..20 {
                tokio::time::sleep(Duration::from_millis(50)).await;
                let r = robot_id.clone();
                if with_store(&state.store, move |s| s.command_ack(&r, cmd_id))
                    .await?
                    .is_some()
                {
                    acked = true;
                    break;
                }
            }
            if acked {
                break;
            }
        }
        if !acked {
            bail!("robot {robot_id} did not acknowledge its mission");
        }
    }

    let started = tokio::time::Instant::now();
    let deadline = opts
        .duration_s
        .map(|s| started + Duration::from_secs_f64(s));
    tokio::pin!(shutdown);
    let mut ticker = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = ticker.tick() => {}
        }
        if deadline.is_some_and(|d| tokio::time::Instant::now() >= d) {
            break;
        }
        if robots.iter().all(|(_, _, h)| h.is_finished()) {
            break;
        }
        print_progress(&state).await;
    }
    let _ = stop_tx.send(true);
    let mut outcomes: Vec<RunOutcome> = Vec::new();
    for (robot_id, _, handle) in robots {
        match handle.await {
            Ok(Ok(o)) => outcomes.push(o),
            Ok(Err(e)) => tracing::error!(robot = %robot_id, error = %e, "robot agent failed"),
            Err(e) => tracing::error!(robot = %robot_id, error = %e, "robot task panicked"),
        }
    }
    // Let the last reconstructions land before the report reads the store.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let report = report::build(&scenario, &outcomes, &state).await?;
    println!("{}", report.table());
    if let Some(path) = &opts.report {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("demine demo: report written to {}", path.display());
    }
    running.stop().await;
    Ok(report)
}

async fn print_progress(state: &std::sync::Arc<service::BaseState>) {
    let Ok((robots, targets)) = with_store(&state.store, |s| Ok((s.robots()?, s.targets()?))).await
    else {
        return;
    };
    let cov: Vec<String> = robots
        .iter()
        .map(|r| {
            let t = r.last_telemetry.as_ref();
            let c = t
                .and_then(|t| t["coverage_fraction"].as_f64())
                .unwrap_or(0.0);
            let mode = t.and_then(|t| t["mode"].as_str()).unwrap_or("?");
            format!("{} {:.1}% {}", r.robot_id, c * 100.0, mode)
        })
        .collect();
    let pending = targets
        .iter()
        .filter(|t| t.decision.is_none() && t.state == "reconstructed")
        .count();
    println!(
        "[demo] {} | targets {} | decisions pending {}",
        cov.join(", "),
        targets.len(),
        pending
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strips_cover_the_field() {
        let field = [[0.0, 0.0], [15.0, 0.0], [15.0, 10.0], [0.0, 10.0]];
        let strips = demine_common::geometry::split_field(&field, 3);
        assert_eq!(strips.len(), 3);
        let area = |p: &Vec<[f64; 2]>| {
            (0..p.len())
                .map(|i| p[i][0] * p[(i + 1) % p.len()][1] - p[(i + 1) % p.len()][0] * p[i][1])
                .sum::<f64>()
                / 2.0
        };
        for s in &strips {
            assert!((area(s) - 50.0).abs() < 1e-9, "{s:?}");
        }
        assert_eq!(connect_endpoint("tcp/0.0.0.0:7447"), "tcp/127.0.0.1:7447");
    }
}
