//! GNSS on the Husky: `NavSatFix` messages to positions in the field's local ENU
//! frame with a fix-quality verdict, and the robot's heading.
//!
//! # Fix quality
//!
//! `NavSatStatus.status` is -1 no fix, 0 unaugmented fix, 1 SBAS, 2 GBAS. ROS
//! GNSS drivers report RTK solutions as GBAS, so demine treats status 2 as
//! RTK-grade ([`FixQuality::Rtk`]). Status alone does not separate RTK fixed
//! from RTK float, so a fix whose horizontal standard deviation (from
//! `position_covariance`, when its type is not UNKNOWN) exceeds
//! [`GnssConfig::max_horizontal_std_m`] is downgraded to [`FixQuality::Poor`]
//! whatever its status. Unknown status values and non-finite coordinates are
//! [`FixQuality::NoFix`].
//!
//! # Heading
//!
//! Two sources, chosen by [`HeadingSource`]:
//! - **Dual antenna**: the receiver publishes the baseline's orientation as a
//!   `sensor_msgs/Imu` (yaw of its quaternion, ENU: 0 east, counter-clockwise
//!   positive, like the field frame). [`heading_from_imu`] reads it.
//! - **Course over ground**: [`CourseOverGround`] takes the direction between
//!   successive good fixes once the robot has moved at least
//!   `min_baseline_m` while driving faster than `min_speed_mps` (speed from
//!   odometry, signed: when reversing, the course is turned by pi). It gives no
//!   heading while the robot stands or turns on the spot, and the heading it
//!   gives lags a turn by the baseline; use it only for straight search legs.

use demine_common::geo::GeoOrigin;
use serde::{Deserialize, Serialize};

use crate::cdr::msgs::{Imu, NavSatFix, NavSatStatus};

/// How good a GNSS fix is, worst first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FixQuality {
    /// No fix, an unknown status, or unusable coordinates.
    NoFix,
    /// A fix whose reported covariance exceeds the configured threshold.
    Poor,
    /// Status 0: unaugmented single-point fix (metres).
    Fix,
    /// Status 1: satellite-based augmentation (about a metre).
    Sbas,
    /// Status 2: ground-based augmentation, taken as RTK-grade (centimetres).
    Rtk,
}

/// Where the heading comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadingSource {
    /// A dual-antenna receiver's `sensor_msgs/Imu` on the `heading` topic.
    DualAntenna,
    /// Direction of travel between successive fixes while moving.
    CourseOverGround,
}

/// GNSS settings (the `[gnss]` table of the Husky config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GnssConfig {
    /// Worst quality the robot may map or navigate with.
    pub min_quality: FixQuality,
    /// Largest horizontal standard deviation (m) before a fix counts as Poor.
    pub max_horizontal_std_m: f64,
    pub heading_source: HeadingSource,
    /// Course over ground: distance to travel between heading updates (m).
    pub min_baseline_m: f64,
    /// Course over ground: slowest odometry speed that counts as moving (m/s).
    pub min_speed_mps: f64,
    /// Course over ground: the ENU heading of the odometry frame's x axis,
    /// used until the first course-over-ground heading replaces it (rad).
    pub odom_heading_offset_rad: f64,
}

impl Default for GnssConfig {
    fn default() -> Self {
        Self {
            min_quality: FixQuality::Rtk,
            max_horizontal_std_m: 0.05,
            heading_source: HeadingSource::CourseOverGround,
            min_baseline_m: 0.30,
            min_speed_mps: 0.05,
            odom_heading_offset_rad: 0.0,
        }
    }
}

/// A fix in the field frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnuFix {
    pub east_m: f64,
    pub north_m: f64,
    /// Altitude above the origin's altitude (m).
    pub up_m: f64,
    pub quality: FixQuality,
    /// Horizontal standard deviation from the covariance, when reported (m).
    pub horizontal_std_m: Option<f64>,
}

impl EnuFix {
    /// Whether this fix is good enough under `config.min_quality`.
    pub fn is_usable(&self, config: &GnssConfig) -> bool {
        self.quality >= config.min_quality && self.quality > FixQuality::Poor
    }
}

/// Horizontal standard deviation: the square root of the larger of the east
/// and north variances, `None` when the covariance type is UNKNOWN or invalid.
pub fn horizontal_std_m(fix: &NavSatFix) -> Option<f64> {
    if fix.position_covariance_type == NavSatFix::COVARIANCE_TYPE_UNKNOWN {
        return None;
    }
    let var = fix.position_covariance[0].max(fix.position_covariance[4]);
    (var.is_finite() && var >= 0.0).then(|| var.sqrt())
}

