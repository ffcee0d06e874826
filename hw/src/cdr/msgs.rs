//! The ROS 2 message types the Husky integration reads and writes, with their CDR
//! layouts; field order and types follow the ROS 2 Humble/Jazzy definitions.
//!
//! Changing a field here changes the wire format: the golden vectors in
//! `hw/tests/vectors/` (written by `hw/tools/make_cdr_vectors.py` with an
//! independent serializer) pin every layout.

use super::{CdrError, CdrMessage, CdrReader, CdrWriter};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Seconds as `f64` (for stamps carried through demine as seconds).
    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }

    /// The stamp closest to `secs`, saturating at the `i32` second range.
    pub fn from_secs_f64(secs: f64) -> Self {
        if !secs.is_finite() {
            return Self::default();
        }
        let whole = secs.floor();
        let mut nanosec = ((secs - whole) * 1e9).round();
        let mut sec = whole;
        if nanosec >= 1e9 {
            nanosec -= 1e9;
            sec += 1.0;
        }
        let sec = sec.clamp(f64::from(i32::MIN), f64::from(i32::MAX));
        // Both values are in range after the clamp and the carry above.
        Self {
            sec: sec as i32,
            nanosec: nanosec as u32,
        }
    }
}

impl CdrMessage for Time {
    const ROS_TYPE: &'static str = "builtin_interfaces/msg/Time";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_i32(self.sec);
        w.write_u32(self.nanosec);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            sec: r.read_i32("Time.sec")?,
            nanosec: r.read_u32("Time.nanosec")?,
        })
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl CdrMessage for Header {
    const ROS_TYPE: &'static str = "std_msgs/msg/Header";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.stamp.write_fields(w);
        w.write_string(&self.frame_id);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: Time::read_fields(r)?,
            frame_id: r.read_string("Header.frame_id")?,
        })
    }
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl CdrMessage for Vector3 {
    const ROS_TYPE: &'static str = "geometry_msgs/msg/Vector3";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_f64_array(&[self.x, self.y, self.z]);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let [x, y, z] = r.read_f64_array("Vector3")?;
        Ok(Self { x, y, z })
    }
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl CdrMessage for Point {
    const ROS_TYPE: &'static str = "geometry_msgs/msg/Point";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_f64_array(&[self.x, self.y, self.z]);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let [x, y, z] = r.read_f64_array("Point")?;
        Ok(Self { x, y, z })
    }
}

/// `geometry_msgs/msg/Quaternion`. ROS's default is the identity (`w = 1`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Quaternion {
    /// Yaw about `z` (rad), for a frame whose `x` is east and `y` north this is
    /// the ENU heading: 0 east, positive counter-clockwise.
    pub fn yaw_rad(&self) -> f64 {
        let siny = 2.0 * (self.w * self.z + self.x * self.y);
        let cosy = 1.0 - 2.0 * (self.y * self.y + self.z * self.z);
        siny.atan2(cosy)
    }

    /// A pure rotation about `z`.
    pub fn from_yaw_rad(yaw_rad: f64) -> Self {
        let (s, c) = (yaw_rad / 2.0).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
}

impl CdrMessage for Quaternion {
    const ROS_TYPE: &'static str = "geometry_msgs/msg/Quaternion";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_f64_array(&[self.x, self.y, self.z, self.w]);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let [x, y, z, w] = r.read_f64_array("Quaternion")?;
        Ok(Self { x, y, z, w })
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

impl CdrMessage for Pose {
    const ROS_TYPE: &'static str = "geometry_msgs/msg/Pose";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.position.write_fields(w);
        self.orientation.write_fields(w);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            position: Point::read_fields(r)?,
            orientation: Quaternion::read_fields(r)?,
        })
    }
}

/// `geometry_msgs/msg/Twist`: the Husky's `cmd_vel` before ROS 2 Jazzy.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

impl Twist {
    /// A planar base command: forward speed and yaw rate.
    pub fn planar(forward_mps: f64, yaw_rate_rad_s: f64) -> Self {
        Self {
            linear: Vector3 {
                x: forward_mps,
                ..Vector3::default()
            },
            angular: Vector3 {
                z: yaw_rate_rad_s,
                ..Vector3::default()
            },
        }
    }
}

