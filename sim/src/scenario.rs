//! Scenario description: the field, its terrain and soil, the buried targets and
//! the robot's start pose, as plain serde data so users can write their own TOML.
//!
//! Distances are metres, angles degrees where the field name says `_deg`.
//! The field frame is the local ENU frame of `demine_common::geometry`.

use std::path::Path;

use demine_common::geometry::Pose2;
use serde::{Deserialize, Serialize};

use crate::builtin;
use crate::error::SimError;

/// A complete simulated world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Scenario name (built-ins use it as their file stem).
    pub name: String,
    /// Free text shown to users.
    #[serde(default)]
    pub description: String,
    /// Field polygon in the field frame, counter-clockwise, not closed.
    pub field: Vec<[f64; 2]>,
    /// Pose the robot starts at.
    pub robot_start: Pose2,
    /// Terrain generator parameters.
    #[serde(default)]
    pub terrain: TerrainSpec,
    /// Soil electromagnetic background.
    #[serde(default)]
    pub soil: SoilSpec,
    /// Sensor noise figures.
    #[serde(default)]
    pub sensors: SensorSpec,
    /// Metal objects in or on the ground.
    #[serde(default)]
    pub targets: Vec<TargetSpec>,
}

/// Surface type: sets wheel slip and whether the ground is "natural".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Surface {
    /// Flat, hard, low slip.
    #[default]
    Asphalt,
    /// Natural ground: more slip.
    Natural,
}

/// Terrain generator. All features default to zero: the default is flat asphalt
/// at height 0. The terrain is generated from `seed` alone, so the world is the
/// same for every simulator seed (which drives only sensor noise and slip).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TerrainSpec {
    pub surface: Surface,
    /// Seed of the terrain features.
    pub seed: u64,
    /// Height-map cell size (m).
    pub cell_m: f64,
    /// Margin of the height map around the field's bounding box (m).
    pub margin_m: f64,
    /// Height of the ground plane at the field origin (m).
    pub base_height_m: f64,
    /// Planar slope (dz/dx, dz/dy).
    pub slope: [f64; 2],
    /// Amplitude of long-wave (about 3 m) undulation (m).
    pub undulation_m: f64,
    /// Amplitude of short-wave (about 0.15 m) roughness (m).
    pub roughness_m: f64,
    /// Number of smooth bumps, their peak height and radius range (m).
    pub bumps: u32,
    pub bump_height_m: f64,
    pub bump_radius_m: [f64; 2],
    /// Number of holes, their depth and radius range (m).
    pub holes: u32,
    pub hole_depth_m: f64,
    pub hole_radius_m: [f64; 2],
    /// Number of loose stones and their diameter range (m). Stones are hard:
    /// the head touches them; the base rolls over them.
    pub stones: u32,
    pub stone_size_m: [f64; 2],
    /// Share of the area covered by vegetation (0..1), its height (m) and the
    /// probability that a laser beam returns from its top rather than the ground.
    pub vegetation_cover: f64,
    pub vegetation_height_m: f64,
    pub vegetation_density: f64,
}

impl Default for TerrainSpec {
    fn default() -> Self {
        Self {
            surface: Surface::Asphalt,
            seed: 1,
            cell_m: 0.02,
            margin_m: 3.0,
            base_height_m: 0.0,
            slope: [0.0, 0.0],
            undulation_m: 0.0,
            roughness_m: 0.0,
            bumps: 0,
            bump_height_m: 0.0,
            bump_radius_m: [0.2, 0.8],
            holes: 0,
            hole_depth_m: 0.0,
            hole_radius_m: [0.1, 0.3],
            stones: 0,
            stone_size_m: [0.02, 0.08],
            vegetation_cover: 0.0,
            vegetation_height_m: 0.0,
            vegetation_density: 0.7,
        }
    }
}

/// Soil background. Non-magnetic by default.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SoilSpec {
    /// Volume magnetic susceptibility (SI). Typical soils 1e-5..1e-3; 0 = none.
    pub susceptibility_si: f64,
}

