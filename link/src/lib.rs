//! Zenoh plumbing shared by every demine binary: one place that turns CLI flags
//! and a TOML file into a [`zenoh::Config`], and typed publish/decode helpers so
//! every payload is CBOR with the `application/cbor` encoding.
//!
//! ```no_run
//! # async fn demo() -> Result<(), demine_link::LinkError> {
//! use demine_link::ZenohSettings;
//! let settings = ZenohSettings { mode: Some("client".into()), connect: vec!["tcp/127.0.0.1:7447".into()], ..Default::default() };
//! let session = demine_link::open(&settings).await?;
//! # drop(session); Ok(()) }
//! ```

use std::path::PathBuf;

use demine_common::protocol::{self, DecodeError, Message};
use serde::Deserialize;
use zenoh::bytes::Encoding;

/// What can go wrong setting up or using a zenoh link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("zenoh mode {0:?} is not one of router, peer, client")]
    BadMode(String),
    #[error("invalid zenoh endpoint {endpoint:?}: {reason}")]
    BadEndpoint { endpoint: String, reason: String },
    #[error("zenoh config file {path}: {reason}")]
    ConfigFile { path: PathBuf, reason: String },
    #[error("zenoh config key {key}: {reason}")]
    ConfigKey { key: &'static str, reason: String },
    #[error("opening the zenoh session failed: {0}")]
    Open(String),
    #[error("zenoh {op} on {key} failed: {reason}")]
    Io {
        op: &'static str,
        key: String,
        reason: String,
    },
}

/// Zenoh settings as they appear under `[zenoh]` in a demine TOML config.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohSettings {
    /// `router`, `peer` or `client`; `None` keeps the binary's default.
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Multicast and gossip scouting; off by default so loopback and field
    /// links only use the endpoints given.
    pub scouting: bool,
    /// A native zenoh JSON5 config (TLS, access control, ...) to start from.
    pub config_file: Option<PathBuf>,
}

/// Zenoh flags every demine binary accepts; they override the TOML file.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh mode: router, peer or client.
    #[arg(long = "zenoh-mode")]
    pub mode: Option<String>,
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long = "connect")]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable).
    #[arg(long = "zenoh-listen")]
    pub listen: Vec<String>,
    /// Native zenoh JSON5 configuration file (TLS, access control).
    #[arg(long = "zenoh-config")]
    pub config_file: Option<PathBuf>,
    /// Enable multicast/gossip scouting (off by default).
    #[arg(long = "zenoh-scouting")]
    pub scouting: bool,
}

impl ZenohSettings {
    /// Applies command-line flags over these settings: flags win.
    pub fn with_args(mut self, args: &ZenohArgs) -> Self {
        if args.mode.is_some() {
            self.mode = args.mode.clone();
        }
        if !args.connect.is_empty() {
            self.connect = args.connect.clone();
        }
        if !args.listen.is_empty() {
            self.listen = args.listen.clone();
        }
        if args.config_file.is_some() {
            self.config_file = args.config_file.clone();
        }
        self.scouting |= args.scouting;
        self
    }

    /// Builds the zenoh configuration these settings describe.
    pub fn to_config(&self) -> Result<zenoh::Config, LinkError> {
        let mut cfg = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| LinkError::ConfigFile {
                path: path.clone(),
                reason: e.to_string(),
            })?,
            None => zenoh::Config::default(),
        };
        if let Some(mode) = &self.mode {
            if !matches!(mode.as_str(), "router" | "peer" | "client") {
                return Err(LinkError::BadMode(mode.clone()));
            }
            set(&mut cfg, "mode", &json_str(mode))?;
        }
        for e in self.connect.iter().chain(&self.listen) {
            check_endpoint(e)?;
        }
        if !self.connect.is_empty() {
            set(&mut cfg, "connect/endpoints", &json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut cfg, "listen/endpoints", &json_list(&self.listen))?;
        }
        if self.config_file.is_none() {
            // A radio link comes back within a second or two; the default
            // back-off (up to 4 s between tries) would leave a robot paused
            // that long after its base station is reachable again. A native
            // config file keeps whatever it says.
            set(&mut cfg, "connect/retry", RECONNECT_RETRY)?;
        }
        if !self.scouting {
            set(&mut cfg, "scouting/multicast/enabled", "false")?;
            set(&mut cfg, "scouting/gossip/enabled", "false")?;
        }
        Ok(cfg)
    }
}

