//! towline-server: the worlds a towing episode runs in, and (later) the services
//! that host episodes.
//!
//! The simulated world lives in [`world`]: rapier2d physics for robots, a load and
//! cables ([`world::physics`]), maps and scenarios ([`world::map`],
//! [`world::scenario`]), the load's global planner ([`world::planner`]), ego-centric
//! observations ([`world::observe`]), reward and termination ([`world::reward`]),
//! domain randomization ([`world::randomize`]), runtime events ([`world::events`]),
//! episode metrics ([`world::metrics`]) and the episode that ties them together
//! ([`world::episode`]), plus a batched stepper for trainers ([`world::batch`]).
#![warn(missing_docs)]

pub mod fuzzing;
pub mod grpc;
pub mod host;
pub mod mocap;
pub mod serve_cli;
pub mod web;
pub mod world;