impl CdrMessage for Twist {
    const ROS_TYPE: &'static str = "geometry_msgs/msg/Twist";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.linear.write_fields(w);
        self.angular.write_fields(w);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            linear: Vector3::read_fields(r)?,
            angular: Vector3::read_fields(r)?,
        })
    }
}

/// `geometry_msgs/msg/TwistStamped`: the Husky's `cmd_vel` on ROS 2 Jazzy.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

impl CdrMessage for TwistStamped {
    const ROS_TYPE: &'static str = "geometry_msgs/msg/TwistStamped";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        self.twist.write_fields(w);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_fields(r)?,
            twist: Twist::read_fields(r)?,
        })
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`: row-major 6x6 covariance over
/// (x, y, z, roll, pitch, yaw).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: [f64; 36],
}

impl Default for PoseWithCovariance {
    fn default() -> Self {
        Self {
            pose: Pose::default(),
            covariance: [0.0; 36],
        }
    }
}

impl CdrMessage for PoseWithCovariance {
    const ROS_TYPE: &'static str = "geometry_msgs/msg/PoseWithCovariance";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.pose.write_fields(w);
        w.write_f64_array(&self.covariance);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            pose: Pose::read_fields(r)?,
            covariance: r.read_f64_array("PoseWithCovariance.covariance")?,
        })
    }
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: [f64; 36],
}

impl Default for TwistWithCovariance {
    fn default() -> Self {
        Self {
            twist: Twist::default(),
            covariance: [0.0; 36],
        }
    }
}

impl CdrMessage for TwistWithCovariance {
    const ROS_TYPE: &'static str = "geometry_msgs/msg/TwistWithCovariance";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.twist.write_fields(w);
        w.write_f64_array(&self.covariance);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            twist: Twist::read_fields(r)?,
            covariance: r.read_f64_array("TwistWithCovariance.covariance")?,
        })
    }
}

/// `nav_msgs/msg/Odometry`: `platform/odom`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

impl Odometry {
    /// Heading in the odometry frame (rad, counter-clockwise from its `x`).
    pub fn yaw_rad(&self) -> f64 {
        self.pose.pose.orientation.yaw_rad()
    }

    /// Signed forward speed in the child (body) frame (m/s).
    pub fn forward_speed_mps(&self) -> f64 {
        self.twist.twist.linear.x
    }

    /// Yaw rate in the child (body) frame (rad/s).
    pub fn yaw_rate_rad_s(&self) -> f64 {
        self.twist.twist.angular.z
    }
}

impl CdrMessage for Odometry {
    const ROS_TYPE: &'static str = "nav_msgs/msg/Odometry";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        w.write_string(&self.child_frame_id);
        self.pose.write_fields(w);
        self.twist.write_fields(w);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_fields(r)?,
            child_frame_id: r.read_string("Odometry.child_frame_id")?,
            pose: PoseWithCovariance::read_fields(r)?,
            twist: TwistWithCovariance::read_fields(r)?,
        })
    }
}

/// `sensor_msgs/msg/NavSatStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NavSatStatus {
    /// -1 no fix, 0 fix, 1 SBAS, 2 GBAS (see `FixQuality` in the gnss module).
    pub status: i8,
    /// Bit set of `SERVICE_*`.
    pub service: u16,
}

impl NavSatStatus {
    pub const STATUS_NO_FIX: i8 = -1;
    pub const STATUS_FIX: i8 = 0;
    pub const STATUS_SBAS_FIX: i8 = 1;
    pub const STATUS_GBAS_FIX: i8 = 2;
    pub const SERVICE_GPS: u16 = 1;
    pub const SERVICE_GLONASS: u16 = 2;
    pub const SERVICE_COMPASS: u16 = 4;
    pub const SERVICE_GALILEO: u16 = 8;
}

impl CdrMessage for NavSatStatus {
    const ROS_TYPE: &'static str = "sensor_msgs/msg/NavSatStatus";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_i8(self.status);
        w.write_u16(self.service);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            status: r.read_i8("NavSatStatus.status")?,
            service: r.read_u16("NavSatStatus.service")?,
        })
    }
}

