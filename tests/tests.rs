//! Cross-process tests of the `towline` binary, by topic.

mod cli;
mod util;
