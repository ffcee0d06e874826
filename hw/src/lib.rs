//! Real hardware codecs and drivers for demine on a Clearpath Husky: ROS 2
//! messages in CDR (as zenoh-bridge-ros2dds forwards them), the Vallon VMP3
//! serial link, GNSS fixes in the field frame, and the deployment config.
//!
//! The crate knows nothing of zenoh: [`topics`] turns the config into key
//! expressions and payloads are plain CDR bytes, so the robot agent does the
//! wiring. Codecs are pure functions; only [`vmp3::reader`] (the serial port)
//! and [`config::HuskyConfig::load`] touch the outside world.
//!
//! - [`cdr`]: hand-written XCDR1 encoder/decoder and the message types.
//! - [`vmp3`]: frame parser and encoder, streaming decoder, async serial reader.
//! - [`gnss`]: `NavSatFix` to local ENU with a [`gnss::FixQuality`], heading.
//! - [`config`]: [`config::HuskyConfig`], parsed from `deploy/husky-ros2.toml`.
//! - [`topics`]: the config's topics as zenoh keys, command payload helpers.
//! - [`arm`]: sweep / lift / tilt feedback from `joint_states`, clamped commands.
//!
//! ```
//! use demine_hw::cdr::CdrMessage;
//! use demine_hw::cdr::msgs::Bool;
//!
//! let payload = Bool { data: true }.to_cdr();
//! assert_eq!(payload, [0x00, 0x01, 0x00, 0x00, 0x01]);
//! assert_eq!(Bool::from_cdr(&payload), Ok(Bool { data: true }));
//! ```

pub mod arm;
pub mod cdr;
pub mod config;
pub mod gnss;
pub mod topics;
pub mod vmp3;
