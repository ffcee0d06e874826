//! The base station's async shell: zenoh ingest, presence, the target brain,
//! reconstruction jobs and command sending. The logic it calls (aggregation,
//! reconstruction, the store) is plain code; this module only moves data.

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{
    self, Alarm, Command, CommandAck, CommandAction, Decision, DecodeError, DetectorSample,
    Message, SamplesStored, ScanState, ShapeScanStatus, ShapeSummary, TargetReport, TargetState,
    Telemetry,
};
use serde_json::json;
use tokio::sync::{broadcast, mpsc};
use zenoh::sample::SampleKind;
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig, RecoveryConfig};

use crate::aggregate::{Aggregator, Assignment, TargetPoint};
use crate::auth::Auth;
use crate::config::BaseConfig;
use crate::metrics::Metrics;
use crate::recording::{RecordHandle, Recorder, RecordingError, RecordingSummary};
use crate::store::{Store, StoreError};

/// Cell size of the coverage map the dashboard shows (m): the HRATC 5 cm grid.
pub const COVERAGE_CELL_M: f64 = 0.05;
/// Radius of a coil's footprint for coverage (m).
pub const COIL_FOOTPRINT_M: f64 = 0.10;
/// A coil farther than this above the ground is not counted as sensing it (m): the
/// head is raised for a move, and the detector does not see the soil from there.
pub const SENSING_MAX_H_M: f64 = 0.25;

