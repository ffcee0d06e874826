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
use demine_common::protocol::Decision;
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
    /// Cells each robot's strip is cut into across y (at least 1).
    pub cells_per_strip: usize,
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
            cells_per_strip: 1,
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

    // The field is cut into a strip per robot, and each strip into
    // `cells_per_strip` cells from south to north. Each robot starts on the
    // southern cell of its strip and, whenever it completes a cell, is given the
    // free cell next to it nearest where it stands, so a robot whose cells held
    // few objects helps its neighbour with a busy strip. One cell a strip is the
    // default: every cell adds a perimeter lap and its own gap lanes, which cost
    // more than the sharing wins (`docs/field-guide.md`).
    let rows = opts.cells_per_strip.max(1);
    let cells = demine_common::geometry::split_grid(&scenario.field, opts.robots, rows);
    let mut queue = WorkQueue::new(cells.len(), rows);
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut robots = Vec::new();
    for i in 0..opts.robots {
        let robot_id = format!("husky-{}", i + 1);
        let first = i * rows;
        let mut sc = scenario.clone();
        sc.robot_start = demine_common::geometry::strip_start(&cells[first]);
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
        // Each strip's robot is set down 1.5 m outside the field (`strip_start`), on
        // ground clear of metal: 1.3 m round it is its staging area, so a shape scan
        // of an alarm raised on the approach may turn toward it. (A lone robot starts
        // inside the field, where no ground is known clear.)
        if opts.robots > 1 {
            cfg.agent.staging_clear_m = 1.3;
        }
        // Lanes north-south in every cell, as on a whole strip.
        if rows > 1 {
            cfg.agent.planner.lane_heading_deg = Some(90.0);
        }
        // The demo ends a robot's run itself, once no strip is left for it.
        let run_opts = RunOptions {
            speedup: Some(opts.speedup),
            exit_on_complete: false,
            ..RunOptions::default()
        };
        let mut rx = stop_rx.clone();
        robots.push(DemoRobot {
            robot_id: robot_id.clone(),
            mission: (1, first),
            finished: false,
            waiting: false,
            handle: tokio::spawn(async move {
                demine_robot::runtime::run(cfg, SimBackend::new(sim), run_opts, async move {
                    let _ = rx.wait_for(|v| *v).await;
                })
                .await
            }),
        });
        queue.take(first);
    }

    // Give each robot its first strip once it is online.
    for r in &robots {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
        while !state.is_online(&r.robot_id) {
            if tokio::time::Instant::now() > deadline {
                bail!("robot {} did not come online within 20 s", r.robot_id);
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        give_mission(&state, &r.robot_id, r.mission.0, &cells[r.mission.1]).await?;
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
        if robots.iter().all(|r| r.finished || r.handle.is_finished()) {
            break;
        }
        for r in robots.iter_mut().filter(|r| !r.finished) {
            let Some((mission_id, complete, at)) = mission_state(&state, &r.robot_id).await else {
                continue;
            };
            if !(complete && mission_id == Some(r.mission.0)) {
                continue;
            }
            match queue.nearest_free(&cells, r.mission.1, at) {
                Some(next) => {
                    r.waiting = false;
                    queue.take(next);
                    r.mission = (r.mission.0 + 1, next);
                    println!(
                        "[demo] {} completed its cell; now cell {} of {}",
                        r.robot_id,
                        next + 1,
                        cells.len()
                    );
                    give_mission(&state, &r.robot_id, r.mission.0, &cells[next]).await?;
                }
                // Only cells away from this robot's are left: it waits (one next to
                // it may still come free only if another robot leaves it).
                None if queue.left() > 0 => r.waiting = true,
                None => r.finished = true,
            }
        }
        if robots.iter().all(|r| r.finished || r.waiting) {
            break;
        }
        print_progress(&state, &queue).await;
    }
    let _ = stop_tx.send(true);
    let mut outcomes: Vec<RunOutcome> = Vec::new();
    for r in robots {
        match r.handle.await {
            Ok(Ok(o)) => outcomes.push(o),
            Ok(Err(e)) => tracing::error!(robot = %r.robot_id, error = %e, "robot agent failed"),
            Err(e) => tracing::error!(robot = %r.robot_id, error = %e, "robot task panicked"),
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

/// A simulated robot of the demo and the strip it is on.
struct DemoRobot {
    robot_id: String,
    /// Mission id and strip index of the strip it was last given.
    mission: (u64, usize),
    /// No strip was left when it completed its last one.
    finished: bool,
    /// It has completed its strip; those left lie beyond strips not yet done.
    waiting: bool,
    handle: tokio::task::JoinHandle<Result<RunOutcome, demine_robot::runtime::RuntimeError>>,
}

/// Which cells of the grid (`split_grid`'s order: column by column, `rows` per
/// column) have been handed out.
#[derive(Debug, Clone)]
struct WorkQueue {
    taken: Vec<bool>,
    rows: usize,
}

impl WorkQueue {
    fn new(cells: usize, rows: usize) -> Self {
        Self {
            taken: vec![false; cells],
            rows: rows.max(1),
        }
    }

    fn take(&mut self, i: usize) {
        if let Some(t) = self.taken.get_mut(i) {
            *t = true;
        }
    }

    fn left(&self) -> usize {
        self.taken.iter().filter(|t| !**t).count()
    }

    /// The free cell next to cell `from` (sharing an edge with it) whose centre
    /// is nearest `at`: the robot that swept `from` reaches it over its own swept
    /// ground, never across a cell another robot is sweeping.
    fn nearest_free(&self, cells: &[Vec<[f64; 2]>], from: usize, at: [f64; 2]) -> Option<usize> {
        let centre = |c: &Vec<[f64; 2]>| {
            let n = c.len().max(1) as f64;
            let (x, y) = c.iter().fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
            [x / n, y / n]
        };
        let rows = self.rows;
        let next_to = |i: usize| {
            let (c, r) = ((i / rows) as i64, (i % rows) as i64);
            let (fc, fr) = ((from / rows) as i64, (from % rows) as i64);
            (c - fc).abs() + (r - fr).abs() == 1
        };
        (0..cells.len().min(self.taken.len()))
            .filter(|&i| !self.taken[i] && next_to(i) && cells[i].len() >= 3)
            .min_by(|&i, &j| {
                let (a, b) = (centre(&cells[i]), centre(&cells[j]));
                (a[0] - at[0])
                    .hypot(a[1] - at[1])
                    .total_cmp(&(b[0] - at[0]).hypot(b[1] - at[1]))
            })
    }
}

/// Sends a robot its strip (with the hazards known so far) and waits for its
/// acknowledgement, sending again if it is lost.
async fn give_mission(
    state: &std::sync::Arc<service::BaseState>,
    robot_id: &str,
    mission_id: u64,
    field: &[[f64; 2]],
) -> anyhow::Result<()> {
    for _ in 0..10 {
        let cmd_id =
            service::start_mission(state, robot_id, mission_id, field.to_vec(), "demo").await?;
        for _ in 0..20 {
            tokio::time::sleep(Duration::from_millis(50)).await;
            let r = robot_id.to_string();
            match with_store(&state.store, move |s| s.command_ack(&r, cmd_id)).await? {
                Some(true) => return Ok(()),
                Some(false) => bail!("robot {robot_id} refused mission {mission_id}"),
                None => {}
            }
        }
    }
    bail!("robot {robot_id} did not acknowledge its mission")
}

/// A robot's last reported mission id, whether it has completed it, and where it is.
async fn mission_state(
    state: &std::sync::Arc<service::BaseState>,
    robot_id: &str,
) -> Option<(Option<u64>, bool, [f64; 2])> {
    let robots = with_store(&state.store, |s| s.robots()).await.ok()?;
    let t = robots
        .into_iter()
        .find(|r| r.robot_id == robot_id)?
        .last_telemetry?;
    Some((
        t["mission_id"].as_u64(),
        t["mode"].as_str() == Some("complete"),
        [t["x_m"].as_f64()?, t["y_m"].as_f64()?],
    ))
}

async fn print_progress(state: &std::sync::Arc<service::BaseState>, queue: &WorkQueue) {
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
        "[demo] {} | cells not started {} | targets {} | decisions pending {}",
        cov.join(", "),
        queue.left(),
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

    #[test]
    fn a_robot_that_completes_its_cell_gets_the_free_cell_next_to_it() {
        let field = [[-7.5, -5.0], [7.5, -5.0], [7.5, 5.0], [-7.5, 5.0]];
        let rows = 2;
        let cells = demine_common::geometry::split_grid(&field, 3, rows);
        assert_eq!(cells.len(), 6);
        let mut q = WorkQueue::new(cells.len(), rows);
        // Each robot on the southern half of its strip.
        for c in [0, 2, 4] {
            q.take(c);
        }
        assert_eq!(q.left(), 3);
        // The west robot, done at its cell's north-east corner: the half north of it.
        assert_eq!(q.nearest_free(&cells, 0, [-5.2, -0.3]), Some(1));
        q.take(1);
        // Done there too, it may help in the middle strip's north half...
        assert_eq!(q.nearest_free(&cells, 1, [-5.2, 4.3]), Some(3));
        q.take(3);
        // ...but never takes a cell across another robot's strip.
        assert_eq!(q.nearest_free(&cells, 3, [0.0, 4.3]), Some(5));
        assert_eq!(q.nearest_free(&cells, 1, [-5.2, 4.3]), None);
        q.take(5);
        assert_eq!(q.left(), 0);
        assert_eq!(q.nearest_free(&cells, 4, [4.0, -0.2]), None);
    }
}
