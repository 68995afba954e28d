//! A fault-injecting TCP proxy for testing decentralized control under bad
//! networks, in user space (netem is not available on every kernel).
//!
//! One [`Proxy`] listens on one address and forwards every connection to one
//! upstream. Give each agent its own proxy and the faults are per seat. A
//! [`FaultPlan`] has steady faults (latency, jitter, bandwidth, each
//! direction alike) and windows on a schedule measured from the proxy's
//! start ([`Window`]: stall, blackhole, reset).
//!
//! Why not the `noxious` crate (a Rust port of Toxiproxy): its last release
//! is from 2021, it would add second major versions of rand, thiserror and
//! tokio-util to the build, and it has neither connection resets nor
//! schedules, the two faults seats most need.

mod plan;
mod proxy;

pub use plan::{FaultPlan, PlanError, Window, WindowKind};
pub use proxy::{Proxy, ProxyStats};
