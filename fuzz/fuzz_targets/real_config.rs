//! cargo-fuzz target: `towline_server::fuzzing::real_config` must never panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = towline_server::fuzzing::real_config(data);
});
