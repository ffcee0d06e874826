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
    /// The SQLite store file; `None` is `{data_dir}/base.sqlite`.
    pub db: Option<PathBuf>,
    /// Zenoh: embedded router listening on loopback by default.
    pub zenoh: ZenohSettings,
    /// WGS84 origin of the field's local frame.
    pub origin: GeoOrigin,
    /// Alarms closer than this become one target (m).
    pub merge_radius_m: f64,
    /// An alarm this close to a target's reconstructed outline joins that target
    /// however far it is from the target's alarms (m): an object larger than the
    /// merge radius (a wire loop, a UXO met from two sides) is one target. 0: off.
    pub outline_merge_m: f64,
    /// Decide every reconstructed target automatically (headless demos);
    /// `None` waits for an operator.
    pub auto_decision: Option<Decision>,
    /// Robot ids accepted; empty accepts any well-formed id.
    pub robots: Vec<String>,
    /// A robot with no liveliness token and no telemetry for this long is offline (s).
    pub offline_after_s: f64,
    /// Operator accounts.
    pub accounts: Vec<Account>,
    /// Which reconstruction turns a completed scan into a shape.
    pub recon_method: ReconMethod,
    /// MCAP recording of every raw stream received.
    pub recording: RecordingConfig,
}

/// The reconstruction method, as configs and the CLI name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReconMethod {
    /// The measured best: the sparse non-negative deconvolution with its sheet prior,
    /// then, on every shape but a bar, strip primitives, kept where they fit better
    /// (an E's middle bar). The base station decides on the sheet estimate first
    /// (milliseconds) and stores the strips' drawing after it (up to seconds).
    #[default]
    Best,
    /// The paper's Wiener filter.
    Wiener,
    /// As `Best`, with the strips tried on bars too.
    Strips,
}

impl ReconMethod {
    pub fn as_str(self) -> &'static str {
        match self {
            ReconMethod::Best => "best",
            ReconMethod::Wiener => "wiener",
            ReconMethod::Strips => "strips",
        }
    }

    /// The reconstruction settings this name stands for.
    pub fn config(self) -> demine_recon::ReconConfig {
        use demine_recon::{Method, ReconConfig, StripPrior};
        match self {
            ReconMethod::Best => ReconConfig::with_method(Method::Best),
            ReconMethod::Wiener => ReconConfig {
                strips: None,
                ..ReconConfig::with_method(Method::PaperWiener)
            },
            ReconMethod::Strips => ReconConfig {
                strips: Some(StripPrior::default()),
                ..ReconConfig::with_method(Method::Best)
            },
        }
    }
}

impl std::str::FromStr for ReconMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "best" => Ok(ReconMethod::Best),
            "wiener" => Ok(ReconMethod::Wiener),
            "strips" => Ok(ReconMethod::Strips),
            other => Err(format!(
                "unknown method {other:?}: use best, wiener or strips"
            )),
        }
    }
}

