//! The paper's shape scan, scripted: the robot stops every 2 cm and sweeps an
//! 80-degree arc slowly between stops with the coils about 10 cm above the
//! ground, over the scenario's first target. It drives the simulator through
//! its own actuators (commands and `step`) and reads coil positions from the
//! truth, so the samples carry the sensor's real lag, noise and drift.

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::SimError;
use crate::geojson::target_geojson;
use crate::scenario::{Scenario, bbox};
use crate::sim::Simulator;
use crate::targets::footprint;

/// One detector sample of the scan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScanSample {
    /// Coil centre in the field frame (m).
    pub x: f64,
    pub y: f64,
    /// Coil plane height above the ground below it (m).
    pub h: f64,
    /// Channel 3 (index 2) raw counts, baseline included.
    pub value: f64,
    /// Coil: 0 = left, 1 = middle, 2 = right (baselines differ per coil).
    pub coil: u8,
    pub t_s: f64,
}

/// Result of a shape scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeScan {
    /// Samples whose coil centre lies inside the window, in time order.
    pub samples: Vec<ScanSample>,
    /// Footprint of the scanned target (GeoJSON Polygon or MultiPolygon).
    pub truth: Value,
    /// Scan window (min corner, max corner) in the field frame.
    pub window: [[f64; 2]; 2],
    /// Id of the scanned target.
    pub target_id: String,
    /// Simulated duration of the scan (s).
    pub duration_s: f64,
}

/// Parameters of the scripted scan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShapeScanConfig {
    /// Advance between stops (m).
    pub step_m: f64,
    /// Total sweep arc (deg).
    pub arc_deg: f64,
    /// Sweep speed (rad/s).
    pub sweep_speed_rad_s: f64,
    /// Coil height above the ground (m).
    pub height_m: f64,
    /// Margin of the window around the target's footprint (m, each side).
    pub margin_m: f64,
}

impl Default for ShapeScanConfig {
    fn default() -> Self {
        Self {
            step_m: 0.02,
            arc_deg: 80.0,
            sweep_speed_rad_s: 0.25,
            height_m: 0.10,
            margin_m: 0.15,
        }
    }
}

/// The paper's shape scan over the scenario's first target with default settings.
pub fn scripted_shape_scan(scenario: &Scenario, seed: u64) -> Result<ShapeScan, SimError> {
    scripted_shape_scan_with(scenario, seed, &ShapeScanConfig::default())
}

/// Longest simulated time a scan may take (s).
const MAX_SCAN_S: f64 = 4000.0;