/// The quality verdict for `fix` (see the module docs).
pub fn fix_quality(fix: &NavSatFix, config: &GnssConfig) -> FixQuality {
    if !(fix.latitude.is_finite() && fix.longitude.is_finite())
        || fix.latitude.abs() > 90.0
        || fix.longitude.abs() > 180.0
    {
        return FixQuality::NoFix;
    }
    let by_status = match fix.status.status {
        NavSatStatus::STATUS_FIX => FixQuality::Fix,
        NavSatStatus::STATUS_SBAS_FIX => FixQuality::Sbas,
        NavSatStatus::STATUS_GBAS_FIX => FixQuality::Rtk,
        _ => return FixQuality::NoFix,
    };
    match horizontal_std_m(fix) {
        Some(std) if std > config.max_horizontal_std_m => FixQuality::Poor,
        _ => by_status,
    }
}

/// `fix` in the field frame of `origin`, with its quality.
pub fn to_enu(fix: &NavSatFix, origin: &GeoOrigin, config: &GnssConfig) -> EnuFix {
    let (east_m, north_m) = origin.to_enu(fix.latitude, fix.longitude);
    EnuFix {
        east_m,
        north_m,
        up_m: fix.altitude - origin.alt_m,
        quality: fix_quality(fix, config),
        horizontal_std_m: horizontal_std_m(fix),
    }
}

/// ENU heading (rad, 0 east, counter-clockwise positive) from a dual-antenna
/// receiver's `Imu`; `None` if the orientation is unset (all zero, or the
/// covariance's first element is -1, ROS's "not provided") or not finite.
pub fn heading_from_imu(imu: &Imu) -> Option<f64> {
    let q = imu.orientation;
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if imu.orientation_covariance[0] == -1.0 || !norm.is_finite() || norm < 1e-9 {
        return None;
    }
    let yaw = q.yaw_rad();
    yaw.is_finite().then_some(yaw)
}

/// Heading from successive positions while moving (see the module docs).
#[derive(Debug, Clone, Default)]
pub struct CourseOverGround {
    anchor: Option<(f64, f64)>,
    heading_rad: Option<f64>,
}

impl CourseOverGround {
    pub fn new() -> Self {
        Self::default()
    }

    /// The last heading computed, if any (ENU, rad in (-pi, pi]).
    pub fn heading_rad(&self) -> Option<f64> {
        self.heading_rad
    }

    /// Feeds one fix and the odometry's signed forward speed; returns the new
    /// heading when this fix produced one.
    pub fn update(
        &mut self,
        fix: &EnuFix,
        forward_speed_mps: f64,
        config: &GnssConfig,
    ) -> Option<f64> {
        if !fix.is_usable(config) {
            return None;
        }
        let here = (fix.east_m, fix.north_m);
        if forward_speed_mps.abs() < config.min_speed_mps || !forward_speed_mps.is_finite() {
            // Standing or turning in place: restart the baseline from here.
            self.anchor = Some(here);
            return None;
        }
        let Some((e0, n0)) = self.anchor else {
            self.anchor = Some(here);
            return None;
        };
        let (de, dn) = (here.0 - e0, here.1 - n0);
        if de.hypot(dn) < config.min_baseline_m {
            return None;
        }
        let mut heading = dn.atan2(de);
        if forward_speed_mps < 0.0 {
            heading = wrap_pi(heading + std::f64::consts::PI);
        }
        self.anchor = Some(here);
        self.heading_rad = Some(heading);
        Some(heading)
    }
}

