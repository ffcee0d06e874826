//! The mission report: what the robots covered and found, scored against the
//! simulator's ground truth with the HRATC rules (a target counts as found when
//! an alarm lies within 0.5 m of it).

use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use demine_basestation::mission_report::{self, TargetSummary};
use demine_basestation::service::{BaseState, with_store};
use demine_basestation::store::Store;
use demine_robot::runtime::RunOutcome;
use demine_sim::scenario::Scenario;
use serde::Serialize;
use serde_json::{Value, json};

/// HRATC detection radius (m).
pub const FOUND_RADIUS_M: f64 = 0.5;

/// One true or reported target.
#[derive(Debug, Clone, Serialize)]
pub struct TargetLine {
    pub id: String,
    /// `mine`, `uxo`, `clutter`, or `none` for a false alarm.
    pub truth_kind: String,
    pub found: bool,
    pub class: Option<String>,
    pub decision: Option<String>,
    pub iou: Option<f64>,
    /// IoU that forgives the outline's placement by 2 cm (the quality harness's
    /// IoU±2): for a wire, whose 5 mm footprint plain IoU barely meets, the score
    /// that says whether its course was found.
    pub iou_pm2: Option<f64>,
}

/// The report `demine demo --report` writes.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub sim_time_s: f64,
    pub mission_complete: bool,
    pub field_area_m2: f64,
    pub coverage_fraction: f64,
    /// The truth's counts: known only with a scenario (`null` in a report from a
    /// real mission's store).
    pub targets_total: Option<usize>,
    pub targets_found: Option<usize>,
    pub false_alarms: Option<usize>,
    pub missed_targets: Option<usize>,
    pub wheel_incursions: u64,
    pub head_contacts: u64,
    pub head_height_mean_m: f64,
    pub head_height_max_m: f64,
    pub time_search_s: f64,
    pub time_shape_scan_s: f64,
    pub time_hold_s: f64,
    pub robots: Vec<Value>,
    pub targets: Vec<TargetLine>,
}

fn polygon_area(p: &[[f64; 2]]) -> f64 {
    (0..p.len())
        .map(|i| p[i][0] * p[(i + 1) % p.len()][1] - p[(i + 1) % p.len()][0] * p[i][1])
        .sum::<f64>()
        .abs()
        / 2.0
}

/// Scores the robots' outcomes and the base station's targets against the scenario.
pub async fn build(
    scenario: &Scenario,
    outcomes: &[RunOutcome],
    state: &Arc<BaseState>,
) -> anyhow::Result<Report> {
    let field_area_m2 = polygon_area(&scenario.field);
    let covered: f64 = outcomes.iter().map(|o| o.metrics.area_covered_m2).sum();
    let alarms: Vec<(f64, f64)> = outcomes
        .iter()
        .flat_map(|o| o.alarms.iter().map(|a| (a.x_m, a.y_m)))
        .collect();
    let base_targets = with_store(&state.store, |s| mission_report::targets(s)).await?;
    let (lines, found, false_alarms) = score(scenario, &alarms, &base_targets);
    let n_h: u64 = outcomes.iter().map(|o| o.metrics.head_height_samples).sum();
    let head_height_mean_m = if n_h > 0 {
        outcomes
            .iter()
            .map(|o| o.metrics.head_height_mean_m * o.metrics.head_height_samples as f64)
            .sum::<f64>()
            / n_h as f64
    } else {
        0.0
    };
    Ok(Report {
        sim_time_s: outcomes.iter().map(|o| o.sim_time_s).fold(0.0, f64::max),
        mission_complete: !outcomes.is_empty() && outcomes.iter().all(|o| o.mission_complete),
        field_area_m2,
        coverage_fraction: if field_area_m2 > 0.0 {
            (covered / field_area_m2).min(1.0)
        } else {
            0.0
        },
        targets_total: Some(scenario.targets.len()),
        targets_found: Some(found),
        false_alarms: Some(false_alarms),
        missed_targets: Some(scenario.targets.len() - found),
        wheel_incursions: outcomes.iter().map(|o| o.wheel_incursions).sum(),
        head_contacts: outcomes.iter().map(|o| o.metrics.head_contacts).sum(),
        head_height_mean_m,
        head_height_max_m: outcomes
            .iter()
            .map(|o| o.metrics.head_height_max_m)
            .fold(0.0, f64::max),
        time_search_s: outcomes.iter().map(|o| o.metrics.time_search_s).sum(),
        time_shape_scan_s: outcomes.iter().map(|o| o.metrics.time_shape_scan_s).sum(),
        time_hold_s: outcomes.iter().map(|o| o.metrics.time_hold_s).sum(),
        robots: outcomes.iter().map(|o| json!(o)).collect(),
        targets: lines,
    })
}

