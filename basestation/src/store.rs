//! The durable store: SQLite in WAL mode, with schema migrations.
//!
//! Everything the team needs after the mission lives here: robots, decimated
//! tracks, every detector sample (exactly once, keyed by robot and sequence
//! number), alarms, targets, reconstructions, decisions and an audit log.
//! Writes are grouped in transactions; a transaction that committed survives a
//! SIGKILL, and SQLite's journal guarantees a half-written one leaves no trace.

use std::path::Path;

use demine_common::protocol::{Alarm, CommandAck, DetectorSample, Telemetry};
use rusqlite::{Connection, OptionalExtension, params};
use serde::Serialize;

/// Errors from the store; they carry what was being done.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("opening the store at {path}: {source}")]
    Open {
        path: String,
        source: rusqlite::Error,
    },
    #[error("store migration to version {version}: {source}")]
    Migrate {
        version: i64,
        source: rusqlite::Error,
    },
    #[error("store {op}: {source}")]
    Sql {
        op: &'static str,
        source: rusqlite::Error,
    },
    #[error("store schema version {0} is newer than this program understands")]
    TooNew(i64),
}

fn sql(op: &'static str) -> impl FnOnce(rusqlite::Error) -> StoreError {
    move |source| StoreError::Sql { op, source }
}

/// Ordered schema migrations; index + 1 is the `user_version` after applying.
const MIGRATIONS: &[&str] = &[
    // 1: the first schema.
    "CREATE TABLE robots (
        robot_id TEXT PRIMARY KEY,
        first_seen_ms INTEGER NOT NULL,
        last_seen_ms INTEGER NOT NULL,
        online INTEGER NOT NULL DEFAULT 0,
        last_telemetry TEXT
     );
     CREATE TABLE tracks (
        robot_id TEXT NOT NULL,
        t_s REAL NOT NULL,
        x_m REAL NOT NULL,
        y_m REAL NOT NULL,
        yaw_rad REAL NOT NULL,
        mode TEXT NOT NULL,
        head_height_m REAL NOT NULL
     );
     CREATE INDEX tracks_robot ON tracks (robot_id, t_s);
     CREATE TABLE samples (
        robot_id TEXT NOT NULL,
        seq INTEGER NOT NULL,
        t_s REAL NOT NULL,
        coil INTEGER NOT NULL,
        x_m REAL NOT NULL,
        y_m REAL NOT NULL,
        h_m REAL NOT NULL,
        ch0 INTEGER NOT NULL,
        ch1 INTEGER NOT NULL,
        ch2 INTEGER NOT NULL,
        PRIMARY KEY (robot_id, seq)
     ) WITHOUT ROWID;
     CREATE TABLE targets (
        target_id INTEGER PRIMARY KEY,
        x_m REAL NOT NULL,
        y_m REAL NOT NULL,
        state TEXT NOT NULL,
        created_ms INTEGER NOT NULL,
        class TEXT,
        decision TEXT
     );
     CREATE TABLE alarms (
        robot_id TEXT NOT NULL,
        alarm_id INTEGER NOT NULL,
        x_m REAL NOT NULL,
        y_m REAL NOT NULL,
        strength REAL NOT NULL,
        t_s REAL NOT NULL,
        target_id INTEGER NOT NULL REFERENCES targets(target_id),
        received_ms INTEGER NOT NULL,
        PRIMARY KEY (robot_id, alarm_id)
     );
     CREATE TABLE scans (
        robot_id TEXT NOT NULL,
        alarm_id INTEGER NOT NULL,
        target_id INTEGER NOT NULL,
        first_seq INTEGER NOT NULL,
        last_seq INTEGER NOT NULL,
        state TEXT NOT NULL,
        PRIMARY KEY (robot_id, alarm_id)
     );
     CREATE TABLE reconstructions (
        recon_id INTEGER PRIMARY KEY,
        target_id INTEGER NOT NULL REFERENCES targets(target_id),
        method TEXT NOT NULL,
        result_json TEXT NOT NULL,
        png BLOB,
        created_ms INTEGER NOT NULL
     );
     CREATE TABLE decisions (
        decision_id INTEGER PRIMARY KEY,
        target_id INTEGER NOT NULL REFERENCES targets(target_id),
        decision TEXT NOT NULL,
        decided_by TEXT NOT NULL,
        note TEXT NOT NULL,
        decided_ms INTEGER NOT NULL
     );
     CREATE TABLE commands (
        robot_id TEXT NOT NULL,
        cmd_id INTEGER NOT NULL,
        action_json TEXT NOT NULL,
        issued_by TEXT NOT NULL,
        issued_ms INTEGER NOT NULL,
        acked_ms INTEGER,
        accepted INTEGER,
        detail TEXT,
        PRIMARY KEY (robot_id, cmd_id)
     );
     CREATE TABLE audit (
        audit_id INTEGER PRIMARY KEY,
        at_ms INTEGER NOT NULL,
        who TEXT NOT NULL,
        action TEXT NOT NULL,
        detail TEXT NOT NULL
     );",
    // 2: the ground's elevation under each sample's coil, where the robot sent it.
    "ALTER TABLE samples ADD COLUMN ground_m REAL;",
    // 3: the robot's clock when it acknowledged a command: an "ignore" takes effect
    // then, which the mission report's wheel check needs in the robot's own time.
    "ALTER TABLE commands ADD COLUMN acked_t_s REAL;",
];

