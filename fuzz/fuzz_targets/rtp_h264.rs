//! Fuzzes the camera stream's receiver, its SRTP check, the repairs' receiver, the probes'
//! padding check and the SDP reader: any datagrams, any text, no panic; a frame only ever comes out of packets that
//! parsed, the counts add up, and no datagram the fuzzer made opens under a key it does not
//! have.
#![no_main]

use libfuzzer_sys::fuzz_target;
use video::fec::{FecConfig, FecReceiver};
use video::sdp::StreamDescription;
use video::srtp::{SrtpKeys, SrtpReceiver};
use video::stream::{PAYLOAD_TYPE, RtpReceiver};

fuzz_target!(|data: &[u8]| {
    // The input as datagrams: each a length byte and that many bytes.
    let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
    let mut rest = data;
    let mut taken = 0u64;
    let mut srtp = SrtpReceiver::new(&SrtpKeys::from_material([0x5a; 30])).unwrap();
    let mut repair = FecReceiver::new(PAYLOAD_TYPE, &FecConfig::default());
    let mut behind = RtpReceiver::new(PAYLOAD_TYPE);
    let mut now_us = 0;
    while let Some((&n, tail)) = rest.split_first() {
        let n = usize::from(n).min(tail.len());
        let (datagram, after) = tail.split_at(n);
        assert!(srtp.unprotect(datagram).is_err(), "a forged SRTP packet opened");
        now_us += 10_000;
        let _ = video::transport_cc::number_of(datagram);
        let _ = video::transport_cc::is_padding_only(datagram);
        for p in repair.push(datagram, now_us) {
            let _ = behind.push(&p);
        }
        if rx.push(datagram).is_ok() {
            taken += 1;
        }
        rest = after;
    }
    assert!(rx.stats.frames <= rx.stats.packets && taken <= rx.stats.packets);
    for p in repair.poll(u64::MAX / 2) {
        let _ = behind.push(&p);
    }
    assert!(behind.stats.frames <= behind.stats.packets);
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = StreamDescription::parse(text);
    }
});
