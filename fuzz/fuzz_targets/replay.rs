//! Fuzzes the recording reader behind `vcrd replay FILE`: any bytes give a recording (perhaps
//! cut short) or an error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(r) = record::replay::Recording::from_bytes(data) {
        let _ = r.time_range_ns();
        let _ = r.robot();
    }
});
