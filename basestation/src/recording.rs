//! MCAP recording of everything the base station receives, so a past day can
//! be replayed (`demine replay`) and opened in Foxglove.
//!
//! One file per start. Every raw payload goes, byte for byte, on a channel
//! named after its zenoh key with message encoding `cbor` (lossless: replay
//! feeds exactly these bytes back). Where one of Foxglove's well-known schemas
//! fits, a JSON view goes alongside: robot positions (telemetry) and alarms as
//! `foxglove.LocationFix` on `{key}/fix`, target outlines as `foxglove.GeoJSON`
//! on `{key}/geojson`.
//!
//! The writer runs on its own thread behind an unbounded channel, so a zenoh
//! callback never waits on the disk. It closes the open chunk at least every
//! `flush_interval_s` and hands it to the OS: a crash (even SIGKILL) loses at
//! most the last chunk; a clean stop writes the summary and footer.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use demine_common::geo::GeoOrigin;
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{self, Message, TargetReport};
use serde_json::json;

use crate::config::RecordingConfig;

/// Message encoding of the raw channels (MCAP's well-known `cbor`).
pub const RAW_ENCODING: &str = "cbor";
/// Suffix of the LocationFix channels.
pub const FIX_SUFFIX: &str = "/fix";
/// Suffix of the GeoJSON channels.
pub const GEOJSON_SUFFIX: &str = "/geojson";

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("creating the recording folder {path}: {source}")]
    Dir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("creating {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing the recording {path}: {source}")]
    Write {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("the recording thread failed: {0}")]
    Thread(String),
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingSummary {
    pub path: PathBuf,
    pub messages: u64,
    pub channels: usize,
}

enum Record {
    /// A payload as it arrived (or left) on a zenoh key.
    Raw {
        key: String,
        log_time_ns: u64,
        bytes: Vec<u8>,
    },
    /// A target report the base station published.
    Target {
        log_time_ns: u64,
        report: Box<TargetReport>,
    },
    /// Write the summary and footer and stop.
    Close,
}

/// A cheap, cloneable handle the ingest paths record through.
#[derive(Clone)]
pub struct RecordHandle {
    tx: mpsc::Sender<Record>,
}

impl RecordHandle {
    /// Records a raw payload seen on `key`.
    pub fn raw(&self, key: &str, bytes: Vec<u8>) {
        let _ = self.tx.send(Record::Raw {
            key: key.to_string(),
            log_time_ns: now_ns(),
            bytes,
        });
    }

    /// Records a target report the base station published.
    pub fn target(&self, report: &TargetReport) {
        let _ = self.tx.send(Record::Target {
            log_time_ns: now_ns(),
            report: Box::new(report.clone()),
        });
    }
}

/// The running recorder: a writer thread and the file it writes.
pub struct Recorder {
    handle: Option<RecordHandle>,
    thread: Option<std::thread::JoinHandle<Result<RecordingSummary, RecordingError>>>,
    path: PathBuf,
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

impl Recorder {
    /// Creates `{dir}/demine-{base_id}-{unix_ms}.mcap` and starts the writer.
    pub fn start(
        cfg: &RecordingConfig,
        dir: &Path,
        base_id: &str,
        origin: GeoOrigin,
    ) -> Result<Self, RecordingError> {
        std::fs::create_dir_all(dir).map_err(|source| RecordingError::Dir {
            path: dir.to_path_buf(),
            source,
        })?;
        let mut path = dir.join(format!("demine-{base_id}-{}.mcap", now_ns() / 1_000_000));
        let mut n = 1;
        while path.exists() {
            path = dir.join(format!(
                "demine-{base_id}-{}-{n}.mcap",
                now_ns() / 1_000_000
            ));
            n += 1;
        }
        let file = File::create(&path).map_err(|source| RecordingError::Create {
            path: path.clone(),
            source,
        })?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("demine")
            .chunk_size(Some(cfg.chunk_kib * 1024))
            .create(BufWriter::with_capacity(256 * 1024, file))
            .map_err(|source| RecordingError::Write {
                path: path.clone(),
                source,
            })?;
        let (tx, rx) = mpsc::channel();
        let flush_every = Duration::from_secs_f64(cfg.flush_interval_s);
        let thread_path = path.clone();
        let thread = std::thread::Builder::new()
            .name("mcap-recorder".into())
            .spawn(move || {
                let _span = tracing::info_span!("recorder").entered();
                let mut w = McapSink::new(writer, origin);
                let result = w.run(rx, flush_every);
                let finished = w.finish();
                let map = |source| RecordingError::Write {
                    path: thread_path.clone(),
                    source,
                };
                result.map_err(map)?;
                let (messages, channels) = finished.map_err(map)?;
                Ok(RecordingSummary {
                    path: thread_path,
                    messages,
                    channels,
                })
            })
            .map_err(|e| RecordingError::Thread(e.to_string()))?;
        tracing::info!(path = %path.display(), "recording to MCAP");
        Ok(Self {
            handle: Some(RecordHandle { tx }),
            thread: Some(thread),
            path,
        })
    }

