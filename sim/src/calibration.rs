//! Comparison of the simulated detector with the real VMP3 recordings
//! (`sim/data/vmp3/`, copied from the HRATC framework's signature maps): map
//! statistics (polarity, peak, half-maximum and 5 % widths, radial profile)
//! computed the same way for a real map and for a simulated map of a small
//! reference object. Used by the calibration test and the `calibrate` example.

use std::path::Path;

use crate::error::SimError;
use crate::scenario::{Material, Scenario, Shape, TargetKind, TargetSpec};
use crate::sim::Simulator;

/// A rectangular grid of values, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub rows: usize,
    pub cols: usize,
    pub values: Vec<f64>,
}

impl Grid {
    fn at(&self, r: usize, c: usize) -> f64 {
        self.values[r * self.cols + c]
    }
}

/// Reads a CSV grid of numbers (one row per line).
pub fn read_csv_grid(path: &Path) -> Result<Grid, SimError> {
    let text = std::fs::read_to_string(path).map_err(|e| SimError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    let bad = |reason: String| SimError::Invalid {
        scenario: path.display().to_string(),
        reason,
    };
    let mut values = Vec::new();
    let mut cols = 0;
    let mut rows = 0;
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let row: Result<Vec<f64>, _> = line.split(',').map(|v| v.trim().parse::<f64>()).collect();
        let row = row.map_err(|e| bad(format!("line {}: {e}", i + 1)))?;
        if rows == 0 {
            cols = row.len();
        } else if row.len() != cols {
            return Err(bad(format!(
                "line {} has {} values, expected {cols}",
                i + 1,
                row.len()
            )));
        }
        values.extend(row);
        rows += 1;
    }
    if rows < 3 || cols < 3 {
        return Err(bad(format!("grid too small: {rows} x {cols}")));
    }
    Ok(Grid { rows, cols, values })
}

/// Shape statistics of one signal map.
#[derive(Debug, Clone, PartialEq)]
pub struct MapStats {
    /// Median of the border cells (the no-metal baseline).
    pub baseline: f64,
    /// Deviation from the baseline with the largest magnitude (signed).
    pub peak: f64,
    /// Cells along the row and column through the peak reaching half the peak
    /// (mean of the two), and reaching 5 % of it.
    pub half_max_width: f64,
    pub width_5pct: f64,
    /// Ring means of deviation / peak around the peak cell, 1 cell per ring.
    pub radial_profile: Vec<f64>,
}

impl MapStats {
    /// 5 % width over half-maximum width: the skirt ratio.
    pub fn skirt_ratio(&self) -> f64 {
        self.width_5pct / self.half_max_width
    }

    /// Radius (cells, interpolated) where the radial profile first falls to half.
    pub fn half_max_radius(&self) -> f64 {
        profile_crossing(&self.radial_profile, 0.5)
    }
}

/// Interpolated radius where a decreasing profile first falls to `level`.
pub fn profile_crossing(profile: &[f64], level: f64) -> f64 {
    for i in 1..profile.len() {
        if profile[i] <= level {
            let (a, b) = (profile[i - 1], profile[i]);
            return (i - 1) as f64 + (a - level) / (a - b).max(1e-12);
        }
    }
    profile.len() as f64
}

