#![no_main]
//! See `gyrocal_fuzz::text_inputs`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| gyrocal_fuzz::text_inputs(data));
