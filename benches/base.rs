//! Base-station benchmarks, a program that prints its figures (run with
//! `cargo bench --workspace --bench base`; `-- --quick` for a short run):
//!
//! 1. raw zenoh throughput of detector batches from a client session to a
//!    router session over TCP loopback, on this machine, in this run;
//! 2. sustained ingest of the same batches from zenoh into the SQLite store
//!    through a running base station, checking none is lost, and its ratio
//!    to (1);
//! 3. API latency (p50, p99) with 20 dashboard clients polling
//!    `/api/robots`, `/api/targets` and `/api/coverage` while each holds an
//!    SSE stream open and a robot keeps publishing.
//!
//! The goals: ingest of at least 100,000 samples/s with none lost, API p99
//! under 50 ms.

mod common;

use common::{free_port, pct};

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use demine_basestation::config::{BaseConfig, RecordingConfig};
use demine_common::geometry::Pose2;
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{
    self, Alarm, DetectorBatch, DetectorSample, Message, MissionProgress, RobotMode, Telemetry,
};
use demine_link::ZenohSettings;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use zenoh::qos::CongestionControl;
use zenoh_ext::{AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

/// Samples per batch: a robot flushes about this many at a time.
const BATCH: usize = 100;
const CLIENTS: usize = 20;

fn batch(robot: &str, i: u64) -> Vec<u8> {
    let samples = (0..BATCH as u64)
        .map(|k| {
            let seq = i * BATCH as u64 + k;
            // A boustrophedon over a 20 m x 20 m field, as a robot sweeps it.
            let (row, col) = (seq / 4000, seq % 4000);
            DetectorSample {
                t_s: seq as f64 / 90.0,
                seq,
                coil: (seq % 3) as u8,
                x_m: col as f64 * 0.005,
                y_m: (row % 100) as f64 * 0.2,
                h_m: 0.1,
                ch: [1200, -340, 5000 + (seq % 97) as i32],
                ground_m: None,
            }
        })
        .collect();
    protocol::encode(&Message::DetectorBatch(DetectorBatch {
        robot_id: robot.into(),
        samples,
    }))
}

fn settings(mode: &str, port: u16) -> ZenohSettings {
    let ep = format!("tcp/127.0.0.1:{port}");
    ZenohSettings {
        mode: Some(mode.into()),
        listen: if mode == "router" {
            vec![ep.clone()]
        } else {
            vec![]
        },
        connect: if mode == "router" { vec![] } else { vec![ep] },
        ..ZenohSettings::default()
    }
}

/// (1) Raw zenoh: router subscriber counts what a client publishes.
async fn raw_zenoh(batches: u64) -> f64 {
    let port = free_port();
    let router = demine_link::open(&settings("router", port))
        .await
        .expect("router");
    let got = Arc::new(AtomicU64::new(0));
    let counter = got.clone();
    let _sub = router
        .declare_subscriber(keys::all_robots(RobotTopic::Detector))
        .callback(move |s| {
            // Touch the payload as a consumer would.
            let n = s.payload().len() as u64;
            if n > 0 {
                counter.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .expect("subscriber");
    let client = demine_link::open(&settings("client", port))
        .await
        .expect("client");
    let publisher = client
        .declare_publisher(keys::robot_key("bench", RobotTopic::Detector))
        .congestion_control(CongestionControl::Block)
        .encoding(demine_link::cbor())
        .await
        .expect("publisher");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let payloads: Vec<Vec<u8>> = (0..batches).map(|i| batch("bench", i)).collect();
    let start = Instant::now();
    for p in payloads {
        publisher.put(p).await.expect("put");
    }
    while got.load(Ordering::Relaxed) < batches {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "raw zenoh lost samples"
        );
        tokio::time::sleep(Duration::from_micros(200)).await;
    }
    let rate = (batches * BATCH as u64) as f64 / start.elapsed().as_secs_f64();
    let _ = client.close().await;
    let _ = router.close().await;
    rate
}

fn base_config(tag: &str, recording: bool) -> (BaseConfig, u16, std::path::PathBuf) {
    let port = free_port();
    let dir = std::env::temp_dir().join(format!("demine-bench-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = BaseConfig {
        http: SocketAddr::from(([127, 0, 0, 1], 0)),
        data_dir: dir.clone(),
        zenoh: settings("router", port),
        recording: RecordingConfig {
            enabled: recording,
            ..RecordingConfig::default()
        },
        ..BaseConfig::default()
    };
    (cfg, port, dir)
}

fn metric(text: &str, name: &str) -> u64 {
    text.lines()
        .find_map(|l| {
            let (k, v) = l.split_once(' ')?;
            (k == name).then(|| v.trim().parse().ok()).flatten()
        })
        .unwrap_or(0)
}

/// (2) Ingest through a base station, publishing as a robot does.
async fn ingest(batches: u64, recording: bool) -> (f64, u64, u64) {
    let (cfg, port, dir) = base_config(if recording { "rec" } else { "norec" }, recording);
    let running = demine_basestation::start(cfg, Vec::new())
        .await
        .expect("base station");
    let client = demine_link::open(&settings("client", port))
        .await
        .expect("client");
    let publisher = client
        .declare_publisher(keys::robot_key("bench", RobotTopic::Detector))
        .encoding(demine_link::cbor())
        .congestion_control(CongestionControl::Block)
        .cache(CacheConfig::default().max_samples(1000))
        .sample_miss_detection(MissDetectionConfig::default().heartbeat(Duration::from_millis(500)))
        .publisher_detection()
        .await
        .expect("advanced publisher");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let payloads: Vec<Vec<u8>> = (0..batches).map(|i| batch("bench", i)).collect();
    let total = batches * BATCH as u64;
    let metrics = running.base.state.metrics.clone();
    let start = Instant::now();
    for p in payloads {
        publisher.put(p).await.expect("put");
    }
    while metrics.samples_stored.load(Ordering::Relaxed) < total {
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "ingest stalled at {} of {total}",
            metrics.samples_stored.load(Ordering::Relaxed)
        );
        tokio::time::sleep(Duration::from_micros(500)).await;
    }
    let elapsed = start.elapsed().as_secs_f64();
    let (_, text) = get(running.http_addr, "/metrics").await;
    let stored = metric(&text, "demine_samples_stored_total");
    let db = running.base.state.cfg.db_path();
    drop(publisher);
    let _ = client.close().await;
    running.stop().await;
    let in_db = demine_basestation::store::Store::open(&db)
        .and_then(|s| s.sample_count("bench"))
        .expect("count");
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(in_db, stored, "the counter and the store disagree");
    (total as f64 / elapsed, stored, in_db)
}

async fn get(addr: SocketAddr, path: &str) -> (u16, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    s.write_all(req.as_bytes()).await.expect("write");
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.expect("read");
    let text = String::from_utf8_lossy(&buf).to_string();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (status, text)
}

/// Opens an SSE stream and reads it until the deadline; returns bytes read.
async fn hold_sse(addr: SocketAddr, until: Instant) -> usize {
    let Ok(mut s) = tokio::net::TcpStream::connect(addr).await else {
        return 0;
    };
    let req =
        format!("GET /api/events HTTP/1.1\r\nHost: {addr}\r\nAccept: text/event-stream\r\n\r\n");
    if s.write_all(req.as_bytes()).await.is_err() {
        return 0;
    }
    let mut buf = vec![0u8; 16 * 1024];
    let mut total = 0;
    while Instant::now() < until {
        let left = until.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, s.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) | Err(_) => break,
            Ok(Ok(n)) => total += n,
        }
    }
    total
}

fn telemetry(robot: &str, seq: u64) -> Message {
    Message::Telemetry(Telemetry {
        robot_id: robot.into(),
        t_s: seq as f64 * 0.1,
        seq,
        pose: Pose2 {
            x_m: (seq % 200) as f64 * 0.1,
            y_m: (seq / 200) as f64 * 0.5,
            yaw_rad: 0.0,
        },
        lat_deg: 40.1861,
        lon_deg: -8.4156,
        speed_mps: 0.3,
        mode: RobotMode::Search,
        mission: MissionProgress::default(),
        sweep_rad: 0.2,
        lift_rad: 0.1,
        head_height_m: 0.1,
        head_contacts: 0,
        alarms_raised: 0,
        stop_reason: None,
    })
}

/// (3) API latency under 20 dashboard clients with SSE streams.
async fn api_latency(duration: Duration) -> (Vec<f64>, usize) {
    let (cfg, port, dir) = base_config("api", true);
    let running = demine_basestation::start(cfg, Vec::new())
        .await
        .expect("base station");
    let http = running.http_addr;
    let client = demine_link::open(&settings("client", port))
        .await
        .expect("client");
    // A field in progress: 3 robots with tracks, 40 targets, some coverage.
    for r in 0..3 {
        let robot = format!("husky-{r}");
        for seq in 0..300 {
            demine_link::put(
                &client,
                &keys::robot_key(&robot, RobotTopic::Telemetry),
                &telemetry(&robot, seq * 10),
            )
            .await
            .expect("telemetry");
        }
    }
    for a in 0..40u64 {
        let alarm = Message::Alarm(Alarm {
            robot_id: "husky-0".into(),
            alarm_id: a,
            x_m: (a % 8) as f64 * 2.0,
            y_m: (a / 8) as f64 * 2.0,
            strength: 700.0,
            t_s: a as f64,
            part_of: None,
        });
        demine_link::put(
            &client,
            &keys::robot_key("husky-0", RobotTopic::Alarm),
            &alarm,
        )
        .await
        .expect("alarm");
    }
    let detector_key = keys::robot_key("husky-0", RobotTopic::Detector);
    for i in 0..200 {
        client
            .put(&detector_key, batch("husky-0", i))
            .encoding(demine_link::cbor())
            .await
            .expect("detector");
    }
    tokio::time::sleep(Duration::from_secs(1)).await;

    let until = Instant::now() + duration;
    // A robot keeps publishing while the dashboards poll.
    let live = {
        let client = client.clone();
        tokio::spawn(async move {
            let mut i = 200u64;
            while Instant::now() < until {
                let _ = demine_link::put(
                    &client,
                    &keys::robot_key("husky-0", RobotTopic::Telemetry),
                    &telemetry("husky-0", 3000 + i),
                )
                .await;
                let _ = client
                    .put(&detector_key, batch("husky-0", i))
                    .encoding(demine_link::cbor())
                    .await;
                i += 1;
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
    };
    let mut tasks = Vec::new();
    for c in 0..CLIENTS {
        tasks.push(tokio::spawn(async move {
            let sse = tokio::spawn(hold_sse(http, until));
            let mut lat_ms = Vec::new();
            let paths = ["/api/robots", "/api/targets", "/api/coverage"];
            let mut k = c;
            while Instant::now() < until {
                let t = Instant::now();
                let (status, _) = get(http, paths[k % 3]).await;
                lat_ms.push(t.elapsed().as_secs_f64() * 1000.0);
                assert_eq!(status, 200);
                k += 1;
                // A dashboard polls about every 250 ms.
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
            let sse_bytes = sse.await.unwrap_or(0);
            (lat_ms, sse_bytes)
        }));
    }
    let mut all = Vec::new();
    let mut sse_streams = 0;
    for t in tasks {
        let (lat, sse_bytes) = t.await.expect("client task");
        all.extend(lat);
        if sse_bytes > 0 {
            sse_streams += 1;
        }
    }
    let _ = live.await;
    let _ = client.close().await;
    running.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
    all.sort_by(f64::total_cmp);
    (all, sse_streams)
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let batches: u64 = if quick { 2_000 } else { 10_000 };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        println!(
            "demine base-station benchmark: {} batches of {BATCH} detector samples ({} samples), {} cores",
            batches,
            batches * BATCH as u64,
            std::thread::available_parallelism().map_or(0, |n| n.get())
        );
        let raw = raw_zenoh(batches).await;
        println!("raw zenoh (client -> router, TCP loopback): {raw:>12.0} samples/s");
        for recording in [false, true] {
            let (rate, stored, in_db) = ingest(batches, recording).await;
            let total = batches * BATCH as u64;
            println!(
                "ingest into SQLite, recording {:<3}:          {rate:>12.0} samples/s  ({:.2} of raw zenoh); stored {stored} of {total}, {} lost; in the store: {in_db}",
                if recording { "on" } else { "off" },
                rate / raw,
                total - stored,
            );
        }
        let dur = Duration::from_secs(if quick { 3 } else { 10 });
        let (lat, sse) = api_latency(dur).await;
        println!(
            "API with {CLIENTS} dashboard clients ({sse} SSE streams held), {} requests: p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
            lat.len(),
            pct(&lat, 0.5),
            pct(&lat, 0.99),
            lat.last().copied().unwrap_or(f64::NAN)
        );
    });
}
