//! The robot's durable spool: detector batches the base station has not yet
//! acknowledged, and the mission's progress, in `spool_dir`, so neither a link
//! outage, a base-station crash nor a robot restart loses or repeats a sample
//! or a mission step.
//!
//! Layout of the folder:
//!
//! - `samples-{first_seq:020}.log`: append-only segments of detector batches,
//!   each record `"DSB1"`, payload length (u32 LE), first and last sequence
//!   number (u64 LE), CRC-32 of the payload (u32 LE), then the payload (the
//!   batch exactly as published). A record cut short by a crash fails its
//!   length or CRC and is dropped (the segment is truncated back to the last
//!   good record). A new segment starts past [`SEGMENT_BYTES`]; a segment whose
//!   batches are all acknowledged is deleted.
//! - `acked`: the base station's acknowledgement, one decimal number: every
//!   sample with a lower sequence number is in its store. Written to a temp
//!   file and renamed; synced before any segment is deleted.
//! - `mission.cbor`: the mission (see [`SavedMission`]), temp file + fsync +
//!   rename, so a reader sees the old or the new one, never half.
//!
//! Batches are appended before they are published, and published only once
//! synced ([`Spool::sync`]), in groups: a sample the base station can have seen
//! is always on disk, so a restarted robot never reuses a sequence number.
//! Sequence numbers continue from the spool on start. Unacknowledged batches
//! are also kept in memory (a day of samples is tens of MB) and re-sent while
//! the base station is reachable and has not acknowledged them; the store keeps
//! each (robot, seq) once, so a re-sent sample is harmless.
//!
//! [`Spool::memory`] keeps the same books without a folder: re-sending after a
//! link outage still works, a restart starts afresh.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use demine_common::geometry::Pose2;
use serde::{Deserialize, Serialize};

use crate::core::mission::MissionSnapshot;

/// A segment is closed and a new one started past this size (bytes).
pub const SEGMENT_BYTES: u64 = 4 * 1024 * 1024;

/// A spool without a folder keeps at most this many unacknowledged batches.
pub const MEMORY_BATCHES: usize = 20_000;

/// Version of [`SavedMission`]; a spool of another version is not resumed.
pub const MISSION_FORMAT: u32 = 1;

const MAGIC: &[u8; 4] = b"DSB1";
const HEADER: usize = 4 + 4 + 8 + 8 + 4;
/// Largest record payload accepted on reading (a detector payload's limit).
const MAX_RECORD: usize = demine_common::protocol::MAX_PAYLOAD_BYTES;

/// Why the spool could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum SpoolError {
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("encoding the mission: {0}")]
    Encode(String),
}

fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> SpoolError + 'a {
    move |source| SpoolError::Io {
        op,
        path: path.to_path_buf(),
        source,
    }
}

/// The mission as kept in `mission.cbor`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedMission {
    pub format: u32,
    pub robot_id: String,
    /// Hardware time when saved (s); the simulator restarts its clock here.
    pub hw_t_s: f64,
    /// Where the robot stood (the simulator restarts it here).
    pub pose: Pose2,
    /// The mission was paused by a stop reason (not an operator), so it
    /// resumes by itself once the reason is gone.
    pub paused_by_stop: bool,
    pub telemetry_seq: u64,
    pub agent: MissionSnapshot,
}

struct Entry {
    first_seq: u64,
    last_seq: u64,
    payload: Vec<u8>,
    /// On disk for good (synced), so it may be published.
    durable: bool,
    /// Last time it was published.
    sent: Option<Instant>,
}

struct Segment {
    path: PathBuf,
    /// Highest sequence number in it, if any record.
    last_seq: Option<u64>,
}

/// The spool; see the module docs.
pub struct Spool {
    dir: Option<PathBuf>,
    /// Closed segments, oldest first, then the open one (last).
    segments: Vec<Segment>,
    file: Option<File>,
    file_len: u64,
    unacked: VecDeque<Entry>,
    acked: u64,
    next_seq: u64,
    dirty: bool,
    resent: u64,
}