/// Computes the statistics of a map.
pub fn map_stats(g: &Grid) -> MapStats {
    let mut border = Vec::new();
    for c in 0..g.cols {
        border.push(g.at(0, c));
        border.push(g.at(g.rows - 1, c));
    }
    for r in 0..g.rows {
        border.push(g.at(r, 0));
        border.push(g.at(r, g.cols - 1));
    }
    border.sort_by(f64::total_cmp);
    let baseline = border[border.len() / 2];
    let (mut pr, mut pc, mut peak) = (0, 0, 0.0f64);
    for r in 0..g.rows {
        for c in 0..g.cols {
            let d = g.at(r, c) - baseline;
            if d.abs() > peak.abs() {
                (pr, pc, peak) = (r, c, d);
            }
        }
    }
    let frac = |r: usize, c: usize| {
        if peak == 0.0 {
            0.0
        } else {
            (g.at(r, c) - baseline) / peak
        }
    };
    let width = |level: f64| {
        let row = (0..g.cols).filter(|&c| frac(pr, c) >= level).count();
        let col = (0..g.rows).filter(|&r| frac(r, pc) >= level).count();
        (row + col) as f64 / 2.0
    };
    let max_r = g.rows.max(g.cols);
    let mut sums = vec![0.0; max_r];
    let mut counts = vec![0usize; max_r];
    for r in 0..g.rows {
        for c in 0..g.cols {
            let d = ((r as f64 - pr as f64).powi(2) + (c as f64 - pc as f64).powi(2)).sqrt();
            let k = d.round() as usize;
            if k < max_r {
                sums[k] += frac(r, c);
                counts[k] += 1;
            }
        }
    }
    let radial_profile = sums
        .iter()
        .zip(&counts)
        .take_while(|(_, n)| **n > 0)
        .map(|(s, n)| s / *n as f64)
        .collect();
    MapStats {
        baseline,
        peak,
        half_max_width: width(0.5),
        width_5pct: width(0.05),
        radial_profile,
    }
}

/// The small reference object of the calibration: a 5 cm steel disc, 1 mm thick,
/// lying on flat asphalt.
pub fn reference_target() -> TargetSpec {
    TargetSpec {
        id: "reference".into(),
        kind: TargetKind::Clutter,
        material: Material::Steel,
        x_m: 0.0,
        y_m: 0.0,
        depth_m: 0.0,
        yaw_deg: 0.0,
        dip_deg: 0.0,
        shape: Shape::Disc {
            diameter_m: 0.05,
            thickness_m: 0.001,
        },
    }
}

/// Noiseless maps (channels 0, 1, 2, baseline of the middle coil included) of a
/// coil at `height_m` over `target` on flat asphalt: `n x n` cells of `pitch_m`.
pub fn simulated_maps(
    target: &TargetSpec,
    height_m: f64,
    pitch_m: f64,
    n: usize,
) -> Result<[Grid; 3], SimError> {
    let mut scenario = crate::scenario::load_scenario("seed-I-0")?;
    scenario.name = "calibration".into();
    scenario.targets = vec![target.clone()];
    let sim = Simulator::new(&Scenario { ..scenario }, 0)?;
    let mut maps = [0, 1, 2].map(|_| Grid {
        rows: n,
        cols: n,
        values: Vec::with_capacity(n * n),
    });
    let half = (n as f64 - 1.0) / 2.0;
    for r in 0..n {
        for c in 0..n {
            let x = target.x_m + (c as f64 - half) * pitch_m;
            let y = target.y_m + (r as f64 - half) * pitch_m;
            let z = sim.ground_height(x, y) + height_m;
            let v = sim.detector_response_at(x, y, z);
            for (k, m) in maps.iter_mut().enumerate() {
                m.values
                    .push(f64::from(crate::detector::BASELINES[1][k]) + v[k]);
            }
        }
    }
    Ok(maps)
}

/// Pearson correlation of two profiles sampled at the same points.
pub fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()) as f64;
    let ma = a.iter().sum::<f64>() / n;
    let mb = b.iter().sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    sab / (saa * sbb).sqrt().max(1e-300)
}

/// Samples a radial profile at radius `r` (cells), linearly interpolated.
pub fn profile_at(profile: &[f64], r: f64) -> f64 {
    let i = r.floor() as usize;
    if i + 1 >= profile.len() {
        return profile.last().copied().unwrap_or(0.0);
    }
    let t = r - i as f64;
    profile[i] * (1.0 - t) + profile[i + 1] * t
}

#[cfg(test)]
mod tests {
    use super::*;

