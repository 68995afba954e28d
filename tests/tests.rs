//! Cross-process tests of the `towline` binary, by topic.

mod cli;
mod faults;
mod grpc;
mod service;
mod util;
