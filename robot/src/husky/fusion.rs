//! The Husky backend's pure part: decoded ROS messages and VMP3 samples in,
//! one [`SensorFrame`] for the agent out, with the watchdog's verdict.
//!
//! No zenoh, no serial port, no clock: every input carries its arrival time
//! (seconds on the backend's clock) and [`HuskyState::frame`] is asked for a
//! frame "now". That keeps the pose fusion and the stop rules testable.
//!
//! - **Pose**: position from the last GNSS fix in the field's ENU frame, less
//!   the antenna's offset; heading from a dual-antenna receiver's `Imu`, or
//!   the odometry's yaw turned by an offset that course over ground corrects
//!   while driving straight.
//! - **Laser**: ROS angles (0 ahead, counter-clockwise) become the paper's
//!   `t_L` (0 to the right, pi/2 ahead) by adding pi/2; the tilt is the last
//!   `joint_states` tilt; ranges outside `[range_min, range_max]` are dropouts.
//! - **Watchdog**: the e-stop topic, each sensor's age against its limit, and
//!   the GNSS fix quality. Reasons are stable strings (no changing numbers) so
//!   the runtime sees one stop, not one per tick.

use demine_common::geometry::Pose2;
use demine_hw::arm::{ArmError, ArmFeedback};
use demine_hw::cdr::msgs::{Imu, JointState, LaserScan as RosLaserScan, NavSatFix, Odometry};
use demine_hw::config::HuskyConfig;
use demine_hw::gnss::{self, CourseOverGround, EnuFix, HeadingSource};
use demine_hw::vmp3::Vmp3Sample;

use crate::core::sensors::{DetectorReading, JointReadings, LaserScan, PoseFix};
use crate::hardware::SensorFrame;

/// The sensors the watchdog watches, in the order reasons are reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Sensor {
    Odometry,
    GnssFix,
    Heading,
    LaserScan,
    JointStates,
    Detector,
}

