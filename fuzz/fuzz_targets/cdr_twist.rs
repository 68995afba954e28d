//! cargo-fuzz target: `towline_server::fuzzing::cdr_twist` must never panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = towline_server::fuzzing::cdr_twist(data);
});
