//! The robot agent's typed configuration: a TOML file (see `deploy/robot.toml`
//! for the simulator, `deploy/husky-ros2.toml` for the real Husky) plus CLI
//! overrides.
//!
//! A file with `backend = "husky-ros2"` is a deployment file: its Husky tables
//! (`[ros]`, `[topics]`, ... see `demine_hw::config::HuskyConfig::TABLES`) go to
//! `demine_hw`, the rest is the agent's [`RobotConfig`]. The robot's geometry
//! and field origin then come from the Husky tables only.

use std::path::{Path, PathBuf};

use demine_common::geo::GeoOrigin;
use demine_common::geometry::RobotGeometry;
use demine_hw::config::HuskyConfig;
use demine_link::ZenohSettings;
use serde::Deserialize;

use crate::core::AgentConfig;

/// Everything the robot agent needs.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    /// Which hardware the agent drives.
    pub backend: BackendKind,
    /// This robot's id in the key space (`demine/robot/{robot_id}/...`).
    pub robot_id: String,
    /// Zenoh: a client of the base station's router by default.
    pub zenoh: ZenohSettings,
    /// WGS84 origin of the field's local frame (for telemetry lat/lon).
    pub origin: GeoOrigin,
    /// Control loop rate (Hz); the lift PI runs at this rate.
    pub control_hz: f64,
    /// Telemetry rate (Hz).
    pub telemetry_hz: f64,
    /// Detector batches are published this often (s).
    pub batch_period_s: f64,
    /// Folder of the durable spool of unacknowledged samples and mission state.
    pub spool_dir: Option<PathBuf>,
    /// Simulator backend settings.
    pub sim: SimSettings,
    /// Dimensions and limits of the robot.
    pub geometry: RobotGeometry,
    /// Mission, control and alarm settings of the agent's cores.
    pub agent: AgentConfig,
}

/// The hardware backends the binary can build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BackendKind {
    /// `demine_sim` in process (`[sim]`).
    #[default]
    Sim,
    /// A Clearpath Husky on ROS 2 through zenoh-bridge-ros2dds, and a VMP3 on a
    /// serial port (the Husky tables of the same file).
    HuskyRos2,
}

/// A loaded config file: the agent's settings and, for the Husky, the
/// hardware's.
#[derive(Debug, Clone)]
pub struct Deployment {
    pub robot: RobotConfig,
    pub husky: Option<HuskyConfig>,
}

/// The simulated world the default backend runs.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimSettings {
    /// Built-in scenario name or TOML file.
    pub scenario: String,
    pub seed: u64,
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            scenario: "demo-minefield".into(),
            seed: 1,
        }
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            backend: BackendKind::Sim,
            robot_id: "husky-1".into(),
            zenoh: ZenohSettings {
                mode: Some("client".into()),
                connect: vec!["tcp/127.0.0.1:7447".into()],
                ..ZenohSettings::default()
            },
            origin: GeoOrigin::default(),
            control_hz: 100.0,
            telemetry_hz: 10.0,
            batch_period_s: 0.1,
            spool_dir: None,
            sim: SimSettings::default(),
            geometry: RobotGeometry::default(),
            agent: AgentConfig::default(),
        }
    }
}

/// Why a config could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("reading {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("parsing {path}: {source}")]
    Parse {
        path: PathBuf,
        source: toml::de::Error,
    },
    #[error("invalid config: {0}")]
    Invalid(String),
    #[error(transparent)]
    Husky(#[from] demine_hw::config::ConfigError),
}

impl Deployment {
    /// Reads any robot config file: a simulator config or a Husky deployment.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses the text of a config file; `path` names it in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let parse_err = |source| ConfigError::Parse {
            path: path.to_path_buf(),
            source,
        };
        let table: toml::Table = toml::from_str(text).map_err(parse_err)?;
        let husky_backend = table.get("backend").and_then(|v| v.as_str()) == Some("husky-ros2");
        if !husky_backend {
            let robot: RobotConfig = toml::Value::Table(table).try_into().map_err(parse_err)?;
            robot.validate()?;
            return Ok(Self { robot, husky: None });
        }
        let (husky, rest) = HuskyConfig::split_deployment(table, &path.display().to_string())?;
        for (key, home) in [
            ("geometry", "[frames] and [limits]"),
            ("origin", "[field.origin]"),
            ("sim", "nowhere: the Husky is not simulated"),
        ] {
            if rest.contains_key(key) {
                return Err(ConfigError::Invalid(format!(
                    "`{key}` does not belong in a husky-ros2 file: it is set in {home}"
                )));
            }
        }
        let mut robot: RobotConfig = toml::Value::Table(rest).try_into().map_err(parse_err)?;
        robot.geometry = husky.robot_geometry();
        robot.origin = husky.field.origin;
        robot.validate()?;
        Ok(Self {
            robot,
            husky: Some(husky),
        })
    }
}

impl RobotConfig {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let cfg: RobotConfig = toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.to_path_buf(),
            source,
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if !demine_common::protocol::valid_robot_id(&self.robot_id) {
            return Err(ConfigError::Invalid(format!(
                "robot_id {:?} must be a short [A-Za-z0-9_-] name",
                self.robot_id
            )));
        }
        if !(self.control_hz >= 100.0 && self.control_hz <= 2000.0) {
            return Err(ConfigError::Invalid(format!(
                "control_hz {} must be in [100, 2000]: the lift PI needs 100 Hz",
                self.control_hz
            )));
        }
        if !(self.telemetry_hz > 0.0 && self.telemetry_hz <= 100.0) {
            return Err(ConfigError::Invalid(format!(
                "telemetry_hz {} must be in (0, 100]",
                self.telemetry_hz
            )));
        }
        if !(self.batch_period_s > 0.0 && self.batch_period_s <= 5.0) {
            return Err(ConfigError::Invalid(format!(
                "batch_period_s {} must be in (0, 5]",
                self.batch_period_s
            )));
        }
        Ok(())
    }
}
