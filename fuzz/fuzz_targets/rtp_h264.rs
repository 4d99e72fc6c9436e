//! Fuzzes the camera stream's receiver, its SRTP check, the repairs' receiver, the probes'
//! padding check, the RTCP feedback's readers (NACKs, key frame requests), the retransmissions
//! on both sides and the SDP reader: any datagrams, any text, no panic; a frame only ever
//! comes out of packets that parsed, the counts add up, no datagram the fuzzer made opens
//! under a key it does not have, and a NACK storm gets no more than its share of the media.
#![no_main]

use libfuzzer_sys::fuzz_target;
use video::fec::{FecConfig, FecReceiver};
use video::rtx::{NackConfig, NackList, RtxSender};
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
    let nack_config = NackConfig::default();
    let mut asked = NackList::new(&nack_config);
    let mut answering = RtxSender::new(nack_config, 7);
    let mut kept_bytes = 0usize;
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
        let _ = video::stream::parse_picture_loss_indication(datagram);
        if let Some(seq) = datagram.get(2..4) {
            asked.on_media(u16::from_be_bytes([seq[0], seq[1]]), now_us);
        }
        let _ = asked.due(now_us);
        if let Ok(original) = video::rtx::original_of(datagram, 1, PAYLOAD_TYPE) {
            for p in repair.push(&original, now_us) {
                let _ = behind.push(&p);
            }
        }
        answering.keep(datagram, now_us);
        kept_bytes += datagram.len();
        for (_, seqs) in video::rtx::parse_nacks(datagram) {
            let _ = answering.answer(&seqs, now_us);
        }
        if rx.push(datagram).is_ok() {
            taken += 1;
        }
        rest = after;
    }
    assert!(rx.stats.frames <= rx.stats.packets && taken <= rx.stats.packets);
    // An RTX packet is its original and three header bytes more at most.
    let share = nack_config.max_share * (kept_bytes as f64 + 64.0 * answering.stats.resent as f64);
    assert!(answering.stats.resent_bytes as f64 <= share + 1500.0);
    for p in repair.poll(u64::MAX / 2) {
        let _ = behind.push(&p);
    }
    assert!(behind.stats.frames <= behind.stats.packets);
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = StreamDescription::parse(text);
    }
});
