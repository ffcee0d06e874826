//! Alarm aggregation: alarms from any robot and any pass that fall within a
//! merge radius of each other become one target. Pure: no I/O, no clock.

/// A target as the aggregator tracks it.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetPoint {
    pub target_id: i64,
    pub x_m: f64,
    pub y_m: f64,
    /// Number of alarms merged in (the position is their running mean).
    pub alarms: u32,
}

/// Assigns alarms to targets.
#[derive(Debug, Clone)]
pub struct Aggregator {
    merge_radius_m: f64,
    targets: Vec<TargetPoint>,
}

/// What to do with an incoming alarm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Assignment {
    /// Merge into this existing target.
    Existing(i64),
    /// Create a new target here.
    New,
}

impl Aggregator {
    pub fn new(merge_radius_m: f64) -> Self {
        Self {
            merge_radius_m,
            targets: Vec::new(),
        }
    }

    /// Rebuilds the aggregator from stored targets (after a restart).
    pub fn with_targets(merge_radius_m: f64, targets: Vec<TargetPoint>) -> Self {
        Self {
            merge_radius_m,
            targets,
        }
    }

    /// The nearest target within the merge radius, if any.
    pub fn assign(&self, x_m: f64, y_m: f64) -> Assignment {
        let r2 = self.merge_radius_m * self.merge_radius_m;
        self.targets
            .iter()
            .map(|t| (t.target_id, (t.x_m - x_m).powi(2) + (t.y_m - y_m).powi(2)))
            .filter(|&(_, d2)| d2 <= r2)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(Assignment::New, |(id, _)| Assignment::Existing(id))
    }

    /// Records a new target created for an alarm.
    pub fn add(&mut self, target_id: i64, x_m: f64, y_m: f64) {
        self.targets.push(TargetPoint {
            target_id,
            x_m,
            y_m,
            alarms: 1,
        });
    }

    /// Merges an alarm position into a target's running mean position.
    pub fn merge(&mut self, target_id: i64, x_m: f64, y_m: f64) -> Option<(f64, f64)> {
        let t = self.targets.iter_mut().find(|t| t.target_id == target_id)?;
        let n = f64::from(t.alarms);
        t.x_m = (t.x_m * n + x_m) / (n + 1.0);
        t.y_m = (t.y_m * n + y_m) / (n + 1.0);
        t.alarms += 1;
        Some((t.x_m, t.y_m))
    }

    pub fn targets(&self) -> &[TargetPoint] {
        &self.targets
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(alarms: &[(f64, f64)], radius: f64, expected_targets: usize) {
        let mut agg = Aggregator::new(radius);
        let mut next = 1;
        for &(x, y) in alarms {
            match agg.assign(x, y) {
                Assignment::New => {
                    agg.add(next, x, y);
                    next += 1;
                }
                Assignment::Existing(id) => {
                    agg.merge(id, x, y);
                }
            }
        }
        assert_eq!(agg.targets().len(), expected_targets, "{alarms:?}");
    }

    #[test]
    fn nearby_alarms_merge_and_far_ones_do_not() {
        check(&[(0.0, 0.0), (0.2, 0.1)], 0.5, 1);
        check(&[(0.0, 0.0), (1.0, 0.0)], 0.5, 2);
        check(&[(0.0, 0.0), (0.49, 0.0), (5.0, 5.0), (5.1, 5.0)], 0.5, 2);
        check(&[], 0.5, 0);
    }

    #[test]
    fn merged_position_is_the_mean() {
        let mut agg = Aggregator::new(0.5);
        agg.add(1, 0.0, 0.0);
        assert_eq!(agg.merge(1, 0.2, 0.4), Some((0.1, 0.2)));
        assert_eq!(agg.assign(0.3, 0.3), Assignment::Existing(1));
    }
}