impl Spool {
    /// A spool without a folder: the same re-sending, nothing survives a restart.
    pub fn memory() -> Self {
        Self {
            dir: None,
            segments: vec![],
            file: None,
            file_len: 0,
            unacked: VecDeque::new(),
            acked: 0,
            next_seq: 0,
            dirty: false,
            resent: 0,
        }
    }

    /// Opens (or creates) the spool in `dir` and reads back what it holds.
    pub fn open(dir: &Path) -> Result<Self, SpoolError> {
        std::fs::create_dir_all(dir).map_err(io("creating", dir))?;
        let acked_path = dir.join("acked");
        let acked = match std::fs::read_to_string(&acked_path) {
            Ok(t) => t.trim().parse::<u64>().map_err(|e| SpoolError::Corrupt {
                path: acked_path.clone(),
                reason: e.to_string(),
            })?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
            Err(e) => return Err(io("reading", &acked_path)(e)),
        };
        let mut names: Vec<(u64, PathBuf)> = std::fs::read_dir(dir)
            .map_err(io("listing", dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter_map(|p| {
                let name = p.file_name()?.to_str()?;
                let first = name.strip_prefix("samples-")?.strip_suffix(".log")?;
                Some((first.parse().ok()?, p))
            })
            .collect();
        names.sort();
        let mut spool = Self {
            dir: Some(dir.to_path_buf()),
            acked,
            next_seq: acked,
            ..Self::memory()
        };
        let count = names.len();
        for (i, (first_seq, path)) in names.into_iter().enumerate() {
            let (records, good_len) = read_segment(&path)?;
            let last = i + 1 == count;
            let len = std::fs::metadata(&path)
                .map_err(io("reading the size of", &path))?
                .len();
            if good_len < len {
                tracing::warn!(path = %path.display(), dropped = len - good_len, "dropping a torn record at the end of a spool segment");
                if last {
                    let f = OpenOptions::new()
                        .write(true)
                        .open(&path)
                        .map_err(io("opening", &path))?;
                    f.set_len(good_len).map_err(io("truncating", &path))?;
                    f.sync_all().map_err(io("syncing", &path))?;
                }
            }
            spool.next_seq = spool.next_seq.max(first_seq);
            let mut last_seq = None;
            for (first, last_s, payload) in records {
                last_seq = Some(last_s);
                spool.next_seq = spool.next_seq.max(last_s + 1);
                if last_s >= acked {
                    spool.unacked.push_back(Entry {
                        first_seq: first,
                        last_seq: last_s,
                        payload,
                        durable: true,
                        sent: None,
                    });
                }
            }
            spool.segments.push(Segment { path, last_seq });
            if last {
                spool.file_len = good_len;
            }
        }
        if let Some(seg) = spool.segments.last() {
            let f = OpenOptions::new()
                .append(true)
                .open(&seg.path)
                .map_err(io("opening", &seg.path))?;
            spool.file = Some(f);
        }
        Ok(spool)
    }

    /// The sequence number the next sample gets.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Every sample below this is acknowledged by the base station.
    pub fn acked(&self) -> u64 {
        self.acked
    }

    /// Batches not yet acknowledged.
    pub fn unacked_batches(&self) -> usize {
        self.unacked.len()
    }

    /// Appends a batch of samples `first_seq..=last_seq` (the encoded message
    /// as it is to be published). It is written at once but published only
    /// after the next [`Spool::sync`].
    pub fn append(
        &mut self,
        first_seq: u64,
        last_seq: u64,
        payload: Vec<u8>,
    ) -> Result<(), SpoolError> {
        if self.dir.is_some() {
            if self.file.is_none() || self.file_len >= SEGMENT_BYTES {
                self.roll(first_seq)?;
            }
            let mut rec = Vec::with_capacity(HEADER + payload.len());
            rec.extend_from_slice(MAGIC);
            rec.extend_from_slice(&(payload.len() as u32).to_le_bytes());
            rec.extend_from_slice(&first_seq.to_le_bytes());
            rec.extend_from_slice(&last_seq.to_le_bytes());
            rec.extend_from_slice(&crc32(&payload).to_le_bytes());
            rec.extend_from_slice(&payload);
            if let (Some(f), Some(seg)) = (self.file.as_mut(), self.segments.last_mut()) {
                f.write_all(&rec).map_err(io("appending to", &seg.path))?;
                seg.last_seq = Some(last_seq);
            }
            self.file_len += rec.len() as u64;
            self.dirty = true;
        }
        self.next_seq = self.next_seq.max(last_seq + 1);
        if self.dir.is_none() && self.unacked.len() >= MEMORY_BATCHES {
            // No folder to fall back on: the oldest go (a base that never acknowledges).
            self.unacked.pop_front();
        }
        self.unacked.push_back(Entry {
            first_seq,
            last_seq,
            payload,
            durable: self.dir.is_none(),
            sent: None,
        });
        Ok(())
    }

    /// Makes every appended batch durable (fdatasync), so it may be published.
    pub fn sync(&mut self) -> Result<(), SpoolError> {
        if self.dirty {
            if let (Some(f), Some(seg)) = (self.file.as_ref(), self.segments.last()) {
                f.sync_data().map_err(io("syncing", &seg.path))?;
            }
            self.dirty = false;
        }
        for e in self.unacked.iter_mut().rev() {
            if e.durable {
                break;
            }
            e.durable = true;
        }
        Ok(())
    }

    /// True when appended batches wait for a sync before they can be published.
    pub fn needs_sync(&self) -> bool {
        self.unacked.back().is_some_and(|e| !e.durable)
    }

    /// The payloads to publish now: durable batches never published, then
    /// (only when `resend` holds: the base station is reachable) at most
    /// `max_resend` unacknowledged ones last published more than
    /// `resend_after` ago, oldest first.
    pub fn take_due(
        &mut self,
        now: Instant,
        resend: bool,
        resend_after: Duration,
        max_resend: usize,
    ) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let mut resent = 0;
        for e in self.unacked.iter_mut() {
            if !e.durable {
                break;
            }
            let due = match e.sent {
                None => true,
                Some(t) => {
                    let stale = resend
                        && resent < max_resend
                        && now.saturating_duration_since(t) >= resend_after;
                    resent += usize::from(stale);
                    self.resent += u64::from(stale);
                    stale
                }
            };
            if due {
                e.sent = Some(now);
                out.push(e.payload.clone());
            }
        }
        out
    }

    /// Batches published again so far.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    /// Sequence numbers (first, last) of the oldest unacknowledged batch.
    pub fn oldest_unacked(&self) -> Option<(u64, u64)> {
        self.unacked.front().map(|e| (e.first_seq, e.last_seq))
    }

    /// The base station has every sample below `next_seq`.
    pub fn ack(&mut self, next_seq: u64) -> Result<(), SpoolError> {
        if next_seq <= self.acked {
            return Ok(());
        }
        self.acked = next_seq;
        while self.unacked.front().is_some_and(|e| e.last_seq < next_seq) {
            self.unacked.pop_front();
        }
        let Some(dir) = self.dir.clone() else {
            return Ok(());
        };
        let doomed: Vec<usize> = (0..self.segments.len().saturating_sub(1))
            .filter(|&i| self.segments[i].last_seq.is_none_or(|l| l < next_seq))
            .collect();
        write_atomic(
            &dir,
            "acked",
            next_seq.to_string().as_bytes(),
            !doomed.is_empty(),
        )?;
        for i in doomed.into_iter().rev() {
            let seg = self.segments.remove(i);
            std::fs::remove_file(&seg.path).map_err(io("removing", &seg.path))?;
        }
        Ok(())
    }

    /// The saved mission, if any (and of this format).
    pub fn load_mission(&self) -> Result<Option<SavedMission>, SpoolError> {
        match &self.dir {
            Some(dir) => read_mission(dir),
            None => Ok(None),
        }
    }

    /// Saves the mission (temp file, fsync, rename).
    pub fn save_mission(&self, m: &SavedMission) -> Result<(), SpoolError> {
        let Some(dir) = &self.dir else {
            return Ok(());
        };
        let mut bytes = Vec::with_capacity(64 * 1024);
        ciborium::into_writer(m, &mut bytes).map_err(|e| SpoolError::Encode(e.to_string()))?;
        write_atomic(dir, "mission.cbor", &bytes, true)
    }

    fn roll(&mut self, first_seq: u64) -> Result<(), SpoolError> {
        let Some(dir) = &self.dir else {
            return Ok(());
        };
        if let (Some(f), Some(seg)) = (self.file.take(), self.segments.last()) {
            f.sync_data().map_err(io("syncing", &seg.path))?;
        }
        let path = dir.join(format!("samples-{first_seq:020}.log"));
        let f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io("creating", &path))?;
        sync_dir(dir)?;
        self.segments.push(Segment {
            path,
            last_seq: None,
        });
        self.file = Some(f);
        self.file_len = 0;
        Ok(())
    }
}

