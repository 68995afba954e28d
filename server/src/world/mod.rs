//! The simulated towing world: one module per stage of an episode step.
//!
//! An episode step ([`episode::Episode::step`]) reads as its stages:
//! commands are validated and clipped, the physics advances one control period
//! in fixed substeps (PD velocity tracking, Coulomb ground friction on the load,
//! rope-joint cables, contact detection), then reward and termination are
//! evaluated, metrics are accumulated and every robot's observation is built.

pub mod backend;
pub mod batch;
pub mod compliance;
pub mod episode;
pub mod events;
pub mod map;
pub mod metrics;
pub mod observe;
pub mod params;
pub mod physics;
pub mod planner;
pub mod randomize;
pub mod reward;
pub mod scenario;

pub use towline_core::{geometry, ids};

pub use episode::{Command, EndCause, Episode, EpisodeConfig, EpisodeError, StepOutcome};
pub use ids::RobotId;
