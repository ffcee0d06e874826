//! The built-in scenarios: the paper's eleven shape-scan cases and a demo
//! minefield. Each is also committed as `deploy/scenarios/NAME.toml` (a test
//! checks that the files equal these definitions).

use demine_common::geometry::Pose2;

use crate::scenario::{
    ClusterPart, Material, Scenario, SensorSpec, Shape, SoilSpec, Surface, TargetKind, TargetSpec,
    TerrainSpec,
};

/// Built-in scenario names, in a stable order.
pub const NAMES: [&str; 12] = [
    "seed-I-0",
    "seed-I-45",
    "seed-I-90",
    "seed-L-0",
    "seed-L-45",
    "seed-L-90",
    "seed-C-0",
    "seed-C-90",
    "seed-E-0",
    "seed-E-90",
    "seed-copper-loop",
    "demo-minefield",
];

/// Width and thickness of the paper's galvanised steel strips (m).
pub const STRIP_WIDTH_M: f64 = 0.03;
pub const STRIP_THICKNESS_M: f64 = 0.00065;

/// The built-in scenario of that name.
pub fn scenario(name: &str) -> Option<Scenario> {
    if name == "demo-minefield" {
        return Some(demo_minefield());
    }
    if name == "seed-copper-loop" {
        return Some(seed_scenario(
            name,
            "copper wire loop (5 mm, 132 cm) bent into a rough ellipse",
            copper_loop(),
            Material::Copper,
            0.0,
        ));
    }
    let rest = name.strip_prefix("seed-")?;
    let (letter, angle) = rest.split_once('-')?;
    let angle: f64 = match angle {
        "0" => 0.0,
        "45" => 45.0,
        "90" => 90.0,
        _ => return None,
    };
    let (shape, what) = match letter {
        "I" => (strip_i(), "32 cm I"),
        "L" => (strip_l(), "33 x 22 cm L"),
        "C" => (strip_c(), "C: the L extended with the 32 cm I"),
        "E" => (strip_e(), "E: the C with a 22 cm I in the middle"),
        _ => return None,
    };
    // Only the paper's combinations exist.
    if (letter == "C" || letter == "E") && angle == 45.0 {
        return None;
    }
    let text = format!(
        "galvanised steel strip {what} (3 cm wide, 0.65 mm), {angle} degrees to the scanning direction"
    );
    Some(seed_scenario(name, &text, shape, Material::Steel, angle))
}

fn seed_scenario(
    name: &str,
    what: &str,
    shape: Shape,
    material: Material,
    yaw_deg: f64,
) -> Scenario {
    Scenario {
        name: name.to_string(),
        description: format!(
            "Paper shape scan: {what}; on flat asphalt at depth 0; the robot drives along +x (the scanning direction)."
        ),
        field: vec![[-3.0, -1.5], [1.5, -1.5], [1.5, 1.5], [-3.0, 1.5]],
        robot_start: Pose2 {
            x_m: -1.8,
            y_m: 0.0,
            yaw_rad: 0.0,
        },
        terrain: TerrainSpec {
            margin_m: 1.0,
            ..TerrainSpec::default()
        },
        soil: SoilSpec::default(),
        sensors: SensorSpec::default(),
        targets: vec![TargetSpec {
            id: name.trim_start_matches("seed-").to_string(),
            kind: TargetKind::Clutter,
            material,
            x_m: 0.0,
            y_m: 0.0,
            depth_m: 0.0,
            yaw_deg,
            dip_deg: 0.0,
            shape,
        }],
    }
}

/// Centres polylines on the centre of the bounding box of their strip outline.
fn centred(polylines: Vec<Vec<[f64; 2]>>, lo: [f64; 2], hi: [f64; 2]) -> Vec<Vec<[f64; 2]>> {
    let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    polylines
        .into_iter()
        .map(|line| {
            line.into_iter()
                .map(|p| [round_mm(p[0] - c[0]), round_mm(p[1] - c[1])])
                .collect()
        })
        .collect()
}

fn round_mm(v: f64) -> f64 {
    (v * 10_000.0).round() / 10_000.0
}

