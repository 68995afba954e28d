//! towline-core: the contract between the episode server, the robots' agents
//! and the trainer. Typed ids, planar geometry, the velocity command a robot
//! executes, contacts, the observation layout, the [`policy::Policy`]
//! interface with the action → command mapping, and the seat plane's wire
//! conversions. It has no physics, no server and no network runtime: an
//! agent built on it carries only what it needs to act.

pub mod contact;
pub mod geometry;
pub mod ids;
pub mod observation;
pub mod policy;
pub mod rng;
pub mod seat_plane;
pub mod twist;
