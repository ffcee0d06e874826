//! The wire protocol: every message robots and base stations exchange.
//!
//! All payloads are CBOR (RFC 8949), self-describing so that any language with a
//! CBOR decoder can read them. Every payload is a map
//! `{"v": PROTOCOL_VERSION, "type": "<kind>", "body": {...}}`; [`encode`] and
//! [`decode`] are the only entry points. Changing a field is a protocol change:
//! bump [`PROTOCOL_VERSION`] and update the golden vectors in the tests.
//!
//! ```
//! use demine_common::protocol::{decode, encode, Alarm, Message};
//! let msg = Message::Alarm(Alarm { robot_id: "r1".into(), alarm_id: 7, x_m: 1.0, y_m: 2.0, strength: 850.0, t_s: 12.5, part_of: None });
//! let bytes = encode(&msg);
//! assert_eq!(decode(&bytes).expect("valid message"), msg);
//! ```

use serde::{Deserialize, Serialize};

use crate::geometry::Pose2;

/// Version carried in every message; decoders refuse any other.
pub const PROTOCOL_VERSION: u16 = 1;

/// Largest payload a decoder accepts, so a forged length cannot exhaust memory.
pub const MAX_PAYLOAD_BYTES: usize = 8 * 1024 * 1024;

/// Largest number of samples accepted in one detector batch.
pub const MAX_BATCH_SAMPLES: usize = 20_000;

/// Largest field-frame coordinate accepted (m): a field is a few hundred metres
/// across, and a coordinate beyond this is a corrupt or hostile message.
pub const MAX_ABS_COORD_M: f64 = 1.0e6;

/// Largest shape-scan half-size accepted (m).
pub const MAX_SCAN_HALF_SIZE_M: f64 = 50.0;

/// Everything that travels on the key space.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    Telemetry(Telemetry),
    DetectorBatch(DetectorBatch),
    Alarm(Alarm),
    ShapeScanStatus(ShapeScanStatus),
    Command(Command),
    CommandAck(CommandAck),
    Target(TargetReport),
    SamplesStored(SamplesStored),
}

impl Message {
    /// Short name of the message kind, as it appears in the `type` field.
    pub fn kind(&self) -> &'static str {
        match self {
            Message::Telemetry(_) => "telemetry",
            Message::DetectorBatch(_) => "detector_batch",
            Message::Alarm(_) => "alarm",
            Message::ShapeScanStatus(_) => "shape_scan_status",
            Message::Command(_) => "command",
            Message::CommandAck(_) => "command_ack",
            Message::Target(_) => "target",
            Message::SamplesStored(_) => "samples_stored",
        }
    }
}

/// What the robot is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotMode {
    Idle,
    Search,
    ShapeScan,
    AwaitDecision,
    Paused,
    Aborted,
    Complete,
    SafeStop,
}

impl RobotMode {
    pub fn as_str(&self) -> &'static str {
        match self {
            RobotMode::Idle => "idle",
            RobotMode::Search => "search",
            RobotMode::ShapeScan => "shape_scan",
            RobotMode::AwaitDecision => "await_decision",
            RobotMode::Paused => "paused",
            RobotMode::Aborted => "aborted",
            RobotMode::Complete => "complete",
            RobotMode::SafeStop => "safe_stop",
        }
    }
}

/// Robot state, published at 10 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    pub robot_id: String,
    /// Robot clock (s since the agent started; simulated time in simulation).
    pub t_s: f64,
    pub seq: u64,
    /// Pose in the field's local ENU frame.
    pub pose: Pose2,
    /// WGS84 position of the pose, from the configured field origin.
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub speed_mps: f64,
    pub mode: RobotMode,
    pub mission: MissionProgress,
    pub sweep_rad: f64,
    pub lift_rad: f64,
    /// Middle coil height above the ground (m).
    pub head_height_m: f64,
    pub head_contacts: u64,
    pub alarms_raised: u64,
    /// Why the robot stopped, when it is in a stop mode.
    pub stop_reason: Option<String>,
}

/// Progress of the mission a robot is running.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MissionProgress {
    pub mission_id: Option<u64>,
    /// Share of the planned path done (0-1).
    pub progress: f64,
    /// Share of the field's 5 cm cells a coil has passed over (0-1).
    pub coverage_fraction: f64,
    pub area_covered_m2: f64,
}