    const OBJECTS: [&str; 3] = ["Mine01", "Metal01", "Metal02"];

    fn real(object: &str, channel: usize) -> Result<MapStats, SimError> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("data/vmp3/{object}/coilMch{channel}.csv"));
        Ok(map_stats(&read_csv_grid(&path)?))
    }

    #[test]
    fn simulated_detector_resembles_the_real_vmp3() -> Result<(), SimError> {
        let maps = simulated_maps(&reference_target(), 0.10, 0.01, 81)?;
        let sim: Vec<MapStats> = maps.iter().map(map_stats).collect();
        for object in OBJECTS {
            for ch in 0..3 {
                let r = real(object, ch)?;
                // Same polarity per channel.
                assert_eq!(
                    r.peak.signum(),
                    sim[ch].peak.signum(),
                    "{object} ch{ch}: real {} sim {}",
                    r.peak,
                    sim[ch].peak
                );
                // Comparable amplitude: within a factor 2 of the real peak.
                let ratio = sim[ch].peak / r.peak;
                assert!(
                    (0.5..=2.0).contains(&ratio),
                    "{object} ch{ch}: sim peak {} vs real {}",
                    sim[ch].peak,
                    r.peak
                );
            }
            // Channel 3 decays from its peak like the real one (radius in half-max radii).
            let r = real(object, 2)?;
            let (rr, rs) = (r.half_max_radius(), sim[2].half_max_radius());
            let xs: Vec<f64> = (0..=20).map(|k| k as f64 * 0.1).collect();
            let pr: Vec<f64> = xs
                .iter()
                .map(|x| profile_at(&r.radial_profile, x * rr))
                .collect();
            let ps: Vec<f64> = xs
                .iter()
                .map(|x| profile_at(&sim[2].radial_profile, x * rs))
                .collect();
            assert!(
                correlation(&pr, &ps) > 0.95,
                "{object}: profiles {pr:?} vs {ps:?}"
            );
            assert!(
                ps.windows(2).all(|w| w[1] <= w[0] + 1e-9),
                "sim profile must decay monotonically: {ps:?}"
            );
            // Documented difference: the real skirt is heavier.
            assert!(
                r.skirt_ratio() > sim[2].skirt_ratio(),
                "{object}: real skirt {} sim {}",
                r.skirt_ratio(),
                sim[2].skirt_ratio()
            );
        }
        // Channel 3 peak of the reference object at 10 cm within a factor 2 of +4000..+5200.
        assert!(
            (2000.0..=10_400.0).contains(&sim[2].peak),
            "sim ch2 peak {}",
            sim[2].peak
        );
        Ok(())
    }

    #[test]
    fn channel_three_grows_monotonically_as_the_coil_approaches() -> Result<(), SimError> {
        // (material, shape) over which the coil descends from 40 cm to 2 cm.
        let cases = [
            (
                Material::Steel,
                Shape::Disc {
                    diameter_m: 0.05,
                    thickness_m: 0.001,
                },
            ),
            (
                Material::Copper,
                Shape::Sphere {
                    diameter_m: 0.03,
                    shell_m: 0.0,
                },
            ),
            (
                Material::Aluminium,
                Shape::Plate {
                    length_m: 0.1,
                    width_m: 0.05,
                    thickness_m: 0.002,
                },
            ),
            (Material::Steel, crate::builtin::strip_e()),
        ];
        for (material, shape) in cases {
            let target = TargetSpec {
                material,
                shape,
                ..reference_target()
            };
            let mut last = f64::NEG_INFINITY;
            for k in 0..20 {
                let h = 0.40 - k as f64 * 0.02;
                let [_, _, ch2] = simulated_maps(&target, h, 0.01, 1)?;
                let v = ch2.values[0] - f64::from(crate::detector::BASELINES[1][2]);
                assert!(v > last, "{material:?}: ch2 {v} at {h} m not above {last}");
                last = v;
            }
        }
        Ok(())
    }
}
