//! Deterministic simulator of the demining robot (a Clearpath Husky with a
//! two-joint arm carrying a three-coil VMP3-like metal detector and a tilting
//! laser), its sensors and a minefield.
//!
//! The crate is a pure library: no threads, no I/O beyond reading scenario
//! files, no wall clock. Time advances only through [`Simulator::step`], and a
//! run is reproducible from its scenario and seed.
//!
//! ```
//! use demine_sim::{load_scenario, Simulator};
//!
//! let scenario = load_scenario("seed-L-45")?;
//! let mut sim = Simulator::new(&scenario, 42)?;
//! sim.set_base_command(0.2, 0.0);
//! sim.step(0.5);
//! let readings = sim.drain_detector();
//! assert_eq!(readings.len(), 3 * 16); // 30 Hz x 3 coils, t = 0 included
//! # Ok::<(), demine_sim::SimError>(())
//! ```
//!
//! Modules: `scenario` (serde world description, `load_scenario`), `builtin`
//! (the paper's cases and a demo field), `terrain` (height maps and ray
//! casting), `targets` (target elements and footprints), `coil` (the loop
//! field), `detector` (the VMP3 model), `laser` (the tilting scanner and the
//! paper's eqs. 1-3), `sim` (the simulator), `scan` (the scripted shape scan),
//! `geojson` (ground truth export), `calibration` (comparison with the real
//! VMP3 recordings). See `sim/README.md` for the model and its calibration.

// Loops over the three channels and coordinates index several arrays at once.
#![allow(clippy::needless_range_loop)]

pub mod builtin;
pub mod calibration;
pub mod coil;
pub mod detector;
pub mod error;
pub mod geojson;
pub mod laser;
mod noise;
pub mod scan;
pub mod scenario;
pub mod sim;
pub mod targets;
pub mod terrain;

pub use detector::DetectorReading;
pub use error::SimError;
pub use geojson::{target_geojson, truth_feature_collection, truth_geojson};
pub use laser::LaserScan;
pub use scan::{
    ScanSample, ShapeScan, ShapeScanConfig, scripted_shape_scan, scripted_shape_scan_with,
};
pub use scenario::{
    ClusterPart, Material, Scenario, SensorSpec, Shape, SoilSpec, Surface, TargetKind, TargetSpec,
    TerrainSpec, builtin_scenario_names, load_scenario,
};
pub use sim::{GnssFix, JointReadings, Odom, Simulator, Truth};
