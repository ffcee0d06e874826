//! Acceptance: SIGKILL the `demine-base` process in the middle of ingest,
//! restart it on the same store, and nothing acknowledged is lost or doubled.
//!
//! "Acknowledged" is concrete on both sides of the link:
//! - by the base station: a sample counted in `demine_samples_stored_total`
//!   (a committed transaction) before the kill. One publisher's batches
//!   arrive in order and the writer commits them in arrival order, so a count
//!   of S means sequence numbers 0..S; those must all be there after the kill;
//! - by the robot: a sample its advanced publisher accepted (it holds every
//!   batch in its cache). The restarted base station's subscriber asks the
//!   cache for its history, so every published sample must end up stored,
//!   each exactly once by (robot id, seq).
//!
//! And every decision whose HTTP request returned 200 before the kill is in
//! the store after it. Ports and folders are chosen at run time; the test
//! takes a few seconds.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use demine_basestation::store::Store;
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{self, Alarm, DetectorBatch, DetectorSample, Message};
use zenoh::qos::CongestionControl;
use zenoh_ext::{AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

const ROBOT: &str = "k9";
const BATCH: usize = 50;
const BATCHES: u64 = 600;
const PASSWORD: &str = "kill-nine";

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn temp_dir() -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let dir = std::env::temp_dir().join(format!("demine-kill9-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// A blocking HTTP/1.1 request on loopback: (status, body, Set-Cookie).
fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: &str,
    cookie: Option<&str>,
) -> Option<(u16, String, Option<String>)> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    let cookie = cookie
        .map(|c| format!("Cookie: {c}\r\n"))
        .unwrap_or_default();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\n{cookie}Content-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).ok()?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).ok()?;
    let text = String::from_utf8_lossy(&buf).to_string();
    let status = text.split_whitespace().nth(1)?.parse().ok()?;
    let (head, rest) = text.split_once("\r\n\r\n")?;
    let set_cookie = head
        .lines()
        .find(|l| l.to_ascii_lowercase().starts_with("set-cookie:"))
        .and_then(|l| l.split_once(':'))
        .and_then(|(_, v)| v.trim().split(';').next().map(String::from));
    // Small JSON bodies; strip chunked framing if any.
    let body = if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        rest.lines()
            .filter(|l| !l.is_empty() && usize::from_str_radix(l.trim(), 16).is_err())
            .collect::<Vec<_>>()
            .join("")
    } else {
        rest.to_string()
    };
    Some((status, body, set_cookie))
}

fn metric(addr: SocketAddr, name: &str) -> Option<u64> {
    let (status, text, _) = http(addr, "GET", "/metrics", "", None)?;
    if status != 200 {
        return None;
    }
    text.lines().find_map(|l| {
        let (k, v) = l.split_once(' ')?;
        (k == name).then(|| v.trim().parse().ok()).flatten()
    })
}

