//! Runs the agent's pure core in closed loop with the simulator over the full
//! built-in demo minefield, twice: the paper's two-speed mission and the
//! `slow_only` baseline, and prints the figures the acceptance asks for
//! (coverage, detections, wheel incursions, head contacts, head height, time
//! per mode, two-speed vs slow-only time ratio).
//!
//! `cargo run --release -p demine-robot --example mission_report [scenario] [max_s] [two-speed]`
//! (alarm levels for trials: see `config_from_env`)
//! (`two-speed` skips the slow baseline, `slow-only` runs only the baseline).

use demine_robot::core::metrics::{CoverageGrid, MissionMetrics};
use demine_robot::core::safety::wheel_points;
use demine_robot::core::{Agent, AgentConfig, AgentEvent, Decision, Mode};
use demine_robot::hardware::{Hardware, SimBackend};
use demine_sim::{Scenario, Simulator, load_scenario};

struct Report {
    time_s: f64,
    complete: bool,
    detected: usize,
    targets: usize,
    missed: Vec<String>,
    alarms: usize,
    false_alarms: usize,
    incursions: u64,
    contacts: u64,
    coverage: f64,
    height_mean_m: f64,
    height_min_m: f64,
    height_max_m: f64,
    /// True middle-coil heights while the search and the shape scans sense, sorted.
    sensing_heights_m: [Vec<f64>; 2],
    /// Per shape scan: the target nearest its alarm and the share of that target's
    /// outline a coil passed within 3 cm of, head down, during the scan.
    scan_reach: Vec<(String, f64)>,
    metrics: MissionMetrics,
}

