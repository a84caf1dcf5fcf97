#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| fahex_e2e::fuzzing::fw_mocap(data));
