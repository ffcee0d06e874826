//! Hardware-in-the-loop without hardware: the unchanged `demine-robot` binary
//! runs `--config <husky-ros2 toml> --connect ... --vmp3-port /dev/pts/N
//! --autostart-field ...` against a harness that plays the Husky and the VMP3.
//!
//! The harness embeds a zenoh router on a free loopback port and steps a
//! `demine_sim::Simulator` on the wall clock (the backend is real time). It
//! publishes odometry, GNSS fix and heading, laser scans and joint states as
//! CDR packed by hand in this file (independent of `demine_hw`'s codec),
//! integrates the robot's `cmd_vel` and arm commands (also unpacked by hand)
//! into the simulator, and writes the simulated detector's samples into a
//! pseudo-terminal as 61-byte VMP3 frames laid out by hand from the reference.
//!
//! It asserts that the robot follows its lane, raises an alarm over the
//! target, survives malformed CDR on every input topic and malformed serial
//! frames (and counts them), and stops (zero `cmd_vel`, sweep stopped, head
//! raised, the reason in telemetry) when the harness stops sending the scan.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::{AsRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use demine_common::geo::GeoOrigin;
use demine_common::geometry::Pose2;
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{Message, RobotMode, Telemetry};
use demine_link::ZenohSettings;
use demine_sim::{Scenario, Simulator, load_scenario};
use zenoh::Wait;

const ROBOT_ID: &str = "hil-1";
const NS: &str = "a200_0000";
/// The steel strip the lane passes over (field frame, m).
const TARGET_XY: (f64, f64) = (0.9, 0.0);
/// Every wait on the robot is bounded by this: the test never hangs.
const WAIT: Duration = Duration::from_secs(45);
const LIFT_MAX_RAD: f64 = 0.25;

/// Little-endian XCDR1 packing with alignment from the end of the 4-byte
/// encapsulation header, written from the CDR rules rather than shared code.
mod cdr {
    pub struct Pack(Vec<u8>);

    impl Pack {
        pub fn new() -> Self {
            Pack(vec![0x00, 0x01, 0x00, 0x00])
        }
        fn align(&mut self, n: usize) {
            while (self.0.len() - 4) % n != 0 {
                self.0.push(0);
            }
        }
        pub fn u8(&mut self, v: u8) -> &mut Self {
            self.0.push(v);
            self
        }
        pub fn u16(&mut self, v: u16) -> &mut Self {
            self.align(2);
            self.0.extend(v.to_le_bytes());
            self
        }
        pub fn u32(&mut self, v: u32) -> &mut Self {
            self.align(4);
            self.0.extend(v.to_le_bytes());
            self
        }
        pub fn i32(&mut self, v: i32) -> &mut Self {
            self.u32(v as u32)
        }
        pub fn f32(&mut self, v: f32) -> &mut Self {
            self.align(4);
            self.0.extend(v.to_le_bytes());
            self
        }
        pub fn f64(&mut self, v: f64) -> &mut Self {
            self.align(8);
            self.0.extend(v.to_le_bytes());
            self
        }
        pub fn f64s(&mut self, vs: &[f64]) -> &mut Self {
            for v in vs {
                self.f64(*v);
            }
            self
        }
        pub fn string(&mut self, s: &str) -> &mut Self {
            self.u32(s.len() as u32 + 1);
            self.0.extend(s.as_bytes());
            self.0.push(0);
            self
        }
        /// `std_msgs/Header` stamped `t_s`.
        pub fn header(&mut self, t_s: f64, frame: &str) -> &mut Self {
            self.i32(t_s.floor() as i32)
                .u32(((t_s - t_s.floor()) * 1e9) as u32)
                .string(frame)
        }
        pub fn done(&mut self) -> Vec<u8> {
            std::mem::take(&mut self.0)
        }
    }