/// One SQLite connection with demine's schema.
pub struct Store {
    conn: Connection,
}

/// A robot as the store knows it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RobotRow {
    pub robot_id: String,
    pub first_seen_ms: i64,
    pub last_seen_ms: i64,
    pub online: bool,
    pub last_telemetry: Option<serde_json::Value>,
}

/// A target row.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TargetRow {
    pub target_id: i64,
    pub x_m: f64,
    pub y_m: f64,
    pub state: String,
    pub created_ms: i64,
    pub class: Option<String>,
    pub decision: Option<String>,
}

/// A decision with its author.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DecisionRow {
    pub target_id: i64,
    pub decision: String,
    pub decided_by: String,
    pub note: String,
    pub decided_ms: i64,
}

/// An audit entry.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AuditRow {
    pub at_ms: i64,
    pub who: String,
    pub action: String,
    pub detail: String,
}

/// A stored track point (the base station keeps about one a second).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TrackRow {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub mode: String,
    pub head_height_m: f64,
}

/// A decision command a robot accepted.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AcceptedDecision {
    pub robot_id: String,
    pub alarm_id: u64,
    pub decision: String,
    /// The robot's clock at its acknowledgement (s).
    pub acked_t_s: Option<f64>,
}

/// An alarm row.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AlarmRow {
    pub robot_id: String,
    pub alarm_id: i64,
    pub x_m: f64,
    pub y_m: f64,
    pub strength: f64,
    pub t_s: f64,
    pub target_id: i64,
}