/// The mission saved in a spool folder, if any: for a backend that needs to
/// know where it was (the simulator) before the agent starts.
pub fn read_mission(dir: &Path) -> Result<Option<SavedMission>, SpoolError> {
    let path = dir.join("mission.cbor");
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io("reading", &path)(e)),
    };
    let m: SavedMission =
        ciborium::from_reader(bytes.as_slice()).map_err(|e| SpoolError::Corrupt {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    if m.format != MISSION_FORMAT {
        return Err(SpoolError::Corrupt {
            path,
            reason: format!("mission format {} (expected {MISSION_FORMAT})", m.format),
        });
    }
    Ok(Some(m))
}

/// Reads a segment's good records and the length they span.
#[allow(clippy::type_complexity)]
fn read_segment(path: &Path) -> Result<(Vec<(u64, u64, Vec<u8>)>, u64), SpoolError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(io("reading", path))?;
    let mut out = Vec::new();
    let mut at = 0usize;
    let u32_at = |b: &[u8], i: usize| -> Option<u32> {
        Some(u32::from_le_bytes(b.get(i..i + 4)?.try_into().ok()?))
    };
    let u64_at = |b: &[u8], i: usize| -> Option<u64> {
        Some(u64::from_le_bytes(b.get(i..i + 8)?.try_into().ok()?))
    };
    while at < bytes.len() {
        let rec = (|| {
            if bytes.get(at..at + 4)? != MAGIC {
                return None;
            }
            let len = u32_at(&bytes, at + 4)? as usize;
            if len > MAX_RECORD {
                return None;
            }
            let first = u64_at(&bytes, at + 8)?;
            let last = u64_at(&bytes, at + 16)?;
            let crc = u32_at(&bytes, at + 24)?;
            let payload = bytes.get(at + HEADER..at + HEADER + len)?;
            (crc32(payload) == crc && first <= last).then(|| (first, last, payload.to_vec()))
        })();
        let Some((first, last, payload)) = rec else {
            break;
        };
        at += HEADER + payload.len();
        out.push((first, last, payload));
    }
    Ok((out, at as u64))
}

