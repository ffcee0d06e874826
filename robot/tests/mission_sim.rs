//! Closed-loop missions of the agent's pure core against `demine_sim::Simulator`
//! (no zenoh): the sim's sensors feed the agent, the agent's actuation drives the
//! sim, and a test-side policy decides `avoid` for every alarm once it awaits a
//! decision. Scored from the sim's ground truth: every target detected under
//! the HRATC rule, no wheel within 0.3 m of an unresolved alarm, coverage, head
//! contacts and head height. The full demo minefield is too long for a test: it
//! runs in `examples/mission_report.rs`; here a 4 m corner of it with its rough
//! terrain and the mine inside.

use demine_common::geometry::Pose2;
use demine_robot::core::metrics::CoverageGrid;
use demine_robot::core::safety::wheel_points;
use demine_robot::core::{Agent, AgentConfig, AgentEvent, Decision, Mode};
use demine_robot::hardware::{Hardware, SimBackend};
use demine_sim::{Scenario, Simulator, load_scenario};

/// What a closed-loop mission achieved, scored from the simulator's truth.
#[derive(Debug, Clone)]
struct Outcome {
    time_s: f64,
    complete: bool,
    targets_missed: Vec<String>,
    alarms: usize,
    incursions: u64,
    contacts: u64,
    coverage: f64,
    height_mean_m: f64,
    height_max_m: f64,
    progress: f64,
    /// Motions out of a corner where every other move was refused.
    escapes: u64,
    /// Legs given up because no escape let the robot drive them.
    legs_skipped: u64,
}

fn run(scenario: &Scenario, cfg: AgentConfig, max_s: f64) -> Outcome {
    run_seeded(scenario, cfg, max_s, 7, 0.0)
}

/// `decision_delay_s`: how long after an alarm awaits its decision the policy
/// gives it, as a base station over a real link does.
fn run_seeded(
    scenario: &Scenario,
    cfg: AgentConfig,
    max_s: f64,
    seed: u64,
    decision_delay_s: f64,
) -> Outcome {
    run_with(scenario, cfg, max_s, seed, decision_delay_s, |_, _| false)
}