/// One coil reading with where it was taken.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DetectorSample {
    pub t_s: f64,
    /// Per-robot sample sequence number, contiguous from 0, never reused.
    pub seq: u64,
    /// 0 = left, 1 = middle, 2 = right coil.
    pub coil: u8,
    /// Coil centre in the field frame (m).
    pub x_m: f64,
    pub y_m: f64,
    /// Coil height above the ground (m).
    pub h_m: f64,
    /// The three channel values of that coil (raw counts).
    pub ch: [i32; 3],
    /// Elevation of the mapped ground under the coil (m, the robot's map frame), when the
    /// map knows it there: the reconstruction takes the kernel's height above the object
    /// from it. Absent in messages of robots that do not send it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_m: Option<f64>,
}

/// A batch of detector samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectorBatch {
    pub robot_id: String,
    pub samples: Vec<DetectorSample>,
}

/// A robot detected metal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alarm {
    pub robot_id: String,
    /// Per-robot alarm id.
    pub alarm_id: u64,
    pub x_m: f64,
    pub y_m: f64,
    /// Detection statistic at the peak (channel-3 counts above baseline).
    pub strength: f64,
    pub t_s: f64,
    /// The same robot's alarm whose shape scan swept the ground where this one was
    /// raised: most often the same object met again (the far side of a wire loop),
    /// so the base station files both under one target and a standing "avoid"
    /// reaches this alarm at once. Added to protocol v1 with a default (older
    /// senders omit it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub part_of: Option<u64>,
}

/// State of the dense shape scan over an alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScanState {
    Started,
    InProgress,
    Done,
    Aborted,
}

/// Progress of a shape scan; `Done` tells the base station to reconstruct.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeScanStatus {
    pub robot_id: String,
    pub alarm_id: u64,
    pub state: ScanState,
    pub fraction: f64,
    /// Detector sample sequence numbers that belong to the scan (inclusive).
    pub first_seq: u64,
    pub last_seq: u64,
    /// Centre and half-size of the scanned window (m).
    pub x_m: f64,
    pub y_m: f64,
    pub half_size_m: f64,
    pub t_s: f64,
}

/// The team's decision on an alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    Avoid,
    Ignore,
}

impl Decision {
    pub fn as_str(&self) -> &'static str {
        match self {
            Decision::Avoid => "avoid",
            Decision::Ignore => "ignore",
        }
    }
}

/// A command from a base station to one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Unique per base station; echoed in the acknowledgement.
    pub cmd_id: u64,
    pub base_id: String,
    /// Operator who issued it.
    pub issued_by: String,
    pub action: CommandAction,
}

/// What a command asks for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "action", rename_all = "snake_case")]
pub enum CommandAction {
    /// Sweep the field polygon (field frame, metres, counter-clockwise).
    StartMission {
        mission_id: u64,
        field: Vec<[f64; 2]>,
        /// Unresolved or avoided alarms the base station knows of, from every
        /// robot (field frame, metres): the robot keeps its wheels clear of them
        /// as of its own, so a field next to another robot's is entered safely.
        /// Added to protocol v1 with a default (older senders omit it).
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        hazards: Vec<[f64; 2]>,
    },
    Pause,
    Resume,
    Abort,
    Decision {
        alarm_id: u64,
        decision: Decision,
    },
}

/// A robot's answer to a command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandAck {
    pub robot_id: String,
    pub cmd_id: u64,
    pub accepted: bool,
    pub detail: String,
    pub t_s: f64,
}

/// The base station's acknowledgement of a robot's detector samples: every
/// sample with `seq < next_seq` is committed to its store. Sent on
/// `demine/robot/{robot_id}/stored` after commits and repeated every second;
/// the robot drops those samples from its spool and re-sends the rest. Added
/// to protocol v1 as a new message type (older decoders reject it as unknown).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SamplesStored {
    pub robot_id: String,
    /// One past the highest sequence number of the contiguous stored prefix.
    pub next_seq: u64,
}

/// Lifecycle of a target at the base station.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetState {
    New,
    Scanning,
    Reconstructed,
    Decided,
    Cleared,
}

impl TargetState {
    pub fn as_str(&self) -> &'static str {
        match self {
            TargetState::New => "new",
            TargetState::Scanning => "scanning",
            TargetState::Reconstructed => "reconstructed",
            TargetState::Decided => "decided",
            TargetState::Cleared => "cleared",
        }
    }
}

/// The shape the base station reconstructed for a target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeSummary {
    /// `elongated`, `compact`, `loop_or_wire` or `clutter`.
    pub class: String,
    pub confidence: f64,
    pub reason: String,
    pub area_m2: f64,
    pub length_m: f64,
    pub width_m: f64,
    pub orientation_deg: f64,
    pub holes: u32,
    pub parts: u32,
    pub depth_m: Option<f64>,
    /// Outline as polygons of rings of (x, y) in the field frame; the first ring
    /// of each polygon is its outer boundary, the others holes.
    pub outline: Vec<Vec<Vec<[f64; 2]>>>,
}

