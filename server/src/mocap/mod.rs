//! The real world behind the same API: robot, load and obstacle poses arrive
//! from motion capture over zenoh, each robot's velocity command leaves over
//! zenoh, both in the ROS 2 wire format that `zenoh-bridge-ros2dds` exposes
//! (CDR, little endian, with the 4-byte encapsulation header), so a stock
//! ROS 2 robot and mocap stack connects with no towline code.
//!
//! * [`config`]: the JSON file mapping seats to robot namespaces and mocap
//!   bodies, the load and obstacle bodies, the frame and the limits;
//! * [`wire`]: geometry_msgs/msg/Twist and PoseStamped in CDR;
//! * [`link`]: the zenoh session, the latest pose of every body, command
//!   publishing;
//! * [`world`]: [`world::MocapWorld`], a [`crate::world::backend::World`];
//! * [`fake`]: `towline fake-robots`, a zenoh peer that plays robots and
//!   mocap with the simulated physics, so the real path runs on one machine.

pub mod config;
pub mod fake;
pub mod link;
pub mod wire;
pub mod world;
