//! Fuzzes the SDO client: transfers begun by the input, answered by arbitrary server frames.
//! No panic; an upload never holds more than a transfer's bytes; an error always ends the
//! transfer.
#![no_main]

use canopen::CanFrame;
use canopen::sdo::{MAX_TRANSFER, Progress, SdoClient};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(mut c) = SdoClient::new(5) else { return };
    for chunk in data.chunks(10) {
        if chunk.len() < 2 {
            break;
        }
        match chunk[0] % 8 {
            0 => {
                let _ = c.upload(u16::from(chunk[1]) << 8, chunk[1]);
            }
            1 => {
                let len = usize::from(chunk[1]) % 20;
                let value = [0x5a; 20];
                let _ = c.download(0x2000, 1, &value[..len]);
            }
            _ => {
                // Mostly the server's COB-ID, sometimes another.
                let id = if chunk[0] % 8 == 7 { u16::from(chunk[1]) << 3 } else { 0x585 };
                let len = usize::from(chunk[1] % 9).min(chunk.len() - 2);
                let f = CanFrame::new(id, &chunk[2..2 + len]);
                match c.on_frame(&f) {
                    Err(_) | Ok(Some(Progress::Done)) => assert!(!c.busy()),
                    Ok(Some(Progress::Send(_))) => assert!(c.busy()),
                    Ok(None) => {}
                }
            }
        }
        assert!(c.data().len() <= MAX_TRANSFER);
    }
});