impl Sensor {
    pub fn as_str(&self) -> &'static str {
        match self {
            Sensor::Odometry => "odometry",
            Sensor::GnssFix => "gnss fix",
            Sensor::Heading => "gnss heading",
            Sensor::LaserScan => "laser scan",
            Sensor::JointStates => "joint states",
            Sensor::Detector => "vmp3 detector",
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct OdomState {
    yaw_rad: f64,
    forward_mps: f64,
}

/// Everything the backend knows about the robot, fed message by message.
#[derive(Debug, Clone)]
pub struct HuskyState {
    cfg: HuskyConfig,
    odom: Option<(f64, OdomState)>,
    fix: Option<(f64, EnuFix)>,
    heading: Option<(f64, f64)>,
    joints: Option<(f64, ArmFeedback)>,
    last_scan_s: Option<f64>,
    last_detector_s: Option<f64>,
    estop: bool,
    cog: CourseOverGround,
    odom_heading_offset_rad: f64,
    laser: Vec<LaserScan>,
    detector: Vec<DetectorReading>,
    last_pose: PoseFix,
}

impl HuskyState {
    pub fn new(cfg: HuskyConfig) -> Self {
        Self {
            odom_heading_offset_rad: cfg.gnss.odom_heading_offset_rad,
            cfg,
            odom: None,
            fix: None,
            heading: None,
            joints: None,
            last_scan_s: None,
            last_detector_s: None,
            estop: false,
            cog: CourseOverGround::new(),
            laser: Vec::new(),
            detector: Vec::new(),
            last_pose: PoseFix::default(),
        }
    }

    pub fn on_odom(&mut self, t_s: f64, odom: &Odometry) {
        let state = OdomState {
            yaw_rad: odom.yaw_rad(),
            forward_mps: odom.forward_speed_mps(),
        };
        if state.yaw_rad.is_finite() && state.forward_mps.is_finite() {
            self.odom = Some((t_s, state));
        }
    }

    pub fn on_fix(&mut self, t_s: f64, fix: &NavSatFix) {
        let enu = gnss::to_enu(fix, &self.cfg.field.origin, &self.cfg.gnss);
        if self.cfg.gnss.heading_source == HeadingSource::CourseOverGround
            && let Some((_, odom)) = self.odom
            && let Some(course) = self.cog.update(&enu, odom.forward_mps, &self.cfg.gnss)
        {
            self.odom_heading_offset_rad = course - odom.yaw_rad;
        }
        self.fix = Some((t_s, enu));
    }

    pub fn on_heading(&mut self, t_s: f64, imu: &Imu) {
        if let Some(yaw) = gnss::heading_from_imu(imu) {
            self.heading = Some((t_s, yaw));
        }
    }

    /// Takes the arm joints out of `js`; a message without them is refused.
    pub fn on_joints(&mut self, t_s: f64, js: &JointState) -> Result<(), ArmError> {
        let fb = ArmFeedback::from_joint_state(js, &self.cfg.joints)?;
        self.joints = Some((t_s, fb));
        Ok(())
    }

    pub fn on_estop(&mut self, engaged: bool) {
        self.estop = engaged;
    }

    /// Queues a scan for the agent; dropped (returns false) before the first
    /// joint state, since its tilt is unknown.
    pub fn on_scan(&mut self, t_s: f64, scan: &RosLaserScan) -> bool {
        let Some((_, joints)) = self.joints else {
            return false;
        };
        let (lo, hi) = (scan.range_min, scan.range_max);
        let ranges_m = scan
            .ranges
            .iter()
            .map(|&r| {
                if r.is_finite() && r >= lo && r <= hi && r > 0.0 {
                    r
                } else {
                    f32::NAN
                }
            })
            .collect();
        self.laser.push(LaserScan {
            t_s,
            tilt_rad: joints.tilt_rad,
            angle_min_rad: f64::from(scan.angle_min) + std::f64::consts::FRAC_PI_2,
            angle_increment_rad: f64::from(scan.angle_increment),
            ranges_m,
        });
        self.last_scan_s = Some(t_s);
        true
    }

    pub fn on_vmp3(&mut self, sample: &Vmp3Sample) {
        self.detector.push(DetectorReading {
            t_s: sample.stamp_s,
            coil: sample.coil_index(),
            counts: sample.channels,
        });
        self.last_detector_s = Some(
            self.last_detector_s
                .map_or(sample.stamp_s, |t| t.max(sample.stamp_s)),
        );
    }

    fn heading_rad(&self) -> Option<f64> {
        match self.cfg.gnss.heading_source {
            HeadingSource::DualAntenna => self.heading.map(|(_, h)| h),
            HeadingSource::CourseOverGround => self
                .odom
                .map(|(_, o)| wrap_pi(o.yaw_rad + self.odom_heading_offset_rad)),
        }
    }

    /// The body pose from the last fix and heading, if both exist.
    fn pose(&self) -> Option<PoseFix> {
        let (t_s, fix) = self.fix?;
        let yaw_rad = self.heading_rad()?;
        let [ax, ay] = self.cfg.frames.gnss_antenna_xy_m;
        let (s, c) = yaw_rad.sin_cos();
        Some(PoseFix {
            t_s,
            pose: Pose2 {
                x_m: fix.east_m - (c * ax - s * ay),
                y_m: fix.north_m - (s * ax + c * ay),
                yaw_rad,
            },
            rtk_fixed: fix.is_usable(&self.cfg.gnss),
        })
    }

    /// Why the robot must stop now; empty when it may run.
    pub fn stop_reasons(&self, now_s: f64) -> Vec<String> {
        let w = &self.cfg.watchdog;
        let mut out = Vec::new();
        if self.estop {
            out.push("emergency stop engaged".to_string());
        }
        let stale = |last: Option<f64>, limit_ms: u64| {
            last.is_none_or(|t| (now_s - t) * 1000.0 > limit_ms as f64)
        };
        let mut watched = vec![
            (Sensor::Odometry, self.odom.map(|o| o.0), w.odom_stale_ms),
            (Sensor::GnssFix, self.fix.map(|f| f.0), w.gps_stale_ms),
        ];
        if self.cfg.gnss.heading_source == HeadingSource::DualAntenna {
            watched.push((Sensor::Heading, self.heading.map(|h| h.0), w.gps_stale_ms));
        }
        watched.extend([
            (Sensor::LaserScan, self.last_scan_s, w.sensor_stale_ms),
            (
                Sensor::JointStates,
                self.joints.map(|j| j.0),
                w.sensor_stale_ms,
            ),
            (Sensor::Detector, self.last_detector_s, w.vmp3_stale_ms),
        ]);
        for (sensor, last, limit_ms) in watched {
            if stale(last, limit_ms) {
                out.push(format!(
                    "stale sensor: {} (none for {limit_ms} ms)",
                    sensor.as_str()
                ));
            }
        }
        if let Some((_, fix)) = self.fix
            && !fix.is_usable(&self.cfg.gnss)
        {
            out.push(format!(
                "gnss fix {:?} below {:?}: rtk fix lost",
                fix.quality, self.cfg.gnss.min_quality
            ));
        }
        out
    }

    /// Everything since the last frame, and the watchdog's verdict.
    pub fn frame(&mut self, now_s: f64) -> SensorFrame {
        if let Some(p) = self.pose() {
            self.last_pose = p;
        }
        let reasons = self.stop_reasons(now_s);
        let joints = self
            .joints
            .map(|(_, j)| JointReadings {
                sweep_rad: j.sweep_rad,
                lift_rad: j.lift_rad,
                tilt_rad: j.tilt_rad,
            })
            .unwrap_or_default();
        SensorFrame {
            t_s: now_s,
            laser: std::mem::take(&mut self.laser),
            detector: std::mem::take(&mut self.detector),
            pose: self.last_pose,
            joints,
            speed_mps: self.odom.map_or(0.0, |(_, o)| o.forward_mps),
            stop_reason: (!reasons.is_empty()).then(|| reasons.join("; ")),
        }
    }
}

/// Wraps an angle into (-pi, pi].
fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use demine_hw::cdr::msgs::{NavSatStatus, Quaternion};

    use super::*;

    fn odom(yaw: f64, v: f64) -> Odometry {
        let mut o = Odometry::default();
        o.pose.pose.orientation = Quaternion::from_yaw_rad(yaw);
        o.twist.twist.linear.x = v;
        o
    }

    fn fix_at(cfg: &HuskyConfig, x: f64, y: f64, status: i8) -> NavSatFix {
        let (lat, lon) = cfg.field.origin.to_wgs84(x, y);
        NavSatFix {
            status: NavSatStatus {
                status,
                service: NavSatStatus::SERVICE_GPS,
            },
            latitude: lat,
            longitude: lon,
            position_covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4],
            position_covariance_type: NavSatFix::COVARIANCE_TYPE_DIAGONAL_KNOWN,
            ..NavSatFix::default()
        }
    }