/// Writes `dir/name` through a temp file and a rename (fsynced if `durable`).
fn write_atomic(dir: &Path, name: &str, bytes: &[u8], durable: bool) -> Result<(), SpoolError> {
    let tmp = dir.join(format!("{name}.tmp"));
    let path = dir.join(name);
    let mut f = File::create(&tmp).map_err(io("creating", &tmp))?;
    f.write_all(bytes).map_err(io("writing", &tmp))?;
    if durable {
        f.sync_all().map_err(io("syncing", &tmp))?;
    }
    drop(f);
    std::fs::rename(&tmp, &path).map_err(io("renaming", &path))?;
    if durable {
        sync_dir(dir)?;
    }
    Ok(())
}

fn sync_dir(dir: &Path) -> Result<(), SpoolError> {
    #[cfg(unix)]
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io("syncing", dir))?;
    Ok(())
}

/// CRC-32 (IEEE 802.3, reflected), bit by bit: the spool's records are small.
fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(tag: &str) -> PathBuf {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let d =
            std::env::temp_dir().join(format!("demine-spool-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&d).expect("temp dir");
        d
    }

    #[test]
    fn crc_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn batches_survive_a_reopen_until_acknowledged() {
        let dir = temp("reopen");
        let now = Instant::now();
        {
            let mut s = Spool::open(&dir).expect("open");
            for i in 0..5u64 {
                s.append(i * 10, i * 10 + 9, vec![i as u8; 30])
                    .expect("append");
            }
            assert!(
                s.take_due(now, true, Duration::ZERO, 10).is_empty(),
                "not synced yet"
            );
            s.sync().expect("sync");
            assert_eq!(s.take_due(now, false, Duration::ZERO, 10).len(), 5);
            assert!(
                s.take_due(now, false, Duration::ZERO, 10).is_empty(),
                "sent once"
            );
            assert_eq!(
                s.take_due(now, true, Duration::ZERO, 2).len(),
                2,
                "re-sent, capped"
            );
            s.ack(20).expect("ack");
            assert_eq!(s.unacked_batches(), 3);
        }
        let mut s = Spool::open(&dir).expect("reopen");
        assert_eq!((s.acked(), s.next_seq(), s.unacked_batches()), (20, 50, 3));
        let due = s.take_due(now, false, Duration::ZERO, 0);
        assert_eq!(due, vec![vec![2u8; 30], vec![3u8; 30], vec![4u8; 30]]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_torn_record_is_dropped_and_appending_goes_on() {
        let dir = temp("torn");
        {
            let mut s = Spool::open(&dir).expect("open");
            s.append(0, 9, vec![1; 40]).expect("append");
            s.append(10, 19, vec![2; 40]).expect("append");
            s.sync().expect("sync");
        }
        let seg = dir.join(format!("samples-{:020}.log", 0));
        let len = std::fs::metadata(&seg).expect("segment").len();
        let f = OpenOptions::new().write(true).open(&seg).expect("open");
        f.set_len(len - 7).expect("tear the last record");
        drop(f);
        {
            let mut s = Spool::open(&dir).expect("reopen");
            assert_eq!((s.next_seq(), s.unacked_batches()), (10, 1));
            s.append(10, 14, vec![3; 8]).expect("append after the tear");
            s.sync().expect("sync");
        }
        let s = Spool::open(&dir).expect("reopen again");
        assert_eq!((s.next_seq(), s.unacked_batches()), (15, 2));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn acknowledged_segments_are_deleted() {
        let dir = temp("segments");
        let mut s = Spool::open(&dir).expect("open");
        let big = vec![7u8; 1024 * 1024];
        for i in 0..10u64 {
            s.append(i, i, big.clone()).expect("append");
        }
        s.sync().expect("sync");
        let count = || {
            std::fs::read_dir(&dir)
                .expect("list")
                .filter(|e| {
                    e.as_ref()
                        .is_ok_and(|e| e.file_name().to_string_lossy().starts_with("samples-"))
                })
                .count()
        };
        assert!(count() >= 2, "rolled into segments");
        s.ack(10).expect("ack all");
        assert_eq!(count(), 1, "only the open segment is left");
        drop(s);
        let s = Spool::open(&dir).expect("reopen");
        assert_eq!((s.next_seq(), s.unacked_batches()), (10, 0));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