    /// Reads what [`Pack`] writes.
    pub struct Unpack<'a> {
        b: &'a [u8],
        at: usize,
    }

    impl<'a> Unpack<'a> {
        pub fn new(b: &'a [u8]) -> Option<Self> {
            (b.len() >= 4 && b[..2] == [0x00, 0x01]).then_some(Unpack { b, at: 4 })
        }
        fn take(&mut self, n: usize) -> Option<&'a [u8]> {
            while (self.at - 4) % n != 0 {
                self.at += 1;
            }
            let s = self.b.get(self.at..self.at + n)?;
            self.at += n;
            Some(s)
        }
        pub fn u32(&mut self) -> Option<u32> {
            Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
        }
        pub fn f64(&mut self) -> Option<f64> {
            Some(f64::from_le_bytes(self.take(8)?.try_into().ok()?))
        }
        pub fn skip_string(&mut self) -> Option<()> {
            let n = self.u32()? as usize;
            self.at += n;
            (self.at <= self.b.len()).then_some(())
        }
    }

    /// (forward m/s, yaw rate rad/s) of a `geometry_msgs/TwistStamped`.
    pub fn twist_stamped(b: &[u8]) -> Option<(f64, f64)> {
        let mut r = Unpack::new(b)?;
        r.u32()?;
        r.u32()?;
        r.skip_string()?;
        let v: Vec<f64> = (0..6).map(|_| r.f64()).collect::<Option<_>>()?;
        Some((v[0], v[5]))
    }

    /// The values of a `std_msgs/Float64MultiArray`.
    pub fn float64_multi_array(b: &[u8]) -> Option<Vec<f64>> {
        let mut r = Unpack::new(b)?;
        for _ in 0..r.u32()? {
            r.skip_string()?;
            r.u32()?;
            r.u32()?;
        }
        r.u32()?; // data_offset
        let n = r.u32()?;
        (0..n).map(|_| r.f64()).collect()
    }
}

/// The 61-byte VMP3 frame of the reference: `$` at 0, coil digit at 7, each
/// channel a sign at 13 / 22 / 31 and six uppercase hex digits, `\n` at 60.
fn vmp3_frame(coil_1_to_3: u8, channels: [i32; 3]) -> [u8; 61] {
    let mut f = [b'.'; 61];
    f[0] = b'$';
    f[7] = b'0' + coil_1_to_3;
    for (i, at) in [13usize, 22, 31].into_iter().enumerate() {
        let v = channels[i].clamp(-0xFF_FFFF, 0xFF_FFFF);
        f[at] = if v < 0 { b'-' } else { b'+' };
        let hex = format!("{:06X}", v.unsigned_abs());
        f[at + 1..at + 7].copy_from_slice(hex.as_bytes());
    }
    f[59] = b'\r';
    f[60] = b'\n';
    f
}

fn quaternion_z(yaw: f64) -> [f64; 4] {
    [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()]
}

fn odometry(t: f64, x: f64, y: f64, yaw: f64, v: f64, w: f64) -> Vec<u8> {
    let mut p = cdr::Pack::new();
    p.header(t, "odom").string("base_link");
    p.f64s(&[x, y, 0.0])
        .f64s(&quaternion_z(yaw))
        .f64s(&[0.0; 36]);
    p.f64s(&[v, 0.0, 0.0, 0.0, 0.0, w]).f64s(&[0.0; 36]);
    p.done()
}

fn nav_sat_fix(t: f64, lat: f64, lon: f64, rtk: bool) -> Vec<u8> {
    let var = if rtk { 1e-4 } else { 0.09 };
    let mut p = cdr::Pack::new();
    p.header(t, "gps_0");
    p.u8(if rtk { 2 } else { 0 } as u8).u16(1);
    p.f64s(&[lat, lon, 0.0]);
    p.f64s(&[var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, 4.0 * var]);
    p.u8(2);
    p.done()
}

fn imu_heading(t: f64, yaw: f64) -> Vec<u8> {
    let mut p = cdr::Pack::new();
    p.header(t, "gps_0");
    p.f64s(&quaternion_z(yaw))
        .f64s(&[1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4]);
    p.f64s(&[0.0; 3]).f64s(&[-1.0; 9]);
    p.f64s(&[0.0; 3]).f64s(&[-1.0; 9]);
    p.done()
}

fn joint_state(t: f64, names: &[&str], positions: &[f64]) -> Vec<u8> {
    let mut p = cdr::Pack::new();
    p.header(t, "base_link").u32(names.len() as u32);
    for n in names {
        p.string(n);
    }
    p.u32(positions.len() as u32).f64s(positions);
    p.u32(0).u32(0);
    p.done()
}