/// A base station's view of one target: published on `demine/base/{id}/target`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetReport {
    pub base_id: String,
    pub target_id: u64,
    pub state: TargetState,
    pub x_m: f64,
    pub y_m: f64,
    /// Alarms merged into this target, as (robot id, alarm id).
    pub alarms: Vec<(String, u64)>,
    pub shape: Option<ShapeSummary>,
    pub decision: Option<Decision>,
    pub decided_by: Option<String>,
}

/// Why bytes could not be turned into a [`Message`].
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    #[error("empty payload")]
    Empty,
    #[error("payload of {0} bytes exceeds the {MAX_PAYLOAD_BYTES}-byte limit")]
    TooLarge(usize),
    #[error("not a demine CBOR message: {0}")]
    Malformed(String),
    #[error("protocol version {found} not supported (expected {expected})")]
    WrongVersion { found: u16, expected: u16 },
    #[error("invalid {kind} message: {reason}")]
    Invalid { kind: &'static str, reason: String },
}

/// Serialises `{"v", "type", "body"}` as a definite-length map.
struct EnvelopeOut<'a>(&'a Message);

impl Serialize for EnvelopeOut<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(3))?;
        m.serialize_entry("v", &PROTOCOL_VERSION)?;
        m.serialize_entry("type", self.0.kind())?;
        match self.0 {
            Message::Telemetry(b) => m.serialize_entry("body", b)?,
            Message::DetectorBatch(b) => m.serialize_entry("body", b)?,
            Message::Alarm(b) => m.serialize_entry("body", b)?,
            Message::ShapeScanStatus(b) => m.serialize_entry("body", b)?,
            Message::Command(b) => m.serialize_entry("body", b)?,
            Message::CommandAck(b) => m.serialize_entry("body", b)?,
            Message::Target(b) => m.serialize_entry("body", b)?,
            Message::SamplesStored(b) => m.serialize_entry("body", b)?,
        }
        m.end()
    }
}

#[derive(Deserialize)]
struct EnvelopeIn {
    v: u16,
    #[serde(rename = "type")]
    kind: String,
    body: ciborium::Value,
}

/// Encodes a message with the current protocol version.
pub fn encode(msg: &Message) -> Vec<u8> {
    let mut out = Vec::with_capacity(256);
    // Writing into a Vec cannot fail, and every field of every message is
    // serialisable, so an error here would be a bug in this module.
    ciborium::into_writer(&EnvelopeOut(msg), &mut out)
        .unwrap_or_else(|e| panic!("CBOR encoding of a {} message failed: {e}", msg.kind()));
    out
}

/// Decodes and validates a message; never panics on any input.
pub fn decode(bytes: &[u8]) -> Result<Message, DecodeError> {
    if bytes.is_empty() {
        return Err(DecodeError::Empty);
    }
    if bytes.len() > MAX_PAYLOAD_BYTES {
        return Err(DecodeError::TooLarge(bytes.len()));
    }
    let env: EnvelopeIn =
        ciborium::from_reader(bytes).map_err(|e| DecodeError::Malformed(short(&e.to_string())))?;
    if env.v != PROTOCOL_VERSION {
        return Err(DecodeError::WrongVersion {
            found: env.v,
            expected: PROTOCOL_VERSION,
        });
    }
    fn body<T: serde::de::DeserializeOwned>(
        v: ciborium::Value,
        kind: &'static str,
    ) -> Result<T, DecodeError> {
        v.deserialized().map_err(|e| DecodeError::Invalid {
            kind,
            reason: short(&e.to_string()),
        })
    }
    let msg = match env.kind.as_str() {
        "telemetry" => Message::Telemetry(body(env.body, "telemetry")?),
        "detector_batch" => Message::DetectorBatch(body(env.body, "detector_batch")?),
        "alarm" => Message::Alarm(body(env.body, "alarm")?),
        "shape_scan_status" => Message::ShapeScanStatus(body(env.body, "shape_scan_status")?),
        "command" => Message::Command(body(env.body, "command")?),
        "command_ack" => Message::CommandAck(body(env.body, "command_ack")?),
        "target" => Message::Target(body(env.body, "target")?),
        "samples_stored" => Message::SamplesStored(body(env.body, "samples_stored")?),
        other => {
            return Err(DecodeError::Malformed(format!(
                "unknown message type {:?}",
                short(other)
            )));
        }
    };
    validate(&msg)?;
    Ok(msg)
}

fn short(s: &str) -> String {
    s.chars().take(160).collect()
}

