//! towline-trainer: learning and evaluating decentralized towing policies.
//! For now it holds the evaluation that reproduces the paper's Table I
//! ([`eval`]); MAPPO and the curriculum arrive with their issue.
#![warn(missing_docs)]

pub mod adam;
pub mod env;
pub mod eval;
pub mod mappo;
pub mod nets;
pub mod onnx;
pub mod ops;
pub mod policy;
pub mod run;
pub mod sparse_conv;
pub mod tensorboard;
pub mod value_norm;
