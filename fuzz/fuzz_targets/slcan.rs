//! Fuzzes the slcan line decoder: any bytes, no panic; frames re-encode to the same frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use wire::slcan::{SlcanDecoder, Event, encode_frame};

fuzz_target!(|data: &[u8]| {
    let mut d = SlcanDecoder::default();
    for &b in data {
        if let Some(Event::Frame(f)) = d.push(b) {
            let mut line = [0u8; 27];
            let n = encode_frame(&f, &mut line);
            let mut again = SlcanDecoder::default();
            let back: Vec<_> = line[..n].iter().filter_map(|&b| again.push(b)).collect();
            assert_eq!(back, vec![Event::Frame(f)]);
        }
    }
});