    fn joints(tilt: f64) -> JointState {
        JointState {
            name: vec![
                "sweep_joint".into(),
                "lift_joint".into(),
                "tilt_joint".into(),
            ],
            position: vec![0.1, -0.2, tilt],
            ..JointState::default()
        }
    }

    fn sample(t: f64) -> Vmp3Sample {
        Vmp3Sample {
            stamp_s: t,
            coil: 2,
            channels: [1, 2, 3],
        }
    }

    /// Feeds every sensor once at `t` (heading 0, at (x, 0)).
    fn feed_all(s: &mut HuskyState, cfg: &HuskyConfig, t: f64, x: f64) {
        s.on_odom(t, &odom(0.0, 0.0));
        s.on_fix(t, &fix_at(cfg, x, 0.0, NavSatStatus::STATUS_GBAS_FIX));
        s.on_joints(t, &joints(-0.6)).expect("arm joints");
        s.on_scan(
            t,
            &RosLaserScan {
                angle_min: -1.0,
                angle_increment: 0.5,
                range_min: 0.1,
                range_max: 5.0,
                ranges: vec![1.0, 0.05, 6.0, f32::INFINITY, 2.0],
                ..RosLaserScan::default()
            },
        );
        s.on_vmp3(&sample(t));
    }

    #[test]
    fn a_fresh_robot_gives_pose_scan_and_samples_without_a_stop() {
        let cfg = HuskyConfig::default();
        let mut s = HuskyState::new(cfg.clone());
        feed_all(&mut s, &cfg, 1.0, 2.0);
        let f = s.frame(1.1);
        assert_eq!(f.stop_reason, None);
        assert!((f.pose.pose.x_m - 2.0).abs() < 1e-6, "{:?}", f.pose);
        assert!(f.pose.rtk_fixed);
        assert_eq!(f.joints.tilt_rad, -0.6);
        assert_eq!(f.laser.len(), 1);
        let scan = &f.laser[0];
        assert!((scan.angle_min_rad - (std::f64::consts::FRAC_PI_2 - 1.0)).abs() < 1e-6);
        assert_eq!(scan.tilt_rad, -0.6);
        let kept: Vec<bool> = scan.ranges_m.iter().map(|r| r.is_finite()).collect();
        assert_eq!(kept, [true, false, false, false, true]);
        assert_eq!(
            f.detector,
            vec![DetectorReading {
                t_s: 1.0,
                coil: 1,
                counts: [1, 2, 3]
            }]
        );
        // Drained: the next frame has nothing new.
        let g = s.frame(1.2);
        assert!(g.laser.is_empty() && g.detector.is_empty());
    }

