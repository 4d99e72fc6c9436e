//! Fuzzes the authenticated (version 2) stream decoder: any bytes, no panic, and nothing is
//! ever taken without the key — a frame libFuzzer makes up never carries a valid tag.
#![no_main]

use libfuzzer_sys::fuzz_target;
use wire::auth::{Direction, Key, Opener};
use wire::framing::FrameDecoder;

fuzz_target!(|data: &[u8]| {
    let key = Key::from_bytes([7; 32]);
    let Ok(opener) = Opener::new(&key, Direction::Uplink) else {
        return;
    };
    let mut decoder = FrameDecoder::authenticated(opener);
    decoder.feed(data, |m| panic!("a made-up frame was taken: {m:?}"));
    let s = decoder.stats();
    assert_eq!(s.bytes, data.len() as u64);
    assert_eq!(s.frames, 0);
});
