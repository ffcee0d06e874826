//! Benchmark: one robot with full sensing (laser 15 Hz with 811 beams, detector
//! 30 Hz on 3 coils, GNSS) driving lanes over the demo minefield while sweeping
//! its arm; prints the simulated-time / wall-time ratio.
//!
//! `cargo run --release -p demine-sim --example bench_sim [-- SIM_SECONDS] [--no-laser]`

use std::time::Instant;

use demine_sim::{Simulator, load_scenario};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let sim_seconds: f64 = args.iter().find_map(|s| s.parse().ok()).unwrap_or(600.0);
    // `--no-laser` shows what the laser costs.
    let laser = !args.iter().any(|a| a == "--no-laser");
    let scenario = load_scenario("demo-minefield")?;
    let build = Instant::now();
    let mut sim = Simulator::new(&scenario, 1)?;
    let build_s = build.elapsed().as_secs_f64();
    let control_dt = 0.05;
    let lane_spacing = 1.0;
    let (x_min, x_max, y_min, y_max) = (-6.5, 6.5, -4.5, 4.5);
    let mut lane = 0usize;
    let mut heading_east = true;
    let (mut readings, mut scans, mut beams, mut contacts_max) = (0usize, 0usize, 0usize, 0u64);
    let mut sweep_dir = 1.0;
    sim.set_tilt_target(-0.6);
    sim.set_laser_enabled(laser);
    let cpu_at_start = thread_cpu_s().unwrap_or(0.0);
    let start = Instant::now();
    while sim.time_s() < sim_seconds {
        let fix = sim.gnss();
        let lane_y = (y_min + lane as f64 * lane_spacing).min(y_max);
        let (dir, goal_yaw) = if heading_east {
            (1.0, 0.0)
        } else {
            (-1.0, std::f64::consts::PI)
        };
        let cross = (lane_y - fix.y_m) * dir;
        let desired = goal_yaw + (1.5 * cross).clamp(-1.0, 1.0);
        let err = demine_sim::sim::wrap_angle(desired - fix.heading_rad);
        let v = if err.abs() > 0.5 { 0.05 } else { 0.35 };
        sim.set_base_command(v, (2.0 * err).clamp(-1.0, 1.0));
        if (heading_east && fix.x_m > x_max) || (!heading_east && fix.x_m < x_min) {
            heading_east = !heading_east;
            lane = (lane + 1) % 10;
        }
        let sweep = sim.joints().sweep_rad;
        if sweep > 0.6 {
            sweep_dir = -1.0;
        } else if sweep < -0.6 {
            sweep_dir = 1.0;
        }
        sim.set_sweep_velocity(0.5 * sweep_dir);
        sim.set_lift_target(sim.geometry().lift_for_height(0.12));
        sim.step(control_dt);
        readings += sim.drain_detector().len();
        for scan in sim.drain_laser() {
            scans += 1;
            beams += scan.ranges_m.iter().filter(|r| r.is_finite()).count();
        }
        contacts_max = sim.truth().head_contacts;
    }
    let wall = start.elapsed().as_secs_f64();
    let t = sim.time_s();
    let pose = sim.truth().pose;
    println!("scenario=demo-minefield sim_s={t:.1} wall_s={wall:.3} world_build_s={build_s:.3}");
    println!(
        "detector_readings={readings} laser_scans={scans} laser_echoes={beams} head_contacts={contacts_max}"
    );
    println!(
        "final_pose=({:.2}, {:.2}, {:.2}) lanes_started={}",
        pose.x_m,
        pose.y_m,
        pose.yaw_rad,
        lane + 1
    );
    println!("sim_speedup_x={:.0}", t / wall);
    // On a shared machine wall time includes waiting for a core; CPU time does not.
    if let Some(cpu) = thread_cpu_s() {
        println!(
            "sim_speedup_cpu_x={:.0} cpu_s={cpu:.3}",
            t / (cpu - cpu_at_start).max(1e-9)
        );
    }
    Ok(())
}

/// CPU time of this thread (s), from Linux's schedstat; `None` elsewhere.
fn thread_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}
