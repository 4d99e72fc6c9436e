//! The SDO server a node runs: expedited and segmented uploads and downloads against its
//! object dictionary, one transfer at a time, aborting with CiA 301's codes. The dictionary is
//! the node's own ([`Dictionary`]); without allocation, a value is at most
//! [`MAX_TRANSFER`](crate::sdo::MAX_TRANSFER) bytes.

use crate::sdo::{
    AbortCode, MAX_TRANSFER, expedited, expedited_len, multiplexed, segment, segment_len,
};
use crate::{CanFrame, cob, valid_node};

/// What a node's object dictionary answers.
pub trait Dictionary {
    /// The value of `index:sub` into `out`: its length, or why not.
    fn read(&self, index: u16, sub: u8, out: &mut [u8; MAX_TRANSFER]) -> Result<usize, AbortCode>;
    /// Takes a new value for `index:sub`, or says why not.
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode>;
}

/// Object does not exist.
pub const NO_OBJECT: AbortCode = AbortCode(0x0602_0000);
/// Sub-index does not exist.
pub const NO_SUB: AbortCode = AbortCode(0x0609_0011);
/// Attempt to write a read-only object.
pub const READ_ONLY: AbortCode = AbortCode(0x0601_0002);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Transfer {
    Idle,
    /// Sending `buf[pos..len]`; the next segment carries `toggle`.
    Upload {
        toggle: bool,
    },
    /// Receiving into `buf`; the next segment must carry `toggle`.
    Download {
        toggle: bool,
    },
}

/// One node's SDO server channel.
#[derive(Clone, Debug)]
pub struct SdoServer {
    node: u8,
    transfer: Transfer,
    index: u16,
    sub: u8,
    buf: [u8; MAX_TRANSFER],
    len: usize,
    pos: usize,
}

impl SdoServer {
    /// `None` for a node id outside 1..=127.
    pub fn new(node: u8) -> Option<Self> {
        valid_node(node).then_some(Self {
            node,
            transfer: Transfer::Idle,
            index: 0,
            sub: 0,
            buf: [0; MAX_TRANSFER],
            len: 0,
            pos: 0,
        })
    }

    fn reply(&self, bytes: [u8; 8]) -> CanFrame {
        CanFrame::new(cob::SDO_TX + u16::from(self.node), &bytes)
    }

    fn abort(&mut self, index: u16, sub: u8, code: AbortCode) -> CanFrame {
        self.transfer = Transfer::Idle;
        self.reply(multiplexed(0x80, index, sub, code.0.to_le_bytes()))
    }

    /// Takes a frame from the bus: the answer to send, for a request to this node.
    pub fn on_frame(&mut self, f: &CanFrame, dict: &mut impl Dictionary) -> Option<CanFrame> {
        if f.id != cob::SDO_RX + u16::from(self.node) {
            return None;
        }
        if f.len != 8 {
            return Some(self.abort(self.index, self.sub, AbortCode::COMMAND));
        }
        let d = f.data;
        let (index, sub) = (u16::from_le_bytes([d[1], d[2]]), d[3]);
        Some(match (d[0] >> 5, self.transfer) {
            // A client's abort ends the transfer; nothing answers it.
            (4, _) => {
                self.transfer = Transfer::Idle;
                return None;
            }
            (2, _) => self.initiate_upload(index, sub, dict),
            (1, _) => self.initiate_download(d, index, sub, dict),
            (3, Transfer::Upload { toggle }) => self.upload_segment(d[0], toggle),
            (0, Transfer::Download { toggle }) => self.download_segment(d, toggle, dict),
            _ => self.abort(self.index, self.sub, AbortCode::COMMAND),
        })
    }

    fn initiate_upload(&mut self, index: u16, sub: u8, dict: &impl Dictionary) -> CanFrame {
        (self.index, self.sub) = (index, sub);
        let len = match dict.read(index, sub, &mut self.buf) {
            Ok(len) => len.min(MAX_TRANSFER),
            Err(code) => return self.abort(index, sub, code),
        };
        if (1..=4).contains(&len) {
            self.transfer = Transfer::Idle;
            let (command, d) = expedited(0x40, &self.buf[..len]);
            return self.reply(multiplexed(command, index, sub, d));
        }
        (self.len, self.pos) = (len, 0);
        self.transfer = Transfer::Upload { toggle: false };
        self.reply(multiplexed(0x41, index, sub, (len as u32).to_le_bytes()))
    }

    fn upload_segment(&mut self, command: u8, toggle: bool) -> CanFrame {
        if (command & 0x10 != 0) != toggle {
            return self.abort(self.index, self.sub, AbortCode::TOGGLE);
        }
        let n = (self.len - self.pos).min(7);
        let last = self.pos + n >= self.len;
        let b = segment(0x00, toggle, &self.buf[self.pos..self.pos + n], last);
        self.pos += n;
        self.transfer = if last {
            Transfer::Idle
        } else {
            Transfer::Upload { toggle: !toggle }
        };
        self.reply(b)
    }

    fn initiate_download(
        &mut self,
        d: [u8; 8],
        index: u16,
        sub: u8,
        dict: &mut impl Dictionary,
    ) -> CanFrame {
        (self.index, self.sub) = (index, sub);
        let sized = d[0] & 0x01 != 0;
        let confirm = multiplexed(0x60, index, sub, [0; 4]);
        if d[0] & 0x02 != 0 {
            let n = expedited_len(d[0]);
            self.transfer = Transfer::Idle;
            return match dict.write(index, sub, &d[4..4 + n]) {
                Ok(()) => self.reply(confirm),
                Err(code) => self.abort(index, sub, code),
            };
        }
        if sized && u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize > MAX_TRANSFER {
            return self.abort(index, sub, AbortCode::OUT_OF_MEMORY);
        }
        (self.len, self.pos) = (0, 0);
        self.transfer = Transfer::Download { toggle: false };
        self.reply(confirm)
    }

