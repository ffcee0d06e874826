//! Arm control laws: the sweep (yaw) in speed control with a trapezoidal profile
//! between the sweep limits, slowed where the terrain ahead rises faster than the
//! lift can follow; the lift (pitch) in position control by a PI with anti-windup.
//!
//! The lift output is a **position target** (rad): the simulator's and the
//! hardware's lift is a rate-limited position actuator, so the PI adds a
//! correction to the profile's feedforward, `u = r + kp e + ki integral(e)`,
//! integrating only while the output is not clamped and the error is inside
//! `integrate_band_rad` (a slew at the actuator's rate limit is not an error the
//! integrator should learn).

use serde::{Deserialize, Serialize};

use super::profile::SweepProfile;

/// Sweep controller state: the direction of travel and the last commanded speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepController {
    dir: f64,
    vel_rad_s: f64,
    reversed: bool,
}

impl Default for SweepController {
    fn default() -> Self {
        Self {
            dir: 1.0,
            vel_rad_s: 0.0,
            reversed: false,
        }
    }
}

impl SweepController {
    /// One control step. `limits` are the sweep limits of the current mode (already
    /// inside the joint limits), `speed_rad_s` the cruise speed, `accel_rad_s2` the
    /// ramp. Returns the sweep velocity command (rad/s).
    pub fn update(
        &mut self,
        sweep_rad: f64,
        limits: (f64, f64),
        speed_rad_s: f64,
        accel_rad_s2: f64,
        dt_s: f64,
    ) -> f64 {
        let (lo, hi) = (limits.0.min(limits.1), limits.0.max(limits.1));
        self.reversed = false;
        let tol = 1e-3;
        if self.dir > 0.0 && sweep_rad >= hi - tol && (hi - lo) > 2.0 * tol {
            self.dir = -1.0;
            self.reversed = true;
        } else if self.dir < 0.0 && sweep_rad <= lo + tol && (hi - lo) > 2.0 * tol {
            self.dir = 1.0;
            self.reversed = true;
        }
        let remaining = if self.dir > 0.0 {
            hi - sweep_rad
        } else {
            sweep_rad - lo
        };
        // Trapezoid: cruise, or the speed from which the ramp stops at the limit
        // (less the distance this step covers, so the discrete ramp lands on it).
        let step = accel_rad_s2 * dt_s;
        let ahead = (remaining - self.vel_rad_s.abs() * dt_s).max(0.0);
        let brake = (2.0 * accel_rad_s2 * ahead).sqrt();
        let target = self.dir * speed_rad_s.max(0.0).min(brake);
        self.vel_rad_s += (target - self.vel_rad_s).clamp(-step, step);
        self.vel_rad_s
    }

    /// True when the last update turned the sweep around at a limit.
    pub fn reversed(&self) -> bool {
        self.reversed
    }

    /// Current direction of travel (+1 left, -1 right).
    pub fn direction(&self) -> f64 {
        self.dir
    }

    /// Stops the sweep at once (for holds); the ramp restarts from zero.
    pub fn stop(&mut self) {
        self.vel_rad_s = 0.0;
    }

    pub fn velocity_rad_s(&self) -> f64 {
        self.vel_rad_s
    }
}

/// Largest sweep speed at which the lift, rising at `lift_rate_rad_s`, reaches
/// every lift ahead of the head (within `window_rad` in direction `dir`) in time:
/// at angular distance `d` a rise `dl` needs `d / w >= dl / rate`.
pub fn terrain_speed_limit(
    profile: &SweepProfile,
    sweep_rad: f64,
    lift_now_rad: f64,
    dir: f64,
    window_rad: f64,
    lift_rate_rad_s: f64,
    speed_max_rad_s: f64,
) -> f64 {
    let mut w = speed_max_rad_s;
    let n = (window_rad / profile.bin_rad).ceil() as usize;
    for k in 1..=n {
        let d = k as f64 * profile.bin_rad;
        let Some(l) = profile.lift_at(sweep_rad + dir * d) else {
            break;
        };
        let rise = l - lift_now_rad;
        if rise > 1e-4 {
            w = w.min(lift_rate_rad_s * d / rise);
        }
    }
    w.max(0.0)
}

/// Lift PI parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiftPiConfig {
    pub kp: f64,
    /// Integral gain (1/s).
    pub ki: f64,
    /// Bound of the integral term's contribution (rad).
    pub integral_limit_rad: f64,
    /// Errors larger than this are slews, not offsets: no integration (rad).
    pub integrate_band_rad: f64,
}

impl Default for LiftPiConfig {
    fn default() -> Self {
        Self {
            kp: 0.3,
            ki: 2.0,
            integral_limit_rad: 0.05,
            integrate_band_rad: 0.03,
        }
    }
}

/// PI on the lift angle producing a position target.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LiftPi {
    cfg: LiftPiConfig,
    integral_rad: f64,
}

impl LiftPi {
    pub fn new(cfg: LiftPiConfig) -> Self {
        Self {
            cfg,
            integral_rad: 0.0,
        }
    }

    /// One step: reference and measured lift (rad), joint limits, dt (s).
    pub fn update(
        &mut self,
        reference_rad: f64,
        measured_rad: f64,
        limits: (f64, f64),
        dt_s: f64,
    ) -> f64 {
        let e = reference_rad - measured_rad;
        let unclamped = reference_rad + self.cfg.kp * e + self.cfg.ki * self.integral_rad;
        let saturated_high = unclamped >= limits.1 && e > 0.0;
        let saturated_low = unclamped <= limits.0 && e < 0.0;
        if e.abs() <= self.cfg.integrate_band_rad
            && !saturated_high
            && !saturated_low
            && self.cfg.ki > 0.0
        {
            let bound = self.cfg.integral_limit_rad / self.cfg.ki;
            self.integral_rad = (self.integral_rad + e * dt_s).clamp(-bound, bound);
        }
        (reference_rad + self.cfg.kp * e + self.cfg.ki * self.integral_rad)
            .clamp(limits.0, limits.1)
    }

