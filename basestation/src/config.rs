//! The base station's typed configuration: one TOML file plus CLI overrides.
//! The commented defaults live in `deploy/base.toml`.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use demine_common::geo::GeoOrigin;
use demine_common::protocol::Decision;
use demine_link::ZenohSettings;
use serde::Deserialize;

use crate::auth::Account;

/// Everything the base station needs to run.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaseConfig {
    /// Name of this base station in the key space (`demine/base/{base_id}/...`).
    pub base_id: String,
    /// Address of the operators' HTTP API and dashboard.
    pub http: SocketAddr,
    /// Folder for the SQLite store and recordings.
    pub data_dir: PathBuf,
    /// Zenoh: embedded router listening on loopback by default.
    pub zenoh: ZenohSettings,
    /// WGS84 origin of the field's local frame.
    pub origin: GeoOrigin,
    /// Alarms closer than this become one target (m).
    pub merge_radius_m: f64,
    /// Decide every reconstructed target automatically (headless demos);
    /// `None` waits for an operator.
    pub auto_decision: Option<Decision>,
    /// Robot ids accepted; empty accepts any well-formed id.
    pub robots: Vec<String>,
    /// A robot with no liveliness token and no telemetry for this long is offline (s).
    pub offline_after_s: f64,
    /// Operator accounts.
    pub accounts: Vec<Account>,
}

impl Default for BaseConfig {
    fn default() -> Self {
        Self {
            base_id: "tent".into(),
            http: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: PathBuf::from("demine-data"),
            zenoh: ZenohSettings {
                mode: Some("router".into()),
                listen: vec!["tcp/127.0.0.1:7447".into()],
                ..ZenohSettings::default()
            },
            origin: GeoOrigin::default(),
            merge_radius_m: 0.5,
            auto_decision: None,
            robots: Vec::new(),
            offline_after_s: 5.0,
            accounts: Vec::new(),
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
}

impl BaseConfig {
    /// Loads a TOML file; missing keys take their defaults.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let cfg: BaseConfig = toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.to_path_buf(),
            source,
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if !demine_common::protocol::valid_robot_id(&self.base_id) {
            return Err(ConfigError::Invalid(format!(
                "base_id {:?} must be a short [A-Za-z0-9_-] name",
                self.base_id
            )));
        }
        if !(self.merge_radius_m > 0.0 && self.merge_radius_m < 10.0) {
            return Err(ConfigError::Invalid(format!(
                "merge_radius_m {} must be in (0, 10)",
                self.merge_radius_m
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn committed_example_parses() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/base.toml");
        let cfg = BaseConfig::load(&path).expect("deploy/base.toml parses");
        assert_eq!(cfg.base_id, "tent");
        assert_eq!(cfg.zenoh.mode.as_deref(), Some("router"));
    }

    #[test]
    fn unknown_keys_are_refused() {
        assert!(toml::from_str::<BaseConfig>("bse_id = \"x\"").is_err());
    }
}
