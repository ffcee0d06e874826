//! Robot geometry shared by the simulator, the robot agent and the base station.
//!
//! Frames (all metres and radians, right-handed):
//! - **field frame**: local ENU, x east, y north, z up, origin at the configured
//!   lat/lon field origin.
//! - **body frame**: x forward, y left, z up, origin on the ground under the centre
//!   of the wheelbase.
//! - **arm base frame**: origin at the sweep (yaw) pivot, axes parallel to the
//!   body frame.
//!
//! The arm: sweep angle `sweep_rad` (0 = straight ahead, positive = to the left)
//! and lift angle `lift_rad` (0 = horizontal, positive = up). The detector head
//! hangs level below the arm tip by `head_drop_m` (the paper's z4); with the
//! defaults the coil plane height above the body's ground plane is
//! `arm_length_m * sin(lift_rad)`, as in the ISR sweep node's
//! `lift = asin(h / 0.8475)`.
//!
//! The head carries three coils, left, middle, right, on a line perpendicular to
//! the arm (tangential to the sweep arc) at lateral offsets +0.18, 0, -0.18 m.

use serde::{Deserialize, Serialize};

/// Coil identifiers of the three-coil head, in the order L, M, R.
pub const COIL_IDS: [u8; 3] = [0, 1, 2];

/// Fixed dimensions and limits of the robot, its arm and its detector head.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RobotGeometry {
    /// Arm link length from the sweep pivot to the head centre (m).
    pub arm_length_m: f64,
    /// Sweep pivot position ahead of the body origin (m).
    pub arm_base_x_m: f64,
    /// Sweep pivot height above the body's ground plane (m).
    pub arm_base_z_m: f64,
    /// Vertical drop from the arm tip to the coil plane (m); the paper's z4.
    pub head_drop_m: f64,
    /// Lateral spacing between neighbouring coils (m).
    pub coil_spacing_m: f64,
    /// Head extent along the arm, radially (m); the paper's detector length.
    pub head_length_m: f64,
    /// Head extent across the arm, tangentially (m); the paper's detector width.
    pub head_width_m: f64,
    /// Sweep joint limits (rad).
    pub sweep_min_rad: f64,
    pub sweep_max_rad: f64,
    /// Sweep joint speed limit (rad/s) and acceleration limit (rad/s^2).
    pub sweep_max_speed_rad_s: f64,
    pub sweep_max_accel_rad_s2: f64,
    /// Lift joint limits (rad) and rate limit of the linear actuator (rad/s).
    pub lift_min_rad: f64,
    pub lift_max_rad: f64,
    pub lift_max_rate_rad_s: f64,
    /// Encoder resolutions (counts per revolution).
    pub sweep_encoder_counts: u32,
    pub lift_encoder_counts: u32,
    /// Laser on its tilt unit: position of the tilt joint in the arm base frame
    /// (the paper's x1+x2, y1/y2, z offsets are folded into these).
    pub laser: LaserMount,
    /// Base: track width between wheel centres, wheelbase, body length and width (m).
    pub track_width_m: f64,
    pub wheelbase_m: f64,
    pub body_length_m: f64,
    pub body_width_m: f64,
    /// Base speed limits.
    pub max_speed_mps: f64,
    pub max_yaw_rate_rad_s: f64,
    pub max_accel_mps2: f64,
}

/// Offsets of the tilting laser in the paper's eqs. 1-3.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LaserMount {
    /// Laser origin relative to the tilt joint, in the tilt joint frame (x1, y1, z1).
    pub x1_m: f64,
    pub y1_m: f64,
    pub z1_m: f64,
    /// Tilt joint relative to the arm base, second offset (x2, y2, z2).
    pub x2_m: f64,
    pub y2_m: f64,
    pub z2_m: f64,
    /// Final vertical offset (0, 0, z3).
    pub z3_m: f64,
}

