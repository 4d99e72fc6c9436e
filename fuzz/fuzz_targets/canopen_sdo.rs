//! Fuzzes both ends of SDO: the client's transfers begun by the input and answered by
//! arbitrary server frames, and the server answering arbitrary client frames from a small
//! dictionary. No panic; an upload never holds more than a transfer's bytes; an error always
//! ends the client's transfer; the server answers only its own requests, always in 8 bytes.
#![no_main]

use canopen::CanFrame;
use canopen::sdo::{AbortCode, MAX_TRANSFER, Progress, SdoClient};
use canopen::sdo_server::{Dictionary, NO_OBJECT, SdoServer};
use libfuzzer_sys::fuzz_target;

/// One read-write entry of any length.
struct Od(Vec<u8>);

impl Dictionary for Od {
    fn read(&self, index: u16, _: u8, out: &mut [u8; MAX_TRANSFER]) -> Result<usize, AbortCode> {
        if index != 0x2000 {
            return Err(NO_OBJECT);
        }
        out[..self.0.len()].copy_from_slice(&self.0);
        Ok(self.0.len())
    }

    fn write(&mut self, index: u16, _: u8, data: &[u8]) -> Result<(), AbortCode> {
        if index != 0x2000 {
            return Err(NO_OBJECT);
        }
        self.0 = data.to_vec();
        Ok(())
    }
}

fuzz_target!(|data: &[u8]| {
    let (Ok(mut c), Some(mut s)) = (SdoClient::new(5), SdoServer::new(5)) else {
        return;
    };
    let mut od = Od(vec![7; 20]);
    for chunk in data.chunks(10) {
        if chunk.len() < 2 {
            break;
        }
        let len = usize::from(chunk[1] % 9).min(chunk.len() - 2);
        match chunk[0] % 8 {
            0 => {
                let _ = c.upload(u16::from(chunk[1]) << 8, chunk[1]);
            }
            1 => {
                let n = usize::from(chunk[1]) % 20;
                let _ = c.download(0x2000, 1, &[0x5a; 20][..n]);
            }
            2 | 3 => {
                // A request to the server: mostly its own COB-ID.
                let id = if chunk[0] % 8 == 3 { 0x601 } else { 0x605 };
                if let Some(answer) = s.on_frame(&CanFrame::new(id, &chunk[2..2 + len]), &mut od) {
                    assert_eq!((answer.id, answer.len), (0x585, 8));
                    assert!(id == 0x605);
                }
            }
            _ => {
                let id = if chunk[0] % 8 == 7 { u16::from(chunk[1]) << 3 } else { 0x585 };
                let f = CanFrame::new(id, &chunk[2..2 + len]);
                match c.on_frame(&f) {
                    Err(_) | Ok(Some(Progress::Done)) => assert!(!c.busy()),
                    Ok(Some(Progress::Send(_))) => assert!(c.busy()),
                    Ok(None) => {}
                }
            }
        }
        assert!(c.data().len() <= MAX_TRANSFER && od.0.len() <= MAX_TRANSFER);
    }
});
