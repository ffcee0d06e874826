//! The zenoh key space: the only place key expressions are spelled out.
//!
//! ```text
//! demine/robot/{robot_id}/telemetry   robot -> all    Telemetry, 10 Hz
//! demine/robot/{robot_id}/detector    robot -> all    DetectorBatch
//! demine/robot/{robot_id}/alarm       robot -> all    Alarm
//! demine/robot/{robot_id}/scan        robot -> all    ShapeScanStatus
//! demine/robot/{robot_id}/ack         robot -> base   CommandAck
//! demine/robot/{robot_id}/cmd         base -> robot   Command
//! demine/robot/{robot_id}/stored      base -> robot   SamplesStored (spool acknowledgement)
//! demine/robot/{robot_id}/alive       liveliness token of a running robot agent
//! demine/base/{base_id}/target        base -> all     TargetReport (reconstructions, decisions)
//! demine/base/{base_id}/alive         liveliness token of a running base station
//! ```

/// Root of every key.
pub const ROOT: &str = "demine";

/// What a robot key carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RobotTopic {
    Telemetry,
    Detector,
    Alarm,
    Scan,
    Ack,
    Cmd,
    Alive,
    Stored,
}

impl RobotTopic {
    pub const ALL: [RobotTopic; 8] = [
        RobotTopic::Telemetry,
        RobotTopic::Detector,
        RobotTopic::Alarm,
        RobotTopic::Scan,
        RobotTopic::Ack,
        RobotTopic::Cmd,
        RobotTopic::Alive,
        RobotTopic::Stored,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            RobotTopic::Telemetry => "telemetry",
            RobotTopic::Detector => "detector",
            RobotTopic::Alarm => "alarm",
            RobotTopic::Scan => "scan",
            RobotTopic::Ack => "ack",
            RobotTopic::Cmd => "cmd",
            RobotTopic::Alive => "alive",
            RobotTopic::Stored => "stored",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.as_str() == s)
    }
}

/// `demine/robot/{robot_id}/{topic}`.
pub fn robot_key(robot_id: &str, topic: RobotTopic) -> String {
    format!("{ROOT}/robot/{robot_id}/{}", topic.as_str())
}

/// `demine/robot/*/{topic}`: the topic of every robot.
pub fn all_robots(topic: RobotTopic) -> String {
    format!("{ROOT}/robot/*/{}", topic.as_str())
}

/// `demine/base/{base_id}/target`.
pub fn target_key(base_id: &str) -> String {
    format!("{ROOT}/base/{base_id}/target")
}

/// `demine/base/{base_id}/alive`: a base station's liveliness token.
pub fn base_alive_key(base_id: &str) -> String {
    format!("{ROOT}/base/{base_id}/alive")
}

/// `demine/base/*/alive`: every base station's liveliness token.
pub fn all_bases_alive() -> String {
    format!("{ROOT}/base/*/alive")
}

/// `demine/base/*/target`.
pub fn all_targets() -> String {
    format!("{ROOT}/base/*/target")
}

/// Splits `demine/robot/{id}/{topic}` into its robot id and topic.
pub fn parse_robot_key(key: &str) -> Option<(&str, RobotTopic)> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix("/robot/")?;
    let (id, topic) = rest.split_once('/')?;
    if id.is_empty() || id.contains('/') {
        return None;
    }
    Some((id, RobotTopic::parse(topic)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_spelled_as_documented() {
        assert_eq!(
            robot_key("husky-1", RobotTopic::Telemetry),
            "demine/robot/husky-1/telemetry"
        );
        assert_eq!(robot_key("r", RobotTopic::Alive), "demine/robot/r/alive");
        assert_eq!(all_robots(RobotTopic::Detector), "demine/robot/*/detector");
        assert_eq!(target_key("tent"), "demine/base/tent/target");
        assert_eq!(base_alive_key("tent"), "demine/base/tent/alive");
        assert_eq!(all_bases_alive(), "demine/base/*/alive");
    }

    #[test]
    fn robot_keys_parse_back() {
        for t in RobotTopic::ALL {
            assert_eq!(parse_robot_key(&robot_key("r7", t)), Some(("r7", t)));
        }
        for bad in [
            "demine/robot/r7",
            "demine/robot//alarm",
            "other/robot/r/alarm",
            "demine/robot/a/b/alarm",
            "demine/robot/r/nope",
        ] {
            assert_eq!(parse_robot_key(bad), None, "{bad}");
        }
    }
}