/// Sensor noise figures. Defaults follow the hardware the paper used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorSpec {
    /// GNSS update rate (Hz), position noise when RTK-fixed and when floating (m),
    /// heading noise (rad) and the mean rate of RTK outages (per hour).
    pub gnss_rate_hz: f64,
    pub gnss_sigma_m: f64,
    pub gnss_float_sigma_m: f64,
    pub gnss_heading_sigma_rad: f64,
    pub rtk_outages_per_hour: f64,
    /// Laser range noise (m) and dropout probability per beam.
    pub laser_sigma_m: f64,
    pub laser_dropout: f64,
    /// Multipliers of the detector's noise and drift (1 = calibrated values).
    pub detector_noise_scale: f64,
    pub detector_drift_scale: f64,
}

impl Default for SensorSpec {
    fn default() -> Self {
        Self {
            gnss_rate_hz: 5.0,
            gnss_sigma_m: 0.01,
            gnss_float_sigma_m: 0.3,
            gnss_heading_sigma_rad: 0.003,
            rtk_outages_per_hour: 0.0,
            laser_sigma_m: 0.015,
            laser_dropout: 0.01,
            detector_noise_scale: 1.0,
            detector_drift_scale: 1.0,
        }
    }
}

/// What a target is, for ground truth and scoring.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetKind {
    Mine,
    Uxo,
    Clutter,
}

/// Target material; sets conductivity and permeability factors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Material {
    /// Galvanised / mild steel: ferromagnetic, modest conductivity.
    Steel,
    /// Copper: non-magnetic, high conductivity.
    Copper,
    /// Aluminium: non-magnetic, good conductivity.
    Aluminium,
}

/// One metal object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    pub id: String,
    pub kind: TargetKind,
    pub material: Material,
    /// Position of the shape's origin (the centre of its bounding box) in the field frame.
    pub x_m: f64,
    pub y_m: f64,
    /// Depth of the object's top below the local ground (0 = lying on the surface).
    #[serde(default)]
    pub depth_m: f64,
    /// Rotation of the shape's x axis from the field's x axis, counter-clockwise.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Tilt of the shape's x axis below the horizontal (for cylinders and plates).
    #[serde(default)]
    pub dip_deg: f64,
    pub shape: Shape,
}

/// Geometry of a target in its own frame (x along the shape's main axis).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    /// Flat strips laid along polylines (centre lines), e.g. the paper's I, L, C, E.
    Strips {
        width_m: f64,
        thickness_m: f64,
        polylines: Vec<Vec<[f64; 2]>>,
    },
    /// A thin round wire along a polyline, closed back to its start if `closed`
    /// (geometrically only: the ends are not joined electrically).
    Wire {
        diameter_m: f64,
        closed: bool,
        points: Vec<[f64; 2]>,
    },
    /// A flat rectangular plate.
    Plate {
        length_m: f64,
        width_m: f64,
        thickness_m: f64,
    },
    /// A flat disc.
    Disc { diameter_m: f64, thickness_m: f64 },
    /// A sphere, solid when `shell_m` is 0.
    Sphere {
        diameter_m: f64,
        #[serde(default)]
        shell_m: f64,
    },
    /// A cylinder with its axis along the shape's x, solid when `wall_m` is 0.
    Cylinder {
        diameter_m: f64,
        length_m: f64,
        #[serde(default)]
        wall_m: f64,
    },
    /// A cluster of small solid spheres (fragments), positions relative to the origin.
    Cluster { parts: Vec<ClusterPart> },
}

/// One fragment of a cluster.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClusterPart {
    pub dx_m: f64,
    pub dy_m: f64,
    /// Extra depth below the cluster's depth.
    #[serde(default)]
    pub dz_m: f64,
    pub diameter_m: f64,
}

impl Scenario {
    /// Parses a scenario from TOML text; `origin` names the text in errors.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Self, SimError> {
        let scenario: Scenario = toml::from_str(text).map_err(|e| SimError::Parse {
            path: origin.to_path_buf(),
            source: Box::new(e),
        })?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// Writes the scenario as TOML.
    pub fn to_toml(&self) -> Result<String, SimError> {
        toml::to_string(self).map_err(|e| SimError::Serialize {
            name: self.name.clone(),
            source: e,
        })
    }

