//! Fleet-scale benchmark, a program that prints its figures (run with
//! `cargo bench --workspace --bench fleet`; `-- --quick` for a short run,
//! `-- --robots N --secs S` to change the load): N simulated robots (20 by
//! default) sweep at real-time rates against one base station.
//!
//! The robots are the real agent runtime on the simulator, each in its own
//! zenoh session, all in a child process (this program started again), so the
//! figures of this process are the base station's own: CPU share of one core,
//! resident memory, ingest lag and API latency.
//!
//! Ingest lag is measured per detector batch, from the moment it reaches the
//! router to the moment the base station acknowledges it stored
//! (`demine/robot/{id}/stored`); a probe session in this process watches
//! both. The goal: lag under 1 s at every instant.

mod common;

use common::{free_port, pct};

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use demine_basestation::config::BaseConfig;
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{Decision, Message};
use demine_link::ZenohSettings;
use demine_robot::config::RobotConfig;
use demine_robot::hardware::SimBackend;
use demine_robot::runtime::{RunOptions, run};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

const CHILD: &str = "DEMINE_FLEET_CHILD";
/// Dashboard clients polling the API while the fleet runs.
const CLIENTS: usize = 5;

fn client_settings(port: u16) -> ZenohSettings {
    ZenohSettings {
        mode: Some("client".into()),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohSettings::default()
    }
}

/// CPU time (s) of a process, from `/proc/{pid}/stat` (utime + stime, in
/// clock ticks of 1/100 s, the Linux default).
fn cpu_s(pid: &str) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return f64::NAN;
    };
    // Fields after the command name, which is in parentheses.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

/// A line of `/proc/self/status` in MiB (VmRSS, VmHWM).
fn status_mib(key: &str) -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

async fn get(addr: SocketAddr, path: &str) -> u16 {
    let Ok(mut s) = tokio::net::TcpStream::connect(addr).await else {
        return 0;
    };
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    if s.write_all(req.as_bytes()).await.is_err() {
        return 0;
    }
    let mut buf = Vec::new();
    let _ = s.read_to_end(&mut buf).await;
    String::from_utf8_lossy(&buf)
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0)
}

/// The child: `robots` agents on their own simulators of the demo minefield,
/// real time, for `secs`; prints one line of totals.
fn child(robots: usize, port: u16, secs: f64) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async move {
        let scenario = demine_sim::load_scenario("demo-minefield").expect("demo minefield");
        let mut tasks = Vec::new();
        for i in 0..robots {
            let cfg = RobotConfig {
                robot_id: format!("fleet-{:02}", i + 1),
                zenoh: client_settings(port),
                ..RobotConfig::default()
            };
            let sim = demine_sim::Simulator::new(&scenario, 100 + i as u64).expect("simulator");
            let opts = RunOptions {
                speedup: Some(1.0),
                max_time_s: Some(secs),
                autostart_field: Some(scenario.field.clone()),
                ..RunOptions::default()
            };
            tasks.push(tokio::spawn(run(
                cfg,
                SimBackend::new(sim),
                opts,
                tokio::time::sleep(Duration::from_secs_f64(secs + 30.0)),
            )));
        }
        let (mut published, mut ok) = (0u64, 0usize);
        for t in tasks {
            if let Ok(Ok(o)) = t.await {
                published += o.samples_published;
                ok += 1;
            }
        }
        println!("fleet-child robots_ok={ok} samples_published={published}");
    });
}

/// Per-batch lag from router arrival to the base station's stored ack.
#[derive(Default)]
struct LagProbe {
    waiting: HashMap<String, VecDeque<(u64, Instant)>>,
    lags_s: Vec<f64>,
    /// Detector payload bytes seen.
    bytes: u64,
}

