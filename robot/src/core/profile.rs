//! Terrain profiling (the paper's eqs. 4-6): laser points into the arm base frame
//! and the field height map, the annulus the head sweeps next, the highest ground
//! per yaw bin, widened by the head's width, turned into lift angles.
//!
//! Two paths share the same steps:
//! - [`scan_ground_profile`] applies eqs. 4-5 to one scan in the arm base frame,
//!   exactly as the paper does;
//! - [`map_profile`] reads the same annulus from the fused field-frame
//!   [`HeightMap`], so a bad scan or a dropout is outvoted by earlier scans.
//!
//! [`lift_for_ground`] is eq. 6 through `RobotGeometry::lift_for_height`: the coil
//! plane goes `set_height_m` above the ground under the coil, and never less than
//! `clearance_m` above the highest ground anywhere under the head.

use demine_common::frames::{ScanTransform, arm_polar, laser_to_arm_base};
use demine_common::geometry::{Pose2, RobotGeometry};
use serde::{Deserialize, Serialize};

use super::heightmap::{Fusion, HeightMap};
use super::sensors::LaserScan;

/// Profile parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProfileConfig {
    /// Yaw bin width (rad); 0.012 rad is 1 cm of arc at the default arm length.
    pub bin_rad: f64,
    /// Radial sampling step of the map inside the annulus (m).
    pub radial_step_m: f64,
    /// Extra radial band on each side of the head's half length (m), for the
    /// base's motion between profile updates.
    pub radial_margin_m: f64,
    /// Heights are read as `h + sigma_factor * sigma` (m): a conservative surface.
    pub sigma_factor: f64,
    /// Cells older than this are unknown (s).
    pub max_cell_age_s: f64,
    /// A bin needs at least this share of known samples.
    pub min_known_fraction: f64,
    /// Radius around the coil centre averaged as "the ground under the coil" (m).
    pub coil_radius_m: f64,
    /// Laser range noise used as the point variance (m).
    pub laser_sigma_m: f64,
    /// Laser returns outside this range are ignored (m).
    pub laser_min_range_m: f64,
    pub laser_max_range_m: f64,
}

impl Default for ProfileConfig {
    fn default() -> Self {
        Self {
            bin_rad: 0.012,
            radial_step_m: 0.015,
            radial_margin_m: 0.02,
            sigma_factor: 0.5,
            max_cell_age_s: 30.0,
            min_known_fraction: 0.3,
            coil_radius_m: 0.05,
            laser_sigma_m: 0.015,
            laser_min_range_m: 0.1,
            laser_max_range_m: 4.0,
        }
    }
}

/// Counts of one scan's fusion into the map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ScanFusion {
    pub fused: u32,
    pub rejected: u32,
    pub dropped: u32,
}

/// Fuses a laser scan taken at `pose` into the field-frame height map. `datum_m`
/// is the height of the body's ground plane in the map's vertical datum (the
/// base rides level at the mean height of its wheels' ground).
pub fn fuse_scan(
    map: &mut HeightMap,
    geometry: &RobotGeometry,
    cfg: &ProfileConfig,
    scan: &LaserScan,
    pose: &Pose2,
    datum_m: f64,
) -> ScanFusion {
    let mut out = ScanFusion::default();
    map.recentre(pose.x_m, pose.y_m);
    let var = cfg.laser_sigma_m * cfg.laser_sigma_m;
    let (s, c) = pose.yaw_rad.sin_cos();
    let tf = ScanTransform::new(&geometry.laser, scan.tilt_rad);
    for (i, &r) in scan.ranges_m.iter().enumerate() {
        let r = r as f64;
        if !(r.is_finite() && r >= cfg.laser_min_range_m && r <= cfg.laser_max_range_m) {
            out.dropped += 1;
            continue;
        }
        let a = scan.angle_min_rad + i as f64 * scan.angle_increment_rad;
        // Paper frame (x right, y forward) to body: x_b = y + arm_base_x, y_b = -x.
        let p = tf.point(r, a);
        let (bx, by, bz) = (
            p.y + geometry.arm_base_x_m,
            -p.x,
            p.z + geometry.arm_base_z_m,
        );
        let x = pose.x_m + c * bx - s * by;
        let y = pose.y_m + s * bx + c * by;
        match map.fuse(x, y, bz + datum_m, var, scan.t_s) {
            Fusion::Initialised | Fusion::Fused => out.fused += 1,
            Fusion::Rejected => out.rejected += 1,
            Fusion::Dropped => out.dropped += 1,
        }
    }
    out
}