/// `sensor_msgs/msg/NavSatFix`: `sensors/gps_0/fix`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NavSatFix {
    pub header: Header,
    pub status: NavSatStatus,
    pub latitude: f64,
    pub longitude: f64,
    pub altitude: f64,
    /// Row-major 3x3 ENU covariance (m^2).
    pub position_covariance: [f64; 9],
    /// One of `COVARIANCE_TYPE_*`.
    pub position_covariance_type: u8,
}

impl NavSatFix {
    pub const COVARIANCE_TYPE_UNKNOWN: u8 = 0;
    pub const COVARIANCE_TYPE_APPROXIMATED: u8 = 1;
    pub const COVARIANCE_TYPE_DIAGONAL_KNOWN: u8 = 2;
    pub const COVARIANCE_TYPE_KNOWN: u8 = 3;
}

impl CdrMessage for NavSatFix {
    const ROS_TYPE: &'static str = "sensor_msgs/msg/NavSatFix";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        self.status.write_fields(w);
        w.write_f64(self.latitude);
        w.write_f64(self.longitude);
        w.write_f64(self.altitude);
        w.write_f64_array(&self.position_covariance);
        w.write_u8(self.position_covariance_type);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_fields(r)?,
            status: NavSatStatus::read_fields(r)?,
            latitude: r.read_f64("NavSatFix.latitude")?,
            longitude: r.read_f64("NavSatFix.longitude")?,
            altitude: r.read_f64("NavSatFix.altitude")?,
            position_covariance: r.read_f64_array("NavSatFix.position_covariance")?,
            position_covariance_type: r.read_u8("NavSatFix.position_covariance_type")?,
        })
    }
}

/// `sensor_msgs/msg/LaserScan`: `sensors/lidar2d_0/scan`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LaserScan {
    pub header: Header,
    pub angle_min: f32,
    pub angle_max: f32,
    pub angle_increment: f32,
    pub time_increment: f32,
    pub scan_time: f32,
    pub range_min: f32,
    pub range_max: f32,
    pub ranges: Vec<f32>,
    pub intensities: Vec<f32>,
}

impl LaserScan {
    /// Beam angle (rad, ROS convention) of beam `i`.
    pub fn beam_angle_rad(&self, i: usize) -> f64 {
        f64::from(self.angle_min) + i as f64 * f64::from(self.angle_increment)
    }
}

impl CdrMessage for LaserScan {
    const ROS_TYPE: &'static str = "sensor_msgs/msg/LaserScan";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        for v in [
            self.angle_min,
            self.angle_max,
            self.angle_increment,
            self.time_increment,
            self.scan_time,
            self.range_min,
            self.range_max,
        ] {
            w.write_f32(v);
        }
        w.write_f32_seq(&self.ranges);
        w.write_f32_seq(&self.intensities);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_fields(r)?,
            angle_min: r.read_f32("LaserScan.angle_min")?,
            angle_max: r.read_f32("LaserScan.angle_max")?,
            angle_increment: r.read_f32("LaserScan.angle_increment")?,
            time_increment: r.read_f32("LaserScan.time_increment")?,
            scan_time: r.read_f32("LaserScan.scan_time")?,
            range_min: r.read_f32("LaserScan.range_min")?,
            range_max: r.read_f32("LaserScan.range_max")?,
            ranges: r.read_f32_seq("LaserScan.ranges")?,
            intensities: r.read_f32_seq("LaserScan.intensities")?,
        })
    }
}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct MultiArrayDimension {
    pub label: String,
    pub size: u32,
    pub stride: u32,
}

impl CdrMessage for MultiArrayDimension {
    const ROS_TYPE: &'static str = "std_msgs/msg/MultiArrayDimension";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_string(&self.label);
        w.write_u32(self.size);
        w.write_u32(self.stride);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            label: r.read_string("MultiArrayDimension.label")?,
            size: r.read_u32("MultiArrayDimension.size")?,
            stride: r.read_u32("MultiArrayDimension.stride")?,
        })
    }
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct MultiArrayLayout {
    pub dim: Vec<MultiArrayDimension>,
    pub data_offset: u32,
}