/// Errors of the base station service.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Link(#[from] demine_link::LinkError),
    #[error("zenoh {what}: {reason}")]
    Zenoh { what: &'static str, reason: String },
    #[error("creating data folder {path}: {source}")]
    DataDir {
        path: String,
        source: std::io::Error,
    },
    #[error("background task failed: {0}")]
    Task(String),
    #[error(transparent)]
    Auth(#[from] crate::auth::AuthError),
    #[error(transparent)]
    Recording(#[from] RecordingError),
}

fn zerr(what: &'static str) -> impl FnOnce(zenoh::Error) -> ServiceError {
    move |e| ServiceError::Zenoh {
        what,
        reason: e.to_string(),
    }
}

/// State shared by the ingest tasks and the HTTP API.
pub struct BaseState {
    pub cfg: BaseConfig,
    pub store: Arc<Mutex<Store>>,
    pub auth: Auth,
    pub session: zenoh::Session,
    pub events: broadcast::Sender<serde_json::Value>,
    pub metrics: Arc<Metrics>,
    pub coverage: Arc<Mutex<HashSet<(i32, i32)>>>,
    aggregator: Mutex<Aggregator>,
    next_cmd_id: AtomicU64,
    /// Robots seen online via liveliness.
    online: Mutex<HashMap<String, bool>>,
    /// Last stored track time per robot, for decimation.
    last_track_t: Mutex<HashMap<String, f64>>,
    /// Reconstructions waiting for their samples to be committed.
    recon_tx: mpsc::UnboundedSender<ShapeScanStatus>,
    /// MCAP recording of every raw payload, when enabled.
    recorder: Option<RecordHandle>,
    /// Messages queued for the message task and not yet handled.
    pending_messages: AtomicU64,
    /// Completed scans not yet reconstructed.
    pending_recons: AtomicU64,
}

/// Milliseconds since the Unix epoch: wall time for audit records only.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// Runs a closure on the store in the blocking pool.
pub async fn with_store<T: Send + 'static>(
    store: &Arc<Mutex<Store>>,
    f: impl FnOnce(&mut Store) -> Result<T, StoreError> + Send + 'static,
) -> Result<T, ServiceError> {
    let store = store.clone();
    tokio::task::spawn_blocking(move || {
        let mut guard = store
            .lock()
            .map_err(|_| ServiceError::Task("store lock poisoned".into()))?;
        f(&mut guard).map_err(ServiceError::from)
    })
    .await
    .map_err(|e| ServiceError::Task(e.to_string()))?
}

/// A running base station.
pub struct Base {
    pub state: Arc<BaseState>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    sample_writer: Option<std::thread::JoinHandle<()>>,
    sample_tx: Option<std::sync::mpsc::Sender<WriterMsg>>,
    /// Robots watch this token to know their base station is there.
    _alive: zenoh::liveliness::LivelinessToken,
    msg_tx: MessageTx,
    recorder: Option<Recorder>,
}

/// Raw payloads of the non-detector robot keys, on their way to the message task.
type MessageTx = mpsc::UnboundedSender<(String, Result<Message, DecodeError>)>;

enum WriterMsg {
    Batch(String, Vec<DetectorSample>),
    Flush(std::sync::mpsc::Sender<()>),
}

impl Base {
    /// Opens the store, the zenoh session and every subscriber.
    pub async fn start(cfg: BaseConfig, auth: Auth) -> Result<Self, ServiceError> {
        std::fs::create_dir_all(&cfg.data_dir).map_err(|source| ServiceError::DataDir {
            path: cfg.data_dir.display().to_string(),
            source,
        })?;
        let db_path = cfg.db_path();
        let store = Store::open(&db_path)?;
        let writer_store = Store::open(&db_path)?;

        // Rebuild aggregation and command ids from what is stored.
        let targets = store.targets()?;
        let aggregator = Aggregator::with_targets(
            cfg.merge_radius_m,
            targets
                .iter()
                .map(|t| TargetPoint {
                    target_id: t.target_id,
                    x_m: t.x_m,
                    y_m: t.y_m,
                    alarms: 1,
                })
                .collect(),
        );
        let next_cmd_id = store.max_cmd_id()? + 1;

        let session = demine_link::open(&cfg.zenoh).await?;
        let (events, _) = broadcast::channel(1024);
        let metrics = Arc::new(Metrics::default());
        let coverage = Arc::new(Mutex::new(HashSet::new()));
        spawn_coverage_rebuild(&db_path, coverage.clone());
        let (recon_tx, recon_rx) = mpsc::unbounded_channel();
        let recorder = if cfg.recording.enabled {
            Some(Recorder::start(
                &cfg.recording,
                &cfg.recording_dir(),
                &cfg.base_id,
                cfg.origin,
            )?)
        } else {
            None
        };

        let state = Arc::new(BaseState {
            cfg,
            store: Arc::new(Mutex::new(store)),
            auth,
            session,
            events,
            metrics: metrics.clone(),
            coverage: coverage.clone(),
            aggregator: Mutex::new(aggregator),
            next_cmd_id: AtomicU64::new(next_cmd_id),
            online: Mutex::new(HashMap::new()),
            last_track_t: Mutex::new(HashMap::new()),
            recon_tx,
            recorder: recorder.as_ref().and_then(Recorder::handle),
            pending_messages: AtomicU64::new(0),
            pending_recons: AtomicU64::new(0),
        });

        // Detector samples go straight from the zenoh callback to a writer
        // thread that commits them in batched transactions.
        let (sample_tx, sample_rx) = std::sync::mpsc::channel::<WriterMsg>();
        let writer_metrics = metrics.clone();
        let writer_events = state.events.clone();
        let (stored_tx, stored_rx) = mpsc::unbounded_channel();
        let sample_writer = std::thread::Builder::new()
            .name("sample-writer".into())
            .spawn(move || {
                sample_writer_loop(
                    writer_store,
                    sample_rx,
                    writer_metrics,
                    coverage,
                    writer_events,
                    stored_tx,
                )
            })
            .map_err(|e| ServiceError::Task(e.to_string()))?;

        let alive = state
            .session
            .liveliness()
            .declare_token(keys::base_alive_key(&state.cfg.base_id))
            .await
            .map_err(zerr("declaring the liveliness token"))?;
        let (msg_tx, msg_rx) = mpsc::unbounded_channel();
        let mut tasks = Vec::new();
        tasks.push(spawn_detector_ingest(state.clone(), sample_tx.clone()).await?);
        tasks.push(spawn_message_ingest(state.clone(), msg_tx.clone(), msg_rx).await?);
        tasks.push(spawn_liveliness(state.clone()).await?);
        tasks.push(tokio::spawn(acknowledge_stored(state.clone(), stored_rx)));
        tasks.push(tokio::spawn(recon_loop(
            state.clone(),
            recon_rx,
            sample_tx.clone(),
        )));
        Ok(Self {
            state,
            tasks,
            sample_writer: Some(sample_writer),
            sample_tx: Some(sample_tx),
            _alive: alive,
            msg_tx,
            recorder,
        })
    }

    /// Path of the MCAP file being recorded, if recording.
    pub fn recording_path(&self) -> Option<&std::path::Path> {
        self.recorder.as_ref().map(Recorder::path)
    }

    /// Feeds one payload as if it had arrived on `key` (replay): the same
    /// decoding, checks, counters and handling as the zenoh path.
    pub fn feed(&self, key: &str, bytes: &[u8]) {
        match keys::parse_robot_key(key) {
            Some((_, RobotTopic::Detector)) => {
                if let Some(tx) = &self.sample_tx {
                    ingest_detector(&self.state, tx, key, bytes);
                }
            }
            Some((
                _,
                RobotTopic::Telemetry | RobotTopic::Alarm | RobotTopic::Scan | RobotTopic::Ack,
            )) => queue_message(&self.state, &self.msg_tx, key, bytes),
            _ => {}
        }
    }

    /// Waits until everything fed or received so far is handled: messages,
    /// committed samples and reconstructions.
    pub async fn settle(&self) {
        loop {
            self.flush_samples().await;
            let st = &self.state;
            if st.pending_messages.load(Ordering::SeqCst) == 0
                && st.pending_recons.load(Ordering::SeqCst) == 0
            {
                // One more flush: a message handled last may have queued samples.
                self.flush_samples().await;
                if st.pending_messages.load(Ordering::SeqCst) == 0
                    && st.pending_recons.load(Ordering::SeqCst) == 0
                {
                    return;
                }
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    async fn flush_samples(&self) {
        if let Some(tx) = &self.sample_tx {
            let (done_tx, done_rx) = std::sync::mpsc::channel();
            if tx.send(WriterMsg::Flush(done_tx)).is_ok() {
                let _ = tokio::task::spawn_blocking(move || {
                    done_rx.recv_timeout(Duration::from_secs(30))
                })
                .await;
            }
        }
    }

    /// Stops every task, flushes pending samples and closes zenoh.
    pub async fn shutdown(mut self) {
        for t in &self.tasks {
            t.abort();
        }
        if let Some(tx) = self.sample_tx.take() {
            let (done_tx, done_rx) = std::sync::mpsc::channel();
            if tx.send(WriterMsg::Flush(done_tx)).is_ok() {
                let _ = tokio::task::spawn_blocking(move || {
                    done_rx.recv_timeout(Duration::from_secs(5))
                })
                .await;
            }
        }
        if let Some(h) = self.sample_writer.take() {
            let _ = tokio::task::spawn_blocking(move || h.join()).await;
        }
        let _ = self.state.session.close().await;
        if let Some(rec) = self.recorder.take() {
            match tokio::task::spawn_blocking(move || rec.finish()).await {
                Ok(Ok(RecordingSummary { path, messages, .. })) => {
                    tracing::info!(path = %path.display(), messages, "recording closed")
                }
                Ok(Err(e)) => tracing::error!(error = %e, "closing the recording failed"),
                Err(e) => tracing::error!(error = %e, "closing the recording failed"),
            }
        }
    }
}

fn sample_writer_loop(
    mut store: Store,
    rx: std::sync::mpsc::Receiver<WriterMsg>,
    metrics: Arc<Metrics>,
    coverage: Arc<Mutex<HashSet<(i32, i32)>>>,
    events: broadcast::Sender<serde_json::Value>,
    stored_tx: mpsc::UnboundedSender<(String, u64)>,
) {
    let _span = tracing::info_span!("sample_writer").entered();
    let started = std::time::Instant::now();
    // Per robot: one past the contiguous stored prefix of its sequence numbers.
    let mut watermarks: HashMap<String, u64> = HashMap::new();
    while let Ok(first) = rx.recv() {
        let mut pending: Vec<WriterMsg> = vec![first];
        // Group whatever else is already queued into the same transactions.
        while pending.len() < 256 {
            match rx.try_recv() {
                Ok(m) => pending.push(m),
                Err(_) => break,
            }
        }
        let mut flushes = Vec::new();
        let mut by_robot: HashMap<String, Vec<DetectorSample>> = HashMap::new();
        for m in pending {
            match m {
                WriterMsg::Batch(robot, samples) => {
                    by_robot.entry(robot).or_default().extend(samples)
                }
                WriterMsg::Flush(done) => flushes.push(done),
            }
        }
        let batch_start = started.elapsed();
        for (robot, samples) in by_robot {
            match store.insert_samples(&robot, &samples) {
                Ok(added) => {
                    metrics
                        .samples_stored
                        .fetch_add(added as u64, Ordering::Relaxed);
                    metrics
                        .samples_duplicate
                        .fetch_add((samples.len() - added) as u64, Ordering::Relaxed);
                    stamp_coverage(&coverage, &samples);
                    let _ =
                        events.send(json!({"type": "samples", "robot_id": robot, "count": added}));
                    let from = watermarks.get(&robot).copied().unwrap_or(0);
                    match store.contiguous_from(&robot, from) {
                        Ok(next) => {
                            watermarks.insert(robot.clone(), next);
                            let _ = stored_tx.send((robot, next));
                        }
                        Err(e) => {
                            tracing::error!(robot = %robot, error = %e, "reading the stored watermark failed")
                        }
                    }
                }
                Err(e) => tracing::error!(robot = %robot, error = %e, "storing samples failed"),
            }
        }
        metrics.ingest_lag_us.store(
            (started.elapsed() - batch_start).as_micros() as u64,
            Ordering::Relaxed,
        );
        for f in flushes {
            let _ = f.send(());
        }
    }
}

/// Tells each robot which of its samples are committed (`SamplesStored` on
/// `demine/robot/{id}/stored`): at most every 200 ms after new commits, and
/// every second again for every robot heard from, so a robot that was cut off
/// learns the state as soon as its link is back. The robot drops what is
/// acknowledged from its spool and re-sends the rest.
async fn acknowledge_stored(state: Arc<BaseState>, mut rx: mpsc::UnboundedReceiver<(String, u64)>) {
    let mut latest: HashMap<String, u64> = HashMap::new();
    let mut dirty: HashSet<String> = HashSet::new();
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut ticks = 0u64;
    loop {
        tokio::select! {
            update = rx.recv() => {
                let Some((robot, next)) = update else { return };
                let w = latest.entry(robot.clone()).or_insert(0);
                if next > *w {
                    *w = next;
                    dirty.insert(robot);
                }
            }
            _ = tick.tick() => {
                ticks += 1;
                let all = ticks % 5 == 0;
                for (robot, next) in &latest {
                    if !all && !dirty.contains(robot) {
                        continue;
                    }
                    let msg = Message::SamplesStored(SamplesStored {
                        robot_id: robot.clone(),
                        next_seq: *next,
                    });
                    let key = keys::robot_key(robot, RobotTopic::Stored);
                    if let Err(e) = demine_link::put(&state.session, &key, &msg).await {
                        tracing::debug!(robot = %robot, error = %e, "acknowledging stored samples failed");
                    }
                }
                dirty.clear();
            }
        }
    }
}

/// The coverage map from the samples already stored, so a restarted base station
/// shows what was swept before it stopped. A thread of its own with a read-only
/// connection, stamping as it reads: ingest goes on meanwhile (the set is a union,
/// so the order does not matter).
fn spawn_coverage_rebuild(db_path: &std::path::Path, coverage: Arc<Mutex<HashSet<(i32, i32)>>>) {
    let path = db_path.to_path_buf();
    let spawned = std::thread::Builder::new()
        .name("coverage-rebuild".into())
        .spawn(move || {
            let started = std::time::Instant::now();
            let rebuild = || -> Result<u64, StoreError> {
                let store = Store::open_read_only(&path)?;
                let (mut batch, mut n) = (Vec::with_capacity(10_000), 0u64);
                store.for_each_sample(|_, s| {
                    batch.push(*s);
                    n += 1;
                    if batch.len() == batch.capacity() {
                        stamp_coverage(&coverage, &batch);
                        batch.clear();
                    }
                })?;
                stamp_coverage(&coverage, &batch);
                Ok(n)
            };
            match rebuild() {
                Ok(n) => tracing::info!(
                    samples = n,
                    seconds = started.elapsed().as_secs_f64(),
                    "coverage map rebuilt from the store"
                ),
                Err(e) => tracing::warn!(error = %e, "coverage map not rebuilt from the store"),
            }
        });
    if let Err(e) = spawned {
        tracing::warn!(error = %e, "coverage map not rebuilt from the store");
    }
}

fn stamp_coverage(coverage: &Arc<Mutex<HashSet<(i32, i32)>>>, samples: &[DetectorSample]) {
    let Ok(mut cov) = coverage.lock() else { return };
    let r = (COIL_FOOTPRINT_M / COVERAGE_CELL_M).ceil() as i32;
    let r2 = (COIL_FOOTPRINT_M / COVERAGE_CELL_M).powi(2);
    // NaN heights are left out too.
    for s in samples.iter().filter(|s| s.h_m <= SENSING_MAX_H_M) {
        let cx = (s.x_m / COVERAGE_CELL_M).floor() as i32;
        let cy = (s.y_m / COVERAGE_CELL_M).floor() as i32;
        for dx in -r..=r {
            for dy in -r..=r {
                if f64::from(dx * dx + dy * dy) <= r2 {
                    // Saturating: a coordinate at the edge of i32 must not overflow.
                    cov.insert((cx.saturating_add(dx), cy.saturating_add(dy)));
                }
            }
        }
    }
}

/// Counts a rejected payload once per kind in the log and always in metrics.
fn reject(state: &BaseState, key: &str, err: &DecodeError) {
    let m = &state.metrics;
    let counter = match err {
        DecodeError::WrongVersion { .. } => &m.bad_wrong_version,
        DecodeError::Invalid { .. } => &m.bad_invalid,
        _ => &m.bad_payloads,
    };
    if counter.fetch_add(1, Ordering::Relaxed) == 0 {
        tracing::warn!(key, error = %err, "rejected a payload (logged once per kind; see /metrics)");
    }
}

/// Checks that a message's robot id matches its key and is accepted.
fn accept_robot(state: &BaseState, key_robot: &str, msg_robot: &str) -> bool {
    if key_robot != msg_robot {
        if state.metrics.bad_key.fetch_add(1, Ordering::Relaxed) == 0 {
            tracing::warn!(
                key_robot,
                msg_robot,
                "message robot id does not match its key (logged once)"
            );
        }
        return false;
    }
    known_robot(state, key_robot)
}

/// Checks that a robot id is one the config accepts (any, if it lists none).
fn known_robot(state: &BaseState, robot: &str) -> bool {
    if !state.cfg.robots.is_empty() && !state.cfg.robots.iter().any(|r| r == robot) {
        if state
            .metrics
            .bad_unknown_robot
            .fetch_add(1, Ordering::Relaxed)
            == 0
        {
            tracing::warn!(
                robot,
                "message from a robot id not in the config (logged once)"
            );
        }
        return false;
    }
    true
}

/// Decodes one detector payload and hands its samples to the writer thread.
fn ingest_detector(
    st: &BaseState,
    sample_tx: &std::sync::mpsc::Sender<WriterMsg>,
    key: &str,
    bytes: &[u8],
) {
    Metrics::inc(&st.metrics.messages_received);
    if let Some(r) = &st.recorder {
        r.raw(key, bytes.to_vec());
    }
    let Some((robot, _)) = keys::parse_robot_key(key) else {
        Metrics::inc(&st.metrics.bad_key);
        return;
    };
    match protocol::decode(bytes) {
        Ok(Message::DetectorBatch(b)) => {
            if !accept_robot(st, robot, &b.robot_id) {
                return;
            }
            st.metrics
                .samples_received
                .fetch_add(b.samples.len() as u64, Ordering::Relaxed);
            let _ = sample_tx.send(WriterMsg::Batch(b.robot_id, b.samples));
        }
        Ok(other) => reject(
            st,
            key,
            &DecodeError::Malformed(format!("{} message on a detector key", other.kind())),
        ),
        Err(e) => reject(st, key, &e),
    }
}

/// Decodes one payload of a non-detector robot key and queues it, in order.
fn queue_message(st: &BaseState, tx: &MessageTx, key: &str, bytes: &[u8]) {
    if let Some(r) = &st.recorder {
        r.raw(key, bytes.to_vec());
    }
    st.pending_messages.fetch_add(1, Ordering::SeqCst);
    if tx.send((key.to_string(), protocol::decode(bytes))).is_err() {
        st.pending_messages.fetch_sub(1, Ordering::SeqCst);
    }
}

async fn spawn_detector_ingest(
    state: Arc<BaseState>,
    sample_tx: std::sync::mpsc::Sender<WriterMsg>,
) -> Result<tokio::task::JoinHandle<()>, ServiceError> {
    let key = keys::all_robots(RobotTopic::Detector);
    let cb_state = state.clone();
    let sub = state
        .session
        .declare_subscriber(&key)
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            ingest_detector(&cb_state, &sample_tx, sample.key_expr().as_str(), &bytes);
        })
        .advanced()
        .history(HistoryConfig::default().detect_late_publishers())
        .recovery(RecoveryConfig::default().heartbeat())
        .await
        .map_err(zerr("declaring the detector subscriber"))?;
    Ok(tokio::spawn(async move {
        // Keep the subscriber alive for as long as the task runs.
        let _sub = sub;
        std::future::pending::<()>().await;
    }))
}

async fn spawn_message_ingest(
    state: Arc<BaseState>,
    tx: MessageTx,
    mut rx: mpsc::UnboundedReceiver<(String, Result<Message, DecodeError>)>,
) -> Result<tokio::task::JoinHandle<()>, ServiceError> {
    let mut subs = Vec::new();
    for topic in [
        RobotTopic::Telemetry,
        RobotTopic::Alarm,
        RobotTopic::Scan,
        RobotTopic::Ack,
    ] {
        let tx = tx.clone();
        let cb_state = state.clone();
        let sub = state
            .session
            .declare_subscriber(keys::all_robots(topic))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                queue_message(&cb_state, &tx, sample.key_expr().as_str(), &bytes);
            })
            .await
            .map_err(zerr("declaring a robot subscriber"))?;
        subs.push(sub);
    }
    Ok(tokio::spawn(async move {
        let _subs = subs;
        while let Some((key, decoded)) = rx.recv().await {
            handle_raw(&state, &key, decoded).await;
            state.pending_messages.fetch_sub(1, Ordering::SeqCst);
        }
    }))
}