/// The shape scan with explicit settings. The robot heads along +x (the
/// scanning direction) on the line through the window centre, so the middle
/// coil's arc passes over the target.
pub fn scripted_shape_scan_with(
    scenario: &Scenario,
    seed: u64,
    cfg: &ShapeScanConfig,
) -> Result<ShapeScan, SimError> {
    let fail = |reason: String| SimError::Scan {
        scenario: scenario.name.clone(),
        reason,
    };
    let target = scenario
        .targets
        .first()
        .ok_or_else(|| fail("scenario has no target".into()))?;
    let outline: Vec<[f64; 2]> = footprint(target)
        .into_iter()
        .flat_map(|p| p.into_iter().flatten())
        .collect();
    let (lo, hi) = bbox(&outline);
    let window = [
        [lo[0] - cfg.margin_m, lo[1] - cfg.margin_m],
        [hi[0] + cfg.margin_m, hi[1] + cfg.margin_m],
    ];
    let geometry = demine_common::geometry::RobotGeometry::default();
    let lift = geometry.lift_for_height(cfg.height_m);
    let radial = geometry.arm_length_m * lift.cos();
    let half_arc = (cfg.arc_deg / 2.0).to_radians().min(geometry.sweep_max_rad);
    let cy = 0.5 * (window[0][1] + window[1][1]);
    let pivot_start = window[0][0] - radial;
    let pivot_end = window[1][0] - radial * half_arc.cos();
    let stops = ((pivot_end - pivot_start) / cfg.step_m).ceil().max(0.0) as usize + 1;
    let mut start = scenario.clone();
    start.robot_start = demine_common::geometry::Pose2 {
        x_m: pivot_start - geometry.arm_base_x_m,
        y_m: cy,
        yaw_rad: 0.0,
    };
    let mut sim = Simulator::with_geometry(&start, seed, geometry)?;
    sim.set_laser_enabled(false);
    sim.set_lift_target(lift);
    let mut samples = Vec::new();
    let inside = |x: f64, y: f64| {
        x >= window[0][0] && x <= window[1][0] && y >= window[0][1] && y <= window[1][1]
    };
    // One control tick: land exactly on the next detector instant, then record.
    let tick = |sim: &mut Simulator, samples: &mut Vec<ScanSample>| -> Result<(), SimError> {
        let t = sim.time_s();
        let next = ((t * 30.0 + 1e-6).floor() + 1.0) / 30.0;
        sim.step(next - t);
        let truth = sim.truth();
        for r in sim.drain_detector() {
            if (r.t_s - sim.time_s()).abs() > 1e-6 {
                continue;
            }
            let (x, y, h) = truth.coils[usize::from(r.coil.min(2))];
            if inside(x, y) {
                samples.push(ScanSample {
                    x,
                    y,
                    h,
                    value: f64::from(r.counts[2]),
                    coil: r.coil,
                    t_s: r.t_s,
                });
            }
        }
        if sim.time_s() > MAX_SCAN_S {
            return Err(fail(format!("scan did not finish within {MAX_SCAN_S} s")));
        }
        Ok(())
    };
    let accel = 0.8 * geometry.sweep_max_accel_rad_s2;
    let sweep_to =
        |sim: &mut Simulator, samples: &mut Vec<ScanSample>, goal: f64| -> Result<(), SimError> {
            loop {
                let err = goal - sim.joints().sweep_rad;
                if err.abs() < 0.008 {
                    sim.set_sweep_velocity(0.0);
                    for _ in 0..3 {
                        tick(sim, samples)?;
                    }
                    return Ok(());
                }
                let v = err.signum()
                    * cfg
                        .sweep_speed_rad_s
                        .min((2.0 * accel * err.abs()).sqrt())
                        .max(0.02);
                sim.set_sweep_velocity(v);
                tick(sim, samples)?;
            }
        };
    let mut side = -1.0;
    sweep_to(&mut sim, &mut samples, side * half_arc)?;
    for k in 0..stops {
        if k > 0 {
            let goal_x = pivot_start + k as f64 * cfg.step_m - geometry.arm_base_x_m;
            loop {
                let pose = sim.truth().pose;
                let err = goal_x - pose.x_m;
                if err.abs() < 0.002 && sim.odom().v_mps.abs() < 0.003 {
                    sim.set_base_command(0.0, 0.0);
                    break;
                }
                let v = (2.0 * err).clamp(-0.08, 0.08);
                let w = (-2.0 * pose.yaw_rad).clamp(-0.2, 0.2);
                sim.set_base_command(v, w);
                tick(&mut sim, &mut samples)?;
            }
        }
        side = -side;
        sweep_to(&mut sim, &mut samples, side * half_arc)?;
    }
    Ok(ShapeScan {
        samples,
        truth: target_geojson(target),
        window,
        target_id: target.id.clone(),
        duration_s: sim.time_s(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{builtin_scenario_names, load_scenario};

    #[test]
    fn shape_scan_works_for_every_seed_scenario() -> Result<(), SimError> {
        for name in builtin_scenario_names()
            .into_iter()
            .filter(|n| n.starts_with("seed-"))
        {
            let s = load_scenario(name)?;
            let scan = scripted_shape_scan(&s, 7)?;
            assert!(
                scan.samples.len() > 3000,
                "{name}: only {} samples",
                scan.samples.len()
            );
            for coil in 0..3u8 {
                assert!(
                    scan.samples.iter().any(|p| p.coil == coil),
                    "{name}: coil {coil} missing"
                );
            }
            let hs: Vec<f64> = scan.samples.iter().map(|p| p.h).collect();
            let mean_h = hs.iter().sum::<f64>() / hs.len() as f64;
            assert!(
                (mean_h - 0.10).abs() < 0.01,
                "{name}: mean coil height {mean_h}"
            );
            // The middle coil passes over the target: its channel 3 rises well above its baseline.
            let base = f64::from(crate::detector::BASELINES[1][2]);
            let peak = scan
                .samples
                .iter()
                .filter(|p| p.coil == 1)
                .map(|p| p.value - base)
                .fold(f64::MIN, f64::max);
            assert!(peak > 1000.0, "{name}: middle-coil peak {peak}");
            // The samples cover the window on a fine grid (2 cm steps).
            let mut cells = std::collections::HashSet::new();
            for p in &scan.samples {
                cells.insert(((p.x / 0.04).floor() as i64, (p.y / 0.04).floor() as i64));
            }
            let w = scan.window;
            let total = ((w[1][0] - w[0][0]) / 0.04).ceil() * ((w[1][1] - w[0][1]) / 0.04).ceil();
            let cover = cells.len() as f64 / total;
            assert!(cover > 0.9, "{name}: window coverage {cover}");
            assert!(scan.truth["type"].is_string());
        }
        Ok(())
    }
}
