//! The typed Husky deployment config (`deploy/husky-ros2.toml`): ROS 2 namespace
//! and topics, joint names, frame offsets, limits, the VMP3 serial link,
//! watchdogs, GNSS and the field origin. One place parses and validates it.
//!
//! Every table and field has a default (the values of the committed file), so
//! a site config only needs what differs; unknown keys are rejected so a typo
//! does not silently fall back to a default.

use std::path::Path;
use std::time::Duration;

use demine_common::geo::GeoOrigin;
use demine_common::geometry::{LaserMount, RobotGeometry};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::gnss::{GnssConfig, HeadingSource};
use crate::vmp3::Vmp3Config;

/// The Husky's diff-drive controller drops a `cmd_vel` older than this.
pub const HUSKY_CMD_VEL_TIMEOUT: Duration = Duration::from_millis(250);

/// Why a config could not be loaded.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("reading config {path}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("parsing config {path}")]
    Parse {
        path: String,
        #[source]
        source: toml::de::Error,
    },
    #[error("invalid config: {field}: {reason}")]
    Invalid { field: &'static str, reason: String },
}

fn invalid(field: &'static str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field,
        reason: reason.into(),
    }
}

/// Everything the robot agent needs to drive the real Husky.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HuskyConfig {
    pub ros: RosConfig,
    pub topics: TopicNames,
    pub joints: JointNames,
    pub frames: FrameOffsets,
    pub limits: Limits,
    pub vmp3: Vmp3Config,
    pub watchdog: WatchdogConfig,
    pub gnss: GnssConfig,
    pub field: FieldConfig,
}

/// Which message type the platform's `cmd_vel` takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CmdVelType {
    /// `geometry_msgs/TwistStamped` (Clearpath on ROS 2 Jazzy).
    #[default]
    TwistStamped,
    /// `geometry_msgs/Twist` (Humble and older).
    Twist,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosConfig {
    /// The robot's namespace, `a200_<serial>`, without slashes.
    pub namespace: String,
    pub cmd_vel_type: CmdVelType,
    /// `header.frame_id` of stamped velocity commands.
    pub cmd_vel_frame_id: String,
}

impl Default for RosConfig {
    fn default() -> Self {
        Self {
            namespace: "a200_0000".into(),
            cmd_vel_type: CmdVelType::default(),
            cmd_vel_frame_id: "base_link".into(),
        }
    }
}

/// Topic names; relative names live under the namespace, names starting with
/// `/` are absolute.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TopicNames {
    pub cmd_vel: String,
    pub odom: String,
    pub gps_fix: String,
    pub scan: String,
    pub emergency_stop: String,
    pub sweep_command: String,
    pub lift_command: String,
    pub tilt_command: String,
    pub joint_states: String,
    /// Dual-antenna heading (`sensor_msgs/Imu`); empty when not fitted.
    pub heading: String,
}

impl Default for TopicNames {
    fn default() -> Self {
        Self {
            cmd_vel: "cmd_vel".into(),
            odom: "platform/odom".into(),
            gps_fix: "sensors/gps_0/fix".into(),
            scan: "sensors/lidar2d_0/scan".into(),
            emergency_stop: "platform/emergency_stop".into(),
            sweep_command: "sweep_controller/commands".into(),
            lift_command: "lift_controller/commands".into(),
            tilt_command: "tilt_controller/commands".into(),
            joint_states: "joint_states".into(),
            heading: String::new(),
        }
    }
}

/// Joint names as they appear in `joint_states`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JointNames {
    pub sweep: String,
    pub lift: String,
    pub tilt: String,
}

impl Default for JointNames {
    fn default() -> Self {
        Self {
            sweep: "sweep_joint".into(),
            lift: "lift_joint".into(),
            tilt: "tilt_joint".into(),
        }
    }
}