impl Default for LaserMount {
    fn default() -> Self {
        // Laser mounted above the arm pivot, looking forward-down through the tilt.
        Self {
            x1_m: 0.0,
            y1_m: 0.0,
            z1_m: 0.05,
            x2_m: 0.0,
            y2_m: -0.05,
            z2_m: 0.30,
            z3_m: 0.0,
        }
    }
}

impl Default for RobotGeometry {
    fn default() -> Self {
        Self {
            arm_length_m: 0.8475,
            arm_base_x_m: 0.55,
            arm_base_z_m: 0.35,
            head_drop_m: 0.35,
            coil_spacing_m: 0.18,
            head_length_m: 0.20,
            head_width_m: 0.56,
            sweep_min_rad: -1.57,
            sweep_max_rad: 1.57,
            sweep_max_speed_rad_s: 0.5,
            sweep_max_accel_rad_s2: 2.0,
            lift_min_rad: -0.5,
            lift_max_rad: 0.25,
            lift_max_rate_rad_s: 0.6,
            sweep_encoder_counts: 1024,
            lift_encoder_counts: 16384,
            laser: LaserMount::default(),
            track_width_m: 0.555,
            wheelbase_m: 0.512,
            body_length_m: 0.99,
            body_width_m: 0.67,
            max_speed_mps: 1.0,
            max_yaw_rate_rad_s: 1.0,
            max_accel_mps2: 1.0,
        }
    }
}

/// Wheel contact points in the field frame: front-left, front-right, rear-left,
/// rear-right. The robot's safety check and the base station's report both judge
/// the HRATC explosion radius against these.
pub fn wheel_points(geometry: &RobotGeometry, pose: &Pose2) -> [[f64; 2]; 4] {
    let (hx, hy) = (geometry.wheelbase_m / 2.0, geometry.track_width_m / 2.0);
    [(hx, hy), (hx, -hy), (-hx, hy), (-hx, -hy)].map(|(bx, by)| {
        let (x, y) = pose.to_field(bx, by);
        [x, y]
    })
}

/// A square, axis-aligned in the field frame, that holds the window a shape scan
/// swept and the reach of its signal beyond it: the robot reports it at a scan's
/// end, and the base station (and `demine simulate`) take the scan's samples from it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScanArea {
    pub x_m: f64,
    pub y_m: f64,
    pub half_size_m: f64,
}

impl ScanArea {
    /// True when the field point lies in the square.
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        (x_m - self.x_m).abs() <= self.half_size_m && (y_m - self.y_m).abs() <= self.half_size_m
    }
}

/// A scan's samples with the coil more than this above their median height are
/// left out of its reconstruction (m): they were taken while the head was raised
/// for a move, and answer another kernel than the dense sweeps'.
pub const RAISED_HEAD_MARGIN_M: f64 = 0.05;

/// The highest coil height a scan's sample may have and still count as taken with
/// the head down: the median of the finite `heights` plus [`RAISED_HEAD_MARGIN_M`].
/// `None` when no height is finite. The base station and `demine simulate` both
/// keep a scan's samples by this rule, so the offline scans see what a mission's do.
pub fn head_down_ceiling(heights: impl IntoIterator<Item = f64>) -> Option<f64> {
    let mut h: Vec<f64> = heights.into_iter().filter(|v| v.is_finite()).collect();
    if h.is_empty() {
        return None;
    }
    // The middle one (the upper of the two middle ones of an even count).
    let k = ((h.len() - 1) as f64 * 0.5).round() as usize;
    let (_, median, _) = h.select_nth_unstable_by(k, f64::total_cmp);
    Some(*median + RAISED_HEAD_MARGIN_M)
}

/// A planar pose in the field frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    pub x_m: f64,
    pub y_m: f64,
    /// Heading, counter-clockwise from the field's +x (east) axis.
    pub yaw_rad: f64,
}

