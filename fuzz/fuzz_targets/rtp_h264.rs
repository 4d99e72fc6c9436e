//! Fuzzes the camera stream's receiver, its SRTP check and the SDP reader: any datagrams, any
//! text, no panic; a frame only ever comes out of packets that parsed, the counts add up, and
//! no datagram the fuzzer made opens under a key it does not have.
#![no_main]

use libfuzzer_sys::fuzz_target;
use video::sdp::StreamDescription;
use video::srtp::{SrtpKeys, SrtpReceiver};
use video::stream::{PAYLOAD_TYPE, RtpReceiver};

fuzz_target!(|data: &[u8]| {
    // The input as datagrams: each a length byte and that many bytes.
    let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
    let mut rest = data;
    let mut taken = 0u64;
    let mut srtp = SrtpReceiver::new(&SrtpKeys::from_material([0x5a; 30])).unwrap();
    while let Some((&n, tail)) = rest.split_first() {
        let n = usize::from(n).min(tail.len());
        let (datagram, after) = tail.split_at(n);
        assert!(srtp.unprotect(datagram).is_err(), "a forged SRTP packet opened");
        if rx.push(datagram).is_ok() {
            taken += 1;
        }
        rest = after;
    }
    assert!(rx.stats.frames <= rx.stats.packets && taken <= rx.stats.packets);
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = StreamDescription::parse(text);
    }
});