async fn handle_raw(state: &Arc<BaseState>, key: &str, decoded: Result<Message, DecodeError>) {
    Metrics::inc(&state.metrics.messages_received);
    let Some((robot, topic)) = keys::parse_robot_key(key) else {
        Metrics::inc(&state.metrics.bad_key);
        return;
    };
    let msg = match decoded {
        Ok(m) => m,
        Err(e) => {
            reject(state, key, &e);
            return;
        }
    };
    if let Err(e) = handle_message(state, key, robot, topic, msg).await {
        tracing::error!(key, error = %e, "handling a message failed");
    }
}

async fn handle_message(
    state: &Arc<BaseState>,
    key: &str,
    robot: &str,
    topic: RobotTopic,
    msg: Message,
) -> Result<(), ServiceError> {
    // A message whose robot id is refused was counted by `accept_robot`.
    match (topic, msg) {
        (RobotTopic::Telemetry, Message::Telemetry(t)) => {
            if accept_robot(state, robot, &t.robot_id) {
                on_telemetry(state, t).await?;
            }
            Ok(())
        }
        (RobotTopic::Alarm, Message::Alarm(a)) => {
            if accept_robot(state, robot, &a.robot_id) {
                on_alarm(state, a).await?;
            }
            Ok(())
        }
        (RobotTopic::Scan, Message::ShapeScanStatus(s)) => {
            if accept_robot(state, robot, &s.robot_id) {
                on_scan(state, s).await?;
            }
            Ok(())
        }
        (RobotTopic::Ack, Message::CommandAck(a)) => {
            if accept_robot(state, robot, &a.robot_id) {
                on_ack(state, a).await?;
            }
            Ok(())
        }
        (_, m) => {
            reject(
                state,
                key,
                &DecodeError::Malformed(format!(
                    "{} message on a {} key",
                    m.kind(),
                    topic.as_str()
                )),
            );
            Ok(())
        }
    }
}