/// Fixed offsets of the laser, arm and head (the paper's eqs. 1-3 and z4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrameOffsets {
    /// Laser origin in the tilt joint frame, the paper's (x1, y1, z1) (m).
    pub laser_to_tilt_m: [f64; 3],
    /// Tilt joint relative to the arm base, the paper's (x2, y2, z2) (m).
    pub tilt_to_arm_base_m: [f64; 3],
    /// The paper's final vertical offset z3 (m).
    pub z3_m: f64,
    /// Sweep pivot ahead of the body origin and above the ground plane (m).
    pub arm_base_x_m: f64,
    pub arm_base_z_m: f64,
    /// Sweep pivot to head centre (m).
    pub arm_length_m: f64,
    /// Arm tip to coil plane, the paper's z4 (m).
    pub head_drop_m: f64,
    /// Head extent along the arm (the detector length) and across it (m).
    pub head_length_m: f64,
    pub head_width_m: f64,
    /// Spacing of the three coils across the head (m).
    pub coil_spacing_m: f64,
    /// GNSS antenna in the body frame (x forward, y left) (m); the pose is the
    /// body origin's.
    pub gnss_antenna_xy_m: [f64; 2],
}

impl Default for FrameOffsets {
    fn default() -> Self {
        let g = RobotGeometry::default();
        let l = g.laser;
        Self {
            laser_to_tilt_m: [l.x1_m, l.y1_m, l.z1_m],
            tilt_to_arm_base_m: [l.x2_m, l.y2_m, l.z2_m],
            z3_m: l.z3_m,
            arm_base_x_m: g.arm_base_x_m,
            arm_base_z_m: g.arm_base_z_m,
            arm_length_m: g.arm_length_m,
            head_drop_m: g.head_drop_m,
            head_length_m: g.head_length_m,
            head_width_m: g.head_width_m,
            coil_spacing_m: g.coil_spacing_m,
            gnss_antenna_xy_m: [0.0, 0.0],
        }
    }
}

/// Motion limits of the base and the arm joints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    pub max_speed_mps: f64,
    pub max_yaw_rate_rad_s: f64,
    pub max_accel_mps2: f64,
    pub sweep_min_rad: f64,
    pub sweep_max_rad: f64,
    pub sweep_max_speed_rad_s: f64,
    pub sweep_max_accel_rad_s2: f64,
    pub lift_min_rad: f64,
    pub lift_max_rad: f64,
    pub lift_max_rate_rad_s: f64,
    pub tilt_min_rad: f64,
    pub tilt_max_rad: f64,
}

impl Default for Limits {
    fn default() -> Self {
        let g = RobotGeometry::default();
        Self {
            max_speed_mps: g.max_speed_mps,
            max_yaw_rate_rad_s: g.max_yaw_rate_rad_s,
            max_accel_mps2: g.max_accel_mps2,
            sweep_min_rad: g.sweep_min_rad,
            sweep_max_rad: g.sweep_max_rad,
            sweep_max_speed_rad_s: g.sweep_max_speed_rad_s,
            sweep_max_accel_rad_s2: g.sweep_max_accel_rad_s2,
            lift_min_rad: g.lift_min_rad,
            lift_max_rad: g.lift_max_rad,
            lift_max_rate_rad_s: g.lift_max_rate_rad_s,
            tilt_min_rad: -1.2,
            tilt_max_rad: 0.3,
        }
    }
}

/// How long the agent tolerates silence before it stops the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WatchdogConfig {
    /// Period of `cmd_vel` while driving; must beat the Husky's 250 ms timeout.
    pub cmd_vel_period_ms: u64,
    /// Scan and joint states older than this are stale.
    pub sensor_stale_ms: u64,
    /// A GNSS fix older than this is stale (receivers run at 1-20 Hz).
    pub gps_stale_ms: u64,
    /// No VMP3 sample for this long (it sends about 30 per second) is stale.
    pub vmp3_stale_ms: u64,
    /// No odometry for this long means the link to the platform is lost: stop.
    pub odom_stale_ms: u64,
    /// Once a base station has been seen, losing it for this long stops the
    /// robot; 0 disables the check.
    pub base_station_lost_ms: u64,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            cmd_vel_period_ms: 100,
            sensor_stale_ms: 500,
            gps_stale_ms: 1_500,
            vmp3_stale_ms: 500,
            odom_stale_ms: 500,
            base_station_lost_ms: 5_000,
        }
    }
}