impl Pose2 {
    /// Maps a point from the body frame into the field frame.
    pub fn to_field(&self, bx: f64, by: f64) -> (f64, f64) {
        let (s, c) = self.yaw_rad.sin_cos();
        (self.x_m + c * bx - s * by, self.y_m + s * bx + c * by)
    }
}

impl RobotGeometry {
    /// Lateral offset of a coil across the head (m): L = +spacing, M = 0, R = -spacing.
    pub fn coil_offset_m(&self, coil: u8) -> f64 {
        match coil {
            0 => self.coil_spacing_m,
            2 => -self.coil_spacing_m,
            _ => 0.0,
        }
    }

    /// Coil centre in the body frame (x, y, z above the body's ground plane).
    pub fn coil_in_body(&self, sweep_rad: f64, lift_rad: f64, coil: u8) -> (f64, f64, f64) {
        let radial = self.arm_length_m * lift_rad.cos();
        let (s, c) = sweep_rad.sin_cos();
        let off = self.coil_offset_m(coil);
        let x = self.arm_base_x_m + radial * c - off * s;
        let y = radial * s + off * c;
        let z = self.arm_base_z_m + self.arm_length_m * lift_rad.sin() - self.head_drop_m;
        (x, y, z)
    }

    /// Coil centre in the field frame, for a robot at `pose` on ground of height `ground_z_m`.
    pub fn coil_in_field(
        &self,
        pose: &Pose2,
        sweep_rad: f64,
        lift_rad: f64,
        coil: u8,
    ) -> (f64, f64, f64) {
        let (bx, by, bz) = self.coil_in_body(sweep_rad, lift_rad, coil);
        let (x, y) = pose.to_field(bx, by);
        (x, y, bz)
    }

    /// Lift angle that puts the coil plane `height_m` above the body's ground plane.
    pub fn lift_for_height(&self, height_m: f64) -> f64 {
        let s = (height_m - self.arm_base_z_m + self.head_drop_m) / self.arm_length_m;
        s.clamp(-1.0, 1.0).asin()
    }
}

/// Even-odd point-in-polygon test over rings (an outer edge and its holes, or
/// several polygons' rings): true when the point lies inside an odd number.
/// Rings need not repeat their first corner at the end.
pub fn inside_rings<R: AsRef<[[f64; 2]]>>(rings: &[R], x: f64, y: f64) -> bool {
    let mut odd = false;
    for ring in rings {
        let ring = ring.as_ref();
        for (k, a) in ring.iter().enumerate() {
            let b = ring[(k + 1) % ring.len()];
            if (a[1] > y) != (b[1] > y) && x < a[0] + (y - a[1]) * (b[0] - a[0]) / (b[1] - a[1]) {
                odd = !odd;
            }
        }
    }
    odd
}