async fn on_ack(state: &Arc<BaseState>, a: CommandAck) -> Result<(), ServiceError> {
    let ack = a.clone();
    with_store(&state.store, move |s| s.ack_command(&ack, now_ms())).await?;
    // Counted once recorded, so the counter never runs ahead of the store.
    Metrics::inc(&state.metrics.acks_received);
    let _ = state.events.send(json!({"type": "ack", "robot_id": a.robot_id, "cmd_id": a.cmd_id, "accepted": a.accepted, "detail": a.detail}));
    Ok(())
}

async fn on_telemetry(state: &Arc<BaseState>, t: Telemetry) -> Result<(), ServiceError> {
    let keep_track = {
        let mut last = state
            .last_track_t
            .lock()
            .map_err(|_| ServiceError::Task("lock".into()))?;
        let prev = last.get(&t.robot_id).copied();
        // Decimate the stored track to one point per simulated/robot second.
        if prev.is_none_or(|p| t.t_s - p >= 1.0 || t.t_s < p) {
            last.insert(t.robot_id.clone(), t.t_s);
            true
        } else {
            false
        }
    };
    let event = json!({"type": "telemetry", "robot_id": t.robot_id, "telemetry": serde_json::from_str::<serde_json::Value>(&crate::store::telemetry_json(&t)).unwrap_or_default()});
    with_store(&state.store, move |s| {
        s.touch_robot(&t.robot_id, now_ms(), true, Some(&t))?;
        if keep_track {
            s.add_track_point(&t)?;
        }
        Ok(())
    })
    .await?;
    let _ = state.events.send(event);
    Ok(())
}