impl Store {
    /// Opens (creating if needed) the store file and migrates it.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let conn = Connection::open(path).map_err(|source| StoreError::Open {
            path: path.display().to_string(),
            source,
        })?;
        Self::init(conn)
    }

    /// Opens an existing store to read only, as it is: no migration, so a report run
    /// against a live or older base station's store changes nothing in it.
    pub fn open_read_only(path: &Path) -> Result<Self, StoreError> {
        let conn = Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .map_err(|source| StoreError::Open {
                path: path.display().to_string(),
                source,
            })?;
        conn.busy_timeout(std::time::Duration::from_secs(5))
            .map_err(sql("setting busy timeout"))?;
        let store = Self { conn };
        let version = store.schema_version()?;
        if version > MIGRATIONS.len() as i64 {
            return Err(StoreError::TooNew(version));
        }
        Ok(store)
    }

    /// An in-memory store, for tests.
    pub fn open_in_memory() -> Result<Self, StoreError> {
        let conn = Connection::open_in_memory().map_err(|source| StoreError::Open {
            path: ":memory:".into(),
            source,
        })?;
        Self::init(conn)
    }

    fn init(conn: Connection) -> Result<Self, StoreError> {
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(sql("enabling WAL"))?;
        // NORMAL in WAL mode: a committed transaction survives a process kill;
        // only a power cut can lose the last few, never corrupt the file.
        conn.pragma_update(None, "synchronous", "NORMAL")
            .map_err(sql("setting synchronous"))?;
        conn.pragma_update(None, "foreign_keys", "ON")
            .map_err(sql("enabling foreign keys"))?;
        conn.busy_timeout(std::time::Duration::from_secs(5))
            .map_err(sql("setting busy timeout"))?;
        let mut store = Self { conn };
        store.migrate()?;
        Ok(store)
    }

    fn migrate(&mut self) -> Result<(), StoreError> {
        let current: i64 = self
            .conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(sql("reading schema version"))?;
        let latest = MIGRATIONS.len() as i64;
        if current > latest {
            return Err(StoreError::TooNew(current));
        }
        for (i, step) in MIGRATIONS.iter().enumerate().skip(current as usize) {
            let version = i as i64 + 1;
            let tx = self
                .conn
                .transaction()
                .map_err(|source| StoreError::Migrate { version, source })?;
            tx.execute_batch(step)
                .map_err(|source| StoreError::Migrate { version, source })?;
            tx.pragma_update(None, "user_version", version)
                .map_err(|source| StoreError::Migrate { version, source })?;
            tx.commit()
                .map_err(|source| StoreError::Migrate { version, source })?;
        }
        Ok(())
    }

    /// Schema version after migrations.
    pub fn schema_version(&self) -> Result<i64, StoreError> {
        self.conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(sql("reading schema version"))
    }

    /// Inserts detector samples; a sample already stored (same robot and
    /// sequence number) is skipped. Returns how many were new.
    pub fn insert_samples(
        &mut self,
        robot_id: &str,
        samples: &[DetectorSample],
    ) -> Result<usize, StoreError> {
        let tx = self
            .conn
            .transaction()
            .map_err(sql("beginning sample insert"))?;
        let mut added = 0;
        {
            let mut stmt = tx
                .prepare_cached(
                    "INSERT OR IGNORE INTO samples (robot_id, seq, t_s, coil, x_m, y_m, h_m, ch0, ch1, ch2, ground_m)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
                )
                .map_err(sql("preparing sample insert"))?;
            for s in samples {
                added += stmt
                    .execute(params![
                        robot_id,
                        s.seq as i64,
                        s.t_s,
                        s.coil,
                        s.x_m,
                        s.y_m,
                        s.h_m,
                        s.ch[0],
                        s.ch[1],
                        s.ch[2],
                        s.ground_m
                    ])
                    .map_err(sql("inserting a sample"))?;
            }
        }
        tx.commit().map_err(sql("committing samples"))?;
        Ok(added)
    }

    /// Samples of one robot in a sequence range (inclusive), in order.
    pub fn samples_in_range(
        &self,
        robot_id: &str,
        first: u64,
        last: u64,
    ) -> Result<Vec<DetectorSample>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT seq, t_s, coil, x_m, y_m, h_m, ch0, ch1, ch2, ground_m FROM samples
                 WHERE robot_id = ?1 AND seq BETWEEN ?2 AND ?3 ORDER BY seq",
            )
            .map_err(sql("preparing sample query"))?;
        let rows = stmt
            .query_map(params![robot_id, first as i64, last as i64], |r| {
                sample_row(r, 0)
            })
            .map_err(sql("querying samples"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql("reading samples"))
    }

    /// Number of stored samples per robot and the highest contiguous sequence.
    pub fn sample_count(&self, robot_id: &str) -> Result<u64, StoreError> {
        self.conn
            .query_row(
                "SELECT COUNT(*) FROM samples WHERE robot_id = ?1",
                [robot_id],
                |r| r.get::<_, i64>(0),
            )
            .map(|n| n as u64)
            .map_err(sql("counting samples"))
    }

    /// One past the end of the contiguous run of a robot's stored sequence
    /// numbers that starts at `from` (`from` itself when `from` is missing):
    /// with `from` a known watermark, the new watermark. Reads only the rows
    /// from `from` up to the first gap.
    pub fn contiguous_from(&self, robot_id: &str, from: u64) -> Result<u64, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT seq FROM samples WHERE robot_id = ?1 AND seq >= ?2 ORDER BY seq",
            )
            .map_err(sql("preparing the watermark query"))?;
        let mut rows = stmt
            .query(params![robot_id, from as i64])
            .map_err(sql("querying the watermark"))?;
        let mut next = from;
        while let Some(row) = rows.next().map_err(sql("reading the watermark"))? {
            let seq = row.get::<_, i64>(0).map_err(sql("reading a seq"))? as u64;
            if seq != next {
                break;
            }
            next += 1;
        }
        Ok(next)
    }

    /// Highest stored sequence number of a robot, if any.
    pub fn max_seq(&self, robot_id: &str) -> Result<Option<u64>, StoreError> {
        self.conn
            .query_row(
                "SELECT MAX(seq) FROM samples WHERE robot_id = ?1",
                [robot_id],
                |r| r.get::<_, Option<i64>>(0),
            )
            .map(|n| n.map(|v| v as u64))
            .map_err(sql("reading max seq"))
    }

    /// Records that a robot was seen (telemetry or liveliness).
    pub fn touch_robot(
        &mut self,
        robot_id: &str,
        now_ms: i64,
        online: bool,
        telemetry: Option<&Telemetry>,
    ) -> Result<(), StoreError> {
        let json = telemetry.map(telemetry_json);
        self.conn
            .execute(
                "INSERT INTO robots (robot_id, first_seen_ms, last_seen_ms, online, last_telemetry)
                 VALUES (?1, ?2, ?2, ?3, ?4)
                 ON CONFLICT(robot_id) DO UPDATE SET last_seen_ms = ?2, online = ?3,
                    last_telemetry = COALESCE(?4, last_telemetry)",
                params![robot_id, now_ms, online, json],
            )
            .map_err(sql("updating a robot"))?;
        Ok(())
    }

    /// Appends a point to a robot's (already decimated) track.
    pub fn add_track_point(&mut self, t: &Telemetry) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO tracks (robot_id, t_s, x_m, y_m, yaw_rad, mode, head_height_m) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![t.robot_id, t.t_s, t.pose.x_m, t.pose.y_m, t.pose.yaw_rad, t.mode.as_str(), t.head_height_m],
            )
            .map_err(sql("adding a track point"))?;
        Ok(())
    }

    /// A robot's track as (x, y) points.
    pub fn track(&self, robot_id: &str, max_points: usize) -> Result<Vec<[f64; 2]>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT x_m, y_m FROM tracks WHERE robot_id = ?1 ORDER BY t_s")
            .map_err(sql("preparing track query"))?;
        let pts: Vec<[f64; 2]> = stmt
            .query_map([robot_id], |r| Ok([r.get(0)?, r.get(1)?]))
            .map_err(sql("querying track"))?
            .collect::<Result<_, _>>()
            .map_err(sql("reading track"))?;
        let step = pts.len().div_ceil(max_points.max(1)).max(1);
        Ok(pts.into_iter().step_by(step).collect())
    }

    pub fn set_robot_online(
        &mut self,
        robot_id: &str,
        now_ms: i64,
        online: bool,
    ) -> Result<(), StoreError> {
        self.touch_robot(robot_id, now_ms, online, None)
    }

    pub fn robots(&self) -> Result<Vec<RobotRow>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT robot_id, first_seen_ms, last_seen_ms, online, last_telemetry FROM robots ORDER BY robot_id")
            .map_err(sql("preparing robots query"))?;
        let rows = stmt
            .query_map([], |r| {
                let tele: Option<String> = r.get(4)?;
                Ok(RobotRow {
                    robot_id: r.get(0)?,
                    first_seen_ms: r.get(1)?,
                    last_seen_ms: r.get(2)?,
                    online: r.get(3)?,
                    last_telemetry: tele.and_then(|s| serde_json::from_str(&s).ok()),
                })
            })
            .map_err(sql("querying robots"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql("reading robots"))
    }

    /// Creates a target at a position.
    pub fn create_target(&mut self, x_m: f64, y_m: f64, now_ms: i64) -> Result<i64, StoreError> {
        self.conn
            .execute(
                "INSERT INTO targets (x_m, y_m, state, created_ms) VALUES (?1, ?2, 'new', ?3)",
                params![x_m, y_m, now_ms],
            )
            .map_err(sql("creating a target"))?;
        Ok(self.conn.last_insert_rowid())
    }

    /// Stores an alarm attached to a target; a repeated alarm is ignored.
    /// Returns false when the alarm was already stored.
    pub fn insert_alarm(
        &mut self,
        a: &Alarm,
        target_id: i64,
        now_ms: i64,
    ) -> Result<bool, StoreError> {
        let n = self
            .conn
            .execute(
                "INSERT OR IGNORE INTO alarms (robot_id, alarm_id, x_m, y_m, strength, t_s, target_id, received_ms)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![a.robot_id, a.alarm_id as i64, a.x_m, a.y_m, a.strength, a.t_s, target_id, now_ms],
            )
            .map_err(sql("inserting an alarm"))?;
        Ok(n == 1)
    }

    /// The target an alarm was merged into, if it is known.
    pub fn alarm_target(&self, robot_id: &str, alarm_id: u64) -> Result<Option<i64>, StoreError> {
        self.conn
            .query_row(
                "SELECT target_id FROM alarms WHERE robot_id = ?1 AND alarm_id = ?2",
                params![robot_id, alarm_id as i64],
                |r| r.get(0),
            )
            .optional()
            .map_err(sql("finding an alarm's target"))
    }

    pub fn alarms_of_target(&self, target_id: i64) -> Result<Vec<AlarmRow>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT robot_id, alarm_id, x_m, y_m, strength, t_s, target_id FROM alarms WHERE target_id = ?1 ORDER BY t_s",
            )
            .map_err(sql("preparing alarm query"))?;
        let rows = stmt
            .query_map([target_id], alarm_row)
            .map_err(sql("querying alarms"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql("reading alarms"))
    }

    pub fn set_target_state(&mut self, target_id: i64, state: &str) -> Result<(), StoreError> {
        self.conn
            .execute(
                "UPDATE targets SET state = ?2 WHERE target_id = ?1",
                params![target_id, state],
            )
            .map_err(sql("updating target state"))?;
        Ok(())
    }

    pub fn targets(&self) -> Result<Vec<TargetRow>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT target_id, x_m, y_m, state, created_ms, class, decision FROM targets ORDER BY target_id")
            .map_err(sql("preparing targets query"))?;
        let rows = stmt
            .query_map([], target_row)
            .map_err(sql("querying targets"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql("reading targets"))
    }

    pub fn target(&self, target_id: i64) -> Result<Option<TargetRow>, StoreError> {
        self.conn
            .query_row(
                "SELECT target_id, x_m, y_m, state, created_ms, class, decision FROM targets WHERE target_id = ?1",
                [target_id],
                target_row,
            )
            .optional()
            .map_err(sql("reading a target"))
    }

    /// Records the shape-scan window of an alarm.
    pub fn upsert_scan(
        &mut self,
        robot_id: &str,
        alarm_id: u64,
        target_id: i64,
        first: u64,
        last: u64,
        state: &str,
    ) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO scans (robot_id, alarm_id, target_id, first_seq, last_seq, state) VALUES (?1, ?2, ?3, ?4, ?5, ?6)
                 ON CONFLICT(robot_id, alarm_id) DO UPDATE SET first_seq = ?4, last_seq = ?5, state = ?6",
                params![robot_id, alarm_id as i64, target_id, first as i64, last as i64, state],
            )
            .map_err(sql("recording a scan"))?;
        Ok(())
    }

    /// Scans of a target as (robot id, first seq, last seq).
    pub fn scans_of_target(&self, target_id: i64) -> Result<Vec<(String, u64, u64)>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT robot_id, first_seq, last_seq FROM scans WHERE target_id = ?1")
            .map_err(sql("preparing scan query"))?;
        let rows = stmt
            .query_map([target_id], |r| {
                Ok((
                    r.get(0)?,
                    r.get::<_, i64>(1)? as u64,
                    r.get::<_, i64>(2)? as u64,
                ))
            })
            .map_err(sql("querying scans"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql("reading scans"))
    }

    /// Stores a reconstruction and moves the target to `reconstructed`.
    pub fn insert_reconstruction(
        &mut self,
        target_id: i64,
        method: &str,
        result: &serde_json::Value,
        class: &str,
        png: &[u8],
        now_ms: i64,
    ) -> Result<i64, StoreError> {
        let tx = self
            .conn
            .transaction()
            .map_err(sql("beginning reconstruction insert"))?;
        tx.execute(
            "INSERT INTO reconstructions (target_id, method, result_json, png, created_ms) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![target_id, method, result.to_string(), png, now_ms],
        )
        .map_err(sql("inserting a reconstruction"))?;
        let id = tx.last_insert_rowid();
        tx.execute(
            "UPDATE targets SET class = ?2, state = CASE WHEN state IN ('decided', 'cleared') THEN state ELSE 'reconstructed' END WHERE target_id = ?1",
            params![target_id, class],
        )
        .map_err(sql("updating target class"))?;
        tx.commit().map_err(sql("committing a reconstruction"))?;
        Ok(id)
    }

    /// The latest reconstruction of a target: (result JSON, PNG).
    pub fn latest_reconstruction(
        &self,
        target_id: i64,
    ) -> Result<Option<(serde_json::Value, Vec<u8>)>, StoreError> {
        let row: Option<(String, Option<Vec<u8>>)> = self
            .conn
            .query_row(
                "SELECT result_json, png FROM reconstructions WHERE target_id = ?1 ORDER BY recon_id DESC LIMIT 1",
                [target_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(sql("reading a reconstruction"))?;
        Ok(row.map(|(j, png)| {
            (
                serde_json::from_str(&j).unwrap_or(serde_json::Value::Null),
                png.unwrap_or_default(),
            )
        }))
    }

    /// Records a decision, its audit entry and the target's new state, atomically.
    pub fn insert_decision(
        &mut self,
        target_id: i64,
        decision: &str,
        who: &str,
        note: &str,
        now_ms: i64,
    ) -> Result<(), StoreError> {
        let tx = self.conn.transaction().map_err(sql("beginning decision"))?;
        tx.execute(
            "INSERT INTO decisions (target_id, decision, decided_by, note, decided_ms) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![target_id, decision, who, note, now_ms],
        )
        .map_err(sql("inserting a decision"))?;
        tx.execute(
            "UPDATE targets SET decision = ?2, state = 'decided' WHERE target_id = ?1",
            params![target_id, decision],
        )
        .map_err(sql("updating a decided target"))?;
        tx.execute(
            "INSERT INTO audit (at_ms, who, action, detail) VALUES (?1, ?2, 'decision', ?3)",
            params![
                now_ms,
                who,
                format!("target {target_id}: {decision}; note: {note}")
            ],
        )
        .map_err(sql("auditing a decision"))?;
        tx.commit().map_err(sql("committing a decision"))?;
        Ok(())
    }

    pub fn decisions(&self, target_id: i64) -> Result<Vec<DecisionRow>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT target_id, decision, decided_by, note, decided_ms FROM decisions WHERE target_id = ?1 ORDER BY decision_id",
            )
            .map_err(sql("preparing decision query"))?;
        let rows = stmt
            .query_map([target_id], |r| {
                Ok(DecisionRow {
                    target_id: r.get(0)?,
                    decision: r.get(1)?,
                    decided_by: r.get(2)?,
                    note: r.get(3)?,
                    decided_ms: r.get(4)?,
                })
            })
            .map_err(sql("querying decisions"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql("reading decisions"))
    }

    pub fn audit(
        &mut self,
        who: &str,
        action: &str,
        detail: &str,
        now_ms: i64,
    ) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO audit (at_ms, who, action, detail) VALUES (?1, ?2, ?3, ?4)",
                params![now_ms, who, action, detail],
            )
            .map_err(sql("writing audit"))?;
        Ok(())
    }

    pub fn audit_log(&self, limit: usize) -> Result<Vec<AuditRow>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT at_ms, who, action, detail FROM audit ORDER BY audit_id DESC LIMIT ?1",
            )
            .map_err(sql("preparing audit query"))?;
        let rows = stmt
            .query_map([limit as i64], |r| {
                Ok(AuditRow {
                    at_ms: r.get(0)?,
                    who: r.get(1)?,
                    action: r.get(2)?,
                    detail: r.get(3)?,
                })
            })
            .map_err(sql("querying audit"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql("reading audit"))
    }

    /// Records a command sent to a robot.
    pub fn insert_command(
        &mut self,
        robot_id: &str,
        cmd_id: u64,
        action_json: &str,
        who: &str,
        now_ms: i64,
    ) -> Result<(), StoreError> {
        let tx = self.conn.transaction().map_err(sql("beginning command"))?;
        tx.execute(
            "INSERT INTO commands (robot_id, cmd_id, action_json, issued_by, issued_ms) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![robot_id, cmd_id as i64, action_json, who, now_ms],
        )
        .map_err(sql("inserting a command"))?;
        tx.execute(
            "INSERT INTO audit (at_ms, who, action, detail) VALUES (?1, ?2, 'command', ?3)",
            params![
                now_ms,
                who,
                format!("robot {robot_id} cmd {cmd_id}: {action_json}")
            ],
        )
        .map_err(sql("auditing a command"))?;
        tx.commit().map_err(sql("committing a command"))?;
        Ok(())
    }

    /// Records a robot's acknowledgement of a command.
    pub fn ack_command(&mut self, ack: &CommandAck, now_ms: i64) -> Result<(), StoreError> {
        self.conn
            .execute(
                "UPDATE commands SET acked_ms = ?3, accepted = ?4, detail = ?5, acked_t_s = ?6 WHERE robot_id = ?1 AND cmd_id = ?2",
                params![ack.robot_id, ack.cmd_id as i64, now_ms, ack.accepted, ack.detail, ack.t_s.is_finite().then_some(ack.t_s)],
            )
            .map_err(sql("recording an acknowledgement"))?;
        Ok(())
    }

    /// Whether a robot acknowledged a command: None = no ack yet.
    pub fn command_ack(&self, robot_id: &str, cmd_id: u64) -> Result<Option<bool>, StoreError> {
        self.conn
            .query_row(
                "SELECT accepted FROM commands WHERE robot_id = ?1 AND cmd_id = ?2",
                params![robot_id, cmd_id as i64],
                |r| r.get::<_, Option<bool>>(0),
            )
            .optional()
            .map(|o| o.flatten())
            .map_err(sql("reading an acknowledgement"))
    }

    /// The field polygon of the last mission sent to a robot.
    pub fn latest_mission_field(
        &self,
        robot_id: &str,
    ) -> Result<Option<Vec<[f64; 2]>>, StoreError> {
        let json: Option<String> = self
            .conn
            .query_row(
                "SELECT action_json FROM commands WHERE robot_id = ?1 AND action_json LIKE '%\"start_mission\"%'
                 ORDER BY cmd_id DESC LIMIT 1",
                [robot_id],
                |r| r.get(0),
            )
            .optional()
            .map_err(sql("reading the last mission"))?;
        Ok(json
            .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok())
            .and_then(|v| serde_json::from_value(v.get("field")?.clone()).ok()))
    }

    /// Every track point of a robot, in time order.
    pub fn track_rows(&self, robot_id: &str) -> Result<Vec<TrackRow>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT t_s, x_m, y_m, yaw_rad, mode, head_height_m FROM tracks WHERE robot_id = ?1 ORDER BY t_s",
            )
            .map_err(sql("preparing track query"))?;
        let rows = stmt
            .query_map([robot_id], |r| {
                Ok(TrackRow {
                    t_s: r.get(0)?,
                    x_m: r.get(1)?,
                    y_m: r.get(2)?,
                    yaw_rad: r.get(3)?,
                    mode: r.get(4)?,
                    head_height_m: r.get(5)?,
                })
            })
            .map_err(sql("querying track"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql("reading track"))
    }

    /// Every alarm, in the order robots raised them.
    pub fn alarms(&self) -> Result<Vec<AlarmRow>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT robot_id, alarm_id, x_m, y_m, strength, t_s, target_id FROM alarms ORDER BY robot_id, t_s",
            )
            .map_err(sql("preparing alarm query"))?;
        let rows = stmt
            .query_map([], alarm_row)
            .map_err(sql("querying alarms"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql("reading alarms"))
    }

    /// Decisions a robot accepted: (robot, alarm, decision, the robot's clock when
    /// it acknowledged; None in stores from before that was kept).
    pub fn accepted_decisions(&self) -> Result<Vec<AcceptedDecision>, StoreError> {
        // Stores from before migration 3, read as they are, did not keep the time.
        let acked_t_s = if self.schema_version()? >= 3 {
            "acked_t_s"
        } else {
            "NULL"
        };
        let mut stmt = self
            .conn
            .prepare(&format!(
                "SELECT robot_id, action_json, {acked_t_s} FROM commands
                 WHERE accepted = 1 AND action_json LIKE '%\"decision\"%' ORDER BY robot_id, cmd_id"
            ))
            .map_err(sql("preparing decision query"))?;
        let rows = stmt
            .query_map([], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, Option<f64>>(2)?,
                ))
            })
            .map_err(sql("querying decisions"))?;
        let mut out = Vec::new();
        for row in rows {
            let (robot_id, json, acked_t_s) = row.map_err(sql("reading decisions"))?;
            let Ok(v) = serde_json::from_str::<serde_json::Value>(&json) else {
                continue;
            };
            let (Some(alarm_id), Some(decision)) = (
                v.get("alarm_id").and_then(serde_json::Value::as_u64),
                v.get("decision").and_then(serde_json::Value::as_str),
            ) else {
                continue;
            };
            if v.get("action").and_then(serde_json::Value::as_str) != Some("decision") {
                continue;
            }
            out.push(AcceptedDecision {
                robot_id,
                alarm_id,
                decision: decision.to_string(),
                acked_t_s,
            });
        }
        Ok(out)
    }

    /// Calls `f(robot_id, sample)` for every stored sample, robot by robot in
    /// sequence order, without holding them all in memory.
    pub fn for_each_sample(
        &self,
        mut f: impl FnMut(&str, &DetectorSample),
    ) -> Result<(), StoreError> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT robot_id, seq, t_s, coil, x_m, y_m, h_m, ch0, ch1, ch2, ground_m FROM samples ORDER BY robot_id, seq",
            )
            .map_err(sql("preparing sample scan"))?;
        let mut rows = stmt.query([]).map_err(sql("scanning samples"))?;
        while let Some(r) = rows.next().map_err(sql("reading a sample"))? {
            let robot: String = r.get(0).map_err(sql("reading a sample"))?;
            let s = sample_row(r, 1).map_err(sql("reading a sample"))?;
            f(&robot, &s);
        }
        Ok(())
    }

    /// Highest command id ever issued, so ids stay unique across restarts.
    pub fn max_cmd_id(&self) -> Result<u64, StoreError> {
        self.conn
            .query_row("SELECT COALESCE(MAX(cmd_id), 0) FROM commands", [], |r| {
                r.get::<_, i64>(0)
            })
            .map(|v| v as u64)
            .map_err(sql("reading max command id"))
    }
}