    /// Checks the values the simulator relies on.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |reason: String| {
            Err(SimError::Invalid {
                scenario: self.name.clone(),
                reason,
            })
        };
        if self.field.len() < 3 {
            return bad(format!(
                "field polygon needs at least 3 corners, has {}",
                self.field.len()
            ));
        }
        if self.field.iter().flatten().any(|v| !v.is_finite()) {
            return bad("field polygon has a non-finite coordinate".into());
        }
        let t = &self.terrain;
        if !(t.cell_m >= 0.005 && t.cell_m <= 0.5) {
            return bad(format!("terrain.cell_m {} outside 0.005..0.5", t.cell_m));
        }
        if !(t.margin_m >= 0.0 && t.margin_m <= 50.0) {
            return bad(format!("terrain.margin_m {} outside 0..50", t.margin_m));
        }
        let (w, h) = field_extent(&self.field);
        let cells = ((w + 2.0 * t.margin_m) / t.cell_m) * ((h + 2.0 * t.margin_m) / t.cell_m);
        if cells > 2.0e7 {
            return bad(format!(
                "terrain height map would have {cells:.0} cells (max 2e7)"
            ));
        }
        for (name, v) in [
            ("vegetation_cover", t.vegetation_cover),
            ("vegetation_density", t.vegetation_density),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("terrain.{name} {v} outside 0..1"));
            }
        }
        for r in [t.bump_radius_m, t.hole_radius_m, t.stone_size_m] {
            if !(r[0] > 0.0 && r[1] >= r[0]) {
                return bad(format!("terrain range {r:?} must be positive and ordered"));
            }
        }
        if !(self.sensors.gnss_rate_hz > 0.0 && self.sensors.gnss_rate_hz <= 100.0) {
            return bad(format!(
                "sensors.gnss_rate_hz {} outside (0, 100]",
                self.sensors.gnss_rate_hz
            ));
        }
        if !(0.0..1.0).contains(&self.sensors.laser_dropout) {
            return bad(format!(
                "sensors.laser_dropout {} outside 0..1",
                self.sensors.laser_dropout
            ));
        }
        for target in &self.targets {
            if let Err(reason) = target.check() {
                return bad(format!("target {:?}: {reason}", target.id));
            }
        }
        Ok(())
    }
}

impl TargetSpec {
    fn check(&self) -> Result<(), String> {
        let positive = |name: &str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(format!("{name} must be positive, is {v}"))
            }
        };
        if !(self.depth_m >= 0.0 && self.depth_m < 5.0) {
            return Err(format!("depth_m {} outside 0..5", self.depth_m));
        }
        match &self.shape {
            Shape::Strips {
                width_m,
                thickness_m,
                polylines,
            } => {
                positive("width_m", *width_m)?;
                positive("thickness_m", *thickness_m)?;
                if polylines.is_empty() || polylines.iter().any(|p| p.len() < 2) {
                    return Err("strips need polylines of at least 2 points".into());
                }
            }
            Shape::Wire {
                diameter_m,
                points,
                closed,
            } => {
                positive("diameter_m", *diameter_m)?;
                if points.len() < if *closed { 3 } else { 2 } {
                    return Err("wire needs at least 2 points (3 when closed)".into());
                }
            }
            Shape::Plate {
                length_m,
                width_m,
                thickness_m,
            } => {
                positive("length_m", *length_m)?;
                positive("width_m", *width_m)?;
                positive("thickness_m", *thickness_m)?;
            }
            Shape::Disc {
                diameter_m,
                thickness_m,
            } => {
                positive("diameter_m", *diameter_m)?;
                positive("thickness_m", *thickness_m)?;
            }
            Shape::Sphere {
                diameter_m,
                shell_m,
            } => {
                positive("diameter_m", *diameter_m)?;
                if *shell_m < 0.0 {
                    return Err("shell_m must not be negative".into());
                }
            }
            Shape::Cylinder {
                diameter_m,
                length_m,
                wall_m,
            } => {
                positive("diameter_m", *diameter_m)?;
                positive("length_m", *length_m)?;
                if *wall_m < 0.0 {
                    return Err("wall_m must not be negative".into());
                }
            }
            Shape::Cluster { parts } => {
                if parts.is_empty() {
                    return Err("cluster needs parts".into());
                }
                for p in parts {
                    positive("part diameter_m", p.diameter_m)?;
                }
            }
        }
        Ok(())
    }
}

