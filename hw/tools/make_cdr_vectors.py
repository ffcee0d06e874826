#!/usr/bin/env python3
"""Write golden CDR vectors for demine-hw from an independent serializer.

demine-hw encodes and decodes ROS 2 messages (XCDR1, little endian) by hand.
To check it against something we did not write, this script builds one
instance of each message type with the `rosbags` package (ROS 2 Humble type
store), serializes it with `Typestore.serialize_cdr` and writes the bytes as
one line of lowercase hex to `hw/tests/vectors/<name>.hex`.

The Rust tests in `hw/src/cdr/msgs/tests.rs` hold the same field values: they decode
each vector and compare fields, then encode the values and compare bytes.
Change a value here and you must change it there too.

Run through `make_cdr_vectors.sh`, which sets up a venv with rosbags.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_HUMBLE)
OUT = Path(__file__).resolve().parent.parent / 'tests' / 'vectors'


def t(name: str):
    """Return the message class for a ROS type name such as std_msgs/msg/Bool."""
    return TS.types[name]


Time = t('builtin_interfaces/msg/Time')
Header = t('std_msgs/msg/Header')
Vector3 = t('geometry_msgs/msg/Vector3')
Twist = t('geometry_msgs/msg/Twist')
TwistStamped = t('geometry_msgs/msg/TwistStamped')
Point = t('geometry_msgs/msg/Point')
Quaternion = t('geometry_msgs/msg/Quaternion')
Pose = t('geometry_msgs/msg/Pose')
PoseWithCovariance = t('geometry_msgs/msg/PoseWithCovariance')
TwistWithCovariance = t('geometry_msgs/msg/TwistWithCovariance')
Odometry = t('nav_msgs/msg/Odometry')
NavSatStatus = t('sensor_msgs/msg/NavSatStatus')
NavSatFix = t('sensor_msgs/msg/NavSatFix')
LaserScan = t('sensor_msgs/msg/LaserScan')
MultiArrayDimension = t('std_msgs/msg/MultiArrayDimension')
MultiArrayLayout = t('std_msgs/msg/MultiArrayLayout')
Float64MultiArray = t('std_msgs/msg/Float64MultiArray')
JointState = t('sensor_msgs/msg/JointState')
Bool = t('std_msgs/msg/Bool')
Imu = t('sensor_msgs/msg/Imu')


def f64(values: list[float]) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def f32(values: list[float]) -> np.ndarray:
    # Every value below is exactly representable as f32, so no rounding
    # question arises between numpy and Rust literals.
    return np.array(values, dtype=np.float32)


# Header frame ids of odd length force padding before the next 8-byte field.
STAMP = Time(sec=1_700_000_123, nanosec=456_789_012)

TWIST = Twist(
    linear=Vector3(x=0.5, y=-0.25, z=0.0),
    angular=Vector3(x=0.0, y=0.0, z=-0.75),
)

MESSAGES = {
    'time': (STAMP, 'builtin_interfaces/msg/Time'),
    'header': (
        Header(stamp=Time(sec=-3, nanosec=999_999_999), frame_id='gps_0_link'),
        'std_msgs/msg/Header',
    ),
    'twist': (TWIST, 'geometry_msgs/msg/Twist'),
    'twist_stamped': (
        TwistStamped(header=Header(stamp=STAMP, frame_id='base_link'), twist=TWIST),
        'geometry_msgs/msg/TwistStamped',
    ),
    'odometry': (
        Odometry(
            header=Header(stamp=STAMP, frame_id='odom'),
            child_frame_id='base_link',
            pose=PoseWithCovariance(
                pose=Pose(
                    position=Point(x=12.5, y=-3.25, z=0.125),
                    orientation=Quaternion(x=0.0, y=0.0, z=0.6, w=0.8),
                ),
                covariance=f64([float(i) * 0.5 for i in range(36)]),
            ),
            twist=TwistWithCovariance(
                twist=Twist(
                    linear=Vector3(x=0.4, y=0.0, z=0.0),
                    angular=Vector3(x=0.0, y=0.0, z=0.1),
                ),
                covariance=f64([-float(i) for i in range(36)]),
            ),
        ),
        'nav_msgs/msg/Odometry',
    ),
    'nav_sat_fix': (
        NavSatFix(
            header=Header(stamp=STAMP, frame_id='gps_0_link'),
            status=NavSatStatus(status=2, service=1 | 8),
            latitude=40.1861234,
            longitude=-8.4156789,
            altitude=97.25,
            position_covariance=f64([0.0004, 0.0, 0.0, 0.0, 0.0004, 0.0, 0.0, 0.0, 0.0016]),
            position_covariance_type=2,
        ),
        'sensor_msgs/msg/NavSatFix',
    ),
    'laser_scan': (
        LaserScan(
            header=Header(stamp=STAMP, frame_id='lidar2d_0_laser'),
            angle_min=-2.0,
            angle_max=2.0,
            angle_increment=0.5,
            time_increment=0.0001220703125,
            scan_time=0.0625,
            range_min=0.125,
            range_max=30.0,
            ranges=f32([1.5, 2.25, float('inf'), 0.75, 3.0, 10.5, 4.0, 0.25, 1.0]),
            intensities=f32([100.0, 50.5, 0.0]),
        ),
        'sensor_msgs/msg/LaserScan',
    ),
    'float64_multi_array': (
        Float64MultiArray(
            layout=MultiArrayLayout(
                dim=[MultiArrayDimension(label='joints', size=1, stride=1)],
                data_offset=0,
            ),
            data=f64([0.35]),
        ),
        'std_msgs/msg/Float64MultiArray',
    ),
    'joint_state': (
        JointState(
            header=Header(stamp=STAMP, frame_id=''),
            name=['sweep_joint', 'lift_joint', 'tilt_joint'],
            position=f64([0.6, -0.125, 0.3]),
            velocity=f64([0.5, 0.0, -0.01]),
            effort=f64([]),
        ),
        'sensor_msgs/msg/JointState',
    ),
    'imu': (
        Imu(
            header=Header(stamp=STAMP, frame_id='gps_heading'),
            orientation=Quaternion(x=0.0, y=0.0, z=0.28, w=0.96),
            orientation_covariance=f64([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0025]),
            angular_velocity=Vector3(x=0.0, y=0.0, z=0.0),
            angular_velocity_covariance=f64([-1.0] + [0.0] * 8),
            linear_acceleration=Vector3(x=0.0, y=0.0, z=0.0),
            linear_acceleration_covariance=f64([-1.0] + [0.0] * 8),
        ),
        'sensor_msgs/msg/Imu',
    ),
    'bool': (Bool(data=True), 'std_msgs/msg/Bool'),
}


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, (message, typename) in MESSAGES.items():
        raw = bytes(TS.serialize_cdr(message, typename, little_endian=True))
        # Decode it back with rosbags as a sanity check of the values above.
        TS.deserialize_cdr(raw, typename)
        path = OUT / f'{name}.hex'
        path.write_text(raw.hex() + '\n', encoding='ascii')
        print(f'{path.name}: {len(raw)} bytes ({typename})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
