//! Data model, wire protocol, key space and geometry shared by the demine robot
//! agent and base station.
//!
//! This crate knows nothing of tokio, zenoh, axum or SQLite: it is plain data and
//! pure functions, so both sides and every test can rely on it.

pub mod coverage;
pub mod frames;
pub mod geo;
pub mod geometry;
pub mod keys;
pub mod protocol;