fn invalid(kind: &'static str, reason: impl Into<String>) -> DecodeError {
    DecodeError::Invalid {
        kind,
        reason: reason.into(),
    }
}

fn finite(kind: &'static str, name: &str, v: f64) -> Result<(), DecodeError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(kind, format!("{name} is not finite")))
    }
}

/// A coordinate in metres: finite and within [`MAX_ABS_COORD_M`].
fn coord(kind: &'static str, name: &str, v: f64) -> Result<(), DecodeError> {
    finite(kind, name, v)?;
    if v.abs() <= MAX_ABS_COORD_M {
        Ok(())
    } else {
        Err(invalid(
            kind,
            format!("{name} = {v} m is beyond {MAX_ABS_COORD_M} m"),
        ))
    }
}

/// Robot ids are short names usable as a single zenoh key chunk.
pub fn valid_robot_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// Rejects messages that parse but cannot be true: NaN positions, absurd sizes,
/// ids that cannot be keys.
pub fn validate(msg: &Message) -> Result<(), DecodeError> {
    let kind = msg.kind();
    match msg {
        Message::Telemetry(t) => {
            check_id(kind, &t.robot_id)?;
            coord(kind, "pose.x_m", t.pose.x_m)?;
            coord(kind, "pose.y_m", t.pose.y_m)?;
            for (n, v) in [
                ("t_s", t.t_s),
                ("pose.yaw_rad", t.pose.yaw_rad),
                ("speed_mps", t.speed_mps),
                ("head_height_m", t.head_height_m),
            ] {
                finite(kind, n, v)?;
            }
        }
        Message::DetectorBatch(b) => {
            check_id(kind, &b.robot_id)?;
            if b.samples.len() > MAX_BATCH_SAMPLES {
                return Err(invalid(
                    kind,
                    format!("{} samples exceed {MAX_BATCH_SAMPLES}", b.samples.len()),
                ));
            }
            for s in &b.samples {
                if s.coil > 2 {
                    return Err(invalid(kind, format!("coil {} does not exist", s.coil)));
                }
                finite(kind, "t_s", s.t_s)?;
                let ground = ("ground_m", s.ground_m.unwrap_or(0.0));
                for (n, v) in [("x_m", s.x_m), ("y_m", s.y_m), ("h_m", s.h_m), ground] {
                    coord(kind, n, v)?;
                }
            }
        }
        Message::Alarm(a) => {
            check_id(kind, &a.robot_id)?;
            coord(kind, "x_m", a.x_m)?;
            coord(kind, "y_m", a.y_m)?;
            finite(kind, "strength", a.strength)?;
            finite(kind, "t_s", a.t_s)?;
        }
        Message::ShapeScanStatus(s) => {
            check_id(kind, &s.robot_id)?;
            if s.last_seq < s.first_seq {
                return Err(invalid(kind, "last_seq before first_seq"));
            }
            coord(kind, "x_m", s.x_m)?;
            coord(kind, "y_m", s.y_m)?;
            finite(kind, "fraction", s.fraction)?;
            if !(s.half_size_m.is_finite() && (0.0..=MAX_SCAN_HALF_SIZE_M).contains(&s.half_size_m))
            {
                return Err(invalid(
                    kind,
                    format!(
                        "half_size_m {} is outside [0, {MAX_SCAN_HALF_SIZE_M}] m",
                        s.half_size_m
                    ),
                ));
            }
        }
        Message::Command(c) => {
            if let CommandAction::StartMission { field, hazards, .. } = &c.action {
                if hazards.len() > 10_000 {
                    return Err(invalid(kind, format!("{} hazards", hazards.len())));
                }
                if hazards.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(invalid(kind, "a hazard has a non-finite coordinate"));
                }
                if field.len() < 3 || field.len() > 10_000 {
                    return Err(invalid(
                        kind,
                        format!("field polygon has {} vertices", field.len()),
                    ));
                }
                if field.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(invalid(kind, "field polygon has a non-finite vertex"));
                }
            }
        }
        Message::CommandAck(a) => check_id(kind, &a.robot_id)?,
        Message::SamplesStored(a) => check_id(kind, &a.robot_id)?,
        Message::Target(t) => {
            coord(kind, "x_m", t.x_m)?;
            coord(kind, "y_m", t.y_m)?;
        }
    }
    Ok(())
}

fn check_id(kind: &'static str, id: &str) -> Result<(), DecodeError> {
    if valid_robot_id(id) {
        Ok(())
    } else {
        Err(invalid(
            kind,
            format!("robot id {:?} is not a short [A-Za-z0-9_-] name", short(id)),
        ))
    }
}