    #[test]
    fn the_watchdog_names_each_stale_sensor_and_the_estop() {
        fn check(s: &HuskyState, now: f64, expected: &[&str]) {
            let got = s.stop_reasons(now);
            assert_eq!(got.len(), expected.len(), "{got:?}");
            for (g, e) in got.iter().zip(expected) {
                assert!(g.contains(e), "{g:?} lacks {e:?}");
            }
        }
        let cfg = HuskyConfig::default();
        let mut s = HuskyState::new(cfg.clone());
        check(
            &s,
            0.0,
            &[
                "odometry",
                "gnss fix",
                "laser scan",
                "joint states",
                "vmp3 detector",
            ],
        );
        feed_all(&mut s, &cfg, 10.0, 0.0);
        check(&s, 10.4, &[]);
        // 0.5 s limits for scan, joints, detector and odometry; 1.5 s for GNSS.
        check(
            &s,
            10.6,
            &["odometry", "laser scan", "joint states", "vmp3 detector"],
        );
        check(
            &s,
            12.0,
            &[
                "odometry",
                "gnss fix",
                "laser scan",
                "joint states",
                "vmp3 detector",
            ],
        );
        feed_all(&mut s, &cfg, 20.0, 0.0);
        s.on_estop(true);
        check(&s, 20.1, &["emergency stop"]);
        s.on_estop(false);
        s.on_fix(20.2, &fix_at(&cfg, 0.0, 0.0, NavSatStatus::STATUS_FIX));
        check(&s, 20.3, &["rtk fix lost"]);
        assert!(!s.frame(20.3).pose.rtk_fixed);
        s.on_fix(20.4, &fix_at(&cfg, 0.0, 0.0, NavSatStatus::STATUS_GBAS_FIX));
        check(&s, 20.45, &[]);
    }

    #[test]
    fn scans_wait_for_the_tilt_and_joints_need_the_arm() {
        let mut s = HuskyState::new(HuskyConfig::default());
        assert!(!s.on_scan(0.0, &RosLaserScan::default()));
        let wrong = JointState {
            name: vec!["wheel".into()],
            position: vec![1.0],
            ..JointState::default()
        };
        assert!(s.on_joints(0.0, &wrong).is_err());
        assert!(s.on_joints(0.0, &joints(-0.5)).is_ok());
        assert!(s.on_scan(0.0, &RosLaserScan::default()));
    }

    #[test]
    fn heading_follows_its_source_and_the_antenna_offset_is_removed() {
        // Dual antenna: the Imu's yaw; antenna 0.5 m ahead of the body origin.
        let mut cfg = HuskyConfig::default();
        cfg.gnss.heading_source = HeadingSource::DualAntenna;
        cfg.topics.heading = "sensors/gps_0/heading".into();
        cfg.frames.gnss_antenna_xy_m = [0.5, 0.0];
        let mut s = HuskyState::new(cfg.clone());
        s.on_odom(0.0, &odom(0.3, 0.0));
        s.on_fix(0.0, &fix_at(&cfg, 3.0, 1.0, NavSatStatus::STATUS_GBAS_FIX));
        assert!(s.pose().is_none(), "no heading yet");
        s.on_heading(
            0.0,
            &Imu {
                orientation: Quaternion::from_yaw_rad(std::f64::consts::FRAC_PI_2),
                ..Imu::default()
            },
        );
        let p = s.pose().expect("pose").pose;
        assert!((p.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!(
            (p.x_m - 3.0).abs() < 1e-6 && (p.y_m - 0.5).abs() < 1e-6,
            "{p:?}"
        );

        // Course over ground: odometry yaw plus the configured offset, then the
        // offset learnt from driving north while odometry says yaw 0.
        let mut cfg = HuskyConfig::default();
        cfg.gnss.odom_heading_offset_rad = 0.25;
        let mut s = HuskyState::new(cfg.clone());
        s.on_odom(0.0, &odom(0.0, 0.5));
        s.on_fix(0.0, &fix_at(&cfg, 0.0, 0.0, NavSatStatus::STATUS_GBAS_FIX));
        assert!((s.pose().expect("pose").pose.yaw_rad - 0.25).abs() < 1e-9);
        s.on_fix(1.0, &fix_at(&cfg, 0.0, 0.5, NavSatStatus::STATUS_GBAS_FIX));
        let yaw = s.pose().expect("pose").pose.yaw_rad;
        assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-6, "{yaw}");
    }
}
