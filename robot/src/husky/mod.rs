//! The real-robot [`Hardware`] backend: a Clearpath Husky A200 on ROS 2 reached
//! through zenoh-bridge-ros2dds, and a Vallon VMP3 on a serial port.
//!
//! The bridge maps each ROS 2 topic `/ns/name` to the zenoh key `ns/name` and
//! carries raw CDR; [`demine_hw`] names the keys and does the codecs, this
//! module only moves bytes. Zenoh callbacks decode and time-stamp messages on
//! arrival into a shared inbox; the VMP3 reader task stamps samples the same
//! way; [`Hardware::poll`] drains both into [`fusion::HuskyState`], which
//! fuses the pose and runs the watchdog. Commands go out through a channel to
//! one publisher task, so the sync [`Hardware`] calls never block on zenoh.
//!
//! Time is the injected [`Clock`] (wall time on the robot): this backend is
//! [`Hardware::real_time`], the runtime waits between ticks and `advance`
//! does nothing. When the watchdog trips, the backend itself zeroes
//! `cmd_vel`, stops the sweep and lifts the head to the safe height, whatever
//! the agent asked. [`Hardware::halt`] sends that same stop before the agent
//! exits.
//!
//! Malformed CDR (per topic), `joint_states` without the arm's joints, and the
//! VMP3 reader's malformed frames are counted ([`Hardware::counters`]) and
//! logged, never fatal.

pub mod fusion;

use std::collections::BTreeMap;
use std::future::Future;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use demine_hw::arm;
use demine_hw::cdr::CdrMessage;
use demine_hw::cdr::msgs::{Bool, Imu, JointState, LaserScan, NavSatFix, Odometry, Time};
use demine_hw::config::HuskyConfig;
use demine_hw::topics::{HuskyTopics, TopicError, TopicKey, encode_cmd_vel};
use demine_hw::vmp3::reader::Vmp3StatsSnapshot;
use demine_hw::vmp3::{self, Clock, Vmp3Handle, Vmp3Sample};
use demine_link::ZenohSettings;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tracing::{info, warn};

use crate::core::Actuation;
use crate::hardware::{Hardware, SensorFrame};
use fusion::HuskyState;

/// Commands queued for the publisher task; beyond this they are dropped and counted.
const OUTBOX_CAPACITY: usize = 256;
/// Longest wait for the stop commands to leave at shutdown.
const HALT_TIMEOUT: Duration = Duration::from_secs(2);