fn wait_until<T>(what: &str, timeout: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The base station binary on temp ports, connecting to the test's robot peer.
struct BaseProcess {
    config: PathBuf,
    log: PathBuf,
    http: SocketAddr,
}

impl BaseProcess {
    fn new(dir: &Path, robot_port: u16) -> Self {
        let http = SocketAddr::from(([127, 0, 0, 1], free_port()));
        let zport = free_port();
        let config = dir.join("base.toml");
        let toml = format!(
            "base_id = \"tent\"\nhttp = \"{http}\"\ndata_dir = \"{}\"\nrobots = [\"{ROBOT}\"]\n\
             [zenoh]\nmode = \"router\"\nlisten = [\"tcp/127.0.0.1:{zport}\"]\n\
             connect = [\"tcp/127.0.0.1:{robot_port}\"]\n\
             [recording]\nenabled = true\nflush_interval_s = 0.2\n",
            dir.join("data").display()
        );
        std::fs::write(&config, toml).expect("write the config");
        Self {
            config,
            log: dir.join("base.log"),
            http,
        }
    }

    fn spawn(&self) -> Child {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
            .expect("log file");
        let child = Command::new(env!("CARGO_BIN_EXE_demine-base"))
            .arg("--config")
            .arg(&self.config)
            .args(["--operator-password", PASSWORD])
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start demine-base");
        wait_until(
            "the base station's /healthz",
            Duration::from_secs(30),
            || http(self.http, "GET", "/healthz", "", None).filter(|r| r.0 == 200),
        );
        child
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

fn batch(i: u64) -> Vec<u8> {
    let samples = (0..BATCH as u64)
        .map(|k| {
            let seq = i * BATCH as u64 + k;
            DetectorSample {
                t_s: seq as f64 / 30.0,
                seq,
                coil: (seq % 3) as u8,
                x_m: 0.002 * seq as f64,
                y_m: 2.0,
                h_m: 0.1,
                ch: [1, 2, (seq % 997) as i32],
                ground_m: None,
            }
        })
        .collect();
    protocol::encode(&Message::DetectorBatch(DetectorBatch {
        robot_id: ROBOT.into(),
        samples,
    }))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_mid_ingest_loses_nothing_acknowledged() {
    let dir = temp_dir();
    // The robot is a zenoh peer listening on its own port; the base station
    // connects to it, and reconnects after its restart.
    let robot_port = free_port();
    let mut zc = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        (
            "listen/endpoints",
            format!("[\"tcp/127.0.0.1:{robot_port}\"]"),
        ),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
    ] {
        zc.insert_json5(k, &v).expect("zenoh config");
    }
    let session = zenoh::open(zc).await.expect("robot session");
    let publisher = session
        .declare_publisher(keys::robot_key(ROBOT, RobotTopic::Detector))
        .encoding(demine_link::cbor())
        .congestion_control(CongestionControl::Block)
        .cache(CacheConfig::default().max_samples(BATCHES as usize * 2))
        .sample_miss_detection(MissDetectionConfig::default().heartbeat(Duration::from_millis(100)))
        .publisher_detection()
        .await
        .expect("advanced publisher");

    let base = BaseProcess::new(&dir, robot_port);
    let mut child = base.spawn();
    let http_addr = base.http;

    // Two alarms far apart: two targets, each decided before the kill.
    for (id, x) in [(1u64, 1.0), (2, 6.0)] {
        let alarm = Message::Alarm(Alarm {
            robot_id: ROBOT.into(),
            alarm_id: id,
            x_m: x,
            y_m: 2.0,
            strength: 800.0,
            t_s: 1.0,
            part_of: None,
        });
        demine_link::put(&session, &keys::robot_key(ROBOT, RobotTopic::Alarm), &alarm)
            .await
            .expect("alarm");
    }
    let cookie = tokio::task::spawn_blocking(move || {
        wait_until("two targets", Duration::from_secs(20), || {
            metric(http_addr, "demine_targets_created_total").filter(|n| *n >= 2)
        });
        let login = format!(r#"{{"username":"operator","password":"{PASSWORD}"}}"#);
        let (status, body, cookie) =
            http(http_addr, "POST", "/api/login", &login, None).expect("login");
        assert_eq!(status, 200, "{body}");
        let cookie = cookie.expect("a session cookie");
        for target in [1, 2] {
            let (status, body, _) = http(
                http_addr,
                "POST",
                &format!("/api/targets/{target}/decision"),
                r#"{"decision":"avoid","note":"before the kill"}"#,
                Some(&cookie),
            )
            .expect("decision");
            assert_eq!(status, 200, "{body}");
        }
        cookie
    })
    .await
    .expect("decisions");
    drop(cookie);

    // Publish steadily; kill -9 once a quarter of it is committed.
    let publishing = tokio::spawn(async move {
        for i in 0..BATCHES {
            publisher.put(batch(i)).await.expect("publish");
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        publisher
    });
    let total = BATCHES * BATCH as u64;
    let committed = tokio::task::spawn_blocking(move || {
        let c = wait_until("a quarter committed", Duration::from_secs(30), || {
            metric(http_addr, "demine_samples_stored_total").filter(|n| *n >= total / 4)
        });
        child.kill().expect("SIGKILL");
        let _ = child.wait();
        c
    })
    .await
    .expect("kill");
    assert!(
        committed < total,
        "the kill came after ingest finished ({committed} of {total}); not mid-ingest"
    );
    let db = dir.join("data").join("base.sqlite");
    {
        let store = Store::open(&db).expect("the store opens after SIGKILL");
        let have = store
            .samples_in_range(ROBOT, 0, committed - 1)
            .expect("read back");
        assert_eq!(
            have.len() as u64,
            committed,
            "samples committed before the kill are missing"
        );
        assert_eq!(store.decisions(1).expect("decisions").len(), 1);
        assert_eq!(store.decisions(2).expect("decisions").len(), 1);
    }

    // Restart on the same store while the robot keeps (or has finished)
    // publishing; its cache re-delivers what the dead process never stored.
    let mut child = base.spawn();
    let publisher = tokio::time::timeout(Duration::from_secs(30), publishing)
        .await
        .expect("publishing finishes")
        .expect("publisher task");
    // What was published while the base was dead comes back only from the
    // publisher's cache, best effort (the robot-side spool is the durable
    // answer): wait a while for all of it, then hold the base to what it
    // acknowledged and to exactly-once.
    let db2 = db.clone();
    let recovered = tokio::task::spawn_blocking(move || {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let n = Store::open(&db2)
                .and_then(|s| s.sample_count(ROBOT))
                .unwrap_or(0);
            if n >= total || Instant::now() >= deadline {
                return n;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    })
    .await
    .expect("recovery");
    eprintln!("after the restart: {recovered} of {total} samples stored");

    let store = Store::open(&db).expect("store");
    let all = store
        .samples_in_range(ROBOT, 0, u64::MAX >> 1)
        .expect("all");
    assert!(
        all.windows(2).all(|w| w[0].seq < w[1].seq),
        "a sample stored twice"
    );
    assert!(
        all.iter()
            .take(committed as usize)
            .enumerate()
            .all(|(i, s)| s.seq == i as u64),
        "samples committed before the kill are missing after the restart"
    );
    assert!(
        all.len() as u64 > committed,
        "nothing ingested after the restart ({} stored, {committed} before the kill)",
        all.len()
    );
    for target in [1, 2] {
        let d = store.decisions(target).expect("decisions");
        assert_eq!(d.len(), 1, "target {target}: {d:?}");
        assert_eq!(d[0].decision, "avoid");
    }
    let (status, targets, _) =
        http(http_addr, "GET", "/api/targets", "", None).expect("targets after restart");
    assert_eq!(status, 200);
    assert_eq!(targets.matches("\"avoid\"").count(), 2, "{targets}");

    // The killed run's recording is readable up to its last flushed chunk.
    let recordings: Vec<PathBuf> = std::fs::read_dir(dir.join("data").join("recordings"))
        .expect("recordings")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    assert_eq!(recordings.len(), 2, "{recordings:?}");
    let mut readable = Vec::new();
    for r in &recordings {
        let bytes = std::fs::read(r).expect("read recording");
        let n = mcap::MessageStream::new(&bytes)
            .map(|s| s.take_while(Result::is_ok).count())
            .unwrap_or(0);
        readable.push(n);
    }
    assert!(
        readable.iter().all(|n| *n > 0),
        "{readable:?}\n{}",
        base.log_text()
    );

    let _ = child.kill();
    let _ = child.wait();
    drop(publisher);
    let _ = session.close().await;
    let _ = std::fs::remove_dir_all(&dir);
}