fn laser_scan(t: f64, scan: &demine_sim::laser::LaserScan) -> Vec<u8> {
    // The simulator's angles are the paper's t_L (0 right, pi/2 ahead); ROS's
    // are 0 ahead, counter-clockwise.
    let min = scan.angle_min_rad - std::f64::consts::FRAC_PI_2;
    let n = scan.ranges_m.len();
    let mut p = cdr::Pack::new();
    p.header(t, "lidar2d_0");
    p.f32(min as f32)
        .f32((min + scan.angle_increment_rad * (n as f64 - 1.0)) as f32)
        .f32(scan.angle_increment_rad as f32)
        .f32(0.0)
        .f32(1.0 / 15.0)
        .f32(0.05)
        .f32(10.0);
    p.u32(n as u32);
    for r in &scan.ranges_m {
        p.f32(*r);
    }
    p.u32(0);
    p.done()
}

fn bool_msg(v: bool) -> Vec<u8> {
    cdr::Pack::new().u8(u8::from(v)).done()
}

/// What the harness received from the robot.
#[derive(Debug, Default)]
struct Received {
    cmd_vel: Vec<(Instant, f64, f64)>,
    sweep: Option<f64>,
    lift: Option<f64>,
    tilt: Option<f64>,
    bad_commands: u64,
    telemetry: Vec<Telemetry>,
    alarms: Vec<(f64, f64)>,
}

/// A pseudo-terminal in raw mode; the robot opens the slave by path.
struct Pty {
    master: File,
    _slave: OwnedFd,
    path: PathBuf,
}

fn pty() -> Pty {
    use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
    let pair = nix::pty::openpty(None, None).expect("openpty");
    let mut t = tcgetattr(&pair.slave).expect("tcgetattr");
    cfmakeraw(&mut t);
    tcsetattr(&pair.slave, SetArg::TCSANOW, &t).expect("tcsetattr");
    let path = nix::unistd::ttyname(&pair.slave).expect("ttyname");
    let master = File::from(pair.master);
    // Never block the harness when nobody reads the slave yet.
    let fd = master.as_raw_fd();
    let flags = nix::fcntl::fcntl(fd, nix::fcntl::FcntlArg::F_GETFL).expect("F_GETFL");
    let flags = nix::fcntl::OFlag::from_bits_truncate(flags) | nix::fcntl::OFlag::O_NONBLOCK;
    nix::fcntl::fcntl(fd, nix::fcntl::FcntlArg::F_SETFL(flags)).expect("F_SETFL");
    Pty {
        master,
        _slave: pair.slave,
        path,
    }
}

/// The robot process; killed if the test ends early.
struct Robot {
    child: Option<Child>,
    log: Arc<Mutex<Vec<String>>>,
}

impl Robot {
    fn log_tail(&self) -> String {
        let log = self.log.lock().expect("log");
        log[log.len().saturating_sub(40)..].join("\n")
    }

    fn is_running(&self) -> bool {
        self.child.as_ref().is_some_and(|c| {
            // try_wait needs &mut; ask the OS instead.
            Path::new(&format!("/proc/{}", c.id())).exists() && !is_zombie(c.id())
        })
    }

