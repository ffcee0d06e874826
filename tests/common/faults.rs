//! Helpers for the fault tests (`tests/faults_*.rs`): a loopback TCP link that
//! can be cut and restored, child processes made of the test binary itself
//! (so they can be SIGKILLed), a simulated robot on a corner of the demo
//! minefield, and the exactly-once check on a base station's store.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use demine_basestation::store::Store;
use demine_link::ZenohSettings;
use demine_robot::config::RobotConfig;
use demine_robot::hardware::SimBackend;
use demine_robot::runtime::{RunOptions, RunOutcome, RuntimeError, run};
use demine_robot::spool::{SavedMission, read_mission};

/// The field the test robots sweep: a 4 m x 4 m corner of the demo minefield
/// (rough ground, the buried mine M1 inside), from the scenario's start pose.
pub fn field() -> Vec<[f64; 2]> {
    vec![[-7.5, -5.0], [-3.5, -5.0], [-3.5, -1.0], [-7.5, -1.0]]
}

/// A simulated robot's config: a zenoh client of `port`, spooling in `spool`.
pub fn robot_config(robot_id: &str, port: u16, spool: Option<PathBuf>) -> RobotConfig {
    RobotConfig {
        robot_id: robot_id.into(),
        zenoh: ZenohSettings {
            mode: Some("client".into()),
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohSettings::default()
        },
        spool_dir: spool,
        ..RobotConfig::default()
    }
}

/// A simulated robot agent running in this process: a zenoh client of
/// `port`, spooling in `spool`, sweeping [`field`] at `speedup`, pausing when
/// its base station has been gone 0.5 s. Send on the returned channel to stop
/// it; the task returns its outcome.
pub fn spawn_robot(
    robot_id: &str,
    port: u16,
    spool: &Path,
    speedup: f64,
) -> (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<RunOutcome, RuntimeError>>,
) {
    let rcfg = robot_config(robot_id, port, Some(spool.to_path_buf()));
    let backend = SimBackend::from_config(&rcfg).expect("simulator");
    let opts = RunOptions {
        speedup: Some(speedup),
        max_time_s: Some(600.0),
        autostart_field: Some(field()),
        base_station_lost_s: Some(0.5),
        ..RunOptions::default()
    };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(run(rcfg, backend, opts, async {
        let _ = stop_rx.await;
    }));
    (stop_tx, task)
}

/// Stops a robot from [`spawn_robot`] and returns its outcome.
pub async fn stop_robot(
    stop: tokio::sync::oneshot::Sender<()>,
    robot: tokio::task::JoinHandle<Result<RunOutcome, RuntimeError>>,
) -> RunOutcome {
    let _ = stop.send(());
    tokio::time::timeout(Duration::from_secs(30), robot)
        .await
        .expect("the robot stops in time")
        .expect("robot task")
        .expect("robot run")
}

/// Waits (up to 30 s of wall time) until the robot's spool shows hardware
/// time `at_least_s`; returns that time.
pub async fn wait_spooled(spool: &Path, what: &str, at_least_s: f64) -> f64 {
    let sp = spool.to_path_buf();
    wait_until(what, Duration::from_secs(30), move || {
        spooled_time_s(&sp).filter(|t| *t >= at_least_s)
    })
    .await
}

/// The robot's hardware time as last saved in its spool (s), if any.
pub fn spooled_time_s(spool: &Path) -> Option<f64> {
    spooled_mission(spool).map(|m| m.hw_t_s)
}

pub fn spooled_mission(spool: &Path) -> Option<SavedMission> {
    read_mission(spool).ok().flatten()
}

/// A TCP forwarder on a loopback port to `target`: what a radio link is to
/// the robot. [`Link::cut`] drops every connection and refuses new ones until
/// [`Link::restore`].
pub struct Link {
    pub port: u16,
    cut: Arc<AtomicBool>,
    conns: Arc<Mutex<Vec<tokio::task::JoinHandle<()>>>>,
    accept: tokio::task::JoinHandle<()>,
}

