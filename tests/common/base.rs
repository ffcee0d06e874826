//! Helpers for the base-station acceptance tests: start a base station on
//! loopback ports chosen at run time, act as a robot over zenoh, read
//! `/metrics`, log in, and make a shape scan whose samples reconstruct.

#![allow(dead_code)]

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use demine_basestation::auth::{Account, Role, hash_password};
use demine_basestation::config::BaseConfig;
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{
    Alarm, DetectorBatch, DetectorSample, Message, ScanState, ShapeScanStatus,
};
use demine_link::ZenohSettings;

/// Passwords of the two test accounts.
pub const OPERATOR: (&str, &str) = ("operator", "op-secret");
pub const VIEWER: (&str, &str) = ("viewer", "view-secret");

/// A base station running in this process, plus a robot-side zenoh client.
pub struct Harness {
    pub running: demine_basestation::Running,
    pub http: SocketAddr,
    pub zenoh_port: u16,
    pub data_dir: PathBuf,
    pub robot: zenoh::Session,
}

/// A base config on free loopback ports with its store in a fresh folder.
pub fn test_config(tag: &str) -> BaseConfig {
    let zenoh_port = super::free_port();
    BaseConfig {
        http: SocketAddr::from(([127, 0, 0, 1], 0)),
        data_dir: super::temp_dir(tag),
        zenoh: ZenohSettings {
            mode: Some("router".into()),
            listen: vec![format!("tcp/127.0.0.1:{zenoh_port}")],
            ..ZenohSettings::default()
        },
        ..BaseConfig::default()
    }
}

/// The zenoh port a config's router listens on.
pub fn port_of(cfg: &BaseConfig) -> u16 {
    cfg.zenoh
        .listen
        .first()
        .and_then(|e| e.rsplit(':').next())
        .and_then(|p| p.parse().ok())
        .expect("a tcp/127.0.0.1:PORT listen endpoint")
}

pub fn test_accounts() -> Vec<Account> {
    vec![
        Account {
            username: OPERATOR.0.into(),
            role: Role::Operator,
            password_hash: hash_password(OPERATOR.1).expect("hash"),
        },
        Account {
            username: VIEWER.0.into(),
            role: Role::Viewer,
            password_hash: hash_password(VIEWER.1).expect("hash"),
        },
    ]
}

impl Harness {
    /// Starts a base station with `cfg` and connects a robot-side client.
    pub async fn start(cfg: BaseConfig) -> Self {
        let zenoh_port = port_of(&cfg);
        let data_dir = cfg.data_dir.clone();
        let running = tokio::time::timeout(
            Duration::from_secs(30),
            demine_basestation::start(cfg, test_accounts()),
        )
        .await
        .expect("base station starts in time")
        .expect("base station starts");
        let http = running.http_addr;
        let robot = super::client(zenoh_port).await;
        // A client drops a put while it knows of no subscriber for the key, and it
        // learns of the base station's a moment after it connects: wait for that,
        // so the first messages a test sends are not lost.
        let probe = robot
            .declare_publisher(keys::robot_key("r1", RobotTopic::Telemetry))
            .await
            .expect("publisher");
        super::wait_for(
            "the base station's subscriber to reach the test client",
            Duration::from_secs(20),
            || async { probe.matching_status().await.ok().filter(|m| m.matching()) },
        )
        .await;
        drop(probe);
        Self {
            running,
            http,
            zenoh_port,
            data_dir,
            robot,
        }
    }

    /// Publishes a message on a robot key, as a robot would, waiting rather
    /// than dropping when the link is busy (a burst of batches on a loaded
    /// machine must not lose any: the tests count them).
    pub async fn send(&self, robot_id: &str, topic: RobotTopic, msg: &Message) {
        self.robot
            .put(
                keys::robot_key(robot_id, topic),
                demine_common::protocol::encode(msg),
            )
            .encoding(demine_link::cbor())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("put");
    }

    /// Publishes raw bytes on a robot key, waiting rather than dropping when the
    /// link is busy, as `send` does: the bad-input test counts every message it
    /// sends, and a dropped put left it waiting for a count that never came.
    pub async fn send_raw(&self, robot_id: &str, topic: RobotTopic, bytes: Vec<u8>) {
        self.robot
            .put(keys::robot_key(robot_id, topic), bytes)
            .encoding(demine_link::cbor())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("put raw");
    }

    /// Reads one counter or gauge from `/metrics`.
    pub async fn metric(&self, name: &str) -> u64 {
        let (status, text) = super::http_get(self.http, "/metrics").await;
        assert_eq!(status, 200, "{text}");
        metric_value(&text, name)
    }

    /// Waits until a metric reaches at least `want`.
    pub async fn wait_metric(&self, name: &str, want: u64) {
        super::wait_for(
            &format!("{name} >= {want}"),
            Duration::from_secs(30),
            || async { (self.metric(name).await >= want).then_some(()) },
        )
        .await;
    }

    /// Logs in and returns the session cookie (`name=value`).
    pub async fn login(&self, user: (&str, &str)) -> String {
        login(self.http, user).await
    }

    /// Stops the base station and the robot client.
    pub async fn stop(self) -> PathBuf {
        let _ = self.robot.close().await;
        tokio::time::timeout(Duration::from_secs(30), self.running.stop())
            .await
            .expect("base station stops in time");
        self.data_dir
    }
}