fn alarm_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<AlarmRow> {
    Ok(AlarmRow {
        robot_id: r.get(0)?,
        alarm_id: r.get(1)?,
        x_m: r.get(2)?,
        y_m: r.get(3)?,
        strength: r.get(4)?,
        t_s: r.get(5)?,
        target_id: r.get(6)?,
    })
}

/// A sample from the columns `seq, t_s, coil, x_m, y_m, h_m, ch0, ch1, ch2, ground_m`
/// starting at column `at`.
fn sample_row(r: &rusqlite::Row<'_>, at: usize) -> rusqlite::Result<DetectorSample> {
    Ok(DetectorSample {
        seq: r.get::<_, i64>(at)? as u64,
        t_s: r.get(at + 1)?,
        coil: r.get(at + 2)?,
        x_m: r.get(at + 3)?,
        y_m: r.get(at + 4)?,
        h_m: r.get(at + 5)?,
        ch: [r.get(at + 6)?, r.get(at + 7)?, r.get(at + 8)?],
        ground_m: r.get(at + 9)?,
    })
}

fn target_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<TargetRow> {
    Ok(TargetRow {
        target_id: r.get(0)?,
        x_m: r.get(1)?,
        y_m: r.get(2)?,
        state: r.get(3)?,
        created_ms: r.get(4)?,
        class: r.get(5)?,
        decision: r.get(6)?,
    })
}

