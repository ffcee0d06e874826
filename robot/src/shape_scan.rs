//! The agent's own shape scan over a simulated target: what `demine simulate`
//! writes for the reconstruction.
//!
//! The unchanged [`Agent`] drives the simulated robot along a straight search
//! lane from the scenario's start pose through its first target. Its alarm
//! detector raises the alarm, and its shape-scan mode stops, steps 2 cm at a
//! time and sweeps 80-degree arcs. Every detector reading taken during the scan
//! is kept (the caller leaves out those taken with the head raised, by the base
//! station's rule `head_down_ceiling`), placed where the simulator says the coil
//! was at that instant (interpolated between control ticks), so the file holds
//! the sensor's lag, noise and drift but not the pose estimate's jitter. With
//! [`Placement::Agent`] each reading is placed where the agent itself put it
//! (its pose estimate, arm encoders and height map), as the base station sees
//! it in a live mission; the scan reports how far that is from the truth.

use demine_sim::{ScanSample, Scenario, Simulator};
use thiserror::Error;

use crate::core::{Agent, AgentConfig, AgentEvent, Mode};
use crate::hardware::{Hardware, SimBackend};

/// Why a scan could not be made.
#[derive(Debug, Error)]
pub enum ShapeScanError {
    #[error("scenario {0} has no target")]
    NoTarget(String),
    #[error("simulator: {0}")]
    Sim(#[from] demine_sim::SimError),
    #[error("mission: {0}")]
    Mission(#[from] crate::core::MissionError),
    #[error("the robot reached the lane's end without an alarm over target {0}")]
    NoAlarm(String),
    #[error("the agent stopped in mode {0:?} before the scan was done")]
    Stopped(Mode),
    #[error("no scan after {0:.0} simulated seconds")]
    Timeout(f64),
}

/// Where a scan's samples are placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Placement {
    /// Where the simulator says the coil was (no pose-estimate error).
    #[default]
    Truth,
    /// Where the agent located the reading, as it publishes it.
    Agent,
}

/// How far the agent's placement of the scan's readings is from the truth.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PlacementError {
    /// Root mean square horizontal distance (m).
    pub rms_xy_m: f64,
    /// Mean of (agent's height above ground - true height) (m).
    pub mean_dh_m: f64,
    /// Root mean square height difference (m).
    pub rms_dh_m: f64,
}

/// A finished scan.
#[derive(Debug, Clone)]
pub struct AgentScan {
    /// Coil samples of the scan, in time order (channel 3 counts), the head's moves
    /// between sweeps included.
    pub samples: Vec<ScanSample>,
    /// Elevation of the ground under each sample's coil (m; the truth's or the agent's
    /// map's, as the samples are placed), where known.
    pub grounds: Vec<Option<f64>>,
    /// Footprint of the target (GeoJSON Polygon or MultiPolygon).
    pub truth: serde_json::Value,
    pub target_id: String,
    /// Where the agent placed the alarm.
    pub alarm_xy: [f64; 2],
    /// The square the agent reports as the scan's area (what the base station
    /// takes the scan's samples from).
    pub area: crate::core::ScanArea,
    /// Simulated time from the alarm to the scan's end (s).
    pub scan_duration_s: f64,
    /// The agent's placement of the same readings against the truth.
    pub placement_error: PlacementError,
}

/// Longest simulated time the lane and scan may take (s).
const MAX_S: f64 = 4000.0;
/// Control tick (s): the agent's 100 Hz.
const TICK_S: f64 = 0.01;

/// Drives the agent over the scenario's first target and returns its shape
/// scan, placed where the simulator says the coils were.
pub fn agent_shape_scan(
    scenario: &Scenario,
    seed: u64,
    cfg: AgentConfig,
) -> Result<AgentScan, ShapeScanError> {
    agent_shape_scan_placed(scenario, seed, cfg, Placement::Truth)
}