fn strips(polylines: Vec<Vec<[f64; 2]>>, lo: [f64; 2], hi: [f64; 2]) -> Shape {
    Shape::Strips {
        width_m: STRIP_WIDTH_M,
        thickness_m: STRIP_THICKNESS_M,
        polylines: centred(polylines, lo, hi),
    }
}

const HW: f64 = STRIP_WIDTH_M / 2.0;

/// The 32 cm I along x.
pub fn strip_i() -> Shape {
    strips(vec![vec![[0.0, HW], [0.32, HW]]], [0.0, 0.0], [0.32, 0.03])
}

/// The L: long edge 33 cm along x, short edge 22 cm along y (outer dimensions).
pub fn strip_l() -> Shape {
    strips(
        vec![vec![[0.33, HW], [HW, HW], [HW, 0.22]]],
        [0.0, 0.0],
        [0.33, 0.22],
    )
}

/// The C: the L with the 32 cm I as its top bar.
pub fn strip_c() -> Shape {
    strips(
        vec![vec![
            [0.33, HW],
            [HW, HW],
            [HW, 0.22 - HW],
            [0.32, 0.22 - HW],
        ]],
        [0.0, 0.0],
        [0.33, 0.22],
    )
}

/// The E: the C with a 22 cm I from the spine's inner edge in the middle.
pub fn strip_e() -> Shape {
    strips(
        vec![
            vec![[0.33, HW], [HW, HW], [HW, 0.22 - HW], [0.32, 0.22 - HW]],
            vec![[STRIP_WIDTH_M, 0.11], [STRIP_WIDTH_M + 0.22, 0.11]],
        ],
        [0.0, 0.0],
        [0.33, 0.22],
    )
}

/// 132 cm of 5 mm copper wire in a rough ellipse (48 corners).
pub fn copper_loop() -> Shape {
    let n = 48;
    let raw: Vec<[f64; 2]> = (0..n)
        .map(|i| {
            let t = std::f64::consts::TAU * i as f64 / n as f64;
            let wobble = 1.0 + 0.05 * (3.0 * t + 0.7).sin() + 0.03 * (5.0 * t + 2.1).sin();
            [0.25 * wobble * t.cos(), 0.16 * wobble * t.sin()]
        })
        .collect();
    let perimeter: f64 = (0..n)
        .map(|i| {
            let (a, b) = (raw[i], raw[(i + 1) % n]);
            (b[0] - a[0]).hypot(b[1] - a[1])
        })
        .sum();
    let scale = 1.32 / perimeter;
    let points = raw
        .iter()
        .map(|p| [round_mm(p[0] * scale), round_mm(p[1] * scale)])
        .collect();
    Shape::Wire {
        diameter_m: 0.005,
        closed: true,
        points,
    }
}

fn target(
    id: &str,
    kind: TargetKind,
    material: Material,
    xy: [f64; 2],
    depth_m: f64,
    yaw_deg: f64,
    shape: Shape,
) -> TargetSpec {
    TargetSpec {
        id: id.into(),
        kind,
        material,
        x_m: xy[0],
        y_m: xy[1],
        depth_m,
        yaw_deg,
        dip_deg: 0.0,
        shape,
    }
}