/// Telemetry as the JSON the API and dashboard show.
pub fn telemetry_json(t: &Telemetry) -> String {
    serde_json::json!({
        "t_s": t.t_s,
        "x_m": t.pose.x_m,
        "y_m": t.pose.y_m,
        "yaw_rad": t.pose.yaw_rad,
        "lat_deg": t.lat_deg,
        "lon_deg": t.lon_deg,
        "speed_mps": t.speed_mps,
        "mode": t.mode.as_str(),
        "progress": t.mission.progress,
        "coverage_fraction": t.mission.coverage_fraction,
        "area_covered_m2": t.mission.area_covered_m2,
        "mission_id": t.mission.mission_id,
        "head_height_m": t.head_height_m,
        "head_contacts": t.head_contacts,
        "alarms_raised": t.alarms_raised,
        "stop_reason": t.stop_reason,
    })
    .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(seq: u64) -> DetectorSample {
        DetectorSample {
            t_s: seq as f64 / 30.0,
            seq,
            coil: (seq % 3) as u8,
            x_m: 1.0,
            y_m: 2.0,
            h_m: 0.1,
            ch: [1, 2, 3],
            ground_m: None,
        }
    }

    #[test]
    fn samples_are_stored_exactly_once() {
        let mut s = Store::open_in_memory().expect("store");
        let batch: Vec<_> = (0..10).map(sample).collect();
        assert_eq!(s.insert_samples("r1", &batch).expect("insert"), 10);
        assert_eq!(
            s.insert_samples("r1", &batch[5..]).expect("insert again"),
            0
        );
        assert_eq!(s.insert_samples("r2", &batch[..3]).expect("other robot"), 3);
        assert_eq!(s.sample_count("r1").expect("count"), 10);
        assert_eq!(s.samples_in_range("r1", 2, 4).expect("range").len(), 3);
        assert_eq!(s.max_seq("r1").expect("max"), Some(9));
    }

    #[test]
    fn a_samples_ground_comes_back_as_sent() {
        let mut s = Store::open_in_memory().expect("store");
        let with = DetectorSample {
            ground_m: Some(-0.031),
            ..sample(0)
        };
        s.insert_samples("r1", &[with, sample(1)]).expect("insert");
        let back = s.samples_in_range("r1", 0, 1).expect("range");
        assert_eq!(back[0].ground_m, Some(-0.031));
        assert_eq!(back[1].ground_m, None);
    }

    #[test]
    fn the_watermark_stops_at_the_first_gap() {
        let mut s = Store::open_in_memory().expect("store");
        let batch: Vec<_> = (0..5).chain(7..9).map(sample).collect();
        s.insert_samples("r1", &batch).expect("insert");
        for (from, want) in [(0, 5), (3, 5), (5, 5), (7, 9), (20, 20)] {
            assert_eq!(s.contiguous_from("r1", from).expect("watermark"), want);
        }
        assert_eq!(s.contiguous_from("r2", 0).expect("no samples"), 0);
    }

    #[test]
    fn decisions_are_audited_atomically() {
        let mut s = Store::open_in_memory().expect("store");
        let t = s.create_target(1.0, 2.0, 0).expect("target");
        s.insert_decision(t, "avoid", "operator", "looks like a PMA-2", 5)
            .expect("decide");
        let row = s.target(t).expect("read").expect("exists");
        assert_eq!(
            (row.state.as_str(), row.decision.as_deref()),
            ("decided", Some("avoid"))
        );
        assert_eq!(s.decisions(t).expect("decisions")[0].decided_by, "operator");
        assert_eq!(s.audit_log(10).expect("audit")[0].action, "decision");
    }

    #[test]
    fn the_last_mission_field_is_kept() {
        let mut s = Store::open_in_memory().expect("store");
        assert_eq!(s.latest_mission_field("r1").expect("none yet"), None);
        let field =
            r#"{"action":"start_mission","mission_id":1,"field":[[0.0,0.0],[2.0,0.0],[2.0,1.0]]}"#;
        s.insert_command("r1", 1, field, "op", 1).expect("mission");
        s.insert_command("r1", 2, r#"{"action":"pause"}"#, "op", 2)
            .expect("pause");
        assert_eq!(
            s.latest_mission_field("r1").expect("read"),
            Some(vec![[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]])
        );
        assert_eq!(s.max_cmd_id().expect("max"), 2);
    }

    #[test]
    fn an_accepted_decision_keeps_the_robots_clock_and_a_refused_one_is_left_out() {
        let mut s = Store::open_in_memory().expect("store");
        let decide = |id: u64, d: &str| {
            format!(r#"{{"action":"decision","alarm_id":{id},"decision":"{d}"}}"#)
        };
        s.insert_command("r1", 1, &decide(4, "ignore"), "op", 1)
            .expect("cmd");
        s.insert_command("r1", 2, &decide(5, "avoid"), "op", 2)
            .expect("cmd");
        s.insert_command("r1", 3, r#"{"action":"pause"}"#, "op", 3)
            .expect("cmd");
        let ack = |cmd_id: u64, accepted: bool, t_s: f64| CommandAck {
            robot_id: "r1".into(),
            cmd_id,
            accepted,
            detail: String::new(),
            t_s,
        };
        s.ack_command(&ack(1, true, 812.5), 10).expect("ack");
        s.ack_command(&ack(2, false, 813.0), 11).expect("ack");
        s.ack_command(&ack(3, true, 814.0), 12).expect("ack");
        assert_eq!(
            s.accepted_decisions().expect("decisions"),
            vec![AcceptedDecision {
                robot_id: "r1".into(),
                alarm_id: 4,
                decision: "ignore".into(),
                acked_t_s: Some(812.5),
            }]
        );
    }

    #[test]
    fn a_store_from_before_the_ack_clock_reads_as_it_is() {
        let dir = std::env::temp_dir().join(format!("demine-store-v2-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("base.sqlite");
        {
            let mut s = Store::open(&path).expect("open");
            let cmd = r#"{"action":"decision","alarm_id":2,"decision":"ignore"}"#;
            s.insert_command("r1", 1, cmd, "op", 1).expect("cmd");
            s.conn
                .execute_batch(
                    "UPDATE commands SET accepted = 1; ALTER TABLE commands DROP COLUMN acked_t_s; PRAGMA user_version = 2;",
                )
                .expect("back to version 2");
        }
        let s = Store::open_read_only(&path).expect("read only");
        assert_eq!(s.schema_version().expect("version"), 2);
        let d = s.accepted_decisions().expect("decisions");
        assert_eq!((d.len(), d[0].acked_t_s), (1, None));
        drop(s);
        // Opened to write, it is migrated.
        let s = Store::open(&path).expect("open");
        assert_eq!(
            s.schema_version().expect("version"),
            MIGRATIONS.len() as i64
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn reopening_keeps_data_and_schema() {
        let dir = std::env::temp_dir().join(format!("demine-store-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("base.sqlite");
        {
            let mut s = Store::open(&path).expect("open");
            s.insert_samples("r1", &[sample(0), sample(1)])
                .expect("insert");
        }
        let s = Store::open(&path).expect("reopen");
        assert_eq!(
            s.schema_version().expect("version"),
            MIGRATIONS.len() as i64
        );
        assert_eq!(s.sample_count("r1").expect("count"), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