fn check_endpoint(e: &str) -> Result<(), LinkError> {
    let bad = |reason: &str| LinkError::BadEndpoint {
        endpoint: e.to_string(),
        reason: reason.to_string(),
    };
    let (proto, addr) = e
        .split_once('/')
        .ok_or_else(|| bad("expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"))?;
    if proto.is_empty() || addr.is_empty() {
        return Err(bad("expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"));
    }
    if matches!(proto, "tcp" | "udp" | "tls" | "quic") && !addr.contains(':') {
        return Err(bad("address needs a port"));
    }
    Ok(())
}

fn set(cfg: &mut zenoh::Config, key: &'static str, json: &str) -> Result<(), LinkError> {
    cfg.insert_json5(key, json)
        .map_err(|e| LinkError::ConfigKey {
            key,
            reason: e.to_string(),
        })
}

/// How often a lost connection is retried: 250 ms, doubling up to 1 s.
const RECONNECT_RETRY: &str =
    "{ period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2 }";

fn json_str(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

fn json_list(items: &[String]) -> String {
    let inner: Vec<String> = items.iter().map(|s| json_str(s)).collect();
    format!("[{}]", inner.join(","))
}

/// Opens a zenoh session from settings.
pub async fn open(settings: &ZenohSettings) -> Result<zenoh::Session, LinkError> {
    let cfg = settings.to_config()?;
    zenoh::open(cfg)
        .await
        .map_err(|e| LinkError::Open(e.to_string()))
}

/// The encoding every demine payload carries.
pub fn cbor() -> Encoding {
    Encoding::APPLICATION_CBOR
}

/// Publishes one message on a key, CBOR-encoded, as a one-shot put.
pub async fn put(session: &zenoh::Session, key: &str, msg: &Message) -> Result<(), LinkError> {
    session
        .put(key, protocol::encode(msg))
        .encoding(cbor())
        .await
        .map_err(|e| LinkError::Io {
            op: "put",
            key: key.to_string(),
            reason: e.to_string(),
        })
}

/// Decodes a received sample's payload into a message.
pub fn decode_sample(sample: &zenoh::sample::Sample) -> Result<Message, DecodeError> {
    let bytes = sample.payload().to_bytes();
    protocol::decode(&bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(settings: ZenohSettings, key: &str, expected: &str) {
        let cfg = settings.to_config().expect("valid settings");
        assert_eq!(cfg.get_json(key).expect("key present"), expected, "{key}");
    }

    #[test]
    fn settings_become_zenoh_config() {
        let s = ZenohSettings {
            mode: Some("router".into()),
            listen: vec!["tcp/127.0.0.1:7447".into()],
            ..Default::default()
        };
        check(s.clone(), "mode", "\"router\"");
        check(s.clone(), "listen/endpoints", "[\"tcp/127.0.0.1:7447\"]");
        check(s, "scouting/multicast/enabled", "false");
        let c = ZenohSettings {
            mode: Some("client".into()),
            connect: vec!["tcp/127.0.0.1:9".into()],
            ..Default::default()
        };
        check(c, "connect/endpoints", "[\"tcp/127.0.0.1:9\"]");
    }

    #[test]
    fn flags_override_toml() {
        let toml_text = "mode = \"peer\"\nconnect = [\"tcp/10.0.0.1:7447\"]\n";
        let from_file: ZenohSettings = toml::from_str(toml_text).expect("toml");
        let args = ZenohArgs {
            connect: vec!["tcp/127.0.0.1:7000".into()],
            ..Default::default()
        };
        let merged = from_file.with_args(&args);
        assert_eq!(merged.mode.as_deref(), Some("peer"));
        assert_eq!(merged.connect, vec!["tcp/127.0.0.1:7000".to_string()]);
    }

    #[test]
    fn bad_settings_are_clear_errors() {
        let bad_mode = ZenohSettings {
            mode: Some("boss".into()),
            ..Default::default()
        };
        assert!(matches!(bad_mode.to_config(), Err(LinkError::BadMode(_))));
        let bad_ep = ZenohSettings {
            connect: vec!["127.0.0.1:7447".into()],
            ..Default::default()
        };
        assert!(matches!(
            bad_ep.to_config(),
            Err(LinkError::BadEndpoint { .. })
        ));
        let no_port = ZenohSettings {
            listen: vec!["tcp/localhost".into()],
            ..Default::default()
        };
        assert!(matches!(
            no_port.to_config(),
            Err(LinkError::BadEndpoint { .. })
        ));
    }
}