async fn parent(robots: usize, secs: f64) {
    let port = free_port();
    let dir = std::env::temp_dir().join(format!("demine-bench-fleet-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = BaseConfig {
        http: SocketAddr::from(([127, 0, 0, 1], 0)),
        data_dir: dir.clone(),
        zenoh: ZenohSettings {
            mode: Some("router".into()),
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohSettings::default()
        },
        auto_decision: Some(Decision::Avoid),
        ..BaseConfig::default()
    };
    let running = demine_basestation::start(cfg, Vec::new())
        .await
        .expect("base station");
    let http = running.http_addr;
    let metrics = running.base.state.metrics.clone();

    // The lag probe: its own client session, as a dashboard would be.
    let probe_session = demine_link::open(&client_settings(port))
        .await
        .expect("probe session");
    let probe = Arc::new(Mutex::new(LagProbe::default()));
    let p = probe.clone();
    let _batches = probe_session
        .declare_subscriber(keys::all_robots(RobotTopic::Detector))
        .callback(move |s| {
            let n = s.payload().len() as u64;
            if let Ok(Message::DetectorBatch(b)) = demine_link::decode_sample(&s)
                && let Some(last) = b.samples.last()
                && let Ok(mut p) = p.lock()
            {
                p.bytes += n;
                p.waiting
                    .entry(b.robot_id)
                    .or_default()
                    .push_back((last.seq, Instant::now()));
            }
        })
        .await
        .expect("detector probe");
    let p = probe.clone();
    let _stored = probe_session
        .declare_subscriber(keys::all_robots(RobotTopic::Stored))
        .callback(move |s| {
            if let Ok(Message::SamplesStored(st)) = demine_link::decode_sample(&s)
                && let Ok(mut p) = p.lock()
            {
                let now = Instant::now();
                let mut lags = Vec::new();
                if let Some(q) = p.waiting.get_mut(&st.robot_id) {
                    while q.front().is_some_and(|(seq, _)| *seq < st.next_seq) {
                        if let Some((_, at)) = q.pop_front() {
                            lags.push(now.duration_since(at).as_secs_f64());
                        }
                    }
                }
                p.lags_s.extend(lags);
            }
        })
        .await
        .expect("stored probe");

    let exe = std::env::current_exe().expect("this program");
    let mut kid = std::process::Command::new(exe)
        .env(CHILD, format!("{robots} {port} {secs}"))
        .env("RUST_LOG", "warn,zenoh=error")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("start the robots");
    let kid_pid = kid.id().to_string();
    println!(
        "demine fleet benchmark: {robots} simulated robots at real time for {secs:.0} s against one base station, {} cores",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );

    // Wait for the fleet to come online, then measure.
    let online_by = Instant::now() + Duration::from_secs(60);
    while running
        .base
        .state
        .metrics
        .robots_online
        .load(std::sync::atomic::Ordering::Relaxed)
        < robots as u64
        && Instant::now() < online_by
    {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let online = metrics
        .robots_online
        .load(std::sync::atomic::Ordering::Relaxed);
    let until = Instant::now() + Duration::from_secs_f64(secs - 2.0);
    let mut clients = Vec::new();
    for c in 0..CLIENTS {
        clients.push(tokio::spawn(async move {
            let paths = ["/api/robots", "/api/targets", "/api/coverage"];
            let (mut lat_ms, mut bad) = (Vec::new(), 0usize);
            let mut k = c;
            while Instant::now() < until {
                let t = Instant::now();
                let status = get(http, paths[k % 3]).await;
                lat_ms.push(t.elapsed().as_secs_f64() * 1000.0);
                bad += usize::from(status != 200);
                k += 1;
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
            (lat_ms, bad)
        }));
    }
    let me = std::process::id().to_string();
    let (cpu0, kid0, wall0) = (cpu_s(&me), cpu_s(&kid_pid), Instant::now());
    let stored0 = metrics
        .samples_stored
        .load(std::sync::atomic::Ordering::Relaxed);
    let mut tick = tokio::time::interval(Duration::from_secs(5));
    tick.tick().await;
    while Instant::now() < until {
        tick.tick().await;
        let lags = probe.lock().map(|p| p.lags_s.clone()).unwrap_or_default();
        let window_max = lags
            .iter()
            .rev()
            .take(robots * 50)
            .fold(0.0f64, |m, l| m.max(*l));
        println!(
            "  t={:>4.0} s  stored {:>9}  base cpu {:>5.1} %  rss {:>6.1} MiB  lag max (last 5 s) {:>6.3} s",
            wall0.elapsed().as_secs_f64(),
            metrics
                .samples_stored
                .load(std::sync::atomic::Ordering::Relaxed),
            100.0 * (cpu_s(&me) - cpu0) / wall0.elapsed().as_secs_f64(),
            status_mib("VmRSS:"),
            window_max
        );
    }
    let wall = wall0.elapsed().as_secs_f64();
    let (cpu, kid_cpu) = (cpu_s(&me) - cpu0, cpu_s(&kid_pid) - kid0);
    let stored = metrics
        .samples_stored
        .load(std::sync::atomic::Ordering::Relaxed)
        - stored0;
    let mut lat = Vec::new();
    let mut bad = 0;
    for c in clients {
        if let Ok((l, b)) = c.await {
            lat.extend(l);
            bad += b;
        }
    }
    lat.sort_by(f64::total_cmp);
    let status = kid.wait();
    let mut out = String::new();
    if let Some(mut so) = kid.stdout.take() {
        use std::io::Read;
        let _ = so.read_to_string(&mut out);
    }
    // Let the last acknowledgements in.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let mut lags = probe.lock().map(|p| p.lags_s.clone()).unwrap_or_default();
    lags.sort_by(f64::total_cmp);
    let unacked: usize = probe
        .lock()
        .map(|p| p.waiting.values().map(VecDeque::len).sum())
        .unwrap_or(0);
    let bytes = probe.lock().map(|p| p.bytes).unwrap_or(0);
    println!(
        "robots online {online} of {robots}; child {status:?}: {}",
        out.trim()
    );
    println!(
        "detector traffic: {:.0} kbit/s for the fleet ({:.1} kbit/s per robot, CBOR batches)",
        bytes as f64 * 8.0 / 1000.0 / wall,
        bytes as f64 * 8.0 / 1000.0 / wall / robots as f64
    );
    println!(
        "base station: cpu {:.1} % of one core (robots' process {:.1} %), rss {:.1} MiB (peak {:.1} MiB)",
        100.0 * cpu / wall,
        100.0 * kid_cpu / wall,
        status_mib("VmRSS:"),
        status_mib("VmHWM:")
    );
    println!(
        "ingest: {stored} samples stored in {wall:.0} s ({:.0} samples/s); lag per batch over {} batches: p50 {:.3} s, p99 {:.3} s, max {:.3} s; {unacked} batches never acknowledged",
        stored as f64 / wall,
        lags.len(),
        pct(&lags, 0.5),
        pct(&lags, 0.99),
        lags.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "API with {CLIENTS} dashboard clients, {} requests ({bad} not 200): p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        lat.len(),
        pct(&lat, 0.5),
        pct(&lat, 0.99),
        lat.last().copied().unwrap_or(f64::NAN)
    );
    let keeps_up = lags.last().is_some_and(|m| *m < 1.0) && online == robots as u64;
    println!(
        "verdict: the base station {} (lag under 1 s at every batch: {})",
        if keeps_up { "keeps up" } else { "falls behind" },
        if keeps_up { "yes" } else { "no" }
    );
    let _ = probe_session.close().await;
    running.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
}

fn arg<T: std::str::FromStr>(name: &str) -> Option<T> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
}

fn main() {
    if let Ok(spec) = std::env::var(CHILD) {
        let v: Vec<&str> = spec.split_whitespace().collect();
        let (Some(n), Some(port), Some(secs)) = (
            v.first().and_then(|s| s.parse().ok()),
            v.get(1).and_then(|s| s.parse().ok()),
            v.get(2).and_then(|s| s.parse().ok()),
        ) else {
            eprintln!("{CHILD} must be \"ROBOTS PORT SECS\", not {spec:?}");
            std::process::exit(2);
        };
        child(n, port, secs);
        return;
    }
    let quick = std::env::args().any(|a| a == "--quick");
    let robots = arg("--robots").unwrap_or(20usize).clamp(1, 100);
    let secs = arg("--secs")
        .unwrap_or(if quick { 20.0 } else { 60.0f64 })
        .max(5.0);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(parent(robots, secs));
}