/// Eqs. 4-5 on a single scan: the maximum ground height (above the body's ground
/// plane) per yaw bin of `bin_rad` from `yaw_min_rad` to `yaw_max_rad`, keeping
/// points with `R - dr < r_A cos(phi_A) < R + dr`; NaN where no point fell.
pub fn scan_ground_profile(
    geometry: &RobotGeometry,
    scan: &LaserScan,
    yaw_min_rad: f64,
    yaw_max_rad: f64,
    bin_rad: f64,
    half_length_m: f64,
) -> Vec<f64> {
    let bins = (((yaw_max_rad - yaw_min_rad) / bin_rad).ceil().max(0.0)) as usize;
    let mut g = vec![f64::NAN; bins];
    for (i, &r) in scan.ranges_m.iter().enumerate() {
        let r = r as f64;
        if !(r.is_finite() && r > 0.0) {
            continue;
        }
        let a = scan.angle_min_rad + i as f64 * scan.angle_increment_rad;
        let p = laser_to_arm_base(&geometry.laser, r, a, scan.tilt_rad);
        let polar = arm_polar(&p);
        let rh = polar.horizontal_m();
        if !(rh > geometry.arm_length_m - half_length_m
            && rh < geometry.arm_length_m + half_length_m)
        {
            continue;
        }
        if !(polar.yaw_rad > yaw_min_rad && polar.yaw_rad < yaw_max_rad) {
            continue;
        }
        let b = ((polar.yaw_rad - yaw_min_rad) / bin_rad) as usize;
        if let Some(slot) = g.get_mut(b) {
            let z = p.z + geometry.arm_base_z_m;
            if slot.is_nan() || z > *slot {
                *slot = z;
            }
        }
    }
    g
}

/// Sliding maximum over `2 * half_bins + 1` bins: the paper's pulse-kernel widening
/// so no part of the head touches. A window holding an unknown (NaN) bin is unknown.
pub fn widen(ground_m: &[f64], half_bins: usize) -> Vec<f64> {
    let n = ground_m.len();
    (0..n)
        .map(|i| {
            let lo = i.saturating_sub(half_bins);
            let hi = (i + half_bins).min(n.saturating_sub(1));
            let mut m = f64::NEG_INFINITY;
            for &g in &ground_m[lo..=hi] {
                if g.is_nan() {
                    return f64::NAN;
                }
                m = m.max(g);
            }
            m
        })
        .collect()
}

/// Eq. 6: the lift that puts the coil `set_height_m` above the ground under it
/// and at least `clearance_m` above the highest ground under the whole head,
/// within the joint limits.
pub fn lift_for_ground(
    geometry: &RobotGeometry,
    local_m: f64,
    widened_m: f64,
    set_height_m: f64,
    clearance_m: f64,
) -> f64 {
    let z = (local_m + set_height_m).max(widened_m + clearance_m);
    geometry
        .lift_for_height(z)
        .clamp(geometry.lift_min_rad, geometry.lift_max_rad)
}

/// Lift angle as a function of sweep angle for the next sweeps.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SweepProfile {
    /// Time and pose the profile was computed for.
    pub t_s: f64,
    pub pose: Pose2,
    /// Yaw of bin 0's centre and the bin width (rad).
    pub yaw_min_rad: f64,
    pub bin_rad: f64,
    /// Ground under the coil per bin (m above the body's ground plane), NaN unknown.
    pub ground_m: Vec<f64>,
    /// Lift per bin (rad), NaN unknown.
    pub lift_rad: Vec<f64>,
}