    /// SIGINT, then the JSON outcome it prints on the way out.
    fn interrupt(&mut self) -> serde_json::Value {
        let mut child = self.child.take().expect("robot running");
        let status = Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status()
            .expect("kill -INT");
        assert!(status.success());
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(st) = child.try_wait().expect("try_wait") {
                assert!(st.success(), "robot exited with {st}: {}", self.log_tail());
                break;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                panic!("robot ignored SIGINT: {}", self.log_tail());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let mut out = String::new();
        child
            .stdout
            .take()
            .expect("stdout")
            .read_to_string(&mut out)
            .expect("stdout");
        serde_json::from_str(&out).unwrap_or_else(|e| panic!("outcome {out:?}: {e}"))
    }
}

impl Drop for Robot {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Whether process `pid` has exited but was not reaped yet.
fn is_zombie(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            s.rsplit(')')
                .next()
                .is_some_and(|rest| rest.trim_start().starts_with('Z'))
        })
        .unwrap_or(true)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// The paper's I strip at 90 degrees, under the first lane, a little ahead of
/// the head: the perimeter lap starts at the inset corner (-1, 0) along +x.
fn scenario() -> Scenario {
    let mut s = load_scenario("seed-I-90").expect("built-in scenario");
    s.field = vec![[-1.75, -0.75], [4.0, -0.75], [4.0, 2.5], [-1.75, 2.5]];
    s.robot_start = Pose2 {
        x_m: -1.0,
        y_m: 0.0,
        yaw_rad: 0.0,
    };
    s.targets[0].x_m = TARGET_XY.0;
    s.targets[0].y_m = TARGET_XY.1;
    s
}

fn write_files(dir: &Path, scenario: &Scenario, origin: &GeoOrigin) -> (PathBuf, PathBuf) {
    let ring: Vec<[f64; 2]> = scenario
        .field
        .iter()
        .chain(scenario.field.first())
        .copied()
        .collect();
    let field = dir.join("field.geojson");
    std::fs::write(
        &field,
        serde_json::json!({"type": "Polygon", "coordinates": [ring]}).to_string(),
    )
    .expect("field file");
    let config = dir.join("husky-hil.toml");
    std::fs::write(
        &config,
        format!(
            r#"backend = "husky-ros2"
robot_id = "{ROBOT_ID}"
[zenoh]
mode = "client"
[ros]
namespace = "{NS}"
[topics]
heading = "sensors/gps_0/heading"
[gnss]
heading_source = "dual_antenna"
[field.origin]
lat_deg = {}
lon_deg = {}
alt_m = 0.0
"#,
            origin.lat_deg, origin.lon_deg
        ),
    )
    .expect("config file");
    (config, field)
}

/// Polls `cond` until it holds; panics with the robot's log tail otherwise.
fn wait_for(robot: &Robot, what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !cond() {
        assert!(
            robot.is_running(),
            "the robot exited while waiting for {what}; its log:\n{}",
            robot.log_tail()
        );
        assert!(
            Instant::now() < deadline,
            "timed out waiting for {what}; robot log:\n{}",
            robot.log_tail()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_unchanged_agent_runs_a_mission_on_the_husky_backend() {
    let started = Instant::now();
    let scenario = scenario();
    let origin = GeoOrigin {
        lat_deg: 40.1861,
        lon_deg: -8.4156,
        alt_m: 0.0,
    };
    let dir = std::env::temp_dir().join(format!("demine-hil-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    let (config, field) = write_files(&dir, &scenario, &origin);

    // The router the robot connects to; the harness publishes through it.
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = zenoh::open(
        ZenohSettings {
            mode: Some("router".into()),
            listen: vec![endpoint.clone()],
            ..ZenohSettings::default()
        }
        .to_config()
        .expect("router config"),
    )
    .wait()
    .expect("router session");

    let rx = Arc::new(Mutex::new(Received::default()));
    let key = |name: &str| format!("{NS}/{name}");
    let mut subs = Vec::new();
    {
        let r = rx.clone();
        subs.push(
            router
                .declare_subscriber(key("cmd_vel"))
                .callback(move |s| {
                    let mut r = r.lock().expect("rx");
                    match cdr::twist_stamped(&s.payload().to_bytes()) {
                        Some((v, w)) => r.cmd_vel.push((Instant::now(), v, w)),
                        None => r.bad_commands += 1,
                    }
                })
                .wait()
                .expect("cmd_vel subscriber"),
        );
    }
    for (name, slot) in [
        ("sweep_controller/commands", 0usize),
        ("lift_controller/commands", 1),
        ("tilt_controller/commands", 2),
    ] {
        let r = rx.clone();
        subs.push(
            router
                .declare_subscriber(key(name))
                .callback(move |s| {
                    let mut r = r.lock().expect("rx");
                    match cdr::float64_multi_array(&s.payload().to_bytes()).as_deref() {
                        Some([v]) => {
                            let r = &mut *r;
                            let target = match slot {
                                0 => &mut r.sweep,
                                1 => &mut r.lift,
                                _ => &mut r.tilt,
                            };
                            *target = Some(*v);
                        }
                        _ => r.bad_commands += 1,
                    }
                })
                .wait()
                .expect("arm command subscriber"),
        );
    }
    {
        let r = rx.clone();
        subs.push(
            router
                .declare_subscriber(keys::robot_key(ROBOT_ID, RobotTopic::Telemetry))
                .callback(move |s| {
                    if let Ok(Message::Telemetry(t)) = demine_link::decode_sample(&s) {
                        r.lock().expect("rx").telemetry.push(t);
                    }
                })
                .wait()
                .expect("telemetry subscriber"),
        );
        let r = rx.clone();
        subs.push(
            router
                .declare_subscriber(keys::robot_key(ROBOT_ID, RobotTopic::Alarm))
                .callback(move |s| {
                    if let Ok(Message::Alarm(a)) = demine_link::decode_sample(&s) {
                        r.lock().expect("rx").alarms.push((a.x_m, a.y_m));
                    }
                })
                .wait()
                .expect("alarm subscriber"),
        );
    }
    let publisher = |name: &str| {
        router
            .declare_publisher(key(name))
            .wait()
            .expect("harness publisher")
    };
    let pubs = Arc::new(Harness {
        odom: publisher("platform/odom"),
        fix: publisher("sensors/gps_0/fix"),
        heading: publisher("sensors/gps_0/heading"),
        scan: publisher("sensors/lidar2d_0/scan"),
        joints: publisher("joint_states"),
        estop: publisher("platform/emergency_stop"),
    });

    // The simulated Husky and VMP3, stepped on the wall clock.
    let pty = pty();
    let pty_path = pty.path.clone();
    let send_scan = Arc::new(AtomicBool::new(true));
    let stop = Arc::new(AtomicBool::new(false));
    let serial_inject = Arc::new(Mutex::new(Vec::<u8>::new()));
    let sim_thread = {
        let (rx, pubs, send_scan, stop) =
            (rx.clone(), pubs.clone(), send_scan.clone(), stop.clone());
        let inject = serial_inject.clone();
        let mut sim = Simulator::new(&scenario, 11).expect("simulator");
        let mut pty = pty;
        std::thread::spawn(move || {
            let dt = 0.01;
            let t0 = Instant::now();
            let (mut ox, mut oy, mut oyaw) = (0.0f64, 0.0f64, 0.0f64);
            let mut last_cmd = 0usize;
            let mut last_fix_t = -1.0;
            let mut k = 0u64;
            while !stop.load(Ordering::Relaxed) {
                {
                    let r = rx.lock().expect("rx");
                    if r.cmd_vel.len() > last_cmd {
                        let (_, v, w) = r.cmd_vel[r.cmd_vel.len() - 1];
                        sim.set_base_command(v, w);
                        last_cmd = r.cmd_vel.len();
                    }
                    if let Some(v) = r.sweep {
                        sim.set_sweep_velocity(v);
                    }
                    if let Some(v) = r.lift {
                        sim.set_lift_target(v);
                    }
                    if let Some(v) = r.tilt {
                        sim.set_tilt_target(v);
                    }
                }
                sim.step(dt);
                k += 1;
                let t = sim.time_s();
                let odom = sim.odom();
                oyaw += odom.omega_rad_s * dt;
                ox += odom.v_mps * oyaw.cos() * dt;
                oy += odom.v_mps * oyaw.sin() * dt;
                if k % 2 == 0 {
                    let _ = pubs
                        .odom
                        .put(odometry(t, ox, oy, oyaw, odom.v_mps, odom.omega_rad_s))
                        .wait();
                    let j = sim.joints();
                    let _ = pubs
                        .joints
                        .put(joint_state(
                            t,
                            &["tilt_joint", "sweep_joint", "lift_joint", "wheel_joint"],
                            &[j.tilt_rad, j.sweep_rad, j.lift_rad, 0.0],
                        ))
                        .wait();
                }
                let g = sim.gnss();
                if g.t_s != last_fix_t {
                    last_fix_t = g.t_s;
                    let (lat, lon) = origin.to_wgs84(g.x_m, g.y_m);
                    let _ = pubs.fix.put(nav_sat_fix(t, lat, lon, g.rtk_fixed)).wait();
                    let _ = pubs.heading.put(imu_heading(t, g.heading_rad)).wait();
                }
                if k % 100 == 0 {
                    let _ = pubs.estop.put(bool_msg(false)).wait();
                }
                for scan in sim.drain_laser() {
                    if send_scan.load(Ordering::Relaxed) {
                        let _ = pubs.scan.put(laser_scan(t, &scan)).wait();
                    }
                }
                let mut bytes = std::mem::take(&mut *inject.lock().expect("inject"));
                for d in sim.drain_detector() {
                    bytes.extend(vmp3_frame(d.coil + 1, d.counts));
                }
                // A full buffer (nobody reading yet) drops frames, like a real line.
                let _ = pty.master.write(&bytes);
                let next = t0 + Duration::from_secs_f64(k as f64 * dt);
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
            }
            pty
        })
    };

    // The robot, exactly as the contract's command line.
    let mut child = Command::new(env!("CARGO_BIN_EXE_demine-robot"))
        .arg("--config")
        .arg(&config)
        .args(["--connect", &endpoint])
        .arg("--vmp3-port")
        .arg(&pty_path)
        .arg("--autostart-field")
        .arg(&field)
        .env("RUST_LOG", "info,zenoh=warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting demine-robot");
    let log = Arc::new(Mutex::new(Vec::new()));
    {
        let (log, stderr) = (log.clone(), child.stderr.take().expect("stderr"));
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                log.lock().expect("log").push(line);
            }
        });
    }
    let mut robot = Robot {
        child: Some(child),
        log,
    };

    wait_for(&robot, "the robot's first telemetry", WAIT, || {
        !rx.lock().expect("rx").telemetry.is_empty()
    });
    wait_for(
        &robot,
        "the bench autostart warning in the log",
        WAIT,
        || {
            robot
                .log
                .lock()
                .expect("log")
                .iter()
                .any(|l| l.contains("autostart-field") && l.contains("bench"))
        },
    );

    // Malformed input on every topic the backend reads, and on the serial line.
    let garbage: [&[u8]; 3] = [&[], &[0x00, 0x01, 0x00, 0x00, 0xFF], &[0x42; 7]];
    for p in [
        &pubs.odom,
        &pubs.fix,
        &pubs.heading,
        &pubs.scan,
        &pubs.joints,
        &pubs.estop,
    ] {
        for g in garbage {
            p.put(g.to_vec()).wait().expect("garbage put");
        }
    }
    pubs.joints
        .put(joint_state(0.0, &["wheel_joint"], &[1.0]))
        .wait()
        .expect("put");
    let mut bad_hex = vmp3_frame(2, [1, 2, 3]);
    bad_hex[15] = b'g';
    let mut bad_sign = vmp3_frame(1, [1, 2, 3]);
    bad_sign[22] = b'*';
    {
        let mut line = serial_inject.lock().expect("inject");
        line.extend_from_slice(b"line noise\r\n$1\n");
        line.extend_from_slice(&bad_hex);
        line.extend_from_slice(&bad_sign);
        line.extend_from_slice(&vmp3_frame(3, [0, 0, 0])[..30]);
    }

    // Search: the robot drives along its lane (+x at y = 0) and raises the alarm.
    let start_x = {
        wait_for(&robot, "search mode", WAIT, || {
            rx.lock()
                .expect("rx")
                .telemetry
                .iter()
                .any(|t| t.mode == RobotMode::Search && t.stop_reason.is_none())
        });
        let r = rx.lock().expect("rx");
        r.telemetry
            .iter()
            .find(|t| t.mode == RobotMode::Search && t.stop_reason.is_none())
            .map(|t| t.pose.x_m)
            .expect("a search telemetry")
    };
    wait_for(&robot, "an alarm", WAIT, || {
        !rx.lock().expect("rx").alarms.is_empty()
    });
    {
        let r = rx.lock().expect("rx");
        let (ax, ay) = r.alarms[0];
        assert!(
            (ax - TARGET_XY.0).hypot(ay - TARGET_XY.1) <= 0.5,
            "alarm at ({ax:.2}, {ay:.2}), target at {TARGET_XY:?}"
        );
        let searching: Vec<&Telemetry> = r
            .telemetry
            .iter()
            .filter(|t| t.mode == RobotMode::Search)
            .collect();
        let max_x = searching
            .iter()
            .map(|t| t.pose.x_m)
            .fold(f64::MIN, f64::max);
        assert!(
            max_x - start_x >= 0.1,
            "no progress along the lane: x {start_x:.2} -> {max_x:.2}"
        );
        for t in &searching {
            assert!(
                t.pose.y_m.abs() < 0.15 && t.pose.yaw_rad.abs() < 0.2,
                "off the lane: {:?}",
                t.pose
            );
        }
        assert!(
            r.cmd_vel.iter().any(|c| c.1 > 0.01),
            "no forward cmd_vel was published"
        );
        assert_eq!(r.bad_commands, 0, "commands the harness could not unpack");
    }

    // The harness stops sending the scan: the robot must stop.
    send_scan.store(false, Ordering::Relaxed);
    let cut = Instant::now();
    wait_for(&robot, "the stale-scan stop in telemetry", WAIT, || {
        rx.lock().expect("rx").telemetry.iter().any(|t| {
            t.stop_reason
                .as_deref()
                .is_some_and(|r| r.contains("stale sensor: laser scan"))
        })
    });
    std::thread::sleep(Duration::from_millis(600));
    {
        let r = rx.lock().expect("rx");
        let after: Vec<_> = r
            .cmd_vel
            .iter()
            .filter(|c| c.0 > cut + Duration::from_millis(900))
            .collect();
        assert!(
            !after.is_empty(),
            "cmd_vel no longer published after the stop"
        );
        assert!(
            after.iter().all(|c| c.1 == 0.0 && c.2 == 0.0),
            "cmd_vel not zero after the stop: {:?}",
            after.last()
        );
        assert_eq!(r.sweep, Some(0.0), "sweep not stopped");
        assert_eq!(
            r.lift,
            Some(LIFT_MAX_RAD),
            "head not raised to the safe lift"
        );
        let last = r.telemetry.last().expect("telemetry");
        assert_eq!(last.mode, RobotMode::Paused, "{last:?}");
    }

    // Stop the agent: it halts the robot and reports its link counters.
    let outcome = robot.interrupt();
    stop.store(true, Ordering::Relaxed);
    let _pty = sim_thread.join().expect("sim thread");
    let counters: BTreeMap<String, u64> =
        serde_json::from_value(outcome["hardware_counters"].clone()).expect("counters");
    eprintln!("hardware counters: {counters:?}");
    for name in [
        "odom",
        "gpsfix",
        "heading",
        "scan",
        "jointstates",
        "emergencystop",
    ] {
        let n = counters
            .get(&format!("{name}.malformed"))
            .copied()
            .unwrap_or(0);
        let expected = if name == "jointstates" { 4 } else { 3 };
        assert!(
            n >= expected,
            "{name}.malformed = {n}, expected >= {expected}"
        );
        assert!(
            counters
                .get(&format!("{name}.received"))
                .copied()
                .unwrap_or(0)
                > n
        );
    }
    assert!(counters["vmp3.malformed"] >= 1, "{counters:?}");
    assert!(counters["vmp3.frames"] > 100, "{counters:?}");
    let last_cmd = rx
        .lock()
        .expect("rx")
        .cmd_vel
        .last()
        .copied()
        .expect("cmd_vel");
    assert_eq!(
        (last_cmd.1, last_cmd.2),
        (0.0, 0.0),
        "the last cmd_vel is not a stop"
    );
    let _ = std::fs::remove_dir_all(&dir);
    drop(subs);
    let _ = router.close().wait();
    eprintln!("HIL run took {:.1} s", started.elapsed().as_secs_f64());
}

/// The harness's publishers of the Husky's topics.
struct Harness {
    odom: zenoh::pubsub::Publisher<'static>,
    fix: zenoh::pubsub::Publisher<'static>,
    heading: zenoh::pubsub::Publisher<'static>,
    scan: zenoh::pubsub::Publisher<'static>,
    joints: zenoh::pubsub::Publisher<'static>,
    estop: zenoh::pubsub::Publisher<'static>,
}