    pub fn handle(&self) -> Option<RecordHandle> {
        self.handle.clone()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes what is queued, the summary and the footer, and closes the file.
    /// Records sent through a handle after this are dropped.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordingError> {
        if let Some(h) = self.handle.take() {
            let _ = h.tx.send(Record::Close);
        }
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| RecordingError::Thread("the recording thread panicked".into()))?,
            None => Err(RecordingError::Thread("already finished".into())),
        }
    }
}

/// Channel ids by topic, written lazily as topics appear.
struct McapSink {
    w: mcap::Writer<BufWriter<File>>,
    origin: GeoOrigin,
    channels: HashMap<String, u16>,
    sequence: HashMap<u16, u32>,
    fix_schema: Option<u16>,
    geojson_schema: Option<u16>,
    messages: u64,
}

impl McapSink {
    fn new(w: mcap::Writer<BufWriter<File>>, origin: GeoOrigin) -> Self {
        Self {
            w,
            origin,
            channels: HashMap::new(),
            sequence: HashMap::new(),
            fix_schema: None,
            geojson_schema: None,
            messages: 0,
        }
    }

    fn run(&mut self, rx: mpsc::Receiver<Record>, flush_every: Duration) -> mcap::McapResult<()> {
        let mut last_flush = Instant::now();
        let mut dirty = false;
        loop {
            let wait = flush_every.saturating_sub(last_flush.elapsed());
            match rx.recv_timeout(wait) {
                Ok(Record::Close) => return Ok(()),
                Ok(rec) => {
                    self.record(rec)?;
                    dirty = true;
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
            }
            if last_flush.elapsed() >= flush_every {
                if dirty {
                    // Closes the chunk and hands it to the OS.
                    self.w.flush()?;
                    dirty = false;
                }
                last_flush = Instant::now();
            }
        }
    }

    fn finish(&mut self) -> mcap::McapResult<(u64, usize)> {
        self.w.finish()?;
        Ok((self.messages, self.channels.len()))
    }

    fn record(&mut self, rec: Record) -> mcap::McapResult<()> {
        match rec {
            Record::Raw {
                key,
                log_time_ns,
                bytes,
            } => {
                let view = fix_of(&key, &bytes, self.origin);
                let ch = self.raw_channel(&key)?;
                self.write(ch, log_time_ns, &bytes)?;
                if let Some((frame, lat, lon)) = view {
                    let ch = self.fix_channel(&format!("{key}{FIX_SUFFIX}"))?;
                    let msg = location_fix(log_time_ns, &frame, lat, lon);
                    self.write(ch, log_time_ns, msg.as_bytes())?;
                }
            }
            Record::Target {
                log_time_ns,
                report,
            } => {
                let key = keys::target_key(&report.base_id);
                let bytes = protocol::encode(&Message::Target((*report).clone()));
                let ch = self.raw_channel(&key)?;
                self.write(ch, log_time_ns, &bytes)?;
                let ch = self.geojson_channel(&format!("{key}{GEOJSON_SUFFIX}"))?;
                let doc = target_geojson(&report, self.origin);
                let msg = json!({"geojson": doc.to_string()}).to_string();
                self.write(ch, log_time_ns, msg.as_bytes())?;
            }
            Record::Close => {}
        }
        Ok(())
    }

    fn write(&mut self, channel: u16, log_time_ns: u64, data: &[u8]) -> mcap::McapResult<()> {
        let seq = self.sequence.entry(channel).or_insert(0);
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.w.write_to_known_channel(&header, data)?;
        self.messages += 1;
        Ok(())
    }

    fn raw_channel(&mut self, topic: &str) -> mcap::McapResult<u16> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let meta = BTreeMap::from([
            ("zenoh_encoding".to_string(), "application/cbor".to_string()),
            (
                "protocol_version".to_string(),
                protocol::PROTOCOL_VERSION.to_string(),
            ),
        ]);
        let id = self.w.add_channel(0, topic, RAW_ENCODING, &meta)?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    fn fix_channel(&mut self, topic: &str) -> mcap::McapResult<u16> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema = match self.fix_schema {
            Some(s) => s,
            None => {
                let s = self.w.add_schema(
                    "foxglove.LocationFix",
                    "jsonschema",
                    LOCATION_FIX_SCHEMA.as_bytes(),
                )?;
                self.fix_schema = Some(s);
                s
            }
        };
        let id = self
            .w
            .add_channel(schema, topic, "json", &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    fn geojson_channel(&mut self, topic: &str) -> mcap::McapResult<u16> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema = match self.geojson_schema {
            Some(s) => s,
            None => {
                let s = self.w.add_schema(
                    "foxglove.GeoJSON",
                    "jsonschema",
                    GEOJSON_SCHEMA.as_bytes(),
                )?;
                self.geojson_schema = Some(s);
                s
            }
        };
        let id = self
            .w
            .add_channel(schema, topic, "json", &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }
}

/// Where a raw payload says a robot (or its alarm) is: (frame id, lat, lon).
/// Only telemetry and alarms carry a position worth a map point.
fn fix_of(key: &str, bytes: &[u8], origin: GeoOrigin) -> Option<(String, f64, f64)> {
    let (_, topic) = keys::parse_robot_key(key)?;
    if !matches!(topic, RobotTopic::Telemetry | RobotTopic::Alarm) {
        return None;
    }
    match protocol::decode(bytes).ok()? {
        Message::Telemetry(t) => Some((t.robot_id, t.lat_deg, t.lon_deg)),
        Message::Alarm(a) => {
            let (lat, lon) = origin.to_wgs84(a.x_m, a.y_m);
            Some((format!("{}/alarm/{}", a.robot_id, a.alarm_id), lat, lon))
        }
        _ => None,
    }
}

fn location_fix(log_time_ns: u64, frame: &str, lat: f64, lon: f64) -> String {
    json!({
        "timestamp": {"sec": log_time_ns / 1_000_000_000, "nsec": log_time_ns % 1_000_000_000},
        "frame_id": frame,
        "latitude": lat,
        "longitude": lon,
        "altitude": 0.0,
        "position_covariance": vec![0.0_f64; 9],
        "position_covariance_type": 0,
    })
    .to_string()
}

/// A target as a GeoJSON FeatureCollection (RFC 7946, lon/lat): its point and,
/// once reconstructed, its outline.
pub fn target_geojson(report: &TargetReport, origin: GeoOrigin) -> serde_json::Value {
    let ll = |x: f64, y: f64| {
        let (lat, lon) = origin.to_wgs84(x, y);
        json!([lon, lat])
    };
    let props = json!({
        "target_id": report.target_id,
        "state": report.state.as_str(),
        "class": report.shape.as_ref().map(|s| s.class.clone()),
        "decision": report.decision.map(|d| d.as_str()),
    });
    let mut features = vec![json!({
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": ll(report.x_m, report.y_m)},
        "properties": props,
    })];
    if let Some(shape) = report.shape.as_ref().filter(|s| !s.outline.is_empty()) {
        let coords: Vec<serde_json::Value> = shape
            .outline
            .iter()
            .map(|poly| {
                let rings: Vec<serde_json::Value> = poly
                    .iter()
                    .map(|ring| {
                        serde_json::Value::Array(ring.iter().map(|p| ll(p[0], p[1])).collect())
                    })
                    .collect();
                serde_json::Value::Array(rings)
            })
            .collect();
        features.push(json!({
            "type": "Feature",
            "geometry": {"type": "MultiPolygon", "coordinates": coords},
            "properties": props,
        }));
    }
    json!({"type": "FeatureCollection", "features": features})
}

/// JSON Schema of Foxglove's `foxglove.LocationFix`, written for this recorder.
const LOCATION_FIX_SCHEMA: &str = r#"{
  "title": "foxglove.LocationFix",
  "description": "A navigation satellite fix for any Global Navigation Satellite System",
  "type": "object",
  "properties": {
    "timestamp": {
      "type": "object",
      "title": "time",
      "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}
      }
    },
    "frame_id": {"type": "string"},
    "latitude": {"type": "number", "description": "Latitude in degrees"},
    "longitude": {"type": "number", "description": "Longitude in degrees"},
    "altitude": {"type": "number", "description": "Altitude in meters"},
    "position_covariance": {
      "type": "array",
      "items": {"type": "number"},
      "minItems": 9,
      "maxItems": 9
    },
    "position_covariance_type": {
      "type": "integer",
      "description": "0 unknown, 1 approximated, 2 diagonal known, 3 known",
      "oneOf": [
        {"title": "UNKNOWN", "const": 0},
        {"title": "APPROXIMATED", "const": 1},
        {"title": "DIAGONAL_KNOWN", "const": 2},
        {"title": "KNOWN", "const": 3}
      ]
    }
  }
}"#;

