#![no_main]
//! See `gyrocal_fuzz::estimators`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| gyrocal_fuzz::estimators(data));