/// Scores alarms and the base station's targets against the scenario's truth with
/// the HRATC rule: a true target is found when an alarm lies within 0.5 m of it; it
/// takes the class, decision and outline of the nearest base target within 0.5 m; an
/// alarm near no true target is a false alarm. Returns the lines (true targets, then
/// false alarms), the number found and the number of false alarms.
pub fn score(
    scenario: &Scenario,
    alarms: &[(f64, f64)],
    base_targets: &[TargetSummary],
) -> (Vec<TargetLine>, usize, usize) {
    let mut lines = Vec::new();
    let mut found = 0;
    for t in &scenario.targets {
        let is_found = alarms
            .iter()
            .any(|(x, y)| (x - t.x_m).hypot(y - t.y_m) <= FOUND_RADIUS_M);
        found += usize::from(is_found);
        let nearest = base_targets
            .iter()
            .map(|bt| ((bt.x_m - t.x_m).hypot(bt.y_m - t.y_m), bt))
            .filter(|(d, _)| *d <= FOUND_RADIUS_M)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let scores = nearest.and_then(|(_, bt)| bt.shape.as_ref()).map(|shape| {
            let mut one = scenario.clone();
            one.targets = vec![t.clone()];
            footprint_scores(shape, &demine_sim::truth_geojson(&one))
        });
        lines.push(TargetLine {
            id: t.id.clone(),
            truth_kind: serde_json::to_value(t.kind)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default(),
            found: is_found,
            class: nearest.and_then(|(_, bt)| bt.class.clone()),
            decision: nearest.and_then(|(_, bt)| bt.decision.clone()),
            iou: scores.map(|s| s.0),
            iou_pm2: scores.map(|s| s.1),
        });
    }
    let mut false_alarms = 0;
    for (x, y) in alarms {
        if !scenario
            .targets
            .iter()
            .any(|t| (x - t.x_m).hypot(y - t.y_m) <= FOUND_RADIUS_M)
        {
            false_alarms += 1;
            lines.push(TargetLine {
                id: format!("alarm@{x:.2},{y:.2}"),
                truth_kind: "none".into(),
                found: false,
                class: None,
                decision: None,
                iou: None,
                iou_pm2: None,
            });
        }
    }
    (lines, found, false_alarms)
}

/// The mission report from a base station's store (a real mission's, or a demo's
/// data folder), in the demo report's form. With a scenario the targets are scored
/// against its truth and coverage is measured over its field; without, the truth's
/// counts are unknown and each base target is a line of its own.
pub fn from_store(db: &Path, scenario: Option<&Scenario>) -> anyhow::Result<Report> {
    if !db.is_file() {
        anyhow::bail!("no store at {}", db.display());
    }
    let store = Store::open_read_only(db).with_context(|| format!("opening {}", db.display()))?;
    let geometry = demine_common::geometry::RobotGeometry::default();
    let summary = mission_report::load(&store, scenario.map(|s| s.field.as_slice()), &geometry)
        .with_context(|| format!("reading {}", db.display()))?;
    let (targets, counts) = match scenario {
        Some(sc) => {
            let alarms: Vec<(f64, f64)> = store
                .alarms()
                .with_context(|| format!("reading {}", db.display()))?
                .iter()
                .map(|a| (a.x_m, a.y_m))
                .collect();
            let (lines, found, false_alarms) = score(sc, &alarms, &summary.targets);
            let total = sc.targets.len();
            (lines, Some((total, found, false_alarms, total - found)))
        }
        None => (
            summary
                .targets
                .iter()
                .map(|t| TargetLine {
                    id: format!("T{}", t.target_id),
                    truth_kind: "unknown".into(),
                    found: true,
                    class: t.class.clone(),
                    decision: t.decision.clone(),
                    iou: None,
                    iou_pm2: None,
                })
                .collect(),
            None,
        ),
    };
    Ok(Report {
        sim_time_s: summary.sim_time_s,
        mission_complete: summary.mission_complete,
        field_area_m2: summary.field_area_m2,
        coverage_fraction: summary.coverage_fraction,
        targets_total: counts.map(|c| c.0),
        targets_found: counts.map(|c| c.1),
        false_alarms: counts.map(|c| c.2),
        missed_targets: counts.map(|c| c.3),
        wheel_incursions: summary.wheel_incursions,
        head_contacts: summary.head_contacts,
        head_height_mean_m: summary.head_height_mean_m,
        head_height_max_m: summary.head_height_max_m,
        time_search_s: summary.time_search_s,
        time_shape_scan_s: summary.time_shape_scan_s,
        time_hold_s: summary.time_hold_s,
        robots: summary.robots.iter().map(|r| json!(r)).collect(),
        targets,
    })
}

