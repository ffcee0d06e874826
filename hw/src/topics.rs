//! The Husky's ROS 2 topics as zenoh key expressions, derived from the config,
//! so the robot agent can subscribe and publish without knowing ROS naming.
//!
//! zenoh-bridge-ros2dds maps the ROS 2 topic `/ns/name` to the key `ns/name`
//! (the topic without its leading slash) and carries the raw CDR bytes as the
//! payload. This module only computes names; it knows nothing of zenoh.

use thiserror::Error;

use crate::cdr::CdrMessage;
use crate::cdr::msgs::{
    Bool, Float64MultiArray, Header, Imu, JointState, LaserScan, NavSatFix, Odometry, Time, Twist,
    TwistStamped,
};
use crate::config::{CmdVelType, HuskyConfig, RosConfig};

/// What a topic is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TopicRole {
    CmdVel,
    Odom,
    GpsFix,
    Scan,
    EmergencyStop,
    SweepCommand,
    LiftCommand,
    TiltCommand,
    JointStates,
    Heading,
}

/// Who publishes on a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// demine publishes (commands).
    Publish,
    /// the robot publishes and demine subscribes (feedback, sensors, e-stop state).
    Subscribe,
}

/// One topic: its ROS name, zenoh key, message type and direction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicKey {
    pub role: TopicRole,
    /// Fully qualified ROS 2 topic, e.g. `/a200_0000/platform/odom`.
    pub ros_topic: String,
    /// zenoh key expression, e.g. `a200_0000/platform/odom`.
    pub key: String,
    pub ros_type: &'static str,
    pub direction: Direction,
}

/// Why a topic name cannot become a key.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TopicError {
    #[error("topic for {role:?} is empty")]
    Empty { role: TopicRole },
    #[error("topic {topic:?} for {role:?} has an empty segment")]
    EmptySegment { role: TopicRole, topic: String },
    #[error("topic {topic:?} for {role:?} contains {ch:?}; ROS names allow [A-Za-z0-9_/]")]
    BadChar {
        role: TopicRole,
        topic: String,
        ch: char,
    },
}

/// Resolves `name` under `namespace` the ROS way: a name starting with `/` is
/// absolute, anything else is relative to the namespace.
pub fn resolve(namespace: &str, name: &str) -> String {
    if name.starts_with('/') {
        name.to_owned()
    } else {
        format!("/{}/{}", namespace.trim_matches('/'), name)
    }
}

/// The zenoh key of a fully qualified ROS topic, validated.
pub fn key_for(role: TopicRole, ros_topic: &str) -> Result<String, TopicError> {
    let key = ros_topic.trim_start_matches('/');
    if key.is_empty() {
        return Err(TopicError::Empty { role });
    }
    if key.split('/').any(str::is_empty) {
        return Err(TopicError::EmptySegment {
            role,
            topic: ros_topic.to_owned(),
        });
    }
    if let Some(ch) = key
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '/'))
    {
        return Err(TopicError::BadChar {
            role,
            topic: ros_topic.to_owned(),
            ch,
        });
    }
    Ok(key.to_owned())
}

/// Every topic of the Husky integration, by role.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HuskyTopics {
    pub cmd_vel: TopicKey,
    pub odom: TopicKey,
    pub gps_fix: TopicKey,
    pub scan: TopicKey,
    pub emergency_stop: TopicKey,
    pub sweep_command: TopicKey,
    pub lift_command: TopicKey,
    pub tilt_command: TopicKey,
    pub joint_states: TopicKey,
    /// Only when a dual-antenna heading topic is configured.
    pub heading: Option<TopicKey>,
}

