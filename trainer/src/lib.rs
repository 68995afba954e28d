//! towline-trainer: learning and evaluating decentralized towing policies:
//! MAPPO ([`mappo`]) over rollouts of the training plane ([`rollout`],
//! [`env`]), the curriculum ([`run`], with [`rehearsal`] of smaller teams), ONNX export ([`onnx`]) and the
//! evaluation that reproduces the paper's Table I ([`eval`]) with the
//! paired comparison of two evaluations ([`paired`]), and the
//! centralized planner it is compared with ([`centralized`]).
#![warn(missing_docs)]

pub mod adam;
pub mod centralized;
pub mod config;
pub mod decentralized;
pub mod env;
pub mod error;
pub mod eval;
pub mod mappo;
pub mod nets;
pub mod onnx;
pub mod ops;
pub mod paired;
pub mod policy;
pub mod progress;
pub mod rehearsal;
pub mod rollout;
pub mod run;
pub mod sparse_conv;
pub mod tensorboard;
pub mod value_norm;