/// One line per robot of a report from a store: its own clock's span, last mode,
/// the coverage it reported, time per mode, wheel entries and alarms. Robots of a
/// demo report (whose lines are the robots' own outcomes) print nothing here.
pub fn robots_table(report: &Report) -> String {
    let mut s = String::new();
    let lines: Vec<&Value> = report
        .robots
        .iter()
        .filter(|r| r.get("reported_coverage_fraction").is_some())
        .collect();
    if lines.is_empty() {
        return s;
    }
    s.push_str(&format!(
        "  {:<12} {:>7} {:<15} {:>8} {:>22} {:>6} {:>6}\n",
        "robot", "time", "mode", "covered", "search / scan / hold", "wheel", "alarms"
    ));
    let num = |r: &Value, k: &str| r.get(k).and_then(Value::as_f64).unwrap_or(0.0);
    for r in lines {
        s.push_str(&format!(
            "  {:<12} {:>6.0}s {:<15} {:>8} {:>22} {:>6} {:>6}\n",
            r.get("robot_id").and_then(Value::as_str).unwrap_or("?"),
            num(r, "time_s"),
            r.get("mode").and_then(Value::as_str).unwrap_or("-"),
            r.get("reported_coverage_fraction")
                .and_then(Value::as_f64)
                .map_or("-".to_string(), |f| format!("{:.1} %", f * 100.0)),
            format!(
                "{:.0} / {:.0} / {:.0} s",
                num(r, "time_search_s"),
                num(r, "time_shape_scan_s"),
                num(r, "time_hold_s")
            ),
            num(r, "wheel_incursions"),
            num(r, "alarms"),
        ));
    }
    s
}

pub use demine_recon::metrics::footprint_scores;

impl Report {
    /// The report as a terminal table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let row = |s: &mut String, k: &str, v: String| s.push_str(&format!("  {k:<28} {v}\n"));
        s.push_str("mission report\n");
        row(
            &mut s,
            "simulated time",
            format!("{:.0} s", self.sim_time_s),
        );
        row(
            &mut s,
            "mission complete",
            self.mission_complete.to_string(),
        );
        row(
            &mut s,
            "field area",
            format!("{:.1} m2", self.field_area_m2),
        );
        row(
            &mut s,
            "coverage (5 cm cells)",
            format!("{:.1} %", self.coverage_fraction * 100.0),
        );
        row(
            &mut s,
            "targets found / total",
            match (self.targets_found, self.targets_total) {
                (Some(f), Some(t)) => format!("{f} / {t}"),
                _ => format!("{} reported / truth not known", self.targets.len()),
            },
        );
        row(
            &mut s,
            "false alarms",
            self.false_alarms.map_or("-".to_string(), |n| n.to_string()),
        );
        row(
            &mut s,
            "wheel incursions (0.3 m)",
            self.wheel_incursions.to_string(),
        );
        row(
            &mut s,
            "head-ground contacts",
            self.head_contacts.to_string(),
        );
        row(
            &mut s,
            "head height mean / max",
            format!(
                "{:.3} / {:.3} m",
                self.head_height_mean_m, self.head_height_max_m
            ),
        );
        row(
            &mut s,
            "time search / shape / hold",
            format!(
                "{:.0} / {:.0} / {:.0} s",
                self.time_search_s, self.time_shape_scan_s, self.time_hold_s
            ),
        );
        s.push_str(&format!(
            "  {:<14} {:<8} {:<6} {:<14} {:<8} {:<5} {}\n",
            "target", "truth", "found", "class", "decision", "IoU", "IoU±2"
        ));
        for t in &self.targets {
            s.push_str(&format!(
                "  {:<14} {:<8} {:<6} {:<14} {:<8} {:<5} {}\n",
                t.id,
                t.truth_kind,
                t.found,
                t.class.as_deref().unwrap_or("-"),
                t.decision.as_deref().unwrap_or("-"),
                t.iou.map_or("-".to_string(), |v| format!("{v:.2}")),
                t.iou_pm2.map_or("-".to_string(), |v| format!("{v:.2}"))
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Value {
        json!({"type": "Polygon", "coordinates": [[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]]})
    }

    #[test]
    fn a_thin_outline_a_little_off_scores_low_plain_and_high_forgiven() {
        // A 5 mm wide, 30 cm long wire, and its estimate 1.5 cm to the side.
        let truth = rect(0.0, 0.0, 0.3, 0.005);
        let off = rect(0.0, 0.015, 0.3, 0.02);
        let (plain, forgiven) = footprint_scores(&off, &truth);
        assert!(plain < 0.05, "{plain}");
        assert!(forgiven > 0.9, "{forgiven}");
        // The same outline scores 1 either way; one 10 cm off scores 0 either way.
        let (a, b) = footprint_scores(&truth, &truth);
        assert!((a - 1.0).abs() < 1e-9 && (b - 1.0).abs() < 1e-9, "{a} {b}");
        let (a, b) = footprint_scores(&rect(0.0, 0.1, 0.3, 0.105), &truth);
        assert!(a == 0.0 && b == 0.0, "{a} {b}");
    }
}
