//! towline-agent: what runs on (or for) one robot. A [`policy::Policy`] turns
//! that robot's own observation into a velocity command; the non-learned
//! [`baseline::Baseline`] controller ships as the first policy.
#![warn(missing_docs)]

pub mod agent_cli;
pub mod baseline;
pub mod lateness;
pub mod onnx_policy;
pub mod seat_client;
pub mod shield;