impl WatchdogConfig {
    pub fn cmd_vel_period(&self) -> Duration {
        Duration::from_millis(self.cmd_vel_period_ms)
    }
    pub fn sensor_stale(&self) -> Duration {
        Duration::from_millis(self.sensor_stale_ms)
    }
    pub fn gps_stale(&self) -> Duration {
        Duration::from_millis(self.gps_stale_ms)
    }
    pub fn vmp3_stale(&self) -> Duration {
        Duration::from_millis(self.vmp3_stale_ms)
    }
    pub fn odom_stale(&self) -> Duration {
        Duration::from_millis(self.odom_stale_ms)
    }
    /// `None` when the base-station check is disabled.
    pub fn base_station_lost(&self) -> Option<Duration> {
        (self.base_station_lost_ms > 0).then(|| Duration::from_millis(self.base_station_lost_ms))
    }
}

/// The field's local ENU origin.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FieldConfig {
    pub origin: GeoOrigin,
}

impl HuskyConfig {
    /// The top-level tables of a Husky config. A deployment file may hold
    /// other keys besides (the robot agent's own settings):
    /// [`HuskyConfig::split_deployment`] separates them.
    pub const TABLES: [&'static str; 9] = [
        "ros", "topics", "joints", "frames", "limits", "vmp3", "watchdog", "gnss", "field",
    ];

