//! Alarm aggregation: alarms from any robot and any pass that fall within a
//! merge radius of each other, or near a target's reconstructed outline, become
//! one target. Pure: no I/O, no clock.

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

    /// Targets whose position lies within `reach_m` of the point, nearest first:
    /// the candidates for an outline merge.
    pub fn within(&self, x_m: f64, y_m: f64, reach_m: f64) -> Vec<i64> {
        let mut near: Vec<(f64, i64)> = self
            .targets
            .iter()
            .map(|t| ((t.x_m - x_m).hypot(t.y_m - y_m), t.target_id))
            .filter(|&(d, _)| d <= reach_m)
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        near.into_iter().map(|(_, id)| id).collect()
    }
}

/// Distance (m) from a point to an outline given as polygons of rings (the first
/// ring of each the outer edge, the rest holes): 0 inside the shape, else to the
/// nearest edge. `None` for an outline without a ring of three points.
pub fn distance_to_outline(x_m: f64, y_m: f64, polygons: &[Vec<Vec<[f64; 2]>>]) -> Option<f64> {
    let rings: Vec<&Vec<[f64; 2]>> = polygons.iter().flatten().filter(|r| r.len() >= 3).collect();
    let nearest = rings
        .iter()
        .map(|ring| demine_common::geometry::distance_to_ring(ring, x_m, y_m))
        .reduce(f64::min)?;
    // Even-odd over every ring: a hole's inside is outside the shape.
    let inside = demine_common::geometry::inside_rings(&rings, x_m, y_m);
    Some(if inside { 0.0 } else { nearest })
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
    fn a_point_inside_an_outline_is_at_zero_and_one_outside_at_its_edge_distance() {
        // A 1 m square with a 0.4 m square hole in its middle.
        let square =
            |x0: f64, y0: f64, s: f64| vec![[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]];
        let shape = vec![vec![square(0.0, 0.0, 1.0), square(0.3, 0.3, 0.4)]];
        let d = |x, y| distance_to_outline(x, y, &shape).expect("a ring");
        assert_eq!(d(0.1, 0.5), 0.0);
        assert!((d(1.2, 0.5) - 0.2).abs() < 1e-9);
        assert!((d(1.3, 1.4) - 0.5).abs() < 1e-9);
        // In the hole: outside the shape, 0.2 m from the hole's edge.
        assert!((d(0.5, 0.5) - 0.2).abs() < 1e-9);
        assert_eq!(distance_to_outline(0.0, 0.0, &[]), None);
        assert_eq!(
            distance_to_outline(0.0, 0.0, &[vec![vec![[0.0, 0.0], [1.0, 0.0]]]]),
            None
        );
    }

    #[test]
    fn candidates_for_an_outline_merge_come_nearest_first() {
        let agg = Aggregator::with_targets(
            0.5,
            [(1, 0.0, 0.0), (2, 0.9, 0.0), (3, 0.5, 0.0), (4, 5.0, 0.0)]
                .into_iter()
                .map(|(target_id, x_m, y_m)| TargetPoint {
                    target_id,
                    x_m,
                    y_m,
                    alarms: 1,
                })
                .collect(),
        );
        assert_eq!(agg.within(1.0, 0.0, 1.5), vec![2, 3, 1]);
        assert!(agg.within(10.0, 10.0, 1.5).is_empty());
    }

    #[test]
    fn merged_position_is_the_mean() {
        let mut agg = Aggregator::new(0.5);
        agg.add(1, 0.0, 0.0);
        assert_eq!(agg.merge(1, 0.2, 0.4), Some((0.1, 0.2)));
        assert_eq!(agg.assign(0.3, 0.3), Assignment::Existing(1));
    }
}
