//! Golden-vector and property tests for the message codecs: the vectors come
//! from an independent serializer (`hw/tools/make_cdr_vectors.py`), and the
//! values below must match the ones in that script.

use proptest::prelude::*;

use super::*;
use crate::cdr::DecodeError;

fn unhex(text: &str) -> Vec<u8> {
    let digits = text.trim();
    assert!(digits.len() % 2 == 0, "odd hex length");
    (0..digits.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&digits[i..i + 2], 16).expect("hex digit"))
        .collect()
}

/// Decodes the vector and compares fields, then encodes the values and compares bytes.
fn check<T: CdrMessage + PartialEq + std::fmt::Debug>(vector: &str, expected: T) {
    let bytes = unhex(vector);
    let decoded = T::from_cdr(&bytes).expect("golden vector decodes");
    assert_eq!(decoded, expected, "decoded {}", T::ROS_TYPE);
    assert_eq!(expected.to_cdr(), bytes, "encoded {}", T::ROS_TYPE);
}

const STAMP: Time = Time {
    sec: 1_700_000_123,
    nanosec: 456_789_012,
};

fn header(frame_id: &str) -> Header {
    Header {
        stamp: STAMP,
        frame_id: frame_id.to_owned(),
    }
}

fn twist() -> Twist {
    Twist {
        linear: Vector3 {
            x: 0.5,
            y: -0.25,
            z: 0.0,
        },
        angular: Vector3 {
            x: 0.0,
            y: 0.0,
            z: -0.75,
        },
    }
}

fn covariance_diag_last(last: f64) -> [f64; 9] {
    let mut c = [0.0; 9];
    c[8] = last;
    c
}

#[test]
fn time_header_twist_match_the_reference_serializer() {
    check(include_str!("../../../tests/vectors/time.hex"), STAMP);
    check(
        include_str!("../../../tests/vectors/header.hex"),
        Header {
            stamp: Time {
                sec: -3,
                nanosec: 999_999_999,
            },
            frame_id: "gps_0_link".into(),
        },
    );
    check(include_str!("../../../tests/vectors/twist.hex"), twist());
    check(
        include_str!("../../../tests/vectors/twist_stamped.hex"),
        TwistStamped {
            header: header("base_link"),
            twist: twist(),
        },
    );
    check(
        include_str!("../../../tests/vectors/bool.hex"),
        Bool { data: true },
    );
}

#[test]
fn odometry_matches_the_reference_serializer() {
    let mut pose_cov = [0.0; 36];
    let mut twist_cov = [0.0; 36];
    for i in 0..36 {
        pose_cov[i] = i as f64 * 0.5;
        twist_cov[i] = -(i as f64);
    }
    check(
        include_str!("../../../tests/vectors/odometry.hex"),
        Odometry {
            header: header("odom"),
            child_frame_id: "base_link".into(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point {
                        x: 12.5,
                        y: -3.25,
                        z: 0.125,
                    },
                    orientation: Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: 0.6,
                        w: 0.8,
                    },
                },
                covariance: pose_cov,
            },
            twist: TwistWithCovariance {
                twist: Twist::planar(0.4, 0.1),
                covariance: twist_cov,
            },
        },
    );
}

#[test]
fn nav_sat_fix_and_imu_match_the_reference_serializer() {
    check(
        include_str!("../../../tests/vectors/nav_sat_fix.hex"),
        NavSatFix {
            header: header("gps_0_link"),
            status: NavSatStatus {
                status: NavSatStatus::STATUS_GBAS_FIX,
                service: NavSatStatus::SERVICE_GPS | NavSatStatus::SERVICE_GALILEO,
            },
            latitude: 40.1861234,
            longitude: -8.4156789,
            altitude: 97.25,
            position_covariance: [0.0004, 0.0, 0.0, 0.0, 0.0004, 0.0, 0.0, 0.0, 0.0016],
            position_covariance_type: NavSatFix::COVARIANCE_TYPE_DIAGONAL_KNOWN,
        },
    );
    let mut unknown = [0.0; 9];
    unknown[0] = -1.0;
    check(
        include_str!("../../../tests/vectors/imu.hex"),
        Imu {
            header: header("gps_heading"),
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.28,
                w: 0.96,
            },
            orientation_covariance: covariance_diag_last(0.0025),
            angular_velocity: Vector3::default(),
            angular_velocity_covariance: unknown,
            linear_acceleration: Vector3::default(),
            linear_acceleration_covariance: unknown,
        },
    );
}