impl HuskyTopics {
    pub fn from_config(config: &HuskyConfig) -> Result<Self, TopicError> {
        let ns = &config.ros.namespace;
        let t = &config.topics;
        let make = |role, name: &str, ros_type, direction| -> Result<TopicKey, TopicError> {
            if name.is_empty() {
                return Err(TopicError::Empty { role });
            }
            let ros_topic = resolve(ns, name);
            let key = key_for(role, &ros_topic)?;
            Ok(TopicKey {
                role,
                ros_topic,
                key,
                ros_type,
                direction,
            })
        };
        use Direction::{Publish, Subscribe};
        let cmd_vel_type = match config.ros.cmd_vel_type {
            CmdVelType::TwistStamped => TwistStamped::ROS_TYPE,
            CmdVelType::Twist => Twist::ROS_TYPE,
        };
        Ok(Self {
            cmd_vel: make(TopicRole::CmdVel, &t.cmd_vel, cmd_vel_type, Publish)?,
            odom: make(TopicRole::Odom, &t.odom, Odometry::ROS_TYPE, Subscribe)?,
            gps_fix: make(
                TopicRole::GpsFix,
                &t.gps_fix,
                NavSatFix::ROS_TYPE,
                Subscribe,
            )?,
            scan: make(TopicRole::Scan, &t.scan, LaserScan::ROS_TYPE, Subscribe)?,
            emergency_stop: make(
                TopicRole::EmergencyStop,
                &t.emergency_stop,
                Bool::ROS_TYPE,
                Subscribe,
            )?,
            sweep_command: make(
                TopicRole::SweepCommand,
                &t.sweep_command,
                Float64MultiArray::ROS_TYPE,
                Publish,
            )?,
            lift_command: make(
                TopicRole::LiftCommand,
                &t.lift_command,
                Float64MultiArray::ROS_TYPE,
                Publish,
            )?,
            tilt_command: make(
                TopicRole::TiltCommand,
                &t.tilt_command,
                Float64MultiArray::ROS_TYPE,
                Publish,
            )?,
            joint_states: make(
                TopicRole::JointStates,
                &t.joint_states,
                JointState::ROS_TYPE,
                Subscribe,
            )?,
            heading: if t.heading.is_empty() {
                None
            } else {
                Some(make(
                    TopicRole::Heading,
                    &t.heading,
                    Imu::ROS_TYPE,
                    Subscribe,
                )?)
            },
        })
    }

    /// All topics, commands first.
    pub fn all(&self) -> Vec<&TopicKey> {
        let mut out = vec![
            &self.cmd_vel,
            &self.sweep_command,
            &self.lift_command,
            &self.tilt_command,
            &self.odom,
            &self.gps_fix,
            &self.scan,
            &self.emergency_stop,
            &self.joint_states,
        ];
        out.extend(self.heading.as_ref());
        out
    }

    /// The zenoh key expressions, in the order of [`HuskyTopics::all`].
    pub fn keys(&self) -> Vec<String> {
        self.all().into_iter().map(|t| t.key.clone()).collect()
    }
}

/// The CDR payload of a base velocity command in the configured message type.
pub fn encode_cmd_vel(
    ros: &RosConfig,
    stamp: Time,
    forward_mps: f64,
    yaw_rate_rad_s: f64,
) -> Vec<u8> {
    let twist = Twist::planar(forward_mps, yaw_rate_rad_s);
    match ros.cmd_vel_type {
        CmdVelType::TwistStamped => TwistStamped {
            header: Header {
                stamp,
                frame_id: ros.cmd_vel_frame_id.clone(),
            },
            twist,
        }
        .to_cdr(),
        CmdVelType::Twist => twist.to_cdr(),
    }
}

