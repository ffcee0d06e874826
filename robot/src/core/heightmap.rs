//! Rolling elevation map in the field frame: per-cell height and variance fused
//! with a 1-D Kalman update and Mahalanobis outlier gating.
//!
//! The anchor is ANYbotics' elevation_mapping: a point of height `z` and variance
//! `s2` is fused into a cell `(h, v)` as `h' = (s2 h + v z) / (s2 + v)`,
//! `v' = v s2 / (v + s2)` when its Mahalanobis distance `|z - h| / sqrt(v + s2)` is
//! under the gate (2.5); otherwise the point is rejected and only inflates the
//! cell's variance, so a single bad scan cannot move the surface but a lasting
//! change is accepted after a few scans. Variance also grows with the cell's age
//! (process noise), so fresh data outweighs data taken under another body attitude.
//!
//! Storage is a square circular buffer: cell `(i, j)` of the infinite field grid
//! lives in slot `(i mod n, j mod n)` and remembers its key, so moving the window
//! never copies data and a slot reused by another cell reads as empty. Points
//! farther than half the window from the robot are dropped so they cannot evict
//! cells around it.
//!
//! Vegetation: a beam may return from grass tops or pass through to the ground.
//! A rejected point *below* a cell's estimate is kept as the cell's low layer;
//! once low returns have come at `low_hits_to_trust` separate times, reads give
//! the low layer (the head may brush grass, not soil or stones). One bad scan
//! adds one low hit at most, so it still cannot pull the surface down.
//!
//! Heights are above the body's ground plane (see `demine_common::frames`).

use serde::{Deserialize, Serialize};

/// Height map parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeightMapConfig {
    /// Cell edge (m). 2 cm: in grass a 1 cm cell sees too few returns for the two
    /// low ones that reveal the ground under it, so the head rode over the grass
    /// tops (docs/field-guide.md, "2026-12-21, later: the head rides over grass").
    pub cell_m: f64,
    /// log2 of the window's cells per side (9 = 512 cells = 10.24 m at 2 cm).
    pub size_log2: u32,
    /// Mahalanobis gate of the fusion.
    pub mahalanobis_gate: f64,
    /// Variance added to a cell by each rejected point (m^2).
    pub outlier_inflation_m2: f64,
    /// Variance growth of a cell per second of age (m^2/s).
    pub process_noise_m2_s: f64,
    /// Floor of a cell's variance (m^2).
    pub min_variance_m2: f64,
    /// Low returns at separate times needed before reads use the low layer.
    pub low_hits_to_trust: u16,
    /// A low return must lie this far below the estimate (m): grass, not noise.
    pub low_layer_min_gap_m: f64,
}

impl Default for HeightMapConfig {
    fn default() -> Self {
        Self {
            cell_m: 0.02,
            size_log2: 9,
            mahalanobis_gate: 2.5,
            outlier_inflation_m2: 1.0e-4,
            process_noise_m2_s: 1.0e-4,
            min_variance_m2: 1.0e-6,
            low_hits_to_trust: 2,
            low_layer_min_gap_m: 0.03,
        }
    }
}

/// What the map knows about one cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellEstimate {
    pub height_m: f64,
    pub variance_m2: f64,
    /// Time of the cell's last observation (s); its age growth is folded into the variance then.
    pub t_s: f64,
}

#[derive(Debug, Clone, Copy)]
struct Slot {
    key: (i32, i32),
    height_m: f32,
    variance_m2: f32,
    low_m: f32,
    low_hits: u16,
    low_t_s: f32,
    t_s: f64,
}

const EMPTY_KEY: (i32, i32) = (i32::MIN, i32::MIN);

/// Outcome of fusing one point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fusion {
    /// First point of the cell.
    Initialised,
    /// Fused by the Kalman update.
    Fused,
    /// Rejected as an outlier (the cell's variance grew).
    Rejected,
    /// Outside the window around the robot, or not finite.
    Dropped,
}

/// The rolling elevation map.
#[derive(Debug, Clone)]
pub struct HeightMap {
    cfg: HeightMapConfig,
    n: usize,
    mask: i64,
    slots: Vec<Slot>,
    centre: (i32, i32),
}

impl HeightMap {
    pub fn new(cfg: HeightMapConfig) -> Self {
        let log2 = cfg.size_log2.clamp(4, 12);
        let n = 1usize << log2;
        let empty = Slot {
            key: EMPTY_KEY,
            height_m: 0.0,
            variance_m2: 0.0,
            low_m: 0.0,
            low_hits: 0,
            low_t_s: 0.0,
            t_s: f64::NEG_INFINITY,
        };
        Self {
            cfg,
            n,
            mask: (n as i64) - 1,
            slots: vec![empty; n * n],
            centre: (0, 0),
        }
    }