#[test]
fn scan_arrays_and_joints_match_the_reference_serializer() {
    check(
        include_str!("../../../tests/vectors/laser_scan.hex"),
        LaserScan {
            header: header("lidar2d_0_laser"),
            angle_min: -2.0,
            angle_max: 2.0,
            angle_increment: 0.5,
            time_increment: 1.0 / 8192.0,
            scan_time: 0.0625,
            range_min: 0.125,
            range_max: 30.0,
            ranges: vec![1.5, 2.25, f32::INFINITY, 0.75, 3.0, 10.5, 4.0, 0.25, 1.0],
            intensities: vec![100.0, 50.5, 0.0],
        },
    );
    check(
        include_str!("../../../tests/vectors/float64_multi_array.hex"),
        Float64MultiArray {
            layout: MultiArrayLayout {
                dim: vec![MultiArrayDimension {
                    label: "joints".into(),
                    size: 1,
                    stride: 1,
                }],
                data_offset: 0,
            },
            data: vec![0.35],
        },
    );
    check(
        include_str!("../../../tests/vectors/joint_state.hex"),
        JointState {
            header: header(""),
            name: vec![
                "sweep_joint".into(),
                "lift_joint".into(),
                "tilt_joint".into(),
            ],
            position: vec![0.6, -0.125, 0.3],
            velocity: vec![0.5, 0.0, -0.01],
            effort: vec![],
        },
    );
}

#[test]
fn every_truncation_of_a_vector_is_a_typed_error() {
    fn check_prefixes<T: CdrMessage + std::fmt::Debug>(vector: &str) {
        let bytes = unhex(vector);
        for len in 0..bytes.len() {
            let result = T::from_cdr(&bytes[..len]);
            assert!(
                matches!(result, Err(DecodeError { ros_type, .. }) if ros_type == T::ROS_TYPE),
                "{} cut at {len}: {result:?}",
                T::ROS_TYPE
            );
        }
    }
    check_prefixes::<Odometry>(include_str!("../../../tests/vectors/odometry.hex"));
    check_prefixes::<NavSatFix>(include_str!("../../../tests/vectors/nav_sat_fix.hex"));
    check_prefixes::<LaserScan>(include_str!("../../../tests/vectors/laser_scan.hex"));
    check_prefixes::<JointState>(include_str!("../../../tests/vectors/joint_state.hex"));
    check_prefixes::<Float64MultiArray>(include_str!(
        "../../../tests/vectors/float64_multi_array.hex"
    ));
    check_prefixes::<TwistStamped>(include_str!("../../../tests/vectors/twist_stamped.hex"));
    check_prefixes::<Bool>(include_str!("../../../tests/vectors/bool.hex"));
}

#[test]
fn trailing_padding_is_tolerated_but_garbage_is_not() {
    let mut bytes = Bool { data: false }.to_cdr();
    bytes.extend_from_slice(&[0, 0, 0]);
    assert_eq!(Bool::from_cdr(&bytes), Ok(Bool { data: false }));
    bytes.push(0);
    assert!(Bool::from_cdr(&bytes).is_err());
}

#[test]
fn time_converts_to_and_from_seconds() {
    fn check_secs(secs: f64, expected: Time) {
        assert_eq!(Time::from_secs_f64(secs), expected, "{secs}");
    }
    check_secs(0.0, Time { sec: 0, nanosec: 0 });
    check_secs(
        1.5,
        Time {
            sec: 1,
            nanosec: 500_000_000,
        },
    );
    check_secs(
        -0.25,
        Time {
            sec: -1,
            nanosec: 750_000_000,
        },
    );
    check_secs(f64::NAN, Time::default());
    check_secs(
        1e12,
        Time {
            sec: i32::MAX,
            nanosec: 0,
        },
    );
    assert!((STAMP.as_secs_f64() - 1_700_000_123.456_789).abs() < 1e-6);
}

#[test]
fn quaternion_yaw_round_trips() {
    for yaw in [-3.0, -1.0, 0.0, 0.5, 3.0] {
        assert!(
            (Quaternion::from_yaw_rad(yaw).yaw_rad() - yaw).abs() < 1e-12,
            "{yaw}"
        );
    }
}

fn finite() -> impl Strategy<Value = f64> {
    -1e9f64..1e9
}

