//! The Vallon VMP3 metal detector's serial link: frame codec, streaming decoder
//! and an async reader that survives the device vanishing.
//!
//! # Tare (zeroing) command
//!
//! The ISR driver sends a command that zeroes the detector, but its exact bytes
//! are **not documented** in the facts this project relies on. demine therefore
//! treats it as configuration: [`Vmp3Config::tare_command`] is sent verbatim
//! when [`reader::Vmp3Handle::tare`] is called (and on every connect if
//! [`Vmp3Config::tare_on_connect`] is set). The default, [`DEFAULT_TARE_COMMAND`]
//! (`"Z\r\n"`), is a **placeholder, not a verified VMP3 command**: check the
//! detector's manual or the original driver before relying on it. For the same
//! reason `tare_on_connect` defaults to `false`, so nothing unverified is sent
//! unless asked for.

pub mod frame;
pub mod reader;
pub mod stream;

use std::time::Duration;

use serde::{Deserialize, Deserializer, Serialize};

pub use frame::{FRAME_LEN, FrameError, Vmp3Frame};
pub use reader::{Clock, Vmp3Error, Vmp3Handle, Vmp3Sample, Vmp3Stats, spawn_reader};
pub use stream::{DecoderStats, FrameDecoder};

/// The VMP3 link's baud rate.
pub const DEFAULT_BAUD: u32 = 115_200;

/// Placeholder tare bytes; see the module docs: not a verified VMP3 command.
pub const DEFAULT_TARE_COMMAND: &[u8] = b"Z\r\n";

/// Serial settings for the VMP3 reader (the `[vmp3]` table of the Husky config).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Vmp3Config {
    /// Device path: `/dev/ttyUSB0`, a `/dev/serial/by-id/...` link, or a pty.
    pub port: String,
    pub baud: u32,
    /// Bytes that zero the detector: a TOML string (escapes such as `\r` and
    /// `\u0002` allowed; sent as UTF-8) or an array of byte values.
    #[serde(deserialize_with = "bytes_from_string_or_array")]
    pub tare_command: Vec<u8>,
    /// Send the tare command after every (re)connect.
    pub tare_on_connect: bool,
    /// First wait before reopening a vanished device; doubles up to the maximum.
    pub reconnect_initial_ms: u64,
    pub reconnect_max_ms: u64,
    /// Reopen the port when no byte arrived for this long (a wedged adapter).
    pub silence_timeout_ms: u64,
    /// Capacity of the sample channel; samples beyond it are counted and dropped.
    pub channel_capacity: usize,
}

impl Default for Vmp3Config {
    fn default() -> Self {
        Self {
            port: "/dev/ttyUSB0".into(),
            baud: DEFAULT_BAUD,
            tare_command: DEFAULT_TARE_COMMAND.to_vec(),
            tare_on_connect: false,
            reconnect_initial_ms: 200,
            reconnect_max_ms: 5_000,
            silence_timeout_ms: 2_000,
            channel_capacity: 1_024,
        }
    }
}

impl Vmp3Config {
    pub fn reconnect_initial(&self) -> Duration {
        Duration::from_millis(self.reconnect_initial_ms.max(1))
    }
    pub fn reconnect_max(&self) -> Duration {
        Duration::from_millis(self.reconnect_max_ms.max(self.reconnect_initial_ms).max(1))
    }
    pub fn silence_timeout(&self) -> Duration {
        Duration::from_millis(self.silence_timeout_ms.max(1))
    }
}

#[derive(Deserialize)]
#[serde(untagged)]
enum StringOrBytes {
    Text(String),
    Bytes(Vec<u8>),
}

fn bytes_from_string_or_array<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
    Ok(match StringOrBytes::deserialize(d)? {
        StringOrBytes::Text(s) => s.into_bytes(),
        StringOrBytes::Bytes(b) => b,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tare_command_reads_as_string_or_bytes() {
        fn check(toml_text: &str, expected: &[u8]) {
            let cfg: Vmp3Config = toml::from_str(toml_text).expect("parses");
            assert_eq!(cfg.tare_command, expected, "{toml_text}");
        }
        check("", DEFAULT_TARE_COMMAND);
        check(r#"tare_command = "T\r""#, b"T\r");
        check(r#"tare_command = "\u0002Z\u0003""#, &[2, b'Z', 3]);
        check("tare_command = [36, 0, 255]", &[36, 0, 255]);
    }
}