async fn on_alarm(state: &Arc<BaseState>, a: Alarm) -> Result<(), ServiceError> {
    Metrics::inc(&state.metrics.alarms_received);
    let (robot, alarm_id) = (a.robot_id.clone(), a.alarm_id);
    if with_store(&state.store, move |s| s.alarm_target(&robot, alarm_id))
        .await?
        .is_some()
    {
        return Ok(()); // a repeat of an alarm we already have
    }
    // An alarm the robot raised inside one of its own shape scans joins that scan's
    // target, however far from its alarm: the scan's samples already show it.
    let scan_target = match a.part_of {
        Some(p) => {
            let robot = a.robot_id.clone();
            with_store(&state.store, move |s| s.alarm_target(&robot, p)).await?
        }
        None => None,
    };
    let assignment = match scan_target {
        Some(t) => Assignment::Existing(t),
        None => state
            .aggregator
            .lock()
            .map_err(|_| ServiceError::Task("lock".into()))?
            .assign(a.x_m, a.y_m),
    };
    // Beyond the merge radius of every target, but on one's reconstructed outline:
    // an object larger than the radius met again from another side.
    let assignment = match assignment {
        Assignment::New if state.cfg.outline_merge_m > 0.0 => {
            match on_outline(state, a.x_m, a.y_m).await? {
                Some(t) => Assignment::Existing(t),
                None => Assignment::New,
            }
        }
        other => other,
    };
    let alarm = a.clone();
    let target_id = match assignment {
        Assignment::Existing(id) => {
            with_store(&state.store, move |s| s.insert_alarm(&alarm, id, now_ms())).await?;
            state
                .aggregator
                .lock()
                .map_err(|_| ServiceError::Task("lock".into()))?
                .merge(id, a.x_m, a.y_m);
            id
        }
        Assignment::New => {
            let id = with_store(&state.store, move |s| {
                let id = s.create_target(alarm.x_m, alarm.y_m, now_ms())?;
                s.insert_alarm(&alarm, id, now_ms())?;
                Ok(id)
            })
            .await?;
            state
                .aggregator
                .lock()
                .map_err(|_| ServiceError::Task("lock".into()))?
                .add(id, a.x_m, a.y_m);
            Metrics::inc(&state.metrics.targets_created);
            id
        }
    };
    Metrics::inc(&state.metrics.alarms_filed);
    tracing::info!(robot = %a.robot_id, alarm = a.alarm_id, target = target_id, x = a.x_m, y = a.y_m, "alarm");
    let _ = state.events.send(json!({"type": "alarm", "robot_id": a.robot_id, "alarm_id": a.alarm_id, "target_id": target_id, "x_m": a.x_m, "y_m": a.y_m, "strength": a.strength}));
    // A new alarm on a target already decided "avoid" is avoided too, at once: the
    // safe side needs no second look (an "ignore" does: it waits for its own scan
    // and the operator). So is one on an undecided target another robot alarmed on
    // first: that robot scans it, and this one keeps clear instead of scanning the
    // same object (the target's own decision still reaches every robot later).
    if matches!(assignment, Assignment::Existing(_)) {
        let (standing, alarms) = with_store(&state.store, move |s| {
            Ok((s.decisions(target_id)?, s.alarms_of_target(target_id)?))
        })
        .await?;
        let by = match standing.last() {
            Some(d) if d.decision == Decision::Avoid.as_str() => Some("standing decision"),
            Some(_) => None,
            None => alarms
                .iter()
                .any(|o| o.robot_id != a.robot_id)
                .then_some("another robot's alarm"),
        };
        if let Some(by) = by {
            send_command(
                state,
                &a.robot_id,
                CommandAction::Decision {
                    alarm_id: a.alarm_id,
                    decision: Decision::Avoid,
                },
                by,
            )
            .await?;
        }
    }
    publish_target(state, target_id).await
}

