//! Typed errors of the simulator: loading scenarios and building a world from them.

use std::path::PathBuf;

/// Everything that can go wrong when loading a scenario or building a simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The name is neither a built-in scenario nor an existing file.
    #[error("unknown scenario {name:?}: not a built-in name ({known}) and no such file")]
    UnknownScenario { name: String, known: String },
    /// A scenario file could not be read.
    #[error("reading scenario file {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A scenario file is not valid scenario TOML.
    #[error("parsing scenario file {path}")]
    Parse {
        path: PathBuf,
        #[source]
        source: Box<toml::de::Error>,
    },
    /// A scenario could not be written as TOML.
    #[error("writing scenario {name:?} as TOML")]
    Serialize {
        name: String,
        #[source]
        source: toml::ser::Error,
    },
    /// The scenario parsed but describes something the simulator cannot build.
    #[error("invalid scenario {scenario:?}: {reason}")]
    Invalid { scenario: String, reason: String },
    /// The scripted shape scan could not complete.
    #[error("shape scan of scenario {scenario:?} failed: {reason}")]
    Scan { scenario: String, reason: String },
}