fn demo_minefield() -> Scenario {
    use Material::{Aluminium, Copper, Steel};
    use TargetKind::{Clutter, Mine, Uxo};
    let part = |dx_m: f64, dy_m: f64, dz_m: f64, diameter_m: f64| ClusterPart {
        dx_m,
        dy_m,
        dz_m,
        diameter_m,
    };
    let targets = vec![
        TargetSpec {
            dip_deg: 90.0,
            ..target(
                "M1",
                Mine,
                Steel,
                [-5.5, -3.0],
                0.10,
                0.0,
                Shape::Cylinder {
                    diameter_m: 0.30,
                    length_m: 0.11,
                    wall_m: 0.002,
                },
            )
        },
        target(
            "M2",
            Mine,
            Steel,
            [-5.5, 0.0],
            0.03,
            0.0,
            Shape::Cluster {
                parts: vec![
                    part(0.0, 0.0, 0.0, 0.012),
                    part(0.006, 0.004, 0.01, 0.008),
                    part(-0.005, 0.003, 0.02, 0.006),
                ],
            },
        ),
        target(
            "M3",
            Mine,
            Steel,
            [-5.5, 3.0],
            0.05,
            0.0,
            Shape::Disc {
                diameter_m: 0.10,
                thickness_m: 0.001,
            },
        ),
        target("M4", Mine, Steel, [-2.5, -3.0], 0.02, 30.0, strip_l()),
        TargetSpec {
            dip_deg: 15.0,
            ..target(
                "U1",
                Uxo,
                Steel,
                [-2.5, 0.2],
                0.15,
                40.0,
                Shape::Cylinder {
                    diameter_m: 0.081,
                    length_m: 0.33,
                    wall_m: 0.006,
                },
            )
        },
        TargetSpec {
            dip_deg: 5.0,
            ..target(
                "U2",
                Uxo,
                Steel,
                [-2.5, 3.0],
                0.30,
                -20.0,
                Shape::Cylinder {
                    diameter_m: 0.105,
                    length_m: 0.45,
                    wall_m: 0.012,
                },
            )
        },
        target(
            "U3",
            Uxo,
            Steel,
            [0.5, -3.2],
            0.0,
            0.0,
            Shape::Sphere {
                diameter_m: 0.055,
                shell_m: 0.004,
            },
        ),
        target("C1", Clutter, Steel, [0.5, -0.2], 0.0, 90.0, strip_i()),
        target("C2", Clutter, Copper, [0.5, 3.0], 0.0, 10.0, copper_loop()),
        target(
            "C3",
            Clutter,
            Aluminium,
            [3.5, -3.0],
            0.05,
            70.0,
            Shape::Cylinder {
                diameter_m: 0.066,
                length_m: 0.115,
                wall_m: 0.0003,
            },
        ),
        target(
            "C4",
            Clutter,
            Steel,
            [3.5, 0.0],
            0.05,
            0.0,
            Shape::Cluster {
                parts: vec![
                    part(0.0, 0.0, 0.0, 0.025),
                    part(0.08, 0.05, 0.02, 0.015),
                    part(-0.06, 0.09, 0.01, 0.012),
                    part(-0.1, -0.04, 0.03, 0.02),
                    part(0.05, -0.09, 0.0, 0.01),
                    part(0.12, -0.02, 0.04, 0.018),
                ],
            },
        ),
        target(
            "C5",
            Clutter,
            Steel,
            [3.5, 3.0],
            0.12,
            15.0,
            Shape::Plate {
                length_m: 0.20,
                width_m: 0.12,
                thickness_m: 0.002,
            },
        ),
        target("C6", Clutter, Steel, [6.0, -1.5], 0.05, 0.0, strip_e()),
        target(
            "C7",
            Clutter,
            Steel,
            [6.0, 2.0],
            0.02,
            60.0,
            Shape::Cylinder {
                diameter_m: 0.004,
                length_m: 0.09,
                wall_m: 0.0,
            },
        ),
        // On the first lane, so a short demo raises an alarm within a minute.
        target("C8", Clutter, Steel, [-1.0, -4.0], 0.0, 30.0, strip_l()),
    ];
    Scenario {
        name: "demo-minefield".into(),
        description: "15 m x 10 m of rough natural ground (bumps, holes, slope, stones, grass) with mines, UXO and clutter; \
                      some buried, some in the paper's shapes."
            .into(),
        field: vec![[-7.5, -5.0], [7.5, -5.0], [7.5, 5.0], [-7.5, 5.0]],
        robot_start: Pose2 { x_m: -7.0, y_m: -4.0, yaw_rad: 0.0 },
        terrain: TerrainSpec {
            surface: Surface::Natural,
            seed: 2026,
            cell_m: 0.02,
            margin_m: 2.5,
            base_height_m: 0.0,
            slope: [0.01, -0.005],
            undulation_m: 0.06,
            roughness_m: 0.008,
            bumps: 30,
            bump_height_m: 0.06,
            bump_radius_m: [0.2, 0.8],
            holes: 15,
            hole_depth_m: 0.06,
            hole_radius_m: [0.1, 0.3],
            stones: 250,
            stone_size_m: [0.02, 0.07],
            vegetation_cover: 0.3,
            vegetation_height_m: 0.12,
            vegetation_density: 0.6,
        },
        soil: SoilSpec { susceptibility_si: 2e-5 },
        sensors: SensorSpec::default(),
        targets,
    }
}