/// Why the backend could not start.
#[derive(Debug, thiserror::Error)]
pub enum HuskyError {
    #[error("husky topics: {0}")]
    Topics(#[from] TopicError),
    #[error(transparent)]
    Link(#[from] demine_link::LinkError),
    #[error("zenoh {what} on {key}: {reason}")]
    Zenoh {
        what: &'static str,
        key: String,
        reason: String,
    },
}

/// A decoded message, stamped on arrival.
#[derive(Debug)]
enum Inbound {
    Odom(f64, Box<Odometry>),
    Fix(f64, NavSatFix),
    Heading(f64, Box<Imu>),
    Scan(f64, LaserScan),
    Joints(f64, JointState),
    EStop(bool),
}

/// What the zenoh callbacks leave for `poll`.
#[derive(Debug, Default)]
struct Inbox {
    messages: Vec<Inbound>,
    counters: BTreeMap<String, u64>,
}

impl Inbox {
    fn bump(&mut self, name: String) -> u64 {
        let n = self.counters.entry(name).or_insert(0);
        *n += 1;
        *n
    }
}

type SharedInbox = Arc<Mutex<Inbox>>;

fn lock(inbox: &SharedInbox) -> std::sync::MutexGuard<'_, Inbox> {
    // A panicking callback cannot leave the inbox half-written: take it anyway.
    inbox.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Logs the first few of a kind of fault, then every power of two.
fn worth_logging(n: u64) -> bool {
    n <= 3 || n.is_power_of_two()
}

/// The counter name of a topic: its role, e.g. `odom`.
fn role_name(t: &TopicKey) -> String {
    format!("{:?}", t.role).to_lowercase()
}

/// Which publisher a queued command is for.
#[derive(Debug, Clone, Copy)]
enum Out {
    CmdVel = 0,
    Sweep = 1,
    Lift = 2,
    Tilt = 3,
}

/// Last published command of one kind, for change-or-period publishing.
#[derive(Debug, Clone, Copy, Default)]
struct Sent {
    value: Option<(f64, f64)>,
    at_s: f64,
}

/// The Husky over ROS 2 / zenoh, and the VMP3 over serial.
pub struct HuskyBackend {
    cfg: HuskyConfig,
    clock: Clock,
    state: HuskyState,
    inbox: SharedInbox,
    vmp3: Option<Vmp3Handle>,
    vmp3_rx: mpsc::Receiver<Vmp3Sample>,
    outbox: Option<mpsc::Sender<(Out, Vec<u8>)>>,
    publisher: Option<JoinHandle<()>>,
    session: zenoh::Session,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    tripped: bool,
    sent: [Sent; 4],
    outbox_dropped: u64,
    /// The reader's counters as they were when it was shut down.
    vmp3_final: Option<Vmp3StatsSnapshot>,
}

impl HuskyBackend {
    /// Opens its own zenoh session with `zenoh`, subscribes to the Husky's
    /// topics, declares the command publishers and starts the VMP3 reader on
    /// `cfg.vmp3.port`. Must run inside a tokio runtime.
    pub async fn start(
        cfg: HuskyConfig,
        zenoh: &ZenohSettings,
        clock: Clock,
    ) -> Result<Self, HuskyError> {
        let topics = HuskyTopics::from_config(&cfg)?;
        let session = demine_link::open(zenoh).await?;
        let inbox: SharedInbox = Arc::default();
        let mut subscribers = Vec::new();
        let sub =
            |t: &TopicKey, decode: Decoder| subscribe(&session, &inbox, &clock, t.clone(), decode);
        subscribers.push(
            sub(&topics.odom, |t, b| {
                Odometry::from_cdr(b)
                    .map(|m| Inbound::Odom(t, Box::new(m)))
                    .map_err(|e| e.to_string())
            })
            .await?,
        );
        subscribers.push(
            sub(&topics.gps_fix, |t, b| {
                NavSatFix::from_cdr(b)
                    .map(|m| Inbound::Fix(t, m))
                    .map_err(|e| e.to_string())
            })
            .await?,
        );
        subscribers.push(
            sub(&topics.scan, |t, b| {
                LaserScan::from_cdr(b)
                    .map(|m| Inbound::Scan(t, m))
                    .map_err(|e| e.to_string())
            })
            .await?,
        );
        subscribers.push(
            sub(&topics.joint_states, |t, b| {
                JointState::from_cdr(b)
                    .map(|m| Inbound::Joints(t, m))
                    .map_err(|e| e.to_string())
            })
            .await?,
        );
        subscribers.push(
            sub(&topics.emergency_stop, |_, b| {
                Bool::from_cdr(b)
                    .map(|m| Inbound::EStop(m.data))
                    .map_err(|e| e.to_string())
            })
            .await?,
        );
        if let Some(heading) = &topics.heading {
            subscribers.push(
                sub(heading, |t, b| {
                    Imu::from_cdr(b)
                        .map(|m| Inbound::Heading(t, Box::new(m)))
                        .map_err(|e| e.to_string())
                })
                .await?,
            );
        }

        let mut publishers = Vec::new();
        for t in [
            &topics.cmd_vel,
            &topics.sweep_command,
            &topics.lift_command,
            &topics.tilt_command,
        ] {
            let p = session
                .declare_publisher(t.key.clone())
                .express(true)
                .await
                .map_err(|e| HuskyError::Zenoh {
                    what: "declaring a publisher",
                    key: t.key.clone(),
                    reason: e.to_string(),
                })?;
            publishers.push((t.key.clone(), p));
        }
        let (outbox, mut rx) = mpsc::channel::<(Out, Vec<u8>)>(OUTBOX_CAPACITY);
        let publisher = tokio::spawn(async move {
            while let Some((which, bytes)) = rx.recv().await {
                let (key, p) = &publishers[which as usize];
                if let Err(e) = p.put(bytes).await {
                    warn!(key = %key, error = %e, "publishing a command failed");
                }
            }
        });

        let (vmp3, vmp3_rx) = vmp3::spawn_reader(cfg.vmp3.clone(), clock.clone());
        info!(
            namespace = %cfg.ros.namespace,
            vmp3 = %cfg.vmp3.port,
            keys = ?topics.keys(),
            "husky backend up"
        );
        Ok(Self {
            state: HuskyState::new(cfg.clone()),
            cfg,
            clock,
            inbox,
            vmp3: Some(vmp3),
            vmp3_rx,
            outbox: Some(outbox),
            publisher: Some(publisher),
            session,
            _subscribers: subscribers,
            tripped: true,
            sent: [Sent::default(); 4],
            outbox_dropped: 0,
            vmp3_final: None,
        })
    }

    fn queue(&mut self, which: Out, bytes: Vec<u8>) {
        let Some(outbox) = &self.outbox else { return };
        if outbox.try_send((which, bytes)).is_err() {
            self.outbox_dropped += 1;
            if worth_logging(self.outbox_dropped) {
                warn!(
                    dropped = self.outbox_dropped,
                    "command queue full: dropped a command"
                );
            }
        }
    }

    /// Queues `value` for `which` when it changed or its period ran out.
    fn send_if_due(
        &mut self,
        which: Out,
        value: (f64, f64),
        now_s: f64,
        bytes: impl FnOnce() -> Option<Vec<u8>>,
    ) {
        let period_s = self.cfg.watchdog.cmd_vel_period().as_secs_f64();
        let last = self.sent[which as usize];
        if last.value == Some(value) && now_s - last.at_s < period_s {
            return;
        }
        if let Some(b) = bytes() {
            self.queue(which, b);
            self.sent[which as usize] = Sent {
                value: Some(value),
                at_s: now_s,
            };
        }
    }

    /// Zero base velocity, sweep stopped, head at the safe (highest) lift.
    fn stop_commands(&self) -> Actuation {
        Actuation {
            v_mps: 0.0,
            omega_rad_s: 0.0,
            sweep_vel_rad_s: 0.0,
            lift_target_rad: self.cfg.limits.lift_max_rad,
            tilt_target_rad: f64::NAN,
        }
    }

    fn send(&mut self, a: &Actuation, force: bool) {
        let now = (self.clock)();
        if force {
            self.sent = [Sent::default(); 4];
        }
        let l = self.cfg.limits;
        let v = finite_or_zero(a.v_mps).clamp(-l.max_speed_mps, l.max_speed_mps);
        let w = finite_or_zero(a.omega_rad_s).clamp(-l.max_yaw_rate_rad_s, l.max_yaw_rate_rad_s);
        let ros = self.cfg.ros.clone();
        self.send_if_due(Out::CmdVel, (v, w), now, || {
            Some(encode_cmd_vel(&ros, ros_now(), v, w))
        });
        let sweep = a.sweep_vel_rad_s;
        self.send_if_due(Out::Sweep, (sweep, 0.0), now, || {
            Some(arm::sweep_velocity_command(&l, sweep))
        });
        let lift = a.lift_target_rad;
        self.send_if_due(Out::Lift, (lift, 0.0), now, || {
            arm::lift_position_command(&l, lift)
        });
        let tilt = a.tilt_target_rad;
        self.send_if_due(Out::Tilt, (tilt, 0.0), now, || {
            arm::tilt_position_command(&l, tilt)
        });
    }

    fn apply_inbox(&mut self) {
        let messages = std::mem::take(&mut lock(&self.inbox).messages);
        for m in messages {
            match m {
                Inbound::Odom(t, o) => self.state.on_odom(t, &o),
                Inbound::Fix(t, f) => self.state.on_fix(t, &f),
                Inbound::Heading(t, h) => self.state.on_heading(t, &h),
                Inbound::Scan(t, s) => {
                    self.state.on_scan(t, &s);
                }
                Inbound::Joints(t, js) => {
                    if let Err(error) = self.state.on_joints(t, &js) {
                        let n = lock(&self.inbox).bump("jointstates.malformed".into());
                        if worth_logging(n) {
                            warn!(malformed = n, %error, "skipped a joint_states without the arm joints");
                        }
                    }
                }
                Inbound::EStop(engaged) => self.state.on_estop(engaged),
            }
        }
        while let Ok(s) = self.vmp3_rx.try_recv() {
            self.state.on_vmp3(&s);
        }
    }
}

/// Decodes one payload stamped at its arrival time.
type Decoder = fn(f64, &[u8]) -> Result<Inbound, String>;

/// Subscribes to one topic: decode on arrival, count, queue in the inbox.
async fn subscribe(
    session: &zenoh::Session,
    inbox: &SharedInbox,
    clock: &Clock,
    t: TopicKey,
    decode: Decoder,
) -> Result<zenoh::pubsub::Subscriber<()>, HuskyError> {
    let (inbox, clock, name, key) = (inbox.clone(), clock.clone(), role_name(&t), t.key.clone());
    session
        .declare_subscriber(t.key.clone())
        .callback(move |sample| {
            let t_s = clock();
            let bytes = sample.payload().to_bytes();
            let decoded = decode(t_s, &bytes);
            let mut inbox = lock(&inbox);
            inbox.bump(format!("{name}.received"));
            match decoded {
                Ok(msg) => inbox.messages.push(msg),
                Err(error) => {
                    let n = inbox.bump(format!("{name}.malformed"));
                    if worth_logging(n) {
                        warn!(key = %key, malformed = n, %error, "skipped a malformed CDR message");
                    }
                }
            }
        })
        .await
        .map_err(|e| HuskyError::Zenoh {
            what: "declaring a subscriber",
            key: t.key.clone(),
            reason: e.to_string(),
        })
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

/// ROS time (the system clock, as ROS 2 stamps messages).
fn ros_now() -> Time {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    Time::from_secs_f64(secs)
}

impl Hardware for HuskyBackend {
    fn now_s(&self) -> f64 {
        (self.clock)()
    }

    /// Wall time passes by itself; the runtime paces the ticks.
    fn advance(&mut self, _dt_s: f64) {}

    fn real_time(&self) -> bool {
        true
    }

    fn poll(&mut self) -> SensorFrame {
        self.apply_inbox();
        let frame = self.state.frame(self.now_s());
        let tripped = frame.stop_reason.is_some();
        if tripped != self.tripped {
            match &frame.stop_reason {
                Some(reason) => warn!(
                    reason,
                    "watchdog tripped: stopping base and sweep, raising the head"
                ),
                None => info!("watchdog clear"),
            }
            self.tripped = tripped;
        }
        frame
    }

    fn actuate(&mut self, a: &Actuation) {
        if self.tripped {
            let mut stop = self.stop_commands();
            stop.tilt_target_rad = a.tilt_target_rad;
            self.send(&stop, false);
        } else {
            self.send(a, false);
        }
    }

    fn head_contacts(&self) -> u64 {
        0
    }

    fn counters(&self) -> BTreeMap<String, u64> {
        let mut out = lock(&self.inbox).counters.clone();
        if let Some(s) = self
            .vmp3
            .as_ref()
            .map(Vmp3Handle::stats)
            .or(self.vmp3_final)
        {
            for (name, n) in [
                ("vmp3.frames", s.frames),
                ("vmp3.malformed", s.malformed),
                ("vmp3.noise_bytes", s.noise_bytes),
                ("vmp3.connects", s.connects),
                ("vmp3.disconnects", s.disconnects),
                ("vmp3.dropped_samples", s.dropped_samples),
            ] {
                out.insert(name.into(), n);
            }
        }
        out.insert("commands.dropped".into(), self.outbox_dropped);
        out
    }

    fn halt(&mut self) -> impl Future<Output = ()> + Send {
        let stop = self.stop_commands();
        self.send(&stop, true);
        let outbox = self.outbox.take();
        let publisher = self.publisher.take();
        let vmp3 = self.vmp3.take();
        self.vmp3_final = vmp3.as_ref().map(Vmp3Handle::stats);
        let session = self.session.clone();
        async move {
            drop(outbox);
            if let Some(p) = publisher
                && tokio::time::timeout(HALT_TIMEOUT, p).await.is_err()
            {
                warn!("the stop commands did not leave in time");
            }
            if let Some(v) = vmp3 {
                v.shutdown().await;
            }
            let _ = session.close().await;
            info!("husky backend halted: base and sweep stopped, head raised");
        }
    }
}
