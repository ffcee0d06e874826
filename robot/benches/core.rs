//! Benchmarks of the agent's pure cores: one terrain profile update per laser scan
//! (811 beams fused into the height map, then the sweep profile read back) and one
//! 100 Hz control tick.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use demine_common::frames::laser_ray_in_body;
use demine_common::geometry::{Pose2, RobotGeometry};
use demine_robot::core::{Agent, AgentConfig, JointReadings, LaserScan, PoseFix};

/// An 811-beam scan of gently rolling ground as seen from `pose`.
fn scan(g: &RobotGeometry, pose: &Pose2, t_s: f64, tilt_rad: f64) -> LaserScan {
    let inc = 1.5 * std::f64::consts::PI / 810.0;
    let amin = -std::f64::consts::FRAC_PI_4;
    let (s, c) = pose.yaw_rad.sin_cos();
    let ranges_m = (0..811)
        .map(|i| {
            let (o, d) = laser_ray_in_body(g, amin + i as f64 * inc, tilt_rad);
            if d.z >= -1e-3 {
                return f32::NAN;
            }
            // March to the surface z = 0.02 sin(x) sin(y) in the field frame.
            let mut r = 0.0;
            while r < 4.0 {
                let p = o + d * r;
                let (x, y) = (pose.x_m + c * p.x - s * p.y, pose.y_m + s * p.x + c * p.y);
                if p.z <= 0.02 * x.sin() * y.sin() {
                    return r as f32;
                }
                r += 0.005;
            }
            f32::NAN
        })
        .collect();
    LaserScan {
        t_s,
        tilt_rad,
        angle_min_rad: amin,
        angle_increment_rad: inc,
        ranges_m,
    }
}

fn agent_on_field(g: &RobotGeometry) -> (Agent, PoseFix, JointReadings) {
    let mut agent = Agent::new(AgentConfig::default(), *g);
    agent
        .start_mission(
            vec![[0.0, 0.0], [20.0, 0.0], [20.0, 10.0], [0.0, 10.0]],
            0.0,
        )
        .expect("valid field");
    let pose = Pose2 {
        x_m: 5.0,
        y_m: 3.0,
        yaw_rad: 0.3,
    };
    let fix = PoseFix {
        t_s: 0.0,
        pose,
        rtk_fixed: true,
    };
    let joints = JointReadings {
        sweep_rad: 0.1,
        lift_rad: 0.12,
        tilt_rad: -0.7,
    };
    for k in 0..40 {
        let t = k as f64 * 0.05;
        let tilt = -0.9 + 0.4 * (k % 10) as f64 / 10.0;
        agent.on_laser(
            &scan(g, &pose, t, tilt),
            &joints,
            &PoseFix { t_s: t, ..fix },
        );
        agent.tick(t, &PoseFix { t_s: t, ..fix }, &joints);
    }
    (agent, fix, joints)
}

fn benches(c: &mut Criterion) {
    let g = RobotGeometry::default();
    let (mut agent, fix, joints) = agent_on_field(&g);
    let pose = fix.pose;
    let scans: Vec<LaserScan> = (0..8)
        .map(|k| scan(&g, &pose, 2.0, -0.9 + 0.05 * k as f64))
        .collect();
    let mut k = 0usize;
    let mut t = 2.0;
    c.bench_function("profile_update_per_scan_811", |b| {
        b.iter(|| {
            k += 1;
            t += 0.025;
            let mut s = scans[k % scans.len()].clone();
            s.t_s = t;
            agent.on_laser(black_box(&s), &joints, &PoseFix { t_s: t, ..fix });
        })
    });
    let (mut agent, fix, joints) = agent_on_field(&g);
    let mut k = 0u64;
    c.bench_function("control_tick", |b| {
        b.iter(|| {
            // Times cycle within the profile's validity after the last scan (t = 1.95 s),
            // so every tick follows the profile rather than the stale-profile path.
            k += 1;
            let t = 2.0 + (k % 40) as f64 * 0.01;
            black_box(agent.tick(black_box(t), &PoseFix { t_s: t, ..fix }, &joints))
        })
    });
}

criterion_group!(core_benches, benches);
criterion_main!(core_benches);