fn text() -> impl Strategy<Value = String> {
    "[a-z_0-9/]{0,12}"
}

fn header_strategy() -> impl Strategy<Value = Header> {
    (any::<i32>(), any::<u32>(), text()).prop_map(|(sec, nanosec, frame_id)| Header {
        stamp: Time { sec, nanosec },
        frame_id,
    })
}

fn round_trip<T: CdrMessage + PartialEq + std::fmt::Debug>(msg: &T) {
    let bytes = msg.to_cdr();
    let back = T::from_cdr(&bytes).expect("own encoding decodes");
    assert_eq!(&back, msg);
    assert_eq!(back.to_cdr(), bytes);
}

proptest! {
    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256), valid_header in any::<bool>()) {
        let mut bytes = bytes;
        if valid_header && bytes.len() >= 4 {
            bytes[..4].copy_from_slice(&crate::cdr::HEADER_LE);
        }
        let _ = Time::from_cdr(&bytes);
        let _ = Header::from_cdr(&bytes);
        let _ = Twist::from_cdr(&bytes);
        let _ = TwistStamped::from_cdr(&bytes);
        let _ = Odometry::from_cdr(&bytes);
        let _ = NavSatFix::from_cdr(&bytes);
        let _ = LaserScan::from_cdr(&bytes);
        let _ = Float64MultiArray::from_cdr(&bytes);
        let _ = JointState::from_cdr(&bytes);
        let _ = Imu::from_cdr(&bytes);
        let _ = Bool::from_cdr(&bytes);
    }

    #[test]
    fn nav_sat_fix_round_trips(
        header in header_strategy(),
        status in any::<i8>(),
        service in any::<u16>(),
        lat in finite(),
        lon in finite(),
        alt in finite(),
        cov in proptest::array::uniform9(finite()),
        cov_type in any::<u8>(),
    ) {
        round_trip(&NavSatFix {
            header,
            status: NavSatStatus { status, service },
            latitude: lat,
            longitude: lon,
            altitude: alt,
            position_covariance: cov,
            position_covariance_type: cov_type,
        });
    }

    #[test]
    fn laser_scan_round_trips(
        header in header_strategy(),
        angles in proptest::array::uniform7(-1e6f32..1e6),
        ranges in proptest::collection::vec(0.0f32..100.0, 0..40),
        intensities in proptest::collection::vec(0.0f32..100.0, 0..40),
    ) {
        let [angle_min, angle_max, angle_increment, time_increment, scan_time, range_min, range_max] = angles;
        round_trip(&LaserScan {
            header, angle_min, angle_max, angle_increment, time_increment, scan_time, range_min, range_max, ranges, intensities,
        });
    }

    #[test]
    fn joint_state_and_arrays_round_trip(
        header in header_strategy(),
        name in proptest::collection::vec(text(), 0..5),
        position in proptest::collection::vec(finite(), 0..5),
        velocity in proptest::collection::vec(finite(), 0..5),
        labels in proptest::collection::vec((text(), any::<u32>(), any::<u32>()), 0..3),
        data_offset in any::<u32>(),
    ) {
        round_trip(&JointState { header, name, position: position.clone(), velocity, effort: vec![] });
        let dim = labels.into_iter().map(|(label, size, stride)| MultiArrayDimension { label, size, stride }).collect();
        round_trip(&Float64MultiArray { layout: MultiArrayLayout { dim, data_offset }, data: position });
    }

    #[test]
    fn odometry_and_twist_round_trip(
        header in header_strategy(),
        child in text(),
        values in proptest::collection::vec(finite(), 13),
        cov in proptest::collection::vec(finite(), 36),
        data in any::<bool>(),
    ) {
        let mut covariance = [0.0; 36];
        covariance.copy_from_slice(&cov);
        let twist = Twist {
            linear: Vector3 { x: values[7], y: values[8], z: values[9] },
            angular: Vector3 { x: values[10], y: values[11], z: values[12] },
        };
        round_trip(&Odometry {
            header: header.clone(),
            child_frame_id: child,
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point { x: values[0], y: values[1], z: values[2] },
                    orientation: Quaternion { x: values[3], y: values[4], z: values[5], w: values[6] },
                },
                covariance,
            },
            twist: TwistWithCovariance { twist, covariance },
        });
        round_trip(&TwistStamped { header, twist });
        round_trip(&Bool { data });
    }
}