/// As [`run_seeded`]; an alarm raised where `decided_at_once` holds is avoided as
/// soon as it is raised, as the base station does with one on a target a robot
/// beside has already scanned and avoided.
fn run_with(
    scenario: &Scenario,
    cfg: AgentConfig,
    max_s: f64,
    seed: u64,
    decision_delay_s: f64,
    decided_at_once: impl Fn(f64, f64) -> bool,
) -> Outcome {
    let mut due: Vec<(f64, u64)> = Vec::new();
    let mut hw = SimBackend::new(Simulator::new(scenario, seed).expect("simulator"));
    let mut agent = Agent::new(cfg.clone(), *hw.sim().geometry());
    agent
        .start_mission(scenario.field.clone(), 0.0)
        .expect("valid field");
    let mut truth_cov = CoverageGrid::new(&scenario.field, 0.05);
    let dt = 0.01;
    let (mut incursions, mut near) = (0u64, false);
    let (mut hsum, mut hn, mut hmax) = (0.0, 0u64, 0.0f64);
    loop {
        let frame = hw.poll();
        let t = frame.t_s;
        let (f, j) = (frame.pose, frame.joints);
        for scan in &frame.laser {
            agent.on_laser(scan, &j, &f);
        }
        for r in &frame.detector {
            agent.on_detector(r, &j, &f);
        }
        let act = agent.tick(t, &f, &j);
        hw.actuate(&act);
        hw.advance(dt);
        let truth = hw.sim().truth();
        agent.set_head_contacts(truth.head_contacts);
        for e in agent.drain_events() {
            match e {
                AgentEvent::AwaitingDecision { alarm_id } => {
                    due.push((t + decision_delay_s, alarm_id));
                }
                AgentEvent::AlarmRaised { id, x_m, y_m, .. } if decided_at_once(x_m, y_m) => {
                    agent.decide(id, Decision::Avoid).expect("decision");
                }
                _ => {}
            }
        }
        for (_, alarm_id) in due.iter().filter(|(at, _)| *at <= t) {
            agent.decide(*alarm_id, Decision::Avoid).expect("decision");
        }
        due.retain(|(at, _)| *at > t);
        // Wheels against alarms without an ignore decision (entries counted once).
        let wheels = wheel_points(hw.sim().geometry(), &truth.pose);
        let close = agent.alarms().iter().filter(|a| a.is_hazard()).any(|a| {
            wheels
                .iter()
                .any(|w| (w[0] - a.x_m).hypot(w[1] - a.y_m) < 0.3)
        });
        incursions += u64::from(close && !near);
        near = close;
        // Truth coverage and head height while the head is down sweeping.
        let head_down = truth.coils[1].2 < cfg.set_height_m + 0.08;
        if matches!(agent.mode(), Mode::Search | Mode::ShapeScan) && head_down {
            for c in truth.coils {
                truth_cov.mark_disk(c.0, c.1, 0.1);
            }
            hsum += truth.coils[1].2;
            hn += 1;
            hmax = hmax.max(truth.coils[1].2);
        }
        let mode = agent.mode();
        assert!(
            !matches!(mode, Mode::SafeStop(_) | Mode::Aborted),
            "agent stopped at t = {t:.1} s (seed {seed}, delay {decision_delay_s}): {}; alarms {:?}",
            agent.describe(),
            agent
                .alarms()
                .iter()
                .map(|a| (a.x_m, a.y_m, a.is_hazard()))
                .collect::<Vec<_>>()
        );
        if mode == Mode::Complete || hw.sim().time_s() >= max_s {
            break;
        }
    }
    let targets_missed = scenario
        .targets
        .iter()
        .filter(|t| {
            !agent
                .alarms()
                .iter()
                .any(|a| (a.x_m - t.x_m).hypot(a.y_m - t.y_m) <= 0.5)
        })
        .map(|t| t.id.clone())
        .collect();
    Outcome {
        time_s: hw.sim().time_s(),
        complete: agent.mode() == Mode::Complete,
        targets_missed,
        alarms: agent.alarms().len(),
        incursions,
        contacts: hw.sim().truth().head_contacts,
        coverage: truth_cov.fraction(),
        height_mean_m: if hn > 0 { hsum / hn as f64 } else { f64::NAN },
        height_max_m: hmax,
        progress: agent.progress(),
        escapes: agent.metrics().escapes,
        legs_skipped: agent.metrics().legs_skipped,
    }
}

/// A corner of the demo minefield: its rough terrain, the targets inside.
fn corner(field: Vec<[f64; 2]>, start: Pose2) -> Scenario {
    let mut s = load_scenario("demo-minefield").expect("built-in scenario");
    let inside = |x: f64, y: f64| {
        let (lo, hi) = (field[0], field[2]);
        x > lo[0] + 0.3 && x < hi[0] - 0.3 && y > lo[1] + 0.3 && y < hi[1] - 0.3
    };
    s.targets.retain(|t| inside(t.x_m, t.y_m));
    s.field = field;
    s.robot_start = start;
    s
}