/// Wraps an angle into (-pi, pi].
fn wrap_pi(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let w = a - two_pi * ((a + std::f64::consts::PI) / two_pi).floor();
    if w <= -std::f64::consts::PI {
        w + two_pi
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::{FRAC_PI_2, PI};

    use super::*;
    use crate::cdr::msgs::Quaternion;

    fn nav(status: i8, lat: f64, lon: f64, cov_type: u8, var: f64) -> NavSatFix {
        NavSatFix {
            status: NavSatStatus {
                status,
                service: NavSatStatus::SERVICE_GPS,
            },
            latitude: lat,
            longitude: lon,
            altitude: 100.0,
            position_covariance: [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, 4.0 * var],
            position_covariance_type: cov_type,
            ..NavSatFix::default()
        }
    }

    #[test]
    fn quality_follows_status_and_covariance() {
        fn check(fix: NavSatFix, expected: FixQuality) {
            assert_eq!(
                fix_quality(&fix, &GnssConfig::default()),
                expected,
                "{fix:?}"
            );
        }
        let known = NavSatFix::COVARIANCE_TYPE_DIAGONAL_KNOWN;
        let unknown = NavSatFix::COVARIANCE_TYPE_UNKNOWN;
        check(nav(-1, 40.0, -8.0, known, 1e-4), FixQuality::NoFix);
        check(nav(0, 40.0, -8.0, known, 1e-4), FixQuality::Fix);
        check(nav(1, 40.0, -8.0, known, 1e-4), FixQuality::Sbas);
        check(nav(2, 40.0, -8.0, known, 1e-4), FixQuality::Rtk);
        // RTK float: status 2 but 0.3 m std.
        check(nav(2, 40.0, -8.0, known, 0.09), FixQuality::Poor);
        check(nav(2, 40.0, -8.0, unknown, 0.09), FixQuality::Rtk);
        check(nav(3, 40.0, -8.0, known, 1e-4), FixQuality::NoFix);
        check(nav(-2, 40.0, -8.0, known, 1e-4), FixQuality::NoFix);
        check(nav(2, f64::NAN, -8.0, known, 1e-4), FixQuality::NoFix);
        check(nav(2, 91.0, -8.0, known, 1e-4), FixQuality::NoFix);
        check(nav(2, 40.0, -8.0, known, f64::NAN), FixQuality::Rtk);
    }

    #[test]
    fn enu_uses_the_field_origin_and_usability_threshold() {
        let origin = GeoOrigin {
            lat_deg: 40.0,
            lon_deg: -8.0,
            alt_m: 90.0,
        };
        let (lat, lon) = origin.to_wgs84(12.0, -5.0);
        let fix = to_enu(&nav(2, lat, lon, 2, 1e-4), &origin, &GnssConfig::default());
        assert!(
            (fix.east_m - 12.0).abs() < 1e-6 && (fix.north_m + 5.0).abs() < 1e-6,
            "{fix:?}"
        );
        assert!((fix.up_m - 10.0).abs() < 1e-9);
        assert_eq!(fix.horizontal_std_m, Some(0.01));
        fn check(quality: FixQuality, min_quality: FixQuality, expected: bool) {
            let fix = EnuFix {
                east_m: 0.0,
                north_m: 0.0,
                up_m: 0.0,
                quality,
                horizontal_std_m: None,
            };
            let cfg = GnssConfig {
                min_quality,
                ..GnssConfig::default()
            };
            assert_eq!(
                fix.is_usable(&cfg),
                expected,
                "{quality:?} >= {min_quality:?}"
            );
        }
        check(FixQuality::Rtk, FixQuality::Rtk, true);
        check(FixQuality::Sbas, FixQuality::Rtk, false);
        check(FixQuality::Sbas, FixQuality::Fix, true);
        check(FixQuality::Poor, FixQuality::NoFix, false);
        check(FixQuality::NoFix, FixQuality::NoFix, false);
    }

    #[test]
    fn dual_antenna_heading_is_the_imu_yaw() {
        fn check(orientation: Quaternion, cov0: f64, expected: Option<f64>) {
            let mut imu = Imu {
                orientation,
                ..Imu::default()
            };
            imu.orientation_covariance[0] = cov0;
            let got = heading_from_imu(&imu);
            match (got, expected) {
                (Some(g), Some(e)) => assert!((g - e).abs() < 1e-9, "{g} vs {e}"),
                _ => assert_eq!(got, expected),
            }
        }
        check(Quaternion::from_yaw_rad(FRAC_PI_2), 0.0, Some(FRAC_PI_2));
        check(Quaternion::from_yaw_rad(-2.5), 0.01, Some(-2.5));
        check(
            Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 0.0,
            },
            0.0,
            None,
        );
        check(Quaternion::from_yaw_rad(1.0), -1.0, None);
    }

    #[test]
    fn course_over_ground_needs_motion_and_a_baseline() {
        let cfg = GnssConfig::default();
        let at = |e: f64, n: f64| EnuFix {
            east_m: e,
            north_m: n,
            up_m: 0.0,
            quality: FixQuality::Rtk,
            horizontal_std_m: None,
        };
        // (east, north, speed, expected heading)
        let steps: &[(f64, f64, f64, Option<f64>)] = &[
            (0.0, 0.0, 0.5, None),
            (0.1, 0.1, 0.5, None),
            (0.0, 0.4, 0.5, Some(FRAC_PI_2)),
            (0.0, 0.4, 0.0, None),
            (0.5, 0.4, 0.0, None),
            (0.7, 0.4, 0.5, None),
            (1.2, 0.4, 0.5, Some(0.0)),
            (0.8, 0.4, -0.5, Some(0.0)),
            (0.4, 0.4, 0.5, Some(PI)),
        ];
        let mut cog = CourseOverGround::new();
        for (i, &(e, n, v, expected)) in steps.iter().enumerate() {
            let got = cog.update(&at(e, n), v, &cfg);
            match (got, expected) {
                (Some(g), Some(x)) => assert!((g - x).abs() < 1e-9, "step {i}: {g} vs {x}"),
                _ => assert_eq!(got, expected, "step {i}"),
            }
        }
        assert!(cog.heading_rad().is_some_and(|h| (h - PI).abs() < 1e-9));
        let poor = EnuFix {
            quality: FixQuality::Poor,
            ..at(5.0, 5.0)
        };
        assert_eq!(cog.update(&poor, 0.5, &cfg), None);
    }

    #[test]
    fn wrap_pi_stays_in_range() {
        for (a, expected) in [
            (0.0, 0.0),
            (PI, PI),
            (-PI, PI),
            (3.0 * PI, PI),
            (-FRAC_PI_2, -FRAC_PI_2),
            (2.5 * PI, FRAC_PI_2),
        ] {
            assert!((wrap_pi(a) - expected).abs() < 1e-9, "{a}");
        }
    }
}