/// Distance (m) from a point to the nearest edge of a closed ring (its last corner
/// joined to its first); infinite for a ring without corners.
pub fn distance_to_ring(ring: &[[f64; 2]], x: f64, y: f64) -> f64 {
    ring.iter()
        .enumerate()
        .map(|(k, a)| {
            let b = ring[(k + 1) % ring.len()];
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len2 = dx * dx + dy * dy;
            let t = if len2 > 0.0 {
                (((x - a[0]) * dx + (y - a[1]) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (x - a[0] - t * dx).hypot(y - a[1] - t * dy)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Splits a field polygon into `n` strips of equal width across x, each clipped to the
/// field: how the demo shares a field between robots (and how a single robot's run on
/// one strip is reproduced).
pub fn split_field(field: &[[f64; 2]], n: usize) -> Vec<Vec<[f64; 2]>> {
    let n = n.max(1);
    let (min_x, max_x) = field.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
        (lo.min(p[0]), hi.max(p[0]))
    });
    let w = (max_x - min_x) / n as f64;
    (0..n)
        .map(|i| {
            let (a, b) = (min_x + w * i as f64, min_x + w * (i + 1) as f64);
            clip_x(&clip_x(field, a, true), b, false)
        })
        .collect()
}

/// Splits a field polygon into `cols` strips across x, each cut into `rows` pieces
/// across y (equal widths, clipped to the field), column by column from the west
/// and south to north within a column: cell `(c, r)` is at index `c * rows + r`.
/// Empty pieces (a field narrower than the grid somewhere) are kept as empty
/// polygons, so the indices hold.
pub fn split_grid(field: &[[f64; 2]], cols: usize, rows: usize) -> Vec<Vec<[f64; 2]>> {
    let rows = rows.max(1);
    let swap = |poly: &[[f64; 2]]| poly.iter().map(|p| [p[1], p[0]]).collect::<Vec<_>>();
    split_field(field, cols)
        .into_iter()
        .flat_map(|strip| {
            split_field(&swap(&strip), rows)
                .into_iter()
                .map(|cell| swap(&cell))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// Where the demo starts a robot on its strip: 0.8 m east of the strip's south-west
/// corner, 1.5 m south of it, facing east.
pub fn strip_start(strip: &[[f64; 2]]) -> Pose2 {
    let (sx, sy) = strip
        .iter()
        .fold((f64::MAX, f64::MAX), |(x, y), p| (x.min(p[0]), y.min(p[1])));
    Pose2 {
        x_m: sx + 0.8,
        y_m: sy - 1.5,
        yaw_rad: 0.0,
    }
}

/// Sutherland-Hodgman clip of a polygon against x >= c (keep_above) or x <= c.
fn clip_x(poly: &[[f64; 2]], c: f64, keep_above: bool) -> Vec<[f64; 2]> {
    let inside = |p: &[f64; 2]| {
        if keep_above {
            p[0] >= c - 1e-12
        } else {
            p[0] <= c + 1e-12
        }
    };
    let mut out = Vec::new();
    for i in 0..poly.len() {
        let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
        match (inside(&p), inside(&q)) {
            (true, true) => out.push(q),
            (true, false) => out.push(cross(p, q, c)),
            (false, true) => {
                out.push(cross(p, q, c));
                out.push(q);
            }
            (false, false) => {}
        }
    }
    out
}

fn cross(p: [f64; 2], q: [f64; 2], c: f64) -> [f64; 2] {
    let t = (c - p[0]) / (q[0] - p[0]);
    [c, p[1] + t * (q[1] - p[1])]
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_head_down_ceiling_is_the_median_height_plus_the_margin_and_skips_what_is_not_a_number() {
        // An even count takes the upper of its two middle heights.
        let c = head_down_ceiling([0.10, 0.30, f64::NAN, 0.11, 0.12]).unwrap_or(f64::NAN);
        assert!((c - (0.12 + RAISED_HEAD_MARGIN_M)).abs() < 1e-12, "{c}");
        let odd = head_down_ceiling([0.2, 0.1, 0.3]).unwrap_or(f64::NAN);
        assert!((odd - 0.25).abs() < 1e-12, "{odd}");
        assert_eq!(head_down_ceiling([f64::NAN]), None);
        assert_eq!(head_down_ceiling(std::iter::empty()), None);
    }

    #[test]
    fn a_point_in_a_holes_square_is_outside_and_one_in_the_ring_inside() {
        let outer = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let hole = vec![[0.3, 0.3], [0.7, 0.3], [0.7, 0.7], [0.3, 0.7]];
        let rings = [outer.clone(), hole];
        assert!(inside_rings(&rings, 0.1, 0.5));
        assert!(!inside_rings(&rings, 0.5, 0.5));
        assert!(!inside_rings(&rings, 1.5, 0.5));
        assert!(inside_rings(&[outer], 0.5, 0.5));
        assert!(!inside_rings::<Vec<[f64; 2]>>(&[], 0.5, 0.5));
    }

    use super::*;

    #[test]
    fn distance_to_a_ring_is_to_its_nearest_edge_or_corner() {
        let square = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]];
        assert!((distance_to_ring(&square, 1.0, -1.5) - 1.5).abs() < 1e-12);
        assert!(
            (distance_to_ring(&square, 0.5, 1.0) - 0.5).abs() < 1e-12,
            "inside"
        );
        assert!((distance_to_ring(&square, 3.0, 3.0) - 2f64.sqrt()).abs() < 1e-12);
        // The closing edge, last corner to first, counts.
        assert!((distance_to_ring(&square, -0.25, 1.0) - 0.25).abs() < 1e-12);
        assert_eq!(distance_to_ring(&[], 0.0, 0.0), f64::INFINITY);
    }

    #[test]
    fn a_grid_of_cells_tiles_the_field_column_by_column() {
        let field = [[-7.5, -5.0], [7.5, -5.0], [7.5, 5.0], [-7.5, 5.0]];
        let cells = split_grid(&field, 3, 2);
        assert_eq!(cells.len(), 6);
        let bbox = |c: &Vec<[f64; 2]>| {
            c.iter()
                .fold([f64::MAX, f64::MAX, f64::MIN, f64::MIN], |b, p| {
                    [
                        b[0].min(p[0]),
                        b[1].min(p[1]),
                        b[2].max(p[0]),
                        b[3].max(p[1]),
                    ]
                })
        };
        // Column 1, row 0: x from -2.5 to 2.5, the southern half.
        let b = bbox(&cells[2]);
        for (got, want) in b.iter().zip([-2.5, -5.0, 2.5, 0.0]) {
            assert!((got - want).abs() < 1e-9, "{b:?}");
        }
        let area: f64 = cells
            .iter()
            .map(|c| {
                (0..c.len())
                    .map(|i| c[i][0] * c[(i + 1) % c.len()][1] - c[(i + 1) % c.len()][0] * c[i][1])
                    .sum::<f64>()
                    .abs()
                    / 2.0
            })
            .sum();
        assert!((area - 150.0).abs() < 1e-6, "{area}");
    }

    #[test]
    fn coil_height_follows_isr_convention() {
        let g = RobotGeometry::default();
        let lift = g.lift_for_height(0.10);
        assert!((lift - (0.10f64 / 0.8475).asin()).abs() < 1e-12);
        let (_, _, z) = g.coil_in_body(0.3, lift, 1);
        assert!((z - 0.10).abs() < 1e-12);
    }

    #[test]
    fn coils_lie_across_the_arm() {
        let g = RobotGeometry::default();
        // Straight ahead: left coil is to the left (+y), right coil to the right.
        let (xl, yl, _) = g.coil_in_body(0.0, 0.0, 0);
        let (xm, ym, _) = g.coil_in_body(0.0, 0.0, 1);
        let (xr, yr, _) = g.coil_in_body(0.0, 0.0, 2);
        assert!((xl - xm).abs() < 1e-12 && (xr - xm).abs() < 1e-12);
        assert!((yl - 0.18).abs() < 1e-12 && (yr + 0.18).abs() < 1e-12 && ym.abs() < 1e-12);
        assert!((xm - (0.55 + 0.8475)).abs() < 1e-12);
        // Swept 90 degrees left: the head centre is to the left of the pivot.
        let (x, y, _) = g.coil_in_body(std::f64::consts::FRAC_PI_2, 0.0, 1);
        assert!((x - 0.55).abs() < 1e-9 && (y - 0.8475).abs() < 1e-9);
    }

    #[test]
    fn pose_maps_body_to_field() {
        let p = Pose2 {
            x_m: 1.0,
            y_m: 2.0,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        let (x, y) = p.to_field(1.0, 0.0);
        assert!((x - 1.0).abs() < 1e-12 && (y - 3.0).abs() < 1e-12);
    }
}