/// Candidates this far (m) from the alarm are checked for an outline merge: more
/// than any target's reach from its position.
const OUTLINE_REACH_M: f64 = 1.5;

/// The target, nearest first, whose latest reconstructed outline lies within
/// `outline_merge_m` of the point, if any.
async fn on_outline(
    state: &Arc<BaseState>,
    x_m: f64,
    y_m: f64,
) -> Result<Option<i64>, ServiceError> {
    let candidates = state
        .aggregator
        .lock()
        .map_err(|_| ServiceError::Task("lock".into()))?
        .within(x_m, y_m, OUTLINE_REACH_M);
    if candidates.is_empty() {
        return Ok(None);
    }
    let tol = state.cfg.outline_merge_m;
    with_store(&state.store, move |s| {
        for t in candidates {
            let Some((json, _)) = s.latest_reconstruction(t)? else {
                continue;
            };
            let Some(shape) = json.get("shape") else {
                continue;
            };
            let outline = crate::reconstruct::outline_of(shape);
            if crate::aggregate::distance_to_outline(x_m, y_m, &outline).is_some_and(|d| d <= tol) {
                return Ok(Some(t));
            }
        }
        Ok(None)
    })
    .await
}

async fn on_scan(state: &Arc<BaseState>, s: ShapeScanStatus) -> Result<(), ServiceError> {
    let (robot, alarm_id) = (s.robot_id.clone(), s.alarm_id);
    let Some(target_id) =
        with_store(&state.store, move |st| st.alarm_target(&robot, alarm_id)).await?
    else {
        tracing::warn!(robot = %s.robot_id, alarm = s.alarm_id, "scan status for an unknown alarm");
        return Ok(());
    };
    let label = match s.state {
        ScanState::Started | ScanState::InProgress => "scanning",
        ScanState::Done => "done",
        ScanState::Aborted => "aborted",
    };
    let scan = s.clone();
    with_store(&state.store, move |st| {
        st.upsert_scan(
            &scan.robot_id,
            scan.alarm_id,
            target_id,
            scan.first_seq,
            scan.last_seq,
            label,
        )?;
        if matches!(scan.state, ScanState::Started | ScanState::InProgress) {
            if let Some(t) = st.target(target_id)? {
                if t.state == "new" {
                    st.set_target_state(target_id, "scanning")?;
                }
            }
        }
        Ok(())
    })
    .await?;
    let _ = state.events.send(json!({"type": "scan", "robot_id": s.robot_id, "alarm_id": s.alarm_id, "target_id": target_id, "state": label, "fraction": s.fraction}));
    if s.state == ScanState::Done {
        state.pending_recons.fetch_add(1, Ordering::SeqCst);
        if state.recon_tx.send(s).is_err() {
            state.pending_recons.fetch_sub(1, Ordering::SeqCst);
        }
    } else {
        publish_target(state, target_id).await?;
    }
    Ok(())
}