/// The CDR payload of a one-joint controller command (sweep velocity in rad/s,
/// or lift / tilt position in rad).
pub fn encode_joint_command(value: f64) -> Vec<u8> {
    Float64MultiArray::single(value).to_cdr()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_gives_the_husky_keys() {
        let topics = HuskyTopics::from_config(&HuskyConfig::default()).expect("valid topics");
        let got: Vec<(&str, &str, Direction)> = topics
            .all()
            .into_iter()
            .map(|t| (t.key.as_str(), t.ros_type, t.direction))
            .collect();
        use Direction::{Publish, Subscribe};
        assert_eq!(
            got,
            vec![
                (
                    "a200_0000/cmd_vel",
                    "geometry_msgs/msg/TwistStamped",
                    Publish
                ),
                (
                    "a200_0000/sweep_controller/commands",
                    "std_msgs/msg/Float64MultiArray",
                    Publish
                ),
                (
                    "a200_0000/lift_controller/commands",
                    "std_msgs/msg/Float64MultiArray",
                    Publish
                ),
                (
                    "a200_0000/tilt_controller/commands",
                    "std_msgs/msg/Float64MultiArray",
                    Publish
                ),
                (
                    "a200_0000/platform/odom",
                    "nav_msgs/msg/Odometry",
                    Subscribe
                ),
                (
                    "a200_0000/sensors/gps_0/fix",
                    "sensor_msgs/msg/NavSatFix",
                    Subscribe
                ),
                (
                    "a200_0000/sensors/lidar2d_0/scan",
                    "sensor_msgs/msg/LaserScan",
                    Subscribe
                ),
                (
                    "a200_0000/platform/emergency_stop",
                    "std_msgs/msg/Bool",
                    Subscribe
                ),
                (
                    "a200_0000/joint_states",
                    "sensor_msgs/msg/JointState",
                    Subscribe
                ),
            ]
        );
        assert_eq!(topics.odom.ros_topic, "/a200_0000/platform/odom");
        assert_eq!(topics.keys().len(), 9);
    }

    #[test]
    fn names_resolve_like_ros() {
        fn check(ns: &str, name: &str, expected: Result<&str, TopicError>) {
            let got = key_for(TopicRole::Scan, &resolve(ns, name));
            assert_eq!(
                got.as_deref().map_err(Clone::clone),
                expected,
                "{ns} {name}"
            );
        }
        check(
            "a200_0000",
            "sensors/lidar2d_0/scan",
            Ok("a200_0000/sensors/lidar2d_0/scan"),
        );
        check("a200_0000", "/scan", Ok("scan"));
        check("/a200_0000/", "scan", Ok("a200_0000/scan"));
        check(
            "a200_0000",
            "a//b",
            Err(TopicError::EmptySegment {
                role: TopicRole::Scan,
                topic: "/a200_0000/a//b".into(),
            }),
        );
        check(
            "a200_0000",
            "scan*",
            Err(TopicError::BadChar {
                role: TopicRole::Scan,
                topic: "/a200_0000/scan*".into(),
                ch: '*',
            }),
        );
        check(
            "a200_0000",
            "/",
            Err(TopicError::Empty {
                role: TopicRole::Scan,
            }),
        );
    }

    #[test]
    fn heading_and_twist_follow_the_config() {
        let mut cfg = HuskyConfig::default();
        cfg.ros.cmd_vel_type = CmdVelType::Twist;
        cfg.topics.heading = "sensors/gps_0/heading".into();
        let topics = HuskyTopics::from_config(&cfg).expect("valid topics");
        assert_eq!(topics.cmd_vel.ros_type, "geometry_msgs/msg/Twist");
        assert_eq!(
            topics.heading.as_ref().map(|t| t.key.as_str()),
            Some("a200_0000/sensors/gps_0/heading")
        );
        assert_eq!(topics.all().len(), 10);
        cfg.topics.odom = String::new();
        assert_eq!(
            HuskyTopics::from_config(&cfg),
            Err(TopicError::Empty {
                role: TopicRole::Odom
            })
        );
    }

    #[test]
    fn command_payloads_decode_back() {
        let stamp = Time { sec: 5, nanosec: 6 };
        let mut ros = RosConfig::default();
        let stamped =
            TwistStamped::from_cdr(&encode_cmd_vel(&ros, stamp, 0.5, -0.2)).expect("decodes");
        assert_eq!(stamped.header.frame_id, "base_link");
        assert_eq!(
            (stamped.header.stamp, stamped.twist),
            (stamp, Twist::planar(0.5, -0.2))
        );
        ros.cmd_vel_type = CmdVelType::Twist;
        assert_eq!(
            Twist::from_cdr(&encode_cmd_vel(&ros, stamp, 0.5, -0.2)),
            Ok(Twist::planar(0.5, -0.2))
        );
        assert_eq!(
            Float64MultiArray::from_cdr(&encode_joint_command(0.35)).map(|m| m.data),
            Ok(vec![0.35])
        );
    }
}
