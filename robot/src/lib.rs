//! The demine robot agent: sweeps a field with a metal detector on a 2-DoF arm,
//! keeps the head close to the ground, raises alarms, makes dense shape scans
//! and obeys the base station's decisions.
//!
//! - [`core`]: the pure cores (terrain profile, arm control, coverage planning,
//!   alarm detection, the mission state machine); no I/O;
//! - [`hardware`]: the backend trait and the simulator backend;
//! - [`husky`]: the real backend, a Husky on ROS 2 over zenoh and a VMP3 on serial;
//! - [`runtime`]: the async shell that moves data between hardware, core and zenoh;
//! - [`config`]: the typed TOML configuration;
//! - [`spool`]: the durable spool of unacknowledged samples and the mission;
//! - [`shape_scan`]: the agent's shape scan over a simulated target (`demine simulate`).

pub mod config;
pub mod core;
pub mod hardware;
pub mod husky;
pub mod runtime;
pub mod shape_scan;
pub mod spool;
