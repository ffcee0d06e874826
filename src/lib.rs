//! The all-in-one `demine` CLI as a library: the demo that runs a base station
//! and simulated robots over zenoh, the mission report, and the file-level
//! commands (`simulate`, `reconstruct`, `scenarios`), and `replay` of a base
//! station's MCAP recording. `src/main.rs` only
//! parses flags and maps errors to exit codes.

pub mod demo;
pub mod files;
pub mod replay;
pub mod report;