    /// Integral term's contribution (rad).
    pub fn integral_term_rad(&self) -> f64 {
        self.cfg.ki * self.integral_rad
    }

    pub fn reset(&mut self) {
        self.integral_rad = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs the sweep against an ideal velocity-following joint.
    fn run_sweep(
        limits: (f64, f64),
        speed: f64,
        accel: f64,
        start: f64,
        seconds: f64,
    ) -> (Vec<f64>, Vec<f64>, usize) {
        let mut c = SweepController::default();
        let (mut pos, dt) = (start, 0.01);
        let (mut ps, mut vs, mut flips) = (vec![], vec![], 0);
        for _ in 0..(seconds / dt) as usize {
            let v = c.update(pos, limits, speed, accel, dt);
            flips += c.reversed() as usize;
            pos += v * dt;
            ps.push(pos);
            vs.push(v);
        }
        (ps, vs, flips)
    }

    #[test]
    fn sweep_is_trapezoidal_within_limits() {
        let check = |limits: (f64, f64), speed: f64, accel: f64, min_flips: usize| {
            let (ps, vs, flips) = run_sweep(limits, speed, accel, 0.0, 20.0);
            let over = ps
                .iter()
                .fold(0.0f64, |m, p| m.max(p - limits.1).max(limits.0 - p));
            assert!(over < 0.01, "overshoot {over}");
            assert!(vs.iter().all(|v| v.abs() <= speed + 1e-9), "speed cap");
            let accels = vs
                .windows(2)
                .map(|w| (w[1] - w[0]).abs() / 0.01)
                .fold(0.0, f64::max);
            assert!(accels <= accel + 1e-6, "acceleration {accels}");
            assert!(flips >= min_flips, "only {flips} reversals");
            // Cruise: most samples at the cruise speed (uniform along the arc).
            let cruise = vs.iter().filter(|v| (v.abs() - speed).abs() < 1e-9).count();
            assert!(
                cruise as f64 > 0.6 * vs.len() as f64,
                "cruise share {cruise}/{}",
                vs.len()
            );
        };
        // +-0.8 rad at 0.5 rad/s: a half sweep is 3.2 s + 0.25 s of ramps: 5 reversals in 20 s.
        check((-0.8, 0.8), 0.5, 2.0, 5);
        // 80 degree shape-scan sweep at 0.25 rad/s.
        check((-0.7, 0.7), 0.25, 1.0, 3);
    }

    #[test]
    fn sweep_returns_into_moved_limits() {
        let (ps, _, _) = run_sweep((0.4, 1.0), 0.5, 2.0, -0.5, 10.0);
        assert!(ps[ps.len() - 1] >= 0.39 && ps[ps.len() - 1] <= 1.01);
    }

    fn profile_with(lifts: Vec<f64>) -> SweepProfile {
        SweepProfile {
            bin_rad: 0.01,
            yaw_min_rad: 0.0,
            lift_rad: lifts.clone(),
            ground_m: lifts,
            ..Default::default()
        }
    }

    #[test]
    fn terrain_limit_slows_before_a_rise() {
        // Flat then a 0.1 rad rise starting 0.10 rad ahead of yaw 0.
        let mut l = vec![0.1; 100];
        for v in l.iter_mut().skip(10) {
            *v = 0.2;
        }
        let p = profile_with(l);
        let check = |yaw: f64, dir: f64, want: f64| {
            let w = terrain_speed_limit(&p, yaw, 0.1, dir, 0.3, 0.4, 0.5);
            assert!(
                (w - want).abs() < 1e-9,
                "yaw {yaw} dir {dir}: {w} != {want}"
            );
        };
        // Rise 0.1 rad at 0.10 rad ahead at 0.4 rad/s: w <= 0.4 * 0.10 / 0.1 = 0.4.
        check(0.0, 1.0, 0.4);
        // At 0.05 rad ahead: 0.2 rad/s.
        check(0.05, 1.0, 0.2);
        // Moving away from it: full speed.
        check(0.05, -1.0, 0.5);
    }

    #[test]
    fn lift_pi_removes_an_offset_and_does_not_wind_up() {
        // Plant: a position actuator that sags 0.02 rad under the head's weight.
        let cfg = LiftPiConfig::default();
        let mut pi = LiftPi::new(cfg);
        let limits = (-0.5, 0.25);
        let mut measured = 0.0;
        for _ in 0..500 {
            let u = pi.update(0.1, measured, limits, 0.01);
            measured = u - 0.02;
        }
        assert!((measured - 0.1).abs() < 1e-3, "steady state {measured}");
        // A reference beyond the limit: output clamped, integral bounded.
        let mut pi = LiftPi::new(cfg);
        for _ in 0..1000 {
            let u = pi.update(0.4, 0.24, limits, 0.01);
            assert!(u <= limits.1);
        }
        assert!(pi.integral_term_rad().abs() <= cfg.integral_limit_rad + 1e-12);
        // A slew (large error) does not integrate.
        let mut pi = LiftPi::new(cfg);
        pi.update(0.2, -0.2, limits, 0.01);
        assert_eq!(pi.integral_term_rad(), 0.0);
    }
}