    fn download_segment(
        &mut self,
        d: [u8; 8],
        toggle: bool,
        dict: &mut impl Dictionary,
    ) -> CanFrame {
        let (index, sub) = (self.index, self.sub);
        if (d[0] & 0x10 != 0) != toggle {
            return self.abort(index, sub, AbortCode::TOGGLE);
        }
        let n = segment_len(d[0]);
        if self.len + n > MAX_TRANSFER {
            return self.abort(index, sub, AbortCode::OUT_OF_MEMORY);
        }
        self.buf[self.len..self.len + n].copy_from_slice(&d[1..1 + n]);
        self.len += n;
        let confirm = [0x20 | (u8::from(toggle) << 4), 0, 0, 0, 0, 0, 0, 0];
        if d[0] & 0x01 == 0 {
            self.transfer = Transfer::Download { toggle: !toggle };
            return self.reply(confirm);
        }
        self.transfer = Transfer::Idle;
        let (buf, len) = (self.buf, self.len);
        match dict.write(index, sub, &buf[..len]) {
            Ok(()) => self.reply(confirm),
            Err(code) => self.abort(index, sub, code),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sdo::{Progress, SdoClient, SdoError};

    /// Two entries: a read-only u32 and a read-write string.
    struct Od {
        note: [u8; MAX_TRANSFER],
        note_len: usize,
    }

    impl Dictionary for Od {
        fn read(
            &self,
            index: u16,
            sub: u8,
            out: &mut [u8; MAX_TRANSFER],
        ) -> Result<usize, AbortCode> {
            match (index, sub) {
                (0x1000, 0) => {
                    out[..4].copy_from_slice(&0x198u32.to_le_bytes());
                    Ok(4)
                }
                (0x2000, 0) => {
                    out[..self.note_len].copy_from_slice(&self.note[..self.note_len]);
                    Ok(self.note_len)
                }
                (0x1000 | 0x2000, _) => Err(NO_SUB),
                _ => Err(NO_OBJECT),
            }
        }

        fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
            match (index, sub) {
                (0x2000, 0) => {
                    self.note[..data.len()].copy_from_slice(data);
                    self.note_len = data.len();
                    Ok(())
                }
                (0x1000, 0) => Err(READ_ONLY),
                _ => Err(NO_OBJECT),
            }
        }
    }

    fn run(
        c: &mut SdoClient,
        s: &mut SdoServer,
        od: &mut Od,
        first: CanFrame,
    ) -> Result<(), SdoError> {
        let mut out = first;
        for _ in 0..200 {
            let answer = s.on_frame(&out, od).expect("an answer");
            match c.on_frame(&answer)? {
                Some(Progress::Send(f)) => out = f,
                Some(Progress::Done) => return Ok(()),
                None => panic!("ignored"),
            }
        }
        panic!("no end")
    }

    #[test]
    fn the_client_and_the_server_transfer_every_length_and_aborts_carry_the_reason() {
        let mut od = Od {
            note: [0; MAX_TRANSFER],
            note_len: 0,
        };
        let mut s = SdoServer::new(9).unwrap();
        let mut c = SdoClient::new(9).unwrap();
        for len in [0usize, 1, 2, 3, 4, 5, 7, 8, 13, 14, 15, 100, MAX_TRANSFER] {
            let value: [u8; MAX_TRANSFER] = core::array::from_fn(|k| (k * 3 + len) as u8);
            let first = c.download(0x2000, 0, &value[..len]).unwrap();
            run(&mut c, &mut s, &mut od, first).unwrap();
            assert_eq!(&od.note[..od.note_len], &value[..len]);
            if len > 0 {
                let first = c.upload(0x2000, 0).unwrap();
                run(&mut c, &mut s, &mut od, first).unwrap();
                assert_eq!(c.data(), &value[..len], "upload of {len}");
            }
            assert!(!c.busy());
        }
        let first = c.upload(0x1000, 0).unwrap();
        run(&mut c, &mut s, &mut od, first).unwrap();
        assert_eq!(c.data(), &0x198u32.to_le_bytes());
        for (k, code) in [NO_OBJECT, NO_SUB, READ_ONLY].into_iter().enumerate() {
            let first = match k {
                0 => c.upload(0x3000, 0),
                1 => c.upload(0x1000, 3),
                _ => c.download(0x1000, 0, &[1]),
            }
            .unwrap();
            let e = run(&mut c, &mut s, &mut od, first).unwrap_err();
            assert!(
                matches!(e, SdoError::Aborted { code: got, .. } if got == code),
                "{e:?}"
            );
        }
        // Another node's request, and a segment out of turn.
        assert!(
            s.on_frame(
                &CanFrame::new(0x605, &[0x40, 0, 0x10, 0, 0, 0, 0, 0]),
                &mut od
            )
            .is_none()
        );
        let out_of_turn = s
            .on_frame(&CanFrame::new(0x609, &[0x60, 0, 0, 0, 0, 0, 0, 0]), &mut od)
            .unwrap();
        assert_eq!(out_of_turn.data[0], 0x80);
        assert_eq!(out_of_turn.data[4..], AbortCode::COMMAND.0.to_le_bytes());
        assert!(SdoServer::new(0).is_none());
    }
}