/// Width and height of a polygon's bounding box.
pub(crate) fn field_extent(field: &[[f64; 2]]) -> (f64, f64) {
    let (lo, hi) = bbox(field);
    (hi[0] - lo[0], hi[1] - lo[1])
}

/// Bounding box (min, max) of points.
pub(crate) fn bbox(points: &[[f64; 2]]) -> ([f64; 2], [f64; 2]) {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in points {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

/// Names of the built-in scenarios.
pub fn builtin_scenario_names() -> Vec<&'static str> {
    builtin::NAMES.to_vec()
}

/// Loads a built-in scenario by name, or a scenario TOML file by path.
pub fn load_scenario(name_or_path: &str) -> Result<Scenario, SimError> {
    if let Some(s) = builtin::scenario(name_or_path) {
        return Ok(s);
    }
    let path = Path::new(name_or_path);
    if !path.exists() {
        return Err(SimError::UnknownScenario {
            name: name_or_path.to_string(),
            known: builtin::NAMES.join(", "),
        });
    }
    let text = std::fs::read_to_string(path).map_err(|e| SimError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    Scenario::from_toml(&text, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deploy_files_equal_the_builtins() -> Result<(), SimError> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios");
        for name in builtin_scenario_names() {
            let path = dir.join(format!("{name}.toml"));
            let from_file = load_scenario(&path.to_string_lossy())?;
            let builtin = load_scenario(name)?;
            assert_eq!(
                from_file,
                builtin,
                "{} differs from the built-in; rerun the write_scenarios example",
                path.display()
            );
        }
        Ok(())
    }

    #[test]
    fn builtins_round_trip_through_toml() -> Result<(), SimError> {
        for name in builtin_scenario_names() {
            let s = load_scenario(name)?;
            let back = Scenario::from_toml(&s.to_toml()?, Path::new(name))?;
            assert_eq!(back, s);
        }
        Ok(())
    }

    type ErrorCheck = fn(&SimError) -> bool;

    #[test]
    fn bad_input_gives_typed_errors() {
        let cases: [(&str, ErrorCheck); 3] = [
            ("no-such-scenario", |e| {
                matches!(e, SimError::UnknownScenario { .. })
            }),
            ("Cargo.toml", |e| matches!(e, SimError::Parse { .. })),
            ("src", |e| matches!(e, SimError::Io { .. })),
        ];
        for (input, check) in cases {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(input);
            let arg = if input.starts_with("no-") {
                input.to_string()
            } else {
                path.to_string_lossy().into_owned()
            };
            match load_scenario(&arg) {
                Err(e) => assert!(check(&e), "{input}: wrong error {e:?}"),
                Ok(_) => panic!("{input}: must fail"),
            }
        }
        let mut s = load_scenario("seed-I-0").expect("built-in exists");
        s.field.truncate(2);
        assert!(matches!(s.validate(), Err(SimError::Invalid { .. })));
    }

    #[test]
    fn demo_minefield_meets_its_layout_rules() -> Result<(), SimError> {
        let s = load_scenario("demo-minefield")?;
        let (lo, hi) = bbox(&s.field);
        assert!((hi[0] - lo[0] - 15.0).abs() < 1e-9 && (hi[1] - lo[1] - 10.0).abs() < 1e-9);
        assert!(s.targets.len() >= 10);
        for kind in [TargetKind::Mine, TargetKind::Uxo, TargetKind::Clutter] {
            assert!(s.targets.iter().any(|t| t.kind == kind), "{kind:?} missing");
        }
        assert!(
            s.targets.iter().any(|t| t.depth_m > 0.0) && s.targets.iter().any(|t| t.depth_m == 0.0)
        );
        for (i, a) in s.targets.iter().enumerate() {
            assert!(
                a.x_m - lo[0] >= 1.0
                    && hi[0] - a.x_m >= 1.0
                    && a.y_m - lo[1] >= 1.0
                    && hi[1] - a.y_m >= 1.0,
                "{} near edge",
                a.id
            );
            for b in &s.targets[i + 1..] {
                let d = (a.x_m - b.x_m).hypot(a.y_m - b.y_m);
                assert!(d >= 1.5, "{} and {} only {d} m apart", a.id, b.id);
            }
        }
        Ok(())
    }
}