/// `[recording]`: MCAP files of everything the base station receives.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordingConfig {
    /// Record at all.
    pub enabled: bool,
    /// Folder of the recordings; `None` is `{data_dir}/recordings`.
    pub dir: Option<PathBuf>,
    /// The open chunk is written out at least this often (s): a crash loses
    /// at most this much.
    pub flush_interval_s: f64,
    /// A chunk is also closed once it holds this many bytes (KiB).
    pub chunk_kib: u64,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: None,
            flush_interval_s: 1.0,
            chunk_kib: 1024,
        }
    }
}
impl Default for BaseConfig {
    fn default() -> Self {
        Self {
            base_id: "tent".into(),
            http: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: PathBuf::from("demine-data"),
            db: None,
            zenoh: ZenohSettings {
                mode: Some("router".into()),
                listen: vec!["tcp/127.0.0.1:7447".into()],
                ..ZenohSettings::default()
            },
            origin: GeoOrigin::default(),
            merge_radius_m: 0.5,
            outline_merge_m: 0.3,
            auto_decision: None,
            robots: Vec::new(),
            offline_after_s: 5.0,
            accounts: Vec::new(),
            recon_method: ReconMethod::Best,
            recording: RecordingConfig::default(),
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

    /// Where the SQLite store lives.
    pub fn db_path(&self) -> PathBuf {
        self.db
            .clone()
            .unwrap_or_else(|| self.data_dir.join("base.sqlite"))
    }

    /// Where recordings go.
    pub fn recording_dir(&self) -> PathBuf {
        self.recording
            .dir
            .clone()
            .unwrap_or_else(|| self.data_dir.join("recordings"))
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.recording;
        if !(r.flush_interval_s > 0.0 && r.flush_interval_s <= 60.0) {
            return Err(ConfigError::Invalid(format!(
                "recording.flush_interval_s {} must be in (0, 60]",
                r.flush_interval_s
            )));
        }
        if !(4..=65_536).contains(&r.chunk_kib) {
            return Err(ConfigError::Invalid(format!(
                "recording.chunk_kib {} must be in [4, 65536]",
                r.chunk_kib
            )));
        }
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
        if !(self.outline_merge_m >= 0.0 && self.outline_merge_m < 10.0) {
            return Err(ConfigError::Invalid(format!(
                "outline_merge_m {} must be in [0, 10)",
                self.outline_merge_m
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
        assert!(cfg.recording.enabled);
        assert_eq!(cfg.recon_method, ReconMethod::Best);
        assert_eq!(cfg.outline_merge_m, 0.3);
    }

    #[test]
    fn a_negative_outline_reach_is_refused_and_zero_turns_it_off() {
        let off: BaseConfig = toml::from_str("outline_merge_m = 0.0\n").expect("toml");
        assert!(off.validate().is_ok());
        let bad: BaseConfig = toml::from_str("outline_merge_m = -0.1\n").expect("toml");
        let err = bad.validate().expect_err("negative").to_string();
        assert!(err.contains("outline_merge_m"), "{err}");
    }

    #[test]
    fn recording_and_method_parse() {
        let cfg: BaseConfig = toml::from_str(
            "recon_method = \"wiener\"\n[recording]\nenabled = false\ndir = \"/tmp/rec\"\n",
        )
        .expect("toml");
        assert_eq!(cfg.recon_method, ReconMethod::Wiener);
        assert!(!cfg.recording.enabled);
        assert_eq!(cfg.recording_dir(), PathBuf::from("/tmp/rec"));
        assert_eq!(cfg.db_path(), PathBuf::from("demine-data/base.sqlite"));
        let bad: BaseConfig =
            toml::from_str("[recording]\nflush_interval_s = 0.0\n").expect("toml");
        assert!(bad.validate().is_err());
    }

    #[test]
    fn the_strip_method_tries_the_strips_on_bars_too_and_names_itself() {
        let cfg: BaseConfig = toml::from_str("recon_method = \"strips\"\n").expect("toml");
        assert_eq!(cfg.recon_method, ReconMethod::Strips);
        assert_eq!("strips".parse::<ReconMethod>(), Ok(ReconMethod::Strips));
        assert_eq!(ReconMethod::Strips.as_str(), "strips");
        // "strips" tries them on bars too; the best method on every shape but a bar;
        // the paper's Wiener filter not at all.
        let recon = ReconMethod::Strips.config();
        assert_eq!(recon.method, demine_recon::Method::Best);
        assert!(recon.strips.is_some_and(|s| !s.skip_elongated));
        let best = ReconMethod::Best.config();
        assert_eq!(best.method, demine_recon::Method::Best);
        assert!(best.strips.is_some_and(|s| s.skip_elongated));
        assert!(ReconMethod::Wiener.config().strips.is_none());
        let err = "stripes".parse::<ReconMethod>().expect_err("unknown");
        assert!(err.contains("best, wiener or strips"), "{err}");
    }

    #[test]
    fn unknown_keys_are_refused() {
        assert!(toml::from_str::<BaseConfig>("bse_id = \"x\"").is_err());
    }
}
