//! Mission metrics the core computes: coverage of the field on a 5 cm grid
//! (cells a coil footprint has passed over, the HRATC judge's measure; the grid
//! itself lives in `demine_common::coverage`, shared with the base station's
//! report), head height statistics, alarms and time per mode.

use serde::{Deserialize, Serialize};

pub use demine_common::coverage::CoverageGrid;

/// Running mean / min / max.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Stats {
    pub n: u64,
    pub sum: f64,
    pub min: f64,
    pub max: f64,
}

impl Stats {
    pub fn add(&mut self, v: f64) {
        if !v.is_finite() {
            return;
        }
        if self.n == 0 {
            self.min = v;
            self.max = v;
        } else {
            self.min = self.min.min(v);
            self.max = self.max.max(v);
        }
        self.n += 1;
        self.sum += v;
    }

    pub fn mean(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            self.sum / self.n as f64
        }
    }
}

/// What a mission achieved, as reported to the base station.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MissionMetrics {
    pub field_area_m2: f64,
    pub area_covered_m2: f64,
    /// Share of the field's 5 cm cells a coil footprint has passed over.
    pub coverage_fraction: f64,
    /// Middle coil's height above the mapped ground while sweeping (m).
    pub head_height_mean_m: f64,
    pub head_height_min_m: f64,
    pub head_height_max_m: f64,
    pub head_height_samples: u64,
    /// Head-ground contacts reported by the hardware or simulator.
    pub head_contacts: u64,
    pub alarms_raised: u64,
    pub alarms_avoided: u64,
    pub alarms_ignored: u64,
    pub time_search_s: f64,
    pub time_shape_scan_s: f64,
    pub time_hold_s: f64,
    pub time_turning_s: f64,
    pub time_paused_s: f64,
    pub time_total_s: f64,
    pub distance_m: f64,
    /// Commands the wheel safety check refused.
    pub safety_refusals: u64,
    /// Short motions out of a corner where every other move was refused
    /// (`core::escape`).
    #[serde(default)]
    pub escapes: u64,
    /// Searched stretches driven slower because a reading rose toward the alarm
    /// threshold without reaching it (`AgentConfig::suspect_share`).
    #[serde(default)]
    pub suspect_slowdowns: u64,
    /// Legs of the plan given up because no escape let the robot drive them (their
    /// ground left to the gap lanes).
    #[serde(default)]
    pub legs_skipped: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_by_hand() {
        let mut s = Stats::default();
        for v in [0.1, 0.12, 0.08, f64::NAN] {
            s.add(v);
        }
        assert_eq!(s.n, 3);
        assert!((s.mean() - 0.1).abs() < 1e-12 && s.min == 0.08 && s.max == 0.12);
    }
}