    pub fn config(&self) -> &HeightMapConfig {
        &self.cfg
    }

    /// Side of the window (m).
    pub fn window_m(&self) -> f64 {
        self.n as f64 * self.cfg.cell_m
    }

    /// Moves the window's centre (the robot's position), in field metres.
    pub fn recentre(&mut self, x_m: f64, y_m: f64) {
        self.centre = (self.key_of(x_m), self.key_of(y_m));
    }

    fn key_of(&self, v_m: f64) -> i32 {
        let k = (v_m / self.cfg.cell_m).floor();
        k.clamp(i32::MIN as f64 + 1.0, i32::MAX as f64) as i32
    }

    fn in_window(&self, key: (i32, i32)) -> bool {
        let half = (self.n / 2) as i64 - 1;
        (key.0 as i64 - self.centre.0 as i64).abs() <= half
            && (key.1 as i64 - self.centre.1 as i64).abs() <= half
    }

    fn index(&self, key: (i32, i32)) -> usize {
        let i = (key.0 as i64 & self.mask) as usize;
        let j = (key.1 as i64 & self.mask) as usize;
        j * self.n + i
    }

    /// Fuses a point of height `z_m` with variance `variance_m2` observed at `t_s`.
    pub fn fuse(&mut self, x_m: f64, y_m: f64, z_m: f64, variance_m2: f64, t_s: f64) -> Fusion {
        if !(x_m.is_finite() && y_m.is_finite() && z_m.is_finite() && variance_m2 > 0.0) {
            return Fusion::Dropped;
        }
        let key = (self.key_of(x_m), self.key_of(y_m));
        if !self.in_window(key) {
            return Fusion::Dropped;
        }
        let cfg = self.cfg;
        let idx = self.index(key);
        let slot = &mut self.slots[idx];
        let s2 = variance_m2.max(cfg.min_variance_m2);
        if slot.key != key {
            *slot = Slot {
                key,
                height_m: z_m as f32,
                variance_m2: s2 as f32,
                low_m: 0.0,
                low_hits: 0,
                low_t_s: 0.0,
                t_s,
            };
            return Fusion::Initialised;
        }
        let age_s = (t_s - slot.t_s).max(0.0);
        let v = (slot.variance_m2 as f64 + cfg.process_noise_m2_s * age_s).max(cfg.min_variance_m2);
        let h = slot.height_m as f64;
        let d = (z_m - h).abs() / (v + s2).sqrt();
        if d < cfg.mahalanobis_gate {
            slot.height_m = ((s2 * h + v * z_m) / (s2 + v)) as f32;
            slot.variance_m2 = (v * s2 / (v + s2)).max(cfg.min_variance_m2) as f32;
            slot.t_s = t_s;
            Fusion::Fused
        } else {
            slot.variance_m2 = (v + cfg.outlier_inflation_m2) as f32;
            slot.t_s = t_s;
            if z_m < h - cfg.low_layer_min_gap_m {
                if slot.low_hits == 0 {
                    slot.low_m = z_m as f32;
                    slot.low_hits = 1;
                    slot.low_t_s = t_s as f32;
                } else {
                    slot.low_m = (0.5 * (slot.low_m as f64 + z_m)) as f32;
                    if (t_s as f32 - slot.low_t_s).abs() > 0.02 {
                        slot.low_hits = slot.low_hits.saturating_add(1);
                        slot.low_t_s = t_s as f32;
                    }
                }
            }
            Fusion::Rejected
        }
    }

    /// The cell holding field point `(x_m, y_m)`, if the map has data for it.
    /// The variance includes the growth since the last update at time `t_s`.
    pub fn get(&self, x_m: f64, y_m: f64, t_s: f64) -> Option<CellEstimate> {
        if !(x_m.is_finite() && y_m.is_finite()) {
            return None;
        }
        let key = (self.key_of(x_m), self.key_of(y_m));
        let slot = &self.slots[self.index(key)];
        if slot.key != key {
            return None;
        }
        let age_s = (t_s - slot.t_s).max(0.0);
        if self.low_trusted(slot) {
            return Some(CellEstimate {
                height_m: slot.low_m as f64,
                variance_m2: self.cfg.min_variance_m2,
                t_s: slot.t_s,
            });
        }
        Some(CellEstimate {
            height_m: slot.height_m as f64,
            variance_m2: slot.variance_m2 as f64 + self.cfg.process_noise_m2_s * age_s,
            t_s: slot.t_s,
        })
    }