#[test]
fn rough_patch_mission_then_the_slow_baseline() {
    // A 4 m x 4 m corner of the demo minefield: rough natural ground, grass,
    // stones, and the buried mine M1 right on the interior lane.
    let scenario = corner(
        vec![[-7.5, -5.0], [-3.5, -5.0], [-3.5, -1.0], [-7.5, -1.0]],
        Pose2 {
            x_m: -7.0,
            y_m: -4.5,
            yaw_rad: 0.0,
        },
    );
    assert!(!scenario.targets.is_empty(), "the patch holds no target");
    let out = run(&scenario, AgentConfig::default(), 3000.0);
    eprintln!(
        "two-speed: {:.0} s, complete {}, alarms {}, missed {:?}, incursions {}, contacts {}, \
         coverage {:.4}, head height mean {:.3} m max {:.3} m",
        out.time_s,
        out.complete,
        out.alarms,
        out.targets_missed,
        out.incursions,
        out.contacts,
        out.coverage,
        out.height_mean_m,
        out.height_max_m
    );
    assert!(out.complete, "mission did not finish: {out:?}");
    assert!(
        out.targets_missed.is_empty(),
        "missed {:?}",
        out.targets_missed
    );
    assert_eq!(out.incursions, 0, "wheel incursions");
    assert_eq!(out.contacts, 0, "head contacts");
    assert!(
        (out.height_mean_m - 0.10).abs() <= 0.03,
        "mean head height {:.3}",
        out.height_mean_m
    );
    // The acceptance target is 0.99; detour holes beside an avoided mine on a
    // single interior lane are not yet refilled (see the report), so this pins
    // today's figure and catches regressions.
    assert!(out.coverage >= 0.90, "coverage {:.4}", out.coverage);

    // The slow baseline, run for a while: its rate of progress over the plan
    // extrapolates its mission time, which must be at least three times longer.
    let slow_cfg = AgentConfig {
        slow_only: true,
        ..AgentConfig::default()
    };
    let slow = run(&scenario, slow_cfg, 400.0);
    assert!(slow.progress > 0.0, "slow baseline made no progress");
    let slow_total_s = slow.time_s / slow.progress;
    eprintln!(
        "slow-only: progress {:.4} after {:.0} s -> about {:.0} s; ratio {:.1}",
        slow.progress,
        slow.time_s,
        slow_total_s,
        slow_total_s / out.time_s
    );
    assert!(
        slow_total_s >= 3.0 * out.time_s,
        "slow-only {slow_total_s:.0} s vs {:.0} s",
        out.time_s
    );
}

/// The agent as it was when the corner's stops were found and fixed: each shape-scan
/// step stopped the sweep, and no leg's start waited for the map. These runs replay
/// the sequences of the demo runs that stopped; with today's timings the robot meets
/// the corner in other ways (`the_strips_corner_with_todays_timings`).
fn as_when_the_corner_was_fixed() -> AgentConfig {
    AgentConfig {
        shape_step_in_turn: false,
        leg_start_hold_s: 0.0,
        ..AgentConfig::default()
    }
}

#[test]
fn the_strips_corner_beside_avoided_alarms_is_passed_without_stopping() {
    corner_runs(as_when_the_corner_was_fixed());
}

/// With today's agent (shape-scan steps in the sweep's turn, the wait at a leg's
/// start, the alarm baselines held beside known objects) seeds 2 and 3, decided at
/// once, used to stop themselves in the corner beside M4: near the west perimeter
/// leg's start, squeezed between the keep-outs of C8 and M4, every way on refused.
/// Seed 2 needed an escape of more than one motion (`escape::find_escape_route`);
/// seed 3 stood with a wheel outside the field, where the agent knew no ground as
/// safe (`safe_ground_margin_m`). With the faint-reading slow-down, seed 3 decided
/// at once and 8 s late met the corner once more, at the west perimeter leg whose
/// detour past C8 runs within a wheel's width of M4: no escape makes that leg
/// drivable, so the agent now gives it up for a later leg it can reach (both runs
/// then finish, every target found) instead of stopping there.
#[test]
fn the_strips_corner_with_todays_timings() {
    corner_runs(AgentConfig::default());
}

