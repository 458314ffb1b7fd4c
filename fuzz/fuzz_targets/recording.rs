#![no_main]
//! See `gyrocal_fuzz::recording`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| gyrocal_fuzz::recording(data));