fn run(scenario: &Scenario, cfg: AgentConfig, max_s: f64) -> Report {
    // `DEMINE_SIM_SEED`: the simulator's seed (default 7; the demo's is 1).
    let seed = std::env::var("DEMINE_SIM_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(7);
    let mut hw = match Simulator::new(scenario, seed) {
        Ok(s) => SimBackend::new(s),
        Err(e) => panic!("simulator: {e}"),
    };
    let mut agent = Agent::new(cfg.clone(), *hw.sim().geometry());
    // `DEMINE_START_DELAY=s`: the mission starts s seconds in, as in the demo, where
    // the base station's start command reaches a robot a few seconds after it runs.
    let start_delay_s = seconds_from_env("DEMINE_START_DELAY");
    let mut started = false;
    let mut cov = CoverageGrid::new(&scenario.field, 0.05);
    let (mut incursions, mut near) = (0u64, false);
    let (mut hsum, mut hn, mut hmin, mut hmax) = (0.0, 0u64, f64::INFINITY, 0.0f64);
    let mut sensing_heights_m = [Vec::new(), Vec::new()];
    // The last minute of the agent's state, printed if it stops itself.
    let mut probe = demine_robot::core::alarm::AlarmDetector::new(cfg.alarm);
    let mut peak = vec![0.0f64; scenario.targets.len()];
    // Residuals of readings taken in the search with the coil more than 0.6 m from
    // every target: how high bare ground reaches, against the alarm threshold.
    let mut background: Vec<f32> = Vec::new();
    let mut trail: std::collections::VecDeque<String> = std::collections::VecDeque::new();
    let mut next_trail_s = 0.0;
    // Legs of the first plan: whatever comes after them are gap lanes.
    let mut first_plan_legs: Option<usize> = None;
    // `DEMINE_DECISION_DELAY`: seconds between an alarm awaiting its decision and the
    // decision (avoid); 0 by default.
    let decision_delay_s = seconds_from_env("DEMINE_DECISION_DELAY");
    let mut due: Vec<(f64, u64)> = Vec::new();
    let mut filed_with: Vec<(u64, u64)> = Vec::new();
    let others_scan_x = std::env::var("DEMINE_OTHERS_SCAN_X")
        .ok()
        .and_then(|v| v.parse::<f64>().ok());
    // Per alarm: when its shape scan started and ended, and when its decision asked.
    let mut timeline: std::collections::BTreeMap<u64, [Option<f64>; 3]> = Default::default();
    // Per scan: what its coils reached of its target; the scan under way.
    let mut reach: Vec<ScanReach> = Vec::new();
    // `DEMINE_SCAN_POSES=1`: where each scan's robot stood when its alarm came and when
    // its first sweep began.
    let scan_poses = std::env::var_os("DEMINE_SCAN_POSES").is_some();
    let mut first_sweep = false;
    let mut scanning: Option<usize> = None;
    // When the field's truth coverage first reached each milestone, and when the
    // plan grew its gap legs (the lanes and perimeter done).
    let mut milestones: Vec<(f64, Option<f64>)> =
        [0.9, 0.95, 0.98, 0.99].iter().map(|&m| (m, None)).collect();
    let (mut gaps_from_s, mut next_cov_s) = (None, 0.0);
    let (mut track, mut next_track_s) = (String::new(), 0.0);
    let mut at_gaps: Option<demine_robot::core::metrics::MissionMetrics> = None;
    while hw.sim().time_s() < max_s {
        if hw.sim().time_s() >= next_cov_s {
            next_cov_s += 1.0;
            let f = cov.fraction();
            for m in milestones.iter_mut().filter(|m| m.1.is_none() && f >= m.0) {
                m.1 = Some(hw.sim().time_s());
            }
            if gaps_from_s.is_none()
                && first_plan_legs.is_some_and(|n| agent.plan().is_some_and(|p| p.legs.len() > n))
            {
                gaps_from_s = Some(hw.sim().time_s());
                at_gaps = Some(agent.metrics());
                // `DEMINE_GAP_HOLES=FILE`: the agent's uncovered cells then, one `x,y`
                // a line (and the robot's track, `x,y,mode` every 0.5 s, in FILE.track).
                if let Some(path) = std::env::var_os("DEMINE_GAP_HOLES") {
                    let cells: String = agent
                        .uncovered_cells()
                        .iter()
                        .map(|c| format!("{:.3},{:.3}\n", c[0], c[1]))
                        .collect();
                    if let Err(e) = std::fs::write(&path, cells) {
                        eprintln!("writing {}: {e}", path.to_string_lossy());
                    }
                }
            }
        }
        if first_plan_legs.is_none() {
            first_plan_legs = agent.plan().map(|p| p.legs.len());
        }
        if !started && hw.sim().time_s() >= start_delay_s {
            if let Err(e) = agent.start_mission(scenario.field.clone(), hw.sim().time_s()) {
                panic!("mission: {e}");
            }
            started = true;
        }
        let frame = hw.poll();
        let (f, j) = (frame.pose, frame.joints);
        for scan in &frame.laser {
            agent.on_laser(scan, &j, &f);
        }
        let coils_now = hw.sim().truth().coils;
        for r in &frame.detector {
            agent.on_detector(r, &j, &f);
            // Independent look at how strongly each target answered.
            let (x, y, _) = coils_now[usize::from(r.coil.min(2))];
            let u = probe.update(r, x, y);
            let mut bare = true;
            for (k, t) in scenario.targets.iter().enumerate() {
                let d = (t.x_m - x).hypot(t.y_m - y);
                if d < 0.25 {
                    peak[k] = peak[k].max(u.residual_counts);
                }
                bare &= d > 0.6;
            }
            if bare && agent.mode() == Mode::Search && agent.sensing() {
                background.push(u.residual_counts.abs() as f32);
            }
        }
        let act = agent.tick(frame.t_s, &f, &j);
        hw.actuate(&act);
        hw.advance(0.01);
        if hw.sim().time_s() >= next_track_s {
            next_track_s += 0.5;
            let p = hw.sim().truth().pose;
            track.push_str(&format!(
                "{:.3},{:.3},{:?},{}\n",
                p.x_m,
                p.y_m,
                agent.mode(),
                u8::from(gaps_from_s.is_some())
            ));
        }
        if hw.sim().time_s() >= next_trail_s {
            next_trail_s += 1.0;
            trail.push_back(format!("t={:.0} {}", hw.sim().time_s(), agent.describe()));
            if trail.len() > 1500 {
                trail.pop_front();
            }
        }
        let truth = hw.sim().truth();
        agent.set_head_contacts(truth.head_contacts);
        for e in agent.drain_events() {
            let now = hw.sim().time_s();
            // `DEMINE_ALARM_OFFSETS=1`: each alarm against the target nearest it, in
            // the robot's frame then (the object lies "outward" of an alarm off the line).
            if let AgentEvent::AlarmRaised { id, x_m, y_m, .. } = &e
                && std::env::var_os("DEMINE_ALARM_OFFSETS").is_some()
            {
                let p = hw.sim().truth().pose;
                if let Some(t) = scenario.targets.iter().min_by(|a, b| {
                    (a.x_m - x_m)
                        .hypot(a.y_m - y_m)
                        .total_cmp(&(b.x_m - x_m).hypot(b.y_m - y_m))
                }) {
                    let (s, c) = p.yaw_rad.sin_cos();
                    let fr = |x: f64, y: f64| {
                        (
                            (x - p.x_m) * c + (y - p.y_m) * s,
                            -(x - p.x_m) * s + (y - p.y_m) * c,
                        )
                    };
                    let (aa, ac) = fr(*x_m, *y_m);
                    let (ta, tc) = fr(t.x_m, t.y_m);
                    eprintln!(
                        "alarm {id} ({}) at {now:.0} s: alarm along {aa:.2} cross {ac:.2}; target along {ta:.2} cross {tc:.2}; off along {:.2} outward {:.2}",
                        t.id,
                        ta - aa,
                        (tc - ac) * ac.signum()
                    );
                }
            }
            match e {
                AgentEvent::AwaitingDecision { alarm_id } => {
                    due.push((now + decision_delay_s, alarm_id));
                    timeline.entry(alarm_id).or_default()[2].get_or_insert(now);
                }
                AgentEvent::ShapeScanStarted { alarm_id } => {
                    timeline.entry(alarm_id).or_default()[0].get_or_insert(now);
                    let at = agent.alarms().iter().find(|a| a.id == alarm_id);
                    let nearest = at.and_then(|a| {
                        scenario
                            .targets
                            .iter()
                            .enumerate()
                            .map(|(k, t)| (k, (t.x_m - a.x_m).hypot(t.y_m - a.y_m)))
                            .filter(|(_, d)| *d < 0.5)
                            .min_by(|a, b| a.1.total_cmp(&b.1))
                    });
                    if scan_poses {
                        let p = hw.sim().truth().pose;
                        eprintln!(
                            "scan of alarm {alarm_id} begins at {now:.0} s, robot at ({:.2}, {:.2}) facing {:.0} deg",
                            p.x_m,
                            p.y_m,
                            p.yaw_rad.to_degrees()
                        );
                    }
                    first_sweep = true;
                    scanning = nearest.map(|(k, _)| {
                        let pts = outline_points(&scenario.targets[k]);
                        let n = pts.len();
                        reach.push(ScanReach {
                            alarm_id,
                            target: k,
                            points: pts,
                            hit: vec![false; n],
                            swept: false,
                        });
                        reach.len() - 1
                    });
                }
                AgentEvent::ShapeScanCancelled { .. } => scanning = None,
                // `DEMINE_OTHERS_SCAN_X=x`: an alarm within 0.45 m of the line x = `x`
                // (a strip's edge) is decided "avoid" at once, as the base station does
                // when the robot beside alarmed on it first and scans it.
                AgentEvent::AlarmRaised { id, x_m, .. }
                    if others_scan_x.is_some_and(|x| (x_m - x).abs() < 0.45) =>
                {
                    let _ = agent.decide(id, Decision::Avoid);
                }
                // The base station's standing decision: an alarm filed under a target
                // already avoided (within its 0.5 m merge radius, or naming the scan
                // it was raised in) is avoided at once; one naming a scan not yet
                // decided is decided with it.
                AgentEvent::AlarmRaised {
                    id,
                    x_m,
                    y_m,
                    part_of,
                    ..
                } => {
                    let avoided = |a: &demine_robot::core::alarm::Alarm| {
                        a.id != id && a.decision == Some(Decision::Avoid)
                    };
                    let standing = agent.alarms().iter().any(|a| {
                        avoided(a)
                            && ((a.x_m - x_m).hypot(a.y_m - y_m) <= 0.5 || Some(a.id) == part_of)
                    });
                    if standing {
                        let _ = agent.decide(id, Decision::Avoid);
                    } else if let Some(p) = part_of {
                        filed_with.push((id, p));
                    }
                }
                AgentEvent::ShapeScanDone { alarm_id, .. } => {
                    timeline.entry(alarm_id).or_default()[1] = Some(now);
                    scanning = None;
                }
                _ => {}
            }
        }
        let now = hw.sim().time_s();
        due.retain(|&(at, alarm_id)| {
            if at > now {
                return true;
            }
            let _ = agent.decide(alarm_id, Decision::Avoid);
            for &(child, _) in filed_with.iter().filter(|(_, p)| *p == alarm_id) {
                let _ = agent.decide(child, Decision::Avoid);
            }
            false
        });
        let wheels = wheel_points(hw.sim().geometry(), &truth.pose);
        let close = agent.alarms().iter().filter(|a| a.is_hazard()).any(|a| {
            wheels
                .iter()
                .any(|w| (w[0] - a.x_m).hypot(w[1] - a.y_m) < 0.3)
        });
        incursions += u64::from(close && !near);
        near = close;
        if let Some(k) = scanning
            && agent.mode() == Mode::ShapeScan
            && agent.sensing()
        {
            let r = &mut reach[k];
            r.swept = true;
            if first_sweep && scan_poses {
                let p = truth.pose;
                let tg = &scenario.targets[r.target];
                let (s, c) = p.yaw_rad.sin_cos();
                let cross = -(tg.x_m - p.x_m) * s + (tg.y_m - p.y_m) * c;
                eprintln!(
                    "  scan of alarm {} ({}) sweeps from ({:.2}, {:.2}) facing {:.0} deg, the target {cross:.2} m to the side",
                    r.alarm_id,
                    tg.id,
                    p.x_m,
                    p.y_m,
                    p.yaw_rad.to_degrees()
                );
            }
            first_sweep = false;
            for c in truth.coils {
                for (p, h) in r.points.iter().zip(r.hit.iter_mut()) {
                    *h |= (p[0] - c.0).hypot(p[1] - c.1) < 0.03;
                }
            }
        }
        if agent.sensing() {
            match agent.mode() {
                Mode::Search => sensing_heights_m[0].push(truth.coils[1].2),
                Mode::ShapeScan => sensing_heights_m[1].push(truth.coils[1].2),
                _ => {}
            }
        }
        if matches!(agent.mode(), Mode::Search | Mode::ShapeScan)
            && truth.coils[1].2 < cfg.set_height_m + 0.08
        {
            for c in truth.coils {
                cov.mark_disk(c.0, c.1, 0.1);
            }
            let h = truth.coils[1].2;
            hsum += h;
            hn += 1;
            hmin = hmin.min(h);
            hmax = hmax.max(h);
        }
        // `DEMINE_TRAIL=1`: the last of the agent's state also when time runs out.
        let out_of_time =
            hw.sim().time_s() + 0.01 >= max_s && std::env::var_os("DEMINE_TRAIL").is_some();
        if out_of_time {
            for line in &trail {
                eprintln!("  {line}");
            }
        }
        if matches!(
            agent.mode(),
            Mode::Complete | Mode::Aborted | Mode::SafeStop(_)
        ) {
            if matches!(agent.mode(), Mode::SafeStop(_)) {
                for line in &trail {
                    eprintln!("  {line}");
                }
                eprintln!(
                    "safe stop at t={:.0} s: {}",
                    hw.sim().time_s(),
                    agent.describe()
                );
                for a in agent.alarms() {
                    eprintln!(
                        "  alarm {} at ({:.2}, {:.2}) hazard {}",
                        a.id,
                        a.x_m,
                        a.y_m,
                        a.is_hazard()
                    );
                }
            }
            break;
        }
    }
    if let (Some(n), Some(plan)) = (first_plan_legs, agent.plan()) {
        let legs = |from: usize, to: usize| -> Vec<String> {
            plan.legs[from.min(plan.legs.len())..to.min(plan.legs.len())]
                .iter()
                .map(|l| {
                    format!(
                        "{:?} ({:.2},{:.2})->({:.2},{:.2})",
                        l.kind, l.start[0], l.start[1], l.end[0], l.end[1]
                    )
                })
                .collect()
        };
        eprintln!("the plan's legs: {}", legs(0, n).join(", "));
        let extra: Vec<String> = plan.legs[n.min(plan.legs.len())..]
            .iter()
            .map(|l| {
                format!(
                    "{:?} ({:.2},{:.2})->({:.2},{:.2})",
                    l.kind, l.start[0], l.start[1], l.end[0], l.end[1]
                )
            })
            .collect();
        eprintln!("gap legs after the plan's {n}: {}", extra.join(", "));
    }
    let detected_by = |t: &demine_sim::TargetSpec| {
        agent
            .alarms()
            .iter()
            .any(|a| (a.x_m - t.x_m).hypot(a.y_m - t.y_m) <= 0.5)
    };
    let missed: Vec<String> = scenario
        .targets
        .iter()
        .filter(|t| !detected_by(t))
        .map(|t| t.id.clone())
        .collect();
    for a in agent.alarms() {
        let nearest = scenario
            .targets
            .iter()
            .map(|t| (t.id.as_str(), (a.x_m - t.x_m).hypot(a.y_m - t.y_m)))
            .min_by(|p, q| p.1.total_cmp(&q.1));
        if let Some((id, d)) = nearest {
            let when = |t: Option<f64>| t.map_or_else(|| "-".to_string(), |t| format!("{t:.0}"));
            let [start, done, asked] = timeline.get(&a.id).copied().unwrap_or_default();
            eprintln!(
                "  alarm {} at ({:.2}, {:.2}): nearest target {id} at {d:.2} m{}; raised {:.0} s, scan {} - {} s, decision asked {} s",
                a.id,
                a.x_m,
                a.y_m,
                if d > 0.5 { " (false)" } else { "" },
                a.t_s,
                when(start),
                when(done),
                when(asked)
            );
        }
    }
    let false_alarms = agent
        .alarms()
        .iter()
        .filter(|a| {
            !scenario
                .targets
                .iter()
                .any(|t| (a.x_m - t.x_m).hypot(a.y_m - t.y_m) <= 0.5)
        })
        .count();
    let answers: Vec<String> = scenario
        .targets
        .iter()
        .zip(&peak)
        .map(|(t, p)| format!("{}:{p:.0}", t.id))
        .collect();
    eprintln!(
        "peak channel residual within 25 cm of each target (counts; threshold {}): {}",
        cfg.alarm.threshold,
        answers.join(" ")
    );
    background.sort_by(f32::total_cmp);
    let quantile = |q: f64| {
        background
            .get(((background.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    eprintln!(
        "bare-ground residual in the search (coil > 0.6 m from every target, {} readings): 99 % {:.0}, 99.9 % {:.0}, 99.99 % {:.0}, max {:.0} counts",
        background.len(),
        quantile(0.99),
        quantile(0.999),
        quantile(0.9999),
        quantile(1.0)
    );
    let reached: Vec<String> = milestones
        .iter()
        .map(|(m, t)| match t {
            Some(t) => format!("{:.0} % at {t:.0} s", m * 100.0),
            None => format!("{:.0} % not reached", m * 100.0),
        })
        .collect();
    eprintln!(
        "coverage (truth) reached {}; gap lanes planned at {}",
        reached.join(", "),
        gaps_from_s.map_or("never".into(), |t| format!("{t:.0} s"))
    );
    if let Some(path) = std::env::var_os("DEMINE_GAP_HOLES") {
        let mut path = path;
        path.push(".track");
        if let Err(e) = std::fs::write(&path, &track) {
            eprintln!("writing {}: {e}", path.to_string_lossy());
        }
    }
    if let Some(g) = &at_gaps {
        let m = agent.metrics();
        eprintln!(
            "gap lanes: search {:.0} s, shape scan {:.0} s, turning {:.0} s, distance {:.1} m, agent's coverage {:.2} % -> {:.2} %",
            m.time_search_s - g.time_search_s,
            m.time_shape_scan_s - g.time_shape_scan_s,
            m.time_turning_s - g.time_turning_s,
            m.distance_m - g.distance_m,
            100.0 * g.coverage_fraction,
            100.0 * m.coverage_fraction
        );
    }
    // Where the holes are: uncovered 5 cm cells per 0.5 m block, the worst first.
    let mut blocks: std::collections::BTreeMap<(i64, i64), usize> = Default::default();
    for c in cov.uncovered() {
        *blocks
            .entry(((c[0] / 0.5).floor() as i64, (c[1] / 0.5).floor() as i64))
            .or_default() += 1;
    }
    let mut worst: Vec<_> = blocks.into_iter().collect();
    worst.sort_by_key(|b| std::cmp::Reverse(b.1));
    let holes: Vec<String> = worst
        .iter()
        .take(12)
        .map(|((i, j), n)| format!("({:.1},{:.1}):{n}", *i as f64 * 0.5, *j as f64 * 0.5))
        .collect();
    eprintln!(
        "uncovered 5 cm cells by 0.5 m block (corner: count): {}",
        holes.join(" ")
    );
    Report {
        time_s: hw.sim().time_s(),
        complete: agent.mode() == Mode::Complete,
        detected: scenario.targets.len() - missed.len(),
        targets: scenario.targets.len(),
        missed,
        alarms: agent.alarms().len(),
        false_alarms,
        incursions,
        contacts: hw.sim().truth().head_contacts,
        coverage: cov.fraction(),
        height_mean_m: if hn > 0 { hsum / hn as f64 } else { f64::NAN },
        height_min_m: hmin,
        height_max_m: hmax,
        sensing_heights_m: sensing_heights_m.map(|mut v| {
            v.sort_by(f64::total_cmp);
            v
        }),
        metrics: agent.metrics(),
        scan_reach: reach
            .iter()
            .filter(|r| r.swept)
            .map(|r| {
                let share = r.hit.iter().filter(|h| **h).count() as f64 / r.hit.len().max(1) as f64;
                (scenario.targets[r.target].id.clone(), share)
            })
            .collect(),
    }
}

/// One shape scan's reach: the target nearest its alarm (an index into the
/// scenario's), that target's outline points 1 cm apart, which of them a coil passed
/// within 3 cm of, head down, and whether the scan swept at all (a scan ended or
/// decided before its first sweep is not scored).
struct ScanReach {
    alarm_id: u64,
    target: usize,
    points: Vec<[f64; 2]>,
    hit: Vec<bool>,
    swept: bool,
}

/// A number of seconds from the environment variable `name`: 0 when unset or not a
/// number, never negative.
fn seconds_from_env(name: &str) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .unwrap_or(0.0)
        .max(0.0)
}

/// A target's footprint outline (every ring), points about 1 cm apart.
fn outline_points(t: &demine_sim::TargetSpec) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    for poly in demine_sim::targets::footprint(t) {
        for ring in poly {
            for w in ring.windows(2) {
                let n = ((w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) / 0.01)
                    .ceil()
                    .max(1.0);
                for i in 0..n as usize {
                    let f = i as f64 / n;
                    out.push([
                        w[0][0] + f * (w[1][0] - w[0][0]),
                        w[0][1] + f * (w[1][1] - w[0][1]),
                    ]);
                }
            }
        }
    }
    out
}

fn print(name: &str, r: &Report) {
    println!("== {name}");
    println!(
        "  mission time          {:.0} s (complete: {})",
        r.time_s, r.complete
    );
    println!(
        "  targets detected      {}/{} (missed {:?}); alarms {} ({} false)",
        r.detected, r.targets, r.missed, r.alarms, r.false_alarms
    );
    println!(
        "  wheel incursions      {} (within 0.3 m of an unresolved alarm)",
        r.incursions
    );
    println!("  head-ground contacts  {}", r.contacts);
    println!(
        "  coverage (truth)      {:.3} % of 5 cm cells; agent's own {:.3} %",
        100.0 * r.coverage,
        100.0 * r.metrics.coverage_fraction
    );
    println!(
        "  head height (truth)   mean {:.3} m, min {:.3} m, max {:.3} m",
        r.height_mean_m, r.height_min_m, r.height_max_m
    );
    for (label, sh) in ["head in search       ", "head in shape scans  "]
        .iter()
        .zip(&r.sensing_heights_m)
    {
        if sh.is_empty() {
            continue;
        }
        let q = |p: f64| sh[((sh.len() - 1) as f64 * p).round() as usize];
        let high = sh.iter().filter(|h| **h > 0.15).count() as f64 / sh.len() as f64;
        println!(
            "  {label} median {:.3} m, 90th percentile {:.3} m, {:.1} % above 0.15 m",
            q(0.5),
            q(0.9),
            100.0 * high
        );
    }
    let m = &r.metrics;
    println!(
        "  time per mode         search {:.0} s, shape scan {:.0} s, hold {:.0} s, turning {:.0} s; distance {:.1} m; safety refusals {}, escapes {}, suspect slow-downs {}, legs given up {}",
        m.time_search_s,
        m.time_shape_scan_s,
        m.time_hold_s,
        m.time_turning_s,
        m.distance_m,
        m.safety_refusals,
        m.escapes,
        m.suspect_slowdowns,
        m.legs_skipped
    );
    let reach: Vec<String> = r
        .scan_reach
        .iter()
        .map(|(id, share)| format!("{id} {share:.2}"))
        .collect();
    let mean = r.scan_reach.iter().map(|s| s.1).sum::<f64>() / r.scan_reach.len().max(1) as f64;
    println!(
        "  scans' reach          {} (mean {mean:.2}: share of the target's outline a coil passed within 3 cm of)",
        reach.join(", ")
    );
}

/// The default agent settings, with the alarm levels overridable for trials:
/// `DEMINE_ALARM_THRESHOLD`, `DEMINE_ALARM_RELEASE` (counts), `DEMINE_SHAPE_WINDOW`,
/// `DEMINE_SUSPECT` (share of the alarm threshold that slows the search, 0 = never),
/// `DEMINE_SUSPECT_SPEED` (share of the search speed then), `DEMINE_SUSPECT_SLOW` (m),
/// `DEMINE_SHAPE_BEHIND`, `DEMINE_SHAPE_CROSS_MAX`, `DEMINE_SHAPE_START_CUT`, `DEMINE_STAGING` (clear ground round the start), `DEMINE_SHAPE_STEP` (m),
/// `DEMINE_SHAPE_SWEEP_SPEED` (rad/s), `DEMINE_SHAPE_EXTEND` (share of the peak), `DEMINE_FILL_GAPS` (0/1),
/// `DEMINE_FACE_ALARM` (0/1), `DEMINE_STEP_IN_TURN` (0/1: shape-scan steps in the sweep's turn), `DEMINE_SHAPE_QUIET` (quiet sweeps that end a scan, 0 = off),
/// `DEMINE_SHAPE_QUIET_SHARE`, `DEMINE_SEARCH_SWEEP` (search half arc, rad),
/// `DEMINE_SEARCH_SWEEP_SPEED` (rad/s), `DEMINE_SWEEP_ACCEL` (rad/s^2), `DEMINE_LANE_MAX` (widest lane spacing, m),
/// `DEMINE_CONNECTOR_SPEED` (m/s), `DEMINE_GAP_CONNECTOR_SPEED` (m/s), `DEMINE_GAP_TURN_RATE` (rad/s), `DEMINE_TURN_RATE` (rad/s),
/// `DEMINE_GAP_ROUNDS`, `DEMINE_GAP_MIN_CELLS`, `DEMINE_MAP_AGE` (s a map cell stays known), `DEMINE_LEG_HOLD` (s the base may wait at a leg's start for the map, 0 = never),
/// `DEMINE_MAP_PROCESS_NOISE` (m^2/s), `DEMINE_CLEARANCE` (the head's least clearance
/// over the highest ground under it, m), `DEMINE_SIGMA_FACTOR` (map heights read as
/// h + this x sigma), `DEMINE_MAP_CELL` (the height map's cell, m), `DEMINE_SCAN_TILT_MIN`, `DEMINE_SCAN_TILT_MAX`
/// (the laser's nod in shape scans, rad), `DEMINE_SCAN_TILT_AIM` (where the scan nod's
/// shallow end lands ahead of the pivot, m; 0 = the fixed limit). (`DEMINE_DECISION_DELAY`, `DEMINE_FIELD_DEPTH` and
/// `DEMINE_GAP_HOLES` are read where they are used.)
fn config_from_env() -> AgentConfig {
    let num = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let mut cfg = AgentConfig::default();
    // The scan nod's aim (m ahead of the pivot); 0 turns aiming off.
    if let Some(v) = num("DEMINE_SCAN_TILT_AIM") {
        cfg.scan_tilt_aim_m = (v > 0.0).then_some(v);
    }
    // Knobs that set a number as it is.
    for (key, field) in [
        ("DEMINE_ALARM_THRESHOLD", &mut cfg.alarm.threshold),
        ("DEMINE_ALARM_RELEASE", &mut cfg.alarm.release),
        ("DEMINE_SHAPE_WINDOW", &mut cfg.shape_window_m),
        ("DEMINE_SUSPECT", &mut cfg.suspect_share),
        ("DEMINE_SUSPECT_SPEED", &mut cfg.suspect_speed_share),
        ("DEMINE_SUSPECT_SLOW", &mut cfg.suspect_slow_m),
        ("DEMINE_SHAPE_BEHIND", &mut cfg.shape_window_behind_m),
        ("DEMINE_SHAPE_CROSS_MAX", &mut cfg.shape_cross_max_m),
        ("DEMINE_SHAPE_START_CUT", &mut cfg.shape_start_cut_max_m),
        ("DEMINE_STAGING", &mut cfg.staging_clear_m),
        ("DEMINE_SHAPE_EXTEND", &mut cfg.shape_extend_share),
        ("DEMINE_SHAPE_STEP", &mut cfg.shape_step_m),
        ("DEMINE_SHAPE_SWEEP_SPEED", &mut cfg.shape_sweep_speed_rad_s),
        ("DEMINE_SHAPE_QUIET_SHARE", &mut cfg.shape_quiet_share),
        ("DEMINE_SWEEP_ACCEL", &mut cfg.sweep_accel_rad_s2),
        ("DEMINE_SCAN_TILT_MIN", &mut cfg.scan_tilt_min_rad),
        ("DEMINE_SCAN_TILT_MAX", &mut cfg.scan_tilt_max_rad),
        ("DEMINE_SEARCH_SWEEP", &mut cfg.search_sweep_half_rad),
        (
            "DEMINE_SEARCH_SWEEP_SPEED",
            &mut cfg.search_sweep_speed_rad_s,
        ),
        (
            "DEMINE_CONNECTOR_SPEED",
            &mut cfg.planner.connector_speed_mps,
        ),
        ("DEMINE_TURN_RATE", &mut cfg.planner.turn_rate_rad_s),
        (
            "DEMINE_GAP_CONNECTOR_SPEED",
            &mut cfg.gap_connector_speed_mps,
        ),
        ("DEMINE_GAP_TURN_RATE", &mut cfg.gap_turn_rate_rad_s),
        ("DEMINE_LANE_MAX", &mut cfg.planner.max_lane_spacing_m),
        ("DEMINE_MAP_AGE", &mut cfg.profile.max_cell_age_s),
        ("DEMINE_LEG_HOLD", &mut cfg.leg_start_hold_s),
        ("DEMINE_MAP_PROCESS_NOISE", &mut cfg.map.process_noise_m2_s),
        ("DEMINE_CLEARANCE", &mut cfg.clearance_m),
        ("DEMINE_SIGMA_FACTOR", &mut cfg.profile.sigma_factor),
        ("DEMINE_MAP_CELL", &mut cfg.map.cell_m),
    ] {
        if let Some(v) = num(key) {
            *field = v;
        }
    }
    if let Some(v) = num("DEMINE_STEP_IN_TURN") {
        cfg.shape_step_in_turn = v != 0.0;
    }
    if let Some(v) = num("DEMINE_FACE_ALARM") {
        cfg.shape_face_alarm = v != 0.0;
    }
    if let Some(v) = num("DEMINE_SHAPE_QUIET") {
        cfg.shape_quiet_steps = v.clamp(0.0, 1000.0) as u32;
    }
    if let Some(v) = num("DEMINE_FILL_GAPS") {
        cfg.fill_gaps = v != 0.0;
    }
    if let Some(v) = num("DEMINE_GAP_MIN_CELLS") {
        cfg.gap_min_cells = v.clamp(1.0, 1e6) as usize;
    }
    if let Some(v) = num("DEMINE_GAP_ROUNDS") {
        cfg.gap_rounds = v.clamp(0.0, 20.0) as u32;
    }
    cfg
}

fn main() {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "demo-minefield".to_string());
    let max_s: f64 = args
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200_000.0);
    let mut scenario = match load_scenario(&name) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("scenario {name}: {e}");
            std::process::exit(2);
        }
    };
    // `DEMINE_STRIP=k/n`: the k-th of n strips the demo gives its robots, started where
    // the demo starts that robot, with only the targets inside it.
    if let Ok(spec) = std::env::var("DEMINE_STRIP") {
        let parsed = spec.split_once('/').and_then(|(k, n)| {
            Some((
                k.trim().parse::<usize>().ok()?,
                n.trim().parse::<usize>().ok()?,
            ))
        });
        let Some((k, n)) = parsed.filter(|(k, n)| *k >= 1 && k <= n) else {
            eprintln!("DEMINE_STRIP={spec}: expected k/n with 1 <= k <= n");
            std::process::exit(2);
        };
        let strip = demine_common::geometry::split_field(&scenario.field, n)[k - 1].clone();
        scenario.robot_start = demine_common::geometry::strip_start(&strip);
        // `DEMINE_STRIP_ALL_TARGETS=1`: keep the neighbours' targets buried too, so the
        // robot alarms on those its sweep reaches past its strip's edge, as in the demo.
        if std::env::var_os("DEMINE_STRIP_ALL_TARGETS").is_none() {
            scenario
                .targets
                .retain(|t| demine_robot::core::planner::contains(&strip, t.x_m, t.y_m));
        }
        scenario.field = strip;
    }
    // `DEMINE_FIELD_DEPTH`: keep only the field's southern part this deep (m), with the
    // targets inside it (the mission tests' corner of a strip).
    if let Some(depth) = std::env::var("DEMINE_FIELD_DEPTH")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
    {
        let (x0, x1, y0) = scenario.field.iter().fold(
            (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY),
            |(a, b, c), p| (a.min(p[0]), b.max(p[0]), c.min(p[1])),
        );
        let field = vec![[x0, y0], [x1, y0], [x1, y0 + depth], [x0, y0 + depth]];
        scenario
            .targets
            .retain(|t| demine_robot::core::planner::contains(&field, t.x_m, t.y_m));
        scenario.field = field;
    }
    let base = config_from_env();
    let only = args.next();
    let run_slow = |base: AgentConfig| {
        let slow = run(
            &scenario,
            AgentConfig {
                slow_only: true,
                ..base
            },
            max_s,
        );
        print("slow only (paper baseline)", &slow);
        slow
    };
    if only.as_deref() == Some("slow-only") {
        run_slow(base);
        return;
    }
    let fast = run(&scenario, base.clone(), max_s);
    print("two-speed (search + shape scans)", &fast);
    if only.as_deref() == Some("two-speed") {
        return;
    }
    let slow = run_slow(base);
    println!(
        "== slow-only / two-speed time ratio: {:.2}",
        slow.time_s / fast.time_s
    );
}
