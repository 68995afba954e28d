//! Cross-process tests of the `towline` binary, by topic.

mod cli;
mod grpc;
mod service;
mod util;