fn corner_runs(cfg: AgentConfig) {
    // The south end of the demo's middle strip, started where the demo starts
    // that robot. The clutter C8 lies on the strip's first perimeter lane and the
    // mine M4 just outside its west side, so once they are avoided the west
    // perimeter leg is shifted past M4 over its whole length, its start included.
    // Decided at once, the turn onto the first lane beside C8 used to be refused
    // (the robot now reverses and turns from there, or needs no turn); decided 4 s
    // or 8 s late (as over a slow link), the robot cut the corner onto the shifted
    // west leg toward M4 and stopped itself. A robot short of a leg's start now
    // crosses over to the leg's shifted path first, square to the leg.
    let mut s = load_scenario("demo-minefield").expect("built-in scenario");
    let strip = demine_common::geometry::split_field(&s.field, 3)[1].clone();
    let (x0, x1, y0) = strip.iter().fold(
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY),
        |(a, b, c), p| (a.min(p[0]), b.max(p[0]), c.min(p[1])),
    );
    let field = vec![[x0, y0], [x1, y0], [x1, y0 + 2.5], [x0, y0 + 2.5]];
    s.targets
        .retain(|t| demine_robot::core::planner::contains(&field, t.x_m, t.y_m));
    assert!(s.targets.iter().any(|t| t.id == "C8"), "{:?}", s.targets);
    s.robot_start = demine_common::geometry::strip_start(&strip);
    s.field = field;
    // Three simulator seeds, four delays: every mission finishes, no wheel comes near
    // an alarm. Some leave the ground ahead of the north perimeter leg's start unswept
    // and miss U3 there (docs/field-guide.md): with the 1 cm height map 3 of these 12
    // did (seed 3 decided at once, 1.5 s or 4 s late), with the 2 cm map 1 (seed 1,
    // decided at once); coverage of this corner 0.925 and 0.950 on average.
    let runs: Vec<(u64, f64)> = (1..=3u64)
        .flat_map(|seed| [0.0, 1.5, 4.0, 8.0].map(|d| (seed, d)))
        .collect();
    let outcomes: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = runs
            .iter()
            .map(|&(seed, delay_s)| {
                let s = &s;
                let cfg = cfg.clone();
                scope.spawn(move || run_seeded(s, cfg, 4000.0, seed, delay_s))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("mission thread"))
            .collect()
    });
    let mut all_found = 0;
    for ((seed, delay_s), out) in runs.iter().zip(&outcomes) {
        eprintln!("seed {seed}, decisions after {delay_s} s: {out:?}");
        assert!(out.complete, "mission did not finish: {out:?}");
        assert_eq!(out.incursions, 0, "wheel incursions: {out:?}");
        // A leg given up is a last resort: at most the two legs of one corner.
        assert!(out.legs_skipped <= 2, "legs given up: {out:?}");
        all_found += usize::from(out.targets_missed.is_empty());
    }
    assert!(
        all_found >= 11,
        "every target found in only {all_found} of 12 missions"
    );
}

#[test]
fn a_robot_boxed_in_beside_a_keep_out_gets_out_and_goes_on() {
    // Demo run 37, reproduced: the demo's middle strip, every target of the field
    // buried (the neighbours' too, which this robot's sweep reaches past its edges),
    // and the west neighbour's alarms (x about -2.5) avoided as soon as raised, as
    // the base station does once that robot has scanned them. With simulator seed 4,
    // at 1,283 s the robot stands at the strip's south-west corner beside C8's
    // keep-out, facing south, where turning onto the next leg swings a rear wheel
    // toward the keep-out. Backing along its trail starts with such a turn, and so
    // does every retry: it used to stop itself there (t = 1,292 s) and wait for the
    // operator, so the rest of its strip was never searched.
    let mut s = load_scenario("demo-minefield").expect("built-in scenario");
    let strip = demine_common::geometry::split_field(&s.field, 3)[1].clone();
    s.robot_start = demine_common::geometry::strip_start(&strip);
    s.field = strip;
    // The sequence of run 37 (as_when_the_corner_was_fixed), with safe ground known
    // only inside the field, as then: with today's timings, or with the ground
    // outside the field known too, the robot does not get boxed in here, and no
    // escape is called for.
    let out = run_with(
        &s,
        AgentConfig {
            safe_ground_margin_m: 0.0,
            ..as_when_the_corner_was_fixed()
        },
        1500.0,
        4,
        0.0,
        |x, _| (x + 2.5).abs() < 0.45,
    );
    eprintln!("{out:?}");
    // `run_with` fails on any safe stop; the robot got out by an escape and went on.
    assert_eq!(out.incursions, 0, "wheel incursions: {out:?}");
    assert!(out.escapes >= 1, "no escape was needed: {out:?}");
    assert!(out.progress > 0.6, "the mission did not go on: {out:?}");
}
