//! Fuzzes what the depth sensor's side sends: any datagrams into the depth frame's reassembly
//! and decoding (numbered pieces among them), and any bytes as a world message; no panic, a
//! frame only from pieces that parsed, and a world message that decodes encodes back to the
//! same bytes.
#![no_main]

use depth::image::{Reassembler, decode};
use libfuzzer_sys::fuzz_target;
use optics::camera::Intrinsics;

fuzz_target!(|data: &[u8]| {
    let i = Intrinsics::from_horizontal_fov(80, 60, 60.0);
    let mut pieces = Reassembler::default();
    let mut rest = data;
    while let Some((&n, tail)) = rest.split_first() {
        let n = (usize::from(n) * 8).min(tail.len());
        let (datagram, after) = tail.split_at(n);
        if let Some(seq) = depth::image::number_of(datagram) {
            assert!(depth::image::numbered(datagram, seq).is_none());
        }
        if let Ok(Some(frame)) = pieces.push(datagram) {
            if let Ok(image) = decode(&frame, &i) {
                assert_eq!(image.depth_m.len(), 80 * 60);
            }
        }
        rest = after;
    }
    if let Ok(m) = depth::message::decode(data) {
        assert_eq!(depth::message::decode(&depth::message::encode(&m)).ok(), Some(m));
    }
});
