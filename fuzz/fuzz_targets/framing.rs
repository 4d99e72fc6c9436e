//! Fuzzes the serial/UDP stream decoder: any bytes, no panic, and every decoded message
//! re-encodes to a frame that decodes to itself.
#![no_main]

use libfuzzer_sys::fuzz_target;
use wire::framing::{FrameDecoder, MAX_ENCODED, decode_frame, encode};

fuzz_target!(|data: &[u8]| {
    let mut decoder = FrameDecoder::default();
    decoder.feed(data, |m| {
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(&m, &mut out);
        assert_eq!(decode_frame(&out[..n - 1]), Ok(m));
    });
    let s = decoder.stats();
    assert_eq!(s.bytes, data.len() as u64);
});