impl CdrMessage for MultiArrayLayout {
    const ROS_TYPE: &'static str = "std_msgs/msg/MultiArrayLayout";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_msg_seq(&self.dim);
        w.write_u32(self.data_offset);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        // A dimension is at least a 4-byte label length plus two u32.
        Ok(Self {
            dim: r.read_msg_seq(12, "MultiArrayLayout.dim")?,
            data_offset: r.read_u32("MultiArrayLayout.data_offset")?,
        })
    }
}

/// `std_msgs/msg/Float64MultiArray`: the arm controllers' `commands` topics.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Float64MultiArray {
    pub layout: MultiArrayLayout,
    pub data: Vec<f64>,
}

impl Float64MultiArray {
    /// One value with an empty layout, as a ros2_control forward command
    /// controller with a single joint expects.
    pub fn single(value: f64) -> Self {
        Self {
            layout: MultiArrayLayout::default(),
            data: vec![value],
        }
    }
}

impl CdrMessage for Float64MultiArray {
    const ROS_TYPE: &'static str = "std_msgs/msg/Float64MultiArray";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.layout.write_fields(w);
        w.write_f64_seq(&self.data);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            layout: MultiArrayLayout::read_fields(r)?,
            data: r.read_f64_seq("Float64MultiArray.data")?,
        })
    }
}

/// `sensor_msgs/msg/JointState`: arm feedback on `joint_states`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

impl JointState {
    /// Position of the named joint, if reported.
    pub fn position_of(&self, joint: &str) -> Option<f64> {
        let i = self.name.iter().position(|n| n == joint)?;
        self.position.get(i).copied()
    }

    /// Velocity of the named joint, if reported.
    pub fn velocity_of(&self, joint: &str) -> Option<f64> {
        let i = self.name.iter().position(|n| n == joint)?;
        self.velocity.get(i).copied()
    }
}

impl CdrMessage for JointState {
    const ROS_TYPE: &'static str = "sensor_msgs/msg/JointState";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        w.write_string_seq(&self.name);
        w.write_f64_seq(&self.position);
        w.write_f64_seq(&self.velocity);
        w.write_f64_seq(&self.effort);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_fields(r)?,
            name: r.read_string_seq("JointState.name")?,
            position: r.read_f64_seq("JointState.position")?,
            velocity: r.read_f64_seq("JointState.velocity")?,
            effort: r.read_f64_seq("JointState.effort")?,
        })
    }
}

/// `sensor_msgs/msg/Imu`: how dual-antenna GNSS receivers commonly publish
/// heading (the orientation's yaw).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Imu {
    pub header: Header,
    pub orientation: Quaternion,
    pub orientation_covariance: [f64; 9],
    pub angular_velocity: Vector3,
    pub angular_velocity_covariance: [f64; 9],
    pub linear_acceleration: Vector3,
    pub linear_acceleration_covariance: [f64; 9],
}

impl CdrMessage for Imu {
    const ROS_TYPE: &'static str = "sensor_msgs/msg/Imu";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        self.orientation.write_fields(w);
        w.write_f64_array(&self.orientation_covariance);
        self.angular_velocity.write_fields(w);
        w.write_f64_array(&self.angular_velocity_covariance);
        self.linear_acceleration.write_fields(w);
        w.write_f64_array(&self.linear_acceleration_covariance);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_fields(r)?,
            orientation: Quaternion::read_fields(r)?,
            orientation_covariance: r.read_f64_array("Imu.orientation_covariance")?,
            angular_velocity: Vector3::read_fields(r)?,
            angular_velocity_covariance: r.read_f64_array("Imu.angular_velocity_covariance")?,
            linear_acceleration: Vector3::read_fields(r)?,
            linear_acceleration_covariance: r
                .read_f64_array("Imu.linear_acceleration_covariance")?,
        })
    }
}

/// `std_msgs/msg/Bool`: `platform/emergency_stop`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Bool {
    pub data: bool,
}

impl CdrMessage for Bool {
    const ROS_TYPE: &'static str = "std_msgs/msg/Bool";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_bool(self.data);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            data: r.read_bool("Bool.data")?,
        })
    }
}

#[cfg(test)]
mod tests;