    fn low_trusted(&self, slot: &Slot) -> bool {
        slot.low_hits >= self.cfg.low_hits_to_trust && slot.low_m < slot.height_m
    }

    /// Height of the cell at a field point, if known.
    pub fn height_at(&self, x_m: f64, y_m: f64) -> Option<f64> {
        let key = (self.key_of(x_m), self.key_of(y_m));
        let slot = &self.slots[self.index(key)];
        if slot.key != key {
            return None;
        }
        Some(if self.low_trusted(slot) {
            slot.low_m as f64
        } else {
            slot.height_m as f64
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> HeightMap {
        HeightMap::new(HeightMapConfig {
            process_noise_m2_s: 0.0,
            ..HeightMapConfig::default()
        })
    }

    #[test]
    fn kalman_update_matches_hand_computation() {
        let mut m = map();
        assert_eq!(m.fuse(0.005, 0.005, 0.10, 1e-4, 0.0), Fusion::Initialised);
        // Second point 0.12 with variance 1e-4: distance 0.02 / sqrt(2e-4) = 1.41 < 2.5.
        assert_eq!(m.fuse(0.005, 0.005, 0.12, 1e-4, 0.1), Fusion::Fused);
        let c = m.get(0.005, 0.005, 0.1).expect("cell");
        assert!((c.height_m - 0.11).abs() < 1e-6, "{c:?}");
        assert!((c.variance_m2 - 0.5e-4).abs() < 1e-9, "{c:?}");
        // Unequal variances: (s2 h + v z) / (s2 + v) with v = 0.5e-4, s2 = 1.5e-4, z = 0.13.
        assert_eq!(m.fuse(0.005, 0.005, 0.13, 1.5e-4, 0.2), Fusion::Fused);
        let c = m.get(0.005, 0.005, 0.2).expect("cell");
        let want = (1.5e-4 * 0.11 + 0.5e-4 * 0.13) / 2.0e-4;
        assert!((c.height_m - want).abs() < 1e-6, "{c:?} want {want}");
    }

    #[test]
    fn outlier_is_rejected_then_a_lasting_change_is_accepted() {
        let mut m = map();
        for k in 0..10 {
            m.fuse(1.0, 1.0, 0.05, 1e-4, k as f64 * 0.05);
        }
        // A point 20 cm below: a bad scan. Rejected; the height does not move.
        assert_eq!(m.fuse(1.0, 1.0, -0.15, 1e-4, 1.0), Fusion::Rejected);
        let c = m.get(1.0, 1.0, 1.0).expect("cell");
        assert!((c.height_m - 0.05).abs() < 1e-6);
        // Repeated, the change wins once the inflated variance lets it through.
        let accepted = (0..100)
            .any(|k| m.fuse(1.0, 1.0, -0.15, 1e-4, 1.0 + k as f64 * 0.05) != Fusion::Rejected);
        assert!(accepted);
    }

    #[test]
    fn repeated_returns_through_grass_win_over_its_tops() {
        let mut m = map();
        // Grass tops at 12 cm first, then ground returns at 0 between them.
        for k in 0..5 {
            m.fuse(2.0, 2.0, 0.12, 1e-4, k as f64 * 0.1);
        }
        m.fuse(2.0, 2.0, 0.0, 1e-4, 0.6);
        assert!(
            (m.height_at(2.0, 2.0).expect("cell") - 0.12).abs() < 1e-6,
            "one low return must not count"
        );
        m.fuse(2.0, 2.0, 0.0, 1e-4, 0.7);
        assert!(
            m.height_at(2.0, 2.0).expect("cell").abs() < 1e-6,
            "two low returns reveal the ground"
        );
    }

    #[test]
    fn circular_buffer_forgets_cells_that_left_the_window() {
        let mut m = map();
        m.recentre(0.0, 0.0);
        m.fuse(0.5, 0.5, 0.2, 1e-4, 0.0);
        assert!(m.get(0.5, 0.5, 0.0).is_some());
        // The same slot one window away: a different key reads as empty.
        let w = m.window_m();
        assert!(m.get(0.5 + w, 0.5, 0.0).is_none());
        // A point outside the window around the robot is dropped.
        assert_eq!(m.fuse(0.5 + w, 0.5, 0.0, 1e-4, 0.0), Fusion::Dropped);
        m.recentre(w, 0.0);
        assert_eq!(m.fuse(0.5 + w, 0.5, 0.0, 1e-4, 0.0), Fusion::Initialised);
        assert!(m.get(0.5, 0.5, 0.0).is_none());
        assert_eq!(m.fuse(f64::NAN, 0.5, 0.0, 1e-4, 0.0), Fusion::Dropped);
    }
}
