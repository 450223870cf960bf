//! The ROS 2 messages reefmap reads and writes, as CDR (XCDR1) structs in `.msg` field order,
//! and their `ros2msg` schema texts (the definition, then each nested type after a line of
//! `=` and `MSG: pkg/Type`, as `ros2 bag record` and `mcap-ros2-support` write them).
//!
//! Fixed-size arrays (`float64[9]`) are serde tuples (no length); sequences (`float64[]`,
//! `uint8[]`) carry a `u32` count; `uint8[]` goes through `serde_bytes` (one copy, not one
//! call per byte).

use serde::{Deserialize, Serialize};
use serde_bytes::ByteBuf;

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch.
    pub fn ns(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }

    /// From nanoseconds since the epoch (`None` outside `int32` seconds).
    pub fn from_ns(ns: i64) -> Option<Self> {
        let sec = i32::try_from(ns.div_euclid(1_000_000_000)).ok()?;
        let nanosec = u32::try_from(ns.rem_euclid(1_000_000_000)).ok()?;
        Some(Self { sec, nanosec })
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3` (also `Point`: the same layout).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    pub data: ByteBuf,
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: ByteBuf,
}

/// `sensor_msgs/msg/Imu`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Imu {
    pub header: Header,
    pub orientation: Quaternion,
    pub orientation_covariance: [f64; 9],
    pub angular_velocity: Vector3,
    pub angular_velocity_covariance: [f64; 9],
    pub linear_acceleration: Vector3,
    pub linear_acceleration_covariance: [f64; 9],
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// Schema names.
pub const IMAGE: &str = "sensor_msgs/msg/Image";
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
pub const IMU: &str = "sensor_msgs/msg/Imu";
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";

/// A type name as schemas spell it, with or without `/msg/` (ROS 1 style `pkg/Type` is seen
/// in some bags): `sensor_msgs/Image` is `sensor_msgs/msg/Image`.
pub fn canonical_type(name: &str) -> String {
    match name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, ty] => format!("{pkg}/msg/{ty}"),
        _ => name.to_string(),
    }
}

const HEADER_DEF: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const TIME_DEF: &str = "int32 sec\nuint32 nanosec\n";
const VECTOR3_DEF: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION_DEF: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";

fn with_deps(main: &str, deps: &[(&str, &str)]) -> String {
    let mut text = main.to_string();
    for (name, def) in deps {
        text.push_str(
            "================================================================================\n",
        );
        text.push_str(&format!("MSG: {name}\n{def}"));
    }
    text
}

/// The `ros2msg` schema text of `name` (one of the constants above).
pub fn schema_text(name: &str) -> Option<String> {
    let header = ("std_msgs/Header", HEADER_DEF);
    let time = ("builtin_interfaces/Time", TIME_DEF);
    Some(match name {
        IMAGE => with_deps(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
            &[header, time],
        ),
        COMPRESSED_IMAGE => with_deps(
            "std_msgs/Header header\nstring format\nuint8[] data\n",
            &[header, time],
        ),
        IMU => with_deps(
            "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n",
            &[
                header,
                time,
                ("geometry_msgs/Quaternion", QUATERNION_DEF),
                ("geometry_msgs/Vector3", VECTOR3_DEF),
            ],
        ),
        CAMERA_INFO => with_deps(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
            &[
                header,
                time,
                (
                    "sensor_msgs/RegionOfInterest",
                    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
                ),
            ],
        ),
        TF_MESSAGE => with_deps(
            "geometry_msgs/TransformStamped[] transforms\n",
            &[
                (
                    "geometry_msgs/TransformStamped",
                    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
                ),
                header,
                time,
                (
                    "geometry_msgs/Transform",
                    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
                ),
                ("geometry_msgs/Vector3", VECTOR3_DEF),
                ("geometry_msgs/Quaternion", QUATERNION_DEF),
            ],
        ),
        POSE_STAMPED => with_deps(
            "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
            &[
                header,
                time,
                (
                    "geometry_msgs/Pose",
                    "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
                ),
                ("geometry_msgs/Point", VECTOR3_DEF),
                ("geometry_msgs/Quaternion", QUATERNION_DEF),
            ],
        ),
        _ => return None,
    })
}

/// Decode one CDR message (either byte order, from its encapsulation header).
///
/// # Errors
/// The decoder's complaint (short buffer, bad UTF-8, an unknown encapsulation).
pub fn decode<'de, T: Deserialize<'de>>(bytes: &[u8]) -> Result<T, String> {
    cdr::deserialize::<T>(bytes).map_err(|e| e.to_string())
}

/// Encode one message as little-endian CDR (what ROS 2 writes on x86 and ARM).
///
/// # Errors
/// The encoder's complaint (none is expected for these types).
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, String> {
    cdr::serialize::<_, _, cdr::CdrLe>(msg, cdr::Infinite).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            stamp: Time {
                sec: 1_403_715_273,
                nanosec: 262_142_976,
            },
            frame_id: "cam0".into(),
        }
    }

    #[test]
    fn time_round_trips_through_nanoseconds() {
        for ns in [0_i64, 1, 1_403_715_273_262_142_976, -5] {
            assert_eq!(Time::from_ns(ns).unwrap().ns(), ns);
        }
        assert_eq!(Time::from_ns(i64::MAX), None);
    }

    #[test]
    fn little_and_big_endian_images_decode_alike() {
        let img = Image {
            header: header(),
            height: 2,
            width: 3,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 4,
            data: ByteBuf::from(vec![1, 2, 3, 0, 4, 5, 6, 0]),
        };
        let le = encode(&img).unwrap();
        assert_eq!(&le[..4], &[0, 1, 0, 0]);
        let be = cdr::serialize::<_, _, cdr::CdrBe>(&img, cdr::Infinite).unwrap();
        assert_eq!(&be[..4], &[0, 0, 0, 0]);
        assert_ne!(le, be);
        assert_eq!(decode::<Image>(&le).unwrap(), img);
        assert_eq!(decode::<Image>(&be).unwrap(), img);
    }

    /// The bytes a ROS 2 writer produces for a Header, by hand: sec, nanosec, the string's
    /// length with its NUL, the string, then the next field aligned to its size (from the end
    /// of the 4-byte encapsulation header).
    #[test]
    fn a_hand_written_pose_stamped_decodes() {
        let mut b = vec![0, 1, 0, 0];
        b.extend(7_i32.to_le_bytes());
        b.extend(9_u32.to_le_bytes());
        b.extend(6_u32.to_le_bytes());
        b.extend(b"world\0");
        b.extend([0, 0, 0, 0, 0, 0]); // to 8-byte alignment: 4+4+4+6 = 18 -> 24
        for v in [1.0_f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            b.extend(v.to_le_bytes());
        }
        let p: PoseStamped = decode(&b).unwrap();
        assert_eq!(p.header.stamp.ns(), 7_000_000_009);
        assert_eq!(p.header.frame_id, "world");
        assert_eq!(p.pose.position.z, 3.0);
        assert_eq!(p.pose.orientation.w, 1.0);
        assert_eq!(encode(&p).unwrap(), b);
    }

    #[test]
    fn every_schema_has_a_text_and_short_names_are_canonical() {
        for name in [
            IMAGE,
            COMPRESSED_IMAGE,
            IMU,
            CAMERA_INFO,
            TF_MESSAGE,
            POSE_STAMPED,
        ] {
            let text = schema_text(name).unwrap();
            assert!(text.contains("MSG: "), "{name}");
        }
        assert_eq!(canonical_type("sensor_msgs/Image"), IMAGE);
        assert_eq!(canonical_type(IMAGE), IMAGE);
        assert!(schema_text("std_msgs/msg/String").is_none());
    }

    #[test]
    fn short_and_garbled_buffers_are_errors() {
        assert!(decode::<Imu>(&[0, 1, 0, 0, 1, 2]).is_err());
        assert!(decode::<Imu>(&[]).is_err());
    }
}
