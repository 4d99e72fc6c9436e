//! Fuzzes the CAN message assembler with arbitrary frame sequences: no panic, ever.
#![no_main]

use libfuzzer_sys::fuzz_target;
use wire::can::{Assembler, CanFrame};

fuzz_target!(|data: &[u8]| {
    let mut a = Assembler::new(1);
    for chunk in data.chunks(11) {
        if chunk.len() < 3 {
            break;
        }
        let id = u16::from_le_bytes([chunk[0], chunk[1]]) & 0x7ff;
        let len = usize::from(chunk[2] % 9).min(chunk.len() - 3);
        let _ = a.push(&CanFrame::new(id, &chunk[3..3 + len]), u64::from(id) << 20);
    }
});
