//! `demine replay FILE.mcap`: feeds a base-station recording back through a
//! fresh base station, so a past day can be re-reconstructed with another
//! method into a new store.
//!
//! Only the raw robot channels (`demine/robot/{id}/{telemetry,detector,alarm,
//! scan,ack}`, encoding `cbor`) are fed, byte for byte and in recorded order,
//! through the same decoding, checks and handling as live zenoh traffic
//! ([`demine_basestation::service::Base::feed`]). The JSON views, the
//! commands and the target reports the original base station sent are
//! skipped: the replaying base station makes its own. A recording cut short
//! by a crash replays up to its last complete chunk.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use demine_basestation::auth::Auth;
use demine_basestation::config::{BaseConfig, ReconMethod, RecordingConfig};
use demine_basestation::recording::RAW_ENCODING;
use demine_basestation::service::{Base, with_store};
use demine_common::keys::{self, RobotTopic};
use demine_link::ZenohSettings;

/// Options of `demine replay` (the CLI contract).
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    pub file: PathBuf,
    /// Store to create; default `FILE.replay.sqlite` beside the recording.
    pub db: Option<PathBuf>,
    pub method: ReconMethod,
}

/// How far a replay has got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    pub read: u64,
    pub fed: u64,
    /// Messages in the file, when its summary says (a crashed file has none).
    pub total: Option<u64>,
}

/// What a replay did.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySummary {
    pub db: PathBuf,
    pub method: ReconMethod,
    /// Messages read from the file (all channels).
    pub messages: u64,
    /// Raw robot messages fed to the base station.
    pub fed: u64,
    /// Payloads the base station rejected (bad CBOR, version, values, ids).
    pub rejected: u64,
    pub samples_stored: u64,
    pub targets: usize,
    pub reconstructions: u64,
    pub reconstruction_failures: u64,
    /// (target id, class) of every reconstructed target.
    pub classes: Vec<(i64, String)>,
    /// The file ended without its footer (a crash): replayed up to the last chunk.
    pub truncated: bool,
    pub elapsed_s: f64,
}

impl ReplaySummary {
    /// The summary as the CLI prints it.
    pub fn table(&self) -> String {
        let mut out = format!(
            "replay summary ({} method{})\n  messages read      {}\n  messages fed       {}\n  rejected           {}\n  samples stored     {}\n  targets            {}\n  reconstructions    {} ({} failed)\n",
            self.method.as_str(),
            if self.truncated {
                ", recording truncated"
            } else {
                ""
            },
            self.messages,
            self.fed,
            self.rejected,
            self.samples_stored,
            self.targets,
            self.reconstructions,
            self.reconstruction_failures,
        );
        for (id, class) in &self.classes {
            out.push_str(&format!("    target {id}: {class}\n"));
        }
        out.push_str(&format!(
            "  store              {}\n  took               {:.1} s\n",
            self.db.display(),
            self.elapsed_s
        ));
        out
    }
}

/// The default store of a replay: `FILE.replay.sqlite` beside the recording.
pub fn default_db(file: &Path) -> PathBuf {
    file.with_extension("replay.sqlite")
}

/// Whether a recorded channel is a raw robot stream the base station ingests.
fn is_robot_stream(topic: &str, encoding: &str) -> bool {
    encoding == RAW_ENCODING
        && matches!(
            keys::parse_robot_key(topic),
            Some((
                _,
                RobotTopic::Telemetry
                    | RobotTopic::Detector
                    | RobotTopic::Alarm
                    | RobotTopic::Scan
                    | RobotTopic::Ack
            ))
        )
}

/// Replays a recording; `progress` is called about once a second.
pub async fn run(
    opts: ReplayOptions,
    mut progress: impl FnMut(Progress),
) -> anyhow::Result<ReplaySummary> {
    let started = Instant::now();
    let bytes =
        std::fs::read(&opts.file).with_context(|| format!("reading {}", opts.file.display()))?;
    let db = opts.db.clone().unwrap_or_else(|| default_db(&opts.file));
    if db.exists() {
        bail!(
            "{} exists: replay writes a new store (pass another --db or delete it)",
            db.display()
        );
    }
    let data_dir = db
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let cfg = BaseConfig {
        data_dir,
        db: Some(db.clone()),
        zenoh: ZenohSettings {
            mode: Some("peer".into()),
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..ZenohSettings::default()
        },
        recon_method: opts.method,
        recording: RecordingConfig {
            enabled: false,
            ..RecordingConfig::default()
        },
        auto_decision: None,
        ..BaseConfig::default()
    };
    let base = Base::start(cfg, Auth::new(Vec::new())?)
        .await
        .context("starting the replaying base station")?;

    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{} is not an MCAP file", opts.file.display()))?;
    let total = mcap::Summary::read(&bytes)
        .ok()
        .flatten()
        .and_then(|s| s.stats.map(|st| st.message_count));
    let (mut read, mut fed, mut truncated) = (0u64, 0u64, false);
    let mut last_report = Instant::now();
    for (i, m) in stream.enumerate() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                // A recording cut by a crash ends in a partial chunk.
                tracing::warn!(error = %e, after = i, "recording ends early; replaying what came before");
                truncated = true;
                break;
            }
        };
        read += 1;
        if is_robot_stream(&m.channel.topic, &m.channel.message_encoding) {
            base.feed(&m.channel.topic, &m.data);
            fed += 1;
        }
        if last_report.elapsed() >= Duration::from_secs(1) {
            last_report = Instant::now();
            // Let the base station catch up so memory stays bounded.
            base.settle().await;
            progress(Progress { read, fed, total });
        }
    }
    base.settle().await;
    progress(Progress { read, fed, total });

    let state = base.state.clone();
    let m = &state.metrics;
    let load = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
    let rejected = load(&m.bad_payloads)
        + load(&m.bad_wrong_version)
        + load(&m.bad_invalid)
        + load(&m.bad_key)
        + load(&m.bad_unknown_robot);
    let targets = with_store(&state.store, |s| s.targets()).await?;
    let summary = ReplaySummary {
        db,
        method: opts.method,
        messages: read,
        fed,
        rejected,
        samples_stored: load(&m.samples_stored),
        targets: targets.len(),
        reconstructions: load(&m.reconstructions),
        reconstruction_failures: load(&m.reconstruction_failures),
        classes: targets
            .iter()
            .filter_map(|t| Some((t.target_id, t.class.clone()?)))
            .collect(),
        truncated,
        elapsed_s: started.elapsed().as_secs_f64(),
    };
    drop(state);
    base.shutdown().await;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_raw_robot_streams_are_fed() {
        let det = keys::robot_key("r1", RobotTopic::Detector);
        assert!(is_robot_stream(&det, "cbor"));
        assert!(!is_robot_stream(&det, "json"));
        assert!(!is_robot_stream(&format!("{det}/fix"), "cbor"));
        assert!(!is_robot_stream(
            &keys::robot_key("r1", RobotTopic::Cmd),
            "cbor"
        ));
        assert!(!is_robot_stream(&keys::target_key("tent"), "cbor"));
        assert_eq!(
            default_db(Path::new("/x/day.mcap")),
            PathBuf::from("/x/day.replay.sqlite")
        );
    }
}
