//! ROS 2 messages on the wire: geometry_msgs/msg/Twist and
//! geometry_msgs/msg/PoseStamped, CDR little endian with the 4-byte
//! encapsulation header (`00 01 00 00`), as zenoh-bridge-ros2dds carries
//! them. Encoded and decoded with the `cdr` crate.

use serde::{Deserialize, Serialize};

use crate::world::geometry::Pose2;
use towline_core::twist::Twist;

/// geometry_msgs/msg/Vector3.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// geometry_msgs/msg/Twist: linear.x forward, linear.y left, angular.z yaw
/// rate, in the robot frame (m/s, rad/s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistMsg {
    /// Linear velocity.
    pub linear: Vector3,
    /// Angular velocity.
    pub angular: Vector3,
}

/// builtin_interfaces/msg/Time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

/// std_msgs/msg/Header.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Time stamp.
    pub stamp: Time,
    /// Frame id.
    pub frame_id: String,
}

/// geometry_msgs/msg/Point.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// z (m).
    pub z: f64,
}

/// geometry_msgs/msg/Quaternion.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// geometry_msgs/msg/Pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// geometry_msgs/msg/PoseStamped.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Header.
    pub header: Header,
    /// Pose.
    pub pose: Pose,
}

/// Largest message accepted from the wire (bytes).
pub const MAX_MESSAGE: u64 = 4096;

/// A command as the ROS 2 wire bytes.
pub fn encode_twist(t: Twist) -> Vec<u8> {
    let msg = TwistMsg {
        linear: Vector3 {
            x: f64::from(t.forward),
            y: f64::from(t.lateral),
            z: 0.0,
        },
        angular: Vector3 {
            x: 0.0,
            y: 0.0,
            z: f64::from(t.yaw_rate),
        },
    };
    cdr::serialize::<_, _, cdr::CdrLe>(&msg, cdr::Infinite).unwrap_or_default()
}

/// A command from the wire bytes (used by the fake robots and tests).
pub fn decode_twist(bytes: &[u8]) -> Result<Twist, String> {
    let m: TwistMsg = cdr::deserialize_from(bytes, cdr::Bounded(MAX_MESSAGE))
        .map_err(|e| format!("cmd_vel: not a CDR geometry_msgs/msg/Twist: {e}"))?;
    let t = Twist {
        forward: m.linear.x as f32,
        lateral: m.linear.y as f32,
        yaw_rate: m.angular.z as f32,
    };
    if !(t.forward.is_finite() && t.lateral.is_finite() && t.yaw_rate.is_finite()) {
        return Err("cmd_vel: a value is not a finite number".into());
    }
    Ok(t)
}

/// Refuses a PoseStamped whose `header.frame_id` claims more bytes than
/// the message holds, before the `cdr` crate sees it: it allocates and
/// zeroes a sequence's claimed length (up to 4 GiB) before checking any
/// limit (found by the mutation test in `tests/decoders.rs`).
fn check_frame_id_length(bytes: &[u8]) -> Result<(), String> {
    if bytes.len() as u64 > MAX_MESSAGE {
        return Err(format!(
            "pose: {} bytes is over the {MAX_MESSAGE}-byte limit",
            bytes.len()
        ));
    }
    // Encapsulation (4) + stamp.sec (4) + stamp.nanosec (4), then the length.
    let Some(raw) = bytes.get(12..16) else {
        return Err(format!("pose: {} bytes is too short for a PoseStamped", bytes.len()));
    };
    let raw = [raw[0], raw[1], raw[2], raw[3]];
    let little = bytes[1] & 1 == 1;
    let len = if little {
        u32::from_le_bytes(raw)
    } else {
        u32::from_be_bytes(raw)
    } as usize;
    if len > bytes.len() - 16 {
        return Err(format!(
            "pose: header.frame_id claims {len} bytes in a {}-byte message",
            bytes.len()
        ));
    }
    Ok(())
}

/// A planar pose as PoseStamped (yaw about z), stamped `stamp_s`.
pub fn encode_pose(p: Pose2, frame: &str, stamp_s: f64) -> Vec<u8> {
    let half = f64::from(p.yaw) * 0.5;
    let msg = PoseStamped {
        header: Header {
            stamp: Time {
                sec: stamp_s.floor() as i32,
                nanosec: ((stamp_s - stamp_s.floor()) * 1e9) as u32,
            },
            frame_id: frame.to_string(),
        },
        pose: Pose {
            position: Point {
                x: f64::from(p.x),
                y: f64::from(p.y),
                z: 0.0,
            },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: half.sin(),
                w: half.cos(),
            },
        },
    };
    cdr::serialize::<_, _, cdr::CdrLe>(&msg, cdr::Infinite).unwrap_or_default()
}

/// A PoseStamped from the wire, projected to the plane (yaw from the
/// quaternion), with its frame id. Non-finite values are errors.
pub fn decode_pose(bytes: &[u8]) -> Result<(Pose2, String), String> {
    check_frame_id_length(bytes)?;
    let m: PoseStamped = cdr::deserialize_from(bytes, cdr::Bounded(MAX_MESSAGE))
        .map_err(|e| format!("pose: not a CDR geometry_msgs/msg/PoseStamped: {e}"))?;
    let q = m.pose.orientation;
    let yaw = (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z));
    let p = Pose2::new(m.pose.position.x as f32, m.pose.position.y as f32, yaw as f32);
    if !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()) {
        return Err("pose: a value is not a finite number".into());
    }
    Ok((p, m.header.frame_id))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn twist_is_the_ros2_wire_form() {
        let bytes = encode_twist(Twist {
            forward: 0.5,
            lateral: -0.25,
            yaw_rate: 1.0,
        });
        // Encapsulation header (CDR little endian), then six f64.
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(bytes.len(), 4 + 48);
        assert_eq!(&bytes[4..12], &0.5f64.to_le_bytes());
        assert_eq!(&bytes[12..20], &(-0.25f64).to_le_bytes());
        assert_eq!(&bytes[44..52], &1.0f64.to_le_bytes());
        let back = decode_twist(&bytes).unwrap();
        assert_eq!((back.forward, back.lateral, back.yaw_rate), (0.5, -0.25, 1.0));
    }

    #[test]
    fn pose_round_trips_and_bad_bytes_are_errors() {
        let p = Pose2::new(1.5, -2.0, 2.5);
        let (q, frame) = decode_pose(&encode_pose(p, "world", 12.25)).unwrap();
        assert_eq!(frame, "world");
        assert!((q.x - 1.5).abs() < 1e-6 && (q.y + 2.0).abs() < 1e-6 && (q.yaw - 2.5).abs() < 1e-5);
        assert!(decode_pose(&[0, 1, 0, 0, 1, 2]).unwrap_err().starts_with("pose:"));
        assert!(decode_twist(&[]).unwrap_err().starts_with("cmd_vel:"));
        let nan = encode_twist(Twist {
            forward: f32::NAN,
            lateral: 0.0,
            yaw_rate: 0.0,
        });
        assert!(decode_twist(&nan).unwrap_err().contains("finite"));
    }
}