impl SweepProfile {
    fn bin_of(&self, yaw_rad: f64) -> Option<usize> {
        if self.lift_rad.is_empty() || !yaw_rad.is_finite() {
            return None;
        }
        let b = ((yaw_rad - self.yaw_min_rad) / self.bin_rad).round();
        (b >= 0.0 && (b as usize) < self.lift_rad.len()).then_some(b as usize)
    }

    /// Lift at one yaw, if known.
    pub fn lift_at(&self, yaw_rad: f64) -> Option<f64> {
        self.bin_of(yaw_rad)
            .map(|b| self.lift_rad[b])
            .filter(|v| v.is_finite())
    }

    /// Highest lift over the yaw interval (either order), if every bin is known.
    pub fn lift_max_over(&self, yaw_a_rad: f64, yaw_b_rad: f64) -> Option<f64> {
        let (a, b) = (
            self.bin_of(yaw_a_rad.min(yaw_b_rad))?,
            self.bin_of(yaw_a_rad.max(yaw_b_rad))?,
        );
        let mut m = f64::NEG_INFINITY;
        for &v in &self.lift_rad[a..=b] {
            if !v.is_finite() {
                return None;
            }
            m = m.max(v);
        }
        Some(m)
    }

    /// Yaw of bin `i` (rad).
    pub fn yaw_of(&self, i: usize) -> f64 {
        self.yaw_min_rad + i as f64 * self.bin_rad
    }
}

/// Targets of the profile: the sweep interval and the heights to keep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfileRequest {
    pub yaw_min_rad: f64,
    pub yaw_max_rad: f64,
    pub set_height_m: f64,
    pub clearance_m: f64,
}