impl Link {
    pub async fn start(target: u16) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind the link");
        let port = listener.local_addr().expect("link address").port();
        let cut = Arc::new(AtomicBool::new(false));
        let conns: Arc<Mutex<Vec<tokio::task::JoinHandle<()>>>> = Arc::default();
        let (cut2, conns2) = (cut.clone(), conns.clone());
        let accept = tokio::spawn(async move {
            while let Ok((mut inbound, _)) = listener.accept().await {
                if cut2.load(Ordering::SeqCst) {
                    drop(inbound);
                    continue;
                }
                let task = tokio::spawn(async move {
                    let Ok(mut outbound) =
                        tokio::net::TcpStream::connect(("127.0.0.1", target)).await
                    else {
                        return;
                    };
                    let _ = tokio::io::copy_bidirectional(&mut inbound, &mut outbound).await;
                });
                if let Ok(mut c) = conns2.lock() {
                    c.push(task);
                }
            }
        });
        Self {
            port,
            cut,
            conns,
            accept,
        }
    }

    /// Drops every connection (both ends see it close) and refuses new ones.
    pub fn cut(&self) {
        self.cut.store(true, Ordering::SeqCst);
        if let Ok(mut c) = self.conns.lock() {
            for t in c.drain(..) {
                t.abort();
            }
        }
    }

    pub fn restore(&self) {
        self.cut.store(false, Ordering::SeqCst);
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.cut();
        self.accept.abort();
    }
}

/// The environment variable that makes a test binary act as a child process.
pub const CHILD_ROLE: &str = "DEMINE_FAULT_CHILD";

/// Starts this test binary again as a child process running only the test
/// `entry` (which reads [`CHILD_ROLE`] and `env`), logging to `log`.
pub fn spawn_child(entry: &str, role: &str, env: &[(&str, String)], log: &Path) -> Child {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .expect("log file");
    let err = log.try_clone().expect("log file");
    Command::new(std::env::current_exe().expect("the test binary"))
        .args([entry, "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD_ROLE, role)
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .env("RUST_LOG", "info,zenoh=warn")
        .stdout(Stdio::from(log))
        .stderr(Stdio::from(err))
        .spawn()
        .expect("start the child process")
}

/// SIGKILLs a child and reaps it.
pub fn kill9(child: &mut Child) {
    child.kill().expect("SIGKILL");
    let _ = child.wait();
}

/// Logging for a child process (stderr, which goes to its log file).
pub fn child_logging() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(std::io::stderr)
        .try_init();
}

/// Every stored sample of `robot`, read from the store file.
pub fn stored_seqs(db: &Path, robot: &str) -> Vec<u64> {
    Store::open(db)
        .and_then(|s| s.samples_in_range(robot, 0, u64::MAX >> 1))
        .map(|v| v.into_iter().map(|s| s.seq).collect())
        .unwrap_or_default()
}

/// Waits (up to `timeout`) until the store holds samples `0..n` of `robot`,
/// then checks each is there exactly once.
pub async fn assert_exactly_once(db: &Path, robot: &str, n: u64, timeout: Duration) {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let seqs = {
            let db = db.to_path_buf();
            let robot = robot.to_string();
            tokio::task::spawn_blocking(move || stored_seqs(&db, &robot))
                .await
                .expect("read the store")
        };
        if seqs.len() as u64 >= n || tokio::time::Instant::now() >= deadline {
            let missing: Vec<u64> = {
                let have: std::collections::HashSet<u64> = seqs.iter().copied().collect();
                (0..n).filter(|s| !have.contains(s)).take(20).collect()
            };
            assert_eq!(
                seqs.len() as u64,
                n,
                "{robot}: {} samples stored, {n} published; first missing {missing:?}",
                seqs.len()
            );
            assert!(
                seqs.iter().enumerate().all(|(i, s)| *s == i as u64),
                "{robot}: seqs 0..{n} each once"
            );
            return;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Polls a blocking check every 100 ms until it holds or `timeout` passes.
pub async fn wait_until<T: Send + 'static>(
    what: &str,
    timeout: Duration,
    f: impl Fn() -> Option<T> + Send + Sync + 'static,
) -> T {
    let f = Arc::new(f);
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let g = f.clone();
        if let Some(v) = tokio::task::spawn_blocking(move || g())
            .await
            .expect("check")
        {
            return v;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}