/// Logs in on a base station and returns the session cookie.
pub async fn login(http: SocketAddr, user: (&str, &str)) -> String {
    let body = format!(r#"{{"username":"{}","password":"{}"}}"#, user.0, user.1);
    let (status, reply) = super::http(http, "POST", "/api/login", Some(&body), None).await;
    assert_eq!(status, 200, "login as {}: {reply}", user.0);
    reply
        .split_once('\0')
        .map(|(_, c)| c.to_string())
        .expect("a session cookie")
}

/// The value of one metric in Prometheus text.
pub fn metric_value(text: &str, name: &str) -> u64 {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| {
            let (k, v) = l.split_once(' ')?;
            (k == name).then(|| v.trim().parse().ok()).flatten()
        })
        .unwrap_or_else(|| panic!("metric {name} missing from:\n{text}"))
}

/// Samples `first_seq..` along a straight line, for ingest tests.
pub fn line_samples(first_seq: u64, n: usize) -> Vec<DetectorSample> {
    (0..n as u64)
        .map(|i| {
            let seq = first_seq + i;
            DetectorSample {
                t_s: seq as f64 / 30.0,
                seq,
                coil: (seq % 3) as u8,
                x_m: 0.01 * seq as f64,
                y_m: 1.0,
                h_m: 0.1,
                ch: [10, 20, seq as i32 % 1000],
                ground_m: None,
            }
        })
        .collect()
}

/// The simulator's paper shape scan over an L, as a robot's detector samples
/// numbered from `first_seq`, with the scan window (centre x, centre y, half size).
pub struct ScanFixture {
    pub samples: Vec<DetectorSample>,
    pub x_m: f64,
    pub y_m: f64,
    pub half_size_m: f64,
}

pub fn l_scan(first_seq: u64) -> ScanFixture {
    scripted_scan("seed-L-0", 7, first_seq)
}

/// The simulator's scripted shape scan of a seed scenario, as a robot would send it.
pub fn scripted_scan(scenario: &str, seed: u64, first_seq: u64) -> ScanFixture {
    let sc = demine_sim::load_scenario(scenario).expect("built-in scenario");
    let scan = demine_sim::scripted_shape_scan(&sc, seed).expect("scripted scan");
    let samples = scan
        .samples
        .iter()
        .enumerate()
        .map(|(i, s)| DetectorSample {
            t_s: s.t_s,
            seq: first_seq + i as u64,
            coil: s.coil,
            x_m: s.x,
            y_m: s.y,
            h_m: s.h,
            ch: [0, 0, s.value.round() as i32],
            ground_m: None,
        })
        .collect();
    let [lo, hi] = scan.window;
    ScanFixture {
        samples,
        x_m: 0.5 * (lo[0] + hi[0]),
        y_m: 0.5 * (lo[1] + hi[1]),
        half_size_m: 0.5 * (hi[0] - lo[0]).max(hi[1] - lo[1]),
    }
}

impl ScanFixture {
    /// Publishes the scan as a robot does: samples in batches, then `Done`.
    pub async fn publish(&self, h: &Harness, robot_id: &str, alarm_id: u64) {
        self.publish_samples(h, robot_id).await;
        h.send(robot_id, RobotTopic::Scan, &self.status(robot_id, alarm_id))
            .await;
    }

    /// Publishes the scan's samples in batches of 100, without its `Done`.
    pub async fn publish_samples(&self, h: &Harness, robot_id: &str) {
        for chunk in self.samples.chunks(100) {
            h.send(
                robot_id,
                RobotTopic::Detector,
                &Message::DetectorBatch(DetectorBatch {
                    robot_id: robot_id.into(),
                    samples: chunk.to_vec(),
                }),
            )
            .await;
        }
    }

    pub fn status(&self, robot_id: &str, alarm_id: u64) -> Message {
        let first = self.samples.first().map_or(0, |s| s.seq);
        let last = self.samples.last().map_or(0, |s| s.seq);
        Message::ShapeScanStatus(ShapeScanStatus {
            robot_id: robot_id.into(),
            alarm_id,
            state: ScanState::Done,
            fraction: 1.0,
            first_seq: first,
            last_seq: last,
            x_m: self.x_m,
            y_m: self.y_m,
            half_size_m: self.half_size_m,
            t_s: 100.0,
        })
    }
}

pub fn alarm(robot_id: &str, alarm_id: u64, x_m: f64, y_m: f64) -> Message {
    Message::Alarm(Alarm {
        robot_id: robot_id.into(),
        alarm_id,
        x_m,
        y_m,
        strength: 900.0,
        t_s: 10.0,
        part_of: None,
    })
}

/// A plain searching robot's telemetry; tests change the fields they need.
pub fn telemetry_body(robot_id: &str) -> demine_common::protocol::Telemetry {
    use demine_common::geometry::Pose2;
    use demine_common::protocol::{MissionProgress, RobotMode, Telemetry};
    Telemetry {
        robot_id: robot_id.into(),
        t_s: 1.0,
        seq: 1,
        pose: Pose2 {
            x_m: 1.0,
            y_m: 1.0,
            yaw_rad: 0.0,
        },
        lat_deg: 40.0,
        lon_deg: -8.0,
        speed_mps: 0.2,
        mode: RobotMode::Search,
        mission: MissionProgress::default(),
        sweep_rad: 0.0,
        lift_rad: 0.0,
        head_height_m: 0.1,
        head_contacts: 0,
        alarms_raised: 0,
        stop_reason: None,
    }
}