/// The profile of the annulus the head sweeps from `pose`, read from the map;
/// heights come back above the body's ground plane, at `datum_m` in the map.
pub fn map_profile(
    map: &HeightMap,
    geometry: &RobotGeometry,
    cfg: &ProfileConfig,
    pose: &Pose2,
    t_s: f64,
    req: &ProfileRequest,
    datum_m: f64,
) -> SweepProfile {
    let r_arm = geometry.arm_length_m;
    let half_w_bins = ((geometry.head_width_m / 2.0 / r_arm) / cfg.bin_rad).ceil() as usize;
    let lo = req.yaw_min_rad.min(req.yaw_max_rad) - half_w_bins as f64 * cfg.bin_rad;
    let hi = req.yaw_min_rad.max(req.yaw_max_rad) + half_w_bins as f64 * cfg.bin_rad;
    let bins = ((hi - lo) / cfg.bin_rad).round() as usize + 1;
    let band = geometry.head_length_m / 2.0 + cfg.radial_margin_m;
    let steps = ((2.0 * band) / cfg.radial_step_m).round().max(1.0) as usize;
    let (ps, pc) = pose.yaw_rad.sin_cos();
    let pivot = (
        pose.x_m + pc * geometry.arm_base_x_m,
        pose.y_m + ps * geometry.arm_base_x_m,
    );
    let min_known = ((steps + 1) as f64 * cfg.min_known_fraction).ceil() as usize;
    let mut band_max = vec![f64::NAN; bins];
    let mut local = vec![f64::NAN; bins];
    for b in 0..bins {
        let yaw = lo + b as f64 * cfg.bin_rad;
        let (s, c) = (pose.yaw_rad + yaw).sin_cos();
        let (mut known, mut m) = (0usize, f64::NEG_INFINITY);
        let (mut sum, mut n_local) = (0.0, 0usize);
        for j in 0..=steps {
            let dr = -band + j as f64 * cfg.radial_step_m;
            let r = r_arm + dr;
            let Some(cell) = map.get(pivot.0 + c * r, pivot.1 + s * r, t_s) else {
                continue;
            };
            if t_s - cell.t_s > cfg.max_cell_age_s {
                continue;
            }
            let ground = cell.height_m - datum_m;
            let h = ground + cfg.sigma_factor * cell.variance_m2.sqrt();
            known += 1;
            m = m.max(h);
            if dr.abs() <= cfg.coil_radius_m {
                sum += ground;
                n_local += 1;
            }
        }
        if known >= min_known {
            band_max[b] = m;
            local[b] = if n_local > 0 { sum / n_local as f64 } else { m };
        }
    }
    let wide = widen(&band_max, half_w_bins);
    let lift_rad = (0..bins)
        .map(|b| {
            if wide[b].is_nan() || local[b].is_nan() {
                f64::NAN
            } else {
                lift_for_ground(
                    geometry,
                    local[b],
                    wide[b],
                    req.set_height_m,
                    req.clearance_m,
                )
            }
        })
        .collect();
    SweepProfile {
        t_s,
        pose: *pose,
        yaw_min_rad: lo,
        bin_rad: cfg.bin_rad,
        ground_m: local,
        lift_rad,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::heightmap::HeightMapConfig;

    #[test]
    fn widening_takes_the_window_maximum() {
        let check = |g: &[f64], half: usize, want: &[f64]| {
            let got = widen(g, half);
            assert_eq!(got.len(), want.len());
            for (a, b) in got.iter().zip(want) {
                assert!(
                    (a.is_nan() && b.is_nan()) || (a - b).abs() < 1e-12,
                    "{g:?} half {half}: {got:?} != {want:?}"
                );
            }
        };
        check(
            &[0.0, 0.0, 0.05, 0.0, 0.0],
            1,
            &[0.0, 0.05, 0.05, 0.05, 0.0],
        );
        check(&[0.0, 0.0, 0.05, 0.0, 0.0], 0, &[0.0, 0.0, 0.05, 0.0, 0.0]);
        check(&[0.01, 0.02, 0.03], 5, &[0.03, 0.03, 0.03]);
        check(
            &[0.0, f64::NAN, 0.0, 0.0],
            1,
            &[f64::NAN, f64::NAN, f64::NAN, 0.0],
        );
    }

    #[test]
    fn lift_follows_eq6_and_the_isr_convention() {
        let g = RobotGeometry::default();
        let check = |local: f64, wide: f64, want_height: f64| {
            let lift = lift_for_ground(&g, local, wide, 0.10, 0.04);
            let want = (want_height / g.arm_length_m)
                .min(1.0)
                .asin()
                .clamp(g.lift_min_rad, g.lift_max_rad);
            assert!(
                (lift - want).abs() < 1e-12,
                "local {local} wide {wide}: {lift} != {want}"
            );
        };
        // Flat ground: asin(0.10 / 0.8475), as the ISR sweep node.
        check(0.0, 0.0, 0.10);
        // A 3 cm rise under the coil: 13 cm.
        check(0.03, 0.03, 0.13);
        // An 8 cm stone under the head's edge: clearance wins, 12 cm.
        check(0.0, 0.08, 0.12);
        // Unreachable: clamped to the joint limit.
        check(0.5, 0.5, 10.0);
    }

    /// A scan of flat ground `ground_m` below the body plane, cast with the frames
    /// module's ray so it is exactly consistent with the transform.
    fn flat_scan(g: &RobotGeometry, tilt_rad: f64, ground_m: f64) -> LaserScan {
        let n = 811;
        let inc = 1.5 * std::f64::consts::PI / 810.0;
        let amin = -std::f64::consts::FRAC_PI_4;
        let ranges = (0..n)
            .map(|i| {
                let (o, d) =
                    demine_common::frames::laser_ray_in_body(g, amin + i as f64 * inc, tilt_rad);
                if d.z < -1e-6 {
                    ((ground_m - o.z) / d.z) as f32
                } else {
                    f32::NAN
                }
            })
            .collect();
        LaserScan {
            t_s: 0.0,
            tilt_rad,
            angle_min_rad: amin,
            angle_increment_rad: inc,
            ranges_m: ranges,
        }
    }

    #[test]
    fn single_scan_profile_sees_flat_ground_in_the_annulus() {
        let g = RobotGeometry::default();
        // Tilt so the scan line crosses the annulus: the line at forward distance d
        // hits the arc R = 0.8475 at yaw acos(d / R).
        let scan = flat_scan(&g, -0.75, 0.02);
        let prof = scan_ground_profile(&g, &scan, -1.5, 1.5, 0.05, 0.1);
        let known: Vec<f64> = prof.iter().copied().filter(|v| !v.is_nan()).collect();
        assert!(!known.is_empty(), "no point fell in the annulus");
        for v in known {
            assert!((v - 0.02).abs() < 1e-6, "ground height {v}");
        }
    }

    #[test]
    fn map_profile_of_flat_ground_and_a_stone() {
        let g = RobotGeometry::default();
        let cfg = ProfileConfig {
            sigma_factor: 0.0,
            ..ProfileConfig::default()
        };
        let mut map = HeightMap::new(HeightMapConfig::default());
        let pose = Pose2 {
            x_m: 1.0,
            y_m: 2.0,
            yaw_rad: 0.5,
        };
        map.recentre(pose.x_m, pose.y_m);
        // Fill 3 m around with flat ground at 0 and a 6 cm stone of 4 cm at yaw 0 on the arc.
        let (s, c) = pose.yaw_rad.sin_cos();
        let px = pose.x_m + c * (g.arm_base_x_m + g.arm_length_m);
        let py = pose.y_m + s * (g.arm_base_x_m + g.arm_length_m);
        for i in -150..150 {
            for j in -150..150 {
                let (x, y) = (
                    pose.x_m + i as f64 * 0.01 + 0.005,
                    pose.y_m + j as f64 * 0.01 + 0.005,
                );
                let stone = (x - px).hypot(y - py) < 0.02;
                map.fuse(x, y, if stone { 0.06 } else { 0.0 }, 1e-6, 0.0);
            }
        }
        let req = ProfileRequest {
            yaw_min_rad: -0.8,
            yaw_max_rad: 0.8,
            set_height_m: 0.10,
            clearance_m: 0.04,
        };
        let prof = map_profile(&map, &g, &cfg, &pose, 0.0, &req, 0.0);
        let flat = g.lift_for_height(0.10);
        let stone = g.lift_for_height(0.10);
        // Far from the stone: flat ground lift; the head (0.56 m wide = +-0.33 rad)
        // over the stone keeps 4 cm clearance above 6 cm: 10 cm, same as the set height here.
        let at = |yaw: f64| prof.lift_at(yaw).expect("known");
        assert!((at(-0.7) - flat).abs() < 1e-6);
        assert!((at(0.2) - stone).abs() < 1e-6);
        // With 8 cm clearance the stone governs within +-0.33 rad and not beyond.
        let req8 = ProfileRequest {
            clearance_m: 0.08,
            ..req
        };
        let prof8 = map_profile(&map, &g, &cfg, &pose, 0.0, &req8, 0.0);
        let high = g.lift_for_height(0.14);
        assert!((prof8.lift_at(0.25).expect("known") - high).abs() < 1e-6);
        assert!((prof8.lift_at(-0.25).expect("known") - high).abs() < 1e-6);
        assert!((prof8.lift_at(0.5).expect("known") - flat).abs() < 1e-6);
        // Nothing known far outside the mapped square.
        let far = Pose2 { x_m: 20.0, ..pose };
        assert!(
            map_profile(&map, &g, &cfg, &far, 0.0, &req, 0.0)
                .lift_at(0.0)
                .is_none()
        );
        // A datum 5 cm up (the base on a rise) reads the same ground 5 cm lower.
        let up = map_profile(&map, &g, &cfg, &pose, 0.0, &req, 0.05);
        assert!((up.lift_at(-0.7).expect("known") - g.lift_for_height(0.05)).abs() < 1e-6);
    }
}