/// JSON Schema of Foxglove's `foxglove.GeoJSON`.
const GEOJSON_SCHEMA: &str = r#"{
  "title": "foxglove.GeoJSON",
  "description": "GeoJSON data for annotating maps",
  "type": "object",
  "properties": {
    "geojson": {"type": "string", "description": "GeoJSON data encoded as a UTF-8 string"}
  }
}"#;

#[cfg(test)]
mod tests {
    use super::*;
    use demine_common::protocol::{Alarm, TargetState};

    fn alarm_bytes() -> Vec<u8> {
        protocol::encode(&Message::Alarm(Alarm {
            robot_id: "r1".into(),
            alarm_id: 3,
            x_m: 1.0,
            y_m: 2.0,
            strength: 5.0,
            t_s: 1.0,
            part_of: None,
        }))
    }

    #[test]
    fn a_recording_holds_raw_and_map_channels() {
        let dir = std::env::temp_dir().join(format!("demine-rec-test-{}", std::process::id()));
        let rec = Recorder::start(
            &RecordingConfig::default(),
            &dir,
            "tent",
            GeoOrigin::default(),
        )
        .expect("start");
        let h = rec.handle().expect("handle");
        let alarm_key = keys::robot_key("r1", RobotTopic::Alarm);
        h.raw(&alarm_key, alarm_bytes());
        h.raw(&keys::robot_key("r1", RobotTopic::Detector), vec![1, 2, 3]);
        h.target(&TargetReport {
            base_id: "tent".into(),
            target_id: 1,
            state: TargetState::New,
            x_m: 1.0,
            y_m: 2.0,
            alarms: vec![("r1".into(), 3)],
            shape: None,
            decision: None,
            decided_by: None,
        });
        drop(h);
        let summary = rec.finish().expect("finish");
        assert_eq!(summary.messages, 5);
        let bytes = std::fs::read(&summary.path).expect("read back");
        let mut topics: Vec<(String, String, Option<String>)> = Vec::new();
        let mut raw_alarm = None;
        for m in mcap::MessageStream::new(&bytes).expect("mcap") {
            let m = m.expect("message");
            let schema = m.channel.schema.as_ref().map(|s| s.name.clone());
            if m.channel.topic == alarm_key {
                raw_alarm = Some(m.data.to_vec());
            }
            topics.push((
                m.channel.topic.clone(),
                m.channel.message_encoding.clone(),
                schema,
            ));
        }
        assert_eq!(raw_alarm, Some(alarm_bytes()), "raw payloads are lossless");
        let fix = format!("{alarm_key}{FIX_SUFFIX}");
        assert!(topics.contains(&(fix, "json".into(), Some("foxglove.LocationFix".into()))));
        let geo = format!("{}{GEOJSON_SUFFIX}", keys::target_key("tent"));
        assert!(topics.contains(&(geo, "json".into(), Some("foxglove.GeoJSON".into()))));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