/// [`agent_shape_scan`] with the samples placed as `placement` says.
pub fn agent_shape_scan_placed(
    scenario: &Scenario,
    seed: u64,
    cfg: AgentConfig,
    placement: Placement,
) -> Result<AgentScan, ShapeScanError> {
    let target = scenario
        .targets
        .first()
        .ok_or_else(|| ShapeScanError::NoTarget(scenario.name.clone()))?;
    let mut hw = SimBackend::new(Simulator::new(scenario, seed)?);
    let geometry = *hw.sim().geometry();
    let mut agent = Agent::new(cfg.clone(), geometry);
    // A lane from the start pose, along its heading, to 1.5 m past the target.
    let start = scenario.robot_start;
    let (s, c) = start.yaw_rad.sin_cos();
    let along = (target.x_m - start.x_m) * c + (target.y_m - start.y_m) * s;
    let end = along + 1.5;
    agent.start_transect(
        [start.x_m, start.y_m],
        [start.x_m + end * c, start.y_m + end * s],
        0.0,
    )?;
    let mut samples = Vec::new();
    let mut prev = hw.sim().truth();
    let mut prev_t = hw.now_s();
    let mut alarm: Option<(u64, [f64; 2], f64)> = None;
    let mut err = ErrorSums::default();
    let mut grounds = Vec::new();
    while hw.now_s() < MAX_S {
        let frame = hw.poll();
        let now = hw.sim().truth();
        let scanning = agent.mode() == Mode::ShapeScan;
        for scan in &frame.laser {
            agent.on_laser(scan, &frame.joints, &frame.pose);
        }
        for r in &frame.detector {
            let located = agent.on_detector(r, &frame.joints, &frame.pose);
            let k = usize::from(r.coil.min(2));
            let span = frame.t_s - prev_t;
            let w = if span > 1e-9 {
                ((r.t_s - prev_t) / span).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let lerp = |a: f64, b: f64| a + (b - a) * w;
            let (x, y, h) = (
                lerp(prev.coils[k].0, now.coils[k].0),
                lerp(prev.coils[k].1, now.coils[k].1),
                lerp(prev.coils[k].2, now.coils[k].2),
            );
            // Every reading of the scan; the caller keeps those taken with the head
            // down, as the base station does (`head_down_ceiling`).
            if scanning {
                let (ax, ay) = (located.x_m, located.y_m);
                let ah = located.h_m.unwrap_or(h);
                err.add(ax - x, ay - y, ah - h);
                let (x, y, h) = match placement {
                    Placement::Truth => (x, y, h),
                    Placement::Agent => (ax, ay, ah),
                };
                grounds.push(match placement {
                    Placement::Truth => Some(hw.sim().ground_height(x, y)),
                    Placement::Agent => located.ground_m,
                });
                samples.push(ScanSample {
                    x,
                    y,
                    h,
                    value: f64::from(r.counts[2]),
                    coil: r.coil,
                    t_s: r.t_s,
                });
            }
        }
        prev = now;
        prev_t = frame.t_s;
        let act = agent.tick(frame.t_s, &frame.pose, &frame.joints);
        hw.actuate(&act);
        hw.advance(TICK_S);
        agent.set_head_contacts(hw.head_contacts());
        for e in agent.drain_events() {
            match e {
                AgentEvent::AlarmRaised {
                    id, x_m, y_m, t_s, ..
                } if alarm.is_none() => alarm = Some((id, [x_m, y_m], t_s)),
                AgentEvent::ShapeScanDone { alarm_id, area } => {
                    if let Some((id, xy, t0)) = alarm
                        && id == alarm_id
                    {
                        return Ok(AgentScan {
                            samples,
                            grounds,
                            truth: demine_sim::target_geojson(target),
                            target_id: target.id.clone(),
                            alarm_xy: xy,
                            area,
                            scan_duration_s: hw.now_s() - t0,
                            placement_error: err.finish(),
                        });
                    }
                }
                _ => {}
            }
        }
        match agent.mode() {
            Mode::Complete => return Err(ShapeScanError::NoAlarm(target.id.clone())),
            m @ (Mode::Aborted | Mode::SafeStop(_) | Mode::Idle) => {
                return Err(ShapeScanError::Stopped(m));
            }
            _ => {}
        }
    }
    Err(ShapeScanError::Timeout(MAX_S))
}

#[derive(Default)]
struct ErrorSums {
    n: f64,
    xy2: f64,
    dh: f64,
    dh2: f64,
}

impl ErrorSums {
    fn add(&mut self, dx: f64, dy: f64, dh: f64) {
        self.n += 1.0;
        self.xy2 += dx * dx + dy * dy;
        self.dh += dh;
        self.dh2 += dh * dh;
    }

    fn finish(&self) -> PlacementError {
        if self.n == 0.0 {
            return PlacementError::default();
        }
        PlacementError {
            rms_xy_m: (self.xy2 / self.n).sqrt(),
            mean_dh_m: self.dh / self.n,
            rms_dh_m: (self.dh2 / self.n).sqrt(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_agent_scans_the_seed_l_densely_around_its_alarm() {
        let sc = demine_sim::load_scenario("seed-L-0").expect("built-in scenario");
        let scan = agent_shape_scan(&sc, 1, AgentConfig::default()).expect("scan");
        let t = &sc.targets[0];
        assert!(
            (scan.alarm_xy[0] - t.x_m).hypot(scan.alarm_xy[1] - t.y_m) < 0.5,
            "alarm at {:?}",
            scan.alarm_xy
        );
        // Dense: many samples within 20 cm of the target, from all three coils.
        assert_dense_over(&scan, t);
        // Every reading is above ground; those taken with the head down (the ones
        // a reconstruction keeps) ride at most 20 cm up.
        assert!(scan.samples.iter().all(|s| s.h > 0.0));
        let ceiling = demine_common::geometry::head_down_ceiling(scan.samples.iter().map(|s| s.h));
        assert!(ceiling.is_some_and(|c| c < 0.2), "{ceiling:?}");
        // The area the agent reports holds the whole footprint with room for
        // the signal around it (the base station takes the samples from there).
        let a = scan.area;
        let mut corners = Vec::new();
        collect_points(&scan.truth["coordinates"], &mut corners);
        assert!(!corners.is_empty(), "{}", scan.truth);
        for p in corners {
            let room = a.half_size_m - (p[0] - a.x_m).abs().max((p[1] - a.y_m).abs());
            assert!(
                room >= 0.1,
                "footprint point {p:?} has {room:.3} m inside {a:?}"
            );
        }
    }

    /// More samples within 20 cm of the target than the disc has square centimetres
    /// (the reconstruction's 1 cm grid: 1,257 cells), from each of the three coils.
    fn assert_dense_over(scan: &AgentScan, t: &demine_sim::TargetSpec) {
        let near: Vec<_> = scan
            .samples
            .iter()
            .filter(|s| (s.x - t.x_m).hypot(s.y - t.y_m) < 0.2)
            .collect();
        let cells = (std::f64::consts::PI * 20.0 * 20.0).ceil() as usize;
        assert!(near.len() > cells, "{} samples near the target", near.len());
        for coil in 0..3u8 {
            assert!(near.iter().any(|s| s.coil == coil), "coil {coil} missing");
        }
    }

    /// Every [x, y] pair in a GeoJSON coordinate tree.
    fn collect_points(v: &serde_json::Value, out: &mut Vec<[f64; 2]>) {
        if let Some(arr) = v.as_array() {
            if let (Some(x), Some(y), 2) = (
                arr.first().and_then(serde_json::Value::as_f64),
                arr.get(1).and_then(serde_json::Value::as_f64),
                arr.len(),
            ) {
                out.push([x, y]);
            } else {
                arr.iter().for_each(|c| collect_points(c, out));
            }
        }
    }

    #[test]
    fn agent_placement_moves_the_samples_by_the_reported_error() {
        let sc = demine_sim::load_scenario("seed-I-0").expect("built-in scenario");
        let truth = agent_shape_scan(&sc, 1, AgentConfig::default()).expect("scan");
        let agent = agent_shape_scan_placed(&sc, 1, AgentConfig::default(), Placement::Agent)
            .expect("scan");
        // The same run, the same readings: only their places differ.
        assert_eq!(truth.samples.len(), agent.samples.len());
        assert_eq!(truth.placement_error, agent.placement_error);
        let n = truth.samples.len() as f64;
        let rms = (truth
            .samples
            .iter()
            .zip(&agent.samples)
            .map(|(a, b)| (a.x - b.x).powi(2) + (a.y - b.y).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        let e = agent.placement_error;
        assert!((rms - e.rms_xy_m).abs() < 1e-9, "{rms} vs {e:?}");
        // GNSS at 1 cm and the arm's encoders: off, but by centimetres.
        assert!(e.rms_xy_m > 0.0 && e.rms_xy_m < 0.05, "{e:?}");
    }

    #[test]
    fn steps_taken_in_the_sweeps_turn_shorten_a_scan_and_keep_it_dense_and_placed() {
        // The base steps while the arm turns round at the arc's end instead of the
        // sweep stopping for every step, and the fix average follows each step.
        let sc = demine_sim::load_scenario("seed-L-0").expect("built-in scenario");
        // The approach at full speed (no slow-down near the threshold): slowed, the
        // alarm comes from a denser pass and this scan's far edge stays above the
        // extension's share of its peak for 21 extra steps instead of 9, which both
        // ways of stepping pay alike (191 s and 212 s instead of 155 s and 188 s).
        let run = |in_turn: bool| {
            let cfg = AgentConfig {
                shape_step_in_turn: in_turn,
                suspect_share: 0.0,
                ..AgentConfig::default()
            };
            agent_shape_scan_placed(&sc, 1, cfg, Placement::Agent).expect("scan")
        };
        let (turn, stop) = (run(true), run(false));
        eprintln!(
            "in the turn {:.0} s ({:?}), stopping {:.0} s ({:?})",
            turn.scan_duration_s, turn.placement_error, stop.scan_duration_s, stop.placement_error
        );
        assert!(
            turn.scan_duration_s <= 0.85 * stop.scan_duration_s,
            "in the turn {:.0} s, stopping {:.0} s",
            turn.scan_duration_s,
            stop.scan_duration_s
        );
        assert_dense_over(&turn, &sc.targets[0]);
        // The readings taken while the base steps are placed as well as the rest.
        assert!(
            turn.placement_error.rms_xy_m <= 1.1 * stop.placement_error.rms_xy_m,
            "{:?} vs {:?}",
            turn.placement_error,
            stop.placement_error
        );
    }

    #[test]
    fn an_alarm_off_to_the_side_is_scanned_facing_it_in_fewer_steps() {
        // The seed C moved 2 m along the robot's line (the field made longer, so the
        // robot stands on ground its head has swept when the alarm comes) and 0.55 m
        // to the side: its alarm comes from the end of a sweep, well off the heading.
        // (Measured this way: I-0 30-41 % shorter at 0.35-0.55 m to the side, I-90
        // 23-35 %, C-0 26-38 %, L-90 19-36 %; the L-0 and the copper loop, whose far
        // parts make the turned scan add steps, 1 % and 10 % longer.)
        let mut sc = demine_sim::load_scenario("seed-C-0").expect("built-in scenario");
        sc.field = vec![[-3.0, -1.5], [4.0, -1.5], [4.0, 1.5], [-3.0, 1.5]];
        sc.targets[0].x_m += 2.0;
        sc.targets[0].y_m += 0.55;
        let t = sc.targets[0].clone();
        let run = |face: bool| {
            let cfg = AgentConfig {
                shape_face_alarm: face,

                ..AgentConfig::default()
            };
            agent_shape_scan(&sc, 1, cfg).expect("scan")
        };
        let (facing, square) = (run(true), run(false));
        eprintln!(
            "facing {:.0} s, along the lane {:.0} s",
            facing.scan_duration_s, square.scan_duration_s
        );
        // With the 2 cm height map the head rides lower, the alarm comes earlier and the
        // facing scan grows a few steps past its window: 192 s against 235 s (with the
        // 1 cm map, 164 s against 256 s). With the steps taken in the sweep's turn
        // every step costs less, so the extra steps along the lane do too, and the
        // turn there and back weighs more: 166 s against 181 s.
        assert!(
            facing.scan_duration_s <= 0.95 * square.scan_duration_s,
            "facing {:.0} s, along the lane {:.0} s",
            facing.scan_duration_s,
            square.scan_duration_s
        );
        // Still dense over the target, from every coil.
        assert_dense_over(&facing, &t);
    }
}
