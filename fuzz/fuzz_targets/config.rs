//! Fuzzes the daemon's configuration parser (`--config FILE`): any text gives a checked
//! configuration or a one-line error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Err(e) = config::Config::from_toml(text) {
        assert!(!e.is_empty());
    }
});