/// Reconstructs each completed scan once its samples are committed.
async fn recon_loop(
    state: Arc<BaseState>,
    mut rx: mpsc::UnboundedReceiver<ShapeScanStatus>,
    sample_tx: std::sync::mpsc::Sender<WriterMsg>,
) {
    while let Some(scan) = rx.recv().await {
        // Wait (bounded) for the scan's samples to be committed.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        loop {
            let (done_tx, done_rx) = std::sync::mpsc::channel();
            if sample_tx.send(WriterMsg::Flush(done_tx)).is_ok() {
                let _ = tokio::task::spawn_blocking(move || {
                    done_rx.recv_timeout(Duration::from_secs(2))
                })
                .await;
            }
            // Every sample of the scan, not just its last: batches can arrive
            // out of order (history replies after live ones).
            let (robot, first, last) = (scan.robot_id.clone(), scan.first_seq, scan.last_seq);
            let want = last.saturating_sub(first) + 1;
            let have = with_store(&state.store, move |s| {
                Ok(s.samples_in_range(&robot, first, last)?.len() as u64)
            })
            .await
            .ok();
            if have.is_some_and(|n| n >= want) || tokio::time::Instant::now() > deadline {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        if let Err(e) = reconstruct_scan(&state, &scan).await {
            Metrics::inc(&state.metrics.reconstruction_failures);
            tracing::warn!(robot = %scan.robot_id, alarm = scan.alarm_id, error = %e, "reconstruction failed");
        }
        state.pending_recons.fetch_sub(1, Ordering::SeqCst);
    }
}

async fn reconstruct_scan(
    state: &Arc<BaseState>,
    scan: &ShapeScanStatus,
) -> Result<(), ServiceError> {
    let (robot, alarm_id, first, last) = (
        scan.robot_id.clone(),
        scan.alarm_id,
        scan.first_seq,
        scan.last_seq,
    );
    let (target_id, samples) = with_store(&state.store, move |s| {
        let t = s.alarm_target(&robot, alarm_id)?;
        Ok((t, s.samples_in_range(&robot, first, last)?))
    })
    .await?;
    let Some(target_id) = target_id else {
        return Ok(());
    };
    let (cx, cy, half) = (scan.x_m, scan.y_m, scan.half_size_m.max(0.2));
    let method = state.cfg.recon_method;
    let full = method.config();
    // The strip fit takes up to seconds: the shape is decided on the sheet estimate
    // (milliseconds) first, and the strips' drawing, where they fit better, follows.
    let refine = full.strips.is_some();
    let quick = demine_recon::ReconConfig {
        strips: None,
        ..full.clone()
    };
    let samples = Arc::new(samples);
    let first = Arc::clone(&samples);
    let result = tokio::task::spawn_blocking(move || {
        crate::reconstruct::reconstruct_samples(&first, cx, cy, half, quick)
    })
    .await
    .map_err(|e| ServiceError::Task(e.to_string()))?;
    let out = match result {
        Ok(o) => o,
        Err(e) => return Err(ServiceError::Task(format!("reconstruction: {e}"))),
    };
    store_reconstruction(state, target_id, method, &out).await?;
    if let Some(decision) = state.cfg.auto_decision {
        decide(
            state,
            target_id,
            decision,
            "auto-policy",
            "headless demo auto-policy",
        )
        .await?;
    }
    if refine {
        // The strip fit runs beside the loop, not in it: a fit of seconds would
        // otherwise hold the next scan's quick shape and decision back, and with
        // it a robot waiting in the field (demo run 52: holds of 75 and 151 s at
        // ten times real time, where the sheet estimate takes milliseconds). It
        // counts as pending until stored, so `settle` still waits for it.
        state.pending_recons.fetch_add(1, Ordering::SeqCst);
        let st = Arc::clone(state);
        tokio::spawn(async move {
            let result = tokio::task::spawn_blocking(move || {
                crate::reconstruct::reconstruct_samples(&samples, cx, cy, half, full)
            })
            .await;
            let stored = match result {
                Ok(Ok(o)) if o.strips_drawn => {
                    store_reconstruction(&st, target_id, method, &o).await
                }
                Ok(Ok(_)) => Ok(()),
                Ok(Err(e)) => Err(ServiceError::Task(format!("reconstruction: {e}"))),
                Err(e) => Err(ServiceError::Task(e.to_string())),
            };
            if let Err(e) = stored {
                Metrics::inc(&st.metrics.reconstruction_failures);
                tracing::warn!(target = target_id, error = %e, "strip fit failed");
            }
            st.pending_recons.fetch_sub(1, Ordering::SeqCst);
        });
    }
    Ok(())
}

/// Stores a reconstruction as the target's latest and tells the operators.
async fn store_reconstruction(
    state: &Arc<BaseState>,
    target_id: i64,
    method: crate::config::ReconMethod,
    out: &crate::reconstruct::Output,
) -> Result<(), ServiceError> {
    let (json_v, png, class) = (out.json.clone(), out.png.clone(), out.summary.class.clone());
    with_store(&state.store, move |s| {
        s.insert_reconstruction(target_id, method.as_str(), &json_v, &class, &png, now_ms())?;
        Ok(())
    })
    .await?;
    Metrics::inc(&state.metrics.reconstructions);
    tracing::info!(target = target_id, class = %out.summary.class, confidence = out.summary.confidence, strips = out.strips_drawn, "reconstructed");
    let _ = state.events.send(json!({"type": "reconstruction", "target_id": target_id, "class": out.summary.class, "confidence": out.summary.confidence}));
    publish_target(state, target_id).await
}

/// Records a decision and sends it to every robot with an alarm on the target.
pub async fn decide(
    state: &Arc<BaseState>,
    target_id: i64,
    decision: Decision,
    who: &str,
    note: &str,
) -> Result<(), ServiceError> {
    let (who_s, note_s) = (who.to_string(), note.to_string());
    let alarms = with_store(&state.store, move |s| {
        s.insert_decision(target_id, decision.as_str(), &who_s, &note_s, now_ms())?;
        s.alarms_of_target(target_id)
    })
    .await?;
    Metrics::inc(&state.metrics.decisions);
    for a in alarms {
        send_command(
            state,
            &a.robot_id,
            CommandAction::Decision {
                alarm_id: a.alarm_id as u64,
                decision,
            },
            who,
        )
        .await?;
    }
    let _ = state.events.send(json!({"type": "decision", "target_id": target_id, "decision": decision.as_str(), "by": who}));
    publish_target(state, target_id).await
}

/// Sends a robot a field to cover, with every hazard the base station knows of
/// (targets not decided `ignore`, from any robot's alarms), so its wheels keep
/// clear of other robots' finds on the new field and on the way to it.
pub async fn start_mission(
    state: &Arc<BaseState>,
    robot_id: &str,
    mission_id: u64,
    field: Vec<[f64; 2]>,
    who: &str,
) -> Result<u64, ServiceError> {
    let hazards = with_store(&state.store, |s| {
        Ok(s.targets()?
            .into_iter()
            .filter(|t| t.decision.as_deref() != Some(Decision::Ignore.as_str()))
            .map(|t| [t.x_m, t.y_m])
            .collect::<Vec<_>>())
    })
    .await?;
    send_command(
        state,
        robot_id,
        CommandAction::StartMission {
            mission_id,
            field,
            hazards,
        },
        who,
    )
    .await
}

/// Sends a command to a robot, recording it first so its ack can be matched.
pub async fn send_command(
    state: &Arc<BaseState>,
    robot_id: &str,
    action: CommandAction,
    who: &str,
) -> Result<u64, ServiceError> {
    let cmd_id = state.next_cmd_id.fetch_add(1, Ordering::Relaxed);
    let action_json = match &action {
        CommandAction::StartMission {
            mission_id,
            field,
            hazards,
        } => {
            json!({"action": "start_mission", "mission_id": mission_id, "field": field, "hazards": hazards})
        }

        CommandAction::Pause => json!({"action": "pause"}),
        CommandAction::Resume => json!({"action": "resume"}),
        CommandAction::Abort => json!({"action": "abort"}),
        CommandAction::Decision { alarm_id, decision } => {
            json!({"action": "decision", "alarm_id": alarm_id, "decision": decision.as_str()})
        }
    }
    .to_string();
    let (r, w) = (robot_id.to_string(), who.to_string());
    with_store(&state.store, move |s| {
        s.insert_command(&r, cmd_id, &action_json, &w, now_ms())
    })
    .await?;
    let cmd = Message::Command(Command {
        cmd_id,
        base_id: state.cfg.base_id.clone(),
        issued_by: who.to_string(),
        action,
    });
    let key = keys::robot_key(robot_id, RobotTopic::Cmd);
    if let Some(r) = &state.recorder {
        r.raw(&key, protocol::encode(&cmd));
    }
    demine_link::put(&state.session, &key, &cmd).await?;
    Metrics::inc(&state.metrics.commands_sent);
    Ok(cmd_id)
}

/// Builds the public report of a target.
pub async fn target_report(
    state: &Arc<BaseState>,
    target_id: i64,
) -> Result<Option<TargetReport>, ServiceError> {
    let base_id = state.cfg.base_id.clone();
    with_store(&state.store, move |s| {
        report_from_store(s, &base_id, target_id)
    })
    .await
}

/// Every target with its public report, read in one visit to the store.
pub async fn targets_with_reports(
    state: &Arc<BaseState>,
) -> Result<Vec<(crate::store::TargetRow, Option<TargetReport>)>, ServiceError> {
    let base_id = state.cfg.base_id.clone();
    with_store(&state.store, move |s| {
        let mut out = Vec::new();
        for t in s.targets()? {
            let report = report_from_store(s, &base_id, t.target_id)?;
            out.push((t, report));
        }
        Ok(out)
    })
    .await
}

/// A target's report from the store (no I/O beyond SQLite).
pub fn report_from_store(
    s: &Store,
    base_id: &str,
    target_id: i64,
) -> Result<Option<TargetReport>, StoreError> {
    let Some(t) = s.target(target_id)? else {
        return Ok(None);
    };
    let alarms = s.alarms_of_target(target_id)?;
    let recon = s.latest_reconstruction(target_id)?;
    let decisions = s.decisions(target_id)?;
    let shape = recon.and_then(|(j, _)| crate::reconstruct::summary_from_json(&j));
    let state = match t.state.as_str() {
        "scanning" => TargetState::Scanning,
        "reconstructed" => TargetState::Reconstructed,
        "decided" => TargetState::Decided,
        "cleared" => TargetState::Cleared,
        _ => TargetState::New,
    };
    Ok(Some(TargetReport {
        base_id: base_id.to_string(),
        target_id: t.target_id as u64,
        state,
        x_m: t.x_m,
        y_m: t.y_m,
        alarms: alarms
            .iter()
            .map(|a| (a.robot_id.clone(), a.alarm_id as u64))
            .collect(),
        shape,
        decision: decisions.last().map(|d| {
            if d.decision == "ignore" {
                Decision::Ignore
            } else {
                Decision::Avoid
            }
        }),
        decided_by: decisions.last().map(|d| d.decided_by.clone()),
    }))
}

async fn publish_target(state: &Arc<BaseState>, target_id: i64) -> Result<(), ServiceError> {
    if let Some(report) = target_report(state, target_id).await? {
        let _ = state.events.send(
            json!({"type": "target", "target_id": target_id, "state": report.state.as_str()}),
        );
        if let Some(r) = &state.recorder {
            r.target(&report);
        }
        demine_link::put(
            &state.session,
            &keys::target_key(&state.cfg.base_id),
            &Message::Target(report),
        )
        .await?;
    }
    Ok(())
}

async fn spawn_liveliness(
    state: Arc<BaseState>,
) -> Result<tokio::task::JoinHandle<()>, ServiceError> {
    let sub = state
        .session
        .liveliness()
        .declare_subscriber(keys::all_robots(RobotTopic::Alive))
        .history(true)
        .await
        .map_err(zerr("declaring the liveliness subscriber"))?;
    Ok(tokio::spawn(async move {
        while let Ok(sample) = sub.recv_async().await {
            // A forged token (an id that cannot be a robot's, or one the config
            // does not list) is counted like any other bad input, never shown.
            let Some((robot, _)) = keys::parse_robot_key(sample.key_expr().as_str())
                .filter(|(r, _)| protocol::valid_robot_id(r))
            else {
                Metrics::inc(&state.metrics.bad_key);
                continue;
            };
            if !known_robot(&state, robot) {
                continue;
            }
            let online = sample.kind() == SampleKind::Put;
            let robot = robot.to_string();
            if let Ok(mut map) = state.online.lock() {
                map.insert(robot.clone(), online);
                state.metrics.robots_online.store(
                    map.values().filter(|v| **v).count() as u64,
                    Ordering::Relaxed,
                );
            }
            tracing::info!(robot = %robot, online, "robot presence");
            let r = robot.clone();
            let _ = with_store(&state.store, move |s| {
                s.set_robot_online(&r, now_ms(), online)
            })
            .await;
            let _ = state
                .events
                .send(json!({"type": "robot", "robot_id": robot, "online": online}));
        }
    }))
}

impl BaseState {
    /// Whether a robot currently holds its liveliness token.
    pub fn is_online(&self, robot_id: &str) -> bool {
        self.online
            .lock()
            .ok()
            .and_then(|m| m.get(robot_id).copied())
            .unwrap_or(false)
    }

    /// Shape of a target, if reconstructed.
    pub fn coverage_cells(&self) -> Vec<(i32, i32)> {
        self.coverage
            .lock()
            .map(|c| c.iter().copied().collect())
            .unwrap_or_default()
    }
}

/// Re-exported for the API's GeoJSON export.
pub fn shape_of(report: &TargetReport) -> Option<&ShapeSummary> {
    report.shape.as_ref()
}

/// Decodes raw bytes as a demine message (used by replay and tests).
pub fn decode(bytes: &[u8]) -> Result<Message, DecodeError> {
    protocol::decode(bytes)
}
