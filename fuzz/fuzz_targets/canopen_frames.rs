//! Fuzzes the decoders of every other CANopen frame (NMT, heartbeat, EMCY, a PDO's values)
//! and the heartbeat monitor with arbitrary frames: no panic, and what decodes re-encodes to
//! the same frame.
#![no_main]

use std::fmt::Write as _;

use canopen::CanFrame;
use canopen::emcy::Emergency;
use canopen::heartbeat::HeartbeatMonitor;
use canopen::nmt::{NmtCommand, decode_heartbeat, heartbeat};
use canopen::pdo::{MAX_ENTRIES, MapEntry, Pdo, PdoDirection};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut entries = [None; MAX_ENTRIES];
    entries[0] = Some(MapEntry { index: 0x6041, sub: 0, bits: 16 });
    entries[1] = Some(MapEntry { index: 0x6301, sub: 1, bits: 16 });
    entries[2] = Some(MapEntry { index: 0x6020, sub: 1, bits: 32 });
    let pdo = Pdo {
        direction: PdoDirection::Transmit,
        number: 1,
        cob_id: 0x185,
        transmission_type: 1,
        event_timer_ms: 0,
        entries,
    };
    let mut monitor = HeartbeatMonitor::<4>::default();
    monitor.watch(5, 100, 0);
    let mut text = String::new();
    for (k, chunk) in data.chunks(11).enumerate() {
        if chunk.len() < 3 {
            break;
        }
        let id = u16::from_le_bytes([chunk[0], chunk[1]]) & 0x7ff;
        let len = usize::from(chunk[2] % 9).min(chunk.len() - 3);
        let f = CanFrame::new(id, &chunk[3..3 + len]);
        if let Ok((c, node)) = NmtCommand::decode(&f) {
            assert_eq!(c.frame(node), f);
        }
        if let Ok(Some((node, state))) = decode_heartbeat(&f) {
            assert_eq!(heartbeat(node, state).id, f.id);
        }
        if let Ok(Some(e)) = Emergency::decode(&f) {
            assert_eq!(e.frame(), f);
            text.clear();
            let _ = write!(text, "{e}");
        }
        let mut out = [0; MAX_ENTRIES];
        if let Ok(n) = pdo.unpack(&f, &mut out) {
            assert_eq!(pdo.pack(&out[..n]).map(|p| p.payload().to_vec()), Ok(f.payload().to_vec()));
        }
        monitor.on_frame(&f, k as u64 * 10_000);
        let _ = monitor.silent(k as u64 * 10_000).count();
    }
});