    /// Splits a parsed deployment file into this config (from the
    /// [`HuskyConfig::TABLES`], validated) and the rest of the file, untouched.
    pub fn split_deployment(
        mut table: toml::Table,
        origin: &str,
    ) -> Result<(Self, toml::Table), ConfigError> {
        let mut own = toml::Table::new();
        for name in Self::TABLES {
            if let Some(v) = table.remove(name) {
                own.insert(name.to_owned(), v);
            }
        }
        let config: Self =
            toml::Value::Table(own)
                .try_into()
                .map_err(|source| ConfigError::Parse {
                    path: origin.to_owned(),
                    source,
                })?;
        config.validate()?;
        Ok((config, table))
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|source| ConfigError::Parse {
            path: origin.to_owned(),
            source,
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads a deployment file: this config and the file's other keys.
    pub fn load_deployment(path: &Path) -> Result<(Self, toml::Table), ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: name.clone(),
            source,
        })?;
        let table: toml::Table = toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: name.clone(),
            source,
        })?;
        Self::split_deployment(table, &name)
    }

    /// Reads, parses and validates a config file holding only Husky tables.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: name.clone(),
            source,
        })?;
        Self::from_toml_str(&text, &name)
    }

    /// Checks what serde cannot: names, ranges and cross-field rules.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let ns = &self.ros.namespace;
        if ns.is_empty() || ns.starts_with('/') || ns.ends_with('/') {
            return Err(invalid(
                "ros.namespace",
                format!("{ns:?} must be non-empty, without leading or trailing '/'"),
            ));
        }
        if let Some(c) = ns
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '/'))
        {
            return Err(invalid(
                "ros.namespace",
                format!("{ns:?} contains {c:?}; ROS names allow [A-Za-z0-9_/]"),
            ));
        }
        let l = &self.limits;
        for (field, lo, hi) in [
            (
                "limits.sweep_min_rad < sweep_max_rad",
                l.sweep_min_rad,
                l.sweep_max_rad,
            ),
            (
                "limits.lift_min_rad < lift_max_rad",
                l.lift_min_rad,
                l.lift_max_rad,
            ),
            (
                "limits.tilt_min_rad < tilt_max_rad",
                l.tilt_min_rad,
                l.tilt_max_rad,
            ),
        ] {
            if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
                return Err(invalid(field, format!("{lo} is not below {hi}")));
            }
        }
        for (field, v) in [
            ("limits.max_speed_mps", l.max_speed_mps),
            ("limits.max_yaw_rate_rad_s", l.max_yaw_rate_rad_s),
            ("limits.max_accel_mps2", l.max_accel_mps2),
            ("limits.sweep_max_speed_rad_s", l.sweep_max_speed_rad_s),
            ("limits.sweep_max_accel_rad_s2", l.sweep_max_accel_rad_s2),
            ("limits.lift_max_rate_rad_s", l.lift_max_rate_rad_s),
            ("frames.arm_length_m", self.frames.arm_length_m),
            ("gnss.max_horizontal_std_m", self.gnss.max_horizontal_std_m),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(invalid(field, format!("{v} must be positive")));
            }
        }
        let period = self.watchdog.cmd_vel_period();
        if period.is_zero() || period >= HUSKY_CMD_VEL_TIMEOUT {
            return Err(invalid(
                "watchdog.cmd_vel_period_ms",
                format!(
                    "{} ms must be above 0 and below the Husky's 250 ms cmd_vel timeout",
                    period.as_millis()
                ),
            ));
        }
        if !self.frames.gnss_antenna_xy_m.iter().all(|v| v.is_finite()) {
            return Err(invalid("frames.gnss_antenna_xy_m", "must be finite"));
        }
        if self.vmp3.port.is_empty() {
            return Err(invalid("vmp3.port", "must name a device"));
        }
        if self.vmp3.baud == 0 {
            return Err(invalid("vmp3.baud", "must be positive"));
        }
        if self.vmp3.tare_on_connect && self.vmp3.tare_command.is_empty() {
            return Err(invalid(
                "vmp3.tare_command",
                "is empty but tare_on_connect is set",
            ));
        }
        if self.gnss.heading_source == HeadingSource::DualAntenna && self.topics.heading.is_empty()
        {
            return Err(invalid(
                "topics.heading",
                "must name the dual-antenna topic when gnss.heading_source = \"dual_antenna\"",
            ));
        }
        let o = &self.field.origin;
        if !(o.lat_deg.abs() <= 90.0 && o.lon_deg.abs() <= 180.0) {
            return Err(invalid(
                "field.origin",
                format!("({}, {}) is not a WGS84 lat/lon", o.lat_deg, o.lon_deg),
            ));
        }
        Ok(())
    }

    /// The robot geometry with this config's offsets and limits; fields the
    /// config does not cover keep `RobotGeometry`'s defaults.
    pub fn robot_geometry(&self) -> RobotGeometry {
        let f = &self.frames;
        let l = &self.limits;
        RobotGeometry {
            arm_length_m: f.arm_length_m,
            arm_base_x_m: f.arm_base_x_m,
            arm_base_z_m: f.arm_base_z_m,
            head_drop_m: f.head_drop_m,
            coil_spacing_m: f.coil_spacing_m,
            head_length_m: f.head_length_m,
            head_width_m: f.head_width_m,
            sweep_min_rad: l.sweep_min_rad,
            sweep_max_rad: l.sweep_max_rad,
            sweep_max_speed_rad_s: l.sweep_max_speed_rad_s,
            sweep_max_accel_rad_s2: l.sweep_max_accel_rad_s2,
            lift_min_rad: l.lift_min_rad,
            lift_max_rad: l.lift_max_rad,
            lift_max_rate_rad_s: l.lift_max_rate_rad_s,
            laser: LaserMount {
                x1_m: f.laser_to_tilt_m[0],
                y1_m: f.laser_to_tilt_m[1],
                z1_m: f.laser_to_tilt_m[2],
                x2_m: f.tilt_to_arm_base_m[0],
                y2_m: f.tilt_to_arm_base_m[1],
                z2_m: f.tilt_to_arm_base_m[2],
                z3_m: f.z3_m,
            },
            max_speed_mps: l.max_speed_mps,
            max_yaw_rate_rad_s: l.max_yaw_rate_rad_s,
            max_accel_mps2: l.max_accel_mps2,
            ..RobotGeometry::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gnss::FixQuality;

    const COMMITTED: &str = include_str!("../../deploy/husky-ros2.toml");

    #[test]
    fn the_committed_file_parses_and_equals_the_defaults() {
        let table: toml::Table = toml::from_str(COMMITTED).expect("committed file is TOML");
        let (cfg, rest) = HuskyConfig::split_deployment(table, "deploy/husky-ros2.toml")
            .expect("committed config is valid");
        assert_eq!(cfg, HuskyConfig::default());
        // What is left belongs to the robot agent, not to this crate.
        assert!(HuskyConfig::TABLES.iter().all(|t| !rest.contains_key(*t)));
        assert_eq!(
            rest.get("backend").and_then(|v| v.as_str()),
            Some("husky-ros2")
        );
        assert_eq!(cfg.ros.namespace, "a200_0000");
        assert_eq!(cfg.ros.cmd_vel_type, CmdVelType::TwistStamped);
        assert_eq!(cfg.vmp3.baud, 115_200);
        assert_eq!(cfg.gnss.min_quality, FixQuality::Rtk);
        assert_eq!(
            cfg.robot_geometry(),
            RobotGeometry {
                laser: RobotGeometry::default().laser,
                ..RobotGeometry::default()
            }
        );
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/husky-ros2.toml");
        let (from_disk, _) = HuskyConfig::load_deployment(&path).expect("loads from disk");
        assert_eq!(from_disk, cfg);
        // A pure Husky file (no agent keys) loads on its own too.
        let pure = toml::to_string(&cfg).expect("serialises");
        assert_eq!(
            HuskyConfig::from_toml_str(&pure, "pure").expect("valid"),
            cfg
        );
    }

    #[test]
    fn overrides_apply_and_bad_values_are_rejected() {
        fn check(toml_text: &str, expected: Result<(), &str>) {
            let got = HuskyConfig::from_toml_str(toml_text, "test");
            match (got, expected) {
                (Ok(_), Ok(())) => {}
                (Err(ConfigError::Invalid { field, .. }), Err(want)) => {
                    assert_eq!(field, want, "{toml_text}")
                }
                (Err(ConfigError::Parse { .. }), Err("parse")) => {}
                (got, want) => panic!("{toml_text}: got {got:?}, want {want:?}"),
            }
        }
        check("", Ok(()));
        check(
            "[ros]\nnamespace = \"a200_1234\"\ncmd_vel_type = \"twist\"",
            Ok(()),
        );
        check("[ros]\nnamespace = \"/a200\"", Err("ros.namespace"));
        check("[ros]\nnamespace = \"a200-1\"", Err("ros.namespace"));
        check("[ros]\ncmd_vel_type = \"pose\"", Err("parse"));
        check("[ros]\nnamspace = \"x\"", Err("parse"));
        check(
            "[limits]\nlift_min_rad = 0.5",
            Err("limits.lift_min_rad < lift_max_rad"),
        );
        check("[limits]\nmax_speed_mps = 0.0", Err("limits.max_speed_mps"));
        check(
            "[watchdog]\ncmd_vel_period_ms = 250",
            Err("watchdog.cmd_vel_period_ms"),
        );
        check("[vmp3]\nport = \"\"", Err("vmp3.port"));
        check(
            "[vmp3]\ntare_command = \"\"\ntare_on_connect = true",
            Err("vmp3.tare_command"),
        );
        check(
            "[gnss]\nheading_source = \"dual_antenna\"",
            Err("topics.heading"),
        );
        check(
            "[gnss]\nheading_source = \"dual_antenna\"\n[topics]\nheading = \"sensors/gps_0/heading\"",
            Ok(()),
        );
        check(
            "[field.origin]\nlat_deg = 95.0\nlon_deg = 0.0",
            Err("field.origin"),
        );
    }

    #[test]
    fn frame_offsets_reach_the_robot_geometry() {
        let cfg = HuskyConfig::from_toml_str(
            "[frames]\nlaser_to_tilt_m = [0.01, 0.02, 0.03]\ntilt_to_arm_base_m = [0.1, 0.2, 0.3]\narm_length_m = 0.9",
            "test",
        )
        .expect("valid");
        let g = cfg.robot_geometry();
        assert_eq!(
            (g.laser.x1_m, g.laser.y1_m, g.laser.z1_m),
            (0.01, 0.02, 0.03)
        );
        assert_eq!((g.laser.x2_m, g.laser.y2_m, g.laser.z2_m), (0.1, 0.2, 0.3));
        assert_eq!(g.arm_length_m, 0.9);
    }
}
