//! Cross-process tests of the `towline` binary, by topic.

mod cli;
mod containment;
mod faults;
mod grpc;
mod hardening;
mod pyenv;
mod python;
mod real_world;
mod security;
mod service;
mod util;
mod viewer;
